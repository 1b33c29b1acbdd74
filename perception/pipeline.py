"""One LiDAR rotation through every perception stage (§3.1), without threads or topics.

Per rotation (points in `base`, the robot's pose in `local` at the rotation's stamp):

1. ground segmentation → non-ground points and the ground model (`perception/ground.py`);
2. clustering of the non-ground points (`perception/clustering.py`);
3. 3D–2D fusion of the clusters (in `base`) with the camera's detections, when a frame close
   enough in time came with the rotation (`perception/fusion.py`): the class of each paired
   cluster, and whether a cluster is an agent at all (it fits a class's size gate);
4. tracking of the clusters in `local` (`perception/tracking.py`); the fusion's classes go
   to the tracks the clusters updated or started;
5. the static map (`perception/static_map.py`): the non-ground points of clusters that are
   not agents (and of points in no cluster) mark it, ground returns and the agents' points
   clear along their rays.

`tracks_message()` publishes the confirmed tracks that are agents (their last cluster fitted
a size gate); a fence that the clustering tracks too stays out of the planners' crowd and in
the static map. `occupancy()` projects the map around the robot for the planning step.

Without a fresh camera frame (none, older than `fusion.max_detection_age_s`, or no
calibration) every cluster is judged by the size gates alone, as unknown. The thread that
runs this, the topics, and which stamps pair a frame with a rotation are the controller's
(`docs/perception.md`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from drivers.camera import CameraCalibration, rotation_zyx
from perception.clustering import ClusteringResult, cluster_points
from perception.fusion import FusionResult, fuse
from perception.ground import GroundResult, segment_ground, xyz_of
from perception.static_map import OccupancyGrid, StaticMap
from perception.tracking import MultiObjectTracker, TrackingResult
from perception.types import Cluster
from swagbot_hw.config.perception import PerceptionSettings
from swagbot_hw.messages import Detections, PointBatch, Pose, Track, Tracks

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PerceptionOutput:
    """What one rotation produced (the stages' own results, for reports and tests)."""

    stamp_s: float
    ground: GroundResult
    clustering: ClusteringResult
    fusion: FusionResult
    tracking: TrackingResult
    #: Per cluster (clustering order): whether it is an agent (fits a size gate).
    agent_clusters: tuple[bool, ...]
    #: Whether the rotation had a fresh camera frame to fuse with.
    fused_with_camera: bool
    #: Wall time per stage (ms): ground, clustering, fusion, tracking, static_map, total.
    timings_ms: dict[str, float] = field(default_factory=dict)


def base_to_local(pose: Pose) -> tuple[FloatArray, FloatArray]:
    """(R, t) with p_local = R·p_base + t for the pose (R = Rz(yaw)·Ry(pitch)·Rx(roll))."""
    rotation = rotation_zyx(pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
    return rotation, np.array([pose.x_m, pose.y_m, pose.z_m])


class PerceptionPipeline:
    """The stages with their state (tracks, static map), fed one rotation at a time."""

    def __init__(
        self,
        settings: PerceptionSettings,
        sensor_base_m: tuple[float, float, float],
        calibration: CameraCalibration | None = None,
    ) -> None:
        """`sensor_base_m` is the LiDAR's optical centre in `base` (`[lidar.extrinsic]`): the
        origin of the rays the static map clears along."""
        self.settings = settings
        self.sensor_base_m = np.asarray(sensor_base_m, dtype=np.float64)
        self.calibration = calibration
        self.tracker = MultiObjectTracker(settings.tracking)
        self.static_map = StaticMap(settings.static_map)
        self._agent_tracks: set[int] = set()
        self.rotations = 0
        self.fused_rotations = 0

    def process(
        self, rotation: PointBatch, pose: Pose, detections: Detections | None = None
    ) -> PerceptionOutput:
        """Run every stage on one rotation; see the module docstring."""
        settings = self.settings
        started = time.perf_counter()
        timings: dict[str, float] = {}

        def lap(name: str, since: float) -> float:
            now = time.perf_counter()
            timings[name] = round((now - since) * 1e3, 3)
            return now

        points = xyz_of(rotation)
        ground = segment_ground(points, settings.ground)
        mark = lap("ground", started)
        clustering = cluster_points(ground.non_ground_m, settings.clustering)
        mark = lap("clustering", mark)

        fresh = (
            detections is not None
            and self.calibration is not None
            and abs(detections.stamp_s - rotation.stamp_s) <= settings.fusion.max_detection_age_s
        )
        clusters = clustering.clusters
        ground_z = self._ground_under(ground, clusters)
        fusion = fuse(
            clusters,
            detections.detections if fresh and detections is not None else (),
            self.calibration,
            settings.fusion,
            ground_z,
        )
        agents = [False] * len(clusters)
        for fused in fusion.objects:
            agents[fused.cluster_index] = True
        mark = lap("fusion", mark)

        rotation_m, translation_m = base_to_local(pose)
        local_clusters = [Cluster(c.points_m @ rotation_m.T + translation_m) for c in clusters]
        tracking = self.tracker.update(rotation.stamp_s, local_clusters)
        if tracking.ok:
            for index, track_id in enumerate(tracking.cluster_track_ids):
                if track_id < 0:
                    continue
                if agents[index]:
                    self._agent_tracks.add(track_id)
                else:
                    self._agent_tracks.discard(track_id)
            for fused in fusion.objects:
                track_id = tracking.cluster_track_ids[fused.cluster_index]
                if fused.detection_index >= 0 and track_id >= 0:
                    self.tracker.update_class(track_id, fused.object_class, fused.score_ratio)
            live = {t.track_id for t in self.tracker.tracks(include_tentative=True)}
            self._agent_tracks &= live
        mark = lap("tracking", mark)

        self._insert_map(rotation.stamp_s, ground, clustering, agents, rotation_m, translation_m)
        lap("static_map", mark)
        timings["total"] = round((time.perf_counter() - started) * 1e3, 3)
        self.rotations += 1
        self.fused_rotations += int(fresh)
        return PerceptionOutput(
            rotation.stamp_s,
            ground,
            clustering,
            fusion,
            tracking,
            tuple(agents),
            fresh,
            timings,
        )

    def tracks_message(self, stamp_s: float) -> Tracks:
        """The confirmed agent tracks in `local`, with the classes fusion gave them, less
        those coasting longer than `tracks_max_coast_s`."""
        max_coast_s = self.settings.tracks_max_coast_s
        tracks: list[Track] = [
            state.to_message()
            for state in self.tracker.tracks()
            if state.track_id in self._agent_tracks and state.coast_s <= max_coast_s
        ]
        return Tracks(stamp_s, tuple(tracks))

    def occupancy(self, robot_xy_m: tuple[float, float], robot_radius_m: float) -> OccupancyGrid:
        """The static map around the robot, dilated by its radius (the planning step's)."""
        return self.static_map.project(robot_xy_m, robot_radius_m)

    # --- helpers -------------------------------------------------------------------------

    @staticmethod
    def _ground_under(ground: GroundResult, clusters: tuple[Cluster, ...]) -> FloatArray | None:
        """The ground model's height under each cluster's centroid (its own lowest point
        where the model does not know)."""
        if not clusters:
            return None
        centroids = np.array([c.centroid_m for c in clusters])
        heights = np.asarray(
            ground.model.reference_height_m(centroids[:, 0], centroids[:, 1]), dtype=np.float64
        ).reshape(-1)
        lowest = np.array([c.min_m[2] for c in clusters])
        return np.where(np.isfinite(heights), np.minimum(heights, lowest), lowest)

    def _insert_map(
        self,
        stamp_s: float,
        ground: GroundResult,
        clustering: ClusteringResult,
        agents: list[bool],
        rotation_m: FloatArray,
        translation_m: FloatArray,
    ) -> None:
        non_ground = ground.non_ground_m
        labels = np.asarray(clustering.labels)
        agent_of_cluster = np.array([*agents, False])  # label -1 (no cluster) → index -1: False
        exclude = agent_of_cluster[labels] if labels.size else np.zeros(0, dtype=bool)
        origin = rotation_m @ self.sensor_base_m + translation_m
        self.static_map.insert(
            non_ground @ rotation_m.T + translation_m,
            origin,
            stamp_s,
            exclude=exclude,
            free_points_m=ground.ground_m @ rotation_m.T + translation_m,
        )
