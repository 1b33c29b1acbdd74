"""The paper's trial metrics (§4.3) on synthetic trajectories with known answers."""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from swagbot_hw.config.planning import EnergySettings
from swagbot_hw.errors import SwagbotError
from swagbot_hw.sim.energy import power_model_from_settings
from swagbot_hw.sim.metrics import (
    MetricsError,
    MetricSettings,
    TrialRecorder,
    WindowRow,
    closest_agent_histogram,
    cross_track_distance_m,
    summarise_windows,
)

BODY_M = 1.5
DT_S = 0.1
MODEL = power_model_from_settings(EnergySettings(), 220.6)
FLAT_1MPS_W = MODEL.power_w(1.0, 0.0)  # 368.985 W

Point = tuple[float, float]


def drive(
    recorder: TrialRecorder,
    duration_s: float,
    position: Callable[[float], Point],
    velocity: Callable[[float], Point],
    goal: Callable[[float], Point | None],
    *,
    power: Callable[[float], float] | None = None,
    agents: Callable[[float], np.ndarray] | None = None,
    dt_s: float = DT_S,
) -> list[WindowRow]:
    """Feed samples at t = 0, dt, 2 dt, … (accumulated like a plant clock), then finish."""
    t = 0.0
    for _ in range(round(duration_s / dt_s) + 1):
        v = velocity(t)
        recorder.add(
            t,
            position(t),
            v,
            power(t) if power else MODEL.power_w(math.hypot(*v), 0.0),
            goal(t),
            agents(t) if agents else None,
            0.5,
        )
        t += dt_s
    recorder.finish()
    return recorder.windows


def straight(speed_mps: float = 1.0) -> tuple[Callable[[float], Point], Callable[[float], Point]]:
    return (lambda t: (speed_mps * t, 0.0)), (lambda t: (speed_mps, 0.0))


def test_straight_at_1_mps_towards_the_goal() -> None:
    position, velocity = straight()
    recorder = TrialRecorder(BODY_M, reference_path_m=[(0.0, 0.0), (20.0, 0.0)])
    rows = drive(recorder, 10.0, position, velocity, lambda t: (20.0, 0.0))
    assert len(rows) == 10
    for row in rows:
        assert row.complete and row.end_reason == "elapsed"
        assert row.duration_s == pytest.approx(1.0)
        assert row.samples == 11
        assert row.velocity_to_goal_mps == pytest.approx(1.0)
        assert row.progress_m == pytest.approx(1.0)
        assert row.energy_j == pytest.approx(FLAT_1MPS_W)
        assert row.j_per_m_to_goal == pytest.approx(FLAT_1MPS_W)  # J/m = P / v
        assert row.path_deviation_mean_m == pytest.approx(0.0, abs=1e-12)
        assert row.agents_in_vicinity_count == 0 and row.closest_agent_m is None
        assert row.mean_speed_mps == pytest.approx(1.0)
        assert row.distance_travelled_m == pytest.approx(1.0)
    # Windows abut: the end of one is the start of the next.
    for before, after in itertools.pairwise(rows):
        assert before.end_s == after.start_s
    summary = recorder.summary()
    assert summary.windows == 10 and summary.partial_windows_skipped == 0
    assert summary.overall.velocity_to_goal_mps.median == pytest.approx(1.0)
    assert summary.overall.j_per_m_to_goal.median == pytest.approx(368.985, abs=1e-3)
    assert summary.overall.pooled_j_per_m_to_goal == pytest.approx(FLAT_1MPS_W)
    legs = recorder.legs
    assert len(legs) == 1 and not legs[0].ended_by_goal_change
    assert legs[0].progress_m == pytest.approx(10.0)
    assert legs[0].j_per_m_to_goal == pytest.approx(FLAT_1MPS_W)


def test_half_speed_doubles_the_time_part_of_j_per_m() -> None:
    position, velocity = straight(0.5)
    rows = drive(TrialRecorder(BODY_M), 4.0, position, velocity, lambda t: (20.0, 0.0))
    for row in rows:
        assert row.velocity_to_goal_mps == pytest.approx(0.5)
        assert row.j_per_m_to_goal == pytest.approx(MODEL.power_w(0.5, 0.0) / 0.5)


