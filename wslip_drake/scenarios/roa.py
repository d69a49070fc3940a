"""Region of attraction of the stance planner toward the paper's take-off state
(Fig. RoAs) on the hybrid W-SLIP plant: one closed-loop trial per grid point
(:func:`run_trial`), run as a sweep (:func:`compute_roa`, through
:mod:`wslip_drake.sweep`) into rows and arrays. The app: ``apps/roa.py``.

Initial states: x = 0, xdot = 0, L = 0.6 m at the wheel on flat ground, theta
on slices, thetadot in [-30, 30] deg/s and Ldot in [-2, 1] m/s. Each runs the
25 Hz receding-horizon stance planner on the hybrid W-SLIP plant (inputs
saturated at 12 N m and 200 N) toward the take-off state (theta, thetadot, L,
Ldot) = (5 deg, -9.91 deg/s, 0.79 m, 3.42 m/s) at the commanded take-off
time. Success: at the (first) take-off, |theta - 5 deg| <= 1 deg,
|thetadot + 9.91 deg/s| <= 5 deg/s, |Ldot - 3.42| <= 0.05 m/s and |L -
0.79| <= 0.01 m, and every stance plan of the run solved (a failed solve is a
failure, not a run on an older plan).
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wslip_drake.config import RoaConfig
from wslip_drake.sweep import SweepResult, run_sweep, worker_cached
from wslip_drake.wslip.closed_loop import (
    PAPER_TAKEOFF_L,
    PAPER_TAKEOFF_LDOT,
    PAPER_TAKEOFF_THETA_DEG,
    PAPER_TAKEOFF_THETADOT_DEG_S,
    JumpConfig,
    make_wslip_jump_diagram,
    simulate_wslip_jump,
)

THETA_RANGE_DEG = (-30.0, 30.0)
THETADOT_RANGE_DEG_S = (-30.0, 30.0)
LDOT_RANGE_M_S = (-2.0, 1.0)
INITIAL_L = 0.6
DEFAULT_THETAS = (-30.0, -15.0, 0.0, 15.0, 30.0)
# Success tolerances at take-off.
TOL_THETA_DEG = 1.0
TOL_THETADOT_DEG_S = 5.0
TOL_LDOT = 0.05
TOL_L = 0.01
RESOLUTION_RANGE = (2, 201)
TAKEOFF_TIME_RANGE = (0.2, 5.0)
RUNS_CSV = "runs.csv"
# runs.csv columns: the case (grid indices, initial state, commanded take-off time),
# then the outcome (TrialResult); the sweep runner adds "error".
FIELDNAMES = ("run_id", "i", "j", "k", "theta_deg", "thetadot_deg_s", "ldot_m_s",
              "takeoff_time_cmd_s", "success", "takeoff_time_s", "err_theta_deg",
              "err_ldot_m_s", "err_L_m", "err_thetadot_deg_s", "plan_failures", "end_reason")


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
    # Take-off error of thetadot [deg/s] (NaN without take-off).
    err_thetadot_deg_s: float = math.nan
    # Failed stance-plan solves in the run.
    plan_failures: int = 0


def _make_jump_diagram(takeoff_time: float, config: RoaConfig):
    return make_wslip_jump_diagram(params=config.params, stance_config=config.stance_planner,
                                   jump_config=JumpConfig(takeoff_time=takeoff_time), log=False)


def _jump_diagram(takeoff_time: float, config: RoaConfig):
    """One closed-loop diagram per worker (process or thread) and config, built on first use."""
    return worker_cached(("roa_jump", takeoff_time, repr(config)),
                         lambda: _make_jump_diagram(takeoff_time, config))


def run_trial(theta_deg: float, thetadot_deg_s: float, ldot: float,
              takeoff_time: float, config: RoaConfig | None = None) -> TrialResult:
    """Closed loop from (theta, thetadot, Ldot) at L = 0.6 m until the first take-off
    (``config``: the template and planner, default :class:`RoaConfig`)."""
    jump = _jump_diagram(takeoff_time, config if config is not None else RoaConfig())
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
        return TrialResult(False, math.nan, math.nan, math.nan, math.nan, res.end_reason,
                           plan_failures=res.planner_failures)
    e_th = math.degrees(to[4]) - PAPER_TAKEOFF_THETA_DEG
    e_thd = math.degrees(to[8]) - PAPER_TAKEOFF_THETADOT_DEG_S
    e_ld = to[7] - PAPER_TAKEOFF_LDOT
    e_L = to[3] - PAPER_TAKEOFF_L
    ok = (abs(e_th) <= TOL_THETA_DEG and abs(e_thd) <= TOL_THETADOT_DEG_S
          and abs(e_ld) <= TOL_LDOT and abs(e_L) <= TOL_L and res.planner_failures == 0)
    return TrialResult(bool(ok), float(to[0]), e_th, e_ld, e_L, res.end_reason, e_thd,
                       res.planner_failures)


def run_id(i: int, j: int, k: int, width: int = 2) -> str:
    """``i03_j07_k10``: zero-padded, so the text order is the grid order."""
    return f"i{i:0{width}d}_j{j:0{width}d}_k{k:0{width}d}"


def make_cases(thetas, thetadots, ldots, takeoff_time: float,
               config: RoaConfig | None = None) -> list[dict]:
    """One case per grid point (slice i, thetadot j, Ldot k); each carries
    ``config`` (not a runs.csv column)."""
    width = max(2, len(str(max(len(thetas), len(thetadots), len(ldots)) - 1)))
    config = config if config is not None else RoaConfig()
    return [
        dict(run_id=run_id(i, j, k, width), i=i, j=j, k=k, theta_deg=float(th),
             thetadot_deg_s=float(thd), ldot_m_s=float(ld),
             takeoff_time_cmd_s=float(takeoff_time), config=config)
        for i, th in enumerate(thetas)
        for j, thd in enumerate(thetadots)
        for k, ld in enumerate(ldots)
    ]


def run_case(case: dict) -> dict:
    """The sweep runner's run_case: one grid point -> one runs.csv row."""
    res = run_trial(case["theta_deg"], case["thetadot_deg_s"], case["ldot_m_s"],
                    case["takeoff_time_cmd_s"], case.get("config"))
    return dict(success=res.success, takeoff_time_s=res.takeoff_time,
                err_theta_deg=res.err_theta_deg, err_ldot_m_s=res.err_ldot, err_L_m=res.err_L,
                err_thetadot_deg_s=res.err_thetadot_deg_s, plan_failures=res.plan_failures,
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
                csv_path: str | Path, resume: bool = False, progress: bool = True,
                config: RoaConfig | None = None) -> tuple[dict[str, np.ndarray], SweepResult]:
    """Run the grid on ``executor`` (rows into ``csv_path``); the arrays from all rows."""
    cases = make_cases(thetas, thetadots, ldots, takeoff_time, config)
    result = run_sweep(cases, run_case, csv_path=csv_path, fieldnames=FIELDNAMES,
                       executor=executor, resume=resume, progress=progress, desc="roa")
    shape = (len(thetas), len(thetadots), len(ldots))
    return arrays_from_rows(result.rows, shape), result
