"""The Nezha simulation station: MultibodyPlant + SceneGraph + terrain.

:func:`make_nezha_station` returns a Diagram (no Simulator) with the robot of
``models/nezha.urdf`` on a configurable terrain, using a discrete plant with
point contact and the "lagged" contact approximation (SAP with lagged normal
forces: it rolled, turned, climbed a 5 deg slope and absorbed a 15 cm drop
cleanly; pure "sap" made the wheels hop; TAMSI is deprecated).

.. pydrake_system::

    name: nezha_station
    input_ports:
    - actuation
    - applied_spatial_force (optional)
    output_ports:
    - state
    - net_actuation
    - contact_results
    - body_poses
    - body_spatial_velocities
    - body_spatial_accelerations
    - query_object

``actuation`` has 6 entries in the order :data:`ACTUATOR_NAMES`
(left_hip, left_knee, left_wheel, right_hip, right_knee, right_wheel) [N m];
the plant clamps them to the URDF effort limits (60 N m hips/knees, 10 N m
wheels). ``state`` is the robot's plant state (13 positions: floating-base
quaternion wxyz, base xyz, then the six joint angles in actuator order; then
12 velocities: base angular, base translational, six joint rates). The plant
and scene graph are subsystems named ``plant`` and ``scene_graph``.

Terrain (``TerrainConfig.kind``), a profile z = h(x) that is the same for all y:

- ``flat``: the plane z = 0 (a HalfSpace).
- ``slope``: z = 0 for x < start_x, then z = (x - start_x) tan(slope_deg)
  (uphill for a positive angle). Two big boxes: one for the flat part
  (x <= start_x), one posed with ``RotationMatrix.MakeYRotation(-angle)``
  whose top face starts at (start_x, 0, 0). A flat HalfSpace would cut
  through a downhill slope and an inclined HalfSpace would rise above the
  flat part, hence boxes. Uphill, the inclined box also reaches 1 m back
  below the flat box so the kink has no hollow under it.
- ``step``: z = step_height for start_x <= x < start_x + step_length, else 0
  (a negative height is a trench).
- ``gap``: z = 0 except a hole start_x <= x < start_x + gap_width whose floor
  is at z = -gap_depth.
- ``stairs``: stair_count treads of stair_run, each stair_rise above the
  one before, from start_x on; the top of the last one continues.

Every terrain box reaches down to z = -TERRAIN_BOTTOM and spans
|x|, |y| <= TERRAIN_EXTENT. The profile itself: :mod:`wslip_drake.terrain`.
"""

# No ``from __future__ import annotations`` here: pydrake's yaml_load_typed
# reads the config dataclasses' field types, which must not be strings.

import importlib.resources
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    Box,
    HalfSpace,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    ProximityProperties,
    RoleAssign,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Diagram, DiagramBuilder

from wslip_drake.config_loader import ConfigError, bounded
from wslip_drake.config_loader import validate as validate_config
from wslip_drake.terrain import (
    TERRAIN_BOTTOM,
    TERRAIN_EXTENT,
    TerrainConfig,
    terrain_segments,
)

# ---------------------------------------------------------------------------
# Robot constants (models/README.md explains every number).

