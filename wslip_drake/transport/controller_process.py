"""The controller's process: the estimator, planners, switcher and controllers.

:func:`make_controller_diagram` is the controller's side of the jump
(:func:`~wslip_drake.scenarios.jump_parts.add_jump_controller`) on the
robot's model, its inputs the devices' samples ("imu_samples",
"joint_angles_samples", "drive_torque_samples"); its output the ``actuation``.
:func:`run_controller` is driven by the samples, as a robot's control loop
is by its IMU: its context's time is the samples' time. On the samples of
each millisecond it advances to that time (the events up to it see the
samples, as in one process), publishes, at t = 0 and at each odd
millisecond, the ``actuation`` and its status, then handles that time's
events. A sample older
than the last one taken (stale) or one that does not decode (malformed) is
counted and ignored; in ``realtime`` mode, samples that arrive together are
taken together (the controller catches up to the newest).

With ``requests`` (``apps/controller_lcm.py --requests``) it is driven and
jumped by the request channel's messages (``lcmtypes.nezha_request_t``), as
``apps/teleop.py`` by a person: a speed and yaw-rate command, and a jump per
rise of the request's count.

A jump starts only once the estimate is consistent (the estimator's
``estimate_ready``, :class:`~wslip_drake.estimator.StateEstimatorConfig`
``settle_time``): a request before is refused.
"""

import signal
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import PassThrough

from wslip_drake.config import JumpConfig
from wslip_drake.diagrams import LiveCommands
from wslip_drake.logging import add_loggers, seed_log_samples
from wslip_drake.scenarios.jump import JumpPlan, plan_jump, run_record
from wslip_drake.scenarios.jump_parts import add_jump_controller
from wslip_drake.sensors import SensorPorts
from wslip_drake.station import ACTUATOR_NAMES, make_nezha_station
from wslip_drake.transport.messages import (
    MalformedMessage,
    SampleFifo,
    check_process_line,
    decode_imu,
    decode_joints,
    decode_request,
    encode_command,
    encode_status,
)

N_JOINTS = len(ACTUATOR_NAMES)


def robot_model(config: JumpConfig):
    """(station, its plant): the controller's model of the robot, the same
    plant the simulator's station holds (default pose included); the station
    is not simulated, only kept alive with its plant."""
    station = make_nezha_station(config.station)
    return station, station.GetSubsystemByName("plant")


class CommandInputs(LeafSystem):
    """Drive and jump commands from outside the diagram (the request channel),
    as the outputs a live command source has (:class:`~wslip_drake.diagrams.LiveCommands`).

    .. pydrake_system::

        name: CommandInputs
        input_ports:
        - drive_command
        - jump_request
        output_ports:
        - drive_command
        - jump_request

    ``drive_command`` (speed [m/s], yaw rate [rad/s]); ``jump_request``
    (jumps requested so far, the latest one's apex [m]): passed through.
    """

    def __init__(self):
        super().__init__()
        for name in ("drive_command", "jump_request"):
            port = self.DeclareVectorInputPort(name, 2)
            self.DeclareVectorOutputPort(
                name, 2, lambda context, output, port=port: output.SetFromVector(
                    port.Eval(context)),
                prerequisites_of_calc={self.input_port_ticket(port.get_index())})


def make_controller_diagram(config: JumpConfig, plan: JumpPlan | None = None, *,
                            requests: bool = False):
    """The controller's side of the jump with its loggers, named
    "nezha_controller" (the plan: :func:`plan_jump`'s, computed if None).
    With ``requests``, the jumps and the drive come from its ``drive_command``
    and ``jump_request`` inputs (:class:`CommandInputs`, the request channel;
    the teleop app's drive reference and jump gate, default configuration)
    instead of the config's scheduled jump.
    Inputs ``imu``, ``joint_angles`` (the devices' FIFOs, as
    :mod:`wslip_drake.sensors` lays them out) and ``drive_torque`` (the
    drives' newest torques);
    outputs ``actuation``, ``estimate_ready`` and the jump's records
    (``event_times``, ``jump``, ``phase``, ``sensor_faults``, ...)."""
    check_process_line(config)
    if plan is None:
        plan = plan_jump(config, requests=() if requests else None)
    station, plant = robot_model(config)
    builder = DiagramBuilder()
    commands = None
    if requests:
        commands = LiveCommands(source=CommandInputs())
    # The samples as they arrive, in the layout of the devices' outputs.
    receivers = {}
    for name, size in (("imu", 6 * config.sensors.imu.fifo),
                       ("joint_angles", N_JOINTS * config.sensors.encoders.fifo),
                       ("drive_torque", N_JOINTS)):
        receivers[name] = builder.AddNamedSystem(f"{name}_samples", PassThrough(size))
        builder.ExportInput(receivers[name].get_input_port(), name)
    controller = add_jump_controller(
        builder, config, plan, plant=plant,
        sensors=SensorPorts(**{name: r.get_output_port() for name, r in receivers.items()}),
        commands=commands, log=True)
    if commands is not None:
        for name in ("drive_command", "jump_request"):
            builder.ExportInput(commands.source.GetInputPort(name), name)
    for name, port in controller.outputs.items():
        builder.ExportOutput(port, name)
    builder.ExportOutput(builder.GetSubsystemByName("state_estimator")
                         .get_estimate_ready_output_port(), "estimate_ready")
    add_loggers(builder, controller.logged)
    diagram = builder.Build()
    diagram.set_name("nezha_controller")
    diagram.robot_model = station  # keeps the model's plant alive with the diagram
    return diagram


