"""Flight tilt by the wheels (extension, ``flight_wheel_tilt``; off = paper).
With the torso held level the leg tilt theta follows the robot's angular
momentum H about its CoM (conserved in flight), and the hips cannot steer
it: a torso pitch of 1 rad moves theta by only about 0.05 rad (the torso's
share of the pitch inertia about the CoM, 0.05 kg m^2, against the legs'
0.6-1.7 kg m^2). The wheels can: spinning a wheel joint faster by dq stores
I_w dq of H in the wheel (I_w its spin inertia) and takes it from the legs.
With the torso held, the legs obey H_legs = H - I_w sum(qdot_wheel) =
I(L) thetadot + h(L) Ldot, I(L) = I_0 + I_2 L^2 and h(L) the robot's tilt
inertia and leg-extension coupling (computed from the plant kinematics at
construction, :func:`flight_tilt_model`). Each tick the landing tilt is
predicted as if the wheels went back to the ground speed now,

    theta_TD = theta + H_free int_t^t_TD dt / I(L*(t)) - c_h (L*(t_TD) - L),

(H_free = H less the wheels' spin momentum at the ground speed, c_h = h / I
averaged over the flight leg lengths, L*(t) the flight plan) and the wheels
hold the extra spin momentum (theta_TD - theta*) / int_t^t_hold dt / I(L*)
until t_hold = t_TD - ``flight_wheel_return_time``, then return to the
ground speed; theta* is the reference's final tilt. t_TD is the reference's
end (the planned touchdown) or, if sooner, when the CoM's ballistic fall
brings the axle to the terrain (the W-SLIP's flight plan lands late: its CoM
sits lower in the robot than the whole-body CoM). The extra joint rate is
clipped so that no wheel joint exceeds ``flight_wheel_max_rate``. Measured
(tests/test_jump.py): a free drift of 8.0 deg predicted within 0.2
deg; with the law a 5 deg drift ends at 0.05 deg.

"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform

from wslip_drake.control.twip import leg_joint_angles
from wslip_drake.leg_kinematics import heading
from wslip_drake.station import (
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    WHEEL_BODIES,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    nezha_instance,
)


@dataclass
class FlightTiltModel:
    """The robot's leg tilt in flight with the torso held level (module doc,
    "Flight tilt by the wheels"): H_legs = I(L) thetadot + h(L) Ldot."""

    # I(L) = inertia_0 + inertia_2 L^2 [kg m^2, kg].
    inertia_0: float
    # See inertia_0.
    inertia_2: float
    # c_h = h(L) / I(L), averaged over the sampled leg lengths [1/m].
    extension_coupling: float
    # Spin inertia of one wheel about its axle [kg m^2].
    wheel_inertia: float
    # The sampled leg lengths [m], I(L) and h(L) there (for diagnostics).
    samples: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))

    def inertia(self, L):
        return self.inertia_0 + self.inertia_2 * np.asarray(L) ** 2


def flight_tilt_model(plant, leg_lengths=(0.45, 0.55, 0.65, 0.75, 0.85)) -> FlightTiltModel:
    """I(L), h(L) of the robot in ``plant`` from its kinematics.

    At each leg length (torso upright and level, theta = 0, both legs alike:
    ``twip.leg_joint_angles``) the common hip and knee rates that give a unit
    thetadot (and Ldot = 0), or a unit Ldot (thetadot = 0), with the torso at
    rest, give H about the CoM: I(L) and h(L) (H is linear in the velocities
    and independent of a translation of the whole robot). I_0, I_2 are their
    least-squares fit in L^2 (within 0.5% for Nezha over 0.45-0.85 m).
    """
    instance = nezha_instance(plant)
    ctx = plant.CreateDefaultContext()
    base = plant.GetBodyByName(BASE_BODY, instance)
    joints = [plant.GetJointByName(n, instance) for n in LEG_JOINT_NAMES]
    m_b = [plant.GetBodyByName(n, instance).index() for n in M_B_BODIES]
    wheels = [plant.GetBodyByName(n, instance) for n in WHEEL_BODIES]
    world = plant.world_frame()

    def leg(hip, knee):
        for j in joints:
            j.set_angle(ctx, hip if j.name().endswith("hip") else knee)
        l_vec = (plant.CalcSpatialInertia(ctx, world, m_b).get_com()
                 - 0.5 * sum(plant.EvalBodyPoseInWorld(ctx, w).translation() for w in wheels))
        return np.array([math.hypot(l_vec[0], l_vec[2]), math.atan2(l_vec[0], l_vec[2])])

    def momentum(hip_rate, knee_rate):
        v = np.zeros(plant.num_velocities())
        for j in joints:
            v[j.velocity_start()] = hip_rate if j.name().endswith("hip") else knee_rate
        plant.SetVelocities(ctx, v)
        p_com = plant.CalcCenterOfMassPositionInWorld(ctx, [instance])
        return float(plant.CalcSpatialMomentumInWorldAboutPoint(
            ctx, [instance], p_com).rotational()[1])

    rows = []
    plant.SetFreeBodyPose(ctx, base, RigidTransform())
    for L in leg_lengths:
        hip, knee = leg_joint_angles(plant, L)
        eps = 1e-6
        J = np.column_stack([(leg(hip + eps, knee) - leg(hip - eps, knee)) / (2 * eps),
                             (leg(hip, knee + eps) - leg(hip, knee - eps)) / (2 * eps)])
        leg(hip, knee)
        rates = np.linalg.inv(J)  # columns: joint rates for a unit Ldot, a unit thetadot
        rows.append((L, momentum(*rates[:, 1]), momentum(*rates[:, 0])))
    samples = np.array(rows).T
    A = np.column_stack([np.ones(samples.shape[1]), samples[0] ** 2])
    (I0, I2), *_ = np.linalg.lstsq(A, samples[1], rcond=None)
    joint = plant.GetJointByName(WHEEL_JOINT_NAMES[0], instance)
    wheel = joint.child_body()
    axis = (joint.frame_on_child().CalcPoseInBodyFrame(ctx).rotation().matrix()
            @ np.asarray(joint.revolute_axis()))
    inertia = wheel.CalcSpatialInertiaInBodyFrame(ctx).CalcRotationalInertia().CopyToFullMatrix3()
    return FlightTiltModel(inertia_0=float(I0), inertia_2=float(I2),
                           extension_coupling=float(np.mean(samples[2] / samples[1])),
                           wheel_inertia=float(axis @ inertia @ axis), samples=samples)



class FlightWheelTilt:
    """The flight wheel tilt law (module doc) on a plant and its scratch
    context, which holds the current state when :meth:`offset` is called."""

    def __init__(self, plant, context, m_b: float, return_time: float, max_rate: float):
        # m_b: the W-SLIP body mass (torso and thighs) [kg].
        instance = nezha_instance(plant)
        self.model = flight_tilt_model(plant)
        self._plant, self._ctx, self._instance = plant, context, instance
        self._torso = plant.GetBodyByName(BASE_BODY, instance)
        self._wheel_bodies = [plant.GetBodyByName(n, instance) for n in WHEEL_BODIES]
        self._m_b = m_b
        self._total_mass = plant.CalcTotalMass(context, [instance])
        self._gravity = float(np.linalg.norm(plant.gravity_field().gravity_vector()))
        self._return_time, self._max_rate = return_time, max_rate

    def offset(self, t: float, reference, wslip_state, rolling_command) -> np.ndarray:
        """The wheel joint-rate offsets (left, right) [rad/s] at time ``t``;
        ``rolling_command`` holds the joint rates at the ground speed."""
        model, plant, ctx = self.model, self._plant, self._ctx
        L, theta = float(wslip_state[2]), float(wslip_state[3])
        # Touchdown: the plan's, or sooner if the CoM's ballistic fall brings
        # the axle down first. (The template's CoM sits lower in the robot
        # than the whole-body CoM: measured, the robot touched down 60 ms
        # before the plan at 1.0 m and 0.5 m/s.) The CoM must fall by the
        # axle's height above the terrain less the rise of the axle below the
        # CoM as the leg goes to its touchdown length (template share m_b / M).
        t_td = reference.t_end
        L_td = float(reference.leg_length.value(t_td)[0, 0])
        p_com = plant.CalcCenterOfMassPositionInWorld(ctx, [self._instance])
        czd = float(plant.CalcCenterOfMassTranslationalVelocityInWorld(
            ctx, [self._instance])[2])
        drop = (float(wslip_state[1]) - WHEEL_RADIUS
                - self._m_b / self._total_mass * (L_td - L) * math.cos(theta))
        g = self._gravity
        fall = (czd + math.sqrt(czd * czd + 2.0 * g * drop)) / g if drop > 0.0 else 0.0
        t_td = min(t_td, t + fall)
        t_hold = t_td - self._return_time
        if t >= t_hold:
            return np.zeros(2)
        R_WB = plant.EvalBodyPoseInWorld(ctx, self._torso).rotation().matrix()
        psi = heading(np.ascontiguousarray(R_WB))
        y_h = np.array([-math.sin(psi), math.cos(psi), 0.0])  # heading frame's y
        H = float(plant.CalcSpatialMomentumInWorldAboutPoint(
            ctx, [self._instance], p_com).rotational() @ y_h)
        # Each wheel joint's spin momentum about y_h per rad/s.
        share = np.array([model.wheel_inertia * float(
            plant.EvalBodyPoseInWorld(ctx, w).rotation().matrix()[:, 1] @ y_h)
            for w in self._wheel_bodies])
        # The legs' momentum with the wheels at the ground speed.
        H_free = H - float(share @ rolling_command)

        def inverse_inertia_integral(t_a, t_b, n=12):
            if t_b <= t_a:
                return 0.0
            tau = t_a + (np.arange(n) + 0.5) * (t_b - t_a) / n
            L_ref = np.array([reference.leg_length.value(ti)[0, 0] for ti in tau])
            return float(np.sum(1.0 / model.inertia(L_ref))) * (t_b - t_a) / n

        theta_td = (theta + H_free * inverse_inertia_integral(t, t_td)
                    - model.extension_coupling * (L_td - L))
        error = theta_td - float(reference.tilt.value(t_td)[0, 0])
        hold = inverse_inertia_integral(t, t_hold)
        if hold <= 0.0 or float(np.sum(share)) == 0.0:
            return np.zeros(2)
        offset = error / hold / float(np.sum(share))  # the same joint-rate offset on both
        limit = self._max_rate
        lo = float(np.max(-limit - rolling_command))
        hi = float(np.min(limit - rolling_command))
        return np.full(2, min(max(offset, lo), hi) if lo <= hi else 0.0)

