"""The path-tracker interface and the reference-path geometry every tracker shares.

A tracker turns the latest pose and a reference path into a body twist for the swerve
kinematics: `update(pose, path, speed_ref_mps) -> TrackerOutput`. Trackers are plain objects
(no threads); the control loop calls one per tick and may swap them at runtime, calling
`reset()` on the one it switches to.

`PathGeometry` is a polyline with its arc length: projection of a point (signed cross-track
error, left of the direction of travel positive), points, headings and curvature at an arc
length. Projection searches a window around the previous arc length when given one, so a
figure eight's crossing cannot make the tracker jump to the other lobe.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from swagbot_hw.messages import Path, Pose, Twist

FloatArray = npt.NDArray[np.float64]


class TrackerStatus(enum.Enum):
    """What a tracker's last update did."""

    OK = "ok"  # tracking
    GOAL_REACHED = "goal_reached"  # at the end of the path: zero twist
    NO_PATH = "no_path"  # path too short or empty: zero twist
    FALLBACK = "fallback"  # the primary method failed or overran; a fallback produced the twist
    FAILED = "failed"  # nothing usable: zero twist, the control loop holds


@dataclass(frozen=True)
class TrackerOutput:
    """One tracker update: the twist to drive, and how it was obtained."""

    twist: Twist
    status: TrackerStatus
    solve_time_s: float = 0.0
    cross_track_m: float = math.nan
    speed_ref_mps: float = 0.0
    note: str = ""


class Tracker(Protocol):
    """A path tracker (pure pursuit + PID, RHEC)."""

    name: str

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput: ...

    def reset(self) -> None: ...


def zero_output(stamp_s: float, status: TrackerStatus, note: str = "") -> TrackerOutput:
    """A zero twist with `status` (no path, goal reached, failure)."""
    return TrackerOutput(Twist(stamp_s, 0.0, 0.0, 0.0), status, note=note)


@dataclass(frozen=True)
class Projection:
    """Where a point lies relative to the path."""

    s_m: float  # arc length of the closest point
    cross_track_m: float  # signed distance, left of the direction of travel positive
    heading_rad: float  # path direction at the closest point
    segment: int  # index of the segment holding the closest point
    point_m: tuple[float, float]  # the closest point


class PathGeometry:
    """A polyline reference path with arc length (points (N, 2), N ≥ 2, m).

    Consecutive duplicate points are dropped. Curvature at a point is estimated from the
    heading change over about `curvature_window_m` of arc length centred on it.

    Raises:
        ValueError: fewer than two distinct points, or a non-finite coordinate.
    """

    def __init__(self, points_m: npt.ArrayLike, curvature_window_m: float = 1.0) -> None:
        points = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(points)):
            raise ValueError("path has a non-finite point")
        if points.shape[0] >= 2:
            keep = np.concatenate(([True], np.any(np.diff(points, axis=0) != 0.0, axis=1)))
            points = points[keep]
        if points.shape[0] < 2:
            raise ValueError("path needs at least two distinct points")
        self.points_m = points
        deltas = np.diff(points, axis=0)
        self.segment_lengths_m = np.hypot(deltas[:, 0], deltas[:, 1])
        self.s_m = np.concatenate(([0.0], np.cumsum(self.segment_lengths_m)))
        self.headings_rad = np.arctan2(deltas[:, 1], deltas[:, 0])
        self._unit = deltas / self.segment_lengths_m[:, None]
        self.curvature_window_m = curvature_window_m

    @property
    def length_m(self) -> float:
        """Total arc length (m)."""
        return float(self.s_m[-1])

    def project(
        self, x_m: float, y_m: float, s_hint_m: float | None = None, window_m: float = math.inf
    ) -> Projection:
        """The closest point of the path to (x, y), searched within `window_m` of `s_hint_m`
        (behind it by at most a quarter of the window) when a hint is given."""
        first, last = 0, self.segment_lengths_m.shape[0]
        lo, hi = -math.inf, math.inf
        if s_hint_m is not None and math.isfinite(window_m):
            lo = s_hint_m - 0.25 * window_m
            hi = s_hint_m + window_m
            first = max(0, int(np.searchsorted(self.s_m, lo, side="right")) - 1)
            last = min(last, int(np.searchsorted(self.s_m, hi, side="left")))
            last = max(last, first + 1)
        starts = self.points_m[first:last]
        unit = self._unit[first:last]
        lengths = self.segment_lengths_m[first:last]
        rel = np.array([x_m, y_m]) - starts
        # Only the part of each segment inside the window counts: a long straight leg must
        # not let the projection leap along it to a far part of the path.
        seg_s = self.s_m[first:last]
        along_lo = np.clip(lo - seg_s, 0.0, lengths)
        along_hi = np.clip(hi - seg_s, along_lo, lengths)
        along = np.clip(np.einsum("ij,ij->i", rel, unit), along_lo, along_hi)
        closest = starts + unit * along[:, None]
        dist2 = np.sum((np.array([x_m, y_m]) - closest) ** 2, axis=1)
        best = int(np.argmin(dist2))
        segment = first + best
        u = unit[best]
        r = rel[best]
        cross = float(u[0] * r[1] - u[1] * r[0])
        point = closest[best]
        return Projection(
            float(self.s_m[segment] + along[best]),
            cross,
            float(self.headings_rad[segment]),
            segment,
            (float(point[0]), float(point[1])),
        )

    def _segment_at(self, s_m: float) -> int:
        index = int(np.searchsorted(self.s_m, s_m, side="right")) - 1
        return min(max(index, 0), self.segment_lengths_m.shape[0] - 1)

    def point_at(self, s_m: float) -> tuple[float, float]:
        """The point at arc length `s_m` (clamped to the path)."""
        s = min(max(s_m, 0.0), self.length_m)
        segment = self._segment_at(s)
        point = self.points_m[segment] + self._unit[segment] * (s - self.s_m[segment])
        return float(point[0]), float(point[1])

    def heading_at(self, s_m: float) -> float:
        """Path direction (rad) at arc length `s_m`."""
        return float(self.headings_rad[self._segment_at(min(max(s_m, 0.0), self.length_m))])

    def curvature_at(self, s_m: float) -> float:
        """Signed curvature (1/m, left turns positive) around arc length `s_m`: the heading
        change between the segments `curvature_window_m` apart, over their midpoints' distance
        (zero inside one straight segment)."""
        half = 0.5 * self.curvature_window_m
        seg0, seg1 = self._segment_at(s_m - half), self._segment_at(s_m + half)
        if seg0 == seg1:
            return 0.0
        mid0 = self.s_m[seg0] + 0.5 * self.segment_lengths_m[seg0]
        mid1 = self.s_m[seg1] + 0.5 * self.segment_lengths_m[seg1]
        turn = math.remainder(self.headings_rad[seg1] - self.headings_rad[seg0], math.tau)
        return float(turn / (mid1 - mid0))
