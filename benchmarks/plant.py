"""Plant: how fast the simulated world ray-casts VLP-16 packets, on one core.

The plant must keep up with the device in real time: 754 packets/s single return, 384 rays
each (≈ 290k rays/s). Each case drives `Vlp16DeviceModel` as the bench plant does (rays cast
`CAST_AHEAD_PACKETS` packets at a time, 10 Hz, sensor 1 m above the base) and reports

- **cast**: packets/s of the ray caster alone (time spent inside its calls), and rays/s;
- **model**: packets/s of whole data packets (rays, cast, encode), what the emulator needs;
- **× static**: the cast rate over that of `StaticScene` (the bench's flat stand-in world,
  two boxes and two posts) measured in the same repetition, so load on the machine cancels.

Cases: `StaticScene` (baseline); `WorldCaster` on flat terrain only; on a generated 2 ha
pasture; on that pasture with 20 obstacles (posts, trees, sheds, troughs, fences) and 50
agents around the robot. The robot's pose changes every batch among 8 poses spread over the
field (on the terrain, tilted with it). Each repetition runs every case in turn; the table
shows medians (min–max) over `--repetitions`.

    .venv/bin/python benchmarks/plant.py [--repetitions N] [--packets N] [--seed S]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.vlp16_codec import POINTS_PER_PACKET, SINGLE_PACKET_PERIOD_US, Extrinsic
from drivers.vlp16_device import RayCaster, Vlp16DeviceModel, default_static_scene
from swagbot_hw.bench.lidar_plant import CAST_AHEAD_PACKETS
from swagbot_hw.sim.raycast import Pose, WorldCaster
from swagbot_hw.sim.terrain import (
    BoxObstacle,
    CylinderObstacle,
    Fence,
    Heightmap,
    PastureSpec,
    TerrainMap,
    generate_pasture,
)

REAL_TIME_HZ = 1e6 / SINGLE_PACKET_PERIOD_US
MOUNT = Extrinsic(z_m=1.0)
POSES = 8


class TimedCaster:
    """A ray caster that adds up the time spent inside another."""

    def __init__(self, caster: RayCaster) -> None:
        self.caster = caster
        self.seconds = 0.0

    def __call__(
        self, stamp_s: float, origins: npt.NDArray[np.float64], directions: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        start = time.perf_counter()
        result = self.caster(stamp_s, origins, directions)
        self.seconds += time.perf_counter() - start
        return result


@dataclass
class Case:
    """One benchmark case: a caster and the poses to cycle through (None: it has no pose)."""

    name: str
    caster: RayCaster
    poses: list[Pose] | None


def field_poses(heightmap: Heightmap, seed: int) -> list[Pose]:
    """Poses standing on the terrain at random places of the field's middle 80 %."""
    rng = np.random.default_rng(seed)
    x_min, x_max, y_min, y_max = heightmap.extent_m
    poses = []
    for _ in range(POSES):
        x = float(rng.uniform(0.8 * x_min, 0.8 * x_max))
        y = float(rng.uniform(0.8 * y_min, 0.8 * y_max))
        poses.append(Pose.on_terrain(heightmap, x, y, float(rng.uniform(-math.pi, math.pi))))
    return poses


def farm_obstacles(
    rng: np.random.Generator, around: list[Pose]
) -> tuple[tuple[CylinderObstacle, ...], tuple[BoxObstacle, ...], tuple[Fence, ...]]:
    """20 obstacles scattered within 30 m of the poses: 8 posts, 4 trees, 3 sheds,
    3 troughs and 2 fences."""

    def near() -> tuple[float, float]:
        pose = around[int(rng.integers(len(around)))]
        distance, bearing = rng.uniform(3.0, 30.0), rng.uniform(-math.pi, math.pi)
        return pose.x_m + distance * math.cos(bearing), pose.y_m + distance * math.sin(bearing)

    posts = [CylinderObstacle(*near(), 0.08, 1.3) for _ in range(8)]
    trees = [CylinderObstacle(*near(), 0.4, 6.0) for _ in range(4)]
    sheds = [BoxObstacle(*near(), 6.0, 4.0, 3.0, float(rng.uniform(0, math.pi))) for _ in range(3)]
    troughs = [
        BoxObstacle(*near(), 2.5, 0.6, 0.7, float(rng.uniform(0, math.pi))) for _ in range(3)
    ]
    fences = []
    for _ in range(2):
        x, y = near()
        heading = rng.uniform(-math.pi, math.pi)
        fences.append(Fence(((x, y), (x + 40 * math.cos(heading), y + 40 * math.sin(heading)))))
    return (*posts, *trees), (*sheds, *troughs), tuple(fences)