#: URL of the robot model; the ROS package ``wslip_drake`` is ``models/``.
NEZHA_URL = "package://wslip_drake/nezha.urdf"
#: Model instance name given by the URDF's <robot name>.
MODEL_INSTANCE_NAME = "nezha"
#: Actuators in the order of the ``actuation`` input port.
ACTUATOR_NAMES = (
    "left_hip", "left_knee", "left_wheel", "right_hip", "right_knee", "right_wheel",
)
#: Hip and knee joints (each joint is named like its actuator).
LEG_JOINT_NAMES = ("left_hip", "left_knee", "right_hip", "right_knee")
#: Wheel joints (left, right).
WHEEL_JOINT_NAMES = ("left_wheel", "right_wheel")
#: The floating base (root) link.
BASE_BODY = "torso"
#: Links lumped into the W-SLIP base mass m_b (9.5 kg): torso + thighs.
M_B_BODIES = ("torso", "left_thigh", "right_thigh")
#: Links lumped into the W-SLIP wheel mass m_w (3.2 kg): shanks + wheels.
M_W_BODIES = ("left_shank", "left_wheel", "right_shank", "right_wheel")
#: Wheel links (left, right); each frame's origin is on its axle.
WHEEL_BODIES = ("left_wheel", "right_wheel")
#: Links whose frame origin is on the hip axis (left, right).
THIGH_BODIES = ("left_thigh", "right_thigh")
#: Wheel radius [m] (also the radius of the wheels' collision spheres).
WHEEL_RADIUS = 0.08
#: Thigh length, hip axis to knee axis [m].
THIGH_LENGTH = 0.44
#: Shank length, knee axis to wheel axle [m].
SHANK_LENGTH = 0.44
#: Standing hip angle [rad]: with the knee below, puts the m_b CoM over the
#: axle (theta = 0) with the hip axes 0.71 m above the axle.
STANDING_HIP_ANGLE = -0.6576793354
#: Standing knee angle [rad] (knee bent 72.4 deg).
STANDING_KNEE_ANGLE = 1.2631691305
#: Floating-base (torso origin = hip-axis midpoint) height at the standing
#: angles on flat ground [m] (paper: 0.79 m).
STANDING_BASE_HEIGHT = 0.79
#: Standing joint angles by joint name (wheel angles are free).
STANDING_JOINT_ANGLES = {
    "left_hip": STANDING_HIP_ANGLE,
    "left_knee": STANDING_KNEE_ANGLE,
    "right_hip": STANDING_HIP_ANGLE,
    "right_knee": STANDING_KNEE_ANGLE,
}

CONTACT_APPROXIMATIONS = ("lagged", "similar", "sap", "tamsi")
_TERRAIN_COLOR = np.array([0.55, 0.60, 0.50, 1.0])
_TERRAIN_ALT_COLOR = np.array([0.65, 0.55, 0.45, 1.0])


