"""The simulated trial's mission (§4.2): 5–12 waypoints about 25 m apart across the field.

Each waypoint lies `spacing_m` × U(1 − jitter, 1 + jitter) from the previous one (the first
from the start) in a random direction that keeps it `margin_m` inside the field; when 100
random directions all leave the field, the direction towards the field's centre is taken.
Deterministic for a numpy Generator.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Random directions tried per waypoint before heading for the field's centre.
_TRIES = 100


def random_waypoints(
    rng: np.random.Generator,
    *,
    start_m: tuple[float, float],
    bounds_m: tuple[float, float, float, float],
    min_count: int = 5,
    max_count: int = 12,
    spacing_m: float = 25.0,
    jitter_ratio: float = 0.2,
    margin_m: float = 5.0,
) -> FloatArray:
    """Waypoints (N, 2) in the field `bounds_m` = (x_min, x_max, y_min, y_max) (m).

    Raises:
        ValueError: counts out of order, a non-positive spacing, or a field smaller than
            its margins.
    """
    if not 1 <= min_count <= max_count:
        raise ValueError(f"need 1 ≤ min_count ≤ max_count, got {min_count}, {max_count}")
    if not spacing_m > 0.0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    x_min, x_max, y_min, y_max = bounds_m
    lo = np.array([x_min + margin_m, y_min + margin_m])
    hi = np.array([x_max - margin_m, y_max - margin_m])
    if np.any(hi <= lo):
        raise ValueError(f"field {bounds_m} is smaller than its margins ({margin_m} m)")
    centre = 0.5 * (lo + hi)
    count = int(rng.integers(min_count, max_count + 1))
    points = np.empty((count, 2))
    previous = np.clip(np.asarray(start_m, dtype=np.float64), lo, hi)
    for index in range(count):
        distance = spacing_m * rng.uniform(1.0 - jitter_ratio, 1.0 + jitter_ratio)
        for _ in range(_TRIES):
            angle = rng.uniform(0.0, math.tau)
            candidate = previous + distance * np.array([math.cos(angle), math.sin(angle)])
            if np.all(candidate >= lo) and np.all(candidate <= hi):
                break
        else:
            towards = centre - previous
            norm = float(np.hypot(*towards))
            step = towards / norm * min(distance, norm) if norm > 0 else np.zeros(2)
            candidate = np.clip(previous + step, lo, hi)
        points[index] = candidate
        previous = candidate
    return points
