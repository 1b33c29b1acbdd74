"""Pure pursuit + PID path tracker with Nav2 Regulated-Pure-Pursuit speed regulation.

Each tick (`PurePursuitTracker.update`):

1. **Project** the pose onto the path (windowed around the last arc length, so a figure eight's
   crossing cannot make it jump lobes): arc length s and signed cross-track error e (left of
   the direction of travel positive).
2. **Regulate the speed** (free functions, as Nav2's `regulation_functions.hpp`): the speed
   reference scaled by r / r_min where the path radius within the lookahead (or the braking
   distance, if longer) is below `regulated_min_radius_m` (floor `min_speed_mps`); ramped down
   linearly over the last `approach_distance_m` (floor `min_approach_speed_mps`); then
   rate-limited by `max_accel_mps2` / `max_decel_mps2` over the pose stamps' dt.
3. **Pursue**: a target point moves along the path at L = clamp(lookahead_time_s · v) ahead of
   s (past the path end along its last heading). Its position (x_L, y_L) in the body frame
   gives the curvature of the arc through it, κ = 2·y_L / (L² + 2·d·x_L), where d is how far
   the pose's reference point (the body centre) lies ahead of the point whose velocity is
   along the body axis: d = −rear_axle_x_m in `ackermann` mode (the rear axle does not slide),
   0 in `holonomic` mode. For d = 0 this is the classic κ = 2·y_L / L². The yaw rate ω = v·κ
   keeps the body facing the direction of travel; a small heading-error term
   (`heading_kp_coeff` · the path direction minus yaw) turns a body that faces away.
4. **Lateral PID** on e (derivative on the filtered measurement, integrator clamp, and
   conditional integration while the output saturates): a correction speed u (m/s) towards the
   path. In `holonomic` mode it is the body's lateral velocity vy; in `ackermann` mode
   (forward only, no vy) it shifts the pursuit target sideways by L·u/v, i.e. adds
   2·u / (v·L) to the curvature, so the same gains mean about the same correction.
5. Optionally (`speed_ki_coeff` > 0) a speed PI on the measured progress speed makes up for
   longitudinal slip, within `max_speed_compensation_ratio`.

Statuses: GOAL_REACHED (zero twist) within `goal_tolerance_m` of the path end; NO_PATH (zero
twist) for a missing, malformed or too-short path; FAILED (zero twist) for a non-finite pose or
speed reference. `update` never raises.

State kept between ticks, and nothing else: the path's geometry (rebuilt only when the Path
object changes), the last arc length, the PID's integrator and derivative memory, the last
commanded speed (for the rate limits), the last stamp, and the speed PI.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from control.swerve import SteeringMode, SwerveDrive
from control.tracker import PathGeometry, TrackerOutput, TrackerStatus, zero_output
from swagbot_hw.config.pure_pursuit import PurePursuitSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import Path, Pose, Twist

FloatArray = npt.NDArray[np.float64]

#: Below this speed (m/s) curvature terms that divide by v are left out.
_CRAWL_MPS = 0.05
#: Smallest denominator of the pursuit curvature (m²), for a target far behind the body.
_MIN_PURSUIT_DENOMINATOR_M2 = 1e-3


# --- maths (free functions) ------------------------------------------------------------------


def lookahead_distance(
    speed_mps: float, lookahead_time_s: float, min_lookahead_m: float, max_lookahead_m: float
) -> float:
    """Speed-scaled lookahead distance (m): lookahead_time_s · |v| clamped to [min, max]."""
    return min(max(lookahead_time_s * abs(speed_mps), min_lookahead_m), max_lookahead_m)


def pursuit_curvature(x_body_m: float, y_body_m: float, reference_offset_m: float = 0.0) -> float:
    """Curvature (1/m, left positive) of the arc from the body to a target at (x, y) in the body
    frame, for a body whose reference point lies `reference_offset_m` ahead of the point that
    moves along the body axis (the rear axle of an Ackermann base; 0 for a holonomic one):
    κ = 2·y / (x² + y² + 2·d·x)."""
    denominator = x_body_m * x_body_m + y_body_m * y_body_m + 2.0 * reference_offset_m * x_body_m
    return 2.0 * y_body_m / max(denominator, _MIN_PURSUIT_DENOMINATOR_M2)


def curvature_limited_speed(
    speed_mps: float, curvature_per_m: float, min_radius_m: float, min_speed_mps: float
) -> float:
    """Nav2 RPP's curvature constraint: v · r / r_min where the radius r = 1/|κ| is below
    `min_radius_m`, never below `min_speed_mps` (nor above `speed_mps`)."""
    curvature = abs(curvature_per_m)
    if curvature * min_radius_m <= 1.0:
        return speed_mps
    radius = 1.0 / curvature
    return min(speed_mps, max(speed_mps * radius / min_radius_m, min_speed_mps))


def approach_limited_speed(
    speed_mps: float, remaining_m: float, approach_distance_m: float, min_approach_speed_mps: float
) -> float:
    """Nav2 RPP's approach scaling: v · d / d_approach within `approach_distance_m` of the goal,
    never below `min_approach_speed_mps` (nor above `speed_mps`)."""
    if remaining_m >= approach_distance_m:
        return speed_mps
    scaled = speed_mps * max(remaining_m, 0.0) / approach_distance_m
    return min(speed_mps, max(scaled, min_approach_speed_mps))


def rate_limited_speed(
    target_mps: float, last_mps: float, dt_s: float, max_accel_mps2: float, max_decel_mps2: float
) -> float:
    """`target_mps` reached from `last_mps` at most `max_accel_mps2` up and `max_decel_mps2`
    down over `dt_s` (speed magnitudes, forward driving)."""
    if target_mps > last_mps:
        return min(target_mps, last_mps + max_accel_mps2 * dt_s)
    return max(target_mps, last_mps - max_decel_mps2 * dt_s)


def to_body_frame(dx_m: float, dy_m: float, yaw_rad: float) -> tuple[float, float]:
    """A `local`-frame offset (dx, dy) expressed in the body frame of heading `yaw_rad`."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * dx_m + s * dy_m, -s * dx_m + c * dy_m


