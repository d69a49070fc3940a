"""Perturbations of the simulated plant only (wslip_drake/perturbations.py).

References: the URDF's masses (parsed here with ElementTree), Drake's friction
combination 2 mu1 mu2 / (mu1 + mu2) and a sliding sphere's deceleration
mu g, sample statistics of the noise, the undelayed actuation path, and the
impulse F T against the plant's spatial momentum.
"""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.geometry import (
    AddContactMaterial,
    HalfSpace,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.perturbations import (
    PerturbationConfig,
    SensorModel,
    TorsoPush,
    add_actuation_delay,
    add_torso_push,
    apply_plant_perturbations,
)
from wslip_drake.scenarios.jump import make_jump_diagram
from wslip_drake.station import (
    WHEEL_BODIES,
    StationConfig,
    make_nezha_station,
    models_dir,
    nezha_instance,
    set_body_friction,
)

G = 9.81


def _jump_config(**perturbations) -> JumpConfig:
    config = JumpConfig()
    for name, value in perturbations.items():
        setattr(config.perturbations, name, value)
    return config


def _urdf_masses() -> dict:
    root = ET.parse(f"{models_dir()}/nezha.urdf").getroot()
    return {link.get("name"): float(link.find("inertial/mass").get("value"))
            for link in root.iter("link") if link.find("inertial") is not None}


# ---------------------------------------------------------------------------
# Torso mass and CoM.


def test_torso_mass_and_com_change_only_the_simulation_context():
    config = _jump_config(torso_mass_scale=1.2, torso_com_offset_x=0.03)
    diagram = make_jump_diagram(config).diagram
    context = diagram.CreateDefaultContext()
    apply_plant_perturbations(diagram, context, config.perturbations)
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    sim = plant.GetMyContextFromRoot(context)
    masses = _urdf_masses()
    torso = plant.GetBodyByName("torso", nezha_instance(plant))
    # The simulated robot weighs 20% of the URDF's torso more.
    assert plant.CalcTotalMass(sim) == pytest.approx(sum(masses.values()) + 0.2 * masses["torso"])
    assert torso.get_mass(sim) == pytest.approx(1.2 * masses["torso"])
    np.testing.assert_allclose(torso.CalcCenterOfMassInBodyFrame(sim) - torso.default_com(),
                               [0.03, 0.0, 0.0], atol=1e-12)
    # The controllers' own plant context and a fresh one stay nominal.
    task = diagram.GetSubsystemByName("task_space")
    for nominal in (task._ctx, plant.CreateDefaultContext()):
        assert plant.CalcTotalMass(nominal) == pytest.approx(sum(masses.values()))
        np.testing.assert_allclose(torso.CalcCenterOfMassInBodyFrame(nominal),
                                   torso.default_com())


# ---------------------------------------------------------------------------
# Friction.


def _material(inspector, geometry_id) -> float:
    friction = inspector.GetProximityProperties(geometry_id).GetProperty(
        "material", "coulomb_friction")
    assert friction.static_friction() == friction.dynamic_friction()
    return friction.dynamic_friction()


@pytest.mark.parametrize("effective, terrain", [(0.8, 1.0), (0.5, 1.0), (1.7, 1.5)])
def test_wheel_terrain_friction_combines_to_the_requested_value(effective, terrain):
    station_config = StationConfig()
    station_config.terrain.friction = terrain
    station = make_nezha_station(station_config, wheel_friction=effective)
    plant = station.GetSubsystemByName("plant")
    context = station.CreateDefaultContext()
    inspector = station.GetOutputPort("query_object").Eval(context).inspector()
    (ground,) = plant.GetCollisionGeometriesForBody(plant.world_body())
    mu_t = _material(inspector, ground)
    assert mu_t == terrain
    for name in WHEEL_BODIES:
        (wheel,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name))
        mu_w = _material(inspector, wheel)
        assert 2 * mu_w * mu_t / (mu_w + mu_t) == pytest.approx(effective, rel=1e-12)
    # The other links keep the URDF's 1.0.
    (torso,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("torso"))
    assert _material(inspector, torso) == 1.0


