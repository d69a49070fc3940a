"""Plan and target types shared by the W-SLIP stance planner and its users.

- :class:`PlanKind`: TAKEOFF or LANDING (paper, Remark 1).
- :class:`StanceTarget`: what a stance plan must reach at an *absolute* terminal
  time: flat outputs (L, Ldot, Lddot, theta, thetadot, thetaddot) and the wheel's
  speed and acceleration (v_T, vdot_T). Frozen, so it compares by value.
- :class:`PlanDiagnostics`: per-step solve times, limits, terminal error,
  success flag and message.
- :class:`StancePlan`: one solution of the Sec. III-B pipeline on
  [t_start, t_end] (absolute simulation time).

Representation of a plan. The flat outputs are degree-N polynomials in the
normalised time s = (t - t_start) / T, T = t_end - t_start, stored as
shifted-Legendre coefficients (``coeffs``, shape (2, N + 1): rows L and theta)
because a monomial basis is badly conditioned at N = 15. x*(t), xdot*(t) and the
inputs tau_w*(t), dL*(t) are stored as samples on ``sample_times`` (the flat map
evaluated there). x* and xdot* are shifted-Legendre series in s too
(``x_coeffs``, ``xdot_coeffs``): the exact double and single integrals of a
least-squares Legendre fit of u_x* (accurate to ~1e-6 of the flat map).

Evaluation (all take absolute time t):

- :meth:`StancePlan.flat_outputs`, :meth:`StancePlan.inputs`,
  :meth:`StancePlan.accelerations`, :meth:`StancePlan.state` evaluate the
  polynomials exactly (the inputs by the flat map, ``model.inputs_from_flat_outputs``).
- End-of-plan handling: t is clamped to [t_start, t_end]. Before t_start the
  plan reports its initial values; after t_end it *holds the terminal values of
  every quantity, derivatives included* (L(t_end), Ldot(t_end), Lddot(t_end),
  ..., tau_w(t_end), dL(t_end)); it does not extrapolate. (A Drake
  PiecewisePolynomial would clamp its value but keep the last slope in its
  derivative; we never differentiate a PiecewisePolynomial past its end.)
- Properties ``L``, ``theta``, ``x``, ``xdot``, ``tau_w``, ``dL`` give
  absolute-time Drake ``PiecewisePolynomial`` s, built on first use and cached.
  L*, theta*, x*, xdot* are exact (one Taylor re-expansion of the series per
  segment); tau_w*, dL* are cubic Hermite through the samples with finite-difference
  slopes (for plotting; controllers should call :meth:`inputs`). Use
  :meth:`clamp_time` before evaluating their derivatives.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as npleg
from pydrake.polynomial import Polynomial
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.wslip.model import WslipParams, inputs_from_flat_outputs

#: Order of the flat-output vector used everywhere: y = (L, Ld, Ldd, th, thd, thdd).
FLAT_OUTPUT_NAMES = ("L", "Ld", "Ldd", "theta", "thetad", "thetadd")
#: Order of the terminal-error vector in :class:`PlanDiagnostics`.
TERMINAL_ERROR_NAMES = FLAT_OUTPUT_NAMES + ("v", "vd")
#: Names of the timed steps of one replan (Sec. III-B), in order.
STEP_NAMES = ("dxref", "dlref", "integrate", "fit", "final_qp", "flat_map")


class PlanKind(enum.Enum):
    """Which use of the stance planner (paper, Remark 1)."""

    TAKEOFF = "takeoff"
    LANDING = "landing"


@dataclass(frozen=True)
class StanceTarget:
    """Terminal condition of a stance plan, at absolute time ``t_end``.

    Take-off: a valid take-off state. Landing: steady forward motion at the
    commanded speed and standing leg length (theta = 0, rates 0).
    """

    # TAKEOFF or LANDING.
    kind: PlanKind
    # Absolute simulation time [s] at which the terminal state must be reached.
    t_end: float
    # Terminal leg length L_T [m].
    L: float
    # Terminal leg-length rate Ldot_T [m/s].
    Ld: float = 0.0
    # Terminal leg-length acceleration Lddot_T [m/s^2].
    Ldd: float = 0.0
    # Terminal leg angle theta_T [rad] (base ahead of the axle positive).
    theta: float = 0.0
    # Terminal leg-angle rate [rad/s].
    thetad: float = 0.0
    # Terminal leg-angle acceleration [rad/s^2].
    thetadd: float = 0.0
    # Terminal wheel-axle speed v_T = xdot(T) [m/s].
    v: float = 0.0
    # Terminal wheel-axle acceleration vdot_T = xddot(T) [m/s^2].
    vd: float = 0.0

    def flat_outputs(self) -> np.ndarray:
        """y_d = (L, Ld, Ldd, theta, thetad, thetadd) of eq. (df_plan)."""
        return np.array([self.L, self.Ld, self.Ldd, self.theta, self.thetad, self.thetadd])

    def terminal_vector(self) -> np.ndarray:
        """(L, Ld, Ldd, theta, thetad, thetadd, v, vd); see TERMINAL_ERROR_NAMES."""
        return np.array([*self.flat_outputs(), self.v, self.vd])


@dataclass
class PlanDiagnostics:
    """What happened in one solve. ``success`` False means: do not use the plan."""

    # True if every QP solved and the plan respects the limits.
    success: bool = False
    # Human-readable one-line summary (failure reason, if any).
    message: str = ""
    # The limit that binds when the target cannot be met: "wheel_torque",
    # "leg_force", "normal_force" (the wheel would lift off), or None.
    binding_limit: str | None = None
    # Wall time of each step in ms, keys STEP_NAMES (a missing key: not reached).
    step_ms: dict[str, float] = field(default_factory=dict)
    # Wall time of the whole solve [ms].
    total_ms: float = 0.0
    # max |tau_w*| over the check samples [N m].
    max_wheel_torque: float = 0.0
    # max |K dL*| over the check samples [N].
    max_leg_force: float = 0.0
    # min over the check samples of the ground normal force N [N] (< 0: lift-off).
    min_normal_force: float = 0.0
    # plan(t_end) - target, ordered as TERMINAL_ERROR_NAMES.
    terminal_error: np.ndarray = field(default_factory=lambda: np.full(8, np.nan))
    # daqp exit flag of the spring-mass QP (1 = optimal).
    qp_exitflag: int = 0


# ---------------------------------------------------------------------------
# Shifted-Legendre basis on s in [0, 1].


@lru_cache(maxsize=64)
def legendre_derivative_matrix(degree: int) -> np.ndarray:
    """D with D @ c = coefficients of d/ds of the series c (shifted Legendre)."""
    n = degree + 1
    D = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0
        d = npleg.legder(e) * 2.0  # d/ds = 2 d/dx for x = 2 s - 1
        D[: d.size, j] = d
    D.setflags(write=False)
    return D


def legendre_basis(s, degree: int, nderiv: int = 0) -> np.ndarray:
    """Values of the nderiv-th s-derivative of P_0..P_N at s; shape (len(s), N + 1)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    V = npleg.legvander(2.0 * s - 1.0, degree)
    if nderiv:
        V = V @ np.linalg.matrix_power(legendre_derivative_matrix(degree), nderiv)
    return V


