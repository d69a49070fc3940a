"""The terrain sweep's cases and its one run (``apps/terrain_sweep.py``).

A case is a step up, a step down or a gap of a size at a speed; its run
plans the jump (:func:`~.terrain_jump.place_obstacle`, the lowest apex that
clears) and, if that succeeds, simulates it. A case the planner refuses
records the limit it named; a simulated one its success and, failing, the
first reason.
"""

import copy
import itertools
import math

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import ConfigError
from wslip_drake.scenarios.jump import make_jump_diagram, plan_jump, simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.scenarios.terrain_jump import place_obstacle
from wslip_drake.station import ACTUATOR_NAMES

#: The sweep's grid: heights up, heights down, gap widths [m] and speeds [m/s].
STEPS_UP = (0.1, 0.2, 0.3, 0.4)
STEPS_DOWN = (0.1, 0.2, 0.3, 0.4, 0.5)
GAPS = (0.2, 0.3, 0.4, 0.5, 0.6)
SPEEDS = (0.3, 0.6, 0.9, 1.2)

#: The CSV's columns.
FIELDS = ["run_id", "kind", "size_m", "speed_m_s", "planned", "apex_m", "success",
          "edge_clearance_m", "achieved_com_apex_m", "limit"]


#: The obstacles and their sizes.
KINDS = {"step_up": STEPS_UP, "step_down": STEPS_DOWN, "gap": GAPS}


def terrain_cases(speeds=SPEEDS, kinds=tuple(KINDS), config: JumpConfig | None = None
                  ) -> list[dict]:
    """Every (obstacle, size, speed) of the grid, as sweep cases on ``config``
    (default JumpConfig(); its speed and terrain are each case's)."""
    cases = []
    for kind in kinds:
        for size, speed in itertools.product(KINDS[kind], speeds):
            cases.append(dict(run_id=f"{kind}_{size:.2f}_{speed:.1f}", kind=kind,
                              size_m=size, speed_m_s=speed, config=config))
    return cases


def run_terrain_case(case: dict) -> dict:
    """Plan and (if planned) simulate one case; the row of :data:`FIELDS`."""
    config = copy.deepcopy(case.get("config") or JumpConfig())
    config.speed = case["speed_m_s"]
    kind, size = case["kind"], case["size_m"]
    try:
        obstacle = place_obstacle(
            config, step_height=None if kind == "gap" else (size if kind == "step_up" else -size),
            gap_width=size if kind == "gap" else None)
    except ConfigError as e:
        return dict(planned=False, apex_m=math.nan, success=False, edge_clearance_m=math.nan,
                    achieved_com_apex_m=math.nan, limit="plan: " + str(e).split(": ", 1)[1])
    jump = make_jump_diagram(config, log=True,
                             plan=plan_jump(config, requests=obstacle.requests))
    summary = summarize_jump(simulate_jump(config, jump=jump), config, ACTUATOR_NAMES)
    reasons = summary["failure_reasons"]
    return dict(planned=True, apex_m=config.apex, success=summary["success"],
                edge_clearance_m=summary["edge_clearance_m"],
                achieved_com_apex_m=summary["achieved_com_apex_m"],
                limit="" if summary["success"] else "simulation: " + reasons[0])
