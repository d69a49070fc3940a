"""Diagram builders: every system named, connected by port name.

- :func:`make_view_robot_diagram`: station -> state projection -> the
  stance controllers -> station, following a command schedule (balance,
  roll, turn, stop) for ``apps/view_robot.py``.
- :func:`add_stance_controllers`: the paper's 500 Hz controllers (TV-LQR,
  two super-twisting observers, task-space QP, actuation mux) wired between a
  station, its state projection and a ``reference`` port.
- :func:`make_stance_control_diagram`: station -> projection -> controllers
  -> station, following a given :class:`TrackingReference`.
- :func:`diagram_builders`: name -> zero-argument builder of every diagram the
  project builds, for ``apps/draw_diagrams.py`` and its test.

Visualization is attached only when a ``meshcat`` is passed.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    ZeroOrderHold,
)
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config import ControllerConfig, JumpConfig, ViewRobotConfig
from wslip_drake.config_loader import validate as validate_config
from wslip_drake.control.observers import SuperTwistingObserver
from wslip_drake.control.references import (
    ReferenceSource,
    TrackingReference,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.control.task_space import ActuationMux, TaskSpaceController
from wslip_drake.control.tvlqr import TvlqrWheelController
from wslip_drake.jump import LOG_PERIOD, LOGGED, ContactMonitor, PlanRecord, ReferenceSampler
from wslip_drake.perturbations import (
    SensedState,
    add_actuation_delay,
    add_sensors,
    add_torso_push,
)
from wslip_drake.phase_switcher import PhaseSwitcher, ReferenceSelector, StanceTargetSelector
from wslip_drake.projection import (
    StateProjection,
    TiltFilter,
    TiltFilterConfig,
    WheelLoadEstimator,
)
from wslip_drake.robot_wslip import robot_wslip_params
from wslip_drake.safety import SafetyMonitor
from wslip_drake.station import (
    StationConfig,
    make_nezha_station,
    terrain_height,
)
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording
from wslip_drake.wslip.closed_loop import make_wslip_jump_diagram
from wslip_drake.wslip.flight_planner import FlightPlannerSystem
from wslip_drake.wslip.model import WslipParams
from wslip_drake.wslip.plans import StancePlan, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerSystem
from wslip_drake.wslip.targets import landing_target, takeoff_target


def demo_command_schedule(config: ViewRobotConfig) -> PiecewisePolynomial:
    """(forward_speed_ref, yaw_rate_ref) over the demo, zero-order hold.

    Balance for the first 15% of the time, roll straight (35%), roll and turn
    (25%), then stop and balance.
    """
    T = max(config.duration, 1e-3)
    times = [0.0, 0.15 * T, 0.5 * T, 0.75 * T, T]
    v, w = config.speed, config.yaw_rate
    values = np.array([[0.0, v, v, 0.0, 0.0], [0.0, 0.0, w, 0.0, 0.0]])
    return PiecewisePolynomial.ZeroOrderHold(times, values)


@dataclass
class StanceControllers:
    """The controller systems added by :func:`add_stance_controllers`."""

    # TV-LQR wheel controller.
    tvlqr: TvlqrWheelController
    # Task-space QP for hips and knees.
    task_space: TaskSpaceController
    # T-WIP disturbance observer (None when observers are off).
    twip_observer: SuperTwistingObserver | None
    # Upper-body disturbance observer (None when observers are off).
    upper_body_observer: SuperTwistingObserver | None
    # Joint and wheel torques -> station actuation.
    mux: ActuationMux


def add_station(builder, station_config: StationConfig, *, meshcat=None,
                wheel_friction: float | None = None):
    """Add the station ("station") and its state projection ("projection"),
    connected; returns (station, its plant, projection). ``wheel_friction``:
    the wheel-terrain coefficient (``make_nezha_station``; None: the URDF's)."""
    station = builder.AddNamedSystem(
        "station", make_nezha_station(station_config, meshcat=meshcat,
                                      wheel_friction=wheel_friction))
    plant = station.GetSubsystemByName("plant")
    projection = builder.AddNamedSystem("projection", StateProjection(plant, station_config))
    builder.Connect(station.GetOutputPort("state"), projection.GetInputPort("plant_state"))
    return station, plant, projection


def add_tilt_filter(builder, sensed: SensedState, config: TiltFilterConfig) -> SensedState:
    """The estimator's tilt: a :class:`~wslip_drake.projection.TiltFilter`
    ("tilt_filter") on the sensed ports, or those ports with gain 1 (no filter)."""
    if config.gain >= 1.0:
        return sensed
    tilt = builder.AddNamedSystem("tilt_filter", TiltFilter(config))
    builder.Connect(sensed.wslip_state, tilt.get_wslip_state_input_port())
    builder.Connect(sensed.twip_state, tilt.get_twip_state_input_port())
    return SensedState(wslip_state=tilt.get_wslip_state_output_port(),
                       twip_state=tilt.get_twip_state_output_port())


def add_stance_controllers(builder, station, projection, reference_port,
                           config: ControllerConfig, *,
                           actuation_input=None) -> StanceControllers:
    """Add and wire the tracking controllers of Sec. V (see the module docstring).

    ``projection`` is the state projection system, or a
    ``perturbations.SensedState`` of the (sensed) ``wslip_state`` and
    ``twip_state`` ports the controllers read. The mux drives
    ``actuation_input`` (default: the station's ``actuation``; e.g. an
    actuation delay's input).

    Data path: projection.twip_state -> tvlqr -> (stance) task_space.wheel_torque;
    task_space.joint_torque, task_space.wheel_torque -> mux -> station.actuation.
    The observers read the controllers' ``twip_error`` / ``observer_measured``
    and ``observer_model_rate`` and feed D_w, D_c back; they freeze in flight
    (task_space.flight_mode). Their outputs depend only on their discrete
    state, so these loops are not algebraic.
    """
    plant = station.GetSubsystemByName("plant")
    sensed = projection if isinstance(projection, SensedState) else SensedState(
        wslip_state=projection.GetOutputPort("wslip_state"),
        twip_state=projection.GetOutputPort("twip_state"))
    if actuation_input is None:
        actuation_input = station.GetInputPort("actuation")
    tvlqr = builder.AddNamedSystem("tvlqr", TvlqrWheelController(plant, config.tvlqr))
    task = builder.AddNamedSystem("task_space", TaskSpaceController(plant, config.task_space))
    mux = builder.AddNamedSystem("actuation_mux", ActuationMux())
    builder.Connect(sensed.twip_state, tvlqr.GetInputPort("twip_state"))
    builder.Connect(reference_port, tvlqr.GetInputPort("reference"))
    builder.Connect(reference_port, task.GetInputPort("reference"))
    builder.Connect(station.GetOutputPort("state"), task.GetInputPort("plant_state"))
    builder.Connect(sensed.wslip_state, task.GetInputPort("wslip_state"))
    builder.Connect(tvlqr.GetOutputPort("wheel_torque"), task.GetInputPort("stance_wheel_torque"))
    builder.Connect(task.GetOutputPort("joint_torque"), mux.GetInputPort("joint_torque"))
    builder.Connect(task.GetOutputPort("wheel_torque"), mux.GetInputPort("wheel_torque"))
    builder.Connect(mux.GetOutputPort("actuation"), actuation_input)
    twip_obs = upper_obs = None
    if config.use_observers:
        twip_obs = builder.AddNamedSystem(
            "twip_observer", SuperTwistingObserver(4, config.twip_observer))
        upper_obs = builder.AddNamedSystem(
            "upper_body_observer", SuperTwistingObserver(4, config.upper_body_observer))
        for obs, ctrl, measured, disturbance in (
            (twip_obs, tvlqr, "twip_error", "wheel_disturbance"),
            (upper_obs, task, "observer_measured", "upper_body_disturbance"),
        ):
            builder.Connect(ctrl.GetOutputPort(measured), obs.GetInputPort("measured"))
            builder.Connect(ctrl.GetOutputPort("observer_model_rate"),
                            obs.GetInputPort("model_rate"))
            builder.Connect(task.GetOutputPort("flight_mode"), obs.GetInputPort("freeze"))
            builder.Connect(obs.GetOutputPort("disturbance"), ctrl.GetInputPort(disturbance))
    return StanceControllers(tvlqr=tvlqr, task_space=task, twip_observer=twip_obs,
                             upper_body_observer=upper_obs, mux=mux)


def make_stance_control_diagram(
    reference: TrackingReference | None = None,
    *,
    station_config: StationConfig | None = None,
    controller_config: ControllerConfig | None = None,
    meshcat=None,
) -> Diagram:
    """The robot following ``reference`` (default: balance at the standing leg
    length) with the paper's tracking controllers.

    Exported outputs: ``state``, ``twip_state``, ``wslip_state``, ``actuation``
    (what the controllers command, before the plant's own clamping),
    ``wheel_disturbance`` and ``upper_body_disturbance`` (zero without
    observers). Exported input: ``applied_spatial_force`` (pushes).
    """
    station_config = station_config or StationConfig()
    controller_config = controller_config or ControllerConfig()
    builder = DiagramBuilder()
    station, plant, projection = add_station(builder, station_config, meshcat=meshcat)
    if reference is None:
        reference = constant_reference(leg_length=standing_leg_length(plant, projection))
    source = builder.AddNamedSystem("reference", ReferenceSource(reference))
    controllers = add_stance_controllers(builder, station, projection,
                                         source.get_output_port(), controller_config)
    builder.ExportOutput(station.GetOutputPort("state"), "state")
    builder.ExportOutput(projection.GetOutputPort("twip_state"), "twip_state")
    builder.ExportOutput(projection.GetOutputPort("wslip_state"), "wslip_state")
    builder.ExportOutput(controllers.mux.GetOutputPort("actuation"), "actuation")
    builder.ExportInput(station.GetInputPort("applied_spatial_force"), "applied_spatial_force")
    for name, obs in (("wheel_disturbance", controllers.twip_observer),
                      ("upper_body_disturbance", controllers.upper_body_observer)):
        if obs is None:
            obs = builder.AddNamedSystem(f"zero_{name}", ConstantVectorSource(np.zeros(4)))
            builder.ExportOutput(obs.get_output_port(), name)
        else:
            builder.ExportOutput(obs.GetOutputPort("disturbance"), name)
    diagram = builder.Build()
    diagram.set_name("stance_control")
    return diagram


def standing_leg_length(plant, projection: StateProjection) -> float:
    """The W-SLIP leg length L of the plant's default (standing) state."""
    proj_context = projection.CreateDefaultContext()
    x0 = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
    projection.GetInputPort("plant_state").FixValue(proj_context, x0)
    return float(projection.GetOutputPort("wslip_state").Eval(proj_context)[2])


def make_view_robot_diagram(config: ViewRobotConfig | None = None, *, meshcat=None) -> Diagram:
    """The robot on its terrain, balanced and driven by the paper's stance
    controllers (:func:`add_stance_controllers`) along
    :func:`demo_command_schedule`, its steps smoothed into cosine ramps (each
    starting at its step and lasting min(0.5 s, 10% of the duration)), in a
    :class:`TrackingReference` at the standing leg length."""
    config = config or ViewRobotConfig()
    builder = DiagramBuilder()
    station, plant, projection = add_station(builder, config.station, meshcat=meshcat)
    T = max(config.duration, 1e-3)
    steps = demo_command_schedule(config)
    times = np.linspace(0.0, T, max(2, int(np.ceil(T / 0.01)) + 1))
    ramp = min(0.5, 0.1 * T)
    command = np.repeat(steps.value(0.0), len(times), axis=1)
    for t_k in steps.get_segment_times()[1:-1]:
        jump = steps.value(t_k) - steps.value(t_k - 1e-9)
        s = np.clip((times - t_k) / ramp, 0.0, 1.0)
        command += jump * (0.5 - 0.5 * np.cos(np.pi * s))
    reference = reference_from_samples(
        times, leg_length=np.full(len(times), standing_leg_length(plant, projection)),
        forward_speed=command[0], yaw_rate=command[1])
    # A ConstantValueSource would deep-copy this plan at every time step;
    # ReferenceSource computes its output once.
    source = builder.AddNamedSystem("reference", ReferenceSource(reference))
    controllers = add_stance_controllers(builder, station, projection,
                                         source.get_output_port(), config.controllers)
    actuation = controllers.mux.GetOutputPort("actuation")
    for name, port in (("twip_log", projection.GetOutputPort("twip_state")),
                       ("actuation_log", actuation)):
        logger = LogVectorOutput(port, builder, publish_period=0.01)
        logger.set_name(name)
    builder.ExportOutput(station.GetOutputPort("state"), "state")
    builder.ExportOutput(projection.GetOutputPort("twip_state"), "twip_state")
    builder.ExportOutput(projection.GetOutputPort("wslip_state"), "wslip_state")
    builder.ExportOutput(actuation, "actuation")
    diagram = builder.Build()
    diagram.set_name("view_robot")
    return diagram


@dataclass
class ViewRobotLog:
    """What the rolling demo did, sampled at 100 Hz."""

    # Sample times [s].
    t: np.ndarray
    # T-WIP state rows (tilt, tilt_rate, forward_speed, yaw_rate).
    twip: np.ndarray
    # Command rows (forward_speed_ref, yaw_rate_ref): the reference's plan.
    command: np.ndarray
    # Actuation rows in the station's actuator order [N m].
    actuation: np.ndarray


def simulate_view_robot(
    config: ViewRobotConfig | None = None, *, meshcat=None, realtime_rate: float = 0.0
) -> ViewRobotLog:
    """Run the demo; with a ``meshcat``, its recording is published there
    (save it with ``visualization.save_recording``)."""
    config = config or ViewRobotConfig()
    diagram = make_view_robot_diagram(config, meshcat=meshcat)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    visualizer = find_meshcat_visualizer(diagram) if meshcat is not None else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=True)
    simulator.AdvanceTo(config.duration)
    if visualizer is not None:
        publish_recording(visualizer)
    context = simulator.get_context()
    logs = {name: diagram.GetSubsystemByName(name).FindLog(context)
            for name in ("twip_log", "actuation_log")}
    t = logs["twip_log"].sample_times()
    source = diagram.GetSubsystemByName("reference")
    reference = source.get_output_port().Eval(source.GetMyContextFromRoot(context))
    samples = [reference.sample(ti) for ti in t]
    return ViewRobotLog(
        t=t,
        twip=logs["twip_log"].data(),
        command=np.array([[s.forward_speed for s in samples],
                          [s.yaw_rate for s in samples]]).reshape(2, len(t)),
        actuation=logs["actuation_log"].data(),
    )


