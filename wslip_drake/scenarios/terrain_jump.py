"""Jumps onto, off and across terrain edges, planned before the diagram.

The robot knows the ground ahead (the station's profile is its map). A jump
relative to its take-off point is the same wherever it happens: the stance
plan from the jump start to the take-off target, then the flight planner's
flight to the landing ground (:func:`predict_jump`). The
:class:`~wslip_drake.silhouette.Silhouette` of those states (wheels, shanks,
thighs) against an edge at offset d ahead of the take-off point gives the
clearance; the offsets whose clearance is at least ``clearance_margin`` and
whose touchdown lands ``landing_margin`` beyond the last edge form a window
(:func:`edge_window`); the edge goes to the window's middle. Without an
apex the lowest one with a window is taken (:func:`lowest_clearing_apex`).
:func:`place_obstacle` and :func:`plan_stairs` turn that into a terrain,
the jump start and the jump requests, or one-line errors naming the least
apex, speed, edge position or run that works.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from wslip_drake.cli import UsageError, check_flag
from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import ConfigError, describe_range
from wslip_drake.scenarios.jump import cached_stance_planner, jump_stance_config, jump_start_state
from wslip_drake.silhouette import Silhouette
from wslip_drake.switching import JumpRequest, reference_from_flight_plan
from wslip_drake.visualization import draw_planned_jumps
from wslip_drake.wslip.flight_planner import FlightPlanError, plan_flight
from wslip_drake.wslip.targets import InfeasibleTargetError, takeoff_state

#: The step heights (up positive) and gap widths the jump is made for [m].
STEP_HEIGHT_RANGE = (-0.5, 0.4)
GAP_WIDTH_RANGE = (0.0, 1.0)
#: What each window limit means, for the messages.
LIMIT_WORDS = {
    "clearance": "where it lands beyond the edge, the legs or wheels come within the "
                 "clearance margin of it",
    "narrow": "the edge positions that clear are fewer than the take-off tolerance needs",
    "landing": "the touchdown is not beyond the edge",
    "flight": "the CoM apex is not above the touchdown height on the landing ground",
}
#: Offsets of the edge ahead of the take-off point searched [m], and their step.
EDGE_OFFSETS = np.arange(-0.3, 1.5, 0.005)


@dataclass
class Face:
    """A vertical face of the terrain relative to the take-off point and ground."""

    # Offset ahead of the take-off point [m] (added to the window's offset d).
    offset: float
    # Heights of its bottom and top [m] above the take-off ground.
    z_low: float
    z_high: float
    # +1: the higher ground lies ahead of the face, -1: behind it.
    high_side: float


@dataclass
class PredictedJump:
    """A jump's W-SLIP states relative to its take-off point (x = 0 there)."""

    # States (n, 8) of the take-off stance and the flight, with the axle
    # height above the take-off ground.
    stance: np.ndarray
    flight: np.ndarray
    # Wheel travel in the take-off stance (take-off x - jump start x) [m].
    stance_travel: float
    # Touchdown wheel x ahead of the take-off point [m], and the flight time [s].
    touchdown_x: float
    flight_time: float
    # The planned CoM arc (x, z) relative to the take-off point (n, 2).
    com_arc: np.ndarray


@dataclass
class EdgeWindow:
    """The edge offsets ahead of the take-off point that clear: [lo, hi]."""

    lo: float = math.nan
    hi: float = math.nan
    # Without a window: the limit (a key of LIMIT_WORDS, or a planner's limit).
    limit: str | None = None

    @property
    def ok(self) -> bool:
        return self.limit is None

    @property
    def middle(self) -> float:
        return 0.5 * (self.lo + self.hi)


@lru_cache(maxsize=2)
def _silhouette(model: str) -> Silhouette:
    return Silhouette(model)


