"""Task-space whole-body controller for the hips and knees (paper Sec. V).

:class:`TaskSpaceController` solves, every 2 ms, the QP of eq. (stancetrackwb)

    min_{tau_c, qdd_c}  1/2 || J_t qdd_c + Jdot_t qdot_c - rdd ||_Q^2
    s.t.                H_c qdd_c + G_c - H_c D_c = tau_c,   -60 <= tau_c <= 60

over the hip and knee torques tau_c = (left_hip, left_knee, right_hip,
right_knee) and accelerations qdd_c, with the diagonal-inertia model of eq.
(wbcmodel) H_c qdd_c + G_c + d_c = tau_c and the upper-body observer's
estimate D_c = -H_c^-1 d_c (eq. dob). Eliminating qdd_c = H_c^-1 (tau_c -
G_c) + D_c leaves a 4-variable box-bounded QP in tau_c, solved exactly by
its active set (``_box_qp_kernel``: the 3^4 choices of free / lower / upper
per torque, tried in order of how many bounds they hold, none first, the
first one that meets the KKT conditions is the optimum; its cost is the only
thing that changes per tick).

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

The joint model (eq. wbcmodel), recomputed each tick at the current
configuration: the mass matrix M from the controller's own (nominal) plant
context, the rest from the closed-form leg kinematics:

- H_c: "diagonal" needs a choice of coordinates. From the plant, the joint
  block A of the inverse inertia: in stance constrained with the wheel axles
  held on the ground (J_a: both axles' velocities in the torso frame, less
  the right one's y, redundant at symmetric poses),
  A = S (M^-1 - M^-1 J_a^T (J_a M^-1 J_a^T)^-1 J_a M^-1) S^T;
  in flight unconstrained, A = S M^-1 S^T. Each mirror mode v_k of the legs
  (hips together, knees together, hips in opposition, knees in opposition;
  :data:`MODE_NAMES`) then has the inertia 1 / (v_k^T A v_k). Standing, these
  are 0.020, 0.31, 0.81 and 4.3 kg m^2: a common hip torque mostly turns the
  light torso, an opposed one yaws the whole robot, opposed knees roll it.
  The default ``inertia_model: mirror_modes`` takes H_c diagonal in those mode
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
- D_c (the observer's estimate) enters in the modes of ``disturbance_modes``
  only, by default the common ones, which carry L and the torso pitch. In the
  opposed modes the true inertia swings with the wheel contacts (4.3 kg m^2
  pinned, 0.1 in the air for opposed knees), and a disturbance observer
  whose nominal inertia exceeds the true one destabilises the loop (seen:
  the opposed knees chatter to the torque bounds with them on).

Flight (reference mode FLIGHT): the same QP tracks the flight plan's leg
length L_f*(t) (and, with ``flight_tilt_task``, in place of the torso pitch,
the leg tilt theta: the reference's tilt, the angle to land at; the hips
swing the legs and the torso pitch is left free), with the flight model
above and without D_c (the observer, frozen through the flight by
``flight_mode``, holds a stance estimate). The wheels get a speed loop so
they meet the ground at its speed: the wheel's spin about its axle in world
goes to omega* = c_xdot / r (c_xdot the robot CoM's velocity along the
heading), ``wheel_speed_command`` is that as a wheel joint rate (omega* minus
the shank's spin), and ``wheel_torque`` = k_w (command - joint rate), clipped.
In stance ``wheel_torque`` passes the optional ``stance_wheel_torque`` input
through (the TV-LQR's torques; zero if unconnected), so the diagram can
always wire ``wheel_torque`` to :class:`ActuationMux`.

Flight tilt by the wheels (extension, ``flight_wheel_tilt``; off = paper).
With the torso held level the leg tilt theta follows the robot's angular
momentum H about its CoM (conserved in flight), and the hips cannot steer
it: a torso pitch of 1 rad moves theta by only about 0.05 rad (the torso's
share of the pitch inertia about the CoM, 0.05 kg m^2, against the legs'
0.6-1.7 kg m^2). The wheels can: spinning a wheel joint faster by dq stores
I_w dq of H in the wheel (I_w its spin inertia) and takes it from the legs.
With the torso held, the legs obey H_legs = H - I_w sum(qdot_wheel) =
I(L) thetadot + h(L) Ldot, I(L) = I_0 + I_2 L^2 and h(L) the robot's tilt
inertia and leg-extension coupling (computed from the plant kinematics at
construction, :func:`flight_tilt_model`). Each tick the landing tilt is
predicted as if the wheels went back to the ground speed now,

    theta_TD = theta + H_free int_t^t_TD dt / I(L*(t)) - c_h (L*(t_TD) - L),

(H_free = H less the wheels' spin momentum at the ground speed, c_h = h / I
averaged over the flight leg lengths, L*(t) the flight plan) and the wheels
hold the extra spin momentum (theta_TD - theta*) / int_t^t_hold dt / I(L*)
until t_hold = t_TD - ``flight_wheel_return_time``, then return to the
ground speed; theta* is the reference's final tilt. t_TD is the reference's
end (the planned touchdown) or, if sooner, when the CoM's ballistic fall
brings the axle to the terrain (the W-SLIP's flight plan lands late: its CoM
sits lower in the robot than the whole-body CoM). The extra joint rate is
clipped so that no wheel joint exceeds ``flight_wheel_max_rate``. Measured
(tests/test_jump_cases.py): a free drift of 8.0 deg predicted within 0.2
deg; with the law a 5 deg drift ends at 0.05 deg.

Timing: one periodic discrete update (and an initialization event) computes
the torques from the inputs and holds them in discrete state; the outputs
read that state. With the station's 1 ms discrete plant, a torque computed
at t_k acts on the plant steps at t_k + 1 ms and t_k + 2 ms (1 to 3 ms after
its measurement). ``observer_measured`` (qdot_c) is a direct feedthrough of
``plant_state``; ``observer_model_rate`` H_c^-1 (tau_c - G_c) is held from
the last tick. The observer's outputs depend only on its discrete state,
so wiring D_c back here makes no algebraic loop.

Safe balance mode and guards (issue 6, runtime faults): while the optional
``safe_mode`` input is nonzero (latched by the phase switcher on an invalid
estimate) D_c is not used and the flight wheel tilt law is off (the wheels
only match the ground speed); the leg length follows the reference, which in
safe mode is the fallback's return to the standing leg length. Always: a
non-finite entry of ``plant_state`` or ``wslip_state`` is replaced by the
last finite measurement of it (discrete state), a non-finite D_c counts as
zero, a non-finite reference leg length is the standing one, and the
torques are finite (see :meth:`TaskSpaceController.SolveQp`).

Per tick the arithmetic (task kinematics, joint model, the QP's cost and
the flight wheel-rate command) is one compiled kernel,
``_task_space_kernel`` (numba; :mod:`wslip_drake.compiled`), writing one
flat vector (layout ``_K_*``, ``_M_*``, ``_Q_*``); the mass matrix comes
from the scratch plant context, and ``_box_qp_kernel`` solves the QP. The
Calc* methods return the same numbers as dataclasses.

The scratch plant context and the joint model's
scratch arrays (the KKT matrix and the constraint Jacobian) are scratch
memory, not state: the QP is strictly convex (its solution is unique and
the solve keeps no warm start), and the scratch context and arrays are
overwritten every tick before they are read.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, void
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.compiled import (
    BOOL,
    FLOAT,
    INDICES,
    INT,
    MATRIX,
    MATRIX_F,
    OUT_MATRIX,
    OUT_MATRIX_F,
    OUT_VECTOR,
    VECTOR,
)
from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.control.references import (
    S_LEG_LENGTH,
    S_LEG_LENGTH_ACCEL,
    S_LEG_LENGTH_RATE,
    S_TILT,
    S_TILT_RATE,
    ControlMode,
    TrackingReference,
    constant_reference,
)
from wslip_drake.control.twip import leg_joint_angles
from wslip_drake.leg_kinematics import (
    AXLE,
    AXLE_B,
    AXLE_J,
    COM_V,
    GRAVITY,
    MB_B,
    MB_COM,
    MB_J,
    N_OUT,
    SPIN,
    LegKinematics,
    leg_kinematics_kernel,
)
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    WHEEL_BODIES,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    nezha_instance,
)

#: The task vector p of eq. (stancecontrolPD), in order.
TASK_NAMES = ("leg_length", "torso_pitch", "axle_dx", "axle_dz")
#: Mirror modes of the leg joints: both legs together or in opposition.
MODE_NAMES = ("hip_common", "knee_common", "hip_differential", "knee_differential")
#: Their unit vectors in joint coordinates (LEG_JOINT_NAMES order), as columns.
_MODES = np.array([
    [1.0, 0.0, 1.0, 0.0],
    [0.0, 1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0, -1.0],
]).T / math.sqrt(2.0)


# ----------------------------------------------------------------------
# The compiled (numba) per-tick arithmetic: the task kinematics, the joint
# model and the QP's data in one flat vector (layout below), by the module
# doc's formulas. TaskSpaceController's Calc* methods read it.

#: TaskKinematics: value (4), rate (4), jacobian (4 x 4), bias (4).
_K_VALUE, _K_RATE, _K_JAC, _K_BIAS = 0, 4, 8, 24
#: JointModel: inertia (4 x 4), its inverse, the mode inertias (4), gravity (4).
_M_H, _M_HINV, _M_MODE, _M_G = 28, 44, 60, 64
#: The QP: A (4 x 4), c (4), rdd (4), and its cost H = A^T Q A + eps I (4 x 4)
#: and f = -(Q A)^T c (4). Then the flight wheel joint-rate command (2).
_Q_A, _Q_C, _Q_RDD, _Q_H, _Q_F, _W_COMMAND, _N_KERNEL = 68, 84, 88, 92, 108, 112, 114
#: The kernel's integer parameters: the mirror-mode inertia model flag,
#: num_positions, the first columns of w_WB and of v_WBo in v, the leg
#: joints' velocity indices (4) and the hips' rows among them (2).
_I_MIRROR, _I_NQ, _I_W_COL, _I_VB_COL, _I_V_IDX, _I_HIPS, _N_INTS = 0, 1, 2, 3, 4, 8, 10
#: Its float parameters: K_P (4), K_D (4), diag(Q) (4), eps, the torso's CoM
#: in T (3) and mass, |g|, m g / 2 (each wheel's load in the statics) and
#: the wheel radius.
(_P_KP, _P_KD, _P_W, _P_EPS, _P_TORSO_COM, _P_TORSO_MASS, _P_G, _P_HALF_WEIGHT, _P_RADIUS,
 _N_PARAMS) = (0, 4, 8, 12, 13, 16, 17, 18, 19, 20)


@njit(cache=True)
def _task_kinematics_kernel(x, legs, ints, out):
    """TaskKinematics (out[_K_VALUE:_K_BIAS + 4]) at the plant state x, from
    the leg kinematics ``legs`` there (points in T: base motion drops out)."""
    nq = ints[_I_NQ]
    v = np.empty(4)
    for j in range(4):
        v[j] = x[nq + ints[_I_V_IDX + j]]
    # Leg vector l in T (the m_b CoM C minus the axle midpoint), its Jacobian
    # rows Jl (3 x 4), rate and acceleration bias.
    Jl = np.empty((3, 4))
    l_, ld, al = np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        l_[i] = legs[MB_COM + i] - 0.5 * (legs[AXLE + i] + legs[AXLE + 3 + i])
        al[i] = legs[MB_B + i] - 0.5 * (legs[AXLE_B + i] + legs[AXLE_B + 3 + i])
        s = 0.0
        for j in range(4):
            Jl[i, j] = legs[MB_J + 4 * i + j] - 0.5 * (
                legs[AXLE_J + 4 * i + j] + legs[AXLE_J + 12 + 4 * i + j])
            s += Jl[i, j] * v[j]
        ld[i] = s
    lx, ly, lz = l_[0], l_[1], l_[2]
    ldx, ldy, ldz = ld[0], ld[1], ld[2]
    L = math.sqrt(lx * lx + ly * ly + lz * lz)
    ux, uy, uz = lx / L, ly / L, lz / L
    Ldot = ux * ldx + uy * ldy + uz * ldz
    # gamma = atan2(l_x, l_z); phi = theta - gamma with theta exogenous.
    rho2 = lx * lx + lz * lz
    gdot = (lz * ldx - lx * ldz) / rho2
    rate_L = rate_dx = rate_dz = 0.0
    for j in range(4):
        row_L = ux * Jl[0, j] + uy * Jl[1, j] + uz * Jl[2, j]
        row_dx = legs[AXLE_J + j] - legs[AXLE_J + 12 + j]  # left minus right axle, x
        row_dz = legs[AXLE_J + 8 + j] - legs[AXLE_J + 20 + j]  # and z, in T
        out[_K_JAC + j] = row_L
        out[_K_JAC + 4 + j] = (lx * Jl[2, j] - lz * Jl[0, j]) / rho2
        out[_K_JAC + 8 + j] = row_dx
        out[_K_JAC + 12 + j] = row_dz
        rate_L += row_L * v[j]
        rate_dx += row_dx * v[j]
        rate_dz += row_dz * v[j]
    # L = |l|: Ldd = u . ldd + (|ldot|^2 - Ldot^2) / L.
    b_L = (ux * al[0] + uy * al[1] + uz * al[2]
           + (ldx * ldx + ldy * ldy + ldz * ldz - Ldot * Ldot) / L)
    b_g = (lz * al[0] - lx * al[2]) / rho2 - 2.0 * gdot * (lx * ldx + lz * ldz) / rho2
    # Torso pitch phi about the heading frame's y axis, and its rate: with
    # R_HW = [[c, s, 0], [-s, c, 0], [0, 0, 1]], R_HB = R_HW R_WB's (0, 2)
    # and (2, 2) entries, and the y row of R_HW w_WB.
    r00, r02, r10, r12, r22 = legs[0], legs[2], legs[3], legs[5], legs[8]
    psi = math.atan2(r10, r00)
    c, s = math.cos(psi), math.sin(psi)
    phi = math.atan2(c * r02 + s * r12, r22)
    w_row = nq + ints[_I_W_COL]
    phidot = -s * x[w_row] + c * x[w_row + 1]
    out[_K_VALUE], out[_K_VALUE + 1] = L, phi
    out[_K_VALUE + 2] = legs[AXLE] - legs[AXLE + 3]
    out[_K_VALUE + 3] = legs[AXLE + 2] - legs[AXLE + 5]
    out[_K_RATE], out[_K_RATE + 1], out[_K_RATE + 2], out[_K_RATE + 3] = (
        rate_L, phidot, rate_dx, rate_dz)
    out[_K_BIAS], out[_K_BIAS + 1] = b_L, -b_g
    out[_K_BIAS + 2] = legs[AXLE_B] - legs[AXLE_B + 3]
    out[_K_BIAS + 3] = legs[AXLE_B + 2] - legs[AXLE_B + 5]


@njit(cache=True)
def _mirror_into(out, at, hip_common, knee_common, hip_opposed, knee_opposed):
    """out[at:at + 16] = sum_k v_k v_k^T w_k over the mirror modes (_MODES)
    with weights w_k (row-major 4 x 4)."""
    h, h_ = 0.5 * (hip_common + hip_opposed), 0.5 * (hip_common - hip_opposed)
    k, k_ = 0.5 * (knee_common + knee_opposed), 0.5 * (knee_common - knee_opposed)
    for i in range(16):
        out[at + i] = 0.0
    out[at], out[at + 2], out[at + 8], out[at + 10] = h, h_, h_, h
    out[at + 5], out[at + 7], out[at + 13], out[at + 15] = k, k_, k_, k


@njit(cache=True)
def _lu_solve_in_place(a, b):
    """b <- a^-1 b by Gaussian elimination with partial pivoting (a is
    overwritten). A singular a (a zero pivot) gives b = NaN, which the
    callers' finite checks catch: the QP's cost is then not finite and the
    tick falls back (TaskSpaceController._fallback) instead of raising in
    the loop. For the joint model's small systems (17 x 17 with 4
    right-hand sides), where LAPACK's call overhead outweighs its work."""
    n, k = a.shape[0], b.shape[1]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if a[p, c] == 0.0:
            b[:, :] = np.nan
            return
        if p != c:
            for j in range(c, n):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            for j in range(k):
                b[c, j], b[p, j] = b[p, j], b[c, j]
        pivot = a[c, c]
        for r in range(c + 1, n):
            w = a[r, c] / pivot
            if w != 0.0:
                for j in range(c + 1, n):
                    a[r, j] -= w * a[c, j]
                for j in range(k):
                    b[r, j] -= w * b[c, j]
    for c in range(n - 1, -1, -1):
        pivot = a[c, c]
        for j in range(k):
            v = b[c, j]
            for m in range(c + 1, n):
                v -= a[c, m] * b[m, j]
            b[c, j] = v / pivot


