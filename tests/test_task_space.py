"""Task-space QP controller (eqs. wbcmodel, dob, stancetrackwb, stancecontrolPD).

References: scipy's bounded least squares (lsq_linear) for the QP, central
finite differences of positions computed here from the plant's body poses
for J_t and Jdot_t qdot_c, the projection's W-SLIP state, Drake's inverse
dynamics for the static torques G_c, a KKT solve of the constrained dynamics
for the mode inertias, and closed-loop simulations of the 3-D station judged
by the projection's leg length and the torso's roll-pitch-yaw.
"""

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantValueSource,
    ConstantVectorSource,
    MatrixGain,
    VectorLogSink,
)
from scipy.optimize import brentq, lsq_linear

from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.control.actuation import ActuationMux
from wslip_drake.control.demo_balance import DemoBalanceController
from wslip_drake.control.observers import SuperTwistingGains, SuperTwistingObserver
from wslip_drake.control.references import (
    ControlMode,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.control.task_space import (
    INERTIA_MODELS,
    MODE_NAMES,
    QP_NOT_FINITE,
    TaskSpaceConfig,
    TaskSpaceController,
    TaskSpaceQp,
)
from wslip_drake.control.task_space.joint_model import MODES
from wslip_drake.projection import StateProjection
from wslip_drake.station import (
    ACTUATOR_NAMES,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    STANDING_JOINT_ANGLES,
    WHEEL_BODIES,
    WHEEL_RADIUS,
    add_nezha,
    make_nezha_station,
)

G = 9.81


@pytest.fixture(scope="module")
def plant():
    p = MultibodyPlant(0.001)
    add_nezha(p)
    p.Finalize()
    return p


def _indices(plant):
    q = [plant.GetJointByName(n).position_start() for n in LEG_JOINT_NAMES]
    v = [plant.GetJointByName(n).velocity_start() for n in LEG_JOINT_NAMES]
    return np.array(q), np.array(v)


def _random_state(plant, rng, joint_spread=0.15, speed=0.5):
    ctx = plant.CreateDefaultContext()
    x = plant.GetPositionsAndVelocities(ctx).copy()
    q_idx, _ = _indices(plant)
    x[q_idx] += rng.uniform(-joint_spread, joint_spread, 4)
    # Some base orientation and motion too (the tasks must not depend on them
    # except the torso pitch).
    rpy = RollPitchYaw(0.0, rng.uniform(-0.1, 0.1), rng.uniform(-1.0, 1.0))
    x[:4] = rpy.ToQuaternion().wxyz()
    nq = plant.num_positions()
    x[nq:] = rng.normal(0.0, speed, plant.num_velocities())
    x[nq:nq + 3] = [0.0, rng.normal(0.0, speed), rng.normal(0.0, speed)]  # no roll rate
    return x


def _geometry(plant, x):
    """Independent task geometry from body poses: (l in the torso frame, axle L, axle R)."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, x)
    X_WT = plant.EvalBodyPoseInWorld(ctx, plant.GetBodyByName("torso"))
    X_TW = X_WT.inverse()
    mass, c = 0.0, np.zeros(3)
    for name in M_B_BODIES:
        b = plant.GetBodyByName(name)
        m = b.get_mass(ctx)
        c += m * (plant.EvalBodyPoseInWorld(ctx, b) @ b.CalcCenterOfMassInBodyFrame(ctx))
        mass += m
    c /= mass
    axles = [plant.EvalBodyPoseInWorld(ctx, plant.GetBodyByName(n)).translation()
             for n in WHEEL_BODIES]
    w = 0.5 * (axles[0] + axles[1])
    leg_T = X_TW.rotation() @ (c - w)
    return leg_T, X_TW @ axles[0], X_TW @ axles[1]


def _task_positions(plant, x):
    """(L, gamma, dx, dz): gamma = atan2(l_x, l_z) in the torso frame."""
    leg, a_l, a_r = _geometry(plant, x)
    return np.array([np.linalg.norm(leg), math.atan2(leg[0], leg[2]),
                     a_l[0] - a_r[0], a_l[2] - a_r[2]])


# ---------------------------------------------------------------------------
# Configuration.


def test_config_loads_from_yaml_and_validates():
    config = load_config(TaskSpaceConfig, text="kp: [100, 200, 300, 400]\ntorque_limit: 50")
    assert config.kp == [100.0, 200.0, 300.0, 400.0] and config.torque_limit == 50.0
    with pytest.raises(ConfigError, match="kd"):
        load_config(TaskSpaceConfig, text="kd: [1, 2]")
    with pytest.raises(ConfigError, match="q_weights"):
        load_config(TaskSpaceConfig, text="q_weights: [1, 0, 1, 1]")
    with pytest.raises(ConfigError, match="inertia_model"):
        load_config(TaskSpaceConfig, text="inertia_model: exact")
    with pytest.raises(ConfigError, match="torque_limit"):
        load_config(TaskSpaceConfig, text="torque_limit: -1")


# ---------------------------------------------------------------------------
# Kinematics and model.


def test_task_jacobian_and_bias_match_finite_differences(plant):
    tsc = TaskSpaceController(plant)
    q_idx, v_idx = _indices(plant)
    nq = plant.num_positions()
    rng = np.random.default_rng(7)
    proj = StateProjection(plant)
    pctx = proj.CreateDefaultContext()
    for _ in range(4):
        x = _random_state(plant, rng)
        kin = tsc.CalcTaskKinematics(x)
        eps = 1e-6
        J_fd = np.zeros((4, 4))
        for j in range(4):
            xp, xm = x.copy(), x.copy()
            xp[q_idx[j]] += eps
            xm[q_idx[j]] -= eps
            J_fd[:, j] = (_task_positions(plant, xp) - _task_positions(plant, xm)) / (2 * eps)
        J_fd[1] *= -1.0  # phi = theta - gamma with theta exogenous
        np.testing.assert_allclose(kin.jacobian, J_fd, atol=1e-7)
        # Jdot qdot = d/ds (J(q + s qdot) qdot) at s = 0.
        v_c = x[nq + v_idx]

        def Jv(s, x=x, v_c=v_c):
            xs = x.copy()
            xs[q_idx] += s * v_c
            return tsc.CalcTaskKinematics(xs).jacobian @ v_c

        np.testing.assert_allclose(kin.bias, (Jv(1e-6) - Jv(-1e-6)) / 2e-6, atol=1e-6)
        # Values: L and Ldot as the projection's W-SLIP state; the torso pitch.
        proj.get_plant_state_input_port().FixValue(pctx, x)
        wslip = proj.get_wslip_state_output_port().Eval(pctx)
        assert kin.value[0] == pytest.approx(wslip[2], abs=1e-12)
        assert kin.rate[0] == pytest.approx(wslip[6], abs=1e-10)
        pitch = RollPitchYaw(Quaternion(x[:4])).pitch_angle()
        assert kin.value[1] == pytest.approx(pitch, abs=1e-12)
        assert kin.rate[1] == pytest.approx(_pitch_rate(plant, x), abs=1e-7)
        np.testing.assert_allclose(kin.value[2:], _task_positions(plant, x)[2:], atol=1e-12)


def _pitch_rate(plant, x, eps=1e-6):
    """d/dt of the roll-pitch-yaw pitch, by central differences along qdot."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, x)
    qdot = plant.MapVelocityToQDot(ctx, x[plant.num_positions():])
    q = x[:plant.num_positions()]

    def pitch(qs):
        return RollPitchYaw(Quaternion(qs[:4] / np.linalg.norm(qs[:4]))).pitch_angle()

    return (pitch(q + eps * qdot) - pitch(q - eps * qdot)) / (2 * eps)


def _balanced_positions(plant, knee_offset=0.0):
    """Standing joint angles (knees offset) with the base pitched so that the
    whole robot's CoM is over the axles' midpoint: a static equilibrium."""
    ctx = plant.CreateDefaultContext()
    q_idx, _ = _indices(plant)

    def offset(pitch):
        q = plant.GetPositions(ctx)
        q[q_idx[[1, 3]]] = STANDING_JOINT_ANGLES["left_knee"] + knee_offset
        plant.SetPositions(ctx, q)
        plant.SetFreeBodyPose(ctx, plant.GetBodyByName("torso"),
                              RigidTransform(RotationMatrix.MakeYRotation(pitch), [0, 0, 0.8]))
        com = plant.CalcCenterOfMassPositionInWorld(ctx)
        axle = np.mean([plant.EvalBodyPoseInWorld(ctx, plant.GetBodyByName(n)).translation()
                        for n in WHEEL_BODIES], axis=0)
        return com[0] - axle[0]

    offset(brentq(offset, -0.5, 0.5, xtol=1e-14))
    return plant.GetPositionsAndVelocities(ctx), ctx


@pytest.mark.parametrize("inertia_model", INERTIA_MODELS)
@pytest.mark.parametrize("knee_offset", [0.0, 0.3])
def test_gravity_torques_match_inverse_dynamics_in_static_balance(plant, knee_offset,
                                                                  inertia_model):
    x, ctx = _balanced_positions(plant, knee_offset)
    tsc = TaskSpaceController(plant, TaskSpaceConfig(inertia_model=inertia_model))
    model = tsc.CalcJointModel(x, ControlMode.STANCE)
    # Inverse dynamics at rest with gravity and each wheel carrying half the weight.
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(ctx, forces)
    weight = plant.CalcTotalMass(ctx) * G
    for name in WHEEL_BODIES:
        body = plant.GetBodyByName(name)
        body.AddInForce(ctx, np.zeros(3), SpatialForce(np.zeros(3), [0, 0, weight / 2]),
                        plant.world_frame(), forces)
    tau = plant.CalcInverseDynamics(ctx, np.zeros(plant.num_velocities()), forces)
    _, v_idx = _indices(plant)
    np.testing.assert_allclose(tau[:6], 0.0, atol=1e-9)  # it is an equilibrium
    np.testing.assert_allclose(model.gravity, tau[v_idx], atol=1e-9)
    # In free fall at rest no joint needs a torque.
    np.testing.assert_allclose(tsc.CalcJointModel(x, ControlMode.FLIGHT).gravity, 0.0,
                               atol=1e-9)


def test_full_joint_model_is_the_plants_constrained_dynamics(plant):
    """H_c^-1 (tau_c - G_c) is the plant's joint acceleration for any tau_c, at a
    moving state: in stance with both axles held (KKT with Drake's point
    Jacobians and bias accelerations), in flight from M, C(q, v) v and tau_g
    (every mode pinned in stance: see test_pinned_modes_blend_the_free_mobility)."""
    rng = np.random.default_rng(11)
    tsc = TaskSpaceController(plant, TaskSpaceConfig(inertia_model="full",
                                                     pinned_modes=[1.0, 1.0, 1.0, 1.0]))
    _, v_idx = _indices(plant)
    n = plant.num_velocities()
    ctx = plant.CreateDefaultContext()
    W, T = plant.world_frame(), plant.GetBodyByName("torso").body_frame()
    for _ in range(3):
        x = _random_state(plant, rng, speed=1.0)
        plant.SetPositionsAndVelocities(ctx, x)
        M = plant.CalcMassMatrix(ctx)
        h = plant.CalcBiasTerm(ctx) - plant.CalcGravityGeneralizedForces(ctx)
        frames = [plant.GetBodyByName(b).body_frame() for b in WHEEL_BODIES]
        rows = [0, 1, 2, 3, 5]  # both axles in the torso's x, z; the left one in y
        J = np.vstack([plant.CalcJacobianTranslationalVelocity(
            ctx, JacobianWrtVariable.kV, f, np.zeros(3), W, T) for f in frames])[rows]
        bias = np.concatenate([plant.CalcBiasTranslationalAcceleration(
            ctx, JacobianWrtVariable.kV, f, np.zeros(3), W, T)[:, 0] for f in frames])[rows]
        K = np.block([[M, J.T], [J, np.zeros((5, 5))]])
        tau = rng.uniform(-40.0, 40.0, 4)
        generalized = -h.copy()
        generalized[v_idx] += tau
        for mode in (ControlMode.STANCE, ControlMode.FLIGHT):
            if mode == ControlMode.STANCE:
                vdot = np.linalg.solve(K, np.concatenate([generalized, -bias]))[:n]
            else:
                vdot = np.linalg.solve(M, generalized)
            model = tsc.CalcJointModel(x, mode)
            np.testing.assert_allclose(model.inertia_inverse @ (tau - model.gravity),
                                       vdot[v_idx], rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(model.inertia @ model.inertia_inverse, np.eye(4),
                                       atol=1e-9)


def test_pinned_modes_blend_the_free_mobility(plant):
    """In stance, mirror mode k's mobility v_k^T H_c^-1 v_k is pinned_modes[k] of
    the pinned one plus the rest of the free legs' (flight's); the others hold."""
    x = _random_state(plant, np.random.default_rng(5), speed=0.5)
    pinned = TaskSpaceController(plant, TaskSpaceConfig(pinned_modes=[1.0, 1.0, 1.0, 1.0]))
    blended = TaskSpaceController(plant, TaskSpaceConfig(pinned_modes=[1.0, 0.5, 1.0, 0.9]))
    A_p = pinned.CalcJointModel(x, ControlMode.STANCE).inertia_inverse
    A_f = pinned.CalcJointModel(x, ControlMode.FLIGHT).inertia_inverse
    A_b = blended.CalcJointModel(x, ControlMode.STANCE).inertia_inverse
    for k, share in enumerate([1.0, 0.5, 1.0, 0.9]):
        v = MODES[:, k]
        assert v @ A_b @ v == pytest.approx(share * (v @ A_p @ v) + (1 - share) * (v @ A_f @ v),
                                            rel=1e-9)


def test_mode_inertias_match_constrained_dynamics(plant):
    x = _random_state(plant, np.random.default_rng(3), speed=0.0)
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, x)
    M = plant.CalcMassMatrix(ctx)
    W = plant.world_frame()
    T = plant.GetBodyByName("torso").body_frame()
    # The stance constraint: both axles fixed in the torso's x and z and the
    # left one in y (measured in world, expressed in the torso frame).
    J = np.vstack([plant.CalcJacobianTranslationalVelocity(
        ctx, JacobianWrtVariable.kV, plant.GetBodyByName(n).body_frame(), np.zeros(3), W, T)
        for n in WHEEL_BODIES])[[0, 1, 2, 3, 5]]
    # KKT: [M J^T; J 0] [vdot; -lambda] = [S^T tau; 0].
    n = plant.num_velocities()
    K = np.block([[M, J.T], [J, np.zeros((5, 5))]])
    _, v_idx = _indices(plant)
    modes = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [1, 0, -1, 0], [0, 1, 0, -1]]).T / math.sqrt(2)
    tsc = TaskSpaceController(plant, TaskSpaceConfig(inertia_model="mirror_modes",
                                                     pinned_modes=[1.0, 1.0, 1.0, 1.0]))
    for mode, constrained in ((ControlMode.STANCE, True), (ControlMode.FLIGHT, False)):
        model = tsc.CalcJointModel(x, mode)
        for k in range(4):
            rhs = np.zeros(n + 5)
            rhs[v_idx] = modes[:, k]
            if constrained:
                vdot = np.linalg.solve(K, rhs)[:n]
            else:
                vdot = np.linalg.solve(M, rhs[:n])
            mobility = modes[:, k] @ vdot[v_idx]
            assert model.mode_inertia[k] == pytest.approx(1.0 / mobility, rel=1e-8), MODE_NAMES[k]
        # H_c is diagonal in the mode coordinates with these entries.
        np.testing.assert_allclose(modes.T @ model.inertia @ modes, np.diag(model.mode_inertia),
                                   atol=1e-12)
        np.testing.assert_allclose(model.inertia @ model.inertia_inverse, np.eye(4), atol=1e-9)
    # The literal joint diagonal: each joint at its common-mode inertia.
    diag = TaskSpaceController(plant, TaskSpaceConfig(inertia_model="joint_diagonal"))
    m = diag.CalcJointModel(x, ControlMode.STANCE)
    np.testing.assert_allclose(np.diag(m.inertia), np.tile(m.mode_inertia[:2], 2))
    assert np.count_nonzero(m.inertia - np.diag(np.diag(m.inertia))) == 0


