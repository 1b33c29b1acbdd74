"""`swagbot bench`: start the plant, run the controller in its own process, write the report.

The controller process runs `swagbot_hw.app.run_controller`, the function `swagbot run` runs,
with hooks that report readiness over a pipe, take the bench's stop and send the controller's
measurements back. Both processes use `time.monotonic()` (CLOCK_MONOTONIC is system-wide), so
times on either side are comparable. The controller never sees ground truth.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from swagbot_hw.app import Controller, ControllerHooks, run_controller
from swagbot_hw.bench.plant import Plant
from swagbot_hw.bench.registry import (
    FAULTS,
    REPORT_SECTIONS,
    SCENARIOS,
    FaultRequest,
    apply_controller_fault,
    load_plugins,
)
from swagbot_hw.bench.report_lines import outcome_lines
from swagbot_hw.config import SwagbotConfig, with_overrides
from swagbot_hw.errors import ConfigError, UsageError
from swagbot_hw.logs import setup_logging

log = logging.getLogger(__name__)

EXIT_COMPLETED = 0
EXIT_CRASHED = 1


@dataclass(frozen=True)
class BenchOptions:
    """Resolved `swagbot bench` arguments."""

    scenario: str
    duration_s: float
    seed: int
    report_path: Path | None = None
    faults: tuple[FaultRequest, ...] = field(default_factory=tuple)
    with_gcs: bool = True
    record_dir: Path | None = None


def resolve_options(
    config: SwagbotConfig,
    scenario: str | None,
    duration_s: float | None,
    seed: int | None,
    report: str | None,
    faults: list[str],
    with_gcs: bool = True,
    record: str | None = None,
) -> BenchOptions:
    """Check the bench arguments against the registries; config values fill the gaps.

    Raises:
        UsageError: unknown scenario or fault, malformed fault, bad duration or seed.
    """
    load_plugins()
    name = scenario or config.bench.scenario
    if name not in SCENARIOS:
        raise UsageError(
            f"--scenario {name}: unknown scenario (available: {', '.join(sorted(SCENARIOS))})"
        )
    duration = config.bench.duration_s if duration_s is None else duration_s
    if not 0 < duration <= 86400:
        raise UsageError(f"--duration {duration:g}: must be > 0 and ≤ 86400 s")
    chosen_seed = config.bench.seed if seed is None else seed
    if not 0 <= chosen_seed < 2**32:
        raise UsageError(f"--seed {chosen_seed}: must be in 0 … 2**32 - 1")
    requests = []
    for text in faults:
        try:
            request = FaultRequest.parse(text)
        except ValueError as error:
            raise UsageError(str(error)) from error
        if request.name not in FAULTS:
            raise UsageError(f"--fault {text}: unknown fault (see swagbot bench --list-faults)")
        if request.at_s >= duration:
            raise UsageError(
                f"--fault {text}: T = {request.at_s:g} s is not inside the run "
                f"(--duration {duration:g} s)"
            )
        requests.append(request)
    return BenchOptions(
        name,
        duration,
        chosen_seed,
        Path(report) if report else None,
        tuple(requests),
        with_gcs,
        Path(record) if record else None,
    )


def list_faults() -> str:
    """The fault table printed by `swagbot bench --list-faults`."""
    load_plugins()
    lines = []
    for fault in sorted(FAULTS.values(), key=lambda f: f.name):
        default = (
            f" (default D {fault.default_duration_s:g} s)"
            if fault.default_duration_s is not None
            else ""
        )
        lines.append(
            f"{fault.name} [{fault.side}]{default}\n    {fault.description}\n"
            f"    reaction: {fault.reaction}"
        )
    return "\n".join(lines)


def list_scenarios() -> str:
    """The scenario list printed by `swagbot bench --list-scenarios`."""
    load_plugins()
    return "\n".join(
        f"{s.name}: {s.description}" for s in sorted(SCENARIOS.values(), key=lambda s: s.name)
    )


# --- the controller process ------------------------------------------------------------------


def _controller_process(
    config: SwagbotConfig,
    connection: Connection,
    faults: tuple[FaultRequest, ...],
    record_dir: Path | None = None,
) -> None:
    setup_logging(config.logging.level, config.logging.repeat_window_s, process_name="controller")
    ready_s = [0.0]

    def on_built(controller: Controller) -> None:
        # Fault times count from ready; ready is a few ms after the hooks go in.
        ready_s[0] = time.monotonic()
        if controller.perception is not None:
            controller.perception.keep_samples = True  # for the report's evaluation
        for request in faults:
            apply_controller_fault(controller, request, ready_s[0])

    def on_started(_controller: Controller) -> None:
        connection.send(("ready", ready_s[0]))

    recording: list[Any] = []

    sent_route: list[Any] = [None]

    def poll(controller: Controller) -> None:
        if record_dir is not None and not recording and controller.wheel_can is not None:
            _start_can_recording(controller, record_dir, recording)
        _send_route(controller, connection, sent_route)
        while connection.poll():
            if connection.recv() == "stop":
                controller.request_shutdown("bench stop")

    def on_finished(controller: Controller, code: int) -> None:
        connection.send(("report", controller.report(ready_s[0]), code))

    hooks = ControllerHooks(on_built, on_started, poll, on_finished, poll_period_s=0.05)
    code = run_controller(config, hooks)
    connection.close()
    sys.exit(code)


def _send_route(controller: Controller, connection: Connection, sent: list[Any]) -> None:
    # The bench's truth measures the robot against the route it drives (the long-term
    # planner's, which only the controller knows): send each new one across.
    from swagbot_hw.messages import MissionPlan, PlanStatus

    autopilot = controller.autopilot
    if autopilot is None or autopilot.planning is None:
        return
    plan = autopilot.planning.plans.latest()
    if isinstance(plan, MissionPlan) and plan is not sent[0] and plan.status is PlanStatus.OK:
        sent[0] = plan
        with contextlib.suppress(OSError):
            connection.send(("route", plan.route_points_m()))


def _start_can_recording(controller: Controller, record_dir: Path, recording: list[Any]) -> None:
    # The emulated CAN devices live in this process: record the bus the driver is on, once
    # the driver has opened it.
    from swagbot_hw.decode.can import CanRecorder

    try:
        recorder = CanRecorder.for_driver(controller.wheel_can, record_dir)
    except Exception as error:  # not open yet: try again at the next poll
        log.debug("can.log not started yet: %s", error)
        return
    recording.append(recorder)
    controller.add_closer("can.log", recorder.stop)


# --- the bench process -----------------------------------------------------------------------


def _receive(connection: Connection, kind: str, timeout_s: float) -> tuple[Any, ...] | None:
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            if connection.poll(min(remaining, 0.1)):
                message = connection.recv()
                if message[0] == kind:
                    return tuple(message)
        except (EOFError, OSError):
            return None
    return None


def _route_or_message(connection: Connection, plant: Plant) -> tuple[Any, ...] | None:
    """Within 50 ms: hand a route the controller sent to the world's truth; return any
    other message (the controller is finishing)."""
    try:
        if not connection.poll(0.05):
            return None
        message = tuple(connection.recv())
    except (EOFError, OSError):
        return ("gone",)
    if message[0] == "route":
        world = plant.world.get("world")
        if world is not None:
            world.follow_route(message[1])
        return None
    return message


def run_bench(config: SwagbotConfig, options: BenchOptions) -> int:
    """Run one bench session; returns 0 when it completed, 1 when the controller crashed."""
    scenario = SCENARIOS[options.scenario]
    if options.record_dir is not None:
        options.record_dir.mkdir(parents=True, exist_ok=True)
    plant = Plant(config, options.seed, with_gcs=options.with_gcs, record_dir=options.record_dir)
    scenario.setup(plant)
    for request in options.faults:
        missing = [key for key in FAULTS[request.name].requires if key not in plant.world]
        if missing:
            raise UsageError(
                f"--fault {request.name}: scenario {options.scenario} has no {', '.join(missing)} "
                "(see swagbot bench --list-scenarios)"
            )
    controller_faults = tuple(f for f in options.faults if FAULTS[f.name].side == "controller")
    for request in options.faults:
        if FAULTS[request.name].side == "plant":
            plant.at(request.at_s, f"fault {request.name}", _plant_fault(plant, request))
    plant.start()
    try:
        config = with_overrides(config, plant.controller_overrides)
    except ConfigError:
        plant.stop()
        raise
    context = multiprocessing.get_context("spawn")
    parent_end, child_end = context.Pipe()
    process = context.Process(
        target=_controller_process,
        args=(config, child_end, controller_faults, options.record_dir),
        name="controller",
    )
    interrupted = False

    def on_interrupt(_signum: int, _frame: object) -> None:
        nonlocal interrupted
        interrupted = True

    previous = {sig: signal.signal(sig, on_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    report: dict[str, Any] = {}
    try:
        process.start()
        child_end.close()
        ready = _receive(parent_end, "ready", config.bench.controller_start_timeout_s)
        if ready is None:
            log.error("controller did not become ready (exit code %s)", process.exitcode)
            return _finish(process, plant, EXIT_CRASHED)
        plant.begin(ready[1])
        log.info(
            "bench: scenario %s for %.1f s (seed %d)",
            options.scenario,
            options.duration_s,
            options.seed,
        )
        early: tuple[Any, ...] | None = None
        with BenchProgress(plant, options.duration_s) as progress:
            while plant.elapsed_s() < options.duration_s and not interrupted:
                plant.run_due()
                progress.update()
                if not process.is_alive():
                    break
                early = _route_or_message(parent_end, plant)
                if early is not None:
                    break  # the controller finished early: it crashed or a task died
        duration_s = plant.elapsed_s()
        with contextlib.suppress(OSError):  # the controller may have gone already
            parent_end.send("stop")
        result = early if early is not None and early[0] == "report" else None
        if result is None:
            result = _receive(parent_end, "report", config.runtime.shutdown_deadline_s + 5.0)
        code = EXIT_CRASHED
        if result is not None:
            report = {
                "scenario": options.scenario,
                "duration_s": round(duration_s, 3),
                "seed": options.seed,
                **result[1],
            }
            code = EXIT_COMPLETED if result[2] == 0 else EXIT_CRASHED
        code = _finish(process, plant, code)
        for section in [*REPORT_SECTIONS, lambda p: p.report()]:
            for key, value in section(plant).items():
                if isinstance(value, dict) and isinstance(report.get(key), dict):
                    report[key] = {**report[key], **value}  # e.g. mavlink: link + gcs
                else:
                    report[key] = value
        _add_failsafe_latency(plant, report)
        _add_perception_evaluation(plant, report, options.record_dir)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if options.report_path is not None and report:
        options.report_path.parent.mkdir(parents=True, exist_ok=True)
        options.report_path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    print(summary(report, code, options.report_path))
    return code


class BenchProgress:
    """Progress while the bench runs: bench time and what the plant's truth knows (distance
    driven, waypoints reached, collisions). On a terminal a live bar; otherwise (`make demo`
    piped to a file, CI) one plain line on stderr every `LINE_PERIOD_S` of bench time."""

    LINE_PERIOD_S = 10.0

    def __init__(self, plant: Plant, duration_s: float) -> None:
        self.plant = plant
        self.duration_s = duration_s
        self._progress: Any = None
        self._task: Any = None
        self._next_s = 0.0
        self._next_line_s = self.LINE_PERIOD_S

    def __enter__(self) -> BenchProgress:
        if sys.stderr.isatty():
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("bench"),
                BarColumn(),
                TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                TimeElapsedColumn(),
                TextColumn("{task.description}"),
                transient=True,
            )
            self._progress.start()
            self._task = self._progress.add_task("", total=self.duration_s)
        return self

    def update(self) -> None:
        """Refresh (the bar at most 4 times a second)."""
        elapsed_s = min(self.plant.elapsed_s(), self.duration_s)
        if self._progress is None:
            if elapsed_s >= self._next_line_s and elapsed_s < self.duration_s:
                self._next_line_s += self.LINE_PERIOD_S
                print(
                    f"bench {elapsed_s:.0f}/{self.duration_s:.0f} s: {self._description()}",
                    file=sys.stderr,
                    flush=True,
                )
            return
        if self.plant.clock() < self._next_s:
            return
        self._next_s = self.plant.clock() + 0.25
        self._progress.update(self._task, completed=elapsed_s, description=self._description())

    def _description(self) -> str:
        parts = []
        body = self.plant.world.get("body")
        if body is not None:
            parts.append(f"{body.distance_m:.1f} m driven")
        world = self.plant.world.get("world")
        if world is not None:
            if world.has_mission:
                parts.append(
                    f"waypoints {len(world.reached)}/{world.mission_report()['waypoints']}"
                )
            parts.append(f"collisions {world.collisions}")
        return ", ".join(parts) if parts else "no driving plant"

    def __exit__(self, *_exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()


def _add_failsafe_latency(plant: Plant, report: dict[str, Any]) -> None:
    events = report.get("safety", {}).get("events", [])
    scene = plant.world.get("lidar_scene")
    if scene is not None and report:
        from swagbot_hw.bench.obstacles import failsafe_latency_ms

        report.setdefault("latency_ms", {})["failsafe_packet_to_stop"] = failsafe_latency_ms(
            scene.first_hit_s, events
        )
    for event in events:  # absolute monotonic times were only for the pairing
        event.pop("gate_stop_s", None)


def _add_perception_evaluation(
    plant: Plant, report: dict[str, Any], record_dir: Path | None
) -> None:
    """The paper's Table 1 from the controller's published tracks and the world's truth
    (`docs/perception-evaluation.md`); with `--record`, both series as JSON lines too."""
    section = report.get("perception")
    world = plant.world.get("world")
    if not isinstance(section, dict):
        return
    detections = section.pop("detection_samples", [])
    if world is None or world.crowd is None:
        return
    from perception.evaluation import evaluate_perception, frames_to_jsonl, samples_from_report

    section["samples"] = {"truth": [list(s) for s in world.truth_samples], "detections": detections}
    samples = samples_from_report(report)
    section.update(evaluate_perception(samples.truth, samples.detections).as_report())
    if record_dir is not None:
        for name, frames in (
            ("perception_truth", samples.truth),
            ("perception_detections", samples.detections),
        ):
            (record_dir / f"{name}.jsonl").write_text(frames_to_jsonl(frames), encoding="utf-8")


def _plant_fault(plant: Plant, request: FaultRequest) -> Callable[[], None]:
    spec = FAULTS[request.name]
    return lambda: spec.apply(plant, request, plant.t0_s)


def _finish(process: multiprocessing.process.BaseProcess, plant: Plant, code: int) -> int:
    process.join(10.0)
    if process.is_alive():
        log.error("controller process did not exit: killing it")
        process.kill()
        process.join(5.0)
        code = EXIT_CRASHED
    elif process.exitcode not in (0, None):
        code = EXIT_CRASHED
    plant.stop()
    return code


def summary(report: dict[str, Any], code: int, report_path: Path | None) -> str:
    """A few lines for the terminal: what ran, the loops' figures, where the report is."""
    if not report:
        return f"bench: the controller produced no report; exit code {code}"
    lines = [
        f"bench: scenario {report['scenario']}, {report['duration_s']:.1f} s, seed "
        f"{report['seed']}, controller {'OK' if code == 0 else 'FAILED'} (exit {code})",
        f"  {'loop':<11}{'rate Hz':>9}{'period p50/p99/max ms':>25}{'exec p99 ms':>13}"
        f"{'overruns':>10}",
    ]
    for name, loop in report.get("loops", {}).items():
        period = loop["period_ms"]
        figures = "/".join(
            "—" if period[k] is None else f"{period[k]:.2f}" for k in ("p50", "p99", "max")
        )
        rate = "—" if loop["rate_hz"] is None else f"{loop['rate_hz']:.1f}"
        exec_p99 = loop["exec_ms"]["p99"]
        lines.append(
            f"  {name:<11}{rate:>9}{figures:>25}"
            f"{'—' if exec_p99 is None else f'{exec_p99:.3f}':>13}{loop['overruns']:>10}"
        )
    topics = report.get("topics", {})
    if topics:
        lines.append(
            "  topics: "
            + ", ".join(
                f"{name} {t['count']} @ {t['rate_hz'] or 0:.1f} Hz" for name, t in topics.items()
            )
        )
    lines.extend(outcome_lines(report))
    if report_path is not None:
        lines.append(f"  report: {report_path}")
    return "\n".join(lines)
