"""Shared test helpers."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.framework import LeafSystem

from wslip_drake.station import ACTUATOR_NAMES, STANDING_JOINT_ANGLES

REPO = Path(__file__).resolve().parents[1]


def run_app(app: str, *args, timeout=600):
    """Run ``apps/<app>.py`` with this interpreter; returns CompletedProcess."""
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, str(REPO / "apps" / f"{app}.py"), *map(str, args)],
        capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env,
    )


def assert_usage_error(result, needle, out):
    """Bad input: exit status 2, one line naming it, no traceback, nothing written."""
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert needle in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


@pytest.fixture
def app_runner():
    return run_app


@pytest.fixture(scope="module")
def plant():
    """Nezha alone in a continuous-time plant (tests may define their own)."""
    from wslip_drake.robot_wslip import nezha_plant

    return nezha_plant()


class LegPdAndWheels(LeafSystem):
    """Hip/knee PD at the standing angles (kp 600, kd 10) plus given wheel
    torques, in the station's actuator order: holds the legs in wheel tests."""

    def __init__(self, plant, kp=600.0, kd=10.0):
        super().__init__()
        self._nq, self._kp, self._kd = plant.num_positions(), kp, kd
        self._rows = [(i, name, plant.GetJointByName(name))
                      for i, name in enumerate(ACTUATOR_NAMES)]
        self._state = self.DeclareVectorInputPort("plant_state",
                                                  self._nq + plant.num_velocities())
        self._wheels = self.DeclareVectorInputPort("wheel_torque", 2)
        self.DeclareVectorOutputPort("actuation", 6, self._calc)

    def _calc(self, context, output):
        x = self._state.Eval(context)
        w = self._wheels.Eval(context)
        u = np.zeros(6)
        for i, name, joint in self._rows:
            if name.endswith("wheel"):
                u[i] = w[0] if name.startswith("left") else w[1]
            else:
                q, v = x[joint.position_start()], x[self._nq + joint.velocity_start()]
                u[i] = self._kp * (STANDING_JOINT_ANGLES[name] - q) - self._kd * v
        output.SetFromVector(u)
