#!/usr/bin/env python3
"""Show Nezha standing on a terrain, with a short rolling demo, in Meshcat.

    python apps/view_robot.py                         # record into runs/view_robot-<time>/
    python apps/view_robot.py --terrain slope --meshcat
    python apps/view_robot.py --out DIR --duration 4 --config-text "speed: 0.8"

Writes into the output folder:
  view_robot.html   the Meshcat recording, one self-contained file (plays offline)
  demo.png          tilt, speed and yaw rate against the commands, wheel torques

The demo runs the paper's tracking controllers (TV-LQR, observers, task-space QP)
on a balance / roll / turn / stop schedule.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.cli import (  # noqa: E402
    ArgumentParser,
    add_field_flag,
    prepare_out_dir,
    run_app,
    set_field_flags,
)
from wslip_drake.config import ViewRobotConfig, load_app_config  # noqa: E402
from wslip_drake.config_loader import add_config_arguments  # noqa: E402
from wslip_drake.scenarios.view_robot import simulate_view_robot  # noqa: E402
from wslip_drake.terrain import TERRAIN_KINDS  # noqa: E402
from wslip_drake.visualization import (  # noqa: E402
    add_live_view_arguments,
    check_live_view_arguments,
    close_live_view,
    open_live_view,
    save_recording,
    set_default_camera,
    start_meshcat,
)


def plot_demo(log, path) -> None:
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    axes[0].plot(log.t, np.degrees(log.twip[0]))
    axes[0].set_ylabel("tilt [deg]")
    axes[1].plot(log.t, log.twip[2], label="forward speed")
    axes[1].plot(log.t, log.command[0], "--", label="command")
    axes[1].set_ylabel("speed [m/s]")
    axes[1].legend(loc="upper right")
    axes[2].plot(log.t, log.twip[3], label="yaw rate")
    axes[2].plot(log.t, log.command[1], "--", label="command")
    axes[2].set_ylabel("yaw rate [rad/s]")
    axes[2].legend(loc="upper right")
    axes[3].plot(log.t, log.actuation[2], label="left wheel")
    axes[3].plot(log.t, log.actuation[5], label="right wheel")
    for limit in (-10, 10):
        axes[3].axhline(limit, color="k", lw=0.8, ls=":")
    axes[3].set_ylabel("wheel torque [N m]")
    axes[3].set_xlabel("time [s]")
    axes[3].legend(loc="upper right")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("view_robot: rolling demo (the paper's tracking controllers)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--terrain", choices=TERRAIN_KINDS, default=None,
                        help="terrain kind (overrides station.terrain.kind)")
    add_field_flag(parser, "--duration", ViewRobotConfig, "duration", "simulated seconds")
    add_live_view_arguments(parser)
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    check_live_view_arguments(args)

    config = load_app_config(ViewRobotConfig, args)
    if args.terrain is not None:
        config.station.terrain.kind = args.terrain
    set_field_flags(config, args, {"--duration": "duration"})
    # Everything is validated; only now touch the disk.
    out = prepare_out_dir(args.out, "view_robot")

    meshcat = start_meshcat()
    set_default_camera(meshcat, target=(1.0, 0.2, 0.45))
    open_live_view(meshcat, args)  # before anything moves
    log = simulate_view_robot(config, meshcat=meshcat, realtime_rate=1.0 if args.meshcat else 0.0)
    html = save_recording(meshcat, out / "view_robot.html")
    plot_demo(log, out / "demo.png")
    print(f"wrote {html}")
    print(f"wrote {out / 'demo.png'}")
    close_live_view(meshcat, args)
    return 0


if __name__ == "__main__":
    run_app(main)
