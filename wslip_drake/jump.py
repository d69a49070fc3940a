"""Running a jump and judging it: :func:`simulate_jump` returns a :class:`JumpLog`,
:func:`summarize_jump` turns it into the numbers ``apps/jump.py`` writes.

Success (issue: the full jump) means: both wheels leave the ground with at
least ``CLEARANCE`` for at least ``MIN_AIRTIME``; only the wheels ever touch
the ground; and ``BALANCE_CHECK_DELAY`` after touchdown the robot is balanced
(|tilt| < 5 deg, |v - v_cmd| < 0.1 m/s). These are judged from the
simulator's ground truth (contact results, wheel heights), which the
controllers never see.
"""

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, LeafSystem

from wslip_drake.config import JumpConfig
from wslip_drake.control.references import TrackingReference, constant_reference
from wslip_drake.perturbations import apply_plant_perturbations
from wslip_drake.phase_switcher import FAULT_ORDER, Fault, Phase
from wslip_drake.robot_wslip import robot_wslip_params
from wslip_drake.safety import EstimateFault
from wslip_drake.station import WHEEL_BODIES, WHEEL_RADIUS, nezha_instance, terrain_height
from wslip_drake.wslip.plans import StancePlan
from wslip_drake.wslip.targets import takeoff_state

#: Wheel clearance the success rule asks for [m] and for how long [s].
CLEARANCE, MIN_AIRTIME = 0.02, 0.05
#: When, after touchdown, balance is judged [s], and its tolerances.
BALANCE_CHECK_DELAY, MAX_TILT_DEG, MAX_SPEED_ERROR = 2.0, 5.0, 0.1
#: A tilt beyond this is a fall; the simulation stops there [deg].
FALL_TILT_DEG = 60.0


class ReferenceSampler(LeafSystem):
    """The reference at the context time as a vector, for logging:
    (L*, theta*, xdot*, tau_w*)."""

    def __init__(self):
        super().__init__()
        self.DeclareAbstractInputPort(
            "reference", AbstractValue.Make(constant_reference(leg_length=0.7)))
        self.DeclareVectorOutputPort("sample", BasicVector(4), self._calc)

    def _calc(self, context, output):
        reference: TrackingReference = self.get_input_port().Eval(context)
        s = reference.sample(context.get_time())
        output.SetFromVector([s.leg_length, s.tilt, s.forward_speed, s.wheel_torque])


class PlanRecord(LeafSystem):
    """The published stance plan's (t_start, solve ms, success, kind) as a vector."""

    def __init__(self, placeholder: StancePlan):
        super().__init__()
        self.DeclareAbstractInputPort("stance_plan", AbstractValue.Make(placeholder))
        self.DeclareVectorOutputPort("record", BasicVector(4), self._calc)

    def _calc(self, context, output):
        plan: StancePlan = self.get_input_port().Eval(context)
        d = plan.diagnostics
        kind = 0.0 if plan.is_empty else (1.0 if plan.kind.value == "takeoff" else 2.0)
        output.SetFromVector([plan.t_start, d.total_ms, float(d.success), kind])


class ContactMonitor(LeafSystem):
    """Counts the plant's contacts: (wheel-ground, any other robot geometry)."""

    def __init__(self, plant):
        super().__init__()
        instance = nezha_instance(plant)
        self._wheels = {plant.GetBodyByName(n, instance).index() for n in WHEEL_BODIES}
        self._robot = set(plant.GetBodyIndices(instance))
        self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
        self.DeclareVectorOutputPort("counts", BasicVector(2), self._calc)

    def _calc(self, context, output):
        results: ContactResults = self.get_input_port().Eval(context)
        wheel = other = 0
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            for body in (info.bodyA_index(), info.bodyB_index()):
                if body in self._wheels:
                    wheel += 1
                elif body in self._robot:
                    other += 1
        output.SetFromVector([wheel, other])


