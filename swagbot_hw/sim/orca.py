"""ORCA, optimal reciprocal collision avoidance (van den Berg et al. 2011), for a whole crowd
at once with numpy, with the paper's change (§4.2): the neighbour distance is measured between
edges, not centres, so that bodies of different radii (robot 1.5 m, agents 0.5 m) interact at
the same clearance.

Per agent: one half-plane of permitted velocities per neighbour, cut from the velocity obstacle
truncated at the time horizon, with half of the avoidance (responsibility 1/2) when the
neighbour also runs ORCA and all of it (1) when it does not (the robot, posts). Then the
velocity closest to the preferred one inside the max-speed disc and every half-plane (RVO2's
`linearProgram2`), or, when the half-planes leave nothing, the velocity that violates the
worst of them least (`linearProgram3`). Static posts are hard constraints there, as RVO2's
obstacles are: they are never relaxed.

The neighbour search and the half-planes are built for every (agent, neighbour) slot in one go;
the incremental linear programs run in lockstep over the agents: line `i` of every agent is
handled by one set of array operations, so the Python loop runs over the (few) neighbour slots,
never over the agents.

Reference: RVO2 library, `src/Agent.cpp` (`computeNewVelocity`, `linearProgram1..3`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

# RVO2's RVO_EPSILON: below this, two lines count as parallel.
PARALLEL_EPSILON = 1e-5
# Above this many agents a k-d tree finds the neighbours; below, the full distance matrix is
# cheaper than building a tree (measured: the tree wins clearly at 200 agents, loses at 50).
DENSE_SEARCH_MAX_AGENTS = 100
# Agents share the avoidance with neighbours that run ORCA too (the "reciprocal" in ORCA).
RECIPROCAL_RESPONSIBILITY = 0.5
# Bodies that do not avoid (robot, posts) leave all of it to the agent.
PASSIVE_RESPONSIBILITY = 1.0


@dataclass(frozen=True)
class OrcaParameters:
    """ORCA settings shared by every agent of a crowd.

    Attributes:
        time_horizon_s: How far ahead collisions are avoided (the velocity obstacle is truncated
            at this time). Longer: earlier, gentler and more conservative avoidance. Default 5 s,
            as the RVO2 crowds of CrowdNav (where the paper's SARL planner comes from); > 0.
        neighbour_distance_m: Bodies whose edges (centre distance minus both radii) are closer
            than this are neighbours (§4.2: 1.5 m, edge to edge); > 0.
        max_neighbours_count: At most this many of the nearest agents are avoided (RVO2's
            `maxNeighbors`, default 10); the robot and posts within range always are; ≥ 1.
        safety_margin_m: Added to every pair's combined radius in the velocity obstacles (not
            to the neighbour rule). In dense crowds some agents' half-planes leave no velocity
            within their max speed; the least-violating one then lets pairs overlap by up to
            ~4 cm (measured, 40 agents in 20 × 20 m); this skin absorbs that. Default 0.05 m;
            0 is plain ORCA; ≥ 0.
    """

    time_horizon_s: float = 5.0
    neighbour_distance_m: float = 1.5
    max_neighbours_count: int = 10
    safety_margin_m: float = 0.05

    def __post_init__(self) -> None:
        if not self.safety_margin_m >= 0.0:
            raise ValueError(f"safety_margin_m must be ≥ 0, got {self.safety_margin_m!r}")
        if not self.time_horizon_s > 0.0:
            raise ValueError(f"time_horizon_s must be > 0, got {self.time_horizon_s!r}")
        if not self.neighbour_distance_m > 0.0:
            raise ValueError(f"neighbour_distance_m must be > 0, got {self.neighbour_distance_m!r}")
        if self.max_neighbours_count < 1:
            raise ValueError(f"max_neighbours_count must be ≥ 1, got {self.max_neighbours_count!r}")


@dataclass(frozen=True)
class PassiveBodies:
    """Discs that the agents avoid but that do not avoid the agents (the robot, posts).

    Attributes:
        positions_m: (M, 2) centres.
        velocities_mps: (M, 2) velocities (zeros for static posts).
        radii_m: (M,) radii.
    """

    positions_m: FloatArray
    velocities_mps: FloatArray
    radii_m: FloatArray

    @classmethod
    def static(cls, positions_m: FloatArray, radii_m: FloatArray) -> PassiveBodies:
        """Motionless discs (posts, trees)."""
        positions = np.asarray(positions_m, dtype=np.float64).reshape(-1, 2)
        return cls(positions, np.zeros_like(positions), np.asarray(radii_m, dtype=np.float64))

    @classmethod
    def empty(cls) -> PassiveBodies:
        """No bodies."""
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))

    @property
    def count(self) -> int:
        """Number of bodies."""
        return int(self.radii_m.shape[0])


@dataclass(frozen=True)
class OrcaResult:
    """The new velocities of one ORCA step.

    Attributes:
        velocities_mps: (N, 2) new velocity of each agent, within its max speed.
        infeasible: (N,) True where the half-planes left no velocity and the least-violating one
            (`linearProgram3`) was taken instead: a collision may follow for those agents.
        neighbour_counts: (N,) number of half-planes each agent honoured (agents, robot, posts).
    """

    velocities_mps: FloatArray
    infeasible: BoolArray
    neighbour_counts: NDArray[np.int_]

    @property
    def ok(self) -> bool:
        """True when every agent found a velocity inside all of its half-planes."""
        return not bool(self.infeasible.any())


@dataclass(frozen=True)
class _Lines:
    """Half-planes per agent, padded to a common count: the permitted side of line `k` of agent
    `n` is left of `directions[n, k]` through `points[n, k]`; slots with `valid` False are
    padding. Slots below `hard_count` are posts, never relaxed by `linearProgram3`."""

    points: FloatArray  # (N, L, 2)
    directions: FloatArray  # (N, L, 2), unit
    valid: BoolArray  # (N, L)
    hard_count: int


def orca_velocities(
    positions_m: FloatArray,
    velocities_mps: FloatArray,
    radii_m: FloatArray,
    preferred_mps: FloatArray,
    max_speeds_mps: FloatArray,
    params: OrcaParameters,
    dt_s: float,
    *,
    passive: PassiveBodies | None = None,
    obstacles: PassiveBodies | None = None,
) -> OrcaResult:
    """One ORCA step for N agents: the collision-free velocity nearest each preferred one.

    Args:
        positions_m: (N, 2) agent centres.
        velocities_mps: (N, 2) current agent velocities (what the neighbours assume).
        radii_m: (N,) agent radii.
        preferred_mps: (N, 2) preferred velocities (towards the goals).
        max_speeds_mps: (N,) speed limits; the result never exceeds them.
        params: ORCA settings.
        dt_s: simulation step; agents already overlapping are pushed apart within it.
        passive: moving bodies the agents avoid with full responsibility (the visible robot);
            soft constraints, relaxed with the others when infeasible.
        obstacles: static bodies (posts), avoided with full responsibility as hard constraints.

    Returns:
        The new velocities, which agents fell back to the least-violating velocity, and the
        number of neighbours honoured.

    Raises:
        ValueError: when `dt_s` is not positive or the array shapes disagree.
    """
    positions = np.asarray(positions_m, dtype=np.float64)
    velocities = np.asarray(velocities_mps, dtype=np.float64)
    radii = np.asarray(radii_m, dtype=np.float64)
    preferred = np.asarray(preferred_mps, dtype=np.float64)
    max_speeds = np.asarray(max_speeds_mps, dtype=np.float64)
    count = radii.shape[0]
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    for name, array, shape in (
        ("positions_m", positions, (count, 2)),
        ("velocities_mps", velocities, (count, 2)),
        ("preferred_mps", preferred, (count, 2)),
        ("max_speeds_mps", max_speeds, (count,)),
    ):
        if array.shape != shape:
            raise ValueError(f"{name} has shape {array.shape}, expected {shape}")

    lines = orca_lines(positions, velocities, radii, params, dt_s, passive, obstacles)
    result, failed_line = _linear_program2(
        lines.points, lines.directions, lines.valid, max_speeds, preferred, direction_opt=False
    )
    infeasible = failed_line < lines.valid.shape[1]
    if infeasible.any():
        rows = np.flatnonzero(infeasible)
        result[rows] = _linear_program3(
            lines.points[rows],
            lines.directions[rows],
            lines.valid[rows],
            lines.hard_count,
            failed_line[rows],
            max_speeds[rows],
            result[rows],
        )
    # The programs keep |v| ≤ max speed up to rounding; the cap makes "never faster" exact.
    speeds = np.hypot(result[:, 0], result[:, 1])
    over = speeds > max_speeds
    result[over] *= (max_speeds[over] / speeds[over])[:, None]
    return OrcaResult(result, infeasible, lines.valid.sum(axis=1))


def orca_lines(
    positions_m: FloatArray,
    velocities_mps: FloatArray,
    radii_m: FloatArray,
    params: OrcaParameters,
    dt_s: float,
    passive: PassiveBodies | None = None,
    obstacles: PassiveBodies | None = None,
) -> _Lines:
    """Every agent's ORCA half-planes: posts first (hard), then passive bodies, then agents
    nearest first (RVO2's order: obstacles, then neighbours by distance)."""
    blocks: list[tuple[FloatArray, FloatArray, BoolArray]] = []
    hard_count = 0
    for bodies, hard in ((obstacles, True), (passive, False)):
        if bodies is None or bodies.count == 0:
            continue
        edge_m = _edge_distances(positions_m, radii_m, bodies.positions_m, bodies.radii_m)
        slots, valid = _nearest_slots(edge_m, params.neighbour_distance_m, limit=None)
        if slots.shape[1] == 0:
            continue
        points, directions = _half_planes(
            bodies.positions_m[slots] - positions_m[:, None, :],
            velocities_mps[:, None, :] - bodies.velocities_mps[slots],
            radii_m[:, None] + bodies.radii_m[slots] + params.safety_margin_m,
            velocities_mps,
            PASSIVE_RESPONSIBILITY,
            params.time_horizon_s,
            dt_s,
        )
        blocks.append((points, directions, valid))
        if hard:
            hard_count = slots.shape[1]

    slots, valid = _agent_neighbour_slots(
        positions_m, radii_m, params.neighbour_distance_m, params.max_neighbours_count
    )
    if slots.shape[1] > 0:
        points, directions = _half_planes(
            positions_m[slots] - positions_m[:, None, :],
            velocities_mps[:, None, :] - velocities_mps[slots],
            radii_m[:, None] + radii_m[slots] + params.safety_margin_m,
            velocities_mps,
            RECIPROCAL_RESPONSIBILITY,
            params.time_horizon_s,
            dt_s,
        )
        blocks.append((points, directions, valid))

    count = positions_m.shape[0]
    if not blocks:
        return _Lines(
            np.zeros((count, 0, 2)), np.zeros((count, 0, 2)), np.zeros((count, 0), bool), 0
        )
    all_valid = np.concatenate([block[2] for block in blocks], axis=1)
    # Padding must be harmless even where a mask is forgotten: a line through the origin.
    all_points = np.where(all_valid[..., None], np.concatenate([b[0] for b in blocks], axis=1), 0.0)
    all_directions = np.where(
        all_valid[..., None], np.concatenate([b[1] for b in blocks], axis=1), [1.0, 0.0]
    )
    return _Lines(all_points, all_directions, all_valid, hard_count)


def edge_distances_m(positions_m: FloatArray, radii_m: FloatArray) -> FloatArray:
    """(N, N) distances between agent edges (centre distance minus both radii; negative when
    they overlap), with +inf on the diagonal."""
    edge = _edge_distances(positions_m, radii_m, positions_m, radii_m)
    np.fill_diagonal(edge, np.inf)
    return edge


def _edge_distances(
    positions_m: FloatArray, radii_m: FloatArray, others_m: FloatArray, other_radii_m: FloatArray
) -> FloatArray:
    offsets = others_m[None, :, :] - positions_m[:, None, :]
    centre = np.hypot(offsets[..., 0], offsets[..., 1])
    result: FloatArray = centre - radii_m[:, None] - other_radii_m[None, :]
    return result


def _agent_neighbour_slots(
    positions_m: FloatArray, radii_m: FloatArray, neighbour_distance_m: float, limit: int
) -> tuple[IntArray, BoolArray]:
    """Each agent's nearest agents by edge distance, within the neighbour distance."""
    count = positions_m.shape[0]
    if count <= DENSE_SEARCH_MAX_AGENTS:
        return _nearest_slots(edge_distances_m(positions_m, radii_m), neighbour_distance_m, limit)
    # Centres of neighbours are at most this far apart; the tree finds those pairs only.
    reach_m = neighbour_distance_m + 2.0 * float(radii_m.max())
    pairs = cKDTree(positions_m).query_pairs(reach_m, output_type="ndarray")
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]])
    offsets = positions_m[cols] - positions_m[rows]
    edge = np.hypot(offsets[:, 0], offsets[:, 1]) - radii_m[rows] - radii_m[cols]
    near = edge < neighbour_distance_m
    rows, cols, edge = rows[near], cols[near], edge[near]
    order = np.lexsort((edge, rows))
    rows, cols = rows[order], cols[order]
    # Rank of each pair among its row's pairs (rows are sorted, nearest first within a row).
    first = np.searchsorted(rows, rows, side="left")
    rank = np.arange(rows.shape[0]) - first
    keep = rank < limit
    width = int(rank[keep].max()) + 1 if keep.any() else 0
    slots = np.zeros((count, width), dtype=np.intp)
    valid = np.zeros((count, width), dtype=bool)
    slots[rows[keep], rank[keep]] = cols[keep]
    valid[rows[keep], rank[keep]] = True
    return slots, valid


