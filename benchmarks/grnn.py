"""GRNN response model cost on this machine (`planning/local/grnn.py`), against the
constant-velocity model measured in the same run.

1. One decoder step (`GrnnModel.step`, one batched torch call) per call, for B × N = 5, 25,
   50, 100 and 200 rows (N = 5 agents, B nodes), and 600 and 1200 (the rows of an MCTS
   iteration that expands 8 nodes × 15 actions with 5 and 10 agents), beside
   `ConstantVelocityModel.step` on the same arrays; and `encode` for 5 and 10 agents.
   Medians of `--calls` calls.
2. MCTS decisions at a 0.2 s budget on the wall clock with 5 and 10 agents, MCTS-GRNN (the
   shipped model) and MCTS-CV on the same scenes (those of `benchmarks/local_planners.py`:
   the robot at 0.8 m/s towards a goal 10 m ahead, agents 3–8 m around it at 0.1–1.5 m/s):
   medians of iterations, nodes and model calls per decision, median and max decision time,
   and the GRNN's iterations as a share of CV's.

    .venv/bin/python benchmarks/grnn.py [--calls 2000] [--decisions 15] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np
import torch

# The same decisions as benchmarks/local_planners.py's (run as a script, this folder is on
# the path).
from local_planners import scene

from planning.local.grnn import SHIPPED_MODEL_FILE, GrnnModel
from planning.local.mcts import MctsPlanner
from planning.local.response import ConstantVelocityModel, ResponseModel
from swagbot_hw.config.mcts import MctsSettings
from swagbot_hw.config.planning import LocalPlannerSettings

BUDGET_S = 0.2
GOAL_XY_M = (10.0, 0.0)
AGENTS_PER_NODE = 5


def per_call_s(call: Callable[[], object], calls: int) -> float:
    """Median seconds of `calls` calls of a no-argument callable (after 50 warm-up calls)."""
    for _ in range(50):
        call()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def step_costs(grnn: GrnnModel, cv: ConstantVelocityModel, calls: int) -> None:
    """Part 1: decoder step and encode times."""
    rng = np.random.default_rng(0)
    print(f"{'rows B×N':>9} {'B':>4} {'grnn ms':>8} {'cv ms':>7} {'grnn µs/row':>11}")
    for rows in (5, 25, 50, 100, 200, 600, 1200):
        batch = rows // AGENTS_PER_NODE
        grnn_states = rng.normal(size=(batch, AGENTS_PER_NODE, grnn.state_size)).astype(np.float32)
        cv_states = np.zeros((batch, AGENTS_PER_NODE, 3))
        cv_states[..., :2] = rng.uniform(-1.0, 1.0, (batch, AGENTS_PER_NODE, 2))
        agent_xy = rng.uniform(-5.0, 5.0, (batch, AGENTS_PER_NODE, 2))
        robot_next = rng.uniform(-1.0, 1.0, (batch, 2))
        grnn_s = per_call_s(partial(grnn.step, grnn_states, agent_xy, robot_next, False), calls)
        cv_s = per_call_s(partial(cv.step, cv_states, agent_xy, robot_next, False), calls)
        print(
            f"{rows:>9} {batch:>4} {1e3 * grnn_s:>8.3f} {1e3 * cv_s:>7.3f} "
            f"{1e6 * grnn_s / rows:>11.2f}"
        )
    robot_history = np.column_stack([np.linspace(-1.76, 0.0, 12), np.zeros(12)])
    for agents in (5, 10):
        _, observations = scene(1, agents, grnn.step_s)
        encode_s = per_call_s(partial(grnn.encode, observations, robot_history), calls // 4)
        print(f"encode, {agents} agents: {1e3 * encode_s:.3f} ms")


def decisions(model: ResponseModel, agents: int, count: int, seed: int) -> dict[str, list[float]]:
    """Part 2: `count` MCTS decisions at the budget; their counters and times."""
    local = LocalPlannerSettings()
    planner = MctsPlanner(MctsSettings(), model, time.perf_counter, local)
    robot, observations = scene(seed, agents, local.step_s)
    planner.plan(robot, observations, None, GOAL_XY_M, BUDGET_S)  # warm-up
    counters: dict[str, list[float]] = {"ms": [], "iterations": [], "nodes": [], "calls": []}
    for decision in range(count):
        robot, observations = scene(seed + 1 + decision, agents, local.step_s)
        start = time.perf_counter()
        plan = planner.plan(robot, observations, None, GOAL_XY_M, BUDGET_S)
        counters["ms"].append(1e3 * (time.perf_counter() - start))
        counters["iterations"].append(plan.stats["iterations"])
        counters["nodes"].append(plan.stats["nodes"])
        counters["calls"].append(plan.stats["model_calls"])
    return counters


def main() -> None:
    """Run both parts and print their tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000, help="calls per step timing")
    parser.add_argument("--decisions", type=int, default=15, help="MCTS decisions per case")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (config default 1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    grnn = GrnnModel.load(SHIPPED_MODEL_FILE, torch_threads_count=args.threads)
    cv = ConstantVelocityModel(grnn.step_s)
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, numpy "
        f"{np.__version__}, torch {torch.__version__} ({torch.get_num_threads()} thread(s)); "
        f"GRNN hidden {grnn.hidden_size}, state {grnn.state_size} numbers per agent"
    )
    print(f"decoder step per call, N = {AGENTS_PER_NODE} agents, median of {args.calls} calls:")
    step_costs(grnn, cv, args.calls)
    print(f"MCTS decisions at a {BUDGET_S} s budget, {args.decisions} per case, medians:")
    print(
        f"{'planner':>9} {'agents':>6} {'iters':>6} {'nodes':>6} {'calls':>6} "
        f"{'median ms':>9} {'max ms':>7} {'iters / cv':>10}"
    )
    for agents in (5, 10):
        baseline = decisions(cv, agents, args.decisions, args.seed)
        measured = decisions(grnn, agents, args.decisions, args.seed)
        for name, counters in (("mcts_cv", baseline), ("mcts_grnn", measured)):
            ratio = statistics.median(counters["iterations"]) / statistics.median(
                baseline["iterations"]
            )
            print(
                f"{name:>9} {agents:>6} {statistics.median(counters['iterations']):>6.0f} "
                f"{statistics.median(counters['nodes']):>6.0f} "
                f"{statistics.median(counters['calls']):>6.0f} "
                f"{statistics.median(counters['ms']):>9.1f} {max(counters['ms']):>7.1f} "
                f"{ratio:>10.2f}"
            )


if __name__ == "__main__":
    main()
