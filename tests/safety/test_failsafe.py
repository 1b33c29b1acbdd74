"""The per-packet fail-safe: what trips it, what does not, and when it releases."""

from __future__ import annotations

import math

import numpy as np

from perception.ground import GroundLabel, GroundModel, StampedGroundModel, segment_ground
from safety.failsafe import REASON, FailSafe
from safety.stop_latch import StopLatch
from safety.zones import failsafe_area
from swagbot_hw.config.perception import GroundSettings
from swagbot_hw.config.safety import FailsafeSettings
from swagbot_hw.messages import POINT_DTYPE, PointBatch

SETTINGS = FailsafeSettings(min_points=3, clear_hold_s=1.0, clear_packets_count=76)
SENSOR_XY = (0.9, 0.0)  # LiDAR at the front of the body


def batch(*points: tuple[float, float, float], stamp_s: float = 0.0) -> PointBatch:
    array = np.zeros(len(points), dtype=POINT_DTYPE)
    for i, (x, y, z) in enumerate(points):
        array[i]["x_m"], array[i]["y_m"], array[i]["z_m"] = x, y, z
    return PointBatch(stamp_s, array)


def make() -> tuple[FailSafe, StopLatch]:
    latch = StopLatch(clock=lambda: 0.0)
    return FailSafe(SETTINGS, failsafe_area(), latch, SENSOR_XY), latch


def obstacle(x: float = 2.5, y: float = 0.0, n: int = 3) -> PointBatch:
    return batch(*[(x, y + 0.01 * i, 0.6) for i in range(n)])


def test_an_obstacle_ahead_trips_the_latch_with_the_named_reason() -> None:
    failsafe, latch = make()
    result = failsafe.on_packet(obstacle(), (0.5, 0.0), 0.0)
    assert (result.intruding_points, result.stopped, result.changed) == (3, True, True)
    assert [(r.source, r.reason) for r in latch.reasons()] == [("failsafe", REASON)]
    assert REASON == "obstacle in fail-safe area"


def test_fewer_than_min_points_is_noise() -> None:
    failsafe, latch = make()
    assert not failsafe.on_packet(obstacle(n=2), (0.5, 0.0), 0.0).stopped
    assert not latch.active


def test_ground_high_points_own_body_and_obstructed_arc_are_ignored() -> None:
    failsafe, latch = make()
    ground = [(2.5, 0.0, 0.1)] * 5
    overhead = [(2.5, 0.0, 3.0)] * 5
    body = [(1.0, 0.2, 0.6)] * 5  # inside the 1.5 m body radius: the robot itself
    beyond_arc = [(0.9 - 1.0, 1.9, 0.6)] * 5  # bearing ≈ 152° from the sensor's forward
    result = failsafe.on_packet(batch(*ground, *overhead, *body, *beyond_arc), (0.0, 0.0), 0.0)
    assert result.intruding_points == 0
    assert not latch.active


def test_an_obstacle_beside_counts_only_when_travelling_towards_it() -> None:
    failsafe, _ = make()
    beside = obstacle(x=0.0, y=4.2)  # 4.2 m to the left: outside at standstill
    assert not failsafe.on_packet(beside, (0.0, 0.0), 0.0).stopped
    assert failsafe.on_packet(beside, (0.0, 1.0), 0.01).stopped  # moving left at 1 m/s: 4.5 m


def test_releases_only_after_hold_time_and_a_rotation_of_clear_packets() -> None:
    failsafe, latch = make()
    failsafe.on_packet(obstacle(), (0.5, 0.0), 0.0)
    clear = batch((10.0, 0.0, 0.5))
    t = 0.0
    for _ in range(200):  # 200 clear packets within 0.27 s: hold time not reached
        t += 1 / 754
        assert failsafe.on_packet(clear, (0.0, 0.0), t).stopped
    result = failsafe.on_packet(clear, (0.0, 0.0), 1.0)
    assert (result.stopped, result.changed) == (False, True)
    assert not latch.active
    assert [e.action for e in latch.events()] == ["trip", "clear"]


