"""StateProjection against independent references.

References: a separate MultibodyPlant (Drake's composite CalcSpatialInertia for
the m_b CoM, RollPitchYaw for the heading), central finite differences in time
for every rate, and closed-form planar kinematics of the leg.
"""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant

from wslip_drake.projection import ComState, StateProjection, TwipState, WslipState
from wslip_drake.station import (
    M_B_BODIES,
    STANDING_HIP_ANGLE,
    STANDING_KNEE_ANGLE,
    StationConfig,
    make_nezha_station,
    standing_positions,
)
from wslip_drake.terrain import TerrainConfig

R, L1, L2 = 0.08, 0.44, 0.44
WHEELS = ("left_wheel", "right_wheel")


@pytest.fixture(scope="module")
def station_plant():
    return make_nezha_station().GetSubsystemByName("plant")


@pytest.fixture(scope="module")
def projection(station_plant):
    return StateProjection(station_plant)


@pytest.fixture(scope="module")
def ref():
    """A separate plant for the reference computations."""
    from wslip_drake.station import add_nezha

    plant = MultibodyPlant(0.0)
    add_nezha(plant)
    plant.Finalize()
    return plant


def make_q(plant, *, hip, knee, rpy=(0.0, 0.0, 0.0), p=(0.0, 0.0, 0.79), wheels=(0.0, 0.0)):
    context = plant.CreateDefaultContext()
    plant.SetFreeBodyPose(context, plant.GetBodyByName("torso"),
                          RigidTransform(RollPitchYaw(*rpy), p))
    for side, w in zip(("left", "right"), wheels, strict=True):
        plant.GetJointByName(f"{side}_hip").set_angle(context, hip)
        plant.GetJointByName(f"{side}_knee").set_angle(context, knee)
        plant.GetJointByName(f"{side}_wheel").set_angle(context, w)
    return plant.GetPositions(context)


def evaluate(projection, q, v):
    context = projection.CreateDefaultContext()
    projection.get_plant_state_input_port().FixValue(context, np.concatenate([q, v]))
    return {port: projection.GetOutputPort(port).Eval(context) for port in (
        "wslip_state", "twip_state", "com_state", "leg_lengths", "leg_length_rates",
        "heading", "wheel_heights", "wheel_rates", "wheel_slip")}


