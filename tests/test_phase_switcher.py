"""PhaseSwitcher: every transition, from scripted estimated inputs.

The switcher sees only wslip_state (zdot used) and an estimated wheel load;
the tests script those signals as a robot would report them and check the
phase sequence and event times against the rule written out by hand.
"""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from wslip_drake.config_loader import ConfigError, load_config
from wslip_drake.switching import (
    FAULT_ORDER,
    Fault,
    JumpRequest,
    JumpRequestSchedule,
    Phase,
    PhaseSwitcher,
    PhaseSwitcherConfig,
)

H = 0.002


def _run_full(config, zdot_of_t, load_of_t, t_end, abort_of_t=None, planner_status_of_t=None,
              estimate_fault_of_t=None, request_of_t=None):
    """Step the switcher tick by tick with scripted inputs; return its logs and
    final outputs as a dict."""
    switcher = PhaseSwitcher(config)
    context = switcher.CreateDefaultContext()
    sim = Simulator(switcher, context)
    times, phases, safe = [], [], []
    for k in range(int(round(t_end / H)) + 1):
        t = k * H
        x = np.zeros(8)
        x[5] = zdot_of_t(t)
        switcher.get_wslip_state_input_port().FixValue(context, x)
        switcher.get_wheel_load_input_port().FixValue(context, [load_of_t(t)])
        if abort_of_t is not None:
            switcher.get_abort_input_port().FixValue(context, [abort_of_t(t)])
        if planner_status_of_t is not None:
            switcher.get_planner_status_input_port().FixValue(context, planner_status_of_t(t))
        if estimate_fault_of_t is not None:
            switcher.get_estimate_fault_input_port().FixValue(context, [estimate_fault_of_t(t)])
        if request_of_t is not None:
            switcher.get_jump_request_input_port().FixValue(context, request_of_t(t))
        sim.AdvanceTo(t + 0.5 * H)  # processes the tick at t with these inputs
        times.append(t)
        phases.append(switcher.get_phase_output_port().Eval(context))
        safe.append(switcher.get_safe_mode_output_port().Eval(context)[0])
    return dict(
        times=np.array(times), phases=phases, safe=np.array(safe),
        events=switcher.get_event_times_output_port().Eval(context).copy(),
        faults=Fault(int(switcher.get_faults_output_port().Eval(context)[0])),
        fault_times=dict(zip(FAULT_ORDER,
                             switcher.get_fault_times_output_port().Eval(context), strict=True)),
        fallback=switcher.get_fallback_output_port().Eval(context).copy(),
        jump=switcher.get_jump_output_port().Eval(context).copy())


def _run(config, zdot_of_t, load_of_t, t_end, abort_of_t=None):
    """Step the switcher tick by tick with scripted inputs; return the phase log."""
    r = _run_full(config, zdot_of_t, load_of_t, t_end, abort_of_t)
    return r["times"], r["phases"], r["events"], r["faults"]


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


def test_takeoff_lost_and_abort_record_their_times_and_fall_back():
    lost = _run_full(CONFIG, lambda t: 0.0, lambda t: 120.0, 1.2)
    t_lost = lost["fault_times"][Fault.TAKEOFF_LOST]
    assert t_lost == pytest.approx(CONFIG.takeoff_time + CONFIG.takeoff_window, abs=1.5 * H)
    np.testing.assert_allclose(lost["fallback"], [t_lost, int(Phase.TAKEOFF_STANCE)])
    assert np.isnan(lost["fault_times"][Fault.ABORTED])
    aborted = _run_full(CONFIG, lambda t: 0.0, lambda t: 120.0, 0.6,
                        abort_of_t=lambda t: 1.0 if t >= 0.4 else 0.0)
    assert aborted["fault_times"][Fault.ABORTED] == pytest.approx(0.4, abs=1.5 * H)
    assert aborted["fallback"][0] == pytest.approx(0.4, abs=1.5 * H)


# ---------------------------------------------------------------------------
# Runtime faults: planner failures and invalid estimates.

#: A 0.9 s take-off stance (the jump's) from 0.2 s: take-off planned at 1.1 s.
LONG = PhaseSwitcherConfig(jump_start_time=0.2, takeoff_horizon=0.9, landing_duration=0.8)
REPLAN = 0.04


