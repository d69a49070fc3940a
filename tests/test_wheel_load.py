"""WheelLoadEstimator against the plant's own Jacobians: the statics
tau + J^T F = 0 solved with numpy for each leg."""

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from wslip_drake.projection import WheelLoadEstimator
from wslip_drake.station import ACTUATOR_NAMES, make_nezha_station, nezha_instance


def test_wheel_load_is_the_statics_of_the_plants_jacobians():
    plant = make_nezha_station().GetSubsystemByName("plant")
    instance = nezha_instance(plant)
    estimator = WheelLoadEstimator(plant)
    context = estimator.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    torso = plant.GetBodyByName("torso").body_frame()
    rng = np.random.default_rng(5)
    for _ in range(5):
        for side in ("left", "right"):
            plant.GetJointByName(f"{side}_hip", instance).set_angle(
                plant_context, rng.uniform(-1.2, 0.0))
            plant.GetJointByName(f"{side}_knee", instance).set_angle(
                plant_context, rng.uniform(0.6, 2.0))
        u = rng.uniform(-40.0, 40.0, len(ACTUATOR_NAMES))
        estimator.get_plant_state_input_port().FixValue(
            context, plant.GetPositionsAndVelocities(plant_context, instance))
        estimator.get_actuation_input_port().FixValue(context, u)
        expected = 0.0
        for side in ("left", "right"):
            axle = plant.GetBodyByName(f"{side}_wheel").body_frame()
            J = plant.CalcJacobianTranslationalVelocity(
                plant_context, JacobianWrtVariable.kV, axle, np.zeros(3), torso, torso)
            columns = [plant.GetJointByName(f"{side}_{j}").velocity_start()
                       for j in ("hip", "knee")]
            rows = [ACTUATOR_NAMES.index(f"{side}_{j}") for j in ("hip", "knee")]
            F = np.linalg.solve(J[[0, 2]][:, columns].T, -u[rows])
            expected += F[1]
        load = estimator.get_wheel_load_output_port().Eval(context)[0]
        assert abs(load - expected) < 1e-8 * max(1.0, abs(expected))
