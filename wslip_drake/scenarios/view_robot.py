"""The rolling demo of ``apps/view_robot.py``: the robot on its terrain,
balanced and driven by the paper's stance controllers along a command
schedule (balance, roll, turn, stop)."""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config import ViewRobotConfig
from wslip_drake.control.references import ReferenceSource, reference_from_samples
from wslip_drake.diagrams import add_stance_controllers, add_station, station_wiring
from wslip_drake.logging import log_name
from wslip_drake.projection import standing_leg_length
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording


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
        times, leg_length=np.full(len(times), standing_leg_length(config.station)),
        forward_speed=command[0], yaw_rate=command[1])
    # A ConstantValueSource would deep-copy this plan at every time step;
    # ReferenceSource computes its output once.
    source = builder.AddNamedSystem("reference", ReferenceSource(reference))
    controllers = add_stance_controllers(builder, plant, projection,
                                         source.get_output_port(), config.controllers,
                                         **station_wiring(station))
    actuation = controllers.mux.GetOutputPort("actuation")
    for name, port in (("twip", projection.GetOutputPort("twip_state")),
                       ("actuation", actuation)):
        logger = LogVectorOutput(port, builder, publish_period=0.01)
        logger.set_name(log_name(name))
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
    logs = {name: diagram.GetSubsystemByName(log_name(name)).FindLog(context)
            for name in ("twip", "actuation")}
    t = logs["twip"].sample_times()
    source = diagram.GetSubsystemByName("reference")
    reference = source.get_output_port().Eval(source.GetMyContextFromRoot(context))
    samples = [reference.sample(ti) for ti in t]
    return ViewRobotLog(
        t=t,
        twip=logs["twip"].data(),
        command=np.array([[s.forward_speed for s in samples],
                          [s.yaw_rate for s in samples]]).reshape(2, len(t)),
        actuation=logs["actuation"].data(),
    )
