"""The robot's side view for planning over edges: :class:`Silhouette`.

A W-SLIP state (axle x, axle height z, leg length L, leg angle theta) places
the robot's wheels, shanks and thighs in the sagittal x-z plane: the legs'
shape at leg length L is the plant's symmetric pose (knee angle k, hip
angle -k/2, torso upright) with that L, tabulated over k and expressed in
the *leg frame* (origin at the axle, z axis towards the m_b CoM); theta
rotates that frame. Each part is a disc (the wheel) or a capsule (the
collision capsules of thighs and shanks, from the model's geometry). This is
what the terrain planner checks against an edge; the simulated clearance
(:mod:`wslip_drake.clearance`) uses the full 3-D geometry instead.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Capsule, Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from wslip_drake.station import (
    BASE_BODY,
    M_B_BODIES,
    NEZHA_URL,
    WHEEL_RADIUS,
    add_nezha,
    nezha_instance,
)

#: The bodies whose collision capsules the silhouette holds (one leg: both
#: legs have the same side view).
CAPSULE_BODIES = ("left_thigh", "left_shank")


@dataclass(frozen=True)
class SilhouetteParts:
    """The parts at some states: each (n, 2) array is an x-z point per state."""

    # Wheel (axle) centres and the wheel radius [m].
    wheel: np.ndarray
    wheel_radius: float
    # Capsules: (end a, end b, radius) per capsule.
    capsules: tuple


def point_face_distance(p, x_face, z_low, z_high):
    """Distances (n, m) from points p (n, 2) to the faces x = x_face (m,), z in [z_low, z_high]."""
    dz = np.clip(p[:, 1], z_low, z_high) - p[:, 1]
    return np.hypot(p[:, 0, None] - x_face[None, :], dz[:, None])


def _segment_face_distance(a, b, x_face, z_low, z_high):
    """Least distances (n, m) between segments a-b (n, 2) and the vertical
    faces x = x_face (m,), z in [z_low, z_high]; 0 where they cross."""
    # The segment ends to the face, and the face's ends (corners) to the segment.
    d = np.minimum(point_face_distance(a, x_face, z_low, z_high),
                   point_face_distance(b, x_face, z_low, z_high))
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)[:, None]
    for z in (z_low, z_high):
        rel_x = x_face[None, :] - a[:, 0, None]  # corner - a, per face
        rel_z = (z - a[:, 1])[:, None]
        t = np.clip((rel_x * ab[:, 0, None] + rel_z * ab[:, 1, None]) / length2, 0.0, 1.0)
        d = np.minimum(d, np.hypot(rel_x - t * ab[:, 0, None], rel_z - t * ab[:, 1, None]))
    # Crossing: the ends on either side of the face line, at a height on the face.
    side_a = a[:, 0, None] - x_face[None, :]
    side_b = b[:, 0, None] - x_face[None, :]
    crosses = side_a * side_b < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -side_a / (side_b - side_a)
    z = a[:, 1, None] + t * ab[:, 1, None]
    d[crosses & (z >= z_low) & (z <= z_high)] = 0.0
    return d


def _leg_frame_row(plant, context, body, capsules) -> list[float]:
    """[L, then (x, z) in the leg frame of each capsule end] at the plant's pose."""
    def world(name, p=(0.0, 0.0, 0.0)):
        return plant.EvalBodyPoseInWorld(context, body(name)) @ np.asarray(p, dtype=float)

    masses = [body(n).get_mass(context) for n in M_B_BODIES]
    com = sum(m * world(n, body(n).CalcCenterOfMassInBodyFrame(context))
              for m, n in zip(masses, M_B_BODIES, strict=True)) / sum(masses)
    axle = 0.5 * (world("left_wheel") + world("right_wheel"))
    leg = com - axle
    L = math.hypot(leg[0], leg[2])
    ez = np.array([leg[0], leg[2]]) / L  # the leg frame's z axis in x-z
    ex = np.array([ez[1], -ez[0]])
    row = [L]
    for name, ends, _ in capsules:
        for e in ends:
            p = world(name, e)
            d = np.array([p[0] - axle[0], p[2] - axle[2]])
            row += [float(d @ ex), float(d @ ez)]
    return row


