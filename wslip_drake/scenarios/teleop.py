"""Driving and jumping on command (``apps/teleop.py``): the jump diagram with
live commands (:func:`~wslip_drake.diagrams.add_live_commands`), from a
person's Meshcat controls (:class:`~wslip_drake.meshcat_teleop.MeshcatTeleop`)
or a script (:class:`~wslip_drake.switching.command_script.ScriptedCommands`).

- :class:`TeleopConfig`: the robot and its jump stack (a :class:`JumpConfig`),
  the drive reference, the jump gate and the page's controls.
- :func:`make_teleop_diagram`: wiring only; :func:`simulate_teleop` runs a
  script headless; :func:`run_live` runs at real time, counting late ticks.
- :func:`edge_check_for`: the gate's terrain rule (the terrain planner's
  edge window for the jump at the current speed and apex).
- :func:`teleop_summary`: ``summary.json`` of a run.

No ``from __future__ import annotations``: pydrake's YAML loader reads the
dataclass annotations.
"""

import dataclasses
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from wslip_drake.clearance import TerrainClearance
from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import bounded
from wslip_drake.diagrams import LiveCommands
from wslip_drake.logging import LOG_PERIOD
from wslip_drake.meshcat_teleop import TeleopControlsConfig
from wslip_drake.perturbations import apply_plant_perturbations
from wslip_drake.scenarios.jump import (
    JumpDiagram,
    JumpLog,
    fallen,
    make_jump_diagram,
    plan_jump,
    read_jump_log,
    start_simulation,
)
from wslip_drake.scenarios.jump_summary import FALL_TILT_DEG, jump_records
from wslip_drake.scenarios.terrain_jump import (
    LIMIT_WORDS,
    Face,
    PredictedJump,
    edge_window,
    predict_jump,
)
from wslip_drake.switching.command_script import CommandLimits, ScriptedCommands
from wslip_drake.switching.drive_command import DriveCommandConfig
from wslip_drake.switching.jump_gate import JumpGateConfig, RefusedRequest
from wslip_drake.switching.phase_switcher import Phase
from wslip_drake.terrain import terrain_edges, terrain_height, terrain_summary
from wslip_drake.visualization import draw_planned_jumps
from wslip_drake.wslip.flight_planner import FlightPlanError
from wslip_drake.wslip.targets import InfeasibleTargetError


def _teleop_jump() -> JumpConfig:
    return JumpConfig(speed=0.0)


@dataclass
class TeleopConfig:
    """``apps/teleop.py``: drive and jump on command."""

    # The robot, its terrain, planners and controllers. Its apex and speed
    # are only the defaults of a plan; each jump uses the command's.
    jump: JumpConfig = field(default_factory=_teleop_jump)
    # How speed and yaw-rate commands become the balance reference.
    drive: DriveCommandConfig = field(default_factory=DriveCommandConfig)
    # When a requested jump goes.
    gate: JumpGateConfig = field(default_factory=JumpGateConfig)
    # The page's keyboard, gamepad and sliders.
    controls: TeleopControlsConfig = field(default_factory=TeleopControlsConfig)
    # Live: the simulation advances in steps of this much between reads of
    # the page and the clock [s].
    live_step: float = bounded(0.05, 0.01, 0.5)
    # Live: a control tick more than this behind real time is late [s].
    late_tolerance: float = bounded(0.02, 0.0, 1.0)

    def command_limits(self, duration: float = 600.0) -> CommandLimits:
        """The ranges a script's fields are checked against."""
        return CommandLimits(speed=self.drive.speed_limit, yaw_rate=self.drive.yaw_rate_limit,
                             apex=(self.gate.apex_min, self.gate.apex_max), duration=duration)


# ---------------------------------------------------------------------------
# The terrain rule of the jump gate.

#: Edges this close behind the wheel or ahead of the jump's end count [m]
#: (the wheel's radius and the legs' reach).
EDGE_REACH = 0.35
#: Largest heading away from the terrain's x axis for a jump over an edge [deg].
EDGE_HEADING_DEG = 10.0