def diagram_builders() -> dict:
    """Every diagram the project builds, by name (default configurations)."""
    return {
        "station": lambda: make_nezha_station(),
        "view_robot": lambda: make_view_robot_diagram(),
        "stance_control": lambda: make_stance_control_diagram(),
        "wslip_jump": lambda: make_wslip_jump_diagram().diagram,
        "jump": lambda: make_jump_diagram(JumpConfig()).diagram,
    }


# ---------------------------------------------------------------------------
# The jump (paper Fig. control framework).


@dataclass
class JumpDiagram:
    """The jump diagram and what a caller needs to run and read it."""

    # The Drake diagram.
    diagram: Diagram
    # W-SLIP parameters with the robot's masses and limits (what the planners use).
    params: WslipParams
    # The take-off target (absolute time) the stance planner aims at.
    takeoff_target: StanceTarget
    # The standing leg length of the start pose [m].
    standing_leg_length: float
    # Simulated time the jump needs: approach, take-off, a generous flight bound,
    # landing and the balance check [s].
    duration: float
    # The robot CoM apex the take-off target aims at [m] (through the apex
    # correction): the request, or less if the request is beyond the stance
    # planner's reach from the jump start.
    planned_apex: float = math.nan
    # None, or the limit that capped the request ("leg_force", "wheel_torque",
    # "normal_force" or "planner"): see planned_apex.
    capped_by: str | None = None

    def cap_note(self, requested_apex: float) -> str | None:
        """One line saying that, and why, the jump aims lower than asked (or None)."""
        if self.capped_by is None:
            return None
        limit = self.capped_by.replace("_", " ")
        return (f"note: a {requested_apex:g} m apex is beyond what the take-off planner "
                f"reaches from the jump start ({limit} limit); aiming at "
                f"{self.planned_apex:.3f} m")


