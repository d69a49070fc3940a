"""Stance-planner targets from a user's request (paper, Remark 1).

Take-off: a request (CoM apex height above the ground, forward speed = the
CoM's horizontal speed at take-off) becomes a take-off state by a
:class:`TakeoffRule` (its defaults: the paper's example, L_TO = L0 (0.79 m),
theta_TO = 5 deg, thetadot_TO = -9.91 deg/s, zero terminal accelerations),
with Ldot_TO solved from the apex:

    d(L)   = (m_b L + m_w h(L)) / M                   (the CoM's arm from the wheel point)
    c_z    = r + d(L) cos(theta)                      (CoM above the ground)
    cdot_z = d'(L) Ldot cos(theta) - d(L) sin(theta) thetadot
    apex   = c_z + cdot_z^2 / (2 g)

so Ldot_TO = (sqrt(2 g (apex - c_z)) + d sin(theta) thetadot) / (d' cos(theta)).
h(L) is where m_w sits above the wheel point along the leg: 0 in the
template (d = (m_b/M) L), the robot's shanks and wheels in
``robot_wslip_params`` (``WslipParams.wheel_mass_height_knots``), so that the
apex is the whole robot's CoM apex. The wheel's terminal speed is v_T = speed
- (d' Ldot sin(theta) + d cos(theta) thetadot) (the axle at rest vertically).
The paper's example (5 deg, -9.91 deg/s, 0.79 m, 3.42 m/s) is a 1.00 m apex
for the template.

Feasibility (:class:`InfeasibleTargetError`, a ValueError, names the limit):

- leg force: an energy bound in the vertical spring-mass model of eq. (dlref),
  the model the planner's leg reference is made with. From rest at the
  deepest allowed crouch L_c (``min_leg_length``) to L_TO under the actuator
  force limit F = leg_force_max, the leg's kinetic energy is at most the work

      1/2 m_b Ldot^2 <= K/2 ((L0 - L_c)^2 - (L0 - L_TO)^2) + (F - m_b g)(L_TO - L_c),

  which bounds Ldot_TO and hence the apex (:func:`max_apex_height`). With a
  total leg force limit (``WslipParams.has_total_leg_force_limit``: the whole
  leg force K (L0 - L + u_L) <= F_tot(L)) the force along the leg
  is at most min(F + K (L0 - L), F_tot(L)) at each L, and the bound is the work

      1/2 m_b Ldot^2 <= int_{L_c}^{L_TO} (min(F + K (L0 - L), F_tot(L)) - m_b g) dL

  (:func:`leg_work`, exact: the integrand is piecewise affine). Either way it
  is a necessary condition only: a request below it can still fail in the
  planner (shorter horizon, the planner's own force margin, the tilt
  coupling); the plan's diagnostics then name the binding limit.
  From L = 0.6 m at rest, the paper's 3.42 m/s at L0 = 0.79 m needs a crouch
  to L_c <= 0.47 m. The error names the total limit in its message when it is
  active; ``limit`` is "leg_force" in both cases.
- wheel torque (only if a horizon is given): the ground's horizontal force is
  tau_w / r (first row of eq. eom_wslip), so the CoM speed can change by at
  most T wheel_torque_max / (r M) over the horizon T.

Landing: steady forward motion at the commanded speed and standing leg
length, theta = 0, all rates and accelerations 0; it is infeasible if holding
the leg there takes more than leg_force_max (actuator part) or, if active, a
total leg force m_b g above F_tot(L_stand).
"""

# No ``from __future__ import annotations``: pydrake's yaml_load_typed reads the
# config dataclasses' field types, which must not be strings.

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from wslip_drake.config_loader import bounded
from wslip_drake.wslip.model import WslipParams, apex_height
from wslip_drake.wslip.plans import PlanKind, StanceTarget

__all__ = [
    "InfeasibleTargetError",
    "TakeoffRule",
    "TakeoffState",
    "takeoff_apex_height",
    "leg_work",
    "max_takeoff_leg_rate",
    "max_apex_height",
    "crouch_needed",
    "takeoff_state",
    "takeoff_target",
    "landing_target",
]


class InfeasibleTargetError(ValueError):
    """A requested target is beyond what the limits allow.

    ``limit`` names it ("leg_force", "wheel_torque", "apex_below_takeoff");
    ``max_feasible_apex`` is the largest feasible apex [m] when relevant.
    """

    def __init__(self, message: str, limit: str, max_feasible_apex: float | None = None):
        super().__init__(message)
        self.limit = limit
        self.max_feasible_apex = max_feasible_apex


