"""The controllers' reference for each phase: the approach, the stance and
flight plans, the balance after landing, and the fallbacks."""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.control.references import ControlMode, TrackingReference
from wslip_drake.switching.phase_switcher import Phase
from wslip_drake.wslip.flight_planner import FlightPlan
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import PlanKind, StancePlan


def reference_from_stance_plan(plan: StancePlan, version: int,
                               yaw_rate: float = 0.0) -> TrackingReference:
    """A stance plan as the controllers' reference (L*, theta*, xdot*, tau_w*),
    turning at a constant ``yaw_rate``."""
    return TrackingReference(
        mode=ControlMode.STANCE, leg_length=plan.L, tilt=plan.theta,
        forward_speed=plan.xdot, yaw_rate=_constant_pp(yaw_rate, plan.t_start, plan.t_end),
        wheel_torque=plan.tau_w, version=version)


def reference_from_flight_plan(plan: FlightPlan, version: int, landing_tilt: float = 0.0,
                               yaw_rate: float = 0.0) -> TrackingReference:
    """A flight plan as the controllers' reference: leg length L_f*, the CoM's
    (constant) horizontal speed, at which the wheels are spun, and a tilt
    that turns smoothly from the take-off tilt to ``landing_tilt`` by 60% of
    the flight and holds it to touchdown. ``yaw_rate``: the jump's (in flight
    only the robot's angular momentum turns it; landing, the wheels take it up).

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
        forward_speed=_constant_pp(cx_dot, t0, t1), yaw_rate=_constant_pp(yaw_rate, t0, t1),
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
        - fallback (optional)
        - balance_reference (optional)
        output_ports:
        - reference

    - BALANCE before the jump: ``approach`` (balance, drive up to speed);
      with ``balance_reference`` connected (live drive commands, a
      :class:`~wslip_drake.switching.drive_command.DriveCommandReference`),
      that reference in BALANCE before and after every jump, and its yaw rate
      at the jump start through the jump's stances and flight;
    - TAKEOFF_STANCE / LANDING_STANCE: the stance plan of that kind (the
      planner keeps the last valid plan; until one of the right kind exists,
      the phase's fallback: ``approach`` for take-off, ``after`` for landing;
      a plan must have met the limits, ``diagnostics.success``; the planner
      publishes no failed plan, an empty placeholder before its first success);
    - FLIGHT: the flight plan (while none exists, the last stance plan's
      terminal values are held by the controllers' end-of-plan rule);
    - BALANCE after the jump: ``after`` (roll at the commanded speed at the
      standing leg length);
    - BALANCE after a fallback (the switcher's ``fallback`` = (time, phase
      left) is finite: a fault, a lost or aborted take-off): from the
      reference of the phase left, at the fallback time, a cubic blend over
      ``fallback_duration`` to standing still at ``standing_leg_length``
      (tilt, speed, yaw rate and wheel torque to zero), continuous in value
      and rate, held after.

    The output is a pure function of the inputs (phase and fallback from the
    switcher's state, plans from the planners' state); its ``version`` changes
    exactly when the selected plan changes, which is what the TV-LQR keys its
    gain recomputation on.
    """

    def __init__(self, approach: TrackingReference, after: TrackingReference,
                 landing_tilt: float = 0.0, *, standing_leg_length: float | None = None,
                 fallback_duration: float = 1.0):
        """``standing_leg_length`` (default: ``after``'s leg length) and
        ``fallback_duration`` [s] shape the fallback's return to standing."""
        super().__init__()
        self._approach, self._after = approach, after
        self._landing_tilt = landing_tilt
        self._standing_L = (float(after.sample(after.t_start).leg_length)
                            if standing_leg_length is None else float(standing_leg_length))
        self._fallback_duration = float(fallback_duration)
        self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
        self._event_times = self.DeclareVectorInputPort("event_times", 3)
        self._stance_plan = self.DeclareAbstractInputPort(
            "stance_plan", AbstractValue.Make(StancePlan.placeholder(WslipParams())))
        self._flight_plan = self.DeclareAbstractInputPort(
            "flight_plan", AbstractValue.Make(None))
        self._fallback = self.DeclareVectorInputPort("fallback", 2)
        self._balance = self.DeclareAbstractInputPort(
            "balance_reference", AbstractValue.Make(approach))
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

    def get_fallback_input_port(self):
        return self._fallback

    def get_balance_reference_input_port(self):
        return self._balance

    def get_reference_output_port(self):
        return self._reference

    @staticmethod
    def _version(phase: Phase, t_start: float) -> int:
        """A number unique to (phase, plan start time in ms); the constant
        references keep their own small versions (0, 1), a fallback ends in 9."""
        return 10 + 10 * int(round(1e3 * t_start)) + int(phase)

    def _phase_reference(self, context, phase: Phase) -> TrackingReference:
        """The reference of ``phase`` without a fallback."""
        live = self._balance.HasValue(context)
        balance = self._balance.Eval(context) if live else None
        t_jump = float(self._event_times.Eval(context)[0])
        yaw_rate = balance.sample(t_jump).yaw_rate if live and math.isfinite(t_jump) else 0.0
        ref = balance if live else self._after
        if phase == Phase.BALANCE:
            # Live: the drive commands. Before the jump started: the approach;
            # after it: roll on.
            if not live:
                ref = self._after if math.isfinite(t_jump) else self._approach
        elif phase in (Phase.TAKEOFF_STANCE, Phase.LANDING_STANCE):
            plan = self._stance_plan.Eval(context)
            kind = PlanKind.TAKEOFF if phase == Phase.TAKEOFF_STANCE else PlanKind.LANDING
            # Only a plan that met the limits (a failed landing attempt asks for
            # any wheel torque, seen: 100 N m after a hard landing, which the
            # controllers would chase into a fall). The planner publishes none.
            usable = not plan.is_empty and plan.kind == kind and plan.diagnostics.success
            if usable:
                ref = reference_from_stance_plan(plan, self._version(phase, plan.t_start),
                                                 yaw_rate)
            elif phase == Phase.TAKEOFF_STANCE:
                ref = balance if live else self._approach
        elif phase == Phase.FLIGHT:
            plan = self._flight_plan.Eval(context)
            stance = self._stance_plan.Eval(context)
            if plan is not None:
                ref = reference_from_flight_plan(plan, self._version(phase, plan.t_takeoff),
                                                 self._landing_tilt, yaw_rate)
            elif not stance.is_empty:
                ref = reference_from_stance_plan(stance, self._version(phase, stance.t_start),
                                                 yaw_rate)
        return ref

    def fallback_reference(self, previous: TrackingReference, t_fallback: float,
                           version: int) -> TrackingReference:
        """From ``previous`` at ``t_fallback`` to standing still: per channel a
        cubic Hermite segment from the previous value and rate to (target, 0)
        over ``fallback_duration``, then held."""
        p = previous.sample(t_fallback)
        t0, t1 = t_fallback, t_fallback + self._fallback_duration

        def blend(value, rate, target):
            if not (math.isfinite(value) and math.isfinite(rate)):
                value, rate = target, 0.0  # (a reference is finite; a guard)
            return PiecewisePolynomial.CubicHermite(
                [t0, t1], np.array([[value, target]]), np.array([[rate, 0.0]]))

        return TrackingReference(
            mode=ControlMode.STANCE,
            leg_length=blend(p.leg_length, p.leg_length_rate, self._standing_L),
            tilt=blend(p.tilt, p.tilt_rate, 0.0),
            forward_speed=blend(p.forward_speed, p.forward_accel, 0.0),
            yaw_rate=blend(p.yaw_rate, 0.0, 0.0),
            wheel_torque=blend(p.wheel_torque, 0.0, 0.0),
            version=version)

    def _calc_reference(self, context, output):
        phase = self._phase.Eval(context)
        if phase == Phase.BALANCE and self._fallback.HasValue(context):
            t_fallback, left = self._fallback.Eval(context)
            if not math.isnan(t_fallback):
                previous = self._phase_reference(context, Phase(int(left)))
                version = 10 * int(round(1e3 * t_fallback)) + 19
                output.set_value(self.fallback_reference(previous, t_fallback, version))
                return
        output.set_value(self._phase_reference(context, phase))

