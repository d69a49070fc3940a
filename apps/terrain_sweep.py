#!/usr/bin/env python3
"""Sweep steps up, steps down and gaps over speeds: plan each jump, simulate what plans.

    python apps/terrain_sweep.py --out docs/terrain --workers 2

For every case (steps up 0.1-0.4 m, down 0.1-0.5 m, gaps 0.2-0.6 m, speeds
0.3-1.2 m/s) the planner picks the lowest apex that clears and places the
edge; a case it refuses records the limit it named. Writes into --out:
  runs.csv         one row per case (resumable with --resume)
  success_map.png  per obstacle: success (green), planned but failed in
                   simulation (orange), refused by the planner (grey)
  report.md        the table, with the limiting constraint of each failure
--config / --config-text set the jumps' configuration (each case its speed
and terrain).

Exit status 0 when the sweep ran (whatever its results), 2 for bad input,
130 when interrupted (the rows so far are kept).
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.cli import ArgumentParser, UsageError, check_flag, run_app  # noqa: E402
from wslip_drake.config import JumpConfig, load_app_config  # noqa: E402
from wslip_drake.config_loader import add_config_arguments  # noqa: E402
from wslip_drake.scenarios.terrain_sweep import (  # noqa: E402
    FIELDS,
    GAPS,
    KINDS,
    SPEEDS,
    STEPS_DOWN,
    STEPS_UP,
    run_terrain_case,
    terrain_cases,
)
from wslip_drake.sweep import (  # noqa: E402
    add_sweep_arguments,
    check_sweep_arguments,
    open_executor,
    run_sweep,
)
from wslip_drake.visualization import write_atomic  # noqa: E402

PANELS = (("step_up", "step up", STEPS_UP), ("step_down", "step down", STEPS_DOWN),
          ("gap", "gap", GAPS))


def plot_map(rows, path) -> None:
    speeds = sorted({r["speed_m_s"] for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for ax, (kind, title, sizes) in zip(axes, PANELS, strict=True):
        grid = np.full((len(sizes), len(speeds)), np.nan)
        for r in rows:
            if r["kind"] != kind:
                continue
            i, j = sizes.index(r["size_m"]), speeds.index(r["speed_m_s"])
            grid[i, j] = 2 if r["success"] else (1 if r["planned"] else 0)
        colors = matplotlib.colors.ListedColormap(["#bdbdbd", "#fdae6b", "#74c476"])
        ax.imshow(grid, origin="lower", cmap=colors, vmin=0, vmax=2, aspect="auto")
        ax.set_xticks(range(len(speeds)), [f"{v:g}" for v in speeds])
        ax.set_yticks(range(len(sizes)), [f"{s:g}" for s in sizes])
        ax.set_xlabel("speed [m/s]")
        ax.set_ylabel(f"{title} [m]")
        ax.set_title(title)
    fig.suptitle("terrain jumps: success (green), planned but failed in simulation "
                 "(orange), refused by the planner (grey)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def report(rows) -> str:
    lines = ["# Terrain sweep", "",
             "Produced by `python apps/terrain_sweep.py --out docs/terrain --workers 2`: each "
             "case plans the lowest apex that clears with the default margins and simulates "
             "it; `limit` names what stopped a failed case (the planner's refusal or the "
             "simulation's first failure reason).", "",
             "![success map](success_map.png)", "",
             f"{sum(r['success'] for r in rows)} of {len(rows)} cases succeed; "
             f"{sum(r['planned'] and not r['success'] for r in rows)} planned cases fail in "
             f"simulation; {sum(not r['planned'] for r in rows)} are refused by the planner.",
             "", "| obstacle | size [m] | speed [m/s] | apex [m] | success | edge clearance [m] "
             "| limit |", "|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["kind"], r["size_m"], r["speed_m_s"])):
        apex = "" if not r["planned"] else f"{r['apex_m']:.2f}"
        clear = "" if not r["planned"] else f"{r['edge_clearance_m']:.3f}"
        lines.append(f"| {r['kind'].replace('_', ' ')} | {r['size_m']:g} | "
                     f"{r['speed_m_s']:g} | {apex} | {'yes' if r['success'] else 'no'} | "
                     f"{clear} | {r['limit'] or ''} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/terrain_sweep", help="output folder")
    parser.add_argument("--kinds", default=",".join(KINDS),
                        help=f"obstacles to sweep, comma-separated from {', '.join(KINDS)} "
                             "(default all)")
    parser.add_argument("--speeds", default=",".join(f"{v:g}" for v in SPEEDS),
                        help="speeds [m/s], comma-separated, each in (0, 1.5] (default "
                             f"{','.join(f'{v:g}' for v in SPEEDS)})")
    add_sweep_arguments(parser)
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    check_sweep_arguments(args)
    config = load_app_config(JumpConfig, args)  # each case sets its speed and terrain
    kinds = [k for k in args.kinds.split(",") if k]
    for k in kinds:
        if k not in KINDS:
            raise UsageError(f"--kinds: {k!r} is not one of {', '.join(KINDS)}")
    try:
        speeds = [float(v) for v in args.speeds.split(",") if v]
    except ValueError:
        raise UsageError(f"--speeds: expected numbers separated by commas, got "
                         f"{args.speeds!r}") from None
    for v in speeds:
        check_flag(v, "--speeds", 0.0, 1.5, lo_open=True)
    if not kinds or not speeds:
        raise UsageError("--kinds, --speeds: give at least one of each")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open_executor(args.executor, args.workers, args.scheduler) as executor:
        result = run_sweep(terrain_cases(speeds, kinds, config), run_terrain_case,
                           csv_path=out / "runs.csv", fieldnames=FIELDS, executor=executor,
                           resume=args.resume, progress=not args.no_progress, desc="terrain")
    rows = result.rows
    plot_map(rows, out / "success_map.png")
    write_atomic(out / "report.md", report(rows))
    print(f"{sum(r['success'] for r in rows)} of {len(rows)} cases succeed; wrote "
          f"{out}/runs.csv, success_map.png, report.md")
    return 0


if __name__ == "__main__":
    run_app(main)
