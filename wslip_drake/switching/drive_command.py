"""The balance reference from live drive commands: a speed and a yaw rate that
a person (or a script) changes at any time, as a smooth :class:`TrackingReference`.

Each change starts a ramp from the reference's value and rate at that instant
to the new command (a cubic Hermite segment per channel, then held), lasting
|change| / acceleration, within [``min_ramp``, ``max_ramp``]: the controllers
see a reference continuous in value and rate, whatever the command does. The
ramp ends at most ``max_ramp`` after the last change, so a command held for
``max_ramp`` + the jump gate's settle time is always settled.

Outside BALANCE (a jump) commands are held: the jump runs at the command it
started with, and a change made meanwhile ramps from the jump's speed once
the robot balances again.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.control.references import TrackingReference, constant_reference
from wslip_drake.switching.phase_switcher import Phase


@dataclass
class DriveCommandConfig:
    """How drive commands become the balance reference."""

    # Largest speed command [m/s]: below the wheels' limit with a margin for the lean.
    speed_limit: float = bounded(1.5, 0.0, 1.5, lo_open=True)
    # Largest yaw-rate command [rad/s].
    yaw_rate_limit: float = bounded(1.0, 0.0, 2.0, lo_open=True)
    # Acceleration of a speed ramp [m/s^2] (peak 1.57x this on the cubic).
    acceleration: float = bounded(1.0, 0.05, 5.0)
    # Acceleration of a yaw-rate ramp [rad/s^2].
    yaw_acceleration: float = bounded(1.0, 0.05, 10.0)
    # Shortest and longest ramp [s].
    min_ramp: float = bounded(0.3, 0.01, 5.0)
    max_ramp: float = bounded(1.0, 0.01, 5.0)
    # How often the command is read [s].
    period: float = bounded(0.01, 0.0, 0.1, lo_open=True)

    def validate(self, path: str = "") -> None:
        if self.min_ramp > self.max_ramp:
            name = f"{path}.min_ramp" if path else "min_ramp"
            raise ConfigError(f"{name}: must be at most max_ramp ({self.max_ramp:g} s); "
                              f"got {self.min_ramp:g}")


#: Rows of the ``drive_state`` output.
DRIVE_STATE = ("speed", "yaw_rate", "changed_at", "settled_at")


def ramp(previous: TrackingReference, t0: float, speed: float, yaw_rate: float,
         config: DriveCommandConfig, version: int) -> TrackingReference:
    """From ``previous`` at ``t0`` to rolling at ``speed`` and turning at
    ``yaw_rate`` (the module docstring's ramp), at ``previous``'s leg length."""
    p = previous.sample(t0)
    yaw_slope = 0.0
    if previous.yaw_rate.start_time() <= t0 < previous.yaw_rate.end_time():
        yaw_slope = float(previous.yaw_rate.EvalDerivative(t0, 1)[0, 0])
    duration = max(abs(speed - p.forward_speed) / config.acceleration,
                   abs(yaw_rate - p.yaw_rate) / config.yaw_acceleration)
    t1 = t0 + min(max(duration, config.min_ramp), config.max_ramp)

    def segment(value, slope, target):
        return PiecewisePolynomial.CubicHermite(
            [t0, t1], np.array([[value, target]]), np.array([[slope, 0.0]]))

    def held(value):
        return PiecewisePolynomial.ZeroOrderHold([t0, t1], np.array([[value, value]]))

    return TrackingReference(
        mode=previous.mode, leg_length=held(p.leg_length), tilt=held(0.0),
        forward_speed=segment(p.forward_speed, p.forward_accel, speed),
        yaw_rate=segment(p.yaw_rate, yaw_slope, yaw_rate), wheel_torque=held(0.0),
        version=version)


class DriveCommandReference(LeafSystem):
    """The BALANCE reference following a drive command (module docstring).

    .. pydrake_system::

        name: DriveCommandReference
        input_ports:
        - drive_command
        - phase
        output_ports:
        - reference
        - drive_state

    - ``drive_command`` (2): (speed [m/s], yaw rate [rad/s]), clipped to the
      limits.
    - ``phase``: the switcher's :class:`Phase`; commands are taken in BALANCE only.
    - ``reference``: the :class:`TrackingReference` (abstract state).
    - ``drive_state`` (4, :data:`DRIVE_STATE`): the command the reference
      goes to, the time of its last change and the time its ramp ends [s].
    """

    def __init__(self, leg_length: float, config: DriveCommandConfig | None = None):
        super().__init__()
        self._config = config = config or DriveCommandConfig()
        self._command = self.DeclareVectorInputPort("drive_command", 2)
        self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
        initial = constant_reference(leg_length=leg_length, version=2)
        self._reference_state = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._drive = self.DeclareDiscreteState(np.array([0.0, 0.0, -math.inf, -math.inf]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)
        self._reference = self.DeclareAbstractOutputPort(
            "reference", lambda: AbstractValue.Make(initial), self._calc_reference,
            prerequisites_of_calc={self.abstract_state_ticket(self._reference_state)})
        self._drive_state = self.DeclareVectorOutputPort(
            "drive_state", BasicVector(len(DRIVE_STATE)), self._calc_drive_state,
            prerequisites_of_calc={self.xd_ticket()})

    @property
    def config(self) -> DriveCommandConfig:
        return self._config

    def get_drive_command_input_port(self):
        return self._command

    def get_phase_input_port(self):
        return self._phase

    def get_reference_output_port(self):
        return self._reference

    def get_drive_state_output_port(self):
        return self._drive_state

    def command(self, context) -> tuple[float, float]:
        """The ``drive_command`` input, clipped to the limits."""
        c = self._config
        speed, yaw_rate = (float(v) for v in self._command.Eval(context))
        speed = speed if math.isfinite(speed) else 0.0
        yaw_rate = yaw_rate if math.isfinite(yaw_rate) else 0.0
        return (min(max(speed, -c.speed_limit), c.speed_limit),
                min(max(yaw_rate, -c.yaw_rate_limit), c.yaw_rate_limit))

    def _update(self, context, state):
        if self._phase.Eval(context) != Phase.BALANCE:
            return EventStatus.DidNothing()
        speed, yaw_rate = self.command(context)
        drive = context.get_discrete_state(self._drive).get_value()
        if speed == drive[0] and yaw_rate == drive[1]:
            return EventStatus.DidNothing()
        t = context.get_time()
        previous = context.get_abstract_state(int(self._reference_state)).get_value()
        reference = ramp(previous, t, speed, yaw_rate, self._config,
                         version=10 * int(round(1e3 * t)) + 17)
        state.get_mutable_abstract_state(int(self._reference_state)).set_value(reference)
        state.get_mutable_discrete_state(self._drive).SetFromVector(
            [speed, yaw_rate, t, reference.t_end])
        return EventStatus.Succeeded()

    def _calc_reference(self, context, output):
        output.set_value(context.get_abstract_state(int(self._reference_state)).get_value())

    def _calc_drive_state(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._drive).get_value())
