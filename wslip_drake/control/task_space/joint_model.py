"""The task vector and the joint model of the task-space controller (paper Sec. V).

Task vector (4 tasks for 4 joints), all functions of the joint angles q_c
only, with l = p_C - p_W the W-SLIP leg vector (m_b CoM C of torso + thighs
minus the wheel point W, the midpoint of the two axles) in the torso frame T:

    p = ( L,            W-SLIP leg length |l|; target L*(t) of the reference
          phi,          torso pitch (about the heading frame's y axis); target 0
          dx,           x_T of the left axle minus x_T of the right axle; target 0
          dz )          z_T of the left axle minus z_T of the right axle; target 0

The pitch task: the W-SLIP tilt is theta = phi + gamma(q_c), gamma =
atan2(l_x, l_z) in T (exact with no torso roll). theta belongs to the wheels
(TV-LQR); treating it as exogenous (thetadd = 0, the rest goes to d_c), the
hips set phi = theta - gamma(q_c), so J_phi = -dgamma/dq_c. dx and dz hold the
two legs in the same pose (left/right symmetry; dz = 0 also keeps the torso
level over flat ground). The commanded task acceleration is the PD law of eq.
(stancecontrolPD), rdd = pdd* + K_P (p* - p) + K_D (pdot* - pdot); the
paper's zero part of the command (0, pdd_c) is the (phi, dx, dz) block here.
L and Ldot are read from the ``wslip_state`` input (the projection's W-SLIP
state, the same |l|); J_t and Jdot_t qdot_c come from the closed-form leg
kinematics of :mod:`wslip_drake.leg_kinematics` (points relative to the
torso frame, so base motion drops out; checked against the plant).

The joint model (eq. wbcmodel), recomputed each tick at the current state:
the mass matrix M and the bias h = C(q, v) v - tau_g(q) from the
controller's own (nominal) plant context, the rest from the closed-form leg
kinematics. From the plant, the joint block A of the inverse inertia: in
stance constrained with the wheel axles held on the ground (J_a: both axles'
velocities in the torso frame, less the right one's y, redundant at
symmetric poses), A = S (M^-1 - M^-1 J_a^T (J_a M^-1 J_a^T)^-1 J_a M^-1) S^T;
in flight unconstrained, A = S M^-1 S^T. The same solve gives b, the joint
accelerations at zero joint torque (gravity, C(q, v) v and, in stance, the
axles' bias accelerations w x (w x p) + 2 w x (J_p qdot_c) + Jdot_p qdot_c
in T, w the torso's angular velocity).

- ``inertia_model: full`` (the default): the whole joint-space dynamics,
  H_c^-1 = A and G_c = -A^-1 b, so H_c^-1 (tau_c - G_c) = A tau_c + b is the
  plant's joint acceleration; D_c is left with the model's true errors.

The paper's diagonal form, with the rest left to D_c:

- H_c: "diagonal" needs a choice of coordinates. Each mirror mode v_k of
  the legs (hips together, knees together, hips in opposition, knees in opposition;
  :data:`MODE_NAMES`) then has the inertia 1 / (v_k^T A v_k). Standing, these
  are 0.020, 0.31, 0.81 and 4.3 kg m^2: a common hip torque mostly turns the
  light torso, an opposed one yaws the whole robot, opposed knees roll it.
  ``inertia_model: mirror_modes`` takes H_c diagonal in those mode
  coordinates, H_c = sum_k v_k v_k^T / (v_k^T A v_k) (in joint coordinates it
  couples each joint only with its mirror; A's remaining couplings, e.g.
  hip-knee, go to d_c). ``joint_diagonal`` is H_c diagonal in the joints, each
  at its common-mode inertia (the paper's form taken literally; the opposed
  modes are then 15-40x too light and only weakly controlled). No single
  joint diagonal fits both: the plant's own diagonal of M (0.80 hip, 0.28
  knee) is 40x too heavy for the common hip mode (at these gains the hips
  then chatter at the torque bounds and L misses by 2 cm).
- G_c: the statics of each leg below its joints with each wheel carrying half
  of the robot's (nominal) weight, G_c = -(tau_g + J_a^T F)_c with F = (0, 0,
  m g / 2) at each axle (tau_g the plant's gravity generalized forces); the
  hips' common part is replaced by the statics of the torso above them
  (their sum is the torso's gravity moment about the hip axis), which the
  leg-side value misses by the whole robot's moment imbalance while the
  wheels balance it dynamically (a 2 deg torso pitch error standing). Zero in
  flight (free fall needs no joint torque).
- D_c (the observer's estimate; with every model) enters in the modes of
  ``disturbance_modes`` only, by default the common ones, which carry L and
  the torso pitch. In the opposed modes the true inertia swings with the
  wheel contacts (4.3 kg m^2 pinned, 0.1 in the air for opposed knees), and
  a disturbance observer whose nominal inertia exceeds the true one
  destabilises the loop (seen: the opposed knees chatter to the torque
  bounds with them on).
- The pinned wheels (every model): the stance mobility of mirror mode k is
  ``pinned_modes[k]`` of A's (the axles held) plus the rest of the free
  legs' (S M^-1 S^T, as in flight). In the opposed knees the pinned
  inertia (4.3 kg m^2) is 43x the free one, which the legs have above the
  contacts' bandwidth or with a wheel unloaded: that mode's loop gain there
  is 43x the design's, which the encoders' rate trackers' phase lag (65 deg
  at their 50 Hz) tips into a limit cycle after a landing (the opposed
  knees at the torque bounds, 45 N m std). The free inertia ends it, but
  the roll is then too soft to hold (the knees drift apart after a 1.2 m
  jump at 1 m/s); 0.9 of the pinned mobility, 1/5 of the pinned inertia
  (0.83 kg m^2 standing), ends it, but a 1.1 m jump at 1 m/s turning at
  0.5 rad/s then falls. By default every mode is pinned.

"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from wslip_drake.compiled import FlatLayout
from wslip_drake.leg_kinematics import heading, leg_views
from wslip_drake.linalg import lu_solve_in_place, matmul, matvec

#: The task vector p of eq. (stancecontrolPD), in order.
TASK_NAMES = ("leg_length", "torso_pitch", "axle_dx", "axle_dz")
#: Choices of TaskSpaceConfig.inertia_model (the kernel's _I_MODEL is the index).
INERTIA_MODELS = ("full", "mirror_modes", "joint_diagonal")
_FULL, _MIRROR, _JOINT_DIAGONAL = range(3)
#: Mirror modes of the leg joints: both legs together or in opposition.
MODE_NAMES = ("hip_common", "knee_common", "hip_differential", "knee_differential")
#: Their unit vectors in joint coordinates (LEG_JOINT_NAMES order), as columns.
MODES = np.array([
    [1.0, 0.0, 1.0, 0.0],
    [0.0, 1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0, -1.0],
]).T / math.sqrt(2.0)


#: The task kinematics and joint model in the per-tick kernel's flat output
#: (the controller's TICK layout starts with these blocks).
MODEL_BLOCKS = (
    ("task_value", 4), ("task_rate", 4), ("task_jacobian", (4, 4)), ("task_bias", 4),
    ("inertia", (4, 4)), ("inertia_inverse", (4, 4)), ("mode_inertia", 4), ("gravity", 4),
)
_K_VALUE, _K_RATE, _K_JAC, _K_BIAS, _M_H, _M_HINV, _M_MODE, _M_G, _N_MODEL = FlatLayout(
    *MODEL_BLOCKS).offsets()
#: The kernel's integer parameters: the inertia model (INERTIA_MODELS index),
#: num_positions, the first columns of w_WB and of v_WBo in v, the leg
#: joints' velocity indices (4) and the hips' rows among them (2).
INTS = FlatLayout(("inertia_model", 1), ("nq", 1), ("w_col", 1), ("vb_col", 1), ("v_idx", 4),
                  ("hips", 2))
_I_MODEL, _I_NQ, _I_W_COL, _I_VB_COL, _I_V_IDX, _I_HIPS, _N_INTS = INTS.offsets()
#: Its float parameters: K_P (4), K_D (4), diag(Q) (4), eps, the torso's CoM
#: in T (3) and mass, |g|, m g / 2 (each wheel's load in the statics), the
#: wheel radius and the share of the pinned mobility in each mirror mode (4,
#: MODE_NAMES; TaskSpaceConfig.pinned_modes).
PARAMS = FlatLayout(("kp", 4), ("kd", 4), ("q_weights", 4), ("eps", 1), ("torso_com", 3),
                    ("torso_mass", 1), ("g", 1), ("half_weight", 1), ("wheel_radius", 1),
                    ("pinned_modes", 4))
(_P_KP, _P_KD, _P_W, _P_EPS, _P_TORSO_COM, _P_TORSO_MASS, _P_G, _P_HALF_WEIGHT, _P_RADIUS,
 _P_PINNED, _N_PARAMS) = PARAMS.offsets()


@njit(cache=True)
def task_kinematics_kernel(x, legs, ints, out):
    """TaskKinematics (out[_K_VALUE:_K_BIAS + 4]) at the plant state x, from
    the leg kinematics ``legs`` there (points in T: base motion drops out)."""
    R, axle, axle_J, axle_b, mb, mb_J, mb_b, _, _, _, _ = leg_views(legs)
    nq = ints[_I_NQ]
    v = np.empty(4)
    for j in range(4):
        v[j] = x[nq + ints[_I_V_IDX + j]]
    # Leg vector l in T (the m_b CoM C minus the axle midpoint), its Jacobian
    # Jl (3 x 4), rate and acceleration bias.
    l_, Jl, al = np.empty(3), np.empty((3, 4)), np.empty(3)
    for i in range(3):
        l_[i] = mb[i] - 0.5 * (axle[0, i] + axle[1, i])
        al[i] = mb_b[i] - 0.5 * (axle_b[0, i] + axle_b[1, i])
        for j in range(4):
            Jl[i, j] = mb_J[i, j] - 0.5 * (axle_J[0, i, j] + axle_J[1, i, j])
    ld = matvec(Jl, v)
    lx, ly, lz = l_[0], l_[1], l_[2]
    ldx, ldy, ldz = ld[0], ld[1], ld[2]
    L = math.sqrt(lx * lx + ly * ly + lz * lz)
    ux, uy, uz = lx / L, ly / L, lz / L
    Ldot = ux * ldx + uy * ldy + uz * ldz
    # gamma = atan2(l_x, l_z); phi = theta - gamma with theta exogenous.
    rho2 = lx * lx + lz * lz
    gdot = (lz * ldx - lx * ldz) / rho2
    # J_t rows: L, phi (-dgamma/dq_c), and the left-minus-right axle x and z in T.
    jac = out[_K_JAC:_K_BIAS].reshape(4, 4)
    for j in range(4):
        jac[0, j] = ux * Jl[0, j] + uy * Jl[1, j] + uz * Jl[2, j]
        jac[1, j] = (lx * Jl[2, j] - lz * Jl[0, j]) / rho2
        jac[2, j] = axle_J[0, 0, j] - axle_J[1, 0, j]
        jac[3, j] = axle_J[0, 2, j] - axle_J[1, 2, j]
    rate = matvec(jac, v)
    # L = |l|: Ldd = u . ldd + (|ldot|^2 - Ldot^2) / L.
    b_L = (ux * al[0] + uy * al[1] + uz * al[2]
           + (ldx * ldx + ldy * ldy + ldz * ldz - Ldot * Ldot) / L)
    b_g = (lz * al[0] - lx * al[2]) / rho2 - 2.0 * gdot * (lx * ldx + lz * ldz) / rho2
    # Torso pitch phi about the heading frame's y axis, and its rate: with
    # R_HW = [[c, s, 0], [-s, c, 0], [0, 0, 1]], R_HB = R_HW R_WB's (0, 2)
    # and (2, 2) entries, and the y row of R_HW w_WB.
    psi = heading(R)
    c, s = math.cos(psi), math.sin(psi)
    phi = math.atan2(c * R[0, 2] + s * R[1, 2], R[2, 2])
    w_row = nq + ints[_I_W_COL]
    phidot = -s * x[w_row] + c * x[w_row + 1]
    out[_K_VALUE], out[_K_VALUE + 1] = L, phi
    out[_K_VALUE + 2] = axle[0, 0] - axle[1, 0]
    out[_K_VALUE + 3] = axle[0, 2] - axle[1, 2]
    out[_K_RATE], out[_K_RATE + 1], out[_K_RATE + 2], out[_K_RATE + 3] = (
        rate[0], phidot, rate[2], rate[3])
    out[_K_BIAS], out[_K_BIAS + 1] = b_L, -b_g
    out[_K_BIAS + 2] = axle_b[0, 0] - axle_b[1, 0]
    out[_K_BIAS + 3] = axle_b[0, 2] - axle_b[1, 2]


@njit(cache=True, inline="always")
def _cross(a, b):
    """a x b (3-vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def _mirror_into(out, at, hip_common, knee_common, hip_opposed, knee_opposed):
    """out[at:at + 16] = sum_k v_k v_k^T w_k over the mirror modes (MODES)
    with weights w_k (row-major 4 x 4)."""
    h, h_ = 0.5 * (hip_common + hip_opposed), 0.5 * (hip_common - hip_opposed)
    k, k_ = 0.5 * (knee_common + knee_opposed), 0.5 * (knee_common - knee_opposed)
    H = out[at:at + 16].reshape(4, 4)
    H[:, :] = 0.0
    H[0, 0] = H[2, 2] = h  # (left, right) hips: joints 0 and 2
    H[0, 2] = H[2, 0] = h_
    H[1, 1] = H[3, 3] = k  # knees: joints 1 and 3
    H[1, 3] = H[3, 1] = k_


@njit(cache=True)
def _unpin_modes(A, M, rhs_flight, v_idx, pinned):
    """The stance joint block A (wheels pinned) with each mirror mode k's
    mobility v_k^T A v_k moved to s_k of it plus 1 - s_k of the free legs'
    (v_k^T S M^-1 S^T v_k), s_k = ``pinned[k]``: A += sum_k (1 - s_k)
    (m_free,k - m_pinned,k) v_k v_k^T."""
    if pinned[0] + pinned[1] + pinned[2] + pinned[3] == 4.0:
        return
    n = M.shape[0]
    a = np.empty((n, n))
    a[:, :] = M
    X = np.empty(rhs_flight.shape)
    X[:, :] = rhs_flight
    lu_solve_in_place(a, X)
    for k in range(4):
        if pinned[k] == 1.0:
            continue
        m_free = m_pinned = 0.0
        for i in range(4):
            for j in range(4):
                m_free += MODES[i, k] * X[v_idx[i], j] * MODES[j, k]
                m_pinned += MODES[i, k] * A[i, j] * MODES[j, k]
        dm = (1.0 - pinned[k]) * (m_free - m_pinned)
        for i in range(4):
            for j in range(4):
                A[i, j] += dm * MODES[i, k] * MODES[j, k]


@njit(cache=True)
def joint_model_kernel(x, M, h, legs, stance, ints, params, Tb, J, kkt, kkt_rhs, rhs_flight,
                       out):
    """JointModel (out[_M_H:_M_G + 4]) at the plant state x from its mass
    matrix M, its bias h = C(q, v) v - tau_g(q) and the leg kinematics
    ``legs``; Tb, J, kkt: scratch (J with its constant entries, see
    TaskSpaceController.__init__). kkt_rhs and rhs_flight have a last,
    free column: the bias solve's right-hand side, written here."""
    n = M.shape[0]
    v_idx = ints[_I_V_IDX:_I_V_IDX + 4]
    model = ints[_I_MODEL]
    nq = ints[_I_NQ]
    nb = kkt_rhs.shape[1] - 1  # the bias column
    if stance:
        # The joint block A of P = M^-1 - M^-1 J^T (J M^-1 J^T)^-1 J M^-1,
        # J the axle velocities in the torso frame T less the right axle's
        # y_T row (the legs move in T's x-z plane, so at symmetric poses both
        # axles' y_T rates are equal and that row is redundant). With the base
        # velocities expressed in T (v = Tb v', Tb = blockdiag(R_WB, R_WB, I):
        # M' = Tb^T M Tb, J' = J Tb) an axle at p moves with v_T + w_T x p +
        # J_p qdot_c, so J' = (-[p]x, I, J_p); A is the same (Tb leaves the
        # joints alone). A = the joint rows of X in
        # [[M', J'^T], [J', 0]] [X; .] = [S^T; 0].
        R, axle, axle_J, axle_b, _, _, _, _, _, _, _ = leg_views(legs)
        w, b = ints[_I_W_COL], ints[_I_VB_COL]
        for i in range(3):
            for j in range(3):
                Tb[w + i, w + j] = R[i, j]
                Tb[b + i, b + j] = R[i, j]
        lx, ly, lz = axle[0, 0], axle[0, 1], axle[0, 2]
        rx, ry, rz = axle[1, 0], axle[1, 1], axle[1, 2]
        # -[p]x rows: (0, z, -y), (-z, 0, x), (y, -x, 0); the right axle's x, z.
        J[0, w + 1], J[0, w + 2] = lz, -ly
        J[1, w], J[1, w + 2] = -lz, lx
        J[2, w], J[2, w + 1] = ly, -lx
        J[3, w + 1], J[3, w + 2] = rz, -ry
        J[4, w], J[4, w + 1] = ry, -rx
        # J_p: each axle's x and z rows (J rows 0, 2 left; 3, 4 right) on its
        # own leg's hip and knee columns.
        for k in range(2):
            J[0, v_idx[k]], J[2, v_idx[k]] = axle_J[0, 0, k], axle_J[0, 2, k]
            J[3, v_idx[2 + k]], J[4, v_idx[2 + k]] = axle_J[1, 0, 2 + k], axle_J[1, 2, 2 + k]
        # M' = Tb^T M Tb.
        kkt[:n, :n] = matmul(Tb.T, matmul(M, Tb))
        kkt[n:, :n] = J
        kkt[:n, n:] = J.T
        kkt[n:, n:] = 0.0  # (the solve below overwrites kkt)
        X = np.empty(kkt_rhs.shape)
        X[:, :] = kkt_rhs
        # The bias column: the accelerations (base ones expressed in T) at
        # zero joint torque, [-Tb^T h; -c] with c each held axle's
        # acceleration at zero accelerations, in T: w x (w x p) + 2 w x
        # (J_p qdot_c) + Jdot_p qdot_c (w the torso's angular velocity in T).
        for i in range(n):
            X[i, nb] = -h[i]
        for i in range(3):
            X[w + i, nb] = -(R[0, i] * h[w] + R[1, i] * h[w + 1] + R[2, i] * h[w + 2])
            X[b + i, nb] = -(R[0, i] * h[b] + R[1, i] * h[b + 1] + R[2, i] * h[b + 2])
        wr = nq + w
        wt = np.empty(3)
        for i in range(3):
            wt[i] = R[0, i] * x[wr] + R[1, i] * x[wr + 1] + R[2, i] * x[wr + 2]
        for side in range(2):
            p = axle[side]
            pd = np.zeros(3)
            for i in range(3):
                for j in range(4):
                    pd[i] += axle_J[side, i, j] * x[nq + v_idx[j]]
            wp = _cross(wt, p)
            wwp = _cross(wt, wp)
            wpd = _cross(wt, pd)
            c = np.empty(3)
            for i in range(3):
                c[i] = wwp[i] + 2.0 * wpd[i] + axle_b[side, i]
            if side == 0:
                X[n, nb], X[n + 1, nb], X[n + 2, nb] = -c[0], -c[1], -c[2]
            else:
                X[n + 3, nb], X[n + 4, nb] = -c[0], -c[2]
        lu_solve_in_place(kkt, X)
    else:
        a = np.empty((n, n))
        a[:, :] = M
        X = np.empty(rhs_flight.shape)
        X[:, :] = rhs_flight
        for i in range(n):
            X[i, nb] = -h[i]
        lu_solve_in_place(a, X)
    # Mobility (inverse inertia) of each mirror mode (MODES: the pairs
    # (left, right) = joints (0, 2) and (1, 3), together or opposed),
    # v_k^T A v_k = (A_ii + A_jj +- (A_ij + A_ji)) / 2.
    A = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            A[i, j] = X[v_idx[i], j]
    if stance:
        _unpin_modes(A, M, rhs_flight, v_idx, params[_P_PINNED:_P_PINNED + 4])
    m_hc = max(0.5 * (A[0, 0] + A[2, 2] + A[0, 2] + A[2, 0]), 1e-9)
    m_kc = max(0.5 * (A[1, 1] + A[3, 3] + A[1, 3] + A[3, 1]), 1e-9)
    m_hd = max(0.5 * (A[0, 0] + A[2, 2] - A[0, 2] - A[2, 0]), 1e-9)
    m_kd = max(0.5 * (A[1, 1] + A[3, 3] - A[1, 3] - A[3, 1]), 1e-9)
    out[_M_MODE], out[_M_MODE + 1] = 1.0 / m_hc, 1.0 / m_kc
    out[_M_MODE + 2], out[_M_MODE + 3] = 1.0 / m_hd, 1.0 / m_kd
    if model == _FULL:
        # The whole joint block: H_c^-1 = A (symmetrised), and G_c the torque
        # of zero joint acceleration, G_c = -H_c b (b: the bias column's
        # joint rows), so that H_c^-1 (tau_c - G_c) = A tau_c + b exactly.
        Hinv = out[_M_HINV:_M_HINV + 16].reshape(4, 4)
        H = out[_M_H:_M_H + 16].reshape(4, 4)
        for i in range(4):
            for j in range(4):
                Hinv[i, j] = 0.5 * (A[i, j] + A[j, i])
        # One solve A [H_c, G_c] = [I, -b].
        a4 = np.empty((4, 4))
        a4[:, :] = Hinv
        rhs = np.zeros((4, 5))
        for i in range(4):
            rhs[i, i] = 1.0
            rhs[i, 4] = -X[v_idx[i], nb]
        lu_solve_in_place(a4, rhs)
        for i in range(4):
            for j in range(4):
                H[i, j] = rhs[i, j]
            out[_M_G + i] = rhs[i, 4]
        return
    if model == _MIRROR:
        # Diagonal in the mirror modes: H_c = V diag(1 / mobility) V^T, which
        # couples each joint with its mirror only.
        _mirror_into(out, _M_H, 1.0 / m_hc, 1.0 / m_kc, 1.0 / m_hd, 1.0 / m_kd)
        _mirror_into(out, _M_HINV, m_hc, m_kc, m_hd, m_kd)
    else:
        # Diagonal in the joints, each joint at its common-mode inertia.
        for i in range(16):
            out[_M_H + i] = out[_M_HINV + i] = 0.0
        out[_M_H], out[_M_H + 5], out[_M_H + 10], out[_M_H + 15] = (
            1.0 / m_hc, 1.0 / m_kc, 1.0 / m_hc, 1.0 / m_kc)
        out[_M_HINV], out[_M_HINV + 5], out[_M_HINV + 10], out[_M_HINV + 15] = (
            m_hc, m_kc, m_hc, m_kc)
    g = _M_G
    if stance:
        # The statics of each leg below its joints, loaded by the ground
        # (F = (0, 0, m g / 2) at each axle: J_a^T F, with the axles' world
        # z rows R_WB[2] J_p).
        R, _, axle_J, _, _, _, _, gravity, _, _, _ = leg_views(legs)
        f = params[_P_HALF_WEIGHT]
        for j in range(4):
            side = j // 2  # the leg of joint j; its axle's world z row is R_WB[2] J_p
            z_row = R[2, 0] * axle_J[side, 0, j] + R[2, 2] * axle_J[side, 2, j]
            out[g + j] = -(gravity[j] + f * z_row)
        # The hips' common part from the statics of the torso above them:
        # both hips share its gravity moment about their common axis. (The
        # leg-side value differs from it by the whole robot's moment
        # imbalance while the wheels balance it dynamically.)
        tc = _P_TORSO_COM
        r_x = R[0, 0] * params[tc] + R[0, 1] * params[tc + 1] + R[0, 2] * params[tc + 2]
        common = 0.5 * params[_P_TORSO_MASS] * params[_P_G] * r_x
        hl, hr = g + ints[_I_HIPS], g + ints[_I_HIPS + 1]
        half_difference = 0.5 * (out[hl] - out[hr])
        out[hl], out[hr] = common + half_difference, common - half_difference
    else:
        for j in range(4):
            out[g + j] = 0.0

@dataclass
class TaskKinematics:
    """The task vector p (TASK_NAMES order) at one state, and its derivatives."""

    # p = (L, phi, dx, dz) [m, rad, m, m].
    value: np.ndarray
    # pdot = J_t qdot_c (phi: the measured torso pitch rate).
    rate: np.ndarray
    # J_t = dp/dq_c (4 x 4), columns in LEG_JOINT_NAMES order.
    jacobian: np.ndarray
    # Jdot_t qdot_c (4).
    bias: np.ndarray


@dataclass
class JointModel:
    """Eq. (wbcmodel)'s H_c and G_c at one state."""

    # H_c (4 x 4) [kg m^2], diagonal in the joints or in the mirror modes.
    inertia: np.ndarray
    # H_c^-1.
    inertia_inverse: np.ndarray
    # Inertia of each mirror mode (MODE_NAMES order) [kg m^2].
    mode_inertia: np.ndarray
    # G_c [N m].
    gravity: np.ndarray


def task_kinematics_of(out) -> TaskKinematics:
    """The TaskKinematics in task_space_kernel's output."""
    return TaskKinematics(value=out[_K_VALUE:_K_VALUE + 4], rate=out[_K_RATE:_K_RATE + 4],
                          jacobian=out[_K_JAC:_K_JAC + 16].reshape(4, 4),
                          bias=out[_K_BIAS:_K_BIAS + 4])


def joint_model_of(out) -> JointModel:
    """The JointModel in task_space_kernel's output."""
    return JointModel(inertia=out[_M_H:_M_H + 16].reshape(4, 4),
                      inertia_inverse=out[_M_HINV:_M_HINV + 16].reshape(4, 4),
                      mode_inertia=out[_M_MODE:_M_MODE + 4], gravity=out[_M_G:_M_G + 4])

