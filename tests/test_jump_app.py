"""apps/jump.py end to end: a short jump from rest, checked from log.npz with
an independent MultibodyPlant (CoM apex, flight interval, ground contacts,
balance), against summary.json and the success rule."""

import json
import math

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from wslip_drake.station import (
    M_B_BODIES,
    WHEEL_BODIES,
    WHEEL_RADIUS,
    StationConfig,
    add_nezha,
    add_terrain,
)

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow

APEX, SPEED = 0.9, 0.0


@pytest.fixture(scope="module")
def jump_run(tmp_path_factory):
    from conftest import run_app

    out = tmp_path_factory.mktemp("jump") / "run"
    result = run_app("jump", "--apex", APEX, "--speed", SPEED, "--out", out)
    return result, out


@pytest.fixture(scope="module")
def reference_plant():
    """The robot and flat ground in a fresh plant + scene graph (not the app's)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_nezha(plant)
    add_terrain(plant, StationConfig())
    plant.Finalize()
    diagram = builder.Build()
    return diagram, plant, scene_graph


def test_writes_all_outputs_and_exit_matches_success(jump_run):
    result, out = jump_run
    for name in ("jump.html", "trajectories.png", "log.npz", "summary.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    for key in ("success", "fell", "desired_apex_m", "achieved_com_apex_m", "takeoff_time_s",
                "touchdown_time_s", "flight_time_s", "max_abs_tilt_deg", "max_abs_torque_nm",
                "planner_solve_ms", "phases"):
        assert key in summary, key
    assert result.returncode == (0 if summary["success"] else 1), result.stderr
    assert summary["success"], summary["failure_reasons"]
    assert summary["transport"] == "in_process"
    names = [p["name"] for p in summary["phases"]]
    assert names == ["BALANCE", "TAKEOFF_STANCE", "FLIGHT", "LANDING_STANCE", "BALANCE"]


def test_log_recomputed_with_an_independent_plant(jump_run, reference_plant):
    _, out = jump_run
    summary = json.loads((out / "summary.json").read_text())
    data = np.load(out / "log.npz")
    diagram, plant, scene_graph = reference_plant
    assert list(data["position_names"]) == list(plant.GetPositionNames(
        add_model_instance_prefix=False))
    t, q, v = data["t"], data["q"], data["v"]
    root = diagram.CreateDefaultContext()
    context = plant.GetMyContextFromRoot(root)
    sg_context = scene_graph.GetMyContextFromRoot(root)
    inspector = scene_graph.model_inspector()
    wheel_bodies = {plant.GetBodyByName(n).index() for n in WHEEL_BODIES}
    world = plant.world_body().index()

    com_z, axle_z, other_contact = [], [], False
    for k in range(0, len(t), 5):
        plant.SetPositions(context, q[:, k])
        com_z.append(plant.CalcCenterOfMassPositionInWorld(context)[2])
        axle_z.append([plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(n))
                       .translation()[2] for n in WHEEL_BODIES])
        query = scene_graph.get_query_output_port().Eval(sg_context)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.005):
            bodies = [plant.GetBodyFromFrameId(inspector.GetFrameId(g)).index()
                      for g in (pair.id_A, pair.id_B)]
            if world in bodies and not wheel_bodies & set(bodies) and pair.distance < 0.0:
                other_contact = True
    ts = t[::5]
    com_z, axle_z = np.array(com_z), np.array(axle_z).T

    # Flight interval: both axles at least 2 cm above their rest height.
    up = np.all(axle_z - WHEEL_RADIUS >= 0.02, axis=0)
    assert up.any()
    first, last = ts[np.argmax(up)], ts[len(up) - 1 - np.argmax(up[::-1])]
    assert last - first >= 0.05
    assert summary["takeoff_time_s"] - 0.03 <= first <= summary["takeoff_time_s"] + 0.08
    assert summary["touchdown_time_s"] - 0.08 <= last <= summary["touchdown_time_s"] + 0.03
    # The CoM apex, above the (flat) take-off ground.
    in_flight = (ts >= summary["takeoff_time_s"]) & (ts <= summary["touchdown_time_s"])
    assert np.max(com_z[in_flight]) == pytest.approx(summary["achieved_com_apex_m"], abs=5e-3)
    # Only the wheels touch the ground.
    assert not other_contact

    # Balanced 2 s after touchdown: tilt of the m_b CoM over the axle midpoint,
    # and the axle midpoint's speed, from the plant directly.
    i = int(np.searchsorted(t, summary["touchdown_time_s"] + 2.0))
    i = min(i, len(t) - 1)
    plant.SetPositions(context, q[:, i])
    plant.SetVelocities(context, v[:, i])
    indices = [plant.GetBodyByName(n).index() for n in M_B_BODIES]
    c = plant.CalcSpatialInertia(context, plant.world_frame(), indices).get_com()
    axles = [plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(n)).translation()
             for n in WHEEL_BODIES]
    velocities = [plant.EvalBodySpatialVelocityInWorld(context, plant.GetBodyByName(n))
                  .translational() for n in WHEEL_BODIES]
    w, w_dot = 0.5 * (axles[0] + axles[1]), 0.5 * (velocities[0] + velocities[1])
    R = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("torso")).rotation().matrix()
    heading = np.array([R[0, 0], R[1, 0], 0.0]) / math.hypot(R[0, 0], R[1, 0])
    leg = c - w
    tilt = math.degrees(math.atan2(leg @ heading, leg[2]))
    assert abs(tilt) < 5.0
    assert abs(w_dot @ heading - SPEED) < 0.1


def _at_takeoff(jump_run, reference_plant):
    """(summary, the reference plant, its context at the logged state nearest the
    switcher's take-off)."""
    _, out = jump_run
    summary = json.loads((out / "summary.json").read_text())
    data = np.load(out / "log.npz")
    _, plant, _ = reference_plant
    context = plant.CreateDefaultContext()
    i = int(np.argmin(np.abs(data["t"] - summary["takeoff_time_s"])))
    plant.SetPositions(context, data["q"][:, i])
    plant.SetVelocities(context, data["v"][:, i])
    return summary, plant, context


def test_takeoff_tracking_recomputed_with_an_independent_plant(jump_run, reference_plant):
    """summary.json's achieved take-off Ldot and CoM vertical speed from the
    logged plant state at the switcher's take-off: L from the m_b CoM (torso
    and thighs) to the axle midpoint, and the whole robot's CoM (Drake's)."""
    summary, plant, context = _at_takeoff(jump_run, reference_plant)
    tracking = summary["takeoff_tracking"]
    m_b, p_C, v_C = 0.0, np.zeros(3), np.zeros(3)
    for name in M_B_BODIES:
        body = plant.GetBodyByName(name)
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        com = X_WB.rotation() @ body.CalcCenterOfMassInBodyFrame(context)
        V = plant.EvalBodySpatialVelocityInWorld(context, body)
        m = body.get_mass(context)
        m_b += m
        p_C += m * (X_WB.translation() + com)
        v_C += m * (V.translational() + np.cross(V.rotational(), com))
    p_C, v_C = p_C / m_b, v_C / m_b
    p_W = 0.5 * sum(plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(n)).translation()
                    for n in WHEEL_BODIES)
    v_W = 0.5 * sum(plant.EvalBodySpatialVelocityInWorld(context, plant.GetBodyByName(n))
                    .translational() for n in WHEEL_BODIES)
    leg = p_C - p_W
    Ldot = leg @ (v_C - v_W) / np.linalg.norm(leg)
    com_vz = plant.CalcCenterOfMassTranslationalVelocityInWorld(context)[2]
    assert tracking["achieved_ldot_m_s"] == pytest.approx(Ldot, abs=1e-6)
    assert tracking["achieved_com_vz_m_s"] == pytest.approx(com_vz, abs=1e-6)
    assert tracking["planned_ldot_m_s"] > 0 and tracking["planned_com_vz_m_s"] > 0


