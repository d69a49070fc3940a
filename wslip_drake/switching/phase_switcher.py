"""The phase switcher: balance -> take-off stance -> flight -> landing stance -> balance.

Paper Sec. II (Fig. control framework) and Sec. VI-C. The switcher decides the
phase from quantities a real robot estimates, never from the simulator's
contact results:

- **jump start**: a new request on ``jump_request`` while balancing (or,
  with that input unconnected, one request at ``jump_start_time``) starts
  the take-off stance. A request in any other phase, in safe mode, after a
  fallback, after the protective stop or before the state estimate is
  consistent is refused (counted, nothing moves).
- **take-off**: at the planned take-off time, ``takeoff_horizon`` after the
  jump start (within ``takeoff_early`` before it) *and* the estimated wheel load has dropped below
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
  ticks, is a touchdown, with the wheel point within ``touchdown_max_height``
  of the terrain. Touchdowns earlier or later than planned are both
  handled: nothing here depends on the planned touchdown time.
- **landing -> balance**: ``landing_duration`` after touchdown.
- an ``abort`` input (a planner or controller fault) during take-off stance
  returns to BALANCE and records the fault.

Runtime faults and fallbacks. Each :class:`Fault` is
recorded with the time it first happened (``fault_times``):

- PLANNER_FAILED: the stance planner's ``status`` shows its latest solve of
  this stance's kind failed and the solves have been failing for
  ``planner_failure_grace`` since its last success (or since the stance
  began, if none succeeded). In take-off stance the take-off is then
  abandoned; in landing stance the fault is only recorded (the reference
  selector keeps the last valid landing plan, or balances at the standing
  leg length without one).
- TAKEOFF_LOST, ABORTED: as above.
- ESTIMATE_INVALID: the ``estimate_fault`` input (a
  :class:`~wslip_drake.safety.SafetyMonitor`) is nonzero. This latches the
  safe balance mode (``safe_mode`` = 1, for good): the observers are reset
  and unused, the TV-LQR runs a fixed balance gain, and no jump starts. In
  take-off or landing stance the phase returns to BALANCE at once; in flight
  it stays until touchdown and then goes straight to BALANCE.

- FALL_DETECTED: out of flight, the sensed |tilt| reached ``fall_tilt_deg``
  while still growing, or ``fall_tilt_hard_deg``: the fall cannot be
  caught. This latches the protective stop (``protective_stop`` = 1, for
  good; a :class:`~wslip_drake.control.protective.ProtectiveStop` then damps
  every joint instead of fighting the fall) and records the tilt and its rate.

Every return to BALANCE for a fault is a *fallback*: ``fallback`` gives its
time and the phase it left, from which the
:class:`ReferenceSelector` returns the reference smoothly (over
``fallback_duration``) to standing still at the standing leg length.

State: the phase is an :class:`Phase` in abstract state; times, the arming
flag, tick counters, fault times and the safe-mode latch are discrete state.
Updated by a 500 Hz periodic unrestricted event (the abstract state is one
small Enum, cheap to copy).
"""

import enum
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.config_loader import ConfigError, bounded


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
    PLANNER_FAILED = 4  # the stance planner failed for longer than the grace
    ESTIMATE_INVALID = 8  # a non-finite or out-of-range estimate: safe balance mode
    FALL_DETECTED = 16  # an unavoidable fall: the protective stop (joints damped)


#: The faults in the order of the ``fault_times`` output.
FAULT_ORDER = (Fault.TAKEOFF_LOST, Fault.ABORTED, Fault.PLANNER_FAILED, Fault.ESTIMATE_INVALID,
               Fault.FALL_DETECTED)