def _planner_script(t_start, fail_from, fail_until=np.inf, kind=1.0, last_attempt=np.inf):
    """The stance planner's status as the switcher sees it at t: solves every
    40 ms from t_start (up to last_attempt), those in [fail_from, fail_until)
    failing; a solve is seen from the tick after it."""
    attempts = [t_start + k * REPLAN for k in range(200)
                if t_start + k * REPLAN <= last_attempt + 1e-9]

    def status(t):
        failures, t_ok, t_last = 0, np.nan, np.nan
        for t_a in attempts:
            if t_a > t - 1e-9:
                break
            failed = fail_from <= t_a + 1e-9 and t_a < fail_until - 1e-9
            failures = failures + 1 if failed else 0
            t_ok = t_ok if failed else t_a
            t_last = t_a
        return [failures, t_ok, t_last, kind if not np.isnan(t_last) else 0.0, 0.0]

    return status


def _lift_at(t_lift, v_up=1.5):
    zdot, t_land = _ballistic(t_lift, v_up)
    return zdot, (lambda t: 120.0 if (t < t_lift or t >= t_land) else 0.0), t_land


def test_planner_failing_longer_than_the_grace_falls_back_to_balance():
    zdot, load, _ = _lift_at(LONG.takeoff_time)
    r = _run_full(LONG, zdot, load, 1.5, planner_status_of_t=_planner_script(0.2, 0.5))
    # Last success at 0.48 s; the failed solve at 0.48 + 0.4 = 0.88 s is seen a tick later.
    t_fault = 0.48 + LONG.planner_failure_grace + H
    assert _first(r["times"][r["times"] > 0.3], r["phases"][int(0.3 / H) + 1:],
                  Phase.BALANCE) == pytest.approx(t_fault, abs=1e-9)
    assert r["faults"] == Fault.PLANNER_FAILED
    assert r["fault_times"][Fault.PLANNER_FAILED] == pytest.approx(t_fault, abs=1e-9)
    np.testing.assert_allclose(r["fallback"], [t_fault, int(Phase.TAKEOFF_STANCE)])
    assert Phase.FLIGHT not in r["phases"] and r["phases"][-1] == Phase.BALANCE
    assert np.isnan(r["events"][1])
    assert not r["safe"].any()


def test_planner_failing_from_the_start_falls_back_after_the_grace():
    zdot, load, _ = _lift_at(LONG.takeoff_time)
    r = _run_full(LONG, zdot, load, 1.0, planner_status_of_t=_planner_script(0.2, 0.0))
    t_fault = 0.2 + LONG.planner_failure_grace + H  # failing since the stance began
    assert r["fault_times"][Fault.PLANNER_FAILED] == pytest.approx(t_fault, abs=1e-9)


@pytest.mark.parametrize("case", ["short_run", "other_kind", "no_more_replans"])
def test_planner_failures_within_the_grace_keep_the_takeoff(case):
    """7 failed solves (the 1.4 m jump's), a landing plan's failures during
    take-off, or failures that end with the replanning near take-off: the
    take-off goes on."""
    script = {
        "short_run": _planner_script(0.2, 0.5, fail_until=0.78),
        "other_kind": _planner_script(0.2, 0.5, kind=2.0),
        "no_more_replans": _planner_script(0.2, 0.5, last_attempt=0.80),
    }[case]
    zdot, load, _ = _lift_at(LONG.takeoff_time)
    r = _run_full(LONG, zdot, load, LONG.takeoff_time + 0.1, planner_status_of_t=script)
    assert r["faults"] == Fault.NONE
    assert r["events"][1] == pytest.approx(LONG.takeoff_time, abs=1.5 * H)
    assert r["phases"][-1] == Phase.FLIGHT


