"""The controller and the simulator as two processes over LCM.

The messages against the devices' own layouts and closed forms; the hub
against LCM's tcpq clients (Drake's DrakeLcm) and the machine's socket
tables; the two processes against the in-process jump (the same diagram
halves: lockstep must give the same trajectory, sample for sample); the
watchdog against a killed controller; garbage on every channel.
"""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.lcm import DrakeLcm

from wslip_drake.config import JumpConfig
from wslip_drake.lcmtypes import nezha_command_t, nezha_controller_status_t
from wslip_drake.station import ACTUATOR_NAMES
from wslip_drake.transport.launch import start_hub
from wslip_drake.transport.messages import (
    MalformedMessage,
    SampleFifo,
    decode_command,
    decode_imu,
    decode_joints,
    encode_command,
    encode_imu,
    encode_joints,
)

REPO = Path(__file__).resolve().parents[1]
COUNTS = 2 ** 18


@pytest.fixture
def hub():
    process, url = start_hub()
    yield url
    process.terminate()
    process.wait()


# ---------------------------------------------------------------------------
# Messages.


def test_joint_counts_carry_the_quantised_angles_exactly():
    step = 2.0 * math.pi / COUNTS
    rng = np.random.default_rng(3)
    angles = np.floor(rng.uniform(-300.0, 300.0, 6) / step) * step  # as JointEncoders
    torques = rng.uniform(-60.0, 60.0, 6)
    stamp, got, got_torques = decode_joints(encode_joints(0.123, angles, torques, COUNTS), COUNTS)
    assert stamp == 123000
    assert np.array_equal(got, angles)
    assert np.array_equal(got_torques, torques)


def test_imu_samples_round_trip_and_nan_stays_a_reading():
    sample = np.array([0.1, -0.2, 9.81, math.nan, 0.01, -0.03])
    stamp, got = decode_imu(encode_imu(2.0, sample))
    assert stamp == 2_000_000
    assert np.array_equal(got, sample, equal_nan=True)


@pytest.mark.parametrize("mangle", ["truncated", "other type", "names", "nan torque"])
def test_malformed_commands_are_rejected(mangle):
    data = encode_command(0.001, np.ones(6))
    if mangle == "truncated":
        data = data[:-5]
    elif mangle == "other type":
        data = encode_imu(0.001, np.zeros(6))
    elif mangle == "names":
        message = nezha_command_t.decode(data)
        message.actuator_name = list(reversed(ACTUATOR_NAMES))
        data = message.encode()
    else:
        data = encode_command(0.001, [1.0, math.nan, 0, 0, 0, 0])
    with pytest.raises(MalformedMessage):
        decode_command(data)


def test_joint_samples_with_other_encoders_are_rejected():
    data = encode_joints(0.0, np.zeros(6), np.zeros(6), 2 ** 14)
    with pytest.raises(MalformedMessage, match="counts_per_revolution"):
        decode_joints(data, COUNTS)


def test_sample_fifo_is_the_devices_fifo():
    """The first sample fills every slot; then oldest first (sensors.ImuSensor's layout)."""
    fifo = SampleFifo(6, 2)
    a, b, c = (np.full(6, v) for v in (1.0, 2.0, 3.0))
    fifo.push(a)
    assert np.array_equal(fifo.values, np.concatenate([a, a]))
    fifo.push(b)
    fifo.push(c)
    assert np.array_equal(fifo.values, np.concatenate([b, c]))


# ---------------------------------------------------------------------------
# The hub.


