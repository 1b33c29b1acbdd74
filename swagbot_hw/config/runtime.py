"""Config sections of the runtime spine: loops, health, logging, process settings."""

from __future__ import annotations

from typing import Literal

from swagbot_hw.config.fields import CpuTuple, Section, setting
from swagbot_hw.errors import ConfigProblem


class LoopSettings(Section):
    """Rate and budget of one periodic task (see the task table, `swagbot tasks`)."""

    rate_hz: float = setting(50.0, "Nominal rate of the loop.", gt=0.0, le=1000.0)
    budget_ms: float = setting(
        5.0,
        "Execution-time budget per frame; a longer frame counts as a budget overrun.",
        gt=0.0,
        le=10000.0,
    )
    cpus: CpuTuple = setting((), "CPU cores the thread is pinned to (empty: no pinning).")

    def cross_check(self, path: str) -> list[ConfigProblem]:
        problems = []
        period_ms = 1000.0 / self.rate_hz
        if self.budget_ms > period_ms:
            problems.append(
                ConfigProblem(
                    f"{path}.budget_ms",
                    f"{self.budget_ms:g}",
                    f"longer than the loop period {period_ms:g} ms at {self.rate_hz:g} Hz",
                    f"budget_ms ≤ 1000 / rate_hz = {period_ms:g}",
                )
            )
        return problems


class LoopsSettings(Section):
    """Periodic tasks (DESIGN: threads, priorities, rates)."""

    safety: LoopSettings = setting(
        LoopSettings(rate_hz=100.0, budget_ms=2.0),
        "Safety thread: stop latch, watchdog checks and the command gate.",
    )
    control: LoopSettings = setting(
        LoopSettings(rate_hz=50.0, budget_ms=5.0),
        "Control thread: tracker → swerve kinematics → command gate.",
    )
    supervisor: LoopSettings = setting(
        LoopSettings(rate_hz=4.0, budget_ms=20.0),
        "Supervisor thread: health snapshot, systemd watchdog and status, health log.",
    )
    perception: LoopSettings = setting(
        LoopSettings(rate_hz=10.0, budget_ms=100.0),
        "Perception thread: at most this many rotations a second go through the whole "
        "pipeline (10 Hz: every one); the others give the fail-safe its ground model only.",
    )
    local_planner: LoopSettings = setting(
        LoopSettings(rate_hz=5.0, budget_ms=200.0),
        "Local planner and mode switcher: one 200 ms planning step (§3.3).",
    )
    telemetry: LoopSettings = setting(
        LoopSettings(rate_hz=5.0, budget_ms=50.0),
        "Telemetry thread: MAVLink position and status streams.",
    )


class HealthSettings(Section):
    """How loop and topic health is derived."""

    alive_periods: float = setting(
        10.0,
        "A loop or topic is alive while its last frame/sample is younger than this many "
        "nominal periods.",
        ge=1.0,
        le=1000.0,
    )
    rate_ok_ratio: float = setting(
        0.9,
        "A topic's rate is OK while its measured rate is at least this fraction of nominal.",
        gt=0.0,
        le=1.0,
    )
    rate_window_samples_count: int = setting(
        100,
        "Number of recent samples over which a topic's rate is measured.",
        ge=2,
        le=10000,
    )


class LoggingSettings(Section):
    """Logging: one line per event; repeated messages are rate-limited."""

    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = setting(
        "INFO", "Lowest level written to the log."
    )
    repeat_window_s: float = setting(
        5.0,
        "Identical messages from one logger are written at most once per window, then "
        "summarised with a count.",
        ge=0.0,
        le=3600.0,
    )


class RuntimeSettings(Section):
    """Process-wide settings."""

    realtime: bool = setting(
        True,
        "Try SCHED_FIFO priorities for the high-priority threads (falls back to nice "
        "values when not permitted, and says so once).",
    )
    gc_freeze: bool = setting(
        True,
        "Move start-up objects out of the garbage collector's reach (gc.freeze) so "
        "collections stay short inside the loops.",
    )
    gil_switch_interval_ms: float = setting(
        1.0,
        "Python's GIL switch interval (sys.setswitchinterval): how long a woken loop thread "
        "may wait for a CPU-bound thread to drop the GIL (CPython's default is 5 ms; see "
        "BENCHMARKS.md).",
        ge=0.1,
        le=100.0,
    )
    shutdown_deadline_s: float = setting(
        3.0,
        "One deadline for every thread to stop after SIGTERM/SIGINT.",
        gt=0.0,
        le=60.0,
    )
