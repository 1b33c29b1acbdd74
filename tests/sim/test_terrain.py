"""Terrain: heightmap files, bilinear interpolation, the pasture generator, obstacles, no-go."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from swagbot_hw.sim.terrain import (
    BURIED_DEPTH_M,
    CSV_MAGIC,
    BoxObstacle,
    CylinderObstacle,
    Fence,
    Heightmap,
    NoGoArea,
    PastureSpec,
    TerrainFileError,
    TerrainMap,
    generate_pasture,
    polygon_contains,
)


@pytest.fixture(scope="module")
def pasture() -> Heightmap:
    return generate_pasture(PastureSpec(seed=7))


def random_heightmap(seed: int = 0) -> Heightmap:
    rng = np.random.default_rng(seed)
    return Heightmap(rng.normal(0.0, 1.0, (7, 11)), (-3.25, 12.5), 0.37)


# --- files -----------------------------------------------------------------------------------


def test_npz_round_trip_is_exact(tmp_path: Path) -> None:
    original = random_heightmap()
    path = tmp_path / "field.npz"
    original.save_npz(path)
    with np.load(path) as archive:
        assert sorted(archive.files) == ["heights_m", "origin_m", "resolution_m"]
        assert archive["heights_m"].shape == (7, 11) and archive["origin_m"].shape == (2,)
        assert archive["resolution_m"].shape == ()
    loaded = Heightmap.load_npz(path)
    assert np.array_equal(loaded.heights_m, original.heights_m)
    assert loaded.origin_m == original.origin_m and loaded.resolution_m == original.resolution_m


def test_csv_round_trip_is_exact_and_the_format_is_documented(tmp_path: Path) -> None:
    original = random_heightmap(1)
    path = tmp_path / "field.csv"
    original.save_csv(path)
    lines = path.read_text().splitlines()
    assert lines[0] == CSV_MAGIC
    assert lines[1] == "# origin_m,-3.25,12.5"
    assert lines[2] == "# resolution_m,0.37"
    assert len(lines) == 3 + 7 and all(len(line.split(",")) == 11 for line in lines[3:])
    loaded = Heightmap.load_csv(path)
    assert np.array_equal(loaded.heights_m, original.heights_m)
    assert loaded.origin_m == original.origin_m and loaded.resolution_m == original.resolution_m


def test_a_hand_written_csv_loads(tmp_path: Path) -> None:
    path = tmp_path / "hand.csv"
    path.write_text("# origin_m, 10, 20\n# resolution_m, 2\n\n0, 1, 2\n3, 4, 5\n")
    loaded = Heightmap.load_csv(path)
    assert loaded.shape == (2, 3) and loaded.origin_m == (10.0, 20.0)
    assert float(loaded.height_at(12.0, 22.0)) == 4.0  # row j = 1 is y = 22, column i = 1


def test_bad_files_are_named_errors(tmp_path: Path) -> None:
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("# origin_m,0,0\n# resolution_m,1\n1,2\n3\n")
    with pytest.raises(TerrainFileError, match="different lengths"):
        Heightmap.load_csv(ragged)
    headless = tmp_path / "headless.csv"
    headless.write_text("1,2\n3,4\n")
    with pytest.raises(TerrainFileError, match="origin_m"):
        Heightmap.load_csv(headless)
    words = tmp_path / "words.csv"
    words.write_text("# origin_m,0,0\n# resolution_m,1\n1,x\n")
    with pytest.raises(TerrainFileError, match=":3:"):
        Heightmap.load_csv(words)
    bad_resolution = tmp_path / "zero.csv"
    bad_resolution.write_text("# origin_m,0,0\n# resolution_m,0\n1,2\n3,4\n")
    with pytest.raises(TerrainFileError, match="resolution_m"):
        Heightmap.load_csv(bad_resolution)
    missing = tmp_path / "missing.npz"
    np.savez(missing, heights_m=np.zeros((2, 2)), origin_m=np.zeros(2))
    with pytest.raises(TerrainFileError, match="resolution_m"):
        Heightmap.load_npz(missing)


@pytest.mark.parametrize(
    "heights",
    [np.zeros((1, 5)), np.zeros(5), np.array([[0.0, np.nan], [0.0, 0.0]])],
)
def test_unusable_heights_are_refused(heights: np.ndarray) -> None:
    with pytest.raises(ValueError):
        Heightmap(heights, (0.0, 0.0), 1.0)


# --- interpolation ---------------------------------------------------------------------------


def test_bilinear_is_exact_on_planes() -> None:
    plane = Heightmap.plane((40.0, 30.0), 0.7, height_m=3.0, slope_x=0.07, slope_y=-0.04)
    x_min, x_max, y_min, y_max = plane.extent_m
    assert x_max - x_min >= 40.0 and y_max - y_min >= 30.0
    rng = np.random.default_rng(2)
    x = rng.uniform(x_min, x_max, 5000)
    y = rng.uniform(y_min, y_max, 5000)
    assert np.abs(plane.height_at(x, y) - (3.0 + 0.07 * x - 0.04 * y)).max() < 1e-9
    gx, gy = plane.gradient_at(x, y)
    assert np.abs(gx - 0.07).max() < 1e-9 and np.abs(gy + 0.04).max() < 1e-9
    expected_normal = np.array([-0.07, 0.04, 1.0]) / math.sqrt(0.07**2 + 0.04**2 + 1.0)
    assert np.abs(plane.normal_at(x, y) - expected_normal).max() < 1e-9
    assert np.abs(plane.slope_at(x, y) - math.atan(math.hypot(0.07, 0.04))).max() < 1e-9
    assert plane.max_slope_tan == pytest.approx(math.hypot(0.07, 0.04), rel=1e-9)


def test_interpolation_passes_through_the_samples_and_clamps_outside() -> None:
    heightmap = random_heightmap(3)
    ny, nx = heightmap.shape
    x0, y0 = heightmap.origin_m
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    at_samples = heightmap.height_at(x0 + i * 0.37, y0 + j * 0.37)
    assert np.abs(at_samples - heightmap.heights_m).max() < 1e-12
    assert at_samples.shape == (ny, nx)
    far_west = heightmap.height_at(x0 - 50.0, y0 + 2 * 0.37)
    assert float(far_west) == pytest.approx(heightmap.heights_m[2, 0])
    gx, gy = heightmap.gradient_at(x0 - 50.0, y0 + 0.5)
    assert float(gx) == 0.0 and float(gy) != 0.0
    assert np.ndim(heightmap.height_at(1.0, 13.0)) == 0


def test_the_slope_bound_is_exact_for_the_interpolated_surface() -> None:
    heightmap = random_heightmap(4)
    x_min, x_max, y_min, y_max = heightmap.extent_m
    x, y = np.meshgrid(np.linspace(x_min, x_max, 801), np.linspace(y_min, y_max, 801))
    sampled = float(np.tan(heightmap.slope_at(x, y)).max())
    assert sampled <= heightmap.max_slope_tan + 1e-9
    assert sampled >= 0.99 * heightmap.max_slope_tan  # attained at a cell corner


# --- generator -------------------------------------------------------------------------------


def test_pasture_meets_the_papers_limits_and_covers_two_hectares(pasture: Heightmap) -> None:
    x_min, x_max, y_min, y_max = pasture.extent_m
    assert (x_max - x_min) * (y_max - y_min) >= 20_000.0
    assert x_min <= -70.7 and x_max >= 70.7 and y_min <= -70.7 and y_max >= 70.7  # centred
    assert pasture.relief_m <= 5.0
    assert math.degrees(pasture.max_slope_rad) <= 6.0
    # Not trivially flat: the binding limit is met at `fill` (98 %).
    assert pasture.relief_m >= 0.97 * 5.0 or math.degrees(pasture.max_slope_rad) >= 0.97 * 6.0
    rng = np.random.default_rng(5)
    x = rng.uniform(x_min - 5, x_max + 5, 200_000)
    y = rng.uniform(y_min - 5, y_max + 5, 200_000)
    assert math.degrees(float(pasture.slope_at(x, y).max())) <= 6.0
    heights = pasture.height_at(x, y)
    assert heights.max() - heights.min() <= 5.0


def test_pasture_of_a_given_size_and_tighter_limits() -> None:
    spec = PastureSpec(
        size_x_m=60.0, size_y_m=25.0, resolution_m=1.0, max_relief_m=1.0, max_slope_deg=2.0,
        correlation_length_m=10.0, seed=3, origin_m=(100.0, 200.0), base_height_m=50.0,
    )  # fmt: skip
    field = generate_pasture(spec)
    assert field.shape == (26, 61) and field.origin_m == (100.0, 200.0)
    assert field.relief_m <= 1.0 and math.degrees(field.max_slope_rad) <= 2.0
    assert abs(float(field.heights_m.mean()) - 50.0) < 1e-9


def test_pasture_is_deterministic_for_a_seed(pasture: Heightmap) -> None:
    again = generate_pasture(PastureSpec(seed=7))
    assert np.array_equal(again.heights_m, pasture.heights_m)
    other = generate_pasture(PastureSpec(seed=8))
    assert not np.allclose(other.heights_m, pasture.heights_m)


@pytest.mark.parametrize(
    "field",
    [
        {"size_x_m": 0.0},
        {"resolution_m": -1.0},
        {"max_relief_m": 0.0},
        {"max_slope_deg": 0.0},
        {"max_slope_deg": 61.0},
        {"correlation_length_m": 0.5},
        {"fill": 1.5},
    ],
)
def test_invalid_pasture_specs_are_refused(field: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(field))):
        PastureSpec(**field)  # type: ignore[arg-type]


# --- obstacles and no-go areas ---------------------------------------------------------------


def test_no_go_polygons_contain_their_insides_only() -> None:
    square = NoGoArea(((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)), "pond")
    assert square.contains([1.0, 5.0, 3.9, -0.1], [1.0, 1.0, 3.9, 2.0]).tolist() == [
        True,
        False,
        True,
        False,
    ]
    ell = ((0.0, 0.0), (6.0, 0.0), (6.0, 2.0), (2.0, 2.0), (2.0, 6.0), (0.0, 6.0))
    x, y = np.meshgrid(np.linspace(-1, 7, 81), np.linspace(-1, 7, 81))
    inside = polygon_contains(ell, x, y)
    expected = ((x > 0) & (x < 6) & (y > 0) & (y < 2)) | ((x > 0) & (x < 2) & (y > 0) & (y < 6))
    on_edge = np.isclose(x % 2, 0) | np.isclose(y % 2, 0)
    assert inside.shape == x.shape
    assert np.array_equal(inside[~on_edge], expected[~on_edge])
    world = TerrainMap(Heightmap.plane((20.0, 20.0), 1.0), no_go=(square, NoGoArea(ell)))
    assert world.in_no_go([1.0, 1.0, 5.0], [1.0, 5.0, 5.0]).tolist() == [True, True, False]


def test_fence_pieces_follow_the_polyline() -> None:
    fence = Fence(((0.0, 0.0), (9.0, 0.0), (9.0, 3.0)), height_m=1.1, thickness_m=0.1)
    pieces = fence.pieces()
    assert len(pieces) == 5 + 2  # 9 m in 2 m pieces, then 3 m
    first_run = pieces[:5]
    assert sum(p.length_m - 0.1 for p in first_run) == pytest.approx(9.0)
    assert all(p.yaw_rad == 0.0 and p.width_m == 0.1 for p in first_run)
    assert pieces[-1].yaw_rad == pytest.approx(math.pi / 2)


def test_obstacles_stand_on_the_terrain() -> None:
    slope = Heightmap.plane((40.0, 40.0), 0.5, height_m=1.0, slope_x=0.1)
    world = TerrainMap(
        slope,
        cylinders=(CylinderObstacle(4.0, 0.0, 0.2, 1.5),),
        boxes=(BoxObstacle(-6.0, 2.0, 2.0, 1.0, 0.8, 0.3),),
        fences=(Fence(((0.0, 5.0), (3.0, 5.0)), height_m=1.0),),
    )
    solids = world.solids()
    assert solids.cylinder_z_m[0, 1] == pytest.approx(1.0 + 0.4 + 1.5)
    assert solids.box_z_m[0, 1] == pytest.approx(1.0 - 0.6 + 0.8)
    assert solids.box_xy_m.shape == (1 + 2, 2)  # the box and two fence pieces
    assert np.all(solids.box_z_m[:, 0] == slope.min_height_m - BURIED_DEPTH_M)
    assert world.top_z_m(world.cylinders[0]) == pytest.approx(2.9)
    assert world.describe()["fences"] == 1
