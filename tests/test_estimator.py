"""The state estimator against closed forms and the plant's own standing pose.

References: the station's standing positions (the plant's kinematics), a
wheel rolling without slip (v = r w), the Mahony filter's steady state under
a constant gyro bias (pitch error b / k_p), a ballistic flight (v_z = -g t),
and the connection map of the jump's diagram (nothing but a sensor reads the
station's ground truth).
"""

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix

from wslip_drake import JumpConfig, make_jump_diagram
from wslip_drake.estimator import StateEstimator, StateEstimatorConfig
from wslip_drake.station import (
    ACTUATOR_NAMES,
    WHEEL_RADIUS,
    StationConfig,
    make_nezha_station,
    nezha_instance,
    standing_positions,
)

H = 0.002
#: The station's truth outputs (the plant's port names).
TRUTH_OUTPUTS = ("state", "body_poses", "body_spatial_velocities",
                 "body_spatial_accelerations", "contact_results", "query_object")


@pytest.fixture(scope="module")
def plant():
    return make_nezha_station().GetSubsystemByName("plant")


def _g(plant):
    return -plant.gravity_field().gravity_vector()[2]


def _standing_angles(plant):
    q0 = standing_positions(plant)
    instance = nezha_instance(plant)
    return np.array([q0[plant.GetJointByName(n, instance).position_start()]
                     for n in ACTUATOR_NAMES])


def _fifo(sample, k, n=2):
    """A FIFO of n samples of a reading held over tick k, with a 1e-12 dither
    (a live IMU never repeats a sample exactly), or the FIFO itself."""
    if len(sample) != 6:
        return np.asarray(sample)
    return np.tile(sample, n) + 1e-12 * ((k + np.arange(6 * n)) % 3)


def _run(estimator, ticks):
    """Feed (imu, angles, phase) per tick (one sample, held over the tick, or
    the FIFO itself); the estimated state of each tick."""
    context = estimator.CreateDefaultContext()
    out = []
    for k, (imu, angles, phase) in enumerate(ticks):
        context.SetTime(k * H)
        estimator.get_imu_input_port().FixValue(context, _fifo(imu, k))
        estimator.get_joint_angles_input_port().FixValue(context, _fifo(angles, 0))
        estimator.get_phase_index_input_port().FixValue(context, [phase])
        out.append(estimator.get_estimated_state_output_port().Eval(context).copy())
        context.SetDiscreteState(estimator.EvalUniquePeriodicDiscreteUpdate(context))
    return np.array(out)


def _pitch(x):
    return RollPitchYaw(Quaternion(x[:4] / np.linalg.norm(x[:4]))).pitch_angle()


def test_standing_still_is_the_stations_standing_pose(plant):
    estimator = StateEstimator(plant, StateEstimatorConfig(), StationConfig())
    imu = np.array([0.0, 0.0, _g(plant), 0.0, 0.0, 0.0])
    x = _run(estimator, [(imu, _standing_angles(plant), 0)] * 50)[-1]
    nq = plant.num_positions()
    np.testing.assert_allclose(x[:nq], standing_positions(plant), atol=1e-9)
    np.testing.assert_allclose(x[nq:], 0.0, atol=1e-9)


def test_rolling_wheels_give_the_base_velocity_and_travel(plant):
    speed = 1.0
    station = StationConfig(x=0.3)
    estimator = StateEstimator(plant, StateEstimatorConfig(), station)
    imu = np.array([0.0, 0.0, _g(plant), 0.0, 0.0, 0.0])
    angles = _standing_angles(plant)
    ticks = []
    for k in range(1000):
        # The encoders' FIFO at tick t_k: their samples at t_k - 2 ms and t_k - 1 ms.
        fifo = []
        for age in (2e-3, 1e-3):
            a = angles.copy()
            a[[2, 5]] += speed / WHEEL_RADIUS * (k * H - age)
            fifo.append(a)
        ticks.append((imu, np.concatenate(fifo), 0))
    xs = _run(estimator, ticks)
    nq = plant.num_positions()
    assert xs[0][4] == pytest.approx(0.3)
    # (The wheels start at full speed while the IMU feels no push: the estimate
    # takes the odometry at its capped pull, then follows it.)
    np.testing.assert_allclose(xs[-1][nq + 3:nq + 6], [speed, 0.0, 0.0], atol=2e-3)
    assert xs[-1][4] - xs[-501][4] == pytest.approx(speed * 500 * H, rel=2e-3)


