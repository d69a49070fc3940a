"""One tick of the task-space controller, compiled: the task kinematics, the
joint model, the QP's cost and the flight wheel-rate command into one flat
vector (:data:`TICK`), then the QP's torques and the observer's model rate.
The formulas: :mod:`.joint_model` and :mod:`.controller`.
"""

import math

import numpy as np
from numba import njit, void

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
    FlatLayout,
)
from wslip_drake.control.task_space.box_qp import (
    QP_NOT_FINITE,
    QP_OK,
    box_qp_kernel,
    qp_cost_kernel,
)
from wslip_drake.control.task_space.joint_model import (
    _K_BIAS,
    _K_JAC,
    _K_RATE,
    _K_VALUE,
    _M_G,
    _M_HINV,
    _P_EPS,
    _P_KD,
    _P_KP,
    _P_RADIUS,
    _P_W,
    MODEL_BLOCKS,
    joint_model_kernel,
    task_kinematics_kernel,
)
from wslip_drake.leg_kinematics import COM_V, SPIN, leg_kinematics_kernel

#: The tick's flat output: the task kinematics and joint model, then the QP
#: A (4 x 4), c (4), rdd (4) and its cost H = A^T Q A + eps I (4 x 4), f =
#: -(Q A)^T c (4); then the flight wheel joint-rate command (2).
TICK = FlatLayout(*MODEL_BLOCKS, ("qp_A", (4, 4)), ("qp_c", 4), ("task_accel", 4),
                  ("qp_H", (4, 4)), ("qp_f", 4), ("wheel_command", 2))
_Q_A, _Q_C, _Q_RDD, _Q_H, _Q_F, _W_COMMAND, _N_TICK = TICK.offsets(
    "qp_A", "qp_c", "task_accel", "qp_H", "qp_f", "wheel_command")


@njit(BOOL(VECTOR, VECTOR, MATRIX_F, BOOL, BOOL, VECTOR, VECTOR, INDICES, VECTOR, INDICES, VECTOR,
           OUT_MATRIX, OUT_MATRIX, OUT_MATRIX_F, MATRIX_F, MATRIX_F, OUT_VECTOR, OUT_VECTOR),
      cache=True)
def task_space_kernel(x, wslip, M, stance, tilt_task, reference, D, leg_rows, leg_geometry,
                       ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, legs, out):
    """One tick's task kinematics, joint model and QP into ``out`` (layout
    above); returns whether the QP's cost is finite. x: plant state; wslip:
    the W-SLIP state (its L, theta and rates replace the kinematic ones);
    M: the mass matrix at x; reference: (L*, L*', L*'', theta*, theta*')
    (the tilt only with ``tilt_task``); D: the compensated D_c; legs:
    scratch for the leg kinematics."""
    leg_kinematics_kernel(x, leg_rows, leg_geometry, legs)
    task_kinematics_kernel(x, legs, ints, out)
    # The flight wheel joint-rate command: a wheel meets the ground at its
    # speed when its spin about its axle in world is omega* = c_xdot / r; the
    # joint rate is that minus the shank's spin about the same axis.
    psi = math.atan2(legs[3], legs[0])
    omega = (legs[COM_V] * math.cos(psi) + legs[COM_V + 1] * math.sin(psi)) / params[_P_RADIUS]
    out[_W_COMMAND], out[_W_COMMAND + 1] = omega - legs[SPIN], omega - legs[SPIN + 1]
    joint_model_kernel(M, legs, stance, ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, out)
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
    return qp_cost_kernel(A, out[_Q_C:_Q_C + 4], params[_P_W:_P_W + 4], params[_P_EPS],
                           out[_Q_H:_Q_H + 16].reshape(4, 4), out[_Q_F:_Q_F + 4])



@njit(INT(VECTOR, BOOL, FLOAT, OUT_VECTOR, OUT_VECTOR), cache=True)
def joint_torque_kernel(out, finite, limit, tau, model_rate):
    """The QP of task_space_kernel's output ``out`` (``finite``: its cost
    is): tau_c into tau and the observer's f = H_c^-1 (tau_c - G_c) into
    model_rate. Returns the exit flag: QP_OK, or a failure (QP_NOT_FINITE,
    QP_NO_SOLUTION), with tau and model_rate unset. Compiled (numba)."""
    if not finite:
        return QP_NOT_FINITE
    H = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            H[i, j] = out[_Q_H + 4 * i + j]
    flag = box_qp_kernel(H, out[_Q_F:_Q_F + 4], limit, tau)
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
def disturbance_share_kernel(share, D_c, out):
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
def guard_inputs_kernel(last, x, wslip, out):
    """out = (x, wslip) with each non-finite entry replaced by ``last``'s
    (the last finite inputs). Compiled (numba)."""
    n = x.shape[0]
    for i in range(n):
        out[i] = x[i] if math.isfinite(x[i]) else last[i]
    for i in range(wslip.shape[0]):
        out[n + i] = wslip[i] if math.isfinite(wslip[i]) else last[n + i]


