"""Meshcat helpers: live viewing, a default camera, offline HTML recordings,
and rendering of the diagram graph.

Nothing here prints; the apps decide what to tell the user.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, Rgba, Sphere, StartMeshcat
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram

from wslip_drake.cli import UsageError


def start_meshcat():
    """Drake's ``StartMeshcat`` without its "listening at" log line: the apps
    record every run, and print the URL themselves when it is watched live."""
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        return StartMeshcat()
    finally:
        logger.setLevel(level)


def add_live_view_arguments(parser) -> None:
    """``--meshcat`` and ``--no-wait``: watching a run live (:func:`open_live_view`)."""
    parser.add_argument("--meshcat", action="store_true",
                        help="also show the run live in Meshcat at real time: prints its URL, "
                             "waits for a browser to connect, and after the run serves the "
                             "scene and its recording until Ctrl-C")
    parser.add_argument("--no-wait", action="store_true",
                        help="with --meshcat: start at once, and exit when the run ends")


def check_live_view_arguments(args) -> None:
    """Raise UsageError for ``--no-wait`` without ``--meshcat``."""
    if args.no_wait and not args.meshcat:
        raise UsageError("--no-wait: only with --meshcat")


def open_live_view(meshcat: Meshcat, args, *, poll_s: float = 0.1) -> None:
    """Before a live run: print the URL and, unless ``--no-wait``, wait until a
    browser is connected (a run the person can catch from its start)."""
    if not args.meshcat:
        return
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if args.no_wait:
        return
    print("waiting for a browser to connect (--no-wait to start at once)", flush=True)
    while meshcat.GetNumActiveConnections() == 0:
        time.sleep(poll_s)


def close_live_view(meshcat: Meshcat, args) -> None:
    """After a live run (outputs written): unless ``--no-wait``, keep serving
    the scene and its recording (replay with the page's animation controls)
    until Ctrl-C."""
    if not args.meshcat or args.no_wait:
        return
    print(f"serving the scene and its recording at {meshcat.web_url()}; Ctrl-C to quit",
          flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print(flush=True)


def set_default_camera(meshcat: Meshcat, target=(0.5, 0.0, 0.5), *, distance: float = 2.6) -> None:
    """Look at ``target`` from the robot's front-left, slightly above the torso.

    The robot moves along +x, so the camera sits to its left side (+y) and a
    little ahead, where both legs and the jump's arc are visible.
    """
    target = np.asarray(target, dtype=float)
    direction = np.array([0.35, 1.0, 0.35])
    direction /= np.linalg.norm(direction)
    meshcat.SetCameraPose(target + distance * direction, target)
    # The terrain is drawn; Meshcat's own grid and axes would only clutter it.
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)


def draw_planned_jumps(meshcat: Meshcat, arcs, y: float = 0.0, *, first: int = 0) -> None:
    """Draw each planned CoM arc ((n, 2) world x-z points in the sagittal
    plane at ``y``, or (n, 3) world points) as a line, with its take-off
    (green) and touchdown (red) ends as small spheres, under
    ``/plan/jump_<first + k>``."""
    for k, arc in enumerate(arcs, start=first):
        arc = np.asarray(arc, dtype=float)
        if arc.shape[1] == 2:
            arc = np.column_stack([arc[:, 0], np.full(len(arc), y), arc[:, 1]])
        meshcat.SetLine(f"/plan/jump_{k}/com_arc", arc.T, 2.0, Rgba(0.1, 0.3, 0.9, 1.0))
        for name, point, color in (("takeoff", arc[0], Rgba(0.1, 0.7, 0.2, 1.0)),
                                   ("touchdown", arc[-1], Rgba(0.85, 0.15, 0.1, 1.0))):
            path = f"/plan/jump_{k}/{name}"
            meshcat.SetObject(path, Sphere(0.025), color)
            meshcat.SetTransform(path, RigidTransform(point))


def publish_recording(visualizer: MeshcatVisualizer) -> None:
    """Stop ``visualizer``'s recording and publish it as Meshcat's animation."""
    visualizer.StopRecording()
    visualizer.PublishRecording()


def save_recording(meshcat: Meshcat, path: str | Path) -> Path:
    """Save Meshcat (scene and published animation) as one HTML file.

    ``meshcat.StaticHtml()`` inlines the viewer's JavaScript and the scene,
    so the file plays offline. The write is atomic (temporary file, then
    rename), so an interrupted run leaves no half-written file.
    """
    return write_atomic(path, meshcat.StaticHtml())


def write_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; use the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def diagram_to_dot(diagram: Diagram, *, max_depth: int = 1) -> str:
    """The diagram's Graphviz source (systems and their port connections)."""
    return diagram.GetGraphvizString(max_depth=max_depth)


def write_diagram_graph(diagram: Diagram, out_dir: str | Path, name: str) -> tuple[Path, Path]:
    """Write ``<name>.dot`` and ``<name>.svg`` (Graphviz ``dot``) into ``out_dir``."""
    dot_exe = shutil.which("dot")
    if dot_exe is None:
        raise RuntimeError("graphviz 'dot' not found on PATH (Debian package: graphviz)")
    out_dir = Path(out_dir)
    dot_text = diagram_to_dot(diagram)
    dot_path = write_atomic(out_dir / f"{name}.dot", dot_text)
    svg = subprocess.run(
        [dot_exe, "-Tsvg"], input=dot_text, capture_output=True, text=True, check=True
    ).stdout
    svg_path = write_atomic(out_dir / f"{name}.svg", svg)
    return dot_path, svg_path


CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--virtual-time-budget=6000",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def screenshot_html(
    html: str | Path, png: str | Path, *, size=(800, 600), timeout_s: float = 60.0, tries: int = 3
) -> Path:
    """Render a local HTML file in headless Chromium and save a PNG screenshot.

    Used by the tests to check that a saved recording draws the robot.
    Up to ``tries`` attempts: a cold Chromium start on a loaded machine can
    time out (seen once in a full test run: two 90 s timeouts in a row).
    """
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise RuntimeError("chromium not found on PATH (Debian package: chromium)")
    html, png = Path(html).resolve(), Path(png).resolve()
    last_error = None
    for _ in range(tries):
        with tempfile.TemporaryDirectory() as profile:
            cmd = [
                exe,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}",
                f"--screenshot={png}",
                html.as_uri(),
            ]
            # Its own process group: on a timeout the whole group is killed
            # (Chromium's renderer and GPU processes too, which would
            # otherwise spin on and slow what runs next).
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    start_new_session=True)
            try:
                proc.communicate(timeout=timeout_s)
                if proc.returncode != 0:
                    last_error = RuntimeError(f"chromium exited with status {proc.returncode}")
                elif png.is_file() and png.stat().st_size > 0:
                    return png
                else:
                    last_error = RuntimeError("chromium wrote no screenshot")
            except subprocess.TimeoutExpired as e:
                last_error = e
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
    raise RuntimeError(f"chromium could not render {html}: {last_error}")


def find_meshcat_visualizer(diagram: Diagram) -> MeshcatVisualizer | None:
    """The first MeshcatVisualizer inside ``diagram`` (searching sub-diagrams)."""
    for system in diagram.GetSystems():
        if isinstance(system, MeshcatVisualizer):
            return system
        if isinstance(system, Diagram):
            found = find_meshcat_visualizer(system)
            if found is not None:
                return found
    return None
