"""The long-term planner's roadmap (§3.2, Alg. 1): a probabilistic roadmap of stable, free
poses joined by curvature-limited clothoid edges that carry energy, length and time costs.

Build (`build_roadmap`):

1. `Sample`: rejection sampling of n_s poses (x, y, ψ), uniform over the rectangle where the
   robot's footprint lies over the heightmap and ψ uniform in [0, 2π). Each draw is relaxed
   onto the terrain and kept if stable and free (`PlanningTerrain.check`); n_s is
   `samples_count`, or `samples_per_100_m2` × that rectangle's area. Draws stop at
   `max_sample_attempts_ratio` × n_s; the report says how many were refused and why.
2. Goal nodes: each goal (x, y) becomes `goal_headings_count` nodes at headings k·2π/K. A
   waypoint has no heading, and the robot stops at each to weed and can turn there (a swerve
   base), so a route may arrive at one heading and leave at another. Headings at which the
   robot is unstable are dropped; a goal in collision, or unstable at every heading, is an
   error (`GoalPlacementError`) that names it.
3. `GenEdges`: every node pair within `connection_radius_m` (3D distance, as in the paper) is
   a candidate in both directions. The robot only drives forward, so j→i is the clothoid from
   (x_j, y_j, ψ_j) to (x_i, y_i, ψ_i), a different curve (and cost) from i→j.
4. `CollisionCheck`: a candidate is refused when its clothoid turns by more than
   `max_edge_turn_deg` or its largest |κ| exceeds tan(`max_steering_angle_deg`)/wheelbase,
   or when any sample along it, every ≤ `edge_step_m`, is unstable or in collision. The
   footprint at the samples is grown by `sample_margin_m` (3.2 cm for R = 1.7 m, h = 0.5 m
   and κ ≤ 0.438 1/m), so the discs at the samples cover the whole band swept by the body.
5. `CalcEnergyCost`: per kept edge the distance along the surface, the time at
   `planning_speed_mps` and the energy by the paper's power model (`edge_costs`).

Cost of the build: the candidates grow as n²·π·r²/area, and with random headings only about
1 in 70 within 4 m can be joined at 0.438 1/m, so a well-connected roadmap needs a dense
sampling (hundreds of nodes per 100 m²). The pipeline is vectorised for that: candidate
pairs from a k-d tree, a cheap small-angle curvature estimate that refuses 98 % of them
before any fit, a vectorised G1 clothoid fit for the rest, and the sample checks of all
remaining edges in batches. Measured on the 2-core development machine for a 2 ha
`generate_pasture()` field at the default 600 nodes per 100 m² and r_conn 4 m: 114 500
nodes, 16.9 M candidate pairs, 643 000 fits, 468 500 edges (4.1 per node), 90 % of the
nodes in one strongly connected component; 9–10 s of CPU (9–14 s wall beside other jobs),
0.85 GB peak memory, a 40 MB file. At 400 per 100 m²: 76 000 nodes, 2.7 edges per node,
77 % connected, 6 s of CPU; at 800: 153 000 nodes, 5.5 per node, 94 %, 17.5 s, 1.4 GB.

Storage (`Roadmap`): node arrays, edge arrays sorted by (src, dst), and per edge the
clothoid's κ0, dκ/ds and length, so an edge's polyline is sampled on demand from its source
node's pose without refitting (24 bytes an edge instead of its samples). `save`/`load` use
an `.npz` with a format version and the settings the roadmap was built with.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from planning.clothoid_edge import (
    Clothoids,
    curvature_limit_1pm,
    edge_costs,
    fit_g1,
    linearised_max_curvature_1pm,
    prefilter_bound_1pm,
    sample_clothoids,
)
from planning.terrain_model import REJECTION_REASONS, PlanningTerrain
from swagbot_hw.config.planning import RoadmapSettings
from swagbot_hw.errors import SwagbotError
from swagbot_hw.sim.energy import PowerModel

if TYPE_CHECKING:
    from swagbot_hw.config.model import SwagbotConfig
    from swagbot_hw.sim.terrain import TerrainMap

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]
ArrayLike = npt.ArrayLike

#: Version of the `.npz` layout written by `Roadmap.save`; `Roadmap.load` reads only this one.
ROADMAP_FORMAT_VERSION = 1

Weight = Literal["energy_j", "length_m", "time_s"]
WEIGHTS: tuple[str, ...] = ("energy_j", "length_m", "time_s")

#: Unordered candidate pairs handled at once by the pre-filter.
_PAIR_BATCH = 2_000_000
#: Draws checked at once by the rejection sampling (bounds its scratch memory).
_SAMPLE_BATCH_MAX = 1_000_000
#: Edges whose samples are checked at once.
_EDGE_BATCH = 100_000
#: Nodes closer than this (m, in plan) have no clothoid between them (the headings of a goal).
_COINCIDENT_M = 1e-6

#: Why a candidate edge was refused, beyond the sample tests of `REJECTION_REASONS`.
EDGE_REJECTION_REASONS: tuple[str, ...] = ("turn", "curvature", "fit", *REJECTION_REASONS)


class RoadmapError(SwagbotError, ValueError):
    """A roadmap cannot be built or used as asked."""


class GoalPlacementError(RoadmapError):
    """Goals where the robot cannot stand; `problems` maps each goal's index to why."""

    def __init__(self, problems: dict[int, str]) -> None:
        self.problems = dict(problems)
        lines = [f"goal {index}: {why}" for index, why in sorted(self.problems.items())]
        super().__init__("goals the robot cannot stand on:\n" + "\n".join(lines))


