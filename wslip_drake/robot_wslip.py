"""The W-SLIP template's parameters and limits for the Nezha robot.

The RoA study of the paper bounds the template by 12 N m and 200 N. For the
whole-body jump the limits come from the robot instead:

- masses: m_b = the links counted in the W-SLIP base (torso and thighs,
  ``station.M_B_BODIES``), m_w = the rest (shanks and wheels);
- wheel torque: the two 10 N m wheel motors together (the template's tau_w is
  the total), less a margin left to the TV-LQR's feedback;
- leg force: on the robot the template's spring is virtual, so the hips and
  knees carry the *whole* leg force K (L0 - L + u_L). What they can hold
  statically through the leg Jacobian (:func:`max_leg_force`) grows with the
  leg length and is convex in it (about 316 N at L = 0.42 m, 375 N at 0.60 m,
  597 N at 0.79 m). The template gets it as an affine total limit
  |K (L0 - L + u_L)| <= F_tot(L) (``WslipParams.total_leg_force_at_L0`` and
  ``total_leg_force_slope``): the tangent of the curve at the midpoint L_m of
  [min_leg_length, L0] (:func:`total_leg_force_line`), scaled by
  (1 - force_margin), the margin left to the task-space controller's feedback.
  A tangent lies below a convex curve everywhere, so the line is conservative
  over the whole reachable range (not only the interval), and among the lines
  below the curve it has the largest area over [min_leg_length, L0] (a line's
  integral over an interval is its midpoint value times the width, and no line
  below the curve exceeds f(L_m) there). That area is the work of the take-off
  energy bound (``targets.leg_work``), so it is the best line for the jump
  height. The actuator part's own bound ``leg_force_max`` is relaxed to the
  envelope of what the total limit leaves for |K u_L| on [min_leg_length, L0],
  max(F_tot(L0), F_tot(L_c) + K (L0 - L_c)), so that F_tot is the limit that
  binds; it still saturates the plant's input.

  Numbers (force_margin 0.1): for min_leg_length 0.45 m (the default)
  F_tot(L) = 435.4 N + 517.2 N/m (L - L0) (259.6 N at 0.45 m), leg_force_max
  435.4 N, and ``targets.max_apex_height`` (crouch to 0.45 m) 1.187 m; for
  0.42 m, 427.4 N + 472.0 N/m (L - L0) (252.8 N at 0.42 m) and 1.216 m. The
  planner reaches less than this necessary bound: it keeps its own force
  margin and ends with Lddot_TO = 0 (see tests/test_robot_wslip.py).
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from wslip_drake.control.twip import leg_joint_angles
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    add_nezha,
    nezha_instance,
)
from wslip_drake.wslip.model import WslipParams


def nezha_plant() -> MultibodyPlant:
    """A continuous-time plant of the robot alone (no terrain), finalized."""
    plant = MultibodyPlant(0.0)
    add_nezha(plant)
    plant.Finalize()
    return plant


def wheel_speed_limit(plant: MultibodyPlant | None = None) -> float:
    """The wheels' joint speed limit [rad/s] (the URDF's <limit velocity>)."""
    plant = plant or nezha_plant()
    instance = nezha_instance(plant)
    return min(float(plant.GetJointByName(name, instance).velocity_upper_limits()[0])
               for name in WHEEL_JOINT_NAMES)


def max_leg_force(plant: MultibodyPlant, leg_length: float) -> float:
    """The largest total vertical ground force the two legs hold statically [N].

    At the pose with W-SLIP leg length ``leg_length``, torso upright and
    theta = 0 (``twip.leg_joint_angles``), a vertical force F/2 at each wheel
    axle needs the hip and knee torques tau = J^T (0, 0, F/2) (J: the axle's
    translational Jacobian in the torso frame w.r.t. that leg's hip and knee
    rates). F_max is where the first of them reaches its effort limit.
    """
    instance = nezha_instance(plant)
    context = plant.CreateDefaultContext()
    hip, knee = leg_joint_angles(plant, leg_length)
    q = plant.GetPositions(context)
    for name, value in zip(LEG_JOINT_NAMES, (hip, knee, hip, knee), strict=True):
        q[plant.GetJointByName(name, instance).position_start()] = value
    plant.SetPositions(context, q)
    torso = plant.GetBodyByName(BASE_BODY, instance).body_frame()
    force = np.inf
    for side in ("left", "right"):
        axle = plant.GetBodyByName(f"{side}_wheel", instance).body_frame()
        J = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, axle, np.zeros(3), torso, torso)
        for joint_name in (f"{side}_hip", f"{side}_knee"):
            joint = plant.GetJointByName(joint_name, instance)
            limit = plant.get_joint_actuator(
                plant.GetJointActuatorIndices(instance)[ACTUATOR_NAMES.index(joint_name)]
            ).effort_limit()
            per_newton = abs(J[2, joint.velocity_start()])  # N m per N at this axle
            if per_newton > 1e-9:
                force = min(force, 2.0 * limit / per_newton)
    return float(force)


def total_leg_force_line(plant: MultibodyPlant, L_low: float,
                         L_high: float) -> tuple[float, float]:
    """The tangent of :func:`max_leg_force` at the midpoint of [L_low, L_high].

    Returns (F_m, slope): the line F_m + slope (L - L_m), L_m = (L_low + L_high) / 2,
    in N and N/m. The slope is a central difference with a 1 mm step (its
    truncation error, about f''' h^2 / 6, is far below 0.1 N/m here).
    """
    L_m = 0.5 * (L_low + L_high)
    h = 1e-3
    slope = (max_leg_force(plant, L_m + h) - max_leg_force(plant, L_m - h)) / (2.0 * h)
    return max_leg_force(plant, L_m), slope


def robot_wslip_params(
    plant: MultibodyPlant | None = None,
    *,
    min_leg_length: float = 0.45,
    force_margin: float = 0.1,
    torque_margin: float = 0.2,
    base: WslipParams | None = None,
) -> WslipParams:
    """W-SLIP parameters with masses and limits taken from the robot.

    ``min_leg_length``: the deepest crouch the planner may use (the total leg
    force line is the tangent at the middle of [min_leg_length, L0]; use the
    same value in ``StancePlannerConfig`` and ``targets.TakeoffRule``);
    ``force_margin`` and ``torque_margin``: fractions kept for the tracking
    controllers' feedback. Spring K, L0 and g come from ``base`` (the paper's
    values by default). See the module docstring for the leg force limits.
    """
    plant = plant or nezha_plant()
    instance = nezha_instance(plant)
    context = plant.CreateDefaultContext()
    total = sum(plant.get_body(i).get_mass(context) for i in plant.GetBodyIndices(instance))
    m_b = sum(plant.GetBodyByName(n, instance).get_mass(context) for n in M_B_BODIES)
    base = base or WslipParams()
    wheel_limit = 0.0
    for index in plant.GetJointActuatorIndices(instance):
        actuator = plant.get_joint_actuator(index)
        if "wheel" in actuator.name():
            wheel_limit += actuator.effort_limit()
    F_m, slope = total_leg_force_line(plant, min_leg_length, base.L0)
    L_m = 0.5 * (min_leg_length + base.L0)
    total_at_L0 = (1.0 - force_margin) * (F_m + slope * (base.L0 - L_m))
    total_slope = (1.0 - force_margin) * slope
    total_at_crouch = total_at_L0 + total_slope * (min_leg_length - base.L0)
    actuator_force = max(total_at_L0, total_at_crouch + base.K * (base.L0 - min_leg_length))
    return WslipParams(
        m_b=m_b,
        m_w=total - m_b,
        wheel_radius=WHEEL_RADIUS,
        L0=base.L0,
        K=base.K,
        g=base.g,
        wheel_torque_max=(1.0 - torque_margin) * wheel_limit,
        leg_force_max=actuator_force,
        total_leg_force_at_L0=total_at_L0,
        total_leg_force_slope=total_slope,
    )
