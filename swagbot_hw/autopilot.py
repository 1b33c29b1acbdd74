"""AUTO mode's wiring: localisation → reference path → tracker → swerve → command request.

Runs inside the control task, once per control tick (`step`), so the localiser and the
trackers are only ever touched by one thread:

1. **localisation**: drains every GNSS epoch, IMU sample and odometry twist that arrived since
   the last tick (in stamp order) into the localiser, publishes `pose`;
2. **reference path**: when AUTO starts (or a new mission arrives), the route
   (`swagbot_hw/mission_route.py`): with a long-term planner (`planning.field.terrain_file`)
   the planned legs joined, in the planned order; without one, ArduPilot Rover's straight
   legs between the remaining waypoints in upload order.
   A new mission is planned as soon as it arrives, in every mode, so a refusal reaches the
   operator before AUTO (docs/planning-mission.md);
3. **tracker**: `control.tracker` (pure pursuit or RHEC, switchable at runtime) turns pose and
   path into a body twist; the twist goes through swerve kinematics into `wheel_cmd_request`
   — the command gate still decides what reaches the wheels;
4. **progress**: a waypoint counts as reached when the robot is within its acceptance radius or
   has passed it along the path; the route's last one when the tracker reports the goal
   reached. The vehicle state moves on in the mission's sequence (MISSION_CURRENT /
   ITEM_REACHED go out through the link), and the mission ends in HOLD.

Outside AUTO it only localises. Health: `localisation` (ok / degraded / lost) and `tracker`
checks feed the watchdog (`docs/safety.md`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

from control.swerve import SwerveDrive
from control.tracker import PathGeometry, Tracker, TrackerOutput, TrackerStatus, zero_output
from drivers.anpp_codec import AnppSample
from drivers.gnss_nmea import Fix, GnssEpoch
from drivers.mavlink_vehicle import (
    GlobalPosition,
    Mode,
    ModeRequest,
    NavigationStatus,
    SimpleVehicle,
)
from planning.local.base import LocalPlan, RobotState
from planning.mode_switcher import Reference
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.errors import SwagbotError
from swagbot_hw.local_planning import LocalPlanning, plan_path
from swagbot_hw.messages import (
    Mission,
    MissionPlan,
    Path,
    PlanStatus,
    Pose,
    Twist,
    WheelCommand,
    WheelStatus,
)
from swagbot_hw.mission_planner import MissionPlanner
from swagbot_hw.mission_route import (
    MissionPlanning,
    Segment,
    Target,
    planned_route,
    straight_route,
)
from swagbot_hw.runtime.health import HealthRegistry
from swagbot_hw.runtime.stats import RollingStats
from swagbot_hw.runtime.topics import QueueTopic, Subscription, Topic, TopicBus

log = logging.getLogger(__name__)

#: GPS_FIX_TYPE for the fix qualities (MAVLink: 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed).
_FIX_TYPES = {"rtk_fixed": 6, "rtk_float": 5, "dgps": 4, "autonomous": 3}


def build_trackers(config: SwagbotConfig, swerve: SwerveDrive) -> dict[str, Tracker]:
    """Every tracker the config can select, by name (RHEC falls back to pure pursuit)."""
    from control.pure_pursuit import PurePursuitTracker
    from control.rhec import RhecTracker

    control = config.control
    pure_pursuit = PurePursuitTracker.for_swerve(control.pure_pursuit, swerve)
    fallback = PurePursuitTracker.for_swerve(control.pure_pursuit, swerve)
    tick_s = 1.0 / config.loops.control.rate_hz
    rhec = RhecTracker(control.rhec, swerve, fallback, tick_s=tick_s)
    return {"pure_pursuit": pure_pursuit, "rhec": rhec}


def _decimated(samples: list[Any]) -> list[Any]:
    """One fusion per sensor and tick, not one per sample: every GNSS epoch, the newest IMU
    sample of each kind, and the mean of the tick's odometry twists (stamped with the newest).

    Each EKF update costs ~0.2 ms of Python; at 100 Hz odometry and 50 Hz IMU that would be
    most of the control tick's budget, for information the tick cannot use any faster.
    """
    kept: list[Any] = []
    newest_imu: dict[type, Any] = {}
    twists: list[Twist] = []
    for sample in samples:
        if isinstance(sample, Twist):
            twists.append(sample)
        elif isinstance(sample, AnppSample):
            previous = newest_imu.get(type(sample))
            if previous is None or sample.stamp_s > previous.stamp_s:
                newest_imu[type(sample)] = sample
        else:
            kept.append(sample)
    kept.extend(newest_imu.values())
    finite = [t for t in twists if math.isfinite(t.vx_mps + t.vy_mps + t.yaw_rate_radps)]
    if finite:
        kept.append(
            Twist(
                max(t.stamp_s for t in finite),
                sum(t.vx_mps for t in finite) / len(finite),
                sum(t.vy_mps for t in finite) / len(finite),
                sum(t.yaw_rate_radps for t in finite) / len(finite),
            )
        )
    elif twists:
        kept.append(twists[-1])  # let the localiser count the bad one
    return kept


class Autopilot:
    """Localisation always; path tracking in AUTO (see the module docstring)."""

    def __init__(
        self,
        config: SwagbotConfig,
        bus: TopicBus,
        health: HealthRegistry,
        vehicle: SimpleVehicle,
        swerve: SwerveDrive | None,
        wheel_status: Topic[WheelStatus] | None,
        clock: Any,
        mission_planner: MissionPlanner | None = None,
        state_of_charge: Any = None,
        notify: Any = None,
    ) -> None:
        from control.localisation import Localisation

        self.config = config
        self.vehicle = vehicle
        self.swerve = swerve
        self.wheel_status = wheel_status
        self.clock = clock
        rate_hz = config.loops.control.rate_hz
        self.localiser = Localisation(config.control.localisation)
        self._fix_quality = "none"
        self._geoid_m = 0.0  # geoid above the ellipsoid: MAVLink altitudes are above MSL
        self.pose = bus.declare("pose", Pose, rate_hz)
        self.reference_path = bus.declare("reference_path", Path, None)
        self.mission = bus.get("mission", Mission)
        self._inputs: list[Subscription[Any]] = []
        inputs = ("gnss", "imu_system_state", "imu_euler_orientation", "odometry")
        for topic in bus:
            if topic.name in inputs and isinstance(topic, QueueTopic):
                self._inputs.append(topic.subscribe("localisation", maxlen=256))
        # Without a wheel bus the trackers are built (and testable) but never drive.
        self.trackers = build_trackers(config, swerve or SwerveDrive.from_settings(config.can))
        self.tracker_name: str = config.control.tracker
        self._lock = threading.Lock()
        self._path: Path | None = None
        self._geometry: PathGeometry | None = None
        self.stale_routes = 0
        self._waypoints_s: tuple[Target, ...] = ()
        self._mission: Mission | None = None
        self._notify = notify or (lambda text, level: log.info("%s", text))
        self.planning: MissionPlanning | None = None
        if mission_planner is not None:
            self.planning = MissionPlanning(
                config,
                mission_planner,
                bus.declare("mission_plan", MissionPlan, None),
                state_of_charge or (lambda: None),
                self._notify,
                self.vehicle.set_sequence,
            )
        self._active = False
        self.robot_state: RobotState | None = None
        #: Called with the mission item index of each waypoint reached but the last (the
        #: controller's planner policy), in the control thread.
        self.on_waypoint_reached: Callable[[int], None] | None = None
        #: The local planner and mode switcher (`swagbot_hw/local_planning.py`), when the
        #: controller runs one: AUTO follows its decisions.
        self.local_planning: LocalPlanning | None = None
        self.following = "long_term_route"
        self.follow_counts: Counter[str] = Counter()
        self._plan_path: tuple[LocalPlan, Path | None] | None = None
        self._s_hint: float | None = None
        self._last_output: TrackerOutput | None = None
        self._failure_until_s = -math.inf
        self.statuses: Counter[str] = Counter()
        self.solve_times = RollingStats(8192)
        self.fallback_notes: Counter[str] = Counter()
        self.paths_built = 0
        health.add_check("localisation", self.localisation_check, critical=False)
        health.add_check("tracker", self.tracker_check, critical=False)

    # --- runtime switches ------------------------------------------------------------------

    def select_tracker(self, name: str) -> None:
        """Switch tracker (takes effect at the next tick, from a reset state).

        Raises:
            ValueError: no such tracker.
        """
        if name not in self.trackers:
            raise ValueError(f"unknown tracker {name!r} (known: {', '.join(self.trackers)})")
        with self._lock:
            if name != self.tracker_name:
                self.trackers[name].reset()
                self.tracker_name = name
                log.info("tracker: %s", name)

    def inject_tracker_failure(self, duration_s: float) -> None:
        """Bench fault `tracker_failure`: the active tracker fails every tick for `duration_s`
        (RHEC: its solver; pure pursuit: the whole tracker)."""
        self._failure_until_s = self.clock() + duration_s
        rhec = self.trackers.get("rhec")
        if self.tracker_name == "rhec" and rhec is not None:
            ticks = round(duration_s * self.config.loops.control.rate_hz)
            rhec.inject_failure(ticks)  # type: ignore[attr-defined]

    # --- the control tick --------------------------------------------------------------------

    def localise(self, now_s: float) -> Pose | None:
        """Feed what arrived since the last tick; publish and return the pose (None until the
        localiser has initialised)."""
        samples = [sample for subscription in self._inputs for sample in subscription.drain()]
        for sample in sorted(_decimated(samples), key=lambda sample: float(sample.stamp_s)):
            if isinstance(sample, GnssEpoch):
                self.localiser.update_gnss(sample)
                if isinstance(sample, Fix):
                    self._fix_quality = sample.quality.value
                    if sample.alt_m is not None and sample.ellipsoid_height_m is not None:
                        geoid_m = sample.ellipsoid_height_m - sample.alt_m
                        if math.isfinite(geoid_m):
                            self._geoid_m = geoid_m
            elif isinstance(sample, AnppSample):
                self.localiser.update_imu(sample)
            elif isinstance(sample, Twist):
                self.localiser.update_odometry(sample)
        pose = self.localiser.pose(now_s)
        if pose is not None:
            self.pose.publish(pose)
        if pose is not None and self.local_planning is not None:
            twist = self.localiser.twist(pose.stamp_s)
            c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
            vx, vy = (
                (c * twist.vx_mps - s * twist.vy_mps, s * twist.vx_mps + c * twist.vy_mps)
                if twist is not None
                else (0.0, 0.0)
            )
            # One reference assignment: the local-planning thread reads it without a lock.
            self.robot_state = RobotState(pose.stamp_s, pose.x_m, pose.y_m, pose.yaw_rad, vx, vy)
        return pose

    def step(self, now_s: float) -> WheelCommand | None:
        """One control tick: localise; in AUTO also track. Returns the command to request
        (None outside AUTO)."""
        pose = self.localise(now_s)
        if self.planning is not None:
            self.planning.tick(self.mission.latest(), pose, self.localiser.to_local, now_s)
        status = self.vehicle.status()
        if status.mode is not Mode.AUTO or self.swerve is None:
            self._active = False
            return None
        output = self._track(pose, status.current_waypoint or 0, now_s)
        self._last_output = output
        self.statuses[output.status.value] += 1
        if output.status in (TrackerStatus.OK, TrackerStatus.FALLBACK):
            self.solve_times.add(output.solve_time_s)
        if output.status is TrackerStatus.FALLBACK and output.note:
            self.fallback_notes[output.note[:80]] += 1
        twist = output.twist
        if not all(map(math.isfinite, (twist.vx_mps, twist.vy_mps, twist.yaw_rate_radps))):
            # A tracker bug, not a motion: zero, and the watchdog's tracker rule stops.
            output = zero_output(now_s, TrackerStatus.FAILED, f"non-finite twist {twist}")
            self._last_output = output
            self.statuses["non_finite"] += 1
            twist = output.twist
        return self._command(twist, now_s, f"auto:{self.tracker_name}")

    def _track(self, pose: Pose | None, current: int, now_s: float) -> TrackerOutput:
        if pose is None:
            return zero_output(now_s, TrackerStatus.FAILED, "no pose")
        mission = self.mission.latest()
        if mission is None or not mission.waypoints:
            return zero_output(now_s, TrackerStatus.NO_PATH, "no mission")
        if not self._active or self._mission is not mission:
            waiting = self._start(mission, pose, current, now_s)
            if waiting is not None:
                return waiting
        elif self.planning is not None:
            replanned = self.planning.fresh_route()
            if replanned is not None and replanned.order[:1] not in ((), (current,)):
                # Asked before the robot reached the waypoint it starts with: driving it
                # would take the robot back. The route in use stays; counted.
                self.stale_routes += 1
                log.info(
                    "replanned route from waypoint %d dropped: now at %d",
                    replanned.order[0],
                    current,
                )
            elif replanned is not None:
                waiting = self._take_route(mission, replanned, now_s)
                if waiting is not None:
                    return waiting
        assert self._path is not None and self._geometry is not None
        if now_s < self._failure_until_s and self.tracker_name != "rhec":
            return zero_output(now_s, TrackerStatus.FAILED, "injected tracker failure")
        reference = self._reference(now_s)
        if isinstance(reference, TrackerOutput):
            self._follow("hold")
            self._progress(pose, reference)
            return reference
        path, speed_mps, dynamic = reference
        self._follow("dynamic_plan" if dynamic else "long_term_route")
        with self._lock:
            tracker = self.trackers[self.tracker_name]
        try:
            output = tracker.update(pose, path, speed_mps)
        except Exception as error:  # a tracker bug must stop the robot, not the control loop
            log.exception("tracker %s raised", self.tracker_name)
            return zero_output(now_s, TrackerStatus.FAILED, f"{type(error).__name__}: {error}")
        # The end of a dynamic plan is not the mission's end: only the route's says so.
        self._progress(
            pose, output if not dynamic else dataclasses.replace(output, status=TrackerStatus.OK)
        )
        return output

    def _reference(self, now_s: float) -> tuple[Path, float, bool] | TrackerOutput:
        """What AUTO follows this tick: (path, speed, is the dynamic plan), or a zero output
        (hold, or a stop for a stale or missing decision)."""
        assert self._path is not None
        route_speed = self._path.speed_mps
        if self.local_planning is None:
            return self._path, route_speed, False
        decision = self.local_planning.latest()
        if decision is None:
            return zero_output(now_s, TrackerStatus.NO_PATH, "waiting for the mode switcher")
        age_s = now_s - decision.stamp_s
        if age_s > self.local_planning.stale_after_s:
            return zero_output(
                now_s,
                TrackerStatus.FAILED,
                f"mode switcher decision {age_s:.2f} s old "
                f"(limit {self.local_planning.stale_after_s:.2f} s)",
            )
        ratio = max(0.0, min(1.0, decision.speed_ratio_at(now_s)))
        if decision.reference is Reference.HOLD or ratio <= 0.0:
            return zero_output(now_s, TrackerStatus.NO_PATH, f"hold: {decision.reason}")
        if decision.reference is Reference.DYNAMIC_PLAN:
            path = self._dynamic_path(decision.dynamic_plan, now_s)
            if path is None:
                return zero_output(now_s, TrackerStatus.NO_PATH, "hold: dynamic plan stands still")
            return path, path.speed_mps * ratio, True
        return self._path, route_speed * ratio, False

    def _dynamic_path(self, plan: LocalPlan | None, now_s: float) -> Path | None:
        """The plan as the tracker's path, made once per plan: the trackers keep their
        progress and filters for as long as they are handed the same path object."""
        if plan is None:
            return None
        if self._plan_path is None or self._plan_path[0] is not plan:
            self._plan_path = (plan, plan_path(plan, now_s, self.config.control.cruise_speed_mps))
        return self._plan_path[1]

    def _follow(self, what: str) -> None:
        self.follow_counts[what] += 1
        if what != self.following:
            log.info("AUTO follows %s (was %s)", what, self.following)
            self.following = what
            if what != "hold":
                with self._lock:
                    self.trackers[self.tracker_name].reset()

    def _start(
        self, mission: Mission, pose: Pose, current: int, now_s: float
    ) -> TrackerOutput | None:
        """Make the route for AUTO from waypoint `current`; a zero output while the robot
        must wait for it (or may not go), else None."""
        self._active = False
        try:
            if self.planning is None:
                route = straight_route(
                    mission,
                    pose,
                    current,
                    self.localiser.to_local,
                    self.config.control.cruise_speed_mps,
                    now_s,
                )
                self._use_route(mission, route, current, now_s)
                return None
            sequence = self.vehicle.sequence()
            if current not in sequence:
                raise ValueError(f"waypoint {current} is not in the mission")
            remaining = sequence[sequence.index(current) :]
            answer = self.planning.route(mission, pose, remaining, self.localiser.to_local)
        except (ValueError, SwagbotError) as error:  # no origin yet, a degenerate path
            return zero_output(now_s, TrackerStatus.FAILED, f"no path: {error}")
        if isinstance(answer, str):
            if self.planning.refused(answer):
                self._hold(answer)
            return zero_output(now_s, TrackerStatus.NO_PATH, answer)
        return self._take_route(mission, answer, now_s)

    def _take_route(
        self, mission: Mission, plan: MissionPlan, now_s: float
    ) -> TrackerOutput | None:
        if plan.status is not PlanStatus.OK:
            self._active = False
            self._hold(f"route refused: {plan.reason}")
            return zero_output(now_s, TrackerStatus.NO_PATH, f"route refused: {plan.reason}")
        try:
            route = planned_route(plan, mission, self.config.control.cruise_speed_mps, now_s)
        except ValueError as error:
            self._active = False
            return zero_output(now_s, TrackerStatus.FAILED, f"no path: {error}")
        self._use_route(mission, route, plan.order[0], now_s)
        return None

    def _hold(self, reason: str) -> None:
        """The mission cannot be driven: HOLD, and tell the operator why."""
        if self.vehicle.status().mode is Mode.AUTO:
            self.vehicle.request_mode(ModeRequest(Mode.HOLD, "long-term planner"))
            self._notify(f"AUTO stopped: {reason}", "error")

    def _use_route(self, mission: Mission, route: Segment, current: int, now_s: float) -> None:
        path = dataclasses.replace(route.path, stamp_s=now_s)
        self._mission, self._active = mission, True
        self._path, self._geometry = path, route.geometry
        self._waypoints_s = route.targets
        self._s_hint = 0.0  # a route starts at the robot (or at its first waypoint)
        self.paths_built += 1
        with self._lock:
            self.trackers[self.tracker_name].reset()
        self.reference_path.publish(path)
        log.info(
            "AUTO: path of %d points, %.1f m, from waypoint %d at %.2f m/s",
            route.geometry.points_m.shape[0],
            route.geometry.length_m,
            current,
            path.speed_mps,
        )

    def _progress(self, pose: Pose, output: TrackerOutput) -> None:
        assert self._geometry is not None
        projection = self._geometry.project(pose.x_m, pose.y_m, self._s_hint, window_m=6.0)
        self._s_hint = projection.s_m
        current = self.vehicle.status().current_waypoint or 0
        last = self._waypoints_s[-1].index if self._waypoints_s else -1
        for target in self._waypoints_s:
            if target.index != current:
                continue
            if target.index == last:
                reached = output.status is TrackerStatus.GOAL_REACHED
            else:
                x, y = target.xy_m
                near = math.hypot(x - pose.x_m, y - pose.y_m) <= target.radius_m
                reached = near or projection.s_m >= target.s_m
            if reached:  # the GCS sees each one as MISSION_ITEM_REACHED
                if target.index == last:
                    log.info("waypoint %d reached: mission complete", target.index)
                else:
                    log.debug("waypoint %d reached", target.index)
                self.vehicle.waypoint_reached(target.index)
                if target.index != last and self.on_waypoint_reached is not None:
                    self.on_waypoint_reached(target.index)
                current = self.vehicle.status().current_waypoint or 0

    def can_replan(self) -> bool:
        """Whether the robot drives a planned route that `request_replan` could replace."""
        return (
            self.planning is not None
            and self._active
            and self.pose.latest() is not None
            and self._mission is not None
        )

    def request_replan(self, now_s: float) -> int | None:
        """Plan the route again from the robot's pose through the rest of the sequence while
        it drives on (the bench's planner faults; replanning after new obstacles). Returns the
        request id, or None when not driving a planned route."""
        pose, mission = self.pose.latest(), self._mission
        if self.planning is None or not self._active or pose is None or mission is None:
            return None
        current = self.vehicle.status().current_waypoint or 0
        sequence = self.vehicle.sequence()
        if current not in sequence:
            return None
        remaining = sequence[sequence.index(current) :]
        return self.planning.replan(mission, pose, remaining, self.localiser.to_local)

    def _command(self, twist: Twist, now_s: float, source: str) -> WheelCommand:
        status = self.wheel_status.latest() if self.wheel_status is not None else None
        angles = (
            tuple(m.steer_angle_rad for m in status.modules) if status is not None else (0.0,) * 4
        )
        assert self.swerve is not None
        setpoints = self.swerve.setpoints(twist.vx_mps, twist.vy_mps, twist.yaw_rate_radps, angles)
        return setpoints.to_command(now_s, source=source)

    # --- what others read ----------------------------------------------------------------------

    def localisation_check(self, now_s: float) -> tuple[bool, str]:
        """Health item `localisation`: ok, or why not."""
        health = self.localiser.health(now_s)
        return health.state.value == "ok", health.reason or health.state.value

    def tracker_check(self, now_s: float) -> tuple[bool, str]:
        """Health item `tracker`: failing while in AUTO the last tick failed (or fell back)."""
        output = self._last_output
        if not self._active or output is None or now_s - output.twist.stamp_s > 1.0:
            return True, "idle"
        if output.status is TrackerStatus.FAILED:
            return False, f"{self.tracker_name} failed: {output.note}"
        if output.status is TrackerStatus.FALLBACK:
            return False, f"{self.tracker_name} fell back: {output.note}"
        return True, output.status.value

    def tracker_failed(self, now_s: float) -> bool:
        """Whether AUTO has no usable twist (no pose, or the tracker and its fallback failed)."""
        output = self._last_output
        return (
            self._active
            and output is not None
            and now_s - output.twist.stamp_s <= 1.0
            and output.status is TrackerStatus.FAILED
        )

    def global_position(self) -> GlobalPosition | None:
        """The pose in WGS-84 for the GCS (GLOBAL_POSITION_INT, GPS_RAW_INT)."""
        pose = self.pose.latest()
        if pose is None:
            return None
        lat, lon, height = self.localiser.to_geodetic(pose.x_m, pose.y_m, pose.z_m)
        alt = height - self._geoid_m
        twist = self.localiser.twist(pose.stamp_s)
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        east = c * twist.vx_mps - s * twist.vy_mps if twist is not None else 0.0
        north = s * twist.vx_mps + c * twist.vy_mps if twist is not None else 0.0
        sigma = math.sqrt(max(0.0, 0.5 * (pose.covariance[0, 0] + pose.covariance[1, 1])))
        return GlobalPosition(
            pose.stamp_s,
            lat,
            lon,
            alt,
            east,
            north,
            0.0,
            pose.roll_rad,
            pose.pitch_rad,
            pose.yaw_rad,
            fix_type=_FIX_TYPES.get(self._fix_quality, 3),
            horizontal_accuracy_m=sigma,
        )

    def navigation_status(self) -> NavigationStatus | None:
        """The current leg for NAV_CONTROLLER_OUTPUT (None outside AUTO)."""
        output, pose, geometry = self._last_output, self.pose.latest(), self._geometry
        if not self._active or output is None or pose is None or geometry is None:
            return None
        current = self.vehicle.status().current_waypoint or 0
        target = next((w for w in self._waypoints_s if w.index == current), None)
        if target is None:
            return None
        x, y = target.xy_m
        bearing = math.degrees(math.atan2(x - pose.x_m, y - pose.y_m)) % 360.0
        heading = math.degrees(math.pi / 2 - pose.yaw_rad) % 360.0
        return NavigationStatus(
            pose.stamp_s,
            bearing,
            heading,
            math.hypot(x - pose.x_m, y - pose.y_m),
            output.cross_track_m if math.isfinite(output.cross_track_m) else 0.0,
        )

    def report(self) -> dict[str, Any]:
        """The controller's share of the bench report's `tracking` and `localisation`."""
        solve = {
            key: round(value, 4) if math.isfinite(value) else None
            for key, value in self.solve_times.summary_ms().items()
        }
        tracker = self.trackers.get(self.tracker_name)
        counters = getattr(tracker, "counters", None)
        solver = dataclasses.asdict(counters()) if callable(counters) else None
        return {
            "tracking": {
                "tracker": self.tracker_name,
                "statuses": dict(self.statuses),
                "solve_time_ms": solve,
                "fallbacks": dict(self.fallback_notes),
                "paths_built": self.paths_built,
                "stale_routes_dropped": self.stale_routes,
                "followed_ticks": dict(self.follow_counts),
                **({"solver": solver} if solver is not None else {}),
            },
            "localisation": self.localiser.counters(),
            **(self.planning.report() if self.planning is not None else {}),
            **(self.local_planning.report() if self.local_planning is not None else {}),
        }
