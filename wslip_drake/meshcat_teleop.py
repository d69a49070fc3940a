"""A person's controls in the Meshcat page: keyboard, gamepad and on-screen
sliders and buttons, as the ``drive_command`` and ``jump_request`` of a jump
diagram (the same ports a script drives, :mod:`.switching.command_script`).

==================  ==================================================
W / S, Up / Down    speed command +/- ``speed_step`` (the speed slider)
A / D, Left / Right yaw-rate command +/- ``yaw_rate_step`` (left positive)
Space               jump to the apex slider's value
X                   stop: speed and yaw rate to zero
R                   reset to standing at the start (the app does it)
gamepad             left stick: speed (up) and yaw rate (left); A: jump
sliders             speed, yaw rate, apex, speed limit
==================  ==================================================

W/S and A/D are the speed and yaw-rate sliders' own keys; the arrows are
buttons. The gamepad's stick, once moved, drives the sliders; back at the
centre it stops the robot and gives the keys back. A status line (a button
whose label is the text) shows the phase and the last jump's result.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.config_loader import bounded

SPEED, YAW_RATE, APEX, LIMIT = "speed [m/s]", "yaw rate [rad/s]", "apex [m]", "speed limit [m/s]"
#: Buttons: label -> key code (KeyboardEvent.code).
BUTTONS = {"faster (Up)": "ArrowUp", "slower (Down)": "ArrowDown", "left (Left)": "ArrowLeft",
           "right (Right)": "ArrowRight", "jump (Space)": "Space", "stop (X)": "KeyX",
           "reset (R)": "KeyR"}
FASTER, SLOWER, LEFT, RIGHT, JUMP, STOP, RESET = BUTTONS
#: The standard gamepad mapping: button 0 is A, axes 0 and 1 the left stick (x right, y down).
GAMEPAD_A, STICK_X, STICK_Y = 0, 0, 1


@dataclass
class TeleopControlsConfig:
    """The page's controls."""

    # Speed and yaw-rate change per key press [m/s], [rad/s].
    speed_step: float = bounded(0.1, 0.01, 0.5)
    yaw_rate_step: float = bounded(0.1, 0.01, 0.5)
    # Apex slider: start value, range and step [m].
    apex: float = bounded(1.0, 0.5, 1.5)
    apex_step: float = bounded(0.05, 0.01, 0.1)
    # The speed-limit slider's start value [m/s] (its range: up to the drive's limit).
    speed_limit: float = bounded(1.0, 0.1, 1.5)
    # Stick deflection below which the gamepad is at rest.
    stick_deadzone: float = bounded(0.15, 0.0, 0.9)
    # How often the page's controls are read [s].
    period: float = bounded(0.02, 0.001, 0.5)


# Discrete state: the commands, then the button clicks and gamepad flags seen.
_SPEED, _YAW, _JUMPS, _APEX, _STICK, _A_DOWN = range(6)
_CLICKS = slice(6, 6 + len(BUTTONS))


