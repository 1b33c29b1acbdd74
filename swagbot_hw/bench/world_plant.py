"""The simulated world on the bench: terrain, an ORCA crowd, and the LiDAR's view of both.

`WorldPlant` ties the world pieces of `swagbot_hw/sim/` to the body plant:

- the **LiDAR emulator** casts its rays with a `WorldCaster` over the terrain map, posed at
  the body's true pose standing on the terrain, seeing the crowd as vertical cylinders;
- the **crowd** (`sim/crowd.py`, `[sim.crowd]`) steps at `step_hz` in its own thread with the
  robot as a passive body (visible or not, `sim.crowd.robot_visible`);
- **ground truth** for the report: `collisions` (onsets of an agent overlapping the robot's
  body disc), `crowd.min_agent_distance_m` (closest agent centre beyond the body radius,
  the paper's "distance to closest agent"), the mission's true progress and energy (the
  paper's power model on the terrain's slope along the motion, `sim/energy.py`) and the
  paper's window metrics (`sim/metrics.py`, `docs/metrics.md`).

The controller sees none of it but through the LiDAR packets (and, later, the camera).
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

import numpy as np
import numpy.typing as npt

from swagbot_hw.bench.body_plant import BodyPlant
from swagbot_hw.bench.plant import Plant
from swagbot_hw.sim.camera_render import CameraRenderer
from swagbot_hw.sim.crowd import Crowd, FieldBounds, RobotBody
from swagbot_hw.sim.energy import power_model_from_settings
from swagbot_hw.sim.metrics import MetricSettings, TrialRecorder
from swagbot_hw.sim.raycast import Pose, WorldCaster
from swagbot_hw.sim.terrain import Heightmap, TerrainMap

log = logging.getLogger(__name__)

#: Height of the agents' cylinders (m): people and cattle stand about this tall.
AGENT_HEIGHT_M = 1.7

#: The perception evaluation's ground truth is sampled at 2 Hz, as the paper labelled (§4.2).
TRUTH_PERIOD_S = 0.5


class WorldPlant:
    """Terrain + crowd + the LiDAR's caster (an `Emulator` of the plant)."""

    name = "world"

    def __init__(
        self,
        plant: Plant,
        body: BodyPlant,
        terrain: TerrainMap,
        crowd: Crowd | None,
        *,
        robot_visible: bool = True,
        step_hz: float = 10.0,
    ) -> None:
        self.plant = plant
        self.body = body
        self.terrain = terrain
        self.crowd = crowd
        self.robot_visible = robot_visible
        self.step_hz = step_hz
        self.robot_radius_m = plant.config.robot.body_radius_m
        self._lock = threading.Lock()
        self._agents = self._agent_rows()
        self.caster = WorldCaster(terrain, pose=self.pose_at, agents=self.agents_at)
        body.heightmap = terrain.heightmap
        self.collisions = 0
        self.min_agent_distance_m = math.inf
        self.steps = 0
        self.infeasible_agent_steps = 0
        self._touching: npt.NDArray[np.bool_] = np.zeros(0 if crowd is None else crowd.count, bool)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._waypoints_m: npt.NDArray[np.float64] = np.zeros((0, 2))
        self._acceptance_m = 0.0
        config = plant.config
        self.power = power_model_from_settings(config.planning.energy, config.robot.mass_kg)
        self.energy_j = 0.0
        self.errors: list[str] = []
        self._camera: CameraRenderer | None = None
        self.frames_rendered = 0
        self.trial: TrialRecorder | None = None
        self.reached: list[float] = []  # bench time each waypoint was reached, in order
        self._reached_indices: set[int] = set()
        self._heading_for: int | None = None
        self._moving_since_s: float | None = None
        #: (bench time, agents' (x, y) in the robot's true base frame) every TRUTH_PERIOD_S.
        self.truth_samples: list[tuple[float, list[list[float]]]] = []
        self._next_truth_s = 0.0

    def set_mission(self, waypoints_m: npt.ArrayLike, acceptance_m: float) -> None:
        """The mission's waypoints (local, m): the report counts those the true pose reached
        (within `acceptance_m`, in any order); the metrics' goal is the one the controller
        heads for (`heading_for`; before it says, the first unreached one in upload order)."""
        self._waypoints_m = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 2)
        self._acceptance_m = acceptance_m
        metrics = self.plant.config.metrics
        start = np.array([[self.body.x_m, self.body.y_m]])
        self.trial = TrialRecorder(
            self.robot_radius_m,
            np.vstack((start, self._waypoints_m)),
            MetricSettings(window_s=metrics.window_s, vicinity_radius_m=metrics.agents_radius_m),
        )

    def follow_route(self, points_m: npt.ArrayLike) -> None:
        """The reference path the controller drives (the long-term planner's legs, joined):
        the truth's path deviation (metric 4) and `tracking` are measured against it from
        now on, as the paper measures against the planner's reference."""
        from swagbot_hw.bench.body_plant import TrackingRecorder

        points = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        if self.trial is not None:
            self.trial.set_reference_path(points)
        config = self.plant.config
        self.body.tracking = TrackingRecorder(
            points, config.control.cruise_speed_mps, end_margin_m=self._acceptance_m
        )

    def heading_for(self, index: int | None) -> None:
        """The waypoint the controller says it heads for (MAVLink MISSION_CURRENT; the
        lock-step sim's vehicle state): with the long-term planner the order is its own, so
        the truth follows it (any thread)."""
        self._heading_for = index

    def _goal_index(self) -> int:
        count = self._waypoints_m.shape[0]
        declared = self._heading_for
        if declared is not None and 0 <= declared < count:
            return declared
        return min(set(range(count)) - self._reached_indices)

    # --- what the sensors read ---------------------------------------------------------------

    def pose_at(self, _stamp_s: float) -> Pose:
        """The robot's true pose standing on the terrain."""
        x, y, yaw, _ = self.body.state()
        return Pose.on_terrain(self.terrain.heightmap, x, y, yaw)

    def agents_at(self, _stamp_s: float) -> npt.NDArray[np.float64]:
        """The crowd as cylinder rows (x, y, radius, height)."""
        with self._lock:
            return self._agents

    def camera_frame(self, _t_s: float) -> npt.NDArray[np.uint8]:
        """What the camera sees now: the terrain and the crowd from the robot's true pose
        (`sim/camera_render.py`); every agent drawn as a person."""
        if self._camera is None:
            self._camera = CameraRenderer(self.plant.config.camera)
        frame = self._camera.render(
            self.pose_at(0.0), self.agents_at(0.0), heightmap=self.terrain.heightmap
        )
        self.frames_rendered += 1
        return frame.image_rgb

    def _agent_rows(self) -> npt.NDArray[np.float64]:
        if self.crowd is None or self.crowd.count == 0:
            return np.zeros((0, 4))
        rows = np.empty((self.crowd.count, 4))
        rows[:, :2] = self.crowd.positions_m
        rows[:, 2] = self.crowd.radii_m
        rows[:, 3] = AGENT_HEIGHT_M
        return rows

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start stepping the world (crowd and mission truth) at `step_hz`."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="plant-crowd", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the crowd thread (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def _run(self) -> None:
        # On absolute deadlines, each step over the time that really passed: a loaded machine
        # stretches the steps instead of losing time (energy and metrics integrate over dt).
        period_s = 1.0 / self.step_hz
        clock = self.plant.clock
        last_s = clock()
        due_s = last_s + period_s
        while not self._stop.wait(max(0.0, due_s - clock())):
            now_s = clock()
            due_s = due_s + period_s if due_s + period_s > now_s else now_s + period_s
            try:
                self.step(now_s - last_s)
            except Exception as error:  # keep the world going; the report says what broke
                log.exception("world step failed")
                self.errors.append(f"{type(error).__name__}: {error}")
            last_s = now_s

    def step(self, dt_s: float) -> None:
        """One world step: mission truth, then the crowd against the robot's true position
        and the ground-truth checks."""
        x, y, yaw, (vx, vy, _) = self.body.state()
        c, s = math.cos(yaw), math.sin(yaw)
        ve, vn = c * vx - s * vy, s * vx + c * vy
        gradient_x, gradient_y = self.terrain.heightmap.gradient_at(x, y)
        power_w = self.power.power_on_gradient_w(ve, vn, float(gradient_x), float(gradient_y))
        self._mission_step(x, y, (ve, vn), power_w, dt_s)
        if self.crowd is None:
            return
        robot = RobotBody((x, y), (ve, vn), self.robot_radius_m)
        report = self.crowd.step(dt_s, robot=robot, robot_visible=self.robot_visible)
        rows = self._agent_rows()
        with self._lock:
            self._agents = rows
        self.steps += 1
        self.infeasible_agent_steps += report.infeasible_count
        if rows.shape[0] == 0:
            return
        centre_m = np.hypot(rows[:, 0] - x, rows[:, 1] - y)
        self.min_agent_distance_m = min(
            self.min_agent_distance_m, float(np.min(centre_m)) - self.robot_radius_m
        )
        self._sample_truth(rows, x, y, yaw)
        touching = centre_m < rows[:, 2] + self.robot_radius_m
        self.collisions += int(np.count_nonzero(touching & ~self._touching))
        self._touching = touching

    def _sample_truth(
        self, rows: npt.NDArray[np.float64], x_m: float, y_m: float, yaw_rad: float
    ) -> None:
        """Every TRUTH_PERIOD_S of bench time: where the agents are, seen from the robot."""
        if not math.isfinite(self.plant.t0_s):
            return
        now_s = self.plant.elapsed_s()
        if now_s < self._next_truth_s:
            return
        self._next_truth_s = max(self._next_truth_s + TRUTH_PERIOD_S, now_s)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        dx, dy = rows[:, 0] - x_m, rows[:, 1] - y_m
        base = np.column_stack((c * dx + s * dy, -s * dx + c * dy))
        self.truth_samples.append(
            (round(now_s, 4), [[round(float(u), 3), round(float(v), 3)] for u, v in base])
        )

    def _mission_step(
        self,
        x_m: float,
        y_m: float,
        velocity_mps: tuple[float, float],
        power_w: float,
        dt_s: float,
    ) -> None:
        if not math.isfinite(self.plant.t0_s) or self.plant.elapsed_s() < 0.0:
            return
        now_s = self.plant.elapsed_s()
        if self._moving_since_s is None and math.hypot(*velocity_mps) > 0.05:
            self._moving_since_s = now_s
        index = len(self.reached)
        done = index >= self._waypoints_m.shape[0]
        if self._moving_since_s is not None and not done:
            self.energy_j += power_w * dt_s  # from the first motion to the last waypoint
        if done:
            return
        index = self._goal_index()
        target = self._waypoints_m[index]
        if self.trial is not None and self._moving_since_s is not None:
            agents = self._agents
            self.trial.add(
                now_s,
                (x_m, y_m),
                velocity_mps,
                power_w,
                (float(target[0]), float(target[1])),
                agents[:, :2] if agents.shape[0] else None,
                agents[:, 2] if agents.shape[0] else 0.0,
            )
        # Every waypoint whose circle the true pose is in counts, whichever the goal: the
        # controller's own position estimate decides when it turns to the next, and a 10 Hz
        # truth would otherwise miss a circle left within one step of entering it.
        distances = np.hypot(self._waypoints_m[:, 0] - x_m, self._waypoints_m[:, 1] - y_m)
        for entered in np.flatnonzero(distances <= self._acceptance_m):
            if int(entered) not in self._reached_indices:
                self._reached_indices.add(int(entered))
                self.reached.append(now_s)

    @property
    def has_mission(self) -> bool:
        """Whether `set_mission` gave waypoints."""
        return self._waypoints_m.shape[0] > 0

    def mission_report(self) -> dict[str, Any]:
        """The `mission` section: waypoints, reached (true pose, see `set_mission`), distance,
        energy, the time from the first motion to the last waypoint reached (or to now), the first
        motion's run time and the time the energy was integrated over (first motion to the
        last waypoint when all are reached, else to now)."""
        now_s = self.plant.elapsed_s()
        count = int(self._waypoints_m.shape[0])
        end_s = self.reached[-1] if self.reached else now_s
        energy_end_s = self.reached[-1] if len(self.reached) >= count > 0 else now_s
        start_s = self._moving_since_s
        return {
            "waypoints": count,
            "reached": len(self.reached),
            "distance_m": round(self.body.distance_m, 2),
            "energy_j": round(self.energy_j, 1),
            "duration_s": round(end_s - start_s, 2) if start_s is not None else None,
            "first_motion_s": round(start_s, 2) if start_s is not None else None,
            "moving_s": round(energy_end_s - start_s, 2) if start_s is not None else None,
        }

    def metrics_report(self) -> dict[str, Any]:
        """The paper's four metrics over the mission so far (`sim/metrics.py`)."""
        if self.trial is None:
            return {}
        self.trial.finish()
        return self.trial.report_section()

    def report(self) -> dict[str, Any]:
        """Ground truth: collisions and the crowd's figures."""
        heightmap: Heightmap = self.terrain.heightmap
        crowd: dict[str, Any] = {}
        if self.crowd is not None:
            crowd = {
                "agents": self.crowd.count,
                "steps": self.steps,
                "min_agent_distance_m": (
                    round(self.min_agent_distance_m, 3)
                    if math.isfinite(self.min_agent_distance_m)
                    else None
                ),
                "infeasible_agent_steps": self.infeasible_agent_steps,
                "robot_visible": self.robot_visible,
            }
        return {
            "terrain": {
                "relief_m": round(heightmap.relief_m, 3),
                "max_slope_deg": round(math.degrees(heightmap.max_slope_rad), 2),
            },
            "crowd": crowd,
            "rays_cast": self.caster.rays,
            "camera_frames_rendered": self.frames_rendered,
            **({"errors": self.errors[-5:]} if self.errors else {}),
        }


