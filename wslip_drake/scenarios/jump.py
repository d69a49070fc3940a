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
from wslip_drake.control.references import (
    TrackingReference,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.diagrams import LiveCommands
from wslip_drake.logging import (
    LOG_PERIOD,
    add_loggers,
    read_logs,
    seed_log_samples,
)
from wslip_drake.payload import nominal_standing_load
from wslip_drake.perturbations import (
    apply_plant_perturbations,
)
from wslip_drake.projection import standing_leg_length
from wslip_drake.robot_wslip import nezha_plant
from wslip_drake.scenarios.jump_parts import add_jump_controller, add_jump_robot
from wslip_drake.scenarios.jump_summary import FALL_TILT_DEG
from wslip_drake.sensors import SENSOR_DEVICES
from wslip_drake.station import BASE_BODY, nezha_instance
from wslip_drake.switching import (
    JumpRequest,
    PhaseSwitcherConfig,
)
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerConfig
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


def make_jump_diagram(config: JumpConfig, *, meshcat=None, log: bool = False,
                      plan: JumpPlan | None = None, commands: LiveCommands | None = None,
                      log_period: float = LOG_PERIOD) -> JumpDiagram:
    """station -> projection -> phase switcher, stance planner (25 Hz), flight
    planner (once) -> reference selector -> controllers (500 Hz) -> station:
    the robot's side (:func:`~.jump_parts.add_jump_robot`) and the
    controller's (:func:`~.jump_parts.add_jump_controller`), connected.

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
    com states), the "truth_torso_push" and "truth_contact_monitor". The
    drives' applied torques (the station's ``net_actuation``) feed the
    observers (``controllers.observers_use_applied_torque``).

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
    builder = DiagramBuilder()
    robot = add_jump_robot(builder, config, meshcat=meshcat, log=log)
    station = robot.station
    controller = add_jump_controller(
        builder, config, plan, plant=robot.plant, sensors=robot.sensors,
        state=station.GetOutputPort("state"), projection=robot.truth,
        applied_actuation=station.GetOutputPort("net_actuation"), commands=commands, log=log)
    builder.Connect(controller.actuation, robot.actuation)
    # Ground truth (the truth projection's ports) and the controller's records.
    for name in ("state", "wslip_state", "twip_state", "com_state", "wheel_heights"):
        builder.ExportOutput(robot.logged[name], name)
    for name, port in controller.outputs.items():
        builder.ExportOutput(port, name)
    if log:
        add_loggers(builder, {**robot.logged, **controller.logged}, log_period)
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


#: How often a run checks whether it is done (or fallen) [s].
CHECK_PERIOD = 0.05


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
    t, k = 0.0, 0
    while t < t_max - 1e-9:
        k += 1
        t = min(k * CHECK_PERIOD, t_max)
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
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    return assemble_jump_log(jump.plan, run_record(diagram, context), plant,
                             plant.GetMyContextFromRoot(context), wall_time)


#: The controller's records at the end of a run (diagram outputs of that name).
END_RECORDS = ("event_times", "jump", "faults", "fault_times", "fallback", "safe_mode",
               "sensor_faults")


def run_record(diagram, context) -> dict:
    """What a jump diagram (or one side of it: the simulator's or the
    controller's) recorded by ``context``'s time: ``logs`` (name -> (sample
    times, data) of each logger), the outputs of :data:`END_RECORDS` it has,
    the switcher's ``estimate_fault`` and ``protective_stop`` (with a
    "phase_switcher"), the simulated time, and the plant's coordinate names
    (with a "station"). Plain values: it pickles across processes."""
    record = dict(logs={name: (log.sample_times().copy(), log.data().copy())
                        for name, log in read_logs(diagram, context).items()},
                  sim_time=float(context.get_time()))
    for name in END_RECORDS:
        if diagram.HasOutputPort(name):
            record[name] = diagram.GetOutputPort(name).Eval(context).copy()
    if diagram.HasSubsystemNamed("phase_switcher"):
        switcher = diagram.GetSubsystemByName("phase_switcher")
        switcher_context = switcher.GetMyContextFromRoot(context)
        record.update(estimate_fault=switcher.estimate_fault_code(switcher_context),
                      protective_stop=switcher.protective_stop(switcher_context))
    if diagram.HasSubsystemNamed("station"):
        plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
        record.update(
            position_names=list(plant.GetPositionNames(add_model_instance_prefix=False)),
            velocity_names=list(plant.GetVelocityNames(add_model_instance_prefix=False)))
    return record


def assemble_jump_log(plan: JumpPlan, record: dict, plant, plant_context,
                      wall_time: float) -> JumpLog:
    """The :class:`JumpLog` of a run's :func:`run_record` (both sides' merged:
    their ``logs`` joined), with the pitch momentum from ``plant`` with the
    simulated robot's parameters in ``plant_context``."""
    logs = record["logs"]
    nq = plant.num_positions()
    t, state = logs["state"]
    jump = record["jump"]
    events = record["event_times"]
    fields = {f"estimated_{short}": logs[f"estimated_{name}"][1]
              for short, name in (("wslip", "wslip_state"), ("twip", "twip_state"),
                                  ("com", "com_state"), ("state", "state"))
              if f"estimated_{name}" in logs}
    return JumpLog(
        t=t, q=state[:nq], v=state[nq:],
        u=logs["actuation"][1], phase=logs["phase"][1][0],
        wslip=logs["wslip_state"][1], twip=logs["twip_state"][1],
        com=logs["com_state"][1], wheel_heights=logs["wheel_heights"][1],
        wheel_load=logs["wheel_load"][1][0], reference=logs["reference"][1],
        contacts=logs["contacts"][1], plans=logs["plans"][1],
        event_times=events, event_log=logs["event_times"][1], jump_log=logs["jump"][1],
        requests=tuple(int(n) for n in jump[:2]),
        faults=int(record["faults"][0]),
        position_names=record["position_names"], velocity_names=record["velocity_names"],
        wall_time=wall_time, sim_time=record["sim_time"],
        planned_apex=plan.planned_apex, apex_capped_by=plan.capped_by,
        drive_log=logs["drive_command"][1] if "drive_command" in logs else None,
        sensor_faults=record.get("sensor_faults"),
        fault_times=record["fault_times"], fallback=record["fallback"],
        safe_mode=bool(record["safe_mode"][0]), estimate_fault=record["estimate_fault"],
        protective_stop=record["protective_stop"],
        **fields, **_takeoff_plan_record(plan),
        pitch_momentum=_pitch_momentum(plant, plant_context, t, state, events[1:3]),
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


