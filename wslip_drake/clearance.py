"""How close the simulated robot came to the terrain: :class:`TerrainClearance`.

The least distance, over logged plant positions, between the robot's
collision geometry and the terrain's: for every part but the wheels, the
signed distance SceneGraph computes to any terrain geometry; for the wheels
(whose job is to touch the ground) the distance of the wheel sphere to the
terrain's edges (:func:`~wslip_drake.terrain.terrain_edges`: each vertical
face and its top corner, in the sagittal x-z plane).
"""

import math

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from wslip_drake.silhouette import point_face_distance
from wslip_drake.station import WHEEL_BODIES, WHEEL_RADIUS, add_nezha, add_terrain, nezha_instance
from wslip_drake.terrain import terrain_edges


class TerrainClearance:
    """The robot and the terrain of a station config, for clearance queries."""

    def __init__(self, station_config):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        add_nezha(plant, model=station_config.model)
        add_terrain(plant, station_config.terrain, half_space=False)
        plant.Finalize()
        self._diagram = builder.Build()
        self._plant, self._scene_graph = plant, scene_graph
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = plant.GetMyContextFromRoot(self._context)
        self._sg_context = scene_graph.GetMyContextFromRoot(self._context)
        instance = nezha_instance(plant)
        inspector = scene_graph.model_inspector()
        self._wheels = [plant.GetBodyByName(name, instance) for name in WHEEL_BODIES]
        wheel_frames = {plant.GetBodyFrameIdOrThrow(b.index()) for b in self._wheels}
        world = inspector.world_frame_id()
        self._robot_not_wheel = {
            g for g in inspector.GetAllGeometryIds()
            if inspector.GetFrameId(g) not in wheel_frames and inspector.GetFrameId(g) != world}
        self._terrain = {g for g in inspector.GetAllGeometryIds()
                         if inspector.GetFrameId(g) == world}
        self._edges = terrain_edges(station_config)
        self._nq = plant.num_positions()

    def at(self, q) -> tuple[float, float]:
        """(least body-terrain distance, least wheel-edge distance) [m] at
        positions ``q`` (the wheel's is inf without edges)."""
        self._plant.SetPositions(self._plant_context, q[: self._nq])
        query = self._scene_graph.get_query_output_port().Eval(self._sg_context)
        body = math.inf
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(2.0):
            a, b = pair.id_A, pair.id_B
            if (a in self._robot_not_wheel and b in self._terrain) or (
                    b in self._robot_not_wheel and a in self._terrain):
                body = min(body, pair.distance)
        wheel = math.inf
        centres = np.array([
            self._plant.EvalBodyPoseInWorld(self._plant_context, w).translation()[[0, 2]]
            for w in self._wheels])
        for x, z_low, z_high in self._edges:
            d = point_face_distance(centres, np.array([x]), z_low, z_high)
            wheel = min(wheel, float(d.min()) - WHEEL_RADIUS)
        return body, wheel

    def least(self, q_samples: np.ndarray) -> float:
        """The least of :meth:`at` over the columns of ``q_samples`` [m]
        (NaN for no samples; 2 m caps what is reported for far terrain)."""
        if q_samples.shape[1] == 0:
            return math.nan
        least = min(min(self.at(q_samples[:, k])) for k in range(q_samples.shape[1]))
        return min(least, 2.0)