@njit(cache=True)
def _joint_model_kernel(M, legs, stance, ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, out):
    """JointModel (out[_M_H:_M_G + 4]) from the mass matrix M and the leg
    kinematics ``legs`` at the same state; Tb, J, kkt: scratch (J with its
    constant entries, see TaskSpaceController.__init__)."""
    n = M.shape[0]
    v_idx = ints[_I_V_IDX:_I_V_IDX + 4]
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
        w, b = ints[_I_W_COL], ints[_I_VB_COL]
        for i in range(3):
            for j in range(3):
                Tb[w + i, w + j] = legs[3 * i + j]
                Tb[b + i, b + j] = legs[3 * i + j]
        lx, ly, lz = legs[AXLE], legs[AXLE + 1], legs[AXLE + 2]
        rx, ry, rz = legs[AXLE + 3], legs[AXLE + 4], legs[AXLE + 5]
        # -[p]x rows: (0, z, -y), (-z, 0, x), (y, -x, 0); the right axle's x, z.
        J[0, w + 1], J[0, w + 2] = lz, -ly
        J[1, w], J[1, w + 2] = -lz, lx
        J[2, w], J[2, w + 1] = ly, -lx
        J[3, w + 1], J[3, w + 2] = rz, -ry
        J[4, w], J[4, w + 1] = ry, -rx
        c0, c1, c2, c3 = v_idx[0], v_idx[1], v_idx[2], v_idx[3]
        J[0, c0], J[0, c1] = legs[AXLE_J], legs[AXLE_J + 1]  # left axle, x row
        J[2, c0], J[2, c1] = legs[AXLE_J + 8], legs[AXLE_J + 9]  # z row
        J[3, c2], J[3, c3] = legs[AXLE_J + 14], legs[AXLE_J + 15]  # right axle, x
        J[4, c2], J[4, c3] = legs[AXLE_J + 22], legs[AXLE_J + 23]  # z
        # M' = Tb^T M Tb (Tb^T (M Tb)).
        MT = np.zeros((n, n))
        for i in range(n):
            for k in range(n):
                m_ik = M[i, k]
                if m_ik != 0.0:
                    for j in range(n):
                        MT[i, j] += m_ik * Tb[k, j]
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += Tb[k, i] * MT[k, j]
                kkt[i, j] = acc
        kkt[n:, :n] = J
        kkt[:n, n:] = J.T
        kkt[n:, n:] = 0.0  # (the solve below overwrites kkt)
        X = np.empty(kkt_rhs.shape)
        X[:, :] = kkt_rhs
        _lu_solve_in_place(kkt, X)
    else:
        a = np.empty((n, n))
        a[:, :] = M
        X = np.empty(rhs_flight.shape)
        X[:, :] = rhs_flight
        _lu_solve_in_place(a, X)
    # Mobility (inverse inertia) of each mirror mode (_MODES: the pairs
    # (left, right) = joints (0, 2) and (1, 3), together or opposed),
    # v_k^T A v_k = (A_ii + A_jj +- (A_ij + A_ji)) / 2.
    A = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            A[i, j] = X[v_idx[i], j]
    m_hc = max(0.5 * (A[0, 0] + A[2, 2] + A[0, 2] + A[2, 0]), 1e-9)
    m_kc = max(0.5 * (A[1, 1] + A[3, 3] + A[1, 3] + A[3, 1]), 1e-9)
    m_hd = max(0.5 * (A[0, 0] + A[2, 2] - A[0, 2] - A[2, 0]), 1e-9)
    m_kd = max(0.5 * (A[1, 1] + A[3, 3] - A[1, 3] - A[3, 1]), 1e-9)
    if ints[_I_MIRROR]:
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
    out[_M_MODE], out[_M_MODE + 1] = 1.0 / m_hc, 1.0 / m_kc
    out[_M_MODE + 2], out[_M_MODE + 3] = 1.0 / m_hd, 1.0 / m_kd
    g = _M_G
    if stance:
        # The statics of each leg below its joints, loaded by the ground
        # (F = (0, 0, m g / 2) at each axle: J_a^T F, with the axles' world
        # z rows R_WB[2] J_p).
        r20, r22 = legs[6], legs[8]
        f = params[_P_HALF_WEIGHT]
        for j in range(4):
            a = AXLE_J + (0 if j < 2 else 12) + j  # the axle's x-row entry
            out[g + j] = -(legs[GRAVITY + j] + f * (r20 * legs[a] + r22 * legs[a + 8]))
        # The hips' common part from the statics of the torso above them:
        # both hips share its gravity moment about their common axis. (The
        # leg-side value differs from it by the whole robot's moment
        # imbalance while the wheels balance it dynamically.)
        tc = _P_TORSO_COM
        r_x = legs[0] * params[tc] + legs[1] * params[tc + 1] + legs[2] * params[tc + 2]
        common = 0.5 * params[_P_TORSO_MASS] * params[_P_G] * r_x
        hl, hr = g + ints[_I_HIPS], g + ints[_I_HIPS + 1]
        half_difference = 0.5 * (out[hl] - out[hr])
        out[hl], out[hr] = common + half_difference, common - half_difference
    else:
        for j in range(4):
            out[g + j] = 0.0


