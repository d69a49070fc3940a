"""The two-wheeled inverted pendulum (T-WIP) model of Nezha, eq. (twip).

Paper Sec. V: the wheel torques are designed on a T-WIP with state
x_c = (theta, thetadot, v, psidot) -- tilt, tilt rate, forward speed along the
heading, yaw rate -- linearised about the reference as
e_c' = A_c(x_ref, L*, tau*) e_c + B_c(x_ref, L*, tau*) (dtau_w + d_w).

The model
---------
The T-WIP here is Nezha with its hips and knees locked at the joint pose of
leg length L (:func:`leg_joint_angles`), rolling without slip on flat ground:

- a pendulum P = every non-wheel link (torso, thighs *and* shanks: the shanks
  pitch with the legs, so they belong to the pendulum although the W-SLIP
  lumps them into m_w), with mass m_p, CoM c = (c_x, 0, c_z) from the axle
  midpoint and central inertia (I_xx, I_yy, I_zz, I_xz), all in the *leg
  frame* (z from the axle midpoint towards the m_b CoM, y along the axle);
- two wheels of mass m_w, spin inertia I_a, diametral inertia I_d, radius r,
  at y = +-b from the axle midpoint (left at +b);
- the tilt theta is the leg frame's pitch from the vertical, i.e. the W-SLIP
  leg angle of the m_b CoM (what :class:`~wslip_drake.projection.StateProjection`
  outputs as ``tilt``); psi is the heading, v the axle midpoint's speed along it;
- inputs: the wheel joint torques (tau_l, tau_r), each acting +tau on its
  wheel and -tau on P about the axle (positive rolls forward).

Every number comes from the URDF through a MultibodyPlant
(:func:`twip_params_from_plant`: ``CalcSpatialInertia`` of the pendulum's
links at that joint pose, the wheel bodies' inertias, the wheel positions).

Equations (Kane's method with generalised speeds u = (v, psidot, thetadot);
the rolling contact forces do no work; p_x = c_x cos(theta) + c_z sin(theta)
and p_z = -c_x sin(theta) + c_z cos(theta) are the pendulum CoM's forward and
vertical offsets from the axle in the heading frame, s = sin(theta),
c = cos(theta), tau_s = tau_l + tau_r, tau_d = tau_r - tau_l)::

    M_v v' + m_p p_z theta''            = tau_s / r + m_p p_x (thetadot^2 + psidot^2)
    m_p p_z v' + (I_yy + m_p |c|^2) theta'' = m_p g p_x - tau_s + (m_p p_x p_z + I_sc) psidot^2

    I_psi(theta) psi'' = (b / r) tau_d - m_p p_x psidot (v + 2 p_z thetadot)
                         - 2 I_sc(theta) thetadot psidot

with M_v = m_p + 2 m_w + 2 I_a / r^2, I_sc = (I_xx - I_zz) s c - I_xz cos(2 theta),
I_psi = m_p p_x^2 + I_xx s^2 - 2 I_xz s c + I_zz c^2 + 2 (m_w b^2 + I_d + I_a b^2 / r^2).
The pitch/forward block is the classic Kim & Kwon T-WIP; yaw decouples in
the mass matrix and couples through the velocity terms. With c_x = I_xz = 0
and psidot = 0 it reduces to the textbook planar wheeled pendulum.

Jacobians: :func:`twip_linearization` differentiates :func:`twip_dynamics`
by the complex step, f'(x) = Im f(x + i h) / h with h = 1e-30 -- exact to
rounding (no subtraction, so no truncation or cancellation error), and
vectorised over a time grid, which the TV-LQR needs at 25 Hz.

Where the pendulum's CoM is
---------------------------
With the shanks ahead of the axle the pendulum's CoM leans
``com_offset_angle`` = atan2(c_x, c_z) (about +0.5 deg standing) ahead of the
m_b CoM, so the T-WIP's balance point is theta = -com_offset_angle, not 0.
:class:`~wslip_drake.control.tvlqr.TvlqrWheelController` accounts for it.
"""

import math
from dataclasses import dataclass, fields

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import SpatialInertia
from scipy.optimize import fsolve

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.station import (
    BASE_BODY,
    LEG_JOINT_NAMES,
    M_B_BODIES,
    STANDING_HIP_ANGLE,
    STANDING_KNEE_ANGLE,
    WHEEL_BODIES,
    WHEEL_RADIUS,
    nezha_instance,
)

#: Complex-step size for :func:`twip_linearization`.
_COMPLEX_STEP = 1e-30


