"""A whole W-SLIP jump in closed loop: stance planner -> flight planner -> landing.

From L = 0.6 m at rest, the 25 Hz receding-horizon stance planner must reach
the paper's take-off state (5 deg, -9.91 deg/s, 0.79 m, 3.42 m/s) on the hybrid
plant (inputs saturated at 12 N m / 200 N); the flight must peak 1.0 m above
the ground (the paper's claim for that state, with r = 0.08 m) and the landing
plan must bring the model to steady rolling within 1.5 s of touchdown.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wslip_drake.wslip.closed_loop import JumpConfig, simulate_wslip_jump
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plant import WslipMode
from wslip_drake.wslip.stance_planner import StancePlannerConfig

P = WslipParams()
JUMP = JumpConfig()


@pytest.fixture(scope="module")
def run():
    s0 = [0.0, P.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0]
    return simulate_wslip_jump(s0, JUMP.takeoff_time + 0.6 + 1.6, params=P,
                               stance_config=StancePlannerConfig())


def test_takeoff_state_reached_within_limits(run):
    assert StancePlannerConfig().replan_period == pytest.approx(0.04)
    to = run.takeoff
    assert np.isfinite(to[0]), f"no take-off (run ended: {run.end_reason})"
    # The commanded take-off, not an early lift-off (N < 0).
    assert to[0] == pytest.approx(JUMP.takeoff_time, abs=1e-6)
    s = to[1:]
    assert abs(math.degrees(s[3]) - 5.0) < 1.0
    assert abs(s[6] - 3.42) < 0.05
    assert abs(s[2] - 0.79) < 0.01
    stance = (run.modes == WslipMode.STANCE) & (run.times < to[0])
    assert np.all(np.abs(run.inputs[stance, 0]) <= P.wheel_torque_max + 1e-9)
    assert np.all(np.abs(P.K * run.inputs[stance, 1]) <= P.leg_force_max + 1e-9)
    assert np.all(run.ground_forces[stance, 1] >= 0.0)


def test_flight_apex_one_metre(run):
    flight = run.modes == WslipMode.FLIGHT
    assert flight.any()
    apex = run.com[flight, 1].max()
    assert abs(apex - 1.0) < 0.02
    plan = run.flight_plan
    assert plan is not None and plan.t_takeoff == run.takeoff[0]
    assert run.touchdown[0] == pytest.approx(plan.t_touchdown, abs=1e-5)


def test_landing_reaches_steady_rolling(run):
    t_td = run.touchdown[0]
    assert np.isfinite(t_td)
    after = run.times > t_td
    assert np.all(run.modes[after] == WslipMode.STANCE)  # no bounce
    s_to = run.takeoff[1:]
    a = P.m_b / P.M
    v_cmd = s_to[4] + a * (s_to[6] * math.sin(s_to[3]) + s_to[2] * s_to[7] * math.cos(s_to[3]))
    late = run.times >= t_td + 1.5
    assert late.any()
    assert np.all(np.abs(run.states[late, 4] - v_cmd) < 0.05)
    assert np.all(np.abs(np.degrees(run.states[late, 3])) < 1.0)
    stance = run.modes == WslipMode.STANCE
    assert np.all(np.abs(run.inputs[stance, 0]) <= P.wheel_torque_max + 1e-9)
    assert np.all(np.abs(P.K * run.inputs[stance, 1]) <= P.leg_force_max + 1e-9)
