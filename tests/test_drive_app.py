"""apps/drive.py: a short run writes its recording and plot; bad input writes nothing."""

import pytest
from conftest import assert_usage_error
from matplotlib.image import imread

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow


def test_short_drive_with_a_push_writes_recording_and_plot(app_runner, tmp_path):
    out = tmp_path / "run"
    result = app_runner("drive", "--duration", "1.0", "--push-newtons", "20",
                        "--push-time", "0.5", "--out", out)
    assert result.returncode == 0, result.stderr
    html, png = out / "drive.html", out / "drive.png"
    assert sorted(p.name for p in out.iterdir()) == ["drive.html", "drive.png"]
    text = html.read_text()
    # Self-contained Meshcat recording: the viewer's code is inline, nothing is fetched.
    assert "<script" in text and 'src="http' not in text
    assert "animation" in text.lower()
    image = imread(png)
    assert image.shape[0] > 1000 and image.shape[1] > 600  # the 8-panel figure
    assert f"wrote {html}" in result.stdout
    assert "real-time factor" in result.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--duration", "0"], "--duration: 0 is outside the allowed range (0, 60]"),
        (["--speed", "2"], "--speed: 2 is outside the allowed range [-1.5, 1.5]"),
        (["--yaw-rate", "nan"], "--yaw-rate: must be a finite number"),
        (["--squat-amplitude", "0.5"],
         "--squat-amplitude: 0.5 is outside the allowed range [0, 0.12]"),
        (["--squat-frequency", "0"], "--squat-frequency: 0 is outside the allowed range (0, 2]"),
        (["--push-newtons", "1000"],
         "--push-newtons: 1000 is outside the allowed range [-100, 100]"),
        (["--push-duration", "0"], "--push-duration: 0 is outside the allowed range (0, 2]"),
        (["--push-newtons", "20", "--push-time", "9.9"],
         "--push-time: 9.9 is outside the allowed range [0, 9.8]"),
        (["--duration", "3", "--push-newtons", "20"],
         "--push-time: 8 is outside the allowed range [0, 2.8]"),
        (["--config-text", "{duration: 3.0, push_newtons: 20.0}"],
         "push_time: the push would end at 8.2 s, after the run's duration (3 s)"),
        (["--config-text", "speed: 9.0"], "speed: 9 is outside the allowed range [-1.5, 1.5]"),
        (["--config-text", "controllers: {tvlqr: {q: [1.0, 1.0]}}"],
         "controllers.tvlqr.q: expected 4 weights"),
        (["--config-text", "sped: 1.0"], "sped: unknown field"),
        (["--speed", "fast"], "invalid float value"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(app_runner, tmp_path, args, needle):
    out = tmp_path / "never"
    result = app_runner("drive", *args, "--out", out)
    assert_usage_error(result, needle, out)