@dataclass
class JumpLog:
    """Everything a jump did, sampled every ``LOG_PERIOD`` (rows are channels)."""

    # Sample times [s].
    t: np.ndarray
    # Plant positions and velocities (rows follow position_names / velocity_names).
    q: np.ndarray
    v: np.ndarray
    # Commanded actuation in the station's actuator order [N m].
    u: np.ndarray
    # Phase index per sample (Phase values).
    phase: np.ndarray
    # W-SLIP state (x, z, L, theta, xdot, zdot, Ldot, thetadot).
    wslip: np.ndarray
    # T-WIP state (tilt, tilt_rate, forward_speed, yaw_rate).
    twip: np.ndarray
    # Whole-body CoM (x, y, z, xdot, ydot, zdot) in world.
    com: np.ndarray
    # Axle heights above the terrain (left, right) [m].
    wheel_heights: np.ndarray
    # Estimated wheel load [N].
    wheel_load: np.ndarray
    # Reference (L*, theta*, xdot*, tau_w*).
    reference: np.ndarray
    # (wheel, other) contact counts.
    contacts: np.ndarray
    # Stance plan records (t_start, solve ms, success, kind) at 25 Hz.
    plans: np.ndarray
    # (jump start, take-off, touchdown) times from the switcher (NaN: none).
    event_times: np.ndarray
    # Fault bits (Fault).
    faults: int
    # The robot apex the take-off target aimed at [m], and the limit that
    # capped it below the request (None: not capped).
    planned_apex: float = math.nan
    apex_capped_by: str | None = None
    # First time of each fault of phase_switcher.FAULT_ORDER [s] (NaN: never).
    fault_times: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    # The switcher's fallback to BALANCE: (time [s], index of the Phase left), NaN: none.
    fallback: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    # Whether the safe balance mode was latched, and the SafetyMonitor bits
    # (safety.EstimateFault) that latched it.
    safe_mode: bool = False
    estimate_fault: int = 0
    # Plant coordinate names.
    position_names: list = field(default_factory=list)
    velocity_names: list = field(default_factory=list)
    # Wall-clock time of the simulation [s].
    wall_time: float = 0.0
    # Simulated time [s].
    sim_time: float = 0.0


def simulate_jump(config: JumpConfig, *, meshcat=None, realtime_rate: float = 0.0,
                  max_time: float | None = None, jump=None) -> JumpLog:
    """Build and run the jump; stop ``balance_after`` after touchdown, at a fall,
    or at ``max_time`` (default: the diagram's planned duration).

    ``jump``: a ``make_jump_diagram(config, meshcat=meshcat, log=True)`` built
    by the caller (e.g. to report ``jump.cap_note`` before anything moves)."""
    from wslip_drake.diagrams import make_jump_diagram  # (diagrams imports this module)
    from wslip_drake.visualization import find_meshcat_visualizer, publish_recording

    if jump is None:
        jump = make_jump_diagram(config, meshcat=meshcat, log=True)
    diagram = jump.diagram
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    # The simulated torso only: the controllers' own plant contexts stay nominal.
    apply_plant_perturbations(diagram, context, config.perturbations)
    seed_log_samples(diagram, context)
    visualizer = find_meshcat_visualizer(diagram) if meshcat is not None else None
    if visualizer is not None:
        visualizer.StartRecording(set_transforms_while_recording=True)
    t_max = max_time if max_time is not None else jump.duration
    events_port = diagram.GetOutputPort("event_times")
    twip_port = diagram.GetOutputPort("twip_state")
    wall = time.perf_counter()
    t = 0.0
    while t < t_max - 1e-9:
        t = min(t + 0.05, t_max)
        simulator.AdvanceTo(t)
        t_td = events_port.Eval(context)[2]
        if not math.isnan(t_td) and t >= t_td + config.balance_after + 0.1:
            break
        if abs(math.degrees(twip_port.Eval(context)[0])) > FALL_TILT_DEG:
            break
    wall = time.perf_counter() - wall
    if visualizer is not None:
        publish_recording(visualizer)
    logs = {name: diagram.GetSubsystemByName(f"{name}_log").FindLog(context)
            for name in LOGGED}
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    nq = plant.num_positions()
    state = logs["state"].data()
    return JumpLog(
        t=logs["state"].sample_times(), q=state[:nq], v=state[nq:],
        u=logs["actuation"].data(), phase=logs["phase"].data()[0],
        wslip=logs["wslip_state"].data(), twip=logs["twip_state"].data(),
        com=logs["com_state"].data(), wheel_heights=logs["wheel_heights"].data(),
        wheel_load=logs["wheel_load"].data()[0], reference=logs["reference"].data(),
        contacts=logs["contacts"].data(), plans=logs["plans"].data(),
        event_times=events_port.Eval(context).copy(),
        faults=int(diagram.GetOutputPort("faults").Eval(context)[0]),
        position_names=list(plant.GetPositionNames(add_model_instance_prefix=False)),
        velocity_names=list(plant.GetVelocityNames(add_model_instance_prefix=False)),
        wall_time=wall, sim_time=float(context.get_time()),
        planned_apex=jump.planned_apex, apex_capped_by=jump.capped_by,
        **_fault_record(diagram, context),
    )