def test_replaced_friction_is_what_the_contact_uses():
    """A sphere sliding on the ground decelerates by mu g (mu: the combination
    of its material, set by set_body_friction, with the ground's) until it rolls."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="lagged",
                             contact_model="point"), builder)
    ball = plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, 0.05))
    for body, shape in ((ball, Sphere(0.05)), (plant.world_body(), HalfSpace())):
        props = ProximityProperties()
        AddContactMaterial(friction=CoulombFriction(1.0, 1.0), properties=props)
        plant.RegisterCollisionGeometry(body, RigidTransform(), shape, "geometry", props)
    set_body_friction(plant, scene_graph, ball, 0.25)
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetPositions(context, [1, 0, 0, 0, 0, 0, 0.05])
    simulator.AdvanceTo(0.05)  # settle into contact
    v = plant.GetVelocities(context).copy()
    v[3] = 2.0
    plant.SetVelocities(context, v)
    t0 = context.get_time()
    simulator.AdvanceTo(t0 + 0.1)  # still sliding: rolling starts at 5/7 v0
    mu = 2 * 0.25 * 1.0 / 1.25
    assert 2.0 - plant.GetVelocities(context)[3] == pytest.approx(mu * G * 0.1, rel=0.05)


@pytest.mark.parametrize("text, needle", [
    ("perturbations: {wheel_friction: 1.9}\nstation: {terrain: {friction: 0.9}}",
     "perturbations.wheel_friction: 1.9 cannot be reached"),
    ("perturbations: {wheel_friction: 2.5}", "perturbations.wheel_friction: 2.5 is outside"),
    ("perturbations: {latency: 0.0015}", "perturbations.latency: 0.0015 s is not a whole"),
    ("perturbations: {latency: 0.005}", "perturbations.latency: 0.005 is outside"),
    ("perturbations: {tilt_noise_deg: -0.1}", "perturbations.tilt_noise_deg"),
])
def test_bad_perturbations_are_one_line_errors(text, needle):
    with pytest.raises(ConfigError) as error:
        load_config(JumpConfig, text=text)
    message = str(error.value)
    assert needle in message
    assert "\n" not in message
    assert "range" in message or "multiples" in message


# ---------------------------------------------------------------------------
# Sensing.


def _jump_inputs(diagram):
    """(consumer system name, input port name) -> source system name."""
    return {(system.get_name(), system.get_input_port(i).get_name()): source.get_name()
            for (system, i), (source, _) in diagram.connection_map().items()}


def test_no_sensor_perturbation_inserts_nothing():
    diagram = make_jump_diagram(JumpConfig()).diagram
    names = {s.get_name() for s in diagram.GetSystems()}
    assert not names & {"sensors", "actuation_delay", "truth_torso_push"}
    inputs = _jump_inputs(diagram)
    # (The estimator's tilt filter is the robot's, not a perturbation.)
    assert inputs[("tvlqr", "twip_state")] == "tilt_filter"
    # (The robot's own estimate: the projection with the weighed torso mass.)
    assert inputs[("tilt_filter", "twip_state")] == "estimated_projection"
    assert inputs[("estimated_projection", "torso_mass")] == "payload_estimator"
    # (The protective stop passes the mux's actuation through until a fall.)
    assert inputs[("station", "actuation")] == "protective_stop"
    assert inputs[("protective_stop", "actuation")] == "actuation_mux"


def test_every_consumer_reads_the_sensed_state_and_the_logs_the_truth():
    diagram = make_jump_diagram(_jump_config(tilt_noise_deg=0.3), log=True).diagram
    inputs = _jump_inputs(diagram)
    for consumer in (("phase_switcher", "wslip_state"), ("stance_planner", "wslip_state"),
                     ("tvlqr", "twip_state"), ("task_space", "wslip_state"),
                     ("safety_monitor", "wslip_state"), ("safety_monitor", "twip_state")):
        assert inputs[consumer] == "tilt_filter", consumer
    for port in ("wslip_state", "twip_state"):
        assert inputs[("tilt_filter", port)] == "sensors"
        assert inputs[("sensors", port)] == "estimated_projection"
    # The logs record the truth (each through its sample-and-hold).
    for name in ("wslip_state", "twip_state"):
        assert inputs[(f"{name}_sample", "u")] == "projection"
        assert inputs[(f"{name}_log", "data")] == f"{name}_sample"


TRUE_WSLIP = np.array([0.3, 0.08, 0.7, 0.02, 0.5, 0.01, -0.1, 0.05])
TRUE_TWIP = np.array([0.02, 0.05, 0.5, 0.1])


def _sensed(config: PerturbationConfig, duration: float):
    """Sensed minus true (wslip, twip) rows and sample times, every 2 ms."""
    builder = DiagramBuilder()
    sensors = builder.AddSystem(SensorModel(config))
    for name, value in (("wslip_state", TRUE_WSLIP), ("twip_state", TRUE_TWIP)):
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), sensors.GetInputPort(name))
    logs = [LogVectorOutput(sensors.GetOutputPort(name), builder, publish_period=0.002)
            for name in ("wslip_state", "twip_state")]
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    wslip, twip = (log.FindLog(context) for log in logs)
    return (wslip.data() - TRUE_WSLIP[:, None], twip.data() - TRUE_TWIP[:, None],
            wslip.sample_times())


def test_noise_statistics_and_shared_tilt_sample():
    config = PerturbationConfig(tilt_noise_deg=0.5, tilt_rate_noise_deg_s=3.0,
                                speed_noise_m_s=0.02, noise_seed=7)
    d_wslip, d_twip, _ = _sensed(config, 10.0)
    n = d_twip.shape[1]
    assert n > 4900
    # The same sample on both ports.
    np.testing.assert_array_equal(d_twip[0], d_wslip[3])
    np.testing.assert_array_equal(d_twip[1], d_wslip[7])
    np.testing.assert_array_equal(d_twip[2], d_wslip[4])
    # Nothing else is perturbed.
    assert np.all(d_wslip[[0, 1, 2, 5, 6]] == 0.0) and np.all(d_twip[3] == 0.0)
    # A fresh sample per tick, held between ticks.
    assert np.count_nonzero(np.diff(d_twip[0])) > 0.99 * (n - 1)
    for row, sigma in ((0, math.radians(0.5)), (1, math.radians(3.0)), (2, 0.02)):
        e = d_twip[row]
        # std of the sample std ~ sigma / sqrt(2 n) = 1%: 4% is 4 of them.
        assert np.std(e) == pytest.approx(sigma, rel=0.04)
        assert abs(np.mean(e)) < 4 * sigma / math.sqrt(n)
        assert abs(np.corrcoef(e[:-1], e[1:])[0, 1]) < 0.06  # white


def test_noise_is_reproducible_from_its_seed():
    config = PerturbationConfig(tilt_noise_deg=0.5, noise_seed=3)
    first, _, _ = _sensed(config, 0.5)
    again, _, _ = _sensed(config, 0.5)
    other, _, _ = _sensed(PerturbationConfig(tilt_noise_deg=0.5, noise_seed=4), 0.5)
    np.testing.assert_array_equal(first, again)
    assert not np.any(first[3] == other[3])


def test_sensor_fault_makes_only_the_window_nan():
    # [0.101, 0.151): the 25 samples 0.102 ... 0.150 s, no sample on an edge.
    config = PerturbationConfig(sensor_fault_time=0.101, sensor_fault_duration=0.05)
    d_wslip, d_twip, t = _sensed(config, 0.3)
    window = (t > 0.101) & (t < 0.151)
    assert np.count_nonzero(window) == 25
    for d, rows, others in ((d_wslip, [3, 7], [0, 1, 2, 4, 5, 6]), (d_twip, [0, 1], [2, 3])):
        assert np.all(np.isnan(d[rows][:, window]))
        assert np.all(d[rows][:, ~window] == 0.0)  # no noise configured
        assert np.all(d[others] == 0.0)


# ---------------------------------------------------------------------------
# Latency.


def _plant_actuation(latency: float) -> tuple[list, np.ndarray]:
    """The station plant's actuation input at each plant step for a unit step
    commanded at t = 10.5 ms; the names of the systems built."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_nezha_station())
    step = PiecewisePolynomial.ZeroOrderHold([0.0, 0.0105, 1.0], np.array([[0, 1, 1]] * 6))
    source = builder.AddNamedSystem("command", TrajectorySource(step))
    builder.Connect(source.get_output_port(),
                    add_actuation_delay(builder, station,
                                        PerturbationConfig(latency=latency), 1e-3))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant = station.GetSubsystemByName("plant")
    context = simulator.get_context()
    seen = []
    for k in range(25):
        simulator.AdvanceTo(k * 1e-3)
        # What the plant's discrete step at t_k reads.
        u = plant.get_actuation_input_port(nezha_instance(plant)).Eval(
            plant.GetMyContextFromRoot(context))
        seen.append(u.copy())
    return [s.get_name() for s in diagram.GetSystems()], np.array(seen)


