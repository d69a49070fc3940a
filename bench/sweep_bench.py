#!/usr/bin/env python3
"""Benchmark: the same sweep on 1 and on 2 process workers (the sweep runner's scaling).

    python bench/sweep_bench.py [--cases 200]

Target: a 200-run sweep on 2 workers finishes in about half the
time of 1 worker. The cases are RoA trials of ``wslip_drake.scenarios.roa`` (``run_case``: the
25 Hz stance planner in closed loop on the hybrid W-SLIP, about 0.3 s each),
on the slices theta = 0 and 15 deg of a thetadot x Ldot grid, run through
``wslip_drake.sweep.run_sweep`` on a fresh ``ProcessPoolExecutor`` each time;
the wall time covers the pool's start, each worker's first diagram build, the
runs, the CSV writes and the pool's shutdown. Prints both wall times, the
speed-up and the per-case median (measured inside the workers); the last line
is one JSON object.
"""

import argparse
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from wslip_drake.scenarios import roa
from wslip_drake.sweep import format_value, open_executor, run_sweep

ROOT = Path(__file__).resolve().parents[1]
# Two slices, the middle of the RoA figure's range: both mostly succeed, like most
# of a real sweep, so the cases run to take-off (~0.3 s), not to an early fall.
THETAS = (0.0, 15.0)

FIELDNAMES = (*roa.FIELDNAMES, "case_wall_s")


def timed_case(case: dict) -> dict:
    """roa.run_case plus its wall time in the worker."""
    tic = time.perf_counter()
    row = roa.run_case(case)
    row["case_wall_s"] = time.perf_counter() - tic
    return row


def make_cases(n: int) -> list[dict]:
    import numpy as np

    res = max(2, math.ceil(math.sqrt(n / len(THETAS))))
    cases = roa.make_cases(THETAS, np.linspace(*roa.THETADOT_RANGE_DEG_S, res),
                           np.linspace(*roa.LDOT_RANGE_M_S, res), 0.9)
    return cases[:n]


def sweep_wall(cases, workers: int, folder: Path):
    tic = time.perf_counter()
    with open_executor("process", workers) as ex:
        result = run_sweep(cases, timed_case, csv_path=folder / f"runs_{workers}.csv",
                           fieldnames=FIELDNAMES, executor=ex, progress=False,
                           desc=f"{workers} worker(s)")
    return time.perf_counter() - tic, result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200, help="sweep size (default 200)")
    args = parser.parse_args()
    if not 2 <= args.cases <= 10000:
        parser.error("--cases: must be in [2, 10000]")
    cases = make_cases(args.cases)
    load_start = os.getloadavg()[0]
    print(f"{len(cases)} RoA trials (scenarios.roa.run_case), {os.cpu_count()} CPUs, load "
          f"average {load_start:.2f} (other processes' CPU use slows the 2-worker run)")
    walls, medians, outcomes = {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            wall, result = sweep_wall(cases, workers, Path(tmp))
            walls[workers] = wall
            medians[workers] = statistics.median(r["case_wall_s"] for r in result.rows)
            # As written in the CSV (so NaN equals NaN), without the timing column.
            outcomes[workers] = [{k: format_value(v) for k, v in r.items() if k != "case_wall_s"}
                                 for r in result.rows]
            print(f"{workers} worker(s): {wall:7.2f} s wall, per case median "
                  f"{1e3 * medians[workers]:.0f} ms, {result.n_errors} errors "
                  f"({result.executor})")
    speedup = walls[1] / walls[2]
    load_end = os.getloadavg()[0]
    print(f"load average at the end {load_end:.2f} (this benchmark alone adds up to 2)")
    same = outcomes[1] == outcomes[2]
    print(f"speed-up 2 vs 1 worker: {speedup:.2f}x (target about 2x); same rows on both: {same}")
    print(json.dumps(dict(cases=len(cases), wall_1_worker_s=round(walls[1], 3),
                          wall_2_workers_s=round(walls[2], 3), speedup=round(speedup, 3),
                          median_case_1_worker_s=round(medians[1], 4),
                          median_case_2_workers_s=round(medians[2], 4),
                          same_rows=same, load_avg_start=round(load_start, 2),
                          load_avg_end=round(load_end, 2))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
