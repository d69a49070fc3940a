"""The reference the whole-body tracking controllers follow.

A :class:`TrackingReference` is a plan in absolute simulation time, carried on
an abstract-valued port and evaluated by each consumer at
``context.get_time()``. It holds, as scalar ``PiecewisePolynomial`` s:

- ``leg_length``   L*(t), the W-SLIP leg length [m] (task-space QP);
- ``tilt``         theta*(t), the W-SLIP leg angle = T-WIP tilt [rad] (TV-LQR);
- ``forward_speed`` xdot*(t), the wheel point's speed along the heading [m/s];
- ``yaw_rate``     psidot*(t) [rad/s];
- ``wheel_torque`` tau_w*(t), the feed-forward total wheel torque [N m]
  (both wheels together; each wheel gets half).

and a ``mode`` (stance or flight). Build one with :func:`constant_reference`
(balancing, driving, turning) or :func:`reference_from_samples`; the jump
diagram converts the stance and flight plans into one.

End of plan: a ``PiecewisePolynomial`` clamps its value past its end time
but its derivative keeps the last slope, so :meth:`TrackingReference.sample`
clamps t to [t_start, t_end] and, outside that interval, holds the values and
returns zero rates and accelerations.
"""

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import PiecewisePolynomial


class ControlMode(enum.Enum):
    """Which tracking law runs (paper Sec. V)."""

    STANCE = "stance"
    FLIGHT = "flight"


class ReferenceSample(NamedTuple):
    """The reference at one time instant (a named tuple: the controllers make
    one per tick, and it is cheaper to build than a frozen dataclass)."""

    leg_length: float
    leg_length_rate: float
    leg_length_accel: float
    tilt: float
    tilt_rate: float
    forward_speed: float
    forward_accel: float
    yaw_rate: float
    wheel_torque: float

    def twip_state(self) -> np.ndarray:
        """x_c^ref = (theta*, thetadot*, xdot*, psidot*) of eq. (twip)."""
        return np.array([self.tilt, self.tilt_rate, self.forward_speed, self.yaw_rate])