def test_latency_delays_the_actuation_by_whole_plant_steps():
    names, undelayed = _plant_actuation(0.0)
    assert "actuation_delay" not in names
    first = int(np.argmax(undelayed[:, 0] > 0.5))
    assert first == 11  # the step at 10.5 ms is first seen by the step at 11 ms
    for latency in (0.001, 0.002, 0.004):
        names, delayed = _plant_actuation(latency)
        assert "actuation_delay" in names
        n = round(latency / 1e-3)
        np.testing.assert_array_equal(delayed[n:], undelayed[:-n])
        assert np.all(delayed[:n + first] == 0.0)


# ---------------------------------------------------------------------------
# Push.


def test_push_impulse_shows_up_in_the_robot_momentum():
    newtons, start, duration, yaw = 80.0, 0.0505, 0.1, 0.4
    station_config = StationConfig(yaw=yaw)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_nezha_station(station_config))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(zero.get_output_port(), station.GetInputPort("actuation"))
    push = add_torso_push(builder, station, PerturbationConfig(
        push_newtons=newtons, push_time=start, push_duration=duration))
    assert push is not None
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant = station.GetSubsystemByName("plant")
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    q = plant.GetPositions(context)
    q[6] += 3.0  # base z: the robot well off the ground for the whole run
    plant.SetPositions(context, q)

    def momentum():
        p = plant.CalcCenterOfMassPositionInWorld(context)
        return plant.CalcSpatialMomentumInWorldAboutPoint(context, p).translational()

    before = momentum()
    simulator.AdvanceTo(0.2)
    change = momentum() - before
    # The push acts at the plant steps 51..150 ms: 100 steps of 1 ms.
    # The time stepping conserves momentum only to O(dt): it is M(q) v read at
    # the step's new q (measured 2e-4 relative).
    impulse = newtons * duration
    np.testing.assert_allclose(change[:2], impulse * np.array([math.cos(yaw), math.sin(yaw)]),
                               rtol=1e-3)
    assert change[2] == pytest.approx(-plant.CalcTotalMass(context) * G * 0.2, rel=1e-3)