def edge_check_for(config: JumpConfig):
    """The jump gate's ``edge_check`` for ``config``'s terrain (None: no edges).

    A jump is clear if no edge lies within its reach (from EDGE_REACH behind
    the wheel to the landing stance's end), or if it goes forward along x and
    the first edge ahead is inside the terrain planner's window
    (:func:`~.terrain_jump.edge_window`, less the take-off tolerance)."""
    edges = terrain_edges(config.station)
    if not edges:
        return None
    station, tolerance = config.station, config.terrain_jump.takeoff_tolerance

    @lru_cache(maxsize=256)
    def predicted(speed: float, apex: float, landing: float):
        c = dataclasses.replace(config, speed=speed)
        jump = predict_jump(c, apex, landing)
        return jump, c

    def check(x: float, heading: float, speed: float, apex: float) -> str | None:
        speed, apex = round(speed, 3), round(apex, 3)
        ground = terrain_height(station, x)
        try:
            flat, _ = predicted(speed, apex, 0.0)
        except (InfeasibleTargetError, FlightPlanError) as e:
            return f"the jump cannot be planned here ({e})"
        landing_travel = abs(speed) * config.stance_planner.landing_horizon
        direction = 1.0 if speed >= 0.0 else -1.0
        reach = abs(flat.stance_travel) + abs(flat.touchdown_x) + landing_travel + EDGE_REACH
        lo, hi = sorted((x - direction * EDGE_REACH, x + direction * reach))
        near = [e for e in edges if lo <= e[0] <= hi]
        if not near:
            return None
        first = near[0][0] if direction > 0 else near[-1][0]
        if speed <= 0.0 or abs(math.sin(heading)) > math.sin(math.radians(EDGE_HEADING_DEG)):
            return (f"too close to an edge at x = {first:.2f} m (jumps over an edge go "
                    f"forward, square to it)")
        x_to = x + flat.stance_travel
        beyond = [e for e in near if e[0] <= x_to + flat.touchdown_x]
        faces = [Face(offset=e[0] - first, z_low=e[1] - ground, z_high=e[2] - ground,
                      high_side=1.0 if terrain_height(station, e[0] + 1e-6)
                      > terrain_height(station, e[0] - 1e-6) else -1.0) for e in beyond or near]
        last = faces[-1].offset + first
        landing = terrain_height(station, last + 1e-6) - ground
        try:
            jump, c = predicted(speed, apex, round(landing, 4))
        except (InfeasibleTargetError, FlightPlanError) as e:
            return f"too close to an edge at x = {first:.2f} m (the jump cannot be planned: {e})"
        window = edge_window(c, jump, faces)
        if not window.ok and window.limit != "narrow":
            why = LIMIT_WORDS.get(window.limit, window.limit)
            return (f"too close to an edge at x = {first:.2f} m: a {apex:g} m jump at "
                    f"{speed:g} m/s does not clear it ({why})")
        d = first - (x + jump.stance_travel)
        if not window.lo + tolerance <= d <= window.hi - tolerance:
            near_end = jump.stance_travel + window.lo + tolerance
            far_end = jump.stance_travel + window.hi - tolerance
            where = (f"start it {near_end:.2f}-{far_end:.2f} m before the edge"
                     if far_end > near_end else "no start point is safe")
            return (f"too close to an edge at x = {first:.2f} m: {first - x:.2f} m ahead; a "
                    f"{apex:g} m jump at {speed:g} m/s clears it only if {where}")
        return None

    return check