@njit(BOOL(MATRIX, VECTOR, VECTOR, FLOAT, OUT_MATRIX, OUT_VECTOR), cache=True)
def _qp_cost_kernel(A, c, weights, regularization, H, f):
    """H = A^T Q A + eps I and f = -(Q A)^T c (Q = diag(weights)); returns
    whether every entry is finite."""
    finite = True
    for i in range(4):
        s = 0.0
        for k in range(4):
            s -= weights[k] * A[k, i] * c[k]
        f[i] = s
        finite = finite and math.isfinite(s)
        for j in range(4):
            s = 0.0
            for k in range(4):
                s += A[k, i] * weights[k] * A[k, j]
            H[i, j] = s + (regularization if i == j else 0.0)
            finite = finite and math.isfinite(H[i, j])
    return finite


@njit(BOOL(VECTOR, VECTOR, MATRIX_F, BOOL, BOOL, VECTOR, VECTOR, INDICES, VECTOR, INDICES, VECTOR,
           OUT_MATRIX, OUT_MATRIX, OUT_MATRIX_F, MATRIX_F, MATRIX_F, OUT_VECTOR, OUT_VECTOR),
      cache=True)
def _task_space_kernel(x, wslip, M, stance, tilt_task, reference, D, leg_rows, leg_geometry,
                       ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, legs, out):
    """One tick's task kinematics, joint model and QP into ``out`` (layout
    above); returns whether the QP's cost is finite. x: plant state; wslip:
    the W-SLIP state (its L, theta and rates replace the kinematic ones);
    M: the mass matrix at x; reference: (L*, L*', L*'', theta*, theta*')
    (the tilt only with ``tilt_task``); D: the compensated D_c; legs:
    scratch for the leg kinematics."""
    leg_kinematics_kernel(x, leg_rows, leg_geometry, legs)
    _task_kinematics_kernel(x, legs, ints, out)
    # The flight wheel joint-rate command: a wheel meets the ground at its
    # speed when its spin about its axle in world is omega* = c_xdot / r; the
    # joint rate is that minus the shank's spin about the same axis.
    psi = math.atan2(legs[3], legs[0])
    omega = (legs[COM_V] * math.cos(psi) + legs[COM_V + 1] * math.sin(psi)) / params[_P_RADIUS]
    out[_W_COMMAND], out[_W_COMMAND + 1] = omega - legs[SPIN], omega - legs[SPIN + 1]
    _joint_model_kernel(M, legs, stance, ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, out)
    p, pdot = np.empty(4), np.empty(4)
    p_ref, pdot_ref, pdd_ref = np.zeros(4), np.zeros(4), np.zeros(4)
    for i in range(4):
        p[i], pdot[i] = out[_K_VALUE + i], out[_K_RATE + i]
    p[0], pdot[0] = wslip[2], wslip[6]  # measured L, Ldot (W-SLIP state)
    p_ref[0], pdot_ref[0], pdd_ref[0] = reference[0], reference[1], reference[2]
    if tilt_task:
        # In flight no wheel torque can tilt the robot: the hips swing the
        # legs instead. The second task becomes the leg tilt theta = phi +
        # gamma(q_c) with the torso pitch phi exogenous (free), tracking the
        # reference's tilt (the landing angle), so its row is +dgamma/dq_c.
        for j in range(4):
            out[_K_JAC + 4 + j] = -out[_K_JAC + 4 + j]
        out[_K_BIAS + 1] = -out[_K_BIAS + 1]
        p[1], pdot[1] = wslip[3], wslip[7]
        p_ref[1], pdot_ref[1] = reference[3], reference[4]
    jac = out[_K_JAC:_K_JAC + 16].reshape(4, 4)
    Hinv = out[_M_HINV:_M_HINV + 16].reshape(4, 4)
    # Eq. (stancecontrolPD); then qdd = H^-1 (tau - G) + D gives
    # J qdd + b - rdd = A tau - c.
    e = np.empty(4)
    for i in range(4):
        out[_Q_RDD + i] = (pdd_ref[i] + params[_P_KP + i] * (p_ref[i] - p[i])
                           + params[_P_KD + i] * (pdot_ref[i] - pdot[i]))
        s = 0.0
        for k in range(4):
            s += Hinv[i, k] * out[_M_G + k]
        e[i] = D[i] - s
    A = out[_Q_A:_Q_A + 16].reshape(4, 4)
    for i in range(4):
        s = 0.0
        for k in range(4):
            s += jac[i, k] * e[k]
            A[i, k] = 0.0
            for m in range(4):
                A[i, k] += jac[i, m] * Hinv[m, k]
        out[_Q_C + i] = out[_Q_RDD + i] - out[_K_BIAS + i] - s
    return _qp_cost_kernel(A, out[_Q_C:_Q_C + 4], params[_P_W:_P_W + 4], params[_P_EPS],
                           out[_Q_H:_Q_H + 16].reshape(4, 4), out[_Q_F:_Q_F + 4])