# ---------------------------------------------------------------------------
# One jump under a mild perturbation set.


def test_jump_succeeds_under_mild_perturbations():
    from wslip_drake.scenarios.jump import simulate_jump
    from wslip_drake.scenarios.jump_summary import summarize_jump
    from wslip_drake.station import ACTUATOR_NAMES

    # The default jump (1.0 m at 0.5 m/s). Measured with this set over noise
    # seeds 0-5: 5 of 6 succeed (apex 1.023-1.026 m); seed 1 falls in the
    # landing stance (max tilt 70 deg). The landing is the margin that
    # perturbations eat first; seed 0 lands with a max tilt of 5.2 deg.
    config = load_config(JumpConfig, text=(
        "perturbations: {torso_mass_scale: 1.1, wheel_friction: 0.8, latency: 0.002, "
        "tilt_noise_deg: 0.3, noise_seed: 0}"))
    summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    print(f"1.0 m at 0.5 m/s, mass x1.1, mu 0.8, 2 ms, tilt noise 0.3 deg: "
          f"apex {summary['achieved_com_apex_m']:.3f} m, success {summary['success']}")
    assert summary["success"], summary["failure_reasons"]
    assert abs(summary["apex_error_m"]) < 0.1


def test_no_push_is_a_constant_that_depends_on_nothing():
    # Without a push TorsoPush's outputs are constants: the plant reads its
    # spatial forces at every step, and they must not call back into Python
    # then. A zero push is computed once (a new time or plant state does not
    # invalidate it); a real push at every new time.
    plant = make_nezha_station().GetSubsystemByName("plant")
    x = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())

    class CountingPush(TorsoPush):
        calls = 0

        def _calc_forces(self, context, output):
            CountingPush.calls += 1
            super()._calc_forces(context, output)

    for newtons in (0.0, 20.0):
        CountingPush.calls = 0
        push = CountingPush(plant, newtons=newtons, start=0.1, duration=0.2)
        context = push.CreateDefaultContext()
        push.get_plant_state_input_port().FixValue(context, x)
        forces, force = push.get_spatial_forces_output_port(), push.get_force_output_port()
        times = (0.0, 0.15, 0.35)
        for t in times:
            context.SetTime(t)
            active = newtons != 0.0 and 0.1 <= t < 0.3
            assert len(forces.Eval(context)) == (1 if active else 0)
            assert force.Eval(context)[0] == (newtons if active else 0.0)
        assert CountingPush.calls == (1 if newtons == 0.0 else len(times))
        # plant_state -> spatial_forces only with a push.
        assert push.HasDirectFeedthrough(0, 0) == (newtons != 0.0)


