"""The jump (paper Fig. control framework): plan, build, run.

:func:`plan_jump` does the planning that comes before the diagram (the
feasibility checks, the take-off target capped at the stance planner's reach,
the approach and balance references); :func:`make_jump_diagram` only wires
the systems; :func:`simulate_jump` runs it and returns a :class:`JumpLog`
(judged by :mod:`.jump_summary`).
"""

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import validate as validate_config
from wslip_drake.control.protective import ProtectiveStop
from wslip_drake.control.references import (
    TrackingReference,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.diagrams import (
    LiveCommands,
    add_live_commands,
    add_sensed_station,
    add_stance_controllers,
    add_tilt_filter,
)
from wslip_drake.logging import (
    LOG_PERIOD,
    ContactMonitor,
    PlanRecord,
    ReferenceSampler,
    add_loggers,
    read_logs,
    seed_log_samples,
)
from wslip_drake.payload import PayloadEstimator, nominal_standing_load
from wslip_drake.perturbations import (
    add_actuation_delay,
    add_sensors,
    add_torso_push,
    apply_plant_perturbations,
)
from wslip_drake.projection import StateProjection, WheelLoadEstimator, standing_leg_length
from wslip_drake.robot_wslip import nezha_plant
from wslip_drake.safety import SafetyMonitor
from wslip_drake.scenarios.jump_summary import FALL_TILT_DEG
from wslip_drake.sensors import SENSOR_DEVICES
from wslip_drake.station import BASE_BODY, nezha_instance
from wslip_drake.switching import (
    JumpRequest,
    JumpRequestSchedule,
    PhaseSwitcher,
    PhaseSwitcherConfig,
    ReferenceSelector,
    StanceTargetSelector,
)
from wslip_drake.terrain import terrain_height
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording
from wslip_drake.wslip.flight_planner import FlightPlannerSystem
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import StancePlan, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerConfig
from wslip_drake.wslip.stance_planner_system import StancePlannerSystem
from wslip_drake.wslip.targets import (
    TakeoffRule,
    landing_target,
    reachable_takeoff_target,
    takeoff_state,
    template_com_vz,
)


@dataclass
class JumpPlan:
    """What the jump diagram is built from: everything decided before wiring."""

    # W-SLIP parameters with the robot's masses and limits (what the planners use).
    params: WslipParams
    # The stance planner's configuration (its min_leg_length and horizons set).
    stance_config: StancePlannerConfig
    # The phase switcher's configuration (its landing_duration set).
    switcher_config: PhaseSwitcherConfig
    # The take-off target (absolute time) the stance planner aims at.
    takeoff_target: StanceTarget
    # The standing leg length of the start pose [m].
    standing_leg_length: float
    # The speed ramp up to the jump start, and the balance after landing.
    approach: TrackingReference
    after: TrackingReference
    # Simulated time the jump needs: approach, take-off, a generous flight
    # bound, landing and the balance check [s].
    duration: float
    # The commanded speed at take-off and after landing [m/s].
    speed: float
    # The CoM apex the W-SLIP take-off target aims at [m]: the request, or
    # less if the request is beyond the stance planner's reach from the jump
    # start.
    planned_apex: float = math.nan
    # None, or the limit that capped the request ("leg_force", "wheel_torque",
    # "normal_force" or "planner"): see planned_apex.
    capped_by: str | None = None
    # The wheel load estimator's reading for the nominal robot standing [N]
    # (the payload estimate's reference).
    nominal_load: float = math.nan
    # The apex the plan was made for (the config's request) [m].
    requested_apex: float = math.nan
    # The jumps asked for, in order (default: one at the switcher's jump_start_time).
    requests: tuple = ()
    # How the take-off state follows from apex and speed (for other apexes).
    takeoff_rule: TakeoffRule | None = None
    # The W-SLIP state at the jump start, relative to its x (rolling at speed).
    start_state: np.ndarray | None = None
    # Take-off targets of other apexes and speeds ((apex, speed) -> target).
    _other_targets: dict = field(default_factory=dict, repr=False, compare=False)

    def takeoff_target_for(self, t_jump: float, apex: float = math.nan,
                           speed: float = math.nan) -> StanceTarget:
        """The take-off target of a jump started at ``t_jump`` asking for
        ``apex`` (NaN: the planned apex) at ``speed`` (NaN: the planned speed),
        capped at the planner's reach (planned on first use, then cached)."""
        horizon = self.stance_config.takeoff_horizon
        start = self.switcher_config.jump_start_time
        apex = self.requested_apex if math.isnan(apex) else apex
        speed = self.speed if math.isnan(speed) else speed
        if apex == self.requested_apex and speed == self.speed:
            target = self.takeoff_target
        else:
            key = (apex, speed)
            if key not in self._other_targets:
                start_state = self.start_state.copy()
                start_state[4] = speed
                planner = cached_stance_planner(self.params, self.stance_config)
                self._other_targets[key] = reachable_takeoff_target(
                    self.params, planner, apex, speed, start + horizon, self.takeoff_rule,
                    horizon=horizon, t_start=start, start_state=start_state).target
            target = self._other_targets[key]
        return dataclasses.replace(target, t_end=t_jump + horizon)

    def landing_target(self, t_touchdown: float, speed: float = math.nan) -> StanceTarget:
        """The landing stance's target for a touchdown at ``t_touchdown``,
        rolling on at ``speed`` (NaN: the planned speed)."""
        return landing_target(self.params, self.speed if math.isnan(speed) else speed,
                              t_touchdown + self.stance_config.landing_horizon,
                              self.standing_leg_length)

    def cap_note(self, requested_apex: float) -> str | None:
        """One line saying that, and why, the jump aims lower than asked (or None)."""
        if self.capped_by is None:
            return None
        limit = self.capped_by.replace("_", " ")
        return (f"note: a {requested_apex:g} m apex is beyond what the take-off planner "
                f"reaches from the jump start ({limit} limit); aiming at "
                f"{self.planned_apex:.3f} m")


_PLANNERS: dict = {}


def cached_stance_planner(params: WslipParams, stance_config: StancePlannerConfig) -> StancePlanner:
    """A stance planner per (parameters, config), built once (its set-up is
    most of a take-off plan's cost)."""
    key = repr((params, stance_config))
    if key not in _PLANNERS:
        if len(_PLANNERS) > 4:
            _PLANNERS.clear()
        _PLANNERS[key] = StancePlanner(params, stance_config)
    return _PLANNERS[key]


def jump_stance_config(config: JumpConfig) -> StancePlannerConfig:
    """The stance planner's configuration in a jump: the config's crouch and
    the switcher's take-off horizon."""
    return dataclasses.replace(config.stance_planner, min_leg_length=config.min_leg_length,
                               takeoff_horizon=config.switcher.takeoff_horizon)


def jump_start_state(config: JumpConfig, params: WslipParams) -> np.ndarray:
    """The W-SLIP state at a jump's start, relative to its x: rolling at the
    commanded speed at the standing leg length."""
    return np.array([0.0, params.wheel_radius, standing_leg_length(config.station), 0.0,
                     config.speed, 0.0, 0.0, 0.0])


def plan_jump(config: JumpConfig, requests=None) -> JumpPlan:
    """Check the request and plan what the diagram needs (nothing is built).

    ``requests``: the :class:`JumpRequest` s in order (default: one at the
    switcher's ``jump_start_time``).

    Raises ConfigError (one line) for out-of-range fields and requests beyond
    the robot, and ``targets.InfeasibleTargetError`` (naming the limit) if
    the jump cannot be planned within the robot's limits. A request within
    the (necessary) energy bound but beyond what the stance planner reaches
    from the jump start is capped at the planner's reach
    (:func:`~wslip_drake.wslip.targets.reachable_takeoff_target`): the jump is
    then lower than asked, and :meth:`JumpPlan.cap_note` says so.
    """
    validate_config(config)  # ranges and check_request: one-line ConfigErrors
    c = config
    params = c.wslip_params()
    switcher = c.switcher
    stance_config = jump_stance_config(c)
    rule = c.takeoff_rule()
    L_stand = standing_leg_length(c.station)
    start_state = jump_start_state(c, params)
    takeoff = reachable_takeoff_target(
        params, StancePlanner(params, stance_config), c.apex, c.speed,
        switcher.takeoff_time, rule, horizon=switcher.takeoff_horizon,
        t_start=switcher.jump_start_time, start_state=start_state)
    landing_target(params, c.speed, 0.0, L_stand)  # raises if it cannot stand there
    t_ramp = np.linspace(0.0, c.approach_time, 11)
    ramp = 0.5 * (1 - np.cos(np.pi * t_ramp / c.approach_time))  # smooth 0 -> 1
    approach = reference_from_samples(
        np.append(t_ramp, switcher.jump_start_time),
        leg_length=np.full(12, L_stand), forward_speed=c.speed * np.append(ramp, 1.0),
        version=0)
    after = constant_reference(leg_length=L_stand, forward_speed=c.speed, version=1)
    requests = tuple(requests) if requests is not None else (
        JumpRequest(at_time=switcher.jump_start_time),)
    duration = _duration(requests, c, stance_config.landing_horizon)
    return JumpPlan(
        params=params, stance_config=stance_config,
        switcher_config=dataclasses.replace(
            switcher, landing_duration=stance_config.landing_horizon),
        takeoff_target=takeoff.target, standing_leg_length=L_stand, approach=approach,
        after=after, duration=duration, speed=c.speed,
        planned_apex=takeoff.template_apex, capped_by=takeoff.capped_by,
        nominal_load=_nominal_load(c.station) if c.payload_estimator.enabled else math.nan,
        requests=requests,
        requested_apex=c.apex, takeoff_rule=rule, start_state=start_state)


def _duration(requests, config: JumpConfig, landing_horizon: float) -> float:
    """Simulated time the requests need [s]: to each jump start (a request
    by position: at the commanded speed, plus 1 s for the approach's lag),
    take-off, a generous flight bound, landing; then the balance check."""
    s, v = config.switcher, abs(config.speed)
    t, x = 0.0, 0.0
    for r in requests:
        if math.isfinite(r.at_time):
            t = max(t, r.at_time)
        else:
            t = max(t, 0.5 * config.approach_time + 1.0) + max(r.at_x - x, 0.0) / max(v, 0.1)
            x = r.at_x
        t += s.takeoff_horizon + s.takeoff_window + 1.5 + landing_horizon
    return t + config.balance_after


def _nominal_load(station) -> float:
    """payload.nominal_standing_load of the station's robot (its own plant)."""
    return nominal_standing_load(nezha_plant(station.model), station)


@dataclass
class JumpDiagram:
    """The jump diagram and the plan it was built from."""

    # The Drake diagram.
    diagram: Diagram
    # The plan (take-off target, references, duration, apex cap).
    plan: JumpPlan

    # Shorthands of the plan's fields.
    @property
    def params(self) -> WslipParams:
        return self.plan.params

    @property
    def takeoff_target(self) -> StanceTarget:
        return self.plan.takeoff_target

    @property
    def standing_leg_length(self) -> float:
        return self.plan.standing_leg_length

    @property
    def duration(self) -> float:
        return self.plan.duration

    @property
    def planned_apex(self) -> float:
        return self.plan.planned_apex

    @property
    def capped_by(self) -> str | None:
        return self.plan.capped_by

    def cap_note(self, requested_apex: float) -> str | None:
        return self.plan.cap_note(requested_apex)


def _one_step_after(period: float, time_step: float) -> tuple[float | None, float]:
    """(period, offset) of a check one plant step after each tick of a
    ``period`` system; (None, 0) (every step) unless ``period`` is a whole
    number of steps."""
    steps = period / time_step
    if abs(steps - round(steps)) > 1e-9 * steps:
        return None, 0.0
    return period, time_step if round(steps) > 1 else 0.0


def make_jump_diagram(config: JumpConfig, *, meshcat=None, log: bool = False,
                      plan: JumpPlan | None = None, commands: LiveCommands | None = None,
                      log_period: float = LOG_PERIOD) -> JumpDiagram:
    """station -> projection -> phase switcher, stance planner (25 Hz), flight
    planner (once) -> reference selector -> controllers (500 Hz) -> station.

    ``plan``: :func:`plan_jump`'s result for ``config`` (computed here if
    None). With ``log``, adds the loggers of :mod:`wslip_drake.logging`
    (every ``log_period``).

    ``commands``: live drive and jump commands
    (:func:`~wslip_drake.diagrams.add_live_commands`) instead of the plan's
    scripted requests ("jump_requests").

    With ``config.estimator.enabled`` the robot senses itself: the station's
    IMU and encoders feed the "state_estimator", whose estimate the
    "projection" and every planner and controller read; the station's truth
    feeds only the sensors, "truth_projection" (the loggers' wslip, twip and
    com states), the "truth_torso_push" and "truth_contact_monitor"
    (:func:`~wslip_drake.diagrams.add_sensed_station`).

    ``config.perturbations`` changes the simulation only: the wheels'
    friction, a "sensors" system between the projection and every consumer
    of the projected state (the loggers keep the projection's ground truth),
    an "actuation_delay" between the actuation mux and the station, and a
    "truth_torso_push" on the station's ``applied_spatial_force`` (then not
    exported). The torso's mass and CoM are set on the simulation context
    (``apply_plant_perturbations``, done by :func:`simulate_jump`).

    Runtime faults (``config.faults``): a "safety_monitor" checks the sensed
    states and the observers' estimates; the switcher reads it and the
    stance planner's ``status``; its ``fallback`` and ``safe_mode`` go to the
    reference selector, the controllers and the observers' ``reset``.
    """
    plan = plan if plan is not None else plan_jump(config)
    c, perturbations = config, config.perturbations
    builder = DiagramBuilder()
    sensing = add_sensed_station(builder, c.station, c.sensors, c.estimator, meshcat=meshcat,
                                 wheel_friction=perturbations.wheel_friction)
    station, plant, projection = sensing.station, sensing.plant, sensing.projection
    switcher = builder.AddNamedSystem("phase_switcher", PhaseSwitcher(plan.switcher_config))
    if sensing.estimator is not None:
        builder.Connect(switcher.get_phase_index_output_port(),
                        sensing.estimator.get_phase_index_input_port())
    load = builder.AddNamedSystem("wheel_load_estimator", WheelLoadEstimator(plant))
    targets = builder.AddNamedSystem(
        "stance_target_selector", StanceTargetSelector(plan.takeoff_target_for,
                                                       plan.landing_target))
    # The planners' inputs come from the switcher's state, which changes only
    # at its ticks: they check for a change one plant step after each tick.
    check = _one_step_after(plan.switcher_config.period, c.station.time_step)
    window = c.faults.planner_failure_window  # (injected failures, for tests)
    stance = builder.AddNamedSystem("stance_planner", StancePlannerSystem(
        plan.params, plan.stance_config, fail_from=window[0] if window else None,
        fail_until=window[1] if window else math.inf, publish_failed_attempts=False,
        target_check_period=check[0], target_check_offset=check[1]))
    flight = builder.AddNamedSystem("flight_planner", FlightPlannerSystem(
        plan.params, c.flight_planner, terrain=lambda x: terrain_height(c.station, x),
        latch_period=check[0], latch_offset=check[1]))
    selector = builder.AddNamedSystem("reference_selector", ReferenceSelector(
        plan.approach, plan.after, math.radians(c.landing_tilt_deg),
        standing_leg_length=plan.standing_leg_length,
        fallback_duration=plan.switcher_config.fallback_duration))
    safety = builder.AddNamedSystem("safety_monitor", SafetyMonitor(c.faults))

    # What the planners, switcher and controllers sense: the projection's
    # ports (with the weighed torso mass, when estimated), through the sensor
    # perturbations and the tilt filter.
    measured = projection
    if c.payload_estimator.enabled:
        measured = builder.AddNamedSystem("estimated_projection", StateProjection(plant, c.station))
        builder.Connect(sensing.state, measured.GetInputPort("plant_state"))
        # The window ends at the first jump's start: its time when it is scheduled,
        # else the switcher's record of it (a jump requested by position).
        t_first = plan.requests[0].at_time if plan.requests else math.nan
        payload = builder.AddNamedSystem("payload_estimator", PayloadEstimator(
            plant, c.payload_estimator, t_end=t_first if math.isfinite(t_first) else None,
            nominal_load=plan.nominal_load))
        if not math.isfinite(t_first):
            builder.Connect(switcher.get_event_times_output_port(),
                            payload.get_event_times_input_port())
        builder.Connect(load.GetOutputPort("wheel_load"), payload.get_wheel_load_input_port())
        builder.Connect(payload.get_torso_mass_output_port(),
                        measured.get_torso_mass_input_port())
    sensed = add_tilt_filter(builder, add_sensors(builder, measured, perturbations),
                             c.tilt_filter)
    builder.Connect(sensed.wslip_state, switcher.GetInputPort("wslip_state"))
    live_ports = {}
    # The estimate's projection, logged beside the truth's.
    estimate_ports = {} if sensing.estimator is None else {
        "estimated_state": sensing.state, **{
            f"estimated_{name}": projection.GetOutputPort(name)
            for name in ("wslip_state", "twip_state", "com_state")}}
    if commands is None:
        requests = builder.AddNamedSystem("jump_requests", JumpRequestSchedule(
            plan.requests, period=plan.switcher_config.period))
        builder.Connect(sensed.wslip_state, requests.get_wslip_state_input_port())
        builder.Connect(requests.get_jump_request_output_port(),
                        switcher.get_jump_request_input_port())
    else:
        live_ports = add_live_commands(
            builder, commands, leg_length=plan.standing_leg_length, switcher=switcher,
            selector=selector, targets=targets, sensed=sensed,
            heading=projection.GetOutputPort("heading"))
    builder.Connect(switcher.get_jump_output_port(), targets.get_jump_input_port())
    builder.Connect(sensed.wslip_state, stance.GetInputPort("wslip_state"))
    builder.Connect(sensed.wslip_state, safety.GetInputPort("wslip_state"))
    builder.Connect(sensed.twip_state, safety.GetInputPort("twip_state"))
    builder.Connect(sensing.state, load.GetInputPort("plant_state"))
    builder.Connect(load.GetOutputPort("wheel_load"), switcher.GetInputPort("wheel_load"))
    if sensing.estimator is not None:
        builder.Connect(load.GetOutputPort("wheel_load"),
                        sensing.estimator.get_wheel_load_input_port())
    for port in ("phase", "event_times"):
        builder.Connect(switcher.GetOutputPort(port), targets.GetInputPort(port))
        builder.Connect(switcher.GetOutputPort(port), selector.GetInputPort(port))
    builder.Connect(targets.GetOutputPort("stance_target"), stance.GetInputPort("stance_target"))
    builder.Connect(switcher.GetOutputPort("takeoff_state"), flight.GetInputPort("takeoff_state"))
    builder.Connect(stance.GetOutputPort("stance_plan"), selector.GetInputPort("stance_plan"))
    builder.Connect(flight.GetOutputPort("flight_plan"), selector.GetInputPort("flight_plan"))
    builder.Connect(stance.GetOutputPort("status"), switcher.GetInputPort("planner_status"))
    builder.Connect(switcher.GetOutputPort("fallback"), selector.GetInputPort("fallback"))
    builder.Connect(safety.GetOutputPort("estimate_fault"),
                    switcher.GetInputPort("estimate_fault"))
    # The actuation path: mux -> protective stop -> (latency) -> station.
    stop = builder.AddNamedSystem("protective_stop", ProtectiveStop(plant, c.protective_stop))
    builder.Connect(stop.get_actuation_output_port(), add_actuation_delay(
        builder, station, perturbations, c.station.time_step))
    builder.Connect(sensing.state, stop.get_plant_state_input_port())
    builder.Connect(switcher.GetOutputPort("protective_stop"),
                    stop.get_protective_stop_input_port())
    controllers = add_stance_controllers(
        builder, station, sensed, selector.GetOutputPort("reference"), c.controllers,
        actuation_input=stop.get_actuation_input_port(), plant_state=sensing.state)
    actuation = stop.get_actuation_output_port()
    builder.Connect(actuation, load.GetInputPort("actuation"))
    safe_mode = switcher.GetOutputPort("safe_mode")
    for ctrl in (controllers.tvlqr, controllers.task_space):
        builder.Connect(safe_mode, ctrl.GetInputPort("safe_mode"))
    for name, obs in (("wheel_disturbance", controllers.twip_observer),
                      ("upper_body_disturbance", controllers.upper_body_observer)):
        if obs is not None:
            builder.Connect(safe_mode, obs.GetInputPort("reset"))
            builder.Connect(obs.GetOutputPort("disturbance"), safety.GetInputPort(name))

    # Ground truth (the truth projection's ports) and the switcher's records.
    truth = dict(
        state=station.GetOutputPort("state"),
        wslip_state=sensing.truth.GetOutputPort("wslip_state"),
        twip_state=sensing.truth.GetOutputPort("twip_state"),
        com_state=sensing.truth.GetOutputPort("com_state"),
        wheel_heights=sensing.truth.GetOutputPort("wheel_heights"),
        actuation=actuation, phase=switcher.GetOutputPort("phase_index"),
        wheel_load=load.GetOutputPort("wheel_load"))
    for name, port in truth.items():
        builder.ExportOutput(port, name)
    for name in ("event_times", "faults", "takeoff_state", "fault_times", "fallback",
                 "safe_mode", "protective_stop", "jump"):
        builder.ExportOutput(switcher.GetOutputPort(name), name)
    if sensing.estimator is not None:
        builder.ExportOutput(sensing.estimator.get_sensor_faults_output_port(),
                             "sensor_faults")
    builder.ExportOutput(selector.GetOutputPort("reference"), "reference")
    builder.ExportOutput(stance.GetOutputPort("stance_plan"), "stance_plan")
    builder.ExportOutput(flight.GetOutputPort("flight_plan"), "flight_plan")
    if add_torso_push(builder, station, perturbations) is None:
        builder.ExportInput(station.GetInputPort("applied_spatial_force"),
                            "applied_spatial_force")
    if log:
        sampler = builder.AddNamedSystem("reference_sampler", ReferenceSampler())
        builder.Connect(selector.GetOutputPort("reference"), sampler.get_input_port())
        record = builder.AddNamedSystem(
            "plan_record", PlanRecord(StancePlan.placeholder(plan.params)))
        builder.Connect(stance.GetOutputPort("stance_plan"), record.get_input_port())
        monitor = builder.AddNamedSystem("truth_contact_monitor", ContactMonitor(plant))
        builder.Connect(station.GetOutputPort("contact_results"), monitor.get_input_port())
        add_loggers(builder, dict(truth, reference=sampler.get_output_port(),
                                  contacts=monitor.get_output_port(),
                                  plans=record.get_output_port(),
                                  event_times=switcher.get_event_times_output_port(),
                                  jump=switcher.get_jump_output_port(), **live_ports,
                                  **estimate_ports),
                    log_period)
    diagram = builder.Build()
    diagram.set_name("jump")
    return JumpDiagram(diagram=diagram, plan=plan)


@dataclass
class JumpLog:
    """Everything a jump did, sampled every ``LOG_PERIOD`` (rows are channels)."""

    # Sample times [s].
    t: np.ndarray
    # Plant positions and velocities (rows follow position_names / velocity_names).
    q: np.ndarray
    v: np.ndarray
    # Commanded actuation in the station's actuator order [N m].
    u: np.ndarray
    # Phase index per sample (Phase values).
    phase: np.ndarray
    # W-SLIP state (x, z, L, theta, xdot, zdot, Ldot, thetadot).
    wslip: np.ndarray
    # T-WIP state (tilt, tilt_rate, forward_speed, yaw_rate).
    twip: np.ndarray
    # Whole-body CoM (x, y, z, xdot, ydot, zdot) in world.
    com: np.ndarray
    # Axle heights above the terrain (left, right) [m].
    wheel_heights: np.ndarray
    # Estimated wheel load [N].
    wheel_load: np.ndarray
    # Reference (L*, theta*, xdot*, tau_w*, Ldot*, Lddot*, thetadot*).
    reference: np.ndarray
    # (wheel, other) contact counts.
    contacts: np.ndarray
    # Stance plan records (t_start, solve ms, success, kind) at 25 Hz.
    plans: np.ndarray
    # (jump start, take-off, touchdown) times of the last jump from the switcher (NaN: none).
    event_times: np.ndarray
    # Fault bits (Fault).
    faults: int
    # Angular momentum about the CoM and the pitch axis at (take-off, touchdown) [kg m^2/s].
    pitch_momentum: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    # The apex the W-SLIP take-off target aimed at [m], and the limit that
    # capped it below the request (None: not capped).
    planned_apex: float = math.nan
    apex_capped_by: str | None = None
    # The target's Ldot [m/s] and W-SLIP CoM vertical speed [m/s] at take-off.
    planned_takeoff_ldot: float = math.nan
    planned_takeoff_com_vz: float = math.nan
    # The W-SLIP parameters the planners used (None: not a planned jump).
    params: WslipParams | None = None
    # First time of each fault of phase_switcher.FAULT_ORDER [s] (NaN: never).
    fault_times: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    # The switcher's fallback to BALANCE: (time [s], index of the Phase left), NaN: none.
    fallback: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    # Whether the safe balance mode was latched, and the SafetyMonitor bits
    # (safety.EstimateFault) that latched it.
    safe_mode: bool = False
    estimate_fault: int = 0
    # The sensed (tilt [deg], tilt rate [deg/s]) that latched the protective stop (None: not).
    protective_stop: tuple | None = None
    # The switcher's (jump start, take-off, touchdown) times per sample (3, n).
    event_log: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    # The switcher's (jumps started, refused, apex asked) per sample (3, n).
    jump_log: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    # Jump requests (jumps started, refused) at the end.
    requests: tuple = (0, 0)
    # Live drive commands (speed, yaw rate) per sample (2, n); None: not live.
    drive_log: np.ndarray | None = None
    # The estimator's projected state, as wslip, twip and com (None: the truth in the loop).
    estimated_wslip: np.ndarray | None = None
    estimated_twip: np.ndarray | None = None
    estimated_com: np.ndarray | None = None
    # The estimated plant state (rows as q then v), None: the truth in the loop.
    estimated_state: np.ndarray | None = None
    # The estimator's sensor faults at the end: bits of estimator.SENSOR_FAULTS,
    # then their first times [s] (None: no estimator).
    sensor_faults: np.ndarray | None = None
    # Plant coordinate names.
    position_names: list = field(default_factory=list)
    velocity_names: list = field(default_factory=list)
    # Wall-clock time of the simulation [s].
    wall_time: float = 0.0
    # Simulated time [s].
    sim_time: float = 0.0


def simulate_jump(config: JumpConfig, *, meshcat=None, realtime_rate: float = 0.0,
                  max_time: float | None = None, jump=None) -> JumpLog:
    """Build and run the jump; stop ``balance_after`` after touchdown, at a fall,
    or at ``max_time`` (default: the diagram's planned duration).

    ``jump``: a ``make_jump_diagram(config, meshcat=meshcat, log=True)`` built
    by the caller (e.g. to report ``jump.cap_note`` before anything moves)."""
    if jump is None:
        jump = make_jump_diagram(config, meshcat=meshcat, log=True)
    diagram = jump.diagram
    simulator = start_simulation(jump, config, meshcat=meshcat, realtime_rate=realtime_rate)
    context = simulator.get_mutable_context()
    t_max = max_time if max_time is not None else jump.duration
    events_port = diagram.GetOutputPort("event_times")
    jump_port = diagram.GetOutputPort("jump")
    n_requests = len(jump.plan.requests)
    wall = time.perf_counter()
    t = 0.0
    while t < t_max - 1e-9:
        t = min(t + 0.05, t_max)
        simulator.AdvanceTo(t)
        # Every request handled (jumped or refused), and the last jump balanced on.
        started, refused, _ = jump_port.Eval(context)
        t_td = events_port.Eval(context)[2]
        if (started + refused >= n_requests and not math.isnan(t_td)
                and t >= t_td + config.balance_after + 0.1):
            break
        if fallen(diagram, context):
            break
    return read_jump_log(jump, context, time.perf_counter() - wall, meshcat=meshcat)


def fallen(diagram, context) -> bool:
    """The robot's |tilt| is beyond FALL_TILT_DEG (the run stops there)."""
    return abs(math.degrees(diagram.GetOutputPort("twip_state").Eval(context)[0])) > FALL_TILT_DEG


def start_simulation(jump: JumpDiagram, config: JumpConfig, *, meshcat=None,
                     realtime_rate: float = 0.0) -> Simulator:
    """A simulator of ``jump``'s diagram with the plant perturbations set, the
    loggers seeded and (with ``meshcat``) the recording started."""
    simulator = Simulator(jump.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    # The simulated torso only: the controllers' own plant contexts stay nominal.
    apply_plant_perturbations(jump.diagram, context, config.perturbations)
    # The sensors' first samples (their initialization events), so the logs'
    # first estimate is a reading's; Initialize samples them again.
    for name in SENSOR_DEVICES:
        if jump.diagram.HasSubsystemNamed(name):
            device = jump.diagram.GetSubsystemByName(name)
            device.ExecuteInitializationEvents(device.GetMyMutableContextFromRoot(context))
    seed_log_samples(jump.diagram, context)
    visualizer = find_meshcat_visualizer(jump.diagram) if meshcat is not None else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=True)
    return simulator


def read_jump_log(jump: JumpDiagram, context, wall_time: float, *, meshcat=None) -> JumpLog:
    """The :class:`JumpLog` of a run of ``jump`` to ``context``'s time (and,
    with ``meshcat``, its recording published there)."""
    diagram = jump.diagram
    visualizer = find_meshcat_visualizer(diagram) if meshcat is not None else None
    if visualizer is not None:
        publish_recording(visualizer)
    events_port = diagram.GetOutputPort("event_times")
    jump_port = diagram.GetOutputPort("jump")
    logs = read_logs(diagram, context)
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    nq = plant.num_positions()
    state = logs["state"].data()
    return JumpLog(
        t=logs["state"].sample_times(), q=state[:nq], v=state[nq:],
        u=logs["actuation"].data(), phase=logs["phase"].data()[0],
        wslip=logs["wslip_state"].data(), twip=logs["twip_state"].data(),
        com=logs["com_state"].data(), wheel_heights=logs["wheel_heights"].data(),
        wheel_load=logs["wheel_load"].data()[0], reference=logs["reference"].data(),
        contacts=logs["contacts"].data(), plans=logs["plans"].data(),
        event_times=events_port.Eval(context).copy(),
        event_log=logs["event_times"].data(), jump_log=logs["jump"].data(),
        requests=tuple(int(n) for n in jump_port.Eval(context)[:2]),
        faults=int(diagram.GetOutputPort("faults").Eval(context)[0]),
        position_names=list(plant.GetPositionNames(add_model_instance_prefix=False)),
        velocity_names=list(plant.GetVelocityNames(add_model_instance_prefix=False)),
        wall_time=wall_time, sim_time=float(context.get_time()),
        planned_apex=jump.planned_apex, apex_capped_by=jump.capped_by,
        drive_log=logs["drive_command"].data() if "drive_command" in logs else None,
        sensor_faults=(diagram.GetOutputPort("sensor_faults").Eval(context).copy()
                       if diagram.HasOutputPort("sensor_faults") else None),
        **{f"estimated_{short}": logs[f"estimated_{name}"].data()
           for short, name in (("wslip", "wslip_state"), ("twip", "twip_state"),
                               ("com", "com_state"), ("state", "state"))
           if f"estimated_{name}" in logs},
        **_takeoff_plan_record(jump.plan),
        **_fault_record(diagram, context),
        pitch_momentum=_pitch_momentum(plant, plant.GetMyContextFromRoot(context),
                                       logs["state"].sample_times(), state,
                                       events_port.Eval(context)[1:3]),
    )


def _pitch_momentum(plant, plant_context, t, state, times) -> np.ndarray:
    """The robot's angular momentum about its CoM [kg m^2/s], about the
    heading's pitch axis (the world z cross the heading), at the logged samples
    nearest ``times`` (NaN for a NaN time), with the parameters (perturbed
    masses included) of the simulated plant's ``plant_context``."""
    source, plant_context = plant_context, plant.CreateDefaultContext()
    plant_context.SetTimeStateAndParametersFrom(source)
    robot = [nezha_instance(plant)]
    torso = plant.GetBodyByName(BASE_BODY, robot[0])
    out = np.full(len(times), np.nan)
    for k, tk in enumerate(times):
        if math.isnan(tk):
            continue
        plant.SetPositionsAndVelocities(plant_context, state[:, int(np.argmin(np.abs(t - tk)))])
        com = plant.CalcCenterOfMassPositionInWorld(plant_context, robot)
        H = plant.CalcSpatialMomentumInWorldAboutPoint(plant_context, robot, com).rotational()
        R = plant.EvalBodyPoseInWorld(plant_context, torso).rotation()
        x = R.matrix()[:, 0]
        psi = math.atan2(x[1], x[0])
        out[k] = -math.sin(psi) * H[0] + math.cos(psi) * H[1]
    return out



def _takeoff_plan_record(plan: JumpPlan) -> dict:
    """The JumpLog fields of the take-off plan."""
    p, target = plan.params, plan.takeoff_target
    return dict(
        planned_takeoff_ldot=target.Ld,
        planned_takeoff_com_vz=template_com_vz(p, target.L, target.Ld, target.theta,
                                               target.thetad),
        params=p)


def _fault_record(diagram, context) -> dict:
    """The JumpLog fields of the switcher's fault record at the end of a run."""
    switcher = diagram.GetSubsystemByName("phase_switcher")
    return dict(
        fault_times=diagram.GetOutputPort("fault_times").Eval(context).copy(),
        fallback=diagram.GetOutputPort("fallback").Eval(context).copy(),
        safe_mode=bool(diagram.GetOutputPort("safe_mode").Eval(context)[0]),
        estimate_fault=switcher.estimate_fault_code(switcher.GetMyContextFromRoot(context)),
        protective_stop=switcher.protective_stop(switcher.GetMyContextFromRoot(context)))



#: The landing slopes the jump is made for [deg] (apps/jump.py --slope-deg): downhill
#: beyond 7 deg the speed loop rolls > 0.1 m/s faster than commanded (docs/design.md).
SLOPE_RANGE_DEG = (-7.0, 10.0)


def place_slope(config: JumpConfig, slope_deg: float) -> float:
    """Put a slope of ``slope_deg`` into ``config``'s terrain, starting halfway
    between the predicted take-off and landing points; returns its start x.

    Take-off x: the approach ramp's distance plus half the take-off stance at
    ``speed``; landing: a ballistic flight of 2 c_z dot / g at ``speed``.
    """
    s = config.switcher
    x_takeoff = config.speed * (s.jump_start_time - 0.5 * config.approach_time
                                + 0.5 * s.takeoff_horizon)
    params = config.wslip_params()
    state = takeoff_state(params, config.apex, config.speed, config.takeoff_rule())
    flight_time = 2.0 * state.com_vz / params.g
    start_x = x_takeoff + 0.5 * config.speed * flight_time
    config.station.terrain.kind = "slope"
    config.station.terrain.slope_deg = slope_deg
    config.station.terrain.start_x = start_x
    return start_x


