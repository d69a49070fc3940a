"""TV-LQR wheel controller, eq. (wheelcontrol) of the paper (Sec. V).

The wheel torques track the reference's T-WIP state with

    tau_w = tau_w* + dtau_w,    dtau_w = -K(t) e_c - B_c^+ D_w,    e_c = x_c - x_c^ref(t),

on the T-WIP of :mod:`wslip_drake.control.twip` linearised along the plan,
eq. (twip): e_c' = A_c(t) e_c + B_c(t) (dtau_w + d_w), with
A_c(t), B_c(t) = A_c, B_c(x_c^ref(t), L*(t), tau_w*(t)). D_w is the T-WIP
disturbance observer's estimate of B_c d_w (eq. dob); tau_w* (the W-SLIP's
total wheel torque) is split equally between the wheels.

Gains
-----
K(t) = R^-1 B_c(t)^T S(t) from the finite-horizon continuous Riccati equation

    -S' = A_c^T S + S A_c - S B_c R^-1 B_c^T S + Q,    S(t_f) = S_inf(t_f),

integrated backwards by our own fixed-step RK4 over a grid of the plan
(``riccati_step``; A_c and B_c evaluated exactly at the nodes and the
midpoints). The terminal cost S_inf(t_f) is the infinite-horizon (CARE)
solution at the plan's end, where the reference holds still, so the
schedule blends into the held reference's LQR; for a constant reference
(balancing, driving, turning) S = S_inf and K is exactly the infinite-horizon
LQR gain. Plans longer than ``horizon`` use a receding horizon (recomputed at
every gain tick). Drake's ``FiniteHorizonLinearQuadraticRegulator`` is not
used: it linearises a System by AutoDiffXd, which a Python LeafSystem model
does not support, and its time-varying-linear-system form would need the
plan's A_c(t), B_c(t) as trajectories anyway -- which is what this module
builds; an explicit recursion keeps the computation and its cost visible.

Timing (all state in the Context)
---------------------------------
- A 500 Hz periodic *discrete* update (``period``) computes the wheel torques
  (saturated at +-``wheel_torque_limit`` each: the plant would clamp them
  silently; with traction control, ``slip_gain`` > 0, also within
  :func:`traction_bounds` of the ``wheel_slip`` input), e_c and the
  observer's model rate A_c e_c + B_c dtau_w (with the saturated dtau_w, or
  the ``applied_actuation`` input's when connected), and holds them in
  discrete state; every output
  reads only that state. With the station's 1 ms discrete plant the torque
  computed from the state at t_k is first applied by the plant step at
  t_k + 1 ms and held until t_k + 3 ms (simultaneous events see the
  pre-update state): 1 ms pure delay plus the 2 ms hold. The observer reads
  e_c and the model rate one tick later, consistently; over its 2 ms step the
  plant applies the previous tick's torque for the first 1 ms, which the
  model rate (this tick's dtau_w, as in eq. dob) does not include.
- The gain schedule lives in abstract state, rebuilt by a periodic
  *unrestricted* update at 25 Hz (``gain_period``, offset ``gain_offset`` so
  that it runs just after 25 Hz planners at multiples of 0.04 s publish) only
  when the reference's ``version`` changes (or its receding horizon needs
  refreshing), plus once at initialisation. The 500 Hz path never copies the
  schedule or the plan (unrestricted updates deep-copy abstract state). Between
  a version change and the next gain tick the previous gains are used.

Pendulum CoM
------------
The robot's pendulum (torso, thighs and shanks) has its CoM
``com_offset_angle`` ahead of the m_b CoM that the tilt measures, so with
``track_pendulum_com`` the controller tracks theta* - com_offset_angle(L*):
the whole pendulum's CoM, not just m_b's, at the planned angle. Tracking theta*
itself (False) cannot be an equilibrium: with no integral action the LQR then
settles at a steady speed error (about 6 cm/s when balancing in the station).

In flight (``reference.mode`` FLIGHT) there is no wheel feedback: the output is
tau_w*/2 per wheel and K = 0. After touchdown, until the next gain tick
rebuilds the schedule for the landing reference, the fixed balance gain of
the safe mode (below) stands in for the flight's K = 0.

Safe balance mode and guards
----------------------------
While the optional ``safe_mode`` input is nonzero (the phase switcher latches
it on an invalid estimate) the controller ignores D_w and uses one fixed
gain, the infinite-horizon LQR balancing upright and at rest at
``safe_leg_length`` (default: the plant's default pose), on the reference's
(the fallback's) x_c^ref. Always, whatever the mode: a non-finite entry of
``twip_state`` is replaced by the last finite measurement of it (held in
discrete state), a non-finite D_w counts as zero, and a non-finite torque
(which no finite input makes) becomes the feed-forward or zero, so the
output is always finite and within the torque limit.

Compiled arithmetic
-------------------
The 500 Hz control law (gain interpolation, eq. wheelcontrol with the
unmatched compensation, saturation, model rate) is ``wheel_control_kernel``,
compiled with numba (:mod:`wslip_drake.compiled`), as are the Riccati sweep
(:mod:`.riccati`) and the gain interpolation (:mod:`.gain_schedule`); the
reference sampling and the port reads stay in Python.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, void
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from wslip_drake.compiled import (
    BOOL,
    FLOAT,
    INT,
    MATRIX,
    OUT_MATRIX,
    OUT_VECTOR,
    VECTOR,
    FlatLayout,
)
from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.config_loader import validate as validate_config
from wslip_drake.control.gain_schedule import (
    G_A,
    G_B,
    G_B_PINV,
    G_K,
    N_GAINS,
    GainSchedule,
    packed_gains_into,
    plan_is_constant,
)
from wslip_drake.control.references import (
    S_FORWARD_SPEED,
    S_LEG_LENGTH,
    S_TILT,
    S_TILT_RATE,
    S_WHEEL_TORQUE,
    S_YAW_RATE,
    ControlMode,
    TrackingReference,
    constant_reference,
)
from wslip_drake.control.riccati import lqr_gain, riccati_backward
from wslip_drake.control.twip import TwipConfig, TwipModel
from wslip_drake.linalg import dot, matvec
from wslip_drake.station import (
    ACTUATOR_NAMES,
    M_B_BODIES,
    WHEEL_BODIES,
    WHEEL_JOINT_NAMES,
    nezha_instance,
)

#: Largest steady lean the unmatched compensation may add [rad]. A torso 20%
#: heavier with its CoM 2 cm forward needs about 3 deg at 1 m/s; 2 deg left a
#: 6% speed error there.
MAX_LEAN = math.radians(6.0)


@dataclass
class TvlqrConfig:
    """Weights, rates and limits of the TV-LQR wheel controller."""

    # Diagonal state weights Q on e_c = (tilt [rad], tilt rate [rad/s],
    # forward speed [m/s], yaw rate [rad/s]); all but the tilt rate's must be > 0.
    q: list[float] = field(default_factory=lambda: [100.0, 1.0, 50.0, 1.0])
    # Diagonal input weights R on the (left, right) wheel torques [1/(N m)^2].
    r: list[float] = field(default_factory=lambda: [1.0, 1.0])
    # Control period [s] (paper: tracking controllers at 500 Hz).
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)
    # Gain recompute period [s] (25 Hz, the planners' rate).
    gain_period: float = bounded(0.04, 0.0, 1.0, lo_open=True)
    # Offset of the gain recompute events [s]; one control period after the
    # planners' updates at multiples of gain_period.
    gain_offset: float = bounded(0.002, 0.0, 1.0)
    # Riccati grid spacing [s]; gains are interpolated linearly between nodes.
    riccati_step: float = bounded(0.005, 0.0, 0.1, lo_open=True)
    # Longest Riccati horizon [s]; a longer plan uses a receding horizon.
    horizon: float = bounded(2.0, 0.0, 60.0, lo_open=True)
    # Torque limit of each wheel [N m] (URDF effort limit, paper: 10 N m).
    wheel_torque_limit: float = bounded(10.0, 0.0, None, lo_open=True)
    # Traction control (extension; 0 = off, the paper): beyond slip_tolerance a
    # wheel's torque bound on the slipping side shrinks by this much per m/s of
    # slip, and turns into a braking bound (docs/design.md) [N m / (m/s)].
    slip_gain: float = bounded(0.0, 0.0, None)
    # Slip speed below which a wheel's torque is not limited [m/s].
    slip_tolerance: float = bounded(0.05, 0.0, None)
    # Track the whole pendulum's CoM at theta* (theta_ref = theta* - com_offset_angle).
    track_pendulum_com: bool = True
    # Extension (False = the paper's -B_c^+ D_w): also cancel the part of D_w
    # outside range(B_c) with a steady lean. See TvlqrWheelController.
    compensate_unmatched: bool = True
    # Leg-length table of the T-WIP model.
    twip: TwipConfig = field(default_factory=TwipConfig)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        for name, size in (("q", 4), ("r", 2)):
            values = getattr(self, name)
            if len(values) != size:
                raise ConfigError(f"{prefix}{name}: expected {size} weights, got {len(values)}")
        # A zero weight on tilt, speed or yaw rate leaves a marginal mode
        # (the speed and yaw integrators) undetectable: the CARE has no solution.
        if min(self.q[0], self.q[2], self.q[3]) <= 0.0 or self.q[1] < 0.0:
            raise ConfigError(
                f"{prefix}q: tilt, speed and yaw-rate weights must be > 0 and the "
                f"tilt-rate weight >= 0, got {self.q}")
        if min(self.r) <= 0.0:
            raise ConfigError(f"{prefix}r: weights must be > 0, got {self.r}")



#: wheel_control_kernel's feedback: none (flight), the fixed gain without
#: D_w (safe mode), or the gain with the observer's D_w.
_NO_FEEDBACK, _FIXED_GAIN, _WITH_OBSERVER = 0, 1, 2
_FLOAT_MAX = float(np.finfo(float).max)
#: wheel_control_kernel's output: the wheel torques, e_c, the observer's
#: model rate A_c e_c + B_c dtau_w, and the (guarded) x_c.
CONTROL = FlatLayout(("wheel_torque", 2), ("twip_error", 4), ("model_rate", 4),
                     ("twip_state", 4))
_C_TORQUE, _C_ERROR, _C_RATE, _C_STATE, _N_CONTROL = CONTROL.offsets()
#: reference_state_kernel's output: x_c^ref, the per-wheel tau*, the guarded x_c.
REFERENCE_STATE = FlatLayout(("twip_reference", 4), ("wheel_torque", 1), ("twip_state", 4))
_R_REF, _R_TAU, _R_STATE, _ = REFERENCE_STATE.offsets()


@njit(cache=True)
def _gains(g):
    """Views K_c, A_c, B_c, B_c^+ of one packed GAINS row."""
    return (g[G_K:G_A].reshape(2, 4), g[G_A:G_B].reshape(4, 4), g[G_B:G_B_PINV].reshape(4, 2),
            g[G_B_PINV:N_GAINS].reshape(2, 4))


@njit(cache=True)
def _unmatched_compensation(K, A, B, B_pinv, e, D, max_lean):
    """dtau = du - K (e - dx), with the steady offset (dx, du) that cancels D.

    The paper's -B_c^+ D_w cancels only the part of D_w in range(B_c): a
    torso heavier or off-centre than modelled (a gravity moment on the
    pendulum alone, along A_c's tilt column) then leaves a steady speed
    error -(A_c - B_c K)^-1 (I - B_c B_c^+) D_w. Here the tilt may take a
    steady offset too: dx = (dtheta, 0, 0, 0) and du solve, in least
    squares, A_c dx + B_c du = -D_w (the steady state of eq. twip with
    e_c = dx), so the speed and yaw rate still go to their references and
    the robot leans against the disturbance. For a matched D_w this is
    dtheta = 0, du = -B_c^+ D_w: the paper's law.
    """
    # Least squares in (lean, du): project range(B_c) out, P = I - B B^+.
    a = A[:, 0].copy()  # A_c's tilt column
    Bp_a, Bp_D = matvec(B_pinv, a), matvec(B_pinv, D)
    Pa, PD = a - matvec(B, Bp_a), D - matvec(B, Bp_D)
    norm2 = dot(Pa, Pa)
    lean = -dot(Pa, PD) / norm2 if norm2 > 1e-12 else 0.0
    # A steady lean, not a transient one: bounded, so the observer's fast
    # transients (a jump's push) do not tilt the reference.
    lean = min(max(lean, -max_lean), max_lean)
    # du = -B^+ (D + a lean); dtau = du - K (e - dx), dx = (lean, 0, 0, 0).
    f = e.copy()
    f[0] -= lean
    return -(Bp_D + Bp_a * lean) - matvec(K, f)


@njit(cache=True)
def reference_into(sample, track_com, table_L, table_offset, x_ref):
    """x_c^ref (into x_ref) and the per-wheel tau* (returned) of one reference
    sample vector (``references.S_*`` order): the tilt shifted by the
    pendulum CoM's offset angle at L* when ``track_com`` (linear in the
    table, held at its ends), non-finite entries replaced as by
    ``np.nan_to_num`` (a guard). Compiled (numba)."""
    tilt = sample[S_TILT]
    if track_com:
        tilt -= np.interp(sample[S_LEG_LENGTH], table_L, table_offset)
    x_ref[0], x_ref[1] = tilt, sample[S_TILT_RATE]
    x_ref[2], x_ref[3] = sample[S_FORWARD_SPEED], sample[S_YAW_RATE]
    tau_ff = 0.5 * sample[S_WHEEL_TORQUE]
    if not math.isfinite(x_ref[0] + x_ref[1] + x_ref[2] + x_ref[3] + tau_ff):
        for i in range(4):
            x_ref[i] = _nan_to_num(x_ref[i])
        tau_ff = _nan_to_num(tau_ff)
    return tau_ff


@njit(cache=True)
def _nan_to_num(v):
    """np.nan_to_num of one float: NaN -> 0, +-inf -> the largest finite float."""
    if math.isnan(v):
        return 0.0
    if math.isinf(v):
        return _FLOAT_MAX if v > 0.0 else -_FLOAT_MAX
    return v


@njit(void(VECTOR, VECTOR, VECTOR, BOOL, VECTOR, VECTOR, OUT_VECTOR), cache=True)
def reference_state_kernel(sample, x, held, track_com, table_L, table_offset, out):
    """REFERENCE_STATE into out: the reference of :func:`reference_into` and x
    with each non-finite entry replaced by ``held``'s (or zero). Compiled."""
    x_ref = np.empty(4)
    out[_R_TAU] = reference_into(sample, track_com, table_L, table_offset, x_ref)
    for i in range(4):
        out[_R_REF + i] = x_ref[i]
        xi = x[i]
        out[_R_STATE + i] = xi if math.isfinite(xi) else (
            held[i] if math.isfinite(held[i]) else 0.0)


