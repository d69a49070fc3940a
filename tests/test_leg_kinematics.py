"""Closed-form leg kinematics against the plant's own kinematics.

References: MultibodyPlant's poses, translational Jacobians and bias
accelerations (of points measured in the torso frame), its gravity
generalized forces, its CoM velocity and its bodies' spatial velocities, all
at random states (random orientation, joint angles and velocities).
"""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, SpatialInertia

from wslip_drake.leg_kinematics import N_OUT, LegKinematics, leg_kinematics_kernel
from wslip_drake.station import (
    BASE_BODY,
    M_B_BODIES,
    WHEEL_BODIES,
    make_nezha_station,
    resolve_model,
)

_SHANKS = ("left_shank", "right_shank")


@pytest.fixture(scope="module")
def plant():
    return make_nezha_station().GetSubsystemByName("plant")


def random_state(plant, rng):
    context = plant.CreateDefaultContext()
    q = plant.GetPositions(context)
    quaternion = rng.normal(size=4)
    q[:4] = quaternion / np.linalg.norm(quaternion)
    q[4:7] = rng.uniform(-1.0, 1.0, 3)
    q[7:] = rng.uniform(-1.5, 1.5, len(q) - 7)
    v = rng.uniform(-3.0, 3.0, plant.num_velocities())
    return np.concatenate([q, v])


def test_leg_kinematics_matches_the_plant(plant):
    kinematics = LegKinematics(plant)
    context = plant.CreateDefaultContext()
    kV = JacobianWrtVariable.kV
    T = plant.GetBodyByName(BASE_BODY).body_frame()
    cols = kinematics.leg_velocity_indices
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = random_state(plant, rng)
        plant.SetPositionsAndVelocities(context, x)
        s = kinematics.evaluate(x)
        R_WB = plant.EvalBodyPoseInWorld(context, T.body()).rotation().matrix()
        np.testing.assert_allclose(s.R_WB, R_WB, atol=1e-12)
        for side, name in enumerate(WHEEL_BODIES):
            frame = plant.GetBodyByName(name).body_frame()
            origin = np.zeros(3)
            np.testing.assert_allclose(
                s.axle[side], plant.CalcRelativeTransform(context, T, frame).translation(),
                atol=1e-12)
            np.testing.assert_allclose(
                s.axle_jacobian[side],
                plant.CalcJacobianTranslationalVelocity(context, kV, frame, origin, T, T)[:, cols],
                atol=1e-12)
            np.testing.assert_allclose(
                s.axle_bias[side],
                plant.CalcBiasTranslationalAcceleration(context, kV, frame, origin, T, T)[:, 0],
                atol=1e-11)
        # The m_b CoM: the mass-weighted points of its bodies.
        m_b = sum(plant.GetBodyByName(n).default_mass() for n in M_B_BODIES)
        p_C, J_C, a_C = np.zeros(3), np.zeros((3, len(cols))), np.zeros(3)
        for n in M_B_BODIES:
            body = plant.GetBodyByName(n)
            p_cm = body.CalcCenterOfMassInBodyFrame(context)
            m = body.get_mass(context) / m_b
            p_C += m * (plant.CalcRelativeTransform(context, T, body.body_frame()) @ p_cm)
            J_C += m * plant.CalcJacobianTranslationalVelocity(
                context, kV, body.body_frame(), p_cm, T, T)[:, cols]
            a_C += m * plant.CalcBiasTranslationalAcceleration(
                context, kV, body.body_frame(), p_cm, T, T)[:, 0]
        np.testing.assert_allclose(s.m_b_com, p_C, atol=1e-12)
        np.testing.assert_allclose(s.m_b_jacobian, J_C, atol=1e-12)
        np.testing.assert_allclose(s.m_b_bias, a_C, atol=1e-11)
        np.testing.assert_allclose(
            s.gravity, plant.CalcGravityGeneralizedForces(context)[cols], atol=1e-10)
        X_WB = plant.EvalBodyPoseInWorld(context, T.body())
        np.testing.assert_allclose(
            X_WB @ np.asarray(s.com), plant.CalcCenterOfMassPositionInWorld(context), atol=1e-12)
        np.testing.assert_allclose(
            s.com_velocity, plant.CalcCenterOfMassTranslationalVelocityInWorld(context),
            atol=1e-12)
        for side, (shank, wheel) in enumerate(zip(_SHANKS, WHEEL_BODIES, strict=True)):
            axis = plant.EvalBodyPoseInWorld(
                context, plant.GetBodyByName(wheel)).rotation().matrix()[:, 1]
            w = plant.EvalBodySpatialVelocityInWorld(
                context, plant.GetBodyByName(shank)).rotational()
            assert s.shank_spin[side] == pytest.approx(w @ axis, abs=1e-12)


@pytest.mark.parametrize("joint", ["left_knee", "right_wheel"])
def test_a_leg_that_is_not_planar_is_refused(joint):
    # The joint's axis tilted by 0.1 rad about x: the closed form no longer
    # describes the leg (for the wheel only its spin axis, which no position
    # shows), and the check at construction says so.
    text = resolve_model("package://wslip_drake/nezha.urdf").read_text()
    knee = text.index(f'<joint name="{joint}"')
    axis = text.index('<axis xyz="0 1 0"/>', knee)
    text = text[:axis] + '<axis xyz="0 0.995 0.0998"/>' + text[axis + len('<axis xyz="0 1 0"/>'):]
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(text, "urdf")
    plant.Finalize()
    with pytest.raises(ValueError, match="not planar chains"):
        LegKinematics(plant)


def test_a_plant_with_other_degrees_of_freedom_is_refused():
    # plant_state is the robot's state: with another free body in the plant
    # its indices would be wrong, so the model says so.
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(
        resolve_model("package://wslip_drake/nezha.urdf").read_text(), "urdf")
    plant.AddRigidBody("ball", plant.AddModelInstance("ball"),
                       SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.Finalize()
    with pytest.raises(ValueError, match="only the robot's degrees of freedom"):
        LegKinematics(plant)


def test_the_compiled_kernel_takes_read_only_and_strided_states(plant):
    # The kernel has one signature (wslip_drake.compiled): a read-only or
    # strided plant state is converted to it, with the same results, and an
    # argument of another kind is refused rather than compiled anew.
    kinematics = LegKinematics(plant)
    x = random_state(plant, np.random.default_rng(5))
    expected = kinematics.evaluate(x)
    read_only = x.copy()
    read_only.flags.writeable = False
    strided = np.zeros((len(x), 2))
    strided[:, 0] = x
    for state in (read_only, strided[:, 0], list(x)):
        s = kinematics.evaluate(state)
        for name in ("R_WB", "axle", "axle_jacobian", "m_b_com", "gravity", "com_velocity"):
            np.testing.assert_array_equal(getattr(s, name), getattr(expected, name))
    with pytest.raises(TypeError):
        leg_kinematics_kernel(x.astype(np.float32), kinematics.rows, kinematics.geometry,
                              np.empty(N_OUT))
