"""Landings that survive a torso heavier than the controllers' model.

References: Drake's LinearQuadraticRegulator on the T-WIP linearisation (the
balance gain the TV-LQR must use between touchdown and its next gain tick),
and the simulator's ground truth judged by summarize_jump (one 3-D jump with
the torso mass x1.2; one on low wheel friction after a tilted touchdown).
"""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import load_config
from wslip_drake.control.references import ControlMode, constant_reference
from wslip_drake.control.tvlqr import TvlqrConfig, TvlqrWheelController, default_leg_length
from wslip_drake.robot_wslip import nezha_plant
from wslip_drake.scenarios.jump import simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.scenarios.monte_carlo import MonteCarloConfig, jump_config_for, make_cases
from wslip_drake.station import ACTUATOR_NAMES


def test_touchdown_gets_the_balance_gain_before_the_next_gain_tick(plant):
    """A stance reference arriving after a flight one (touchdown) between two
    25 Hz gain ticks: the torques are -K_bal e_c with K_bal the LQR gain of
    balancing at the default pose, not the flight's zero feedback; from the
    gain tick on, the rebuilt schedule's."""
    config = TvlqrConfig(compensate_unmatched=False)
    controller = TvlqrWheelController(plant, config)
    context = controller.CreateDefaultContext()
    x = np.array([-0.2, -1.5, 1.0, 0.0])  # a backward-tipping touchdown
    controller.get_twip_state_input_port().FixValue(context, x)
    flight = constant_reference(leg_length=0.7, mode=ControlMode.FLIGHT, version=1)
    controller.get_reference_input_port().FixValue(context, AbstractValue.Make(flight))
    simulator = Simulator(controller, context)
    simulator.AdvanceTo(0.011)
    np.testing.assert_allclose(controller.GetOutputPort("wheel_torque").Eval(context), 0.0)

    # Touchdown at 11 ms; the next gain tick is at 42 ms.
    L = 0.65
    stance = constant_reference(leg_length=L, forward_speed=0.5, version=2)
    controller.get_reference_input_port().FixValue(context, AbstractValue.Make(stance))
    simulator.AdvanceTo(0.0121)  # the 12 ms control tick
    assert controller.gain_schedule(context).flight
    Q, R = np.diag(config.q), np.diag(config.r)

    def lqr_torque(reference, leg_length):
        x_ref, _, tau = controller.reference_state(reference.sample(0.0))
        A, B = controller.model.linearize(x_ref, leg_length, tau)
        K, _ = LinearQuadraticRegulator(A, B, Q, R)
        e = x - controller.reference_state(stance.sample(0.0))[0]
        return np.clip(-K @ e, -10.0, 10.0)

    L_bal = default_leg_length(plant)
    expected = lqr_torque(constant_reference(leg_length=L_bal), L_bal)
    tau = controller.GetOutputPort("wheel_torque").Eval(context)
    assert np.min(np.abs(tau)) > 1.0
    np.testing.assert_allclose(tau, expected, rtol=1e-6, atol=1e-8)

    simulator.AdvanceTo(0.0441)  # the gain tick at 42 ms and the 44 ms control tick
    assert controller.gain_schedule(context).version == 2
    np.testing.assert_allclose(controller.GetOutputPort("wheel_torque").Eval(context),
                               lqr_torque(stance, L), rtol=1e-6, atol=1e-8)


def test_jump_lands_with_the_torso_twenty_percent_heavier():
    """1.0 m at 0.5 m/s, the simulated torso 20% heavier than the controllers'
    model (the top of the Monte Carlo's U[0.8, 1.2]): it lands and balances, and
    its apex is the request raised by the heavier torso's CoM shift (2.3 cm at
    the default pose, from the plant)."""
    config = JumpConfig()
    config.perturbations.torso_mass_scale = 1.2
    log = simulate_jump(config)
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    assert summary["success"], summary["failure_reasons"]
    assert summary["max_abs_tilt_deg"] < 30.0
    assert abs(summary["balance_check"]["tilt_deg"]) < 5.0
    plant = nezha_plant()
    ctx = plant.CreateDefaultContext()
    torso = plant.GetBodyByName("torso")
    nominal = plant.CalcCenterOfMassPositionInWorld(ctx)[2]
    torso.SetMass(ctx, 1.2 * torso.get_mass(ctx))
    shift = plant.CalcCenterOfMassPositionInWorld(ctx)[2] - nominal
    assert abs(summary["achieved_com_apex_m"] - (config.apex + shift)) < 0.03 * config.apex


def test_tilted_touchdown_on_low_friction_lands():
    """Monte Carlo run friction_noise_latency-obs_on-000001 (wheel friction
    0.572, tilt noise sigma 0.5 deg seeded 1, 2 ms actuation latency): it
    touched down at -10.6 deg, the wheels pushed 10 N m each against a
    friction that holds ~6, spun up to 819 rad/s (the motors' limit is 60)
    while the axle moved at 2 m/s, and the robot fell. With the jump's
    traction-bounded wheel torques it lands and balances; judged on the
    simulator's ground truth (summarize_jump, the plant's wheel joint rates)."""
    cases = make_cases(MonteCarloConfig(runs_per_condition=2))
    (case,) = [c for c in cases if c["run_id"] == "friction_noise_latency-obs_on-000001"]
    config = jump_config_for(case)
    assert abs(config.perturbations.wheel_friction - 0.572) < 1e-3
    log = simulate_jump(config)
    summary = summarize_jump(log, config, ACTUATOR_NAMES)
    assert summary["success"], summary["failure_reasons"]
    assert summary["faults"] == []
    assert summary["touchdown_time_s"] > 0 and summary["max_abs_tilt_deg"] < 30.0
    assert abs(summary["achieved_com_apex_m"] - config.apex) < 0.05 * config.apex
    # No runaway wheel spin: within 2.5x the motors' 60 rad/s (measured 101).
    wheels = [log.velocity_names.index(n) for n in ("left_wheel_w", "right_wheel_w")]
    assert np.max(np.abs(log.v[wheels])) < 150.0


@pytest.mark.slow
@pytest.mark.parametrize("newtons", [100.0, -100.0])
def test_balance_survives_a_100_n_push_forward_and_backward(newtons):
    """After the landing (the landing stance ends 0.4 s after touchdown), a
    100 N push for 0.2 s along the heading, forward or backward, 0.6 s after
    touchdown: the jump still succeeds by the simulator's ground truth, and
    the push did tip the robot (|tilt| well past the unpushed landing's 5 deg)."""
    config = load_config(JumpConfig, text=(
        f"perturbations: {{push_newtons: {newtons}, push_after_touchdown_s: 0.6, "
        f"push_duration: 0.2}}"))
    summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    print(f"push {newtons:+.0f} N x 0.2 s in balance: max |tilt| "
          f"{summary['max_abs_tilt_deg']:.1f} deg, {summary['balance_check']}")
    assert summary["success"], summary["failure_reasons"]
    assert summary["max_abs_tilt_deg"] > 10.0
    assert summary["protective_stop"] is None