def sampled_curvatures(geometry: PathGeometry) -> FloatArray:
    """|curvature| (1/m) at every vertex of the path, vectorised `PathGeometry.curvature_at`
    (heading change between the segments half a curvature window either side, over the
    distance of their midpoints)."""
    s = geometry.s_m
    half = 0.5 * geometry.curvature_window_m
    last = geometry.segment_lengths_m.shape[0] - 1
    seg0 = np.clip(np.searchsorted(s, np.clip(s - half, 0.0, None), side="right") - 1, 0, last)
    seg1 = np.clip(np.searchsorted(s, s + half, side="right") - 1, 0, last)
    mid = s[:-1] + 0.5 * geometry.segment_lengths_m
    turn = np.remainder(
        geometry.headings_rad[seg1] - geometry.headings_rad[seg0] + np.pi, 2 * np.pi
    )
    turn -= np.pi
    distance = mid[seg1] - mid[seg0]
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature = np.where(seg0 == seg1, 0.0, np.abs(turn) / np.where(distance > 0, distance, 1))
    return np.asarray(curvature, dtype=np.float64)


@dataclass
class LateralPid:
    """PID on the signed cross-track error e (m) giving a correction speed towards the path
    (m/s, positive = to the left). Derivative on the filtered measurement; the integral term is
    clamped to ±`integral_limit_mps` and frozen while the output saturates in its direction."""

    kp_coeff: float
    ki_coeff: float
    kd_coeff: float
    derivative_filter_s: float
    integral_limit_mps: float
    output_limit_mps: float
    integral_mps: float = 0.0  # the integral term's present contribution (ki·∫e), m/s
    rate_mps: float = 0.0  # filtered de/dt
    last_error_m: float = math.nan

    def reset(self) -> None:
        """Forget the integral and the derivative memory."""
        self.integral_mps = 0.0
        self.forget_derivative()

    def forget_derivative(self) -> None:
        """Forget the derivative memory only (a new path moves e at once: no derivative kick)."""
        self.rate_mps = 0.0
        self.last_error_m = math.nan

    def update(self, error_m: float, dt_s: float, integrate: bool = True) -> float:
        """The correction speed (m/s, towards the path) for cross-track error `error_m`."""
        if math.isfinite(self.last_error_m) and dt_s > 0.0:
            raw_rate = (error_m - self.last_error_m) / dt_s
            alpha = dt_s / (self.derivative_filter_s + dt_s)
            self.rate_mps += alpha * (raw_rate - self.rate_mps)
        self.last_error_m = error_m
        unsaturated = -(self.kp_coeff * error_m + self.kd_coeff * self.rate_mps)
        output = unsaturated + self.integral_mps
        pushing_further = (output >= self.output_limit_mps and error_m < 0.0) or (
            output <= -self.output_limit_mps and error_m > 0.0
        )
        if integrate and not pushing_further:
            limit = self.integral_limit_mps
            self.integral_mps -= self.ki_coeff * error_m * dt_s
            self.integral_mps = min(max(self.integral_mps, -limit), limit)
        output = unsaturated + self.integral_mps
        return min(max(output, -self.output_limit_mps), self.output_limit_mps)


