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
flat ground; terrain_height when a terrain is given, flat otherwise),
L = |l|, theta = atan2(l_x, l_z) (positive when C is ahead of the axle).

Rates: Ldot and thetadot are the time derivatives of L and theta. Because H
turns with the heading, they use l's velocity relative to H,
d/dt(l_H) = R_WH^T (v_C - v_W) - psidot z x l_H, so a pure yaw of the robot
leaves them zero. xdot = v_W . h_x is the wheel point's forward speed: it
equals dx/dt while the heading is constant; it leaves out the term
psidot (p_W . h_y), which depends only on where the world origin is.
zdot = v_W,z - h'(x) v_W,x.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    M_B_BODIES,
    THIGH_BODIES,
    WHEEL_BODIES,
    WHEEL_JOINT_NAMES,
    StationConfig,
    TerrainConfig,
    nezha_instance,
    terrain_height,
    terrain_segments,
    terrain_slope,
)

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

# Layout of the cached vector of all outputs.
_OUTPUTS = (
    ("wslip_state", len(WslipState.get_fields())),
    ("twip_state", len(TwipState.get_fields())),
    ("com_state", len(ComState.get_fields())),
    ("leg_lengths", 2),
    ("leg_length_rates", 2),
    ("heading", 1),
    ("wheel_heights", 2),
    ("wheel_rates", 2),
)


def _slices():
    out, start = {}, 0
    for name, size in _OUTPUTS:
        out[name] = slice(start, start + size)
        start += size
    return out, start


_SLICES, _N_ALL = _slices()
# _calc_all writes this layout by index.
assert [(s.start, s.stop) for s in _SLICES.values()] == [
    (0, 8), (8, 12), (12, 18), (18, 20), (20, 22), (22, 23), (23, 25), (25, 27)]


def _height(segments, x: float) -> float:
    """station.terrain_height on the profile's ``terrain_segments``."""
    for x0, x1, z0, z1 in segments:
        if x < x1:
            if x1 == x0:
                return z0
            return z0 + (z1 - z0) * (max(x, x0) - x0) / (x1 - x0)
    return segments[-1][3]


def _slope(segments, x: float) -> float:
    """station.terrain_slope on the profile's ``terrain_segments``."""
    for x0, x1, z0, z1 in segments:
        if x < x1:
            return (z1 - z0) / (x1 - x0)
    return 0.0


