#!/usr/bin/env python3
"""Nezha jumps: drive up to speed, jump to a CoM apex, land, balance for 2 s.

    python apps/jump.py                          # 1.0 m apex at 0.5 m/s into runs/jump-<time>/
    python apps/jump.py --apex 0.9 --speed 0 --out DIR
    python apps/jump.py --slope-deg 5 --meshcat  # land on a 5 deg upward slope, watch live

Writes into the output folder:
  jump.html          the Meshcat recording, one self-contained file (plays offline)
  trajectories.png   base and wheel paths, tilt, leg length vs plan, torques vs limits, phases
  log.npz            t, q, v, u, phase, position_names, velocity_names (and more channels)
  summary.json       success, apex, times, limits, planner solve times, phases, faults

Exit status: 0 for a successful jump, 1 for a failed one, 2 for bad input
(one line naming the argument and its allowed range; nothing written).
"""

import json
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.cli import (  # noqa: E402
    ArgumentParser,
    add_field_flag,
    check_flag,
    prepare_out_dir,
    run_app,
)
from wslip_drake.config import JumpConfig, load_app_config  # noqa: E402
from wslip_drake.config_loader import add_config_arguments, describe_range  # noqa: E402
from wslip_drake.scenarios.jump import (  # noqa: E402
    SLOPE_RANGE_DEG,
    make_jump_diagram,  # noqa: E402
    place_slope,
    simulate_jump,
)
from wslip_drake.scenarios.jump_summary import summarize_jump  # noqa: E402
from wslip_drake.station import ACTUATOR_NAMES  # noqa: E402
from wslip_drake.switching import Phase  # noqa: E402
from wslip_drake.visualization import (  # noqa: E402
    save_recording,
    set_default_camera,
    start_meshcat,
    write_atomic,
)

PHASE_COLORS = {Phase.TAKEOFF_STANCE: "#fde0c5", Phase.FLIGHT: "#c6dbef",
                Phase.LANDING_STANCE: "#d9f0d3"}