def _nearest_slots(
    edge_m: FloatArray, neighbour_distance_m: float, limit: int | None
) -> tuple[IntArray, BoolArray]:
    """Column indices of each row's nearest entries under the neighbour distance, nearest
    first, padded (valid False) to the longest row; at most `limit` per row."""
    masked = np.where(edge_m < neighbour_distance_m, edge_m, np.inf)
    width = int(np.isfinite(masked).sum(axis=1).max()) if masked.size else 0
    if limit is not None:
        width = min(width, limit)
    if width == 0:
        return np.zeros((edge_m.shape[0], 0), dtype=np.intp), np.zeros((edge_m.shape[0], 0), bool)
    if width < masked.shape[1]:
        slots = np.argpartition(masked, width - 1, axis=1)[:, :width]
    else:
        slots = np.broadcast_to(np.arange(masked.shape[1]), masked.shape).copy()
    distances = np.take_along_axis(masked, slots, axis=1)
    order = np.argsort(distances, axis=1, kind="stable")
    slots = np.take_along_axis(slots, order, axis=1)
    valid = np.isfinite(np.take_along_axis(distances, order, axis=1))
    return slots, valid


def _half_planes(
    relative_positions_m: FloatArray,
    relative_velocities_mps: FloatArray,
    combined_radii_m: FloatArray,
    velocities_mps: FloatArray,
    responsibility: FloatArray | float,
    time_horizon_s: float,
    dt_s: float,
) -> tuple[FloatArray, FloatArray]:
    """ORCA half-planes (points, unit directions) for (N, S) agent–neighbour slots.

    `u` is the smallest change of the relative velocity that leaves the truncated velocity
    obstacle; the agent takes `responsibility` of it. Overlapping pairs use a cut-off at one
    step instead of the horizon, so that they separate within the step (RVO2)."""
    p = relative_positions_m
    v = relative_velocities_mps
    radius = combined_radii_m
    distance_sq = _dot(p, p)
    colliding = distance_sq <= radius**2
    inverse_time_s = np.where(colliding, 1.0 / dt_s, 1.0 / time_horizon_s)

    # w: from the cut-off circle's centre to the relative velocity.
    w = v - inverse_time_s[..., None] * p
    w_length_sq = _dot(w, w)
    w_dot_p = _dot(w, p)
    on_cutoff = colliding | ((w_dot_p < 0.0) & (w_dot_p**2 > radius**2 * w_length_sq))
    w_length = np.sqrt(w_length_sq)
    # A zero w (relative velocity exactly at the circle's centre) has no direction; any will do.
    unit_w = np.where(
        (w_length > 0.0)[..., None], w / np.maximum(w_length, 1e-300)[..., None], [1.0, 0.0]
    )
    cutoff_direction = np.stack([unit_w[..., 1], -unit_w[..., 0]], axis=-1)
    cutoff_u = (radius * inverse_time_s - w_length)[..., None] * unit_w

    # Legs of the cone: tangents from the origin to the combined-radius disc.
    leg = np.sqrt(np.maximum(distance_sq - radius**2, 0.0))
    safe_distance_sq = np.where(colliding, 1.0, distance_sq)
    px, py = p[..., 0], p[..., 1]
    left_leg = np.stack([px * leg - py * radius, px * radius + py * leg], axis=-1)
    right_leg = -np.stack([px * leg + py * radius, -px * radius + py * leg], axis=-1)
    on_left = _det(p, w) > 0.0
    leg_direction = np.where(on_left[..., None], left_leg, right_leg) / safe_distance_sq[..., None]
    leg_u = _dot(v, leg_direction)[..., None] * leg_direction - v

    direction = np.where(on_cutoff[..., None], cutoff_direction, leg_direction)
    u = np.where(on_cutoff[..., None], cutoff_u, leg_u)
    points: FloatArray = velocities_mps[:, None, :] + np.asarray(responsibility)[..., None] * u
    return points, direction


