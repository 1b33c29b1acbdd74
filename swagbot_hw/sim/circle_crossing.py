"""The circle-crossing test of the local planners (issue 11, `docs/planners.md`).

Five agents start at random on a 4 m circle round the middle of the robot's straight route
and walk through the middle, past the antipodal point and on out of the way (`exit_m`), at
0.5–1 m/s under ORCA; with `reacting` (the default) they see the robot and avoid it, as
people do. The robot crosses from (−7, 0) to (7, 0). An episode succeeds when the robot's
centre comes within 0.5 m of the goal inside the time limit with no collision (centre
distance below the body radius + the agent radius, 1.5 + 0.5 m).

Everything above the tracker runs as on the robot, at the planning step (0.2 s):

- **perception** is perfect: every agent's true position, as a track, into the same
  `AgentHistoryBuffer` the controller uses;
- **the mode switcher** (Alg. 4) with the config's settings decides the reference each step;
  a plan asked for at one step arrives at the next (the planning delay is one step);
- **the fail-safe** (only with `failsafe`, see there) looks at the nearest point of each
  agent's disc every crowd step (0.1 s): inside the fail-safe area it brakes at the gate's
  deceleration and holds until the area has been clear for `safety.failsafe.clear_hold_s`;
- **the tracker** is ideal: the robot takes the followed plan's velocity and closes any gap
  to it at `PLAN_PULL_PS`, within the MCTS's speed and acceleration limits.

The world steps at 0.1 s. Deterministic for a seed; the planner's own clock decides how
much it searches (a frozen clock with `max_iterations_count` makes a run independent of the
machine's load).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from planning.local.base import LocalPlan, LocalPlanner, RobotState
from planning.local.factory import engages_dynamic_mode
from planning.local.history import AgentHistoryBuffer
from planning.mode_switcher import Mode, ModeSwitcher, Reference, local_to_base
from safety.zones import failsafe_area
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.messages import Track
from swagbot_hw.sim.crowd import Crowd, FieldBounds, RobotBody

FloatArray = npt.NDArray[np.float64]

WORLD_STEP_S = 0.1
#: How fast the ideal tracker closes a gap to the followed plan (1/s).
PLAN_PULL_PS = 1.0


@dataclass(frozen=True)
class CircleCrossing:
    """The scenario's geometry and limits (the issue's numbers by default)."""

    agents_count: int = 5
    circle_radius_m: float = 4.0
    start_xy_m: tuple[float, float] = (-7.0, 0.0)
    goal_xy_m: tuple[float, float] = (7.0, 0.0)
    agent_min_speed_mps: float = 0.5
    agent_max_speed_mps: float = 1.0
    agent_radius_m: float = 0.5
    time_limit_s: float = 60.0
    goal_tolerance_m: float = 0.5
    reacting: bool = True
    exit_m: float = 10.0
    """Agents walk on this far beyond the antipodal point, out of the robot's way, and stand."""
    failsafe: bool = False
    """Include the fail-safe. Off for the planner comparison: on a 4 m circle its area
    (2 m beyond a 1.5 m body, more at speed) always holds someone, so it would stop every
    planner and the test would measure the fail-safe, not the planner."""
    local_goal_ahead_m: float = 10.0
    """The local goal's distance ahead along the route (§4.3)."""


