#!/usr/bin/env python3
"""Refit the whole-body/W-SLIP apex correction (JumpConfig.apex_fit_*).

    python apps/fit_apex_correction.py [--workers 2] [--config FILE] [--config-text YAML]

The robot's CoM apex a_r comes out as offset + slope * a_t for a template
(W-SLIP) apex target a_t (``JumpConfig.apex_fit_offset``/``apex_fit_slope``).
This app runs the fitting jumps (none of them a paper case) with the
correction off, so the planners aim at a_t itself, fits a_r = offset +
slope * a_t by least squares and prints the table, the fit beside the
configured one, and the configured fit's residuals. It changes nothing: copy
the fit into the config if it should be used. The last line is one JSON
object.
"""

import json
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from wslip_drake.cli import ArgumentParser, check_flag, run_app
from wslip_drake.config import JumpConfig, load_app_config
from wslip_drake.config_loader import add_config_arguments, describe_range
from wslip_drake.scenarios.apex_fit import FIT_JUMPS, fit_line, run_template_jump
from wslip_drake.sweep import WORKERS_RANGE


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2,
                        help=f"parallel jumps, in {describe_range(*WORKERS_RANGE)} (default 2)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    base = load_app_config(JumpConfig, args)
    workers = int(check_flag(args.workers, "--workers", *WORKERS_RANGE))
    jobs = [(a, v, base) for a, v in FIT_JUMPS]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(run_template_jump, jobs))
    template = np.array([a for a, _ in FIT_JUMPS])
    robot = np.array([r for r, _ in results])
    failed = [f"{a:g} m at {v:g} m/s" for (a, v), (_, ok) in zip(FIT_JUMPS, results,
                                                                  strict=True) if not ok]
    if failed or not np.all(np.isfinite(robot)):
        print(f"fit not made: these fitting jumps failed: {', '.join(failed)}")
        return 1
    offset, slope = fit_line(template, robot)
    configured = base.apex_fit_offset + base.apex_fit_slope * template
    refit = offset + slope * template
    print("| template apex [m] | speed [m/s] | robot apex [m] | configured fit [m] "
          "| residual [mm] | refit residual [mm] |")
    print("|---|---|---|---|---|---|")
    for (a, v), r, c, f in zip(FIT_JUMPS, robot, configured, refit, strict=True):
        print(f"| {a:g} | {v:g} | {r:.3f} | {c:.3f} | {1000 * (r - c):+.1f} "
              f"| {1000 * (r - f):+.1f} |")
    print(f"configured: apex_fit_offset {base.apex_fit_offset:.3f}, apex_fit_slope "
          f"{base.apex_fit_slope:.3f}; refit: {offset:.3f}, {slope:.3f}")
    print(json.dumps(dict(
        offset=offset, slope=slope, configured_offset=base.apex_fit_offset,
        configured_slope=base.apex_fit_slope,
        configured_max_residual_m=float(np.max(np.abs(robot - configured))),
        refit_max_residual_m=float(np.max(np.abs(robot - refit))),
        configured_rms_residual_m=float(np.sqrt(np.mean((robot - configured) ** 2))),
        refit_rms_residual_m=float(np.sqrt(np.mean((robot - refit) ** 2))),
        jumps=[dict(template_apex_m=a, speed_m_s=v, robot_apex_m=float(r))
               for (a, v), r in zip(FIT_JUMPS, robot, strict=True)])))
    return 0 if math.isfinite(offset + slope) else 1


if __name__ == "__main__":
    run_app(main)
