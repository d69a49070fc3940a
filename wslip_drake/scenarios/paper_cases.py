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


def run_case(job):
    """One jump in a worker process: (name, corrected, summary, CoM path)."""
    name, apex, speed, slope, corrected, base = job
    config = dataclasses.replace(base, apex=apex, speed=speed)
    if not corrected:
        config = dataclasses.replace(config, apex_fit_offset=0.0, apex_fit_slope=1.0)
    if slope is not None:
        config = dataclasses.replace(config, station=dataclasses.replace(
            config.station, terrain=dataclasses.replace(config.station.terrain)))
        place_slope(config, slope)
    try:
        log = simulate_jump(config)
    except (ConfigError, InfeasibleTargetError) as e:
        # Not planned (the uncorrected 1.4 m: beyond the leg-force energy
        # bound); the table says why.
        return name, corrected, dict(success=False, failure_reasons=[str(e)],
                                     achieved_com_apex_m=math.nan, flight_time_s=math.nan,
                                     desired_apex_m=apex, speed_m_s=speed), None
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    step = max(1, len(log.t) // 600)
    path = np.vstack([log.com[0, ::step], log.com[2, ::step]])
    return name, corrected, summary, path


def fmt(x, spec=".3f"):
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def write_table(results, path) -> str:
    """The table of ``results`` ((case, corrected) -> summary) into ``path``; returns it."""
    lines = [
        "| case | desired apex [m] | speed [m/s] | achieved apex [m] | error [m] | error [%] "
        "| flight [s] | success | without correction: apex [m] (error) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, apex, speed, _ in CASES:
        s = results.get((name, True), {})
        u = results.get((name, False))
        achieved = s.get("achieved_com_apex_m", math.nan)
        err = achieved - apex
        ok = "yes" if s.get("success") else "no: " + "; ".join(s.get("failure_reasons", []))
        raw = "not run"
        if u is not None:
            ua = u.get("achieved_com_apex_m", math.nan)
            raw = f"{fmt(ua)} ({fmt(ua - apex, '+.3f')})"
            if math.isnan(ua) and u.get("failure_reasons"):
                raw = "not planned: " + u["failure_reasons"][0].split(";")[0]
        lines.append(
            f"| {name} | {apex:g} | {speed:g} | {fmt(achieved)} | {fmt(err, '+.3f')} | "
            f"{fmt(100 * err / apex, '+.1f')} | {fmt(s.get('flight_time_s', math.nan))} | "
            f"{ok} | {raw} |")
    n_ok = sum(1 for name, *_ in CASES if results.get((name, True), {}).get("success"))
    lines.append("")
    lines.append(f"{n_ok} of {len(CASES)} cases succeed.")
    write_atomic(path, "\n".join(lines) + "\n")
    return "\n".join(lines)