@dataclass
class CrossingResult:
    """One episode's outcome and what it cost."""

    seed: int
    planner: str
    reached: bool
    time_s: float
    collided: bool
    min_clearance_m: float
    """Smallest gap between the robot's body and an agent's disc (m); < 0 is a collision."""
    failsafe_stop_s: float
    dynamic_s: float
    decisions: int
    plan_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    modes: dict[str, int] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Reached without a collision."""
        return self.reached and not self.collided

    def summary(self) -> dict[str, Any]:
        """Plain numbers for a table."""
        return {
            "seed": self.seed,
            "planner": self.planner,
            "success": self.success,
            "reached": self.reached,
            "collided": self.collided,
            "time_s": round(self.time_s, 2),
            "min_clearance_m": round(self.min_clearance_m, 3),
            "failsafe_stop_s": round(self.failsafe_stop_s, 2),
            "dynamic_s": round(self.dynamic_s, 2),
            "plan_ms_median": round(statistics.median(self.plan_ms), 2) if self.plan_ms else None,
            "iterations_median": statistics.median(self.iterations) if self.iterations else None,
        }


def _crowd(scenario: CircleCrossing, rng: np.random.Generator) -> Crowd:
    half = scenario.circle_radius_m + 8.0
    crowd = Crowd(
        FieldBounds(-half, -half, half, half),
        rng,
        count=0,
        agent_radius_m=scenario.agent_radius_m,
    )
    count = scenario.agents_count
    # Random angles, at least one diameter apart on the circle, so that no two start inside
    # each other.
    min_gap_rad = 2.0 * math.asin(
        min(1.0, 1.1 * scenario.agent_radius_m / scenario.circle_radius_m)
    )
    angles: list[float] = []
    while len(angles) < count:
        angle = float(rng.uniform(0.0, 2.0 * math.pi))
        if all(abs(math.remainder(angle - a, 2.0 * math.pi)) >= 2.0 * min_gap_rad for a in angles):
            angles.append(angle)
    on_circle = scenario.circle_radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
    crowd.positions_m = on_circle.astype(np.float64)
    exit_ratio = (scenario.circle_radius_m + scenario.exit_m) / scenario.circle_radius_m
    crowd.goals_m = -exit_ratio * on_circle.astype(np.float64)
    crowd.velocities_mps = np.zeros((count, 2))
    crowd.radii_m = np.full(count, scenario.agent_radius_m)
    crowd.preferred_speeds_mps = rng.uniform(
        scenario.agent_min_speed_mps, scenario.agent_max_speed_mps, count
    )
    crowd.goals_reached_count = np.zeros(count, dtype=np.intp)
    return crowd


def _nearest_disc_points(
    centres_m: FloatArray, radii_m: FloatArray, robot_xy_m: FloatArray
) -> FloatArray:
    """The point of each agent's disc nearest the robot's centre (what a LiDAR sees first)."""
    offset = robot_xy_m - centres_m
    distance = np.hypot(offset[:, 0], offset[:, 1])
    scale = np.where(distance > 1e-9, np.minimum(radii_m / np.maximum(distance, 1e-9), 1.0), 0.0)
    return np.asarray(centres_m + offset * scale[:, None], np.float64)


def _plan_position(plan: LocalPlan, start_s: float, t_s: float) -> FloatArray:
    """The plan's position at `t_s`, its first point at `start_s` (linear in between, its
    last point after its end)."""
    path = plan.path_xy_m
    k = (t_s - start_s) / plan.step_s
    if k <= 0.0 or path.shape[0] == 1:
        return np.asarray(path[0], np.float64)
    if k >= path.shape[0] - 1:
        return np.asarray(path[-1], np.float64)
    i = int(k)
    f = k - i
    return np.asarray(path[i] * (1.0 - f) + path[i + 1] * f, np.float64)


def run_crossing(
    planner: LocalPlanner,
    config: SwagbotConfig,
    seed: int,
    scenario: CircleCrossing | None = None,
    budget_s: float | None = None,
) -> CrossingResult:
    """One circle-crossing episode with `planner` (see the module docstring)."""
    scenario = scenario or CircleCrossing()
    rng = np.random.default_rng(seed)
    crowd = _crowd(scenario, rng)
    antipodes = crowd.goals_m.copy()
    local = config.planning.local
    step_s = local.step_s
    budget = local.mcts.budget_s if budget_s is None else budget_s
    switcher = ModeSwitcher(
        config.planning.mode_switcher, dynamic_planner=engages_dynamic_mode(planner)
    )
    area = failsafe_area(
        config.robot.body_radius_m,
        config.safety.failsafe_area.semicircle_radius_m,
        config.safety.failsafe_area.sector_angle_deg,
        config.safety.failsafe_area.sector_base_radius_m,
        config.safety.failsafe_area.sector_speed_gain_s,
    )
    histories = AgentHistoryBuffer()
    body_m = config.robot.body_radius_m
    max_speed = min(local.mcts.max_speed_mps, config.control.cruise_speed_mps)
    accel = local.mcts.max_acceleration_mps2
    decel = config.safety.gate.max_decel_mps2
    cruise = config.control.cruise_speed_mps
    clear_hold_s = config.safety.failsafe.clear_hold_s

    start = np.asarray(scenario.start_xy_m, np.float64)
    goal = np.asarray(scenario.goal_xy_m, np.float64)
    route = goal - start
    route_length = float(np.hypot(*route))
    direction = route / route_length
    position = start.copy()
    velocity = np.zeros(2)
    yaw = math.atan2(direction[1], direction[0])

    result = CrossingResult(seed, planner.name, False, 0.0, False, math.inf, 0.0, 0.0, 0)
    latest_plan: LocalPlan | None = None
    pending: LocalPlan | None = None  # delivered at the next planning step
    plan_start_s: dict[int, float] = {}
    decision = None
    failsafe_until_s = -math.inf
    failsafe_on = False
    steps_per_plan = max(1, round(step_s / WORLD_STEP_S))
    modes: dict[str, int] = {}
    total_steps = round(scenario.time_limit_s / WORLD_STEP_S)
    for k in range(total_steps):
        now = k * WORLD_STEP_S
        robot = RobotState(now, float(position[0]), float(position[1]), yaw, *map(float, velocity))
        # The fail-safe, every world step.
        seen = _nearest_disc_points(crowd.positions_m, crowd.radii_m, position)
        base = local_to_base(seen, robot)
        forward = (
            math.cos(yaw) * velocity[0] + math.sin(yaw) * velocity[1],
            -math.sin(yaw) * velocity[0] + math.cos(yaw) * velocity[1],
        )
        if scenario.failsafe and seen.shape[0] and area.contains(base, forward).any():
            failsafe_on = True
            failsafe_until_s = now + clear_hold_s
        elif failsafe_on and now >= failsafe_until_s:
            failsafe_on = False
        # The planning step.
        if k % steps_per_plan == 0:
            histories.update(
                now,
                [
                    Track(i, (float(x), float(y), 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.7), 1.0)
                    for i, (x, y) in enumerate(crowd.positions_m)
                ],
            )
            if pending is not None:
                latest_plan, pending = pending, None
            decision = switcher.update(
                now, robot, crowd.positions_m, failsafe_on, False, False, latest_plan
            )
            result.decisions += 1
            modes[decision.mode.value] = modes.get(decision.mode.value, 0) + 1
            if decision.plan_from is not None:
                along = float(
                    np.clip(
                        (position - start) @ direction + scenario.local_goal_ahead_m,
                        0,
                        route_length,
                    )
                )
                local_goal = start + along * direction
                agents = histories.observations(now, local.observed_steps, step_s)
                plan = planner.plan(
                    decision.plan_from,
                    agents,
                    None,
                    (float(local_goal[0]), float(local_goal[1])),
                    budget,
                )
                plan_start_s[id(plan)] = decision.plan_from.stamp_s
                pending = plan
                elapsed = plan.stats.get("elapsed_s")
                if elapsed is not None:
                    result.plan_ms.append(1000.0 * float(elapsed))
                if "iterations" in plan.stats:
                    result.iterations.append(int(plan.stats["iterations"]))
        assert decision is not None
        if decision.mode is Mode.DYNAMIC:
            result.dynamic_s += WORLD_STEP_S
        # The reference, and the ideal tracker.
        ratio = decision.speed_ratio_at(now)
        target_velocity = np.zeros(2)
        if failsafe_on:
            result.failsafe_stop_s += WORLD_STEP_S
        elif decision.reference is Reference.LONG_TERM_ROUTE:
            to_goal = goal - position
            distance = float(np.hypot(*to_goal))
            speed = min(cruise * ratio, math.sqrt(2.0 * decel * distance))
            target_velocity = to_goal / max(distance, 1e-9) * speed
        elif decision.reference is Reference.DYNAMIC_PLAN and decision.dynamic_plan is not None:
            plan = decision.dynamic_plan
            start_s = plan_start_s.get(id(plan), now)
            # The plan's own velocity, and a gentle pull onto it: chasing its position in one
            # step would make the speed oscillate (the robot is never exactly where the plan
            # expected it, a step after it was asked for).
            here = _plan_position(plan, start_s, now)
            ahead = _plan_position(plan, start_s, now + WORLD_STEP_S)
            feed_forward = (ahead - here) / WORLD_STEP_S
            target_velocity = (feed_forward + PLAN_PULL_PS * (here - position)) * max(ratio, 0.0)
        speed = float(np.hypot(*target_velocity))
        if speed > max_speed:
            target_velocity *= max_speed / speed
        change = target_velocity - velocity
        current_speed = float(np.hypot(*velocity))
        limit = (
            accel if float(np.hypot(*target_velocity)) >= current_speed else decel
        ) * WORLD_STEP_S
        change_norm = float(np.hypot(*change))
        if change_norm > limit:
            change *= limit / change_norm
        velocity = velocity + change
        if float(np.hypot(*velocity)) > 0.05:
            yaw = math.atan2(velocity[1], velocity[0])
        position = position + velocity * WORLD_STEP_S
        body = RobotBody(position.copy(), velocity.copy(), body_m)
        crowd.step(WORLD_STEP_S, body if scenario.reacting else None)
        crowd.goals_m = antipodes.copy()  # an agent that has crossed stays there (no new goal)
        gaps = np.hypot(*(crowd.positions_m - position).T) - crowd.radii_m - body_m
        if gaps.size:
            result.min_clearance_m = min(result.min_clearance_m, float(gaps.min()))
            result.collided = result.collided or bool(gaps.min() < 0.0)
        result.time_s = now + WORLD_STEP_S
        if float(np.hypot(*(goal - position))) <= scenario.goal_tolerance_m:
            result.reached = True
            break
    result.modes = modes
    return result


def success_rate(results: list[CrossingResult]) -> float:
    """The share of episodes that reached the goal without a collision."""
    return sum(r.success for r in results) / len(results) if results else math.nan
