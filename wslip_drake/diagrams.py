"""Diagram builders: every system named, connected by port name.

- :func:`make_view_robot_diagram`: station -> state projection -> demo
  balance controller -> station, with a command schedule (balance, roll,
  turn, stop) for ``apps/view_robot.py``.
- :func:`add_stance_controllers`: the paper's 500 Hz controllers (TV-LQR,
  two super-twisting observers, task-space QP, actuation mux) wired between a
  station, its state projection and a ``reference`` port.
- :func:`make_stance_control_diagram`: station -> projection -> controllers
  -> station, following a given :class:`TrackingReference`.
- :func:`diagram_builders`: name -> zero-argument builder of every diagram the
  project builds, for ``apps/draw_diagrams.py`` and its test.

Visualization is attached only when a ``meshcat`` is passed.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantValueSource,
    ConstantVectorSource,
    LogVectorOutput,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config import ControllerConfig, ViewRobotConfig
from wslip_drake.control.demo_balance import DemoBalanceController
from wslip_drake.control.observers import SuperTwistingObserver
from wslip_drake.control.references import TrackingReference, constant_reference
from wslip_drake.control.task_space import ActuationMux, TaskSpaceController
from wslip_drake.control.tvlqr import TvlqrWheelController
from wslip_drake.projection import StateProjection
from wslip_drake.station import STANDING_JOINT_ANGLES, StationConfig, make_nezha_station
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording
from wslip_drake.wslip.closed_loop import make_wslip_jump_diagram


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


def add_stance_controllers(builder, station, projection, reference_port,
                           config: ControllerConfig) -> StanceControllers:
    """Add and wire the tracking controllers of Sec. V (see the module docstring).

    Data path: projection.twip_state -> tvlqr -> (stance) task_space.wheel_torque;
    task_space.joint_torque, task_space.wheel_torque -> mux -> station.actuation.
    The observers read the controllers' ``twip_error`` / ``observer_measured``
    and ``observer_model_rate`` and feed D_w, D_c back; they freeze in flight
    (task_space.flight_mode). Their outputs depend only on their discrete
    state, so these loops are not algebraic.
    """
    plant = station.GetSubsystemByName("plant")
    tvlqr = builder.AddNamedSystem("tvlqr", TvlqrWheelController(plant, config.tvlqr))
    task = builder.AddNamedSystem("task_space", TaskSpaceController(plant, config.task_space))
    mux = builder.AddNamedSystem("actuation_mux", ActuationMux())
    builder.Connect(projection.GetOutputPort("twip_state"), tvlqr.GetInputPort("twip_state"))
    builder.Connect(reference_port, tvlqr.GetInputPort("reference"))
    builder.Connect(reference_port, task.GetInputPort("reference"))
    builder.Connect(station.GetOutputPort("state"), task.GetInputPort("plant_state"))
    builder.Connect(projection.GetOutputPort("wslip_state"), task.GetInputPort("wslip_state"))
    builder.Connect(tvlqr.GetOutputPort("wheel_torque"), task.GetInputPort("stance_wheel_torque"))
    builder.Connect(task.GetOutputPort("joint_torque"), mux.GetInputPort("joint_torque"))
    builder.Connect(task.GetOutputPort("wheel_torque"), mux.GetInputPort("wheel_torque"))
    builder.Connect(mux.GetOutputPort("actuation"), station.GetInputPort("actuation"))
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
    station = builder.AddNamedSystem(
        "station", make_nezha_station(station_config, meshcat=meshcat))
    plant = station.GetSubsystemByName("plant")
    projection = builder.AddNamedSystem("projection", StateProjection(plant, station_config))
    builder.Connect(station.GetOutputPort("state"), projection.GetInputPort("plant_state"))
    if reference is None:
        reference = constant_reference(leg_length=standing_leg_length(plant, projection))
    source = builder.AddNamedSystem(
        "reference", ConstantValueSource(AbstractValue.Make(reference)))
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
    """The robot on its terrain, balanced and driven by the demo controller."""
    config = config or ViewRobotConfig()
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_nezha_station(config.station,
                                                                   meshcat=meshcat))
    plant = station.GetSubsystemByName("plant")
    projection = builder.AddNamedSystem("projection", StateProjection(plant, config.station))
    leg_length = standing_leg_length(plant, projection)
    controller = builder.AddNamedSystem(
        "demo_controller",
        DemoBalanceController(plant, joint_targets=STANDING_JOINT_ANGLES,
                              leg_length=leg_length, config=config.demo),
    )
    command = builder.AddNamedSystem("command", TrajectorySource(demo_command_schedule(config)))
    builder.Connect(station.GetOutputPort("state"), projection.GetInputPort("plant_state"))
    builder.Connect(station.GetOutputPort("state"), controller.GetInputPort("plant_state"))
    builder.Connect(projection.GetOutputPort("twip_state"), controller.GetInputPort("twip_state"))
    builder.Connect(command.get_output_port(), controller.GetInputPort("command"))
    builder.Connect(controller.GetOutputPort("actuation"), station.GetInputPort("actuation"))
    for name, port in (("twip_log", projection.GetOutputPort("twip_state")),
                       ("command_log", command.get_output_port()),
                       ("actuation_log", controller.GetOutputPort("actuation"))):
        logger = LogVectorOutput(port, builder, publish_period=0.01)
        logger.set_name(name)
    builder.ExportOutput(station.GetOutputPort("state"), "state")
    builder.ExportOutput(projection.GetOutputPort("twip_state"), "twip_state")
    builder.ExportOutput(projection.GetOutputPort("wslip_state"), "wslip_state")
    builder.ExportOutput(controller.GetOutputPort("actuation"), "actuation")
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
    # Command rows (forward_speed_ref, yaw_rate_ref).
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
            for name in ("twip_log", "command_log", "actuation_log")}
    return ViewRobotLog(
        t=logs["twip_log"].sample_times(),
        twip=logs["twip_log"].data(),
        command=logs["command_log"].data(),
        actuation=logs["actuation_log"].data(),
    )


def diagram_builders() -> dict:
    """Every diagram the project builds, by name (default configurations)."""
    return {
        "station": lambda: make_nezha_station(),
        "view_robot": lambda: make_view_robot_diagram(),
        "stance_control": lambda: make_stance_control_diagram(),
        "wslip_jump": lambda: make_wslip_jump_diagram().diagram,
    }
