"""The estimator's complementary tilt filter (projection.TiltFilter)."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.projection import TiltFilter, TiltFilterConfig
from wslip_drake.scenarios.jump import make_jump_diagram

H = 0.002
# A tilt swinging 5 deg at 2 Hz, and its exact rate.
AMPLITUDE, OMEGA = math.radians(5.0), 2.0 * math.pi * 2.0


def _true(t):
    return AMPLITUDE * np.sin(OMEGA * t), AMPLITUDE * OMEGA * np.cos(OMEGA * t)


def _run(tilt_meas, rate_meas, config=None):
    """Filter outputs (wslip, twip) every tick for measurements held per tick."""
    config = config if config is not None else TiltFilterConfig()
    n = len(tilt_meas)
    times = H * np.arange(n + 1)
    wslip = np.zeros((8, n + 1))
    wslip[[0, 1, 2, 4]] = np.array([[0.3], [0.08], [0.7], [0.5]])  # pass-through entries
    wslip[3, :n], wslip[7, :n] = tilt_meas, rate_meas
    wslip[:, n] = wslip[:, n - 1]
    twip = np.zeros((4, n + 1))
    twip[0], twip[1], twip[2] = wslip[3], wslip[7], 0.5
    builder = DiagramBuilder()
    filt = builder.AddNamedSystem("tilt_filter", TiltFilter(config))
    for name, values in (("wslip_state", wslip), ("twip_state", twip)):
        source = builder.AddSystem(TrajectorySource(
            PiecewisePolynomial.ZeroOrderHold(times, values)))
        builder.Connect(source.get_output_port(), filt.GetInputPort(name))
    logs = []
    for name in ("wslip_state", "twip_state"):
        log = builder.AddSystem(VectorLogSink(8 if name == "wslip_state" else 4, H))
        builder.Connect(filt.GetOutputPort(name), log.get_input_port())
        logs.append(log)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(H * (n - 1) + 1e-9)
    context = simulator.get_context()
    return [log.FindLog(context).data() for log in logs], wslip, twip


def test_noise_free_tilt_passes_with_tiny_error_and_the_rest_unchanged():
    t = H * np.arange(1000)
    theta, rate = _true(t)
    (w, tw), wslip, twip = _run(theta, rate)
    n = w.shape[1]
    # Lag-free by the rate: the trapezoid's error is h^2 thetadddot-sized,
    # against a 5 deg swing (a plain 20 ms low-pass would be 1.2 deg off:
    # 5 deg * omega tau / sqrt(1 + (omega tau)^2), omega tau = 0.25).
    assert np.max(np.abs(w[3] - theta[:n])) < math.radians(0.01)
    assert np.max(np.abs(tw[0] - theta[:n])) < math.radians(0.01)
    for row in (0, 1, 2, 4, 5, 6, 7):
        np.testing.assert_allclose(w[row], wslip[row, :n], atol=1e-12)
    for row in (1, 2, 3):
        np.testing.assert_allclose(tw[row], twip[row, :n], atol=1e-12)


@pytest.mark.parametrize("gain", [0.1, 0.3])
def test_white_tilt_noise_is_cut_as_the_closed_form_says(gain):
    rng = np.random.default_rng(7)
    t = H * np.arange(5000)
    theta, rate = _true(t)
    sigma = math.radians(0.5)
    (w, _), _, _ = _run(theta + sigma * rng.standard_normal(len(t)), rate,
                        TiltFilterConfig(gain=gain))
    error = w[3, 100:] - theta[100:w.shape[1]]
    # First-order filter est_k = (1 - a) est_{k-1} + a meas_k on white noise:
    # variance a / (2 - a) of the measurement's.
    expected = sigma * math.sqrt(gain / (2.0 - gain))
    assert np.std(error) == pytest.approx(expected, rel=0.1)
    assert abs(np.mean(error)) < 0.2 * expected


def test_a_non_finite_tilt_passes_through_and_the_estimate_restarts():
    t = H * np.arange(400)
    theta, rate = _true(t)
    meas = theta + math.radians(1.0)  # a 1 deg offset the filter would pull in slowly
    meas[:100] = theta[:100]
    meas[100:150] = np.nan
    (w, tw), _, _ = _run(meas, rate)
    # (Log column k: the output at tick k, from the measurement of tick k.)
    assert np.all(np.isnan(w[3, 100:150])) and np.all(np.isnan(tw[0, 100:150]))
    # The first finite sample restarts from the measurement itself.
    assert w[3, 150] == pytest.approx(meas[150], abs=1e-12)
    assert np.all(np.isfinite(w[3, 150:]))


def test_gain_one_is_no_filter_and_bad_gains_are_one_line_errors():
    config = load_config(JumpConfig, text="tilt_filter: {gain: 1.0}")
    names = {s.get_name() for s in make_jump_diagram(config).diagram.GetSystems()}
    assert "tilt_filter" not in names
    for text in ("tilt_filter: {gain: 0.0}", "tilt_filter: {gain: 1.5}"):
        with pytest.raises(ConfigError) as error:
            load_config(JumpConfig, text=text)
        assert "tilt_filter.gain" in str(error.value)
        assert "\n" not in str(error.value)
