"""The terrain: a ground profile z = h(x), the same for all y (kinds flat,
slope, step, gap and stairs; :class:`TerrainConfig`), as straight segments
(:func:`terrain_segments`), its edges (:func:`terrain_edges`) and its summary
(:func:`terrain_summary`). One formula for its height and slope
(:func:`profile_height`, :func:`profile_slope`, compiled), which the
compiled state projection calls on the segments and Python code through
:func:`terrain_height` and :func:`terrain_slope`. The station builds the
matching collision geometry (``station.add_terrain``).
"""

# No ``from __future__ import annotations`` here: pydrake's yaml_load_typed
# reads the config dataclasses' field types, which must not be strings.

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from wslip_drake.compiled import FLOAT, MATRIX
from wslip_drake.config_loader import ConfigError, bounded

#: Terrain extent: the boxes span |x|, |y| <= TERRAIN_EXTENT and reach down
#: to z = -TERRAIN_BOTTOM.
TERRAIN_EXTENT = 50.0
TERRAIN_BOTTOM = 20.0
TERRAIN_KINDS = ("flat", "slope", "step", "gap", "stairs")


@njit(FLOAT(MATRIX, FLOAT), cache=True)
def profile_height(segments, x):
    """h(x) on the profile's segments (n, 4) of (x0, x1, z0, z1): at a step or
    gap edge the segment to the right (larger x) counts. Compiled (numba)."""
    for i in range(segments.shape[0]):
        x0, x1, z0, z1 = segments[i, 0], segments[i, 1], segments[i, 2], segments[i, 3]
        if x < x1:
            if x1 == x0:
                return z0
            return z0 + (z1 - z0) * (max(x, x0) - x0) / (x1 - x0)
    return segments[segments.shape[0] - 1, 3]


@njit(FLOAT(MATRIX, FLOAT), cache=True)
def profile_slope(segments, x):
    """dh/dx on the profile's segments (n, 4). Compiled (numba)."""
    for i in range(segments.shape[0]):
        x0, x1, z0, z1 = segments[i, 0], segments[i, 1], segments[i, 2], segments[i, 3]
        if x < x1:
            return (z1 - z0) / (x1 - x0)
    return 0.0


@dataclass
class TerrainConfig:
    """The ground profile z = h(x); see the module docstring."""

    # One of "flat", "slope", "step", "gap", "stairs".
    kind: str = "flat"
    # Slope angle [deg], positive uphill along +x (kind "slope").
    slope_deg: float = bounded(5.0, -30.0, 30.0)
    # World x [m] where the slope, step, gap or the first stair begins.
    start_x: float = bounded(1.0, -20.0, 20.0)
    # Step height [m] (kind "step"); negative for a trench.
    step_height: float = bounded(0.1, -0.5, 0.5)
    # Step length along x [m] (kind "step"); the ground is back at z = 0 after it.
    step_length: float = bounded(20.0, 0.0, 25.0, lo_open=True)
    # Gap width along x [m] (kind "gap").
    gap_width: float = bounded(0.3, 0.0, 5.0, lo_open=True)
    # Depth of the gap's floor below the ground [m] (kind "gap").
    gap_depth: float = bounded(1.0, 0.2, 10.0)
    # Number of stairs (kind "stairs"); the top of the last one continues.
    stair_count: int = bounded(3, 1, 20)
    # Height of each stair's riser [m] (kind "stairs"); negative: stairs down.
    stair_rise: float = bounded(0.2, -0.5, 0.5)
    # Length of each stair's tread along x [m] (kind "stairs").
    stair_run: float = bounded(1.5, 0.0, 10.0, lo_open=True)
    # Coulomb friction coefficient of the terrain (the robot's is 1.0; Drake
    # combines the two as 2 mu1 mu2 / (mu1 + mu2)).
    friction: float = bounded(1.0, 0.0, 5.0, lo_open=True)

    def validate(self, path: str = "") -> None:
        """Cross-field checks; errors name ``path.field``."""
        prefix = f"{path}." if path else ""
        if self.kind not in TERRAIN_KINDS:
            raise ConfigError(
                f"{prefix}kind: {self.kind!r} is not one of {', '.join(TERRAIN_KINDS)}"
            )
        if self.kind == "slope" and self.slope_deg == 0.0:
            raise ConfigError(f"{prefix}slope_deg: a slope needs a nonzero angle (or kind: flat)")
        if self.kind == "step" and self.step_height == 0.0:
            raise ConfigError(f"{prefix}step_height: a step needs a nonzero height (or kind: flat)")
        if self.kind == "stairs" and self.stair_rise == 0.0:
            raise ConfigError(f"{prefix}stair_rise: stairs need a nonzero rise (or kind: flat)")