# ---------------------------------------------------------------------------
# The QP.


def _independent_solve(qp: TaskSpaceQp) -> np.ndarray:
    """min 1/2 |A tau - c|_Q^2 + eps/2 |tau|^2 s.t. |tau| <= limit, by scipy."""
    w = np.sqrt(qp.weights)[:, None]
    A = np.vstack([w * qp.A, math.sqrt(qp.regularization) * np.eye(4)])
    b = np.concatenate([w[:, 0] * qp.c, np.zeros(4)])
    return lsq_linear(A, b, bounds=(-qp.limit, qp.limit), tol=1e-14, lsmr_tol="auto",
                      max_iter=1000, method="bvls").x


def _fixed_context(plant, tsc, x, *, L_offset=0.0, Ldot=None, reference=None, D=None):
    ctx = tsc.CreateDefaultContext()
    tsc.get_plant_state_input_port().FixValue(ctx, x)
    proj = StateProjection(plant)
    pctx = proj.CreateDefaultContext()
    proj.get_plant_state_input_port().FixValue(pctx, x)
    wslip = proj.get_wslip_state_output_port().Eval(pctx).copy()
    wslip[2] += L_offset
    if Ldot is not None:
        wslip[6] = Ldot
    tsc.get_wslip_state_input_port().FixValue(ctx, wslip)
    reference = reference or constant_reference(leg_length=0.70)
    tsc.get_reference_input_port().FixValue(ctx, reference)
    if D is not None:
        tsc.get_upper_body_disturbance_input_port().FixValue(ctx, D)
    return ctx