@dataclass
class TwipParams:
    """T-WIP parameters at one leg length (or arrays of them, one per grid point).

    Not a config: computed from the plant by :func:`twip_params_from_plant`.
    Fields may be floats or equal-length arrays (then every model function is
    vectorised over them).
    """

    # W-SLIP leg length L [m] (axle midpoint to m_b CoM) this pose has.
    leg_length: float
    # Pendulum mass m_p [kg]: every link but the wheels.
    pendulum_mass: float
    # Pendulum CoM from the axle midpoint along the leg frame's x (forward) [m].
    com_x: float
    # Pendulum CoM from the axle midpoint along the leg frame's z [m].
    com_z: float
    # Pendulum central inertia about the leg frame's x axis (roll) [kg m^2].
    inertia_xx: float
    # Pendulum central inertia about y (pitch) [kg m^2].
    inertia_yy: float
    # Pendulum central inertia about z [kg m^2].
    inertia_zz: float
    # Pendulum central product of inertia xz [kg m^2] (I = [[xx, 0, xz], ...]).
    inertia_xz: float
    # Mass of one wheel m_w [kg].
    wheel_mass: float
    # One wheel's inertia about its axle I_a [kg m^2].
    wheel_axial_inertia: float
    # One wheel's inertia about a diameter I_d [kg m^2].
    wheel_diametral_inertia: float
    # Wheel radius r [m].
    wheel_radius: float
    # Half the track width b [m]: each wheel centre is b from the axle midpoint.
    half_track: float
    # Gravity g [m/s^2].
    gravity: float
    # Hip angle of this pose, both legs [rad].
    hip_angle: float
    # Knee angle of this pose, both legs [rad].
    knee_angle: float

    @property
    def com_offset_angle(self):
        """atan2(c_x, c_z) [rad]: the pendulum CoM's lean ahead of the m_b CoM."""
        return np.arctan2(self.com_x, self.com_z)

    @property
    def forward_mass(self):
        """M_v = m_p + 2 m_w + 2 I_a / r^2 [kg], the forward inertia."""
        r = self.wheel_radius
        return self.pendulum_mass + 2.0 * self.wheel_mass + 2.0 * self.wheel_axial_inertia / r**2


@dataclass
class TwipConfig:
    """The leg-length table of :class:`TwipModel`."""

    # Shortest tabulated leg length [m] (knee folds to its 2.32 rad limit near 0.35 m).
    leg_length_min: float = bounded(0.40, 0.3, 0.9, lo_open=True)
    # Longest tabulated leg length [m] (straight legs give 0.891 m).
    leg_length_max: float = bounded(0.88, 0.3, 0.89)
    # Table spacing [m]; parameters are interpolated linearly in between.
    leg_length_step: float = bounded(0.01, 0.0, 0.1, lo_open=True)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        if self.leg_length_max <= self.leg_length_min:
            raise ConfigError(
                f"{prefix}leg_length_max: {self.leg_length_max:g} must exceed "
                f"leg_length_min {self.leg_length_min:g}"
            )


# ---------------------------------------------------------------------------
# Parameters from the plant.


class _Pose:
    """Scratch kinematics of one plant: torso upright at the origin."""

    def __init__(self, plant):
        self.plant = plant
        instance = nezha_instance(plant)
        self.context = plant.CreateDefaultContext()
        self.base = plant.GetBodyByName(BASE_BODY, instance)
        self.joints = [plant.GetJointByName(n, instance) for n in LEG_JOINT_NAMES]
        self.wheels = [plant.GetBodyByName(n, instance) for n in WHEEL_BODIES]
        self.m_b = [plant.GetBodyByName(n, instance).index() for n in M_B_BODIES]
        wheel_indices = {w.index() for w in self.wheels}
        self.pendulum = [i for i in plant.GetBodyIndices(instance) if i not in wheel_indices]

    def set(self, hip: float, knee: float) -> None:
        for joint in self.joints:
            joint.set_angle(self.context, hip if joint.name().endswith("hip") else knee)
        self.plant.SetFreeBodyPose(self.context, self.base, RigidTransform())

    def axle_midpoint(self) -> np.ndarray:
        return 0.5 * sum(
            self.plant.EvalBodyPoseInWorld(self.context, w).translation() for w in self.wheels
        )

    def leg_vector(self) -> np.ndarray:
        """m_b CoM minus the axle midpoint, in world."""
        world = self.plant.world_frame()
        p_C = self.plant.CalcSpatialInertia(self.context, world, self.m_b).get_com()
        return p_C - self.axle_midpoint()


