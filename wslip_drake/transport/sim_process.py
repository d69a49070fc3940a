"""The simulator's process: the station and the devices Nezha carries.

:func:`make_sim_diagram` is the robot's side of the jump
(:func:`~wslip_drake.scenarios.jump_parts.add_jump_robot`) with the
``actuation`` input exported and the devices' outputs. :func:`run_sim`
steps it one plant step at a time: after each step it publishes the IMU's
and the drives' newest samples (1 kHz); it applies the newest torque
command. Commands come at 500 Hz, each answering the sample of an odd
millisecond (or t = 0) and held for two steps: in one process the
controllers' torque also changes one step after their tick.

- ``lockstep``: before the steps at t = 0 and at each odd millisecond the
  simulator waits for the command answering that sample: deterministic.
- ``realtime``: the steps keep to the wall clock (at ``realtime_rate``);
  each applies the newest command (late steps are counted).

The watchdog: when the awaited command (lockstep: ``lockstep_timeout``) or
any new command (realtime: ``watchdog_timeout``) has not come in time, the
drives damp the joints (``watchdog_damping``, from their own velocities),
ignore further commands, and the run ends ``watchdog_run_on`` later.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from wslip_drake.config import JumpConfig
from wslip_drake.logging import add_loggers, seed_log_samples
from wslip_drake.perturbations import apply_plant_perturbations
from wslip_drake.scenarios.jump import CHECK_PERIOD, fallen, plan_jump, run_record
from wslip_drake.scenarios.jump_parts import add_jump_robot
from wslip_drake.sensors import SENSOR_DEVICES
from wslip_drake.station import ACTUATOR_NAMES, nezha_instance
from wslip_drake.transport.messages import (
    MalformedMessage,
    check_process_line,
    decode_command,
    decode_status,
    encode_imu,
    encode_joints,
    utime,
)
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording

#: While waiting for the controller's first command, the first samples are sent
#: again this often [s].
RESEND_PERIOD = 0.2


def make_sim_diagram(config: JumpConfig, *, meshcat=None):
    """The robot's side of the jump (with its devices and loggers), named
    "nezha_sim". Input ``actuation`` (the drives' commands, through the
    latency of ``config.perturbations``); outputs ``imu`` and
    ``joint_angles`` (the devices' FIFOs), ``drive_torque`` (the drives'
    sampled torques), and the truth's ``state``, ``twip_state``."""
    check_process_line(config)
    builder = DiagramBuilder()
    robot = add_jump_robot(builder, config, meshcat=meshcat, log=True)
    builder.ExportInput(robot.actuation, "actuation")
    builder.ExportOutput(robot.sensors.imu, "imu")
    builder.ExportOutput(robot.sensors.joint_angles, "joint_angles")
    builder.ExportOutput(robot.sensors.drive_torque, "drive_torque")
    for name in ("state", "twip_state"):
        builder.ExportOutput(robot.logged[name], name)
    add_loggers(builder, robot.logged)
    diagram = builder.Build()
    diagram.set_name("nezha_sim")
    return diagram


@dataclass
class CommandInbox:
    """The newest command and status from the controller, and what was thrown away."""

    # (utime, torques) of the newest command; None before the first.
    command: tuple | None = None
    # Wall-clock time of its arrival [s] (time.perf_counter).
    arrived: float = math.nan
    status: object = None
    received: int = 0
    malformed: int = 0
    stale: int = 0

    def on_command(self, data: bytes) -> None:
        try:
            stamp, torques = decode_command(data)
        except MalformedMessage:
            self.malformed += 1
            return
        if self.command is not None and stamp <= self.command[0]:
            self.stale += 1
            return
        self.received += 1
        self.command, self.arrived = (stamp, torques), time.perf_counter()

    def on_status(self, data: bytes) -> None:
        try:
            self.status = decode_status(data)
        except MalformedMessage:
            self.malformed += 1


@dataclass
class SimRun:
    """What :func:`run_sim` did."""

    # run_record of the simulator's diagram (its logs: the truth).
    record: dict
    # The process line's figures: mode, steps, samples published, commands
    # received, malformed, stale, late steps (realtime), why it ended (the
    # jump's end, a fall, the watchdog, the time limit), the watchdog (None:
    # it did not act; else its simulated time, the wall-clock gap and why),
    # the round trips (lockstep: from each awaited sample's publication to its
    # command's arrival [ms]) and the wall time of the steps [s].
    transport: dict = field(default_factory=dict)


def _joint_rate_rows(plant) -> np.ndarray:
    """Rows of the actuated joints' rates in the station's state (actuator order)."""
    instance = nezha_instance(plant)
    nq = plant.num_positions(instance)
    index = plant.GetVelocitiesFromArray(instance, np.arange(plant.num_velocities(), dtype=float))
    return np.array([nq + int(np.flatnonzero(index == plant.GetJointByName(
        n, instance).velocity_start())[0]) for n in ACTUATOR_NAMES])