def _linear_program1(
    points: FloatArray,
    directions: FloatArray,
    valid: BoolArray,
    line: int,
    radii_mps: FloatArray,
    optimal_mps: FloatArray,
    direction_opt: bool,
) -> tuple[BoolArray, FloatArray]:
    """The best point on line `line` inside the disc and lines `0..line-1` (RVO2's
    `linearProgram1`), for every row at once; ok False where that segment is empty."""
    point = points[:, line]
    direction = directions[:, line]
    along = _dot(point, direction)
    discriminant = along**2 + radii_mps**2 - _dot(point, point)
    ok = discriminant >= 0.0
    root = np.sqrt(np.maximum(discriminant, 0.0))
    t_left = -along - root
    t_right = -along + root
    if line > 0:
        previous_directions = directions[:, :line]
        previous_valid = valid[:, :line]
        denominator = _det(direction[:, None, :], previous_directions)
        numerator = _det(previous_directions, point[:, None, :] - points[:, :line])
        parallel = np.abs(denominator) <= PARALLEL_EPSILON
        # A parallel line facing away leaves nothing on this one.
        ok &= ~(previous_valid & parallel & (numerator < 0.0)).any(axis=1)
        t = numerator / np.where(parallel, 1.0, denominator)
        bounding = previous_valid & ~parallel
        t_right = np.minimum(t_right, np.where(bounding & (denominator >= 0.0), t, np.inf).min(1))
        t_left = np.maximum(t_left, np.where(bounding & (denominator < 0.0), t, -np.inf).max(1))
        ok &= t_left <= t_right
    if direction_opt:
        t_best = np.where(_dot(optimal_mps, direction) > 0.0, t_right, t_left)
    else:
        t_best = np.minimum(np.maximum(_dot(direction, optimal_mps - point), t_left), t_right)
    result: FloatArray = point + t_best[:, None] * direction
    return ok, result