def body_radius_m(plant: Plant) -> float:
    """The robot's body radius (m)."""
    return float(plant.config.robot.body_radius_m)


def _clear_start(
    crowd: Crowd, start_m: tuple[float, float], radius_m: float, clearance_m: float, seed: int
) -> None:
    """Move agents that would start within `clearance_m` of the robot's body elsewhere in
    the crowd's field, clear of the others: no run starts with a collision or a stop."""
    rng = np.random.default_rng(seed + 13)
    positions, radii = crowd.positions_m, crowd.radii_m
    bounds = crowd.bounds
    for index in range(crowd.count):
        for _ in range(1000):
            gap = np.hypot(*(positions[index] - start_m)) - radii[index] - radius_m
            others = np.delete(np.arange(crowd.count), index)
            apart = np.hypot(*(positions[others] - positions[index]).T) - radii[others]
            if gap >= clearance_m and np.all(apart >= radii[index]):
                break
            positions[index] = bounds.sample_m(rng, 1)[0]


def add_world_plant(
    plant: Plant,
    body: BodyPlant,
    terrain: TerrainMap,
    bounds: FieldBounds | None,
) -> WorldPlant:
    """Add terrain and (with `bounds`) the `[sim.crowd]` crowd in them to the plant."""
    settings = plant.config.sim.crowd
    crowd = None
    if bounds is not None:
        count = min(int(bounds.area_m2 // settings.density_m2), settings.max_agents_count)
        if count < bounds.area_m2 // settings.density_m2:
            log.warning(
                "crowd: %d agents (sim.crowd.max_agents_count), not the %d of %.0f m² at %g m² "
                "per agent",
                count,
                bounds.area_m2 // settings.density_m2,
                bounds.area_m2,
                settings.density_m2,
            )
        crowd = Crowd(
            bounds,
            np.random.default_rng(plant.seed + 11),
            count=count,
            agent_radius_m=settings.agent_radius_m,
            agent_min_speed_mps=settings.agent_min_speed_mps,
            agent_max_speed_mps=settings.agent_max_speed_mps,
            neighbour_distance_m=settings.neighbour_distance_m,
            posts=None,
        )
        # Clear of the fail-safe's semicircle too: AUTO cannot start while it is tripped.
        clearance_m = plant.config.safety.failsafe_area.semicircle_radius_m + 1.0
        _clear_start(crowd, (body.x_m, body.y_m), body_radius_m(plant), clearance_m, plant.seed)
    world = WorldPlant(plant, body, terrain, crowd, robot_visible=settings.robot_visible)
    plant.add_emulator(world)
    plant.world["world"] = world
    return world
