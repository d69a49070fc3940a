"""Judging a jump: :func:`summarize_jump` turns a :class:`~.jump.JumpLog` into
the numbers ``apps/jump.py`` writes to ``summary.json``.

Success means: both wheels leave the ground with at least ``CLEARANCE`` for
at least ``MIN_AIRTIME``; only the wheels ever touch the ground; and
``BALANCE_CHECK_DELAY`` after touchdown the robot is balanced (|tilt| < 5
deg, |v - v_cmd| < 0.1 m/s). These are judged from the simulator's ground
truth (contact results, wheel heights), which the controllers never see.
"""

import math

import numpy as np

from wslip_drake.clearance import TerrainClearance
from wslip_drake.config import JumpConfig
from wslip_drake.estimator import SENSOR_FAULTS
from wslip_drake.logging import LOG_PERIOD
from wslip_drake.safety import EstimateFault
from wslip_drake.station import WHEEL_RADIUS
from wslip_drake.switching import FAULT_ORDER, Fault, Phase
from wslip_drake.terrain import terrain_goal_x, terrain_height, terrain_summary

#: Wheel clearance the success rule asks for [m] and for how long [s].
CLEARANCE, MIN_AIRTIME = 0.02, 0.05
#: When, after touchdown, balance is judged [s], and its tolerances.
BALANCE_CHECK_DELAY, MAX_TILT_DEG, MAX_SPEED_ERROR = 2.0, 5.0, 0.1
#: A tilt beyond this is a fall; the simulation stops there [deg].
FALL_TILT_DEG = 60.0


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


def jump_windows(log) -> list[tuple[int, int]]:
    """Sample ranges [i0, i1) of each jump: from its start (the switcher's
    event_times) to the next jump's start or the end of the log."""
    starts = log.event_log[0]
    first = [k for k in range(len(starts)) if math.isfinite(starts[k]) and (
        k == 0 or starts[k] != starts[k - 1])]
    return [(i0, first[n + 1] if n + 1 < len(first) else len(log.t))
            for n, i0 in enumerate(first)]


def jump_records(log, config: JumpConfig, clearance: TerrainClearance) -> list[dict]:
    """summary.json ``jumps``: one entry per jump started (see :func:`summarize_jump`)."""
    t, records = log.t, []
    tilt_deg = np.degrees(log.twip[0])
    windows = jump_windows(log)
    for n, (i0, i1) in enumerate(windows):
        t_jump, t_to, t_td = (float(v) for v in log.event_log[:, i1 - 1])
        window = slice(i0, i1)
        flight = airborne_intervals(t[window], log.wheel_heights[:, window])
        airtime = max((b - a for a, b in flight), default=0.0)
        other_contacts = bool(np.any(log.contacts[1, window] > 0))
        apex = ground = landing_ground = edge = math.nan
        if math.isfinite(t_to):
            i_to = min(int(np.searchsorted(t, t_to)), len(t) - 1)
            ground = terrain_height(config.station, float(log.wslip[0, i_to]))
            i_end = len(t) if math.isnan(t_td) else int(np.searchsorted(t, t_td)) + 1
            in_flight = np.zeros(len(t), dtype=bool)
            in_flight[i_to:i_end] = log.phase[i_to:i_end] == int(Phase.FLIGHT)
            if np.any(in_flight):
                apex = float(np.max(log.com[2, in_flight])) - ground
                edge = clearance.least(log.q[:, in_flight])
        if math.isfinite(t_td):
            i_td = min(int(np.searchsorted(t, t_td)), len(t) - 1)
            landing_ground = terrain_height(config.station, float(log.wslip[0, i_td]))
        # Balanced when the next jump starts, or BALANCE_CHECK_DELAY after the last touchdown.
        last = n == len(windows) - 1
        i_check = i1 - 1
        if last and math.isfinite(t_td):
            i_check = min(int(np.searchsorted(t, t_td + BALANCE_CHECK_DELAY)), len(t) - 1)
        balanced = (math.isfinite(t_td) and t[i_check] >= t_td
                    and abs(tilt_deg[i_check]) < MAX_TILT_DEG
                    and not np.any(np.abs(tilt_deg[window]) > FALL_TILT_DEG))
        if last:
            balanced = balanced and t[-1] >= t_td + BALANCE_CHECK_DELAY - LOG_PERIOD
        asked = float(log.jump_log[2, i1 - 1]) if log.jump_log.shape[1] else math.nan
        records.append(dict(
            success=bool(airtime >= MIN_AIRTIME - 1e-9 and not other_contacts and balanced),
            desired_apex_m=asked if math.isfinite(asked) else config.apex,
            achieved_com_apex_m=apex,
            jump_start_time_s=t_jump, takeoff_time_s=t_to, touchdown_time_s=t_td,
            takeoff_ground_height_m=ground, landing_ground_height_m=landing_ground,
            edge_clearance_m=edge))
    return records


