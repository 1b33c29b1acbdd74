"""The long-term planner (§3.2): from a mission's waypoints and the robot's pose to an
energy-minimising, curvature-limited reference path, its energy and time against the battery,
the local goal that moves along it, and replanning around new obstacles (§3.2.2).

`LongTermPlanner` is the facade over the committed stages (`docs/planning.md`):

1. Roadmap (`planning/roadmap.py`, Alg. 1): built for the mission's goals (`build`) or loaded
   (`LongTermPlanner.load`). Goals a loaded roadmap lacks are appended the way Alg. 1 appends
   goals before `GenEdges` (`add_goals`): their nodes, K headings each, are relaxed and
   checked by `roadmap.goal_nodes`, and joined to every node within r_conn in both
   directions by `evaluate_edges` (the same fit, curvature, stability and collision tests
   and costs as the build), without rebuilding the rest.
2. Start: the robot's pose becomes a start node at its heading, connected like a goal with
   one heading, in a throw-away copy of the roadmap (the stored roadmap never holds it). A
   start without a yaw, or whose heading leaves by no edge, gets the K goal headings instead
   (the robot turns on the spot first, as at a goal), and the plan says so.
3. Goal graph: one multi-source Dijkstra per goal on the chosen edge weight
   (`csr("energy_j")`, or `"length_m"` for the shortest-distance tour), `tour.goal_connectivity`.
4. Tour: ATSP from the start (index 0) over the goals, ending at the start, at the mission's
   last waypoint or wherever is cheapest (`tour.solve_tour`; exact Held-Karp up to 16
   places, the start and a return to it included; OR-Tools above).
5. Path: the legs' roadmap edges sampled every `edge_step_m` along their clothoids
   (the samples `Roadmap.route_path` gives), with the stored curvature at each sample and
   each leg's length, energy and time from the edges' costs.

Energy: the edges' costs by the paper's power model at `planning_speed_mps`; with
`planning.long_term.recover_descent_energy` false (the default) the motion term is floored
at 0 W downhill (see that key and `docs/planning.md`: with recovery a path's energy depends
only on its plan length and net climb, so the "energy-optimal" tour is the shortest one).
Turns on the spot at goals and time spent weeding are not in the estimate.

Units: metres, radians (yaw counter-clockwise from +x, east), joules, seconds.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from planning.clothoid_edge import (
    chord_angles,
    linearised_max_curvature_1pm,
    prefilter_bound_1pm,
    sample_clothoids,
)
from planning.roadmap import (
    WEIGHTS,
    BuildReport,
    Edges,
    GoalPlacementError,
    Nodes,
    Roadmap,
    RoadmapError,
    Weight,
    build_roadmap,
    evaluate_edges,
    goal_nodes,
    relaxed_nodes,
    sample_margin_m,
)
from planning.terrain_model import PlanningTerrain
from planning.tour import (
    EXACT_LIMIT_GOALS,
    GoalGraph,
    TourInfeasible,
    goal_connectivity,
    solve_tour,
)
from swagbot_hw.errors import SwagbotError
from swagbot_hw.sim.energy import PowerModel, power_model_from_settings
from swagbot_hw.sim.terrain import BoxObstacle, CylinderObstacle, Fence, NoGoArea, TerrainMap

if TYPE_CHECKING:
    from swagbot_hw.config.model import SwagbotConfig

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
ArrayLike = npt.ArrayLike

End = Literal["start", "last"] | None
ENDS: tuple[str | None, ...] = ("start", "last", None)

#: A waypoint this close (m, in plan) to a roadmap goal is that goal; two waypoints this close
#: are one place (the tour visits the second at no cost).
SAME_PLACE_M = 0.01
#: Joules in a kilowatt-hour.
J_PER_KWH = 3.6e6

Obstacle = CylinderObstacle | BoxObstacle | Fence | NoGoArea


class MissionInfeasible(SwagbotError, ValueError):  # noqa: N818 (the planner API's name)
    """A mission the battery cannot carry; refused before the robot moves. `check` holds
    the figures."""

    def __init__(self, check: BatteryCheck) -> None:
        self.check = check
        super().__init__(check.message)


class StartPlacementError(RoadmapError):
    """The start pose cannot join the roadmap: the robot stands where the planner would not
    put it (in collision, unstable), or no edge leaves it within the curvature limit."""


# --- results ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class BatteryCheck:
    """A plan's estimated energy against the battery (`assess_battery`)."""

    ok: bool
    needed_j: float
    """The plan's estimated energy (J)."""
    available_j: float
    """capacity × (state of charge − reserve) (J); ≤ 0 when the reserve is not there."""
    capacity_wh: float
    state_of_charge_ratio: float
    reserve_ratio: float
    time_s: float
    """The plan's estimated time (s)."""
    length_m: float

    @property
    def margin_j(self) -> float:
        """Available minus needed (J); negative when the mission does not fit."""
        return self.available_j - self.needed_j

    @property
    def message(self) -> str:
        """One line with the numbers."""
        needed = (
            f"an estimated {self.needed_j / J_PER_KWH:.3f} kWh ({self.needed_j / 1e3:.1f} kJ) "
            f"over {self.length_m:.0f} m in {format_duration(self.time_s)}"
        )
        available = (
            f"{self.available_j / J_PER_KWH:.3f} kWh available ({self.capacity_wh / 1e3:.3f} "
            f"kWh × {self.state_of_charge_ratio:.0%} state of charge − "
            f"{self.reserve_ratio:.0%} reserve)"
        )
        if self.ok:
            return f"mission fits the battery: needs {needed}; {available}"
        return f"mission refused: it needs {needed}, but there is {available}"


def assess_battery(
    energy_j: float,
    time_s: float,
    length_m: float,
    capacity_wh: float,
    state_of_charge_ratio: float = 1.0,
    reserve_ratio: float = 0.2,
) -> BatteryCheck:
    """Whether `energy_j` fits in capacity × (state of charge − reserve).

    Raises:
        ValueError: a state of charge outside [0, 1], a reserve outside [0, 1), a capacity
            ≤ 0 or a negative or NaN energy.
    """
    if not 0.0 <= state_of_charge_ratio <= 1.0:
        raise ValueError(f"state_of_charge_ratio must be in [0, 1], not {state_of_charge_ratio}")
    if not 0.0 <= reserve_ratio < 1.0:
        raise ValueError(f"reserve_ratio must be in [0, 1), not {reserve_ratio}")
    if not capacity_wh > 0.0:
        raise ValueError(f"capacity_wh must be > 0, not {capacity_wh}")
    if not energy_j >= 0.0:
        raise ValueError(f"energy_j must be ≥ 0, not {energy_j}")
    available = capacity_wh * 3600.0 * (state_of_charge_ratio - reserve_ratio)
    return BatteryCheck(
        ok=energy_j <= available,
        needed_j=float(energy_j),
        available_j=float(available),
        capacity_wh=float(capacity_wh),
        state_of_charge_ratio=float(state_of_charge_ratio),
        reserve_ratio=float(reserve_ratio),
        time_s=float(time_s),
        length_m=float(length_m),
    )