def test_commanded_torques_within_limits(jump_run):
    _, out = jump_run
    data = np.load(out / "log.npz")
    limits = [60.0 if "wheel" not in n else 10.0 for n in data["actuator_names"]]
    assert np.all(np.abs(data["u"]) <= np.array(limits)[:, None] + 1e-9)


def test_takeoff_momentum_and_speed_recomputed_body_by_body(jump_run, reference_plant):
    """summary.json's angular momentum about the CoM and the pitch axis at the
    switcher's take-off, summed body by body (m (p - c) x v + I w, each body's
    inertia about its own CoM in world), and the CoM's forward speed miss."""
    summary, plant, context = _at_takeoff(jump_run, reference_plant)
    bodies = [plant.get_body(b) for b in plant.GetBodyIndices(plant.GetModelInstanceByName(
        "nezha"))]
    masses = np.array([b.get_mass(context) for b in bodies])
    points, velocities, spins, inertias = [], [], [], []
    for body in bodies:
        X = plant.EvalBodyPoseInWorld(context, body)
        V = plant.EvalBodySpatialVelocityInWorld(context, body)
        r = X.rotation().matrix() @ body.CalcCenterOfMassInBodyFrame(context)
        points.append(X.translation() + r)
        velocities.append(V.translational() + np.cross(V.rotational(), r))
        spins.append(V.rotational())
        R = X.rotation().matrix()
        inertia = body.CalcSpatialInertiaInBodyFrame(context).Shift(
            body.CalcCenterOfMassInBodyFrame(context)).CalcRotationalInertia().CopyToFullMatrix3()
        inertias.append(R @ inertia @ R.T)
    c = masses @ np.array(points) / masses.sum()
    H = sum(m * np.cross(p - c, v) + inertia @ w
            for m, p, v, w, inertia in zip(masses, points, velocities, spins, inertias,
                                           strict=True))
    torso = plant.GetBodyByName("torso")
    x = plant.EvalBodyPoseInWorld(context, torso).rotation().matrix()[:, 0]
    psi = math.atan2(x[1], x[0])
    pitch = -math.sin(psi) * H[0] + math.cos(psi) * H[1]
    assert summary["takeoff_angular_momentum_kg_m2_s"] == pytest.approx(pitch, abs=1e-6)
    cx_dot = masses @ np.array(velocities)[:, 0] / masses.sum()
    assert summary["takeoff_speed_error_m_s"] == pytest.approx(cx_dot - summary["speed_m_s"],
                                                               abs=1e-6)
