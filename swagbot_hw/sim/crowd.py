"""The simulated crowd of §4.2: agents that walk to random goals in a rectangular field,
avoiding each other, posts and — when it is visible to them — the robot.

Each agent has the radius 0.5 m, a preferred speed drawn uniformly from 0.1–1.5 m/s (also its
max speed) and avoids neighbours whose edges are within 1.5 m (`orca.py`). On reaching its
goal it picks a new one anywhere in the field, so the crowd keeps moving for as long as the
trial lasts (the pedestrians of the crowd interaction trial did the same). The number of agents
comes from the density, in m² of field per agent (10 dense, 25 sparse).

Two models share the interface: ORCA (default) and the social-force model (Helbing & Molnár
1995, in the circular form of Helbing, Farkas & Vicsek 2000), which lets agents touch.

What it does not model: walls or the field's edge (agents may be pushed out of it and come
back for their next goal), groups, herding, heading or body shape (agents are discs that turn
on the spot), acceleration limits under ORCA, reaction to the robot's shape or noise, agents
that give up on an unreachable goal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from swagbot_hw.sim.orca import (
    FloatArray,
    IntArray,
    OrcaParameters,
    PassiveBodies,
    edge_distances_m,
    orca_velocities,
)

CrowdModel = Literal["orca", "social_force"]

# Free space kept between agents, posts and the robot when the starts are drawn: ORCA needs no
# overlap to begin with, and a little slack keeps the first steps off the collision branch.
START_CLEARANCE_M = 0.1
# Attempts per agent at drawing a free start before the field counts as too full.
START_ATTEMPTS_COUNT = 1000

# Social force (Helbing, Farkas & Vicsek 2000, per unit mass of an 80 kg pedestrian).
SOCIAL_RELAXATION_S = 0.5  # time to regain the preferred velocity
SOCIAL_STRENGTH_MPS2 = 25.0  # A / m = 2000 N / 80 kg
SOCIAL_RANGE_M = 0.08  # B
SOCIAL_BODY_STIFFNESS_PS2 = 1500.0  # k / m = 1.2e5 kg/s² / 80 kg: pushes back on contact
SOCIAL_ANISOTROPY = 0.5  # λ: weight of what is behind an agent against what is ahead


class RobotBody(NamedTuple):
    """The robot as the agents see it: a disc with a velocity (it does not run ORCA)."""

    position_m: ArrayLike
    velocity_mps: ArrayLike
    radius_m: float


@dataclass(frozen=True)
class FieldBounds:
    """The rectangular field agents start in and pick their goals in (metres, world frame)."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float

    def __post_init__(self) -> None:
        if not (self.x_max_m > self.x_min_m and self.y_max_m > self.y_min_m):
            raise ValueError(f"empty field: {self}")

    @property
    def area_m2(self) -> float:
        """Field area."""
        return (self.x_max_m - self.x_min_m) * (self.y_max_m - self.y_min_m)

    def sample_m(self, rng: np.random.Generator, count: int) -> FloatArray:
        """`count` points drawn uniformly in the field, (count, 2)."""
        low = np.array([self.x_min_m, self.y_min_m])
        high = np.array([self.x_max_m, self.y_max_m])
        points: FloatArray = rng.uniform(low, high, size=(count, 2))
        return points


@dataclass(frozen=True)
class CrowdStepReport:
    """What one crowd step did.

    Attributes:
        infeasible_count: agents whose ORCA half-planes left no velocity (least-violating
            velocity taken; always 0 under the social-force model).
        goals_repicked_count: agents that reached their goal and picked a new one.
    """

    infeasible_count: int
    goals_repicked_count: int


