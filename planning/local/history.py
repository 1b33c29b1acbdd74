"""Agent histories for the local planners: tracks at any rate in, fixed-step histories out.

Perception publishes tracks at 5–10 Hz on its own clock; the response models want each
agent's last `observed_steps` positions at the planning step's spacing (§3.3: 12 × 200 ms),
the newest at the planning stamp. `AgentHistoryBuffer` keeps every live track's recent
positions and resamples them:

- inside a track's samples: linear interpolation between the two samples around each stamp;
- before the track began: constant velocity backwards from its first position, at the
  velocity of its first samples ("agents observed for fewer steps are filled in with
  constant velocity", §3.3); a track seen once is filled in standing still;
- after its last sample (a planning stamp between two perception updates): constant velocity
  forwards, at the velocity of its last samples;
- a track not updated for `stale_after_s` is dropped (the tracker deleted it, or perception
  stopped): it is left out of the observations and forgotten at the next update.

Velocities are least-squares slopes over the samples of the first or last `velocity_window_s`
of the track (its own stamps, which need not be regular), not the tracker's Kalman velocity:
the planner's constant-velocity model fits its velocity to the same histories, so the
fill-in agrees with what it will predict. Only `position_m` (x, y) and `size_m` (the
footprint) of a `Track` are read.

Pure: no clock but the stamps given; not thread-safe (one planning thread owns it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from planning.local.base import AgentObservation
from swagbot_hw.messages import Track

FloatArray = npt.NDArray[np.float64]


@dataclass
class _TrackSamples:
    """One track's samples, oldest first."""

    stamps_s: list[float] = field(default_factory=list)
    xy_m: list[tuple[float, float]] = field(default_factory=list)
    radius_m: float = 0.5

    @property
    def last_stamp_s(self) -> float:
        return self.stamps_s[-1]

    def add(self, stamp_s: float, x_m: float, y_m: float) -> bool:
        """Append a sample; a sample at the last stamp replaces it. False (ignored) when
        older than the last."""
        if self.stamps_s and stamp_s < self.stamps_s[-1]:
            return False
        if self.stamps_s and stamp_s == self.stamps_s[-1]:
            self.xy_m[-1] = (x_m, y_m)
            return True
        self.stamps_s.append(stamp_s)
        self.xy_m.append((x_m, y_m))
        return True

    def trim_before(self, oldest_s: float) -> None:
        """Drop the samples older than `oldest_s`, keeping one at or before it (so that
        stamps just after `oldest_s` still interpolate) and at least the last."""
        keep_from = 0
        while keep_from + 1 < len(self.stamps_s) and self.stamps_s[keep_from + 1] <= oldest_s:
            keep_from += 1
        if keep_from:
            del self.stamps_s[:keep_from]
            del self.xy_m[:keep_from]


def fitted_velocity(stamps_s: FloatArray, xy_m: FloatArray) -> FloatArray:
    """Least-squares velocity (2,) (m/s) of (x, y) samples at `stamps_s`; zero when fewer
    than two samples or they share one stamp."""
    if stamps_s.shape[0] < 2:
        return np.zeros(2)
    t = stamps_s - stamps_s.mean()
    spread = float(t @ t)
    if spread <= 0.0:
        return np.zeros(2)
    return np.asarray(t @ (xy_m - xy_m.mean(axis=0)) / spread, np.float64)


