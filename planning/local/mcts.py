"""MCTS with single-step simulation over a batched response model (§3.3, Alg. 3).

`MctsPlanner` grows a tree of robot motions from the robot's state. Every iteration it
selects the K best frontier nodes, expands each with every valid action, simulates the
agents' response to all the new nodes in ONE batched `ResponseModel.step` call (single-step
simulation: every simulation is one step long, so they batch; no call when no agent is
simulated or every action was invalid before simulation), scores the new nodes and
backs the counts up the tree; at the budget it returns the best path. The response model
decides what the agents do: `ConstantVelocityModel` gives MCTS-CV, a GRNN gives MCTS-GRNN,
with no change here.

Design (where the paper is silent; `docs/planners.md` should carry it):

- Robot: a unicycle in the heading of travel. The base is a swerve drive, but the trackers
  turn the body to face the direction of travel (§4.3) and the sensors look forward, so a
  moving robot turns by at most `max_heading_change_deg` per step. At rest the base may set
  off in any direction: a standing node's heading changes span ±`max_standing_turn_deg`
  (90°: never backwards) and its step runs along the new heading. The root's heading is
  the direction of travel when moving (≥ 5 cm/s), else the yaw; a robot moving backwards
  without `allow_reversing` is planned from rest at its yaw.
- Actions: {brake, hold, accelerate} × `heading_changes_count` evenly spaced heading
  changes (15 by default). Brake and accelerate change the speed by
  `max_deceleration_mps2` / `max_acceleration_mps2` × step_s, clipped to [0 (or
  −`max_reverse_speed_mps` with `allow_reversing`), `max_speed_mps`]; a clipped action that
  equals hold is not created. A step runs at the mean of its two speeds along the mean of
  its two headings.
- Validity: a new node is dropped when
  - its step passes through a dilated cell of the occupancy grid, sampled every half cell
    (the end included); a step that starts in a dilated cell (map noise, a new obstacle)
    may cross dilated cells when it enters no occupied cell and ends farther from the
    nearest one, so the way out is never blocked. Outside the grid is free, as
    `OccupancyGrid.is_occupied` says (the map holds obstacles seen; the horizon, 4 m at
    1 m/s, stays inside the 30 m grid);
  - or it collides with an agent: the gap between the body circle (`robot_radius_m`) and
    the agent's circle falls to `collision_margin_m` + `collision_std_ratio` × σ or below
    at any time of the step (robot and predicted mean moving linearly over it; σ the
    predicted position's major-axis deviation, so far-ahead steps keep clear of where the
    agent may be). A step that starts in collision may go on when it ends farther away;
  - or it reaches the state of a node already in the tree at the same depth (the same
    `merge_distance_m` cell, heading and speed bin): without this, turning on the spot
    alone grows 5^d nodes holding 2d + 1 states.
  A node with no valid action is a dead end, and so is a node whose children all are.
  BLOCKED: the root has no valid action, or no node of the tree moves the robot (walled
  in, only standing still is valid); the path is then the robot's position.
- Cost of a node: the paper's (Eq. costfn) |R − G|² + w·Σ_i U_i·α_i, U_i = √det(cov_i),
  α_i = 1/max(gap_i, `min_clearance_m`) when gap_i ≤ d (`influence_distance_m`), else 0.
  The gap is measured between the body and agent circles (edge to edge): with a 1.5 m
  body, |X − R| ≤ 2 m between centres would only count agents already in collision. w is
  `agent_cost_weight_coeff` (the paper: 1). Added to it, a braking rollout: from the node
  the robot brakes to a stop along its heading while each agent keeps its last predicted
  step; a collision at rollout step j of L (`rollout_steps`) adds P·(L − j + 1)/L
  (`rollout_collision_cost_m2`). It is geometry only, no model call, and it is what keeps
  the robot from driving up to a crowd and stopping in its way: with the paper's cost
  alone (P = 0), 14 of the 20 circle-crossing runs of `tests/planning/local/test_mcts.py`
  (agents that do not react) end in a collision, with it none.
- Path value J(n): the mean node cost over the horizon, the node's own cost standing for
  the steps below it: (Σ_path c + (H − depth)·c(n)) / H. A child is better than its parent
  exactly when its cost is lower, and paths of different depths compare.
- Selection: best-first over the frontier (unexpanded nodes above the horizon) with a
  UCB1 bonus: priority = J(n) − c·σ_J·√(ln N(root) / N(parent(n))), N the backed-up
  subtree sizes, σ_J the spread of the frontier's J, c `exploration_ratio`; the K lowest
  are expanded. Backup adds the new nodes to the subtree sizes of all their ancestors in
  one vectorised update (each node keeps its row of ancestors).
- Plan: an expanded node's estimate is superseded by its children's, so plans end at
  leaves; of the leaves, the deepest (checked over the longest horizon, and long enough
  for a tracker), and of those the lowest J. Only when every branch is a dead end does
  the plan end at one, saying so.
- Anytime: at least one iteration; then the loop stops when another iteration as long as
  the last, and picking the plan (its time per node learnt from the earlier plans), would
  pass `budget_s` on the given clock, at `max_iterations_count`, at `max_nodes_count` or
  when the frontier is empty. The tree's arrays are kept between plans, so growing and
  freeing them stays out of the budget after the first plans. No randomness: the same
  inputs and clock readings give the same plan.
- The interface carries no robot history, which a GRNN encoder reads: the robot's past
  positions are extrapolated backwards from its state at constant velocity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from planning.local.base import (
    AgentObservation,
    Clock,
    LocalPlan,
    LocalPlanStatus,
    RobotState,
)
from planning.local.response import ResponseModel, StateArray, uncertainty_m2
from swagbot_hw.config.mcts import MctsSettings
from swagbot_hw.config.planning import LocalPlannerSettings
from swagbot_hw.errors import ConfigError

if TYPE_CHECKING:
    from perception.static_map import OccupancyGrid

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

#: Below this speed the robot has no direction of travel: the root heading is its yaw.
_MOVING_SPEED_MPS = 0.05
#: A tree whose nodes all lie within this of the robot holds no way to go: BLOCKED.
_MOVED_M = 1e-3
#: Nodes allocated at first (the arrays double when full, up to `max_nodes_count`).
_INITIAL_CAPACITY = 4096


def wrap_angle_rad(angle_rad: npt.ArrayLike) -> FloatArray:
    """Angles wrapped to [−π, π), element-wise."""
    return np.asarray((np.asarray(angle_rad, np.float64) + math.pi) % (2 * math.pi) - math.pi)


def segment_min_distance_m(start_m: FloatArray, end_m: FloatArray) -> FloatArray:
    """Smallest |p(t)| (m) over t ∈ [0, 1] of p(t) = start + t·(end − start), for (..., 2)
    relative positions, element-wise over the leading axes."""
    delta = end_m - start_m
    length2 = np.einsum("...k,...k->...", delta, delta)
    along = -np.einsum("...k,...k->...", start_m, delta)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(length2 > 0.0, np.clip(along / length2, 0.0, 1.0), 0.0)
    closest = start_m + t[..., None] * delta
    return np.asarray(np.hypot(closest[..., 0], closest[..., 1]), np.float64)


def major_std_m(covariance_m2: FloatArray) -> FloatArray:
    """Standard deviation (m) along the major axis of (..., 2, 2) covariances: the square
    root of the larger eigenvalue, element-wise."""
    a = covariance_m2[..., 0, 0]
    d = covariance_m2[..., 1, 1]
    b = 0.5 * (covariance_m2[..., 0, 1] + covariance_m2[..., 1, 0])
    largest = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b**2)
    return np.asarray(np.sqrt(np.maximum(largest, 0.0)), np.float64)


class _StaticCheck:
    """The occupancy grid's test of robot steps (module docstring), prepared once per plan.

    A step is sampled every half cell (its end included, its start not); it is blocked when a
    sample lies in a dilated cell, unless it starts in a dilated cell, crosses no occupied
    one and ends farther from the nearest occupied cell than it started.
    """

    def __init__(self, grid: OccupancyGrid) -> None:
        self.grid = grid
        self.width = grid.dilated.shape
        self.active = bool(grid.dilated.any())
        self.nearest_xy_m: FloatArray | None = None
        if self.active and grid.occupied.any():
            # For every cell, the centre of the occupied cell nearest to it.
            _, (near_i, near_j) = ndimage.distance_transform_edt(
                ~grid.occupied, return_indices=True
            )
            near_x, near_y = grid.cell_centre_m(near_i, near_j)
            self.nearest_xy_m = np.stack([near_x, near_y], axis=-1)

    def _cells(self, xy_m: FloatArray) -> tuple[IndexArray, IndexArray, BoolArray]:
        i, j = self.grid.cell_of(xy_m[..., 0], xy_m[..., 1])
        inside = (i >= 0) & (i < self.width[0]) & (j >= 0) & (j < self.width[1])
        return np.where(inside, i, 0), np.where(inside, j, 0), inside

    def _clearance_m(self, xy_m: FloatArray) -> FloatArray:
        """Distance (m) from each (M, 2) point to the nearest of the occupied cell centres
        nearest to its cell and to the 8 cells round it (inf outside the grid or with
        nothing occupied): close to the distance to the nearest occupied centre, and
        continuous inside a cell."""
        if self.nearest_xy_m is None:
            return np.full(xy_m.shape[0], np.inf)
        i, j, inside = self._cells(xy_m)
        around = np.arange(-1, 2)
        ni = np.clip(i[:, None, None] + around[None, :, None], 0, self.width[0] - 1)
        nj = np.clip(j[:, None, None] + around[None, None, :], 0, self.width[1] - 1)
        offset = xy_m[:, None, None, :] - self.nearest_xy_m[ni, nj]
        nearest = np.hypot(offset[..., 0], offset[..., 1]).min(axis=(1, 2))
        return np.where(inside, nearest, np.inf)

    def blocks(self, start_xy_m: FloatArray, end_xy_m: FloatArray) -> BoolArray:
        """Whether each step start → end (M, 2) is blocked."""
        if not self.active or start_xy_m.shape[0] == 0:
            return np.zeros(start_xy_m.shape[0], np.bool_)
        delta = end_xy_m - start_xy_m
        longest = float(np.hypot(delta[:, 0], delta[:, 1]).max())
        samples = max(1, math.ceil(longest / (0.5 * self.grid.resolution_m)))
        fractions = np.arange(1, samples + 1) / samples
        points = start_xy_m[:, None, :] + fractions[None, :, None] * delta[:, None, :]
        i, j, inside = self._cells(points)
        blocked = (inside & self.grid.dilated[i, j]).any(axis=1)
        si, sj, start_inside = self._cells(start_xy_m)
        starts_dilated = start_inside & self.grid.dilated[si, sj]
        if not starts_dilated.any():
            return np.asarray(blocked, np.bool_)
        hits_obstacle = (inside & self.grid.occupied[i, j]).any(axis=1)
        farther = self._clearance_m(end_xy_m) > self._clearance_m(start_xy_m)
        escaping = starts_dilated & farther & ~hits_obstacle
        return np.asarray(blocked & ~escaping, np.bool_)


class _Tree:
    """The search tree as growable parallel arrays; node 0 is the root.

    The planner keeps one and `reset`s it for every plan: the arrays stay allocated between
    plans (the largest tree so far), so that neither growing them nor freeing them lands in
    a plan's budget. Every field of a node is written when the node is added.
    """

    def __init__(self, horizon_steps: int) -> None:
        self.horizon_steps = horizon_steps
        self.count = 0
        self.capacity = 0
        #: Merge keys of the states held, sorted (`MctsPlanner._unseen`).
        self.seen = np.empty(0, np.int64)
        self.parent = np.empty(0, np.intp)
        self.depth = np.empty(0, np.intp)
        self.xy_m = np.empty((0, 2))
        self.heading_rad = np.empty(0)
        self.speed_mps = np.empty(0)
        self.cost = np.empty(0)
        self.cost_sum = np.empty(0)
        self.visits = np.empty(0)
        self.expanded = np.empty(0, np.bool_)
        self.dead = np.empty(0, np.bool_)
        self.first_child = np.empty(0, np.intp)
        self.child_count = np.empty(0, np.intp)
        self.ancestors = np.empty((0, horizon_steps + 1), np.intp)
        self.agent_xy_m = np.empty((0, 0, 2))
        #: The model's states in the model's own precision (a GRNN's float32 stays so).
        self.states: StateArray = np.empty((0, 0, 0))

    def reset(self, agents: int, state_size: int, state_dtype: np.dtype[Any]) -> None:
        """Empty the tree for a plan with `agents` agents and model states of `state_size`
        numbers of `state_dtype`."""
        self.count = 0
        self.seen = np.empty(0, np.int64)
        if self.agent_xy_m.shape[1] != agents:
            self.agent_xy_m = np.empty((self.capacity, agents, 2))
        if self.states.shape[1:] != (agents, state_size) or self.states.dtype != state_dtype:
            self.states = np.empty((self.capacity, agents, state_size), state_dtype)

    def reserve(self, capacity: int) -> None:
        """Make room for `capacity` nodes (keeps the existing ones)."""
        if capacity <= self.capacity:
            return
        extra = capacity - self.capacity

        def grown(array: npt.NDArray[Any]) -> npt.NDArray[Any]:
            return np.concatenate([array, np.empty((extra, *array.shape[1:]), array.dtype)])

        for name in (
            "parent", "depth", "xy_m", "heading_rad", "speed_mps", "cost", "cost_sum",
            "visits", "expanded", "dead", "first_child", "child_count", "ancestors",
            "agent_xy_m", "states",
        ):  # fmt: skip
            setattr(self, name, grown(getattr(self, name)))
        self.capacity = capacity

    def add_root(
        self,
        xy_m: FloatArray,
        heading_rad: float,
        speed_mps: float,
        agent_xy_m: FloatArray,
        states: StateArray,
        cost: float,
    ) -> None:
        """Node 0 (after `reset` and `reserve`)."""
        self.parent[0] = -1
        self.depth[0] = 0
        self.xy_m[0] = xy_m
        self.heading_rad[0] = heading_rad
        self.speed_mps[0] = speed_mps
        self.cost[0] = cost
        self.cost_sum[0] = 0.0
        self.visits[0] = 1.0
        self.expanded[0] = False
        self.dead[0] = False
        self.first_child[0] = 0
        self.child_count[0] = 0
        self.ancestors[0] = -1
        self.ancestors[0, 0] = 0
        self.agent_xy_m[0] = agent_xy_m
        self.states[0] = states
        self.count = 1

    def add_children(
        self,
        parents: IndexArray,
        xy_m: FloatArray,
        heading_rad: FloatArray,
        speed_mps: FloatArray,
        agent_xy_m: FloatArray,
        states: StateArray,
        cost: FloatArray,
    ) -> IndexArray:
        """Append nodes (grouped by parent, in the parents' order); returns their indices."""
        start = self.count
        stop = start + parents.shape[0]
        new = np.arange(start, stop)
        depth = self.depth[parents] + 1
        self.parent[start:stop] = parents
        self.depth[start:stop] = depth
        self.xy_m[start:stop] = xy_m
        self.heading_rad[start:stop] = heading_rad
        self.speed_mps[start:stop] = speed_mps
        self.cost[start:stop] = cost
        self.cost_sum[start:stop] = self.cost_sum[parents] + cost
        self.visits[start:stop] = 1.0
        self.expanded[start:stop] = False
        self.dead[start:stop] = False
        self.first_child[start:stop] = 0
        self.child_count[start:stop] = 0
        # A parent's row ends in −1 past its own depth, so the copies do too.
        self.ancestors[start:stop] = self.ancestors[parents]
        self.ancestors[new, depth] = new
        self.agent_xy_m[start:stop] = agent_xy_m
        self.states[start:stop] = states
        self.count = stop
        return new

    def path_value(self, nodes: IndexArray) -> FloatArray:
        """J: the mean cost over the horizon of each node's path, the node's own cost
        standing for the steps below it (the root: its own cost)."""
        horizon = self.horizon_steps
        remaining = horizon - self.depth[nodes]
        return np.asarray(
            (self.cost_sum[nodes] + remaining * self.cost[nodes]) / horizon,
            np.float64,
        )

    def mark_dead(self, node: int) -> None:
        """`node` is a dead end; so is every ancestor all of whose children are."""
        while node >= 0 and not self.dead[node]:
            self.dead[node] = True
            node = int(self.parent[node])
            if node < 0:
                return
            first = int(self.first_child[node])
            if not self.dead[first : first + int(self.child_count[node])].all():
                return

    def back_up(self, parents: IndexArray, added: IndexArray) -> None:
        """Add `added` new nodes to the subtree sizes of each parent and its ancestors."""
        rows = self.ancestors[parents]
        mask = rows >= 0
        np.add.at(self.visits, rows[mask], np.broadcast_to(added[:, None], rows.shape)[mask])


class _Outcome:
    """What one search ends with: the path, status and counters, copied out of the tree
    (which the next plan reuses)."""

    def __init__(
        self,
        path_xy_m: FloatArray,
        status: LocalPlanStatus,
        note: str,
        tree: _Tree | None = None,
        iterations: int = 0,
        model_calls: int = 0,
        depth: int = 0,
    ) -> None:
        self.path_xy_m = np.array(path_xy_m, np.float64)
        self.status = status
        self.note = note
        self.iterations = iterations
        self.model_calls = model_calls
        self.depth = depth
        self.nodes = tree.count if tree is not None else 0
        self.max_depth = int(tree.depth[: tree.count].max()) if tree is not None else 0
        self.agents = int(tree.agent_xy_m.shape[1]) if tree is not None else 0

    @classmethod
    def failed(
        cls,
        robot_xy_m: FloatArray,
        reason: str,
        tree: _Tree | None = None,
        iterations: int = 0,
        model_calls: int = 0,
    ) -> _Outcome:
        """FAILED: the robot's position as the path where it is finite, else none."""
        path = robot_xy_m[None, :] if np.all(np.isfinite(robot_xy_m)) else np.zeros((0, 2))
        return cls(path, LocalPlanStatus.FAILED, reason, tree, iterations, model_calls)


class MctsPlanner:
    """MCTS with single-step simulation (see the module docstring).

    Args:
        settings: the search's settings (`MctsSettings`).
        model: the agents' response model; its `step_s` must be the planning step.
        clock: monotonic seconds; the only time the planner reads (a fake one in tests).
        local: `planning.local`: step, observed steps, influence distance, reversing.

    Not thread-safe: one planner per planning thread (it reuses its tree's storage).

    Raises:
        ConfigError: settings that fail their cross-check.
        ValueError: a model stepping another step than `local.step_s`.
    """

    def __init__(
        self,
        settings: MctsSettings,
        model: ResponseModel,
        clock: Clock,
        local: LocalPlannerSettings | None = None,
    ) -> None:
        problems = settings.cross_check("planning.local.mcts")
        if problems:
            raise ConfigError(problems)
        self.settings = settings
        self.local = local if local is not None else LocalPlannerSettings()
        if not math.isclose(model.step_s, self.local.step_s, rel_tol=1e-9):
            raise ValueError(
                f"model {model.name!r} steps {model.step_s} s, the planner {self.local.step_s} s"
            )
        self.model = model
        self.name = f"mcts_{model.name}"
        self._clock = clock
        step_s = self.local.step_s
        speed_changes = np.array(
            [-settings.max_deceleration_mps2 * step_s, 0.0, settings.max_acceleration_mps2 * step_s]
        )
        max_turn_rad = math.radians(settings.max_heading_change_deg)
        turns = np.linspace(-max_turn_rad, max_turn_rad, settings.heading_changes_count)
        standing_turn_rad = math.radians(settings.max_standing_turn_deg)
        standing_turns = np.linspace(
            -standing_turn_rad, standing_turn_rad, settings.heading_changes_count
        )
        #: Action table, (A,) each: speed change (m/s) and heading change (rad) per step,
        #: from a moving node and from a standing one.
        self.speed_change_mps = np.repeat(speed_changes, turns.size)
        self.heading_change_rad = np.tile(turns, speed_changes.size)
        self.standing_heading_change_rad = np.tile(standing_turns, speed_changes.size)
        self._min_speed_mps = -settings.max_reverse_speed_mps if self.local.allow_reversing else 0.0
        self._tables: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._tree = _Tree(settings.horizon_steps)
        #: Clock time per tree node that picking the plan took, a running mean over the
        #: plans so far: with the tree's storage, the only state kept between plans, and it
        #: sets when the search stops, never what it finds.
        self._finish_s_per_node = 0.0
        self._search_end_s = math.nan
        self._rollout_steps = np.arange(1, settings.rollout_steps + 1, dtype=np.float64)
        self._rollout_s = step_s * self._rollout_steps
        # State bins for merging: half a heading step, half the smaller speed step.
        heading_step_rad = 2.0 * max_turn_rad / max(settings.heading_changes_count - 1, 1)
        self._heading_bin_rad = max(0.5 * heading_step_rad, math.radians(0.5))
        self._speed_bin_mps = (
            0.5 * step_s * min(settings.max_acceleration_mps2, settings.max_deceleration_mps2)
        )

    def _action_tables(self, parents: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Speed changes and heading changes (moving, standing) for `parents` nodes' actions
        in a row, cached by count."""
        tables = self._tables.get(parents)
        if tables is None:
            tables = (
                np.tile(self.speed_change_mps, parents),
                np.tile(self.heading_change_rad, parents),
                np.tile(self.standing_heading_change_rad, parents),
            )
            self._tables[parents] = tables
        return tables

    @property
    def actions_count(self) -> int:
        """Actions per node (A)."""
        return int(self.speed_change_mps.size)

    # --- the planning step -----------------------------------------------------------------------

    def plan(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        occupancy: OccupancyGrid | None,
        local_goal_xy_m: tuple[float, float],
        budget_s: float,
    ) -> LocalPlan:
        """One planning step (see `LocalPlanner.plan`); never raises for bad inputs or a
        failing model: a FAILED plan says what went wrong."""
        start_s = self._clock()
        robot_xy = np.array([robot.x_m, robot.y_m], np.float64)
        goal_xy = np.asarray(local_goal_xy_m, np.float64).reshape(-1)
        values = [robot.x_m, robot.y_m, robot.yaw_rad, robot.vx_mps, robot.vy_mps]
        if not (
            np.all(np.isfinite(values)) and goal_xy.shape == (2,) and np.all(np.isfinite(goal_xy))
        ):
            outcome = _Outcome.failed(robot_xy, "robot state or goal not finite")
        elif not math.isfinite(budget_s):
            outcome = _Outcome.failed(robot_xy, f"budget {budget_s} s not finite")
        else:
            self._search_end_s = math.nan
            outcome = self._search(robot, robot_xy, agents, occupancy, goal_xy, budget_s, start_s)
        end_s = self._clock()
        if outcome.nodes and math.isfinite(self._search_end_s):
            # Learn how long picking the plan takes per node.
            per_node_s = max(end_s - self._search_end_s, 0.0) / outcome.nodes
            self._finish_s_per_node = 0.5 * (self._finish_s_per_node + per_node_s)
        stats: dict[str, Any] = {
            "iterations": outcome.iterations,
            "nodes": outcome.nodes,
            "model_calls": outcome.model_calls,
            "elapsed_s": end_s - start_s,
            "depth": outcome.depth,
            "max_depth": outcome.max_depth,
            "agents": outcome.agents,
        }
        return LocalPlan(outcome.path_xy_m, outcome.status, self.local.step_s, stats, outcome.note)

    def _search(
        self,
        robot: RobotState,
        robot_xy: FloatArray,
        agents: Sequence[AgentObservation],
        occupancy: OccupancyGrid | None,
        goal_xy: FloatArray,
        budget_s: float,
        start_s: float,
    ) -> _Outcome:
        """Build the tree within the budget and pick the plan (module docstring)."""
        chosen = self._nearest_agents(robot_xy, agents)
        agent_xy = np.array([a.position_m for a in chosen], np.float64).reshape(-1, 2)
        radii = np.array([a.radius_m for a in chosen], np.float64)
        heading, speed = self._root_motion(robot)
        try:
            root_states = np.asarray(self.model.encode(chosen, self._robot_history(robot, chosen)))
        except Exception as error:  # a model fault must not take the planning thread down
            return _Outcome.failed(robot_xy, f"model encode failed: {error!r}")
        if root_states.ndim != 2 or root_states.shape[0] != len(chosen):
            return _Outcome.failed(robot_xy, f"encode gave shape {root_states.shape}")
        if not np.issubdtype(root_states.dtype, np.floating):
            return _Outcome.failed(robot_xy, f"encode gave {root_states.dtype} states")
        if not np.all(np.isfinite(root_states)):
            return _Outcome.failed(robot_xy, "encode gave non-finite states")

        settings = self.settings
        actions = self.actions_count
        tree = self._tree
        tree.reset(len(chosen), root_states.shape[1], root_states.dtype)
        tree.reserve(min(_INITIAL_CAPACITY, settings.max_nodes_count))
        root_cost = float(np.sum((robot_xy - goal_xy) ** 2))
        tree.add_root(robot_xy, heading, speed, agent_xy, root_states, root_cost)
        static = _StaticCheck(occupancy) if occupancy is not None else None

        iterations = 0
        model_calls = 0
        now_s = start_s
        while True:
            iteration_start_s = now_s
            room = (settings.max_nodes_count - tree.count) // actions
            frontier = np.flatnonzero(
                ~tree.expanded[: tree.count] & (tree.depth[: tree.count] < settings.horizon_steps)
            )
            if room < 1 or frontier.size == 0:
                break
            selected = self._select(tree, frontier, min(settings.expand_nodes_count, room))
            needed = tree.count + selected.size * actions
            if needed > tree.capacity:
                tree.reserve(min(settings.max_nodes_count, max(2 * tree.capacity, needed)))
            failure = self._expand(tree, selected, radii, goal_xy, static, first=iterations == 0)
            iterations += 1
            if failure is not None:
                model_calls += 1
                if failure:
                    return _Outcome.failed(robot_xy, failure, tree, iterations, model_calls)
            now_s = self._clock()
            if settings.max_iterations_count and iterations >= settings.max_iterations_count:
                break
            # Stop unless another iteration as long as the last, and then picking the plan,
            # still end within the budget.
            last_iteration_s = now_s - iteration_start_s
            finish_s = max(last_iteration_s, self._finish_s_per_node * tree.count)
            if now_s - start_s + last_iteration_s + finish_s > budget_s:
                break
        self._search_end_s = now_s
        return self._best_plan(tree, robot_xy, iterations, model_calls)

    def _best_plan(
        self, tree: _Tree, robot_xy: FloatArray, iterations: int, model_calls: int
    ) -> _Outcome:
        """The plan the tree holds (module docstring), or BLOCKED."""
        nodes = np.arange(1, tree.count)
        blocked = ""
        if nodes.size == 0:
            blocked = "no valid action from the robot's state"
        elif not np.any(np.hypot(*(tree.xy_m[nodes] - robot_xy).T) > _MOVED_M):
            blocked = "no valid action moves the robot within the horizon"
        if blocked:
            return _Outcome(
                robot_xy[None, :], LocalPlanStatus.BLOCKED, blocked, tree, iterations, model_calls
            )
        note = ""
        # An expanded node's own estimate is superseded by its children's: plans end at leaves.
        ends = nodes[~tree.expanded[nodes]]
        if ends.size == 0:
            ends = nodes
            note = "every branch ends in a dead end within the horizon"
        ends = ends[tree.depth[ends] == tree.depth[ends].max()]
        best = int(ends[np.argmin(tree.path_value(ends))])
        depth = int(tree.depth[best])
        path = tree.xy_m[tree.ancestors[best, : depth + 1]]
        return _Outcome(path, LocalPlanStatus.OK, note, tree, iterations, model_calls, depth)

    # --- one iteration -----------------------------------------------------------------------

    def _select(self, tree: _Tree, frontier: IndexArray, count: int) -> IndexArray:
        """The `count` frontier nodes of lowest priority (see the module docstring), in
        index order."""
        if frontier.size <= count:
            return frontier
        value = tree.path_value(frontier)
        if self.settings.exploration_ratio > 0.0:
            parents = np.maximum(tree.parent[frontier], 0)
            bonus = np.sqrt(math.log(tree.visits[0]) / tree.visits[parents])
            value = value - self.settings.exploration_ratio * float(np.std(value)) * bonus
        chosen = np.argpartition(value, count - 1)[:count]
        return np.sort(frontier[chosen])

    def _expand(
        self,
        tree: _Tree,
        parents: IndexArray,
        radii_m: FloatArray,
        goal_xy_m: FloatArray,
        static: _StaticCheck | None,
        *,
        first: bool,
    ) -> str | None:
        """Expand `parents` with every valid action and score the children; returns None
        when no model call was needed, "" after a good one, the reason after a bad one."""
        settings = self.settings
        step_s = self.local.step_s
        actions = self.actions_count
        parent = np.repeat(parents, actions)
        speed_change, moving_turn, standing_turn = self._action_tables(parents.size)
        start_speed = tree.speed_mps[parent]
        # At rest the base may set off in any direction: standing nodes turn wider, and the
        # step runs along the new heading.
        standing = start_speed == 0.0
        heading_change = np.where(standing, standing_turn, moving_turn)
        end_speed = np.clip(start_speed + speed_change, self._min_speed_mps, settings.max_speed_mps)
        keep = (speed_change == 0.0) | (end_speed != start_speed)
        mid_heading = tree.heading_rad[parent] + np.where(standing, 1.0, 0.5) * heading_change
        distance = 0.5 * (start_speed + end_speed) * step_s
        start_xy = tree.xy_m[parent]
        end_xy = np.empty_like(start_xy)
        end_xy[:, 0] = start_xy[:, 0] + distance * np.cos(mid_heading)
        end_xy[:, 1] = start_xy[:, 1] + distance * np.sin(mid_heading)
        if static is not None:
            keep &= ~static.blocks(start_xy, end_xy)
        candidates = np.flatnonzero(keep)
        end_heading = wrap_angle_rad(tree.heading_rad[parent] + heading_change)
        candidates = candidates[
            self._unseen(tree, candidates, end_xy, end_heading, end_speed, parent)
        ]
        parent = parent[candidates]
        start_xy = start_xy[candidates]
        end_xy = end_xy[candidates]
        end_speed = end_speed[candidates]
        end_heading = end_heading[candidates]

        start_agents = tree.agent_xy_m[parent]
        states = tree.states[parent]
        radii_sum = settings.robot_radius_m + radii_m
        model_called = False
        if radii_m.size and candidates.size:
            try:
                result = self.model.step(states, start_agents, end_xy, first)
            except Exception as error:  # a model fault must not take the planning thread down
                return f"model step failed: {error!r}"
            model_called = True
            batch, agents = candidates.size, radii_m.size
            mean = np.asarray(result.mean_xy_m, np.float64)
            covariance = np.asarray(result.covariance_m2, np.float64)
            states = np.asarray(result.states, tree.states.dtype)
            if (
                mean.shape != (batch, agents, 2)
                or covariance.shape != (batch, agents, 2, 2)
                or states.shape != (batch, agents, tree.states.shape[2])
            ):
                return f"model step gave shapes {mean.shape}, {covariance.shape}, {states.shape}"
            if not (
                np.all(np.isfinite(mean))
                and np.all(np.isfinite(covariance))
                and np.all(np.isfinite(states))
            ):
                return "model step gave non-finite output"
            start_rel = start_xy[:, None, :] - start_agents
            end_rel = end_xy[:, None, :] - mean
            # (B, N) the gap at or below which a step collides.
            margin = settings.collision_margin_m + settings.collision_std_ratio * major_std_m(
                covariance
            )
            start_gap = np.hypot(start_rel[..., 0], start_rel[..., 1]) - radii_sum
            end_gap = np.hypot(end_rel[..., 0], end_rel[..., 1]) - radii_sum
            min_gap = segment_min_distance_m(start_rel, end_rel) - radii_sum
            escaping = (start_gap <= margin) & (end_gap > start_gap)
            collides = ((min_gap <= margin) & ~escaping).any(axis=1)
            influence = end_gap <= self.local.influence_distance_m
            alpha = np.where(influence, 1.0 / np.maximum(end_gap, settings.min_clearance_m), 0.0)
            agent_cost = np.sum(uncertainty_m2(covariance) * alpha, axis=1)
            penalty = self._braking_penalty(
                end_xy,
                end_heading,
                end_speed,
                mean,
                mean - start_agents,
                radii_sum + margin,
            )
        else:
            mean = start_agents
            collides = np.zeros(candidates.size, np.bool_)
            agent_cost = np.zeros(candidates.size)
            penalty = np.zeros(candidates.size)
        goal_cost = np.sum((end_xy - goal_xy_m) ** 2, axis=1)
        cost = goal_cost + settings.agent_cost_weight_coeff * agent_cost + penalty

        valid = ~collides
        new_parents = parent[valid]
        first_new = tree.count
        tree.add_children(
            new_parents,
            end_xy[valid],
            end_heading[valid],
            end_speed[valid],
            mean[valid],
            states[valid],
            cost[valid],
        )
        added = np.searchsorted(new_parents, parents, side="right") - np.searchsorted(
            new_parents, parents, side="left"
        )
        offsets = np.concatenate([[0], np.cumsum(added)[:-1]])
        tree.expanded[parents] = True
        tree.first_child[parents] = first_new + offsets
        tree.child_count[parents] = added
        tree.back_up(parents, added.astype(np.float64))
        for node in parents[added == 0]:
            tree.mark_dead(int(node))
        return "" if model_called else None

    def _braking_penalty(
        self,
        xy_m: FloatArray,
        heading_rad: FloatArray,
        speed_mps: FloatArray,
        agent_xy_m: FloatArray,
        agent_step_m: FloatArray,
        clearance_m: FloatArray,
    ) -> FloatArray:
        """(B,) the braking-rollout penalty of new nodes (module docstring): the robot
        brakes at `max_deceleration_mps2` along its heading, each agent keeps its last step
        `agent_step_m` (B, N, 2); a first collision at rollout step j (1 … L) costs
        P·(L − j + 1)/L. `clearance_m` (B, N): centre distance that collides."""
        settings = self.settings
        steps = settings.rollout_steps
        if steps == 0 or settings.rollout_collision_cost_m2 == 0.0:
            return np.zeros(xy_m.shape[0])
        decel = settings.max_deceleration_mps2
        speed = np.abs(speed_mps)[:, None]
        moving_s = np.minimum(self._rollout_s[None, :], speed / decel)
        travel = np.sign(speed_mps)[:, None] * (speed * moving_s - 0.5 * decel * moving_s**2)
        # Robot minus agent at each rollout step, (B, N, L) per axis.
        steps_ahead = self._rollout_steps[None, None, :]
        dx = (xy_m[:, 0, None] + travel * np.cos(heading_rad)[:, None])[:, None, :] - (
            agent_xy_m[..., 0, None] + steps_ahead * agent_step_m[..., 0, None]
        )
        dy = (xy_m[:, 1, None] + travel * np.sin(heading_rad)[:, None])[:, None, :] - (
            agent_xy_m[..., 1, None] + steps_ahead * agent_step_m[..., 1, None]
        )
        reach2: FloatArray = np.asarray(clearance_m**2, np.float64)[:, :, None]
        hit = np.any(dx * dx + dy * dy <= reach2, axis=1)  # (B, L)
        first = np.where(hit.any(axis=1), np.argmax(hit, axis=1), steps)
        return np.asarray(settings.rollout_collision_cost_m2 * (steps - first) / steps, np.float64)

    def _unseen(
        self,
        tree: _Tree,
        candidates: IndexArray,
        xy_m: FloatArray,
        heading_rad: FloatArray,
        speed_mps: FloatArray,
        parent: IndexArray,
    ) -> BoolArray:
        """Which `candidates` reach a state no node of the tree (or earlier candidate) holds
        at the same depth: same `merge_distance_m` cell, heading and speed bin. Without this,
        turning on the spot alone grows 5^d nodes holding 2d + 1 states."""
        merge_m = self.settings.merge_distance_m
        if merge_m <= 0.0 or candidates.size == 0:
            return np.ones(candidates.size, np.bool_)
        relative = (xy_m[candidates] - tree.xy_m[0]) / merge_m
        cell = np.clip(np.floor(relative), -(2**15), 2**15 - 1).astype(np.int64) + 2**15
        turn = (
            np.round(
                wrap_angle_rad(heading_rad[candidates] - tree.heading_rad[0])
                / self._heading_bin_rad
            ).astype(np.int64)
            % 1024
        )
        speed = np.round(speed_mps[candidates] / self._speed_bin_mps).astype(np.int64) + 128
        depth = tree.depth[parent[candidates]] + 1
        keys = (((cell[:, 0] << 16 | cell[:, 1]) << 10 | turn) << 8 | (speed & 255)) << 8 | depth
        unique_keys, first = np.unique(keys, return_index=True)
        seen = tree.seen
        at = np.searchsorted(seen, unique_keys)
        new = seen[np.minimum(at, seen.size - 1)] != unique_keys if seen.size else at == at
        # Sorted keys inserted at their sorted places keep `seen` sorted.
        tree.seen = np.insert(seen, at[new], unique_keys[new])
        fresh = np.zeros(candidates.size, np.bool_)
        fresh[first[new]] = True
        return fresh

    # --- inputs ------------------------------------------------------------------------------

    def _nearest_agents(
        self, robot_xy_m: FloatArray, agents: Sequence[AgentObservation]
    ) -> list[AgentObservation]:
        """The `max_agents_count` agents nearest the robot, in their given order."""
        limit = self.settings.max_agents_count
        if len(agents) <= limit:
            return list(agents)
        xy = np.array([a.position_m for a in agents], np.float64)
        distance = np.hypot(*(xy - robot_xy_m).T)
        nearest = np.sort(np.argsort(distance, kind="stable")[:limit])
        return [agents[int(k)] for k in nearest]

    def _root_motion(self, robot: RobotState) -> tuple[float, float]:
        """Heading of travel (rad) and signed speed (m/s) of the root (module docstring)."""
        speed = robot.speed_mps
        if speed < _MOVING_SPEED_MPS:
            return float(wrap_angle_rad(robot.yaw_rad)), 0.0
        travel = math.atan2(robot.vy_mps, robot.vx_mps)
        if abs(float(wrap_angle_rad(travel - robot.yaw_rad))) <= math.pi / 2:
            return float(wrap_angle_rad(travel)), min(speed, self.settings.max_speed_mps)
        if not self.local.allow_reversing:
            return float(wrap_angle_rad(robot.yaw_rad)), 0.0
        return float(wrap_angle_rad(travel + math.pi)), max(-speed, self._min_speed_mps)

    def _robot_history(self, robot: RobotState, agents: Sequence[AgentObservation]) -> FloatArray:
        """(T, 2) robot positions at the agents' stamps, T the longest history: constant
        velocity backwards from the state (the interface carries no robot history)."""
        steps = max((a.history_xy_m.shape[0] for a in agents), default=1)
        ago_s = self.local.step_s * np.arange(steps - 1, -1, -1, dtype=np.float64)
        velocity = np.array([robot.vx_mps, robot.vy_mps])
        return np.asarray(np.array([robot.x_m, robot.y_m]) - ago_s[:, None] * velocity)
