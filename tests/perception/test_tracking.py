"""The cluster tracker (`perception/tracking.py`): identities through crossings and occlusions,
ghosts never published, velocity convergence, ID uniqueness, deletion time, bad input counted,
class scores, and the config's cross-checks.

Walkers are boxes of LiDAR-like points (0.5 × 0.5 × 1.7 m) whose centroid also jitters by
5 cm per rotation (the visible side changes with the view); two walkers closer than 0.6 m
come out as one merged cluster, as the voxel-adjacency clustering would give them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pytest

from perception.tracking import (
    CLASS_ORDER,
    MultiObjectTracker,
    TrackingResult,
    TrackState,
    UpdateStatus,
    best_class,
    white_noise_acceleration_covariance,
)
from perception.types import Cluster
from swagbot_hw.config import load_config
from swagbot_hw.config.perception import TrackingSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import ObjectClass, Tracks

PERIOD_S = 0.1
T0_S = 100.0
WALKER_HALF_EXTENT_M = np.array([0.25, 0.25, 0.85])
MERGE_DISTANCE_M = 0.6
Position = Callable[[float], np.ndarray]


def walker_cluster(centre_xy_m: np.ndarray, rng: np.random.Generator) -> Cluster:
    centre = np.array([centre_xy_m[0], centre_xy_m[1], WALKER_HALF_EXTENT_M[2]])
    jitter = np.append(rng.normal(0.0, 0.05, 2), 0.0)
    points = centre + jitter + rng.uniform(-WALKER_HALF_EXTENT_M, WALKER_HALF_EXTENT_M, (40, 3))
    return Cluster(points)


def straight_walker(start_xy_m: tuple[float, float], velocity_mps: tuple[float, float]) -> Position:
    start, velocity = np.array(start_xy_m), np.array(velocity_mps)
    return lambda t_s: start + velocity * t_s


def rotation_clusters(positions_m: list[np.ndarray], rng: np.random.Generator) -> list[Cluster]:
    """One cluster per walker, or one merged cluster for two walkers closer than 0.6 m."""
    if len(positions_m) == 2 and np.linalg.norm(positions_m[0] - positions_m[1]) < MERGE_DISTANCE_M:
        a, b = (walker_cluster(p, rng) for p in positions_m)
        return [Cluster(np.vstack([a.points_m, b.points_m]))]
    return [walker_cluster(p, rng) for p in positions_m]


def stamps(duration_s: float, start_s: float = T0_S) -> Iterable[tuple[float, float]]:
    """(stamp, time since start) of each rotation over `duration_s`."""
    for k in range(round(duration_s / PERIOD_S)):
        yield start_s + k * PERIOD_S, k * PERIOD_S


def nearest(tracks: Iterable[TrackState], xy_m: np.ndarray) -> TrackState:
    return min(tracks, key=lambda t: float(np.linalg.norm(np.array(t.position_m[:2]) - xy_m)))


def track_by_id(result: TrackingResult, track_id: int) -> TrackState:
    (track,) = [t for t in result.tracks if t.track_id == track_id]
    return track


def walked_tracker(
    walker: Position, duration_s: float, settings: TrackingSettings | None = None
) -> tuple[MultiObjectTracker, TrackingResult, np.random.Generator]:
    tracker = MultiObjectTracker(settings or TrackingSettings())
    rng = np.random.default_rng(7)
    result = None
    for stamp_s, t_s in stamps(duration_s):
        result = tracker.update(stamp_s, [walker_cluster(walker(t_s), rng)])
    assert result is not None
    return tracker, result, rng


# --- identities ------------------------------------------------------------------------------


@pytest.mark.parametrize("crossing_angle_deg", [90.0, 60.0, 180.0])
def test_crossing_walkers_keep_their_ids(crossing_angle_deg: float) -> None:
    # Both reach the origin at t = 5 s at 1.2 m/s; at 180° they meet head on along lines
    # 0.8 m apart (people pass each other), otherwise their paths cross at the origin.
    speed_mps, meet_s = 1.2, 5.0
    angle = math.radians(crossing_angle_deg)
    va = (speed_mps, 0.0)
    vb = (speed_mps * math.cos(angle), speed_mps * math.sin(angle))
    offset_b = 0.8 if crossing_angle_deg == 180.0 else 0.0
    walker_a = straight_walker((-speed_mps * meet_s, 0.0), va)
    walker_b = straight_walker((-vb[0] * meet_s, -vb[1] * meet_s + offset_b), vb)
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(3)
    ids: dict[str, int] = {}
    for stamp_s, t_s in stamps(10.0):
        truth = {"a": walker_a(t_s), "b": walker_b(t_s)}
        result = tracker.update(stamp_s, rotation_clusters(list(truth.values()), rng))
        if t_s == pytest.approx(1.0):
            assert len(result.tracks) == 2
            ids = {name: nearest(result.tracks, xy).track_id for name, xy in truth.items()}
            assert len(set(ids.values())) == 2
        if t_s >= 1.0:
            for name, xy in truth.items():
                track = track_by_id(result, ids[name])
                assert np.linalg.norm(np.array(track.position_m[:2]) - xy) < 0.6, (name, t_s)
    assert len(result.tracks) == 2


def test_one_second_occlusion_keeps_the_id_and_predicts_within_half_a_metre() -> None:
    walker = straight_walker((0.0, 0.0), (1.2, 0.0))
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(11)
    occluded = (3.0, 4.0)  # seen last at 2.9 s; ten rotations without it; back at 4.0 s
    track_id, coasted = None, None
    for stamp_s, t_s in stamps(6.0):
        hidden = occluded[0] - 1e-9 <= t_s < occluded[1] - 1e-9
        result = tracker.update(stamp_s, [] if hidden else [walker_cluster(walker(t_s), rng)])
        if t_s == pytest.approx(2.0):
            (track,) = result.tracks
            track_id = track.track_id
        if hidden:
            (coasted,) = result.tracks
            assert coasted.track_id == track_id
            assert coasted.coast_s > 0.0
        if t_s == pytest.approx(occluded[1]):
            assert coasted is not None
            predicted_m = np.array(coasted.position_m[:2]) + PERIOD_S * np.array(
                coasted.velocity_mps[:2]
            )
            assert np.linalg.norm(predicted_m - walker(t_s)) < 0.5
            (track,) = result.tracks
            assert track.track_id == track_id
            assert track.coast_s == 0.0
    assert [t.track_id for t in result.tracks] == [track_id]
    assert tracker.counters.tracks_started_count == 1


@pytest.mark.parametrize("rotations", [1, 2])
def test_a_ghost_cluster_never_becomes_a_confirmed_track(rotations: int) -> None:
    walker = straight_walker((0.0, 0.0), (1.0, 0.5))
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(5)
    ghost_xy = np.array([8.0, -4.0])
    published: set[int] = set()
    for stamp_s, t_s in stamps(4.0):
        clusters = [walker_cluster(walker(t_s), rng)]
        if 1.0 - 1e-9 <= t_s < 1.0 + rotations * PERIOD_S - 1e-9:
            clusters.append(walker_cluster(ghost_xy, rng))
        result = tracker.update(stamp_s, clusters)
        published |= {t.track_id for t in result.tracks}
    assert len(published) == 1
    assert tracker.counters.tracks_started_count == 2
    assert tracker.counters.tracks_deleted_count == 1
    assert len(tracker.tracks(include_tentative=True)) == 1


@pytest.mark.parametrize("seed", range(10))
def test_velocity_converges_to_the_walking_speed_within_two_seconds(seed: int) -> None:
    heading = math.radians(30.0)
    true_velocity = 1.2 * np.array([math.cos(heading), math.sin(heading)])
    walker = straight_walker((2.0, -3.0), (true_velocity[0], true_velocity[1]))
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(seed)
    speed_errors_mps, velocity_errors_mps = [], []
    for stamp_s, t_s in stamps(6.0):
        result = tracker.update(stamp_s, [walker_cluster(walker(t_s), rng)])
        if t_s >= 2.0 - 1e-9:  # from the 21st rotation on: 2 s after the first sighting
            (track,) = result.tracks
            velocity = np.array(track.velocity_mps[:2])
            speed_errors_mps.append(abs(float(np.linalg.norm(velocity)) - 1.2))
            velocity_errors_mps.append(float(np.linalg.norm(velocity - true_velocity)))
    assert max(speed_errors_mps) < 0.1
    assert max(velocity_errors_mps) < 0.15  # and pointing the right way


def _stop_and_go(t_s: float) -> np.ndarray:
    """1.2 m/s; from 3 s a stop within 0.5 s (2.4 m/s²); 1 s standing; off again at once."""
    if t_s < 3.0:
        return np.array([1.2 * t_s, 0.0])
    if t_s < 3.5:
        return np.array([3.6 + 1.2 * (t_s - 3.0) - 1.2 * (t_s - 3.0) ** 2, 0.0])
    if t_s < 4.5:
        return np.array([3.9, 0.0])
    return np.array([3.9 + 1.2 * (t_s - 4.5), 0.0])


def _sharp_turn(t_s: float) -> np.ndarray:
    """1.2 m/s east, then at once 1.2 m/s north (a 90° turn in one rotation)."""
    return np.array([1.2 * t_s, 0.0]) if t_s < 3.0 else np.array([3.6, 1.2 * (t_s - 3.0)])


def _circle(t_s: float) -> np.ndarray:
    """1.2 m/s east for 2 s, then round a 2 m circle (0.72 m/s² towards its centre)."""
    if t_s < 2.0:
        return np.array([1.2 * t_s, 0.0])
    angle = 1.2 * (t_s - 2.0) / 2.0
    return np.array([2.4 + 2.0 * math.sin(angle), 2.0 - 2.0 * math.cos(angle)])


@pytest.mark.parametrize("walker", [_stop_and_go, _sharp_turn, _circle])
@pytest.mark.parametrize("seed", range(3))
def test_manoeuvres_keep_the_id(walker: Position, seed: int) -> None:
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(seed)
    for stamp_s, t_s in stamps(8.0):
        result = tracker.update(stamp_s, [walker_cluster(walker(t_s), rng)])
    assert tracker.counters.tracks_started_count == 1
    (track,) = result.tracks
    assert np.linalg.norm(np.array(track.position_m[:2]) - walker(7.9)) < 0.3


def test_ids_are_unique_and_never_reused_not_even_after_reset() -> None:
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(9)
    seen: list[int] = []
    for stamp_s, t_s in stamps(8.0):
        if t_s == pytest.approx(4.0):
            tracker.reset()
        # Ghosts that live a few rotations at fresh places, and a steady walker.
        clusters = [walker_cluster(np.array([1.0 * t_s, 0.0]), rng)]
        clusters += [walker_cluster(rng.uniform(-20.0, 20.0, 2), rng) for _ in range(3)]
        tracker.update(stamp_s, clusters)
        for track in tracker.tracks(include_tentative=True):
            if track.track_id not in seen:
                seen.append(track.track_id)
    assert seen == sorted(seen)
    assert len(seen) == len(set(seen)) == tracker.counters.tracks_started_count
    assert tracker.counters.tracks_started_count > 50


# --- confidence ------------------------------------------------------------------------------


def test_confidence_decays_and_the_track_is_deleted_after_the_configured_time() -> None:
    settings = TrackingSettings()
    walker = straight_walker((0.0, 0.0), (0.5, 0.0))
    tracker, result, _ = walked_tracker(walker, 2.0, settings)
    (track,) = result.tracks
    assert track.confidence_ratio == 1.0
    # A full-confidence track coasts (1 − delete) × decay = 2.0 s before it goes.
    lifetime_s = (1.0 - settings.delete_confidence_ratio) * settings.confidence_decay_s
    last_s = result.stamp_s
    previous = track.confidence_ratio
    for k in range(1, 40):
        stamp_s = last_s + k * PERIOD_S
        result = tracker.update(stamp_s, [])
        coast_s = stamp_s - last_s
        if coast_s < lifetime_s - PERIOD_S / 2:
            (track,) = result.tracks
            expected = 1.0 - coast_s / settings.confidence_decay_s
            assert track.confidence_ratio == pytest.approx(expected)
            assert track.confidence_ratio < previous
            previous = track.confidence_ratio
        elif coast_s > lifetime_s + PERIOD_S / 2:
            assert result.tracks == ()
            assert tracker.tracks(include_tentative=True) == ()
    assert tracker.counters.tracks_deleted_count == 1


def test_a_gap_in_the_stamps_costs_its_time_not_one_rotation() -> None:
    walker = straight_walker((0.0, 0.0), (0.5, 0.0))
    tracker, result, _ = walked_tracker(walker, 2.0)
    result = tracker.update(result.stamp_s + 2.5, [])  # the LiDAR was silent for 2.5 s
    assert result.ok
    assert result.tracks == ()
    assert result.deleted_count == 1


def test_confirmation_needs_the_configured_number_of_hits() -> None:
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(1)
    confirmed_after = []
    for stamp_s, t_s in stamps(0.5):
        result = tracker.update(stamp_s, [walker_cluster(np.array([t_s, 0.0]), rng)])
        confirmed_after.append(len(result.tracks))
    # birth 0.3, +0.2 per hit: 0.3, 0.5, 0.7 ≥ 0.6 — published from the third rotation.
    assert confirmed_after == [0, 0, 1, 1, 1]
    assert result.tentative_count == 0


def test_an_empty_rotation_predicts_the_track_forward() -> None:
    walker = straight_walker((0.0, 0.0), (1.2, 0.0))
    tracker, result, _ = walked_tracker(walker, 3.0)
    (before,) = result.tracks
    (after,) = tracker.update(result.stamp_s + PERIOD_S, []).tracks
    assert after.position_m[0] == pytest.approx(before.position_m[0] + 0.12, abs=0.02)
    assert after.coast_s == pytest.approx(PERIOD_S)
    assert np.trace(after.position_covariance_m2) > np.trace(before.position_covariance_m2)


# --- gates -----------------------------------------------------------------------------------


@pytest.mark.parametrize("gate", ["mahalanobis", "euclidean"])
def test_a_jump_beyond_the_gate_starts_a_new_track(gate: str) -> None:
    settings = TrackingSettings(gate=gate)  # type: ignore[arg-type]
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    tracker, result, rng = walked_tracker(walker, 2.0, settings)
    (track,) = result.tracks
    jumped = walker(2.0) + np.array([0.0, 2.5])
    result = tracker.update(result.stamp_s + PERIOD_S, [walker_cluster(jumped, rng)])
    assert result.associated_count == 0
    assert result.started_count == 1
    assert [t.track_id for t in result.tracks] == [track.track_id]


def test_the_mahalanobis_gate_is_tighter_than_the_distance_for_a_steady_track() -> None:
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    tracker, result, rng = walked_tracker(walker, 3.0)
    off_m = walker(3.0) + np.array([0.0, 1.2])  # inside gate_distance_m = 2 m, far in σ
    result = tracker.update(result.stamp_s + PERIOD_S, [walker_cluster(off_m, rng)])
    assert result.associated_count == 0


def test_the_mahalanobis_gate_grows_while_a_track_coasts() -> None:
    # Without the distance floor, the χ² gate alone lets a coasting track catch a cluster
    # that a steady track would refuse; a livelier acceleration makes the growth quick.
    settings = TrackingSettings(acceleration_noise_mps2=1.0, gate_min_distance_m=0.0)
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    off_m = np.array([0.0, 0.8])
    steady, result, rng = walked_tracker(walker, 3.0, settings)
    refused = steady.update(result.stamp_s + PERIOD_S, [walker_cluster(walker(3.0) + off_m, rng)])
    assert refused.associated_count == 0
    coasting, result, rng = walked_tracker(walker, 3.0, settings)
    for k in range(1, 11):
        coasting.update(result.stamp_s + k * PERIOD_S, [])
    back = [walker_cluster(walker(4.0) + off_m, rng)]
    caught = coasting.update(result.stamp_s + 11 * PERIOD_S, back)
    assert caught.associated_count == 1


def test_process_noise_is_the_continuous_white_noise_acceleration_model() -> None:
    q = white_noise_acceleration_covariance(0.1, 2.0)
    assert q[0, 0] == pytest.approx(2.0 * 0.1**3 / 3)
    assert q[0, 3] == pytest.approx(2.0 * 0.1**2 / 2)
    assert q[3, 3] == pytest.approx(2.0 * 0.1)
    assert q[0, 1] == 0.0


# --- bad input -------------------------------------------------------------------------------


def test_non_finite_centroids_are_dropped_and_counted() -> None:
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(4)
    points = np.ones((30, 3))
    points[3, 1] = np.nan
    bad = [Cluster(points), Cluster(np.full((25, 3), np.inf))]
    result = tracker.update(T0_S, [*bad, walker_cluster(np.zeros(2), rng)])
    assert result.ok
    assert result.rejected_clusters_count == 2
    assert result.started_count == 1
    assert tracker.counters.rejected_clusters_count == 2
    # The dropped clusters map to no track; the good one to the track it started.
    assert result.cluster_track_ids[:2] == (-1, -1)
    assert result.cluster_track_ids[2] == tracker.tracks(include_tentative=True)[0].track_id


def test_each_cluster_names_the_track_it_updated_or_started() -> None:
    tracker = MultiObjectTracker(TrackingSettings())
    rng = np.random.default_rng(5)
    a, b = np.array([0.0, 0.0]), np.array([5.0, 0.0])
    first = tracker.update(T0_S, [walker_cluster(a, rng), walker_cluster(b, rng)])
    assert len(set(first.cluster_track_ids)) == 2 and -1 not in first.cluster_track_ids
    # Next rotation, listed the other way round, plus a newcomer: same IDs, one new.
    step = np.array([0.1, 0.0])
    newcomer = np.array([0.0, 8.0])
    second = tracker.update(
        T0_S + PERIOD_S,
        [
            walker_cluster(b + step, rng),
            walker_cluster(newcomer, rng),
            walker_cluster(a + step, rng),
        ],
    )
    ids = second.cluster_track_ids
    assert (ids[0], ids[2]) == (first.cluster_track_ids[1], first.cluster_track_ids[0])
    assert ids[1] not in first.cluster_track_ids and ids[1] > 0


@pytest.mark.parametrize(
    ("stamp_s", "status"),
    [
        (T0_S + 2.0 - PERIOD_S, UpdateStatus.STAMP_NOT_INCREASING),  # the same rotation again
        (T0_S, UpdateStatus.STAMP_NOT_INCREASING),  # the clock went back
        (math.nan, UpdateStatus.STAMP_NOT_FINITE),
        (math.inf, UpdateStatus.STAMP_NOT_FINITE),
    ],
)
def test_bad_stamps_are_ignored_and_counted(stamp_s: float, status: UpdateStatus) -> None:
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    tracker, good, rng = walked_tracker(walker, 2.0)
    before = [(t.track_id, t.position_m, t.confidence_ratio) for t in tracker.tracks()]
    result = tracker.update(stamp_s, [walker_cluster(walker(0.0), rng)])
    assert not result.ok
    assert result.status is status
    assert result.tracks == ()
    assert tracker.counters.rejected_stamps_count == 1
    assert [(t.track_id, t.position_m, t.confidence_ratio) for t in tracker.tracks()] == before
    assert tracker.last_stamp_s == good.stamp_s
    with pytest.raises(ValueError, match=status.value):
        result.to_message()
    # The next good rotation goes on from where the tracker was.
    after = tracker.update(good.stamp_s + PERIOD_S, [walker_cluster(walker(2.0), rng)])
    assert after.ok
    assert [t.track_id for t in after.tracks] == [track_id for track_id, _, _ in before]


def test_an_empty_first_rotation_is_fine() -> None:
    tracker = MultiObjectTracker(TrackingSettings())
    result = tracker.update(T0_S, [])
    assert result.ok
    assert result.tracks == ()
    assert result.to_message() == Tracks(T0_S, ())


def test_births_beyond_the_track_limit_are_refused_and_counted() -> None:
    tracker = MultiObjectTracker(TrackingSettings(max_tracks_count=3))
    rng = np.random.default_rng(6)
    clusters = [walker_cluster(np.array([5.0 * k, 0.0]), rng) for k in range(5)]
    result = tracker.update(T0_S, clusters)
    assert (result.started_count, result.refused_births_count) == (3, 2)
    assert tracker.counters.refused_births_count == 2


# --- classes and messages --------------------------------------------------------------------


def test_class_scores_follow_the_camera_detections() -> None:
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    tracker, result, _ = walked_tracker(walker, 1.0)
    (track,) = result.tracks
    assert track.object_class is ObjectClass.UNKNOWN
    assert track.class_scores_ratio[CLASS_ORDER.index(ObjectClass.UNKNOWN)] == 1.0
    assert tracker.update_class(track.track_id, ObjectClass.COW, 0.9)
    (track,) = tracker.tracks()
    scores = dict(zip(CLASS_ORDER, track.class_scores_ratio, strict=True))
    assert scores[ObjectClass.COW] == pytest.approx(0.45)
    assert scores[ObjectClass.UNKNOWN] == pytest.approx(0.55)
    assert sum(scores.values()) == pytest.approx(1.0)
    assert track.object_class is ObjectClass.UNKNOWN  # one uncertain look is not enough
    assert tracker.update_class(track.track_id, ObjectClass.COW, 0.9)
    (track,) = tracker.tracks()
    assert track.object_class is ObjectClass.COW
    assert track.to_message().object_class is ObjectClass.COW


def test_class_updates_for_gone_tracks_or_bad_scores_are_refused_and_counted() -> None:
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    tracker, result, _ = walked_tracker(walker, 1.0)
    (track,) = result.tracks
    assert not tracker.update_class(track.track_id + 100, ObjectClass.PERSON, 0.9)
    assert not tracker.update_class(track.track_id, ObjectClass.PERSON, math.nan)
    assert not tracker.update_class(track.track_id, ObjectClass.PERSON, 1.5)
    assert tracker.counters.rejected_class_updates_count == 3
    assert tracker.tracks()[0].object_class is ObjectClass.UNKNOWN


def test_unknown_wins_a_tie() -> None:
    assert best_class(np.array([0.5, 0.0, 0.0, 0.0, 0.5])) is ObjectClass.UNKNOWN
    assert best_class(np.array([0.3, 0.4, 0.0, 0.0, 0.3])) is ObjectClass.COW


def test_the_message_carries_the_confirmed_tracks() -> None:
    walker = straight_walker((0.0, 0.0), (1.0, 0.0))
    _, result, _ = walked_tracker(walker, 2.0)
    (state,) = result.tracks
    message = result.to_message()
    assert message.stamp_s == result.stamp_s
    assert message.frame == "local"
    (track,) = message.tracks
    assert track.track_id == state.track_id
    assert track.position_m == state.position_m
    assert track.velocity_mps == state.velocity_mps
    assert track.confidence_ratio == state.confidence_ratio
    assert state.covariance.shape == (6, 6)
    assert not state.covariance.flags.writeable
    assert state.age_s == pytest.approx(2.0 - PERIOD_S)
    assert np.allclose(state.size_m, 2 * WALKER_HALF_EXTENT_M, atol=0.1)


# --- config ----------------------------------------------------------------------------------


def test_a_birth_confidence_that_confirms_at_once_is_rejected(
    write_toml: Callable[[str, str], Path],
) -> None:
    path = write_toml("a.toml", "[perception.tracking]\nbirth_confidence_ratio = 0.6\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    (problem,) = caught.value.problems
    assert problem.path == "perception.tracking.birth_confidence_ratio"
    assert problem.allowed == "birth_confidence_ratio < confirm_confidence_ratio = 0.6"


def test_a_delete_threshold_above_birth_is_rejected(write_toml: Callable[[str, str], Path]) -> None:
    path = write_toml("a.toml", "[perception.tracking]\ndelete_confidence_ratio = 0.3\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    (problem,) = caught.value.problems
    assert problem.path == "perception.tracking.delete_confidence_ratio"


def test_an_unknown_gate_is_rejected(write_toml: Callable[[str, str], Path]) -> None:
    path = write_toml("a.toml", '[perception.tracking]\ngate = "nearest"\n')
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    (problem,) = caught.value.problems
    assert problem.path == "perception.tracking.gate"


def test_a_gate_floor_above_its_ceiling_is_rejected(write_toml: Callable[[str, str], Path]) -> None:
    path = write_toml("a.toml", "[perception.tracking]\ngate_min_distance_m = 3.0\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    (problem,) = caught.value.problems
    assert problem.path == "perception.tracking.gate_min_distance_m"
    assert problem.allowed == "gate_min_distance_m ≤ gate_distance_m = 2"