def format_duration(seconds: float) -> str:
    """`1 h 02 min`, `12 min 05 s` or `42 s`."""
    total = round(seconds)
    hours, rest = divmod(total, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours} h {minutes:02d} min"
    if minutes:
        return f"{minutes} min {secs:02d} s"
    return f"{secs} s"


@dataclass(frozen=True)
class PlanLeg:
    """One leg of a tour: from a goal (−1: the start) to the next (−1: back to the start).

    Its samples are `Plan.path_xy_yaw[first_sample : last_sample + 1]`; consecutive legs
    share their junction sample (the robot stops there, and may turn on the spot)."""

    from_goal: int
    to_goal: int
    first_sample: int
    last_sample: int
    edges: int
    """Roadmap edges driven (0 for two waypoints at one place)."""
    length_m: float
    """Distance along the surface (m)."""
    energy_j: float
    time_s: float

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned tour and its reference path.

    Goal indices refer to the `goals_xy_m` the plan was made for (the mission's order).
    """

    order: tuple[int, ...]
    """Goals in visit order (the start is not listed; see `returns_to_start`)."""
    returns_to_start: bool
    start_xy_yaw: tuple[float, float, float | None]
    """The start pose (m, m, rad); yaw None when the robot turns on the spot first."""
    goals_xy_m: FloatArray
    """(G, 2) the goals as given."""
    path_xy_yaw: FloatArray
    """(N, 3) x (m), y (m), heading (rad) every ≤ `edge_step_m` along the path."""
    curvature_1pm: FloatArray
    """(N,) signed curvature of the clothoids at the samples (1/m, left positive)."""
    s_m: FloatArray
    """(N,) distance in plan from the first sample (m)."""
    legs: tuple[PlanLeg, ...]
    length_m: float
    """Distance along the surface (m)."""
    energy_j: float
    """Estimated energy of the drive (J); turns on the spot and weeding not included."""
    time_s: float
    """Estimated time of the drive at `planning_speed_mps` (s)."""
    weight: str
    """The edge weight the tour was optimised for (`energy_j` or `length_m`)."""
    tour_cost: float
    """The tour's cost in that weight's unit (J or m)."""
    cost_matrix: FloatArray
    """Least cost between places in the weight's unit, (G + 1, G + 1), or (G + 2, G + 2)
    for a tour back to the start: index 0 is the start, g + 1 goal g, G + 1 the start as
    the place the tour returns to (any heading); inf where unreachable."""
    solver: str
    optimal: bool
    curvature_limit_1pm: float
    timings_s: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def energy_wh(self) -> float:
        """Estimated energy (Wh)."""
        return self.energy_j / 3600.0

    @property
    def goal_samples(self) -> tuple[int, ...]:
        """Sample index at which each goal of `order` is reached."""
        return tuple(leg.last_sample for leg in self.legs if leg.to_goal >= 0)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (the path rounded to 0.1 mm and 0.1 mrad)."""
        x, y, yaw = self.start_xy_yaw
        return {
            "weight": self.weight,
            "start": {"x_m": x, "y_m": y, "yaw_rad": yaw},
            "goals_xy_m": np.round(self.goals_xy_m, 4).tolist(),
            "order": list(self.order),
            "returns_to_start": self.returns_to_start,
            "length_m": round(self.length_m, 3),
            "energy_j": round(self.energy_j, 1),
            "energy_wh": round(self.energy_wh, 3),
            "time_s": round(self.time_s, 2),
            "tour_cost": self.tour_cost,
            "solver": self.solver,
            "optimal": self.optimal,
            "curvature_limit_1pm": self.curvature_limit_1pm,
            "legs": [leg.to_json() for leg in self.legs],
            "path": {
                "x_m": np.round(self.path_xy_yaw[:, 0], 4).tolist(),
                "y_m": np.round(self.path_xy_yaw[:, 1], 4).tolist(),
                "yaw_rad": np.round(self.path_xy_yaw[:, 2], 4).tolist(),
                "s_m": np.round(self.s_m, 4).tolist(),
                "curvature_1pm": np.round(self.curvature_1pm, 5).tolist(),
            },
            "timings_s": {name: round(value, 4) for name, value in self.timings_s.items()},
            "notes": list(self.notes),
        }


@dataclass(frozen=True)
class GoalAddition:
    """What `LongTermPlanner.add_goals` did."""

    goal_indices: tuple[int, ...]
    """The roadmap goal index of each goal given."""
    goals_added: int
    nodes_added: int
    edges_added: int
    time_s: float


@dataclass(frozen=True)
class Replan:
    """What `LongTermPlanner.replan` did: the new plan and what the new obstacles pruned."""

    plan: Plan
    nodes_removed: int
    edges_removed: int
    goals_lost: tuple[int, ...]
    """Roadmap goals none of whose nodes is left (their waypoints, if still wanted, are
    placed again, which fails with `GoalPlacementError` when the obstacle covers them)."""
    prune_time_s: float


# --- local goal --------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalGoal:
    """The point the local planner or tracker steers to (§4.3)."""

    x_m: float
    y_m: float
    heading_rad: float
    s_m: float
    """Its distance along the path (m, in plan)."""
    progress_s_m: float
    """The robot's projection onto the path (m along it), never behind the previous one."""
    cross_track_m: float
    """Distance from the robot to that projection (m)."""
    at_end: bool
    """The goal is clamped at the path's end."""


def local_goal(
    plan: Plan,
    robot_xy_m: ArrayLike,
    ahead_m: float,
    *,
    progress_s_m: float = 0.0,
    window_m: float | None = None,
) -> LocalGoal:
    """The point `ahead_m` along the path beyond the robot's projection onto it.

    The projection is searched on the path between `progress_s_m` (the previous projection)
    and `window_m` beyond it (default 2 × `ahead_m`), so progress never goes back and a path
    that crosses itself does not jump to its later pass. The goal is clamped at the end.

    Raises:
        ValueError: `ahead_m` ≤ 0 or `window_m` ≤ 0.
    """
    if not ahead_m > 0.0:
        raise ValueError(f"ahead_m must be > 0, not {ahead_m}")
    window = 2.0 * ahead_m if window_m is None else window_m
    if not window > 0.0:
        raise ValueError(f"window_m must be > 0, not {window_m}")
    robot = np.asarray(robot_xy_m, np.float64).reshape(2)
    xy = plan.path_xy_yaw[:, :2]
    s = plan.s_m
    end_s = float(s[-1])
    progress = min(max(float(progress_s_m), 0.0), end_s)
    if xy.shape[0] == 1:
        projection_s, projection_xy = 0.0, xy[0]
    else:
        # Segments [k, k + 1] that overlap [progress, progress + window].
        first = max(int(np.searchsorted(s, progress, side="right")) - 1, 0)
        last = min(int(np.searchsorted(s, progress + window, side="right")), xy.shape[0] - 1)
        first = min(first, last - 1)
        a, b = xy[first:last], xy[first + 1 : last + 1]
        ab = b - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(length2 > 0, np.einsum("ij,ij->i", robot - a, ab) / length2, 0.0)
        t = np.clip(t, 0.0, 1.0)
        foot = a + t[:, None] * ab
        seg_s = s[first:last] + t * (s[first + 1 : last + 1] - s[first:last])
        distance = np.hypot(*(foot - robot).T)
        # Never behind the previous projection.
        distance = np.where(seg_s >= progress - 1e-9, distance, np.inf)
        if np.isfinite(distance).any():
            best = int(np.argmin(distance))
            projection_s, projection_xy = float(seg_s[best]), foot[best]
        else:
            projection_s = progress
            projection_xy = _point_at(plan, progress)[:2]
    projection_s = max(projection_s, progress)
    goal_s = min(projection_s + ahead_m, end_s)
    x, y, heading = _point_at(plan, goal_s)
    return LocalGoal(
        x_m=x,
        y_m=y,
        heading_rad=heading,
        s_m=goal_s,
        progress_s_m=projection_s,
        cross_track_m=float(np.hypot(*(np.asarray(projection_xy) - robot))),
        at_end=goal_s >= end_s,
    )


def _point_at(plan: Plan, s_m: float) -> tuple[float, float, float]:
    """x, y, heading on the path at distance `s_m` (linear between samples)."""
    s = plan.s_m
    path = plan.path_xy_yaw
    k = int(np.clip(np.searchsorted(s, s_m, side="right") - 1, 0, max(s.shape[0] - 2, 0)))
    if s.shape[0] == 1 or s[k + 1] <= s[k]:
        return float(path[k, 0]), float(path[k, 1]), float(path[k, 2])
    t = (s_m - s[k]) / (s[k + 1] - s[k])
    x = path[k, 0] + t * (path[k + 1, 0] - path[k, 0])
    y = path[k, 1] + t * (path[k + 1, 1] - path[k, 1])
    turn = math.remainder(float(path[k + 1, 2] - path[k, 2]), 2.0 * math.pi)
    heading = math.remainder(float(path[k, 2]) + t * turn, 2.0 * math.pi)
    return float(x), float(y), heading


class LocalGoalTracker:
    """`local_goal` with the robot's progress kept between calls (one per plan)."""

    def __init__(self, plan: Plan, ahead_m: float, window_m: float | None = None) -> None:
        self.plan = plan
        self.ahead_m = float(ahead_m)
        self.window_m = window_m
        self.progress_s_m = 0.0

    def update(self, robot_xy_m: ArrayLike) -> LocalGoal:
        """The local goal for the robot's position now (m)."""
        goal = local_goal(
            self.plan,
            robot_xy_m,
            self.ahead_m,
            progress_s_m=self.progress_s_m,
            window_m=self.window_m,
        )
        self.progress_s_m = goal.progress_s_m
        return goal


# --- the planner -------------------------------------------------------------------------------


class LongTermPlanner:
    """Roadmap, tour, path, battery check, local goal and replanning for one terrain.

    Args:
        terrain_map: the static world (heightmap, obstacles, no-go areas).
        config: the controller's config (`planning.roadmap`, `planning.long_term`,
            `planning.energy`, `robot`, `can.modules`).
        roadmap: a roadmap built for this terrain and config (`Roadmap.load`); None: `build`
            one, or let `plan` build one for its goals.

    Raises:
        RoadmapError: `roadmap` was built on another terrain (or robot, or stability
            limits) or with another energy model.
    """

    def __init__(
        self, terrain_map: TerrainMap, config: SwagbotConfig, roadmap: Roadmap | None = None
    ) -> None:
        self.config = config
        self.settings = config.planning.long_term
        self._terrain_map = terrain_map
        self._terrain = PlanningTerrain.from_config(terrain_map, config)
        self._power_model = power_model_from_settings(
            config.planning.energy,
            config.robot.mass_kg,
            clamp_motion_at_zero=not self.settings.recover_descent_energy,
        )
        self._roadmap: Roadmap | None = None
        self._tree: cKDTree | None = None
        if roadmap is not None:
            self._check_roadmap(roadmap)
            self._set_roadmap(roadmap)

    @classmethod
    def load(
        cls, terrain_map: TerrainMap, config: SwagbotConfig, path: str | os.PathLike[str]
    ) -> LongTermPlanner:
        """A planner with the roadmap saved at `path`.

        Raises:
            RoadmapFileError: not a roadmap file (see `Roadmap.load`).
            RoadmapError: a roadmap of another terrain or energy model.
            OSError: the file cannot be read.
        """
        return cls(terrain_map, config, Roadmap.load(path))

    # --- the roadmap ---------------------------------------------------------------------------

    @property
    def roadmap(self) -> Roadmap:
        """The current roadmap (after any goals added and pruning).

        Raises:
            RoadmapError: none built or loaded yet.
        """
        if self._roadmap is None:
            raise RoadmapError("no roadmap yet: build() one or load a saved one")
        return self._roadmap

    @property
    def has_roadmap(self) -> bool:
        """Whether a roadmap is built or loaded."""
        return self._roadmap is not None

    @property
    def terrain(self) -> PlanningTerrain:
        """The planning terrain (with any obstacles `replan` added)."""
        return self._terrain

    @property
    def terrain_map(self) -> TerrainMap:
        """The world the planner plans on (with any obstacles `replan` added)."""
        return self._terrain_map

    @property
    def power_model(self) -> PowerModel:
        """The energy model of the edge costs."""
        return self._power_model

    def build(self, goals_xy_m: ArrayLike, rng: np.random.Generator | None = None) -> BuildReport:
        """Build the roadmap for these goals (Alg. 1), replacing any other.

        Raises:
            GoalPlacementError: a goal the robot cannot stand on (all such goals named).
            RoadmapError: the heightmap is too small for the robot.
        """
        roadmap = build_roadmap(
            self._terrain,
            self.config.planning.roadmap,
            goals_xy_m,
            rng,
            power_model=self._power_model,
        )
        self._set_roadmap(roadmap)
        assert roadmap.report is not None
        log.info(
            "long-term: roadmap of %d nodes, %d edges built in %.2f s",
            roadmap.n_nodes,
            roadmap.n_edges,
            roadmap.report.timings_s.get("total_s", math.nan),
        )
        return roadmap.report

    def save_roadmap(self, path: str | os.PathLike[str]) -> None:
        """Write the current roadmap (`Roadmap.save`).

        Raises:
            RoadmapError: no roadmap yet.
            OSError: the file cannot be written.
        """
        self.roadmap.save(path)

    def add_goals(self, goals_xy_m: ArrayLike) -> GoalAddition:
        """Make every goal a roadmap goal: a goal within `SAME_PLACE_M` of one already there
        is that goal; the others are appended (K headings each) and joined to the nodes
        within r_conn (Alg. 1's `GenEdges`, `CollisionCheck`, `CalcEnergyCost` for the new
        nodes only).

        Raises:
            RoadmapError: no roadmap yet.
            GoalPlacementError: a new goal the robot cannot stand on, named by its index in
                `goals_xy_m`.
        """
        started = time.perf_counter()
        roadmap = self.roadmap
        goals = _goals_array(goals_xy_m)
        indices = np.full(goals.shape[0], -1, np.intp)
        positions = _goal_positions(roadmap)
        for g in range(goals.shape[0]):
            if positions.shape[0]:
                distance = np.hypot(*(positions - goals[g]).T)
                best = int(np.nanargmin(distance)) if np.isfinite(distance).any() else -1
                if best >= 0 and distance[best] <= SAME_PLACE_M:
                    indices[g] = best
        # New places, each once (two waypoints at one place share a goal).
        missing = np.flatnonzero(indices < 0)
        unique: list[int] = []
        for g in missing.tolist():
            twin = next((u for u in unique if math.dist(goals[u], goals[g]) <= SAME_PLACE_M), None)
            if twin is None:
                unique.append(int(g))
        if not unique:
            return GoalAddition(tuple(int(i) for i in indices), 0, 0, 0, 0.0)
        try:
            new_nodes, _ = goal_nodes(self._terrain, roadmap.settings, goals[unique])
        except GoalPlacementError as error:
            raise GoalPlacementError(
                {unique[k]: why for k, why in error.problems.items()}
            ) from error
        first_index = roadmap.goal_count
        new_index = first_index + new_nodes.goal_index
        new_nodes = dataclasses.replace(new_nodes, goal_index=new_index)
        extended, edges_added = self._connect(roadmap, new_nodes)
        for k, g in enumerate(unique):
            indices[g] = first_index + k
        for g in missing.tolist():
            if indices[g] < 0:
                twin = next(u for u in unique if math.dist(goals[u], goals[g]) <= SAME_PLACE_M)
                indices[g] = indices[twin]
        self._set_roadmap(extended)
        elapsed = time.perf_counter() - started
        log.info(
            "long-term: %d goal(s) added to the roadmap (%d nodes, %d edges) in %.3f s",
            len(unique),
            len(new_nodes),
            edges_added,
            elapsed,
        )
        return GoalAddition(
            tuple(int(i) for i in indices), len(unique), len(new_nodes), edges_added, elapsed
        )

    # --- planning ------------------------------------------------------------------------------

    def plan(
        self,
        start_xy_yaw: Sequence[float | None],
        goals_xy_m: ArrayLike,
        *,
        end: End = None,
        keep_order: bool | None = None,
        weight: Weight = "energy_j",
    ) -> Plan:
        """Plan a tour from the robot's pose through every goal.

        Args:
            start_xy_yaw: (x, y) or (x, y, yaw) of the robot (m, m, rad); without a yaw (or
                yaw None) the robot may leave at any goal heading (turning on the spot).
            goals_xy_m: (G, 2) the mission's waypoints, in the mission's order.
            end: "start" returns to the start; "last" ends at the last waypoint; None ends
                wherever is cheapest.
            keep_order: visit the waypoints in the given order; None: not
                `planning.long_term.reorder_goals`.
            weight: "energy_j" (the energy-optimal tour) or "length_m" (the shortest one);
                the plan's energy, length and time are those of the edges either way.

        Raises:
            ValueError: a malformed start, goals or end, or an unknown weight.
            GoalPlacementError: a waypoint the robot cannot stand on.
            StartPlacementError: the start cannot join the roadmap.
            TourInfeasible: a waypoint the roadmap cannot reach or leave.
            RoadmapError: no roadmap could be built, or an edge weight ≤ 0.
        """
        started = time.perf_counter()
        timings: dict[str, float] = {}
        notes: list[str] = []
        goals = _goals_array(goals_xy_m)
        if goals.shape[0] == 0:
            raise ValueError("a plan needs at least one goal")
        if end not in ENDS:
            raise ValueError(f"end must be 'start', 'last' or None, not {end!r}")
        if weight not in WEIGHTS:
            raise ValueError(f"weight must be one of {WEIGHTS}, not {weight!r}")
        start = _start_pose(start_xy_yaw)
        keep = (not self.settings.reorder_goals) if keep_order is None else bool(keep_order)

        if self._roadmap is None:
            report = self.build(goals)
            timings["build_s"] = report.timings_s.get("total_s", math.nan)
            notes.append(f"roadmap built for these goals ({self.roadmap.n_nodes} nodes)")
        mark = time.perf_counter()
        addition = self.add_goals(goals)
        timings["add_goals_s"] = time.perf_counter() - mark
        if addition.goals_added:
            notes.append(f"{addition.goals_added} goal(s) added to the roadmap")
        roadmap = self.roadmap

        mark = time.perf_counter()
        query, start_nodes, home_nodes, start_note = self._with_start(
            roadmap, start, goals, addition, returning=end == "start"
        )
        if start_note:
            notes.append(start_note)
        timings["start_s"] = time.perf_counter() - mark

        mark = time.perf_counter()
        graph = query.csr(weight)
        timings["graph_s"] = time.perf_counter() - mark
        mark = time.perf_counter()
        # Places: 0 the start, g + 1 goal g, and G + 1 the start again when returning (all
        # its headings: the robot may arrive at any).
        places = [start_nodes] + [
            tuple(int(n) for n in query.goal_nodes(g)) for g in addition.goal_indices
        ]
        if home_nodes:
            places.append(home_nodes)
        goal_graph = goal_connectivity(graph, places)
        timings["dijkstra_s"] = time.perf_counter() - mark

        count = goals.shape[0]
        end_place = {None: None, "start": count + 1, "last": count}[end]
        try:
            tour = solve_tour(
                goal_graph.cost,
                0,
                end_place,
                keep_order=keep,
                time_limit_s=self.settings.tour_time_limit_s,
                # The start (and a return to it) are places too: 12 waypoints make 13 or 14,
                # still milliseconds for Held-Karp, where OR-Tools would search for its limit.
                method="exact" if len(places) <= EXACT_LIMIT_GOALS else "ortools",
            )
        except TourInfeasible as error:
            why = _unreachable(goal_graph.cost, count, end_place, kept_order=keep)
            raise TourInfeasible(why) from error
        timings["tour_s"] = tour.solve_time_s

        mark = time.perf_counter()
        goal_of_place = [-1, *range(count), -1]
        node_paths, turns = _continuous_legs(graph, goal_graph, tour.legs, places)
        if turns:
            notes.append(
                f"{turns} waypoint(s) where no path leaves at the heading the robot arrives "
                "with: it turns on the spot there"
            )
        path, curvature, legs = _extract_path(
            query, node_paths, tour.legs, goal_of_place, places[0][0]
        )
        timings["path_s"] = time.perf_counter() - mark
        timings["total_s"] = time.perf_counter() - started
        steps = np.hypot(*np.diff(path[:, :2], axis=0).T) if path.shape[0] > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(steps)])
        return Plan(
            order=tuple(place - 1 for place in tour.order if 1 <= place <= count),
            returns_to_start=end == "start",
            start_xy_yaw=start,
            goals_xy_m=goals,
            path_xy_yaw=path,
            curvature_1pm=curvature,
            s_m=s,
            legs=legs,
            length_m=float(sum(leg.length_m for leg in legs)),
            energy_j=float(sum(leg.energy_j for leg in legs)),
            time_s=float(sum(leg.time_s for leg in legs)),
            weight=weight,
            tour_cost=tour.cost,
            cost_matrix=goal_graph.cost,
            solver=tour.solver,
            optimal=tour.optimal,
            curvature_limit_1pm=roadmap.curvature_limit_1pm,
            timings_s=timings,
            notes=tuple(notes),
        )

    def check_battery(
        self, plan: Plan, state_of_charge_ratio: float = 1.0, reserve_ratio: float | None = None
    ) -> BatteryCheck:
        """The plan's energy against `robot.battery_capacity_wh`.

        Args:
            plan: the plan.
            state_of_charge_ratio: the battery's charge now, 0…1.
            reserve_ratio: share of the capacity to keep; None:
                `planning.long_term.battery_reserve_ratio`.

        Raises:
            MissionInfeasible: the estimated energy exceeds capacity × (state of charge −
                reserve); its message gives the energy (kWh), the time and what is available.
            ValueError: a state of charge or reserve out of range.
        """
        reserve = self.settings.battery_reserve_ratio if reserve_ratio is None else reserve_ratio
        check = assess_battery(
            plan.energy_j,
            plan.time_s,
            plan.length_m,
            self.config.robot.battery_capacity_wh,
            state_of_charge_ratio,
            reserve,
        )
        if not check.ok:
            raise MissionInfeasible(check)
        return check

    def local_goal_tracker(self, plan: Plan) -> LocalGoalTracker:
        """A tracker of the local goal `planning.long_term.local_goal_ahead_m` ahead."""
        return LocalGoalTracker(plan, self.settings.local_goal_ahead_m)

    def replan(
        self,
        new_obstacles: Iterable[Obstacle],
        robot_pose: Sequence[float | None],
        remaining_goals_xy_m: ArrayLike,
        *,
        end: End = None,
        keep_order: bool | None = None,
        weight: Weight = "energy_j",
    ) -> Replan:
        """Add obstacles to the world, prune the nodes and edges they block (§3.2.2) and plan
        again from the robot's pose through the goals still to visit.

        The pruned roadmap replaces the planner's (and carries the new terrain's digest, so a
        saved copy loads with the world that has the obstacles).

        Raises:
            TypeError: an obstacle of another type.
            the errors of `plan`.
        """
        roadmap = self.roadmap
        started = time.perf_counter()
        new_map = with_obstacles(self._terrain_map, new_obstacles)
        new_terrain = PlanningTerrain.from_config(new_map, self.config)
        # The build checked samples with the footprint grown by this margin; pruning with the
        # same one leaves the edges the old obstacles allowed alone.
        radius = new_terrain.robot_radius_m + sample_margin_m(
            new_terrain.robot_radius_m, roadmap.settings.edge_step_m, roadmap.curvature_limit_1pm
        )

        def blocked(x_m: FloatArray, y_m: FloatArray) -> npt.NDArray[np.bool_]:
            return new_terrain.collides(x_m, y_m, radius)

        pruned = roadmap.prune(blocked)
        self._terrain_map, self._terrain = new_map, new_terrain
        self._set_roadmap(dataclasses.replace(pruned.roadmap, terrain_digest=new_terrain.digest()))
        prune_time = time.perf_counter() - started
        log.info(
            "long-term: replanning: %d nodes and %d edges pruned in %.2f s",
            pruned.nodes_removed,
            pruned.edges_removed,
            prune_time,
        )
        plan = self.plan(
            robot_pose, remaining_goals_xy_m, end=end, keep_order=keep_order, weight=weight
        )
        return Replan(
            plan, pruned.nodes_removed, pruned.edges_removed, pruned.goals_lost, prune_time
        )

    # --- internals -----------------------------------------------------------------------------

    def _check_roadmap(self, roadmap: Roadmap) -> None:
        digest = self._terrain.digest()
        if roadmap.terrain_digest != digest:
            raise RoadmapError(
                "the roadmap was built on another terrain (heightmap, obstacles, robot "
                "geometry or the clearance, tilt and contact limits differ); rebuild it"
            )
        if roadmap.power_model != self._power_model:
            raise RoadmapError(
                f"the roadmap's edge energies come from another energy model "
                f"({roadmap.power_model}) than the config's ({self._power_model}: "
                "planning.energy, robot.mass_kg, planning.long_term.recover_descent_energy); "
                "rebuild it"
            )
        if roadmap.settings != self.config.planning.roadmap:
            log.warning(
                "long-term: the roadmap was built with other planning.roadmap settings than "
                "the config's; its own are used for goals added to it"
            )

    def _set_roadmap(self, roadmap: Roadmap) -> None:
        self._roadmap = roadmap
        self._tree = None

    def _neighbour_tree(self) -> tuple[cKDTree, int]:
        """A k-d tree of the planner's roadmap's nodes (x, y, z), kept until it changes, and
        how many nodes it holds."""
        roadmap = self.roadmap
        if self._tree is None:
            nodes = roadmap.nodes
            self._tree = cKDTree(np.column_stack([nodes.x_m, nodes.y_m, nodes.z_m]))
        return self._tree, roadmap.n_nodes

    def _connect(self, roadmap: Roadmap, new: Nodes) -> tuple[Roadmap, int]:
        """`roadmap` (the planner's, or one that appends nodes to it) with `new` nodes
        appended and joined, in both directions, to every node within r_conn (3D, as the
        build), and how many edges that added."""
        settings = roadmap.settings
        n_old = roadmap.n_nodes
        nodes = Nodes.concatenate([roadmap.nodes, new])
        new_index = np.arange(n_old, n_old + len(new))
        points = np.column_stack([new.x_m, new.y_m, new.z_m])
        radius = settings.connection_radius_m
        tree, in_tree = self._neighbour_tree()
        found = tree.query_ball_point(points, radius) if in_tree else [[] for _ in new_index]
        counts = np.array([len(rows) for rows in found], np.intp)
        near = (
            np.concatenate([np.asarray(rows, np.intp) for rows in found])
            if counts.sum()
            else np.empty(0, np.intp)
        )
        ours = np.repeat(new_index, counts)
        # Nodes appended after the tree was made (a start node), then the new ones: few.
        later = np.arange(in_tree, n_old + len(new))
        later_points = np.column_stack([nodes.x_m[later], nodes.y_m[later], nodes.z_m[later]])
        among = np.linalg.norm(points[:, None, :] - later_points[None, :, :], axis=2)
        pair_new, pair_later = np.nonzero(among <= radius)
        a, b = new_index[pair_new], later[pair_later]
        # A pair of two new nodes is found from both sides: keep it once.
        once = (b < n_old) | (a < b)
        a, b = a[once], b[once]
        src = np.concatenate([ours, near, a, b])
        dst = np.concatenate([near, ours, b, a])
        src, dst = _prefilter(nodes, src, dst, roadmap.curvature_limit_1pm, settings)
        if src.size == 0:
            return dataclasses.replace(roadmap, nodes=nodes), 0
        evaluation = evaluate_edges(self._terrain, settings, roadmap.power_model, nodes, src, dst)
        ok = evaluation.ok
        clothoids = evaluation.clothoids
        added = Edges(
            src[ok],
            dst[ok],
            evaluation.length_m[ok],
            evaluation.time_s[ok],
            evaluation.energy_j[ok],
            clothoids.max_curvature_1pm[ok],
            clothoids.kappa0_1pm[ok],
            clothoids.dkappa_1pm2[ok],
            clothoids.length_m[ok],
        )
        edges = _merge_edges(roadmap.edges, added, len(nodes))
        extended = dataclasses.replace(roadmap, nodes=nodes, edges=edges)
        return extended, len(added)

    def _with_start(
        self,
        roadmap: Roadmap,
        start: tuple[float, float, float | None],
        goals: FloatArray,
        addition: GoalAddition,
        *,
        returning: bool,
    ) -> tuple[Roadmap, tuple[int, ...], tuple[int, ...], str]:
        """The query roadmap (the roadmap plus the start's nodes and edges), the start's
        nodes, the nodes that arrive back at the start (`returning`; else ()) and a note on
        how the start was placed."""
        x, y, yaw = start
        for g in range(goals.shape[0]):
            if math.dist((x, y), goals[g]) <= SAME_PLACE_M:
                nodes = tuple(int(n) for n in roadmap.goal_nodes(addition.goal_indices[g]))
                return roadmap, nodes, nodes if returning else (), f"the robot starts at goal {g}"
        index = roadmap.goal_count
        count = roadmap.settings.goal_headings_count
        headings = np.arange(count, dtype=np.float64) * (2.0 * math.pi / count)
        note = ""
        query, nodes = roadmap, ()
        if yaw is not None:
            query, nodes = self._place_nodes(
                roadmap, x, y, np.array([yaw], np.float64), index, "leave"
            )
            if not nodes:
                note = (
                    f"no edge leaves the start at yaw {math.degrees(yaw):.1f}°: the robot turns "
                    "on the spot first"
                )
        if not nodes:
            query, nodes = self._place_nodes(roadmap, x, y, headings, index, "leave")
            if not nodes:
                raise StartPlacementError(
                    f"the start ({x:.2f}, {y:.2f}) m cannot join the roadmap: "
                    + self._why_not_placed(x, y, headings, "leaves")
                )
            if yaw is None:
                note = "no start yaw: the robot may turn on the spot first"
        home: tuple[int, ...] = ()
        if returning:
            query, home = self._place_nodes(query, x, y, headings, index + 1, "arrive")
            if not home:
                raise StartPlacementError(
                    f"the robot cannot return to the start ({x:.2f}, {y:.2f}) m: "
                    + self._why_not_placed(x, y, headings, "arrives")
                )
        return query, nodes, home, note

    def _place_nodes(
        self,
        roadmap: Roadmap,
        x: float,
        y: float,
        headings: FloatArray,
        index: int,
        need: Literal["leave", "arrive"],
    ) -> tuple[Roadmap, tuple[int, ...]]:
        """The roadmap with nodes of goal index `index` at (x, y) and those `headings` at
        which the robot can stand, joined like a goal's, and the indices of those from which
        an edge leaves (or at which one arrives); the roadmap itself and () when none."""
        check = self._terrain.check(
            np.full(headings.shape, x), np.full(headings.shape, y), headings
        )
        keep = headings[check.ok]
        if keep.size == 0:
            return roadmap, ()
        new = relaxed_nodes(
            self._terrain, np.full(keep.shape, x), np.full(keep.shape, y), keep, index
        )
        query, added = self._connect(roadmap, new)
        if added == 0:
            return roadmap, ()
        new_index = np.arange(roadmap.n_nodes, query.n_nodes)
        ends = query.edges.src if need == "leave" else query.edges.dst
        joined = np.isin(new_index, ends)
        if not joined.any():
            return roadmap, ()
        return query, tuple(int(n) for n in new_index[joined])

    def _why_not_placed(self, x: float, y: float, headings: FloatArray, verb: str) -> str:
        check = self._terrain.check(
            np.full(headings.shape, x), np.full(headings.shape, y), headings
        )
        if check.outside.any():
            return "the footprint leaves the heightmap"
        if check.no_go.any():
            return "the footprint reaches into a no-go area"
        if check.obstacle.any():
            return "the footprint touches an obstacle"
        if not check.stable.any():
            return "the robot is unstable there at every heading"
        return (
            f"no edge {verb} there within the curvature limit (a sparse roadmap there: "
            "raise planning.roadmap.samples_per_100_m2)"
        )


