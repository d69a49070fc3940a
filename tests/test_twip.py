"""T-WIP model against independent references.

References:

- the constrained 3-D multibody dynamics of Nezha (a separate continuous
  MultibodyPlant): ``CalcMassMatrix``, ``CalcBiasTerm``,
  ``CalcGravityGeneralizedForces`` and the actuation matrix, with the
  rolling-without-slip constraint of each wheel (the wheel's material point at
  the contact, centre - r z, has zero velocity; its acceleration-level form uses
  Drake's bias spatial accelerations) and the hips and knees locked, solved in
  the constraint null space (the six rolling rows are rank 5, so no KKT
  inverse). Accelerations are mapped to (theta'', v', psi'') by the torso's
  angular acceleration and the wheel centres' mean acceleration. This is the
  T-WIP's own assumption (rigid legs), so f, A_c and B_c must agree exactly
  (A_c by central differences of this reference);
- Nezha in the contact station with the hip/knee PD of the closed loop
  (compliant legs, compliant contact): the response to a wheel torque step
  over 20 ms, for B_c's pitch/forward rows within 5 %;
- the textbook planar wheeled pendulum (c_x = I_xz = 0, psidot = 0) in closed form;
- the URDF's numbers (models/README.md) and the StateProjection for the pose.
"""

import math

import numpy as np
import pytest
from conftest import LegPdAndWheels
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput
from scipy.linalg import null_space

from wslip_drake.config_loader import load_config
from wslip_drake.control.twip import (
    TwipConfig,
    TwipModel,
    TwipParams,
    leg_joint_angles,
    twip_dynamics,
    twip_linearization,
    twip_params_from_plant,
)
from wslip_drake.projection import StateProjection, TwipState, WslipState
from wslip_drake.station import (
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    STANDING_JOINT_ANGLES,
    WHEEL_BODIES,
    add_nezha,
    make_nezha_station,
)

R = 0.08
STANDING_L = 0.7276  # models/README.md


