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
  leg length and is convex in it (about 313 N at L = 0.40 m, 375 N at 0.60 m,
  597 N at 0.79 m). The template gets that curve itself, scaled by (1 -
  force_margin), the margin left to the task-space controller's feedback, as
  knots every ``LEG_FORCE_KNOT_STEP`` (5 mm) from min_leg_length to
  ``LEG_FORCE_KNOT_TOP`` (0.85 m) (``WslipParams.total_leg_force_knots``,
  linear between them: the chords of a convex curve lie above it, here by at
  most 0.02 % up to L0 and 0.12 % near the straight leg). The stance planner
  imposes it through its lines at the plan's own L (stance_planner.py, step
  b); the take-off energy bound
  (``targets.leg_work``) integrates it exactly. The actuator part's own
  bound ``leg_force_max`` is relaxed to the envelope of what the total limit
  leaves for |K u_L| on [min_leg_length, L0], max(F_tot(L0), F_tot(L_c) + K
  (L0 - L_c)) (F_tot + K (L0 - L) is convex, so its largest value is at an
  end), so that F_tot is the limit that binds; it still saturates the
  plant's input.

  Numbers (force_margin 0.05, min_leg_length 0.40 m): F_tot = 297 N at 0.40
  m, 356 N at 0.60 m, 567 N at 0.79 m.
"""

import functools

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from wslip_drake.control.twip import leg_joint_angles
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    NEZHA_URL,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    add_nezha,
    nezha_instance,
)
from wslip_drake.wslip.model import WslipParams


def nezha_plant(model: str = NEZHA_URL) -> MultibodyPlant:
    """A continuous-time plant of the robot alone (no terrain), finalized;
    ``model`` as ``StationConfig.model``."""
    plant = MultibodyPlant(0.0)
    add_nezha(plant, model=model)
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


#: Spacing and top of the knots of the sampled total leg force limit [m].
LEG_FORCE_KNOT_STEP = 0.005
LEG_FORCE_KNOT_TOP = 0.85


def _knot_lengths(plant: MultibodyPlant, L_low: float, L_high: float) -> list[float]:
    """Leg lengths every LEG_FORCE_KNOT_STEP from L_low to L_high that the
    joint limits reach (a crouch below the knee stop is left out)."""
    n = max(2, int(round((L_high - L_low) / LEG_FORCE_KNOT_STEP)) + 1)
    lengths = []
    for L in np.linspace(L_low, L_high, n):
        try:
            leg_joint_angles(plant, float(L))
        except ValueError:
            continue
        lengths.append(float(L))
    return lengths


def leg_force_curve(plant: MultibodyPlant, L_low: float,
                    L_high: float = LEG_FORCE_KNOT_TOP) -> list[list[float]]:
    """:func:`max_leg_force` at knots every LEG_FORCE_KNOT_STEP from L_low to
    L_high (those the joints reach), as [[L, F], ...]."""
    return [[L, max_leg_force(plant, L)] for L in _knot_lengths(plant, L_low, L_high)]


@functools.lru_cache(maxsize=8)
def _nezha_leg_force_curve(L_low: float) -> tuple[tuple[float, float], ...]:
    return tuple(tuple(k) for k in leg_force_curve(nezha_plant(), L_low))


def wheel_mass_height_curve(plant: MultibodyPlant, L_low: float,
                            L_high: float = LEG_FORCE_KNOT_TOP) -> list[list[float]]:
    """Where the robot's m_w (shanks and wheels) sits: at the upright poses of
    ``twip.leg_joint_angles`` (theta = 0, both legs alike), the height h of its
    CoM above the axle midpoint, from the plant's whole-body CoM: M c_z = m_b
    (z_W + L) + m_w (z_W + h). Knots [[L, h], ...] as :func:`leg_force_curve`."""
    instance = nezha_instance(plant)
    context = plant.CreateDefaultContext()
    masses = {b: plant.get_body(b).get_mass(context) for b in plant.GetBodyIndices(instance)}
    M = sum(masses.values())
    m_b = sum(plant.GetBodyByName(n, instance).get_mass(context) for n in M_B_BODIES)
    knots = []
    for L in _knot_lengths(plant, L_low, L_high):
        hip, knee = leg_joint_angles(plant, L)
        for side in ("left", "right"):
            plant.GetJointByName(f"{side}_hip", instance).set_angle(context, hip)
            plant.GetJointByName(f"{side}_knee", instance).set_angle(context, knee)
        z_W = 0.5 * sum(plant.EvalBodyPoseInWorld(
            context, plant.GetBodyByName(f"{side}_wheel", instance)).translation()[2]
            for side in ("left", "right"))
        c_z = plant.CalcCenterOfMassPositionInWorld(context, [instance])[2]
        knots.append([float(L), float((M * (c_z - z_W) - m_b * L) / (M - m_b))])
    return knots


@functools.lru_cache(maxsize=8)
def _nezha_wheel_mass_height(L_low: float) -> tuple[tuple[float, float], ...]:
    return tuple(tuple(k) for k in wheel_mass_height_curve(nezha_plant(), L_low))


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
    force knots start there; use the same value in ``StancePlannerConfig`` and
    ``targets.TakeoffRule``);
    ``force_margin`` and ``torque_margin``: fractions kept for the tracking
    controllers' feedback. Spring K, L0 and g come from ``base`` (the paper's
    values by default). See the module docstring for the leg force limits.
    """
    default_plant = plant is None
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
    curve = (_nezha_leg_force_curve(float(min_leg_length)) if default_plant
             else leg_force_curve(plant, min_leg_length))
    heights = (_nezha_wheel_mass_height(float(min_leg_length)) if default_plant
               else wheel_mass_height_curve(plant, min_leg_length))
    knots = [[L, (1.0 - force_margin) * F] for L, F in curve]
    limit = WslipParams(L0=base.L0, total_leg_force_knots=knots).total_leg_force_limit
    actuator_force = max(limit(base.L0),
                         limit(min_leg_length) + base.K * (base.L0 - min_leg_length))
    return WslipParams(
        m_b=m_b,
        m_w=total - m_b,
        wheel_radius=WHEEL_RADIUS,
        L0=base.L0,
        K=base.K,
        g=base.g,
        wheel_torque_max=(1.0 - torque_margin) * wheel_limit,
        leg_force_max=actuator_force,
        total_leg_force_knots=knots,
        wheel_mass_height_knots=[list(k) for k in heights],
    )