def test_qp_interior_solution_tracks_the_task_command(plant):
    tsc = TaskSpaceController(plant)
    x = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
    D = np.array([1.0, -2.0, 0.5, 3.0])
    ctx = _fixed_context(plant, tsc, x, D=D)
    qp = tsc.CalcQp(ctx)
    tau, flag, ok = tsc.SolveQp(qp)
    assert ok and flag == 1
    np.testing.assert_allclose(tau, _independent_solve(qp), atol=1e-7)
    assert np.all(np.abs(tau) < qp.limit)  # interior
    # The model constraint H qdd + G - H D' = tau (D' = D's compensated,
    # common-mode part) and the task command are met.
    model, kin = qp.model, qp.kinematics
    modes = np.array([[1, 0, 1, 0], [0, 1, 0, 1]]).T / math.sqrt(2)
    D_common = modes @ modes.T @ D
    np.testing.assert_allclose(qp.disturbance, D_common, atol=1e-12)
    qdd = np.linalg.solve(model.inertia, tau - model.gravity) + D_common
    # (up to the 1e-6 torque regularization)
    np.testing.assert_allclose(kin.jacobian @ qdd + kin.bias, qp.task_accel, rtol=1e-5, atol=1e-6)
    # Eq. (stancecontrolPD) at rest: rdd = K_P (p* - p), p* = (0.70, 0, 0, 0).
    cfg = tsc.config()
    err = np.array([0.70 - kin.value[0], -kin.value[1], -kin.value[2], -kin.value[3]])
    np.testing.assert_allclose(qp.task_accel, np.array(cfg.kp) * err, atol=1e-9)


