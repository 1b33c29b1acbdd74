"""The whole perception pipeline on ray-cast rotations: people become classed agent tracks,
a fence becomes static map, never a track the planners see."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.camera import CameraCalibration
from drivers.vlp16_codec import Extrinsic, Vlp16Decoder, records_from_payloads
from drivers.vlp16_device import Vlp16DeviceModel
from perception.pipeline import PerceptionPipeline
from swagbot_hw.config import load_config
from swagbot_hw.messages import Detection, Detections, ObjectClass, PointBatch, Pose
from swagbot_hw.sim.camera_render import render
from swagbot_hw.sim.raycast import Pose as WorldPose
from swagbot_hw.sim.raycast import WorldCaster
from swagbot_hw.sim.terrain import Fence, Heightmap, TerrainMap

from ..conftest import CONFIG_DIR

CONFIG = load_config(CONFIG_DIR / "bench.toml")
EXTRINSIC = CONFIG.lidar.extrinsic
MOUNT = Extrinsic(x_m=EXTRINSIC.x_m, y_m=EXTRINSIC.y_m, z_m=EXTRINSIC.z_m)
CALIBRATION = CameraCalibration.from_settings(CONFIG.camera)
#: People (x, y, radius, height) ahead of the robot, inside the camera's view, 5–9 m away.
PEOPLE = np.array([[6.0, 1.0, 0.25, 1.75], [8.0, -1.5, 0.25, 1.7], [5.0, -0.2, 0.25, 1.6]])
#: A fence 12 m long, 3 m to the robot's left: clustered, but no agent.
FENCE = Fence(((-4.0, 3.25), (8.0, 3.25)), height_m=1.2)
PERIOD_S = 0.1


def rotation(caster: WorldCaster, stamp_s: float) -> PointBatch:
    """One 10 Hz rotation of the emulated VLP-16, decoded by our driver (base frame)."""
    model = Vlp16DeviceModel(caster, extrinsic=MOUNT)
    payloads: list[bytes] = []
    for _ in range(19):  # 76 packets
        payloads.extend(model.next_data_packets(4, 0.0))
    points = Vlp16Decoder(MOUNT).decode(records_from_payloads(payloads)).points
    return PointBatch(stamp_s, points)


def to_local(xy_m: np.ndarray, pose: Pose) -> np.ndarray:
    """Robot-frame (x, y) rows into the local frame (the world's, here)."""
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    return xy_m @ np.array([[c, s], [-s, c]]) + [pose.x_m, pose.y_m]


def run(pose: Pose, with_camera: bool, rotations: int = 8) -> PerceptionPipeline:
    world_pose = WorldPose(pose.x_m, pose.y_m, 0.0, 0.0, 0.0, pose.yaw_rad)
    fence = Fence(tuple(map(tuple, to_local(np.array(FENCE.vertices_m), pose))), FENCE.height_m)
    world = TerrainMap(Heightmap.plane((120.0, 120.0), 1.0), fences=(fence,))
    people = PEOPLE.copy()
    people[:, :2] = to_local(PEOPLE[:, :2], pose)
    caster = WorldCaster(world, pose=world_pose, agents=people)
    frame = render(world_pose, people, CONFIG.camera)
    detections = [Detection(box.box_px, ObjectClass.PERSON, 0.9) for box in frame.boxes]
    pipeline = PerceptionPipeline(CONFIG.perception, (MOUNT.x_m, MOUNT.y_m, MOUNT.z_m), CALIBRATION)
    for index in range(rotations):
        stamp = 10.0 + index * PERIOD_S
        output = pipeline.process(
            rotation(caster, stamp),
            pose,
            Detections(stamp - 0.05, tuple(detections)) if with_camera else None,
        )
        assert output.tracking.ok
        assert output.fused_with_camera is with_camera
    return pipeline


@pytest.mark.parametrize("yaw_deg", [0.0, 40.0])
def test_people_are_person_tracks_in_local_and_the_fence_is_static_map(yaw_deg: float) -> None:
    yaw = math.radians(yaw_deg)
    pose = Pose(0.0, 12.0, -7.0, 0.0, 0.0, 0.0, yaw)
    pipeline = run(pose, with_camera=True)
    tracks = pipeline.tracks_message(10.7).tracks
    people_local = to_local(PEOPLE[:, :2], pose)
    assert len(tracks) == len(PEOPLE)
    for person in people_local:
        nearest = min(tracks, key=lambda t: math.dist(t.position_m[:2], person))
        # The cluster's centroid is on the side the LiDAR sees: within the person's radius.
        assert math.dist(nearest.position_m[:2], person) < 0.35
        assert nearest.object_class is ObjectClass.PERSON
        assert math.hypot(*nearest.velocity_mps[:2]) < 0.3  # they stand still
    grid = pipeline.occupancy((pose.x_m, pose.y_m), CONFIG.robot.body_radius_m)
    fence_local = to_local(np.array(FENCE.vertices_m), pose)
    along = np.linspace(0.1, 0.9, 9)[:, None]
    fence_points = fence_local[0] + along * (fence_local[1] - fence_local[0])
    assert grid.is_occupied(fence_points[:, 0], fence_points[:, 1], dilated=False).sum() >= 7
    # The people are agents, not static obstacles: their own cells stay free.
    assert not grid.is_occupied(people_local[:, 0], people_local[:, 1], dilated=False).any()


def test_without_a_camera_the_people_are_unknown_agents_and_the_fence_still_no_track() -> None:
    pipeline = run(Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), with_camera=False)
    tracks = pipeline.tracks_message(10.7).tracks
    assert len(tracks) == len(PEOPLE)
    assert {t.object_class for t in tracks} == {ObjectClass.UNKNOWN}
    assert all(abs(t.position_m[1] - 3.25) > 1.0 for t in tracks)  # none on the fence line


def test_a_stale_camera_frame_is_not_fused() -> None:
    pose = Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    world = TerrainMap(Heightmap.plane((120.0, 120.0), 1.0))
    caster = WorldCaster(world, pose=WorldPose(), agents=PEOPLE)
    pipeline = PerceptionPipeline(CONFIG.perception, (0.0, 0.0, MOUNT.z_m), CALIBRATION)
    stale = Detections(9.0, ())
    output = pipeline.process(rotation(caster, 10.0), pose, stale)
    assert not output.fused_with_camera
    assert set(output.timings_ms) == {
        "ground", "clustering", "fusion", "tracking", "static_map", "total",
    }  # fmt: skip
