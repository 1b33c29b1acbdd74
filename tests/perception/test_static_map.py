"""Static map (§3.1.4): occupancy updates, clamping, dynamic agents, projection, dilation.

The realistic cases scan a simulated world with the project's ray caster (`WorldCaster`) in
the VLP-16's firing pattern; its hit kinds stand in for the ground stage (ground / non-ground)
and the tracker (agent points to exclude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pydantic
import pytest

from drivers.vlp16_codec import LASER_ELEVATION_DEG
from perception.static_map import (
    OccupancyGrid,
    StaticMap,
    disc_footprint,
    log_odds,
    probability_of,
    traverse_rays,
    updates_to_cross,
)
from swagbot_hw.config import load_config
from swagbot_hw.config.perception import StaticMapSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.sim.raycast import HitKind, WorldCaster
from swagbot_hw.sim.terrain import BoxObstacle, Heightmap, TerrainMap

FloatArray = npt.NDArray[np.float64]

#: Sensor height above flat ground (m), the lidar extrinsic default.
SENSOR_Z_M = 1.0
RES_M = 0.5
#: One person as the ray caster's agent row: x, y, radius, height (m).
PERSON_RADIUS_M, PERSON_HEIGHT_M = 0.3, 1.75


# --- a VLP-16 scan of a simulated world ----------------------------------------------------------


def vlp16_directions(azimuths: int = 1800) -> FloatArray:
    """Unit directions of one rotation: 16 lasers × `azimuths` firings (0.2° at 10 Hz)."""
    elevation = np.radians(np.repeat(np.array(LASER_ELEVATION_DEG), azimuths))
    azimuth = np.radians(
        np.tile(np.arange(azimuths) * (360.0 / azimuths), len(LASER_ELEVATION_DEG))
    )
    return np.stack(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ],
        axis=1,
    )


DIRECTIONS = vlp16_directions()


@dataclass(frozen=True)
class Scan:
    """One rotation split as the ground stage and the tracker would (local frame)."""

    origin_m: FloatArray
    non_ground_m: FloatArray
    is_agent: npt.NDArray[np.bool_]
    ground_m: FloatArray
    #: Rays with no return, as points at `reach_m` along them (free space up to there).
    no_return_m: FloatArray


def scan(world: TerrainMap, xy_m: tuple[float, float], agents: FloatArray | None = None) -> Scan:
    origin = np.array([xy_m[0], xy_m[1], SENSOR_Z_M])
    origins = np.tile(origin, (DIRECTIONS.shape[0], 1))
    result = WorldCaster(world).cast(origins, DIRECTIONS, agents)
    points = (
        origins + DIRECTIONS * np.where(np.isfinite(result.range_m), result.range_m, 0)[:, None]
    )
    non_ground = (result.kind == HitKind.OBSTACLE) | (result.kind == HitKind.AGENT)
    return Scan(
        origin_m=origin,
        non_ground_m=points[non_ground],
        is_agent=result.kind[non_ground] == HitKind.AGENT,
        ground_m=points[result.kind == HitKind.GROUND],
        no_return_m=origins[result.kind == HitKind.NONE]
        + DIRECTIONS[result.kind == HitKind.NONE] * 30.0,
    )


def flat_world(*boxes: BoxObstacle) -> TerrainMap:
    return TerrainMap(Heightmap.plane((120.0, 120.0), 1.0), boxes=boxes)


def person(x_m: float, y_m: float) -> FloatArray:
    return np.array([[x_m, y_m, PERSON_RADIUS_M, PERSON_HEIGHT_M]])


def column_occupied(grid: OccupancyGrid, x_m: float, y_m: float) -> bool:
    return bool(grid.is_occupied(x_m, y_m, dilated=False))


def cells_near(
    grid: OccupancyGrid, x_m: float, y_m: float, within_m: float
) -> set[tuple[int, int]]:
    """Occupied cells whose centres lie within `within_m` of (x, y)."""
    i, j = np.nonzero(grid.occupied)
    x, y = grid.cell_centre_m(i, j)
    near = np.hypot(x - x_m, y - y_m) <= within_m
    return set(zip(i[near].tolist(), j[near].tolist(), strict=True))


# --- settings ------------------------------------------------------------------------------------


def test_defaults_are_octomaps_and_the_papers() -> None:
    s = StaticMapSettings()
    assert (s.grid_width_cells, s.resolution_m) == (60, 0.5)  # §3.1.4
    # Hornung et al. 2013 §5 / the OctoMap library's defaults.
    assert (s.hit_probability_ratio, s.miss_probability_ratio) == (0.7, 0.4)
    assert (s.clamp_min_probability_ratio, s.clamp_max_probability_ratio) == (0.12, 0.97)
    assert s.occupied_probability_ratio == 0.5
    assert s.cross_check("perception.static_map") == []


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("hit_probability_ratio", 0.5),
        ("hit_probability_ratio", 1.0),
        ("miss_probability_ratio", 0.5),
        ("miss_probability_ratio", 0.0),
        ("clamp_min_probability_ratio", 0.5),
        ("clamp_max_probability_ratio", 0.5),
        ("occupied_probability_ratio", 0.4),
        ("max_range_m", 0.0),
        ("max_range_m", 150.0),
        ("map_width_m", 0.0),
        ("map_below_sensor_m", 0.0),
        ("map_above_sensor_m", 25.0),
    ],
)
def test_each_invalid_value_is_rejected(key: str, value: float) -> None:
    with pytest.raises(pydantic.ValidationError, match=key):
        StaticMapSettings(**{key: value})


def test_cross_checks_explain_themselves(write_toml) -> None:  # type: ignore[no-untyped-def]
    path: Path = write_toml(
        "a.toml",
        "[perception.static_map]\noccupied_probability_ratio = 0.98\nmap_width_m = 20.0\n",
    )
    with pytest.raises(ConfigError) as caught:
        load_config(path, ())
    found = {p.path: p for p in caught.value.problems}
    assert "outside the clamps" in found["perception.static_map.occupied_probability_ratio"].reason
    assert "narrower than the projected grid" in found["perception.static_map.map_width_m"].reason


def test_a_map_too_large_for_memory_is_refused() -> None:
    s = StaticMapSettings(resolution_m=0.05, map_width_m=1000.0)
    (problem,) = s.cross_check("p")
    assert problem.path == "p.map_width_m" and "64 MiB" in problem.reason


# --- occupancy arithmetic ------------------------------------------------------------------------


def test_log_odds_and_probability_are_inverse() -> None:
    assert log_odds(0.5) == 0.0
    assert log_odds(0.7) == pytest.approx(0.8473, abs=1e-4)
    assert float(probability_of(log_odds(0.97))) == pytest.approx(0.97)
    with pytest.raises(ValueError):
        log_odds(1.0)


def test_the_clamps_bound_the_updates_to_change_state() -> None:
    s = StaticMapSettings()
    # From the upper clamp, misses to free; from the lower clamp, hits to occupied.
    assert updates_to_cross(log_odds(0.97), log_odds(0.4), 0.0) == 9
    assert updates_to_cross(log_odds(0.12), log_odds(0.7), 0.0) == 3
    assert updates_to_cross(0.0, log_odds(s.hit_probability_ratio), 0.0) == 1
    with pytest.raises(ValueError):
        updates_to_cross(1.0, 0.5, 0.0)


# --- voxel traversal -----------------------------------------------------------------------------


def crossed_exactly(
    origin: FloatArray, end: FloatArray, shape: tuple[int, int, int]
) -> tuple[set[int], set[int]]:
    """Voxels a segment crosses for more than 0.002 voxel, and all it touches, by sorting
    every face crossing (slow, obviously right)."""
    delta = end - origin
    ts = [0.0, 1.0]
    for axis in range(3):
        low, high = sorted((origin[axis], end[axis]))
        ts += [
            (k - origin[axis]) / delta[axis] for k in range(math.floor(low) + 1, math.ceil(high))
        ]
    t = np.unique(ts)
    middle = (t[:-1] + t[1:]) / 2
    cells = np.floor(origin + middle[:, None] * delta).astype(np.int64)
    flat = (cells[:, 0] * shape[1] + cells[:, 1]) * shape[2] + cells[:, 2]
    long = np.diff(t) * np.linalg.norm(delta) > 2e-3
    return set(flat[long].tolist()), set(flat.tolist())


def test_traversal_matches_sorting_every_crossing() -> None:
    rng = np.random.default_rng(4)
    shape = (60, 60, 8)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    for trial in range(400):
        # Half the origins on a 0.1 lattice: rays through voxel edges and corners.
        offset = rng.random(3) if trial % 2 else np.round(rng.random(3), 1)
        origin = np.array([30.0, 30.0, 5.0]) + offset
        end = np.floor(rng.uniform([1, 1, 0], [59, 59, 8])) + 0.5
        drop = bool(trial % 3)
        got = set(traverse_rays(origin, end[None], shape, np.array([drop])).tolist())
        long, touched = crossed_exactly(origin, end, shape)
        end_flat = int(np.floor(end).astype(np.int64) @ strides)
        origin_flat = int(np.floor(origin).astype(np.int64) @ strides)
        if drop:
            long.discard(end_flat)
            touched.discard(end_flat)
        assert long <= got, f"missed {long - got} from {origin} to {end}"
        assert got <= touched | {origin_flat}, f"extra {got - touched} from {origin} to {end}"


# --- insertion -----------------------------------------------------------------------------------


def test_a_box_becomes_occupied_and_the_space_before_it_free() -> None:
    box = BoxObstacle(8.0, 1.0, 1.0, 2.0, 1.2)
    rotation = scan(flat_world(box), (0.0, 0.0))
    static_map = StaticMap()
    for i in range(4):
        result = static_map.insert(rotation.non_ground_m, rotation.origin_m, 0.1 * i)
    assert result.hit_points_count == rotation.non_ground_m.shape[0] > 100
    grid = static_map.project((0.0, 0.0), 1.5)
    # The face seen (x = 7.5) and the box's cells; nothing else on the way.
    assert column_occupied(grid, 7.6, 1.0) and column_occupied(grid, 7.6, 0.2)
    for x in (1.0, 3.0, 5.0, 6.9):
        y = x * 1.0 / 7.5  # on the way to the middle of the face
        assert not column_occupied(grid, x, y)
        assert grid.observed[grid.cell_of(x, y)], x
    # The rays towards the box's face crossed free voxels at the sensor's height.
    free = static_map.log_odds_at([[4.0, 0.5, SENSOR_Z_M + 0.1], [6.0, 1.0, SENSOR_Z_M - 0.1]])
    assert np.all(free <= 4 * log_odds(0.4) + 1e-6)
    assert grid.occupied.sum() <= 8  # the 2 m face and one column of depth
    assert grid.stamp_s == pytest.approx(0.3)


def test_a_person_who_walked_away_leaves_free_cells_with_a_wall_behind() -> None:
    # Untracked (not excluded): the person marks cells; a 4 m wall behind gives the rays
    # that pass through what the person filled above the lowest voxels.
    world = flat_world(BoxObstacle(14.0, 0.0, 0.4, 20.0, 4.0))
    static_map = StaticMap()
    standing = scan(world, (0.0, 0.0), person(6.0, 0.0))
    for i in range(12):
        static_map.insert(standing.non_ground_m, standing.origin_m, 0.1 * i)
    marked = cells_near(static_map.project((0.0, 0.0), 1.5), 6.0, 0.0, 1.0)
    assert len(marked) >= 2  # the face the sensor sees
    # Walks out of the way along y: the rays to the wall clear the voxels they cross within
    # the bounded number of rotations.
    bound = updates_to_cross(log_odds(0.97), log_odds(0.4), 0.0)
    for i in range(bound):
        walking = scan(world, (0.0, 0.0), person(6.0, 3.0 + 0.3 * i))
        static_map.insert(walking.non_ground_m, walking.origin_m, 1.2 + 0.1 * i)
    centres = [static_map_column(cell, z_m) for cell in marked for z_m in (0.75, 1.25, 1.75)]
    assert not static_map.is_occupied_at(centres).any()
    # Every beam through the lowest voxels ends on the ground: only ground rays clear them.
    assert column_occupied(static_map.project((0.0, 0.0), 1.5), 5.75, 0.25)
    for i in range(bound):
        walking = scan(world, (0.0, 0.0), person(6.0, 6.0))
        static_map.insert(
            walking.non_ground_m, walking.origin_m, 2.1 + 0.1 * i, free_points_m=walking.ground_m
        )
    grid = static_map.project((0.0, 0.0), 1.5)
    assert not any(grid.occupied[cell] for cell in marked)
    assert column_occupied(grid, 13.9, 0.0)  # the wall stays


def static_map_column(cell: tuple[int, int], z_m: float) -> tuple[float, float, float]:
    """The local point at height `z_m` above the centre of grid cell `cell` of the grid
    projected around (0, 0) (origin (−15, −15))."""
    return (-15.0 + (cell[0] + 0.5) * RES_M, -15.0 + (cell[1] + 0.5) * RES_M, z_m)


def test_in_an_open_field_ground_and_no_return_rays_clear_what_a_person_left() -> None:
    world = flat_world()
    static_map = StaticMap()
    standing = scan(world, (0.0, 0.0), person(6.0, 0.0))
    for i in range(12):
        static_map.insert(standing.non_ground_m, standing.origin_m, 0.1 * i)
    marked = cells_near(static_map.project((0.0, 0.0), 1.5), 6.0, 0.0, 1.0)
    assert len(marked) >= 2
    gone = scan(world, (0.0, 0.0))
    for i in range(updates_to_cross(log_odds(0.97), log_odds(0.4), 0.0)):
        # Non-ground points alone would never clear it: nothing is behind.
        static_map.insert(
            gone.non_ground_m,
            gone.origin_m,
            1.2 + 0.1 * i,
            free_points_m=np.concatenate([gone.ground_m, gone.no_return_m]),
        )
    grid = static_map.project((0.0, 0.0), 1.5)
    assert not any(grid.occupied[cell] for cell in marked)


def test_excluded_points_mark_nothing_but_clear_their_rays() -> None:
    world = flat_world(BoxObstacle(10.0, -4.0, 1.0, 1.0, 1.0))
    rotation = scan(world, (0.0, 0.0), person(5.0, 2.0))
    assert rotation.is_agent.sum() > 50
    static_map = StaticMap()
    for i in range(5):
        result = static_map.insert(
            rotation.non_ground_m, rotation.origin_m, 0.1 * i, exclude=rotation.is_agent
        )
    assert result.excluded_points_count == rotation.is_agent.sum()
    assert result.hit_points_count == (~rotation.is_agent).sum()
    grid = static_map.project((0.0, 0.0), 0.0)
    assert not cells_near(grid, 5.0, 2.0, 1.0)
    assert column_occupied(grid, 9.6, -4.0)
    assert not static_map.is_occupied_at(rotation.non_ground_m[rotation.is_agent]).any()
    # The rays to the person cleared the space between.
    assert static_map.log_odds_at([[2.5, 1.0, SENSOR_Z_M]])[0] < 0


def test_clamping_keeps_a_voxel_revivable_in_a_bounded_number_of_rotations() -> None:
    static_map = StaticMap()
    origin = np.array([0.2, 0.2, 1.0])
    target = np.array([[5.2, 0.2, 1.2]])  # voxel (10, 0, 2)
    behind = np.array([[9.2, 0.2, 1.6]])  # its ray crosses the target's voxel
    for i in range(100):
        static_map.insert(target, origin, float(i))
    assert static_map.log_odds_at(target)[0] == pytest.approx(log_odds(0.97), abs=1e-6)
    misses = updates_to_cross(log_odds(0.97), log_odds(0.4), 0.0)
    for i in range(misses):
        assert static_map.is_occupied_at(target)[0], i
        static_map.insert(behind, origin, 100.0 + i)
    assert not static_map.is_occupied_at(target)[0]
    for i in range(100):
        static_map.insert(behind, origin, 200.0 + i)
    assert static_map.log_odds_at(target)[0] == pytest.approx(log_odds(0.12), abs=1e-6)
    hits = updates_to_cross(log_odds(0.12), log_odds(0.7), 0.0)
    for i in range(hits):
        assert not static_map.is_occupied_at(target)[0], i
        static_map.insert(target, origin, 300.0 + i)
    assert static_map.is_occupied_at(target)[0]


def test_a_voxel_hit_and_crossed_in_one_rotation_counts_as_hit() -> None:
    static_map = StaticMap()
    origin = np.array([0.2, 0.2, 1.0])
    result = static_map.insert([[5.2, 0.2, 1.2], [9.2, 0.2, 1.6]], origin, 0.0)
    assert result.occupied_updates_count == 2
    assert static_map.log_odds_at([[5.2, 0.2, 1.2]])[0] == pytest.approx(log_odds(0.7), abs=1e-6)


def test_non_finite_points_are_dropped_and_counted_and_empty_rotations_are_fine() -> None:
    static_map = StaticMap()
    points = np.array(
        [[5.2, 0.2, 1.2], [np.nan, 1.0, 1.0], [np.inf, 0.0, 0.0], [3.0, -np.inf, 1.0]]
    )
    result = static_map.insert(points, [0.0, 0.0, 1.0], 0.0, free_points_m=[[np.nan, 0, 0]])
    assert result.dropped_points_count == 4 and result.hit_points_count == 1
    assert static_map.dropped_points_total_count == 4
    empty = static_map.insert(np.empty((0, 3)), [0.0, 0.0, 1.0], 0.1, exclude=[])
    assert (empty.hit_points_count, empty.free_updates_count, empty.occupied_updates_count) == (
        0,
        0,
        0,
    )
    assert static_map.is_occupied_at([[5.2, 0.2, 1.2]])[0]
    assert static_map.stamp_s == 0.1


def test_malformed_input_is_refused() -> None:
    static_map = StaticMap()
    with pytest.raises(ValueError, match="exclude"):
        static_map.insert([[1.0, 0.0, 0.0]], [0, 0, 1], 0.0, exclude=[True, False])
    with pytest.raises(ValueError, match="sensor_origin_m"):
        static_map.insert([[1.0, 0.0, 0.0]], [0, np.nan, 1], 0.0)
    with pytest.raises(ValueError, match="points_m"):
        static_map.insert([[1.0, 0.0]], [0, 0, 1], 0.0)
    with pytest.raises(ValueError, match="radius"):
        static_map.project((0.0, 0.0), -1.0)


def test_long_rays_are_cut_and_returns_outside_the_window_mark_nothing() -> None:
    static_map = StaticMap()
    origin = np.array([0.0, 0.0, 1.0])
    far = [[35.0, 0.0, 1.0]]  # beyond max_range_m 30
    high = [[5.0, 0.0, 1.0 + 1.6]]  # above map_above_sensor_m 1
    result = static_map.insert(np.array(far + high), origin, 0.0)
    assert (result.cut_rays_count, result.outside_points_count, result.hit_points_count) == (
        1,
        1,
        0,
    )
    assert static_map.log_odds_at([[20.0, 0.0, 1.0]])[0] < 0  # cleared up to the cut
    assert static_map.log_odds_at([[31.0, 0.0, 1.0]])[0] == 0  # not beyond


# --- memory and the rolling window ---------------------------------------------------------------


def test_the_window_scrolls_with_the_robot_and_forgets_what_falls_out() -> None:
    static_map = StaticMap()
    memory = static_map.memory_bytes
    obstacle = np.array([[6.2, 3.1, 0.6]])
    static_map.insert(obstacle, [0.0, 0.0, 1.0], 0.0)
    for i, x in enumerate((2.3, 7.9, 13.1, 20.4)):
        static_map.insert(np.empty((0, 3)), [x, -0.6 * i, 1.0 + 0.3 * i], 1.0 + i)
        assert static_map.is_occupied_at(obstacle)[0], x  # world-fixed while inside
    assert static_map.memory_bytes == memory
    static_map.insert(np.empty((0, 3)), [60.0, 0.0, 1.0], 9.0)  # 54 m away: out of the window
    static_map.insert(np.empty((0, 3)), [0.0, 0.0, 1.0], 10.0)
    assert static_map.log_odds_at(obstacle)[0] == 0.0


def test_memory_is_bounded_by_the_window() -> None:
    static_map = StaticMap(StaticMapSettings(map_width_m=300.0))
    assert static_map.shape_cells == (600, 600, 8)
    assert static_map.memory_bytes == 600 * 600 * 8 * 5  # float32 log-odds + a bool mask


# --- projection ----------------------------------------------------------------------------------


def one_obstacle_map(x_m: float, y_m: float) -> StaticMap:
    static_map = StaticMap()
    static_map.insert([[x_m, y_m, 0.6]], [0.3, 0.4, 1.0], 0.0)
    return static_map


def test_projection_puts_an_obstacle_in_its_cell() -> None:
    grid = one_obstacle_map(3.2, -4.7).project((0.3, 0.4), 1.5)
    assert grid.origin_m == (-15.0, -15.0) and grid.width_cells == 60
    assert grid.occupied.shape == grid.dilated.shape == (60, 60)
    assert grid.occupied.dtype == np.bool_
    i, j = grid.cell_of(3.2, -4.7)
    assert (int(i), int(j)) == (36, 20)  # (3.2 + 15) / 0.5, (-4.7 + 15) / 0.5
    assert grid.occupied[36, 20] and grid.occupied.sum() == 1
    assert grid.probability[36, 20] == pytest.approx(0.7, abs=1e-6)
    assert grid.probability[0, 0] == 0.5 and not grid.observed[0, 0]
    x, y = grid.cell_centre_m(36, 20)
    assert (float(x), float(y)) == (3.25, -4.75)
    with pytest.raises(ValueError):
        grid.occupied[0, 0] = True


def test_dilation_by_the_robot_radius_covers_the_disc_and_no_more_than_a_cell_beyond() -> None:
    radius_m = 1.5
    grid = one_obstacle_map(3.2, -4.7).project((0.3, 0.4), radius_m)
    ii, jj = np.meshgrid(np.arange(60), np.arange(60), indexing="ij")
    centre_distance = np.hypot(ii - 36, jj - 20) * RES_M
    assert grid.dilated[centre_distance <= radius_m].all()
    assert not grid.dilated[centre_distance > radius_m + math.sqrt(2) * RES_M].any()
    # Exactly the cells whose squares come within the radius of the obstacle's square.
    gap = np.hypot(np.maximum(abs(ii - 36) - 1, 0), np.maximum(abs(jj - 20) - 1, 0)) * RES_M
    assert np.array_equal(grid.dilated, gap <= radius_m)
    assert grid.robot_radius_m == radius_m


def test_a_robot_centred_in_a_free_dilated_cell_clears_every_obstacle_by_its_radius() -> None:
    rng = np.random.default_rng(2)
    static_map = StaticMap()
    points = np.c_[rng.uniform(-12, 12, (40, 2)), np.full(40, 0.6)]
    static_map.insert(points, [0.0, 0.0, 1.0], 0.0)
    grid = static_map.project((0.0, 0.0), 1.5)
    candidates = rng.uniform(-14, 14, (4000, 2))
    free = ~grid.is_occupied(candidates[:, 0], candidates[:, 1])
    distance = np.linalg.norm(candidates[free, None, :] - points[None, :, :2], axis=2)
    assert free.sum() > 500 and distance.min() >= 1.5


def test_footprint_is_symmetric_and_grows_with_the_radius() -> None:
    small, large = disc_footprint(0.5, 0.5), disc_footprint(1.5, 0.5)
    assert small.shape == (5, 5) and large.shape == (9, 9)
    assert np.array_equal(large, large.T) and np.array_equal(large, large[::-1])
    assert disc_footprint(0.0, 0.5).sum() == 9  # the cell and its 8 neighbours touch it


def test_the_grid_is_centred_on_the_robot_and_moves_with_it() -> None:
    static_map = one_obstacle_map(3.2, -4.7)
    for robot in ((0.3, 0.4), (5.2, -3.1), (-2.26, 7.9)):
        grid = static_map.project(robot, 1.5)
        i, j = grid.cell_of(*robot)
        assert (int(i), int(j)) == (30, 30)
        assert grid.origin_m == (
            (math.floor(robot[0] / RES_M) - 30) * RES_M,
            (math.floor(robot[1] / RES_M) - 30) * RES_M,
        )
        assert column_occupied(grid, 3.2, -4.7) and grid.occupied.sum() == 1
    moved = static_map.project((5.2, -3.1), 1.5)
    assert (int(moved.cell_of(3.2, -4.7)[0]), int(moved.cell_of(3.2, -4.7)[1])) == (26, 27)


def test_outside_the_grid_and_before_any_rotation_is_free() -> None:
    grid = StaticMap().project((0.0, 0.0), 1.5)
    assert grid.stamp_s == -math.inf and not grid.occupied.any() and not grid.dilated.any()
    grid = one_obstacle_map(3.2, -4.7).project((0.3, 0.4), 1.5)
    assert not grid.is_occupied(100.0, 0.0)
    assert grid.is_occupied(np.array([3.2, 100.0]), np.array([-4.7, 0.0])).tolist() == [True, False]
