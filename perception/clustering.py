"""Clustering of non-ground points by voxel adjacency (§3.1.1, "clusters-all" of Douillard 2011).

Pure numpy/scipy, vectorised over points and voxels; no threads, no I/O. Points are (M, 3)
float64 x, y, z in metres, in whatever frame the caller uses (the `base` frame of one rotation
in the pipeline); voxels are aligned on multiples of their size from that frame's origin.

Method (`cluster_points`):

1. voxels of `neighbourhood_xy_m` in x and y by `neighbourhood_z_m` in z; a voxel counts when it
   holds at least `min_voxel_points` points. The points of the other voxels are noise: dropped,
   counted in `sparse_points`;
2. two counted voxels are linked when they touch (26-adjacency: faces, edges or corners) and,
   with `adjacency = "extent"` (the default), the gap between their points' bounding boxes is
   at most the neighbourhood size along every axis. Plain 26-adjacency (`"voxel"`) joins
   points up to two voxels (0.6 m) apart or not at 0.31 m, depending on where the grid lines
   fall; the extent check makes the neighbourhood size mean what it says whatever the
   alignment: groups closer than it along every axis are joined, groups farther apart than it
   along any axis are not (`tests/perception/test_clustering.py`);
3. clusters are the connected components of that graph (`scipy.sparse.csgraph`); those of
   fewer than `min_cluster_points` points are dropped, counted in `small_cluster_points`.

Clusters come nearest first: by the horizontal distance of their centroid from the frame's
origin, ties by centroid x, then y. Each cluster's points keep their input order, so the
result does not depend on the order of the input except for those point orders.

Known limit (the paper's numbers): the VLP-16's rings are 2° apart, so beyond
neighbourhood_z_m / tan 2° ≈ 14 m a standing person's ring slices are more than 0.5 m apart
and no longer join; each slice must then reach `min_cluster_points` on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from perception.types import Cluster
from swagbot_hw.config.perception import ClusteringSettings

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]

#: Beyond this many voxels in the bounding grid, the voxel indices are compacted first
#: (`_compact`), so that the int64 keys never overflow, whatever the input's extent.
_MAX_KEYS = 2.0**53

#: The 13 voxel offsets (dx, dy, dz) of the 26-neighbourhood that come after (0, 0, 0) in
#: lexicographic order: each touching pair is found once, from its first voxel.
_FORWARD = tuple(
    (dx, dy, dz)
    for dx in (-1, 0, 1)
    for dy in (-1, 0, 1)
    for dz in (-1, 0, 1)
    if (dx, dy, dz) > (0, 0, 0)
)


@dataclass(frozen=True, eq=False)
class ClusteringResult:
    """The clusters of one cloud.

    `clusters` nearest first (see the module docstring); `labels` (M,) the index in `clusters`
    of each input row, -1 for none. `sparse_points` were in voxels below `min_voxel_points`,
    `small_cluster_points` in clusters below `min_cluster_points`, `invalid_points` had a
    non-finite coordinate (dropped, never raised on).
    """

    clusters: tuple[Cluster, ...]
    labels: IndexArray
    sparse_points: int
    small_cluster_points: int
    invalid_points: int

    def __len__(self) -> int:
        return len(self.clusters)


def cluster_points(points_m: npt.ArrayLike, settings: ClusteringSettings) -> ClusteringResult:
    """Group (M, 3) non-ground points (m) into clusters; see the module docstring.

    Args:
        points_m: (M, 3) x, y, z (m), e.g. `GroundResult.non_ground_m`.
        settings: the `[perception.clustering]` section.

    Raises:
        ValueError: `points_m` is not an (M, 3) array.
    """
    points = np.asarray(points_m, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be an (M, 3) array of x, y, z (m), got shape {points.shape}")
    m = points.shape[0]
    labels = np.full(m, -1, np.intp)
    finite = np.isfinite(points).all(axis=1)
    valid = np.flatnonzero(finite)
    invalid = m - valid.size
    if valid.size == 0:
        return ClusteringResult((), labels, 0, 0, invalid)
    kept = points[valid]

    size = np.array(
        [settings.neighbourhood_xy_m, settings.neighbourhood_xy_m, settings.neighbourhood_z_m]
    )
    cell = np.floor(kept / size)
    # One empty voxel of margin on each side: a neighbour's key never wraps onto another voxel.
    cell -= cell.min(axis=0) - 1
    if float(np.prod(cell.max(axis=0) + 2)) > _MAX_KEYS:
        cell = np.column_stack([_compact(cell[:, axis]) for axis in range(3)])
    cell_index = cell.astype(np.int64)
    dims = cell_index.max(axis=0) + 2
    key = (cell_index[:, 0] * dims[1] + cell_index[:, 1]) * dims[2] + cell_index[:, 2]

    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.flatnonzero(np.concatenate(([True], sorted_key[1:] != sorted_key[:-1])))
    counts = np.diff(np.append(starts, sorted_key.shape[0]))
    dense = counts >= settings.min_voxel_points
    sparse = int(counts[~dense].sum())
    voxel_keys = sorted_key[starts[dense]]
    voxel_count = voxel_keys.shape[0]
    if voxel_count == 0:
        return ClusteringResult((), labels, sparse, 0, invalid)

    sorted_points = kept[order]
    lower = np.minimum.reduceat(sorted_points, starts, axis=0)[dense]
    upper = np.maximum.reduceat(sorted_points, starts, axis=0)[dense]
    first, second = _touching_pairs(voxel_keys, dims)
    if settings.adjacency == "extent" and first.size:
        gap = np.maximum(lower[second] - upper[first], lower[first] - upper[second])
        near = (gap <= size).all(axis=1)
        first, second = first[near], second[near]
    graph = coo_matrix(
        (np.ones(first.size, np.int8), (first, second)), shape=(voxel_count, voxel_count)
    )
    components, voxel_component = connected_components(graph, directed=False)

    # Per valid point (input order): its component, -1 in a sparse voxel.
    voxel_of_sorted = np.repeat(np.arange(counts.shape[0]), counts)
    component_of_voxel = np.full(counts.shape[0], -1, np.intp)
    component_of_voxel[dense] = voxel_component
    point_component = np.empty(kept.shape[0], np.intp)
    point_component[order] = component_of_voxel[voxel_of_sorted]

    in_cluster = point_component >= 0
    sizes = np.bincount(point_component[in_cluster], minlength=components)
    big = sizes >= settings.min_cluster_points
    small = int(sizes[~big].sum())
    big_ids = np.flatnonzero(big)
    if big_ids.size == 0:
        return ClusteringResult((), labels, sparse, small, invalid)

    centroid = (
        np.stack(
            [
                np.bincount(point_component[in_cluster], kept[in_cluster, axis], components)
                for axis in range(3)
            ],
            axis=1,
        )[big_ids]
        / sizes[big_ids, None]
    )
    rank = np.lexsort((centroid[:, 1], centroid[:, 0], np.hypot(centroid[:, 0], centroid[:, 1])))
    new_index = np.full(components, -1, np.intp)
    new_index[big_ids[rank]] = np.arange(big_ids.size)
    point_label = np.where(in_cluster, new_index[np.maximum(point_component, 0)], -1)
    labels[valid] = point_label

    members = np.flatnonzero(point_label >= 0)
    grouped = members[np.argsort(point_label[members], kind="stable")]
    bounds = np.cumsum(np.bincount(point_label[members], minlength=big_ids.size))[:-1]
    clusters = tuple(Cluster(part) for part in np.split(kept[grouped], bounds))
    return ClusteringResult(clusters, labels, sparse, small, invalid)


def _compact(cell: FloatArray) -> FloatArray:
    """Voxel indices along one axis renumbered from 1 with every gap of more than one voxel
    shrunk to exactly one empty voxel: adjacency is unchanged, and the keys stay small (at
    most 2·M per axis) however far apart the points are."""
    values, inverse = np.unique(cell, return_inverse=True)
    steps = np.minimum(np.diff(values), 2.0)
    position = np.concatenate(([1.0], 1.0 + np.cumsum(steps)))
    compact: FloatArray = position[inverse]
    return compact


def _touching_pairs(
    keys: npt.NDArray[np.int64], dims: npt.NDArray[np.int64]
) -> tuple[IndexArray, IndexArray]:
    """Index pairs (i, j) into the sorted voxel `keys` of voxels that touch (26-adjacency)."""
    stride = np.array([dims[1] * dims[2], dims[2], 1], np.int64)
    firsts: list[IndexArray] = []
    seconds: list[IndexArray] = []
    last = keys.shape[0] - 1
    for offset in _FORWARD:
        neighbour = keys + int(np.dot(offset, stride))
        position = np.minimum(np.searchsorted(keys, neighbour), last)
        found = np.flatnonzero(keys[position] == neighbour)
        firsts.append(found)
        seconds.append(position[found])
    return np.concatenate(firsts), np.concatenate(seconds)
