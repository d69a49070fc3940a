"""The TV-LQR's gain schedule: K_c(t), A_c(t), B_c(t), B_c^+(t) on a time grid."""

import math

import numpy as np
from numba import njit, void

from wslip_drake.compiled import FLOAT, MATRIX, OUT_VECTOR, VECTOR, FlatLayout
from wslip_drake.control.references import TrackingReference

#: Relative tolerance under which a plan's polynomial coefficients count as zero.
_CONSTANT_TOL = 1e-12
#: One node of the schedule, packed row-major: K_c (2 x 4), A_c (4 x 4),
#: B_c (4 x 2), B_c^+ (2 x 4).
GAINS = FlatLayout(("K", (2, 4)), ("A", (4, 4)), ("B", (4, 2)), ("B_pinv", (2, 4)))
G_K, G_A, G_B, G_B_PINV, N_GAINS = GAINS.offsets()


def plan_is_constant(reference: TrackingReference) -> bool:
    """Whether every channel of the plan is one constant over its whole span
    (then its gains are the infinite-horizon LQR's)."""
    for pp in (reference.leg_length, reference.tilt, reference.forward_speed,
               reference.yaw_rate, reference.wheel_torque):
        values = []
        for i in range(pp.get_number_of_segments()):
            coefficients = np.asarray(pp.getPolynomial(i, 0, 0).GetCoefficients(), dtype=float)
            scale = max(1.0, abs(coefficients[0]))
            if np.any(np.abs(coefficients[1:]) > _CONSTANT_TOL * scale):
                return False
            values.append(coefficients[0])
        if values and max(values) - min(values) > _CONSTANT_TOL * max(1.0, abs(values[0])):
            return False
    return True


@njit(void(VECTOR, MATRIX, FLOAT, OUT_VECTOR), cache=True)
def packed_gains_into(times, packed, t, out):
    """GainSchedule.packed_at into out (GAINS): the packed (K, A, B, B^+) rows
    linear between the nodes ``times``, held past the ends; zero if none."""
    n = times.shape[0]
    if n == 0:  # before initialisation: no feedback
        out[:] = 0.0
    elif n == 1 or t <= times[0]:
        out[:] = packed[0]
    elif t >= times[n - 1]:
        out[:] = packed[n - 1]
    else:
        i = np.searchsorted(times, t, side="right") - 1  # (bisect_right)
        w = (t - times[i]) / (times[i + 1] - times[i])
        for j in range(out.shape[0]):
            out[j] = (1.0 - w) * packed[i, j] + w * packed[i + 1, j]


#: _wheel_control_kernel's feedback: none (flight), the fixed gain without
#: D_w (safe mode), or the gain with the observer's D_w.


class GainSchedule:
    """K(t), A_c(t), B_c(t), B_c^+(t) on a time grid, for one reference version.

    Held in the controller's abstract state. Past the last node the last
    values hold (the reference holds there too).

    Immutable (its arrays are read-only): the controller replaces its
    schedule, never edits it, so copies share one object. Drake copies the
    abstract state at every unrestricted update, even one that does nothing
    (the 25 Hz gain tick): measured, 0.7 ms per copy of a 60 s schedule
    (its node times held as a Python list).
    """

    def __init__(self, *, version, times, K, A, B, truncated, constant, count,
                 flight=False):
        # Reference version these gains were computed for (None: none yet).
        self.version = version
        # Grid [s], ascending, absolute time.
        self.times = np.asarray(times, dtype=float)
        # Gains (N, 2, 4), model (N, 4, 4), (N, 4, 2) and B^+ (N, 2, 4).
        self.K, self.A, self.B = K, A, B
        self.B_pinv = np.linalg.pinv(B) if len(B) else B
        # The plan outlasts the horizon: refresh at every gain tick.
        self.truncated = truncated
        # The plan is constant (one node; K is the CARE gain).
        self.constant = constant
        # How many schedules this controller has computed (diagnostics, tests).
        self.count = count
        # Computed for a flight reference (K = 0: no wheel feedback).
        self.flight = flight
        # Per node (K, A, B, B^+) in one GAINS row, for the 500 Hz path's one
        # interpolation (packed_at).
        n = len(self.times)
        self._packed = np.concatenate([
            np.reshape(X, (n, math.prod(GAINS.shape(name)))) for X, name in zip(
                (self.K, self.A, self.B, self.B_pinv), GAINS.names, strict=True)], axis=1)
        for array in (self.times, self.K, self.A, self.B, self.B_pinv, self._packed):
            array.flags.writeable = False

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    @classmethod
    def empty(cls):
        return cls(version=None, times=np.zeros(0), K=np.zeros((0, 2, 4)),
                   A=np.zeros((0, 4, 4)), B=np.zeros((0, 4, 2)),
                   truncated=False, constant=False, count=0)

    def packed_at(self, t: float) -> list:
        """(K, A, B, B^+) at time t, linear between the nodes, as one GAINS
        row (a list)."""
        out = np.empty(N_GAINS)
        packed_gains_into(self.times, self._packed, t, out)
        return out.tolist()

    @property
    def packed(self) -> np.ndarray:
        """Per node (K, A, B, B^+) as GAINS rows, (N, N_GAINS) (read-only)."""
        return self._packed

    def at(self, t: float):
        """(K, A, B, B^+) at time t, linear between the nodes."""
        p = np.array(self.packed_at(t))
        return tuple(GAINS.view(p, name) for name in GAINS.names)


