"""Goal connectivity graph and asymmetric TSP tour through the goals (paper §3.2, Alg. 2).

1. `goal_connectivity` queries the roadmap (an n × n directed sparse matrix of arc energies)
   with one multi-source Dijkstra per goal and returns a `GoalGraph`: the n_g × n_g matrix of
   minimum-energy costs between goals and, for every pair, the roadmap node path.
2. `solve_tour` orders the goals: an asymmetric TSP with a fixed start and a fixed, free or
   returning end.
3. `tour_path` joins the legs of a tour into one roadmap node sequence.

A goal is a *set* of roadmap nodes: the same waypoint at several headings. Reaching any of them
reaches the goal, and since the robot may turn on the spot at a goal, a leg may leave from any
of them. The path (i, j) therefore starts at whichever of goal i's nodes is cheapest for j, so
consecutive legs of a tour may arrive at a goal at one heading and leave it at another;
`tour_path` keeps both nodes (the turn on the spot).

Solvers: up to `EXACT_MAX_GOALS` goals an exact Held–Karp dynamic programme on the original
problem (provably optimal, and faster than the local search); above that OR-Tools routing
(PATH_CHEAPEST_ARC, then guided local search for `time_limit_s`) on the closed ATSP built with
the paper's precedence trick. Costs keep the unit of the matrix they came from (J here).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import scipy.sparse
from scipy.sparse.csgraph import breadth_first_order, dijkstra

from swagbot_hw.errors import SwagbotError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

EXACT_MAX_GOALS = 12
"""`method="auto"` solves up to this many goals exactly (Held–Karp, O(2^n · n²): ~10 ms at 12)."""

EXACT_LIMIT_GOALS = 16
"""`method="exact"` refuses more goals than this (2^15 · 16 table entries)."""

# Scaled integer costs for OR-Tools: the largest finite arc becomes this many units, so the
# rounding error of a tour is below 1e-9 of its largest arc and n · BIG still fits an int64.
_SCALE_UNITS = 1_000_000_000
_NO_PREDECESSOR = -9999  # scipy.sparse.csgraph's marker

Method = Literal["auto", "exact", "ortools"]


class TourInfeasible(SwagbotError, ValueError):  # noqa: N818 (the name the planner API uses)
    """No tour with finite cost visits every goal; the message names the goals at fault."""


@dataclass(frozen=True)
class GoalGraph:
    """Minimum-cost connections between goals through the roadmap.

    Attributes:
        cost: (n_g, n_g) minimum path cost from goal i to goal j (the roadmap's unit, J);
            inf where j cannot be reached from i, 0 on the diagonal.
        goal_nodes: each goal's roadmap nodes (one per heading).
        predecessors: (n_g, n) the multi-source Dijkstra predecessor row of each goal
            (-9999 at a source or an unreached node).
        arrival_node: (n_g, n_g) the node of goal j the path from goal i ends at; -1 where
            unreachable.
    """

    cost: FloatArray
    goal_nodes: tuple[tuple[int, ...], ...]
    predecessors: npt.NDArray[np.int32]
    arrival_node: IntArray

    @property
    def n_goals(self) -> int:
        return len(self.goal_nodes)

    def path(self, i: int, j: int) -> list[int] | None:
        """Roadmap nodes from one of goal i's nodes to one of goal j's, or None if unreachable.

        The first node is whichever of goal i's nodes is cheapest for j, so it may differ from
        the node the previous leg arrived at (a turn on the spot). `path(i, i)` is one node.
        """
        node = int(self.arrival_node[i, j])
        if node < 0:
            return None
        row = self.predecessors[i]
        nodes = [node]
        for _ in range(row.shape[0]):
            node = int(row[node])
            if node == _NO_PREDECESSOR:
                break
            nodes.append(node)
        nodes.reverse()
        return nodes


@dataclass(frozen=True)
class Tour:
    """An ordering of the goals.

    Attributes:
        order: goal indices as visited; a closed tour ends with its start again.
        cost: the sum of the legs' costs (the cost matrix's unit, J).
        legs: consecutive (from, to) goal pairs of `order`.
        optimal: True where the order is proven the cheapest of all orders (exact solver, or
            too few goals to choose); False for local search and for `keep_order`.
        solver: "held-karp", "ortools-gls", "keep-order" or "trivial".
        solve_time_s: wall time spent in `solve_tour`.
    """

    order: list[int]
    cost: float
    legs: list[tuple[int, int]]
    optimal: bool
    solver: str
    solve_time_s: float = 0.0


def goal_connectivity(
    graph: scipy.sparse.csr_matrix | scipy.sparse.csr_array,
    goal_nodes: Sequence[Sequence[int]],
) -> GoalGraph:
    """Minimum-cost paths between every ordered pair of goals (Alg. 2).

    One multi-source Dijkstra per goal, from all of its nodes at once; the cost to goal j is
    the minimum over goal j's nodes.

    Args:
        graph: n × n directed roadmap, graph[a, b] the non-negative cost (J) of arc a → b. A
            missing entry means no arc; an explicitly stored zero is a zero-cost arc.
        goal_nodes: for each goal, its roadmap node indices (at least one).

    Raises:
        ValueError: a non-square graph, a negative or NaN weight, an empty goal or a node index
            outside the graph.
    """
    if graph.ndim != 2 or graph.shape[0] != graph.shape[1]:
        raise ValueError(f"roadmap must be a square matrix, got shape {graph.shape}")
    n_nodes = graph.shape[0]
    weights = np.asarray(graph.data)
    if weights.size and not (weights >= 0).all():
        raise ValueError("roadmap arc costs must be non-negative and not NaN")
    goals = tuple(tuple(int(node) for node in nodes) for nodes in goal_nodes)
    for index, nodes in enumerate(goals):
        if not nodes:
            raise ValueError(f"goal {index} has no roadmap node")
        outside = [node for node in nodes if not 0 <= node < n_nodes]
        if outside:
            raise ValueError(f"goal {index}: nodes {outside} outside the roadmap of {n_nodes}")

    n_goals = len(goals)
    cost = np.full((n_goals, n_goals), np.inf)
    arrival = np.full((n_goals, n_goals), -1, dtype=np.int64)
    predecessors = np.full((n_goals, n_nodes), _NO_PREDECESSOR, dtype=np.int32)
    goal_arrays = [np.asarray(nodes, dtype=np.int64) for nodes in goals]
    for i, sources in enumerate(goal_arrays):
        distance, predecessors[i], _ = dijkstra(
            graph, directed=True, indices=sources, min_only=True, return_predecessors=True
        )
        for j, targets in enumerate(goal_arrays):
            best = int(np.argmin(distance[targets]))
            if np.isfinite(distance[targets[best]]):
                cost[i, j] = distance[targets[best]]
                arrival[i, j] = targets[best]
        cost[i, i] = 0.0
    return GoalGraph(cost, goals, predecessors, arrival)


def solve_tour(
    cost: npt.ArrayLike,
    start: int,
    end: int | None,
    *,
    keep_order: bool = False,
    time_limit_s: float = 1.0,
    method: Method = "auto",
) -> Tour:
    """Visit every goal exactly once, from `start` to `end`, at minimum total cost.

    Args:
        cost: (n, n) arc costs, cost[i, j] from goal i to goal j (non-negative, inf for no
            connection); the diagonal is ignored.
        start: the first goal.
        end: the last goal; `start` for a closed tour back to the start; None for an open tour
            ending at whichever goal is cheapest.
        keep_order: visit the goals in index order (start moved first, end moved last)
            instead of optimising; the tour just gets its cost.
        time_limit_s: OR-Tools' guided local search runs for this long (it only stops at the
            limit), so it bounds the solve time above `EXACT_MAX_GOALS` goals.
        method: "auto" (exact up to `EXACT_MAX_GOALS` goals, else OR-Tools), "exact" or
            "ortools".

    Raises:
        TourInfeasible: a goal cannot be reached or left with finite cost, or no finite tour
            was found.
        ValueError: a malformed matrix or goal index, or too many goals for "exact".
    """
    t0_s = time.perf_counter()
    c = np.array(cost, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] == 0:
        raise ValueError(f"cost must be a non-empty square matrix, got shape {c.shape}")
    n = c.shape[0]
    np.fill_diagonal(c, 0.0)
    if not (c >= 0).all():
        raise ValueError("tour costs must be non-negative and not NaN")
    for name, goal in (("start", start), ("end", end)):
        if goal is not None and not 0 <= goal < n:
            raise ValueError(f"{name} goal {goal} outside 0..{n - 1}")
    if time_limit_s <= 0:
        raise ValueError(f"time_limit_s must be positive, got {time_limit_s}")
    if method not in ("auto", "exact", "ortools"):
        raise ValueError(f"unknown method {method!r}")

    if keep_order:
        middle = [goal for goal in range(n) if goal not in (start, end)]
        order = [start, *middle] + ([] if end is None else [end])
        return _finish(c, order, optimal=False, solver="keep-order", t0_s=t0_s)

    _check_reachable(c, start, end)
    if n == 1 or (n == 2 and end != start):
        order = list(range(n)) if start == 0 else [1, 0]
        if end == start:
            order.append(start)
        return _finish(c, order, optimal=True, solver="trivial", t0_s=t0_s)

    if method == "exact" or (method == "auto" and n <= EXACT_MAX_GOALS):
        if n > EXACT_LIMIT_GOALS:
            raise ValueError(f"exact solver handles at most {EXACT_LIMIT_GOALS} goals, got {n}")
        order = _held_karp(c, start, end)
        return _finish(c, order, optimal=True, solver="held-karp", t0_s=t0_s)
    order = _ortools_tour(c, start, end, time_limit_s)
    return _finish(c, order, optimal=False, solver="ortools-gls", t0_s=t0_s)


def tour_path(goal_graph: GoalGraph, tour: Tour) -> list[int]:
    """The roadmap node sequence of a whole tour: its legs' paths joined.

    A junction node shared by two legs appears once. Where the next leg leaves the goal from
    another of its nodes (another heading), both nodes stay: the robot turns on the spot.

    Raises:
        TourInfeasible: a leg has no roadmap path (the tour was solved on other costs).
    """
    if not tour.legs:
        return [goal_graph.goal_nodes[tour.order[0]][0]]
    nodes: list[int] = []
    for i, j in tour.legs:
        leg = goal_graph.path(i, j)
        if leg is None:
            raise TourInfeasible(f"no roadmap path from goal {i} to goal {j}")
        if nodes and nodes[-1] == leg[0]:
            leg = leg[1:]
        nodes.extend(leg)
    return nodes


def _finish(c: FloatArray, order: list[int], *, optimal: bool, solver: str, t0_s: float) -> Tour:
    legs = list(itertools.pairwise(order))
    blocked = [(i, j) for i, j in legs if not math.isfinite(c[i, j])]
    if blocked:
        raise TourInfeasible(f"the tour uses legs with no connection (from, to): {blocked}")
    total = float(sum(c[i, j] for i, j in legs))
    return Tour(order, total, legs, optimal, solver, time.perf_counter() - t0_s)


def _check_reachable(c: FloatArray, start: int, end: int | None) -> None:
    """Raise naming the goals no finite tour can reach or leave (a necessary condition only).

    A path (end ≠ start) never enters its start nor leaves its end, so those arcs do not count.
    Reached: a finite path from the start (not through the end). Left: a finite arc out; and,
    with a fixed end, a finite path on to the end (not through the start). In an open tour a
    goal with no way out can still be the last one, but only one goal can be last.
    """
    n = c.shape[0]
    if n == 1:
        return
    arcs = np.isfinite(c)
    np.fill_diagonal(arcs, False)
    must_enter = np.ones(n, dtype=bool)
    must_leave = np.ones(n, dtype=bool)
    if end != start:
        arcs[:, start] = must_enter[start] = False
        if end is not None:
            arcs[end, :] = must_leave[end] = False

    problems = []
    no_way_in = np.flatnonzero(must_enter & ~arcs.any(axis=0)).tolist()
    no_way_out = np.flatnonzero(must_leave & ~arcs.any(axis=1)).tolist()
    if end is None and start not in no_way_out and len(no_way_out) == 1:
        no_way_out = []  # that goal is simply the last one
    if no_way_in:
        problems.append(f"goals {no_way_in} cannot be reached (no finite arc in)")
    if no_way_out:
        problems.append(f"goals {no_way_out} cannot be left (no finite arc out)")
    if not problems:
        graph = scipy.sparse.csr_matrix(arcs)
        reached = np.zeros(n, dtype=bool)
        reached[breadth_first_order(graph, start, return_predecessors=False)] = True
        if not reached.all():
            unreached = np.flatnonzero(~reached).tolist()
            problems.append(f"goals {unreached} cannot be reached from start goal {start}")
        if end is not None:
            reaching = np.zeros(n, dtype=bool)
            backwards = graph.T.tocsr()
            reaching[breadth_first_order(backwards, end, return_predecessors=False)] = True
            if not reaching.all():
                stuck = np.flatnonzero(~reaching).tolist()
                problems.append(f"goals {stuck} cannot be left towards end goal {end}")
    if problems:
        raise TourInfeasible("; ".join(problems))


def _held_karp(c: FloatArray, start: int, end: int | None) -> list[int]:
    """Exact minimum-cost order by dynamic programming over subsets of the non-start goals.

    best[mask, k]: the cheapest path from the start through exactly the goals in `mask`,
    ending at goal `others[k]`. Layers of equal popcount are filled at once.
    """
    n = c.shape[0]
    others = [goal for goal in range(n) if goal != start]
    m = len(others)
    sub = c[np.ix_(others, others)].copy()
    if end is not None and end != start:
        # Nothing leaves the end before the last leg, so the end can only be last.
        sub[others.index(end), :] = np.inf
    n_masks = 1 << m
    best = np.full((n_masks, m), np.inf)
    parent = np.full((n_masks, m), -1, dtype=np.int64)
    bits = 1 << np.arange(m)
    best[bits, np.arange(m)] = c[start, others]
    masks = np.arange(n_masks)
    popcount = np.zeros(n_masks, dtype=np.int64)
    for k in range(m):
        popcount += (masks >> k) & 1
    for size in range(2, m + 1):
        layer = masks[popcount == size]
        for k in range(m):
            rows = layer[(layer & bits[k]) != 0]
            via = best[rows ^ bits[k]] + sub[:, k]
            parent[rows, k] = np.argmin(via, axis=1)
            best[rows, k] = via[np.arange(rows.size), parent[rows, k]]

    full = n_masks - 1
    if end is None:
        closing = best[full]
    elif end == start:
        closing = best[full] + c[others, start]
    else:
        closing = np.full(m, np.inf)
        closing[others.index(end)] = best[full, others.index(end)]
    k = int(np.argmin(closing))
    if not math.isfinite(closing[k]):
        raise TourInfeasible(f"no tour with finite cost visits all {n} goals")
    reverse = []
    mask = full
    while k >= 0:
        reverse.append(others[k])
        mask, k = mask ^ bits[k], int(parent[mask, k])
    order = [start, *reversed(reverse)]
    if end == start:
        order.append(start)
    return order


def _ortools_tour(c: FloatArray, start: int, end: int | None, time_limit_s: float) -> list[int]:
    """Closed ATSP through OR-Tools routing, with the paper's precedence trick for start ≠ end.

    Open tour: a dummy goal is appended as the end, 0 from every goal, and the trick applied
    to it; dropping it leaves a path that ends wherever is cheapest.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n = c.shape[0]
    if end is None:
        augmented = np.full((n + 1, n + 1), np.inf)
        augmented[:n, :n] = c
        augmented[:n, n] = 0.0
        last = n
    else:
        augmented = c.copy()
        last = end
    if last != start:
        others = np.arange(augmented.shape[0]) != last
        augmented[others, start] = np.inf
        augmented[last, :] = np.inf
        augmented[last, start] = 0.0
    np.fill_diagonal(augmented, 0.0)
    m = augmented.shape[0]

    finite = np.isfinite(augmented)
    largest = float(augmented[finite].max())
    scale = _SCALE_UNITS / largest if largest > 0 else 1.0
    big = m * _SCALE_UNITS + 1  # dearer than any tour of finite arcs
    scaled = np.where(finite, np.rint(augmented * scale), big).astype(np.int64)

    manager = pywrapcp.RoutingIndexManager(m, 1, start)
    routing = pywrapcp.RoutingModel(manager)
    # The matrix is indexed by node, not by OR-Tools' internal variable index.
    transit = routing.RegisterTransitMatrix(scaled.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    parameters = pywrapcp.DefaultRoutingSearchParameters()
    parameters.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    parameters.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    parameters.time_limit.FromNanoseconds(int(time_limit_s * 1e9))
    solution = routing.SolveWithParameters(parameters)
    if solution is None:
        raise TourInfeasible(f"OR-Tools found no tour through all {n} goals")

    cycle = [start]
    index = solution.Value(routing.NextVar(routing.Start(0)))
    while not routing.IsEnd(index):
        cycle.append(manager.IndexToNode(index))
        index = solution.Value(routing.NextVar(index))
    cycle.append(start)
    if not all(finite[a, b] for a, b in itertools.pairwise(cycle)):
        raise TourInfeasible(
            f"no tour with finite cost through all {n} goals found in {time_limit_s} s"
        )
    if last == start:
        return cycle
    path = cycle[:-1]  # drop the zero-cost end → start arc
    return path[:-1] if end is None else path
