"""The drive scenario of ``apps/drive.py``: the paper's stance controllers
(Sec. V) balancing, driving, turning, squatting and taking a push.

- :class:`DriveConfig`: the scenario's parameters (a config tree of its own).
- :func:`drive_reference`: the schedule as one :class:`TrackingReference`
  (cubic splines through 10 ms samples; ramps are smooth cosine steps):

  ======================  =============================================
  [0, 0.08 T)             balance at the standing leg length
  0.08 T                  forward speed ramps to ``speed``
  0.3 T                   yaw rate ramps to ``yaw_rate`` (a circle)
  0.5 T                   speed and yaw rate ramp back to zero
  [0.55 T, 0.75 T]        squat: L* = L0 + A w(t) sin(2 pi f (t - 0.55 T)),
                          w a smooth envelope (in and out over 0.5 s)
  [0.75 T, T]             balance (the default push, at 8 s of 10, lands here)
  ======================  =============================================

  T is ``duration``; each ramp lasts ``ramp_time`` (shortened to fit).
- :class:`~wslip_drake.perturbations.TorsoPush` (imported from
  ``perturbations``): a horizontal force along the robot's heading at the
  torso's CoM during [push_time, push_time + push_duration), fed to the
  station's ``applied_spatial_force`` input.
- :class:`WheelTorqueBias`: a constant torque added to each wheel motor's
  (on the wheel about its joint axis, and the reaction on the shank): a
  disturbance that enters the T-WIP exactly like the wheel torques do
  (matched), for the T-WIP observer's tests.
- ``references.ReferenceSource``: a reference on a port whose value is computed
  once (a ``ConstantValueSource`` deep-copies its Python value at every
  time step: ~1 ms per step for this schedule).
- :func:`make_drive_diagram` / :func:`simulate_drive`: the stance-control
  diagram (the wiring of ``diagrams.make_stance_control_diagram``, with the
  reference on a :class:`ReferenceSource`) following a reference, with the
  push; the simulation returns a :class:`DriveLog` of arrays: the states at
  100 Hz, the controllers' commands and estimates at their 500 Hz (every
  command). ``torso_mass_scale`` and
  ``torso_com_shift`` perturb the *simulated* torso only (the controllers
  keep their nominal model) and ``wheel_torque_bias`` adds a
  :class:`WheelTorqueBias`, for the observer comparisons.

The TV-LQR's Riccati horizon defaults to 60 s here, so the whole schedule is
swept once at start-up (~0.2 s for 10 s); with the controllers' default 2 s
receding horizon the 2 s sweep (~40 ms) would be redone at every 25 Hz gain
tick, doubling the run's wall time.

No ``from __future__ import annotations``: pydrake's YAML loader reads the
dataclass annotations.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (
    ExternallyAppliedSpatialForce,
    ExternallyAppliedSpatialForceMultiplexer,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from wslip_drake.config import ControllerConfig, whole_plan_controllers
from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.control.references import (
    ReferenceSource,
    TrackingReference,
    reference_from_samples,
)
from wslip_drake.diagrams import add_stance_controllers, add_station, station_wiring
from wslip_drake.perturbations import TorsoPush, perturb_torso
from wslip_drake.projection import standing_leg_length
from wslip_drake.station import (
    WHEEL_JOINT_NAMES,
    StationConfig,
    nezha_instance,
)
from wslip_drake.visualization import find_meshcat_visualizer, publish_recording

#: Sample spacing of the schedule's splines [s].
SCHEDULE_STEP = 0.01
#: Squat envelope ramp (in and out) [s], shortened to fit the squat window.
SQUAT_TAPER = 0.5
#: Phase starts of the schedule, as fractions of the duration.
PHASES = dict(drive=0.08, turn=0.3, stop=0.5, squat=0.55, squat_end=0.75)


@dataclass
class DriveConfig:
    """``apps/drive.py``: balance, drive, turn, squat and an optional push."""

    # The simulated robot and its terrain.
    station: StationConfig = field(default_factory=StationConfig)
    # The paper's tracking controllers; tvlqr.horizon is 60 s here (module doc).
    controllers: ControllerConfig = field(default_factory=whole_plan_controllers)
    # Simulated time [s]; the phases scale with it (module docstring).
    duration: float = bounded(10.0, 0.0, 60.0, lo_open=True)
    # Forward speed of the drive and turn phases [m/s].
    speed: float = bounded(1.0, -1.5, 1.5)
    # Yaw rate of the turn phase [rad/s].
    yaw_rate: float = bounded(1.0, -2.0, 2.0)
    # Duration of each speed / yaw-rate ramp [s].
    ramp_time: float = bounded(1.0, 0.05, 10.0)
    # Leg-length sine amplitude of the squat phase [m] (0: no squat).
    squat_amplitude: float = bounded(0.1, 0.0, 0.12)
    # Leg-length sine frequency of the squat phase [Hz].
    squat_frequency: float = bounded(1.0, 0.0, 2.0, lo_open=True)
    # Push force along the robot's heading at the torso CoM [N] (0: no push).
    push_newtons: float = bounded(0.0, -100.0, 100.0)
    # Push duration [s].
    push_duration: float = bounded(0.2, 0.0, 2.0, lo_open=True)
    # Push start [s] (simulated time).
    push_time: float = bounded(8.0, 0.0, 60.0)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        end = self.push_time + self.push_duration
        if self.push_newtons != 0.0 and end > self.duration:
            raise ConfigError(
                f"{prefix}push_time: the push would end at {end:g} s, after the run's "
                f"duration ({self.duration:g} s); allowed push_time range "
                f"[0, {max(self.duration - self.push_duration, 0.0):g}]")


# ---------------------------------------------------------------------------
# The schedule.


def smooth_step(t, t0: float, width: float):
    """0 before t0, 1 after t0 + width, a half cosine in between."""
    s = np.clip((np.asarray(t, dtype=float) - t0) / width, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(math.pi * s)


def drive_schedule(config: DriveConfig, leg_length: float, times=None) -> dict:
    """The schedule's channels sampled at ``times`` (default: every
    :data:`SCHEDULE_STEP` over [0, duration]): ``times``, ``leg_length``,
    ``forward_speed``, ``yaw_rate``."""
    T = config.duration
    if times is None:
        n = max(2, math.ceil(T / SCHEDULE_STEP - 1e-9) + 1)
        times = np.linspace(0.0, T, n)
    t = np.asarray(times, dtype=float)
    ph = {k: v * T for k, v in PHASES.items()}
    ramp = min(config.ramp_time, ph["turn"] - ph["drive"], ph["squat"] - ph["stop"])
    speed = config.speed * (smooth_step(t, ph["drive"], ramp) - smooth_step(t, ph["stop"], ramp))
    yaw = config.yaw_rate * (smooth_step(t, ph["turn"], ramp) - smooth_step(t, ph["stop"], ramp))
    window = ph["squat_end"] - ph["squat"]
    taper = min(SQUAT_TAPER, 0.25 * window)
    envelope = smooth_step(t, ph["squat"], taper) - smooth_step(t, ph["squat_end"] - taper, taper)
    squat = config.squat_amplitude * envelope * np.sin(
        2.0 * math.pi * config.squat_frequency * (t - ph["squat"]))
    return dict(times=t, leg_length=leg_length + squat, forward_speed=speed, yaw_rate=yaw)


def drive_reference(config: DriveConfig, leg_length: float) -> TrackingReference:
    """The schedule (module docstring) as a :class:`TrackingReference` around
    the standing leg length ``leg_length``."""
    s = drive_schedule(config, leg_length)
    return reference_from_samples(s["times"], leg_length=s["leg_length"],
                                  forward_speed=s["forward_speed"], yaw_rate=s["yaw_rate"])


# ---------------------------------------------------------------------------
# Disturbances (the push, :class:`TorsoPush`, lives in ``perturbations.py``).


class WheelTorqueBias(LeafSystem):
    """A constant extra torque in each wheel motor.

    .. pydrake_system::

        name: WheelTorqueBias
        input_ports:
        - plant_state
        output_ports:
        - spatial_forces

    ``spatial_forces``: for each wheel joint, ``newton_meters`` about the
    joint axis on the wheel and its reaction on the shank, as the motor's own
    torque acts (so it enters the T-WIP through B_c, like a torque bias).
    ``plant_state`` (the station's ``state``) gives the axes' directions; it
    is set on a scratch plant context, overwritten at every evaluation.
    """

    def __init__(self, plant, newton_meters: float):
        super().__init__()
        self._plant = plant
        self._tau = float(newton_meters)
        instance = nezha_instance(plant)
        self._instance = instance
        self._scratch = plant.CreateDefaultContext()
        self._wheels = []  # (wheel body, shank body, joint axis in the wheel frame)
        for name in WHEEL_JOINT_NAMES:
            joint = plant.GetJointByName(name, instance)
            R_BM = joint.frame_on_child().GetFixedPoseInBodyFrame().rotation()
            self._wheels.append((joint.child_body(), joint.parent_body(),
                                 R_BM @ joint.revolute_axis()))
        self._plant_state = self.DeclareVectorInputPort(
            "plant_state", plant.num_multibody_states(instance))
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces,
            prerequisites_of_calc={self.input_port_ticket(self._plant_state.get_index())})

    def _calc_forces(self, context, output):
        plant, ctx = self._plant, self._scratch
        plant.SetPositionsAndVelocities(ctx, self._instance, self._plant_state.Eval(context))
        forces = []
        for wheel, shank, axis_B in self._wheels:
            axis_W = plant.EvalBodyPoseInWorld(ctx, wheel).rotation() @ axis_B
            for body, sign in ((wheel, 1.0), (shank, -1.0)):
                f = ExternallyAppliedSpatialForce()
                f.body_index = body.index()
                f.p_BoBq_B = np.zeros(3)
                f.F_Bq_W = SpatialForce(sign * self._tau * axis_W, np.zeros(3))
                forces.append(f)
        output.set_value(forces)


# ---------------------------------------------------------------------------
# The simulation.


@dataclass
class DriveLog:
    """A drive run: states every 10 ms, commands every 2 ms (each one).

    (Logging the projection's outputs at 500 Hz would cost one more
    projection per tick: with the station's sampled-output plant, a publish
    at t sees the state at t and the controllers' updates at t the state
    after the plant's step at t, so the two never share a cache entry.)
    """

    # Sample times of the states and the plan [s] (100 Hz).
    t: np.ndarray
    # Sample times of the commands, estimates and push [s] (500 Hz).
    t_command: np.ndarray
    # Station state rows (the plant's q, v: 25 x N).
    state: np.ndarray
    # T-WIP state rows (tilt, tilt_rate, forward_speed, yaw_rate).
    twip: np.ndarray
    # W-SLIP state rows (x, z, L, theta, xdot, zdot, Ldot, thetadot).
    wslip: np.ndarray
    # The plan at the sample times: leg length L* [m].
    leg_length_reference: np.ndarray
    # The plan: forward speed [m/s].
    speed_reference: np.ndarray
    # The plan: yaw rate [rad/s].
    yaw_rate_reference: np.ndarray
    # The plan: tilt theta* [rad] of the m_b CoM.
    tilt_reference: np.ndarray
    # The tilt the TV-LQR tracks: theta* less the pendulum CoM's offset angle
    # (the whole pendulum's CoM at theta*, see control/tvlqr.py) [rad].
    tilt_target: np.ndarray
    # Commanded actuation rows (station actuator order) [N m].
    actuation: np.ndarray
    # T-WIP observer estimate D_w rows (zero without observers).
    wheel_disturbance: np.ndarray
    # Upper-body observer estimate D_c rows (zero without observers).
    upper_body_disturbance: np.ndarray
    # Push force applied [N].
    push_force: np.ndarray
    # Hip/knee and wheel torque limits [N m] the controllers were configured with.
    joint_torque_limit: float
    wheel_torque_limit: float
    # Wall-clock time of the simulation (AdvanceTo, after Initialize) [s].
    wall_time: float


def make_drive_diagram(config: DriveConfig, reference: TrackingReference, *, meshcat=None,
                       wheel_torque_bias: float = 0.0, log_period: float = 0.01,
                       command_log_period: float = 0.002):
    """station -> projection -> the stance controllers
    (:func:`~wslip_drake.diagrams.add_stance_controllers`) -> station, following
    ``reference`` (a :class:`ReferenceSource`), with the push (and a
    :class:`WheelTorqueBias` if ``wheel_torque_bias`` is nonzero) on the
    station's ``applied_spatial_force`` and loggers. The same wiring as
    ``diagrams.make_stance_control_diagram``. Returns (diagram, loggers by
    name): the state, twip_state and wslip_state every ``log_period``, the
    actuation, the observers' disturbances and push_force every
    ``command_log_period``.
    """
    builder = DiagramBuilder()
    station, plant, projection = add_station(builder, config.station, meshcat=meshcat)
    source = builder.AddNamedSystem("reference", ReferenceSource(reference))
    controllers = add_stance_controllers(builder, plant, projection,
                                         source.GetOutputPort("reference"), config.controllers,
                                         **station_wiring(station))
    push = builder.AddNamedSystem("torso_push", TorsoPush(
        plant, newtons=config.push_newtons, start=config.push_time,
        duration=config.push_duration))
    builder.Connect(station.GetOutputPort("state"), push.GetInputPort("plant_state"))
    forces = push.GetOutputPort("spatial_forces")
    if wheel_torque_bias != 0.0:
        bias = builder.AddNamedSystem("wheel_torque_bias",
                                      WheelTorqueBias(plant, wheel_torque_bias))
        builder.Connect(station.GetOutputPort("state"), bias.GetInputPort("plant_state"))
        mux = builder.AddNamedSystem("spatial_force_mux",
                                     ExternallyAppliedSpatialForceMultiplexer(2))
        builder.Connect(forces, mux.get_input_port(0))
        builder.Connect(bias.GetOutputPort("spatial_forces"), mux.get_input_port(1))
        forces = mux.get_output_port()
    builder.Connect(forces, station.GetInputPort("applied_spatial_force"))
    ports = {
        "state": station.GetOutputPort("state"),
        "twip_state": projection.GetOutputPort("twip_state"),
        "wslip_state": projection.GetOutputPort("wslip_state"),
        "actuation": controllers.mux.GetOutputPort("actuation"),
        "push_force": push.GetOutputPort("force"),
    }
    for name, observer in (("wheel_disturbance", controllers.twip_observer),
                           ("upper_body_disturbance", controllers.upper_body_observer)):
        if observer is not None:
            ports[name] = observer.GetOutputPort("disturbance")
    loggers = {}
    for name, port in ports.items():
        period = log_period if name in ("state", "twip_state", "wslip_state") \
            else command_log_period
        loggers[name] = LogVectorOutput(port, builder, period)
        loggers[name].set_name(f"{name}_log")
    diagram = builder.Build()
    diagram.set_name("drive")
    return diagram, loggers


def simulate_drive(
    config: DriveConfig | None = None,
    *,
    reference: TrackingReference | None = None,
    torso_mass_scale: float = 1.0,
    torso_com_shift=None,
    wheel_torque_bias: float = 0.0,
    meshcat=None,
    realtime_rate: float = 0.0,
) -> DriveLog:
    """Run ``reference`` (default: :func:`drive_reference` of ``config``) for
    ``config.duration`` from the standing start; see the module docstring.

    With a ``meshcat`` its recording is published there (save it with
    ``visualization.save_recording``).
    """
    config = config or DriveConfig()
    if reference is None:
        reference = drive_reference(config, standing_leg_length(config.station))
    diagram, loggers = make_drive_diagram(config, reference, meshcat=meshcat,
                                          wheel_torque_bias=wheel_torque_bias)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    perturb_torso(plant, plant.GetMyMutableContextFromRoot(context),
                  mass_scale=torso_mass_scale, com_shift=torso_com_shift)
    visualizer = find_meshcat_visualizer(diagram) if meshcat is not None else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=True)
    # Initialize (the TV-LQR's first gain sweep, the t = 0 updates) before
    # the clock starts, as for the benchmark's passive plant.
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(config.duration)
    wall = time.perf_counter() - start
    if visualizer is not None:
        publish_recording(visualizer)
    logs = {name: logger.FindLog(context) for name, logger in loggers.items()}
    t = logs["state"].sample_times()
    samples = [reference.sample(ti) for ti in t]
    tvlqr = diagram.GetSubsystemByName("tvlqr")
    t_command = logs["actuation"].sample_times()
    zeros = np.zeros((4, len(t_command)))
    return DriveLog(
        t=t,
        t_command=t_command,
        state=logs["state"].data(),
        twip=logs["twip_state"].data(),
        wslip=logs["wslip_state"].data(),
        leg_length_reference=np.array([s.leg_length for s in samples]),
        speed_reference=np.array([s.forward_speed for s in samples]),
        yaw_rate_reference=np.array([s.yaw_rate for s in samples]),
        tilt_reference=np.array([s.tilt for s in samples]),
        tilt_target=np.array([tvlqr.reference_state(s)[0][0] for s in samples]),
        actuation=logs["actuation"].data(),
        wheel_disturbance=logs["wheel_disturbance"].data() if "wheel_disturbance" in logs
        else zeros,
        upper_body_disturbance=logs["upper_body_disturbance"].data()
        if "upper_body_disturbance" in logs else zeros,
        push_force=logs["push_force"].data()[0],
        joint_torque_limit=config.controllers.task_space.torque_limit,
        wheel_torque_limit=config.controllers.tvlqr.wheel_torque_limit,
        wall_time=wall,
    )
