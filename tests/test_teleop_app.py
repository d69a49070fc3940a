"""apps/teleop.py end to end: scripted runs (outputs, the jump envelope,
refusals that never make it fall) and live runs driven from a real headless
Chromium (key presses through the DevTools protocol) and from a gamepad
message on the page's websocket."""

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, run_app

#: The plant's floating-base coordinates, first in log.npz's position_names.
BASE = ["torso_qw", "torso_qx", "torso_qy", "torso_qz", "torso_x", "torso_y", "torso_z"]


def _script(tmp_path, text: str) -> Path:
    path = tmp_path / "commands.yaml"
    path.write_text(text)
    return path


def _outputs(out: Path) -> tuple[dict, dict]:
    for name in ("jump.html", "trajectories.png", "log.npz", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    log = dict(np.load(out / "log.npz"))
    return summary, log


def test_both_example_scripts_load():
    from wslip_drake.scenarios.teleop import TeleopConfig
    from wslip_drake.switching.command_script import load_command_script

    for name in ("drive_and_jump.yaml", "turn_and_jump.yaml"):
        commands = load_command_script(REPO / "apps" / "scripts" / name,
                                       TeleopConfig().command_limits())
        assert any(c.is_jump for c in commands) and not all(c.is_jump for c in commands)


@pytest.mark.slow
@pytest.mark.parametrize("script", ["turn_and_jump.yaml"])
def test_the_example_scripts_run(tmp_path, script):
    out = tmp_path / "out"
    result = run_app("teleop", "--script", f"apps/scripts/{script}", "--out", out)
    assert result.returncode == 0, result.stdout + result.stderr
    summary, log = _outputs(out)
    assert summary["success"] is True and summary["terrain"] == {"kind": "flat", "profile": []}
    assert list(log["position_names"][:7]) == BASE
    assert log["q"].shape == (len(log["position_names"]), len(log["t"]))
    assert log["v"].shape == (len(log["velocity_names"]), len(log["t"]))
    for jump in summary["jumps"]:
        assert jump["success"] is True
        assert abs(jump["achieved_com_apex_m"] - jump["desired_apex_m"]) < 0.05
    if script == "turn_and_jump.yaml":
        # The second request comes during the first jump: refused, and the robot carries on.
        assert [r["time_s"] for r in summary["refused"]] == [3.4]
        assert "not balanced yet" in summary["refused"][0]["reason"]
        assert len(summary["jumps"]) == 3
        # The first jump, requested while turning at 0.4 rad/s, lands turning.
        t, yaw = log["t"], log["twip"][3]
        first = summary["jumps"][0]
        # (The axle's yaw rate from the wheel speeds jumps at the impact itself.)
        flight = (t > first["takeoff_time_s"]) & (t < first["touchdown_time_s"] - 0.03)
        landing = (t > first["touchdown_time_s"]) & (t < first["touchdown_time_s"] + 0.8)
        after = (t > first["touchdown_time_s"] + 0.8) & (t < first["touchdown_time_s"] + 1.5)
        assert np.all(np.abs(yaw[flight] - 0.4) < 0.08)
        assert abs(np.mean(yaw[landing]) - 0.4) < 0.05 and np.all(np.abs(yaw[after] - 0.4) < 0.05)


@pytest.mark.slow
def test_jumps_at_the_corners_of_the_envelope_are_always_executed(tmp_path):
    """Apex 0.8-1.1 m, |speed| <= 1 m/s, |yaw rate| <= 0.5 rad/s, each asked
    for 1.5 s after the last command change: executed at that speed and
    yaw rate, and landed."""
    corners = [(1.0, 0.5, 1.1), (-1.0, -0.5, 0.8), (1.0, -0.5, 0.8), (0.0, 0.5, 1.1)]
    lines, t = [], 0.5
    for speed, yaw, apex in corners:
        lines.append(f"- {{at: {t:g}, speed: {speed:g}, yaw_rate: {yaw:g}}}")
        lines.append(f"- {{at: {t + 1.5:g}, jump: {apex:g}}}")
        t += 4.5
    out = tmp_path / "out"
    result = run_app("teleop", "--script", _script(tmp_path, "\n".join(lines)),
                     "--until", t + 1.5, "--out", out)  # the last landing's 2 s balance check
    assert result.returncode == 0, result.stdout + result.stderr
    summary, log = _outputs(out)
    assert summary["refused"] == [] and len(summary["jumps"]) == len(corners)
    t_log = log["t"]
    for (speed, yaw, apex), jump in zip(corners, summary["jumps"], strict=True):
        assert jump["success"] is True and jump["desired_apex_m"] == apex
        assert abs(jump["achieved_com_apex_m"] - apex) < 0.05
        i = np.searchsorted(t_log, jump["jump_start_time_s"])
        np.testing.assert_allclose(log["drive_command"][:, i], [speed, yaw])
        # It jumps at the commanded speed and yaw rate: the sensed ones at the take-off.
        k = np.searchsorted(t_log, jump["takeoff_time_s"])
        assert abs(log["twip"][3, k] - yaw) < 0.1


@pytest.mark.slow
def test_requests_that_cannot_be_done_are_refused_and_nothing_falls(tmp_path):
    script = _script(tmp_path, """
- {at: 0.5, speed: 1.3}
- {at: 0.6, jump: 1.0}            # too fast (it does not wait for the speed to settle)
- {at: 3.5, jump: 1.0}            # too fast
- {at: 4.0, speed: 0.5, yaw_rate: 0.8}
- {at: 7.0, jump: 1.0}            # turning too fast
- {at: 7.5, yaw_rate: 0.0}
- {at: 10.0, jump: 1.0}
- {at: 10.3, jump: 1.0}           # during the jump
- {at: 10.5, speed: 1.0}          # during the jump: taken up after the landing
""")
    out = tmp_path / "out"
    result = run_app("teleop", "--script", script, "--until", 15, "--out", out)
    assert result.returncode == 0, result.stdout + result.stderr
    summary, log = _outputs(out)
    reasons = [(r["time_s"], r["reason"].split(":")[0]) for r in summary["refused"]]
    assert [t for t, _ in reasons] == pytest.approx([0.6, 3.5, 7.0, 10.3], abs=0.011)
    assert [w for _, w in reasons] == ["too fast", "too fast", "turning too fast",
                                       "not balanced yet"]
    assert summary["success"] is True and len(summary["jumps"]) == 1
    assert abs(log["twip"][2, -1] - 1.0) < 0.1  # the speed change after the landing


# --- live runs -----------------------------------------------------------------------------------

def _start_live(*args):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, str(REPO / "apps" / "teleop.py"), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env=env)


