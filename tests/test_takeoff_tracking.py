"""The robot follows the W-SLIP take-off plan: at the switcher's take-off its
Ldot and CoM vertical speed (from the plant state, with the plan's definitions;
tests/test_jump_app.py recomputes them from log.npz with its own plant) are
within 3 % of the plan's, and its CoM apex within 3 % of the request, with no
correction between template and robot (the plan aims at the request)."""

import pytest

from wslip_drake.config import JumpConfig
from wslip_drake.scenarios.jump import simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.station import ACTUATOR_NAMES

TOLERANCE = 0.03

# (apex [m], speed [m/s], planned uncapped). 1.2 m at 1.0 m/s is beyond the
# stance planner's reach under the affine leg force limit (template 1.145 m).
CASES = [(0.8, 1.5, True), (1.0, 0.5, True), (1.2, 1.0, False), (0.9, 0.0, True),
         (1.1, 1.0, True)]


@pytest.mark.slow
@pytest.mark.parametrize("apex, speed, uncapped", CASES)
def test_takeoff_follows_the_plan(apex, speed, uncapped):
    config = JumpConfig(apex=apex, speed=speed)
    summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    tracking = summary["takeoff_tracking"]
    print(apex, speed, summary["achieved_com_apex_m"], summary["template_apex_m"], tracking)
    assert summary["success"], summary["failure_reasons"]
    if uncapped:
        assert summary["apex_capped_by"] is None
        assert summary["template_apex_m"] == pytest.approx(apex, abs=1e-3)
    for quantity in ("ldot", "com_vz"):
        planned = tracking[f"planned_{quantity}_m_s"]
        achieved = tracking[f"achieved_{quantity}_m_s"]
        assert abs(achieved - planned) <= TOLERANCE * abs(planned), quantity
    assert abs(summary["achieved_com_apex_m"] - apex) <= TOLERANCE * apex
