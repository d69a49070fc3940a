"""The whole-body/W-SLIP apex correction's fit (``JumpConfig.apex_fit_*``):
the robot's CoM apex a_r = offset + slope * a_t for a template (W-SLIP) apex
target a_t, fitted by least squares on jumps that are not the paper's cases.
The app: ``apps/fit_apex_correction.py``."""

import dataclasses

import numpy as np

from wslip_drake.scenarios.jump import simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.station import ACTUATOR_NAMES

#: (template apex [m], speed [m/s]): the jumps the default fit was made on
#: (JumpConfig.apex_fit_offset's comment), none a paper case.
FIT_JUMPS = ((0.85, 1.5), (0.9, 0.0), (0.9, 0.5), (1.0, 0.0), (1.0, 0.5), (1.0, 1.0),
             (1.08, 0.5))


def run_template_jump(job):
    """The robot's CoM apex for a template apex target (correction off)."""
    template_apex, speed, base = job
    config = dataclasses.replace(base, apex=template_apex, speed=speed,
                                 apex_fit_offset=0.0, apex_fit_slope=1.0)
    summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    return float(summary["achieved_com_apex_m"]), bool(summary["success"])


def fit_line(template, robot) -> tuple[float, float]:
    """Least-squares (offset, slope) of robot = offset + slope * template."""
    A = np.column_stack([np.ones(len(template)), template])
    (offset, slope), *_ = np.linalg.lstsq(A, np.asarray(robot), rcond=None)
    return float(offset), float(slope)
