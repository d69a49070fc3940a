"""models/nezha.urdf read back through a plain MultibodyPlant.

References are the paper's robot facts, closed-form planar kinematics and
Drake's own composite-inertia computation (CalcSpatialInertia), never the
station or projection code.
"""

import math

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import RevoluteJoint
from pydrake.systems.framework import DiagramBuilder

from wslip_drake.station import (
    ACTUATOR_NAMES,
    M_B_BODIES,
    M_W_BODIES,
    STANDING_HIP_ANGLE,
    STANDING_KNEE_ANGLE,
    add_nezha,
)
from wslip_drake.wslip.model import WslipParams

LINKS = ("torso", "left_thigh", "left_shank", "left_wheel",
         "right_thigh", "right_shank", "right_wheel")


def set_legs(plant, context, hip, knee, base=None):
    for side in ("left", "right"):
        plant.GetJointByName(f"{side}_hip").set_angle(context, hip)
        plant.GetJointByName(f"{side}_knee").set_angle(context, knee)
    if base is not None:
        plant.SetFreeBodyPose(context, plant.GetBodyByName("torso"), base)


def m_b_com(plant, context):
    """CoM of the m_b links from Drake's composite spatial inertia."""
    idx = [plant.GetBodyByName(n).index() for n in M_B_BODIES]
    return plant.CalcSpatialInertia(context, plant.world_frame(), idx).get_com()


def wheel_point(plant, context):
    return 0.5 * sum(
        plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(n)).translation()
        for n in ("left_wheel", "right_wheel"))


def hip_to_axle(plant, context, side="left"):
    """Distance from the hip axis (thigh y axis) to the wheel axle."""
    thigh = plant.GetBodyByName(f"{side}_thigh").body_frame()
    wheel = plant.GetBodyByName(f"{side}_wheel").body_frame()
    p = plant.CalcRelativeTransform(context, thigh, wheel).translation()
    return math.hypot(p[0], p[2])


def test_total_mass_matches_paper(plant):
    context = plant.CreateDefaultContext()
    total = plant.CalcTotalMass(context)
    assert total == pytest.approx(12.7, rel=0.01)
    assert sum(plant.GetBodyByName(n).default_mass() for n in LINKS) == pytest.approx(total)


def test_wslip_lumped_masses(plant):
    p = WslipParams()
    m_b = sum(plant.GetBodyByName(n).default_mass() for n in M_B_BODIES)
    m_w = sum(plant.GetBodyByName(n).default_mass() for n in M_W_BODIES)
    assert m_b == pytest.approx(p.m_b, rel=0.05)
    assert m_w == pytest.approx(p.m_w, rel=0.05)
    assert set(M_B_BODIES) | set(M_W_BODIES) == set(LINKS)
    assert not set(M_B_BODIES) & set(M_W_BODIES)


def test_six_actuators_with_paper_effort_limits(plant):
    assert plant.num_actuators() == 6
    names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    assert tuple(names) == ACTUATOR_NAMES
    for i in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(i)
        expected = 10.0 if actuator.name().endswith("wheel") else 60.0
        assert actuator.effort_limit() == pytest.approx(expected)
        assert actuator.joint().name() == actuator.name()


def test_floating_base_and_pitch_joints(plant):
    torso = plant.GetBodyByName("torso")
    assert torso.is_floating_base_body()
    assert plant.num_positions() == 7 + 6
    for name in ACTUATOR_NAMES:
        joint = plant.GetJointByName(name)
        assert isinstance(joint, RevoluteJoint)
        np.testing.assert_allclose(joint.revolute_axis(), [0.0, 1.0, 0.0])
        if name.endswith("wheel"):
            assert math.isinf(joint.position_upper_limits()[0])
    # Legs spaced sideways: the wheels at about +-0.2 m.
    context = plant.CreateDefaultContext()
    y = [plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(n)).translation()[1]
         for n in ("left_wheel", "right_wheel")]
    assert y[0] == pytest.approx(0.2, abs=0.05)
    assert y[1] == pytest.approx(-0.2, abs=0.05)


