"""Diagram builders: every system named, connected by port name.

- :func:`make_view_robot_diagram`: station -> state projection -> demo
  balance controller -> station, with a command schedule (balance, roll,
  turn, stop) for ``apps/view_robot.py``.
- :func:`diagram_builders`: name -> zero-argument builder of every diagram the
  project builds, for ``apps/draw_diagrams.py`` and its test.

Visualization is attached only when a ``meshcat`` is passed.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config import ViewRobotConfig
from wslip_drake.control.demo_balance import DemoBalanceController
from wslip_drake.projection import StateProjection
from wslip_drake.station import STANDING_JOINT_ANGLES, make_nezha_station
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
        "wslip_jump": lambda: make_wslip_jump_diagram().diagram,
    }
