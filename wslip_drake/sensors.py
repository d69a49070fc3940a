"""The devices Nezha carries: an IMU on the torso and encoders on its joints.

Only these reach the estimator (:mod:`wslip_drake.estimator`); the station's
ground truth (``state``, ``body_poses``, ...) feeds nothing else on the
control side.

- IMU: Drake's ``Accelerometer`` ("imu_accelerometer") and ``Gyroscope``
  ("imu_gyroscope") at :data:`IMU_POSE` on the torso give the ideal specific
  force and angular rate; :class:`ImuSensor` ("imu") samples them at 1 kHz
  and adds a datasheet's white noise, a constant bias, a bias random walk
  and the range's saturation. Defaults: Bosch BMI088 (datasheet BST-BMI088-
  DS001: gyroscope 0.014 deg/s/sqrt(Hz), accelerometer 175 ug/sqrt(Hz),
  ranges +-2000 deg/s and +-24 g).
- Encoders: :class:`JointEncoders` ("joint_encoders") samples the six joint
  angles (actuator order) at 1 kHz, quantised to ``bits`` per revolution
  (a multi-turn count on the wheels). Rates are the estimator's, derived
  from these angles.
- Drives: "drive_torque_sensor" samples the torque each joint's drive
  applies (its current sense) with the encoders, for the observers; each
  sample is the torque of the step before it.
- Injected faults (for tests): a NaN or frozen IMU over a window, an
  encoder jump.

Noise: a white-noise density N [unit/sqrt(Hz)] sampled every dt is a
Gaussian of sigma N / sqrt(dt) per sample (the discrete-time convention of
Kalibr's IMU noise model); a bias random walk of density W [unit/sqrt(s)]
steps by a Gaussian of sigma W sqrt(dt). The draws are a pure function of
(seed, sample index), numpy.random.default_rng([seed, block]) per block of
:data:`NOISE_BLOCK` samples, so a context can be cloned or replayed.

No ``from __future__ import annotations``: pydrake's ``yaml_load_typed``
reads the config dataclasses' field types.
"""

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.sensors import Accelerometer, Gyroscope

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.station import ACTUATOR_NAMES, BASE_BODY, nezha_instance

#: The IMU's pose in the torso frame: at its origin, axes along the torso's.
IMU_POSE = RigidTransform()
#: Standard gravity [m/s^2] (the accelerometer's g).
STANDARD_GRAVITY = 9.80665
#: Samples per noise block (one default_rng per block).
NOISE_BLOCK = 1024
#: The sampling devices' system names (:func:`add_sensor_devices`).
SENSOR_DEVICES = ("imu", "joint_encoders")


@dataclass
class ImuConfig:
    """The torso IMU (defaults: Bosch BMI088)."""

    # Sample period [s] (1 kHz).
    period: float = bounded(0.001, 0.0, 0.01, lo_open=True)
    # Gyroscope white-noise density [deg/s/sqrt(Hz)] (BMI088: 0.014).
    gyro_noise_density: float = bounded(0.014, 0.0, 1.0)
    # Gyroscope constant bias, per torso axis (x, y, z) [deg/s].
    gyro_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Gyroscope bias random walk [deg/s/sqrt(s)] (a choice: the datasheet gives none).
    gyro_bias_walk: float = bounded(0.001, 0.0, 1.0)
    # Gyroscope range [deg/s]: readings saturate there (BMI088: +-2000).
    gyro_range: float = bounded(2000.0, 125.0, 4000.0)
    # Accelerometer white-noise density [ug/sqrt(Hz)] (BMI088: 175).
    accel_noise_density: float = bounded(175.0, 0.0, 10000.0)
    # Accelerometer constant bias, per torso axis [m/s^2].
    accel_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Accelerometer bias random walk [m/s^2/sqrt(s)] (a choice: the datasheet gives none).
    accel_bias_walk: float = bounded(1e-4, 0.0, 1.0)
    # Accelerometer range [g]: readings saturate there (BMI088: 3, 6, 12 or 24).
    accel_range: float = bounded(24.0, 2.0, 32.0)
    # Samples its FIFO holds and the estimator reads at each of its ticks (the estimator's
    # period over this one).
    fifo: int = bounded(2, 1, 10)
    # An injected fault, for tests: "nan" (every reading NaN) or "freeze" (the last
    # reading repeated) over [fault_time, fault_time + fault_duration); "": none.
    fault: str = ""
    # Its start [s] ...
    fault_time: float = bounded(1.0, 0.0, 60.0)
    # ... and duration [s].
    fault_duration: float = bounded(0.05, 0.0, 10.0, lo_open=True)

    def validate(self, path: str = "") -> None:
        prefix = f"{path}." if path else ""
        if self.fault not in ("", "nan", "freeze"):
            raise ConfigError(f"{prefix}fault: one of \"\", \"nan\", \"freeze\"; got "
                              f"{self.fault!r}")
        for name, limit in (("gyro_bias", 10.0), ("accel_bias", 1.0)):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) and abs(v) <= limit for v in value):
                raise ConfigError(f"{prefix}{name}: give 3 finite values in [-{limit:g}, "
                                  f"{limit:g}]; got {value}")


