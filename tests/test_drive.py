"""The paper's stance controllers (Sec. V) on the 3-D multibody station.

Each scenario is one closed-loop run of the full stack (projection, TV-LQR,
both super-twisting observers, task-space QP) through
``wslip_drake.scenarios.drive.simulate_drive``, shared between its assertions by a
module-scoped fixture. Measurements come from the plant's own state where
they can (torso position and yaw, whole-robot CoM), so they do not depend on
the projection the controllers use; tilt and leg length are the W-SLIP
quantities of ``projection.py`` (checked against the kinematics in
test_projection.py).

Tilt offset: balancing settles at theta = -0.51 deg, not 0. That offset is
physical: the TV-LQR puts the CoM of the whole pendulum (torso, thighs and
shanks), not the m_b CoM that theta measures, over the axle
(tvlqr.py, ``track_pendulum_com``). The balance test checks this against
the plant: at rest the whole robot's CoM is over the axle midpoint. The
tilt bounds are then checked both absolutely and relative to the settled
value.
"""

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.control.references import (
    ControlMode,
    TrackingReference,
    constant_reference,
    reference_from_samples,
)
from wslip_drake.control.riccati import lqr_gain
from wslip_drake.control.tvlqr import TvlqrWheelController
from wslip_drake.projection import standing_leg_length
from wslip_drake.scenarios.drive import DriveConfig, perturb_torso, simulate_drive, smooth_step
from wslip_drake.station import (
    ACTUATOR_NAMES,
    WHEEL_BODIES,
    make_nezha_station,
    nezha_instance,
)

#: Hip/knee and wheel torque limits (paper: 60 and 10 N m).
JOINT_LIMIT, WHEEL_LIMIT = 60.0, 10.0
WHEELS = [ACTUATOR_NAMES.index(n) for n in ("left_wheel", "right_wheel")]
JOINTS = [i for i in range(len(ACTUATOR_NAMES)) if i not in WHEELS]


@pytest.fixture(scope="module")
def plant():
    """A plant of the robot, for measurements independent of the controllers."""
    return make_nezha_station().GetSubsystemByName("plant")


@pytest.fixture(scope="module")
def L0():
    return standing_leg_length()


def _run(duration, reference, **kwargs):
    config = DriveConfig(duration=duration)
    for name in ("push_newtons", "push_time", "push_duration", "use_observers",
                 "compensate_unmatched"):
        if name in kwargs:
            value = kwargs.pop(name)
            if name == "use_observers":
                config.controllers.use_observers = value
            elif name == "compensate_unmatched":
                config.controllers.tvlqr.compensate_unmatched = value
            else:
                setattr(config, name, value)
    return simulate_drive(config, reference=reference, **kwargs)


def _drive_reference(L0, t_end, *, speed=1.0, yaw_rate=0.0, turn_start=None):
    """Speed ramp (0.2 s to 1.2 s), optionally a yaw-rate ramp (0.5 s)."""
    ts = np.linspace(0.0, t_end, round(t_end / 0.01) + 1)
    yaw = np.zeros_like(ts) if turn_start is None else yaw_rate * smooth_step(ts, turn_start, 0.5)
    return reference_from_samples(ts, leg_length=np.full_like(ts, L0),
                                  forward_speed=speed * smooth_step(ts, 0.2, 1.0), yaw_rate=yaw)


def _base(log, plant):
    """Torso position (3, N) and yaw (N, unwrapped) from the plant state."""
    start = plant.GetBodyByName("torso").floating_positions_start()
    quaternions, position = log.state[start:start + 4], log.state[start + 4:start + 7]
    rpy = np.array([RollPitchYaw(Quaternion(qi / np.linalg.norm(qi))).vector()
                    for qi in quaternions.T])
    return position, np.unwrap(rpy[:, 2])


def _window(log, t0, t1, t=None):
    t = log.t if t is None else t
    return (t >= t0) & (t <= t1)


# ---------------------------------------------------------------------------
# The runs (module-scoped: each is simulated once).


@pytest.fixture(scope="module")
def balance(L0):
    return _run(10.0, constant_reference(leg_length=L0))


@pytest.fixture(scope="module")
def drive_and_turn(L0):
    # 1 m/s from 1.2 s; the yaw rate ramps to 1 rad/s over [3.0, 3.5] s.
    return _run(4.5, _drive_reference(L0, 4.5, yaw_rate=1.0, turn_start=3.0))


@pytest.fixture(scope="module")
def squat(L0):
    ts = np.linspace(0.0, 3.5, 351)
    plan = L0 + 0.1 * smooth_step(ts, 0.0, 0.5) * np.sin(2.0 * math.pi * ts)
    return _run(3.5, reference_from_samples(ts, leg_length=plan))


