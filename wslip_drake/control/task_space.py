"""Task-space whole-body controller for the hips and knees (paper Sec. V).

:class:`TaskSpaceController` solves, every 2 ms, the QP of eq. (stancetrackwb)

    min_{tau_c, qdd_c}  1/2 || J_t qdd_c + Jdot_t qdot_c - rdd ||_Q^2
    s.t.                H_c qdd_c + G_c - H_c D_c = tau_c,   -60 <= tau_c <= 60

over the hip and knee torques tau_c = (left_hip, left_knee, right_hip,
right_knee) and accelerations qdd_c, with the diagonal-inertia model of eq.
(wbcmodel) H_c qdd_c + G_c + d_c = tau_c and the upper-body observer's
estimate D_c = -H_c^-1 d_c (eq. dob). Eliminating qdd_c = H_c^-1 (tau_c -
G_c) + D_c leaves a 4-variable box-bounded QP in tau_c, solved with DAQP
(one workspace set up at construction, its cost updated each tick).

Task vector (4 tasks for 4 joints), all functions of the joint angles q_c
only, with l = p_C - p_W the W-SLIP leg vector (m_b CoM C of torso + thighs
minus the wheel point W, the midpoint of the two axles) in the torso frame T:

    p = ( L,            W-SLIP leg length |l|; target L*(t) of the reference
          phi,          torso pitch (about the heading frame's y axis); target 0
          dx,           x_T of the left axle minus x_T of the right axle; target 0
          dz )          z_T of the left axle minus z_T of the right axle; target 0

The pitch task: the W-SLIP tilt is theta = phi + gamma(q_c), gamma =
atan2(l_x, l_z) in T (exact with no torso roll). theta belongs to the wheels
(TV-LQR); treating it as exogenous (thetadd = 0, the rest goes to d_c), the
hips set phi = theta - gamma(q_c), so J_phi = -dgamma/dq_c. dx and dz hold the
two legs in the same pose (left/right symmetry; dz = 0 also keeps the torso
level over flat ground). The commanded task acceleration is the PD law of eq.
(stancecontrolPD), rdd = pdd* + K_P (p* - p) + K_D (pdot* - pdot); the
paper's zero part of the command (0, pdd_c) is the (phi, dx, dz) block here.
L and Ldot are read from the ``wslip_state`` input (the projection's W-SLIP
state, the same |l|); J_t and Jdot_t qdot_c come from the closed-form leg
kinematics of :mod:`wslip_drake.leg_kinematics` (points relative to the
torso frame, so base motion drops out; checked against the plant).

The joint model (eq. wbcmodel), recomputed each tick at the current
configuration: the mass matrix M from the controller's own (nominal) plant
context, the rest from the closed-form leg kinematics:

- H_c: "diagonal" needs a choice of coordinates. From the plant, the joint
  block A of the inverse inertia: in stance constrained with the wheel axles
  held on the ground (J_a: both axles' velocities in the torso frame, less
  the right one's y, redundant at symmetric poses),
  A = S (M^-1 - M^-1 J_a^T (J_a M^-1 J_a^T)^-1 J_a M^-1) S^T;
  in flight unconstrained, A = S M^-1 S^T. Each mirror mode v_k of the legs
  (hips together, knees together, hips in opposition, knees in opposition;
  :data:`MODE_NAMES`) then has the inertia 1 / (v_k^T A v_k). Standing, these
  are 0.020, 0.31, 0.81 and 4.3 kg m^2: a common hip torque mostly turns the
  light torso, an opposed one yaws the whole robot, opposed knees roll it.
  The default ``inertia_model: mirror_modes`` takes H_c diagonal in those mode
  coordinates, H_c = sum_k v_k v_k^T / (v_k^T A v_k) (in joint coordinates it
  couples each joint only with its mirror; A's remaining couplings, e.g.
  hip-knee, go to d_c). ``joint_diagonal`` is H_c diagonal in the joints, each
  at its common-mode inertia (the paper's form taken literally; the opposed
  modes are then 15-40x too light and only weakly controlled). No single
  joint diagonal fits both: the plant's own diagonal of M (0.80 hip, 0.28
  knee) is 40x too heavy for the common hip mode (at these gains the hips
  then chatter at the torque bounds and L misses by 2 cm).
- G_c: the statics of each leg below its joints with each wheel carrying half
  of the robot's (nominal) weight, G_c = -(tau_g + J_a^T F)_c with F = (0, 0,
  m g / 2) at each axle (tau_g the plant's gravity generalized forces); the
  hips' common part is replaced by the statics of the torso above them
  (their sum is the torso's gravity moment about the hip axis), which the
  leg-side value misses by the whole robot's moment imbalance while the
  wheels balance it dynamically (a 2 deg torso pitch error standing). Zero in
  flight (free fall needs no joint torque).
- D_c (the observer's estimate) enters in the modes of ``disturbance_modes``
  only, by default the common ones, which carry L and the torso pitch. In the
  opposed modes the true inertia swings with the wheel contacts (4.3 kg m^2
  pinned, 0.1 in the air for opposed knees), and a disturbance observer
  whose nominal inertia exceeds the true one destabilises the loop (seen:
  the opposed knees chatter to the torque bounds with them on).

Flight (reference mode FLIGHT): the same QP tracks the flight plan's leg
length L_f*(t) (and, with ``flight_tilt_task``, in place of the torso pitch,
the leg tilt theta: the reference's tilt, the angle to land at; the hips
swing the legs and the torso pitch is left free), with the flight model
above and without D_c (the observer, frozen through the flight by
``flight_mode``, holds a stance estimate). The wheels get a speed loop so
they meet the ground at its speed: the wheel's spin about its axle in world
goes to omega* = c_xdot / r (c_xdot the robot CoM's velocity along the
heading), ``wheel_speed_command`` is that as a wheel joint rate (omega* minus
the shank's spin), and ``wheel_torque`` = k_w (command - joint rate), clipped.
In stance ``wheel_torque`` passes the optional ``stance_wheel_torque`` input
through (the TV-LQR's torques; zero if unconnected), so the diagram can
always wire ``wheel_torque`` to :class:`ActuationMux`.

Flight tilt by the wheels (extension, ``flight_wheel_tilt``; off = paper).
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
(tests/test_jump_cases.py): a free drift of 8.0 deg predicted within 0.2
deg; with the law a 5 deg drift ends at 0.05 deg.

Timing: one periodic discrete update (and an initialization event) computes
the torques from the inputs and holds them in discrete state; the outputs
read that state. With the station's 1 ms discrete plant, a torque computed
at t_k acts on the plant steps at t_k + 1 ms and t_k + 2 ms (1 to 3 ms after
its measurement). ``observer_measured`` (qdot_c) is a direct feedthrough of
``plant_state``; ``observer_model_rate`` H_c^-1 (tau_c - G_c) is held from
the last tick. The observer's outputs depend only on its discrete state,
so wiring D_c back here makes no algebraic loop.

Safe balance mode and guards (issue 6, runtime faults): while the optional
``safe_mode`` input is nonzero (latched by the phase switcher on an invalid
estimate) D_c is not used and the flight wheel tilt law is off (the wheels
only match the ground speed); the leg length follows the reference, which in
safe mode is the fallback's return to the standing leg length. Always: a
non-finite entry of ``plant_state`` or ``wslip_state`` is replaced by the
last finite measurement of it (discrete state), a non-finite D_c counts as
zero, a non-finite reference leg length is the standing one, and the
torques are finite (see :meth:`TaskSpaceController.SolveQp`).

The DAQP workspace, the scratch plant context and the joint model's
scratch arrays (the KKT matrix and the constraint Jacobian) are scratch
memory, not state: the QP is strictly convex, so its solution does not
depend on the warm start, and the scratch context and arrays are
overwritten every tick before they are read.
"""

