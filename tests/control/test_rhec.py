"""RHEC tracker: its casadi model against the plant's, closed-loop tracking with slip, slip
estimation, solving at the MPC's own rate and following the plan in between (never an expired
or failed one), fallback on forced and real failures, built-once problems, the ipopt choice."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np
import pytest
from pydantic import ValidationError

import control.rhec as rhec_module
from control.closed_loop import simulate
from control.reference_paths import arc, chain, lane_change, straight
from control.rhec import AckermannGeometry, ControlResult, RhecTracker, pose_step_function
from control.swerve import SwerveDrive
from control.tracker import PathGeometry, Tracker, TrackerOutput, TrackerStatus, zero_output
from control.vehicle_model import SlipParameters, ackermann_twist, apply_slip, integrate_pose
from swagbot_hw.config import load_config
from swagbot_hw.config.can import CanSettings
from swagbot_hw.config.rhec import RhecSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import Path, Pose, Twist

SLIP = SlipParameters(0.1, 0.05, 0.3)
SWERVE = SwerveDrive.from_settings(CanSettings())
ARC_PATH = chain(straight(3.0), arc(20.0, math.pi / 2, (3.0, 0.0, 0.0)))


class _LocalPurePursuit:
    """A minimal rear-axle pure pursuit, used only if `control/pure_pursuit.py` is absent."""

    name = "pure_pursuit"

    def __init__(self, rear_axle_x_m: float, lookahead_m: float = 1.5) -> None:
        self.rear_axle_x_m = rear_axle_x_m
        self.lookahead_m = lookahead_m
        self.s_m: float | None = None

    def reset(self) -> None:
        self.s_m = None

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        geometry = PathGeometry(path.points_m)
        projection = geometry.project(pose.x_m, pose.y_m, self.s_m, 4.0)
        self.s_m = projection.s_m
        if geometry.length_m - projection.s_m < 0.2:
            return zero_output(pose.stamp_s, TrackerStatus.GOAL_REACHED)
        tx, ty = geometry.point_at(projection.s_m + self.lookahead_m)
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        dx = tx - (pose.x_m + c * self.rear_axle_x_m)
        dy = ty - (pose.y_m + s * self.rear_axle_x_m)
        w = speed_ref_mps * 2.0 * (-s * dx + c * dy) / (dx * dx + dy * dy)
        twist = Twist(pose.stamp_s, speed_ref_mps, -w * self.rear_axle_x_m, w)
        return TrackerOutput(twist, TrackerStatus.OK, cross_track_m=projection.cross_track_m)


def make_fallback() -> Tracker:
    """The real pure pursuit where it exists, else the local one."""
    rear_x = SWERVE.geometry.rear_axle_x_m
    try:
        from control.pure_pursuit import PurePursuitTracker
        from swagbot_hw.config.pure_pursuit import PurePursuitSettings
    except ImportError:
        return _LocalPurePursuit(rear_x)
    return PurePursuitTracker(PurePursuitSettings(), "ackermann", rear_axle_x_m=rear_x)


class RecordingTracker:
    """Wraps a tracker and keeps its outputs (to check what the fallback produced)."""

    def __init__(self, inner: Tracker) -> None:
        self.inner = inner
        self.name = inner.name
        self.outputs: list[TrackerOutput] = []

    def reset(self) -> None:
        self.inner.reset()

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        output = self.inner.update(pose, path, speed_ref_mps)
        self.outputs.append(output)
        return output


#: Tracking tests must not depend on how busy the test machine is: a generous budget (the
#: budget's own behaviour is tested with the smallest one).
RELAXED_MS = 50.0


def make_rhec(fallback: Tracker | None = None, **overrides: Any) -> RhecTracker:
    return RhecTracker(RhecSettings(**overrides), SWERVE, fallback or make_fallback())


# --- the model ---------------------------------------------------------------------------------


def test_casadi_model_is_the_plants_slip_model() -> None:
    geometry = AckermannGeometry.from_swerve(SWERVE)
    step = pose_step_function(geometry)
    slip = SlipParameters(0.12, 0.07, 0.4)
    pose = (1.0, -2.0, 0.3)
    speed, steer, dt = 1.2, 0.25, 0.1
    kinematic = ackermann_twist(speed, steer, geometry.wheelbase_m, geometry.rear_axle_x_m)
    expected = integrate_pose(*pose, *apply_slip(*kinematic, slip), dt)
    got = np.asarray(step(pose, speed, steer, [0.12, 0.07, 0.4], dt)).ravel()
    assert got == pytest.approx(expected, abs=1e-9)


def test_bicycle_limit_keeps_the_inner_wheel_in_range() -> None:
    geometry = AckermannGeometry.from_swerve(SWERVE)
    assert geometry.wheelbase_m == pytest.approx(1.6)
    vx, _, w = geometry.twist(1.0, geometry.max_steer_rad)
    setpoints = SWERVE.setpoints(vx, 0.0, w, np.zeros(4))
    # At the bicycle limit the swerve's own limit is just reached, not cut below it.
    assert setpoints.twist[2] / setpoints.speed_scale_ratio == pytest.approx(w, rel=1e-9)
    assert np.max(np.abs(setpoints.steer_angles_rad)) == pytest.approx(math.radians(35.0))


# --- closed loop -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "points", [ARC_PATH, lane_change(3.0, 12.0)], ids=["arc_20m", "lane_change_3m"]
)
def test_tracks_with_slip_at_1mps(points: np.ndarray) -> None:
    tracker = make_rhec(solve_budget_ms=RELAXED_MS)
    result = simulate(tracker, points, 1.0, SWERVE, duration_s=60.0, slip=SLIP)
    assert result.goal_reached
    assert result.cross_track_rms_m <= 0.05
    assert result.cross_track_max_m <= 0.1
    # Slip compensation: the body, not the wheels, makes the reference speed.
    assert result.speed_error_rms_mps <= 0.06
    counters = tracker.counters()
    assert counters.failures == 0
    assert counters.fallback_ticks <= 0.01 * counters.ticks  # a stalled machine, if any


def test_estimates_the_injected_slip() -> None:
    injected = SlipParameters(0.15, 0.05, 0.3)
    tracker = make_rhec(solve_budget_ms=RELAXED_MS)
    path = chain(straight(3.0), arc(10.0, math.pi, (3.0, 0.0, 0.0)))
    simulate(tracker, path, 1.0, SWERVE, duration_s=20.0, slip=injected, stop_at_goal=False)
    estimate = tracker.slip_estimate()
    assert 0.12 <= estimate.longitudinal_ratio <= 0.18
    assert 0.04 <= estimate.yaw_ratio <= 0.06
    assert 0.24 <= estimate.lateral_s <= 0.36
    assert tracker.counters().estimation_failures == 0


# --- failures and fallback ---------------------------------------------------------------------


class _FailAt:
    """Drives the RHEC and forces `ticks` failures at tick `at`, keeping every output."""

    def __init__(self, rhec: RhecTracker, at: int, ticks: int) -> None:
        self.rhec, self.at, self.ticks = rhec, at, ticks
        self.name = rhec.name
        self.count = 0
        self.outputs: list[TrackerOutput] = []
        self.healthy: list[bool] = []

    def reset(self) -> None:
        self.rhec.reset()

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        if self.count == self.at:
            self.rhec.inject_failure(self.ticks)
        self.count += 1
        output = self.rhec.update(pose, path, speed_ref_mps)
        self.outputs.append(output)
        self.healthy.append(self.rhec.health().ok)
        return output


def test_forced_failure_falls_back_in_the_same_tick_and_recovers() -> None:
    fallback = RecordingTracker(make_fallback())
    rhec = make_rhec(fallback, health_hold_s=0.5, solve_budget_ms=RELAXED_MS)
    driver = _FailAt(rhec, at=200, ticks=5)
    result = simulate(driver, ARC_PATH, 1.0, SWERVE, duration_s=8.0, slip=SLIP)
    failed = driver.outputs[200:205]
    assert all(o.status is TrackerStatus.FALLBACK for o in failed)
    assert all("injected failure" in o.note and "fallback" in o.note for o in failed)
    # Exactly the fallback's twist, from the same tick (it runs every tick, kept warm).
    assert len(fallback.outputs) == len(driver.outputs)
    assert [o.twist for o in failed] == [o.twist for o in fallback.outputs[200:205]]
    assert all(o.twist.vx_mps > 0.8 for o in failed)  # bumpless: no restart from standstill
    counters = rhec.counters()
    assert counters.injected_failures == 5
    assert counters.fallback_ticks == 5
    assert not any(driver.healthy[200:205])
    # Recovers: the next tick is the RHEC's again, health clears after health_hold_s.
    assert driver.outputs[205].status is TrackerStatus.OK
    assert driver.healthy[-1]
    assert rhec.health().state == "ok"
    assert result.cross_track_max_m <= 0.1


class _FailOnPlanTick:
    """Drives the RHEC and, once after `after` ticks, forces one failure on a tick that would
    have been served from the plan (the tick right after a solve)."""

    def __init__(self, rhec: RhecTracker, after: int) -> None:
        self.rhec, self.after = rhec, after
        self.name = rhec.name
        self.outputs: list[TrackerOutput] = []
        self.solved: list[bool] = []
        self.failed_at: int | None = None

    def reset(self) -> None:
        self.rhec.reset()

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        if self.failed_at is None and len(self.outputs) >= self.after and self.solved[-1]:
            self.rhec.inject_failure(1)
            self.failed_at = len(self.outputs)
        output = self.rhec.update(pose, path, speed_ref_mps)
        self.outputs.append(output)
        self.solved.append(self.rhec.last_timing().solved)
        return output


def test_forced_failure_on_a_plan_tick_falls_back_in_that_tick() -> None:
    fallback = RecordingTracker(make_fallback())
    rhec = make_rhec(fallback, solve_budget_ms=RELAXED_MS)
    driver = _FailOnPlanTick(rhec, after=150)
    simulate(driver, ARC_PATH, 1.0, SWERVE, duration_s=4.0, slip=SLIP)
    at = driver.failed_at
    assert at is not None
    assert driver.outputs[at].status is TrackerStatus.FALLBACK
    assert "injected failure" in driver.outputs[at].note
    assert driver.outputs[at].twist == fallback.outputs[at].twist
    # The plan is dropped with the fallback: the next tick solves afresh, not from the plan.
    assert driver.outputs[at + 1].status is TrackerStatus.OK and driver.solved[at + 1]
    assert rhec.counters().fallback_ticks == rhec.counters().injected_failures == 1


def test_real_failures_fall_back_and_are_counted() -> None:
    # IPOPT cannot finish within the smallest budget: every tick is a failure or an overrun.
    rhec = make_rhec(solver="ipopt", solve_budget_ms=0.5)
    result = simulate(rhec, ARC_PATH, 1.0, SWERVE, duration_s=1.0, slip=SLIP)
    counters = rhec.counters()
    assert result.statuses[TrackerStatus.FALLBACK.value] == counters.ticks == 50
    assert counters.failures + counters.overruns == counters.fallback_ticks == 50
    health = rhec.health()
    assert not health.ok and health.state == "degraded"
    assert "pure_pursuit fallback" in health.reason


# --- solving at the MPC's rate, following the plan in between -----------------------------------


class _Observer:
    """Drives the RHEC keeping, per tick, the output, the timing and the plan after it."""

    def __init__(self, rhec: RhecTracker) -> None:
        self.rhec = rhec
        self.name = rhec.name
        self.rows: list[tuple[Pose, TrackerOutput, Any, Any]] = []

    def reset(self) -> None:
        self.rhec.reset()

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        output = self.rhec.update(pose, path, speed_ref_mps)
        self.rows.append((pose, output, self.rhec.last_timing(), self.rhec.last_plan()))
        return output


def test_between_solves_the_output_follows_the_plan() -> None:
    rhec = make_rhec(solve_budget_ms=RELAXED_MS)
    observer = _Observer(rhec)
    result = simulate(observer, ARC_PATH, 1.0, SWERVE, duration_s=10.0, slip=SLIP)
    counters = rhec.counters()
    assert counters.ticks == 500 and counters.fallback_ticks == 0 and counters.replans == 0
    # Default: one solve per mpc_step_s (every fifth 20 ms tick), the rest from the plan.
    assert abs(counters.solves - counters.ticks / 5) <= 2
    assert counters.solves + counters.plan_ticks == counters.ticks
    plan_ticks = 0
    bookkeeping_s: list[float] = []
    for pose, output, timing, plan in observer.rows:
        assert output.status is TrackerStatus.OK
        assert plan is not None
        # The command is the plan's, one tick ahead of the pose stamp (as on a solve tick).
        assert timing.plan_offset_s == pytest.approx(pose.stamp_s - plan.stamp_s + rhec.tick_s)
        assert timing.plan_offset_s <= plan.horizon_s
        speed, steer = plan.command_at(timing.plan_offset_s)
        assert output.twist.vx_mps == pytest.approx(speed, abs=1e-12)
        assert output.twist.yaw_rate_radps == pytest.approx(
            speed * math.tan(steer) / rhec.geometry.wheelbase_m, abs=1e-12
        )
        if not timing.solved:
            plan_ticks += 1
            assert timing.control_s == 0.0 and timing.control_iterations == 0
            if timing.estimation_iterations == 0:
                bookkeeping_s.append(output.solve_time_s)
        # The MHE and the MPC never share a tick (a solve due on an MHE tick waits one).
        assert not (timing.solved and timing.estimation_iterations > 0)
    assert plan_ticks == counters.plan_ticks
    assert float(np.median(bookkeeping_s)) < 1e-3  # ~0.1 ms: projection and interpolation
    # The plan interpolated between nodes keeps the rate limits tick to tick.
    speeds = np.array([row[1].twist.vx_mps for row in observer.rows])
    assert np.max(np.diff(speeds)) <= 0.5 * 0.02 + 1e-9
    assert result.cross_track_rms_m <= 0.05


def _straight_poses(stamps: list[float]) -> list[Pose]:
    return [Pose(t, 1.0 * t, 0.0, 0.0, 0.0, 0.0, 0.0) for t in stamps]


def _drive(rhec: RhecTracker, stamps: list[float]) -> list[tuple[TrackerOutput, Any, Any]]:
    path = Path(0.0, np.array([[0.0, 0.0], [50.0, 0.0]]), 1.0)
    rows = []
    for pose in _straight_poses(stamps):
        plan_before = rhec.last_plan()
        output = rhec.update(pose, path, 1.0)
        rows.append((output, rhec.last_timing(), plan_before))
    return rows


def test_an_expired_plan_is_never_driven() -> None:
    # Period = horizon (5 × 0.1 s): with jittered stamps a plan runs out before the period.
    rhec = make_rhec(
        solve_budget_ms=RELAXED_MS,
        horizon_steps=5,
        solve_period_s=0.5,
        replan_deviation_m=0.0,
    )
    rng = np.random.default_rng(1)
    stamps = list(np.cumsum(rng.uniform(0.015, 0.03, 200)))
    stamps += [stamps[-1] + 1.0 + 0.02 * k for k in range(5)]  # a stall longer than the horizon
    rows = _drive(rhec, stamps)
    expired_solves = 0
    for (output, timing, before), stamp in zip(rows, stamps, strict=True):
        assert output.status is TrackerStatus.OK
        assert timing.plan_offset_s <= 0.5 + 1e-9
        if before is not None and stamp - before.stamp_s + rhec.tick_s > before.horizon_s:
            assert timing.solved  # the old plan would have run out during this tick
            if stamp - before.stamp_s < rhec.solve_period_s - 0.5 * rhec.tick_s:
                expired_solves += 1  # not yet due
    assert expired_solves > 0  # the expiry, not the period, made those solves
    assert rows[-5][1].solved  # after the stall


def test_a_failed_solve_leaves_no_plan_to_drive(monkeypatch: pytest.MonkeyPatch) -> None:
    rhec = make_rhec(solve_budget_ms=RELAXED_MS, replan_deviation_m=0.0)
    controller = rhec._controller
    real: Callable[..., ControlResult] = controller.solve
    calls = {"n": 0}

    def failing_second(*args: Any) -> ControlResult:
        calls["n"] += 1
        if calls["n"] == 2:
            return ControlResult(False, 0.0, 0.0, 0.0, 20, "mpc: Maximum_Iterations_Exceeded")
        return real(*args)

    monkeypatch.setattr(controller, "solve", failing_second)
    rows = _drive(rhec, [0.02 * k for k in range(12)])
    solved = [timing.solved for _, timing, _ in rows]
    statuses = [output.status for output, _, _ in rows]
    # Tick 0 solves, 1–4 follow its plan, 5 fails → fallback, 6 solves again at once.
    assert solved[:7] == [True, False, False, False, False, True, True]
    assert statuses[5] is TrackerStatus.FALLBACK and "Maximum_Iterations" in rows[5][0].note
    assert rhec.last_plan() is not None and rows[6][2] is None  # nothing to drive at tick 6
    assert all(status is TrackerStatus.OK for status in statuses[6:])


def test_a_pose_off_the_plan_is_replanned_at_once() -> None:
    rhec = make_rhec(solve_budget_ms=RELAXED_MS, replan_deviation_m=0.1)
    path = Path(0.0, np.array([[0.0, 0.0], [50.0, 0.0]]), 1.0)
    for k in range(3):
        rhec.update(Pose(0.02 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), path, 1.0)
    assert rhec.counters().solves == 1
    rhec.update(Pose(0.06, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0), path, 1.0)  # a 0.3 m jump
    assert rhec.last_timing().solved
    assert rhec.counters().replans == 1 and rhec.counters().solves == 2


def test_a_new_speed_reference_is_solved_for_at_once() -> None:
    rhec = make_rhec(solve_budget_ms=RELAXED_MS)
    path = Path(0.0, np.array([[0.0, 0.0], [50.0, 0.0]]), 1.0)
    rhec.update(Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), path, 1.0)
    rhec.update(Pose(0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), path, 1.0)
    assert not rhec.last_timing().solved
    rhec.update(Pose(0.04, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), path, 0.5)
    assert rhec.last_timing().solved


def test_solve_period_below_the_tick_solves_every_tick() -> None:
    rhec = RhecTracker(RhecSettings(solve_period_s=0.02), SWERVE, make_fallback(), tick_s=0.05)
    assert rhec.solve_period_s == 0.05


def test_problems_are_built_once(monkeypatch: pytest.MonkeyPatch) -> None:
    rhec = make_rhec(solve_budget_ms=RELAXED_MS)
    builds = {"nlpsol": 0, "Function": 0}

    def counting(name: str, original: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            builds[name] += 1
            return original(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(rhec_module.ca, "nlpsol", counting("nlpsol", ca.nlpsol))
    monkeypatch.setattr(rhec_module.ca, "Function", counting("Function", ca.Function))
    result = simulate(rhec, ARC_PATH, 1.0, SWERVE, duration_s=2.0, slip=SLIP)  # 100 ticks
    assert rhec.counters().ticks == 100
    assert 19 <= rhec.counters().solves <= 21  # one per mpc_step_s = solve_period_s
    assert rhec.counters().solves + rhec.counters().plan_ticks == 100
    assert rhec.counters().estimations >= 15
    assert builds == {"nlpsol": 0, "Function": 0}
    assert rhec.build_count == 1
    assert result.statuses[TrackerStatus.OK.value] >= 95


def test_ipopt_solver_tracks() -> None:
    # An interior-point method needs more iterations than warm-started SQP (docs/rhec.md).
    tracker = make_rhec(solver="ipopt", solve_budget_ms=RELAXED_MS, max_iterations_count=100)
    result = simulate(tracker, lane_change(1.0, 6.0, 2.0), 1.0, SWERVE, duration_s=15.0, slip=SLIP)
    assert result.goal_reached
    assert result.cross_track_rms_m <= 0.05
    assert tracker.counters().failures == 0


# --- edges and config --------------------------------------------------------------------------


def test_no_path_is_a_zero_twist() -> None:
    rhec = make_rhec()
    pose = Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    output = rhec.update(pose, Path(0.0, np.zeros((1, 2)), 1.0), 1.0)
    assert output.status is TrackerStatus.NO_PATH
    assert output.twist.vx_mps == 0.0 and output.twist.yaw_rate_radps == 0.0


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("horizon_steps", 2),
        ("mpc_step_s", 0.0),
        ("estimation_window_points", 2),
        ("solver", "acados"),
        ("solve_budget_ms", 0.0),
        ("solve_period_s", 0.01),
        ("solve_period_s", 0.6),
        ("replan_deviation_m", -0.1),
        ("max_speed_mps", 0.0),
        ("steer_rate_weight_coeff", 0.0),
        ("longitudinal_slip_max_ratio", 1.0),
    ],
)
def test_invalid_setting_is_refused(key: str, value: Any) -> None:
    with pytest.raises(ValidationError, match=key):
        RhecSettings(**{key: value})


def test_solve_period_longer_than_the_horizon_is_refused(
    write_toml: Callable[[str, str], FilePath],
) -> None:
    path = write_toml("a.toml", "[control.rhec]\nhorizon_steps = 5\nsolve_period_s = 0.2\n")
    path.write_text(path.read_text() + "mpc_step_s = 0.02\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    (problem,) = caught.value.problems
    assert problem.path == "control.rhec.solve_period_s"
    assert "horizon" in problem.reason
    assert RhecSettings(horizon_steps=5, mpc_step_s=0.04, solve_period_s=0.2).cross_check("x") == []