#: QP exit flags (qp_status): >= 1 is a solution, < 1 a failure.
QP_OK = 1
#: The cost's H is not positive definite (or no active set meets the KKT conditions).
QP_NO_SOLUTION = -1
#: Non-finite QP data or solution.
QP_NOT_FINITE = -100


@njit(cache=True)
def _try_active_set(H, f, limit, code, tau, scale):
    """tau for the active set ``code`` (base 3 per variable: 0 free, 1 at
    -limit, 2 at +limit): the free entries minimise the cost with the others
    fixed; returns whether that tau meets the KKT conditions (free entries
    within the bounds, the fixed ones' multipliers >= 0). Compiled (numba)."""
    n = H.shape[0]
    state = np.empty(n, dtype=np.int64)
    free = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        state[i] = code % 3
        code //= 3
        tau[i] = 0.0 if state[i] == 0 else (-limit if state[i] == 1 else limit)
        if state[i] == 0:
            free[m] = i
            m += 1
    # H_FF tau_F = -(f_F + H_FA tau_A).
    a = np.empty((m, m))
    b = np.empty((m, 1))
    for r in range(m):
        i = free[r]
        rhs = -f[i]
        for j in range(n):
            if state[j] != 0:
                rhs -= H[i, j] * tau[j]
        for c in range(m):
            a[r, c] = H[i, free[c]]
        b[r, 0] = rhs
    _lu_solve_in_place(a, b)
    for r in range(m):
        if not math.isfinite(b[r, 0]):
            return False  # singular: H is not positive definite
        tau[free[r]] = b[r, 0]
    tol = 1e-9 * scale
    for i in range(n):
        if state[i] == 0:
            if abs(tau[i]) > limit * (1.0 + 1e-12):
                return False
        else:
            g = f[i]
            for j in range(n):
                g += H[i, j] * tau[j]
            # At -limit the gradient must be >= 0, at +limit <= 0.
            if (state[i] == 1 and g < -tol) or (state[i] == 2 and g > tol):
                return False
    return True


@njit(INT(MATRIX, VECTOR, FLOAT, OUT_VECTOR), cache=True)
def _box_qp_kernel(H, f, limit, tau):
    """min 1/2 tau^T H tau + f^T tau s.t. |tau_i| <= limit (H positive
    definite, 4 x 4): the exact solution into tau. The 3^4 active sets are
    tried in order of how many bounds they hold (none first: the usual case,
    one linear solve); the first that meets the KKT conditions is the unique
    optimum. Returns QP_OK, or QP_NO_SOLUTION (tau unset) when H is not
    positive definite (its Cholesky factorisation fails; a KKT point need
    not be the minimum then) or no set passes. Compiled (numba)."""
    n = H.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = H[j, j] - np.dot(L[j, :j], L[j, :j])
        if not d > 0.0:
            return QP_NO_SOLUTION
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            L[i, j] = (0.5 * (H[i, j] + H[j, i]) - np.dot(L[i, :j], L[j, :j])) / L[j, j]
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(f[i]))
        for j in range(n):
            scale = max(scale, abs(H[i, j]) * limit)
    total = 3 ** n
    for held in range(n + 1):
        for code in range(total):
            count, c = 0, code
            for _ in range(n):
                count += c % 3 != 0
                c //= 3
            if count == held and _try_active_set(H, f, limit, code, tau, scale):
                for i in range(n):  # exactly on the bounds
                    tau[i] = min(max(tau[i], -limit), limit)
                return QP_OK
    return QP_NO_SOLUTION


@njit(INT(VECTOR, BOOL, FLOAT, OUT_VECTOR, OUT_VECTOR), cache=True)
def _joint_torque_kernel(out, finite, limit, tau, model_rate):
    """The QP of _task_space_kernel's output ``out`` (``finite``: its cost
    is): tau_c into tau and the observer's f = H_c^-1 (tau_c - G_c) into
    model_rate. Returns the exit flag: QP_OK, or a failure (QP_NOT_FINITE,
    QP_NO_SOLUTION), with tau and model_rate unset. Compiled (numba)."""
    if not finite:
        return QP_NOT_FINITE
    H = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            H[i, j] = out[_Q_H + 4 * i + j]
    flag = _box_qp_kernel(H, out[_Q_F:_Q_F + 4], limit, tau)
    if flag != QP_OK:
        return flag
    if not math.isfinite(tau[0] + tau[1] + tau[2] + tau[3]):
        return QP_NOT_FINITE
    for i in range(4):
        acc = 0.0
        for j in range(4):
            acc += out[_M_HINV + 4 * i + j] * (tau[j] - out[_M_G + j])
        model_rate[i] = acc
    return QP_OK


@njit(void(MATRIX, VECTOR, OUT_VECTOR), cache=True)
def _disturbance_share_kernel(share, D_c, out):
    """out = share D_c, the compensated part of the observer's estimate; zero
    if D_c has a non-finite entry (a guard). Compiled (numba)."""
    n = D_c.shape[0]
    for j in range(n):
        if not math.isfinite(D_c[j]):
            out[:] = 0.0
            return
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += share[i, j] * D_c[j]
        out[i] = acc


@njit(void(VECTOR, VECTOR, VECTOR, OUT_VECTOR), cache=True)
def _guard_inputs_kernel(last, x, wslip, out):
    """out = (x, wslip) with each non-finite entry replaced by ``last``'s
    (the last finite inputs). Compiled (numba)."""
    n = x.shape[0]
    for i in range(n):
        out[i] = x[i] if math.isfinite(x[i]) else last[i]
    for i in range(wslip.shape[0]):
        out[n + i] = wslip[i] if math.isfinite(wslip[i]) else last[n + i]


#: The controller's discrete state, as one vector: tau_c, the observer's
#: model rate H_c^-1 (tau_c - G_c), the flight flag, the QP status (exit
#: flag, failures), the flight wheel torques and the wheel rate command; then
#: the last finite plant_state and wslip_state. Held in four groups: the
#: first three (outputs read every tick, as state output ports: no Python
#: call) and the rest (_XD_REST).
_XD_TORQUE = slice(0, 4)
_XD_MODEL_RATE = slice(4, 8)
_XD_FLIGHT = slice(8, 9)
_XD_REST = slice(9, None)
_XD_STATUS = slice(9, 11)
_XD_WHEEL_TORQUE = slice(11, 13)
_XD_WHEEL_COMMAND = slice(13, 15)
_XD_LAST = slice(15, None)
_XD_GROUPS = (_XD_TORQUE, _XD_MODEL_RATE, _XD_FLIGHT, _XD_REST)
#: The reference sample's entries the kernel reads, in its order.
_REFERENCE_FIELDS = np.array([S_LEG_LENGTH, S_LEG_LENGTH_RATE, S_LEG_LENGTH_ACCEL, S_TILT,
                              S_TILT_RATE])


def _in_rest(s: slice) -> slice:
    """An _XD_* slice of the rest group, relative to that group."""
    return slice(s.start - _XD_REST.start, None if s.stop is None else s.stop - _XD_REST.start)


_REST_LAST, _REST_STATUS = _in_rest(_XD_LAST), _in_rest(_XD_STATUS)

#: Choices of TaskSpaceConfig.inertia_model.
INERTIA_MODELS = ("mirror_modes", "joint_diagonal")


