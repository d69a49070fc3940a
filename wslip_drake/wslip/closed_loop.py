"""A W-SLIP jump in closed loop: hybrid plant + stance planner + flight planner.

    WslipPlant.state ─────────────> StancePlannerSystem.wslip_state
    StancePlannerSystem.wslip_input ─> WslipPlant.wslip_input
    WslipPlant.takeoff_state ─┬──> FlightPlannerSystem.takeoff_state
                              └──> WslipJumpController.takeoff_state
    WslipPlant.touchdown_state ───> WslipJumpController.touchdown_state
    FlightPlannerSystem.flight_leg_length ─> WslipPlant.flight_leg_length
    WslipJumpController.stance_target ─> StancePlannerSystem.stance_target
    WslipJumpController.takeoff_time ──> WslipPlant.takeoff_time

The phase selection (:class:`WslipJumpController`) is stateless: it reads
the plant's take-off and touchdown records. Before the first touchdown it
asks the stance planner for the take-off target (reached at the absolute
time ``takeoff_time``, which is also the plant's commanded take-off time);
after a touchdown it asks for a landing target (``targets.landing_target``:
steady rolling at the landing speed, theta = 0, leg at ``landing_L``)
``landing_horizon`` seconds after the touchdown. The plant switches to
stance at the touchdown impact, i.e. when the wheel's vertical velocity is
reset to zero, which is the paper's landing trigger.

No ``from __future__ import annotations`` here (``JumpConfig`` is YAML-loadable).
"""

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import SimulatorStatus
from pydrake.systems.framework import BasicVector, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from wslip_drake.config_loader import bounded
from wslip_drake.wslip.flight_planner import FlightPlannerConfig, FlightPlannerSystem
from wslip_drake.wslip.model import WslipParams, com_velocity
from wslip_drake.wslip.plans import PlanKind, StanceTarget
from wslip_drake.wslip.plant import WslipMode, WslipPlant, make_wslip_simulator
from wslip_drake.wslip.stance_planner import StancePlannerConfig
from wslip_drake.wslip.stance_planner_system import StancePlannerSystem
from wslip_drake.wslip.targets import landing_target

# The paper's take-off state (Sec. VI-B): it gives a CoM apex of 1 m.
PAPER_TAKEOFF_THETA_DEG = 5.0
PAPER_TAKEOFF_THETADOT_DEG_S = -9.91
PAPER_TAKEOFF_L = 0.79
PAPER_TAKEOFF_LDOT = 3.42


@dataclass
class JumpConfig:
    """Phase selection of one jump (take-off target, timing, landing)."""

    # Absolute take-off time [s]: end of the take-off stance plan and the
    # plant's commanded take-off (the run starts at t = 0).
    takeoff_time: float = bounded(0.9, 0.0, 10.0, lo_open=True)
    # Take-off leg angle theta_TO [deg] (paper: 5).
    takeoff_theta_deg: float = bounded(PAPER_TAKEOFF_THETA_DEG, -60.0, 60.0)
    # Take-off leg-angle rate [deg/s] (paper: -9.91).
    takeoff_thetadot_deg_s: float = bounded(PAPER_TAKEOFF_THETADOT_DEG_S, -500.0, 500.0)
    # Take-off leg length L_TO [m] (paper: 0.79).
    takeoff_L: float = bounded(PAPER_TAKEOFF_L, 0.1, 2.0)
    # Take-off leg-length rate Ldot_TO [m/s] (paper: 3.42).
    takeoff_Ldot: float = bounded(PAPER_TAKEOFF_LDOT, -10.0, 10.0)
    # Wheel speed at take-off v_TO [m/s] (paper: initial and take-off x speed 0).
    takeoff_v: float = bounded(0.0, -5.0, 5.0)
    # Landing horizon [s] from touchdown to steady rolling.
    landing_horizon: float = bounded(0.8, 0.05, 5.0)
    # Leg length of the steady rolling after landing [m].
    landing_L: float = bounded(0.79, 0.1, 2.0)
    # Commanded rolling speed after landing [m/s]; used when
    # landing_speed_from_flight is false.
    landing_speed: float = bounded(0.0, -5.0, 5.0)
    # If true, the landing speed command is the flight's horizontal CoM
    # speed (conserved through flight and the vertical touchdown impulse).
    landing_speed_from_flight: bool = True

    def takeoff_target(self) -> StanceTarget:
        return StanceTarget(
            kind=PlanKind.TAKEOFF, t_end=self.takeoff_time, L=self.takeoff_L,
            Ld=self.takeoff_Ldot, theta=math.radians(self.takeoff_theta_deg),
            thetad=math.radians(self.takeoff_thetadot_deg_s), v=self.takeoff_v,
        )


