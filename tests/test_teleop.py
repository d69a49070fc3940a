"""Driving and jumping on command, one system at a time: the drive reference,
the jump gate, the command script and its source, the terrain rule, the
planned arc, the page's controls (Meshcat sliders)."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import ConfigError
from wslip_drake.control.references import constant_reference
from wslip_drake.scenarios.teleop import (
    TeleopConfig,
    edge_check_for,
    planned_com_arc,
)
from wslip_drake.scenarios.terrain_jump import place_obstacle, predict_jump
from wslip_drake.switching import Phase
from wslip_drake.switching.command_script import (
    CommandLimits,
    ScriptedCommands,
    TeleopCommand,
    parse_command_script,
)
from wslip_drake.switching.drive_command import (
    DriveCommandConfig,
    DriveCommandReference,
    ramp,
)
from wslip_drake.switching.jump_gate import JumpGate, JumpGateConfig, Refusal

L_STAND = 0.72


# --- the drive reference ----------------------------------------------------------------------

def _drive_system(speed, yaw_rate, phase=Phase.BALANCE, config=None):
    builder = DiagramBuilder()
    drive = builder.AddNamedSystem("drive", DriveCommandReference(L_STAND, config))
    source = builder.AddSystem(ConstantVectorSource([speed, yaw_rate]))
    builder.Connect(source.get_output_port(), drive.get_drive_command_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = drive.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    drive.get_phase_input_port().FixValue(context, AbstractValue.Make(phase))
    return simulator, drive, context


def test_a_command_ramps_to_its_value_and_is_held():
    c = DriveCommandConfig()
    simulator, drive, context = _drive_system(0.8, -0.4)
    simulator.AdvanceTo(0.5)
    ref = drive.get_reference_output_port().Eval(context)
    speed, yaw, changed, settled = drive.get_drive_state_output_port().Eval(context)
    assert (speed, yaw, changed) == (0.8, -0.4, 0.0)
    # |0.8| / 1 m/s^2 = 0.8 s of ramp (within [min_ramp, max_ramp]).
    assert settled == pytest.approx(0.8 / c.acceleration)
    s0, s_end = ref.sample(0.0), ref.sample(settled + 1.0)
    assert s0.forward_speed == 0.0 and s0.yaw_rate == 0.0
    assert s_end.forward_speed == pytest.approx(0.8) and s_end.yaw_rate == pytest.approx(-0.4)
    assert s_end.leg_length == pytest.approx(L_STAND)
    # The cubic's peak acceleration: 1.5 x the mean, 1.5 * 0.8 / 0.8 s.
    accel = [ref.sample(t).forward_accel for t in np.linspace(0.0, settled, 81)]
    assert max(accel) == pytest.approx(1.5 * 0.8 / settled, rel=1e-3)


def test_commands_are_clipped_to_the_limits():
    simulator, drive, context = _drive_system(9.0, math.nan)
    simulator.AdvanceTo(0.05)
    speed, yaw, _, settled = drive.get_drive_state_output_port().Eval(context)
    assert speed == DriveCommandConfig().speed_limit and yaw == 0.0
    assert settled == pytest.approx(DriveCommandConfig().max_ramp)  # 1.5 s capped at 1 s


def test_no_change_outside_balance():
    simulator, drive, context = _drive_system(0.5, 0.0, phase=Phase.FLIGHT)
    simulator.AdvanceTo(0.3)
    assert drive.get_reference_output_port().Eval(context).version == 2  # the initial one
    assert drive.get_drive_state_output_port().Eval(context)[0] == 0.0


def test_a_ramp_starts_at_the_previous_reference_value_and_rate():
    """Continuity (value and rate, against the previous reference's own
    derivative) when a command changes in the middle of a ramp."""
    c = DriveCommandConfig()
    first = ramp(constant_reference(leg_length=L_STAND), 0.0, 1.0, 0.5, c, version=3)
    t0 = 0.4
    second = ramp(first, t0, -0.2, -0.3, c, version=4)
    for channel in ("forward_speed", "yaw_rate"):
        a, b = getattr(first, channel), getattr(second, channel)
        assert b.value(t0)[0, 0] == pytest.approx(a.value(t0)[0, 0])
        assert b.EvalDerivative(t0, 1)[0, 0] == pytest.approx(a.EvalDerivative(t0, 1)[0, 0])
    assert second.sample(second.t_end).forward_speed == pytest.approx(-0.2)
    assert second.sample(second.t_end).forward_accel == pytest.approx(0.0, abs=1e-12)


# --- the jump gate -----------------------------------------------------------------------------

def _gate(edge_check=None, **fields):
    gate = JumpGate(JumpGateConfig(**fields), edge_check=edge_check)
    context = gate.CreateDefaultContext()
    inputs = dict(jump_request=[1.0, 1.0], drive_command=[0.5, 0.2],
                  drive_state=[0.5, 0.2, 0.0, 1.0], twip_state=[0.0, 0.0, 0.5, 0.2],
                  wslip_state=np.zeros(8), heading=[0.0], fallback=[math.nan, math.nan],
                  safe_mode=[0.0], protective_stop=[0.0])
    for name, value in inputs.items():
        gate.GetInputPort(name).FixValue(context, value)
    gate.get_phase_input_port().FixValue(context, AbstractValue.Make(Phase.BALANCE))
    context.SetTime(2.0)
    return gate, context


def _tick(gate, context, duration=None):
    """The gate's periodic updates over ``duration`` (default: one tick)."""
    simulator = Simulator(gate, context)
    simulator.AdvanceTo(context.get_time() + (duration or gate.config.period))
    return gate.get_jump_request_output_port().Eval(context), \
        gate.get_refused_output_port().Eval(context)


