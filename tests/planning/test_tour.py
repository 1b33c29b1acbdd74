"""Goal connectivity graph (multi-source Dijkstra) and the ATSP tour through the goals."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse

from planning.tour import (
    EXACT_MAX_GOALS,
    GoalGraph,
    Method,
    Tour,
    TourInfeasible,
    goal_connectivity,
    solve_tour,
    tour_path,
)

# OR-Tools' guided local search always runs to its limit; this keeps the suite short.
ORTOOLS_LIMIT_S = 0.1


def roadmap(n_nodes: int, arcs: dict[tuple[int, int], float]) -> scipy.sparse.csr_matrix:
    rows, cols = zip(*arcs, strict=True)
    return scipy.sparse.csr_matrix(
        (list(arcs.values()), (rows, cols)), shape=(n_nodes, n_nodes), dtype=np.float64
    )


def brute_force(cost: np.ndarray, start: int, end: int | None) -> tuple[float, list[int]]:
    """The optimum by enumerating every order (the test oracle); end == start: closed."""
    n = cost.shape[0]
    middle = [goal for goal in range(n) if goal not in (start, end)]
    best: tuple[float, list[int]] = (math.inf, [])
    for permutation in itertools.permutations(middle):
        order = [start, *permutation] + ([] if end is None else [end])
        total = sum(cost[i, j] for i, j in itertools.pairwise(order))
        if total < best[0]:
            best = (total, order)
    return best


def visits_every_goal_once(tour: Tour, n: int, start: int, end: int | None) -> None:
    assert tour.order[0] == start
    visited = tour.order[:-1] if end == start else tour.order
    assert sorted(visited) == list(range(n))
    if end is not None:
        assert tour.order[-1] == end
    assert tour.legs == list(itertools.pairwise(tour.order))


def random_instance(seed: int) -> tuple[np.ndarray, int, int]:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 10))
    return rng.uniform(1.0, 100.0, (n, n)), int(rng.integers(n)), int(rng.integers(n))


ENDS = ["closed", "fixed", "open"]


def pick_end(mode: str, start: int, other: int, n: int) -> int | None:
    if mode == "closed":
        return start
    if mode == "fixed":
        return other if other != start else (start + 1) % n
    return None


@pytest.mark.parametrize("mode", ENDS)
@pytest.mark.parametrize("seed", range(6))
def test_exact_solver_matches_brute_force(seed: int, mode: str) -> None:
    cost, start, other = random_instance(seed)
    n = cost.shape[0]
    end = pick_end(mode, start, other, n)
    optimum, _ = brute_force(cost, start, end)
    tour = solve_tour(cost, start, end, method="exact")
    visits_every_goal_once(tour, n, start, end)
    assert tour.optimal and tour.solver == "held-karp"
    assert tour.cost == pytest.approx(optimum, rel=1e-12)


@pytest.mark.parametrize("mode", ENDS)
@pytest.mark.parametrize("seed", range(6))
def test_ortools_with_precedence_trick_finds_the_optimum(seed: int, mode: str) -> None:
    cost, start, other = random_instance(seed)
    n = cost.shape[0]
    end = pick_end(mode, start, other, n)
    optimum, _ = brute_force(cost, start, end)
    tour = solve_tour(cost, start, end, method="ortools", time_limit_s=ORTOOLS_LIMIT_S)
    visits_every_goal_once(tour, n, start, end)
    assert not tour.optimal and tour.solver == "ortools-gls"
    assert tour.cost == pytest.approx(optimum, abs=1e-6)


@pytest.mark.parametrize("mode", ENDS)
def test_auto_uses_ortools_above_the_exact_limit(mode: str) -> None:
    n = EXACT_MAX_GOALS + 1
    cost = np.random.default_rng(7).uniform(1.0, 100.0, (n, n))
    end = pick_end(mode, 0, n - 1, n)
    tour = solve_tour(cost, 0, end, time_limit_s=0.2)
    exact = solve_tour(cost, 0, end, method="exact")
    visits_every_goal_once(tour, n, 0, end)
    assert tour.solver == "ortools-gls"
    # Found exactly in every trial so far; local search promises no more than near-optimal.
    assert tour.cost <= exact.cost * 1.01


def test_small_instances_are_solved_exactly_by_default() -> None:
    cost = np.random.default_rng(3).uniform(1.0, 100.0, (EXACT_MAX_GOALS, EXACT_MAX_GOALS))
    tour = solve_tour(cost, 0, None)
    assert tour.optimal and tour.solver == "held-karp"


@pytest.mark.parametrize("method", ["exact", "ortools"])
def test_asymmetry_is_respected(method: Method) -> None:
    # Around the ring forwards costs 1 per leg, backwards 100, any chord 50.
    n = 7
    cost = np.full((n, n), 50.0)
    for i in range(n):
        cost[i, (i + 1) % n] = 1.0
        cost[(i + 1) % n, i] = 100.0
    closed = solve_tour(cost, 0, 0, method=method, time_limit_s=ORTOOLS_LIMIT_S)
    assert closed.order == [*range(n), 0]
    assert closed.cost == pytest.approx(n)
    reverse = [0, *range(n - 1, 0, -1), 0]
    assert solve_tour(cost, 0, 0, keep_order=True).cost == pytest.approx(n)
    assert sum(cost[i, j] for i, j in itertools.pairwise(reverse)) == pytest.approx(100.0 * n)
    # Fixed start 3 and end 2: the only cheap path is 3, 4, …, 0, 1, 2.
    path = solve_tour(cost, 3, 2, method=method, time_limit_s=ORTOOLS_LIMIT_S)
    assert path.order == [3, 4, 5, 6, 0, 1, 2]
    assert path.cost == pytest.approx(n - 1)


def test_fixed_end_is_last_even_when_passing_it_is_cheaper() -> None:
    # 0 → 1 → 2 is cheap, but 1 is the end, so the tour must take 0 → 2 → 1.
    cost = np.array([[0.0, 1.0, 10.0], [1.0, 0.0, 1.0], [10.0, 20.0, 0.0]])
    tour = solve_tour(cost, 0, 1)
    assert tour.order == [0, 2, 1]
    assert tour.cost == pytest.approx(30.0)
    assert solve_tour(cost, 0, None).order == [0, 1, 2]


def test_dijkstra_paths_are_the_expected_node_sequences() -> None:
    # The direct arc 0 → 1 costs 10; 0 → 2 → 1 costs 7; 3 is reached through 1.
    arcs = {(0, 1): 10.0, (0, 2): 3.0, (2, 1): 4.0, (1, 3): 1.0, (2, 3): 9.0, (3, 0): 2.0}
    graph = roadmap(5, arcs)
    goal_graph = goal_connectivity(graph, [[0], [3], [4]])
    assert isinstance(goal_graph, GoalGraph) and goal_graph.n_goals == 3
    assert goal_graph.path(0, 1) == [0, 2, 1, 3]
    assert goal_graph.path(1, 0) == [3, 0]
    assert goal_graph.path(0, 0) == [0]
    assert goal_graph.path(0, 2) is None
    assert goal_graph.path(2, 0) is None
    expected = np.array([[0.0, 8.0, math.inf], [2.0, 0.0, math.inf], [math.inf] * 2 + [0.0]])
    np.testing.assert_array_equal(goal_graph.cost, expected)
    for i, j in [(0, 1), (1, 0)]:
        nodes = goal_graph.path(i, j)
        assert nodes is not None
        assert sum(arcs[a, b] for a, b in itertools.pairwise(nodes)) == goal_graph.cost[i, j]


def test_goal_with_several_headings_uses_the_cheapest_node() -> None:
    # Goal A is nodes {0, 1}, goal B nodes {5, 6}: one waypoint at two headings each.
    arcs = {
        (0, 2): 10.0,
        (2, 5): 10.0,  # A → B from 0, arriving at 5: 20
        (1, 3): 1.0,
        (3, 6): 2.0,  # from 1, arriving at 6: 3 (the cheapest)
        (1, 4): 1.0,
        (4, 5): 5.0,  # from 1, arriving at 5: 6
        (5, 2): 1.0,
        (2, 0): 1.0,  # B → A from 5, arriving at 0: 2 (the cheapest)
        (6, 4): 4.0,
        (4, 1): 4.0,  # from 6, arriving at 1: 8
    }
    goal_graph = goal_connectivity(roadmap(7, arcs), [[0, 1], [5, 6]])
    np.testing.assert_array_equal(goal_graph.cost, [[0.0, 3.0], [2.0, 0.0]])
    assert goal_graph.path(0, 1) == [1, 3, 6]
    assert goal_graph.path(1, 0) == [5, 2, 0]
    tour = solve_tour(goal_graph.cost, 0, 0)
    assert tour.order == [0, 1, 0]
    assert tour.cost == pytest.approx(5.0)
    # Arrives at B at heading node 6, turns on the spot, leaves from 5; back at A at node 0.
    assert tour_path(goal_graph, tour) == [1, 3, 6, 5, 2, 0]


def test_tour_path_removes_repeated_junction_nodes() -> None:
    arcs = {(0, 1): 1.0, (1, 2): 1.0, (2, 3): 1.0, (3, 0): 1.0}
    goal_graph = goal_connectivity(roadmap(4, arcs), [[0], [2], [3]])
    tour = solve_tour(goal_graph.cost, 0, 2)
    assert tour.order == [0, 1, 2]
    assert tour_path(goal_graph, tour) == [0, 1, 2, 3]
    closed = solve_tour(goal_graph.cost, 0, 0)
    assert tour_path(goal_graph, closed) == [0, 1, 2, 3, 0]
    single = solve_tour(goal_graph.cost[:1, :1], 0, None)
    assert tour_path(goal_graph, single) == [0]


def test_goal_connectivity_on_a_random_roadmap_matches_single_source_dijkstra() -> None:
    rng = np.random.default_rng(11)
    n_nodes = 300
    rows = np.repeat(np.arange(n_nodes), 6)
    cols = rng.integers(0, n_nodes, rows.size)
    keep = rows != cols
    graph = scipy.sparse.csr_matrix(
        (rng.uniform(1.0, 50.0, rows.size)[keep], (rows[keep], cols[keep])),
        shape=(n_nodes, n_nodes),
    )
    goals = [rng.choice(n_nodes, 3, replace=False).tolist() for _ in range(6)]
    goal_graph = goal_connectivity(graph, goals)
    distances = scipy.sparse.csgraph.dijkstra(graph, directed=True)
    dense = graph.toarray()
    for i, j in itertools.product(range(len(goals)), repeat=2):
        if i == j:
            continue
        assert goal_graph.cost[i, j] == pytest.approx(distances[np.ix_(goals[i], goals[j])].min())
        nodes = goal_graph.path(i, j)
        assert nodes is not None
        assert nodes[0] in goals[i] and nodes[-1] in goals[j]
        walked = sum(dense[a, b] for a, b in itertools.pairwise(nodes))
        assert walked == pytest.approx(goal_graph.cost[i, j])


@pytest.mark.parametrize("method", ["exact", "ortools"])
def test_unreachable_goal_is_named(method: Method) -> None:
    cost = np.random.default_rng(2).uniform(1.0, 10.0, (6, 6))
    cost[:, 3] = math.inf
    for end in (0, 5, None):
        with pytest.raises(TourInfeasible, match=r"goals \[3\] cannot be reached"):
            solve_tour(cost, 0, end, method=method, time_limit_s=ORTOOLS_LIMIT_S)


def test_goal_that_cannot_be_left_is_named() -> None:
    cost = np.random.default_rng(2).uniform(1.0, 10.0, (6, 6))
    cost[4, :] = math.inf
    for end in (0, 5):
        with pytest.raises(TourInfeasible, match=r"goals \[4\] cannot be left"):
            solve_tour(cost, 0, end)
    # An open tour simply ends there; with a second dead end it cannot.
    assert solve_tour(cost, 0, None).order[-1] == 4
    cost[2, :] = math.inf
    with pytest.raises(TourInfeasible, match=r"goals \[2, 4\] cannot be left"):
        solve_tour(cost, 0, None)


def test_goals_cut_off_from_the_start_are_named() -> None:
    # Goals {0, 1, 2} and {3, 4} are two islands: every goal has arcs in and out.
    n = 5
    cost = np.full((n, n), math.inf)
    for island in ([0, 1, 2], [3, 4]):
        for i, j in itertools.permutations(island, 2):
            cost[i, j] = 1.0
    with pytest.raises(TourInfeasible, match=r"goals \[3, 4\] cannot be reached from start"):
        solve_tour(cost, 0, None)


def test_unreachable_goal_in_the_roadmap_is_named() -> None:
    arcs = {(0, 1): 1.0, (1, 0): 1.0, (1, 2): 1.0, (2, 1): 1.0, (3, 1): 1.0}
    goal_graph = goal_connectivity(roadmap(4, arcs), [[0], [2], [3]])
    with pytest.raises(TourInfeasible, match=r"goals \[2\] cannot be reached"):
        solve_tour(goal_graph.cost, 0, 0)


@pytest.mark.parametrize("method", ["exact", "ortools"])
def test_no_hamiltonian_path_is_infeasible(method: Method) -> None:
    # Every goal can be entered and left, but 1 and 2 both lead only to the end 3.
    cost = np.full((4, 4), math.inf)
    for i, j in [(0, 1), (0, 2), (1, 3), (2, 3)]:
        cost[i, j] = 1.0
    with pytest.raises(TourInfeasible, match="no tour"):
        solve_tour(cost, 0, 3, method=method, time_limit_s=ORTOOLS_LIMIT_S)


def test_keep_order_visits_in_index_order_with_start_first_and_end_last() -> None:
    cost = np.arange(25, dtype=np.float64).reshape(5, 5) + 1.0
    tour = solve_tour(cost, 0, 4, keep_order=True)
    assert tour.order == [0, 1, 2, 3, 4]
    assert tour.cost == pytest.approx(cost[0, 1] + cost[1, 2] + cost[2, 3] + cost[3, 4])
    assert tour.solver == "keep-order" and not tour.optimal
    moved = solve_tour(cost, 2, 1, keep_order=True)
    assert moved.order == [2, 0, 3, 4, 1]
    closed = solve_tour(cost, 3, 3, keep_order=True)
    assert closed.order == [3, 0, 1, 2, 4, 3]
    assert closed.cost == pytest.approx(sum(cost[i, j] for i, j in closed.legs))
    assert solve_tour(cost, 1, None, keep_order=True).order == [1, 0, 2, 3, 4]
    cost[2, 3] = math.inf
    with pytest.raises(TourInfeasible, match=r"\(2, 3\)"):
        solve_tour(cost, 0, 4, keep_order=True)


def test_one_and_two_goals() -> None:
    one = solve_tour(np.zeros((1, 1)), 0, None)
    assert one.order == [0] and one.legs == [] and one.cost == 0.0
    assert solve_tour(np.zeros((1, 1)), 0, 0).order == [0, 0]
    two = np.array([[0.0, 3.0], [5.0, 0.0]])
    assert solve_tour(two, 1, 0).order == [1, 0]
    assert solve_tour(two, 1, None).cost == 5.0
    assert solve_tour(two, 0, 0).cost == 8.0


@pytest.mark.parametrize(
    ("cost", "start", "end", "message"),
    [
        (np.zeros((2, 3)), 0, None, "square"),
        (np.array([[0.0, -1.0], [1.0, 0.0]]), 0, None, "non-negative"),
        (np.array([[0.0, math.nan], [1.0, 0.0]]), 0, None, "NaN"),
        (np.zeros((3, 3)), 3, None, "start goal 3"),
        (np.zeros((3, 3)), 0, -1, "end goal -1"),
    ],
)
def test_malformed_tour_input_is_rejected(
    cost: np.ndarray, start: int, end: int | None, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        solve_tour(cost, start, end)


def test_bad_solver_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown method"):
        solve_tour(np.zeros((3, 3)), 0, None, method="simplex")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="time_limit_s"):
        solve_tour(np.zeros((3, 3)), 0, None, time_limit_s=0.0)
    with pytest.raises(ValueError, match="at most"):
        solve_tour(np.ones((20, 20)), 0, None, method="exact")


def test_malformed_roadmap_or_goals_are_rejected() -> None:
    graph = roadmap(3, {(0, 1): 1.0, (1, 2): 1.0})
    with pytest.raises(ValueError, match="no roadmap node"):
        goal_connectivity(graph, [[0], []])
    with pytest.raises(ValueError, match="outside the roadmap"):
        goal_connectivity(graph, [[0], [3]])
    with pytest.raises(ValueError, match="non-negative"):
        goal_connectivity(roadmap(2, {(0, 1): -1.0}), [[0], [1]])
    with pytest.raises(ValueError, match="square"):
        goal_connectivity(scipy.sparse.csr_matrix((2, 3)), [[0]])