class _NoDeformableHalfSpaceWarning(logging.Filter):
    """Drops Drake's note that a rigid half space gets no deformable contact:
    the scene has no deformable bodies, so it says nothing to a user."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(
            "Rigid (non-deformable) half spaces are not currently supported for deformable")


logging.getLogger("drake").addFilter(_NoDeformableHalfSpaceWarning())


def models_dir() -> str:
    """The directory of the ``wslip_drake`` ROS package (``models/``)."""
    return str(importlib.resources.files("wslip_drake.models"))


# ---------------------------------------------------------------------------
# Configuration.


@dataclass
class StationConfig:
    """The simulated robot, its terrain and its initial pose."""

    # Discrete plant time step [s].
    time_step: float = bounded(1e-3, 0.0, 0.01, lo_open=True)
    # MultibodyPlant discrete contact approximation: "lagged" (default,
    # measured best here), "similar", "sap" or "tamsi" (deprecated by Drake).
    discrete_contact_approximation: str = "lagged"
    # The ground.
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    # Initial world x of the floating base (torso origin) [m].
    x: float = bounded(0.0, -20.0, 20.0)
    # Initial world y of the floating base [m].
    y: float = bounded(0.0, -20.0, 20.0)
    # Initial heading (yaw of the torso about world z) [rad].
    yaw: float = bounded(0.0, -math.pi, math.pi)
    # Initial hip angle, both legs [rad]; the default stands with theta = 0.
    hip_angle: float = bounded(STANDING_HIP_ANGLE, -2.0, 1.5)
    # Initial knee angle, both legs [rad] (0 = straight leg).
    knee_angle: float = bounded(STANDING_KNEE_ANGLE, 0.0, 2.32)
    # Draw contact forces in Meshcat (only when a Meshcat is given).
    show_contact_forces: bool = False
    # The robot model the station simulates: a package://wslip_drake/ URL (the package is
    # models/) or a file path, with nezha.urdf's link and joint names (docs/design.md).
    model: str = NEZHA_URL

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        model_file = resolve_model(self.model)
        if not model_file.is_file():
            raise ConfigError(
                f"{prefix}model: file not found: {model_file} (give a "
                f"package://wslip_drake/<file> URL or the path of an existing URDF)")
        if self.discrete_contact_approximation not in CONTACT_APPROXIMATIONS:
            raise ConfigError(
                f"{prefix}discrete_contact_approximation: "
                f"{self.discrete_contact_approximation!r} is not one of "
                f"{', '.join(CONTACT_APPROXIMATIONS)}"
            )
        t = self.terrain
        if t.kind == "gap":
            # The wheels are ~2 cm ahead of the base at the standing angles.
            x_wheel = self.x + 0.02 * math.cos(self.yaw)
            if t.start_x <= x_wheel < t.start_x + t.gap_width:
                raise ConfigError(
                    f"{prefix}x: the robot would start over the gap "
                    f"[{t.start_x:g}, {t.start_x + t.gap_width:g}) m "
                    f"({prefix}terrain.start_x, {prefix}terrain.gap_width)"
                )


def sphere_rest_height(config, x: float, radius: float = WHEEL_RADIUS) -> float:
    """Lowest height of a sphere center at world x that does not penetrate the terrain.

    For a flat part this is h(x) + radius; on a slope h(x) + radius / cos(angle);
    near a step edge the sphere rests on the edge's corner.
    """
    best = -math.inf
    for x0, x1, z0, z1 in terrain_segments(config):
        # Segment direction and upward normal in the (x, z) plane.
        dx, dz = x1 - x0, z1 - z0
        length = math.hypot(dx, dz)
        tx, tz = dx / length, dz / length
        nx, nz = -tz, tx
        # Tangent contact: the center is `radius` along the normal from the foot.
        foot_x = x - radius * nx
        if x0 <= foot_x <= x1:
            z_foot = z0 + (z1 - z0) * (foot_x - x0) / dx
            best = max(best, z_foot + radius * nz)
        # Contact with either end point (a corner).
        for ex, ez in ((x0, z0), (x1, z1)):
            if abs(ex - x) <= radius:
                best = max(best, ez + math.sqrt(radius * radius - (ex - x) ** 2))
    return best


def combined_friction(mu1: float, mu2: float) -> float:
    """The Coulomb coefficient Drake uses for a contact between two materials
    of coefficients mu1 and mu2: 2 mu1 mu2 / (mu1 + mu2)."""
    return 2.0 * mu1 * mu2 / (mu1 + mu2)


def wheel_material_friction(effective: float, terrain_friction: float, *,
                            name: str = "wheel_friction") -> float:
    """The wheels' own coefficient mu_w whose combination with the terrain's
    mu_t (:func:`combined_friction`) is ``effective``: mu_w = mu_e mu_t /
    (2 mu_t - mu_e). A ConfigError naming ``name`` unless 0 < mu_e < 2 mu_t."""
    top = min(2.0, 2.0 * terrain_friction)
    if not 0.0 < effective < 2.0 * terrain_friction:
        raise ConfigError(
            f"{name}: {effective:g} cannot be reached with the terrain's friction "
            f"{terrain_friction:g} (Drake combines 2 mu1 mu2 / (mu1 + mu2) < 2 x "
            f"{terrain_friction:g}); allowed range (0, {top:g})")
    return effective * terrain_friction / (2.0 * terrain_friction - effective)


def set_body_friction(plant, scene_graph, body, friction: float) -> None:
    """Replace the Coulomb coefficient (static = dynamic) of ``body``'s
    collision geometries (before Finalize), keeping their other proximity
    properties."""
    inspector = scene_graph.model_inspector()
    for geometry_id in plant.GetCollisionGeometriesForBody(body):
        props = ProximityProperties(inspector.GetProximityProperties(geometry_id))
        props.UpdateProperty("material", "coulomb_friction", CoulombFriction(friction, friction))
        scene_graph.AssignRole(plant.get_source_id(), geometry_id, props, RoleAssign.kReplace)


def _terrain_properties(friction: float) -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(friction, friction), properties=props)
    return props


def add_terrain(plant, config, *, half_space: bool = True) -> None:
    """Registers the terrain of ``config`` (Terrain- or StationConfig) on the world body.

    ``half_space=False`` makes flat ground a box like the other kinds' pieces
    (SceneGraph computes no signed distance between a capsule and a half space).
    """
    t = getattr(config, "terrain", config)
    world = plant.world_body()
    props = _terrain_properties(t.friction)
    pieces = []  # (name, X_WG, shape, color)
    if t.kind == "flat" and half_space:
        pieces.append(("ground", RigidTransform(), HalfSpace(), _TERRAIN_COLOR))
    else:
        segments = terrain_segments(t)
        for i, (x0, x1, z0, z1) in enumerate(segments):
            color = _TERRAIN_COLOR if i % 2 == 0 else _TERRAIN_ALT_COLOR
            if z0 == z1:
                height = z0 + TERRAIN_BOTTOM
                pieces.append((
                    f"ground_{i}",
                    RigidTransform([0.5 * (x0 + x1), 0.0, z0 - 0.5 * height]),
                    Box(x1 - x0, 2 * TERRAIN_EXTENT, height),
                    color,
                ))
                continue
            # The inclined part: a box in a frame S at (x0, 0, z0), rotated so
            # that S's x axis runs up the slope and its top face is z_S = 0.
            angle = math.atan2(z1 - z0, x1 - x0)
            back = 1.0 if angle > 0 else 0.0  # reach under the flat part uphill
            length = math.hypot(x1 - x0, z1 - z0) + back
            R_WS = RotationMatrix.MakeYRotation(-angle)
            X_WS = RigidTransform(R_WS, [x0, 0.0, z0])
            X_SG = RigidTransform([0.5 * length - back, 0.0, -0.5 * TERRAIN_BOTTOM])
            pieces.append((
                f"ground_{i}", X_WS @ X_SG,
                Box(length, 2 * TERRAIN_EXTENT, TERRAIN_BOTTOM), color,
            ))
    for name, X_WG, shape, color in pieces:
        plant.RegisterCollisionGeometry(world, X_WG, shape, f"terrain_{name}", props)
        if isinstance(shape, HalfSpace):
            # Meshcat draws no half space: show the plane as a thin slab whose
            # top face is z = 0 (contact still uses the exact half space).
            X_WG = RigidTransform([0.0, 0.0, -0.01])
            shape = Box(2 * TERRAIN_EXTENT, 2 * TERRAIN_EXTENT, 0.02)
        plant.RegisterVisualGeometry(world, X_WG, shape, f"terrain_{name}_visual", color)


# ---------------------------------------------------------------------------
# Robot.


def resolve_model(model: str) -> Path:
    """The file of a ``package://wslip_drake/...`` URL, or ``model`` as a path."""
    prefix = "package://wslip_drake/"
    if model.startswith(prefix):
        return Path(models_dir()) / model[len(prefix):]
    return Path(model.removeprefix("file://")).expanduser()


