"""The pieces that make the paper's jumps land: the flight tilt by the wheels
(task_space), the landing plan's success check (ReferenceSelector), the
take-off cap at the planner's reach (jump diagram), and one paper case end
to end (1.2 m at 1.0 m/s, which needs the flight tilt law)."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from wslip_drake.config import ControllerConfig, JumpConfig
from wslip_drake.control.references import ControlMode, constant_reference, reference_from_samples
from wslip_drake.control.task_space import flight_tilt_model
from wslip_drake.diagrams import make_stance_control_diagram
from wslip_drake.robot_wslip import nezha_plant, robot_wslip_params
from wslip_drake.scenarios.jump import make_jump_diagram, simulate_jump
from wslip_drake.scenarios.jump_summary import summarize_jump
from wslip_drake.station import ACTUATOR_NAMES, WHEEL_JOINT_NAMES
from wslip_drake.switching import Phase, ReferenceSelector
from wslip_drake.wslip.plans import PlanKind, StanceTarget
from wslip_drake.wslip.stance_planner import StancePlanner
from wslip_drake.wslip.targets import takeoff_apex_height


def test_flight_tilt_model_fits_and_is_near_the_template():
    model = flight_tilt_model(nezha_plant())
    L, inertia, h = model.samples
    # The fit I_0 + I_2 L^2 holds within 1% at the sampled leg lengths.
    np.testing.assert_allclose(model.inertia(L), inertia, rtol=0.01)
    # The W-SLIP's point masses (m_b m_w / M L^2) miss the links' own inertia
    # and the shanks' mass above the axle: within 20% over the flight range.
    p = robot_wslip_params()
    np.testing.assert_allclose(inertia, p.m_b * p.m_w / p.M * L**2, rtol=0.2)
    # Extending the leg with the torso at rest carries angular momentum forward.
    assert np.all(h > 0.0) and 0.1 < model.extension_coupling < 0.4
    assert model.wheel_inertia == pytest.approx(0.0032, rel=1e-6)  # 1 kg disc, r = 8 cm


T_FLIGHT = 0.45


def _free_flight(wheel_tilt: bool, pitch_rate: float):
    """The robot released 1.5 m up (standing pose, pitching at ``pitch_rate``)
    under the flight controller, following a retract-and-extend leg length
    that ends, at T_FLIGHT, with a final tilt of 0. Returns (t, wslip states,
    plant states, the plant's wheel joint rates' indices, the controller)."""
    ts = np.linspace(0.0, T_FLIGHT, 46)
    reference = reference_from_samples(
        ts, leg_length=0.7276 - 0.12 * np.sin(math.pi * ts / T_FLIGHT), mode=ControlMode.FLIGHT)
    controllers = ControllerConfig()
    controllers.task_space.flight_wheel_tilt = wheel_tilt
    diagram = make_stance_control_diagram(reference, controller_config=controllers)
    station = diagram.GetSubsystemByName("station")
    plant = station.GetSubsystemByName("plant")
    context = diagram.CreateDefaultContext()
    pctx = plant.GetMyMutableContextFromRoot(context)
    q = plant.GetPositions(pctx)
    q[6] += 1.5
    plant.SetPositions(pctx, q)
    v = plant.GetVelocities(pctx)
    v[1] = pitch_rate
    plant.SetVelocities(pctx, v)
    sim = Simulator(diagram, context)
    t, wslip, state = [], [], []
    for k in range(int(round(T_FLIGHT / 0.002)) + 1):
        sim.AdvanceTo(0.002 * k)
        t.append(context.get_time())
        wslip.append(diagram.GetOutputPort("wslip_state").Eval(context).copy())
        state.append(diagram.GetOutputPort("state").Eval(context).copy())
    wheels = [plant.num_positions() + plant.GetJointByName(n).velocity_start()
              for n in WHEEL_JOINT_NAMES]
    return (np.array(t), np.array(wslip).T, np.array(state).T, wheels,
            diagram.GetSubsystemByName("task_space"), plant, reference)


def test_flight_tilt_model_predicts_the_drift_and_the_wheels_cancel_it():
    # Without the wheels: the model's prediction from t_a of theta(T_FLIGHT).
    t, wslip, state, wheels, tsc, plant, reference = _free_flight(False, 0.4)
    model = flight_tilt_model(plant)
    ctx = plant.CreateDefaultContext()
    a = int(np.searchsorted(t, 0.15))
    plant.SetPositionsAndVelocities(ctx, state[:, a])
    p_com = plant.CalcCenterOfMassPositionInWorld(ctx)
    H = plant.CalcSpatialMomentumInWorldAboutPoint(ctx, p_com).rotational()[1]
    H_legs = H - model.wheel_inertia * float(np.sum(state[wheels, a]))
    tau = np.linspace(t[a], T_FLIGHT, 201)
    L_ref = np.array([reference.sample(x).leg_length for x in tau])
    drift = H_legs * np.trapezoid(1.0 / model.inertia(L_ref), tau)
    shape = -model.extension_coupling * (wslip[2, -1] - wslip[2, a])
    predicted = wslip[3, a] + drift + shape
    print(f"free drift: theta {math.degrees(wslip[3, a]):.2f} -> "
          f"{math.degrees(wslip[3, -1]):.2f} deg, predicted {math.degrees(predicted):.2f}")
    assert abs(math.degrees(wslip[3, -1] - wslip[3, a])) > 5.0  # a real drift
    assert predicted == pytest.approx(wslip[3, -1], abs=math.radians(1.5))

    # With the wheels, from a smaller pitch rate (0.4 rad/s leaves more momentum
    # than 60 rad/s of wheel spin holds; 0.25 drifts by ~5 deg free): theta
    # ends at the reference's final tilt (0), the wheels are back at the ground
    # speed (0 here) at the end and never pass 60 rad/s.
    t, wslip, state, wheels, tsc, plant, reference = _free_flight(True, 0.25)
    print(f"wheel tilt: theta(T) = {math.degrees(wslip[3, -1]):.2f} deg, "
          f"max wheel rate {np.max(np.abs(state[wheels])):.1f} rad/s")
    assert abs(math.degrees(wslip[3, -1])) < 1.5
    assert np.max(np.abs(state[wheels])) < 61.0
    assert np.max(np.abs(state[wheels, -5:])) < 5.0  # spun back (shank spin aside)
    assert np.max(np.abs(state[wheels, : len(t) // 2])) > 20.0  # they did work


def test_failed_landing_plan_falls_back_to_rolling():
    p = robot_wslip_params()
    planner = StancePlanner(p)
    target = StanceTarget(kind=PlanKind.LANDING, t_end=3.8, L=0.73, v=1.0)
    # Touched down 13 deg forward, tipping at 120 deg/s (the 1.2 m jump before
    # the flight tilt law): no plan meets the limits from there.
    bad = planner.plan(3.0, [0.0, 0.08, 0.67, math.radians(13.0), 0.4, 0.0, -2.9,
                             math.radians(120.0)], target)
    good = planner.plan(3.0, [0.0, 0.08, 0.65, 0.0, 1.0, 0.0, -1.0, 0.0], target)
    assert not bad.diagnostics.success and good.diagnostics.success
    after = constant_reference(leg_length=0.73, forward_speed=1.0, version=1)
    selector = ReferenceSelector(constant_reference(leg_length=0.73, version=0), after)
    context = selector.CreateDefaultContext()
    selector.get_phase_input_port().FixValue(context, AbstractValue.Make(Phase.LANDING_STANCE))
    selector.get_event_times_input_port().FixValue(context, [1.5, 2.4, 3.0])
    selector.get_flight_plan_input_port().FixValue(context, AbstractValue.Make(None))
    for plan, version in ((bad, 1), (good, None)):
        selector.get_stance_plan_input_port().FixValue(context, AbstractValue.Make(plan))
        ref = selector.get_reference_output_port().Eval(context)
        if version is not None:
            assert ref.version == version
        else:
            assert ref.version > 1 and ref.sample(3.8).leg_length == pytest.approx(0.73, abs=2e-3)


def _target_apex(jump) -> float:
    tgt = jump.takeoff_target
    return takeoff_apex_height(jump.params, tgt.L, tgt.Ld, tgt.theta, tgt.thetad)


def test_takeoff_is_capped_at_the_planners_reach():
    high = JumpConfig(apex=1.35, speed=0.0)  # within the energy bound, beyond the planner
    jump = make_jump_diagram(high)
    capped = _target_apex(jump)
    assert capped < high.apex - 0.005
    # The capped target is plannable from the jump start; 2 cm more is not.
    planner = StancePlanner(jump.params, jump.diagram.GetSubsystemByName(
        "stance_planner").planner.config)
    x0 = [0.0, jump.params.wheel_radius, jump.standing_leg_length, 0.0, 0.0, 0.0, 0.0, 0.0]
    t0 = high.switcher.jump_start_time
    assert planner.plan(t0, x0, jump.takeoff_target).diagnostics.success
    tgt = jump.takeoff_target
    higher = StanceTarget(kind=tgt.kind, t_end=tgt.t_end, L=tgt.L, Ld=tgt.Ld + 0.15,
                          Ldd=tgt.Ldd, theta=tgt.theta, thetad=tgt.thetad, thetadd=tgt.thetadd,
                          v=tgt.v, vd=tgt.vd)
    assert not planner.plan(t0, x0, higher).diagnostics.success
    # A reachable request is left alone.
    low = JumpConfig(apex=1.0, speed=0.5)
    assert _target_apex(make_jump_diagram(low)) == pytest.approx(low.apex, abs=1e-9)


def test_paper_jump_1_2_m_at_1_m_s():
    config = JumpConfig(apex=1.2, speed=1.0)
    summary = summarize_jump(simulate_jump(config), config, ACTUATOR_NAMES)
    print({k: summary[k] for k in ("achieved_com_apex_m", "max_abs_tilt_deg", "balance_check")})
    assert summary["success"], summary["failure_reasons"]
    assert summary["achieved_com_apex_m"] == pytest.approx(1.2, rel=0.05)
    assert summary["max_abs_tilt_deg"] < 15.0  # it lands upright (it fell at 13.6 deg)


def test_the_package_exports_its_entry_points():
    import wslip_drake
    from wslip_drake import JumpConfig as Config
    from wslip_drake import make_jump_diagram as make
    from wslip_drake import simulate_jump as simulate
    from wslip_drake.config import JumpConfig
    from wslip_drake.scenarios.jump import make_jump_diagram, simulate_jump

    assert (Config, make, simulate) == (JumpConfig, make_jump_diagram, simulate_jump)
    assert set(wslip_drake.__all__) == {"JumpConfig", "make_jump_diagram", "simulate_jump"}
    with pytest.raises(AttributeError):
        wslip_drake.no_such_name  # noqa: B018
