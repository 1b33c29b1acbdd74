"""The paper's trial metrics (§4.3, Figs. 11–14) from ground-truth samples.

Fed one ground-truth sample per plant step (`TrialRecorder.add`), the recorder cuts the trial
into windows of 1 s (§4.3, metric 3: "the average velocity across every 1 second period …
against the maximum number of agents detected within the same period") and measures in each:

1. **distance to the closest agent** beyond the robot's body: centre distance − body radius
   (§5: "This distance excludes an additional 1.5 m radius from the robot's centre"); the
   agent's radius is *not* subtracted unless `MetricSettings.subtract_agent_radius`;
2. **energy per metre gained towards the goal** (J/m): the window's energy / its progress;
3. **velocity towards the goal** (m/s): progress / window length, progress being
   d_goal(start) − d_goal(end) to the same goal;
4. **deviation from the reference path**: time-mean (and max) of the distance to the
   reference polyline;

against the **number of agents within 8 m** (centre distance), the *maximum* over the window
as the paper says. `summarise_windows` gives the medians and Q1/Q3 per agent count (Figs.
12–14), `closest_agent_histogram` the histogram of Fig. 11 over every sample with an agent
within 8 m. Definitions, edge cases and the interpretations made are in `docs/metrics.md`.

Pure Python + numpy, no I/O, no threads: a few small numpy operations per sample (the
agents' distances and the path's segments), fit for the plant's 10–100 Hz.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from swagbot_hw.errors import SwagbotError

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

#: Why a window ended: its time was up, the goal changed inside it, or the trial ended.
EndReason = Literal["elapsed", "goal_change", "end_of_trial"]

#: Slack (s) on the window length: sample stamps that are sums of float periods land a few ulp
#: short of the 1 s boundary, and must still close the window there.
_TIME_SLACK_S = 1e-6


class MetricsError(SwagbotError, ValueError):
    """A sample or setting the metrics cannot use (time going backwards, bad shapes, …)."""


@dataclass(frozen=True)
class MetricSettings:
    """How the trial is cut and measured; the defaults are the paper's (§4.2, §4.3, §5)."""

    window_s: float = 1.0
    """Window length (s), > 0: "every 1 second period" (§4.3, metric 3)."""
    vicinity_radius_m: float = 8.0
    """Agents whose centre lies within this distance of the robot's centre are counted (m);
    "agents within 8 m" of Figs. 11–14."""
    progress_epsilon_m: float = 0.01
    """J/m is undefined (None) in a window whose progress towards the goal is at most this (m),
    ≥ 0: energy over ~zero or negative progress is no ratio."""
    subtract_agent_radius: bool = False
    """Also subtract each agent's radius from the closest-agent distance (edge to edge).
    Off: the paper's text subtracts only the robot's 1.5 m body."""
    goal_change_m: float = 1e-3
    """The goal counts as changed when it moves more than this (m), ≥ 0."""

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.window_s) and self.window_s > 0.0):
            problems.append(f"window_s must be finite and > 0, got {self.window_s}")
        if not (math.isfinite(self.vicinity_radius_m) and self.vicinity_radius_m > 0.0):
            problems.append(
                f"vicinity_radius_m must be finite and > 0, got {self.vicinity_radius_m}"
            )
        if not (math.isfinite(self.progress_epsilon_m) and self.progress_epsilon_m >= 0.0):
            problems.append(
                f"progress_epsilon_m must be finite and ≥ 0, got {self.progress_epsilon_m}"
            )
        if not (math.isfinite(self.goal_change_m) and self.goal_change_m >= 0.0):
            problems.append(f"goal_change_m must be finite and ≥ 0, got {self.goal_change_m}")
        if problems:
            raise MetricsError("; ".join(problems))