def test_velocity_towards_the_goal_is_progress_not_speed() -> None:
    # Circling the goal at 5 m, 1 m/s: full speed, no progress, J/m undefined.
    radius, omega = 5.0, 1.0 / 5.0
    recorder = TrialRecorder(BODY_M)
    rows = drive(
        recorder,
        5.0,
        lambda t: (radius * math.cos(omega * t), radius * math.sin(omega * t)),
        lambda t: (-math.sin(omega * t), math.cos(omega * t)),
        lambda t: (0.0, 0.0),
    )
    for row in rows:
        assert row.velocity_to_goal_mps == pytest.approx(0.0, abs=1e-9)
        assert row.mean_speed_mps == pytest.approx(1.0)
        assert row.j_per_m_to_goal is None
    overall = recorder.summary().overall
    assert overall.j_per_m_to_goal.n == 0 and overall.j_per_m_undefined_windows == 5
    assert overall.pooled_j_per_m_to_goal is None


def test_moving_away_gives_negative_velocity_and_no_j_per_m() -> None:
    position, velocity = straight()
    rows = drive(TrialRecorder(BODY_M), 3.0, position, velocity, lambda t: (-5.0, 0.0))
    assert all(r.velocity_to_goal_mps == pytest.approx(-1.0) for r in rows)
    assert all(r.j_per_m_to_goal is None for r in rows)


def test_energy_is_the_trapezoid_of_the_power_samples() -> None:
    position, velocity = straight()
    rows = drive(
        TrialRecorder(BODY_M),
        2.0,
        position,
        velocity,
        lambda t: (20.0, 0.0),
        power=lambda t: 200.0 + 100.0 * t,  # ramp: exact under the trapezoid rule
    )
    assert rows[0].energy_j == pytest.approx(250.0)
    assert rows[1].energy_j == pytest.approx(350.0)


def test_deviation_of_a_known_offset() -> None:
    # Driving 0.5 m beside the path (y = 0.5 over the path y = 0), then drifting to 1.0 m.
    recorder = TrialRecorder(BODY_M, reference_path_m=[(-5.0, 0.0), (5.0, 0.0), (30.0, 0.0)])
    rows = drive(
        recorder,
        3.0,
        lambda t: (t, 0.5 if t < 2.0 - 1e-9 else 0.5 + 0.5 * (t - 2.0)),
        lambda t: (1.0, 0.0),
        lambda t: (20.0, 0.0),
    )
    assert rows[0].path_deviation_mean_m == pytest.approx(0.5)
    assert rows[0].path_deviation_max_m == pytest.approx(0.5)
    assert rows[2].path_deviation_mean_m == pytest.approx(0.75)  # time-mean of a ramp 0.5→1.0
    assert rows[2].path_deviation_max_m == pytest.approx(1.0)
    assert recorder.summary().overall.path_deviation_m.median == pytest.approx(0.5)


def test_cross_track_distance_to_a_polyline() -> None:
    path = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    points = np.array([(5.0, 2.0), (12.0, 5.0), (-3.0, 4.0), (10.0, 0.0), (7.0, 3.0)])
    np.testing.assert_allclose(cross_track_distance_m(path, points), [2.0, 2.0, 5.0, 0.0, 3.0])
    assert float(cross_track_distance_m([(1.0, 1.0)], (4.0, 5.0))) == pytest.approx(5.0)
    with pytest.raises(MetricsError):
        cross_track_distance_m(np.zeros((0, 2)), (0.0, 0.0))


def passing_agents(t: float) -> np.ndarray:
    del t
    return np.array([(5.0, 3.0), (40.0, 40.0)])  # one 3 m beside the track, one far away