def test_a_jump_that_can_be_done_goes_through():
    gate, context = _gate()
    request, refused = _tick(gate, context)
    assert list(request) == [1.0, 1.0] and refused[0] == 0


@pytest.mark.parametrize("change, code, words", [
    (dict(protective_stop=[1.0]), Refusal.NO_MORE_JUMPS, "no more jumps"),
    (dict(fallback=[1.0, 1.0]), Refusal.NO_MORE_JUMPS, "no more jumps"),
    (dict(phase=Phase.LANDING_STANCE), Refusal.NOT_BALANCING, "in landing_stance"),
    (dict(jump_request=[1.0, 1.4]), Refusal.APEX, "apex 1.4 m outside [0.7, 1.2]"),
    (dict(drive_state=[1.2, 0.2, 0.0, 1.0], drive_command=[1.2, 0.2]), Refusal.TOO_FAST,
     "too fast: +1.20 m/s"),
    (dict(drive_state=[0.5, 0.7, 0.0, 1.0], drive_command=[0.5, 0.7]), Refusal.TOO_FAST,
     "turning too fast"),
    (dict(drive_command=[0.6, 0.2]), Refusal.SETTLING, "settles"),
    (dict(drive_state=[0.5, 0.2, 1.0, 2.8]), Refusal.SETTLING, "settles"),
    (dict(twip_state=[0.0, 0.0, 0.3, 0.2]), Refusal.OFF_BALANCE, "speed +0.30"),
    (dict(twip_state=[math.radians(10.0), 0.0, 0.5, 0.2]), Refusal.OFF_BALANCE, "tilt +10.0"),
])
def test_refusals(change, code, words):
    gate, context = _gate()
    for name, value in change.items():
        if name == "phase":
            gate.get_phase_input_port().FixValue(context, AbstractValue.Make(value))
        else:
            gate.GetInputPort(name).FixValue(context, value)
    request, refused = _tick(gate, context)
    if code in (Refusal.SETTLING, Refusal.OFF_BALANCE):
        # "Not yet": waited out for max_wait, then refused.
        assert request[0] == 0 and refused[0] == 0
        request, refused = _tick(gate, context, gate.config.max_wait)
        assert "(after waiting 1.0 s)" in gate.refusals(context)[0].reason
    assert request[0] == 0 and list(refused) == [1.0, float(code)]
    (record,) = gate.refusals(context)
    assert record.code == code and words in record.reason
    assert record.time == pytest.approx(2.0, abs=gate.config.period)


def test_a_waiting_jump_goes_once_the_robot_has_caught_up():
    gate, context = _gate()
    gate.get_twip_state_input_port().FixValue(context, [0.0, 0.0, 0.2, 0.2])  # lagging
    request, refused = _tick(gate, context, 0.3)
    assert request[0] == 0 and refused[0] == 0
    gate.get_jump_request_input_port().FixValue(context, [2.0, 1.0])  # asked again: refused
    gate.get_twip_state_input_port().FixValue(context, [0.0, 0.0, 0.45, 0.2])  # caught up
    request, refused = _tick(gate, context)
    assert list(request) == [1.0, 1.0] and refused[0] == 1
    assert "already waiting" in gate.refusals(context)[0].reason


