#!/usr/bin/env python3
"""Monte Carlo jumps: N seeded jumps per condition under model mismatch, noise and latency.

    python apps/monte_carlo.py                          # the default conditions, 25 runs each
    python apps/monte_carlo.py --runs 50 --workers 2 --out DIR
    python apps/monte_carlo.py --runs 50 --time-workers 1,2 --out DIR   # also time 1 vs 2 workers
    python apps/monte_carlo.py --executor dask --scheduler tcp://HOST:8786 --out DIR
    python apps/monte_carlo.py --out DIR --resume       # finish an interrupted sweep

The default conditions (``wslip_drake/scenarios/monte_carlo.py``):
``torso_mass`` (simulated torso mass scaled by U[0.8, 1.2]) and
``friction_noise_latency`` (wheel friction U[0.5, 1.0], tilt noise sigma
0.5 deg, 2 ms actuation latency), each with the disturbance observers on and
off; and, observers on, ``payload`` (torso x U[0.6, 1.4]),
``slippery_and_late`` (friction U[0.35, 0.6], latency U[0, 4] ms, tilt noise
0.5 deg), ``landing_push`` (+-80 N for 0.2 s from touchdown to 0.6 s after,
torso x U[0.7, 1.3]) and ``combined`` (all of these at once); the nominal
jump is 1.0 m at 0.5 m/s. Change them with ``--config`` / ``--config-text``
(the tree is ``MonteCarloConfig``).

Writes into the output folder:
  results.csv      one row per run (seed, every perturbation value, success, apex error,
                   failure reason), appended as runs finish, sorted at the end
  report.md        success rate (95% interval) and apex error per condition, observers on
                   vs off, the sweep's wall time
  monte_carlo.png  the same as a figure
"""

import json
import math
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.cli import ArgumentParser, UsageError, check_flag, prepare_out_dir, run_app  # noqa: E402
from wslip_drake.config import load_app_config  # noqa: E402
from wslip_drake.config_loader import add_config_arguments  # noqa: E402
from wslip_drake.scenarios.monte_carlo import (  # noqa: E402
    RESULT_FIELDS,
    MonteCarloConfig,
    condition_stats,
    make_cases,
    run_case,
)
from wslip_drake.sweep import (  # noqa: E402
    add_sweep_arguments,
    check_sweep_arguments,
    open_executor,
    run_sweep,
)
from wslip_drake.visualization import write_atomic  # noqa: E402

#: The targets: condition -> minimum success rate with observers on.
TARGETS = {"torso_mass": 0.95, "friction_noise_latency": 0.90, "payload": 0.95,
           "slippery_and_late": 0.95, "landing_push": 0.90, "combined": 0.85}


def _parse_workers_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--time-workers: expected comma-separated worker counts in "
                         f"[1, 256], got {text!r}") from None
    if not values:
        raise UsageError("--time-workers: give at least one worker count")
    for v in values:
        check_flag(v, "--time-workers", 1, 256)
    return values


def _describe(condition) -> str:
    parts = []
    pushed = condition.push_newtons.lo != 0.0 or condition.push_newtons.hi != 0.0
    for name in ("torso_mass_scale", "torso_com_offset_x", "wheel_friction", "push_newtons",
                 "push_after_touchdown_s", "push_after_takeoff_s", "slope_deg"):
        interval = getattr(condition, name)
        nominal = {"torso_mass_scale": 1.0, "wheel_friction": 1.0,
                   "push_after_touchdown_s": -1.0, "push_after_takeoff_s": -1.0}.get(name, 0.0)
        if interval.lo != interval.hi:
            parts.append(f"{name} U[{interval.lo:g}, {interval.hi:g}]")
        elif interval.lo != nominal:
            parts.append(f"{name} {interval.lo:g}")
        if name == "push_newtons" and pushed:
            parts.append(f"for {condition.push_duration:g} s")
            t = condition.push_time
            if condition.push_after_touchdown_s.lo < 0 and condition.push_after_takeoff_s.lo < 0:
                parts.append(f"push_time U[{t.lo:g}, {t.hi:g}]" if t.lo != t.hi
                             else f"push_time {t.lo:g}")
    for name, unit in (("tilt_noise_deg", "deg"), ("tilt_rate_noise_deg_s", "deg/s"),
                       ("speed_noise_m_s", "m/s")):
        if getattr(condition, name):
            parts.append(f"{name.rsplit('_noise', 1)[0]} noise sigma "
                         f"{getattr(condition, name):g} {unit}")
    latency = condition.latency
    if latency.lo != latency.hi:
        parts.append(f"latency U[{1e3 * latency.lo:g}, {1e3 * latency.hi:g}] ms")
    elif latency.lo:
        parts.append(f"latency {1e3 * latency.lo:g} ms")
    return ", ".join(parts) or "nominal"


