"""Every diagram the project builds, by name, for ``apps/draw_diagrams.py``."""

from wslip_drake.config import JumpConfig
from wslip_drake.diagrams import make_stance_control_diagram
from wslip_drake.scenarios.jump import make_jump_diagram
from wslip_drake.scenarios.teleop import TeleopConfig, make_teleop_diagram
from wslip_drake.scenarios.view_robot import make_view_robot_diagram
from wslip_drake.station import make_nezha_station
from wslip_drake.switching.command_script import ScriptedCommands
from wslip_drake.transport.controller_process import make_controller_diagram
from wslip_drake.transport.sim_process import make_sim_diagram
from wslip_drake.wslip.closed_loop import make_wslip_jump_diagram


def _estimated() -> JumpConfig:
    config = JumpConfig()
    config.estimator.enabled = True
    return config


def diagram_builders() -> dict:
    """Every diagram the project builds, by name (default configurations)."""
    return {
        "station": lambda: make_nezha_station(),
        "view_robot": lambda: make_view_robot_diagram(),
        "stance_control": lambda: make_stance_control_diagram(),
        "wslip_jump": lambda: make_wslip_jump_diagram().diagram,
        "jump": lambda: make_jump_diagram(JumpConfig()).diagram,
        # The same jump on the IMU, the encoders and the state estimator.
        "jump_estimated": lambda: make_jump_diagram(_estimated()).diagram,
        # The estimated jump cut at the devices: the two processes of apps/jump.py --lcm.
        "nezha_sim": lambda: make_sim_diagram(_estimated()),
        "nezha_controller": lambda: make_controller_diagram(_estimated()),
        # A person's controls (MeshcatTeleop) and a script drive the same ports.
        "teleop": lambda: make_teleop_diagram(TeleopConfig(), ScriptedCommands(()),
                                              log=False).diagram,
    }
