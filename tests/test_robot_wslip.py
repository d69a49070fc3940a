"""The robot's W-SLIP limits (robot_wslip.py) against independent references.

- The static leg force: a planar two-link closed form (hip and knee about +y,
  THIGH_LENGTH / SHANK_LENGTH from station.py, 60 N m from the paper): a
  vertical force f at the axle needs |tau_j| = f |x_axle - x_j| at joint j.
- The total leg force limit: the same closed form, scaled by the margin, at
  fine samples between the knots; the take-off energy bound under it: the
  work integral by scipy's quad of the closed form.
- The closed loop: the hybrid W-SLIP plant, stance and flight planners with
  robot_wslip_params() toward a take-off target from targets.takeoff_target.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad

from wslip_drake.config_loader import validate
from wslip_drake.control.twip import leg_joint_angles
from wslip_drake.robot_wslip import (
    max_leg_force,
    nezha_plant,
    robot_wslip_params,
)
from wslip_drake.station import (
    BASE_BODY,
    SHANK_LENGTH,
    THIGH_LENGTH,
    WHEEL_RADIUS,
    nezha_instance,
)
from wslip_drake.wslip.closed_loop import JumpConfig, simulate_wslip_jump
from wslip_drake.wslip.plant import WslipMode
from wslip_drake.wslip.stance_planner import StancePlanner, StancePlannerConfig
from wslip_drake.wslip.targets import (
    InfeasibleTargetError,
    TakeoffRule,
    max_apex_height,
    takeoff_apex_height,
    takeoff_target,
)

JOINT_TORQUE_MAX = 60.0  # paper: hip and knee limits [N m]
REACHABLE = (0.40, 0.86)  # leg lengths the knee limits allow [m] (0.38 is not)


@pytest.fixture(scope="module")
def plant():
    return nezha_plant()


def _two_link(hip, knee):
    """Knee and axle (x, z) relative to the hip axis, torso upright (x forward, z up).

    A rotation q about +y takes the hanging direction (0, -1) to (-sin q, -cos q).
    """
    knee_p = THIGH_LENGTH * np.array([-math.sin(hip), -math.cos(hip)])
    axle = knee_p + SHANK_LENGTH * np.array([-math.sin(hip + knee), -math.cos(hip + knee)])
    return knee_p, axle


def _static_force(hip, knee):
    """Total vertical force two legs hold with 60 N m at the hip and the knee."""
    knee_p, axle = _two_link(hip, knee)
    arms = (abs(axle[0]), abs(axle[0] - knee_p[0]))
    return min(2.0 * JOINT_TORQUE_MAX / a for a in arms)


def test_two_link_closed_form_matches_the_plant_kinematics(plant):
    # Validates the reference itself: its axle sits where Drake puts the wheel frame.
    instance = nezha_instance(plant)
    context = plant.CreateDefaultContext()
    for L in (0.42, 0.6, 0.79):
        hip, knee = leg_joint_angles(plant, L)
        for side in ("left", "right"):
            plant.GetJointByName(f"{side}_hip", instance).set_angle(context, hip)
            plant.GetJointByName(f"{side}_knee", instance).set_angle(context, knee)
        X_WB = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(BASE_BODY, instance))
        np.testing.assert_allclose(X_WB.rotation().matrix(), np.eye(3), atol=1e-12)
        for side in ("left", "right"):
            hip_axis = plant.EvalBodyPoseInWorld(
                context, plant.GetBodyByName(f"{side}_thigh", instance)).translation()
            wheel = plant.EvalBodyPoseInWorld(
                context, plant.GetBodyByName(f"{side}_wheel", instance)).translation()
            knee_axis = plant.EvalBodyPoseInWorld(
                context, plant.GetBodyByName(f"{side}_shank", instance)).translation()
            knee_p, axle = _two_link(hip, knee)
            np.testing.assert_allclose((wheel - hip_axis)[[0, 2]], axle, atol=1e-12)
            np.testing.assert_allclose((knee_axis - hip_axis)[[0, 2]], knee_p, atol=1e-12)


@pytest.mark.parametrize("L, approx", [(0.42, 316.0), (0.50, 336.0), (0.60, 375.0),
                                       (0.70, 447.0), (0.79, 597.0)])
def test_max_leg_force_matches_two_link_statics(plant, L, approx):
    F = max_leg_force(plant, L)
    assert F == pytest.approx(_static_force(*leg_joint_angles(plant, L)), rel=1e-9)
    assert F == pytest.approx(approx, abs=1.0)


def test_max_leg_force_is_increasing_and_convex(plant):
    Ls = np.linspace(*REACHABLE, 94)
    f = np.array([max_leg_force(plant, L) for L in Ls])
    assert np.all(np.diff(f) > 0) and np.all(np.diff(f, 2) > 0)


@pytest.mark.parametrize("min_leg_length", [0.42, 0.45])
def test_robot_params_total_limit_is_the_joints_curve(plant, min_leg_length):
    margin = 0.1
    p = robot_wslip_params(plant, min_leg_length=min_leg_length, force_margin=margin)
    validate(p)
    assert p.has_total_leg_force_limit
    # (1 - margin) times the two legs' static capacity, between the knots too
    # (chords of a convex curve: above it, by at most f'' h^2 / 8; measured
    # 0.02 % up to L0, 0.12 % near the straight leg).
    Ls = np.linspace(min_leg_length, 0.85, 301)
    cap = (1.0 - margin) * np.array([_static_force(*leg_joint_angles(plant, L)) for L in Ls])
    limit = p.total_leg_force_limit(Ls)
    assert np.all(limit >= cap - 1e-6) and np.all(limit <= cap * 1.002)
    # The actuator bound is the envelope of what F_tot leaves for |K u_L| on the range.
    Lr = np.linspace(min_leg_length, p.L0, 101)
    spring = p.K * (p.L0 - Lr)
    envelope = np.max(np.maximum(p.total_leg_force_limit(Lr) - spring,
                                 p.total_leg_force_limit(Lr) + spring))
    assert p.leg_force_max == pytest.approx(envelope, rel=1e-9)
    # Masses and the wheel limit: 12.7 kg, 9.5 kg base, 2 x 10 N m less 20 %.
    assert (p.M, p.m_b, p.wheel_torque_max) == (pytest.approx(12.7), pytest.approx(9.5),
                                                pytest.approx(16.0))
    assert p.wheel_radius == WHEEL_RADIUS


def _com_above_axle(plant, L):
    """The whole robot's CoM height above the axle midpoint at the upright pose of
    leg length L (both legs alike, torso level)."""
    instance = nezha_instance(plant)
    context = plant.CreateDefaultContext()
    hip, knee = leg_joint_angles(plant, L)
    for side in ("left", "right"):
        plant.GetJointByName(f"{side}_hip", instance).set_angle(context, hip)
        plant.GetJointByName(f"{side}_knee", instance).set_angle(context, knee)
    axle = np.mean([plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(f"{s}_wheel",
                                                                             instance))
                    .translation()[2] for s in ("left", "right")])
    return plant.CalcCenterOfMassPositionInWorld(context)[2] - axle


@pytest.mark.parametrize("min_leg_length", [0.42, 0.45])
def test_robot_max_apex_is_the_leg_work_under_the_joints_curve(plant, min_leg_length):
    """The energy bound: a crouch to min_leg_length, then the leg's most force
    min(leg_force_max + K (L0 - L), 0.9 x the joints' capacity) less m_b g up
    to L0 (quad of the closed form), gives Ldot at L0 and the apex of the
    whole robot's CoM (Drake's, at the upright poses; its rate with L by a
    central difference)."""
    p = robot_wslip_params(plant, min_leg_length=min_leg_length)
    rule = TakeoffRule(min_leg_length=min_leg_length)

    def excess(L):
        joints = 0.9 * _static_force(*leg_joint_angles(plant, L))
        return min(p.leg_force_max + p.K * (p.L0 - L), joints) - p.m_b * p.g

    work, _ = quad(excess, min_leg_length, p.L0, limit=200, epsabs=1e-6)
    Ld = math.sqrt(2.0 * work / p.m_b)
    th, thd = math.radians(rule.theta_deg), math.radians(rule.thetad_deg_s)
    d = _com_above_axle(plant, p.L0)
    dd = (_com_above_axle(plant, p.L0 + 1e-4) - _com_above_axle(plant, p.L0 - 1e-4)) / 2e-4
    cz = p.wheel_radius + d * math.cos(th)
    czd = dd * Ld * math.cos(th) - d * math.sin(th) * thd
    expected = cz + czd**2 / (2.0 * p.g)
    assert max_apex_height(p, rule) == pytest.approx(expected, abs=2e-4)


# ------------------------------------------------------------------ closed loop


def _jump_config(tg) -> JumpConfig:
    return JumpConfig(takeoff_time=tg.t_end, takeoff_theta_deg=math.degrees(tg.theta),
                      takeoff_thetadot_deg_s=math.degrees(tg.thetad), takeoff_L=tg.L,
                      takeoff_Ldot=tg.Ld, takeoff_v=tg.v)


def test_a_1p25_m_apex_is_beyond_the_robot_leg_force(plant):
    """1.25 m at 1 m/s: the energy bound and the planner both name the leg force."""
    p = robot_wslip_params(plant)  # knots from a crouch to 0.45 m
    rule = TakeoffRule(min_leg_length=0.45)
    with pytest.raises(InfeasibleTargetError) as info:
        takeoff_target(p, 1.25, 1.0, 0.9, rule)
    assert info.value.limit == "leg_force" and "total leg force" in str(info.value)
    assert info.value.max_feasible_apex == pytest.approx(max_apex_height(p, rule), abs=1e-9)
    # The planner, given the target anyway (a rule allowing a crouch to 0.40 m
    # passes the energy bound): the spring-mass QP is infeasible under F_tot.
    tg = takeoff_target(p, 1.25, 1.0, 0.9, TakeoffRule(min_leg_length=0.40))
    s0 = np.array([0.0, p.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
    d = StancePlanner(p, StancePlannerConfig(min_leg_length=0.45)).plan(0.0, s0, tg).diagnostics
    assert not d.success and d.binding_limit == "leg_force" and d.qp_exitflag < 1
    assert "total leg force limit" in d.message


@pytest.fixture(scope="module")
def robot_jump(plant):
    """The highest take-off (1 m/s) the planner's first solve finds feasible, in closed loop."""
    p = robot_wslip_params(plant)
    cfg = StancePlannerConfig(min_leg_length=0.45)
    rule = TakeoffRule(min_leg_length=0.45)
    s0 = np.array([0.0, p.wheel_radius, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
    planner = StancePlanner(p, cfg)
    lo, hi = 1.0, max_apex_height(p, rule)
    assert planner.plan(0.0, s0, takeoff_target(p, lo, 1.0, 0.9, rule)).diagnostics.success
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        ok = planner.plan(0.0, s0, takeoff_target(p, mid, 1.0, 0.9, rule)).diagnostics.success
        lo, hi = (mid, hi) if ok else (lo, mid)
    tg = takeoff_target(p, lo, 1.0, 0.9, rule)
    run = simulate_wslip_jump(s0, 0.9 + 0.7 + 1.6, params=p, jump_config=_jump_config(tg),
                              stance_config=cfg)
    return p, lo, tg, run


def test_robot_jump_reachable_apex_and_limits(robot_jump):
    p, apex, tg, run = robot_jump
    # The reachable apex with the default planner (force margin 0.1, Lddot_TO = 0):
    # well below the energy bound.
    assert 1.0 < apex < 1.1
    assert run.takeoff[0] == pytest.approx(0.9, abs=1e-6)
    s = run.takeoff[1:]
    assert (s[2], s[6], s[3]) == (pytest.approx(tg.L, abs=0.01), pytest.approx(tg.Ld, abs=0.02),
                                  pytest.approx(tg.theta, abs=math.radians(0.5)))
    # The hybrid W-SLIP's own CoM (m_w at the wheel point) peaks at the template's
    # apex of the target state; the target's apex is the robot's CoM (its m_w higher).
    flight = run.modes == WslipMode.FLIGHT
    template = dataclasses.replace(p, wheel_mass_height_knots=[])
    expected = takeoff_apex_height(template, tg.L, tg.Ld, tg.theta, tg.thetad)
    assert expected < apex - 0.005
    assert run.com[flight, 1].max() == pytest.approx(expected, abs=0.01)
    # Every stance sample (take-off and landing) within the total leg force limit
    # and the crouch, the wheel torque limit, and on the ground.
    stance = run.modes == WslipMode.STANCE
    L = run.states[stance, 2]
    total = p.total_leg_force(L, run.inputs[stance, 1])
    assert np.all(np.abs(total) <= p.total_leg_force_limit(L))
    assert L.min() >= 0.45 - 1e-3
    assert np.all(np.abs(run.inputs[stance, 0]) <= p.wheel_torque_max + 1e-9)
    assert np.all(run.ground_forces[stance, 1] >= 0.0)
    # Landed and rolling at the flight's 1 m/s.
    late = run.times >= run.touchdown[0] + 1.5
    assert late.any() and np.all(np.abs(run.states[late, 4] - 1.0) < 0.05)


def test_knots_start_where_the_knees_reach(plant):
    """A crouch limit below the knee stop (JumpConfig allows 0.38 m) gives knots
    from the shortest leg the joint limits reach, not an error."""
    p = robot_wslip_params(plant, min_leg_length=0.38)
    first = p.total_leg_force_knots[0][0]
    assert 0.38 < first <= 0.39
    with pytest.raises(ValueError):
        leg_joint_angles(plant, first - 0.005)
    assert p.wheel_mass_height_knots[0][0] == first
