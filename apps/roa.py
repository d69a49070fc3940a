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
1 deg, |thetadot + 9.91 deg/s| <= 5 deg/s, |Ldot - 3.42| <= 0.05 m/s and
|L - 0.79| <= 0.01 m, and every stance plan of the run solved.

One case per grid point (run_id ``i03_j07_k10``: slice, thetadot and Ldot
indices) through the shared sweep runner (``wslip_drake/sweep.py``: a local
process pool, a thread pool or a dask.distributed cluster). Each finished run
is appended to runs.csv at once, so an interrupted sweep keeps its rows and
``--resume`` runs only the rest; roa.npz and roa.png are then made from all
rows of runs.csv, so a resumed sweep gives the same npz as an uninterrupted one.

``--config FILE`` / ``--config-text YAML``: the template's parameters and
bounds and the stance planner (``RoaConfig`` in ``wslip_drake/config.py``).

Writes runs.csv (one row per grid point), roa.png (one panel per slice) and
roa.npz (theta_deg, thetadot_deg_s, ldot_m_s, boolean success[slice,
thetadot, ldot], and the take-off errors), and prints the success fraction per
slice.
"""

from pathlib import Path

import numpy as np

from wslip_drake.cli import ArgumentParser, UsageError, check_flag, prepare_out_dir, run_app
from wslip_drake.config import RoaConfig, load_app_config
from wslip_drake.config_loader import add_config_arguments
from wslip_drake.scenarios.roa import (
    DEFAULT_THETAS,
    LDOT_RANGE_M_S,
    RESOLUTION_RANGE,
    RUNS_CSV,
    TAKEOFF_TIME_RANGE,
    THETA_RANGE_DEG,
    THETADOT_RANGE_DEG_S,
    TOL_L,
    TOL_LDOT,
    TOL_THETA_DEG,
    TOL_THETADOT_DEG_S,
    compute_roa,
)
from wslip_drake.sweep import add_sweep_arguments, check_sweep_arguments, open_executor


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


def caption(takeoff_time: float) -> str:
    return (
        "Stance-planner RoA over (thetadot, Ldot) from x = 0, xdot = 0, L = 0.6 m; closed loop "
        "(25 Hz receding horizon) on the hybrid W-SLIP plant, |tau_w| <= 12 N m, leg force "
        "<= 200 N.\n"
        f"Target take-off at t = {takeoff_time:g} s: (theta, thetadot, L, Ldot) = (5 deg, "
        f"-9.91 deg/s, 0.79 m, 3.42 m/s). Success (green): at take-off |theta - 5 deg| <= "
        f"{TOL_THETA_DEG:g} deg, |thetadot + 9.91| <= {TOL_THETADOT_DEG_S:g} deg/s, "
        f"|Ldot - 3.42| <= {TOL_LDOT:g} m/s, |L - 0.79| <= {100 * TOL_L:g} cm, and every "
        "plan solved."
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


def main(argv=None) -> int:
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
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    config = load_app_config(RoaConfig, args)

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
                                    resume=args.resume, progress=not args.no_progress,
                                    config=config)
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