@dataclass
class TakeoffRule:
    """How a take-off state is chosen from an apex/speed request."""

    # Take-off leg length L_TO [m]; None means the spring rest length L0 (paper: 0.79).
    L: float | None = None
    # Take-off leg angle theta_TO [deg] (paper: 5).
    theta_deg: float = bounded(5.0, -60.0, 60.0)
    # Take-off leg-angle rate [deg/s] (paper: -9.91).
    thetad_deg_s: float = bounded(-9.91, -500.0, 500.0)
    # Terminal leg-length acceleration Lddot_TO [m/s^2].
    Ldd: float = bounded(0.0, -100.0, 100.0)
    # Terminal leg-angle acceleration [rad/s^2].
    thetadd: float = bounded(0.0, -100.0, 100.0)
    # Terminal wheel acceleration vdot_T [m/s^2].
    vd: float = bounded(0.0, -100.0, 100.0)
    # Deepest crouch the energy bound allows [m] (StancePlannerConfig.min_leg_length).
    min_leg_length: float = bounded(0.42, 0.0, 2.0, lo_open=True)


@dataclass(frozen=True)
class TakeoffState:
    """A take-off state and the flight it gives."""

    # Leg length [m].
    L: float
    # Leg-length rate [m/s].
    Ld: float
    # Leg-length acceleration [m/s^2].
    Ldd: float
    # Leg angle [rad].
    theta: float
    # Leg-angle rate [rad/s].
    thetad: float
    # Leg-angle acceleration [rad/s^2].
    thetadd: float
    # Wheel-axle speed v_T [m/s].
    v: float
    # Wheel-axle acceleration [m/s^2].
    vd: float
    # CoM horizontal speed at take-off [m/s] (the requested forward speed).
    com_speed: float
    # CoM height above the ground at take-off [m].
    com_height: float
    # CoM vertical speed at take-off [m/s].
    com_vz: float
    # CoM apex height above the ground [m].
    apex: float

    def target(self, t_end: float) -> StanceTarget:
        """The take-off :class:`StanceTarget` reached at absolute time ``t_end``."""
        return StanceTarget(kind=PlanKind.TAKEOFF, t_end=float(t_end), L=self.L, Ld=self.Ld,
                            Ldd=self.Ldd, theta=self.theta, thetad=self.thetad,
                            thetadd=self.thetadd, v=self.v, vd=self.vd)


def _com_arm(p: WslipParams, L: float) -> tuple[float, float]:
    """The CoM's distance from the wheel point W along the leg, d(L) = (m_b L +
    m_w h(L)) / M (h: ``wheel_mass_height_knots``, 0 for the template's m_w at
    W), and dd/dL."""
    h, dh = p.wheel_mass_height(L)
    return (p.m_b * L + p.m_w * h) / p.M, (p.m_b + p.m_w * dh) / p.M


def takeoff_com_height(p: WslipParams, L: float, th: float) -> float:
    """The take-off CoM height above flat ground [m]: r + d(L) cos(theta)."""
    return p.wheel_radius + _com_arm(p, L)[0] * math.cos(th)


def template_com_vz(p: WslipParams, L, Ld, th, thd, wheel_vz=0.0) -> float:
    """The plan's CoM vertical speed [m/s] with the base at L from the wheel
    point W at the angle theta, W rising at ``wheel_vz``: d/dt of d(L) cos(theta)
    (the template's (m_b v_C + m_w v_W) / M when m_w sits at W)."""
    d, dd = _com_arm(p, L)
    return wheel_vz + dd * Ld * math.cos(th) - d * math.sin(th) * thd


def takeoff_apex_height(p: WslipParams, L: float, Ld: float, theta: float,
                        thetad: float) -> float:
    """CoM apex above the ground after taking off from flat ground in this state."""
    cz = takeoff_com_height(p, L, theta)
    czd = template_com_vz(p, L, Ld, theta, thetad)
    return apex_height(p, cz, czd) if czd > 0 else cz


def leg_work(p: WslipParams, L_from: float, L_to: float) -> float:
    """Most work [J] the leg can do on m_b from L_from to L_to >= L_from, less gravity.

    int_{L_from}^{L_to} (min(leg_force_max + K (L0 - L), F_tot(L)) - m_b g) dL, the
    F_tot term only if the params have a total leg force limit (module docstring).
    Between F_tot's knots both terms are affine, so the integral is exact: split
    at the knots and where the two cross, then midpoint rule on each affine piece.
    """
    if L_to <= L_from:
        return 0.0
    F, K, L0 = p.leg_force_max, p.K, p.L0
    if not p.has_total_leg_force_limit:
        return (0.5 * K * ((L0 - L_from) ** 2 - (L0 - L_to) ** 2)
                + (F - p.m_b * p.g) * (L_to - L_from))
    inner = [L for L, _ in p.total_leg_force_knots if L_from < L < L_to]
    knots = [L_from, *inner, L_to]
    work = 0.0
    for a, b in zip(knots[:-1], knots[1:], strict=True):
        # On [a, b]: F + K (L0 - L) against F_tot(a) + S (L - a).
        (f_a,), (S,) = p.total_leg_force_tangent(a)
        pieces = [a, b]
        if K + S != 0.0:
            cross = a + (F + K * (L0 - a) - f_a) / (K + S)
            if a < cross < b:
                pieces.insert(1, cross)
        for c, d in zip(pieces[:-1], pieces[1:], strict=True):
            mid = 0.5 * (c + d)
            force = min(F + K * (L0 - mid), f_a + S * (mid - a))
            work += (force - p.m_b * p.g) * (d - c)
    return work