def _linear_program2(
    points: FloatArray,
    directions: FloatArray,
    valid: BoolArray,
    radii_mps: FloatArray,
    optimal_mps: FloatArray,
    direction_opt: bool,
) -> tuple[FloatArray, IntArray]:
    """The velocity nearest `optimal_mps` (or furthest along it, `direction_opt`) inside the
    disc and every valid line (RVO2's `linearProgram2`), incremental over the lines.

    Returns the velocities and, per row, the index of the line that made the program
    infeasible (the line count where it is feasible); a failed row keeps the result it had
    before that line, as RVO2 does, for `linearProgram3` to start from.

    RVO2 adds the lines in a fixed order (nearest neighbour first); Seidel's randomised order
    only bounds the expected work, and the optimum of a feasible program is unique, so the
    order changes neither result nor, in lockstep, the number of passes."""
    rows_count, lines_count = valid.shape
    if direction_opt:
        result = optimal_mps * radii_mps[:, None]
    else:
        speed = np.hypot(optimal_mps[:, 0], optimal_mps[:, 1])
        scale = np.where(speed > radii_mps, radii_mps / np.maximum(speed, 1e-300), 1.0)
        result = optimal_mps * scale[:, None]
    failed_line = np.full(rows_count, lines_count, dtype=np.intp)
    active = np.ones(rows_count, dtype=bool)
    for line in range(lines_count):
        violated = (
            active & valid[:, line] & (_det(directions[:, line], points[:, line] - result) > 0.0)
        )
        if not violated.any():
            continue
        rows = np.flatnonzero(violated)
        # Only lines 0..line matter to linearProgram1: copy no more of them.
        ok, new = _linear_program1(
            points[rows, : line + 1],
            directions[rows, : line + 1],
            valid[rows, : line + 1],
            line,
            radii_mps[rows],
            optimal_mps[rows],
            direction_opt,
        )
        result[rows[ok]] = new[ok]
        failed = rows[~ok]
        failed_line[failed] = line
        active[failed] = False
    return result, failed_line