def plot_jump(log, summary, config, path) -> None:
    t = log.t
    fig, axes = plt.subplots(5, 1, figsize=(9, 13), sharex=False)
    ax = axes[0]
    names = log.position_names
    base = [names.index(f"torso_{k}") for k in ("x", "y", "z")]
    ax.plot(log.q[base[0]], log.q[base[2]], label="floating base (torso origin)")
    ax.plot(log.wslip[0], log.wslip[1], label="wheel centre (axle midpoint)")
    ax.plot(log.com[0], log.com[2], "--", label="whole-body CoM")
    ax.axhline(config.apex, color="k", lw=0.8, ls=":", label=f"desired apex {config.apex:g} m")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("paths in the sagittal plane")
    for ax in axes[1:]:
        start = 0
        for k in range(1, len(t) + 1):
            if k == len(t) or log.phase[k] != log.phase[start]:
                color = PHASE_COLORS.get(Phase(int(log.phase[start])))
                if color:
                    ax.axvspan(t[start], t[min(k, len(t) - 1)], color=color, lw=0)
                start = k
        ax.grid(alpha=0.3)
    axes[1].plot(t, np.degrees(log.twip[0]), label="tilt theta")
    axes[1].plot(t, np.degrees(log.reference[1]), "--", label="reference")
    axes[1].set_ylabel("tilt [deg]")
    axes[2].plot(t, log.wslip[2], label="leg length L")
    axes[2].plot(t, log.reference[0], "--", label="plan L*")
    axes[2].set_ylabel("L [m]")
    for k, name in enumerate(ACTUATOR_NAMES):
        ax = axes[3] if "wheel" in name else axes[4]
        ax.plot(t, log.u[k], lw=0.9, label=name)
    for ax, limit in ((axes[3], 10.0), (axes[4], 60.0)):
        ax.axhline(limit, color="k", lw=0.8, ls=":")
        ax.axhline(-limit, color="k", lw=0.8, ls=":")
    axes[3].set_ylabel("wheel torque [N m]")
    axes[4].set_ylabel("hip/knee torque [N m]")
    axes[4].set_xlabel("time [s] (bands: take-off stance, flight, landing stance)")
    for ax in axes[1:]:
        ax.legend(loc="upper left", fontsize=8, ncol=3)
    verdict = "success" if summary["success"] else "FAILED"
    fig.suptitle(f"jump: apex {summary['achieved_com_apex_m']:.3f} m (desired "
                 f"{config.apex:g} m) at {config.speed:g} m/s, {verdict}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_field_flag(parser, "--apex", JumpConfig, "apex",
                   "desired whole-body CoM apex above the take-off ground [m]; the robot's "
                   "limits bound it")
    add_field_flag(parser, "--speed", JumpConfig, "speed",
                   "forward speed at take-off and after landing [m/s]")
    parser.add_argument("--slope-deg", type=float, default=None,
                        help="land on a ground inclined by this angle (upward positive), "
                             "starting between take-off and landing [deg], in "
                             f"{describe_range(*SLOPE_RANGE_DEG)}")
    parser.add_argument("--meshcat", action="store_true",
                        help="also show the run live in Meshcat (prints its URL), at real time")
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)

    config = load_app_config(JumpConfig, args)
    if args.speed is not None:
        config.speed = check_flag(args.speed, "--speed")  # finite; the range below
    if args.apex is not None:
        config.apex = check_flag(args.apex, "--apex")  # finite; the range below
    slope_at = None
    if args.slope_deg is not None:
        check_flag(args.slope_deg, "--slope-deg", *SLOPE_RANGE_DEG)
        slope_at = place_slope(config, args.slope_deg)
    # What the robot can do (wheel speed and torque, leg force, friction on
    # the slope), then the configured ranges, with the flags' names.
    config.check_request(apex_name="--apex" if args.apex is not None else None,
                         speed_name="--speed" if args.speed is not None else None,
                         slope_name="--slope-deg" if args.slope_deg is not None else None)
    out = prepare_out_dir(args.out, "jump")  # all input checked: now write

    meshcat = start_meshcat()
    set_default_camera(meshcat, target=(config.speed * 2.0, 0.0, 0.6), distance=3.2)
    if args.meshcat:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    jump = make_jump_diagram(config, meshcat=meshcat, log=True)
    note = jump.cap_note(config.apex)
    if note:
        print(note, flush=True)  # before anything moves
    log = simulate_jump(config, meshcat=meshcat, realtime_rate=1.0 if args.meshcat else 0.0,
                        jump=jump)
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    if slope_at is not None:
        summary["slope"] = dict(angle_deg=args.slope_deg, start_x_m=slope_at)

    save_recording(meshcat, out / "jump.html")
    plot_jump(log, summary, config, out / "trajectories.png")
    tmp = out / ".log.tmp.npz"
    np.savez_compressed(
        tmp, t=log.t, q=log.q, v=log.v, u=log.u, phase=log.phase,
        position_names=np.array(log.position_names), velocity_names=np.array(log.velocity_names),
        actuator_names=np.array(ACTUATOR_NAMES), wslip=log.wslip, twip=log.twip, com=log.com,
        wheel_heights=log.wheel_heights, reference=log.reference, event_times=log.event_times)
    tmp.replace(out / "log.npz")
    write_atomic(out / "summary.json", json.dumps(_finite(summary), indent=2))
    verdict = "success" if summary["success"] else "FAILED: " + "; ".join(
        summary["failure_reasons"])
    print(f"apex {summary['achieved_com_apex_m']:.3f} m (desired {config.apex:g} m), flight "
          f"{summary['flight_time_s']:.3f} s, {verdict}")
    if slope_at is not None:
        print(f"slope of {args.slope_deg:g} deg starts at x = {slope_at:.2f} m")
    print(f"wrote {out}/jump.html, trajectories.png, log.npz, summary.json")
    return 0 if summary["success"] else 1


def _finite(value):
    """``value`` with NumPy scalars as Python numbers and NaN as null (valid JSON)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


if __name__ == "__main__":
    run_app(main)
