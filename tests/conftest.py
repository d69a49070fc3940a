"""Shared test helpers."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run_app(app: str, *args, timeout=600):
    """Run ``apps/<app>.py`` with this interpreter; returns CompletedProcess."""
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, str(REPO / "apps" / f"{app}.py"), *map(str, args)],
        capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env,
    )


@pytest.fixture
def app_runner():
    return run_app


@pytest.fixture(scope="module")
def plant():
    """Nezha alone in a continuous-time plant (tests may define their own)."""
    from wslip_drake.robot_wslip import nezha_plant

    return nezha_plant()