def landing_speed_command(p: WslipParams, config: JumpConfig, takeoff_state) -> float:
    """v_cmd after landing: the flight's horizontal CoM speed, or the config's."""
    if not config.landing_speed_from_flight:
        return config.landing_speed
    s = np.asarray(takeoff_state, dtype=float)
    cxd, _ = com_velocity(p, s[4], s[5], s[2], s[3], s[6], s[7])
    return float(cxd)


class WslipJumpController(LeafSystem):
    """Phase selection for one jump: take-off target, then landing target.

    .. pydrake_system::

        name: WslipJumpController
        input_ports:
        - takeoff_state
        - touchdown_state
        output_ports:
        - stance_target
        - takeoff_time

    Inputs are the plant's ``takeoff_state`` (9) and ``touchdown_state`` (17)
    records. ``stance_target`` is a :class:`StanceTarget`: the take-off
    target until the first touchdown, then the landing target ending
    ``landing_horizon`` after it. ``takeoff_time`` is the commanded take-off
    time (the plant ignores it once a later stance phase has begun).
    """

    def __init__(self, params: WslipParams | None = None, config: JumpConfig | None = None):
        super().__init__()
        self._p = params if params is not None else WslipParams()
        self._config = config if config is not None else JumpConfig()
        self._takeoff_target = self._config.takeoff_target()
        self._takeoff_port = self.DeclareVectorInputPort("takeoff_state", 9)
        self._touchdown_port = self.DeclareVectorInputPort("touchdown_state", 17)
        records = {self._takeoff_port.ticket(), self._touchdown_port.ticket()}
        self.DeclareAbstractOutputPort(
            "stance_target", lambda: AbstractValue.Make(self._takeoff_target),
            self._calc_target, prerequisites_of_calc=records,
        )
        self.DeclareVectorOutputPort(
            "takeoff_time", 1, self._calc_takeoff_time,
            prerequisites_of_calc={self.nothing_ticket()},
        )

    @property
    def config(self) -> JumpConfig:
        return self._config

    def get_takeoff_state_input_port(self):
        return self._takeoff_port

    def get_touchdown_state_input_port(self):
        return self._touchdown_port

    def get_stance_target_output_port(self):
        return self.GetOutputPort("stance_target")

    def get_takeoff_time_output_port(self):
        return self.GetOutputPort("takeoff_time")

    def landing_target(self, touchdown_time: float, takeoff_state) -> StanceTarget:
        c = self._config
        return landing_target(
            self._p, landing_speed_command(self._p, c, takeoff_state),
            touchdown_time + c.landing_horizon, L_stand=c.landing_L,
        )

    def _calc_target(self, context, value):
        td = self._touchdown_port.Eval(context)
        if not math.isfinite(td[0]):
            value.set_value(self._takeoff_target)
            return
        to = self._takeoff_port.Eval(context)
        value.set_value(self.landing_target(float(td[0]), to[1:]))

    def _calc_takeoff_time(self, context, output: BasicVector):
        output.SetAtIndex(0, self._config.takeoff_time)


@dataclass
class WslipJumpDiagram:
    """The built diagram and its parts."""

    # The Drake diagram.
    diagram: object
    # The hybrid plant.
    plant: WslipPlant
    # The receding-horizon stance planner.
    stance_planner: StancePlannerSystem
    # The once-per-take-off flight planner.
    flight_planner: FlightPlannerSystem
    # The phase selection.
    controller: WslipJumpController
    # Per-step loggers: state, mode, applied input, ground force.
    loggers: dict = field(default_factory=dict)


def make_wslip_jump_diagram(
    params: WslipParams | None = None,
    jump_config: JumpConfig | None = None,
    stance_config: StancePlannerConfig | None = None,
    flight_config: FlightPlannerConfig | None = None,
    terrain: Callable[[float], float] | None = None,
    log: bool = True,
) -> WslipJumpDiagram:
    """Build the closed-loop jump diagram (see the module docstring)."""
    p = params if params is not None else WslipParams()
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("wslip_plant", WslipPlant(p, terrain=terrain))
    stance = builder.AddNamedSystem("stance_planner", StancePlannerSystem(p, stance_config))
    flight = builder.AddNamedSystem(
        "flight_planner", FlightPlannerSystem(p, flight_config, terrain=terrain))
    ctrl = builder.AddNamedSystem("jump_controller", WslipJumpController(p, jump_config))
    builder.Connect(plant.get_state_output_port(), stance.get_wslip_state_input_port())
    builder.Connect(stance.get_wslip_input_output_port(), plant.get_wslip_input_port())
    builder.Connect(plant.get_takeoff_state_output_port(),
                    flight.get_takeoff_state_input_port())
    builder.Connect(plant.get_takeoff_state_output_port(), ctrl.get_takeoff_state_input_port())
    builder.Connect(plant.get_touchdown_state_output_port(),
                    ctrl.get_touchdown_state_input_port())
    builder.Connect(flight.get_flight_leg_length_output_port(),
                    plant.get_flight_leg_length_input_port())
    builder.Connect(ctrl.get_stance_target_output_port(),
                    stance.get_stance_target_input_port())
    builder.Connect(ctrl.get_takeoff_time_output_port(), plant.get_takeoff_time_input_port())
    loggers = {}
    if log:
        for name in ("state", "mode", "applied_input", "ground_force", "com"):
            loggers[name] = LogVectorOutput(plant.GetOutputPort(name), builder)
            loggers[name].set_name(f"{name}_log")
    diagram = builder.Build()
    diagram.set_name("wslip_jump")
    return WslipJumpDiagram(diagram=diagram, plant=plant, stance_planner=stance,
                            flight_planner=flight, controller=ctrl, loggers=loggers)


