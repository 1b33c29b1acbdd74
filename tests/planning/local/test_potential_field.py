"""Potential-field local planner: what a user of the plans relies on, and its settings."""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
import pydantic
import pytest

from perception.static_map import OccupancyGrid, dilate
from planning.local.base import AgentObservation, LocalPlan, LocalPlanStatus, RobotState
from planning.local.potential_field import (
    PotentialFieldPlanner,
    agent_velocities_mps,
    enters_dilated,
    predict_agents_m,
)
from swagbot_hw.config.fields import UNIT_SUFFIXES
from swagbot_hw.config.planning import LocalPlannerSettings
from swagbot_hw.config.potential_field import PotentialFieldSettings

STEP_S = 0.2
BODY_RADIUS_M = 1.5
AGENT_RADIUS_M = 0.5
RESOLUTION_M = 0.5
WIDTH_CELLS = 60
GRID_ORIGIN_M = (-15.0, -15.0)
# Within cell (30, 30), off its centre and off every cell edge.
START = RobotState(stamp_s=0.0, x_m=0.1, y_m=0.1, yaw_rad=0.0, vx_mps=1.0, vy_mps=0.0)
GOAL = (10.0, 0.1)


def planner(**settings: Any) -> PotentialFieldPlanner:
    return PotentialFieldPlanner(
        PotentialFieldSettings(**settings),
        local=LocalPlannerSettings(step_s=STEP_S),
        body_radius_m=BODY_RADIUS_M,
    )


def grid_with(cells: set[tuple[int, int]]) -> OccupancyGrid:
    occupied = np.zeros((WIDTH_CELLS, WIDTH_CELLS), dtype=bool)
    for i, j in cells:
        occupied[i, j] = True
    return OccupancyGrid(
        stamp_s=0.0,
        origin_m=GRID_ORIGIN_M,
        resolution_m=RESOLUTION_M,
        robot_radius_m=BODY_RADIUS_M,
        occupied=occupied,
        dilated=dilate(occupied, BODY_RADIUS_M, RESOLUTION_M),
        probability=np.full((WIDTH_CELLS, WIDTH_CELLS), 0.5, dtype=np.float32),
        observed=occupied.copy(),
    )


def wall(x0_m: float, y0_m: float, x1_m: float, y1_m: float) -> set[tuple[int, int]]:
    """The cells a straight wall from (x0, y0) to (x1, y1) occupies."""
    samples = np.linspace(0.0, 1.0, 200)
    x = x0_m + samples * (x1_m - x0_m)
    y = y0_m + samples * (y1_m - y0_m)
    i = np.floor((x - GRID_ORIGIN_M[0]) / RESOLUTION_M).astype(int)
    j = np.floor((y - GRID_ORIGIN_M[1]) / RESOLUTION_M).astype(int)
    return set(zip(i.tolist(), j.tolist(), strict=True))


def standing(track_id: int, x_m: float, y_m: float) -> AgentObservation:
    return AgentObservation(track_id, np.tile([x_m, y_m], (12, 1)), AGENT_RADIUS_M)


def walking(
    track_id: int, x_m: float, y_m: float, vx_mps: float, vy_mps: float
) -> AgentObservation:
    """12 history rows at constant velocity, the newest at (x, y) at the robot's stamp."""
    t_s = (np.arange(12) - 11) * STEP_S
    history = np.stack([x_m + vx_mps * t_s, y_m + vy_mps * t_s], axis=1)
    return AgentObservation(track_id, history, AGENT_RADIUS_M)


def step_lengths_m(plan: LocalPlan) -> np.ndarray:
    return np.hypot(*np.diff(plan.path_xy_m, axis=0).T)


def path_enters_dilated(grid: OccupancyGrid, path: np.ndarray) -> bool:
    """Whether any straight segment of the path touches a dilated cell (fine samples)."""
    fractions = np.linspace(0.0, 1.0, 41)[None, :, None]
    samples = path[:-1, None, :] + fractions * (path[1:, None, :] - path[:-1, None, :])
    return bool(grid.is_occupied(samples[..., 0].ravel(), samples[..., 1].ravel()).any())


def distance_to_goal_m(xy: np.ndarray) -> float:
    return math.hypot(GOAL[0] - xy[0], GOAL[1] - xy[1])


# --- open space ---------------------------------------------------------------------------


