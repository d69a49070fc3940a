"""Perturbations of the *simulated* robot only: the controllers and
planners keep the nominal model.

- :class:`PerturbationConfig`: the ``perturbations`` field of ``JumpConfig``;
  its defaults perturb nothing.
- Plant parameters (torso mass and CoM): :func:`apply_plant_perturbations`
  sets them on the *simulation* context's plant parameters
  (:func:`perturb_torso`); every controller builds its own context from the
  same plant and keeps the nominal values.
- Wheel friction: the wheels' collision material, set before Finalize by
  ``station.make_nezha_station(..., wheel_friction=...)`` so that Drake's
  combination with the terrain's coefficient is ``wheel_friction``.
- Sensing: :class:`SensorModel` ("sensors") between the projection and every
  consumer of the projected state (planners, switcher, controllers) adds
  seeded Gaussian noise to the tilt, tilt rate and forward speed, held per
  500 Hz tick, and NaNs in a sensor-fault window (:func:`add_sensors`).
- Actuation latency: a ``DiscreteTimeDelay`` ("actuation_delay") at the
  plant's time step between the controllers' actuation and the station
  (:func:`add_actuation_delay`).
- A push: :class:`TorsoPush` ("truth_torso_push": it reads the true state) on
  the station's ``applied_spatial_force`` (:func:`add_torso_push`), at a time or a delay
  after the touchdown or the take-off that the simulator's contacts show.

No ``from __future__ import annotations``: pydrake's ``yaml_load_typed``
reads the config dataclass's field types.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ContactResults, ExternallyAppliedSpatialForce
from pydrake.systems.framework import BasicVector, LeafSystem, OutputPort
from pydrake.systems.primitives import DiscreteTimeDelay

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.leg_kinematics import heading
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    WHEEL_BODIES,
    nezha_instance,
    wheel_material_friction,
)

#: Period of the sensor model's noise samples [s]: the controllers' and
#: observers' 500 Hz tick (``TaskSpaceConfig.period``), so each tick sees one
#: fresh sample. (A choice: the paper gives no sensor model.)
SENSOR_PERIOD = 0.002
#: Indices the sensor model perturbs: tilt, tilt rate, forward speed.
TWIP_TILT, TWIP_TILT_RATE, TWIP_SPEED = 0, 1, 2
#: ... and the same quantities in the W-SLIP state (theta, thetadot, xdot).
WSLIP_THETA, WSLIP_THETADOT, WSLIP_XDOT = 3, 7, 4


@dataclass
class PerturbationConfig:
    """Perturbations of the simulated plant, its sensing and actuation only."""

    # Simulated torso mass / its nominal (URDF) mass.
    torso_mass_scale: float = bounded(1.0, 0.5, 2.0)
    # Simulated torso CoM shift forward along the torso's x axis [m].
    torso_com_offset_x: float = bounded(0.0, -0.05, 0.05)
    # The effective wheel-ground Coulomb coefficient (static = dynamic), set through the
    # wheels' material; below 2 x station.terrain.friction (docs/design.md).
    wheel_friction: float = bounded(1.0, 0.0, 2.0, lo_open=True)
    # Gaussian sigma of the sensed tilt noise (T-WIP tilt = W-SLIP theta) [deg].
    # Upper bound 5 deg: far beyond what the controllers hold (a choice).
    tilt_noise_deg: float = bounded(0.0, 0.0, 5.0)
    # Gaussian sigma of the sensed tilt-rate noise (tilt_rate, thetadot) [deg/s].
    tilt_rate_noise_deg_s: float = bounded(0.0, 0.0, 100.0)
    # Gaussian sigma of the sensed forward-speed noise (forward_speed, xdot) [m/s].
    speed_noise_m_s: float = bounded(0.0, 0.0, 1.0)
    # Seed of the sensor noise: tick k's sample is drawn from
    # numpy.random.default_rng([noise_seed, k]).
    noise_seed: int = bounded(0, 0, 2**32 - 1)
    # Actuation latency [s]: a whole number of plant time steps (0-4 ms).
    latency: float = bounded(0.0, 0.0, 0.004)
    # Push along the robot's heading at the torso CoM [N] (0: no push).
    push_newtons: float = bounded(0.0, -100.0, 100.0)
    # Push start (simulated time) [s]. Default 1.0 s: in the approach, before
    # the jump starts (switcher.jump_start_time 1.5 s).
    push_time: float = bounded(1.0, 0.0, 60.0)
    # Push duration [s]. Default 0.1 s (a short shove, like the drive's 0.2 s).
    push_duration: float = bounded(0.1, 0.0, 2.0, lo_open=True)
    # Push start this long after the robot's touchdown [s] (the wheels' first contact after a
    # flight, from the simulator's contacts) instead of at push_time; negative: off.
    push_after_touchdown_s: float = bounded(-1.0, -1.0, 10.0)
    # Push start this long after the robot's take-off [s] (the wheels' last contact before a
    # flight) instead of at push_time; negative: off.
    push_after_takeoff_s: float = bounded(-1.0, -1.0, 10.0)
    # Start of a sensor fault [s]: the sensed tilt and tilt rate are NaN over
    # [sensor_fault_time, sensor_fault_time + sensor_fault_duration); negative: no fault.
    sensor_fault_time: float = bounded(-1.0, -1.0, 60.0)
    # Duration of the sensor fault [s].
    sensor_fault_duration: float = bounded(0.1, 0.0, 10.0, lo_open=True)

    def validate(self, path: str = "") -> None:
        """Cross-field checks of this block alone (see :meth:`check_station`)."""
        if self.push_after_touchdown_s >= 0.0 and self.push_after_takeoff_s >= 0.0:
            prefix = f"{path}." if path else ""
            raise ConfigError(
                f"{prefix}push_after_takeoff_s: give one push start, after the touchdown or "
                f"after the take-off; got both (push_after_touchdown_s "
                f"{self.push_after_touchdown_s:g} s); allowed: negative (off) for one of them")

    @property
    def push_event(self) -> tuple[str, float] | None:
        """("touchdown" or "takeoff", delay [s]) of an event-timed push, or None."""
        if self.push_after_touchdown_s >= 0.0:
            return "touchdown", self.push_after_touchdown_s
        if self.push_after_takeoff_s >= 0.0:
            return "takeoff", self.push_after_takeoff_s
        return None

    def check_station(self, station, path: str = "") -> None:
        """Checks against the simulated station (a StationConfig): the wheel
        friction is reachable with the terrain's, the latency is a whole number
        of plant steps. Errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        wheel_material_friction(self.wheel_friction, station.terrain.friction,
                                name=f"{prefix}wheel_friction")
        latency_steps(self.latency, station.time_step, name=f"{prefix}latency")

    @property
    def sensing_perturbed(self) -> bool:
        """Whether a :class:`SensorModel` goes into the diagram."""
        return (self.tilt_noise_deg > 0.0 or self.tilt_rate_noise_deg_s > 0.0
                or self.speed_noise_m_s > 0.0 or self.sensor_fault_time >= 0.0)

    @property
    def torso_perturbed(self) -> bool:
        """Whether the simulated torso's parameters differ from the nominal."""
        return self.torso_mass_scale != 1.0 or self.torso_com_offset_x != 0.0


