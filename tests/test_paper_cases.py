"""The paper cases (apps/reproduce_paper.py): a case beyond the leg-force energy
bound (the paper's 1.4 m from rest) runs at the bound and its row says so; a case
the planners refuse becomes a table row saying why, not a crash of the whole run."""

import math

from wslip_drake.config import JumpConfig
from wslip_drake.scenarios import paper_cases


def test_a_case_beyond_the_energy_bound_runs_at_the_bound(tmp_path):
    base = JumpConfig()
    bound = base.apex_bound()
    assert bound < 1.4
    name, mode, summary, path = paper_cases.run_case(
        ("1.4 m from rest", 1.4, 0.0, None, "default", base))
    assert (name, mode) == ("1.4 m from rest", "default") and path is not None
    assert summary["desired_apex_m"] <= bound
    assert summary["planned_apex_m"] <= summary["desired_apex_m"]
    assert "beyond the leg-force energy bound" in summary["note"]
    table = paper_cases.write_table({("1.4 m from rest", "default"): summary},
                                    tmp_path / "t.md")
    row = next(line for line in table.splitlines() if line.startswith("| 1.4 m from rest"))
    assert "beyond the leg-force energy bound" in row


def test_an_unplannable_case_is_a_row_with_its_reason(tmp_path):
    base = JumpConfig(approach_time=0.1)  # too short a ramp for 1.5 m/s
    name, mode, summary, path = paper_cases.run_case(
        ("0.8 m at 1.5 m/s", 0.8, 1.5, None, "default", base))
    assert path is None and summary["success"] is False
    assert math.isnan(summary["achieved_com_apex_m"])
    assert "speed" in summary["failure_reasons"][0]
    table = paper_cases.write_table({("0.8 m at 1.5 m/s", "default"): summary}, tmp_path / "t.md")
    row = next(line for line in table.splitlines() if line.startswith("| 0.8 m at 1.5 m/s"))
    assert "not planned: speed" in row
    text = (tmp_path / "t.md").read_text()
    assert text.startswith("**default configuration**") and "\n| case |" in text