class StateProjection(LeafSystem):
    """Maps the robot's plant state to W-SLIP, T-WIP and other reduced states.

    .. pydrake_system::

        name: StateProjection
        input_ports:
        - plant_state
        output_ports:
        - wslip_state
        - twip_state
        - com_state
        - leg_lengths
        - leg_length_rates
        - heading
        - wheel_heights
        - wheel_rates

    - ``plant_state``: the robot's state, as the station's ``state`` port.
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

    All outputs are pure functions of ``plant_state``; they are computed
    together once per input value (a cache entry) on a scratch plant
    Context, which is overwritten on every evaluation.
    """

    def __init__(self, plant, terrain: TerrainConfig | StationConfig | None = None):
        """``plant`` is the station's (finalized) plant; ``terrain`` the
        ground used for z and the wheel heights (flat z = 0 if None)."""
        super().__init__()
        self._plant = plant
        self._terrain = terrain
        self._instance = nezha_instance(plant)
        self._plant_context = plant.CreateDefaultContext()
        def body(name):
            return plant.GetBodyByName(name, self._instance)

        self._base = body(BASE_BODY)
        self._m_b_bodies = [body(name) for name in M_B_BODIES]
        self._wheels = [body(name) for name in WHEEL_BODIES]
        self._thigh_frames = [body(name).body_frame() for name in THIGH_BODIES]
        self._wheel_joints = [plant.GetJointByName(n, self._instance) for n in WHEEL_JOINT_NAMES]
        # Constants of the scratch context's (default) parameters.
        ctx = self._plant_context
        self._m_b_data = [(b, b.get_mass(ctx)) for b in self._m_b_bodies]
        self._m_b_indices = [b.index() for b in self._m_b_bodies]
        self._world = plant.world_frame()
        self._leg_frames = [(thigh, wheel.body_frame())
                            for thigh, wheel in zip(self._thigh_frames, self._wheels, strict=True)]
        self._instances = [self._instance]

        n_state = plant.num_multibody_states(self._instance)
        self._plant_state = self.DeclareVectorInputPort("plant_state", n_state)
        ticket = {self.input_port_ticket(self._plant_state.get_index())}
        self._cache = self.DeclareCacheEntry(
            "all projected outputs",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(_N_ALL)),
                          calc=self._calc_all),
            ticket,
        )
        self._outputs = {}
        for name, size in _OUTPUTS:
            self._outputs[name] = self.DeclareVectorOutputPort(
                name, size, self._make_output_calc(_SLICES[name]), prerequisites_of_calc=ticket
            )

    def _make_output_calc(self, s: slice):
        def calc(context, output):
            output.SetFromVector(self._cache.Eval(context)[s])
        return calc

    # Port getters.
    def get_plant_state_input_port(self):
        return self._plant_state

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

    def _ground(self, x: float) -> tuple[float, float]:
        if self._terrain is None:
            return 0.0, 0.0
        return terrain_height(self._terrain, x), terrain_slope(self._terrain, x)

    def _calc_all(self, context, value) -> None:
        # Scalar arithmetic on Python floats (3-vectors: numpy's per-call
        # overhead dominates); the same formulas as the module doc.
        plant, ctx = self._plant, self._plant_context
        plant.SetPositionsAndVelocities(ctx, self._instance, self._plant_state.Eval(context))
        out = np.zeros(_N_ALL)
        terrain = self._terrain

        # Heading frame H from the torso's yaw.
        R_WB = plant.EvalBodyPoseInWorld(ctx, self._base).rotation().matrix()
        wx, wy, wz = plant.EvalBodySpatialVelocityInWorld(ctx, self._base).rotational()
        r00, r10, r20 = R_WB[0, 0], R_WB[1, 0], R_WB[2, 0]
        psi = math.atan2(r10, r00)
        # d/dt R = [w]x R, its (0, 0) and (1, 0) entries.
        rdot00 = -wz * r10 + wy * r20
        rdot10 = wz * r00 - wx * r20
        psidot = (r00 * rdot10 - r10 * rdot00) / (r00 ** 2 + r10 ** 2)
        c, s = math.cos(psi), math.sin(psi)

        # Wheel point and the m_b CoM.
        (plx, ply, plz), (prx, pry, prz) = [
            plant.EvalBodyPoseInWorld(ctx, wheel).translation() for wheel in self._wheels]
        (vlx, vly, vlz), (vrx, vry, vrz) = [
            plant.EvalBodySpatialVelocityInWorld(ctx, wheel).translational()
            for wheel in self._wheels]
        pWx, pWy, pWz = 0.5 * plx + 0.5 * prx, 0.5 * ply + 0.5 * pry, 0.5 * plz + 0.5 * prz
        vWx, vWy, vWz = 0.5 * vlx + 0.5 * vrx, 0.5 * vly + 0.5 * vry, 0.5 * vlz + 0.5 * vrz
        if terrain is None:
            wheel_heights = (plz, prz)
            ground_z = ground_slope = 0.0
        else:
            segments = terrain_segments(terrain)
            wheel_heights = (plz - _height(segments, plx), prz - _height(segments, prx))
            ground_z, ground_slope = _height(segments, pWx), _slope(segments, pWx)
        # Yaw rate of the axle line (left axle minus right axle, on the ground
        # plane): the T-WIP's psidot. The torso's own yaw rate differs from it
        # transiently when a differential wheel torque scissors the legs, and
        # feeding that back destabilises the yaw loop.
        ax, ay = plx - prx, ply - pry
        axle_yaw_rate = (ax * (vly - vry) - ay * (vlx - vrx)) / (ax ** 2 + ay ** 2)
        mass, v_C = 0.0, np.zeros(3)
        for body, m in self._m_b_data:
            v_C += m * body.CalcCenterOfMassTranslationalVelocityInWorld(ctx)
            mass += m
        pCx, pCy, pCz = plant.CalcSpatialInertia(ctx, self._world, self._m_b_indices).get_com()
        vCx, vCy, vCz = v_C / mass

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
        out[0:8] = (pWx * c + pWy * s, pWz - ground_z, L, theta, xdot,
                    vWz - ground_slope * vWx, (lx * ldx + ly * ldy + lz * ldz) / L, thetadot)
        out[8:12] = (theta, thetadot, xdot, axle_yaw_rate)

        instances = self._instances
        out[12:15] = plant.CalcCenterOfMassPositionInWorld(ctx, instances)
        out[15:18] = plant.CalcCenterOfMassTranslationalVelocityInWorld(ctx, instances)

        # Hip axis (thigh frame's y axis through its origin) to wheel axle.
        i = 18
        for thigh, wheel_frame in self._leg_frames:
            p = wheel_frame.CalcPose(ctx, thigh).translation()
            v = wheel_frame.CalcSpatialVelocity(ctx, thigh, thigh).translational()
            d = math.hypot(p[0], p[2])
            out[i] = d
            out[i + 2] = (p[0] * v[0] + p[2] * v[2]) / d
            i += 1
        out[22] = psi
        out[23:25] = wheel_heights
        out[25] = self._wheel_joints[0].get_angular_rate(ctx)
        out[26] = self._wheel_joints[1].get_angular_rate(ctx)
        value.set_value(out)