class RoadmapFileError(RoadmapError):
    """A file that is not a roadmap, of another format version, or malformed."""


# --- reports -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SamplingReport:
    """What rejection sampling did."""

    requested: int
    kept: int
    attempts: int
    rejected: dict[str, int]
    """Refused draws by first failed test (`REJECTION_REASONS`)."""

    @property
    def complete(self) -> bool:
        """Whether all n_s nodes were found within the attempt cap."""
        return self.kept == self.requested


@dataclass(frozen=True)
class EdgeReport:
    """What edge generation did (counts of directed candidates unless named pairs)."""

    candidate_pairs: int
    """Unordered node pairs within r_conn (each is two directed candidates)."""
    rejected: dict[str, int]
    """Refused candidates by reason (`EDGE_REJECTION_REASONS`): `turn` and `curvature`
    include those refused by the small-angle estimate before any fit."""
    fitted: int
    """Candidates that reached the clothoid fit."""
    samples_checked: int
    """Samples between the ends of the fitted edges that were relaxed and checked."""
    kept: int


@dataclass(frozen=True)
class BuildReport:
    """Counts and timings (s) of one build."""

    sampling: SamplingReport
    goal_nodes: int
    goal_headings_dropped: int
    edges: EdgeReport
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> BuildReport:
        """The report of `to_json`."""
        return cls(
            sampling=SamplingReport(**data["sampling"]),
            goal_nodes=int(data["goal_nodes"]),
            goal_headings_dropped=int(data["goal_headings_dropped"]),
            edges=EdgeReport(**data["edges"]),
            timings_s=dict(data["timings_s"]),
        )


# --- nodes and edges ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Nodes:
    """Roadmap nodes (arrays of one length): relaxed poses; goal nodes carry their goal's
    index (−1 for sampled nodes)."""

    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    z_m: FloatArray
    roll_rad: FloatArray
    pitch_rad: FloatArray
    is_goal: BoolArray
    goal_index: IntArray

    def __len__(self) -> int:
        return int(self.x_m.shape[0])

    @staticmethod
    def names() -> tuple[str, ...]:
        """The array fields, in order."""
        return ("x_m", "y_m", "yaw_rad", "z_m", "roll_rad", "pitch_rad", "is_goal", "goal_index")

    def take(self, rows: IntArray | BoolArray) -> Nodes:
        """The selected nodes."""
        return Nodes(*(getattr(self, name)[rows] for name in self.names()))

    @staticmethod
    def concatenate(parts: Sequence[Nodes]) -> Nodes:
        """The nodes of every part, in order."""
        return Nodes(*(np.concatenate([getattr(p, name) for p in parts]) for name in Nodes.names()))


def relaxed_nodes(
    terrain: PlanningTerrain,
    x_m: ArrayLike,
    y_m: ArrayLike,
    yaw_rad: ArrayLike,
    goal_index: ArrayLike | None = None,
) -> Nodes:
    """Nodes at the given poses (flattened), relaxed onto the terrain; not checked. Goal nodes
    are those with `goal_index` ≥ 0 (none when it is omitted)."""
    x = np.asarray(x_m, np.float64).ravel()
    y = np.asarray(y_m, np.float64).ravel()
    yaw = np.asarray(yaw_rad, np.float64).ravel()
    pose = terrain.relax(x, y, yaw)
    goals = (
        np.full(x.shape, -1, np.intp)
        if goal_index is None
        else np.broadcast_to(np.asarray(goal_index, np.intp).ravel(), x.shape).copy()
    )
    return Nodes(x, y, yaw, pose.z_m, pose.roll_rad, pose.pitch_rad, goals >= 0, goals)


@dataclass(frozen=True, eq=False)
class Edges:
    """Directed roadmap edges (arrays of one length), sorted by (src, dst)."""

    src: IntArray
    dst: IntArray
    length_m: FloatArray
    """Distance driven along the surface (m)."""
    time_s: FloatArray
    energy_j: FloatArray
    max_curvature_1pm: FloatArray
    kappa0_1pm: FloatArray
    """The clothoid's curvature at the source (1/m)."""
    dkappa_1pm2: FloatArray
    """The clothoid's rate of change of curvature (1/m²)."""
    clothoid_length_m: FloatArray
    """The clothoid's length in plan (m)."""

    def __len__(self) -> int:
        return int(self.src.shape[0])

    @staticmethod
    def names() -> tuple[str, ...]:
        """The array fields, in order."""
        return (
            "src",
            "dst",
            "length_m",
            "time_s",
            "energy_j",
            "max_curvature_1pm",
            "kappa0_1pm",
            "dkappa_1pm2",
            "clothoid_length_m",
        )

    def take(self, rows: IntArray | BoolArray) -> Edges:
        """The selected edges."""
        return Edges(*(getattr(self, name)[rows] for name in self.names()))