def max_takeoff_leg_rate(p: WslipParams, L_to: float, L_crouch: float) -> float:
    """Energy bound on Ldot at L_to after a crouch to L_crouch (module docstring)."""
    if L_crouch >= L_to:
        return 0.0
    work = leg_work(p, L_crouch, L_to)
    return math.sqrt(2.0 * work / p.m_b) if work > 0 else 0.0


def crouch_needed(p: WslipParams, L_to: float, Ld_to: float) -> float:
    """The shallowest crouch L_c (from rest) from which the energy bound reaches Ld_to.

    Raises ValueError if no crouch to a positive length reaches it (only
    possible with a total leg force limit).
    """
    energy = 0.5 * p.m_b * Ld_to**2
    if not p.has_total_leg_force_limit:
        # K/2 d^2 + (F - m_b g - K (L0 - L_to)) d = 1/2 m_b Ld^2 with d = L_to - L_c.
        a = 0.5 * p.K
        b = p.leg_force_max - p.m_b * p.g + p.K * (p.L0 - L_to)
        c = -energy
        d = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
        return L_to - d
    # The shallowest root of leg_work(L_c, L_to) = energy: scan down from L_to, refine.
    grid = np.linspace(L_to, 1e-3 * L_to, 2001)
    excess = [leg_work(p, L_c, L_to) - energy for L_c in grid]
    for i in range(1, grid.size):
        if excess[i] >= 0.0:
            return float(brentq(lambda L_c: leg_work(p, L_c, L_to) - energy,
                                grid[i], grid[i - 1], xtol=1e-12))
    raise ValueError(f"no crouch reaches Ldot = {Ld_to:.3f} m/s at L = {L_to:.3f} m under "
                     "the leg force limits")


def _rule_values(p: WslipParams, rule: TakeoffRule | None):
    rule = rule if rule is not None else TakeoffRule()
    L = p.L0 if rule.L is None else float(rule.L)
    return rule, L, math.radians(rule.theta_deg), math.radians(rule.thetad_deg_s)


def max_apex_height(p: WslipParams, rule: TakeoffRule | None = None) -> float:
    """Largest CoM apex [m] the leg-force energy bound allows under ``rule``."""
    rule, L, th, thd = _rule_values(p, rule)
    return takeoff_apex_height(p, L, max_takeoff_leg_rate(p, L, rule.min_leg_length), th, thd)


def takeoff_state(p: WslipParams, apex: float, speed: float, rule: TakeoffRule | None = None,
                  *, horizon: float | None = None,
                  initial_com_speed: float = 0.0) -> TakeoffState:
    """Take-off state for a CoM apex ``apex`` above the ground and CoM speed ``speed``.

    Raises InfeasibleTargetError if the apex is below the take-off CoM height
    or above :func:`max_apex_height`, or (with ``horizon``) if the speed change
    from ``initial_com_speed`` needs more than the wheel torque limit.
    """
    rule, L, th, thd = _rule_values(p, rule)
    d, dd = _com_arm(p, L)
    cz = takeoff_com_height(p, L, th)
    if not apex > cz:
        raise InfeasibleTargetError(
            f"apex {apex:.3f} m is not above the take-off CoM height {cz:.3f} m",
            limit="apex_below_takeoff")
    max_apex = max_apex_height(p, rule)
    if apex > max_apex:
        total = (f" and {p.describe_total_leg_force_limit()}"
                 if p.has_total_leg_force_limit else "")
        raise InfeasibleTargetError(
            f"apex {apex:.3f} m needs more than the leg force limit "
            f"{p.leg_force_max:g} N{total} allows (energy bound with a crouch to "
            f"{rule.min_leg_length:.2f} m); the largest feasible apex is {max_apex:.3f} m",
            limit="leg_force", max_feasible_apex=max_apex)
    if horizon is not None:
        dv_max = horizon * p.wheel_torque_max / (p.wheel_radius * p.M)
        if abs(speed - initial_com_speed) > dv_max:
            raise InfeasibleTargetError(
                f"changing the CoM speed from {initial_com_speed:.2f} to {speed:.2f} m/s in "
                f"{horizon:.2f} s needs more than the wheel torque limit "
                f"{p.wheel_torque_max:g} N m (at most {dv_max:.2f} m/s)",
                limit="wheel_torque", max_feasible_apex=max_apex)
    czd = math.sqrt(2.0 * p.g * (apex - cz))
    Ld = (czd + d * math.sin(th) * thd) / (dd * math.cos(th))
    v = speed - (dd * Ld * math.sin(th) + d * math.cos(th) * thd)
    return TakeoffState(L=L, Ld=Ld, Ldd=rule.Ldd, theta=th, thetad=thd, thetadd=rule.thetadd,
                        v=v, vd=rule.vd, com_speed=float(speed), com_height=cz, com_vz=czd,
                        apex=float(apex))