def test_an_agent_passing_at_a_known_distance() -> None:
    position, velocity = straight()
    recorder = TrialRecorder(BODY_M)
    rows = drive(recorder, 10.0, position, velocity, lambda t: (20.0, 0.0), agents=passing_agents)
    # Closest centre distance 3 m at x = 5, so 3 − 1.5 = 1.5 m beyond the body.
    closest = [r.closest_agent_m for r in rows]
    assert rows[4].closest_agent_m == pytest.approx(1.5)  # window [4, 5] ends at x = 5
    assert min(c for c in closest if c is not None) == pytest.approx(1.5)
    assert rows[0].closest_agent_m == pytest.approx(math.hypot(4.0, 3.0) - BODY_M)
    # Only the near agent is within 8 m (|x − 5| ≤ √55 holds all along).
    assert all(r.agents_in_vicinity_count == 1 for r in rows)
    samples = recorder.closest_agent_samples_m
    assert samples.size == 101
    assert samples.min() == pytest.approx(1.5)
    report = recorder.report_section()
    assert report["min_agent_distance_m"] == pytest.approx(1.5)
    assert report["mean_closest_agent_m"] == pytest.approx(float(samples.mean()))


def test_agent_radius_is_subtracted_only_on_request() -> None:
    position, velocity = straight()
    recorder = TrialRecorder(BODY_M, settings=MetricSettings(subtract_agent_radius=True))
    rows = drive(recorder, 10.0, position, velocity, lambda t: (20.0, 0.0), agents=passing_agents)
    assert rows[4].closest_agent_m == pytest.approx(1.0)  # 3 − 1.5 − 0.5


def test_the_vicinity_is_8_m_from_the_centre_and_its_maximum_counts() -> None:
    # Agents at centre distances 7.9 m and 8.1 m; the second walks in to 7.5 m mid-window.
    recorder = TrialRecorder(BODY_M)
    rows = drive(
        recorder,
        2.0,
        lambda t: (0.0, 0.0),
        lambda t: (0.0, 0.0),
        lambda t: (20.0, 0.0),
        agents=lambda t: np.array([(7.9, 0.0), (0.0, 8.1 if not 0.4 < t < 0.6 else 7.5)]),
    )
    assert [r.agents_in_vicinity_count for r in rows] == [2, 1]
    assert rows[0].closest_agent_m == pytest.approx(6.0)
    assert rows[1].closest_agent_m == pytest.approx(6.4)


def test_a_goal_switch_does_not_jump_progress() -> None:
    # Waypoint A at x = 2.5 is reached at t = 2.5 s; the goal then becomes B at x = 12.5.
    # Measured across the switch, progress would be 0.5 − 9.5 = −9 m in window [2, 3].
    position, velocity = straight()
    recorder = TrialRecorder(BODY_M)
    rows = drive(
        recorder,
        6.0,
        position,
        velocity,
        lambda t: (2.5, 0.0) if t < 2.5 - 1e-9 else (12.5, 0.0),
    )
    assert all(r.velocity_to_goal_mps == pytest.approx(1.0) for r in rows)
    cut = [r for r in rows if r.end_reason == "goal_change"]
    assert len(cut) == 1
    assert (cut[0].start_s, cut[0].end_s) == pytest.approx((2.0, 2.5))
    assert (cut[0].goal_x_m, cut[0].progress_m) == pytest.approx((2.5, 0.5))
    assert not cut[0].complete
    after = rows[rows.index(cut[0]) + 1]
    assert after.start_s == cut[0].end_s and after.goal_x_m == 12.5
    # No step is lost: the windows' energy is the whole trial's.
    assert sum(r.energy_j for r in rows) == pytest.approx(6.0 * FLAT_1MPS_W)
    # The last window, cut by the trial's end ([5.5, 6.0]), is partial too.
    assert rows[-1].end_reason == "end_of_trial" and not rows[-1].complete
    summary = recorder.summary()
    assert summary.partial_windows_skipped == 2
    assert summary.windows == len(rows) - 2
    assert recorder.summary(include_partial=True).windows == len(rows)
    legs = recorder.legs
    assert [leg.goal_x_m for leg in legs] == [2.5, 12.5]
    assert legs[0].ended_by_goal_change and legs[0].progress_m == pytest.approx(2.5)
    assert legs[0].energy_j == pytest.approx(2.5 * FLAT_1MPS_W)
    assert legs[1].progress_m == pytest.approx(3.5)