import math
from dataclasses import dataclass, field

import daqp
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from scipy.linalg.lapack import dgesv as _dgesv
from scipy.linalg.lapack import dposv as _dposv

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.control.references import ControlMode, TrackingReference, constant_reference
from wslip_drake.control.twip import leg_joint_angles
from wslip_drake.leg_kinematics import LegKinematics, LegState
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    WHEEL_BODIES,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    nezha_instance,
)

#: The task vector p of eq. (stancecontrolPD), in order.
TASK_NAMES = ("leg_length", "torso_pitch", "axle_dx", "axle_dz")
#: Mirror modes of the leg joints: both legs together or in opposition.
MODE_NAMES = ("hip_common", "knee_common", "hip_differential", "knee_differential")
#: Their unit vectors in joint coordinates (LEG_JOINT_NAMES order), as columns.
_MODES = np.array([
    [1.0, 0.0, 1.0, 0.0],
    [0.0, 1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0, -1.0],
]).T / math.sqrt(2.0)


def _mirror_matrix(hip_common, knee_common, hip_opposed, knee_opposed) -> np.ndarray:
    """sum_k v_k v_k^T w_k over the mirror modes (_MODES) with weights w_k."""
    h, h_ = 0.5 * (hip_common + hip_opposed), 0.5 * (hip_common - hip_opposed)
    k, k_ = 0.5 * (knee_common + knee_opposed), 0.5 * (knee_common - knee_opposed)
    return np.array([[h, 0.0, h_, 0.0], [0.0, k, 0.0, k_], [h_, 0.0, h, 0.0], [0.0, k_, 0.0, k]])


#: The controller's discrete state vector: tau_c, the observer's model rate
#: H_c^-1 (tau_c - G_c), the QP status (exit flag, failures), the flight
#: flag, the flight wheel torques and the wheel rate command; then the last
#: finite plant_state and wslip_state.
_XD_TORQUE = slice(0, 4)
_XD_MODEL_RATE = slice(4, 8)
_XD_STATUS = slice(8, 10)
_XD_FLIGHT = slice(10, 11)
_XD_WHEEL_TORQUE = slice(11, 13)
_XD_WHEEL_COMMAND = slice(13, 15)
_XD_LAST = slice(15, None)

#: Choices of TaskSpaceConfig.inertia_model.
INERTIA_MODELS = ("mirror_modes", "joint_diagonal")
#: DAQP exit flags >= 1 are solutions (1 optimal, 2 soft-optimal); < 1 failures.
QP_OK = 1
#: The qp_status flag for non-finite QP data or solution (DAQP not trusted).
QP_NOT_FINITE = -100


