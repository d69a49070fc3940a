#!/usr/bin/env python3
"""Planned against achieved take-off push, for the joint models of the task-space QP.

    python docs/images/make_takeoff_tracking.py [--out DIR]

Runs the default jump (1.0 m at 0.5 m/s) once per joint model (``inertia_model``
"full", the default, and the paper's diagonal form "mirror_modes" with the rest
left to the upper-body observer), and writes ``takeoff_tracking.png`` (into
docs/images/ or --out): through the take-off stance, the plan's L, Ldot, leg
force and ground normal force beside the robot's. It prints the take-off
figures of each run (the summary's ``takeoff_tracking``) and the apex.

Definitions (the W-SLIP plan's): the leg force along the leg is
m_b (Lddot - L thetadot^2 + g cos theta) (the template's L row, eq.
eom_wslip), the ground normal force M g + m_b Lddot (the stance planner's);
the plan's rates are its own (the logged reference), the robot's Lddot the
difference of its logged W-SLIP state, and the robot's ground force is the phase switcher's
wheel-load estimate (logged as ``wheel_load``).
"""

import argparse
import dataclasses
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.config import JumpConfig  # noqa: E402
from wslip_drake.scenarios.jump import simulate_jump  # noqa: E402
from wslip_drake.scenarios.jump_summary import summarize_jump  # noqa: E402
from wslip_drake.station import ACTUATOR_NAMES  # noqa: E402

HERE = Path(__file__).resolve().parent
MODELS = ("full", "mirror_modes")


def run(inertia_model: str):
    config = JumpConfig()
    config.controllers.task_space = dataclasses.replace(
        config.controllers.task_space, inertia_model=inertia_model)
    log = simulate_jump(config)
    return config, log, summarize_jump(log, config, ACTUATOR_NAMES)


def leg_force(p, L, Ldd, th, thd):
    return p.m_b * (Ldd - L * thd**2 + p.g * np.cos(th))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    runs = {m: run(m) for m in MODELS}
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    plan_drawn = False
    for model, (_, log, summary) in runs.items():
        t, p = log.t, log.params
        t0, t_to = float(log.event_times[0]), float(log.event_times[1])
        window = (t >= t0 - 0.05) & (t < t_to)
        tw = t[window]
        _, _, L, th, _, _, Ld, thd = log.wslip[:, window]
        Ldd = np.gradient(Ld, tw)
        ground = log.wheel_load[window] if log.wheel_load.ndim == 1 else log.wheel_load[0, window]
        tr = summary["takeoff_tracking"]
        label = (f"robot, {model} (apex {summary['achieved_com_apex_m']:.3f} m; "
                 f"Ldot at take-off {tr['achieved_ldot_m_s']:.2f} m/s)")
        axes[0].plot(tw, L, label=label)
        axes[1].plot(tw, Ld, label=label)
        axes[2].plot(tw, leg_force(p, L, Ldd, th, thd), label=label)
        axes[3].plot(tw, ground, label=label)
        if not plan_drawn:
            L_p, th_p = log.reference[0, window], log.reference[1, window]
            Ld_p, Ldd_p, thd_p = log.reference[4:7, window]
            plan = dict(color="k", ls="--", label=f"plan (Ldot at take-off "
                                                    f"{tr['planned_ldot_m_s']:.2f} m/s)")
            axes[0].plot(tw, L_p, **plan)
            axes[1].plot(tw, Ld_p, **plan)
            axes[2].plot(tw, leg_force(p, L_p, Ldd_p, th_p, thd_p), **plan)
            axes[3].plot(tw, p.M * p.g + p.m_b * Ldd_p, **plan)
            for ax in axes:
                ax.axvline(t_to, color="0.5", lw=0.8, ls=":")
            plan_drawn = True
        print(f"{model}: apex {summary['achieved_com_apex_m']:.3f} m (template "
              f"{summary['template_apex_m']:.3f} m); take-off Ldot "
              f"{tr['achieved_ldot_m_s']:.3f} vs {tr['planned_ldot_m_s']:.3f} m/s, CoM vz "
              f"{tr['achieved_com_vz_m_s']:.3f} vs {tr['planned_com_vz_m_s']:.3f} m/s; "
              f"{'success' if summary['success'] else 'failed'}")
    names = ("L [m]", "Ldot [m/s]", "leg force [N]",
             "ground normal force [N]\n(robot: wheel-load estimate)")
    for ax, name in zip(axes, names, strict=True):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title("take-off stance of the default jump (dotted: the switcher's take-off)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "takeoff_tracking.png", dpi=90)
    print(f"wrote {args.out / 'takeoff_tracking.png'}")
    return 0 if all(math.isfinite(r[2]["achieved_com_apex_m"]) for r in runs.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