def _fault_record(diagram, context) -> dict:
    """The JumpLog fields of the switcher's fault record at the end of a run."""
    switcher = diagram.GetSubsystemByName("phase_switcher")
    return dict(
        fault_times=diagram.GetOutputPort("fault_times").Eval(context).copy(),
        fallback=diagram.GetOutputPort("fallback").Eval(context).copy(),
        safe_mode=bool(diagram.GetOutputPort("safe_mode").Eval(context)[0]),
        estimate_fault=switcher.estimate_fault_code(switcher.GetMyContextFromRoot(context)))


#: Diagram ports logged by simulate_jump (loggers named ``<port>_log``).
LOGGED = ("state", "actuation", "phase", "wslip_state", "twip_state", "com_state",
          "wheel_heights", "wheel_load", "reference", "contacts", "plans")
#: Sample period of the loggers [s] (the controllers' 500 Hz).
LOG_PERIOD = 0.002


def seed_log_samples(diagram, context) -> None:
    """Set each logger's ZeroOrderHold ("<name>_sample") to its input now.

    The loggers record their holds' samples (the values at each tick before
    that instant's updates: make_jump_diagram). A hold's first update is the
    first step's, but Simulator.Initialize already publishes the t = 0 log
    entry; seeded here, that entry is the initial value (of the default
    state, before initialization events), not the holds' default zero."""
    for name in LOGGED:
        hold = diagram.GetSubsystemByName(f"{name}_sample")
        hold_context = hold.GetMyMutableContextFromRoot(context)
        hold.SetVectorState(hold_context, hold.get_input_port().Eval(hold_context))


def airborne_intervals(t, wheel_heights, clearance=CLEARANCE):
    """[(start, end)] where both axles are ``clearance`` above their rest height."""
    up = np.all(wheel_heights - WHEEL_RADIUS >= clearance, axis=0)
    intervals, start = [], None
    for ti, u in zip(t, up, strict=True):
        if u and start is None:
            start = ti
        if not u and start is not None:
            intervals.append((start, ti))
            start = None
    if start is not None:
        intervals.append((start, t[-1]))
    return intervals


def summarize_jump(log: JumpLog, config: JumpConfig, actuator_names) -> dict:
    """The jump's summary (the keys of ``summary.json``) and its success."""
    t = log.t
    t_jump, t_to, t_td = (float(x) for x in log.event_times)
    flight = airborne_intervals(t, log.wheel_heights)
    longest = max(flight, key=lambda ab: ab[1] - ab[0]) if flight else None
    airborne = longest is not None and longest[1] - longest[0] >= MIN_AIRTIME - 1e-9
    other_contacts = bool(np.any(log.contacts[1] > 0))
    tilt_deg = np.degrees(log.twip[0])
    fell = bool(np.max(np.abs(tilt_deg)) > FALL_TILT_DEG) or other_contacts
    ground = terrain_height(config.station, float(log.wslip[0, 0]))
    if not math.isnan(t_to):
        i_to = np.searchsorted(t, t_to)
        ground = terrain_height(config.station, float(log.wslip[0, i_to]))
    in_flight = (log.phase == int(Phase.FLIGHT))
    apex = float(np.max(log.com[2, in_flight])) - ground if np.any(in_flight) else math.nan
    balanced, check = False, {}
    if not math.isnan(t_td):
        t_check = t_td + BALANCE_CHECK_DELAY
        if t[-1] >= t_check - LOG_PERIOD:
            i = min(np.searchsorted(t, t_check), len(t) - 1)
            tilt, speed = float(tilt_deg[i]), float(log.twip[2, i])
            check = dict(time_s=float(t[i]), tilt_deg=tilt, speed_m_s=speed)
            balanced = abs(tilt) < MAX_TILT_DEG and abs(speed - config.speed) < MAX_SPEED_ERROR
    success = bool(airborne and not other_contacts and balanced and not fell)
    limits = {name: float(np.max(np.abs(log.u[k]))) for k, name in enumerate(actuator_names)}
    records = log.plans
    _, first = np.unique(records[0], return_index=True)
    solve_ms = records[1, first][records[1, first] > 0]
    phases = []
    for k in range(len(t)):
        if k == 0 or log.phase[k] != log.phase[k - 1]:
            phases.append(dict(name=Phase(int(log.phase[k])).name, start_s=float(t[k])))
    # A failed run names its faults first (a jump may succeed despite one).
    reasons = [] if success else [f"fault {f['what']} at {f['time_s']:.3f} s"
                                  for f in fault_list(log) if f["time_s"] is not None]
    over = np.flatnonzero(np.abs(tilt_deg) > FALL_TILT_DEG)
    if over.size:
        k = int(over[0])
        reasons.insert(0, f"fell: |tilt| > {FALL_TILT_DEG:g} deg in "
                          f"{Phase(int(log.phase[k])).name}")
    if not airborne:
        reasons.append(f"no flight with both wheels >= {100 * CLEARANCE:.0f} cm up for "
                       f">= {1e3 * MIN_AIRTIME:.0f} ms")
    if other_contacts:
        reasons.append("a part other than the wheels touched the ground")
    if not balanced:
        reasons.append("not balanced 2 s after touchdown" if check else
                       "no touchdown, or the run ended before the balance check")
    return dict(
        success=success,
        fell=fell,
        failure_reasons=reasons,
        desired_apex_m=config.apex,
        achieved_com_apex_m=apex,
        planned_apex_m=log.planned_apex,
        apex_capped_by=log.apex_capped_by,
        apex_error_m=apex - config.apex if not math.isnan(apex) else math.nan,
        speed_m_s=config.speed,
        jump_start_time_s=t_jump,
        takeoff_time_s=t_to,
        touchdown_time_s=t_td,
        flight_time_s=t_td - t_to,
        wheel_airtime_s=(longest[1] - longest[0]) if longest else 0.0,
        max_abs_tilt_deg=float(np.max(np.abs(tilt_deg))),
        max_abs_torque_nm=limits,
        balance_check=check,
        planner_solve_ms=dict(
            median=float(np.median(solve_ms)) if solve_ms.size else math.nan,
            max=float(np.max(solve_ms)) if solve_ms.size else math.nan,
            count=int(solve_ms.size)),
        phases=phases,
        faults=fault_list(log),
        fallback=fallback_summary(log),
        sim_time_s=log.sim_time,
        wall_time_s=log.wall_time,
        realtime_factor=log.sim_time / log.wall_time if log.wall_time > 0 else math.nan,
    )


