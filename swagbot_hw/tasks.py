"""The task table: every thread of the controller, its trigger, priority and budget, in one place.

Like ArduPilot Rover's scheduler table, this is the architecture on one screen. A new
component plugs in by adding its row here and its body in `swagbot_hw.app` (see
`docs/architecture.md`). `swagbot tasks [--config FILE]` prints it.
"""

from __future__ import annotations

from dataclasses import dataclass

from swagbot_hw.config import SwagbotConfig
from swagbot_hw.config.runtime import LoopSettings
from swagbot_hw.runtime.priority import Priority


@dataclass(frozen=True)
class TaskSpec:
    """One thread of the controller.

    `rate_hz` is None for a task triggered by data (a driver's receive thread); its
    `trigger` then says by what. `critical` tasks must be healthy for systemd's watchdog to be
    fed, and their death stops the robot and ends the process.
    """

    name: str
    priority: Priority
    rate_hz: float | None
    budget_ms: float | None
    critical: bool
    description: str
    trigger: str = ""
    cpus: tuple[int, ...] = ()

    @property
    def budget_s(self) -> float | None:
        """Budget in seconds (None: no budget)."""
        return None if self.budget_ms is None else self.budget_ms / 1e3

    @property
    def trigger_text(self) -> str:
        """'100 Hz' for a periodic task, else what triggers it."""
        return f"{self.rate_hz:g} Hz" if self.rate_hz is not None else self.trigger


def _periodic(
    name: str, priority: Priority, loop: LoopSettings, *, critical: bool, description: str
) -> TaskSpec:
    return TaskSpec(
        name, priority, loop.rate_hz, loop.budget_ms, critical, description, cpus=loop.cpus
    )


def _driver(name: str, trigger: str, description: str, *, critical: bool = False) -> TaskSpec:
    return TaskSpec(name, Priority.DRIVERS, None, None, critical, description, trigger=trigger)


def task_table(config: SwagbotConfig) -> tuple[TaskSpec, ...]:
    """Every task the controller runs with this config, highest priority first."""
    loops = config.loops
    drivers = []
    if config.camera.enabled:
        drivers.append(
            _driver("camera", "each frame", f"{config.camera.backend} camera → camera_frames")
        )
    if config.lidar.enabled:
        drivers.append(
            _driver(
                "lidar",
                "UDP packets",
                f"{config.lidar.backend} VLP-16 → lidar_packets (queue), lidar_rotations",
            )
        )
    if config.gnss.enabled:
        drivers.append(
            _driver("gnss", "serial bytes", f"{config.gnss.backend} NMEA {config.gnss.port} → gnss")
        )
    if config.can.enabled:
        drivers.append(
            _driver(
                "can",
                "CAN frames",
                f"{config.can.interface}: module status, BMS, e-stop → wheel_status, battery",
            )
        )
    if config.mavlink.enabled:
        drivers.append(
            _driver(
                "mavlink", "datagrams", f"GCS link {config.mavlink.connection}: commands, missions"
            )
        )
    if config.imu.enabled:
        drivers.append(
            _driver("imu", "serial bytes", f"{config.imu.backend} ANPP {config.imu.port} → imu_*")
        )
    safety_tasks = []
    if config.lidar.enabled:
        safety_tasks.append(
            TaskSpec(
                "failsafe",
                Priority.SAFETY,
                None,
                None,
                True,
                "per LiDAR packet: ground, self-filter, fail-safe area → stop latch, gate at once",
                trigger="each LiDAR packet",
            )
        )
    perception_tasks = []
    if perception_runs(config):
        perception_tasks.append(
            TaskSpec(
                "perception",
                Priority.PERCEPTION,
                None,
                loops.perception.budget_ms,
                False,
                "ground → fail-safe's ground_model; clusters, fusion, tracks, static map → "
                f"tracks, occupancy at {config.perception.tracks_rate_hz:g} Hz",
                trigger="each LiDAR rotation",
            )
        )
    if detector_runs(config):
        perception_tasks.append(
            TaskSpec(
                "detector",
                Priority.PERCEPTION,
                None,
                None,
                False,
                f"{config.perception.detection.backend} 2D detector on the newest frame → "
                "detections",
                trigger="each camera frame",
            )
        )
    return (
        *safety_tasks,
        _periodic(
            "safety",
            Priority.SAFETY,
            loops.safety,
            critical=True,
            description="command gate: stop latch, staleness, limits → wheel_cmd",
        ),
        _periodic(
            "control",
            Priority.CONTROL,
            loops.control,
            critical=True,
            description="localise; AUTO: tracker → swerve (HOLD: zero speed) → wheel_cmd_request",
        ),
        _periodic(
            "supervisor",
            Priority.SUPERVISOR,
            loops.supervisor,
            critical=True,
            description="health snapshot, systemd WATCHDOG=1/STATUS, health changes to the log",
        ),
        *drivers,
        *perception_tasks,
        *(
            [
                _periodic(
                    "local_planner",
                    Priority.PLANNER,
                    loops.local_planner,
                    critical=False,
                    description=f"mode switcher; {config.planning.local.planner} from the "
                    "expected state → local plan (AUTO follows the decision)",
                )
            ]
            if local_planning_runs(config)
            else []
        ),
        *(
            [
                _periodic(
                    "telemetry",
                    Priority.TELEMETRY,
                    loops.telemetry,
                    critical=False,
                    description="MAVLink heartbeat, telemetry streams, GCS-loss failsafe",
                )
            ]
            if config.mavlink.enabled
            else []
        ),
    )


def local_planning_runs(config: SwagbotConfig) -> bool:
    """Whether the controller runs the local planner and mode switcher: AUTO can drive
    (localisation and the wheel bus) and `planning.local.planner` is a dynamic planner (the
    fail-safe-only baseline follows the long-term route without it)."""
    return (
        (config.gnss.enabled or config.imu.enabled)
        and config.can.enabled
        and config.planning.local.planner != "failsafe_only"
    )


def perception_runs(config: SwagbotConfig) -> bool:
    """Whether this controller runs the perception task (it needs the LiDAR)."""
    return config.lidar.enabled


def detector_runs(config: SwagbotConfig) -> bool:
    """Whether it runs the 2D detector (it needs perception, a camera and a backend)."""
    return (
        perception_runs(config)
        and config.camera.enabled
        and config.perception.detection.backend != "none"
    )


def format_task_table(tasks: tuple[TaskSpec, ...]) -> str:
    """The table as aligned text, one task per line."""
    header = ("task", "trigger", "priority", "budget", "critical", "what it does")
    rows = [header] + [
        (
            t.name,
            t.trigger_text,
            t.priority.describe(),
            "—" if t.budget_ms is None else f"{t.budget_ms:g} ms",
            "yes" if t.critical else "no",
            t.description,
        )
        for t in tasks
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header) - 1)]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(row[:-1], widths, strict=True))
        + "  "
        + row[-1]
        for row in rows
    )
