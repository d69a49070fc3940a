"""Task-space whole-body controller for the hips and knees (paper Sec. V).

:class:`TaskSpaceController` solves, every 2 ms, the QP of eq. (stancetrackwb)

    min_{tau_c, qdd_c}  1/2 || J_t qdd_c + Jdot_t qdot_c - rdd ||_Q^2
    s.t.                H_c qdd_c + G_c - H_c D_c = tau_c,   -60 <= tau_c <= 60

over the hip and knee torques tau_c = (left_hip, left_knee, right_hip,
right_knee) and accelerations qdd_c, with the joint model of eq. (wbcmodel)
H_c qdd_c + G_c + d_c = tau_c (:mod:`.joint_model`: by default the plant's
whole joint-space dynamics of the legs; the paper's diagonal H_c as an
option) and the upper-body observer's estimate D_c = -H_c^-1 d_c (eq. dob).
Eliminating qdd_c = H_c^-1 (tau_c - G_c) + D_c leaves a 4-variable
box-bounded QP in tau_c, solved exactly by its active set
(``box_qp_kernel``: the 3^4 choices of free / lower / upper per torque,
tried in order of how many bounds they hold, none first, the first one that
meets the KKT conditions is the optimum; its cost is the only
thing that changes per tick).

The task vector and the joint model: :mod:`.joint_model`; the box QP: :mod:`.box_qp`.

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

Timing: one periodic discrete update (and an initialization event) computes
the torques from the inputs and holds them in discrete state; the outputs
read that state. With the station's 1 ms discrete plant, a torque computed
at t_k acts on the plant steps at t_k + 1 ms and t_k + 2 ms (1 to 3 ms after
its measurement). ``observer_measured`` (qdot_c) is a direct feedthrough of
``plant_state``; ``observer_model_rate`` H_c^-1 (tau_c - G_c) is held from
the last tick. The observer's outputs depend only on its discrete state,
so wiring D_c back here makes no algebraic loop.

Safe balance mode and guards: while the optional
``safe_mode`` input is nonzero (latched by the phase switcher on an invalid
estimate) D_c is not used and the flight wheel tilt law is off (the wheels
only match the ground speed); the leg length follows the reference, which in
safe mode is the fallback's return to the standing leg length. Always: a
non-finite entry of ``plant_state`` or ``wslip_state`` is replaced by the
last finite measurement of it (discrete state), a non-finite D_c counts as
zero, a non-finite reference leg length is the standing one, and the
torques are finite (see :meth:`TaskSpaceController.SolveQp`).

Per tick the arithmetic (task kinematics, joint model, the QP's cost and
the flight wheel-rate command) is one compiled kernel,
``task_space_kernel`` (numba; :mod:`wslip_drake.compiled`), writing one
flat vector (layout ``tick.TICK``); the mass matrix comes
from the scratch plant context, and ``box_qp_kernel`` solves the QP. The
Calc* methods return the same numbers as dataclasses.

The scratch plant context and the joint model's
scratch arrays (the KKT matrix and the constraint Jacobian) are scratch
memory, not state: the QP is strictly convex (its solution is unique and
the solve keeps no warm start), and the scratch context and arrays are
overwritten every tick before they are read.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.control.references import (
    S_LEG_LENGTH,
    S_LEG_LENGTH_ACCEL,
    S_LEG_LENGTH_RATE,
    S_TILT,
    S_TILT_RATE,
    ControlMode,
    TrackingReference,
    constant_reference,
)
from wslip_drake.control.task_space.box_qp import (
    QP_OK,
    qp_cost_kernel,
)
from wslip_drake.control.task_space.config import TaskSpaceConfig
from wslip_drake.control.task_space.flight_tilt import FlightWheelTilt
from wslip_drake.control.task_space.joint_model import (
    _N_INTS,
    _N_PARAMS,
    INERTIA_MODELS,
    MODES,
    JointModel,
    TaskKinematics,
    joint_model_of,
    task_kinematics_of,
)
from wslip_drake.control.task_space.tick import (
    _N_TICK,
    TICK,
    disturbance_share_kernel,
    guard_inputs_kernel,
    joint_torque_kernel,
    task_space_kernel,
)
from wslip_drake.leg_kinematics import N_OUT, LegKinematics
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    WHEEL_BODIES,
    WHEEL_JOINT_NAMES,
    WHEEL_RADIUS,
    nezha_instance,
)

#: The controller's discrete state, as one vector: tau_c, the observer's
#: model rate H_c^-1 (tau_c - G_c), the flight flag, the QP status (exit
#: flag, failures), the flight wheel torques and the wheel rate command; then
#: the last finite plant_state and wslip_state. Held in four groups: the
#: first three (outputs read every tick, as state output ports: no Python
#: call) and the rest (_XD_REST).
_XD_TORQUE = slice(0, 4)
_XD_MODEL_RATE = slice(4, 8)
_XD_FLIGHT = slice(8, 9)
_XD_REST = slice(9, None)
_XD_STATUS = slice(9, 11)
_XD_WHEEL_TORQUE = slice(11, 13)
_XD_WHEEL_COMMAND = slice(13, 15)
_XD_LAST = slice(15, None)
_XD_GROUPS = (_XD_TORQUE, _XD_MODEL_RATE, _XD_FLIGHT, _XD_REST)
#: The reference sample's entries the kernel reads, in its order.
_REFERENCE_FIELDS = np.array([S_LEG_LENGTH, S_LEG_LENGTH_RATE, S_LEG_LENGTH_ACCEL, S_TILT,
                              S_TILT_RATE])


def _in_rest(s: slice) -> slice:
    """An _XD_* slice of the rest group, relative to that group."""
    return slice(s.start - _XD_REST.start, None if s.stop is None else s.stop - _XD_REST.start)


_REST_LAST, _REST_STATUS = _in_rest(_XD_LAST), _in_rest(_XD_STATUS)
#: The flight wheel joint-rate command in the tick's output (read every tick).
_WHEEL_COMMAND = TICK.slice("wheel_command")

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
        - applied_actuation (optional)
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
    ``safe_mode`` (1) nonzero = the safe balance mode (module docstring);
    ``applied_actuation`` (6) the torques the joints apply (the station's
    ``net_actuation``): when connected the observer's model rate is
    H_c^-1 (tau_applied - G_c) instead of the command's.

    Outputs: ``joint_torque`` (4) tau_c (left_hip, left_knee, right_hip,
    right_knee) [N m]; ``observer_measured`` (4) qdot_c and
    ``observer_model_rate`` (4) H_c^-1 (tau_c - G_c), the upper-body
    observer's y and f (eq. dob); ``qp_status`` (2) (exit flag of the
    latest solve, :data:`QP_OK` is a solution, :data:`QP_NOT_FINITE` for non-finite
    data or solution; number of failed solves so far);
    ``wheel_torque`` (2) (left, right) [N m]: stance pass-through or the
    flight speed loop; ``wheel_speed_command`` (2) the flight wheel joint
    rates [rad/s] (computed in both modes); ``flight_mode`` (1) 1 in flight
    (e.g. the observers' freeze input).

    On a failed solve (exit flag < 1, or a non-finite solution) the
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
        self._wheel_rows = self._nq + self._wheel_v_idx
        w0 = torso.floating_velocities_start_in_v()
        self._w_cols = slice(w0, w0 + 3)  # w_WB's columns in v
        self._vb_cols = slice(w0 + 3, w0 + 6)  # v_WBo's
        nv = plant.num_velocities()
        # Right-hand side of the flight mass-matrix solve: S^T (the joints'
        # unit columns).
        # (and a last column for the bias solve, written by the kernel).
        self._rhs_flight = np.zeros((nv, 5), order="F")
        self._rhs_flight[self._v_idx, np.arange(4)] = 1.0
        # The stance KKT system [[M', J'^T], [J', 0]] [X; Lambda] = [S^T; 0]
        # in base coordinates expressed in T (see _joint_model): its right-
        # hand side, and J' with its constant entries (v_T: the identity).
        self._kkt_rhs = np.zeros((nv + 5, 5), order="F")
        self._kkt_rhs[:nv] = self._rhs_flight
        self._J_axles = np.zeros((5, nv))  # (the wheel columns stay zero)
        b = self._vb_cols.start
        self._J_axles[[0, 1, 2, 3, 4], [b, b + 1, b + 2, b, b + 2]] = 1.0
        self._base_to_T = np.eye(nv)  # blockdiag(R_WB, R_WB, I), written each tick
        self._kkt = np.zeros((nv + 5, nv + 5), order="F")  # written each tick
        self._full_model = config.inertia_model == "full"
        self._no_bias = np.zeros(nv)

        # F_z of each wheel in the stance gravity model: m g / 2.
        self._half_weight = 0.5 * self._total_mass * self._gravity

        # The flight tilt model (only used with flight_wheel_tilt).
        self._wheel_tilt = (FlightWheelTilt(plant, ctx, self._m_b, config.flight_wheel_return_time,
                                            config.flight_wheel_max_rate)
                            if config.flight_wheel_tilt else None)

        # Weights and gains.
        self._kp = np.asarray(config.kp, dtype=float)
        self._kd = np.asarray(config.kd, dtype=float)
        self._w = np.asarray(config.q_weights, dtype=float)
        self._w.flags.writeable = False  # (shared by every TaskSpaceQp)
        self._no_disturbance = np.zeros(4)
        self._no_disturbance.flags.writeable = False
        self._limit = config.torque_limit
        # D_c -> the part that is compensated (mirror-mode projection).
        self._D_share = (MODES * np.asarray(config.disturbance_modes, dtype=float)) @ MODES.T
        # The kernel's parameters (layouts _I_* and _P_*).
        self._ints = np.array([INERTIA_MODELS.index(config.inertia_model), self._nq,
                               self._w_cols.start, self._vb_cols.start, *self._v_idx,
                               *self._hip_rows], dtype=np.int64)
        self._params = np.array([*self._kp, *self._kd, *self._w, config.torque_regularization,
                                 *self._torso_com, self._torso_mass, self._gravity,
                                 self._half_weight, WHEEL_RADIUS, *config.pinned_modes])
        assert len(self._ints) == _N_INTS and len(self._params) == _N_PARAMS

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
        self._applied = self.DeclareVectorInputPort("applied_actuation", len(ACTUATOR_NAMES))
        self._applied_rows = np.array([ACTUATOR_NAMES.index(n) for n in LEG_JOINT_NAMES])
        self._standing_L = float(standing_L)

        # The discrete state (the _XD_* layout, in the four groups of
        # _XD_GROUPS): tau_c (4), the model rate (4), the flight flag, the QP
        # status (exit flag, failures), the flight wheel torque (2) and
        # command (2), and the last finite plant_state and wslip_state (the
        # guards), from the default (standing) state: at rest, L the standing
        # leg length.
        self._n_plant_state = n_state
        standing_wslip = np.zeros(8)
        standing_wslip[[1, 2]] = WHEEL_RADIUS, standing_L
        initial = np.concatenate([
            np.zeros(_XD_LAST.start),
            plant.GetPositionsAndVelocities(ctx, self._instance), standing_wslip])
        self._xd_groups = tuple((self.DeclareDiscreteState(initial[part]), part)
                                for part in _XD_GROUPS)
        (torque, _), (model_rate, _), (flight, _), (self._xd_rest, _) = self._xd_groups
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)

        rest = {self.discrete_state_ticket(self._xd_rest)}
        self._joint_torque = self.DeclareStateOutputPort("joint_torque", torque)
        self._observer_measured = self.DeclareVectorOutputPort(
            "observer_measured", BasicVector(4), self._calc_observer_measured,
            prerequisites_of_calc={self.input_port_ticket(self._plant_state.get_index())})
        self._observer_model_rate = self.DeclareStateOutputPort("observer_model_rate", model_rate)
        self._qp_status = self.DeclareVectorOutputPort(
            "qp_status", BasicVector(2), self._make_copy(_XD_STATUS),
            prerequisites_of_calc=rest)
        self._wheel_torque = self.DeclareVectorOutputPort(
            "wheel_torque", BasicVector(2), self._calc_wheel_torque,
            prerequisites_of_calc={
                self.discrete_state_ticket(flight), self.discrete_state_ticket(self._xd_rest),
                self.input_port_ticket(self._stance_wheel.get_index())})
        self._wheel_speed_command = self.DeclareVectorOutputPort(
            "wheel_speed_command", BasicVector(2), self._make_copy(_XD_WHEEL_COMMAND),
            prerequisites_of_calc=rest)
        self._flight_mode = self.DeclareStateOutputPort("flight_mode", flight)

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

    def get_applied_actuation_input_port(self):
        return self._applied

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
        return self._kinematics_and_model(plant_state, ControlMode.STANCE)[0]

    def _run_kernel(self, x, wslip, mode: ControlMode, tilt_task: bool, reference, D):
        """task_space_kernel at the plant state x (the scratch context is set
        to x); returns its output and whether the QP's cost is finite."""
        self._set_scratch(x)
        out = np.empty(_N_TICK)
        plant, ctx = self._plant, self._ctx
        # h = C(q, v) v - tau_g(q): only the full model reads it.
        h = (plant.CalcBiasTerm(ctx) - plant.CalcGravityGeneralizedForces(ctx)
             if self._full_model else self._no_bias)
        finite = task_space_kernel(
            x, wslip, plant.CalcMassMatrix(ctx), h, mode == ControlMode.STANCE,
            tilt_task, reference, D, self._legs.rows, self._legs.geometry, self._ints,
            self._params, self._base_to_T, self._J_axles, self._kkt, self._kkt_rhs,
            self._rhs_flight, np.empty(N_OUT), out)
        return out, finite

    def _kinematics_and_model(self, plant_state, mode: ControlMode):
        plant_state = np.asarray(plant_state, dtype=float)
        out, _ = self._run_kernel(plant_state, np.zeros(8), mode, False, np.zeros(5),
                                  self._no_disturbance)
        return task_kinematics_of(out), joint_model_of(out)

    def CalcJointModel(self, plant_state, mode: ControlMode = ControlMode.STANCE) -> JointModel:
        """H_c and G_c of eq. (wbcmodel) at ``plant_state`` (see the module doc)."""
        return self._kinematics_and_model(plant_state, mode)[1]

    def CalcQp(self, context) -> TaskSpaceQp:
        """The reduced QP for the inputs in ``context`` (this system's context)."""
        out, _, D = self._calc_qp(context, self._plant_state.Eval(context),
                                  self._wslip_state.Eval(context), self._reference.Eval(context))
        return TaskSpaceQp(A=TICK.view(out, "qp_A"), c=TICK.view(out, "qp_c"),
                           weights=self._w, regularization=self._config.torque_regularization,
                           limit=self._limit, task_accel=TICK.view(out, "task_accel"),
                           kinematics=task_kinematics_of(out), model=joint_model_of(out),
                           disturbance=D)

    def _calc_qp(self, context, x, wslip, reference: TrackingReference):
        # x, wslip, reference: this system's inputs in context. Returns the
        # kernel's output, whether the QP's cost is finite, and the D_c share
        # used. Sets the scratch context to x.
        mode = reference.mode
        stance = mode == ControlMode.STANCE
        tilt_task = not stance and self._config.flight_tilt_task
        # The kernel's reference: (L*, Ldot*, Lddot*, theta*, thetadot*), the
        # tilt only for the flight tilt task.
        values = reference.sample_values(context.get_time())[_REFERENCE_FIELDS]
        if not tilt_task:
            values[3:] = 0.0
        if not math.isfinite(values[0] + values[1] + values[2]):  # (a guard)
            values[:3] = self._standing_L, 0.0, 0.0
        # D_c (its compensated modes) in stance only: the observer holds its
        # stance estimate through a flight, where it does not apply. Not in
        # the safe mode, and a non-finite estimate counts as zero.
        D = self._no_disturbance
        if stance and self._disturbance.HasValue(context) and not self._safe(context):
            D = np.empty(4)
            disturbance_share_kernel(self._D_share, self._disturbance.Eval(context), D)
        out, finite = self._run_kernel(x, wslip, mode, tilt_task, values, D)
        return out, finite, D

    def SolveQp(self, qp: TaskSpaceQp) -> tuple[np.ndarray, int, bool]:
        """Solves ``qp`` as a tick does (``tick.joint_torque_kernel``).

        Returns (tau_c, exit flag, ok); when not ok, tau_c is the clipped
        unconstrained solution (G_c, or zero, if the data is not finite).
        """
        out = np.zeros(_N_TICK)
        H, f = TICK.view(out, "qp_H"), TICK.view(out, "qp_f")
        finite = qp_cost_kernel(np.ascontiguousarray(qp.A, dtype=float),
                                np.ascontiguousarray(qp.c, dtype=float),
                                np.ascontiguousarray(qp.weights, dtype=float),
                                float(qp.regularization), H, f)
        TICK.view(out, "inertia_inverse")[:] = qp.model.inertia_inverse
        TICK.view(out, "gravity")[:] = qp.model.gravity
        tau = np.empty(4)
        flag = joint_torque_kernel(out, finite, qp.limit, tau, np.empty(4))
        ok = flag >= QP_OK
        if not ok:
            tau = self._fallback(H, f, finite, qp.limit, qp.model.gravity)
        return tau, int(flag), bool(ok)

    @staticmethod
    def _fallback(H, f, finite: bool, limit: float, gravity) -> np.ndarray:
        """A failed solve's torques: the unconstrained solution clipped to the
        bounds (G_c if the cost is not finite, zero if neither is)."""
        tau = (np.linalg.lstsq(H, -f, rcond=None)[0] if finite else np.array(gravity, dtype=float))
        if not np.all(np.isfinite(tau)):
            tau = np.zeros(4)
        return np.clip(tau, -limit, limit)

    # ------------------------------------------------------------------
    # Events and outputs.

    def _safe(self, context) -> bool:
        return self._safe_mode.HasValue(context) and self._safe_mode.Eval(context)[0] != 0.0

    def _update(self, context, discrete_state):
        # Each input is evaluated once per tick.
        old = context.get_discrete_state(self._xd_rest).get_value()  # (only the rest is read)
        new = np.empty(_XD_REST.start + len(old))
        # Guards: each non-finite input entry is replaced by the last finite one.
        last = new[_XD_LAST]
        guard_inputs_kernel(old[_REST_LAST], self._plant_state.Eval(context),
                             self._wslip_state.Eval(context), last)
        x, wslip = last[:self._n_plant_state], last[self._n_plant_state:]
        reference = self._reference.Eval(context)
        out, finite, _ = self._calc_qp(context, x, wslip, reference)
        flag = joint_torque_kernel(out, finite, self._limit, new[_XD_TORQUE],
                                    new[_XD_MODEL_RATE])
        if flag < QP_OK:
            H, gravity = TICK.view(out, "qp_H"), TICK.view(out, "gravity")
            tau = self._fallback(H, TICK.view(out, "qp_f"), finite, self._limit, gravity)
            new[_XD_TORQUE] = tau
            new[_XD_MODEL_RATE] = TICK.view(out, "inertia_inverse") @ (tau - gravity)
        if self._applied.HasValue(context):
            # The observer's model with the torques the joints apply (the
            # drivers' measurement), not this tick's command: they differ by
            # the actuation latency.
            tau = self._applied.Eval(context)[self._applied_rows]
            if math.isfinite(tau.sum()):
                new[_XD_MODEL_RATE] = TICK.view(out, "inertia_inverse") @ (
                    tau - TICK.view(out, "gravity"))
        new[_XD_STATUS] = flag, old[_REST_STATUS][1] + (0.0 if flag >= QP_OK else 1.0)
        flight = reference.mode == ControlMode.FLIGHT
        # (The scratch context holds x since _calc_qp.)
        command, rate = out[_WHEEL_COMMAND], x[self._wheel_rows]
        if flight:
            c = self._config
            if self._wheel_tilt is not None and not self._safe(context):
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
        for index, part in self._xd_groups:
            discrete_state.set_value(index, new[part])  # (one binding call per group)
        return EventStatus.Succeeded()

    def CalcFlightWheelTiltOffset(self, t: float, reference: TrackingReference, plant_state,
                                  wslip_state, rolling_command) -> np.ndarray:
        """The wheel joint-rate offsets (left, right) [rad/s] of the flight
        wheel tilt law (:class:`.flight_tilt.FlightWheelTilt`); zero without
        it. The scratch context must hold ``plant_state``."""
        if self._wheel_tilt is None:
            return np.zeros(2)
        return self._wheel_tilt.offset(t, reference, wslip_state, rolling_command)

    def _make_copy(self, s: slice):
        """An output's calc: the _XD_* slice ``s`` of the rest group."""
        part = _in_rest(s)

        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._xd_rest).get_value()[part])
        return calc

    def _calc_observer_measured(self, context, output):
        output.SetFromVector(self._plant_state.Eval(context)[self._nq + self._v_idx])

    def _calc_wheel_torque(self, context, output):
        flight_group = self._xd_groups[2][0]
        if context.get_discrete_state(flight_group).get_value()[0] > 0.5:
            rest = context.get_discrete_state(self._xd_rest).get_value()
            output.SetFromVector(rest[_in_rest(_XD_WHEEL_TORQUE)])
        elif self._stance_wheel.HasValue(context):
            output.SetFromVector(self._stance_wheel.Eval(context))
        else:
            output.SetFromVector(np.zeros(2))