class ConstrainedNezha:
    """Rigid-leg Nezha rolling without slip: the multibody reference."""

    def __init__(self):
        plant = MultibodyPlant(0.0)
        add_nezha(plant)
        plant.Finalize()
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self.base = plant.GetBodyByName(BASE_BODY)
        self.wheels = [plant.GetBodyByName(n) for n in WHEEL_BODIES]
        self.leg_joints = [plant.GetJointByName(n) for n in LEG_JOINT_NAMES]
        self.m_b = [plant.GetBodyByName(n).index() for n in M_B_BODIES]
        self.B_act = plant.MakeActuationMatrix()
        actuators = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
        self.wheel_rows = [actuators.index(n) for n in ("left_wheel", "right_wheel")]

    def set_pose(self, hip, knee, tilt):
        """Joints at (hip, knee); the whole robot pitched about the axle so the
        m_b CoM is at ``tilt``; axle midpoint at (0, 0, r); heading +x."""
        plant, ctx = self.plant, self.context
        for joint in self.leg_joints:
            joint.set_angle(ctx, hip if joint.name().endswith("hip") else knee)
        plant.SetFreeBodyPose(ctx, self.base, RigidTransform())
        plant.SetVelocities(ctx, np.zeros(plant.num_velocities()))
        p_A = 0.5 * sum(plant.EvalBodyPoseInWorld(ctx, w).translation() for w in self.wheels)
        p_C = plant.CalcSpatialInertia(ctx, plant.world_frame(), self.m_b).get_com()
        tilt0 = math.atan2(p_C[0] - p_A[0], p_C[2] - p_A[2])
        R_WB = RotationMatrix.MakeYRotation(tilt - tilt0)
        plant.SetFreeBodyPose(ctx, self.base,
                              RigidTransform(R_WB, np.array([0.0, 0.0, R]) - R_WB @ p_A))

    def _jacobian(self, body):
        plant, ctx, world = self.plant, self.context, self.plant.world_frame()
        J = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3), world, world)
        bias = plant.CalcBiasSpatialAcceleration(
            ctx, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3), world, world)
        return J, bias.rotational(), bias.translational()

    def _constraints(self):
        """Rows G with G v = 0 and the bias G' v (rolling, then locked joints)."""
        nv = self.plant.num_velocities()
        r_off = np.array([0.0, 0.0, -R])  # wheel centre to contact, in world
        skew = np.array([[0.0, -r_off[2], r_off[1]], [r_off[2], 0.0, -r_off[0]],
                         [-r_off[1], r_off[0], 0.0]])
        rows, bias = [], []
        for wheel in self.wheels:
            J, b_rot, b_trans = self._jacobian(wheel)
            rows.append(J[3:] - skew @ J[:3])  # v_centre + w x r_off
            bias.append(b_trans + np.cross(b_rot, r_off))
        for joint in self.leg_joints:
            row = np.zeros((1, nv))
            row[0, joint.velocity_start()] = 1.0
            rows.append(row)
            bias.append([0.0])
        return np.vstack(rows), np.concatenate(bias)

    def xdot(self, hip, knee, x, tau):
        """(thetadot, theta'', v', psi'') at T-WIP state x and wheel torques tau."""
        plant, ctx = self.plant, self.context
        self.set_pose(hip, knee, x[0])
        G, _ = self._constraints()
        N = null_space(G)
        assert N.shape[1] == 3  # the T-WIP's three degrees of freedom
        J_base = self._jacobian(self.base)[0]
        J_wheels = [self._jacobian(w)[0] for w in self.wheels]
        T = np.vstack([J_base[1], 0.5 * (J_wheels[0][3] + J_wheels[1][3]), J_base[2]])
        v = N @ np.linalg.solve(T @ N, x[1:])
        plant.SetVelocities(ctx, v)
        G, G_bias = self._constraints()
        N = null_space(G)
        a_p = -np.linalg.lstsq(G, G_bias, rcond=None)[0]
        u = np.zeros(plant.num_actuators())
        u[self.wheel_rows] = tau
        M = plant.CalcMassMatrix(ctx)
        rhs = (plant.CalcGravityGeneralizedForces(ctx) - plant.CalcBiasTerm(ctx)
               + self.B_act @ u - M @ a_p)
        vdot = a_p + N @ np.linalg.solve(N.T @ M @ N, N.T @ rhs)
        J, b_rot, _ = self._jacobian(self.base)
        alpha = J[:3] @ vdot + b_rot
        a_W, v_W = np.zeros(3), np.zeros(3)
        for wheel in self.wheels:
            Jw, _, bw = self._jacobian(wheel)
            a_W += 0.5 * (Jw[3:] @ vdot + bw)
            v_W += 0.5 * (Jw[3:] @ v)
        # Heading frame = world here (zero yaw): theta'' = alpha_y (no roll),
        # v' = a_W.x + psidot v_W.y, psi'' = alpha_z.
        return np.array([x[1], alpha[1], a_W[0] + x[3] * v_W[1], alpha[2]])

    def linearization(self, hip, knee, x, tau, h=1e-6):
        A, B = np.zeros((4, 4)), np.zeros((4, 2))
        for j in range(4):
            dx = np.zeros(4)
            dx[j] = h
            A[:, j] = (self.xdot(hip, knee, x + dx, tau)
                       - self.xdot(hip, knee, x - dx, tau)) / (2 * h)
        for j in range(2):
            du = np.zeros(2)
            du[j] = 1.0
            B[:, j] = (self.xdot(hip, knee, x, tau + du) - self.xdot(hip, knee, x, tau - du)) / 2
        return A, B


@pytest.fixture(scope="module")
def reference():
    return ConstrainedNezha()


CASES = [
    # (L, x = (theta, thetadot, v, psidot), tau = (left, right))
    (STANDING_L, [0.0, 0.0, 0.0, 0.0], [0.0, 0.0]),
    (0.60, [0.1, 0.3, 1.0, 0.5], [1.0, 2.5]),
    (0.79, [-0.05, -0.4, 1.5, -0.8], [-2.0, 0.5]),
    (0.45, [0.2, 1.0, -0.5, 1.2], [3.0, -1.0]),
    (0.85, [-0.2, -0.5, -0.7, -1.2], [-3.0, 1.0]),
]