# --- helpers -------------------------------------------------------------------------------------


def with_obstacles(terrain_map: TerrainMap, obstacles: Iterable[Obstacle]) -> TerrainMap:
    """The map with the obstacles added (cylinders, boxes, fences, no-go areas).

    Raises:
        TypeError: an object that is none of those.
    """
    cylinders = list(terrain_map.cylinders)
    boxes = list(terrain_map.boxes)
    fences = list(terrain_map.fences)
    no_go = list(terrain_map.no_go)
    for obstacle in obstacles:
        if isinstance(obstacle, CylinderObstacle):
            cylinders.append(obstacle)
        elif isinstance(obstacle, BoxObstacle):
            boxes.append(obstacle)
        elif isinstance(obstacle, Fence):
            fences.append(obstacle)
        elif isinstance(obstacle, NoGoArea):
            no_go.append(obstacle)
        else:
            raise TypeError(f"not an obstacle or no-go area: {obstacle!r}")
    return dataclasses.replace(
        terrain_map,
        cylinders=tuple(cylinders),
        boxes=tuple(boxes),
        fences=tuple(fences),
        no_go=tuple(no_go),
    )


def _goals_array(goals_xy_m: ArrayLike) -> FloatArray:
    goals = np.asarray(goals_xy_m, np.float64)
    if goals.size == 0:
        return np.empty((0, 2))
    if goals.ndim != 2 or goals.shape[1] != 2 or not np.isfinite(goals).all():
        raise ValueError(f"goals must be finite (G, 2) x, y in m, not shape {goals.shape}")
    return goals


