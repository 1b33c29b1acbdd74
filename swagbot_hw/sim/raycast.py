"""Ray casting against the simulated world: terrain, static obstacles and the crowd.

`WorldCaster` is a `drivers.vlp16_device.RayCaster`: the device model hands it rays in the
base frame (the sensor extrinsic already applied), it moves them into the world with the
robot's pose at that moment and returns the range to the nearest surface and its
reflectivity. Numpy, vectorised over rays, but for the terrain march: compiled with numba,
one scalar loop per ray, outside the GIL (`terrain_march.py`; figures in `BENCHMARKS.md`).

Method (details and accuracy in `docs/terrain.md`):

- **Terrain.** The ray is clipped to the slab between the terrain's lowest and highest
  points, then marched with Lipschitz steps: the height gap f(t) = z(t) − h(x(t), y(t))
  cannot shrink faster than K = tan(max slope)·|d_xy| − d_z per metre of ray, so a step of
  f/K never passes the first crossing (K from the steepest slope of the whole map, or of
  the 8 m tiles around the ray, whichever allows the longer step). Near the ground the
  step is floored at a minimum chosen so that no crest rising more than `max_skipped_m`
  above the ray is stepped over;
  a crossing found by such a step is bisected down to a bracket of `bracket_m` and ended by
  linear interpolation. Rays that climb faster than the steepest slope never hit.
- **Obstacles and agents.** Vertical cylinders and yawed boxes, intersected analytically.
  Only the rays whose bearing falls within an object's angular extent (seen from the rays'
  common origin) are tested, found by binary search in the bearing-sorted rays; objects
  beyond the maximum range are dropped. Terrain marching stops at the nearest object hit.

Not modelled: beam divergence, partial returns, intensity physics (reflectivity is a code per
kind of surface), occlusion within one firing by the robot's own body.
"""

from __future__ import annotations

import enum
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from swagbot_hw.sim.terrain import (
    REFLECTIVITY_AGENT,
    Heightmap,
    Solids,
    TerrainMap,
    standing_cylinders,
)
from swagbot_hw.sim.terrain_march import march

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

#: The VLP-16's rated range (m): returns beyond it are lost.
MAX_RANGE_M = 100.0
#: Rays whose horizontal component is below this have no usable bearing (near vertical):
#: they are tested against every object.
_STEEP_DXY = 0.2
#: Hits nearer than this are the ray's own origin, not a surface (m).
_MIN_HIT_M = 1e-6


class HitKind(enum.IntEnum):
    """What a ray hit."""

    NONE = 0
    GROUND = 1
    OBSTACLE = 2
    AGENT = 3


@dataclass(frozen=True)
class Pose:
    """The robot's base frame in the world: position (m) and roll, pitch, yaw (rad).

    Rotation R = Rz(yaw)·Ry(pitch)·Rx(roll), p_world = R·p_base + (x, y, z), the same
    convention as the sensor extrinsic (`drivers.vlp16_codec.Extrinsic`). The base origin
    is on the ground under the robot (the extrinsic's z is the sensor height above it).
    """

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0

    def rotation(self) -> FloatArray:
        """The 3×3 rotation R (world from base)."""
        cr, sr = math.cos(self.roll_rad), math.sin(self.roll_rad)
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        cy, sy = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )

    def translation_m(self) -> FloatArray:
        """The base origin in the world (m)."""
        return np.array([self.x_m, self.y_m, self.z_m])

    def to_world(self, points_base: npt.ArrayLike) -> FloatArray:
        """Base-frame points (..., 3) in the world (m)."""
        points = np.asarray(points_base, np.float64)
        return points @ self.rotation().T + self.translation_m()

    @classmethod
    def on_terrain(cls, heightmap: Heightmap, x_m: float, y_m: float, yaw_rad: float = 0.0) -> Pose:
        """The pose of a robot standing at (x, y) heading `yaw_rad`: z on the terrain, base z
        axis along the terrain normal there, base x axis the heading tilted into the ground
        plane."""
        normal = heightmap.normal_at(x_m, y_m)
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        # The normal in the heading frame is (sin p·cos r, −sin r, cos p·cos r).
        along = cy * float(normal[0]) + sy * float(normal[1])
        across = -sy * float(normal[0]) + cy * float(normal[1])
        roll = math.asin(max(-1.0, min(1.0, -across)))
        pitch = math.atan2(along, float(normal[2]))
        return cls(x_m, y_m, float(heightmap.height_at(x_m, y_m)), roll, pitch, yaw_rad)


