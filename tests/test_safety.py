"""Runtime faults and fallbacks.

Unit tests with FixValue inputs: the stance planner system as the jump
builds it never publishes a failed plan, and it reports injected failures as
failures; the SafetyMonitor's
ranges; the controllers' guards and safe balance mode (the safe gain against
Drake's LQR; NaN inputs give finite torques within the limits); the
fallback reference against the plan it leaves. Then two full 3-D runs: a
planner failure injected mid take-off stance, and NaN tilt for 80 ms during
the balance before the jump; each must end standing with finite actuation.
(The switcher's transitions are in test_phase_switcher.py.)
"""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator

from wslip_drake.config_loader import load_config
from wslip_drake.control.actuation import ActuationMux
from wslip_drake.control.observers import SuperTwistingGains, SuperTwistingObserver
from wslip_drake.control.references import constant_reference
from wslip_drake.control.task_space import TaskSpaceController
from wslip_drake.control.tvlqr import TvlqrConfig, TvlqrWheelController
from wslip_drake.control.twip import twip_params_from_plant
from wslip_drake.projection import StateProjection
from wslip_drake.safety import EstimateFault, FaultConfig, SafetyMonitor
from wslip_drake.switching import Phase, PhaseSwitcherConfig, ReferenceSelector
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import PlanKind, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner
from wslip_drake.wslip.stance_planner_system import INJECTED, STATUS_NAMES, StancePlannerSystem
from wslip_drake.wslip.targets import takeoff_target

