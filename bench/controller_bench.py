"""Controller-stack timing: one 500 Hz tick, and the closed loop's real-time factor.

1. A drive simulation (``wslip_drake.scenarios.drive``, the default schedule: balance,
   1 m/s, 1 rad/s turn, 0.1 m squat; ``--duration`` s, default 10) gives its
   real-time factor (simulated / wall time of ``AdvanceTo``, after
   ``Initialize``, which holds the TV-LQR's first gain sweep) and the plant
   states it passed through.
2. The passive plant: the station alone with zero actuation, same length
   (the robot falls over and lies on the ground), for scale; also timed
   over ``AdvanceTo`` after ``Initialize``.
3. The tick: those recorded states (logged at 100 Hz; ``--ticks`` of them,
   evenly spread) are replayed through the controller stack on an
   initialised context of the closed-loop diagram, at their own times. One
   tick = set the plant state (invalidating every cache downstream),
   evaluate the state projection, the four controllers' periodic discrete
   updates (TV-LQR, task-space QP, both super-twisting observers; all from
   the same pre-tick context, as the Simulator does), write them, and
   evaluate the ``actuation`` the plant reads. The 25 Hz TV-LQR gain update
   is not part of the tick (it only recomputes when the plan changes; here
   the plan is swept once at start). Each part is timed too.

4. The tick inside the simulation: another drive (at most 5 s) with the
   controllers' 500 Hz handlers timed (TV-LQR, task space, both observers;
   the projection is computed inside the first of them that reads it), as
   ``jump_bench`` does. Inside the simulation the plant's step runs between
   two ticks, and the tick is slower than replayed (caches); this is the
   figure a user's simulation sees. Not the target, which is the
   replayed tick.

5. The estimator's tick inside a jump on the estimate (``estimator.enabled``,
   at most 3 s of it): the state estimator's output and update (its 500 Hz
   tick), against the controllers' handlers (as in 4) timed in the same run.
   Target: the estimator's tick <= 0.35 x the controllers'. The IMU's and
   encoders' models (two 1 kHz samples each per tick) are reported apart:
   they are the simulated hardware, on the simulator's side of the line.

If the tick's median is above the 0.3 ms target, the replay is run again
under cProfile and the functions with the most own time are printed.

Steps 1 and 2 run ``--repeats`` times alternately (default 3); the walls
reported are medians, the ratio the median of the pairs' ratios (this VM's
speed drifts within minutes; a drive and the passive run beside it see
about the same machine). The tick replays the last drive's states.

Targets: tick <= 0.3 ms; closed-loop wall time <= 3x the passive plant's;
estimator tick <= 0.35 x the controllers' tick.
Not a test. Last line: one JSON object.
"""

import cProfile
import io
import json
import pstats
import time

import numpy as np
from handler_timing import timed_handlers
from pydrake.systems.analysis import Simulator

from wslip_drake.cli import ArgumentParser, check_flag, run_app
from wslip_drake.control.observers import SuperTwistingObserver
from wslip_drake.control.task_space import TaskSpaceController
from wslip_drake.control.tvlqr import TvlqrWheelController
from wslip_drake.projection import standing_leg_length
from wslip_drake.scenarios.drive import (
    DriveConfig,
    drive_reference,
    make_drive_diagram,
    simulate_drive,
)
from wslip_drake.station import make_nezha_station

TICK_TARGET_MS = 0.3
RATIO_TARGET = 3.0
ESTIMATOR_RATIO_TARGET = 0.35
CONTROLLERS = ("tvlqr", "task_space", "twip_observer", "upper_body_observer")
#: The 500 Hz handlers timed inside the simulation: (class, method) by name.
HANDLERS = {"tvlqr": (TvlqrWheelController, "_update_control"),
            "task_space": (TaskSpaceController, "_update"),
            "observer": (SuperTwistingObserver, "_update")}


def in_simulation_tick(config: DriveConfig) -> dict:
    """Median wall time [ms] per call of each 500 Hz handler in a drive built
    with them wrapped, and their sum per tick (two observers)."""
    times = {name: [] for name in HANDLERS}
    with timed_handlers(HANDLERS, times):
        simulate_drive(config)
    medians = {name: float(np.median(v)) for name, v in times.items()}
    medians["tick"] = medians["tvlqr"] + medians["task_space"] + 2.0 * medians["observer"]
    return medians