def plot_report(stats, path) -> None:
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    labels = [f"{s['condition']}\nobservers {'on' if s['observers'] else 'off'}" for s in stats]
    x = np.arange(len(stats))
    rates = np.array([100 * s["rate"] for s in stats])
    lo = rates - np.array([100 * s["rate_ci"][0] for s in stats])
    hi = np.array([100 * s["rate_ci"][1] for s in stats]) - rates
    colors = ["#3182bd" if s["observers"] else "#9ecae1" for s in stats]
    ax1.bar(x, rates, color=colors, yerr=[lo, hi], capsize=4)
    for name, target in TARGETS.items():
        for k, s in enumerate(stats):
            if s["condition"] == name and s["observers"]:
                ax1.plot([k - 0.4, k + 0.4], [100 * target] * 2, "k--", lw=1)
    ax1.set_xticks(x, labels, fontsize=7)
    ax1.set_ylabel("success [%] (95% interval; dashed: target)")
    ax1.set_ylim(0, 105)
    data = [1e3 * s["apex_errors"] if s["apex_errors"].size else [np.nan] for s in stats]
    ax2.boxplot(data, tick_labels=labels)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_ylabel("apex error [mm] (runs that flew)")
    ax2.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(path, config, stats, timings, command) -> None:
    jump = config.jump
    lines = [
        "# Monte Carlo jumps",
        "",
        f"Command: `{command}`",
        "",
        f"Nominal jump: CoM apex {jump.apex:g} m at {jump.speed:g} m/s; "
        f"{config.runs_per_condition} runs per condition, seeds {config.first_seed} to "
        f"{config.first_seed + config.runs_per_condition - 1} (run k of every condition uses "
        f"the same seed, so observers on and off see the same perturbations). "
        "Perturbations act on the simulated plant only; the controllers keep the nominal "
        "model.",
        "",
        "| condition | perturbations | observers | runs | success | 95% interval | falls | "
        "apex error mean ± std [mm] | max abs error [mm] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    by_key = {(c.name, c.observers): c for c in config.conditions}
    for s in stats:
        c = by_key[(s["condition"], s["observers"])]
        lo, hi = s["rate_ci"]
        lines.append(
            f"| {s['condition']} | {_describe(c)} | {'on' if s['observers'] else 'off'} | "
            f"{s['runs']} | {100 * s['rate']:.0f}% ({s['successes']}/{s['runs']}) | "
            f"{100 * lo:.0f}–{100 * hi:.0f}% | {s['falls']} | "
            f"{1e3 * s['apex_error_mean']:+.1f} ± {1e3 * s['apex_error_std']:.1f} | "
            f"{1e3 * s['apex_error_max_abs']:.1f} |")
    lines += ["", "## Targets (observers on)", ""]
    for name, target in TARGETS.items():
        on = [s for s in stats if s["condition"] == name and s["observers"]]
        off = [s for s in stats if s["condition"] == name and not s["observers"]]
        if not on:
            continue
        verdict = "met" if on[0]["rate"] >= target else "NOT met"
        text = (f"- `{name}`: {100 * on[0]['rate']:.0f}% with observers on against a target "
                f"of ≥ {100 * target:.0f}%: {verdict}")
        if off:
            delta = 100 * (on[0]["rate"] - off[0]["rate"])
            err_on = np.mean(np.abs(on[0]["apex_errors"])) if on[0]["apex_errors"].size \
                else math.nan
            err_off = np.mean(np.abs(off[0]["apex_errors"])) if off[0]["apex_errors"].size \
                else math.nan
            text += (f"; observers off: {100 * off[0]['rate']:.0f}% ({delta:+.0f} points "
                     f"for the observers; mean |apex error| {1e3 * err_on:.1f} mm with "
                     f"observers, {1e3 * err_off:.1f} mm without)")
        lines.append(text + ".")
    failures = {}
    for s in stats:
        for reason, count in s["failure_reasons"].items():
            key = (s["condition"], "on" if s["observers"] else "off", reason)
            failures[key] = failures.get(key, 0) + count
    if failures:
        lines += ["", "## Failure reasons", "", "| condition | observers | reason | runs |",
                  "|---|---|---|---|"]
        for (name, obs, reason), count in sorted(failures.items()):
            cell = reason.replace("|", "\\|")  # a literal pipe inside a table cell
            lines.append(f"| {name} | {obs} | {cell} | {count} |")
    lines += ["", "## Sweep time", ""]
    for t in timings:
        lines.append(f"- {t['runs']} runs on {t['workers']} {t['executor']} worker(s): "
                     f"{t['wall_s']:.0f} s wall ({t['wall_s'] / max(t['runs'], 1):.2f} s "
                     f"per run)" + (" (resumed rows not counted)" if t.get("resumed") else ""))
    if len(timings) > 1:
        base = timings[0]
        for t in timings[1:]:
            lines.append(f"- speed-up of {t['workers']} over {base['workers']} worker(s): "
                         f"{base['wall_s'] / t['wall_s']:.2f}× (identical rows in both: "
                         f"{'yes' if t['identical'] else 'NO'})")
    lines += ["", "![success and apex error per condition](monte_carlo.png)", ""]
    write_atomic(path, "\n".join(lines))


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=None,
                        help="runs per condition, in [1, 100000] (default: the config's, 25)")
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    parser.add_argument("--time-workers", default=None, metavar="N,M",
                        help="run the whole sweep once per worker count (e.g. 1,2), check "
                             "that the rows agree, and report each wall time")
    add_sweep_arguments(parser)
    add_config_arguments(parser)
    args = parser.parse_args(argv)

    check_sweep_arguments(args)
    config = load_app_config(MonteCarloConfig, args)
    if args.runs is not None:
        config.runs_per_condition = int(check_flag(args.runs, "--runs", 1, 100000))
    worker_counts = [args.workers]
    if args.time_workers is not None:
        if args.resume:
            raise UsageError("--time-workers: cannot be combined with --resume (a resumed "
                             "sweep's wall time is not the sweep's)")
        worker_counts = _parse_workers_list(args.time_workers)
    cases = make_cases(config)
    out = prepare_out_dir(args.out, "monte-carlo")  # all input checked: now write

    timings, reference_rows = [], None
    for k, workers in enumerate(worker_counts):
        csv_path = out / "results.csv" if k == 0 else out / f".timing-{workers}-workers.csv"
        if k > 0 and csv_path.exists():
            csv_path.unlink()
        start = time.perf_counter()
        with open_executor(args.executor, workers, args.scheduler) as executor:
            result = run_sweep(cases, run_case, csv_path=csv_path, fieldnames=RESULT_FIELDS,
                               executor=executor, resume=args.resume and k == 0,
                               progress=not args.no_progress,
                               desc=f"monte carlo ({workers} worker{'s' * (workers > 1)})")
        wall = time.perf_counter() - start
        timing = dict(workers=workers, executor=args.executor, runs=result.n_new, wall_s=wall,
                      resumed=result.n_resumed)
        if k == 0:
            reference_rows = result.rows
        else:
            timing["identical"] = csv_path.read_bytes() == (out / "results.csv").read_bytes()
            csv_path.unlink()
        timings.append(timing)

    stats = condition_stats(reference_rows)
    order = {(c.name, c.observers): i for i, c in enumerate(config.conditions)}
    stats.sort(key=lambda s: order[(s["condition"], s["observers"])])
    plot_report(stats, out / "monte_carlo.png")
    command = "python apps/monte_carlo.py " + " ".join(_argv_for_report())
    write_report(out / "report.md", config, stats, timings, command.strip())
    for s in stats:
        print(f"{s['condition']:>24} observers {'on ' if s['observers'] else 'off'}: "
              f"success {100 * s['rate']:5.1f}% ({s['successes']}/{s['runs']}), apex error "
              f"{1e3 * s['apex_error_mean']:+.1f} ± {1e3 * s['apex_error_std']:.1f} mm")
    for t in timings:
        print(f"{t['runs']} runs on {t['workers']} worker(s): {t['wall_s']:.1f} s")
    print(json.dumps(dict(timings=[{k: v for k, v in t.items()} for t in timings],
                          success={f"{s['condition']}/obs_{'on' if s['observers'] else 'off'}":
                                   s["rate"] for s in stats}),
                     default=lambda v: None if isinstance(v, float) and math.isnan(v) else v))
    print(f"wrote {out}/results.csv, report.md, monte_carlo.png")
    return 0


def _argv_for_report() -> list[str]:
    import sys

    return [a if " " not in a else repr(a) for a in sys.argv[1:]]


if __name__ == "__main__":
    run_app(main)