def crowd(rng: np.random.Generator, around: list[Pose]) -> npt.NDArray[np.float64]:
    """50 people or sheep (x, y, radius, height), 1–25 m from the first pose."""
    centre = around[0]
    distance = rng.uniform(1.5, 25.0, 50)
    bearing = rng.uniform(-math.pi, math.pi, 50)
    return np.stack(
        [
            centre.x_m + distance * np.cos(bearing),
            centre.y_m + distance * np.sin(bearing),
            rng.uniform(0.25, 0.45, 50),
            rng.uniform(0.8, 1.8, 50),
        ],
        axis=1,
    )


def make_cases(seed: int) -> list[Case]:
    """The four cases, built once (terrain generation is not timed)."""
    flat = Heightmap.plane((141.42, 141.42), 0.5)
    pasture = generate_pasture(PastureSpec(seed=seed))
    poses = field_poses(pasture, seed)
    rng = np.random.default_rng(seed + 1)
    cylinders, boxes, fences = farm_obstacles(rng, poses)
    agents = crowd(rng, poses)
    # With the crowd around the first pose only, every batch of that case is cast there.
    crowded = [poses[0]] * POSES
    farm = TerrainMap(pasture, cylinders=cylinders, boxes=boxes, fences=fences)
    return [
        Case("StaticScene (baseline)", default_static_scene(), None),
        Case("flat terrain", WorldCaster(TerrainMap(flat)), field_poses(flat, seed)),
        Case("pasture (2 ha)", WorldCaster(TerrainMap(pasture)), poses),
        Case("pasture + 20 obstacles + 50 agents", WorldCaster(farm, agents=agents), crowded),
    ]


def run_case(case: Case, packets: int) -> tuple[float, float]:
    """(cast packets/s, model packets/s) over `packets` packets."""
    timed = TimedCaster(case.caster)
    model = Vlp16DeviceModel(timed, extrinsic=MOUNT)
    batches = math.ceil(packets / CAST_AHEAD_PACKETS)
    set_pose: Callable[[Pose], None] | None = (
        case.caster.set_pose if isinstance(case.caster, WorldCaster) else None
    )
    start = time.perf_counter()
    for batch in range(batches):
        if set_pose is not None and case.poses is not None:
            set_pose(case.poses[batch * POSES // batches])
        model.next_data_packets(CAST_AHEAD_PACKETS, 0.0)
    total_s = time.perf_counter() - start
    produced = batches * CAST_AHEAD_PACKETS
    return produced / timed.seconds, produced / total_s


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):,.0f} ({min(values):,.0f}–{max(values):,.0f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repetitions", type=int, default=5, help="runs of every case")
    parser.add_argument("--packets", type=int, default=760, help="packets per case and run")
    parser.add_argument("--seed", type=int, default=1, help="pasture, poses and crowd seed")
    args = parser.parse_args(argv)
    cases = make_cases(args.seed)
    for case in cases:  # warm up (caches, first-call allocations)
        run_case(case, 4 * CAST_AHEAD_PACKETS)
    cast: dict[str, list[float]] = {case.name: [] for case in cases}
    whole: dict[str, list[float]] = {case.name: [] for case in cases}
    ratio: dict[str, list[float]] = {case.name: [] for case in cases}
    for _ in range(args.repetitions):
        baseline = None
        for case in cases:
            cast_hz, model_hz = run_case(case, args.packets)
            baseline = cast_hz if baseline is None else baseline
            cast[case.name].append(cast_hz)
            whole[case.name].append(model_hz)
            ratio[case.name].append(cast_hz / baseline)
    print(
        f"# plant ray casting: {args.packets} packets × {args.repetitions} runs per case, "
        f"{CAST_AHEAD_PACKETS} packets per cast, one thread"
    )
    print(
        f"# Python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    print(
        f"# real time: {REAL_TIME_HZ:.1f} packets/s = "
        f"{REAL_TIME_HZ * POINTS_PER_PACKET:,.0f} rays/s"
    )
    print()
    print(
        "| case | cast packets/s | cast rays/s (median) | model packets/s | × static "
        "| × real time |"
    )
    print("|---|---|---|---|---|---|")
    for case in cases:
        median_cast = statistics.median(cast[case.name])
        print(
            f"| {case.name} | {spread(cast[case.name])} | "
            f"{median_cast * POINTS_PER_PACKET:,.0f} | {spread(whole[case.name])} | "
            f"{statistics.median(ratio[case.name]):.2f} | "
            f"{statistics.median(whole[case.name]) / REAL_TIME_HZ:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