def test_hold_time_alone_is_not_enough() -> None:
    failsafe, _ = make()
    failsafe.on_packet(obstacle(), (0.5, 0.0), 0.0)
    for i in range(75):  # 75 packets spread over 2 s: under one rotation's worth
        assert failsafe.on_packet(batch(), (0.0, 0.0), 1.0 + i * 0.01).stopped
    assert not failsafe.on_packet(batch(), (0.0, 0.0), 2.0).stopped


def test_a_new_intrusion_restarts_the_hold() -> None:
    failsafe, _ = make()
    failsafe.on_packet(obstacle(), (0.5, 0.0), 0.0)
    for i in range(100):
        failsafe.on_packet(batch(), (0.0, 0.0), 0.5 + i * 0.001)
    failsafe.on_packet(obstacle(), (0.0, 0.0), 0.9)  # still there: no new trip, hold restarts
    assert failsafe.trips == 1
    for i in range(100):
        assert failsafe.on_packet(batch(), (0.0, 0.0), 1.0 + i * 0.001).stopped
    assert not failsafe.on_packet(batch(), (0.0, 0.0), 1.95).stopped


# --- Ground removal with the perception ground model (issue 6) -------------------------------

SLOPE_TAN = math.tan(math.radians(6.0))
MOVING = (0.5, 0.0)  # forward at 0.5 m/s: semicircle 3.5 m, sector 4.0 m from the centre
MODEL_SETTINGS = FailsafeSettings(
    min_points=3,
    clear_hold_s=1.0,
    clear_packets_count=76,
    ground_model_max_age_s=0.3,
    ground_model_max_rise_m=0.6,
)


def slope_z(x_m: np.ndarray | float) -> np.ndarray:
    """A 6° up-slope starting under the robot: flat behind (x < 0), rising ahead."""
    return SLOPE_TAN * np.maximum(x_m, 0.0)


def grid_xy(x_m: tuple[float, float], y_m: tuple[float, float], step_m: float) -> np.ndarray:
    """(N, 2) x, y on a square grid over [x0, x1) × [y0, y1)."""
    x, y = np.meshgrid(np.arange(*x_m, step_m), np.arange(*y_m, step_m), indexing="ij")
    return np.column_stack((x.ravel(), y.ravel()))


def rotation_m(*extra: np.ndarray, max_x_m: float = 10.0) -> np.ndarray:
    """One rotation's points (N, 3): the slope on a 0.2 m grid out to `max_x_m`, plus `extra`."""
    xy = grid_xy((-10.0, max_x_m), (-10.0, 10.0), 0.2)
    return np.vstack((np.column_stack((xy, slope_z(xy[:, 0]))), *extra))


def stamped(points_m: np.ndarray, stamp_s: float = 0.0) -> StampedGroundModel:
    return StampedGroundModel(stamp_s, segment_ground(points_m, GroundSettings()).model)


def array_batch(points_m: np.ndarray) -> PointBatch:
    return batch(*map(tuple, points_m))


def slope_packet() -> np.ndarray:
    """The ground ahead on the slope, 1.6–3.9 m ahead, ±1 m: 480 points."""
    xy = grid_xy((1.6, 3.95), (-1.0, 0.95), 0.1)
    return np.column_stack((xy, slope_z(xy[:, 0])))


def person(x_m: float = 2.5, ground_m: float | None = None) -> np.ndarray:
    """A standing person: a column of 15 points 0.3–1.7 m above the ground at (x_m, 0)."""
    base = float(slope_z(x_m)) if ground_m is None else ground_m
    return np.column_stack((np.full(15, x_m), np.zeros(15), base + np.linspace(0.3, 1.7, 15)))


def make_model_failsafe(
    settings: FailsafeSettings = MODEL_SETTINGS,
) -> tuple[FailSafe, StopLatch]:
    latch = StopLatch(clock=lambda: 0.0)
    return FailSafe(settings, failsafe_area(), latch, SENSOR_XY), latch


SLOPE_MODEL = stamped(rotation_m())


def test_the_plane_rule_sees_the_up_slope_as_an_obstacle() -> None:
    failsafe, latch = make_model_failsafe()
    result = failsafe.on_packet(array_batch(slope_packet()), MOVING, 0.0)
    assert result.stopped and result.intruding_points > 100
    assert latch.active


