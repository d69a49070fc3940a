#!/usr/bin/env python3
"""Drive Nezha with the paper's stance controllers: balance, drive, turn, squat, push.

    python apps/drive.py                               # record into runs/drive-<time>/
    python apps/drive.py --speed 0.8 --yaw-rate 0.5 --push-newtons 20 --push-time 8
    python apps/drive.py --no-observers --duration 6 --out DIR
    python apps/drive.py --config-text "controllers: {tvlqr: {q: [200, 1, 50, 1]}}"

The schedule (wslip_drake/drive.py): balance, ramp up to --speed at 8% of
--duration, turn at --yaw-rate from 30%, stop at 50%, squat (leg-length sine
of --squat-amplitude at --squat-frequency) from 55% to 75%, then balance; an
optional push of --push-newtons along the heading on the torso's CoM from
--push-time for --push-duration.

Writes into the output folder:
  drive.html   the Meshcat recording, one self-contained file (plays offline)
  drive.png    tilt, speed, yaw rate and leg length against the plan; the
               commanded torques against their limits; the observers' estimates
"""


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
    set_field_flags,
)
from wslip_drake.config import load_app_config  # noqa: E402
from wslip_drake.config_loader import add_config_arguments  # noqa: E402
from wslip_drake.config_loader import validate as validate_config  # noqa: E402
from wslip_drake.scenarios.drive import DriveConfig, simulate_drive  # noqa: E402
from wslip_drake.station import ACTUATOR_NAMES  # noqa: E402
from wslip_drake.visualization import (  # noqa: E402
    add_live_view_arguments,
    check_live_view_arguments,
    close_live_view,
    open_live_view,
    save_recording,
    set_default_camera,
    start_meshcat,
)

#: Flag -> DriveConfig field; the allowed ranges are the fields' own.
#: flag -> (DriveConfig field, what it sets); ranges and defaults from the field.
FLAGS = {
    "--duration": ("duration", "simulated seconds"),
    "--speed": ("speed", "forward speed of the drive and turn [m/s]"),
    "--yaw-rate": ("yaw_rate", "yaw rate of the turn [rad/s]"),
    "--squat-amplitude": ("squat_amplitude", "leg-length sine amplitude [m]"),
    "--squat-frequency": ("squat_frequency", "leg-length sine frequency [Hz]"),
    "--push-newtons": ("push_newtons", "push on the torso along the heading [N] (0: none)"),
    "--push-duration": ("push_duration", "push duration [s]"),
    "--push-time": ("push_time", "push start [s]; the push must end within --duration"),
}


def plot_drive(log, path, *, title: str) -> None:
    fig, axes = plt.subplots(8, 1, figsize=(9, 17), sharex=True)
    t = log.t
    ax = axes[0]
    ax.plot(t, np.degrees(log.twip[0]), label="tilt")
    ax.plot(t, np.degrees(log.tilt_reference), "--", label="plan theta*")
    ax.plot(t, np.degrees(log.tilt_target), ":", label="tracked (pendulum CoM at theta*)")
    ax.set_ylabel("tilt [deg]")
    ax = axes[1]
    ax.plot(t, log.twip[2], label="forward speed")
    ax.plot(t, log.speed_reference, "--", label="plan")
    ax.set_ylabel("speed [m/s]")
    ax = axes[2]
    ax.plot(t, log.twip[3], label="yaw rate")
    ax.plot(t, log.yaw_rate_reference, "--", label="plan")
    ax.set_ylabel("yaw rate [rad/s]")
    ax = axes[3]
    ax.plot(t, log.wslip[2], label="leg length L")
    ax.plot(t, log.leg_length_reference, "--", label="plan")
    ax.set_ylabel("L [m]")
    tc = log.t_command
    ax = axes[4]
    for i, name in enumerate(ACTUATOR_NAMES):
        if not name.endswith("wheel"):
            ax.plot(tc, log.actuation[i], label=name)
    for limit in (-log.joint_torque_limit, log.joint_torque_limit):
        ax.axhline(limit, color="k", lw=0.8, ls=":")
    ax.set_ylabel("hip/knee [N m]")
    ax = axes[5]
    for i, name in enumerate(ACTUATOR_NAMES):
        if name.endswith("wheel"):
            ax.plot(tc, log.actuation[i], label=name)
    for limit in (-log.wheel_torque_limit, log.wheel_torque_limit):
        ax.axhline(limit, color="k", lw=0.8, ls=":")
    ax.set_ylabel("wheel [N m]")
    ax = axes[6]
    for i, name in enumerate(("tilt", "tilt rate", "speed", "yaw rate")):
        ax.plot(tc, log.wheel_disturbance[i], label=f"D_w {name}")
    ax.set_ylabel("T-WIP DOB D_w")
    ax = axes[7]
    for i, name in enumerate(("left hip", "left knee", "right hip", "right knee")):
        ax.plot(tc, log.upper_body_disturbance[i], label=f"D_c {name}")
    ax.set_ylabel("upper-body DOB D_c\n[rad/s^2]")
    ax.set_xlabel("time [s]")
    pushed = log.push_force != 0.0
    for ax in axes:
        if np.any(pushed):
            t_push = tc[pushed]
            ax.axvspan(t_push[0], t_push[-1], color="tab:red", alpha=0.15, lw=0)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    for flag, (name, what) in FLAGS.items():
        add_field_flag(parser, flag, DriveConfig, name, what)
    parser.add_argument("--no-observers", action="store_true",
                        help="run without the disturbance observers (D_w = D_c = 0)")
    add_live_view_arguments(parser)
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    check_live_view_arguments(args)

    config = load_app_config(DriveConfig, args)
    set_field_flags(config, args, {flag: name for flag, (name, _) in FLAGS.items()})
    if args.no_observers:
        config.controllers.use_observers = False
    if config.push_newtons != 0.0:  # the push (default or given) must end within the run
        check_flag(config.push_time, "--push-time", 0.0,
                   max(config.duration - config.push_duration, 0.0))
    validate_config(config)
    # Everything is validated; only now touch the disk.
    out = prepare_out_dir(args.out, "drive")

    meshcat = start_meshcat()
    set_default_camera(meshcat, target=(1.0, 0.5, 0.45), distance=3.5)
    open_live_view(meshcat, args)  # before anything moves
    log = simulate_drive(config, meshcat=meshcat, realtime_rate=1.0 if args.meshcat else 0.0)
    html = save_recording(meshcat, out / "drive.html")
    observers = "on" if config.controllers.use_observers else "off"
    plot_drive(log, out / "drive.png",
               title=f"drive: {config.speed:g} m/s, {config.yaw_rate:g} rad/s, squat "
                     f"{config.squat_amplitude:g} m at {config.squat_frequency:g} Hz, push "
                     f"{config.push_newtons:g} N; observers {observers}")
    print(f"simulated {config.duration:g} s in {log.wall_time:.1f} s wall "
          f"(real-time factor {config.duration / log.wall_time:.2f})")
    print(f"wrote {html}")
    print(f"wrote {out / 'drive.png'}")
    close_live_view(meshcat, args)
    return 0


if __name__ == "__main__":
    run_app(main)
