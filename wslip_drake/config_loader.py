"""Strict YAML loading of the project's configuration dataclasses.

``pydrake.common.yaml.yaml_load_typed`` does the actual loading. It does not
always name the full path of a bad nested field, and it accepts ``.nan``, so
this module checks the raw YAML against the dataclass tree first and the
loaded values afterwards:

- an unknown field, or a value of the wrong type, is a :class:`ConfigError`
  naming the field's full dotted path (``station.terrain.slope_deg``);
- every float must be finite;
- a field declared with :func:`bounded` must lie in its range, and the error
  names the range.

Every message is one line, so an app can print it and exit with status 2.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from pydrake.common.yaml import yaml_load, yaml_load_typed

T = TypeVar("T")


class ConfigError(ValueError):
    """A user's configuration is invalid; the message is one line."""


def bounded(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Any:
    """A dataclass field whose value must lie in [lo, hi] (open ends optional)."""
    return dataclasses.field(
        default=default,
        metadata=dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open),
    )


def field_bounds(schema, name: str) -> dict:
    """The ``bounded`` range of field ``name`` of the dataclass ``schema`` as
    keywords (lo, hi, lo_open, hi_open); empty if the field is not bounded."""
    (f,) = [f for f in dataclasses.fields(schema) if f.name == name]
    return {k: f.metadata[k] for k in ("lo", "hi", "lo_open", "hi_open") if k in f.metadata}


def describe_range(lo, hi, lo_open=False, hi_open=False) -> str:
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def check_range(
    value: float,
    name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raise ConfigError unless ``value`` is finite and inside the range."""
    rng = describe_range(lo, hi, lo_open, hi_open)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number in {rng}, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name}: must be finite, in {rng}; got {value!r}")
    bad = (
        (lo is not None and (v < lo or (lo_open and v == lo)))
        or (hi is not None and (v > hi or (hi_open and v == hi)))
    )
    if bad:
        raise ConfigError(f"{name}: {v:g} is outside the allowed range {rng}")


def _strip_optional(tp):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _check_raw(raw: Any, tp, path: str) -> None:
    """Check a raw YAML value against a type annotation, naming ``path``."""
    tp, optional = _strip_optional(tp)
    if raw is None:
        if optional:
            return
        raise ConfigError(f"{path}: a value is required (got null)")
    if dataclasses.is_dataclass(tp):
        if hasattr(tp, "scalar_form") and isinstance(raw, int | float) \
                and not isinstance(raw, bool):
            _check_raw(raw, float, path)  # a number for the whole (e.g. U[x, x])
            return
        if not isinstance(raw, dict):
            expected = "a number or a mapping" if hasattr(tp, "scalar_form") else "a mapping"
            raise ConfigError(f"{path or 'config'}: expected {expected}, got {raw!r}")
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        for key, value in raw.items():
            sub = f"{path}.{key}" if path else str(key)
            if key not in names:
                raise ConfigError(
                    f"{sub}: unknown field; allowed fields here: {', '.join(names)}"
                )
            _check_raw(value, hints[key], sub)
        return
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        if not isinstance(raw, list):
            raise ConfigError(f"{path}: expected a list, got {raw!r}")
        (item_tp, *_) = typing.get_args(tp) or (Any,)
        for i, item in enumerate(raw):
            _check_raw(item, item_tp, f"{path}[{i}]")
        return
    if tp is bool:
        if not isinstance(raw, bool):
            raise ConfigError(f"{path}: expected true or false, got {raw!r}")
        return
    if tp is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(f"{path}: expected an integer, got {raw!r}")
        return
    if tp is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ConfigError(f"{path}: expected a number, got {raw!r}")
        if not math.isfinite(float(raw)):
            raise ConfigError(f"{path}: must be finite, got {raw!r}")
        return
    if tp is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{path}: expected a string, got {raw!r}")
        return
    # Any other annotation: leave it to yaml_load_typed.


def _expand_scalar_forms(raw: Any, tp) -> Any:
    """``raw`` with each number given for a dataclass that has a
    ``scalar_form`` classmethod replaced by its mapping (checked raw)."""
    tp, _ = _strip_optional(tp)
    if raw is None:
        return raw
    if dataclasses.is_dataclass(tp):
        if hasattr(tp, "scalar_form") and not isinstance(raw, dict):
            return tp.scalar_form(raw)
        hints = typing.get_type_hints(tp)
        return {k: _expand_scalar_forms(v, hints[k]) for k, v in raw.items()}
    if typing.get_origin(tp) in (list, tuple) and isinstance(raw, list):
        (item_tp, *_) = typing.get_args(tp) or (Any,)
        return [_expand_scalar_forms(item, item_tp) for item in raw]
    return raw


def validate(obj: Any, path: str = "") -> None:
    """Check finiteness, `bounded` ranges and each dataclass's own ``validate``."""
    if not dataclasses.is_dataclass(obj):
        return
    for f in dataclasses.fields(obj):
        name = f"{path}.{f.name}" if path else f.name
        value = getattr(obj, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{name}: must be finite, got {value!r}")
        if isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, float) and not math.isfinite(item):
                    raise ConfigError(f"{name}[{i}]: must be finite, got {item!r}")
                validate(item, f"{name}[{i}]")
        if "lo" in f.metadata and value is not None:
            m = f.metadata
            check_range(value, name, m["lo"], m["hi"], lo_open=m["lo_open"],
                        hi_open=m["hi_open"])
        validate(value, name)
    own = getattr(obj, "validate", None)
    if callable(own):
        own(path)


def load_config(
    schema: type[T],
    *,
    path: str | Path | None = None,
    text: str | None = None,
    defaults: T | None = None,
) -> T:
    """Load ``schema`` from a YAML file and/or text (text overrides the file).

    Raises ConfigError (one line, naming the field) on any bad input,
    including a missing file and malformed YAML.
    """
    result = defaults if defaults is not None else schema()
    for source, label in ((path, "file"), (text, "text")):
        if source is None:
            continue
        if label == "file":
            p = Path(source)
            if not p.is_file():
                raise ConfigError(f"--config: file not found: {p}")
            try:
                data = p.read_text(encoding="utf-8")
            except UnicodeDecodeError:
                raise ConfigError(f"--config: {p} is not UTF-8 text (a YAML file)") from None
            where = str(p)
        else:
            data = source
            where = "--config-text"
        if not data.strip():
            continue
        try:
            raw = yaml_load(data=data)
        except Exception as e:  # malformed YAML
            msg = " ".join(str(e).split())
            raise ConfigError(f"{where}: malformed YAML: {msg}") from None
        if raw is None:
            continue
        _check_raw(raw, schema, "")
        expanded = _expand_scalar_forms(raw, schema)
        if expanded != raw:  # (JSON is YAML: the expanded mapping, re-read typed)
            data = json.dumps(expanded)
        try:
            result = yaml_load_typed(schema=schema, data=data, defaults=result)
        except Exception as e:
            msg = " ".join(str(e).split())
            raise ConfigError(f"{where}: {msg}") from None
    validate(result)
    return result


def add_config_arguments(parser) -> None:
    """``--config FILE`` and ``--config-text YAML``, as in Drake's hardware_sim."""
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="YAML file with configuration overrides")
    parser.add_argument("--config-text", metavar="YAML", default=None,
                        help="YAML text applied after --config")