def predict_jump(config: JumpConfig, apex: float, landing_height: float, *,
                 with_stance: bool = True) -> PredictedJump:
    """The jump to ``apex`` at ``config.speed`` landing ``landing_height``
    above the take-off ground, relative to its take-off point.

    ``with_stance``: plan the take-off stance with the stance planner (its
    states and its travel); without, the template take-off state only.
    Raises InfeasibleTargetError / FlightPlanError if it cannot be planned.
    """
    p = config.wslip_params()
    switcher = config.switcher
    rule = config.takeoff_rule()
    stance_states, travel = np.zeros((0, 8)), 0.0
    state = takeoff_state(p, apex, config.speed, rule, horizon=switcher.takeoff_horizon,
                          initial_com_speed=config.speed)
    x_to = np.array([0.0, p.wheel_radius, state.L, state.theta, state.v, 0.0, state.Ld,
                     state.thetad])
    if with_stance:
        plan = cached_stance_planner(p, jump_stance_config(config)).plan(
            0.0, jump_start_state(config, p), state.target(switcher.takeoff_horizon))
        if not plan.diagnostics.success:
            raise InfeasibleTargetError(
                f"the take-off stance to a {apex:.3f} m apex cannot be planned",
                limit=plan.diagnostics.binding_limit or "planner")
        times = np.linspace(0.0, switcher.takeoff_horizon, 46)
        stance_states = np.array([plan.state(t) for t in times])
        travel = float(stance_states[-1, 0])
        x_to = stance_states[-1].copy()
        stance_states[:, 0] -= travel
        x_to[0] = 0.0
    flight = plan_flight(p, config.flight_planner, x_to, 0.0,
                         terrain=lambda x: landing_height if x > 0.0 else 0.0)
    # The leg angle the controllers track in flight (the reference selector's
    # tilt, not the template's theta(t)): it places the wheels for the landing.
    tilt = reference_from_flight_plan(
        flight, version=0, landing_tilt=math.radians(config.landing_tilt_deg)).tilt
    a = p.m_b / p.M
    times = np.linspace(0.0, flight.T_f, 61)
    com = np.array([flight.com.value(t)[:, 0] for t in times])
    L = np.array([flight.leg_length.value(t)[0, 0] for t in times])
    th = np.array([tilt.value(t)[0, 0] for t in times])
    states = np.zeros((len(times), 8))
    states[:, 0] = com[:, 0] - a * L * np.sin(th)
    states[:, 1] = com[:, 1] - a * L * np.cos(th)
    states[:, 2], states[:, 3] = L, th
    return PredictedJump(stance=stance_states, flight=states, stance_travel=travel,
                         touchdown_x=float(states[-1, 0]), flight_time=flight.T_f, com_arc=com)


def edge_window(config: JumpConfig, jump: PredictedJump, faces: list[Face]) -> EdgeWindow:
    """The offsets d of ``faces`` (each at d + its offset) that the jump
    clears by ``clearance_margin`` and lands beyond by ``landing_margin``."""
    margins = config.terrain_jump
    silhouette = _silhouette(config.station.model)
    states = np.vstack([jump.stance, jump.flight]) if len(jump.stance) else jump.flight
    # The touchdown instant itself is the wheel landing: its last sample is
    # judged by the landing rule, not by the clearance to the face it lands by.
    parts = silhouette.parts(states[:-1])
    d = EDGE_OFFSETS
    clearance = np.full(len(d), np.inf)
    for f in faces:  # every offset at once: (states, offsets)
        wheel, leg = Silhouette.face_clearance(parts, d + f.offset, f.z_low, f.z_high,
                                               f.high_side)
        clearance = np.minimum(clearance, np.minimum(wheel.min(axis=0), leg.min(axis=0)))
    last = max(f.offset for f in faces)
    lands = jump.touchdown_x >= d + last + margins.landing_margin
    clears = clearance >= margins.clearance_margin
    good = clears & lands
    if not np.any(good):
        limit = "landing" if not np.any(lands) else "clearance"
        return EdgeWindow(limit=limit)
    # The longest run of good offsets.
    runs, start = [], None
    for k, g in enumerate(good):
        if g and start is None:
            start = k
        if start is not None and (not g or k == len(good) - 1):
            runs.append((start, k if g else k - 1))
            start = None
    i0, i1 = max(runs, key=lambda r: r[1] - r[0])
    if d[i1] - d[i0] < 2.0 * margins.takeoff_tolerance - 1e-9:
        # Too narrow for the take-off point's error.
        return EdgeWindow(lo=float(d[i0]), hi=float(d[i1]), limit="narrow")
    return EdgeWindow(lo=float(d[i0]), hi=float(d[i1]))


