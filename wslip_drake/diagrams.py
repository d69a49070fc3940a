"""Shared diagram builders: every system named, connected by port name.

- :func:`add_station`: the station ("station") and its state projection
  ("projection").
- :func:`add_state_estimator`: the state estimator on the IMU's and the
  encoders' readings, and the projection of its estimate ("projection").
- :func:`add_tilt_filter`: the estimator's tilt filter on the sensed ports.
- :func:`add_stance_controllers`: the paper's 500 Hz controllers (TV-LQR,
  two super-twisting observers, task-space QP, actuation mux) wired between a
  state projection, a ``reference`` port and an actuation input
  (:func:`station_wiring`: a station's own).
- :func:`make_stance_control_diagram`: station -> projection -> controllers
  -> station, following a given :class:`TrackingReference`.
- :func:`add_live_commands`: drive and jump commands (a person's or a
  script's) -> drive reference and jump gate -> a jump diagram's switcher,
  reference selector and target selector.

The scenarios' diagrams (jump, drive, view_robot) are in
:mod:`wslip_drake.scenarios`. Visualization is attached only when a
``meshcat`` is passed.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from wslip_drake.config import ControllerConfig
from wslip_drake.control.actuation import ActuationMux
from wslip_drake.control.observers import SuperTwistingObserver
from wslip_drake.control.references import (
    ReferenceSource,
    TrackingReference,
    constant_reference,
)
from wslip_drake.control.task_space import TaskSpaceController
from wslip_drake.control.tvlqr import TvlqrWheelController
from wslip_drake.estimator import StateEstimator, StateEstimatorConfig
from wslip_drake.perturbations import SensedState
from wslip_drake.projection import (
    StateProjection,
    TiltFilter,
    TiltFilterConfig,
    standing_leg_length,
)
from wslip_drake.sensors import STANDARD_GRAVITY, SensorPorts, SensorsConfig
from wslip_drake.station import StationConfig, make_nezha_station
from wslip_drake.switching.drive_command import DriveCommandConfig, DriveCommandReference
from wslip_drake.switching.jump_gate import JumpGate, JumpGateConfig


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


@dataclass
class LiveCommands:
    """Commands in place of a jump's scripted request (:func:`add_live_commands`)."""

    # A system with outputs drive_command (speed, yaw rate) and jump_request
    # (count, apex): a person's controls or a script.
    source: object
    # How the commands become the balance reference, and when a jump goes.
    drive: DriveCommandConfig = field(default_factory=DriveCommandConfig)
    gate: JumpGateConfig = field(default_factory=JumpGateConfig)
    # The terrain's edge check of the gate (None: flat ground).
    edge_check: Callable | None = None


def add_live_commands(builder, commands: LiveCommands, *, leg_length: float, switcher,
                      selector, targets, sensed: SensedState, heading) -> dict:
    """Add "commands" (``commands.source``), "drive_reference" and "jump_gate",
    wired to a jump diagram's ``switcher``, reference ``selector`` and stance
    ``targets``; ``sensed`` and ``heading`` are the sensed state's ports.
    Returns the ports to log: drive_command and refused."""
    source = builder.AddNamedSystem("commands", commands.source)
    drive = builder.AddNamedSystem("drive_reference",
                                   DriveCommandReference(leg_length, commands.drive))
    gate = builder.AddNamedSystem("jump_gate", JumpGate(commands.gate,
                                                        edge_check=commands.edge_check))
    command = source.GetOutputPort("drive_command")
    builder.Connect(command, drive.get_drive_command_input_port())
    builder.Connect(command, gate.get_drive_command_input_port())
    builder.Connect(source.GetOutputPort("jump_request"), gate.get_jump_request_input_port())
    builder.Connect(drive.get_drive_state_output_port(), gate.get_drive_state_input_port())
    for port in ("phase", "fallback", "safe_mode", "protective_stop"):
        builder.Connect(switcher.GetOutputPort(port), gate.GetInputPort(port))
    builder.Connect(switcher.get_phase_output_port(), drive.get_phase_input_port())
    builder.Connect(sensed.twip_state, gate.get_twip_state_input_port())
    builder.Connect(sensed.wslip_state, gate.get_wslip_state_input_port())
    builder.Connect(heading, gate.get_heading_input_port())
    builder.Connect(gate.get_jump_request_output_port(), switcher.get_jump_request_input_port())
    for system in (selector, targets):
        builder.Connect(drive.get_reference_output_port(),
                        system.get_balance_reference_input_port())
    return dict(drive_command=command, refused=gate.get_refused_output_port())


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


