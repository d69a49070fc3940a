"""The messages across the process line, as the shipped LCM types.

One sample per message, as the devices give them: the IMU's
(:class:`~wslip_drake.lcmtypes.nezha_imu_t`) and the joint drives' (encoder
counts and applied torques, :class:`~wslip_drake.lcmtypes.nezha_joints_t`),
each stamped with the time from which it is the newest; the controller's
torque command (:class:`~wslip_drake.lcmtypes.nezha_command_t`) stamped with
the sample time it answers, and its status
(:class:`~wslip_drake.lcmtypes.nezha_controller_status_t`).

Every decode checks the message (its type's fingerprint, its sizes and
names, finite torques) and raises :class:`MalformedMessage` otherwise: the
loops count such a message and go on. :class:`SampleFifo` rebuilds, from
the samples, the FIFO a device hands the estimator in one process.
"""

import math

import numpy as np

from wslip_drake.config_loader import ConfigError
from wslip_drake.lcmtypes import (
    nezha_command_t,
    nezha_controller_status_t,
    nezha_imu_t,
    nezha_joints_t,
    nezha_request_t,
)
from wslip_drake.station import ACTUATOR_NAMES


def check_process_line(config) -> None:
    """ConfigError (one line) unless ``config`` (a JumpConfig) has the devices
    sample once per plant step, as the messages carry them, and the estimator
    on (only the devices' samples cross the line)."""
    dt = config.station.time_step
    for name, period in (("sensors.imu.period", config.sensors.imu.period),
                         ("sensors.encoders.period", config.sensors.encoders.period)):
        if abs(period - dt) > 1e-12:
            raise ConfigError(f"{name}: must equal station.time_step ({dt:g} s) across the "
                              f"process line (one sample per step); got {period:g}")
    if not config.estimator.enabled:
        raise ConfigError("estimator.enabled: must be true across the process line "
                          "(only the devices' samples cross it)")


class MalformedMessage(ValueError):
    """A message that does not decode to a well-formed sample or command."""


def utime(t: float) -> int:
    """Simulated time [s] as an LCM timestamp [us]."""
    return int(round(t * 1e6))


def _decode(lcm_type, data: bytes):
    try:
        return lcm_type.decode(data)
    except Exception as error:  # a wrong fingerprint or a truncated buffer
        raise MalformedMessage(f"not a {lcm_type.__name__}: {error}") from None


def _check_names(names, what: str) -> None:
    if tuple(names) != ACTUATOR_NAMES:
        raise MalformedMessage(f"{what}: {list(names)} are not {list(ACTUATOR_NAMES)}")


def encode_imu(t: float, sample) -> bytes:
    """The IMU's ``sample`` (specific force, angular rate: 6), newest from ``t``."""
    message = nezha_imu_t()
    message.utime = utime(t)
    message.specific_force = [float(v) for v in sample[:3]]
    message.angular_rate = [float(v) for v in sample[3:6]]
    return message.encode()


def decode_imu(data: bytes) -> tuple[int, np.ndarray]:
    """(utime, the sample: specific force, angular rate). A NaN reading is a
    sample (the estimator's IMU_INVALID), not a malformed message."""
    message = _decode(nezha_imu_t, data)
    return message.utime, np.array([*message.specific_force, *message.angular_rate])


def encode_joints(t: float, angles, torques, counts_per_revolution: int) -> bytes:
    """The drives' sample: quantised ``angles`` [rad] as encoder counts, and
    the applied ``torques`` [N m], newest from ``t``."""
    step = 2.0 * math.pi / counts_per_revolution
    message = nezha_joints_t()
    message.utime = utime(t)
    message.counts_per_revolution = int(counts_per_revolution)
    message.num_joints = len(ACTUATOR_NAMES)
    message.joint_name = list(ACTUATOR_NAMES)
    message.count = [int(round(a / step)) for a in angles]
    message.torque = [float(v) for v in torques]
    return message.encode()


def decode_joints(data: bytes, counts_per_revolution: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(utime, joint angles [rad], applied torques [N m]) in actuator order."""
    message = _decode(nezha_joints_t, data)
    _check_names(message.joint_name, "joint_name")
    if message.counts_per_revolution != counts_per_revolution:
        raise MalformedMessage(f"counts_per_revolution: {message.counts_per_revolution}, "
                               f"the encoders have {counts_per_revolution}")
    step = 2.0 * math.pi / counts_per_revolution
    return (message.utime, np.array(message.count, dtype=float) * step,
            np.array(message.torque))


def encode_command(t: float, torques) -> bytes:
    """The torque command answering the sample of time ``t``."""
    message = nezha_command_t()
    message.utime = utime(t)
    message.num_actuators = len(ACTUATOR_NAMES)
    message.actuator_name = list(ACTUATOR_NAMES)
    message.torque = [float(v) for v in torques]
    return message.encode()


def decode_command(data: bytes) -> tuple[int, np.ndarray]:
    """(utime, torques [N m], actuator order); non-finite torques are malformed."""
    message = _decode(nezha_command_t, data)
    _check_names(message.actuator_name, "actuator_name")
    torques = np.array(message.torque)
    if not np.isfinite(torques).all():
        raise MalformedMessage(f"torque: not finite: {list(torques)}")
    return message.utime, torques


def encode_status(t: float, *, phase: int, jumps_started: int, jumps_refused: int,
                  touchdown_time: float, estimate_ready: bool, sensor_faults: int) -> bytes:
    message = nezha_controller_status_t()
    message.utime = utime(t)
    message.phase = int(phase)
    message.jumps_started, message.jumps_refused = int(jumps_started), int(jumps_refused)
    message.touchdown_time = float(touchdown_time)
    message.estimate_ready = bool(estimate_ready)
    message.sensor_faults = int(sensor_faults)
    return message.encode()


def decode_status(data: bytes) -> nezha_controller_status_t:
    return _decode(nezha_controller_status_t, data)


def encode_request(t: float, *, speed: float = 0.0, yaw_rate: float = 0.0,
                   jump_count: int = 0, jump_apex: float = math.nan) -> bytes:
    """A drive and jump request (a rise of ``jump_count`` asks for a jump to
    ``jump_apex``; NaN: the controller's planned apex)."""
    message = nezha_request_t()
    message.utime = utime(t)
    message.speed, message.yaw_rate = float(speed), float(yaw_rate)
    message.jump_count, message.jump_apex = int(jump_count), float(jump_apex)
    return message.encode()


def decode_request(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """(utime, drive command (speed, yaw rate), jump request (count, apex));
    a non-finite speed or yaw rate is malformed."""
    message = _decode(nezha_request_t, data)
    drive = np.array([message.speed, message.yaw_rate])
    if not np.isfinite(drive).all():
        raise MalformedMessage(f"speed, yaw_rate: not finite: {list(drive)}")
    return message.utime, drive, np.array([float(message.jump_count), message.jump_apex])


class SampleFifo:
    """The last ``depth`` samples of width ``width``, oldest first, as one
    vector: what a device's FIFO holds. The first sample fills every slot
    (as the devices' own initialization)."""

    def __init__(self, width: int, depth: int):
        self._width, self._depth = int(width), int(depth)
        self.values: np.ndarray | None = None

    def push(self, sample) -> None:
        sample = np.asarray(sample, dtype=float)
        if sample.shape != (self._width,):
            raise MalformedMessage(f"a sample of {sample.shape}, not ({self._width},)")
        if self.values is None:
            self.values = np.tile(sample, self._depth)
        else:
            self.values = np.concatenate([self.values[self._width:], sample])