def test_attitude_converges_to_the_accelerometers_up(plant):
    config = StateEstimatorConfig(attitude_gain=2.0, bias_gain=0.0)
    estimator = StateEstimator(plant, config, StationConfig())
    pitch = math.radians(5.0)
    f = RotationMatrix.MakeYRotation(pitch).matrix().T @ [0.0, 0.0, _g(plant)]
    imu = np.concatenate([f, np.zeros(3)])
    x = _run(estimator, [(imu, _standing_angles(plant), 0)] * 1500)
    # e^{-k_p t} of the initial 5 deg after 3 s.
    assert _pitch(x[-1]) == pytest.approx(pitch, abs=pitch * math.exp(-6.0) * 1.5 + 1e-6)


def test_a_gyro_bias_leaves_a_pitch_error_of_bias_over_gain(plant):
    kp = 2.0
    config = StateEstimatorConfig(attitude_gain=kp, bias_gain=0.0)
    estimator = StateEstimator(plant, config, StationConfig())
    bias = math.radians(0.5)
    imu = np.array([0.0, 0.0, _g(plant), 0.0, bias, 0.0])
    x = _run(estimator, [(imu, _standing_angles(plant), 0)] * 3000)
    assert _pitch(x[-1]) == pytest.approx(bias / kp, rel=0.02)
    # ... and the bias estimate removes it (k_i > 0).
    config = StateEstimatorConfig(attitude_gain=kp, bias_gain=2.0)
    x = _run(StateEstimator(plant, config, StationConfig()),
             [(imu, _standing_angles(plant), 0)] * 3000)
    assert abs(_pitch(x[-1])) < 0.05 * bias / kp


def test_flight_is_ballistic_with_the_imu(plant):
    estimator = StateEstimator(plant, StateEstimatorConfig(), StationConfig())
    g = _g(plant)
    angles = _standing_angles(plant)
    stand = np.array([0.0, 0.0, g, 0.0, 0.0, 0.0])
    fall = np.zeros(6)  # free fall: no specific force
    n = 100
    x = _run(estimator, [(stand, angles, 0)] + [(fall, angles, 2)] * n)
    nq = plant.num_positions()
    t = n * H
    assert x[-1][nq + 5] == pytest.approx(-g * t, abs=1e-9)
    # Explicit Euler: z_n = z_0 - g h^2 n (n + 1) / 2.
    assert x[-1][6] - x[0][6] == pytest.approx(-0.5 * g * H * H * n * (n + 1), abs=1e-9)


def _is_sensor(system) -> bool:
    names = type(system).__name__ + " " + system.get_name()
    return any(k.lower() in names.lower() for k in ("Accelerometer", "Gyroscope", "Encoder",
                                                     "Sensor"))


def _is_logger(system, consumers) -> bool:
    kind = type(system).__name__
    if kind.startswith("VectorLogSink"):
        return True
    # A logger's sample hold: it feeds loggers only.
    return kind.startswith("ZeroOrderHold") and all(
        type(c).__name__.startswith("VectorLogSink") for c in consumers.get(system, ()))


