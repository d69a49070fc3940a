"""The jump diagram's two sides, each wired into a caller's builder.

- :func:`add_jump_robot`: what a simulator (or the robot) holds: the
  station, the devices Nezha carries, the world-side readers ("truth_..."),
  the actuation latency.
- :func:`add_jump_controller`: what the robot's computer runs: the state
  estimator, the planners, the phase switcher and the controllers, from the
  devices' readings to the actuation.

:func:`~wslip_drake.scenarios.jump.make_jump_diagram` connects the two in
one diagram; :mod:`wslip_drake.transport` puts each in its own process, with
only the devices' readings and the torque commands between them.
"""

import math
from dataclasses import dataclass, field

from pydrake.systems.framework import Diagram

from wslip_drake.config import JumpConfig
from wslip_drake.control.protective import ProtectiveStop
from wslip_drake.diagrams import (
    LiveCommands,
    add_live_commands,
    add_stance_controllers,
    add_state_estimator,
    add_station,
    add_tilt_filter,
)
from wslip_drake.logging import ContactMonitor, PlanRecord, ReferenceSampler
from wslip_drake.payload import PayloadEstimator
from wslip_drake.perturbations import add_actuation_delay, add_sensors, add_torso_push
from wslip_drake.projection import StateProjection, WheelLoadEstimator
from wslip_drake.safety import SafetyMonitor
from wslip_drake.sensors import SensorPorts, add_sensor_devices
from wslip_drake.station import make_nezha_station
from wslip_drake.switching import (
    JumpRequestSchedule,
    PhaseSwitcher,
    ReferenceSelector,
    StanceTargetSelector,
)
from wslip_drake.terrain import terrain_height
from wslip_drake.wslip.flight_planner import FlightPlannerSystem
from wslip_drake.wslip.plans import StancePlan
from wslip_drake.wslip.stance_planner_system import StancePlannerSystem


@dataclass
class JumpRobot:
    """The simulated robot of a jump (:func:`add_jump_robot`)."""

    station: Diagram
    plant: object
    # The devices' readings (None: the truth in the loop).
    sensors: SensorPorts | None
    # StateProjection of the true state: "truth_projection", or, with the
    # truth in the loop, the controllers' "projection" itself.
    truth: StateProjection
    # Where the controllers' actuation goes (the station's, or the latency's).
    actuation: object
    # The true ports the loggers record (state, wslip_state, twip_state,
    # com_state, wheel_heights; contacts with ``log``).
    logged: dict = field(default_factory=dict)


def add_jump_robot(builder, config: JumpConfig, *, meshcat=None, log: bool = False) -> JumpRobot:
    """The station, Nezha's IMU and encoders (with ``config.estimator.enabled``),
    the truth's projection, the actuation latency and the torso push of
    ``config.perturbations`` (without a push the station's
    ``applied_spatial_force`` is exported). With ``log``, the
    "truth_contact_monitor" too."""
    c, perturbations = config, config.perturbations
    if c.estimator.enabled:
        station = builder.AddNamedSystem("station", make_nezha_station(
            c.station, meshcat=meshcat, wheel_friction=perturbations.wheel_friction))
        plant = station.GetSubsystemByName("plant")
        sensors = add_sensor_devices(builder, station, c.sensors)
        truth = builder.AddNamedSystem("truth_projection", StateProjection(plant, c.station))
        builder.Connect(station.GetOutputPort("state"), truth.get_plant_state_input_port())
    else:
        station, plant, truth = add_station(builder, c.station, meshcat=meshcat,
                                            wheel_friction=perturbations.wheel_friction)
        sensors = None
    actuation = add_actuation_delay(builder, station, perturbations, c.station.time_step)
    if add_torso_push(builder, station, perturbations) is None:
        builder.ExportInput(station.GetInputPort("applied_spatial_force"),
                            "applied_spatial_force")
    logged = dict(state=station.GetOutputPort("state"),
                  **{name: truth.GetOutputPort(name)
                     for name in ("wslip_state", "twip_state", "com_state", "wheel_heights")})
    if log:
        monitor = builder.AddNamedSystem("truth_contact_monitor", ContactMonitor(plant))
        builder.Connect(station.GetOutputPort("contact_results"), monitor.get_input_port())
        logged["contacts"] = monitor.get_output_port()
    return JumpRobot(station=station, plant=plant, sensors=sensors, truth=truth,
                     actuation=actuation, logged=logged)


@dataclass
class JumpController:
    """The robot's side of a jump (:func:`add_jump_controller`)."""

    # The actuation it commands (the protective stop's output).
    actuation: object
    # Its records, exported by the jump diagrams under these names: the
    # switcher's (event_times, faults, ...), the reference and plans, the
    # estimator's sensor_faults.
    outputs: dict
    # What the loggers record of it (actuation, phase, wheel_load, reference,
    # plans, event_times, jump; live commands and the estimate when present).
    logged: dict