def latency_steps(latency: float, time_step: float, *, name: str = "latency") -> int:
    """``latency`` in plant steps; a ConfigError unless it is a whole number of them."""
    steps = round(latency / time_step)
    if abs(steps * time_step - latency) > 1e-9:
        raise ConfigError(
            f"{name}: {latency:g} s is not a whole number of plant time steps "
            f"({time_step:g} s); allowed: multiples of {time_step:g} s in [0, 0.004]")
    return int(steps)


# ---------------------------------------------------------------------------
# Plant parameters.


def perturb_torso(plant, plant_context, *, mass_scale: float = 1.0, com_shift=None) -> None:
    """Scale the simulated torso's mass and shift its CoM (torso frame) [m] in
    ``plant_context``'s parameters (Drake keeps the unit inertia, so the
    rotational inertia scales with the mass)."""
    torso = plant.GetBodyByName(BASE_BODY, nezha_instance(plant))
    if mass_scale != 1.0:
        torso.SetMass(plant_context, torso.default_mass() * mass_scale)
    if com_shift is not None:
        torso.SetCenterOfMassInBodyFrame(
            plant_context, torso.default_com() + np.asarray(com_shift, dtype=float))


def apply_plant_perturbations(diagram, context, config: PerturbationConfig) -> None:
    """Set the torso's mass and CoM of ``config`` on the station plant's
    parameters in the root ``context`` of ``diagram`` (which holds a subsystem
    "station" with its "plant"). The controllers' own plant contexts keep the
    nominal values."""
    if not config.torso_perturbed:
        return
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    shift = [config.torso_com_offset_x, 0.0, 0.0] if config.torso_com_offset_x else None
    perturb_torso(plant, plant.GetMyMutableContextFromRoot(context),
                  mass_scale=config.torso_mass_scale, com_shift=shift)