@njit(void(MATRIX, BOOL, VECTOR, VECTOR, OUT_MATRIX, OUT_VECTOR), cache=True)
def reference_rows_kernel(samples, track_com, table_L, table_offset, x_ref, tau):
    """:func:`reference_into` of each row of ``samples`` (N, 9): x_c^ref into
    the columns of x_ref (4, N), the per-wheel tau* into tau (N). Compiled."""
    for k in range(samples.shape[0]):
        column = np.empty(4)
        tau[k] = reference_into(samples[k], track_com, table_L, table_offset, column)
        for i in range(4):
            x_ref[i, k] = column[i]


@njit(cache=True, inline="always")
def traction_bounds(slip, limit, tolerance, gain):
    """(lo, hi) of one wheel's torque at slip speed ``slip`` [m/s]: +-limit
    within the tolerance; beyond it the bound on the slipping side (positive
    slip: the upper one) moves towards zero by gain per m/s of slip past the
    tolerance, and stops there: no torque drives the slip further, and none
    is forced against it (the floor's friction takes the spin back; a forced
    brake would only pitch the legs while a wheel has no grip). gain 0: no
    traction control."""
    lo, hi = -limit, limit
    excess = abs(slip) - tolerance
    if gain > 0.0 and excess > 0.0:
        if slip > 0.0:
            hi = max(limit - gain * excess, 0.0)
        else:
            lo = min(-limit + gain * excess, 0.0)
    return lo, hi