def summarize_jump(log, config: JumpConfig, actuator_names) -> dict:
    """The jump's summary (the keys of ``summary.json``) and its success.

    With several jumps (``jumps``, one entry each), the top-level times,
    apex and tracking are the last jump's; success needs every jump's, and
    the wheels to end beyond the terrain's obstacle
    (:func:`~wslip_drake.terrain.terrain_goal_x`).
    """
    t = log.t
    t_jump, t_to, t_td = (float(x) for x in log.event_times)
    jumps = jump_records(log, config, TerrainClearance(config.station))
    flight = airborne_intervals(t, log.wheel_heights)
    longest = max(flight, key=lambda ab: ab[1] - ab[0]) if flight else None
    airborne = longest is not None and longest[1] - longest[0] >= MIN_AIRTIME - 1e-9
    other_contacts = bool(np.any(log.contacts[1] > 0))
    tilt_deg = np.degrees(log.twip[0])
    fell = bool(np.max(np.abs(tilt_deg)) > FALL_TILT_DEG) or other_contacts
    apex = jumps[-1]["achieved_com_apex_m"] if jumps else math.nan
    balanced, check = False, {}
    if not math.isnan(t_td):
        t_check = t_td + BALANCE_CHECK_DELAY
        if t[-1] >= t_check - LOG_PERIOD:
            i = min(np.searchsorted(t, t_check), len(t) - 1)
            tilt, speed = float(tilt_deg[i]), float(log.twip[2, i])
            check = dict(time_s=float(t[i]), tilt_deg=tilt, speed_m_s=speed)
            balanced = abs(tilt) < MAX_TILT_DEG and abs(speed - config.speed) < MAX_SPEED_ERROR
    goal_x = terrain_goal_x(config.station)
    crossed = math.isnan(goal_x) or bool(np.all(log.wslip[0, -1] > goal_x))
    # A fall caught by the protective stop is a failure too.
    stopped = log.protective_stop is not None
    success = bool(airborne and not other_contacts and balanced and not fell and not stopped
                   and crossed and all(j["success"] for j in jumps) and not log.requests[1])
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
    if stopped:
        reasons.insert(0, "protective stop: " + protective_stop_summary(log)["reason"])
    if not airborne:
        reasons.append(f"no flight with both wheels >= {100 * CLEARANCE:.0f} cm up for "
                       f">= {1e3 * MIN_AIRTIME:.0f} ms")
    if other_contacts:
        reasons.append("a part other than the wheels touched the ground")
    if not balanced:
        reasons.append("not balanced 2 s after touchdown" if check else
                       "no touchdown, or the run ended before the balance check")
    if not crossed:
        reasons.append(f"the wheels did not end beyond x = {goal_x:.2f} m")
    for n, j in enumerate(jumps[:-1]):
        if not j["success"]:
            reasons.append(f"jump {n + 1} of {len(jumps)} failed")
    if log.requests[1]:
        reasons.append(f"{log.requests[1]} jump request(s) refused")
    return dict(
        success=success,
        fell=fell,
        failure_reasons=reasons,
        desired_apex_m=config.apex,
        achieved_com_apex_m=apex,
        planned_apex_m=log.planned_apex,
        apex_capped_by=log.apex_capped_by,
        template_apex_m=log.planned_apex,
        takeoff_tracking=takeoff_tracking(log),
        takeoff_speed_error_m_s=takeoff_speed_error(log, config.speed),
        takeoff_angular_momentum_kg_m2_s=float(log.pitch_momentum[0]),
        touchdown_angular_momentum_kg_m2_s=float(log.pitch_momentum[1]),
        touchdown_tilt_deg=touchdown_tilt_deg(log),
        apex_error_m=apex - config.apex if not math.isnan(apex) else math.nan,
        speed_m_s=config.speed,
        terrain=terrain_summary(config.station),
        edge_clearance_m=min((j["edge_clearance_m"] for j in jumps
                              if math.isfinite(j["edge_clearance_m"])), default=math.nan),
        landing_ground_height_m=jumps[-1]["landing_ground_height_m"] if jumps else math.nan,
        jumps=jumps,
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
        protective_stop=protective_stop_summary(log),
        sim_time_s=log.sim_time,
        wall_time_s=log.wall_time,
        realtime_factor=log.sim_time / log.wall_time if log.wall_time > 0 else math.nan,
        estimation=estimation_errors(log),
    )


