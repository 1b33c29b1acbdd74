"""The circle-crossing comparison of the local planners (`swagbot_hw/sim/circle_crossing.py`).

    .venv/bin/python benchmarks/circle_crossing.py --seeds 100 --iterations 40
    .venv/bin/python benchmarks/circle_crossing.py --planners mcts_cv --seeds 20 --still
    .venv/bin/python benchmarks/circle_crossing.py --set planning.local.mcts.collision_margin_m=0.1

Per planner: episodes that reached the goal without a collision, collisions, time to the
goal, the smallest body-to-agent gap, and the time spent in dynamic mode. `--iterations N`
gives every MCTS decision N iterations on a frozen clock (the results do not depend on the
machine's load); `--budget-s` gives it the wall-clock budget instead. Agents react to the
robot (ORCA) unless `--still` (they walk on regardless, the harder case).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import time
from pathlib import Path

from planning.local.factory import PLANNER_NAMES, build_local_planner
from swagbot_hw.config import load_config
from swagbot_hw.sim.circle_crossing import CircleCrossing, run_crossing

CONFIG = Path(__file__).resolve().parent.parent / "config" / "bench.toml"


def _episode(
    job: tuple[str, int, int | None, float | None, bool, bool, tuple[str, ...]],
) -> dict[str, object]:
    name, seed, iterations, budget_s, reacting, failsafe, extra = job
    sets = [f"planning.local.mcts.max_iterations_count={iterations}"] if iterations else []
    sets += extra
    config = load_config(CONFIG, sets)
    clock = (lambda: 0.0) if iterations else time.perf_counter
    planner = build_local_planner(name, config, clock=clock)
    scenario = CircleCrossing(reacting=reacting, failsafe=failsafe)
    started = time.perf_counter()
    result = run_crossing(planner, config, seed, scenario, budget_s=budget_s or 10.0)
    summary = result.summary()
    summary["wall_s"] = time.perf_counter() - started
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planners", default="mcts_cv,potential_field,failsafe_only")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--budget-s", type=float, default=None)
    parser.add_argument("--still", action="store_true", help="agents do not react to the robot")
    parser.add_argument("--failsafe", action="store_true", help="include the fail-safe")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="a config override"
    )
    args = parser.parse_args()
    names = [n for n in args.planners.split(",") if n]
    for name in names:
        if name not in PLANNER_NAMES:
            parser.error(f"--planners: unknown {name!r} (known: {', '.join(PLANNER_NAMES)})")
    iterations = None if args.budget_s else args.iterations
    search = f"budget {args.budget_s} s" if args.budget_s else f"{iterations} iterations"
    print(
        f"circle crossing: {args.seeds} seeds, agents {'still' if args.still else 'reacting'}, "
        f"fail-safe {'on' if args.failsafe else 'off'}, MCTS {search}, {args.workers} workers"
        + (f", {' '.join(args.set)}" if args.set else "")
    )
    print(
        f"{'planner':>16} {'success':>8} {'collided':>8} {'reached':>8} {'time s':>7} "
        f"{'gap m':>6} {'dyn s':>6} {'wall s':>7}"
    )
    for name in names:
        jobs = [
            (name, seed, iterations, args.budget_s, not args.still, args.failsafe, tuple(args.set))
            for seed in range(args.seeds)
        ]
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            results = pool.map(_episode, jobs)
        success = sum(bool(r["success"]) for r in results)
        collided = sum(bool(r["collided"]) for r in results)
        reached = sum(bool(r["reached"]) for r in results)
        times = [float(r["time_s"]) for r in results if r["reached"]]  # type: ignore[arg-type]
        gaps = [float(r["min_clearance_m"]) for r in results]  # type: ignore[arg-type]
        dynamic = [float(r["dynamic_s"]) for r in results]  # type: ignore[arg-type]
        wall = [float(r["wall_s"]) for r in results]  # type: ignore[arg-type]
        print(
            f"{name:>16} {100.0 * success / len(results):7.1f}% {collided:8d} {reached:8d} "
            f"{statistics.median(times) if times else float('nan'):7.1f} "
            f"{statistics.median(gaps):6.3f} {statistics.median(dynamic):6.1f} "
            f"{statistics.median(wall):7.1f}"
        )
        failures = [r["seed"] for r in results if not r["success"]]
        if failures:
            print(f"{'':>16} failed seeds: {failures}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
