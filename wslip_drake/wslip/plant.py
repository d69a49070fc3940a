"""The hybrid W-SLIP plant: stance on a rolling wheel, ballistic flight.

One continuous state in every mode, ``x = (x, z, L, theta, xdot, zdot, Ldot,
thetadot)``: the wheel axle's position (x, z) with z its height above the
world datum (terrain heights use the same datum; z = ground + r in stance),
the leg length and the leg angle from the vertical (see ``model.py``). The
mode (stance/flight) lives in discrete state.

Stance (paper eq. eom_wslip): the wheel rolls without slipping on locally
horizontal ground, z stays at its touchdown value and zdot = 0; (x, L, theta)
follow H(q) qdd + C(q, qd) = B u with u = (tau_w, dL) saturated at
|tau_w| <= wheel_torque_max and |dL| <= u_L_max. The ground reaction on the
(massless) wheel is horizontal f_x = tau_w / r (no friction cone is modelled)
and vertical N = M (g + c_z ddot).

Take-off (stance -> flight, no state jump) happens

- at the commanded time: the ``takeoff_time`` input (absolute time; NaN or
  +inf means none; it is only honoured if it lies after the start of the
  current stance phase, so a stale command cannot lift the robot off again
  after landing), or
- when the normal force N computed from the stance dynamics goes negative.

Both are witness functions; a per-step check catches the cases a witness
cannot see (a command that arrives already in the past, or N jumping negative
because the input jumped at a controller update).

Flight (paper Sec. IV): the CoM is ballistic, the angular momentum about the
CoM, I thetadot with I = m_b m_w / M L^2, is conserved (so thetaddot =
-2 Ldot thetadot / L), and the leg length follows the ``flight_leg_length``
command (L_cmd, Ldot_cmd, Lddot_cmd) kinematically: Lddot = Lddot_cmd +
w^2 (L_cmd - L) + 2 w (Ldot_cmd - Ldot), a critically damped servo of
frequency w that is exact (Lddot = Lddot_cmd) when the command starts at the
take-off state. Without a command (NaN or unconnected) the leg is driven by
its spring-actuator force K (L0 - L + dL) instead (dL from ``wslip_input``):
Lddot = L thetadot^2 + K (L0 - L + dL) / mu, mu = m_b m_w / M, the physical
two-mass flight, continuous with stance at N = 0. The axle position is
CoM - (m_b/M) L (sin theta, cos theta). The wheel torque does nothing in
flight (the wheel has no inertia).

Touchdown (flight -> stance): a witness on the wheel height above the
terrain, z - terrain(x) - r, crossing zero from above; a per-step check also
lands a wheel that is below the terrain and moving down without having been
above it (a commanded take-off whose flight leg motion drives the wheel into
the ground at once: it stays on the ground, the axle is put back onto the
terrain, up by the one step's penetration, and the spent take-off command is
not honoured again). The ground's impulse is vertical and acts on the wheel
only (the leg is a spring, the hip a free pivot), so the axle's vertical
velocity goes to zero while xdot and the base's velocity are kept; the leg
rates follow from v_base = v_axle + Ldot e + L thetadot e_perp with
e = (sin, cos), e_perp = (cos, -sin):
Ldot+ = Ldot + zdot cos(theta), thetadot+ = thetadot - zdot sin(theta) / L.

The witness functions need a tight integration accuracy (~1e-6) or an event
can be missed (a sign change of the witness inside one step goes unseen);
use :func:`make_wslip_simulator`, which sets it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import (
    BasicVector,
    DiagramBuilder,
    EventStatus,
    LeafSystem,
    UnrestrictedUpdateEvent,
    WitnessFunctionDirection,
)
from pydrake.systems.primitives import LogVectorOutput

from wslip_drake.wslip.model import WslipParams, com, com_velocity, stance_accelerations

#: Integration accuracy the hybrid plant's witness functions need.
WITNESS_ACCURACY = 1e-6
#: Largest integration step [s] used by :func:`make_wslip_simulator`.
MAX_STEP_SIZE = 0.005

STATE_SIZE = 8


class WslipMode(IntEnum):
    """Contact mode of the W-SLIP plant (the value on the ``mode`` port)."""

    STANCE = 0
    FLIGHT = 1


def flat_terrain(x: float) -> float:
    """The default terrain: flat ground at height 0."""
    return 0.0


def saturate_input(p: WslipParams, u) -> np.ndarray:
    """Clip u = (tau_w, dL) to |tau_w| <= wheel_torque_max, |dL| <= u_L_max."""
    tau, dl = float(u[0]), float(u[1])
    return np.array(
        [
            min(max(tau, -p.wheel_torque_max), p.wheel_torque_max),
            min(max(dl, -p.u_L_max), p.u_L_max),
        ]
    )


def stance_derivatives(p: WslipParams, s, u) -> np.ndarray:
    """Time derivative of the 8-state in stance (zdot = zddot = 0)."""
    q = (s[0], s[2], s[3])
    qd = (s[4], s[6], s[7])
    xdd, Ldd, thdd = stance_accelerations(p, q, qd, u)
    return np.array([s[4], 0.0, s[6], s[7], xdd, 0.0, Ldd, thdd])


def stance_ground_force(p: WslipParams, s, u) -> np.ndarray:
    """Ground reaction (f_x, N) in stance under the (saturated) input u.

    N = M (g + c_z ddot): the vertical equation of the unconstrained planar
    model with zddot = 0. f_x = tau_w / r is the first row of eq. (eom_wslip).
    """
    q = (s[0], s[2], s[3])
    qd = (s[4], s[6], s[7])
    _, Ldd, thdd = stance_accelerations(p, q, qd, u)
    L, th, Ld, thd = s[2], s[3], s[6], s[7]
    sn, cs = math.sin(th), math.cos(th)
    leg_zdd = Ldd * cs - 2.0 * Ld * thd * sn - L * thdd * sn - L * thd**2 * cs
    return np.array([u[0] / p.wheel_radius, p.M * p.g + p.m_b * leg_zdd])


def flight_derivatives(p: WslipParams, s, Ldd: float) -> np.ndarray:
    """Time derivative of the 8-state in flight for a leg acceleration Ldd.

    Ballistic CoM, conserved I thetadot, axle = CoM - (m_b/M) L e.
    """
    L, th, Ld, thd = s[2], s[3], s[6], s[7]
    thdd = -2.0 * Ld * thd / L
    a = p.m_b / p.M
    sn, cs = math.sin(th), math.cos(th)
    # Second derivatives of the leg vector L (sin th, cos th).
    leg_xdd = Ldd * sn + 2.0 * Ld * thd * cs + L * thdd * cs - L * thd**2 * sn
    leg_zdd = Ldd * cs - 2.0 * Ld * thd * sn - L * thdd * sn - L * thd**2 * cs
    return np.array([s[4], s[5], Ld, thd, -a * leg_xdd, -p.g - a * leg_zdd, Ldd, thdd])


def flight_leg_acceleration_from_force(p: WslipParams, s, dL: float) -> float:
    """Lddot in flight driven by the leg force F = K (L0 - L + dL) on the two masses.

    Along the leg, Lddot - L thetadot^2 = F / mu with mu = m_b m_w / M (the
    perpendicular part is the conservation of I thetadot). At N = 0 this is
    the stance leg acceleration, so a lift-off by the normal force is smooth.
    """
    mu = p.m_b * p.m_w / p.M
    return s[2] * s[7] ** 2 + p.K * (p.L0 - s[2] + dL) / mu


def touchdown_reset(s) -> np.ndarray:
    """Post-impact state: axle zdot -> 0, xdot and the base velocity kept."""
    out = np.array(s, dtype=float)
    L, th, zd = s[2], s[3], s[5]
    out[5] = 0.0
    out[6] = s[6] + zd * math.cos(th)
    out[7] = s[7] - zd * math.sin(th) / L
    return out


class WslipPlant(LeafSystem):
    """Hybrid (stance/flight) W-SLIP plant.

    .. pydrake_system::

        name: WslipPlant
        input_ports:
        - wslip_input
        - flight_leg_length
        - takeoff_time
        output_ports:
        - state
        - mode
        - com
        - ground_force
        - applied_input
        - takeoff_state
        - touchdown_state

    Inputs: ``wslip_input`` (tau_w [N m], dL [m]), used in stance, saturated;
    unconnected means zero. ``flight_leg_length`` (L_cmd, Ldot_cmd,
    Lddot_cmd), used in flight; unconnected or NaN means the leg is driven by
    its spring-actuator force under ``wslip_input``'s dL.
    ``takeoff_time`` (absolute time [s], NaN/inf for none); unconnected means
    the constructor's ``takeoff_time``.

    Outputs: ``state`` (8), ``mode`` (1, a :class:`WslipMode` value), ``com``
    (c_x, c_z, c_x dot, c_z dot) with c_z above the datum, ``ground_force``
    (f_x, N) [N] (zero in flight), ``applied_input`` (the saturated
    (tau_w, dL)), ``takeoff_state`` (t, state at the latest take-off; NaN
    before the first) and ``touchdown_state`` (t, state just before and just
    after the latest touchdown impact: 17 numbers; NaN before the first).

    Args:
        params: model parameters (masses, spring, wheel radius, limits).
        terrain: callable x -> ground height [m] above the datum, used for
            touchdown (default flat at 0). Stance treats the ground under the
            wheel as horizontal at the touchdown height.
        takeoff_time: commanded take-off time used while the ``takeoff_time``
            input is unconnected (default: none).
        flight_leg_servo_frequency: w [rad/s] of the flight leg-length servo.
    """

    def __init__(
        self,
        params: WslipParams | None = None,
        terrain: Callable[[float], float] | None = None,
        takeoff_time: float = math.inf,
        flight_leg_servo_frequency: float = 60.0,
    ):
        super().__init__()
        self._p = params if params is not None else WslipParams()
        self._terrain = terrain if terrain is not None else flat_terrain
        self._default_takeoff_time = float(takeoff_time)
        self._w = float(flight_leg_servo_frequency)

        self.DeclareContinuousState(4, 4, 0)
        # mode, start time of the current stance phase.
        self._mode_index = self.DeclareDiscreteState(
            np.array([float(WslipMode.STANCE), -math.inf])
        )
        self._takeoff_index = self.DeclareDiscreteState(np.full(1 + STATE_SIZE, np.nan))
        self._touchdown_index = self.DeclareDiscreteState(np.full(1 + 2 * STATE_SIZE, np.nan))

        self._u_port = self.DeclareVectorInputPort("wslip_input", 2)
        self._leg_port = self.DeclareVectorInputPort("flight_leg_length", 3)
        self._takeoff_port = self.DeclareVectorInputPort("takeoff_time", 1)

        xc = {self.xc_ticket()}
        mode_t = {self.discrete_state_ticket(self._mode_index)}
        self.DeclareVectorOutputPort("state", STATE_SIZE, self._calc_state,
                                     prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("mode", 1, self._calc_mode, prerequisites_of_calc=mode_t)
        self.DeclareVectorOutputPort("com", 4, self._calc_com, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort(
            "ground_force", 2, self._calc_ground_force,
            prerequisites_of_calc=xc | mode_t | {self._u_port.ticket()},
        )
        self.DeclareVectorOutputPort(
            "applied_input", 2, self._calc_applied_input,
            prerequisites_of_calc={self._u_port.ticket()},
        )
        self.DeclareVectorOutputPort(
            "takeoff_state", 1 + STATE_SIZE, self._calc_takeoff_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._takeoff_index)},
        )
        self.DeclareVectorOutputPort(
            "touchdown_state", 1 + 2 * STATE_SIZE, self._calc_touchdown_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._touchdown_index)},
        )

        self._touchdown_witness = self.MakeWitnessFunction(
            "touchdown", WitnessFunctionDirection.kPositiveThenNonPositive,
            self._wheel_clearance, UnrestrictedUpdateEvent(self._on_touchdown),
        )
        self._normal_force_witness = self.MakeWitnessFunction(
            "normal_force", WitnessFunctionDirection.kPositiveThenNonPositive,
            self._normal_force_witness_value, UnrestrictedUpdateEvent(self._on_takeoff),
        )
        self._takeoff_time_witness = self.MakeWitnessFunction(
            "takeoff_time", WitnessFunctionDirection.kPositiveThenNonPositive,
            self._takeoff_time_witness_value, UnrestrictedUpdateEvent(self._on_takeoff),
        )
        self.DeclarePerStepUnrestrictedUpdateEvent(self._per_step_contact_check)

    # -- accessors --------------------------------------------------------------

    @property
    def params(self) -> WslipParams:
        return self._p

    @property
    def terrain(self) -> Callable[[float], float]:
        return self._terrain

    def get_wslip_input_port(self):
        return self._u_port

    def get_flight_leg_length_input_port(self):
        return self._leg_port

    def get_takeoff_time_input_port(self):
        return self._takeoff_port

    def get_state_output_port(self):
        return self.GetOutputPort("state")

    def get_mode_output_port(self):
        return self.GetOutputPort("mode")

    def get_com_output_port(self):
        return self.GetOutputPort("com")

    def get_ground_force_output_port(self):
        return self.GetOutputPort("ground_force")

    def get_applied_input_output_port(self):
        return self.GetOutputPort("applied_input")

    def get_takeoff_state_output_port(self):
        return self.GetOutputPort("takeoff_state")

    def get_touchdown_state_output_port(self):
        return self.GetOutputPort("touchdown_state")

    def set_state(self, context, state, mode: WslipMode = WslipMode.STANCE) -> None:
        """Set the 8-state and mode in this plant's (sub)context.

        In stance z and zdot are overwritten with terrain(x) + r and 0. The
        initial stance phase counts as having started at -inf, so any finite
        ``takeoff_time`` command is honoured.
        """
        s = np.array(state, dtype=float)
        if s.shape != (STATE_SIZE,):
            raise ValueError(f"WslipPlant.set_state: expected 8 numbers, got shape {s.shape}")
        if WslipMode(mode) == WslipMode.STANCE:
            s[1] = self._terrain(s[0]) + self._p.wheel_radius
            s[5] = 0.0
        context.SetContinuousState(s)
        context.SetDiscreteState(self._mode_index, np.array([float(mode), -math.inf]))

    # -- helpers ----------------------------------------------------------------

    def _mode(self, context) -> WslipMode:
        return WslipMode(int(context.get_discrete_state(self._mode_index).GetAtIndex(0)))

    def _x(self, context) -> np.ndarray:
        return context.get_continuous_state_vector().CopyToVector()

    def _u(self, context) -> np.ndarray:
        if not self._u_port.HasValue(context):
            return np.zeros(2)
        return saturate_input(self._p, self._u_port.Eval(context))

    def _commanded_takeoff(self, context) -> float:
        if self._takeoff_port.HasValue(context):
            t = float(self._takeoff_port.Eval(context)[0])
            return math.inf if math.isnan(t) else t
        return self._default_takeoff_time

    def _takeoff_command_valid(self, context) -> tuple[bool, float]:
        t_cmd = self._commanded_takeoff(context)
        stance_start = context.get_discrete_state(self._mode_index).GetAtIndex(1)
        return (math.isfinite(t_cmd) and t_cmd > stance_start), t_cmd

    def _leg_acceleration(self, context, s) -> float:
        """Flight Lddot: the kinematic command's servo, or the spring-actuator force."""
        if self._leg_port.HasValue(context):
            L_cmd, Ld_cmd, Ldd_cmd = self._leg_port.Eval(context)
            if math.isfinite(L_cmd) and math.isfinite(Ld_cmd) and math.isfinite(Ldd_cmd):
                w = self._w
                return Ldd_cmd + w * w * (L_cmd - s[2]) + 2.0 * w * (Ld_cmd - s[6])
        return flight_leg_acceleration_from_force(self._p, s, self._u(context)[1])

    # -- dynamics ---------------------------------------------------------------

    def DoCalcTimeDerivatives(self, context, derivatives):
        s = self._x(context)
        if self._mode(context) == WslipMode.STANCE:
            xdot = stance_derivatives(self._p, s, self._u(context))
        else:
            xdot = flight_derivatives(self._p, s, self._leg_acceleration(context, s))
        derivatives.get_mutable_vector().SetFromVector(xdot)

    # -- witness functions and events --------------------------------------------

    def DoGetWitnessFunctions(self, context):
        if self._mode(context) == WslipMode.STANCE:
            return [self._normal_force_witness, self._takeoff_time_witness]
        return [self._touchdown_witness]

    def _wheel_clearance(self, context) -> float:
        s = self._x(context)
        return s[1] - self._terrain(s[0]) - self._p.wheel_radius

    def _normal_force_witness_value(self, context) -> float:
        return float(stance_ground_force(self._p, self._x(context), self._u(context))[1])

    def _takeoff_time_witness_value(self, context) -> float:
        valid, t_cmd = self._takeoff_command_valid(context)
        return t_cmd - context.get_time() if valid else 1.0

    def _record_takeoff(self, context, state) -> None:
        t = context.get_time()
        stance_start = context.get_discrete_state(self._mode_index).GetAtIndex(1)
        state.get_mutable_discrete_state(self._mode_index).set_value(
            np.array([float(WslipMode.FLIGHT), stance_start])
        )
        state.get_mutable_discrete_state(self._takeoff_index).set_value(
            np.concatenate([[t], self._x(context)])
        )

    def _on_takeoff(self, context, event, state):
        if self._mode(context) != WslipMode.STANCE:
            return EventStatus.DidNothing()
        self._record_takeoff(context, state)
        return EventStatus.Succeeded()

    def _per_step_contact_check(self, context, state):
        if self._mode(context) == WslipMode.FLIGHT:
            # A wheel below the terrain and still moving down has landed even if
            # the witness never saw it above the ground (a take-off whose leg
            # motion pushes the wheel down at once).
            s = self._x(context)
            clearance = self._wheel_clearance(context)
            if clearance <= 0.0 and s[5] < 0.0:
                return self._land(context, state, z_shift=-clearance)
            return EventStatus.DidNothing()
        valid, t_cmd = self._takeoff_command_valid(context)
        due = valid and t_cmd <= context.get_time()
        if not due:
            due = self._normal_force_witness_value(context) < 0.0
        if not due:
            return EventStatus.DidNothing()
        self._record_takeoff(context, state)
        return EventStatus.Succeeded()

    def _on_touchdown(self, context, event, state):
        if self._mode(context) != WslipMode.FLIGHT:
            return EventStatus.DidNothing()
        return self._land(context, state, z_shift=0.0)

    def _land(self, context, state, z_shift: float):
        """Touchdown impact; ``z_shift`` lifts an axle found below the terrain onto it."""
        t = context.get_time()
        pre = self._x(context)
        post = touchdown_reset(pre)
        post[1] += z_shift
        state.get_mutable_continuous_state().SetFromVector(post)
        state.get_mutable_discrete_state(self._mode_index).set_value(
            np.array([float(WslipMode.STANCE), t])
        )
        state.get_mutable_discrete_state(self._touchdown_index).set_value(
            np.concatenate([[t], pre, post])
        )
        return EventStatus.Succeeded()

    # -- outputs ----------------------------------------------------------------

    def _calc_state(self, context, output: BasicVector):
        output.SetFromVector(self._x(context))

    def _calc_mode(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self._mode(context)))

    def _calc_com(self, context, output: BasicVector):
        s = self._x(context)
        cx, cz = com(self._p, s[0], s[1], s[2], s[3])
        cxd, czd = com_velocity(self._p, s[4], s[5], s[2], s[3], s[6], s[7])
        output.SetFromVector([cx, cz, cxd, czd])

    def _calc_ground_force(self, context, output: BasicVector):
        if self._mode(context) == WslipMode.FLIGHT:
            output.SetFromVector(np.zeros(2))
            return
        output.SetFromVector(stance_ground_force(self._p, self._x(context), self._u(context)))

    def _calc_applied_input(self, context, output: BasicVector):
        output.SetFromVector(self._u(context))

    def _calc_takeoff_state(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._takeoff_index).value())

    def _calc_touchdown_state(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._touchdown_index).value())


