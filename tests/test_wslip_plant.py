"""Tests of the hybrid W-SLIP plant against independent references.

The stance reference is the paper's eq. (eom_wslip), transcribed here (not
imported from model.py) and integrated with scipy's solve_ivp; flight is
checked against the ballistic closed form and angular-momentum conservation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from wslip_drake.wslip.model import WslipParams, flight_time
from wslip_drake.wslip.plant import WslipMode, WslipPlant, simulate_wslip

P = WslipParams()
R = P.wheel_radius
A = P.m_b / P.M  # base mass fraction
MU = P.m_b * P.m_w / P.M  # reduced mass: I = MU L^2


def paper_rhs(t, y, u_of_t):
    """Eq. (eom_wslip) as printed in the paper: y = (x, L, th, xd, Ld, thd)."""
    x, L, th, xd, Ld, thd = y
    mb, mw, g, K, L0 = P.m_b, P.m_w, P.g, P.K, P.L0
    s, c = math.sin(th), math.cos(th)
    H = np.array([[mb + mw, mb * s, mb * L * c], [mb * s, mb, 0.0], [mb * L * c, 0.0, mb * L**2]])
    C = np.array([
        2 * mb * Ld * thd * c - mb * L * thd**2 * s,
        -mb * L * thd**2 + mb * g * c - K * (L0 - L),
        2 * mb * L * Ld * thd - mb * g * L * s,
    ])
    B = np.array([[1.0 / R, 0.0], [0.0, K], [-1.0, 0.0]])
    qdd = np.linalg.solve(H, B @ np.asarray(u_of_t(t)) - C)
    return [xd, Ld, thd, *qdd]


def paper_normal_force(t, y, u_of_t):
    """N = M g + m_b d^2/dt^2 (L cos th): vertical momentum balance, wheel at rest in z."""
    _, L, th, _, Ld, thd = y
    _, _, _, _, Ldd, thdd = paper_rhs(t, y, u_of_t)
    zdd_leg = (Ldd * math.cos(th) - 2 * Ld * thd * math.sin(th) - L * thdd * math.sin(th)
               - L * thd**2 * math.cos(th))
    return P.M * P.g + P.m_b * zdd_leg


def state8(x, L, th, xd, Ld, thd, z=R, zd=0.0):
    return np.array([x, z, L, th, xd, zd, Ld, thd])


def test_stance_matches_paper_dynamics_with_solve_ivp():
    def u(t):
        return (0.8 * math.sin(3.0 * t), 0.05 + 0.03 * math.sin(4.0 * t))

    s0 = state8(0.1, 0.6, 0.03, 0.2, 0.1, -0.05)
    T = 0.4
    log = simulate_wslip(s0, T, wslip_input=u)
    assert np.all(log.modes == WslipMode.STANCE)
    y0 = [s0[0], s0[2], s0[3], s0[4], s0[6], s0[7]]
    ref = solve_ivp(paper_rhs, (0.0, T), y0, args=(u,), rtol=1e-11, atol=1e-12,
                    dense_output=True)
    idx = [0, 2, 3, 4, 6, 7]
    for k in range(0, len(log.times), max(1, len(log.times) // 25)):
        t = log.times[k]
        np.testing.assert_allclose(log.states[k, idx], ref.sol(t), atol=2e-5)
    # The axle stays on the ground.
    np.testing.assert_allclose(log.states[:, 1], R, atol=1e-12)
    np.testing.assert_allclose(log.states[:, 5], 0.0, atol=1e-12)
    # Ground force: f_x = tau_w / r and N from the vertical momentum balance.
    for k in range(0, len(log.times), max(1, len(log.times) // 10)):
        t = log.times[k]
        y = ref.sol(t)
        assert log.ground_forces[k, 0] == pytest.approx(u(t)[0] / R, rel=1e-9)
        assert log.ground_forces[k, 1] == pytest.approx(paper_normal_force(t, y, u), abs=1e-2)


def test_normal_force_at_rest_closed_form():
    # Upright at rest, the leg force K (L0 - L + dL) pushes the wheel down.
    L, dL = 0.65, 0.02
    log = simulate_wslip(state8(0.0, L, 0.0, 0.0, 0.0, 0.0), 1e-4, wslip_input=(0.0, dL))
    N0 = log.ground_forces[0, 1]
    assert N0 == pytest.approx(P.m_w * P.g + P.K * (P.L0 - L + dL), rel=1e-12)


def test_takeoff_when_normal_force_goes_negative():
    # Pulling the leg in ever harder: the wheel is lifted once the leg's
    # tension exceeds the wheel's weight (N crosses zero).
    def u(t):
        return (0.0, 0.033 - 3.0 * t)

    s0 = state8(0.0, 0.6, 0.0, 0.0, 0.0, 0.0)
    log = simulate_wslip(s0, 0.2, wslip_input=u)
    y0 = [0.0, 0.6, 0.0, 0.0, 0.0, 0.0]

    def n_event(t, y, u_of_t):
        return paper_normal_force(t, y, u_of_t)

    n_event.terminal = True
    n_event.direction = -1
    ref = solve_ivp(paper_rhs, (0.0, 0.2), y0, args=(u,), events=n_event, rtol=1e-11,
                    atol=1e-12)
    assert ref.t_events[0].size == 1
    t_star = ref.t_events[0][0]
    assert 0.05 < t_star < 0.2
    t_takeoff = log.takeoff[0]
    assert t_takeoff == pytest.approx(t_star, abs=1e-6)
    np.testing.assert_allclose(log.takeoff[[1, 3, 4, 5, 7, 8]], ref.y_events[0][0], atol=1e-6)
    assert log.modes[-1] == WslipMode.FLIGHT
    # In stance before take-off the normal force was positive.
    before = log.times < t_takeoff - 1e-9
    assert np.all(log.ground_forces[before & (log.modes == WslipMode.STANCE), 1] > 0.0)


def test_commanded_takeoff_time_and_continuity():
    s0 = state8(0.0, 0.7, 0.02, 0.1, 0.5, 0.0)
    # Equilibrium-ish leg input keeps N > 0 until the commanded time; in flight
    # the leg is commanded to retract to 0.5 m, which lifts the wheel.
    log = simulate_wslip(s0, 0.25, wslip_input=(0.0, 0.1), takeoff_time=0.2,
                         flight_leg_length=(0.5, 0.0, 0.0))
    assert log.takeoff[0] == pytest.approx(0.2, abs=1e-7)
    k = np.searchsorted(log.times, 0.2)
    assert np.all(log.modes[: k - 1] == WslipMode.STANCE)
    assert log.modes[-1] == WslipMode.FLIGHT
    # No state jump at take-off: the record equals the stance trajectory's end.
    np.testing.assert_allclose(log.takeoff[1:], log.states[k - 1], atol=1e-6)


def test_input_saturation():
    s0 = state8(0.0, 0.6, 0.0, 0.0, 0.0, 0.0)
    T = 0.05
    log = simulate_wslip(s0, T, wslip_input=(50.0, 2.0))
    np.testing.assert_allclose(log.inputs, np.tile([P.wheel_torque_max, P.leg_force_max / P.K],
                                                   (len(log.times), 1)))
    log_neg = simulate_wslip(s0, 1e-4, wslip_input=(-50.0, -2.0))
    np.testing.assert_allclose(log_neg.inputs[0], [-12.0, -200.0 / 418.0])

    def u_sat(t):
        return (12.0, 200.0 / 418.0)

    ref = solve_ivp(paper_rhs, (0.0, T), [0, 0.6, 0, 0, 0, 0], args=(u_sat,), rtol=1e-11,
                    atol=1e-12)
    np.testing.assert_allclose(log.states[-1, [0, 2, 3, 4, 6, 7]], ref.y[:, -1], atol=1e-6)


def _ballistic(c0, cd0, t):
    return np.array([c0[0] + cd0[0] * t, c0[1] + cd0[1] * t - 0.5 * P.g * t**2])


def _com(s):
    x, z, L, th, xd, zd, Ld, thd = s
    c = np.array([x + A * L * math.sin(th), z + A * L * math.cos(th)])
    cd = np.array([xd + A * (Ld * math.sin(th) + L * thd * math.cos(th)),
                   zd + A * (Ld * math.cos(th) - L * thd * math.sin(th))])
    return c, cd


def test_flight_ballistic_com_and_angular_momentum():
    # A kinematic leg command that starts at the initial leg state.
    L0, w, amp = 0.7, 6.0, 0.08

    def leg(t):
        return (L0 + amp * math.sin(w * t), amp * w * math.cos(w * t),
                -amp * w * w * math.sin(w * t))

    s0 = np.array([0.0, 0.6, L0, 0.1, 0.8, 1.2, amp * w, -0.6])
    log = simulate_wslip(s0, 0.3, mode=WslipMode.FLIGHT, flight_leg_length=leg)
    assert np.all(log.modes == WslipMode.FLIGHT)
    c0, cd0 = _com(s0)
    h0 = MU * L0**2 * s0[7]
    for k in range(len(log.times)):
        t, s = log.times[k], log.states[k]
        c, cd = _com(s)
        np.testing.assert_allclose(c, _ballistic(c0, cd0, t), atol=1e-6)
        np.testing.assert_allclose(cd, [cd0[0], cd0[1] - P.g * t], atol=1e-6)
        assert MU * s[2] ** 2 * s[7] == pytest.approx(h0, abs=1e-7)
        assert s[2] == pytest.approx(leg(t)[0], abs=1e-6)
    assert np.all(log.ground_forces == 0.0)


def test_touchdown_time_and_velocity_reset():
    # Constant leg length: theta(t) = th0 + thd0 t, so touchdown solves
    # c_z(t) = r + m_b/M L cos(theta(t)) in closed form (up to a root find).
    L, th0, thd0 = 0.7, 0.1, -0.4
    s0 = np.array([0.0, 0.35, L, th0, 0.6, 1.0, 0.0, thd0])
    log = simulate_wslip(s0, 2.0, mode=WslipMode.FLIGHT, flight_leg_length=(L, 0.0, 0.0),
                         stop_at_touchdown=True)
    c0, cd0 = _com(s0)

    def wheel_height(t):
        return _ballistic(c0, cd0, t)[1] - A * L * math.cos(th0 + thd0 * t) - R

    t_ref = brentq(wheel_height, 0.1, 1.5)
    t_td = log.touchdown[0]
    assert t_td == pytest.approx(t_ref, abs=1e-6)
    th_td = th0 + thd0 * t_td
    assert t_td == pytest.approx(flight_time(P, c0[1], cd0[1], L, th_td, 0.0), abs=1e-6)

    pre, post = log.touchdown[1:9], log.touchdown[9:17]
    assert pre[5] < -1.0  # falling
    # Positions unchanged; axle: zdot -> 0, xdot kept.
    np.testing.assert_allclose(post[:4], pre[:4], atol=0)
    assert post[5] == 0.0
    assert post[4] == pre[4]

    # The base point's velocity is unchanged by the impact.
    def base_vel(s):
        _, _, L_, th, xd, zd, Ld, thd = s
        return np.array([xd + Ld * math.sin(th) + L_ * thd * math.cos(th),
                         zd + Ld * math.cos(th) - L_ * thd * math.sin(th)])

    np.testing.assert_allclose(base_vel(post), base_vel(pre), atol=1e-12)
    # After touchdown the plant is in stance on the ground.
    assert log.modes[-1] == WslipMode.STANCE


def test_touchdown_on_raised_step():
    step_x, step_h = -0.5, 0.12

    def terrain(x):
        return step_h if x > step_x else 0.0

    L, th0 = 0.7, 0.0
    s0 = np.array([0.0, 0.5, L, th0, 0.3, 0.5, 0.0, 0.0])
    log = simulate_wslip(s0, 2.0, mode=WslipMode.FLIGHT, flight_leg_length=(L, 0.0, 0.0),
                         terrain=terrain, stop_at_touchdown=True)
    c0, cd0 = _com(s0)
    t_ref = flight_time(P, c0[1], cd0[1], L, th0, step_h)
    assert log.touchdown[0] == pytest.approx(t_ref, abs=1e-6)
    assert log.touchdown[2] == pytest.approx(step_h + R, abs=1e-6)
    # Standing on the step afterwards.
    assert log.modes[-1] == WslipMode.STANCE
    assert log.states[-1, 1] == pytest.approx(step_h + R, abs=1e-6)


def test_stale_takeoff_command_is_ignored_after_landing():
    L = 0.7
    s0 = np.array([0.0, 0.3, L, 0.0, 0.0, 0.0, 0.0, 0.0])
    # The command (t = 0.01) lies before the landing: it must not relaunch.
    log = simulate_wslip(s0, 0.6, mode=WslipMode.FLIGHT, flight_leg_length=(L, 0.0, 0.0),
                         wslip_input=(0.0, 0.3), takeoff_time=0.01)
    assert np.isfinite(log.touchdown[0])
    after = log.times > log.touchdown[0] + 1e-9
    assert after.any()
    assert np.all(log.modes[after] == WslipMode.STANCE)


def test_ports_and_set_state():
    plant = WslipPlant(P)
    names = [plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())]
    assert names == ["state", "mode", "com", "ground_force", "applied_input", "takeoff_state",
                     "touchdown_state"]
    inputs = [plant.get_input_port(i).get_name() for i in range(plant.num_input_ports())]
    assert inputs == ["wslip_input", "flight_leg_length", "takeoff_time"]
    ctx = plant.CreateDefaultContext()
    plant.set_state(ctx, [0.2, 5.0, 0.7, 0.1, 0.3, 2.0, 0.0, 0.0], WslipMode.STANCE)
    s = plant.get_state_output_port().Eval(ctx)
    assert s[1] == pytest.approx(R) and s[5] == 0.0
    assert plant.get_mode_output_port().Eval(ctx)[0] == WslipMode.STANCE
    c = plant.get_com_output_port().Eval(ctx)
    assert c[1] == pytest.approx(R + A * 0.7 * math.cos(0.1))
    with pytest.raises(ValueError, match="8 numbers"):
        plant.set_state(ctx, [0.0] * 7)


def test_takeoff_that_drives_the_wheel_into_the_ground_stays_on_it():
    # A commanded take-off while the leg still pushes the wheel onto the ground
    # (N > 0) and no flight leg command (the leg stays force-driven): the
    # wheel cannot lift, so the plant lands at once and never goes below the
    # ground; the spent command does not relaunch it.
    s0 = state8(0.0, 0.7, 0.0, 0.0, 0.0, 0.0)
    log = simulate_wslip(s0, 0.2, wslip_input=(0.0, 0.2), takeoff_time=0.1)
    assert log.takeoff[0] == pytest.approx(0.1, abs=1e-7)
    assert log.touchdown[0] == pytest.approx(0.1, abs=1e-3)
    after = log.times > log.touchdown[0] + 1e-9
    assert after.any()
    np.testing.assert_allclose(log.states[after, 1], R, atol=1e-12)
    assert log.touchdown[1 + 1] < R  # the one step below the ground before landing
    assert log.modes[-1] == WslipMode.STANCE
    assert np.all(log.modes[log.times > log.touchdown[0] + 1e-9] == WslipMode.STANCE)
