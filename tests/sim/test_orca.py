"""ORCA solver: half-planes, the edge-distance neighbour rule, the linear programs, the
robot and posts as passive neighbours."""

from __future__ import annotations

import numpy as np
import pytest

from swagbot_hw.sim.orca import (
    OrcaParameters,
    PassiveBodies,
    orca_lines,
    orca_velocities,
)

DT_S = 0.1


def _run_pair(
    starts_m: list[list[float]], goals_m: list[list[float]], steps: int, speed_mps: float = 1.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """Two agents driven to their goals by ORCA; returns the tracks and the min clearance."""
    positions = np.array(starts_m, dtype=float)
    goals = np.array(goals_m, dtype=float)
    velocities = np.zeros((2, 2))
    radii = np.full(2, 0.5)
    max_speeds = np.full(2, speed_mps)
    params = OrcaParameters()
    tracks = [positions.copy()]
    clearance = np.inf
    for _ in range(steps):
        to_goal = goals - positions
        distance = np.linalg.norm(to_goal, axis=1)
        speed = np.minimum(max_speeds, distance / DT_S)
        preferred = to_goal * (speed / np.maximum(distance, 1e-12))[:, None]
        velocities = orca_velocities(
            positions, velocities, radii, preferred, max_speeds, params, DT_S
        ).velocities_mps
        positions = positions + velocities * DT_S
        tracks.append(positions.copy())
        clearance = min(clearance, float(np.linalg.norm(positions[0] - positions[1])) - 1.0)
    return np.array(tracks), goals, clearance


def test_alone_an_agent_takes_its_preferred_velocity_capped_at_max_speed() -> None:
    result = orca_velocities(
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.array([0.5]),
        np.array([[3.0, 4.0]]),
        np.array([1.0]),
        OrcaParameters(),
        DT_S,
    )
    assert result.ok
    np.testing.assert_allclose(result.velocities_mps, [[0.6, 0.8]])


def test_head_on_both_deviate_roughly_symmetrically_and_reach_their_goals() -> None:
    # A small lateral offset: a perfectly symmetric scene is degenerate (both pick one side).
    tracks, goals, clearance = _run_pair(
        [[0.0, 0.0], [10.0, 0.05]], [[10.0, 0.0], [0.0, 0.05]], 200
    )
    deviation_a = np.abs(tracks[:, 0, 1] - 0.0).max()
    deviation_b = np.abs(tracks[:, 1, 1] - 0.05).max()
    assert clearance >= -1e-3
    assert deviation_a > 0.2 and deviation_b > 0.2, (deviation_a, deviation_b)
    assert 0.7 < deviation_a / deviation_b < 1.4, (deviation_a, deviation_b)
    np.testing.assert_allclose(tracks[-1], goals, atol=0.05)


def test_crossing_at_right_angles_both_avoid_and_reach_their_goals() -> None:
    tracks, goals, clearance = _run_pair([[-6.0, 0.0], [0.0, -6.05]], [[6.0, 0.0], [0.0, 6.0]], 200)
    assert clearance >= -1e-3
    # Each leaves its straight line at some point (reciprocal, not one-sided avoidance).
    assert np.abs(tracks[:, 0, 1]).max() > 0.05
    assert np.abs(tracks[:, 1, 0]).max() > 0.05
    np.testing.assert_allclose(tracks[-1], goals, atol=0.05)


@pytest.mark.parametrize(("centre_distance_m", "interact"), [(3.4, True), (3.6, False)])
def test_neighbour_distance_is_measured_between_edges(
    centre_distance_m: float, interact: bool
) -> None:
    # Radii 1.5 and 0.5: edge distance 1.4 m (neighbours) or 1.6 m (not), closing head-on.
    # Measured between centres (RVO2), 3.4 m would be far outside 1.5 m.
    positions = np.array([[0.0, 0.0], [centre_distance_m, 0.0]])
    velocities = np.array([[1.0, 0.0], [-1.0, 0.0]])
    params = OrcaParameters(neighbour_distance_m=1.5, safety_margin_m=0.0)
    lines = orca_lines(positions, velocities, np.array([1.5, 0.5]), params, DT_S)
    assert bool(lines.valid.any()) == interact
    result = orca_velocities(
        positions, velocities, np.array([1.5, 0.5]), velocities, np.full(2, 1.5), params, DT_S
    )
    changed = not np.allclose(result.velocities_mps, velocities)
    assert changed == interact


def test_max_neighbours_keeps_the_nearest_by_edge() -> None:
    # Agent 0 sees a small agent 1.0 m away edge to edge and a big one 0.5 m away, whose
    # centre is further: with one neighbour allowed it must keep the big (nearer-edged) one.
    positions = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, -3.0]])
    radii = np.array([0.5, 0.5, 2.0])
    params = OrcaParameters(max_neighbours_count=1)
    lines = orca_lines(positions, np.zeros((3, 2)), radii, params, DT_S)
    # The half-plane of the big neighbour below faces away from it: its normal points up.
    direction = lines.directions[0, 0]
    normal = np.array([-direction[1], direction[0]])
    assert lines.valid[0].sum() == 1
    assert normal[1] > 0.9


