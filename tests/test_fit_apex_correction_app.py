"""apps/fit_apex_correction.py: the fit is a least-squares line (checked
against numpy.polyfit), and the configured correction fits the current code.

The second test reruns the seven fitting jumps (about 20 s): if a change to
the planners, controllers or station moves the robot's apex, it fails and
says to refit (the app prints the new constants)."""

import json

import numpy as np
import pytest

from wslip_drake.scenarios.apex_fit import fit_line

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow

# How far the configured correction may be from the jumps it is fitted on.
TOLERANCE_M = 0.005


def test_fit_line_is_least_squares():
    rng = np.random.default_rng(3)
    template = rng.uniform(0.8, 1.1, 7)
    robot = -0.4 + 1.55 * template + 0.003 * rng.standard_normal(7)
    slope, offset = np.polyfit(template, robot, 1)
    assert fit_line(template, robot) == pytest.approx((offset, slope), abs=1e-12)


def test_the_configured_correction_fits_the_current_code(app_runner):
    result = app_runner("fit_apex_correction", "--workers", "2")
    assert result.returncode == 0, result.stderr
    fit = json.loads(result.stdout.strip().splitlines()[-1])
    assert len(fit["jumps"]) == 7
    # Least squares: no line has a smaller RMS residual than the refit.
    assert fit["refit_rms_residual_m"] <= fit["configured_rms_residual_m"] + 1e-12
    assert fit["configured_max_residual_m"] < TOLERANCE_M, (
        f"refit: apex_fit_offset {fit['offset']:.3f}, apex_fit_slope {fit['slope']:.3f}")


def test_zero_workers_is_a_one_line_error(app_runner):
    result = app_runner("fit_apex_correction", "--workers", "0")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "fit_apex_correction.py: error: --workers: 0 is outside the allowed range [1, 256]"]