P = WslipParams()
REST = np.array([0.0, P.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
#: A state no take-off plan can start from within the limits (30 deg, falling).
BAD = np.array([0.0, P.wheel_radius, 0.6, math.radians(30), 0.0, 0.0, -2.0, math.radians(30)])
T_TO = 0.9


@pytest.fixture(scope="module")
def target():
    return takeoff_target(P, 1.0, 0.0, T_TO)


def _planner(target, state, **kwargs):
    system = StancePlannerSystem(P, **kwargs)
    context = system.CreateDefaultContext()
    system.get_wslip_state_input_port().FixValue(context, state)
    system.get_stance_target_input_port().FixValue(context, AbstractValue.Make(target))
    return system, context


def _status(system, context):
    return dict(zip(STATUS_NAMES, system.get_status_output_port().Eval(context), strict=True))


# ---------------------------------------------------------------------------
# Stance planner system.


def test_planner_publishes_no_failed_plan_before_a_first_success(target):
    assert not StancePlanner(P).plan(0.0, BAD, target).diagnostics.success  # (the premise)
    system, context = _planner(target, BAD, publish_failed_attempts=False)  # (the jump's)
    simulator = Simulator(system, context)
    simulator.Initialize()
    attempt = system.get_last_attempt(context)
    assert not attempt.success and not attempt.is_empty
    published = system.get_stance_plan_output_port().Eval(context)
    assert published.is_empty and not published.success  # a placeholder, not the attempt
    assert "no valid plan yet" in published.diagnostics.message
    np.testing.assert_array_equal(system.get_wslip_input_output_port().Eval(context), [0, 0])
    s = _status(system, context)
    assert s["consecutive_failures"] == 1 and math.isnan(s["last_success_time"])
    assert s["last_attempt_time"] == 0.0 and s["last_attempt_kind"] == 1.0
    # A reachable state: the next solve (0.04 s) succeeds and is published.
    system.get_wslip_state_input_port().FixValue(context, REST)
    simulator.AdvanceTo(0.045)
    published = system.get_stance_plan_output_port().Eval(context)
    assert published.success and published.t_start == pytest.approx(0.04)
    s = _status(system, context)
    assert s["consecutive_failures"] == 0 and s["last_success_time"] == pytest.approx(0.04)


def test_planner_publishes_failed_attempts_by_default(target):
    """(The template closed loop's best effort; see the planner's docstring.)"""
    system, context = _planner(target, BAD)
    Simulator(system, context).Initialize()
    assert system.get_stance_plan_output_port().Eval(context) is system.get_last_attempt(context)


def test_injected_failures_are_reported_as_failures_and_keep_the_last_plan(target):
    system, context = _planner(target, REST, fail_from=0.04, fail_until=0.1)
    simulator = Simulator(system, context)
    simulator.Initialize()
    good = system.get_plan(context)
    assert good.success and good.t_start == 0.0
    simulator.AdvanceTo(0.09)  # solves at 0.04 and 0.08: injected failures
    attempt = system.get_last_attempt(context)
    assert attempt.t_start == pytest.approx(0.08) and not attempt.success
    assert attempt.diagnostics.binding_limit == INJECTED
    assert attempt.diagnostics.message.startswith("injected failure")
    assert system.get_stance_plan_output_port().Eval(context) is good
    s = _status(system, context)
    assert s["consecutive_failures"] == 2 and s["last_attempt_injected"] == 1.0
    assert s["last_success_time"] == 0.0 and s["last_attempt_time"] == pytest.approx(0.08)
    simulator.AdvanceTo(0.13)  # 0.12: after the window, a real (successful) solve
    assert system.get_plan(context).t_start == pytest.approx(0.12)
    s = _status(system, context)
    assert s["consecutive_failures"] == 0 and s["last_attempt_injected"] == 0.0


def test_fault_config_window_and_errors():
    assert FaultConfig().planner_failure_window is None
    config = load_config(FaultConfig, text="planner_fail_from: 1.8")
    assert config.planner_failure_window == (1.8, math.inf)
    with pytest.raises(ValueError, match="planner_fail_until: must be after planner_fail_from"):
        load_config(FaultConfig, text="{planner_fail_from: 1.8, planner_fail_until: 1.0}")
    with pytest.raises(ValueError, match=r"max_tilt_deg: 100 is outside the allowed range"):
        load_config(FaultConfig, text="max_tilt_deg: 100")


# ---------------------------------------------------------------------------
# The estimate check.


@pytest.mark.parametrize("change, expected", [
    ({}, EstimateFault.NONE),
    ({"twip": (0, math.nan)}, EstimateFault.NOT_FINITE),
    ({"wslip": (7, math.inf)}, EstimateFault.NOT_FINITE),
    ({"twip": (0, math.radians(46.0))}, EstimateFault.STATE_OUT_OF_RANGE),
    ({"wslip": (3, math.radians(-46.0))}, EstimateFault.STATE_OUT_OF_RANGE),
    ({"twip": (1, 10.5)}, EstimateFault.STATE_OUT_OF_RANGE),
    ({"twip": (2, -6.5)}, EstimateFault.STATE_OUT_OF_RANGE),
    ({"D_w": (1, 151.0)}, EstimateFault.DISTURBANCE_OUT_OF_RANGE),
    ({"D_c": (0, -3001.0)}, EstimateFault.DISTURBANCE_OUT_OF_RANGE),
    ({"D_c": (2, math.nan)}, EstimateFault.NOT_FINITE),
])
def test_safety_monitor_ranges(change, expected):
    """The documented ranges (45 deg, 10 rad/s, 6 m/s, 150, 3000), just inside
    (the paper's jumps' largest values) and just outside."""
    values = dict(
        wslip=np.array([3.0, 0.2, 0.41, math.radians(44.0), 1.9, -2.5, 2.8, 9.9]),
        twip=np.array([math.radians(-44.0), -9.9, 5.9, 0.1]),
        D_w=np.array([1.5, -149.0, 9.2, 3.9]), D_c=np.array([66.0, -47.0, 2999.0, 0.0]))
    for key, (i, v) in change.items():
        values[key][i] = v
    monitor = SafetyMonitor()
    assert monitor.check(values["wslip"], values["twip"], values["D_w"],
                         values["D_c"]) == expected
    # The port gives the same bits (disturbances unconnected: not checked).
    context = monitor.CreateDefaultContext()
    monitor.get_wslip_state_input_port().FixValue(context, values["wslip"])
    monitor.get_twip_state_input_port().FixValue(context, values["twip"])
    port = monitor.get_estimate_fault_output_port().Eval(context)[0]
    assert port == float(monitor.check(values["wslip"], values["twip"]))


# ---------------------------------------------------------------------------
# The controllers' safe mode and guards.


@pytest.fixture(scope="module")
def standing_L(plant):
    """The standing leg length from the state projection (not the controllers' code)."""
    projection = StateProjection(plant)
    context = projection.CreateDefaultContext()
    projection.get_plant_state_input_port().FixValue(
        context, plant.GetPositionsAndVelocities(plant.CreateDefaultContext()))
    return float(projection.get_wslip_state_output_port().Eval(context)[2])


def test_tvlqr_safe_mode_uses_the_fixed_balance_lqr_and_holds_finite_measurements(
        plant, standing_L):
    controller = TvlqrWheelController(plant)
    config = TvlqrConfig()
    # Independent: Drake's LQR on the T-WIP at the standing pose, balancing at
    # the pendulum's balance point theta = -atan2(c_x, c_z), at rest.
    p = twip_params_from_plant(plant, standing_L)
    x_ref = np.array([-math.atan2(p.com_x, p.com_z), 0.0, 0.0, 0.0])
    A, B = controller.model.linearize(x_ref, standing_L, np.zeros(2))
    K, _ = LinearQuadraticRegulator(A, B, np.diag(config.q), np.diag(config.r))
    np.testing.assert_allclose(controller.safe_gain, K, rtol=1e-3, atol=1e-3)

    context = controller.CreateDefaultContext()
    # A plan the safe gain ignores (a fast, tilted one) would give other gains.
    controller.get_reference_input_port().FixValue(
        context, AbstractValue.Make(constant_reference(leg_length=standing_L)))
    controller.get_safe_mode_input_port().FixValue(context, [1.0])
    controller.get_wheel_disturbance_input_port().FixValue(context, [0.0, 50.0, -30.0, 0.0])
    x1 = np.array([0.02, -0.1, 0.3, 0.05])
    controller.get_twip_state_input_port().FixValue(context, x1)
    simulator = Simulator(controller, context)
    simulator.AdvanceTo(0.001)
    tau = controller.get_wheel_torque_output_port().Eval(context)
    expected = np.clip(-K @ (x1 - x_ref), -10.0, 10.0)  # D_w unused in safe mode
    np.testing.assert_allclose(tau, expected, rtol=1e-3, atol=1e-3)
    # NaN tilt and tilt rate: the last finite values are held.
    controller.get_twip_state_input_port().FixValue(context, [math.nan, math.inf, 0.3, 0.05])
    simulator.AdvanceTo(0.003)
    np.testing.assert_allclose(controller.get_wheel_torque_output_port().Eval(context),
                               expected, rtol=1e-3, atol=1e-3)


def test_tvlqr_nan_inputs_give_finite_torques_within_limits(plant, standing_L):
    controller = TvlqrWheelController(plant)
    for safe in (0.0, 1.0):
        context = controller.CreateDefaultContext()
        controller.get_reference_input_port().FixValue(
            context, AbstractValue.Make(constant_reference(leg_length=standing_L,
                                                           forward_speed=1.0)))
        controller.get_safe_mode_input_port().FixValue(context, [safe])
        controller.get_twip_state_input_port().FixValue(context, np.full(4, math.nan))
        controller.get_wheel_disturbance_input_port().FixValue(context, np.full(4, math.nan))
        Simulator(controller, context).AdvanceTo(0.011)
        for port in (controller.get_wheel_torque_output_port(),
                     controller.get_twip_error_output_port(),
                     controller.get_observer_model_rate_output_port()):
            assert np.all(np.isfinite(port.Eval(context)))
        assert np.all(np.abs(controller.get_wheel_torque_output_port().Eval(context)) <= 10.0)


def test_observer_reset_zeroes_the_estimate_and_nan_is_not_integrated():
    gains = SuperTwistingGains(k1=10.0, k2=100.0)
    observer = SuperTwistingObserver(4, gains)
    context = observer.CreateDefaultContext()
    observer.get_freeze_input_port().FixValue(context, [0.0])
    observer.get_measured_input_port().FixValue(context, np.zeros(4))
    observer.get_model_rate_input_port().FixValue(context, np.zeros(4))
    observer.get_reset_input_port().FixValue(context, [0.0])
    simulator = Simulator(observer, context)
    # A measurement drifting at 1/s with no modelled rate: D -> 1 (eq. dob).
    for k in range(1, 201):
        observer.get_measured_input_port().FixValue(context, np.full(4, 0.002 * k))
        simulator.AdvanceTo(0.002 * k + 0.001)
    D = observer.get_disturbance_output_port().Eval(context).copy()
    assert np.all(np.abs(D - 1.0) < 0.2)
    groups = range(context.num_discrete_state_groups())
    held = [context.get_discrete_state(i).get_value().copy() for i in groups]
    observer.get_measured_input_port().FixValue(context, np.full(4, math.nan))
    simulator.AdvanceTo(0.45)
    for i in groups:
        np.testing.assert_array_equal(context.get_discrete_state(i).get_value(), held[i])
    observer.get_reset_input_port().FixValue(context, [1.0])
    simulator.AdvanceTo(0.46)
    np.testing.assert_array_equal(observer.get_disturbance_output_port().Eval(context), 0.0)


def _task_space_context(plant, task, x, wslip, *, safe, D):
    context = task.CreateDefaultContext()
    task.get_plant_state_input_port().FixValue(context, x)
    task.get_wslip_state_input_port().FixValue(context, wslip)
    task.get_reference_input_port().FixValue(
        context, AbstractValue.Make(constant_reference(leg_length=0.6)))
    task.get_upper_body_disturbance_input_port().FixValue(context, D)
    task.get_safe_mode_input_port().FixValue(context, [safe])
    return context


def test_task_space_safe_mode_ignores_the_observer_and_holds_finite_inputs(plant):
    task = TaskSpaceController(plant)
    x = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
    projection = StateProjection(plant)
    pctx = projection.CreateDefaultContext()
    projection.get_plant_state_input_port().FixValue(pctx, x)
    wslip = projection.get_wslip_state_output_port().Eval(pctx).copy()
    D = np.array([40.0, -30.0, 10.0, 5.0])
    context = _task_space_context(plant, task, x, wslip, safe=1.0, D=D)
    assert np.all(task.CalcQp(context).disturbance == 0.0)  # D_c unused in safe mode
    unsafe = _task_space_context(plant, task, x, wslip, safe=0.0, D=D)
    assert np.any(task.CalcQp(unsafe).disturbance != 0.0)
    simulator = Simulator(task, context)
    simulator.AdvanceTo(0.001)
    tau = task.get_joint_torque_output_port().Eval(context).copy()
    # NaN in the sensed W-SLIP state (and in D_c): the held input, the same torques.
    bad = wslip.copy()
    bad[[2, 3, 6, 7]] = math.nan
    task.get_wslip_state_input_port().FixValue(context, bad)
    task.get_upper_body_disturbance_input_port().FixValue(context, np.full(4, math.nan))
    simulator.AdvanceTo(0.003)
    out = task.get_joint_torque_output_port().Eval(context)
    np.testing.assert_allclose(out, tau, rtol=1e-9, atol=1e-9)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 60.0 + 1e-9)
    for port in (task.get_wheel_torque_output_port(), task.get_observer_model_rate_output_port(),
                 task.get_wheel_speed_command_output_port()):
        assert np.all(np.isfinite(port.Eval(context)))


def test_actuation_mux_never_passes_nan():
    mux = ActuationMux()
    context = mux.CreateDefaultContext()
    mux.get_joint_torque_input_port().FixValue(context, [1.0, math.nan, 3.0, 4.0])
    mux.get_wheel_torque_input_port().FixValue(context, [math.inf, 2.0])
    u = mux.get_actuation_output_port().Eval(context)
    assert np.all(np.isfinite(u))
    assert sorted(u) == sorted([1.0, 0.0, 3.0, 4.0, 0.0, 2.0])


# ---------------------------------------------------------------------------
# The fallback reference.


def test_fallback_reference_leaves_the_plan_smoothly_and_stands_still(target):
    plan = StancePlanner(P).plan(0.0, REST, target)
    assert plan.success
    L_stand, duration = 0.7276, PhaseSwitcherConfig().fallback_duration
    approach = constant_reference(leg_length=L_stand, forward_speed=0.5, version=0)
    after = constant_reference(leg_length=L_stand, forward_speed=0.5, version=1)
    selector = ReferenceSelector(approach, after, standing_leg_length=L_stand,
                                 fallback_duration=duration)
    context = selector.CreateDefaultContext()
    t_fault = 0.42
    selector.get_phase_input_port().FixValue(context, AbstractValue.Make(Phase.BALANCE))
    selector.get_event_times_input_port().FixValue(context, [0.0, math.nan, math.nan])
    selector.get_stance_plan_input_port().FixValue(context, AbstractValue.Make(plan))
    selector.get_flight_plan_input_port().FixValue(context, AbstractValue.Make(None))
    selector.get_fallback_input_port().FixValue(context, [t_fault, int(Phase.TAKEOFF_STANCE)])
    reference = selector.get_reference_output_port().Eval(context)
    # At the fault: the plan's values and rates (independent: the plan's flat outputs).
    L, Ld, _, th, thd, _ = plan.flat_outputs(t_fault)
    start = reference.sample(t_fault)
    np.testing.assert_allclose([start.leg_length, start.leg_length_rate, start.tilt,
                                start.tilt_rate], [L, Ld, th, thd], atol=1e-9)
    xdot = float(np.interp(t_fault, plan.sample_times, plan.xdot_samples))
    assert start.forward_speed == pytest.approx(xdot, abs=1e-3)
    # From the end of the blend on: standing still at the standing leg length.
    for t in (t_fault + duration, t_fault + duration + 5.0):
        end = reference.sample(t)
        np.testing.assert_allclose(
            [end.leg_length, end.tilt, end.forward_speed, end.yaw_rate, end.wheel_torque,
             end.leg_length_rate], [L_stand, 0, 0, 0, 0, 0], atol=1e-12)
    # In between, within the two ends plus what the initial rate carries.
    times = np.linspace(t_fault, t_fault + duration, 101)
    Ls = np.array([reference.sample(t).leg_length for t in times])
    assert Ls.min() >= min(L, L_stand) - abs(Ld) * duration / 4 - 1e-9
    assert Ls.max() <= max(L, L_stand) + abs(Ld) * duration / 4 + 1e-9
    # Before any fallback the phase's own reference (after the jump: roll on).
    selector.get_fallback_input_port().FixValue(context, [math.nan, math.nan])
    assert selector.get_reference_output_port().Eval(context) is after


def test_landing_without_a_valid_plan_balances_at_the_standing_leg_length():
    L_stand = 0.7276
    after = constant_reference(leg_length=L_stand, forward_speed=0.5, version=1)
    selector = ReferenceSelector(after, after)
    context = selector.CreateDefaultContext()
    selector.get_phase_input_port().FixValue(context, AbstractValue.Make(Phase.LANDING_STANCE))
    selector.get_event_times_input_port().FixValue(context, [1.0, 2.0, 2.5])
    failed = StancePlanner(P).plan(0.0, BAD, StanceTarget(kind=PlanKind.LANDING, t_end=0.8,
                                                          L=P.L0, v=0.0))
    assert not failed.success
    for plan in (failed, StancePlanner(P).plan(0.0, REST, takeoff_target(P, 1.0, 0.0, T_TO))):
        selector.get_stance_plan_input_port().FixValue(context, AbstractValue.Make(plan))
        assert selector.get_reference_output_port().Eval(context) is after


# ---------------------------------------------------------------------------
# Full 3-D runs (about 5 s of wall time each).


def _run(text, max_time):
    from wslip_drake.config import JumpConfig
    from wslip_drake.scenarios.jump import simulate_jump
    from wslip_drake.scenarios.jump_summary import summarize_jump
    from wslip_drake.station import ACTUATOR_NAMES

    config = load_config(JumpConfig, text=text)
    log = simulate_jump(config, max_time=max_time)
    return config, log, summarize_jump(log, config, ACTUATOR_NAMES)


def _assert_standing(log, L_tol=0.01):
    assert np.all(np.isfinite(log.u))  # nothing NaN ever reached the actuation
    assert np.max(np.abs(np.degrees(log.twip[0]))) < 10.0  # no fall on the way
    assert abs(math.degrees(log.twip[0, -1])) < 5.0
    assert abs(log.twip[2, -1]) < 0.05  # standing still
    assert np.max(log.contacts[1]) == 0  # only the wheels touched the ground
    return log


def test_planner_failure_mid_takeoff_falls_back_to_a_standing_robot():
    # Injected 0.3 s after the jump start (1.5 s): the last success is the solve
    # at 1.76 s, so the fallback is the failed solve at 1.76 + grace, seen by
    # the switcher one tick (2 ms) later.
    config, log, summary = _run("faults: {planner_fail_from: 1.8}", 4.2)
    grace = config.switcher.planner_failure_grace
    assert [f["what"] for f in summary["faults"]] == ["PLANNER_FAILED"]
    t_fault = summary["faults"][0]["time_s"]
    assert 1.76 + grace - 1e-9 <= t_fault <= 1.76 + grace + 0.0021
    assert summary["fallback"]["time_s"] == t_fault
    assert summary["fallback"]["from_phase"] == "TAKEOFF_STANCE"
    assert [p["name"] for p in summary["phases"]] == ["BALANCE", "TAKEOFF_STANCE", "BALANCE"]
    assert summary["phases"][-1]["start_s"] == pytest.approx(t_fault, abs=0.0021)
    assert not summary["success"] and not summary["fell"]
    _assert_standing(log)
    # Back at the standing leg length: that of the start pose (ground truth).
    assert log.wslip[2, -1] == pytest.approx(log.wslip[2, 0], abs=0.01)


def test_nan_tilt_during_balance_latches_safe_mode_and_the_robot_stands():
    config, log, summary = _run(
        "perturbations: {sensor_fault_time: 1.0, sensor_fault_duration: 0.08}", 3.0)
    faults = summary["faults"]
    assert [f["what"] for f in faults] == ["ESTIMATE_INVALID"]
    assert faults[0]["time_s"] == pytest.approx(1.0, abs=0.0041)
    assert "NOT_FINITE" in faults[0]["detail"]
    assert summary["fallback"]["safe_mode"] and summary["fallback"]["from_phase"] == "BALANCE"
    assert [p["name"] for p in summary["phases"]] == ["BALANCE"]  # the jump never started
    _assert_standing(log)


def test_protective_stop_passes_the_command_then_damps_every_joint():
    """ProtectiveStop: the command while not stopped; once stopped -d qdot per
    actuated joint, clipped to the effort limits, by hand from the plant's
    joint rates."""
    from wslip_drake.control.protective import ProtectiveStop, ProtectiveStopConfig
    from wslip_drake.station import ACTUATOR_NAMES, make_nezha_station

    plant = make_nezha_station().GetSubsystemByName("plant")
    config = ProtectiveStopConfig(leg_damping=6.0, wheel_damping=0.5)
    stop = ProtectiveStop(plant, config)
    context = stop.CreateDefaultContext()
    x = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
    rng = np.random.default_rng(3)
    v = rng.uniform(-15.0, 15.0, plant.num_velocities())
    x[plant.num_positions():] = v
    command = rng.uniform(-5, 5, len(ACTUATOR_NAMES))
    stop.get_actuation_input_port().FixValue(context, command)
    stop.get_plant_state_input_port().FixValue(context, x)
    stop.get_protective_stop_input_port().FixValue(context, [0.0])
    np.testing.assert_array_equal(stop.get_actuation_output_port().Eval(context), command)
    stop.get_protective_stop_input_port().FixValue(context, [1.0])
    out = stop.get_actuation_output_port().Eval(context)
    for k, name in enumerate(ACTUATOR_NAMES):
        joint = plant.GetJointByName(name)
        rate = v[joint.velocity_start()]
        d, limit = (0.5, 10.0) if "wheel" in name else (6.0, 60.0)
        assert out[k] == pytest.approx(np.clip(-d * rate, -limit, limit), abs=1e-12)