# ---------------------------------------------------------------------------
# Sensing.


class SensorModel(LeafSystem):
    """The projected state as the robot's estimator would see it.

    .. pydrake_system::

        name: SensorModel
        input_ports:
        - wslip_state
        - twip_state
        output_ports:
        - wslip_state
        - twip_state

    Every :data:`SENSOR_PERIOD` tick k, a periodic discrete update draws
    n_k = sigma * N(0, 1)^3 from ``numpy.random.default_rng([seed, k])``
    (tilt [rad], tilt rate [rad/s], forward speed [m/s]) into the discrete
    state, held until the next tick (the default state holds tick 0's). The
    outputs are the inputs plus n_k: the same tilt sample on twip tilt and
    W-SLIP theta, the rate sample on tilt_rate and thetadot, the speed sample
    on forward_speed and xdot. Over [fault_time, fault_time + fault_duration)
    the tilt and its rate (both ports) are NaN.
    """

    def __init__(self, config: PerturbationConfig, *, period: float = SENSOR_PERIOD):
        super().__init__()
        self._sigma = np.array([math.radians(config.tilt_noise_deg),
                                math.radians(config.tilt_rate_noise_deg_s),
                                config.speed_noise_m_s])
        self._seed = int(config.noise_seed)
        self._period = float(period)
        self._fault = (config.sensor_fault_time,
                       config.sensor_fault_time + config.sensor_fault_duration) \
            if config.sensor_fault_time >= 0.0 else None
        self._noise = self.DeclareDiscreteState(self.noise_sample(0))
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self._wslip_in = self.DeclareVectorInputPort("wslip_state", 8)
        self._twip_in = self.DeclareVectorInputPort("twip_state", 4)
        ticket = {self.xd_ticket(), self.time_ticket()}
        self._wslip_out = self.DeclareVectorOutputPort(
            "wslip_state", BasicVector(8), self._calc_wslip,
            prerequisites_of_calc=ticket | {self.input_port_ticket(self._wslip_in.get_index())})
        self._twip_out = self.DeclareVectorOutputPort(
            "twip_state", BasicVector(4), self._calc_twip,
            prerequisites_of_calc=ticket | {self.input_port_ticket(self._twip_in.get_index())})

    def get_wslip_state_input_port(self):
        return self._wslip_in

    def get_twip_state_input_port(self):
        return self._twip_in

    def get_wslip_state_output_port(self):
        return self._wslip_out

    def get_twip_state_output_port(self):
        return self._twip_out

    def noise_sample(self, k: int) -> np.ndarray:
        """Tick k's noise (tilt [rad], tilt rate [rad/s], speed [m/s])."""
        return self._sigma * np.random.default_rng([self._seed, int(k)]).standard_normal(3)

    def _update(self, context, discrete_state):
        k = round(context.get_time() / self._period)
        discrete_state.get_mutable_vector(self._noise).SetFromVector(self.noise_sample(k))

    def _faulty(self, t: float) -> bool:
        return self._fault is not None and self._fault[0] <= t < self._fault[1]

    def _calc_wslip(self, context, output):
        n = context.get_discrete_state(self._noise).get_value()
        x = self._wslip_in.Eval(context).copy()
        x[WSLIP_THETA] += n[0]
        x[WSLIP_THETADOT] += n[1]
        x[WSLIP_XDOT] += n[2]
        if self._faulty(context.get_time()):
            x[[WSLIP_THETA, WSLIP_THETADOT]] = math.nan
        output.SetFromVector(x)

    def _calc_twip(self, context, output):
        n = context.get_discrete_state(self._noise).get_value()
        x = self._twip_in.Eval(context).copy()
        x[TWIP_TILT] += n[0]
        x[TWIP_TILT_RATE] += n[1]
        x[TWIP_SPEED] += n[2]
        if self._faulty(context.get_time()):
            x[[TWIP_TILT, TWIP_TILT_RATE]] = math.nan
        output.SetFromVector(x)


@dataclass
class SensedState:
    """The projected-state ports the planners, switcher and controllers read."""

    # W-SLIP state (x, z, L, theta, xdot, zdot, Ldot, thetadot).
    wslip_state: OutputPort
    # T-WIP state (tilt, tilt_rate, forward_speed, yaw_rate).
    twip_state: OutputPort
    # Wheel slip speeds (left, right) [m/s] for the traction control (None: none).
    wheel_slip: OutputPort | None = None


