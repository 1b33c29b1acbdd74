"""What the local planner in a thread costs the other threads (the GIL), in one process.

    .venv/bin/python benchmarks/local_planner_gil.py [--planner mcts_cv] [--seconds 10]

A probe thread sleeps 1 ms at a time (the control loop's wait for its next tick) and records
how late each wake-up is. It runs four times in the same run: alone (the baseline), beside
the planner planning at 5 Hz in a thread with its 0.15 s budget and 5 walking agents (the
`local_planner` task with `planning.local.backend = "inline"`), the same with
`sys.setswitchinterval` at 1 ms (the controller's setting), and beside the thread handing
each step to the planner's worker process (`backend = "process"`, the controller's
default: the thread only submits and collects). It prints the lateness p50 / p99 / max, the
ratio of each p99 to the baseline's, and the plans made.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import threading
import time

import numpy as np

from planning.local.base import AgentObservation, RobotState
from planning.local.factory import PLANNER_NAMES, build_local_planner
from swagbot_hw.config import SwagbotConfig, with_overrides
from swagbot_hw.local_planner_runner import PlanRequest, ProcessPlannerRunner

STEP_S = 0.2


def agents(now_s: float) -> list[AgentObservation]:
    rng = np.random.default_rng(0)
    result = []
    for k in range(5):
        start = rng.uniform([3.0, -4.0], [9.0, 4.0])
        velocity = rng.uniform(-0.8, 0.8, 2)
        ago = STEP_S * np.arange(11, -1, -1)[:, None]
        result.append(AgentObservation(k, start + velocity * (now_s - ago)))
    return result


def probe(stop: threading.Event, lateness_ms: list[float]) -> None:
    while not stop.is_set():
        asked = time.perf_counter()
        time.sleep(0.001)
        lateness_ms.append((time.perf_counter() - asked - 0.001) * 1000.0)


def planner_loop(name: str, stop: threading.Event, decisions: list[float]) -> None:
    config = with_overrides(SwagbotConfig(), {"planning.local.planner": name})
    planner = build_local_planner(name, config)
    budget_s = config.planning.local.mcts.budget_s
    next_s = time.perf_counter()
    while not stop.is_set():
        started = time.perf_counter()
        planner.plan(
            RobotState(started, 0.0, 0.0, 0.0, 1.0, 0.0),
            agents(started),
            None,
            (10.0, 0.0),
            budget_s,
        )
        decisions.append(time.perf_counter() - started)
        next_s += STEP_S
        time.sleep(max(0.0, next_s - time.perf_counter()))


def process_loop(runner: ProcessPlannerRunner, stop: threading.Event, plans: list[float]) -> None:
    budget_s = runner.config.planning.local.mcts.budget_s
    next_s = time.perf_counter()
    seq = 0
    while not stop.is_set():
        now = time.perf_counter()
        if runner.collect() is not None:
            plans.append(now)
        seq += 1
        robot = RobotState(now, 0.0, 0.0, 0.0, 1.0, 0.0)
        request = PlanRequest(seq, robot, tuple(agents(now)), None, (10.0, 0.0), budget_s, STEP_S)
        runner.submit(request)
        next_s += STEP_S
        time.sleep(max(0.0, next_s - time.perf_counter()))


def measure(
    name: str | None, seconds: float, runner: ProcessPlannerRunner | None = None
) -> tuple[list[float], list[float]]:
    stop = threading.Event()
    lateness: list[float] = []
    decisions: list[float] = []
    threads = [threading.Thread(target=probe, args=(stop, lateness))]
    if runner is not None:
        threads.append(threading.Thread(target=process_loop, args=(runner, stop, decisions)))
    elif name is not None:
        threads.append(threading.Thread(target=planner_loop, args=(name, stop, decisions)))
    for thread in threads:
        thread.start()
    time.sleep(seconds)
    stop.set()
    for thread in threads:
        thread.join()
    return lateness, decisions


def figures(lateness: list[float]) -> tuple[float, float, float]:
    ordered = sorted(lateness)
    p99 = ordered[min(len(ordered) - 1, math.ceil(0.99 * len(ordered)) - 1)]
    return statistics.median(ordered), p99, ordered[-1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planner", default="mcts_cv", choices=PLANNER_NAMES)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    default_interval = sys.getswitchinterval()
    cases = [
        ("probe alone", None, default_interval, False),
        (f"beside {args.planner} (thread)", args.planner, default_interval, False),
        (f"beside {args.planner} (thread), switch 1 ms", args.planner, 0.001, False),
        (f"beside {args.planner} (process), switch 1 ms", args.planner, 0.001, True),
    ]
    config = with_overrides(SwagbotConfig(), {"planning.local.planner": args.planner})
    print(f"GIL: a 1 ms sleeper's wake-up lateness, {args.seconds:g} s per case")
    print(f"{'case':>44} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'p99 ×':>7} {'plans':>6}")
    baseline_p99 = math.nan
    for label, name, interval, in_process in cases:
        sys.setswitchinterval(interval)
        runner = ProcessPlannerRunner(config) if in_process else None
        try:
            lateness, decisions = measure(name, args.seconds, runner)
        finally:
            if runner is not None:
                runner.close()
        p50, p99, worst = figures(lateness)
        if name is None:
            baseline_p99 = p99
        print(
            f"{label:>44} {p50:8.3f} {p99:8.3f} {worst:8.3f} {p99 / baseline_p99:7.1f} "
            f"{len(decisions):6d}"
        )
    sys.setswitchinterval(default_interval)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
