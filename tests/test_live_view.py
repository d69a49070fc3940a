"""Live runs a person can catch: ``--meshcat`` waits for a browser before the
run starts and serves the scene after it until Ctrl-C; ``--no-wait`` starts
at once and exits. The "browser" is a websocket opened on the printed URL
with the handshake a browser sends (RFC 6455), which Meshcat counts as a
connection."""

import base64
import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from urllib.parse import urlparse

import pytest
from conftest import REPO, assert_usage_error, run_app


def _start(*args):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, str(REPO / "apps" / "jump.py"), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env=env)


def _read_until(proc, pattern, timeout):
    """Lines of stdout until one matches ``pattern`` (the match), or fail."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        found = re.search(pattern, line)
        if found:
            return found
    stderr = proc.stderr.read() if proc.poll() is not None else ""
    pytest.fail(f"no line matching {pattern!r}; stderr: {stderr}")


def _open_websocket(url):
    """A websocket client on ``url``: the HTTP upgrade, then a thread that drains it."""
    u = urlparse(url)
    sock = socket.create_connection((u.hostname, u.port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                  "Sec-WebSocket-Version: 13\r\n\r\n").encode())
    reply = sock.recv(4096)
    assert reply.startswith(b"HTTP/1.1 101"), reply[:200]
    sock.settimeout(None)

    def drain():
        with contextlib.suppress(OSError):
            while sock.recv(65536):
                pass

    threading.Thread(target=drain, daemon=True).start()
    return sock


@pytest.mark.slow
def test_waits_for_a_browser_then_serves_until_ctrl_c(tmp_path):
    proc = _start("--meshcat", "--out", tmp_path)
    try:
        url = _read_until(proc, r"Meshcat: (http://\S+)", 120).group(1)
        _read_until(proc, r"waiting for a browser", 30)
        time.sleep(3.0)  # no browser: nothing runs, nothing is written
        assert proc.poll() is None and not (tmp_path / "summary.json").exists()
        sock = _open_websocket(url)
        _read_until(proc, r"serving the scene and its recording", 180)
        # The run is over and written; the page is still served.
        summary = json.loads((tmp_path / "summary.json").read_text())
        assert summary["success"]
        with socket.create_connection((urlparse(url).hostname, urlparse(url).port), 5) as http:
            http.sendall(b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\n")
            assert http.recv(64).startswith(b"HTTP/1.1 200")
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0  # the run's verdict, not an interruption
        sock.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.slow
def test_no_wait_starts_at_once_and_exits(tmp_path):
    result = run_app("jump", "--meshcat", "--no-wait", "--apex", "0.9", "--out", tmp_path,
                     timeout=300)
    assert result.returncode == 0, result.stderr
    assert "waiting for a browser" not in result.stdout
    assert (tmp_path / "summary.json").is_file()


def test_no_wait_needs_meshcat(tmp_path):
    assert_usage_error(run_app("jump", "--no-wait", "--out", tmp_path / "never"),
                       "--no-wait: only with --meshcat", tmp_path / "never")