def reference_values(plant, q):
    """(x, z, L, theta, heading, p_W, com) from a separate plant at q."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    psi = RollPitchYaw(plant.EvalBodyPoseInWorld(
        context, plant.GetBodyByName("torso")).rotation()).yaw_angle()
    idx = [plant.GetBodyByName(n).index() for n in M_B_BODIES]
    c = plant.CalcSpatialInertia(context, plant.world_frame(), idx).get_com()
    all_idx = [i for i in plant.GetBodyIndices(plant.GetModelInstanceByName("nezha"))]
    com = plant.CalcSpatialInertia(context, plant.world_frame(), all_idx).get_com()
    axles = [plant.CalcPointsPositions(context, plant.GetFrameByName(n), np.zeros(3),
                                       plant.world_frame()).ravel() for n in WHEELS]
    p_W = 0.5 * (axles[0] + axles[1])
    a = axles[0] - axles[1]  # left minus right axle
    axle_yaw = math.atan2(-a[0], a[1])  # yaw of the normal to the axle line
    leg = RotationMatrix.MakeZRotation(psi).inverse() @ (c - p_W)
    h = np.array([math.cos(psi), math.sin(psi), 0.0])
    return dict(x=p_W @ h, z=p_W[2], L=np.linalg.norm(leg), theta=math.atan2(leg[0], leg[2]),
                psi=psi, p_W=p_W, com=com, axle_yaw=axle_yaw)


def advance(plant, q, v, dt):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    q1 = q + dt * plant.MapVelocityToQDot(context, v)
    q1[:4] /= np.linalg.norm(q1[:4])
    return q1


def random_state(plant, rng):
    q = make_q(plant, hip=rng.uniform(-1.0, 0.3), knee=rng.uniform(0.3, 1.8),
               rpy=(rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3), rng.uniform(-3, 3)),
               p=rng.uniform([-2, -2, 0.6], [2, 2, 1.0]),
               wheels=rng.uniform(-3, 3, 2))
    # The two legs differ a little, too.
    q[10] += rng.uniform(-0.1, 0.1)
    q[11] += rng.uniform(-0.1, 0.1)
    v = rng.uniform(-1.0, 1.0, plant.num_velocities())
    return q, v


@pytest.mark.parametrize("seed", range(5))
def test_matches_reference_and_finite_differences(projection, ref, seed):
    rng = np.random.default_rng(seed)
    q, v = random_state(ref, rng)
    out = evaluate(projection, q, v)
    w = WslipState(out["wslip_state"])
    r0 = reference_values(ref, q)
    assert w.x == pytest.approx(r0["x"], abs=1e-9)
    assert w.z == pytest.approx(r0["z"], abs=1e-9)
    assert w.L == pytest.approx(r0["L"], abs=1e-9)
    assert w.theta == pytest.approx(r0["theta"], abs=1e-9)
    assert out["heading"][0] == pytest.approx(r0["psi"], abs=1e-9)
    com = ComState(out["com_state"])
    np.testing.assert_allclose([com.x, com.y, com.z], r0["com"], atol=1e-9)

    # Rates: central differences along q(t) with qdot = N(q) v.
    dt = 1e-6
    rp, rm = (reference_values(ref, advance(ref, q, s * v, dt)) for s in (1.0, -1.0))

    def rate(key):
        return (rp[key] - rm[key]) / (2 * dt)

    h = np.array([math.cos(r0["psi"]), math.sin(r0["psi"]), 0.0])
    assert w.Ldot == pytest.approx(rate("L"), abs=1e-5)
    assert w.thetadot == pytest.approx(rate("theta"), abs=1e-5)
    assert w.xdot == pytest.approx(rate("p_W") @ h, abs=1e-5)  # forward speed
    assert w.zdot == pytest.approx(rate("z"), abs=1e-5)
    np.testing.assert_allclose([com.xdot, com.ydot, com.zdot], rate("com"), atol=1e-5)

    twip = TwipState(out["twip_state"])
    assert (twip.tilt, twip.tilt_rate, twip.forward_speed) == (w.theta, w.thetadot, w.xdot)
    # Yaw rate of the axle line (differs from the torso's: the legs differ).
    assert twip.yaw_rate == pytest.approx(rate("axle_yaw"), abs=1e-5)

    # Leg lengths: planar two-link closed form, independent of the hip angle.
    for i, (k, kdot) in enumerate([(q[8], v[7]), (q[11], v[10])]):
        d = math.sqrt(L1**2 + L2**2 + 2 * L1 * L2 * math.cos(k))
        assert out["leg_lengths"][i] == pytest.approx(d, abs=1e-9)
        assert out["leg_length_rates"][i] == pytest.approx(
            -L1 * L2 * math.sin(k) * kdot / d, abs=1e-9)
    np.testing.assert_allclose(out["wheel_rates"], [v[8], v[11]])


def test_standing_state_closed_form(projection, station_plant):
    q = standing_positions(station_plant, StationConfig())
    out = evaluate(projection, q, np.zeros(12))
    w = WslipState(out["wslip_state"])
    # Planar closed form from the README's masses and lengths.
    qh, qk = STANDING_HIP_ANGLE, STANDING_KNEE_ANGLE

    def down(a):
        return np.array([-math.sin(a), -math.cos(a)])

    axle = L1 * down(qh) + L2 * down(qh + qk)
    c = (7.9 * np.array([0.0, 0.05]) + 2 * 0.8 * 0.18 * down(qh)) / 9.5
    assert w.L == pytest.approx(np.linalg.norm(c - axle), abs=1e-6)
    assert w.L == pytest.approx(0.7276, abs=1e-3)
    assert w.theta == pytest.approx(0.0, abs=1e-6)
    assert w.z == pytest.approx(R, abs=1e-9)
    assert w.x == pytest.approx(axle[0], abs=1e-6)
    np.testing.assert_allclose(out["leg_lengths"], np.hypot(*axle), atol=1e-9)
    np.testing.assert_allclose(out["wheel_heights"], [R, R], atol=1e-9)
    assert np.all(out["twip_state"][1:] == 0.0)


@pytest.mark.parametrize("phi", [0.2, -0.15])
def test_theta_sign_straight_legs_pitched(projection, ref, phi):
    # Straight legs: the m_b CoM and both axles lie on the torso's z axis, so
    # pitching the torso by phi gives theta = phi (positive = CoM ahead).
    q = make_q(ref, hip=0.0, knee=0.0, rpy=(0.0, phi, 0.0), p=(0.3, 0.0, 1.2))
    w = WslipState(evaluate(projection, q, np.zeros(12))["wslip_state"])
    assert w.theta == pytest.approx(phi, abs=1e-9)
    z_c = (7.9 * 0.05 - 2 * 0.8 * 0.18) / 9.5  # m_b CoM above the hips
    assert w.L == pytest.approx(L1 + L2 + z_c, abs=1e-9)


def test_pure_yaw(projection, ref):
    q0 = make_q(ref, hip=STANDING_HIP_ANGLE, knee=STANDING_KNEE_ANGLE)
    q90 = make_q(ref, hip=STANDING_HIP_ANGLE, knee=STANDING_KNEE_ANGLE,
                 rpy=(0.0, 0.0, math.pi / 2))
    v = np.zeros(12)
    v[2] = 0.7  # spin about world z through the base origin
    a, b = evaluate(projection, q0, np.zeros(12)), evaluate(projection, q90, v)
    wa, wb = WslipState(a["wslip_state"]), WslipState(b["wslip_state"])
    assert b["heading"][0] == pytest.approx(math.pi / 2)
    assert (wb.L, wb.theta, wb.x, wb.z) == pytest.approx((wa.L, wa.theta, wa.x, wa.z), abs=1e-9)
    twip = TwipState(b["twip_state"])
    assert twip.yaw_rate == pytest.approx(0.7)
    assert (wb.Ldot, wb.thetadot, twip.forward_speed) == pytest.approx((0, 0, 0), abs=1e-9)


def test_pure_translation_along_heading(projection, ref):
    q = make_q(ref, hip=STANDING_HIP_ANGLE, knee=STANDING_KNEE_ANGLE,
               rpy=(0.0, 0.0, math.pi / 2))
    v = np.zeros(12)
    v[3:6] = [0.0, 0.3, 0.2]  # world y is the heading
    out = evaluate(projection, q, v)
    w, twip = WslipState(out["wslip_state"]), TwipState(out["twip_state"])
    assert (w.xdot, twip.forward_speed, w.zdot) == pytest.approx((0.3, 0.3, 0.2))
    assert (w.Ldot, w.thetadot, twip.yaw_rate) == pytest.approx((0, 0, 0), abs=1e-9)


def test_height_above_terrain(station_plant):
    terrain = TerrainConfig(kind="slope", slope_deg=10.0, start_x=0.0)
    config = StationConfig(terrain=terrain, x=1.0)
    projection = StateProjection(station_plant, terrain)
    out = evaluate(projection, standing_positions(station_plant, config), np.zeros(12))
    # A sphere resting on a 10 deg slope: center r / cos(10 deg) above the surface.
    expected = R / math.cos(math.radians(10.0))
    assert WslipState(out["wslip_state"]).z == pytest.approx(expected, abs=1e-9)
    np.testing.assert_allclose(out["wheel_heights"], [expected] * 2, atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_wheel_slip_is_minus_the_contact_points_forward_velocity(projection, ref, seed):
    """wheel_slip against the plant: the velocity of the wheel body's material
    point at the rim's bottom (axle - r z_W), Drake's spatial velocity shifted
    there, along the heading, with the sign flipped; zero for a wheel rolling
    on the ground without slip (the same state with the wheel rates set so)."""
    rng = np.random.default_rng(40 + seed)
    q, v = random_state(ref, rng)
    slip = evaluate(projection, q, v)["wheel_slip"]
    context = ref.CreateDefaultContext()
    ref.SetPositions(context, q)
    ref.SetVelocities(context, v)
    psi = reference_values(ref, q)["psi"]
    h = np.array([math.cos(psi), math.sin(psi), 0.0])
    expected = []
    for name in WHEELS:
        body = ref.GetBodyByName(name)
        p_BoC_W = np.array([0.0, 0.0, -R])  # the rim's bottom from the axle, in world
        V_WC = ref.EvalBodySpatialVelocityInWorld(context, body).Shift(p_BoC_W)
        expected.append(-V_WC.translational() @ h)
    np.testing.assert_allclose(slip, expected, atol=1e-9)
    # Wheel joint rates that roll each wheel without slip read zero (the
    # state has no roll, so the wheel axle is the heading frame's y).
    q = make_q(ref, hip=-0.4, knee=1.0, rpy=(0.0, 0.2, 1.0))
    v_roll = v.copy()
    v_roll[:3] = [0.0, 0.0, 0.0]
    base = evaluate(projection, q, v_roll)["wheel_slip"]
    for k, name in enumerate(WHEELS):
        v_roll[ref.GetJointByName(name).velocity_start()] -= base[k] / R
    np.testing.assert_allclose(evaluate(projection, q, v_roll)["wheel_slip"], 0.0, atol=1e-9)
