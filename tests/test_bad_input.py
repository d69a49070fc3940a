"""Every bad input in the table of docs/cli-errors.md: exit status 2, one line
naming the field or flag and its allowed range, no traceback, nothing written
in --out.

The table (between the ``bad-input-table`` markers in docs/cli-errors.md) is
the single list: each row's command runs here and its message must appear in
the one line on stderr, so the document cannot drift from what the apps print.
"""

import math
import re
import shlex

import pytest
from conftest import REPO, assert_usage_error, run_app

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import ConfigError


def _table_rows():
    text = (REPO / "docs" / "cli-errors.md").read_text()
    start = text.index("<!-- bad-input-table -->")
    end = text.index("<!-- /bad-input-table -->")
    rows = []
    for line in text[start:end].splitlines():
        # Split on unescaped pipes; "\\|" is a literal pipe inside a cell.
        cells = [c.strip().replace("\\|", "|")
                 for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]
        if len(cells) != 3 or not cells[1].startswith("`"):
            continue
        rows.append((cells[0], cells[1].strip("`"), cells[2].strip("`")))
    return rows


ROWS = _table_rows()


def test_table_covers_the_required_cases():
    """The required list: apex (non-positive, infeasible), wheel speed, NaN/inf,
    unknown / mistyped fields, malformed YAML, missing model file, slope vs
    friction, zero workers."""
    kinds = " ".join(case for case, _, _ in ROWS)
    for needle in ("non-positive apex", "infeasible apex", "wheels", "NaN", "inf",
                   "unknown", "mistyped", "malformed", "missing model", "slope", "workers"):
        assert needle in kinds, needle


@pytest.mark.slow
@pytest.mark.parametrize("case, command, message", ROWS, ids=[r[0] for r in ROWS])
def test_readme_bad_input(tmp_path, case, command, message):
    argv = shlex.split(command)
    assert argv[0].startswith("apps/") and argv[0].endswith(".py"), command
    out = tmp_path / "never"
    result = run_app(argv[0][len("apps/"):-len(".py")], *argv[1:], "--out", out)
    assert_usage_error(result, message, out)


@pytest.mark.parametrize("fields, needle", [
    (dict(apex=3.0), "apex: 3 m cannot be reached (leg force limit); allowed range"),
    (dict(apex=-1.0), "apex: -1 m cannot be reached (not above the take-off CoM height)"),
    (dict(apex=math.nan), "apex: must be finite"),
    (dict(speed=9.0), "speed: 9 is outside the allowed range [-1.5, 1.5]"),
])
def test_library_constructor_rejects_bad_config(fields, needle):
    """The jump diagram's builder checks its config like the apps do."""
    from wslip_drake.scenarios.jump import make_jump_diagram

    with pytest.raises(ConfigError) as info:
        make_jump_diagram(JumpConfig(**fields))
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_largest_apex_in_the_message_is_feasible_and_tight():
    """The message's upper end is reachable and 1 cm above it is not
    (the energy bound of targets.max_apex_height)."""
    with pytest.raises(ConfigError) as info:
        JumpConfig(apex=3.0).check_request()
    top = float(str(info.value).split("allowed range (")[1].split("]")[0].split(", ")[1])
    JumpConfig(apex=top - 1e-3).check_request()
    with pytest.raises(ConfigError):
        JumpConfig(apex=top + 1e-2).check_request()
