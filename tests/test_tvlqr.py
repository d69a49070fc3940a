"""TV-LQR wheel controller against independent references.

References: Drake's LinearQuadraticRegulator (infinite horizon), scipy's
solve_ivp on the Riccati ODE (finite horizon), eq. (wheelcontrol) evaluated by
hand on FixValue inputs, and the 3-D contact station in closed loop.
"""

import math

import numpy as np
import pytest
from conftest import LegPdAndWheels
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, LogVectorOutput
from scipy.integrate import solve_ivp

from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.control.gain_schedule import plan_is_constant
from wslip_drake.control.references import (
    ControlMode,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.control.tvlqr import TvlqrConfig, TvlqrWheelController
from wslip_drake.control.twip import twip_params_from_plant
from wslip_drake.projection import StateProjection
from wslip_drake.station import (
    make_nezha_station,
)

L_NODE = 0.70  # a node of the T-WIP table: the model there is exact
STANDING_L = 0.7276


@pytest.fixture(scope="module")
def controller(plant):
    return TvlqrWheelController(plant)


def _weights(config):
    return np.diag(config.q), np.diag(config.r)


def test_constant_reference_gives_the_infinite_horizon_lqr(plant, controller):
    config = TvlqrConfig()
    Q, R = _weights(config)
    for ref in (constant_reference(leg_length=STANDING_L),
                constant_reference(leg_length=0.6, forward_speed=1.0, yaw_rate=0.5),
                constant_reference(leg_length=0.85, tilt=0.05, wheel_torque=2.0)):
        assert plan_is_constant(ref)
        schedule = controller.compute_schedule(ref, 0.3)
        assert schedule.constant and len(schedule.times) == 1 and not schedule.truncated
        x_ref, L, tau = controller.reference_state(ref.sample(0.3))
        A, B = controller.model.linearize(x_ref, L, tau)
        K_drake, _ = LinearQuadraticRegulator(A, B, Q, R)
        np.testing.assert_allclose(schedule.K[0], K_drake, rtol=1e-6, atol=1e-8)
        assert np.max(np.linalg.eigvals(A - B @ K_drake).real) < -0.5
        K, *_ = schedule.at(5.0)  # held for all times
        np.testing.assert_allclose(K, K_drake, rtol=1e-6, atol=1e-8)


def _jump_like_plan(version=0, t0=0.0):
    """A stance-like plan: crouch, lean, accelerate, extend (1 s)."""
    times = t0 + np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    return reference_from_samples(
        times, leg_length=[0.72, 0.60, 0.55, 0.70, 0.79], tilt=[0.0, 0.05, 0.1, 0.08, 0.05],
        forward_speed=[0.0, 0.2, 0.6, 1.0, 1.2], yaw_rate=[0.0, 0.0, 0.2, 0.2, 0.0],
        wheel_torque=[0.0, 2.0, 3.0, 1.0, 0.0], version=version)


def test_finite_horizon_riccati_matches_solve_ivp(controller):
    config = TvlqrConfig()
    Q, R = _weights(config)
    ref = _jump_like_plan()
    assert not plan_is_constant(ref)
    t0 = 0.1
    schedule = controller.compute_schedule(ref, t0)
    assert schedule.times[0] == t0 and schedule.times[-1] == pytest.approx(ref.t_end)
    assert not schedule.truncated

    def AB(t):
        return controller.model.linearize(*controller.reference_state(ref.sample(t)))

    A_f, B_f = AB(ref.t_end)
    K_f, S_f = LinearQuadraticRegulator(A_f, B_f, Q, R)
    R_inv = np.linalg.inv(R)

    def riccati(t, s):
        S = s.reshape(4, 4)
        A, B = AB(t)
        return -(A.T @ S + S @ A - S @ B @ R_inv @ B.T @ S + Q).ravel()

    # Grid nodes (5 ms apart from t0): the RK4 solution itself; midway between
    # nodes: plus the linear interpolation of K.
    checks = {t0: 1e-5, 0.3: 1e-5, 0.55: 1e-5, 0.8: 1e-5, 0.3025: 1e-4, 0.9725: 1e-4}
    sol = solve_ivp(riccati, (ref.t_end, t0), S_f.ravel(), method="DOP853", rtol=1e-11,
                    atol=1e-11, t_eval=sorted(checks, reverse=True))
    assert sol.success
    for t, s in zip(sol.t, sol.y.T, strict=True):
        K_ref = R_inv @ AB(t)[1].T @ s.reshape(4, 4)
        K, *_ = schedule.at(t)
        tol = checks[min(checks, key=lambda c, t=t: abs(c - t))]
        np.testing.assert_allclose(K, K_ref, rtol=0, atol=tol * np.max(np.abs(K_ref)))
    # At the end the schedule blends into the held reference's LQR gain.
    np.testing.assert_allclose(schedule.at(ref.t_end + 1.0)[0], K_f, rtol=1e-6, atol=1e-8)
    # The plan really is time-varying: the gains move by more than the tolerance.
    assert np.max(np.abs(schedule.K[0] - K_f)) > 0.05 * np.max(np.abs(K_f))


def test_long_plans_use_a_receding_horizon(controller):
    ref = reference_from_samples([0.0, 2.0, 5.0], leg_length=[0.72, 0.6, 0.72],
                                 forward_speed=[0.0, 0.5, 0.0])
    schedule = controller.compute_schedule(ref, 0.0)
    assert schedule.truncated
    assert schedule.times[-1] == pytest.approx(TvlqrConfig().horizon)


def _fixed_context(controller, x, ref, D=None):
    context = controller.CreateDefaultContext()
    controller.get_twip_state_input_port().FixValue(context, np.asarray(x, dtype=float))
    controller.get_reference_input_port().FixValue(context, AbstractValue.Make(ref))
    if D is not None:
        controller.get_wheel_disturbance_input_port().FixValue(context, np.asarray(D, float))
    return context


def _outputs(controller, context):
    return [controller.GetOutputPort(name).Eval(context).copy()
            for name in ("wheel_torque", "twip_error", "observer_model_rate")]


@pytest.fixture(scope="module")
def paper_controller(plant):
    """The paper's law exactly: no steady-lean compensation of unmatched D_w."""
    return TvlqrWheelController(plant, TvlqrConfig(compensate_unmatched=False))


def test_output_is_eq_wheelcontrol_by_hand(plant, paper_controller):
    controller = paper_controller
    tau_star = 1.5
    ref = constant_reference(leg_length=L_NODE, forward_speed=0.5, yaw_rate=0.2,
                             tilt=0.02, wheel_torque=tau_star)
    x = np.array([0.03, -0.1, 0.4, 0.25])
    D = np.array([0.01, 0.3, -0.2, 0.5])
    context = _fixed_context(controller, x, ref, D)
    simulator = Simulator(controller, context)
    simulator.Initialize()
    tau, e, rate = _outputs(controller, context)

    # By hand: the tilt reference is shifted by the pendulum CoM's lean.
    p = twip_params_from_plant(plant, L_NODE)
    x_ref = np.array([0.02 - math.atan2(p.com_x, p.com_z), 0.0, 0.5, 0.2])
    e_ref = x - x_ref
    tau_ff = np.full(2, tau_star / 2)
    from wslip_drake.control.twip import twip_linearization

    A, B = twip_linearization(p, x_ref, tau_ff)
    Q, R = _weights(TvlqrConfig())
    K, _ = LinearQuadraticRegulator(A, B, Q, R)
    dtau = -K @ e_ref - np.linalg.pinv(B) @ D
    np.testing.assert_allclose(e, e_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tau, tau_ff + dtau, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(rate, A @ e_ref + B @ dtau, rtol=1e-6, atol=1e-8)
    assert np.all(np.abs(tau) < 10.0)

    # Unconnected disturbance = zero.
    context = _fixed_context(controller, x, ref)
    Simulator(controller, context).Initialize()
    np.testing.assert_allclose(_outputs(controller, context)[0], tau_ff - K @ e_ref,
                               rtol=1e-6, atol=1e-8)


def test_unmatched_compensation_reaches_a_steady_state(plant, controller):
    """With the extension, e_c = (lean, 0, 0, 0) and the commanded torque make
    eq. (twip) stationary under a disturbance outside range(B_c) (a small one,
    inside the lean bound), and a matched D_w gets the paper's -B_c^+ D_w."""
    from wslip_drake.control.twip import twip_linearization

    ref = constant_reference(leg_length=L_NODE, forward_speed=0.5)
    p = twip_params_from_plant(plant, L_NODE)
    x_ref = np.array([-math.atan2(p.com_x, p.com_z), 0.0, 0.5, 0.0])
    A, B = twip_linearization(p, x_ref, np.zeros(2))
    D = 0.05 * A[:, 0]  # a gravity moment on the pendulum alone: unmatched
    assert np.linalg.norm(D - B @ np.linalg.pinv(B) @ D) > 1e-3
    # The steady state the controller aims at: A dx + B du + D = 0.
    lean = float(np.linalg.lstsq(np.column_stack([A[:, 0], B]), -D, rcond=None)[0][0])
    x_ss = x_ref + np.array([lean, 0.0, 0.0, 0.0])
    context = _fixed_context(controller, x_ss, ref, D)
    Simulator(controller, context).Initialize()
    tau, e, _ = _outputs(controller, context)
    np.testing.assert_allclose(A @ e + B @ tau + D, 0.0, atol=1e-9)
    # Matched: the paper's law, with no lean.
    D_matched = B @ np.array([0.3, -0.1])
    x = x_ref + np.array([0.01, 0.0, 0.02, 0.0])
    paper = TvlqrWheelController(plant, TvlqrConfig(compensate_unmatched=False))
    outs = []
    for c in (controller, paper):
        ctx = _fixed_context(c, x, ref, D_matched)
        Simulator(c, ctx).Initialize()
        outs.append(_outputs(c, ctx)[0])
    np.testing.assert_allclose(outs[0], outs[1], atol=1e-9)


def test_saturates_each_wheel_and_models_the_applied_torque(controller):
    ref = constant_reference(leg_length=L_NODE, wheel_torque=4.0)
    x = np.array([-0.5, -2.0, 0.0, 3.0])  # big backward lean, turning hard
    context = _fixed_context(controller, x, ref)
    Simulator(controller, context).Initialize()
    tau, e, rate = _outputs(controller, context)
    unsaturated = 2.0 - controller.gain_schedule(context).K[0] @ e
    assert np.max(np.abs(unsaturated)) > 10.0
    np.testing.assert_allclose(tau, np.clip(unsaturated, -10.0, 10.0))
    _, A, B, _ = controller.gain_schedule(context).at(0.0)
    # (atol: the yaw row is the difference of two equal terms, zero to rounding)
    np.testing.assert_allclose(rate, A @ e + B @ (tau - 2.0), atol=1e-12)


@pytest.mark.parametrize("slip", [(0.0, 0.0), (0.2, -0.2), (0.6, -0.6), (-0.04, 1.0)])
def test_traction_control_bounds_the_slipping_side(plant, slip):
    """With slip_gain k and tolerance s0 a wheel slipping forward (s > s0) may
    apply at most limit - k (s - s0) (down to zero), one slipping backward
    at least -limit + k (|s| - s0) (up to zero); the other side keeps its
    limit. By hand from the unlimited law's torques (a big lean each way:
    both saturate)."""
    k, s0 = 20.0, 0.05
    controller = TvlqrWheelController(plant, TvlqrConfig(slip_gain=k, slip_tolerance=s0))
    ref = constant_reference(leg_length=L_NODE)
    for lean in (0.5, -0.5):  # leaning forward: positive torques; backward: negative
        context = _fixed_context(controller, [lean, 0.0, 0.0, 0.0], ref)
        controller.get_wheel_slip_input_port().FixValue(context, np.asarray(slip, float))
        Simulator(controller, context).Initialize()
        tau, e, rate = _outputs(controller, context)
        unlimited = -controller.gain_schedule(context).K[0] @ e
        assert np.all(np.sign(unlimited) == np.sign(lean)) and np.all(np.abs(unlimited) > 10)
        for i, s in enumerate(slip):
            hi = max(10.0 - k * (s - s0), 0.0) if s > s0 else 10.0
            lo = min(-10.0 + k * (-s - s0), 0.0) if s < -s0 else -10.0
            assert tau[i] == pytest.approx(min(max(unlimited[i], lo), hi), abs=1e-12)
        _, A, B, _ = controller.gain_schedule(context).at(0.0)
        np.testing.assert_allclose(rate, A @ e + B @ tau, atol=1e-12)


def test_flight_has_no_wheel_feedback(controller):
    ref = constant_reference(leg_length=L_NODE, wheel_torque=1.0, mode=ControlMode.FLIGHT)
    context = _fixed_context(controller, [0.2, 1.0, 0.5, 0.3], ref, D=[1.0, 1.0, 1.0, 1.0])
    Simulator(controller, context).Initialize()
    np.testing.assert_allclose(_outputs(controller, context)[0], [0.5, 0.5])


def test_outputs_update_at_500_hz_and_hold_between(controller):
    ref = constant_reference(leg_length=L_NODE)
    context = _fixed_context(controller, [0.01, 0.0, 0.0, 0.0], ref)
    simulator = Simulator(controller, context)
    simulator.AdvanceTo(0.001)  # initialisation and the t = 0 tick
    before = _outputs(controller, context)[0]
    controller.get_twip_state_input_port().FixValue(context, [0.05, 0.0, 0.0, 0.0])
    simulator.AdvanceTo(0.0019)
    np.testing.assert_array_equal(_outputs(controller, context)[0], before)
    simulator.AdvanceTo(0.0021)  # the t = 2 ms tick
    assert np.max(np.abs(_outputs(controller, context)[0] - before)) > 0.1


def test_gains_recompute_on_version_change_only(controller):
    ref = _jump_like_plan(version=3)
    context = _fixed_context(controller, np.zeros(4), ref)
    simulator = Simulator(controller, context)
    simulator.AdvanceTo(0.2)  # initialisation + five 25 Hz ticks
    schedule = controller.gain_schedule(context)
    assert (schedule.version, schedule.count) == (3, 1)
    # A new plan object with the same version: not recomputed (version is the key).
    controller.get_reference_input_port().FixValue(
        context, AbstractValue.Make(_jump_like_plan(version=3)))
    simulator.AdvanceTo(0.3)
    assert controller.gain_schedule(context).count == 1
    # A new version: recomputed at the next gain tick (t = 0.322 s), from then on.
    controller.get_reference_input_port().FixValue(
        context, AbstractValue.Make(_jump_like_plan(version=4, t0=0.3)))
    simulator.AdvanceTo(0.321)
    assert controller.gain_schedule(context).version == 3
    simulator.AdvanceTo(0.323)
    schedule = controller.gain_schedule(context)
    assert (schedule.version, schedule.count) == (4, 2)
    assert schedule.times[0] == pytest.approx(0.322)
    simulator.AdvanceTo(0.6)
    assert controller.gain_schedule(context).count == 2


def test_config_yaml_and_validation():
    config = load_config(TvlqrConfig, text="q: [10.0, 1.0, 5.0, 1.0]\nperiod: 0.004\n"
                                           "twip: {leg_length_step: 0.02}\n")
    assert config.q == [10.0, 1.0, 5.0, 1.0] and config.period == 0.004
    assert config.twip.leg_length_step == 0.02
    with pytest.raises(ConfigError, match="q"):
        load_config(TvlqrConfig, text="q: [10.0, 1.0, 0.0, 1.0]\n")
    with pytest.raises(ConfigError, match="r"):
        load_config(TvlqrConfig, text="r: [1.0]\n")


# ---------------------------------------------------------------------------
# Closed loop in the 3-D contact station.


def _closed_loop(ref, duration):
    builder = DiagramBuilder()
    station = builder.AddSystem(make_nezha_station())
    plant = station.GetSubsystemByName("plant")
    projection = builder.AddSystem(StateProjection(plant))
    controller = builder.AddSystem(TvlqrWheelController(plant))
    legs = builder.AddSystem(LegPdAndWheels(plant))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(ref)))
    builder.Connect(station.GetOutputPort("state"), projection.get_plant_state_input_port())
    builder.Connect(station.GetOutputPort("state"), legs.GetInputPort("plant_state"))
    builder.Connect(projection.get_twip_state_output_port(),
                    controller.get_twip_state_input_port())
    builder.Connect(source.get_output_port(), controller.get_reference_input_port())
    builder.Connect(controller.get_wheel_torque_output_port(), legs.GetInputPort("wheel_torque"))
    builder.Connect(legs.get_output_port(), station.GetInputPort("actuation"))
    log = LogVectorOutput(projection.get_twip_state_output_port(), builder, 0.01)
    torque_log = LogVectorOutput(controller.get_wheel_torque_output_port(), builder, 0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    data = log.FindLog(context)
    return data.sample_times(), data.data(), torque_log.FindLog(context).data()


def test_closed_loop_balances_in_the_station():
    t, x, tau = _closed_loop(constant_reference(leg_length=STANDING_L), 3.0)
    assert np.max(np.abs(x[0])) < math.radians(2.0)  # measured: 0.6 deg
    late = t > 2.0
    assert np.max(np.abs(x[2, late])) < 0.01  # no drift (measured 1 mm/s)
    assert np.max(np.abs(x[3])) < 1e-6
    assert np.max(np.abs(tau)) < 10.0


def test_closed_loop_drives_at_one_meter_per_second():
    """A speed ramp plan (time-varying gains), then held at 1 m/s."""
    ref = reference_from_samples([0.0, 0.3, 1.3, 1.8], leg_length=[STANDING_L] * 4,
                                 forward_speed=[0.0, 0.0, 1.0, 1.0])
    t, x, tau = _closed_loop(ref, 4.0)
    late = t > 3.0
    assert np.max(np.abs(x[2, late] - 1.0)) < 0.05  # measured: 0.4 %
    assert np.max(np.abs(x[0])) < math.radians(10.0)  # measured: 5.5 deg while accelerating
    assert np.max(np.abs(tau)) <= 10.0


def test_model_rate_uses_the_applied_torques_when_given(plant, controller):
    """With ``applied_actuation`` connected the observer's model rate is
    A_c e_c + B_c (tau_applied - tau*), by hand; the torque output is unchanged."""
    from wslip_drake.station import ACTUATOR_NAMES

    ref = constant_reference(leg_length=L_NODE, wheel_torque=2.0)
    x = [0.05, 0.1, 0.2, 0.0]
    context = _fixed_context(controller, x, ref)
    Simulator(controller, context).Initialize()
    tau_cmd, e, _ = _outputs(controller, context)
    applied = np.zeros(len(ACTUATOR_NAMES))
    applied[ACTUATOR_NAMES.index("left_wheel")] = -3.0
    applied[ACTUATOR_NAMES.index("right_wheel")] = 4.0
    controller.get_applied_actuation_input_port().FixValue(context, applied)
    Simulator(controller, context).Initialize()
    tau, e2, rate = _outputs(controller, context)
    np.testing.assert_allclose(tau, tau_cmd)
    _, A, B, _ = controller.gain_schedule(context).at(0.0)
    np.testing.assert_allclose(rate, A @ e2 + B @ (np.array([-3.0, 4.0]) - 1.0), atol=1e-12)
