#!/usr/bin/env python3
"""Benchmark: the closed-loop jump's real-time factor beside the passive plant's,
and the planner and controller time per call inside the jump.

    python bench/jump_bench.py [--apex 1.0] [--speed 0.5] [--repeats 1]

Targets: the closed-loop jump at >= 1x real time on
this machine (aim for 2x). The passive plant is the same station with zero
actuation over the same simulated time (the robot falls over: contact is
part of the plant's cost). Per-call times are measured by wrapping the
systems' event handlers (the stance planner's solve; the 500 Hz controller
tick = projection + observers + TV-LQR + task-space QP + switcher, as the sum
of their handlers' medians). On this shared machine wall time depends on the
other jobs running: the real-time factors are also given on this process's
CPU time (``*_rtf_cpu``: simulated time / CPU seconds of the run), which
another job's load disturbs much less. The last line is one JSON object.
"""

import argparse
import json
import time
from collections import defaultdict

import numpy as np
from handler_timing import timed_handlers
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from wslip_drake.config import JumpConfig
from wslip_drake.control.observers import SuperTwistingObserver
from wslip_drake.control.task_space import TaskSpaceController
from wslip_drake.control.tvlqr import TvlqrWheelController
from wslip_drake.scenarios.jump import make_jump_diagram, simulate_jump
from wslip_drake.station import make_nezha_station
from wslip_drake.switching import PhaseSwitcher
from wslip_drake.wslip.stance_planner import StancePlanner

TIMES = defaultdict(list)


def passive_rtf(duration: float) -> tuple[float, float]:
    """(wall, CPU) real-time factors of the passive plant."""
    builder = DiagramBuilder()
    station = builder.AddSystem(make_nezha_station())
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(zero.get_output_port(), station.GetInputPort("actuation"))
    simulator = Simulator(builder.Build())
    tic, cpu = time.perf_counter(), time.process_time()
    simulator.AdvanceTo(duration)
    return (duration / (time.perf_counter() - tic), duration / (time.process_time() - cpu))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--apex", type=float, default=1.0)
    parser.add_argument("--speed", type=float, default=0.5)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()

    # Wrap the handlers before any system is built (they are bound at construction).
    handlers = {
        "planner": (StancePlanner, "plan"), "task_space": (TaskSpaceController, "_update"),
        "tvlqr": (TvlqrWheelController, "_update_control"),
        "observer": (SuperTwistingObserver, "_update"), "switcher": (PhaseSwitcher, "_update"),
    }
    config = JumpConfig(apex=args.apex, speed=args.speed)
    jump_rtfs, passive_rtfs, jump_cpu, passive_cpu = [], [], [], []
    with timed_handlers(handlers, TIMES):
        for _ in range(args.repeats):
            jump = make_jump_diagram(config, log=True)
            cpu = time.process_time()
            log = simulate_jump(config, jump=jump)
            jump_cpu.append(log.sim_time / (time.process_time() - cpu))
            jump_rtfs.append(log.sim_time / log.wall_time)
            wall_rtf, cpu_rtf = passive_rtf(log.sim_time)
            passive_rtfs.append(wall_rtf)
            passive_cpu.append(cpu_rtf)
    per_tick = {k: float(np.median(v)) for k, v in TIMES.items() if k != "planner"}
    # Two observers run per tick.
    tick = sum(per_tick.values()) + per_tick.get("observer", 0.0)
    planner = np.array(TIMES["planner"])
    print(f"jump: {log.sim_time:.2f} s simulated, real-time factor "
          f"{np.median(jump_rtfs):.2f} (passive plant {np.median(passive_rtfs):.2f}); on CPU "
          f"time {np.median(jump_cpu):.2f} (passive {np.median(passive_cpu):.2f})")
    print(f"planner solve: median {np.median(planner):.2f} ms, p95 "
          f"{np.percentile(planner, 95):.2f} ms over {planner.size} solves")
    for key, value in sorted(per_tick.items()):
        print(f"  {key:12s} median {value:.3f} ms per call ({len(TIMES[key])} calls)")
    print(f"controller tick (sum of medians, two observers): {tick:.3f} ms")
    print(json.dumps(dict(
        jump_rtf=float(np.median(jump_rtfs)), passive_rtf=float(np.median(passive_rtfs)),
        jump_over_passive_wall=float(np.median(passive_rtfs) / np.median(jump_rtfs)),
        jump_rtf_cpu=float(np.median(jump_cpu)), passive_rtf_cpu=float(np.median(passive_cpu)),
        planner_ms_median=float(np.median(planner)),
        planner_ms_p95=float(np.percentile(planner, 95)),
        controller_ms_median=tick, controller_parts_ms=per_tick)))


if __name__ == "__main__":
    main()
