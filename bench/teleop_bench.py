"""The live teleop loop's real-time margin: wall time per simulated second
while driving and jumping.

The live loop of ``apps/teleop.py`` (:func:`wslip_drake.scenarios.teleop.run_live`:
the jump diagram with live commands, the Meshcat visualizer, logging at the
live rate, the page's status and the planned arcs, advancing in
``live_step`` steps) is run on a command script instead of a person's keys
(``drive``: 0.5 m/s, a turn at 0.3 rad/s, a jump to 1.0 m while turning,
0.8 m/s straight, a jump to 0.9 m, stop; 14 s):

1. as fast as the machine goes: wall time per simulated second (the margin:
   target <= 0.8, so the live loop keeps up with 20 % to spare);
2. at real time (``--realtime``): the late ticks (control ticks more than
   ``late_tolerance`` behind the wall clock) and the largest lag.

The passive plant (the station alone, zero actuation) runs beside each fast
run for scale: this VM's speed drifts by tens of percent within minutes.
``--repeats`` alternating pairs (default 3); medians. Last line: one JSON object.
"""

import argparse
import json
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from wslip_drake.scenarios.teleop import TeleopConfig, make_teleop_diagram, run_live
from wslip_drake.station import make_nezha_station
from wslip_drake.switching.command_script import ScriptedCommands, parse_command_script
from wslip_drake.visualization import start_meshcat

DRIVE = [
    {"at": 0.5, "speed": 0.5}, {"at": 1.5, "yaw_rate": 0.3}, {"at": 3.5, "jump": 1.0},
    {"at": 6.5, "speed": 0.8, "yaw_rate": 0.0}, {"at": 8.5, "jump": 0.9},
    {"at": 11.5, "speed": 0.0},
]
DURATION = 14.0
#: Live runs log every this long [s] (as apps/teleop.py does).
LIVE_LOG_PERIOD = 0.01


def passive_wall(duration: float) -> float:
    """Wall time per simulated second of the station alone (zero actuation)."""
    station = make_nezha_station(TeleopConfig().jump.station)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("actuation").FixValue(station.GetMyContextFromRoot(context),
                                               np.zeros(station.GetInputPort("actuation").size()))
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    return (time.perf_counter() - start) / duration


def live_run(meshcat, duration: float, realtime_rate: float):
    """One live-loop run of the drive script; (wall per simulated second, run)."""
    config = TeleopConfig()
    commands = parse_command_script(DRIVE, config.command_limits())
    jump = make_teleop_diagram(config, ScriptedCommands(commands), meshcat=meshcat,
                               log_period=LIVE_LOG_PERIOD)
    run = run_live(config, jump, meshcat=meshcat, until=duration, on_refusal=lambda _: None,
                   realtime_rate=realtime_rate)
    return run.log.wall_time / run.log.sim_time, run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=DURATION, help="simulated seconds")
    parser.add_argument("--repeats", type=int, default=3, help="alternating pairs")
    parser.add_argument("--realtime", action="store_true",
                        help="also one run at real time (late ticks, lag)")
    args = parser.parse_args()
    meshcat = start_meshcat()
    walls, passives, jumps = [], [], []
    for _ in range(args.repeats):
        wall, run = live_run(meshcat, args.duration, 0.0)
        walls.append(wall)
        jumps.append(int(run.log.requests[0]))
        passives.append(passive_wall(args.duration))
        print(f"live loop {wall:.3f} s wall per simulated s ({jumps[-1]} jumps); passive "
              f"plant {passives[-1]:.3f}", flush=True)
    figures = dict(
        wall_per_sim_second=float(np.median(walls)),
        passive_wall_per_sim_second=float(np.median(passives)),
        ratio_to_passive=float(np.median(np.array(walls) / np.array(passives))),
        jumps=min(jumps), target=0.8)
    if args.realtime:
        _, run = live_run(meshcat, args.duration, 1.0)
        figures.update(realtime_late_ticks=run.late_ticks, realtime_max_lag_s=run.max_lag)
        print(f"at real time: {run.late_ticks} late ticks, largest lag {run.max_lag:.3f} s",
              flush=True)
    print(f"median {figures['wall_per_sim_second']:.3f} s wall per simulated s (target <= 0.8), "
          f"{figures['ratio_to_passive']:.2f}x the passive plant")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