@dataclass(frozen=True)
class TrackingReference:
    """Absolute-time reference for the TV-LQR and the task-space controller."""

    # Stance or flight tracking.
    mode: ControlMode
    # L*(t) [m].
    leg_length: PiecewisePolynomial
    # theta*(t) [rad].
    tilt: PiecewisePolynomial
    # xdot*(t) [m/s].
    forward_speed: PiecewisePolynomial
    # psidot*(t) [rad/s].
    yaw_rate: PiecewisePolynomial
    # tau_w*(t), total over both wheels [N m].
    wheel_torque: PiecewisePolynomial
    # A number that changes whenever the plan changes (gain recomputation key).
    version: int = 0

    def __post_init__(self):
        # Derived constants of the (immutable) trajectories, read at 500 Hz:
        # [t_start, t_end] and whether each channel has segments (a plain
        # Python read instead of a binding call each).
        object.__setattr__(self, "_interval",
                           (self.leg_length.start_time(), self.leg_length.end_time()))
        object.__setattr__(self, "_has_segments", {
            name: getattr(self, name).get_number_of_segments() > 0
            for name in ("leg_length", "tilt", "forward_speed")})

    # Immutable: copies (Drake clones abstract values) share the trajectories.
    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    @property
    def t_start(self) -> float:
        return self._interval[0]

    @property
    def t_end(self) -> float:
        return self._interval[1]

    def _clamped(self, t: float) -> tuple[float, bool]:
        """(t clamped to [t_start, t_end], whether t was inside)."""
        t_start, t_end = self._interval
        return min(max(t, t_start), t_end), t_start <= t <= t_end

    def _leg_length_rates(self, tc: float, inside: bool) -> tuple[float, float]:
        if not inside or not self._has_segments["leg_length"]:
            return 0.0, 0.0
        pp = self.leg_length
        return float(pp.EvalDerivative(tc, 1)[0, 0]), float(pp.EvalDerivative(tc, 2)[0, 0])

    def leg_length_sample(self, t: float) -> tuple[float, float, float]:
        """(L*, Ldot*, Lddot*) at absolute time t, as in :meth:`sample` (the
        task-space controller's stance needs only these)."""
        tc, inside = self._clamped(t)
        return (float(self.leg_length.value(tc)[0, 0]), *self._leg_length_rates(tc, inside))

    def twip_sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(theta*, thetadot*, xdot*, psidot*, L*, tau_w*) at absolute time t,
        as in :meth:`sample` (what the TV-LQR needs at 500 Hz)."""
        tc, inside = self._clamped(t)
        tilt = self.tilt
        return (float(tilt.value(tc)[0, 0]),
                float(tilt.EvalDerivative(tc, 1)[0, 0])
                if inside and self._has_segments["tilt"] else 0.0,
                float(self.forward_speed.value(tc)[0, 0]),
                float(self.yaw_rate.value(tc)[0, 0]),
                float(self.leg_length.value(tc)[0, 0]),
                float(self.wheel_torque.value(tc)[0, 0]))

    def sample(self, t: float) -> ReferenceSample:
        """Evaluate at absolute time t with explicit end-of-plan handling."""
        tc, inside = self._clamped(t)
        tilt, tilt_rate, speed, yaw_rate, L, torque = self.twip_sample(t)
        Ld, Ldd = self._leg_length_rates(tc, inside)
        return ReferenceSample(
            leg_length=L,
            leg_length_rate=Ld,
            leg_length_accel=Ldd,
            tilt=tilt,
            tilt_rate=tilt_rate,
            forward_speed=speed,
            forward_accel=(float(self.forward_speed.EvalDerivative(tc, 1)[0, 0])
                           if inside and self._has_segments["forward_speed"] else 0.0),
            yaw_rate=yaw_rate,
            wheel_torque=torque,
        )


def _constant(value: float, t0: float, t1: float) -> PiecewisePolynomial:
    return PiecewisePolynomial.ZeroOrderHold([t0, t1], np.array([[value, value]]))


def constant_reference(
    *,
    leg_length: float,
    forward_speed: float = 0.0,
    yaw_rate: float = 0.0,
    tilt: float = 0.0,
    wheel_torque: float = 0.0,
    t_start: float = 0.0,
    t_end: float = 1e6,
    mode: ControlMode = ControlMode.STANCE,
    version: int = 0,
) -> TrackingReference:
    """Balancing (all zero), driving (forward_speed) or turning (yaw_rate)."""
    return TrackingReference(
        mode=mode,
        leg_length=_constant(leg_length, t_start, t_end),
        tilt=_constant(tilt, t_start, t_end),
        forward_speed=_constant(forward_speed, t_start, t_end),
        yaw_rate=_constant(yaw_rate, t_start, t_end),
        wheel_torque=_constant(wheel_torque, t_start, t_end),
        version=version,
    )


def reference_from_samples(
    times,
    *,
    leg_length,
    tilt=None,
    forward_speed=None,
    yaw_rate=None,
    wheel_torque=None,
    mode: ControlMode = ControlMode.STANCE,
    version: int = 0,
) -> TrackingReference:
    """A reference through samples (cubic splines with zero end slopes;
    missing channels are zero)."""
    times = np.asarray(times, dtype=float)
    zeros = np.zeros_like(times)

    def spline(values):
        values = zeros if values is None else np.asarray(values, dtype=float)
        return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            times, values.reshape(1, -1), np.zeros((1, 1)), np.zeros((1, 1))
        )

    return TrackingReference(
        mode=mode,
        leg_length=spline(leg_length),
        tilt=spline(tilt),
        forward_speed=spline(forward_speed),
        yaw_rate=spline(yaw_rate),
        wheel_torque=spline(wheel_torque),
        version=version,
    )


class ReferenceSource(LeafSystem):
    """Holds one :class:`TrackingReference` on an abstract output.

    .. pydrake_system::

        name: ReferenceSource
        output_ports:
        - reference

    The output depends on nothing (not even time), so its cache entry is
    computed once and every consumer gets the same object. (A
    ``ConstantValueSource``'s output depends on time: at every time step it
    deep-copies the Python value, ~1 ms for a 10 s plan in 10 ms splines.)
    The reference is a constant of the system, like ConstantValueSource's.
    """

    def __init__(self, reference: TrackingReference):
        super().__init__()
        self._value = reference
        self.DeclareAbstractOutputPort(
            "reference", lambda: AbstractValue.Make(reference), self._calc,
            prerequisites_of_calc={self.nothing_ticket()})

    def _calc(self, context, output):
        output.set_value(self._value)
