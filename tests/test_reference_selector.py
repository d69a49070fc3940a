"""What the phase selects: the planner's target, the controllers' reference,
and the take-off record that triggers the flight planner."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from wslip_drake.control.references import (
    ControlMode,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.switching import (
    IDLE_TARGET,
    Phase,
    PhaseSwitcher,
    PhaseSwitcherConfig,
    ReferenceSelector,
    StanceTargetSelector,
)
from wslip_drake.wslip.flight_planner import FlightPlannerConfig, plan_flight
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import PlanKind, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner
from wslip_drake.wslip.targets import landing_target, takeoff_target

P = WslipParams()
TAKEOFF = takeoff_target(P, 1.0, 0.0, 0.9)


def _landing(t_td, speed=math.nan):
    return landing_target(P, 0.5 if math.isnan(speed) else speed, t_td + 0.8, 0.72)


@pytest.mark.parametrize("phase, expected", [
    (Phase.BALANCE, IDLE_TARGET), (Phase.TAKEOFF_STANCE, TAKEOFF), (Phase.FLIGHT, IDLE_TARGET),
    (Phase.LANDING_STANCE, _landing(1.7)),
])
def test_target_per_phase(phase, expected):
    asked = []

    def takeoff(t_jump, apex, speed):
        asked.append((t_jump, apex, speed))
        return TAKEOFF

    selector = StanceTargetSelector(takeoff, _landing)
    context = selector.CreateDefaultContext()
    selector.get_phase_input_port().FixValue(context, AbstractValue.Make(phase))
    selector.get_event_times_input_port().FixValue(context, [0.25, 0.9, 1.7])
    target = selector.get_stance_target_output_port().Eval(context)
    assert target == expected
    if phase == Phase.LANDING_STANCE:
        assert target.kind == PlanKind.LANDING and target.t_end == pytest.approx(2.5)
    if phase == Phase.TAKEOFF_STANCE:
        # The target of the jump started at event_times[0], with the switcher's apex.
        assert asked[0][0] == 0.25 and math.isnan(asked[0][1]) and math.isnan(asked[0][2])
        selector.get_jump_input_port().FixValue(context, [2.0, 0.0, 0.95])
        selector.get_stance_target_output_port().Eval(context)
        assert asked[-1][:2] == (0.25, 0.95)
        # Live drive commands: the speed of the balance reference at the jump start.
        live = reference_from_samples([0.0, 0.25, 0.5], leg_length=[0.72] * 3,
                                      forward_speed=[0.0, 0.6, 0.0])
        selector.get_balance_reference_input_port().FixValue(context, AbstractValue.Make(live))
        selector.get_stance_target_output_port().Eval(context)
        assert asked[-1] == (0.25, 0.95, pytest.approx(0.6))
    if phase == Phase.LANDING_STANCE:
        live = constant_reference(leg_length=0.72, forward_speed=-0.4)
        selector.get_balance_reference_input_port().FixValue(context, AbstractValue.Make(live))
        assert selector.get_stance_target_output_port().Eval(context).v == pytest.approx(-0.4)


@pytest.fixture(scope="module")
def plans():
    planner = StancePlanner(P)
    state = np.array([0.0, P.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
    takeoff = planner.plan(0.0, state, TAKEOFF)
    landing = planner.plan(2.0, state, StanceTarget(kind=PlanKind.LANDING, t_end=2.8, L=0.72))
    end = takeoff.state(takeoff.t_end)
    flight = plan_flight(P, FlightPlannerConfig(), end, takeoff.t_end)
    return takeoff, landing, flight


def _reference(phase, stance_plan, flight_plan, jump_started=True):
    approach = constant_reference(leg_length=0.7, forward_speed=0.3, version=0)
    after = constant_reference(leg_length=0.72, forward_speed=0.5, version=1)
    selector = ReferenceSelector(approach, after)
    context = selector.CreateDefaultContext()
    selector.get_phase_input_port().FixValue(context, AbstractValue.Make(phase))
    selector.get_event_times_input_port().FixValue(
        context, [0.0 if jump_started else math.nan, math.nan, math.nan])
    selector.get_stance_plan_input_port().FixValue(context, AbstractValue.Make(stance_plan))
    selector.get_flight_plan_input_port().FixValue(context, AbstractValue.Make(flight_plan))
    return selector.get_reference_output_port().Eval(context)


def test_reference_per_phase(plans):
    takeoff, landing, flight = plans
    # Before the jump: the approach; after it: roll on at the commanded speed.
    assert _reference(Phase.BALANCE, takeoff, None, jump_started=False).version == 0
    assert _reference(Phase.BALANCE, takeoff, None).sample(5.0).forward_speed == 0.5
    # Take-off stance follows the plan: the reference at t is the plan at t.
    ref = _reference(Phase.TAKEOFF_STANCE, takeoff, None)
    assert ref.mode == ControlMode.STANCE
    for t in (0.1, 0.5, 0.85):
        y = takeoff.flat_outputs(t)
        assert ref.sample(t).leg_length == pytest.approx(y[0], abs=1e-9)
        assert ref.sample(t).tilt == pytest.approx(y[3], abs=1e-9)
    # A landing phase with only a take-off plan at hand falls back to "after".
    assert _reference(Phase.LANDING_STANCE, takeoff, None).version == 1
    ref = _reference(Phase.LANDING_STANCE, landing, None)
    assert ref.sample(2.8).leg_length == pytest.approx(0.72, abs=2e-3)
    # Flight: the flight plan's leg length, the flight mode, the CoM's speed.
    ref = _reference(Phase.FLIGHT, takeoff, flight)
    assert ref.mode == ControlMode.FLIGHT
    t_mid = 0.5 * (flight.t_takeoff + flight.t_touchdown)
    assert ref.sample(t_mid).leg_length == pytest.approx(
        float(flight.leg_length.value(t_mid)[0, 0]), abs=1e-9)
    cx_dot = float(flight.com.EvalDerivative(t_mid, 1)[0, 0])
    assert ref.sample(t_mid).forward_speed == pytest.approx(cx_dot, abs=1e-6)
    # Versions differ between plans (the TV-LQR recomputes its gains on them).
    versions = {_reference(p, s, f).version for p, s, f in (
        (Phase.TAKEOFF_STANCE, takeoff, None), (Phase.LANDING_STANCE, landing, None),
        (Phase.FLIGHT, takeoff, flight))}
    assert len(versions) == 3


def test_switcher_latches_the_takeoff_state():
    config = PhaseSwitcherConfig(jump_start_time=0.1, takeoff_horizon=0.3)
    switcher = PhaseSwitcher(config)
    context = switcher.CreateDefaultContext()
    sim = Simulator(switcher, context)
    x = np.arange(8.0) / 100.0  # (a small tilt and rate: no fall detected)
    x[5] = 0.0  # wheel not rising (zdot)
    switcher.get_wheel_load_input_port().FixValue(context, [100.0])
    switcher.get_wslip_state_input_port().FixValue(context, x)
    sim.AdvanceTo(0.39)
    assert np.all(np.isnan(switcher.get_takeoff_state_output_port().Eval(context)))
    x_to = x.copy()
    x_to[5] = 1.0  # the wheel rises: lift-off
    switcher.get_wslip_state_input_port().FixValue(context, x_to)
    switcher.get_wheel_load_input_port().FixValue(context, [0.0])
    sim.AdvanceTo(0.405)
    record = switcher.get_takeoff_state_output_port().Eval(context)
    assert record[0] == pytest.approx(0.39, abs=1e-9)  # the first tick that sees the lift-off
    np.testing.assert_array_equal(record[1:], x_to)
    # Later states do not overwrite it.
    switcher.get_wslip_state_input_port().FixValue(context, -x_to)
    sim.AdvanceTo(0.45)
    np.testing.assert_array_equal(switcher.get_takeoff_state_output_port().Eval(context)[1:],
                                  x_to)