# ---------------------------------------------------------------------------
# Simulation helpers.


def make_wslip_simulator(
    diagram, accuracy: float = WITNESS_ACCURACY, max_step_size: float = MAX_STEP_SIZE
) -> Simulator:
    """A Simulator for diagrams holding a :class:`WslipPlant`.

    Error-controlled RK3 with ``accuracy`` (default 1e-6; looser settings can
    miss touchdown or take-off events) and a step of at most ``max_step_size``.
    """
    simulator = Simulator(diagram)
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme="runge_kutta3",
            accuracy=accuracy,
            max_step_size=max_step_size,
            use_error_control=True,
            publish_every_time_step=False,
        ),
        simulator,
    )
    # Witness isolation reads the accuracy from the context, not the integrator.
    simulator.get_mutable_context().SetAccuracy(accuracy)
    return simulator


class FunctionSource(LeafSystem):
    """A vector source y = f(t) (f returns ``size`` numbers); time-dependent only."""

    def __init__(self, f: Callable[[float], np.ndarray], size: int):
        super().__init__()
        self._f = f
        self.DeclareVectorOutputPort(
            "y", size, self._calc, prerequisites_of_calc={self.time_ticket()}
        )

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(np.asarray(self._f(context.get_time()), dtype=float))


@dataclass
class WslipLog:
    """Per-step samples of a W-SLIP simulation (one row per integration step)."""

    # Sample times [s], shape (n,).
    times: np.ndarray
    # W-SLIP states, shape (n, 8).
    states: np.ndarray
    # WslipMode values, shape (n,).
    modes: np.ndarray
    # Saturated inputs (tau_w, dL), shape (n, 2).
    inputs: np.ndarray
    # Ground reaction (f_x, N), shape (n, 2).
    ground_forces: np.ndarray
    # Latest take-off record (t, state), 9 numbers (NaN if none).
    takeoff: np.ndarray = field(default_factory=lambda: np.full(9, np.nan))
    # Latest touchdown record (t, pre-impact state, post-impact state), 17 numbers.
    touchdown: np.ndarray = field(default_factory=lambda: np.full(17, np.nan))