@dataclass
class EncoderConfig:
    """The joint and wheel encoders."""

    # Sample period [s] (1 kHz).
    period: float = bounded(0.001, 0.0, 0.01, lo_open=True)
    # Samples its FIFO holds and the estimator reads at each of its ticks (the estimator's
    # period over this one).
    fifo: int = bounded(2, 1, 10)
    # An injected jump, for tests: this many radians added to joint jump_joint (actuator
    # order) over [jump_time, jump_time + jump_duration); 0: none.
    jump_size: float = bounded(0.0, -10.0, 10.0)
    jump_joint: int = bounded(1, 0, 5)
    jump_time: float = bounded(1.0, 0.0, 60.0)
    jump_duration: float = bounded(0.001, 0.0, 60.0, lo_open=True)
    # Resolution at the joint [bits per revolution]: a 14-bit magnetic encoder on the
    # motor behind a 16:1 reduction (14 or 16 bits at the joint set the task space's knee
    # loop chattering at 50-60 Hz: docs/design.md).
    bits: int = bounded(18, 8, 24)


@dataclass
class SensorsConfig:
    """The devices the estimator reads."""

    imu: ImuConfig = field(default_factory=ImuConfig)
    encoders: EncoderConfig = field(default_factory=EncoderConfig)
    # Seed of the IMU's noise and bias walk.
    seed: int = bounded(0, 0, 2**32 - 1)


@lru_cache(maxsize=8)
def _noise_block(seed: int, block: int) -> np.ndarray:
    """Standard normals (NOISE_BLOCK, 12) of one block: a pure function of its
    arguments (memoized). Columns: gyro, accel white noise; gyro, accel walk."""
    return np.random.default_rng([seed, block]).standard_normal((NOISE_BLOCK, 12))


