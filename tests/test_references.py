"""TrackingReference sampling and the TV-LQR's gain schedule.

References: the trajectories' own ``value`` / ``EvalDerivative`` (with the
documented end-of-plan hold: values clamp, rates are zero outside the plan),
and a linear interpolation of the schedule's node arrays written here.
"""

import copy

import numpy as np
import pytest

from wslip_drake.control.gain_schedule import GainSchedule
from wslip_drake.control.references import constant_reference, reference_from_samples

TIMES = np.linspace(1.0, 3.0, 41)


def _reference():
    return reference_from_samples(
        TIMES,
        leg_length=0.6 + 0.1 * np.sin(3.0 * TIMES),
        tilt=0.05 * np.cos(2.0 * TIMES),
        forward_speed=0.5 * TIMES,
        yaw_rate=0.2 * np.sin(TIMES),
        wheel_torque=1.5 * np.cos(TIMES))


def _expected(ref, t):
    """The sample by hand from the trajectories (clamped, zero rates outside)."""
    inside = ref.leg_length.start_time() <= t <= ref.leg_length.end_time()
    tc = min(max(t, ref.leg_length.start_time()), ref.leg_length.end_time())

    def val(pp):
        return pp.value(tc)[0, 0]

    def der(pp, k):
        return pp.EvalDerivative(tc, k)[0, 0] if inside else 0.0

    return dict(leg_length=val(ref.leg_length), leg_length_rate=der(ref.leg_length, 1),
                leg_length_accel=der(ref.leg_length, 2), tilt=val(ref.tilt),
                tilt_rate=der(ref.tilt, 1), forward_speed=val(ref.forward_speed),
                forward_accel=der(ref.forward_speed, 1), yaw_rate=val(ref.yaw_rate),
                wheel_torque=val(ref.wheel_torque))


@pytest.mark.parametrize("t", [0.0, 1.0, 1.37, 2.5, 3.0, 4.2])
def test_samples_match_the_trajectories_and_each_other(t):
    ref = _reference()
    expected = _expected(ref, t)
    sample = ref.sample(t)
    for name, value in expected.items():
        assert getattr(sample, name) == pytest.approx(value, abs=1e-12), name
    # The 500 Hz path's vector, in ReferenceSample's order.
    values = ref.sample_values(t)
    for i, name in enumerate(type(sample)._fields):
        assert values[i] == pytest.approx(expected[name], abs=1e-12), name
    assert (ref.t_start, ref.t_end) == (1.0, 3.0)


def test_a_constant_reference_has_zero_rates():
    ref = constant_reference(leg_length=0.7, forward_speed=1.0, t_end=5.0)
    sample = ref.sample(2.0)
    assert (sample.leg_length, sample.forward_speed) == (0.7, 1.0)
    assert sample.leg_length_rate == sample.leg_length_accel == sample.forward_accel == 0.0


def test_gain_schedule_is_immutable_and_interpolates_linearly():
    rng = np.random.default_rng(2)
    times = np.array([0.0, 0.02, 0.05, 0.1])
    K, A, B = rng.normal(size=(4, 2, 4)), rng.normal(size=(4, 4, 4)), rng.normal(size=(4, 4, 2))
    schedule = GainSchedule(version=1, times=times, K=K.copy(), A=A.copy(), B=B.copy(),
                            truncated=False, constant=False, count=1)
    # Shared by copies (Drake copies abstract state at every update), and
    # read-only so that sharing is safe.
    assert copy.deepcopy(schedule) is schedule and copy.copy(schedule) is schedule
    with pytest.raises(ValueError):
        schedule.K[0, 0, 0] = 1.0
    for t, (i, w) in [(-1.0, (0, 0.0)), (0.0, (0, 0.0)), (0.03, (1, 1 / 3)),
                      (0.1, (2, 1.0)), (7.0, (2, 1.0))]:
        j = min(i + 1, 3)
        K_t, A_t, B_t, B_pinv_t = schedule.at(t)
        np.testing.assert_allclose(K_t, (1 - w) * K[i] + w * K[j], atol=1e-12)
        np.testing.assert_allclose(A_t, (1 - w) * A[i] + w * A[j], atol=1e-12)
        np.testing.assert_allclose(B_t, (1 - w) * B[i] + w * B[j], atol=1e-12)
        pinv = [np.linalg.pinv(b) for b in B]
        np.testing.assert_allclose(B_pinv_t, (1 - w) * pinv[i] + w * pinv[j], atol=1e-12)
    # Before initialisation: no feedback.
    K0, *_ = GainSchedule.empty().at(0.3)
    np.testing.assert_array_equal(K0, np.zeros((2, 4)))


def test_the_sampling_table_matches_other_kinds_of_trajectory():
    """Zero-order holds, first-order holds and a quintic with uneven
    segments (the planner's kind) against their own value / EvalDerivative,
    at the breaks, between them and outside."""
    from pydrake.trajectories import PiecewisePolynomial

    from wslip_drake.control.references import ControlMode, TrackingReference

    breaks = np.array([0.5, 0.7, 1.3, 1.4, 2.0])
    rng = np.random.default_rng(7)
    quintic = PiecewisePolynomial.LagrangeInterpolatingPolynomial(
        np.linspace(0.5, 2.0, 6), rng.normal(size=(1, 6)))
    quintic.ConcatenateInTime(PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        [2.0, 2.3, 2.9], np.array([[quintic.value(2.0)[0, 0], 0.3, -0.2]]),
        np.zeros((1, 1)), np.zeros((1, 1))))
    ref = TrackingReference(
        mode=ControlMode.STANCE,
        leg_length=quintic,
        tilt=PiecewisePolynomial.FirstOrderHold(breaks, rng.normal(size=(1, 5))),
        forward_speed=PiecewisePolynomial.ZeroOrderHold(breaks, rng.normal(size=(1, 5))),
        yaw_rate=PiecewisePolynomial.FirstOrderHold([0.0, 4.0], [[0.1, -0.3]]),
        wheel_torque=PiecewisePolynomial.ZeroOrderHold([1.0, 1.1], [[2.0, 2.0]]))
    times = [0.0, 0.5, 0.6, 0.7, 1.3, 1.35, 2.0, 2.3, 2.5, 2.9, 3.5, *rng.uniform(0.4, 3.0, 20)]
    for t in times:
        expected = _expected(ref, t)
        sample = ref.sample(t)
        for name, value in expected.items():
            assert getattr(sample, name) == pytest.approx(value, rel=1e-12, abs=1e-12), (name, t)
