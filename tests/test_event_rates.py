"""Event timing that keeps the jump cheap to simulate, and the fast paths that
must agree with the plain rules (the jump's benchmark).

- The stance planner's target check as a periodic event one plant step after
  each switcher tick replans at the same instant as the per-step check.
- The safety monitor's fast path gives the elementwise rule's bits.
- A reference's sample equals the trajectories' own values (repeated times too).
"""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from wslip_drake.control.references import reference_from_samples
from wslip_drake.safety import EstimateFault, FaultConfig, SafetyMonitor
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.stance_planner_system import StancePlannerSystem
from wslip_drake.wslip.targets import takeoff_target

P = WslipParams()
REST = np.array([0.0, P.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])


class _TargetTicker(LeafSystem):
    """A switcher stand-in: its 500 Hz unrestricted update sets a new target
    (in abstract state) at ``t_switch``; a 1 ms discrete clock makes the 1 ms
    plant steps."""

    def __init__(self, first, second, t_switch):
        super().__init__()
        self._second, self._t_switch = second, t_switch
        self._target = self.DeclareAbstractState(AbstractValue.Make(first))
        self.DeclarePeriodicUnrestrictedUpdateEvent(0.002, 0.0, self._tick)
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(0.001, 0.0, lambda c, d: None)
        self.DeclareAbstractOutputPort(
            "target", lambda: AbstractValue.Make(first),
            lambda c, o: o.set_value(c.get_abstract_state(self._target).get_value()),
            prerequisites_of_calc={self.all_state_ticket()})

    def _tick(self, context, state):
        if context.get_time() >= self._t_switch - 1e-12:
            state.get_mutable_abstract_state(self._target).set_value(self._second)
            return EventStatus.Succeeded()
        return EventStatus.DidNothing()


@pytest.mark.parametrize("periodic", [False, True])
def test_target_check_replans_one_step_after_the_tick(periodic):
    first = takeoff_target(P, 1.0, 0.0, 0.9)
    second = takeoff_target(P, 0.95, 0.0, 0.9)
    builder = DiagramBuilder()
    ticker = builder.AddSystem(_TargetTicker(first, second, t_switch=0.010))
    kwargs = dict(target_check_period=0.002, target_check_offset=0.001) if periodic else {}
    planner = builder.AddSystem(StancePlannerSystem(P, **kwargs))
    builder.Connect(ticker.get_output_port(), planner.get_stance_target_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    planner_context = planner.GetMyContextFromRoot(context)
    planner.get_wslip_state_input_port().FixValue(planner_context, REST)
    simulator.AdvanceTo(0.0305)
    attempt = planner.get_last_attempt(planner_context)
    # The ticker sets the new target at its 10 ms tick; the first step that
    # sees it is the 11 ms plant step (the per-step check's instant).
    assert attempt.target == second
    assert attempt.t_start == pytest.approx(0.011, abs=1e-12)
    # ... and no replan since (the 25 Hz tick at 40 ms is still ahead).
    assert planner.get_flags(planner_context)["n_solves"] == 2


def _elementwise_fault(values, limits):
    """The rule of safety.py written out per element: NaN/inf -> NOT_FINITE;
    beyond a limit -> STATE_ or DISTURBANCE_OUT_OF_RANGE (per group)."""
    fault = 0
    for group, (v, lim) in enumerate(zip(values, limits, strict=True)):
        if v is None:
            continue
        if any(not math.isfinite(x) for x in v):
            fault |= int(EstimateFault.NOT_FINITE)
        elif any(abs(x) > li for x, li in zip(v, lim, strict=True)):
            fault |= int(EstimateFault.STATE_OUT_OF_RANGE if group < 2
                         else EstimateFault.DISTURBANCE_OUT_OF_RANGE)
    return fault


def test_safety_fast_path_gives_the_elementwise_rule():
    c = FaultConfig()
    tilt, inf = math.radians(c.max_tilt_deg), math.inf
    limits = [[inf, inf, inf, tilt, c.max_speed, inf, inf, c.max_tilt_rate],
              [tilt, c.max_tilt_rate, c.max_speed, c.max_yaw_rate],
              [c.max_wheel_disturbance] * 4, [c.max_upper_body_disturbance] * 4]
    monitor = SafetyMonitor(c)
    rng = np.random.default_rng(3)
    specials = [math.nan, math.inf, -math.inf]
    for trial in range(400):
        values = [rng.standard_normal(len(lim)) * rng.choice([0.01, 0.3, 3.0])
                  * np.where(np.isfinite(lim), lim, 1.0) for lim in limits]
        for v, lim in zip(values, limits, strict=True):
            if rng.random() < 0.15:
                v[rng.integers(v.size)] = rng.choice(specials)
            if rng.random() < 0.1:  # exactly at a finite limit: still allowed
                i = rng.integers(v.size)
                if math.isfinite(lim[i]):
                    v[i] = lim[i]
        connected = [True, True, rng.random() < 0.8, rng.random() < 0.8]
        context = monitor.CreateDefaultContext()
        for i, (v, on) in enumerate(zip(values, connected, strict=True)):
            if on:
                monitor.get_input_port(i).FixValue(context, v)
        got = monitor.get_estimate_fault_output_port().Eval(context)[0]
        want = _elementwise_fault(
            [v if on else None for v, on in zip(values, connected, strict=True)], limits)
        assert got == want, (trial, values, connected)


def test_reference_sample_returns_the_trajectories_values():
    times = [0.0, 0.4, 1.0]
    ref = reference_from_samples(times, leg_length=[0.7, 0.6, 0.75],
                                 tilt=[0.0, 0.05, -0.02], forward_speed=[0.0, 0.5, 0.4])
    for t in (0.3, 0.3, 0.7, 0.3, 1.5, 1.5, -0.2):
        s = ref.sample(t)
        tc = min(max(t, 0.0), 1.0)
        inside = 0.0 <= t <= 1.0
        # (The sampling table evaluates the same polynomials by Horner's rule:
        # equal to rounding.)
        assert s.leg_length == pytest.approx(ref.leg_length.value(tc)[0, 0], abs=1e-14)
        assert s.tilt == pytest.approx(ref.tilt.value(tc)[0, 0], abs=1e-14)
        assert s.forward_speed == pytest.approx(ref.forward_speed.value(tc)[0, 0], abs=1e-14)
        rate = ref.leg_length.EvalDerivative(tc, 1)[0, 0] if inside else 0.0
        assert s.leg_length_rate == pytest.approx(rate, abs=1e-13)
