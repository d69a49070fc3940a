"""RoA trials (scenarios/roa.py) against physical reasons, on the hybrid W-SLIP.

- A start that must fail: from L = 0.6 m moving down at 2 m/s, reaching the
  take-off's Ldot = 3.42 m/s within 0.15 s needs more impulse along the leg
  than its largest force can give in that time (the spring at the deepest
  crouch plus the 200 N actuator bound): m_b (3.42 + 2) + m_b g T > F_max T.
- A start that must succeed: upright, at rest but for 0.25 m/s of leg
  extension, with the default 0.9 s to the take-off (the paper's slice
  theta = 0 succeeds there).
- Success needs the take-off state within tolerance and no failed plan.
"""

import pytest

from wslip_drake.scenarios.roa import (
    INITIAL_L,
    TOL_L,
    TOL_LDOT,
    TOL_THETA_DEG,
    TOL_THETADOT_DEG_S,
    run_trial,
)
from wslip_drake.wslip.closed_loop import PAPER_TAKEOFF_LDOT
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.stance_planner import StancePlannerConfig


def test_a_start_beyond_the_legs_impulse_fails():
    p, T, ldot0 = WslipParams(), 0.15, -2.0
    deepest = StancePlannerConfig().min_leg_length
    force_max = p.K * (p.L0 - deepest) + p.leg_force_max  # spring + actuator, at its largest
    needed = p.m_b * (PAPER_TAKEOFF_LDOT - ldot0) + p.m_b * p.g * T
    assert needed > force_max * T  # the physical reason
    result = run_trial(0.0, 0.0, ldot0, T)
    assert not result.success
    # It takes off at the commanded time, short of the leg rate, and the
    # planner said so (its plans failed).
    assert result.takeoff_time == pytest.approx(T, abs=1e-6)
    assert result.err_ldot < -TOL_LDOT and result.plan_failures > 0


def test_an_upright_start_with_time_to_crouch_succeeds():
    result = run_trial(0.0, 0.0, 0.25, 0.9)
    assert result.success, result
    assert result.plan_failures == 0
    assert abs(result.err_theta_deg) <= TOL_THETA_DEG
    assert abs(result.err_thetadot_deg_s) <= TOL_THETADOT_DEG_S
    assert abs(result.err_ldot) <= TOL_LDOT and abs(result.err_L) <= TOL_L
    assert INITIAL_L == 0.6
