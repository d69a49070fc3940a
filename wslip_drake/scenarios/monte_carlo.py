"""Monte Carlo jumps under model mismatch, sensor noise, latency and pushes.

A :class:`MonteCarloConfig` names conditions; each :class:`ConditionConfig`
draws its perturbations (the plant-only :class:`PerturbationConfig` fields,
and the terrain slope) from uniform intervals. Run ``k`` of every condition
uses the seed ``first_seed + k``: its values come from
``numpy.random.default_rng(seed)`` in a fixed field order, and the sensor
noise uses the same seed, so the same seed gives the same run, and two
conditions that differ only in ``observers`` see the same perturbations
(a paired comparison).

:func:`make_cases` expands a config into the sweep's cases,
:func:`run_case` runs one jump (a module-level function, so a process pool or
a dask cluster can run it) and returns its CSV row, and
:func:`condition_stats` aggregates the rows. ``apps/monte_carlo.py`` runs
the cases through :mod:`wslip_drake.sweep` and writes the report.

No ``from __future__ import annotations``: the config dataclasses are read
by ``yaml_load_typed``.
"""

import copy
import dataclasses
import math
import re
from dataclasses import dataclass, field

import numpy as np

from wslip_drake.config import JumpConfig, check_slope_friction
from wslip_drake.config_loader import ConfigError, bounded, check_range
from wslip_drake.perturbations import PerturbationConfig, latency_steps


@dataclass
class Interval:
    """A uniform distribution U[lo, hi]; lo == hi is a fixed value."""

    # Lower end.
    lo: float = 0.0
    # Upper end (>= lo).
    hi: float = 0.0

    @classmethod
    def scalar_form(cls, value: float) -> dict:
        """A plain number x in the YAML means the fixed value U[x, x]."""
        return {"lo": value, "hi": value}

    def sample(self, rng: np.random.Generator) -> float:
        # Always draw, so every field uses the same stream position whatever
        # the intervals are (a fixed field does not shift the others).
        u = rng.random()
        return float(self.lo + (self.hi - self.lo) * u)


def _fixed(value: float):
    return field(default_factory=lambda: Interval(value, value))


#: Condition fields drawn from intervals, and the PerturbationConfig field each sets
#: (in the order of the draws: fields added later come last, so a seed's earlier
#: draws stay the same).
SAMPLED_FIELDS = ("torso_mass_scale", "torso_com_offset_x", "wheel_friction",
                  "push_newtons", "push_time", "slope_deg", "latency",
                  "push_after_touchdown_s", "push_after_takeoff_s")
#: Condition fields copied as they are into PerturbationConfig.
FIXED_FIELDS = ("tilt_noise_deg", "tilt_rate_noise_deg_s", "speed_noise_m_s",
                "push_duration")
#: The IMU's constant biases per torso axis, each drawn from a condition interval
#: (after SAMPLED_FIELDS): value name -> the ConditionConfig interval.
IMU_BIAS_FIELDS = {f"gyro_bias_{a}_deg_s": "gyro_bias_deg_s" for a in "xyz"} | {
    f"accel_bias_{a}_m_s2": "accel_bias_m_s2" for a in "xyz"}


