"""The simulated crowd (§4.2): no overlaps in a dense crowd, speed limits, goals, the robot
visible and invisible, posts, determinism, the social-force model."""

from __future__ import annotations

import numpy as np
import pytest

from swagbot_hw.sim.crowd import Crowd, FieldBounds, RobotBody
from swagbot_hw.sim.orca import PassiveBodies, edge_distances_m

DT_S = 0.1
FIELD = FieldBounds(0.0, 0.0, 20.0, 20.0)
OVERLAP_TOLERANCE_M = 1e-3
ROBOT_RADIUS_M = 1.5


def test_density_gives_the_number_of_agents() -> None:
    assert Crowd(FIELD, np.random.default_rng(0), density_m2=10.0).count == 40
    assert Crowd(FIELD, np.random.default_rng(0), density_m2=25.0).count == 16
    assert Crowd(FIELD, np.random.default_rng(0), count=7).count == 7


def test_agents_follow_the_paper_parameters_and_start_apart() -> None:
    crowd = Crowd(FIELD, np.random.default_rng(3), density_m2=10.0)
    assert np.all(crowd.radii_m == 0.5)
    assert 0.1 <= crowd.preferred_speeds_mps.min() <= crowd.preferred_speeds_mps.max() <= 1.5
    assert crowd.orca_parameters.neighbour_distance_m == 1.5
    assert crowd.min_pair_clearance_m() > 0.0
    assert np.all((crowd.positions_m >= 0.0) & (crowd.positions_m <= 20.0))


def test_dense_crowd_never_overlaps_nor_speeds_over_10000_steps() -> None:
    # §4.2's dense crowd: 10 m² per agent, 40 agents in 20 × 20 m, 1000 s of walking.
    crowd = Crowd(FIELD, np.random.default_rng(2020), density_m2=10.0)
    min_clearance_m = np.inf
    max_excess_mps = -np.inf
    infeasible_count = 0
    for _ in range(10_000):
        report = crowd.step(DT_S)
        infeasible_count += report.infeasible_count
        min_clearance_m = min(
            min_clearance_m, float(edge_distances_m(crowd.positions_m, crowd.radii_m).min())
        )
        speeds = np.hypot(crowd.velocities_mps[:, 0], crowd.velocities_mps[:, 1])
        max_excess_mps = max(max_excess_mps, float((speeds - crowd.preferred_speeds_mps).max()))
    print(f"min clearance {min_clearance_m:.4f} m, infeasible agent-steps {infeasible_count}")
    assert min_clearance_m >= -OVERLAP_TOLERANCE_M
    assert max_excess_mps <= 1e-9
    # The crowd kept moving: on average each agent reached several goals.
    assert crowd.goals_reached_count.mean() > 5


def test_goals_are_repicked_inside_the_field_on_arrival() -> None:
    field = FieldBounds(0.0, 0.0, 6.0, 6.0)
    crowd = Crowd(field, np.random.default_rng(5), count=3, agent_min_speed_mps=1.0)
    first_goals = crowd.goals_m.copy()
    repicked = 0
    for _ in range(300):
        repicked += crowd.step(DT_S).goals_repicked_count
    assert repicked == int(crowd.goals_reached_count.sum()) >= 6
    assert not np.allclose(crowd.goals_m, first_goals)
    assert np.all((crowd.goals_m >= 0.0) & (crowd.goals_m <= 6.0))


