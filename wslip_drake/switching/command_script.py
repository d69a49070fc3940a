"""Scripted drive and jump commands: a YAML list, and a source system that
plays it to the same ports a person drives (``drive_command``, ``jump_request``).

The file is a list of entries, in time order::

    - {at: 1.0, speed: 0.5}                 # m/s; the yaw rate is kept
    - {at: 3.0, speed: 0.5, yaw_rate: 0.3}  # rad/s
    - {at: 6.0, jump: 1.0}                  # a jump to a 1.0 m CoM apex

A drive entry gives ``speed``, ``yaw_rate`` or both (a missing one keeps its
value); a jump entry gives ``jump`` only. :func:`load_command_script` raises a
one-line ConfigError naming the entry and the field for anything else.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load
from pydrake.systems.framework import BasicVector, LeafSystem

from wslip_drake.config_loader import ConfigError, describe_range


@dataclass(frozen=True)
class TeleopCommand:
    """One command: a drive command (speed and yaw rate, NaN: unchanged) or a jump."""

    # When [s].
    at: float
    # Forward speed [m/s] (NaN: unchanged).
    speed: float = math.nan
    # Yaw rate [rad/s] (NaN: unchanged).
    yaw_rate: float = math.nan
    # Apex of a jump [m] (NaN: a drive command).
    jump: float = math.nan

    @property
    def is_jump(self) -> bool:
        return math.isfinite(self.jump)


@dataclass(frozen=True)
class CommandLimits:
    """The ranges a script's fields are checked against."""

    speed: float = 1.5
    yaw_rate: float = 1.0
    apex: tuple[float, float] = (0.7, 1.2)
    duration: float = 600.0


def _number(value, where: str, field: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}: {field}: expected a number in {describe_range(lo, hi)}, "
                          f"got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{where}: {field}: {value:g} is outside {describe_range(lo, hi)}")
    return float(value)


def parse_command_script(data, limits: CommandLimits, name: str = "script"
                         ) -> tuple[TeleopCommand, ...]:
    """The commands of a loaded YAML document (module docstring)."""
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{name}: expected a non-empty list of commands "
                          "({at, speed, yaw_rate} or {at, jump})")
    commands, last = [], 0.0
    for k, entry in enumerate(data, start=1):
        where = f"{name}: entry {k}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: expected a mapping {{at, speed, yaw_rate}} or "
                              f"{{at, jump}}, got {entry!r}")
        unknown = sorted(set(entry) - {"at", "speed", "yaw_rate", "jump"})
        if unknown:
            raise ConfigError(f"{where}: {unknown[0]}: unknown field (allowed: at, speed, "
                              "yaw_rate, jump)")
        if "at" not in entry:
            raise ConfigError(f"{where}: at: missing (the command's time [s])")
        at = _number(entry["at"], where, "at", 0.0, limits.duration)
        if at < last:
            raise ConfigError(f"{where}: at: {at:g} s is before the entry before it "
                              f"({last:g} s); list the commands in time order")
        last = at
        drive = [f for f in ("speed", "yaw_rate") if f in entry]
        if "jump" in entry:
            if drive:
                raise ConfigError(f"{where}: {drive[0]}: a jump entry takes only at and jump")
            apex = _number(entry["jump"], where, "jump", *limits.apex)
            commands.append(TeleopCommand(at=at, jump=apex))
            continue
        if not drive:
            raise ConfigError(f"{where}: speed: give speed, yaw_rate or jump")
        speed = (_number(entry["speed"], where, "speed", -limits.speed, limits.speed)
                 if "speed" in entry else math.nan)
        yaw = (_number(entry["yaw_rate"], where, "yaw_rate", -limits.yaw_rate, limits.yaw_rate)
               if "yaw_rate" in entry else math.nan)
        commands.append(TeleopCommand(at=at, speed=speed, yaw_rate=yaw))
    return tuple(commands)


def load_command_script(path: str | Path, limits: CommandLimits | None = None,
                        name: str | None = None) -> tuple[TeleopCommand, ...]:
    """The commands of the YAML file ``path``; one-line ConfigErrors."""
    path = Path(path)
    name = name or str(path)
    try:
        data = yaml_load(filename=str(path))
    except OSError as e:
        raise ConfigError(f"{name}: cannot read ({e.strerror or e})") from None
    except Exception as e:  # the YAML parser's own errors
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigError(f"{name}: not valid YAML ({first})") from None
    return parse_command_script(data, limits or CommandLimits(), name)


class ScriptedCommands(LeafSystem):
    """Plays :class:`TeleopCommand` s.

    .. pydrake_system::

        name: ScriptedCommands
        output_ports:
        - drive_command
        - jump_request

    ``drive_command`` (2): (speed, yaw rate) of the latest drive entries at
    or before the context's time (zero before the first). ``jump_request``
    (2): (jump entries at or before it, apex of the latest). Both are pure
    functions of time.
    """

    def __init__(self, commands):
        super().__init__()
        self._commands = tuple(commands)
        self._drive_times, self._drives = [], []
        speed = yaw = 0.0
        for c in self._commands:
            if not c.is_jump:
                speed = c.speed if math.isfinite(c.speed) else speed
                yaw = c.yaw_rate if math.isfinite(c.yaw_rate) else yaw
                self._drive_times.append(c.at)
                self._drives.append((speed, yaw))
        self._jumps = [c for c in self._commands if c.is_jump]
        self._jump_times = np.array([c.at for c in self._jumps])
        self._drive_times = np.array(self._drive_times)
        self._drive = self.DeclareVectorOutputPort(
            "drive_command", BasicVector(2), self._calc_drive,
            prerequisites_of_calc={self.time_ticket()})
        self._jump = self.DeclareVectorOutputPort(
            "jump_request", BasicVector(2), self._calc_jump,
            prerequisites_of_calc={self.time_ticket()})

    @property
    def commands(self) -> tuple[TeleopCommand, ...]:
        return self._commands

    def get_drive_command_output_port(self):
        return self._drive

    def get_jump_request_output_port(self):
        return self._jump

    def _calc_drive(self, context, output):
        n = int(np.searchsorted(self._drive_times, context.get_time() + 1e-9, side="right"))
        output.SetFromVector(self._drives[n - 1] if n else (0.0, 0.0))

    def _calc_jump(self, context, output):
        n = int(np.searchsorted(self._jump_times, context.get_time() + 1e-9, side="right"))
        output.SetFromVector((n, self._jumps[n - 1].jump if n else math.nan))
