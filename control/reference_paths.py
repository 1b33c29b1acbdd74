"""Reference paths for tracker tests, the bench's `straight` and `track` scenarios and the
tracker benchmark: straight lines, arcs, a lane change, a figure eight, and their joins.

Every builder returns points (N, 2) in metres, about every `step_m` of arc length (the lane
change every `step_m` of forward travel, so its gaps reach ~1.07 × `step_m`), starting
at `start` = (x, y, heading) — so pieces chain with `chain()` into one continuous path whose
heading never jumps.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Start = tuple[float, float, float]

#: Default sample spacing along every path (m).
STEP_M = 0.1


def _place(local: FloatArray, start: Start) -> FloatArray:
    x0, y0, heading = start
    c, s = math.cos(heading), math.sin(heading)
    return np.column_stack(
        (x0 + c * local[:, 0] - s * local[:, 1], y0 + s * local[:, 0] + c * local[:, 1])
    )


def straight(length_m: float, start: Start = (0.0, 0.0, 0.0), step_m: float = STEP_M) -> FloatArray:
    """A straight line of `length_m` along the start heading."""
    s = np.linspace(0.0, length_m, max(2, math.ceil(length_m / step_m) + 1))
    return _place(np.column_stack((s, np.zeros_like(s))), start)


def arc(
    radius_m: float,
    angle_rad: float,
    start: Start = (0.0, 0.0, 0.0),
    step_m: float = STEP_M,
) -> FloatArray:
    """A circular arc of `radius_m` turning by `angle_rad` (positive: to the left)."""
    length = radius_m * abs(angle_rad)
    t = np.linspace(0.0, abs(angle_rad), max(2, math.ceil(length / step_m) + 1))
    sign = math.copysign(1.0, angle_rad)
    local = np.column_stack((radius_m * np.sin(t), sign * radius_m * (1.0 - np.cos(t))))
    return _place(local, start)


def lane_change(
    offset_m: float,
    transition_m: float,
    lead_m: float = 5.0,
    start: Start = (0.0, 0.0, 0.0),
    step_m: float = STEP_M,
) -> FloatArray:
    """Straight `lead_m`, a smooth (cosine) sideways shift of `offset_m` over `transition_m`
    of forward travel, straight `lead_m` again."""
    x = np.arange(0.0, 2.0 * lead_m + transition_m + 0.5 * step_m, step_m)
    phase = np.clip((x - lead_m) / transition_m, 0.0, 1.0)
    y = offset_m * 0.5 * (1.0 - np.cos(math.pi * phase))
    return _place(np.column_stack((x, y)), start)


def figure_eight(
    radius_m: float, start: Start = (0.0, 0.0, 0.0), step_m: float = STEP_M
) -> FloatArray:
    """Two full circles of `radius_m`, left then right, meeting at the start (a figure eight:
    the path crosses itself there)."""
    left = arc(radius_m, math.tau, start, step_m)
    right = arc(radius_m, -math.tau, (float(left[-1, 0]), float(left[-1, 1]), start[2]), step_m)
    return np.vstack((left, right[1:]))


def end_pose(points_m: FloatArray) -> Start:
    """(x, y, heading) at the end of a path: where the next piece starts."""
    dx, dy = points_m[-1] - points_m[-2]
    return float(points_m[-1, 0]), float(points_m[-1, 1]), math.atan2(dy, dx)


def chain(*pieces: FloatArray) -> FloatArray:
    """Join pieces end to start (the first point of each later piece is dropped)."""
    return np.vstack([pieces[0], *(piece[1:] for piece in pieces[1:])])


def track(step_m: float = STEP_M) -> FloatArray:
    """The bench's `track` course: 10 m straight, a 20 m-radius 90° arc, a 3 m lane change,
    then a figure eight of 8 m radius (about 160 m in all)."""
    first = straight(10.0, step_m=step_m)
    bend = arc(20.0, math.pi / 2, end_pose(first), step_m)
    shift = lane_change(3.0, 12.0, 5.0, end_pose(bend), step_m)
    eight = figure_eight(8.0, end_pose(shift), step_m)
    return chain(first, bend, shift, eight)
