"""Closed-form kinematics of Nezha's legs for the 500 Hz controllers.

Each leg of ``models/nezha.urdf`` is a planar chain in the torso frame T: the
hip turns the thigh about T's y axis, the knee turns the shank about the same
direction, and the wheel spins about it at the shank's end. So every point of
a leg, in T, is a rotation about y of its zero-pose position (the rotations
compose in the x-z plane; y stays), and its velocity and acceleration bias
are the planar cross products with y. :class:`LegKinematics` reads the zero
pose (joint points, bodies' CoMs, masses) from the plant once and then
evaluates, from a plant state, in scalar arithmetic:

- R_WB, the torso's rotation (from the floating base's quaternion);
- in T, the axles (wheel joint origins) and the m_b CoM (torso and thighs,
  ``M_B_BODIES``): positions, Jacobians with respect to the leg joint rates
  (``LEG_JOINT_NAMES`` order; the base drops out in T) and acceleration
  biases (Jdot qdot);
- the gravity generalized forces on the leg joints;
- the whole robot's CoM in T and its velocity in world, and each shank's
  spin rate about its wheel axle.

These are what :class:`~wslip_drake.control.task_space.TaskSpaceController`
asked the plant for in ~20 calls per tick (plus the small numpy algebra
around them); one evaluation here does it in a few hundred float operations,
in :func:`leg_kinematics_kernel` (compiled with numba; see
:mod:`wslip_drake.compiled`), which the projection's and the task-space
controller's own kernels call directly on the flat layout :data:`LEGS`.

The model is exact for this robot (to rounding) and is checked at
construction: the zero-pose extraction is compared with the plant at random
joint angles, and a plant whose legs are not such planar chains (an axis off
T's y, a wheel CoM off its axle) is refused with a ``ValueError``. The tests
compare every output with the plant's own kinematics (``tests/
test_leg_kinematics.py``).
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, void

from wslip_drake.compiled import INDICES, OUT_VECTOR, VECTOR, FlatLayout
from wslip_drake.station import (
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    WHEEL_JOINT_NAMES,
    nezha_instance,
)

#: The thigh and shank bodies of each leg (left, right).
_LEG_BODIES = (("left_thigh", "left_shank", "left_wheel"),
               ("right_thigh", "right_shank", "right_wheel"))
#: Largest mismatch to the plant accepted at construction [m].
_CHECK_TOLERANCE = 1e-9


@dataclass(frozen=True)
class _Leg:
    """One leg's zero-pose geometry in T: points as (x, y, z), masses [kg]."""

    hip: tuple      # hip joint point (on the thigh's axis)
    knee: tuple     # knee joint point at zero angles
    axle: tuple     # wheel joint origin at zero angles
    thigh_com: tuple
    shank_com: tuple
    thigh_mass: float
    shank_mass: float
    wheel_mass: float  # at the axle (its CoM is checked to be there)


@dataclass(frozen=True)
class LegState:
    """Kinematics of both legs at one plant state (see the module doc).

    Every field is an array: a view into the kernel's one flat output
    (:data:`LEGS`).
    """

    # R_WB, the torso's rotation in world (3, 3).
    R_WB: np.ndarray
    # Axle positions in T, rows (left, right) (2, 3) [m].
    axle: np.ndarray
    # Their Jacobians in T with respect to the leg joint rates (2, 3, 4).
    axle_jacobian: np.ndarray
    # Their acceleration biases Jdot qdot_c in T (2, 3) [m/s^2].
    axle_bias: np.ndarray
    # The m_b CoM in T (3), its Jacobian (3, 4) and bias (3).
    m_b_com: np.ndarray
    m_b_jacobian: np.ndarray
    m_b_bias: np.ndarray
    # Gravity generalized forces on the leg joints (4) [N m].
    gravity: np.ndarray
    # The whole robot's CoM in T (3) [m] and its velocity in world (3) [m/s].
    com: np.ndarray
    com_velocity: np.ndarray
    # Each shank's spin rate about its wheel axle in world, (left, right) [rad/s].
    shank_spin: np.ndarray


#: :func:`leg_kinematics_kernel`'s flat output: LegState's fields in order.
LEGS = FlatLayout(("R_WB", (3, 3)), ("axle", (2, 3)), ("axle_jacobian", (2, 3, 4)),
                  ("axle_bias", (2, 3)), ("m_b_com", 3), ("m_b_jacobian", (3, 4)),
                  ("m_b_bias", 3), ("gravity", 4), ("com", 3), ("com_velocity", 3),
                  ("shank_spin", 2))
