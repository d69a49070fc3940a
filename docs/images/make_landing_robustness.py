#!/usr/bin/env python3
"""A failing landing against a landing one: the torso 30 % lighter than modelled.

    python docs/images/make_landing_robustness.py [--out DIR]

Runs the default jump (1.0 m at 0.5 m/s) with the simulated torso mass x0.7
twice: with the payload estimate off (the planners and controllers measure
the leg angle to the nominal torso-and-thighs CoM) and on (the default: the
torso weighed while driving before the jump). Writes
``landing_robustness.png`` (into docs/images/ or --out): the leg tilt, its
rate, the wheel joint rate (the flight's reaction wheels, limited to
60 rad/s) and the wheel torque from take-off to 0.5 s after touchdown, and
prints each run's take-off angular momentum, touchdown tilt and outcome.
"""

import argparse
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
TORSO_MASS_SCALE = 0.7


def run(estimate: bool):
    config = JumpConfig()
    config.perturbations.torso_mass_scale = TORSO_MASS_SCALE
    config.payload_estimator.enabled = estimate
    log = simulate_jump(config)
    return log, summarize_jump(log, config, ACTUATOR_NAMES)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for estimate, color in ((False, "tab:red"), (True, "tab:blue")):
        log, summary = run(estimate)
        t_to, t_td = summary["takeoff_time_s"], summary["touchdown_time_s"]
        window = (log.t >= t_to - 0.1) & (log.t <= t_td + 0.5)
        t = log.t[window] - t_td
        outcome = "lands" if summary["success"] else "falls"
        label = (f"payload estimate {'on' if estimate else 'off'}: H_TO "
                 f"{summary['takeoff_angular_momentum_kg_m2_s']:+.2f} kg m^2/s, touchdown "
                 f"tilt {summary['touchdown_tilt_deg']:+.1f} deg, {outcome}")
        print(label)
        wheel = log.velocity_names.index("left_wheel_w")
        axes[0].plot(t, np.degrees(log.twip[0, window]), color=color, label=label)
        axes[1].plot(t, np.degrees(log.twip[1, window]), color=color)
        axes[2].plot(t, log.v[wheel, window], color=color)
        axes[3].plot(t, log.u[ACTUATOR_NAMES.index("left_wheel"), window], color=color)
        axes[0].axvline(t_to - t_td, color=color, ls=":", lw=1)
    axes[2].axhline(60.0, color="k", ls="--", lw=0.8)
    axes[2].axhline(-60.0, color="k", ls="--", lw=0.8)
    for ax in axes:
        ax.axvline(0.0, color="k", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("leg tilt [deg]")
    axes[1].set_ylabel("tilt rate [deg/s]")
    axes[2].set_ylabel("left wheel joint rate [rad/s]\n(dashed: the 60 rad/s limit)")
    axes[3].set_ylabel("left wheel torque [N m]")
    axes[3].set_xlabel("time from touchdown [s] (dotted: take-off)")
    axes[0].legend(fontsize=7, loc="upper left")
    axes[0].set_title(f"Torso mass x{TORSO_MASS_SCALE:g}, 1.0 m at 0.5 m/s")
    fig.tight_layout()
    path = args.out / "landing_robustness.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