@njit(BOOL(VECTOR, MATRIX, FLOAT, VECTOR, VECTOR, BOOL, VECTOR, VECTOR, VECTOR, INT, BOOL,
           FLOAT, FLOAT, VECTOR, FLOAT, FLOAT, VECTOR, BOOL, OUT_VECTOR), cache=True)
def wheel_control_kernel(times, packed, t, x, sample, track_com, table_L, table_offset, D,
                         feedback, compensate_unmatched, limit, max_lean, slip,
                         slip_tolerance, slip_gain, applied, use_applied, out):
    """TvlqrWheelController's output (CONTROL) into ``out``, eq. (wheelcontrol),
    with the gains of the schedule (times, packed) at t and the reference of
    the sample vector ``sample`` (:func:`reference_into`), each wheel's torque
    within :func:`traction_bounds` of its ``slip`` (non-finite: +-limit).
    The observer's model rate uses the ``applied`` wheel torques when
    ``use_applied`` (and they are finite), else this tick's.
    Returns False (out unset) if x has a non-finite entry; a D with one counts
    as zero (guards). Compiled (numba)."""
    for i in range(4):
        if not math.isfinite(x[i]):
            return False
    for i in range(4):
        if not math.isfinite(D[i]):
            D = np.zeros(4)
            break
    x_ref = np.empty(4)
    tau_ff = reference_into(sample, track_com, table_L, table_offset, x_ref)
    g = np.empty(N_GAINS)
    packed_gains_into(times, packed, t, g)
    K, A, B, B_pinv = _gains(g)
    e = x - x_ref
    dtau = np.zeros(2)
    if feedback == _FIXED_GAIN:
        dtau = -matvec(K, e)
    elif feedback == _WITH_OBSERVER:
        if compensate_unmatched:
            dtau = _unmatched_compensation(K, A, B, B_pinv, e, D, max_lean)
        else:
            dtau = -matvec(K, e) - matvec(B_pinv, D)  # dtau_w = -K e_c - B_c^+ D_w
    tau0, tau1 = tau_ff + dtau[0], tau_ff + dtau[1]
    if not math.isfinite(tau0 + tau1):  # (a last guard; finite inputs give finite torques)
        tau0 = tau1 = tau_ff if math.isfinite(tau_ff) else 0.0
    gain0 = slip_gain if math.isfinite(slip[0]) else 0.0
    gain1 = slip_gain if math.isfinite(slip[1]) else 0.0
    lo0, hi0 = traction_bounds(slip[0], limit, slip_tolerance, gain0)
    lo1, hi1 = traction_bounds(slip[1], limit, slip_tolerance, gain1)
    tau0, tau1 = min(max(tau0, lo0), hi0), min(max(tau1, lo1), hi1)
    out[_C_TORQUE], out[_C_TORQUE + 1] = tau0, tau1
    # The model rate A_c e_c + B_c dtau_w with the dtau_w the wheels apply: the
    # drivers' measurement, or this tick's saturated command.
    if use_applied and math.isfinite(applied[0] + applied[1]):
        dtau_applied = np.array([applied[0] - tau_ff, applied[1] - tau_ff])
    else:
        dtau_applied = np.array([tau0 - tau_ff, tau1 - tau_ff])
    rate = matvec(A, e) + matvec(B, dtau_applied)
    for r in range(4):
        out[_C_ERROR + r] = e[r]
        out[_C_RATE + r] = rate[r]
        out[_C_STATE + r] = x[r]
    return True


