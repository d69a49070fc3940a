"""PhaseSwitcher: every transition, from scripted estimated inputs.

The switcher sees only wslip_state (zdot used) and an estimated wheel load;
the tests script those signals as a robot would report them and check the
phase sequence and event times against the rule written out by hand.
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.phase_switcher import Fault, Phase, PhaseSwitcher, PhaseSwitcherConfig

H = 0.002


def _run(config, zdot_of_t, load_of_t, t_end, abort_of_t=None):
    """Step the switcher tick by tick with scripted inputs; return the phase log."""
    switcher = PhaseSwitcher(config)
    context = switcher.CreateDefaultContext()
    sim = Simulator(switcher, context)
    times, phases = [], []
    for k in range(int(round(t_end / H)) + 1):
        t = k * H
        x = np.zeros(8)
        x[5] = zdot_of_t(t)
        switcher.get_wslip_state_input_port().FixValue(context, x)
        switcher.get_wheel_load_input_port().FixValue(context, [load_of_t(t)])
        if abort_of_t is not None:
            switcher.get_abort_input_port().FixValue(context, [abort_of_t(t)])
        sim.AdvanceTo(t + 0.5 * H)  # processes the tick at t with these inputs
        times.append(t)
        phases.append(switcher.get_phase_output_port().Eval(context))
    events = switcher.get_event_times_output_port().Eval(context)
    faults = Fault(int(switcher.get_faults_output_port().Eval(context)[0]))
    return np.array(times), phases, events, faults


def _first(times, phases, phase):
    for t, p in zip(times, phases, strict=True):
        if p == phase:
            return t
    return None


def _ballistic(t_lift, v_up, g=9.81):
    """zdot of a wheel that lifts off at t_lift with v_up, falls, lands and stops."""
    t_land = t_lift + 2 * v_up / g

    def zdot(t):
        if t < t_lift:
            return 0.0
        if t < t_land:
            return v_up - g * (t - t_lift)
        return 0.0

    return zdot, t_land


CONFIG = PhaseSwitcherConfig(jump_start_time=0.2, takeoff_horizon=0.5, landing_duration=0.3)


@pytest.mark.parametrize("lift_delay", [-0.01, 0.0, 0.05])
@pytest.mark.parametrize("v_up", [1.0, 2.5])
def test_full_sequence_with_early_and_late_touchdowns(lift_delay, v_up):
    """Earlier/later touchdowns (different v_up) and lift-offs around the plan."""
    t_lift = CONFIG.takeoff_time + lift_delay
    zdot, t_land = _ballistic(t_lift, v_up)

    def load(t):
        return 120.0 if (t < t_lift or t >= t_land) else 0.0

    times, phases, events, faults = _run(CONFIG, zdot, load, t_land + 0.5)
    assert _first(times, phases, Phase.TAKEOFF_STANCE) == pytest.approx(0.2, abs=H / 2)
    # Take-off: the first tick at or after the later of (planned - early, lift-off).
    expected_to = max(CONFIG.takeoff_time - CONFIG.takeoff_early, t_lift)
    assert events[1] == pytest.approx(expected_to, abs=1.5 * H)
    # Touchdown: after the wheel has fallen (armed) and zdot ~ 0 for 3 ticks;
    # the load cue (120 N > 60 N) agrees, so 3 ticks after the impact.
    assert events[2] == pytest.approx(t_land + 2 * H, abs=1.5 * H)
    assert _first(times, phases, Phase.FLIGHT) == pytest.approx(events[1], abs=1e-12)
    assert _first(times, phases, Phase.LANDING_STANCE) == pytest.approx(events[2], abs=1e-12)
    t_bal = events[2] + CONFIG.landing_duration
    assert phases[-1] == Phase.BALANCE
    after = [p for t, p in zip(times, phases, strict=True) if t > t_bal + H]
    assert all(p == Phase.BALANCE for p in after)  # no second jump
    assert faults == Fault.NONE


def test_leg_loads_while_falling_are_not_a_touchdown():
    """Legs extending before landing load the joints: no touchdown while falling."""
    zdot, t_land = _ballistic(CONFIG.takeoff_time, 2.0)

    def load(t):
        return 0.0 if t < CONFIG.takeoff_time else 150.0  # loaded all through the flight

    _, _, events, _ = _run(CONFIG, zdot, load, t_land + 0.1)
    assert events[2] >= t_land - 0.3 / 9.81  # not before |zdot| < 0.3 m/s near the ground
    assert events[2] == pytest.approx(t_land + 2 * H, abs=1.5 * H)


def test_apex_and_takeoff_zero_velocity_do_not_count_as_touchdown():
    """zdot crosses zero at the wheel's apex: not armed yet, so no touchdown."""
    zdot, t_land = _ballistic(CONFIG.takeoff_time, 1.5)
    times, phases, events, _ = _run(CONFIG, zdot, lambda t: 0.0, t_land - 0.01)
    assert Phase.LANDING_STANCE not in phases
    assert np.isnan(events[2])
    assert phases[-1] == Phase.FLIGHT


def test_load_cue_alone_detects_touchdown():
    """With a noisy velocity that never settles, the load cue still lands."""
    zdot_fall, t_land = _ballistic(CONFIG.takeoff_time, 1.5)

    def zdot(t):
        return zdot_fall(t) if t < t_land else 0.2 * (-1) ** int(t / H)

    def load(t):
        return 0.0 if CONFIG.takeoff_time <= t < t_land else 150.0

    _, _, events, _ = _run(CONFIG, zdot, load, t_land + 0.1)
    assert events[2] == pytest.approx(t_land + 2 * H, abs=1.5 * H)


def test_takeoff_that_does_not_happen_falls_back_to_balance():
    times, phases, events, faults = _run(CONFIG, lambda t: 0.0, lambda t: 120.0, 1.2)
    assert Phase.FLIGHT not in phases
    t_back = _first(times[times > 0.3], phases[int(0.3 / H) + 1:], Phase.BALANCE)
    assert t_back == pytest.approx(CONFIG.takeoff_time + CONFIG.takeoff_window, abs=1.5 * H)
    assert faults & Fault.TAKEOFF_LOST
    assert np.isnan(events[1])
    assert phases[-1] == Phase.BALANCE


def test_abort_during_takeoff_returns_to_balance():
    times, phases, _, faults = _run(CONFIG, lambda t: 0.0, lambda t: 120.0, 0.6,
                                    abort_of_t=lambda t: 1.0 if t >= 0.4 else 0.0)
    assert _first(times[times > 0.3], phases[int(0.3 / H) + 1:], Phase.BALANCE) == \
        pytest.approx(0.4, abs=1.5 * H)
    assert faults & Fault.ABORTED


def test_no_lift_off_before_the_planned_time():
    """An early load drop (e.g. during the crouch) does not trigger take-off."""
    zdot, t_land = _ballistic(CONFIG.takeoff_time + 0.02, 1.0)
    _, _, events, _ = _run(CONFIG, zdot, lambda t: 0.0, CONFIG.takeoff_time + 0.05)
    assert events[1] >= CONFIG.takeoff_time - CONFIG.takeoff_early - 1e-9


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="touchdown_arm_speed"):
        load_config(PhaseSwitcherConfig, text="touchdown_arm_speed: 0.2")
    with pytest.raises(ConfigError, match="takeoff_early: must be smaller than takeoff_horizon"):
        load_config(PhaseSwitcherConfig, text="takeoff_early: 0.4\ntakeoff_horizon: 0.3")