def obstacle_faces(step_height: float | None, gap_width: float | None,
                   gap_depth: float) -> tuple[list[Face], float]:
    """The faces of a step (up positive) or a gap relative to its edge, and
    the landing ground's height above the take-off ground [m]."""
    if gap_width is not None:
        return [Face(0.0, -gap_depth, 0.0, -1.0), Face(gap_width, -gap_depth, 0.0, 1.0)], 0.0
    h = float(step_height)
    return [Face(0.0, min(h, 0.0), max(h, 0.0), 1.0 if h > 0 else -1.0)], h


@dataclass
class TerrainJumpPlan:
    """Where the jump goes: the chosen apex, the window and the predicted jump."""

    apex: float
    window: EdgeWindow
    jump: PredictedJump
    landing_height: float
    faces: list = field(default_factory=list)
    # The jump requests that take off at the planned point (by wheel position).
    requests: tuple = ()
    # What is jumped ("a 0.4 m step up") and the planned take-off x [m] of each jump.
    description: str = ""
    takeoff_xs: tuple = ()
    # The take-off ground's height of each jump [m].
    takeoff_grounds: tuple = ()

    @property
    def takeoff_x(self) -> float:
        return self.takeoff_xs[0]

    def com_arcs(self) -> list[np.ndarray]:
        """The planned CoM arcs in world x-z, one per jump."""
        return [self.jump.com_arc + np.array([x, z])
                for x, z in zip(self.takeoff_xs, self.takeoff_grounds, strict=True)]


def draw_terrain_plan(meshcat, plan: TerrainJumpPlan) -> None:
    """The planned CoM arcs and take-off / touchdown points in Meshcat."""
    draw_planned_jumps(meshcat, plan.com_arcs())


def _try(config: JumpConfig, apex: float, faces, landing_height: float,
         with_stance: bool) -> tuple[EdgeWindow, PredictedJump | None, str | None]:
    try:
        jump = predict_jump(config, apex, landing_height, with_stance=with_stance)
    except (InfeasibleTargetError, FlightPlanError) as e:
        limit = getattr(e, "limit", None) or "flight"  # FlightPlanError: no limit attribute
        return EdgeWindow(limit=limit), None, str(e)
    window = edge_window(config, jump, faces)
    return window, jump, None


def apex_range(config: JumpConfig) -> tuple[float, float]:
    """The apexes searched for a clearing jump: from just above the take-off
    CoM height to the energy bound [m]."""
    p = config.wslip_params()
    state = takeoff_state(p, config.apex_bound() - 1e-6, config.speed, config.takeoff_rule())
    return state.com_height + 0.02, config.apex_bound() - 1e-6


def lowest_clearing_apex(config: JumpConfig, faces, landing_height: float):
    """The lowest apex (on an ``apex_step`` grid) that clears: the lowest
    whose template jump has an edge window, then stepped up until the jump
    with its planned take-off stance has one too. Returns (apex, window,
    jump), or None if none up to the stance planner's reach has."""
    low, high = apex_range(config)
    step = config.terrain_jump.apex_step
    for apex in np.arange(math.ceil(low / step) * step, high, step).round(6):
        window, _, _ = _try(config, float(apex), faces, landing_height, with_stance=False)
        if window.ok:
            break
    else:
        return None
    apex = float(apex)
    while apex < high:
        window, jump, error = _try(config, apex, faces, landing_height, with_stance=True)
        if window.ok:
            return apex, window, jump
        if jump is None:  # beyond the stance planner's reach
            return None
        apex = round(apex + step, 6)
    return None


