"""apps/roa.py as a subprocess: a coarse grid, its outputs, and bad input."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "apps" / "roa.py"


def run_app(*args, timeout=300):
    return subprocess.run([sys.executable, str(APP), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_coarse_grid_writes_npz_png_and_fractions(tmp_path):
    out = tmp_path / "roa"
    proc = run_app("--resolution", "2", "--thetas", "0,30", "--workers", "2", "--out",
                   str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    data = np.load(out / "roa.npz")
    np.testing.assert_allclose(data["theta_deg"], [0.0, 30.0])
    np.testing.assert_allclose(data["thetadot_deg_s"], [-30.0, 30.0])
    np.testing.assert_allclose(data["ldot_m_s"], [-2.0, 1.0])
    success = data["success"]
    assert success.dtype == np.bool_ and success.shape == (2, 2, 2)
    # Successful runs took off within the documented tolerances.
    err = data["takeoff_error"]
    ok = success
    assert np.all(np.abs(err[ok][:, 0]) <= 1.0)
    assert np.all(np.abs(err[ok][:, 1]) <= 0.05)
    assert np.all(np.abs(err[ok][:, 2]) <= 0.01)
    png = (out / "roa.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # One printed fraction per slice, consistent with the npz.
    lines = re.findall(r"theta =\s*(-?[\d.]+) deg: success\s*([\d.]+)% \((\d+)/(\d+)\)",
                       proc.stdout)
    assert len(lines) == 2
    for i, (th, pct, n_ok, n) in enumerate(lines):
        assert float(th) == data["theta_deg"][i]
        assert int(n) == 4 and int(n_ok) == int(success[i].sum())
        assert float(pct) == pytest.approx(100.0 * int(n_ok) / 4, abs=0.05)


@pytest.mark.parametrize("args, flag", [
    (["--workers", "0"], "--workers"),
    (["--resolution", "1"], "--resolution"),
    (["--resolution", "abc"], "--resolution"),
    (["--thetas", "45"], "--thetas"),
    (["--takeoff-time", "0"], "--takeoff-time"),
    (["--workers", "257"], "--workers"),
    (["--executor", "dask"], "--executor dask: needs --scheduler"),
    (["--executor", "pool"], "--executor"),
    (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler: only with --executor dask"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, flag):
    out = tmp_path / "never"
    proc = run_app(*args, "--out", str(out), timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0]
    assert not out.exists()


def test_unreachable_scheduler_is_one_line_exit_2_and_writes_nothing(tmp_path):
    import socket

    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    out = tmp_path / "never"
    proc = run_app("--executor", "dask", "--scheduler", f"tcp://127.0.0.1:{port}", "--out",
                   str(out), timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--scheduler: cannot reach a dask scheduler" in lines[0]
    assert not out.exists()


def test_an_existing_sweep_needs_resume_and_is_left_alone(tmp_path):
    out = tmp_path / "roa"
    out.mkdir()
    runs = out / "runs.csv"
    runs.write_text("run_id,i\ni00_j00_k00,0\n")
    proc = run_app("--resolution", "2", "--out", str(out), "--no-progress", timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"roa.py: error: --resume: {runs} already has 1 rows; pass --resume to continue it or "
        f"choose another --out"]
    assert runs.read_text() == "run_id,i\ni00_j00_k00,0\n"
    assert sorted(p.name for p in out.iterdir()) == ["runs.csv"]
    # --resume needs the folder it continues.
    proc = run_app("--resolution", "2", "--resume", timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        "roa.py: error: --resume: needs --out, the folder of the sweep to continue"]


def test_config_text_reaches_the_trials_and_bad_config_is_one_line(tmp_path):
    """--config-text sets the template (here a 20 N leg force bound, far below
    what the take-off needs: every run fails); a bad value is one line, exit 2,
    nothing written."""
    out = tmp_path / "weak"
    proc = run_app("--resolution", "2", "--thetas", "0", "--workers", "1", "--out", str(out),
                   "--no-progress", "--config-text", "params: {leg_force_max: 20}")
    assert proc.returncode == 0, proc.stderr
    assert not np.load(out / "roa.npz")["success"].any()
    bad = tmp_path / "bad"
    proc = run_app("--resolution", "2", "--out", str(bad), "--config-text",
                   "params: {leg_force_max: -1}")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "roa.py: error: params.leg_force_max: -1 is outside the allowed range (0, inf)"]
    assert not bad.exists()
