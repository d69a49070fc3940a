"""A jump as three processes on this machine: hub, controller, simulator.

:func:`simulate_jump_lcm` starts the loopback hub (:mod:`.hub`, when
``lcm.url`` is ""), ``apps/controller_lcm.py`` and ``apps/sim_lcm.py``,
each with the same configuration (written as YAML), waits for the
simulator to finish, stops the controller (SIGINT: it finishes its tick and
writes its record) and merges the two records into one
:class:`~wslip_drake.scenarios.jump.JumpLog`, as the in-process
:func:`~wslip_drake.scenarios.jump.simulate_jump` returns.
"""

import os
import pickle
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from wslip_drake.config import JumpConfig
from wslip_drake.perturbations import apply_plant_perturbations
from wslip_drake.scenarios.jump import JumpLog, assemble_jump_log, plan_jump
from wslip_drake.transport.sim_process import make_sim_diagram

#: The apps the launcher runs.
APPS = Path(__file__).resolve().parents[2] / "apps"


class ProcessFailed(RuntimeError):
    """A process of the run exited without its record."""


@dataclass
class LcmRun:
    """A jump run over LCM."""

    log: JumpLog
    # The simulator's and the controller's process-line figures, and the URL.
    transport: dict


def lcm_summary(run: LcmRun) -> dict:
    """``summary.json``'s ``lcm``: the URL, the timing mode, the messages
    each side counted, the watchdog, the round trips (median, 99th
    percentile [ms]) and the lockstep's wall time per simulated second."""
    sim, controller = run.transport["sim"], run.transport["controller"]
    trips = sim["round_trip_ms"]
    return dict(
        url=run.transport["url"], mode=sim["mode"],
        samples_published=sim["samples_published"], commands_received=sim["commands_received"],
        commands_published=controller["commands_published"],
        samples_received=controller["samples_received"],
        malformed=dict(simulator=sim["malformed"], controller=controller["malformed"]),
        stale=dict(simulator=sim["stale"], controller=controller["stale"]),
        watchdog=sim["watchdog"],
        round_trip_ms=dict(median=float(np.median(trips)) if len(trips) else None,
                           p99=float(np.percentile(trips, 99)) if len(trips) else None),
        wall_per_sim_s=sim["wall_time_s"] / max(run.log.sim_time, 1e-9))


def start_hub(timeout: float = 30.0) -> tuple[subprocess.Popen, str]:
    """A hub on 127.0.0.1 at a free port: (its process, its tcpq URL)."""
    hub = subprocess.Popen([sys.executable, "-m", "wslip_drake.transport.hub", "--port", "0"],
                           stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    line = ""
    while time.monotonic() < deadline:
        line = hub.stdout.readline()
        match = re.search(r"tcpq://127\.0\.0\.1:\d+", line)
        if match:
            return hub, match.group(0)
        if hub.poll() is not None:
            break
    hub.kill()
    raise ProcessFailed(f"the LCM hub did not start: {line.strip()!r}")


def _stop(process: subprocess.Popen | None, timeout: float) -> None:
    if process is None or process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def simulate_jump_lcm(config: JumpConfig, *, html: Path | None = None,
                      max_time: float | None = None, timeout: float = 1800.0) -> LcmRun:
    """Run the jump of ``config`` as a controller process and a simulator
    process over LCM (``config.lcm``); ``html``: where the simulator saves
    its Meshcat recording; ``max_time``: run to this simulated time instead
    (``apps/sim_lcm.py --until``). Raises :class:`ProcessFailed` if either
    exits without its record."""
    plan = plan_jump(config)
    wall = time.perf_counter()
    hub = None
    processes = []
    with tempfile.TemporaryDirectory(prefix="wslip-lcm-") as tmp:
        tmp = Path(tmp)
        url = config.lcm.url
        if not url:
            hub, url = start_hub()
        (tmp / "config.yaml").write_text(yaml_dump_typed(config))
        common = ["--config", str(tmp / "config.yaml"), "--lcm-url", url]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            controller = subprocess.Popen(
                [sys.executable, str(APPS / "controller_lcm.py"), *common,
                 "--record", str(tmp / "controller.pkl")], env=env)
            processes.append(controller)
            sim = subprocess.Popen(
                [sys.executable, str(APPS / "sim_lcm.py"), *common,
                 "--record", str(tmp / "sim.pkl"),
                 *(["--html", str(html)] if html is not None else []),
                 *(["--until", repr(max_time)] if max_time is not None else [])], env=env)
            processes.append(sim)
            sim.wait(timeout)
            _stop(controller, 60.0)
        finally:
            for process in processes:
                if process.poll() is None:
                    process.kill()
                    process.wait()
            _stop(hub, 5.0)
        records = {}
        for name in ("sim", "controller"):
            path = tmp / f"{name}.pkl"
            if not path.is_file():
                status = processes[1 if name == "sim" else 0].returncode \
                    if len(processes) == 2 else None
                raise ProcessFailed(f"the {name} process exited without its record "
                                    f"(status {status})")
            records[name] = pickle.loads(path.read_bytes())
    sim_run, controller_run = records["sim"], records["controller"]
    record = {**controller_run.record, **sim_run.record,
              "logs": {**controller_run.record["logs"], **sim_run.record["logs"]}}
    # The simulated robot's parameters (perturbed torso), for the momentum.
    diagram = make_sim_diagram(config)
    context = diagram.CreateDefaultContext()
    apply_plant_perturbations(diagram, context, config.perturbations)
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    log = assemble_jump_log(plan, record, plant, plant.GetMyContextFromRoot(context),
                            time.perf_counter() - wall)
    return LcmRun(log=log, transport=dict(url=url, sim=sim_run.transport,
                                          controller=controller_run.transport))
