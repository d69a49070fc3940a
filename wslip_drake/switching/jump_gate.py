"""The jump gate: a jump asked for on command goes to the phase switcher only
if it can be done now; otherwise it is refused with a reason and nothing moves.

A request is refused when (in this order):

- the protective stop, the safe mode or a fallback has happened (no more jumps);
- the robot is not balancing (a jump is under way);
- the apex is outside ``apex_min``..``apex_max``;
- the speed or yaw-rate command is beyond ``max_speed`` / ``max_yaw_rate``;
- the command is still settling: it changed this tick, or its ramp ended
  less than ``settle_time`` ago;
- the sensed tilt or speed is off the command by more than the tolerances;
- ``edge_check`` (terrain) names an edge the jump would not clear.

The two "not yet" reasons (settling, off balance) are waited out: the request
stays pending, checked at every tick, for up to ``max_wait``, and goes the
moment they clear (it is refused at once for any other reason, or when the
wait runs out; a request made while one is pending is refused). So a request
made ``DriveCommandConfig.max_ramp + settle_time`` (1.5 s by default) after
the last command change, within the limits, on flat ground, while balanced,
always goes through, at once or as soon as the robot has caught up with a
large change of command.
"""

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.switching.phase_switcher import Phase


class Refusal(enum.IntEnum):
    """Why a request was refused (the ``refused`` output's last reason)."""

    NONE = 0
    NO_MORE_JUMPS = 1
    NOT_BALANCING = 2
    APEX = 3
    TOO_FAST = 4
    SETTLING = 5
    OFF_BALANCE = 6
    EDGE = 7


@dataclass
class JumpGateConfig:
    """When a requested jump is done."""

    # Apex range a request may ask for [m] above the take-off ground.
    apex_min: float = bounded(0.7, 0.5, 1.5)
    apex_max: float = bounded(1.2, 0.5, 1.5)
    # Largest |speed| command a jump starts at [m/s].
    max_speed: float = bounded(1.0, 0.0, 1.5)
    # Largest |yaw rate| command a jump starts at [rad/s].
    max_yaw_rate: float = bounded(0.5, 0.0, 2.0)
    # A jump waits this long after the command's ramp ended [s].
    settle_time: float = bounded(0.5, 0.0, 5.0)
    # Largest sensed speed error from the command [m/s] and |tilt| [deg] to jump.
    speed_tolerance: float = bounded(0.15, 0.0, None, lo_open=True)
    tilt_tolerance_deg: float = bounded(8.0, 0.0, 45.0, lo_open=True)
    # A request waits at most this long for the command to settle and the robot
    # to catch up with it [s].
    max_wait: float = bounded(1.0, 0.0, 5.0)
    # Update period [s]: a request waits at most this long.
    period: float = bounded(0.01, 0.0, 0.1, lo_open=True)

    def validate(self, path: str = "") -> None:
        if self.apex_min >= self.apex_max:
            name = f"{path}.apex_min" if path else "apex_min"
            raise ConfigError(f"{name}: must be below apex_max ({self.apex_max:g} m); "
                              f"got {self.apex_min:g}")


@dataclass(frozen=True)
class RefusedRequest:
    """One refused request."""

    # When [s].
    time: float
    # Why (a :class:`Refusal`).
    code: Refusal
    # One line for a person.
    reason: str


