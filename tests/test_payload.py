"""The payload estimate: the torso's mass weighed by the wheel load before a jump."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from wslip_drake.config import JumpConfig
from wslip_drake.config_loader import load_config
from wslip_drake.diagrams import make_stance_control_diagram
from wslip_drake.payload import PayloadEstimator, PayloadEstimatorConfig, nominal_standing_load
from wslip_drake.perturbations import apply_plant_perturbations
from wslip_drake.projection import WheelLoadEstimator
from wslip_drake.scenarios.jump import make_jump_diagram
from wslip_drake.station import make_nezha_station

G = 9.81


@pytest.fixture(scope="module")
def plant():
    return make_nezha_station().GetSubsystemByName("plant")


def test_estimate_is_the_extra_load_over_g_held_after_the_window(plant):
    """Nominal until the window ends, then m_nominal + (mean load - nominal
    load) / g, held; by hand."""
    config = PayloadEstimatorConfig(window=0.2)
    estimator = PayloadEstimator(plant, config, t_end=0.5, nominal_load=90.0)
    context = estimator.CreateDefaultContext()
    simulator = Simulator(estimator, context)
    nominal = estimator.nominal_mass
    for t, load in ((0.25, 50.0), (0.35, 110.0), (0.45, 112.0), (0.6, 10.0), (1.0, 10.0)):
        estimator.get_wheel_load_input_port().FixValue(context, [load])
        simulator.AdvanceTo(t)
    mass = estimator.get_torso_mass_output_port().Eval(context)[0]
    # The window's 2 ms ticks in [0.3, 0.5) read the load fixed before the
    # AdvanceTo that reaches them: 110 N until 0.35, 112 N until 0.45, 10 N.
    ticks = np.arange(0.3, 0.5 - 1e-9, 0.002)
    loads = np.where(ticks < 0.35 - 1e-9, 110.0, np.where(ticks < 0.45 - 1e-9, 112.0, 10.0))
    assert mass == pytest.approx(nominal + (loads.mean() - 90.0) / G, rel=1e-6)
    assert mass == estimator.estimate(loads.mean())


def test_window_ending_at_the_switchers_jump_start_is_the_scheduled_one(plant):
    """Without t_end the window ends at the jump start read from the
    switcher's event_times: the same estimate as a window scheduled to end then."""
    config = PayloadEstimatorConfig(window=0.2)
    loads = {0.25: 50.0, 0.35: 110.0, 0.45: 112.0, 0.5: 10.0, 0.6: 10.0, 1.0: 10.0}
    masses = []
    for t_end in (0.5, None):
        estimator = PayloadEstimator(plant, config, t_end=t_end, nominal_load=90.0)
        context = estimator.CreateDefaultContext()
        simulator = Simulator(estimator, context)
        for t, load in loads.items():
            estimator.get_wheel_load_input_port().FixValue(context, [load])
            # The switcher records the jump start 0.5 s from its tick at 0.5 s on.
            estimator.get_event_times_input_port().FixValue(
                context, [0.5 if t > 0.5 else np.nan, np.nan, np.nan])
            simulator.AdvanceTo(t)
        masses.append(estimator.get_torso_mass_output_port().Eval(context)[0])
    assert masses[1] == pytest.approx(masses[0], rel=1e-12)
    assert masses[0] != pytest.approx(estimator.nominal_mass, rel=1e-3)


def test_nominal_standing_load_is_what_the_balancing_robot_reads(plant):
    """Independent: the robot balancing still in closed loop (the stance
    controllers) reads, through the wheel load estimator, the static model's
    value within 1 N."""
    diagram = make_stance_control_diagram()
    builder_plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    estimator = WheelLoadEstimator(builder_plant)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    ectx = estimator.CreateDefaultContext()
    readings = []
    for t in np.arange(1.0, 1.5, 0.01):
        simulator.AdvanceTo(t)
        estimator.get_plant_state_input_port().FixValue(
            ectx, diagram.GetOutputPort("state").Eval(context))
        estimator.get_actuation_input_port().FixValue(
            ectx, diagram.GetOutputPort("actuation").Eval(context))
        readings.append(estimator.get_wheel_load_output_port().Eval(ectx)[0])
    assert np.mean(readings) == pytest.approx(nominal_standing_load(plant), abs=1.0)


@pytest.mark.parametrize("scale", [0.7, 1.3])
def test_the_jump_weighs_the_simulated_torso(scale):
    """In the jump diagram the estimate at the jump start is the simulated
    (perturbed) torso mass within 2 %."""
    config = load_config(JumpConfig, text=f"perturbations: {{torso_mass_scale: {scale}}}")
    diagram = make_jump_diagram(config).diagram
    simulator = Simulator(diagram)
    apply_plant_perturbations(diagram, simulator.get_mutable_context(), config.perturbations)
    simulator.AdvanceTo(config.switcher.jump_start_time + 0.01)
    estimator = diagram.GetSubsystemByName("payload_estimator")
    mass = estimator.get_torso_mass_output_port().Eval(
        estimator.GetMyContextFromRoot(simulator.get_context()))[0]
    assert mass == pytest.approx(scale * estimator.nominal_mass, rel=0.02)
