"""Flatness-based W-SLIP stance planner (paper, Sec. III-B).

``StancePlannerConfig``   dataclass of tuning knobs (fields documented inline).
``StancePlanner(params=None, config=None)``
    ``.plan(t0, state, target, accelerations=None) -> StancePlan``
        One solve from the measured 8-state ``state`` = (x, z, L, theta, xdot,
        zdot, Ldot, thetadot) at absolute time ``t0`` toward ``target``
        (:class:`~wslip_drake.wslip.plans.StanceTarget`, absolute ``t_end``).
        ``accelerations`` = (Lddot, thetaddot) at t0 (y0 of eq. df_plan); None
        takes them from the reduced model under the reference inputs at t0.
        Never raises for an unreachable target: the returned plan's
        ``diagnostics`` say ``success``, ``binding_limit`` and ``message``.
    The five steps are public for tests: ``x_reference``, ``leg_reference``,
    ``integrate_reference``, ``fit_reference``, ``final_qp``.

The 25 Hz Drake system around it: :mod:`wslip_drake.wslip.stance_planner_system`.

Pipeline of one solve (horizon T = t_end - t0, normalised time s = t / T,
shifted-Legendre bases in s throughout for conditioning):

(a) ``x_reference``: eq. (dxref), min int xddot^2 s.t. xdot(0) = v0,
    xdot(T) = v_T, xddot(T) = vdot_T with xddot a polynomial; equality-only,
    closed-form KKT (a constant matrix, the horizon enters the right side only).
(b) ``leg_reference``: eq. (dlref), min int Lddot^2 over a polynomial L with
    L(0), Ldot(0), L(T), Ldot(T), Lddot(T) fixed (eliminated through a constant
    null-space basis) and, as inequalities at ``n_constraint_samples`` points,
    |u_L| <= (1 - force_margin) F / K, plus two state constraints (q in Q of
    eq. oc_planning_stance, Remark 2): L >= ``min_leg_length`` and the ground
    normal force M g + m_b Lddot >= ``min_normal_force`` (the wheel must not
    lift off before the commanded take-off). If the params carry a total leg
    force limit (``WslipParams.has_total_leg_force_limit``), also
    |K (L0 - L + u_L)| <= (1 - force_margin) F_tot(L) at the same samples; in
    the spring-mass model K (L0 - L + u_L) = m_b (Lddot + g), so with F_tot
    replaced by its line at each sample these are two linear rows per sample in
    the L coefficients (an affine F_tot: exact, one solve; the robot's sampled
    convex F_tot: its line at the previous solution's L, ``force_limit_passes``
    solves). Solved by
    daqp (one-shot ``daqp.solve``: the planner keeps no solver state, only
    constant matrices; the horizon only rescales two of them per solve). An infeasible QP is a
    failure with binding limit "leg_force"; the pipeline then continues with
    the unbounded QP so the diagnostics still describe a plan.
(c) ``integrate_reference``: fixed-step RK4 of the reduced model eq.
    (eom_rd_model) under (xddot_ref, u_L_ref).
(d) ``fit_reference``: least-squares degree-N fit of L_ref, theta_ref (a
    constant pseudo-inverse).
(e) ``final_qp``: eq. (df_plan) with Q1 = diag(q1), Q2 = diag(q2) and the
    equality Phi(0) gamma = y0; closed-form KKT per flat output (L and theta
    decouple for diagonal weights; the running cost is exact, integrated in
    closed form between polynomials). Extension, off with ``q2_speed = 0``:
    the paper leaves x underactuated, so xdot(T) misses v_T (by ~0.4 m/s for
    the paper's take-off, since theta_ref of (c) is an open-loop unstable
    pendulum); ``refine_terminal_speed`` adds q2_speed (xdot(T) - v_T)^2 to the
    theta block by ``speed_iterations`` Gauss-Newton steps on the flat map.
    Then u_x, u_L = dL*, tau_w* from the flat map at ``n_check_samples``
    points, x* and xdot* by spectral integration of u_x, and the checks:
    |tau_w*| <= wheel_torque_max, |K dL*| <= leg_force_max and, if active,
    |K (L0 - L* + dL*)| <= F_tot(L*) (each with relative ``limit_tolerance``;
    both leg checks report ``binding_limit`` "leg_force"), normal force >= 0,
    L > r and |theta| < 90 deg. ``diagnostics.max_leg_force`` is the actuator
    part max |K dL*|; the total force's worst ratio to F_tot(L*) is
    :meth:`StancePlanner.total_leg_force_ratio` (and is named in the message
    when it is the one exceeded).
"""

# No ``from __future__ import annotations``: pydrake's yaml_load_typed reads the
# config dataclasses' field types, which must not be strings.