@dataclass
class TaskSpaceConfig:
    """Gains and limits of the task-space controller; tasks in TASK_NAMES order."""

    # Controller period [s]; the paper runs its tracking controllers at 500 Hz.
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)
    # Hip/knee torque bound |tau_c| <= torque_limit [N m] (paper: 60 N m).
    torque_limit: float = bounded(60.0, 0.0, None, lo_open=True)
    # K_P of eq. (stancecontrolPD) per task (L, phi, dx, dz) [1/s^2].
    kp: list[float] = field(default_factory=lambda: [900.0, 400.0, 400.0, 400.0])
    # K_D of eq. (stancecontrolPD) per task [1/s].
    kd: list[float] = field(default_factory=lambda: [60.0, 40.0, 40.0, 40.0])
    # Diagonal of Q in eq. (stancetrackwb) per task [m/s^2 or rad/s^2]^-2; with
    # 4 tasks for 4 joints it matters only when a torque bound is active.
    q_weights: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    # Small weight on |tau_c|^2 [1/(N m)^2] that keeps the QP strictly convex
    # near a singular J_t (straight knees).
    torque_regularization: float = bounded(1e-6, 0.0, None)
    # H_c of eq. (wbcmodel): "mirror_modes" (diagonal in the legs' common
    # and differential joint motions, each at its own effective inertia) or
    # "joint_diagonal" (diagonal in the joints, each at its common-mode
    # inertia; the opposed modes are then 15-40x too light). Module doc.
    inertia_model: str = "mirror_modes"
    # Share of the observer's D_c compensated in each mirror mode
    # (hip_common, knee_common, hip_differential, knee_differential), 0 to 1.
    # The differential modes' effective inertia swings from 0.1 to 4 kg m^2
    # with the wheels' contact (and a DOB whose nominal inertia exceeds the
    # true one goes unstable), so by default only the common modes, which
    # carry L and the torso pitch, are compensated.
    disturbance_modes: list[float] = field(default_factory=lambda: [1.0, 1.0, 0.0, 0.0])
    # Flight wheel speed loop gain k_w [N m s/rad].
    wheel_speed_gain: float = bounded(0.2, 0.0, None)
    # Flight wheel torque bound [N m] (the wheel motors' 10 N m).
    wheel_torque_limit: float = bounded(10.0, 0.0, None, lo_open=True)
    # In flight, track the reference's leg tilt with the hips instead of
    # holding the torso pitch (the paper holds the torso; the tilt then
    # follows from the angular momentum).
    flight_tilt_task: bool = False
    # Extension (False = paper): in flight, spin the wheels as reaction wheels
    # so the leg tilt reaches the reference's final tilt at its end (the
    # planned touchdown); module doc, "Flight tilt by the wheels".
    flight_wheel_tilt: bool = False
    # The wheels are back at the ground speed this long before the estimated
    # touchdown [s]: the speed loop (k_w 0.2, 10 N m) returns 40 rad/s in about
    # 15 ms, plus room for the estimate's error (measured at 0.8 m and 1.5 m/s:
    # the wheels spun at 60 rad/s until 60 ms before contact, 4 rad/s off the
    # ground speed at 20 ms before it, 1 rad/s at contact).
    flight_wheel_return_time: float = bounded(0.06, 0.0, 1.0)
    # Largest wheel joint rate the flight wheel tilt may command [rad/s]
    # (the URDF's wheel velocity limit, 60 rad/s).
    flight_wheel_max_rate: float = bounded(60.0, 0.0, None, lo_open=True)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        if self.inertia_model not in INERTIA_MODELS:
            raise ConfigError(f"{prefix}inertia_model: {self.inertia_model!r} is not one of "
                              f"{', '.join(INERTIA_MODELS)}")
        if len(self.disturbance_modes) != len(MODE_NAMES):
            raise ConfigError(f"{prefix}disturbance_modes: needs {len(MODE_NAMES)} entries "
                              f"({', '.join(MODE_NAMES)}), got {len(self.disturbance_modes)}")
        for i, v in enumerate(self.disturbance_modes):
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{prefix}disturbance_modes[{i}]: {v:g} is outside [0, 1]")
        for name in ("kp", "kd", "q_weights"):
            values = getattr(self, name)
            if len(values) != len(TASK_NAMES):
                raise ConfigError(
                    f"{prefix}{name}: needs {len(TASK_NAMES)} entries "
                    f"({', '.join(TASK_NAMES)}), got {len(values)}")
            positive = name == "q_weights"
            for i, v in enumerate(values):
                if not (v > 0.0 if positive else v >= 0.0) or not math.isfinite(v):
                    raise ConfigError(
                        f"{prefix}{name}[{i}]: {v:g} must be "
                        f"{'positive' if positive else 'non-negative'} and finite")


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


@dataclass
class TaskSpaceQp:
    """The reduced QP min 1/2 |A tau - c|_Q^2 + eps/2 |tau|^2, |tau| <= limit."""

    # A = J_t H_c^-1 (4 x 4).
    A: np.ndarray
    # c = rdd - Jdot_t qdot_c - J_t (D_c - H_c^-1 G_c).
    c: np.ndarray
    # diag(Q).
    weights: np.ndarray
    # eps.
    regularization: float
    # The torque bound.
    limit: float
    # The commanded task acceleration rdd of eq. (stancecontrolPD).
    task_accel: np.ndarray
    # The pieces.
    kinematics: TaskKinematics
    model: JointModel
    disturbance: np.ndarray


@dataclass
class FlightTiltModel:
    """The robot's leg tilt in flight with the torso held level (module doc,
    "Flight tilt by the wheels"): H_legs = I(L) thetadot + h(L) Ldot."""

    # I(L) = inertia_0 + inertia_2 L^2 [kg m^2, kg].
    inertia_0: float
    # See inertia_0.
    inertia_2: float
    # c_h = h(L) / I(L), averaged over the sampled leg lengths [1/m].
    extension_coupling: float
    # Spin inertia of one wheel about its axle [kg m^2].
    wheel_inertia: float
    # The sampled leg lengths [m], I(L) and h(L) there (for diagnostics).
    samples: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))

    def inertia(self, L):
        return self.inertia_0 + self.inertia_2 * np.asarray(L) ** 2


def flight_tilt_model(plant, leg_lengths=(0.45, 0.55, 0.65, 0.75, 0.85)) -> FlightTiltModel:
    """I(L), h(L) of the robot in ``plant`` from its kinematics.

    At each leg length (torso upright and level, theta = 0, both legs alike:
    ``twip.leg_joint_angles``) the common hip and knee rates that give a unit
    thetadot (and Ldot = 0), or a unit Ldot (thetadot = 0), with the torso at
    rest, give H about the CoM: I(L) and h(L) (H is linear in the velocities
    and independent of a translation of the whole robot). I_0, I_2 are their
    least-squares fit in L^2 (within 0.5% for Nezha over 0.45-0.85 m).
    """
    instance = nezha_instance(plant)
    ctx = plant.CreateDefaultContext()
    base = plant.GetBodyByName(BASE_BODY, instance)
    joints = [plant.GetJointByName(n, instance) for n in LEG_JOINT_NAMES]
    m_b = [plant.GetBodyByName(n, instance).index() for n in M_B_BODIES]
    wheels = [plant.GetBodyByName(n, instance) for n in WHEEL_BODIES]
    world = plant.world_frame()

    def leg(hip, knee):
        for j in joints:
            j.set_angle(ctx, hip if j.name().endswith("hip") else knee)
        l_vec = (plant.CalcSpatialInertia(ctx, world, m_b).get_com()
                 - 0.5 * sum(plant.EvalBodyPoseInWorld(ctx, w).translation() for w in wheels))
        return np.array([math.hypot(l_vec[0], l_vec[2]), math.atan2(l_vec[0], l_vec[2])])

    def momentum(hip_rate, knee_rate):
        v = np.zeros(plant.num_velocities())
        for j in joints:
            v[j.velocity_start()] = hip_rate if j.name().endswith("hip") else knee_rate
        plant.SetVelocities(ctx, v)
        p_com = plant.CalcCenterOfMassPositionInWorld(ctx, [instance])
        return float(plant.CalcSpatialMomentumInWorldAboutPoint(
            ctx, [instance], p_com).rotational()[1])

    rows = []
    plant.SetFreeBodyPose(ctx, base, RigidTransform())
    for L in leg_lengths:
        hip, knee = leg_joint_angles(plant, L)
        eps = 1e-6
        J = np.column_stack([(leg(hip + eps, knee) - leg(hip - eps, knee)) / (2 * eps),
                             (leg(hip, knee + eps) - leg(hip, knee - eps)) / (2 * eps)])
        leg(hip, knee)
        rates = np.linalg.inv(J)  # columns: joint rates for a unit Ldot, a unit thetadot
        rows.append((L, momentum(*rates[:, 1]), momentum(*rates[:, 0])))
    samples = np.array(rows).T
    A = np.column_stack([np.ones(samples.shape[1]), samples[0] ** 2])
    (I0, I2), *_ = np.linalg.lstsq(A, samples[1], rcond=None)
    joint = plant.GetJointByName(WHEEL_JOINT_NAMES[0], instance)
    wheel = joint.child_body()
    axis = (joint.frame_on_child().CalcPoseInBodyFrame(ctx).rotation().matrix()
            @ np.asarray(joint.revolute_axis()))
    inertia = wheel.CalcSpatialInertiaInBodyFrame(ctx).CalcRotationalInertia().CopyToFullMatrix3()
    return FlightTiltModel(inertia_0=float(I0), inertia_2=float(I2),
                           extension_coupling=float(np.mean(samples[2] / samples[1])),
                           wheel_inertia=float(axis @ inertia @ axis), samples=samples)


def _task_kinematics_of(out) -> TaskKinematics:
    """The TaskKinematics in _task_space_kernel's output."""
    return TaskKinematics(value=out[_K_VALUE:_K_VALUE + 4], rate=out[_K_RATE:_K_RATE + 4],
                          jacobian=out[_K_JAC:_K_JAC + 16].reshape(4, 4),
                          bias=out[_K_BIAS:_K_BIAS + 4])


