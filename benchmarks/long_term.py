"""Long-term planner figures on this machine (issue 10, `docs/planning.md`).

1. Roadmap build for a 2 ha `generate_pasture()` field at the config's defaults (r_conn 4 m,
   600 nodes per 100 m²) with 12 goals: wall and CPU time per stage, nodes, edges, edges per
   node, share of nodes in the largest strongly connected component, peak memory, file size.
   Goal: ≤ 30 s.
2. Tour for the 12 goals once the roadmap holds them (`LongTermPlanner.plan` from a start
   pose: start node, Dijkstra goal graph, ATSP, path), median of repeats, by stage.
   Goal: ≤ 0.1 s.
3. The energy-optimal tour against the shortest-distance tour through the same goals, side
   by side (energy kJ, length m, time, ratio), on that pasture (≤ 6°, relief ≤ 5 m, the
   paper's fields) and on a steeper 1 ha field (≤ 12°, relief ≤ 8 m).
4. A mission whose 12 goals the roadmap lacks (goals added, whole query), and a replan
   after a fence across 70 % of the field (pruned counts and time, the new query).

    .venv/bin/python benchmarks/long_term.py [--repeats 5] [--seed 0] [--no-steep]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import connected_components

from planning.long_term import LongTermPlanner, Plan
from swagbot_hw.config.model import SwagbotConfig
from swagbot_hw.sim.terrain import Fence, PastureSpec, TerrainMap, generate_pasture


def spread_goals(
    planner: LongTermPlanner, count: int, spacing_m: float, rng: np.random.Generator
) -> np.ndarray:
    """`count` goals uniform over the standable area, at least `spacing_m` apart.

    Raises:
        RuntimeError: the field is too small for that many goals that far apart.
    """
    x0, x1, y0, y1 = planner.terrain.standable_extent_m(margin_m=2.0)
    goals: list[tuple[float, float]] = []
    for _ in range(100_000):
        if len(goals) == count:
            break
        point = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        if all(math.dist(point, other) >= spacing_m for other in goals):
            goals.append(point)
    else:
        raise RuntimeError(f"no room for {count} goals {spacing_m} m apart")
    return np.array(goals)


def describe_build(planner: LongTermPlanner, wall_s: float, cpu_s: float) -> None:
    roadmap = planner.roadmap
    report = roadmap.report
    assert report is not None
    graph = roadmap.csr("energy_j")
    _, labels = connected_components(graph, directed=True, connection="strong")
    largest = np.bincount(labels).max() / roadmap.n_nodes
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "roadmap.npz"
        roadmap.save(path)
        size_mb = path.stat().st_size / 1e6
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    stages = ", ".join(f"{name} {value:.2f}" for name, value in report.timings_s.items())
    print(f"  build: {wall_s:.2f} s wall, {cpu_s:.2f} s CPU (goal ≤ 30 s); stages (s): {stages}")
    print(
        f"  nodes {roadmap.n_nodes} ({report.sampling.kept} sampled, {report.goal_nodes} goal "
        f"nodes), candidate pairs {report.edges.candidate_pairs}, fitted {report.edges.fitted}, "
        f"edges {roadmap.n_edges} ({roadmap.n_edges / roadmap.n_nodes:.2f} per node), "
        f"largest strongly connected component {largest:.1%}"
    )
    print(f"  peak memory {peak_mb:.0f} MB, roadmap file {size_mb:.1f} MB")


def time_tours(
    planner: LongTermPlanner, start: tuple[float, float, float], goals: np.ndarray, repeats: int
) -> Plan:
    plans = [planner.plan(start, goals) for _ in range(repeats)]
    stages = [name for name in plans[0].timings_s if name != "total_s"]
    median = {
        name: statistics.median(p.timings_s[name] for p in plans) for name in [*stages, "total_s"]
    }
    detail = ", ".join(f"{name} {1e3 * median[name]:.1f}" for name in stages)
    print(
        f"  tour of {goals.shape[0]} goals: {1e3 * median['total_s']:.1f} ms median of {repeats} "
        f"(goal ≤ 100 ms); by stage (ms): {detail}; solver {plans[0].solver}"
    )
    return plans[-1]


def compare(planner: LongTermPlanner, start: tuple[float, float, float], goals: np.ndarray) -> None:
    energy = planner.plan(start, goals, weight="energy_j")
    shortest = planner.plan(start, goals, weight="length_m")
    print("  tour             energy_kJ   length_m    time_s   order")
    for name, plan in (("energy-optimal", energy), ("shortest", shortest)):
        print(
            f"  {name:<15} {plan.energy_j / 1e3:>10.1f} {plan.length_m:>10.1f} "
            f"{plan.time_s:>9.0f}   {list(plan.order)}"
        )
    print(
        f"  energy-optimal / shortest: energy {energy.energy_j / shortest.energy_j:.4f}, "
        f"length {energy.length_m / shortest.length_m:.4f} "
        f"(saves {(shortest.energy_j - energy.energy_j) / 1e3:.1f} kJ, "
        f"{1 - energy.energy_j / shortest.energy_j:.2%})"
    )


def field(
    name: str,
    spec: PastureSpec,
    config: SwagbotConfig,
    goals_count: int,
    repeats: int,
    seed: int,
) -> None:
    heightmap = generate_pasture(spec)
    x0, x1, y0, y1 = heightmap.extent_m
    print(
        f"{name}: {(x1 - x0) * (y1 - y0) / 1e4:.2f} ha, relief {heightmap.relief_m:.2f} m, "
        f"steepest {math.degrees(heightmap.max_slope_rad):.2f}°, seed {spec.seed}"
    )
    planner = LongTermPlanner(TerrainMap(heightmap), config)
    goals = spread_goals(planner, goals_count, 20.0, np.random.default_rng(seed))
    wall, cpu = time.perf_counter(), time.process_time()
    planner.build(goals)
    describe_build(planner, time.perf_counter() - wall, time.process_time() - cpu)
    sx0, _, sy0, _ = planner.terrain.standable_extent_m(margin_m=2.0)
    start = (sx0 + 3.0, sy0 + 3.0, math.pi / 4)
    time_tours(planner, start, goals, repeats)
    compare(planner, start, goals)
    other = spread_goals(planner, goals_count, 20.0, np.random.default_rng(seed + 1))
    fresh = LongTermPlanner(planner.terrain_map, config, planner.roadmap)
    plan = fresh.plan(start, other)
    print(
        f"  {goals_count} goals not in the roadmap: added in "
        f"{1e3 * plan.timings_s['add_goals_s']:.0f} ms, whole query "
        f"{1e3 * plan.timings_s['total_s']:.0f} ms"
    )
    x0, x1, y0, y1 = heightmap.extent_m
    middle = (x0 + x1) / 2.0
    fence = Fence(((middle, y0 + 0.3 * (y1 - y0)), (middle, y1)))
    clear = other[np.abs(other[:, 0] - middle) > 5.0]  # goals the fence leaves standable
    replan = fresh.replan([fence], start, clear)
    print(
        f"  replan after a {0.7 * (y1 - y0):.0f} m fence: {replan.nodes_removed} nodes and "
        f"{replan.edges_removed} edges pruned in {replan.prune_time_s:.2f} s, new plan in "
        f"{1e3 * replan.plan.timings_s['total_s']:.0f} ms "
        f"through the {clear.shape[0]} goals off the fence line"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--goals", type=int, default=12)
    parser.add_argument("--no-steep", action="store_true", help="skip the steeper 1 ha field")
    args = parser.parse_args()
    config = SwagbotConfig()
    roadmap = config.planning.roadmap
    print(
        f"{platform.python_implementation()} {platform.python_version()} on {platform.machine()}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; r_conn "
        f"{roadmap.connection_radius_m:g} m, {roadmap.samples_per_100_m2:g} nodes per 100 m², "
        f"{roadmap.goal_headings_count} headings per goal, descent energy recovered: "
        f"{config.planning.long_term.recover_descent_energy}"
    )
    field("2 ha pasture", PastureSpec(seed=args.seed), config, args.goals, args.repeats, args.seed)
    if not args.no_steep:
        side = 100.0
        spec = PastureSpec(
            size_x_m=side, size_y_m=side, max_relief_m=8.0, max_slope_deg=12.0, seed=args.seed
        )
        field("steeper 1 ha field", spec, config, args.goals, args.repeats, args.seed)


if __name__ == "__main__":
    main()