def test_the_edge_check_is_asked_and_its_reason_kept():
    asked = []

    def check(x, heading, speed, apex):
        asked.append((x, heading, speed, apex))
        return "too close to an edge at x = 3.00 m"

    gate, context = _gate(edge_check=check)
    wslip = np.zeros(8)
    wslip[0] = 2.5
    gate.get_wslip_state_input_port().FixValue(context, wslip)
    request, refused = _tick(gate, context)
    assert asked == [(2.5, 0.0, 0.5, 1.0)] and refused[1] == Refusal.EDGE
    assert gate.refusals(context)[0].reason.startswith("too close to an edge")


def test_one_request_is_judged_once():
    gate, context = _gate()
    _tick(gate, context)
    request, refused = _tick(gate, context)
    assert request[0] == 1.0 and refused[0] == 0  # the count did not rise again


# --- the command script ------------------------------------------------------------------------

LIMITS = CommandLimits()


def test_a_script_parses_and_plays_by_time():
    commands = parse_command_script([
        {"at": 0.5, "speed": 0.5}, {"at": 1.0, "yaw_rate": 0.3}, {"at": 2.0, "jump": 1.0},
        {"at": 3.0, "speed": -0.2}, {"at": 4.0, "jump": 0.8}], LIMITS)
    assert commands[2] == TeleopCommand(at=2.0, jump=1.0)
    source = ScriptedCommands(commands)
    context = source.CreateDefaultContext()
    expected = {0.0: ([0, 0], [0, math.nan]), 0.7: ([0.5, 0], [0, math.nan]),
                2.0: ([0.5, 0.3], [1, 1.0]), 3.5: ([-0.2, 0.3], [1, 1.0]),
                9.0: ([-0.2, 0.3], [2, 0.8])}
    for t, (drive, jump) in expected.items():
        context.SetTime(t)
        np.testing.assert_allclose(source.get_drive_command_output_port().Eval(context), drive)
        np.testing.assert_allclose(source.get_jump_request_output_port().Eval(context), jump)


@pytest.mark.parametrize("data, message", [
    ({"at": 1}, "script: expected a non-empty list"),
    ([], "script: expected a non-empty list"),
    ([{"at": 1, "speed": 0.5}, "jump"], "script: entry 2: expected a mapping"),
    ([{"speed": 0.5}], "script: entry 1: at: missing"),
    ([{"at": 1, "sped": 0.5}], "script: entry 1: sped: unknown field"),
    ([{"at": 1, "speed": 2.0}], "script: entry 1: speed: 2 is outside [-1.5, 1.5]"),
    ([{"at": 1, "yaw_rate": "fast"}], "script: entry 1: yaw_rate: expected a number"),
    ([{"at": 1, "jump": 1.5}], "script: entry 1: jump: 1.5 is outside [0.7, 1.2]"),
    ([{"at": 1, "jump": 1.0, "speed": 0.2}], "script: entry 1: speed: a jump entry takes only"),
    ([{"at": 2, "speed": 0.5}, {"at": 1, "jump": 1.0}], "script: entry 2: at: 1 s is before"),
    ([{"at": -1, "speed": 0.5}], "script: entry 1: at: -1 is outside"),
    ([{"at": 1}], "script: entry 1: speed: give speed, yaw_rate or jump"),
    ([{"at": float("nan"), "speed": 0.5}], "script: entry 1: at: expected a number"),
])
def test_malformed_scripts_name_the_entry_and_field(data, message):
    with pytest.raises(ConfigError) as error:
        parse_command_script(data, LIMITS)
    assert message in str(error.value) and "\n" not in str(error.value)


# --- the terrain rule and the planned arc ------------------------------------------------------

@pytest.fixture(scope="module")
def step_jump():
    """A 0.3 m step planned by the terrain planner at 1.0 m/s (the reference
    start point and apex) and the gate's rule for the same terrain."""
    config = JumpConfig(speed=1.0)
    plan = place_obstacle(config, step_height=0.3, edge_at=3.0)
    return config, plan, edge_check_for(config)


def test_the_planners_own_start_point_is_clear(step_jump):
    config, plan, check = step_jump
    start_x = plan.requests[0].at_x
    assert check(start_x, 0.0, 1.0, config.apex) is None


