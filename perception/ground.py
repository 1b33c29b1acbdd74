"""Ground segmentation of one LiDAR rotation (§3.1.1), and the ground model it leaves behind.

Pure numpy, vectorised over points; no threads, no I/O. Points are (N, 3) float64 x, y, z
in metres in the robot's `base` frame (origin on the ground under the robot, z up along the
body's normal, as `drivers.vlp16_codec.Vlp16Decoder` delivers them); `xyz_of` turns a
`PointBatch` or a `POINT_DTYPE` array into that.

Method (`segment_ground`):

1. thin the valid points to `thin_ratio` with a golden-ratio (Weyl) sequence: point i is kept
   when frac(i·φ) < ratio, φ = (√5 − 1)/2. Deterministic and even, and unlike a stride it does
   not lock onto the 16-laser firing order (a stride of 4 keeps 4 of the 16 rings);
2. a square grid of `voxel_m` in x, y, aligned on multiples of `voxel_m` from the base origin;
   per voxel the lowest thinned point (by z). A voxel that thinning left empty but that holds
   points of the full cloud takes its lowest point from those, so every point of the rotation
   has a voxel minimum to be judged against (thinning only makes the minima cheaper);
3. every point (all of them, not only the thinned ones) is ground when it is less than
   `height_tolerance_m` above its reference height: the lowest point of its own and the 8
   adjacent voxels (the paper's rule), relaxed on slopes by `slope_allowance_deg`: the
   reference is min over those 9 voxels of (lowest z + tan(allowance) · horizontal distance
   from that lowest point). With an allowance of 0 this is exactly the paper's rule; the
   relaxed rule only ever turns non-ground points into ground, never the reverse.

Why the allowance (default 6°, the pasture's slope limit of §4.2): the base frame follows the
robot, so where the ground ahead is tilted against it (the foot of a hill, a crest) the paper's
rule compares a point with a voxel minimum up to 2 voxels away downhill, 2·0.105 m lower on
6° along the grid and 2·√2·0.105 m = 0.30 m lower along a diagonal: on a 6° slope in the base
frame it keeps only 83–97 % of the ground (tests/perception/test_ground.py). The price: an
obstacle is missed up to 0.2 m + tan(allowance) · (distance to the nearest voxel minimum)
instead of 0.2 m (on flat ground at most 0.35 m, the own voxel's minimum lying within a
voxel diagonal).

`GroundModel` keeps the voxel minima so that the per-packet fail-safe can classify the points
of later packets against the last rotation (same frame: the caller accounts for the motion in
between); outside the scanned voxels it answers `UNKNOWN` (reference height NaN).

Not modelled: the robot's own body (the fail-safe's self-filter removes it), negative
obstacles (a point below its reference is ground), overhangs (only the lowest point counts).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from swagbot_hw.config.perception import GroundSettings
from swagbot_hw.messages import POINT_DTYPE, PointBatch

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]
LabelArray = npt.NDArray[np.uint8]

#: The thinning sequence's step: the golden ratio's fractional part (√5 − 1)/2 in units of 2⁻³².
_GOLDEN_STEP = np.uint32(2654435769)

#: The 9 (dy, dx) voxel offsets of the 3 × 3 neighbourhood.
_NEIGHBOURS = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1))


class GroundLabel(enum.IntEnum):
    """What a point is, per `segment_ground` / `GroundModel.labels` (stored as uint8)."""

    GROUND = 0
    """Less than the tolerance above its reference height."""
    NON_GROUND = 1
    """Higher than that: an obstacle, an agent, overhanging vegetation."""
    UNKNOWN = 2
    """No voxel of its 3 × 3 neighbourhood was scanned: treated as non-ground downstream."""
    INVALID = 3
    """A non-finite coordinate: left out of every set and counted."""


def xyz_of(points: PointBatch | npt.NDArray[np.void]) -> FloatArray:
    """The (N, 3) float64 x, y, z (m) of a `PointBatch` or a `POINT_DTYPE` array.

    Raises:
        ValueError: an array that is not of `POINT_DTYPE`.
    """
    array = points.points if isinstance(points, PointBatch) else np.asarray(points)
    if array.dtype != POINT_DTYPE:
        raise ValueError(f"points must have POINT_DTYPE, got {array.dtype}")
    xyz = np.empty((array.shape[0], 3), np.float64)
    xyz[:, 0] = array["x_m"]
    xyz[:, 1] = array["y_m"]
    xyz[:, 2] = array["z_m"]
    return xyz


def thinning_indices(count: int, ratio: float) -> IndexArray:
    """Indices (ascending) of the points kept when thinning `count` points to `ratio`.

    Point i is kept when frac(i·φ) < ratio, φ = (√5 − 1)/2, computed in 32-bit integers as
    (i·2654435769 mod 2³²) < ratio·2³²: about ratio·count points (within a few), spread evenly
    over the index range, the same for the same count, and every residue class of a periodic
    firing order (16 lasers) keeps its share.
    """
    if ratio >= 1.0:
        return np.arange(count, dtype=np.intp)
    phase = np.arange(count, dtype=np.uint32)
    phase *= _GOLDEN_STEP  # wraps modulo 2**32: the fractional part of i·φ, in 32 bits
    return np.flatnonzero(phase < np.uint32(ratio * 2.0**32))


def _as_points(points_m: npt.ArrayLike) -> FloatArray:
    """The input as an (N, 3) float64 array (no copy when it is one already)."""
    points = np.asarray(points_m, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array of x, y, z (m), got shape {points.shape}")
    return points


class GroundModel:
    """The lowest point per voxel of one rotation, and the ground rule that goes with it.

    Built by `segment_ground` (or `GroundModel.empty` before the first rotation); read-only
    after construction, safe to share between threads.

    Args:
        origin_m: (x, y) of the corner of voxel [0, 0] (its lowest x and y), base frame (m).
        voxel_m: voxel edge (m), > 0.
        lowest_m: (ny, nx) lowest z per voxel (m), NaN where the voxel holds no point; row j
            spans y in [y0 + j·voxel_m, y0 + (j + 1)·voxel_m), column i likewise in x.
        lowest_xy_m: (ny, nx, 2) x, y of those lowest points (m), NaN where none.
        height_tolerance_m: a point less than this above its reference height is ground (m).
        slope_allowance_deg: the slope the reference may rise at from a voxel's lowest point
            (°), in [0, 90); 0 for the paper's rule.

    Raises:
        ValueError: inconsistent shapes or unusable numbers.
    """

    def __init__(
        self,
        origin_m: tuple[float, float],
        voxel_m: float,
        lowest_m: npt.ArrayLike,
        lowest_xy_m: npt.ArrayLike,
        height_tolerance_m: float,
        slope_allowance_deg: float,
    ) -> None:
        lowest = np.asarray(lowest_m, dtype=np.float64)
        lowest_xy = np.asarray(lowest_xy_m, dtype=np.float64)
        if lowest.ndim != 2 or lowest_xy.shape != (*lowest.shape, 2):
            raise ValueError(
                f"lowest_m must be (ny, nx) and lowest_xy_m (ny, nx, 2), got {lowest.shape} "
                f"and {lowest_xy.shape}"
            )
        empty = ~(np.isfinite(lowest) & np.isfinite(lowest_xy).all(axis=-1))
        # Padded by one empty voxel all round: every neighbour of a grid voxel is an index.
        low = np.pad(np.where(empty, np.inf, lowest), 1, constant_values=np.inf)
        x = np.pad(np.where(empty, 0.0, lowest_xy[..., 0]), 1)
        y = np.pad(np.where(empty, 0.0, lowest_xy[..., 1]), 1)
        self._setup(origin_m, voxel_m, low, x, y, height_tolerance_m, slope_allowance_deg)

    def _setup(
        self,
        origin_m: tuple[float, float],
        voxel_m: float,
        low: FloatArray,
        x: FloatArray,
        y: FloatArray,
        height_tolerance_m: float,
        slope_allowance_deg: float,
    ) -> None:
        """Take padded (ny + 2, nx + 2) arrays: lowest z (inf where empty) and its x, y."""
        if not (math.isfinite(voxel_m) and voxel_m > 0):
            raise ValueError(f"voxel_m must be finite and > 0, got {voxel_m}")
        if not (math.isfinite(slope_allowance_deg) and 0 <= slope_allowance_deg < 90):
            raise ValueError(f"slope_allowance_deg must be in [0, 90), got {slope_allowance_deg}")
        if not (math.isfinite(height_tolerance_m) and height_tolerance_m > 0):
            raise ValueError(f"height_tolerance_m must be finite and > 0, got {height_tolerance_m}")
        self._origin_m = (float(origin_m[0]), float(origin_m[1]))
        self._voxel_m = float(voxel_m)
        self._height_tolerance_m = float(height_tolerance_m)
        self._slope_allowance_deg = float(slope_allowance_deg)
        self._slope_tan = math.tan(math.radians(slope_allowance_deg))
        self._padded_shape = (int(low.shape[0]), int(low.shape[1]))
        row = self._padded_shape[1]
        self._low = low.ravel()
        self._x = x.ravel()
        self._y = y.ravel()
        for array in (self._low, self._x, self._y):
            array.setflags(write=False)
        # The 3 × 3 minimum per voxel, plus one inf at the end: the index of "off the grid".
        self._neighbourhood_low = _neighbourhood_minimum(low)
        self._neighbourhood_low.setflags(write=False)
        self._off_grid = low.size
        self._offsets = np.array([dy * row + dx for dy, dx in _NEIGHBOURS], np.intp)

    @classmethod
    def _from_padded(
        cls,
        origin_m: tuple[float, float],
        low: FloatArray,
        x: FloatArray,
        y: FloatArray,
        settings: GroundSettings,
    ) -> GroundModel:
        """The model of padded arrays (see `_setup`), without the public constructor's copies."""
        model = cls.__new__(cls)
        model._setup(
            origin_m,
            settings.voxel_m,
            low,
            x,
            y,
            settings.height_tolerance_m,
            settings.slope_allowance_deg,
        )
        return model

    @classmethod
    def empty(cls, settings: GroundSettings) -> GroundModel:
        """A model that has seen nothing: every point is `UNKNOWN` (before the first rotation)."""
        return cls(
            (0.0, 0.0),
            settings.voxel_m,
            np.full((1, 1), np.nan),
            np.full((1, 1, 2), np.nan),
            settings.height_tolerance_m,
            settings.slope_allowance_deg,
        )

    @property
    def origin_m(self) -> tuple[float, float]:
        """(x, y) of the corner of voxel [0, 0], base frame (m)."""
        return self._origin_m

    @property
    def voxel_m(self) -> float:
        """Voxel edge (m)."""
        return self._voxel_m

    @property
    def height_tolerance_m(self) -> float:
        """A point less than this above its reference height is ground (m)."""
        return self._height_tolerance_m

    @property
    def slope_allowance_deg(self) -> float:
        """The slope the reference height may rise at from a voxel's lowest point (°)."""
        return self._slope_allowance_deg

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) voxels."""
        return self._padded_shape[0] - 2, self._padded_shape[1] - 2

    @property
    def lowest_m(self) -> FloatArray:
        """(ny, nx) lowest z per voxel (m), NaN where the voxel holds no point (a new array)."""
        low = self._low.reshape(self._padded_shape)[1:-1, 1:-1]
        return np.where(np.isfinite(low), low, np.nan)

    @property
    def lowest_xy_m(self) -> FloatArray:
        """(ny, nx, 2) x, y of those lowest points (m), NaN where none (a new array)."""
        inner = (slice(1, -1), slice(1, -1))
        shape = self._padded_shape
        low = self._low.reshape(shape)[inner]
        xy = np.stack([self._x.reshape(shape)[inner], self._y.reshape(shape)[inner]], axis=-1)
        xy[~np.isfinite(low)] = np.nan
        return xy

    def _voxels(self, x: FloatArray, y: FloatArray) -> IndexArray:
        """Flat index into the padded arrays of each (x, y)'s voxel; `_off_grid` for points off
        the grid or not finite."""
        ny, nx = self.shape
        with np.errstate(invalid="ignore"):
            fx = np.floor((x - self._origin_m[0]) / self._voxel_m)
            fy = np.floor((y - self._origin_m[1]) / self._voxel_m)
            inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        flat = np.full(x.shape[0], self._off_grid, np.intp)
        row = self._padded_shape[1]
        flat[inside] = (fy[inside].astype(np.intp) + 1) * row + fx[inside].astype(np.intp) + 1
        return flat

    def _cone_reference(self, x: FloatArray, y: FloatArray, flat: IndexArray) -> FloatArray:
        """min over the 3 × 3 voxels of (lowest z + tan(allowance) · horizontal distance), for
        points on the grid."""
        k = flat[None, :] + self._offsets[:, None]
        cone = np.hypot(x[None, :] - self._x[k], y[None, :] - self._y[k])
        cone *= self._slope_tan
        cone += self._low[k]
        reference: FloatArray = cone.min(axis=0)
        return reference

    def _reference(self, x: FloatArray, y: FloatArray, flat: IndexArray) -> FloatArray:
        """The reference height of each point (inf where unknown)."""
        reference = self._neighbourhood_low[flat]
        if self._slope_tan > 0:
            known = np.flatnonzero(np.isfinite(reference))
            reference[known] = self._cone_reference(x[known], y[known], flat[known])
        return reference

    def reference_height_m(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> FloatArray:
        """The height (m) a point at base-frame (x, y) (m, broadcast) is compared against: the
        lowest point of its own and the 8 adjacent voxels (with the slope allowance); NaN
        where none of them was scanned or (x, y) is off the grid. A point is ground when it
        is less than `height_tolerance_m` above this."""
        xa, ya = np.broadcast_arrays(np.asarray(x_m, np.float64), np.asarray(y_m, np.float64))
        x, y = xa.ravel(), ya.ravel()
        reference = self._reference(x, y, self._voxels(x, y))
        reference[np.isinf(reference)] = np.nan
        return reference.reshape(xa.shape)

    def labels(self, points_m: npt.ArrayLike) -> LabelArray:
        """A `GroundLabel` per row of (N, 3) base-frame points (m), e.g. one packet's.

        Raises:
            ValueError: not an (N, 3) array.
        """
        points = _as_points(points_m)
        finite = np.asarray(np.isfinite(points).all(axis=1))
        return self._label(points, self._voxels(points[:, 0], points[:, 1]), finite)

    def is_ground(self, points_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """True per row of (N, 3) base-frame points (m) that is `GROUND`; unknown and invalid
        points are not ground.

        Raises:
            ValueError: not an (N, 3) array.
        """
        return np.asarray(self.labels(points_m) == GroundLabel.GROUND)

    def _label(
        self, points: FloatArray, flat: IndexArray, finite: npt.NDArray[np.bool_]
    ) -> LabelArray:
        """Labels of points given their voxels (`_off_grid` where unknown or not finite)."""
        reference = self._neighbourhood_low[flat]
        known = np.isfinite(reference)
        tolerance = self._height_tolerance_m
        with np.errstate(invalid="ignore"):  # inf − inf of invalid rows: never ground
            ground = points[:, 2] - reference < tolerance
        ground &= known
        if self._slope_tan > 0:
            # The cone reference is never below the 3 × 3 minimum: only the points that fail
            # the plain rule can change, so only they pay for the 9-voxel search.
            retry = np.flatnonzero(known & ~ground)
            if retry.size:
                cone = self._cone_reference(points[retry, 0], points[retry, 1], flat[retry])
                ground[retry] = points[retry, 2] - cone < tolerance
        labels = np.where(known, np.uint8(GroundLabel.NON_GROUND), np.uint8(GroundLabel.UNKNOWN))
        labels[ground] = GroundLabel.GROUND
        labels[~finite] = GroundLabel.INVALID
        return labels


@dataclass(frozen=True, eq=False)
class GroundResult:
    """The ground segmentation of one cloud.

    `points_m` is the input (N, 3) (float64, read-only), `labels` a `GroundLabel` per row,
    `model` the voxel minima for classifying later packets, `thinned_count` how many points
    the minima were taken from.
    """

    points_m: FloatArray
    labels: LabelArray
    model: GroundModel
    thinned_count: int

    @property
    def ground_mask(self) -> npt.NDArray[np.bool_]:
        """True per ground row."""
        return np.asarray(self.labels == GroundLabel.GROUND)

    @property
    def non_ground_mask(self) -> npt.NDArray[np.bool_]:
        """True per row that is non-ground or unknown (what clustering and the fail-safe see)."""
        return np.asarray(
            (self.labels == GroundLabel.NON_GROUND) | (self.labels == GroundLabel.UNKNOWN)
        )

    @property
    def ground_m(self) -> FloatArray:
        """The ground points (K, 3) (m)."""
        return self.points_m[self.ground_mask]

    @property
    def non_ground_m(self) -> FloatArray:
        """The non-ground and unknown points (M, 3) (m), in input order."""
        return self.points_m[self.non_ground_mask]

    def count(self, label: GroundLabel) -> int:
        """How many rows carry `label`."""
        return int(np.count_nonzero(self.labels == label))

    @property
    def invalid_count(self) -> int:
        """Rows dropped for a non-finite coordinate."""
        return self.count(GroundLabel.INVALID)

    @property
    def unknown_count(self) -> int:
        """Rows beyond `max_extent_m` (the only ones of the cloud itself that can be unknown)."""
        return self.count(GroundLabel.UNKNOWN)


@dataclass(frozen=True, eq=False)
class StampedGroundModel:
    """A rotation's ground model with that rotation's stamp (the `ground_model` topic): the
    fail-safe judges its packets against it while it is fresh enough (`docs/safety.md`)."""

    stamp_s: float
    model: GroundModel


def _neighbourhood_minimum(low: FloatArray) -> FloatArray:
    """The minimum over each voxel's 3 × 3 neighbourhood of a padded (ny + 2, nx + 2) grid (inf
    on its border), flattened, plus one inf at the end (the `_off_grid` index)."""
    rows, columns = low.shape
    across = np.minimum(low[:, :-2], low[:, 1:-1])
    np.minimum(across, low[:, 2:], out=across)
    result = np.full(rows * columns + 1, np.inf)
    inner = result[:-1].reshape(rows, columns)[1:-1, 1:-1]
    np.minimum(across[:-2], across[1:-1], out=inner)
    np.minimum(inner, across[2:], out=inner)
    return result


def _lowest_per_voxel(
    flat: IndexArray, points: FloatArray, low: FloatArray, low_x: FloatArray, low_y: FloatArray
) -> None:
    """Write into `low` (inf where no point yet) the lowest z of `points` per voxel `flat`, and
    into `low_x`, `low_y` where that point lies (one of them where several share that z)."""
    z = points[:, 2]
    np.minimum.at(low, flat, z)
    lowest = np.flatnonzero(z == low[flat])
    low_x[flat[lowest]] = points[lowest, 0]
    low_y[flat[lowest]] = points[lowest, 1]


def segment_ground(points_m: npt.ArrayLike, settings: GroundSettings) -> GroundResult:
    """Label every point of one cloud ground / non-ground (§3.1.1); see the module docstring.

    Args:
        points_m: (N, 3) x, y, z in the base frame (m); `xyz_of` converts a `PointBatch`.
            Rows with a non-finite coordinate are dropped from the model and labelled
            `INVALID` (counted in `GroundResult.invalid_count`), never raised on: one bad
            return must not cost the rotation. Rows farther than `max_extent_m` from the base
            origin along x or y are left out of the model and labelled `UNKNOWN`.
        settings: the `[perception.ground]` section.

    Raises:
        ValueError: `points_m` is not an (N, 3) array.
    """
    points = np.array(_as_points(points_m), dtype=np.float64)
    points.setflags(write=False)
    n = points.shape[0]
    finite = np.asarray(np.isfinite(points).all(axis=1))
    limit = settings.max_extent_m
    with np.errstate(invalid="ignore"):
        usable = finite & (np.abs(points[:, 0]) <= limit) & (np.abs(points[:, 1]) <= limit)
    used = np.flatnonzero(usable)
    if used.size == 0:
        model = GroundModel.empty(settings)
        return GroundResult(points, model.labels(points), model, 0)

    voxel = settings.voxel_m
    kept = points[used]
    cell_x = np.floor(kept[:, 0] / voxel).astype(np.intp)
    cell_y = np.floor(kept[:, 1] / voxel).astype(np.intp)
    # The grid: the data's voxels, one empty voxel of margin (the 3 × 3 rule reaches one voxel
    # beyond the data) and one more of padding (the model's neighbours-are-indices layout).
    x0, y0 = int(cell_x.min()) - 2, int(cell_y.min()) - 2
    nx, ny = int(cell_x.max()) - x0 + 3, int(cell_y.max()) - y0 + 3
    cell_x -= x0
    cell_y -= y0
    flat = cell_y * nx
    flat += cell_x

    thinned = thinning_indices(used.size, settings.thin_ratio)
    low = np.full(ny * nx, np.inf)
    low_x = np.zeros(ny * nx)
    low_y = np.zeros(ny * nx)
    _lowest_per_voxel(flat[thinned], kept[thinned], low, low_x, low_y)
    # Voxels that thinning emptied: their own points give their minimum.
    missed = np.zeros(ny * nx, np.bool_)
    missed[flat] = True
    missed &= np.isinf(low)
    if missed.any():
        fill = np.flatnonzero(missed[flat])
        _lowest_per_voxel(flat[fill], kept[fill], low, low_x, low_y)

    model = GroundModel._from_padded(
        ((x0 + 1) * voxel, (y0 + 1) * voxel),
        low.reshape(ny, nx),
        low_x.reshape(ny, nx),
        low_y.reshape(ny, nx),
        settings,
    )
    voxels = np.full(n, model._off_grid, np.intp)
    voxels[used] = flat
    return GroundResult(points, model._label(points, voxels, finite), model, int(thinned.size))