def planned_com_arc(jump: PredictedJump, takeoff_horizon: float, yaw_rate: float,
                    start_xy, heading: float) -> np.ndarray:
    """The planned CoM flight path (n, 3) in world of the predicted ``jump``
    started with the wheels at ``start_xy`` facing ``heading``, turning at
    ``yaw_rate`` (the path turns with it): the take-off stance's travel over
    ``takeoff_horizon``, then the flight's CoM arc."""
    t_stance = takeoff_horizon
    times = np.linspace(0.0, t_stance, 21)
    s = list(jump.stance_travel * times / t_stance)
    n = len(jump.com_arc)
    times = np.concatenate([times, t_stance + np.linspace(0.0, jump.flight_time, n)])
    s = np.concatenate([s, jump.stance_travel + jump.com_arc[:, 0]])
    psi = heading + yaw_rate * times
    ds = np.diff(s, prepend=0.0)
    xy = np.asarray(start_xy, dtype=float)[:2] + np.cumsum(
        np.column_stack([ds * np.cos(psi), ds * np.sin(psi)]), axis=0)
    return np.column_stack([xy[-n:], jump.com_arc[:, 1]])


class JumpWatcher:
    """Follows a run's jumps: draws each one's planned CoM arc in Meshcat at
    its start (before the take-off), and keeps the phase and the last
    jump's result as one line for the page."""

    def __init__(self, jump: JumpDiagram, config: JumpConfig, meshcat=None):
        diagram = jump.diagram
        self._config, self._meshcat = config, meshcat
        self._phase = diagram.GetOutputPort("phase")
        self._events = diagram.GetOutputPort("event_times")
        self._jump = diagram.GetOutputPort("jump")
        self._com = diagram.GetOutputPort("com_state")
        self._state = diagram.GetOutputPort("state")
        self._drive = diagram.GetSubsystemByName("drive_reference")
        self._plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
        self._projection = diagram.GetSubsystemByName("projection")
        self._drawn, self._apex = 0, -math.inf
        self._result, self._phase_name = "no jump yet", "balance"
        self._predicted = {}  # (speed, apex) -> PredictedJump on flat ground

    def update(self, context) -> None:
        phase = Phase(int(self._phase.Eval(context)[0]))
        t_td = self._events.Eval(context)[2]
        started, _, asked = self._jump.Eval(context)
        n = int(started)
        if n > self._drawn:
            self._drawn, self._apex = n, -math.inf
            self._draw_arc(context, n, asked)
        if phase == Phase.FLIGHT:
            self._apex = max(self._apex, float(self._com.Eval(context)[2]))
        if phase == Phase.BALANCE and math.isfinite(t_td) and n:
            self._result = f"jump {n} landed, CoM apex {self._apex:.2f} m"
        elif phase != Phase.BALANCE:
            self._result = f"jump {n}: {phase.name.lower().replace('_', ' ')}"
        self._phase_name = phase.name.lower().replace("_", " ")

    def text(self, late_ticks: int) -> str:
        return f"{self._phase_name} | {self._result} | late ticks {late_ticks}"

    def _draw_arc(self, context, n: int, apex: float) -> None:
        if self._meshcat is None:
            return
        drive = self._drive
        speed, yaw_rate = drive.get_drive_state_output_port().Eval(
            drive.GetMyContextFromRoot(context))[:2]
        apex = self._config.apex if math.isnan(apex) else float(apex)
        q = self._state.Eval(context)[:self._plant.num_positions()]
        projection = self._projection
        heading = float(projection.GetOutputPort("heading").Eval(
            projection.GetMyContextFromRoot(context))[0])
        key = (round(float(speed), 3), round(apex, 3))
        try:
            if key not in self._predicted:
                self._predicted[key] = predict_jump(
                    dataclasses.replace(self._config, speed=key[0]), key[1], 0.0)
        except (InfeasibleTargetError, FlightPlanError):
            return
        arc = planned_com_arc(self._predicted[key], self._config.switcher.takeoff_horizon,
                              float(yaw_rate), q[4:6], heading)
        draw_planned_jumps(self._meshcat, [arc], first=n - 1)


# ---------------------------------------------------------------------------
# The diagram and the runs.