def _joint_model_of(out) -> JointModel:
    """The JointModel in _task_space_kernel's output."""
    return JointModel(inertia=out[_M_H:_M_H + 16].reshape(4, 4),
                      inertia_inverse=out[_M_HINV:_M_HINV + 16].reshape(4, 4),
                      mode_inertia=out[_M_MODE:_M_MODE + 4], gravity=out[_M_G:_M_G + 4])


class TaskSpaceController(LeafSystem):
    """Hip/knee torques from the task-space QP of eq. (stancetrackwb), 500 Hz.

    .. pydrake_system::

        name: TaskSpaceController
        input_ports:
        - plant_state
        - wslip_state
        - reference
        - upper_body_disturbance (optional)
        - stance_wheel_torque (optional)
        - safe_mode (optional)
        output_ports:
        - joint_torque
        - observer_measured
        - observer_model_rate
        - qp_status
        - wheel_torque
        - wheel_speed_command
        - flight_mode

    Inputs: ``plant_state`` (25) the station's ``state``; ``wslip_state`` (8)
    from :class:`~wslip_drake.projection.StateProjection`; ``reference`` a
    :class:`~wslip_drake.control.references.TrackingReference` (abstract);
    ``upper_body_disturbance`` (4) D_c from the upper-body observer (zero if
    unconnected); ``stance_wheel_torque`` (2) the stance wheel torques
    (left, right) passed to ``wheel_torque`` in stance (zero if unconnected);
    ``safe_mode`` (1) nonzero = the safe balance mode (module docstring).

    Outputs: ``joint_torque`` (4) tau_c (left_hip, left_knee, right_hip,
    right_knee) [N m]; ``observer_measured`` (4) qdot_c and
    ``observer_model_rate`` (4) H_c^-1 (tau_c - G_c), the upper-body
    observer's y and f (eq. dob); ``qp_status`` (2) (exit flag of the
    latest solve, :data:`QP_OK` is a solution, :data:`QP_NOT_FINITE` for non-finite
    data or solution; number of failed solves so far);
    ``wheel_torque`` (2) (left, right) [N m]: stance pass-through or the
    flight speed loop; ``wheel_speed_command`` (2) the flight wheel joint
    rates [rad/s] (computed in both modes); ``flight_mode`` (1) 1 in flight
    (e.g. the observers' freeze input).

    On a failed solve (exit flag < 1, or a non-finite solution) the
    torques are the unconstrained least-squares solution clipped to the
    bounds (G_c or zero if the QP data is not finite), the flag is kept and
    the counter grows.
    """

    def __init__(self, plant, config: TaskSpaceConfig | None = None):
        """``plant`` is the station's finalized plant; the controller uses
        its own default (nominal) context as the model."""
        super().__init__()
        config = config or TaskSpaceConfig()
        config.validate()
        self._config = config
        self._plant = plant
        self._instance = nezha_instance(plant)
        self._ctx = plant.CreateDefaultContext()
        ctx = self._ctx

        def body(name):
            return plant.GetBodyByName(name, self._instance)

        self._torso_frame = body(BASE_BODY).body_frame()
        if plant.num_positions() != plant.num_positions(self._instance):
            raise ValueError("TaskSpaceController: the plant must hold only the robot's "
                             "degrees of freedom (plant_state indices are the plant's)")
        joints = [plant.GetJointByName(n, self._instance) for n in LEG_JOINT_NAMES]
        self._v_idx = np.array([j.velocity_start() for j in joints])
        self._wheel_v_idx = np.array(
            [plant.GetJointByName(n, self._instance).velocity_start() for n in WHEEL_JOINT_NAMES])
        self._nq = plant.num_positions()
        self._wheel_bodies = [body(n) for n in WHEEL_BODIES]
        # The closed-form kinematics of the legs (checked against this plant).
        self._legs = LegKinematics(plant)
        self._m_b = self._legs.m_b
        torso = body(BASE_BODY)
        self._torso_mass = torso.get_mass(ctx)
        self._torso_com = torso.CalcCenterOfMassInBodyFrame(ctx)  # from the hip-axis midpoint
        self._hip_rows = [LEG_JOINT_NAMES.index(n) for n in ("left_hip", "right_hip")]
        self._total_mass = plant.CalcTotalMass(ctx, [self._instance])
        self._gravity = float(np.linalg.norm(plant.gravity_field().gravity_vector()))
        # Precomputed indices and per-call scratch (overwritten every call).
        self._wheel_rows = self._nq + self._wheel_v_idx
        w0 = torso.floating_velocities_start_in_v()
        self._w_cols = slice(w0, w0 + 3)  # w_WB's columns in v
        self._vb_cols = slice(w0 + 3, w0 + 6)  # v_WBo's
        nv = plant.num_velocities()
        # Right-hand side of the flight mass-matrix solve: S^T (the joints'
        # unit columns).
        self._rhs_flight = np.zeros((nv, 4), order="F")
        self._rhs_flight[self._v_idx, np.arange(4)] = 1.0
        # The stance KKT system [[M', J'^T], [J', 0]] [X; Lambda] = [S^T; 0]
        # in base coordinates expressed in T (see _joint_model): its right-
        # hand side, and J' with its constant entries (v_T: the identity).
        self._kkt_rhs = np.zeros((nv + 5, 4), order="F")
        self._kkt_rhs[:nv] = self._rhs_flight
        self._J_axles = np.zeros((5, nv))  # (the wheel columns stay zero)
        b = self._vb_cols.start
        self._J_axles[[0, 1, 2, 3, 4], [b, b + 1, b + 2, b, b + 2]] = 1.0
        self._base_to_T = np.eye(nv)  # blockdiag(R_WB, R_WB, I), written each tick
        self._kkt = np.zeros((nv + 5, nv + 5), order="F")  # written each tick
        # F_z of each wheel in the stance gravity model: m g / 2.
        self._half_weight = 0.5 * self._total_mass * self._gravity

        # The flight tilt model (only used with flight_wheel_tilt).
        self._tilt_model = flight_tilt_model(plant) if config.flight_wheel_tilt else None

        # Weights and gains.
        self._kp = np.asarray(config.kp, dtype=float)
        self._kd = np.asarray(config.kd, dtype=float)
        self._w = np.asarray(config.q_weights, dtype=float)
        self._w.flags.writeable = False  # (shared by every TaskSpaceQp)
        self._no_disturbance = np.zeros(4)
        self._no_disturbance.flags.writeable = False
        self._limit = config.torque_limit
        # D_c -> the part that is compensated (mirror-mode projection).
        self._D_share = (_MODES * np.asarray(config.disturbance_modes, dtype=float)) @ _MODES.T
        # The kernel's parameters (layouts _I_* and _P_*).
        self._ints = np.array([config.inertia_model == "mirror_modes", self._nq,
                               self._w_cols.start, self._vb_cols.start, *self._v_idx,
                               *self._hip_rows], dtype=np.int64)
        self._params = np.array([*self._kp, *self._kd, *self._w, config.torque_regularization,
                                 *self._torso_com, self._torso_mass, self._gravity,
                                 self._half_weight, WHEEL_RADIUS])
        assert len(self._ints) == _N_INTS and len(self._params) == _N_PARAMS

        # The QP's cost (SolveQp's scratch; the kernel writes it each tick).
        self._qp_H = np.eye(4)
        self._qp_f = np.zeros(4)

        # Ports.
        n_state = plant.num_multibody_states(self._instance)
        self._plant_state = self.DeclareVectorInputPort("plant_state", n_state)
        self._wslip_state = self.DeclareVectorInputPort("wslip_state", 8)
        standing_L = self.CalcTaskKinematics(
            plant.GetPositionsAndVelocities(ctx, self._instance)).value[0]
        self._reference = self.DeclareAbstractInputPort(
            "reference", AbstractValue.Make(constant_reference(leg_length=standing_L)))
        self._disturbance = self.DeclareVectorInputPort("upper_body_disturbance", 4)
        self._stance_wheel = self.DeclareVectorInputPort("stance_wheel_torque", 2)
        self._safe_mode = self.DeclareVectorInputPort("safe_mode", 1)
        self._standing_L = float(standing_L)

        # The discrete state (the _XD_* layout, in the four groups of
        # _XD_GROUPS): tau_c (4), the model rate (4), the flight flag, the QP
        # status (exit flag, failures), the flight wheel torque (2) and
        # command (2), and the last finite plant_state and wslip_state (the
        # guards), from the default (standing) state: at rest, L the standing
        # leg length.
        self._n_plant_state = n_state
        standing_wslip = np.zeros(8)
        standing_wslip[[1, 2]] = WHEEL_RADIUS, standing_L
        initial = np.concatenate([
            np.zeros(_XD_LAST.start),
            plant.GetPositionsAndVelocities(ctx, self._instance), standing_wslip])
        self._xd_groups = tuple((self.DeclareDiscreteState(initial[part]), part)
                                for part in _XD_GROUPS)
        (torque, _), (model_rate, _), (flight, _), (self._xd_rest, _) = self._xd_groups
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

        rest = {self.discrete_state_ticket(self._xd_rest)}
        self._joint_torque = self.DeclareStateOutputPort("joint_torque", torque)
        self._observer_measured = self.DeclareVectorOutputPort(
            "observer_measured", BasicVector(4), self._calc_observer_measured,
            prerequisites_of_calc={self.input_port_ticket(self._plant_state.get_index())})
        self._observer_model_rate = self.DeclareStateOutputPort("observer_model_rate", model_rate)
        self._qp_status = self.DeclareVectorOutputPort(
            "qp_status", BasicVector(2), self._make_copy(_XD_STATUS),
            prerequisites_of_calc=rest)
        self._wheel_torque = self.DeclareVectorOutputPort(
            "wheel_torque", BasicVector(2), self._calc_wheel_torque,
            prerequisites_of_calc={
                self.discrete_state_ticket(flight), self.discrete_state_ticket(self._xd_rest),
                self.input_port_ticket(self._stance_wheel.get_index())})
        self._wheel_speed_command = self.DeclareVectorOutputPort(
            "wheel_speed_command", BasicVector(2), self._make_copy(_XD_WHEEL_COMMAND),
            prerequisites_of_calc=rest)
        self._flight_mode = self.DeclareStateOutputPort("flight_mode", flight)

    # ------------------------------------------------------------------
    # Port getters.

    def config(self) -> TaskSpaceConfig:
        return self._config

    def get_plant_state_input_port(self):
        return self._plant_state

    def get_wslip_state_input_port(self):
        return self._wslip_state

    def get_reference_input_port(self):
        return self._reference

    def get_upper_body_disturbance_input_port(self):
        return self._disturbance

    def get_stance_wheel_torque_input_port(self):
        return self._stance_wheel

    def get_safe_mode_input_port(self):
        return self._safe_mode

    def get_joint_torque_output_port(self):
        return self._joint_torque

    def get_observer_measured_output_port(self):
        return self._observer_measured

    def get_observer_model_rate_output_port(self):
        return self._observer_model_rate

    def get_qp_status_output_port(self):
        return self._qp_status

    def get_wheel_torque_output_port(self):
        return self._wheel_torque

    def get_wheel_speed_command_output_port(self):
        return self._wheel_speed_command

    def get_flight_mode_output_port(self):
        return self._flight_mode

    # ------------------------------------------------------------------
    # Model pieces (public for tests and diagnostics).

    def _set_scratch(self, plant_state) -> None:
        self._plant.SetPositionsAndVelocities(self._ctx, self._instance, plant_state)

    def CalcTaskKinematics(self, plant_state) -> TaskKinematics:
        """p, pdot, J_t and Jdot_t qdot_c at ``plant_state`` (see the module doc).

        Here L and Ldot are computed from the kinematics (the controller's PD
        uses the ``wslip_state`` input's values of the same quantities).
        """
        return self._kinematics_and_model(plant_state, ControlMode.STANCE)[0]

    def _run_kernel(self, x, wslip, mode: ControlMode, tilt_task: bool, reference, D):
        """_task_space_kernel at the plant state x (the scratch context is set
        to x); returns its output and whether the QP's cost is finite."""
        self._set_scratch(x)
        out = np.empty(_N_KERNEL)
        finite = _task_space_kernel(
            x, wslip, self._plant.CalcMassMatrix(self._ctx), mode == ControlMode.STANCE,
            tilt_task, reference, D, self._legs.rows, self._legs.geometry, self._ints,
            self._params, self._base_to_T, self._J_axles, self._kkt, self._kkt_rhs,
            self._rhs_flight, np.empty(N_OUT), out)
        return out, finite

    def _kinematics_and_model(self, plant_state, mode: ControlMode):
        plant_state = np.asarray(plant_state, dtype=float)
        out, _ = self._run_kernel(plant_state, np.zeros(8), mode, False, np.zeros(5),
                                  self._no_disturbance)
        return _task_kinematics_of(out), _joint_model_of(out)

    def CalcJointModel(self, plant_state, mode: ControlMode = ControlMode.STANCE) -> JointModel:
        """H_c and G_c of eq. (wbcmodel) at ``plant_state`` (see the module doc)."""
        return self._kinematics_and_model(plant_state, mode)[1]

    def CalcQp(self, context) -> TaskSpaceQp:
        """The reduced QP for the inputs in ``context`` (this system's context)."""
        out, _, D = self._calc_qp(context, self._plant_state.Eval(context),
                                  self._wslip_state.Eval(context), self._reference.Eval(context))
        return TaskSpaceQp(A=out[_Q_A:_Q_A + 16].reshape(4, 4), c=out[_Q_C:_Q_C + 4],
                           weights=self._w, regularization=self._config.torque_regularization,
                           limit=self._limit, task_accel=out[_Q_RDD:_Q_RDD + 4],
                           kinematics=_task_kinematics_of(out), model=_joint_model_of(out),
                           disturbance=D)

    def _calc_qp(self, context, x, wslip, reference: TrackingReference):
        # x, wslip, reference: this system's inputs in context. Returns the
        # kernel's output, whether the QP's cost is finite, and the D_c share
        # used. Sets the scratch context to x.
        mode = reference.mode
        stance = mode == ControlMode.STANCE
        tilt_task = not stance and self._config.flight_tilt_task
        # The kernel's reference: (L*, Ldot*, Lddot*, theta*, thetadot*), the
        # tilt only for the flight tilt task.
        values = reference.sample_values(context.get_time())[_REFERENCE_FIELDS]
        if not tilt_task:
            values[3:] = 0.0
        if not math.isfinite(values[0] + values[1] + values[2]):  # (a guard)
            values[:3] = self._standing_L, 0.0, 0.0
        # D_c (its compensated modes) in stance only: the observer holds its
        # stance estimate through a flight, where it does not apply. Not in
        # the safe mode, and a non-finite estimate counts as zero.
        D = self._no_disturbance
        if stance and self._disturbance.HasValue(context) and not self._safe(context):
            D = np.empty(4)
            _disturbance_share_kernel(self._D_share, self._disturbance.Eval(context), D)
        out, finite = self._run_kernel(x, wslip, mode, tilt_task, values, D)
        return out, finite, D

    def SolveQp(self, qp: TaskSpaceQp) -> tuple[np.ndarray, int, bool]:
        """Solves ``qp`` (``_box_qp_kernel``).

        Returns (tau_c, exit flag, ok); when not ok, tau_c is the clipped
        unconstrained solution (G_c, or zero, if the data is not finite).
        """
        finite = _qp_cost_kernel(np.ascontiguousarray(qp.A, dtype=float),
                                 np.ascontiguousarray(qp.c, dtype=float),
                                 np.ascontiguousarray(qp.weights, dtype=float),
                                 float(qp.regularization), self._qp_H, self._qp_f)
        return self._solve(self._qp_H, self._qp_f, finite, qp.limit, qp.model.gravity)

    def _solve(self, H, f, finite: bool, limit: float, gravity) -> tuple[np.ndarray, int, bool]:
        """The QP of the cost (H, f) with the bounds +-limit (see SolveQp)."""
        flag, tau = QP_NOT_FINITE, np.empty(4)
        if finite:
            flag = _box_qp_kernel(H, f, limit, tau)
            if not math.isfinite(tau.sum()):
                flag = QP_NOT_FINITE
        ok = flag >= QP_OK
        if not ok:
            tau = self._fallback(H, f, finite, limit, gravity)
        return tau, int(flag), bool(ok)

    @staticmethod
    def _fallback(H, f, finite: bool, limit: float, gravity) -> np.ndarray:
        """A failed solve's torques: the unconstrained solution clipped to the
        bounds (G_c if the cost is not finite, zero if neither is)."""
        tau = (np.linalg.lstsq(H, -f, rcond=None)[0] if finite else np.array(gravity, dtype=float))
        if not np.all(np.isfinite(tau)):
            tau = np.zeros(4)
        return np.clip(tau, -limit, limit)

    # ------------------------------------------------------------------
    # Events and outputs.

    def _safe(self, context) -> bool:
        return self._safe_mode.HasValue(context) and self._safe_mode.Eval(context)[0] != 0.0

    def _update(self, context, discrete_state):
        # Each input is evaluated once per tick.
        old = context.get_discrete_state(self._xd_rest).get_value()  # (only the rest is read)
        new = np.empty(_XD_REST.start + len(old))
        # Guards: each non-finite input entry is replaced by the last finite one.
        last = new[_XD_LAST]
        _guard_inputs_kernel(old[_REST_LAST], self._plant_state.Eval(context),
                             self._wslip_state.Eval(context), last)
        x, wslip = last[:self._n_plant_state], last[self._n_plant_state:]
        reference = self._reference.Eval(context)
        out, finite, _ = self._calc_qp(context, x, wslip, reference)
        flag = _joint_torque_kernel(out, finite, self._limit, new[_XD_TORQUE],
                                    new[_XD_MODEL_RATE])
        if flag < QP_OK:
            H, gravity = out[_Q_H:_Q_H + 16].reshape(4, 4), out[_M_G:_M_G + 4]
            tau = self._fallback(H, out[_Q_F:_Q_F + 4], finite, self._limit, gravity)
            new[_XD_TORQUE] = tau
            new[_XD_MODEL_RATE] = out[_M_HINV:_M_HINV + 16].reshape(4, 4) @ (tau - gravity)
        new[_XD_STATUS] = flag, old[_REST_STATUS][1] + (0.0 if flag >= QP_OK else 1.0)
        flight = reference.mode == ControlMode.FLIGHT
        # (The scratch context holds x since _calc_qp.)
        command, rate = out[_W_COMMAND:_W_COMMAND + 2], x[self._wheel_rows]
        if flight:
            c = self._config
            if self._tilt_model is not None and not self._safe(context):
                command = command + self.CalcFlightWheelTiltOffset(
                    context.get_time(), reference, x, wslip, command)
            wheel = np.clip(c.wheel_speed_gain * (command - rate),
                            -c.wheel_torque_limit, c.wheel_torque_limit)
            if not math.isfinite(wheel[0] + wheel[1]):  # (a guard)
                wheel[:] = 0.0
            new[_XD_WHEEL_TORQUE] = wheel
        else:
            new[_XD_WHEEL_TORQUE] = 0.0
        new[_XD_FLIGHT] = 1.0 if flight else 0.0
        new[_XD_WHEEL_COMMAND] = command
        for index, part in self._xd_groups:
            discrete_state.set_value(index, new[part])  # (one binding call per group)
        return EventStatus.Succeeded()

    def CalcFlightWheelTiltOffset(self, t: float, reference: TrackingReference, plant_state,
                                  wslip_state, rolling_command) -> np.ndarray:
        """The wheel joint-rate offsets (left, right) [rad/s] of the flight
        wheel tilt law at time ``t`` (module doc, "Flight tilt by the wheels");
        ``rolling_command`` holds the joint rates at the ground speed. The
        scratch context must hold ``plant_state``."""
        model, c = self._tilt_model, self._config
        if model is None:
            return np.zeros(2)
        plant, ctx = self._plant, self._ctx
        L, theta = float(wslip_state[2]), float(wslip_state[3])
        # Touchdown: the plan's, or sooner if the CoM's ballistic fall brings
        # the axle down first. (The template's CoM sits lower in the robot
        # than the whole-body CoM: measured, the robot touched down 60 ms
        # before the plan at 1.0 m and 0.5 m/s.) The CoM must fall by the
        # axle's height above the terrain less the rise of the axle below the
        # CoM as the leg goes to its touchdown length (template share m_b / M).
        t_td = reference.t_end
        L_td = float(reference.leg_length.value(t_td)[0, 0])
        p_com = plant.CalcCenterOfMassPositionInWorld(ctx, [self._instance])
        czd = float(plant.CalcCenterOfMassTranslationalVelocityInWorld(
            ctx, [self._instance])[2])
        drop = (float(wslip_state[1]) - WHEEL_RADIUS
                - self._m_b / self._total_mass * (L_td - L) * math.cos(theta))
        g = self._gravity
        fall = (czd + math.sqrt(czd * czd + 2.0 * g * drop)) / g if drop > 0.0 else 0.0
        t_td = min(t_td, t + fall)
        t_hold = t_td - c.flight_wheel_return_time
        if t >= t_hold:
            return np.zeros(2)
        R_WB = plant.EvalBodyPoseInWorld(ctx, self._torso_frame.body()).rotation().matrix()
        psi = math.atan2(R_WB[1, 0], R_WB[0, 0])
        y_h = np.array([-math.sin(psi), math.cos(psi), 0.0])  # heading frame's y
        H = float(plant.CalcSpatialMomentumInWorldAboutPoint(
            ctx, [self._instance], p_com).rotational() @ y_h)
        # Each wheel joint's spin momentum about y_h per rad/s.
        share = np.array([model.wheel_inertia * float(
            plant.EvalBodyPoseInWorld(ctx, w).rotation().matrix()[:, 1] @ y_h)
            for w in self._wheel_bodies])
        # The legs' momentum with the wheels at the ground speed.
        H_free = H - float(share @ rolling_command)

        def inverse_inertia_integral(t_a, t_b, n=12):
            if t_b <= t_a:
                return 0.0
            tau = t_a + (np.arange(n) + 0.5) * (t_b - t_a) / n
            L_ref = np.array([reference.leg_length.value(ti)[0, 0] for ti in tau])
            return float(np.sum(1.0 / model.inertia(L_ref))) * (t_b - t_a) / n

        theta_td = (theta + H_free * inverse_inertia_integral(t, t_td)
                    - model.extension_coupling * (L_td - L))
        error = theta_td - float(reference.tilt.value(t_td)[0, 0])
        hold = inverse_inertia_integral(t, t_hold)
        if hold <= 0.0 or float(np.sum(share)) == 0.0:
            return np.zeros(2)
        offset = error / hold / float(np.sum(share))  # the same joint-rate offset on both
        limit = c.flight_wheel_max_rate
        lo = float(np.max(-limit - rolling_command))
        hi = float(np.min(limit - rolling_command))
        return np.full(2, min(max(offset, lo), hi) if lo <= hi else 0.0)

    def _make_copy(self, s: slice):
        """An output's calc: the _XD_* slice ``s`` of the rest group."""
        part = _in_rest(s)

        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._xd_rest).get_value()[part])
        return calc

    def _calc_observer_measured(self, context, output):
        output.SetFromVector(self._plant_state.Eval(context)[self._nq + self._v_idx])

    def _calc_wheel_torque(self, context, output):
        flight_group = self._xd_groups[2][0]
        if context.get_discrete_state(flight_group).get_value()[0] > 0.5:
            rest = context.get_discrete_state(self._xd_rest).get_value()
            output.SetFromVector(rest[_in_rest(_XD_WHEEL_TORQUE)])
        elif self._stance_wheel.HasValue(context):
            output.SetFromVector(self._stance_wheel.Eval(context))
        else:
            output.SetFromVector(np.zeros(2))