@dataclass
class ConditionConfig:
    """One condition: N seeded jumps with perturbations drawn from these intervals."""

    # Name in the results and the report; conditions that share a name are
    # compared with observers on and off.
    name: str = "nominal"
    # Use the disturbance observers (controllers.use_observers).
    observers: bool = True
    # Simulated torso mass / nominal (PerturbationConfig.torso_mass_scale).
    torso_mass_scale: Interval = _fixed(1.0)
    # Simulated torso CoM shift forward [m].
    torso_com_offset_x: Interval = _fixed(0.0)
    # Effective wheel-ground Coulomb friction coefficient.
    wheel_friction: Interval = _fixed(1.0)
    # Push on the torso along the heading [N] (0: none).
    push_newtons: Interval = _fixed(0.0)
    # Start of the push [s] (simulated time).
    push_time: Interval = _fixed(1.0)
    # Push start after the touchdown instead [s] (PerturbationConfig.push_after_touchdown_s;
    # negative: off, push_time applies).
    push_after_touchdown_s: Interval = _fixed(-1.0)
    # Push start after the take-off instead [s] (negative: off).
    push_after_takeoff_s: Interval = _fixed(-1.0)
    # Duration of the push [s].
    push_duration: float = bounded(0.2, 0.0, 2.0, lo_open=True)
    # Landing-ground slope [deg], upward positive, placed by jump.place_slope (0: flat).
    slope_deg: Interval = _fixed(0.0)
    # Gaussian sensor noise sigmas on the projected state.
    tilt_noise_deg: float = bounded(0.0, 0.0, 10.0)
    # See tilt_noise_deg [deg/s].
    tilt_rate_noise_deg_s: float = bounded(0.0, 0.0, 100.0)
    # See tilt_noise_deg [m/s].
    speed_noise_m_s: float = bounded(0.0, 0.0, 1.0)
    # Actuation latency [s]: a fixed value (a whole number of plant steps) or {lo, hi},
    # each draw rounded to whole plant steps.
    latency: Interval = _fixed(0.0)
    # Run on the IMU, the encoders and the state estimator (estimator.enabled).
    estimator: bool = False
    # The gyroscope's constant bias, each torso axis drawn from this [deg/s] (with the
    # estimator; sensors.imu.gyro_bias).
    gyro_bias_deg_s: Interval = _fixed(0.0)
    # The accelerometer's constant bias, each axis drawn from this [m/s^2].
    accel_bias_m_s2: Interval = _fixed(0.0)

    def validate(self, path: str) -> None:
        prefix = f"{path}." if path else ""
        if not self.name or any(c in self.name for c in ",\n\"'"):
            raise ConfigError(f"{prefix}name: a non-empty name without commas, quotes or "
                              f"newlines; got {self.name!r}")
        ranges = {f.name: f.metadata for f in dataclasses.fields(PerturbationConfig)}
        ranges["slope_deg"] = dict(lo=-10.0, hi=10.0, lo_open=False, hi_open=False)
        for name in SAMPLED_FIELDS:
            interval: Interval = getattr(self, name)
            m = ranges[name]
            for end in ("lo", "hi"):
                check_range(getattr(interval, end), f"{prefix}{name}.{end}", m.get("lo"),
                            m.get("hi"), lo_open=m.get("lo_open", False),
                            hi_open=m.get("hi_open", False))
            if interval.hi < interval.lo:
                raise ConfigError(f"{prefix}{name}.hi: must be >= lo ({interval.lo:g}); "
                                  f"got {interval.hi:g}")
        for name in ("push_after_touchdown_s", "push_after_takeoff_s"):
            interval = getattr(self, name)
            if (interval.lo < 0.0) != (interval.hi < 0.0):
                raise ConfigError(f"{prefix}{name}: both ends negative (off) or both >= 0; "
                                  f"got [{interval.lo:g}, {interval.hi:g}]")
        if self.push_after_touchdown_s.lo >= 0.0 and self.push_after_takeoff_s.lo >= 0.0:
            raise ConfigError(f"{prefix}push_after_takeoff_s: give one push start, after the "
                              f"touchdown or after the take-off, not both")
        for name, limit in (("gyro_bias_deg_s", 10.0), ("accel_bias_m_s2", 1.0)):
            interval = getattr(self, name)
            for end in ("lo", "hi"):
                check_range(getattr(interval, end), f"{prefix}{name}.{end}", -limit, limit)
            if interval.hi < interval.lo:
                raise ConfigError(f"{prefix}{name}.hi: must be >= lo ({interval.lo:g}); "
                                  f"got {interval.hi:g}")
            if not self.estimator and (interval.lo != 0.0 or interval.hi != 0.0):
                raise ConfigError(f"{prefix}{name}: an IMU bias needs estimator: true (without "
                                  f"the estimator the controllers read no IMU)")
        # The steepest slope on the least friction of the intervals.
        steepest = max(self.slope_deg.lo, self.slope_deg.hi, key=abs)
        check_slope_friction(steepest, self.wheel_friction.lo, name=f"{prefix}slope_deg",
                             friction_name=f"{prefix}wheel_friction.lo")


