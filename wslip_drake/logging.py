"""The jump's loggers: which ports are logged, how, and under which names.

Each logged port ``name`` gets a ZeroOrderHold ``<name>_sample`` and a
VectorLogSink ``<name>_log`` (:func:`add_loggers`); :func:`read_logs` finds
them again by those names, and :func:`seed_log_samples` sets the holds to
their inputs at the start. Three small systems turn non-vector ports into
logged vectors: :class:`ReferenceSampler`, :class:`PlanRecord` and
:class:`ContactMonitor`.

The loggers record a hold's sample: the hold's update at t_k reads the port
before that instant's updates, as the planners and controllers do, so the
sample is the value at t_k (and a cache hit), whereas a logger's own publish
comes after them (the plant one step on: a second projection and reference
evaluation per tick).
"""

from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, ZeroOrderHold

from wslip_drake.control.references import TrackingReference, constant_reference
from wslip_drake.station import WHEEL_BODIES, nezha_instance
from wslip_drake.wslip.plans import StancePlan

#: Diagram ports logged by the jump, in order.
LOGGED = ("state", "actuation", "phase", "wslip_state", "twip_state", "com_state",
          "wheel_heights", "wheel_load", "reference", "contacts", "plans", "event_times",
          "jump")
#: Logged when the diagram has them: live drive commands (the command, the
#: refusals) and the estimator's projected state.
OPTIONAL_LOGGED = ("drive_command", "refused", "estimated_state", "estimated_wslip_state",
                   "estimated_twip_state", "estimated_com_state")
#: Sample period of the loggers [s] (the controllers' 500 Hz) ...
LOG_PERIOD = 0.002
#: ... and of the stance plan records (the planner's 25 Hz).
PLAN_LOG_PERIOD = 0.04


def sample_name(port: str) -> str:
    """The name of the ZeroOrderHold that samples ``port``."""
    return f"{port}_sample"


def log_name(port: str) -> str:
    """The name of the logger of ``port``."""
    return f"{port}_log"


def add_loggers(builder, ports: dict, period: float = LOG_PERIOD) -> None:
    """A sampled logger every ``period`` for each of :data:`LOGGED` and
    :data:`OPTIONAL_LOGGED` in ``ports`` (name -> output port: all of
    LOGGED for a jump; a side's share of them for one side of it); the plans
    every ``PLAN_LOG_PERIOD``."""
    for name in tuple(n for n in LOGGED + OPTIONAL_LOGGED if n in ports):
        period_n = max(PLAN_LOG_PERIOD, period) if name == "plans" else period
        hold = builder.AddNamedSystem(sample_name(name),
                                      ZeroOrderHold(period_n, ports[name].size()))
        builder.Connect(ports[name], hold.get_input_port())
        logger = LogVectorOutput(hold.get_output_port(), builder, publish_period=period_n)
        logger.set_name(log_name(name))


def _logged(diagram) -> tuple[str, ...]:
    return tuple(n for n in LOGGED + OPTIONAL_LOGGED if diagram.HasSubsystemNamed(log_name(n)))


def read_logs(diagram, context) -> dict:
    """name -> the VectorLog of each logged port (:func:`add_loggers`)."""
    return {name: diagram.GetSubsystemByName(log_name(name)).FindLog(context)
            for name in _logged(diagram)}


def seed_log_samples(diagram, context) -> None:
    """Set each logger's hold to its input now.

    A hold's first update is the first step's, but Simulator.Initialize
    already publishes the t = 0 log entry; seeded here, that entry is the
    initial value (of the default state, before initialization events), not
    the holds' default zero."""
    for name in _logged(diagram):
        hold = diagram.GetSubsystemByName(sample_name(name))
        hold_context = hold.GetMyMutableContextFromRoot(context)
        hold.SetVectorState(hold_context, hold.get_input_port().Eval(hold_context))


class ReferenceSampler(LeafSystem):
    """The reference at the context time as a vector, for logging:
    (L*, theta*, xdot*, tau_w*, Ldot*, Lddot*, thetadot*)."""

    def __init__(self):
        super().__init__()
        self.DeclareAbstractInputPort(
            "reference", AbstractValue.Make(constant_reference(leg_length=0.7)))
        self.DeclareVectorOutputPort("sample", BasicVector(7), self._calc)

    def _calc(self, context, output):
        reference: TrackingReference = self.get_input_port().Eval(context)
        s = reference.sample(context.get_time())
        output.SetFromVector([s.leg_length, s.tilt, s.forward_speed, s.wheel_torque,
                              s.leg_length_rate, s.leg_length_accel, s.tilt_rate])


class PlanRecord(LeafSystem):
    """The published stance plan's (t_start, solve ms, success, kind) as a vector."""

    def __init__(self, placeholder: StancePlan):
        super().__init__()
        self.DeclareAbstractInputPort("stance_plan", AbstractValue.Make(placeholder))
        self.DeclareVectorOutputPort("record", BasicVector(4), self._calc)

    def _calc(self, context, output):
        plan: StancePlan = self.get_input_port().Eval(context)
        d = plan.diagnostics
        kind = 0.0 if plan.is_empty else (1.0 if plan.kind.value == "takeoff" else 2.0)
        output.SetFromVector([plan.t_start, d.total_ms, float(d.success), kind])


class ContactMonitor(LeafSystem):
    """Counts the plant's contacts: (wheel-ground, any other robot geometry)."""

    def __init__(self, plant):
        super().__init__()
        instance = nezha_instance(plant)
        self._wheels = {plant.GetBodyByName(n, instance).index() for n in WHEEL_BODIES}
        self._robot = set(plant.GetBodyIndices(instance))
        self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
        self.DeclareVectorOutputPort("counts", BasicVector(2), self._calc)

    def _calc(self, context, output):
        results: ContactResults = self.get_input_port().Eval(context)
        wheel = other = 0
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            for body in (info.bodyA_index(), info.bodyB_index()):
                if body in self._wheels:
                    wheel += 1
                elif body in self._robot:
                    other += 1
        output.SetFromVector([wheel, other])