def add_state_estimator(builder, plant, station_config: StationConfig, sensors: SensorsConfig,
                        estimator: StateEstimatorConfig, readings: SensorPorts):
    """The "state_estimator" on the devices' ``readings`` and the "projection"
    of its estimate; returns (estimator, its ``estimated_state`` port,
    projection). ``plant``: the robot's model (a station's plant). The
    estimator's ``phase_index`` and ``wheel_load`` inputs are left to the caller."""
    system = builder.AddNamedSystem("state_estimator",
                                    StateEstimator(plant, estimator, station_config,
                                                   imu_fifo=sensors.imu.fifo,
                                                   encoder_fifo=sensors.encoders.fifo,
                                                   accel_range=sensors.imu.accel_range
                                                   * STANDARD_GRAVITY))
    builder.Connect(readings.imu, system.get_imu_input_port())
    builder.Connect(readings.joint_angles, system.get_joint_angles_input_port())
    state = system.get_estimated_state_output_port()
    projection = builder.AddNamedSystem("projection", StateProjection(plant, station_config))
    builder.Connect(state, projection.get_plant_state_input_port())
    return system, state, projection


def add_tilt_filter(builder, sensed: SensedState, config: TiltFilterConfig) -> SensedState:
    """The estimator's tilt: a :class:`~wslip_drake.projection.TiltFilter`
    ("tilt_filter") on the sensed ports, or those ports with gain 1 (no filter)."""
    if config.gain >= 1.0:
        return sensed
    tilt = builder.AddNamedSystem("tilt_filter", TiltFilter(config))
    builder.Connect(sensed.wslip_state, tilt.get_wslip_state_input_port())
    builder.Connect(sensed.twip_state, tilt.get_twip_state_input_port())
    return SensedState(wslip_state=tilt.get_wslip_state_output_port(),
                       twip_state=tilt.get_twip_state_output_port(),
                       wheel_slip=sensed.wheel_slip)


def station_wiring(station) -> dict:
    """:func:`add_stance_controllers`' keywords for a station's own ports."""
    return dict(actuation_input=station.GetInputPort("actuation"),
                plant_state=station.GetOutputPort("state"),
                applied_actuation=station.GetOutputPort("net_actuation"))


def add_stance_controllers(builder, plant, projection, reference_port,
                           config: ControllerConfig, *, actuation_input, plant_state,
                           applied_actuation=None) -> StanceControllers:
    """Add and wire the tracking controllers of Sec. V (see the module docstring).

    ``plant``: the robot's model. ``projection`` is the state projection
    system, or a ``perturbations.SensedState`` of the (sensed) ``wslip_state``
    and ``twip_state`` ports the controllers read. The mux drives
    ``actuation_input`` (e.g. the station's ``actuation``, or a protective
    stop's input). The task space reads ``plant_state`` (the station's
    ``state``, or an estimate). With ``config.observers_use_applied_torque``
    the controllers' ``applied_actuation`` inputs read ``applied_actuation``
    (the station's ``net_actuation``: :func:`station_wiring`), or are left to
    the caller when it is None.

    Data path: projection.twip_state (and wheel_slip, with traction control)
    -> tvlqr -> (stance) task_space.wheel_torque;
    task_space.joint_torque, task_space.wheel_torque -> mux -> actuation_input.
    The observers read the controllers' ``twip_error`` / ``observer_measured``
    and ``observer_model_rate`` and feed D_w, D_c back; they freeze in flight
    (task_space.flight_mode). Their outputs depend only on their discrete
    state, so these loops are not algebraic.
    """
    sensed = projection if isinstance(projection, SensedState) else SensedState(
        wslip_state=projection.GetOutputPort("wslip_state"),
        twip_state=projection.GetOutputPort("twip_state"),
        wheel_slip=projection.GetOutputPort("wheel_slip"))
    tvlqr = builder.AddNamedSystem("tvlqr", TvlqrWheelController(plant, config.tvlqr))
    task = builder.AddNamedSystem("task_space", TaskSpaceController(plant, config.task_space))
    mux = builder.AddNamedSystem("actuation_mux", ActuationMux())
    builder.Connect(sensed.twip_state, tvlqr.GetInputPort("twip_state"))
    if sensed.wheel_slip is not None and config.tvlqr.slip_gain > 0.0:
        builder.Connect(sensed.wheel_slip, tvlqr.GetInputPort("wheel_slip"))
    builder.Connect(reference_port, tvlqr.GetInputPort("reference"))
    builder.Connect(reference_port, task.GetInputPort("reference"))
    builder.Connect(plant_state, task.GetInputPort("plant_state"))
    builder.Connect(sensed.wslip_state, task.GetInputPort("wslip_state"))
    builder.Connect(tvlqr.GetOutputPort("wheel_torque"), task.GetInputPort("stance_wheel_torque"))
    if config.observers_use_applied_torque and applied_actuation is not None:
        for ctrl in (tvlqr, task):
            builder.Connect(applied_actuation, ctrl.GetInputPort("applied_actuation"))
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
        reference = constant_reference(leg_length=standing_leg_length(station_config))
    source = builder.AddNamedSystem("reference", ReferenceSource(reference))
    controllers = add_stance_controllers(builder, plant, projection, source.get_output_port(),
                                         controller_config, **station_wiring(station))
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