@pytest.mark.parametrize("L, x, tau", CASES)
def test_dynamics_and_jacobians_match_constrained_multibody(plant, reference, L, x, tau):
    p = twip_params_from_plant(plant, L)
    x, tau = np.array(x), np.array(tau)
    f_ref = reference.xdot(p.hip_angle, p.knee_angle, x, tau)
    np.testing.assert_allclose(twip_dynamics(p, x, tau), f_ref, rtol=1e-9, atol=1e-10)
    A_ref, B_ref = reference.linearization(p.hip_angle, p.knee_angle, x, tau)
    A, B = twip_linearization(p, x, tau)
    # A_ref by central differences (h = 1e-6): agreement to ~1e-7 of its scale.
    np.testing.assert_allclose(A, A_ref, atol=1e-6 * np.max(np.abs(A_ref)))
    # f is affine in tau: B_ref is exact.
    np.testing.assert_allclose(B, B_ref, rtol=1e-10, atol=1e-10)


def test_pose_has_the_leg_length_and_zero_tilt(plant):
    """leg_joint_angles against the StateProjection of the robot at that pose."""
    station_plant = make_nezha_station().GetSubsystemByName("plant")
    projection = StateProjection(station_plant)
    context = projection.CreateDefaultContext()
    ctx = station_plant.CreateDefaultContext()
    for L in (0.45, 0.60, STANDING_L, 0.85):
        hip, knee = leg_joint_angles(plant, L)
        for name in LEG_JOINT_NAMES:
            station_plant.GetJointByName(name).set_angle(ctx, hip if "hip" in name else knee)
        projection.get_plant_state_input_port().FixValue(
            context, station_plant.GetPositionsAndVelocities(ctx))
        s = WslipState(projection.get_wslip_state_output_port().Eval(context))
        assert s.L == pytest.approx(L, abs=1e-9)
        assert s.theta == pytest.approx(0.0, abs=1e-9)
    # The standing pose of the station is the L = 0.7276 m pose (README).
    hip, knee = leg_joint_angles(plant, STANDING_L)
    assert hip == pytest.approx(STANDING_JOINT_ANGLES["left_hip"], abs=2e-4)
    assert knee == pytest.approx(STANDING_JOINT_ANGLES["left_knee"], abs=2e-4)
    with pytest.raises(ValueError):
        leg_joint_angles(plant, 0.30)  # beyond the knee's 2.32 rad limit


def test_parameters_are_the_urdf_numbers(plant):
    p = twip_params_from_plant(plant, STANDING_L)
    assert p.pendulum_mass == pytest.approx(12.7 - 2 * 1.0)  # all but the wheels
    assert p.wheel_mass == pytest.approx(1.0)
    assert p.wheel_axial_inertia == pytest.approx(0.0032)
    assert p.wheel_diametral_inertia == pytest.approx(0.001733)
    assert p.half_track == pytest.approx(0.20)
    assert p.wheel_radius == pytest.approx(R)
    assert p.gravity == pytest.approx(9.81)
    # Pendulum CoM from the axle: m_b (9.5 kg) at L straight above it, plus the
    # two shanks (0.6 kg each, CoM 0.44 - 0.348 = 0.092 m from the axle towards
    # the knee, which points forward; shank angle from vertical = hip + knee).
    shank = p.hip_angle + p.knee_angle
    assert p.com_z == pytest.approx((9.5 * STANDING_L + 1.2 * 0.092 * math.cos(shank)) / 10.7,
                                    abs=1e-5)
    assert p.com_x == pytest.approx(1.2 * 0.092 * math.sin(shank) / 10.7, abs=1e-5)
    assert math.degrees(p.com_offset_angle) == pytest.approx(0.51, abs=0.02)


def test_planar_limit_is_the_textbook_wheeled_pendulum():
    """c_x = I_xz = 0, psidot = 0: the classic T-WIP linearisation at the top."""
    m, ell, Iyy, mw, Ia, Id, r, b, g, Izz = 9.0, 0.6, 0.5, 1.0, 0.003, 0.002, 0.08, 0.2, 9.81, 0.2
    p = TwipParams(leg_length=ell, pendulum_mass=m, com_x=0.0, com_z=ell, inertia_xx=0.6,
                   inertia_yy=Iyy, inertia_zz=Izz, inertia_xz=0.0, wheel_mass=mw,
                   wheel_axial_inertia=Ia, wheel_diametral_inertia=Id, wheel_radius=r,
                   half_track=b, gravity=g, hip_angle=0.0, knee_angle=0.0)
    A, B = twip_linearization(p, np.zeros(4), np.zeros(2))
    Mv = m + 2 * mw + 2 * Ia / r**2
    det = Mv * (Iyy + m * ell**2) - (m * ell) ** 2
    A_ref = np.zeros((4, 4))
    A_ref[0, 1] = 1.0
    A_ref[1, 0] = Mv * m * g * ell / det
    A_ref[2, 0] = -(m * ell) * m * g * ell / det
    b_theta = -(Mv + m * ell / r) / det
    b_v = ((Iyy + m * ell**2) / r + m * ell) / det
    b_psi = (b / r) / (Izz + 2 * (mw * b**2 + Id + Ia * b**2 / r**2))
    B_ref = np.array([[0, 0], [b_theta, b_theta], [b_v, b_v], [-b_psi, b_psi]])
    np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B, B_ref, rtol=1e-12, atol=1e-12)