#: WheelLoadEstimator's lstsq cutoff, and (2x it) where its 2x2 closed form is used.
_LOAD_RCOND = 1e-2
_LOAD_RCOND_SAFE = 2e-2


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
        self._plant = plant
        self._instance = nezha_instance(plant)
        self._plant_context = plant.CreateDefaultContext()
        self._torso = plant.GetBodyByName(BASE_BODY, self._instance).body_frame()
        self._legs = []
        for side in ("left", "right"):
            axle = plant.GetBodyByName(f"{side}_wheel", self._instance).body_frame()
            columns = [plant.GetJointByName(f"{side}_{j}", self._instance).velocity_start()
                       for j in ("hip", "knee")]
            rows = [ACTUATOR_NAMES.index(f"{side}_{j}") for j in ("hip", "knee")]
            self._legs.append((axle, columns, rows))
        self._origin = np.zeros(3)
        n_state = plant.num_multibody_states(self._instance)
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
        plant, ctx = self._plant, self._plant_context
        plant.SetPositionsAndVelocities(ctx, self._instance, self._plant_state.Eval(context))
        u = self._actuation.Eval(context)
        load = 0.0
        for axle, columns, rows in self._legs:
            J = plant.CalcJacobianTranslationalVelocity(
                ctx, JacobianWrtVariable.kV, axle, self._origin, self._torso, self._torso)
            # J_leg: (x, z) rows, (hip, knee) columns; F solves J_leg^T F = -tau.
            (a, b), (c, d) = J[0, columns], J[2, columns]
            # J_leg^T = [[a, c], [b, d]]; its singular values s1 >= s2 from
            # s1^2 + s2^2 = |J|_F^2 and s1 s2 = |det|.
            det = a * d - b * c
            sum2 = a * a + b * b + c * c + d * d
            s1 = math.sqrt(0.5 * (sum2 + math.sqrt(max(sum2 * sum2 - 4.0 * det * det, 0.0))))
            if s1 > 0.0 and abs(det) / s1 > _LOAD_RCOND_SAFE * s1:
                # Well inside lstsq's rcond: the exact solution (Cramer).
                t0, t1 = u[rows[0]], u[rows[1]]
                load -= (a * t1 - b * t0) / det
            else:
                # Least squares: near a straight knee J_leg is singular and the
                # torque there says nothing about the load.
                J_leg = J[[0, 2]][:, columns]
                F = -np.linalg.lstsq(J_leg.T, u[rows], rcond=_LOAD_RCOND)[0]
                load += F[1]
        output.SetAtIndex(0, float(load))
