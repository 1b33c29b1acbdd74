"""Static map (§3.1.4): OctoMap-style occupancy voxels, projected to the local planners' grid.

Each LiDAR rotation the unknown-non-ground points (local ENU frame, from the ground and fusion
stages) and the sensor origin are inserted; each planning step the map is projected onto a
`grid_width_cells` × `grid_width_cells` grid of `resolution_m` around the robot and dilated by
the robot's radius (`OccupancyGrid`, which the local planners check candidate positions
against).

Model (Hornung et al. 2013, "OctoMap", the paper's [Hornung2013]):

- Every voxel holds the log-odds of being occupied, 0 (p = 0.5) until first observed. Per
  rotation a voxel that holds a return gains l(p_hit), one that a ray passed through gains
  l(p_miss) < 0, at most once each per rotation; when a voxel is both, the hit wins. The value
  is clamped to [l(clamp_min), l(clamp_max)] after each update, so a voxel that has been
  free (or occupied) for an hour changes its state after a bounded number of rotations:
  ⌈l(clamp_max) / −l(p_miss)⌉ misses (9 with the defaults) or ⌈−l(clamp_min) / l(p_hit)⌉
  hits (3). A voxel is occupied when its log-odds is above l(occupied).
- A ray runs from the sensor origin to its return and updates every voxel it crosses except
  the return's own (exact 3D voxel traversal, Amanatides & Woo, vectorised over all crossings
  of all rays). As OctoMap's `discretize` option does, one ray is cast per distinct end
  voxel, to its centre: the returns of a surface crowd into few voxels. A ray longer than
  `max_range_m` is cut there and only clears space.
- Points the caller marks `exclude` (returns of tracked dynamic agents) and the optional
  `free_points_m` clear space along their rays but mark nothing: a person walking through
  leaves no obstacle, and the cells a not-yet-tracked person walked out of are cleared by
  the rays that now pass through them. Every beam through a voxel near the ground ends on
  the ground, and a beam with no return gives no ray: pass the ground returns (and the
  no-return directions as points at `max_range_m`) as `free_points_m`, or what a person
  left in the lowest voxels, and above them in an open field, stays.

Why not the `octomap-python` binding (1.10.0.0 installs as a cp311 wheel and gives the same
occupied voxels): on the development machine it took 13 ms (`discretize`) to 22 ms of CPU
for a realistic rotation of 18 000 non-ground points, and 95 ms for 15 000 scattered
points, holding the GIL for the whole call (a 1 ms ticker thread saw a 287 ms gap), which
would stall the safety thread. This module, numpy only: 4–6 ms and about 30 ms for the same
two clouds, releasing the GIL between numpy calls (the ticker's longest gap: 5.6 ms).

Storage: a dense float32 array of cubic voxels (edge `resolution_m`) over a window that
follows the sensor: `map_width_m` square, from `map_below_sensor_m` below the sensor to
`map_above_sensor_m` above it (80 m × 80 m × 4 m = 160 × 160 × 8 voxels, 1 MiB with its
scratch mask, by default). When the sensor moves into another voxel the window scrolls by
whole voxels and the voxels that enter it start unobserved: memory is bounded whatever the
field's size (a 2 ha field is 141 m square; `map_width_m` 300 keeps all of it wherever the
robot stands, in 14 MiB).

Projection: the grid is axis-aligned in the local ENU frame and snapped to the voxel lattice
(cell (i, j) is the voxel column below it, no resampling, no aliasing as the robot turns),
with the robot in cell (W/2, W/2): centred to within one cell. A cell is occupied when any
voxel of its column is; the dilated grid marks every cell whose square comes within the
robot radius of an occupied cell's square, so a robot centred anywhere in a free dilated
cell clears every occupied cell by at least its radius. Unobserved space, and space outside
the grid, is free: the map holds static obstacles seen, not the unknown.

Not thread-safe: one thread (perception) inserts and projects; the `OccupancyGrid` it
returns is immutable and may be handed to any thread.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from swagbot_hw.config.perception import StaticMapSettings

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IndexArray = npt.NDArray[np.intp]

#: A window side or height is `ceil(length / resolution)` voxels; this absorbs rounding
#: (80 / 0.1 = 800.0000000000001 is 800 voxels, not 801).
_CEIL_SLACK = 1e-9
#: Voxel traversal reads the other coordinates this far along the ray (voxels) past a face
#: crossing, so that a ray through an edge or corner enters the voxel beyond it, not one it
#: only touches; it may skip a voxel it crosses for less than this.
_PAST_CROSSING = 1e-3


# --- occupancy arithmetic ------------------------------------------------------------------------


def log_odds(probability_ratio: float) -> float:
    """l(p) = ln(p / (1 − p)).

    Raises:
        ValueError: p outside (0, 1).
    """
    if not 0.0 < probability_ratio < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability_ratio}")
    return math.log(probability_ratio / (1.0 - probability_ratio))


def probability_of(log_odds_value: npt.ArrayLike) -> FloatArray:
    """p(l) = 1 − 1 / (1 + eˡ), element-wise."""
    return np.asarray(1.0 - 1.0 / (1.0 + np.exp(np.asarray(log_odds_value, np.float64))))


def updates_to_cross(from_log_odds: float, step_log_odds: float, threshold_log_odds: float) -> int:
    """How many updates of `step_log_odds` take a voxel from `from_log_odds` strictly across
    `threshold_log_odds` (the bound that clamping guarantees).

    Raises:
        ValueError: a step of the wrong sign to get there.
    """
    gap = threshold_log_odds - from_log_odds
    if gap == 0.0:
        return 1
    if gap * step_log_odds <= 0.0:
        raise ValueError("the step moves away from the threshold")
    count = math.ceil(gap / step_log_odds)
    # Landing exactly on the threshold is not across it.
    return count + 1 if from_log_odds + count * step_log_odds == threshold_log_odds else count


# --- ray geometry (window cell units: voxel (i, j, k) spans [i, i+1) × [j, j+1) × [k, k+1)) ------


def clip_rays(origin: FloatArray, ends: FloatArray, shape: tuple[int, int, int]) -> FloatArray:
    """Cut segments origin → end where they leave the box [0, shape) (origin inside it);
    segments inside it are unchanged. Returns the (R, 3) ends."""
    upper = np.asarray(shape, np.float64)
    delta = ends - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        # Parameter t at which each segment reaches the box's faces along each axis.
        t_face = np.where(
            delta < 0, -origin / delta, np.where(delta > 0, (upper - origin) / delta, np.inf)
        )
    t_exit = np.minimum(t_face.min(axis=1), 1.0)
    return np.asarray(origin + t_exit[:, None] * delta, np.float64)


def traverse_rays(
    origin: FloatArray,
    ends: FloatArray,
    shape: tuple[int, int, int],
    drop_end: BoolArray,
) -> IndexArray:
    """Flat indices (C order over `shape`) of the voxels crossed by segments origin → end.

    Exact voxel traversal (Amanatides & Woo), vectorised: each voxel after the first is the
    one entered at a crossing of a voxel face, so the voxels of every ray are the origin's
    voxel plus, for each axis, one voxel per face crossed along it (no sorting needed). The
    other coordinates are read just past each crossing, so a ray through a voxel edge or
    corner enters the voxel beyond it, not one it only touches. The end voxel of the rays
    with `drop_end` is left out (it is entered by a last crossing along some axis) and
    replaced by the origin's voxel, which is listed anyway. Duplicates remain.

    Args:
        origin: (3,) the common start, inside [0, shape).
        ends: (R, 3) the ends, at least half a voxel inside [0, shape) (voxel centres), so
            that no crossing rounds out of the box.
        shape: voxels along x, y, z (fewer than 2³¹ in all).
        drop_end: (R,) leave each ray's own end voxel out.
    """
    if ends.shape[0] == 0:
        return np.empty(0, np.intp)
    strides = np.array([shape[1] * shape[2], shape[2], 1], np.int64)
    start_cell = np.floor(origin).astype(np.int64)
    end_cell = np.floor(ends).astype(np.int64)
    origin_flat = int(start_cell @ strides)
    end_flat = end_cell @ strides
    counts = np.abs(end_cell - start_cell)  # faces crossed along each axis (R, 3)
    delta = ends - origin
    length = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    pieces: list[IndexArray] = [np.array([origin_flat], np.intp)]
    for axis in range(3):
        rays = counts[:, axis] > 0
        n_rays = counts[rays, axis]
        total = int(n_rays.sum())
        if total == 0:
            continue
        d_axis = delta[rays, axis]
        step = np.where(d_axis > 0, 1, -1)
        first_plane = start_cell[axis] + (step > 0)
        starts = np.cumsum(n_rays) - n_rays
        # m = 0, 1, … numbers the crossings of each ray along this axis.
        m = np.arange(total, dtype=np.int32) - np.repeat(starts.astype(np.int32), n_rays)
        m_float = m.astype(np.float32)
        entered = (start_cell[axis] + step) * strides[axis]
        flat = np.repeat(entered.astype(np.int32), n_rays)
        flat += m * np.repeat((step * strides[axis]).astype(np.int32), n_rays)
        for other in (a for a in range(3) if a != axis):
            # At crossing m the other coordinate is at_first + m · per_face, read
            # _PAST_CROSSING further along the ray.
            d_other = delta[rays, other]
            ratio = d_other / d_axis
            at_first = origin[other] + (first_plane - origin[axis]) * ratio
            at_first += d_other * (_PAST_CROSSING / length[rays])
            coordinate = np.repeat(at_first.astype(np.float32), n_rays)
            coordinate += m_float * np.repeat((step * ratio).astype(np.float32), n_rays)
            # Inside [0, shape) by the contract on `ends`: truncation is floor.
            flat += coordinate.astype(np.int32) * np.int32(strides[other])
        # The last crossing along this axis may enter the end voxel: leave that out.
        last = starts + n_rays - 1
        mine = drop_end[rays] & (flat[last] == end_flat[rays])
        flat[last[mine]] = origin_flat
        pieces.append(flat.astype(np.intp))
    return np.concatenate(pieces)


# --- dilation ------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def disc_footprint(radius_m: float, resolution_m: float) -> BoolArray:
    """The structuring element for a robot of `radius_m` on cells of `resolution_m`.

    Offset (di, dj) is set when the two cells' squares come within `radius_m` of each other:
    (max(|di|−1, 0)² + max(|dj|−1, 0)²)·res² ≤ r². Conservative: an obstacle anywhere in its
    cell and a robot centred anywhere in its cell.

    Raises:
        ValueError: a negative or non-finite radius, a resolution ≤ 0.
    """
    if not (math.isfinite(radius_m) and radius_m >= 0):
        raise ValueError(f"radius_m must be finite and ≥ 0, got {radius_m}")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution_m must be finite and > 0, got {resolution_m}")
    reach = math.floor(radius_m / resolution_m + _CEIL_SLACK) + 1
    offsets = np.arange(-reach, reach + 1)
    gap = np.maximum(np.abs(offsets) - 1, 0) * resolution_m
    footprint = gap[:, None] ** 2 + gap[None, :] ** 2 <= radius_m**2 + 1e-12
    footprint.setflags(write=False)
    return footprint


def dilate(occupied: BoolArray, radius_m: float, resolution_m: float) -> BoolArray:
    """Cells within `radius_m` of an occupied cell (see `disc_footprint`); outside is free."""
    if radius_m == 0 or not occupied.any():
        return occupied.copy()
    footprint = disc_footprint(float(radius_m), float(resolution_m))
    return np.asarray(ndimage.binary_dilation(occupied, structure=footprint), np.bool_)


# --- results -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InsertResult:
    """What one rotation did to the map."""

    stamp_s: float
    """Stamp of the rotation (monotonic s)."""
    hit_points_count: int
    """Returns that raised their voxel (after every exclusion below)."""
    excluded_points_count: int
    """Returns masked out by `exclude` (dynamic agents): they only cleared their rays."""
    free_rays_count: int
    """`free_points_m` rays (ground returns) that cleared space."""
    dropped_points_count: int
    """Non-finite points dropped (of both point sets)."""
    cut_rays_count: int
    """Rays longer than `max_range_m`, cut there: they only cleared space."""
    outside_points_count: int
    """Returns outside the window (above or below it): they only cleared their rays."""
    traced_rays_count: int
    """Rays traversed: one per distinct end voxel."""
    occupied_updates_count: int
    """Voxels raised."""
    free_updates_count: int
    """Voxels lowered."""
    elapsed_s: float
    """Time the insertion took (s)."""


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """The static map around the robot, for one planning step.

    Arrays are (W, W), indexed [i, j] with i along local x (east) and j along local y
    (north), like `cell_of`; cell (i, j) covers [x0 + i·res, x0 + (i+1)·res) ×
    [y0 + j·res, y0 + (j+1)·res), (x0, y0) = `origin_m`. Read-only.
    """

    stamp_s: float
    """Stamp of the last rotation inserted (monotonic s); −inf before the first."""
    origin_m: tuple[float, float]
    """Local (x, y) of the corner of cell (0, 0), its lowest x and y (m)."""
    resolution_m: float
    """Edge of a cell (m)."""
    robot_radius_m: float
    """Radius the dilated grid was made with (m)."""
    occupied: BoolArray
    """Cells whose voxel column holds an occupied voxel."""
    dilated: BoolArray
    """`occupied` dilated by `robot_radius_m`: where the robot's centre must not be."""
    probability: npt.NDArray[np.float32]
    """Occupancy probability of the most occupied voxel of each column (0.5: unobserved)."""
    observed: BoolArray
    """Cells with at least one observed voxel in their column."""

    def __post_init__(self) -> None:
        for name in ("occupied", "dilated", "probability", "observed"):
            getattr(self, name).setflags(write=False)

    @property
    def width_cells(self) -> int:
        """Cells along each side."""
        return int(self.occupied.shape[0])

    def cell_of(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> tuple[IndexArray, IndexArray]:
        """The cell (i, j) holding local (x, y) (m), element-wise (0-d arrays for scalars);
        outside the grid the indices are < 0 or ≥ `width_cells`."""
        i = np.floor((np.asarray(x_m, np.float64) - self.origin_m[0]) / self.resolution_m)
        j = np.floor((np.asarray(y_m, np.float64) - self.origin_m[1]) / self.resolution_m)
        return i.astype(np.intp), j.astype(np.intp)

    def cell_centre_m(self, i: npt.ArrayLike, j: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Local (x, y) of the centre of cell (i, j) (m), element-wise."""
        x = self.origin_m[0] + (np.asarray(i, np.float64) + 0.5) * self.resolution_m
        y = self.origin_m[1] + (np.asarray(j, np.float64) + 0.5) * self.resolution_m
        return x, y

    def is_occupied(
        self, x_m: npt.ArrayLike, y_m: npt.ArrayLike, *, dilated: bool = True
    ) -> BoolArray:
        """Whether local (x, y) (m) lies in an occupied cell, element-wise.

        With `dilated` (the default) this is the collision check of a robot centred at
        (x, y); without, whether an obstacle is there. Outside the grid: False (free).
        """
        i, j = self.cell_of(x_m, y_m)
        width = self.width_cells
        inside = (i >= 0) & (i < width) & (j >= 0) & (j < width)
        grid = self.dilated if dilated else self.occupied
        return np.asarray(inside & grid[np.where(inside, i, 0), np.where(inside, j, 0)], np.bool_)


# --- the map -------------------------------------------------------------------------------------


class StaticMap:
    """Occupancy voxels in a window that follows the sensor (see the module docstring).

    Args:
        settings: `perception.static_map`; the defaults if None.
    """

    def __init__(self, settings: StaticMapSettings | None = None) -> None:
        self.settings = settings if settings is not None else StaticMapSettings()
        s = self.settings
        self.resolution_m = s.resolution_m
        side = math.ceil(s.map_width_m / s.resolution_m - _CEIL_SLACK)
        layers = math.ceil(
            (s.map_below_sensor_m + s.map_above_sensor_m) / s.resolution_m - _CEIL_SLACK
        )
        #: Voxels along x, y, z.
        self.shape_cells: tuple[int, int, int] = (side, side, max(layers, 1))
        self._hit = log_odds(s.hit_probability_ratio)
        self._miss = log_odds(s.miss_probability_ratio)
        self._clamp_min = log_odds(s.clamp_min_probability_ratio)
        self._clamp_max = log_odds(s.clamp_max_probability_ratio)
        self._occupied = log_odds(s.occupied_probability_ratio)
        self._log_odds = np.zeros(self.shape_cells, np.float32)
        self._flat = self._log_odds.reshape(-1)
        self._scratch = np.zeros(self._flat.size, np.bool_)
        #: Global voxel index of window voxel (0, 0, 0); None until the first rotation.
        self._corner: npt.NDArray[np.int64] | None = None
        self._stamp_s = -math.inf
        #: Non-finite points dropped since start-up.
        self.dropped_points_total_count = 0

    # --- state -----------------------------------------------------------------------------------

    @property
    def stamp_s(self) -> float:
        """Stamp of the last rotation inserted; −inf before the first."""
        return self._stamp_s

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the voxels and their scratch mask."""
        return int(self._log_odds.nbytes + self._scratch.nbytes)

    @property
    def window_origin_m(self) -> FloatArray | None:
        """Local (x, y, z) of the window's lowest corner (m); None before the first rotation."""
        if self._corner is None:
            return None
        return np.asarray(self._corner * self.resolution_m, np.float64)

    def clear(self) -> None:
        """Forget everything (every voxel unobserved)."""
        self._log_odds.fill(0.0)
        self._corner = None
        self._stamp_s = -math.inf

    def log_odds_at(self, points_m: npt.ArrayLike) -> FloatArray:
        """Log-odds of the voxels holding local points (N, 3) (m); 0 outside the window."""
        points = np.asarray(points_m, np.float64).reshape(-1, 3)
        if self._corner is None:
            return np.zeros(points.shape[0])
        cells = np.floor(points / self.resolution_m).astype(np.int64) - self._corner
        size = np.array(self.shape_cells)
        inside = ((cells >= 0) & (cells < size)).all(axis=1) & np.isfinite(points).all(axis=1)
        out = np.zeros(points.shape[0])
        c = cells[inside]
        out[inside] = self._log_odds[c[:, 0], c[:, 1], c[:, 2]]
        return out

    def is_occupied_at(self, points_m: npt.ArrayLike) -> BoolArray:
        """Whether the voxels holding local points (N, 3) (m) are occupied."""
        return np.asarray(self.log_odds_at(points_m) > self._occupied, np.bool_)

    # --- insertion -------------------------------------------------------------------------------

    def insert(
        self,
        points_m: npt.ArrayLike,
        sensor_origin_m: npt.ArrayLike,
        stamp_s: float,
        *,
        exclude: npt.ArrayLike | None = None,
        free_points_m: npt.ArrayLike | None = None,
    ) -> InsertResult:
        """Insert one rotation.

        Args:
            points_m: (N, 3) the rotation's non-ground points in the local ENU frame (m);
                non-finite rows are dropped and counted. N may be 0.
            sensor_origin_m: (3,) where the rays start, the sensor's optical centre (m).
            stamp_s: the rotation's stamp (monotonic s).
            exclude: (N,) bool, True for points of dynamic agents (tracked people): they
                clear their rays but mark nothing. None: no exclusion.
            free_points_m: (M, 3) points whose rays only clear space: the ground returns, and
                the directions without a return as points at `max_range_m` along them. They
                are what clears the lowest voxels a person walked out of, and everything in
                an open field. Non-finite rows are dropped and counted. None: none.

        Raises:
            ValueError: malformed arrays, a non-finite origin.
        """
        started = time.perf_counter()
        points = _points(points_m, "points_m")
        origin_m = np.asarray(sensor_origin_m, np.float64).reshape(-1)
        if origin_m.shape != (3,) or not np.all(np.isfinite(origin_m)):
            raise ValueError(f"sensor_origin_m must be 3 finite numbers, got {origin_m.tolist()}")
        if exclude is None:
            excluded = np.zeros(points.shape[0], np.bool_)
        else:
            excluded = np.asarray(exclude, np.bool_).reshape(-1)
            if excluded.shape != (points.shape[0],):
                raise ValueError(
                    f"exclude must have one flag per point ({points.shape[0]}), "
                    f"got shape {np.shape(exclude)}"
                )
        free_points = (
            np.empty((0, 3)) if free_points_m is None else _points(free_points_m, "free_points_m")
        )
        # Row sums are NaN for any non-finite coordinate (inf − inf included).
        finite = np.isfinite(points[:, 0] + points[:, 1] + points[:, 2])
        finite_free = np.isfinite(free_points[:, 0] + free_points[:, 1] + free_points[:, 2])
        dropped = int(points.shape[0] - finite.sum() + free_points.shape[0] - finite_free.sum())
        self.dropped_points_total_count += dropped
        hit_rows = finite & ~excluded
        n_hits = int(hit_rows.sum())
        returns = np.concatenate(
            [points[hit_rows], points[finite & excluded], free_points[finite_free]]
        )

        self._follow(origin_m)
        assert self._corner is not None
        shape = self.shape_cells
        origin = origin_m / self.resolution_m - self._corner
        # Rows x, y, z (contiguous) in window voxel units.
        ends = returns.T / self.resolution_m - self._corner[:, None]
        is_hit = np.arange(ends.shape[1]) < n_hits
        # Cut long rays at max_range_m: they clear space up to there and mark nothing.
        delta = ends - origin[:, None]
        length2 = delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]
        max_cells = self.settings.max_range_m / self.resolution_m
        too_long = length2 > max_cells * max_cells
        if too_long.any():
            scale = max_cells / np.sqrt(length2[too_long])
            ends[:, too_long] = origin[:, None] + delta[:, too_long] * scale
            is_hit &= ~too_long
        cells = np.floor(ends).astype(np.int64)
        inside = (cells[0] >= 0) & (cells[1] >= 0) & (cells[2] >= 0)
        inside &= (cells[0] < shape[0]) & (cells[1] < shape[1]) & (cells[2] < shape[2])
        outside = int(np.count_nonzero(is_hit & ~inside))
        is_hit &= inside
        if not inside.all():
            # Rays leaving the window end in the voxel where they leave it, which they cross.
            cut = clip_rays(origin, ends[:, ~inside].T, shape)
            upper = np.array(shape)[:, None] - 1
            cells[:, ~inside] = np.clip(np.floor(cut.T).astype(np.int64), 0, upper)
        flat = (cells[0] * shape[1] + cells[1]) * shape[2] + cells[2]
        # One ray per end voxel, to its centre (OctoMap's `discretize`): the returns of one
        # surface crowd into few voxels, and their rays cross the same voxels.
        inside_ends = np.unique(flat[inside])
        leaving_ends = np.unique(flat[~inside])
        rays_flat = np.concatenate([inside_ends, leaving_ends])
        centres = np.stack(np.unravel_index(rays_flat, shape), axis=1).astype(np.float64) + 0.5
        drop_end = np.arange(rays_flat.size) < inside_ends.size
        crossed = traverse_rays(origin, centres, shape, drop_end)
        hit_flat = np.unique(flat[is_hit])

        # One update per voxel per rotation; a voxel both hit and crossed counts as hit.
        scratch = self._scratch
        scratch[crossed] = True
        scratch[hit_flat] = False
        free_flat = np.flatnonzero(scratch)
        scratch[free_flat] = False
        values = self._flat
        values[free_flat] = np.maximum(values[free_flat] + self._miss, self._clamp_min)
        values[hit_flat] = np.minimum(values[hit_flat] + self._hit, self._clamp_max)
        self._stamp_s = float(stamp_s)
        return InsertResult(
            stamp_s=float(stamp_s),
            hit_points_count=int(is_hit.sum()),
            excluded_points_count=int(np.count_nonzero(finite & excluded)),
            free_rays_count=int(finite_free.sum()),
            dropped_points_count=dropped,
            cut_rays_count=int(too_long.sum()),
            outside_points_count=outside,
            traced_rays_count=int(rays_flat.size),
            occupied_updates_count=int(hit_flat.size),
            free_updates_count=int(free_flat.size),
            elapsed_s=time.perf_counter() - started,
        )

    def _follow(self, origin_m: FloatArray) -> None:
        """Centre the window on the sensor, scrolling by whole voxels."""
        s = self.settings
        res = self.resolution_m
        side, _, layers = self.shape_cells
        corner = np.array(
            [
                math.floor(origin_m[0] / res) - side // 2,
                math.floor(origin_m[1] / res) - side // 2,
                math.floor((origin_m[2] - s.map_below_sensor_m) / res),
            ],
            np.int64,
        )
        # Keep the sensor's own voxel inside in z whatever the rounding.
        sensor_k = math.floor(origin_m[2] / res)
        corner[2] = min(max(corner[2], sensor_k - layers + 1), sensor_k)
        if self._corner is None:
            self._corner = corner
            return
        shift = corner - self._corner
        self._corner = corner
        values = self._log_odds
        for axis, by in enumerate(shift.tolist()):
            n = values.shape[axis]
            if by == 0:
                continue
            if abs(by) >= n:
                values.fill(0.0)
                return
            index: list[slice] = [slice(None)] * 3
            source = list(index)
            if by > 0:
                index[axis], source[axis] = slice(0, n - by), slice(by, n)
                values[tuple(index)] = values[tuple(source)]
                index[axis] = slice(n - by, n)
            else:
                index[axis], source[axis] = slice(-by, n), slice(0, n + by)
                values[tuple(index)] = values[tuple(source)]
                index[axis] = slice(0, -by)
            values[tuple(index)] = 0.0

    # --- projection ------------------------------------------------------------------------------

    def project(self, robot_xy_m: npt.ArrayLike, robot_radius_m: float) -> OccupancyGrid:
        """The grid around the robot for one planning step.

        Args:
            robot_xy_m: the robot's local (x, y) (m) (a z, if given, is ignored).
            robot_radius_m: the dilation radius (`robot.body_radius_m`), ≥ 0 (m).

        Raises:
            ValueError: a non-finite position, a negative radius.
        """
        xy = np.asarray(robot_xy_m, np.float64).reshape(-1)[:2]
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"robot_xy_m must be finite (x, y), got {xy.tolist()}")
        if not (math.isfinite(robot_radius_m) and robot_radius_m >= 0):
            raise ValueError(f"robot_radius_m must be finite and ≥ 0, got {robot_radius_m}")
        width = self.settings.grid_width_cells
        res = self.resolution_m
        low = np.floor(xy / res).astype(np.int64) - width // 2
        column_max = np.zeros((width, width), np.float32)
        observed = np.zeros((width, width), np.bool_)
        if self._corner is not None:
            # The grid's cells that the window holds, in grid and in window indices.
            start = low - self._corner[:2]
            size = np.array(self.shape_cells[:2])
            lo = np.clip(start, 0, size)
            hi = np.clip(start + width, 0, size)
            if np.all(hi > lo):
                block = self._log_odds[lo[0] : hi[0], lo[1] : hi[1], :]
                g0 = lo - start
                g1 = g0 + (hi - lo)
                column_max[g0[0] : g1[0], g0[1] : g1[1]] = block.max(axis=2)
                observed[g0[0] : g1[0], g0[1] : g1[1]] = (block != 0).any(axis=2)
        occupied = column_max > self._occupied
        return OccupancyGrid(
            stamp_s=self._stamp_s,
            origin_m=(float(low[0] * res), float(low[1] * res)),
            resolution_m=res,
            robot_radius_m=float(robot_radius_m),
            occupied=occupied,
            dilated=dilate(occupied, float(robot_radius_m), res),
            probability=probability_of(column_max).astype(np.float32),
            observed=observed,
        )


def _points(values: npt.ArrayLike, name: str) -> FloatArray:
    array = np.asarray(values, np.float64)
    if array.size == 0:
        return np.empty((0, 3))
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got shape {array.shape}")
    return array
