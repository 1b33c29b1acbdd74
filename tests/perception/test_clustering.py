"""Clustering of non-ground points: separation, density and size limits, ordering, a crowd scan."""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
import numpy.typing as npt
import pytest

from drivers.vlp16_codec import Extrinsic, Vlp16Decoder, records_from_payloads
from drivers.vlp16_device import Vlp16DeviceModel
from perception.clustering import cluster_points
from perception.ground import segment_ground, xyz_of
from swagbot_hw.config.perception import ClusteringSettings, GroundSettings
from swagbot_hw.sim.raycast import Pose, WorldCaster
from swagbot_hw.sim.terrain import PastureSpec, TerrainMap, generate_pasture

FloatArray = npt.NDArray[np.float64]


def block(
    low_m: tuple[float, float, float], size_m: tuple[float, float, float], step_m: float = 0.05
) -> FloatArray:
    """Points on a regular lattice filling a box from corner `low_m` (its mean is the centre)."""
    axes = [np.arange(0.0, s + 1e-9, step_m) + lo for lo, s in zip(low_m, size_m, strict=True)]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([g.ravel() for g in grid])


def centre(low_m: tuple[float, float, float], size_m: tuple[float, float, float]) -> FloatArray:
    return np.asarray(low_m) + np.asarray(size_m) / 2


# --- separation -------------------------------------------------------------------------------


