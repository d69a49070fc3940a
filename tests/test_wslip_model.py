"""W-SLIP stance equations (model.py) against an independent planar MultibodyPlant.

The plant: a prismatic joint x along world +X carries the axle (point mass
m_w); a revolute joint theta about +Y carries a massless leg frame; a prismatic
joint L along the leg frame's +Z carries the base (point mass m_b). Drake's
rotation by theta about +Y maps +Z to (sin theta, 0, cos theta), so the base sits
at the axle + L (sin theta, cos theta): theta > 0 is "base ahead of the axle",
the model's convention. A LinearSpringDamper (rest length L0, stiffness K)
joins the axle and the base; gravity is -g along Z.

Drake writes M(q) vdot + C(q, v) v = tau_g(q) + tau_app; the paper's C (eom_wslip)
holds the Coriolis terms and, on the left, gravity and the spring:
C_paper = C(q, v) v - tau_g - tau_spring.
"""

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    LinearSpringDamper,
    MultibodyForces,
    PrismaticJoint,
    RevoluteJoint,
    SpatialInertia,
    UnitInertia,
)

from wslip_drake.wslip.model import (
    WslipParams,
    bias,
    input_matrix,
    inputs_from_flat_outputs,
    mass_matrix,
    reduced_accelerations,
    stance_accelerations,
)

P = WslipParams()


def _point_mass(m):
    return SpatialInertia(m, np.zeros(3), UnitInertia(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def mbp():
    plant = MultibodyPlant(0.0)
    axle = plant.AddRigidBody("axle", _point_mass(P.m_w))
    leg = plant.AddRigidBody("leg", _point_mass(0.0))
    base = plant.AddRigidBody("base", _point_mass(P.m_b))
    jx = plant.AddJoint(PrismaticJoint("x", plant.world_frame(), axle.body_frame(),
                                       [1.0, 0.0, 0.0]))
    jth = plant.AddJoint(RevoluteJoint("theta", axle.body_frame(), leg.body_frame(),
                                       [0.0, 1.0, 0.0]))
    jL = plant.AddJoint(PrismaticJoint("L", leg.body_frame(), base.body_frame(),
                                       [0.0, 0.0, 1.0]))
    plant.AddForceElement(LinearSpringDamper(axle, np.zeros(3), base, np.zeros(3),
                                             P.L0, P.K, 0.0))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -P.g])
    plant.Finalize()
    # Index of model coordinate (x, L, theta) in Drake's q and v.
    perm = [jx.position_start(), jL.position_start(), jth.position_start()]
    assert [jx.velocity_start(), jL.velocity_start(), jth.velocity_start()] == perm
    return plant, plant.CreateDefaultContext(), perm, (axle, leg, base)


def _random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = np.array([rng.uniform(-1, 1), rng.uniform(0.3, 1.0), rng.uniform(-1.2, 1.2)])
        qd = rng.uniform(-3, 3, size=3)
        yield q, qd


def _set(plant, ctx, perm, q, qd):
    qq, vv = np.zeros(3), np.zeros(3)
    qq[perm], vv[perm] = q, qd
    plant.SetPositions(ctx, qq)
    plant.SetVelocities(ctx, vv)


def test_mass_matrix_and_bias_match_multibody_plant(mbp):
    plant, ctx, perm, _ = mbp
    for q, qd in _random_states(25):
        _set(plant, ctx, perm, q, qd)
        M = plant.CalcMassMatrix(ctx)[np.ix_(perm, perm)]
        np.testing.assert_allclose(mass_matrix(P, q), M, rtol=0, atol=1e-9)
        cv = plant.CalcBiasTerm(ctx)
        tau_g = plant.CalcGravityGeneralizedForces(ctx)
        forces = MultibodyForces(plant)
        plant.CalcForceElementsContribution(ctx, forces)
        tau_elements = plant.CalcGeneralizedForces(ctx, forces)  # gravity + spring
        tau_spring = tau_elements - tau_g
        C = (cv - tau_g - tau_spring)[perm]
        np.testing.assert_allclose(bias(P, q, qd), C, rtol=0, atol=1e-9)
        # The spring alone is K (L0 - L) on the L coordinate.
        np.testing.assert_allclose(tau_spring[perm], [0, P.K * (P.L0 - q[1]), 0], atol=1e-9)


