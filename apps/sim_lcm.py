#!/usr/bin/env python3
"""The simulated Nezha as its own process: station and sensors over LCM.

    python apps/sim_lcm.py                    # lockstep, on the loopback hub it starts
    python apps/controller_lcm.py             # (another terminal) the controller
    python apps/sim_lcm.py --mode realtime --meshcat

Publishes the torso IMU's samples (lcmtypes.nezha_imu_t on NEZHA_IMU) and the
joint drives' (lcmtypes.nezha_joints_t: encoder counts, applied torques, on
NEZHA_JOINTS) at 1 kHz, and applies the newest torque command
(lcmtypes.nezha_command_t on NEZHA_COMMAND). The channels, the URL and the
watchdog are the config's ``lcm`` block. Without ``lcm.url`` (and
--lcm-url) it starts a loopback hub at tcpq://127.0.0.1:7700: start it
before the controller.

Lockstep (default): each command is waited for, deterministic. Realtime: the
steps keep to the wall clock. Either way, a command missing for
``lcm.watchdog_timeout`` makes the drives damp the joints (the run then ends).

Exit status: 0 for a run to its end, 1 if the watchdog acted, 2 for bad input.
"""

import pickle
import subprocess
import sys
import time
from pathlib import Path

from pydrake.lcm import DrakeLcm

from wslip_drake.cli import ArgumentParser, check_flag, run_app
from wslip_drake.config import JumpConfig, load_app_config
from wslip_drake.config_loader import add_config_arguments
from wslip_drake.transport.config import MODES
from wslip_drake.transport.messages import check_process_line
from wslip_drake.transport.sim_process import run_sim
from wslip_drake.visualization import (
    add_live_view_arguments,
    check_live_view_arguments,
    close_live_view,
    open_live_view,
    save_recording,
    set_default_camera,
    start_meshcat,
)

#: The hub this app starts when no URL is given.
DEFAULT_URL = "tcpq://127.0.0.1:7700"


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lcm-url", default=None, help="LCM URL (overrides lcm.url)")
    parser.add_argument("--mode", choices=MODES, default=None, help="timing (overrides lcm.mode)")
    parser.add_argument("--until", type=float, default=None,
                        help="run to this simulated time [s] (default: the jump's end, as "
                             "the controller's status says)")
    parser.add_argument("--html", default=None,
                        help="save the Meshcat recording to this file at the end")
    parser.add_argument("--record", default=None,
                        help="write the run's record (a pickle, for apps/jump.py --lcm) here")
    add_live_view_arguments(parser)
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    check_live_view_arguments(args)
    config = load_app_config(JumpConfig, args)
    config.estimator.enabled = True  # only the devices' samples cross the process line
    if args.lcm_url is not None:
        config.lcm.url = args.lcm_url
    if args.mode is not None:
        config.lcm.mode = args.mode
    check_process_line(config)
    config.lcm.validate("lcm")
    if args.until is not None:
        check_flag(args.until, "--until", 0.0, 600.0, lo_open=True)
    hub = None
    if not config.lcm.url:
        config.lcm.url = DEFAULT_URL
        hub = subprocess.Popen([sys.executable, "-m", "wslip_drake.transport.hub",
                                "--port", DEFAULT_URL.rsplit(":", 1)[1]])
        time.sleep(0.5)
    try:
        meshcat = start_meshcat() if (args.meshcat or args.html) else None
        if meshcat is not None:
            set_default_camera(meshcat, target=(config.speed * 2.0, 0.0, 0.6), distance=3.2)
        open_live_view(meshcat, args)
        lcm = DrakeLcm(config.lcm.url)
        print(f"simulator on {config.lcm.url} ({config.lcm.mode}); waiting for the "
              f"controller", flush=True)
        run = run_sim(config, lcm, meshcat=meshcat, max_time=args.until)
        t = run.transport
        print(f"simulated {t['steps'] * config.station.time_step:.3f} s, to {t['ended']}: "
              f"{t['samples_published']} samples published, {t['commands_received']} "
              f"commands, {t['malformed']} malformed, {t['stale']} stale"
              + (f", {t['late_steps']} late steps" if config.lcm.mode == "realtime" else ""),
              flush=True)
        if args.html:
            save_recording(meshcat, Path(args.html))
        if args.record:
            Path(args.record).write_bytes(pickle.dumps(run))
        close_live_view(meshcat, args)
    finally:
        if hub is not None:
            hub.terminate()
            hub.wait()
    return 1 if run.transport["watchdog"] else 0


if __name__ == "__main__":
    run_app(main)