def _empty_edges() -> Edges:
    ints = np.empty(0, np.intp)
    floats = np.empty(0, np.float64)
    return Edges(ints, ints, floats, floats, floats, floats, floats, floats, floats)


# --- edge evaluation -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class EdgeEvaluation:
    """Every test and cost of directed candidate edges (arrays of one length).

    `reason` is the index in `EDGE_REJECTION_REASONS` of the first refusal, −1 for a kept
    edge; costs are NaN where the edge was refused before sampling."""

    clothoids: Clothoids
    reason: npt.NDArray[np.int8]
    length_m: FloatArray
    time_s: FloatArray
    energy_j: FloatArray
    samples_checked: int

    @property
    def ok(self) -> BoolArray:
        """The kept edges."""
        result: BoolArray = self.reason < 0
        return result


def sample_margin_m(radius_m: float, step_m: float, curvature_1pm: float = 0.0) -> float:
    """How much to grow a footprint disc of `radius_m` at samples `step_m` apart, along a
    path of curvature ≤ `curvature_1pm`, so that the grown discs at the samples cover every
    disc of `radius_m` centred on the path between them (m).

    Two discs of radius R + m at the ends of a chord h cover the discs centred on the chord
    when m ≥ √(R² + (h/2)²) − R; the arc strays from its chord by at most its sagitta,
    κ·h²/8 (to first order), which is added.
    """
    return math.hypot(radius_m, step_m / 2.0) - radius_m + curvature_1pm * step_m**2 / 8.0


def evaluate_edges(
    terrain: PlanningTerrain,
    settings: RoadmapSettings,
    power_model: PowerModel,
    nodes: Nodes,
    src: ArrayLike,
    dst: ArrayLike,
) -> EdgeEvaluation:
    """Fit, test and cost the clothoid edges from node `src[k]` to node `dst[k]` (Alg. 1
    `CollisionCheck` and `CalcEnergyCost`, without the pre-filter of `connect_nodes`).

    The end samples of an edge are its two nodes: their relaxation is the nodes' own, and
    only their collision test (with the sample margin) is redone, once per node.

    Raises:
        ValueError: `src` and `dst` of different lengths.
    """
    src_index = np.asarray(src, np.intp).ravel()
    dst_index = np.asarray(dst, np.intp).ravel()
    if src_index.shape != dst_index.shape:
        raise ValueError(
            f"src and dst must have one length, not {src_index.size}, {dst_index.size}"
        )
    limit = curvature_limit_1pm(settings.max_steering_angle_deg, terrain.wheelbase_m)
    clothoids = fit_g1(
        nodes.x_m[src_index],
        nodes.y_m[src_index],
        nodes.yaw_rad[src_index],
        nodes.x_m[dst_index],
        nodes.y_m[dst_index],
        nodes.yaw_rad[dst_index],
    )
    n = len(clothoids)
    reason = np.full(n, -1, np.int8)
    max_turn = math.radians(settings.max_edge_turn_deg)
    valid = clothoids.valid
    reason[~valid] = EDGE_REJECTION_REASONS.index("fit")
    with np.errstate(invalid="ignore"):
        reason[valid & (clothoids.max_curvature_1pm > limit)] = EDGE_REJECTION_REASONS.index(
            "curvature"
        )
        reason[valid & (np.abs(clothoids.turn_rad) > max_turn)] = EDGE_REJECTION_REASONS.index(
            "turn"
        )
    length = np.full(n, np.nan)
    time_s = np.full(n, np.nan)
    energy = np.full(n, np.nan)
    margin = sample_margin_m(terrain.robot_radius_m, settings.edge_step_m, limit)
    survivors = np.flatnonzero(reason < 0)
    # Sample codes: index in REJECTION_REASONS, `fine` where a sample passes every test.
    fine = np.int16(np.iinfo(np.int16).max)
    node_code = np.full(len(nodes), fine, np.int16)
    ends = np.unique(np.concatenate([src_index[survivors], dst_index[survivors]]))
    if ends.size:
        end_check = terrain.check(nodes.x_m[ends], nodes.y_m[ends], nodes.yaw_rad[ends], margin)
        code = end_check.first_reason().astype(np.int16)
        node_code[ends] = np.where(code < 0, fine, code)
    checked = 0
    sample_base = len(EDGE_REJECTION_REASONS) - len(REJECTION_REASONS)
    for start in range(0, survivors.size, _EDGE_BATCH):
        rows = survivors[start : start + _EDGE_BATCH]
        samples = sample_clothoids(clothoids.subset(rows), settings.edge_step_m)
        first, last = samples.offsets[:-1], samples.offsets[1:] - 1
        interior = np.ones(samples.x_m.shape[0], np.bool_)
        interior[first] = False
        interior[last] = False
        check = terrain.check(
            samples.x_m[interior], samples.y_m[interior], samples.heading_rad[interior], margin
        )
        checked += int(interior.sum())
        code = np.full(samples.x_m.shape[0], fine, np.int16)
        inner = check.first_reason().astype(np.int16)
        code[interior] = np.where(inner < 0, fine, inner)
        code[first] = node_code[src_index[rows]]
        code[last] = node_code[dst_index[rows]]
        worst = np.minimum.reduceat(code, first)
        refused = worst != fine
        reason[rows[refused]] = (sample_base + worst[refused]).astype(np.int8)
        z = np.empty(samples.x_m.shape[0])
        z[interior] = check.pose.z_m
        z[first] = nodes.z_m[src_index[rows]]
        z[last] = nodes.z_m[dst_index[rows]]
        costs = edge_costs(samples, z, settings.planning_speed_mps, power_model)
        length[rows] = costs.length_m
        time_s[rows] = costs.time_s
        energy[rows] = costs.energy_j
    return EdgeEvaluation(clothoids, reason, length, time_s, energy, checked)


