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
from wslip_drake.control.observers import SuperTwistingGains
from wslip_drake.control.task_space import TaskSpaceConfig
from wslip_drake.control.tvlqr import TvlqrConfig
from wslip_drake.station import StationConfig

__all__ = ["ConfigError", "ControllerConfig", "ViewRobotConfig", "load_app_config"]


@dataclass
class ControllerConfig:
    """The paper's 500 Hz tracking controllers (Sec. V)."""

    # TV-LQR wheel controller on the T-WIP model (eq. twip, wheelcontrol).
    tvlqr: TvlqrConfig = field(default_factory=TvlqrConfig)
    # Task-space QP for hips and knees (eq. stancetrackwb, stancecontrolPD).
    task_space: TaskSpaceConfig = field(default_factory=TaskSpaceConfig)
    # Super-twisting observer on the T-WIP error dynamics (K1, K2 of eq. dob).
    twip_observer: SuperTwistingGains = field(
        default_factory=lambda: SuperTwistingGains(k1=10.0, k2=100.0))
    # Super-twisting observer on the upper-body model (K3, K4 of eq. dob).
    upper_body_observer: SuperTwistingGains = field(
        default_factory=lambda: SuperTwistingGains(k1=10.0, k2=100.0))
    # Use the disturbance observers (False: D_w = D_c = 0, for comparisons).
    use_observers: bool = True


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
