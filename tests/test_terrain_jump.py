"""Jumps over terrain edges: the side view against the plant, the clearance
and window rules against closed forms, the flight planner's ground datum,
the simulated clearance against SceneGraph, and the targets (a 0.4 m step
up, a 0.5 m step down, a 0.6 m gap, three 0.2 m stairs on a 1.5 m run)."""

import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import run_app
from pydrake.geometry import Capsule, Role
from pydrake.math import RigidTransform, RotationMatrix

from wslip_drake.clearance import TerrainClearance
from wslip_drake.config import JumpConfig
from wslip_drake.projection import StateProjection
from wslip_drake.scenarios.jump import make_jump_diagram, plan_jump, simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.scenarios.terrain_jump import (
    edge_window,
    obstacle_faces,
    place_obstacle,
    predict_jump,
)
from wslip_drake.silhouette import Silhouette, SilhouetteParts, point_face_distance
from wslip_drake.station import ACTUATOR_NAMES, StationConfig, make_nezha_station
from wslip_drake.terrain import TerrainConfig, terrain_height
from wslip_drake.visualization import draw_planned_jumps, start_meshcat
from wslip_drake.wslip.flight_planner import FlightPlannerConfig, FlightPlannerSystem, plan_flight
from wslip_drake.wslip.targets import takeoff_target


@pytest.fixture(scope="module")
def silhouette():
    return Silhouette()


def _plant_pose(plant, knee, hip, pitch):
    context = plant.CreateDefaultContext()
    for side in ("left", "right"):
        plant.GetJointByName(f"{side}_hip").set_angle(context, hip)
        plant.GetJointByName(f"{side}_knee").set_angle(context, knee)
    plant.SetFreeBodyPose(context, plant.GetBodyByName("torso"),
                          RigidTransform(RotationMatrix.MakeYRotation(pitch), [0.3, 0.0, 0.9]))
    return context


@pytest.mark.parametrize("knee, hip, pitch, tol", [
    (1.2, -0.6, 0.0, 1e-9), (0.8, -0.4, 0.2, 1e-9), (2.0, -1.0, -0.3, 1e-9),
    # Not the tabulated shape (hip != -knee/2): within a centimetre.
    (1.2632, -0.6577, 0.1, 0.01)])
def test_silhouette_matches_the_plants_capsules(silhouette, knee, hip, pitch, tol):
    """The side view of the projection's (x, z, L, theta) against the plant's
    own capsule ends and wheel centres at the same pose."""
    station = make_nezha_station()
    plant = station.GetSubsystemByName("plant")
    context = _plant_pose(plant, knee, hip, pitch)
    projection = StateProjection(plant)
    pc = projection.CreateDefaultContext()
    projection.get_plant_state_input_port().FixValue(
        pc, plant.GetPositionsAndVelocities(context))
    state = projection.get_wslip_state_output_port().Eval(pc)
    parts = silhouette.parts(state)
    inspector = station.GetSubsystemByName("scene_graph").model_inspector()
    expected = []
    for name in ("left_thigh", "left_shank"):
        body = plant.GetBodyByName(name)
        for g in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()),
                                         Role.kProximity):
            shape = inspector.GetShape(g)
            if isinstance(shape, Capsule):
                X_WG = plant.EvalBodyPoseInWorld(context, body) @ inspector.GetPoseInFrame(g)
                for s in (-0.5, 0.5):
                    p = X_WG @ np.array([0.0, 0.0, s * shape.length()])
                    expected.append([p[0], p[2]])
    got = [end[0] for a, b, _ in parts.capsules for end in (a, b)]
    np.testing.assert_allclose(got, expected, atol=tol)
    wheels = [plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(w)).translation()
              for w in ("left_wheel", "right_wheel")]
    axle = 0.5 * (wheels[0] + wheels[1])
    np.testing.assert_allclose(parts.wheel[0], [axle[0], axle[2]], atol=1e-9)


def test_face_clearance_closed_forms():
    # A disc of radius 0.1 at (0, 0.5): face x = 0.3 from 0 to 0.4 -> corner distance.
    parts = SilhouetteParts(wheel=np.array([[0.0, 0.5], [0.5, 0.1]]), wheel_radius=0.1,
                            capsules=((np.array([[0.2, 0.2], [0.0, 0.0]]),
                                       np.array([[0.4, 0.2], [0.0, 1.0]]), 0.02),))
    wheel, leg = Silhouette.face_clearance(parts, 0.3, 0.0, 0.4, high_side=1.0)
    assert wheel[0] == pytest.approx(math.hypot(0.3, 0.1) - 0.1)
    assert wheel[1] == pytest.approx(-0.1)  # inside the step's block
    assert leg[0] == pytest.approx(-0.02)  # the capsule crosses the face
    assert leg[1] == pytest.approx(0.3 - 0.02)  # a vertical segment 0.3 from the face
    # A point above a face's top is as far as the top corner.
    assert point_face_distance(np.array([[1.0, 2.0]]), np.array([0.0]), 0.0, 1.0)[0, 0] == (
        pytest.approx(math.hypot(1.0, 1.0)))


