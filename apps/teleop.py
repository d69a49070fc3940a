#!/usr/bin/env python3
"""Drive Nezha and make it jump yourself in Meshcat, or play a command script.

    python apps/teleop.py                         # live: open the printed URL, drive, jump
    python apps/teleop.py --step-height 0.3       # a 0.3 m step up, its edge at x = 3 m
    python apps/teleop.py --steps 3 --rise 0.2 --run 1.5
    python apps/teleop.py --script apps/scripts/drive_and_jump.yaml --out DIR

Live (no --script): at real time until Ctrl-C (or --until). Keys: W/S or
Up/Down speed -/+ 0.1 m/s, A/D or Left/Right yaw rate, Space jump (to the apex
slider's value), X stop, R reset to the start; a gamepad's left stick drives
and its A button jumps; sliders set the apex and the speed limit. A jump that
cannot be done now is refused with one line here, and the robot carries on.

--script FILE.yaml: a list of {at: s, speed: m/s, yaw_rate: rad/s} and
{at: s, jump: apex_m} entries, run headless as fast as the machine goes to
--until (default: 4 s after the last entry). Writes into the output folder
(live runs too, with --out):
  jump.html          the Meshcat recording (plays offline)
  trajectories.png   paths, tilt, leg length, torques, speed and yaw rate vs the commands
  log.npz            t, q, v, position_names, velocity_names, drive_command (and more)
  summary.json       success, terrain, jumps, refused, timing

Exit status: 0 when no fall and every executed jump landed, 1 otherwise, 2 for
bad input (one line naming the argument, or the script's entry and field).
"""

import math
from pathlib import Path

from wslip_drake.cli import ArgumentParser, UsageError, check_flag, prepare_out_dir, run_app
from wslip_drake.config import load_app_config
from wslip_drake.config_loader import add_config_arguments, describe_range
from wslip_drake.config_loader import validate as validate_config
from wslip_drake.jump_report import write_jump_outputs
from wslip_drake.meshcat_teleop import MeshcatTeleop
from wslip_drake.scenarios.teleop import (
    TeleopConfig,
    make_teleop_diagram,
    run_live,
    simulate_teleop,
    teleop_summary,
)
from wslip_drake.scenarios.terrain_jump import (
    GAP_WIDTH_RANGE,
    STAIR_COUNT_RANGE,
    STAIR_RISE_RANGE,
    STAIR_RUN_RANGE,
    STEP_HEIGHT_RANGE,
    check_obstacle_flags,
    check_stair_flags,
)
from wslip_drake.switching.command_script import load_command_script
from wslip_drake.visualization import (
    close_live_view,
    open_live_view,
    set_default_camera,
    start_meshcat,
)

#: Where a terrain's (first) edge is unless --edge-at says [m].
EDGE_AT = 3.0
#: The longest run [s].
UNTIL_MAX = 3600.0
#: Live runs log every this long [s] (scripted runs every control tick).
LIVE_LOG_PERIOD = 0.01


def place_terrain(config: TeleopConfig, args) -> None:
    """Put the flags' step, gap or stairs into the config (after the flags' checks)."""
    t = config.jump.station.terrain
    edge = EDGE_AT if args.edge_at is None else args.edge_at
    if args.step_height is not None:
        t.kind, t.step_height, t.start_x = "step", args.step_height, edge
    elif args.gap_width is not None:
        t.kind, t.gap_width, t.start_x = "gap", args.gap_width, edge
    elif args.steps is not None:
        t.kind, t.stair_count, t.start_x = "stairs", args.steps, edge
        t.stair_rise, t.stair_run = args.rise, args.run