@dataclass(frozen=True)
class WindowRow:
    """One window of the trial (§4.3). Plain fields: `to_dict()` is JSON/CSV ready.

    Quantities that do not exist in the window are None (no goal, no path, no agent).
    """

    start_s: float
    """Stamp of the window's first sample (s)."""
    end_s: float
    """Stamp of its last sample (s); the next window starts at this same sample."""
    duration_s: float
    """end_s − start_s (s)."""
    samples: int
    """Samples in [start_s, end_s], both ends included."""
    end_reason: EndReason
    """"elapsed" (a full window), "goal_change" (cut short by a new goal: the progress before
    the change is to the old goal), "end_of_trial"."""
    complete: bool
    """The window lasts the full `window_s` (within 1 µs); summaries skip the others by default."""
    goal_x_m: float | None
    """The goal (waypoint) the robot was heading to in this window, x (m); None: no goal."""
    goal_y_m: float | None
    """… y (m)."""
    agents_in_vicinity_count: int
    """Maximum over the window's samples of the agents within `vicinity_radius_m`."""
    goal_distance_start_m: float | None
    """Distance from the robot's centre to the goal at start_s (m)."""
    goal_distance_end_m: float | None
    """… at end_s, to the same goal (m)."""
    progress_m: float | None
    """goal_distance_start_m − goal_distance_end_m (m); negative when moving away."""
    velocity_to_goal_mps: float | None
    """progress_m / duration_s (m/s), metric 3."""
    energy_j: float
    """Energy drawn in the window (J): the power samples integrated by the trapezoid rule."""
    j_per_m_to_goal: float | None
    """energy_j / progress_m (J/m), metric 2; None when progress_m ≤ progress_epsilon_m."""
    path_deviation_mean_m: float | None
    """Time-mean distance from the robot's centre to the reference path (m), metric 4."""
    path_deviation_max_m: float | None
    """Largest such distance at a sample of the window (m)."""
    closest_agent_m: float | None
    """Smallest distance beyond the body to any agent at a sample of the window (m), metric 1;
    negative when an agent is inside the body's circle."""
    distance_travelled_m: float
    """Length of the straight segments between the window's positions (m)."""
    mean_speed_mps: float
    """Time-mean of |velocity| over the window (m/s)."""

    def to_dict(self) -> dict[str, Any]:
        """The row as a plain dict (JSON, CSV, Parquet)."""
        return asdict(self)


@dataclass(frozen=True)
class LegRow:
    """One goal leg: from the sample a goal appears to the sample it is replaced (or the end).

    The per-waypoint reading of metric 2 ("the energy required to reach a waypoint,
    normalised … as J/m gained towards goal", §5).
    """

    goal_x_m: float
    """The leg's goal, x (m)."""
    goal_y_m: float
    """… y (m)."""
    start_s: float
    """First sample with this goal (s)."""
    end_s: float
    """Sample where the next goal appeared, or the last sample (s)."""
    goal_distance_start_m: float
    """Distance to the goal at start_s (m)."""
    goal_distance_end_m: float
    """Distance to the goal at end_s (m)."""
    progress_m: float
    """goal_distance_start_m − goal_distance_end_m (m)."""
    energy_j: float
    """Energy drawn over the leg (J)."""
    j_per_m_to_goal: float | None
    """energy_j / progress_m (J/m); None when progress_m ≤ progress_epsilon_m."""
    ended_by_goal_change: bool
    """False for the leg still open when the trial ended."""

    def to_dict(self) -> dict[str, Any]:
        """The row as a plain dict."""
        return asdict(self)


@dataclass(frozen=True)
class Quartiles:
    """Median and quartiles of a set of values (numpy's linear interpolation); None when n = 0."""

    n: int
    median: float | None
    q1: float | None
    q3: float | None

    @classmethod
    def of(cls, values: Sequence[float]) -> Quartiles:
        """Quartiles of `values` (finite floats)."""
        if not values:
            return cls(0, None, None, None)
        q1, median, q3 = (float(q) for q in np.percentile(np.asarray(values), [25.0, 50.0, 75.0]))
        return cls(len(values), median, q1, q3)


