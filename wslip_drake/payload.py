"""Payload estimate: the torso's mass, weighed while the robot drives before a jump.

A payload changes where the torso-and-thighs CoM (the W-SLIP's m_b) sits, and
the leg angle theta is measured to it: planned and tracked with the nominal
mass, a take-off leaves the wrong angular momentum (measured: +1.0 kg m^2/s
with the torso x0.7, against -0.4 nominal; docs/robustness.md). The robot
can weigh itself: rolling steadily, its estimated wheel load (the hip and
knee torques through the leg statics, :class:`~wslip_drake.projection.WheelLoadEstimator`)
exceeds what the nominal robot needs by the payload's weight.

:class:`PayloadEstimator` averages the wheel load over a window that ends at
the (first) jump start and then holds

    m_torso = m_torso_nominal + (mean load - nominal load) / g,

the nominal load being the estimator's reading for the nominal robot
standing (:func:`nominal_standing_load`: the static joint torques of the
controllers' joint model, axles held). The payload is taken to sit at the
torso's CoM (a CoM shift is not estimated). The estimate feeds the
:class:`~wslip_drake.projection.StateProjection` whose leg angle the
planners and controllers read.

No ``from __future__ import annotations``: pydrake's ``yaml_load_typed``
reads the config dataclass's field types.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.config_loader import bounded
from wslip_drake.control.task_space import TaskSpaceController
from wslip_drake.projection import WheelLoadEstimator
from wslip_drake.station import (
    ACTUATOR_NAMES,
    BASE_BODY,
    LEG_JOINT_NAMES,
    StationConfig,
    nezha_instance,
    standing_positions,
)


@dataclass
class PayloadEstimatorConfig:
    """The torso-mass estimate before the jump."""

    # Estimate the torso's mass (False: the planners and controllers use the nominal one).
    enabled: bool = True
    # Length of the averaging window that ends at the jump start [s]: the robot rolls at
    # the commanded speed then (the approach ramp ends 0.5 s before the jump by default).
    window: float = bounded(0.4, 0.01, 10.0)
    # The estimate stays within [1 - this, 1 + this] x the nominal torso mass.
    max_relative_change: float = bounded(1.0, 0.0, 10.0)
    # Sample period of the window when its end is not known in advance (a jump
    # requested by position or on command: a ring buffer of the last window) [s];
    # 100 Hz keeps that buffer's cost small over a long drive.
    ring_period: float = bounded(0.01, 0.001, 0.1)


def nominal_standing_load(plant, station: StationConfig | None = None) -> float:
    """The wheel load estimator's reading [N] for the nominal robot standing as
    in ``station``: the hip and knee torques that hold it still with the
    axles held (the task-space controller's static joint model)."""
    x = np.concatenate([standing_positions(plant, station or StationConfig()),
                        np.zeros(plant.num_velocities())])
    torques = TaskSpaceController(plant).CalcJointModel(x).gravity
    u = np.zeros(len(ACTUATOR_NAMES))
    for name, tau in zip(LEG_JOINT_NAMES, torques, strict=True):
        u[ACTUATOR_NAMES.index(name)] = tau
    estimator = WheelLoadEstimator(plant)
    context = estimator.CreateDefaultContext()
    estimator.get_plant_state_input_port().FixValue(context, x)
    estimator.get_actuation_input_port().FixValue(context, u)
    return float(estimator.get_wheel_load_output_port().Eval(context)[0])


class PayloadEstimator(LeafSystem):
    """The torso's mass from the wheel load averaged before the jump.

    .. pydrake_system::

        name: PayloadEstimator
        input_ports:
        - wheel_load
        output_ports:
        - torso_mass

    ``wheel_load`` (1): the estimated wheel load [N]. ``torso_mass`` (1): the
    nominal torso mass until the window ends, then the estimate (module doc).
    The window ends at ``t_end`` or, with ``t_end`` None, at the first jump
    start on the ``event_times`` input (a phase switcher's; for jumps
    requested by position, whose start time is not known before). A periodic
    update at ``period`` sums the load over [t_end - window, t_end) in
    discrete state (sum, count, estimate) or, without ``t_end``, keeps the
    last window of (time, load) samples in a ring buffer.
    """

    def __init__(self, plant, config: PayloadEstimatorConfig, *, t_end: float | None,
                 nominal_load: float, period: float = 0.002):
        """``period``: the sample period of a window ending at ``t_end`` (with
        ``t_end`` None, ``config.ring_period``)."""
        super().__init__()
        torso = plant.GetBodyByName(BASE_BODY, nezha_instance(plant))
        self._nominal = float(torso.default_mass())
        self._nominal_load = float(nominal_load)
        self._g = float(np.linalg.norm(plant.gravity_field().gravity_vector()))
        self._window_length = config.window
        self._window = None if t_end is None else (float(t_end) - config.window, float(t_end))
        self._bounds = (self._nominal * max(0.0, 1.0 - config.max_relative_change),
                        self._nominal * (1.0 + config.max_relative_change))
        self._load = self.DeclareVectorInputPort("wheel_load", 1)
        self._event_times = self.DeclareVectorInputPort("event_times", 3)
        # (sum, count, estimate), then a ring buffer of (time, load) for t_end None.
        period = period if t_end is not None else config.ring_period
        self._n = int(math.ceil(config.window / period)) + 1 if t_end is None else 0
        initial = np.concatenate([[0.0, 0.0, self._nominal], np.full(2 * self._n, np.nan)])
        self._state = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period, 0.0, self._update if t_end is not None else self._update_ring)
        self._mass = self.DeclareVectorOutputPort(
            "torso_mass", BasicVector(1), self._calc_mass,
            prerequisites_of_calc={self.xd_ticket()})

    def get_event_times_input_port(self):
        return self._event_times

    def get_wheel_load_input_port(self):
        return self._load

    def get_torso_mass_output_port(self):
        return self._mass

    @property
    def nominal_mass(self) -> float:
        return self._nominal

    def estimate(self, mean_load: float) -> float:
        """The torso mass for a mean wheel load [N] (bounded)."""
        mass = self._nominal + (mean_load - self._nominal_load) / self._g
        return min(max(mass, self._bounds[0]), self._bounds[1])

    def _update(self, context, discrete_state):
        t = context.get_time()
        total, count, mass = context.get_discrete_state(self._state).get_value()
        start, end = self._window
        if t < start - 1e-9 or count < 0:  # before the window, or latched
            return EventStatus.DidNothing()
        if t < end - 1e-9:
            load = float(self._load.Eval(context)[0])
            if math.isfinite(load):
                total, count = total + load, count + 1
        elif count > 0:
            mass, count = self.estimate(total / count), -1.0  # latched (-1)
        else:
            count = -1.0  # no finite sample: the nominal mass stays
        discrete_state.get_mutable_vector(self._state).SetFromVector([total, count, mass])
        return EventStatus.Succeeded()

    def _update_ring(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value().copy()
        if x[1] < 0:
            return EventStatus.DidNothing()  # latched
        t_jump = float(self._event_times.Eval(context)[0])
        times, loads = x[3:3 + self._n], x[3 + self._n:]
        if math.isfinite(t_jump):
            use = (times < t_jump - 1e-9) & (times >= t_jump - self._window_length - 1e-9)
            use &= np.isfinite(loads)
            if np.any(use):
                x[2] = self.estimate(float(np.mean(loads[use])))
            x[1] = -1.0
        else:
            k = int(x[0]) % self._n  # x[0]: samples taken
            times[k], loads[k] = context.get_time(), float(self._load.Eval(context)[0])
            x[0] += 1
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
        return EventStatus.Succeeded()

    def _calc_mass(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[2])
