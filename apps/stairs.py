#!/usr/bin/env python3
"""Nezha jumps up (or down) stairs: one jump per stair, then land, balance, drive on.

    python apps/stairs.py                                  # 3 stairs of 0.2 m on a 1.5 m run
    python apps/stairs.py --steps 2 --rise 0.3 --run 2.0 --speed 1.0 --meshcat

The stairs start where the plan puts the first take-off; each jump is
requested when the wheels reach its planned start point. Without --apex the
lowest apex that clears a stair is used (printed). Writes into the output
folder what apps/jump.py writes (jump.html, trajectories.png, log.npz,
summary.json with one ``jumps`` entry per stair).

Exit status: 0 when every stair is climbed and the robot balances 2 s after
the last landing, 1 otherwise, 2 for bad input (one line naming the argument
and its allowed range; nothing written).
"""

from wslip_drake.cli import (
    ArgumentParser,
    add_field_flag,
    check_flag,
    prepare_out_dir,
    run_app,
)
from wslip_drake.config import JumpConfig, load_app_config
from wslip_drake.config_loader import add_config_arguments, describe_range
from wslip_drake.jump_report import write_jump_outputs
from wslip_drake.scenarios.jump import make_jump_diagram, plan_jump, simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.scenarios.terrain_jump import (
    STAIR_COUNT_RANGE,
    STAIR_RISE_RANGE,
    STAIR_RUN_RANGE,
    check_stair_flags,
    draw_terrain_plan,
    plan_stairs,
)
from wslip_drake.station import ACTUATOR_NAMES
from wslip_drake.visualization import (
    add_live_view_arguments,
    check_live_view_arguments,
    close_live_view,
    open_live_view,
    set_default_camera,
    start_meshcat,
)

#: The stairs' speed unless --speed is given [m/s]: a 1.5 m run holds a landing
#: and the next take-off at it (apps/stairs.py --help).
DEFAULT_SPEED = 0.8


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3,
                        help=f"number of stairs, in {describe_range(*STAIR_COUNT_RANGE)} "
                             "(default 3)")
    parser.add_argument("--rise", type=float, default=0.2,
                        help="height of each stair [m] (negative: down), in "
                             f"{describe_range(*STAIR_RISE_RANGE)}, not 0 (default 0.2)")
    parser.add_argument("--run", type=float, default=1.5,
                        help=f"length of each stair's tread [m], in "
                             f"{describe_range(*STAIR_RUN_RANGE)} (default 1.5)")
    add_field_flag(parser, "--speed", JumpConfig, "speed",
                   f"forward speed on the treads and at take-off [m/s] (stairs default "
                   f"{DEFAULT_SPEED:g})")
    add_field_flag(parser, "--apex", JumpConfig, "apex",
                   "CoM apex above each take-off tread [m] (default: the lowest that clears)")
    add_live_view_arguments(parser)
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    check_live_view_arguments(args)

    config = load_app_config(JumpConfig, args)
    config.speed = check_flag(args.speed, "--speed") if args.speed is not None else DEFAULT_SPEED
    if args.apex is not None:
        config.apex = check_flag(args.apex, "--apex")
    check_stair_flags(args.steps, args.rise, args.run)
    config.check_request(apex_name="--apex" if args.apex is not None else None,
                         speed_name="--speed")
    stairs = plan_stairs(config, steps=args.steps, rise=args.rise, run=args.run,
                         apex_name="--apex" if args.apex is not None else None,
                         speed_name="--speed", run_name="--run", size_name="--rise")
    plan = plan_jump(config, requests=stairs.requests)
    out = prepare_out_dir(args.out, "stairs")  # all input checked: now write

    meshcat = start_meshcat()
    t = config.station.terrain
    set_default_camera(meshcat, target=(t.start_x + 0.5 * args.steps * args.run, 0.0,
                                        0.6 + 0.5 * args.steps * args.rise), distance=4.5)
    open_live_view(meshcat, args)  # before anything moves
    jump = make_jump_diagram(config, meshcat=meshcat, log=True, plan=plan)
    if args.apex is None:
        print(f"apex {config.apex:.2f} m: the lowest that clears a stair", flush=True)
    print(f"{stairs.description}: first edge at x = {t.start_x:.2f} m", flush=True)
    draw_terrain_plan(meshcat, stairs)
    log = simulate_jump(config, meshcat=meshcat, realtime_rate=1.0 if args.meshcat else 0.0,
                        jump=jump)
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    write_jump_outputs(out, meshcat, log, summary, config)
    climbed = sum(j["success"] for j in summary["jumps"])
    verdict = "success" if summary["success"] else "FAILED: " + "; ".join(
        summary["failure_reasons"])
    print(f"{climbed} of {args.steps} stairs jumped, {verdict}")
    print(f"wrote {out}/jump.html, trajectories.png, log.npz, summary.json")
    close_live_view(meshcat, args)
    return 0 if summary["success"] else 1


if __name__ == "__main__":
    run_app(main)