def test_no_goal_means_no_progress_metrics() -> None:
    position, velocity = straight()
    recorder = TrialRecorder(BODY_M)
    rows = drive(recorder, 3.0, position, velocity, lambda t: None if t < 1.45 else (9.0, 0.0))
    assert rows[0].goal_x_m is None and rows[0].velocity_to_goal_mps is None
    assert rows[0].j_per_m_to_goal is None and rows[0].energy_j == pytest.approx(FLAT_1MPS_W)
    assert rows[1].end_reason == "goal_change"  # None → a goal at t = 1.5
    assert rows[2].velocity_to_goal_mps == pytest.approx(1.0)
    assert len(recorder.legs) == 1


def test_standing_still_waiting_for_agents() -> None:
    # The fail-safe baseline sitting still (§5): 203 W, no progress.
    recorder = TrialRecorder(BODY_M)
    rows = drive(
        recorder,
        3.0,
        lambda t: (0.0, 0.0),
        lambda t: (0.0, 0.0),
        lambda t: (10.0, 0.0),
        agents=lambda t: np.array([(4.0, 0.0)]),
    )
    assert all(r.velocity_to_goal_mps == 0.0 and r.j_per_m_to_goal is None for r in rows)
    assert all(r.energy_j == pytest.approx(203.0) for r in rows)
    only = recorder.summary().by_agents_in_vicinity
    assert len(only) == 2 and only[0].windows == 0 and only[1].windows == 3
    assert only[1].j_per_m_undefined_windows == 3


def row(count: int, velocity: float, j_per_m: float | None, deviation: float) -> WindowRow:
    return WindowRow(
        start_s=0.0,
        end_s=1.0,
        duration_s=1.0,
        samples=11,
        end_reason="elapsed",
        complete=True,
        goal_x_m=0.0,
        goal_y_m=0.0,
        agents_in_vicinity_count=count,
        goal_distance_start_m=10.0,
        goal_distance_end_m=10.0 - velocity,
        progress_m=velocity,
        velocity_to_goal_mps=velocity,
        energy_j=300.0,
        j_per_m_to_goal=j_per_m,
        path_deviation_mean_m=deviation,
        path_deviation_max_m=deviation,
        closest_agent_m=None if count == 0 else 3.0,
        distance_travelled_m=abs(velocity),
        mean_speed_mps=abs(velocity),
    )


def test_summary_medians_and_quartiles_by_agent_count() -> None:
    rows = [
        row(0, 0.8, 375.0, 0.0),
        row(0, 0.9, 333.0, 0.1),
        row(0, 1.0, 300.0, 0.2),
        row(0, 0.7, 428.0, 0.3),
        row(0, 0.6, 500.0, 0.4),
        row(1, 0.5, 600.0, 1.0),
        row(1, 0.0, None, 2.0),
        row(3, 0.2, 1500.0, 3.0),
    ]
    summary = summarise_windows(rows)
    bins = summary.by_agents_in_vicinity
    assert [b.agents_in_vicinity_count for b in bins] == [0, 1, 2, 3]
    assert [b.windows for b in bins] == [5, 2, 0, 1]
    zero = bins[0]
    # numpy's linear quartiles of [0.6, 0.7, 0.8, 0.9, 1.0]
    assert (zero.velocity_to_goal_mps.q1, zero.velocity_to_goal_mps.median) == pytest.approx(
        (0.7, 0.8)
    )
    assert zero.velocity_to_goal_mps.q3 == pytest.approx(0.9)
    assert zero.j_per_m_to_goal.median == pytest.approx(375.0)
    assert zero.path_deviation_m.median == pytest.approx(0.2)
    assert zero.closest_agent_m.n == 0
    one = bins[1]
    assert one.velocity_to_goal_mps.median == pytest.approx(0.25)
    assert one.j_per_m_to_goal.n == 1 and one.j_per_m_undefined_windows == 1
    assert one.pooled_j_per_m_to_goal == pytest.approx(600.0 / 0.5)
    assert bins[2].velocity_to_goal_mps.median is None
    lumped = summarise_windows(rows, top_bin_count=1).by_agents_in_vicinity
    assert [b.windows for b in lumped] == [5, 3]
    partial = replace(rows[0], complete=False, end_reason="goal_change")
    assert summarise_windows([*rows, partial]).partial_windows_skipped == 1
    json.dumps(summary.to_dict())