R_WB, AXLE, AXLE_J, AXLE_B, MB_COM, MB_J, MB_B, GRAVITY, COM, COM_V, SPIN, N_OUT = (
    LEGS.offsets())
#: One leg's zero-pose geometry in T: points (hip, knee, axle, thigh CoM,
#: shank CoM) and masses (thigh, shank, wheel).
LEG = FlatLayout(("hip", 3), ("knee", 3), ("axle", 3), ("thigh_com", 3), ("shank_com", 3),
                 ("thigh_mass", 1), ("shank_mass", 1), ("wheel_mass", 1))
(_HIP, _KNEE, _AXLE0, _THIGH_COM, _SHANK_COM, _M_THIGH, _M_SHANK, _M_WHEEL,
 _LEG_SIZE) = LEG.offsets()
#: The geometry vector: both legs, then the torso's CoM in T and mass, m_b,
#: the total mass and the gravity vector in world.
GEOMETRY = FlatLayout(("left_leg", _LEG_SIZE), ("right_leg", _LEG_SIZE), ("torso_com", 3),
                      ("torso_mass", 1), ("m_b", 1), ("total_mass", 1), ("gravity", 3))
_, _, _TORSO_COM, _TORSO_MASS, _M_B, _TOTAL_MASS, _G, _N_GEOMETRY = GEOMETRY.offsets()


def with_torso_mass(geometry, mass: float) -> np.ndarray:
    """A copy of a :data:`GEOMETRY` vector with the torso's mass ``mass``
    (m_b and the total mass follow; the torso's CoM stays)."""
    out = np.array(geometry, dtype=float)
    change = float(mass) - out[_TORSO_MASS]
    out[_TORSO_MASS] += change
    out[_M_B] += change
    out[_TOTAL_MASS] += change
    return out


@njit(cache=True, inline="always")
def leg_views(legs):
    """Named views of a :data:`LEGS` vector, for the kernels that read it:
    (R_WB, axle, axle_jacobian, axle_bias, m_b_com, m_b_jacobian, m_b_bias,
    gravity, com, com_velocity, shank_spin)."""
    return (legs[R_WB:AXLE].reshape(3, 3), legs[AXLE:AXLE_J].reshape(2, 3),
            legs[AXLE_J:AXLE_B].reshape(2, 3, 4), legs[AXLE_B:MB_COM].reshape(2, 3),
            legs[MB_COM:MB_J], legs[MB_J:MB_B].reshape(3, 4), legs[MB_B:GRAVITY],
            legs[GRAVITY:COM], legs[COM:COM_V], legs[COM_V:SPIN], legs[SPIN:N_OUT])


@njit(cache=True, inline="always")
def heading(R_WB):
    """The torso's heading (yaw) psi of its rotation R_WB [rad], in (-pi, pi]."""
    return math.atan2(R_WB[1, 0], R_WB[0, 0])


