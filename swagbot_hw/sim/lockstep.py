"""`swagbot sim run`: the bench's plant and the controller's algorithms in lock-step.

One thread, one virtual clock, no sockets, no ptys, no CAN bus and no wall-clock pacing: the
engine for campaigns. Every `STEP_S` (the CAN emulators' tick) it advances, in this order:

1. **plant**: the four wheel modules (`WheelModuleEmulator`: steering and speed dynamics)
   under the last gated command; the body (`BodyPlant`: swerve odometry of the modules,
   slip, terrain) and the battery; the world (`WorldPlant`: crowd, collisions, mission truth,
   energy, metrics) at `sim.crowd.step_hz`-like 10 Hz;
2. **sensors**, from the same device models the bench's emulators run, as bytes through the
   drivers' own pure decoders: the VLP-16 model ray-casts the world into 1206-byte packets
   on the device's schedule, decoded by `Vlp16Pipeline`; the BD982 model's NMEA through
   `NmeaDecoder`; the Orientus model's ANPP through `AnppDecoder`; the modules' status as
   `WheelStatus` and swerve odometry (the CAN frames' SI values, without the frames);
3. **controller**: the per-packet fail-safe on every LiDAR packet, the `Autopilot`
   (localisation, path, tracker, swerve) at the control rate, and the command gate at the
   safety rate, through the same stop latch. The mission is uploaded, the robot armed and AUTO
   started at `start_s`, as the bench's ground station does.

Not in the loop (they guard the wiring, which is not simulated): the watchdog's freshness
rules, the MAVLink link, the camera, task threads and their deadlines. The run ends at the
duration or when the mission is complete. The report has the bench's sections (`tracking`,
`localisation`, `body`, `world`, `collisions`, `mission`, `metrics`, `safety`) plus `sim`
(steps, wall time, speed-up over real time).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

from control.swerve import SwerveDrive
from drivers.can_protocol import module_command_values
from drivers.gnss_nmea import GnssEpoch, NmeaDecoder, NmeaDeviceModel, generator_from_settings
from drivers.mavlink_vehicle import ArmRequest, Mode, ModeRequest, SimpleVehicle
from drivers.orientus_anpp import AnppDecoder, model_from_settings
from drivers.vlp16 import Vlp16Pipeline
from drivers.vlp16_device import device_model_from_settings
from planning.local.factory import build_local_planner
from safety.failsafe import SOURCE as FAILSAFE_SOURCE
from safety.gate import CommandGate
from safety.stop_latch import StopLatch
from swagbot_hw.app import body_velocity_mps, imu_topics, make_failsafe
from swagbot_hw.autopilot import Autopilot
from swagbot_hw.bench.body_plant import TrackingRecorder, add_body_plant
from swagbot_hw.bench.can_plant import BmsEmulator, ModuleModel, WheelModuleEmulator
from swagbot_hw.bench.plant import Plant
from swagbot_hw.bench.report_lines import outcome_lines
from swagbot_hw.bench.world_plant import WorldPlant, add_world_plant
from swagbot_hw.config import SwagbotConfig, with_overrides
from swagbot_hw.local_planner_runner import InlinePlannerRunner
from swagbot_hw.local_planning import LocalPlanning
from swagbot_hw.messages import (
    MODULE_NAMES,
    Mission,
    MissionPlan,
    PlanStatus,
    PointBatch,
    Track,
    Tracks,
    Twist,
    WheelCommand,
    WheelStatus,
)
from swagbot_hw.mission_planner import make_mission_planner
from swagbot_hw.runtime.health import HealthRegistry
from swagbot_hw.runtime.topics import TopicBus
from swagbot_hw.sim.field_files import prepare_field
from swagbot_hw.sim.terrain import Heightmap, TerrainMap
from swagbot_hw.sim.worlds import WORLDS, WorldSpec
from swagbot_hw.tasks import local_planning_runs

log = logging.getLogger(__name__)


def _frozen_clock() -> float:
    # The sim's planner searches to its iteration cap, the same on any machine (the wall
    # clock would make a run depend on the load).
    return 0.0


#: The lock-step period (s): the CAN emulators' tick on the bench.
STEP_S = 0.005
#: Module status period (s): the DBC's 100 Hz status frames.
STATUS_PERIOD_S = 0.01
#: LiDAR packets are cast and decoded in batches this long (s), each on its own stamp: one
#: vectorised ray cast per batch (the bench casts 12 packets ahead for the same reason).
LIDAR_BATCH_S = 0.02
#: World (crowd, truth) period (s), as the bench's world thread.
WORLD_PERIOD_S = 0.1
#: UTC of the virtual clock's zero: fixed, so a seed gives the same run every time.
UTC_ZERO_S = dt.datetime(2026, 1, 1, tzinfo=dt.UTC).timestamp()
#: Open flat ground for the courses that have no world of their own: size and cell (m).
OPEN_GROUND_M, OPEN_GROUND_CELL_M = (400.0, 400.0), 4.0


class VirtualClock:
    """The simulation's monotonic clock (s), advanced only by the engine."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """One `swagbot sim run`."""

    scenario: str
    duration_s: float
    seed: int = 0
    report_path: Path | None = None
    #: When the ground station would have uploaded, armed and started AUTO (s).
    start_s: float = 1.0
    #: End early once the mission is complete (and the robot has stopped).
    stop_when_complete: bool = True


