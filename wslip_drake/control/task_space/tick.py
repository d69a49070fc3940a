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
    _M_H,
    _M_HINV,
    _M_MODE,
    _N_MODEL,
    _P_EPS,
    _P_KD,
    _P_KP,
    _P_RADIUS,
    _P_W,
    MODEL_BLOCKS,
    joint_model_kernel,
    task_kinematics_kernel,
)
from wslip_drake.leg_kinematics import leg_kinematics_kernel, leg_views
from wslip_drake.linalg import block, matmul, matvec

#: The tick's flat output: the task kinematics and joint model, then the QP
#: A (4 x 4), c (4), rdd (4) and its cost H = A^T Q A + eps I (4 x 4), f =
#: -(Q A)^T c (4); then the flight wheel joint-rate command (2).
TICK = FlatLayout(*MODEL_BLOCKS, ("qp_A", (4, 4)), ("qp_c", 4), ("task_accel", 4),
                  ("qp_H", (4, 4)), ("qp_f", 4), ("wheel_command", 2))
_Q_A, _Q_C, _Q_RDD, _Q_H, _Q_F, _W_COMMAND, _N_TICK = TICK.offsets(
    "qp_A", "qp_c", "task_accel", "qp_H", "qp_f", "wheel_command")


@njit(BOOL(VECTOR, VECTOR, MATRIX_F, VECTOR, BOOL, BOOL, VECTOR, VECTOR, INDICES, VECTOR, INDICES,
           VECTOR, OUT_MATRIX, OUT_MATRIX, OUT_MATRIX_F, MATRIX_F, MATRIX_F, OUT_VECTOR,
           OUT_VECTOR),
      cache=True)
def task_space_kernel(x, wslip, M, h, stance, tilt_task, reference, D, leg_rows, leg_geometry,
                       ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, legs, out):
    """One tick's task kinematics, joint model and QP into ``out`` (layout
    above); returns whether the QP's cost is finite. x: plant state; wslip:
    the W-SLIP state (its L, theta and rates replace the kinematic ones);
    M: the mass matrix at x; h = C(q, v) v - tau_g(q) there;
    reference: (L*, L*', L*'', theta*, theta*')
    (the tilt only with ``tilt_task``); D: the compensated D_c; legs:
    scratch for the leg kinematics."""
    leg_kinematics_kernel(x, leg_rows, leg_geometry, legs)
    task_kinematics_kernel(x, legs, ints, out)
    _, _, _, _, _, _, _, _, _, _, shank_spin = leg_views(legs)
    # The flight wheel joint-rate command: a wheel meets the ground without
    # slip when its spin about its axle in world is omega* = xdot / r, xdot
    # the axles' forward speed (not the CoM's: a turning leg moves the axles
    # relative to it); the joint rate is that minus the shank's spin.
    omega = wslip[4] / params[_P_RADIUS]
    out[_W_COMMAND], out[_W_COMMAND + 1] = omega - shank_spin[0], omega - shank_spin[1]
    joint_model_kernel(x, M, h, legs, stance, ints, params, Tb, J, kkt, kkt_rhs, rhs_flight, out)
    jac, bias = out[_K_JAC:_K_BIAS].reshape(4, 4), out[_K_BIAS:_M_H]
    Hinv, G = out[_M_HINV:_M_MODE].reshape(4, 4), out[_M_G:_N_MODEL]
    # The task vector p, measured: L and Ldot from the W-SLIP state.
    p, pdot = out[_K_VALUE:_K_RATE].copy(), out[_K_RATE:_K_JAC].copy()
    p[0], pdot[0] = wslip[2], wslip[6]
    p_ref, pdot_ref, pdd_ref = np.zeros(4), np.zeros(4), np.zeros(4)
    p_ref[0], pdot_ref[0], pdd_ref[0] = reference[0], reference[1], reference[2]
    if tilt_task:
        # In flight no wheel torque can tilt the robot: the hips swing the
        # legs instead. The second task becomes the leg tilt theta = phi +
        # gamma(q_c) with the torso pitch phi exogenous (free), tracking the
        # reference's tilt (the landing angle), so its row is +dgamma/dq_c.
        jac[1, :] = -jac[1, :]
        bias[1] = -bias[1]
        p[1], pdot[1] = wslip[3], wslip[7]
        p_ref[1], pdot_ref[1] = reference[3], reference[4]
    # rdd = pdd* + K_P (p* - p) + K_D (pdot* - pdot), eq. (stancecontrolPD).
    rdd, kp, kd = out[_Q_RDD:_Q_H], params[_P_KP:_P_KD], params[_P_KD:_P_W]
    for i in range(4):
        rdd[i] = pdd_ref[i] + kp[i] * (p_ref[i] - p[i]) + kd[i] * (pdot_ref[i] - pdot[i])
    # qdd = H^-1 (tau - G) + D gives J qdd + b - rdd = A tau - c with
    # A = J H^-1 and c = rdd - b - J (D - H^-1 G).
    A = out[_Q_A:_Q_C].reshape(4, 4)
    A[:, :] = matmul(jac, Hinv)
    HG = matvec(Hinv, G)
    for i in range(4):
        HG[i] = D[i] - HG[i]  # (now D - H^-1 G)
    J_e = matvec(jac, HG)
    for i in range(4):
        out[_Q_C + i] = rdd[i] - bias[i] - J_e[i]
    return qp_cost_kernel(A, out[_Q_C:_Q_RDD], params[_P_W:_P_EPS], params[_P_EPS],
                          out[_Q_H:_Q_F].reshape(4, 4), out[_Q_F:_W_COMMAND])


@njit(INT(VECTOR, BOOL, FLOAT, OUT_VECTOR, OUT_VECTOR), cache=True)
def joint_torque_kernel(out, finite, limit, tau, model_rate):
    """The QP of task_space_kernel's output ``out`` (``finite``: its cost
    is): tau_c into tau and the observer's f = H_c^-1 (tau_c - G_c) into
    model_rate. Returns the exit flag: QP_OK, or a failure (QP_NOT_FINITE,
    QP_NO_SOLUTION), with tau and model_rate unset. Compiled (numba)."""
    if not finite:
        return QP_NOT_FINITE
    flag = box_qp_kernel(block(out, _Q_H, 4, 4), out[_Q_F:_W_COMMAND], limit, tau)
    if flag != QP_OK:
        return flag
    if not math.isfinite(tau[0] + tau[1] + tau[2] + tau[3]):
        return QP_NOT_FINITE
    model_rate[:] = matvec(block(out, _M_HINV, 4, 4), tau - out[_M_G:_N_MODEL])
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
    out[:] = matvec(share, D_c)


@njit(void(VECTOR, VECTOR, VECTOR, OUT_VECTOR), cache=True)
def guard_inputs_kernel(last, x, wslip, out):
    """out = (x, wslip) with each non-finite entry replaced by ``last``'s
    (the last finite inputs). Compiled (numba)."""
    n = x.shape[0]
    for i in range(n):
        out[i] = x[i] if math.isfinite(x[i]) else last[i]
    for i in range(wslip.shape[0]):
        out[n + i] = wslip[i] if math.isfinite(wslip[i]) else last[n + i]