@dataclass(frozen=True)
class DensityBin:
    """The windows with one count of agents within 8 m (or all of them), Figs. 12–14."""

    agents_in_vicinity_count: int | None
    """The bin's count; the top bin holds every count ≥ it when lumped; None: all windows."""
    windows: int
    """Windows in the bin."""
    velocity_to_goal_mps: Quartiles
    """Metric 3 over the windows with a goal."""
    j_per_m_to_goal: Quartiles
    """Metric 2 over the windows where it is defined."""
    j_per_m_undefined_windows: int
    """Windows with a goal whose progress was ≤ progress_epsilon_m (J/m undefined)."""
    pooled_j_per_m_to_goal: float | None
    """Σ energy / Σ progress over the bin's windows with a goal (J/m): keeps the energy
    of the stationary windows the median leaves out; None when Σ progress ≤ 0."""
    path_deviation_m: Quartiles
    """Metric 4 (window time-means) over the windows with a path."""
    closest_agent_m: Quartiles
    """Metric 1 (window minima) over the windows with an agent."""

    def to_dict(self) -> dict[str, Any]:
        """The bin as nested plain dicts."""
        return asdict(self)


@dataclass(frozen=True)
class TrialSummary:
    """A trial's metrics: all windows, and binned by the agents within 8 m."""

    windows: int
    """Windows summarised."""
    partial_windows_skipped: int
    """Windows shorter than `window_s` left out (goal changes, the trial's end)."""
    overall: DensityBin
    """Every summarised window."""
    by_agents_in_vicinity: tuple[DensityBin, ...]
    """One bin per count 0, 1, 2, … up to the largest seen (empty bins included)."""

    def to_dict(self) -> dict[str, Any]:
        """The summary as nested plain dicts."""
        return asdict(self)


@dataclass(frozen=True)
class Histogram:
    """A histogram as percentages of occurrence (Fig. 11)."""

    edges_m: tuple[float, ...]
    """Bin edges (m), len = len(percent) + 1; bins are [left, right), the last [left, right]."""
    counts: tuple[int, ...]
    """Samples per bin."""
    percent: tuple[float, ...]
    """100 · counts / total, total counting the samples outside the edges too."""
    below_count: int
    """Samples below the first edge (e.g. an agent inside the body's circle)."""
    above_count: int
    """Samples above the last edge."""
    total: int
    """All samples."""

    def to_dict(self) -> dict[str, Any]:
        """The histogram as a plain dict."""
        return asdict(self)


# --- geometry --------------------------------------------------------------------------------


def cross_track_distance_m(path_m: ArrayLike, points_m: ArrayLike) -> FloatArray:
    """Distance (m) from each point (..., 2) to the polyline `path_m` (M, 2), M ≥ 1.

    Unsigned, to the nearest point of any segment (ends included), so a path that loops or
    doubles back is handled; a single vertex is a point.

    Raises:
        MetricsError: when the path is not (M ≥ 1, 2) or not finite.
    """
    segments = _PathSegments(path_m)
    points = np.asarray(points_m, dtype=np.float64)
    flat = points.reshape(-1, 2)
    out = np.array([segments.distance_m(float(x), float(y)) for x, y in flat])
    result: FloatArray = out.reshape(points.shape[:-1])
    return result