def test_edge_window_bounds_clear_by_the_margin():
    """Just inside the window's ends the least clearance is at least the
    margin and the touchdown lies beyond the edge; just outside, one fails."""
    config = JumpConfig(speed=1.0)
    faces, h = obstacle_faces(0.3, None, 1.0)
    jump = predict_jump(config, 1.15, h)
    window = edge_window(config, jump, faces)
    assert window.ok and window.hi - window.lo >= 2 * config.terrain_jump.takeoff_tolerance
    parts = Silhouette().parts(np.vstack([jump.stance, jump.flight])[:-1])
    margin = config.terrain_jump.clearance_margin

    def least(d):
        f = faces[0]
        return min(float(np.min(c)) for c in Silhouette.face_clearance(
            parts, d + f.offset, f.z_low, f.z_high, f.high_side))

    assert least(window.lo) >= margin and least(window.hi) >= margin
    lands = jump.touchdown_x >= window.hi + config.terrain_jump.landing_margin
    assert lands
    outside_lo = least(window.lo - 0.01) < margin
    outside_hi = (least(window.hi + 0.01) < margin
                  or jump.touchdown_x < window.hi + 0.01 + config.terrain_jump.landing_margin)
    assert outside_lo and outside_hi


def test_flight_planner_measures_the_landing_ground_from_the_take_off_ground():
    """Taking off from a 0.2 m tread (z is above it) onto the next 0.2 m up:
    the system's plan is plan_flight with the ground 0.2 m above the take-off's."""
    terrain = TerrainConfig(kind="stairs", stair_count=2, stair_rise=0.2, stair_run=1.0,
                            start_x=0.0)
    config = JumpConfig()
    p = config.wslip_params()
    state = np.array([0.7, p.wheel_radius, 0.8, 0.03, 1.0, 0.0, 2.6, -0.3])
    system = FlightPlannerSystem(p, FlightPlannerConfig(),
                                 terrain=lambda x: terrain_height(terrain, x))
    context = system.CreateDefaultContext()
    system.get_takeoff_state_input_port().FixValue(context, np.concatenate([[1.0], state]))
    plan = system.get_flight_plan_output_port().Eval(context)
    expected = plan_flight(p, FlightPlannerConfig(), state, 1.0,
                           terrain=lambda x: 0.2 if x >= 1.0 else 0.0)
    assert plan.T_f == pytest.approx(expected.T_f, rel=1e-9)
    assert plan.landing_ground_height == pytest.approx(0.2)


def test_simulated_clearance_is_scenegraphs_distance():
    """TerrainClearance at a standing pose next to a step: the wheel's
    distance to the step's face by hand (its centre is below the top), the
    legs' from SceneGraph (positive)."""
    station_config = StationConfig(
        terrain=TerrainConfig(kind="step", step_height=0.3, start_x=0.4, step_length=5.0))
    clearance = TerrainClearance(station_config)
    station = make_nezha_station(station_config)
    plant = station.GetSubsystemByName("plant")
    q = plant.GetPositions(plant.GetMyContextFromRoot(station.CreateDefaultContext()))
    body, wheel = clearance.at(q)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    p = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("left_wheel")).translation()
    assert 0.0 < p[2] < 0.3
    assert wheel == pytest.approx(0.4 - p[0] - 0.08, abs=1e-9)
    assert 0.0 < body < 0.4


def _run(config, plan):
    jump = make_jump_diagram(config, log=True, plan=plan_jump(config, requests=plan.requests))
    log = simulate_jump(config, jump=jump)
    return log, summarize_jump(log, config, ACTUATOR_NAMES)


@pytest.mark.slow
def test_step_down_half_a_metre():
    config = JumpConfig(speed=1.0)
    plan = place_obstacle(config, step_height=-0.5)
    log, summary = _run(config, plan)
    assert summary["success"], summary["failure_reasons"]
    assert summary["landing_ground_height_m"] == pytest.approx(-0.5)
    assert summary["edge_clearance_m"] > 0.0
    assert summary["terrain"]["profile"][0] == pytest.approx([config.station.terrain.start_x,
                                                              -0.5])


