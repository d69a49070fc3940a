"""The configuration dataclass tree of the apps, and its loader.

Each block's own parameters live next to the block (``StationConfig`` in
``station.py``, ``WslipParams`` in ``wslip/model.py``, ...); this module
assembles them into one tree per app. Load one with :func:`load_app_config`,
which reads ``--config FILE`` then ``--config-text YAML`` on top of the
defaults, strictly (see ``config_loader``: unknown, mistyped, non-finite or
out-of-range fields are one-line errors naming the field's full path).

No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed``
reads the field types from the dataclass annotations.
"""

from dataclasses import dataclass, field

from wslip_drake.config_loader import ConfigError, bounded, load_config
from wslip_drake.control.demo_balance import DemoBalanceConfig
from wslip_drake.station import StationConfig

__all__ = ["ConfigError", "ViewRobotConfig", "load_app_config"]


@dataclass
class ViewRobotConfig:
    """``apps/view_robot.py``: the robot on a terrain with a short rolling demo."""

    # The simulated robot and its terrain.
    station: StationConfig = field(default_factory=StationConfig)
    # Gains of the demo's simple balancing controller.
    demo: DemoBalanceConfig = field(default_factory=DemoBalanceConfig)
    # Simulated time of the demo [s].
    duration: float = bounded(6.0, 0.0, 120.0)
    # Forward speed commanded in the rolling part of the demo [m/s].
    speed: float = bounded(0.5, -1.5, 1.5)
    # Yaw rate commanded in the turning part of the demo [rad/s].
    yaw_rate: float = bounded(0.5, -2.0, 2.0)


def load_app_config(schema, args=None, *, defaults=None):
    """Load ``schema`` from ``args.config`` and ``args.config_text`` (either may be None)."""
    path = getattr(args, "config", None) if args is not None else None
    text = getattr(args, "config_text", None) if args is not None else None
    return load_config(schema, path=path, text=text, defaults=defaults)
