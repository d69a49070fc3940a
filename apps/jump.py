#!/usr/bin/env python3
"""Nezha jumps: drive up to speed, jump to a CoM apex, land, balance for 2 s.

    python apps/jump.py                          # 1.0 m apex at 0.5 m/s into runs/jump-<time>/
    python apps/jump.py --apex 0.9 --speed 0 --out DIR
    python apps/jump.py --slope-deg 5 --meshcat  # land on a 5 deg upward slope, watch live
    python apps/jump.py --lcm                    # controller and simulator: two processes

--lcm runs apps/controller_lcm.py and apps/sim_lcm.py as two processes
exchanging only the devices' samples and the torque commands over LCM (a
loopback hub on 127.0.0.1, lockstep), with the state estimator in the loop;
summary.json says "transport": "lcm" (else "in_process").

Writes into the output folder:
  jump.html          the Meshcat recording, one self-contained file (plays offline)
  trajectories.png   base and wheel paths, tilt, leg length vs plan, torques vs limits, phases
  log.npz            t, q, v, u, phase, position_names, velocity_names (and more channels)
  summary.json       success, apex, times, limits, planner solve times, phases, faults

Exit status: 0 for a successful jump, 1 for a failed one, 2 for bad input
(one line naming the argument and its allowed range; nothing written).
"""