class JumpGate(LeafSystem):
    """Passes or refuses jump requests (module docstring).

    .. pydrake_system::

        name: JumpGate
        input_ports:
        - jump_request
        - drive_command
        - drive_state
        - phase
        - twip_state
        - wslip_state
        - heading
        - fallback
        - safe_mode
        - protective_stop
        output_ports:
        - jump_request
        - refused

    - ``jump_request`` in (2): (requests so far, apex of the latest [m]).
    - ``drive_command`` (2) and ``drive_state`` (4): the command and the
      :class:`~wslip_drake.switching.drive_command.DriveCommandReference`'s state.
    - ``phase``, ``fallback``, ``safe_mode``, ``protective_stop``: the switcher's.
    - ``twip_state``, ``wslip_state``, ``heading``: the sensed state.
    - ``jump_request`` out (2): (requests passed, apex of the latest): the
      switcher's ``jump_request``.
    - ``refused`` (2): (requests refused, the last :class:`Refusal`).

    ``edge_check(x, heading, speed, apex)``: None if a jump starting at the
    wheel point's world x is clear of the terrain's edges, else why not.
    The refusals are kept in abstract state (:meth:`refusals`).
    """

    def __init__(self, config: JumpGateConfig | None = None, *,
                 edge_check: Callable[[float, float, float, float], str | None] | None = None):
        super().__init__()
        self._config = config = config or JumpGateConfig()
        self._edge_check = edge_check
        self._request_in = self.DeclareVectorInputPort("jump_request", 2)
        self._command = self.DeclareVectorInputPort("drive_command", 2)
        self._drive_state = self.DeclareVectorInputPort("drive_state", 4)
        self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
        self._twip = self.DeclareVectorInputPort("twip_state", 4)
        self._wslip = self.DeclareVectorInputPort("wslip_state", 8)
        self._heading = self.DeclareVectorInputPort("heading", 1)
        self._fallback = self.DeclareVectorInputPort("fallback", 2)
        self._safe_mode = self.DeclareVectorInputPort("safe_mode", 1)
        self._stop = self.DeclareVectorInputPort("protective_stop", 1)
        # seen, passed, apex of the last passed, refused, last refusal, and the
        # pending request's apex (NaN: none) and time.
        self._counts = self.DeclareDiscreteState(
            np.array([0.0, 0.0, math.nan, 0.0, 0.0, math.nan, math.nan]))
        self._records = self.DeclareAbstractState(AbstractValue.Make(()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)
        self._request_out = self.DeclareVectorOutputPort(
            "jump_request", BasicVector(2), self._calc_request,
            prerequisites_of_calc={self.xd_ticket()})
        self._refused = self.DeclareVectorOutputPort(
            "refused", BasicVector(2), self._calc_refused,
            prerequisites_of_calc={self.xd_ticket()})

    @property
    def config(self) -> JumpGateConfig:
        return self._config

    def get_jump_request_input_port(self):
        return self._request_in

    def get_drive_command_input_port(self):
        return self._command

    def get_drive_state_input_port(self):
        return self._drive_state

    def get_phase_input_port(self):
        return self._phase

    def get_twip_state_input_port(self):
        return self._twip

    def get_wslip_state_input_port(self):
        return self._wslip

    def get_heading_input_port(self):
        return self._heading

    def get_fallback_input_port(self):
        return self._fallback

    def get_safe_mode_input_port(self):
        return self._safe_mode

    def get_protective_stop_input_port(self):
        return self._stop

    def get_jump_request_output_port(self):
        return self._request_out

    def get_refused_output_port(self):
        return self._refused

    def refusals(self, context) -> tuple[RefusedRequest, ...]:
        """Every refused request so far, in order."""
        return context.get_abstract_state(int(self._records)).get_value()

    def check(self, context, apex: float) -> tuple[Refusal, str]:
        """Whether a jump to ``apex`` can start now: (NONE, "") or why not."""
        c, t = self._config, context.get_time()
        if (self._stop.Eval(context)[0] or self._safe_mode.Eval(context)[0]
                or math.isfinite(self._fallback.Eval(context)[0])):
            return Refusal.NO_MORE_JUMPS, "no more jumps after a fallback (reset to jump again)"
        phase = self._phase.Eval(context)
        if phase != Phase.BALANCE:
            return Refusal.NOT_BALANCING, f"not balanced yet: in {phase.name.lower()}"
        if not c.apex_min - 1e-9 <= apex <= c.apex_max + 1e-9:
            return Refusal.APEX, (f"apex {apex:g} m outside [{c.apex_min:g}, "
                                  f"{c.apex_max:g}] m")
        speed, yaw_rate, _, settled_at = self._drive_state.Eval(context)
        if abs(speed) > c.max_speed + 1e-9:
            return Refusal.TOO_FAST, (f"too fast: {speed:+.2f} m/s (jumps up to "
                                      f"{c.max_speed:g} m/s)")
        if abs(yaw_rate) > c.max_yaw_rate + 1e-9:
            return Refusal.TOO_FAST, (f"turning too fast: {yaw_rate:+.2f} rad/s (jumps up to "
                                      f"{c.max_yaw_rate:g} rad/s)")
        command = self._command.Eval(context)
        if command[0] != speed or command[1] != yaw_rate or t < settled_at + c.settle_time:
            return Refusal.SETTLING, (f"not balanced yet: the command settles "
                                      f"{c.settle_time:g} s after its ramp")
        tilt, _, sensed_speed, _ = self._twip.Eval(context)
        if (abs(sensed_speed - speed) > c.speed_tolerance
                or abs(math.degrees(tilt)) > c.tilt_tolerance_deg):
            return Refusal.OFF_BALANCE, (f"not balanced yet: speed {sensed_speed:+.2f} m/s "
                                         f"for {speed:+.2f}, tilt {math.degrees(tilt):+.1f} deg")
        if self._edge_check is not None:
            why = self._edge_check(float(self._wslip.Eval(context)[0]),
                                   float(self._heading.Eval(context)[0]), float(speed), apex)
            if why is not None:
                return Refusal.EDGE, why
        return Refusal.NONE, ""

    def _update(self, context, state):
        current = context.get_discrete_state(self._counts).get_value()
        count, apex = (float(v) for v in self._request_in.Eval(context))
        if count <= current[0] and math.isnan(current[5]):
            return EventStatus.DidNothing()  # no new request, none waiting
        c, t = self._config, context.get_time()
        counts = current.copy()
        records = self.refusals(context)

        def refuse(code: Refusal, reason: str, since: float):
            nonlocal records
            counts[3], counts[4] = counts[3] + 1, float(code)
            records = records + (RefusedRequest(time=since, code=code, reason=reason),)

        if count > counts[0]:
            counts[0] = count
            if math.isnan(counts[5]):
                counts[5], counts[6] = apex, t
            else:
                refuse(Refusal.NOT_BALANCING, "not balanced yet: a jump is already waiting", t)
        if not math.isnan(counts[5]):
            code, reason = self.check(context, float(counts[5]))
            waited = t - counts[6]
            if code == Refusal.NONE:
                counts[1], counts[2] = counts[1] + 1, counts[5]
                counts[5] = counts[6] = math.nan
            elif code not in (Refusal.SETTLING, Refusal.OFF_BALANCE) or waited >= c.max_wait:
                if waited > 0.0:
                    reason += f" (after waiting {waited:.1f} s)"
                refuse(code, reason, float(counts[6]))
                counts[5] = counts[6] = math.nan
        if np.array_equal(counts, current, equal_nan=True):
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(int(self._records)).set_value(records)
        state.get_mutable_discrete_state(self._counts).SetFromVector(counts)
        return EventStatus.Succeeded()

    def _calc_request(self, context, output):
        counts = context.get_discrete_state(self._counts).get_value()
        output.SetFromVector(counts[1:3])

    def _calc_refused(self, context, output):
        counts = context.get_discrete_state(self._counts).get_value()
        output.SetFromVector(counts[3:5])
