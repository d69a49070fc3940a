"""The Nezha station: ports, standing pose, rolling, effort limits, terrain, config.

References: the paper's numbers, rigid-body facts (the ground carries the
weight, rolling without slip is travel = r * wheel angle), SceneGraph distance
queries against the registered terrain, and closed-form terrain profiles.
"""

import math

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.projection import StateProjection
from wslip_drake.station import (
    ACTUATOR_NAMES,
    STANDING_JOINT_ANGLES,
    StationConfig,
    make_nezha_station,
    sphere_rest_height,
    standing_positions,
)
from wslip_drake.terrain import (
    TerrainConfig,
    terrain_edges,
    terrain_height,
    terrain_profile,
    terrain_summary,
)

R = 0.08


class HoldAndBalance(LeafSystem):
    """Test helper: PD on hips/knees at the standing angles, and an LQR on a
    rigid planar wheeled pendulum (tilt, tilt rate, speed error) for the wheels."""

    def __init__(self, plant, v_ref):
        super().__init__()
        m_b, M, L, g = 9.5, 12.7, 0.72, 9.81
        H = np.array([[M, m_b * L], [m_b * L, m_b * L * L]])
        gc = np.linalg.solve(H, [0.0, m_b * g * L])
        bc = np.linalg.solve(H, [1.0 / R, -1.0])
        A = np.array([[0, 1, 0], [gc[1], 0, 0], [gc[0], 0, 0]])
        B = np.array([[0.0], [bc[1]], [bc[0]]])
        self._K, _ = LinearQuadraticRegulator(A, B, np.diag([100.0, 1.0, 10.0]), [[1.0]])
        self._v_ref = v_ref
        self._nq = plant.num_positions()
        self._rows = [(plant.GetJointByName(n).position_start(),
                       plant.GetJointByName(n).velocity_start(), n) for n in ACTUATOR_NAMES]
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._twip = self.DeclareVectorInputPort("twip_state", 4)
        self.DeclareVectorOutputPort("actuation", BasicVector(6), self._calc)

    def _calc(self, context, output):
        x = self._state.Eval(context)
        tilt, tilt_rate, speed, _ = self._twip.Eval(context)
        tau = float(-(self._K @ [tilt, tilt_rate, speed - self._v_ref])[0])
        u = np.zeros(6)
        for i, (qi, vi, name) in enumerate(self._rows):
            if name in STANDING_JOINT_ANGLES:
                u[i] = 600.0 * (STANDING_JOINT_ANGLES[name] - x[qi]) - 10.0 * x[self._nq + vi]
            else:
                u[i] = 0.5 * tau
        output.SetFromVector(u)


