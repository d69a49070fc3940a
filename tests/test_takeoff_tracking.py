"""The robot follows the W-SLIP take-off plan: at the switcher's take-off its
Ldot and CoM vertical speed (from the plant state, with the plan's definitions;
tests/test_jump_app.py recomputes them from log.npz with its own plant) are
within 3 % of the plan's, and its CoM apex within 3 % of the request, with no
correction between template and robot (the plan aims at the request,
uncapped)."""

import numpy as np
import pytest

from wslip_drake.config import JumpConfig
from wslip_drake.scenarios.jump import plan_jump, simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.station import ACTUATOR_NAMES

TOLERANCE = 0.03

# (apex [m], speed [m/s]): the paper's cases below 1.4 m, and the corners of
# 0.8-1.3 m at |speed| <= 1 m/s, backward included.
CASES = [(0.8, 1.5), (1.0, 0.5), (1.2, 1.0), (0.9, 0.0), (1.1, 1.0), (1.3, 1.0), (1.3, -1.0),
         (0.8, -1.0)]


@pytest.mark.slow
@pytest.mark.parametrize("apex, speed", CASES)
def test_takeoff_follows_the_plan(apex, speed):
    config = JumpConfig(apex=apex, speed=speed)
    summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    tracking = summary["takeoff_tracking"]
    print(apex, speed, summary["achieved_com_apex_m"], summary["template_apex_m"], tracking,
          summary["balance_check"], summary["failure_reasons"])
    assert summary["success"], summary["failure_reasons"]
    assert summary["apex_capped_by"] is None
    assert summary["template_apex_m"] == pytest.approx(apex, abs=1e-3)
    for quantity in ("ldot", "com_vz"):
        planned = tracking[f"planned_{quantity}_m_s"]
        achieved = tracking[f"achieved_{quantity}_m_s"]
        assert abs(achieved - planned) <= TOLERANCE * abs(planned), quantity
    assert abs(summary["achieved_com_apex_m"] - apex) <= TOLERANCE * apex


@pytest.mark.slow
def test_requests_up_to_1p3_m_are_planned_uncapped():
    """0.8-1.3 m at |speed| <= 1 m/s, backward included: the take-off plan aims
    at the request itself (no cap from the stance planner's reach)."""
    for apex in np.linspace(0.8, 1.3, 6):
        for speed in (-1.0, -0.5, 0.0, 0.5, 1.0):
            plan = plan_jump(JumpConfig(apex=float(apex), speed=speed))
            assert plan.capped_by is None, (apex, speed, plan.capped_by)
            assert plan.planned_apex == pytest.approx(apex, abs=1e-3)