def add_sensors(builder, projection, config: PerturbationConfig) -> SensedState:
    """The sensed state: the projection's own ports without sensor
    perturbations (nothing is added), else a :class:`SensorModel` ("sensors")
    fed by the projection; the wheel slip is the projection's."""
    slip = projection.GetOutputPort("wheel_slip")
    if not config.sensing_perturbed:
        return SensedState(wslip_state=projection.GetOutputPort("wslip_state"),
                           twip_state=projection.GetOutputPort("twip_state"), wheel_slip=slip)
    sensors = builder.AddNamedSystem("sensors", SensorModel(config))
    for name in ("wslip_state", "twip_state"):
        builder.Connect(projection.GetOutputPort(name), sensors.GetInputPort(name))
    return SensedState(wslip_state=sensors.get_wslip_state_output_port(),
                       twip_state=sensors.get_twip_state_output_port(), wheel_slip=slip)


# ---------------------------------------------------------------------------
# Actuation.


def add_actuation_delay(builder, station, config: PerturbationConfig, time_step: float):
    """The input port the controllers' actuation goes to: the station's
    ``actuation`` without latency, else a DiscreteTimeDelay
    ("actuation_delay") of latency / time_step plant steps in front of it.

    The delay updates with the plant (same period, same instants). Its own
    sampling is one step: all updates at t_k see the state before t_k, so the
    plant's step at t_k reads what the delay sampled at t_{k-1}, and a
    DiscreteTimeDelay of m steps adds m more. Hence m = n - 1: the plant's
    step at t_k applies the actuation it would have applied at t_{k-n}
    without latency, n steps on top of the controllers' own 1-3 ms.
    """
    steps = latency_steps(config.latency, time_step, name="perturbations.latency")
    if steps == 0:
        return station.GetInputPort("actuation")
    delay = builder.AddNamedSystem(
        "actuation_delay", DiscreteTimeDelay(time_step, steps - 1, len(ACTUATOR_NAMES)))
    builder.Connect(delay.get_output_port(), station.GetInputPort("actuation"))
    return delay.get_input_port()


# ---------------------------------------------------------------------------
# The push.


#: Wheel contact lost for this long is a take-off (brief bounces are not) [s].
AIRBORNE_AFTER = 0.02