def _terrain_of(config) -> TerrainConfig:
    return getattr(config, "terrain", config)  # a StationConfig's, or the TerrainConfig


def terrain_segments(config) -> list[tuple[float, float, float, float]]:
    """The ground profile as straight segments (x0, x1, z0, z1), ordered in x.

    Consecutive segments share their x ends; a jump in z between them is a
    vertical wall. ``config`` is a TerrainConfig or a StationConfig.
    """
    t = _terrain_of(config)
    far = TERRAIN_EXTENT
    s = t.start_x
    if t.kind == "flat":
        return [(-far, far, 0.0, 0.0)]
    if t.kind == "slope":
        x_end = far
        return [(-far, s, 0.0, 0.0),
                (s, x_end, 0.0, (x_end - s) * math.tan(math.radians(t.slope_deg)))]
    if t.kind == "step":
        e = s + t.step_length
        h = t.step_height
        return [(-far, s, 0.0, 0.0), (s, e, h, h), (e, far, 0.0, 0.0)]
    if t.kind == "gap":
        e = s + t.gap_width
        d = -t.gap_depth
        return [(-far, s, 0.0, 0.0), (s, e, d, d), (e, far, 0.0, 0.0)]
    if t.kind == "stairs":
        segments, x = [(-far, s, 0.0, 0.0)], s
        for k in range(1, t.stair_count + 1):
            end = x + t.stair_run if k < t.stair_count else far
            segments.append((x, end, k * t.stair_rise, k * t.stair_rise))
            x = end
        return segments
    raise ConfigError(f"terrain.kind: {t.kind!r} is not one of {', '.join(TERRAIN_KINDS)}")


def terrain_profile(config) -> list[list[float]]:
    """The piecewise-constant profile [[x, z], ...]: the ground is z from x
    on (0 before the first x). Empty for flat ground and for a slope (whose
    inclined part is not piecewise constant; see :func:`terrain_summary`)."""
    t = _terrain_of(config)
    if t.kind in ("flat", "slope"):
        return []
    return [[x0, z0] for x0, _, z0, _ in terrain_segments(t)[1:]]


def terrain_summary(config) -> dict:
    """``summary.json``'s ``terrain``: kind, profile (:func:`terrain_profile`)
    and, for a slope, its angle [deg] and start x [m]."""
    t = _terrain_of(config)
    out = dict(kind=t.kind, profile=terrain_profile(t))
    if t.kind == "slope":
        out.update(slope_deg=t.slope_deg, start_x_m=t.start_x)
    return out


def terrain_edges(config) -> list[tuple[float, float, float]]:
    """The vertical faces of the profile as (x, z_low, z_high), ordered in x:
    each face's top corner is (x, z_high). None for flat ground or a slope."""
    edges = []
    segments = terrain_segments(config)
    for (_, x1, _, z_a), (_, _, z_b, _) in zip(segments[:-1], segments[1:], strict=True):
        if z_a != z_b:
            edges.append((x1, min(z_a, z_b), max(z_a, z_b)))
    return edges


def terrain_goal_x(config) -> float:
    """World x [m] the wheels must end beyond to have crossed the terrain's
    obstacle: a step's near edge, a gap's far edge, the last stair's riser;
    NaN for flat ground and a slope (nothing to cross)."""
    t = _terrain_of(config)
    edges = terrain_edges(t)
    if t.kind == "step":
        return edges[0][0]
    if t.kind in ("gap", "stairs"):
        return edges[1][0] if t.kind == "gap" else edges[-1][0]
    return math.nan


def terrain_height(config, x: float) -> float:
    """Ground height h(x) [m] at world x (same for all y).

    ``config`` is a TerrainConfig or a StationConfig. At a step or gap edge
    the segment to the right (larger x) counts. Inside a gap this is the
    gap's floor, -gap_depth.
    """
    return profile_height(segments_array(config), float(x))


def terrain_slope(config, x: float) -> float:
    """dh/dx at world x (0 on flat parts, tan(slope) on a slope)."""
    return profile_slope(segments_array(config), float(x))


def segments_array(config) -> np.ndarray:
    """:func:`terrain_segments` as an (n, 4) array."""
    return np.array(terrain_segments(config), dtype=float)