def test_two_boxes_1_m_apart_are_two_clusters_at_their_centres() -> None:
    size = (0.5, 0.5, 1.5)
    near, far = (4.0, -0.25, 0.1), (5.5, -0.25, 0.1)  # a 1 m gap between them
    points = np.vstack([block(near, size, 0.1), block(far, size, 0.1)])
    result = cluster_points(points, ClusteringSettings())
    assert len(result) == 2
    np.testing.assert_allclose(result.clusters[0].centroid_m, centre(near, size), atol=1e-9)
    np.testing.assert_allclose(result.clusters[1].centroid_m, centre(far, size), atol=1e-9)
    np.testing.assert_allclose(result.clusters[0].size_m, size, atol=1e-9)
    assert [len(c) for c in result.clusters] == [len(points) // 2] * 2
    assert result.sparse_points == result.small_cluster_points == result.invalid_points == 0


# The grid lines fall anywhere relative to the objects: try every 5 cm of a voxel.
OFFSETS_M = [0.013 + 0.05 * k for k in range(6)]


@pytest.mark.parametrize("offset_m", OFFSETS_M)
def test_groups_0_35_m_apart_in_x_or_y_stay_apart_and_0_25_m_apart_join(offset_m: float) -> None:
    settings = ClusteringSettings()
    size = (0.5, 0.5, 1.0)
    for axis in (0, 1):
        for gap_m, clusters in ((0.35, 2), (0.25, 1)):
            second = [offset_m, offset_m, 0.2]
            second[axis] += size[axis] + gap_m
            a = block((offset_m, offset_m, 0.2), size)
            b = block((second[0], second[1], second[2]), size)
            result = cluster_points(np.vstack([a, b]), settings)
            assert len(result) == clusters, (axis, gap_m)


@pytest.mark.parametrize("offset_m", [0.013 + 0.1 * k for k in range(5)])
def test_groups_0_55_m_apart_in_z_stay_apart_and_0_45_m_apart_join(offset_m: float) -> None:
    for gap_m, clusters in ((0.55, 2), (0.45, 1)):
        low = block((2.0, 1.0, offset_m), (0.6, 0.6, 0.5))
        high = block((2.0, 1.0, offset_m + 0.5 + gap_m), (0.6, 0.6, 0.5))
        assert len(cluster_points(np.vstack([low, high]), ClusteringSettings())) == clusters


def test_plain_voxel_adjacency_joins_0_35_m_gaps_where_the_grid_falls_badly() -> None:
    # Why `adjacency = "extent"` is the default: with touching voxels alone, whether two
    # groups 0.35 m apart join depends on the grid's alignment.
    settings = ClusteringSettings(adjacency="voxel")
    counts = set()
    for offset_m in OFFSETS_M:
        a = block((offset_m, 0.0, 0.2), (0.5, 0.5, 1.0))
        b = block((offset_m + 0.85, 0.0, 0.2), (0.5, 0.5, 1.0))
        counts.add(len(cluster_points(np.vstack([a, b]), settings)))
    assert counts == {1, 2}


# --- density and size limits ------------------------------------------------------------------


def test_a_cluster_of_19_points_is_dropped_and_one_of_20_kept() -> None:
    rng = np.random.default_rng(1)
    for count, kept in ((19, 0), (20, 1)):
        points = np.array([3.0, 3.0, 0.6]) + rng.uniform(-0.04, 0.04, (count, 3))
        result = cluster_points(points, ClusteringSettings())
        assert len(result) == kept
        assert result.small_cluster_points == (count if kept == 0 else 0)
        assert np.all((result.labels >= 0) == bool(kept))


def test_lone_points_are_noise_even_where_they_touch() -> None:
    person = block((5.0, 0.0, 0.2), (0.4, 0.4, 1.5), 0.1)
    # 30 points in a row, one per voxel, 0.2999 m apart: close enough to link, too sparse
    # to count; and 200 points on a 1 m lattice, each alone.
    row = np.column_stack(
        [-3.0 + 0.15 + 0.2999 * np.arange(30), np.full(30, 2.15), np.full(30, 0.9)]
    )
    lattice = block((-20.0, -20.0, 0.5), (19.0, 9.0, 0.0), 1.0)
    assert len(lattice) == 200
    points = np.vstack([person, row, lattice])
    result = cluster_points(points, ClusteringSettings())
    assert len(result) == 1
    np.testing.assert_allclose(
        result.clusters[0].centroid_m, centre((5.0, 0.0, 0.2), (0.4, 0.4, 1.5))
    )
    assert result.sparse_points == 230
    assert np.all(result.labels[len(person) :] == -1)
    # Counted one point per voxel, the row is a cluster of its own.
    assert len(cluster_points(points, ClusteringSettings(min_voxel_points=1))) == 2


# --- ordering and labels ----------------------------------------------------------------------

BOXES = [
    ((6.0, 3.0, 0.0), (0.6, 0.6, 1.7)),
    ((-2.0, -1.5, 0.0), (0.5, 0.8, 1.2)),
    ((1.0, -9.0, 0.0), (1.0, 0.4, 0.8)),
    ((-4.0, 4.0, 0.0), (0.3, 0.3, 1.9)),
]


def test_clusters_come_nearest_first_whatever_the_input_order() -> None:
    points = np.vstack([block(low, size, 0.1) for low, size in BOXES])
    result = cluster_points(points, ClusteringSettings())
    centres = [centre(low, size) for low, size in BOXES]
    expected = sorted(centres, key=lambda c: math.hypot(c[0], c[1]))
    assert len(result) == len(BOXES)
    for cluster, c in zip(result.clusters, expected, strict=True):
        np.testing.assert_allclose(cluster.centroid_m, c, atol=1e-9)
    shuffled = np.random.default_rng(4).permutation(len(points))
    again = cluster_points(points[shuffled], ClusteringSettings())
    for a, b in zip(result.clusters, again.clusters, strict=True):
        np.testing.assert_allclose(a.centroid_m, b.centroid_m, atol=1e-9)
        assert len(a) == len(b)
    np.testing.assert_array_equal(again.labels, result.labels[shuffled])


def test_labels_index_the_clusters_and_each_cluster_keeps_the_input_order() -> None:
    points = np.vstack([block(low, size, 0.1) for low, size in BOXES])
    points = points[np.random.default_rng(5).permutation(len(points))]
    result = cluster_points(points, ClusteringSettings())
    assert result.labels.shape == (len(points),)
    for index, cluster in enumerate(result.clusters):
        np.testing.assert_array_equal(cluster.points_m, points[result.labels == index])


# --- inputs -----------------------------------------------------------------------------------


def test_an_empty_cloud_has_no_clusters() -> None:
    result = cluster_points(np.empty((0, 3)), ClusteringSettings())
    assert result.clusters == ()
    assert result.labels.shape == (0,)


def test_rows_with_nan_are_dropped_and_counted_not_raised_on() -> None:
    points = block((2.0, 2.0, 0.0), (0.5, 0.5, 1.0), 0.1)
    bad = points.copy()
    bad[::10, 1] = np.nan
    result = cluster_points(bad, ClusteringSettings())
    assert result.invalid_points == len(points[::10])
    assert len(result) == 1
    assert np.all(result.labels[::10] == -1)
    assert np.all(np.isfinite(result.clusters[0].points_m))


def test_points_kilometres_apart_cluster_without_a_huge_grid() -> None:
    near = block((2.0, 2.0, 0.0), (0.5, 0.5, 1.0), 0.1)
    far = block((1.0e8, -1.0e8, 50.0), (0.5, 0.5, 1.0), 0.1)
    result = cluster_points(np.vstack([far, near]), ClusteringSettings())
    assert len(result) == 2
    np.testing.assert_allclose(
        result.clusters[1].centroid_m, centre((1.0e8, -1.0e8, 50.0), (0.5, 0.5, 1.0))
    )


@pytest.mark.parametrize("shape", [(10,), (10, 2), (3, 10, 3)])
def test_a_cloud_that_is_not_m_by_3_is_refused(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        cluster_points(np.zeros(shape), ClusteringSettings())


# --- the pipeline on a ray-cast crowd ---------------------------------------------------------

MOUNT = Extrinsic(z_m=1.0)


def crowd(count: int, seed: int) -> FloatArray:
    """People (x, y, radius, height) 3–20 m around the origin, at least 1.2 m apart."""
    rng = np.random.default_rng(seed)
    rows: list[list[float]] = []
    while len(rows) < count:
        r, bearing = rng.uniform(3.0, 20.0), rng.uniform(-math.pi, math.pi)
        x, y = r * math.cos(bearing), r * math.sin(bearing)
        if all(math.hypot(x - a[0], y - a[1]) > 1.2 for a in rows):
            rows.append([x, y, rng.uniform(0.2, 0.3), rng.uniform(1.5, 1.9)])
    return np.array(rows)


def test_each_near_person_of_a_crowd_on_a_pasture_is_a_cluster() -> None:
    pasture = generate_pasture(PastureSpec(size_x_m=120.0, size_y_m=120.0, seed=5))
    pose = Pose.on_terrain(pasture, 0.0, 0.0)
    people = crowd(40, seed=0)
    caster = WorldCaster(TerrainMap(pasture), pose=pose, agents=people)
    model = Vlp16DeviceModel(caster, extrinsic=MOUNT)
    payloads: list[bytes] = []
    for _ in range(19):
        payloads.extend(model.next_data_packets(4, 0.0))
    points = xyz_of(Vlp16Decoder(MOUNT).decode(records_from_payloads(payloads)).points)

    ground_settings, cluster_settings = GroundSettings(), ClusteringSettings()
    ground_s: list[float] = []
    cluster_s: list[float] = []
    for _ in range(20):
        start = time.perf_counter()
        ground = segment_ground(points, ground_settings)
        middle = time.perf_counter()
        result = cluster_points(ground.non_ground_m, cluster_settings)
        ground_s.append(middle - start)
        cluster_s.append(time.perf_counter() - middle)
    print(
        f"\n{len(points)} points, {len(ground.non_ground_m)} non-ground, {len(result)} clusters;"
        f" median of 20: ground {statistics.median(ground_s) * 1e3:.2f} ms,"
        f" clustering {statistics.median(cluster_s) * 1e3:.2f} ms"
    )

    # People in the base frame (their centres at the terrain).
    feet = np.column_stack([people[:, :2], pasture.height_at(people[:, 0], people[:, 1])])
    base_xy = ((feet - pose.translation_m()) @ pose.rotation())[:, :2]
    centroids = np.array([c.centroid_m[:2] for c in result.clusters])
    near = np.hypot(base_xy[:, 0], base_xy[:, 1]) < 10.0
    seen = [
        np.count_nonzero(np.hypot(*(points[:, :2] - xy).T) < radius + 0.05) >= 40
        for xy, radius in zip(base_xy, people[:, 2], strict=True)
    ]
    checked = 0
    for xy, visible in zip(base_xy[near], np.asarray(seen)[near], strict=True):
        if visible:  # not hidden behind another person
            assert np.min(np.hypot(*(centroids - xy).T)) < 0.4
            checked += 1
    assert checked >= 10