def _lines_until(proc, pattern, timeout, seen=None):
    """Read stdout until a line matches ``pattern``; returns the match."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if seen is not None:
            seen.append(line)
        found = re.search(pattern, line)
        if found:
            return found
    proc.kill()
    pytest.fail(f"no line matching {pattern!r}; stderr: {proc.stderr.read()}")


class DevTools:
    """A headless Chromium page, driven through its DevTools protocol."""

    FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--remote-debugging-port=0", "--remote-allow-origins=*"]

    def __init__(self, url: str):
        import websocket

        chromium = shutil.which("chromium")
        assert chromium, "Chromium is missing: .ci/setup installs it (apt-get install chromium)"
        self._profile = tempfile.TemporaryDirectory(ignore_cleanup_errors=True)
        profile = f"--user-data-dir={self._profile.name}"
        self.proc = subprocess.Popen([chromium, *self.FLAGS, profile, url],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)  # its renderers in its group
        port_file = Path(self._profile.name) / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not port_file.exists() or not port_file.read_text().strip():
            assert time.monotonic() < deadline, "Chromium did not open its DevTools port"
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        while True:
            pages = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list").read())
            pages = [p for p in pages if p.get("type") == "page"]
            if pages:
                break
            assert time.monotonic() < deadline, "no page in Chromium"
            time.sleep(0.1)
        self._ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=10)
        self._id = 0

    def call(self, method: str, **params):
        self._id += 1
        self._ws.send(json.dumps(dict(id=self._id, method=method, params=params)))
        while True:
            reply = json.loads(self._ws.recv())
            if reply.get("id") == self._id:
                return reply

    def press(self, code: str, key: str, keycode: int) -> None:
        """A real key press: keyDown then keyUp (Input.dispatchKeyEvent)."""
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, code=code, key=key,
                      windowsVirtualKeyCode=keycode, nativeVirtualKeyCode=keycode)

    def close(self) -> None:
        self._ws.close()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self._profile.cleanup()


@pytest.mark.slow
def test_keys_pressed_in_chromium_drive_and_jump(tmp_path):
    out = tmp_path / "out"
    app = _start_live("--until", 16, "--out", out)
    browser = None
    try:
        url = _lines_until(app, r"Meshcat: (\S+)", 120).group(1)
        browser = DevTools(url)
        _lines_until(app, r"^live:", 60)  # the browser is connected: the run started
        time.sleep(1.0)
        for _ in range(5):
            browser.press("KeyW", "w", 87)  # +0.1 m/s each
            time.sleep(0.1)
        for _ in range(3):
            browser.press("KeyA", "a", 65)  # +0.1 rad/s each
            time.sleep(0.1)
        time.sleep(3.0)
        browser.press("Space", " ", 32)
        time.sleep(1.0)
        lines = []
        found = _lines_until(app, r"^wrote ", 120, seen=lines)
        assert found
        app.send_signal(signal.SIGINT)  # it serves the recording until Ctrl-C
        app.wait(30)
    finally:
        if browser is not None:
            browser.close()
        if app.poll() is None:
            app.kill()
    summary, log = _outputs(out)
    command = log["drive_command"]
    assert command[0].max() == pytest.approx(0.5) and command[1].max() == pytest.approx(0.3)
    # The speed and the yaw rate followed the commands ...
    t = log["t"]
    settled = t > t[np.argmax(command[1] > 0.29)] + 1.5
    balancing = settled & (log["phase"] == 0)
    for jump in summary["jumps"]:  # the landing's own swing is not the drive's
        balancing &= ~((t > jump["jump_start_time_s"]) & (t < jump["touchdown_time_s"] + 1.5))
    assert np.all(np.abs(log["twip"][2, balancing] - 0.5) < 0.1)
    assert np.all(np.abs(log["twip"][3, balancing] - 0.3) < 0.1)
    # ... and Space jumped (landed, balanced).
    assert len(summary["jumps"]) == 1 and summary["jumps"][0]["success"] is True, lines


@pytest.mark.slow
def test_a_gamepad_message_on_the_page_websocket_drives_and_jumps(tmp_path):
    import msgpack
    import websocket

    out = tmp_path / "out"
    app = _start_live("--no-wait", "--until", 9, "--out", out)
    try:
        url = _lines_until(app, r"Meshcat: (\S+)", 120).group(1)
        ws = websocket.create_connection(url.replace("http://", "ws://"), timeout=10)
        _lines_until(app, r"^live:", 60)

        def send(axes, a):
            pad = dict(index=0, button_values=[float(a)] + [0.0] * 16, axes=axes)
            ws.send(msgpack.packb(dict(type="gamepad", name="", gamepad=pad)),
                    opcode=websocket.ABNF.OPCODE_BINARY)

        send([0.0, -0.4, 0.0, 0.0], 0)  # left stick 0.4 up: 0.4 of the 1 m/s limit
        time.sleep(3.5)
        send([0.0, -0.4, 0.0, 0.0], 1)  # A
        time.sleep(0.3)
        send([0.0, -0.4, 0.0, 0.0], 0)
        _lines_until(app, r"^wrote ", 60)
        ws.close()
        app.wait(30)
    finally:
        if app.poll() is None:
            app.kill()
    summary, log = _outputs(out)
    assert log["drive_command"][0].max() == pytest.approx(0.4)
    assert len(summary["jumps"]) == 1 and summary["jumps"][0]["success"] is True


@pytest.mark.slow
def test_on_a_step_a_jump_short_of_the_edge_is_refused_and_the_robot_stops(tmp_path):
    """A 0.3 m step at x = 3 m: a jump far from it goes; one asked for while
    rolling at it from 0.65 m away (a 1 m jump at 0.5 m/s cannot clear it) is
    refused, naming the edge; the robot is stopped before it and stays up."""
    script = _script(tmp_path, """