def _start_pose(start_xy_yaw: Sequence[float | None]) -> tuple[float, float, float | None]:
    values = list(start_xy_yaw)
    if len(values) not in (2, 3) or values[0] is None or values[1] is None:
        raise ValueError(f"the start must be (x, y) or (x, y, yaw), not {start_xy_yaw!r}")
    x, y = float(values[0]), float(values[1])
    yaw = None if len(values) == 2 or values[2] is None else float(values[2])
    if not all(math.isfinite(v) for v in (x, y, 0.0 if yaw is None else yaw)):
        raise ValueError(f"the start must be finite, not {start_xy_yaw!r}")
    return x, y, yaw


def _unreachable(cost: FloatArray, count: int, end_place: int | None, *, kept_order: bool) -> str:
    """Why no tour exists, in the mission's terms (places: 0 the start, g + 1 waypoint g,
    count + 1 the start again); `kept_order`: the tour was in the mission's order."""

    def name(place: int) -> str:
        return "the start" if place in (0, count + 1) else f"waypoint {place - 1}"

    finite = np.isfinite(cost)
    np.fill_diagonal(finite, False)
    goals = range(1, count + 1)
    problems = []
    unreached = [name(p) for p in goals if not finite[0, p]]
    if unreached:
        problems.append(f"no roadmap path from the start to {', '.join(unreached)}")
    others = [p for p in range(cost.shape[0]) if p != 0]
    stuck = [name(p) for p in goals if p != end_place and not finite[p, others].any()]
    if stuck:
        problems.append(f"no roadmap path leaves {', '.join(stuck)}")
    if end_place is not None:
        cut = [name(p) for p in goals if p != end_place and not finite[p, end_place]]
        if cut:
            problems.append(f"no roadmap path from {', '.join(cut)} to {name(end_place)}")
    if not problems and kept_order:
        order = [0, *(p for p in range(1, count + 1) if p != end_place)]
        order += [] if end_place is None else [end_place]
        blocked = [(a, b) for a, b in itertools.pairwise(order) if not finite[a, b]]
        legs = ", ".join(f"{name(a)} to {name(b)}" for a, b in blocked)
        problems.append(f"in the mission's order, no roadmap path from {legs}")
    if not problems:
        problems.append("no order of the waypoints has roadmap paths between all of them")
    return (
        "; ".join(problems)
        + " (the roadmap is too sparse there: raise planning.roadmap.samples_per_100_m2; or "
        "the place is walled in by obstacles or slopes)"
    )


