"""Stance planner (Sec. IV-B) against independent references.

Each QP is re-posed here in a different basis (Chebyshev or monomials in
absolute time) and solved by a different method (scipy SLSQP, Drake's
MathematicalProgram with Clarabel, a null-space least-squares solve); the
integration is checked against scipy's solve_ivp, the flat map against the
full model and finite differences.
"""

import math

import numpy as np
import pytest
from numpy.polynomial import chebyshev as C
from numpy.polynomial import legendre as Lg
from pydrake.common.value import AbstractValue
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.systems.analysis import Simulator
from scipy.integrate import solve_ivp
from scipy.linalg import null_space
from scipy.optimize import minimize, nnls

from wslip_drake.wslip.model import WslipParams, reduced_accelerations, stance_accelerations
from wslip_drake.wslip.plans import PlanKind, StancePlan, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerConfig
from wslip_drake.wslip.stance_planner_system import StancePlannerSystem
from wslip_drake.wslip.targets import crouch_needed, takeoff_target

P = WslipParams()
REST = np.array([0.0, P.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
T_TO = 0.9


@pytest.fixture(scope="module")
def planner():
    return StancePlanner(P)


@pytest.fixture(scope="module")
def takeoff():
    return takeoff_target(P, 1.0, 0.0, T_TO)


@pytest.fixture(scope="module")
def plan(planner, takeoff):
    return planner.plan(0.0, REST, takeoff)


def _legval_s(c, s, nderiv=0):
    """Shifted-Legendre series in s and its s-derivatives, via numpy only."""
    return Lg.legval(2 * np.asarray(s) - 1, Lg.legder(c, nderiv) * 2.0**nderiv if nderiv else c)


# ----------------------------------------------------------------- (a) dxref


@pytest.mark.parametrize("T, v0, vT, vdT", [(0.9, 0.0, -0.12, 0.0), (0.5, 1.0, 0.3, 2.0),
                                            (1.3, -0.4, 0.8, -1.0)])
def test_x_reference_qp_matches_slsqp(planner, T, v0, vT, vdT):
    d = planner.x_reference(T, v0, vT, vdT)
    a = lambda t: _legval_s(d, np.asarray(t) / T)  # noqa: E731
    # Constraints: xdot(T) - xdot(0) = int a, a(T) = vdT.
    xg, wg = Lg.leggauss(20)
    tg, wt = 0.5 * T * (xg + 1), 0.5 * T * wg
    assert wt @ a(tg) == pytest.approx(vT - v0, abs=1e-12)
    assert a(T) == pytest.approx(vdT, abs=1e-12)
    # Independent: a = sum b_k (t / T)^k (monomials), SLSQP.
    n = planner.config.x_ref_degree + 1
    k = np.arange(n)
    Q = T / (k[:, None] + k[None, :] + 1)
    cons = [{"type": "eq", "fun": lambda b: T * b @ (1 / (k + 1)) - (vT - v0)},
            {"type": "eq", "fun": lambda b: b.sum() - vdT}]
    res = minimize(lambda b: b @ Q @ b, np.zeros(n), jac=lambda b: 2 * Q @ b,
                   constraints=cons, method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
    assert res.success, res.message
    t = np.linspace(0, T, 50)
    np.testing.assert_allclose(a(t), np.polyval(res.x[::-1], t / T), atol=1e-5 * (1 + abs(vdT)))
    # Mine is at least as good (SLSQP stops at its tolerance).
    assert wt @ a(tg) ** 2 <= res.fun * (1 + 1e-9)


# ----------------------------------------------------------------- (b) dlref


def _cheb_leg_problem(planner, T, L0, Ld0, LT, LdT, LddT, p=P):
    """Eq. (dlref) in a Chebyshev basis in t: cost matrix, equalities, inequalities
    (of params ``p``; without its total leg force limit, see _cheb_total_rows)."""
    cfg, nb = planner.config, planner.config.leg_ref_degree
    n = nb + 1

    def basis(t, k=0):
        x = 2 * np.asarray(t, dtype=float) / T - 1
        V = np.empty((np.size(t), n))
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1
            V[:, j] = C.chebval(x, C.chebder(e, k) if k else e) * (2 / T) ** k
        return V

    xg, wg = Lg.leggauss(n + 4)
    tg, wt = 0.5 * T * (xg + 1), 0.5 * T * wg
    B2 = basis(tg, 2)
    Qc = (B2 * wt[:, None]).T @ B2  # int Lddot^2 dt
    Aeq = np.vstack([basis(0, 0), basis(0, 1), basis(T, 0), basis(T, 1), basis(T, 2)])
    beq = np.array([L0, Ld0, LT, LdT, LddT])
    tc = T * planner.s_constraints
    u_max = (1 - cfg.force_margin) * p.u_L_max
    # u_L = (m_b Ldd + m_b g - K (L0 - L)) / K, N = M g + m_b Ldd.
    AU = (p.m_b * basis(tc, 2) + p.K * basis(tc, 0)) / p.K
    cu = (p.m_b * p.g - p.K * p.L0) / p.K
    rows = [(AU, -u_max - cu, u_max - cu), (basis(tc, 0), cfg.min_leg_length, np.inf),
            (p.m_b * basis(tc, 2), cfg.min_normal_force - p.M * p.g, np.inf)]
    return basis, Qc, Aeq, beq, rows


def test_leg_reference_qp_with_active_bound(planner):
    T, args = T_TO, (0.6, 0.0, 0.79, 3.42, 0.0)
    c, flag = planner.leg_reference(T, *args)
    assert flag == 1
    basis, Qc, Aeq, beq, rows = _cheb_leg_problem(planner, T, *args)
    # My solution in the Chebyshev basis (exact: interpolation of a polynomial).
    n = c.size
    tn = 0.5 * T * (np.cos(np.pi * (np.arange(n) + 0.5) / n) + 1)
    a_mine = np.linalg.solve(basis(tn), _legval_s(c, tn / T))
    # Feasibility.
    np.testing.assert_allclose(Aeq @ a_mine, beq, atol=1e-9)
    for A, lo, hi in rows:
        v = A @ a_mine
        assert np.all(v >= lo - 1e-8) and np.all(v <= hi + 1e-8)
    # The upper force bound is active.
    AU, lo, hi = rows[0]
    assert np.max(AU @ a_mine) == pytest.approx(hi, abs=1e-7)
    # Independent solve: MathematicalProgram + Clarabel.
    prog = MathematicalProgram()
    a = prog.NewContinuousVariables(n, "a")
    prog.AddQuadraticCost(2 * Qc, np.zeros(n), a, is_convex=True)
    prog.AddLinearEqualityConstraint(Aeq, beq, a)
    for A, lo, hi in rows:
        prog.AddLinearConstraint(A, np.broadcast_to(lo, A.shape[0]),
                                 np.broadcast_to(hi, A.shape[0]), a)
    res = ClarabelSolver().Solve(prog)
    assert res.is_success()
    a_ref = res.GetSolution(a)
    f_mine, f_ref = a_mine @ Qc @ a_mine, a_ref @ Qc @ a_ref
    assert f_mine == pytest.approx(f_ref, rel=1e-5)
    t = np.linspace(0, T, 101)
    np.testing.assert_allclose(basis(t) @ a_mine, basis(t) @ a_ref, atol=2e-5)
    # KKT residual at my solution: grad f + Aeq' mu + (active rows)' lambda = 0, lambda
    # signed by the side that is active.
    g = 2 * Qc @ a_mine
    act = []
    for A, lo, hi in rows:
        v = A @ a_mine
        act += [-A[i] for i in np.flatnonzero(np.abs(v - hi) < 1e-7)]  # upper: -lambda
        act += [A[i] for i in np.flatnonzero(np.abs(v - lo) < 1e-7)]  # lower: +lambda
    assert act, "no active inequality"
    Gact = np.array(act)
    # Least squares over (mu free, lambda >= 0): split mu = mu+ - mu-.
    M = np.vstack([Aeq, -Aeq, Gact]).T
    lam, resid = nnls(M, g)
    assert resid <= 1e-6 * np.linalg.norm(g)


def test_leg_reference_too_short_horizon_is_infeasible(planner, takeoff):
    _, flag = planner.leg_reference(0.25, 0.6, 0.0, 0.79, 3.42, 0.0)
    assert flag < 1
    plan = planner.plan(0.0, REST, StanceTarget(**{**takeoff.__dict__, "t_end": 0.25}))
    d = plan.diagnostics
    assert not d.success and d.binding_limit == "leg_force" and "dlref" in d.message


# ------------------------------------------------------------- (c), (d)


@pytest.mark.parametrize("steps, tol", [(None, 3e-4), (400, 1e-8)])
def test_integration_matches_solve_ivp(planner, steps, tol):
    if steps is not None:
        planner = StancePlanner(P, StancePlannerConfig(n_integration_steps=steps))
    T = 0.7
    cx = planner.x_reference(T, 0.2, -0.3, 0.5)
    cL, _ = planner.leg_reference(T, 0.62, 0.1, 0.79, 3.0, 0.0)
    y0 = (0.62, 0.1, 0.1, -0.2)
    Y = planner.integrate_reference(T, y0, cx, cL)

    def rhs(t, y):
        s = t / T
        L_ref, Ldd_ref = _legval_s(cL, s), _legval_s(cL, s, 2) / T**2
        u_L = (P.m_b * Ldd_ref + P.m_b * P.g - P.K * (P.L0 - L_ref)) / P.K
        acc = reduced_accelerations(P, y[:2], y[2:], (_legval_s(cx, s), u_L))
        return [y[2], y[3], acc[0], acc[1]]

    sol = solve_ivp(rhs, (0, T), [y0[0], y0[1], y0[2], y0[3]], t_eval=T * planner.s_grid,
                    rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(Y, sol.y.T, atol=tol)


def test_fit_matches_numpy_least_squares(planner):
    rng = np.random.default_rng(0)
    s = planner.s_grid
    y = np.sin(3 * s) + 0.1 * rng.standard_normal(s.size)
    c = planner.fit_reference(y)
    ref = np.polynomial.Polynomial.fit(s, y, planner.config.degree)
    t = np.linspace(0, 1, 77)
    np.testing.assert_allclose(_legval_s(c, t), ref(t), atol=1e-9)


# ----------------------------------------------------------------- (e) df_plan


def test_final_qp_matches_null_space_least_squares(planner):
    cfg, N, T = planner.config, planner.config.degree, 0.8
    rng = np.random.default_rng(7)
    c_ref = rng.standard_normal((2, N + 1)) * 0.3 / (1 + np.arange(N + 1))
    y_d = np.array([0.79, 3.4, 0.5, 0.09, -0.17, 0.2])
    y0 = np.array([0.6, 0.1, -3.0, 0.02, 0.1, 1.0])
    got = planner.final_qp(T, c_ref, y_d, y0)
    # Independent: Chebyshev basis in t, Gauss quadrature, null-space least squares.
    n = N + 1

    def basis(t, k=0):
        x = 2 * np.atleast_1d(np.asarray(t, dtype=float)) / T - 1
        return np.column_stack([C.chebval(x, C.chebder(np.eye(n)[j], k) if k else np.eye(n)[j])
                                * (2 / T) ** k for j in range(n)])

    xg, wg = Lg.leggauss(n + 4)
    tg, wt = 0.5 * T * (xg + 1), 0.5 * T * wg
    for j in range(2):
        rows, rhs = [], []
        for k in range(3):
            ref_k = _legval_s(c_ref[j], tg / T, k) / T**k
            w = np.sqrt(cfg.q1[3 * j + k] * wt)
            rows.append(w[:, None] * basis(tg, k))
            rhs.append(w * ref_k)
            w2 = math.sqrt(cfg.q2[3 * j + k])
            rows.append(w2 * basis(T, k))
            rhs.append([w2 * y_d[3 * j + k]])
        A, b = np.vstack(rows), np.concatenate(rhs)
        E = np.vstack([basis(0, k) for k in range(3)])
        a_p = np.linalg.lstsq(E, y0[3 * j: 3 * j + 3], rcond=None)[0]
        Z = null_space(E)
        w_opt = np.linalg.lstsq(A @ Z, b - A @ a_p, rcond=None)[0]
        a = a_p + Z @ w_opt
        t = np.linspace(0, T, 60)
        for k in range(3):
            np.testing.assert_allclose(_legval_s(got[j], t / T, k) / T**k, basis(t, k) @ a,
                                       atol=1e-7 * 10**k)
        np.testing.assert_allclose([_legval_s(got[j], 0.0, k) / T**k for k in range(3)],
                                   y0[3 * j: 3 * j + 3], atol=1e-9)


def test_terminal_speed_gradient_matches_finite_differences(planner, plan):
    T = plan.duration
    v, g = planner.terminal_speed(T, plan.coeffs, 0.0)
    h = 1e-6
    for i in (0, 3, plan.degree):
        c = plan.coeffs.copy()
        c[1, i] += h
        vp, _ = planner.terminal_speed(T, c, 0.0)
        c[1, i] -= 2 * h
        vm, _ = planner.terminal_speed(T, c, 0.0)
        assert g[i] == pytest.approx((vp - vm) / (2 * h), rel=1e-5, abs=1e-7)
    assert v == pytest.approx(plan.xdot_samples[-1], abs=1e-12)


def test_paper_pipeline_without_speed_term(takeoff):
    """With q2_speed = 0 the plan is exactly eq. (df_plan)'s solution."""
    pl = StancePlanner(P, StancePlannerConfig(q2_speed=0.0))
    plan = pl.plan(0.0, REST, takeoff)
    T = T_TO
    cx = pl.x_reference(T, 0.0, takeoff.v, takeoff.vd)
    cL, _ = pl.leg_reference(T, 0.6, 0.0, takeoff.L, takeoff.Ld, takeoff.Ldd)
    Y = pl.integrate_reference(T, (0.6, 0.0, 0.0, 0.0), cx, cL)
    c_ref = np.vstack([pl.fit_reference(Y[:, 0]), pl.fit_reference(Y[:, 1])])
    acc = pl.reference_accelerations(T, (0.6, 0.0, 0.0, 0.0), cx, cL)
    y0 = [0.6, 0.0, acc[0], 0.0, 0.0, acc[1]]
    np.testing.assert_allclose(plan.coeffs, pl.final_qp(T, c_ref, takeoff.flat_outputs(), y0),
                               atol=1e-12)


# --------------------------------------------------------------- whole plan


def test_takeoff_plan_energy_check_and_limits(planner, plan, takeoff):
    d = plan.diagnostics
    assert d.success, d.message
    assert d.binding_limit is None
    assert set(d.step_ms) == {"dxref", "dlref", "integrate", "fit", "final_qp", "flat_map"}
    # Energy check: a crouch to about 0.45 m first (the bound needs <= 0.47 m), within
    # the default take-off horizon of 0.8 - 1.0 s.
    assert 0.8 <= StancePlannerConfig().takeoff_horizon <= 1.0
    Lmin = plan.flat_outputs_at(np.linspace(0, T_TO, 400))[0].min()
    assert 0.40 <= Lmin <= crouch_needed(P, takeoff.L, takeoff.Ld) <= 0.5
    # Limits, terminal state (L, Ldot, theta, thetadot) and wheel speed.
    assert d.max_wheel_torque <= P.wheel_torque_max and d.max_leg_force <= P.leg_force_max
    assert np.all(np.abs(P.K * plan.dL_samples) <= P.leg_force_max)
    assert d.min_normal_force > 0
    assert np.all(np.abs(d.terminal_error[[0, 1, 3, 4]]) <= [1e-3, 1e-2, 1e-3, 1e-2])
    assert abs(d.terminal_error[6]) < 1e-3


def test_plan_starts_at_the_state_and_is_absolute_in_time(planner, takeoff):
    s0 = np.array([0.3, P.wheel_radius, 0.62, 0.05, 0.2, 0.0, -0.1, 0.1])
    tg = StanceTarget(**{**takeoff.__dict__, "t_end": 10.0 + T_TO})
    plan = planner.plan(10.0, s0, tg, accelerations=(0.5, -0.2))
    assert (plan.t_start, plan.t_end) == (10.0, 10.0 + T_TO)
    np.testing.assert_allclose(plan.flat_outputs(10.0), [0.62, -0.1, 0.5, 0.05, 0.1, -0.2],
                               atol=1e-9)
    np.testing.assert_allclose(plan.state(10.0), s0[[0, 1, 2, 3, 4, 5, 6, 7]], atol=1e-9)
    # Drake trajectories in absolute time agree with the exact evaluation.
    for t in (10.0, 10.3, 10.0 + T_TO):
        assert plan.L.value(t)[0, 0] == pytest.approx(plan.flat_outputs(t)[0], abs=1e-9)
        assert plan.theta.EvalDerivative(t, 1)[0, 0] == pytest.approx(plan.flat_outputs(t)[4],
                                                                       abs=1e-7)
        assert plan.x.value(t)[0, 0] == pytest.approx(plan.state(t)[0], abs=1e-9)
        assert plan.x.EvalDerivative(t, 1)[0, 0] == pytest.approx(plan.state(t)[4], abs=1e-9)
    assert plan.L.start_time() == 10.0 and plan.L.end_time() == 10.0 + T_TO


def test_end_of_plan_holds_terminal_values(plan):
    end = plan.flat_outputs(plan.t_end)
    np.testing.assert_array_equal(plan.flat_outputs(plan.t_end + 0.3), end)
    np.testing.assert_array_equal(plan.inputs(plan.t_end + 1.0), plan.inputs(plan.t_end))
    np.testing.assert_array_equal(plan.flat_outputs(plan.t_start - 1.0),
                                  plan.flat_outputs(plan.t_start))
    assert plan.clamp_time(plan.t_end + 5) == plan.t_end


def test_flat_map_of_plan_reproduces_its_accelerations(plan):
    for t in np.linspace(0.01, T_TO - 0.01, 9):
        s = plan.state(t)
        q, qd = s[[0, 2, 3]], s[[4, 6, 7]]
        qdd = stance_accelerations(P, q, qd, plan.inputs(t))
        np.testing.assert_allclose(qdd, plan.accelerations(t), rtol=1e-9, atol=1e-9)
        # The planned accelerations are the plan's own second derivatives.
        h = 1e-4
        y = [plan.flat_outputs(t + k * h) for k in (-1, 0, 1)]
        fd = (y[2] - 2 * y[1] + y[0]) / h**2
        np.testing.assert_allclose(qdd[1:], fd[[0, 3]], rtol=1e-4, atol=1e-3)
        xd = [plan.state(t + k * h)[4] for k in (-1, 1)]
        assert qdd[0] == pytest.approx((xd[1] - xd[0]) / (2 * h), abs=1e-4)


def test_open_loop_first_40ms_follows_the_plan(plan):
    s0 = plan.initial_state

    def rhs(t, y):
        return np.concatenate([y[3:], stance_accelerations(P, y[:3], y[3:], plan.inputs(t))])

    y0 = s0[[0, 2, 3, 4, 6, 7]]
    t_eval = np.linspace(0, 0.04, 5)
    sol = solve_ivp(rhs, (0, 0.04), y0, t_eval=t_eval, rtol=1e-10, atol=1e-10)
    for t, y in zip(t_eval, sol.y.T, strict=True):
        np.testing.assert_allclose(y, plan.state(t)[[0, 2, 3, 4, 6, 7]], atol=1e-6)


def test_landing_plan_reaches_steady_rolling(planner):
    # Touchdown-like state: leg compressing fast, wheel rolling forward.
    s0 = np.array([1.0, P.wheel_radius, 0.7, -0.07, 0.25, 0.0, -2.8, -0.5])
    tg = StanceTarget(kind=PlanKind.LANDING, t_end=2.0 + 0.8, L=P.L0, v=0.3)
    plan = planner.plan(2.0, s0, tg)
    d = plan.diagnostics
    assert d.success, d.message
    assert plan.kind is PlanKind.LANDING
    np.testing.assert_allclose(d.terminal_error[[0, 1, 3, 4, 6]], 0, atol=2e-3)
    # Steady rolling: the terminal input holds the leg, no wheel torque.
    tau, dL = plan.inputs(plan.t_end)
    assert abs(tau) < 0.05 and dL == pytest.approx(P.m_b * P.g / P.K, abs=2e-3)


def test_unreachable_target_reports_the_binding_limit(planner, takeoff):
    # Tilted far forward and falling: the wheel cannot catch it within 12 Nm.
    s0 = np.array([0.0, P.wheel_radius, 0.6, math.radians(30), 0.0, 0.0, -2.0,
                   math.radians(30)])
    plan = planner.plan(0.0, s0, takeoff)
    d = plan.diagnostics
    assert not d.success
    assert d.binding_limit in ("wheel_torque", "leg_force", "normal_force")
    assert d.message != "ok"


def test_spring_mass_leg_reference_option(takeoff):
    """Option (not the paper): L_ref from (b), not from the integration (c)."""
    s0 = np.array([0.0, P.wheel_radius, 0.6, math.radians(15), 0.0, 0.0, 0.0, 0.0])
    paper = StancePlanner(P).plan(0.0, s0, takeoff)
    pl = StancePlanner(P, StancePlannerConfig(spring_mass_leg_reference=True))
    plan = pl.plan(0.0, s0, takeoff)
    assert plan.diagnostics.success, plan.diagnostics.message
    assert not paper.diagnostics.success and paper.diagnostics.binding_limit == "leg_force"
    cL, _ = pl.leg_reference(T_TO, 0.6, 0.0, takeoff.L, takeoff.Ld, takeoff.Ldd)
    t = np.linspace(0, T_TO, 50)
    np.testing.assert_allclose(plan.flat_outputs_at(t)[0], _legval_s(cL, t / T_TO), atol=2e-3)


# ------------------------------------------------- total leg force limit F_tot(L)

# Weaker than the robot's (robot_wslip_params: about 435 N + 517 N/m (L - L0)) so
# that it binds on the paper's 1 m take-off, with the actuator bound out of the way.
PT = WslipParams(leg_force_max=1000.0, total_leg_force_at_L0=380.0, total_leg_force_slope=400.0)


def _cheb_total_rows(planner, T, basis, p):
    """|K (L0 - L + u_L)| <= (1 - margin) F_tot(L) at the constraint samples, as rows
    (A, lo, hi) in the Chebyshev coefficients; u_L from the spring-mass model."""
    tc = T * planner.s_constraints
    B0, B2 = basis(tc, 0), basis(tc, 2)
    # K u_L = m_b Ldd + m_b g - K (L0 - L), so the total force is A_F a + c_F:
    A_F = p.K * (-B0) + (p.m_b * B2 + p.K * B0)
    c_F = p.K * p.L0 + (p.m_b * p.g - p.K * p.L0)
    am = 1 - planner.config.force_margin
    f0 = am * (p.total_leg_force_at_L0 - p.total_leg_force_slope * p.L0)
    aS = am * p.total_leg_force_slope
    return [(A_F - aS * B0, -np.inf, f0 - c_F), (A_F + aS * B0, -f0 - c_F, np.inf)]


def test_leg_reference_qp_with_active_total_limit():
    planner = StancePlanner(PT)
    T, args = T_TO, (0.6, 0.0, 0.79, 3.42, 0.0)
    c, flag = planner.leg_reference(T, *args)
    assert flag == 1
    basis, Qc, Aeq, beq, rows = _cheb_leg_problem(planner, T, *args, p=PT)
    total = _cheb_total_rows(planner, T, basis, PT)
    n = c.size
    tn = 0.5 * T * (np.cos(np.pi * (np.arange(n) + 0.5) / n) + 1)
    a_mine = np.linalg.solve(basis(tn), _legval_s(c, tn / T))
    np.testing.assert_allclose(Aeq @ a_mine, beq, atol=1e-9)
    for A, lo, hi in rows + total:
        v = A @ a_mine
        assert np.all(v >= lo - 1e-7) and np.all(v <= hi + 1e-7)
    # The push is limited by F_tot (upper side active), not by the actuator bound.
    A, _, hi = total[0]
    assert np.max(A @ a_mine - hi) == pytest.approx(0.0, abs=1e-6)
    AU, lo, hi = rows[0]
    assert np.all(AU @ a_mine < hi - 0.1)
    # Independent solve: MathematicalProgram + Clarabel.
    prog = MathematicalProgram()
    a = prog.NewContinuousVariables(n, "a")
    prog.AddQuadraticCost(2 * Qc, np.zeros(n), a, is_convex=True)
    prog.AddLinearEqualityConstraint(Aeq, beq, a)
    for A, lo, hi in rows + total:
        prog.AddLinearConstraint(A, np.broadcast_to(lo, A.shape[0]),
                                 np.broadcast_to(hi, A.shape[0]), a)
    res = ClarabelSolver().Solve(prog)
    assert res.is_success()
    a_ref = res.GetSolution(a)
    assert a_mine @ Qc @ a_mine == pytest.approx(a_ref @ Qc @ a_ref, rel=1e-5)
    t = np.linspace(0, T, 101)
    np.testing.assert_allclose(basis(t) @ a_mine, basis(t) @ a_ref, atol=2e-5)
    # Without the total limit the same QP pushes harder than (1 - margin) F_tot allows.
    c_free, _ = StancePlanner(WslipParams(leg_force_max=1000.0)).leg_reference(T, *args)
    s = np.linspace(0, 1, 401)
    L_free, Ldd_free = _legval_s(c_free, s), _legval_s(c_free, s, 2) / T**2
    ratio = np.max(PT.m_b * (Ldd_free + PT.g) / PT.total_leg_force_limit(L_free))
    assert ratio > 1 - planner.config.force_margin + 0.05


def test_plan_respects_the_total_limit_at_fine_samples():
    planner = StancePlanner(PT)
    plan = planner.plan(0.0, REST, takeoff_target(P, 1.0, 0.0, T_TO))
    d = plan.diagnostics
    assert d.success, d.message
    t = np.linspace(0.0, T_TO, 1001)
    L = plan.flat_outputs_at(t)[0]
    dL = np.array([plan.inputs(ti)[1] for ti in t])
    total = PT.K * (PT.L0 - L + dL)
    limit = PT.total_leg_force_at_L0 + PT.total_leg_force_slope * (L - PT.L0)
    assert np.all(np.abs(total) <= limit)
    ratio = np.max(np.abs(total) / limit)
    assert 0.8 < ratio < 1.0
    assert planner.total_leg_force_ratio(plan) == pytest.approx(ratio, abs=5e-3)
    # diagnostics.max_leg_force is the actuator part max |K dL*|.
    assert d.max_leg_force == pytest.approx(np.max(np.abs(PT.K * plan.dL_samples)))
    assert d.max_leg_force == pytest.approx(np.max(np.abs(PT.K * dL)), abs=2.0)


def test_final_check_reports_the_total_limit():
    # Tilted start, paper mode: the integrated L_ref follows the falling pendulum and
    # the final plan breaks F_tot although the spring-mass QP met it (as for the
    # actuator bound in test_spring_mass_leg_reference_option).
    s0 = np.array([0.0, P.wheel_radius, 0.6, math.radians(15), 0.0, 0.0, 0.0, 0.0])
    tg = takeoff_target(P, 1.0, 0.0, T_TO)
    planner = StancePlanner(PT)
    plan = planner.plan(0.0, s0, tg)
    d = plan.diagnostics
    assert d.qp_exitflag == 1 and not d.success and d.binding_limit == "leg_force"
    assert d.max_leg_force < PT.leg_force_max  # the actuator part is fine
    ratio = planner.total_leg_force_ratio(plan)
    assert ratio > 1.05 and "total leg force limit exceeded" in d.message
    assert f"{ratio:.3f}" in d.message
    # Within a tolerance above the ratio the same plan passes.
    loose = StancePlanner(PT, StancePlannerConfig(limit_tolerance=min(0.5, ratio - 0.999)))
    assert loose.plan(0.0, s0, tg).diagnostics.success
    # L_ref from the QP itself keeps it.
    fixed = StancePlanner(PT, StancePlannerConfig(spring_mass_leg_reference=True))
    assert fixed.plan(0.0, s0, tg).diagnostics.success


def test_total_limit_makes_the_leg_qp_infeasible():
    weak = WslipParams(leg_force_max=1000.0, total_leg_force_at_L0=350.0,
                       total_leg_force_slope=300.0)
    tg = takeoff_target(P, 1.0, 0.0, T_TO)
    d = StancePlanner(weak).plan(0.0, REST, tg).diagnostics
    assert d.qp_exitflag < 1 and not d.success and d.binding_limit == "leg_force"
    assert "dlref" in d.message and "total leg force limit" in d.message
    # It is F_tot that binds: without it the QP is feasible.
    _, flag = StancePlanner(WslipParams(leg_force_max=1000.0)).leg_reference(
        T_TO, 0.6, 0.0, tg.L, tg.Ld, tg.Ldd)
    assert flag == 1


def test_slack_total_limit_changes_nothing(plan, takeoff):
    slack = WslipParams(total_leg_force_at_L0=1e4)
    other = StancePlanner(slack).plan(0.0, REST, takeoff)
    assert other.diagnostics.success
    np.testing.assert_allclose(other.coeffs, plan.coeffs, rtol=1e-9, atol=1e-9)
    assert StancePlanner(P).total_leg_force_ratio(plan) == 0.0  # no limit: 0


# --------------------------------------------------------------- LeafSystem


def _system_and_context(target, state=REST, t0=0.0, **cfg):
    sys = StancePlannerSystem(P, StancePlannerConfig(**cfg))
    ctx = sys.CreateDefaultContext()
    ctx.SetTime(t0)
    sys.get_wslip_state_input_port().FixValue(ctx, state)
    sys.get_stance_target_input_port().FixValue(ctx, AbstractValue.Make(target))
    return sys, ctx


def test_system_ports_and_first_plan(takeoff):
    sys, ctx = _system_and_context(takeoff)
    assert sys.get_stance_plan_output_port().get_name() == "stance_plan"
    assert sys.get_wslip_input_output_port().size() == 2
    # wslip_input does not feed through from the measured state (no algebraic loop).
    assert not sys.HasDirectFeedthrough(sys.get_wslip_state_input_port().get_index(),
                                        sys.get_wslip_input_output_port().get_index())
    # Default context: placeholder plan, zero input.
    plan0 = sys.get_stance_plan_output_port().Eval(ctx)
    assert isinstance(plan0, StancePlan) and plan0.is_empty
    np.testing.assert_array_equal(sys.get_wslip_input_output_port().Eval(ctx), [0, 0])
    sys.ExecuteInitializationEvents(ctx)
    plan = sys.get_stance_plan_output_port().Eval(ctx)
    assert plan.success and plan.t_start == 0.0 and plan.t_end == T_TO
    np.testing.assert_allclose(plan.initial_state, REST)
    u = sys.get_wslip_input_output_port().Eval(ctx)
    np.testing.assert_allclose(u, np.clip(plan.inputs(0.0), -P.u_L_max, P.u_L_max))


def test_system_plans_in_absolute_time(takeoff):
    tg = StanceTarget(**{**takeoff.__dict__, "t_end": 7.0 + T_TO})
    sys, ctx = _system_and_context(tg, t0=7.0)
    sys.ExecuteInitializationEvents(ctx)
    plan = sys.get_plan(ctx)
    assert (plan.t_start, plan.t_end) == (7.0, 7.0 + T_TO)
    np.testing.assert_allclose(plan.flat_outputs(7.0)[[0, 1, 3, 4]], REST[[2, 6, 3, 7]],
                               atol=1e-12)


def test_system_receding_horizon_shrinks_and_stops(takeoff):
    sys, ctx = _system_and_context(takeoff)
    sim = Simulator(sys, ctx)
    sim.Initialize()
    sim.AdvanceTo(0.05)
    plan = sys.get_plan(ctx)
    assert plan.t_start == pytest.approx(0.04) and plan.t_end == T_TO
    assert plan.duration == pytest.approx(T_TO - 0.04)
    # The accelerations of y0 come from the previous plan at the replan time.
    n_before = sys.get_flags(ctx)["n_solves"]
    sim.AdvanceTo(T_TO)
    # (The fixed state input never moves, so late replans from rest fail; the
    # last attempt shows when replanning stopped.)
    last = sys.get_last_attempt(ctx)
    flags = sys.get_flags(ctx)
    # Ticks at 0.80 (0.10 s left) replan; 0.84 and 0.88 (< 0.08 s left) do not.
    assert last.t_start == pytest.approx(0.80) and last.t_end == T_TO
    assert flags["replanning_active"] == 0.0
    assert flags["n_solves"] == n_before + round((0.80 - 0.04) / 0.04)


def test_system_keeps_last_valid_plan_on_failure(takeoff):
    sys, ctx = _system_and_context(takeoff)
    sim = Simulator(sys, ctx)
    sim.Initialize()
    good = sys.get_plan(ctx)
    assert good.success
    bad = np.array([0.0, P.wheel_radius, 0.6, math.radians(30), 0.0, 0.0, -2.0,
                    math.radians(30)])
    sys.get_wslip_state_input_port().FixValue(ctx, bad)
    sim.AdvanceTo(0.045)
    attempt = sys.get_last_attempt(ctx)
    assert not attempt.success and attempt.t_start == pytest.approx(0.04)
    assert attempt.diagnostics.binding_limit is not None
    assert sys.get_stance_plan_output_port().Eval(ctx) is good
    flags = sys.get_flags(ctx)
    assert flags["last_attempt_ok"] == 0.0 and flags["n_failures"] >= 1
    assert flags["has_valid_plan"] == 1.0


def test_system_replans_at_once_when_the_target_changes(takeoff):
    sys, ctx = _system_and_context(takeoff)
    sim = Simulator(sys, ctx)
    sim.Initialize()
    sim.AdvanceTo(0.05)
    landing = StanceTarget(kind=PlanKind.LANDING, t_end=0.9, L=P.L0, v=0.0)
    sys.get_stance_target_input_port().FixValue(ctx, AbstractValue.Make(landing))
    sim.AdvanceTo(0.06)
    plan = sys.get_plan(ctx)
    assert plan.kind is PlanKind.LANDING and 0.05 <= plan.t_start < 0.06


def _convex_knots(L_low=0.30, L_high=0.90):
    """A convex total limit like the robot's, sampled every 5 mm: 240 N + 1500 N/m^2 (L - 0.4)^2."""
    Ls = np.linspace(L_low, L_high, 121)
    return [[float(L), float(240.0 + 1500.0 * (L - 0.4) ** 2)] for L in Ls]


def test_leg_reference_under_a_sampled_convex_limit():
    """A sampled convex F_tot is imposed through its lines at the solution's own L:
    the solution meets (1 - margin) F_tot(L) at the constraint samples (the limit
    evaluated by numpy.interp on the knots), with the upper side active, where the
    single tangent at the crouch-to-take-off midpoint, below the curve everywhere,
    makes the take-off infeasible."""
    knots = _convex_knots()
    PC = WslipParams(leg_force_max=1000.0, total_leg_force_knots=knots)
    L_m = 0.5 * (0.6 + 0.79)
    slope = 3000.0 * (L_m - 0.4)
    tangent = WslipParams(leg_force_max=1000.0,
                          total_leg_force_at_L0=240.0 + 1500.0 * (L_m - 0.4) ** 2
                          + slope * (PC.L0 - L_m),
                          total_leg_force_slope=slope)
    T, args = T_TO, (0.6, 0.0, 0.79, 3.42, 0.0)
    planner = StancePlanner(PC)
    c, flag = planner.leg_reference(T, *args)
    assert flag == 1
    s = planner.s_constraints
    L, Ldd = _legval_s(c, s), _legval_s(c, s, 2) / T**2
    force = PC.m_b * (Ldd + PC.g)
    limit = (1.0 - planner.config.force_margin) * np.interp(L, *np.array(knots).T)
    assert np.all(np.abs(force) <= limit + 1e-6)
    assert np.max(force - limit) == pytest.approx(0.0, abs=1e-3)
    # The single tangent, below the curve, cannot reach this take-off at all.
    _, flag_line = StancePlanner(tangent).leg_reference(T, *args)
    assert flag_line < 1
