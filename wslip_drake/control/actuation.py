"""The actuation mux: the controllers' joint and wheel torques -> the station's
``actuation`` vector."""

import math

import numpy as np
from numba import njit, void
from pydrake.systems.framework import BasicVector, LeafSystem

from wslip_drake.compiled import INDICES, OUT_VECTOR, VECTOR
from wslip_drake.station import ACTUATOR_NAMES, LEG_JOINT_NAMES, WHEEL_JOINT_NAMES


@njit(void(VECTOR, VECTOR, INDICES, INDICES, OUT_VECTOR), cache=True)
def _mux_kernel(joint, wheel, joint_rows, wheel_rows, u):
    """u[joint_rows] = joint, u[wheel_rows] = wheel, each non-finite entry
    zero (ActuationMux's guard). Compiled (numba)."""
    for i in range(joint.shape[0]):
        u[joint_rows[i]] = joint[i] if math.isfinite(joint[i]) else 0.0
    for i in range(wheel.shape[0]):
        u[wheel_rows[i]] = wheel[i] if math.isfinite(wheel[i]) else 0.0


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
        self._joint_rows = np.array([ACTUATOR_NAMES.index(n) for n in LEG_JOINT_NAMES],
                                    dtype=np.int64)
        self._wheel_rows = np.array([ACTUATOR_NAMES.index(n) for n in WHEEL_JOINT_NAMES],
                                    dtype=np.int64)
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
        _mux_kernel(self._joint.Eval(context), self._wheel.Eval(context), self._joint_rows,
                    self._wheel_rows, u)
        output.SetFromVector(u)
