"""Terrain of the simulated world: a heightmap, a pasture generator, obstacles and no-go areas.

Pure numpy, no I/O except the explicit load/save functions. Everything is in the world frame:
x east, y north, z up, metres. File formats, the generator's guarantees and the obstacle
conventions are in `docs/terrain.md`.

- `Heightmap`: heights sampled on a regular grid; sample `heights_m[j, i]` is the height at
  `(origin_m[0] + i·resolution_m, origin_m[1] + j·resolution_m)`: the origin is the *centre*
  of sample (0, 0), not a cell corner. Between samples the surface is bilinear; outside the
  grid it continues flat at the height of the nearest edge (clamped), so it is defined
  everywhere and its slope never exceeds the grid's. Saved as `.npz` or CSV.
- `generate_pasture`: undulating pasture like the paper's fields (2 ha, relief ≤ 5 m, no slope
  over 6°): low-pass filtered noise scaled so that both limits hold everywhere on the
  interpolated surface (checked, not hoped for), deterministic for a seed.
- `CylinderObstacle` (posts, trees), `BoxObstacle` (sheds, troughs), `Fence` (polylines with a
  height and thickness) stand on the terrain; `NoGoArea` is a polygon; `TerrainMap` holds
  them all. `TerrainMap.solids()` resolves the obstacles against the terrain into the
  world-frame primitives the ray caster intersects.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

from swagbot_hw.errors import SwagbotError

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

#: Reflectivity codes (0..255, as the VLP-16 reports them) per kind of surface; tests and the
#: perception stack tell the kinds apart by them. Obstacles may carry their own code.
REFLECTIVITY_GROUND = 30
REFLECTIVITY_OBSTACLE = 90
REFLECTIVITY_AGENT = 200

#: The paper's fields (§4.2): less than 5 m elevation change, no slope over 6°.
PASTURE_RELIEF_LIMIT_M = 5.0
PASTURE_SLOPE_LIMIT_DEG = 6.0
#: 2 ha as a square: 141.42 m a side.
TWO_HECTARE_SIDE_M = math.sqrt(20_000.0)

#: Solids reach this far below the lowest terrain: their feet are buried and the ground hides
#: them, so an obstacle never floats on a slope.
BURIED_DEPTH_M = 1.0

CSV_MAGIC = "# swagbot terrain heightmap v1"


class TerrainFileError(SwagbotError, ValueError):
    """A heightmap file is missing a key, malformed or inconsistent."""


def _flat_pair(x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """x and y as float64 arrays of their broadcast shape (copies, safe to modify)."""
    xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
    return np.array(xa, np.float64), np.array(ya, np.float64)


# --- heightmap -------------------------------------------------------------------------------


def clamped_cells(
    x: FloatArray,
    y: FloatArray,
    shape: tuple[int, int],
    origin_m: tuple[float, float],
    resolution_m: float,
) -> tuple[npt.NDArray[np.intp], FloatArray, FloatArray]:
    """Flat cell index (row-major over (ny-1, nx-1)) and the fractions (u, v) in it of world
    points (x, y) (float64 arrays of one shape), clamped onto the grid: the hot path of height
    lookups and ray marching."""
    ny, nx = shape
    scale = 1.0 / resolution_m
    fx = x - origin_m[0]
    fx *= scale
    fy = y - origin_m[1]
    fy *= scale
    # ufuncs rather than np.clip: this runs a few dozen times per ray cast call.
    np.maximum(fx, 0.0, out=fx)
    np.minimum(fx, nx - 1, out=fx)
    np.maximum(fy, 0.0, out=fy)
    np.minimum(fy, ny - 1, out=fy)
    i = fx.astype(np.intp)
    np.minimum(i, nx - 2, out=i)
    j = fy.astype(np.intp)
    np.minimum(j, ny - 2, out=j)
    fx -= i
    fy -= j
    j *= nx - 1
    j += i
    return j, fx, fy


@dataclass(frozen=True, eq=False)
class Heightmap:
    """Heights on a regular grid, bilinear between samples, clamped (flat) outside.

    Args:
        heights_m: (ny, nx) heights (m), ny, nx ≥ 2; row j is y = y0 + j·resolution_m,
            column i is x = x0 + i·resolution_m. Copied, read-only.
        origin_m: (x0, y0), the world position of sample [0, 0] (its centre) (m).
        resolution_m: sample spacing along x and y (m), > 0.

    Raises:
        ValueError: a shape, a non-finite value or a resolution that cannot be used.
    """

    heights_m: FloatArray
    origin_m: tuple[float, float] = (0.0, 0.0)
    resolution_m: float = 1.0

    def __post_init__(self) -> None:
        heights = np.array(self.heights_m, dtype=np.float64, copy=True)
        if heights.ndim != 2 or heights.shape[0] < 2 or heights.shape[1] < 2:
            raise ValueError(f"heights_m must be (ny ≥ 2, nx ≥ 2), not {heights.shape}")
        if not np.all(np.isfinite(heights)):
            raise ValueError("heights_m must be finite everywhere")
        resolution = float(self.resolution_m)
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution_m must be finite and > 0, not {resolution}")
        origin = (float(self.origin_m[0]), float(self.origin_m[1]))
        if not all(math.isfinite(v) for v in origin):
            raise ValueError(f"origin_m must be finite, not {origin}")
        heights.setflags(write=False)
        object.__setattr__(self, "heights_m", heights)
        object.__setattr__(self, "origin_m", origin)
        object.__setattr__(self, "resolution_m", resolution)

    # --- constructors ------------------------------------------------------------------------

    @classmethod
    def plane(
        cls,
        size_m: tuple[float, float],
        resolution_m: float,
        *,
        origin_m: tuple[float, float] | None = None,
        height_m: float = 0.0,
        slope_x: float = 0.0,
        slope_y: float = 0.0,
    ) -> Heightmap:
        """A plane `z = height_m + slope_x·x + slope_y·y` (slopes as rise over run).

        Covers at least `size_m` (x, y); centred on the world origin unless `origin_m` is
        given. Bilinear interpolation is exact on a plane inside the grid.
        """
        nx = math.ceil(size_m[0] / resolution_m - 1e-9) + 1
        ny = math.ceil(size_m[1] / resolution_m - 1e-9) + 1
        if origin_m is None:
            origin_m = (-(nx - 1) * resolution_m / 2, -(ny - 1) * resolution_m / 2)
        x = origin_m[0] + np.arange(nx) * resolution_m
        y = origin_m[1] + np.arange(ny) * resolution_m
        heights = height_m + slope_x * x[None, :] + slope_y * y[:, None]
        return cls(heights, origin_m, resolution_m)

    # --- geometry ----------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) samples."""
        ny, nx = self.heights_m.shape
        return int(ny), int(nx)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the sample centres (m)."""
        ny, nx = self.shape
        x0, y0 = self.origin_m
        return (
            x0,
            x0 + (nx - 1) * self.resolution_m,
            y0,
            y0 + (ny - 1) * self.resolution_m,
        )

    @cached_property
    def min_height_m(self) -> float:
        """Lowest height anywhere (m)."""
        return float(self.heights_m.min())

    @cached_property
    def max_height_m(self) -> float:
        """Highest height anywhere (m)."""
        return float(self.heights_m.max())

    @property
    def relief_m(self) -> float:
        """Highest minus lowest height (m)."""
        return self.max_height_m - self.min_height_m

    @property
    def bilinear_coefficients(self) -> FloatArray:
        """Per cell (row-major over (ny-1, nx-1)) the terms a, b, c, d of
        `h = a + b·u + c·v + d·u·v` (u, v ∈ [0, 1] within the cell), (cells, 4), read-only."""
        return self._coefficients

    @cached_property
    def cell_slope_tan(self) -> FloatArray:
        """Steepest |∇h| within each cell (ny-1, nx-1) (rise over run), exact: in a cell
        ∇h = (b + d·v, c + d·u)/resolution, whose squared norm is convex in (u, v), so its
        maximum is at one of the four corners."""
        c = self._coefficients
        b, cc, d = c[:, 1], c[:, 2], c[:, 3]
        squared = np.maximum.reduce(
            [
                b * b + cc * cc,
                (b + d) ** 2 + cc * cc,
                b * b + (cc + d) ** 2,
                (b + d) ** 2 + (cc + d) ** 2,
            ]
        )
        ny, nx = self.shape
        slope = np.sqrt(squared).reshape(ny - 1, nx - 1) / self.resolution_m
        slope.setflags(write=False)
        return slope

    @cached_property
    def _coefficients(self) -> FloatArray:
        """Per cell (row-major over (ny-1, nx-1)) the bilinear terms a, b, c, d of
        `h = a + b·u + c·v + d·u·v` (u, v ∈ [0, 1] within the cell)."""
        h = self.heights_m
        h00, h10, h01, h11 = h[:-1, :-1], h[:-1, 1:], h[1:, :-1], h[1:, 1:]
        coefficients = np.stack([h00, h10 - h00, h01 - h00, h11 - h10 - h01 + h00], axis=-1)
        coefficients = np.ascontiguousarray(coefficients.reshape(-1, 4))
        coefficients.setflags(write=False)
        return coefficients

    @cached_property
    def max_slope_tan(self) -> float:
        """Largest |∇h| of the interpolated surface anywhere (rise over run); exact, not
        sampled (see `cell_slope_tan`). The clamped surface outside is never steeper."""
        return float(self.cell_slope_tan.max())

    @property
    def max_slope_rad(self) -> float:
        """Steepest slope of the interpolated surface anywhere (rad)."""
        return math.atan(self.max_slope_tan)

    def _locate(
        self, x: FloatArray, y: FloatArray
    ) -> tuple[npt.NDArray[np.intp], FloatArray, FloatArray, FloatArray, FloatArray]:
        """Cell index, (u, v) within it, and (1 inside / 0 clamped) along x and y."""
        ny, nx = self.shape
        scale = 1.0 / self.resolution_m
        fx = (x - self.origin_m[0]) * scale
        fy = (y - self.origin_m[1]) * scale
        inside_x = ((fx >= 0) & (fx <= nx - 1)).astype(np.float64)
        inside_y = ((fy >= 0) & (fy <= ny - 1)).astype(np.float64)
        np.clip(fx, 0.0, nx - 1, out=fx)
        np.clip(fy, 0.0, ny - 1, out=fy)
        i = np.minimum(fx.astype(np.intp), nx - 2)
        j = np.minimum(fy.astype(np.intp), ny - 2)
        return j * (nx - 1) + i, fx - i, fy - j, inside_x, inside_y

    def heights_at(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """`height_at` for float64 arrays of one shape, without conversions (the hot path)."""
        j, fx, fy = clamped_cells(x, y, self.shape, self.origin_m, self.resolution_m)
        c = self._coefficients[j]
        # a + u·(b + v·d) + v·c
        h = c[..., 3] * fy
        h += c[..., 1]
        h *= fx
        h += c[..., 0]
        h += c[..., 2] * fy
        return h

    def height_at(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Bilinear height (m) at world (x, y) (m), broadcast; clamped outside the grid."""
        xa, ya = _flat_pair(x, y)
        return self.heights_at(xa.ravel(), ya.ravel()).reshape(xa.shape)

    def gradient_at(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(∂h/∂x, ∂h/∂y) of the interpolated surface at (x, y), broadcast.

        On a cell edge the gradient is that of the cell above/right of it; outside the grid
        the component across the clamped edge is 0.
        """
        xa, ya = _flat_pair(x, y)
        cell, u, v, inside_x, inside_y = self._locate(xa.ravel(), ya.ravel())
        c = self._coefficients[cell]
        scale = 1.0 / self.resolution_m
        gx = (c[:, 1] + c[:, 3] * v) * scale * inside_x
        gy = (c[:, 2] + c[:, 3] * u) * scale * inside_y
        return gx.reshape(xa.shape), gy.reshape(xa.shape)

    def normal_at(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Upward unit normal (..., 3) of the interpolated surface at (x, y)."""
        gx, gy = self.gradient_at(x, y)
        normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return normal / np.linalg.norm(normal, axis=-1, keepdims=True)

    def slope_at(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Slope angle (rad) of the interpolated surface at (x, y): atan |∇h|."""
        gx, gy = self.gradient_at(x, y)
        return np.arctan(np.hypot(gx, gy))

    # --- files -------------------------------------------------------------------------------

    def save_npz(self, path: str | os.PathLike[str]) -> None:
        """Write `heights_m` (ny, nx), `origin_m` (2,) and `resolution_m` () as float64."""
        np.savez(
            path,
            heights_m=self.heights_m,
            origin_m=np.array(self.origin_m, np.float64),
            resolution_m=np.float64(self.resolution_m),
        )

    @classmethod
    def load_npz(cls, path: str | os.PathLike[str]) -> Heightmap:
        """Read a heightmap written by `save_npz` (or any `.npz` with the same three keys).

        Raises:
            TerrainFileError: a key is missing or a value has the wrong shape or is unusable.
            OSError: the file cannot be read.
        """
        with np.load(path, allow_pickle=False) as archive:
            missing = {"heights_m", "origin_m", "resolution_m"} - set(archive.files)
            if missing:
                raise TerrainFileError(f"{path}: missing key(s) {sorted(missing)}")
            heights = np.asarray(archive["heights_m"], np.float64)
            origin = np.asarray(archive["origin_m"], np.float64)
            resolution = np.asarray(archive["resolution_m"], np.float64)
        if origin.shape != (2,) or resolution.size != 1:
            raise TerrainFileError(
                f"{path}: origin_m must have shape (2,) and resolution_m one value, not "
                f"{origin.shape} and {resolution.shape}"
            )
        return cls._checked(path, heights, (float(origin[0]), float(origin[1])), float(resolution))

    def save_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the CSV format of `docs/terrain.md`: three header lines, then one row per y.

        Values are written with 17 significant digits, so loading gives back the same floats.
        """
        with open(path, "w", encoding="utf-8", newline="\n") as out:
            out.write(f"{CSV_MAGIC}\n")
            out.write(f"# origin_m,{self.origin_m[0]!r},{self.origin_m[1]!r}\n")
            out.write(f"# resolution_m,{self.resolution_m!r}\n")
            np.savetxt(out, self.heights_m, fmt="%.17g", delimiter=",")

    @classmethod
    def load_csv(cls, path: str | os.PathLike[str]) -> Heightmap:
        """Read the CSV format of `docs/terrain.md`.

        Raises:
            TerrainFileError: a header key is missing or malformed, or the rows are ragged,
                empty or not numbers.
            OSError: the file cannot be read.
        """
        header: dict[str, list[str]] = {}
        rows: list[list[float]] = []
        with open(path, encoding="utf-8") as source:
            for number, line in enumerate(source, start=1):
                text = line.strip()
                if not text:
                    continue
                if text.startswith("#"):
                    key, *values = [part.strip() for part in text[1:].split(",")]
                    header[key] = values
                    continue
                try:
                    rows.append([float(value) for value in text.split(",")])
                except ValueError as error:
                    raise TerrainFileError(f"{path}:{number}: not a row of numbers") from error
        try:
            origin = (float(header["origin_m"][0]), float(header["origin_m"][1]))
            resolution = float(header["resolution_m"][0])
        except (KeyError, IndexError, ValueError) as error:
            raise TerrainFileError(
                f"{path}: needs header lines '# origin_m,<x0>,<y0>' and '# resolution_m,<m>'"
            ) from error
        if not rows or any(len(row) != len(rows[0]) for row in rows):
            raise TerrainFileError(f"{path}: rows are missing or of different lengths")
        return cls._checked(path, np.array(rows, np.float64), origin, resolution)

    @classmethod
    def _checked(
        cls,
        path: str | os.PathLike[str],
        heights: FloatArray,
        origin: tuple[float, float],
        resolution: float,
    ) -> Heightmap:
        try:
            return cls(heights, origin, resolution)
        except ValueError as error:
            raise TerrainFileError(f"{path}: {error}") from error


# --- pasture generator -----------------------------------------------------------------------


@dataclass(frozen=True)
class PastureSpec:
    """What `generate_pasture` makes. Defaults: a 2 ha square field like the paper's."""

    size_x_m: float = TWO_HECTARE_SIDE_M
    """Field extent along x (m); the grid covers at least this, > 0."""
    size_y_m: float = TWO_HECTARE_SIDE_M
    """Field extent along y (m); the grid covers at least this, > 0."""
    resolution_m: float = 0.5
    """Sample spacing (m), > 0."""
    max_relief_m: float = PASTURE_RELIEF_LIMIT_M
    """Highest minus lowest point is at most this (m), > 0."""
    max_slope_deg: float = PASTURE_SLOPE_LIMIT_DEG
    """No slope of the interpolated surface exceeds this (°), in (0, 60]."""
    correlation_length_m: float = 25.0
    """Length scale of the undulations (m): the Gaussian low-pass filter's σ in space."""
    fill: float = 0.98
    """The binding limit (relief or slope, whichever is reached first) is met at this
    fraction, in (0, 1]."""
    seed: int = 0
    """Random seed: the same spec gives the same heights, bit for bit."""
    origin_m: tuple[float, float] | None = None
    """World position of sample [0, 0]; None centres the field on the world origin."""
    base_height_m: float = 0.0
    """Mean height of the field (m)."""

    def __post_init__(self) -> None:
        problems = []
        for name in ("size_x_m", "size_y_m", "resolution_m", "max_relief_m"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0")
        if not 0 < self.max_slope_deg <= 60:
            problems.append("max_slope_deg must be in (0, 60]")
        if not self.correlation_length_m >= 2 * self.resolution_m:
            problems.append("correlation_length_m must be at least 2 × resolution_m")
        if not 0 < self.fill <= 1:
            problems.append("fill must be in (0, 1]")
        if problems:
            raise ValueError("PastureSpec: " + "; ".join(problems))


def generate_pasture(spec: PastureSpec | None = None) -> Heightmap:
    """Undulating pasture: Gaussian-filtered white noise, scaled to the relief and slope limits.

    The noise is filtered in the Fourier domain on a grid padded by 4 correlation lengths (so
    opposite edges are not correlated), cropped, then scaled by one factor so that the
    relief is ≤ `max_relief_m` and the steepest slope of the *bilinear* surface (exact, see
    `Heightmap.max_slope_tan`) is ≤ `max_slope_deg`, the binding one at `fill` of its limit.
    Both limits are checked after scaling.

    Raises:
        RuntimeError: the limits do not hold after scaling (a bug, not bad luck).
    """
    spec = spec if spec is not None else PastureSpec()
    resolution = spec.resolution_m
    nx = math.ceil(spec.size_x_m / resolution - 1e-9) + 1
    ny = math.ceil(spec.size_y_m / resolution - 1e-9) + 1
    pad = math.ceil(4 * spec.correlation_length_m / resolution)
    rng = np.random.default_rng(spec.seed)
    noise = rng.standard_normal((ny + 2 * pad, nx + 2 * pad))
    ky = np.fft.fftfreq(noise.shape[0], d=resolution) * 2 * math.pi
    kx = np.fft.rfftfreq(noise.shape[1], d=resolution) * 2 * math.pi
    sigma = spec.correlation_length_m
    low_pass = np.exp(-0.5 * sigma**2 * (ky[:, None] ** 2 + kx[None, :] ** 2))
    smooth = np.fft.irfft2(np.fft.rfft2(noise) * low_pass, s=noise.shape)
    heights = smooth[pad : pad + ny, pad : pad + nx]
    heights = heights - heights.mean()
    if spec.origin_m is None:
        origin = (-(nx - 1) * resolution / 2, -(ny - 1) * resolution / 2)
    else:
        origin = spec.origin_m
    unit = Heightmap(heights, origin, resolution)
    slope_limit = math.tan(math.radians(spec.max_slope_deg))
    scale = spec.fill * min(spec.max_relief_m / unit.relief_m, slope_limit / unit.max_slope_tan)
    field_map = Heightmap(heights * scale + spec.base_height_m, origin, resolution)
    if field_map.relief_m > spec.max_relief_m or field_map.max_slope_tan > slope_limit:
        raise RuntimeError(
            f"pasture limits violated after scaling: relief {field_map.relief_m:.3f} m, "
            f"slope {math.degrees(field_map.max_slope_rad):.3f}°"
        )
    return field_map


# --- obstacles and no-go areas ---------------------------------------------------------------


@dataclass(frozen=True)
class CylinderObstacle:
    """A vertical cylinder standing on the terrain: a post, a tree trunk.

    Its top is `height_m` above the terrain at its centre; its foot is buried.
    """

    x_m: float
    y_m: float
    radius_m: float
    height_m: float
    reflectivity: int = REFLECTIVITY_OBSTACLE


@dataclass(frozen=True)
class BoxObstacle:
    """A box standing on the terrain: a shed, a trough. Centre (x, y), yaw from +x (rad).

    Its top is `height_m` above the terrain at its centre (flat, horizontal); its foot is
    buried, so it never floats on a slope.
    """

    x_m: float
    y_m: float
    length_m: float
    width_m: float
    height_m: float
    yaw_rad: float = 0.0
    reflectivity: int = REFLECTIVITY_OBSTACLE


@dataclass(frozen=True)
class Fence:
    """A fence along a polyline of (x, y) vertices (m): `height_m` above the terrain,
    `thickness_m` thick. Ray-cast as thin boxes, each segment cut into pieces of at most
    `piece_m` whose tops follow the terrain (a fence drapes over the ground)."""

    vertices_m: tuple[tuple[float, float], ...]
    height_m: float = 1.2
    thickness_m: float = 0.1
    reflectivity: int = REFLECTIVITY_OBSTACLE
    piece_m: float = 2.0

    def __post_init__(self) -> None:
        if len(self.vertices_m) < 2:
            raise ValueError("a fence needs at least two vertices")
        if not (self.thickness_m > 0 and self.height_m > 0 and self.piece_m > 0):
            raise ValueError("fence height, thickness and piece length must be > 0")

    def pieces(self) -> tuple[BoxObstacle, ...]:
        """The thin boxes that make the fence (each overlaps the next by the thickness)."""
        boxes = []
        for (x0, y0), (x1, y1) in zip(self.vertices_m[:-1], self.vertices_m[1:], strict=True):
            length = math.hypot(x1 - x0, y1 - y0)
            if length == 0:
                continue
            count = math.ceil(length / self.piece_m)
            yaw = math.atan2(y1 - y0, x1 - x0)
            for k in range(count):
                middle = (k + 0.5) / count
                boxes.append(
                    BoxObstacle(
                        x0 + (x1 - x0) * middle,
                        y0 + (y1 - y0) * middle,
                        length / count + self.thickness_m,
                        self.thickness_m,
                        self.height_m,
                        yaw,
                        self.reflectivity,
                    )
                )
        return tuple(boxes)


def polygon_contains(
    vertices_m: FloatArray | tuple[tuple[float, float], ...], x: ArrayLike, y: ArrayLike
) -> npt.NDArray[np.bool_]:
    """Whether each (x, y) lies inside the polygon (even-odd rule; any simple or concave
    polygon, open or closed vertex list). Points exactly on an edge may fall either way."""
    polygon = np.asarray(vertices_m, np.float64)
    xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
    px, py = xa.reshape(-1, 1), ya.reshape(-1, 1)
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    straddles = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing_x = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    crossings = np.count_nonzero(straddles & (px < crossing_x), axis=1)
    return (crossings % 2 == 1).reshape(xa.shape)


@dataclass(frozen=True)
class NoGoArea:
    """A polygon the robot must not enter (x, y vertices in order, m)."""

    vertices_m: tuple[tuple[float, float], ...]
    name: str = ""

    def __post_init__(self) -> None:
        if len(self.vertices_m) < 3:
            raise ValueError("a no-go polygon needs at least three vertices")

    def contains(self, x: ArrayLike, y: ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each (x, y) (m, broadcast) lies inside the polygon."""
        return polygon_contains(self.vertices_m, x, y)


# --- the map ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Solids:
    """Obstacles resolved against the terrain into world-frame primitives (arrays, one row per
    primitive). Vertical cylinders: centre, radius, z range. Boxes: centre, half length and
    half width along (cos yaw, sin yaw) and its normal, z range. Reflectivity per primitive."""

    cylinder_xy_m: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    cylinder_radius_m: FloatArray = field(default_factory=lambda: np.empty(0))
    cylinder_z_m: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    cylinder_reflectivity: FloatArray = field(default_factory=lambda: np.empty(0))
    box_xy_m: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    box_half_m: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    box_cos_sin: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    box_z_m: FloatArray = field(default_factory=lambda: np.empty((0, 2)))
    box_reflectivity: FloatArray = field(default_factory=lambda: np.empty(0))

    @property
    def box_bounding_radius_m(self) -> FloatArray:
        """Radius of the vertical cylinder around each box's footprint (m)."""
        return np.hypot(self.box_half_m[:, 0], self.box_half_m[:, 1])


def standing_cylinders(
    heightmap: Heightmap,
    x_m: ArrayLike,
    y_m: ArrayLike,
    radius_m: ArrayLike,
    height_m: ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Vertical cylinders standing on the terrain: (xy (n, 2), radius (n,), z range (n, 2)).

    Top: `height_m` above the terrain at the centre; bottom: buried below the lowest terrain.
    """
    x = np.asarray(x_m, np.float64).reshape(-1)
    y = np.asarray(y_m, np.float64).reshape(-1)
    top = heightmap.height_at(x, y) + np.asarray(height_m, np.float64).reshape(-1)
    bottom = np.full_like(top, heightmap.min_height_m - BURIED_DEPTH_M)
    return (
        np.stack([x, y], axis=1),
        np.asarray(radius_m, np.float64).reshape(-1),
        np.stack([bottom, top], axis=1),
    )


@dataclass(frozen=True, eq=False)
class TerrainMap:
    """The static world: a heightmap, obstacles standing on it and no-go areas.

    World-agnostic (no crowd, no robot, no time): the ray caster and the planners read it.
    """

    heightmap: Heightmap
    cylinders: tuple[CylinderObstacle, ...] = ()
    boxes: tuple[BoxObstacle, ...] = ()
    fences: tuple[Fence, ...] = ()
    no_go: tuple[NoGoArea, ...] = ()
    ground_reflectivity: int = REFLECTIVITY_GROUND

    def in_no_go(self, x: ArrayLike, y: ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each (x, y) (m, broadcast) lies inside any no-go area."""
        xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        inside = np.zeros(xa.shape, np.bool_)
        for area in self.no_go:
            inside |= area.contains(xa, ya)
        return inside

    def all_boxes(self) -> tuple[BoxObstacle, ...]:
        """The boxes plus every fence's pieces."""
        pieces = [piece for fence in self.fences for piece in fence.pieces()]
        return (*self.boxes, *pieces)

    def top_z_m(self, obstacle: CylinderObstacle | BoxObstacle) -> float:
        """World z of an obstacle's top (m): its height above the terrain at its centre."""
        return float(self.heightmap.height_at(obstacle.x_m, obstacle.y_m)) + obstacle.height_m

    def solids(self) -> Solids:
        """The obstacles as world-frame primitives standing on the terrain."""
        cylinders = self.cylinders
        xy, radius, z = standing_cylinders(
            self.heightmap,
            [c.x_m for c in cylinders],
            [c.y_m for c in cylinders],
            [c.radius_m for c in cylinders],
            [c.height_m for c in cylinders],
        )
        boxes = self.all_boxes()
        box_xy, _, box_z = standing_cylinders(
            self.heightmap,
            [b.x_m for b in boxes],
            [b.y_m for b in boxes],
            np.zeros(len(boxes)),
            [b.height_m for b in boxes],
        )
        yaw = np.array([b.yaw_rad for b in boxes], np.float64)
        return Solids(
            cylinder_xy_m=xy,
            cylinder_radius_m=radius,
            cylinder_z_m=z,
            cylinder_reflectivity=np.array([c.reflectivity for c in cylinders], np.float64),
            box_xy_m=box_xy,
            box_half_m=np.array(
                [(b.length_m / 2, b.width_m / 2) for b in boxes], np.float64
            ).reshape(-1, 2),
            box_cos_sin=np.stack([np.cos(yaw), np.sin(yaw)], axis=1),
            box_z_m=box_z,
            box_reflectivity=np.array([b.reflectivity for b in boxes], np.float64),
        )

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary (extent, relief, slope, obstacle counts) for logs."""
        hm = self.heightmap
        return {
            "shape": list(hm.shape),
            "resolution_m": hm.resolution_m,
            "extent_m": [round(v, 3) for v in hm.extent_m],
            "relief_m": round(hm.relief_m, 3),
            "max_slope_deg": round(math.degrees(hm.max_slope_rad), 3),
            "cylinders": len(self.cylinders),
            "boxes": len(self.boxes),
            "fences": len(self.fences),
            "no_go": len(self.no_go),
        }