@dataclass
class PhaseSwitcherConfig:
    """When the switcher changes phase."""

    # Time at which the take-off stance (crouch and push) starts [s], when the
    # jump_request input is unconnected (one jump).
    jump_start_time: float = bounded(1.0, 0.0, None)
    # Planned duration of the take-off stance [s]; take-off is planned this
    # long after the jump start.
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
    # A touchdown cue counts only with the wheel point (axle) this high above the terrain or
    # lower [m] (0.08 m standing): near the apex the estimate's zdot passes zero as well.
    touchdown_max_height: float = bounded(0.25, 0.0, None, lo_open=True)
    # Duration of the landing stance before balancing again [s].
    landing_duration: float = bounded(0.8, 0.05, 10.0)
    # PLANNER_FAILED after this long [s] of failed stance-planner solves since the last success:
    # outlasts the paper's jumps' failure runs; a longer one would abort mid-push (docs/design.md).
    planner_failure_grace: float = bounded(0.4, 0.0, 5.0, lo_open=True)
    # Duration of the reference's smooth return to standing after a fallback [s]: long
    # enough to keep the leg force and the lean small (docs/design.md).
    fallback_duration: float = bounded(1.0, 0.1, 10.0)
    # A fall is unavoidable once |tilt| reaches this while still growing [deg]: the robot
    # recovered from at most 37.5 deg in 939 Monte Carlo landings (docs/robustness.md).
    fall_tilt_deg: float = bounded(45.0, 5.0, 90.0)
    # ... or reaches this at all [deg].
    fall_tilt_hard_deg: float = bounded(55.0, 5.0, 90.0)
    # Update period [s] (500 Hz, the controllers' rate).
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)

    @property
    def takeoff_time(self) -> float:
        """The planned take-off time [s] of a jump started at jump_start_time."""
        return self.jump_start_time + self.takeoff_horizon

    def validate(self, path: str) -> None:
        if self.fall_tilt_hard_deg < self.fall_tilt_deg:
            name = f"{path}.fall_tilt_hard_deg" if path else "fall_tilt_hard_deg"
            raise ConfigError(f"{name}: must be >= fall_tilt_deg ({self.fall_tilt_deg:g} deg); "
                              f"got {self.fall_tilt_hard_deg:g}")
        if self.takeoff_early >= self.takeoff_horizon:
            name = f"{path}.takeoff_early" if path else "takeoff_early"
            raise ConfigError(f"{name}: must be smaller than takeoff_horizon "
                              f"({self.takeoff_horizon:g} s)")


# Discrete state layout. _NO_JUMPS: set by a fallback, no further jump starts.
_PHASE_START, _T_JUMP, _T_TAKEOFF, _T_TOUCHDOWN, _ARMED, _HOLD, _NO_JUMPS, _FAULTS = range(8)
_TAKEOFF_STATE = slice(8, 16)  # the W-SLIP state latched at take-off
# Fallback (time, phase left), safe-mode latch, EstimateFault bits first seen,
# protective-stop latch, the tilt and tilt rate that set it.
_T_FALLBACK, _FALLBACK_FROM, _SAFE, _ESTIMATE_CODE, _STOP, _STOP_TILT, _STOP_RATE = range(16, 23)
_FAULT_TIMES = slice(23, 23 + len(FAULT_ORDER))  # first time of each fault
# Jump requests: the last request count seen, jumps started, requests refused,
# the apex asked for by the current jump (NaN: the planned one).
_REQUESTS_SEEN, _JUMPS, _REFUSED, _APEX = range(23 + len(FAULT_ORDER), 27 + len(FAULT_ORDER))
_N_STATE = 27 + len(FAULT_ORDER)
#: Length of the stance planner's ``status`` vector (stance_planner.STATUS_NAMES).
_PLANNER_STATUS_SIZE = 5
#: Planner ``status`` kind codes of the two stances.
_KIND_CODE = {Phase.TAKEOFF_STANCE: 1.0, Phase.LANDING_STANCE: 2.0}