import math
import time
from dataclasses import dataclass, field

import daqp
import numpy as np
from numpy.polynomial import legendre as npleg

from wslip_drake.config_loader import ConfigError, bounded, validate
from wslip_drake.wslip.model import WslipParams, inputs_from_flat_outputs
from wslip_drake.wslip.plans import (
    PlanDiagnostics,
    StancePlan,
    StanceTarget,
    legendre_basis,
)

__all__ = ["StancePlannerConfig", "StancePlanner"]

#: Order of the discrete flags vector of StancePlannerSystem.

@dataclass
class StancePlannerConfig:
    """Tuning of the stance planner (Sec. III-B). Weights are ordered
    (L, Ldot, Lddot, theta, thetadot, thetaddot) in SI units."""

    # Degree N of the flat-output polynomials, eq. (polypara) (paper: <= 15);
    # keep N >= leg_ref_degree, or the fit (d) smooths the force-limited push.
    degree: int = bounded(14, 3, 15)
    # Degree of the polynomial L_ref in the spring-mass QP (dlref).
    leg_ref_degree: int = bounded(12, 6, 20)
    # Degree of the polynomial xddot_ref in the double-integrator QP (dxref).
    x_ref_degree: int = bounded(3, 1, 15)
    # Default take-off horizon [s] for targets made by a driver (energy check: >= ~0.8 s).
    takeoff_horizon: float = bounded(0.9, 0.1, 5.0)
    # Default landing horizon [s] from touchdown to steady motion.
    landing_horizon: float = bounded(0.8, 0.1, 5.0)
    # Running weights Q1 of eq. (df_plan), one per flat-output component; theta and thetadot
    # are not tracked by default, as theta_ref of (c) drifts (docs/design.md).
    q1: list[float] = field(default_factory=lambda: [1.0, 0.1, 1e-4, 0.0, 0.0, 1e-4])
    # Terminal weights Q2 of eq. (df_plan), one per flat-output component.
    q2: list[float] = field(default_factory=lambda: [1e5, 1e4, 1.0, 1e5, 1e4, 1.0])
    # Extension (not in the paper; 0 = paper): terminal weight on the wheel speed
    # (xdot(T) - v_T)^2, added to (df_plan) by Gauss-Newton on the flat map.
    q2_speed: float = bounded(1e3, 0.0, None)
    # Gauss-Newton iterations for q2_speed.
    speed_iterations: int = bounded(2, 0, 20)
    # Not the paper (False = paper): take L_ref for (d)-(e) from the spring-mass QP (b) instead
    # of the integration (c); widens the single-shot region of attraction (docs/design.md).
    spring_mass_leg_reference: bool = False
    # RK4 steps of the reference integration (c) over the horizon (also the fit grid).
    n_integration_steps: int = bounded(40, 4, 2000)
    # Sample points of the u_L bound in the spring-mass QP (b).
    n_constraint_samples: int = bounded(61, 2, 1000)
    # Samples of the final plan for the flat map, limit check and x* integration.
    n_check_samples: int = bounded(61, 5, 2000)
    # Fraction of leg_force_max (and of the total limit F_tot(L), if active)
    # held back in (b) so the final plan has room.
    force_margin: float = bounded(0.1, 0.0, 0.5, hi_open=True)
    # Solves of (b) with a sampled total leg force limit: each replaces F_tot at each sample
    # by its line at the previous solution's L (the first: the unbounded solution's).
    force_limit_passes: int = bounded(3, 1, 20)
    # Shortest leg length L_ref may take in (b) [m] (state constraint q in Q, Remark 2).
    min_leg_length: float = bounded(0.42, 0.0, 1.0)
    # Normal force the wheel keeps in (b) [N]: N = M g + m_b Lddot_ref >= this
    # (unilateral contact; the final plan is checked for N >= 0).
    min_normal_force: float = bounded(15.0, 0.0, None)
    # Relative tolerance of the final limit check (0: exact limits).
    limit_tolerance: float = bounded(0.0, 0.0, 0.5)
    # Receding-horizon re-solve period [s] (paper: 40 ms, 25 Hz).
    replan_period: float = bounded(0.04, 0.0, 1.0, lo_open=True)
    # No replanning once fewer than this many seconds remain to t_end.
    min_remaining_horizon: float = bounded(0.08, 0.0, 1.0)
    # Segments of the exact L*, theta* PiecewisePolynomials of a plan.
    pp_segments: int = bounded(8, 1, 100)
    # Replan at once (per-step check) when the stance_target input changes.
    replan_on_target_change: bool = True

    def validate(self, path: str = "") -> None:
        pre = f"{path}." if path else ""
        for name in ("q1", "q2"):
            w = getattr(self, name)
            if len(w) != 6:
                raise ConfigError(f"{pre}{name}: expected 6 weights, got {len(w)}")
            if any((not math.isfinite(v)) or v < 0 for v in w):
                raise ConfigError(f"{pre}{name}: weights must be finite and >= 0, got {w}")
        if self.q1[0] <= 0 and self.q1[3] <= 0:
            raise ConfigError(f"{pre}q1: q1[0] (L) and q1[3] (theta) must be > 0")
        if self.degree > self.n_integration_steps:
            raise ConfigError(f"{pre}degree: {self.degree} exceeds n_integration_steps "
                              f"{self.n_integration_steps} (the fit needs more samples)")