def make_teleop_diagram(config: TeleopConfig, source, *, meshcat=None, log: bool = True,
                        log_period: float = LOG_PERIOD) -> JumpDiagram:
    """The jump diagram of ``config.jump`` driven by ``source`` (a system with
    ``drive_command`` and ``jump_request`` outputs)."""
    plan = plan_jump(config.jump, requests=())
    commands = LiveCommands(source=source, drive=config.drive, gate=config.gate,
                            edge_check=edge_check_for(config.jump))
    return make_jump_diagram(config.jump, meshcat=meshcat, log=log, plan=plan,
                             commands=commands, log_period=log_period)


@dataclass
class TeleopRun:
    """A run on command: the jump log and the gate's refusals."""

    log: JumpLog
    refusals: tuple[RefusedRequest, ...]
    # Live runs: control ticks more than the tolerance behind real time, and the
    # largest lag [s].
    late_ticks: int = 0
    max_lag: float = 0.0
    # Whether the run ended at a fall, or at Ctrl-C (live).
    fell: bool = False
    interrupted: bool = False


def _finish(jump: JumpDiagram, context, wall: float, meshcat, **extra) -> TeleopRun:
    gate = jump.diagram.GetSubsystemByName("jump_gate")
    return TeleopRun(log=read_jump_log(jump, context, wall, meshcat=meshcat),
                     refusals=gate.refusals(gate.GetMyContextFromRoot(context)), **extra)


def simulate_teleop(config: TeleopConfig, commands, until: float, *, meshcat=None,
                    log_period: float = LOG_PERIOD) -> TeleopRun:
    """Play ``commands`` (:class:`TeleopCommand` s) headless, as fast as the
    machine goes, to ``until`` [s] or a fall."""
    jump = make_teleop_diagram(config, ScriptedCommands(commands), meshcat=meshcat,
                               log_period=log_period)
    simulator = start_simulation(jump, config.jump, meshcat=meshcat)
    context = simulator.get_mutable_context()
    watcher = JumpWatcher(jump, config.jump, meshcat)
    wall, t, fell = time.perf_counter(), 0.0, False
    while t < until - 1e-9 and not fell:
        t = min(t + 0.05, until)
        simulator.AdvanceTo(t)
        watcher.update(context)
        fell = fallen(jump.diagram, context)
    return _finish(jump, context, time.perf_counter() - wall, meshcat, fell=fell)


class RealTimeMonitor:
    """Counts control ticks that ran more than ``tolerance`` behind real time."""

    def __init__(self, tick: float, tolerance: float):
        self.tick, self.tolerance = tick, tolerance
        self.late_ticks, self.max_lag = 0, 0.0
        self._start_wall = self._start_sim = None

    def restart(self, t_sim: float) -> None:
        """Real time counts from now, at simulated time ``t_sim`` (a reset)."""
        self._start_wall, self._start_sim = time.perf_counter(), t_sim

    def record(self, t_from: float, t_to: float) -> float:
        """After advancing from ``t_from`` to ``t_to``: the lag behind real time
        [s]; the ticks of that step count late if it exceeds the tolerance."""
        lag = (time.perf_counter() - self._start_wall) - (t_to - self._start_sim)
        self.max_lag = max(self.max_lag, lag)
        if lag > self.tolerance:
            self.late_ticks += max(1, round((t_to - t_from) / self.tick))
        return lag