class _PathSegments:
    """A polyline's segments, precomputed for one-point distance queries."""

    def __init__(self, path_m: ArrayLike) -> None:
        path = np.asarray(path_m, dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 1:
            raise MetricsError(f"reference path must be (M ≥ 1, 2), got shape {path.shape}")
        if not np.all(np.isfinite(path)):
            raise MetricsError("reference path has non-finite vertices")
        if path.shape[0] == 1:
            path = np.vstack([path, path])
        self.ax, self.ay = path[:-1, 0].copy(), path[:-1, 1].copy()
        self.ux, self.uy = np.diff(path[:, 0]), np.diff(path[:, 1])
        length2 = self.ux * self.ux + self.uy * self.uy
        # A repeated vertex is a zero-length segment: its distance is to its point (t = 0).
        self.inv_length2 = np.divide(1.0, length2, out=np.zeros_like(length2), where=length2 > 0)

    def distance_m(self, x: float, y: float) -> float:
        dx = x - self.ax
        dy = y - self.ay
        t = (dx * self.ux + dy * self.uy) * self.inv_length2
        np.clip(t, 0.0, 1.0, out=t)
        ex = dx - t * self.ux
        ey = dy - t * self.uy
        return math.sqrt(float(np.min(ex * ex + ey * ey)))


# --- the recorder ----------------------------------------------------------------------------


@dataclass
class _Sample:
    """What one sample contributes to the windows (private)."""

    t_s: float
    x_m: float
    y_m: float
    speed_mps: float
    power_w: float
    deviation_m: float | None
    vicinity_count: int
    closest_m: float | None


class _Window:
    """A window being accumulated (private, mutable)."""

    def __init__(self, first: _Sample, goal: tuple[float, float] | None) -> None:
        self.start_s = first.t_s
        self.goal = goal
        self.goal_distance_start_m = None if goal is None else _distance(first, goal)
        self.samples = 1
        self.energy_j = 0.0
        self.deviation_integral = 0.0
        self.deviation_time_s = 0.0
        self.deviation_max_m = first.deviation_m
        self.vicinity_max = first.vicinity_count
        self.closest_m = first.closest_m
        self.travelled_m = 0.0
        self.speed_integral = 0.0
        self.last = first

    def extend(self, sample: _Sample) -> None:
        last = self.last
        dt = sample.t_s - last.t_s
        self.samples += 1
        self.energy_j += 0.5 * (last.power_w + sample.power_w) * dt
        self.speed_integral += 0.5 * (last.speed_mps + sample.speed_mps) * dt
        self.travelled_m += math.hypot(sample.x_m - last.x_m, sample.y_m - last.y_m)
        if sample.deviation_m is not None:
            if last.deviation_m is not None:
                self.deviation_integral += 0.5 * (last.deviation_m + sample.deviation_m) * dt
                self.deviation_time_s += dt
            if self.deviation_max_m is None or sample.deviation_m > self.deviation_max_m:
                self.deviation_max_m = sample.deviation_m
        self.vicinity_max = max(self.vicinity_max, sample.vicinity_count)
        if sample.closest_m is not None and (
            self.closest_m is None or sample.closest_m < self.closest_m
        ):
            self.closest_m = sample.closest_m
        self.last = sample

    def close(self, reason: EndReason, settings: MetricSettings) -> WindowRow:
        last = self.last
        duration = last.t_s - self.start_s
        progress = velocity = j_per_m = end_distance = None
        if self.goal is not None and self.goal_distance_start_m is not None:
            end_distance = _distance(last, self.goal)
            progress = self.goal_distance_start_m - end_distance
            velocity = progress / duration if duration > 0.0 else None
            j_per_m = self.energy_j / progress if progress > settings.progress_epsilon_m else None
        if self.deviation_time_s > 0.0:
            deviation_mean: float | None = self.deviation_integral / self.deviation_time_s
        else:
            deviation_mean = self.deviation_max_m  # one sample with a path: its own value
        return WindowRow(
            start_s=self.start_s,
            end_s=last.t_s,
            duration_s=duration,
            samples=self.samples,
            end_reason=reason,
            complete=duration >= settings.window_s - _TIME_SLACK_S,
            goal_x_m=None if self.goal is None else self.goal[0],
            goal_y_m=None if self.goal is None else self.goal[1],
            agents_in_vicinity_count=self.vicinity_max,
            goal_distance_start_m=self.goal_distance_start_m,
            goal_distance_end_m=end_distance,
            progress_m=progress,
            velocity_to_goal_mps=velocity,
            energy_j=self.energy_j,
            j_per_m_to_goal=j_per_m,
            path_deviation_mean_m=deviation_mean,
            path_deviation_max_m=self.deviation_max_m,
            closest_agent_m=self.closest_m,
            distance_travelled_m=self.travelled_m,
            mean_speed_mps=self.speed_integral / duration if duration > 0.0 else last.speed_mps,
        )


class _Leg:
    """A goal leg being accumulated (private, mutable)."""

    def __init__(self, first: _Sample, goal: tuple[float, float]) -> None:
        self.goal = goal
        self.start_s = first.t_s
        self.goal_distance_start_m = _distance(first, goal)
        self.energy_j = 0.0
        self.last = first

    def extend(self, sample: _Sample) -> None:
        self.energy_j += 0.5 * (self.last.power_w + sample.power_w) * (sample.t_s - self.last.t_s)
        self.last = sample

    def close(self, by_goal_change: bool, settings: MetricSettings) -> LegRow:
        end_distance = _distance(self.last, self.goal)
        progress = self.goal_distance_start_m - end_distance
        return LegRow(
            goal_x_m=self.goal[0],
            goal_y_m=self.goal[1],
            start_s=self.start_s,
            end_s=self.last.t_s,
            goal_distance_start_m=self.goal_distance_start_m,
            goal_distance_end_m=end_distance,
            progress_m=progress,
            energy_j=self.energy_j,
            j_per_m_to_goal=(
                self.energy_j / progress if progress > settings.progress_epsilon_m else None
            ),
            ended_by_goal_change=by_goal_change,
        )


def _distance(sample: _Sample, goal: tuple[float, float]) -> float:
    return math.hypot(goal[0] - sample.x_m, goal[1] - sample.y_m)


class TrialRecorder:
    """Cuts a trial's ground truth into the paper's 1 s windows and measures them (§4.3).

    Call `add` once per plant step with strictly increasing stamps, `finish` at the end; read
    `windows`, `legs`, `closest_agent_samples_m`, `summary()`. Windows abut: the sample that
    ends one starts the next, so every step's energy belongs to exactly one window.

    When the goal changes at a sample, the open window ends *at that sample* with its
    progress measured to the old goal (the robot's position there, the old waypoint), and the
    next window starts there with the new goal: no window ever compares distances to two
    different goals, so a waypoint switch never shows as a jump in progress, and no step is
    lost. Such a shortened window is `complete = False`; `summary()` leaves it out by default.
    """

    def __init__(
        self,
        body_radius_m: float,
        reference_path_m: ArrayLike | None = None,
        settings: MetricSettings | None = None,
    ) -> None:
        """
        Args:
            body_radius_m: radius of the robot's body (m), `robot.body_radius_m` (1.5 m, §4.2).
            reference_path_m: the reference polyline (M, 2) in the world frame (m), or None
                (no deviation metric until `set_reference_path`).
            settings: windowing and definitions; the paper's by default.

        Raises:
            MetricsError: a negative or non-finite body radius, a malformed path.
        """
        if not (math.isfinite(body_radius_m) and body_radius_m >= 0.0):
            raise MetricsError(f"body_radius_m must be finite and ≥ 0, got {body_radius_m}")
        self.body_radius_m = body_radius_m
        self.settings = settings or MetricSettings()
        self._path: _PathSegments | None = None
        if reference_path_m is not None:
            self.set_reference_path(reference_path_m)
        self._windows: list[WindowRow] = []
        self._legs: list[LegRow] = []
        self._closest = array("d")
        self._window: _Window | None = None
        self._leg: _Leg | None = None
        self._last_t_s: float | None = None
        self._finished = False

    def set_reference_path(self, reference_path_m: ArrayLike | None) -> None:
        """Replace the reference polyline (M, 2) (m), e.g. per goal leg; None removes it.

        Raises:
            MetricsError: when the path is not (M ≥ 1, 2) or has non-finite vertices.
        """
        self._path = None if reference_path_m is None else _PathSegments(reference_path_m)

    def add(
        self,
        t_s: float,
        position_m: tuple[float, float],
        velocity_mps: tuple[float, float],
        power_w: float,
        goal_m: tuple[float, float] | None,
        agents_m: ArrayLike | None = None,
        agent_radii_m: ArrayLike | float = 0.0,
    ) -> WindowRow | None:
        """Record one ground-truth sample; returns the window it closed, if any.

        Args:
            t_s: sample stamp (s), strictly increasing.
            position_m: robot centre (x, y) in the world frame (m).
            velocity_mps: robot velocity (vx, vy) in the world frame (m/s).
            power_w: power drawn at this instant (W), e.g. `PowerModel.power_w`.
            goal_m: the waypoint the robot is heading to (x, y) (m), None when it has none.
            agents_m: agent centres (N, 2) (m), None or empty for no agents.
            agent_radii_m: agent radii (N,) or one radius (m); used only with
                `subtract_agent_radius`.

        Raises:
            MetricsError: a stamp not after the previous one, a non-finite input, agents not
                (N, 2), radii not broadcastable to N, or a sample after `finish`.
        """
        if self._finished:
            raise MetricsError("sample after finish()")
        if not math.isfinite(t_s) or (self._last_t_s is not None and t_s <= self._last_t_s):
            raise MetricsError(f"sample stamps must increase, got {t_s} after {self._last_t_s}")
        x, y = float(position_m[0]), float(position_m[1])
        speed = math.hypot(float(velocity_mps[0]), float(velocity_mps[1]))
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(speed)):
            raise MetricsError(f"non-finite position {position_m} or velocity {velocity_mps}")
        if not math.isfinite(power_w):
            raise MetricsError(f"non-finite power {power_w}")
        goal = None if goal_m is None else (float(goal_m[0]), float(goal_m[1]))
        count, closest, closest_near = self._agents(x, y, agents_m, agent_radii_m)
        if closest_near is not None:
            self._closest.append(closest_near)
        sample = _Sample(
            t_s=t_s,
            x_m=x,
            y_m=y,
            speed_mps=speed,
            power_w=float(power_w),
            deviation_m=None if self._path is None else self._path.distance_m(x, y),
            vicinity_count=count,
            closest_m=closest,
        )
        self._last_t_s = t_s
        closed = None
        window = self._window
        if window is None:
            self._window = _Window(sample, goal)
        else:
            window.extend(sample)
            if self._goal_changed(window.goal, goal):
                closed = window.close("goal_change", self.settings)
            elif t_s - window.start_s >= self.settings.window_s - _TIME_SLACK_S:
                closed = window.close("elapsed", self.settings)
            if closed is not None:
                self._windows.append(closed)
                self._window = _Window(sample, goal)
        self._advance_leg(sample, goal)
        return closed

    def finish(self) -> WindowRow | None:
        """End the trial: close the open window ("end_of_trial") and leg; idempotent."""
        if self._finished:
            return None
        self._finished = True
        closed = None
        if self._window is not None and self._window.samples > 1:
            closed = self._window.close("end_of_trial", self.settings)
            self._windows.append(closed)
        self._window = None
        if self._leg is not None:
            self._legs.append(self._leg.close(False, self.settings))
            self._leg = None
        return closed

    @property
    def windows(self) -> list[WindowRow]:
        """The closed windows so far, in time order (a copy)."""
        return list(self._windows)

    @property
    def legs(self) -> list[LegRow]:
        """The closed goal legs so far, in time order (a copy)."""
        return list(self._legs)

    @property
    def closest_agent_samples_m(self) -> FloatArray:
        """Closest-agent distance beyond the body (m) at every sample with an agent within
        `vicinity_radius_m`: the population of Fig. 11 (a copy)."""
        return np.array(self._closest, dtype=np.float64)

    def summary(
        self, *, include_partial: bool = False, top_bin_count: int | None = None
    ) -> TrialSummary:
        """`summarise_windows` over this recorder's windows (call `finish` first for the last)."""
        return summarise_windows(
            self._windows, include_partial=include_partial, top_bin_count=top_bin_count
        )

    def report_section(self) -> dict[str, Any]:
        """The bench report's `metrics` section: one figure per paper metric, plus the bins.

        `min_agent_distance_m` is the smallest closest-agent distance of the trial;
        `mean_closest_agent_m` the mean over Fig. 11's samples (the paper's "average minimum
        distance"); the others are medians over the complete windows. `partial_windows`
        counts the windows a goal change cut short (left out of the figures).
        """
        summary = self.summary()
        closest = self.closest_agent_samples_m
        all_minima = [w.closest_agent_m for w in self._windows if w.closest_agent_m is not None]
        return {
            "min_agent_distance_m": min(all_minima) if all_minima else None,
            "mean_closest_agent_m": float(np.mean(closest)) if closest.size else None,
            "j_per_m_to_goal": summary.overall.j_per_m_to_goal.median,
            "velocity_to_goal_mps": summary.overall.velocity_to_goal_mps.median,
            "path_deviation_m": summary.overall.path_deviation_m.median,
            "windows": summary.windows,
            "partial_windows": summary.partial_windows_skipped,
            "by_agents_in_vicinity": [b.to_dict() for b in summary.by_agents_in_vicinity],
        }

    # --- per sample --------------------------------------------------------------------------

    def _agents(
        self, x: float, y: float, agents_m: ArrayLike | None, agent_radii_m: ArrayLike | float
    ) -> tuple[int, float | None, float | None]:
        """(count within the vicinity, closest beyond the body, the same among the vicinity)."""
        if agents_m is None:
            return 0, None, None
        agents = np.asarray(agents_m, dtype=np.float64)
        if agents.size == 0:
            return 0, None, None
        if agents.ndim != 2 or agents.shape[1] != 2:
            raise MetricsError(f"agents must be (N, 2), got shape {agents.shape}")
        centre = np.hypot(agents[:, 0] - x, agents[:, 1] - y)
        if not np.all(np.isfinite(centre)):
            raise MetricsError("non-finite agent position")
        beyond = centre - self.body_radius_m
        if self.settings.subtract_agent_radius:
            radii = np.asarray(agent_radii_m, dtype=np.float64)
            try:
                beyond = beyond - np.broadcast_to(radii, centre.shape)
            except ValueError as error:
                raise MetricsError(
                    f"agent radii of shape {radii.shape} do not fit {centre.shape[0]} agents"
                ) from error
        near = centre <= self.settings.vicinity_radius_m
        count = int(np.count_nonzero(near))
        closest = float(np.min(beyond))
        closest_near = float(np.min(beyond[near])) if count else None
        return count, closest, closest_near

    def _goal_changed(
        self, before: tuple[float, float] | None, after: tuple[float, float] | None
    ) -> bool:
        if before is None or after is None:
            return before is not after
        return math.hypot(after[0] - before[0], after[1] - before[1]) > self.settings.goal_change_m

    def _advance_leg(self, sample: _Sample, goal: tuple[float, float] | None) -> None:
        leg = self._leg
        if leg is not None:
            leg.extend(sample)
            if self._goal_changed(leg.goal, goal):
                self._legs.append(leg.close(True, self.settings))
                leg = None
        if leg is None and goal is not None:
            leg = _Leg(sample, goal)
        self._leg = leg


