"""The paper's jumps on the whole-body robot (Sec. VI-C, Figs. jump14 and
jumps): the cases, one run per case (:func:`run_case`, in a worker process)
and their table. The app: ``apps/reproduce_paper.py``."""

import dataclasses
import math

import numpy as np

from wslip_drake.config_loader import ConfigError
from wslip_drake.scenarios.jump import place_slope, simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.station import ACTUATOR_NAMES
from wslip_drake.visualization import write_atomic
from wslip_drake.wslip.targets import InfeasibleTargetError

#: (name, apex [m], speed [m/s], slope [deg] or None)
CASES = (
    ("0.8 m at 1.5 m/s", 0.8, 1.5, None),
    ("1.0 m at 0.5 m/s", 1.0, 0.5, None),
    ("1.2 m at 1.0 m/s", 1.2, 1.0, None),
    ("1.4 m from rest", 1.4, 0.0, None),
    ("5 deg slope landing", 1.0, 0.5, 5.0),
)


#: The configurations each case runs in: the default, and the paper-literal
#: mode (``wslip_drake/configs/paper.yaml``).
MODES = ("default", "paper")


def run_case(job):
    """One jump in a worker process: (name, mode, summary, CoM path)."""
    name, apex, speed, slope, mode, base = job
    config = dataclasses.replace(base, apex=apex, speed=speed)
    if slope is not None:
        config = dataclasses.replace(config, station=dataclasses.replace(
            config.station, terrain=dataclasses.replace(config.station.terrain)))
        place_slope(config, slope)
    note, bound = None, config.apex_bound()
    if apex > bound:
        # Beyond the leg-force energy bound (the paper's 1.4 m): the request is
        # refused by apps/jump.py; here it runs at the bound, which the take-off
        # planner then caps at its reach, and the row says so.
        note = (f"{apex:g} m is beyond the leg-force energy bound {bound:.3f} m; run at "
                "the bound")
        config = dataclasses.replace(config, apex=math.floor(bound * 1e3) / 1e3)
    try:
        log = simulate_jump(config)
    except (ConfigError, InfeasibleTargetError) as e:
        # Not planned; the table says why.
        return name, mode, dict(success=False, failure_reasons=[str(e)],
                                achieved_com_apex_m=math.nan, flight_time_s=math.nan,
                                desired_apex_m=apex, speed_m_s=speed), None
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    if note is not None:
        summary["note"] = (f"{note}, planned at {summary['planned_apex_m']:.3f} m"
                           + (f" ({summary['apex_capped_by']})"
                              if summary["apex_capped_by"] else ""))
    step = max(1, len(log.t) // 600)
    path = np.vstack([log.com[0, ::step], log.com[2, ::step]])
    return name, mode, summary, path


def fmt(x, spec=".3f"):
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _cells(summary: dict, apex: float) -> str:
    """A mode's cells: achieved apex, error [m] and [%], terminal speed miss,
    flight time and success (with the reasons)."""
    if not summary:
        return "not run | | | | | "
    achieved = summary.get("achieved_com_apex_m", math.nan)
    if math.isnan(achieved) and summary.get("failure_reasons"):
        return "not planned: " + summary["failure_reasons"][0].split(";")[0] + " | | | | | no"
    err = achieved - apex
    ok = "yes" if summary.get("success") else "no: " + "; ".join(
        summary.get("failure_reasons", []))
    miss = summary.get("takeoff_speed_error_m_s", math.nan)
    if summary.get("note"):
        ok += f" ({summary['note']})"
    return (f"{fmt(achieved)} | {fmt(err, '+.3f')} | {fmt(100 * err / apex, '+.1f')} | "
            f"{fmt(miss, '+.3f')} | {fmt(summary.get('flight_time_s', math.nan))} | {ok}")


def write_table(results, path) -> str:
    """The table of ``results`` ((case, mode) -> summary) into ``path``; returns it."""
    lines = []
    for mode in MODES:
        if not any(m == mode for _, m in results):
            continue
        lines += [
            f"**{mode} configuration**", "",
            "| case | desired apex [m] | speed [m/s] | achieved apex [m] | error [m] | "
            "error [%] | take-off speed miss [m/s] | flight [s] | success |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, apex, speed, _ in CASES:
            lines.append(f"| {name} | {apex:g} | {speed:g} | "
                         f"{_cells(results.get((name, mode), {}), apex)} |")
        n_ok = sum(1 for name, *_ in CASES if results.get((name, mode), {}).get("success"))
        lines += ["", f"{n_ok} of {len(CASES)} cases succeed.", ""]
    write_atomic(path, "\n".join(lines))
    return "\n".join(lines)