def test_vectorised_linearisation_and_table(plant):
    """TwipModel's table against the exact parameters between its nodes."""
    model = TwipModel(plant)
    Ls = np.array([0.455, 0.6, 0.7276, 0.835])
    x = np.array([[0.05, -0.1, 0.0, 0.2], [0.2, 0.0, -0.3, 0.1],
                  [1.0, 0.5, 0.0, -1.0], [0.3, 0.0, 0.0, -0.4]])
    tau = np.array([[1.0, 0.0, -2.0, 0.5], [1.0, 3.0, 0.0, 0.5]])
    A, B = model.linearize(x, Ls, tau)
    assert A.shape == (4, 4, 4) and B.shape == (4, 4, 2)
    for k, L in enumerate(Ls):
        A_k, B_k = twip_linearization(twip_params_from_plant(plant, L), x[:, k], tau[:, k])
        np.testing.assert_allclose(A[k], A_k, rtol=0.01, atol=0.01 * np.max(np.abs(A_k)))
        np.testing.assert_allclose(B[k], B_k, rtol=0.01, atol=0.01 * np.max(np.abs(B_k)))


def _station_response(tau, duration=0.02):
    builder = DiagramBuilder()
    station = builder.AddSystem(make_nezha_station())
    plant = station.GetSubsystemByName("plant")
    projection = builder.AddSystem(StateProjection(plant))
    legs = builder.AddSystem(LegPdAndWheels(plant))
    wheels = builder.AddSystem(ConstantVectorSource(np.asarray(tau, dtype=float)))
    builder.Connect(station.GetOutputPort("state"), projection.get_plant_state_input_port())
    builder.Connect(station.GetOutputPort("state"), legs.GetInputPort("plant_state"))
    builder.Connect(wheels.get_output_port(), legs.GetInputPort("wheel_torque"))
    builder.Connect(legs.get_output_port(), station.GetInputPort("actuation"))
    log = LogVectorOutput(projection.get_twip_state_output_port(), builder, duration)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    return log.FindLog(simulator.get_context()).data()[:, -1]


def test_torque_response_matches_the_contact_station(plant):
    """B_c's pitch and forward rows against Nezha in the contact station.

    Standing, legs on the closed loop's PD (kp 600, kd 10), the change of
    (thetadot, v) over 20 ms caused by a 1 N m torque on each wheel (the
    difference with a zero-torque run removes gravity's slow fall) is
    B_c tau * 20 ms to within 5 % (measured: 1.5 % and 0.9 %; the leg and
    contact compliance the T-WIP leaves out). The yaw row is not checked
    here: the projection's yaw rate is the torso's, which under a
    differential torque first turns the wrong way while the PD legs
    scissor (the T-WIP models the axle line's yaw, with rigid legs).
    """
    T = 0.02
    base = TwipState(_station_response([0.0, 0.0], T))
    pushed = TwipState(_station_response([1.0, 1.0], T))
    _, B = twip_linearization(twip_params_from_plant(plant, STANDING_L),
                              np.zeros(4), np.zeros(2))
    expected = B @ [1.0, 1.0]
    measured_tilt_accel = (pushed.tilt_rate - base.tilt_rate) / T
    measured_accel = (pushed.forward_speed - base.forward_speed) / T
    assert measured_tilt_accel == pytest.approx(expected[1], rel=0.05)
    assert measured_accel == pytest.approx(expected[2], rel=0.05)


def test_config_loads_from_yaml():
    config = load_config(TwipConfig, text="leg_length_min: 0.5\nleg_length_step: 0.02\n")
    assert config.leg_length_min == 0.5 and config.leg_length_step == 0.02
    with pytest.raises(Exception, match="leg_length_max"):
        load_config(TwipConfig, text="leg_length_min: 0.8\nleg_length_max: 0.7\n")