class Silhouette:
    """The robot's wheels, shanks and thighs in the x-z plane from W-SLIP states."""

    def __init__(self, model: str = NEZHA_URL, knee_angles=None):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        add_nezha(plant, model=model)
        plant.Finalize()
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        pc = plant.GetMyContextFromRoot(context)
        instance = nezha_instance(plant)
        inspector = scene_graph.model_inspector()

        def body(name):
            return plant.GetBodyByName(name, instance)

        # The capsules, as segments in their body frames.
        capsules = []
        for name in CAPSULE_BODIES:
            frame = plant.GetBodyFrameIdOrThrow(body(name).index())
            for g in inspector.GetGeometries(frame, Role.kProximity):
                shape = inspector.GetShape(g)
                if isinstance(shape, Capsule):
                    X_BG = inspector.GetPoseInFrame(g)
                    half = 0.5 * shape.length()
                    ends = [X_BG @ np.array([0.0, 0.0, s]) for s in (-half, half)]
                    capsules.append((name, ends, shape.radius()))
        self._capsule_radii = tuple(r for _, _, r in capsules)
        hip, knee = (plant.GetJointByName(n, instance) for n in ("left_hip", "left_knee"))
        others = [plant.GetJointByName(n, instance) for n in ("right_hip", "right_knee")]
        torso = body(BASE_BODY)
        ks = np.linspace(0.3, 2.6, 47) if knee_angles is None else np.asarray(knee_angles)
        rows = []
        for k in ks:
            for j, angle in ((hip, -0.5 * k), (knee, k), (others[0], -0.5 * k), (others[1], k)):
                j.set_angle(pc, angle)
            plant.SetFreeBodyPose(pc, torso, RigidTransform())
            rows.append(_leg_frame_row(plant, pc, body, capsules))
        table = np.array(rows)
        order = np.argsort(table[:, 0])
        self._table = table[order]
        self.wheel_radius = WHEEL_RADIUS
        self.leg_length_range = (float(self._table[0, 0]), float(self._table[-1, 0]))

    def parts(self, states) -> SilhouetteParts:
        """The parts at W-SLIP states (n, >= 4) of (x, z, L, theta, ...)."""
        s = np.atleast_2d(np.asarray(states, dtype=float))
        x, z, L, th = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        cols = [np.interp(L, self._table[:, 0], self._table[:, j])
                for j in range(1, self._table.shape[1])]
        c, sn = np.cos(th), np.sin(th)

        def world(px, pz):  # leg frame -> world x-z (z axis at angle theta from vertical)
            return np.column_stack([x + px * c + pz * sn, z - px * sn + pz * c])

        capsules = []
        for i, r in enumerate(self._capsule_radii):
            a = world(cols[4 * i], cols[4 * i + 1])
            b = world(cols[4 * i + 2], cols[4 * i + 3])
            capsules.append((a, b, r))
        return SilhouetteParts(wheel=np.column_stack([x, z]), wheel_radius=self.wheel_radius,
                               capsules=tuple(capsules))

    @staticmethod
    def face_clearance(parts: SilhouetteParts, x_face, z_low: float, z_high: float,
                       high_side: float) -> tuple[np.ndarray, np.ndarray]:
        """(wheel, leg) distance [m] per state to a vertical face x = x_face,
        z in [z_low, z_high] (its top corner included), the higher ground on
        the ``high_side`` (+1: x > x_face, -1: below); negative: a part
        overlaps the face or is inside the higher ground's block. For an
        array of faces ``x_face`` (m,), arrays (n, m); for one, (n,)."""
        faces = np.atleast_1d(np.asarray(x_face, dtype=float))

        def inside(p):
            return (((p[:, 0, None] - faces[None, :]) * high_side > 0.0)
                    & (p[:, 1] < z_high)[:, None])

        w = parts.wheel
        wheel = point_face_distance(w, faces, z_low, z_high) - parts.wheel_radius
        wheel[inside(w) & (w[:, 1] < z_high - 1e-9)[:, None]] = -parts.wheel_radius
        leg = np.full(wheel.shape, np.inf)
        for a, b, r in parts.capsules:
            d = _segment_face_distance(a, b, faces, z_low, z_high) - r
            d[inside(a) | inside(b)] = -r
            leg = np.minimum(leg, d)
        if np.ndim(x_face) == 0:
            return wheel[:, 0], leg[:, 0]
        return wheel, leg
