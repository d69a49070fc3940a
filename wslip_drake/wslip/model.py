"""The wheeled spring-loaded inverted pendulum (W-SLIP) template model.

Paper, Section III-A. Configuration q = (x, L, theta): the wheel axle's
horizontal position, the leg length (axle to point-mass base) and the leg
angle from the vertical, positive when the base is ahead of the axle. The
base sits at (x + L sin(theta), z + L cos(theta)) with the axle at height z
above the ground (z = r in stance on flat ground). All heights in this project
are above the ground; the paper's c_z is measured from the axle (NOTES.md), so
its c_z equals ours minus r. Inputs u = (tau_w, dL): wheel torque and the leg
actuator's displacement, which adds K*dL along the leg.

Leg force limits: |K dL| <= leg_force_max bounds the actuator part (the
template's spring acts on top of it, eq. dlref); optionally, for a robot whose
spring is virtual, the whole force along the leg is bounded by a function of
the leg length, |K (L0 - L + dL)| <= F_tot(L)
(:meth:`WslipParams.total_leg_force_limit`): sampled at knots
(``total_leg_force_knots``, linear between them; the robot's convex curve),
or affine (``total_leg_force_at_L0`` > 0 and ``total_leg_force_slope``).

Everything here is plain numpy on scalars or arrays; no Drake systems.
"""


import math
from dataclasses import dataclass, field

import numpy as np

from wslip_drake.config_loader import ConfigError, bounded