def default_conditions() -> list:
    """The target conditions: two with observers on and off, and the landing
    robustness conditions (observers on; docs/robustness.md)."""
    conditions = []
    for observers in (True, False):
        conditions.append(ConditionConfig(
            name="torso_mass", observers=observers,
            torso_mass_scale=Interval(0.8, 1.2)))
    for observers in (True, False):
        conditions.append(ConditionConfig(
            name="friction_noise_latency", observers=observers,
            wheel_friction=Interval(0.5, 1.0), tilt_noise_deg=0.5,
            latency=Interval(0.002, 0.002)))
    payload = dict(torso_mass_scale=Interval(0.6, 1.4))
    slippery_and_late = dict(wheel_friction=Interval(0.35, 0.6), latency=Interval(0.0, 0.004),
                             tilt_noise_deg=0.5)
    push = dict(push_newtons=Interval(-80.0, 80.0), push_after_touchdown_s=Interval(0.0, 0.6),
                push_duration=0.2)
    conditions += [
        ConditionConfig(name="payload", **payload),
        ConditionConfig(name="slippery_and_late", **slippery_and_late),
        ConditionConfig(name="landing_push", torso_mass_scale=Interval(0.7, 1.3), **push),
        ConditionConfig(name="combined", **payload, **slippery_and_late, **push),
        # The datasheet noise and the encoders' counts (the defaults) with biases.
        ConditionConfig(name="sensors", estimator=True, gyro_bias_deg_s=Interval(-0.5, 0.5),
                        accel_bias_m_s2=Interval(-0.05, 0.05)),
    ]
    return conditions


@dataclass
class MonteCarloConfig:
    """``apps/monte_carlo.py``: seeded jumps per condition."""

    # The nominal jump every run starts from (default 1.0 m at 0.5 m/s).
    jump: JumpConfig = field(default_factory=JumpConfig)
    # Runs per condition.
    runs_per_condition: int = bounded(25, 1, 100000)
    # Seed of each condition's first run; run k uses first_seed + k.
    first_seed: int = bounded(0, 0, 2**31 - 1)
    # The conditions.
    conditions: list[ConditionConfig] = field(default_factory=default_conditions)

    def validate(self, path: str) -> None:
        prefix = f"{path}." if path else ""
        if not self.conditions:
            raise ConfigError(f"{prefix}conditions: give at least one condition")
        step = self.jump.station.time_step
        for i, c in enumerate(self.conditions):
            if c.latency.lo == c.latency.hi:  # a fixed latency: whole plant steps
                latency_steps(c.latency.lo, step, name=f"{prefix}conditions[{i}].latency")
        keys = [(c.name, c.observers) for c in self.conditions]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"{prefix}conditions: two conditions share a name and an "
                              f"observers setting")


def run_id(condition: ConditionConfig, seed: int) -> str:
    return f"{condition.name}-obs_{'on' if condition.observers else 'off'}-{seed:06d}"


def sample_perturbations(condition: ConditionConfig, seed: int,
                         time_step: float = 1e-3) -> dict:
    """The perturbation values of run ``seed`` of ``condition`` (plain floats);
    the latency rounded to whole plant steps of ``time_step``."""
    rng = np.random.default_rng(seed)
    values = {name: getattr(condition, name).sample(rng) for name in SAMPLED_FIELDS}
    values["latency"] = round(values["latency"] / time_step) * time_step
    values.update({name: float(getattr(condition, name)) for name in FIXED_FIELDS})
    values.update({name: getattr(condition, interval).sample(rng)
                   for name, interval in IMU_BIAS_FIELDS.items()})
    values["estimator"] = bool(condition.estimator)
    return values


def make_cases(config: MonteCarloConfig) -> list[dict]:
    """One case per (condition, seed): the row's identity, its values and the jump."""
    cases = []
    for condition in config.conditions:
        for k in range(config.runs_per_condition):
            seed = config.first_seed + k
            cases.append(dict(run_id=run_id(condition, seed), condition=condition.name,
                              observers=condition.observers, seed=seed,
                              values=sample_perturbations(condition, seed,
                                                          config.jump.station.time_step),
                              jump=config.jump))
    return cases


#: The CSV columns: identity, every perturbation value, then the outcome.
RESULT_FIELDS = (
    ("run_id", "condition", "observers", "seed")
    + SAMPLED_FIELDS + FIXED_FIELDS + ("estimator",) + tuple(IMU_BIAS_FIELDS)
    + ("success", "fell", "achieved_apex_m", "apex_error_m", "takeoff_time_s",
       "flight_time_s", "max_abs_tilt_deg", "faults", "failure_reason")
)


