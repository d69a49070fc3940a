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

Sampling at 500 Hz: at construction each channel's segment polynomials are
copied into one table (break times, coefficients in increasing powers of
t - t_segment, as Drake stores them), evaluated by a compiled (numba) kernel
with Horner's rule: one call per tick gives all nine sample values, where
the trajectories' own ``value`` / ``EvalDerivative`` took nine binding calls.
Same values to rounding (tested against the trajectories); a channel
evaluates, like Drake's, at t clamped to its own [start, end].
"""

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, void
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.compiled import FLOAT, INDICES, MATRIX, OUT_VECTOR, VECTOR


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


#: The channels' order in the sampling table.
CHANNELS = ("leg_length", "tilt", "forward_speed", "yaw_rate", "wheel_torque")
#: Indices of the sample's fields (ReferenceSample order) in a sample vector.
(S_LEG_LENGTH, S_LEG_LENGTH_RATE, S_LEG_LENGTH_ACCEL, S_TILT, S_TILT_RATE, S_FORWARD_SPEED,
 S_FORWARD_ACCEL, S_YAW_RATE, S_WHEEL_TORQUE) = range(len(ReferenceSample._fields))


def _sampling_table(trajectories) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(breaks, coefficients, rows) of scalar ``trajectories`` (see the module
    doc): channel c has the segments rows[c]:rows[c + 1] of ``coefficients``
    (one row each, increasing powers, zero-padded) and the break times
    breaks[rows[c] + c : rows[c + 1] + c + 1]."""
    breaks, polys, rows = [], [], [0]
    for pp in trajectories:
        if pp.rows() != 1 or pp.cols() != 1:
            raise ValueError(f"a reference channel must be scalar, got {pp.rows()}x{pp.cols()}")
        n = pp.get_number_of_segments()
        breaks.extend(pp.get_segment_times() if n else [])
        polys.extend(np.asarray(pp.getPolynomial(i, 0, 0).GetCoefficients(), dtype=float)
                     for i in range(n))
        rows.append(rows[-1] + n)
    width = max((len(c) for c in polys), default=1)
    coefficients = np.zeros((len(polys), width))
    for i, c in enumerate(polys):
        coefficients[i, :len(c)] = c
    table = (np.array(breaks, dtype=float), coefficients, np.array(rows, dtype=np.int64))
    for array in table:
        array.flags.writeable = False
    return table


@njit(cache=True)
def _channel(breaks, coefficients, rows, c, t, k):
    """The k-th derivative (k <= 2) of channel c at t clamped to its own
    [start, end] (0 for a channel without segments). Compiled (numba)."""
    first, n = rows[c], rows[c + 1] - rows[c]
    if n == 0:
        return 0.0
    b = rows[c] + c  # this channel's first break
    t = min(max(t, breaks[b]), breaks[b + n])
    # The segment holding t, as Drake's get_segment_index: [t_i, t_i+1), the last closed.
    lo, hi = 0, n - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if breaks[b + mid] <= t:
            lo = mid
        else:
            hi = mid - 1
    s = t - breaks[b + lo]
    row = coefficients[first + lo]
    value = 0.0
    for p in range(len(row) - 1, k - 1, -1):  # Horner on the k-th derivative
        factor = 1.0
        for j in range(k):
            factor *= p - j
        value = value * s + factor * row[p]
    return value


@njit(void(VECTOR, MATRIX, INDICES, FLOAT, FLOAT, FLOAT, OUT_VECTOR), cache=True)
def _sample_kernel(breaks, coefficients, rows, t_start, t_end, t, out):
    """The sample at absolute time t, in ReferenceSample's order, into out (9):
    t clamped to [t_start, t_end], zero rates outside it. Compiled (numba)."""
    inside = t_start <= t <= t_end
    tc = min(max(t, t_start), t_end)
    out[S_LEG_LENGTH] = _channel(breaks, coefficients, rows, 0, tc, 0)
    out[S_TILT] = _channel(breaks, coefficients, rows, 1, tc, 0)
    out[S_FORWARD_SPEED] = _channel(breaks, coefficients, rows, 2, tc, 0)
    out[S_YAW_RATE] = _channel(breaks, coefficients, rows, 3, tc, 0)
    out[S_WHEEL_TORQUE] = _channel(breaks, coefficients, rows, 4, tc, 0)
    rates = inside  # zero rates and accelerations outside the plan
    out[S_LEG_LENGTH_RATE] = _channel(breaks, coefficients, rows, 0, tc, 1) if rates else 0.0
    out[S_LEG_LENGTH_ACCEL] = _channel(breaks, coefficients, rows, 0, tc, 2) if rates else 0.0
    out[S_TILT_RATE] = _channel(breaks, coefficients, rows, 1, tc, 1) if rates else 0.0
    out[S_FORWARD_ACCEL] = _channel(breaks, coefficients, rows, 2, tc, 1) if rates else 0.0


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
        # [t_start, t_end] and the sampling table (see the module doc).
        object.__setattr__(self, "_interval",
                           (self.leg_length.start_time(), self.leg_length.end_time()))
        object.__setattr__(self, "_table",
                           _sampling_table(getattr(self, name) for name in CHANNELS))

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

    def sample_values(self, t: float) -> np.ndarray:
        """:meth:`sample` at absolute time t as a vector (ReferenceSample's
        order; indices ``S_*``): one compiled call, for the 500 Hz path."""
        out = np.empty(len(ReferenceSample._fields))
        _sample_kernel(*self._table, *self._interval, t, out)
        return out

    def sample(self, t: float) -> ReferenceSample:
        """Evaluate at absolute time t with explicit end-of-plan handling
        (values held outside [t_start, t_end], rates and accelerations zero)."""
        return ReferenceSample(*self.sample_values(t).tolist())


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
