#!/usr/bin/env python3
"""Benchmark: the process line's cost. The hub's round trip of one sample,
and the lockstep jump over LCM beside the same jump in one process.

    python bench/lcm_bench.py [--pings 2000] [--repeats 1] [--max-time S]

- ``hub_round_trip_us``: a 72-byte message (an IMU sample's size) from one
  DrakeLcm process through the loopback hub to another and back (median,
  99th percentile), the transport alone.
- ``command_round_trip_ms``: in the lockstep jump, from the simulator's
  publication of each awaited sample to the arrival of its command (median,
  99th percentile): transport plus the controller's work on that tick.
- ``lockstep_wall_per_sim_s`` and ``in_process_wall_per_sim_s``: wall time
  per simulated second of the default jump (estimator on; or its first
  ``--max-time`` seconds), each the median of ``--repeats`` runs,
  alternated; ``ratio``: their quotient, measured side by side (this
  machine's speed drifts).

The last line is one JSON object.
"""

import argparse
import json
import subprocess
import sys
import time

import numpy as np
from pydrake.lcm import DrakeLcm

from wslip_drake.config import JumpConfig
from wslip_drake.scenarios.jump import simulate_jump
from wslip_drake.transport.launch import lcm_summary, simulate_jump_lcm, start_hub

ECHO = """
import sys, time
from pydrake.lcm import DrakeLcm
lcm = DrakeLcm(sys.argv[1])
lcm.Subscribe("BENCH_PING", lambda data: lcm.Publish("BENCH_PONG", data))
print("up", flush=True)
while True:
    lcm.HandleSubscriptions(100)
"""


def hub_round_trip(pings: int) -> np.ndarray:
    """Round-trip times [us] of ``pings`` messages through a fresh hub."""
    hub, url = start_hub()
    echo = subprocess.Popen([sys.executable, "-c", ECHO, url], stdout=subprocess.PIPE,
                            text=True)
    try:
        echo.stdout.readline()
        lcm = DrakeLcm(url)
        got = []
        lcm.Subscribe("BENCH_PONG", got.append)
        time.sleep(0.3)
        payload = bytes(72)
        times = []
        for _ in range(pings):
            n, tic = len(got), time.perf_counter()
            lcm.Publish("BENCH_PING", payload)
            while len(got) == n:
                lcm.HandleSubscriptions(100)
            times.append(time.perf_counter() - tic)
        return 1e6 * np.array(times[min(100, pings // 10):])  # after the warm-up
    finally:
        echo.kill()
        hub.kill()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pings", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--max-time", type=float, default=None,
                        help="simulate this long [s] instead of the whole jump")
    args = parser.parse_args()
    trips = hub_round_trip(args.pings)
    print(f"hub round trip: median {np.median(trips):.0f} us, "
          f"p99 {np.percentile(trips, 99):.0f} us", flush=True)
    config = JumpConfig()
    config.estimator.enabled = True
    simulate_jump(config, max_time=0.1)  # the compiled kernels' caches, for both
    lockstep, local, commands = [], [], []
    for _ in range(args.repeats):
        run = simulate_jump_lcm(config, max_time=args.max_time)
        summary = lcm_summary(run)
        lockstep.append(summary["wall_per_sim_s"])
        commands.append(run.transport["sim"]["round_trip_ms"])
        log = simulate_jump(config, max_time=args.max_time)
        local.append(log.wall_time / log.sim_time)
        print(f"lockstep {lockstep[-1]:.2f} s, in process {local[-1]:.2f} s per simulated s",
              flush=True)
    commands = np.concatenate(commands)
    figures = dict(
        hub_round_trip_us=dict(median=float(np.median(trips)),
                               p99=float(np.percentile(trips, 99))),
        command_round_trip_ms=dict(median=float(np.median(commands)),
                                   p99=float(np.percentile(commands, 99))),
        lockstep_wall_per_sim_s=float(np.median(lockstep)),
        in_process_wall_per_sim_s=float(np.median(local)),
        ratio=float(np.median(lockstep) / np.median(local)))
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
