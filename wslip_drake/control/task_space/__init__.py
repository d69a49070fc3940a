"""The task-space controller for the hips and knees (paper Sec. V, eq.
stancetrackwb): :mod:`.controller` (the LeafSystem and its config),
:mod:`.joint_model` (the task vector and eq. wbcmodel), :mod:`.box_qp` (the
4-variable QP), :mod:`.flight_tilt` (the flight tilt by the wheels),
:mod:`.tick` (one tick, compiled)."""

from wslip_drake.control.task_space.box_qp import QP_NO_SOLUTION, QP_NOT_FINITE, QP_OK
from wslip_drake.control.task_space.config import INERTIA_MODELS, TaskSpaceConfig
from wslip_drake.control.task_space.controller import TaskSpaceController, TaskSpaceQp
from wslip_drake.control.task_space.flight_tilt import FlightTiltModel, flight_tilt_model
from wslip_drake.control.task_space.joint_model import (
    MODE_NAMES,
    TASK_NAMES,
    JointModel,
    TaskKinematics,
)

__all__ = ["INERTIA_MODELS", "MODE_NAMES", "QP_NOT_FINITE", "QP_NO_SOLUTION", "QP_OK",
           "TASK_NAMES", "FlightTiltModel", "JointModel", "TaskKinematics", "TaskSpaceConfig",
           "TaskSpaceController", "TaskSpaceQp", "flight_tilt_model"]