PUSH_START, PUSH_DURATION, PUSH_NEWTONS = 1.0, 0.2, 20.0


@pytest.fixture(scope="module")
def push(L0):
    return _run(3.5, constant_reference(leg_length=L0), push_newtons=PUSH_NEWTONS,
                push_time=PUSH_START, push_duration=PUSH_DURATION)


CROUCH_TIMES = [0.0, 0.3, 1.3, 1.8, 2.8]
CROUCH_DEPTH = 0.2


@pytest.fixture(scope="module")
def crouch(L0):
    """A PiecewisePolynomial plan: crouch by 0.2 m in 1 s, hold 0.5 s, rise in 1 s."""
    values = np.array([[L0, L0, L0 - CROUCH_DEPTH, L0 - CROUCH_DEPTH, L0]])
    leg = PiecewisePolynomial.CubicShapePreserving(CROUCH_TIMES, values, True)
    zero = PiecewisePolynomial.ZeroOrderHold([0.0, CROUCH_TIMES[-1]], np.zeros((1, 2)))
    reference = TrackingReference(mode=ControlMode.STANCE, leg_length=leg, tilt=zero,
                                  forward_speed=zero, yaw_rate=zero, wheel_torque=zero)
    return _run(3.3, reference)


#: The model mismatch: simulated torso 20% heavier, its CoM 2 cm forward.
MISMATCH = dict(torso_mass_scale=1.2, torso_com_shift=[0.02, 0.0, 0.0])
MISMATCH_WINDOW = (3.0, 4.0)


@pytest.fixture(scope="module")
def mismatch(L0):
    """Driving at 1 m/s with the mismatch, observers off and on."""
    runs = {name: _run(4.0, _drive_reference(L0, 4.0), use_observers=on, **MISMATCH)
            for name, on in (("off", False), ("on", True))}
    runs["paper"] = _run(4.0, _drive_reference(L0, 4.0), use_observers=True,
                         compensate_unmatched=False, **MISMATCH)
    return runs


#: A matched disturbance: 0.5 N m extra in each wheel motor.
BIAS = 0.5
BIAS_WINDOW = (2.5, 3.0)


@pytest.fixture(scope="module")
def wheel_bias(L0):
    return {name: _run(3.0, constant_reference(leg_length=L0), use_observers=on,
                       wheel_torque_bias=BIAS)
            for name, on in (("off", False), ("on", True))}


# ---------------------------------------------------------------------------
# Criteria.


def test_balances_ten_seconds_without_drift(balance, plant):
    log = balance
    tilt = np.degrees(log.twip[0])
    settled = float(np.median(tilt[log.t >= 5.0]))
    # The offset is the pendulum CoM's: the TV-LQR's own target, and at rest the
    # whole robot's CoM is over the axle midpoint (measured on the plant).
    target = math.degrees(float(log.tilt_target[-1]))
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, log.state[:, -1])
    com = plant.CalcCenterOfMassPositionInWorld(context, [nezha_instance(plant)])
    axle = np.mean([plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(n)).translation()
                    for n in WHEEL_BODIES], axis=0)
    position, yaw = _base(log, plant)
    drift = float(np.max(np.linalg.norm(position[:2] - position[:2, :1], axis=0)))
    com_offset = float(np.linalg.norm((com - axle)[:2]))
    print(f"balance: settled tilt {settled:.3f} deg (TV-LQR target {target:.3f}), "
          f"max |tilt| {np.max(np.abs(tilt)):.3f} deg, max |tilt - settled| "
          f"{np.max(np.abs(tilt - settled)):.3f} deg, CoM-axle {com_offset * 1e3:.2f} mm, "
          f"drift {drift * 1e3:.1f} mm")
    assert settled == pytest.approx(target, abs=0.05)
    assert -0.7 < settled < -0.3
    assert com_offset < 1e-3
    assert np.max(np.abs(tilt - settled)) < 2.0
    assert np.max(np.abs(tilt)) < 2.0
    assert drift < 0.05
    assert np.max(np.abs(yaw - yaw[0])) < 0.01


def test_drives_at_one_meter_per_second(drive_and_turn, plant):
    log = drive_and_turn
    steady = _window(log, 2.4, 3.0)
    position, yaw = _base(log, plant)
    heading = np.array([np.cos(yaw), np.sin(yaw)])
    # Independent: the torso's own velocity along its heading (finite differences).
    v_torso = np.sum(np.gradient(position[:2], log.t, axis=1) * heading, axis=0)
    err_proj = abs(float(np.mean(log.twip[2, steady])) - 1.0)
    err_torso = abs(float(np.mean(v_torso[steady])) - 1.0)
    print(f"drive: steady speed error {err_proj * 100:.2f} % (projection), "
          f"{err_torso * 100:.2f} % (torso)")
    assert err_proj < 0.05
    assert err_torso < 0.05