def add_nezha(plant, parser: Parser | None = None, model: str = NEZHA_URL) -> ModelInstanceIndex:
    """Parses ``model`` (default ``models/nezha.urdf``) into ``plant`` (before Finalize).

    Also sets the default joint angles to the standing angles and the default
    floating-base pose to standing on flat ground at the origin, so a default
    context stands (on z = 0).
    """
    if parser is None:
        parser = Parser(plant)
    package_map = parser.package_map()
    if not package_map.Contains("wslip_drake"):
        package_map.Add("wslip_drake", models_dir())
    if model.startswith("package://"):
        (instance,) = parser.AddModels(url=model)
    else:
        (instance,) = parser.AddModels(file_name=str(resolve_model(model)))
    for name, angle in STANDING_JOINT_ANGLES.items():
        plant.GetJointByName(name, instance).set_default_angle(angle)
    plant.SetDefaultFloatingBaseBodyPose(
        plant.GetBodyByName(BASE_BODY, instance),
        RigidTransform([0.0, 0.0, STANDING_BASE_HEIGHT]),
    )
    return instance


def nezha_instance(plant) -> ModelInstanceIndex:
    """The robot's model instance in ``plant``."""
    return plant.GetModelInstanceByName(MODEL_INSTANCE_NAME)


def standing_positions(plant, config: StationConfig | None = None) -> np.ndarray:
    """The plant positions q0 (all instances) standing as in ``config``.

    The torso is upright at (x, y) with heading yaw, both legs at
    (hip_angle, knee_angle), and the base height is chosen from the
    kinematics so that the lower wheel sphere just touches the terrain
    (:func:`sphere_rest_height`); both touch when the terrain is the same
    under both wheels. On flat ground at the standing angles the base is
    0.79 m high.
    """
    config = config or StationConfig()
    instance = nezha_instance(plant)
    context = plant.CreateDefaultContext()
    for name in LEG_JOINT_NAMES:
        angle = config.hip_angle if name.endswith("hip") else config.knee_angle
        plant.GetJointByName(name, instance).set_angle(context, angle)
    base = plant.GetBodyByName(BASE_BODY, instance)
    R_WB = RotationMatrix.MakeZRotation(config.yaw)
    plant.SetFreeBodyPose(context, base, RigidTransform(R_WB, [config.x, config.y, 0.0]))
    lift = -math.inf
    for name in WHEEL_BODIES:
        p = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(name, instance)).translation()
        lift = max(lift, sphere_rest_height(config, p[0], WHEEL_RADIUS) - p[2])
    plant.SetFreeBodyPose(context, base, RigidTransform(R_WB, [config.x, config.y, lift]))
    return plant.GetPositions(context)


