"""The perception and detector tasks between the topics: which pose and which frame go with a
rotation, what is published when, and what a failing detector does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.camera import CameraFrame
from perception.detection import Detector
from perception.ground import StampedGroundModel
from swagbot_hw.errors import DriverIOError
from swagbot_hw.messages import Detections, PointBatch, Pose, Tracks
from swagbot_hw.perception_task import DetectorTask, PerceptionTask
from swagbot_hw.runtime.health import HealthRegistry
from swagbot_hw.runtime.topics import QueueTopic, TopicBus
from swagbot_hw.sim.raycast import Pose as WorldPose
from swagbot_hw.sim.raycast import WorldCaster
from swagbot_hw.sim.terrain import Heightmap, TerrainMap

from .test_pipeline import CALIBRATION, CONFIG, PEOPLE, rotation, to_local

POSE = Pose(0.0, 12.0, -7.0, 0.0, 0.0, 0.0, math.radians(30.0))


class Clock:
    def __init__(self) -> None:
        self.now_s = 10.0

    def __call__(self) -> float:
        return self.now_s


def make_task(
    *, localised: bool = True, with_detections: bool = False
) -> tuple[PerceptionTask, TopicBus, QueueTopic[Detections] | None]:
    clock = Clock()
    bus = TopicBus(clock)
    health = HealthRegistry(3.0, 0.5, clock)
    rotations = bus.declare("lidar_rotations", PointBatch, 10.0, queue=True)
    assert isinstance(rotations, QueueTopic)
    if localised:
        bus.declare("pose", Pose, 50.0)
    detections = (
        bus.declare("detections", Detections, 10.0, queue=True) if with_detections else None
    )
    assert detections is None or isinstance(detections, QueueTopic)
    task = PerceptionTask(
        CONFIG,
        bus,
        health,
        rotations,
        detections=detections,
        calibration=CALIBRATION if with_detections else None,
        localised=localised,
    )
    return task, bus, detections


@pytest.fixture(scope="module")
def rotations() -> list[PointBatch]:
    world_pose = WorldPose(POSE.x_m, POSE.y_m, 0.0, 0.0, 0.0, POSE.yaw_rad)
    people = PEOPLE.copy()
    people[:, :2] = to_local(PEOPLE[:, :2], POSE)
    caster = WorldCaster(
        TerrainMap(Heightmap.plane((120.0, 120.0), 1.0)), pose=world_pose, agents=people
    )
    return [rotation(caster, 10.0 + 0.1 * index) for index in range(10)]


def test_tracks_at_5_hz_in_local_and_the_samples_in_base(rotations: list[PointBatch]) -> None:
    task, bus, _ = make_task()
    task.keep_samples = True
    pose_topic = bus.get("pose", Pose)
    published: list[Tracks] = []
    models: list[StampedGroundModel] = []
    for batch in rotations:
        pose_topic.publish(Pose(batch.stamp_s - 0.01, *_pose_values(POSE)))
        tracks = task.step(batch)
        model = task.ground_model.latest()
        assert model is not None
        models.append(model)
        if tracks is not None:
            published.append(tracks)
    # Every rotation gives the fail-safe its ground model, stamped with the rotation.
    assert [m.stamp_s for m in models] == [b.stamp_s for b in rotations]
    # 10 rotations at 10 Hz: tracks on every other one.
    assert len(published) == 5
    assert np.allclose(np.diff([t.stamp_s for t in published]), 0.2)
    last = published[-1]
    assert last.frame == "local" and len(last.tracks) == len(PEOPLE)
    expected_local = to_local(PEOPLE[:, :2], POSE)
    for track in last.tracks:
        assert np.min(np.hypot(*(expected_local - track.position_m[:2]).T)) < 0.4
    assert task.occupancy.latest() is not None
    # The evaluation's samples are the same tracks, seen from the robot.
    stamp_s, xy = task.samples[-1]
    assert stamp_s == last.stamp_s
    for x, y in xy:
        assert np.min(np.hypot(PEOPLE[:, 0] - x, PEOPLE[:, 1] - y)) < 0.4
    report = task.report(10.0)
    assert report["rotations"] == 10 and report["tracks_published"] == 5
    # config/bench.toml runs the whole pipeline at 5 Hz: the other rotations, ground only.
    assert CONFIG.loops.perception.rate_hz == 5.0
    assert report["ground_only_rotations"] == 5 and task.pipeline.rotations == 5
    assert report["detection_samples"][-1][0] == pytest.approx(last.stamp_s - 10.0)
    assert report["stage_ms"]["total"]["p50"] > 0


def test_a_rotation_without_a_fresh_pose_gives_a_ground_model_and_no_tracks(
    rotations: list[PointBatch],
) -> None:
    task, bus, _ = make_task()
    bus.get("pose", Pose).publish(Pose(rotations[0].stamp_s - 1.0, *_pose_values(POSE)))
    assert task.step(rotations[0]) is None
    assert task.without_pose == 1
    model = task.ground_model.latest()
    assert model is not None and model.stamp_s == rotations[0].stamp_s
    assert task.tracks.latest() is None
    assert task.pipeline.rotations == 0  # neither tracked nor mapped


def test_without_localisation_it_tracks_in_base(rotations: list[PointBatch]) -> None:
    task, _, _ = make_task(localised=False)
    for batch in rotations[:5]:
        task.step(batch)
    tracks = task.tracks.latest()
    assert tracks is not None and tracks.frame == "base"
    assert len(tracks.tracks) == len(PEOPLE)
    for track in tracks.tracks:
        assert np.min(np.hypot(*(PEOPLE[:, :2] - track.position_m[:2]).T)) < 0.4


def test_the_detections_closest_in_time_go_with_the_rotation() -> None:
    task, _, detections = make_task(with_detections=True)
    assert detections is not None
    for stamp_s in (9.70, 9.95, 10.02, 10.30):
        detections.publish(Detections(stamp_s, ()))
    chosen = task._detections_for(10.0)
    assert chosen is not None and chosen.stamp_s == 10.02
    # Nothing within fusion.max_detection_age_s: no camera for this rotation.
    max_age_s = CONFIG.perception.fusion.max_detection_age_s
    assert task._detections_for(10.30 + max_age_s + 0.2) is None


class FailingOnOdd(Detector):
    def _candidates(self, image_rgb):  # type: ignore[no-untyped-def]
        raise AssertionError("not used")

    def detect(self, image_rgb, stamp_s, sequence):  # type: ignore[no-untyped-def]
        if sequence % 2:
            raise DriverIOError("network output has the wrong shape")
        return Detections(stamp_s, (), sequence)


def test_a_frame_the_detector_fails_on_is_counted_and_the_next_one_detected() -> None:
    bus = TopicBus(Clock())
    frames = bus.declare("camera_frames", CameraFrame, 10.0, queue=True)
    out = bus.declare("detections", Detections, 10.0)
    assert isinstance(frames, QueueTopic)
    task = DetectorTask(FailingOnOdd(CONFIG.perception.detection), frames, out)
    image = np.zeros((8, 8, 3), np.uint8)
    for sequence in range(4):
        task.step(CameraFrame(10.0 + sequence * 0.1, sequence, image))
    assert task.frames == 2 and task.failed_frames == 2
    latest = out.latest()
    assert latest is not None and latest.frame_sequence == 2
    assert task.report()["failed_frames"] == 2


def _pose_values(pose: Pose) -> tuple[float, ...]:
    return (pose.x_m, pose.y_m, pose.z_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
