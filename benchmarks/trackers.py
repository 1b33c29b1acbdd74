"""Path-tracker timing on this machine: RHEC per solver (sqpmethod + qrqp, IPOPT, JIT) and
solve period (every tick vs. the default `solve_period_s` = the MPC step, following the plan
in between) and pure pursuit, each over the same closed-loop run of the bench's `track`
course with slip.

For every case: wall time of the tracker's `update` per tick (p50 / p99 / max, ms), split
into the ticks that solved the MPC and those served from the plan; for RHEC the solver calls
alone (MHE + MPC), MPC solves per tick, the mean MPC iterations, fallback ticks and the
cross-track RMS of the run. The JIT cases need a C compiler (`cc`); without one they are
skipped with a message. Goal (issue): RHEC median ≤ 1 ms, max ≤ 5 ms (N = 20, M = 10).

    .venv/bin/python benchmarks/trackers.py [--steps 2000] [--speed 1.0]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.closed_loop import simulate
from control.reference_paths import track
from control.rhec import RhecTracker
from control.swerve import SwerveDrive
from control.tracker import Tracker, TrackerOutput
from control.vehicle_model import SlipParameters
from swagbot_hw.config.can import CanSettings
from swagbot_hw.config.rhec import RhecSettings
from swagbot_hw.messages import Path, Pose

SLIP = SlipParameters(0.1, 0.05, 0.3)
TICK_S = 0.02


@dataclass
class Timed:
    """Wraps a tracker and times each `update` (and RHEC's solver calls)."""

    inner: Any
    update_s: list[float] = field(default_factory=list)
    solve_tick_s: list[float] = field(default_factory=list)  # update of ticks that solved
    plan_tick_s: list[float] = field(default_factory=list)  # update of ticks from the plan
    solver_s: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    name: str = ""

    def __post_init__(self) -> None:
        self.name = str(self.inner.name)

    def reset(self) -> None:
        self.inner.reset()

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        start = time.perf_counter()
        output: TrackerOutput = self.inner.update(pose, path, speed_ref_mps)
        elapsed = time.perf_counter() - start
        self.update_s.append(elapsed)
        if isinstance(self.inner, RhecTracker):
            timing = self.inner.last_timing()
            (self.solve_tick_s if timing.solved else self.plan_tick_s).append(elapsed)
            self.solver_s.append(timing.estimation_s + timing.control_s)
            if timing.control_iterations:
                self.iterations.append(timing.control_iterations)
        return output


def make_fallback(swerve: SwerveDrive) -> Tracker | None:
    """The pure-pursuit tracker, if `control/pure_pursuit.py` exists."""
    try:
        from control.pure_pursuit import PurePursuitTracker
        from swagbot_hw.config.pure_pursuit import PurePursuitSettings
    except ImportError:
        return None
    return PurePursuitTracker(
        PurePursuitSettings(), "ackermann", rear_axle_x_m=swerve.geometry.rear_axle_x_m
    )


def percentiles_ms(values: list[float], skip: int = 5) -> tuple[float, float, float]:
    array = 1e3 * np.asarray(values[skip:])  # the first ticks include one-off allocations
    if array.size == 0:
        return (float("nan"),) * 3
    return (
        float(np.percentile(array, 50)),
        float(np.percentile(array, 99)),
        float(array.max()),
    )


def run(tracker: Any, swerve: SwerveDrive, steps: int, speed_mps: float) -> tuple[Timed, float]:
    timed = Timed(tracker)
    result = simulate(
        timed,
        track(),
        speed_mps,
        swerve,
        duration_s=steps * TICK_S,
        dt_s=TICK_S,
        slip=SLIP,
        stop_at_goal=False,
    )
    return timed, result.cross_track_rms_m


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="closed-loop ticks per case")
    parser.add_argument("--speed", type=float, default=1.0, help="speed reference (m/s)")
    args = parser.parse_args()
    swerve = SwerveDrive.from_settings(CanSettings())
    print(
        f"# trackers: {args.steps} ticks of {TICK_S * 1e3:.0f} ms on `track` at "
        f"{args.speed} m/s, slip {SLIP}"
    )
    print(
        f"# {platform.python_implementation()} {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    fallback = make_fallback(swerve)
    if fallback is None:
        print(
            "# control/pure_pursuit.py not found: RHEC falls back to nothing; pure pursuit "
            "not timed"
        )
    every_tick = {"solve_period_s": TICK_S}
    ipopt = {"solver": "ipopt", "max_iterations_count": 100}
    cases: list[tuple[str, dict[str, Any]]] = [
        ("rhec sqpmethod+qrqp", {}),
        ("rhec sqpmethod+qrqp /tick", every_tick),
        ("rhec ipopt", ipopt),
        ("rhec ipopt /tick", ipopt | every_tick),
    ]
    if shutil.which("cc") or shutil.which("gcc"):
        cases.append(("rhec sqpmethod+qrqp jit", {"jit": True}))
        cases.append(("rhec ipopt jit", ipopt | {"jit": True}))
    else:
        print("# no C compiler (cc/gcc): JIT cases skipped")
    print(
        "# /tick: solve_period_s = the tick (the MPC re-solved every tick); otherwise the "
        f"default {RhecSettings().solve_period_s} s, the plan followed in between"
    )
    header = (
        f"{'case':26s} {'update p50':>10s} {'p99':>7s} {'max':>7s} {'mean':>7s} | "
        f"{'solve tick p50':>14s} "
        f"{'p99':>7s} {'max':>7s} | {'plan tick p50':>13s} {'max':>7s} | {'solver p50':>10s} "
        f"{'p99':>7s} {'max':>7s} | {'solves/tick':>11s} {'iters':>5s} {'fallback':>8s} "
        f"{'rms m':>7s} {'build s':>7s}"
    )
    print(header)
    medians: dict[str, float] = {}
    for label, overrides in cases:
        settings = RhecSettings(solve_budget_ms=50.0, **overrides)
        start = time.perf_counter()
        rhec = RhecTracker(settings, swerve, fallback or _Stop(), tick_s=TICK_S)
        build_s = time.perf_counter() - start
        timed, rms = run(rhec, swerve, args.steps, args.speed)
        update = percentiles_ms(timed.update_s)
        solve_tick = percentiles_ms(timed.solve_tick_s, skip=1)
        plan_tick = percentiles_ms(timed.plan_tick_s, skip=4)
        solver = percentiles_ms(timed.solver_s)
        counters = rhec.counters()
        medians[label] = update[0]
        print(
            f"{label:26s} {update[0]:10.3f} {update[1]:7.3f} {update[2]:7.3f} "
            f"{1e3 * np.mean(timed.update_s[5:]):7.3f} | "
            f"{solve_tick[0]:14.3f} {solve_tick[1]:7.3f} {solve_tick[2]:7.3f} | "
            f"{plan_tick[0]:13.3f} {plan_tick[2]:7.3f} | "
            f"{solver[0]:10.3f} {solver[1]:7.3f} {solver[2]:7.3f} | "
            f"{counters.solves / counters.ticks:11.3f} {np.mean(timed.iterations):5.2f} "
            f"{counters.fallback_ticks:8d} {rms:7.4f} {build_s:7.2f}"
        )
    if fallback is not None:
        timed, rms = run(fallback, swerve, args.steps, args.speed)
        update = percentiles_ms(timed.update_s)
        medians["pure pursuit"] = update[0]
        print(
            f"{'pure pursuit':26s} {update[0]:10.3f} {update[1]:7.3f} {update[2]:7.3f} "
            f"{1e3 * np.mean(timed.update_s[5:]):7.3f} | "
            f"{'':14s} {'':7s} {'':7s} | {'':13s} {'':7s} | {'':10s} {'':7s} {'':7s} | "
            f"{'':11s} {'':5s} {'':8s} {rms:7.4f}"
        )
    base = medians["rhec sqpmethod+qrqp"]
    print("# median update time relative to rhec sqpmethod+qrqp:")
    for label, median in medians.items():
        print(f"#   {label:26s} {median:8.3f} ms  ×{median / base:.2f}")
    return 0


class _Stop:
    """A fallback that stops (only when pure pursuit is missing)."""

    name = "stop"

    def reset(self) -> None:
        pass

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        from control.tracker import TrackerStatus, zero_output

        return zero_output(pose.stamp_s, TrackerStatus.FAILED, "no fallback tracker")


if __name__ == "__main__":
    raise SystemExit(main())