@dataclass(frozen=True)
class MarchSettings:
    """Terrain ray-marching settings."""

    max_skipped_m: float = 0.01
    """A crest rising at most this far above a ray may be stepped over unseen (m), > 0;
    sets the minimum step per ray, 2·max_skipped_m / (tan(max slope)·|d_xy| + |d_z|)."""
    min_step_floor_m: float = 0.02
    """The minimum step is never smaller than this (m)."""
    min_step_ceiling_m: float = 2.0
    """…nor larger than this (m)."""
    accept_m: float = 0.002
    """A Lipschitz step ends the march when the ray is this close above the terrain (m)."""
    bracket_m: float = 0.01
    """Bisection ends when the bracket along the ray is this short (m), then a linear
    interpolation inside it gives the range."""
    tile_m: float = 8.0
    """Side of the tiles whose local slope bounds the steps (m); a step covers at most one
    tile side horizontally unless the global bound allows more."""
    max_iterations: int = 1000
    """Marching steps before a ray is given up as a miss (a safety net, not a tuning knob)."""


@dataclass(frozen=True, eq=False)
class CastResult:
    """Per ray: range (m, inf for no return), reflectivity (0..255, 0 for none), kind."""

    range_m: FloatArray
    reflectivity: FloatArray
    kind: npt.NDArray[np.uint8]


