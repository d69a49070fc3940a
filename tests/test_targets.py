"""Take-off and landing targets (targets.py) against independent references."""

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from wslip_drake.wslip.model import WslipParams, com, com_velocity
from wslip_drake.wslip.plans import PlanKind
from wslip_drake.wslip.targets import (
    InfeasibleTargetError,
    TakeoffRule,
    crouch_needed,
    landing_target,
    leg_work,
    max_apex_height,
    max_takeoff_leg_rate,
    takeoff_apex_height,
    takeoff_state,
    takeoff_target,
)

P = WslipParams()
TH, THD = math.radians(5.0), math.radians(-9.91)


def _ballistic_apex(cz0, czd0):
    """Apex of a point under gravity, by integration (independent of closed forms)."""
    ev = lambda t, y: y[1]  # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(lambda t, y: [y[1], -P.g], (0, 5), [cz0, czd0], events=ev,
                    rtol=1e-12, atol=1e-12)
    return sol.y_events[0][0][0]


def test_paper_example_is_a_one_metre_apex():
    apex = takeoff_apex_height(P, 0.79, 3.42, TH, THD)
    assert apex == pytest.approx(1.0, abs=0.005)
    # The same from the model's CoM helpers and a ballistic integration.
    _, cz = com(P, 0.0, P.wheel_radius, 0.79, TH)
    _, czd = com_velocity(P, 0.0, 0.0, 0.79, TH, 3.42, THD)
    assert _ballistic_apex(cz, czd) == pytest.approx(apex, abs=1e-9)


@pytest.mark.parametrize("apex, speed", [(1.0, 0.0), (0.9, 1.5), (1.05, -0.5)])
def test_takeoff_state_reaches_the_requested_apex_and_speed(apex, speed):
    s = takeoff_state(P, apex, speed)
    assert (s.L, s.theta, s.thetad) == (P.L0, pytest.approx(TH), pytest.approx(THD))
    assert (s.Ldd, s.thetadd, s.vd) == (0.0, 0.0, 0.0)
    cx_d, cz_d = com_velocity(P, s.v, 0.0, s.L, s.theta, s.Ld, s.thetad)
    assert cx_d == pytest.approx(speed, abs=1e-12)
    _, cz = com(P, 0.0, P.wheel_radius, s.L, s.theta)
    assert _ballistic_apex(cz, cz_d) == pytest.approx(apex, abs=1e-9)


def test_one_metre_request_gives_the_paper_leg_rate():
    assert takeoff_state(P, 1.0, 0.0).Ld == pytest.approx(3.42, abs=0.02)


def test_target_fields():
    tg = takeoff_target(P, 1.0, 0.3, t_end=2.5)
    s = takeoff_state(P, 1.0, 0.3)
    assert tg.kind is PlanKind.TAKEOFF and tg.t_end == 2.5
    np.testing.assert_allclose(tg.terminal_vector(),
                               [s.L, s.Ld, 0, s.theta, s.thetad, 0, s.v, 0])


def _spring_mass_leg_rate(L_from, L_to, force):
    """Ldot at L_to of m_b Ldd = -m_b g + K (L0 - L) + force from rest at L_from."""
    ev = lambda t, y: y[0] - L_to  # noqa: E731
    ev.terminal, ev.direction = True, 1
    rhs = lambda t, y: [y[1], -P.g + (P.K * (P.L0 - y[0]) + force) / P.m_b]  # noqa: E731
    sol = solve_ivp(rhs, (0, 5), [L_from, 0.0], events=ev, rtol=1e-12, atol=1e-12)
    return sol.y_events[0][0][1]


def test_energy_bound_and_crouch():
    # From rest at a crouch, full actuator force: the bound is exactly reached.
    for L_c in (0.35, 0.42, 0.5):
        assert max_takeoff_leg_rate(P, 0.79, L_c) == pytest.approx(
            _spring_mass_leg_rate(L_c, 0.79, P.leg_force_max), rel=1e-9)
    # The paper's 3.42 m/s at L0 needs a crouch to about 0.45 - 0.5 m.
    L_c = crouch_needed(P, 0.79, 3.42)
    assert 0.45 <= L_c <= 0.5
    assert _spring_mass_leg_rate(L_c, 0.79, P.leg_force_max) == pytest.approx(3.42, rel=1e-9)


def test_beyond_the_leg_force_limit_raises_with_the_largest_apex():
    rule = TakeoffRule()
    best = max_apex_height(P, rule)
    assert 1.0 < best < 1.2
    s = takeoff_state(P, best - 1e-9, 0.0, rule)
    assert s.Ld == pytest.approx(max_takeoff_leg_rate(P, P.L0, rule.min_leg_length), rel=1e-6)
    with pytest.raises(InfeasibleTargetError) as info:
        takeoff_state(P, best + 0.01, 0.0, rule)
    assert info.value.limit == "leg_force"
    assert info.value.max_feasible_apex == pytest.approx(best)
    assert "leg force" in str(info.value) and f"{best:.3f}" in str(info.value)
    assert isinstance(info.value, ValueError)
    # A deeper allowed crouch allows a higher jump.
    assert max_apex_height(P, TakeoffRule(min_leg_length=0.3)) > best


def test_wheel_torque_and_low_apex_limits():
    with pytest.raises(InfeasibleTargetError) as info:
        takeoff_state(P, 1.0, 12.0, horizon=0.9)
    assert info.value.limit == "wheel_torque" and "wheel torque" in str(info.value)
    takeoff_state(P, 1.0, 5.0, horizon=0.9)  # 12 Nm / (r M) * 0.9 s = 10.6 m/s: fine
    with pytest.raises(InfeasibleTargetError) as info:
        takeoff_state(P, 0.5, 0.0)
    assert info.value.limit == "apex_below_takeoff"


