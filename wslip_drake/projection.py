"""Projection of the Nezha plant state onto the template models' states.

The W-SLIP (paper Sec. III-A) and T-WIP (Sec. V) states are read off the full
multibody state in a *heading frame* H: origin at the world origin, x along
the torso's heading (its x axis projected on the ground, yaw psi), z up.

- wheel point W: the midpoint of the two wheel axles (wheel frame origins);
- m_b CoM C: the CoM of the links in :data:`~wslip_drake.station.M_B_BODIES`
  (torso + thighs), a mass-weighted sum of the bodies' CoMs;
- leg vector l = p_C - p_W, with components (l_x, l_y, l_z) in H.

Then x = p_W . h_x ("travel along the heading": for straight motion it is the
distance travelled), z = height of W above the terrain (0.08 m standing on
flat ground; the terrain's height when a terrain is given, flat otherwise),
L = |l|, theta = atan2(l_x, l_z) (positive when C is ahead of the axle).

Rates: Ldot and thetadot are the time derivatives of L and theta. Because H
turns with the heading, they use l's velocity relative to H,
d/dt(l_H) = R_WH^T (v_C - v_W) - psidot z x l_H, so a pure yaw of the robot
leaves them zero. xdot = v_W . h_x is the wheel point's forward speed: it
equals dx/dt while the heading is constant; it leaves out the term
psidot (p_W . h_y), which depends only on where the world origin is.
zdot = v_W,z - h'(x) v_W,x.
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, void
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem, ValueProducer

from wslip_drake.compiled import FLOAT, INDICES, MATRIX, OUT_VECTOR, VECTOR, FlatLayout
from wslip_drake.config_loader import bounded
from wslip_drake.leg_kinematics import (
    N_OUT,
    LegKinematics,
    heading,
    leg_kinematics_kernel,
    leg_views,
    with_torso_mass,
)
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    StationConfig,
    add_nezha,
    nezha_instance,
    standing_positions,
)
from wslip_drake.terrain import TerrainConfig, profile_height, profile_slope, segments_array

#: W-SLIP state in the heading frame; see the module docstring.
WslipState = namedview(
    "WslipState", ["x", "z", "L", "theta", "xdot", "zdot", "Ldot", "thetadot"]
)
#: T-WIP state: tilt = theta, tilt_rate = thetadot, forward_speed = wheel
#: point velocity along the heading, yaw_rate = yaw rate of the line through the two wheel
#: axles (equal to the torso's when the legs do not scissor).
TwipState = namedview("TwipState", ["tilt", "tilt_rate", "forward_speed", "yaw_rate"])
#: Whole-body CoM position and velocity in world.
ComState = namedview("ComState", ["x", "y", "z", "xdot", "ydot", "zdot"])

#: The cached vector of all outputs, one block per output port.
OUTPUTS = FlatLayout(
    ("wslip_state", len(WslipState.get_fields())),
    ("twip_state", len(TwipState.get_fields())),
    ("com_state", len(ComState.get_fields())),
    ("leg_lengths", 2),
    ("leg_length_rates", 2),
    ("heading", 1),
    ("wheel_heights", 2),
    ("wheel_rates", 2),
    ("wheel_slip", 2),
)
(_WSLIP, _TWIP, _COM, _LEG_LENGTHS, _LEG_RATES, _HEADING, _WHEEL_HEIGHTS, _WHEEL_RATES,
 _WHEEL_SLIP, _N_ALL) = OUTPUTS.offsets()


@njit(cache=True)
def _world_point(R, p_T, J_p, x, rows):
    """A point of the legs at p_T in T, with its Jacobian J_p (3 x 4) on the
    leg joint rates, in world: position, velocity, and its velocity relative
    to T (x, z). (Scalar arithmetic: no arrays allocated per call.)"""
    qb, vb = rows[0], rows[1]
    q0, q1, q2, q3 = x[rows[2]], x[rows[3]], x[rows[4]], x[rows[5]]
    wx, wy, wz, vx, vy, vz = x[vb:vb + 6]
    # u = J_p qdot_c, the velocity relative to T (in T); r = R p_T.
    ux = J_p[0, 0] * q0 + J_p[0, 1] * q1 + J_p[0, 2] * q2 + J_p[0, 3] * q3
    uy = J_p[1, 0] * q0 + J_p[1, 1] * q1 + J_p[1, 2] * q2 + J_p[1, 3] * q3
    uz = J_p[2, 0] * q0 + J_p[2, 1] * q1 + J_p[2, 2] * q2 + J_p[2, 3] * q3
    rx, ry, rz = _rotate(R, p_T[0], p_T[1], p_T[2])
    Rux, Ruy, Ruz = _rotate(R, ux, uy, uz)
    return (x[qb + 4] + rx, x[qb + 5] + ry, x[qb + 6] + rz,
            vx + wy * rz - wz * ry + Rux,
            vy + wz * rx - wx * rz + Ruy,
            vz + wx * ry - wy * rx + Ruz, ux, uz)


@njit(cache=True)
def _rotate(R, a, b, c):
    """R (a, b, c) as a tuple (no array allocated)."""
    return (R[0, 0] * a + R[0, 1] * b + R[0, 2] * c, R[1, 0] * a + R[1, 1] * b + R[1, 2] * c,
            R[2, 0] * a + R[2, 1] * b + R[2, 2] * c)


@njit(void(VECTOR, INDICES, VECTOR, INDICES, VECTOR, MATRIX, FLOAT, OUT_VECTOR, OUT_VECTOR),
      cache=True)
def _projection_kernel(x, leg_rows, leg_geometry, rows, hips, segments, radius, legs, out):
    """All outputs (:data:`OUTPUTS`) at the plant state ``x``; the module
    doc's formulas. ``legs``: scratch for the leg kinematics (N_OUT); rows:
    the state rows of the base pose and velocity, of the leg joint rates (4)
    and of the wheel joint rates (2); hips: the hip points' (x, z) in T,
    left then right; segments: the terrain profile (n, 4), or none (flat);
    radius: the wheels' radius [m].

    The closed-form leg kinematics give the points in the torso frame T and
    their rates relative to T (J qdot_c); a point at p_T moving with u_T
    relative to T is at p_WB + r in world, r = R p_T, and moves with
    v_WB + w x r + R u_T. Compiled (numba).
    """
    leg_kinematics_kernel(x, leg_rows, leg_geometry, legs)
    R, axle, axle_J, _, mb, mb_J, _, _, com, com_velocity, shank_spin = leg_views(legs)
    r00, r10, r20 = R[0, 0], R[1, 0], R[2, 0]
    qb, vb = rows[0], rows[1]
    wx, wy, wz = x[vb], x[vb + 1], x[vb + 2]
    plx, ply, plz, vlx, vly, vlz, ulx, ulz = _world_point(R, axle[0], axle_J[0], x, rows)
    prx, pry, prz, vrx, vry, vrz, urx, urz = _world_point(R, axle[1], axle_J[1], x, rows)
    pCx, pCy, pCz, vCx, vCy, vCz, _, _ = _world_point(R, mb, mb_J, x, rows)
    # Heading frame H from the torso's yaw.
    psi = heading(R)
    # d/dt R = [w]x R, its (0, 0) and (1, 0) entries.
    rdot00 = -wz * r10 + wy * r20
    rdot10 = wz * r00 - wx * r20
    psidot = (r00 * rdot10 - r10 * rdot00) / (r00 ** 2 + r10 ** 2)
    c, s = math.cos(psi), math.sin(psi)
    # Wheel point (the wheel frames' origins) and the m_b CoM.
    pWx, pWy, pWz = 0.5 * plx + 0.5 * prx, 0.5 * ply + 0.5 * pry, 0.5 * plz + 0.5 * prz
    vWx, vWy, vWz = 0.5 * vlx + 0.5 * vrx, 0.5 * vly + 0.5 * vry, 0.5 * vlz + 0.5 * vrz
    if segments.shape[0] == 0:
        height_l, height_r = plz, prz
        ground_z = ground_slope = 0.0
    else:
        height_l = plz - profile_height(segments, plx)
        height_r = prz - profile_height(segments, prx)
        ground_z, ground_slope = profile_height(segments, pWx), profile_slope(segments, pWx)
    # Yaw rate of the axle line (left axle minus right axle, on the ground
    # plane): the T-WIP's psidot. The torso's own yaw rate differs from it
    # transiently when a differential wheel torque scissors the legs, and
    # feeding that back destabilises the yaw loop.
    ax, ay = plx - prx, ply - pry
    axle_yaw_rate = (ax * (vly - vry) - ay * (vlx - vrx)) / (ax ** 2 + ay ** 2)
    # Leg vector in H (R_WH^T (p_C - p_W)) and its rate relative to H,
    # R_WH^T (v_C - v_W) - psidot z x leg, with z x (a, b, c) = (-b, a, 0).
    dx, dy, lz = pCx - pWx, pCy - pWy, pCz - pWz
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ex, ey, ldz = vCx - vWx, vCy - vWy, vCz - vWz
    ldx = c * ex + s * ey + psidot * ly
    ldy = -s * ex + c * ey - psidot * lx
    L = math.sqrt(lx * lx + ly * ly + lz * lz)
    rho2 = lx ** 2 + lz ** 2
    theta = math.atan2(lx, lz)
    thetadot = (lz * ldx - lx * ldz) / rho2
    xdot = vWx * c + vWy * s
    w = _WSLIP  # (x, z, L, theta, xdot, zdot, Ldot, thetadot)
    out[w], out[w + 1], out[w + 2], out[w + 3] = pWx * c + pWy * s, pWz - ground_z, L, theta
    out[w + 4], out[w + 5] = xdot, vWz - ground_slope * vWx
    out[w + 6], out[w + 7] = (lx * ldx + ly * ldy + lz * ldz) / L, thetadot
    out[_TWIP], out[_TWIP + 1], out[_TWIP + 2], out[_TWIP + 3] = (
        theta, thetadot, xdot, axle_yaw_rate)
    # The whole robot's CoM in world.
    r_com = _rotate(R, com[0], com[1], com[2])
    for i in range(3):
        out[_COM + i] = x[qb + 4 + i] + r_com[i]
        out[_COM + 3 + i] = com_velocity[i]
    # Hip axis (T's y axis through the hip joint) to wheel axle in T's x-z
    # plane (the thigh's: it turns about y), and its rate (the axle's
    # velocity relative to T, x and z).
    for i in range(2):
        p0 = axle[i, 0] - hips[2 * i]
        p2 = axle[i, 2] - hips[2 * i + 1]
        d = math.hypot(p0, p2)
        out[_LEG_LENGTHS + i] = d
        if i == 0:
            out[_LEG_RATES] = (p0 * ulx + p2 * ulz) / d
        else:
            out[_LEG_RATES + 1] = (p0 * urx + p2 * urz) / d
    out[_HEADING] = psi
    out[_WHEEL_HEIGHTS], out[_WHEEL_HEIGHTS + 1] = height_l, height_r
    out[_WHEEL_RATES], out[_WHEEL_RATES + 1] = x[rows[6]], x[rows[7]]
    # Slip: minus the forward velocity of the wheel's point below the axle
    # (axle - r z_W), r (w_wheel . y_H) - v_axle . x_H. The wheel turns with
    # the torso's w plus the hip, knee and wheel rates about T's y axis (the
    # shank spin less the torso's own spin about it).
    w_yT = R[0, 1] * wx + R[1, 1] * wy + R[2, 1] * wz
    w_yH, yT_yH = -s * wx + c * wy, -s * R[0, 1] + c * R[1, 1]
    for i in range(2):
        spin = w_yH + (shank_spin[i] - w_yT + x[rows[6 + i]]) * yT_yH
        v_axle = vlx * c + vly * s if i == 0 else vrx * c + vry * s
        out[_WHEEL_SLIP + i] = radius * spin - v_axle


class StateProjection(LeafSystem):
    """Maps the robot's plant state to W-SLIP, T-WIP and other reduced states.

    .. pydrake_system::

        name: StateProjection
        input_ports:
        - plant_state
        - torso_mass (optional)
        output_ports:
        - wslip_state
        - twip_state
        - com_state
        - leg_lengths
        - leg_length_rates
        - heading
        - wheel_heights
        - wheel_rates
        - wheel_slip

    - ``plant_state``: the robot's state, as the station's ``state`` port.
    - ``torso_mass`` (1): the torso's mass to use [kg] (an estimate, e.g. a
      payload's: :mod:`wslip_drake.payload`); unconnected: the plant's.
    - ``wslip_state`` (8): :data:`WslipState` (x, z, L, theta, xdot, zdot,
      Ldot, thetadot) [m, rad, m/s, rad/s].
    - ``twip_state`` (4): :data:`TwipState` (tilt, tilt_rate, forward_speed,
      yaw_rate).
    - ``com_state`` (6): :data:`ComState`, the whole robot's CoM in world.
    - ``leg_lengths`` (2): (left, right) distance from the hip axis to the
      wheel axle [m]; ``leg_length_rates`` (2) their time derivatives.
    - ``heading`` (1): the torso's yaw psi [rad] in (-pi, pi].
    - ``wheel_heights`` (2): (left, right) axle height above the terrain [m].
    - ``wheel_rates`` (2): (left, right) wheel joint rates [rad/s]
      (positive rolls forward).
    - ``wheel_slip`` (2): (left, right) slip speed [m/s]: minus the forward
      velocity (along the heading) of the wheel's material point r below its
      axle; zero when rolling without slip, positive when the wheel spins
      faster forward than it travels.

    All outputs are pure functions of ``plant_state``; they are computed
    together once per input value (a cache entry), from the closed-form leg
    kinematics (:mod:`wslip_drake.leg_kinematics`, checked against the plant),
    in one compiled kernel (``_projection_kernel``; :mod:`wslip_drake.compiled`).
    """

    def __init__(self, plant, terrain: TerrainConfig | StationConfig | None = None):
        """``plant`` is the station's (finalized) plant; ``terrain`` the
        ground used for z and the wheel heights (flat z = 0 if None)."""
        super().__init__()
        self._plant = plant
        self._terrain = terrain
        self._instance = nezha_instance(plant)
        self._base = plant.GetBodyByName(BASE_BODY, self._instance)
        self._wheel_joints = [plant.GetJointByName(n, self._instance) for n in WHEEL_JOINT_NAMES]
        # The closed-form leg kinematics (checked against this plant) and the
        # rows of the base pose, base velocity and leg joint rates in plant_state.
        self._legs = LegKinematics(plant)
        nq = plant.num_positions()
        self._base_rows = (self._base.floating_positions_start(),
                           nq + self._base.floating_velocities_start_in_v())
        self._leg_rate_rows = [nq + plant.GetJointByName(n, self._instance).velocity_start()
                               for n in LEG_JOINT_NAMES]
        # The ground profile (a function of the terrain config alone): (n, 4)
        # rows (x0, x1, z0, z1), none for the flat ground.
        self._segments = (np.zeros((0, 4)) if terrain is None
                          else segments_array(terrain).reshape(-1, 4))
        # Rows of the wheel joint rates in plant_state (q, v of the instance).
        v_index = plant.GetVelocitiesFromArray(
            self._instance, np.arange(plant.num_velocities(), dtype=float))
        self._wheel_rate_rows = [
            plant.num_positions(self._instance)
            + int(np.flatnonzero(v_index == j.velocity_start())[0]) for j in self._wheel_joints]
        # The kernel's rows (base pose, base velocity, leg rates, wheel rates)
        # and the hip points' (x, z) in T (left, right).
        self._rows = np.array([*self._base_rows, *self._leg_rate_rows, *self._wheel_rate_rows],
                              dtype=np.int64)
        self._hips = np.array([c for hx, _, hz in self._legs.hips for c in (hx, hz)])

        n_state = plant.num_multibody_states(self._instance)
        self._plant_state = self.DeclareVectorInputPort("plant_state", n_state)
        self._torso_mass = self.DeclareVectorInputPort("torso_mass", 1)
        ticket = {self.input_port_ticket(self._plant_state.get_index()),
                  self.input_port_ticket(self._torso_mass.get_index())}
        self._cache = self.DeclareCacheEntry(
            "all projected outputs",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(_N_ALL)),
                          calc=self._calc_all),
            ticket,
        )
        self._outputs = {}
        for name in OUTPUTS.names:
            self._outputs[name] = self.DeclareVectorOutputPort(
                name, OUTPUTS.shape(name)[0], self._make_output_calc(name),
                prerequisites_of_calc=ticket)

    def _make_output_calc(self, name: str):
        part = OUTPUTS.slice(name)

        def calc(context, output):
            output.SetFromVector(self._cache.Eval(context)[part])
        return calc

    # Port getters.
    def get_plant_state_input_port(self):
        return self._plant_state

    def get_torso_mass_input_port(self):
        return self._torso_mass

    def get_wslip_state_output_port(self):
        return self._outputs["wslip_state"]

    def get_twip_state_output_port(self):
        return self._outputs["twip_state"]

    def get_com_state_output_port(self):
        return self._outputs["com_state"]

    def get_leg_lengths_output_port(self):
        return self._outputs["leg_lengths"]

    def get_leg_length_rates_output_port(self):
        return self._outputs["leg_length_rates"]

    def get_heading_output_port(self):
        return self._outputs["heading"]

    def get_wheel_heights_output_port(self):
        return self._outputs["wheel_heights"]

    def get_wheel_rates_output_port(self):
        return self._outputs["wheel_rates"]

    def get_wheel_slip_output_port(self):
        return self._outputs["wheel_slip"]

    def _geometry(self, context) -> np.ndarray:
        """The leg geometry, with the ``torso_mass`` input's mass when it is
        connected and positive (an estimate)."""
        if not self._torso_mass.HasValue(context):
            return self._legs.geometry
        mass = float(self._torso_mass.Eval(context)[0])
        return with_torso_mass(self._legs.geometry, mass) if mass > 0.0 else self._legs.geometry

    def _calc_all(self, context, value) -> None:
        out = np.empty(_N_ALL)
        _projection_kernel(self._plant_state.Eval(context), self._legs.rows,
                           self._geometry(context), self._rows, self._hips, self._segments,
                           WHEEL_RADIUS, np.empty(N_OUT), out)
        value.set_value(out)


#: WheelLoadEstimator's lstsq cutoff, and (2x it) where its 2x2 closed form is used.
_LOAD_RCOND = 1e-2
_LOAD_RCOND_SAFE = 2e-2


def standing_leg_length(station: StationConfig | None = None) -> float:
    """The W-SLIP leg length L of the robot standing as in ``station``
    (:func:`~wslip_drake.station.standing_positions`)."""
    station = station or StationConfig()
    plant = MultibodyPlant(0.0)
    add_nezha(plant, model=station.model)
    plant.Finalize()
    projection = StateProjection(plant, station)
    context = projection.CreateDefaultContext()
    x0 = np.concatenate([standing_positions(plant, station), np.zeros(plant.num_velocities())])
    projection.GetInputPort("plant_state").FixValue(context, x0)
    return float(projection.GetOutputPort("wslip_state").Eval(context)[2])


class WheelLoadEstimator(LeafSystem):
    """Estimated ground load on the wheels from the hip and knee torques.

    .. pydrake_system::

        name: WheelLoadEstimator
        input_ports:
        - plant_state
        - actuation
        output_ports:
        - wheel_load

    A robot knows its joint torques, not its contact forces. Per leg, the
    statics tau_c + J^T F = 0 (J: the wheel axle's translational Jacobian in
    the torso frame w.r.t. that leg's hip and knee rates, its x and z rows)
    give the ground force F at the axle that the commanded torques hold; the
    output is the sum of both legs' F_z (torso frame, upward positive) [N].
    It neglects the legs' own weight and inertia (shanks and wheels, m_w),
    so it reads about m_b g standing, drops towards zero when the wheels
    leave the ground, and jumps at touchdown: the phase switcher's cue.
    ``actuation`` is the commanded 6-vector in the station's actuator order.
    """

    def __init__(self, plant):
        super().__init__()
        # The axles' Jacobians in the torso frame from the closed-form leg
        # kinematics (checked against this plant).
        self._legs = LegKinematics(plant)
        # Per leg: the actuation rows of its hip and knee.
        self._rows = [(ACTUATOR_NAMES.index(f"{side}_hip"), ACTUATOR_NAMES.index(f"{side}_knee"))
                      for side in ("left", "right")]
        n_state = plant.num_multibody_states(nezha_instance(plant))
        self._plant_state = self.DeclareVectorInputPort("plant_state", n_state)
        self._actuation = self.DeclareVectorInputPort("actuation", len(ACTUATOR_NAMES))
        self._load = self.DeclareVectorOutputPort(
            "wheel_load", BasicVector(1), self._calc_load,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_plant_state_input_port(self):
        return self._plant_state

    def get_actuation_input_port(self):
        return self._actuation

    def get_wheel_load_output_port(self):
        return self._load

    def _calc_load(self, context, output):
        legs = np.empty(N_OUT)
        leg_kinematics_kernel(self._plant_state.Eval(context), self._legs.rows,
                              self._legs.geometry, legs)
        J = leg_views(legs)[2]  # axle Jacobians (2, 3, 4) on the leg joint rates, in T
        u = self._actuation.Eval(context)
        load = 0.0
        for i, (hip, knee) in enumerate(self._rows):
            # J_leg: (x, z) rows, (hip, knee) columns; F solves J_leg^T F = -tau.
            a, b = float(J[i, 0, 2 * i]), float(J[i, 0, 2 * i + 1])
            c, d = float(J[i, 2, 2 * i]), float(J[i, 2, 2 * i + 1])
            # J_leg^T = [[a, c], [b, d]]; its singular values s1 >= s2 from
            # s1^2 + s2^2 = |J|_F^2 and s1 s2 = |det|.
            det = a * d - b * c
            sum2 = a * a + b * b + c * c + d * d
            s1 = math.sqrt(0.5 * (sum2 + math.sqrt(max(sum2 * sum2 - 4.0 * det * det, 0.0))))
            if s1 > 0.0 and abs(det) / s1 > _LOAD_RCOND_SAFE * s1:
                # Well inside lstsq's rcond: the exact solution (Cramer).
                t0, t1 = float(u[hip]), float(u[knee])
                load -= (a * t1 - b * t0) / det
            else:
                # Least squares: near a straight knee J_leg is singular and the
                # torque there says nothing about the load.
                J_leg = np.array([[a, b], [c, d]])
                F = -np.linalg.lstsq(J_leg.T, u[[hip, knee]], rcond=_LOAD_RCOND)[0]
                load += F[1]
        output.SetAtIndex(0, float(load))


@dataclass
class TiltFilterConfig:
    """The estimator's complementary filter on the tilt (:class:`TiltFilter`)."""

    # Weight alpha of the tilt measurement per tick, the rest from the integrated tilt rate
    # (1 = no filter): keeps tilt noise out of the stance planner's re-solves (docs/design.md).
    gain: float = bounded(0.1, 0.0, 1.0, lo_open=True)
    # Its period [s]: the controllers' 500 Hz.
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)


