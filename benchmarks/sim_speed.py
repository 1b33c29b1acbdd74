"""`swagbot sim run` speed-up over real time: simulated seconds per wall second, one thread.

Cases, each `--duration` simulated seconds (the run does not stop at mission completion):

- `straight` (baseline): the 20 m course on open flat ground, no crowd;
- `mission, no crowd`: the generated 2 ha pasture, the trial's waypoints;
- `mission, 20 agents` and `mission` as configured (`[sim.crowd]`, 100 agents by default).

Each repetition runs every case in turn; the table shows median (min–max) speed-up and the
median ratio to `straight` in the same repetition, so load on the shared machine cancels.
A speed-up below 1 means the sim is slower than real time (the bench could not keep up there
either: same plant, plus the wire protocols).

    .venv/bin/python benchmarks/sim_speed.py [--duration 30] [--repetitions 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys

import numpy as np

from swagbot_hw.cli import default_config
from swagbot_hw.config import load_config
from swagbot_hw.sim.lockstep import SimOptions, run_sim

CASES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("straight", "straight", ()),
    ("mission, no crowd", "mission", ("sim.crowd.enabled=false",)),
    ("mission, 20 agents", "mission", ("sim.crowd.max_agents_count=20",)),
    ("mission (as configured)", "mission", ()),
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated s per case")
    parser.add_argument("--repetitions", type=int, default=3, help="runs of every case")
    parser.add_argument("--seed", type=int, default=0, help="world seed")
    args = parser.parse_args(argv)
    config_path = default_config("bench.toml")
    speed: dict[str, list[float]] = {name: [] for name, _, _ in CASES}
    ratio: dict[str, list[float]] = {name: [] for name, _, _ in CASES}
    agents: dict[str, int] = {}
    for _ in range(args.repetitions):
        baseline = None
        for name, scenario, sets in CASES:
            config = load_config(config_path, list(sets))
            options = SimOptions(scenario, args.duration, args.seed, stop_when_complete=False)
            report = run_sim(config, options)
            value = report["sim"]["speed_up"]
            baseline = value if baseline is None else baseline
            speed[name].append(value)
            ratio[name].append(value / baseline)
            agents[name] = report["world"]["crowd"].get("agents", 0)
    print(
        f"# swagbot sim run: {args.duration:g} simulated s × {args.repetitions} runs per case, "
        f"seed {args.seed}"
    )
    print(
        f"# Python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    print()
    print("| case | agents | × real time | × straight |")
    print("|---|---|---|---|")
    for name, _, _ in CASES:
        values = speed[name]
        print(
            f"| {name} | {agents[name]} | {statistics.median(values):.2f} "
            f"({min(values):.2f}–{max(values):.2f}) | {statistics.median(ratio[name]):.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