# --- terrain ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TerrainTable:
    """A heightmap laid out for marching: per cell (row-major over (ny-1, nx-1)) its bilinear
    terms a, b, c, d and the steepest slope (tan) within the 3 × 3 tiles around its tile.

    A step that covers at most one tile side horizontally stays within those tiles, so the
    local slope bounds the terrain along it (outside the grid too: the clamped surface is
    the edge's, and clamping shortens paths).
    """

    cells: FloatArray
    shape: tuple[int, int]
    origin_m: tuple[float, float]
    resolution_m: float
    tile_m: float
    slope_tan: float
    min_height_m: float
    max_height_m: float

    @classmethod
    def of(cls, heightmap: Heightmap, tile_m: float = 8.0) -> TerrainTable:
        """The table of `heightmap` with square tiles of about `tile_m` (m) a side."""
        ny, nx = heightmap.shape
        tile = max(1, round(tile_m / heightmap.resolution_m))
        slope = heightmap.cell_slope_tan
        tiles_y, tiles_x = -(-(ny - 1) // tile), -(-(nx - 1) // tile)
        padded = np.pad(
            slope, ((0, tiles_y * tile - (ny - 1)), (0, tiles_x * tile - (nx - 1))), mode="edge"
        )
        tile_slope = padded.reshape(tiles_y, tile, tiles_x, tile).max(axis=(1, 3))
        around = np.pad(tile_slope, 1, mode="edge")
        dilated = np.maximum.reduce(
            [around[a : a + tiles_y, b : b + tiles_x] for a in range(3) for b in range(3)]
        )
        local = np.repeat(np.repeat(dilated, tile, axis=0), tile, axis=1)[: ny - 1, : nx - 1]
        cells = np.column_stack([heightmap.bilinear_coefficients, local.reshape(-1)])
        return cls(
            np.ascontiguousarray(cells),
            (ny, nx),
            heightmap.origin_m,
            heightmap.resolution_m,
            tile * heightmap.resolution_m,
            heightmap.max_slope_tan,
            heightmap.min_height_m,
            heightmap.max_height_m,
        )


def cast_terrain(
    terrain: Heightmap | TerrainTable,
    origins: FloatArray,
    directions: FloatArray,
    t_end_m: FloatArray,
    settings: MarchSettings | None = None,
) -> FloatArray:
    """Range along each ray (unit directions) to the terrain (m), inf where none before
    `t_end_m` (per ray). A ray starting below the terrain returns nothing. The march runs
    compiled, one ray at a time, without the GIL (`terrain_march.march`)."""
    settings = settings if settings is not None else MarchSettings()
    table = (
        terrain if isinstance(terrain, TerrainTable) else TerrainTable.of(terrain, settings.tile_m)
    )
    if origins.shape[0] == 0:
        return np.full(0, np.inf)
    ny, nx = table.shape
    return march(
        table.cells,
        ny,
        nx,
        table.origin_m[0],
        table.origin_m[1],
        table.resolution_m,
        np.array([table.slope_tan, table.min_height_m, table.max_height_m, table.tile_m]),
        np.array(
            [
                settings.max_skipped_m,
                settings.min_step_floor_m,
                settings.min_step_ceiling_m,
                settings.accept_m,
                settings.bracket_m,
                settings.max_iterations,
            ],
            dtype=np.float64,
        ),
        np.ascontiguousarray(origins, np.float64),
        np.ascontiguousarray(directions, np.float64),
        np.ascontiguousarray(np.broadcast_to(t_end_m, origins.shape[:1]), np.float64),
    )


# --- obstacles -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _RayBearings:
    """The rays sorted by bearing, for finding those that can meet an object."""

    centre_xy: FloatArray
    spread_m: float
    sorted_bearing: FloatArray
    order: IndexArray
    steep: IndexArray

    @classmethod
    def of(cls, origins: FloatArray, directions: FloatArray) -> _RayBearings:
        centre = origins[:, :2].mean(axis=0)
        offset = origins[:, :2] - centre
        spread = float(np.sqrt(np.max(np.einsum("ij,ij->i", offset, offset)))) + 1e-6
        dxy = np.hypot(directions[:, 0], directions[:, 1])
        flat = np.flatnonzero(dxy >= _STEEP_DXY)
        bearing = np.arctan2(directions[flat, 1], directions[flat, 0])
        order = np.argsort(bearing, kind="stable")
        return cls(centre, spread, bearing[order], flat[order], np.flatnonzero(dxy < _STEEP_DXY))

    def pairs(
        self, xy: FloatArray, radius: FloatArray, max_range_m: float
    ) -> tuple[IndexArray, IndexArray]:
        """(ray, object) index pairs whose bearing can meet each vertical object's cylinder."""
        if xy.shape[0] == 0:
            empty = np.empty(0, np.intp)
            return empty, empty
        relative = xy - self.centre_xy
        distance = np.hypot(relative[:, 0], relative[:, 1])
        reach = radius + self.spread_m
        near = np.flatnonzero(distance - reach <= max_range_m)
        distance, reach, relative = distance[near], reach[near], relative[near]
        enclosing = distance <= reach
        # Seen from outside, an object spans at most ±π/2 of bearing: at most one of its
        # ends wraps past ±π, and that part becomes a second interval.
        half = np.arcsin(np.minimum(reach / np.maximum(distance, 1e-12), 1.0))
        centre = np.arctan2(relative[:, 1], relative[:, 0])
        lo = np.where(enclosing, -np.inf, centre - half)
        hi = np.where(enclosing, np.inf, centre + half)
        wrap_low = np.isfinite(lo) & (lo < -math.pi)
        wrap_high = np.isfinite(hi) & (hi > math.pi)
        interval_object = np.concatenate([near, near[wrap_low], near[wrap_high]])
        interval_lo = np.concatenate(
            [lo, lo[wrap_low] + 2 * math.pi, np.full(int(wrap_high.sum()), -math.pi)]
        )
        interval_hi = np.concatenate(
            [hi, np.full(int(wrap_low.sum()), math.pi), hi[wrap_high] - 2 * math.pi]
        )
        start = np.searchsorted(self.sorted_bearing, interval_lo, side="left")
        stop = np.searchsorted(self.sorted_bearing, interval_hi, side="right")
        counts = np.maximum(stop - start, 0)
        total = int(counts.sum())
        ray_parts: list[IndexArray] = []
        object_parts: list[IndexArray] = []
        if total:
            first = np.cumsum(counts) - counts
            position = np.arange(total) + np.repeat(start - first, counts)
            ray_parts.append(self.order[position])
            object_parts.append(np.repeat(interval_object, counts))
        if self.steep.size:
            ray_parts.append(np.tile(self.steep, near.size))
            object_parts.append(np.repeat(near, self.steep.size))
        if not ray_parts:
            empty = np.empty(0, np.intp)
            return empty, empty
        return np.concatenate(ray_parts), np.concatenate(object_parts)


def hit_cylinders(
    origins: FloatArray,
    directions: FloatArray,
    xy: FloatArray,
    radius: FloatArray,
    z_range: FloatArray,
) -> FloatArray:
    """Range along each ray (row-aligned with its cylinder) to a vertical cylinder (m), inf for
    none. Side and top are tested; the bottom is taken to be buried. A ray starting inside
    the cylinder sees nothing of it."""
    ox = origins[:, 0] - xy[:, 0]
    oy = origins[:, 1] - xy[:, 1]
    dx, dy, dz = directions[:, 0], directions[:, 1], directions[:, 2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radius * radius
    discriminant = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        side = (-b - np.sqrt(discriminant)) / a
        z = origins[:, 2] + side * dz
        side = np.where(
            (discriminant >= 0) & (side > _MIN_HIT_M) & (z >= z_range[:, 0]) & (z <= z_range[:, 1]),
            side,
            np.inf,
        )
        top = (z_range[:, 1] - origins[:, 2]) / dz
        top_x = ox + top * dx
        top_y = oy + top * dy
        on_top = (
            (origins[:, 2] > z_range[:, 1])
            & (top > _MIN_HIT_M)
            & (top_x * top_x + top_y * top_y <= radius * radius)
        )
    return np.fmin(side, np.where(on_top, top, np.inf))


def hit_boxes(
    origins: FloatArray,
    directions: FloatArray,
    xy: FloatArray,
    half: FloatArray,
    cos_sin: FloatArray,
    z_range: FloatArray,
) -> FloatArray:
    """Range along each ray (row-aligned with its box) to a yawed box (m), inf for none (slab
    method in the box's frame). A ray starting inside the box sees nothing of it."""
    cos_yaw, sin_yaw = cos_sin[:, 0], cos_sin[:, 1]
    rx = origins[:, 0] - xy[:, 0]
    ry = origins[:, 1] - xy[:, 1]
    z_mid = 0.5 * (z_range[:, 0] + z_range[:, 1])
    half_z = 0.5 * (z_range[:, 1] - z_range[:, 0])
    o = (cos_yaw * rx + sin_yaw * ry, -sin_yaw * rx + cos_yaw * ry, origins[:, 2] - z_mid)
    dx, dy = directions[:, 0], directions[:, 1]
    d = (cos_yaw * dx + sin_yaw * dy, -sin_yaw * dx + cos_yaw * dy, directions[:, 2])
    near = np.full(origins.shape[0], -np.inf)
    far = np.full(origins.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, extent in enumerate((half[:, 0], half[:, 1], half_z)):
            t1 = (-extent - o[axis]) / d[axis]
            t2 = (extent - o[axis]) / d[axis]
            # A direction parallel to the slab gives ±inf (or nan at the face): outside the
            # slab it can never enter, inside it never leaves.
            inside = np.abs(o[axis]) <= extent
            entry = np.where(d[axis] == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            leave = np.where(d[axis] == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            np.maximum(near, entry, out=near)
            np.minimum(far, leave, out=far)
    return np.where((near <= far) & (near > _MIN_HIT_M), near, np.inf)


def _nearest_of_pairs(
    n: int, ray: IndexArray, t: FloatArray, value: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per ray the nearest pair range (inf for none) and that pair's value."""
    best = np.full(n, np.inf)
    chosen = np.zeros(n)
    hit = np.isfinite(t)
    ray, t, value = ray[hit], t[hit], value[hit]
    if ray.size:
        np.minimum.at(best, ray, t)
        winner = t == best[ray]
        chosen[ray[winner]] = value[winner]
    return best, chosen


def cast_solids(
    origins: FloatArray,
    directions: FloatArray,
    bearings: _RayBearings,
    xy_cyl: FloatArray,
    radius: FloatArray,
    z_cyl: FloatArray,
    reflectivity_cyl: FloatArray,
    boxes: Solids | None,
    max_range_m: float,
) -> tuple[FloatArray, FloatArray]:
    """Nearest range and reflectivity over some cylinders and (optionally) boxes."""
    n = origins.shape[0]
    best = np.full(n, np.inf)
    reflectivity = np.zeros(n)
    ray, obj = bearings.pairs(xy_cyl, radius, max_range_m)
    if ray.size:
        t = hit_cylinders(origins[ray], directions[ray], xy_cyl[obj], radius[obj], z_cyl[obj])
        best, reflectivity = _nearest_of_pairs(n, ray, t, reflectivity_cyl[obj])
    if boxes is not None and boxes.box_xy_m.shape[0]:
        ray, obj = bearings.pairs(boxes.box_xy_m, boxes.box_bounding_radius_m, max_range_m)
        if ray.size:
            t = hit_boxes(
                origins[ray],
                directions[ray],
                boxes.box_xy_m[obj],
                boxes.box_half_m[obj],
                boxes.box_cos_sin[obj],
                boxes.box_z_m[obj],
            )
            box_best, box_reflectivity = _nearest_of_pairs(n, ray, t, boxes.box_reflectivity[obj])
            nearer = box_best < best
            best = np.where(nearer, box_best, best)
            reflectivity = np.where(nearer, box_reflectivity, reflectivity)
    return best, reflectivity


# --- the world caster ------------------------------------------------------------------------


def _agent_array(agents: npt.ArrayLike | None) -> FloatArray:
    if agents is None:
        return np.empty((0, 4))
    array = np.array(agents, np.float64, copy=True).reshape(-1, 4)
    if not np.all(np.isfinite(array)) or np.any(array[:, 2:] <= 0):
        raise ValueError("agents must be finite rows of (x, y, radius > 0, height > 0)")
    return array


PoseSource = Callable[[float], Pose]
AgentSource = Callable[[float], npt.ArrayLike]


class WorldCaster:
    """The VLP-16's view of the world: a `RayCaster` over a `TerrainMap` and a crowd.

    The robot's pose and the crowd are either set (`set_pose`, `set_agents`, from any
    thread) or pulled from a callable given the ray stamp; each call takes one snapshot of
    both, so all rays of a call see the same world.

    Args:
        world: terrain, obstacles (no-go areas are not seen).
        pose: the robot's pose, or a callable stamp_s → Pose.
        agents: the crowd as rows (x, y, radius, height) (m), vertical cylinders standing
            on the terrain at (x, y); or a callable stamp_s → rows; None for no crowd.
        max_range_m: returns beyond this are lost (the VLP-16's 100 m).
        agent_reflectivity: the code of agents' returns.
        march: terrain marching settings.

    Raises:
        ValueError: malformed agent rows.
    """

    def __init__(
        self,
        world: TerrainMap,
        *,
        pose: Pose | PoseSource | None = None,
        agents: npt.ArrayLike | AgentSource | None = None,
        max_range_m: float = MAX_RANGE_M,
        agent_reflectivity: int = REFLECTIVITY_AGENT,
        march: MarchSettings | None = None,
    ) -> None:
        self.world = world
        self.heightmap = world.heightmap
        self.max_range_m = max_range_m
        self.agent_reflectivity = agent_reflectivity
        self.march = march if march is not None else MarchSettings()
        self._solids = world.solids()
        self._table = TerrainTable.of(world.heightmap, self.march.tile_m)
        self._lock = threading.Lock()
        self._pose: Pose | PoseSource = pose if pose is not None else Pose()
        self._agents: FloatArray | AgentSource = (
            agents if callable(agents) else _agent_array(agents)
        )
        #: Rays cast so far (all calls).
        self.rays = 0

    def set_pose(self, pose: Pose | PoseSource) -> None:
        """Where the robot is from the next call on (or a callable stamp_s → Pose)."""
        with self._lock:
            self._pose = pose

    def set_agents(self, agents: npt.ArrayLike | AgentSource | None) -> None:
        """The crowd from the next call on: rows (x, y, radius, height) (copied), a callable
        stamp_s → rows, or None.

        Raises:
            ValueError: malformed rows.
        """
        value = agents if callable(agents) else _agent_array(agents)
        with self._lock:
            self._agents = value

    def snapshot(self, stamp_s: float) -> tuple[Pose, FloatArray]:
        """The pose and crowd one call sees."""
        with self._lock:
            pose, agents = self._pose, self._agents
        if callable(pose):
            pose = pose(stamp_s)
        rows = _agent_array(agents(stamp_s)) if callable(agents) else agents
        return pose, rows

    def __call__(
        self, stamp_s: float, origins: FloatArray, directions: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """`RayCaster`: base-frame rays → (range (m, inf for none), reflectivity)."""
        pose, agents = self.snapshot(stamp_s)
        rotation = pose.rotation()
        world_origins = origins @ rotation.T + pose.translation_m()
        world_directions = directions @ rotation.T
        result = self.cast(world_origins, world_directions, agents)
        return result.range_m, result.reflectivity

    def cast(
        self, origins: FloatArray, directions: FloatArray, agents: FloatArray | None = None
    ) -> CastResult:
        """World-frame rays (unit directions) → nearest hit of ground, obstacles, agents."""
        n = origins.shape[0]
        self.rays += n
        origins = np.ascontiguousarray(origins, np.float64)
        directions = np.ascontiguousarray(directions, np.float64)
        kind = np.zeros(n, np.uint8)
        if n == 0:
            return CastResult(np.empty(0), np.empty(0), kind)
        bearings = _RayBearings.of(origins, directions)
        solids = self._solids
        best, reflectivity = cast_solids(
            origins,
            directions,
            bearings,
            solids.cylinder_xy_m,
            solids.cylinder_radius_m,
            solids.cylinder_z_m,
            solids.cylinder_reflectivity,
            solids,
            self.max_range_m,
        )
        kind[np.isfinite(best)] = HitKind.OBSTACLE
        rows = agents if agents is not None else np.empty((0, 4))
        if rows.shape[0]:
            xy, radius, z = standing_cylinders(
                self.heightmap, rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]
            )
            agent_best, _ = cast_solids(
                origins,
                directions,
                bearings,
                xy,
                radius,
                z,
                np.full(rows.shape[0], float(self.agent_reflectivity)),
                None,
                self.max_range_m,
            )
            nearer = agent_best < best
            best[nearer] = agent_best[nearer]
            reflectivity[nearer] = self.agent_reflectivity
            kind[nearer] = HitKind.AGENT
        ground = cast_terrain(
            self._table,
            origins,
            directions,
            np.minimum(best, self.max_range_m),
            self.march,
        )
        nearer = ground < best
        best[nearer] = ground[nearer]
        reflectivity[nearer] = self.world.ground_reflectivity
        kind[nearer] = HitKind.GROUND
        lost = ~(best <= self.max_range_m)
        best[lost] = np.inf
        reflectivity[lost] = 0
        kind[lost] = HitKind.NONE
        return CastResult(best, reflectivity, kind)