@dataclass
class TaskSpaceConfig:
    """Gains and limits of the task-space controller; tasks in TASK_NAMES order."""

    # Controller period [s]; the paper runs its tracking controllers at 500 Hz.
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)
    # Hip/knee torque bound |tau_c| <= torque_limit [N m] (paper: 60 N m).
    torque_limit: float = bounded(60.0, 0.0, None, lo_open=True)
    # K_P of eq. (stancecontrolPD) per task (L, phi, dx, dz) [1/s^2].
    kp: list[float] = field(default_factory=lambda: [900.0, 400.0, 400.0, 400.0])
    # K_D of eq. (stancecontrolPD) per task [1/s].
    kd: list[float] = field(default_factory=lambda: [60.0, 40.0, 40.0, 40.0])
    # Diagonal of Q in eq. (stancetrackwb) per task [m/s^2 or rad/s^2]^-2; with
    # 4 tasks for 4 joints it matters only when a torque bound is active.
    q_weights: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    # Small weight on |tau_c|^2 [1/(N m)^2] that keeps the QP strictly convex
    # near a singular J_t (straight knees).
    torque_regularization: float = bounded(1e-6, 0.0, None)
    # H_c of eq. (wbcmodel): "mirror_modes" (diagonal in the legs' common
    # and differential joint motions, each at its own effective inertia) or
    # "joint_diagonal" (diagonal in the joints, each at its common-mode
    # inertia; the opposed modes are then 15-40x too light). Module doc.
    inertia_model: str = "mirror_modes"
    # Share of the observer's D_c compensated in each mirror mode
    # (hip_common, knee_common, hip_differential, knee_differential), 0 to 1.
    # The differential modes' effective inertia swings from 0.1 to 4 kg m^2
    # with the wheels' contact (and a DOB whose nominal inertia exceeds the
    # true one goes unstable), so by default only the common modes, which
    # carry L and the torso pitch, are compensated.
    disturbance_modes: list[float] = field(default_factory=lambda: [1.0, 1.0, 0.0, 0.0])
    # Flight wheel speed loop gain k_w [N m s/rad].
    wheel_speed_gain: float = bounded(0.2, 0.0, None)
    # Flight wheel torque bound [N m] (the wheel motors' 10 N m).
    wheel_torque_limit: float = bounded(10.0, 0.0, None, lo_open=True)
    # In flight, track the reference's leg tilt with the hips instead of
    # holding the torso pitch (the paper holds the torso; the tilt then
    # follows from the angular momentum).
    flight_tilt_task: bool = False
    # Extension (False = paper): in flight, spin the wheels as reaction wheels
    # so the leg tilt reaches the reference's final tilt at its end (the
    # planned touchdown); module doc, "Flight tilt by the wheels".
    flight_wheel_tilt: bool = False
    # The wheels are back at the ground speed this long before the estimated
    # touchdown [s]: the speed loop (k_w 0.2, 10 N m) returns 40 rad/s in about
    # 15 ms, plus room for the estimate's error (measured at 0.8 m and 1.5 m/s:
    # the wheels spun at 60 rad/s until 60 ms before contact, 4 rad/s off the
    # ground speed at 20 ms before it, 1 rad/s at contact).
    flight_wheel_return_time: float = bounded(0.06, 0.0, 1.0)
    # Largest wheel joint rate the flight wheel tilt may command [rad/s]
    # (the URDF's wheel velocity limit, 60 rad/s).
    flight_wheel_max_rate: float = bounded(60.0, 0.0, None, lo_open=True)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        if self.inertia_model not in INERTIA_MODELS:
            raise ConfigError(f"{prefix}inertia_model: {self.inertia_model!r} is not one of "
                              f"{', '.join(INERTIA_MODELS)}")
        if len(self.disturbance_modes) != len(MODE_NAMES):
            raise ConfigError(f"{prefix}disturbance_modes: needs {len(MODE_NAMES)} entries "
                              f"({', '.join(MODE_NAMES)}), got {len(self.disturbance_modes)}")
        for i, v in enumerate(self.disturbance_modes):
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{prefix}disturbance_modes[{i}]: {v:g} is outside [0, 1]")
        for name in ("kp", "kd", "q_weights"):
            values = getattr(self, name)
            if len(values) != len(TASK_NAMES):
                raise ConfigError(
                    f"{prefix}{name}: needs {len(TASK_NAMES)} entries "
                    f"({', '.join(TASK_NAMES)}), got {len(values)}")
            positive = name == "q_weights"
            for i, v in enumerate(values):
                if not (v > 0.0 if positive else v >= 0.0) or not math.isfinite(v):
                    raise ConfigError(
                        f"{prefix}{name}[{i}]: {v:g} must be "
                        f"{'positive' if positive else 'non-negative'} and finite")


@dataclass
class TaskKinematics:
    """The task vector p (TASK_NAMES order) at one state, and its derivatives."""

    # p = (L, phi, dx, dz) [m, rad, m, m].
    value: np.ndarray
    # pdot = J_t qdot_c (phi: the measured torso pitch rate).
    rate: np.ndarray
    # J_t = dp/dq_c (4 x 4), columns in LEG_JOINT_NAMES order.
    jacobian: np.ndarray
    # Jdot_t qdot_c (4).
    bias: np.ndarray


@dataclass
class JointModel:
    """Eq. (wbcmodel)'s H_c and G_c at one state."""

    # H_c (4 x 4) [kg m^2], diagonal in the joints or in the mirror modes.
    inertia: np.ndarray
    # H_c^-1.
    inertia_inverse: np.ndarray
    # Inertia of each mirror mode (MODE_NAMES order) [kg m^2].
    mode_inertia: np.ndarray
    # G_c [N m].
    gravity: np.ndarray


@dataclass
class TaskSpaceQp:
    """The reduced QP min 1/2 |A tau - c|_Q^2 + eps/2 |tau|^2, |tau| <= limit."""

    # A = J_t H_c^-1 (4 x 4).
    A: np.ndarray
    # c = rdd - Jdot_t qdot_c - J_t (D_c - H_c^-1 G_c).
    c: np.ndarray
    # diag(Q).
    weights: np.ndarray
    # eps.
    regularization: float
    # The torque bound.
    limit: float
    # The commanded task acceleration rdd of eq. (stancecontrolPD).
    task_accel: np.ndarray
    # The pieces.
    kinematics: TaskKinematics
    model: JointModel
    disturbance: np.ndarray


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


