"""wslip_drake: W-SLIP jumping for a wheeled-bipedal robot, on Drake.

The public entry points::

    from wslip_drake import JumpConfig, make_jump_diagram, simulate_jump

They are imported on first use, so ``import wslip_drake`` alone stays light
(the compiled kernels load with the scenario modules).
"""

__version__ = "0.1.0"
__all__ = ["JumpConfig", "make_jump_diagram", "simulate_jump"]

_ENTRY_POINTS = {
    "JumpConfig": "wslip_drake.config",
    "make_jump_diagram": "wslip_drake.scenarios.jump",
    "simulate_jump": "wslip_drake.scenarios.jump",
}


def __getattr__(name: str):
    if name in _ENTRY_POINTS:
        import importlib

        return getattr(importlib.import_module(_ENTRY_POINTS[name]), name)
    raise AttributeError(f"module 'wslip_drake' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *__all__])