def test_qp_with_active_torque_bounds_matches_scipy(plant):
    tsc = TaskSpaceController(plant)
    x = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
    # The leg measured 0.25 m too long and extending fast: a huge command.
    ctx = _fixed_context(plant, tsc, x, L_offset=0.25, Ldot=3.0)
    qp = tsc.CalcQp(ctx)
    tau, flag, ok = tsc.SolveQp(qp)
    assert ok
    assert np.any(np.isclose(np.abs(tau), 60.0, atol=1e-9))  # a bound is active
    unconstrained = np.linalg.lstsq(qp.A, qp.c, rcond=None)[0]
    assert np.max(np.abs(unconstrained)) > 60.0
    np.testing.assert_allclose(tau, _independent_solve(qp), atol=1e-6)
    # Random QPs through the same workspace, many with active bounds.
    rng = np.random.default_rng(11)
    active = 0
    for _ in range(50):
        A = rng.normal(size=(4, 4)) * rng.uniform(0.1, 50.0)
        c = rng.normal(size=4) * rng.uniform(1.0, 3000.0)
        synthetic = TaskSpaceQp(A=A, c=c, weights=rng.uniform(0.1, 10.0, 4),
                                regularization=1e-6, limit=60.0, task_accel=c,
                                kinematics=qp.kinematics, model=qp.model,
                                disturbance=np.zeros(4))
        tau, _, ok = tsc.SolveQp(synthetic)
        assert ok
        ref = _independent_solve(synthetic)
        scale = 1.0 + np.abs(ref).max()
        np.testing.assert_allclose(tau, ref, atol=1e-6 * scale)
        active += np.any(np.isclose(np.abs(ref), 60.0))
    assert active >= 10