def test_a_fresh_ground_model_lets_the_robot_climb() -> None:
    failsafe, latch = make_model_failsafe()
    packet = array_batch(slope_packet())
    for i in range(10):  # packets up to the max age after the rotation
        result = failsafe.on_packet(packet, MOVING, 0.03 * i, SLOPE_MODEL)
        assert (result.intruding_points, result.stopped) == (0, False)
    assert not latch.active
    assert not failsafe.candidate_mask(packet, SLOPE_MODEL.model).any()


def test_a_person_on_the_slope_trips_with_the_model_every_point_of_them() -> None:
    # The model's rotation saw the person as well (0.1 s earlier): it must not become ground.
    model = stamped(rotation_m(person()))
    failsafe, latch = make_model_failsafe()
    result = failsafe.on_packet(
        array_batch(np.vstack((slope_packet(), person()))), MOVING, 0.1, model
    )
    assert (result.intruding_points, result.stopped) == (15, True)
    assert [(r.source, r.reason) for r in latch.reasons()] == [("failsafe", REASON)]


def test_a_low_obstacle_under_the_max_rise_is_kept_by_the_model() -> None:
    # A lying lamb: 0.3 m above the slope at 2 m ahead, 0.51 m above z = 0, so only the
    # model's label (non-ground) keeps it, not the max-rise bound.
    low = np.column_stack(
        (np.full(5, 2.0), np.linspace(-0.1, 0.1, 5), np.full(5, float(slope_z(2.0)) + 0.3))
    )
    assert (low[:, 2] <= MODEL_SETTINGS.ground_model_max_rise_m).all()
    failsafe, _ = make_model_failsafe()
    result = failsafe.on_packet(
        array_batch(np.vstack((slope_packet(), low))), MOVING, 0.1, SLOPE_MODEL
    )
    assert (result.intruding_points, result.stopped) == (5, True)


def test_a_wrong_model_cannot_hide_anything_above_the_max_rise() -> None:
    # A model that believes the ground is 1.5 m up calls the whole person ground.
    flat_high = grid_xy((-10.0, 10.0), (-10.0, 10.0), 0.2)
    wrong = stamped(np.column_stack((flat_high, np.full(len(flat_high), 1.5))))
    standing = person(2.5, ground_m=0.0)
    assert (wrong.model.labels(standing) == GroundLabel.GROUND).all()
    failsafe, _ = make_model_failsafe()
    result = failsafe.on_packet(array_batch(standing), MOVING, 0.0, wrong)
    above = int(np.count_nonzero(standing[:, 2] > MODEL_SETTINGS.ground_model_max_rise_m))
    assert above == 11
    assert (result.intruding_points, result.stopped) == (above, True)


def test_the_model_never_adds_points_the_plane_calls_ground() -> None:
    # Ground falling away ahead (a crest): the plane drops everything at or below 0.2 m; a
    # model whose minima lie far lower (a puddle's mirrored returns) calls them non-ground,
    # and must not make the fail-safe trip on them.
    flat = grid_xy((1.6, 3.95), (-1.0, 0.95), 0.1)
    packet = np.column_stack((flat, np.full(len(flat), 0.1)))
    mirror = stamped(np.column_stack((flat, np.full(len(flat), -0.8))))
    assert (mirror.model.labels(packet) == GroundLabel.NON_GROUND).all()
    failsafe, _ = make_model_failsafe()
    result = failsafe.on_packet(array_batch(packet), MOVING, 0.0, mirror)
    assert (result.intruding_points, result.stopped) == (0, False)


def test_a_stale_model_behaves_exactly_like_no_model() -> None:
    packets = [slope_packet(), np.vstack((slope_packet(), person())), rotation_m()[::40]]
    for packet_m in packets:
        plane, plane_latch = make_model_failsafe()
        stale, stale_latch = make_model_failsafe()
        old = stamped(rotation_m(person()), stamp_s=1.0)
        for now_s in (1.31, 1.5, 5.0, 0.69):  # older than 0.3 s, or 0.31 s in the future
            expected = plane.on_packet(array_batch(packet_m), MOVING, now_s)
            assert stale.on_packet(array_batch(packet_m), MOVING, now_s, old) == expected
        assert expected.stopped
        assert plane_latch.events() == stale_latch.events()
        assert stale.ground_model_packets == 0 and stale.stale_ground_models == 4


