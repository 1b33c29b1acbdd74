"""MCTS-CV planner: goal seeking, agents, static map, budget, batching, determinism, failure.

Closed-loop checks step a point robot along each plan's first step (exact tracking) and the
agents at constant velocity (they do not react); a collision is a centre distance at or
below the body radius + the agent radius (1.5 + 0.5 m). The planner reads a fake clock that
never advances, with a fixed iteration count, so the results do not depend on the machine's
load.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest
from pydantic import ValidationError

from perception.static_map import OccupancyGrid, dilate
from planning.local.base import AgentObservation, LocalPlan, LocalPlanStatus, RobotState
from planning.local.history import AgentHistoryBuffer
from planning.local.mcts import MctsPlanner, segment_min_distance_m
from planning.local.response import ConstantVelocityModel, ResponseModel, ResponseStep
from swagbot_hw.config.mcts import MctsSettings
from swagbot_hw.config.planning import LocalPlannerSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import Track

STEP_S = 0.2
COLLISION_M = 1.5 + 0.5


def frozen_clock() -> float:
    return 0.0


def planner(iterations: int = 40, **overrides: object) -> MctsPlanner:
    settings = MctsSettings.model_validate({"max_iterations_count": iterations, **overrides})
    return MctsPlanner(
        settings, ConstantVelocityModel.from_settings(settings, STEP_S), frozen_clock
    )


def walking(xy: tuple[float, float], velocity: tuple[float, float], track_id: int = 0):
    """An agent observed for 12 steps at constant velocity, ending at `xy` now."""
    ago = STEP_S * np.arange(11, -1, -1)[:, None]
    return AgentObservation(track_id, np.asarray(xy) - ago * np.asarray(velocity))


def grid_of(cells_xy: Sequence[tuple[float, float]], origin_m=(-10.0, -15.0)) -> OccupancyGrid:
    """A 60 × 60 grid of 0.5 m with the cells holding `cells_xy` occupied, dilated by 1.5 m."""
    occupied = np.zeros((60, 60), np.bool_)
    for x, y in cells_xy:
        occupied[int((x - origin_m[0]) // 0.5), int((y - origin_m[1]) // 0.5)] = True
    return OccupancyGrid(
        0.0,
        origin_m,
        0.5,
        1.5,
        occupied,
        dilate(occupied, 1.5, 0.5),
        np.where(occupied, 0.9, 0.5).astype(np.float32),
        occupied.copy(),
    )


def enters_dilated(grid: OccupancyGrid, path_xy_m: np.ndarray) -> bool:
    """Whether any point of the path's segments, sampled every centimetre, lies in a dilated
    cell (the start excluded)."""
    for start, end in itertools.pairwise(path_xy_m):
        t = np.linspace(0.0, 1.0, max(2, int(np.hypot(*(end - start)) / 0.01) + 2))[1:]
        points = start + t[:, None] * (end - start)
        if grid.is_occupied(points[:, 0], points[:, 1]).any():
            return True
    return False


@dataclass
class Episode:
    reached: bool
    steps: int
    min_distance_m: float
    robot_xy_m: list[np.ndarray] = field(default_factory=list)
    statuses: list[LocalPlanStatus] = field(default_factory=list)


def drive(
    mcts: MctsPlanner,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    agents_xy: Sequence[tuple[float, float]] = (),
    agents_velocity: Sequence[tuple[float, float]] = (),
    grid: OccupancyGrid | None = None,
    max_steps: int = 150,
) -> Episode:
    """The closed loop (module docstring): perception feeds an `AgentHistoryBuffer` every
    step; the robot takes each plan's first step, and its velocity there; it stops where the
    plan is not OK."""
    x, y = start_xy
    yaw = math.atan2(goal_xy[1] - y, goal_xy[0] - x)
    speed = 0.0
    positions = np.array(agents_xy, np.float64).reshape(-1, 2)
    velocities = np.array(agents_velocity, np.float64).reshape(-1, 2)
    histories = AgentHistoryBuffer()
    episode = Episode(False, 0, math.inf, [np.array([x, y])])
    for step in range(max_steps):
        now = step * STEP_S
        histories.update(
            now,
            [
                Track(i, (px, py, 0.0), (0.0, 0.0, 0.0), (0.5, 0.5, 1.7), 1.0)
                for i, (px, py) in enumerate(positions)
            ],
        )
        robot = RobotState(now, x, y, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
        plan = mcts.plan(robot, histories.observations(now, 12, STEP_S), grid, goal_xy, 1.0)
        episode.statuses.append(plan.status)
        path = plan.path_xy_m
        if plan.status is LocalPlanStatus.OK and len(path) > 1:
            # The velocity at the plan's second point, by central difference where the plan
            # goes on (the state a tracker would report there).
            ahead = path[2] - path[0] if len(path) > 2 else 2.0 * (path[1] - path[0])
            speed = float(np.hypot(*ahead)) / (2.0 * STEP_S)
            if speed > 1e-6:
                yaw = math.atan2(ahead[1], ahead[0])
            x, y = float(path[1][0]), float(path[1][1])
        else:
            speed = 0.0
        positions = positions + velocities * STEP_S
        episode.robot_xy_m.append(np.array([x, y]))
        if positions.size:
            distance = np.hypot(positions[:, 0] - x, positions[:, 1] - y).min()
            episode.min_distance_m = min(episode.min_distance_m, float(distance))
        episode.steps = step + 1
        if math.hypot(goal_xy[0] - x, goal_xy[1] - y) < 0.5:
            episode.reached = True
            break
    return episode


# --- goal seeking --------------------------------------------------------------------------------


def test_in_open_space_the_plan_heads_for_the_goal() -> None:
    mcts = planner()
    for goal in ((10.0, 0.0), (4.0, 6.0), (-3.0, 8.0)):
        plan = mcts.plan(RobotState(0.0, 0.0, 0.0, 0.0), [], None, goal, 1.0)
        assert plan.status is LocalPlanStatus.OK
        path = plan.path_xy_m
        np.testing.assert_array_equal(path[0], [0.0, 0.0])
        assert len(path) == 21  # the whole 4 s horizon
        distances = np.hypot(path[:, 0] - goal[0], path[:, 1] - goal[1])
        # From rest at 0.5 m/s² (1 m/s cruise) the robot covers 3 m in 4 s; turning costs some.
        assert distances[-1] < distances[0] - 2.0
        assert np.all(np.diff(distances) <= 1e-9)


def test_the_plan_starts_from_the_robots_motion_and_never_reverses() -> None:
    # Driving along +x at 1 m/s with the goal behind: it cannot stop at once.
    moving = RobotState(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    plan = planner().plan(moving, [], None, (-10.0, 0.0), 1.0)
    first_step = plan.path_xy_m[1] - plan.path_xy_m[0]
    # Braking at 1 m/s²: 0.9 m/s mean speed, turning by at most 7.5° on average.
    assert 0.18 * math.cos(math.radians(7.5)) - 1e-9 <= first_step[0] <= 0.18 + 1e-9
    # At rest facing +x the base may set off sideways, never backwards...
    at_rest = RobotState(0.0, 0.0, 0.0, 0.0)
    first_step = planner().plan(at_rest, [], None, (-10.0, 0.0), 1.0).path_xy_m[1]
    assert first_step[0] >= -1e-9
    # ... unless reversing is allowed.
    local = LocalPlannerSettings(allow_reversing=True)
    settings = MctsSettings(max_iterations_count=40)
    reversing = MctsPlanner(
        settings, ConstantVelocityModel.from_settings(settings, STEP_S), frozen_clock, local
    )
    assert reversing.plan(at_rest, [], None, (-10.0, 0.0), 1.0).path_xy_m[1][0] < 0.0


# --- agents --------------------------------------------------------------------------------------


def test_a_static_agent_on_the_straight_line_is_passed_clear_of_collision() -> None:
    episode = drive(planner(), (0.0, 0.0), (10.0, 0.0), [(5.0, 0.0)], [(0.0, 0.0)])
    assert episode.reached
    assert episode.min_distance_m > COLLISION_M
    # It went round: at some point beside the agent, well off the straight line.
    beside = [xy for xy in episode.robot_xy_m if abs(xy[0] - 5.0) < 0.5]
    assert beside and min(abs(xy[1]) for xy in beside) > COLLISION_M - 0.5


@pytest.mark.parametrize("agent_speed_mps", [0.5, 1.0])
def test_an_agent_crossing_the_path_is_avoided(agent_speed_mps: float) -> None:
    # Timed to meet a robot that drives straight at cruise speed at x = 5 m.
    meet_s = 6.5
    start = (5.0, -agent_speed_mps * meet_s)
    episode = drive(planner(), (0.0, 0.0), (10.0, 0.0), [start], [(0.0, agent_speed_mps)])
    assert episode.reached
    assert episode.min_distance_m > COLLISION_M


def test_an_agent_inside_the_collision_distance_does_not_block_the_way_out() -> None:
    # 1.8 m centre to centre, standing in front: already in collision. Moving away is allowed.
    agent = walking((1.8, 0.0), (0.0, 0.0))
    robot = RobotState(0.0, 0.0, 0.0, 0.0)
    plan = planner(iterations=200).plan(robot, [agent], None, (10.0, 0.0), 1.0)
    assert plan.status is LocalPlanStatus.OK
    distances = np.hypot(plan.path_xy_m[:, 0] - 1.8, plan.path_xy_m[:, 1])
    assert np.all(np.diff(distances) > 0.0)
    assert distances[-1] > COLLISION_M


def test_circle_crossing_with_five_constant_velocity_agents() -> None:
    """Five agents start on a 4 m circle round the middle of the robot's route and walk
    through the middle at 0.5–1 m/s, never reacting; the robot crosses from (−7, 0) to
    (7, 0). At least 19 of 20 seeds reach the goal without a collision."""
    mcts = planner(iterations=20)
    failures = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        angle = rng.uniform(0.0, 2.0 * math.pi, 5)
        speed = rng.uniform(0.5, 1.0, 5)
        on_circle = 4.0 * np.column_stack([np.cos(angle), np.sin(angle)])
        velocity = -on_circle / 4.0 * speed[:, None]
        episode = drive(mcts, (-7.0, 0.0), (7.0, 0.0), on_circle, velocity, max_steps=200)
        if not (episode.reached and episode.min_distance_m > COLLISION_M):
            failures.append((seed, episode.reached, round(episode.min_distance_m, 2)))
    assert len(failures) <= 1, failures


def test_only_the_nearest_agents_are_simulated() -> None:
    agents = [walking((3.0 + k, 4.0), (0.0, 0.0), k) for k in range(30)]
    plan = planner(iterations=5, max_agents_count=7).plan(
        RobotState(0.0, 0.0, 0.0, 0.0), agents, None, (10.0, 0.0), 1.0
    )
    assert plan.stats["agents"] == 7


# --- static map ----------------------------------------------------------------------------------


def test_plans_never_enter_dilated_cells() -> None:
    # Posts beside the straight line, and a wall to the side: every plan, and the whole
    # driven path, stays out of the dilated cells, and the goal is reached.
    grid = grid_of([(4.2, 2.2), (7.2, -2.7)] + [(x, 4.2) for x in np.arange(0.0, 10.0, 0.5)])
    mcts = planner()
    for goal in ((10.0, 0.0), (5.0, 4.0), (6.0, -5.0)):
        plan = mcts.plan(RobotState(0.0, 0.0, 0.0, 0.0), [], grid, goal, 1.0)
        assert plan.status is LocalPlanStatus.OK
        assert len(plan.path_xy_m) > 1
        assert not enters_dilated(grid, plan.path_xy_m)
    episode = drive(mcts, (0.0, 0.0), (10.0, 0.0), grid=grid)
    assert episode.reached
    assert not enters_dilated(grid, np.array(episode.robot_xy_m))


def test_a_robot_walled_in_is_blocked() -> None:
    # Obstacles in the 8 cells round the robot's: every cell is dilated, every step either
    # enters an obstacle or gets closer to one.
    base = grid_of([(0.25 + dx, 0.25 + dy) for dx in (-0.5, 0, 0.5) for dy in (-0.5, 0, 0.5)])
    occupied = base.occupied.copy()
    occupied[base.cell_of(0.25, 0.25)] = False
    grid = OccupancyGrid(
        0.0,
        base.origin_m,
        0.5,
        1.5,
        occupied,
        np.ones_like(occupied),
        base.probability,
        base.observed,
    )
    for robot in (RobotState(0.0, 0.25, 0.25, 0.0), RobotState(0.0, 0.25, 0.25, 2.0)):
        plan = planner().plan(robot, [], grid, (10.0, 0.0), 1.0)
        assert plan.status is LocalPlanStatus.BLOCKED, plan.note
        np.testing.assert_array_equal(plan.path_xy_m, [[0.25, 0.25]])
    # Agents all round, 5 cm beyond the body, walking in at 0.5 m/s: no way out either.
    agents = [
        walking(
            (2.05 * math.cos(a), 2.05 * math.sin(a)), (-0.5 * math.cos(a), -0.5 * math.sin(a)), k
        )
        for k, a in enumerate(np.linspace(0, 2 * math.pi, 8, endpoint=False))
    ]
    plan = planner().plan(RobotState(0.0, 0.0, 0.0, 0.0), agents, None, (10.0, 0.0), 1.0)
    assert plan.status is LocalPlanStatus.BLOCKED
    assert plan.stats["iterations"] == 1 and plan.stats["nodes"] == 1


def test_a_robot_in_a_dilated_cell_may_drive_out() -> None:
    # Map noise one cell off the robot: its own cell is dilated, the way ahead is free.
    grid = grid_of([(-1.2, 0.2)])
    assert grid.is_occupied(0.0, 0.0)
    plan = planner().plan(RobotState(0.0, 0.0, 0.0, 0.0), [], grid, (10.0, 0.0), 1.0)
    assert plan.status is LocalPlanStatus.OK
    assert plan.path_xy_m[-1][0] > 2.0


# --- budget, batching, determinism ---------------------------------------------------------------


class SteppingClock:
    """A fake clock that advances `tick_s` at every reading."""

    def __init__(self, tick_s: float) -> None:
        self.tick_s = tick_s
        self.now_s = 100.0

    def __call__(self) -> float:
        self.now_s += self.tick_s
        return self.now_s


def test_the_budget_is_respected_on_the_given_clock() -> None:
    settings = MctsSettings()
    model = ConstantVelocityModel.from_settings(settings, STEP_S)
    agents = [walking((6.0, 1.0), (0.0, -0.5))]
    robot = RobotState(0.0, 0.0, 0.0, 0.0)
    for budget_s, tick_s in ((0.2, 0.001), (0.05, 0.001), (0.2, 0.01)):
        mcts = MctsPlanner(settings, model, SteppingClock(tick_s))
        plan = mcts.plan(robot, agents, None, (10.0, 0.0), budget_s)
        assert plan.stats["elapsed_s"] <= budget_s + 1e-9
        # The clock is read once per iteration: the budget is used, not left idle.
        assert plan.stats["iterations"] >= budget_s / tick_s - 3
    # A zero budget still gives one iteration, hence a plan.
    plan = MctsPlanner(settings, model, SteppingClock(0.001)).plan(
        robot, agents, None, (10.0, 0.0), 0.0
    )
    assert plan.status is LocalPlanStatus.OK and plan.stats["iterations"] == 1


@dataclass
class CountingModel:
    """Wraps a model and records each `step` call's batch size and `first` flag."""

    inner: ConstantVelocityModel
    calls: list[tuple[int, bool]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def step_s(self) -> float:
        return self.inner.step_s

    def encode(self, agents: Sequence[AgentObservation], robot_history_xy_m: np.ndarray):
        return self.inner.encode(agents, robot_history_xy_m)

    def step(self, states, agent_xy_m, robot_next_xy_m, first):  # type: ignore[no-untyped-def]
        self.calls.append((states.shape[0], first))
        return self.inner.step(states, agent_xy_m, robot_next_xy_m, first)


def test_one_batched_model_call_per_iteration() -> None:
    settings = MctsSettings(max_iterations_count=60, expand_nodes_count=8)
    model = CountingModel(ConstantVelocityModel.from_settings(settings, STEP_S))
    mcts = MctsPlanner(settings, model, frozen_clock)
    agents = [walking((5.0, 2.0), (0.0, -0.6), 1), walking((7.0, -1.0), (-0.3, 0.2), 2)]
    plan = mcts.plan(RobotState(0.0, 0.0, 0.0, 0.0), agents, None, (10.0, 0.0), 1.0)
    assert plan.stats["iterations"] == 60
    assert plan.stats["model_calls"] == len(model.calls) == 60
    assert [first for _, first in model.calls] == [True] + [False] * 59
    # Later calls batch the children of up to K = 8 nodes × 15 actions.
    assert max(batch for batch, _ in model.calls) > 15
    assert all(batch <= 8 * mcts.actions_count for batch, _ in model.calls)


class Float32Model(ConstantVelocityModel):
    """A CV model that keeps its states in float32, as a torch GRNN would."""

    def __init__(self) -> None:
        super().__init__(STEP_S)
        self.state_dtypes: set[np.dtype] = set()

    def encode(self, agents, robot_history_xy_m):  # type: ignore[no-untyped-def]
        return super().encode(agents, robot_history_xy_m).astype(np.float32)

    def step(self, states, agent_xy_m, robot_next_xy_m, first):  # type: ignore[no-untyped-def]
        self.state_dtypes.add(states.dtype)
        result = super().step(states.astype(np.float64), agent_xy_m, robot_next_xy_m, first)
        return ResponseStep(
            result.states.astype(np.float32), result.mean_xy_m, result.covariance_m2
        )


def test_a_model_keeps_its_own_state_precision() -> None:
    model = Float32Model()
    mcts = MctsPlanner(MctsSettings(max_iterations_count=20), model, frozen_clock)
    agents = [walking((5.0, 2.0), (0.0, -0.6), 1)]
    plan = mcts.plan(RobotState(0.0, 0.0, 0.0, 0.0), agents, None, (10.0, 0.0), 1.0)
    assert plan.status is LocalPlanStatus.OK
    assert model.state_dtypes == {np.dtype(np.float32)}


def test_the_same_inputs_give_the_same_plan() -> None:
    agents = [walking((5.0, 2.0), (0.0, -0.6), 1), walking((7.0, -1.0), (-0.3, 0.2), 2)]
    grid = grid_of([(4.2, 2.2)])
    robot = RobotState(3.0, 0.0, 0.0, 0.1, 0.5, 0.05)
    mcts = planner(iterations=80)
    first = mcts.plan(robot, agents, grid, (10.0, 1.0), 1.0)
    # Plans in between, with other agents and a bigger tree, leave nothing behind.
    mcts.plan(robot, agents[:1], None, (-5.0, 8.0), 1.0)
    planner_settings = mcts.settings
    mcts.settings = planner_settings.model_copy(update={"max_iterations_count": 400})
    mcts.plan(robot, [*agents, walking((2.0, 4.0), (0.2, -0.2), 3)], None, (10.0, 1.0), 1.0)
    mcts.settings = planner_settings
    again = mcts.plan(robot, agents, grid, (10.0, 1.0), 1.0)
    fresh = planner(iterations=80).plan(robot, agents, grid, (10.0, 1.0), 1.0)
    for plan in (again, fresh):
        np.testing.assert_array_equal(plan.path_xy_m, first.path_xy_m)
        assert plan.stats == first.stats


# --- failures and settings -----------------------------------------------------------------------


class BrokenModel(ConstantVelocityModel):
    """A CV model whose step output is not finite, or that raises."""

    def __init__(self, raise_error: bool) -> None:
        super().__init__(STEP_S)
        self.raise_error = raise_error

    def step(self, states, agent_xy_m, robot_next_xy_m, first):  # type: ignore[no-untyped-def]
        if self.raise_error:
            raise RuntimeError("CUDA out of memory")
        result = super().step(states, agent_xy_m, robot_next_xy_m, first)
        mean = result.mean_xy_m.copy()
        mean[0, 0, 0] = np.nan
        return ResponseStep(result.states, mean, result.covariance_m2)


@pytest.mark.parametrize(
    ("raise_error", "reason"), [(False, "non-finite"), (True, "CUDA out of memory")]
)
def test_a_failing_model_gives_a_failed_plan(raise_error: bool, reason: str) -> None:
    model: ResponseModel = BrokenModel(raise_error)
    mcts = MctsPlanner(MctsSettings(), model, frozen_clock)
    plan: LocalPlan = mcts.plan(
        RobotState(0.0, 0.0, 0.0, 0.0), [walking((5.0, 0.0), (0.0, 0.0))], None, (10.0, 0.0), 1.0
    )
    assert plan.status is LocalPlanStatus.FAILED
    assert reason in plan.note
    assert plan.stats["model_calls"] == 1


def test_non_finite_inputs_give_a_failed_plan() -> None:
    mcts = planner()
    plan = mcts.plan(RobotState(0.0, math.nan, 0.0, 0.0), [], None, (10.0, 0.0), 1.0)
    assert plan.status is LocalPlanStatus.FAILED and len(plan.path_xy_m) == 0
    plan = mcts.plan(RobotState(0.0, 0.0, 0.0, 0.0), [], None, (math.inf, 0.0), 1.0)
    assert plan.status is LocalPlanStatus.FAILED
    np.testing.assert_array_equal(plan.path_xy_m, [[0.0, 0.0]])


def test_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="heading_changes_count"):
        planner(heading_changes_count=4)
    with pytest.raises(ValueError, match=r"steps 0\.1 s"):
        MctsPlanner(MctsSettings(), ConstantVelocityModel(0.1), frozen_clock)
    for name, value in (
        ("horizon_steps", 0),
        ("expand_nodes_count", 0),
        ("max_speed_mps", 0.0),
        ("robot_radius_m", -1.0),
        ("min_clearance_m", 0.0),
        ("exploration_ratio", -0.1),
    ):
        with pytest.raises(ValidationError):
            MctsSettings.model_validate({name: value})


def test_segment_min_distance() -> None:
    start = np.array([[-1.0, 1.0], [2.0, 0.0], [3.0, 4.0]])
    end = np.array([[1.0, 1.0], [3.0, 0.0], [3.0, 4.0]])
    np.testing.assert_allclose(segment_min_distance_m(start, end), [1.0, 2.0, 5.0])
