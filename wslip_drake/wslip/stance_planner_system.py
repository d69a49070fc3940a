"""The receding-horizon stance planner as a Drake system (paper Sec. III-B, 25 Hz).

``StancePlannerSystem(params=None, config=None, default_target=None, *,
fail_from=None, fail_until=math.inf, publish_failed_attempts=True,
target_check_period=None, target_check_offset=0.0)`` (LeafSystem)
    Input ports:
      ``wslip_state``   vector(8): measured (x, z, L, theta, xdot, zdot, Ldot, thetadot).
      ``stance_target`` abstract ``StanceTarget``; if unconnected/unfixed the
                        constructor's ``default_target`` is used (None: idle).
    Output ports:
      ``stance_plan``   abstract ``StancePlan``: the last *valid* plan. Before any
                        success: with ``publish_failed_attempts`` (default) the
                        latest failed attempt, a best effort (the template
                        closed loop of closed_loop.py and its region of
                        attraction rely on it: from theta0 = +-30 deg the
                        first plans fail, and following them still reaches
                        the take-off); without it (the robot's jump diagram)
                        an empty placeholder (``is_empty``, zero inputs,
                        ``success`` False; its message names the last
                        failure), which the consumers ignore. Depends on
                        abstract state only.
      ``wslip_input``   vector(2) (tau_w, dL) = plan.inputs(t), saturated at
                        +-wheel_torque_max and +-u_L_max. Depends on time and
                        abstract state only (no feedthrough from ``wslip_state``).
      ``status``        vector(5) (consecutive_failures, last_success_time [s],
                        NaN before any; last_attempt_time [s]; last_attempt_kind
                        0 none / 1 take-off / 2 landing; last_attempt_injected):
                        what a phase switcher needs to judge whether the plan
                        can still be trusted.
                        Depends on discrete state only.
    State: abstract [plan, last_attempt]; discrete flags vector FLAG_NAMES
      (has_valid_plan, replanning_active, last_attempt_ok, n_solves, n_failures,
      consecutive_failures, last_success_time, last_attempt_time,
      last_attempt_kind, last_attempt_injected).
    Fault injection (tests of the fallbacks, ``faults.planner_fail_from``):
      every solve at a time in [fail_from, fail_until) reports failure as a
      failed QP would (``success`` False, ``binding_limit`` "injected", the
      message starts with "injected failure").
    Events: initialization (first plan), periodic unrestricted update every
      ``config.replan_period`` (receding horizon toward the fixed ``t_end``;
      no replanning once fewer than ``config.min_remaining_horizon`` remain),
      and, if ``config.replan_on_target_change``, a check that replans at once
      when the ``stance_target`` value changes (e.g. a landing target set at
      touchdown by a phase switcher): at every simulator step, or, with
      ``target_check_period``, a periodic unrestricted update at that period
      and ``target_check_offset`` (for a target that can only change at the
      ticks of a periodic system: its period, offset by one step after them,
      so the check sees each new target at the first step that can).
    Getters: get_wslip_state_input_port(), get_stance_target_input_port(),
      get_stance_plan_output_port(), get_wslip_input_output_port(),
      get_status_output_port(), get_plan(context), get_last_attempt(context),
      get_flags(context), planner.
"""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import PlanKind, StancePlan, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerConfig

FLAG_NAMES = ("has_valid_plan", "replanning_active", "last_attempt_ok", "n_solves", "n_failures",
              "consecutive_failures", "last_success_time", "last_attempt_time",
              "last_attempt_kind", "last_attempt_injected")
#: The flags on the ``status`` output, in order.
STATUS_NAMES = FLAG_NAMES[5:]
#: ``last_attempt_kind`` values: no attempt yet, take-off, landing.
KIND_CODES = {None: 0.0, PlanKind.TAKEOFF: 1.0, PlanKind.LANDING: 2.0}
#: ``binding_limit`` of an injected failure.
INJECTED = "injected"
_REPLANNING_ACTIVE = FLAG_NAMES.index("replanning_active")



