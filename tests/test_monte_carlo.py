"""Monte Carlo sweeps: seeded sampling, determinism, the report."""

import csv
import dataclasses

import numpy as np
import pytest
from conftest import run_app
from scipy.stats import binomtest

from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.perturbations import PerturbationConfig
from wslip_drake.scenarios.monte_carlo import (
    RESULT_FIELDS,
    SAMPLED_FIELDS,
    ConditionConfig,
    Interval,
    MonteCarloConfig,
    jump_config_for,
    make_cases,
    sample_perturbations,
    wilson_interval,
)


def test_sampling_is_seeded_within_intervals_and_paired():
    config = MonteCarloConfig(runs_per_condition=40)
    cases = make_cases(config)
    assert len(cases) == 40 * len(config.conditions)
    assert len({c["run_id"] for c in cases}) == len(cases)
    by_id = {}
    for case in cases:
        by_id.setdefault((case["condition"], case["seed"]), []).append(case)
        condition = next(c for c in config.conditions if c.name == case["condition"]
                         and c.observers == case["observers"])
        for name in SAMPLED_FIELDS:
            interval = getattr(condition, name)
            assert interval.lo <= case["values"][name] <= interval.hi
    # Observers on and off see the same perturbations for the same seed (the
    # conditions that run both).
    paired = {c.name for c in config.conditions if not c.observers}
    assert paired == {"torso_mass", "friction_noise_latency"}
    for (name, _), pair in by_id.items():
        if name not in paired:
            assert len(pair) == 1
            continue
        assert len(pair) == 2 and pair[0]["values"] == pair[1]["values"]
        assert {p["observers"] for p in pair} == {True, False}
    masses = [c["values"]["torso_mass_scale"] for c in cases
              if c["condition"] == "torso_mass" and c["observers"]]
    assert 0.8 <= min(masses) < 0.85 and 1.15 < max(masses) <= 1.2  # covers the interval
    condition = config.conditions[0]
    assert sample_perturbations(condition, 7) == sample_perturbations(condition, 7)
    assert sample_perturbations(condition, 7) != sample_perturbations(condition, 8)


def test_every_perturbation_field_has_a_column():
    """results.csv has every perturbation value (the PerturbationConfig fields
    the conditions set, and the slope)."""
    fields = {f.name for f in dataclasses.fields(PerturbationConfig)}
    for name in SAMPLED_FIELDS:
        assert name in RESULT_FIELDS
        assert name in fields or name == "slope_deg"
    for name in ("tilt_noise_deg", "latency", "wheel_friction", "push_newtons", "seed",
                 "success", "apex_error_m", "failure_reason"):
        assert name in RESULT_FIELDS


@pytest.mark.parametrize("text, needle", [
    ("conditions: [{name: a, torso_mass_scale: {lo: 1.3, hi: 1.1}}]",
     "conditions[0].torso_mass_scale.hi: must be >= lo (1.3)"),
    ("conditions: [{name: a, torso_mass_scale: {lo: 0.1, hi: 1.1}}]",
     "conditions[0].torso_mass_scale.lo: 0.1 is outside the allowed range [0.5, 2]"),
    ("conditions: [{name: a, wheel_friction: {lo: 0.05, hi: 0.1}, slope_deg: {lo: 8, hi: 8}}]",
     "conditions[0].slope_deg: a 8 deg slope needs a friction coefficient of at least 0.141"),
    ("conditions: []", "conditions: give at least one condition"),
    ("conditions: [{name: a}, {name: a}]", "conditions: two conditions share a name"),
    ("runs_per_condition: 0", "runs_per_condition: 0 is outside the allowed range"),
    ("jump: {apex: 3.0}", "jump.apex: 3 m cannot be reached (leg force limit)"),
    ("conditions: [{name: a, latency: 0.0025}]",
     "conditions[0].latency: 0.0025 s is not a whole number of plant time steps"),
    ("conditions: [{name: a, latency: {lo: 0, hi: 0.005}}]",
     "conditions[0].latency.hi: 0.005 is outside the allowed range [0, 0.004]"),
    ("conditions: [{name: a, push_after_touchdown_s: {lo: -1, hi: 0.5}}]",
     "conditions[0].push_after_touchdown_s: both ends negative (off) or both >= 0"),
    ("conditions: [{name: a, push_after_touchdown_s: 0.1, push_after_takeoff_s: 0.1}]",
     "conditions[0].push_after_takeoff_s: give one push start"),
    ("conditions: [{name: a, latency: true}]",
     "conditions[0].latency: expected a number or a mapping"),
])
def test_bad_config_names_the_field(text, needle):
    with pytest.raises(ConfigError) as info:
        load_config(MonteCarloConfig, text=text)
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_latency_is_a_number_or_an_interval_drawn_in_whole_plant_steps():
    """``latency: 0.003`` keeps its meaning (U[0.003, 0.003]); {lo, hi} draws
    are uniform and rounded to whole 1 ms plant steps, so all of 0-4 ms occur
    (the ends half as often) and nothing in between."""
    config = load_config(MonteCarloConfig, text=(
        "runs_per_condition: 400\n"
        "conditions: [{name: fixed, latency: 0.003}, {name: drawn, latency: {lo: 0, hi: 0.004}}]"))
    fixed, drawn = config.conditions
    assert (fixed.latency.lo, fixed.latency.hi) == (0.003, 0.003)
    values = np.array([c["values"]["latency"] for c in make_cases(config)])
    assert set(np.round(values[:400] * 1e3, 9)) == {3.0}
    steps = values[400:] * 1e3
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    counts = np.array([np.sum(np.round(steps) == k) for k in range(5)])
    assert counts.sum() == 400 and np.all(counts > 0)
    # Rounding U[0, 4] ms: P(0) = P(4) = 1/8, P(1..3) = 1/4 (binomial 99.9% bounds).
    for k, p in enumerate([0.125, 0.25, 0.25, 0.25, 0.125]):
        assert binomtest(int(counts[k]), 400, p).pvalue > 1e-3