@pytest.mark.parametrize("where, heading_deg, speed, words", [
    (0.25, 0.0, 1.0, "clears it only if"),    # too late: the take-off would be at the edge
    (-0.6, 0.0, 1.0, "clears it only if"),    # too early: it would land short of it
    (0.0, 30.0, 1.0, "square to it"),         # not square to the edge
    (None, 0.0, -0.5, "square to it"),        # backwards off the step, over its edge
])
def test_jumps_near_an_edge_are_refused(step_jump, where, heading_deg, speed, words):
    config, plan, check = step_jump
    x = plan.requests[0].at_x + where if where is not None else 3.3
    why = check(x, math.radians(heading_deg), speed, config.apex)
    assert why is not None and why.startswith("too close to an edge at x = 3.00 m")
    assert words in why


def test_far_from_edges_and_on_flat_ground_nothing_is_checked(step_jump):
    config, _, check = step_jump
    assert check(-5.0, 0.0, 1.0, 1.0) is None
    assert edge_check_for(JumpConfig()) is None


def test_the_planned_arc_turns_with_the_yaw_rate():
    config = JumpConfig(speed=0.6)
    jump = predict_jump(config, 1.0, 0.0)
    horizon = config.switcher.takeoff_horizon
    straight = planned_com_arc(jump, horizon, 0.0, (1.0, 2.0), 0.0)
    # Straight ahead: the predicted arc, moved by the take-off stance's travel.
    np.testing.assert_allclose(straight[:, 0], 1.0 + jump.stance_travel + jump.com_arc[:, 0])
    np.testing.assert_allclose(straight[:, 1], 2.0)
    np.testing.assert_allclose(straight[:, 2], jump.com_arc[:, 1])
    turning = planned_com_arc(jump, horizon, 0.5, (0.0, 0.0), 0.3)
    # The path keeps its length and its direction turns at 0.5 rad/s (finite differences).
    step = np.diff(turning[:, :2], axis=0)
    np.testing.assert_allclose(np.sum(np.hypot(*step.T)), np.sum(np.diff(straight[:, 0])),
                               rtol=1e-9)
    direction = np.arctan2(step[-1, 1], step[-1, 0])
    assert direction == pytest.approx(0.3 + 0.5 * (horizon + jump.flight_time), abs=0.02)


def test_teleop_config_limits_the_script():
    limits = TeleopConfig().command_limits()
    assert limits.speed == 1.5 and limits.apex == (0.7, 1.2)


# --- the page's controls -----------------------------------------------------------------------

def _page(meshcat):
    """A websocket on ``meshcat`` as the page opens it; sends what a browser sends."""
    import msgpack
    import websocket

    ws = websocket.create_connection(meshcat.ws_url(), timeout=10)
    return ws, lambda message: ws.send(msgpack.packb(message), opcode=websocket.ABNF.OPCODE_BINARY)


def _read(teleop, context, dt=0.05):
    simulator = Simulator(teleop, context)
    simulator.AdvanceTo(context.get_time() + dt)
    return (teleop.get_drive_command_output_port().Eval(context),
            teleop.get_jump_request_output_port().Eval(context))


def _wait(condition, timeout=5.0):
    import time
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "Meshcat did not receive the message"
        time.sleep(0.01)


@pytest.fixture
def teleop():
    from wslip_drake.meshcat_teleop import MeshcatTeleop
    from wslip_drake.visualization import start_meshcat

    meshcat = start_meshcat()
    system = MeshcatTeleop(meshcat, speed_limit=1.5, yaw_rate_limit=1.0)
    return meshcat, system, system.CreateDefaultContext()