def test_box_qp_closed_forms_and_failure():
    """The active-set solve against closed forms: a diagonal H (each entry
    clip(-f_i / h_i)), an optimum exactly on a bound (zero multiplier), and an
    indefinite H, refused (QP_NO_SOLUTION: a KKT point need not be its minimum)."""
    from wslip_drake.control.task_space import QP_NO_SOLUTION, QP_OK
    from wslip_drake.control.task_space.box_qp import box_qp_kernel

    tau = np.empty(4)
    h, f = np.array([2.0, 0.5, 4.0, 1.0]), np.array([-300.0, 10.0, 1.0, 90.0])
    assert box_qp_kernel(np.diag(h), f, 60.0, tau) == QP_OK
    np.testing.assert_array_equal(tau, np.clip(-f / h, -60.0, 60.0))
    f_edge = np.array([-120.0, 0.0, 0.0, 0.0])  # unconstrained optimum tau_0 = 60 exactly
    assert box_qp_kernel(np.diag(h), f_edge, 60.0, tau) == QP_OK
    np.testing.assert_allclose(tau, [60.0, 0.0, 0.0, 0.0], atol=1e-12)
    H = np.diag([1.0, 1.0, 1.0, -1.0])
    assert box_qp_kernel(H, np.zeros(4), 60.0, tau) == QP_NO_SOLUTION


def test_joint_model_linear_solve_against_numpy_and_on_a_singular_matrix():
    """The kernel's LU solve against numpy's (a KKT-shaped matrix, zero
    lower-right block); a singular matrix gives NaN (the callers' finite
    checks then fall back) rather than raising in the 500 Hz loop."""
    from wslip_drake.linalg import lu_solve_in_place

    rng = np.random.default_rng(3)
    M = rng.normal(size=(12, 12))
    J = rng.normal(size=(5, 12))
    kkt = np.block([[M @ M.T + np.eye(12), J.T], [J, np.zeros((5, 5))]])
    rhs = rng.normal(size=(17, 4))
    X = rhs.copy(order="F")
    lu_solve_in_place(kkt.copy(order="F"), X)
    np.testing.assert_allclose(X, np.linalg.solve(kkt, rhs), rtol=1e-10, atol=1e-12)
    singular = np.diag([1.0, 0.0, 2.0])
    X = np.ones((3, 2))
    lu_solve_in_place(singular, X)
    assert np.all(np.isnan(X))


def test_a_failed_solve_in_a_tick_falls_back_and_is_counted(plant, monkeypatch):
    """The tick's failure path (the solve made to fail): the torques are the
    unconstrained solution of the same cost clipped to the bounds, the flag
    is kept and the failure counter grows."""
    from wslip_drake.control import task_space
    from wslip_drake.control.task_space import controller

    tsc = TaskSpaceController(plant)
    x = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
    ctx = _fixed_context(plant, tsc, x, L_offset=0.25, Ldot=3.0)  # a saturating command
    qp = tsc.CalcQp(ctx)
    Q = np.diag(qp.weights)
    H = qp.A.T @ Q @ qp.A + qp.regularization * np.eye(4)
    expected = np.clip(np.linalg.solve(H, qp.A.T @ Q @ qp.c), -qp.limit, qp.limit)
    assert np.any(np.abs(expected) == qp.limit)  # (the clipping matters here)
    monkeypatch.setattr(controller, "joint_torque_kernel",
                        lambda *args: task_space.QP_NO_SOLUTION)
    sim = Simulator(tsc, ctx)
    sim.AdvanceTo(0.003)  # the initialization update and the ticks at 0 and 2 ms
    np.testing.assert_allclose(tsc.get_joint_torque_output_port().Eval(ctx), expected,
                               rtol=1e-9, atol=1e-9)
    flag, failures = tsc.get_qp_status_output_port().Eval(ctx)
    assert flag == task_space.QP_NO_SOLUTION and failures == 3
    model = qp.model
    np.testing.assert_allclose(tsc.get_observer_model_rate_output_port().Eval(ctx),
                               np.linalg.solve(model.inertia, expected - model.gravity),
                               rtol=1e-9, atol=1e-9)


def test_outputs_with_fixed_inputs_respect_bounds_and_report_failures(plant):
    tsc = TaskSpaceController(plant)
    x = _random_state(plant, np.random.default_rng(5), speed=3.0)
    nq = plant.num_positions()
    _, v_idx = _indices(plant)
    for L_offset in (-0.3, 0.0, 0.3):
        ctx = _fixed_context(plant, tsc, x, L_offset=L_offset, Ldot=-5.0 * np.sign(L_offset))
        tsc.get_stance_wheel_torque_input_port().FixValue(ctx, [1.5, -2.5])
        sim = Simulator(tsc, ctx)
        sim.AdvanceTo(0.01)
        tau = tsc.get_joint_torque_output_port().Eval(ctx)
        assert np.all(np.abs(tau) <= 60.0 + 1e-9)
        np.testing.assert_array_equal(tsc.get_qp_status_output_port().Eval(ctx), [1.0, 0.0])
        np.testing.assert_array_equal(tsc.get_observer_measured_output_port().Eval(ctx),
                                      x[nq + v_idx])
        model = tsc.CalcJointModel(x)
        np.testing.assert_allclose(tsc.get_observer_model_rate_output_port().Eval(ctx),
                                   np.linalg.solve(model.inertia, tau - model.gravity))
        # Stance: the stance wheel torques pass through.
        np.testing.assert_array_equal(tsc.get_wheel_torque_output_port().Eval(ctx), [1.5, -2.5])
        assert tsc.get_flight_mode_output_port().Eval(ctx)[0] == 0.0
    # A non-finite measurement is replaced by the last finite one (none yet:
    # the standing leg length), so the QP solves and the torques stay finite.
    ctx = _fixed_context(plant, tsc, x, L_offset=math.nan)
    sim = Simulator(tsc, ctx)
    sim.AdvanceTo(0.005)  # the initialization event plus the ticks at 0, 2, 4 ms
    np.testing.assert_array_equal(tsc.get_qp_status_output_port().Eval(ctx), [1.0, 0.0])
    tau = tsc.get_joint_torque_output_port().Eval(ctx)
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= 60.0 + 1e-9)
    # Non-finite QP data (CalcQp takes the inputs as they are) is still flagged.
    _, flag, ok = tsc.SolveQp(tsc.CalcQp(ctx))
    assert flag == QP_NOT_FINITE and not ok