- {at: 0.5, speed: 0.5}
- {at: 3.0, jump: 1.0}
- {at: 6.0, jump: 1.0}
- {at: 6.1, speed: 0.0}
""")
    out = tmp_path / "out"
    result = run_app("teleop", "--step-height", 0.3, "--script", script, "--until", 9,
                     "--out", out)
    assert result.returncode == 0, result.stdout + result.stderr
    summary, log = _outputs(out)
    assert summary["terrain"]["kind"] == "step" and summary["terrain"]["profile"]
    assert len(summary["jumps"]) == 1 and summary["jumps"][0]["success"] is True
    (refused,) = summary["refused"]
    assert refused["time_s"] == pytest.approx(6.0, abs=0.011)
    assert refused["reason"].startswith("too close to an edge at x = 3.00 m")
    assert log["wslip"][0, -1] < 3.0 - 0.1  # stopped short of the edge


@pytest.mark.slow
def test_reset_puts_the_robot_back_at_the_start_with_time_running_on():
    from wslip_drake.meshcat_teleop import SPEED, MeshcatTeleop
    from wslip_drake.scenarios.jump import start_simulation
    from wslip_drake.scenarios.teleop import TeleopConfig, make_teleop_diagram, reset_to_start
    from wslip_drake.visualization import start_meshcat

    config = TeleopConfig()
    meshcat = start_meshcat()
    controls = MeshcatTeleop(meshcat)
    jump = make_teleop_diagram(config, controls, log_period=0.01)
    simulator = start_simulation(jump, config.jump)
    context = simulator.get_mutable_context()
    initial = jump.diagram.GetOutputPort("state").Eval(context).copy()
    meshcat.SetSliderValue(SPEED, 0.5)
    simulator.AdvanceTo(2.0)
    moved = jump.diagram.GetOutputPort("state").Eval(context)
    assert moved[4] > 0.3  # rolled forward (torso x)
    t = reset_to_start(simulator, jump.diagram, config, controls)
    assert t == pytest.approx(2.0) and context.get_time() == pytest.approx(2.0)
    np.testing.assert_allclose(jump.diagram.GetOutputPort("state").Eval(context), initial)
    assert meshcat.GetSliderValue(SPEED) == 0.0
    simulator.AdvanceTo(3.0)  # balances on from there, at rest
    state = jump.diagram.GetOutputPort("state").Eval(context)
    assert abs(state[4] - initial[4]) < 0.05
    assert abs(jump.diagram.GetOutputPort("twip_state").Eval(context)[0]) < 0.05