@dataclass
class JumpResult:
    """Outcome of :func:`simulate_wslip_jump`."""

    # Per-step sample times [s], shape (n,).
    times: np.ndarray
    # Plant states, shape (n, 8).
    states: np.ndarray
    # WslipMode values, shape (n,).
    modes: np.ndarray
    # Applied (saturated) inputs (tau_w, dL), shape (n, 2).
    inputs: np.ndarray
    # Ground reaction (f_x, N), shape (n, 2).
    ground_forces: np.ndarray
    # CoM (c_x, c_z, c_x dot, c_z dot), shape (n, 4).
    com: np.ndarray
    # Take-off record (t, state), NaN if the run ended in stance.
    takeoff: np.ndarray
    # Touchdown record (t, pre-impact state, post-impact state), NaN if none.
    touchdown: np.ndarray
    # The flight plan (None without a take-off).
    flight_plan: object
    # Why the run ended: "time", "takeoff", or "fell" (leg or angle out of range).
    end_reason: str
    # Stance plans that failed (the planner's n_failures) over the run.
    planner_failures: int = 0


def simulate_wslip_jump(
    initial_state,
    t_final: float,
    *,
    jump: WslipJumpDiagram | None = None,
    stop_at_takeoff: bool = False,
    max_tilt_rad: float = math.radians(80.0),
    **diagram_kwargs,
) -> JumpResult:
    """Run a jump from ``initial_state`` (stance, t = 0) until ``t_final``.

    Pass a prebuilt ``jump`` to reuse it (its context is created afresh), or
    keyword arguments for :func:`make_wslip_jump_diagram`. The run stops
    early at take-off if ``stop_at_takeoff``, or when the model falls
    (|theta| > ``max_tilt_rad`` or L <= r).
    """
    if jump is None:
        jump = make_wslip_jump_diagram(**diagram_kwargs)
    plant = jump.plant
    r = plant.params.wheel_radius
    simulator = make_wslip_simulator(jump.diagram)
    context = simulator.get_mutable_context()
    plant.set_state(plant.GetMyMutableContextFromRoot(context), initial_state, WslipMode.STANCE)

    def monitor(root_context):
        pc = plant.GetMyContextFromRoot(root_context)
        s = pc.get_continuous_state_vector().CopyToVector()
        if abs(s[3]) > max_tilt_rad or s[2] <= r:
            return EventStatus.ReachedTermination(plant, "fell")
        if stop_at_takeoff and plant.get_mode_output_port().Eval(pc)[0] == WslipMode.FLIGHT:
            return EventStatus.ReachedTermination(plant, "takeoff")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    simulator.Initialize()
    status = simulator.AdvanceTo(t_final)
    reason = "time"
    if status.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition:
        reason = "takeoff" if "takeoff" in status.message() else "fell"
    pc = plant.GetMyContextFromRoot(context)
    logs = {k: lg.FindLog(context) for k, lg in jump.loggers.items()}
    fc = jump.flight_planner.GetMyContextFromRoot(context)

    def data(name, width):
        if name not in logs:
            return np.zeros((0, width))
        return logs[name].data().T.copy()

    return JumpResult(
        times=logs["state"].sample_times().copy() if "state" in logs else np.zeros(0),
        states=data("state", 8),
        modes=data("mode", 1)[:, 0].astype(int) if "mode" in logs else np.zeros(0, int),
        inputs=data("applied_input", 2),
        ground_forces=data("ground_force", 2),
        com=data("com", 4),
        takeoff=plant.get_takeoff_state_output_port().Eval(pc).copy(),
        touchdown=plant.get_touchdown_state_output_port().Eval(pc).copy(),
        flight_plan=jump.flight_planner.get_flight_plan_output_port().Eval(fc),
        end_reason=reason,
        planner_failures=int(jump.stance_planner.get_flags(
            jump.stance_planner.GetMyContextFromRoot(context))["n_failures"]),
    )