def _gauss_gram(degree: int, nderiv: int) -> np.ndarray:
    """G = int_0^1 P^(k)(s)^T P^(k)(s) ds for the shifted Legendre basis (exact)."""
    x, w = npleg.leggauss(degree + 2)
    s = 0.5 * (x + 1.0)
    V = legendre_basis(s, degree, nderiv)
    return (V * (0.5 * w)[:, None]).T @ V


def _total_ratio(p: WslipParams, L: np.ndarray, u_L: np.ndarray) -> float:
    """max |K (L0 - L + u_L)| / F_tot(L) over samples (inf if F_tot <= 0 somewhere)."""
    force = np.abs(p.total_leg_force(L, u_L))
    limit = p.total_leg_force_limit(L)
    if not (np.all(np.isfinite(force)) and np.all(limit > 0.0)):
        return math.inf
    return float(np.max(force / limit))


def _null_space(E: np.ndarray) -> np.ndarray:
    _, sv, Vt = np.linalg.svd(E)
    rank = int(np.sum(sv > sv[0] * 1e-12))
    return Vt[rank:].T


class StancePlanner:
    """The Sec. III-B pipeline with every horizon-independent matrix precomputed."""

    def __init__(self, params: WslipParams | None = None,
                 config: StancePlannerConfig | None = None):
        self.params = params if params is not None else WslipParams()
        self.config = config if config is not None else StancePlannerConfig()
        validate(self.params)
        validate(self.config)
        self._setup()

    # ------------------------------------------------------------------ setup
    def _setup(self) -> None:
        cfg = self.config
        n_steps = cfg.n_integration_steps
        # RK4 nodes (including half steps) and the fit grid.
        self.s_nodes = np.arange(2 * n_steps + 1) / (2 * n_steps)
        self.s_grid = self.s_nodes[::2]

        # (a) xddot_ref = sum d_k P_k(s): int_0^T a^2 dt = T sum d_k^2 / (2k + 1),
        # int_0^T a dt = T d_0, a(T) = sum d_k. KKT matrix is constant.
        na = cfg.x_ref_degree
        Hx = np.diag(1.0 / (2.0 * np.arange(na + 1) + 1.0))
        Ax = np.vstack([np.eye(na + 1)[0], np.ones(na + 1)])
        kkt = np.block([[2.0 * Hx, Ax.T], [Ax, np.zeros((2, 2))]])
        self._x_kkt_inv = np.linalg.inv(kkt)[: na + 1, na + 1:]
        self._Vx_nodes = legendre_basis(self.s_nodes, na)

        # (b) L_ref = sum c_k P_k(s) with 5 boundary equalities eliminated.
        nb = cfg.leg_ref_degree
        Eb = np.vstack([
            legendre_basis(0.0, nb, 0), legendre_basis(0.0, nb, 1),
            legendre_basis(1.0, nb, 0), legendre_basis(1.0, nb, 1), legendre_basis(1.0, nb, 2),
        ])
        self._Eb_pinv = np.linalg.pinv(Eb)
        Z = _null_space(Eb)
        self._Zb = Z
        G2b = _gauss_gram(nb, 2)
        self._G2b = G2b
        Hw = Z.T @ G2b @ Z
        self._Hb = 0.5 * (Hw + Hw.T)
        self._ZtG2b = Z.T @ G2b
        self.s_constraints = np.linspace(0.0, 1.0, cfg.n_constraint_samples)
        P0c = legendre_basis(self.s_constraints, nb, 0)
        P2c = legendre_basis(self.s_constraints, nb, 2)
        self._P0c, self._P2c = P0c, P2c
        self._P0cZ, self._P2cZ = P0c @ Z, P2c @ Z
        self._Vb0_nodes = legendre_basis(self.s_nodes, nb, 0)
        self._Vb2_nodes = legendre_basis(self.s_nodes, nb, 2)
        self._Vb0_grid = self._Vb0_nodes[::2]
        n_rows = 5 if self.params.has_total_leg_force_limit else 3
        self._daqp_sense = np.zeros(n_rows * cfg.n_constraint_samples, dtype=np.int32)

        # (d) least-squares fit on the RK4 grid.
        N = cfg.degree
        self._fit = np.linalg.pinv(legendre_basis(self.s_grid, N))

        # (e) Gram matrices and boundary rows of the degree-N basis.
        self._G = [_gauss_gram(N, k) for k in range(3)]
        self._B0 = np.vstack([legendre_basis(0.0, N, k) for k in range(3)])
        self._B1 = np.vstack([legendre_basis(1.0, N, k) for k in range(3)])

        # Flat map samples and spectral integration of u_x.
        self.s_check = np.linspace(0.0, 1.0, cfg.n_check_samples)
        self._Vc = [legendre_basis(self.s_check, N, k) for k in range(3)]
        n_int = min(cfg.n_check_samples - 1, 2 * N + 8)
        self._fit_ux = np.linalg.pinv(legendre_basis(self.s_check, n_int))
        # Legendre integration (in s, from s = 0) as coefficient maps.
        I1 = np.zeros((n_int + 2, n_int + 1))
        I2 = np.zeros((n_int + 3, n_int + 1))
        for j in range(n_int + 1):
            e = np.zeros(n_int + 1)
            e[j] = 1.0
            I1[:, j] = npleg.legint(e, m=1, lbnd=-1, scl=0.5)
            I2[:, j] = npleg.legint(e, m=2, lbnd=-1, scl=0.5)
        self._int1_coef = I1 @ self._fit_ux  # u samples -> coeffs of int_0^s u
        self._int2_coef = I2 @ self._fit_ux  # u samples -> coeffs of int_0^s int_0^s' u
        V1 = legendre_basis(self.s_check, n_int + 1)
        V2 = legendre_basis(self.s_check, n_int + 2)
        self._V_int1, self._V_int2 = V1, V2
        self._int1_end = (V1 @ self._int1_coef)[-1]  # u samples -> int_0^1 u ds

    # ------------------------------------------------------------- (a) dxref
    def x_reference(self, T: float, v0: float, vT: float, vdT: float) -> np.ndarray:
        """Legendre coefficients (in s) of xddot_ref solving eq. (dxref)."""
        return self._x_kkt_inv @ np.array([(vT - v0) / T, vdT])

    # ------------------------------------------------------------- (b) dlref
    def leg_reference(self, T: float, L0: float, Ld0: float, LT: float, LdT: float,
                      LddT: float, use_bounds: bool = True) -> tuple[np.ndarray, int]:
        """Legendre coefficients (in s) of L_ref solving eq. (dlref), and daqp's exit flag.

        With ``use_bounds`` False (or if the bounded QP is infeasible, flag < 0,
        when the caller may retry without) the u_L bound is dropped. The
        inequalities (module docstring, step b) include the total leg force
        rows only if ``params.has_total_leg_force_limit``.
        """
        p, cfg = self.params, self.config
        b = np.array([L0, Ld0 * T, LT, LdT * T, LddT * T * T])
        c_p = self._Eb_pinv @ b
        f = self._ZtG2b @ c_p
        if not use_bounds:
            w = -np.linalg.solve(self._Hb, f)
            return c_p + self._Zb @ w, 1
        k2 = p.m_b / (p.K * T * T)
        A = k2 * self._P2cZ + self._P0cZ
        const = k2 * (self._P2c @ c_p) + self._P0c @ c_p + (p.m_b * p.g / p.K - p.L0)
        u_max = (1.0 - cfg.force_margin) * p.u_L_max
        # Rows: |u_L| <= u_max; L >= min_leg_length; N = M g + m_b Lddot >= N_min.
        L_c = self._P0c @ c_p
        Ldd_c = self._P2c @ c_p / (T * T)
        A = np.vstack([A, self._P0cZ, self._P2cZ / (T * T)])
        big = np.full(L_c.size, 1e30)
        upper = np.concatenate([u_max - const, big, big])
        lower = np.concatenate([-u_max - const, cfg.min_leg_length - L_c,
                                (cfg.min_normal_force - p.M * p.g) / p.m_b - Ldd_c])
        if not p.has_total_leg_force_limit:
            w, _, exitflag, _ = daqp.solve(self._Hb, f, A, upper, lower, self._daqp_sense)
            if exitflag < 1:
                return c_p, int(exitflag)
            return c_p + self._Zb @ np.asarray(w), int(exitflag)
        # |F| <= (1 - margin) F_tot(L) with F = K (L0 - L + u_L) = m_b (Lddot + g), F_tot
        # replaced at each sample by its line at a guess Lbar of L there (below F_tot
        # for a convex F_tot, so conservative; exact at Lbar): with a = 1 - margin,
        # F - a S L <= a (F_tot(Lbar) - S Lbar) and F + a S L >= -a (F_tot(Lbar) - S Lbar).
        # The guess: the unbounded solution's L, then each solution's L (a solution
        # stays feasible at its own L, so each pass keeps or lowers the cost).
        a = 1.0 - cfg.force_margin
        F_c = p.m_b * (Ldd_c + p.g)
        F_w = p.m_b * self._P2cZ / (T * T)
        w_free = -np.linalg.solve(self._Hb, f)
        L_bar = L_c + self._P0cZ @ w_free
        best, flag = None, -1
        passes = 1 if not p.total_leg_force_knots else cfg.force_limit_passes
        for _ in range(passes):
            value, slope = p.total_leg_force_tangent(L_bar)
            aS, f0 = a * slope, a * (value - slope * L_bar)
            A_t = np.vstack([A, F_w - aS[:, None] * self._P0cZ, F_w + aS[:, None] * self._P0cZ])
            upper_t = np.concatenate([upper, f0 - F_c + aS * L_c, big])
            lower_t = np.concatenate([lower, -big, -f0 - F_c - aS * L_c])
            w, _, exitflag, _ = daqp.solve(self._Hb, f, A_t, upper_t, lower_t,
                                           self._daqp_sense)
            if exitflag < 1:
                break
            best, flag = np.asarray(w), int(exitflag)
            L_new = L_c + self._P0cZ @ best
            if np.max(np.abs(L_new - L_bar)) < 1e-4:
                break
            L_bar = L_new
        if best is None:
            return c_p, int(exitflag)
        return c_p + self._Zb @ best, flag

    def u_L_of_leg_reference(self, T: float, c: np.ndarray, s) -> np.ndarray:
        """u_L_ref(s) of the spring-mass model for L_ref with coefficients c."""
        p = self.params
        nb = c.size - 1
        L = legendre_basis(s, nb, 0) @ c
        Ldd = legendre_basis(s, nb, 2) @ c / T**2
        return (p.m_b * Ldd + p.m_b * p.g - p.K * (p.L0 - L)) / p.K

    def total_leg_force_ratio(self, plan: StancePlan) -> float:
        """max over the plan's check samples of |K (L0 - L* + dL*)| / F_tot(L*).

        0 if the params have no total leg force limit; inf where F_tot(L*) <= 0
        or the plan is not finite. The final check fails for a ratio above
        1 + ``limit_tolerance``.
        """
        p = self.params
        if not p.has_total_leg_force_limit or plan.is_empty:
            return 0.0
        L = plan.flat_outputs_at(plan.sample_times)[0]
        return _total_ratio(p, L, plan.dL_samples)

    # --------------------------------------------------------- (c) integrate
    def integrate_reference(self, T: float, y0, cx: np.ndarray, cL: np.ndarray) -> np.ndarray:
        """RK4 of eq. (eom_rd_model) from y0 = (L, theta, Ld, thd) under the references.

        Returns the states on ``s_grid``: shape (n_integration_steps + 1, 4).
        """
        p = self.params
        m_b, K, g, r, M, L0 = p.m_b, p.K, p.g, p.wheel_radius, p.M, p.L0
        ux = (self._Vx_nodes @ cx).tolist()
        k2 = m_b / (K * T * T)
        uL = (k2 * (self._Vb2_nodes @ cL) + self._Vb0_nodes @ cL
              + (m_b * g / K - L0)).tolist()
        sin, cos = math.sin, math.cos

        def f(L, th, Ld, thd, u_x, u_L):
            s, c = sin(th), cos(th)
            Ldd = (K * u_L - m_b * s * u_x + m_b * L * thd * thd - m_b * g * c
                   + K * (L0 - L)) / m_b
            rhs2 = (-(m_b * L * c + r * M) * u_x - 2 * m_b * (L + r * c) * Ld * thd
                    + m_b * L * s * (g + r * thd * thd) - r * m_b * s * Ldd)
            return Ld, thd, Ldd, rhs2 / (m_b * L * (L + r * c))

        n = self.config.n_integration_steps
        h = T / n
        L, th, Ld, thd = (float(v) for v in y0)
        out = [(L, th, Ld, thd)]
        for i in range(n):
            a, bm, e = 2 * i, 2 * i + 1, 2 * i + 2
            k1 = f(L, th, Ld, thd, ux[a], uL[a])
            k2_ = f(L + 0.5 * h * k1[0], th + 0.5 * h * k1[1], Ld + 0.5 * h * k1[2],
                    thd + 0.5 * h * k1[3], ux[bm], uL[bm])
            k3 = f(L + 0.5 * h * k2_[0], th + 0.5 * h * k2_[1], Ld + 0.5 * h * k2_[2],
                   thd + 0.5 * h * k2_[3], ux[bm], uL[bm])
            k4 = f(L + h * k3[0], th + h * k3[1], Ld + h * k3[2], thd + h * k3[3],
                   ux[e], uL[e])
            h6 = h / 6.0
            L += h6 * (k1[0] + 2 * k2_[0] + 2 * k3[0] + k4[0])
            th += h6 * (k1[1] + 2 * k2_[1] + 2 * k3[1] + k4[1])
            Ld += h6 * (k1[2] + 2 * k2_[2] + 2 * k3[2] + k4[2])
            thd += h6 * (k1[3] + 2 * k2_[3] + 2 * k3[3] + k4[3])
            out.append((L, th, Ld, thd))
        return np.array(out)

    def reference_accelerations(self, T: float, y0, cx: np.ndarray,
                                cL: np.ndarray) -> tuple[float, float]:
        """(Lddot, thetaddot) of the reduced model at s = 0 under the references."""
        p = self.params
        L, th, Ld, thd = (float(v) for v in y0)
        u_x = float(self._Vx_nodes[0] @ cx)
        u_L = float(self.u_L_of_leg_reference(T, cL, 0.0)[0])
        s, c = math.sin(th), math.cos(th)
        r, m_b = p.wheel_radius, p.m_b
        Ldd = (p.K * u_L - m_b * s * u_x + m_b * L * thd**2 - m_b * p.g * c
               + p.K * (p.L0 - L)) / m_b
        thdd = (-(m_b * L * c + r * p.M) * u_x - 2 * m_b * (L + r * c) * Ld * thd
                + m_b * L * s * (p.g + r * thd**2) - r * m_b * s * Ldd) / (m_b * L * (L + r * c))
        return Ldd, thdd

    # --------------------------------------------------------------- (d) fit
    def fit_reference(self, samples: np.ndarray) -> np.ndarray:
        """Degree-N least-squares Legendre coefficients of samples on ``s_grid``."""
        return self._fit @ samples

    # ---------------------------------------------------------- (e) df_plan
    def _final_qp_blocks(self, T: float, c_ref: np.ndarray, y_d, y0):
        """Per flat output j: (H_j, rhs_j, E, y0_j) of the KKT system of eq. (df_plan)."""
        q1, q2 = self.config.q1, self.config.q2
        G, B0, B1 = self._G, self._B0, self._B1
        scale = np.array([1.0, 1.0 / T, 1.0 / T**2])
        E = B0 * scale[:, None]
        Bt = B1 * scale[:, None]
        blocks = []
        for j in range(2):
            w1 = q1[3 * j: 3 * j + 3]
            w2 = np.asarray(q2[3 * j: 3 * j + 3], dtype=float)
            R = T * (w1[0] * G[0] + w1[1] * G[1] / T**2 + w1[2] * G[2] / T**4)
            H = R + (Bt.T * w2) @ Bt
            rhs = R @ c_ref[j] + Bt.T @ (w2 * np.asarray(y_d[3 * j: 3 * j + 3], dtype=float))
            blocks.append((H, rhs, E, np.asarray(y0[3 * j: 3 * j + 3], dtype=float)))
        return blocks

    @staticmethod
    def _solve_kkt(H, rhs, E, e0) -> np.ndarray:
        n, m = H.shape[0], E.shape[0]
        kkt = np.zeros((n + m, n + m))
        kkt[:n, :n] = H
        kkt[:n, n:] = E.T
        kkt[n:, :n] = E
        return np.linalg.solve(kkt, np.concatenate([rhs, e0]))[:n]

    def final_qp(self, T: float, c_ref: np.ndarray, y_d, y0) -> np.ndarray:
        """Solve eq. (df_plan); returns coefficients, shape (2, N + 1) (L, theta).

        c_ref: (2, N + 1) coefficients of the fitted references (their
        derivatives make up the rest of y_ref); y_d, y0: 6-vectors ordered
        (L, Ld, Ldd, theta, thetad, thetadd).
        """
        return np.vstack([self._solve_kkt(*b) for b in self._final_qp_blocks(T, c_ref, y_d, y0)])

    def terminal_speed(self, T: float, coeffs: np.ndarray, v0: float) -> tuple[float, np.ndarray]:
        """xdot(T) of a plan (flat map + spectral integration) and its gradient
        with respect to the theta coefficients (row 1 of ``coeffs``)."""
        p = self.params
        Vc = self._Vc
        L, Ld, Ldd, th, thd, thdd = (Vc[k] @ coeffs[j] / T**k for j in range(2) for k in range(3))
        m_b, r, g, M = p.m_b, p.wheel_radius, p.g, p.M
        s, c = np.sin(th), np.cos(th)
        num = (r * m_b * s * Ldd + m_b * L * (L + r * c) * thdd
               + 2 * m_b * (L + r * c) * Ld * thd - m_b * L * s * (g + r * thd**2))
        den = m_b * L * c + r * M
        u_x = -num / den
        dnum = (r * m_b * c * Ldd - m_b * L * r * s * thdd - 2 * m_b * r * s * Ld * thd
                - m_b * L * c * (g + r * thd**2))
        du_th = -(dnum * den + num * m_b * L * s) / den**2
        du_thd = -(2 * m_b * (L + r * c) * Ld - 2 * m_b * L * s * r * thd) / den
        du_thdd = -m_b * L * (L + r * c) / den
        w = T * self._int1_end  # xdot(T) - v0 = w @ u_x
        grad = (w * du_th) @ Vc[0] + (w * du_thd) @ Vc[1] / T + (w * du_thdd) @ Vc[2] / T**2
        return float(v0 + w @ u_x), grad

    def refine_terminal_speed(self, T: float, c_ref: np.ndarray, y_d, y0, v0: float,
                              v_T: float, coeffs: np.ndarray) -> np.ndarray:
        """Extension (not in the paper): add q2_speed (xdot(T) - v_T)^2 to the theta
        part of eq. (df_plan), by ``speed_iterations`` Gauss-Newton steps on the
        flat map's xdot(T)."""
        q_v = self.config.q2_speed
        H, rhs, E, e0 = self._final_qp_blocks(T, c_ref, y_d, y0)[1]
        coeffs = coeffs.copy()
        for _ in range(self.config.speed_iterations):
            v, g = self.terminal_speed(T, coeffs, v0)
            if not (math.isfinite(v) and np.all(np.isfinite(g))):
                break
            target = g @ coeffs[1] - (v - v_T)
            coeffs[1] = self._solve_kkt(H + q_v * np.outer(g, g), rhs + q_v * g * target, E, e0)
        return coeffs

    # ------------------------------------------------------------- pipeline
    def plan(self, t0: float, state, target: StanceTarget,
             accelerations: tuple[float, float] | None = None) -> StancePlan:
        """One receding-horizon solve; see the module docstring."""
        p, cfg = self.params, self.config
        t_start = time.perf_counter()
        state = np.asarray(state, dtype=float).reshape(8)
        T = float(target.t_end) - float(t0)
        if not T > 0.0:
            raise ValueError(f"StancePlanner.plan: terminal time {target.t_end} is not after "
                             f"t0 = {t0}")
        x0, _, L0, th0, xd0, _, Ld0, thd0 = state
        yd = target.flat_outputs()
        diag = PlanDiagnostics()
        steps = diag.step_ms
        msgs = []

        tic = time.perf_counter()
        cx = self.x_reference(T, xd0, target.v, target.vd)
        toc = time.perf_counter()
        steps["dxref"] = 1e3 * (toc - tic)

        tic = toc
        cL, flag = self.leg_reference(T, L0, Ld0, yd[0], yd[1], yd[2])
        diag.qp_exitflag = flag
        qp_ok = flag == 1
        if not qp_ok:
            total = (f" and {p.describe_total_leg_force_limit()}"
                     if p.has_total_leg_force_limit else "")
            msgs.append(f"spring-mass QP (dlref) failed (daqp exit flag {flag}): the leg "
                        f"force limit {p.leg_force_max:g} N{total} cannot reach the target "
                        f"in T = {T:.3f} s")
            cL, _ = self.leg_reference(T, L0, Ld0, yd[0], yd[1], yd[2], use_bounds=False)
        toc = time.perf_counter()
        steps["dlref"] = 1e3 * (toc - tic)

        tic = toc
        y_start = (L0, th0, Ld0, thd0)
        Y = self.integrate_reference(T, y_start, cx, cL)
        if accelerations is None:
            accelerations = self.reference_accelerations(T, y_start, cx, cL)
        toc = time.perf_counter()
        steps["integrate"] = 1e3 * (toc - tic)

        tic = toc
        L_ref = self._Vb0_grid @ cL if cfg.spring_mass_leg_reference else Y[:, 0]
        c_ref = np.vstack([self.fit_reference(L_ref), self.fit_reference(Y[:, 1])])
        toc = time.perf_counter()
        steps["fit"] = 1e3 * (toc - tic)

        tic = toc
        y0 = np.array([L0, Ld0, accelerations[0], th0, thd0, accelerations[1]])
        coeffs = self.final_qp(T, c_ref, yd, y0)
        if cfg.q2_speed > 0.0 and cfg.speed_iterations > 0:
            coeffs = self.refine_terminal_speed(T, c_ref, yd, y0, xd0, target.v, coeffs)
        toc = time.perf_counter()
        steps["final_qp"] = 1e3 * (toc - tic)

        tic = toc
        Vc = self._Vc
        yc = [Vc[k] @ coeffs[j] / T**k for j in range(2) for k in range(3)]
        L, Ld, Ldd, th, thd, thdd = yc
        with np.errstate(all="ignore"):
            u_x, u_L, tau_w = inputs_from_flat_outputs(p, L, Ld, Ldd, th, thd, thdd)
        # x*, xdot* as Legendre series in s (xdot0 T s = xdot0 T (P0 + P1) / 2).
        xdot_c = T * (self._int1_coef @ u_x)
        xdot_c[0] += xd0
        x_c = T * T * (self._int2_coef @ u_x)
        x_c[0] += x0 + 0.5 * xd0 * T
        x_c[1] += 0.5 * xd0 * T
        xdot = self._V_int1 @ xdot_c
        x = self._V_int2 @ x_c
        geometry_ok = bool(np.all(np.isfinite(Y)) and np.all(np.isfinite(u_x))
                           and np.all(L > p.wheel_radius) and np.all(np.abs(th) < 0.5 * np.pi))
        max_tau = float(np.max(np.abs(tau_w))) if geometry_ok else math.inf
        max_force = float(p.K * np.max(np.abs(u_L))) if geometry_ok else math.inf
        # Ground normal force N = M g + m_b d^2/dt^2 (L cos theta) (the base's height).
        sn, cs = np.sin(th), np.cos(th)
        normal = p.M * p.g + p.m_b * (Ldd * cs - 2 * Ld * thd * sn - L * thdd * sn
                                      - L * thd**2 * cs)
        min_normal = float(np.min(normal)) if geometry_ok else -math.inf
        toc = time.perf_counter()
        steps["flat_map"] = 1e3 * (toc - tic)

        diag.max_wheel_torque = max_tau
        diag.max_leg_force = max_force
        diag.min_normal_force = min_normal
        tol = 1.0 + cfg.limit_tolerance
        total_ratio = 0.0
        if p.has_total_leg_force_limit:
            total_ratio = _total_ratio(p, L, u_L) if geometry_ok else math.inf
        excess = {
            "wheel_torque": max_tau / (p.wheel_torque_max * tol),
            "leg_force": max(max_force / (p.leg_force_max * tol), total_ratio / tol),
        }
        over = {k: v for k, v in excess.items() if v > 1.0}
        if geometry_ok and min_normal < 0.0:
            over["normal_force"] = 1.0 + 1e-3
            msgs.append(f"normal force goes negative (min {min_normal:.1f} N): the wheel "
                        "would leave the ground")
        if not geometry_ok:
            msgs.append("plan leaves the stance model's domain (L <= r, |theta| >= 90 deg, "
                        "or a non-finite reference)")
        if "wheel_torque" in over:
            msgs.append(f"wheel_torque limit exceeded: max {max_tau:.1f} > "
                        f"{p.wheel_torque_max:g} N m")
        if "leg_force" in over and max_force > p.leg_force_max * tol:
            msgs.append(f"leg_force limit exceeded: max {max_force:.1f} > "
                        f"{p.leg_force_max:g} N")
        if geometry_ok and total_ratio > tol:
            msgs.append(f"total leg force limit exceeded: max |K (L0 - L + dL)| / F_tot(L) = "
                        f"{total_ratio:.3f} > 1 ({p.describe_total_leg_force_limit()})")
        if not qp_ok:
            diag.binding_limit = "leg_force"
        elif over:
            diag.binding_limit = max(over, key=over.get)
        diag.success = qp_ok and geometry_ok and not over
        y_end = np.array([Vc[k][-1] @ coeffs[j] / T**k for j in range(2) for k in range(3)])
        diag.terminal_error = np.concatenate([y_end - yd, [xdot[-1] - target.v,
                                                           u_x[-1] - target.vd]])
        diag.message = "ok" if diag.success else "; ".join(msgs)
        diag.total_ms = 1e3 * (time.perf_counter() - t_start)
        return StancePlan(
            kind=target.kind, t_start=float(t0), t_end=float(target.t_end), target=target,
            params=p, coeffs=coeffs, initial_state=state, x_coeffs=x_c, xdot_coeffs=xdot_c,
            sample_times=float(t0) + T * self.s_check, x_samples=x, xdot_samples=xdot,
            xddot_samples=np.asarray(u_x), tau_w_samples=np.asarray(tau_w),
            dL_samples=np.asarray(u_L), diagnostics=diag, pp_segments=cfg.pp_segments,
        )