class LockstepSim:
    """The plant and the controller's algorithms on one virtual clock (module docstring)."""

    def __init__(self, config: SwagbotConfig, spec: WorldSpec, seed: int) -> None:
        if spec.plan_long_term and spec.heightmap is not None:
            config = with_overrides(config, prepare_field(config, spec.heightmap))
        self.config = config
        self.spec = spec
        self.clock = clock = VirtualClock()
        # --- plant: the bench's own objects, on the virtual clock -------------------------
        self.plant = plant = Plant(config, seed, clock, with_gcs=False)
        plant.begin(0.0)
        self.body = body = add_body_plant(plant)
        heightmap = spec.heightmap
        if heightmap is None:
            heightmap = Heightmap.plane(OPEN_GROUND_M, OPEN_GROUND_CELL_M)
        self.world: WorldPlant = add_world_plant(
            plant, body, TerrainMap(heightmap), spec.crowd_bounds
        )
        if spec.truth_waypoints_m is not None:
            self.world.set_mission(spec.truth_waypoints_m, spec.acceptance_m)
        if not spec.plan_long_term:  # else against the planned route (`_control`)
            body.tracking = TrackingRecorder(
                spec.course_m, config.control.cruise_speed_mps, end_margin_m=spec.end_margin_m
            )
        robot, energy = config.robot, config.planning.energy
        quarter = robot.mass_kg / len(MODULE_NAMES)
        self.modules = [
            WheelModuleEmulator(name, quarter, energy.rolling_friction_coeff, ModuleModel())
            for name in MODULE_NAMES
        ]
        self.bms = BmsEmulator(robot, energy)
        # --- sensors: device models into the drivers' decoders ----------------------------
        utc = self._utc
        self.lidar = device_model_from_settings(
            config.lidar, caster=self.world.caster, utc_s=UTC_ZERO_S
        )
        self.lidar_pipeline = Vlp16Pipeline(config.lidar, self._on_packet, clock=clock)
        self._lidar_sent = 0
        gnss = config.gnss
        self.gnss = NmeaDeviceModel(
            generator_from_settings(gnss.emulator),
            body.gnss_point,
            gnss.rate_hz,
            clock=clock,
            utc_clock=utc,
        )
        self.gnss_decoder = NmeaDecoder(gnss.epoch_gap_s, gnss.heading_offset_deg)
        self.imu = model_from_settings(config.imu, body.imu_state, clock=clock, utc_clock=utc)
        self.imu_decoder = AnppDecoder()
        # --- controller: the algorithms the control and safety tasks call ----------------
        self.bus = bus = TopicBus(clock, config.health.rate_window_samples_count)
        self.health = health = HealthRegistry(
            config.health.alive_periods, config.health.rate_ok_ratio, clock
        )
        self.gnss_topic = bus.declare("gnss", GnssEpoch, gnss.rate_hz, queue=True)
        self.imu_publish = imu_topics(config, bus, health)
        self.odometry = bus.declare("odometry", Twist, 100.0, queue=True)
        self.wheel_status = bus.declare("wheel_status", WheelStatus, 100.0)
        self.mission = bus.declare("mission", Mission, None)
        self.vehicle = SimpleVehicle()
        self.swerve = SwerveDrive.from_settings(config.can, config.safety.gate.max_wheel_speed_mps)
        self.mission_planner = make_mission_planner(config, clock, inline=True)
        self.autopilot = Autopilot(
            config,
            bus,
            health,
            self.vehicle,
            self.swerve,
            self.wheel_status,
            clock,
            mission_planner=self.mission_planner,
            state_of_charge=lambda: self.bms.state_of_charge_ratio,
        )
        self.plans = bus.get("mission_plan", MissionPlan) if self.mission_planner else None
        self._route_sent: MissionPlan | None = None
        self.latch = StopLatch(clock)
        self.gate = CommandGate(config.safety.gate, self.latch)
        self.failsafe = make_failsafe(config, self.latch)
        self.local_planning = self._make_local_planning()
        self.request: WheelCommand | None = None
        self.sent = WheelCommand.stopped(0.0)
        self.steps = 0
        self.started = False
        self.stopped_s = 0.0  # virtual time the gate held a stop while AUTO was on

    def _make_local_planning(self) -> LocalPlanning | None:
        """The local planner and mode switcher, stepped at their rate of virtual time. The
        sim runs no perception: the tracks are the crowd's true positions (perfect
        perception; the bench runs the real pipeline)."""
        if not local_planning_runs(self.config):
            return None
        config = self.config
        if config.planning.local.mcts.max_iterations_count == 0:
            iterations = config.sim.trial.local_planner_iterations_count
            config = with_overrides(
                config, {"planning.local.mcts.max_iterations_count": iterations}
            )
        planner = build_local_planner(config.planning.local.planner, config, clock=_frozen_clock)
        latch, world, autopilot = self.latch, self.world, self.autopilot

        def tracks() -> Tracks:
            now = self.clock.now_s
            rows = world.agents_at(now)
            return Tracks(
                now,
                tuple(
                    Track(i, (float(x), float(y), 0.0), (0.0, 0.0, 0.0), (2 * r, 2 * r, h), 1.0)
                    for i, (x, y, r, h) in enumerate(rows)
                ),
            )

        planning = LocalPlanning(
            self.config,
            InlinePlannerRunner(planner, config, clock=_frozen_clock),
            robot_state=lambda: autopilot.robot_state,
            tracks=tracks,
            occupancy=lambda: None,
            route=autopilot.reference_path.latest,
            failsafe_active=lambda: latch.held_by(FAILSAFE_SOURCE),
        )
        autopilot.local_planning = planning
        if config.planning.mode_switcher.policy_enabled:
            bms, route = self.bms, autopilot.planning

            def policy(index: int) -> None:
                estimate = route.remaining_estimate(index) if route is not None else None
                planning.apply_policy(index, bms.state_of_charge_ratio, estimate)

            autopilot.on_waypoint_reached = policy
        return planning

    def _utc(self) -> float:
        return UTC_ZERO_S + self.clock.now_s

    # --- the lock-step ---------------------------------------------------------------------

    def run(self, options: SimOptions) -> dict[str, Any]:
        """Step until the duration (or mission completion); returns the report."""
        control_ticks = round(1.0 / (self.config.loops.control.rate_hz * STEP_S))
        safety_ticks = round(1.0 / (self.config.loops.safety.rate_hz * STEP_S))
        status_ticks = round(STATUS_PERIOD_S / STEP_S)
        world_ticks = round(WORLD_PERIOD_S / STEP_S)
        lidar_ticks = round(LIDAR_BATCH_S / STEP_S)
        planning_ticks = round(self.config.planning.local.step_s / STEP_S)
        total = math.ceil(options.duration_s / STEP_S)
        wall_start_s = time.perf_counter()
        completed_s: float | None = None
        for step in range(1, total + 1):
            now = step * STEP_S
            self.clock.now_s = now
            self._plant_step(now, step % world_ticks == 0)
            self._sensors(now, step % status_ticks == 0, step % lidar_ticks == 0)
            if not self.started and now >= options.start_s:
                self._start_mission(now)
            if self.local_planning is not None and step % planning_ticks == 0:
                self.local_planning.step(now)
            if step % control_ticks == 0:
                self._control(now)
            if step % safety_ticks == 0:
                self._gate(now, tick=True)
            self.steps = step
            if completed_s is None and self.vehicle.status().mission_complete:
                completed_s = now
            if (
                options.stop_when_complete
                and completed_s is not None
                and now - completed_s >= 2.0  # let it come to rest: the truth sees the stop
            ):
                break
        wall_s = time.perf_counter() - wall_start_s
        return self.report(options, wall_s, completed_s)

    def _plant_step(self, now: float, world_due: bool) -> None:
        supply_v = self.bms.voltage_v
        for module in self.modules:
            module.step(STEP_S, now, supply_v)
        self.body.set_module_state(
            [m.steer_angle_rad for m in self.modules], [m.wheel_speed_mps for m in self.modules]
        )
        self.body.step(STEP_S, now)
        speed = sum(abs(m.wheel_speed_mps) for m in self.modules) / len(self.modules)
        self.bms.slope_rad = self.body.slope_along_travel_rad  # the bench's reply datagram
        self.bms.step(STEP_S, speed)
        if world_due:
            self.world.step(WORLD_PERIOD_S)

    def _sensors(self, now: float, status_due: bool, lidar_due: bool) -> None:
        if status_due:
            status = WheelStatus(now, tuple(m.status(now) for m in self.modules))
            self.wheel_status.publish(status)
            self.odometry.publish(self.swerve.odometry_from_status(status).twist)
        data = self.gnss.poll(now)
        epochs = self.gnss_decoder.feed(data, now) if data else []
        for epoch in [*epochs, *self.gnss_decoder.poll(now)]:
            self.gnss_topic.publish(epoch)
        data = self.imu.poll(now)
        if data:
            for sample in self.imu_decoder.feed(data, now):
                self.imu_publish(sample)
        period_s = self.lidar.packet_period_s
        due = math.floor(now / period_s) - self._lidar_sent
        if lidar_due and due > 0:
            first = self._lidar_sent
            payloads = self.lidar.next_data_packets(due, now)
            stamps = [(first + i + 1) * period_s for i in range(due)]
            self._lidar_sent += due
            self.lidar_pipeline.feed_payloads(payloads, stamps)

    def _on_packet(self, batch: PointBatch) -> None:
        velocity = body_velocity_mps(self.sent)
        if self.failsafe.on_packet(batch, velocity, self.clock.now_s).changed:
            self._gate(self.clock.now_s)  # a trip reaches the wheels at once, as on the robot

    def _start_mission(self, now: float) -> None:
        mission = dataclasses.replace(self.spec.mission, stamp_s=now)
        self.mission.publish(mission)
        self.vehicle.mission_changed(mission)
        self.vehicle.request_arm(ArmRequest(True, "sim"))
        decision = self.vehicle.request_mode(ModeRequest(Mode.AUTO, "sim", 0))
        if not decision.ok:
            log.error("sim: AUTO refused: %s", decision.reason)
        self.started = True
        log.info("t=%.2f s: mission of %d waypoints, armed, AUTO", now, len(mission.waypoints))

    def _control(self, now: float) -> None:
        command = self.autopilot.step(now)
        self.world.heading_for(self.vehicle.status().current_waypoint)
        plan = self.plans.latest() if self.plans is not None else None
        if plan is not None and plan is not self._route_sent and plan.status is PlanStatus.OK:
            self._route_sent = plan
            self.world.follow_route(plan.route_points_m())
        if command is None:  # HOLD: zero speed, steering held where it is
            command = WheelCommand.stopped(now, self.sent.steer_angles_rad(), "hold")
        self.request = command

    def _gate(self, now: float, *, tick: bool = False) -> None:
        armed = self.vehicle.status().armed
        result = self.gate.filter(self.request, now, armed)
        self.sent = result.command
        if tick and self.latch.active and self.vehicle.status().mode is Mode.AUTO:
            self.stopped_s += 1.0 / self.config.loops.safety.rate_hz
        for module, command in zip(self.modules, result.command.modules, strict=True):
            module.command(module_command_values(command), now)

    # --- the report ------------------------------------------------------------------------

    def report(
        self, options: SimOptions, wall_s: float, completed_s: float | None
    ) -> dict[str, Any]:
        """The bench report's sections from the lock-step run."""
        duration_s = self.clock.now_s
        report: dict[str, Any] = {
            "scenario": options.scenario,
            "duration_s": round(duration_s, 3),
            "seed": self.plant.seed,
            "engine": "sim",
        }
        report.update(self.autopilot.report())
        report["tracking"] = {**report["tracking"], **self._tracking()}
        report["body"] = self.body.report()
        report["world"] = self.world.report()
        report["collisions"] = self.world.collisions
        if self.world.has_mission:
            report["mission"] = self.world.mission_report()
            report["metrics"] = self.world.metrics_report()
        report["battery"] = {
            "used_j": round(self.bms.used_j, 1),
            "state_of_charge_ratio": round(self.bms.state_of_charge_ratio, 4),
        }
        report["safety"] = {
            "failsafe": {"packets": self.failsafe.packets, "trips": self.failsafe.trips},
            "stopped_in_auto_s": round(self.stopped_s, 2),
            "latch_reasons_now": [
                {"source": r.source, "reason": r.reason, "since_s": round(r.since_s, 3)}
                for r in self.latch.reasons()
            ],
        }
        report["lidar"] = self.lidar_pipeline.counters.as_dict()
        report["sim"] = {
            "step_ms": STEP_S * 1e3,
            "steps": self.steps,
            "wall_s": round(wall_s, 3),
            "speed_up": round(duration_s / wall_s, 2) if wall_s > 0 else None,
            "mission_complete_s": round(completed_s, 2) if completed_s is not None else None,
        }
        return report

    def _tracking(self) -> dict[str, Any]:
        tracking = self.body.tracking
        return tracking.report() if tracking is not None else {}


def run_sim(config: SwagbotConfig, options: SimOptions) -> dict[str, Any]:
    """Build the scenario's world, run it in lock-step, write the report if asked."""
    if options.scenario not in WORLDS:
        raise ValueError(
            f"sim scenario {options.scenario!r}: use one of {', '.join(sorted(WORLDS))}"
        )
    spec = WORLDS[options.scenario](config, options.seed)
    sim = LockstepSim(config, spec, options.seed)
    report = sim.run(options)
    if options.report_path is not None:
        options.report_path.parent.mkdir(parents=True, exist_ok=True)
        options.report_path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report


def summary(report: dict[str, Any], report_path: Path | None) -> str:
    """A few lines for the terminal."""
    sim = report["sim"]
    lines = [
        f"sim: scenario {report['scenario']}, {report['duration_s']:.1f} s simulated in "
        f"{sim['wall_s']:.1f} s ({sim['speed_up']}× real time), seed {report['seed']}"
    ]
    lines.extend(outcome_lines(report))
    if report_path is not None:
        lines.append(f"  report: {report_path}")
    return "\n".join(lines)