# --- the roadmap ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class PruneResult:
    """What `Roadmap.prune` removed; `node_map[old]` is the node's new index or −1."""

    roadmap: Roadmap
    nodes_removed: int
    edges_removed: int
    node_map: IntArray
    goals_lost: tuple[int, ...]
    """Goals none of whose nodes is left."""


@dataclass(frozen=True, eq=False)
class Roadmap:
    """A built roadmap M⁺ (sampled and goal nodes, directed clothoid edges) and how it was
    built. Immutable: `prune` returns a new one."""

    nodes: Nodes
    edges: Edges
    settings: RoadmapSettings
    curvature_limit_1pm: float
    robot_radius_m: float
    power_model: PowerModel
    terrain_digest: str = ""
    report: BuildReport | None = None

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return len(self.nodes)

    @property
    def n_edges(self) -> int:
        """Number of directed edges."""
        return len(self.edges)

    @property
    def goal_count(self) -> int:
        """Goals the roadmap was built with (one more than the largest goal index)."""
        return int(self.nodes.goal_index.max()) + 1 if self.n_nodes else 0

    def goal_nodes(self, goal_index: int) -> IntArray:
        """The node indices of one goal (one per kept heading), ascending.

        Raises:
            RoadmapError: no node belongs to that goal.
        """
        found: IntArray = np.flatnonzero(self.nodes.goal_index == goal_index)
        if found.size == 0:
            raise RoadmapError(f"no node of goal {goal_index} in the roadmap")
        return found

    def csr(self, weight: Weight = "energy_j") -> csr_matrix:
        """The directed graph as an n × n sparse matrix of edge weights (row = source).

        Raises:
            RoadmapError: an unknown weight, or an edge whose weight is ≤ 0 (Dijkstra needs
                positive weights; the paper's power model goes negative on descents steeper
                than about 10° at 1 m/s, inside the default 15° tilt limit: on such a site
                lower `max_tilt_deg` or build the power model with `clamp_motion_at_zero`).
        """
        if weight not in WEIGHTS:
            raise RoadmapError(f"weight must be one of {WEIGHTS}, not {weight!r}")
        data = getattr(self.edges, weight)
        if data.size and not np.all(data > 0.0):
            worst = int(np.argmin(data))
            raise RoadmapError(
                f"edge {int(self.edges.src[worst])}→{int(self.edges.dst[worst])} has {weight} "
                f"{data[worst]:.3g} ≤ 0; shortest-path queries need positive weights"
            )
        indptr = np.zeros(self.n_nodes + 1, np.intp)
        np.cumsum(np.bincount(self.edges.src, minlength=self.n_nodes), out=indptr[1:])
        return csr_matrix((data, self.edges.dst, indptr), shape=(self.n_nodes, self.n_nodes))

    def edge_index(self, src: int, dst: int) -> int:
        """Index of the edge src→dst.

        Raises:
            RoadmapError: there is no such edge.
        """
        key = self._edge_keys
        wanted = int(src) * self.n_nodes + int(dst)
        at = int(np.searchsorted(key, wanted))
        if at >= key.shape[0] or key[at] != wanted:
            raise RoadmapError(f"no edge {src}→{dst} in the roadmap")
        return at

    def edge_clothoids(self, rows: IntArray | BoolArray | None = None) -> Clothoids:
        """The clothoids of the selected edges (all by default), from their source poses."""
        edges = self.edges if rows is None else self.edges.take(rows)
        src = edges.src
        return Clothoids(
            self.nodes.x_m[src],
            self.nodes.y_m[src],
            self.nodes.yaw_rad[src],
            edges.kappa0_1pm,
            edges.dkappa_1pm2,
            edges.clothoid_length_m,
            np.ones(src.shape[0], np.bool_),
        )

    def edge_path(self, src: int, dst: int, step_m: float | None = None) -> FloatArray:
        """(N, 3) x (m), y (m), heading (rad) along the edge src→dst, every ≤ `step_m`
        (default `edge_step_m`), both nodes included.

        Raises:
            RoadmapError: there is no such edge.
        """
        rows = np.array([self.edge_index(src, dst)])
        step = self.settings.edge_step_m if step_m is None else step_m
        return sample_clothoids(self.edge_clothoids(rows), step).of(0)

    def route_path(self, route: Sequence[int], step_m: float | None = None) -> FloatArray:
        """(N, 3) x, y, heading along consecutive edges of a node route, each joint once.
        Consecutive nodes of one goal (a turn on the spot) add no samples between them.

        Raises:
            RoadmapError: a consecutive pair is neither an edge nor two nodes of one goal.
        """
        parts: list[FloatArray] = []
        goal = self.nodes.goal_index
        for a, b in itertools.pairwise(route):
            if goal[a] >= 0 and goal[a] == goal[b]:
                continue
            path = self.edge_path(a, b, step_m)
            parts.append(path if not parts else path[1:])
        if not parts:
            node = int(route[0])
            return np.array(
                [[self.nodes.x_m[node], self.nodes.y_m[node], self.nodes.yaw_rad[node]]]
            )
        return np.concatenate(parts)

    def prune(self, blocked: Callable[[FloatArray, FloatArray], ArrayLike]) -> PruneResult:
        """Remove the nodes and edges a new obstacle blocks (§3.2.2 replanning).

        `blocked(x, y)` (float arrays of one shape) says where the robot's *centre* may no
        longer be: the new obstacle grown by the robot's radius (for instance
        `PlanningTerrain(new_map, …).collides`). A node is removed where it is blocked, an
        edge where its source or destination is removed or any sample along it (every
        `edge_step_m`) is blocked.
        """
        node_blocked = np.asarray(blocked(self.nodes.x_m, self.nodes.y_m), np.bool_)
        edge_blocked = node_blocked[self.edges.src] | node_blocked[self.edges.dst]
        for start in range(0, self.n_edges, _EDGE_BATCH):
            rows = np.arange(start, min(start + _EDGE_BATCH, self.n_edges))
            samples = sample_clothoids(self.edge_clothoids(rows), self.settings.edge_step_m)
            hit = np.asarray(blocked(samples.x_m, samples.y_m), np.bool_).astype(np.int8)
            edge_blocked[rows] |= np.maximum.reduceat(hit, samples.offsets[:-1]) > 0
        keep_nodes = ~node_blocked
        node_map = np.full(self.n_nodes, -1, np.intp)
        node_map[keep_nodes] = np.arange(int(keep_nodes.sum()))
        edges = self.edges.take(~edge_blocked)
        edges = Edges(node_map[edges.src], node_map[edges.dst], *_edge_values(edges))
        nodes = self.nodes.take(keep_nodes)
        before = set(np.unique(self.nodes.goal_index[self.nodes.is_goal]).tolist())
        after = set(np.unique(nodes.goal_index[nodes.is_goal]).tolist())
        pruned = Roadmap(
            nodes,
            edges,
            self.settings,
            self.curvature_limit_1pm,
            self.robot_radius_m,
            self.power_model,
            self.terrain_digest,
            self.report,
        )
        return PruneResult(
            roadmap=pruned,
            nodes_removed=int(node_blocked.sum()),
            edges_removed=int(edge_blocked.sum()),
            node_map=node_map,
            goals_lost=tuple(sorted(before - after)),
        )

    # --- files ---------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the roadmap to `path` as an `.npz` archive (format `ROADMAP_FORMAT_VERSION`).

        Raises:
            OSError: the file cannot be written.
        """
        meta = {
            "settings": self.settings.model_dump(mode="json"),
            "curvature_limit_1pm": self.curvature_limit_1pm,
            "robot_radius_m": self.robot_radius_m,
            "power_model": asdict(self.power_model),
            "terrain_digest": self.terrain_digest,
            "report": None if self.report is None else self.report.to_json(),
        }
        arrays: dict[str, Any] = {
            "format_version": np.int64(ROADMAP_FORMAT_VERSION),
            "meta_json": np.array(json.dumps(meta)),
        }
        for name in Nodes.names():
            arrays[f"node_{name}"] = getattr(self.nodes, name)
        for name in Edges.names():
            arrays[f"edge_{name}"] = getattr(self.edges, name)
        with open(path, "wb") as out:  # a file object: np.savez would append ".npz" to a name
            np.savez(out, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Roadmap:
        """Read a roadmap written by `save`.

        Raises:
            RoadmapFileError: not a roadmap file, another format version, or a missing or
                malformed entry.
            OSError: the file cannot be read.
        """
        try:
            archive = np.load(path, allow_pickle=False)
        except ValueError as error:  # not an .npy/.npz, or pickled data
            raise RoadmapFileError(f"{path}: not a roadmap file ({error})") from error
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise RoadmapFileError(f"{path}: not a roadmap file (a single array, not an .npz)")
        with archive:
            if "format_version" not in archive.files:
                raise RoadmapFileError(f"{path}: not a roadmap file (no format_version)")
            version = int(archive["format_version"])
            if version != ROADMAP_FORMAT_VERSION:
                raise RoadmapFileError(
                    f"{path}: roadmap format version {version}, this version reads "
                    f"{ROADMAP_FORMAT_VERSION} only; rebuild the roadmap"
                )
            try:
                meta = json.loads(str(archive["meta_json"]))
                nodes = Nodes(*(archive[f"node_{name}"] for name in Nodes.names()))
                edges = Edges(*(archive[f"edge_{name}"] for name in Edges.names()))
                settings = RoadmapSettings.model_validate(meta["settings"])
                power_model = PowerModel(**meta["power_model"])
                report = None if meta["report"] is None else BuildReport.from_json(meta["report"])
                roadmap = cls(
                    nodes,
                    edges,
                    settings,
                    float(meta["curvature_limit_1pm"]),
                    float(meta["robot_radius_m"]),
                    power_model,
                    str(meta["terrain_digest"]),
                    report,
                )
            except (KeyError, TypeError, ValueError) as error:
                raise RoadmapFileError(f"{path}: malformed roadmap file: {error}") from error
        problem = roadmap._inconsistency()
        if problem:
            raise RoadmapFileError(f"{path}: malformed roadmap file: {problem}")
        return roadmap

    def _inconsistency(self) -> str:
        """What is inconsistent in the arrays (lengths, edge ends, order), or ''."""
        n = len(self.nodes.x_m)
        if any(getattr(self.nodes, name).shape != (n,) for name in Nodes.names()):
            return "node arrays of different lengths"
        m = len(self.edges.src)
        if any(getattr(self.edges, name).shape != (m,) for name in Edges.names()):
            return "edge arrays of different lengths"
        ends = np.concatenate([self.edges.src, self.edges.dst])
        if m and (ends.min() < 0 or ends.max() >= n):
            return "an edge names a node that does not exist"
        if m and not np.all(np.diff(self._edge_keys) > 0):
            return "edges not sorted by (src, dst) or repeated"
        return ""

    @cached_property
    def _edge_keys(self) -> npt.NDArray[np.int64]:
        """src·n + dst of each edge, ascending (the lookup of `edge_index`)."""
        keys: npt.NDArray[np.int64] = self.edges.src.astype(np.int64) * self.n_nodes
        keys += self.edges.dst
        return keys


def _edge_values(edges: Edges) -> tuple[FloatArray, ...]:
    """Every edge array but src and dst, in `Edges.names()` order."""
    return tuple(getattr(edges, name) for name in Edges.names()[2:])


# --- build ---------------------------------------------------------------------------------------


def sample_nodes(
    terrain: PlanningTerrain, settings: RoadmapSettings, rng: np.random.Generator
) -> tuple[Nodes, SamplingReport]:
    """Alg. 1 `Sample`: rejection sampling of stable, free poses (see the module docstring).

    Raises:
        RoadmapError: the heightmap is too small for the robot's footprint.
    """
    x0, x1, y0, y1 = terrain.standable_extent_m()
    if not (x1 > x0 and y1 > y0):
        raise RoadmapError(
            f"the heightmap {terrain.heightmap.extent_m} leaves no room for a footprint of "
            f"radius {terrain.robot_radius_m} m"
        )
    area_m2 = (x1 - x0) * (y1 - y0)
    wanted = settings.samples_count or max(1, round(settings.samples_per_100_m2 * area_m2 / 100))
    cap = math.ceil(settings.max_sample_attempts_ratio * wanted)
    parts: list[Nodes] = []
    rejected = dict.fromkeys(REJECTION_REASONS, 0)
    kept = attempts = 0
    acceptance = 1.0
    while kept < wanted and attempts < cap:
        missing = wanted - kept
        batch = min(
            cap - attempts,
            _SAMPLE_BATCH_MAX,
            max(1024, math.ceil(1.2 * missing / max(acceptance, 0.01))),
        )
        x = rng.uniform(x0, x1, batch)
        y = rng.uniform(y0, y1, batch)
        yaw = rng.uniform(0.0, 2.0 * math.pi, batch)
        check = terrain.check(x, y, yaw)
        ok = check.ok
        accepted = np.flatnonzero(ok)
        acceptance = max(accepted.size / batch, 1e-3)
        # Only the draws up to the last one kept count, so the count is exact for a seed.
        used = batch if accepted.size <= missing else int(accepted[missing - 1]) + 1
        accepted = accepted[:missing]
        reason = check.first_reason()[:used]
        for code, name in enumerate(REJECTION_REASONS):
            rejected[name] += int(np.count_nonzero(reason == code))
        pose = check.pose
        parts.append(
            Nodes(
                x[accepted],
                y[accepted],
                yaw[accepted],
                pose.z_m[accepted],
                pose.roll_rad[accepted],
                pose.pitch_rad[accepted],
                np.zeros(accepted.size, np.bool_),
                np.full(accepted.size, -1, np.intp),
            )
        )
        kept += accepted.size
        attempts += used
    nodes = Nodes.concatenate(parts) if parts else relaxed_nodes(terrain, [], [], [])
    return nodes, SamplingReport(wanted, kept, attempts, rejected)


def goal_nodes(
    terrain: PlanningTerrain, settings: RoadmapSettings, goals_xy_m: ArrayLike
) -> tuple[Nodes, int]:
    """The goal nodes (K headings per goal, unstable headings dropped) and how many headings
    were dropped.

    Raises:
        GoalPlacementError: a goal in collision or unstable at every heading, each named.
    """
    goals = np.asarray(goals_xy_m, np.float64).reshape(-1, 2)
    count = settings.goal_headings_count
    headings = np.arange(count) * (2.0 * math.pi / count)
    gx = np.repeat(goals[:, 0], count).reshape(-1, count)
    gy = np.repeat(goals[:, 1], count).reshape(-1, count)
    yaw = np.broadcast_to(headings, gx.shape)
    check = terrain.check(gx, gy, yaw)
    problems: dict[int, str] = {}
    for g in range(goals.shape[0]):
        where = f"({goals[g, 0]:.2f}, {goals[g, 1]:.2f}) m"
        blocked = [
            text
            for flag, text in (
                (check.outside[g, 0], "the footprint leaves the heightmap"),
                (check.no_go[g, 0], "the footprint reaches into a no-go area"),
                (check.obstacle[g, 0], "the footprint touches an obstacle"),
            )
            if flag
        ]
        if blocked:
            problems[g] = f"at {where}: " + "; ".join(blocked)
        elif not check.stable[g].any():
            tilt = math.degrees(float(check.pose.tilt_rad[g].min()))
            residual = float(check.pose.residual_m[g].min())
            problems[g] = (
                f"at {where}: unstable at every heading (tilt ≥ {tilt:.1f}°, limit "
                f"{settings.max_tilt_deg:g}°; contact residual ≥ {residual:.3f} m, limit "
                f"{settings.max_contact_residual_m:g} m)"
            )
    if problems:
        raise GoalPlacementError(problems)
    keep = check.stable.ravel()
    index = np.repeat(np.arange(goals.shape[0]), count)[keep]
    nodes = relaxed_nodes(terrain, gx.ravel()[keep], gy.ravel()[keep], yaw.ravel()[keep], index)
    return nodes, int((~keep).sum())


def _prefilter(
    nodes: Nodes, pairs: IntArray, limit_1pm: float, max_turn_rad: float, rejected: dict[str, int]
) -> tuple[IntArray, IntArray]:
    """The directed candidates of unordered `pairs` that may be edges, counting the others
    in `rejected` (`curvature` for the small-angle estimate, `turn`, `fit` for coincident
    nodes).

    The estimate bounds both chord angles: |4φ0 + 2φ1|, |2φ0 + 4φ1| ≤ c = bound·d imply
    |φ0|, |φ1| ≤ c/2, so a direction whose headings are not both within c/2 of its chord is
    refused by two dot products before any angle is computed (j→i sees the chord reversed:
    its cosines are those of i→j negated and swapped).
    """
    cos_yaw, sin_yaw = np.cos(nodes.yaw_rad), np.sin(nodes.yaw_rad)
    sources: list[IntArray] = []
    targets: list[IntArray] = []
    for start in range(0, pairs.shape[0], _PAIR_BATCH):
        block = pairs[start : start + _PAIR_BATCH]
        i, j = block[:, 0], block[:, 1]
        dx = nodes.x_m[j] - nodes.x_m[i]
        dy = nodes.y_m[j] - nodes.y_m[i]
        chord = np.hypot(dx, dy)
        coincident = chord <= _COINCIDENT_M
        rejected["fit"] += 2 * int(np.count_nonzero(coincident))
        chord = np.where(coincident, np.inf, chord)
        bound = prefilter_bound_1pm(chord, limit_1pm)
        threshold = np.cos(np.minimum(0.5 * bound * chord, math.pi))
        cos_i = (dx * cos_yaw[i] + dy * sin_yaw[i]) / chord
        cos_j = (dx * cos_yaw[j] + dy * sin_yaw[j]) / chord
        for sign, a, b in ((1.0, i, j), (-1.0, j, i)):
            ahead = (sign * cos_i >= threshold) & (sign * cos_j >= threshold) & ~coincident
            rejected["curvature"] += int(np.count_nonzero(~ahead & ~coincident))
            rows = np.flatnonzero(ahead)
            ux, uy = sign * dx[rows] / chord[rows], sign * dy[rows] / chord[rows]
            ha, hb = a[rows], b[rows]
            phi0 = np.arctan2(
                ux * sin_yaw[ha] - uy * cos_yaw[ha], ux * cos_yaw[ha] + uy * sin_yaw[ha]
            )
            phi1 = np.arctan2(
                ux * sin_yaw[hb] - uy * cos_yaw[hb], ux * cos_yaw[hb] + uy * sin_yaw[hb]
            )
            turn = np.abs(phi1 - phi0) > max_turn_rad
            curved = linearised_max_curvature_1pm(chord[rows], phi0, phi1) > bound[rows]
            rejected["turn"] += int(np.count_nonzero(turn))
            rejected["curvature"] += int(np.count_nonzero(curved & ~turn))
            keep = ~(turn | curved)
            sources.append(ha[keep])
            targets.append(hb[keep])
    src = np.concatenate(sources) if sources else np.empty(0, np.intp)
    dst = np.concatenate(targets) if targets else np.empty(0, np.intp)
    return src.astype(np.intp), dst.astype(np.intp)


def connect_nodes(
    terrain: PlanningTerrain,
    settings: RoadmapSettings,
    power_model: PowerModel,
    nodes: Nodes,
) -> tuple[Edges, EdgeReport, dict[str, float]]:
    """Alg. 1 `GenEdges`, `CollisionCheck` and `CalcEnergyCost` over given nodes: the kept
    edges sorted by (src, dst), what was refused, and the time of each stage (s)."""
    timings: dict[str, float] = {}
    started = time.perf_counter()
    limit = curvature_limit_1pm(settings.max_steering_angle_deg, terrain.wheelbase_m)
    max_turn = math.radians(settings.max_edge_turn_deg)
    points = np.column_stack([nodes.x_m, nodes.y_m, nodes.z_m])
    pairs = (
        cKDTree(points).query_pairs(settings.connection_radius_m, output_type="ndarray")
        if len(nodes) > 1
        else np.empty((0, 2), np.intp)
    )
    timings["neighbours_s"] = time.perf_counter() - started
    started = time.perf_counter()
    rejected = dict.fromkeys(EDGE_REJECTION_REASONS, 0)
    src, dst = _prefilter(nodes, pairs, limit, max_turn, rejected)
    timings["prefilter_s"] = time.perf_counter() - started
    started = time.perf_counter()
    evaluation = evaluate_edges(terrain, settings, power_model, nodes, src, dst)
    timings["fit_and_check_s"] = time.perf_counter() - started
    for code, name in enumerate(EDGE_REJECTION_REASONS):
        rejected[name] += int(np.count_nonzero(evaluation.reason == code))
    ok = evaluation.ok
    clothoids = evaluation.clothoids
    edges = Edges(
        src[ok].astype(np.intp),
        dst[ok].astype(np.intp),
        evaluation.length_m[ok],
        evaluation.time_s[ok],
        evaluation.energy_j[ok],
        clothoids.max_curvature_1pm[ok],
        clothoids.kappa0_1pm[ok],
        clothoids.dkappa_1pm2[ok],
        clothoids.length_m[ok],
    )
    edges = edges.take(np.lexsort((edges.dst, edges.src))) if len(edges) else _empty_edges()
    report = EdgeReport(
        candidate_pairs=int(pairs.shape[0]),
        rejected=rejected,
        fitted=int(src.shape[0]),
        samples_checked=evaluation.samples_checked,
        kept=len(edges),
    )
    return edges, report, timings


def build_roadmap(
    terrain: PlanningTerrain,
    settings: RoadmapSettings,
    goals_xy_m: ArrayLike,
    rng: np.random.Generator | None = None,
    *,
    power_model: PowerModel,
) -> Roadmap:
    """Alg. 1 `GenerateRoadmap`: sample, append the goals, connect, cost (module docstring).

    Args:
        terrain: the planning terrain, with the limits of `settings`.
        settings: `planning.roadmap`.
        goals_xy_m: (G, 2) goal positions (m); goal g's nodes carry goal index g.
        rng: the random generator of the sampling; default: seeded with `settings.seed`.
        power_model: the energy model (`power_model_from_settings(config.planning.energy,
            config.robot.mass_kg)`).

    Raises:
        GoalPlacementError: a goal the robot cannot stand on (all such goals named).
        RoadmapError: the heightmap is too small for the robot, or the terrain's clearance,
            tilt or residual limits are not those of `settings`.
    """
    limits = (
        ("clearance_m", terrain.clearance_m, settings.clearance_m),
        ("max_tilt_deg", math.degrees(terrain.max_tilt_rad), settings.max_tilt_deg),
        (
            "max_contact_residual_m",
            terrain.max_contact_residual_m,
            settings.max_contact_residual_m,
        ),
    )
    differ = [
        f"{name} {ours:g} ≠ {theirs:g}"
        for name, ours, theirs in limits
        if not math.isclose(ours, theirs, rel_tol=1e-12, abs_tol=1e-12)
    ]
    if differ:
        raise RoadmapError(
            "the planning terrain's limits differ from the roadmap settings: " + ", ".join(differ)
        )
    started = time.perf_counter()
    generator = rng if rng is not None else np.random.default_rng(settings.seed)
    goal_part, dropped = goal_nodes(terrain, settings, goals_xy_m)
    timings = {"goals_s": time.perf_counter() - started}
    mark = time.perf_counter()
    sampled, sampling = sample_nodes(terrain, settings, generator)
    timings["sample_s"] = time.perf_counter() - mark
    nodes = Nodes.concatenate([sampled, goal_part])
    edges, edge_report, edge_timings = connect_nodes(terrain, settings, power_model, nodes)
    timings.update(edge_timings)
    timings["total_s"] = time.perf_counter() - started
    report = BuildReport(
        sampling=sampling,
        goal_nodes=len(goal_part),
        goal_headings_dropped=dropped,
        edges=edge_report,
        timings_s=timings,
    )
    return Roadmap(
        nodes,
        edges,
        settings,
        curvature_limit_1pm(settings.max_steering_angle_deg, terrain.wheelbase_m),
        terrain.robot_radius_m,
        power_model,
        terrain.digest(),
        report,
    )


def build_roadmap_from_config(
    terrain_map: TerrainMap,
    config: SwagbotConfig,
    goals_xy_m: ArrayLike,
    rng: np.random.Generator | None = None,
) -> Roadmap:
    """`build_roadmap` with the terrain and power model of a `SwagbotConfig`."""
    from swagbot_hw.sim.energy import power_model_from_settings

    terrain = PlanningTerrain.from_config(terrain_map, config)
    power_model = power_model_from_settings(config.planning.energy, config.robot.mass_kg)
    return build_roadmap(terrain, config.planning.roadmap, goals_xy_m, rng, power_model=power_model)