def _one_step_after(period: float, time_step: float) -> tuple[float | None, float]:
    """(period, offset) of a check one plant step after each tick of a
    ``period`` system; (None, 0) (every step) unless ``period`` is a whole
    number of steps."""
    steps = period / time_step
    if abs(steps - round(steps)) > 1e-9 * steps:
        return None, 0.0
    return period, time_step if round(steps) > 1 else 0.0


def make_jump_diagram(config: JumpConfig, *, meshcat=None, log: bool = False) -> JumpDiagram:
    """station -> projection -> phase switcher, stance planner (25 Hz), flight
    planner (once) -> reference selector -> controllers (500 Hz) -> station.

    With ``log``, adds the loggers ``simulate_jump`` reads (``<port>_log``).

    ``config.perturbations`` (``perturbations.py``) changes the simulation
    only: the wheels' friction (station geometry), a "sensors" system between
    the projection and every consumer of the projected state (the loggers
    keep the projection's ground truth), an "actuation_delay" between the
    actuation mux and the station, and a "torso_push" on the station's
    ``applied_spatial_force`` (then not exported). The torso's mass and CoM
    are set on the simulation context (``apply_plant_perturbations``, done by
    ``simulate_jump``). Without perturbations the graph is unchanged.

    Runtime faults (``config.faults``, ``safety.py``): a "safety_monitor"
    checks the sensed states and the observers' estimates; the switcher reads
    it and the stance planner's ``status``, and its ``fallback`` and
    ``safe_mode`` go to the reference selector, the controllers and the
    observers' ``reset``; ``fault_times``, ``fallback`` and ``safe_mode`` are
    exported.

    Raises ``targets.InfeasibleTargetError`` (naming the limit and the largest
    feasible apex) before anything is built if the requested jump cannot be
    planned within the robot's limits. A request within that (necessary)
    energy bound but beyond what the stance planner reaches from the jump
    start is capped at the planner's reach: the take-off target (and the
    jump) is then lower than asked.
    """
    validate_config(config)  # ranges and check_request: one-line ConfigErrors
    c = config
    min_L = c.min_leg_length
    params = robot_wslip_params(min_leg_length=min_L, force_margin=c.leg_force_margin,
                                torque_margin=c.wheel_torque_margin)
    switcher_config = c.switcher
    stance_config = dataclasses.replace(
        c.stance_planner, min_leg_length=min_L, takeoff_horizon=switcher_config.takeoff_horizon)
    rule = dataclasses.replace(c.takeoff, min_leg_length=min_L)
    takeoff = takeoff_target(params, c.template_apex(), c.speed, switcher_config.takeoff_time, rule,
                             horizon=switcher_config.takeoff_horizon,
                             initial_com_speed=c.speed)
    builder = DiagramBuilder()
    perturbations = c.perturbations
    station, plant, projection = add_station(builder, c.station, meshcat=meshcat,
                                             wheel_friction=perturbations.wheel_friction)
    L_stand = standing_leg_length(plant, projection)
    landing_target(params, c.speed, 0.0, L_stand)  # raises if it cannot stand there

    # Aim no higher than the stance planner reaches from the jump start
    # (rolling at the commanded speed at the standing leg length). The energy
    # bound above is only necessary: beyond the planner's reach every take-off
    # plan fails, and the controllers then follow a failed plan whose crouch
    # goes below the knee limit (measured with min_leg_length 0.45 m and 10%
    # force margins: 1.4 m from rest, template 1.16 m against a reach of
    # 1.04 m, crouched into the knee stop, reached 1.16 m and fell). Like the
    # paper's 1.4 m jump, such a request comes out lower than desired.
    planner = StancePlanner(params, stance_config)
    start_state = np.array([0.0, params.wheel_radius, L_stand, 0.0, c.speed, 0.0, 0.0, 0.0])
    t_jump = switcher_config.jump_start_time

    def attempt(template_apex: float):
        target = takeoff_target(params, template_apex, c.speed, switcher_config.takeoff_time,
                                rule, horizon=switcher_config.takeoff_horizon,
                                initial_com_speed=c.speed)
        return planner.plan(t_jump, start_state, target).diagnostics

    def reachable(template_apex: float) -> bool:
        return attempt(template_apex).success

    planned_template_apex, capped_by = c.template_apex(), None
    first = attempt(c.template_apex())
    if not first.success:
        capped_by = first.binding_limit or "planner"
        # Bisection to 1 mm between 1 cm above the take-off CoM height and the
        # request; then 5 mm below the reach, for the approach's small tilt and
        # speed errors at the jump start.
        low = params.wheel_radius + params.m_b / params.M * params.L0 + 0.01
        high = c.template_apex()
        while high - low > 1e-3:
            mid = 0.5 * (low + high)
            low, high = (mid, high) if reachable(mid) else (low, mid)
        takeoff = takeoff_target(params, low - 5e-3, c.speed, switcher_config.takeoff_time,
                                 rule, horizon=switcher_config.takeoff_horizon,
                                 initial_com_speed=c.speed)
        planned_template_apex = low - 5e-3

    def landing(t_touchdown: float) -> StanceTarget:
        return landing_target(params, c.speed, t_touchdown + stance_config.landing_horizon,
                              L_stand)

    switcher = builder.AddNamedSystem(
        "phase_switcher",
        PhaseSwitcher(dataclasses.replace(
            switcher_config, landing_duration=stance_config.landing_horizon)))
    load = builder.AddNamedSystem("wheel_load_estimator", WheelLoadEstimator(plant))
    targets = builder.AddNamedSystem("stance_target_selector",
                                     StanceTargetSelector(takeoff, landing))
    window = c.faults.planner_failure_window  # (injected failures, for tests)
    # The robot never follows a failed plan: before the first success the
    # planner publishes an empty placeholder, which the selector ignores.
    # The planners' target / take-off record come from the switcher's state,
    # which changes only at its ticks: they check for a change at its period,
    # one plant step after each tick (the first step that sees it), instead of
    # at every step (a per-step unrestricted update costs a pass of Python
    # calls and state copies at each 1 ms step). Per step if the period is not
    # a whole number of plant steps.
    check = _one_step_after(switcher_config.period, c.station.time_step)
    stance = builder.AddNamedSystem("stance_planner", StancePlannerSystem(
        params, stance_config, fail_from=window[0] if window else None,
        fail_until=window[1] if window else math.inf, publish_failed_attempts=False,
        target_check_period=check[0], target_check_offset=check[1]))
    flight = builder.AddNamedSystem(
        "flight_planner",
        FlightPlannerSystem(params, c.flight_planner,
                            terrain=lambda x: terrain_height(c.station, x),
                            latch_period=check[0], latch_offset=check[1]))
    t_ramp = np.linspace(0.0, c.approach_time, 11)
    ramp = 0.5 * (1 - np.cos(np.pi * t_ramp / c.approach_time))  # smooth 0 -> 1
    approach = reference_from_samples(
        np.append(t_ramp, switcher_config.jump_start_time),
        leg_length=np.full(12, L_stand), forward_speed=c.speed * np.append(ramp, 1.0),
        version=0)
    after = constant_reference(leg_length=L_stand, forward_speed=c.speed, version=1)
    selector = builder.AddNamedSystem("reference_selector", ReferenceSelector(
        approach, after, standing_leg_length=L_stand,
        fallback_duration=switcher_config.fallback_duration))

    # Ground truth (loggers) and what the planners, switcher and controllers
    # sense (the same ports without sensor perturbations).
    state = projection.GetOutputPort("wslip_state")
    sensed = add_tilt_filter(builder, add_sensors(builder, projection, perturbations),
                             c.tilt_filter)
    builder.Connect(sensed.wslip_state, switcher.GetInputPort("wslip_state"))
    builder.Connect(station.GetOutputPort("state"), load.GetInputPort("plant_state"))
    builder.Connect(load.GetOutputPort("wheel_load"), switcher.GetInputPort("wheel_load"))
    for port in ("phase", "event_times"):
        builder.Connect(switcher.GetOutputPort(port), targets.GetInputPort(port))
        builder.Connect(switcher.GetOutputPort(port), selector.GetInputPort(port))
    builder.Connect(targets.GetOutputPort("stance_target"), stance.GetInputPort("stance_target"))
    builder.Connect(sensed.wslip_state, stance.GetInputPort("wslip_state"))
    builder.Connect(switcher.GetOutputPort("takeoff_state"), flight.GetInputPort("takeoff_state"))
    builder.Connect(stance.GetOutputPort("stance_plan"), selector.GetInputPort("stance_plan"))
    builder.Connect(flight.GetOutputPort("flight_plan"), selector.GetInputPort("flight_plan"))
    # Runtime faults: the planner's status and the estimate check feed the
    # switcher; its fallback shapes the reference, its safe mode the controllers.
    builder.Connect(stance.GetOutputPort("status"), switcher.GetInputPort("planner_status"))
    builder.Connect(switcher.GetOutputPort("fallback"), selector.GetInputPort("fallback"))
    safety = builder.AddNamedSystem("safety_monitor", SafetyMonitor(c.faults))
    builder.Connect(sensed.wslip_state, safety.GetInputPort("wslip_state"))
    builder.Connect(sensed.twip_state, safety.GetInputPort("twip_state"))
    builder.Connect(safety.GetOutputPort("estimate_fault"),
                    switcher.GetInputPort("estimate_fault"))
    controllers = add_stance_controllers(
        builder, station, sensed, selector.GetOutputPort("reference"), c.controllers,
        actuation_input=add_actuation_delay(builder, station, perturbations,
                                            c.station.time_step))
    builder.Connect(controllers.mux.GetOutputPort("actuation"), load.GetInputPort("actuation"))
    safe_mode = switcher.GetOutputPort("safe_mode")
    for ctrl in (controllers.tvlqr, controllers.task_space):
        builder.Connect(safe_mode, ctrl.GetInputPort("safe_mode"))
    for name, obs in (("wheel_disturbance", controllers.twip_observer),
                      ("upper_body_disturbance", controllers.upper_body_observer)):
        if obs is not None:
            builder.Connect(safe_mode, obs.GetInputPort("reset"))
            builder.Connect(obs.GetOutputPort("disturbance"), safety.GetInputPort(name))

    for name, port in (("state", station.GetOutputPort("state")),
                       ("wslip_state", state),
                       ("twip_state", projection.GetOutputPort("twip_state")),
                       ("com_state", projection.GetOutputPort("com_state")),
                       ("wheel_heights", projection.GetOutputPort("wheel_heights")),
                       ("actuation", controllers.mux.GetOutputPort("actuation")),
                       ("phase", switcher.GetOutputPort("phase_index")),
                       ("wheel_load", load.GetOutputPort("wheel_load"))):
        builder.ExportOutput(port, name)
    for name in ("event_times", "faults", "takeoff_state", "fault_times", "fallback",
                 "safe_mode"):
        builder.ExportOutput(switcher.GetOutputPort(name), name)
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
            "plan_record", PlanRecord(StancePlan.placeholder(params)))
        builder.Connect(stance.GetOutputPort("stance_plan"), record.get_input_port())
        monitor = builder.AddNamedSystem("contact_monitor", ContactMonitor(plant))
        builder.Connect(station.GetOutputPort("contact_results"), monitor.get_input_port())
        ports = dict(
            state=station.GetOutputPort("state"), wslip_state=state,
            twip_state=projection.GetOutputPort("twip_state"),
            com_state=projection.GetOutputPort("com_state"),
            wheel_heights=projection.GetOutputPort("wheel_heights"),
            actuation=controllers.mux.GetOutputPort("actuation"),
            phase=switcher.GetOutputPort("phase_index"),
            wheel_load=load.GetOutputPort("wheel_load"),
            reference=sampler.get_output_port(), contacts=monitor.get_output_port(),
            plans=record.get_output_port())
        # Each logger records a ZeroOrderHold's sample: the hold's update at
        # t_k reads the port before that instant's updates, as the planners
        # and controllers do (so the sample is the value at t_k, and a cache
        # hit), whereas a logger's own publish comes after them (the plant
        # one step on: a second projection and reference evaluation per
        # tick).
        for name in LOGGED:
            period = 0.04 if name == "plans" else LOG_PERIOD
            hold = builder.AddNamedSystem(
                f"{name}_sample", ZeroOrderHold(period, ports[name].size()))
            builder.Connect(ports[name], hold.get_input_port())
            logger = LogVectorOutput(hold.get_output_port(), builder, publish_period=period)
            logger.set_name(f"{name}_log")
    diagram = builder.Build()
    diagram.set_name("jump")
    duration = (switcher_config.takeoff_time + switcher_config.takeoff_window + 1.5
                + stance_config.landing_horizon + c.balance_after)
    return JumpDiagram(diagram=diagram, params=params, takeoff_target=takeoff,
                       standing_leg_length=L_stand, duration=duration,
                       planned_apex=c.robot_apex(planned_template_apex), capped_by=capped_by)