@pytest.mark.parametrize("name", LINKS)
def test_inertia_is_physically_valid(plant, name):
    body = plant.GetBodyByName(name)
    M = body.default_spatial_inertia()
    assert M.get_mass() > 0
    # Principal moments about the CoM: positive and the triangle inequality.
    I_com = M.Shift(M.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    moments = np.sort(np.linalg.eigvalsh(I_com))
    assert moments[0] > 0
    assert moments[0] + moments[1] >= moments[2]


def test_straight_and_folded_leg(plant):
    context = plant.CreateDefaultContext()
    set_legs(plant, context, 0.0, 0.0)
    assert hip_to_axle(plant, context) >= 0.86
    knee = plant.GetJointByName("left_knee")
    set_legs(plant, context, 0.0, knee.position_upper_limits()[0])
    assert hip_to_axle(plant, context) == pytest.approx(0.35, abs=0.02)
    # The knee bends one way only (0 = straight).
    assert knee.position_lower_limits()[0] == pytest.approx(0.0)


def test_leg_length_reaches_l0_with_knee_bent(plant):
    # Thigh and shank symmetric about the vertical: the axle is below the hip.
    context = plant.CreateDefaultContext()
    knee = 0.8
    set_legs(plant, context, -knee / 2, knee, RigidTransform([0, 0, 1.0]))
    L = np.linalg.norm(m_b_com(plant, context) - wheel_point(plant, context))
    assert L >= WslipParams().L0


def test_standing_angles_balance_at_base_height_079(plant):
    context = plant.CreateDefaultContext()
    set_legs(plant, context, STANDING_HIP_ANGLE, STANDING_KNEE_ANGLE,
             RigidTransform([0.0, 0.0, 0.79]))
    w = wheel_point(plant, context)
    c = m_b_com(plant, context)
    assert w[2] == pytest.approx(0.08, abs=1e-6)  # wheel spheres touch z = 0
    assert c[0] == pytest.approx(w[0], abs=1e-6)  # theta = 0
    # Closed form: planar two-link leg from the hip at the origin.
    l1 = l2 = 0.44
    qh, qk = STANDING_HIP_ANGLE, STANDING_KNEE_ANGLE
    x_axle = -l1 * math.sin(qh) - l2 * math.sin(qh + qk)
    z_axle = -l1 * math.cos(qh) - l2 * math.cos(qh + qk)
    assert w[0] == pytest.approx(x_axle, abs=1e-9)
    assert w[2] - 0.79 == pytest.approx(z_axle, abs=1e-9)
    # The default context (set by add_nezha) is this pose.
    default = plant.CreateDefaultContext()
    np.testing.assert_allclose(plant.GetPositions(default), plant.GetPositions(context),
                               atol=1e-12)


def test_collision_geometry():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_nezha(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    for name in LINKS:
        body = plant.GetBodyByName(name)
        assert plant.GetVisualGeometriesForBody(body)
        (gid,) = plant.GetCollisionGeometriesForBody(body)
        props = inspector.GetProximityProperties(gid)
        friction = props.GetProperty("material", "coulomb_friction")
        assert friction.dynamic_friction() == pytest.approx(1.0)
        if name.endswith("wheel"):
            shape = inspector.GetShape(gid)
            assert type(shape).__name__ == "Sphere"
            assert shape.radius() == pytest.approx(0.08)
            assert inspector.GetPoseInFrame(gid).translation() == pytest.approx([0, 0, 0])
    # Self-collisions are filtered.
    g = {n: plant.GetCollisionGeometriesForBody(plant.GetBodyByName(n))[0] for n in LINKS}
    assert inspector.CollisionFiltered(g["left_wheel"], g["right_wheel"])
    assert inspector.CollisionFiltered(g["torso"], g["left_shank"])
    assert inspector.NumGeometriesWithRole(Role.kIllustration) >= len(LINKS)