def build_balanced(config=None, v_ref=0.0):
    station = make_nezha_station(config)
    plant = station.GetSubsystemByName("plant")
    builder = DiagramBuilder()
    builder.AddSystem(station)
    projection = builder.AddSystem(StateProjection(plant))
    controller = builder.AddSystem(HoldAndBalance(plant, v_ref))
    builder.Connect(station.GetOutputPort("state"), projection.get_plant_state_input_port())
    builder.Connect(station.GetOutputPort("state"), controller.get_input_port(0))
    builder.Connect(projection.get_twip_state_output_port(), controller.get_input_port(1))
    builder.Connect(controller.get_output_port(0), station.GetInputPort("actuation"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return diagram, station, plant, simulator


def test_ports_and_named_subsystems():
    station = make_nezha_station()
    assert station.GetInputPort("actuation").size() == 6
    plant = station.GetSubsystemByName("plant")
    assert station.GetSubsystemByName("scene_graph").get_name() == "scene_graph"
    assert station.GetOutputPort("state").size() == plant.num_multibody_states() == 25
    for name in ("contact_results", "body_poses", "query_object"):
        station.GetOutputPort(name)
    station.GetInputPort("applied_spatial_force")
    # The actuation port follows ACTUATOR_NAMES.
    names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    assert tuple(names) == ACTUATOR_NAMES


def test_meshcat_is_optional():
    meshcat = Meshcat()
    station = make_nezha_station(StationConfig(show_contact_forces=True), meshcat=meshcat)
    names = [s.get_name() for s in station.GetSystems()]
    assert any("visualizer" in n for n in names)
    assert len(names) > len(make_nezha_station().GetSystems())


def test_standing_pose_touches_ground_and_carries_weight():
    diagram, station, plant, simulator = build_balanced()
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyContextFromRoot(context)
    torso = plant.GetBodyByName("torso")
    assert plant.EvalBodyPoseInWorld(plant_context, torso).translation()[2] == pytest.approx(
        0.79, abs=0.01)
    simulator.AdvanceTo(0.3)
    assert plant.EvalBodyPoseInWorld(plant_context, torso).translation()[2] == pytest.approx(
        0.79, abs=0.01)
    results = station.GetOutputPort("contact_results").Eval(
        station.GetMyContextFromRoot(context))
    touching, fz = set(), 0.0
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        names = {plant.get_body(info.bodyA_index()).name(),
                 plant.get_body(info.bodyB_index()).name()}
        assert names & {"left_wheel", "right_wheel"}, names  # legs/torso clear the ground
        touching |= names
        fz += abs(info.contact_force()[2])
    assert {"left_wheel", "right_wheel"} <= touching
    # The ground carries the weight (the robot is nearly at rest).
    assert fz == pytest.approx(12.7 * 9.81, rel=0.05)
    for name in ("left_wheel", "right_wheel"):
        z = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(name)).translation()[2]
        assert z - R == pytest.approx(0.0, abs=1e-3)  # sphere bottom at the ground


def penetrating_bodies(station, base_drop):
    """Bodies in contact with the ground after lowering the standing robot."""
    plant = station.GetSubsystemByName("plant")
    context = station.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    q = plant.GetPositions(plant_context)
    q[6] -= base_drop
    plant.SetPositions(plant_context, q)
    query = station.GetOutputPort("query_object").Eval(context)
    inspector = query.inspector()
    names = set()
    for pair in query.ComputePointPairPenetration():
        for gid in (pair.id_A, pair.id_B):
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            if body.name() != plant.world_body().name():
                names.add(body.name())
    return names


def test_only_wheels_touch_in_stance_and_a_fall_is_a_contact():
    station = make_nezha_station()
    # 5 cm lower than standing, only the wheel spheres reach the ground ...
    assert penetrating_bodies(station, 0.05) == {"left_wheel", "right_wheel"}
    # ... 20 cm lower, the shanks do too.
    assert {"left_shank", "right_shank"} <= penetrating_bodies(station, 0.20)


def test_wheels_roll_without_slip():
    diagram, station, plant, simulator = build_balanced(v_ref=0.5)
    plant_context = plant.GetMyContextFromRoot(simulator.get_mutable_context())
    wheel = plant.GetBodyByName("left_wheel")

    def wheel_angle_in_world(q):
        # Straight motion, no roll or yaw: every joint and the base pitch add up.
        pitch = 2.0 * math.atan2(q[2], q[0])
        return pitch + q[7] + q[8] + q[9]

    q0 = plant.GetPositions(plant_context)
    x0 = plant.EvalBodyPoseInWorld(plant_context, wheel).translation()[0]
    simulator.AdvanceTo(2.0)
    q = plant.GetPositions(plant_context)
    travel = plant.EvalBodyPoseInWorld(plant_context, wheel).translation()[0] - x0
    assert travel > 0.4  # it did roll forward
    assert abs(q[1]) < 1e-6 and abs(q[3]) < 1e-6  # no roll, no yaw
    assert travel == pytest.approx(R * (wheel_angle_in_world(q) - wheel_angle_in_world(q0)),
                                   rel=0.01)


def test_effort_limits_are_enforced():
    station = make_nezha_station()
    plant = station.GetSubsystemByName("plant")

    def step(u):
        simulator = Simulator(station)
        station.GetInputPort("actuation").FixValue(simulator.get_mutable_context(), u)
        simulator.AdvanceTo(0.01)
        return plant.GetVelocities(plant.GetMyContextFromRoot(simulator.get_context()))

    limits = np.array([60.0, 60.0, 10.0, 60.0, 60.0, 10.0])
    np.testing.assert_allclose(step(limits), step(10.0 * limits), atol=1e-9)
    assert not np.allclose(step(limits), step(0.5 * limits), atol=1e-6)


TERRAINS = {
    "flat": TerrainConfig(kind="flat"),
    "uphill": TerrainConfig(kind="slope", slope_deg=10.0, start_x=0.5),
    "downhill": TerrainConfig(kind="slope", slope_deg=-8.0, start_x=0.5),
    "step": TerrainConfig(kind="step", step_height=0.15, start_x=0.5, step_length=1.0),
    "trench": TerrainConfig(kind="step", step_height=-0.15, start_x=0.5, step_length=1.0),
    "gap": TerrainConfig(kind="gap", gap_width=0.4, gap_depth=1.5, start_x=0.5),
    "stairs": TerrainConfig(kind="stairs", stair_count=3, stair_rise=0.2, stair_run=0.6,
                            start_x=0.5),
}


def edges(t):
    if t.kind == "slope":
        return [t.start_x]
    if t.kind == "step":
        return [t.start_x, t.start_x + t.step_length]
    if t.kind == "gap":
        return [t.start_x, t.start_x + t.gap_width]
    if t.kind == "stairs":
        return [t.start_x + k * t.stair_run for k in range(t.stair_count)]
    return []


def slope_angle(t, x):
    return math.radians(t.slope_deg) if t.kind == "slope" and x > t.start_x else 0.0


@pytest.mark.parametrize("name", list(TERRAINS))
def test_terrain_surface_matches_terrain_height(name):
    t = TERRAINS[name]
    station = make_nezha_station(StationConfig(terrain=t, x=-3.0))
    context = station.CreateDefaultContext()
    query = station.GetOutputPort("query_object").Eval(context)
    inspector = query.inspector()
    delta = 0.02
    checked = 0
    for x in np.linspace(-1.0, 3.0, 81):
        if any(abs(x - e) < 0.1 for e in edges(t)):
            continue
        h = terrain_height(t, x)
        for dz in (delta, -delta):
            distances = [
                r.distance for r in query.ComputeSignedDistanceToPoint([x, 0.7, h + dz], 1.0)
                if inspector.GetFrameId(r.id_G) == inspector.world_frame_id()
            ]
            # Above the surface by dz: distance dz cos(angle); below: negative.
            assert min(distances) == pytest.approx(dz * math.cos(slope_angle(t, x)), abs=1e-6)
        checked += 1
    assert checked > 60


def test_terrain_height_closed_forms():
    up = TERRAINS["uphill"]
    assert terrain_height(up, 0.0) == 0.0
    assert terrain_height(up, 1.5) == pytest.approx(math.tan(math.radians(10.0)))
    down = TERRAINS["downhill"]
    assert terrain_height(down, 2.5) == pytest.approx(-2.0 * math.tan(math.radians(8.0)))
    step = TERRAINS["step"]
    assert [terrain_height(step, x) for x in (0.4, 0.5, 1.4, 1.5)] == [0.0, 0.15, 0.15, 0.0]
    gap = TERRAINS["gap"]
    assert [terrain_height(gap, x) for x in (0.4, 0.6, 0.95)] == [0.0, -1.5, 0.0]
    stairs = TERRAINS["stairs"]
    assert [terrain_height(stairs, x) for x in (0.4, 0.5, 1.05, 1.15, 1.75, 9.0)] == pytest.approx(
        [0.0, 0.2, 0.2, 0.4, 0.6, 0.6])
    # A sphere on a slope rests r / cos(angle) above the surface below its center.
    a = math.radians(10.0)
    assert sphere_rest_height(up, 2.0, R) == pytest.approx(
        terrain_height(up, 2.0) + R / math.cos(a))
    # A sphere over a step edge rests on the corner.
    assert sphere_rest_height(step, 0.45, R) == pytest.approx(0.15 + math.sqrt(R**2 - 0.05**2))


@pytest.mark.parametrize("name,x", [("flat", 0.0), ("uphill", 1.5), ("downhill", 1.5),
                                    ("step", 0.45), ("gap", 1.0), ("stairs", 1.3)])
def test_standing_state_wheels_touch_terrain(name, x):
    config = StationConfig(terrain=TERRAINS[name], x=x)
    station = make_nezha_station(config)
    plant = station.GetSubsystemByName("plant")
    context = station.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    # The station's default context is the standing state.
    np.testing.assert_allclose(plant.GetPositions(plant_context),
                               standing_positions(plant, config))
    query = station.GetOutputPort("query_object").Eval(context)
    inspector = query.inspector()
    for wheel in ("left_wheel", "right_wheel"):
        center = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(wheel))
        distances = [
            r.distance for r in query.ComputeSignedDistanceToPoint(center.translation(), 1.0)
            if inspector.GetFrameId(r.id_G) == inspector.world_frame_id()
        ]
        assert min(distances) == pytest.approx(R, abs=1e-6)