def jump_config_for(case: dict) -> JumpConfig:
    """The case's JumpConfig: the nominal jump with the case's perturbations."""
    from wslip_drake.scenarios.jump import place_slope

    config = copy.deepcopy(case["jump"])
    values = case["values"]
    config.controllers.use_observers = bool(case["observers"])
    perturbations = config.perturbations
    for name in SAMPLED_FIELDS + FIXED_FIELDS:
        if name != "slope_deg":
            setattr(perturbations, name, values[name])
    perturbations.noise_seed = int(case["seed"])
    if values.get("estimator"):
        config.estimator.enabled = True
        config.sensors.seed = int(case["seed"])
        config.sensors.imu.gyro_bias = [values[f"gyro_bias_{a}_deg_s"] for a in "xyz"]
        config.sensors.imu.accel_bias = [values[f"accel_bias_{a}_m_s2"] for a in "xyz"]
    if values["slope_deg"] != 0.0:
        place_slope(config, values["slope_deg"])
    return config


def run_case(case: dict) -> dict:
    """One jump of the sweep; returns its CSV row (plain Python values)."""
    from wslip_drake.config_loader import validate
    from wslip_drake.scenarios.jump import simulate_jump
    from wslip_drake.scenarios.jump_summary import summarize_jump
    from wslip_drake.station import ACTUATOR_NAMES
    from wslip_drake.wslip.targets import InfeasibleTargetError

    row = {k: case[k] for k in ("run_id", "condition", "observers", "seed")}
    row.update(case["values"])
    config = jump_config_for(case)
    try:
        validate(config)
        summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    except (ConfigError, InfeasibleTargetError) as e:
        row.update(success=False, fell=False, achieved_apex_m=math.nan,
                   apex_error_m=math.nan, takeoff_time_s=math.nan, flight_time_s=math.nan,
                   max_abs_tilt_deg=math.nan, faults="",
                   failure_reason="not run: " + " ".join(str(e).split()))
        return row
    faults = summary.get("faults", [])
    names = [f["what"] if isinstance(f, dict) else str(f) for f in faults]
    row.update(
        success=bool(summary["success"]), fell=bool(summary["fell"]),
        achieved_apex_m=float(summary["achieved_com_apex_m"]),
        apex_error_m=float(summary["apex_error_m"]),
        takeoff_time_s=float(summary["takeoff_time_s"]),
        flight_time_s=float(summary["flight_time_s"]),
        max_abs_tilt_deg=float(summary["max_abs_tilt_deg"]),
        faults=" ".join(names),
        failure_reason="; ".join(summary["failure_reasons"]),
    )
    return row


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def condition_stats(rows: list[dict]) -> list[dict]:
    """Per (condition, observers): runs, successes, rate and its 95% interval,
    falls, apex error of the runs that flew (mean, std, max |.|), failure reasons."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["condition"], bool(row["observers"])), []).append(row)
    stats = []
    for (name, observers), members in groups.items():
        n = len(members)
        ok = sum(bool(r["success"]) for r in members)
        errors = np.array([float(r["apex_error_m"]) for r in members], dtype=float)
        errors = errors[np.isfinite(errors)]
        reasons: dict[str, int] = {}
        for r in members:
            if not r["success"]:
                for reason in str(r["failure_reason"]).split("; "):
                    # One key per kind of reason: drop the times ("at 3.442 s")
                    # and the protective stop's tilt figures.
                    reason = re.sub(r" at -?[0-9.]+ s\b", "", reason)
                    reason = re.sub(r"^protective stop: fall: .*", "protective stop: fall",
                                    reason)
                    if reason:
                        reasons[reason] = reasons.get(reason, 0) + 1
        lo, hi = wilson_interval(ok, n)
        stats.append(dict(
            condition=name, observers=observers, runs=n, successes=ok, rate=ok / n,
            rate_ci=(lo, hi), falls=sum(bool(r["fell"]) for r in members),
            apex_error_mean=float(np.mean(errors)) if errors.size else math.nan,
            apex_error_std=float(np.std(errors)) if errors.size else math.nan,
            apex_error_max_abs=float(np.max(np.abs(errors))) if errors.size else math.nan,
            apex_errors=errors, failure_reasons=reasons))
    return stats