@pytest.mark.slow
def test_gap_of_0_6_m():
    """The least speed the planner finds for a 0.6 m gap (at least 1.0 m/s)."""
    config = JumpConfig(speed=1.2)
    plan = place_obstacle(config, gap_width=0.6)
    log, summary = _run(config, plan)
    assert summary["success"], summary["failure_reasons"]
    assert log.wslip[0, -1] > config.station.terrain.start_x + 0.6
    assert summary["landing_ground_height_m"] == pytest.approx(0.0)
    assert summary["edge_clearance_m"] > 0.0


@pytest.mark.slow
def test_jump_app_onto_a_0_4_m_step(tmp_path):
    """Five wheel radii up, the apex chosen by the planner (printed)."""
    result = run_app("jump", "--step-height", "0.4", "--speed", "1.0", "--out", tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "the lowest that clears a 0.4 m step up" in result.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["success"] and summary["landing_ground_height_m"] == pytest.approx(0.4)
    assert summary["terrain"]["kind"] == "step" and len(summary["jumps"]) == 1
    assert summary["edge_clearance_m"] > 0.0
    # The achieved apex above the take-off ground is the chosen one within 5 cm.
    assert summary["jumps"][0]["achieved_com_apex_m"] == pytest.approx(
        summary["desired_apex_m"], abs=0.05)


@pytest.mark.slow
def test_stairs_app_climbs_three_stairs(tmp_path):
    result = run_app("stairs", "--steps", "3", "--rise", "0.2", "--run", "1.5", "--out",
                     tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["success"], summary["failure_reasons"]
    jumps = summary["jumps"]
    assert len(jumps) == 3 and all(j["success"] for j in jumps)
    assert [j["landing_ground_height_m"] for j in jumps] == pytest.approx([0.2, 0.4, 0.6])
    assert [j["takeoff_ground_height_m"] for j in jumps] == pytest.approx([0.0, 0.2, 0.4])
    for key in ("desired_apex_m", "achieved_com_apex_m", "takeoff_time_s",
                "touchdown_time_s", "edge_clearance_m"):
        assert all(isinstance(j[key], float) for j in jumps), key
    times = [t for j in jumps for t in (j["takeoff_time_s"], j["touchdown_time_s"])]
    assert times == sorted(times)
    assert summary["terrain"]["kind"] == "stairs"
    np.testing.assert_allclose([z for _, z in summary["terrain"]["profile"]], [0.2, 0.4, 0.6])
    log = np.load(tmp_path / "log.npz")
    assert {"t", "q", "v", "position_names", "velocity_names"} <= set(log.files)


def test_takeoff_target_for_a_later_jump_and_another_apex():
    """The target of a jump started at t: the planned one shifted to t; another
    apex's (within the planner's reach) the template target of that apex."""
    config = JumpConfig()
    plan = plan_jump(config)
    horizon = config.switcher.takeoff_horizon
    assert plan.takeoff_target_for(5.0) == dataclasses.replace(plan.takeoff_target,
                                                               t_end=5.0 + horizon)
    expected = takeoff_target(config.wslip_params(), 0.9, config.speed, 5.0 + horizon,
                              config.takeoff_rule(), horizon=horizon,
                              initial_com_speed=config.speed)
    assert plan.takeoff_target_for(5.0, 0.9) == expected


def test_planned_arcs_are_drawn_in_meshcat():
    meshcat = start_meshcat()
    arcs = [np.array([[0.0, 0.6], [0.3, 1.0], [0.6, 0.7]]), np.array([[2.0, 0.8], [2.5, 1.1]])]
    draw_planned_jumps(meshcat, arcs)
    for k in range(2):
        for part in ("com_arc", "takeoff", "touchdown"):
            assert meshcat.HasPath(f"/plan/jump_{k}/{part}")
    assert not meshcat.HasPath("/plan/jump_2")


@pytest.mark.slow
def test_terrain_sweep_app_writes_its_map_and_report(tmp_path):
    """A small grid: every case gets a row, refused ones name the planner's limit."""
    result = run_app("terrain_sweep", "--kinds", "step_up", "--speeds", "0.3", "--workers", "2",
                     "--no-progress", "--out", tmp_path)
    assert result.returncode == 0, result.stderr
    for name in ("runs.csv", "success_map.png", "report.md"):
        assert (tmp_path / name).is_file()
    report = (tmp_path / "report.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith("| step up")]
    assert len(rows) == 4
    assert all("plan: 0.3 m/s cannot jump" in row for row in rows)