def test_turns_at_one_radian_per_second(drive_and_turn, plant):
    log = drive_and_turn
    steady = _window(log, 4.0, 4.5)
    _, yaw = _base(log, plant)
    rate_torso = np.gradient(yaw, log.t)
    err_proj = abs(float(np.mean(log.twip[3, steady])) - 1.0)
    err_torso = abs(float(np.mean(rate_torso[steady])) - 1.0)
    speed = float(np.mean(log.twip[2, steady]))
    print(f"turn: steady yaw-rate error {err_proj * 100:.2f} % (axle line), "
          f"{err_torso * 100:.2f} % (torso yaw); speed while turning {speed:.3f} m/s")
    assert err_proj < 0.10
    assert err_torso < 0.10


def test_tracks_leg_length_sine(squat, plant):
    log = squat
    full = _window(log, 1.0, 3.5)  # after the 0.5 s amplitude ramp and its transient
    e = log.wslip[2] - log.leg_length_reference
    rms = float(np.sqrt(np.mean(e[full] ** 2)))
    position, _ = _base(log, plant)
    # Independent: the torso really moves up and down by about 2 x 0.1 m.
    span = float(np.ptp(position[2, full]))
    worst_tilt = math.degrees(float(np.max(np.abs(log.twip[0]))))
    print(f"squat 0.1 m 1 Hz: L RMS error {rms * 1e3:.2f} mm, max "
          f"{np.max(np.abs(e[full])) * 1e3:.2f} mm; torso height span {span:.3f} m; "
          f"max |tilt| {worst_tilt:.2f} deg")
    assert rms < 0.01
    assert 0.17 < span < 0.23
    assert worst_tilt < 5.0


def test_recovers_from_push(push, plant):
    log = push
    tilt = np.degrees(log.twip[0])
    pushed = log.push_force != 0.0
    t_push = log.t_command[pushed]
    assert t_push[0] == pytest.approx(PUSH_START, abs=0.003)
    assert t_push[-1] == pytest.approx(PUSH_START + PUSH_DURATION, abs=0.003)
    assert np.all(log.push_force[pushed] == PUSH_NEWTONS)
    out = np.abs(tilt) >= 2.0
    last_out = float(log.t[out][-1]) if np.any(out) else PUSH_START
    position, _ = _base(log, plant)
    print(f"push 20 N x 0.2 s: peak |tilt| {np.max(np.abs(tilt)):.2f} deg, back within 2 deg "
          f"{last_out - PUSH_START:.2f} s after the push started; min torso height "
          f"{np.min(position[2]):.3f} m; moved {position[0, -1] - position[0, 0]:.3f} m")
    assert np.max(np.abs(tilt)) > 2.0  # the push really tips the robot
    assert last_out - PUSH_START < 2.0
    assert log.t[-1] - last_out > 0.5  # and it stays upright afterwards
    assert np.min(position[2]) > 0.7  # no fall: the torso stays at standing height
    assert np.max(np.abs(tilt)) < 15.0


def test_tracks_piecewise_polynomial_crouch_and_rise(crouch, plant, L0):
    log = crouch
    e = log.wslip[2] - log.leg_length_reference
    rms = float(np.sqrt(np.mean(e ** 2)))
    worst = float(np.max(np.abs(e)))
    position, _ = _base(log, plant)
    drop = float(position[2, 0] - np.min(position[2]))
    print(f"crouch and rise (0.2 m): L RMS error {rms * 1e3:.2f} mm, max {worst * 1e3:.2f} mm, "
          f"torso drop {drop:.3f} m, max |tilt| {np.degrees(np.max(np.abs(log.twip[0]))):.2f} deg")
    assert np.min(log.leg_length_reference) == pytest.approx(L0 - CROUCH_DEPTH)
    assert rms < 2e-3
    assert worst < 5e-3
    assert abs(log.wslip[2, -1] - L0) < 1e-3
    assert drop > 0.15
    assert np.max(np.abs(np.degrees(log.twip[0]))) < 3.0


def test_mismatch_changes_only_the_simulated_torso(plant):
    torso = plant.GetBodyByName("torso")
    context = plant.CreateDefaultContext()
    perturb_torso(plant, context, mass_scale=MISMATCH["torso_mass_scale"],
                  com_shift=MISMATCH["torso_com_shift"])
    assert torso.get_mass(context) == pytest.approx(1.2 * torso.default_mass())
    np.testing.assert_allclose(torso.CalcCenterOfMassInBodyFrame(context),
                               torso.default_com() + [0.02, 0.0, 0.0])
    nominal = plant.CreateDefaultContext()  # what the controllers' models start from
    assert torso.get_mass(nominal) == torso.default_mass()
    np.testing.assert_allclose(torso.CalcCenterOfMassInBodyFrame(nominal), torso.default_com())


