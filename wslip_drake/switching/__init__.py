"""Phase switching (paper Fig. control framework): the phase switcher, and what
each phase selects, the stance planner's target and the controllers' reference;
scripted jump requests."""

from wslip_drake.switching.jump_requests import JumpRequest, JumpRequestSchedule
from wslip_drake.switching.phase_switcher import (
    FAULT_ORDER,
    Fault,
    Phase,
    PhaseSwitcher,
    PhaseSwitcherConfig,
)
from wslip_drake.switching.reference_selector import (
    ReferenceSelector,
    reference_from_flight_plan,
    reference_from_stance_plan,
)
from wslip_drake.switching.target_selector import IDLE_TARGET, StanceTargetSelector

__all__ = ["FAULT_ORDER", "IDLE_TARGET", "Fault", "JumpRequest", "JumpRequestSchedule", "Phase",
           "PhaseSwitcher", "PhaseSwitcherConfig", "ReferenceSelector", "StanceTargetSelector",
           "reference_from_flight_plan", "reference_from_stance_plan"]