def estimator_tick(duration: float) -> dict:
    """Median wall time [ms] per call of the estimator's and the sensors'
    handlers and of the controllers', in one jump on the estimate; the
    estimator's tick (output + update), the sensor models' (two samples
    each) and the controllers' (TV-LQR, task space, two observers)."""
    from wslip_drake.config import JumpConfig
    from wslip_drake.estimator import StateEstimator
    from wslip_drake.scenarios.jump import simulate_jump
    from wslip_drake.sensors import ImuSensor, JointEncoders

    handlers = dict(HANDLERS, estimate=(StateEstimator, "_calc_tick"),
                    estimator_update=(StateEstimator, "_update"),
                    imu=(ImuSensor, "_sample"), encoders=(JointEncoders, "_sample"))
    times = {name: [] for name in handlers}
    config = JumpConfig()
    config.estimator.enabled = True
    with timed_handlers(handlers, times):
        simulate_jump(config, max_time=duration)
    m = {name: float(np.median(v)) for name, v in times.items()}
    # (The update reads the estimate it computed for the tick's output: a cache hit.)
    m["estimator_tick"] = m["estimate"] + m["estimator_update"]
    m["sensor_models_tick"] = 2.0 * (m["imu"] + m["encoders"])
    m["controller_tick"] = m["tvlqr"] + m["task_space"] + 2.0 * m["observer"]
    return m


def passive_wall_time(duration: float) -> tuple[float, float]:
    """(wall, CPU) seconds of the passive plant's run."""
    station = make_nezha_station()
    simulator = Simulator(station)
    station.GetInputPort("actuation").FixValue(simulator.get_mutable_context(), np.zeros(6))
    simulator.Initialize()
    start, cpu = time.perf_counter(), time.process_time()
    simulator.AdvanceTo(duration)
    return time.perf_counter() - start, time.process_time() - cpu


class TickReplay:
    """The closed-loop diagram's controllers on one context, stepped by hand."""

    def __init__(self, config: DriveConfig):
        reference = drive_reference(config, standing_leg_length(config.station))
        self.diagram, _ = make_drive_diagram(config, reference)
        self.simulator = Simulator(self.diagram)
        self.simulator.Initialize()  # the TV-LQR's gain sweep, the first control update
        self.context = self.simulator.get_mutable_context()
        diagram = self.diagram
        self.plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.projection = diagram.GetSubsystemByName("projection")
        self.projection_context = self.projection.GetMyContextFromRoot(self.context)
        self.leaves = [diagram.GetSubsystemByName(n) for n in CONTROLLERS]
        self.leaf_contexts = [s.GetMyMutableContextFromRoot(self.context) for s in self.leaves]
        mux = diagram.GetSubsystemByName("actuation_mux")
        self.actuation = mux.GetOutputPort("actuation")
        self.actuation_context = mux.GetMyContextFromRoot(self.context)

    def tick(self, t: float, x: np.ndarray, parts: dict | None = None) -> None:
        clock = time.perf_counter
        t0 = clock()
        self.context.SetTime(t)
        self.plant.SetPositionsAndVelocities(self.plant_context, x)
        t1 = clock()
        self.projection.GetOutputPort("wslip_state").Eval(self.projection_context)
        t2 = clock()
        updates, stamps = [], [t2]
        for leaf, context in zip(self.leaves, self.leaf_contexts, strict=True):
            updates.append(leaf.EvalUniquePeriodicDiscreteUpdate(context))
            stamps.append(clock())
        for context, update in zip(self.leaf_contexts, updates, strict=True):
            context.SetDiscreteState(update)
        t3 = clock()
        self.actuation.Eval(self.actuation_context)
        t4 = clock()
        if parts is not None:
            parts["set state"].append(t1 - t0)
            parts["projection"].append(t2 - t1)
            for name, a, b in zip(CONTROLLERS, stamps[:-1], stamps[1:], strict=True):
                parts[name].append(b - a)
            parts["write state"].append(t3 - stamps[-1])
            parts["actuation"].append(t4 - t3)
            parts["tick"].append(t4 - t0)