class Crowd:
    """Agents walking between random goals in a field (§4.2), stepped by `step`.

    State, all (N, …) numpy arrays updated in place by `step`: `positions_m`,
    `velocities_mps`, `radii_m`, `goals_m`, `preferred_speeds_mps` (also each agent's max
    speed) and `goals_reached_count` (per agent).
    """

    def __init__(
        self,
        bounds: FieldBounds,
        rng: np.random.Generator,
        *,
        count: int | None = None,
        density_m2: float | None = None,
        agent_radius_m: float = 0.5,
        agent_min_speed_mps: float = 0.1,
        agent_max_speed_mps: float = 1.5,
        neighbour_distance_m: float = 1.5,
        time_horizon_s: float = 5.0,
        max_neighbours_count: int = 10,
        safety_margin_m: float = 0.05,
        goal_tolerance_m: float = 0.5,
        posts: PassiveBodies | None = None,
        model: CrowdModel = "orca",
    ) -> None:
        """Draw the agents: speeds, starts (no overlap with each other or the posts), goals.

        Args:
            bounds: the field.
            rng: the only source of randomness: the same seed gives the same crowd and run.
            count: number of agents; give either this or `density_m2`.
            density_m2: m² of field per agent (§4.2: 10 dense, 25 sparse); the count is the
                area divided by it, rounded down.
            agent_radius_m: radius of every agent (§4.2: 0.5 m).
            agent_min_speed_mps: slowest preferred speed (§4.2: 0.1 m/s).
            agent_max_speed_mps: fastest preferred speed (§4.2: 1.5 m/s).
            neighbour_distance_m: ORCA neighbour distance, edge to edge (§4.2: 1.5 m); also the
                social-force model's interaction range.
            time_horizon_s: ORCA time horizon.
            max_neighbours_count: ORCA's most agents avoided at once.
            safety_margin_m: ORCA's skin added to combined radii (`OrcaParameters`).
            goal_tolerance_m: an agent whose centre is this close to its goal has arrived.
            posts: static discs the agents avoid (full responsibility, hard constraints).
            model: "orca" or "social_force".

        Raises:
            ValueError: for a bad count/density pair, speeds, radius, tolerance or model, or a
                field too full to place every agent without overlap.
        """
        if (count is None) == (density_m2 is None):
            raise ValueError("give exactly one of count and density_m2")
        if density_m2 is not None:
            if not density_m2 > 0.0:
                raise ValueError(f"density_m2 must be > 0, got {density_m2!r}")
            count = int(bounds.area_m2 // density_m2)
        assert count is not None
        if count < 0:
            raise ValueError(f"count must be ≥ 0, got {count!r}")
        if not 0.0 <= agent_min_speed_mps <= agent_max_speed_mps:
            raise ValueError(
                "need 0 ≤ agent_min_speed_mps ≤ agent_max_speed_mps, got "
                f"{agent_min_speed_mps!r}, {agent_max_speed_mps!r}"
            )
        if not agent_radius_m > 0.0:
            raise ValueError(f"agent_radius_m must be > 0, got {agent_radius_m!r}")
        if not goal_tolerance_m > 0.0:
            raise ValueError(f"goal_tolerance_m must be > 0, got {goal_tolerance_m!r}")
        if model not in ("orca", "social_force"):
            raise ValueError(f"model must be 'orca' or 'social_force', got {model!r}")

        self.bounds = bounds
        self.model: CrowdModel = model
        self.orca_parameters = OrcaParameters(
            time_horizon_s=time_horizon_s,
            neighbour_distance_m=neighbour_distance_m,
            max_neighbours_count=max_neighbours_count,
            safety_margin_m=safety_margin_m,
        )
        self.goal_tolerance_m = goal_tolerance_m
        self.posts = posts if posts is not None else PassiveBodies.empty()
        self._rng = rng
        self.radii_m: FloatArray = np.full(count, agent_radius_m)
        self.preferred_speeds_mps: FloatArray = rng.uniform(
            agent_min_speed_mps, agent_max_speed_mps, size=count
        )
        self.positions_m: FloatArray = self._draw_starts(count, agent_radius_m)
        self.velocities_mps: FloatArray = np.zeros((count, 2))
        self.goals_m: FloatArray = bounds.sample_m(rng, count)
        self.goals_reached_count: IntArray = np.zeros(count, dtype=np.intp)
        self.time_s = 0.0

    @property
    def count(self) -> int:
        """Number of agents."""
        return int(self.radii_m.shape[0])

    def step(
        self, dt_s: float, robot: RobotBody | None = None, robot_visible: bool = True
    ) -> CrowdStepReport:
        """Advance the crowd by `dt_s`: re-pick reached goals, choose velocities, move.

        Args:
            dt_s: step length (0.1 s in the tests; ORCA is exact for any step, the social-force
                model is an explicit integration and wants ≤ 0.1 s).
            robot: the robot's (position, velocity, radius), or None when there is none.
            robot_visible: True: the agents avoid the robot and leave all the avoidance to
                themselves (it does not run ORCA); False: they ignore it (and may walk into it).

        Raises:
            ValueError: when `dt_s` is not positive.
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        repicked = self._repick_reached_goals()
        preferred = self._preferred_velocities_mps(dt_s)
        passive = None
        if robot is not None and robot_visible:
            passive = PassiveBodies(
                np.asarray(robot.position_m, dtype=np.float64).reshape(1, 2),
                np.asarray(robot.velocity_mps, dtype=np.float64).reshape(1, 2),
                np.array([float(robot.radius_m)]),
            )
        infeasible_count = 0
        if self.count == 0:
            pass
        elif self.model == "orca":
            result = orca_velocities(
                self.positions_m,
                self.velocities_mps,
                self.radii_m,
                preferred,
                self.preferred_speeds_mps,
                self.orca_parameters,
                dt_s,
                passive=passive,
                obstacles=self.posts if self.posts.count else None,
            )
            self.velocities_mps = result.velocities_mps
            infeasible_count = int(result.infeasible.sum())
        else:
            self.velocities_mps = self._social_force_velocities_mps(preferred, dt_s, passive)
        self.positions_m = self.positions_m + self.velocities_mps * dt_s
        self.time_s += dt_s
        return CrowdStepReport(infeasible_count, repicked)

    def min_pair_distance_m(self) -> float:
        """Smallest centre-to-centre distance between two agents (+inf under two agents)."""
        if self.count < 2:
            return float("inf")
        offsets = self.positions_m[None, :, :] - self.positions_m[:, None, :]
        distances = np.hypot(offsets[..., 0], offsets[..., 1])
        np.fill_diagonal(distances, np.inf)
        return float(distances.min())

    def min_pair_clearance_m(self) -> float:
        """Smallest edge-to-edge distance between two agents; negative when two overlap."""
        if self.count < 2:
            return float("inf")
        return float(edge_distances_m(self.positions_m, self.radii_m).min())

    def _draw_starts(self, count: int, radius_m: float) -> FloatArray:
        """Uniform starts, redrawn until clear of the agents placed so far and of the posts:
        random because perfectly symmetric ORCA scenes deadlock."""
        placed = np.zeros((count, 2))
        for index in range(count):
            for _ in range(START_ATTEMPTS_COUNT):
                candidate = self.bounds.sample_m(self._rng, 1)[0]
                if self._is_clear(candidate, radius_m, placed[:index]):
                    placed[index] = candidate
                    break
            else:
                raise ValueError(
                    f"could not place agent {index + 1} of {count} without overlap in "
                    f"{self.bounds.area_m2:g} m²; use fewer agents or a larger field"
                )
        return placed

    def _is_clear(self, candidate_m: FloatArray, radius_m: float, placed_m: FloatArray) -> bool:
        if placed_m.shape[0]:
            offsets = placed_m - candidate_m
            if np.hypot(offsets[:, 0], offsets[:, 1]).min() < 2.0 * radius_m + START_CLEARANCE_M:
                return False
        if self.posts.count:
            offsets = self.posts.positions_m - candidate_m
            gaps = np.hypot(offsets[:, 0], offsets[:, 1]) - self.posts.radii_m - radius_m
            if gaps.min() < START_CLEARANCE_M:
                return False
        return True

    def _repick_reached_goals(self) -> int:
        to_goal = self.goals_m - self.positions_m
        reached = np.hypot(to_goal[:, 0], to_goal[:, 1]) < self.goal_tolerance_m
        count = int(reached.sum())
        if count:
            self.goals_m[reached] = self.bounds.sample_m(self._rng, count)
            self.goals_reached_count[reached] += 1
        return count

    def _preferred_velocities_mps(self, dt_s: float) -> FloatArray:
        """Straight at the goal at the preferred speed, slower in the last step so as not to
        overshoot it."""
        to_goal = self.goals_m - self.positions_m
        distance = np.hypot(to_goal[:, 0], to_goal[:, 1])
        speed = np.minimum(self.preferred_speeds_mps, distance / dt_s)
        scale = np.where(distance > 0.0, speed / np.maximum(distance, 1e-300), 0.0)
        preferred: FloatArray = to_goal * scale[:, None]
        return preferred

    def _social_force_velocities_mps(
        self, preferred_mps: FloatArray, dt_s: float, passive: PassiveBodies | None
    ) -> FloatArray:
        """One explicit step of the social-force model: relaxation to the preferred velocity,
        exponential repulsion from agents, robot and posts within range (weaker from behind),
        and a body force on contact; the speed is then capped at the preferred speed."""
        acceleration = (preferred_mps - self.velocities_mps) / SOCIAL_RELAXATION_S
        others = [
            PassiveBodies(self.positions_m, self.velocities_mps, self.radii_m),
            self.posts,
        ]
        if passive is not None:
            others.append(passive)
        speed = np.hypot(self.velocities_mps[:, 0], self.velocities_mps[:, 1])
        heading = np.where(
            (speed > 0.0)[:, None],
            self.velocities_mps / np.maximum(speed, 1e-300)[:, None],
            0.0,
        )
        for index, bodies in enumerate(others):
            if bodies.count == 0:
                continue
            offsets = self.positions_m[:, None, :] - bodies.positions_m[None, :, :]
            distance = np.hypot(offsets[..., 0], offsets[..., 1])
            gap = distance - self.radii_m[:, None] - bodies.radii_m[None, :]
            near = gap < self.orca_parameters.neighbour_distance_m
            if index == 0:
                np.fill_diagonal(near, False)
            away = offsets / np.maximum(distance, 1e-9)[..., None]
            # cos φ between the agent's heading and the direction to the other body.
            cos_phi = -(heading[:, None, :] * away).sum(axis=-1)
            weight = SOCIAL_ANISOTROPY + (1.0 - SOCIAL_ANISOTROPY) * (1.0 + cos_phi) / 2.0
            magnitude = SOCIAL_STRENGTH_MPS2 * np.exp(-gap / SOCIAL_RANGE_M) * weight
            magnitude += SOCIAL_BODY_STIFFNESS_PS2 * np.maximum(-gap, 0.0)
            acceleration += (np.where(near, magnitude, 0.0)[..., None] * away).sum(axis=1)
        velocities = self.velocities_mps + acceleration * dt_s
        new_speed = np.hypot(velocities[:, 0], velocities[:, 1])
        over = new_speed > self.preferred_speeds_mps
        velocities[over] *= (self.preferred_speeds_mps[over] / new_speed[over])[:, None]
        result: FloatArray = velocities
        return result
