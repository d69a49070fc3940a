"""The phase switcher: balance -> take-off stance -> flight -> landing stance -> balance.

Paper Sec. II (Fig. control framework) and Sec. VI-C. The switcher decides the
phase from quantities a real robot estimates, never from the simulator's
contact results:

- **take-off**: at the planned take-off time (within ``takeoff_early`` before
  it) *and* the estimated wheel load has dropped below
  ``takeoff_load_threshold`` (the leg no longer pushes on the ground) or the
  wheel point already rises faster than ``takeoff_rise_speed``. If no lift-off
  is seen within ``takeoff_window`` after the planned time, the take-off is
  lost: back to BALANCE, with the fault recorded.
- **touchdown**: the paper's rule, the wheel's vertical velocity reset to zero
  within 0.05 m/s. Because that velocity is also near zero at take-off and at
  the wheel's apex, the rule is armed only once the wheel point has clearly
  been falling (below ``touchdown_arm_speed``, -0.3 m/s); then |zdot| <
  ``touchdown_speed_tol`` held for ``touchdown_hold_ticks`` ticks, or (second
  cue) the estimated wheel load above ``touchdown_load_threshold`` for as many
  ticks, is a touchdown. Touchdowns earlier or later than planned are both
  handled: nothing here depends on the planned touchdown time.
- **landing -> balance**: ``landing_duration`` after touchdown.
- an ``abort`` input (a planner or controller fault) during take-off stance
  returns to BALANCE and records the fault.

State: the phase is an :class:`Phase` in abstract state; times, the arming
flag and tick counters are discrete state. Updated by a 500 Hz periodic
unrestricted event (the abstract state is one small Enum, cheap to copy).
"""

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.control.references import ControlMode, TrackingReference
from wslip_drake.wslip.flight_planner import FlightPlan
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import PlanKind, StancePlan, StanceTarget


class Phase(enum.IntEnum):
    """The jump's phases, in order."""

    BALANCE = 0
    TAKEOFF_STANCE = 1
    FLIGHT = 2
    LANDING_STANCE = 3


class Fault(enum.IntFlag):
    """What went wrong (bits of the ``faults`` output)."""

    NONE = 0
    TAKEOFF_LOST = 1  # no lift-off within the window after the planned time
    ABORTED = 2  # the abort input was raised during take-off stance


@dataclass
class PhaseSwitcherConfig:
    """When the switcher changes phase."""

    # Time at which the take-off stance (crouch and push) starts [s].
    jump_start_time: float = bounded(1.0, 0.0, None)
    # Planned duration of the take-off stance [s]; take-off is planned at
    # jump_start_time + takeoff_horizon.
    takeoff_horizon: float = bounded(0.9, 0.1, 5.0)
    # Lift-off is accepted this long before the planned take-off time [s].
    takeoff_early: float = bounded(0.02, 0.0, 0.5)
    # Without lift-off this long after the planned time, the take-off is lost [s].
    takeoff_window: float = bounded(0.15, 0.0, 2.0, lo_open=True)
    # Estimated wheel load below which the wheels have lost the ground [N].
    takeoff_load_threshold: float = bounded(15.0, 0.0, None)
    # A wheel-point rise faster than this also confirms lift-off [m/s].
    takeoff_rise_speed: float = bounded(0.3, 0.0, None, lo_open=True)
    # The touchdown rule is armed once the wheel point falls faster than this [m/s] (< 0).
    touchdown_arm_speed: float = bounded(-0.3, None, 0.0, hi_open=True)
    # |wheel vertical velocity| below this counts as reset to zero [m/s] (paper: 0.05).
    touchdown_speed_tol: float = bounded(0.05, 0.0, None, lo_open=True)
    # Consecutive ticks a touchdown cue must hold.
    touchdown_hold_ticks: int = bounded(3, 1, 100)
    # Estimated wheel load above this is the second touchdown cue [N] ...
    touchdown_load_threshold: float = bounded(60.0, 0.0, None, lo_open=True)
    # ... when |wheel vertical velocity| is also below this [m/s]: in flight the
    # legs' own motion loads the joints too (a falling wheel is not landed).
    touchdown_load_speed_tol: float = bounded(0.3, 0.0, None, lo_open=True)
    # Duration of the landing stance before balancing again [s].
    landing_duration: float = bounded(0.8, 0.05, 10.0)
    # Update period [s] (500 Hz, the controllers' rate).
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)

    @property
    def takeoff_time(self) -> float:
        """The planned take-off time [s]."""
        return self.jump_start_time + self.takeoff_horizon

    def validate(self, path: str) -> None:
        if self.takeoff_early >= self.takeoff_horizon:
            name = f"{path}.takeoff_early" if path else "takeoff_early"
            raise ConfigError(f"{name}: must be smaller than takeoff_horizon "
                              f"({self.takeoff_horizon:g} s)")


