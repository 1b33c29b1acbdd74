"""Perception per LiDAR rotation, by stage, and the 2D detector per camera frame, one core.

A ray-cast rotation of the emulated VLP-16 (decoded by our driver) over the generated 2 ha
pasture with `--agents` people 3–20 m around the robot, who walk between rotations; the
pipeline (`perception/pipeline.py`) runs `--rotations` rotations and reports each stage's
median and p90 (ms): ground, clustering, fusion (without a camera frame: the size gates),
tracking, static map, and the total (goal: ground + clustering + tracking ≤ 30 ms). Then
the configured detector on the bench camera's rendered frame (640 × 512, the same people),
at the configured and at half resolution.

`--enclosed` adds a 5 m wall all round at 25 m: every ray returns (28,800 points, a full
rotation, the issue's figure); on open pasture the upper lasers see sky (≈ 16k points).

    .venv/bin/python benchmarks/perception_pipeline.py [--rotations 30] [--agents 40] [--seed 0]
        [--enclosed]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

from drivers.vlp16_codec import Extrinsic, Vlp16Decoder, records_from_payloads
from drivers.vlp16_device import Vlp16DeviceModel
from perception.detection import detector_from_settings
from perception.pipeline import PerceptionPipeline
from swagbot_hw.cli import default_config
from swagbot_hw.config import load_config
from swagbot_hw.messages import PointBatch, Pose
from swagbot_hw.sim.camera_render import render
from swagbot_hw.sim.raycast import Pose as WorldPose
from swagbot_hw.sim.raycast import WorldCaster
from swagbot_hw.sim.terrain import Fence, PastureSpec, TerrainMap, generate_pasture

STAGES = ("ground", "clustering", "fusion", "tracking", "static_map", "total")


def quantile(values: list[float], q: float) -> float:
    return float(np.quantile(np.array(values), q))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rotations", type=int, default=30, help="rotations to time")
    parser.add_argument("--agents", type=int, default=40, help="people around the robot")
    parser.add_argument("--seed", type=int, default=0, help="pasture and crowd seed")
    parser.add_argument(
        "--enclosed", action="store_true", help="a wall all round at 25 m: every ray returns"
    )
    args = parser.parse_args(argv)
    config = load_config(default_config("bench.toml"))
    extrinsic = config.lidar.extrinsic
    mount = Extrinsic(x_m=extrinsic.x_m, y_m=extrinsic.y_m, z_m=extrinsic.z_m)
    heightmap = generate_pasture(PastureSpec(seed=args.seed))
    rng = np.random.default_rng(args.seed)
    ground_z = float(heightmap.height_at(0.0, 0.0))
    world_pose = WorldPose(0.0, 0.0, ground_z)
    pose = Pose(0.0, 0.0, 0.0, ground_z, 0.0, 0.0, 0.0)
    ranges = rng.uniform(3.0, 20.0, args.agents)
    bearings = rng.uniform(-np.pi, np.pi, args.agents)
    people = np.column_stack(
        [
            ranges * np.cos(bearings),
            ranges * np.sin(bearings),
            np.full(args.agents, 0.25),
            rng.uniform(1.5, 1.9, args.agents),
        ]
    )
    velocity = rng.normal(0.0, 0.8, (args.agents, 2))
    fences: tuple[Fence, ...] = ()
    if args.enclosed:
        corners = [(25.0 * np.cos(a), 25.0 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 65)]
        fences = (Fence(tuple((float(x), float(y)) for x, y in corners), height_m=5.0),)
    pipeline = PerceptionPipeline(config.perception, (mount.x_m, mount.y_m, mount.z_m))
    times: dict[str, list[float]] = {stage: [] for stage in STAGES}
    points_counts: list[int] = []
    clusters_counts: list[int] = []
    for index in range(args.rotations + 3):
        people[:, :2] += velocity * 0.1
        caster = WorldCaster(TerrainMap(heightmap, fences=fences), pose=world_pose, agents=people)
        model = Vlp16DeviceModel(caster, extrinsic=mount)
        payloads: list[bytes] = []
        for _ in range(19):  # 76 packets: one rotation
            payloads.extend(model.next_data_packets(4, 0.0))
        points = Vlp16Decoder(mount).decode(records_from_payloads(payloads)).points
        output = pipeline.process(PointBatch(10.0 + 0.1 * index, points), pose)
        if index < 3:  # warm-up: caches, first allocations, the tracks' birth
            continue
        for stage in STAGES:
            times[stage].append(output.timings_ms[stage])
        points_counts.append(len(points))
        clusters_counts.append(len(output.clustering.clusters))

    print(
        f"# perception: {args.rotations} rotations, pasture seed {args.seed}, {args.agents} "
        f"people; points per rotation {statistics.median(points_counts):,.0f}, clusters "
        f"{statistics.median(clusters_counts):.0f}, confirmed agent tracks "
        f"{len(pipeline.tracks_message(0.0).tracks)}"
    )
    print(
        f"# Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    print()
    print("| stage | median ms | p90 ms |")
    print("|---|---|---|")
    for stage in STAGES:
        print(
            f"| {stage} | {statistics.median(times[stage]):.1f} | "
            f"{quantile(times[stage], 0.9):.1f} |"
        )
    core = [
        g + c + t
        for g, c, t in zip(times["ground"], times["clustering"], times["tracking"], strict=True)
    ]
    print(f"| ground + clustering + tracking | {statistics.median(core):.1f} | "
          f"{quantile(core, 0.9):.1f} |")  # fmt: skip

    frame = render(world_pose, people, config.camera, heightmap)
    print()
    print(
        f"| detector ({config.perception.detection.backend}) | frame px | median ms | detections |"
    )
    print("|---|---|---|---|")
    detector = detector_from_settings(config.perception.detection)
    image = frame.image_rgb
    for label, picture in (("configured", image), ("half resolution", image[::2, ::2].copy())):
        elapsed: list[float] = []
        found = 0
        for sequence in range(10):
            start = time.perf_counter()
            detections = detector.detect(picture, 0.0, sequence)
            elapsed.append((time.perf_counter() - start) * 1e3)
            found = len(detections.detections)
        height, width = picture.shape[:2]
        print(f"| {label} | {width}×{height} | {statistics.median(elapsed):.1f} | {found} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