def fault_list(log: JumpLog) -> list[dict]:
    """summary.json ``faults``: {"what": Fault name, "time_s": first time} per
    fault that happened, in time order (ESTIMATE_INVALID adds "detail", the
    SafetyMonitor's reasons)."""
    faults = []
    for fault, t in zip(FAULT_ORDER, log.fault_times, strict=True):
        if not log.faults & fault:
            continue
        entry = dict(what=fault.name, time_s=None if math.isnan(t) else float(t))
        if fault == Fault.ESTIMATE_INVALID and log.estimate_fault:
            entry["detail"] = [f.name for f in EstimateFault
                               if f and log.estimate_fault & f]
        faults.append(entry)
    return sorted(faults, key=lambda f: math.inf if f["time_s"] is None else f["time_s"])


def fallback_summary(log: JumpLog) -> dict | None:
    """summary.json ``fallback``: what the controllers did about the faults
    (None without faults)."""
    t, left = (float(v) for v in log.fallback)
    if math.isnan(t):
        if not log.faults and not log.safe_mode:
            return None
        if log.safe_mode:  # latched in flight; the run ended before touchdown
            return dict(time_s=None, from_phase="FLIGHT", safe_mode=True,
                        action="safe balance mode; BALANCE from the touchdown")
        # A landing planner that failed keeps its last valid plan (or balances
        # at the standing leg length); no return to BALANCE was needed.
        return dict(time_s=None, from_phase=None,
                    action="landing: the last valid landing plan kept (without one, balance "
                           "at the standing leg length)", safe_mode=log.safe_mode)
    return dict(time_s=t, from_phase=Phase(int(left)).name,
                action="back to BALANCE: reference to standing still at the standing leg length",
                safe_mode=log.safe_mode)


def place_slope(config: JumpConfig, slope_deg: float) -> float:
    """Put a slope of ``slope_deg`` into ``config``'s terrain, starting halfway
    between the predicted take-off and landing points; returns its start x.

    Take-off x: the approach ramp's distance plus half the take-off stance at
    ``speed``; landing: a ballistic flight of 2 c_z dot / g at ``speed``.
    """
    s = config.switcher
    x_takeoff = config.speed * (s.jump_start_time - 0.5 * config.approach_time
                                + 0.5 * s.takeoff_horizon)
    params = robot_wslip_params(min_leg_length=config.min_leg_length)
    state = takeoff_state(params, config.template_apex(), config.speed, config.takeoff)
    flight_time = 2.0 * state.com_vz / params.g
    start_x = x_takeoff + 0.5 * config.speed * flight_time
    config.station.terrain.kind = "slope"
    config.station.terrain.slope_deg = slope_deg
    config.station.terrain.start_x = start_x
    return start_x


def with_overrides(config: JumpConfig, **fields) -> JumpConfig:
    """A copy of ``config`` with top-level fields replaced."""
    return dataclasses.replace(config, **fields)