def test_landing_planner_failures_are_recorded_without_a_fallback():
    zdot, load, t_land = _lift_at(LONG.takeoff_time)
    # The touchdown tick, from a run without planner: landing solves from there on.
    t_td = _run_full(LONG, zdot, load, t_land + 0.1)["events"][2]
    assert t_td == pytest.approx(t_land + 2 * H, abs=1.5 * H)
    landing = _planner_script(t_td, 0.0, kind=2.0)
    r = _run_full(LONG, zdot, load, t_td + LONG.landing_duration + 0.1,
                  planner_status_of_t=lambda t: landing(t) if t > t_td else [0, np.nan,
                                                                              np.nan, 0, 0])
    assert r["events"][2] == t_td
    t_fault = t_td + LONG.planner_failure_grace + H
    assert r["fault_times"][Fault.PLANNER_FAILED] == pytest.approx(t_fault, abs=1e-9)
    assert np.isnan(r["fallback"][0])  # landing goes on (last valid plan or standing)
    t_balance = _first(r["times"][r["times"] > t_td], r["phases"][int(t_td / H) + 1:],
                       Phase.BALANCE)
    assert t_balance == pytest.approx(r["events"][2] + LONG.landing_duration, abs=1.5 * H)


def test_invalid_estimate_before_the_jump_latches_safe_mode_and_no_jump():
    r = _run_full(LONG, lambda t: 0.0, lambda t: 120.0, 0.6,
                  estimate_fault_of_t=lambda t: 1.0 if 0.1 <= t < 0.15 else 0.0)
    assert all(p == Phase.BALANCE for p in r["phases"])  # the jump (0.2 s) never starts
    assert r["faults"] == Fault.ESTIMATE_INVALID
    assert r["fault_times"][Fault.ESTIMATE_INVALID] == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_allclose(r["fallback"], [0.1, int(Phase.BALANCE)])
    safe = r["safe"]
    assert not safe[r["times"] < 0.1 - 1e-9].any() and safe[r["times"] >= 0.1 - 1e-9].all()


def test_invalid_estimate_in_takeoff_stance_returns_to_balance_at_once():
    zdot, load, _ = _lift_at(LONG.takeoff_time)
    r = _run_full(LONG, zdot, load, 1.3,
                  estimate_fault_of_t=lambda t: 1.0 if 0.5 <= t < 0.52 else 0.0)
    assert _first(r["times"][r["times"] > 0.3], r["phases"][int(0.3 / H) + 1:],
                  Phase.BALANCE) == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(r["fallback"], [0.5, int(Phase.TAKEOFF_STANCE)])
    assert Phase.FLIGHT not in r["phases"] and r["safe"][-1] == 1.0


def test_invalid_estimate_in_flight_balances_from_the_touchdown():
    zdot, load, t_land = _lift_at(LONG.takeoff_time)
    t_fault = 1.2  # 0.1 s into the flight (a tick of the 2 ms grid)
    r = _run_full(LONG, zdot, load, t_land + 0.3,
                  estimate_fault_of_t=lambda t: 1.0 if t_fault <= t < t_fault + 0.02 else 0.0)
    assert r["fault_times"][Fault.ESTIMATE_INVALID] == pytest.approx(t_fault, abs=1e-9)
    assert Phase.LANDING_STANCE not in r["phases"]  # no landing plan in safe mode
    t_td = r["events"][2]
    assert t_td == pytest.approx(t_land + 2 * H, abs=1.5 * H)
    assert _first(r["times"][r["times"] > t_fault], r["phases"][int(t_fault / H) + 1:],
                  Phase.BALANCE) == pytest.approx(t_td, abs=1e-9)
    np.testing.assert_allclose(r["fallback"], [t_td, int(Phase.FLIGHT)])