class StancePlannerSystem(LeafSystem):
    """Receding-horizon stance planner at 25 Hz; see the module docstring."""

    def __init__(self, params: WslipParams | None = None,
                 config: StancePlannerConfig | None = None,
                 default_target: StanceTarget | None = None, *,
                 fail_from: float | None = None, fail_until: float = math.inf,
                 publish_failed_attempts: bool = True,
                 target_check_period: float | None = None,
                 target_check_offset: float = 0.0):
        """``fail_from``/``fail_until``: inject failures into every solve in
        [fail_from, fail_until) (None: never). ``publish_failed_attempts``:
        before the first success publish the latest (failed) attempt (True) or
        an empty placeholder (False; see the module docstring).
        ``target_check_period``/``target_check_offset``: the target-change
        check as a periodic event (None: at every step)."""
        super().__init__()
        self._planner = StancePlanner(params, config)
        self._params = self._planner.params
        self._config = self._planner.config
        self._default_target = default_target
        self._fail_from, self._fail_until = fail_from, fail_until
        self._publish_failed = publish_failed_attempts
        placeholder = StancePlan.placeholder(self._params)
        self._plan_index = self.DeclareAbstractState(AbstractValue.Make(placeholder))
        self._attempt_index = self.DeclareAbstractState(AbstractValue.Make(placeholder))
        initial_flags = np.zeros(len(FLAG_NAMES))
        initial_flags[[FLAG_NAMES.index("last_success_time"),
                       FLAG_NAMES.index("last_attempt_time")]] = np.nan
        self._flags_index = self.DeclareDiscreteState(initial_flags)

        self._state_port = self.DeclareVectorInputPort("wslip_state", 8)
        model_target = default_target if default_target is not None else StanceTarget(
            kind=PlanKind.TAKEOFF, t_end=-math.inf, L=self._params.L0)
        self._target_port = self.DeclareAbstractInputPort(
            "stance_target", AbstractValue.Make(model_target))

        plan_ticket = self.abstract_state_ticket(self._plan_index)
        self._plan_port = self.DeclareAbstractOutputPort(
            "stance_plan", lambda: AbstractValue.Make(placeholder), self._calc_plan,
            prerequisites_of_calc={plan_ticket})
        self._input_port = self.DeclareVectorOutputPort(
            "wslip_input", BasicVector(2), self._calc_wslip_input,
            prerequisites_of_calc={self.time_ticket(), plan_ticket})
        first_status = FLAG_NAMES.index(STATUS_NAMES[0])
        self._status_port = self.DeclareVectorOutputPort(
            "status", BasicVector(len(STATUS_NAMES)),
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._flags_index).get_value()[first_status:]),
            prerequisites_of_calc={self.discrete_state_ticket(self._flags_index)})

        self.DeclareInitializationUnrestrictedUpdateEvent(self._on_initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._config.replan_period, 0.0, self._on_tick)
        if self._config.replan_on_target_change:
            if target_check_period is None:
                self.DeclarePerStepUnrestrictedUpdateEvent(self._on_step)
            else:
                self.DeclarePeriodicUnrestrictedUpdateEvent(
                    target_check_period, target_check_offset, self._on_step)

    # -- getters ---------------------------------------------------------------
    @property
    def planner(self) -> StancePlanner:
        return self._planner

    def get_wslip_state_input_port(self):
        return self._state_port

    def get_stance_target_input_port(self):
        return self._target_port

    def get_stance_plan_output_port(self):
        return self._plan_port

    def get_wslip_input_output_port(self):
        return self._input_port

    def get_status_output_port(self):
        return self._status_port

    def get_plan(self, context) -> StancePlan:
        """The plan published on ``stance_plan`` (the last valid one, or a
        placeholder before any)."""
        return context.get_abstract_state(self._plan_index).get_value()

    def get_last_attempt(self, context) -> StancePlan:
        """The most recent solve, successful or not (see its diagnostics)."""
        return context.get_abstract_state(self._attempt_index).get_value()

    def get_flags(self, context) -> dict[str, float]:
        v = context.get_discrete_state(self._flags_index).get_value()
        return dict(zip(FLAG_NAMES, v.tolist(), strict=True))

    # -- outputs ---------------------------------------------------------------
    def _calc_plan(self, context, output):
        output.set_value(self.get_plan(context))

    def _calc_wslip_input(self, context, output):
        u = self.get_plan(context).inputs(context.get_time())
        p = self._params
        output.SetFromVector([
            min(max(u[0], -p.wheel_torque_max), p.wheel_torque_max),
            min(max(u[1], -p.u_L_max), p.u_L_max),
        ])

    # -- events ----------------------------------------------------------------
    def _target(self, context) -> StanceTarget | None:
        if self._target_port.HasValue(context):
            return self._target_port.Eval(context)
        return self._default_target

    def _on_initialize(self, context, state):
        return self._replan(context, state)

    def _on_tick(self, context, state):
        return self._replan(context, state)

    def _on_step(self, context, state):
        target = self._target(context)
        if target is None:
            return EventStatus.DidNothing()
        flags = context.get_discrete_state(self._flags_index).get_value()
        if (target.t_end - context.get_time() < self._config.min_remaining_horizon
                and flags[_REPLANNING_ACTIVE] == 0.0):
            # Idle (e.g. the idle target in balance or flight): _replan would
            # only write replanning_active = 0 again.
            return EventStatus.DidNothing()
        if target == self.get_last_attempt(context).target:
            return EventStatus.DidNothing()
        return self._replan(context, state)

    def _replan(self, context, state):
        t = context.get_time()
        target = self._target(context)
        flags = state.get_mutable_discrete_state(self._flags_index)
        f = dict(zip(FLAG_NAMES, flags.get_value().tolist(), strict=True))
        if target is None or target.t_end - t < self._config.min_remaining_horizon:
            f["replanning_active"] = 0.0
            flags.SetFromVector([f[k] for k in FLAG_NAMES])
            return EventStatus.Succeeded()
        previous = self.get_plan(context)
        last = self.get_last_attempt(context)
        if last.t_start == t and last.target == target:
            return EventStatus.DidNothing()  # already solved at this instant
        accelerations = None
        if (not previous.is_empty and previous.kind == target.kind
                and previous.t_start <= t <= previous.t_end):
            acc = previous.accelerations(t)
            accelerations = (acc[1], acc[2])
        x = self._state_port.Eval(context)
        plan = self._planner.plan(t, x, target, accelerations)
        injected = self._fail_from is not None and self._fail_from <= t < self._fail_until
        if injected:
            # Reported as a failed QP would be: the solve ran, success is False.
            d = plan.diagnostics
            d.success, d.binding_limit = False, INJECTED
            d.message = (f"injected failure (fault injection from t = {self._fail_from:g} s); "
                         f"the solve itself: {d.message}")
        state.get_mutable_abstract_state(self._attempt_index).set_value(plan)
        ok = plan.diagnostics.success
        if ok or (f["has_valid_plan"] == 0.0 and self._publish_failed):
            state.get_mutable_abstract_state(self._plan_index).set_value(plan)
        elif f["has_valid_plan"] == 0.0:
            # No valid plan yet: an empty placeholder (zero inputs, is_empty),
            # which the consumers ignore, never the failed attempt.
            state.get_mutable_abstract_state(self._plan_index).set_value(
                StancePlan.placeholder(self._params, "no valid plan yet; last attempt at "
                                       f"t = {t:g} s: {plan.diagnostics.message}"))
        f["has_valid_plan"] = 1.0 if (ok or f["has_valid_plan"]) else 0.0
        f["replanning_active"] = 1.0
        f["last_attempt_ok"] = 1.0 if ok else 0.0
        f["n_solves"] += 1.0
        f["n_failures"] += 0.0 if ok else 1.0
        f["consecutive_failures"] = 0.0 if ok else f["consecutive_failures"] + 1.0
        if ok:
            f["last_success_time"] = t
        f["last_attempt_time"] = t
        f["last_attempt_kind"] = KIND_CODES[target.kind]
        f["last_attempt_injected"] = 1.0 if injected else 0.0
        flags.SetFromVector([f[k] for k in FLAG_NAMES])
        return EventStatus.Succeeded()