class MeshcatTeleop(LeafSystem):
    """Reads the page's controls (module docstring) at ``period``.

    .. pydrake_system::

        name: MeshcatTeleop
        output_ports:
        - drive_command
        - jump_request

    ``drive_command`` (2): (speed [m/s], yaw rate [rad/s]), within the speed
    limit slider and ``yaw_rate_limit``; ``jump_request`` (2): (jumps asked
    for, apex of the latest [m]). The commands are discrete state, updated
    from Meshcat (an outside input, as Drake's own Meshcat sliders).
    """

    def __init__(self, meshcat, config: TeleopControlsConfig | None = None, *,
                 speed_limit: float = 1.5, yaw_rate_limit: float = 1.0,
                 apex_range: tuple[float, float] = (0.7, 1.2)):
        super().__init__()
        self._meshcat = meshcat
        self._config = c = config or TeleopControlsConfig()
        self._speed_max, self._yaw_max = float(speed_limit), float(yaw_rate_limit)
        self._apex_range = apex_range
        self._status_label: str | None = None
        self.add_controls()
        initial = np.zeros(6 + len(BUTTONS))
        initial[_APEX] = math.nan
        self._state = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(c.period, 0.0, self._update)
        self._drive = self.DeclareVectorOutputPort(
            "drive_command", BasicVector(2), self._calc_drive,
            prerequisites_of_calc={self.xd_ticket()})
        self._jump = self.DeclareVectorOutputPort(
            "jump_request", BasicVector(2), self._calc_jump,
            prerequisites_of_calc={self.xd_ticket()})

    @property
    def meshcat(self):
        return self._meshcat

    def get_drive_command_output_port(self):
        return self._drive

    def get_jump_request_output_port(self):
        return self._jump

    def add_controls(self) -> None:
        """(Re)create the sliders and buttons: commands zero, click counts zero."""
        m, c = self._meshcat, self._config
        for name in (SPEED, YAW_RATE, APEX, LIMIT):
            m.DeleteSlider(name, strict=False)
        m.AddSlider(SPEED, -self._speed_max, self._speed_max, c.speed_step, 0.0,
                    decrement_keycode="KeyS", increment_keycode="KeyW")
        m.AddSlider(YAW_RATE, -self._yaw_max, self._yaw_max, c.yaw_rate_step, 0.0,
                    decrement_keycode="KeyD", increment_keycode="KeyA")
        m.AddSlider(APEX, *self._apex_range, c.apex_step, c.apex)
        m.AddSlider(LIMIT, c.speed_step, self._speed_max, c.speed_step,
                    min(c.speed_limit, self._speed_max))
        for name, key in BUTTONS.items():
            m.AddButton(name, key)  # an existing button's clicks restart at zero

    def reset_clicks(self) -> int:
        """Clicks of the reset button since the controls were (re)created."""
        return self._meshcat.GetButtonClicks(RESET)

    def show_status(self, text: str) -> None:
        """Show ``text`` on the page (the label of an inert button)."""
        if text == self._status_label:
            return
        if self._status_label is not None:
            self._meshcat.DeleteButton(self._status_label, strict=False)
        self._meshcat.AddButton(text)
        self._status_label = text

    def _update(self, context, discrete_state):
        m, c = self._meshcat, self._config
        s = context.get_discrete_state(self._state).get_value().copy()
        clicks = np.array([m.GetButtonClicks(name) for name in BUTTONS], dtype=float)
        new = clicks - s[_CLICKS]
        s[_CLICKS] = clicks
        new_clicks = dict(zip(BUTTONS, new, strict=True))
        limit = m.GetSliderValue(LIMIT)
        speed, yaw = m.GetSliderValue(SPEED), m.GetSliderValue(YAW_RATE)
        speed += c.speed_step * (new_clicks[FASTER] - new_clicks[SLOWER])
        yaw += c.yaw_rate_step * (new_clicks[LEFT] - new_clicks[RIGHT])
        if new_clicks[STOP]:
            speed = yaw = 0.0
        jumps = new_clicks[JUMP]
        pad = m.GetGamepad()
        if pad.index is not None and len(pad.axes) > STICK_Y:
            x, y = float(pad.axes[STICK_X]), float(pad.axes[STICK_Y])
            if max(abs(x), abs(y)) > c.stick_deadzone:
                speed = _quantise(-y * limit, c.speed_step)
                yaw = _quantise(-x * self._yaw_max, c.yaw_rate_step)
                s[_STICK] = 1.0
            elif s[_STICK]:
                speed = yaw = 0.0  # the stick is back at the centre
                s[_STICK] = 0.0
            a_down = len(pad.button_values) > GAMEPAD_A and pad.button_values[GAMEPAD_A] > 0.5
            jumps += float(a_down and not s[_A_DOWN])
            s[_A_DOWN] = float(a_down)
        speed = min(max(_quantise(speed, c.speed_step), -limit), limit)
        yaw = min(max(_quantise(yaw, c.yaw_rate_step), -self._yaw_max), self._yaw_max)
        # Written back only when changed here (arrows, stop, stick, limit): the
        # page's own key presses move its sliders, and an unneeded write of the
        # old value (say 0.3 for 0.30000000000000004) would undo one in flight.
        for name, value in ((SPEED, speed), (YAW_RATE, yaw)):
            if abs(value - m.GetSliderValue(name)) > 1e-9:
                m.SetSliderValue(name, value)
        s[_SPEED], s[_YAW] = speed, yaw
        if jumps:
            s[_JUMPS] += jumps
            s[_APEX] = m.GetSliderValue(APEX)
        if np.array_equal(s, context.get_discrete_state(self._state).get_value(), equal_nan=True):
            return EventStatus.DidNothing()
        discrete_state.get_mutable_vector(self._state).SetFromVector(s)
        return EventStatus.Succeeded()

    def _calc_drive(self, context, output):
        s = context.get_discrete_state(self._state).get_value()
        output.SetFromVector(s[[_SPEED, _YAW]])

    def _calc_jump(self, context, output):
        s = context.get_discrete_state(self._state).get_value()
        output.SetFromVector(s[[_JUMPS, _APEX]])


def _quantise(value: float, step: float) -> float:
    """``value`` rounded to a whole number of ``step`` s (the sliders' grid)."""
    return round(round(value / step) * step, 6)