@njit(void(VECTOR, VECTOR, INDICES, INDICES, OUT_VECTOR), cache=True)
def _mux_kernel(joint, wheel, joint_rows, wheel_rows, u):
    """u[joint_rows] = joint, u[wheel_rows] = wheel, each non-finite entry
    zero (ActuationMux's guard). Compiled (numba)."""
    for i in range(joint.shape[0]):
        u[joint_rows[i]] = joint[i] if math.isfinite(joint[i]) else 0.0
    for i in range(wheel.shape[0]):
        u[wheel_rows[i]] = wheel[i] if math.isfinite(wheel[i]) else 0.0


class ActuationMux(LeafSystem):
    """Joint torques (4) + wheel torques (2) -> the station's ``actuation`` (6).

    .. pydrake_system::

        name: ActuationMux
        input_ports:
        - joint_torque
        - wheel_torque
        output_ports:
        - actuation

    ``joint_torque`` is (left_hip, left_knee, right_hip, right_knee),
    ``wheel_torque`` (left_wheel, right_wheel); ``actuation`` is in
    :data:`~wslip_drake.station.ACTUATOR_NAMES` order. No clipping (the
    plant clamps to the effort limits). Direct feedthrough. A last guard: a
    non-finite entry (which the controllers never output) becomes zero, so
    no NaN ever reaches the plant.
    """

    def __init__(self):
        super().__init__()
        self._joint = self.DeclareVectorInputPort("joint_torque", 4)
        self._wheel = self.DeclareVectorInputPort("wheel_torque", 2)
        self._joint_rows = np.array([ACTUATOR_NAMES.index(n) for n in LEG_JOINT_NAMES],
                                    dtype=np.int64)
        self._wheel_rows = np.array([ACTUATOR_NAMES.index(n) for n in WHEEL_JOINT_NAMES],
                                    dtype=np.int64)
        self._u = np.zeros(len(ACTUATOR_NAMES))
        assert sorted([*self._joint_rows, *self._wheel_rows]) == list(range(len(ACTUATOR_NAMES)))
        self._actuation = self.DeclareVectorOutputPort(
            "actuation", BasicVector(len(ACTUATOR_NAMES)), self._calc,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_joint_torque_input_port(self):
        return self._joint

    def get_wheel_torque_input_port(self):
        return self._wheel

    def get_actuation_output_port(self):
        return self._actuation

    def _calc(self, context, output):
        u = self._u  # scratch, every entry overwritten (SetFromVector copies)
        _mux_kernel(self._joint.Eval(context), self._wheel.Eval(context), self._joint_rows,
                    self._wheel_rows, u)
        output.SetFromVector(u)
