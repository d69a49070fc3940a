"""The paper cases (apps/reproduce_paper.py): a case the planners refuse
becomes a table row saying why, not a crash of the whole run (1.4 m from rest asks the
template for more than the leg-force energy bound allows)."""

import math

from wslip_drake.config import JumpConfig
from wslip_drake.scenarios import paper_cases


def test_an_unplannable_case_is_a_row_with_its_reason(tmp_path):
    name, mode, summary, path = paper_cases.run_case(
        ("1.4 m from rest", 1.4, 0.0, None, "default", JumpConfig()))
    assert (name, mode, path) == ("1.4 m from rest", "default", None)
    assert summary["success"] is False
    assert math.isnan(summary["achieved_com_apex_m"])
    assert "apex: 1.4 m cannot be reached" in summary["failure_reasons"][0]
    table = paper_cases.write_table({("1.4 m from rest", "default"): summary}, tmp_path / "t.md")
    row = next(line for line in table.splitlines() if line.startswith("| 1.4 m from rest"))
    assert "not planned: apex: 1.4 m cannot be reached" in row
    text = (tmp_path / "t.md").read_text()
    assert text.startswith("**default configuration**") and "\n| case |" in text
