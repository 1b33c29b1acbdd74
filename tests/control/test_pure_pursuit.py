"""Pure pursuit + PID: closed-loop tracking with slip in both steering modes, convergence from
an offset start, the figure eight's crossing, Nav2-style regulation, statuses and config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from control import reference_paths
from control.closed_loop import ClosedLoopResult, simulate
from control.pure_pursuit import (
    LateralPid,
    PurePursuitTracker,
    approach_limited_speed,
    curvature_limited_speed,
    lookahead_distance,
    pursuit_curvature,
    rate_limited_speed,
    sampled_curvatures,
)
from control.swerve import SteeringMode, SwerveDrive
from control.tracker import PathGeometry, TrackerStatus
from control.vehicle_model import SlipParameters
from swagbot_hw.config.can import CanSettings
from swagbot_hw.config.pure_pursuit import PurePursuitSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import Path, Pose

SLIP = SlipParameters(0.05, 0.05, 0.3)
MODES: tuple[SteeringMode, ...] = ("ackermann", "holonomic")
SETTINGS = PurePursuitSettings()


def swerve_for(mode: SteeringMode) -> SwerveDrive:
    return SwerveDrive.from_settings(CanSettings.model_validate({"steering_mode": mode}), 1.5)


def tracker_for(
    mode: SteeringMode, settings: PurePursuitSettings = SETTINGS
) -> tuple[PurePursuitTracker, SwerveDrive]:
    swerve = swerve_for(mode)
    return PurePursuitTracker.for_swerve(settings, swerve), swerve


def pose(t: float, x: float, y: float, yaw: float) -> Pose:
    return Pose(t, x, y, 0.0, 0.0, 0.0, yaw)


def run(
    mode: SteeringMode,
    points: np.ndarray,
    settings: PurePursuitSettings = SETTINGS,
    **kwargs: object,
) -> tuple[ClosedLoopResult, PurePursuitTracker]:
    tracker, swerve = tracker_for(mode, settings)
    options: dict[str, object] = {"duration_s": 200.0, "slip": SLIP, **kwargs}
    result = simulate(tracker, points, 1.0, swerve, **options)  # type: ignore[arg-type]
    return result, tracker


PATHS = {
    "arc_20m": reference_paths.arc(20.0, math.pi / 2),
    "lane_change_3m_12m": reference_paths.lane_change(3.0, 12.0),
}


# --- closed loop -----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", sorted(PATHS))
def test_tracks_with_slip_reaches_the_goal_and_stops(mode: SteeringMode, name: str) -> None:
    points = PATHS[name]
    result, tracker = run(mode, points)
    assert result.cross_track_rms_m <= 0.10, result.cross_track_rms_m
    assert result.cross_track_max_m <= 0.20, result.cross_track_max_m
    assert result.goal_reached
    assert result.statuses["goal_reached"] == 1
    assert result.statuses["ok"] == sum(result.statuses.values()) - 1
    end = points[-1]
    assert math.hypot(result.x_m[-1] - end[0], result.y_m[-1] - end[1]) <= 0.3
    # Stays stopped: another tick at the final pose is the goal again with zero twist.
    path = Path(0.0, points, 1.0)
    final = pose(result.t_s[-1], result.x_m[-1], result.y_m[-1], result.yaw_rad[-1])
    tracker.update(final, path, 1.0)
    output = tracker.update(
        pose(final.stamp_s + 0.02, final.x_m, final.y_m, final.yaw_rad), path, 1.0
    )
    assert output.status is TrackerStatus.GOAL_REACHED
    assert (output.twist.vx_mps, output.twist.vy_mps, output.twist.yaw_rate_radps) == (0, 0, 0)


@pytest.mark.parametrize("mode", MODES)
def test_pose_noise_neither_breaks_tracking_nor_stalls_the_robot(mode: SteeringMode) -> None:
    points = PATHS["lane_change_3m_12m"]
    result, _ = run(mode, points, pose_noise_m=0.02)
    assert result.cross_track_rms_m <= 0.05
    assert result.goal_reached
    # A noisy derivative would jitter the steering, and the swerve slow-down would stretch
    # the run (22 m at 1 m/s, plus the ramps: about 28 s without noise).
    assert result.t_s[-1] < 31.0


def test_the_lateral_pid_removes_the_offset_slip_leaves_on_an_arc() -> None:
    points = PATHS["arc_20m"]
    no_pid = PurePursuitSettings(
        lateral_kp_coeff=0.0, lateral_ki_coeff=0.0, lateral_kd_coeff=0.0, heading_kp_coeff=0.0
    )
    with_pid, _ = run("ackermann", points)
    without, _ = run("ackermann", points, no_pid)
    # Understeer and outward slide leave plain pure pursuit ~2 cm outside; the PID (its
    # integrator) takes that out.
    assert without.cross_track_rms_m > 0.015
    assert with_pid.cross_track_rms_m < 0.25 * without.cross_track_rms_m


@pytest.mark.parametrize("mode", MODES)
def test_converges_from_one_metre_off_the_path(mode: SteeringMode) -> None:
    result, _ = run(mode, reference_paths.straight(30.0), start=(0.0, 1.0, 0.0))
    after = result.t_s >= 8.0
    assert np.max(np.abs(result.cross_track_m[after])) < 0.1
    assert np.min(result.cross_track_m) > -0.2  # no large overshoot to the other side
    assert result.goal_reached


@pytest.mark.parametrize("mode", MODES)
def test_converges_when_facing_away_from_the_path(mode: SteeringMode) -> None:
    result, _ = run(mode, reference_paths.straight(30.0), start=(0.0, 1.0, math.radians(40.0)))
    assert np.max(np.abs(result.cross_track_m[result.t_s >= 12.0])) < 0.1
    assert result.goal_reached


@pytest.mark.parametrize("mode", MODES)
def test_a_corner_sharper_than_the_lookahead_turns_back_and_goes_on(mode: SteeringMode) -> None:
    # Straight legs between waypoints with a 160° reversal: the target ends up behind the
    # robot, where pure pursuit's κ = 2y/L² vanishes. It must turn back, not drive away.
    corner = np.array([[0.0, 0.0], [20.0, 0.0], [20.0 - 20.0 * math.cos(0.35), 20.0 * 0.34]])
    points = np.vstack(
        [np.linspace(corner[i], corner[i + 1], 100, endpoint=False) for i in range(2)]
        + [corner[-1:]]
    )
    result, _ = run(mode, points, duration_s=150.0)
    assert result.goal_reached
    near_end = np.hypot(result.x_m - points[-1, 0], result.y_m - points[-1, 1])
    assert near_end.min() < 0.5
    assert np.max(np.hypot(result.x_m - 20.0, result.y_m)) < 30.0  # never ran off


@pytest.mark.parametrize("mode", MODES)
def test_figure_eight_follows_through_the_crossing(mode: SteeringMode) -> None:
    points = reference_paths.figure_eight(8.0)
    length = PathGeometry(points).length_m
    result, _ = run(mode, points, duration_s=150.0)
    assert np.all(np.diff(result.progress_m) >= -1e-6)  # progress is monotonic
    assert result.goal_reached and result.progress_m[-1] > length - 0.3
    # Passing the crossing (s ≈ half the length) without being pulled into the other lobe.
    assert result.cross_track_max_m < 0.10
    # Not "reached" at the start, although the start is the end point too.
    assert result.t_s[-1] > 0.8 * length / 1.0


def test_update_cost_is_small() -> None:
    result, _ = run("ackermann", reference_paths.track(), duration_s=60.0)
    assert float(np.median(result.solve_time_s)) < 200e-6  # ~45 µs measured on a desktop core


# --- regulation ------------------------------------------------------------------------------


def test_curvature_constraint_scales_by_radius_with_a_floor() -> None:
    assert curvature_limited_speed(1.0, 1.0 / 20.0, 6.0, 0.2) == 1.0
    assert curvature_limited_speed(1.0, 1.0 / 3.0, 6.0, 0.2) == pytest.approx(0.5)
    assert curvature_limited_speed(1.0, -1.0 / 3.0, 6.0, 0.2) == pytest.approx(0.5)
    assert curvature_limited_speed(1.0, 1.0 / 0.5, 6.0, 0.2) == pytest.approx(0.2)
    assert curvature_limited_speed(0.1, 1.0 / 0.5, 6.0, 0.2) == pytest.approx(0.1)  # ≤ ref


def test_approach_ramp_is_linear_with_a_floor() -> None:
    assert approach_limited_speed(1.0, 5.0, 2.0, 0.1) == 1.0
    assert approach_limited_speed(1.0, 1.0, 2.0, 0.1) == pytest.approx(0.5)
    assert approach_limited_speed(1.0, 0.05, 2.0, 0.1) == pytest.approx(0.1)
    assert approach_limited_speed(0.05, 0.05, 2.0, 0.1) == pytest.approx(0.05)


def test_rate_limits_and_lookahead() -> None:
    assert rate_limited_speed(1.0, 0.0, 0.02, 0.5, 1.0) == pytest.approx(0.01)
    assert rate_limited_speed(0.0, 1.0, 0.02, 0.5, 1.0) == pytest.approx(0.98)
    assert rate_limited_speed(0.5, 0.495, 0.02, 0.5, 1.0) == pytest.approx(0.5)
    assert lookahead_distance(0.1, 1.5, 1.2, 4.0) == 1.2
    assert lookahead_distance(2.0, 1.5, 1.2, 4.0) == pytest.approx(3.0)
    assert lookahead_distance(5.0, 1.5, 1.2, 4.0) == 4.0


@pytest.mark.parametrize("offset_m", [0.0, 0.8])
def test_pursuit_curvature_is_that_of_the_arc_through_the_target(offset_m: float) -> None:
    # The reference point sits offset_m ahead of the turning axle; for curvature κ (of the
    # axle's circle about the centre (−d, R)) every point the reference point reaches lies on
    # the circle through it about that centre.
    radius = 10.0
    centre = np.array([-offset_m, radius])
    reach = math.hypot(offset_m, radius)
    for angle in (0.1, 0.3, -0.2):
        start_angle = math.atan2(0.0 - centre[1], 0.0 - centre[0])
        point = centre + reach * np.array(
            [math.cos(start_angle + angle), math.sin(start_angle + angle)]
        )
        if point[0] <= 0:
            continue
        assert pursuit_curvature(float(point[0]), float(point[1]), offset_m) == pytest.approx(
            1.0 / radius
        )
    assert pursuit_curvature(2.0, -1.0) < 0.0  # right of the body: turn right


def test_sampled_curvatures_match_the_geometry() -> None:
    geometry = PathGeometry(
        reference_paths.chain(
            reference_paths.straight(5.0),
            reference_paths.arc(
                4.0, math.pi, reference_paths.end_pose(reference_paths.straight(5.0))
            ),
        )
    )
    sampled = sampled_curvatures(geometry)
    expected = [abs(geometry.curvature_at(float(s))) for s in geometry.s_m]
    np.testing.assert_allclose(sampled, expected, atol=1e-9)


def test_speed_drops_on_a_tight_curve() -> None:
    first = reference_paths.straight(10.0)
    bend = reference_paths.arc(3.0, math.pi / 2, reference_paths.end_pose(first))
    last = reference_paths.straight(8.0, reference_paths.end_pose(bend))
    points = reference_paths.chain(first, bend, last)
    result, _ = run("holonomic", points)
    on_straight = (result.progress_m > 4.0) & (result.progress_m < 6.0)
    in_bend = (result.progress_m > 11.0) & (result.progress_m < 10.0 + 3.0 * math.pi / 2 - 0.5)
    assert np.all(result.speed_mps[on_straight] > 0.9)
    # v ≤ v_ref · r / r_min = 1 · 3 / 6 (plus a little slip-free tolerance).
    assert np.all(result.speed_mps[in_bend] <= 0.5 + 0.02)
    assert result.cross_track_max_m < 0.15
    assert result.goal_reached


def test_speed_ramps_down_on_the_goal_approach() -> None:
    points = reference_paths.straight(15.0)
    result, _ = run("ackermann", points, slip=SlipParameters())
    remaining = 15.0 - result.progress_m
    at_one_metre = np.argmin(np.abs(remaining - 1.0))
    assert result.speed_mps[at_one_metre] == pytest.approx(0.5, abs=0.08)
    approach = remaining < 1.9
    assert np.all(np.diff(result.speed_mps[approach]) <= 1e-3)  # falls all the way in


def test_acceleration_and_deceleration_limits_hold_between_ticks() -> None:
    settings = PurePursuitSettings(max_accel_mps2=0.5, max_decel_mps2=1.0)
    tracker = PurePursuitTracker(settings, "holonomic")
    path = Path(0.0, reference_paths.straight(100.0), 1.5)
    speeds: list[float] = []
    stamps: list[float] = []
    x = 0.0
    t = 0.0
    for step in range(400):
        ref = 1.5 if step < 250 else 0.3
        output = tracker.update(pose(t, x, 0.0, 0.0), path, ref)
        assert output.status is TrackerStatus.OK
        speeds.append(output.twist.vx_mps)
        stamps.append(t)
        x += output.twist.vx_mps * 0.02
        t += 0.02 if step % 7 else 0.03  # uneven ticks: the limits use the stamps' dt
    rates = np.diff(speeds) / np.diff(stamps)
    assert rates.max() <= 0.5 + 1e-9
    assert rates.min() >= -1.0 - 1e-9
    assert max(speeds) == pytest.approx(1.5)
    assert speeds[-1] == pytest.approx(0.3)


def test_a_stall_in_the_stamps_does_not_release_a_speed_jump() -> None:
    tracker = PurePursuitTracker(SETTINGS, "holonomic")
    path = Path(0.0, reference_paths.straight(50.0), 1.0)
    first = tracker.update(pose(0.0, 0.0, 0.0, 0.0), path, 1.0)
    later = tracker.update(pose(5.0, 0.0, 0.0, 0.0), path, 1.0)
    step = SETTINGS.max_accel_mps2 * SETTINGS.nominal_period_s
    assert later.twist.vx_mps - first.twist.vx_mps <= step + 1e-12


# --- statuses --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "points",
    [
        np.zeros((0, 2)),
        np.array([[1.0, 2.0]]),
        np.array([[0.0, 0.0], [0.0, 0.0]]),
        np.array([[0.0, 0.0], [0.1, 0.0]]),
        np.array([[0.0, 0.0], [math.nan, 1.0]]),
    ],
    ids=["empty", "one_point", "duplicates", "too_short", "nan_point"],
)
def test_a_missing_or_short_path_is_no_path(points: np.ndarray) -> None:
    tracker = PurePursuitTracker(SETTINGS, "ackermann", rear_axle_x_m=-0.8)
    output = tracker.update(pose(1.0, 0.0, 0.0, 0.0), Path(0.0, points, 1.0), 1.0)
    assert output.status is TrackerStatus.NO_PATH
    assert (output.twist.vx_mps, output.twist.vy_mps, output.twist.yaw_rate_radps) == (0, 0, 0)
    assert output.twist.stamp_s == 1.0


def test_no_path_object_is_no_path() -> None:
    tracker = PurePursuitTracker(SETTINGS)
    output = tracker.update(pose(0.0, 0.0, 0.0, 0.0), None, 1.0)  # type: ignore[arg-type]
    assert output.status is TrackerStatus.NO_PATH


@pytest.mark.parametrize(
    ("x", "y", "yaw", "speed"),
    [
        (math.nan, 0.0, 0.0, 1.0),
        (0.0, math.inf, 0.0, 1.0),
        (0.0, 0.0, math.nan, 1.0),
        (0.0, 0.0, 0.0, math.nan),
    ],
)
def test_a_non_finite_pose_or_speed_fails_without_raising(
    x: float, y: float, yaw: float, speed: float
) -> None:
    tracker = PurePursuitTracker(SETTINGS, "holonomic")
    path = Path(0.0, reference_paths.straight(20.0), 1.0)
    for step in range(50):  # get it moving first
        tracker.update(pose(step * 0.02, 0.0, 0.0, 0.0), path, 1.0)
    output = tracker.update(pose(1.0, x, y, yaw), path, speed)
    assert output.status is TrackerStatus.FAILED
    assert (output.twist.vx_mps, output.twist.vy_mps, output.twist.yaw_rate_radps) == (0, 0, 0)
    assert output.note
    # Recovery ramps up again from rest.
    resumed = tracker.update(pose(1.02, 0.0, 0.0, 0.0), path, 1.0)
    assert resumed.status is TrackerStatus.OK
    assert resumed.twist.vx_mps <= SETTINGS.max_accel_mps2 * 0.02 + 1e-12


def test_geometry_is_rebuilt_only_when_the_path_object_changes() -> None:
    tracker = PurePursuitTracker(SETTINGS, "holonomic")
    points = reference_paths.straight(20.0)
    path = Path(0.0, points, 1.0)
    tracker.update(pose(0.0, 0.0, 0.0, 0.0), path, 1.0)
    cache = tracker._cache
    tracker.update(pose(0.02, 0.0, 0.0, 0.0), path, 1.0)
    assert tracker._cache is cache
    tracker.update(pose(0.04, 0.0, 0.0, 0.0), Path(0.04, points, 1.0), 1.0)
    assert tracker._cache is not cache


def test_reset_forgets_the_ramp_and_the_integrator() -> None:
    tracker = PurePursuitTracker(SETTINGS, "holonomic")
    path = Path(0.0, reference_paths.straight(50.0), 1.0)
    for step in range(200):
        tracker.update(pose(step * 0.02, step * 0.01, 0.3, 0.0), path, 1.0)
    tracker.reset()
    output = tracker.update(pose(10.0, 2.0, 0.0, 0.0), path, 1.0)
    assert output.twist.vx_mps <= SETTINGS.max_accel_mps2 * SETTINGS.nominal_period_s + 1e-12
    assert output.twist.vy_mps == 0.0  # on the path, no integral left over


def test_lateral_pid_clamps_and_stops_integrating_at_saturation() -> None:
    pid = LateralPid(1.0, 1.0, 0.0, 0.0, integral_limit_mps=0.15, output_limit_mps=0.3)
    for _ in range(1000):
        output = pid.update(0.2, 0.02)
    assert output == pytest.approx(-0.3)
    assert abs(pid.integral_mps) <= 0.1 + 1e-9  # froze once kp·e + integral hit the limit
    pid = LateralPid(0.0, 1.0, 0.0, 0.0, integral_limit_mps=0.15, output_limit_mps=1.0)
    for _ in range(1000):
        output = pid.update(0.2, 0.02)
    assert output == pytest.approx(-0.15)  # integrator clamp


# --- config ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("lookahead_time_s", -1.0),
        ("max_lookahead_m", 100.0),
        ("lateral_kp_coeff", -0.1),
        ("max_decel_mps2", 0.0),
    ],
)
def test_invalid_values_are_rejected_naming_the_key(key: str, value: float) -> None:
    with pytest.raises(ValidationError, match=key):
        PurePursuitSettings.model_validate({key: value})


def test_unknown_keys_are_rejected() -> None:
    with pytest.raises(ValidationError, match="lookahead_gain"):
        PurePursuitSettings.model_validate({"lookahead_gain": 1.0})


def test_cross_checks_explain_themselves_and_stop_the_tracker() -> None:
    settings = PurePursuitSettings(min_lookahead_m=3.0, max_lookahead_m=2.0)
    problems = settings.cross_check("control.pure_pursuit")
    assert [p.path for p in problems] == ["control.pure_pursuit.max_lookahead_m"]
    assert "min_lookahead_m" in problems[0].reason
    with pytest.raises(ConfigError, match="max_lookahead_m"):
        PurePursuitTracker(settings)
    assert PurePursuitSettings().cross_check("control.pure_pursuit") == []