@dataclass
class WslipParams:
    """W-SLIP parameters (paper Sec. VI-B unless noted)."""

    # Lumped floating-base mass m_b [kg] (paper: 9.5 kg).
    m_b: float = bounded(9.5, 0.0, None, lo_open=True)
    # Lumped wheel mass m_w [kg] (paper: 3.2 kg).
    m_w: float = bounded(3.2, 0.0, None, lo_open=True)
    # Wheel radius r [m]; the paper's 1 m apex example implies about 0.08 m.
    wheel_radius: float = bounded(0.08, 0.0, 0.5, lo_open=True)
    # Spring rest length L0 [m] (paper: 0.79 m).
    L0: float = bounded(0.79, 0.0, None, lo_open=True)
    # Spring stiffness K [N/m] (paper: 418 N/m).
    K: float = bounded(418.0, 0.0, None, lo_open=True)
    # Gravity g [m/s^2].
    g: float = bounded(9.81, 0.0, None, lo_open=True)
    # Wheel torque limit |tau_w| [N m] (RoA study: 12 N m).
    wheel_torque_max: float = bounded(12.0, 0.0, None, lo_open=True)
    # Actuator force limit |K u_L| [N] (RoA study: 200 N); the spring's own
    # K (L0 - L) acts on top of it, eq. (dlref).
    leg_force_max: float = bounded(200.0, 0.0, None, lo_open=True)
    # Total leg force limit F_tot(L0) [N] on spring plus actuator, for a virtual spring whose
    # force the robot's joints carry; 0 = no such limit (the paper's model) (docs/design.md).
    total_leg_force_at_L0: float = bounded(0.0, 0.0, None)
    # Slope of F_tot(L) in L [N/m] (only used if total_leg_force_at_L0 > 0).
    total_leg_force_slope: float = bounded(0.0, None, None)
    # F_tot(L) sampled instead: (L [m], F [N]) pairs, L increasing, linear between them and
    # held beyond the ends; replaces the affine form when given (robot_wslip.py).
    total_leg_force_knots: list[list[float]] = field(default_factory=list)
    # Where the robot's m_w sits: its CoM's height h(L) [m] above the wheel point along the
    # leg, as (L, h) pairs (linear between them, held beyond); empty = at the wheel point
    # (the template's). Only the take-off targets' CoM uses it (targets.py, robot_wslip.py).
    wheel_mass_height_knots: list[list[float]] = field(default_factory=list)

    @property
    def M(self) -> float:
        """Total mass m_b + m_w [kg]."""
        return self.m_b + self.m_w

    @property
    def u_L_max(self) -> float:
        """Bound on the actuator displacement, |u_L| <= F / K [m]."""
        return self.leg_force_max / self.K

    @property
    def has_total_leg_force_limit(self) -> bool:
        """True if the leg-length-dependent total leg force limit is active."""
        return bool(self.total_leg_force_knots) or self.total_leg_force_at_L0 > 0.0

    def _knots(self) -> tuple[np.ndarray, np.ndarray]:
        k = np.asarray(self.total_leg_force_knots, dtype=float)
        return k[:, 0], k[:, 1]

    def wheel_mass_height(self, L) -> tuple[float, float]:
        """(h(L), dh/dL) of ``wheel_mass_height_knots`` at a scalar L ((0, 0) without)."""
        if not self.wheel_mass_height_knots:
            return 0.0, 0.0
        value, slope = _piecewise_linear(self.wheel_mass_height_knots, L)
        return float(value[0]), float(slope[0])

    def total_leg_force_limit(self, L):
        """F_tot(L) [N], the bound on |K (L0 - L + u_L)|; inf where there is none.

        Works elementwise on arrays (an array in, an array out).
        """
        L = np.asarray(L, dtype=float)
        if not self.has_total_leg_force_limit:
            out = np.full(L.shape, np.inf)
        elif self.total_leg_force_knots:
            out = np.interp(L, *self._knots())
        else:
            out = self.total_leg_force_at_L0 + self.total_leg_force_slope * (L - self.L0)
        return float(out) if out.ndim == 0 else out

    def total_leg_force_tangent(self, L):
        """(F_tot(L), dF_tot/dL) at each L: the line of F_tot's piece there
        (the affine limit's own line; a knot's right-hand piece)."""
        L = np.atleast_1d(np.asarray(L, dtype=float))
        if not self.total_leg_force_knots:
            return (self.total_leg_force_limit(L),
                    np.full(L.shape, float(self.total_leg_force_slope)))
        return _piecewise_linear(self.total_leg_force_knots, L)

    def describe_total_leg_force_limit(self) -> str:
        """The total leg force limit in words, for messages ("" without one)."""
        if not self.has_total_leg_force_limit:
            return ""
        if self.total_leg_force_knots:
            xs, fs = self._knots()
            at = [x for x in (xs[0], min(self.L0, xs[-1])) if xs[0] <= x <= xs[-1]]
            values = ", ".join(f"{self.total_leg_force_limit(x):.1f} N at L = {x:.2f} m"
                               for x in at)
            return f"the total leg force limit F_tot(L) ({values})"
        return (f"the total leg force limit F_tot(L) = {self.total_leg_force_at_L0:g} N "
                f"{self.total_leg_force_slope:+g} N/m (L - L0)")

    def validate(self, path: str = "") -> None:
        """The knots: (L, F) pairs with L increasing and F positive; (L, h)
        pairs with L increasing."""
        prefix = f"{path}." if path else ""
        heights = self.wheel_mass_height_knots
        if heights and (any(len(k) != 2 for k in heights)
                        or not np.all(np.diff(np.asarray(heights)[:, 0]) > 0.0)):
            raise ConfigError(f"{prefix}wheel_mass_height_knots: each knot is [L, h], L "
                              "increasing")
        knots = self.total_leg_force_knots
        if not knots:
            return
        if any(len(k) != 2 for k in knots):
            raise ConfigError(f"{prefix}total_leg_force_knots: each knot is [L, F]")
        xs, fs = self._knots()
        if not (np.all(np.diff(xs) > 0.0) and np.all(fs > 0.0)):
            raise ConfigError(f"{prefix}total_leg_force_knots: needs increasing L and "
                              "positive F")

    def total_leg_force(self, L, u_L):
        """The whole force along the leg, K (L0 - L + u_L) [N] (spring + actuator)."""
        return self.K * (self.L0 - np.asarray(L, dtype=float) + np.asarray(u_L, dtype=float))