def _robot_through_the_crowd(visible: bool | None) -> tuple[Crowd, float]:
    """A robot driving straight through a crowd at 0.6 m/s; `visible` None: no robot at all.
    Returns the crowd and the smallest robot–agent clearance along the way."""
    crowd = Crowd(FIELD, np.random.default_rng(11), density_m2=10.0, agent_min_speed_mps=1.0)
    robot_position = np.array([-2.0, 10.0])
    robot_velocity = np.array([0.6, 0.0])
    # Clear a corridor start: the robot begins outside the field, agents inside.
    min_clearance_m = np.inf
    for _ in range(400):
        robot = RobotBody(robot_position, robot_velocity, ROBOT_RADIUS_M)
        if visible is None:
            crowd.step(DT_S)
        else:
            crowd.step(DT_S, robot=robot, robot_visible=visible)
        robot_position = robot_position + robot_velocity * DT_S
        gaps = np.hypot(*(crowd.positions_m - robot_position).T) - crowd.radii_m - ROBOT_RADIUS_M
        min_clearance_m = min(min_clearance_m, float(gaps.min()))
    return crowd, min_clearance_m


def test_agents_avoid_a_visible_robot() -> None:
    _, clearance = _robot_through_the_crowd(visible=True)
    assert clearance >= -OVERLAP_TOLERANCE_M


def test_agents_ignore_an_invisible_robot() -> None:
    ignored, clearance = _robot_through_the_crowd(visible=False)
    alone, _ = _robot_through_the_crowd(visible=None)
    np.testing.assert_array_equal(ignored.positions_m, alone.positions_m)
    assert clearance < 0.0  # it drove into somebody who did not step aside


def test_agents_walk_round_posts() -> None:
    posts = PassiveBodies.static(np.array([[5.0, 5.0], [10.0, 10.0], [15.0, 5.0]]), np.full(3, 0.3))
    crowd = Crowd(FIELD, np.random.default_rng(4), density_m2=25.0, posts=posts)
    min_clearance_m = np.inf
    for _ in range(2000):
        crowd.step(DT_S)
        offsets = crowd.positions_m[:, None, :] - posts.positions_m[None, :, :]
        gaps = np.hypot(offsets[..., 0], offsets[..., 1]) - 0.5 - 0.3
        min_clearance_m = min(min_clearance_m, float(gaps.min()))
    assert min_clearance_m >= -OVERLAP_TOLERANCE_M


@pytest.mark.parametrize("model", ["orca", "social_force"])
def test_same_seed_same_run_other_seed_other_run(model: str) -> None:
    def run(seed: int) -> np.ndarray:
        crowd = Crowd(FIELD, np.random.default_rng(seed), density_m2=25.0, model=model)  # type: ignore[arg-type]
        for _ in range(200):
            crowd.step(DT_S)
        return crowd.positions_m

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.allclose(run(1), run(2))


def test_social_force_crowd_reaches_goals_without_deep_overlaps() -> None:
    crowd = Crowd(FIELD, np.random.default_rng(9), density_m2=25.0, model="social_force")
    min_clearance_m = np.inf
    for _ in range(2000):
        report = crowd.step(DT_S)
        assert report.infeasible_count == 0
        min_clearance_m = min(min_clearance_m, crowd.min_pair_clearance_m())
        speeds = np.hypot(crowd.velocities_mps[:, 0], crowd.velocities_mps[:, 1])
        assert np.all(speeds <= crowd.preferred_speeds_mps + 1e-9)
    assert crowd.goals_reached_count.sum() > crowd.count
    # Social forces are soft: agents may touch, but not pass through each other.
    assert min_clearance_m > -0.1


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"count": 3, "density_m2": 10.0},
        {"density_m2": 0.0},
        {"count": 3, "agent_min_speed_mps": 2.0},
        {"count": 3, "agent_radius_m": 0.0},
        {"count": 3, "goal_tolerance_m": 0.0},
        {"count": 3, "model": "boids"},
        {"count": 1000},  # 1000 discs of 0.5 m do not fit apart in 400 m²
    ],
)
def test_invalid_crowds_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        Crowd(FIELD, np.random.default_rng(0), **kwargs)  # type: ignore[arg-type]


def test_bad_step_is_refused() -> None:
    with pytest.raises(ValueError):
        Crowd(FIELD, np.random.default_rng(0), count=2).step(0.0)