def run_live(config: TeleopConfig, jump: JumpDiagram, controls=None, *, meshcat,
             until: float = math.inf, on_refusal=print, on_status=None,
             realtime_rate: float = 1.0) -> TeleopRun:
    """Run ``jump`` at ``realtime_rate`` (real time) until ``until`` [s] or
    Ctrl-C. Each refusal is passed to ``on_refusal`` (one line) as it
    happens; ``on_status(text)`` gets the phase, the last jump's result and
    the late ticks every ``live_step``. With ``controls`` (the MeshcatTeleop
    the diagram was built with), its reset button resets the robot to
    standing at the start (the whole state, with time running on).
    """
    diagram = jump.diagram
    simulator = start_simulation(jump, config.jump, meshcat=meshcat,
                                 realtime_rate=realtime_rate)
    context = simulator.get_mutable_context()
    monitor = RealTimeMonitor(jump.plan.switcher_config.period, config.late_tolerance)
    watcher = JumpWatcher(jump, config.jump, meshcat)
    gate = diagram.GetSubsystemByName("jump_gate")
    simulator.Initialize()
    monitor.restart(context.get_time())
    wall, shown, resets, t = time.perf_counter(), 0, 0, context.get_time()
    interrupted = False
    try:
        while t < until - 1e-9:
            t_next = min(t + config.live_step, until)
            simulator.AdvanceTo(t_next)
            monitor.record(t, t_next)
            t = t_next
            refusals = gate.refusals(gate.GetMyContextFromRoot(context))
            for r in refusals[shown:]:
                on_refusal(f"t = {r.time:.2f} s: jump refused: {r.reason}")
            shown = len(refusals)
            watcher.update(context)
            if on_status is not None:
                on_status(watcher.text(monitor.late_ticks))
            if controls is not None and controls.reset_clicks() > resets:
                t = reset_to_start(simulator, diagram, config, controls)
                monitor.restart(t)
                shown, resets = 0, 0
                watcher = JumpWatcher(jump, config.jump, meshcat)
    except KeyboardInterrupt:
        interrupted = True
    return _finish(jump, context, time.perf_counter() - wall, meshcat,
                   late_ticks=monitor.late_ticks, max_lag=monitor.max_lag,
                   fell=fallen(diagram, context), interrupted=interrupted)


def reset_to_start(simulator, diagram, config: TeleopConfig, controls) -> float:
    """Every state back to its default (standing at the start, commands zero,
    no jumps), time running on; the page's controls recreated. Returns the time."""
    context = simulator.get_mutable_context()
    t = context.get_time()
    diagram.SetDefaultContext(context)
    context.SetTime(t)
    apply_plant_perturbations(diagram, context, config.jump.perturbations)
    controls.add_controls()
    controls.meshcat.Delete("/plan")
    simulator.Initialize()
    return t


# ---------------------------------------------------------------------------
# The summary.


def teleop_summary(run: TeleopRun, config: TeleopConfig) -> dict:
    """``summary.json`` of a run on command: ``success`` (no fall and every
    executed jump landed and balanced), ``terrain``, ``jumps`` (one entry per
    executed jump, as for the terrain apps), ``refused`` (time and reason of
    each refused request), and the run's figures."""
    log, jc = run.log, config.jump
    tilt_deg = np.degrees(log.twip[0])
    other_contacts = bool(np.any(log.contacts[1] > 0))
    fell = run.fell or bool(np.max(np.abs(tilt_deg)) > FALL_TILT_DEG) or other_contacts \
        or log.protective_stop is not None
    jumps = jump_records(log, jc, TerrainClearance(jc.station))
    refused = [dict(time_s=r.time, reason=r.reason) for r in run.refusals]
    if log.requests[1]:
        refused.append(dict(time_s=math.nan, reason=f"{log.requests[1]} refused by the "
                                                   "phase switcher"))
    # Speed tracking while balancing: the sensed speed against the reference
    # (the commands' ramps, the reference log's xdot*).
    balancing = log.phase == int(Phase.BALANCE)
    speed_error = (float(np.sqrt(np.mean((log.twip[2, balancing]
                                          - log.reference[2, balancing]) ** 2)))
                   if np.any(balancing) else math.nan)
    return dict(
        success=bool(not fell and all(j["success"] for j in jumps)),
        fell=bool(fell),
        terrain=terrain_summary(jc.station),
        jumps=jumps,
        refused=refused,
        duration_s=float(log.sim_time),
        wall_time_s=float(log.wall_time),
        wall_per_sim_second=float(log.wall_time / max(log.sim_time, 1e-9)),
        late_ticks=int(run.late_ticks),
        max_lag_s=float(run.max_lag),
        speed_rms_error_in_balance_m_s=speed_error,
        faults=int(log.faults),
    )
