"""Potential-field local planner: the paper's PF alternative (§3.3), behind `LocalPlanner`.

The paper only names the PF planner of its prior work; this is our own design, written down
here. Each planning step the robot is integrated forward for `horizon_s`, at the planning
step `planning.local.step_s`, through a velocity field (every term is in m/s, so each gain
reads as a speed):

**Attraction** to the local goal G, conic far away and quadratic near it
(U = v_a·|G − p| beyond the arrival radius r_a, v_a·|G − p|²/(2 r_a) inside)::

    F_att = v_a · (G − p) / max(|G − p|, r_a)

so the robot asks for the cruise speed v_a until it is within r_a, then slows linearly.

**Repulsion**, from each repulsor of clearance ρ (floored at `min_clearance_m`) and influence
ρ0, along the direction away from its nearest point::

    |F_rep| = k · (ρ0/ρ − 1)  for ρ < ρ0, else 0;   U_rep = k · (ρ0·ln(ρ0/ρ) + ρ − ρ0)

zero with zero slope at ρ0 (the field is continuous), k at ρ0/2, unbounded at contact.
The repulsors are:

- each agent i, at its position predicted at constant velocity for the time of the step,
  X_i(t) = X_i + V_i·t (V_i: mean velocity over its last `velocity_window_steps` history
  rows), so the field moves with the agents; ρ = |p − X_i(t)| − r_body − r_i − τ·c_i, the
  gap between the body circle and the agent's circle less the distance the two close in
  `agent_lookahead_s` τ at their closing speed c_i = max(0, −(v_robot − V_i)·u_i) (u_i the
  unit vector from agent to robot). Without the look-ahead a person walking at the robot
  is felt only when it is too late for a 220 kg machine to step aside;
- the edge of the static map's dilated cells, as a line density: each dilated cell with a
  free 4-neighbour stands for one cell's length of edge, ρ is the distance from the robot's
  centre to its square (the dilation already holds the robot's radius), and its push is
  weighted res / (ρ0·(2π/3 − ln(2 + √3))), which makes `map_repulsion_mps` the push of a
  long straight wall at ρ0/2 and the field independent of the map's resolution. Summed over
  the edge, the repulsion is the gradient of a continuous potential (each cell's is zero at
  ρ0), so the robot does not dither where the nearest obstacle point jumps (corners, gaps),
  and two walls of a corner both push.

**Circulation**: each repulsor also pushes sideways, `*_circulation_ratio` · |F_rep|,
perpendicular to its repulsion, round it the shorter way to the goal. For an agent the side
is the sign of (p − X) × (G − X), the way round its centre X that turns the robot's bearing
from it into the goal's by less. For the static map it is chosen per 8-connected dilated
region, when the robot first comes within its influence, and kept for the rest of the plan:
seen from the robot, the region's two ends are its edge cells furthest left and right of the
line to the goal, and the region is passed by the end that makes the shorter detour robot →
end → goal (a slanted wall by its far-side end when that is the shorter way). Judged again
at every step the choice would flip where the two detours are about equal, and while the
robot slides along a flat face, and the robot would dither in front of the obstacle. Ties
(robot, agent and goal in a line; a wall straight across) pass on the robot's right; once
the robot has moved to a side, the next plans tend to choose the same one. This part is not
a gradient, on purpose: in a pure gradient field a person or post on the straight line to
the goal makes a saddle where attraction and repulsion cancel, and the robot stops in front
of it. The circulation removes these saddles; it does not remove the minima of concave
obstacles (a U-shaped wall), where it makes the robot circle instead of stopping: the trap
rules below report both.

**Motion** (a 220 kg swerve base that drives facing its direction of travel, so that its
sensors look where it goes; it never reverses): the state is speed v ≥ 0 and course χ.
Per step dt the demanded speed is min(|F|, v_max) · max(cos(χ_F − χ), 0) (slow down to turn,
stop to turn round), reached within ±(a_acc, a_dec)·dt; then the course turns towards the
field's direction χ_F by at most min(ω_max, a_lat / v)·dt; the robot moves v·dt along the
new course. A step is therefore never longer than max(v_max, v₀)·dt.

**Static map as a hard constraint**: every step is checked against the dilated cells it
passes through (exactly: each cell the straight step crosses); a step that would enter one
is replaced by braking at a_dec along the same course, and if that too enters one the path
ends before that step (OK with a note; BLOCKED when it is the first step). A robot whose own
cell is dilated, or whose eight neighbouring cells all are, is BLOCKED before any
integration.

**Local minima** (the trap rules), checked after every step:

- *stalled*: over the last `stall_window_s` the robot moved less than `stall_distance_m`
  and its course turned by less than half of what `max_turn_rate_degps` allows over that
  window (a robot turning round on the spot is moving; one dithering in a trap is not);
- *no progress*: its distance to the goal has not fallen by `progress_distance_m` below the
  closest it came, for `progress_window_s` of time away from agents (the circling in a
  concave obstacle, which moves but gets nowhere).

When no agent is within its influence, only the static map holds the robot there, and the
static field does not change: the robot would stay (or circle) for the rest of the horizon
and in every later plan. Integration stops at once and the plan is BLOCKED with a note that
names the local minimum: the long-term route has to find another way round. A wall across
the way that the robot cannot get round within `progress_window_s` is reported in the same
way (with the defaults and the local goal 10 m away: a wall straight across the line to it,
5 m ahead, and about 7 m wide or wider, 11 m once dilated). Time among agents does not
count: the field still changes there, so the robot waits and integration goes on, and the
plan is BLOCKED only when it is still stalled among agents at the horizon's end.

The planner is not anytime: its cost is fixed (horizon steps × (agents + dilated edge cells
in reach)) and it ignores `budget_s` except to report `over_budget`. It is pure and
deterministic; the clock it is given is read only for `elapsed_s`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from perception.static_map import OccupancyGrid
from planning.local.base import (
    AgentObservation,
    Clock,
    FloatArray,
    LocalPlan,
    LocalPlanStatus,
    RobotState,
)
from swagbot_hw.config.planning import LocalPlannerSettings
from swagbot_hw.config.potential_field import PotentialFieldSettings

IndexArray = npt.NDArray[np.intp]

#: Below this speed (m/s) the robot's velocity gives no direction: its course is its yaw.
_MOVING_MPS = 0.05
#: A field weaker than this (m/s) has no direction: the robot keeps its course and stops.
_NO_FIELD_MPS = 1e-9
#: Cross products (m²) and detour differences (m) below this are ties (circulation side).
_TIE = 1e-9
_EIGHT_NEIGHBOURS = np.ones((3, 3), dtype=bool)
_FOUR_NEIGHBOURS = ndimage.generate_binary_structure(2, 1)


# --- the field ------------------------------------------------------------------------------


def attraction_mps(
    xy_m: FloatArray, goal_xy_m: FloatArray, speed_mps: float, arrival_radius_m: float
) -> FloatArray:
    """F_att = v_a·(G − p)/max(|G − p|, r_a): the cruise speed towards the goal, falling
    linearly to zero inside the arrival radius (m/s, (2,))."""
    offset = goal_xy_m - xy_m
    return np.asarray(offset * (speed_mps / max(math.hypot(*offset), arrival_radius_m)))


def repulsion_speed_mps(
    clearance_m: FloatArray, influence_m: float, gain_mps: float, floor_m: float
) -> FloatArray:
    """|F_rep| = k·(ρ0/ρ − 1) inside the influence ρ0, 0 beyond; ρ floored at `floor_m`."""
    rho = np.maximum(clearance_m, floor_m)
    return np.where(rho < influence_m, gain_mps * (influence_m / rho - 1.0), 0.0)


def passing_sides(xy_m: FloatArray, centres_m: FloatArray, goal_xy_m: FloatArray) -> FloatArray:
    """+1 to go round each repulsor (K, 2 centres) counter-clockwise, −1 clockwise: the
    shorter way from the robot's bearing from the centre to the goal's. A tie (robot,
    centre and goal in a line) gives +1, which passes a repulsor ahead on the robot's right.
    Once the robot has moved to one side the choice reinforces itself."""
    to_robot = xy_m - centres_m
    to_goal = goal_xy_m - centres_m
    cross = to_robot[:, 0] * to_goal[:, 1] - to_robot[:, 1] * to_goal[:, 0]
    return np.where(cross < -_TIE, -1.0, 1.0)


def circulation_directions(away: FloatArray, sides: FloatArray) -> FloatArray:
    """The unit tangents (K, 2) of going round repulsors on `sides` (see `passing_sides`),
    perpendicular to the unit repulsion directions `away` (K, 2)."""
    counter_clockwise = np.stack([-away[:, 1], away[:, 0]], axis=1)
    return np.asarray(counter_clockwise * sides[:, None])


def agent_velocities_mps(
    agents: Sequence[AgentObservation], step_s: float, window_steps: int
) -> FloatArray:
    """Each agent's mean velocity over its last `window_steps` history rows (A, 2); zero
    for an agent with a single row."""
    velocities = np.zeros((len(agents), 2))
    for index, agent in enumerate(agents):
        history = agent.history_xy_m
        span = min(window_steps, history.shape[0] - 1)
        if span > 0:
            velocities[index] = (history[-1] - history[-1 - span]) / (span * step_s)
    return velocities


def predict_agents_m(
    agents: Sequence[AgentObservation], velocities_mps: FloatArray, step_s: float, steps: int
) -> FloatArray:
    """Agent positions at constant velocity at t = 0, dt, …, steps·dt: (steps + 1, A, 2)."""
    if not agents:
        return np.zeros((steps + 1, 0, 2))
    newest = np.stack([agent.history_xy_m[-1] for agent in agents])
    times_s = np.arange(steps + 1, dtype=np.float64) * step_s
    return np.asarray(newest[None] + times_s[:, None, None] * velocities_mps[None])


#: ∫ (ρ0/r − 1)·(ρ/r) ds / ρ0 over a straight, infinite edge at ρ = ρ0/2 (r = √(ρ² + s²),
#: |s| ≤ √(ρ0² − ρ²)): 2π/3 − ln(2 + √3). Dividing the edge's cells by it makes
#: `map_repulsion_mps` the push of a straight wall at half the influence distance.
_WALL_AT_HALF_INFLUENCE = 2.0 * math.pi / 3.0 - math.log(2.0 + math.sqrt(3.0))


@dataclass(frozen=True)
class StaticRepulsors:
    """The static map as repulsors: the edge cells of the dilated regions near the robot (a
    dilated cell with a free 4-neighbour, or on the grid's edge; the nearest point of the
    dilated set to a free position always lies on one), each standing for one cell's length
    of obstacle edge, and the whole edge of each 8-connected region they belong to (for the
    side to pass it on)."""

    centres_m: FloatArray
    """(N, 2) centres of the edge cells near the robot."""
    region: IndexArray
    """(N,) the region of each, 0 … R − 1."""
    outline_m: FloatArray
    """(M, 2) centres of all edge cells of those regions, grouped by region."""
    outline_region: IndexArray
    """(M,) the region of each, non-decreasing."""
    outline_starts: IndexArray
    """(R,) index of each region's first cell in `outline_m`."""
    outline_ends: IndexArray
    """(R,) one past each region's last cell in `outline_m`."""
    half_cell_m: float
    weight: float
    """Share of the field each cell carries: res / (ρ0 · `_WALL_AT_HALF_INFLUENCE`)."""

    @classmethod
    def near(
        cls, grid: OccupancyGrid, centre_xy_m: FloatArray, reach_m: float, influence_m: float
    ) -> StaticRepulsors | None:
        """The edge cells within `reach_m` of `centre_xy_m`; None when there are none."""
        dilated = np.asarray(grid.dilated, dtype=bool)
        if not dilated.any():
            return None
        interior = ndimage.binary_erosion(dilated, structure=_FOUR_NEIGHBOURS, border_value=0)
        i, j = np.nonzero(dilated & ~interior)
        x, y = grid.cell_centre_m(i, j)
        corner_m = grid.resolution_m * math.sqrt(0.5)
        near = np.hypot(x - centre_xy_m[0], y - centre_xy_m[1]) <= reach_m + corner_m
        if not near.any():
            return None
        labels, _ = ndimage.label(dilated, structure=_EIGHT_NEIGHBOURS)
        edge_label = labels[i, j]
        kept, region = np.unique(edge_label[near], return_inverse=True)
        in_kept = np.isin(edge_label, kept)
        outline_region = np.searchsorted(kept, edge_label[in_kept])
        order = np.argsort(outline_region, kind="stable")
        outline = np.stack([x[in_kept], y[in_kept]], axis=1)[order]
        outline_region = outline_region[order]
        regions = np.arange(kept.size)
        return cls(
            centres_m=np.stack([x[near], y[near]], axis=1),
            region=region.astype(np.intp),
            outline_m=outline,
            outline_region=outline_region.astype(np.intp),
            outline_starts=np.searchsorted(outline_region, regions).astype(np.intp),
            outline_ends=np.searchsorted(outline_region, regions, side="right").astype(np.intp),
            half_cell_m=0.5 * grid.resolution_m,
            weight=grid.resolution_m / (influence_m * _WALL_AT_HALF_INFLUENCE),
        )

    @property
    def regions_count(self) -> int:
        """How many regions (R) the near cells belong to."""
        return int(self.outline_starts.size)

    def region_sides(self, xy_m: FloatArray, goal_xy_m: FloatArray) -> FloatArray:
        """The side to pass each region on, (R,) (see `circulation_directions`): on the
        robot's right (+1, counter-clockwise round it) when the detour by its right-hand
        end, as seen from `xy_m` (the outline cell furthest right of the line to the goal),
        robot → end → goal, is no longer than by its left-hand end (ties: right), else on
        the left (−1)."""
        to_goal = goal_xy_m - xy_m
        length = math.hypot(*to_goal)
        ahead = to_goal / length if length > 0.0 else np.array([1.0, 0.0])
        offset = self.outline_m - xy_m
        left_rad = np.arctan2(ahead[0] * offset[:, 1] - ahead[1] * offset[:, 0], offset @ ahead)
        by_angle = np.lexsort((left_rad, self.outline_region))
        right_end = self.outline_m[by_angle[self.outline_starts]]
        left_end = self.outline_m[by_angle[self.outline_ends - 1]]
        right_m = _distances_m(right_end, xy_m) + _distances_m(right_end, goal_xy_m)
        left_m = _distances_m(left_end, xy_m) + _distances_m(left_end, goal_xy_m)
        return np.where(right_m <= left_m + _TIE, 1.0, -1.0)

    def distances(self, xy_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The distance (m) from `xy_m` to each cell's square, (N,), and the unit direction
        from that square's nearest point to `xy_m`, (N, 2)."""
        offset = xy_m - self.centres_m
        outside = np.sign(offset) * np.maximum(np.abs(offset) - self.half_cell_m, 0.0)
        distance = np.hypot(outside[:, 0], outside[:, 1])
        # Inside a square (only at a blocked start) the centre gives the direction.
        vector = np.where((distance > 0.0)[:, None], outside, offset)
        length = np.hypot(vector[:, 0], vector[:, 1])
        away = vector / np.where(length > 0.0, length, 1.0)[:, None]
        return distance, away


def _distances_m(points_m: FloatArray, xy_m: FloatArray) -> FloatArray:
    offset = points_m - xy_m
    return np.asarray(np.hypot(offset[:, 0], offset[:, 1]))


# --- motion ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionLimits:
    """The machine's limits in SI units (from `PotentialFieldSettings`)."""

    max_speed_mps: float
    max_accel_mps2: float
    max_decel_mps2: float
    max_turn_rate_radps: float
    max_lateral_accel_mps2: float

    @classmethod
    def of(cls, settings: PotentialFieldSettings) -> MotionLimits:
        """The limits a settings section declares."""
        return cls(
            settings.max_speed_mps,
            settings.max_accel_mps2,
            settings.max_decel_mps2,
            math.radians(settings.max_turn_rate_degps),
            settings.max_lateral_accel_mps2,
        )


def wrap_rad(angle_rad: float) -> float:
    """The angle in [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def advance(
    speed_mps: float, course_rad: float, field_mps: FloatArray, limits: MotionLimits, dt_s: float
) -> tuple[float, float]:
    """One step of the robot through the field: the new (speed, course).

    The demanded speed is min(|F|, v_max)·max(cos(χ_F − χ), 0), reached within the
    acceleration limits; the course then turns towards χ_F by at most
    min(ω_max, a_lat / v)·dt at the new speed v.
    """
    demand_mps = math.hypot(*field_mps)
    if demand_mps < _NO_FIELD_MPS:
        error_rad, target_mps = 0.0, 0.0
    else:
        error_rad = wrap_rad(math.atan2(field_mps[1], field_mps[0]) - course_rad)
        target_mps = min(demand_mps, limits.max_speed_mps) * max(math.cos(error_rad), 0.0)
    speed = min(
        max(target_mps, speed_mps - limits.max_decel_mps2 * dt_s),
        speed_mps + limits.max_accel_mps2 * dt_s,
    )
    speed = max(speed, 0.0)
    turn_rate = limits.max_turn_rate_radps
    if speed > 0.0:
        turn_rate = min(turn_rate, limits.max_lateral_accel_mps2 / speed)
    turn_rad = min(max(error_rad, -turn_rate * dt_s), turn_rate * dt_s)
    return speed, course_rad + turn_rad


def enters_dilated(grid: OccupancyGrid, start_m: FloatArray, end_m: FloatArray) -> bool:
    """Whether the straight step start → end passes through a dilated cell: exactly, by
    testing one point inside every piece of the step between two crossings of grid lines
    (a step that only touches a cell's corner or edge does not enter it), and the end."""
    delta = end_m - start_m
    crossings = [np.array([0.0, 1.0])]
    for axis in (0, 1):
        if delta[axis] == 0.0:
            continue
        low, high = sorted((start_m[axis], end_m[axis]))
        origin = grid.origin_m[axis]
        first = math.ceil((low - origin) / grid.resolution_m)
        last = math.floor((high - origin) / grid.resolution_m)
        lines = origin + grid.resolution_m * np.arange(first, last + 1, dtype=np.float64)
        crossings.append((lines - start_m[axis]) / delta[axis])
    fractions = np.unique(np.clip(np.concatenate(crossings), 0.0, 1.0))
    inside = np.r_[0.5 * (fractions[:-1] + fractions[1:]), 1.0]
    samples = start_m + inside[:, None] * delta
    return bool(grid.is_occupied(samples[:, 0], samples[:, 1]).any())


# --- the planner ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Agents:
    """The agents at one step: positions (A, 2), velocities (A, 2), and body + agent radii
    (A,)."""

    xy_m: FloatArray
    velocity_mps: FloatArray
    reach_m: FloatArray


class _TrapWatch:
    """The local-minimum rules along one integrated path (see the module docstring)."""

    def __init__(
        self,
        settings: PotentialFieldSettings,
        step_s: float,
        start_xy_m: FloatArray,
        start_course_rad: float,
        goal_m: float,
    ) -> None:
        self._settings = settings
        self._step_s = step_s
        self._stall_steps = max(1, round(settings.stall_window_s / step_s))
        self._progress_steps = max(1, round(settings.progress_window_s / step_s))
        window_s = self._stall_steps * step_s
        self._stall_turn_rad = 0.5 * math.radians(settings.max_turn_rate_degps) * window_s
        self._positions = [start_xy_m]
        self._courses = [start_course_rad]
        self._closest_m = goal_m
        self._since_progress = 0
        self.held_by_agents = False
        """Stalled at the last step with agents within their influence."""

    def update(self, xy: FloatArray, course_rad: float, goal_m: float, agents_near: bool) -> str:
        """Record a step; what traps the robot there by the static map alone, or ""."""
        self._positions.append(xy)
        self._courses.append(course_rad)
        if goal_m <= self._closest_m - self._settings.progress_distance_m or agents_near:
            # Time spent among agents is waiting, not a trap: it does not count.
            self._closest_m = min(self._closest_m, goal_m)
            self._since_progress = 0
        else:
            self._since_progress += 1
        stalled = self._stalled()
        self.held_by_agents = stalled and agents_near
        if agents_near:
            return ""
        if stalled:
            return (
                f"moved less than {self._settings.stall_distance_m:g} m in "
                f"{self._stall_steps * self._step_s:.1f} s"
            )
        if self._since_progress >= self._progress_steps:
            return (
                f"no {self._settings.progress_distance_m:g} m of progress towards it in "
                f"{self._progress_steps * self._step_s:.1f} s (closest {self._closest_m:.2f} m)"
            )
        return ""

    def _stalled(self) -> bool:
        window = self._stall_steps
        if len(self._courses) <= window:
            return False
        moved_m = math.hypot(*(self._positions[-1] - self._positions[-1 - window]))
        turned_rad = abs(wrap_rad(self._courses[-1] - self._courses[-1 - window]))
        return moved_m < self._settings.stall_distance_m and turned_rad < self._stall_turn_rad


class PotentialFieldPlanner:
    """Potential-field local planner (see the module docstring for the field and rules).

    Args:
        settings: gains, radii and limits (`PotentialFieldSettings`).
        local: the local planners' shared settings; only `step_s` is read.
        body_radius_m: the robot's body radius (`robot.body_radius_m`), for agent clearance.
        clock: read for `elapsed_s` only.
    """

    name = "potential_field"

    def __init__(
        self,
        settings: PotentialFieldSettings | None = None,
        *,
        local: LocalPlannerSettings | None = None,
        body_radius_m: float = 1.5,
        clock: Clock = time.perf_counter,
    ) -> None:
        self.settings = settings if settings is not None else PotentialFieldSettings()
        self.step_s = (local if local is not None else LocalPlannerSettings()).step_s
        self.body_radius_m = float(body_radius_m)
        self._limits = MotionLimits.of(self.settings)
        self._clock = clock
        self._horizon_steps = max(1, round(self.settings.horizon_s / self.step_s))

    def plan(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        occupancy: Any,
        local_goal_xy_m: tuple[float, float],
        budget_s: float,
    ) -> LocalPlan:
        """One planning step (see `LocalPlanner.plan`): the integrated path, or BLOCKED at
        the robot's position with a note, or FAILED on input it cannot use.

        `stats`: `steps` (integration steps run), `elapsed_s`, `over_budget`,
        and `min_agent_clearance_m` (gap between body and agent circles along the path,
        against the agents' predicted positions; inf without agents).
        """
        started_s = self._clock()
        origin = np.array([robot.x_m, robot.y_m], dtype=np.float64)
        problem = self._input_problem(robot, agents, occupancy, local_goal_xy_m)
        if problem:
            return self._result(origin[None], LocalPlanStatus.FAILED, problem, started_s, budget_s)
        grid: OccupancyGrid | None = occupancy
        blocked = self._start_blocked(grid, origin) if grid is not None else ""
        if blocked:
            return self._result(origin[None], LocalPlanStatus.BLOCKED, blocked, started_s, budget_s)
        return self._integrate(robot, agents, grid, local_goal_xy_m, started_s, budget_s)

    # --- checks -------------------------------------------------------------------------------

    def _input_problem(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        occupancy: Any,
        goal: tuple[float, float],
    ) -> str:
        state = (robot.x_m, robot.y_m, robot.yaw_rad, robot.vx_mps, robot.vy_mps)
        if not all(math.isfinite(value) for value in state):
            return f"non-finite robot state {state}"
        if len(goal) != 2 or not all(math.isfinite(value) for value in goal):
            return f"non-finite local goal {goal}"
        for agent in agents:
            if not (math.isfinite(agent.radius_m) and agent.radius_m >= 0.0):
                return f"agent {agent.track_id}: radius {agent.radius_m} is not finite and ≥ 0"
        if occupancy is not None:
            if not isinstance(occupancy, OccupancyGrid):
                return f"occupancy must be an OccupancyGrid or None, got {type(occupancy)}"
            origin_ok = all(math.isfinite(value) for value in occupancy.origin_m)
            if not (origin_ok and math.isfinite(occupancy.resolution_m)):
                return "occupancy grid with a non-finite origin or resolution"
            if occupancy.resolution_m <= 0.0:
                return f"occupancy grid resolution {occupancy.resolution_m} m is not > 0"
        return ""

    @staticmethod
    def _start_blocked(grid: OccupancyGrid, origin: FloatArray) -> str:
        """Why no motion can start from `origin` on `grid`, or ""."""
        i, j = (int(index) for index in grid.cell_of(origin[0], origin[1]))
        if grid.is_occupied(origin[0], origin[1]):
            return (
                f"robot centre in dilated cell ({i}, {j}): the static map has an obstacle "
                "within the robot's radius; no collision-free motion starts here"
            )
        offsets = np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
        x, y = grid.cell_centre_m(i + offsets[:, 0], j + offsets[:, 1])
        if grid.is_occupied(x, y).all():
            return f"walled in: all eight cells around the robot's cell ({i}, {j}) are dilated"
        return ""

    # --- integration --------------------------------------------------------------------------

    def _integrate(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        grid: OccupancyGrid | None,
        local_goal_xy_m: tuple[float, float],
        started_s: float,
        budget_s: float,
    ) -> LocalPlan:
        settings, dt = self.settings, self.step_s
        goal = np.array(local_goal_xy_m, dtype=np.float64)
        xy = np.array([robot.x_m, robot.y_m], dtype=np.float64)
        speed = robot.speed_mps
        course = math.atan2(robot.vy_mps, robot.vx_mps) if speed > _MOVING_MPS else robot.yaw_rad
        steps = self._horizon_steps
        agents_v = agent_velocities_mps(agents, dt, settings.velocity_window_steps)
        agents_xy = predict_agents_m(agents, agents_v, dt, steps)
        agent_reach_m = self.body_radius_m + np.array([agent.radius_m for agent in agents])
        static = None
        if grid is not None:
            travel_m = max(speed, self._limits.max_speed_mps) * steps * dt
            static = StaticRepulsors.near(
                grid, xy, travel_m + settings.map_influence_m, settings.map_influence_m
            )
        # The side each map region is passed on, 0 until chosen; chosen once per plan.
        map_sides = np.zeros(static.regions_count if static is not None else 0)

        path = [xy]
        watch = _TrapWatch(settings, dt, xy, course, math.hypot(*(goal - xy)))
        min_clearance_m = math.inf
        note = ""
        status = LocalPlanStatus.OK
        step = 0
        for step in range(steps):
            velocity = speed * np.array([math.cos(course), math.sin(course)])
            field = self._field(
                xy,
                velocity,
                goal,
                _Agents(agents_xy[step], agents_v, agent_reach_m),
                static,
                map_sides,
            )
            new_speed, new_course = advance(speed, course, field, self._limits, dt)
            heading = np.array([math.cos(new_course), math.sin(new_course)])
            new_xy = xy + new_speed * dt * heading
            if grid is not None and enters_dilated(grid, xy, new_xy):
                new_speed = max(speed - self._limits.max_decel_mps2 * dt, 0.0)
                new_xy = xy + new_speed * dt * heading
                if enters_dilated(grid, xy, new_xy):
                    note = (
                        f"path cut after {step} steps: braking at max_decel_mps2 could not "
                        "keep the next step out of the static map's dilated cells"
                    )
                    if step == 0:
                        status = LocalPlanStatus.BLOCKED
                    break
            xy, speed, course = new_xy, new_speed, new_course
            path.append(xy)
            clearance = self._agent_clearance_m(xy, agents_xy[step + 1], agent_reach_m)
            if clearance.size:
                min_clearance_m = min(min_clearance_m, float(clearance.min()))
            goal_m = math.hypot(*(goal - xy))
            if goal_m <= settings.goal_tolerance_m:
                note = f"reaches the local goal in {step + 1} steps"
                break
            agents_near = bool((clearance < settings.agent_influence_m).any())
            trapped = watch.update(xy, course, goal_m, agents_near)
            if trapped:
                status = LocalPlanStatus.BLOCKED
                note = (
                    f"local minimum of the potential field at ({xy[0]:.2f}, {xy[1]:.2f}) m, "
                    f"{goal_m:.2f} m from the local goal, after {(step + 1) * dt:.1f} s: "
                    f"{trapped}, held by the static map alone (a concave obstacle or a wall "
                    "across the way); later plans would stay there: the route needs another "
                    "way round"
                )
                break
        else:
            if watch.held_by_agents:
                status = LocalPlanStatus.BLOCKED
                note = (
                    f"stalled at ({xy[0]:.2f}, {xy[1]:.2f}) m at the horizon's end, held by "
                    "agents within agent_influence_m"
                )
        steps_run = step + 1
        result_path = np.stack(path) if status is LocalPlanStatus.OK else path[0][None]
        if not np.all(np.isfinite(result_path)):
            status, note = LocalPlanStatus.FAILED, "non-finite position in the integrated path"
            result_path = path[0][None]
        return self._result(
            result_path,
            status,
            note,
            started_s,
            budget_s,
            steps=steps_run,
            min_agent_clearance_m=min_clearance_m,
        )

    def _field(
        self,
        xy: FloatArray,
        velocity_mps: FloatArray,
        goal: FloatArray,
        agents: _Agents,
        static: StaticRepulsors | None,
        map_sides: FloatArray,
    ) -> FloatArray:
        """The field at `xy` (m/s, (2,)); chooses the side of each map region it meets for
        the first time in `map_sides` (in place)."""
        settings = self.settings
        field = attraction_mps(xy, goal, settings.attraction_speed_mps, settings.arrival_radius_m)
        to_goal = goal - xy
        to_goal_m = math.hypot(*to_goal)
        goal_direction = to_goal / to_goal_m if to_goal_m > 0.0 else np.zeros(2)
        if agents.xy_m.shape[0]:
            offset = xy - agents.xy_m
            distance = np.hypot(offset[:, 0], offset[:, 1])
            # An agent exactly on the robot's centre pushes it back from the goal.
            away = np.where(
                (distance > 0.0)[:, None],
                offset / np.where(distance > 0.0, distance, 1.0)[:, None],
                -goal_direction,
            )
            closing_mps = np.maximum(-((velocity_mps - agents.velocity_mps) * away).sum(1), 0.0)
            field += self._push(
                distance - agents.reach_m - settings.agent_lookahead_s * closing_mps,
                away,
                passing_sides(xy, agents.xy_m, goal),
                settings.agent_influence_m,
                settings.agent_repulsion_mps,
                settings.agent_circulation_ratio,
            )
        if static is not None:
            distance, away = static.distances(xy)
            meeting = np.zeros(map_sides.size, dtype=bool)
            meeting[static.region[distance < settings.map_influence_m]] = True
            meeting &= map_sides == 0.0
            if meeting.any():
                map_sides[meeting] = static.region_sides(xy, goal)[meeting]
            field += static.weight * self._push(
                distance,
                away,
                map_sides[static.region],
                settings.map_influence_m,
                settings.map_repulsion_mps,
                settings.map_circulation_ratio,
            )
        return field

    def _push(
        self,
        clearance_m: FloatArray,
        away: FloatArray,
        sides: FloatArray,
        influence_m: float,
        gain_mps: float,
        circulation_ratio: float,
    ) -> FloatArray:
        """Repulsion plus circulation of a set of repulsors, summed (m/s, (2,))."""
        magnitude = repulsion_speed_mps(
            clearance_m, influence_m, gain_mps, self.settings.min_clearance_m
        )
        if not magnitude.any():
            return np.zeros(2)
        sideways = circulation_directions(away, sides)
        return np.asarray(magnitude @ (away + circulation_ratio * sideways))

    @staticmethod
    def _agent_clearance_m(
        xy: FloatArray, agents_xy: FloatArray, agent_reach_m: FloatArray
    ) -> FloatArray:
        offset = xy - agents_xy
        return np.asarray(np.hypot(offset[:, 0], offset[:, 1]) - agent_reach_m)

    def _result(
        self,
        path_xy_m: FloatArray,
        status: LocalPlanStatus,
        note: str,
        started_s: float,
        budget_s: float,
        *,
        steps: int = 0,
        min_agent_clearance_m: float = math.inf,
    ) -> LocalPlan:
        elapsed_s = self._clock() - started_s
        stats: dict[str, Any] = {
            "steps": steps,
            "elapsed_s": elapsed_s,
            "over_budget": bool(elapsed_s > budget_s),
            "min_agent_clearance_m": min_agent_clearance_m,
        }
        return LocalPlan(path_xy_m, status, self.step_s, stats, note)