def test_open_space_path_heads_for_the_goal_within_the_speed_limit() -> None:
    settings = PotentialFieldSettings()
    plan = planner().plan(START, [], None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK
    assert plan.step_s == STEP_S
    np.testing.assert_array_equal(plan.path_xy_m[0], [START.x_m, START.y_m])
    assert distance_to_goal_m(plan.path_xy_m[-1]) < distance_to_goal_m(plan.path_xy_m[0]) - 5.0
    assert np.all(step_lengths_m(plan) <= settings.max_speed_mps * STEP_S + 1e-9)
    # Nothing in the way: it goes at the attraction's speed, straight along the line.
    np.testing.assert_allclose(step_lengths_m(plan)[:20], settings.attraction_speed_mps * STEP_S)
    np.testing.assert_allclose(plan.path_xy_m[:, 1], START.y_m, atol=1e-9)
    assert plan.stats["steps"] == len(plan.path_xy_m) - 1
    assert plan.stats["elapsed_s"] >= 0.0


def test_acceleration_and_turn_rate_are_limited() -> None:
    settings = PotentialFieldSettings()
    at_rest_facing_away = RobotState(0.0, 0.1, 0.1, yaw_rad=math.pi / 2)
    plan = planner().plan(at_rest_facing_away, [], None, GOAL, 0.2)

    steps = step_lengths_m(plan)
    speeds_mps = steps / STEP_S
    assert speeds_mps[0] <= settings.max_accel_mps2 * STEP_S + 1e-9
    rises = np.diff(np.r_[0.0, speeds_mps])
    assert np.all(rises <= settings.max_accel_mps2 * STEP_S + 1e-9)
    assert np.all(rises >= -settings.max_decel_mps2 * STEP_S - 1e-9)
    moving = steps > 1e-6
    headings = np.arctan2(*np.diff(plan.path_xy_m, axis=0)[moving].T[::-1])
    turns = np.abs((np.diff(headings) + math.pi) % (2 * math.pi) - math.pi)
    assert np.all(turns <= math.radians(settings.max_turn_rate_degps) * STEP_S + 1e-9)
    # It starts facing north, so its first moves are north of the line, then it turns east.
    assert plan.path_xy_m[:, 1].max() > START.y_m + 0.05
    assert distance_to_goal_m(plan.path_xy_m[-1]) < distance_to_goal_m(plan.path_xy_m[0]) - 3.0


def test_plan_ends_at_a_near_goal() -> None:
    settings = PotentialFieldSettings()
    plan = planner().plan(START, [], None, (3.0, 0.1), 0.2)

    assert plan.status is LocalPlanStatus.OK
    assert "reaches the local goal" in plan.note
    assert math.hypot(3.0 - plan.path_xy_m[-1, 0], 0.1 - plan.path_xy_m[-1, 1]) <= (
        settings.goal_tolerance_m
    )
    assert plan.stats["steps"] < round(settings.horizon_s / STEP_S)
    # It slows down on arrival rather than running through the goal at cruise speed.
    assert step_lengths_m(plan)[-1] < 0.5 * settings.attraction_speed_mps * STEP_S


# --- agents -------------------------------------------------------------------------------


def agent_gaps_m(plan: LocalPlan, agents: list[AgentObservation]) -> np.ndarray:
    """Centre distance from each path point to each agent at the same time (constant
    velocity from its history, which the test builds at constant velocity)."""
    steps = len(plan.path_xy_m) - 1
    velocities = agent_velocities_mps(agents, STEP_S, window_steps=11)
    predicted = predict_agents_m(agents, velocities, STEP_S, steps)
    return np.asarray(np.hypot(*(plan.path_xy_m[:, None, :] - predicted).transpose(2, 0, 1)))


def test_a_person_standing_on_the_line_is_passed_with_clearance() -> None:
    robot = RobotState(0.0, 0.1, 0.1, 0.0, 1.0, 0.0)
    person = standing(1, 6.0, 0.1)  # dead ahead: a tie, passed on the robot's right
    plan = planner(horizon_s=16.0).plan(robot, [person], None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK
    assert agent_gaps_m(plan, [person]).min() > BODY_RADIUS_M + AGENT_RADIUS_M
    assert plan.stats["min_agent_clearance_m"] > 0.0
    assert plan.path_xy_m[:, 0].max() > 8.0  # past the person, not stopped in front
    # Nor does the fail-safe stop it on the way: the person stays out of its forward
    # semicircle, 2 m from the body edge.
    headings = np.diff(plan.path_xy_m, axis=0)
    to_person = np.array(person.position_m) - plan.path_xy_m[1:]
    ahead = np.einsum("ij,ij->i", headings, to_person) >= 0.0
    gaps_ahead = agent_gaps_m(plan, [person])[1:, 0][ahead] - BODY_RADIUS_M - AGENT_RADIUS_M
    assert gaps_ahead.min() > 2.0
    alongside = np.abs(plan.path_xy_m[:, 0] - 6.0) < 1.0
    assert alongside.any()
    assert np.all(plan.path_xy_m[alongside, 1] < -2.0)  # on the right, as the tie rule says


def test_a_person_slightly_off_the_line_is_passed_on_the_far_side() -> None:
    person = standing(1, 6.0, 0.6)  # left of the line: the short way round is the right
    plan = planner(horizon_s=16.0).plan(START, [person], None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK
    assert agent_gaps_m(plan, [person]).min() > BODY_RADIUS_M + AGENT_RADIUS_M
    assert plan.path_xy_m[:, 1].min() < -1.0


@pytest.mark.parametrize(
    ("name", "agent"),
    [
        ("oncoming at 1 m/s", walking(1, 9.0, 0.1, -1.0, 0.0)),
        ("oncoming at 1.5 m/s", walking(1, 10.0, 0.1, -1.5, 0.0)),
        ("crossing from the left", walking(1, 5.0, 4.0, 0.0, -1.0)),
        ("crossing from the right", walking(1, 6.0, -5.0, 0.0, 1.0)),
    ],
)
def test_a_walking_person_is_avoided_where_they_will_be(name: str, agent: AgentObservation) -> None:
    plan = planner(horizon_s=14.0).plan(START, [agent], None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK, name
    gaps = agent_gaps_m(plan, [agent])
    assert gaps.min() > BODY_RADIUS_M + AGENT_RADIUS_M, name
    np.testing.assert_allclose(
        plan.stats["min_agent_clearance_m"], gaps.min() - BODY_RADIUS_M - AGENT_RADIUS_M
    )


def test_agents_are_predicted_at_constant_velocity_from_their_latest_rows() -> None:
    turned = np.array([[0.0, 0.0], [0.0, 0.2], [0.0, 0.4], [0.2, 0.4], [0.4, 0.4], [0.6, 0.4]])
    agents = [
        AgentObservation(1, turned),
        AgentObservation(2, np.array([[5.0, 5.0]])),
    ]
    velocities = agent_velocities_mps(agents, STEP_S, window_steps=3)
    # The last three steps went east at 1 m/s; the northward start is forgotten.
    np.testing.assert_allclose(velocities, [[1.0, 0.0], [0.0, 0.0]])
    predicted = predict_agents_m(agents, velocities, STEP_S, steps=5)
    assert predicted.shape == (6, 2, 2)
    np.testing.assert_allclose(predicted[5, 0], [0.6 + 5 * STEP_S, 0.4])
    np.testing.assert_allclose(predicted[:, 1], np.tile([5.0, 5.0], (6, 1)))


def test_a_row_of_people_across_the_way_holds_the_robot_without_touching_them() -> None:
    people = [standing(k, 5.0, y) for k, y in enumerate(np.arange(-12.0, 12.5, 1.0))]
    plan = planner().plan(START, people, None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.BLOCKED
    assert "held by agents" in plan.note
    np.testing.assert_array_equal(plan.path_xy_m, [[START.x_m, START.y_m]])
    assert plan.stats["min_agent_clearance_m"] > 0.0


# --- the static map -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "cells"),
    [
        ("post on the line", wall(5.0, 0.1, 5.0, 0.1)),
        ("wall across the line", wall(5.0, -1.5, 5.0, 1.5)),
        ("wall from the left", wall(5.0, -0.5, 5.0, 5.0)),
        ("slanted wall", wall(3.0, -2.0, 6.0, 2.0)),
    ],
)
def test_the_path_goes_round_obstacles_and_never_enters_dilated_cells(
    name: str, cells: set[tuple[int, int]]
) -> None:
    grid = grid_with(cells)
    plan = planner(horizon_s=20.0).plan(START, [], grid, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK, (name, plan.note)
    assert not path_enters_dilated(grid, plan.path_xy_m), name
    assert distance_to_goal_m(plan.path_xy_m[-1]) < 2.0, name


@pytest.mark.parametrize("seed", range(30))
def test_random_scenes_never_enter_dilated_cells(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cells: set[tuple[int, int]] = set()
    for _ in range(rng.integers(1, 6)):
        x0, y0 = rng.uniform(-8.0, 12.0, 2)
        length, angle = rng.uniform(0.0, 5.0), rng.uniform(0.0, math.pi)
        cells |= wall(x0, y0, x0 + length * math.cos(angle), y0 + length * math.sin(angle))
    grid = grid_with({(i, j) for i, j in cells if 0 <= i < WIDTH_CELLS and 0 <= j < WIDTH_CELLS})
    people = [
        walking(k, *rng.uniform(-5.0, 12.0, 2), *rng.uniform(-1.5, 1.5, 2))
        for k in range(rng.integers(0, 5))
    ]
    yaw, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 1.2)
    robot = RobotState(0.0, 0.1, 0.1, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
    goal = (float(rng.uniform(-10.0, 10.0)), float(rng.uniform(-10.0, 10.0)))
    plan = planner().plan(robot, people, grid, goal, 0.2)

    assert plan.status is not LocalPlanStatus.FAILED
    assert not path_enters_dilated(grid, plan.path_xy_m)
    assert np.all(step_lengths_m(plan) <= PotentialFieldSettings().max_speed_mps * STEP_S + 1e-9)


def test_the_static_map_is_a_hard_limit_even_without_its_repulsion() -> None:
    grid = grid_with(wall(5.0, -4.0, 5.0, 4.0))  # dilated from x = 3 m
    plan = planner(map_repulsion_mps=0.0).plan(START, [], grid, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK
    assert "path cut" in plan.note
    assert not path_enters_dilated(grid, plan.path_xy_m)
    assert 2.0 < plan.path_xy_m[-1, 0] < 3.0


def test_a_robot_too_fast_to_stop_before_a_dilated_cell_is_blocked() -> None:
    grid = grid_with(wall(2.75, -4.0, 2.75, 4.0))  # dilated from x = 0.5 m
    robot = RobotState(0.0, 0.4, 0.1, 0.0, vx_mps=1.0)
    plan = planner().plan(robot, [], grid, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.BLOCKED
    assert "path cut after 0 steps" in plan.note
    np.testing.assert_array_equal(plan.path_xy_m, [[robot.x_m, robot.y_m]])


@pytest.mark.parametrize(
    ("start", "end", "enters"),
    [
        ((4.90, 0.34), (5.10, 0.64), True),  # clips the cell's corner by 7 mm
        ((4.90, 0.36), (5.10, 0.66), False),  # passes 7 mm outside the corner
        ((4.80, 0.50), (5.30, 0.50), False),  # runs along its top edge
        ((5.20, 0.20), (5.30, 0.30), True),  # inside it
    ],
)
def test_the_step_check_is_exact_at_cell_corners(
    start: tuple[float, float], end: tuple[float, float], enters: bool
) -> None:
    grid = grid_with(set())
    dilated = np.zeros_like(grid.dilated)
    dilated[40, 30] = True  # x in [5.0, 5.5), y in [0.0, 0.5)
    one_cell = OccupancyGrid(
        0.0, GRID_ORIGIN_M, RESOLUTION_M, 0.0, dilated, dilated, grid.probability, dilated
    )

    assert enters_dilated(one_cell, np.array(start), np.array(end)) is enters
    assert enters_dilated(one_cell, np.array(end), np.array(start)) is enters


def test_walled_in_is_blocked() -> None:
    ring = {
        (30 + di, 30 + dj)
        for di in range(-5, 6)
        for dj in range(-5, 6)
        if max(abs(di), abs(dj)) == 5
    }
    plan = planner().plan(START, [], grid_with(ring), GOAL, 0.2)

    assert plan.status is LocalPlanStatus.BLOCKED
    assert "walled in" in plan.note
    np.testing.assert_array_equal(plan.path_xy_m, [[START.x_m, START.y_m]])
    assert plan.stats["steps"] == 0


def test_a_robot_whose_centre_is_in_a_dilated_cell_is_blocked() -> None:
    plan = planner().plan(START, [], grid_with(wall(1.5, -1.0, 1.5, 1.0)), GOAL, 0.2)

    assert plan.status is LocalPlanStatus.BLOCKED
    assert "dilated cell" in plan.note
    np.testing.assert_array_equal(plan.path_xy_m, [[START.x_m, START.y_m]])


U_SHAPE = wall(6.0, -4.0, 6.0, 4.0) | wall(-1.0, -4.0, 6.0, -4.0) | wall(-1.0, 4.0, 6.0, 4.0)


@pytest.mark.parametrize(
    "robot",
    [START, RobotState(0.0, 2.1, -0.4, 0.3)],
    ids=["driving in", "at rest inside"],
)
def test_a_u_shaped_wall_is_reported_as_a_local_minimum_not_looped_on(robot: RobotState) -> None:
    settings = PotentialFieldSettings(horizon_s=60.0)
    plan = planner(horizon_s=60.0).plan(robot, [], grid_with(U_SHAPE), (12.0, 0.1), 0.2)

    assert plan.status is LocalPlanStatus.BLOCKED
    assert "local minimum" in plan.note
    np.testing.assert_array_equal(plan.path_xy_m, [[robot.x_m, robot.y_m]])
    # Reported once the trap rules see it, not after integrating the whole minute.
    horizon_steps = round(settings.horizon_s / STEP_S)
    assert plan.stats["steps"] < horizon_steps / 2


def test_the_same_inputs_give_the_same_plan() -> None:
    grid = grid_with(wall(5.0, -1.5, 5.0, 1.5))
    people = [walking(1, 8.0, 3.0, -0.5, -0.7), standing(2, 3.0, -3.0)]
    first = planner().plan(START, people, grid, GOAL, 0.2)
    again = planner().plan(START, people, grid, GOAL, 0.2)
    same_planner_again = planner()
    same_planner_again.plan(START, [], None, (-5.0, 5.0), 0.2)

    for other in (again, same_planner_again.plan(START, people, grid, GOAL, 0.2)):
        np.testing.assert_array_equal(first.path_xy_m, other.path_xy_m)
        assert (first.status, first.note) == (other.status, other.note)
        assert first.stats["steps"] == other.stats["steps"]


def test_the_clock_is_only_read_for_elapsed_time() -> None:
    ticks = iter([10.0, 10.25])
    timed = PotentialFieldPlanner(clock=lambda: next(ticks))
    plan = timed.plan(START, [], None, GOAL, budget_s=0.2)

    assert plan.stats["elapsed_s"] == pytest.approx(0.25)
    assert plan.stats["over_budget"] is True
    np.testing.assert_array_equal(
        plan.path_xy_m, planner().plan(START, [], None, GOAL, 0.2).path_xy_m
    )


# --- bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("robot", "goal", "occupancy"),
    [
        (RobotState(0.0, math.nan, 0.0, 0.0), GOAL, None),
        (RobotState(0.0, 0.0, 0.0, 0.0, vx_mps=math.inf), GOAL, None),
        (START, (math.inf, 0.0), None),
        (START, GOAL, np.zeros((60, 60), dtype=bool)),
    ],
    ids=["nan position", "infinite velocity", "infinite goal", "not an OccupancyGrid"],
)
def test_unusable_input_gives_a_failed_plan(
    robot: RobotState, goal: tuple[float, float], occupancy: object
) -> None:
    plan = planner().plan(robot, [], occupancy, goal, 0.2)

    assert plan.status is LocalPlanStatus.FAILED
    assert plan.note
    assert plan.path_xy_m.shape == (1, 2)


def test_an_agent_with_a_non_finite_radius_gives_a_failed_plan() -> None:
    plan = planner().plan(START, [AgentObservation(7, np.zeros((3, 2)), math.nan)], None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.FAILED
    assert "agent 7" in plan.note


# --- settings -----------------------------------------------------------------------------

NUMERIC_FIELDS = [
    name
    for name, field in PotentialFieldSettings.model_fields.items()
    if field.annotation in (int, float)
]


def test_every_setting_has_a_unit_a_range_and_a_description() -> None:
    assert len(NUMERIC_FIELDS) == len(PotentialFieldSettings.model_fields)
    for name in NUMERIC_FIELDS:
        field = PotentialFieldSettings.model_fields[name]
        assert name.endswith(UNIT_SUFFIXES), name
        assert field.description and "\n" not in field.description, name
        bounds = {type(item).__name__ for item in field.metadata}
        assert bounds & {"Ge", "Gt"} and bounds & {"Le", "Lt"}, name


@pytest.mark.parametrize("name", NUMERIC_FIELDS)
def test_a_value_above_its_range_is_refused(name: str) -> None:
    field = PotentialFieldSettings.model_fields[name]
    upper = next(
        cast(float, getattr(item, "le", None) or getattr(item, "lt", None))
        for item in field.metadata
        if type(item).__name__ in ("Le", "Lt")
    )
    too_big = int(upper) + 1 if field.annotation is int else float(upper) * 1.01 + 0.01
    values: dict[str, Any] = {name: too_big}
    with pytest.raises(pydantic.ValidationError, match=name):
        PotentialFieldSettings(**values)


def test_cross_check_explains_contradicting_settings() -> None:
    assert PotentialFieldSettings().cross_check("planning.local.potential_field") == []
    problems = PotentialFieldSettings(
        goal_tolerance_m=3.0,
        arrival_radius_m=2.0,
        attraction_speed_mps=1.5,
        max_speed_mps=1.2,
        horizon_s=4.0,
        stall_window_s=1.0,
    ).cross_check("pf")
    assert sorted(problem.path for problem in problems) == [
        "pf.attraction_speed_mps",
        "pf.goal_tolerance_m",
        "pf.progress_window_s",
    ]
