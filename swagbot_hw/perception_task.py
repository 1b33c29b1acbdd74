"""The perception task and the detector task: the threads around `PerceptionPipeline`.

Topics (docs/perception.md, "In the controller"):

- in: `lidar_rotations` (every rotation, a queue of 2: a rotation the task had no time for is
  dropped and counted), `pose` (the localiser's, 50 Hz), `detections` (the detector task's);
- out: `ground_model` (every rotation, to the fail-safe), `tracks` and `occupancy` (at
  `perception.tracks_rate_hz`).

Which frame goes with which rotation: the detections whose frame stamp is closest to the
rotation's stamp, if within `perception.fusion.max_detection_age_s`; the detector runs in its
own thread, so a rotation never waits for the camera.

Which pose goes with a rotation: the latest pose, if within `perception.pose_max_age_s` of the
rotation's stamp (the pose topic runs at 50 Hz: at most 20 ms apart on a healthy controller).
Without one, the rotation still gives the fail-safe its ground model but is neither tracked
nor mapped: tracks in a frame the robot cannot place are worse than none. A controller with
no localisation at all (no GNSS, no IMU: a bench rig) tracks in `base`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from drivers.camera import CameraCalibration, CameraFrame
from perception.detection import Detector
from perception.ground import StampedGroundModel, segment_ground, xyz_of
from perception.pipeline import PerceptionPipeline, base_to_local
from perception.static_map import OccupancyGrid
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.errors import DriverIOError
from swagbot_hw.messages import Detections, PointBatch, Pose, Tracks
from swagbot_hw.runtime.health import HealthRegistry
from swagbot_hw.runtime.stats import RollingStats
from swagbot_hw.runtime.topics import QueueTopic, Topic, TopicBus

log = logging.getLogger(__name__)

#: Stages whose wall time the report gives (the pipeline's own laps).
STAGES = ("ground", "clustering", "fusion", "tracking", "static_map", "total")

#: Detection frames kept for pairing with rotations (≈ 0.8 s at 10 Hz).
_DETECTIONS_KEPT = 8

#: Samples kept for the bench's evaluation (5 Hz for 4 h); only with `keep_samples`.
_SAMPLES_KEPT = 72_000


class DetectorTask:
    """Runs the 2D detector on the newest camera frame, publishing `detections`."""

    def __init__(
        self,
        detector: Detector,
        frames: QueueTopic[CameraFrame],
        detections: Topic[Detections],
        max_rate_hz: float = math.inf,
    ) -> None:
        self.detector = detector
        self._min_period_s = 1.0 / max_rate_hz
        self._last_stamp_s = -math.inf
        self.skipped_frames = 0
        # One frame deep: a frame that waited behind a slow detection is already stale.
        self._frames = frames.subscribe("detector", maxlen=1)
        self.detections = detections
        self.exec_times = RollingStats(4096)
        self.frames = 0
        self.failed_frames = 0

    def run(self, stop: threading.Event) -> None:
        """The task body: until `stop`, detect on each frame that arrives."""
        while not stop.is_set():
            frame = self._frames.get(0.05)
            if frame is not None:
                self.step(frame)

    def step(self, frame: CameraFrame) -> Detections | None:
        """Detect on one frame and publish the result (None when the backend failed on it or
        the frame came sooner than `max_rate_hz` allows after the last one detected)."""
        # 5 % early still counts: a 10 Hz camera at 5 Hz keeps every other frame, not one in 3.
        if frame.stamp_s - self._last_stamp_s < 0.95 * self._min_period_s:
            self.skipped_frames += 1
            return None
        self._last_stamp_s = frame.stamp_s
        started = time.perf_counter()
        try:
            detections = self.detector.detect(frame.image, frame.stamp_s, frame.sequence)
        except (DriverIOError, ValueError) as error:
            self.failed_frames += 1
            log.warning("detector failed on frame %d: %s", frame.sequence, error)
            return None
        self.exec_times.add(time.perf_counter() - started)
        self.frames += 1
        self.detections.publish(detections)
        return detections

    def report(self) -> dict[str, Any]:
        """Frames detected, dropped (a newer one arrived first) and failed; time per frame."""
        return {
            "backend": type(self.detector).__name__,
            "frames": self.frames,
            "dropped_frames": self._frames.dropped,
            "skipped_frames": self.skipped_frames,
            "failed_frames": self.failed_frames,
            "exec_ms": summary_ms(self.exec_times),
        }


class PerceptionTask:
    """Feeds each LiDAR rotation through the pipeline and publishes its outputs."""

    def __init__(
        self,
        config: SwagbotConfig,
        bus: TopicBus,
        health: HealthRegistry,
        rotations: QueueTopic[PointBatch],
        *,
        detections: QueueTopic[Detections] | None = None,
        calibration: CameraCalibration | None = None,
        localised: bool = True,
    ) -> None:
        settings = config.perception
        self.settings = settings
        extrinsic = config.lidar.extrinsic
        self.pipeline = PerceptionPipeline(
            settings, (extrinsic.x_m, extrinsic.y_m, extrinsic.z_m), calibration
        )
        self.robot_radius_m = config.robot.body_radius_m
        self.budget_s = config.loops.perception.budget_ms / 1e3
        # Rotations sooner than the perception rate allows give the fail-safe its ground
        # model only (5 % early still counts: 10 Hz rotations at 5 Hz keep every other one).
        self._min_period_s = 0.95 / config.loops.perception.rate_hz
        self._last_full_s = -math.inf
        self._rotations = rotations.subscribe("perception", maxlen=2)
        self._detections = (
            detections.subscribe("perception", maxlen=_DETECTIONS_KEPT)
            if detections is not None
            else None
        )
        self._recent_detections: deque[Detections] = deque(maxlen=_DETECTIONS_KEPT)
        self._pose: Topic[Pose] | None = bus.get("pose", Pose) if localised else None
        rate_hz = min(settings.tracks_rate_hz, 10.0)
        self.ground_model = bus.declare("ground_model", StampedGroundModel, 10.0)
        self.tracks = bus.declare("tracks", Tracks, rate_hz)
        self.occupancy = bus.declare("occupancy", OccupancyGrid, rate_hz)
        health.add_topic(self.tracks, critical=False)
        self._output_period_s = 1.0 / settings.tracks_rate_hz
        self._next_output_s = -math.inf
        self.stage_times = {stage: RollingStats(4096) for stage in STAGES}
        self.rotations = 0
        self.without_pose = 0
        self.ground_only = 0
        self.budget_overruns = 0
        #: Set by the bench: keep the published tracks (base frame) for its evaluation.
        self.keep_samples = False
        self.samples: deque[tuple[float, list[list[float]]]] = deque(maxlen=_SAMPLES_KEPT)

    # --- the task body -----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """The task body: until `stop`, process each rotation as it arrives."""
        while not stop.is_set():
            rotation = self._rotations.get(0.05)
            if rotation is not None:
                self.step(rotation)

    def step(self, rotation: PointBatch) -> Tracks | None:
        """One rotation: ground model out at once, then clusters, fusion, tracks and map;
        returns the tracks when this rotation published them."""
        started = time.perf_counter()
        self.rotations += 1
        pose = self._pose_for(rotation.stamp_s)
        due = rotation.stamp_s - self._last_full_s >= self._min_period_s
        if pose is None or not due:
            if pose is None:
                self.without_pose += 1
            else:
                self.ground_only += 1
            ground = segment_ground(xyz_of(rotation), self.settings.ground)
            self.ground_model.publish(StampedGroundModel(rotation.stamp_s, ground.model))
            return None
        self._last_full_s = rotation.stamp_s
        output = self.pipeline.process(rotation, pose, self._detections_for(rotation.stamp_s))
        self.ground_model.publish(StampedGroundModel(rotation.stamp_s, output.ground.model))
        for stage in STAGES:
            if stage in output.timings_ms:
                self.stage_times[stage].add(output.timings_ms[stage] / 1e3)
        published = None
        if rotation.stamp_s >= self._next_output_s:
            # Half a rotation early counts: 10 Hz rotations give a steady 5 Hz, not 3.3 Hz.
            self._next_output_s = max(
                self._next_output_s + self._output_period_s,
                rotation.stamp_s + self._output_period_s - 0.05,
            )
            published = self._publish(rotation.stamp_s, pose)
        if time.perf_counter() - started > self.budget_s:
            self.budget_overruns += 1
        return published

    def _publish(self, stamp_s: float, pose: Pose) -> Tracks:
        tracks = self.pipeline.tracks_message(stamp_s)
        if self._pose is None:
            tracks = Tracks(tracks.stamp_s, tracks.tracks, frame="base")
        self.tracks.publish(tracks)
        self.occupancy.publish(self.pipeline.occupancy((pose.x_m, pose.y_m), self.robot_radius_m))
        if self.keep_samples:
            self.samples.append((stamp_s, _in_base(tracks, pose)))
        return tracks

    def _pose_for(self, stamp_s: float) -> Pose | None:
        if self._pose is None:
            return Pose(stamp_s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, frame="base")
        pose = self._pose.latest()
        if pose is None or abs(pose.stamp_s - stamp_s) > self.settings.pose_max_age_s:
            return None
        return pose

    def _detections_for(self, stamp_s: float) -> Detections | None:
        if self._detections is None:
            return None
        self._recent_detections.extend(self._detections.drain())
        if not self._recent_detections:
            return None
        closest = min(self._recent_detections, key=lambda d: abs(d.stamp_s - stamp_s))
        if abs(closest.stamp_s - stamp_s) > self.settings.fusion.max_detection_age_s:
            return None
        return closest

    # --- report ------------------------------------------------------------------------------

    def report(self, t0_s: float) -> dict[str, Any]:
        """The controller's `perception` section: counters, stage times and (bench) the
        published tracks in `base` with times relative to `t0_s`."""
        section: dict[str, Any] = {
            "rotations": self.rotations,
            "dropped_rotations": self._rotations.dropped,
            "rotations_without_pose": self.without_pose,
            "ground_only_rotations": self.ground_only,
            "fused_rotations": self.pipeline.fused_rotations,
            "budget_overruns": self.budget_overruns,
            "tracks_published": self.tracks.count,
            "stage_ms": {stage: summary_ms(stats) for stage, stats in self.stage_times.items()},
        }
        if self.keep_samples:
            section["detection_samples"] = [
                [round(stamp_s - t0_s, 4), xy] for stamp_s, xy in list(self.samples)
            ]
        return section


def summary_ms(stats: RollingStats) -> dict[str, float | None]:
    """p50, p99 and max (ms, 3 decimals), None where nothing was measured (valid JSON)."""
    return {
        key: round(value, 3) if math.isfinite(value) else None
        for key, value in stats.summary_ms().items()
    }


def _in_base(tracks: Tracks, pose: Pose) -> list[list[float]]:
    """The tracks' (x, y) in `base` at the pose they were made with (m, 3 decimals)."""
    if not tracks.tracks:
        return []
    rotation, translation = base_to_local(pose)
    local = np.array([track.position_m for track in tracks.tracks], dtype=np.float64)
    base = (local - translation) @ rotation  # R⁻¹ = Rᵀ: row vectors times R
    return [[round(float(x), 3), round(float(y), 3)] for x, y in base[:, :2]]
