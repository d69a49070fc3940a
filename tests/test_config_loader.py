"""The strict YAML loader names the full path of every bad field."""

from dataclasses import dataclass, field

import pytest

from wslip_drake.config_loader import ConfigError, bounded, check_range, load_config


@dataclass
class Inner:
    # A positive gain.
    gain: float = bounded(1.0, 0.0, None, lo_open=True)
    # A count.
    count: int = 3
    # A list of weights.
    weights: list[float] = field(default_factory=lambda: [1.0, 2.0])


@dataclass
class Outer:
    # Nested block.
    inner: Inner = field(default_factory=Inner)
    # A name.
    name: str = "a"
    # A flag.
    flag: bool = False


def test_defaults_and_override():
    cfg = load_config(Outer, text="inner: {gain: 2.5, weights: [3.0]}\nname: b")
    assert cfg.inner.gain == 2.5
    assert cfg.inner.weights == [3.0]
    assert cfg.inner.count == 3  # untouched default kept
    assert cfg.name == "b"


def test_file_then_text(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("inner: {gain: 4.0, count: 7}\n")
    cfg = load_config(Outer, path=p, text="inner: {gain: 5.0}")
    assert cfg.inner.gain == 5.0
    assert cfg.inner.count == 7


@pytest.mark.parametrize(
    "text, needle",
    [
        ("inner: {gian: 1.0}", "inner.gian: unknown field"),
        ("inner: {gain: .nan}", "inner.gain: must be finite"),
        ("inner: {gain: .inf}", "inner.gain: must be finite"),
        ("inner: {gain: -1.0}", "inner.gain: -1 is outside the allowed range (0, inf)"),
        ("inner: {gain: fast}", "inner.gain: expected a number"),
        ("inner: {count: 1.5}", "inner.count: expected an integer"),
        ("inner: {weights: [1.0, .nan]}", "inner.weights[1]: must be finite"),
        ("flag: 3", "flag: expected true or false"),
        ("inner: 3", "inner: expected a mapping"),
        ("inner: {gain: [1", "malformed YAML"),
    ],
)
def test_bad_fields_name_their_path(text, needle):
    with pytest.raises(ConfigError) as info:
        load_config(Outer, text=text)
    message = str(info.value)
    assert needle in message
    assert "\n" not in message


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_config(Outer, path=tmp_path / "nope.yaml")


def test_check_range_closed_and_open():
    check_range(0.0, "x", 0.0, 1.0)
    with pytest.raises(ConfigError, match=r"x: 0 is outside the allowed range \(0, 1\]"):
        check_range(0.0, "x", 0.0, 1.0, lo_open=True)