def _as_source(value, size: int) -> Callable[[float], np.ndarray]:
    if callable(value):
        return value
    if hasattr(value, "value") and hasattr(value, "end_time"):  # a Drake Trajectory
        return lambda t: np.asarray(value.value(t)).reshape(-1)
    const = np.asarray(value, dtype=float).reshape(size)
    return lambda t: const


def simulate_wslip(
    initial_state,
    t_final: float,
    *,
    params: WslipParams | None = None,
    mode: WslipMode = WslipMode.STANCE,
    wslip_input=(0.0, 0.0),
    flight_leg_length=None,
    takeoff_time: float = math.inf,
    terrain: Callable[[float], float] | None = None,
    accuracy: float = WITNESS_ACCURACY,
    stop_at_touchdown: bool = False,
) -> WslipLog:
    """Simulate the open-loop plant and return a :class:`WslipLog`.

    ``wslip_input`` and ``flight_leg_length`` may be constants, callables
    t -> vector, or Drake trajectories; ``flight_leg_length=None`` leaves the
    port unconnected (force-driven leg in flight). ``stop_at_touchdown`` ends the
    run at the first touchdown.
    """
    plant_params = params if params is not None else WslipParams()
    builder = DiagramBuilder()
    plant = builder.AddSystem(WslipPlant(plant_params, terrain=terrain, takeoff_time=takeoff_time))
    u_src = builder.AddSystem(FunctionSource(_as_source(wslip_input, 2), 2))
    builder.Connect(u_src.get_output_port(), plant.get_wslip_input_port())
    if flight_leg_length is not None:
        leg_src = builder.AddSystem(FunctionSource(_as_source(flight_leg_length, 3), 3))
        builder.Connect(leg_src.get_output_port(), plant.get_flight_leg_length_input_port())
    loggers = [
        LogVectorOutput(plant.get_output_port(i), builder)
        for i in (
            plant.get_state_output_port().get_index(),
            plant.get_mode_output_port().get_index(),
            plant.get_applied_input_output_port().get_index(),
            plant.get_ground_force_output_port().get_index(),
        )
    ]
    diagram = builder.Build()
    simulator = make_wslip_simulator(diagram, accuracy=accuracy)
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.set_state(plant_context, initial_state, mode)
    if stop_at_touchdown:
        def monitor(root_context):
            td = plant.get_touchdown_state_output_port().Eval(
                plant.GetMyContextFromRoot(root_context))
            if np.isfinite(td[0]):
                return EventStatus.ReachedTermination(plant, "touchdown")
            return EventStatus.DidNothing()
        simulator.set_monitor(monitor)
    simulator.Initialize()
    simulator.AdvanceTo(t_final)
    logs = [lg.FindLog(context) for lg in loggers]
    plant_context = plant.GetMyContextFromRoot(context)
    return WslipLog(
        times=logs[0].sample_times().copy(),
        states=logs[0].data().T.copy(),
        modes=logs[1].data()[0].astype(int),
        inputs=logs[2].data().T.copy(),
        ground_forces=logs[3].data().T.copy(),
        takeoff=plant.get_takeoff_state_output_port().Eval(plant_context).copy(),
        touchdown=plant.get_touchdown_state_output_port().Eval(plant_context).copy(),
    )