def test_only_sensors_read_the_ground_truth():
    config = JumpConfig()
    config.estimator.enabled = True
    config.perturbations.push_newtons = 20.0
    diagram = make_jump_diagram(config, log=True).diagram
    station = diagram.GetSubsystemByName("station")
    for name in TRUTH_OUTPUTS:
        assert station.HasOutputPort(name)
    consumers = {}
    for (to_system, _), (from_system, from_index) in diagram.connection_map().items():
        consumers.setdefault(from_system, []).append(to_system)
        consumers.setdefault((from_system, from_index), []).append(to_system)
    first = set()
    for name in TRUTH_OUTPUTS:
        first.update(consumers.get((station, station.GetOutputPort(name).get_index()), ()))
    assert first, "nothing reads the truth: the check would pass vacuously"
    for system in first:
        assert (_is_sensor(system) or _is_logger(system, consumers)
                or system.get_name().startswith("truth_")), system.get_name()
    # Nothing on the control side is reachable except through a sensor.
    seen, stack = set(), list(first)
    while stack:
        system = stack.pop()
        if system in seen or system is station or _is_sensor(system):
            continue
        seen.add(system)
        stack.extend(consumers.get(system, ()))
    for system in seen:
        assert (_is_logger(system, consumers) or system.get_name().startswith("truth_")), (
            f"{system.get_name()} reads the ground truth")
    for name in ("imu", "joint_encoders", "imu_accelerometer", "imu_gyroscope"):
        system = diagram.GetSubsystemByName(name)
        for i in range(system.num_output_ports()):
            assert not system.get_output_port(i).get_name().endswith("_state")


@pytest.mark.slow
def test_the_default_jump_lands_on_the_estimate():
    from wslip_drake import simulate_jump
    from wslip_drake.scenarios.jump_summary import summarize_jump

    config = JumpConfig()
    config.estimator.enabled = True
    log = simulate_jump(config)
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    assert summary["success"], summary["failure_reasons"]
    errors = summary["estimation"]
    # The same errors, recomputed from the logs: the truth's and the estimate's projections.
    tilt = np.degrees(log.estimated_twip[0] - log.twip[0])
    assert errors["all"]["tilt_deg"]["rms"] == pytest.approx(np.sqrt(np.mean(tilt ** 2)))
    assert set(errors) >= {"all", "BALANCE", "TAKEOFF_STANCE", "FLIGHT", "LANDING_STANCE"}
    assert errors["all"]["tilt_deg"]["rms"] < 0.5
    assert errors["all"]["forward_speed_m_s"]["rms"] < 0.1
    assert errors["BALANCE"]["com_height_m"]["max"] < 0.01


def test_a_fifo_that_does_not_fill_the_estimators_period_is_refused():
    from wslip_drake.config_loader import ConfigError, validate

    config = JumpConfig()
    config.sensors.imu.fifo = 3
    with pytest.raises(ConfigError, match=r"^sensors\.imu\.fifo: .* = 2; got 3$"):
        validate(config)


@pytest.mark.slow
def test_the_jump_app_writes_the_estimate_beside_the_truth(tmp_path):
    import json

    from conftest import run_app

    out = tmp_path / "run"
    result = run_app("jump", "--config-text", "estimator: {enabled: true}", "--out", out)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "estimation.png").stat().st_size > 10_000
    log = np.load(out / "log.npz")
    # The summary's errors, from the log's truth and estimate.
    for phase, rows in (("all", slice(None)), ("FLIGHT", log["phase"] == 2)):
        tilt = np.degrees(log["estimated_twip"][0] - log["twip"][0])[rows]
        height = (log["estimated_com"][2] - log["com"][2])[rows]
        errors = summary["estimation"][phase]
        assert errors["tilt_deg"]["rms"] == pytest.approx(np.sqrt(np.mean(tilt ** 2)))
        assert errors["com_height_m"]["max"] == pytest.approx(np.max(np.abs(height)))
    # The estimated plant state is laid out as the truth's q, v.
    assert log["estimated_state"].shape == (len(log["position_names"])
                                            + len(log["velocity_names"]), len(log["t"]))


def _jump_with(fault):
    from wslip_drake import simulate_jump
    from wslip_drake.scenarios.jump_summary import summarize_jump

    config = JumpConfig()
    config.estimator.enabled = True
    fault(config)
    log = simulate_jump(config)
    return summarize_jump(log, config, ACTUATOR_NAMES)


def _imu_fault(kind: str, at: float):
    def set_fault(config):
        config.sensors.imu.fault, config.sensors.imu.fault_time = kind, at
    return set_fault