def test_flight_mode_with_fixed_inputs(plant):
    tsc = TaskSpaceController(plant)
    x = _random_state(plant, np.random.default_rng(9), speed=1.0)
    nq = plant.num_positions()
    reference = constant_reference(leg_length=0.65, mode=ControlMode.FLIGHT)
    ctx = _fixed_context(plant, tsc, x, reference=reference, D=np.array([3.0, 2.0, 1.0, 0.0]))
    tsc.get_stance_wheel_torque_input_port().FixValue(ctx, [5.0, 5.0])
    Simulator(tsc, ctx).Initialize()
    qp = tsc.CalcQp(ctx)
    np.testing.assert_array_equal(qp.disturbance, 0.0)  # no D_c in flight
    # The flight model: at zero torque the joints accelerate as the free plant's do.
    fctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(fctx, x)
    h = plant.CalcBiasTerm(fctx) - plant.CalcGravityGeneralizedForces(fctx)
    free = np.linalg.solve(plant.CalcMassMatrix(fctx), -h)[_indices(plant)[1]]
    np.testing.assert_allclose(-qp.model.inertia_inverse @ qp.model.gravity, free, atol=1e-8)
    # Independent: omega* = (the axles' mean velocity . heading) / r, from
    # the plant's wheel frames, is the wheel's spin about its axle in world =
    # shank spin + joint rate: the wheel meets the ground without slip.
    pctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(pctx, x)
    yaw = RollPitchYaw(Quaternion(x[:4])).yaw_angle()
    v_axles = np.mean([plant.EvalBodySpatialVelocityInWorld(
        pctx, plant.GetBodyByName(name)).translational() for name in WHEEL_BODIES], axis=0)
    omega = (v_axles[0] * math.cos(yaw) + v_axles[1] * math.sin(yaw)) / WHEEL_RADIUS
    c_dot = plant.CalcCenterOfMassTranslationalVelocityInWorld(pctx)
    assert abs(v_axles[:2] - c_dot[:2]).max() > 0.05  # (the CoM's would differ)
    command = tsc.get_wheel_speed_command_output_port().Eval(ctx)
    rates = []
    for i, name in enumerate(WHEEL_BODIES):
        wheel = plant.GetBodyByName(name)
        joint = plant.GetJointByName(name)
        axis = plant.EvalBodyPoseInWorld(pctx, wheel).rotation().matrix()[:, 1]
        w_wheel = plant.EvalBodySpatialVelocityInWorld(pctx, wheel).rotational() @ axis
        rate = x[nq + joint.velocity_start()]
        # With the joint at the commanded rate the wheel spins at omega*.
        assert w_wheel - rate + command[i] == pytest.approx(omega, abs=1e-9)
        rates.append(rate)
    wheel_tau = tsc.get_wheel_torque_output_port().Eval(ctx)
    k = tsc.config().wheel_speed_gain
    np.testing.assert_allclose(wheel_tau, np.clip(k * (command - rates), -10, 10))
    assert tsc.get_flight_mode_output_port().Eval(ctx)[0] == 1.0


def test_actuation_mux_order(plant):
    mux = ActuationMux()
    ctx = mux.CreateDefaultContext()
    mux.get_joint_torque_input_port().FixValue(ctx, [1.0, 2.0, 3.0, 4.0])
    mux.get_wheel_torque_input_port().FixValue(ctx, [5.0, 6.0])
    u = mux.get_actuation_output_port().Eval(ctx)
    # The plant's own actuator order.
    names = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices()]
    assert tuple(names) == ACTUATOR_NAMES
    value = {"left_hip": 1, "left_knee": 2, "right_hip": 3, "right_knee": 4,
             "left_wheel": 5, "right_wheel": 6}
    np.testing.assert_array_equal(u, [value[n] for n in names])


# ---------------------------------------------------------------------------
# Closed loop in the 3-D station; the demo controller's LQR drives the wheels.