def _goal_positions(roadmap: Roadmap) -> FloatArray:
    """(goal_count, 2) x, y of each roadmap goal; NaN for a goal whose nodes were pruned."""
    positions = np.full((roadmap.goal_count, 2), np.nan)
    nodes = roadmap.nodes
    rows = np.flatnonzero(nodes.is_goal)
    positions[nodes.goal_index[rows], 0] = nodes.x_m[rows]
    positions[nodes.goal_index[rows], 1] = nodes.y_m[rows]
    return positions


def _prefilter(
    nodes: Nodes, src: IntArray, dst: IntArray, limit_1pm: float, settings: Any
) -> tuple[IntArray, IntArray]:
    """Directed candidates that may be edges: not coincident, turning by at most
    `max_edge_turn_deg`, and within the small-angle curvature bound of the build's
    pre-filter (`prefilter_bound_1pm`, which never refuses a feasible edge)."""
    chord, _, phi0, phi1 = chord_angles(
        nodes.x_m[src],
        nodes.y_m[src],
        nodes.yaw_rad[src],
        nodes.x_m[dst],
        nodes.y_m[dst],
        nodes.yaw_rad[dst],
    )
    turn_ok = np.abs(phi1 - phi0) <= math.radians(settings.max_edge_turn_deg)
    with np.errstate(invalid="ignore"):
        curvature_ok = linearised_max_curvature_1pm(chord, phi0, phi1) <= prefilter_bound_1pm(
            chord, limit_1pm
        )
    keep = (chord > 1e-6) & turn_ok & curvature_ok
    return src[keep].astype(np.intp), dst[keep].astype(np.intp)