class TaskSpaceController(LeafSystem):
    """Hip/knee torques from the task-space QP of eq. (stancetrackwb), 500 Hz.

    .. pydrake_system::

        name: TaskSpaceController
        input_ports:
        - plant_state
        - wslip_state
        - reference
        - upper_body_disturbance (optional)
        - stance_wheel_torque (optional)
        - safe_mode (optional)
        output_ports:
        - joint_torque
        - observer_measured
        - observer_model_rate
        - qp_status
        - wheel_torque
        - wheel_speed_command
        - flight_mode

    Inputs: ``plant_state`` (25) the station's ``state``; ``wslip_state`` (8)
    from :class:`~wslip_drake.projection.StateProjection`; ``reference`` a
    :class:`~wslip_drake.control.references.TrackingReference` (abstract);
    ``upper_body_disturbance`` (4) D_c from the upper-body observer (zero if
    unconnected); ``stance_wheel_torque`` (2) the stance wheel torques
    (left, right) passed to ``wheel_torque`` in stance (zero if unconnected);
    ``safe_mode`` (1) nonzero = the safe balance mode (module docstring).

    Outputs: ``joint_torque`` (4) tau_c (left_hip, left_knee, right_hip,
    right_knee) [N m]; ``observer_measured`` (4) qdot_c and
    ``observer_model_rate`` (4) H_c^-1 (tau_c - G_c), the upper-body
    observer's y and f (eq. dob); ``qp_status`` (2) (DAQP exit flag of the
    latest solve, >= 1 is a solution, :data:`QP_NOT_FINITE` for non-finite
    data or solution; number of failed solves so far);
    ``wheel_torque`` (2) (left, right) [N m]: stance pass-through or the
    flight speed loop; ``wheel_speed_command`` (2) the flight wheel joint
    rates [rad/s] (computed in both modes); ``flight_mode`` (1) 1 in flight
    (e.g. the observers' freeze input).

    On a failed solve (DAQP exit flag < 1, or a non-finite solution) the
    torques are the unconstrained least-squares solution clipped to the
    bounds (G_c or zero if the QP data is not finite), the flag is kept and
    the counter grows.
    """

    def __init__(self, plant, config: TaskSpaceConfig | None = None):
        """``plant`` is the station's finalized plant; the controller uses
        its own default (nominal) context as the model."""
        super().__init__()
        config = config or TaskSpaceConfig()
        config.validate()
        self._config = config
        self._plant = plant
        self._instance = nezha_instance(plant)
        self._ctx = plant.CreateDefaultContext()
        ctx = self._ctx

        def body(name):
            return plant.GetBodyByName(name, self._instance)

        self._torso_frame = body(BASE_BODY).body_frame()
        if plant.num_positions() != plant.num_positions(self._instance):
            raise ValueError("TaskSpaceController: the plant must hold only the robot's "
                             "degrees of freedom (plant_state indices are the plant's)")
        joints = [plant.GetJointByName(n, self._instance) for n in LEG_JOINT_NAMES]
        self._v_idx = np.array([j.velocity_start() for j in joints])
        self._wheel_v_idx = np.array(
            [plant.GetJointByName(n, self._instance).velocity_start() for n in WHEEL_JOINT_NAMES])
        self._nq = plant.num_positions()
        self._wheel_bodies = [body(n) for n in WHEEL_BODIES]
        # The closed-form kinematics of the legs (checked against this plant).
        self._legs = LegKinematics(plant)
        self._m_b = self._legs.m_b
        torso = body(BASE_BODY)
        self._torso_mass = torso.get_mass(ctx)
        self._torso_com = torso.CalcCenterOfMassInBodyFrame(ctx)  # from the hip-axis midpoint
        self._hip_rows = [LEG_JOINT_NAMES.index(n) for n in ("left_hip", "right_hip")]
        self._total_mass = plant.CalcTotalMass(ctx, [self._instance])
        self._gravity = float(np.linalg.norm(plant.gravity_field().gravity_vector()))
        # Precomputed indices and per-call scratch (overwritten every call).
        self._v_rows = self._nq + self._v_idx
        self._wheel_rows = self._nq + self._wheel_v_idx
        w0 = torso.floating_velocities_start_in_v()
        self._w_cols = slice(w0, w0 + 3)  # w_WB's columns in v
        self._vb_cols = slice(w0 + 3, w0 + 6)  # v_WBo's
        nv = plant.num_velocities()
        # Right-hand side of the flight mass-matrix solve: S^T (the joints'
        # unit columns).
        self._rhs_flight = np.zeros((nv, 4), order="F")
        self._rhs_flight[self._v_idx, np.arange(4)] = 1.0
        # The stance KKT system [[M', J'^T], [J', 0]] [X; Lambda] = [S^T; 0]
        # in base coordinates expressed in T (see _joint_model): its right-
        # hand side, and J' with its constant entries (v_T: the identity).
        self._kkt_rhs = np.zeros((nv + 5, 4), order="F")
        self._kkt_rhs[:nv] = self._rhs_flight
        self._J_axles = np.zeros((5, nv))  # (the wheel columns stay zero)
        b = self._vb_cols.start
        self._J_axles[[0, 1, 2, 3, 4], [b, b + 1, b + 2, b, b + 2]] = 1.0
        self._base_to_T = np.eye(nv)  # blockdiag(R_WB, R_WB, I), written each tick
        self._kkt = np.zeros((nv + 5, nv + 5), order="F")  # written each tick
        self._leg_cols = (tuple(self._v_idx[:2]), tuple(self._v_idx[2:]))  # (left, right)
        # F_z of each wheel in the stance gravity model: m g / 2.
        self._half_weight = 0.5 * self._total_mass * self._gravity

        # The flight tilt model (only used with flight_wheel_tilt).
        self._tilt_model = flight_tilt_model(plant) if config.flight_wheel_tilt else None

        # Weights and gains.
        self._kp = np.asarray(config.kp, dtype=float)
        self._kd = np.asarray(config.kd, dtype=float)
        self._w = np.asarray(config.q_weights, dtype=float)
        self._w.flags.writeable = False  # (shared by every TaskSpaceQp)
        self._kp_list, self._kd_list = self._kp.tolist(), self._kd.tolist()
        self._no_disturbance = np.zeros(4)
        self._no_disturbance.flags.writeable = False
        self._limit = config.torque_limit
        # D_c -> the part that is compensated (mirror-mode projection).
        self._D_share = (_MODES * np.asarray(config.disturbance_modes, dtype=float)) @ _MODES.T

        # The QP, set up once; its cost is updated each tick.
        self._qp_H = np.eye(4)
        self._qp_f = np.zeros(4)
        upper = np.full(4, self._limit)
        self._qp = daqp.Model()
        flag, _ = self._qp.setup(self._qp_H, self._qp_f, np.zeros((0, 4)), upper, -upper)
        if flag < 0:
            raise RuntimeError(f"TaskSpaceController: DAQP setup failed ({flag})")

        # Ports.
        n_state = plant.num_multibody_states(self._instance)
        self._plant_state = self.DeclareVectorInputPort("plant_state", n_state)
        self._wslip_state = self.DeclareVectorInputPort("wslip_state", 8)
        standing_L = self.CalcTaskKinematics(
            plant.GetPositionsAndVelocities(ctx, self._instance)).value[0]
        self._reference = self.DeclareAbstractInputPort(
            "reference", AbstractValue.Make(constant_reference(leg_length=standing_L)))
        self._disturbance = self.DeclareVectorInputPort("upper_body_disturbance", 4)
        self._stance_wheel = self.DeclareVectorInputPort("stance_wheel_torque", 2)
        self._safe_mode = self.DeclareVectorInputPort("safe_mode", 1)
        self._standing_L = float(standing_L)

        # One discrete state vector (written once per tick), in _XD_* slices:
        # tau_c (4), the model rate (4), the QP status (exit flag, failures),
        # the wheels (flight flag, torque (2), command (2)) and the last
        # finite plant_state and wslip_state (the guards), from the default
        # (standing) state: at rest, L the standing leg length.
        self._n_plant_state = n_state
        standing_wslip = np.zeros(8)
        standing_wslip[[1, 2]] = WHEEL_RADIUS, standing_L
        self._xd = self.DeclareDiscreteState(np.concatenate([
            np.zeros(_XD_LAST.start),
            plant.GetPositionsAndVelocities(ctx, self._instance), standing_wslip]))
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

        xd = {self.xd_ticket()}
        self._joint_torque = self.DeclareVectorOutputPort(
            "joint_torque", BasicVector(4), self._make_copy(_XD_TORQUE),
            prerequisites_of_calc=xd)
        self._observer_measured = self.DeclareVectorOutputPort(
            "observer_measured", BasicVector(4), self._calc_observer_measured,
            prerequisites_of_calc={self.input_port_ticket(self._plant_state.get_index())})
        self._observer_model_rate = self.DeclareVectorOutputPort(
            "observer_model_rate", BasicVector(4),
            self._make_copy(_XD_MODEL_RATE), prerequisites_of_calc=xd)
        self._qp_status = self.DeclareVectorOutputPort(
            "qp_status", BasicVector(2), self._make_copy(_XD_STATUS),
            prerequisites_of_calc=xd)
        self._wheel_torque = self.DeclareVectorOutputPort(
            "wheel_torque", BasicVector(2), self._calc_wheel_torque,
            prerequisites_of_calc={
                self.xd_ticket(), self.input_port_ticket(self._stance_wheel.get_index())})
        self._wheel_speed_command = self.DeclareVectorOutputPort(
            "wheel_speed_command", BasicVector(2), self._make_copy(_XD_WHEEL_COMMAND),
            prerequisites_of_calc=xd)
        self._flight_mode = self.DeclareVectorOutputPort(
            "flight_mode", BasicVector(1), self._make_copy(_XD_FLIGHT),
            prerequisites_of_calc=xd)

    # ------------------------------------------------------------------
    # Port getters.

    def config(self) -> TaskSpaceConfig:
        return self._config

    def get_plant_state_input_port(self):
        return self._plant_state

    def get_wslip_state_input_port(self):
        return self._wslip_state

    def get_reference_input_port(self):
        return self._reference

    def get_upper_body_disturbance_input_port(self):
        return self._disturbance

    def get_stance_wheel_torque_input_port(self):
        return self._stance_wheel

    def get_safe_mode_input_port(self):
        return self._safe_mode

    def get_joint_torque_output_port(self):
        return self._joint_torque

    def get_observer_measured_output_port(self):
        return self._observer_measured

    def get_observer_model_rate_output_port(self):
        return self._observer_model_rate

    def get_qp_status_output_port(self):
        return self._qp_status

    def get_wheel_torque_output_port(self):
        return self._wheel_torque

    def get_wheel_speed_command_output_port(self):
        return self._wheel_speed_command

    def get_flight_mode_output_port(self):
        return self._flight_mode

    # ------------------------------------------------------------------
    # Model pieces (public for tests and diagnostics).

    def _set_scratch(self, plant_state) -> None:
        self._plant.SetPositionsAndVelocities(self._ctx, self._instance, plant_state)

    def CalcTaskKinematics(self, plant_state) -> TaskKinematics:
        """p, pdot, J_t and Jdot_t qdot_c at ``plant_state`` (see the module doc).

        Here L and Ldot are computed from the kinematics (the controller's PD
        uses the ``wslip_state`` input's values of the same quantities).
        """
        plant_state = np.asarray(plant_state, dtype=float)
        return self._task_kinematics(plant_state, self._legs.evaluate(plant_state))

    def _task_kinematics(self, plant_state, legs: LegState) -> TaskKinematics:
        # legs: the closed-form leg kinematics at plant_state (points in T,
        # so base motion drops out). Scalar arithmetic on 3- and 4-vectors
        # (cheaper than numpy's per-call overhead at this size).
        v_c = plant_state[self._v_rows].tolist()
        (pl, pr), (Jla, Jra), (bl, br) = legs.axle, legs.axle_jacobian, legs.axle_bias
        C, J_C, b_C = legs.m_b_com, legs.m_b_jacobian, legs.m_b_bias
        # Leg vector l in T (m_b CoM C minus the axle midpoint), its Jacobian
        # rows, rate and acceleration bias.
        lx, ly, lz = (C[i] - 0.5 * (pl[i] + pr[i]) for i in range(3))
        Jx, Jy, Jz = ([J_C[i][j] - 0.5 * (Jla[i][j] + Jra[i][j]) for j in range(4)]
                      for i in range(3))
        alx, aly, alz = (b_C[i] - 0.5 * (bl[i] + br[i]) for i in range(3))
        v0, v1, v2, v3 = v_c
        ldx = Jx[0] * v0 + Jx[1] * v1 + Jx[2] * v2 + Jx[3] * v3
        ldy = Jy[0] * v0 + Jy[1] * v1 + Jy[2] * v2 + Jy[3] * v3
        ldz = Jz[0] * v0 + Jz[1] * v1 + Jz[2] * v2 + Jz[3] * v3
        L = math.sqrt(lx * lx + ly * ly + lz * lz)
        ux, uy, uz = lx / L, ly / L, lz / L
        Ldot = ux * ldx + uy * ldy + uz * ldz
        # L = |l|: Ldd = u . ldd + (|ldot|^2 - Ldot^2) / L.
        row_L = [ux * Jx[j] + uy * Jy[j] + uz * Jz[j] for j in range(4)]
        b_L = (ux * alx + uy * aly + uz * alz
               + (ldx * ldx + ldy * ldy + ldz * ldz - Ldot * Ldot) / L)
        # gamma = atan2(l_x, l_z); phi = theta - gamma with theta exogenous.
        rho2 = lx * lx + lz * lz
        gdot = (lz * ldx - lx * ldz) / rho2
        row_phi = [(lx * Jz[j] - lz * Jx[j]) / rho2 for j in range(4)]
        b_g = (lz * alx - lx * alz) / rho2 - 2.0 * gdot * (lx * ldx + lz * ldz) / rho2
        phi, phidot = self._torso_pitch(plant_state, legs.R_WB)
        # Left minus right axle, x and z in T.
        row_dx = [Jla[0][j] - Jra[0][j] for j in range(4)]
        row_dz = [Jla[2][j] - Jra[2][j] for j in range(4)]
        rates = [sum(r[j] * v_c[j] for j in range(4)) for r in (row_L, row_dx, row_dz)]
        return TaskKinematics(
            value=np.array([L, phi, pl[0] - pr[0], pl[2] - pr[2]]),
            rate=np.array([rates[0], phidot, rates[1], rates[2]]),
            jacobian=np.array([row_L, row_phi, row_dx, row_dz]),
            bias=np.array([b_L, -b_g, bl[0] - br[0], bl[2] - br[2]]))

    def _torso_pitch(self, plant_state, R_WB):
        """Torso pitch phi about the heading frame's y axis and its rate (R_WB
        the torso's rotation at plant_state)."""
        psi = math.atan2(R_WB[1, 0], R_WB[0, 0])
        c, s = math.cos(psi), math.sin(psi)
        # R_HB = R_HW R_WB with R_HW = [[c, s, 0], [-s, c, 0], [0, 0, 1]]: its
        # (0, 2) and (2, 2) entries; and the y row of R_HW w_WB.
        phi = math.atan2(c * R_WB[0, 2] + s * R_WB[1, 2], R_WB[2, 2])
        nq = self._nq
        return phi, -s * plant_state[nq] + c * plant_state[nq + 1]

    def CalcJointModel(self, plant_state, mode: ControlMode = ControlMode.STANCE) -> JointModel:
        """H_c and G_c of eq. (wbcmodel) at ``plant_state`` (see the module doc)."""
        plant_state = np.asarray(plant_state, dtype=float)
        self._set_scratch(plant_state)
        return self._joint_model(mode, self._legs.evaluate(plant_state))

    @staticmethod
    def _solve_mass(M, rhs):
        """M^-1 rhs (M the mass matrix: symmetric positive definite)."""
        _, X, info = _dposv(M, rhs)
        if info != 0:  # (not seen) the general solve
            X = np.linalg.inv(M) @ rhs
        return X

    def _joint_model(self, mode: ControlMode, legs: LegState) -> JointModel:
        # The scratch context holds the plant state (for M); legs: the
        # closed-form leg kinematics there.
        M = self._plant.CalcMassMatrix(self._ctx)
        stance = mode == ControlMode.STANCE
        v = self._v_idx
        R_WB = legs.R_WB
        if stance:
            # The joint block A of P = M^-1 - M^-1 J^T (J M^-1 J^T)^-1 J M^-1,
            # J the axle velocities in the torso frame T less the right
            # axle's y_T row (the legs move in T's x-z plane, so at symmetric
            # poses both axles' y_T rates are equal and that row is
            # redundant). With the base velocities expressed in T (v = Tb v',
            # Tb = blockdiag(R_WB, R_WB, I): M' = Tb^T M Tb, J' = J Tb) an
            # axle at p moves with v_T + w_T x p + J_p qdot_c, so J' =
            # (-[p]x, I, J_p); A is the same (Tb leaves the joints alone).
            # A = the joint rows of X in [[M', J'^T], [J', 0]] [X; .] = [S^T; 0].
            Tb = self._base_to_T
            w, b = self._w_cols.start, self._vb_cols.start
            Tb[w:w + 3, w:w + 3] = R_WB
            Tb[b:b + 3, b:b + 3] = R_WB
            (lx, ly, lz), (rx, ry, rz) = legs.axle
            (Jl, _, Jl_z), (Jr, _, Jr_z) = legs.axle_jacobian  # (the y rows are 0)
            J = self._J_axles  # its v_T columns (the identity) are constant
            J[0, w + 1], J[0, w + 2] = lz, -ly  # -[p]x: (0, z, -y), (-z, 0, x),
            J[1, w], J[1, w + 2] = -lz, lx      # (y, -x, 0)
            J[2, w], J[2, w + 1] = ly, -lx
            J[3, w + 1], J[3, w + 2] = rz, -ry  # (the right axle's x, z rows)
            J[4, w], J[4, w + 1] = ry, -rx
            (c0, c1), (c2, c3) = self._leg_cols
            J[0, c0], J[0, c1], J[2, c0], J[2, c1] = Jl[0], Jl[1], Jl_z[0], Jl_z[1]
            J[3, c2], J[3, c3], J[4, c2], J[4, c3] = Jr[2], Jr[3], Jr_z[2], Jr_z[3]
            kkt, n = self._kkt, len(M)
            kkt[:n, :n] = Tb.T @ M @ Tb
            kkt[n:, :n] = J
            kkt[:n, n:] = J.T
            _, _, X, info = _dgesv(kkt, self._kkt_rhs)  # (LAPACK's LU solve, as numpy's)
            if info != 0:
                X = np.linalg.solve(kkt, self._kkt_rhs)  # (raises as before)
            A = X[v]
        else:
            A = self._solve_mass(M, self._rhs_flight)[v]
        # Mobility (inverse inertia) of each mirror mode (_MODES: the pairs
        # (left, right) = joints (0, 2) and (1, 3), together or opposed),
        # v_k^T A v_k = (A_ii + A_jj +- (A_ij + A_ji)) / 2.
        (a00, _, a02, _), (_, a11, _, a13), (a20, _, a22, _), (_, a31, _, a33) = A.tolist()
        mobility = [max(0.5 * m, 1e-9) for m in (
            a00 + a22 + a02 + a20, a11 + a33 + a13 + a31,
            a00 + a22 - a02 - a20, a11 + a33 - a13 - a31)]
        m_hc, m_kc, m_hd, m_kd = mobility
        if self._config.inertia_model == "joint_diagonal":
            # Diagonal in the joints, each joint at its common-mode inertia.
            H = np.diag([1.0 / m_hc, 1.0 / m_kc, 1.0 / m_hc, 1.0 / m_kc])
            Hinv = np.diag([m_hc, m_kc, m_hc, m_kc])
        else:
            # Diagonal in the mirror modes: H_c = V diag(1 / mobility) V^T,
            # which couples each joint with its mirror only.
            H = _mirror_matrix(1.0 / m_hc, 1.0 / m_kc, 1.0 / m_hd, 1.0 / m_kd)
            Hinv = _mirror_matrix(m_hc, m_kc, m_hd, m_kd)
        if stance:
            # The statics of each leg below its joints, loaded by the ground
            # (F = (0, 0, m g / 2) at each axle: J_a^T F, with the axles'
            # world z rows R_WB[2] J_p).
            r20, r21, r22 = R_WB[2].tolist()
            f = self._half_weight
            g0, g1, g2, g3 = legs.gravity
            gravity = np.array([
                -(g0 + f * (r20 * Jl[0] + r22 * Jl_z[0])),
                -(g1 + f * (r20 * Jl[1] + r22 * Jl_z[1])),
                -(g2 + f * (r20 * Jr[2] + r22 * Jr_z[2])),
                -(g3 + f * (r20 * Jr[3] + r22 * Jr_z[3]))])
            # The hips' common part from the statics of the torso above them:
            # both hips share its gravity moment about their common axis.
            # (The leg-side value differs from it by the whole robot's moment
            # imbalance while the wheels balance it dynamically.)
            r_x = R_WB[0] @ self._torso_com
            common = 0.5 * self._torso_mass * self._gravity * r_x
            hl, hr = self._hip_rows
            half_difference = 0.5 * (gravity[hl] - gravity[hr])
            gravity[hl], gravity[hr] = common + half_difference, common - half_difference
        else:
            gravity = np.zeros(4)
        return JointModel(inertia=H, inertia_inverse=Hinv, gravity=gravity,
                          mode_inertia=1.0 / np.array(mobility))

    def CalcQp(self, context) -> TaskSpaceQp:
        """The reduced QP for the inputs in ``context`` (this system's context)."""
        return self._calc_qp(context, self._plant_state.Eval(context),
                             self._wslip_state.Eval(context), self._reference.Eval(context))

    def _calc_qp(self, context, x, wslip, reference: TrackingReference,
                 legs: LegState | None = None) -> TaskSpaceQp:
        # x, wslip, reference: this system's inputs in context (legs: the leg
        # kinematics at x, if already at hand). Sets the scratch context to x.
        mode = reference.mode
        stance = mode == ControlMode.STANCE
        tilt_task = not stance and self._config.flight_tilt_task
        t = context.get_time()
        if tilt_task:
            sample = reference.sample(t)
            L_ref = (sample.leg_length, sample.leg_length_rate, sample.leg_length_accel)
        else:
            L_ref = reference.leg_length_sample(t)
        if not math.isfinite(sum(L_ref)):  # (a guard)
            L_ref = (self._standing_L, 0.0, 0.0)
        # D_c (its compensated modes) in stance only: the observer holds its
        # stance estimate through a flight, where it does not apply. Not in
        # the safe mode, and a non-finite estimate counts as zero.
        D = self._no_disturbance
        if stance and self._disturbance.HasValue(context) and not self._safe(context):
            D_c = self._disturbance.Eval(context)
            if math.isfinite(D_c.sum()):
                D = self._D_share @ D_c
        self._set_scratch(x)
        if legs is None:
            legs = self._legs.evaluate(x)
        model = self._joint_model(mode, legs)
        kin = self._task_kinematics(x, legs)
        p, pdot = kin.value.tolist(), kin.rate.tolist()
        p[0], pdot[0] = float(wslip[2]), float(wslip[6])  # measured L, Ldot (W-SLIP state)
        # References: (L*, 0, 0, 0) and its derivatives.
        p_ref, pdot_ref, pdd_ref = [L_ref[0], 0.0, 0.0, 0.0], [L_ref[1], 0.0, 0.0, 0.0], \
            [L_ref[2], 0.0, 0.0, 0.0]
        if tilt_task:
            # In flight no wheel torque can tilt the robot: the hips swing the
            # legs instead. The second task becomes the leg tilt theta = phi +
            # gamma(q_c) with the torso pitch phi exogenous (free), tracking the
            # reference's tilt (the landing angle), so its row is +dgamma/dq_c.
            kin.jacobian[1] *= -1.0
            kin.bias[1] *= -1.0
            p[1], pdot[1] = float(wslip[3]), float(wslip[7])
            p_ref[1], pdot_ref[1] = sample.tilt, sample.tilt_rate
        # Eq. (stancecontrolPD).
        kp, kd = self._kp_list, self._kd_list
        rdd = np.array([pdd_ref[i] + kp[i] * (p_ref[i] - p[i]) + kd[i] * (pdot_ref[i] - pdot[i])
                        for i in range(4)])
        # qdd = H^-1 (tau - G) + D  =>  J qdd + b - rdd = A tau - c.
        Hinv = model.inertia_inverse
        A = kin.jacobian @ Hinv
        c = rdd - kin.bias - kin.jacobian @ (D - Hinv @ model.gravity)
        return TaskSpaceQp(A=A, c=c, weights=self._w,
                           regularization=self._config.torque_regularization,
                           limit=self._limit, task_accel=rdd, kinematics=kin, model=model,
                           disturbance=D)

    def SolveQp(self, qp: TaskSpaceQp) -> tuple[np.ndarray, int, bool]:
        """Solves ``qp`` with the controller's DAQP workspace.

        Returns (tau_c, exit flag, ok); when not ok, tau_c is the clipped
        unconstrained solution (G_c, or zero, if the data is not finite).
        """
        WA = qp.A * qp.weights[:, None]
        np.matmul(qp.A.T, WA, out=self._qp_H)
        self._qp_H.flat[::5] += qp.regularization  # the diagonal
        np.matmul(-WA.T, qp.c, out=self._qp_f)
        # (A finite sum has only finite terms; otherwise check each.)
        finite = (math.isfinite(self._qp_H.sum() + self._qp_f.sum())
                  or bool(np.isfinite(self._qp_H).all() and np.isfinite(self._qp_f).all()))
        flag, tau = QP_NOT_FINITE, None
        if finite:
            self._qp.update(H=self._qp_H, f=self._qp_f)
            tau, _, flag, _ = self._qp.solve()
            tau = np.asarray(tau, dtype=float)
            if not (math.isfinite(tau.sum()) or np.isfinite(tau).all()):
                flag = QP_NOT_FINITE
        ok = flag >= QP_OK
        if not ok:
            tau = (np.linalg.lstsq(self._qp_H, -self._qp_f, rcond=None)[0] if finite
                   else qp.model.gravity.copy())
            if not np.all(np.isfinite(tau)):
                tau = np.zeros(4)
            tau = np.clip(tau, -qp.limit, qp.limit)
        return tau, int(flag), bool(ok)

    # ------------------------------------------------------------------
    # Events and outputs.

    def _safe(self, context) -> bool:
        return self._safe_mode.HasValue(context) and self._safe_mode.Eval(context)[0] != 0.0

    def _finite_inputs(self, last, x, wslip):
        """(plant_state, wslip_state) with each non-finite entry replaced by the
        ``last`` finite one (the guards); also the new last-finite vector."""
        both = np.concatenate([x, wslip])
        if not math.isfinite(both.sum()):
            bad = ~np.isfinite(both)
            both[bad] = last[bad]
        n = self._n_plant_state
        return both[:n], both[n:], both

    def _update(self, context, discrete_state):
        # Each input is evaluated once per tick.
        old = context.get_discrete_state(self._xd).get_value()
        new = np.empty(len(old))
        x, wslip, new[_XD_LAST] = self._finite_inputs(
            old[_XD_LAST], self._plant_state.Eval(context), self._wslip_state.Eval(context))
        reference = self._reference.Eval(context)
        legs = self._legs.evaluate(x)
        qp = self._calc_qp(context, x, wslip, reference, legs)
        tau, flag, ok = self.SolveQp(qp)
        model = qp.model
        new[_XD_TORQUE] = tau
        new[_XD_MODEL_RATE] = model.inertia_inverse @ (tau - model.gravity)
        new[_XD_STATUS] = flag, old[_XD_STATUS.stop - 1] + (0.0 if ok else 1.0)
        flight = reference.mode == ControlMode.FLIGHT
        # (The scratch context holds x since _calc_qp.)
        command, rate = self._wheel_speed(x, legs)
        if flight:
            c = self._config
            if self._tilt_model is not None and not self._safe(context):
                command = command + self.CalcFlightWheelTiltOffset(
                    context.get_time(), reference, x, wslip, command)
            wheel = np.clip(c.wheel_speed_gain * (command - rate),
                            -c.wheel_torque_limit, c.wheel_torque_limit)
            if not math.isfinite(wheel[0] + wheel[1]):  # (a guard)
                wheel[:] = 0.0
            new[_XD_WHEEL_TORQUE] = wheel
        else:
            new[_XD_WHEEL_TORQUE] = 0.0
        new[_XD_FLIGHT] = 1.0 if flight else 0.0
        new[_XD_WHEEL_COMMAND] = command
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)
        return EventStatus.Succeeded()

    def CalcFlightWheelTiltOffset(self, t: float, reference: TrackingReference, plant_state,
                                  wslip_state, rolling_command) -> np.ndarray:
        """The wheel joint-rate offsets (left, right) [rad/s] of the flight
        wheel tilt law at time ``t`` (module doc, "Flight tilt by the wheels");
        ``rolling_command`` holds the joint rates at the ground speed. The
        scratch context must hold ``plant_state``."""
        model, c = self._tilt_model, self._config
        if model is None:
            return np.zeros(2)
        plant, ctx = self._plant, self._ctx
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
        t_hold = t_td - c.flight_wheel_return_time
        if t >= t_hold:
            return np.zeros(2)
        R_WB = plant.EvalBodyPoseInWorld(ctx, self._torso_frame.body()).rotation().matrix()
        psi = math.atan2(R_WB[1, 0], R_WB[0, 0])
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
        limit = c.flight_wheel_max_rate
        lo = float(np.max(-limit - rolling_command))
        hi = float(np.min(limit - rolling_command))
        return np.full(2, min(max(offset, lo), hi) if lo <= hi else 0.0)

    def _wheel_speed(self, plant_state, legs: LegState):
        """Flight wheel joint-rate command (left, right) and the joint rates.

        A wheel meets the ground at its speed when its spin about its axle in
        world is omega* = c_xdot / r; the joint rate is that minus the shank's
        spin about the same axis. ``legs``: the leg kinematics at plant_state.
        """
        R_WB = legs.R_WB
        psi = math.atan2(R_WB[1, 0], R_WB[0, 0])
        c_dot = legs.com_velocity
        omega = (c_dot[0] * math.cos(psi) + c_dot[1] * math.sin(psi)) / WHEEL_RADIUS
        command = np.array([omega - spin for spin in legs.shank_spin])
        rates = plant_state[self._wheel_rows]
        return command, rates

    def _make_copy(self, s: slice):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._xd).get_value()[s])
        return calc

    def _calc_observer_measured(self, context, output):
        output.SetFromVector(self._plant_state.Eval(context)[self._nq + self._v_idx])

    def _calc_wheel_torque(self, context, output):
        xd = context.get_discrete_state(self._xd).get_value()
        if xd[_XD_FLIGHT.start] > 0.5:
            output.SetFromVector(xd[_XD_WHEEL_TORQUE])
        elif self._stance_wheel.HasValue(context):
            output.SetFromVector(self._stance_wheel.Eval(context))
        else:
            output.SetFromVector(np.zeros(2))