def estimation_errors(log) -> dict | None:
    """The estimate's errors against the truth, over the run ("all") and per
    phase: {rms, max} of |estimate - truth| for the tilt [deg], tilt rate
    [deg/s], forward speed [m/s] and CoM height [m]. None when the truth was
    in the loop (no estimator)."""
    if log.estimated_twip is None:
        return None
    errors = dict(
        tilt_deg=np.degrees(log.estimated_twip[0] - log.twip[0]),
        tilt_rate_deg_s=np.degrees(log.estimated_twip[1] - log.twip[1]),
        forward_speed_m_s=log.estimated_twip[2] - log.twip[2],
        com_height_m=log.estimated_com[2] - log.com[2])

    def stats(mask) -> dict:
        return {name: dict(rms=float(np.sqrt(np.mean(e[mask] ** 2))),
                           max=float(np.max(np.abs(e[mask]))))
                for name, e in errors.items()}

    out = {"all": stats(np.ones(len(log.t), dtype=bool))}
    for phase in Phase:
        mask = log.phase == int(phase)
        if np.any(mask):
            out[phase.name] = stats(mask)
    return out


def _event_sample(log, event: int) -> int | None:
    """The log sample nearest the switcher's event ``event`` (log.event_times:
    1 take-off, 2 touchdown); None if it did not happen."""
    t = float(log.event_times[event])
    return None if math.isnan(t) else int(np.argmin(np.abs(log.t - t)))


def touchdown_tilt_deg(log) -> float:
    """The T-WIP tilt at the switcher's touchdown [deg] (NaN without one)."""
    i = _event_sample(log, 2)
    return math.nan if i is None else float(math.degrees(log.twip[0, i]))


def takeoff_speed_error(log, speed: float) -> float:
    """The whole-body CoM's forward speed at the switcher's take-off minus the
    commanded ``speed`` [m/s] (NaN without a take-off)."""
    i = _event_sample(log, 1)
    return math.nan if i is None else float(log.com[3, i] - speed)


def takeoff_tracking(log) -> dict:
    """summary.json ``takeoff_tracking``: the take-off plan's Ldot and CoM
    vertical speed beside the robot's, at the instant the switcher leaves
    TAKEOFF_STANCE, with the plan's definitions: L from the m_b CoM to the
    axle midpoint (the logged W-SLIP state, from the plant), and the whole
    robot's CoM (the plan's through the robot's mass distribution,
    targets.template_com_vz; the robot's from the plant). NaN without a
    take-off."""
    i = _event_sample(log, 1)
    achieved_ldot = math.nan if i is None else float(log.wslip[6, i])  # WslipState's Ldot
    achieved_vz = math.nan if i is None else float(log.com[5, i])
    return dict(planned_ldot_m_s=log.planned_takeoff_ldot, achieved_ldot_m_s=achieved_ldot,
                planned_com_vz_m_s=log.planned_takeoff_com_vz,
                achieved_com_vz_m_s=achieved_vz)


def fault_list(log) -> list[dict]:
    """summary.json ``faults``: {"what": Fault name, "time_s": first time} per
    fault that happened, in time order (ESTIMATE_INVALID adds "detail", the
    SafetyMonitor's reasons), and the state estimator's sensor faults
    (estimator.SENSOR_FAULTS) with theirs."""
    faults = []
    for fault, t in zip(FAULT_ORDER, log.fault_times, strict=True):
        if not log.faults & fault:
            continue
        entry = dict(what=fault.name, time_s=None if math.isnan(t) else float(t))
        if fault == Fault.ESTIMATE_INVALID and log.estimate_fault:
            entry["detail"] = [f.name for f in EstimateFault
                               if f and log.estimate_fault & f]
        faults.append(entry)
    if log.sensor_faults is not None:
        bits = int(log.sensor_faults[0])
        for k, name in enumerate(SENSOR_FAULTS):
            if bits & (1 << k):
                faults.append(dict(what=name, time_s=float(log.sensor_faults[1 + k])))
    return sorted(faults, key=lambda f: math.inf if f["time_s"] is None else f["time_s"])


def protective_stop_summary(log) -> dict | None:
    """summary.json ``protective_stop``: when and why the joints were damped
    (an unavoidable fall, FALL_DETECTED), None if they never were."""
    if log.protective_stop is None:
        return None
    i = FAULT_ORDER.index(Fault.FALL_DETECTED)
    tilt, rate = log.protective_stop
    return dict(time_s=float(log.fault_times[i]),
                reason=f"fall: tilt {tilt:.1f} deg, tilt rate {rate:.0f} deg/s",
                action="every joint damped (tau = -d qdot); the jump failed")


def fallback_summary(log) -> dict | None:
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