def main() -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0,
                        help="simulated seconds of the drive and the passive run (default 10)")
    parser.add_argument("--ticks", type=int, default=1000,
                        help="ticks to replay, at most the drive's 100 Hz states (default 1000)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="drive / passive pairs, run alternately (default 3)")
    args = parser.parse_args()
    duration = check_flag(args.duration, "--duration", 0.0, 60.0, lo_open=True)
    ticks = int(check_flag(args.ticks, "--ticks", 10, 100000))
    repeats = int(check_flag(args.repeats, "--repeats", 1, 20))

    # The drive and the passive plant alternately, each pair back to back:
    # this VM's speed drifts by tens of percent within minutes, so the ratio
    # is the median of the pairs' ratios (the walls are medians too).
    config = DriveConfig(duration=duration)
    drive_walls, passive_walls, drive_cpus, passive_cpus = [], [], [], []
    for r in range(repeats):
        print(f"drive simulation {r + 1}/{repeats} ({duration:g} s: balance, drive, turn, "
              f"squat) ...", flush=True)
        cpu = time.process_time()
        log = simulate_drive(config)
        drive_cpus.append(time.process_time() - cpu)  # (includes building the diagram)
        drive_walls.append(log.wall_time)
        passive_wall, passive_cpu = passive_wall_time(duration)
        passive_walls.append(passive_wall)
        passive_cpus.append(passive_cpu)
        print(f"  wall {log.wall_time:.2f} s, real-time factor {duration / log.wall_time:.3f} "
              f"(CPU {drive_cpus[-1]:.2f} s with the build); passive plant (zero actuation): "
              f"wall {passive_wall:.2f} s, real-time factor {duration / passive_wall:.3f}; "
              f"ratio {log.wall_time / passive_wall:.2f}")
    ratios = [d / p for d, p in zip(drive_walls, passive_walls, strict=True)]
    ratio = float(np.median(ratios))
    drive_wall, passive_wall = float(np.median(drive_walls)), float(np.median(passive_walls))
    drive_cpu, passive_cpu = float(np.median(drive_cpus)), float(np.median(passive_cpus))
    print(f"medians of {repeats}: drive wall {drive_wall:.2f} s, passive wall "
          f"{passive_wall:.2f} s, closed loop over passive {ratio:.2f} "
          f"(pairs: {', '.join(f'{x:.2f}' for x in ratios)})")

    replay = TickReplay(config)
    index = np.linspace(0, len(log.t) - 1, min(ticks, len(log.t))).astype(int)
    for k in index[:50]:  # warm-up
        replay.tick(log.t[k], log.state[:, k])
    parts = {name: [] for name in ("set state", "projection", *CONTROLLERS, "write state",
                                   "actuation", "tick")}
    for k in index:
        replay.tick(log.t[k], log.state[:, k], parts)
    ms = {name: 1e3 * np.asarray(v) for name, v in parts.items()}
    print(f"tick ({len(index)} replayed states), median / 95th percentile [ms]:")
    for name, v in ms.items():
        print(f"  {name:20s} {np.median(v):7.3f} {np.percentile(v, 95):7.3f}")
    tick_median = float(np.median(ms["tick"]))
    tick_p95 = float(np.percentile(ms["tick"], 95))
    in_sim = in_simulation_tick(DriveConfig(duration=min(duration, 5.0)))
    print("tick inside the simulation, median per call [ms]: " + ", ".join(
        f"{name} {value:.3f}" for name, value in in_sim.items()))

    estimator = estimator_tick(min(duration, 3.0))
    estimator_ratio = estimator["estimator_tick"] / estimator["controller_tick"]
    print("in one jump on the estimate, median per call [ms]: " + ", ".join(
        f"{name} {value:.3f}" for name, value in estimator.items())
        + f"; estimator tick / controller tick {estimator_ratio:.3f} "
          f"(target {ESTIMATOR_RATIO_TARGET})")

    if tick_median > TICK_TARGET_MS:
        print(f"tick median {tick_median:.3f} ms > {TICK_TARGET_MS} ms: cProfile of the "
              f"replay (own time per tick) ...")
        replay = TickReplay(config)
        profiler = cProfile.Profile()
        profiler.enable()
        for k in index:
            replay.tick(log.t[k], log.state[:, k])
        profiler.disable()
        stream = io.StringIO()
        stats = pstats.Stats(profiler, stream=stream)
        stats.sort_stats("tottime").print_stats(25)
        print(stream.getvalue())

    result = dict(
        tick_median_ms=round(tick_median, 4),
        tick_p95_ms=round(tick_p95, 4),
        tick_parts_median_ms={name: round(float(np.median(v)), 4) for name, v in ms.items()
                              if name != "tick"},
        tick_in_simulation_ms=round(in_sim["tick"], 4),
        drive_rtf=round(duration / drive_wall, 4),
        passive_rtf=round(duration / passive_wall, 4),
        closed_loop_over_passive=round(ratio, 3),
        closed_loop_over_passive_pairs=[round(x, 3) for x in ratios],
        drive_wall_s=round(drive_wall, 3),
        passive_wall_s=round(passive_wall, 3),
        drive_cpu_s=round(drive_cpu, 3),
        passive_cpu_s=round(passive_cpu, 3),
        duration_s=duration,
        tick_target_ms=TICK_TARGET_MS,
        ratio_target=RATIO_TARGET,
        estimator_tick_ms=round(estimator["estimator_tick"], 4),
        sensor_models_tick_ms=round(estimator["sensor_models_tick"], 4),
        controller_tick_in_jump_ms=round(estimator["controller_tick"], 4),
        estimator_over_controller=round(estimator_ratio, 3),
        estimator_ratio_target=ESTIMATOR_RATIO_TARGET,
        estimator_ok=estimator_ratio <= ESTIMATOR_RATIO_TARGET,
        tick_ok=tick_median <= TICK_TARGET_MS,
        ratio_ok=ratio <= RATIO_TARGET,
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    run_app(main)