def test_histogram_of_the_closest_agent_distance() -> None:
    distances = [-0.2, 0.1, 0.3, 0.3, 1.9, 2.0, 2.1, 6.5, 7.0]
    histogram = closest_agent_histogram(distances, bin_width_m=1.0, range_m=(0.0, 6.5))
    assert histogram.edges_m == (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 6.5)
    assert histogram.counts == (3, 1, 2, 0, 0, 0, 1)
    assert (histogram.below_count, histogram.above_count, histogram.total) == (1, 1, 9)
    assert histogram.percent[0] == pytest.approx(100.0 * 3 / 9)
    assert sum(histogram.percent) == pytest.approx(100.0 * 7 / 9)
    assert closest_agent_histogram([]).total == 0
    with pytest.raises(MetricsError):
        closest_agent_histogram(distances, bin_width_m=0.0)


def test_rows_serialise_to_json() -> None:
    position, velocity = straight()
    recorder = TrialRecorder(BODY_M, reference_path_m=[(0.0, 0.0), (9.0, 0.0)])
    drive(recorder, 2.0, position, velocity, lambda t: (9.0, 0.0), agents=passing_agents)
    text = json.dumps([r.to_dict() for r in recorder.windows] + [recorder.report_section()])
    assert "velocity_to_goal_mps" in text


def test_invalid_samples_and_settings_are_refused() -> None:
    recorder = TrialRecorder(BODY_M)
    recorder.add(0.0, (0.0, 0.0), (0.0, 0.0), 203.0, (1.0, 0.0))
    bad_samples: list[Callable[[], object]] = [
        lambda: recorder.add(0.0, (0.0, 0.0), (0.0, 0.0), 203.0, (1.0, 0.0)),
        lambda: recorder.add(1.0, (math.nan, 0.0), (0.0, 0.0), 203.0, (1.0, 0.0)),
        lambda: recorder.add(1.0, (0.0, 0.0), (0.0, 0.0), math.inf, (1.0, 0.0)),
        lambda: recorder.add(1.0, (0.0, 0.0), (0.0, 0.0), 203.0, None, np.zeros((3, 3))),
    ]
    for bad in bad_samples:
        with pytest.raises(MetricsError) as raised:
            bad()
        assert isinstance(raised.value, SwagbotError)
    radius_recorder = TrialRecorder(BODY_M, settings=MetricSettings(subtract_agent_radius=True))
    with pytest.raises(MetricsError):
        radius_recorder.add(0.0, (0.0, 0.0), (0.0, 0.0), 203.0, None, np.ones((3, 2)), [0.5, 0.5])
    recorder.finish()
    assert recorder.finish() is None
    with pytest.raises(MetricsError):
        recorder.add(2.0, (0.0, 0.0), (0.0, 0.0), 203.0, None)
    for settings in (
        {"window_s": 0.0},
        {"vicinity_radius_m": -1.0},
        {"progress_epsilon_m": math.nan},
        {"goal_change_m": -0.1},
    ):
        with pytest.raises(MetricsError):
            MetricSettings(**settings)  # type: ignore[arg-type]
    with pytest.raises(MetricsError):
        TrialRecorder(-1.0)
    with pytest.raises(MetricsError):
        TrialRecorder(BODY_M, reference_path_m=[(0.0, 0.0, 0.0)])