@dataclass
class SampleInbox:
    """The devices' samples as they arrive, in order, and what was thrown away."""

    counts_per_revolution: int
    # (utime, sample) in arrival order, not yet taken.
    imu: list = field(default_factory=list)
    joints: list = field(default_factory=list)
    received: int = 0
    malformed: int = 0
    stale: int = 0
    # The newest utime taken (older samples are stale).
    taken: int = -1

    def on_imu(self, data: bytes) -> None:
        try:
            stamp, sample = decode_imu(data)
        except MalformedMessage:
            self.malformed += 1
            return
        self._keep(self.imu, stamp, sample)

    def on_joints(self, data: bytes) -> None:
        try:
            stamp, angles, torques = decode_joints(data, self.counts_per_revolution)
        except MalformedMessage:
            self.malformed += 1
            return
        self._keep(self.joints, stamp, (angles, torques))

    def _keep(self, queue: list, stamp: int, value) -> None:
        if (stamp == self.taken or queue and stamp == queue[-1][0]) and stamp == 0:
            return  # the simulator's first samples again, until it is answered
        if stamp <= self.taken or (queue and stamp <= queue[-1][0]):
            self.stale += 1
            return
        self.received += 1
        queue.append((stamp, value))

    def complete(self) -> list[int]:
        """The utimes of which both samples are in, oldest first."""
        joints = {stamp for stamp, _ in self.joints}
        return [stamp for stamp, _ in self.imu if stamp in joints]

    def take(self, stamp: int) -> tuple[np.ndarray, tuple]:
        """The two samples of ``stamp``; older ones are dropped."""
        imu = next(v for s, v in self.imu if s == stamp)
        joints = next(v for s, v in self.joints if s == stamp)
        self.imu = [(s, v) for s, v in self.imu if s > stamp]
        self.joints = [(s, v) for s, v in self.joints if s > stamp]
        self.taken = stamp
        return imu, joints


@dataclass
class ControllerRun:
    """What :func:`run_controller` did."""

    # run_record of the controller's diagram (its logs and the jump's records).
    record: dict
    # The process line's figures: mode, ticks, commands published, samples
    # received, malformed, stale, samples skipped (realtime), why it stopped.
    transport: dict = field(default_factory=dict)


class StopRequested:
    """SIGINT / SIGTERM as a flag the loop reads between ticks (never inside a
    tick: the diagram's Python callbacks are not interrupted)."""

    def __init__(self):
        self.requested = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, signum, frame) -> None:
        self.requested = True


@dataclass
class RequestInbox:
    """The newest drive and jump request (none yet: stand still, no jump)."""

    drive: np.ndarray = field(default_factory=lambda: np.zeros(2))
    jump: np.ndarray = field(default_factory=lambda: np.array([0.0, np.nan]))
    stamp: int = -1
    received: int = 0
    malformed: int = 0
    stale: int = 0

    def on_request(self, data: bytes) -> None:
        try:
            stamp, drive, jump = decode_request(data)
        except MalformedMessage:
            self.malformed += 1
            return
        if stamp <= self.stamp:
            self.stale += 1
            return
        self.received += 1
        self.stamp, self.drive, self.jump = stamp, drive, jump