class TiltFilter(LeafSystem):
    """Complementary filter on the tilt of both template states.

    .. pydrake_system::

        name: TiltFilter
        input_ports:
        - wslip_state
        - twip_state
        output_ports:
        - wslip_state
        - twip_state

    The outputs are the inputs with the tilt (W-SLIP theta, T-WIP tilt)
    replaced by its estimate: every tick t_k the prediction by the tilt rate
    (trapezoid between the last tick's rate and this one's),
    p_k = est_{k-1} + (t_k - t_{k-1}) (rate_{k-1} + rate_k) / 2, is pulled
    towards the measurement, est_k = p_k + alpha (meas_k - p_k). The rates
    pass through: the gyro is the estimate of the rate. The output at t_k is
    est_k, computed from the input at t_k and the state of t_{k-1}, so the
    filter adds no sample of delay; the update stores it. A non-finite tilt
    or rate is passed on as measured (the safety check sees it) and the next
    finite one restarts the estimate from the measurement.

    Discrete state: (est, rate) of W-SLIP and T-WIP, the last tick's time,
    and a valid flag (0 until an estimate exists).
    """

    # (port, tilt index, rate index)
    _CHANNELS = (("wslip_state", WslipState.get_fields().index("theta"),
                  WslipState.get_fields().index("thetadot")),
                 ("twip_state", TwipState.get_fields().index("tilt"),
                  TwipState.get_fields().index("tilt_rate")))

    def __init__(self, config: TiltFilterConfig):
        super().__init__()
        self._alpha = float(config.gain)
        sizes = {"wslip_state": len(WslipState.get_fields()),
                 "twip_state": len(TwipState.get_fields())}
        self._inputs = [self.DeclareVectorInputPort(name, sizes[name])
                        for name, _, _ in self._CHANNELS]
        # (est_w, rate_w, est_t, rate_t, t_last, valid)
        self._xd = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update)
        self._outputs = []
        for i, (name, _, _) in enumerate(self._CHANNELS):
            self._outputs.append(self.DeclareVectorOutputPort(
                name, BasicVector(sizes[name]),
                lambda context, output, i=i: output.SetFromVector(self._filtered(context, i)),
                prerequisites_of_calc={self.xd_ticket(), self.time_ticket(),
                                       self.input_port_ticket(self._inputs[i].get_index())}))

    def get_wslip_state_input_port(self):
        return self._inputs[0]

    def get_twip_state_input_port(self):
        return self._inputs[1]

    def get_wslip_state_output_port(self):
        return self._outputs[0]

    def get_twip_state_output_port(self):
        return self._outputs[1]

    def _filtered(self, context, i: int) -> np.ndarray:
        """Channel i's output: the input with its tilt replaced by est_k."""
        _, k_tilt, k_rate = self._CHANNELS[i]
        x = self._inputs[i].Eval(context).copy()
        meas, rate = float(x[k_tilt]), float(x[k_rate])
        if not math.isfinite(meas + rate):
            return x  # passed on as measured
        s = context.get_discrete_state(self._xd).get_value()
        h = context.get_time() - float(s[4])
        if s[5] == 0.0:
            return x  # no estimate yet: the measurement
        if h <= 0.0:
            x[k_tilt] = s[2 * i]  # after this tick's update (e.g. a logger)
            return x
        predicted = float(s[2 * i]) + 0.5 * h * (float(s[2 * i + 1]) + rate)
        x[k_tilt] = predicted + self._alpha * (meas - predicted)
        return x

    def _update(self, context, discrete_state):
        # The outputs at t_k are est_k (cached if a consumer read them).
        new = np.empty(6)
        valid = True
        for i, (_, k_tilt, k_rate) in enumerate(self._CHANNELS):
            y = self._outputs[i].Eval(context)
            new[2 * i], new[2 * i + 1] = y[k_tilt], y[k_rate]
            valid = valid and math.isfinite(y[k_tilt] + y[k_rate])
        new[4] = context.get_time()
        new[5] = 1.0 if valid else 0.0
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)
        return EventStatus.Succeeded()