class _Loop:
    def __init__(self, reference, *, observer_gains=None, torso_mass_scale=1.0,
                 joint_offsets=None, base_lift=0.0, base_speed=0.0, config=None):
        builder = DiagramBuilder()
        station = builder.AddSystem(make_nezha_station())
        plant = station.GetSubsystemByName("plant")
        self.plant = plant
        proj = builder.AddSystem(StateProjection(plant))
        builder.Connect(station.GetOutputPort("state"), proj.get_plant_state_input_port())
        demo = builder.AddSystem(DemoBalanceController(
            plant, joint_targets=STANDING_JOINT_ANGLES, leg_length=0.73))
        builder.Connect(station.GetOutputPort("state"), demo.get_plant_state_input_port())
        builder.Connect(proj.get_twip_state_output_port(), demo.get_twip_state_input_port())
        builder.Connect(builder.AddSystem(ConstantVectorSource([0.0, 0.0])).get_output_port(),
                        demo.get_command_input_port())
        select = np.zeros((2, 6))
        select[0, ACTUATOR_NAMES.index("left_wheel")] = 1.0
        select[1, ACTUATOR_NAMES.index("right_wheel")] = 1.0
        wheels = builder.AddSystem(MatrixGain(select))
        builder.Connect(demo.get_actuation_output_port(), wheels.get_input_port())
        tsc = builder.AddSystem(TaskSpaceController(plant, config))
        self.tsc = tsc
        builder.Connect(station.GetOutputPort("state"), tsc.get_plant_state_input_port())
        builder.Connect(proj.get_wslip_state_output_port(), tsc.get_wslip_state_input_port())
        builder.Connect(
            builder.AddSystem(ConstantValueSource(AbstractValue.Make(reference))).get_output_port(),
            tsc.get_reference_input_port())
        builder.Connect(wheels.get_output_port(), tsc.get_stance_wheel_torque_input_port())
        mux = builder.AddSystem(ActuationMux())
        builder.Connect(tsc.get_joint_torque_output_port(), mux.get_joint_torque_input_port())
        builder.Connect(tsc.get_wheel_torque_output_port(), mux.get_wheel_torque_input_port())
        builder.Connect(mux.get_actuation_output_port(), station.GetInputPort("actuation"))
        if observer_gains is not None:
            obs = builder.AddSystem(SuperTwistingObserver(4, observer_gains))
            builder.Connect(tsc.get_observer_measured_output_port(),
                            obs.get_measured_input_port())
            builder.Connect(tsc.get_observer_model_rate_output_port(),
                            obs.get_model_rate_input_port())
            builder.Connect(tsc.get_flight_mode_output_port(), obs.get_freeze_input_port())
            builder.Connect(obs.get_disturbance_output_port(),
                            tsc.get_upper_body_disturbance_input_port())
        self.wslip_log = builder.AddSystem(VectorLogSink(8, 0.002))
        builder.Connect(proj.get_wslip_state_output_port(), self.wslip_log.get_input_port())
        self.state_log = builder.AddSystem(VectorLogSink(plant.num_multibody_states(), 0.002))
        builder.Connect(station.GetOutputPort("state"), self.state_log.get_input_port())
        self.torque_log = builder.AddSystem(VectorLogSink(4, 0.002))
        builder.Connect(tsc.get_joint_torque_output_port(), self.torque_log.get_input_port())
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        pctx = plant.GetMyMutableContextFromRoot(self.context)
        if torso_mass_scale != 1.0:
            torso = plant.GetBodyByName("torso")
            torso.SetMass(pctx, torso.default_mass() * torso_mass_scale)
        q = plant.GetPositions(pctx)
        q_idx, _ = _indices(plant)
        if joint_offsets is not None:
            q[q_idx] += joint_offsets
        q[6] += base_lift
        plant.SetPositions(pctx, q)
        v = plant.GetVelocities(pctx)
        v[3] = base_speed
        plant.SetVelocities(pctx, v)
        self.simulator = Simulator(self.diagram, self.context)

    def run(self, t_end):
        self.simulator.AdvanceTo(t_end)
        ctx = self.context
        wl = self.wslip_log.FindLog(ctx)
        sl = self.state_log.FindLog(ctx)
        self.t = wl.sample_times()
        self.wslip = wl.data()
        self.state = sl.data()
        self.torque = self.torque_log.FindLog(ctx).data()
        self.rpy = np.array([RollPitchYaw(Quaternion(q / np.linalg.norm(q))).vector()
                             for q in self.state[:4].T])
        return self

    def status(self):
        return self.tsc.get_qp_status_output_port().Eval(
            self.tsc.GetMyContextFromRoot(self.context))


def _leg_length_error(loop, reference):
    return loop.wslip[2] - np.array([reference.sample(t).leg_length for t in loop.t])


@pytest.mark.parametrize("inertia_model", INERTIA_MODELS)
def test_closed_loop_tracks_constant_leg_length(inertia_model):
    reference = constant_reference(leg_length=0.70)  # standing L is 0.7276 m
    loop = _Loop(reference, config=TaskSpaceConfig(inertia_model=inertia_model)).run(3.0)
    e = _leg_length_error(loop, reference)
    late = loop.t >= 1.0
    rms = float(np.sqrt(np.mean(e[late] ** 2)))
    print(f"constant L ({inertia_model}): RMS error {rms * 1e3:.3f} mm")
    assert rms < 0.01
    assert abs(e[-1]) < 1e-3
    assert np.max(np.abs(loop.rpy[loop.t >= 0.5, 1])) < 0.02  # torso pitch [rad]
    assert np.max(np.abs(loop.torque)) <= 60.0
    np.testing.assert_array_equal(loop.status(), [1.0, 0.0])


@pytest.mark.parametrize("observer", [False, True])
def test_closed_loop_tracks_leg_length_sine(observer):
    ts = np.arange(0.0, 5.0, 0.005)
    ramp = np.minimum(ts, 1.0)  # amplitude ramps in over the first second
    reference = reference_from_samples(
        ts, leg_length=0.73 + 0.1 * ramp * np.sin(2 * math.pi * ts))
    gains = SuperTwistingGains(k1=10.0, k2=100.0) if observer else None
    loop = _Loop(reference, observer_gains=gains).run(4.0)
    e = _leg_length_error(loop, reference)
    late = loop.t >= 1.0
    rms = float(np.sqrt(np.mean(e[late] ** 2)))
    span = np.ptp(loop.wslip[2][late])
    print(f"0.1 m 1 Hz sine (observer {observer}): RMS error {rms * 1e3:.3f} mm, "
          f"L span {span:.3f} m")
    assert rms < 0.01
    assert span > 0.19  # the robot really moved 2 x 0.1 m
    assert np.max(np.abs(loop.rpy[loop.t >= 0.5, 1])) < 0.05
    np.testing.assert_array_equal(loop.status(), [1.0, 0.0])


