"""The paper's perception evaluation (§4.2, Table 1) offline and deterministic: the robot
drives through an ORCA crowd, the emulated VLP-16's rotations go through the pipeline at the
true pose, and its published tracks are scored against the crowd's truth at 2 Hz.

The bench `crowd` scenario measures the same table in real time (its report's `perception`
section); this test holds the pipeline to the issue's bar without a machine's load in it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.vlp16_codec import Extrinsic, Vlp16Decoder, records_from_payloads
from drivers.vlp16_device import Vlp16DeviceModel
from perception.evaluation import Frame, PerceptionEvaluation, evaluate_perception
from perception.pipeline import PerceptionPipeline, base_to_local
from swagbot_hw.config import load_config
from swagbot_hw.messages import PointBatch, Pose
from swagbot_hw.sim.crowd import Crowd, FieldBounds, RobotBody
from swagbot_hw.sim.raycast import Pose as WorldPose
from swagbot_hw.sim.raycast import WorldCaster
from swagbot_hw.sim.terrain import Heightmap, TerrainMap

from ..conftest import CONFIG_DIR

CONFIG = load_config(CONFIG_DIR / "bench.toml")
ROBOT_RADIUS_M = CONFIG.robot.body_radius_m
SPEED_MPS = 0.6
CHUNKS_PER_ROTATION = 19  # of 4 packets: 76 packets, one 10 Hz rotation


def drive_through_crowd(seed: int, duration_s: float) -> PerceptionEvaluation:
    extrinsic = CONFIG.lidar.extrinsic
    mount = Extrinsic(x_m=extrinsic.x_m, y_m=extrinsic.y_m, z_m=extrinsic.z_m)
    crowd = Crowd(FieldBounds(4.0, -8.0, 24.0, 8.0), np.random.default_rng(seed), count=40)
    robot = {"x": 0.0}

    def agents(_stamp_s: float) -> np.ndarray:
        rows = np.empty((crowd.count, 4))
        rows[:, :2], rows[:, 2], rows[:, 3] = crowd.positions_m, crowd.radii_m, 1.7
        return rows

    caster = WorldCaster(
        TerrainMap(Heightmap.plane((120.0, 120.0), 1.0)),
        pose=lambda _t: WorldPose(robot["x"], 0.0, 0.0, 0.0, 0.0, 0.0),
        agents=agents,
    )
    device = Vlp16DeviceModel(caster, extrinsic=mount)
    decoder = Vlp16Decoder(mount)
    pipeline = PerceptionPipeline(CONFIG.perception, (mount.x_m, mount.y_m, mount.z_m))
    truth: list[Frame] = []
    detections: list[Frame] = []
    dt_s = 0.1 / CHUNKS_PER_ROTATION
    t_s = 0.0
    for index in range(round(duration_s * 10)):
        payloads: list[bytes] = []
        for _ in range(CHUNKS_PER_ROTATION):
            payloads.extend(device.next_data_packets(4, t_s))
            body = RobotBody((robot["x"], 0.0), (SPEED_MPS, 0.0), ROBOT_RADIUS_M)
            crowd.step(dt_s, robot=body, robot_visible=True)
            robot["x"] += SPEED_MPS * dt_s
            t_s += dt_s
        pose = Pose(t_s, robot["x"], 0.0, 0.0, 0.0, 0.0, 0.0)
        points = decoder.decode(records_from_payloads(payloads)).points
        pipeline.process(PointBatch(t_s, points), pose)
        if index % 5 == 4:  # truth at 2 Hz, as the paper labelled
            truth.append(Frame(t_s, crowd.positions_m - (robot["x"], 0.0)))
        if index % 2 == 1:  # tracks at 5 Hz, as the controller publishes them
            tracks = pipeline.tracks_message(t_s).tracks
            rotation, translation = base_to_local(pose)
            local = np.array([track.position_m for track in tracks]).reshape(-1, 3)
            detections.append(Frame(t_s, ((local - translation) @ rotation)[:, :2]))
    return evaluate_perception(truth, detections)


@pytest.fixture(scope="module")
def evaluation() -> PerceptionEvaluation:
    return drive_through_crowd(seed=3, duration_s=20.0)


def test_front_quadrant_within_4_m_meets_the_bar(evaluation: PerceptionEvaluation) -> None:
    near = evaluation.bin("front", "0-4")
    assert near.truth_count >= 20 and near.detection_count >= 40  # the robot met the crowd
    assert near.recall is not None and near.recall >= 0.95
    assert near.precision is not None and near.precision >= 0.95


def test_within_8_m_few_false_agents_anywhere_the_lidar_sees(
    evaluation: PerceptionEvaluation,
) -> None:
    for quadrant in ("front", "sides"):
        for range_label in ("0-4", "4-8"):
            cell = evaluation.bin(quadrant, range_label)
            if cell.detection_count >= 20:
                assert cell.precision is not None and cell.precision >= 0.95, (quadrant, cell)
            if cell.truth_count >= 20:
                # 40 people in 20 × 16 m: the nearer ones hide about a quarter of those 4–8 m
                # away for a while (seed 3 measured 0.76–0.87); a miss there is occlusion.
                assert cell.recall is not None and cell.recall >= 0.65, (quadrant, cell)


def test_far_agents_are_found_less_often(evaluation: PerceptionEvaluation) -> None:
    # Beyond 8 m the 2° ring spacing leaves fewer points on a person, and nearer agents
    # shadow farther ones: recall falls with range (the paper's Table 1 shows the same).
    near = evaluation.bin("front", "0-4").recall
    far = evaluation.bin("front", "8+").recall
    assert near is not None and far is not None
    assert far < near
    assert math.isfinite(far)