def check_terrain_flags(args) -> None:
    given = [f for f, v in (("--step-height", args.step_height), ("--gap-width", args.gap_width),
                            ("--steps", args.steps)) if v is not None]
    if len(given) > 1:
        raise UsageError(f"{given[1]}: give one of --step-height, --gap-width, --steps "
                         f"(got {', '.join(given)})")
    check_obstacle_flags(args.step_height, args.gap_width)
    stairs = args.rise is not None or args.run is not None
    if stairs and args.steps is None:
        raise UsageError(f"{'--rise' if args.rise is not None else '--run'}: needs --steps")
    if args.steps is not None:
        args.rise = 0.2 if args.rise is None else args.rise
        args.run = 1.5 if args.run is None else args.run
        check_stair_flags(args.steps, args.rise, args.run)
    if args.edge_at is not None:
        if not given:
            raise UsageError("--edge-at: needs --step-height, --gap-width or --steps")
        check_flag(args.edge_at, "--edge-at", 0.5, 20.0)


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--script", default=None,
                        help="a YAML list of commands: run it headless instead of live")
    parser.add_argument("--until", type=float, default=None,
                        help=f"simulated time to stop at [s], in (0, {UNTIL_MAX:g}] (default: "
                             "live, until Ctrl-C; a script, 4 s after its last entry)")
    parser.add_argument("--step-height", type=float, default=None,
                        help="a step of this height (up positive) [m], in "
                             f"{describe_range(*STEP_HEIGHT_RANGE)}, not 0")
    parser.add_argument("--gap-width", type=float, default=None,
                        help=f"a gap of this width [m], in "
                             f"{describe_range(*GAP_WIDTH_RANGE, lo_open=True)}")
    parser.add_argument("--steps", type=int, default=None,
                        help=f"stairs: this many, in {describe_range(*STAIR_COUNT_RANGE)}")
    parser.add_argument("--rise", type=float, default=None,
                        help=f"each stair's rise [m] (default 0.2), in "
                             f"{describe_range(*STAIR_RISE_RANGE)}, not 0")
    parser.add_argument("--run", type=float, default=None,
                        help=f"each stair's run [m] (default 1.5), in "
                             f"{describe_range(*STAIR_RUN_RANGE)}")
    parser.add_argument("--edge-at", type=float, default=None,
                        help=f"world x of the (first) edge [m] (default {EDGE_AT:g}), in [0.5, 20]")
    parser.add_argument("--no-wait", action="store_true",
                        help="live: start at once instead of waiting for a browser")
    parser.add_argument("--out", default=None,
                        help="output folder (default: a script's, a new runs/ folder; live: none)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)

    config = load_app_config(TeleopConfig, args)
    check_terrain_flags(args)
    if args.until is not None:
        check_flag(args.until, "--until", 0.0, UNTIL_MAX, lo_open=True)
    if args.no_wait and args.script is not None:
        raise UsageError("--no-wait: only for live runs (without --script)")
    place_terrain(config, args)
    validate_config(config)
    commands = None
    if args.script is not None:
        commands = load_command_script(args.script, config.command_limits(UNTIL_MAX),
                                       name=Path(args.script).name)
    until = args.until if args.until is not None else (
        commands[-1].at + 4.0 if commands is not None else math.inf)
    out = (prepare_out_dir(args.out, "teleop") if commands is not None or args.out is not None
           else None)  # all input checked: now write

    meshcat = start_meshcat()
    set_default_camera(meshcat, target=(1.0, 0.0, 0.6), distance=3.6)
    if commands is not None:
        run = simulate_teleop(config, commands, until, meshcat=meshcat)
    else:
        controls = MeshcatTeleop(meshcat, config.controls, speed_limit=config.drive.speed_limit,
                                 yaw_rate_limit=config.drive.yaw_rate_limit,
                                 apex_range=(config.gate.apex_min, config.gate.apex_max))
        jump = make_teleop_diagram(config, controls, meshcat=meshcat, log_period=LIVE_LOG_PERIOD)
        args.meshcat = True
        open_live_view(meshcat, args)  # before anything moves
        print("live: W/S or Up/Down speed, A/D or Left/Right yaw rate, Space jump, X stop, "
              "R reset; a gamepad's left stick and A; Ctrl-C quits", flush=True)
        run = run_live(config, jump, controls, meshcat=meshcat, until=until,
                       on_refusal=lambda line: print(line, flush=True),
                       on_status=controls.show_status)
    summary = teleop_summary(run, config)
    n_ok = sum(j["success"] for j in summary["jumps"])
    verdict = "success" if summary["success"] else "FAILED" + (": fell" if summary["fell"] else "")
    print(f"{summary['duration_s']:.1f} s simulated in {summary['wall_time_s']:.1f} s wall; "
          f"{len(summary['jumps'])} jumps ({n_ok} landed), {len(summary['refused'])} refused, "
          f"{summary['late_ticks']} late ticks; {verdict}", flush=True)
    if out is not None:
        title = (f"teleop: {len(summary['jumps'])} jumps, {n_ok} landed, "
                 f"{len(summary['refused'])} refused; {verdict}")
        write_jump_outputs(out, meshcat, run.log, summary, config.jump, title=title)
        print(f"wrote {out}/jump.html, trajectories.png, log.npz, summary.json", flush=True)
    if commands is None and not run.interrupted:
        close_live_view(meshcat, args)  # serve the recording until Ctrl-C
    return 0 if summary["success"] else 1


if __name__ == "__main__":
    run_app(main)
