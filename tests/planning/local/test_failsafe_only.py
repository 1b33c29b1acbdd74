"""Fail-safe only (the FS baseline): a straight path at the nominal speed, blind by design."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.static_map import OccupancyGrid, dilate
from planning.local.base import AgentObservation, LocalPlanner, LocalPlanStatus, RobotState
from planning.local.failsafe_only import FailSafeOnlyPlanner
from swagbot_hw.config.planning import LocalPlannerSettings

STEP_S = 0.2
ROBOT = RobotState(stamp_s=3.0, x_m=1.0, y_m=-2.0, yaw_rad=0.4, vx_mps=0.3, vy_mps=0.1)
GOAL = (7.0, 6.0)  # 10 m from the robot


def planner(cruise_speed_mps: float = 1.0) -> FailSafeOnlyPlanner:
    return FailSafeOnlyPlanner(
        cruise_speed_mps=cruise_speed_mps, local=LocalPlannerSettings(step_s=STEP_S)
    )


def blocking_map() -> OccupancyGrid:
    """An obstacle on the straight line from the robot to the goal."""
    occupied = np.zeros((60, 60), dtype=bool)
    occupied[38:40, 30:40] = True  # around (4, 2): on the line
    return OccupancyGrid(
        stamp_s=3.0,
        origin_m=(-15.0, -15.0),
        resolution_m=0.5,
        robot_radius_m=1.5,
        occupied=occupied,
        dilated=dilate(occupied, 1.5, 0.5),
        probability=np.full((60, 60), 0.5, dtype=np.float32),
        observed=occupied.copy(),
    )


@pytest.mark.parametrize("cruise_speed_mps", [1.0, 0.7])
def test_the_path_is_straight_to_the_goal_at_the_nominal_speed(cruise_speed_mps: float) -> None:
    plan = planner(cruise_speed_mps).plan(ROBOT, [], None, GOAL, 0.2)

    assert plan.status is LocalPlanStatus.OK
    assert plan.step_s == STEP_S
    path = plan.path_xy_m
    np.testing.assert_array_equal(path[0], [ROBOT.x_m, ROBOT.y_m])
    np.testing.assert_allclose(path[-1], GOAL, atol=1e-9)
    steps = np.hypot(*np.diff(path, axis=0).T)
    # Every step at the nominal speed (the robot's own 0.32 m/s is not used), the last one
    # the remainder up to the goal.
    np.testing.assert_allclose(steps[:-1], cruise_speed_mps * STEP_S)
    assert 0.0 < steps[-1] <= cruise_speed_mps * STEP_S + 1e-12
    assert len(steps) == math.ceil(10.0 / (cruise_speed_mps * STEP_S))
    # Collinear: every point on the line from the robot to the goal.
    direction = np.array([6.0, 8.0]) / 10.0
    offsets = path - path[0]
    np.testing.assert_allclose(
        offsets[:, 0] * direction[1] - offsets[:, 1] * direction[0], 0.0, atol=1e-9
    )
    assert plan.stats["steps"] == len(steps)
    assert plan.stats["elapsed_s"] >= 0.0


def test_agents_and_the_static_map_are_ignored_by_design() -> None:
    person_on_the_line = AgentObservation(1, np.tile([4.0, 2.0], (12, 1)))
    blind = planner().plan(ROBOT, [], None, GOAL, 0.2)
    among_obstacles = planner().plan(ROBOT, [person_on_the_line], blocking_map(), GOAL, 0.0)

    assert among_obstacles.status is LocalPlanStatus.OK
    np.testing.assert_array_equal(among_obstacles.path_xy_m, blind.path_xy_m)
    # It drives straight through the person and the obstacle: the fail-safe is what stops.
    assert blocking_map().is_occupied(*among_obstacles.path_xy_m.T).any()
    assert np.hypot(*(among_obstacles.path_xy_m - [4.0, 2.0]).T).min() < 0.2
    assert "fail-safe" in among_obstacles.note


def test_the_mode_switcher_is_told_not_to_plan_dynamically() -> None:
    fs: LocalPlanner = planner()
    assert fs.name == "failsafe_only"
    assert FailSafeOnlyPlanner.engages_dynamic_mode is False


def test_at_the_goal_the_path_is_the_robot_position() -> None:
    plan = planner().plan(ROBOT, [], None, (ROBOT.x_m, ROBOT.y_m), 0.2)

    assert plan.status is LocalPlanStatus.OK
    np.testing.assert_array_equal(plan.path_xy_m, [[ROBOT.x_m, ROBOT.y_m]])
    assert plan.stats["steps"] == 0


def test_the_same_inputs_give_the_same_plan() -> None:
    first = planner().plan(ROBOT, [], None, GOAL, 0.2)
    again = planner().plan(ROBOT, [], None, GOAL, 0.2)

    np.testing.assert_array_equal(first.path_xy_m, again.path_xy_m)
    assert (first.status, first.note) == (again.status, again.note)


@pytest.mark.parametrize(
    ("robot", "goal"),
    [
        (RobotState(0.0, math.nan, 0.0, 0.0), GOAL),
        (ROBOT, (math.inf, 0.0)),
        (ROBOT, (1.0, math.nan)),
    ],
    ids=["nan position", "infinite goal", "nan goal"],
)
def test_non_finite_input_gives_a_failed_plan(robot: RobotState, goal: tuple[float, float]) -> None:
    plan = planner().plan(robot, [], None, goal, 0.2)

    assert plan.status is LocalPlanStatus.FAILED
    assert plan.path_xy_m.shape == (1, 2)
    assert "non-finite" in plan.note


@pytest.mark.parametrize("speed_mps", [0.0, -1.0, math.nan, math.inf])
def test_a_cruise_speed_that_is_not_positive_and_finite_is_refused(speed_mps: float) -> None:
    with pytest.raises(ValueError, match="cruise_speed_mps"):
        FailSafeOnlyPlanner(cruise_speed_mps=speed_mps)