def plan_terrain_jump(config: JumpConfig, faces, landing_height: float, *, what: str,
                      apex_name: str | None, speed_name: str,
                      size_name: str = "station.terrain") -> TerrainJumpPlan:
    """The jump over ``faces`` at ``config.speed``: at ``config.apex`` when
    ``apex_name`` (the flag that set it) is given, else the lowest apex that
    clears. Raises ConfigError naming the least apex or speed that works."""
    if config.speed <= 0.0:
        raise ConfigError(f"{speed_name}: {config.speed:g} m/s: crossing {what} needs a "
                          "forward speed > 0")
    if apex_name is None:
        found = lowest_clearing_apex(config, faces, landing_height)
        if found is None:
            raise ConfigError(_no_apex_message(config, faces, landing_height, what, speed_name,
                                               size_name))
        apex, window, jump = found
    else:
        apex = config.apex
        window, jump, error = _try(config, apex, faces, landing_height, with_stance=True)
        if not window.ok:
            found = lowest_clearing_apex(config, faces, landing_height)
            if found is not None and found[0] > apex:
                raise ConfigError(f"{apex_name}: {apex:g} m does not clear {what} "
                                  f"({LIMIT_WORDS.get(window.limit, window.limit)}); the "
                                  f"least apex that clears is {found[0]:.2f} m")
            raise ConfigError(f"{apex_name}: {apex:g} m cannot jump {what}: "
                              + (error or _no_apex_message(config, faces, landing_height,
                                                           what, speed_name, size_name)))
    return TerrainJumpPlan(apex=apex, window=window, jump=jump, landing_height=landing_height,
                           faces=faces)


def _no_apex_message(config: JumpConfig, faces, landing_height: float, what: str,
                     speed_name: str, size_name: str) -> str:
    """Why no apex clears at this speed (the limit at the highest apex the
    energy bound allows), and the least speed that works."""
    _, high = apex_range(config)
    window, _, error = _try(config, high, faces, landing_height, with_stance=False)
    why = ("only apexes beyond the take-off stance planner's reach clear" if window.ok
           else "at the highest apex " + LIMIT_WORDS.get(window.limit, error or window.limit))
    for speed in np.arange(0.1, 1.51, 0.1):
        if speed <= config.speed + 1e-9:
            continue
        other = dataclasses.replace(config, speed=float(speed))
        try:
            other.check_request()
        except ConfigError:
            break
        if lowest_clearing_apex(other, faces, landing_height) is not None:
            return (f"{speed_name}: {config.speed:g} m/s cannot jump {what} at any apex; "
                    f"the least speed that does is {speed:.1f} m/s ({why})")
    return (f"{size_name}: {what} cannot be jumped at any speed up to the wheels' limit "
            f"({why})")


def earliest_start_x(config: JumpConfig) -> float:
    """Where a jump by position may start at the earliest [m]: where the
    approach reference is at the switcher's jump start time (the robot lags
    it, so it has reached the speed when it gets there)."""
    return config.speed * (config.switcher.jump_start_time - 0.5 * config.approach_time)


def place_obstacle(config: JumpConfig, *, step_height: float | None = None,
                   gap_width: float | None = None, edge_at: float | None = None,
                   apex_name: str | None = None, speed_name: str = "speed",
                   edge_name: str = "edge_at", size_name: str = "station.terrain"
                   ) -> TerrainJumpPlan:
    """Put a step (``step_height``, up positive) or a gap (``gap_width``)
    into ``config``'s terrain and plan the jump over it (apex, and the edge
    from the plan or the jump start from ``edge_at``); returns the plan.
    Raises ConfigError (one line) if it cannot be done."""
    t = config.station.terrain
    faces, landing_height = obstacle_faces(step_height, gap_width, t.gap_depth)
    what = (f"a {gap_width:g} m gap" if gap_width is not None else
            f"a {abs(step_height):g} m step {'up' if step_height > 0 else 'down'}")
    plan = plan_terrain_jump(config, faces, landing_height, what=what, apex_name=apex_name,
                             speed_name=speed_name, size_name=size_name)
    config.apex = plan.apex
    # The jump starts when the wheel reaches its start point (a request by position).
    x_least_start = earliest_start_x(config)
    ahead = plan.jump.stance_travel + plan.window.middle  # jump start to edge
    if edge_at is None:
        edge = x_least_start + ahead
    else:
        edge = float(edge_at)
        if edge - ahead < x_least_start - 1e-9:
            raise ConfigError(f"{edge_name}: {edge:g} m is closer than the approach (the ramp "
                              f"to {config.speed:g} m/s) and the take-off need; the least is "
                              f"{x_least_start + ahead:.2f} m")
    plan.requests = (JumpRequest(at_x=edge - ahead),)
    plan.description = what
    plan.takeoff_xs = (edge - plan.window.middle,)
    plan.takeoff_grounds = (0.0,)
    if gap_width is not None:
        t.kind, t.gap_width = "gap", float(gap_width)
    else:
        t.kind, t.step_height = "step", float(step_height)
    t.start_x = float(edge)
    return plan


