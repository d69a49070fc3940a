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

import dataclasses
import math
from dataclasses import dataclass, field

from wslip_drake.config_loader import ConfigError, bounded, field_bounds, load_config
from wslip_drake.control.observers import SuperTwistingGains
from wslip_drake.control.protective import ProtectiveStopConfig
from wslip_drake.control.task_space import TaskSpaceConfig
from wslip_drake.control.tvlqr import TvlqrConfig
from wslip_drake.estimator import StateEstimatorConfig
from wslip_drake.payload import PayloadEstimatorConfig
from wslip_drake.perturbations import PerturbationConfig
from wslip_drake.projection import TiltFilterConfig
from wslip_drake.robot_wslip import robot_wslip_params, wheel_speed_limit
from wslip_drake.safety import FaultConfig
from wslip_drake.sensors import SensorsConfig
from wslip_drake.station import StationConfig
from wslip_drake.switching import PhaseSwitcherConfig
from wslip_drake.transport.config import LcmConfig
from wslip_drake.wslip.flight_planner import FlightPlannerConfig
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.stance_planner import StancePlannerConfig
from wslip_drake.wslip.targets import (
    InfeasibleTargetError,
    TakeoffRule,
    max_apex_height,
    takeoff_com_height,
    takeoff_state,
)

__all__ = ["ConfigError", "ControllerConfig", "JumpConfig", "RoaConfig", "ViewRobotConfig",
           "load_app_config"]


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
    # Extension (False = the paper's f with this tick's command): the observers' model rates
    # use the torques the joints apply (the station's net_actuation, what the motor drivers
    # measure), so an actuation latency is not taken for a disturbance (docs/design.md).
    observers_use_applied_torque: bool = False


def whole_plan_controllers() -> ControllerConfig:
    """Controllers whose TV-LQR horizon (60 s, its largest) covers a whole demo
    plan, so its Riccati sweep runs once instead of at every 25 Hz gain tick."""
    config = ControllerConfig()
    config.tvlqr.horizon = 60.0
    return config


@dataclass
class ViewRobotConfig:
    """``apps/view_robot.py``: the robot on a terrain with a short rolling demo."""

    # The simulated robot and its terrain.
    station: StationConfig = field(default_factory=StationConfig)
    # The paper's tracking controllers (Sec. V) that balance and drive it; the
    # TV-LQR sweeps the whole demo plan at once (up to its 60 s horizon).
    controllers: ControllerConfig = field(default_factory=whole_plan_controllers)
    # Simulated time of the demo [s].
    duration: float = bounded(6.0, 0.0, 120.0, lo_open=True)
    # Forward speed commanded in the rolling part of the demo [m/s].
    speed: float = bounded(0.5, -1.5, 1.5)
    # Yaw rate commanded in the turning part of the demo [rad/s].
    yaw_rate: float = bounded(0.5, -2.0, 2.0)


@dataclass
class RoaConfig:
    """``apps/roa.py``: the stance planner's region of attraction on the W-SLIP
    template (paper Fig. RoA); the grid and the take-off time are its flags."""

    # The template's parameters and bounds (the paper's RoA study: 12 N m wheel
    # torque, 200 N leg force; no total leg force limit).
    params: WslipParams = field(default_factory=WslipParams)
    # The 25 Hz receding-horizon stance planner.
    stance_planner: StancePlannerConfig = field(default_factory=StancePlannerConfig)


def _jump_controllers() -> ControllerConfig:
    config = ControllerConfig()
    config.tvlqr.compensate_unmatched = False
    # In flight the wheels act as reaction wheels and bring the leg tilt upright
    # by touchdown, which the hips cannot (see docs/design.md).
    config.task_space.flight_wheel_tilt = True
    # Traction control: a slipping wheel's torque bound shrinks with the slip, so
    # the motors' 10 N m push only as far as the floor lets them (docs/robustness.md).
    config.tvlqr.slip_gain = 20.0
    # The observers' models use the torques the joints apply: an actuation latency
    # is not taken for a disturbance (docs/robustness.md).
    config.observers_use_applied_torque = True
    return config


