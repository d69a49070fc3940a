"""The IMU and encoder models against closed forms and the plant's own state."""

import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from wslip_drake.sensors import (
    STANDARD_GRAVITY,
    EncoderConfig,
    ImuConfig,
    ImuSensor,
    JointEncoders,
    SensorsConfig,
    add_sensor_devices,
)
from wslip_drake.station import ACTUATOR_NAMES, make_nezha_station, nezha_instance


@pytest.fixture(scope="module")
def plant():
    return make_nezha_station().GetSubsystemByName("plant")


def _sample(system, context):
    """One periodic update, stored; the newest sample of the FIFO after it
    (six channels per sample: the six joints, or force and rate)."""
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))
    return system.get_output_port().Eval(context)[-6:]


def test_encoders_quantise_each_joint_to_its_count(plant):
    encoders = JointEncoders(plant, EncoderConfig(bits=14, fifo=2))
    context = encoders.CreateDefaultContext()
    rng = np.random.default_rng(3)
    instance = nezha_instance(plant)
    plant_context = plant.CreateDefaultContext()
    angles = rng.uniform(-3.0, 3.0, len(ACTUATOR_NAMES))
    angles[2] = 40.0  # a wheel many turns on
    for name, angle in zip(ACTUATOR_NAMES, angles, strict=True):
        plant.GetJointByName(name, instance).set_angle(plant_context, angle)
    encoders.get_plant_state_input_port().FixValue(
        context, plant.GetPositionsAndVelocities(plant_context, instance))
    step = 2.0 * math.pi / 2**14
    out = _sample(encoders, context)
    np.testing.assert_allclose(out, np.floor(angles / step) * step, atol=1e-12)
    assert np.all((angles - out >= 0.0) & (angles - out < step))
    # The FIFO: the sample before it is the older slot (here the default zeros).
    fifo = encoders.get_joint_angles_output_port().Eval(context)
    np.testing.assert_array_equal(fifo[:6], 0.0)


def test_imu_adds_its_biases_and_clips_to_its_range():
    config = ImuConfig(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=0.0,
                       accel_bias_walk=0.0, gyro_bias=[0.5, -0.2, 0.1],
                       accel_bias=[0.05, 0.0, -0.03], accel_range=2.0)
    imu = ImuSensor(config)
    context = imu.CreateDefaultContext()
    force = np.array([1.0, -2.0, 30.0])  # z beyond 2 g
    rate = np.array([0.1, 0.2, -0.3])
    imu.get_specific_force_input_port().FixValue(context, force)
    imu.get_angular_rate_input_port().FixValue(context, rate)
    out = _sample(imu, context)
    expected_force = force + [0.05, 0.0, -0.03]
    expected_force[2] = 2.0 * STANDARD_GRAVITY
    np.testing.assert_allclose(out[:3], expected_force, atol=1e-12)
    np.testing.assert_allclose(out[3:], rate + np.radians([0.5, -0.2, 0.1]), atol=1e-12)


def test_imu_white_noise_has_the_datasheet_sigma_per_sample():
    config = ImuConfig(gyro_bias_walk=0.0, accel_bias_walk=0.0)
    imu = ImuSensor(config, seed=11)
    context = imu.CreateDefaultContext()
    imu.get_specific_force_input_port().FixValue(context, np.zeros(3))
    imu.get_angular_rate_input_port().FixValue(context, np.zeros(3))
    samples = np.array([_sample(imu, context).copy() for _ in range(6000)])
    # sigma = density / sqrt(dt) at 1 kHz.
    gyro_sigma = math.radians(0.014) * math.sqrt(1000.0)
    accel_sigma = 175e-6 * STANDARD_GRAVITY * math.sqrt(1000.0)
    np.testing.assert_allclose(samples[:, 3:].std(axis=0), gyro_sigma, rtol=0.05)
    np.testing.assert_allclose(samples[:, :3].std(axis=0), accel_sigma, rtol=0.05)
    # Independent draws: no correlation between successive samples.
    x = samples[:, 3]
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 0.05
    # Replayable: the same seed gives the same samples.
    again = ImuSensor(config, seed=11)
    c2 = again.CreateDefaultContext()
    again.get_specific_force_input_port().FixValue(c2, np.zeros(3))
    again.get_angular_rate_input_port().FixValue(c2, np.zeros(3))
    np.testing.assert_array_equal(_sample(again, c2), samples[0])


def test_imu_on_the_station_reads_the_torso_rate_in_its_own_frame():
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_nezha_station())
    config = SensorsConfig(imu=ImuConfig(gyro_noise_density=0.0, accel_noise_density=0.0,
                                         gyro_bias_walk=0.0, accel_bias_walk=0.0))
    ports = add_sensor_devices(builder, station, config)
    builder.ExportOutput(ports.imu, "imu")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyMutableContextFromRoot(context)
    torso = plant.GetBodyByName("torso")
    rpy = RollPitchYaw(0.1, -0.2, 0.7)
    pose = plant.GetFreeBodyPose(plant_context, torso)
    pose.set_rotation(rpy.ToRotationMatrix())
    plant.SetFreeBodyPose(plant_context, torso, pose)
    w_W = np.array([0.3, -0.5, 0.9])
    v = plant.GetVelocities(plant_context)
    v[:3] = w_W
    plant.SetVelocities(plant_context, v)
    imu = diagram.GetSubsystemByName("imu")
    imu_context = imu.GetMyMutableContextFromRoot(context)
    imu_context.SetDiscreteState(imu.EvalUniquePeriodicDiscreteUpdate(imu_context))
    out = diagram.GetOutputPort("imu").Eval(context)
    np.testing.assert_allclose(out[-3:], rpy.ToRotationMatrix().matrix().T @ w_W, atol=1e-12)