class AgentHistoryBuffer:
    """Every live track's recent positions, resampled at the planning step (module docstring).

    Args:
        stale_after_s: a track not updated for this long is dropped (s).
        retain_s: samples older than this before the newest update are forgotten (s); at
            least the longest history asked for (`observed_steps` × `step_s`).
        velocity_window_s: fill-in velocities are fitted over this much of a track's first
            or last samples (s).
        min_radius_m: an agent's radius is half the diagonal of its track's footprint, at
            least this (the paper's agent radius) ...
        max_radius_m: ... and at most this (a cluster merged with a bush is not a wall).

    Raises:
        ValueError: a non-positive time, radii out of order.
    """

    def __init__(
        self,
        stale_after_s: float = 1.0,
        retain_s: float = 5.0,
        velocity_window_s: float = 0.6,
        min_radius_m: float = 0.5,
        max_radius_m: float = 1.5,
    ) -> None:
        for name, value in (
            ("stale_after_s", stale_after_s),
            ("retain_s", retain_s),
            ("velocity_window_s", velocity_window_s),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not 0.0 < min_radius_m <= max_radius_m:
            raise ValueError(
                f"need 0 < min_radius_m ≤ max_radius_m, got {min_radius_m}, {max_radius_m}"
            )
        self.stale_after_s = float(stale_after_s)
        self.retain_s = float(retain_s)
        self.velocity_window_s = float(velocity_window_s)
        self.min_radius_m = float(min_radius_m)
        self.max_radius_m = float(max_radius_m)
        self._tracks: dict[int, _TrackSamples] = {}
        #: Samples ignored since start-up: older than their track's last, or not finite.
        self.ignored_samples_count = 0

    def __len__(self) -> int:
        """Tracks held (stale ones included until the next update drops them)."""
        return len(self._tracks)

    def clear(self) -> None:
        """Forget every track."""
        self._tracks.clear()

    def update(self, stamp_s: float, tracks: Sequence[Track]) -> None:
        """Add the tracks of one perception output stamped `stamp_s` (monotonic s); drop
        tracks not updated for `stale_after_s` and samples older than `retain_s`."""
        for track in tracks:
            x_m, y_m = float(track.position_m[0]), float(track.position_m[1])
            if not (math.isfinite(stamp_s) and math.isfinite(x_m) and math.isfinite(y_m)):
                self.ignored_samples_count += 1
                continue
            samples = self._tracks.setdefault(track.track_id, _TrackSamples())
            if not samples.add(stamp_s, x_m, y_m):
                self.ignored_samples_count += 1
                continue
            half_diagonal_m = 0.5 * math.hypot(track.size_m[0], track.size_m[1])
            if math.isfinite(half_diagonal_m):
                samples.radius_m = min(max(half_diagonal_m, self.min_radius_m), self.max_radius_m)
            else:
                samples.radius_m = self.min_radius_m
        newest_s = max((s.last_stamp_s for s in self._tracks.values()), default=stamp_s)
        for track_id in [
            track_id
            for track_id, samples in self._tracks.items()
            if samples.last_stamp_s < newest_s - self.stale_after_s
        ]:
            del self._tracks[track_id]
        for samples in self._tracks.values():
            samples.trim_before(newest_s - self.retain_s)

    def observations(self, now_s: float, steps: int, step_s: float) -> list[AgentObservation]:
        """Each live track's positions at now_s − (steps − 1 − k)·step_s, k = 0 … steps − 1
        (oldest first, the last at `now_s`), ordered by track id.

        Raises:
            ValueError: steps < 1 or step_s ≤ 0.
        """
        if steps < 1:
            raise ValueError(f"steps must be ≥ 1, got {steps}")
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"step_s must be > 0, got {step_s}")
        times_s = now_s - step_s * np.arange(steps - 1, -1, -1, dtype=np.float64)
        observations = []
        for track_id in sorted(self._tracks):
            samples = self._tracks[track_id]
            if samples.last_stamp_s < now_s - self.stale_after_s:
                continue
            history = self._resample(samples, times_s)
            observations.append(AgentObservation(track_id, history, samples.radius_m))
        return observations

    def _resample(self, samples: _TrackSamples, times_s: FloatArray) -> FloatArray:
        stamps = np.asarray(samples.stamps_s, np.float64)
        xy = np.asarray(samples.xy_m, np.float64).reshape(-1, 2)
        history = np.column_stack(
            [np.interp(times_s, stamps, xy[:, 0]), np.interp(times_s, stamps, xy[:, 1])]
        )
        before = times_s < stamps[0]
        if before.any():
            head = stamps <= stamps[0] + self.velocity_window_s
            velocity = fitted_velocity(stamps[head], xy[head])
            history[before] = xy[0] + np.outer(times_s[before] - stamps[0], velocity)
        after = times_s > stamps[-1]
        if after.any():
            tail = stamps >= stamps[-1] - self.velocity_window_s
            velocity = fitted_velocity(stamps[tail], xy[tail])
            history[after] = xy[-1] + np.outer(times_s[after] - stamps[-1], velocity)
        return np.asarray(history, np.float64)