def test_landing_target():
    tg = landing_target(P, 0.7, t_end=3.0)
    assert tg.kind is PlanKind.LANDING and tg.t_end == 3.0
    np.testing.assert_allclose(tg.terminal_vector(), [P.L0, 0, 0, 0, 0, 0, 0.7, 0])
    assert landing_target(P, 0.0, 1.0, L_stand=0.6).L == 0.6
    with pytest.raises(InfeasibleTargetError) as info:
        landing_target(P, 0.0, 1.0, L_stand=1.5)  # m_b g + K (1.5 - L0) = 390 N
    assert info.value.limit == "leg_force"


# ------------------------------------------------- total leg force limit F_tot(L)

# Actuator 200 N (the spring on top) and a total limit that crosses it at L = 0.54 m.
PT = WslipParams(total_leg_force_at_L0=430.0, total_leg_force_slope=500.0)


def _leg_force(p, L):
    """The largest force along the leg at L: min(F + K (L0 - L), F_tot(L)), by hand."""
    force = p.leg_force_max + p.K * (p.L0 - L)
    if p.total_leg_force_at_L0 > 0:
        force = min(force, p.total_leg_force_at_L0 + p.total_leg_force_slope * (L - p.L0))
    return force


def _pushed_leg_rate(p, L_from, L_to):
    """Ldot at L_to of m_b Ldd = _leg_force(L) - m_b g from rest at L_from (solve_ivp)."""
    ev = lambda t, y: y[0] - L_to  # noqa: E731
    ev.terminal, ev.direction = True, 1
    rhs = lambda t, y: [y[1], _leg_force(p, y[0]) / p.m_b - p.g]  # noqa: E731
    sol = solve_ivp(rhs, (0, 5), [L_from, 0.0], events=ev, rtol=1e-12, atol=1e-12,
                    max_step=1e-3)
    return sol.y_events[0][0][1]


def test_total_leg_force_limit_helper():
    assert P.total_leg_force_limit(0.5) == math.inf and not P.has_total_leg_force_limit
    assert np.all(np.isinf(P.total_leg_force_limit(np.array([0.4, 0.6]))))
    assert PT.has_total_leg_force_limit
    assert PT.total_leg_force_limit(0.59) == pytest.approx(430.0 - 100.0)
    np.testing.assert_allclose(PT.total_leg_force_limit(np.array([0.79, 0.69])), [430.0, 380.0])
    assert PT.total_leg_force(0.6, 0.1) == pytest.approx(418.0 * 0.29)


@pytest.mark.parametrize("L_from, L_to", [(0.42, 0.79), (0.6, 0.79), (0.42, 0.5), (0.3, 0.7)])
def test_leg_work_matches_quadrature(L_from, L_to):
    for p in (P, PT):
        # (points: a hint where the two force lines cross, 200 + 418 d = 430 - 500 d.)
        ref, _ = quad(lambda L: _leg_force(p, L) - p.m_b * p.g, L_from, L_to,  # noqa: B023
                      points=[0.79 - 230.0 / 918.0], epsabs=1e-12, limit=200)
        assert leg_work(p, L_from, L_to) == pytest.approx(ref, rel=1e-10)
    assert leg_work(PT, 0.7, 0.6) == 0.0


def test_energy_bound_with_the_total_limit():
    for L_c in (0.42, 0.45, 0.6):
        assert max_takeoff_leg_rate(PT, 0.79, L_c) == pytest.approx(
            _pushed_leg_rate(PT, L_c, 0.79), rel=1e-7)
    # The total limit only removes force: a lower apex than the actuator bound alone.
    assert max_apex_height(PT) < max_apex_height(P)
    # crouch_needed is the inverse: from it, full force reaches the requested rate.
    L_c = crouch_needed(PT, 0.79, 3.42)
    assert 0.4 < L_c < 0.5
    assert _pushed_leg_rate(PT, L_c, 0.79) == pytest.approx(3.42, rel=1e-7)
    with pytest.raises(ValueError):
        crouch_needed(WslipParams(total_leg_force_at_L0=100.0), 0.79, 3.42)


def test_beyond_the_total_limit_raises_with_the_largest_apex():
    rule = TakeoffRule()
    best = max_apex_height(PT, rule)
    # Independent: the apex of the ballistic flight from the integrated take-off rate.
    Ld = _pushed_leg_rate(PT, rule.min_leg_length, PT.L0)
    _, cz = com(PT, 0.0, PT.wheel_radius, PT.L0, TH)
    _, czd = com_velocity(PT, 0.0, 0.0, PT.L0, TH, Ld, THD)
    assert best == pytest.approx(_ballistic_apex(cz, czd), abs=1e-6)
    takeoff_state(PT, best - 1e-6, 0.0, rule)
    with pytest.raises(InfeasibleTargetError) as info:
        takeoff_state(PT, best + 0.01, 0.0, rule)
    assert info.value.limit == "leg_force"
    assert info.value.max_feasible_apex == pytest.approx(best)
    assert "total leg force limit" in str(info.value) and f"{best:.3f}" in str(info.value)


def test_landing_target_with_the_total_limit():
    landing_target(PT, 0.0, 1.0, L_stand=0.6)  # m_b g = 93 N <= F_tot(0.6) = 335 N
    weak = WslipParams(total_leg_force_at_L0=100.0, total_leg_force_slope=500.0)
    with pytest.raises(InfeasibleTargetError) as info:
        landing_target(weak, 0.0, 1.0, L_stand=0.6)  # F_tot(0.6) = 5 N
    assert info.value.limit == "leg_force" and "total leg force" in str(info.value)