# Discrete state layout.
_PHASE_START, _T_JUMP, _T_TAKEOFF, _T_TOUCHDOWN, _ARMED, _HOLD, _JUMP_DONE, _FAULTS = range(8)
_TAKEOFF_STATE = slice(8, 16)  # the W-SLIP state latched at take-off
_N_STATE = 16


class PhaseSwitcher(LeafSystem):
    """Selects the phase of the jump from estimated quantities.

    .. pydrake_system::

        name: PhaseSwitcher
        input_ports:
        - wslip_state
        - wheel_load
        - abort (optional)
        output_ports:
        - phase
        - phase_index
        - event_times
        - takeoff_state
        - faults

    - ``wslip_state`` (8): (x, z, L, theta, xdot, zdot, Ldot, thetadot); the
      switcher uses zdot, the wheel point's vertical velocity.
    - ``wheel_load`` (1): the estimated ground normal force on both wheels [N].
    - ``abort`` (1): nonzero aborts a take-off (unconnected: never).
    - ``phase``: the :class:`Phase` (abstract); ``phase_index`` (1) the same
      as a number, for loggers.
    - ``event_times`` (3): (take-off stance start, take-off, touchdown) times
      [s], NaN until they happen.
    - ``takeoff_state`` (9): (take-off time, W-SLIP state at take-off), NaN
      before the take-off; a new take-off time triggers the flight planner.
    - ``faults`` (1): the :class:`Fault` bits so far.

    All outputs depend only on the switcher's state.
    """

    def __init__(self, config: PhaseSwitcherConfig | None = None):
        super().__init__()
        self._config = config = config or PhaseSwitcherConfig()
        self._wslip_state = self.DeclareVectorInputPort("wslip_state", 8)
        self._wheel_load = self.DeclareVectorInputPort("wheel_load", 1)
        self._abort = self.DeclareVectorInputPort("abort", 1)
        self._phase_state = self.DeclareAbstractState(AbstractValue.Make(Phase.BALANCE))
        initial = np.full(_N_STATE, np.nan)
        initial[[_PHASE_START, _ARMED, _HOLD, _JUMP_DONE, _FAULTS]] = [0, 0, 0, 0, 0]
        self._times = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)
        state_ticket = {self.all_state_ticket()}
        self._phase = self.DeclareAbstractOutputPort(
            "phase", lambda: AbstractValue.Make(Phase.BALANCE), self._calc_phase,
            prerequisites_of_calc={self.abstract_state_ticket(self._phase_state)})
        self._phase_index = self.DeclareVectorOutputPort(
            "phase_index", BasicVector(1), self._calc_phase_index,
            prerequisites_of_calc={self.abstract_state_ticket(self._phase_state)})
        self._event_times = self.DeclareVectorOutputPort(
            "event_times", BasicVector(3), self._calc_event_times,
            prerequisites_of_calc=state_ticket)
        self._takeoff_state = self.DeclareVectorOutputPort(
            "takeoff_state", BasicVector(9), self._calc_takeoff_state,
            prerequisites_of_calc=state_ticket)
        self._faults = self.DeclareVectorOutputPort(
            "faults", BasicVector(1), self._calc_faults, prerequisites_of_calc=state_ticket)

    # Port getters.
    def get_wslip_state_input_port(self):
        return self._wslip_state

    def get_wheel_load_input_port(self):
        return self._wheel_load

    def get_abort_input_port(self):
        return self._abort

    def get_phase_output_port(self):
        return self._phase

    def get_phase_index_output_port(self):
        return self._phase_index

    def get_event_times_output_port(self):
        return self._event_times

    def get_takeoff_state_output_port(self):
        return self._takeoff_state

    def get_faults_output_port(self):
        return self._faults

    @property
    def config(self) -> PhaseSwitcherConfig:
        return self._config

    def _update(self, context, state):
        c = self._config
        t = context.get_time()
        phase = context.get_abstract_state(self._phase_state).get_value()
        s = context.get_discrete_state(self._times).get_value().copy()
        wslip = self._wslip_state.Eval(context)
        zdot = float(wslip[5])
        load = float(self._wheel_load.Eval(context)[0])
        abort = self._abort.HasValue(context) and self._abort.Eval(context)[0] != 0.0
        new_phase = phase

        if phase == Phase.BALANCE:
            if s[_JUMP_DONE] == 0 and t >= c.jump_start_time - 1e-9:
                new_phase, s[_T_JUMP] = Phase.TAKEOFF_STANCE, t
        elif phase == Phase.TAKEOFF_STANCE:
            lifted = load < c.takeoff_load_threshold or zdot > c.takeoff_rise_speed
            if abort:
                new_phase, s[_FAULTS] = Phase.BALANCE, int(s[_FAULTS]) | Fault.ABORTED
                s[_JUMP_DONE] = 1
            elif t >= c.takeoff_time - c.takeoff_early and lifted:
                new_phase, s[_T_TAKEOFF] = Phase.FLIGHT, t
                s[_TAKEOFF_STATE] = wslip
                s[_ARMED], s[_HOLD] = 0, 0
            elif t > c.takeoff_time + c.takeoff_window:
                new_phase, s[_FAULTS] = Phase.BALANCE, int(s[_FAULTS]) | Fault.TAKEOFF_LOST
                s[_JUMP_DONE] = 1
        elif phase == Phase.FLIGHT:
            if zdot < c.touchdown_arm_speed:
                s[_ARMED] = 1
            if s[_ARMED]:
                cue = abs(zdot) < c.touchdown_speed_tol or (
                    load > c.touchdown_load_threshold
                    and abs(zdot) < c.touchdown_load_speed_tol)
                s[_HOLD] = s[_HOLD] + 1 if cue else 0
                if s[_HOLD] >= c.touchdown_hold_ticks:
                    new_phase, s[_T_TOUCHDOWN] = Phase.LANDING_STANCE, t
        elif phase == Phase.LANDING_STANCE:
            if t >= s[_T_TOUCHDOWN] + c.landing_duration - 1e-9:
                new_phase, s[_JUMP_DONE] = Phase.BALANCE, 1

        if new_phase != phase:
            s[_PHASE_START] = t
        state.get_mutable_abstract_state(int(self._phase_state)).set_value(new_phase)
        state.get_mutable_discrete_state(self._times).SetFromVector(s)
        return EventStatus.Succeeded()

    def _calc_phase(self, context, output):
        output.set_value(context.get_abstract_state(self._phase_state).get_value())

    def _calc_phase_index(self, context, output):
        output.SetAtIndex(0, float(context.get_abstract_state(self._phase_state).get_value()))

    def _calc_event_times(self, context, output):
        s = context.get_discrete_state(self._times).get_value()
        output.SetFromVector([s[_T_JUMP], s[_T_TAKEOFF], s[_T_TOUCHDOWN]])

    def _calc_takeoff_state(self, context, output):
        s = context.get_discrete_state(self._times).get_value()
        output.SetFromVector(np.concatenate([[s[_T_TAKEOFF]], s[_TAKEOFF_STATE]]))

    def _calc_faults(self, context, output):
        output.SetAtIndex(0, float(context.get_discrete_state(self._times).get_value()[_FAULTS]))