def _legendre_row(s: float, degree: int) -> np.ndarray:
    """P_0(2s-1) .. P_N(2s-1) by the three-term recurrence (fast, scalar s)."""
    x = 2.0 * s - 1.0
    out = [1.0, x]
    for k in range(1, degree):
        out.append(((2 * k + 1) * x * out[k] - k * out[k - 1]) / (k + 1))
    return np.array(out[: degree + 1])


@lru_cache(maxsize=64)
def _taylor_tensor(degree: int, n_segments: int) -> np.ndarray:
    """W[a, j] = (d^j/ds^j basis at segment start a) / j!; shape (n_seg, N+1, N+1)."""
    starts = np.arange(n_segments) / n_segments
    D = legendre_derivative_matrix(degree)
    V = legendre_basis(starts, degree)
    W = np.empty((n_segments, degree + 1, degree + 1))
    Dj = np.eye(degree + 1)
    for j in range(degree + 1):
        W[:, j, :] = V @ Dj / math.factorial(j)
        Dj = Dj @ D
    W.setflags(write=False)
    return W


def legendre_to_piecewise(
    c: np.ndarray, t_start: float, duration: float, n_segments: int
) -> PiecewisePolynomial:
    """The series sum_k c_k P_k((t - t_start)/T) as an absolute-time scalar PP.

    Each of ``n_segments`` equal segments carries the exact Taylor expansion of
    the polynomial about its own start (well conditioned, unlike one global
    monomial expansion).
    """
    degree = c.size - 1
    W = _taylor_tensor(degree, n_segments)
    taylor = W @ c  # (n_seg, N+1): j-th s-derivative / j! at each start
    scale = duration ** -np.arange(degree + 1)  # (d/dt)^j = T^-j (d/ds)^j
    breaks = t_start + duration * np.arange(n_segments + 1) / n_segments
    polys = [np.array([[Polynomial(row * scale)]]) for row in taylor]
    return PiecewisePolynomial(polys, list(breaks))