@dataclass
class TerrainJumpConfig:
    """How a jump over an edge is planned."""

    # Least planned distance between the wheels, shanks or thighs and an edge [m]
    # (covers the side-view model's and the take-off point's errors).
    clearance_margin: float = bounded(0.04, 0.0, 0.3)
    # Least planned distance of the touchdown point beyond the last edge [m].
    landing_margin: float = bounded(0.05, 0.0, 0.5)
    # Error of the take-off point the plan allows [m]: the window of edge
    # offsets that clear is at least twice this wide.
    takeoff_tolerance: float = bounded(0.05, 0.0, 0.3)
    # Step of the search for the lowest apex that clears [m].
    apex_step: float = bounded(0.01, 0.001, 0.1)
    # Time balancing after a landing before the next stair's jump may start [s].
    settle_time: float = bounded(0.1, 0.0, 5.0)


@dataclass
class JumpConfig:
    """``apps/jump.py``: drive up to speed, jump, land, balance."""

    # Desired whole-body CoM apex above the take-off ground [m]. Its allowed
    # range follows from the robot's limits (check_request names it).
    apex: float = 1.0
    # Forward CoM speed at take-off and after landing [m/s], in the tested range
    # (paper: up to 1.5); check_request also checks the wheels' speed and torque.
    speed: float = bounded(0.5, -1.5, 1.5)
    # Duration of the speed ramp from rest to ``speed`` before the jump [s].
    approach_time: float = bounded(1.0, 0.1, 20.0)
    # Simulated time after the estimated touchdown [s]; success is judged 2 s after it.
    balance_after: float = bounded(2.0, 2.0, 30.0)
    # Leg angle the flight turns the legs to for the touchdown [deg]: negative swings
    # the wheels ahead of the CoM, a longer jump (the reference selector's landing tilt).
    landing_tilt_deg: float = bounded(0.0, -20.0, 20.0)
    # Deepest crouch the planners may use [m] (W-SLIP L; overrides the stance
    # planner's and takeoff's): 1.5 cm above the knee stop, for the 1.4 m jump.
    min_leg_length: float = bounded(0.40, 0.38, 0.7)
    # Fraction of the robot's leg force kept for the controllers' feedback (the
    # stance planner keeps 3% more); larger margins lower the highest jump.
    leg_force_margin: float = bounded(0.05, 0.0, 0.9)
    # Fraction of the wheel torque (2 x 10 N m) kept for the TV-LQR's feedback.
    wheel_torque_margin: float = bounded(0.2, 0.0, 0.9)
    # The simulated robot and terrain.
    station: StationConfig = field(default_factory=StationConfig)
    # The tracking controllers; the TV-LQR's lean against unmatched disturbances
    # is off (in a jump it leans against transients and lost landings).
    controllers: ControllerConfig = field(default_factory=lambda: _jump_controllers())
    # The stance planner (take-off and landing); its force margin is 3% (see
    # leg_force_margin); the landing stance plans 0.4 s, then the balance LQR takes
    # over (docs/robustness.md).
    stance_planner: StancePlannerConfig = field(
        default_factory=lambda: StancePlannerConfig(force_margin=0.03, landing_horizon=0.4))
    # The flight planner: L_max 5 cm short of the straight leg (a knee in its
    # stop kicks the torso); L_des 0.78 m keeps the tilt inertia high (docs/design.md).
    flight_planner: FlightPlannerConfig = field(
        default_factory=lambda: FlightPlannerConfig(L_max=0.84, L_des=0.78))
    # Perturbations of the simulated plant, sensing and actuation only (the
    # controllers keep the nominal model); the defaults perturb nothing.
    perturbations: PerturbationConfig = field(default_factory=PerturbationConfig)
    # The devices the robot carries: the torso IMU and the joint encoders.
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    # The state estimator on them, which every planner and controller reads.
    estimator: StateEstimatorConfig = field(default_factory=StateEstimatorConfig)
    # The controller and the simulator as two processes (apps/jump.py --lcm,
    # apps/sim_lcm.py, apps/controller_lcm.py): the LCM URL, channels and timing.
    lcm: LcmConfig = field(default_factory=LcmConfig)
    # A complementary filter on the sensed tilt after the estimate (projection.TiltFilter).
    tilt_filter: TiltFilterConfig = field(default_factory=TiltFilterConfig)
    # Runtime faults: the plausible estimates' ranges (beyond them: safe balance
    # mode) and, for tests, injected stance-planner failures (off by default).
    faults: FaultConfig = field(default_factory=FaultConfig)
    # The torso's mass weighed before the jump (a payload), for the measured leg angle.
    payload_estimator: PayloadEstimatorConfig = field(default_factory=PayloadEstimatorConfig)
    # The joint damping once a fall cannot be caught (the switcher's FALL_DETECTED).
    protective_stop: ProtectiveStopConfig = field(default_factory=ProtectiveStopConfig)
    # How jumps over terrain edges are planned (steps, gaps, stairs).
    terrain_jump: TerrainJumpConfig = field(default_factory=TerrainJumpConfig)
    # The phase switcher; its jump_start_time and takeoff_horizon set the jump's timing.
    switcher: PhaseSwitcherConfig = field(
        default_factory=lambda: PhaseSwitcherConfig(jump_start_time=1.5))
    # How the take-off state follows from apex and speed: 2 deg, -20 deg/s (paper:
    # 5 deg, -9.91 deg/s), for a small take-off angular momentum; Lddot_TO 40 m/s^2
    # (paper: 0), the push kept on to lift-off where the legs are strongest (docs/design.md).
    takeoff: TakeoffRule = field(
        default_factory=lambda: TakeoffRule(theta_deg=2.0, thetad_deg_s=-20.0, Ldd=40.0))

    def wslip_params(self):
        """The robot's W-SLIP parameters under this config's crouch and margins."""
        return robot_wslip_params(min_leg_length=self.min_leg_length,
                                  force_margin=self.leg_force_margin,
                                  torque_margin=self.wheel_torque_margin)

    def takeoff_rule(self) -> TakeoffRule:
        """The take-off rule with this config's deepest crouch."""
        return dataclasses.replace(self.takeoff, min_leg_length=self.min_leg_length)

    def apex_bound(self) -> float:
        """The highest CoM apex the leg-force energy bound allows [m] (the top of
        the allowed apex range; the planner's reach is lower)."""
        return max_apex_height(self.wslip_params(), self.takeoff_rule())

    def validate(self, path: str) -> None:
        prefix = f"{path}." if path else ""
        if self.approach_time > self.switcher.jump_start_time - 0.2:
            raise ConfigError(
                f"{prefix}approach_time: must end at least 0.2 s before switcher.jump_start_time "
                f"({self.switcher.jump_start_time:g} s); got {self.approach_time:g}")
        self.perturbations.check_station(self.station, f"{prefix}perturbations")
        for name in ("imu", "encoders"):
            device = getattr(self.sensors, name)
            period = self.estimator.period
            if abs(device.fifo * device.period - period) > 1e-9 * period:
                raise ConfigError(
                    f"{prefix}sensors.{name}.fifo: the estimator reads the samples of its "
                    f"period, estimator.period / sensors.{name}.period = "
                    f"{period / device.period:g}; got {device.fifo}")
        self.check_request(prefix=prefix)

    def check_request(self, *, prefix: str = "", apex_name: str | None = None,
                      speed_name: str | None = None, slope_name: str | None = None) -> None:
        """Raise ConfigError (one line, naming the field or flag and its allowed
        range) if the jump asked for is beyond the robot: an apex the leg
        force cannot reach, a speed the wheels cannot reach or hold, or a
        slope the friction cannot hold. The names default to ``prefix`` +
        the field's name; an app passes its flags' names."""
        apex_name = apex_name or f"{prefix}apex"
        speed_name = speed_name or f"{prefix}speed"
        slope_name = slope_name or f"{prefix}station.terrain.slope_deg"
        params = self.wslip_params()
        bounds = field_bounds(JumpConfig, "speed")
        lo, hi = bounds["lo"], bounds["hi"]
        # The wheels' speed limit (URDF <limit velocity>) at the commanded speed.
        omega_max = wheel_speed_limit()
        top = omega_max * params.wheel_radius
        if abs(self.speed) > top:
            raise ConfigError(f"{speed_name}: {self.speed:g} m/s is beyond the wheels' "
                              f"{omega_max:g} rad/s x {params.wheel_radius:g} m = "
                              f"{top:g} m/s; allowed range [{lo:g}, {hi:g}]")
        if not lo <= self.speed <= hi:
            raise ConfigError(f"{speed_name}: {self.speed:g} is outside the allowed range "
                              f"[{lo:g}, {hi:g}]")
        # The approach ramp (half a cosine, peak acceleration pi/2 v / T) needs
        # a wheel torque M a r; the TV-LQR keeps wheel_torque_margin for feedback.
        budget = params.wheel_torque_max
        need = params.M * 0.5 * math.pi * abs(self.speed) / self.approach_time * params.wheel_radius
        if need > budget:
            v_max = budget * self.approach_time / (params.M * 0.5 * math.pi * params.wheel_radius)
            raise ConfigError(
                f"{speed_name}: {self.speed:g} m/s within approach_time {self.approach_time:g} s "
                f"needs {need:.1f} N m of wheel torque, beyond the wheels' {budget:.1f} N m "
                f"(10 N m each, less wheel_torque_margin); allowed |speed| <= {v_max:.2f} m/s "
                f"for this approach_time")
        rule = self.takeoff_rule()
        try:
            takeoff_state(params, self.apex, self.speed, rule)
        except InfeasibleTargetError as e:
            top_apex = max_apex_height(params, rule)
            low = takeoff_com_height(params, params.L0, 0.0)
            why = {"apex_below_takeoff": "not above the take-off CoM height",
                   "leg_force": "leg force limit"}.get(e.limit, f"{e.limit} limit")
            raise ConfigError(f"{apex_name}: {self.apex:g} m cannot be reached ({why}); "
                              f"allowed range ({low:.2f}, {top_apex:.3f}] m (the leg-force "
                              f"energy bound; above the take-off planner's reach a jump is "
                              f"capped there, with a note)") from None
        terrain = self.station.terrain
        if terrain.kind == "slope":
            check_slope_friction(terrain.slope_deg, self.perturbations.wheel_friction,
                                 name=slope_name,
                                 friction_name=f"{prefix}perturbations.wheel_friction")


def check_slope_friction(slope_deg: float, mu: float, *, name: str, friction_name: str) -> None:
    """Raise ConfigError (naming ``name``) unless friction ``mu`` holds a
    ``slope_deg`` slope: standing (and braking) on it needs tan|slope| <= mu;
    the wheel torque then holds the robot against rolling."""
    need = math.tan(math.radians(abs(slope_deg)))
    if need > mu:
        limit = math.degrees(math.atan(mu))
        raise ConfigError(
            f"{name}: a {slope_deg:g} deg slope needs a friction coefficient of at least "
            f"{need:.3f}, the wheels have {mu:g} ({friction_name}); allowed |slope| <= "
            f"{limit:.1f} deg")


def load_app_config(schema, args=None, *, defaults=None):
    """Load ``schema`` from ``args.config`` and ``args.config_text`` (either may be None)."""
    path = getattr(args, "config", None) if args is not None else None
    text = getattr(args, "config_text", None) if args is not None else None
    return load_config(schema, path=path, text=text, defaults=defaults)
