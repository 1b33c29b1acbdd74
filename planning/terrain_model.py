"""What the long-term planner asks of the terrain (§3.2): where the robot can stand, how it
sits there, and whether its footprint touches an obstacle or a no-go area.

`PlanningTerrain` wraps the sim's `TerrainMap` (heightmap, cylinders, boxes, fences, no-go
polygons; `swagbot_hw/sim/terrain.py`) with the robot's geometry and the roadmap's limits.
Every query is vectorised over arrays of poses.

Relaxation (the paper's RKP, "relaxation of a 6DOF kinematic model of the robot onto the
terrain"), simplified: the chassis is rigid, has no suspension, and rests on the least-squares
plane through the ground heights under its four wheel contacts (the steering axes of
`can.modules`, rotated by the yaw). The plane gives the body's height at its centre, its roll
and pitch, and how far each wheel's ground lies off the plane. A real rigid chassis rests on
three of the four wheels; the plane fit is the smooth, cheap stand-in (for the rectangular
layout the four residuals are ±τ/4 where τ = h_fl − h_fr − h_rl + h_rr is the twist, and a
rigid chassis on three wheels leaves the fourth τ off the ground: the default 0.1 m residual
limit allows τ = 0.4 m). One more probe, the ground under the body centre, catches a ridge
that the four wheels straddle: ground above the plane there counts as a residual too.

Collision: the footprint is a disc of `robot.body_radius_m` grown by `clearance_m`, whatever
the yaw (the paper dilates the path "by the maximum radial width of the robot"). Every
obstacle blocks whatever its height (a 1.2 m fence and a 0.3 m trough alike: the planner
never drives over one). Cylinders are discs, boxes (and fence pieces) their exact rotated
rectangles, both as rounded rectangles; a no-go polygon is entered when the disc's centre is
inside it or the disc reaches across one of its edges (the polygon grown by the radius).
The whole disc must lie over the heightmap (terrain beyond it is unknown).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from swagbot_hw.sim.terrain import Heightmap, TerrainMap

if TYPE_CHECKING:
    from swagbot_hw.config.model import SwagbotConfig
    from swagbot_hw.config.planning import RoadmapSettings

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]
ArrayLike = npt.ArrayLike

#: Side of the square cells that index obstacles for the collision query (m): small enough
#: that a cell lists few primitives, large enough that the index stays small on 2 ha.
_BIN_CELL_M = 1.0
#: Points per batch of the collision query (bounds its scratch memory to a few tens of MB).
_QUERY_BATCH = 262_144

#: Why a pose was refused, in the order a refusal is attributed (the first that applies).
REJECTION_REASONS: tuple[str, ...] = ("outside", "no_go", "obstacle", "tilt", "contact")


@dataclass(frozen=True, eq=False)
class RelaxedPose:
    """How the rigid robot sits on the terrain at each pose (arrays of the poses' shape).

    Angles follow REP-103 (x forward, y left, z up; R = Rz(yaw)·Ry(pitch)·Rx(roll), as
    `swagbot_hw.sim.raycast.Pose`): pitch is positive nose *down*, roll positive left side
    *up*.
    """

    z_m: FloatArray
    """Height of the fitted ground plane under the body centre (m); add the ride height for
    the chassis frame."""
    roll_rad: FloatArray
    pitch_rad: FloatArray
    contacts_z_m: FloatArray
    """Ground height under each wheel (..., 4) in `can.modules` order FL, FR, RL, RR (m)."""
    tilt_rad: FloatArray
    """Angle between the fitted plane's normal and the vertical (rad)."""
    residual_m: FloatArray
    """Largest distance of a wheel's ground from the plane, or of the ground under the body
    centre above it (a ridge under the belly), whichever is larger (m)."""


@dataclass(frozen=True, eq=False)
class PoseCheck:
    """Every test of a batch of poses (boolean arrays of the poses' shape, True = refused)."""

    pose: RelaxedPose
    outside: BoolArray
    """The footprint leaves the heightmap."""
    no_go: BoolArray
    """The footprint reaches into a no-go area."""
    obstacle: BoolArray
    """The footprint touches an obstacle."""
    tilt: BoolArray
    """The fitted plane is tilted beyond `max_tilt_deg`."""
    contact: BoolArray
    """A wheel's ground (or a ridge under the body) is off the plane beyond the limit."""

    @property
    def collides(self) -> BoolArray:
        """Outside, in a no-go area or touching an obstacle."""
        result: BoolArray = self.outside | self.no_go | self.obstacle
        return result

    @property
    def stable(self) -> BoolArray:
        """Neither too tilted nor off its contacts."""
        result: BoolArray = ~(self.tilt | self.contact)
        return result

    @property
    def ok(self) -> BoolArray:
        """Stable and free."""
        result: BoolArray = self.stable & ~self.collides
        return result

    def first_reason(self) -> npt.NDArray[np.int8]:
        """Per pose the index in `REJECTION_REASONS` of the first test it fails, −1 if none."""
        reason = np.full(self.outside.shape, -1, np.int8)
        flags = (self.outside, self.no_go, self.obstacle, self.tilt, self.contact)
        for code in range(len(flags) - 1, -1, -1):
            reason[flags[code]] = code
        return reason

    def reason_counts(self) -> dict[str, int]:
        """How many poses were refused for each reason (each counted under its first)."""
        reason = self.first_reason()
        return {
            name: int(np.count_nonzero(reason == code))
            for code, name in enumerate(REJECTION_REASONS)
        }


@dataclass(frozen=True, eq=False)
class _ObstacleIndex:
    """Obstacle footprints as rounded rectangles (half extents h, rounding radius r, centre,
    yaw) binned on a square grid: cell c lists every primitive within `radius_m` of it."""

    radius_m: float
    origin_m: tuple[float, float]
    shape: tuple[int, int]
    table: IntArray
    """(cells, K) primitive indices, padded with the index of a far-away dummy."""
    counts: IntArray
    centre: FloatArray
    cos_sin: FloatArray
    half_m: FloatArray
    round_m: FloatArray
    is_no_go_edge: BoolArray


class PlanningTerrain:
    """The terrain as the roadmap sees it: relaxation, stability and collision of poses.

    Args:
        terrain_map: the static world (heightmap, obstacles, no-go areas).
        wheel_xy_m: (4, 2) wheel contact points in the body frame (x forward, y left, m),
            FL, FR, RL, RR (`can.modules`).
        body_radius_m: radius of the circle enclosing the body (`robot.body_radius_m`).
        clearance_m: extra distance kept from obstacles and no-go areas (m, ≥ 0).
        max_tilt_deg: steepest tilt of the fitted plane a pose may have (°).
        max_contact_residual_m: largest residual (see `RelaxedPose.residual_m`) (m).

    Raises:
        ValueError: a wheel layout that is not (4, 2) or spans no area, or a limit out of range.
    """

    def __init__(
        self,
        terrain_map: TerrainMap,
        wheel_xy_m: ArrayLike,
        body_radius_m: float,
        clearance_m: float,
        max_tilt_deg: float,
        max_contact_residual_m: float,
    ) -> None:
        wheels = np.array(wheel_xy_m, np.float64)
        if wheels.shape != (4, 2):
            raise ValueError(f"wheel_xy_m must be (4, 2), not {wheels.shape}")
        design = np.column_stack([np.ones(4), wheels])
        if np.linalg.matrix_rank(design) < 3:
            raise ValueError("the four wheel contacts must not lie on one line")
        if not (body_radius_m > 0 and clearance_m >= 0 and max_contact_residual_m >= 0):
            raise ValueError("body_radius_m must be > 0, clearance and residual limits ≥ 0")
        if not 0.0 < max_tilt_deg < 90.0:
            raise ValueError(f"max_tilt_deg must be in (0, 90), not {max_tilt_deg}")
        self.terrain_map = terrain_map
        self.wheel_xy_m = wheels
        self.wheel_xy_m.setflags(write=False)
        self.body_radius_m = float(body_radius_m)
        self.clearance_m = float(clearance_m)
        self.max_tilt_rad = math.radians(max_tilt_deg)
        self.max_contact_residual_m = float(max_contact_residual_m)
        self._design = design
        self._fit = np.linalg.pinv(design)  # (3, 4): heights → (a, b, c) of a + b·x + c·y
        self._indexes: dict[float, _ObstacleIndex] = {}
        self._primitives = _primitives(terrain_map)

    @classmethod
    def from_config(
        cls,
        terrain_map: TerrainMap,
        config: SwagbotConfig,
        roadmap: RoadmapSettings | None = None,
    ) -> PlanningTerrain:
        """The planning terrain of a config: wheel contacts from `can.modules`, body radius
        from `robot`, limits from `planning.roadmap` (or `roadmap` when given)."""
        settings = roadmap if roadmap is not None else config.planning.roadmap
        wheels = [(m.x_m, m.y_m) for m in config.can.modules.ordered()]
        return cls(
            terrain_map,
            wheels,
            config.robot.body_radius_m,
            settings.clearance_m,
            settings.max_tilt_deg,
            settings.max_contact_residual_m,
        )

    # --- geometry ----------------------------------------------------------------------------

    @property
    def heightmap(self) -> Heightmap:
        """The terrain's heightmap."""
        return self.terrain_map.heightmap

    @property
    def robot_radius_m(self) -> float:
        """Radius of the footprint disc: body radius plus clearance (m)."""
        return self.body_radius_m + self.clearance_m

    @property
    def wheelbase_m(self) -> float:
        """Front minus rear wheel contact x (m), the Ackermann wheelbase of the curvature limit."""
        front = self.wheel_xy_m[:2, 0].mean()
        rear = self.wheel_xy_m[2:, 0].mean()
        return float(front - rear)

    def standable_extent_m(self, margin_m: float = 0.0) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the centres whose footprint (grown by `margin_m`)
        lies over the heightmap (m); empty (min > max) on a map narrower than the robot."""
        x_min, x_max, y_min, y_max = self.heightmap.extent_m
        grow = self.robot_radius_m + margin_m
        return (x_min + grow, x_max - grow, y_min + grow, y_max - grow)

    def digest(self) -> str:
        """SHA-256 of the heightmap, obstacles, no-go areas and robot geometry, to tell whether
        a stored roadmap was built on this terrain."""
        hasher = hashlib.sha256()
        hm = self.heightmap
        hasher.update(np.ascontiguousarray(hm.heights_m).tobytes())
        hasher.update(np.array([*hm.origin_m, hm.resolution_m], np.float64).tobytes())
        world = self.terrain_map
        hasher.update(repr((world.cylinders, world.boxes, world.fences, world.no_go)).encode())
        hasher.update(self.wheel_xy_m.tobytes())
        hasher.update(
            np.array(
                [
                    self.body_radius_m,
                    self.clearance_m,
                    self.max_tilt_rad,
                    self.max_contact_residual_m,
                ]
            ).tobytes()
        )
        return hasher.hexdigest()

    # --- relaxation and stability --------------------------------------------------------------

    def relax(self, x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike) -> RelaxedPose:
        """Rest the rigid robot at each pose (broadcast) on the plane fitted to the ground under
        its wheels (see the module docstring)."""
        xa, ya, yawa = np.broadcast_arrays(
            np.asarray(x_m, np.float64),
            np.asarray(y_m, np.float64),
            np.asarray(yaw_rad, np.float64),
        )
        shape = xa.shape
        x, y, yaw = xa.ravel(), ya.ravel(), yawa.ravel()
        cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
        bx, by = self.wheel_xy_m[:, 0], self.wheel_xy_m[:, 1]
        wx = x[:, None] + cos_yaw[:, None] * bx - sin_yaw[:, None] * by
        wy = y[:, None] + sin_yaw[:, None] * bx + cos_yaw[:, None] * by
        heights = self.heightmap.heights_at(wx.ravel(), wy.ravel()).reshape(-1, 4)
        centre = self.heightmap.heights_at(x, y)
        coefficients = heights @ self._fit.T  # (n, 3): a + b·x_body + c·y_body
        a, b, c = coefficients[:, 0], coefficients[:, 1], coefficients[:, 2]
        wheel_residual = np.abs(heights - coefficients @ self._design.T).max(axis=1)
        ridge = np.maximum(centre - a, 0.0)
        # The body x axis lies in the plane along the yaw: tan(pitch) = −b (nose down
        # positive); the body z axis is the plane's normal (−b, −c, 1)/|·|.
        pitch = -np.arctan(b)
        roll = np.arctan2(c, np.sqrt(1.0 + b * b))
        return RelaxedPose(
            z_m=a.reshape(shape),
            roll_rad=roll.reshape(shape),
            pitch_rad=pitch.reshape(shape),
            contacts_z_m=heights.reshape((*shape, 4)),
            tilt_rad=np.arctan(np.hypot(b, c)).reshape(shape),
            residual_m=np.maximum(wheel_residual, ridge).reshape(shape),
        )

    def is_stable(self, pose: RelaxedPose) -> BoolArray:
        """Static stability of relaxed poses: tilt ≤ `max_tilt_deg` and residual ≤
        `max_contact_residual_m`.

        Why these two rules: the robot is low and heavy (220 kg, wheels 1.8 m apart across
        and 1.6 m along), so it tips over only far beyond any slope it should drive on; the
        limit that matters is the margin of static stability and traction on a slope, kept
        by a tilt limit well inside the tip-over angle (the paper's fields stay under 6°; the
        default 15° leaves room for a steeper site while keeping a wide margin). The plane fit
        cannot see a wheel hanging in the air over a hollow, or a ridge that would ground the
        body between the wheels: the residual rule refuses both.
        """
        result: BoolArray = (pose.tilt_rad <= self.max_tilt_rad) & (
            pose.residual_m <= self.max_contact_residual_m
        )
        return result

    # --- collision -----------------------------------------------------------------------------

    def collides(self, x_m: ArrayLike, y_m: ArrayLike, radius_m: float | None = None) -> BoolArray:
        """Whether a disc of `radius_m` (default `robot_radius_m`) centred at each (x, y)
        (broadcast) touches an obstacle, reaches into a no-go area or leaves the heightmap."""
        outside, no_go, obstacle = self._collision_flags(x_m, y_m, radius_m)
        result: BoolArray = outside | no_go | obstacle
        return result

    def check(
        self, x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike, margin_m: float = 0.0
    ) -> PoseCheck:
        """Relax each pose (broadcast) and run every test; the footprint is grown by `margin_m`
        (≥ 0; the edge check passes the gap left between two samples)."""
        xa, ya, yawa = np.broadcast_arrays(
            np.asarray(x_m, np.float64),
            np.asarray(y_m, np.float64),
            np.asarray(yaw_rad, np.float64),
        )
        pose = self.relax(xa, ya, yawa)
        outside, no_go, obstacle = self._collision_flags(xa, ya, self.robot_radius_m + margin_m)
        return PoseCheck(
            pose=pose,
            outside=outside,
            no_go=no_go,
            obstacle=obstacle,
            tilt=pose.tilt_rad > self.max_tilt_rad,
            contact=pose.residual_m > self.max_contact_residual_m,
        )

    def _collision_flags(
        self, x_m: ArrayLike, y_m: ArrayLike, radius_m: float | None
    ) -> tuple[BoolArray, BoolArray, BoolArray]:
        radius = self.robot_radius_m if radius_m is None else float(radius_m)
        if not radius >= 0.0:
            raise ValueError(f"radius_m must be ≥ 0, not {radius}")
        xa, ya = np.broadcast_arrays(np.asarray(x_m, np.float64), np.asarray(y_m, np.float64))
        shape = xa.shape
        x, y = xa.ravel(), ya.ravel()
        x_min, x_max, y_min, y_max = self.heightmap.extent_m
        outside = (x - radius < x_min) | (x + radius > x_max)
        outside |= (y - radius < y_min) | (y + radius > y_max)
        no_go = np.zeros(x.shape, np.bool_)
        obstacle = np.zeros(x.shape, np.bool_)
        index = self._index(radius)
        for start in range(0, x.shape[0], _QUERY_BATCH):
            rows = slice(start, start + _QUERY_BATCH)
            hit_obstacle, hit_edge = _query(index, x[rows], y[rows])
            obstacle[rows] = hit_obstacle
            no_go[rows] = hit_edge
            if self.terrain_map.no_go:
                no_go[rows] |= self.terrain_map.in_no_go(x[rows], y[rows])
        return outside.reshape(shape), no_go.reshape(shape), obstacle.reshape(shape)

    def _index(self, radius_m: float) -> _ObstacleIndex:
        key = round(radius_m, 9)
        index = self._indexes.get(key)
        if index is None:
            index = _build_index(self._primitives, self.heightmap, radius_m)
            self._indexes[key] = index
        return index


# --- obstacle index ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Primitives:
    centre: FloatArray
    cos_sin: FloatArray
    half_m: FloatArray
    round_m: FloatArray
    is_no_go_edge: BoolArray


def _primitives(terrain_map: TerrainMap) -> _Primitives:
    """Every footprint as a rounded rectangle: cylinders (h = 0, r = radius), boxes and fence
    pieces (exact rectangles, r = 0), no-go polygon edges (segments: h = (len/2, 0), r = 0)."""
    centre: list[tuple[float, float]] = []
    yaw: list[float] = []
    half: list[tuple[float, float]] = []
    rounding: list[float] = []
    edge: list[bool] = []
    for cylinder in terrain_map.cylinders:
        centre.append((cylinder.x_m, cylinder.y_m))
        yaw.append(0.0)
        half.append((0.0, 0.0))
        rounding.append(cylinder.radius_m)
        edge.append(False)
    for box in terrain_map.all_boxes():
        centre.append((box.x_m, box.y_m))
        yaw.append(box.yaw_rad)
        half.append((box.length_m / 2, box.width_m / 2))
        rounding.append(0.0)
        edge.append(False)
    for area in terrain_map.no_go:
        vertices = np.asarray(area.vertices_m, np.float64)
        for (x0, y0), (x1, y1) in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
            centre.append(((x0 + x1) / 2, (y0 + y1) / 2))
            yaw.append(math.atan2(y1 - y0, x1 - x0))
            half.append((math.hypot(x1 - x0, y1 - y0) / 2, 0.0))
            rounding.append(0.0)
            edge.append(True)
    yaw_array = np.array(yaw, np.float64)
    return _Primitives(
        centre=np.array(centre, np.float64).reshape(-1, 2),
        cos_sin=np.stack([np.cos(yaw_array), np.sin(yaw_array)], axis=1).reshape(-1, 2),
        half_m=np.array(half, np.float64).reshape(-1, 2),
        round_m=np.array(rounding, np.float64),
        is_no_go_edge=np.array(edge, np.bool_),
    )


def _build_index(primitives: _Primitives, heightmap: Heightmap, radius_m: float) -> _ObstacleIndex:
    x_min, x_max, y_min, y_max = heightmap.extent_m
    origin = (x_min - _BIN_CELL_M, y_min - _BIN_CELL_M)
    nx = math.ceil((x_max - x_min) / _BIN_CELL_M) + 3
    ny = math.ceil((y_max - y_min) / _BIN_CELL_M) + 3
    reach = np.hypot(primitives.half_m[:, 0], primitives.half_m[:, 1]) + primitives.round_m
    reach = reach + radius_m
    members: list[list[int]] = [[] for _ in range(nx * ny)]
    for p in range(primitives.centre.shape[0]):
        cx, cy = primitives.centre[p]
        i0 = max(0, math.floor((cx - reach[p] - origin[0]) / _BIN_CELL_M))
        i1 = min(nx - 1, math.floor((cx + reach[p] - origin[0]) / _BIN_CELL_M))
        j0 = max(0, math.floor((cy - reach[p] - origin[1]) / _BIN_CELL_M))
        j1 = min(ny - 1, math.floor((cy + reach[p] - origin[1]) / _BIN_CELL_M))
        for j in range(j0, j1 + 1):
            row = j * nx
            for i in range(i0, i1 + 1):
                members[row + i].append(p)
    counts = np.array([len(m) for m in members], np.intp)
    width = int(counts.max()) if counts.size else 0
    dummy = primitives.centre.shape[0]
    table = np.full((nx * ny, max(width, 1)), dummy, np.intp)
    for cell, cell_members in enumerate(members):
        if cell_members:
            table[cell, : len(cell_members)] = cell_members
    far = np.array([[1e12, 1e12]])
    return _ObstacleIndex(
        radius_m=radius_m,
        origin_m=origin,
        shape=(ny, nx),
        table=table,
        counts=counts,
        centre=np.concatenate([primitives.centre, far]),
        cos_sin=np.concatenate([primitives.cos_sin, [[1.0, 0.0]]]),
        half_m=np.concatenate([primitives.half_m, [[0.0, 0.0]]]),
        round_m=np.concatenate([primitives.round_m, [0.0]]),
        is_no_go_edge=np.concatenate([primitives.is_no_go_edge, [False]]),
    )


def _query(index: _ObstacleIndex, x: FloatArray, y: FloatArray) -> tuple[BoolArray, BoolArray]:
    """(touches an obstacle, reaches across a no-go edge) for discs of the index's radius."""
    obstacle = np.zeros(x.shape, np.bool_)
    edge = np.zeros(x.shape, np.bool_)
    ny, nx = index.shape
    i = np.clip(np.floor((x - index.origin_m[0]) / _BIN_CELL_M), 0, nx - 1).astype(np.intp)
    j = np.clip(np.floor((y - index.origin_m[1]) / _BIN_CELL_M), 0, ny - 1).astype(np.intp)
    cell = j * nx + i
    near = np.flatnonzero(index.counts[cell] > 0)
    if near.size == 0:
        return obstacle, edge
    candidates = index.table[cell[near]]  # (m, K)
    dx = x[near, None] - index.centre[candidates, 0]
    dy = y[near, None] - index.centre[candidates, 1]
    cos_p, sin_p = index.cos_sin[candidates, 0], index.cos_sin[candidates, 1]
    along = np.abs(cos_p * dx + sin_p * dy) - index.half_m[candidates, 0]
    across = np.abs(cos_p * dy - sin_p * dx) - index.half_m[candidates, 1]
    distance = np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))
    distance -= index.round_m[candidates]
    hit = distance < index.radius_m
    is_edge = index.is_no_go_edge[candidates]
    obstacle[near] = np.any(hit & ~is_edge, axis=1)
    edge[near] = np.any(hit & is_edge, axis=1)
    return obstacle, edge