def add_jump_controller(builder, config: JumpConfig, plan, *, plant, sensors=None,
                        state=None, projection=None, applied_actuation=None,
                        commands: LiveCommands | None = None,
                        log: bool = False) -> JumpController:
    """station readings -> projection -> phase switcher, stance planner (25 Hz),
    flight planner (once) -> reference selector -> controllers (500 Hz) -> actuation.

    ``plan``: :func:`~wslip_drake.scenarios.jump.plan_jump`'s result.
    ``plant``: the robot's model (a station's plant, for the kinematics).
    ``sensors``: the devices' readings (:class:`~wslip_drake.sensors.SensorPorts`),
    read by the "state_estimator" (:func:`~wslip_drake.diagrams.add_state_estimator`);
    or, with the truth in the loop, the station's ``state`` port and its
    "projection". The observers (``config.controllers.observers_use_applied_torque``)
    read the drives' torques: ``sensors.drive_torque``, or with the truth in
    the loop ``applied_actuation`` (the station's ``net_actuation``).
    ``commands``: live drive and jump commands instead of the plan's
    scripted requests ("jump_requests"). With ``log``, the systems that turn
    the reference and the stance plans into logged vectors.
    """
    c, perturbations = config, config.perturbations
    estimator = None
    if sensors is not None:
        estimator, state, projection = add_state_estimator(
            builder, plant, c.station, c.sensors, c.estimator, sensors)
        applied_actuation = sensors.drive_torque
    switcher = builder.AddNamedSystem("phase_switcher", PhaseSwitcher(plan.switcher_config))
    if estimator is not None:
        builder.Connect(switcher.get_phase_index_output_port(),
                        estimator.get_phase_index_input_port())
        builder.Connect(estimator.get_estimate_ready_output_port(),
                        switcher.get_estimate_ready_input_port())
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
        builder.Connect(state, measured.GetInputPort("plant_state"))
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
    builder.Connect(state, load.GetInputPort("plant_state"))
    builder.Connect(load.GetOutputPort("wheel_load"), switcher.GetInputPort("wheel_load"))
    if estimator is not None:
        builder.Connect(load.GetOutputPort("wheel_load"), estimator.get_wheel_load_input_port())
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
    # The actuation path: mux -> protective stop -> (the robot's side).
    stop = builder.AddNamedSystem("protective_stop", ProtectiveStop(plant, c.protective_stop))
    builder.Connect(state, stop.get_plant_state_input_port())
    builder.Connect(switcher.GetOutputPort("protective_stop"),
                    stop.get_protective_stop_input_port())
    controllers = add_stance_controllers(
        builder, plant, sensed, selector.GetOutputPort("reference"), c.controllers,
        actuation_input=stop.get_actuation_input_port(), plant_state=state,
        applied_actuation=applied_actuation)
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

    outputs = dict(actuation=actuation, phase=switcher.GetOutputPort("phase_index"),
                   wheel_load=load.GetOutputPort("wheel_load"))
    for name in ("event_times", "faults", "takeoff_state", "fault_times", "fallback",
                 "safe_mode", "protective_stop", "jump"):
        outputs[name] = switcher.GetOutputPort(name)
    if estimator is not None:
        outputs["sensor_faults"] = estimator.get_sensor_faults_output_port()
    outputs["reference"] = selector.GetOutputPort("reference")
    outputs["stance_plan"] = stance.GetOutputPort("stance_plan")
    outputs["flight_plan"] = flight.GetOutputPort("flight_plan")
    logged = dict(actuation=actuation, phase=outputs["phase"], wheel_load=outputs["wheel_load"],
                  event_times=switcher.get_event_times_output_port(),
                  jump=switcher.get_jump_output_port(), **live_ports)
    if estimator is not None:
        # The estimate's projection, logged beside the truth's.
        logged["estimated_state"] = state
        for name in ("wslip_state", "twip_state", "com_state"):
            logged[f"estimated_{name}"] = projection.GetOutputPort(name)
    if log:
        sampler = builder.AddNamedSystem("reference_sampler", ReferenceSampler())
        builder.Connect(outputs["reference"], sampler.get_input_port())
        record = builder.AddNamedSystem(
            "plan_record", PlanRecord(StancePlan.placeholder(plan.params)))
        builder.Connect(outputs["stance_plan"], record.get_input_port())
        logged.update(reference=sampler.get_output_port(), plans=record.get_output_port())
    return JumpController(actuation=actuation, outputs=outputs, logged=logged)


def _one_step_after(period: float, time_step: float) -> tuple[float | None, float]:
    """(period, offset) of a check one plant step after each tick of a
    ``period`` system; (None, 0) (every step) unless ``period`` is a whole
    number of steps."""
    steps = period / time_step
    if abs(steps - round(steps)) > 1e-9 * steps:
        return None, 0.0
    return period, time_step if round(steps) > 1 else 0.0