def test_input_matrix_matches_applied_forces(mbp):
    """B u = generalized force of the physical forces: friction tau_w / r on the axle,
    reaction torque -tau_w (about +Y) on the leg, and the actuator pair +-K dL along it."""
    plant, ctx, perm, (axle, leg, base) = mbp
    rng = np.random.default_rng(1)
    W = plant.world_frame()
    for q, qd in _random_states(10, seed=2):
        _set(plant, ctx, perm, q, qd)
        tau_w, dL = rng.uniform(-10, 10), rng.uniform(-0.4, 0.4)
        e = np.array([np.sin(q[2]), 0.0, np.cos(q[2])])
        forces = MultibodyForces(plant)
        axle.AddInForce(ctx, np.zeros(3), SpatialForce(np.zeros(3),
                        [tau_w / P.wheel_radius, 0, 0]), W, forces)
        leg.AddInForce(ctx, np.zeros(3), SpatialForce([0, -tau_w, 0], np.zeros(3)), W, forces)
        base.AddInForce(ctx, np.zeros(3), SpatialForce(np.zeros(3), P.K * dL * e), W, forces)
        axle.AddInForce(ctx, np.zeros(3), SpatialForce(np.zeros(3), -P.K * dL * e), W, forces)
        tau = plant.CalcGeneralizedForces(ctx, forces)[perm]
        np.testing.assert_allclose(input_matrix(P) @ [tau_w, dL], tau, rtol=0, atol=1e-9)


def test_reduced_model_is_full_model_with_tau_w_eliminated(mbp):
    """Given xdd = u_x and dL = u_L, solve the Drake M, bias for (Ldd, thdd, tau_w)."""
    plant, ctx, perm, _ = mbp
    rng = np.random.default_rng(3)
    B = np.array([[1.0 / P.wheel_radius, 0.0], [0.0, P.K], [-1.0, 0.0]])  # hand-derived
    for q, qd in _random_states(20, seed=4):
        _set(plant, ctx, perm, q, qd)
        M = plant.CalcMassMatrix(ctx)[np.ix_(perm, perm)]
        forces = MultibodyForces(plant)
        plant.CalcForceElementsContribution(ctx, forces)
        C = (plant.CalcBiasTerm(ctx) - plant.CalcGeneralizedForces(ctx, forces))[perm]
        u_x, u_L = rng.uniform(-5, 5), rng.uniform(-0.4, 0.4)
        # Unknowns (Ldd, thdd, tau_w): M[:, 1:] (Ldd, thdd) - B[:, 0] tau_w = rhs.
        A = np.column_stack([M[:, 1], M[:, 2], -B[:, 0]])
        rhs = B[:, 1] * u_L - C - M[:, 0] * u_x
        Ldd, thdd, _ = np.linalg.solve(A, rhs)
        got = reduced_accelerations(P, q[1:], qd[1:], (u_x, u_L))
        np.testing.assert_allclose(got, [Ldd, thdd], rtol=1e-10, atol=1e-9)


def test_flat_map_reproduces_accelerations(mbp):
    plant, ctx, perm, _ = mbp
    rng = np.random.default_rng(5)
    for q, qd in _random_states(20, seed=6):
        Ldd, thdd = rng.uniform(-20, 20), rng.uniform(-20, 20)
        u_x, u_L, tau_w = inputs_from_flat_outputs(P, q[1], qd[1], Ldd, q[2], qd[2], thdd)
        # Through model.py's full model ...
        qdd = stance_accelerations(P, q, qd, [float(tau_w), float(u_L)])
        np.testing.assert_allclose(qdd, [u_x, Ldd, thdd], rtol=1e-10, atol=1e-9)
        # ... and through Drake's: M qdd + C = B u.
        _set(plant, ctx, perm, q, qd)
        M = plant.CalcMassMatrix(ctx)[np.ix_(perm, perm)]
        forces = MultibodyForces(plant)
        plant.CalcForceElementsContribution(ctx, forces)
        C = (plant.CalcBiasTerm(ctx) - plant.CalcGeneralizedForces(ctx, forces))[perm]
        Bu = np.array([tau_w / P.wheel_radius, P.K * u_L, -tau_w], dtype=float)
        np.testing.assert_allclose(M @ [u_x, Ldd, thdd] + C, Bu, rtol=0, atol=1e-8)


def test_flat_map_vectorises():
    L = np.array([0.5, 0.7])
    out = inputs_from_flat_outputs(P, L, [0.1, -0.2], [1.0, 2.0], [0.1, -0.3], [0.5, 0.0],
                                   [-1.0, 3.0])
    for i in range(2):
        one = inputs_from_flat_outputs(P, L[i], [0.1, -0.2][i], [1.0, 2.0][i], [0.1, -0.3][i],
                                       [0.5, 0.0][i], [-1.0, 3.0][i])
        np.testing.assert_allclose([o[i] for o in out], [float(v) for v in one], rtol=1e-14)
