"""The protective stop: when a fall cannot be caught, every joint is damped.

A real robot that is going down stops driving its joints into the fall:
:class:`ProtectiveStop` passes the controllers' actuation through until its
``protective_stop`` input (the phase switcher's latch, FALL_DETECTED) is
nonzero, then outputs pure viscous damping, tau_j = -d_j qdot_j, on every
actuated joint (hips and knees ``leg_damping``, wheels ``wheel_damping``),
bounded by the actuators' effort limits: the legs fold slowly instead of
kicking, the wheels stop instead of spinning up.

No ``from __future__ import annotations``: pydrake's ``yaml_load_typed``
reads the config dataclass's field types.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from wslip_drake.config_loader import bounded
from wslip_drake.station import ACTUATOR_NAMES, nezha_instance


@dataclass
class ProtectiveStopConfig:
    """Joint damping of the protective stop."""

    # Hip and knee damping [N m s/rad]: 60 N m (the torque limit) at 10 rad/s.
    leg_damping: float = bounded(6.0, 0.0, None)
    # Wheel damping [N m s/rad]: 10 N m (the torque limit) at 20 rad/s.
    wheel_damping: float = bounded(0.5, 0.0, None)


class ProtectiveStop(LeafSystem):
    """The controllers' actuation, or joint damping once stopped.

    .. pydrake_system::

        name: ProtectiveStop
        input_ports:
        - actuation
        - plant_state
        - protective_stop
        output_ports:
        - actuation

    ``actuation`` (in :data:`~wslip_drake.station.ACTUATOR_NAMES` order) and
    ``plant_state`` (the station's ``state``); ``protective_stop`` (1):
    nonzero = damp. Direct feedthrough of its inputs, no state.
    """

    def __init__(self, plant, config: ProtectiveStopConfig | None = None):
        super().__init__()
        config = config or ProtectiveStopConfig()
        instance = nezha_instance(plant)
        nq = plant.num_positions(instance)
        joints = [plant.GetJointActuatorByName(n, instance).joint() for n in ACTUATOR_NAMES]
        # Rows of each actuated joint's rate in the instance's state.
        v_index = plant.GetVelocitiesFromArray(
            instance, np.arange(plant.num_velocities(), dtype=float))
        self._rate_rows = np.array(
            [nq + int(np.flatnonzero(v_index == j.velocity_start())[0]) for j in joints])
        self._damping = np.array([config.wheel_damping if "wheel" in n else config.leg_damping
                                  for n in ACTUATOR_NAMES])
        self._limit = np.array([plant.GetJointActuatorByName(n, instance).effort_limit()
                                for n in ACTUATOR_NAMES])
        n = len(ACTUATOR_NAMES)
        self._command = self.DeclareVectorInputPort("actuation", n)
        self._state = self.DeclareVectorInputPort(
            "plant_state", plant.num_multibody_states(instance))
        self._stop = self.DeclareVectorInputPort("protective_stop", 1)
        self._actuation = self.DeclareVectorOutputPort(
            "actuation", BasicVector(n), self._calc,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_actuation_input_port(self):
        return self._command

    def get_plant_state_input_port(self):
        return self._state

    def get_protective_stop_input_port(self):
        return self._stop

    def get_actuation_output_port(self):
        return self._actuation

    def damping_torques(self, plant_state) -> np.ndarray:
        """-d qdot per actuator, within the effort limits."""
        rates = np.asarray(plant_state)[self._rate_rows]
        return np.clip(-self._damping * rates, -self._limit, self._limit)

    def _calc(self, context, output):
        if self._stop.Eval(context)[0] == 0.0:
            output.SetFromVector(self._command.Eval(context))
        else:
            output.SetFromVector(self.damping_torques(self._state.Eval(context)))
