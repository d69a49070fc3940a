"""The task-space controller's configuration: gains, limits, the joint model's choices."""

import math
from dataclasses import dataclass, field

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.control.task_space.joint_model import INERTIA_MODELS, MODE_NAMES, TASK_NAMES


@dataclass
class TaskSpaceConfig:
    """Gains and limits of the task-space controller; tasks in TASK_NAMES order."""

    # Controller period [s]; the paper runs its tracking controllers at 500 Hz.
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)
    # Hip/knee torque bound |tau_c| <= torque_limit [N m] (paper: 60 N m).
    torque_limit: float = bounded(60.0, 0.0, None, lo_open=True)
    # K_P of eq. (stancecontrolPD) per task (L, phi, dx, dz) [1/s^2].
    kp: list[float] = field(default_factory=lambda: [900.0, 400.0, 400.0, 400.0])
    # K_D of eq. (stancecontrolPD) per task [1/s].
    kd: list[float] = field(default_factory=lambda: [60.0, 40.0, 40.0, 40.0])
    # Diagonal of Q in eq. (stancetrackwb) per task [m/s^2 or rad/s^2]^-2; with
    # 4 tasks for 4 joints it matters only when a torque bound is active.
    q_weights: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    # Small weight on |tau_c|^2 [1/(N m)^2] that keeps the QP strictly convex
    # near a singular J_t (straight knees).
    torque_regularization: float = bounded(1e-6, 0.0, None)
    # The joint model of eq. (wbcmodel): "full" (the plant's whole joint-space dynamics of the
    # legs: constrained inverse inertia, C(q, v) v and gravity), or the paper's diagonal H_c
    # with the rest left to D_c: "mirror_modes" (diagonal in the legs' mirror modes) or
    # "joint_diagonal" (docs/design.md).
    inertia_model: str = "full"
    # Share of the observer's D_c compensated in each mirror mode (MODE_NAMES), 0 to 1; by
    # default the common modes only: the differential ones' inertia varies (docs/design.md).
    disturbance_modes: list[float] = field(default_factory=lambda: [1.0, 1.0, 0.0, 0.0])
    # Share of the stance model's pinned-wheel mobility in each mirror mode (MODE_NAMES), 0 to
    # 1, the rest the free legs' (the least inertia the mode has: a wheel unloaded; see
    # joint_model.py). The opposed knees' pinned inertia is 43x their free one: 0.9 for them
    # (1/5 of the pinned, 8x the free) ends their limit cycle with the estimator in the
    # loop, but a turning jump at the teleop envelope's corner then falls; 0 leaves the
    # roll too soft. Default: all pinned.
    pinned_modes: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    # Flight wheel speed loop gain k_w [N m s/rad].
    wheel_speed_gain: float = bounded(0.2, 0.0, None)
    # Flight wheel torque bound [N m] (the wheel motors' 10 N m).
    wheel_torque_limit: float = bounded(10.0, 0.0, None, lo_open=True)
    # In flight, track the reference's leg tilt with the hips instead of holding the torso
    # pitch (the paper holds the torso; the tilt then follows from the angular momentum).
    flight_tilt_task: bool = False
    # Extension (False = paper): in flight, spin the wheels as reaction wheels so the leg tilt
    # reaches the reference's final tilt at touchdown (flight_tilt.py, docs/design.md).
    flight_wheel_tilt: bool = False
    # The wheels are back at the ground speed this long before the estimated touchdown [s]:
    # the speed loop's return time plus room for the estimate's error (docs/design.md).
    flight_wheel_return_time: float = bounded(0.06, 0.0, 1.0)
    # Largest wheel joint rate the flight wheel tilt may command [rad/s]
    # (the URDF's wheel velocity limit, 60 rad/s).
    flight_wheel_max_rate: float = bounded(60.0, 0.0, None, lo_open=True)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        if self.inertia_model not in INERTIA_MODELS:
            raise ConfigError(f"{prefix}inertia_model: {self.inertia_model!r} is not one of "
                              f"{', '.join(INERTIA_MODELS)}")
        for name in ("disturbance_modes", "pinned_modes"):
            values = getattr(self, name)
            if len(values) != len(MODE_NAMES):
                raise ConfigError(f"{prefix}{name}: needs {len(MODE_NAMES)} entries "
                                  f"({', '.join(MODE_NAMES)}), got {len(values)}")
            for i, v in enumerate(values):
                if not 0.0 <= v <= 1.0:
                    raise ConfigError(f"{prefix}{name}[{i}]: {v:g} is outside [0, 1]")
        for name in ("kp", "kd", "q_weights"):
            values = getattr(self, name)
            if len(values) != len(TASK_NAMES):
                raise ConfigError(
                    f"{prefix}{name}: needs {len(TASK_NAMES)} entries "
                    f"({', '.join(TASK_NAMES)}), got {len(values)}")
            positive = name == "q_weights"
            for i, v in enumerate(values):
                if not (v > 0.0 if positive else v >= 0.0) or not math.isfinite(v):
                    raise ConfigError(
                        f"{prefix}{name}[{i}]: {v:g} must be "
                        f"{'positive' if positive else 'non-negative'} and finite")
