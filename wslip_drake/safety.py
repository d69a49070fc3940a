"""Runtime faults: the estimate checks of the jump and its fault injection.

- :class:`FaultConfig` (``JumpConfig.faults``): what counts as an invalid
  estimate, and the injected planner failures that test the fallbacks
  (off by default).
- :class:`SafetyMonitor`: a stateless check of the sensed W-SLIP and T-WIP
  states and of the observers' disturbance estimates; its ``estimate_fault``
  output is nonzero while any is non-finite or out of range. The
  :class:`~wslip_drake.phase_switcher.PhaseSwitcher` latches it into the safe
  balance mode (``safe_mode``) and records ESTIMATE_INVALID with its time.

The ranges are generous on purpose (a false alarm ends a jump): each is
several times the largest value measured in the paper's jumps (1.0 m at
0.5 m/s, 1.4 m from rest, 0.8 m at 1.5 m/s; every phase) and about what the
robot's actuators could cause at most.

No ``from __future__ import annotations``: pydrake's yaml_load_typed reads the
config dataclass's field types.
"""

import enum
import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from wslip_drake.config_loader import ConfigError, bounded


class EstimateFault(enum.IntFlag):
    """Why :class:`SafetyMonitor` rejects the estimates (bits of ``estimate_fault``)."""

    NONE = 0
    NOT_FINITE = 1  # a NaN or inf in a sensed state or a disturbance estimate
    STATE_OUT_OF_RANGE = 2  # tilt, tilt rate, speed or yaw rate beyond its range
    DISTURBANCE_OUT_OF_RANGE = 4  # an observer's estimate beyond what the actuators cause


@dataclass
class FaultConfig:
    """Runtime fault detection and (for tests) fault injection."""

    # Fault injection: from this time every stance-planner solve reports
    # failure, as a failed QP would [s] (negative = off).
    planner_fail_from: float = bounded(-1.0, -1.0, None)
    # ... until this time [s] (negative = to the end of the run).
    planner_fail_until: float = bounded(-1.0, -1.0, None)
    # Largest plausible |tilt| (T-WIP tilt and W-SLIP theta) [deg]; past it the wheels
    # cannot hold the pendulum (docs/design.md).
    max_tilt_deg: float = bounded(45.0, 1.0, 90.0)
    # Largest plausible |tilt rate| [rad/s]. Measured at most 0.92 rad/s; a
    # fall from upright to 45 deg reaches ~3 rad/s (sqrt(2 g (1 - cos 45) / l)).
    max_tilt_rate: float = bounded(10.0, 0.1, None)
    # Largest plausible |forward speed| (T-WIP and W-SLIP xdot) [m/s]: the
    # wheels' 60 rad/s joint limit times the 0.08 m radius is 4.8 m/s, +25%.
    max_speed: float = bounded(6.0, 0.1, None)
    # Largest plausible |yaw rate| [rad/s]: wheels at +-60 rad/s on the 0.2 m
    # half track turn at r w / b = 24 rad/s. Measured at most 0.1 rad/s.
    max_yaw_rate: float = bounded(24.0, 0.1, None)
    # Largest plausible |D_w| component of the T-WIP observer (eq. dob) [rad/s^2, m/s^2]:
    # about what the full wheel torque could cause or cancel (docs/design.md).
    max_wheel_disturbance: float = bounded(150.0, 1.0, None)
    # Largest plausible |D_c| component of the upper-body observer [rad/s^2]: about what
    # 60 N m on both hips gives the lightest mirror mode (docs/design.md).
    max_upper_body_disturbance: float = bounded(3000.0, 1.0, None)

    @property
    def planner_failure_window(self) -> tuple[float, float] | None:
        """[from, until) of the injected planner failures, or None when off."""
        if self.planner_fail_from < 0.0:
            return None
        until = self.planner_fail_until if self.planner_fail_until >= 0.0 else math.inf
        return self.planner_fail_from, until

    def validate(self, path: str) -> None:
        prefix = f"{path}." if path else ""
        if (self.planner_fail_from >= 0.0 and self.planner_fail_until >= 0.0
                and self.planner_fail_until <= self.planner_fail_from):
            raise ConfigError(
                f"{prefix}planner_fail_until: must be after planner_fail_from "
                f"({self.planner_fail_from:g} s) or negative (to the end); "
                f"got {self.planner_fail_until:g}")


