"""Flight-phase planning, paper Sec. IV, eq. (flightplan).

In flight the CoM is ballistic and the angular momentum h = I(L) thetadot,
I = m_b m_w / M L^2, is conserved, so the leg length L(t) is the only free
(kinematic) degree of freedom. From the take-off state:

- T_top = c_z dot(0) / g (clamped at 0 if the CoM is already falling);
- T_f solves c_z(T_f) = ground(x_land) + r + m_b/M L_TD cos(theta_TD), the
  descending root (``model.flight_time``), with the ground height taken under
  the planned landing point x_land = c_x(T_f) - m_b/M L_TD sin(theta_TD), so
  steps and slopes are handled. theta_TD = theta(T_f) depends on L(t) through
  thetadot = h / I(L(t)), so T_f and the QP below are iterated to a fixed
  point (``time_tolerance``);
- L(t) is a polynomial of degree N (``degree``) in s = t / T_f solving the QP

      min  (L(T_top) - L_des)^2 + eps * int_0^T_f Lddot(t)^2 dt
      s.t. L(0) = L_0, Ldot(0) = Ldot_0, L(T_f) = L_TD, Ldot(T_f) = Ldot_TD,
           L_min <= L(t_i) <= L_max at t_i = T_f i / (n + 1), i = 1..n.

  The paper's cost alone is degenerate (one scalar target, four equalities);
  the small eps int Lddot^2 regulariser makes it strictly convex. The
  equalities are eliminated with a null-space basis and the inequality QP is
  solved with DAQP.
- theta(t) = theta_0 + int_0^t h / I(L) is integrated by Gauss-Legendre
  quadrature on ``theta_segments`` pieces and stored as a cubic Hermite
  spline with the exact rate at the knots.

No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed``
reads :class:`FlightPlannerConfig`'s field types from its annotations.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import daqp
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.wslip.model import (
    WslipParams,
    com,
    com_velocity,
    flight_time,
    leg_inertia,
)


class FlightPlanError(RuntimeError):
    """The flight QP is infeasible or the take-off state cannot land."""


@dataclass
class FlightPlannerConfig:
    """Settings of the flight planner, eq. (flightplan)."""

    # Desired leg length at the CoM apex, L_des [m]; retract for clearance.
    L_des: float = bounded(0.5, 0.0, None, lo_open=True)
    # Leg length at touchdown, L_TD [m].
    L_TD: float = bounded(0.7, 0.0, None, lo_open=True)
    # Leg-length rate at touchdown, Ldot_TD [m/s] (negative: still retracting).
    Ldot_TD: float = bounded(0.0, -5.0, 5.0)
    # Lower bound on L(t) at the constraint samples [m].
    L_min: float = bounded(0.35, 0.0, None, lo_open=True)
    # Upper bound on L(t) at the constraint samples [m].
    L_max: float = bounded(0.9, 0.0, None, lo_open=True)
    # Weight eps of the regulariser eps * int Lddot^2 dt [s^3].
    epsilon: float = bounded(1e-6, 0.0, 1.0, lo_open=True)
    # Degree N of the leg-length polynomial (N + 1 coefficients, 4 fixed by equalities).
    degree: int = bounded(7, 4, 15)
    # Number n of interior samples where L_min <= L <= L_max is imposed.
    num_constraint_samples: int = bounded(20, 0, 500)
    # Largest number of T_f / theta_TD fixed-point iterations.
    max_iterations: int = bounded(30, 1, 1000)
    # Convergence tolerance on T_f between iterations [s].
    time_tolerance: float = bounded(1e-10, 0.0, 1e-3, lo_open=True)
    # Number of spline pieces for theta(t) (Gauss-Legendre per piece).
    theta_segments: int = bounded(64, 2, 10000)

    def validate(self, path: str = "") -> None:
        pre = f"{path}." if path else ""
        if not self.L_min < self.L_max:
            raise ConfigError(f"{pre}L_min: {self.L_min:g} must be below L_max = {self.L_max:g}")
        if not self.L_min <= self.L_TD <= self.L_max:
            raise ConfigError(
                f"{pre}L_TD: {self.L_TD:g} is outside [L_min, L_max] = "
                f"[{self.L_min:g}, {self.L_max:g}]"
            )


@dataclass(frozen=True)
class FlightPlan:
    """A planned flight (immutable; copies share the trajectories).

    All trajectories use absolute time on [t_takeoff, t_touchdown].
    """

    # Take-off time [s] (absolute).
    t_takeoff: float
    # Planned touchdown time t_takeoff + T_f [s].
    t_touchdown: float
    # Apex time T_top after take-off [s].
    T_top: float
    # Flight duration T_f [s].
    T_f: float
    # W-SLIP state at take-off (8).
    takeoff_state: np.ndarray
    # Leg length L(t) [m], a single polynomial piece of degree N.
    leg_length: PiecewisePolynomial
    # Leg angle theta(t) [rad] from conservation of I thetadot.
    theta: PiecewisePolynomial
    # CoM (c_x, c_z)(t) [m], ballistic; c_z above the datum.
    com: PiecewisePolynomial
    # Conserved angular momentum about the CoM, h = I(L) thetadot [kg m^2/s].
    angular_momentum: float
    # Planned touchdown angle theta(T_f) [rad].
    theta_touchdown: float
    # Planned wheel x at touchdown [m].
    landing_x: float
    # Terrain height under the landing point [m].
    landing_ground_height: float
    # Coefficients c_k of L = sum c_k s^k, s = (t - t_takeoff) / T_f.
    coefficients: np.ndarray
    # Whether the T_f / theta_TD iteration met the tolerance.
    converged: bool
    # Number of fixed-point iterations used.
    iterations: int

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def leg_length_command(self, t: float) -> np.ndarray:
        """(L, Ldot, Lddot) at time t; before/after the plan, hold the end value."""
        if t <= self.t_takeoff:
            t = self.t_takeoff
        elif t >= self.t_touchdown:
            return np.array([float(self.leg_length.value(self.t_touchdown)[0, 0]), 0.0, 0.0])
        pp = self.leg_length
        return np.array(
            [
                float(pp.value(t)[0, 0]),
                float(pp.EvalDerivative(t, 1)[0, 0]),
                float(pp.EvalDerivative(t, 2)[0, 0]),
            ]
        )


# ---------------------------------------------------------------------------
# The leg-length QP.


def _basis(s: float, N: int, derivative: int) -> np.ndarray:
    """d^k/ds^k [1, s, ..., s^N] at s."""
    out = np.zeros(N + 1)
    for j in range(derivative, N + 1):
        coef = math.perm(j, derivative)
        out[j] = coef * s ** (j - derivative)
    return out


def _acceleration_gram(N: int) -> np.ndarray:
    """G with int_0^1 (d^2 L / ds^2)^2 ds = c^T G c."""
    G = np.zeros((N + 1, N + 1))
    for j in range(2, N + 1):
        for k in range(2, N + 1):
            G[j, k] = j * (j - 1) * k * (k - 1) / (j + k - 3)
    return G


@dataclass(frozen=True)
class LegLengthQp:
    """The QP of eq. (flightplan) over c (monomials in s = t / T_f).

    min 1/2 c^T H c + f^T c  s.t.  A_eq c = b_eq,  lo <= A_in c <= hi.
    The constant term (L_des^2) is dropped.
    """

    H: np.ndarray
    f: np.ndarray
    A_eq: np.ndarray
    b_eq: np.ndarray
    A_in: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    sample_times: np.ndarray


def leg_length_qp(
    config: FlightPlannerConfig, T_f: float, T_top: float, L0: float, Ld0: float
) -> LegLengthQp:
    """Assemble the leg-length QP for a flight of duration T_f."""
    N = config.degree
    s_top = min(max(T_top / T_f, 0.0), 1.0)
    phi_top = _basis(s_top, N, 0)
    H = 2.0 * np.outer(phi_top, phi_top) + 2.0 * config.epsilon / T_f**3 * _acceleration_gram(N)
    f = -2.0 * config.L_des * phi_top
    A_eq = np.vstack(
        [_basis(0.0, N, 0), _basis(0.0, N, 1) / T_f, _basis(1.0, N, 0), _basis(1.0, N, 1) / T_f]
    )
    b_eq = np.array([L0, Ld0, config.L_TD, config.Ldot_TD])
    n = config.num_constraint_samples
    s_i = np.arange(1, n + 1) / (n + 1)
    A_in = np.array([_basis(s, N, 0) for s in s_i]).reshape(n, N + 1)
    return LegLengthQp(
        H=H, f=f, A_eq=A_eq, b_eq=b_eq, A_in=A_in,
        lo=np.full(n, config.L_min), hi=np.full(n, config.L_max), sample_times=s_i * T_f,
    )


def solve_leg_length_qp(qp: LegLengthQp) -> np.ndarray:
    """Solve the QP (null-space elimination of the equalities, then DAQP)."""
    c_p, *_ = np.linalg.lstsq(qp.A_eq, qp.b_eq, rcond=None)
    _, sv, Vt = np.linalg.svd(qp.A_eq)
    Z = Vt[len(sv):].T
    Hr = Z.T @ qp.H @ Z
    Hr = 0.5 * (Hr + Hr.T)
    fr = Z.T @ (qp.H @ c_p + qp.f)
    if qp.A_in.shape[0] == 0:
        return c_p + Z @ np.linalg.solve(Hr, -fr)
    Ar = qp.A_in @ Z
    off = qp.A_in @ c_p
    y, _, exitflag, _ = daqp.solve(
        Hr, fr, np.ascontiguousarray(Ar), qp.hi - off, qp.lo - off,
        np.zeros(len(qp.lo), dtype=np.intc),
    )
    if exitflag != 1:
        raise FlightPlanError(
            f"flight leg-length QP failed (DAQP exit flag {exitflag}): the take-off leg state "
            f"cannot reach L_TD within [L_min, L_max]"
        )
    return c_p + Z @ np.asarray(y)


# ---------------------------------------------------------------------------
# theta(t) from angular momentum conservation.

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def _theta_knots(p: WslipParams, c: np.ndarray, T_f: float, th0: float, h: float, K: int):
    """theta and thetadot at K + 1 uniform knots on [0, T_f]."""
    mu = p.m_b * p.m_w / p.M
    knots = np.linspace(0.0, T_f, K + 1)
    # Gauss-Legendre nodes of every piece, in s = t / T_f.
    half = 0.5 * (knots[1] - knots[0])
    mids = 0.5 * (knots[:-1] + knots[1:])
    nodes = (mids[:, None] + half * _GL_NODES[None, :]) / T_f
    L_nodes = np.polynomial.polynomial.polyval(nodes, c)
    pieces = half * (_GL_WEIGHTS[None, :] / L_nodes**2).sum(axis=1)
    theta = th0 + h / mu * np.concatenate([[0.0], np.cumsum(pieces)])
    L_knots = np.polynomial.polynomial.polyval(knots / T_f, c)
    if np.any(L_knots <= 0.0) or np.any(L_nodes <= 0.0):
        raise FlightPlanError("flight plan: the leg length reaches zero")
    return knots, theta, h / (mu * L_knots**2)


def plan_flight(
    p: WslipParams,
    config: FlightPlannerConfig,
    takeoff_state,
    t_takeoff: float = 0.0,
    terrain: Callable[[float], float] | None = None,
) -> FlightPlan:
    """Solve eq. (flightplan) for a take-off at ``t_takeoff`` from ``takeoff_state``.

    ``terrain`` maps x to ground height above the datum (default flat at 0);
    heights in the state (z) use the same datum. Raises FlightPlanError if
    the CoM never comes down to the touchdown height or the QP is infeasible.
    """
    ground = terrain if terrain is not None else (lambda x: 0.0)
    s = np.asarray(takeoff_state, dtype=float).reshape(8)
    x, z, L0, th0, xd, zd, Ld0, thd0 = s
    a = p.m_b / p.M
    cx0, cz0 = com(p, x, z, L0, th0)
    cxd0, czd0 = com_velocity(p, xd, zd, L0, th0, Ld0, thd0)
    h = float(leg_inertia(p, L0) * thd0)
    T_top = max(czd0 / p.g, 0.0)

    def touchdown_time(th_td: float, T_guess: float) -> tuple[float, float, float]:
        x_land = cx0 + cxd0 * T_guess - a * config.L_TD * math.sin(th_td)
        gh = float(ground(x_land))
        try:
            T = flight_time(p, cz0, czd0, config.L_TD, th_td, gh)
        except ValueError as e:
            raise FlightPlanError(str(e)) from None
        x_land = cx0 + cxd0 * T - a * config.L_TD * math.sin(th_td)
        return T, x_land, gh

    T, x_land, gh = touchdown_time(th0, 0.0)
    converged = False
    iterations = 0
    for it in range(1, config.max_iterations + 1):
        iterations = it
        if T <= 0.0:
            raise FlightPlanError(f"flight plan: non-positive flight time {T:g} s")
        c = solve_leg_length_qp(leg_length_qp(config, T, T_top, L0, Ld0))
        knots, theta, thetad = _theta_knots(p, c, T, th0, h, config.theta_segments)
        th_td = float(theta[-1])
        T_new, x_land, gh = touchdown_time(th_td, T)
        if abs(T_new - T) < config.time_tolerance:
            converged = True
            break
        T = T_new

    # Recompute the landing point with the final theta_TD (reported, not iterated).
    x_land = cx0 + cxd0 * T - a * config.L_TD * math.sin(th_td)

    N = config.degree
    s_nodes = 0.5 - 0.5 * np.cos(np.pi * np.arange(N + 1) / N)  # Chebyshev-Lobatto, increasing
    L_nodes = np.polynomial.polynomial.polyval(s_nodes, c)
    leg_pp = PiecewisePolynomial.LagrangeInterpolatingPolynomial(
        list(t_takeoff + s_nodes * T), [np.array([[v]]) for v in L_nodes]
    )
    theta_pp = PiecewisePolynomial.CubicHermite(
        t_takeoff + knots, theta.reshape(1, -1), thetad.reshape(1, -1)
    )
    com_end = np.array([cx0 + cxd0 * T, cz0 + czd0 * T - 0.5 * p.g * T**2])
    com_pp = PiecewisePolynomial.CubicHermite(
        [t_takeoff, t_takeoff + T],
        np.column_stack([[cx0, cz0], com_end]),
        np.column_stack([[cxd0, czd0], [cxd0, czd0 - p.g * T]]),
    )
    return FlightPlan(
        t_takeoff=float(t_takeoff), t_touchdown=float(t_takeoff + T), T_top=float(T_top),
        T_f=float(T), takeoff_state=s.copy(), leg_length=leg_pp, theta=theta_pp, com=com_pp,
        angular_momentum=h, theta_touchdown=th_td, landing_x=float(x_land),
        landing_ground_height=float(gh), coefficients=np.asarray(c).copy(),
        converged=converged, iterations=iterations,
    )


# ---------------------------------------------------------------------------
# The planner as a Drake system.


@dataclass(frozen=True)
class _LatchedPlan:
    """Abstract state of FlightPlannerSystem: the plan for one take-off."""

    t_takeoff: float
    plan: FlightPlan | None
    error: str

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


class FlightPlannerSystem(LeafSystem):
    """Solves eq. (flightplan) once per take-off and keeps the plan.

    .. pydrake_system::

        name: FlightPlannerSystem
        input_ports:
        - takeoff_state
        output_ports:
        - flight_plan
        - flight_leg_length

    ``takeoff_state`` is (t_takeoff, W-SLIP state at take-off): 9 numbers,
    t_takeoff NaN while there is none. Connect it to
    ``WslipPlant.takeoff_state``, or let a phase switcher latch its own
    take-off record: a new t_takeoff triggers a new plan. The plan is kept in
    abstract state, latched by an unrestricted update at every step (or, with
    ``latch_period``, a periodic one at ``latch_period`` and ``latch_offset``:
    for a record that only changes at a periodic system's ticks); until that
    update has run (the first step of the flight) the ``flight_plan`` output
    solves from the input directly, so the plan is available at the take-off
    instant itself. Either way it is solved once per take-off (the output is
    cached on the take-off record).

    ``terrain`` maps world x to the ground height; the take-off state's z is
    the height above the ground under the take-off point (the projection's),
    so the plan's heights are measured from that ground.

    ``flight_plan`` holds a :class:`FlightPlan`, or None before the first
    take-off or if planning failed (:class:`FlightPlanError`; see
    :meth:`get_error_message`; the plant's leg is then force-driven).
    ``flight_leg_length``
    is (L, Ldot, Lddot) of the current plan at the context time (held at the
    touchdown length after the planned touchdown), NaN without a plan; wire
    it to ``WslipPlant.flight_leg_length``.
    """

    def __init__(
        self,
        params: WslipParams | None = None,
        config: FlightPlannerConfig | None = None,
        terrain: Callable[[float], float] | None = None,
        *,
        latch_period: float | None = None,
        latch_offset: float = 0.0,
    ):
        super().__init__()
        self._p = params if params is not None else WslipParams()
        self._config = config if config is not None else FlightPlannerConfig()
        self._terrain = terrain
        self._takeoff_port = self.DeclareVectorInputPort("takeoff_state", 9)
        self._latch_index = self.DeclareAbstractState(AbstractValue.Make(None))
        prereq = {
            self.abstract_state_ticket(self._latch_index),
            self._takeoff_port.ticket(),
        }
        self._plan_port = self.DeclareAbstractOutputPort(
            "flight_plan", lambda: AbstractValue.Make(None), self._calc_plan,
            prerequisites_of_calc=prereq,
        )
        self._leg_port = self.DeclareVectorOutputPort(
            "flight_leg_length", 3, self._calc_leg_length,
            prerequisites_of_calc=prereq | {self.time_ticket()},
        )
        if latch_period is None:
            self.DeclarePerStepUnrestrictedUpdateEvent(self._latch)
        else:
            self.DeclarePeriodicUnrestrictedUpdateEvent(latch_period, latch_offset, self._latch)

    @property
    def config(self) -> FlightPlannerConfig:
        return self._config

    def get_takeoff_state_input_port(self):
        return self._takeoff_port

    def get_flight_plan_output_port(self):
        return self._plan_port

    def get_flight_leg_length_output_port(self):
        return self._leg_port

    def _record(self, context) -> np.ndarray | None:
        if not self._takeoff_port.HasValue(context):
            return None
        rec = self._takeoff_port.Eval(context)
        return rec if math.isfinite(rec[0]) else None

    def _latched(self, context) -> _LatchedPlan | None:
        return context.get_abstract_state(self._latch_index).get_value()

    def _solve(self, rec) -> _LatchedPlan:
        terrain = self._terrain
        if terrain is not None:
            # The take-off state's z is above the ground under the take-off
            # point: the landing ground is measured from that ground too.
            datum = float(terrain(float(rec[1])))

            def terrain(x, world=self._terrain):
                return float(world(x)) - datum
        try:
            plan = plan_flight(self._p, self._config, rec[1:], rec[0], terrain)
            return _LatchedPlan(float(rec[0]), plan, "")
        except FlightPlanError as e:
            return _LatchedPlan(float(rec[0]), None, str(e))

    def _calc_latched(self, context) -> _LatchedPlan | None:
        stored = self._latched(context)
        rec = self._record(context)
        if rec is None or (stored is not None and stored.t_takeoff == rec[0]):
            return stored
        return self._solve(rec)

    def _calc_plan(self, context, value):
        latched = self._calc_latched(context)
        value.set_value(None if latched is None else latched.plan)

    def _latch(self, context, state):
        rec = self._record(context)
        stored = self._latched(context)
        if rec is None or (stored is not None and stored.t_takeoff == rec[0]):
            return EventStatus.DidNothing()
        plan = self._plan_port.Eval(context)
        latched = _LatchedPlan(float(rec[0]), plan, "")
        if plan is None:
            latched = self._solve(rec)
        state.get_mutable_abstract_state(self._latch_index).set_value(latched)
        return EventStatus.Succeeded()

    def get_error_message(self, context) -> str:
        """Why the latest take-off has no plan ("" if it has one or none was tried)."""
        latched = self._latched(context)
        return "" if latched is None else latched.error

    def _calc_leg_length(self, context, output: BasicVector):
        plan = self._plan_port.Eval(context)
        if plan is None:
            output.SetFromVector(np.full(3, np.nan))
            return
        output.SetFromVector(plan.leg_length_command(context.get_time()))