# --- summaries -------------------------------------------------------------------------------


def _bin(rows: Sequence[WindowRow], count: int | None) -> DensityBin:
    velocity: list[float] = []
    j_per_m: list[float] = []
    deviation: list[float] = []
    closest: list[float] = []
    undefined = 0
    energy_j = progress_m = 0.0
    for row in rows:
        if row.velocity_to_goal_mps is not None:
            velocity.append(row.velocity_to_goal_mps)
        if row.progress_m is not None:
            energy_j += row.energy_j
            progress_m += row.progress_m
            if row.j_per_m_to_goal is None:
                undefined += 1
            else:
                j_per_m.append(row.j_per_m_to_goal)
        if row.path_deviation_mean_m is not None:
            deviation.append(row.path_deviation_mean_m)
        if row.closest_agent_m is not None:
            closest.append(row.closest_agent_m)
    return DensityBin(
        agents_in_vicinity_count=count,
        windows=len(rows),
        velocity_to_goal_mps=Quartiles.of(velocity),
        j_per_m_to_goal=Quartiles.of(j_per_m),
        j_per_m_undefined_windows=undefined,
        pooled_j_per_m_to_goal=energy_j / progress_m if progress_m > 0.0 else None,
        path_deviation_m=Quartiles.of(deviation),
        closest_agent_m=Quartiles.of(closest),
    )


