"""The composition root: builds one controller from a config and runs it.

`swagbot run` and the controller side of `swagbot bench` both call `run_controller`, so the
bench exercises exactly what runs on the robot. Threads and wiring live here; the algorithms
they call live in `drivers`, `control`, `planning`, `perception` and `safety`.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import TYPE_CHECKING, Any

from drivers.mavlink_link import GcsLink, LinkCallbacks, LinkSources
from drivers.mavlink_vehicle import (
    ArmRequest,
    Decision,
    ManualInput,
    Mode,
    ModeRequest,
    SimpleVehicle,
)
from safety.failsafe import SOURCE as FAILSAFE_SOURCE
from safety.failsafe import FailSafe
from safety.gate import CommandGate
from safety.stop_latch import StopLatch
from safety.stop_timeline import StopTimeline
from safety.watchdog import Action, Check, Failsafe, Rule, Watchdog, WatchdogEvent
from safety.zones import failsafe_area
from swagbot_hw.autopilot import Autopilot
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.messages import (
    Battery,
    Detections,
    Mission,
    PointBatch,
    SafetyState,
    Twist,
    WheelCommand,
    WheelStatus,
)
from swagbot_hw.mission_planner import MissionPlanner, make_mission_planner
from swagbot_hw.runtime.driver_runner import Source, SourceRunner
from swagbot_hw.runtime.health import HealthRegistry, HealthSnapshot
from swagbot_hw.runtime.sd_notify import SystemdNotifier
from swagbot_hw.runtime.task_thread import TaskThread
from swagbot_hw.runtime.topics import QueueTopic, Topic, TopicBus
from swagbot_hw.tasks import (
    TaskSpec,
    detector_runs,
    local_planning_runs,
    perception_runs,
    task_table,
)

if TYPE_CHECKING:
    from swagbot_hw.local_planning import LocalPlanning
    from swagbot_hw.perception_task import DetectorTask, PerceptionTask

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_FAILED = 1


class Controller:
    """Every task, topic and health item of one controller, and its start/stop sequence."""

    def __init__(
        self,
        config: SwagbotConfig,
        *,
        notifier: SystemdNotifier | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.clock = clock
        self.stop_event = threading.Event()
        self.finished = threading.Event()
        self.shutdown_reason = ""
        self.notifier = notifier or SystemdNotifier()
        self.bus = TopicBus(clock, config.health.rate_window_samples_count)
        self.health = HealthRegistry(
            config.health.alive_periods, config.health.rate_ok_ratio, clock
        )
        self.latch = StopLatch(clock)
        self.gate = CommandGate(config.safety.gate, self.latch)
        self.stops = StopTimeline(self.latch)
        self._gate_lock = threading.Lock()
        self.wheel_can: Any = None
        self.swerve: Any = None
        self.wheel_status: Topic[WheelStatus] | None = None
        self.battery: Topic[Battery] | None = None
        loops = config.loops
        self.wheel_cmd_request = self.bus.declare(
            "wheel_cmd_request", WheelCommand, loops.control.rate_hz
        )
        self.wheel_cmd = self.bus.declare("wheel_cmd", WheelCommand, loops.safety.rate_hz)
        self.safety_state = self.bus.declare("safety_state", SafetyState, loops.safety.rate_hz)
        self.health.add_topic(self.wheel_cmd, critical=True)
        self.health.add_topic(self.wheel_cmd_request, critical=False)
        self.ready = threading.Event()
        self._notify_lock = threading.Lock()
        self._last_health: HealthSnapshot | None = None
        self._last_summary = ""
        self.sources: dict[str, SourceRunner] = {}
        self.lidar_packets: QueueTopic[PointBatch] | None = None
        self.lidar_rotations: QueueTopic[PointBatch] | None = None
        self._add_sources()
        self.failsafe = self._make_failsafe()
        self.vehicle = SimpleVehicle()
        self.mission = self.bus.declare("mission", Mission, None)
        self.manual_input = self.bus.declare("manual_input", ManualInput, None)
        self.autopilot = self._make_autopilot()
        self.detector: DetectorTask | None = None
        self.perception = self._make_perception()
        self.local_planning = self._make_local_planning()
        self.gcs = self._make_gcs()
        self.watchdog = Watchdog(self._watchdog_rules(), self.latch, self._announce)
        steps = {
            "safety": self._safety_step,
            "control": self._control_step,
            "supervisor": self._supervisor_step,
        }
        bodies: dict[str, Callable[[threading.Event], None]] = {
            name: runner.run for name, runner in self.sources.items()
        }
        if self.failsafe is not None:
            bodies["failsafe"] = self._failsafe_body
        if self.perception is not None:
            bodies["perception"] = self.perception.run
        if self.detector is not None:
            bodies["detector"] = self.detector.run
        if self.gcs is not None:
            steps["telemetry"] = self._telemetry_step
        if self.local_planning is not None:
            planning = self.local_planning

            def local_planner_step() -> None:
                planning.step(self.clock())

            steps["local_planner"] = local_planner_step
        self._closers: list[tuple[str, Callable[[], None]]] = []
        if self.mission_planner is not None:
            self._closers.append(("planner", self.mission_planner.close))
        if self.local_planning is not None:
            self._closers.append(("local planner", self.local_planning.close))
        self.tasks: dict[str, TaskThread] = {}
        for spec in task_table(config):
            self.tasks[spec.name] = self._make_task(spec, steps.get(spec.name), bodies)

    def _add_sources(self) -> None:
        """One driver source per enabled device, each publishing to its topic."""
        config, clock = self.config, self.clock
        if config.camera.enabled:
            import cv2

            from drivers.camera import CameraFrame, build_camera

            # OpenCV's parallel_for would spread each frame's conversion and detection over
            # every core, beside the control loops' threads (docs/perception.md).
            cv2.setNumThreads(config.perception.detection.threads_count)

            frames = self.bus.declare(
                "camera_frames", CameraFrame, config.camera.frame_rate_hz, queue=True
            )
            self._add_source("camera", build_camera(config.camera, frames.publish, clock))
            self.health.add_topic(frames, critical=False)
        if config.gnss.enabled:
            from drivers.gnss_nmea import GnssEpoch, build_gnss

            gnss = self.bus.declare("gnss", GnssEpoch, config.gnss.rate_hz, queue=True)
            self._add_source("gnss", build_gnss(config.gnss, gnss.publish, clock))
            self.health.add_topic(gnss, critical=False)
        if config.lidar.enabled:
            self._add_lidar()
        if config.can.enabled:
            self._add_wheel_can()
        if config.imu.enabled:
            from drivers.orientus_anpp import build_imu

            publish = self._imu_topics()
            self._add_source("imu", build_imu(config.imu, publish, clock))

    def _add_lidar(self) -> None:
        from drivers.vlp16 import PositionPacket, open_lidar

        lidar = self.config.lidar
        packet_rate_hz = 1508.0 if lidar.expected_return_mode == "dual" else 754.0
        packets = self.bus.declare("lidar_packets", PointBatch, packet_rate_hz, queue=True)
        rotations = self.bus.declare("lidar_rotations", PointBatch, 10.0, queue=True)
        position = self.bus.declare("lidar_position", PositionPacket, None)
        source = open_lidar(
            lidar,
            packets.publish,
            self.clock,
            rotation_sink=rotations.publish,
            position_sink=position.publish,
        )
        self._add_source("lidar", source)
        self.health.add_check("lidar", source.health, critical=False)
        assert isinstance(packets, QueueTopic) and isinstance(rotations, QueueTopic)
        self.lidar_packets = packets
        self.lidar_rotations = rotations

    def _add_wheel_can(self) -> None:
        from control.swerve import SwerveDrive
        from drivers.can_protocol import EstopStatus, WeederStatus
        from drivers.wheel_can import WheelModulesCan

        status = self.bus.declare("wheel_status", WheelStatus, 100.0)
        battery = self.bus.declare("battery", Battery, 10.0)
        estop = self.bus.declare("estop", EstopStatus, 50.0)
        weeder = self.bus.declare("weeder_status", WeederStatus, 10.0)
        odometry = self.bus.declare("odometry", Twist, 100.0, queue=True)
        swerve = SwerveDrive.from_settings(
            self.config.can, self.config.safety.gate.max_wheel_speed_mps
        )
        routes: dict[type, Callable[[Any], None]] = {
            Battery: battery.publish,
            EstopStatus: estop.publish,
            WeederStatus: weeder.publish,
        }

        def publish(sample: Any) -> None:
            if isinstance(sample, WheelStatus):
                status.publish(sample)
                odometry.publish(swerve.odometry_from_status(sample).twist)
            else:
                route = routes.get(type(sample))
                if route is not None:
                    route(sample)

        driver = WheelModulesCan(self.config.can, publish, self.clock)
        self._add_source("can", driver)
        for name, (check, _critical) in driver.checks().items():
            # Not systemd-critical: a silent module must stop the robot (the watchdog's
            # rules do that), not make systemd restart the controller.
            self.health.add_check(name, check, critical=False)
        self.health.add_topic(status, critical=False)
        self.wheel_can = driver
        self.swerve = swerve
        self.wheel_status = status
        self.battery = battery

    def _make_autopilot(self) -> Autopilot | None:
        """Localisation (with GNSS or IMU) and, with the wheel bus, AUTO path tracking; with
        a field (`planning.field.terrain_file`) the long-term planner's process plans each
        mission (`swagbot_hw/mission_planner.py`)."""
        self.mission_planner: MissionPlanner | None = None
        if not (self.config.gnss.enabled or self.config.imu.enabled):
            return None
        self.mission_planner = make_mission_planner(self.config, self.clock)
        battery = self.battery

        def state_of_charge() -> float | None:
            sample = battery.latest() if battery is not None else None
            return sample.state_of_charge_ratio if sample is not None else None

        autopilot = Autopilot(
            self.config,
            self.bus,
            self.health,
            self.vehicle,
            self.swerve,
            self.wheel_status,
            self.clock,
            mission_planner=self.mission_planner,
            state_of_charge=state_of_charge,
            notify=self._tell_operator,
        )
        if autopilot.planning is not None:
            self.health.add_check("planner", autopilot.planning.maintain, critical=False)
        return autopilot

    def _tell_operator(self, text: str, level: str) -> None:
        """A STATUSTEXT (and the log) from the controller's own decisions."""
        log.log(logging.ERROR if level == "error" else logging.INFO, "%s", text)
        gcs = getattr(self, "gcs", None)
        if gcs is not None:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink

            severity = mavlink.MAV_SEVERITY_ERROR if level == "error" else mavlink.MAV_SEVERITY_INFO
            gcs.announce(text, severity)

    def _make_local_planning(self) -> LocalPlanning | None:
        """The local planner and mode switcher (`swagbot_hw/local_planning.py`) when AUTO can
        drive and `planning.local.planner` is a dynamic planner."""
        autopilot = self.autopilot
        if not local_planning_runs(self.config) or autopilot is None or self.swerve is None:
            return None
        from swagbot_hw.local_planner_runner import make_runner
        from swagbot_hw.local_planning import LocalPlanning

        planner = make_runner(self.config, notify=self._tell_operator)
        tracks = self.perception.tracks if self.perception is not None else None
        occupancy = self.perception.occupancy if self.perception is not None else None
        reference = autopilot.reference_path
        latch = self.latch
        planning = LocalPlanning(
            self.config,
            planner,
            robot_state=lambda: autopilot.robot_state,
            tracks=(lambda: tracks.latest()) if tracks is not None else (lambda: None),
            occupancy=(lambda: occupancy.latest()) if occupancy is not None else (lambda: None),
            route=reference.latest,
            failsafe_active=lambda: latch.held_by(FAILSAFE_SOURCE),
            notify=self._tell_operator,
        )
        autopilot.local_planning = planning
        if self.config.planning.mode_switcher.policy_enabled:
            battery, route = self.battery, autopilot.planning

            def policy(index: int) -> None:
                sample = battery.latest() if battery is not None else None
                planning.apply_policy(
                    index,
                    sample.state_of_charge_ratio if sample is not None else None,
                    route.remaining_estimate(index) if route is not None else None,
                )

            autopilot.on_waypoint_reached = policy
        log.info("local planner: %s", planner.name)
        return planning

    def _make_perception(self) -> PerceptionTask | None:
        """The perception task on the LiDAR's rotations (and the detector on the camera's
        frames, when both run): `swagbot_hw/perception_task.py`."""
        if not perception_runs(self.config) or self.lidar_rotations is None:
            return None
        from drivers.camera import CameraCalibration, CameraFrame
        from perception.detection import detector_from_settings
        from swagbot_hw.perception_task import DetectorTask, PerceptionTask

        config = self.config
        detections: QueueTopic[Detections] | None = None
        calibration = None
        if detector_runs(config):
            frames = self.bus.get("camera_frames", CameraFrame)
            rate_hz = min(config.camera.frame_rate_hz, config.perception.detection.max_rate_hz)
            topic = self.bus.declare("detections", Detections, rate_hz, queue=True)
            assert isinstance(frames, QueueTopic) and isinstance(topic, QueueTopic)
            detections = topic
            settings = config.perception.detection
            self.detector = DetectorTask(
                detector_from_settings(settings), frames, detections, settings.max_rate_hz
            )
            calibration = CameraCalibration.from_settings(config.camera)
        return PerceptionTask(
            config,
            self.bus,
            self.health,
            self.lidar_rotations,
            detections=detections,
            calibration=calibration,
            localised=self.autopilot is not None,
        )

    def _make_gcs(self) -> GcsLink | None:
        """The MAVLink link: the GCS commands modes, arming and missions through the vehicle
        state; nothing it sends reaches the wheels but through the command gate."""
        if not self.config.mavlink.enabled:
            return None
        autopilot = self.autopilot
        link = GcsLink(
            self.config.mavlink,
            self.config,
            LinkSources(
                vehicle=self.vehicle.status,
                position=autopilot.global_position if autopilot is not None else _no_position,
                battery=self.battery.latest if self.battery is not None else _no_battery,
                health=lambda: self._last_health,
                safety=self.safety_state.latest,
                navigation=(
                    autopilot.navigation_status if autopilot is not None else _no_navigation
                ),
            ),
            LinkCallbacks(
                mode_request=self._on_mode_request,
                arm_request=self._on_arm_request,
                mission_changed=self._on_mission,
                manual_input=self.manual_input.publish,
                weeder_request=self._on_weeder_request,
                config_changed=self._on_config_changed,
            ),
            telemetry_rate_hz=self.config.loops.telemetry.rate_hz,
            health_timeout_s=10.0 / self.config.loops.supervisor.rate_hz,
            clock=self.clock,
        )
        self._add_source("mavlink", link)
        self.health.add_check("mavlink:gcs", link.gcs_check, critical=False)
        return link

    def _on_mode_request(self, request: ModeRequest) -> Decision:
        """AUTO is denied while the long-term planner refuses the mission (or its plan
        failed), with the reason and the numbers (docs/planning-mission.md)."""
        planning = self.autopilot.planning if self.autopilot is not None else None
        if request.mode is Mode.AUTO and planning is not None:
            refusal = planning.refusal()
            if refusal is not None:
                return Decision.deny(refusal)
        return self.vehicle.request_mode(request)

    def _on_arm_request(self, request: ArmRequest) -> Decision:
        """Arming is the operator's re-arm: it clears recovered failsafes that wait for one
        (e-stop, critical battery) and is denied while any failsafe is still active."""
        if request.arm:
            still_failing = self.watchdog.rearm(self.clock())
            if still_failing:
                return Decision.deny(f"failsafe active: {', '.join(still_failing)}")
        return self.vehicle.request_arm(request)

    def _on_weeder_request(self, value: float) -> Decision:
        if self.wheel_can is None:
            return Decision.deny("no weeder on this controller (can disabled)")
        from drivers.can_protocol import WeederCommand

        self.wheel_can.send_weeder(WeederCommand(self.clock(), tool_down=value > 0.0))
        return Decision.accept()

    def _on_config_changed(self, config: SwagbotConfig, key: str) -> Decision:
        """A live PARAM_SET, validated by the link exactly like the file: apply it."""
        if key == "planning.local.planner" and self.local_planning is None:
            return Decision.deny(
                f"no local planner task runs (started with {self.config.planning.local.planner},"
                f" or AUTO cannot drive): set planning.local.planner to "
                f"{config.planning.local.planner} in the config and restart"
            )
        self.config = config
        if key.startswith("safety.gate."):
            self.gate.update_settings(config.safety.gate)
        if key == "control.tracker" and self.autopilot is not None:
            self.autopilot.select_tracker(config.control.tracker)
        if key == "planning.local.planner" and self.local_planning is not None:
            self.local_planning.switch_planner(config.planning.local.planner)
        planning = self.autopilot.planning if self.autopilot is not None else None
        if key.startswith("planning.long_term.") and planning is not None:
            planning.config = config  # read when the next mission arrives
        log.info("live setting changed: %s", key)
        return Decision.accept()

    def _on_mission(self, mission: Mission) -> None:
        # The vehicle first: the plan the topic triggers sets its sequence.
        self.vehicle.mission_changed(mission)
        self.mission.publish(mission)

    def _telemetry_step(self) -> None:
        assert self.gcs is not None
        self.gcs.tick()

    def _make_failsafe(self) -> FailSafe | None:
        if self.lidar_packets is None:
            return None
        self._failsafe_queue = self.lidar_packets.subscribe("failsafe", maxlen=64)
        return make_failsafe(self.config, self.latch)

    def _failsafe_body(self, stop: threading.Event) -> None:
        # Every packet, as it arrives: a trip reaches the wheels at once, not at the next
        # safety tick.
        assert self.failsafe is not None
        queue = self._failsafe_queue
        ground_model = self.perception.ground_model if self.perception is not None else None
        while not stop.is_set():
            batch = queue.get(0.05)
            if batch is None:
                continue
            sent = self.wheel_cmd.latest()
            velocity = body_velocity_mps(sent) if sent is not None else (0.0, 0.0)
            ground = ground_model.latest() if ground_model is not None else None
            if self.failsafe.on_packet(batch, velocity, self.clock(), ground).changed:
                self._gate_tick()

    def _imu_topics(self) -> Callable[[Any], None]:
        return imu_topics(self.config, self.bus, self.health)

    def _add_source(self, name: str, source: Source, *, critical: bool = False) -> None:
        runner = SourceRunner(name, source, clock=self.clock)
        self.sources[name] = runner
        self.health.add_check(f"driver:{name}", lambda _now: runner.status(), critical=critical)

    def _make_task(
        self,
        spec: TaskSpec,
        step: Callable[[], None] | None,
        bodies: dict[str, Callable[[threading.Event], None]],
    ) -> TaskThread:
        task = TaskThread(
            spec,
            step=step,
            body=None if step is not None else bodies[spec.name],
            stop=self.stop_event,
            on_death=self._on_task_death,
            realtime=self.config.runtime.realtime,
        )
        if task.loop is not None:
            self.health.add_loop(task.loop, critical=spec.critical)
        self.health.add_thread(spec.name, task.status, critical=spec.critical)
        return task

    @property
    def mode(self) -> str:
        """The vehicle's mode name (HOLD until the GCS asks for another)."""
        return str(self.vehicle.status().mode.name)

    # --- task bodies -------------------------------------------------------------------------

    def _safety_step(self) -> None:
        state = self.watchdog.update(self.clock())
        self.gate.set_slow("; ".join(state.reasons) if state.action == Action.SLOW else "")
        if state.action >= Action.DISARM and self.vehicle.status().armed:
            self.vehicle.request_arm(ArmRequest(arm=False, source="watchdog"))
        self._gate_tick()

    def _watchdog_rules(self) -> list[Rule]:
        """One rule per watched source that this controller has (docs/safety.md)."""
        settings = self.config.safety.watchdog
        persist, recover = settings.persist_s, settings.recover_s
        stop = ((0.0, Action.STOP),)
        names = {item.name for item in self.health.snapshot(0.0).items}

        def all_of(*items: str) -> Check:
            present = [name for name in items if name in names]

            def check(now: float) -> tuple[bool, str]:
                failing = [(n, self.health.check(n, now)) for n in present]
                bad = [f"{n}: {detail}" for n, (ok, detail) in failing if not ok]
                return (not bad, "; ".join(bad) or "ok")

            return check

        rules = [Rule(Failsafe.CONTROL, "control", all_of("loop:control"), persist, stop, recover)]
        if "lidar" in names:
            rules.append(Rule(Failsafe.LIDAR, "lidar", all_of("lidar"), persist, stop, recover))
        if self.failsafe is not None:
            queue = self._failsafe_queue
            seen = {"dropped": 0, "at_s": -math.inf}

            def failsafe_keeping_up(now: float) -> tuple[bool, str]:
                # A packet the fail-safe dropped is a packet it never checked for obstacles.
                if queue.dropped > seen["dropped"]:
                    seen["dropped"], seen["at_s"] = queue.dropped, now
                if now - seen["at_s"] < 1.0:
                    return False, f"fail-safe fell behind: {queue.dropped} packets unchecked"
                return True, "ok"

            rules.append(
                Rule(Failsafe.LIDAR, "failsafe_queue", failsafe_keeping_up, 0.0, stop, recover)
            )
        if "can:link" in names:
            modules = [n for n in names if n.startswith("can:module:")]
            rules.append(
                Rule(
                    Failsafe.WHEEL_MODULES,
                    "wheel_modules",
                    all_of("can:link", *sorted(modules)),
                    persist,
                    stop,
                    recover,
                )
            )
        # E-stop and a critical battery disarm: the stop releases when the source is healthy
        # again, but the wheels stay stopped (the gate stops a disarmed robot) until the
        # operator arms again — that is the re-arm.
        disarm = ((0.0, Action.DISARM),)
        if "can:estop" in names:
            rules.append(
                Rule(Failsafe.ESTOP, "estop", all_of("can:estop"), persist, disarm, recover)
            )
        if "topic:gnss" in names:
            rules.append(
                Rule(
                    Failsafe.GNSS,
                    "gnss",
                    all_of("topic:gnss"),
                    persist,
                    ((0.0, Action.SLOW), (settings.gnss_stop_after_s, Action.STOP)),
                    recover,
                )
            )
        if "topic:imu_system_state" in names:
            rules.append(
                Rule(
                    Failsafe.IMU,
                    "imu",
                    all_of("topic:imu_system_state"),
                    persist,
                    ((0.0, Action.SLOW), (1.0, Action.STOP)),
                    recover,
                )
            )
        if self.autopilot is not None:
            rules.extend(self._autopilot_rules(persist, recover))
        if self.battery is not None:
            battery = self.battery
            critical = settings.battery_critical_ratio

            def battery_ok(now: float) -> tuple[bool, str]:
                sample = battery.latest()
                if sample is None or sample.state_of_charge_ratio >= critical:
                    return True, "ok"  # a silent BMS is the wheel bus rule's business
                return False, f"state of charge {sample.state_of_charge_ratio:.0%} < {critical:.0%}"

            rules.append(
                Rule(
                    Failsafe.BATTERY,
                    "battery",
                    battery_ok,
                    10.0 * persist,
                    disarm,
                    recover,
                )
            )
        return rules

    def _autopilot_rules(self, persist: float, recover: float) -> list[Rule]:
        """In AUTO: a lost localisation and a tracker without a usable twist stop the robot
        (a fallback is not a failure: RHEC → pure pursuit only shows in health)."""
        autopilot = self.autopilot
        assert autopilot is not None
        stop = ((0.0, Action.STOP),)

        def pose_ok(now: float) -> tuple[bool, str]:
            if self.mode != "AUTO":
                return True, "ok"
            health = autopilot.localiser.health(now)
            if health.state.value == "lost":
                return False, f"localisation lost: {health.reason}"
            return True, "ok"

        def tracker_ok(now: float) -> tuple[bool, str]:
            if autopilot.tracker_failed(now):
                return False, autopilot.tracker_check(now)[1]
            return True, "ok"

        rules = [
            Rule(Failsafe.POSE, "pose", pose_ok, persist, stop, recover),
            Rule(Failsafe.TRACKER, "tracker", tracker_ok, persist, stop, recover),
        ]
        planning = autopilot.planning
        if planning is not None:
            rules.append(Rule(Failsafe.PLANNER, "planner", planning.check, persist, stop, recover))
        return rules

    def _failsafe_counters(self) -> dict[str, Any]:
        """How the fail-safe kept up: a packet it dropped is a packet it never checked."""
        if self.failsafe is None:
            return {}
        queue = self._failsafe_queue
        return {
            "failsafe": {
                "packets": self.failsafe.packets,
                "trips": self.failsafe.trips,
                "ground_model_packets": self.failsafe.ground_model_packets,
                "plane_packets": self.failsafe.plane_packets,
                "stale_ground_models": self.failsafe.stale_ground_models,
                "dropped_packets": queue.dropped,
                "max_queue_depth": queue.max_depth,
            }
        }

    def _safety_events(self, t0_s: float) -> list[dict[str, Any]]:
        """Latch trips and clears, plus the watchdog's SLOW triggers (which set no latch)."""
        events = self.stops.report(t0_s)
        for event in self.watchdog.events:
            if event.kind in ("trigger", "escalate") and event.action == Action.SLOW:
                events.append(
                    {
                        "t_s": round(event.stamp_s - t0_s, 4),
                        "source": f"watchdog:{event.source}",
                        "reason": event.detail,
                        "action": "slow",
                        "time_to_zero_speed_s": None,
                        "gate_stop_s": None,
                    }
                )
        return sorted(events, key=lambda e: float(e["t_s"]))

    def _announce(self, event: WatchdogEvent) -> None:
        log.warning("%s", event.text)
        if self.gcs is not None:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink

            severity = (
                mavlink.MAV_SEVERITY_INFO
                if event.kind == "clear"
                else (mavlink.MAV_SEVERITY_WARNING)
            )
            self.gcs.announce(event.text, severity)

    def _gate_tick(self) -> None:  # the safety thread, the fail-safe on a trip, and shutdown
        with self._gate_lock:  # one command at a time reaches the bus, in order
            now = self.clock()
            # Nothing moves unless armed; without a GCS link nothing can arm, so nothing moves.
            armed = self.vehicle.status().armed
            result = self.gate.filter(self.wheel_cmd_request.latest(), now, armed)
            self.wheel_cmd.publish(result.command)
            if self.wheel_can is not None:
                self.wheel_can.send_command(result.command, now)
            self.stops.observe(result, now)
        self.safety_state.publish(
            SafetyState(now, self.latch.active, self.latch.reasons(), result.note)
        )

    def _control_step(self) -> None:
        now = self.clock()
        if self.autopilot is not None:
            command = self.autopilot.step(now)  # localises in every mode; tracks in AUTO
            if command is not None and self.swerve is not None:
                self.wheel_cmd_request.publish(command)
                return
        if self.mode == "MANUAL" and self.swerve is not None:
            self._manual_step()
            return
        # HOLD (RETURN until it has a planner, AUTO without wheels): zero wheel speed, and the
        # steering held where the gate last put it (turning a wheel on the spot is motion too).
        sent = self.wheel_cmd.latest()
        angles = sent.steer_angles_rad() if sent is not None else (0.0, 0.0, 0.0, 0.0)
        self.wheel_cmd_request.publish(WheelCommand.stopped(self.clock(), angles, "hold"))

    def _manual_step(self) -> None:
        """MANUAL: the GCS joystick as a body twist, through swerve, to the gate (which
        limits it like any command). Stale input counts as released sticks."""
        settings = self.config.manual
        now = self.clock()
        stick = self.manual_input.fresh(settings.input_timeout_s, now)
        forward, lateral, yaw = (
            (stick.forward_ratio, stick.lateral_ratio, stick.yaw_ratio) if stick else (0, 0, 0)
        )
        status = self.wheel_status.latest() if self.wheel_status is not None else None
        angles = (
            tuple(m.steer_angle_rad for m in status.modules) if status is not None else (0.0,) * 4
        )
        setpoints = self.swerve.setpoints(
            forward * settings.max_speed_mps,
            -lateral * settings.max_speed_mps,  # MAVLink y is right-positive, ours left
            -math.radians(yaw * settings.max_yaw_rate_degps),  # r is clockwise-positive
            angles,
        )
        self.wheel_cmd_request.publish(setpoints.to_command(now, source="manual"))

    def _supervisor_step(self) -> None:
        snapshot = self.health.snapshot()
        self._last_health = snapshot
        summary = snapshot.summary()
        with self._notify_lock:  # nothing after STOPPING=1
            if self.finished.is_set():
                return
            if snapshot.critical_ok and not self.ready.is_set():
                # Ready means every critical loop has run and every critical topic flows.
                self.ready.set()
                self.notifier.ready()
                log.info("controller ready")
            if summary != self._last_summary:
                if snapshot.critical_ok:
                    log.info("health: %s", summary)
                else:
                    log.warning("health: %s", summary)
                self._last_summary = summary
                self.notifier.status(f"mode {self.mode}; {summary}")
            if snapshot.critical_ok and self.ready.is_set() and self.notifier.due(snapshot.stamp_s):
                self.notifier.watchdog(snapshot.stamp_s)

    def _on_task_death(self, name: str, error: BaseException) -> None:
        self.latch.trip(f"task:{name}", f"task {name} died: {type(error).__name__}: {error}")
        self.request_shutdown(f"task {name} died")

    # --- lifecycle ---------------------------------------------------------------------------

    def add_closer(self, name: str, close: Callable[[], None]) -> None:
        """Run `close` at shutdown after every thread has stopped (flush a recording, close a
        port). Closers run in reverse order of registration; one that raises is logged and
        the others still run."""
        self._closers.append((name, close))

    def start(self) -> None:
        """Start every task. The supervisor tells systemd READY=1 once health is good."""
        if self.config.runtime.gc_freeze:
            gc.collect()
            gc.freeze()
        ping_s = self.notifier.watchdog_ping_period_s
        supervisor_s = 1.0 / self.config.loops.supervisor.rate_hz
        if ping_s is not None and supervisor_s > ping_s:
            log.warning(
                "systemd wants WATCHDOG=1 every %.3f s but the supervisor runs every %.3f s: "
                "raise loops.supervisor.rate_hz or WatchdogSec",
                ping_s,
                supervisor_s,
            )
        self.notifier.status(f"mode {self.mode}; starting")
        for task in self.tasks.values():
            task.start()
        log.info(
            "controller started: %s",
            ", ".join(f"{name} ({task.spec.trigger_text})" for name, task in self.tasks.items()),
        )

    def request_shutdown(self, reason: str) -> None:
        """Ask the controller to shut down (from a signal handler, a task or the bench)."""
        if not self.finished.is_set():
            self.shutdown_reason = reason
            self.finished.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until shutdown is requested; True if it was."""
        return self.finished.wait(timeout_s)

    def shutdown(self) -> int:
        """Stop latch first, zero wheel commands, join every thread against one deadline,
        then run the closers (flush recordings, close ports).

        Returns the exit code: 0, or 1 if a task died or did not stop in time.
        """
        reason = self.shutdown_reason or "shutdown requested"
        self.latch.trip("shutdown", reason)
        with self._notify_lock:
            self.finished.set()
            self.notifier.stopping()
        self._gate_tick()  # the latch is set: this publishes zero speed through the gate
        self.stop_event.set()
        deadline = self.clock() + self.config.runtime.shutdown_deadline_s
        stuck = [
            name
            for name, task in self.tasks.items()
            if not task.join(max(0.0, deadline - self.clock()))
        ]
        died = [name for name, task in self.tasks.items() if task.died is not None]
        for name in stuck:
            log.error("task %s did not stop within the shutdown deadline", name)
        for name, close in reversed(self._closers):
            try:
                close()
            except Exception:
                log.exception("closing %s failed", name)
        self.notifier.close()
        code = EXIT_FAILED if stuck or died else EXIT_OK
        log.info("controller stopped (%s), exit code %d", reason, code)
        return code

    def report(self, t0_s: float = 0.0) -> dict[str, Any]:
        """The controller's share of the bench report: loops, topics, drivers and stops, as
        measured; event times relative to `t0_s` (the bench's controller-ready time)."""
        now = self.clock()
        return {
            "loops": {
                name: task.loop.stats().as_report()
                for name, task in self.tasks.items()
                if task.loop is not None
            },
            "topics": {topic.name: topic.stats(now).as_report() for topic in self.bus},
            "drivers": {name: runner.counters() for name, runner in self.sources.items()},
            "safety": {"events": self._safety_events(t0_s), **self._failsafe_counters()},
            "mavlink": {"link": self.gcs.counters()} if self.gcs is not None else {},
            **(self.autopilot.report() if self.autopilot is not None else {}),
            **({"can": self.wheel_can.counters()} if self.wheel_can is not None else {}),
            **({"perception": self._perception_report(t0_s)} if self.perception else {}),
        }

    def _perception_report(self, t0_s: float) -> dict[str, Any]:
        assert self.perception is not None
        section = self.perception.report(t0_s)
        if self.detector is not None:
            section["detector"] = self.detector.report()
        return section


def _no_position() -> None:
    return None


def _no_battery() -> None:
    return None


def _no_navigation() -> None:
    return None


def make_failsafe(config: SwagbotConfig, latch: StopLatch) -> FailSafe:
    """The per-packet fail-safe as configured, driving `latch`."""
    area = config.safety.failsafe_area
    extrinsic = config.lidar.extrinsic
    return FailSafe(
        config.safety.failsafe,
        failsafe_area(
            config.robot.body_radius_m,
            area.semicircle_radius_m,
            area.sector_angle_deg,
            area.sector_base_radius_m,
            area.sector_speed_gain_s,
        ),
        latch,
        (extrinsic.x_m, extrinsic.y_m),
    )


def imu_topics(
    config: SwagbotConfig, bus: TopicBus, health: HealthRegistry
) -> Callable[[Any], None]:
    """One topic per streamed ANPP packet (`imu_system_state`, …); the sink routes by type."""
    from drivers import anpp_codec

    kinds = {
        "system_state_rate_hz": anpp_codec.SystemState,
        "unix_time_rate_hz": anpp_codec.UnixTime,
        "status_rate_hz": anpp_codec.Status,
        "raw_sensors_rate_hz": anpp_codec.RawSensors,
        "acceleration_rate_hz": anpp_codec.Acceleration,
        "euler_orientation_rate_hz": anpp_codec.EulerOrientation,
        "quaternion_orientation_rate_hz": anpp_codec.QuaternionOrientation,
        "angular_velocity_rate_hz": anpp_codec.AngularVelocity,
    }
    routes: dict[type, Callable[[Any], None]] = {}
    for key, rate_hz in config.imu.packets.enabled().items():
        kind = kinds[key]
        topic: Topic[Any] = bus.declare(
            f"imu_{key.removesuffix('_rate_hz')}", kind, rate_hz, queue=True
        )
        health.add_topic(topic, critical=False)
        routes[kind] = topic.publish

    def publish(sample: Any) -> None:
        route = routes.get(type(sample))
        if route is not None:  # packets nobody asked for are counted by the driver
            route(sample)

    return publish


def body_velocity_mps(command: WheelCommand) -> tuple[float, float]:
    """The body's planar velocity implied by the wheel commands (mean of the module velocity
    vectors: exact for translation, the direction of travel the fail-safe needs)."""
    vx = sum(m.wheel_speed_mps * math.cos(m.steer_angle_rad) for m in command.modules) / 4.0
    vy = sum(m.wheel_speed_mps * math.sin(m.steer_angle_rad) for m in command.modules) / 4.0
    return vx, vy


def log_effective_config(config: SwagbotConfig) -> None:
    """Log the effective config once, on one line."""
    log.info(
        "effective config: %s",
        json.dumps(config.model_dump(mode="json"), separators=(",", ":"), sort_keys=True),
    )


def install_signal_handlers(request_shutdown: Callable[[str], None]) -> None:
    """SIGTERM and SIGINT call `request_shutdown(signal name)` (main thread only)."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        request_shutdown(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


@dataclass
class ControllerHooks:
    """What a caller of `run_controller` may add around the shared sequence (the bench does)."""

    on_built: Callable[[Controller], None] | None = None
    on_started: Callable[[Controller], None] | None = None
    poll: Callable[[Controller], None] | None = None
    on_finished: Callable[[Controller, int], None] | None = None
    poll_period_s: float = 0.5


def run_controller(config: SwagbotConfig, hooks: ControllerHooks | None = None) -> int:
    """What `swagbot run` does: build, start, wait for a signal or a task death, shut down.

    The bench's controller process runs this same function with hooks that report readiness,
    listen for the bench's stop and send the report back.
    """
    hooks = hooks or ControllerHooks()
    # Handlers first: building the controller takes seconds on a loaded machine, and a
    # SIGINT then must not be lost (it was: the process ran on after the operator's ^C).
    early: list[str] = []
    install_signal_handlers(early.append)
    log_effective_config(config)
    sys.setswitchinterval(config.runtime.gil_switch_interval_ms / 1e3)
    controller = Controller(config)
    install_signal_handlers(controller.request_shutdown)
    if early:
        controller.request_shutdown(early[0])
    if hooks.on_built:
        hooks.on_built(controller)
    controller.start()
    if hooks.on_started:
        hooks.on_started(controller)
    while not controller.wait(hooks.poll_period_s):
        if hooks.poll:
            hooks.poll(controller)
    code = controller.shutdown()
    if hooks.on_finished:
        hooks.on_finished(controller, code)
    return code