class PhaseSwitcher(LeafSystem):
    """Selects the phase of the jump from estimated quantities.

    .. pydrake_system::

        name: PhaseSwitcher
        input_ports:
        - wslip_state
        - wheel_load
        - abort (optional)
        - planner_status (optional)
        - estimate_fault (optional)
        - jump_request (optional)
        - estimate_ready (optional)
        output_ports:
        - phase
        - phase_index
        - event_times
        - takeoff_state
        - faults
        - fault_times
        - fallback
        - safe_mode
        - protective_stop
        - jump

    - ``wslip_state`` (8): (x, z, L, theta, xdot, zdot, Ldot, thetadot); the
      switcher uses zdot, the wheel point's vertical velocity.
    - ``wheel_load`` (1): the estimated ground normal force on both wheels [N].
    - ``abort`` (1): nonzero aborts a take-off (unconnected: never).
    - ``planner_status`` (5): the stance planner's ``status`` (consecutive
      failures, last success time, last attempt time, last attempt kind,
      injected); unconnected: no PLANNER_FAILED.
    - ``estimate_fault`` (1): nonzero = invalid estimates (a SafetyMonitor);
      unconnected: never.
    - ``jump_request`` (2): (number of jumps requested so far, apex [m] of the
      latest request above the take-off ground, NaN: the planned apex); a
      rise of the count is a request. Unconnected: (1, NaN) from
      ``jump_start_time`` on, (0, NaN) before.
    - ``estimate_ready`` (1): nonzero once the state estimate is consistent
      (a StateEstimator's); a request before is refused. Unconnected: always.
    - ``phase``: the :class:`Phase` (abstract); ``phase_index`` (1) the same
      as a number, for loggers.
    - ``event_times`` (3): (take-off stance start, take-off, touchdown) times
      [s] of the latest jump, NaN until they happen.
    - ``takeoff_state`` (9): (take-off time, W-SLIP state at take-off), NaN
      before the take-off; a new take-off time triggers the flight planner.
    - ``faults`` (1): the :class:`Fault` bits so far.
    - ``fault_times`` (5): the first time of each fault of :data:`FAULT_ORDER`
      [s], NaN if it never happened.
    - ``fallback`` (2): (time of the latest fallback to BALANCE, the
      :class:`Phase` it left), NaN before any.
    - ``jump`` (3): (jumps started, requests refused, the current jump's
      apex request [m], NaN: the planned apex).
    - ``safe_mode`` (1): 1 once ESTIMATE_INVALID latched the safe balance mode.
    - ``protective_stop`` (1): 1 once FALL_DETECTED latched the protective stop.

    All outputs depend only on the switcher's state.
    """

    def __init__(self, config: PhaseSwitcherConfig | None = None):
        super().__init__()
        self._config = config = config or PhaseSwitcherConfig()
        self._wslip_state = self.DeclareVectorInputPort("wslip_state", 8)
        self._wheel_load = self.DeclareVectorInputPort("wheel_load", 1)
        self._abort = self.DeclareVectorInputPort("abort", 1)
        self._planner_status = self.DeclareVectorInputPort(
            "planner_status", _PLANNER_STATUS_SIZE)
        self._estimate_fault = self.DeclareVectorInputPort("estimate_fault", 1)
        self._estimate_ready = self.DeclareVectorInputPort("estimate_ready", 1)
        self._jump_request = self.DeclareVectorInputPort("jump_request", 2)
        self._phase_state = self.DeclareAbstractState(AbstractValue.Make(Phase.BALANCE))
        initial = np.full(_N_STATE, np.nan)
        initial[[_PHASE_START, _ARMED, _HOLD, _NO_JUMPS, _FAULTS, _SAFE, _ESTIMATE_CODE,
                 _STOP, _REQUESTS_SEEN, _JUMPS, _REFUSED]] = 0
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
        self._fault_times = self.DeclareVectorOutputPort(
            "fault_times", BasicVector(len(FAULT_ORDER)),
            self._make_copy(_FAULT_TIMES), prerequisites_of_calc=state_ticket)
        self._fallback = self.DeclareVectorOutputPort(
            "fallback", BasicVector(2), self._make_copy(slice(_T_FALLBACK, _FALLBACK_FROM + 1)),
            prerequisites_of_calc=state_ticket)
        self._safe_mode = self.DeclareVectorOutputPort(
            "safe_mode", BasicVector(1), self._make_copy(slice(_SAFE, _SAFE + 1)),
            prerequisites_of_calc=state_ticket)
        self._protective_stop = self.DeclareVectorOutputPort(
            "protective_stop", BasicVector(1), self._make_copy(slice(_STOP, _STOP + 1)),
            prerequisites_of_calc=state_ticket)
        self._jump = self.DeclareVectorOutputPort(
            "jump", BasicVector(3), self._make_copy(slice(_JUMPS, _APEX + 1)),
            prerequisites_of_calc=state_ticket)

    # Port getters.
    def get_wslip_state_input_port(self):
        return self._wslip_state

    def get_wheel_load_input_port(self):
        return self._wheel_load

    def get_abort_input_port(self):
        return self._abort

    def get_planner_status_input_port(self):
        return self._planner_status

    def get_estimate_fault_input_port(self):
        return self._estimate_fault

    def get_jump_request_input_port(self):
        return self._jump_request

    def get_estimate_ready_input_port(self):
        return self._estimate_ready

    def get_jump_output_port(self):
        return self._jump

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

    def get_fault_times_output_port(self):
        return self._fault_times

    def get_fallback_output_port(self):
        return self._fallback

    def get_safe_mode_output_port(self):
        return self._safe_mode

    def get_protective_stop_output_port(self):
        return self._protective_stop

    @property
    def config(self) -> PhaseSwitcherConfig:
        return self._config

    def _planner_failed(self, context, phase: Phase, s, t: float) -> bool:
        """The planner's solves for this stance have failed for the grace."""
        if not self._planner_status.HasValue(context):
            return False
        failures, t_success, t_attempt, kind, _ = self._planner_status.Eval(context)
        if failures < 1 or kind != _KIND_CODE[phase]:
            return False
        # Failing since the last success in this stance, or since it began.
        since = s[_PHASE_START]
        if not math.isnan(t_success) and t_success >= since - 1e-9:
            since = t_success
        # Judged at the latest attempt: no replans are made near the end of a
        # stance (min_remaining_horizon), and a valid plan then ages by design.
        return t_attempt - since >= self._config.planner_failure_grace - 1e-9

    def _update(self, context, state):
        c = self._config
        t = context.get_time()
        phase = context.get_abstract_state(self._phase_state).get_value()
        s = context.get_discrete_state(self._times).get_value().copy()
        wslip = self._wslip_state.Eval(context)
        zdot = float(wslip[5])
        # The wheel load decides take-off and touchdown only (read in those phases).
        load = (float(self._wheel_load.Eval(context)[0])
                if phase in (Phase.TAKEOFF_STANCE, Phase.FLIGHT) else math.nan)
        abort = self._abort.HasValue(context) and self._abort.Eval(context)[0] != 0.0
        estimate_fault = (float(self._estimate_fault.Eval(context)[0])
                          if self._estimate_fault.HasValue(context) else 0.0)
        ready = (not self._estimate_ready.HasValue(context)
                 or self._estimate_ready.Eval(context)[0] != 0.0)
        new_phase = phase

        def record(fault: Fault):
            s[_FAULTS] = int(s[_FAULTS]) | fault
            i = _FAULT_TIMES.start + FAULT_ORDER.index(fault)
            if math.isnan(s[i]):
                s[i] = t

        def fall_back(fault: Fault | None):
            """Back to BALANCE for good, the reference returning to standing."""
            if fault is not None:
                record(fault)
            s[_NO_JUMPS] = 1
            s[_T_FALLBACK], s[_FALLBACK_FROM] = t, float(phase)
            return Phase.BALANCE

        count, apex = self._request(context, t)
        requested = count > s[_REQUESTS_SEEN]
        s[_REQUESTS_SEEN] = max(count, s[_REQUESTS_SEEN])

        tilt, tilt_rate = math.degrees(float(wslip[3])), math.degrees(float(wslip[7]))
        falling = (abs(tilt) >= c.fall_tilt_hard_deg
                   or (abs(tilt) >= c.fall_tilt_deg and tilt * tilt_rate >= 0.0))
        if falling and not s[_STOP] and phase != Phase.FLIGHT:
            # The fall cannot be caught: the protective stop, for good.
            s[_STOP], s[_STOP_TILT], s[_STOP_RATE] = 1, tilt, tilt_rate
            record(Fault.FALL_DETECTED)
            new_phase = fall_back(None)
        elif estimate_fault != 0.0 and not s[_SAFE]:
            s[_SAFE], s[_ESTIMATE_CODE] = 1, estimate_fault
            record(Fault.ESTIMATE_INVALID)
            if phase != Phase.FLIGHT:  # in flight: balance from the touchdown on
                new_phase = fall_back(None)
        elif phase == Phase.BALANCE and requested and not (s[_NO_JUMPS] or s[_SAFE]
                                                           or s[_STOP]) and ready:
            new_phase, s[_T_JUMP], s[_JUMPS], s[_APEX] = (
                Phase.TAKEOFF_STANCE, t, s[_JUMPS] + 1, apex)
            s[_T_TAKEOFF] = s[_T_TOUCHDOWN] = np.nan
            s[_TAKEOFF_STATE] = np.nan
            requested = False
        elif phase == Phase.TAKEOFF_STANCE:
            lifted = load < c.takeoff_load_threshold or zdot > c.takeoff_rise_speed
            if abort:
                new_phase = fall_back(Fault.ABORTED)
            elif self._planner_failed(context, phase, s, t):
                new_phase = fall_back(Fault.PLANNER_FAILED)
            elif t >= s[_T_JUMP] + c.takeoff_horizon - c.takeoff_early and lifted:
                new_phase, s[_T_TAKEOFF] = Phase.FLIGHT, t
                s[_TAKEOFF_STATE] = wslip
                s[_ARMED], s[_HOLD] = 0, 0
            elif t > s[_T_JUMP] + c.takeoff_horizon + c.takeoff_window:
                new_phase = fall_back(Fault.TAKEOFF_LOST)
        elif phase == Phase.FLIGHT:
            if zdot < c.touchdown_arm_speed:
                s[_ARMED] = 1
            if s[_ARMED]:
                cue = float(wslip[1]) <= c.touchdown_max_height and (
                    abs(zdot) < c.touchdown_speed_tol or (
                        load > c.touchdown_load_threshold
                        and abs(zdot) < c.touchdown_load_speed_tol))
                s[_HOLD] = s[_HOLD] + 1 if cue else 0
                if s[_HOLD] >= c.touchdown_hold_ticks:
                    s[_T_TOUCHDOWN] = t
                    # In safe mode no landing plan: balance from the touchdown.
                    new_phase = fall_back(None) if s[_SAFE] else Phase.LANDING_STANCE
        elif phase == Phase.LANDING_STANCE:
            if self._planner_failed(context, phase, s, t):
                record(Fault.PLANNER_FAILED)  # the selector keeps the last valid plan
            if t >= s[_T_TOUCHDOWN] + c.landing_duration - 1e-9:
                new_phase = Phase.BALANCE
        if requested:
            s[_REFUSED] += 1  # not balancing, or no more jumps: nothing moves

        if new_phase != phase:
            s[_PHASE_START] = t
        elif np.array_equal(s, context.get_discrete_state(self._times).get_value(),
                            equal_nan=True):
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(int(self._phase_state)).set_value(new_phase)
        state.get_mutable_discrete_state(self._times).SetFromVector(s)
        return EventStatus.Succeeded()

    def _request(self, context, t: float) -> tuple[float, float]:
        """(requests so far, latest apex) from the input, or the one scheduled jump."""
        if self._jump_request.HasValue(context):
            count, apex = self._jump_request.Eval(context)
            return float(count), float(apex)
        return (1.0 if t >= self._config.jump_start_time - 1e-9 else 0.0), math.nan

    def _make_copy(self, rows: slice):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._times).get_value()[rows])
        return calc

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

    def protective_stop(self, context) -> tuple[float, float] | None:
        """(tilt [deg], tilt rate [deg/s]) that latched the protective stop, or None."""
        s = context.get_discrete_state(self._times).get_value()
        return (float(s[_STOP_TILT]), float(s[_STOP_RATE])) if s[_STOP] else None

    def estimate_fault_code(self, context) -> int:
        """The SafetyMonitor bits that latched the safe mode (0: none)."""
        return int(context.get_discrete_state(self._times).get_value()[_ESTIMATE_CODE])