def summarise_windows(
    rows: Iterable[WindowRow], *, include_partial: bool = False, top_bin_count: int | None = None
) -> TrialSummary:
    """Medians and Q1/Q3 of each metric, overall and per count of agents within 8 m (Figs. 12–14).

    Args:
        rows: windows, of one trial or several pooled (as the paper pools its runs).
        include_partial: also summarise windows shorter than `window_s` (cut by a goal change
            or the trial's end); off by default, so every value is over one full second.
        top_bin_count: lump every count ≥ this into its bin (e.g. 5); None: one bin per count.

    Raises:
        MetricsError: a negative `top_bin_count`.
    """
    if top_bin_count is not None and top_bin_count < 0:
        raise MetricsError(f"top_bin_count must be ≥ 0, got {top_bin_count}")
    every = list(rows)
    kept = [row for row in every if include_partial or row.complete]
    counts = [row.agents_in_vicinity_count for row in kept]
    if top_bin_count is not None:
        counts = [min(c, top_bin_count) for c in counts]
    top = max(counts, default=-1)
    grouped: list[list[WindowRow]] = [[] for _ in range(top + 1)]
    for row, count in zip(kept, counts, strict=True):
        grouped[count].append(row)
    return TrialSummary(
        windows=len(kept),
        partial_windows_skipped=len(every) - len(kept),
        overall=_bin(kept, None),
        by_agents_in_vicinity=tuple(_bin(group, c) for c, group in enumerate(grouped)),
    )


