"""apps/reproduce_paper.py: a case the planners refuse becomes a table row
saying why, not a crash of the whole run (the uncorrected 1.4 m jump asks the
template for more than the leg-force energy bound allows)."""

import importlib.util
import math
from pathlib import Path

from wslip_drake.config import JumpConfig

APP = Path(__file__).resolve().parents[1] / "apps" / "reproduce_paper.py"


def _app():
    spec = importlib.util.spec_from_file_location("reproduce_paper", APP)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_an_unplannable_case_is_a_row_with_its_reason(tmp_path):
    app = _app()
    name, corrected, summary, path = app._run_case(
        ("1.4 m from rest", 1.4, 0.0, None, False, JumpConfig()))
    assert (name, corrected, path) == ("1.4 m from rest", False, None)
    assert summary["success"] is False
    assert math.isnan(summary["achieved_com_apex_m"])
    assert "apex: 1.4 m cannot be reached" in summary["failure_reasons"][0]
    table = app.write_table({("1.4 m from rest", False): summary}, tmp_path / "t.md")
    row = next(line for line in table.splitlines() if line.startswith("| 1.4 m from rest"))
    assert "not planned: apex: 1.4 m cannot be reached" in row
    assert (tmp_path / "t.md").read_text().startswith("| case |")