def test_sliders_buttons_and_the_gamepad_drive_the_commands(teleop):
    from wslip_drake.meshcat_teleop import APEX, FASTER, JUMP, LEFT, SPEED, STOP, YAW_RATE

    meshcat, system, context = teleop
    ws, send = _page(meshcat)
    try:
        # The speed slider (as its W key moves it) and the arrow buttons.
        send({"type": "slider", "name": SPEED, "value": 0.3})
        _wait(lambda: meshcat.GetSliderValue(SPEED) == pytest.approx(0.3))
        for name in (FASTER, FASTER, LEFT):
            send({"type": "button", "name": name})
        _wait(lambda: meshcat.GetButtonClicks(LEFT) == 1)
        drive, jump = _read(system, context)
        np.testing.assert_allclose(drive, [0.5, 0.1])
        assert meshcat.GetSliderValue(SPEED) == pytest.approx(0.5)  # shown on the page
        # Space (the jump button) with the apex slider at 0.9.
        meshcat.SetSliderValue(APEX, 0.9)
        send({"type": "button", "name": JUMP})
        _wait(lambda: meshcat.GetButtonClicks(JUMP) == 1)
        drive, jump = _read(system, context)
        np.testing.assert_allclose(jump, [1.0, 0.9])
        # The gamepad: the left stick half up and a quarter left, then A.
        pad = dict(index=0, button_values=[0.0] * 17, axes=[-0.25, -0.5, 0.0, 0.0])
        send({"type": "gamepad", "name": "", "gamepad": pad})
        _wait(lambda: meshcat.GetGamepad().index == 0)
        drive, jump = _read(system, context)
        # Speed: 0.5 of the 1.0 m/s speed-limit slider; yaw rate: 0.25 of 1 rad/s, on the grid.
        np.testing.assert_allclose(drive, [0.5, 0.2])
        pad["button_values"][0] = 1.0
        send({"type": "gamepad", "name": "", "gamepad": pad})
        _wait(lambda: meshcat.GetGamepad().button_values[0] == 1.0)
        drive, jump = _read(system, context)
        assert jump[0] == 2.0
        drive, jump = _read(system, context)  # held down: still one jump
        assert jump[0] == 2.0
        # Stick back at the centre: stop.
        pad.update(axes=[0.0, 0.0, 0.0, 0.0], button_values=[0.0] * 17)
        send({"type": "gamepad", "name": "", "gamepad": pad})
        _wait(lambda: meshcat.GetGamepad().axes[1] == 0.0)
        drive, _ = _read(system, context)
        np.testing.assert_allclose(drive, [0.0, 0.0])
        # X: stop, from a slider speed.
        send({"type": "slider", "name": YAW_RATE, "value": -0.4})
        _wait(lambda: meshcat.GetSliderValue(YAW_RATE) == pytest.approx(-0.4))
        np.testing.assert_allclose(_read(system, context)[0], [0.0, -0.4])
        send({"type": "button", "name": STOP})
        _wait(lambda: meshcat.GetButtonClicks(STOP) == 1)
        np.testing.assert_allclose(_read(system, context)[0], [0.0, 0.0])
    finally:
        ws.close()


def test_the_speed_limit_slider_bounds_the_speed(teleop):
    from wslip_drake.meshcat_teleop import LIMIT, SPEED

    meshcat, system, context = teleop
    meshcat.SetSliderValue(LIMIT, 0.4)
    meshcat.SetSliderValue(SPEED, 1.2)
    drive, _ = _read(system, context)
    assert drive[0] == pytest.approx(0.4) and meshcat.GetSliderValue(SPEED) == pytest.approx(0.4)


def test_the_status_line_is_shown_on_the_page(teleop):
    meshcat, system, _ = teleop
    system.show_status("balance | no jump yet | late ticks 0")
    system.show_status("flight | jump 1: flight | late ticks 0")
    names = meshcat.GetButtonNames()
    assert "flight | jump 1: flight | late ticks 0" in names
    assert "balance | no jump yet | late ticks 0" not in names


@pytest.fixture(scope="module")
def teleop_app():
    import importlib.util

    from conftest import REPO
    spec = importlib.util.spec_from_file_location("teleop_app", REPO / "apps" / "teleop.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("argv, message", [
    (["--script", "nothere.yaml"], "nothere.yaml: cannot read"),
    (["--steps", "3", "--rise", "0"], "--rise: stairs need a nonzero rise"),
    (["--steps", "20"], "--steps: 20 is outside the allowed range [1, 10]"),
    (["--config-text", "gate: {apex_min: 1.3}"], "gate.apex_min: must be below apex_max"),
    (["--config-text", "drive: {min_ramp: 2}"], "drive.min_ramp: must be at most max_ramp"),
    (["--gap-width", "0"], "--gap-width: 0 is outside"),
])
def test_teleop_bad_input_is_one_line(teleop_app, tmp_path, argv, message):
    """In-process (the table in docs/cli-errors.md runs the app itself)."""
    from wslip_drake.cli import UsageError

    out = tmp_path / "never"
    with pytest.raises((UsageError, ConfigError)) as error:
        teleop_app.main([*argv, "--out", str(out)])
    assert message in str(error.value) and "\n" not in str(error.value)
    assert not out.exists()