def closest_agent_histogram(
    distances_m: ArrayLike,
    *,
    bin_width_m: float = 0.25,
    range_m: tuple[float, float] = (0.0, 6.5),
) -> Histogram:
    """Histogram of closest-agent distances as percentages of occurrence (Fig. 11).

    The default range is what the population can hold: agents within 8 m of the centre, less
    the 1.5 m body, is at most 6.5 m beyond it. Samples outside the range are counted in
    `below_count` / `above_count` and in the percentages' total, so the percentages of the
    bins sum to less than 100 when some fall outside.

    Args:
        distances_m: closest-agent distances beyond the body (m), e.g.
            `TrialRecorder.closest_agent_samples_m` (several trials concatenated).
        bin_width_m: bin width (m), > 0; the last bin is narrower if the range is no multiple.
        range_m: (first edge, last edge) (m), first < last.

    Raises:
        MetricsError: a non-positive width or an empty range.
    """
    low, high = float(range_m[0]), float(range_m[1])
    if not (math.isfinite(bin_width_m) and bin_width_m > 0.0):
        raise MetricsError(f"bin_width_m must be finite and > 0, got {bin_width_m}")
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise MetricsError(f"range_m must be finite with first < last, got {range_m}")
    values = np.asarray(distances_m, dtype=np.float64).ravel()
    bins = max(1, math.ceil((high - low) / bin_width_m - 1e-9))
    edges = np.minimum(low + bin_width_m * np.arange(bins + 1), high)
    edges[-1] = high
    counts, _ = np.histogram(values, bins=edges)
    total = int(values.size)
    percent = counts * (100.0 / total) if total else np.zeros(bins)
    return Histogram(
        edges_m=tuple(float(e) for e in edges),
        counts=tuple(int(c) for c in counts),
        percent=tuple(float(p) for p in percent),
        below_count=int(np.count_nonzero(values < low)),
        above_count=int(np.count_nonzero(values > high)),
        total=total,
    )