def _encoder_jump(at: float):
    def set_jump(config):
        config.sensors.encoders.jump_size, config.sensors.encoders.jump_time = 0.5, at
    return set_jump


@pytest.mark.slow
@pytest.mark.parametrize("name, fault, at", [
    # In balance, settle_time (0.5 s) before the jump at 1.5 s.
    ("IMU_INVALID", _imu_fault("nan", 0.8), 0.8),
    ("IMU_FROZEN", _imu_fault("freeze", 0.8), 0.8),
    ("ENCODER_JUMP", _encoder_jump(0.8), 0.8),
    # A 4 g range: the lift-off's 12 g spike saturates it.
    ("ACCEL_SATURATED", lambda c: setattr(c.sensors.imu, "accel_range", 4.0), None),
])
def test_a_sensor_fault_is_recorded_and_the_jump_still_lands(name, fault, at):
    """Handled without a fall: the jump flies and lands, the robot stays up.
    (The balance check's speed band 2 s after the landing is the estimate's
    open limit, docs/design.md: not asserted here.)"""
    summary = _jump_with(fault)
    assert not summary["fell"], summary["failure_reasons"]
    assert summary["flight_time_s"] > 0.3 and math.isfinite(summary["touchdown_time_s"])
    (entry,) = [f for f in summary["faults"] if f["what"] == name]
    if at is not None:
        # Within a tick and its samples' age of the injection.
        assert at <= entry["time_s"] <= at + 0.01
    else:
        assert summary["jump_start_time_s"] < entry["time_s"] <= summary["touchdown_time_s"]
    assert [f["what"] for f in summary["faults"]] == [name]


@pytest.mark.slow
def test_a_jump_asked_for_while_the_estimate_settles_is_refused_and_it_balances_on():
    """A NaN IMU over [1.0, 1.05) s: the estimate is consistent again from
    1.55 s, so the jump asked for at 1.5 s is refused; no fall."""
    summary = _jump_with(_imu_fault("nan", 1.0))
    assert not summary["fell"]
    assert "1 jump request(s) refused" in summary["failure_reasons"]
    flight = summary["flight_time_s"]
    assert flight is None or not math.isfinite(flight)  # no jump


def _ready(estimator, context) -> bool:
    return bool(estimator.get_estimate_ready_output_port().Eval(context)[0])


def test_the_estimate_is_consistent_after_settle_time_of_valid_readings(plant):
    """estimate_ready: 0 until settle_time of ticks; a NaN IMU sample, a
    frozen FIFO or an encoder jump restarts the settling from that tick."""
    config = StateEstimatorConfig(settle_time=0.1)
    estimator = StateEstimator(plant, config, StationConfig())
    context = estimator.CreateDefaultContext()
    imu = np.array([0.0, 0.0, _g(plant), 0.0, 0.0, 0.0])
    angles = _standing_angles(plant)
    estimator.get_phase_index_input_port().FixValue(context, [0.0])
    ready = []
    for k in range(300):
        t = k * H
        context.SetTime(t)
        sample = imu.copy()
        if k == 100:
            sample[2] = math.nan
        reading = angles.copy()
        if k == 200:
            reading[1] += 0.5  # a jump, left out
        estimator.get_imu_input_port().FixValue(context, _fifo(sample, k))
        estimator.get_joint_angles_input_port().FixValue(context, _fifo(reading, 0))
        ready.append(_ready(estimator, context))
        context.SetDiscreteState(estimator.EvalUniquePeriodicDiscreteUpdate(context))
    # Ready from 0.1 s; the NaN sample at 0.2 s restarts it (ready again from
    # 0.3 s), the encoder jump at 0.4 s too (from 0.5 s). (Ticks at those
    # instants are left out: the comparisons there are of sums of floats.)
    edges = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    for k in range(300):
        t = k * H
        if np.abs(edges - t).min() < 1e-6:
            continue
        want = int(np.searchsorted(edges, t)) % 2 == 1
        assert ready[k] == want, (t, ready[k])