#: The stairs the stairs app climbs: count, rise [m] (up positive) and run [m].
STAIR_COUNT_RANGE = (1, 10)
STAIR_RISE_RANGE = (-0.5, 0.4)
STAIR_RUN_RANGE = (0.3, 5.0)


def plan_stairs(config: JumpConfig, *, steps: int, rise: float, run: float,
                apex_name: str | None = None, speed_name: str = "speed",
                run_name: str = "run", size_name: str = "rise") -> TerrainJumpPlan:
    """Put ``steps`` stairs of ``rise`` and ``run`` into ``config``'s terrain
    and plan one jump per stair: the same jump relative to each take-off
    point (the first edge placed from the plan as for a single step), each
    requested when the wheel reaches its start point. Raises ConfigError if
    the run is shorter than a landing, the balance after it and the next
    take-off need."""
    faces, landing_height = obstacle_faces(rise, None, 0.0)
    what = f"a {abs(rise):g} m stair {'up' if rise > 0 else 'down'}"
    plan = plan_terrain_jump(config, faces, landing_height, what=what, apex_name=apex_name,
                             speed_name=speed_name, size_name=size_name)
    config.apex = plan.apex
    # After a touchdown (touchdown_x - d past the edge) the landing stance and
    # a settle at the speed, then the take-off stance's travel and d to the next edge.
    d = plan.window.middle
    ahead = plan.jump.stance_travel + d
    need = (plan.jump.touchdown_x - d
            + config.speed * (config.stance_planner.landing_horizon
                              + config.terrain_jump.settle_time) + ahead)
    if run < need - 1e-9:
        raise ConfigError(f"{run_name}: {run:g} m is shorter than a landing, its balance and "
                          f"the next take-off need at {config.speed:g} m/s; the least is "
                          f"{need:.2f} m")
    first_edge = earliest_start_x(config) + ahead
    t = config.station.terrain
    t.kind, t.stair_count, t.stair_rise, t.stair_run = "stairs", int(steps), float(rise), float(run)
    t.start_x = float(first_edge)
    edges = [first_edge + k * run for k in range(steps)]
    plan.requests = tuple(JumpRequest(at_x=e - ahead) for e in edges)
    plan.description = f"{steps} stairs of {rise:g} m on a {run:g} m run"
    plan.takeoff_xs = tuple(e - d for e in edges)
    plan.takeoff_grounds = tuple(k * rise for k in range(steps))
    return plan


def check_obstacle_flags(step_height: float | None, gap_width: float | None) -> None:
    """The apps' ``--step-height`` and ``--gap-width`` (None: not given) within
    their ranges, a step not flat; UsageError (one line) otherwise."""
    if step_height is not None:
        check_flag(step_height, "--step-height", *STEP_HEIGHT_RANGE)
        if step_height == 0.0:
            raise UsageError("--step-height: a step needs a nonzero height (up positive, "
                             f"in {describe_range(*STEP_HEIGHT_RANGE)})")
    if gap_width is not None:
        check_flag(gap_width, "--gap-width", *GAP_WIDTH_RANGE, lo_open=True)


def check_stair_flags(steps: int, rise: float, run: float) -> None:
    """The apps' ``--steps``, ``--rise`` and ``--run`` within their ranges, a
    stair not flat; UsageError (one line) otherwise."""
    check_flag(steps, "--steps", *STAIR_COUNT_RANGE)
    check_flag(rise, "--rise", *STAIR_RISE_RANGE)
    if rise == 0.0:
        raise UsageError("--rise: stairs need a nonzero rise (up positive, in "
                         f"{describe_range(*STAIR_RISE_RANGE)})")
    check_flag(run, "--run", *STAIR_RUN_RANGE)