def _merge_edges(old: Edges, added: Edges, n_nodes: int) -> Edges:
    """`old` (sorted by (src, dst)) with `added` inserted in order."""
    if len(added) == 0:
        return old
    order = np.lexsort((added.dst, added.src))
    added = added.take(order)
    old_keys = old.src.astype(np.int64) * n_nodes + old.dst
    new_keys = added.src.astype(np.int64) * n_nodes + added.dst
    at = np.searchsorted(old_keys, new_keys)
    arrays = [np.insert(getattr(old, name), at, getattr(added, name)) for name in Edges.names()]
    arrays[0] = arrays[0].astype(np.intp)
    arrays[1] = arrays[1].astype(np.intp)
    return Edges(*arrays)


#: A leg that must leave at the arrival heading may cost this much more than the best leg
#: from any heading, plus `_CONTINUITY_EXTRA_EDGES` median edges (a loop to turn around).
_CONTINUITY_COST_RATIO = 2.0
_CONTINUITY_EXTRA_EDGES = 40.0


def _continuous_legs(
    graph: Any,
    goal_graph: GoalGraph,
    legs: Sequence[tuple[int, int]],
    places: Sequence[Sequence[int]],
) -> tuple[list[list[int]], int]:
    """Roadmap nodes of each leg, every leg after the first leaving from the node (the
    heading) the previous one arrived at, so the path has no corner at a waypoint; where no
    such leg exists within a bounded extra cost, the leg from the best heading (the robot
    turns on the spot) is kept and counted. The tour was chosen on the heading-free costs;
    the plan's figures are those of the legs returned."""
    from scipy.sparse.csgraph import dijkstra

    weights = np.asarray(graph.data)
    extra = _CONTINUITY_EXTRA_EDGES * float(np.median(weights)) if weights.size else 0.0
    paths: list[list[int]] = []
    turns = 0
    arrival: int | None = None
    for i, j in legs:
        nodes = goal_graph.path(i, j)
        if nodes is None:
            raise TourInfeasible(f"no roadmap path from place {i} to place {j}")
        if arrival is not None and nodes[0] != arrival and len(nodes) > 1:
            limit = _CONTINUITY_COST_RATIO * float(goal_graph.cost[i, j]) + extra
            distance, predecessors = dijkstra(
                graph, directed=True, indices=arrival, return_predecessors=True, limit=limit
            )
            targets = np.asarray(places[j], np.intp)
            best = int(targets[np.argmin(distance[targets])])
            if np.isfinite(distance[best]):
                chain = [best]
                while chain[-1] != arrival:
                    chain.append(int(predecessors[chain[-1]]))
                nodes = chain[::-1]
            else:
                turns += 1
        paths.append(nodes)
        arrival = nodes[-1]
    return paths, turns


