"""The model resolves as package://wslip_drake/nezha.urdf from a checkout and a wheel."""

import os
import subprocess
import sys
import zipfile

import pytest
from conftest import REPO

from wslip_drake.station import NEZHA_URL, models_dir

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow


def test_checkout_resolves_package_url():
    from pydrake.multibody.parsing import PackageMap

    package_map = PackageMap()
    package_map.Add("wslip_drake", models_dir())
    path = package_map.ResolveUrl(NEZHA_URL)
    assert os.path.samefile(path, REPO / "models" / "nezha.urdf")


def test_installed_wheel_carries_and_resolves_the_model(tmp_path):
    wheel_dir, site = tmp_path / "wheel", tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
         "-w", str(wheel_dir), str(REPO)],
        check=True, capture_output=True, timeout=300,
    )
    (wheel,) = wheel_dir.glob("wslip_drake-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "wslip_drake/models/nezha.urdf" in names
    assert "wslip_drake/models/package.xml" in names
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site),
         str(wheel)],
        check=True, capture_output=True, timeout=300,
    )
    probe = (
        "from pydrake.multibody.plant import MultibodyPlant\n"
        "from wslip_drake.station import add_nezha, models_dir\n"
        "plant = MultibodyPlant(0.001)\n"
        "add_nezha(plant)\n"
        "plant.Finalize()\n"
        "print(models_dir())\n"
        "print(plant.num_actuators())\n"
    )
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         env=env, cwd=tmp_path, check=True, timeout=120).stdout.split()
    assert out[0].startswith(str(site)), out
    assert out[1] == "6"