def run_controller(config: JumpConfig, lcm: DrakeLcm, *, stop: StopRequested | None = None,
                   requests: bool = False, log=print) -> ControllerRun:
    """Control the robot of ``config`` over ``lcm`` (see the module doc) until
    ``stop`` is requested or no sample has come for ``lcm.sensor_timeout``.
    With ``requests``: driven and jumped by the request channel's messages
    (:func:`make_controller_diagram`)."""
    lc, channels = config.lcm, config.lcm.channels
    diagram = make_controller_diagram(config, requests=requests)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    inputs = {name: diagram.GetInputPort(name) for name in ("imu", "joint_angles")}
    applied = diagram.GetInputPort("drive_torque")
    fifos = {"imu": SampleFifo(6, config.sensors.imu.fifo),
             "joint_angles": SampleFifo(N_JOINTS, config.sensors.encoders.fifo)}
    outputs = {name: diagram.GetOutputPort(name)
               for name in ("actuation", "phase", "jump", "event_times", "estimate_ready",
                            "sensor_faults")}
    inbox = SampleInbox(counts_per_revolution=2 ** int(config.sensors.encoders.bits))
    lcm.Subscribe(channels.imu, inbox.on_imu)
    lcm.Subscribe(channels.joints, inbox.on_joints)
    orders = RequestInbox()
    if requests:
        lcm.Subscribe(channels.request, orders.on_request)
    stop = stop or StopRequested()
    dt = config.station.time_step
    published = skipped = 0
    reason = "stopped"

    def next_samples(timeout: float) -> int | None:
        """The utime of the next complete sample pair (realtime: the newest),
        waiting up to ``timeout``; None on a stop request or time-out."""
        deadline = time.perf_counter() + timeout
        while True:
            if lc.mode != "lockstep":
                while lcm.HandleSubscriptions(0):  # all that came: the newest is taken
                    pass
            ready = inbox.complete()
            if ready:
                return ready[0] if lc.mode == "lockstep" else ready[-1]
            if stop.requested or time.perf_counter() >= deadline:
                return None
            lcm.HandleSubscriptions(20)

    def take(stamp: int) -> None:
        imu, (angles, torques) = inbox.take(stamp)
        fifos["imu"].push(imu)
        fifos["joint_angles"].push(angles)
        for name, port in inputs.items():
            port.FixValue(context, fifos[name].values)
        applied.FixValue(context, torques)
        if requests:
            diagram.GetInputPort("drive_command").FixValue(context, orders.drive)
            diagram.GetInputPort("jump_request").FixValue(context, orders.jump)

    def publish(t: float) -> None:
        nonlocal published
        started, refused, _ = outputs["jump"].Eval(context)
        lcm.Publish(channels.status, encode_status(
            t, phase=int(outputs["phase"].Eval(context)[0]), jumps_started=int(started),
            jumps_refused=int(refused), touchdown_time=outputs["event_times"].Eval(context)[2],
            estimate_ready=bool(outputs["estimate_ready"].Eval(context)[0]),
            sensor_faults=int(outputs["sensor_faults"].Eval(context)[0])))
        lcm.Publish(channels.command, encode_command(t, outputs["actuation"].Eval(context)))
        published += 1

    first = next_samples(lc.startup_timeout)
    if first is None:
        raise TimeoutError(f"no sensor samples on {channels.imu} and {channels.joints} "
                           f"within lcm.startup_timeout ({lc.startup_timeout:g} s)")
    n = int(round(first * 1e-6 / dt))
    take(first)
    context.SetTime(n * dt)
    seed_log_samples(diagram, context)
    simulator.Initialize()
    publish(n * dt)
    last_published = n
    # The events of the sample's time (with the sample), as in one process:
    # there the devices' update at t_n and the controllers' events at t_n are
    # simultaneous, and an event between t_n and t_n+1 sees the device updated.
    simulator.AdvancePendingEvents()
    while True:
        stamp = next_samples(lc.sensor_timeout)
        if stamp is None:
            reason = "stop requested" if stop.requested else (
                f"no samples for {lc.sensor_timeout:g} s")
            break
        m = int(round(stamp * 1e-6 / dt))
        skipped += max(0, m - n - 1)
        take(stamp)
        simulator.AdvanceTo(m * dt)  # the events in (t_n, t_m): the sample is newer
        n = m
        if n % 2 == 1 or n - last_published >= 2:
            publish(n * dt)
            last_published = n
        simulator.AdvancePendingEvents()
    transport = dict(mode=lc.mode, ticks=n, commands_published=published,
                     samples_received=inbox.received, malformed=inbox.malformed + orders.malformed,
                     stale=inbox.stale + orders.stale, samples_skipped=skipped,
                     requests_received=orders.received, stopped=reason)
    return ControllerRun(record=run_record(diagram, context), transport=transport)