class TorsoPush(LeafSystem):
    """A horizontal push on the torso, along the robot's heading.

    .. pydrake_system::

        name: TorsoPush
        input_ports:
        - plant_state
        - contact_results (optional)
        output_ports:
        - spatial_forces
        - force

    ``plant_state`` is the station's ``state`` (read only during the push,
    for the heading). ``spatial_forces`` is a list of
    ``ExternallyAppliedSpatialForce`` for the plant's
    ``applied_spatial_force`` input: empty outside [start, start + duration),
    else ``newtons`` along the torso's heading (its x axis projected on the
    ground) applied at the torso's CoM. ``force`` (1) is the applied force [N].

    ``start`` is a time, or with ``after`` = ("touchdown" or "takeoff",
    delay) that long after the event, seen in the station's
    ``contact_results`` (connect it): take-off is the last wheel contact
    before a loss of all wheel contact lasting :data:`AIRBORNE_AFTER`,
    touchdown the first wheel contact after a take-off. A periodic update at
    ``period`` (the plant's step) keeps (take-off, touchdown) times in
    discrete state; without ``after`` there is no state.
    """

    def __init__(self, plant, *, newtons: float, start: float, duration: float,
                 after: tuple[str, float] | None = None, period: float = 1e-3):
        super().__init__()
        self._newtons, self._start, self._end = float(newtons), float(start), start + duration
        self._duration = float(duration)
        instance = nezha_instance(plant)
        torso = plant.GetBodyByName(BASE_BODY, instance)
        self._body_index = torso.index()
        self._p_BoBcm = torso.default_com()
        self._q_torso = torso.floating_positions_start()
        self._plant_state = self.DeclareVectorInputPort(
            "plant_state", plant.num_multibody_states(instance))
        self._after = after
        self._contacts = None
        if after is not None:
            if after[0] not in ("touchdown", "takeoff"):
                raise ValueError(f"after: 'touchdown' or 'takeoff', got {after[0]!r}")
            self._wheels = {plant.GetBodyByName(n, instance).index() for n in WHEEL_BODIES}
            self._contacts = self.DeclareAbstractInputPort(
                "contact_results", AbstractValue.Make(ContactResults()))
            # (last wheel contact, take-off, touchdown) times [s], NaN: not yet.
            self._events = self.DeclareDiscreteState(np.array([0.0, np.nan, np.nan]))
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update_events)
        # Without a push both outputs are constants (no force, an empty
        # list): they depend on nothing, so the plant's every step and the
        # 500 Hz logger do not call back into Python for them.
        if self._newtons == 0.0:
            forces_depend_on = force_depends_on = {self.nothing_ticket()}
        else:
            forces_depend_on = {
                self.time_ticket(), self.input_port_ticket(self._plant_state.get_index())}
            force_depends_on = {self.time_ticket()}
            if after is not None:
                forces_depend_on.add(self.xd_ticket())
                force_depends_on.add(self.xd_ticket())
        self._spatial_forces = self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces, prerequisites_of_calc=forces_depend_on)
        self._force = self.DeclareVectorOutputPort("force", 1, self._calc_force,
                                                   prerequisites_of_calc=force_depends_on)

    def get_plant_state_input_port(self):
        return self._plant_state

    def get_contact_results_input_port(self):
        return self._contacts

    def get_spatial_forces_output_port(self):
        return self._spatial_forces

    def get_force_output_port(self):
        return self._force

    def event_times(self, context) -> tuple[float, float]:
        """(take-off, touchdown) times seen so far [s], NaN: not yet (or no ``after``)."""
        if self._after is None:
            return math.nan, math.nan
        x = context.get_discrete_state(self._events).get_value()
        return float(x[1]), float(x[2])

    def _update_events(self, context, discrete_state):
        t = context.get_time()
        last, t_takeoff, t_touchdown = context.get_discrete_state(self._events).get_value()
        results = self._contacts.Eval(context)
        touching = any(
            {c.bodyA_index(), c.bodyB_index()} & self._wheels
            for c in (results.point_pair_contact_info(i)
                      for i in range(results.num_point_pair_contacts())))
        if touching:
            if not math.isnan(t_takeoff) and math.isnan(t_touchdown) and t > t_takeoff:
                t_touchdown = t
            last = t
        elif math.isnan(t_takeoff) and t - last >= AIRBORNE_AFTER - 1e-9:
            t_takeoff = last
        discrete_state.get_mutable_vector(self._events).SetFromVector(
            [last, t_takeoff, t_touchdown])

    def _window(self, context) -> tuple[float, float]:
        if self._after is None:
            return self._start, self._end
        t_takeoff, t_touchdown = self.event_times(context)
        t_event = t_touchdown if self._after[0] == "touchdown" else t_takeoff
        start = t_event + self._after[1]  # (NaN before the event: never active)
        return start, start + self._duration

    def _active(self, context) -> bool:
        if self._newtons == 0.0:
            return False
        start, end = self._window(context)
        return start <= context.get_time() < end

    def _calc_force(self, context, output):
        output.SetAtIndex(0, self._newtons if self._active(context) else 0.0)

    def _calc_forces(self, context, output):
        if not self._active(context):
            output.set_value([])
            return
        q = self._plant_state.Eval(context)[self._q_torso:self._q_torso + 4]
        psi = heading(RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix())
        push = ExternallyAppliedSpatialForce()
        push.body_index = self._body_index
        push.p_BoBq_B = self._p_BoBcm
        push.F_Bq_W = SpatialForce(
            np.zeros(3), self._newtons * np.array([math.cos(psi), math.sin(psi), 0.0]))
        output.set_value([push])


def add_torso_push(builder, station, config: PerturbationConfig):
    """A :class:`TorsoPush` ("truth_torso_push") of ``config`` on the station's
    ``applied_spatial_force`` (None, and nothing added, without a push)."""
    if config.push_newtons == 0.0:
        return None
    plant = station.GetSubsystemByName("plant")
    push = builder.AddNamedSystem("truth_torso_push", TorsoPush(
        plant, newtons=config.push_newtons, start=config.push_time,
        duration=config.push_duration, after=config.push_event,
        period=plant.time_step()))
    builder.Connect(station.GetOutputPort("state"), push.get_plant_state_input_port())
    if config.push_event is not None:
        builder.Connect(station.GetOutputPort("contact_results"),
                        push.get_contact_results_input_port())
    builder.Connect(push.get_spatial_forces_output_port(),
                    station.GetInputPort("applied_spatial_force"))
    return push