def test_closed_loop_recovers_from_asymmetric_legs():
    # Left leg swung forward and bent more, the right the opposite way.
    loop = _Loop(constant_reference(leg_length=0.70),
                 joint_offsets=np.array([0.05, 0.05, -0.05, -0.05])).run(1.5)
    q_idx, _ = _indices(loop.plant)
    q = loop.state[q_idx]
    late = loop.t >= 1.0
    assert np.max(np.abs(q[0, late] - q[2, late])) < 1e-3
    assert np.max(np.abs(q[1, late] - q[3, late])) < 1e-3
    assert np.max(np.abs(loop.rpy[late, 0])) < 1e-3  # roll
    assert np.max(np.abs(_leg_length_error(loop, constant_reference(leg_length=0.70))[late])) \
        < 2e-3


def test_upper_body_observer_cuts_heavy_torso_error():
    reference = constant_reference(leg_length=0.70)
    errors = {}
    for name, gains in (("off", None), ("on", SuperTwistingGains(k1=10.0, k2=100.0))):
        loop = _Loop(reference, observer_gains=gains, torso_mass_scale=1.2).run(3.0)
        # The plant's torso really is heavier; the controller's model is not.
        pctx = loop.plant.GetMyContextFromRoot(loop.context)
        assert loop.plant.GetBodyByName("torso").get_mass(pctx) == pytest.approx(7.9 * 1.2)
        late = loop.t >= 2.0
        errors[name] = abs(float(np.mean(_leg_length_error(loop, reference)[late])))
        assert np.max(np.abs(loop.rpy[loop.t >= 0.5, 1])) < 0.02
        np.testing.assert_array_equal(loop.status(), [1.0, 0.0])
    print(f"heavy torso steady L error: off {errors['off'] * 1e3:.3f} mm, "
          f"on {errors['on'] * 1e3:.4f} mm")
    assert errors["off"] > 5e-4  # the model error is visible without the observer
    assert errors["on"] * 3.0 <= errors["off"]


def test_flight_mode_tracks_leg_length_and_spins_wheels_up():
    # Dropped from 1 m higher with 1 m/s forward: about 0.45 s of flight.
    ts = np.linspace(0.0, 0.4, 41)
    plan = 0.7276 - 0.1 * np.sin(math.pi * ts / 0.4)  # retract, then extend
    reference = reference_from_samples(ts, leg_length=plan, mode=ControlMode.FLIGHT)
    loop = _Loop(reference, base_lift=1.0, base_speed=1.0).run(0.4)
    assert np.min(loop.wslip[1]) > 0.1  # still in the air (axle height)
    e = _leg_length_error(loop, reference)
    rms = float(np.sqrt(np.mean(e[loop.t >= 0.05] ** 2)))
    print(f"flight: L RMS error {rms * 1e3:.3f} mm")
    assert rms < 5e-3
    assert np.ptp(loop.wslip[2]) > 0.09
    # The wheels' world spin meets the ground speed: the axle's forward
    # speed / r (independent: the plant's wheel velocities).
    pctx = loop.plant.GetMyContextFromRoot(loop.context)
    for name in WHEEL_BODIES:
        wheel = loop.plant.GetBodyByName(name)
        axis = loop.plant.EvalBodyPoseInWorld(pctx, wheel).rotation().matrix()[:, 1]
        V = loop.plant.EvalBodySpatialVelocityInWorld(pctx, wheel)
        assert V.rotational() @ axis == pytest.approx(
            V.translational()[0] / WHEEL_RADIUS, rel=0.05)
    np.testing.assert_array_equal(loop.status(), [1.0, 0.0])


def test_observer_model_rate_uses_the_applied_torques_when_given(plant):
    """With ``applied_actuation`` connected the model rate is
    H_c^-1 (tau_applied - G_c) (by hand from the QP's model); the joint
    torques are the command's, unchanged."""
    from wslip_drake.station import ACTUATOR_NAMES, LEG_JOINT_NAMES

    tsc = TaskSpaceController(plant)
    x = _random_state(plant, np.random.default_rng(21), speed=1.0)
    ctx = _fixed_context(plant, tsc, x)
    Simulator(tsc, ctx).Initialize()
    tau_cmd = tsc.get_joint_torque_output_port().Eval(ctx).copy()
    applied = np.arange(1.0, 7.0)
    tsc.get_applied_actuation_input_port().FixValue(ctx, applied)
    Simulator(tsc, ctx).Initialize()
    np.testing.assert_allclose(tsc.get_joint_torque_output_port().Eval(ctx), tau_cmd)
    model = tsc.CalcQp(ctx).model
    tau_applied = applied[[ACTUATOR_NAMES.index(n) for n in LEG_JOINT_NAMES]]
    np.testing.assert_allclose(tsc.get_observer_model_rate_output_port().Eval(ctx),
                               np.linalg.solve(model.inertia, tau_applied - model.gravity),
                               rtol=1e-9, atol=1e-9)