def make_nezha_station(config: StationConfig | None = None, *, meshcat=None,
                       wheel_friction: float | None = None) -> Diagram:
    """Builds the station Diagram (see the module docstring for its ports).

    The default context stands as in ``config`` (:func:`standing_positions`).
    With a ``meshcat``, adds a MeshcatVisualizer, and a ContactVisualizer
    when ``config.show_contact_forces``. With a ``wheel_friction``, the
    wheels' collision material is set so that the wheel-terrain contact's
    coefficient is that value (:func:`wheel_material_friction`; the URDF's is
    1.0, and so is the terrain's by default).
    """
    config = config or StationConfig()
    validate_config(config)
    builder = DiagramBuilder()
    plant_config = MultibodyPlantConfig(
        time_step=config.time_step,
        discrete_contact_approximation=config.discrete_contact_approximation,
        contact_model="point",
        # The plant's step is a discrete update (not the unrestricted one of
        # sampled output ports), so every 500 Hz system acts on the same
        # sample x(t_k) and the projection is computed once per tick; a
        # torque computed at t_k acts from the step at t_k + 1 ms.
        use_sampled_output_ports=False,
    )
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    instance = add_nezha(plant, model=config.model)
    add_terrain(plant, config.terrain)
    if wheel_friction is not None:
        mu = wheel_material_friction(wheel_friction, config.terrain.friction)
        for name in WHEEL_BODIES:
            set_body_friction(plant, scene_graph, plant.GetBodyByName(name, instance), mu)
    plant.Finalize()
    plant.SetDefaultPositions(standing_positions(plant, config))

    builder.ExportInput(plant.get_actuation_input_port(instance), "actuation")
    builder.ExportInput(plant.get_applied_spatial_force_input_port(), "applied_spatial_force")
    builder.ExportOutput(plant.get_state_output_port(instance), "state")
    builder.ExportOutput(plant.get_net_actuation_output_port(instance), "net_actuation")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(plant.get_body_spatial_velocities_output_port(),
                         "body_spatial_velocities")
    builder.ExportOutput(plant.get_body_spatial_accelerations_output_port(),
                         "body_spatial_accelerations")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, MeshcatVisualizerParams())
        if config.show_contact_forces:
            ContactVisualizer.AddToBuilder(
                builder, plant, meshcat, ContactVisualizerParams(newtons_per_meter=200.0)
            )
    diagram = builder.Build()
    diagram.set_name("nezha_station")
    return diagram
