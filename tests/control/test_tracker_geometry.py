"""The shared tracker pieces: PathGeometry, the slip model, the reference paths, and the
closed loop the tracker tests run through."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import reference_paths
from control.closed_loop import ModuleDynamics, simulate
from control.swerve import SwerveDrive
from control.tracker import PathGeometry, TrackerOutput, TrackerStatus
from control.vehicle_model import (
    SlipParameters,
    ackermann_twist,
    apply_slip,
    integrate_pose,
)
from swagbot_hw.config.can import CanSettings
from swagbot_hw.messages import Path, Pose, Twist

# --- PathGeometry ----------------------------------------------------------------------------


def test_projection_is_signed_left_positive() -> None:
    geometry = PathGeometry(reference_paths.straight(10.0))
    left = geometry.project(4.0, 1.5)
    right = geometry.project(4.0, -0.5)
    assert left.s_m == pytest.approx(4.0) and left.cross_track_m == pytest.approx(1.5)
    assert right.cross_track_m == pytest.approx(-0.5)
    assert left.point_m == pytest.approx((4.0, 0.0))
    assert left.heading_rad == pytest.approx(0.0)
    # Driving the other way, the same point lies to the right.
    backwards = PathGeometry(reference_paths.straight(10.0, start=(10.0, 0.0, math.pi)))
    assert backwards.project(4.0, 1.5).cross_track_m == pytest.approx(-1.5)
    assert backwards.project(4.0, 1.5).s_m == pytest.approx(6.0)


def test_projection_clamps_to_the_ends() -> None:
    geometry = PathGeometry(reference_paths.straight(10.0))
    assert geometry.project(-3.0, 0.0).s_m == 0.0
    assert geometry.project(13.0, 0.0).s_m == pytest.approx(10.0)


def test_windowed_projection_stays_on_its_lobe_at_the_figure_eight_crossing() -> None:
    radius = 8.0
    geometry = PathGeometry(reference_paths.figure_eight(radius))
    lap = math.tau * radius
    assert geometry.length_m == pytest.approx(2 * lap, rel=1e-3)
    # Just past the crossing (the origin, where both lobes run along +x): the first lap's
    # start, the second lobe's start, and a global search picks the first.
    assert geometry.project(0.3, 0.0).s_m == pytest.approx(0.3, abs=0.02)
    after_first_lobe = geometry.project(0.3, 0.0, s_hint_m=lap - 0.2, window_m=4.0)
    assert after_first_lobe.s_m == pytest.approx(lap + 0.3, abs=0.02)
    # Just before it: the end of the first lobe, or the end of the whole eight.
    near_end = geometry.project(-0.3, 0.0, s_hint_m=2 * lap - 1.0, window_m=4.0)
    assert near_end.s_m == pytest.approx(2 * lap - 0.3, abs=0.02)
    near_mid = geometry.project(-0.3, 0.0, s_hint_m=lap - 1.0, window_m=4.0)
    assert near_mid.s_m == pytest.approx(lap - 0.3, abs=0.02)


def test_a_point_far_from_the_window_projects_inside_it() -> None:
    geometry = PathGeometry(reference_paths.straight(50.0))
    projection = geometry.project(40.0, 0.0, s_hint_m=10.0, window_m=4.0)
    # Within a quarter window behind the hint and a window (plus one segment) ahead.
    assert 9.0 - 0.1 <= projection.s_m <= 14.0 + 0.1 + 1e-9


@pytest.mark.parametrize(("radius_m", "angle_rad"), [(20.0, math.pi / 2), (5.0, -math.pi)])
def test_arc_curvature_is_one_over_the_radius(radius_m: float, angle_rad: float) -> None:
    geometry = PathGeometry(reference_paths.arc(radius_m, angle_rad))
    expected = math.copysign(1.0 / radius_m, angle_rad)
    for s in np.linspace(1.0, geometry.length_m - 1.0, 7):
        assert geometry.curvature_at(float(s)) == pytest.approx(expected, rel=0.02)


def test_straight_has_no_curvature_and_a_bend_is_found_ahead() -> None:
    first = reference_paths.straight(10.0)
    bend = reference_paths.arc(4.0, math.pi / 2, reference_paths.end_pose(first))
    geometry = PathGeometry(reference_paths.chain(first, bend))
    assert geometry.curvature_at(5.0) == 0.0
    assert geometry.curvature_at(2.0) == 0.0
    assert geometry.curvature_at(12.0) == pytest.approx(0.25, rel=0.05)


def test_point_and_heading_at_an_arc_length() -> None:
    geometry = PathGeometry(reference_paths.arc(10.0, math.pi / 2))
    quarter = geometry.length_m
    assert geometry.point_at(quarter) == pytest.approx((10.0, 10.0), abs=1e-9)
    assert geometry.point_at(quarter + 5.0) == pytest.approx((10.0, 10.0), abs=1e-9)  # clamped
    assert geometry.point_at(-1.0) == pytest.approx((0.0, 0.0))
    assert geometry.heading_at(0.0) == pytest.approx(0.0, abs=0.01)
    assert geometry.heading_at(quarter) == pytest.approx(math.pi / 2, abs=0.01)


def test_geometry_drops_duplicates_and_refuses_bad_paths() -> None:
    geometry = PathGeometry([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert geometry.points_m.shape == (3, 2) and geometry.length_m == pytest.approx(2.0)
    with pytest.raises(ValueError, match="two distinct"):
        PathGeometry([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match="non-finite"):
        PathGeometry([[0.0, 0.0], [math.nan, 1.0]])


# --- vehicle model ---------------------------------------------------------------------------


def test_integrate_pose_is_exact_for_a_quarter_circle() -> None:
    radius, speed = 10.0, 2.0
    yaw_rate = speed / radius
    duration = (math.pi / 2) / yaw_rate
    x, y, yaw = integrate_pose(0.0, 0.0, 0.0, speed, 0.0, yaw_rate, duration)
    assert (x, y, yaw) == pytest.approx((radius, radius, math.pi / 2), abs=1e-9)
    # Many small steps land on the same point.
    state = (0.0, 0.0, 0.0)
    for _ in range(100):
        state = integrate_pose(*state, speed, 0.0, yaw_rate, duration / 100)
    assert state == pytest.approx((radius, radius, math.pi / 2), abs=1e-9)


def test_integrate_pose_translates_in_the_body_frame() -> None:
    x, y, yaw = integrate_pose(1.0, 2.0, math.pi / 2, 1.0, 0.5, 0.0, 2.0)
    assert (x, y, yaw) == pytest.approx((0.0, 4.0, math.pi / 2))
    # A crab arc (vy only, turning) ends where a rotated forward arc would.
    a = integrate_pose(0.0, 0.0, 0.0, 0.0, 1.0, 0.2, 3.0)
    b = integrate_pose(0.0, 0.0, math.pi / 2, 1.0, 0.0, 0.2, 3.0)
    assert a[:2] == pytest.approx(b[:2])


def test_apply_slip_formulas() -> None:
    slip = SlipParameters(0.1, 0.2, 0.3)
    vx, vy, w = apply_slip(1.0, 0.5, 0.4, slip)
    assert vx == pytest.approx(0.9)
    assert w == pytest.approx(0.9 * 0.8 * 0.4)
    assert vy == pytest.approx(0.9 * 0.5 - 0.3 * 0.9 * (0.9 * 0.8 * 0.4))
    assert apply_slip(1.0, 0.5, 0.4, SlipParameters()) == (1.0, 0.5, 0.4)


@pytest.mark.parametrize(
    "kwargs",
    [{"longitudinal_ratio": 1.0}, {"yaw_ratio": -0.1}, {"lateral_s": math.nan}],
)
def test_slip_parameters_refuse_impossible_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        SlipParameters(**kwargs)


def test_ackermann_twist_keeps_the_rear_axle_from_sliding() -> None:
    vx, vy, w = ackermann_twist(1.0, math.radians(20.0), 1.6, -0.8)
    assert vx == 1.0
    assert w == pytest.approx(math.tan(math.radians(20.0)) / 1.6)
    assert vy == pytest.approx(0.8 * w)
    assert vy + w * -0.8 == pytest.approx(0.0)  # the rear axle's lateral velocity


# --- reference paths -------------------------------------------------------------------------


def _gaps(points: np.ndarray) -> np.ndarray:
    return np.hypot(*np.diff(points, axis=0).T)


def _turns(points: np.ndarray) -> np.ndarray:
    headings = np.arctan2(*np.diff(points, axis=0).T[::-1])
    return np.abs(np.remainder(np.diff(headings) + math.pi, math.tau) - math.pi)


def test_reference_path_lengths_and_ends() -> None:
    line = reference_paths.straight(12.0, start=(1.0, 2.0, math.pi / 2))
    assert PathGeometry(line).length_m == pytest.approx(12.0)
    assert line[-1] == pytest.approx((1.0, 14.0))
    bend = reference_paths.arc(20.0, math.pi / 2)
    assert PathGeometry(bend).length_m == pytest.approx(20.0 * math.pi / 2, rel=1e-4)
    assert bend[-1] == pytest.approx((20.0, 20.0))
    right = reference_paths.arc(5.0, -math.pi / 2)
    assert right[-1] == pytest.approx((5.0, -5.0))
    shift = reference_paths.lane_change(3.0, 12.0, lead_m=5.0)
    assert shift[-1] == pytest.approx((22.0, 3.0), abs=1e-9)
    assert shift[:, 1].min() == pytest.approx(0.0) and shift[:, 1].max() == pytest.approx(3.0)
    eight = reference_paths.figure_eight(8.0)
    assert eight[0] == pytest.approx(eight[-1], abs=1e-9)
    assert PathGeometry(eight).length_m == pytest.approx(4 * math.pi * 8.0, rel=1e-3)


def test_reference_paths_are_continuous() -> None:
    track = reference_paths.track()
    gaps = _gaps(track)
    # The lane change samples every step of forward travel, so its sideways slope stretches
    # a step by up to 1/cos(slope) (about 7 % for 3 m over 12 m).
    assert gaps.max() <= 1.1 * reference_paths.STEP_M
    assert gaps.min() > 0.5 * reference_paths.STEP_M
    # No heading jumps where the pieces join (the figure eight's lobes are tangent).
    assert _turns(track).max() < 0.05
    assert PathGeometry(track).length_m == pytest.approx(
        10.0 + 10.0 * math.pi + 22.0 + 32.0 * math.pi, rel=0.01
    )
    end = reference_paths.end_pose(reference_paths.arc(3.0, math.pi / 2))
    assert end == pytest.approx((3.0, 3.0, math.pi / 2), abs=0.02)


# --- closed loop -----------------------------------------------------------------------------


class ConstantTwist:
    """A tracker that always asks for the same twist (for testing the loop itself)."""

    name = "constant"

    def __init__(self, vx_mps: float, yaw_rate_radps: float = 0.0) -> None:
        self.vx_mps = vx_mps
        self.yaw_rate_radps = yaw_rate_radps
        self.resets = 0

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        twist = Twist(pose.stamp_s, self.vx_mps, 0.0, self.yaw_rate_radps)
        return TrackerOutput(twist, TrackerStatus.OK, 1e-6)

    def reset(self) -> None:
        self.resets += 1


def test_closed_loop_drives_the_modules_and_measures_the_error() -> None:
    swerve = SwerveDrive.from_settings(CanSettings.model_validate({"steering_mode": "holonomic"}))
    tracker = ConstantTwist(1.0)
    result = simulate(tracker, reference_paths.straight(50.0), 1.0, swerve, duration_s=10.0)
    assert tracker.resets == 1
    assert result.t_s[-1] == pytest.approx(10.0)
    assert result.speed_error_rms_mps < 1e-3  # first-order wheels settle within 2 s
    assert result.cross_track_rms_m < 1e-9
    assert result.progress_m[-1] == pytest.approx(10.0 - 0.15, abs=0.02)  # the speed lag
    assert not result.goal_reached and result.statuses["ok"] == 500


def test_closed_loop_applies_slip() -> None:
    swerve = SwerveDrive.from_settings(CanSettings())
    slip = SlipParameters(0.1, 0.0, 0.0)
    result = simulate(
        ConstantTwist(1.0), reference_paths.straight(50.0), 1.0, swerve, duration_s=6.0, slip=slip
    )
    assert result.speed_mps[-1] == pytest.approx(0.9, abs=1e-3)
    # Turning with understeer: the yaw falls short by the slip.
    turning = simulate(
        ConstantTwist(1.0, 0.1),
        reference_paths.straight(50.0),
        1.0,
        swerve,
        duration_s=6.0,
        slip=SlipParameters(0.0, 0.2, 0.0),
    )
    rates = np.diff(np.unwrap(turning.yaw_rad)) / np.diff(turning.t_s)
    assert rates[-1] == pytest.approx(0.08, rel=0.02)


def test_module_dynamics_are_first_order_and_rate_limited() -> None:
    dynamics = ModuleDynamics()
    angles, speeds = dynamics.step(np.zeros(4), np.zeros(4), np.full(4, 1.5), np.ones(4), 0.02)
    assert angles == pytest.approx(np.full(4, 3.0 * 0.02))  # rate limit binds on a big step
    assert speeds == pytest.approx(np.full(4, 1.0 - math.exp(-0.02 / 0.15)))


def test_a_windowed_projection_never_leaps_along_a_long_leg() -> None:
    # Straight legs that double back: the robot 3 m off the first leg is nearer the second
    # leg's end, but with a hint on the first leg the projection must stay on it.
    geometry = PathGeometry([[0.0, 0.0], [-27.9, -2.7], [-6.4, 4.9]])
    inside = geometry.project(-5.8, 2.6, s_hint_m=5.0, window_m=6.0)
    assert inside.segment == 0
    assert 3.5 <= inside.s_m <= 11.0
    assert geometry.project(-5.8, 2.6).segment == 1  # without a hint: the global nearest