def test_a_push_after_the_touchdown_reaches_the_jump():
    config = load_config(MonteCarloConfig, text=(
        "runs_per_condition: 2\nconditions: [{name: a, push_newtons: {lo: -80, hi: 80}, "
        "push_after_touchdown_s: {lo: 0, hi: 0.6}}]"))
    for case in make_cases(config):
        perturbations = jump_config_for(case).perturbations
        assert 0.0 <= perturbations.push_after_touchdown_s <= 0.6
        assert perturbations.push_event == ("touchdown", perturbations.push_after_touchdown_s)
        assert perturbations.push_after_takeoff_s < 0.0


@pytest.mark.parametrize("k, n", [(19, 20), (0, 10), (10, 10), (37, 50)])
def test_wilson_interval_matches_scipy(k, n):
    lo, hi = wilson_interval(k, n)
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert lo == pytest.approx(ref.low, abs=2e-3)  # scipy uses the exact 97.5% quantile
    assert hi == pytest.approx(ref.high, abs=2e-3)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_same_seed_same_rows_different_seed_different_rows(tmp_path):
    """Two runs with the same seed give byte-identical CSVs; another seed does not.
    The condition perturbs everything at once (mass, CoM, friction, noise,
    latency, a push) so any nondeterminism would show."""
    condition = ("{name: mixed, torso_mass_scale: {lo: 0.9, hi: 1.1}, "
                 "torso_com_offset_x: {lo: -0.01, hi: 0.01}, wheel_friction: {lo: 0.7, hi: 1.0}, "
                 "push_newtons: {lo: -10, hi: 10}, push_time: {lo: 0.5, hi: 1.0}, "
                 "tilt_noise_deg: 0.3, speed_noise_m_s: 0.01, latency: 0.001}")
    text = f"runs_per_condition: 1\nconditions: [{condition}]"
    outs = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        out = tmp_path / name
        result = run_app("monte_carlo", "--config-text", f"{text}\nfirst_seed: {seed}",
                         "--workers", "1", "--no-progress", "--out", out)
        assert result.returncode == 0, result.stderr
        outs.append(out)
    a, b, c = (o / "results.csv" for o in outs)
    assert a.read_bytes() == b.read_bytes()
    (row_a,), (row_c,) = _rows(a), _rows(c)
    assert row_a["seed"] == "3" and row_c["seed"] == "4"
    assert row_a["torso_mass_scale"] != row_c["torso_mass_scale"]
    assert set(row_a) == set(RESULT_FIELDS) | {"error"}
    report = (outs[0] / "report.md").read_text()
    assert "| mixed |" in report and "Sweep time" in report
    assert (outs[0] / "monte_carlo.png").stat().st_size > 10_000
    # The recorded values are what the seed draws.
    expected = sample_perturbations(ConditionConfig(
        torso_mass_scale=Interval(0.9, 1.1), torso_com_offset_x=Interval(-0.01, 0.01),
        wheel_friction=Interval(0.7, 1.0), push_newtons=Interval(-10, 10),
        push_time=Interval(0.5, 1.0), latency=Interval(0.001, 0.001)), 3)
    for name in SAMPLED_FIELDS:
        assert float(row_a[name]) == pytest.approx(expected[name], rel=0, abs=0)
    assert np.isfinite(float(row_a["max_abs_tilt_deg"]))


def test_the_sensors_condition_runs_on_the_estimate_with_drawn_imu_biases():
    config = MonteCarloConfig(runs_per_condition=30)
    (sensors,) = [c for c in config.conditions if c.name == "sensors"]
    cases = [c for c in make_cases(config) if c["condition"] == "sensors"]
    gyro, accel = [], []
    for case in cases:
        jump = jump_config_for(case)
        assert jump.estimator.enabled
        assert jump.sensors.seed == case["seed"]
        gyro += jump.sensors.imu.gyro_bias
        accel += jump.sensors.imu.accel_bias
        assert jump.sensors.imu.gyro_bias == [case["values"][f"gyro_bias_{a}_deg_s"]
                                              for a in "xyz"]
    assert sensors.gyro_bias_deg_s.lo <= min(gyro) < -0.4 and 0.4 < max(gyro) <= 0.5
    assert -0.05 <= min(accel) < -0.04 and 0.04 < max(accel) <= 0.05
    # The other conditions keep the truth in the loop and unbiased sensors.
    other = jump_config_for(make_cases(config)[0])
    assert not other.estimator.enabled and other.sensors.imu.gyro_bias == [0.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match="gyro_bias_deg_s: an IMU bias needs estimator"):
        ConditionConfig(name="x", gyro_bias_deg_s=Interval(-0.5, 0.5)).validate("")