class ImuSensor(LeafSystem):
    """A sampled IMU: noise, bias, bias walk and range on ideal readings.

    .. pydrake_system::

        name: ImuSensor
        input_ports:
        - specific_force
        - angular_rate
        output_ports:
        - imu

    Inputs: the ideal specific force [m/s^2] and angular rate [rad/s] in the
    IMU frame (Drake's ``Accelerometer`` and ``Gyroscope`` ``measurement``).
    Output ``imu`` (6 ``fifo``): its FIFO, the last ``fifo`` samples, oldest
    first, each (specific force, angular rate) = ideal + bias + walk + white
    noise, clipped to the range. Discrete state: the FIFO, the two bias
    walks (6) and the sample count.
    """

    def __init__(self, config: ImuConfig, seed: int = 0):
        super().__init__()
        config.validate()
        self._seed = int(seed)
        dt = float(config.period)
        deg = math.pi / 180.0
        ug = 1e-6 * STANDARD_GRAVITY
        self._white = np.array([config.gyro_noise_density * deg] * 3
                               + [config.accel_noise_density * ug] * 3) / math.sqrt(dt)
        self._walk = np.array([config.gyro_bias_walk * deg] * 3
                              + [config.accel_bias_walk] * 3) * math.sqrt(dt)
        self._bias = np.concatenate([np.asarray(config.gyro_bias) * deg,
                                     np.asarray(config.accel_bias, dtype=float)])
        self._range = np.array([config.accel_range * STANDARD_GRAVITY] * 3
                               + [config.gyro_range * deg] * 3)
        self._fault = config.fault
        self._fault_window = (config.fault_time, config.fault_time + config.fault_duration)
        self._specific_force = self.DeclareVectorInputPort("specific_force", 3)
        self._angular_rate = self.DeclareVectorInputPort("angular_rate", 3)
        # (FIFO of samples: specific force, angular rate; walk: gyro, accel; count)
        self._n = 6 * int(config.fifo)
        self._xd = self.DeclareDiscreteState(self._n + 7)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._sample)
        # The first sample in every slot at initialization, so the output at t = 0 is
        # a reading; once only: the device samples before the controllers initialize.
        self.DeclareInitializationDiscreteUpdateEvent(self._fill)
        self._imu = self.DeclareVectorOutputPort(
            "imu", BasicVector(self._n), self._calc_imu,
            prerequisites_of_calc={self.xd_ticket()})

    def get_specific_force_input_port(self):
        return self._specific_force

    def get_angular_rate_input_port(self):
        return self._angular_rate

    def get_imu_output_port(self):
        return self._imu

    def _calc_imu(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[:self._n])

    def _fill(self, context, discrete_state):
        if context.get_discrete_state(self._xd).get_value()[self._n + 6] > 0:
            return EventStatus.DidNothing()  # filled before (start_simulation's first sample)
        self._sample(context, discrete_state)
        new = discrete_state.get_vector(self._xd).get_value().copy()
        new[:self._n] = np.tile(new[self._n - 6:self._n], self._n // 6)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)
        return EventStatus.Succeeded()

    def _sample(self, context, discrete_state):
        s = context.get_discrete_state(self._xd).get_value()
        n = self._n
        k = int(s[n + 6])
        draws = _noise_block(self._seed, k // NOISE_BLOCK)[k % NOISE_BLOCK]
        new = np.empty(n + 7)
        new[:n - 6] = s[6:n]
        walk = new[n:n + 6]
        np.multiply(self._walk, draws[6:], out=walk)
        walk += s[n:n + 6]
        # (gyro, accel) order in bias and walk; the sample is (accel, gyro).
        error = self._bias + walk + self._white * draws[:6]
        reading = new[n - 6:n]
        reading[:3] = self._specific_force.Eval(context)
        reading[3:] = self._angular_rate.Eval(context)
        reading[:3] += error[3:]
        reading[3:] += error[:3]
        np.clip(reading, -self._range, self._range, out=reading)
        if self._fault and self._fault_window[0] <= context.get_time() < self._fault_window[1]:
            reading[:] = math.nan if self._fault == "nan" else s[n - 6:n]
        new[n + 6] = k + 1
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)
        return EventStatus.Succeeded()


class JointEncoders(LeafSystem):
    """Quantised joint and wheel angles, sampled.

    .. pydrake_system::

        name: JointEncoders
        input_ports:
        - plant_state
        output_ports:
        - joint_angles

    ``plant_state``: the station's ``state``; ``joint_angles`` (6 ``fifo``):
    its FIFO, the last ``fifo`` samples (oldest first) of the six joint angles
    in :data:`~wslip_drake.station.ACTUATOR_NAMES` order, each floor(q / step)
    step with step = 2 pi / 2^bits [rad]. At initialization every slot holds
    the first sample.
    """

    def __init__(self, plant, config: EncoderConfig):
        super().__init__()
        instance = nezha_instance(plant)
        # Rows of the joint angles in the instance's state.
        index = plant.GetPositionsFromArray(
            instance, np.arange(plant.num_positions(), dtype=float))
        self._rows = np.array([int(np.flatnonzero(index == plant.GetJointByName(
            n, instance).position_start())[0]) for n in ACTUATOR_NAMES])
        self._step = 2.0 * math.pi / 2 ** int(config.bits)
        self._jump = (config.jump_size, config.jump_joint, config.jump_time,
                      config.jump_time + config.jump_duration)
        self._plant_state = self.DeclareVectorInputPort(
            "plant_state", plant.num_multibody_states(instance))
        self._n = len(ACTUATOR_NAMES) * int(config.fifo)
        self._xd = self.DeclareDiscreteState(self._n)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._sample)
        self.DeclareInitializationDiscreteUpdateEvent(self._fill)
        self._angles = self.DeclareVectorOutputPort(
            "joint_angles", BasicVector(self._n),
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._xd).get_value()),
            prerequisites_of_calc={self.xd_ticket()})

    @property
    def step(self) -> float:
        """One count [rad]."""
        return self._step

    def get_plant_state_input_port(self):
        return self._plant_state

    def get_joint_angles_output_port(self):
        return self._angles

    def quantise(self, angles) -> np.ndarray:
        return np.floor(np.asarray(angles) / self._step) * self._step

    def _reading(self, context) -> np.ndarray:
        reading = self.quantise(self._plant_state.Eval(context)[self._rows])
        if self._jump[0] and self._jump[2] <= context.get_time() < self._jump[3]:
            reading[self._jump[1]] += self._jump[0]
        return reading

    def _sample(self, context, discrete_state):
        fifo = context.get_discrete_state(self._xd).get_value()
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.concatenate([fifo[len(ACTUATOR_NAMES):], self._reading(context)]))
        return EventStatus.Succeeded()

    def _fill(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.tile(self._reading(context), self._n // len(ACTUATOR_NAMES)))
        return EventStatus.Succeeded()


@dataclass
class SensorPorts:
    """What the robot's devices output (:func:`add_sensor_devices`)."""

    # ImuSensor.imu: (specific force, angular rate) in the IMU frame.
    imu: object
    # JointEncoders.joint_angles.
    joint_angles: object
    # The drives' applied torques (actuator order), sampled with the encoders:
    # each sample is the torque of the step before it (zero at t = 0).
    drive_torque: object = None


def add_sensor_devices(builder, station, config: SensorsConfig) -> SensorPorts:
    """The IMU and the encoders on ``station``'s truth outputs (see the module doc)."""
    plant = station.GetSubsystemByName("plant")
    torso = plant.GetBodyByName(BASE_BODY, nezha_instance(plant))
    accel = builder.AddNamedSystem("imu_accelerometer", Accelerometer(
        torso, IMU_POSE, plant.gravity_field().gravity_vector()))
    gyro = builder.AddNamedSystem("imu_gyroscope", Gyroscope(torso, IMU_POSE))
    for sensor in (accel, gyro):
        for port in ("body_poses", "body_spatial_velocities"):
            builder.Connect(station.GetOutputPort(port), sensor.GetInputPort(port))
    builder.Connect(station.GetOutputPort("body_spatial_accelerations"),
                    accel.GetInputPort("body_spatial_accelerations"))
    imu = builder.AddNamedSystem("imu", ImuSensor(config.imu, seed=config.seed))
    builder.Connect(accel.get_output_port(), imu.get_specific_force_input_port())
    builder.Connect(gyro.get_output_port(), imu.get_angular_rate_input_port())
    encoders = builder.AddNamedSystem("joint_encoders", JointEncoders(plant, config.encoders))
    builder.Connect(station.GetOutputPort("state"), encoders.get_plant_state_input_port())
    # The drives' current sense, read with the encoders.
    torque = builder.AddNamedSystem("drive_torque_sensor", ZeroOrderHold(
        config.encoders.period, len(ACTUATOR_NAMES)))
    builder.Connect(station.GetOutputPort("net_actuation"), torque.get_input_port())
    return SensorPorts(imu=imu.get_imu_output_port(),
                       joint_angles=encoders.get_joint_angles_output_port(),
                       drive_torque=torque.get_output_port())