# ---------------------------------------------------------------------------
# The controller.


def default_leg_length(plant) -> float:
    """The W-SLIP leg length of the plant's default pose (m_b CoM to the axle midpoint)."""
    context = plant.CreateDefaultContext()
    instance = nezha_instance(plant)
    m_b = [plant.GetBodyByName(n, instance).index() for n in M_B_BODIES]
    p_C = plant.CalcSpatialInertia(context, plant.world_frame(), m_b).get_com()
    p_W = 0.5 * sum(plant.EvalBodyPoseInWorld(
        context, plant.GetBodyByName(n, instance)).translation() for n in WHEEL_BODIES)
    return float(np.linalg.norm(p_C - p_W))


class TvlqrWheelController(LeafSystem):
    """TV-LQR on the T-WIP for the two wheel torques, eq. (wheelcontrol).

    .. pydrake_system::

        name: TvlqrWheelController
        input_ports:
        - twip_state
        - reference
        - wheel_disturbance (optional)
        - safe_mode (optional)
        - wheel_slip (optional)
        - applied_actuation (optional)
        output_ports:
        - wheel_torque
        - twip_error
        - observer_model_rate

    - ``twip_state`` (4): x_c = (tilt, tilt_rate, forward_speed, yaw_rate),
      the :class:`~wslip_drake.projection.StateProjection` output.
    - ``reference`` (abstract :class:`TrackingReference`): the plan.
    - ``wheel_disturbance`` (4): D_w from the T-WIP observer; zero when unconnected.
    - ``safe_mode`` (1): nonzero = the safe balance mode (module docstring);
      unconnected: off.
    - ``wheel_slip`` (2): (left, right) slip speeds [m/s] (the projection's
      ``wheel_slip``) for the traction control; unconnected: none.
    - ``applied_actuation`` (6): the torques the joints apply (the station's
      ``net_actuation``), for the observer's model rate; unconnected: this
      tick's command.
    - ``wheel_torque`` (2): (left, right) wheel torques [N m], saturated.
    - ``twip_error`` (4): e_c = x_c - x_c^ref (the observer's ``measured``).
    - ``observer_model_rate`` (4): A_c e_c + B_c dtau_w (the observer's ``model_rate``).

    All outputs are held in discrete state (see the module docstring), so
    none depends directly on an input.
    """

    def __init__(self, plant, config: TvlqrConfig | None = None,
                 model: TwipModel | None = None, *, safe_leg_length: float | None = None):
        """``plant`` is a MultibodyPlant holding Nezha (the station's); the
        T-WIP is tabulated from it unless a ``model`` is given.
        ``safe_leg_length``: where the safe mode's fixed gain is computed
        (default: the plant's default pose, :func:`default_leg_length`)."""
        super().__init__()
        config = config or TvlqrConfig()
        validate_config(config)
        self._config = config
        self._model = model or TwipModel(plant, config.twip)
        self._Q = np.diag(np.asarray(config.q, dtype=float))
        self._R = np.diag(np.asarray(config.r, dtype=float))
        self._offset_table = self._model.params(self._model.leg_lengths).com_offset_angle
        self._table_L = np.array(self._model.leg_lengths, dtype=float)
        self._table_offset = np.array(self._offset_table, dtype=float)
        # The safe mode's fixed gain: balancing at rest at the safe leg length.
        L_safe = default_leg_length(plant) if safe_leg_length is None else safe_leg_length
        self._safe = self.compute_schedule(constant_reference(leg_length=L_safe), 0.0)
        self._no_disturbance = np.zeros(4)
        self._no_disturbance.flags.writeable = False

        self._twip_state = self.DeclareVectorInputPort("twip_state", 4)
        model_ref = constant_reference(leg_length=float(np.mean(self._model.leg_lengths)))
        self._reference = self.DeclareAbstractInputPort("reference", AbstractValue.Make(model_ref))
        self._disturbance = self.DeclareVectorInputPort("wheel_disturbance", 4)
        self._safe_mode = self.DeclareVectorInputPort("safe_mode", 1)
        self._wheel_slip = self.DeclareVectorInputPort("wheel_slip", 2)
        self._applied = self.DeclareVectorInputPort("applied_actuation", len(ACTUATOR_NAMES))
        self._applied_rows = np.array([ACTUATOR_NAMES.index(n) for n in WHEEL_JOINT_NAMES])
        self._no_slip = np.zeros(2)
        self._no_slip.flags.writeable = False

        # Discrete state, the four groups of CONTROL: the wheel torque, e_c,
        # the model rate and the last finite x_c. The first three are the
        # outputs, as state output ports (no Python call to read them).
        self._xd_groups = tuple(
            (self.DeclareDiscreteState(CONTROL.shape(name)[0]),
             slice(offset, offset + CONTROL.shape(name)[0]))
            for name, offset in zip(CONTROL.names, CONTROL.offsets(), strict=False))
        (torque, _), (error, _), (rate, _), (self._xd_held, _) = self._xd_groups
        self._schedule = self.DeclareAbstractState(AbstractValue.Make(GainSchedule.empty()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            config.gain_period, config.gain_offset, self._update_gains)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update_control)

        self._wheel_torque = self.DeclareStateOutputPort("wheel_torque", torque)
        self._twip_error = self.DeclareStateOutputPort("twip_error", error)
        self._model_rate = self.DeclareStateOutputPort("observer_model_rate", rate)

    # Port getters.
    def get_twip_state_input_port(self):
        return self._twip_state

    def get_reference_input_port(self):
        return self._reference

    def get_wheel_disturbance_input_port(self):
        return self._disturbance

    def get_safe_mode_input_port(self):
        return self._safe_mode

    def get_wheel_slip_input_port(self):
        return self._wheel_slip

    def get_applied_actuation_input_port(self):
        return self._applied

    def get_wheel_torque_output_port(self):
        return self._wheel_torque

    def get_twip_error_output_port(self):
        return self._twip_error

    def get_observer_model_rate_output_port(self):
        return self._model_rate

    @property
    def model(self) -> TwipModel:
        """The T-WIP model the gains are computed on."""
        return self._model

    def gain_schedule(self, context) -> GainSchedule:
        """The current :class:`GainSchedule` in ``context`` (this system's)."""
        return context.get_abstract_state(self._schedule).get_value()

    @property
    def safe_gain(self) -> np.ndarray:
        """The safe mode's fixed gain K (2 x 4)."""
        return self._safe.K[0]

    def _write(self, discrete_values, out) -> None:
        """_control's output vector into the four discrete state groups."""
        for index, part in self._xd_groups:
            discrete_values.set_value(index, out[part])  # (one binding call per group)

    # -- the reference along the plan ------------------------------------

    def reference_state(self, sample):
        """(x_c^ref, L*, per-wheel tau*) that the controller tracks for one
        :class:`ReferenceSample` (tilt shifted when ``track_pendulum_com``)."""
        out = self._reference_state(np.array(sample, dtype=float), np.zeros(4))
        view = REFERENCE_STATE.view
        return (view(out, "twip_reference"), sample.leg_length,
                np.full(2, view(out, "wheel_torque")[0]))

    def _reference_state(self, sample_values, x, held=None) -> np.ndarray:
        """_reference_state_kernel: (x_c^ref, tau*, x guarded by ``held``)."""
        out = np.empty(REFERENCE_STATE.size)
        reference_state_kernel(sample_values, x, x if held is None else held,
                                self._config.track_pendulum_com, self._table_L,
                                self._table_offset, out)
        return out

    def _reference_states(self, reference: TrackingReference, times):
        """:meth:`reference_state` of ``reference.sample(t)`` at each of
        ``times`` (x_ref (4, N), L (N), tau (2, N))."""
        samples = np.array([reference.sample_values(t) for t in times])
        x_ref, tau = np.empty((4, len(samples))), np.empty(len(samples))
        reference_rows_kernel(samples, self._config.track_pendulum_com, self._table_L,
                              self._table_offset, x_ref, tau)
        return x_ref, samples[:, S_LEG_LENGTH], np.tile(tau, (2, 1))

    def compute_schedule(self, reference: TrackingReference, t0: float,
                         count: int = 0) -> GainSchedule:
        """The gain schedule for ``reference`` from time t0 (see the module docstring)."""
        c = self._config
        if reference.mode == ControlMode.FLIGHT:
            return GainSchedule(version=reference.version, times=[t0], K=np.zeros((1, 2, 4)),
                                A=np.zeros((1, 4, 4)), B=np.zeros((1, 4, 2)),
                                truncated=False, constant=True, count=count + 1, flight=True)
        if plan_is_constant(reference) or reference.t_end <= t0:
            # Nothing changes ahead: the infinite-horizon LQR at the held values.
            x_ref, L, tau = self.reference_state(reference.sample(max(t0, reference.t_end)))
            A, B = self._model.linearize(x_ref, L, tau)
            K, _ = lqr_gain(A, B, self._Q, self._R)
            return GainSchedule(version=reference.version, times=[t0], K=K[None], A=A[None],
                                B=B[None], truncated=False, constant=True, count=count + 1)
        t_f = min(reference.t_end, t0 + c.horizon)
        n = max(1, math.ceil((t_f - t0) / c.riccati_step - 1e-9))
        fine = np.linspace(t0, t_f, 2 * n + 1)  # nodes and interval midpoints
        x_ref, L, tau = self._reference_states(reference, fine)
        A, B = self._model.linearize(x_ref, L, tau)
        A_nodes, B_nodes = A[0::2], B[0::2]
        times = fine[0::2]
        _, S_f = lqr_gain(A_nodes[-1], B_nodes[-1], self._Q, self._R)
        S = riccati_backward(times, A_nodes, B_nodes, A[1::2], B[1::2], self._Q, self._R, S_f)
        K = np.linalg.solve(self._R, np.transpose(B_nodes, (0, 2, 1)) @ S)
        return GainSchedule(version=reference.version, times=times, K=K, A=A_nodes, B=B_nodes,
                            truncated=reference.t_end > t_f, constant=False, count=count + 1)

    # -- events ----------------------------------------------------------

    def _initialize(self, context, state):
        schedule = self.compute_schedule(self._reference.Eval(context), context.get_time())
        state.get_mutable_abstract_state(self._schedule).set_value(schedule)
        self._write(state.get_mutable_discrete_state(), self._control(context, schedule))
        return EventStatus.Succeeded()

    def _update_gains(self, context, state):
        reference = self._reference.Eval(context)
        old = self.gain_schedule(context)
        if old.version == reference.version and not old.truncated:
            return EventStatus.DidNothing()
        schedule = self.compute_schedule(reference, context.get_time(), old.count)
        state.get_mutable_abstract_state(self._schedule).set_value(schedule)
        return EventStatus.Succeeded()

    def _update_control(self, context, discrete_state):
        self._write(discrete_state, self._control(context, self.gain_schedule(context)))
        return EventStatus.Succeeded()

    def _control(self, context, schedule: GainSchedule) -> np.ndarray:
        """[wheel torque (2), e_c (4), A e_c + B dtau (4), last finite x_c (4)]
        at the context's time (the arithmetic: wheel_control_kernel)."""
        t = context.get_time()
        reference = self._reference.Eval(context)
        sample = reference.sample_values(t)
        x = self._twip_state.Eval(context)
        safe = self._safe_mode.HasValue(context) and self._safe_mode.Eval(context)[0] != 0.0
        # From touchdown to the next gain tick (up to gain_period, 40 ms) the
        # schedule is still the flight's K = 0: the stance reference gets the
        # safe mode's fixed balance gain meanwhile (D_w still used). Measured
        # (1.0 m at 0.5 m/s, torso mass x1.2): with K = 0 for the 32 ms after
        # touchdown the landing fell; with the balance gain at once it lands.
        stale = schedule.flight and reference.mode != ControlMode.FLIGHT
        gains = self._safe if safe or stale else schedule
        D = self._no_disturbance
        if reference.mode == ControlMode.FLIGHT:
            feedback = _NO_FEEDBACK
        elif safe:
            feedback = _FIXED_GAIN  # the observer's D_w unused
        else:
            feedback = _WITH_OBSERVER
            if self._disturbance.HasValue(context):
                D = self._disturbance.Eval(context)  # (non-finite: zero, in the kernel)
        out = np.empty(_N_CONTROL)
        c = self._config
        slip = (self._wheel_slip.Eval(context) if self._wheel_slip.HasValue(context)
                else self._no_slip)
        use_applied = self._applied.HasValue(context)
        applied = (self._applied.Eval(context)[self._applied_rows] if use_applied
                   else self._no_slip)
        args = (c.track_pendulum_com, self._table_L, self._table_offset, D, feedback,
                c.compensate_unmatched, c.wheel_torque_limit, MAX_LEAN, slip,
                c.slip_tolerance, c.slip_gain, applied, use_applied, out)
        if not wheel_control_kernel(gains.times, gains.packed, t, x, sample, *args):
            # Guards: hold the last finite measurement of each entry (zero
            # before any); a non-finite reference entry counts as zero
            # (_reference_into).
            held = context.get_discrete_state(self._xd_held).get_value()
            x = REFERENCE_STATE.view(self._reference_state(sample, x, held), "twip_state")
            wheel_control_kernel(gains.times, gains.packed, t, x, sample, *args)
        return out

