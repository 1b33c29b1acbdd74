"""Agent histories: resampling tracks at any rate to the planning step, fill-in, staleness."""

from __future__ import annotations

import numpy as np
import pytest

from planning.local.history import AgentHistoryBuffer
from swagbot_hw.messages import Track

STEP_S = 0.2


def track(track_id: int, x_m: float, y_m: float, size_m: float = 0.5) -> Track:
    return Track(track_id, (x_m, y_m, 0.0), (0.0, 0.0, 0.0), (size_m, size_m, 1.7), 1.0)


def feed_walk(
    buffer: AgentHistoryBuffer,
    track_id: int,
    stamps_s: np.ndarray,
    start_xy: tuple[float, float],
    velocity_mps: tuple[float, float],
) -> None:
    for stamp in stamps_s:
        x, y = np.asarray(start_xy) + (stamp - stamps_s[0]) * np.asarray(velocity_mps)
        buffer.update(float(stamp), [track(track_id, float(x), float(y))])


def test_irregular_samples_are_interpolated_at_the_planning_step() -> None:
    buffer = AgentHistoryBuffer()
    # 7 Hz with jitter on its own clock, walking at (0.8, −0.3) m/s.
    rng = np.random.default_rng(3)
    stamps = np.cumsum(np.full(30, 1 / 7) + rng.uniform(-0.02, 0.02, 30))
    feed_walk(buffer, 4, stamps, (1.0, 2.0), (0.8, -0.3))
    now = float(stamps[-1]) - 0.05
    (agent,) = buffer.observations(now, 12, STEP_S)
    times = now - STEP_S * np.arange(11, -1, -1)
    expected = np.array([1.0, 2.0]) + (times - stamps[0])[:, None] * np.array([0.8, -0.3])
    assert agent.track_id == 4
    np.testing.assert_allclose(agent.history_xy_m, expected, atol=1e-9)


def test_steps_before_a_track_began_are_filled_in_at_constant_velocity() -> None:
    buffer = AgentHistoryBuffer()
    stamps = 10.0 + np.arange(6) * 0.1  # seen for 0.5 s at 10 Hz
    feed_walk(buffer, 1, stamps, (0.0, 0.0), (1.0, 0.5))
    (agent,) = buffer.observations(float(stamps[-1]), 12, STEP_S)
    times = stamps[-1] - STEP_S * np.arange(11, -1, -1)
    expected = (times - stamps[0])[:, None] * np.array([1.0, 0.5])
    np.testing.assert_allclose(agent.history_xy_m, expected, atol=1e-9)
    assert agent.history_xy_m.shape == (12, 2)


def test_a_track_seen_once_is_filled_in_standing_and_a_late_stamp_extrapolates() -> None:
    buffer = AgentHistoryBuffer()
    buffer.update(5.0, [track(2, 3.0, -1.0)])
    (agent,) = buffer.observations(5.0, 12, STEP_S)
    np.testing.assert_array_equal(agent.history_xy_m, np.tile([3.0, -1.0], (12, 1)))
    # Walking at 1 m/s along x, last seen 0.15 s before the planning stamp.
    feed_walk(buffer, 3, 5.0 + np.arange(5) * 0.2, (0.0, 0.0), (1.0, 0.0))
    (_, walker) = buffer.observations(5.95, 3, STEP_S)
    np.testing.assert_allclose(walker.history_xy_m[:, 0], [0.55, 0.75, 0.95], atol=1e-9)


def test_stale_tracks_are_left_out_then_forgotten() -> None:
    buffer = AgentHistoryBuffer(stale_after_s=1.0)
    buffer.update(0.0, [track(1, 0.0, 0.0), track(2, 5.0, 0.0)])
    buffer.update(0.6, [track(2, 5.0, 0.1)])
    assert [a.track_id for a in buffer.observations(0.6, 4, STEP_S)] == [1, 2]
    assert [a.track_id for a in buffer.observations(1.2, 4, STEP_S)] == [2]
    assert len(buffer) == 2  # still held: no update since
    buffer.update(1.3, [track(2, 5.0, 0.2)])
    assert len(buffer) == 1


def test_out_of_order_and_non_finite_samples_are_ignored() -> None:
    buffer = AgentHistoryBuffer()
    buffer.update(1.0, [track(1, 1.0, 0.0)])
    buffer.update(0.5, [track(1, 9.0, 9.0)])
    buffer.update(1.2, [track(1, float("nan"), 0.0)])
    assert buffer.ignored_samples_count == 2
    (agent,) = buffer.observations(1.0, 2, STEP_S)
    np.testing.assert_array_equal(agent.history_xy_m, [[1.0, 0.0], [1.0, 0.0]])


def test_old_samples_are_trimmed_without_losing_the_history_asked_for() -> None:
    buffer = AgentHistoryBuffer(retain_s=3.0)
    stamps = np.arange(0.0, 20.0, 0.1)
    feed_walk(buffer, 1, stamps, (0.0, 0.0), (0.5, 0.0))
    (agent,) = buffer.observations(float(stamps[-1]), 12, STEP_S)
    expected = 0.5 * (stamps[-1] - STEP_S * np.arange(11, -1, -1))
    np.testing.assert_allclose(agent.history_xy_m[:, 0], expected, atol=1e-9)
    assert len(buffer._tracks[1].stamps_s) <= 32


def test_ordered_by_id_with_radius_from_the_footprint() -> None:
    buffer = AgentHistoryBuffer(min_radius_m=0.5, max_radius_m=1.5)
    buffer.update(0.0, [track(9, 0.0, 0.0, 0.4), track(3, 1.0, 0.0, 1.6), track(5, 2, 0, 9.0)])
    agents = buffer.observations(0.0, 1, STEP_S)
    assert [a.track_id for a in agents] == [3, 5, 9]
    assert [a.radius_m for a in agents] == pytest.approx([0.8 * np.sqrt(2), 1.5, 0.5])


def test_invalid_arguments_raise() -> None:
    with pytest.raises(ValueError, match="stale_after_s"):
        AgentHistoryBuffer(stale_after_s=0.0)
    with pytest.raises(ValueError, match="radius"):
        AgentHistoryBuffer(min_radius_m=2.0, max_radius_m=1.0)
    buffer = AgentHistoryBuffer()
    with pytest.raises(ValueError, match="steps"):
        buffer.observations(0.0, 0, STEP_S)
    with pytest.raises(ValueError, match="step_s"):
        buffer.observations(0.0, 3, 0.0)