class ActuationMux(LeafSystem):
    """Joint torques (4) + wheel torques (2) -> the station's ``actuation`` (6).

    .. pydrake_system::

        name: ActuationMux
        input_ports:
        - joint_torque
        - wheel_torque
        output_ports:
        - actuation

    ``joint_torque`` is (left_hip, left_knee, right_hip, right_knee),
    ``wheel_torque`` (left_wheel, right_wheel); ``actuation`` is in
    :data:`~wslip_drake.station.ACTUATOR_NAMES` order. No clipping (the
    plant clamps to the effort limits). Direct feedthrough. A last guard: a
    non-finite entry (which the controllers never output) becomes zero, so
    no NaN ever reaches the plant.
    """

    def __init__(self):
        super().__init__()
        self._joint = self.DeclareVectorInputPort("joint_torque", 4)
        self._wheel = self.DeclareVectorInputPort("wheel_torque", 2)
        self._joint_rows = np.array([ACTUATOR_NAMES.index(n) for n in LEG_JOINT_NAMES])
        self._wheel_rows = np.array([ACTUATOR_NAMES.index(n) for n in WHEEL_JOINT_NAMES])
        self._u = np.zeros(len(ACTUATOR_NAMES))
        assert sorted([*self._joint_rows, *self._wheel_rows]) == list(range(len(ACTUATOR_NAMES)))
        self._actuation = self.DeclareVectorOutputPort(
            "actuation", BasicVector(len(ACTUATOR_NAMES)), self._calc,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_joint_torque_input_port(self):
        return self._joint

    def get_wheel_torque_input_port(self):
        return self._wheel

    def get_actuation_output_port(self):
        return self._actuation

    def _calc(self, context, output):
        u = self._u  # scratch, every entry overwritten (SetFromVector copies)
        u[self._joint_rows] = self._joint.Eval(context)
        u[self._wheel_rows] = self._wheel.Eval(context)
        if not math.isfinite(u.sum()):
            u[~np.isfinite(u)] = 0.0
        output.SetFromVector(u)
