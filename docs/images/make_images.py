#!/usr/bin/env python3
"""Make the README pictures from the default jump.

    python docs/images/make_images.py              # runs apps/jump.py, then makes the images
    python docs/images/make_images.py --run DIR    # uses an existing apps/jump.py output folder

Writes into docs/images/ (or --out):
  flight.png         a still of the Meshcat recording (jump.html) at mid-flight,
                     rendered by headless Chromium
  trajectories.png   a copy of the run's trajectories figure

The still is taken from a copy of jump.html (in a temporary folder) with a
small script added at its end: it waits for the recording's animation to load,
pauses it, seeks it to t = (take-off + touchdown) / 2 with Meshcat's
``viewer.animator.seek``, places the camera near the robot, lets the spot light
cast the robot's shadow onto the ground, and hides the control panels.
Chromium's ``--screenshot`` then saves the page. Needs Chromium (``chromium``
on PATH or --chromium) with WebGL through SwiftShader; no network access.
"""

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
WIDTH, HEIGHT = 900, 600

# Camera: front-left of the robot (the robot moves along +x), a little above,
# looking at the middle of the robot's height so the ground below shows too.
CAMERA_AZIMUTH_DEG = 20.0    # from +y towards +x
CAMERA_ELEVATION_DEG = 10.0
CAMERA_DISTANCE_M = 1.7

POSE_SCRIPT = """<style>body { visibility: hidden; }</style>
<script>
(function () {
  var T = %(time)s, CAMERA = %(camera)s, TARGET = %(target)s;
  function pose() {
    if (typeof viewer === "undefined" || viewer.animator.actions.length == 0) {
      setTimeout(pose, 20);  // the scene and animation arrive asynchronously
      return;
    }
    viewer.animator.pause();
    viewer.animator.seek(T);
    viewer.set_property(["Cameras", "default", "rotated", "<object>"], "position", CAMERA);
    viewer.set_camera_target(TARGET);
    // The spot light, above the robot, casts the robot's shadow onto the ground.
    viewer.set_property(["Lights", "SpotLight"], "visible", true);
    var light = viewer.scene_tree.find(["Lights", "SpotLight", "<object>"]).object;
    light.position.set(TARGET[0] + 0.3, 0.4, 3.0);
    light.target.position.set(TARGET[0], 0, 0);
    light.target.updateMatrixWorld();
    light.castShadow = true;
    viewer.gui.domElement.style.display = "none";
    document.getElementById("stats-plot").style.display = "none";
    document.getElementById("status-message").style.display = "none";
    viewer.set_dirty();
    document.body.style.visibility = "visible";
  }
  pose();
})();
</script>
"""


def three(p):
    """A point in Drake's world frame (z up) in the viewer's camera frame (y up)."""
    return [float(p[0]), float(p[2]), -float(p[1])]


def run_jump(out: Path) -> None:
    cmd = [sys.executable, str(REPO / "apps" / "jump.py"), "--out", str(out)]
    print("running:", " ".join(cmd), flush=True)
    result = subprocess.run(cmd, cwd=REPO)
    if result.returncode != 0:
        sys.exit(f"apps/jump.py exited with status {result.returncode}")


def flight_pose(run: Path):
    """Mid-flight time and the camera position and target (Drake frame) there."""
    summary = json.loads((run / "summary.json").read_text())
    takeoff, touchdown = summary.get("takeoff_time_s"), summary.get("touchdown_time_s")
    if takeoff is None or touchdown is None:
        sys.exit(f"{run}/summary.json has no take-off or touchdown time (no flight)")
    time = 0.5 * (takeoff + touchdown)
    log = np.load(run / "log.npz")
    names = list(log["position_names"])
    t = log["t"]
    x = np.interp(time, t, log["q"][names.index("torso_x")])
    z = np.interp(time, t, log["q"][names.index("torso_z")])
    target = np.array([x, 0.0, 0.5 * z])
    az, el = math.radians(CAMERA_AZIMUTH_DEG), math.radians(CAMERA_ELEVATION_DEG)
    camera = target + CAMERA_DISTANCE_M * np.array(
        [math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
    return time, camera, target


def render_flight(run: Path, png: Path, chromium: str) -> float:
    time, camera, target = flight_pose(run)
    html = (run / "jump.html").read_text()
    end = html.rindex("</body>")
    script = POSE_SCRIPT % dict(time=json.dumps(time), camera=json.dumps(three(camera)),
                                target=json.dumps(three(target)))
    with tempfile.TemporaryDirectory(prefix="make_images.") as tmp:
        tmp = Path(tmp)
        page = tmp / "flight.html"
        page.write_text(html[:end] + script + html[end:])
        shot = tmp / "flight.png"
        profile = tmp / "profile"
        profile.mkdir()
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
               "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
               f"--window-size={WIDTH},{HEIGHT}", "--force-device-scale-factor=1",
               "--hide-scrollbars", "--virtual-time-budget=5000",
               f"--screenshot={shot}", page.as_uri()]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
        if result.returncode != 0 or not shot.exists():
            sys.exit(f"chromium failed (status {result.returncode}):\n{result.stderr[-2000:]}")
        check_picture(shot)
        shutil.copyfile(shot, png)
    return time


def check_picture(path: Path) -> None:
    """Exit if the screenshot is empty (the page never posed the scene)."""
    import matplotlib.image

    image = matplotlib.image.imread(path)
    if image.shape[:2] != (HEIGHT, WIDTH):
        sys.exit(f"screenshot is {image.shape[1]}x{image.shape[0]}, expected {WIDTH}x{HEIGHT}")
    if float(image[..., :3].std()) < 0.02:
        sys.exit("screenshot is blank: the recording's animation did not load in Chromium")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None,
                        help="an apps/jump.py output folder to use (default: run the default jump)")
    parser.add_argument("--out", type=Path, default=HERE,
                        help="folder for flight.png and trajectories.png (default: docs/images)")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium",
                        help="Chromium executable (default: chromium on PATH)")
    args = parser.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="make_images_run.") as tmp:
        run = args.run
        if run is None:
            run = Path(tmp) / "jump"
            run_jump(run)
        for name in ("jump.html", "summary.json", "log.npz", "trajectories.png"):
            if not (run / name).is_file():
                sys.exit(f"{run} has no {name}: not an apps/jump.py output folder")
        time = render_flight(run, args.out / "flight.png", args.chromium)
        shutil.copyfile(run / "trajectories.png", args.out / "trajectories.png")
    for name in ("flight.png", "trajectories.png"):
        path = args.out / name
        print(f"wrote {path} ({path.stat().st_size // 1024} KB)")
    print(f"flight.png shows t = {time:.3f} s (mid-flight)")


if __name__ == "__main__":
    main()
