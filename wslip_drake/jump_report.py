"""What a jump app writes: ``jump.html``, ``trajectories.png``, ``log.npz``
and ``summary.json`` (:func:`write_jump_outputs`), and the plot itself."""

import json
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.station import ACTUATOR_NAMES  # noqa: E402
from wslip_drake.switching import Phase  # noqa: E402
from wslip_drake.terrain import terrain_height  # noqa: E402
from wslip_drake.visualization import save_recording, write_atomic  # noqa: E402

PHASE_COLORS = {Phase.TAKEOFF_STANCE: "#fde0c5", Phase.FLIGHT: "#c6dbef",
                Phase.LANDING_STANCE: "#d9f0d3"}


def _shade_phases(ax, t, phase) -> None:
    """Bands of the jump's phases (PHASE_COLORS) behind ``ax``."""
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or phase[k] != phase[start]:
            color = PHASE_COLORS.get(Phase(int(phase[start])))
            if color:
                ax.axvspan(t[start], t[min(k, len(t) - 1)], color=color, lw=0)
            start = k


def plot_jump(log, summary, config, path, *, title: str | None = None) -> None:
    """trajectories.png: the sagittal paths over the ground, tilt, leg length
    against the plan, torques against their limits, phase bands; for a run on
    live commands also the speed and yaw rate against the commands."""
    t = log.t
    live = log.drive_log is not None
    fig, axes = plt.subplots(6 if live else 5, 1, figsize=(9, 15.5 if live else 13),
                             sharex=False)
    ax = axes[0]
    names = log.position_names
    base = [names.index(f"torso_{k}") for k in ("x", "y", "z")]
    ax.plot(log.q[base[0]], log.q[base[2]], label="floating base (torso origin)")
    ground = np.array([terrain_height(config.station, x) for x in log.wslip[0]])
    ax.plot(log.wslip[0], log.wslip[1] + ground, label="wheel centre (axle midpoint)")
    ax.plot(log.com[0], log.com[2], "--", label="whole-body CoM")
    x_lo, x_hi = float(np.min(log.wslip[0])) - 0.3, float(np.max(log.wslip[0])) + 0.3
    xs = np.linspace(x_lo, x_hi, 400)
    ax.plot(xs, [terrain_height(config.station, x) for x in xs], "k-", lw=1.2, label="ground")
    if not live:
        ax.axhline(config.apex, color="k", lw=0.8, ls=":",
                   label=f"desired apex {config.apex:g} m (above the first take-off ground)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("paths in the sagittal plane")
    for ax in axes[1:]:
        _shade_phases(ax, t, log.phase)
        ax.grid(alpha=0.3)
    axes[1].plot(t, np.degrees(log.twip[0]), label="tilt theta")
    axes[1].plot(t, np.degrees(log.reference[1]), "--", label="reference")
    axes[1].set_ylabel("tilt [deg]")
    axes[2].plot(t, log.wslip[2], label="leg length L")
    axes[2].plot(t, log.reference[0], "--", label="plan L*")
    axes[2].set_ylabel("L [m]")
    for k, name in enumerate(ACTUATOR_NAMES):
        ax = axes[3] if "wheel" in name else axes[4]
        ax.plot(t, log.u[k], lw=0.9, label=name)
    for ax, limit in ((axes[3], 10.0), (axes[4], 60.0)):
        ax.axhline(limit, color="k", lw=0.8, ls=":")
        ax.axhline(-limit, color="k", lw=0.8, ls=":")
    axes[3].set_ylabel("wheel torque [N m]")
    axes[4].set_ylabel("hip/knee torque [N m]")
    axes[4].set_xlabel("time [s] (bands: take-off stance, flight, landing stance)")
    if live:
        ax = axes[5]
        ax.plot(t, log.twip[2], label="forward speed [m/s]")
        ax.plot(t, log.drive_log[0], "--", label="speed command")
        ax.plot(t, log.twip[3], label="yaw rate [rad/s]")
        ax.plot(t, log.drive_log[1], "--", label="yaw-rate command")
        ax.set_ylabel("speed, yaw rate")
        ax.set_xlabel("time [s]")
    for ax in axes[1:]:
        ax.legend(loc="upper left", fontsize=8, ncol=3)
    verdict = "success" if summary["success"] else "FAILED"
    fig.suptitle(title or f"jump: apex {summary['achieved_com_apex_m']:.3f} m (desired "
                 f"{config.apex:g} m) at {config.speed:g} m/s, {verdict}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_estimation(log, path) -> None:
    """estimation.png: the estimator's tilt, tilt rate, forward speed and CoM
    height against the truth, with phase bands."""
    t = log.t
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    rows = ((np.degrees(log.twip[0]), np.degrees(log.estimated_twip[0]), "tilt [deg]"),
            (np.degrees(log.twip[1]), np.degrees(log.estimated_twip[1]), "tilt rate [deg/s]"),
            (log.twip[2], log.estimated_twip[2], "forward speed [m/s]"),
            (log.com[2], log.estimated_com[2], "CoM height [m]"))
    for ax, (truth, estimate, label) in zip(axes, rows, strict=True):
        _shade_phases(ax, t, log.phase)
        ax.plot(t, truth, label="truth")
        ax.plot(t, estimate, "--", label="estimate")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time [s] (bands: take-off stance, flight, landing stance)")
    fig.suptitle("the state estimator against the truth")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_jump_outputs(out, meshcat, log, summary: dict, config, *,
                       title: str | None = None) -> None:
    """Write the four outputs into ``out`` (each replaced whole), and
    ``estimation.png`` when the estimator ran; ``title``: the plot's
    (default: the jump's apex and verdict). Without ``meshcat``, jump.html
    is left to whoever holds the scene (the simulator's process)."""
    if meshcat is not None:
        save_recording(meshcat, out / "jump.html")
    plot_jump(log, summary, config, out / "trajectories.png", title=title)
    estimated = {} if log.estimated_twip is None else dict(
        estimated_state=log.estimated_state, estimated_wslip=log.estimated_wslip,
        estimated_twip=log.estimated_twip, estimated_com=log.estimated_com)
    if estimated:
        plot_estimation(log, out / "estimation.png")
    tmp = out / ".log.tmp.npz"
    np.savez_compressed(
        tmp, t=log.t, q=log.q, v=log.v, u=log.u, phase=log.phase,
        position_names=np.array(log.position_names), velocity_names=np.array(log.velocity_names),
        actuator_names=np.array(ACTUATOR_NAMES), wslip=log.wslip, twip=log.twip, com=log.com,
        wheel_heights=log.wheel_heights, reference=log.reference, event_times=log.event_times,
        **({} if log.drive_log is None else dict(drive_command=log.drive_log)), **estimated)
    tmp.replace(out / "log.npz")
    write_atomic(out / "summary.json", json.dumps(json_ready(summary), indent=2))


def json_ready(value):
    """``value`` with NumPy scalars as Python numbers and NaN as null (valid JSON)."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