@pytest.mark.parametrize("text,path", [
    ("terrain: {kind: slope, bogus: 1}", "terrain.bogus"),
    ("terrain: {slope_deg: .nan}", "terrain.slope_deg"),
    ("terrain: {slope_deg: 45.0}", "terrain.slope_deg"),
    ("terrain: {kind: hills}", "terrain.kind"),
    ("terrain: {kind: step, step_height: 0.0}", "terrain.step_height"),
    ("time_step: 0.5", "time_step"),
    ("discrete_contact_approximation: magic", "discrete_contact_approximation"),
    ("{x: 1.1, terrain: {kind: gap, start_x: 1.0, gap_width: 0.5}}", "x"),
])
def test_bad_config_names_the_field(text, path):
    with pytest.raises(ConfigError, match=rf"^{path.replace('.', '[.]')}:"):
        load_config(StationConfig, text=text)


def test_terrain_profile_and_edges():
    # The profile is (x, z) from x on; the edges are its vertical faces.
    assert terrain_summary(TERRAINS["flat"]) == dict(kind="flat", profile=[])
    assert terrain_summary(TERRAINS["uphill"]) == dict(
        kind="slope", profile=[], slope_deg=10.0, start_x_m=0.5)
    assert terrain_profile(TERRAINS["step"]) == [[0.5, 0.15], [1.5, 0.0]]
    assert terrain_profile(TerrainConfig(kind="gap", start_x=1.0, gap_width=0.6)) == [
        [1.0, -1.0], [1.6, 0.0]]  # the floor 1 m down by default
    np.testing.assert_allclose(terrain_profile(TERRAINS["stairs"]),
                               [[0.5, 0.2], [1.1, 0.4], [1.7, 0.6]])
    assert terrain_edges(TERRAINS["trench"]) == [(0.5, -0.15, 0.0), (1.5, -0.15, 0.0)]
    np.testing.assert_allclose(terrain_edges(TERRAINS["stairs"]),
                               [(0.5, 0.0, 0.2), (1.1, 0.2, 0.4), (1.7, 0.4, 0.6)])
    assert terrain_edges(TERRAINS["uphill"]) == []
    # The profile reproduces terrain_height between the edges.
    for name in ("step", "trench", "gap", "stairs"):
        t, profile = TERRAINS[name], terrain_profile(TERRAINS[name])
        for x in np.linspace(-1.0, 4.0, 51):
            expected = [z for x0, z in profile if x >= x0]
            assert terrain_height(t, x) == pytest.approx(expected[-1] if expected else 0.0)


def test_good_config_loads():
    config = load_config(StationConfig, text="terrain: {kind: gap, start_x: 2.0}\nyaw: 0.5")
    assert config.terrain.kind == "gap"
    assert config.terrain.start_x == 2.0
    assert config.yaw == 0.5