def _extract_path(
    query: Roadmap,
    node_paths: Sequence[list[int]],
    legs: Sequence[tuple[int, int]],
    goal_of_place: Sequence[int],
    start_node: int,
) -> tuple[FloatArray, FloatArray, tuple[PlanLeg, ...]]:
    """The path samples, their curvature and the legs of a tour over places (the goal of
    each place in `goal_of_place`, −1 for the start), along each leg's roadmap nodes;
    `start_node` is the path when there are no legs."""
    leg_rows: list[list[int]] = []
    first_node = -1
    for nodes in node_paths:
        if first_node < 0:
            first_node = nodes[0]
        leg_rows.append([query.edge_index(a, b) for a, b in itertools.pairwise(nodes)])
    if first_node < 0:  # no legs: one goal where the robot stands
        first_node = start_node
    rows = np.array([row for leg in leg_rows for row in leg], np.intp)
    step = query.settings.edge_step_m
    node = query.nodes
    start_sample = np.array(
        [[node.x_m[first_node], node.y_m[first_node], node.yaw_rad[first_node]]]
    )
    if rows.size:
        samples = sample_clothoids(query.edge_clothoids(rows), step)
        owner = samples.owner
        edges = query.edges
        kappa = edges.kappa0_1pm[rows][owner] + edges.dkappa_1pm2[rows][owner] * samples.s_m
        # Each edge's first sample is the previous edge's last (or the start): drop it.
        keep = np.ones(samples.x_m.shape[0], np.bool_)
        keep[samples.offsets[:-1]] = False
        path = np.concatenate(
            [
                start_sample,
                np.column_stack([samples.x_m, samples.y_m, samples.heading_rad])[keep],
            ]
        )
        first_kappa = edges.kappa0_1pm[rows[0]]
        curvature = np.concatenate([[first_kappa], kappa[keep]])
        per_edge = np.diff(samples.offsets) - 1
    else:
        path = start_sample
        curvature = np.zeros(1)
        per_edge = np.zeros(0, np.intp)
    result: list[PlanLeg] = []
    sample = 0
    edge = 0
    for (i, j), leg in zip(legs, leg_rows, strict=True):
        count = len(leg)
        span = int(per_edge[edge : edge + count].sum())
        chosen = np.asarray(leg, np.intp)
        result.append(
            PlanLeg(
                from_goal=goal_of_place[i],
                to_goal=goal_of_place[j],
                first_sample=sample,
                last_sample=sample + span,
                edges=count,
                length_m=float(query.edges.length_m[chosen].sum()),
                energy_j=float(query.edges.energy_j[chosen].sum()),
                time_s=float(query.edges.time_s[chosen].sum()),
            )
        )
        sample += span
        edge += count
    return path, curvature, tuple(result)