def _linear_program3(
    points: FloatArray,
    directions: FloatArray,
    valid: BoolArray,
    hard_count: int,
    begin_lines: IntArray,
    radii_mps: FloatArray,
    result_mps: FloatArray,
) -> FloatArray:
    """The velocity inside the disc and the hard lines that minimises the largest violation of
    the soft lines (RVO2's `linearProgram3`: a 3-D program solved as 2-D programs on the lines
    projected onto each violated one), from each row's failing line on."""
    result = result_mps.copy()
    worst_violation = np.zeros(valid.shape[0])
    for line in range(max(int(begin_lines.min()), hard_count), valid.shape[1]):
        direction = directions[:, line]
        point = points[:, line]
        violated = (
            valid[:, line]
            & (line >= begin_lines)
            & (_det(direction, point - result) > worst_violation)
        )
        if not violated.any():
            continue
        rows = np.flatnonzero(violated)
        d_i = direction[rows][:, None, :]
        p_i = point[rows][:, None, :]
        d_j = directions[rows, hard_count:line]
        p_j = points[rows, hard_count:line]
        determinant = _det(d_i, d_j)
        parallel = np.abs(determinant) <= PARALLEL_EPSILON
        same_way = parallel & (_dot(d_i, d_j) > 0.0)
        crossing = (
            p_i + (_det(d_j, p_i - p_j) / np.where(parallel, 1.0, determinant))[..., None] * d_i
        )
        # Lines where violating `line` and line j equally: bisectors through their crossing.
        projected_points = np.where(parallel[..., None], 0.5 * (p_i + p_j), crossing)
        projected_directions = _normalised(d_j - d_i)
        projected_valid = valid[rows, hard_count:line] & ~same_way
        line_points = np.concatenate([points[rows, :hard_count], projected_points], axis=1)
        line_directions = np.concatenate(
            [directions[rows, :hard_count], projected_directions], axis=1
        )
        line_valid = np.concatenate([valid[rows, :hard_count], projected_valid], axis=1)
        # Optimise towards the permitted side of `line`, i.e. least violation.
        towards = np.stack([-d_i[:, 0, 1], d_i[:, 0, 0]], axis=-1)
        new, failed_line = _linear_program2(
            line_points, line_directions, line_valid, radii_mps[rows], towards, direction_opt=True
        )
        # Failure "should in principle not happen" (RVO2): rounding; keep the previous result.
        solved = failed_line >= line_valid.shape[1]
        updated = np.where(solved[:, None], new, result[rows])
        result[rows] = updated
        worst_violation[rows] = _det(direction[rows], point[rows] - updated)
    return result


def _det(a: FloatArray, b: FloatArray) -> FloatArray:
    """2-D cross product (z of a × b) over the last axis."""
    result: FloatArray = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return result


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    result: FloatArray = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    return result


def _normalised(vectors: FloatArray) -> FloatArray:
    length = np.hypot(vectors[..., 0], vectors[..., 1])
    result: FloatArray = np.where(
        (length > 0.0)[..., None], vectors / np.maximum(length, 1e-300)[..., None], [1.0, 0.0]
    )
    return result