def _hermite_slopes(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second-order finite-difference slopes of samples y(t) (non-uniform t)."""
    return np.gradient(y, t, edge_order=2)


# ---------------------------------------------------------------------------


@dataclass
class StancePlan:
    """One stance plan on [t_start, t_end]; see the module docstring."""

    # TAKEOFF or LANDING (copied from the target).
    kind: PlanKind
    # Absolute start time [s] (the time of the measured state it starts from).
    t_start: float
    # Absolute end time [s] (the target's terminal time).
    t_end: float
    # The target this plan was solved for.
    target: StanceTarget
    # The W-SLIP parameters the plan was made with (used by the flat map).
    params: WslipParams
    # Shifted-Legendre coefficients in s of L* (row 0) and theta* (row 1).
    coeffs: np.ndarray
    # Measured 8-state (x, z, L, theta, xdot, zdot, Ldot, thetadot) at t_start.
    initial_state: np.ndarray
    # Shifted-Legendre coefficients in s of x*(t) [m].
    x_coeffs: np.ndarray
    # Shifted-Legendre coefficients in s of xdot*(t) [m/s].
    xdot_coeffs: np.ndarray
    # Absolute sample times of x*, xdot*, tau_w*, dL* (t_start .. t_end).
    sample_times: np.ndarray
    # x*(t) samples [m].
    x_samples: np.ndarray
    # xdot*(t) samples [m/s].
    xdot_samples: np.ndarray
    # u_x*(t) = xddot*(t) samples [m/s^2].
    xddot_samples: np.ndarray
    # tau_w*(t) samples [N m].
    tau_w_samples: np.ndarray
    # dL*(t) samples [m].
    dL_samples: np.ndarray
    # Solve diagnostics.
    diagnostics: PlanDiagnostics = field(default_factory=PlanDiagnostics)
    # Number of segments of the exact L*, theta* PiecewisePolynomials.
    pp_segments: int = 8

    def __post_init__(self):
        self.coeffs = np.asarray(self.coeffs, dtype=float)
        self._degree = self.coeffs.shape[1] - 1
        T = self.duration
        D = legendre_derivative_matrix(self._degree)
        rows = []
        for c in self.coeffs:
            d1 = D @ c
            rows += [c, d1 / T, (D @ d1) / T**2]
        # y(t) = E @ basis(s): rows ordered as FLAT_OUTPUT_NAMES.
        self._E = np.array(rows)
        self._cache: dict[str, PiecewisePolynomial] = {}

    # -- time ----------------------------------------------------------------
    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    @property
    def degree(self) -> int:
        return self._degree

    @property
    def success(self) -> bool:
        return self.diagnostics.success

    def clamp_time(self, t: float) -> float:
        """t clamped to [t_start, t_end] (the plan's end-of-plan rule)."""
        return min(max(float(t), self.t_start), self.t_end)

    def _s(self, t: float) -> float:
        return (self.clamp_time(t) - self.t_start) / self.duration

    # -- exact evaluation ------------------------------------------------------
    def flat_outputs(self, t: float) -> np.ndarray:
        """y(t) = (L, Ld, Ldd, theta, thetad, thetadd) at clamp(t)."""
        return self._E @ _legendre_row(self._s(t), self._degree)

    def flat_outputs_at(self, times) -> np.ndarray:
        """Vectorised :meth:`flat_outputs`; shape (6, len(times))."""
        times = np.clip(np.atleast_1d(np.asarray(times, dtype=float)), self.t_start, self.t_end)
        return self._E @ legendre_basis((times - self.t_start) / self.duration, self._degree).T

    def flat_map(self, t: float) -> tuple[float, float, float]:
        """(u_x, u_L, tau_w) from the flat map at clamp(t)."""
        L, Ld, Ldd, th, thd, thdd = self.flat_outputs(t)
        u_x, u_L, tau_w = inputs_from_flat_outputs(self.params, L, Ld, Ldd, th, thd, thdd)
        return float(u_x), float(u_L), float(tau_w)

    def inputs(self, t: float) -> np.ndarray:
        """Planned plant input (tau_w*, dL*) at clamp(t), unsaturated (zero if empty)."""
        if self.is_empty:
            return np.zeros(2)
        _, u_L, tau_w = self.flat_map(t)
        return np.array([tau_w, u_L])

    def accelerations(self, t: float) -> np.ndarray:
        """Planned (xddot, Lddot, thetaddot) at clamp(t)."""
        y = self.flat_outputs(t)
        u_x, _, _ = self.flat_map(t)
        return np.array([u_x, y[2], y[5]])

    def state(self, t: float) -> np.ndarray:
        """Planned 8-state (x, z = r, L, theta, xdot, 0, Ldot, thetadot) at clamp(t)."""
        tc = self.clamp_time(t)
        y = self.flat_outputs(tc)
        xs = 2.0 * self._s(tc) - 1.0
        x = float(npleg.legval(xs, self.x_coeffs))
        xd = float(npleg.legval(xs, self.xdot_coeffs))
        r = self.params.wheel_radius
        return np.array([x, r, y[0], y[3], xd, 0.0, y[1], y[4]])

    # -- Drake trajectories (built on first use) -------------------------------
    def _pp(self, name: str) -> PiecewisePolynomial:
        pp = self._cache.get(name)
        if pp is not None:
            return pp
        t = self.sample_times
        if name in ("L", "theta"):
            row = 0 if name == "L" else 1
            pp = legendre_to_piecewise(self.coeffs[row], self.t_start, self.duration,
                                       self.pp_segments)
        elif name in ("x", "xdot"):
            c = self.x_coeffs if name == "x" else self.xdot_coeffs
            pp = legendre_to_piecewise(c, self.t_start, self.duration, self.pp_segments)
        else:
            y = self.tau_w_samples if name == "tau_w" else self.dL_samples
            pp = PiecewisePolynomial.CubicHermite(t, y[None, :], _hermite_slopes(t, y)[None, :])
        self._cache[name] = pp
        return pp

    @property
    def L(self) -> PiecewisePolynomial:
        """L*(t), exact, absolute time."""
        return self._pp("L")

    @property
    def theta(self) -> PiecewisePolynomial:
        """theta*(t), exact, absolute time."""
        return self._pp("theta")

    @property
    def x(self) -> PiecewisePolynomial:
        """x*(t), the wheel axle's planned position."""
        return self._pp("x")

    @property
    def xdot(self) -> PiecewisePolynomial:
        """xdot*(t), the wheel axle's planned speed."""
        return self._pp("xdot")

    @property
    def tau_w(self) -> PiecewisePolynomial:
        """tau_w*(t) through the flat-map samples (plotting; use inputs())."""
        return self._pp("tau_w")

    @property
    def dL(self) -> PiecewisePolynomial:
        """dL*(t) through the flat-map samples (plotting; use inputs())."""
        return self._pp("dL")

    @property
    def is_empty(self) -> bool:
        """True for the placeholder a planner holds before its first solve."""
        return self.sample_times.size == 0

    @classmethod
    def placeholder(cls, params: WslipParams, message: str = "no plan yet") -> StancePlan:
        """An empty, unsuccessful plan whose inputs are zero (model value for ports)."""
        target = StanceTarget(kind=PlanKind.TAKEOFF, t_end=0.0, L=params.L0)
        empty = np.zeros(0)
        return cls(kind=PlanKind.TAKEOFF, t_start=-1.0, t_end=0.0, target=target,
                   params=params, coeffs=np.zeros((2, 1)), initial_state=np.zeros(8),
                   x_coeffs=np.zeros(1), xdot_coeffs=np.zeros(1),
                   sample_times=empty, x_samples=empty, xdot_samples=empty,
                   xddot_samples=empty, tau_w_samples=empty, dL_samples=empty,
                   diagnostics=PlanDiagnostics(success=False, message=message))

    # A plan is immutable once made (the PiecewisePolynomial cache is a pure
    # function of it), so copies share it: Drake clones abstract state and port
    # values often and this keeps that free.
    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self