# ---------------------------------------------------------------------------
# What the phase selects: the stance planner's target and the controllers'
# reference.

#: A target the stance planner treats as "no plan wanted" (its horizon is over).
IDLE_TARGET = StanceTarget(kind=PlanKind.TAKEOFF, t_end=-math.inf, L=0.79)


class StanceTargetSelector(LeafSystem):
    """The stance planner's mode: the take-off target in take-off stance, the
    landing target (set at the estimated touchdown) in landing stance, idle
    otherwise (paper Remark 1).

    .. pydrake_system::

        name: StanceTargetSelector
        input_ports:
        - phase
        - event_times
        output_ports:
        - stance_target

    ``takeoff_target`` is a TAKEOFF :class:`StanceTarget` ending at the
    planned take-off time; ``landing_target(t_touchdown)`` returns the
    LANDING target (steady rolling at the commanded speed and standing leg
    length) ending ``landing_horizon`` after the estimated touchdown. The
    output is a pure function of the switcher's state-only outputs; equal
    targets compare equal, so the planner replans only when it changes.
    """

    def __init__(self, takeoff_target: StanceTarget,
                 landing_target: Callable[[float], StanceTarget]):
        super().__init__()
        self._takeoff_target = takeoff_target
        self._landing_target = landing_target
        self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
        self._event_times = self.DeclareVectorInputPort("event_times", 3)
        self._target = self.DeclareAbstractOutputPort(
            "stance_target", lambda: AbstractValue.Make(IDLE_TARGET), self._calc_target,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_phase_input_port(self):
        return self._phase

    def get_event_times_input_port(self):
        return self._event_times

    def get_stance_target_output_port(self):
        return self._target

    def _calc_target(self, context, output):
        phase = self._phase.Eval(context)
        if phase == Phase.TAKEOFF_STANCE:
            output.set_value(self._takeoff_target)
        elif phase == Phase.LANDING_STANCE:
            output.set_value(self._landing_target(float(self._event_times.Eval(context)[2])))
        else:
            output.set_value(IDLE_TARGET)


def reference_from_stance_plan(plan: StancePlan, version: int) -> TrackingReference:
    """A stance plan as the controllers' reference (L*, theta*, xdot*, tau_w*)."""
    return TrackingReference(
        mode=ControlMode.STANCE, leg_length=plan.L, tilt=plan.theta,
        forward_speed=plan.xdot, yaw_rate=_constant_pp(0.0, plan.t_start, plan.t_end),
        wheel_torque=plan.tau_w, version=version)


def reference_from_flight_plan(plan: FlightPlan, version: int,
                               landing_tilt: float = 0.0) -> TrackingReference:
    """A flight plan as the controllers' reference: leg length L_f*, the CoM's
    (constant) horizontal speed, at which the wheels are spun, and a tilt
    that turns smoothly from the take-off tilt to ``landing_tilt`` by 60% of
    the flight and holds it to touchdown.

    The tilt departs from the template on purpose: the W-SLIP's theta(t) in
    flight follows from its angular momentum with the small inertia m_b m_w /
    M L^2 (it spins by tens of degrees as the leg retracts), while the robot's
    hips can swing its legs against the heavy torso and place the wheels for
    the landing.
    """
    t0, t1 = plan.t_takeoff, plan.t_touchdown
    cx_dot = float(plan.com.EvalDerivative(t0, 1)[0, 0])
    theta0 = float(plan.theta.value(t0)[0, 0])
    tilt = PiecewisePolynomial.CubicHermite(
        [t0, t0 + 0.6 * (t1 - t0), t1], np.array([[theta0, landing_tilt, landing_tilt]]),
        np.zeros((1, 3)))
    return TrackingReference(
        mode=ControlMode.FLIGHT, leg_length=plan.leg_length, tilt=tilt,
        forward_speed=_constant_pp(cx_dot, t0, t1), yaw_rate=_constant_pp(0.0, t0, t1),
        wheel_torque=_constant_pp(0.0, t0, t1), version=version)


def _constant_pp(value: float, t0: float, t1: float) -> PiecewisePolynomial:
    return PiecewisePolynomial.ZeroOrderHold([t0, max(t1, t0 + 1e-6)],
                                             np.array([[value, value]]))


class ReferenceSelector(LeafSystem):
    """The controllers' mode and reference for each phase.

    .. pydrake_system::

        name: ReferenceSelector
        input_ports:
        - phase
        - event_times
        - stance_plan
        - flight_plan
        output_ports:
        - reference

    - BALANCE before the jump: ``approach`` (balance, drive up to speed);
    - TAKEOFF_STANCE / LANDING_STANCE: the stance plan of that kind (the
      planner keeps the last valid plan; until one of the right kind exists,
      the phase's fallback: ``approach`` for take-off, ``after`` for landing;
      a landing plan must have met the limits, ``diagnostics.success``);
    - FLIGHT: the flight plan (while none exists, the last stance plan's
      terminal values are held by the controllers' end-of-plan rule);
    - BALANCE after the jump (or after a lost take-off): ``after`` (roll at
      the commanded speed at the standing leg length).

    The output is a pure function of the inputs (phase from the switcher's
    state, plans from the planners' state); its ``version`` changes exactly
    when the selected plan changes, which is what the TV-LQR keys its gain
    recomputation on.
    """

    def __init__(self, approach: TrackingReference, after: TrackingReference,
                 landing_tilt: float = 0.0):
        super().__init__()
        self._approach, self._after = approach, after
        self._landing_tilt = landing_tilt
        self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
        self._event_times = self.DeclareVectorInputPort("event_times", 3)
        self._stance_plan = self.DeclareAbstractInputPort(
            "stance_plan", AbstractValue.Make(StancePlan.placeholder(WslipParams())))
        self._flight_plan = self.DeclareAbstractInputPort(
            "flight_plan", AbstractValue.Make(None))
        self._reference = self.DeclareAbstractOutputPort(
            "reference", lambda: AbstractValue.Make(approach), self._calc_reference,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_phase_input_port(self):
        return self._phase

    def get_event_times_input_port(self):
        return self._event_times

    def get_stance_plan_input_port(self):
        return self._stance_plan

    def get_flight_plan_input_port(self):
        return self._flight_plan

    def get_reference_output_port(self):
        return self._reference

    @staticmethod
    def _version(phase: Phase, t_start: float) -> int:
        """A number unique to (phase, plan start time in ms); the constant
        references keep their own small versions (0, 1)."""
        return 10 + 10 * int(round(1e3 * t_start)) + int(phase)

    def _calc_reference(self, context, output):
        phase = self._phase.Eval(context)
        ref = self._after
        if phase == Phase.BALANCE:
            # Before the jump started: the approach; after it: roll on.
            jump_started = not math.isnan(self._event_times.Eval(context)[0])
            ref = self._after if jump_started else self._approach
        elif phase in (Phase.TAKEOFF_STANCE, Phase.LANDING_STANCE):
            plan = self._stance_plan.Eval(context)
            kind = PlanKind.TAKEOFF if phase == Phase.TAKEOFF_STANCE else PlanKind.LANDING
            # A landing plan only if it met the limits: the planner publishes its
            # latest attempt while it has no valid plan at all, and a failed
            # landing attempt asks for any wheel torque (seen: 100 N m after a
            # hard landing), which the controllers would chase into a fall.
            usable = not plan.is_empty and plan.kind == kind and (
                phase == Phase.TAKEOFF_STANCE or plan.diagnostics.success)
            if usable:
                ref = reference_from_stance_plan(plan, self._version(phase, plan.t_start))
            elif phase == Phase.TAKEOFF_STANCE:
                ref = self._approach
        elif phase == Phase.FLIGHT:
            plan = self._flight_plan.Eval(context)
            if plan is not None:
                ref = reference_from_flight_plan(plan, self._version(phase, plan.t_takeoff),
                                                 self._landing_tilt)
            else:
                stance = self._stance_plan.Eval(context)
                ref = reference_from_stance_plan(stance, self._version(phase, stance.t_start))
        output.set_value(ref)
