#!/usr/bin/env python3
"""Region of attraction of the stance planner toward the paper's take-off state (Fig. RoAs).

    python apps/roa.py                       # 11 x 11 grid per slice, into runs/roa-<time>/
    python apps/roa.py --resolution 21 --workers 4 --out /tmp/roa
    python apps/roa.py --resolution 21 --workers 4 --out /tmp/roa --resume   # after a Ctrl-C
    python apps/roa.py --resolution 2 --thetas 0,15 --workers 1
    python apps/roa.py --executor dask --scheduler tcp://host:8786 --out /tmp/roa

Initial states: x = 0, xdot = 0, L = 0.6 m at the wheel on flat ground, theta
on the slices (default -30, -15, 0, 15, 30 deg), thetadot in [-30, 30] deg/s
and Ldot in [-2, 1] m/s (``--resolution`` points per axis). Each state runs in
closed loop: the 25 Hz receding-horizon stance planner on the hybrid W-SLIP
plant (inputs saturated at 12 N m and 200 N; the wheel lifts off by itself if
the ground's normal force would go negative), toward the take-off state
(theta, thetadot, L, Ldot) = (5 deg, -9.91 deg/s, 0.79 m, 3.42 m/s) at the
commanded take-off time. Success: at the (first) take-off, |theta - 5 deg| <=
1 deg, |Ldot - 3.42| <= 0.05 m/s and |L - 0.79| <= 0.01 m.

One case per grid point (run_id ``i03_j07_k10``: slice, thetadot and Ldot
indices) through the shared sweep runner (``wslip_drake/sweep.py``: a local
process pool, a thread pool or a dask.distributed cluster). Each finished run
is appended to runs.csv at once, so an interrupted sweep keeps its rows and
``--resume`` runs only the rest; roa.npz and roa.png are then made from all
rows of runs.csv, so a resumed sweep gives the same npz as an uninterrupted one.

Writes runs.csv (one row per grid point), roa.png (one panel per slice) and
roa.npz (theta_deg, thetadot_deg_s, ldot_m_s, boolean success[slice,
thetadot, ldot], and the take-off errors), and prints the success fraction per
slice.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wslip_drake.cli import ArgumentParser, UsageError, check_flag, prepare_out_dir, run_app
from wslip_drake.sweep import (
    SweepResult,
    add_sweep_arguments,
    check_sweep_arguments,
    open_executor,
    run_sweep,
    worker_cached,
)

THETA_RANGE_DEG = (-30.0, 30.0)
THETADOT_RANGE_DEG_S = (-30.0, 30.0)
LDOT_RANGE_M_S = (-2.0, 1.0)
INITIAL_L = 0.6
DEFAULT_THETAS = (-30.0, -15.0, 0.0, 15.0, 30.0)
# Success tolerances at take-off.
TOL_THETA_DEG = 1.0
TOL_LDOT = 0.05
TOL_L = 0.01
RESOLUTION_RANGE = (2, 201)
TAKEOFF_TIME_RANGE = (0.2, 5.0)
RUNS_CSV = "runs.csv"
# runs.csv columns: the case (grid indices, initial state, commanded take-off time),
# then the outcome (TrialResult); the sweep runner adds "error".
FIELDNAMES = ("run_id", "i", "j", "k", "theta_deg", "thetadot_deg_s", "ldot_m_s",
              "takeoff_time_cmd_s", "success", "takeoff_time_s", "err_theta_deg",
              "err_ldot_m_s", "err_L_m", "end_reason")


@dataclass(frozen=True)
class TrialResult:
    """Outcome of one closed-loop run from one initial state."""

    success: bool
    # Take-off time [s] (NaN if the run never took off).
    takeoff_time: float
    # Take-off errors: theta [deg], Ldot [m/s], L [m] (NaN without take-off).
    err_theta_deg: float
    err_ldot: float
    err_L: float
    # "takeoff", "fell", "time" or "error: ...".
    end_reason: str


def _make_jump_diagram(takeoff_time: float):
    from wslip_drake.wslip.closed_loop import JumpConfig, make_wslip_jump_diagram

    return make_wslip_jump_diagram(jump_config=JumpConfig(takeoff_time=takeoff_time),
                                   log=False)


def _jump_diagram(takeoff_time: float):
    """One closed-loop diagram per worker (process or thread), built on first use."""
    return worker_cached(("roa_jump", takeoff_time), lambda: _make_jump_diagram(takeoff_time))


def run_trial(theta_deg: float, thetadot_deg_s: float, ldot: float,
              takeoff_time: float) -> TrialResult:
    """Closed loop from (theta, thetadot, Ldot) at L = 0.6 m until the first take-off."""
    from wslip_drake.wslip.closed_loop import (
        PAPER_TAKEOFF_L,
        PAPER_TAKEOFF_LDOT,
        PAPER_TAKEOFF_THETA_DEG,
        simulate_wslip_jump,
    )

    jump = _jump_diagram(takeoff_time)
    r = jump.plant.params.wheel_radius
    s0 = [0.0, r, INITIAL_L, math.radians(theta_deg), 0.0, 0.0, ldot,
          math.radians(thetadot_deg_s)]
    try:
        res = simulate_wslip_jump(s0, takeoff_time + 0.05, jump=jump, stop_at_takeoff=True)
    except Exception as e:  # numerical blow-up of a failing run
        msg = " ".join(str(e).split())[:120]
        return TrialResult(False, math.nan, math.nan, math.nan, math.nan, f"error: {msg}")
    to = res.takeoff
    if not math.isfinite(to[0]):
        return TrialResult(False, math.nan, math.nan, math.nan, math.nan, res.end_reason)
    e_th = math.degrees(to[4]) - PAPER_TAKEOFF_THETA_DEG
    e_ld = to[7] - PAPER_TAKEOFF_LDOT
    e_L = to[3] - PAPER_TAKEOFF_L
    ok = abs(e_th) <= TOL_THETA_DEG and abs(e_ld) <= TOL_LDOT and abs(e_L) <= TOL_L
    return TrialResult(bool(ok), float(to[0]), e_th, e_ld, e_L, res.end_reason)


def _parse_thetas(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        lo, hi = THETA_RANGE_DEG
        raise UsageError(f"--thetas: expected comma-separated degrees in [{lo:g}, {hi:g}], "
                         f"got {text!r}") from None
    if not values:
        raise UsageError("--thetas: give at least one angle")
    for v in values:
        check_flag(v, "--thetas", *THETA_RANGE_DEG)
    return values


def run_id(i: int, j: int, k: int, width: int = 2) -> str:
    """``i03_j07_k10``: zero-padded, so the text order is the grid order."""
    return f"i{i:0{width}d}_j{j:0{width}d}_k{k:0{width}d}"


def make_cases(thetas, thetadots, ldots, takeoff_time: float) -> list[dict]:
    """One case per grid point (slice i, thetadot j, Ldot k)."""
    width = max(2, len(str(max(len(thetas), len(thetadots), len(ldots)) - 1)))
    return [
        dict(run_id=run_id(i, j, k, width), i=i, j=j, k=k, theta_deg=float(th),
             thetadot_deg_s=float(thd), ldot_m_s=float(ld),
             takeoff_time_cmd_s=float(takeoff_time))
        for i, th in enumerate(thetas)
        for j, thd in enumerate(thetadots)
        for k, ld in enumerate(ldots)
    ]


def run_case(case: dict) -> dict:
    """The sweep runner's run_case: one grid point -> one runs.csv row."""
    res = run_trial(case["theta_deg"], case["thetadot_deg_s"], case["ldot_m_s"],
                    case["takeoff_time_cmd_s"])
    return dict(success=res.success, takeoff_time_s=res.takeoff_time,
                err_theta_deg=res.err_theta_deg, err_ldot_m_s=res.err_ldot, err_L_m=res.err_L,
                end_reason=res.end_reason)