def test_a_tick_that_changes_nothing_leaves_the_phase_outputs_cached():
    """No state write on an idle tick (the handler returns DidNothing), so
    what depends on the phase (the reference, the stance target) is not
    recomputed 500 times a second; a transition still reaches it."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
    from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

    class Probe(LeafSystem):  # counts how often its phase-dependent output is computed
        def __init__(self):
            super().__init__()
            self.calls = []
            self._phase = self.DeclareAbstractInputPort("phase", AbstractValue.Make(Phase.BALANCE))
            self.DeclareVectorOutputPort("y", BasicVector(1), self._calc,
                                         prerequisites_of_calc={self.all_input_ports_ticket()})

        def _calc(self, context, output):
            self.calls.append(context.get_time())
            output.SetAtIndex(0, float(self._phase.Eval(context)))

    builder = DiagramBuilder()
    switcher = builder.AddSystem(PhaseSwitcher(PhaseSwitcherConfig(jump_start_time=0.5)))
    probe = builder.AddSystem(Probe())
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(8))).get_output_port(),
                    switcher.get_wslip_state_input_port())
    builder.Connect(builder.AddSystem(ConstantVectorSource([100.0])).get_output_port(),
                    switcher.get_wheel_load_input_port())
    builder.Connect(switcher.get_phase_output_port(), probe.get_input_port())
    log = LogVectorOutput(probe.get_output_port(), builder, publish_period=H)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.4)
    # 200 ticks in BALANCE, the output computed once.
    assert len(probe.calls) <= 2, probe.calls[:5]
    sim.AdvanceTo(0.6)
    values = log.FindLog(sim.get_context()).data()[0]
    assert values[-1] == float(Phase.TAKEOFF_STANCE)
    assert len(probe.calls) <= 4


@pytest.mark.parametrize("tilt_of_t, rate, expect_stop_at", [
    # Leaning out through 45 deg (growing): stopped at the first tick past it.
    (lambda t: np.radians(40.0 + 20.0 * t), np.radians(20.0), 0.25),
    # Past 45 deg but coming back (shrinking): caught, no stop until 55 deg.
    (lambda t: np.radians(50.0 - 10.0 * t), np.radians(-10.0), None),
    # Past 55 deg whatever the rate: stopped.
    (lambda t: np.radians(-(50.0 + 10.0 * t)), np.radians(5.0), 0.5),
])
def test_unavoidable_fall_latches_the_protective_stop(tilt_of_t, rate, expect_stop_at):
    """FALL_DETECTED: |tilt| >= fall_tilt_deg (45) and still growing, or >=
    fall_tilt_hard_deg (55), latches protective_stop for good; by hand from
    the scripted tilt (the tick at which the rule first holds)."""
    switcher = PhaseSwitcher(PhaseSwitcherConfig(jump_start_time=10.0))
    context = switcher.CreateDefaultContext()
    sim = Simulator(switcher, context)
    stops = []
    for k in range(int(round(1.0 / H)) + 1):
        t = k * H
        x = np.zeros(8)
        x[3], x[7] = tilt_of_t(t), rate
        switcher.get_wslip_state_input_port().FixValue(context, x)
        switcher.get_wheel_load_input_port().FixValue(context, [150.0])
        sim.AdvanceTo(t + 0.5 * H)
        stops.append(switcher.get_protective_stop_output_port().Eval(context)[0])
    stops = np.array(stops)
    times = np.arange(len(stops)) * H
    if expect_stop_at is None:
        assert not stops.any()
        return
    first = times[np.argmax(stops > 0)]
    assert first == pytest.approx(expect_stop_at, abs=1.01 * H)
    assert np.all(stops[times >= first] == 1.0)  # latched
    faults = Fault(int(switcher.get_faults_output_port().Eval(context)[0]))
    assert faults & Fault.FALL_DETECTED
    t_fault = switcher.get_fault_times_output_port().Eval(context)[
        FAULT_ORDER.index(Fault.FALL_DETECTED)]
    assert t_fault == pytest.approx(first, abs=1e-9)
    tilt, tilt_rate = switcher.protective_stop(context)
    assert tilt == pytest.approx(np.degrees(tilt_of_t(first)), abs=1e-6)


def _two_flights(t_lifts, v_up=1.0):
    """zdot of ballistic flights lifting off at each of t_lifts."""
    flights = [_ballistic(t, v_up)[0] for t in t_lifts]
    return lambda t: sum(f(t) for f in flights)


def test_jump_requests_start_each_jump_and_refuse_outside_balance():
    # Requests at 0.2 s (a jump), 0.5 s (refused: in take-off stance) and
    # 1.6 s (a second jump, balancing again after the first landing).
    t_requests = [(0.2, np.nan), (0.5, 0.9), (1.6, 0.8)]

    def request(t):
        n = sum(t >= tr - 1e-9 for tr, _ in t_requests)
        return [n, t_requests[n - 1][1] if n else np.nan]

    t_lift = [0.2 + 0.5, 1.6 + 0.5]
    r = _run_full(CONFIG, _two_flights(t_lift), lambda t: 0.0 if any(
        tl <= t < tl + 0.2 for tl in t_lift) else 100.0, 3.0, request_of_t=request)
    starts = [t for k, (t, p) in enumerate(zip(r["times"], r["phases"], strict=True))
              if p == Phase.TAKEOFF_STANCE and r["phases"][k - 1] == Phase.BALANCE]
    assert starts == pytest.approx([0.2, 1.6])
    # (jumps started, refused, the current jump's apex).
    np.testing.assert_allclose(r["jump"], [2, 1, 0.8])
    # The event times are the second jump's: its take-off is planned
    # takeoff_horizon after its start.
    assert r["events"][0] == pytest.approx(1.6)
    assert r["events"][1] == pytest.approx(1.6 + CONFIG.takeoff_horizon, abs=CONFIG.takeoff_early)
    assert r["events"][2] > r["events"][1]
    assert r["faults"] == Fault.NONE


def test_unconnected_jump_request_is_one_jump_at_jump_start_time():
    zdot, _ = _ballistic(0.7, 1.0)
    r = _run_full(CONFIG, zdot, lambda t: 0.0 if 0.7 <= t < 0.9 else 100.0, 2.0)
    np.testing.assert_array_equal(r["jump"][:2], [1, 0])
    assert r["events"][0] == pytest.approx(CONFIG.jump_start_time)


def test_schedule_fires_by_time_and_by_position_in_order():
    schedule = JumpRequestSchedule([JumpRequest(at_time=0.1), JumpRequest(at_x=1.0, apex=0.9),
                                    JumpRequest(at_time=0.05)])
    context = schedule.CreateDefaultContext()
    sim = Simulator(schedule, context)
    out = schedule.get_jump_request_output_port()
    x = np.zeros(8)
    schedule.get_wslip_state_input_port().FixValue(context, x)
    assert out.Eval(context)[0] == 0
    context.SetTime(0.1)
    assert out.Eval(context)[0] == 1  # due now: counted before the latch
    sim.AdvanceTo(0.5)
    assert out.Eval(context)[0] == 1  # x < 1: the position request waits
    x[0] = 1.0
    schedule.get_wslip_state_input_port().FixValue(context, x)
    np.testing.assert_array_equal(out.Eval(context), [2, 0.9])
    sim.AdvanceTo(0.51)
    x[0] = 0.0  # latched: rolling back does not undo it; the third follows in order
    schedule.get_wslip_state_input_port().FixValue(context, x)
    sim.AdvanceTo(0.52)
    assert out.Eval(context)[0] == 3


def test_a_request_before_the_estimate_is_consistent_is_refused():
    """estimate_ready 0 at the request: refused (counted), nothing moves; the
    next request, once ready, starts the take-off stance."""
    switcher = PhaseSwitcher(LONG)
    context = switcher.CreateDefaultContext()
    sim = Simulator(switcher, context)
    switcher.get_wslip_state_input_port().FixValue(context, np.zeros(8))
    switcher.get_wheel_load_input_port().FixValue(context, [120.0])
    phases = []
    for k in range(100):
        t = k * H
        ready, count = (0.0, 1.0) if t < 0.1 else (1.0, 1.0 if t < 0.15 else 2.0)
        switcher.get_estimate_ready_input_port().FixValue(context, [ready])
        switcher.get_jump_request_input_port().FixValue(context, [count, math.nan])
        sim.AdvanceTo(t + 0.5 * H)
        phases.append((t, switcher.get_phase_output_port().Eval(context)))
    assert all(p == Phase.BALANCE for t, p in phases if t < 0.15 - 1e-9)
    started, refused, _ = switcher.get_jump_output_port().Eval(context)
    assert (started, refused) == (1, 1)
    assert [p for t, p in phases if t >= 0.15 - 1e-9][0] == Phase.TAKEOFF_STANCE