@njit(cache=True, inline="always")
def rotation_from_quaternion(w, x, y, z):
    """The rotation matrix of the unit quaternion (w, x, y, z), row by row
    (r00, r01, ..., r22)."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


@njit(void(VECTOR, INDICES, VECTOR, OUT_VECTOR), cache=True)
def leg_kinematics_kernel(x, rows, geometry, out):
    """LegState at the plant state ``x`` into ``out`` (layout :data:`LEGS`).

    rows: the state rows of the base quaternion, of the base's angular
    velocity, of the leg joint angles (4) and of their rates (4);
    geometry: the zero-pose geometry (:data:`GEOMETRY`). Compiled (numba).
    """
    qb = rows[0]
    w, qx, qy, qz = x[qb], x[qb + 1], x[qb + 2], x[qb + 3]
    n = 1.0 / math.sqrt(w * w + qx * qx + qy * qy + qz * qz)  # (normalised, as Drake does)
    w, qx, qy, qz = w * n, qx * n, qy * n, qz * n
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_from_quaternion(w, qx, qy, qz)
    out[0], out[1], out[2], out[3], out[4] = r00, r01, r02, r10, r11
    out[5], out[6], out[7], out[8] = r12, r20, r21, r22
    vrow = rows[1]
    wx, wy, wz = x[vrow], x[vrow + 1], x[vrow + 2]
    vx, vy, vz = x[vrow + 3], x[vrow + 4], x[vrow + 5]
    gxw, gyw, gzw = geometry[_G], geometry[_G + 1], geometry[_G + 2]
    # Gravity in T: R^T g.
    gx = r00 * gxw + r10 * gyw + r20 * gzw
    gz = r02 * gxw + r12 * gyw + r22 * gzw
    # The torso's spin about T's y axis in world (for the shank spins).
    w_y = r01 * wx + r11 * wy + r21 * wz
    for i in range(AXLE_J, AXLE_J + 24):
        out[i] = 0.0
    for i in range(MB_J, MB_J + 12):
        out[i] = 0.0
    mt = geometry[_TORSO_MASS]
    tc = _TORSO_COM
    # m_b sums (torso, thighs): m p, its Jacobian (accumulated in out), its bias.
    mb_x, mb_y, mb_z = mt * geometry[tc], mt * geometry[tc + 1], mt * geometry[tc + 2]
    mbb_x = mbb_z = 0.0
    # Whole-robot sums relative to T, in T: m p and m pdot (x, z).
    sum_x, sum_y, sum_z = mb_x, mb_y, mb_z
    sum_vx = sum_vz = 0.0
    for side in range(2):
        g = _LEG_SIZE * side
        col_h, col_k = 2 * side, 2 * side + 1
        qh, qk = x[rows[2 + col_h]], x[rows[2 + col_k]]
        wh, wk = x[rows[6 + col_h]], x[rows[6 + col_k]]
        ws = wh + wk
        ch, sh = math.cos(qh), math.sin(qh)
        cs, ss = math.cos(qh + qk), math.sin(qh + qk)
        hx, hz = geometry[g + _HIP], geometry[g + _HIP + 2]
        k0x, k0z = geometry[g + _KNEE], geometry[g + _KNEE + 2]
        # Thigh points: H + R_y(qh) (P0 - H); the knee is one.
        dx, dz = k0x - hx, k0z - hz
        kx, kz = hx + ch * dx + sh * dz, hz - sh * dx + ch * dz
        dx, dz = geometry[g + _THIGH_COM] - hx, geometry[g + _THIGH_COM + 2] - hz
        tx, tz = hx + ch * dx + sh * dz, hz - sh * dx + ch * dz
        # Shank points: K + R_y(qh + qk) (P0 - K0).
        dx, dz = geometry[g + _AXLE0] - k0x, geometry[g + _AXLE0 + 2] - k0z
        ax, az = kx + cs * dx + ss * dz, kz - ss * dx + cs * dz
        dx, dz = geometry[g + _SHANK_COM] - k0x, geometry[g + _SHANK_COM + 2] - k0z
        sx, sz = kx + cs * dx + ss * dz, kz - ss * dx + cs * dz
        # Velocities in T: y x r = (r_z, 0, -r_x) per joint rate (rows x, y, z).
        j = AXLE_J + 12 * side
        out[j + col_h], out[j + 8 + col_h] = az - hz, hx - ax
        out[j + col_k], out[j + 8 + col_k] = az - kz, kx - ax
        # Bias (qdd = 0): the centripetal terms of both rotations.
        wh2, ws2 = wh * wh, ws * ws
        b = AXLE_B + 3 * side
        out[b] = -wh2 * (kx - hx) - ws2 * (ax - kx)
        out[b + 1] = 0.0
        out[b + 2] = -wh2 * (kz - hz) - ws2 * (az - kz)
        out[AXLE + 3 * side], out[AXLE + 3 * side + 1], out[AXLE + 3 * side + 2] = (
            ax, geometry[g + _AXLE0 + 1], az)
        # The thigh's CoM in the m_b sums.
        m = geometry[g + _M_THIGH]
        mb_x += m * tx
        mb_y += m * geometry[g + _THIGH_COM + 1]
        mb_z += m * tz
        out[MB_J + col_h] += m * (tz - hz)
        out[MB_J + 8 + col_h] += m * (hx - tx)
        mbb_x -= m * wh2 * (tx - hx)
        mbb_z -= m * wh2 * (tz - hz)
        # Gravity on the joints: sum over the bodies below each joint of
        # m g_T . (y x (p - joint point)), y x r = (r_z, 0, -r_x).
        ms, mw = geometry[g + _M_SHANK], geometry[g + _M_WHEEL]
        knee_mx, knee_mz, m_knee = ms * sx + mw * ax, ms * sz + mw * az, ms + mw
        out[GRAVITY + col_h] = (gx * (m * tz + knee_mz - (m + m_knee) * hz)
                                - gz * (m * tx + knee_mx - (m + m_knee) * hx))
        out[GRAVITY + col_k] = gx * (knee_mz - m_knee * kz) - gz * (knee_mx - m_knee * kx)
        # Whole-robot sums.
        sum_x += m * tx + knee_mx
        sum_y += (m * geometry[g + _THIGH_COM + 1] + ms * geometry[g + _SHANK_COM + 1]
                  + mw * geometry[g + _AXLE0 + 1])
        sum_z += m * tz + knee_mz
        sum_vx += (m * wh * (tz - hz) + ms * (wh * (sz - hz) + wk * (sz - kz))
                   + mw * (wh * (az - hz) + wk * (az - kz)))
        sum_vz -= (m * wh * (tx - hx) + ms * (wh * (sx - hx) + wk * (sx - kx))
                   + mw * (wh * (ax - hx) + wk * (ax - kx)))
        out[SPIN + side] = w_y + ws
    inv = 1.0 / geometry[_M_B]
    out[MB_COM], out[MB_COM + 1], out[MB_COM + 2] = mb_x * inv, mb_y * inv, mb_z * inv
    for i in range(MB_J, MB_J + 12):
        out[i] *= inv
    out[MB_B], out[MB_B + 1], out[MB_B + 2] = mbb_x * inv, 0.0, mbb_z * inv
    # Whole-robot CoM velocity in world: v_Bo + w x (R c_T) + R cdot_T.
    inv = 1.0 / geometry[_TOTAL_MASS]
    cx, cy, cz = sum_x * inv, sum_y * inv, sum_z * inv
    ux, uz = sum_vx * inv, sum_vz * inv
    rx = r00 * cx + r01 * cy + r02 * cz
    ry = r10 * cx + r11 * cy + r12 * cz
    rz = r20 * cx + r21 * cy + r22 * cz
    out[COM], out[COM + 1], out[COM + 2] = cx, cy, cz
    out[COM_V] = vx + wy * rz - wz * ry + r00 * ux + r02 * uz
    out[COM_V + 1] = vy + wz * rx - wx * rz + r10 * ux + r12 * uz
    out[COM_V + 2] = vz + wx * ry - wy * rx + r20 * ux + r22 * uz


class LegKinematics:
    """Closed-form leg kinematics of the Nezha plant (see the module doc)."""

    def __init__(self, plant):
        instance = nezha_instance(plant)
        if plant.num_positions() != plant.num_positions(instance):
            raise ValueError("LegKinematics: the plant must hold only the robot's degrees of "
                             "freedom (its state indices are the robot's)")
        torso = plant.GetBodyByName(BASE_BODY, instance)
        if not torso.is_floating_base_body() or not torso.has_quaternion_dofs():
            raise ValueError("LegKinematics: the torso must be a quaternion floating base")
        self._q_base = torso.floating_positions_start()
        nq = plant.num_positions()
        self._v_base_row = nq + torso.floating_velocities_start_in_v()  # state row of w_WB
        joints = [plant.GetJointByName(n, instance) for n in LEG_JOINT_NAMES]
        self._q_legs = tuple(j.position_start() for j in joints)
        self._v_legs = tuple(nq + j.velocity_start() for j in joints)  # state rows
        self.leg_velocity_indices = np.array([j.velocity_start() for j in joints])
        wheels = [plant.GetJointByName(n, instance) for n in WHEEL_JOINT_NAMES]
        self.wheel_velocity_indices = np.array([j.velocity_start() for j in wheels])
        self._q_wheels = tuple(j.position_start() for j in wheels)

        context = plant.CreateDefaultContext()
        zero = np.zeros(plant.num_positions())
        zero[self._q_base] = 1.0  # identity quaternion, the base at the origin
        plant.SetPositions(context, zero)
        T = torso.body_frame()

        def body(name):
            return plant.GetBodyByName(name, instance)

        def in_T(name, p_B=(0.0, 0.0, 0.0)):
            X_TB = plant.CalcRelativeTransform(context, T, body(name).body_frame())
            return tuple(float(c) for c in X_TB @ np.asarray(p_B, dtype=float))

        def com(name):
            return in_T(name, body(name).CalcCenterOfMassInBodyFrame(context))

        legs = []
        for thigh, shank, wheel in _LEG_BODIES:
            legs.append(_Leg(
                hip=in_T(thigh), knee=in_T(shank), axle=in_T(wheel),
                thigh_com=com(thigh), shank_com=com(shank),
                thigh_mass=body(thigh).get_mass(context),
                shank_mass=body(shank).get_mass(context),
                wheel_mass=body(wheel).get_mass(context)))
        self._legs = tuple(legs)
        self._torso_mass = torso.get_mass(context)
        self._torso_com = com(BASE_BODY)
        self._m_b = sum(body(n).get_mass(context) for n in M_B_BODIES)
        self._total_mass = plant.CalcTotalMass(context, [instance])
        self._gravity = tuple(float(g) for g in plant.gravity_field().gravity_vector())
        # The kernel's inputs (see leg_kinematics_kernel): state rows, geometry.
        self.rows = np.array([self._q_base, self._v_base_row, *self._q_legs, *self._v_legs],
                             dtype=np.int64)
        geometry = []
        for leg in self._legs:
            geometry += [*leg.hip, *leg.knee, *leg.axle, *leg.thigh_com, *leg.shank_com,
                         leg.thigh_mass, leg.shank_mass, leg.wheel_mass]
        geometry += [*self._torso_com, self._torso_mass, self._m_b, self._total_mass,
                     *self._gravity]
        self.geometry = np.array(geometry)
        assert len(self.geometry) == _N_GEOMETRY
        if set(M_B_BODIES) != {BASE_BODY, _LEG_BODIES[0][0], _LEG_BODIES[1][0]}:
            raise ValueError("LegKinematics: m_b must be the torso and the thighs")
        self._check(plant, instance, context)

    # ------------------------------------------------------------------

    def _check(self, plant, instance, context) -> None:
        """Refuses a plant whose legs this model does not describe: the axles,
        the wheels' CoMs and the m_b CoM against the plant at random angles."""
        rng = np.random.default_rng(0)
        T = plant.GetBodyByName(BASE_BODY, instance).body_frame()
        state = plant.GetPositionsAndVelocities(context)

        def com_in_T(name):
            b = plant.GetBodyByName(name, instance)
            X_TB = plant.CalcRelativeTransform(context, T, b.body_frame())
            return X_TB, X_TB @ b.CalcCenterOfMassInBodyFrame(context)

        for _ in range(3):
            q = state.copy()
            for i in self._q_legs:
                q[i] = rng.uniform(-1.5, 1.5)
            for i in self._q_wheels:  # (a wheel CoM off its axle would show)
                q[i] = rng.uniform(-3.0, 3.0)
            plant.SetPositionsAndVelocities(context, q)
            s = self.evaluate(q)
            errors = []
            for side, (*_, wheel) in enumerate(_LEG_BODIES):
                X_TW, p_com = com_in_T(wheel)
                errors += [X_TW.translation() - s.axle[side], p_com - s.axle[side]]
            p_C = sum(plant.GetBodyByName(n, instance).get_mass(context) * com_in_T(n)[1]
                      for n in M_B_BODIES) / self._m_b
            errors.append(p_C - s.m_b_com)
            # Every leg and wheel joint turns about T's y axis (a tilted wheel
            # axle would not show in the positions).
            for name in (*LEG_JOINT_NAMES, *WHEEL_JOINT_NAMES):
                joint = plant.GetJointByName(name, instance)
                R_TF = plant.CalcRelativeTransform(context, T, joint.frame_on_parent()).rotation()
                errors.append(R_TF.matrix() @ joint.revolute_axis() - np.array([0.0, 1.0, 0.0]))
            worst = float(np.max(np.abs(errors)))
            if worst > _CHECK_TOLERANCE:
                raise ValueError(
                    f"LegKinematics: the legs are not planar chains about the torso's y axis "
                    f"with the wheel CoMs on their axles (mismatch {worst:.2g})")
        plant.SetPositionsAndVelocities(context, state)

    @property
    def hips(self) -> tuple:
        """The hip joint points in T, (left, right), each (x, y, z) [m]."""
        return tuple(leg.hip for leg in self._legs)

    @property
    def total_mass(self) -> float:
        return self._total_mass

    @property
    def m_b(self) -> float:
        return self._m_b

    def evaluate(self, plant_state) -> LegState:
        """Everything of :class:`LegState` at ``plant_state`` (the plant's
        positions and velocities), from the compiled kernel."""
        out = np.empty(N_OUT)
        leg_kinematics_kernel(np.asarray(plant_state, dtype=float), self.rows, self.geometry, out)
        return LegState(**{name: LEGS.view(out, name) for name in LEGS.names})
