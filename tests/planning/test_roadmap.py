"""The long-term planner's roadmap (§3.2, Alg. 1): terrain relaxation and checks, clothoid
edges, rejection sampling, edge generation, costs, files and pruning."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from planning.clothoid_edge import (
    curvature_limit_1pm,
    fit_g1,
    fit_g1_reference,
    linearised_max_curvature_1pm,
    path_curvature_1pm,
    prefilter_bound_1pm,
    sample_clothoids,
    wrap_angle_rad,
)
from planning.roadmap import (
    EDGE_REJECTION_REASONS,
    GoalPlacementError,
    Roadmap,
    RoadmapError,
    RoadmapFileError,
    build_roadmap,
    evaluate_edges,
    relaxed_nodes,
    sample_margin_m,
    sample_nodes,
)
from planning.terrain_model import PlanningTerrain
from swagbot_hw.config.model import SwagbotConfig
from swagbot_hw.config.planning import EnergySettings, RoadmapSettings
from swagbot_hw.sim.energy import PowerModel, power_model_from_settings
from swagbot_hw.sim.terrain import (
    BoxObstacle,
    CylinderObstacle,
    Fence,
    Heightmap,
    NoGoArea,
    TerrainMap,
)

WHEELS = ((0.8, 0.9), (0.8, -0.9), (-0.8, 0.9), (-0.8, -0.9))
LIMIT = curvature_limit_1pm(35.0, 1.6)
SETTINGS = RoadmapSettings()
RADIUS = 1.5 + SETTINGS.clearance_m


@pytest.fixture(scope="module")
def power() -> PowerModel:
    return power_model_from_settings(EnergySettings(), 220.6)


def flat(size_m: float = 30.0) -> Heightmap:
    return Heightmap.plane((size_m, size_m), 0.5)


def planning_terrain(
    terrain_map: TerrainMap, settings: RoadmapSettings = SETTINGS
) -> PlanningTerrain:
    return PlanningTerrain(
        terrain_map,
        WHEELS,
        1.5,
        settings.clearance_m,
        settings.max_tilt_deg,
        settings.max_contact_residual_m,
    )


def small_roadmap(terrain_map: TerrainMap, power: PowerModel, **overrides: object) -> Roadmap:
    settings = SETTINGS.model_copy(update=overrides)
    return build_roadmap(
        planning_terrain(terrain_map, settings),
        settings,
        [(-8.0, -8.0), (8.0, 8.0)],
        np.random.default_rng(7),
        power_model=power,
    )


@pytest.fixture(scope="module")
def flat_roadmap(power: PowerModel) -> Roadmap:
    return small_roadmap(TerrainMap(flat()), power)


# --- terrain model ----------------------------------------------------------------------------


def test_config_gives_the_wheels_and_the_wheelbase() -> None:
    terrain = PlanningTerrain.from_config(TerrainMap(flat()), SwagbotConfig())
    assert terrain.wheel_xy_m.tolist() == [list(w) for w in WHEELS]
    assert terrain.wheelbase_m == pytest.approx(1.6)
    assert terrain.robot_radius_m == pytest.approx(RADIUS)
    assert curvature_limit_1pm(35.0, terrain.wheelbase_m) == pytest.approx(0.43763, abs=1e-5)


def test_relaxation_on_a_plane_gives_its_height_roll_and_pitch() -> None:
    slope = math.tan(math.radians(8.0))
    terrain = planning_terrain(TerrainMap(Heightmap.plane((30.0, 30.0), 0.5, slope_x=slope)))
    pose = terrain.relax([2.0, 2.0], [1.0, 1.0], [0.0, math.pi / 2])
    assert pose.z_m == pytest.approx([2.0 * slope, 2.0 * slope])
    # Facing uphill the nose is up (REP-103 pitch negative); facing north uphill is to the
    # right, so the left side is down (roll negative).
    assert pose.pitch_rad[0] == pytest.approx(-math.radians(8.0))
    assert pose.roll_rad[0] == pytest.approx(0.0, abs=1e-12)
    assert pose.roll_rad[1] == pytest.approx(-math.radians(8.0))
    assert pose.tilt_rad == pytest.approx([math.radians(8.0)] * 2)
    assert pose.residual_m == pytest.approx([0.0, 0.0], abs=1e-12)
    assert np.all(terrain.is_stable(pose))


def test_twist_and_ridge_show_as_contact_residual() -> None:
    x = np.arange(-10.0, 10.01, 0.1)
    twisted = 0.1 * x[None, :] * x[:, None]  # h = 0.1·x·y: twist τ = 4·0.1·0.8·0.9
    terrain = planning_terrain(TerrainMap(Heightmap(twisted, (-10.0, -10.0), 0.1)))
    pose = terrain.relax(0.0, 0.0, 0.0)
    assert float(pose.residual_m) == pytest.approx(0.1 * 4 * 0.8 * 0.9 / 4, rel=1e-6)
    ridge = np.where(np.abs(x) < 0.3, 0.2, 0.0)[None, :] * np.ones((x.size, 1))
    terrain = planning_terrain(TerrainMap(Heightmap(ridge, (-10.0, -10.0), 0.1)))
    pose = terrain.relax(0.0, 0.0, 0.0)
    assert float(pose.residual_m) == pytest.approx(0.2)
    assert not terrain.is_stable(pose)


def test_a_box_is_its_rotated_rectangle_not_its_bounding_circle() -> None:
    box = BoxObstacle(0.0, 0.0, 4.0, 1.0, 1.0, yaw_rad=math.pi / 4)
    terrain = planning_terrain(TerrainMap(flat(), boxes=(box,)))
    along, across = np.array([1.0, 1.0]) / math.sqrt(2), np.array([-1.0, 1.0]) / math.sqrt(2)
    # Beside the long side: R + half width away is free, just inside it is not.
    beside = across * (0.5 + RADIUS + 0.01), across * (0.5 + RADIUS - 0.01)
    assert terrain.collides(*np.array(beside).T).tolist() == [False, True]
    # Off a corner, diagonally: inside the bounding circle of radius √(2² + 0.5²) + R.
    corner = 2.0 * along + 0.5 * across
    out = corner + (along + across) / math.sqrt(2) * (RADIUS + 0.01)
    assert math.hypot(*out) < math.hypot(2.0, 0.5) + RADIUS
    assert not terrain.collides(out[0], out[1])


def test_no_go_area_is_grown_by_the_radius_and_the_map_edge_is_a_wall() -> None:
    square = NoGoArea(((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)))
    terrain = planning_terrain(TerrainMap(flat(), no_go=(square,)))
    check = terrain.check([2.0, 4.0 + RADIUS - 0.01, 4.0 + RADIUS + 0.01], [2.0, 2.0, 2.0], 0.0)
    assert check.no_go.tolist() == [True, True, False]
    x_max = terrain.heightmap.extent_m[1]
    assert terrain.collides([x_max - RADIUS + 0.01, x_max - RADIUS - 0.01], 0.0).tolist() == [
        True,
        False,
    ]


# --- clothoid edges ---------------------------------------------------------------------------


def test_clothoid_meets_both_poses_and_matches_pyclothoids() -> None:
    rng = np.random.default_rng(1)
    n = 400
    x0, y0 = rng.uniform(-5, 5, n), rng.uniform(-5, 5, n)
    bearing, distance = rng.uniform(-np.pi, np.pi, n), rng.uniform(0.5, 4.0, n)
    x1, y1 = x0 + distance * np.cos(bearing), y0 + distance * np.sin(bearing)
    th0 = bearing + rng.uniform(-1.0, 1.0, n)
    th1 = bearing + rng.uniform(-1.0, 1.0, n)
    ours = fit_g1(x0, y0, th0, x1, y1, th1)
    reference = fit_g1_reference(x0, y0, th0, x1, y1, th1)
    assert ours.valid.all() and reference.valid.all()
    np.testing.assert_allclose(ours.kappa0_1pm, reference.kappa0_1pm, atol=1e-9)
    np.testing.assert_allclose(ours.dkappa_1pm2, reference.dkappa_1pm2, atol=1e-9)
    np.testing.assert_allclose(ours.length_m, reference.length_m, rtol=1e-10)
    samples = sample_clothoids(ours, 0.5)
    first, last = samples.offsets[:-1], samples.offsets[1:] - 1
    np.testing.assert_allclose(samples.x_m[first], x0, atol=1e-12)
    np.testing.assert_allclose(samples.y_m[last], y1, atol=1e-9)
    np.testing.assert_allclose(samples.x_m[last], x1, atol=1e-9)
    assert np.abs(wrap_angle_rad(samples.heading_rad[last] - th1)).max() < 1e-9
    spacing = ours.length_m / (np.diff(samples.offsets) - 1)
    assert spacing.max() <= 0.5 + 1e-12


def test_curvature_limit_refuses_a_tight_turn_and_accepts_a_gentle_one(power: PowerModel) -> None:
    tight = fit_g1(0.0, 0.0, 0.0, 1.0, 1.0, math.pi / 2)  # a quarter circle of radius 1 m
    gentle = fit_g1(0.0, 0.0, 0.0, 4.0, 0.5, 0.25)
    assert float(tight.max_curvature_1pm[0]) == pytest.approx(1.0, rel=1e-6)
    assert float(gentle.max_curvature_1pm[0]) < LIMIT
    terrain = planning_terrain(TerrainMap(flat()))
    nodes = relaxed_nodes(terrain, [0.0, 1.0, 4.0], [0.0, 1.0, 0.5], [0.0, math.pi / 2, 0.25])
    evaluation = evaluate_edges(terrain, SETTINGS, power, nodes, [0, 0], [1, 2])
    assert [EDGE_REJECTION_REASONS[r] if r >= 0 else "ok" for r in evaluation.reason] == [
        "curvature",
        "ok",
    ]


@pytest.mark.parametrize("half_width_rad", [math.pi - 1e-3, 0.6])
def test_prefilter_never_refuses_a_feasible_pair(half_width_rad: float) -> None:
    # The problem scales with the chord: with d = 1 m the limit is κ_max·d.
    angles = np.linspace(-half_width_rad, half_width_rad, 161)
    phi0, phi1 = (a.ravel() for a in np.meshgrid(angles, angles))
    keep = np.abs(phi1 - phi0) <= math.pi
    phi0, phi1 = phi0[keep], phi1[keep]
    zero = np.zeros_like(phi0)
    exact = fit_g1(zero, zero, phi0, zero + 1.0, zero, phi1).max_curvature_1pm
    estimate = linearised_max_curvature_1pm(1.0, phi0, phi1)
    for limit_times_chord in (0.2, 0.5, 0.75, 1.0, 1.5, 1.75, 2.0, 2.5, 3.5, 5.0):
        feasible = exact <= limit_times_chord
        assert feasible.any()
        bound = prefilter_bound_1pm(1.0, limit_times_chord)
        assert np.all(estimate[feasible] <= bound), limit_times_chord
    assert np.isinf(prefilter_bound_1pm(1.0, 5.01))


def test_every_kept_edge_is_within_the_curvature_limit(flat_roadmap: Roadmap) -> None:
    roadmap = flat_roadmap
    assert roadmap.n_edges > 1000
    assert np.all(roadmap.edges.max_curvature_1pm <= LIMIT)
    samples = sample_clothoids(roadmap.edge_clothoids(), 0.1)
    for k in range(0, roadmap.n_edges, 7):
        path = samples.of(k)
        assert np.abs(path_curvature_1pm(path[:, :2])).max() <= LIMIT * (1 + 1e-3)
    last = samples.offsets[1:] - 1
    nodes = roadmap.nodes
    np.testing.assert_allclose(samples.x_m[last], nodes.x_m[roadmap.edges.dst], atol=1e-9)
    np.testing.assert_allclose(samples.y_m[last], nodes.y_m[roadmap.edges.dst], atol=1e-9)


def test_edges_are_directed_and_the_graph_is_usable(flat_roadmap: Roadmap) -> None:
    roadmap = flat_roadmap
    edges = roadmap.edges
    assert np.all(np.diff(edges.src * roadmap.n_nodes + edges.dst) > 0)  # sorted, no duplicates
    graph = roadmap.csr("energy_j")
    assert graph.shape == (roadmap.n_nodes, roadmap.n_nodes)
    k = roadmap.n_edges // 2
    src, dst = int(edges.src[k]), int(edges.dst[k])
    assert graph[src, dst] == edges.energy_j[k]
    assert roadmap.csr("length_m")[src, dst] == edges.length_m[k]
    assert edges.time_s[k] == pytest.approx(edges.length_m[k] / SETTINGS.planning_speed_mps)
    path = roadmap.edge_path(src, dst)
    assert path[0].tolist() == pytest.approx(
        [roadmap.nodes.x_m[src], roadmap.nodes.y_m[src], roadmap.nodes.yaw_rad[src]]
    )
    # On the flat, energy is (μ m g + P_static / v) per metre.
    model = roadmap.power_model
    per_metre = (
        model.rolling_friction_coeff * model.mass_kg * model.gravity_mps2
        + model.static_power_w / SETTINGS.planning_speed_mps
    )
    np.testing.assert_allclose(edges.energy_j, per_metre * edges.length_m, rtol=1e-12)
    for goal in (0, 1):
        goal_nodes = roadmap.goal_nodes(goal)
        assert goal_nodes.size == SETTINGS.goal_headings_count
        assert np.all(roadmap.nodes.is_goal[goal_nodes])
    report = roadmap.report
    assert report is not None and report.sampling.complete
    assert report.edges.kept == roadmap.n_edges


def test_a_route_path_joins_its_edges_and_turns_on_the_spot_at_goals(
    flat_roadmap: Roadmap,
) -> None:
    roadmap = flat_roadmap
    graph = roadmap.csr("length_m")
    start, goal = roadmap.goal_nodes(0), roadmap.goal_nodes(1)
    distance, previous = dijkstra(graph, indices=int(start[0]), return_predecessors=True)
    end = int(goal[np.argmin(distance[goal])])
    assert np.isfinite(distance[end])
    route = [end]
    while route[-1] != start[0]:
        route.append(int(previous[route[-1]]))
    route = [int(start[1]), *route[::-1]]  # arrive at goal 0 at another heading, turn, leave
    path = roadmap.route_path(route)
    assert path[0, :2] == pytest.approx([roadmap.nodes.x_m[start[0]], roadmap.nodes.y_m[start[0]]])
    assert path[-1, :2] == pytest.approx([roadmap.nodes.x_m[end], roadmap.nodes.y_m[end]])
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert steps.max() <= SETTINGS.edge_step_m + 1e-9
    length = sum(
        roadmap.edges.clothoid_length_m[roadmap.edge_index(a, b)]
        for a, b in itertools.pairwise(route[1:])
    )
    assert length == pytest.approx(distance[end], rel=1e-9)
    with pytest.raises(RoadmapError, match="no edge"):
        roadmap.route_path([int(start[0]), int(goal[0])])


def test_terrain_limits_must_match_the_settings(power: PowerModel) -> None:
    terrain = planning_terrain(TerrainMap(flat()))
    settings = SETTINGS.model_copy(update={"max_tilt_deg": 10.0})
    with pytest.raises(RoadmapError, match="max_tilt_deg 15 ≠ 10"):
        build_roadmap(terrain, settings, [], power_model=power)


# --- energy -----------------------------------------------------------------------------------


def test_uphill_costs_more_than_flat_and_flat_more_than_downhill(power: PowerModel) -> None:
    grid = np.arange(-20.0, 20.01, 0.25)
    bump = 2.0 * np.exp(-(grid[None, :] ** 2 + grid[:, None] ** 2) / (2 * 8.0**2))
    hill = planning_terrain(TerrainMap(Heightmap(bump, (-20.0, -20.0), 0.25)))
    plain = planning_terrain(TerrainMap(Heightmap(np.zeros_like(bump), (-20.0, -20.0), 0.25)))
    x, y = [-11.0, -7.5, -7.5, -11.0], [0.0, 0.3, 0.3, 0.0]
    yaw = [0.0, 0.1, math.pi + 0.1, math.pi]  # 0 → 1 climbs east, 2 → 3 comes back down
    costs = {}
    for name, terrain in (("hill", hill), ("flat", plain)):
        nodes = relaxed_nodes(terrain, x, y, yaw)
        evaluation = evaluate_edges(terrain, SETTINGS, power, nodes, [0, 2], [1, 3])
        assert evaluation.ok.all()
        costs[name] = evaluation, nodes
    (on_hill, nodes), (on_flat, _) = costs["hill"], costs["flat"]
    up, down = on_hill.energy_j
    level = on_flat.energy_j
    assert level[0] == pytest.approx(level[1], rel=1e-9)  # mirror images
    assert up > level[0] and level[1] > down
    # The model's identities: Σ sin ε·Δs = Δz and Σ cos ε·Δs = the plan length, so climbing
    # Δz adds m·g·Δz (plus static power over the longer surface path); descending returns it.
    rise = np.array([nodes.z_m[1] - nodes.z_m[0], nodes.z_m[3] - nodes.z_m[2]])
    assert rise[0] > 0.4 and rise[1] < -0.4
    weight_n = power.mass_kg * power.gravity_mps2
    static = power.static_power_w / SETTINGS.planning_speed_mps
    longer = on_hill.length_m - on_flat.length_m
    assert np.all(longer > 0)
    np.testing.assert_allclose(
        on_hill.energy_j, level + weight_n * rise + static * longer, rtol=1e-9
    )


# --- sampling ---------------------------------------------------------------------------------


def test_sampling_keeps_no_node_in_an_obstacle_or_on_a_steep_slope() -> None:
    grid = np.arange(-15.0, 15.01, 0.5)
    ramp = np.where(grid > 5.0, (grid - 5.0) * math.tan(math.radians(30.0)), 0.0)
    heights = np.broadcast_to(ramp[None, :], (grid.size, grid.size))
    world = TerrainMap(
        Heightmap(heights, (-15.0, -15.0), 0.5),
        cylinders=(CylinderObstacle(-6.0, 6.0, 1.0, 2.0),),
        boxes=(BoxObstacle(-6.0, -6.0, 3.0, 2.0, 1.0),),
        fences=(Fence(((0.0, -15.0), (0.0, -2.0))),),
        no_go=(NoGoArea(((-12.0, -2.0), (-9.0, -2.0), (-9.0, 2.0), (-12.0, 2.0))),),
    )
    terrain = planning_terrain(world)
    settings = SETTINGS.model_copy(update={"samples_count": 3000})
    nodes, report = sample_nodes(terrain, settings, np.random.default_rng(3))
    assert report.complete and len(nodes) == 3000
    assert report.attempts == 3000 + sum(report.rejected.values())
    assert all(report.rejected[k] > 0 for k in ("no_go", "obstacle", "tilt"))
    x, y = nodes.x_m, nodes.y_m
    assert np.all(np.hypot(x + 6.0, y - 6.0) >= 1.0 + RADIUS)
    gap_x = np.maximum(np.abs(x + 6.0) - 1.5, 0.0)
    gap_y = np.maximum(np.abs(y + 6.0) - 1.0, 0.0)
    assert np.all(np.hypot(gap_x, gap_y) >= RADIUS)
    fence_gap_y = np.maximum(np.abs(y + 8.5) - 6.5 - 0.05, 0.0)
    assert np.all(np.hypot(np.maximum(np.abs(x) - 0.05, 0.0), fence_gap_y) >= RADIUS)
    no_go_x = np.maximum(np.abs(x + 10.5) - 1.5, 0.0)
    no_go_y = np.maximum(np.abs(y) - 2.0, 0.0)
    assert np.all(np.hypot(no_go_x, no_go_y) >= RADIUS)
    # All four wheels on the 30° ramp would tilt the robot by 30°.
    cos_yaw, sin_yaw = np.cos(nodes.yaw_rad), np.sin(nodes.yaw_rad)
    wheel_x = (
        x[:, None]
        + cos_yaw[:, None] * np.array([0.8, 0.8, -0.8, -0.8])
        - sin_yaw[:, None] * np.array([0.9, -0.9, 0.9, -0.9])
    )
    assert np.all(wheel_x.min(axis=1) < 5.0)
    assert np.all(terrain.relax(x, y, nodes.yaw_rad).tilt_rad <= math.radians(15.0))


def test_density_sets_the_sample_count() -> None:
    terrain = planning_terrain(TerrainMap(flat(20.0)))
    settings = SETTINGS.model_copy(update={"samples_per_100_m2": 50.0})
    _, report = sample_nodes(terrain, settings, np.random.default_rng(0))
    standable = (20.0 - 2 * RADIUS) ** 2
    assert report.requested == round(50.0 * standable / 100)


def test_a_goal_the_robot_cannot_stand_on_is_named(power: PowerModel) -> None:
    world = TerrainMap(flat(), cylinders=(CylinderObstacle(5.0, 5.0, 0.5, 1.0),))
    with pytest.raises(
        GoalPlacementError, match=r"goal 1: at \(5\.50, 5\.00\) m: .*obstacle"
    ) as err:
        build_roadmap(
            planning_terrain(world),
            SETTINGS,
            [(-5.0, -5.0), (5.5, 5.0), (0.0, 0.0)],
            power_model=power,
        )
    assert set(err.value.problems) == {1}


# --- collisions along edges -------------------------------------------------------------------


def test_an_edge_never_passes_through_a_wall(power: PowerModel) -> None:
    wall = Fence(((0.0, -15.0), (0.0, 15.0)))
    open_field = planning_terrain(TerrainMap(flat()))
    walled = planning_terrain(TerrainMap(flat(), fences=(wall,)))
    # Both nodes keep R + 0.1 m from the 0.1 m thick wall: only the edge crosses it.
    x = [-(RADIUS + 0.15), RADIUS + 0.15]
    for terrain, expected in ((open_field, "ok"), (walled, "obstacle")):
        nodes = relaxed_nodes(terrain, x, [0.0, 0.0], [0.0, 0.0])
        assert not terrain.collides(nodes.x_m, nodes.y_m).any()
        reason = evaluate_edges(terrain, SETTINGS, power, nodes, [0], [1]).reason[0]
        assert (EDGE_REJECTION_REASONS[reason] if reason >= 0 else "ok") == expected
    roadmap = small_roadmap(TerrainMap(flat(), fences=(wall,)), power, samples_count=2500)
    side = np.sign(roadmap.nodes.x_m)
    assert roadmap.n_edges > 500
    assert np.all(side[roadmap.edges.src] == side[roadmap.edges.dst])
    samples = sample_clothoids(roadmap.edge_clothoids(), 0.05)
    assert np.abs(samples.x_m).min() >= RADIUS + 0.05 - 1e-9


def test_sample_margin_covers_the_band_between_samples() -> None:
    assert sample_margin_m(RADIUS, 0.5) == pytest.approx(math.hypot(RADIUS, 0.25) - RADIUS)
    assert sample_margin_m(RADIUS, 0.5, LIMIT) == pytest.approx(0.0320, abs=1e-4)
    # Brute force: discs of R centred anywhere on an arc of curvature κ between two samples
    # stay inside the two grown discs at the samples.
    h, kappa = 0.5, LIMIT
    margin = sample_margin_m(RADIUS, h, kappa)
    s = np.linspace(0.0, h, 41)
    centre = np.stack([np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa], axis=1)
    angle = np.linspace(0.0, 2 * np.pi, 721)
    rim = centre[:, None, :] + RADIUS * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    ends = centre[[0, -1]]
    distance = np.linalg.norm(rim[:, :, None, :] - ends[None, None, :, :], axis=-1).min(axis=-1)
    assert distance.max() <= RADIUS + margin


# --- files ------------------------------------------------------------------------------------


def test_save_and_load_round_trip_exactly(flat_roadmap: Roadmap, tmp_path: Path) -> None:
    path = tmp_path / "roadmap.npz"
    flat_roadmap.save(path)
    loaded = Roadmap.load(path)
    for name in ("x_m", "y_m", "yaw_rad", "z_m", "roll_rad", "pitch_rad", "is_goal", "goal_index"):
        original = getattr(flat_roadmap.nodes, name)
        assert np.array_equal(getattr(loaded.nodes, name), original)
        assert getattr(loaded.nodes, name).dtype == original.dtype
    for name in ("src", "dst", "length_m", "time_s", "energy_j", "max_curvature_1pm"):
        assert np.array_equal(getattr(loaded.edges, name), getattr(flat_roadmap.edges, name))
    assert loaded.settings == flat_roadmap.settings
    assert loaded.power_model == flat_roadmap.power_model
    assert loaded.report == flat_roadmap.report
    assert loaded.terrain_digest == flat_roadmap.terrain_digest
    assert loaded.curvature_limit_1pm == flat_roadmap.curvature_limit_1pm
    k = loaded.n_edges // 3
    src, dst = int(loaded.edges.src[k]), int(loaded.edges.dst[k])
    assert np.array_equal(loaded.edge_path(src, dst), flat_roadmap.edge_path(src, dst))


def test_a_file_of_another_version_is_refused(flat_roadmap: Roadmap, tmp_path: Path) -> None:
    path = tmp_path / "roadmap.npz"
    flat_roadmap.save(path)
    with np.load(path) as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays["format_version"] = np.int64(99)
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(RoadmapFileError, match="format version 99"):
        Roadmap.load(tmp_path / "future.npz")
    np.savez(tmp_path / "other.npz", heights_m=np.zeros((2, 2)))
    with pytest.raises(RoadmapFileError, match="not a roadmap file"):
        Roadmap.load(tmp_path / "other.npz")
    (tmp_path / "notes.txt").write_text("not an archive\n", encoding="utf-8")
    with pytest.raises(RoadmapFileError, match="not a roadmap file"):
        Roadmap.load(tmp_path / "notes.txt")
    arrays["format_version"] = np.int64(1)
    arrays["edge_dst"] = arrays["edge_dst"] + 10**6
    np.savez(tmp_path / "broken.npz", **arrays)
    with pytest.raises(RoadmapFileError, match="names a node that does not exist"):
        Roadmap.load(tmp_path / "broken.npz")


# --- pruning ----------------------------------------------------------------------------------


def test_prune_removes_exactly_what_a_new_obstacle_blocks(flat_roadmap: Roadmap) -> None:
    roadmap = flat_roadmap
    centre, radius = (2.0, -3.0), 1.0
    new_world = PlanningTerrain(
        TerrainMap(flat(), cylinders=(CylinderObstacle(*centre, radius, 1.0),)),
        WHEELS,
        1.5,
        SETTINGS.clearance_m,
        SETTINGS.max_tilt_deg,
        SETTINGS.max_contact_residual_m,
    )
    result = roadmap.prune(new_world.collides)
    samples = sample_clothoids(roadmap.edge_clothoids(), SETTINGS.edge_step_m)
    near = np.hypot(samples.x_m - centre[0], samples.y_m - centre[1]) < radius + RADIUS
    near |= new_world.collides(samples.x_m, samples.y_m)  # the map edge too
    crossing = np.maximum.reduceat(near.astype(np.int8), samples.offsets[:-1]) > 0
    assert 0 < crossing.sum() < roadmap.n_edges
    assert result.edges_removed == int(crossing.sum())
    assert result.roadmap.n_edges == roadmap.n_edges - result.edges_removed
    blocked_nodes = np.hypot(roadmap.nodes.x_m - centre[0], roadmap.nodes.y_m - centre[1]) < (
        radius + RADIUS
    )
    assert result.nodes_removed == int(blocked_nodes.sum()) > 0
    assert np.all(result.node_map[blocked_nodes] == -1)
    assert result.goals_lost == ()
    # The kept edges are the same edges, renumbered.
    kept = ~crossing
    old_src, old_dst = roadmap.edges.src[kept], roadmap.edges.dst[kept]
    assert np.array_equal(result.roadmap.edges.src, result.node_map[old_src])
    assert np.array_equal(result.roadmap.edges.dst, result.node_map[old_dst])
    assert np.array_equal(result.roadmap.edges.energy_j, roadmap.edges.energy_j[kept])
