"""The stance planner's target for each phase (paper Remark 1)."""

import math
from collections.abc import Callable

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from wslip_drake.switching.phase_switcher import Phase
from wslip_drake.wslip.plans import PlanKind, StanceTarget

#: A target the stance planner treats as "no plan wanted" (its horizon is over).
IDLE_TARGET = StanceTarget(kind=PlanKind.TAKEOFF, t_end=-math.inf, L=0.79)


class StanceTargetSelector(LeafSystem):
    """The stance planner's mode: the take-off target (set at the jump start)
    in take-off stance, the landing target (set at the estimated touchdown) in
    landing stance, idle otherwise (paper Remark 1).

    .. pydrake_system::

        name: StanceTargetSelector
        input_ports:
        - phase
        - event_times
        - jump (optional)
        - balance_reference (optional)
        output_ports:
        - stance_target

    ``takeoff_target(t_jump, apex, speed)`` returns the TAKEOFF
    :class:`StanceTarget` of a jump started at ``t_jump`` asking for ``apex``
    (NaN: the planned apex) at ``speed`` (NaN: the planned speed), ending at
    its planned take-off time; the apex comes from the switcher's ``jump``
    output, the speed from ``balance_reference`` (live drive commands) at the
    jump start (unconnected: NaN). ``landing_target(t_touchdown, speed)``
    returns the LANDING target (steady rolling at that speed and the standing
    leg length) ending ``landing_horizon`` after the estimated touchdown. The
    output is a pure function of the switcher's state-only outputs; equal
    targets compare equal, so the planner replans only when it changes.
    """

    def __init__(self, takeoff_target: Callable[[float, float, float], StanceTarget],
                 landing_target: Callable[[float, float], StanceTarget]):
        super().__init__()
        self._takeoff_target = takeoff_target
        self._landing_target = landing_target
        self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
        self._event_times = self.DeclareVectorInputPort("event_times", 3)
        self._jump = self.DeclareVectorInputPort("jump", 3)
        self._balance = self.DeclareAbstractInputPort(
            "balance_reference", AbstractValue.Make(None))
        self._target = self.DeclareAbstractOutputPort(
            "stance_target", lambda: AbstractValue.Make(IDLE_TARGET), self._calc_target,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_phase_input_port(self):
        return self._phase

    def get_event_times_input_port(self):
        return self._event_times

    def get_jump_input_port(self):
        return self._jump

    def get_balance_reference_input_port(self):
        return self._balance

    def get_stance_target_output_port(self):
        return self._target

    def _jump_speed(self, context, t_jump: float) -> float:
        """The live command's speed at the jump start (NaN: not live)."""
        if not self._balance.HasValue(context) or not math.isfinite(t_jump):
            return math.nan
        return self._balance.Eval(context).sample(t_jump).forward_speed

    def _calc_target(self, context, output):
        phase = self._phase.Eval(context)
        t_jump, _, t_touchdown = (float(v) for v in self._event_times.Eval(context))
        if phase == Phase.TAKEOFF_STANCE:
            apex = self._jump.Eval(context)[2] if self._jump.HasValue(context) else math.nan
            output.set_value(self._takeoff_target(t_jump, float(apex),
                                                  self._jump_speed(context, t_jump)))
        elif phase == Phase.LANDING_STANCE:
            output.set_value(self._landing_target(t_touchdown,
                                                  self._jump_speed(context, t_jump)))
        else:
            output.set_value(IDLE_TARGET)