def leg_joint_angles(plant, leg_length: float) -> tuple[float, float]:
    """(hip, knee) angles, both legs, giving W-SLIP leg length ``leg_length``
    with the torso upright and the m_b CoM straight above the axle midpoint
    (theta = 0) -- the convention of the standing pose.

    Raises ValueError if the leg cannot reach that length.
    """
    pose = _Pose(plant)

    def residual(angles):
        pose.set(*angles)
        leg = pose.leg_vector()
        return [leg[0], math.hypot(leg[0], leg[2]) - leg_length]

    angles, info, ok, msg = fsolve(
        residual, [STANDING_HIP_ANGLE, STANDING_KNEE_ANGLE], full_output=True, xtol=1e-12)
    hip, knee = (float(a) for a in angles)
    if ok != 1 or max(abs(r) for r in residual(angles)) > 1e-9:
        raise ValueError(f"leg length {leg_length:g} m is not reachable: {msg}")
    for joint in pose.joints:
        angle = hip if joint.name().endswith("hip") else knee
        if not joint.position_lower_limits()[0] <= angle <= joint.position_upper_limits()[0]:
            raise ValueError(
                f"leg length {leg_length:g} m needs {joint.name()} = {angle:.3f} rad, "
                "outside its limits")
    return hip, knee


def twip_params_from_plant(plant, leg_length: float) -> TwipParams:
    """The T-WIP parameters of the robot in ``plant`` at leg length L.

    The joints are set by :func:`leg_joint_angles`; the pendulum's spatial
    inertia is Drake's composite ``CalcSpatialInertia`` of all non-wheel links
    at that pose, rotated into the leg frame (which is exactly world-aligned
    when the solved theta is 0; the rotation removes the solver's residue).
    """
    hip, knee = leg_joint_angles(plant, leg_length)
    pose = _Pose(plant)
    pose.set(hip, knee)
    ctx = pose.context
    world = plant.world_frame()
    p_A = pose.axle_midpoint()
    leg = pose.leg_vector()
    theta0 = math.atan2(leg[0], leg[2])
    R_WL = RotationMatrix.MakeYRotation(theta0)  # leg frame L in world
    M_WoW: SpatialInertia = plant.CalcSpatialInertia(ctx, world, pose.pendulum)
    p_com_W = M_WoW.get_com()
    I_cm_W = M_WoW.Shift(p_com_W).CalcRotationalInertia().CopyToFullMatrix3()
    R = R_WL.matrix()
    I_L = R.T @ I_cm_W @ R
    c_L = R.T @ (p_com_W - p_A)

    wheel_inertias = []
    for wheel in pose.wheels:
        M_w = wheel.CalcSpatialInertiaInBodyFrame(ctx)
        # The wheel frame's origin is on the axle; its CoM must be there too.
        assert np.linalg.norm(M_w.get_com()) < 1e-12, "wheel CoM off its axle"
        wheel_inertias.append((M_w.get_mass(),
                               M_w.CalcRotationalInertia().CopyToFullMatrix3()))
    (m_w, I_w), _ = wheel_inertias
    p_wheels = [plant.EvalBodyPoseInWorld(ctx, w).translation() for w in pose.wheels]
    half_track = 0.5 * float(np.linalg.norm(p_wheels[0] - p_wheels[1]))
    return TwipParams(
        leg_length=float(np.linalg.norm(leg)),
        pendulum_mass=float(M_WoW.get_mass()),
        com_x=float(c_L[0]),
        com_z=float(c_L[2]),
        inertia_xx=float(I_L[0, 0]),
        inertia_yy=float(I_L[1, 1]),
        inertia_zz=float(I_L[2, 2]),
        inertia_xz=float(I_L[0, 2]),
        wheel_mass=float(m_w),
        wheel_axial_inertia=float(I_w[1, 1]),
        wheel_diametral_inertia=float(0.5 * (I_w[0, 0] + I_w[2, 2])),
        wheel_radius=WHEEL_RADIUS,
        half_track=half_track,
        gravity=float(-plant.gravity_field().gravity_vector()[2]),
        hip_angle=hip,
        knee_angle=knee,
    )


# ---------------------------------------------------------------------------
# Dynamics and linearisation.