def _wait_until(condition, lcm_clients, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        for client in lcm_clients:
            client.HandleSubscriptions(10)
    return condition()


def test_hub_relays_to_subscribers_of_the_channel_only(hub):
    a, b = DrakeLcm(hub), DrakeLcm(hub)
    got_a, got_b = [], []
    a.Subscribe("NEZHA_COMMAND", got_a.append)
    b.Subscribe("NEZHA_STATUS", got_b.append)
    time.sleep(0.2)  # the subscriptions reach the hub
    b.Publish("NEZHA_COMMAND", b"\x01\x02")
    a.Publish("OTHER", b"x")
    assert _wait_until(lambda: got_a, [a, b])
    _wait_until(lambda: False, [a, b], timeout=0.3)
    assert got_a == [b"\x01\x02"]
    assert got_b == []


def _sockets(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _table(name: str) -> list[tuple[str, str, str]]:
    """(local, remote, inode) of /proc/net/<name>, addresses as hex ip:port."""
    rows = []
    for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
        f = line.split()
        rows.append((f[1], f[2], f[9]))
    return rows


def test_traffic_stays_on_loopback_and_nothing_is_multicast(hub):
    """The hub listens on 127.0.0.1 only; a DrakeLcm client of it holds one
    TCP socket, to 127.0.0.1, and no UDP socket (no multicast)."""
    port = int(hub.rsplit(":", 1)[1])
    client = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\nfrom pydrake.lcm import DrakeLcm\n"
         f"lcm = DrakeLcm({hub!r}); lcm.Subscribe('X', lambda m: None)\n"
         "lcm.Publish('X', b'y'); print('up', flush=True); time.sleep(30)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert client.stdout.readline().strip() == "up"
        loopback = "0100007F"  # 127.0.0.1 in /proc/net/tcp's little-endian hex
        listening = [(local, remote) for local, remote, _ in _table("tcp") + _table("tcp6")
                     if int(local.split(":")[1], 16) == port and remote.endswith(":0000")]
        assert listening and all(local.startswith(loopback) for local, _ in listening)
        inodes = _sockets(client.pid)
        tcp = [(local, remote) for local, remote, inode in _table("tcp") if inode in inodes]
        assert tcp, "the client holds its TCP connection"
        assert all(r == f"{loopback}:{port:04X}" for _, r in tcp), tcp
        assert not [i for *_, i in _table("udp") + _table("udp6") if i in inodes]
        assert not [i for *_, i in _table("tcp6") if i in inodes]
    finally:
        client.kill()
        client.wait()


# ---------------------------------------------------------------------------
# The two processes.


def _config() -> JumpConfig:
    config = JumpConfig()
    config.estimator.enabled = True
    return config


@pytest.mark.slow
def test_jump_app_over_lcm_gives_the_in_process_jump(tmp_path):
    """apps/jump.py --lcm writes a jump's outputs, and lockstep over LCM is the
    in-process diagram cut at the devices: the same trajectory, sample for
    sample (and so the same apex), as the in-process run of the same request."""
    import json

    from conftest import run_app

    from wslip_drake.scenarios.jump import simulate_jump
    from wslip_drake.scenarios.jump_summary import summarize_jump

    out = tmp_path / "run"
    result = run_app("jump", "--lcm", "--out", out)
    assert result.returncode == 0, result.stderr
    for name in ("jump.html", "trajectories.png", "estimation.png", "log.npz", "summary.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["transport"] == "lcm"
    lcm = summary["lcm"]
    assert lcm["mode"] == "lockstep" and lcm["watchdog"] is None
    assert lcm["malformed"] == lcm["stale"] == {"simulator": 0, "controller": 0}
    assert lcm["commands_received"] == lcm["commands_published"]
    assert 0.0 < lcm["round_trip_ms"]["median"] <= lcm["round_trip_ms"]["p99"]

    config = _config()
    local_log = simulate_jump(config)
    local = summarize_jump(local_log, config, ACTUATOR_NAMES)
    assert abs(summary["achieved_com_apex_m"] - local["achieved_com_apex_m"]) <= 0.01
    assert summary["achieved_com_apex_m"] == pytest.approx(local["achieved_com_apex_m"],
                                                           abs=1e-12)
    log = np.load(out / "log.npz")
    for name in ("t", "q", "v", "u", "phase", "reference", "estimated_state"):
        assert np.array_equal(log[name], getattr(local_log, name), equal_nan=True), name


@pytest.mark.parametrize("app, args, needle", [
    ("sim_lcm", ["--config-text", "{sensors: {imu: {period: 0.002, fifo: 1}}}"],
     "sensors.imu.period: must equal station.time_step"),
    ("controller_lcm", ["--config-text", "lcm: {channels: {imu: ''}}"],
     "lcm.channels.imu: 1 to 63 printable ASCII characters"),
    ("controller_lcm", ["--config-text", "lcm: {url: 'http://x'}"], "lcm.url: an LCM URL"),
])
def test_bad_input_is_one_line_and_exit_2(app, args, needle, tmp_path):
    """(apps/jump.py --lcm's are rows of docs/cli-errors.md.)"""
    from conftest import assert_usage_error, run_app

    out = tmp_path / "run"
    result = run_app(app, *args, timeout=120)
    assert_usage_error(result, needle, out)


def _start(app: str, config_path: Path, url: str, *extra) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(REPO / "apps" / f"{app}.py"), "--config", str(config_path),
         "--lcm-url", url, *map(str, extra)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _status_time(lcm: DrakeLcm, at_least: float, sim: subprocess.Popen,
                 timeout: float = 300.0) -> float:
    """Wait for a controller status at or after ``at_least`` [s] while the
    simulator runs; its time."""
    seen = []

    def on_status(data):
        seen.append(nezha_controller_status_t.decode(data).utime * 1e-6)

    lcm.Subscribe("NEZHA_STATUS", on_status)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and sim.poll() is None:
        lcm.HandleSubscriptions(50)
        if seen and seen[-1] >= at_least:
            return seen[-1]
    output = sim.communicate(timeout=60)[0] if sim.poll() is not None else ""
    raise AssertionError(f"no controller status past {at_least} s: {output}")


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_watchdog_damps_the_joints_when_the_controller_dies(hub, tmp_path, mode):
    import pickle

    config = _config()
    config.lcm.mode = mode
    # At half real time: a wall-clock loop on a shared 2-core machine (three
    # processes) with a margin.
    config.lcm.realtime_rate = 0.5
    config.lcm.lockstep_timeout = 0.5
    config.lcm.watchdog_run_on = 0.3
    path = tmp_path / "config.yaml"
    path.write_text(yaml_dump_typed(config))
    record = tmp_path / "sim.pkl"
    controller = _start("controller_lcm", path, hub)
    sim = _start("sim_lcm", path, hub, "--record", record)
    try:
        t_kill = _status_time(DrakeLcm(hub), 0.8, sim)  # balancing
        controller.send_signal(signal.SIGKILL)
        output, _ = sim.communicate(timeout=120)
    finally:
        for process in (controller, sim):
            if process.poll() is None:
                process.kill()
    assert sim.returncode == 1, output
    run = pickle.loads(record.read_bytes())
    watchdog = run.transport["watchdog"]
    assert watchdog is not None, output
    limit = config.lcm.lockstep_timeout if mode == "lockstep" else config.lcm.watchdog_timeout
    # It acted after its time without a command, and within a tick's slack of it.
    assert limit <= watchdog["wall_gap_s"] <= limit + 0.1, watchdog
    assert t_kill - 0.01 <= watchdog["time"] <= t_kill + (0.05 if mode == "lockstep" else 1.0)
    # The run went on damped for watchdog_run_on and stopped.
    assert run.record["sim_time"] == pytest.approx(watchdog["time"] + config.lcm.watchdog_run_on,
                                                   abs=2e-3)
    assert "watchdog" in output


@pytest.mark.slow
def test_garbage_on_every_channel_is_counted_and_ignored(hub, tmp_path):
    import pickle

    config = _config()
    path = tmp_path / "config.yaml"
    path.write_text(yaml_dump_typed(config))
    records = {name: tmp_path / f"{name}.pkl" for name in ("sim", "controller")}
    controller = _start("controller_lcm", path, hub, "--record", records["controller"])
    sim = _start("sim_lcm", path, hub, "--record", records["sim"], "--until", 1.0)
    noise = DrakeLcm(hub)
    try:
        _status_time(noise, 0.2, sim)
        channels = config.lcm.channels
        for channel in (channels.imu, channels.joints, channels.command, channels.status):
            truncated = encode_command(99.0, np.ones(6))[:-1]
            for garbage in (b"", b"\x00" * 3, os.urandom(64), truncated):
                noise.Publish(channel, garbage)
        output, _ = sim.communicate(timeout=300)
        assert sim.returncode == 0, output
        controller.send_signal(signal.SIGINT)
        controller_output, _ = controller.communicate(timeout=60)
        assert controller.returncode == 0, controller_output
    finally:
        for process in (controller, sim):
            if process.poll() is None:
                process.kill()
    sim_run = pickle.loads(records["sim"].read_bytes())
    controller_run = pickle.loads(records["controller"].read_bytes())
    assert sim_run.transport["watchdog"] is None
    assert sim_run.transport["malformed"] >= 4  # command (and status) garbage
    assert controller_run.transport["malformed"] >= 8  # imu and joints garbage
    assert sim_run.record["sim_time"] == pytest.approx(1.0)


@pytest.mark.slow
def test_the_controller_drives_and_jumps_on_requests(hub, tmp_path):
    """apps/controller_lcm.py --requests: a jump request on the request
    channel (standing, the estimate settled) is a jump: take-off stance,
    flight, landing, balance; the status reports it started, none refused."""
    import pickle

    from wslip_drake.transport.messages import encode_request

    config = _config()
    path = tmp_path / "config.yaml"
    path.write_text(yaml_dump_typed(config))
    record = tmp_path / "controller.pkl"
    controller = _start("controller_lcm", path, hub, "--requests", "--record", record)
    sim = _start("sim_lcm", path, hub, "--until", 3.6)
    client = DrakeLcm(hub)
    phases, statuses = set(), []

    def on_status(data):
        status = nezha_controller_status_t.decode(data)
        statuses.append(status)
        phases.add(status.phase)

    client.Subscribe("NEZHA_STATUS", on_status)
    try:
        deadline = time.monotonic() + 300
        while not (statuses and statuses[-1].utime >= 1_000_000):
            assert time.monotonic() < deadline and sim.poll() is None
            client.HandleSubscriptions(50)
        client.Publish("NEZHA_REQUEST", encode_request(1.0, jump_count=1, jump_apex=0.8))
        while sim.poll() is None:
            client.HandleSubscriptions(50)
        output, _ = sim.communicate(timeout=60)
        assert sim.returncode == 0, output
        controller.send_signal(signal.SIGINT)
        controller.communicate(timeout=60)
    finally:
        for process in (controller, sim):
            if process.poll() is None:
                process.kill()
    run = pickle.loads(record.read_bytes())
    assert run.transport["requests_received"] == 1
    assert phases == {0, 1, 2, 3}  # balance, take-off stance, flight, landing stance
    last = statuses[-1]
    assert (last.jumps_started, last.jumps_refused) == (1, 0)
    assert math.isfinite(last.touchdown_time)
    started, _, apex = run.record["jump"]
    assert started == 1 and apex == pytest.approx(0.8)


def test_the_shipped_types_are_lcm_gens_output(tmp_path):
    """wslip_drake/lcmtypes/*.py are what lcm-gen (the test extra's lcm)
    generates from the .lcm files beside them."""
    import shutil

    lcm_gen = shutil.which("lcm-gen") or str(Path(sys.executable).with_name("lcm-gen"))
    sources = sorted((REPO / "wslip_drake" / "lcmtypes").glob("*.lcm"))
    assert len(sources) == 5
    subprocess.run([lcm_gen, "--python", "--ppath", str(tmp_path), *map(str, sources)],
                   check=True)
    shipped = REPO / "wslip_drake" / "lcmtypes"
    generated = sorted((tmp_path / "lcmtypes").glob("*.py"))
    assert [p.name for p in generated] == sorted(p.name for p in shipped.glob("*.py"))
    for path in generated:
        assert path.read_text() == (shipped / path.name).read_text(), path.name
