"""Local planner decision cost on this machine: MCTS-CV (`planning/local/mcts.py`).

For 0 (the baseline), 5 and 10 agents, and for two ways of stopping the search:

- `budget`: the anytime planner on the wall clock, 0.2 s per decision (the planning step);
  its decision time is the budget by design, so read the iterations and nodes it affords;
- `fixed`: a fixed number of iterations (`--iterations`, the budget out of the way); its
  decision time is the cost of that much search.

Each decision is a fresh scene from its own seed: the robot at the origin driving at
0.8 m/s towards a goal 10 m ahead, the agents 3–8 m around it walking at 0.1–1.5 m/s
(§4.2), observed for 12 steps; no static map. Printed per case: medians over the decisions
of the decision time (ms, and its p90 and max), iterations, nodes, model calls and time
per iteration, and the median decision time and time per iteration as ratios to the
0-agent case of the same mode, measured in the same run.

    .venv/bin/python benchmarks/local_planners.py [--decisions 15] [--iterations 100]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time
from dataclasses import dataclass

import numpy as np

from planning.local.base import AgentObservation, RobotState
from planning.local.mcts import MctsPlanner
from planning.local.response import ConstantVelocityModel
from swagbot_hw.config.mcts import MctsSettings
from swagbot_hw.config.planning import LocalPlannerSettings

BUDGET_S = 0.2
GOAL_XY_M = (10.0, 0.0)


@dataclass
class Case:
    """One mode × agent count and its per-decision measurements."""

    mode: str
    agents: int
    times_s: list[float]
    iterations: list[int]
    nodes: list[int]
    model_calls: list[int]

    def median(self, values: list[int] | list[float]) -> float:
        return float(statistics.median(values))

    @property
    def per_iteration_s(self) -> float:
        return statistics.median(
            t / max(i, 1) for t, i in zip(self.times_s, self.iterations, strict=True)
        )


def scene(seed: int, agents: int, step_s: float) -> tuple[RobotState, list[AgentObservation]]:
    """The robot and `agents` walking agents of one decision."""
    rng = np.random.default_rng(seed)
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.8, 0.0)
    observations = []
    ago_s = step_s * np.arange(11, -1, -1)[:, None]
    for track_id in range(agents):
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        distance = rng.uniform(3.0, 8.0)
        heading = rng.uniform(0.0, 2.0 * math.pi)
        speed = rng.uniform(0.1, 1.5)
        now_xy = distance * np.array([math.cos(bearing), math.sin(bearing)])
        velocity = speed * np.array([math.cos(heading), math.sin(heading)])
        observations.append(AgentObservation(track_id, now_xy - ago_s * velocity))
    return robot, observations


def run_case(mode: str, agents: int, decisions: int, iterations: int, seed: int) -> Case:
    """Plan `decisions` scenes with one planner and collect its counters."""
    local = LocalPlannerSettings()
    settings = MctsSettings(max_iterations_count=iterations if mode == "fixed" else 0)
    model = ConstantVelocityModel.from_settings(settings, local.step_s)
    planner = MctsPlanner(settings, model, time.perf_counter, local)
    budget_s = BUDGET_S if mode == "budget" else 60.0
    robot, observations = scene(seed, agents, local.step_s)
    planner.plan(robot, observations, None, GOAL_XY_M, budget_s)  # warm-up: imports, caches
    case = Case(mode, agents, [], [], [], [])
    for decision in range(decisions):
        robot, observations = scene(seed + 1 + decision, agents, local.step_s)
        start = time.perf_counter()
        plan = planner.plan(robot, observations, None, GOAL_XY_M, budget_s)
        case.times_s.append(time.perf_counter() - start)
        case.iterations.append(int(plan.stats["iterations"]))
        case.nodes.append(int(plan.stats["nodes"]))
        case.model_calls.append(int(plan.stats["model_calls"]))
    return case


def main() -> None:
    """Run every case and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=15, help="decisions per case")
    parser.add_argument("--iterations", type=int, default=100, help="iterations of `fixed`")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"numpy {np.__version__}; budget {BUDGET_S} s, fixed {args.iterations} iterations, "
        f"{args.decisions} decisions per case"
    )
    header = (
        f"{'mode':>6} {'agents':>6} {'median ms':>9} {'p90 ms':>7} {'max ms':>7} "
        f"{'iters':>6} {'nodes':>6} {'calls':>6} {'ms/iter':>7} {'time ×':>6} {'iter ×':>6}"
    )
    print(header)
    for mode in ("budget", "fixed"):
        baseline: Case | None = None
        for agents in (0, 5, 10):
            case = run_case(mode, agents, args.decisions, args.iterations, args.seed)
            baseline = baseline or case
            times_ms = sorted(1e3 * t for t in case.times_s)
            p90_ms = times_ms[min(len(times_ms) - 1, math.ceil(0.9 * len(times_ms)) - 1)]
            time_ratio = case.median(case.times_s) / baseline.median(baseline.times_s)
            iteration_ratio = case.per_iteration_s / baseline.per_iteration_s
            print(
                f"{mode:>6} {agents:>6} {1e3 * case.median(case.times_s):>9.1f} {p90_ms:>7.1f} "
                f"{times_ms[-1]:>7.1f} {case.median(case.iterations):>6.0f} "
                f"{case.median(case.nodes):>6.0f} {case.median(case.model_calls):>6.0f} "
                f"{1e3 * case.per_iteration_s:>7.3f} {time_ratio:>6.2f} {iteration_ratio:>6.2f}"
            )


if __name__ == "__main__":
    main()
