#!/usr/bin/env python3
"""Nezha's controller as its own process: estimator, planners, controllers over LCM.

    python apps/sim_lcm.py          # first: the simulator (or the robot's driver)
    python apps/controller_lcm.py   # then: the controller

Subscribes the IMU's and the joint drives' samples (lcmtypes.nezha_imu_t on
NEZHA_IMU, lcmtypes.nezha_joints_t on NEZHA_JOINTS), runs the state
estimator, the phase switcher, the stance and flight planners and the
controllers on them, and publishes the torque command (lcmtypes.nezha_command_t
on NEZHA_COMMAND) and its status (lcmtypes.nezha_controller_status_t on
NEZHA_STATUS) at 500 Hz. It jumps as the config asks (as apps/jump.py), or,
with --requests, drives and jumps on the request channel's messages
(lcmtypes.nezha_request_t on NEZHA_REQUEST: speed, yaw rate, a jump per rise
of the count), once its estimate is consistent. Without ``lcm.url`` (and --lcm-url) it joins the
loopback hub at tcpq://127.0.0.1:7700.

It runs until Ctrl-C or until no sample has come for ``lcm.sensor_timeout``.
Exit status: 0; 1 if no sample came within ``lcm.startup_timeout``; 2 for
bad input.
"""

import pickle
from pathlib import Path

from pydrake.lcm import DrakeLcm

from wslip_drake.cli import ArgumentParser, run_app
from wslip_drake.config import JumpConfig, load_app_config
from wslip_drake.config_loader import add_config_arguments
from wslip_drake.transport.controller_process import StopRequested, run_controller
from wslip_drake.transport.messages import check_process_line

DEFAULT_URL = "tcpq://127.0.0.1:7700"


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lcm-url", default=None, help="LCM URL (overrides lcm.url)")
    parser.add_argument("--requests", action="store_true",
                        help="drive and jump on the request channel's messages "
                             "(lcmtypes.nezha_request_t) instead of the config's jump")
    parser.add_argument("--record", default=None,
                        help="write the run's record (a pickle, for apps/jump.py --lcm) here")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    config = load_app_config(JumpConfig, args)
    config.estimator.enabled = True  # only the devices' samples cross the process line
    if args.lcm_url is not None:
        config.lcm.url = args.lcm_url
    check_process_line(config)
    config.lcm.validate("lcm")
    stop = StopRequested()
    lcm = DrakeLcm(config.lcm.url or DEFAULT_URL)
    try:
        run = run_controller(config, lcm, stop=stop, requests=args.requests)
    except TimeoutError as error:  # nothing to control: no simulator (or robot) answers
        print(f"controller: {error}", flush=True)
        return 1
    t = run.transport
    print(f"controller: {t['commands_published']} commands, {t['samples_received']} "
          f"samples, {t['malformed']} malformed, {t['stale']} stale; {t['stopped']}",
          flush=True)
    if args.record:
        Path(args.record).write_bytes(pickle.dumps(run))
    return 0


if __name__ == "__main__":
    run_app(main)