def takeoff_target(p: WslipParams, apex: float, speed: float, t_end: float,
                   rule: TakeoffRule | None = None, **kwargs) -> StanceTarget:
    """:func:`takeoff_state` as a TAKEOFF :class:`StanceTarget` ending at ``t_end``."""
    return takeoff_state(p, apex, speed, rule, **kwargs).target(t_end)


def landing_target(p: WslipParams, speed: float, t_end: float,
                   L_stand: float | None = None) -> StanceTarget:
    """LANDING target: roll at ``speed`` with the leg at ``L_stand`` (default L0), upright.

    Raises InfeasibleTargetError if holding L_stand statically needs more than
    the leg force limit (|m_b g - K (L0 - L_stand)| > leg_force_max) or, if
    active, the total leg force limit (m_b g > F_tot(L_stand)).
    """
    L = p.L0 if L_stand is None else float(L_stand)
    hold = p.m_b * p.g - p.K * (p.L0 - L)
    if abs(hold) > p.leg_force_max:
        raise InfeasibleTargetError(
            f"standing at L = {L:.3f} m needs an actuator force of {hold:.1f} N, beyond the "
            f"leg force limit {p.leg_force_max:g} N", limit="leg_force")
    if p.m_b * p.g > p.total_leg_force_limit(L):
        raise InfeasibleTargetError(
            f"standing at L = {L:.3f} m needs a total leg force of {p.m_b * p.g:.1f} N, beyond "
            f"the total leg force limit F_tot(L) = {p.total_leg_force_limit(L):.1f} N",
            limit="leg_force")
    return StanceTarget(kind=PlanKind.LANDING, t_end=float(t_end), L=L, v=float(speed))


@dataclass
class ReachableTakeoff:
    """The take-off target a jump aims at: the request, or the stance
    planner's reach from the jump start when the request is beyond it."""

    # The TAKEOFF target (absolute time).
    target: StanceTarget
    # The W-SLIP apex the target aims at [m].
    template_apex: float
    # None, or the limit that capped the request ("leg_force", "wheel_torque",
    # "normal_force" or "planner").
    capped_by: str | None = None


def reachable_takeoff_target(p: WslipParams, planner, template_apex: float, speed: float,
                             t_end: float, rule: TakeoffRule, *, horizon: float,
                             t_start: float, start_state) -> ReachableTakeoff:
    """The take-off target for ``template_apex``, capped at ``planner``'s reach.

    Raises InfeasibleTargetError if the apex is beyond the energy bound
    (:func:`takeoff_state`). That bound is only necessary: a request within
    it that the stance planner (``planner.plan(t_start, start_state,
    target)``) cannot reach from ``start_state`` is lowered, by bisection to
    1 mm between 1 cm above the take-off CoM height and the request, then 5
    mm below the reach for the approach's small tilt and speed errors at the
    jump start. Beyond the reach every take-off plan fails, and following a
    failed plan crouches into the knee stop.
    """
    def target(apex: float) -> StanceTarget:
        return takeoff_target(p, apex, speed, t_end, rule, horizon=horizon,
                              initial_com_speed=speed)

    def attempt(apex: float):
        return planner.plan(t_start, start_state, target(apex)).diagnostics

    requested = target(template_apex)  # raises beyond the energy bound
    first = attempt(template_apex)
    if first.success:
        return ReachableTakeoff(target=requested, template_apex=template_apex)
    low = takeoff_com_height(p, p.L0, 0.0) + 0.01
    high = template_apex
    while high - low > 1e-3:
        mid = 0.5 * (low + high)
        low, high = (mid, high) if attempt(mid).success else (low, mid)
    aim = low - 5e-3
    return ReachableTakeoff(target=target(aim), template_apex=aim,
                            capped_by=first.binding_limit or "planner")
