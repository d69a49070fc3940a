"""Tests of the flight planner, eq. (flightplan), against independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from scipy.integrate import quad, solve_ivp
from scipy.optimize import LinearConstraint, minimize

import wslip_drake.wslip.flight_planner as fp_module
from wslip_drake.config_loader import ConfigError, load_config, validate
from wslip_drake.wslip.flight_planner import (
    FlightPlanError,
    FlightPlannerConfig,
    FlightPlannerSystem,
    plan_flight,
)
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plant import WslipMode, WslipPlant, make_wslip_simulator

P = WslipParams()
R = P.wheel_radius
A = P.m_b / P.M
MU = P.m_b * P.m_w / P.M
# The paper's take-off state (5 deg, -9.91 deg/s, 0.79 m, 3.42 m/s) on flat ground.
TAKEOFF = np.array([0.0, R, 0.79, math.radians(5.0), 0.0, 0.0, 3.42, math.radians(-9.91)])


def com0(s):
    x, z, L, th, xd, zd, Ld, thd = s
    return (x + A * L * math.sin(th), z + A * L * math.cos(th),
            xd + A * (Ld * math.sin(th) + L * thd * math.cos(th)),
            zd + A * (Ld * math.cos(th) - L * thd * math.sin(th)))


def L_of(plan, t, k=0):
    pp = plan.leg_length
    return float((pp.value(t) if k == 0 else pp.EvalDerivative(t, k))[0, 0])


def test_constraints_and_ballistic_com():
    cfg = FlightPlannerConfig()
    t0 = 1.3
    plan = plan_flight(P, cfg, TAKEOFF, t0)
    cx0, cz0, cxd0, czd0 = com0(TAKEOFF)
    assert plan.T_top == pytest.approx(czd0 / P.g, rel=1e-12)
    assert plan.t_takeoff == t0 and plan.t_touchdown == pytest.approx(t0 + plan.T_f)
    t1 = plan.t_touchdown
    assert L_of(plan, t0) == pytest.approx(TAKEOFF[2], abs=1e-9)
    assert L_of(plan, t0, 1) == pytest.approx(TAKEOFF[6], abs=1e-8)
    assert L_of(plan, t1) == pytest.approx(cfg.L_TD, abs=1e-9)
    assert L_of(plan, t1, 1) == pytest.approx(cfg.Ldot_TD, abs=1e-8)
    n = cfg.num_constraint_samples
    for i in range(1, n + 1):
        L = L_of(plan, t0 + plan.T_f * i / (n + 1))
        assert cfg.L_min - 1e-9 <= L <= cfg.L_max + 1e-9
    # The leg is retracted near L_des at the apex (the regulariser is small).
    assert L_of(plan, t0 + plan.T_top) == pytest.approx(cfg.L_des, abs=2e-3)
    for t in np.linspace(t0, t1, 7):
        tau = t - t0
        c = plan.com.value(t)[:, 0]
        np.testing.assert_allclose(c, [cx0 + cxd0 * tau, cz0 + czd0 * tau - 0.5 * P.g * tau**2],
                                   atol=1e-12)
    assert plan.converged


def test_flight_time_and_theta_match_closed_form_and_ode():
    cfg = FlightPlannerConfig()
    plan = plan_flight(P, cfg, TAKEOFF, 0.0)
    _, cz0, _, czd0 = com0(TAKEOFF)
    h = MU * TAKEOFF[2] ** 2 * TAKEOFF[7]
    assert plan.angular_momentum == pytest.approx(h, rel=1e-12)
    # theta(t) from thetadot = h / (mu L(t)^2), integrated independently.
    sol = solve_ivp(lambda t, y: [h / (MU * L_of(plan, t) ** 2)], (0.0, plan.T_f),
                    [TAKEOFF[3]], rtol=1e-12, atol=1e-13, dense_output=True)
    for t in np.linspace(0.0, plan.T_f, 9):
        assert plan.theta.value(t)[0, 0] == pytest.approx(sol.sol(t)[0], abs=1e-9)
    th_td = sol.sol(plan.T_f)[0]
    assert plan.theta_touchdown == pytest.approx(th_td, abs=1e-9)
    # The paper's closed form of T_f with the (iterated) touchdown angle.
    target = R + A * cfg.L_TD * math.cos(th_td)
    T_ref = (czd0 + math.sqrt(czd0**2 - 2 * P.g * (target - cz0))) / P.g
    assert plan.T_f == pytest.approx(T_ref, abs=1e-9)


def _reference_solution(cfg, T_f, T_top, L0, Ld0):
    """The QP solved by scipy (trust-constr) in a shifted-Legendre basis.

    Returns L(t) of the solution and its cost; the regulariser's Gram matrix
    comes from Gauss quadrature (exact for polynomials).
    """
    N = cfg.degree
    D = np.zeros((N + 1, N + 1))  # d/ds on Legendre coefficients of P_k(2s - 1)
    for j in range(N + 1):
        d = npleg.legder(np.eye(N + 1)[j]) * 2.0
        D[: d.size, j] = d

    def rows(s, k=0):
        """Row vector r with r @ c = d^k L / dt^k at s."""
        v = npleg.legvander(np.atleast_1d(2.0 * s - 1.0), N)[0]
        return v @ np.linalg.matrix_power(D, k) / T_f**k

    xg, wg = npleg.leggauss(N + 2)
    V2 = np.array([rows(0.5 * (x + 1.0), 2) for x in xg])
    G = (V2 * (0.5 * T_f * wg)[:, None]).T @ V2  # int_0^T_f Lddot^2 dt = c G c
    r_top = rows(T_top / T_f)
    scale = 1e3
    H = scale * 2.0 * (np.outer(r_top, r_top) + cfg.epsilon * G)
    f = -scale * 2.0 * cfg.L_des * r_top

    n = cfg.num_constraint_samples
    A_eq = np.array([rows(0.0), rows(0.0, 1), rows(1.0), rows(1.0, 1)])
    b_eq = np.array([L0, Ld0, cfg.L_TD, cfg.Ldot_TD])
    A_in = np.array([rows(i / (n + 1)) for i in range(1, n + 1)])
    constraints = [LinearConstraint(A_eq, b_eq, b_eq),
                   LinearConstraint(A_in, cfg.L_min, cfg.L_max)]
    c0 = np.linalg.lstsq(A_eq, b_eq, rcond=None)[0]
    res = minimize(lambda c: 0.5 * c @ H @ c + f @ c, c0, jac=lambda c: H @ c + f,
                   hess=lambda c: H, constraints=constraints, method="trust-constr",
                   options={"gtol": 1e-12, "xtol": 1e-14, "maxiter": 20000})
    assert res.status in (1, 2), res.message
    c = res.x

    def L_ref(t):
        return float(rows(t / T_f) @ c)

    cost = (L_ref(T_top) - cfg.L_des) ** 2 + cfg.epsilon * c @ G @ c
    return L_ref, cost


def _plan_cost(plan, cfg):
    t0 = plan.t_takeoff
    acc = quad(lambda t: L_of(plan, t, 2) ** 2, t0, plan.t_touchdown, limit=200,
               epsabs=1e-12)[0]
    return (L_of(plan, t0 + plan.T_top) - cfg.L_des) ** 2 + cfg.epsilon * acc


@pytest.mark.parametrize("cfg", [
    FlightPlannerConfig(),
    # L_des below L_min: the lower bound becomes active around the apex.
    FlightPlannerConfig(L_des=0.2, L_min=0.55, epsilon=1e-5),
], ids=["unconstrained", "active_lower_bound"])
def test_qp_matches_independent_scipy_solve(cfg):
    plan = plan_flight(P, cfg, TAKEOFF, 0.0)
    L_ref, cost_ref = _reference_solution(cfg, plan.T_f, plan.T_top, TAKEOFF[2], TAKEOFF[6])
    for t in np.linspace(0.0, plan.T_f, 15):
        assert L_of(plan, t) == pytest.approx(L_ref(t), abs=2e-5)
    assert _plan_cost(plan, cfg) == pytest.approx(cost_ref, rel=1e-5, abs=1e-12)
    n = cfg.num_constraint_samples
    samples = [L_of(plan, plan.T_f * i / (n + 1)) for i in range(1, n + 1)]
    if cfg.L_des < cfg.L_min:
        assert min(samples) == pytest.approx(cfg.L_min, abs=1e-8)


def test_qp_first_order_optimality_along_feasible_directions():
    # With no inequality active, the directional derivative of the cost along
    # every feasible direction delta (delta, delta' vanish at both ends) is zero.
    cfg = FlightPlannerConfig()
    plan = plan_flight(P, cfg, TAKEOFF, 0.0)
    T, s_top = plan.T_f, plan.T_top / plan.T_f
    e_top = L_of(plan, plan.T_top) - cfg.L_des
    for k in range(cfg.degree - 3):
        def delta(s, k=k):
            return s**2 * (1 - s) ** 2 * s**k

        def delta_dd(s, k=k):  # d2/ds2 of s^(k+2) (1-s)^2
            m = k + 2
            return (m * (m - 1) * s ** (m - 2) * (1 - s) ** 2 - 4 * m * s ** (m - 1) * (1 - s)
                    + 2 * s**m)

        term_apex = 2 * e_top * delta(s_top)
        term_reg = 2 * cfg.epsilon * quad(
            lambda t: L_of(plan, t, 2) * delta_dd(t / T) / T**2, 0.0, T, limit=200,
            epsabs=1e-14)[0]
        scale = abs(term_apex) + abs(term_reg)
        assert scale > 0
        assert abs(term_apex + term_reg) < 1e-6 * scale + 1e-13


def test_landing_on_raised_step_shortens_flight():
    cfg = FlightPlannerConfig()
    step_x, step_h = 0.02, 0.15  # the landing point (about x = 0.16) is on the step

    def terrain(x):
        return step_h if x > step_x else 0.0

    flat = plan_flight(P, cfg, TAKEOFF, 0.0)
    step = plan_flight(P, cfg, TAKEOFF, 0.0, terrain=terrain)
    assert step.landing_ground_height == step_h
    assert step.landing_x > step_x
    _, cz0, _, czd0 = com0(TAKEOFF)
    target = step_h + R + A * cfg.L_TD * math.cos(step.theta_touchdown)
    T_ref = (czd0 + math.sqrt(czd0**2 - 2 * P.g * (target - cz0))) / P.g
    assert step.T_f == pytest.approx(T_ref, abs=1e-9)
    assert step.T_f < flat.T_f - 0.05
    # A step the flight lands before (edge beyond the landing point) changes nothing.
    far = plan_flight(P, cfg, TAKEOFF, 0.0, terrain=lambda x: step_h if x > 5.0 else 0.0)
    assert far.T_f == pytest.approx(flat.T_f, abs=1e-12)


def test_too_low_takeoff_raises():
    # Falling at take-off from low height: the CoM never reaches touchdown height.
    s = np.array([0.0, R, 0.5, 0.0, 0.0, 0.0, -1.0, 0.0])
    with pytest.raises(FlightPlanError, match="apex"):
        plan_flight(P, FlightPlannerConfig(), s, 0.0)


def test_config_loads_from_yaml():
    cfg = load_config(FlightPlannerConfig, text="degree: 9\nL_des: 0.45\nLdot_TD: -0.2")
    assert (cfg.degree, cfg.L_des, cfg.Ldot_TD) == (9, 0.45, -0.2)
    with pytest.raises(ConfigError, match="epsilon"):
        load_config(FlightPlannerConfig, text="epsilon: 0")


def test_config_validation():
    with pytest.raises(ConfigError, match="L_min"):
        validate(FlightPlannerConfig(L_min=0.9, L_max=0.8))
    with pytest.raises(ConfigError, match="L_TD"):
        validate(FlightPlannerConfig(L_TD=1.2))
    with pytest.raises(ConfigError, match="degree"):
        validate(FlightPlannerConfig(degree=3))
    validate(FlightPlannerConfig())


def _flight_diagram(terrain=None, takeoff_time=0.01):
    builder = DiagramBuilder()
    plant = builder.AddSystem(WslipPlant(P, terrain=terrain, takeoff_time=takeoff_time))
    planner = builder.AddSystem(FlightPlannerSystem(P, FlightPlannerConfig(), terrain=terrain))
    builder.Connect(plant.get_takeoff_state_output_port(),
                    planner.get_takeoff_state_input_port())
    builder.Connect(planner.get_flight_leg_length_output_port(),
                    plant.get_flight_leg_length_input_port())
    log = LogVectorOutput(plant.get_state_output_port(), builder)
    return builder.Build(), plant, planner, log


@pytest.mark.parametrize("step_h", [0.0, 0.1])
def test_system_plans_once_at_takeoff_and_plant_lands_on_plan(monkeypatch, step_h):
    calls = []
    real = fp_module.plan_flight

    def counting(*args, **kwargs):
        calls.append(args[3])
        return real(*args, **kwargs)

    monkeypatch.setattr(fp_module, "plan_flight", counting)

    def terrain(x):
        return step_h if x > 0.05 else 0.0

    diagram, plant, planner, log = _flight_diagram(terrain)
    sim = make_wslip_simulator(diagram)
    ctx = sim.get_mutable_context()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    # Start at the take-off state; the commanded take-off is at 0.01 s (no
    # stance input: the state coasts for 10 ms with N > 0 and then takes off).
    plant.set_state(pc, TAKEOFF, WslipMode.STANCE)
    plc = planner.GetMyContextFromRoot(ctx)
    assert planner.get_flight_plan_output_port().Eval(plc) is None
    assert np.all(np.isnan(planner.get_flight_leg_length_output_port().Eval(plc)))
    sim.Initialize()
    sim.AdvanceTo(1.0)
    assert len(calls) == 1
    to = plant.get_takeoff_state_output_port().Eval(pc)
    td = plant.get_touchdown_state_output_port().Eval(pc)
    assert calls[0] == to[0] == pytest.approx(0.01, abs=1e-7)
    plan = planner.get_flight_plan_output_port().Eval(plc)
    assert plan.t_takeoff == to[0]
    np.testing.assert_allclose(plan.takeoff_state, to[1:])
    # The plant follows the plan and lands when and where it was planned.
    assert td[0] == pytest.approx(plan.t_touchdown, abs=1e-6)
    pre = td[1:9]
    assert pre[2] == pytest.approx(0.7, abs=1e-6)
    assert pre[3] == pytest.approx(plan.theta_touchdown, abs=1e-6)
    assert pre[0] == pytest.approx(plan.landing_x, abs=1e-6)
    assert pre[1] == pytest.approx(step_h + R, abs=1e-6)
    assert plan.landing_ground_height == step_h