def _piecewise_linear(knots, L) -> tuple[np.ndarray, np.ndarray]:
    """The linear interpolant of (x, y) ``knots`` (held beyond the ends) at each
    L, and its slope there (a knot's right-hand piece; 0 beyond the ends)."""
    k = np.asarray(knots, dtype=float)
    xs, ys = k[:, 0], k[:, 1]
    L = np.atleast_1d(np.asarray(L, dtype=float))
    slopes = np.append(np.diff(ys) / np.diff(xs), 0.0)
    piece = np.clip(np.searchsorted(xs, L, side="right") - 1, 0, xs.size - 1)
    return np.interp(L, xs, ys), np.where(L < xs[0], 0.0, slopes[piece])


# ---------------------------------------------------------------------------
# Stance dynamics, eq. (eom_wslip): H(q) qdd + C(q, qd) = B u.


def mass_matrix(p: WslipParams, q) -> np.ndarray:
    """H(q) of eq. (eom_wslip); q = (x, L, theta)."""
    _, L, th = q
    s, c = math.sin(th), math.cos(th)
    return np.array(
        [
            [p.m_b + p.m_w, p.m_b * s, p.m_b * L * c],
            [p.m_b * s, p.m_b, 0.0],
            [p.m_b * L * c, 0.0, p.m_b * L * L],
        ]
    )


def bias(p: WslipParams, q, qd) -> np.ndarray:
    """C(q, qd) of eq. (eom_wslip): Coriolis, centripetal, gravity, spring."""
    _, L, th = q
    _, Ld, thd = qd
    s, c = math.sin(th), math.cos(th)
    return np.array(
        [
            2 * p.m_b * Ld * thd * c - p.m_b * L * thd**2 * s,
            -p.m_b * L * thd**2 + p.m_b * p.g * c - p.K * (p.L0 - L),
            2 * p.m_b * L * Ld * thd - p.m_b * p.g * L * s,
        ]
    )


def input_matrix(p: WslipParams) -> np.ndarray:
    """B of eq. (eom_wslip); u = (tau_w, dL)."""
    return np.array([[1.0 / p.wheel_radius, 0.0], [0.0, p.K], [-1.0, 0.0]])


def stance_accelerations(p: WslipParams, q, qd, u) -> np.ndarray:
    """qdd = H^-1 (B u - C) for the full stance model."""
    return np.linalg.solve(mass_matrix(p, q), input_matrix(p) @ np.asarray(u) - bias(p, q, qd))


def wheel_torque(p: WslipParams, L, th, Ld, thd, Ldd, thdd, xdd):
    """First row of eq. (eom_wslip) solved for tau_w (paper, Sec. III-B-1)."""
    s, c = np.sin(th), np.cos(th)
    return p.wheel_radius * (
        p.M * xdd + p.m_b * (s * (Ldd - L * thd**2) + c * (L * thdd + 2 * Ld * thd))
    )


# ---------------------------------------------------------------------------
# Reduced, fully actuated model, eq. (eom_rd_model), in qh = (L, theta) with
# inputs uh = (u_x, u_L) = (xdd, dL).


def reduced_mass_matrix(p: WslipParams, qh) -> np.ndarray:
    L, th = qh
    s, c = math.sin(th), math.cos(th)
    r = p.wheel_radius
    return np.array([[p.m_b, 0.0], [r * p.m_b * s, p.m_b * L * L + r * p.m_b * L * c]])


def reduced_bias(p: WslipParams, qh, qhd) -> np.ndarray:
    L, th = qh
    Ld, thd = qhd
    s, c = math.sin(th), math.cos(th)
    r = p.wheel_radius
    return np.array(
        [
            -p.m_b * L * thd**2 + p.m_b * p.g * c - p.K * (p.L0 - L),
            2 * p.m_b * (L + r * c) * Ld * thd - p.m_b * L * s * (p.g + r * thd**2),
        ]
    )


def reduced_input_matrix(p: WslipParams, qh) -> np.ndarray:
    L, th = qh
    s, c = math.sin(th), math.cos(th)
    return np.array([[-p.m_b * s, p.K], [-p.m_b * L * c - p.wheel_radius * p.M, 0.0]])