def run_sim(config: JumpConfig, lcm: DrakeLcm, *, meshcat=None, max_time: float | None = None,
            log=print) -> SimRun:
    """Simulate the jump of ``config`` against a controller process on
    ``lcm`` (see the module doc); stop as :func:`~wslip_drake.scenarios.jump.simulate_jump`
    does (the controller's status: every request handled and balanced
    ``balance_after`` past the touchdown; a fall; the plan's duration), or
    at ``max_time`` if given (then on past the jump), or ``watchdog_run_on``
    after the watchdog acted."""
    lc, channels = config.lcm, config.lcm.channels
    plan = plan_jump(config)
    diagram = make_sim_diagram(config, meshcat=meshcat)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    apply_plant_perturbations(diagram, context, config.perturbations)
    for name in SENSOR_DEVICES:
        device = diagram.GetSubsystemByName(name)
        device.ExecuteInitializationEvents(device.GetMyMutableContextFromRoot(context))
    seed_log_samples(diagram, context)
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    rates = _joint_rate_rows(plant)
    actuation = diagram.GetInputPort("actuation")
    actuation.FixValue(context, np.zeros(len(ACTUATOR_NAMES)))
    visualizer = find_meshcat_visualizer(diagram) if meshcat is not None else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=True)
    simulator.Initialize()
    ports = {name: diagram.GetOutputPort(name)
             for name in ("imu", "joint_angles", "drive_torque", "state")}
    counts = 2 ** int(config.sensors.encoders.bits)

    inbox = CommandInbox()
    lcm.Subscribe(channels.command, inbox.on_command)
    lcm.Subscribe(channels.status, inbox.on_status)
    dt = config.station.time_step
    t_max = max_time if max_time is not None else plan.duration
    check_every = max(1, int(round(CHECK_PERIOD / dt)))
    lockstep = lc.mode == "lockstep"
    n_requests = len(plan.requests)
    published = late = 0
    sent = math.nan
    # Wall-clock time from a sample's publication to its command's arrival [s] (lockstep).
    round_trips = []
    watchdog = None
    t_end = math.inf

    def publish(t: float) -> None:
        nonlocal published, sent  # (samples published, a re-sent first one included)
        sent = time.perf_counter()
        lcm.Publish(channels.imu, encode_imu(t, ports["imu"].Eval(context)[-6:]))
        lcm.Publish(channels.joints, encode_joints(
            t, ports["joint_angles"].Eval(context)[-len(ACTUATOR_NAMES):],
            ports["drive_torque"].Eval(context), counts))
        published += 1

    def wait_for(stamp: int, timeout: float, *, resend=None) -> bool:
        """Handle messages until the command answering ``stamp`` is in (False:
        timed out); ``resend`` every RESEND_PERIOD meanwhile."""
        deadline = time.perf_counter() + timeout
        while inbox.command is None or inbox.command[0] < stamp:
            left = deadline - time.perf_counter()
            if left <= 0.0:
                return False
            if not lcm.HandleSubscriptions(max(1, int(math.ceil(1e3 * min(left, RESEND_PERIOD)))))\
                    and resend is not None:
                resend()
        return True

    def trip(t: float, why: str, gap: float) -> dict:
        log(f"watchdog: {why} for {gap:.3f} s at t = {t:.3f} s: the drives damp the joints")
        return dict(time=t, wall_gap_s=gap, reason=why)

    # The first samples again until the controller answers: LCM keeps no
    # message for a subscriber that comes later.
    publish(0.0)
    if not wait_for(0, lc.startup_timeout, resend=lambda: publish(0.0)):
        watchdog = trip(0.0, "no first command", lc.startup_timeout)
        t_end = lc.watchdog_run_on
    wall_start = time.perf_counter()
    n = 0
    while True:
        t = n * dt
        if watchdog is None:
            if lockstep and (n == 0 or n % 2 == 1):
                if not wait_for(utime(t), lc.lockstep_timeout):
                    watchdog = trip(t, "no command", time.perf_counter() - sent)
                else:
                    round_trips.append(inbox.arrived - sent)
            elif not lockstep:
                while lcm.HandleSubscriptions(0):  # every message that came (one per call)
                    pass
                gap = time.perf_counter() - inbox.arrived
                if gap > lc.watchdog_timeout:
                    watchdog = trip(t, "no new command", gap)
            if watchdog is not None:
                t_end = t + lc.watchdog_run_on
        if watchdog is None:
            actuation.FixValue(context, inbox.command[1])
        else:
            # The drives' own damping on their own velocities.
            actuation.FixValue(context, -lc.watchdog_damping * ports["state"].Eval(context)[rates])
        if not lockstep:
            ahead = wall_start + (n + 1) * dt / lc.realtime_rate - time.perf_counter()
            if ahead > 0.0:
                time.sleep(ahead)
            elif ahead < -dt / lc.realtime_rate:
                late += 1
        simulator.AdvanceTo((n + 1) * dt)
        n += 1
        t = n * dt
        publish(t)
        if n % check_every == 0 or t >= t_max - 1e-9 or t >= t_end - 1e-9:
            status = inbox.status
            done = max_time is None and status is not None and (
                status.jumps_started + status.jumps_refused >= n_requests
                and not math.isnan(status.touchdown_time)
                and t >= status.touchdown_time + config.balance_after + 0.1)
            ended = ("the jump's end" if done else "a fall" if fallen(diagram, context)
                     else "the watchdog" if t >= t_end - 1e-9
                     else "the time limit" if t >= t_max - 1e-9 else None)
            if ended:
                break
    if visualizer is not None:
        publish_recording(visualizer)
    transport = dict(mode=lc.mode, steps=n, samples_published=published,
                     commands_received=inbox.received, malformed=inbox.malformed,
                     stale=inbox.stale, late_steps=late,
                     watchdog=watchdog, ended=ended, round_trip_ms=1e3 * np.array(round_trips),
                     wall_time_s=time.perf_counter() - wall_start)
    return SimRun(record=run_record(diagram, context), transport=transport)
