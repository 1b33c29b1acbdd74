"""The terrain ray march, compiled (numba): one scalar sphere-tracing loop per ray.

The vectorised numpy march paid ~20 array operations per iteration for every ray still
marching, and grazing rays keep a batch iterating 60 times or more: ≈ 0.9 ms per VLP-16
packet, most of a core at the device's 754 packets/s. Per ray in compiled code each step is a
few dozen flops, and the kernel releases the GIL (`nogil`), so the bench's other plant threads
run while the LiDAR casts. The maths is `raycast.cast_terrain`'s (its docstring and
`MarchSettings` say what each bound means); the compiled code is cached beside this file on
first use (`cache=True`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True, nogil=True, inline="always")
def _cell(
    cells: FloatArray, ny: int, nx: int, x0: float, y0: float, scale: float, x: float, y: float
) -> tuple[int, float, float]:
    """Flat cell index and the fractions (u, v) in it, clamped onto the grid."""
    fx = min(max((x - x0) * scale, 0.0), nx - 1.0)
    fy = min(max((y - y0) * scale, 0.0), ny - 1.0)
    i = min(int(fx), nx - 2)
    j = min(int(fy), ny - 2)
    return j * (nx - 1) + i, fx - i, fy - j


@numba.njit(cache=True, nogil=True, inline="always")
def _height(cells: FloatArray, k: int, u: float, v: float) -> float:
    return cells[k, 0] + cells[k, 1] * u + cells[k, 2] * v + cells[k, 3] * u * v


@numba.njit(cache=True, nogil=True)
def _bisect(
    cells: FloatArray,
    grid: tuple[int, int, float, float, float],
    ray: tuple[float, float, float, float, float, float],
    t_a: float,
    t_b: float,
    f_a: float,
    f_b: float,
    bracket_m: float,
) -> float:
    """Shrink the bracket (gap f_a ≥ 0 at t_a, f_b < 0 at t_b) to `bracket_m`, interpolate."""
    ny, nx, x0, y0, scale = grid
    ox, oy, oz, dx, dy, dz = ray
    width = max(t_b - t_a, bracket_m)
    for _ in range(max(0, math.ceil(math.log2(width / bracket_m)))):
        t_mid = 0.5 * (t_a + t_b)
        k, u, v = _cell(cells, ny, nx, x0, y0, scale, ox + t_mid * dx, oy + t_mid * dy)
        f_mid = oz + t_mid * dz - _height(cells, k, u, v)
        if f_mid >= 0:
            t_a, f_a = t_mid, f_mid
        else:
            t_b, f_b = t_mid, f_mid
    return t_a + (t_b - t_a) * f_a / (f_a - f_b)


@numba.njit(cache=True, nogil=True)
def march(
    cells: FloatArray,
    ny: int,
    nx: int,
    origin_x_m: float,
    origin_y_m: float,
    resolution_m: float,
    bounds: FloatArray,
    settings: FloatArray,
    origins: FloatArray,
    directions: FloatArray,
    t_end_m: FloatArray,
) -> FloatArray:
    """Range along each ray to the terrain (m), inf where none before `t_end_m`.

    `cells` is `TerrainTable.cells` (a, b, c, d, local slope tan per cell); `bounds` =
    (global slope tan, min height, max height, tile side m); `settings` = (max_skipped_m,
    min_step_floor_m, min_step_ceiling_m, accept_m, bracket_m, max_iterations).
    """
    slope, h_min, h_max, tile_m = bounds[0], bounds[1], bounds[2], bounds[3]
    max_skipped_m, floor_m, ceiling_m = settings[0], settings[1], settings[2]
    accept_m, bracket_m, max_iterations = settings[3], settings[4], int(settings[5])
    scale = 1.0 / resolution_m
    grid = (ny, nx, origin_x_m, origin_y_m, scale)
    n = origins.shape[0]
    result = np.full(n, np.inf)
    for r in range(n):
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = directions[r, 0], directions[r, 1], directions[r, 2]
        # A non-finite ray returns nothing: int() of a NaN cell coordinate would index
        # outside the table (numba does not bounds-check).
        finite = math.isfinite(ox) and math.isfinite(oy) and math.isfinite(oz)
        if not (finite and math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dz)):
            continue
        dxy = math.hypot(dx, dy)
        approach = slope * dxy - dz  # the fastest the gap to the terrain can close, per metre
        if dz < 0:
            t_top = (oz - h_max) / -dz
            t_bottom = (oz - h_min) / -dz
        else:
            t_top = 0.0 if oz <= h_max else np.inf
            t_bottom = np.inf
        t_lo = 0.0 if oz <= h_max else t_top
        t_climb = (h_max - oz) / dz if dz > 0 else np.inf  # above every crest after this
        t_hi = min(t_end_m[r], t_bottom, max(t_climb, 0.0))
        if not (t_lo <= t_hi and approach > 0):
            continue
        min_step = min(max(2 * max_skipped_m / (slope * dxy + abs(dz)), floor_m), ceiling_m)
        reach = tile_m / max(dxy, 1e-9)
        ray = (ox, oy, oz, dx, dy, dz)
        t, t_prev, f_prev = t_lo, -1.0, 0.0
        for _ in range(max_iterations):
            k, u, v = _cell(cells, ny, nx, origin_x_m, origin_y_m, scale, ox + t * dx, oy + t * dy)
            gap = oz + t * dz - _height(cells, k, u, v)
            if gap < 0:
                if t_prev >= 0:  # crossed since the last step
                    result[r] = _bisect(cells, grid, ray, t_prev, t, f_prev, gap, bracket_m)
                break  # (or started below the terrain: no return)
            if gap <= accept_m:
                # Within `accept_m` above the ground; along a grazing ray that can still be
                # short of the crossing. Step to where the local tangent plane meets the ray:
                # below the ground there, bisect; above, keep the point nearer the ground.
                gx = (cells[k, 1] + cells[k, 3] * v) * scale
                gy = (cells[k, 2] + cells[k, 3] * u) * scale
                closing = gx * dx + gy * dy - dz
                ahead = gap / closing if closing > 0 else 0.0
                t_1 = min(t + min(ahead, ceiling_m), t_hi)
                k1, u1, v1 = _cell(
                    cells, ny, nx, origin_x_m, origin_y_m, scale, ox + t_1 * dx, oy + t_1 * dy
                )
                gap_1 = oz + t_1 * dz - _height(cells, k1, u1, v1)
                if gap_1 < 0:
                    result[r] = _bisect(cells, grid, ray, t, t_1, gap, gap_1, bracket_m)
                else:
                    result[r] = t_1 if gap_1 <= gap else t
                break
            if t >= t_hi:
                break
            # The safe step: the larger of the global and the tile-local Lipschitz steps (the
            # local one only as far as its tiles reach), never below the minimum step.
            local_approach = max(cells[k, 4] * dxy - dz, 1e-12)
            step = max(min(gap / local_approach, reach), gap / approach, min_step)
            t_prev, f_prev = t, gap
            t = min(t + step, t_hi)
    return result