def test_push_after_touchdown_starts_at_the_free_falls_touchdown():
    """The robot, unactuated and at rest 0.2 m above the ground, falls as one
    rigid body: its wheels touch after sqrt(2 h / g) (closed form). A push
    ``push_after_touchdown_s`` after that acts for its duration, and not
    before or after."""
    h, delay, duration, newtons = 0.2, 0.05, 0.05, 50.0
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_nezha_station())
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(zero.get_output_port(), station.GetInputPort("actuation"))
    push = add_torso_push(builder, station, PerturbationConfig(
        push_newtons=newtons, push_after_touchdown_s=delay, push_duration=duration))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    plant = station.GetSubsystemByName("plant")
    context = plant.GetMyMutableContextFromRoot(root)
    q = plant.GetPositions(context)
    q[6] += h
    plant.SetPositions(context, q)
    simulator.AdvanceTo(0.35)
    t_takeoff, t_touchdown = push.event_times(push.GetMyContextFromRoot(root))
    assert t_takeoff == pytest.approx(0.0, abs=1e-9)  # airborne from the start
    assert t_touchdown == pytest.approx(math.sqrt(2 * h / G), abs=2e-3)
    probe = root.Clone()
    for dt, expected in ((0.5 * delay, 0.0), (delay + 0.5 * duration, newtons),
                         (delay + 1.5 * duration, 0.0)):
        probe.SetTime(t_touchdown + dt)
        assert push.get_force_output_port().Eval(push.GetMyContextFromRoot(probe))[0] \
            == expected


@pytest.mark.slow
def test_event_timed_push_sees_the_switchers_takeoff_and_touchdown():
    """In a jump the push's own events (from the simulator's contacts) and the
    phase switcher's (from the estimates) agree within a few ticks."""
    config = load_config(JumpConfig, text=(
        "perturbations: {push_newtons: 5, push_after_takeoff_s: 0.1, push_duration: 0.1}"))
    diagram = make_jump_diagram(config).diagram
    simulator = Simulator(diagram)
    simulator.AdvanceTo(3.3)  # past the touchdown (about 2.95 s)
    root = simulator.get_context()
    push = diagram.GetSubsystemByName("truth_torso_push")
    _, t_takeoff, t_touchdown = diagram.GetOutputPort("event_times").Eval(root)
    assert np.isfinite(t_touchdown)
    seen = push.event_times(push.GetMyContextFromRoot(root))
    assert seen[0] == pytest.approx(t_takeoff, abs=0.01)
    assert seen[1] == pytest.approx(t_touchdown, abs=0.01)
