"""apps/draw_diagrams.py: every system appears in its diagram's graph."""

import pytest

from wslip_drake.catalog import diagram_builders


def _system_names(diagram):
    return [s.get_name() for s in diagram.GetSystems()]


@pytest.mark.parametrize("name", list(diagram_builders()))
def test_graph_names_every_system(name, app_runner, tmp_path):
    result = app_runner("draw_diagrams", "--out", tmp_path, "--only", name)
    assert result.returncode == 0, result.stderr
    dot = (tmp_path / f"{name}.dot").read_text()
    svg = (tmp_path / f"{name}.svg").read_text()
    assert svg.lstrip().startswith("<?xml") or "<svg" in svg
    diagram = diagram_builders()[name]()
    names = _system_names(diagram)
    assert len(names) >= 1
    for system_name in names:
        assert system_name in dot, f"{system_name} missing from {name}.dot"
        assert system_name in svg, f"{system_name} missing from {name}.svg"


def test_unknown_diagram_is_a_usage_error(app_runner, tmp_path):
    result = app_runner("draw_diagrams", "--out", tmp_path, "--only", "nope")
    assert result.returncode == 2
    assert "--only: unknown diagram 'nope'" in result.stderr