def reduced_accelerations(p: WslipParams, qh, qhd, uh) -> np.ndarray:
    """(Ldd, thdd) of eq. (eom_rd_model) under uh = (u_x, u_L)."""
    rhs = reduced_input_matrix(p, qh) @ np.asarray(uh) - reduced_bias(p, qh, qhd)
    return np.linalg.solve(reduced_mass_matrix(p, qh), rhs)


def inputs_from_flat_outputs(p: WslipParams, L, Ld, Ldd, th, thd, thdd):
    """Flat outputs (L, theta and two derivatives) -> (u_x, u_L, tau_w).

    Solves eq. (eom_rd_model) for uh = (u_x, u_L); the input matrix is
    invertible for |theta| < 90 deg (det = K (m_b L cos th + r M)). Then
    tau_w follows from the first row of eq. (eom_wslip) with xdd = u_x, and
    the actuator displacement is dL = u_L. Works elementwise on arrays.
    """
    L, Ld, Ldd, th, thd, thdd = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (L, Ld, Ldd, th, thd, thdd))
    )
    s, c = np.sin(th), np.cos(th)
    r, m_b, M = p.wheel_radius, p.m_b, p.M
    # Row 2: r m_b s Ldd + (m_b L^2 + r m_b L c) thdd + b2 = -(m_b L c + r M) u_x
    b2 = 2 * m_b * (L + r * c) * Ld * thd - m_b * L * s * (p.g + r * thd**2)
    u_x = -(r * m_b * s * Ldd + (m_b * L**2 + r * m_b * L * c) * thdd + b2) / (m_b * L * c + r * M)
    # Row 1: m_b Ldd + b1 = -m_b s u_x + K u_L
    b1 = -m_b * L * thd**2 + m_b * p.g * c - p.K * (p.L0 - L)
    u_L = (m_b * Ldd + b1 + m_b * s * u_x) / p.K
    tau_w = wheel_torque(p, L, th, Ld, thd, Ldd, thdd, u_x)
    return u_x, u_L, tau_w


# ---------------------------------------------------------------------------
# Flight quantities (paper Sec. IV).


def com(p: WslipParams, x, z, L, th):
    """Whole W-SLIP CoM (c_x, c_z); z is the axle height above the ground."""
    a = p.m_b / p.M
    return x + a * L * np.sin(th), z + a * L * np.cos(th)


def com_velocity(p: WslipParams, xd, zd, L, th, Ld, thd):
    """CoM velocity (c_x dot, c_z dot)."""
    a = p.m_b / p.M
    s, c = np.sin(th), np.cos(th)
    return xd + a * (Ld * s + L * c * thd), zd + a * (Ld * c - L * s * thd)


def leg_inertia(p: WslipParams, L):
    """I = m_b m_w / (m_b + m_w) L^2, the W-SLIP's inertia about its CoM."""
    return p.m_b * p.m_w / p.M * L**2


def angular_momentum(p: WslipParams, L, thd):
    """Angular momentum about the CoM in flight, I * thetadot (conserved)."""
    return leg_inertia(p, L) * thd


def apex_height(p: WslipParams, cz0: float, czd0: float) -> float:
    """Ballistic apex of the CoM (same reference as cz0)."""
    return cz0 + czd0**2 / (2 * p.g)


def flight_time(p: WslipParams, cz0, czd0, L_td, th_td, ground_height=0.0) -> float:
    """T_f of Sec. IV: time until the CoM comes down to ground_height + r +
    m_b/M L_td cos(th_td), i.e. the wheel touches terrain of height
    ``ground_height`` (under the landing point). cz0 is above the take-off ground.

    Raises ValueError if the CoM never gets that low/high (no real root).
    """
    a = p.m_b / p.M
    target = ground_height + p.wheel_radius + a * L_td * math.cos(th_td)
    disc = czd0**2 - 2 * p.g * (target - cz0)
    if disc < 0:
        raise ValueError(
            f"flight_time: the CoM apex {apex_height(p, cz0, czd0):.3f} m is below the "
            f"touchdown CoM height {target:.3f} m"
        )
    return (czd0 + math.sqrt(disc)) / p.g
