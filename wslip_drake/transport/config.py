"""The process line's configuration (``JumpConfig.lcm``).

No ``from __future__ import annotations``: pydrake's ``yaml_load_typed``
reads the field types from the dataclass annotations.
"""

from dataclasses import dataclass, field

from wslip_drake.config_loader import ConfigError, bounded

#: The timing modes: the simulator waits for each command, or runs at the wall clock.
MODES = ("lockstep", "realtime")


@dataclass
class LcmChannels:
    """The LCM channel of each message."""

    # The torso IMU's samples (lcmtypes.nezha_imu_t), 1 kHz.
    imu: str = "NEZHA_IMU"
    # The joint drives' samples: encoder counts, applied torques (lcmtypes.nezha_joints_t), 1 kHz.
    joints: str = "NEZHA_JOINTS"
    # The controller's torque commands (lcmtypes.nezha_command_t), 500 Hz.
    command: str = "NEZHA_COMMAND"
    # The controller's phase, jumps and estimate (lcmtypes.nezha_controller_status_t), 500 Hz.
    status: str = "NEZHA_STATUS"
    # Drive and jump requests to the controller (lcmtypes.nezha_request_t).
    request: str = "NEZHA_REQUEST"

    def validate(self, path: str = "") -> None:
        names = [self.imu, self.joints, self.command, self.status, self.request]
        for name, value in zip(("imu", "joints", "command", "status", "request"), names,
                               strict=True):
            if not value or len(value) > 63 or not value.isascii() or not value.isprintable():
                raise ConfigError(f"{path}.{name}: 1 to 63 printable ASCII characters; "
                                  f"got {value!r}")
        if len(set(names)) != len(names):
            raise ConfigError(f"{path}: the five channels must differ; got {names}")


@dataclass
class LcmConfig:
    """How the controller process and the simulator process talk."""

    # The LCM URL of both processes. "": a loopback hub the launcher starts
    # (tcpq://127.0.0.1:<a free port>); on a robot's network e.g.
    # "udpm://239.255.76.67:7667?ttl=0".
    url: str = ""
    # The channel names.
    channels: LcmChannels = field(default_factory=LcmChannels)
    # "lockstep": the simulator steps only once the command for the step has
    # arrived (deterministic); "realtime": it runs at the wall clock and applies
    # the newest command (a hardware driver's shape).
    mode: str = "lockstep"
    # Realtime: simulated seconds per wall-clock second (1: real time; below 1 for
    # a machine that cannot keep up).
    realtime_rate: float = bounded(1.0, 0.01, 10.0)
    # The simulator's watchdog: this long [s, wall clock] without a new command
    # (realtime), or without the command it waits for (lockstep: lockstep_timeout),
    # and the drives stop following commands and damp the joints, for the rest of
    # the run.
    watchdog_timeout: float = bounded(0.25, 0.001, 60.0)
    # The watchdog's time in lockstep [s, wall clock]: a controller tick that
    # re-plans (TV-LQR gains, a stance plan) may take a few tenths of a second on a
    # loaded machine, and lockstep waits for it.
    lockstep_timeout: float = bounded(2.0, 0.001, 60.0)
    # The drives' damping once the watchdog acted [N m s/rad] (0: zero torque).
    watchdog_damping: float = bounded(2.0, 0.0, 100.0)
    # Simulated time the run goes on after the watchdog acted [s].
    watchdog_run_on: float = bounded(0.5, 0.0, 10.0)
    # How long the simulator waits for the controller's first command [s, wall
    # clock]: the controller's start-up (models, kernels' compilation).
    startup_timeout: float = bounded(180.0, 1.0, 3600.0)
    # The controller stops when no sensor sample has come for this long [s, wall clock].
    sensor_timeout: float = bounded(10.0, 0.01, 3600.0)

    def validate(self, path: str = "") -> None:
        prefix = f"{path}." if path else ""
        if self.mode not in MODES:
            raise ConfigError(f"{prefix}mode: one of {', '.join(MODES)}; got {self.mode!r}")
        if self.url and self.url.split("://")[0] not in ("udpm", "tcpq", "memq"):
            raise ConfigError(f"{prefix}url: an LCM URL (udpm://, tcpq://, memq://) or \"\" "
                              f"(a loopback hub); got {self.url!r}")
        self.channels.validate(f"{prefix}channels")
