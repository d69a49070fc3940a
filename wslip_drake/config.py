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

from wslip_drake.config_loader import ConfigError, bounded, load_config
from wslip_drake.control.observers import SuperTwistingGains
from wslip_drake.control.task_space import TaskSpaceConfig
from wslip_drake.control.tvlqr import TvlqrConfig
from wslip_drake.perturbations import PerturbationConfig
from wslip_drake.phase_switcher import PhaseSwitcherConfig
from wslip_drake.projection import TiltFilterConfig
from wslip_drake.robot_wslip import robot_wslip_params, wheel_speed_limit
from wslip_drake.safety import FaultConfig
from wslip_drake.station import StationConfig
from wslip_drake.wslip.flight_planner import FlightPlannerConfig
from wslip_drake.wslip.stance_planner import StancePlannerConfig
from wslip_drake.wslip.targets import (
    InfeasibleTargetError,
    TakeoffRule,
    max_apex_height,
    takeoff_state,
)

__all__ = ["ConfigError", "ControllerConfig", "JumpConfig", "ViewRobotConfig",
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
    duration: float = bounded(6.0, 0.0, 120.0)
    # Forward speed commanded in the rolling part of the demo [m/s].
    speed: float = bounded(0.5, -1.5, 1.5)
    # Yaw rate commanded in the turning part of the demo [rad/s].
    yaw_rate: float = bounded(0.5, -2.0, 2.0)


def _jump_controllers() -> ControllerConfig:
    config = ControllerConfig()
    config.tvlqr.compensate_unmatched = False
    # In flight the wheels steer the leg tilt to upright at touchdown (reaction
    # wheels, task_space "Flight tilt by the wheels"): the torso held level
    # cannot (the hips move theta by ~0.05 rad per rad of torso pitch), and
    # the take-off leaves up to 1 kg m^2/s of angular momentum that tips the
    # legs by up to 40 deg over a 0.7 s flight. Measured: 1.2 m at 1.0 m/s
    # touched down at +13.6 deg and fell without it, at -0.2 deg with it.
    config.task_space.flight_wheel_tilt = True
    # Traction: the TV-LQR's wheel torques are capped at 6 N m each (the motors
    # give 10). Ground friction, not the motor, limits a wheel: mu N r with
    # mu >= 0.5 (issue 6's range) and the ~150 N per-wheel load of a landing
    # is 6 N m (standing, 62 N: 2.5 N m). Torque beyond it spins the wheel
    # instead of pushing the robot, and the wheels' stored spin then throws
    # the tilt the other way. Measured (friction 0.57, tilt noise 0.5 deg,
    # 2 ms latency, seed 1; touchdown at -10.6 deg): with 10 N m the wheels sat
    # at -10 N m for 0.4 s of the landing and spun up to 819 rad/s (the motors'
    # limit is 60; the axle moved at 2 m/s), the tilt swung from -33 to +47 deg
    # and the robot fell; with 6 N m (and 5) it lands (max tilt 18.8 deg, 14.7
    # at 5; wheels <= 101 rad/s) and balances; with 7 it still falls. Monte
    # Carlo, 10 runs per condition (observers on/off): torso mass 100/90%,
    # friction/noise/latency 100/100% (with 10 N m: 100/90%, 90/100%); the
    # paper's five jumps keep their apexes to 1 mm. The flight's
    # reaction-wheel torques (task_space, no ground) keep the 10 N m.
    config.tvlqr.wheel_torque_limit = 6.0
    return config


@dataclass
class JumpConfig:
    """``apps/jump.py``: drive up to speed, jump, land, balance."""

    # Desired whole-body CoM apex above the take-off ground [m]. Its allowed
    # range follows from the robot's limits (check_request names it).
    apex: float = 1.0
    # Forward speed at take-off (the CoM's horizontal speed) and after landing
    # [m/s]. The range is the one the jump was tested over (the paper's
    # fastest jump is 1.5 m/s); check_request also checks it against what the
    # wheels can do (their speed limit and the approach ramp's torque).
    speed: float = bounded(0.5, -1.5, 1.5)
    # Duration of the speed ramp from rest to ``speed`` before the jump [s].
    approach_time: float = bounded(1.0, 0.1, 20.0)
    # Simulated time after the estimated touchdown [s]; success is judged 2 s after it.
    balance_after: float = bounded(2.0, 2.0, 30.0)
    # Deepest crouch the planners may use [m] (W-SLIP leg length); it overrides
    # stance_planner.min_leg_length and takeoff.min_leg_length. 0.40 m, 1.5 cm
    # above the knee stop (L = 0.385 m): the longer push is what the 1.4 m
    # jump needs. From rest the stance planner reaches a template apex of
    # 1.04 m with 0.45 m and 10% force margins (robot: 1.21 m), 1.15 m with
    # 0.40 m and the margins below (robot: 1.34 m).
    min_leg_length: float = bounded(0.40, 0.38, 0.7)
    # Whole-body/W-SLIP mismatch correction. The robot's CoM apex a_r comes out
    # as apex_fit_offset + apex_fit_slope * a_t for a template (W-SLIP) apex
    # target a_t, so the planners aim at a_t = (apex - offset) / slope. Fitted
    # by least squares on jumps that are not the paper's cases, by
    # apps/fit_apex_correction.py (template 0.85 m at 1.5 m/s, 0.9 m at 0 and
    # 0.5 m/s, 1.0 m at 0, 0.5 and 1.0 m/s, 1.08 m at 0.5 m/s: robot 0.909,
    # 0.985, 0.985, 1.148, 1.148, 1.148, 1.270 m; residuals < 3.0 mm; with
    # this file's other defaults). Refitted when the station's plant step
    # became a discrete update (one sample per tick, 1 ms more latency): the
    # previous (-0.418, 1.553) then left residuals up to 13 mm. The robot
    # over-jumps the template: its legs overshoot the planned take-off Ldot.
    # A request beyond the stance planner's reach is capped there (the jump
    # diagram), so it comes out lower. (0, 1) turns the correction off.
    apex_fit_offset: float = bounded(-0.442, -2.0, 2.0)
    # See apex_fit_offset.
    apex_fit_slope: float = bounded(1.588, 0.1, 10.0)
    # Fraction of the robot's leg force kept for the controllers' feedback.
    # 5% (and the stance planner's own 3% on top): the 1.4 m jump from rest
    # reaches 1.338 m (5% and 5%: 1.324 m; 10% and 10%: 1.27 m); the lower
    # jumps stay below the limit anyway.
    leg_force_margin: float = bounded(0.05, 0.0, 0.9)
    # Fraction of the wheel torque (2 x 10 N m) kept for the TV-LQR's feedback.
    wheel_torque_margin: float = bounded(0.2, 0.0, 0.9)
    # The simulated robot and terrain.
    station: StationConfig = field(default_factory=StationConfig)
    # The tracking controllers. The TV-LQR's steady-lean compensation of
    # unmatched disturbances is off here: in a jump D_w is dominated by the
    # push's and the landing's transients, and leaning against them lost the
    # landing (1.0 m at 0.5 m/s: success without it, a fall with it).
    controllers: ControllerConfig = field(default_factory=lambda: _jump_controllers())
    # The stance planner (take-off and landing); its force margin is 3% (see
    # leg_force_margin).
    stance_planner: StancePlannerConfig = field(
        default_factory=lambda: StancePlannerConfig(force_margin=0.03))
    # The flight planner. L_max stays 5 cm short of Nezha's straight leg (W-SLIP
    # L 0.891 m): the leg still extends at take-off, and a knee driven into its
    # stop kicks the torso. L_des 0.78 m (the planner's default 0.5 m retracts
    # the legs at the apex): long legs keep the flight tilt inertia I(L) high
    # (1.5 kg m^2 at 0.78 m against 0.6 at 0.47 m), so a take-off angular
    # momentum the wheels cannot absorb (they hold ~0.38 kg m^2/s at their
    # 60 rad/s) tips the legs about half as far by touchdown. A torso heavier
    # or lighter than modelled leaves one: 1.0 m at 0.5 m/s with the torso
    # mass x1.2, H = -0.79 kg m^2/s at take-off (nominal -0.15), touched down
    # at -13.5 deg with L_des 0.5; with 0.78 the jump lands (max tilt 14.7 deg,
    # with the TV-LQR's balance gain from touchdown). The wheels stay >= 0.25 m
    # up at the apex; the CoM path and so the apex do not depend on it.
    flight_planner: FlightPlannerConfig = field(
        default_factory=lambda: FlightPlannerConfig(L_max=0.84, L_des=0.78))
    # Perturbations of the simulated plant, sensing and actuation only (the
    # controllers keep the nominal model); the defaults perturb nothing.
    perturbations: PerturbationConfig = field(default_factory=PerturbationConfig)
    # The robot's estimator: a complementary filter on the sensed tilt that
    # every planner and controller reads (projection.TiltFilter).
    tilt_filter: TiltFilterConfig = field(default_factory=TiltFilterConfig)
    # Runtime faults: the ranges of plausible estimates (beyond them the
    # controllers go to the safe balance mode) and, for tests, injected
    # stance-planner failures (off by default).
    faults: FaultConfig = field(default_factory=FaultConfig)
    # The phase switcher; its jump_start_time and takeoff_horizon set the jump's timing.
    switcher: PhaseSwitcherConfig = field(
        default_factory=lambda: PhaseSwitcherConfig(jump_start_time=1.5))
    # How the take-off state follows from apex and speed (paper: 0.79 m, 5 deg,
    # -9.91 deg/s). For the robot 2 deg and -20 deg/s, chosen for its angular
    # momentum H about the CoM at take-off, which tips the legs in flight
    # (torso held level) by about H T_f / 0.9 kg m^2 and which the wheels can
    # absorb only up to ~0.4 kg m^2/s (flight tilt by the wheels). The push's
    # last ~30 ms (leg force ~500 N) act behind the CoM by m_b/M L sin(theta_TO):
    # measured from rest at a 1.27 m apex, H = +0.99 at 5 deg, -0.14 at 2 deg,
    # -0.47 at 0 deg (-40 deg/s). The rate then centres H on non-paper jumps
    # (0.9 m at 0 and 1.0 m/s, 1.1 and 1.3 m at 0.5 m/s, wheels off): at
    # -40 deg/s H = -0.43 to -0.21 (touchdown -19 to -9 deg), at -20 deg/s
    # -0.24 to +0.07 (-8.6 to +4.9 deg).
    takeoff: TakeoffRule = field(
        default_factory=lambda: TakeoffRule(theta_deg=2.0, thetad_deg_s=-20.0))

    def template_apex(self, apex: float | None = None) -> float:
        """The W-SLIP apex the planners aim at for a robot apex (default ``apex``)."""
        apex = self.apex if apex is None else apex
        return (apex - self.apex_fit_offset) / self.apex_fit_slope

    def robot_apex(self, template_apex: float) -> float:
        """The robot apex the correction predicts for a W-SLIP apex."""
        return self.apex_fit_offset + self.apex_fit_slope * template_apex

    def validate(self, path: str) -> None:
        prefix = f"{path}." if path else ""
        if self.approach_time > self.switcher.jump_start_time - 0.2:
            raise ConfigError(
                f"{prefix}approach_time: must end at least 0.2 s before switcher.jump_start_time "
                f"({self.switcher.jump_start_time:g} s); got {self.approach_time:g}")
        self.perturbations.check_station(self.station, f"{prefix}perturbations")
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
        params = robot_wslip_params(min_leg_length=self.min_leg_length,
                                    force_margin=self.leg_force_margin,
                                    torque_margin=self.wheel_torque_margin)
        lo, hi = field_range(JumpConfig, "speed")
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
        rule = dataclasses.replace(self.takeoff, min_leg_length=self.min_leg_length)
        try:
            takeoff_state(params, self.template_apex(), self.speed, rule)
        except InfeasibleTargetError as e:
            top_apex = self.robot_apex(max_apex_height(params, rule))
            low = self.robot_apex(params.wheel_radius + params.m_b / params.M * params.L0)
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


def field_range(schema, name: str) -> tuple:
    """The (lo, hi) of a ``bounded`` field of ``schema``."""
    (f,) = [f for f in dataclasses.fields(schema) if f.name == name]
    return f.metadata["lo"], f.metadata["hi"]


def load_app_config(schema, args=None, *, defaults=None):
    """Load ``schema`` from ``args.config`` and ``args.config_text`` (either may be None)."""
    path = getattr(args, "config", None) if args is not None else None
    text = getattr(args, "config_text", None) if args is not None else None
    return load_config(schema, path=path, text=text, defaults=defaults)