def twip_dynamics(p: TwipParams, x, tau):
    """x_c' = f(x_c, tau) of the nonlinear T-WIP (module docstring).

    ``x`` = (theta, thetadot, v, psidot) has shape (4,) or (4, N); ``tau`` =
    (tau_l, tau_r) [N m] has shape (2,) or (2, N); ``p``'s fields are floats
    or length-N arrays. Real or complex (for the complex step). Returns the
    same leading shape as ``x``.
    """
    th, thd, v, psid = x[0], x[1], x[2], x[3]
    tau_s = tau[0] + tau[1]
    tau_d = tau[1] - tau[0]
    m, cx, cz = p.pendulum_mass, p.com_x, p.com_z
    Ixx, Iyy, Izz, Ixz = p.inertia_xx, p.inertia_yy, p.inertia_zz, p.inertia_xz
    r, b, g = p.wheel_radius, p.half_track, p.gravity
    s, c = np.sin(th), np.cos(th)
    px = cx * c + cz * s
    pz = -cx * s + cz * c
    I_sc = (Ixx - Izz) * s * c - Ixz * (c * c - s * s)
    # Pitch/forward block: [[M_v, m pz], [m pz, I_yy + m |c|^2]] (v', theta'') = rhs.
    M11 = p.forward_mass
    M12 = m * pz
    M22 = Iyy + m * (cx * cx + cz * cz)
    rhs_v = tau_s / r + m * px * (thd * thd + psid * psid)
    rhs_th = m * g * px - tau_s + (m * px * pz + I_sc) * psid * psid
    det = M11 * M22 - M12 * M12
    vdot = (M22 * rhs_v - M12 * rhs_th) / det
    thdd = (M11 * rhs_th - M12 * rhs_v) / det
    I_psi = (m * px * px + Ixx * s * s - 2.0 * Ixz * s * c + Izz * c * c
             + 2.0 * (p.wheel_mass * b * b + p.wheel_diametral_inertia
                      + p.wheel_axial_inertia * b * b / (r * r)))
    psidd = ((b / r) * tau_d - m * px * psid * (v + 2.0 * pz * thd)
             - 2.0 * I_sc * thd * psid) / I_psi
    return np.stack(np.broadcast_arrays(thd, thdd, vdot, psidd))


def twip_linearization(p: TwipParams, x_ref, tau_ref):
    """(A_c, B_c) = (df/dx, df/dtau) at (x_ref, tau_ref), eq. (twip).

    Exact (complex step). For ``x_ref`` of shape (4,) returns A (4, 4) and
    B (4, 2); for (4, N) returns A (N, 4, 4) and B (N, 4, 2).
    """
    x_ref = np.asarray(x_ref, dtype=float)
    tau_ref = np.asarray(tau_ref, dtype=float)
    single = x_ref.ndim == 1
    x = x_ref.reshape(4, -1)
    u = np.broadcast_to(tau_ref.reshape(2, -1), (2, x.shape[1]))
    z = np.concatenate([x, u]).astype(complex)
    jac = np.empty((x.shape[1], 4, 6))
    for j in range(6):
        zj = z.copy()
        zj[j] += 1j * _COMPLEX_STEP
        jac[:, :, j] = (twip_dynamics(p, zj[:4], zj[4:]).imag / _COMPLEX_STEP).T
    A, B = jac[:, :, :4], jac[:, :, 4:]
    return (A[0], B[0]) if single else (A, B)


class TwipModel:
    """The T-WIP of one plant, tabulated over leg length.

    :func:`twip_params_from_plant` needs a small root solve per leg length,
    too slow for a TV-LQR over a plan at 25 Hz, so the constructor tabulates
    the parameters on a leg-length grid and :meth:`params` interpolates
    linearly (they vary smoothly; the spacing error is checked in the tests).
    """

    def __init__(self, plant, config: TwipConfig | None = None):
        config = config or TwipConfig()
        self.config = config
        n = int(round((config.leg_length_max - config.leg_length_min) / config.leg_length_step))
        self.leg_lengths = np.linspace(config.leg_length_min, config.leg_length_max, n + 1)
        table = [twip_params_from_plant(plant, L) for L in self.leg_lengths]
        self._names = [f.name for f in fields(TwipParams)]
        self._table = {name: np.array([getattr(t, name) for t in table])
                       for name in self._names}

    def params(self, leg_length) -> TwipParams:
        """Parameters at ``leg_length`` (float or array), clamped to the table."""
        L = np.clip(leg_length, self.leg_lengths[0], self.leg_lengths[-1])
        values = {name: np.interp(L, self.leg_lengths, self._table[name])
                  for name in self._names}
        if np.ndim(L) == 0:
            values = {name: float(v) for name, v in values.items()}
        return TwipParams(**values)

    def dynamics(self, x, leg_length, tau):
        """:func:`twip_dynamics` at the (interpolated) leg length."""
        return twip_dynamics(self.params(leg_length), np.asarray(x), np.asarray(tau))

    def linearize(self, x_ref, leg_length, tau_ref):
        """(A_c, B_c) of eq. (twip) at (x_ref, L*, tau*); shapes as
        :func:`twip_linearization` (``leg_length`` scalar or length N)."""
        return twip_linearization(self.params(leg_length), x_ref, tau_ref)