def test_infeasible_half_planes_fall_back_to_the_least_violating_velocity() -> None:
    # An agent squeezed by four agents closing in from all sides at speed: no velocity in its
    # 0.2 m/s disc satisfies all four; linearProgram3 must still return one within the disc.
    positions = np.array([[0.0, 0.0], [1.3, 0.0], [-1.3, 0.0], [0.0, 1.3], [0.0, -1.3]])
    velocities = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    max_speeds = np.array([0.2, 1.0, 1.0, 1.0, 1.0])
    result = orca_velocities(
        positions, velocities, np.full(5, 0.5), velocities, max_speeds, OrcaParameters(), DT_S
    )
    assert result.infeasible[0]
    assert np.linalg.norm(result.velocities_mps, axis=1)[0] <= 0.2 + 1e-12


def test_passive_robot_gets_full_responsibility_and_a_post_is_a_hard_constraint() -> None:
    # The same head-on encounter, once with an ORCA agent and once with a passive body moving
    # the same way: against the passive one the agent must change its velocity about twice
    # as much (responsibility 1 instead of 1/2).
    agent = np.array([[0.0, 0.0]])
    velocity = np.array([[1.0, 0.0]])
    params = OrcaParameters(safety_margin_m=0.0)
    reciprocal = orca_velocities(
        np.array([[0.0, 0.0], [2.2, 0.3]]),
        np.array([[1.0, 0.0], [-1.0, 0.0]]),
        np.full(2, 0.5),
        np.array([[1.0, 0.0], [-1.0, 0.0]]),
        np.full(2, 1.5),
        params,
        DT_S,
    ).velocities_mps[0]
    robot = PassiveBodies(np.array([[2.2, 0.3]]), np.array([[-1.0, 0.0]]), np.array([0.5]))
    passive = orca_velocities(
        agent, velocity, np.array([0.5]), velocity, np.array([1.5]), params, DT_S, passive=robot
    ).velocities_mps[0]
    change_reciprocal = np.linalg.norm(reciprocal - velocity[0])
    change_passive = np.linalg.norm(passive - velocity[0])
    assert change_reciprocal > 0.05
    assert change_passive == pytest.approx(2.0 * change_reciprocal, rel=0.05)

    post = PassiveBodies.static(np.array([[1.5, 0.0]]), np.array([0.3]))
    lines = orca_lines(agent, velocity, np.array([0.5]), params, DT_S, obstacles=post)
    assert lines.hard_count == 1


def test_walking_at_a_post_stops_short_of_it() -> None:
    position = np.array([[0.0, 0.0]])
    velocity = np.zeros((1, 2))
    post = PassiveBodies.static(np.array([[5.0, 0.0]]), np.array([0.3]))
    goal = np.array([10.0, 0.0])
    clearance = np.inf
    for _ in range(300):
        to_goal = goal - position
        preferred = to_goal / np.linalg.norm(to_goal) * 1.2
        velocity = orca_velocities(
            position,
            velocity,
            np.array([0.5]),
            preferred,
            np.array([1.2]),
            OrcaParameters(),
            DT_S,
            obstacles=post,
        ).velocities_mps
        position = position + velocity * DT_S
        clearance = min(clearance, float(np.linalg.norm(position[0] - [5.0, 0.0])) - 0.8)
    assert clearance >= -1e-3
    assert position[0, 0] > 6.0  # went round it, not stuck behind it


@pytest.mark.parametrize("count", [50, 400])  # dense matrix and k-d tree neighbour searches
def test_dense_and_tree_neighbour_searches_agree(count: int) -> None:
    rng = np.random.default_rng(7)
    positions = rng.uniform(0.0, np.sqrt(count * 10.0), size=(count, 2))
    velocities = rng.uniform(-1.0, 1.0, size=(count, 2))
    radii = rng.uniform(0.3, 0.8, size=count)
    params = OrcaParameters()
    lines = orca_lines(positions, velocities, radii, params, DT_S)
    offsets = positions[None] - positions[:, None]
    edge = np.linalg.norm(offsets, axis=2) - radii[:, None] - radii[None, :]
    np.fill_diagonal(edge, np.inf)
    expected = np.minimum((edge < params.neighbour_distance_m).sum(axis=1), 10)
    np.testing.assert_array_equal(lines.valid.sum(axis=1), expected)


@pytest.mark.parametrize(
    "bad",
    [
        {"time_horizon_s": 0.0},
        {"neighbour_distance_m": -1.0},
        {"max_neighbours_count": 0},
        {"safety_margin_m": -0.1},
    ],
)
def test_invalid_parameters_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        OrcaParameters(**bad)  # type: ignore[arg-type]


def test_shape_mismatch_and_bad_step_are_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        orca_velocities(
            np.zeros((2, 2)),
            np.zeros((2, 2)),
            np.full(2, 0.5),
            np.zeros((3, 2)),
            np.ones(2),
            OrcaParameters(),
            DT_S,
        )
    with pytest.raises(ValueError, match="dt_s"):
        orca_velocities(
            np.zeros((1, 2)),
            np.zeros((1, 2)),
            np.full(1, 0.5),
            np.zeros((1, 2)),
            np.ones(1),
            OrcaParameters(),
            0.0,
        )