class SafetyMonitor(LeafSystem):
    """Checks the estimates the controllers use; no state.

    .. pydrake_system::

        name: SafetyMonitor
        input_ports:
        - wslip_state
        - twip_state
        - wheel_disturbance (optional)
        - upper_body_disturbance (optional)
        output_ports:
        - estimate_fault

    ``wslip_state`` (8) and ``twip_state`` (4) are the *sensed* states (what
    the switcher, planners and controllers see); the disturbances (4 each)
    are the observers' D_w and D_c (unconnected: not checked).
    ``estimate_fault`` (1) holds the :class:`EstimateFault` bits, 0 when all
    is well; it is a direct feedthrough of the inputs (the observers' outputs
    depend on their state only, so the check closes no algebraic loop).
    """

    def __init__(self, config: FaultConfig | None = None):
        super().__init__()
        c = self._config = config or FaultConfig()
        tilt = math.radians(c.max_tilt_deg)
        # |x| limits of the twip state (tilt, tilt rate, speed, yaw rate) and
        # of the W-SLIP state (x, z, L, theta, xdot, zdot, Ldot, thetadot);
        # inf: finite is all that is asked.
        self._twip_limit = np.array([tilt, c.max_tilt_rate, c.max_speed, c.max_yaw_rate])
        inf = math.inf
        self._wslip_limit = np.array([inf, inf, inf, tilt, c.max_speed, inf, inf,
                                      c.max_tilt_rate])
        # The same limits over (wslip, twip) or (wslip, twip, D_w, D_c) for
        # _calc_fault's fast path, by the number of vectors present (with one
        # disturbance alone: check() only).
        states = np.concatenate([self._wslip_limit, self._twip_limit])
        self._limits = {2: states, 4: np.concatenate([
            states, np.full(4, c.max_wheel_disturbance),
            np.full(4, c.max_upper_body_disturbance)])}
        self._wslip = self.DeclareVectorInputPort("wslip_state", 8)
        self._twip = self.DeclareVectorInputPort("twip_state", 4)
        self._wheel_disturbance = self.DeclareVectorInputPort("wheel_disturbance", 4)
        self._upper_disturbance = self.DeclareVectorInputPort("upper_body_disturbance", 4)
        self._fault = self.DeclareVectorOutputPort(
            "estimate_fault", BasicVector(1), self._calc_fault,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_wslip_state_input_port(self):
        return self._wslip

    def get_twip_state_input_port(self):
        return self._twip

    def get_wheel_disturbance_input_port(self):
        return self._wheel_disturbance

    def get_upper_body_disturbance_input_port(self):
        return self._upper_disturbance

    def get_estimate_fault_output_port(self):
        return self._fault

    def check(self, wslip, twip, wheel_disturbance=None,
              upper_body_disturbance=None) -> EstimateFault:
        """The :class:`EstimateFault` of one set of values (None: not checked)."""
        c = self._config
        fault = EstimateFault.NONE
        for values, limit in ((wslip, self._wslip_limit), (twip, self._twip_limit)):
            v = np.asarray(values, dtype=float)
            if not np.all(np.isfinite(v)):
                fault |= EstimateFault.NOT_FINITE
            elif np.any(np.abs(v) > limit):
                fault |= EstimateFault.STATE_OUT_OF_RANGE
        for values, limit in ((wheel_disturbance, c.max_wheel_disturbance),
                              (upper_body_disturbance, c.max_upper_body_disturbance)):
            if values is None:
                continue
            v = np.asarray(values, dtype=float)
            if not np.all(np.isfinite(v)):
                fault |= EstimateFault.NOT_FINITE
            elif np.max(np.abs(v)) > limit:
                fault |= EstimateFault.DISTURBANCE_OUT_OF_RANGE
        return fault

    def _calc_fault(self, context, output):
        def optional(port):
            return port.Eval(context) if port.HasValue(context) else None

        values = [self._wslip.Eval(context), self._twip.Eval(context),
                  optional(self._wheel_disturbance), optional(self._upper_disturbance)]
        # Fast path (every tick of a good run): every |value| strictly below its
        # limit (check()'s limits) means finite and in range; anything else
        # (a NaN, an inf, a value at or beyond its limit) is judged by check().
        present = [v for v in values if v is not None]
        limits = self._limits.get(len(present))
        if limits is not None and (np.abs(np.concatenate(present)) < limits).all():
            output.SetAtIndex(0, 0.0)
            return
        output.SetAtIndex(0, float(int(self.check(*values))))
