"""apps/view_robot.py: a short run writes a recording that Chromium draws."""

import numpy as np
import pytest
from conftest import assert_usage_error
from matplotlib.image import imread

from wslip_drake.visualization import screenshot_html

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow


def _robot_pixels(png):
    """Count pixels of the torso's blue and the shanks' orange in a screenshot."""
    img = imread(png)[..., :3]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > 0.5) & (b > r + 0.25) & (b > g + 0.1)
    orange = (r > 0.7) & (g > 0.4) & (g < 0.8) & (b < 0.3)
    return int(blue.sum()), int(orange.sum())


def test_view_robot_writes_html_that_renders_the_robot(app_runner, tmp_path):
    out = tmp_path / "run"
    result = app_runner("view_robot", "--duration", "1.0", "--out", out)
    assert result.returncode == 0, result.stderr
    html = out / "view_robot.html"
    assert html.is_file() and (out / "demo.png").is_file()
    text = html.read_text()
    # Self-contained: the viewer's code is inline, nothing is fetched.
    assert "<script" in text and 'src="http' not in text
    png = screenshot_html(html, tmp_path / "shot.png")
    blue, orange = _robot_pixels(png)
    assert blue > 300, f"torso not visible ({blue} blue pixels)"
    assert orange > 100, f"shanks not visible ({orange} orange pixels)"


def test_blank_scene_has_no_robot_pixels(tmp_path):
    """The pixel test can fail: an empty Meshcat scene has no robot colours."""
    from pydrake.geometry import StartMeshcat

    from wslip_drake.visualization import save_recording, set_default_camera

    meshcat = StartMeshcat()
    set_default_camera(meshcat, target=(1.0, 0.2, 0.45))  # as the app does
    html = save_recording(meshcat, tmp_path / "empty.html")
    blue, orange = _robot_pixels(screenshot_html(html, tmp_path / "empty.png"))
    assert blue < 50 and orange < 50


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--duration", "-1"], "--duration: -1 is outside the allowed range (0, 120]"),
        (["--duration", "nan"], "--duration: must be a finite number"),
        (["--config-text", "station: {terrain: {kind: slop}}"], "station.terrain.kind"),
        (["--config-text", "station: {time_stp: 0.001}"], "station.time_stp: unknown field"),
        (["--config-text", "speed: 9.0"], "speed: 9 is outside the allowed range [-1.5, 1.5]"),
        (["--config", "/nonexistent.yaml"], "--config: file not found"),
        (["--terrain", "moon"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(app_runner, tmp_path, args, needle):
    out = tmp_path / "never"
    result = app_runner("view_robot", *args, "--out", out)
    assert_usage_error(result, needle, out)


def test_demo_log_rolls_and_turns():
    """The demo drives forward and turns (commands reach the robot)."""
    from wslip_drake.config import ViewRobotConfig
    from wslip_drake.scenarios.view_robot import simulate_view_robot

    log = simulate_view_robot(ViewRobotConfig(duration=4.0, speed=0.5, yaw_rate=0.5))
    assert np.max(np.abs(np.degrees(log.twip[0]))) < 10.0
    rolling = (log.t > 1.5) & (log.t < 2.0)
    assert np.mean(log.twip[2, rolling]) > 0.3
    turning = (log.t > 2.8) & (log.t < 3.0)
    assert np.mean(log.twip[3, turning]) > 0.3
