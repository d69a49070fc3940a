"""Shared command-line plumbing for the apps in ``apps/``.

- :class:`ArgumentParser` reports a bad flag as one line and exits with 2.
- :func:`run_app` turns a user mistake (:class:`UsageError`, ``ConfigError``)
  into one line on stderr and exit status 2, with no traceback.
- :func:`add_field_flag` / :func:`set_field_flags`: a flag for a ``bounded``
  config field, its range and default in the help and its check taken from
  the field (one place for each range).
- :func:`fresh_run_dir` picks a new folder under ``runs/`` and
  :func:`prepare_out_dir` creates the output folder only once the input is
  known to be good, so bad input writes nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import sys
from collections.abc import Callable
from pathlib import Path

from wslip_drake.config_loader import ConfigError, describe_range, field_bounds


class UsageError(ValueError):
    """A bad command-line value; the message is one line naming the flag."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a sweep (``wslip_drake.sweep``); its finished rows are kept."""

    def __init__(self, n_done: int, n_total: int, csv_path):
        self.n_done, self.n_total, self.csv_path = n_done, n_total, csv_path
        super().__init__(f"interrupted after {n_done} of {n_total} runs; rows kept in "
                         f"{csv_path}; rerun with --resume")

    def __reduce__(self):
        return type(self), (self.n_done, self.n_total, self.csv_path)


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a bad flag is one line on stderr and exit status 2."""

    def error(self, message):  # noqa: D102 (argparse API)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def check_flag(value: float, flag: str, lo=None, hi=None, *, lo_open=False, hi_open=False):
    """Raise UsageError unless ``value`` is finite and in range; return it."""
    rng = describe_range(lo, hi, lo_open, hi_open)
    if value is None or not math.isfinite(value):
        raise UsageError(f"{flag}: must be a finite number in {rng}, got {value}")
    if (lo is not None and (value < lo or (lo_open and value == lo))) or (
        hi is not None and (value > hi or (hi_open and value == hi))
    ):
        raise UsageError(f"{flag}: {value:g} is outside the allowed range {rng}")
    return value


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def add_field_flag(parser, flag: str, schema, name: str, what: str, *, type=float) -> None:
    """``flag`` sets field ``name`` of ``schema``; the help says ``what``, then the
    field's allowed range and default."""
    (f,) = [f for f in dataclasses.fields(schema) if f.name == name]
    help_text = what
    if bounds := field_bounds(schema, name):
        help_text += f", in {describe_range(**bounds)}"
    if f.default is not dataclasses.MISSING:
        help_text += f" (default {f.default:g})"
    parser.add_argument(flag, dest=_dest(flag), type=type, default=None, help=help_text)


def set_field_flags(config, args, flags: dict[str, str]) -> None:
    """Each given flag of ``flags`` (flag -> field name) into ``config``, checked
    against the field's range (a one-line UsageError naming the flag)."""
    for flag, name in flags.items():
        value = getattr(args, _dest(flag))
        if value is not None:
            setattr(config, name, check_flag(value, flag, **field_bounds(type(config), name)))


def fresh_run_dir(app: str, root: str | Path = "runs") -> Path:
    """A not-yet-existing folder ``runs/<app>-<timestamp>`` (not created)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{app}-{stamp}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = Path(f"{base}-{k}")
    return path


def prepare_out_dir(out: str | Path | None, app: str) -> Path:
    """Create and return the output folder (a fresh one under runs/ if None)."""
    path = Path(out) if out is not None else fresh_run_dir(app)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out: {path} exists and is not a folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def run_app(main: Callable[[], int]) -> None:
    """Run an app's ``main``; user mistakes become one line and exit status 2."""
    try:
        status = main()
    except (UsageError, ConfigError) as e:
        prog = Path(sys.argv[0]).name
        sys.stderr.write(f"{prog}: error: {e}\n")
        raise SystemExit(2) from None
    except SweepInterrupted as e:
        sys.stderr.write(f"{Path(sys.argv[0]).name}: {e}\n")
        raise SystemExit(130) from None
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
    raise SystemExit(status or 0)