from wslip_drake.cli import (
    ArgumentParser,
    UsageError,
    add_field_flag,
    check_flag,
    prepare_out_dir,
    run_app,
)
from wslip_drake.config import JumpConfig, load_app_config
from wslip_drake.config_loader import add_config_arguments, describe_range
from wslip_drake.jump_report import write_jump_outputs
from wslip_drake.scenarios.jump import (
    SLOPE_RANGE_DEG,
    make_jump_diagram,
    place_slope,
    plan_jump,
    simulate_jump,
)
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.scenarios.terrain_jump import (
    GAP_WIDTH_RANGE,
    STEP_HEIGHT_RANGE,
    check_obstacle_flags,
    draw_terrain_plan,
    place_obstacle,
)
from wslip_drake.station import ACTUATOR_NAMES
from wslip_drake.transport.launch import ProcessFailed, lcm_summary, simulate_jump_lcm
from wslip_drake.transport.messages import check_process_line
from wslip_drake.visualization import (
    add_live_view_arguments,
    check_live_view_arguments,
    close_live_view,
    open_live_view,
    set_default_camera,
    start_meshcat,
)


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
    parser.add_argument("--step-height", type=float, default=None,
                        help="jump onto (positive) or off (negative) a step of this height "
                             f"[m], in {describe_range(*STEP_HEIGHT_RANGE)}, not 0")
    parser.add_argument("--gap-width", type=float, default=None,
                        help="jump across a gap of this width [m] (its floor 1 m down), in "
                             f"{describe_range(*GAP_WIDTH_RANGE, lo_open=True)}")
    parser.add_argument("--edge-at", type=float, default=None,
                        help="world x of the step's or gap's (near) edge [m] (default: placed "
                             "from the plan)")
    parser.add_argument("--lcm", action="store_true",
                        help="run the controller and the simulator as two processes over LCM "
                             "(lockstep, loopback), on the robot's sensors")
    add_live_view_arguments(parser)
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    check_live_view_arguments(args)

    config = load_app_config(JumpConfig, args)
    if args.lcm:
        if args.meshcat:
            raise UsageError("--meshcat: not with --lcm (watch apps/sim_lcm.py --meshcat, "
                             "driven by apps/controller_lcm.py)")
        config.estimator.enabled = True  # only the devices' samples cross the process line
        check_process_line(config)
    if args.speed is not None:
        config.speed = check_flag(args.speed, "--speed")  # finite; the range below
    if args.apex is not None:
        config.apex = check_flag(args.apex, "--apex")  # finite; the range below
    terrain_flags = [f for f, v in (("--slope-deg", args.slope_deg),
                                    ("--step-height", args.step_height),
                                    ("--gap-width", args.gap_width)) if v is not None]
    if len(terrain_flags) > 1:
        raise UsageError(f"{terrain_flags[1]}: give one of --slope-deg, --step-height, "
                         f"--gap-width (got {', '.join(terrain_flags)})")
    if args.edge_at is not None and args.step_height is None and args.gap_width is None:
        raise UsageError("--edge-at: needs --step-height or --gap-width")
    slope_at = obstacle = None
    if args.slope_deg is not None:
        check_flag(args.slope_deg, "--slope-deg", *SLOPE_RANGE_DEG)
        slope_at = place_slope(config, args.slope_deg)
    check_obstacle_flags(args.step_height, args.gap_width)
    if args.edge_at is not None:
        check_flag(args.edge_at, "--edge-at", -20.0, 20.0)
    step_height, gap_width, edge_at = args.step_height, args.gap_width, args.edge_at
    t = config.station.terrain
    if not terrain_flags and t.kind in ("step", "gap", "stairs"):
        # A step or gap from the config is the map: plan the jump over its edge.
        if t.kind == "stairs":
            raise UsageError("station.terrain.kind: stairs are climbed by apps/stairs.py")
        step_height, gap_width = ((t.step_height, None) if t.kind == "step"
                                  else (None, t.gap_width))
        edge_at = t.start_x
    if args.lcm and (step_height is not None or gap_width is not None):
        raise UsageError("--lcm: flat ground or --slope-deg (a step's or gap's jump is "
                         "requested by position, planned here)")
    # What the robot can do (wheel speed and torque, leg force, friction on
    # the slope), then the configured ranges, with the flags' names.
    config.check_request(apex_name="--apex" if args.apex is not None else None,
                         speed_name="--speed" if args.speed is not None else None,
                         slope_name="--slope-deg" if args.slope_deg is not None else None)
    if step_height is not None or gap_width is not None:
        # Edge, jump start and (without --apex) the lowest apex that clears.
        obstacle = place_obstacle(
            config, step_height=step_height, gap_width=gap_width, edge_at=edge_at,
            apex_name="--apex" if args.apex is not None else None,
            speed_name="--speed" if args.speed is not None else "speed",
            edge_name="--edge-at" if args.edge_at is not None else "station.terrain.start_x",
            size_name=("--gap-width" if args.gap_width is not None else "--step-height"
                       if args.step_height is not None else "station.terrain"))
    plan = plan_jump(config, requests=obstacle.requests if obstacle else None)
    out = prepare_out_dir(args.out, "jump")  # all input checked: now write
    if args.lcm:
        note = plan.cap_note(config.apex)
        if note:
            print(note, flush=True)  # before anything moves
        try:
            run = simulate_jump_lcm(config, html=out / "jump.html")
        except ProcessFailed as error:  # recorded: the processes' own lines are above
            print(f"FAILED: {error}", flush=True)
            return 1
        summary = summarize_jump(run.log, config, ACTUATOR_NAMES)
        summary["transport"] = "lcm"
        summary["lcm"] = lcm_summary(run)
        if slope_at is not None:
            summary["slope"] = dict(angle_deg=args.slope_deg, start_x_m=slope_at)
        write_jump_outputs(out, None, run.log, summary, config)
        return _report(summary, config, args, out, slope_at)

    meshcat = start_meshcat()
    set_default_camera(meshcat, target=(config.speed * 2.0, 0.0, 0.6), distance=3.2)
    open_live_view(meshcat, args)  # before anything moves
    jump = make_jump_diagram(config, meshcat=meshcat, log=True, plan=plan)
    note = jump.cap_note(config.apex)
    if note:
        print(note, flush=True)  # before anything moves
    if obstacle is not None:
        if args.apex is None:
            print(f"apex {config.apex:.2f} m: the lowest that clears "
                  f"{obstacle.description}", flush=True)
        print(f"{obstacle.description}: edge at x = {config.station.terrain.start_x:.2f} m, "
              f"take-off planned at x = {obstacle.takeoff_x:.2f} m", flush=True)
        draw_terrain_plan(meshcat, obstacle)
    log = simulate_jump(config, meshcat=meshcat, realtime_rate=1.0 if args.meshcat else 0.0,
                        jump=jump)
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    summary["transport"] = "in_process"
    if slope_at is not None:
        summary["slope"] = dict(angle_deg=args.slope_deg, start_x_m=slope_at)

    write_jump_outputs(out, meshcat, log, summary, config)
    status = _report(summary, config, args, out, slope_at)
    close_live_view(meshcat, args)
    return status


def _report(summary: dict, config, args, out, slope_at) -> int:
    """Print the run's lines; the exit status."""
    verdict = "success" if summary["success"] else "FAILED: " + "; ".join(
        summary["failure_reasons"])
    print(f"apex {summary['achieved_com_apex_m']:.3f} m (desired {config.apex:g} m), flight "
          f"{summary['flight_time_s']:.3f} s, {verdict}")
    if slope_at is not None:
        print(f"slope of {args.slope_deg:g} deg starts at x = {slope_at:.2f} m")
    print(f"wrote {out}/jump.html, trajectories.png, log.npz, summary.json")
    return 0 if summary["success"] else 1


if __name__ == "__main__":
    run_app(main)