def _mismatch_errors(log):
    w = _window(log, *MISMATCH_WINDOW)
    return (abs(float(np.mean((log.wslip[2] - log.leg_length_reference)[w]))),
            abs(float(np.mean(log.twip[2, w])) - 1.0))


def test_observers_cut_leg_length_error_under_torso_mismatch(mismatch):
    (L_off, v_off), (L_on, v_on) = (_mismatch_errors(mismatch[k]) for k in ("off", "on"))
    print(f"torso +20% mass, CoM +2 cm: steady L error off {L_off * 1e3:.3f} mm, "
          f"on {L_on * 1e3:.5f} mm; speed error off {v_off * 100:.2f} %, on {v_on * 100:.2f} %")
    assert L_off > 5e-4  # the mismatch is visible without the observers
    assert L_on * 3.0 <= L_off
    assert v_off > 0.02  # and so is the speed drift


def test_observers_cut_speed_drift_under_torso_mismatch(mismatch):
    """With the unmatched part of D_w compensated by a steady lean (TvlqrConfig
    compensate_unmatched, the default), the observers cut the speed drift too."""
    v_off = _mismatch_errors(mismatch["off"])[1]
    v_on = _mismatch_errors(mismatch["on"])[1]
    assert v_on * 3.0 <= v_off


def test_speed_drift_with_observers_is_the_unmatched_part(mismatch, plant, L0):
    """With the paper's law alone (compensate_unmatched off), the steady speed
    error with observers on is what eq. (wheelcontrol) leaves of the estimated
    D_w: e = -(A - B K)^-1 (I - B B^+) D_w."""
    log = mismatch["paper"]
    w = _window(log, *MISMATCH_WINDOW)
    D = np.mean(log.wheel_disturbance[:, _window(log, *MISMATCH_WINDOW, log.t_command)], axis=1)
    controller = TvlqrWheelController(plant)
    x_ref, L, tau = controller.reference_state(
        constant_reference(leg_length=L0, forward_speed=1.0).sample(0.0))
    A, B = controller.model.linearize(x_ref, L, tau)
    weights = DriveConfig().controllers.tvlqr
    K, _ = lqr_gain(A, B, np.diag(weights.q), np.diag(weights.r))
    predicted = np.linalg.solve(A - B @ K, -(np.eye(4) - B @ np.linalg.pinv(B)) @ D)
    measured = float(np.mean(log.twip[2, w])) - 1.0
    print(f"speed error with observers: measured {measured:.4f} m/s, predicted from D_w "
          f"{predicted[2]:.4f} m/s; D_w = {np.round(D, 3)}")
    assert abs(predicted[2]) > 0.02
    assert measured == pytest.approx(predicted[2], rel=0.2)


def test_twip_observer_cuts_speed_drift_from_a_matched_disturbance(wheel_bias):
    w = _window(wheel_bias["off"], *BIAS_WINDOW)
    drift = {k: abs(float(np.mean(log.twip[2, w]))) for k, log in wheel_bias.items()}
    print(f"wheel torque bias {BIAS} N m per wheel: steady speed error off "
          f"{drift['off'] * 1e3:.2f} mm/s, on {drift['on'] * 1e3:.3f} mm/s")
    assert drift["off"] > 0.02
    assert drift["on"] * 3.0 <= drift["off"]


RUNS = ("balance", "drive_and_turn", "squat", "push", "crouch", "mismatch", "wheel_bias")


@pytest.mark.parametrize("run", RUNS)
def test_commanded_torques_within_limits(run, request):
    runs = request.getfixturevalue(run)
    logs = runs.values() if isinstance(runs, dict) else [runs]
    for log in logs:
        joint = float(np.max(np.abs(log.actuation[JOINTS])))
        wheel = float(np.max(np.abs(log.actuation[WHEELS])))
        print(f"{run}: max |hip/knee| {joint:.2f} N m (over 60 by "
              f"{max(joint - JOINT_LIMIT, 0.0):.1e}), max |wheel| {wheel:.2f} N m "
              f"({log.actuation.shape[1]} commands)")
        assert log.actuation.shape[1] >= 500 * log.t_command[-1]  # every 2 ms command
        assert joint <= JOINT_LIMIT  # (the active-set solve puts a torque on its bound exactly)
        assert wheel <= WHEEL_LIMIT
