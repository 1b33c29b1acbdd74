"""ORCA crowd step time on this machine: `Crowd.step` (neighbour search, half-planes, linear
programs, integration) for 10, 50 and 200 agents at §4.2's dense 10 m² per agent, dt 0.1 s.

Prints median and p99 per step (ms) and the share of agent-steps that needed the fallback
program (linearProgram3). Goal (issue): 200 agents well under 10 ms.

    .venv/bin/python benchmarks/orca.py [--steps 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np

from swagbot_hw.sim.crowd import Crowd, FieldBounds

DENSITY_M2 = 10.0
DT_S = 0.1
WARM_UP_STEPS = 50


def main() -> None:
    """Time the crowd step for each size and print one line per size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{platform.processor() or platform.machine()}, numpy {np.__version__}")
    print(f"{'agents':>6} {'median ms':>10} {'p99 ms':>8} {'max ms':>8} {'fallback %':>10}")
    for count in (10, 50, 200):
        side_m = math.sqrt(count * DENSITY_M2)
        crowd = Crowd(
            FieldBounds(0.0, 0.0, side_m, side_m), np.random.default_rng(args.seed), count=count
        )
        for _ in range(WARM_UP_STEPS):
            crowd.step(DT_S)
        times_s = np.empty(args.steps)
        infeasible = 0
        for index in range(args.steps):
            start = time.perf_counter()
            infeasible += crowd.step(DT_S).infeasible_count
            times_s[index] = time.perf_counter() - start
        median, p99, worst = np.percentile(times_s * 1e3, [50, 99, 100])
        share = 100.0 * infeasible / (count * args.steps)
        print(f"{count:>6} {median:>10.3f} {p99:>8.3f} {worst:>8.3f} {share:>10.2f}")


if __name__ == "__main__":
    main()