def _number(value) -> float:
    """A float from a parsed CSV field; empty (an error row) -> NaN."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value)


def arrays_from_rows(rows, shape: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """success[i, j, k], takeoff_error[i, j, k, (theta deg, Ldot, L)], takeoff_time[i, j, k]."""
    success = np.zeros(shape, dtype=bool)
    errors = np.full(shape + (3,), np.nan)
    t_takeoff = np.full(shape, np.nan)
    for row in rows:
        idx = (row["i"], row["j"], row["k"])
        success[idx] = row["success"] is True  # an error row has "" here
        errors[idx] = (_number(row["err_theta_deg"]), _number(row["err_ldot_m_s"]),
                       _number(row["err_L_m"]))
        t_takeoff[idx] = _number(row["takeoff_time_s"])
    return dict(success=success, takeoff_error=errors, takeoff_time=t_takeoff)


def compute_roa(thetas, thetadots, ldots, takeoff_time: float, *, executor: Executor,
                csv_path: str | Path, resume: bool = False,
                progress: bool = True) -> tuple[dict[str, np.ndarray], SweepResult]:
    """Run the grid on ``executor`` (rows into ``csv_path``); the arrays from all rows."""
    cases = make_cases(thetas, thetadots, ldots, takeoff_time)
    result = run_sweep(cases, run_case, csv_path=csv_path, fieldnames=FIELDNAMES,
                       executor=executor, resume=resume, progress=progress, desc="roa")
    shape = (len(thetas), len(thetadots), len(ldots))
    return arrays_from_rows(result.rows, shape), result


def caption(takeoff_time: float) -> str:
    return (
        "Stance-planner RoA over (thetadot, Ldot) from x = 0, xdot = 0, L = 0.6 m; closed loop "
        "(25 Hz receding horizon) on the hybrid W-SLIP plant, |tau_w| <= 12 N m, leg force "
        "<= 200 N.\n"
        f"Target take-off at t = {takeoff_time:g} s: (theta, thetadot, L, Ldot) = (5 deg, "
        f"-9.91 deg/s, 0.79 m, 3.42 m/s). Success (green): at take-off |theta - 5 deg| <= "
        f"{TOL_THETA_DEG:g} deg, |Ldot - 3.42| <= {TOL_LDOT:g} m/s, |L - 0.79| <= "
        f"{100 * TOL_L:g} cm."
    )


def plot_roa(path: Path, thetas, thetadots, ldots, success, takeoff_time: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    n = len(thetas)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n + 0.6, 3.9), squeeze=False,
                             sharey=True)
    cmap = ListedColormap(["#d9534f", "#5cb85c"])

    def edges(v):
        v = np.asarray(v, dtype=float)
        if v.size == 1:
            return np.array([v[0] - 0.5, v[0] + 0.5])
        mid = 0.5 * (v[1:] + v[:-1])
        return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])

    for i, th in enumerate(thetas):
        ax = axes[0, i]
        ax.pcolormesh(edges(thetadots), edges(ldots), success[i].T.astype(float), cmap=cmap,
                      vmin=0.0, vmax=1.0, shading="flat", edgecolors="white", linewidth=0.3)
        frac = success[i].mean()
        ax.set_title(f"theta = {th:g} deg ({100 * frac:.0f}%)", fontsize=10)
        ax.set_xlabel("thetadot [deg/s]")
        if i == 0:
            ax.set_ylabel("Ldot [m/s]")
    fig.text(0.01, 0.01, caption(takeoff_time), fontsize=7, ha="left", va="bottom", wrap=True)
    fig.tight_layout(rect=(0.0, 0.12, 1.0, 1.0))
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main() -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=11,
                        help=f"grid points per axis for thetadot and Ldot, in "
                             f"[{RESOLUTION_RANGE[0]}, {RESOLUTION_RANGE[1]}] (default 11)")
    parser.add_argument("--out", default=None,
                        help="output folder (default: a fresh runs/roa-<time>/); with "
                             "--resume, the folder of the sweep to continue")
    parser.add_argument("--thetas", default=",".join(f"{v:g}" for v in DEFAULT_THETAS),
                        help="comma-separated theta slices [deg], each in [-30, 30] "
                             "(default -30,-15,0,15,30)")
    parser.add_argument("--takeoff-time", type=float, default=0.9,
                        help=f"commanded take-off time [s], in [{TAKEOFF_TIME_RANGE[0]:g}, "
                             f"{TAKEOFF_TIME_RANGE[1]:g}] (default 0.9)")
    add_sweep_arguments(parser)
    args = parser.parse_args()

    check_flag(args.resolution, "--resolution", *RESOLUTION_RANGE)
    check_flag(args.takeoff_time, "--takeoff-time", *TAKEOFF_TIME_RANGE)
    thetas = _parse_thetas(args.thetas)
    check_sweep_arguments(args)
    if args.resume and args.out is None:
        raise UsageError("--resume: needs --out, the folder of the sweep to continue")

    thetadots = np.linspace(*THETADOT_RANGE_DEG_S, args.resolution)
    ldots = np.linspace(*LDOT_RANGE_M_S, args.resolution)
    # The executor first: an unreachable --scheduler is reported before --out is created.
    with open_executor(args.executor, args.workers, args.scheduler) as executor:
        out = prepare_out_dir(args.out, "roa")
        result, sweep = compute_roa(thetas, thetadots, ldots, args.takeoff_time,
                                    executor=executor, csv_path=out / RUNS_CSV,
                                    resume=args.resume, progress=not args.no_progress)
    success = result["success"]
    np.savez(out / "roa.npz", theta_deg=np.asarray(thetas, dtype=float),
             thetadot_deg_s=thetadots, ldot_m_s=ldots, success=success,
             takeoff_error=result["takeoff_error"], takeoff_time=result["takeoff_time"])
    plot_roa(out / "roa.png", thetas, thetadots, ldots, success, args.takeoff_time)
    for i, th in enumerate(thetas):
        n_ok, n = int(success[i].sum()), success[i].size
        print(f"theta = {th:6.1f} deg: success {100.0 * n_ok / n:5.1f}% ({n_ok}/{n})")
    print(f"{sweep.n_new} runs ({sweep.n_resumed} resumed, {sweep.n_errors} errors) in "
          f"{sweep.wall_time_s:.1f} s on {sweep.executor}")
    print(f"wrote {out / RUNS_CSV}, {out / 'roa.png'} and {out / 'roa.npz'}")
    return 0


if __name__ == "__main__":
    run_app(main)