# --- the tracker -----------------------------------------------------------------------------


@dataclass
class _PathCache:
    """What is derived once per Path object."""

    path: Path
    geometry: PathGeometry
    abs_curvature_per_m: FloatArray
    end_m: tuple[float, float]
    end_heading_rad: float


class PurePursuitTracker:
    """Pure pursuit + lateral PID with regulated speed (see the module docstring).

    Args:
        settings: `[control.pure_pursuit]`.
        steering_mode: `ackermann` (forward only, the PID bends the curvature) or `holonomic`
            (the PID commands vy).
        rear_axle_x_m: x of the rear axle in the `base` frame (m, negative behind the centre);
            used in `ackermann` mode only, where the body centre slides sideways on a curve.
    Raises:
        ConfigError: the settings fail their cross-checks.
    """

    name = "pure_pursuit"

    def __init__(
        self,
        settings: PurePursuitSettings,
        steering_mode: SteeringMode = "ackermann",
        *,
        rear_axle_x_m: float = 0.0,
    ) -> None:
        problems = settings.cross_check("control.pure_pursuit")
        if problems:
            raise ConfigError(problems)
        self.settings = settings
        self.steering_mode: SteeringMode = steering_mode
        self.reference_offset_m = -rear_axle_x_m if steering_mode == "ackermann" else 0.0
        self._pid = LateralPid(
            settings.lateral_kp_coeff,
            settings.lateral_ki_coeff,
            settings.lateral_kd_coeff,
            settings.derivative_filter_s,
            settings.lateral_integral_limit_mps,
            settings.max_lateral_speed_mps,
        )
        self._cache: _PathCache | None = None
        self.reset()

    @staticmethod
    def for_swerve(settings: PurePursuitSettings, swerve: SwerveDrive) -> PurePursuitTracker:
        """A tracker for the steering mode and rear axle of `swerve`."""
        return PurePursuitTracker(
            settings, swerve.mode, rear_axle_x_m=swerve.geometry.rear_axle_x_m
        )

    def reset(self) -> None:
        """Forget everything learnt while tracking (the path cache is kept: it is pure)."""
        self._s_hint_m: float | None = None
        self._last_stamp_s = math.nan
        self._last_speed_mps = 0.0
        self._last_s_m = math.nan
        self._progress_speed_mps = 0.0
        self._speed_compensation_ratio = 0.0
        self._turn_side = 0.0  # ±1 while turning back towards a target behind, else 0
        self._pid.reset()

    # --- helpers ------------------------------------------------------------------------------

    def _path_cache(self, path: Path) -> _PathCache | None:
        cache = self._cache
        if cache is not None and cache.path is path:
            return cache
        self._s_hint_m = None
        self._turn_side = 0.0
        self._last_s_m = math.nan
        self._pid.forget_derivative()
        try:
            geometry = PathGeometry(path.points_m)
        except (ValueError, TypeError):
            self._cache = None
            return None
        if geometry.length_m < self.settings.min_path_length_m:
            self._cache = None
            return None
        end = geometry.points_m[-1]
        self._cache = _PathCache(
            path,
            geometry,
            sampled_curvatures(geometry),
            (float(end[0]), float(end[1])),
            float(geometry.headings_rad[-1]),
        )
        return self._cache

    def _max_curvature_ahead(self, cache: _PathCache, s0_m: float, s1_m: float) -> float:
        s = cache.geometry.s_m
        first = int(np.searchsorted(s, s0_m, side="left"))
        last = int(np.searchsorted(s, s1_m, side="right"))
        if last <= first:
            return 0.0
        return float(cache.abs_curvature_per_m[first:last].max())

    def _target_point(self, cache: _PathCache, s_m: float) -> tuple[float, float]:
        geometry = cache.geometry
        beyond = s_m - geometry.length_m
        if beyond <= 0.0:
            return geometry.point_at(s_m)
        # Past the end the target runs on along the last heading: a steady approach.
        x_end, y_end = cache.end_m
        heading = cache.end_heading_rad
        return x_end + beyond * math.cos(heading), y_end + beyond * math.sin(heading)

    def _dt(self, stamp_s: float) -> float:
        dt = stamp_s - self._last_stamp_s
        if not (0.0 < dt <= self.settings.max_tick_gap_s):
            # First tick, a repeated or backwards stamp, or a stall: one nominal period.
            dt = self.settings.nominal_period_s
        self._last_stamp_s = stamp_s
        return dt

    def _stop(
        self, stamp_s: float, status: TrackerStatus, note: str, start: float
    ) -> TrackerOutput:
        self._last_speed_mps = 0.0
        if isinstance(stamp_s, float | int) and math.isfinite(stamp_s):
            self._last_stamp_s = float(stamp_s)  # a stop is a tick: the next ramp starts here
        output = zero_output(stamp_s, status, note)
        return TrackerOutput(output.twist, status, time.perf_counter() - start, math.nan, 0.0, note)

    # --- the tick -----------------------------------------------------------------------------

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        """One control tick: the body twist that follows `path` at up to `speed_ref_mps`."""
        start = time.perf_counter()
        stamp = pose.stamp_s
        try:
            x, y, yaw = float(pose.x_m), float(pose.y_m), float(pose.yaw_rad)
            speed_ref = float(speed_ref_mps)
        except (TypeError, ValueError):
            return self._stop(stamp, TrackerStatus.FAILED, "pose or speed not a number", start)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return self._stop(stamp, TrackerStatus.FAILED, "non-finite pose", start)
        if not (math.isfinite(speed_ref) and math.isfinite(stamp)):
            return self._stop(stamp, TrackerStatus.FAILED, "non-finite speed or stamp", start)
        if path is None:
            return self._stop(stamp, TrackerStatus.NO_PATH, "no path", start)
        cache = self._path_cache(path)
        if cache is None:
            return self._stop(stamp, TrackerStatus.NO_PATH, "path empty or too short", start)
        try:
            return self._track(cache, x, y, yaw, stamp, max(speed_ref, 0.0), start)
        except (ValueError, ArithmeticError) as error:  # never raise into the control loop
            return self._stop(stamp, TrackerStatus.FAILED, f"pure pursuit failed: {error}", start)

    def _track(
        self,
        cache: _PathCache,
        x: float,
        y: float,
        yaw: float,
        stamp: float,
        speed_ref: float,
        start: float,
    ) -> TrackerOutput:
        settings = self.settings
        geometry = cache.geometry
        dt = self._dt(stamp)
        window = settings.projection_window_m if self._s_hint_m is not None else math.inf
        projection = geometry.project(x, y, self._s_hint_m, window)
        s = projection.s_m
        self._s_hint_m = s
        error = projection.cross_track_m
        remaining = geometry.length_m - s

        # Goal: near the end point, or past it (an Ackermann base cannot back up to it).
        x_end, y_end = cache.end_m
        dx_end, dy_end = x - x_end, y - y_end
        end_heading = cache.end_heading_rad
        past_end = dx_end * math.cos(end_heading) + dy_end * math.sin(end_heading) >= 0.0
        if remaining <= settings.goal_tolerance_m and (
            past_end or math.hypot(dx_end, dy_end) <= settings.goal_tolerance_m
        ):
            self._pid.forget_derivative()
            return self._stop(stamp, TrackerStatus.GOAL_REACHED, "goal reached", start)

        # Speed regulation (Nav2 RPP order: curvature, approach, then the rate limits).
        notes: list[str] = []
        braking_m = self._last_speed_mps**2 / (2.0 * settings.max_decel_mps2)
        horizon = lookahead_distance(
            speed_ref, settings.lookahead_time_s, settings.min_lookahead_m, settings.max_lookahead_m
        )
        curvature_ahead = self._max_curvature_ahead(cache, s, s + max(horizon, braking_m))
        speed = curvature_limited_speed(
            speed_ref, curvature_ahead, settings.regulated_min_radius_m, settings.min_speed_mps
        )
        if speed < speed_ref:
            notes.append(f"curvature {speed / speed_ref:.2f}x")
        # A corner sharper than the lookahead can round leaves the target abeam or behind:
        # turn back towards it at the slowest regulated speed.
        ahead_x, ahead_y = self._target_point(cache, s + horizon)
        turning_back = to_body_frame(ahead_x - x, ahead_y - y, yaw)[0] <= 0.0
        if turning_back:
            speed = min(speed, settings.min_speed_mps)
            notes.append("turning back to the path")
        approach = approach_limited_speed(
            speed, remaining, settings.approach_distance_m, settings.min_approach_speed_mps
        )
        if approach < speed:
            notes.append(f"approach {approach:.2f} m/s")
        speed = rate_limited_speed(
            approach, self._last_speed_mps, dt, settings.max_accel_mps2, settings.max_decel_mps2
        )
        self._last_speed_mps = speed
        settled = abs(speed - approach) < 1e-9

        # Pure pursuit on the moving target point.
        lookahead = lookahead_distance(
            speed, settings.lookahead_time_s, settings.min_lookahead_m, settings.max_lookahead_m
        )
        target_x, target_y = self._target_point(cache, s + lookahead)
        x_body, y_body = to_body_frame(target_x - x, target_y - y, yaw)
        curvature = pursuit_curvature(x_body, y_body, self.reference_offset_m)
        heading_error = math.remainder(projection.heading_rad - yaw, math.tau)
        if x_body <= 0.0 or turning_back:
            # Pure pursuit's κ = 2y/L² vanishes for a target straight behind: turn hard
            # towards its side instead (the swerve caps the rate at the steering limit), and
            # keep that side until the target is ahead again — a target nearly dead behind
            # would otherwise flip the side every tick and the robot would never turn.
            if self._turn_side == 0.0:
                side = y_body if abs(y_body) > 1e-6 else heading_error
                self._turn_side = math.copysign(1.0, side)
            curvature = self._turn_side * 2.0 / max(lookahead, 1e-3)
        else:
            self._turn_side = 0.0

        # Lateral PID: vy (holonomic) or a target shift (ackermann).
        moving = speed > _CRAWL_MPS
        turning = self._turn_side != 0.0
        # Turning back, the cross-track error is that of a corner behind: no PID then (its
        # integral would otherwise hold the robot straight against the turn).
        correction = 0.0 if turning else self._pid.update(error, dt, integrate=moving)
        vy = 0.0
        if self.steering_mode == "holonomic":
            vy = correction
        elif moving and not turning:
            curvature += 2.0 * correction / (speed * lookahead)
        yaw_rate = speed * curvature
        if self._turn_side == 0.0:  # turning back, the path's heading here means nothing
            yaw_rate += (
                settings.heading_kp_coeff
                * heading_error
                * min(speed / max(speed_ref, _CRAWL_MPS), 1.0)
            )

        # Optional speed PI on the measured progress speed (longitudinal slip).
        vx = speed
        if settings.speed_ki_coeff > 0.0:
            vx = self._compensate_speed(s, dt, speed, settled)
        self._last_s_m = s

        twist = Twist(stamp, vx, vy, yaw_rate)
        return TrackerOutput(
            twist,
            TrackerStatus.OK,
            time.perf_counter() - start,
            error,
            speed,
            "; ".join(notes),
        )

    def _compensate_speed(self, s: float, dt: float, speed: float, settled: bool) -> float:
        settings = self.settings
        if math.isfinite(self._last_s_m):
            measured = (s - self._last_s_m) / dt
            alpha = dt / (0.2 + dt)
            self._progress_speed_mps += alpha * (measured - self._progress_speed_mps)
            # Integrate only at a steady commanded speed: during a ramp the wheels lag anyway.
            if settled and speed > _CRAWL_MPS:
                relative = (speed - self._progress_speed_mps) / speed
                ratio = self._speed_compensation_ratio + settings.speed_ki_coeff * relative * dt
                limit = settings.max_speed_compensation_ratio
                self._speed_compensation_ratio = min(max(ratio, 0.0), limit)
        return speed * (1.0 + self._speed_compensation_ratio)