def test_max_age_zero_turns_the_model_off() -> None:
    failsafe, _ = make_model_failsafe(
        MODEL_SETTINGS.model_copy(update={"ground_model_max_age_s": 0.0})
    )
    result = failsafe.on_packet(array_batch(slope_packet()), MOVING, 0.0, SLOPE_MODEL)  # age 0
    assert result.stopped
    assert (failsafe.ground_model_packets, failsafe.stale_ground_models) == (0, 1)


def test_the_max_age_is_inclusive() -> None:
    failsafe, _ = make_model_failsafe()
    assert not failsafe.on_packet(array_batch(slope_packet()), MOVING, 0.3, SLOPE_MODEL).stopped
    assert failsafe.on_packet(array_batch(slope_packet()), MOVING, 0.3001, SLOPE_MODEL).stopped


def test_where_the_model_saw_nothing_the_plane_decides() -> None:
    # The rotation reached only 2.9 m ahead: its grid ends at 4 m; beyond that, unknown.
    partial = stamped(rotation_m(max_x_m=3.0))
    known = np.column_stack((np.full(6, 2.8), np.linspace(-0.5, 0.5, 6), np.full(6, slope_z(2.8))))
    unknown = np.column_stack(
        (np.full(4, 4.2), np.linspace(-0.3, 0.3, 4), np.full(4, slope_z(4.2)))
    )
    assert (partial.model.labels(known) == GroundLabel.GROUND).all()
    assert (partial.model.labels(unknown) == GroundLabel.UNKNOWN).all()
    failsafe, _ = make_model_failsafe()
    result = failsafe.on_packet(array_batch(np.vstack((known, unknown))), (1.0, 0.0), 0.0, partial)
    assert (result.intruding_points, result.stopped) == (4, True)  # the unknown ones, by the plane
    # A model that has seen nothing at all is the plane rule.
    empty = StampedGroundModel(0.0, GroundModel.empty(GroundSettings()))
    blind, _ = make_model_failsafe()
    plane, _ = make_model_failsafe()
    packet = array_batch(slope_packet())
    expected = plane.on_packet(packet, MOVING, 0.0)
    assert expected.stopped
    assert blind.on_packet(packet, MOVING, 0.0, empty) == expected
    assert blind.ground_model_packets == 1


def test_the_ground_counters_count() -> None:
    failsafe, _ = make_model_failsafe()
    packet = array_batch(slope_packet())
    failsafe.on_packet(packet, MOVING, 0.0)  # no model
    failsafe.on_packet(packet, MOVING, 0.1, SLOPE_MODEL)  # fresh
    failsafe.on_packet(packet, MOVING, 0.2, SLOPE_MODEL)  # fresh
    failsafe.on_packet(packet, MOVING, 0.5, SLOPE_MODEL)  # stale
    assert failsafe.packets == 4
    assert failsafe.ground_model_packets == 2
    assert failsafe.plane_packets == 2
    assert failsafe.stale_ground_models == 1
    assert failsafe.trips == 1  # the plane packet tripped; the stop is held since


def test_the_model_max_rise_must_be_above_the_ground_clearance() -> None:
    bad = FailsafeSettings(ground_clearance_m=0.3, ground_model_max_rise_m=0.3)
    [problem] = bad.cross_check("safety.failsafe")
    assert problem.path == "safety.failsafe.ground_model_max_rise_m"
    assert problem.allowed == "ground_model_max_rise_m > ground_clearance_m = 0.3"
    # With the model off the bound is moot.
    off = FailsafeSettings(
        ground_clearance_m=0.3, ground_model_max_rise_m=0.3, ground_model_max_age_s=0.0
    )
    assert off.cross_check("safety.failsafe") == []
    assert FailsafeSettings().cross_check("safety.failsafe") == []
