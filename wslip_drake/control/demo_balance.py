"""A simple stabilising controller for the ``view_robot`` rolling demo.

Not one of the paper's controllers (those are the TV-LQR, the disturbance
observers and the task-space QP, in their own modules). It holds the hips and
knees at their standing angles with a joint PD and balances on the wheels with
an LQR on a planar wheeled inverted pendulum with a rigid leg of the current
W-SLIP length: configuration (x, theta), the W-SLIP masses, linearised at
theta = 0 (rows 1 and 3 of eq. (eom_wslip) with L fixed). A yaw-rate term
splits the wheel torque between the wheels to turn.
"""


from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import BasicVector, LeafSystem

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.wslip.model import WslipParams


@dataclass
class DemoBalanceConfig:
    """Gains of the demo controller."""

    # LQR state weights on (theta, thetadot, xdot - v_ref).
    q_diag: list[float] = field(default_factory=lambda: [100.0, 1.0, 10.0])
    # LQR weight on the total wheel torque.
    r_weight: float = bounded(1.0, 0.0, None, lo_open=True)
    # Yaw-rate gain [N m / (rad/s)] on the differential wheel torque.
    yaw_rate_gain: float = bounded(1.0, 0.0, None)
    # Hip/knee PD proportional gain [N m / rad]; stiff enough that the
    # wheels' reaction torque does not fold the legs while turning.
    joint_kp: float = bounded(600.0, 0.0, None)
    # Hip/knee PD derivative gain [N m s / rad].
    joint_kd: float = bounded(10.0, 0.0, None)

    def validate(self, path: str) -> None:
        name = f"{path}.q_diag" if path else "q_diag"
        if len(self.q_diag) != 3 or min(self.q_diag) < 0:
            raise ConfigError(f"{name}: expected 3 non-negative weights, got {self.q_diag}")


def planar_pendulum_lqr(p: WslipParams, leg_length: float, q_diag, r_weight) -> np.ndarray:
    """LQR gain on (theta, thetadot, xdot) for the rigid-leg W-SLIP at theta = 0.

    Linearised rows 1 and 3 of eq. (eom_wslip) with L fixed:
    [[M, m_b L], [m_b L, m_b L^2]] [xdd, thdd] = [0, m_b g L theta] + [1/r, -1] tau.
    """
    L, m_b, M, r = leg_length, p.m_b, p.M, p.wheel_radius
    H = np.array([[M, m_b * L], [m_b * L, m_b * L * L]])
    Hinv = np.linalg.inv(H)
    g_col = Hinv @ np.array([0.0, m_b * p.g * L])  # d(qdd)/d(theta)
    b_col = Hinv @ np.array([1.0 / r, -1.0])  # d(qdd)/d(tau)
    # state (theta, thetadot, xdot)
    A = np.array([[0.0, 1.0, 0.0], [g_col[1], 0.0, 0.0], [g_col[0], 0.0, 0.0]])
    B = np.array([[0.0], [b_col[1]], [b_col[0]]])
    K, _ = LinearQuadraticRegulator(A, B, np.diag(q_diag), np.array([[r_weight]]))
    return K


class DemoBalanceController(LeafSystem):
    """Joint PD on hips/knees plus wheel LQR balance, for the demo only.

    .. pydrake_system::

        name: DemoBalanceController
        input_ports:
        - plant_state
        - twip_state
        - command
        output_ports:
        - actuation

    ``twip_state`` is (tilt, tilt_rate, forward_speed, yaw_rate) from the
    state projection; ``command`` is (forward_speed_ref, yaw_rate_ref).
    ``actuation`` is in the station's actuator order, saturated at the
    effort limits. The output is a pure function of the inputs.
    """

    def __init__(self, plant, *, joint_targets: dict[str, float], leg_length: float,
                 params: WslipParams | None = None, config: DemoBalanceConfig | None = None):
        super().__init__()
        params = params or WslipParams()
        config = config or DemoBalanceConfig()
        self._K = planar_pendulum_lqr(params, leg_length, config.q_diag, config.r_weight)
        self._config = config
        nq, nv = plant.num_positions(), plant.num_velocities()
        n_u = plant.num_actuators()
        self._nq = nq
        self._q_index, self._v_index, self._limits = [], [], []
        self._joint_rows, self._wheel_rows = [], []
        self._sides = []
        for i in range(n_u):
            actuator = plant.get_joint_actuator(plant.GetJointActuatorIndices()[i])
            joint = actuator.joint()
            self._limits.append(actuator.effort_limit())
            if joint.name() in joint_targets:
                self._joint_rows.append((i, joint.position_start(), joint.velocity_start(),
                                         joint_targets[joint.name()]))
            else:
                side = -1.0 if "left" in joint.name() else 1.0
                self._wheel_rows.append((i, side))
        self._limits = np.asarray(self._limits)
        self._plant_state = self.DeclareVectorInputPort("plant_state", nq + nv)
        self._twip_state = self.DeclareVectorInputPort("twip_state", 4)
        self._command = self.DeclareVectorInputPort("command", 2)
        self._actuation = self.DeclareVectorOutputPort(
            "actuation", BasicVector(n_u), self._calc_actuation,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_plant_state_input_port(self):
        return self._plant_state

    def get_twip_state_input_port(self):
        return self._twip_state

    def get_command_input_port(self):
        return self._command

    def get_actuation_output_port(self):
        return self._actuation

    def _calc_actuation(self, context, output):
        x = self._plant_state.Eval(context)
        tilt, tilt_rate, speed, yaw_rate = self._twip_state.Eval(context)
        v_ref, yaw_rate_ref = self._command.Eval(context)
        u = np.zeros(len(self._limits))
        c = self._config
        for i, qi, vi, target in self._joint_rows:
            u[i] = c.joint_kp * (target - x[qi]) - c.joint_kd * x[self._nq + vi]
        e = np.array([tilt, tilt_rate, speed - v_ref])
        tau = float(-(self._K @ e)[0])
        d_tau = c.yaw_rate_gain * (yaw_rate_ref - yaw_rate)
        for i, side in self._wheel_rows:
            # Turning left (+yaw) needs the right wheel ahead: side = +1 right.
            u[i] = 0.5 * tau + 0.5 * side * d_tau
        output.SetFromVector(np.clip(u, -self._limits, self._limits))
