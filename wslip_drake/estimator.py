"""The state estimator: the robot's plant state from its IMU and encoders.

:class:`StateEstimator` ("state_estimator", 500 Hz) outputs
``estimated_state``, a vector laid out as the station's ``state`` (base
quaternion wxyz, base position, six joint angles; base angular and
translational velocity in world, six joint rates), so the state projection
and every controller read it in place of the plant's. Each tick (step h):

- joint angles, rates and accelerations: an alpha-beta-gamma tracker per
  encoder, a third-order loop with its three poles at -w_n (alpha = 3 w_n h,
  beta = 3 (w_n h)^2, 2 gamma = (w_n h)^3), so the rates come from the
  quantised angles without lag at a constant acceleration (an alpha-beta
  tracker lagged 2 zeta / w_n times it: 0.1 m/s of leg-length rate in the
  take-off's push, which the stance planner's re-plans then pushed on);
- attitude: a Mahony complementary filter (Mahony et al., IEEE TAC 2008):
  the gyro's rate less its estimated bias, plus k_p e, integrated on the
  quaternion, with e = u x (R^T z) between the measured and the estimated
  "up" in the torso frame, and the bias driven by -k_i e (k_i 0 by
  default: an integral drifted after landings). u is the specific force
  less the base acceleration the odometry shows (R^T a_odo), both through
  the same low-pass; the correction acts in BALANCE only, while |u| is
  within ``gravity_gate`` of g (a jump's stances and flight: the gyro
  alone). A Mahony filter rather
  than an EKF: two gains with a plain meaning, a few dozen flops, and the
  attitude error a constant gyro bias b leaves is b / k_p (0.25 deg at
  0.5 deg/s);
- base velocity: the IMU's acceleration R f + g integrated, pulled in
  stance towards the wheel odometry with time constant
  ``velocity_time_constant``; where the two differ by more than
  ``odometry_gate`` (a wheel slipping, or lifting before the switcher calls
  the flight) the pull is capped at that miss's (a Huber weight). Each
  wheel's odometry is its axle's rolling velocity
  r w_wheel x n (n: the terrain's normal) less the leg's motion relative to
  the base, v_base = v_axle - w x (R p_axle) - R J qdot_leg, the two wheels
  averaged, with the encoders' backward differences as qdot (the velocity
  filter smooths their noise; the trackers' lag would bias it); a_odo is the
  derivative of the same odometry with the trackers' rates, low-passed;
- base position: integrated; in stance its height is pulled towards the
  kinematic one (the axles r / cos(slope) above the terrain at their x).
  In flight it is ballistic with the IMU.

The phase (the ``phase_index`` input, the phase switcher's, whose take-off
and touchdown cues are the estimated wheel load) says stance or flight;
unconnected, BALANCE. A wheel load below ``unloaded_load`` (a wheel hopping)
also stops the odometry. Sensor faults (``sensor_faults``) are detected,
worked around and recorded (see :class:`StateEstimator`). The first tick
starts from the configured start (x, y, yaw, the torso level as the station
stands it), the kinematic height and the odometry's velocity; the sensors
take their first sample at the simulator's initialization.

The IMU is read as a FIFO: the samples since the last tick, whose mean
over the tick integrates the velocity and the attitude exactly for a
discrete plant (using one sample per 2 ms tick put the jump between two
1 ms samples into the velocity: 0.18 m/s lost at the lift-off). The
encoders' angles are one of their periods old at a tick (``sample_age``):
the output carries the joints on by it with their rates and accelerations.
The output at t_k is computed from the inputs at t_k and the state of
t_{k-1} (no sample of delay added), and the update stores the estimate, as
the tilt filter does. The per-tick arithmetic is one compiled kernel
(numba).
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, void
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem, ValueProducer

from wslip_drake.compiled import FLOAT, INDICES, MATRIX, OUT_VECTOR, VECTOR, FlatLayout
from wslip_drake.config_loader import bounded
from wslip_drake.leg_kinematics import (
    N_OUT,
    LegKinematics,
    leg_kinematics_kernel,
    leg_views,
    rotation_from_quaternion,
)
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    StationConfig,
    nezha_instance,
)
from wslip_drake.terrain import profile_height, profile_slope, segments_array


@dataclass
class StateEstimatorConfig:
    """The state estimator (:class:`StateEstimator`)."""

    # Estimate the state from the IMU and encoders (False: the controllers read the
    # plant's true state; docs/design.md has the targets the estimate does not yet hold).
    enabled: bool = False
    # Its period [s]: the controllers' 500 Hz.
    period: float = bounded(0.002, 0.0, 0.01, lo_open=True)
    # Mahony proportional gain k_p [rad/s]: how fast the accelerometer's "up" corrects
    # the attitude (time constant 1 / k_p).
    attitude_gain: float = bounded(2.0, 0.0, 50.0)
    # Mahony integral gain k_i [rad/s^2] of the gyro bias estimate.
    bias_gain: float = bounded(0.0, 0.0, 10.0)
    # The accelerometer corrects the attitude only while its gravity-compensated reading
    # is within this fraction of g.
    gravity_gate: float = bounded(0.15, 0.0, 1.0)
    # Time constant of the pull of the IMU-integrated velocity towards the wheel odometry
    # in stance [s].
    velocity_time_constant: float = bounded(0.05, 0.0, 10.0, lo_open=True)
    # Time constant of the pull of the base height towards the kinematic one in stance [s].
    height_time_constant: float = bounded(0.02, 0.0, 10.0, lo_open=True)
    # Time constant of the odometry's base acceleration (for the attitude correction) [s].
    acceleration_time_constant: float = bounded(0.02, 0.0, 1.0, lo_open=True)
    # The encoders' alpha-beta-gamma trackers (one step per encoder sample): their three
    # poles at -2 pi this [Hz] (stable up to 1 / (3 pi h) = 106 Hz at 1 kHz).
    rate_bandwidth: float = bounded(50.0, 1.0, 100.0)
    # The age of the encoders' angles it reads [s]: one encoder period (1 kHz) at its
    # ticks; the output carries the joints on by it.
    sample_age: float = bounded(0.001, 0.0, 0.01)
    # Below this estimated wheel load [N] the wheels are off the ground (no odometry),
    # as the switcher's take-off threshold.
    unloaded_load: float = bounded(15.0, 0.0, 1000.0)
    # Ticks of an IMU FIFO repeating its last sample exactly that make it frozen (0: never:
    # for a noise-free IMU model).
    frozen_ticks: int = bounded(3, 0, 1000)
    # An encoder sample this much farther from the rate trackers' prediction than this
    # rate over a sample allows is a jump [rad/s] (left out, up to 5 samples in a row).
    max_joint_rate: float = bounded(150.0, 1.0, 10000.0)
    # Beyond this miss between the odometry and the IMU's prediction [m/s] (a slipping or
    # lifting wheel), the odometry's pull is capped at this miss's.
    odometry_gate: float = bounded(0.3, 0.0, 10.0, lo_open=True)
    # The estimate is consistent (``estimate_ready``: a jump may start) after this long
    # [s] of ticks with valid readings: no non-finite or frozen IMU sample, no encoder
    # jump. 0.5 s is 1 / attitude_gain, the attitude filter's time constant.
    settle_time: float = bounded(0.5, 0.0, 60.0)


#: The estimator's discrete state.
ESTIMATE = FlatLayout(
    ("quaternion", 4), ("position", 3), ("velocity", 3), ("gyro_bias", 3),
    ("joint_angles", 6), ("joint_rates", 6), ("joint_accelerations", 6),
    ("encoder_angles", 6), ("odometry_velocity", 3),
    ("odometry_acceleration", 3), ("filtered_force", 3), ("unloaded", 1), ("last_imu", 6),
    ("encoder_rejects", 6), ("imu_repeats", 1), ("sensor_faults", 1), ("sensor_fault_times", 4),
    ("time", 1), ("valid", 1), ("ready_from", 1))
(_Q, _P, _V, _B, _JA, _JR, _JD, _ENC, _VO, _AO, _FL, _UNLOADED, _LAST_IMU, _REJECTS, _REPEATS,
 _FAULTS, _FAULT_T, _T, _VALID, _READY_FROM, N_ESTIMATE) = ESTIMATE.offsets()
#: The sensor faults the estimator detects (bits of ``sensor_faults``), in the
#: order of their first times.
SENSOR_FAULTS = ("IMU_INVALID", "IMU_FROZEN", "ENCODER_JUMP", "ACCEL_SATURATED")
#: A jump rejected this many samples in a row is taken (the encoder moved).
_MAX_REJECTS = 5
#: The kernel's gains and constants, in order.
GAINS = FlatLayout(
    ("kp", 1), ("ki", 1), ("gate", 1), ("kv", 1), ("kz", 1), ("ka", 1), ("wn", 1),
    ("odometry_gate", 1), ("delay", 1), ("gravity", 1), ("radius", 1), ("x0", 1), ("y0", 1),
    ("yaw0", 1), ("accel_range", 1), ("max_joint_rate", 1), ("frozen_ticks", 1))
(_KP, _KI, _GATE, _KV, _KZ, _KA, _WN, _ODO_GATE, _DELAY, _G, _RADIUS, _X0, _Y0, _YAW0,
 _ACCEL_RANGE, _MAX_JOINT_RATE, _FROZEN_TICKS, N_GAINS) = GAINS.offsets()
#: The kernel's rows of the plant state: quaternion, base position, angular and
#: translational velocity, then the six joints' angles and rates (actuator order).
_ROW_QUAT, _ROW_POS, _ROW_W, _ROW_V, _ROW_ANGLES, _ROW_RATES = 0, 1, 2, 3, 4, 10


@njit(cache=True, inline="always")
def _ground(segments, x):
    """Terrain height and slope at x (flat z = 0 without segments)."""
    if segments.shape[0] == 0:
        return 0.0, 0.0
    return profile_height(segments, x), profile_slope(segments, x)


@njit(cache=True, inline="always")
def _record(new, kind, now):
    """Sets fault bit ``kind`` of SENSOR_FAULTS in the state ``new``, with its
    first time ``now``."""
    bit = 1 << kind
    if int(new[_FAULTS]) & bit == 0:
        new[_FAULTS] = float(int(new[_FAULTS]) | bit)
        new[_FAULT_T + kind] = now


@njit(cache=True, inline="always")
def _odometry(R, axle, axle_J, rates, wx, wy, wz, base_x, radius, segments):
    """The base velocity (world) from both wheels rolling, averaged, with the
    joint ``rates`` (actuator order) and the torso's angular velocity w
    (world); and the kinematic base height (the axles r / cos(slope) above
    the terrain at their x; the base at world x ``base_x``)."""
    vox = voy = voz = z_kin = 0.0
    for i in range(2):
        rx = R[0, 0] * axle[i, 0] + R[0, 1] * axle[i, 1] + R[0, 2] * axle[i, 2]
        ry = R[1, 0] * axle[i, 0] + R[1, 1] * axle[i, 1] + R[1, 2] * axle[i, 2]
        rz = R[2, 0] * axle[i, 0] + R[2, 1] * axle[i, 1] + R[2, 2] * axle[i, 2]
        # The leg's motion relative to T (J qdot: hip and knee of leg i), in world.
        tx = ty = tz = 0.0
        for c in range(2):
            rate = rates[3 * i + c]
            tx += axle_J[i, 0, 2 * i + c] * rate
            ty += axle_J[i, 1, 2 * i + c] * rate
            tz += axle_J[i, 2, 2 * i + c] * rate
        ux = R[0, 0] * tx + R[0, 1] * ty + R[0, 2] * tz
        uy = R[1, 0] * tx + R[1, 1] * ty + R[1, 2] * tz
        uz = R[2, 0] * tx + R[2, 1] * ty + R[2, 2] * tz
        # The wheel's angular velocity: the torso's plus the hip, knee and wheel
        # rates about T's y.
        spin = rates[3 * i] + rates[3 * i + 1] + rates[3 * i + 2]
        ox, oy, oz = wx + spin * R[0, 1], wy + spin * R[1, 1], wz + spin * R[2, 1]
        height, slope = _ground(segments, base_x + rx)
        m = 1.0 / math.sqrt(1.0 + slope * slope)
        nx, nz = -slope * m, m
        # v_axle = r w x n, n = (nx, 0, nz).
        vax, vay, vaz = radius * oy * nz, radius * (oz * nx - ox * nz), -radius * oy * nx
        vox += 0.5 * (vax - (wy * rz - wz * ry) - ux)
        voy += 0.5 * (vay - (wz * rx - wx * rz) - uy)
        voz += 0.5 * (vaz - (wx * ry - wy * rx) - uz)
        z_kin += 0.5 * (height + radius / m - rz)
    return vox, voy, voz, z_kin


@njit(void(VECTOR, VECTOR, VECTOR, FLOAT, FLOAT, VECTOR, INDICES, INDICES, VECTOR, MATRIX,
           OUT_VECTOR, OUT_VECTOR, OUT_VECTOR), cache=True)
def estimator_kernel(s, imu, angles, h, phase, gains, rows, leg_rows, geometry, segments,
                     new, x, legs):
    """One tick: the state ``s`` (:data:`ESTIMATE`) of the last tick, h [s]
    later, with the IMU sample ``imu`` (specific force, angular rate) and the
    encoder ``angles``, in ``phase`` (the switcher's index), into ``new``;
    the estimated plant state into ``x``.
    ``rows``: see ``_ROW_*``; ``leg_rows``: LegKinematics.rows; ``legs``:
    scratch (N_OUT). The module doc's formulas. Compiled (numba)."""
    for i in range(new.shape[0]):
        new[i] = s[i]
    g = gains[_G]
    # The IMU's samples since the last tick (its FIFO, oldest first), averaged:
    # over the tick, the mean specific force and rate (each sample holds for one
    # of its periods: a discrete plant's acceleration and rate hold over its step).
    n_samples = imu.shape[0] // 6
    start = s[_VALID] == 0.0
    now = s[_T] + h
    # Faults: a non-finite sample; a FIFO repeating the last tick's newest sample
    # for frozen_ticks ticks (a live IMU's noise never repeats); a reading at the
    # accelerometer's range. An invalid or frozen IMU is replaced by its last good
    # sample.
    finite, repeated, saturated = True, not start, False
    for i in range(6 * n_samples):
        finite = finite and math.isfinite(imu[i])
        repeated = repeated and imu[i] == s[_LAST_IMU + i % 6]
        if i % 6 < 3 and abs(imu[i]) >= 0.999 * gains[_ACCEL_RANGE]:
            saturated = True
    new[_REPEATS] = s[_REPEATS] + 1.0 if repeated else 0.0
    frozen = gains[_FROZEN_TICKS] > 0.0 and new[_REPEATS] >= gains[_FROZEN_TICKS]
    imu_fault = not finite or frozen
    if not finite:
        _record(new, 0, now)
    elif frozen:
        _record(new, 1, now)
    if saturated and finite:
        _record(new, 3, now)
    fx = fy = fz = gx_ = gy_ = gz_ = 0.0
    if imu_fault:
        fx, fy, fz = s[_LAST_IMU], s[_LAST_IMU + 1], s[_LAST_IMU + 2]
        gx_, gy_, gz_ = s[_LAST_IMU + 3], s[_LAST_IMU + 4], s[_LAST_IMU + 5]
    else:
        for i in range(n_samples):
            fx += imu[6 * i] / n_samples
            fy += imu[6 * i + 1] / n_samples
            fz += imu[6 * i + 2] / n_samples
            gx_ += imu[6 * i + 3] / n_samples
            gy_ += imu[6 * i + 4] / n_samples
            gz_ += imu[6 * i + 5] / n_samples
        for i in range(6):
            new[_LAST_IMU + i] = imu[6 * (n_samples - 1) + i]
    # No odometry while the wheels are off the ground: in flight, or unloaded
    # (the wheel-load cue of the last tick: a wheel hopping after a landing).
    in_flight = phase == 2.0 or s[_UNLOADED] != 0.0
    # Joint angles, rates and accelerations: the alpha-beta-gamma trackers, their
    # three poles at -w_n (k1, k2, k3 = 3 w_n, 3 w_n^2, w_n^3), one step per
    # encoder sample (the FIFO, oldest first) of step hs.
    n_enc = angles.shape[0] // 6
    newest = 6 * (n_enc - 1)
    hs = h / n_enc
    wnh = gains[_WN] * hs
    alpha, beta, gamma2 = 3.0 * wnh, 3.0 * wnh * wnh, wnh * wnh * wnh
    # An encoder sample farther from the tracker's prediction than max_joint_rate
    # allows over a sample is a jump: it is left out (the tracker predicts) for up
    # to _MAX_REJECTS samples in a row; then it is taken (the encoder moved).
    rejected = np.zeros(6, dtype=np.bool_)
    for j in range(6):
        if start:
            new[_JA + j], new[_JR + j], new[_JD + j] = angles[newest + j], 0.0, 0.0
        elif h > 0.0:
            for m in range(n_enc):
                a = new[_JD + j]
                predicted = new[_JA + j] + hs * new[_JR + j] + 0.5 * hs * hs * a
                r = angles[6 * m + j] - predicted
                if ((abs(r) > gains[_MAX_JOINT_RATE] * hs or not math.isfinite(r))
                        and new[_REJECTS + j] < _MAX_REJECTS):
                    rejected[j] = True
                    new[_REJECTS + j] += 1.0
                    _record(new, 2, now)
                    r = 0.0
                else:
                    new[_REJECTS + j] = 0.0
                new[_JA + j] = predicted + alpha * r
                new[_JR + j] = new[_JR + j] + hs * a + beta / hs * r
                new[_JD + j] = a + gamma2 / (hs * hs) * r
        new[_ENC + j] = new[_JA + j] if rejected[j] else angles[newest + j]
    if start:
        # The start's attitude: the torso level, heading yaw0 (as the station
        # stands the robot); the accelerometer corrects it from the next tick.
        yaw = gains[_YAW0]
        qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        new[_P], new[_P + 1] = gains[_X0], gains[_Y0]
        for i in range(3):
            new[_B + i] = new[_V + i] = new[_AO + i] = 0.0
    else:
        qw, qx, qy, qz = s[_Q], s[_Q + 1], s[_Q + 2], s[_Q + 3]
    ka = min(gains[_KA] * h, 1.0)
    for i, f in ((0, fx), (1, fy), (2, fz)):
        new[_FL + i] = f if start else s[_FL + i] + ka * (f - s[_FL + i])
    # The gyro less its bias; the Mahony correction.
    wbx, wby, wbz = gx_ - new[_B], gy_ - new[_B + 1], gz_ - new[_B + 2]
    cx = cy_ = cz = 0.0
    if not start and phase == 0.0 and not in_flight and not imu_fault and not saturated:
        # R_WB of the last estimate.
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_from_quaternion(qw, qx, qy, qz)
        # The specific force through the same low-pass as the odometry's acceleration.
        ax, ay, az = s[_AO], s[_AO + 1], s[_AO + 2]
        ux = s[_FL] - (r00 * ax + r10 * ay + r20 * az)
        uy = s[_FL + 1] - (r01 * ax + r11 * ay + r21 * az)
        uz = s[_FL + 2] - (r02 * ax + r12 * ay + r22 * az)
        norm = math.sqrt(ux * ux + uy * uy + uz * uz)
        if abs(norm - g) < gains[_GATE] * g:
            ux, uy, uz = ux / norm, uy / norm, uz / norm
            # e = u x (R^T z), R^T z = (r20, r21, r22).
            ex, ey, ez = uy * r22 - uz * r21, uz * r20 - ux * r22, ux * r21 - uy * r20
            cx, cy_, cz = gains[_KP] * ex, gains[_KP] * ey, gains[_KP] * ez
            new[_B] -= gains[_KI] * ex * h
            new[_B + 1] -= gains[_KI] * ey * h
            new[_B + 2] -= gains[_KI] * ez * h
    if not start:
        # q <- q exp((w + c) h / 2) (body-frame rates).
        ox, oy, oz = wbx + cx, wby + cy_, wbz + cz
        angle = h * math.sqrt(ox * ox + oy * oy + oz * oz)
        if angle > 0.0:
            k = math.sin(0.5 * angle) / (angle / h)
            dw, dx, dy, dz = math.cos(0.5 * angle), ox * k, oy * k, oz * k
            qw, qx, qy, qz = (qw * dw - qx * dx - qy * dy - qz * dz,
                              qw * dx + qx * dw + qy * dz - qz * dy,
                              qw * dy - qx * dz + qy * dw + qz * dx,
                              qw * dz + qx * dy - qy * dx + qz * dw)
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw * n, qx * n, qy * n, qz * n
    new[_Q], new[_Q + 1], new[_Q + 2], new[_Q + 3] = qw, qx, qy, qz
    # The plant state so far (base velocity from the last estimate).
    for i in range(x.shape[0]):
        x[i] = 0.0
    x[rows[_ROW_QUAT]], x[rows[_ROW_QUAT] + 1] = qw, qx
    x[rows[_ROW_QUAT] + 2], x[rows[_ROW_QUAT] + 3] = qy, qz
    for j in range(6):
        x[rows[_ROW_ANGLES + j]] = new[_JA + j]
        x[rows[_ROW_RATES + j]] = new[_JR + j]
    leg_kinematics_kernel(x, leg_rows, geometry, legs)
    R, axle, axle_J, _, _, _, _, _, _, _, _ = leg_views(legs)
    # The angular velocity in world.
    wx = R[0, 0] * wbx + R[0, 1] * wby + R[0, 2] * wbz
    wy = R[1, 0] * wbx + R[1, 1] * wby + R[1, 2] * wbz
    wz = R[2, 0] * wbx + R[2, 1] * wby + R[2, 2] * wbz
    # Odometry with the encoders' backward differences (for the velocity: its
    # filter smooths their noise, and the trackers' lag would bias it) and with
    # the trackers' rates (for the acceleration the attitude correction removes).
    raw = np.empty(6)
    for j in range(6):
        raw[j] = ((angles[newest + j] - s[_ENC + j]) / h
                  if h > 0.0 and not start and not rejected[j] else new[_JR + j])
    vox, voy, voz, z_kin = _odometry(R, axle, axle_J, raw, wx, wy, wz, new[_P], gains[_RADIUS],
                                     segments)
    vsx, vsy, vsz, _ = _odometry(R, axle, axle_J, new[_JR:_JR + 6], wx, wy, wz, new[_P],
                                 gains[_RADIUS], segments)
    # Velocity and position.
    if start:
        new[_V], new[_V + 1], new[_V + 2] = vox, voy, voz
        new[_P + 2] = z_kin
        new[_VO], new[_VO + 1], new[_VO + 2] = vsx, vsy, vsz
    else:
        ax = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
        ay = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
        az = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz - g
        vx, vy, vz = s[_V] + h * ax, s[_V + 1] + h * ay, s[_V + 2] + h * az
        # The backward differences are the rates of d + h / 2 ago: the odometry
        # carried on to now by the IMU's acceleration.
        lead = gains[_DELAY] + 0.5 * h
        vox, voy, voz = vox + lead * ax, voy + lead * ay, voz + lead * az
        if not in_flight:
            kv, kz, ka = gains[_KV] * h, gains[_KZ] * h, gains[_KA] * h
            kv, kz, ka = min(kv, 1.0), min(kz, 1.0), min(ka, 1.0)
            # An odometry far from the IMU's prediction (a slipping or lifting wheel)
            # pulls with a correction capped at what a miss of odometry_gate gives.
            miss = math.sqrt((vox - vx) ** 2 + (voy - vy) ** 2 + (voz - vz) ** 2)
            if miss > gains[_ODO_GATE]:
                kv *= gains[_ODO_GATE] / miss
            if imu_fault or saturated:
                kv = 1.0  # the IMU's acceleration is not known: the odometry alone
            vx, vy, vz = vx + kv * (vox - vx), vy + kv * (voy - vy), vz + kv * (voz - vz)
            if h > 0.0:
                for i, vo in ((0, vsx), (1, vsy), (2, vsz)):
                    new[_AO + i] += ka * ((vo - s[_VO + i]) / h - new[_AO + i])
            new[_VO], new[_VO + 1], new[_VO + 2] = vsx, vsy, vsz
        else:
            for i, v in ((0, vx), (1, vy), (2, vz)):
                new[_AO + i] = 0.0
                new[_VO + i] = v
        new[_V], new[_V + 1], new[_V + 2] = vx, vy, vz
        new[_P] += h * vx
        new[_P + 1] += h * vy
        new[_P + 2] += h * vz
        if not in_flight:
            new[_P + 2] += kz * (z_kin - new[_P + 2])
    new[_T] += h
    new[_VALID] = 1.0
    # The output: the joints carried on by the encoders' age d (the IMU's samples
    # cover the tick up to now).
    d = gains[_DELAY]
    for j in range(6):
        x[rows[_ROW_ANGLES + j]] = (new[_JA + j] + d * new[_JR + j]
                                    + 0.5 * d * d * new[_JD + j])
        x[rows[_ROW_RATES + j]] = new[_JR + j] + d * new[_JD + j]
    for i in range(3):
        x[rows[_ROW_POS] + i] = new[_P + i]
        x[rows[_ROW_V] + i] = new[_V + i]
    x[rows[_ROW_W]], x[rows[_ROW_W] + 1], x[rows[_ROW_W] + 2] = wx, wy, wz


class StateEstimator(LeafSystem):
    """The plant state from the IMU and the encoders (see the module doc).

    .. pydrake_system::

        name: StateEstimator
        input_ports:
        - imu
        - joint_angles
        - phase_index (optional)
        - wheel_load (optional)
        output_ports:
        - estimated_state
        - sensor_faults
        - estimate_ready

    - ``imu`` (6 ``imu_fifo``): ImuSensor's FIFO of (specific force [m/s^2],
      angular rate [rad/s]) samples in the torso frame, one per IMU period
      of the estimator's tick; ``joint_angles`` (6 ``encoder_fifo``):
      JointEncoders' FIFO, likewise.
    - ``phase_index`` (1): the phase switcher's: the accelerometer corrects
      the attitude in BALANCE (0) only, FLIGHT (2) propagates ballistically.
    - ``wheel_load`` (1): the estimated wheel load [N], read at each update;
      below ``unloaded_load`` the next tick propagates as in flight.
    - ``estimated_state``: as the station's ``state``.
    - ``estimate_ready`` (1): 1 once ``settle_time`` of ticks with valid
      readings has passed (since the start or the last reading left out).
    - ``sensor_faults`` (5): the bits of the :data:`SENSOR_FAULTS` seen so
      far, then each one's first time [s] (meaningful where its bit is set).
      An invalid (non-finite) or frozen IMU sample is replaced by the last
      good one, without the accelerometer's corrections, and in stance the
      velocity is the odometry's; so is it while the accelerometer reads at
      its range (``accel_range``, e.g. at a touchdown). An encoder jump is
      left out (see ``max_joint_rate``), and the odometry takes the
      trackers' rates.
    """

    def __init__(self, plant, config: StateEstimatorConfig, station: StationConfig,
                 imu_fifo: int = 2, encoder_fifo: int = 2, accel_range: float = math.inf):
        super().__init__()
        instance = nezha_instance(plant)
        nq = plant.num_positions(instance)
        n_state = plant.num_multibody_states(instance)
        base = plant.GetBodyByName(BASE_BODY, instance)
        q_index = plant.GetPositionsFromArray(
            instance, np.arange(plant.num_positions(), dtype=float))
        v_index = plant.GetVelocitiesFromArray(
            instance, np.arange(plant.num_velocities(), dtype=float))

        def q_row(start):
            return int(np.flatnonzero(q_index == start)[0])

        def v_row(start):
            return nq + int(np.flatnonzero(v_index == start)[0])

        joints = [plant.GetJointByName(n, instance) for n in ACTUATOR_NAMES]
        q0, v0 = base.floating_positions_start(), base.floating_velocities_start_in_v()
        self._rows = np.array(
            [q_row(q0), q_row(q0 + 4), v_row(v0), v_row(v0 + 3)]
            + [q_row(j.position_start()) for j in joints]
            + [v_row(j.velocity_start()) for j in joints], dtype=np.int64)
        assert [ACTUATOR_NAMES[i] for i in (2, 5)] == list(WHEEL_JOINT_NAMES)
        self._legs = LegKinematics(plant)
        self._segments = segments_array(station.terrain).reshape(-1, 4)
        gains = np.zeros(N_GAINS)
        gains[[_KP, _KI, _GATE]] = config.attitude_gain, config.bias_gain, config.gravity_gate
        gains[[_KV, _KZ, _KA]] = (1.0 / config.velocity_time_constant,
                                  1.0 / config.height_time_constant,
                                  1.0 / config.acceleration_time_constant)
        gains[_WN] = 2.0 * math.pi * config.rate_bandwidth
        gains[_ODO_GATE] = config.odometry_gate
        gains[_DELAY] = config.sample_age
        gains[[_ACCEL_RANGE, _MAX_JOINT_RATE]] = accel_range, config.max_joint_rate
        gains[_FROZEN_TICKS] = config.frozen_ticks
        gains[[_G, _RADIUS]] = -plant.gravity_field().gravity_vector()[2], WHEEL_RADIUS
        gains[[_X0, _Y0, _YAW0]] = station.x, station.y, station.yaw
        self._gains = gains
        self._n_state = n_state

        self._imu = self.DeclareVectorInputPort("imu", 6 * int(imu_fifo))
        self._angles = self.DeclareVectorInputPort("joint_angles",
                                                   len(ACTUATOR_NAMES) * int(encoder_fifo))
        self._phase = self.DeclareVectorInputPort("phase_index", 1)
        self._wheel_load = self.DeclareVectorInputPort("wheel_load", 1)
        self._unloaded_load = float(config.unloaded_load)
        self._settle_time = float(config.settle_time)
        self._frozen_ticks = int(config.frozen_ticks)
        initial = np.zeros(N_ESTIMATE)
        initial[_READY_FROM] = self._settle_time
        self._xd = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update)
        # (Not the wheel load: it is read at the update, for the next tick, so the
        # estimate does not depend on the load it feeds.)
        ticket = {self.xd_ticket(), self.time_ticket(),
                  *(self.input_port_ticket(p.get_index())
                    for p in (self._imu, self._angles, self._phase))}
        self._tick = self.DeclareCacheEntry(
            "this tick's estimate",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(N_ESTIMATE + n_state)),
                          calc=self._calc_tick), ticket)
        self._estimated_state = self.DeclareVectorOutputPort(
            "estimated_state", BasicVector(n_state),
            lambda context, output: output.SetFromVector(
                self._tick.Eval(context)[N_ESTIMATE:]),
            prerequisites_of_calc={self._tick.ticket()})
        fault_slice = slice(_FAULTS, _FAULT_T + len(SENSOR_FAULTS))
        self._sensor_faults = self.DeclareVectorOutputPort(
            "sensor_faults", BasicVector(1 + len(SENSOR_FAULTS)),
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._xd).get_value()[fault_slice]),
            prerequisites_of_calc={self.xd_ticket()})
        self._estimate_ready = self.DeclareVectorOutputPort(
            "estimate_ready", BasicVector(1),
            lambda context, output: output.SetAtIndex(0, float(
                context.get_time() >= context.get_discrete_state(self._xd)[_READY_FROM])),
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket()})

    def get_imu_input_port(self):
        return self._imu

    def get_sensor_faults_output_port(self):
        return self._sensor_faults

    def get_joint_angles_input_port(self):
        return self._angles

    def get_phase_index_input_port(self):
        return self._phase

    def get_wheel_load_input_port(self):
        return self._wheel_load

    def get_estimated_state_output_port(self):
        return self._estimated_state

    def get_estimate_ready_output_port(self):
        return self._estimate_ready

    def _calc_tick(self, context, value):
        s = context.get_discrete_state(self._xd).get_value()
        out = np.empty(N_ESTIMATE + self._n_state)
        # h = 0 at the first tick, and after a tick's update (e.g. a logger): the
        # stored estimate.
        h = max(context.get_time() - float(s[_T]), 0.0) if s[_VALID] else 0.0
        phase = float(self._phase.Eval(context)[0]) if self._phase.HasValue(context) else 0.0
        estimator_kernel(s, self._imu.Eval(context), self._angles.Eval(context), h,
                         phase, self._gains, self._rows, self._legs.rows,
                         self._legs.geometry, self._segments, out[:N_ESTIMATE],
                         out[N_ESTIMATE:], np.empty(N_OUT))
        value.set_value(out)

    def _update(self, context, discrete_state):
        new = self._tick.Eval(context)[:N_ESTIMATE].copy()
        new[_T] = context.get_time()
        if self._wheel_load.HasValue(context):
            load = float(self._wheel_load.Eval(context)[0])
            new[_UNLOADED] = 1.0 if load < self._unloaded_load else 0.0
        # A reading left out or replaced restarts the settling.
        frozen = self._frozen_ticks > 0 and new[_REPEATS] >= self._frozen_ticks
        if (frozen or new[_REJECTS:_REJECTS + 6].any()
                or not np.isfinite(self._imu.Eval(context)).all()):
            new[_READY_FROM] = context.get_time() + self._settle_time
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)
        return EventStatus.Succeeded()
