"""The long-term planner facade (§3.2): energy-optimal versus shortest tour on a hill,
curvature along the path, fixed start and end, goals added to a roadmap, replanning around
a new wall, the battery check, the local goal, and `swagbot plan`."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.mavlink_mission import MissionItem, MissionPlan, plan_to_json
from planning.clothoid_edge import curvature_limit_1pm, path_curvature_1pm
from planning.long_term import (
    LocalGoalTracker,
    LongTermPlanner,
    MissionInfeasible,
    Plan,
    assess_battery,
    local_goal,
)
from planning.roadmap import Roadmap
from planning.terrain_model import PlanningTerrain
from planning.tour import TourInfeasible
from swagbot_hw.config.loader import validate_config
from swagbot_hw.config.model import SwagbotConfig
from swagbot_hw.sim.terrain import Fence, Heightmap, TerrainMap

KAPPA_MAX = curvature_limit_1pm(35.0, 1.6)


def config_with(**sections: dict[str, Any]) -> SwagbotConfig:
    """The default config with some sections overridden (as a TOML file would)."""
    return validate_config(dict(sections))


def small_config(density: float = 400.0, **robot: Any) -> SwagbotConfig:
    overrides: dict[str, Any] = {"planning": {"roadmap": {"samples_per_100_m2": density}}}
    if robot:
        overrides["robot"] = robot
    return config_with(**overrides)


def hill(height_m: float = 3.5, sigma_m: float = 8.5) -> Heightmap:
    """A 60 × 40 m field with a Gaussian bump in its middle (steepest ≈ 14°)."""
    x = np.arange(121) * 0.5
    y = np.arange(81) * 0.5
    xx, yy = np.meshgrid(x, y)
    heights = height_m * np.exp(-((xx - 30.0) ** 2 + (yy - 20.0) ** 2) / (2.0 * sigma_m**2))
    return Heightmap(heights, (0.0, 0.0), 0.5)


def flat(size_m: tuple[float, float] = (60.0, 40.0)) -> Heightmap:
    return Heightmap.plane(size_m, 0.5, origin_m=(0.0, 0.0))


@pytest.fixture(scope="module")
def hill_planner() -> LongTermPlanner:
    planner = LongTermPlanner(TerrainMap(hill()), small_config(600.0))
    planner.build([[6.0, 20.0], [54.0, 20.0]])
    return planner


@pytest.fixture(scope="module")
def flat_planner() -> LongTermPlanner:
    planner = LongTermPlanner(TerrainMap(flat()), small_config(400.0))
    planner.build([[6.0, 20.0], [54.0, 20.0]])
    return planner


def heights_along(plan: Plan, heightmap: Heightmap) -> np.ndarray:
    return heightmap.height_at(plan.path_xy_yaw[:, 0], plan.path_xy_yaw[:, 1])


# --- energy versus distance ----------------------------------------------------------------------


def test_energy_optimal_path_goes_around_the_hill_where_the_shortest_goes_over(
    hill_planner: LongTermPlanner,
) -> None:
    start, goal = (6.0, 20.0, 0.0), [[54.0, 20.0]]
    energy = hill_planner.plan(start, goal, weight="energy_j")
    shortest = hill_planner.plan(start, goal, weight="length_m")
    top = hill()
    # The shortest path crosses the 3.5 m summit; the energy-optimal one stays on the flank.
    assert heights_along(shortest, top).max() > 3.0
    assert heights_along(energy, top).max() < 2.5
    assert energy.length_m > shortest.length_m
    assert energy.energy_j < shortest.energy_j
    # The figures are the sums of the legs' edges.
    assert energy.energy_j == pytest.approx(sum(leg.energy_j for leg in energy.legs))
    assert energy.tour_cost == pytest.approx(energy.energy_j)
    assert shortest.tour_cost == pytest.approx(shortest.length_m)
    assert energy.time_s == pytest.approx(energy.length_m / 1.0)


def test_curvature_stays_within_the_limit_along_the_whole_path(
    hill_planner: LongTermPlanner,
) -> None:
    plan = hill_planner.plan((6.0, 20.0, 0.3), [[54.0, 20.0], [30.0, 4.0]], end="start")
    assert plan.curvature_limit_1pm == pytest.approx(KAPPA_MAX)
    assert np.abs(plan.curvature_1pm).max() <= KAPPA_MAX + 1e-9
    assert plan.curvature_1pm.shape == (plan.path_xy_yaw.shape[0],)
    for leg in plan.legs:
        samples = plan.path_xy_yaw[leg.first_sample : leg.last_sample + 1]
        if samples.shape[0] < 3:
            continue
        # Between stops the path is smooth: the curvature of the sampled polyline agrees.
        numeric = path_curvature_1pm(samples[:, :2])
        assert np.abs(numeric).max() <= KAPPA_MAX * 1.02
        steps = np.hypot(*np.diff(samples[:, :2], axis=0).T)
        assert steps.max() <= hill_planner.roadmap.settings.edge_step_m + 1e-9
    # The path leaves at the start's heading and comes back to the start.
    assert plan.path_xy_yaw[0] == pytest.approx([6.0, 20.0, 0.3])
    assert plan.path_xy_yaw[-1, :2] == pytest.approx([6.0, 20.0])
    assert plan.returns_to_start


def test_the_path_is_the_roadmaps_route_path(hill_planner: LongTermPlanner) -> None:
    plan = hill_planner.plan((6.0, 20.0, 0.0), [[54.0, 20.0]])
    roadmap = hill_planner.roadmap
    goal = roadmap.goal_nodes(1)
    # The same clothoids sampled the same way: the last sample is one of the goal's nodes.
    end = plan.path_xy_yaw[-1]
    assert any(
        end == pytest.approx([roadmap.nodes.x_m[n], roadmap.nodes.y_m[n], roadmap.nodes.yaw_rad[n]])
        for n in goal
    )
    assert plan.s_m[0] == 0.0 and np.all(np.diff(plan.s_m) > 0)


# --- the tour ------------------------------------------------------------------------------------

FIVE_GOALS = [[10.0, 10.0], [50.0, 30.0], [15.0, 32.0], [45.0, 8.0], [30.0, 20.0]]


def brute_force(cost: np.ndarray, end: int | None) -> float:
    goals = range(1, cost.shape[0])
    best = math.inf
    for order in itertools.permutations(goals):
        if end is not None and order[-1] != end:
            continue
        route = (0, *order)
        best = min(best, sum(cost[a, b] for a, b in itertools.pairwise(route)))
    return best


def test_the_tour_keeps_a_fixed_start_and_end(flat_planner: LongTermPlanner) -> None:
    start = (5.0, 5.0, math.pi / 4)
    plan = flat_planner.plan(start, FIVE_GOALS, end="last")
    assert sorted(plan.order) == [0, 1, 2, 3, 4]
    assert plan.order[-1] == 4
    assert plan.legs[0].from_goal == -1
    assert plan.path_xy_yaw[0] == pytest.approx(start)
    assert plan.path_xy_yaw[-1, :2] == pytest.approx(FIVE_GOALS[4])
    for leg, goal in zip(plan.legs, plan.order, strict=True):
        assert plan.path_xy_yaw[leg.last_sample, :2] == pytest.approx(FIVE_GOALS[goal])
    assert plan.solver == "held-karp" and plan.optimal
    assert plan.tour_cost == pytest.approx(brute_force(plan.cost_matrix, end=5))

    free = flat_planner.plan(start, FIVE_GOALS)
    assert free.tour_cost == pytest.approx(brute_force(free.cost_matrix, end=None))
    assert free.tour_cost <= plan.tour_cost + 1e-9

    kept = flat_planner.plan(start, FIVE_GOALS, keep_order=True, end="last")
    assert kept.order == (0, 1, 2, 3, 4)
    assert kept.tour_cost >= plan.tour_cost - 1e-9


def test_keep_order_follows_the_config_when_not_given(flat_planner: LongTermPlanner) -> None:
    keeping = config_with(
        planning={
            "roadmap": {"samples_per_100_m2": 400.0},
            "long_term": {"reorder_goals": False},
        }
    )
    planner = LongTermPlanner(flat_planner.terrain_map, keeping, flat_planner.roadmap)
    assert planner.plan((5.0, 5.0), FIVE_GOALS).order == (0, 1, 2, 3, 4)
    assert planner.plan((5.0, 5.0), FIVE_GOALS, keep_order=False).order != (0, 1, 2, 3, 4)


def test_goals_missing_from_a_loaded_roadmap_are_added(
    flat_planner: LongTermPlanner, tmp_path: Path
) -> None:
    path = tmp_path / "roadmap.npz"
    base = LongTermPlanner(flat_planner.terrain_map, flat_planner.config, flat_planner.roadmap)
    base.save_roadmap(path)
    planner = LongTermPlanner.load(flat_planner.terrain_map, flat_planner.config, path)
    before = planner.roadmap
    plan = planner.plan((6.0, 20.0, 0.0), [[54.0, 20.0], [30.0, 33.0], [30.0, 33.0]])
    after = planner.roadmap
    assert after.goal_count == before.goal_count + 1  # one new place; the known goal reused
    assert after.n_edges > before.n_edges
    new_nodes = after.goal_nodes(before.goal_count)
    assert np.isin(new_nodes, after.edges.src).any() and np.isin(new_nodes, after.edges.dst).any()
    assert any("added" in note for note in plan.notes)
    # The two waypoints at one place: the second is reached at no cost.
    assert sorted(plan.order) == [0, 1, 2]
    assert min(leg.length_m for leg in plan.legs) == 0.0
    # Edges stay sorted and consistent: the file round trip checks them.
    planner.save_roadmap(path)
    assert Roadmap.load(path).n_edges == after.n_edges


def test_a_roadmap_of_another_terrain_is_refused(flat_planner: LongTermPlanner) -> None:
    from planning.roadmap import RoadmapError

    with pytest.raises(RoadmapError, match="another terrain"):
        LongTermPlanner(TerrainMap(hill()), flat_planner.config, flat_planner.roadmap)
    recovering = config_with(
        planning={
            "roadmap": {"samples_per_100_m2": 400.0},
            "long_term": {"recover_descent_energy": True},
        }
    )
    with pytest.raises(RoadmapError, match="energy model"):
        LongTermPlanner(flat_planner.terrain_map, recovering, flat_planner.roadmap)


# --- replanning ----------------------------------------------------------------------------------


def test_a_new_wall_prunes_edges_and_the_replan_goes_around_it(
    flat_planner: LongTermPlanner,
) -> None:
    planner = LongTermPlanner(flat_planner.terrain_map, flat_planner.config, flat_planner.roadmap)
    start, goal = (6.0, 20.0, 0.0), [[54.0, 20.0]]
    before = planner.plan(start, goal)
    wall = Fence(((30.0, 12.0), (30.0, 40.0)))
    walled = PlanningTerrain.from_config(TerrainMap(flat(), fences=(wall,)), flat_planner.config)
    assert walled.collides(before.path_xy_yaw[:, 0], before.path_xy_yaw[:, 1]).any()

    replan = planner.replan([wall], start, goal)
    assert replan.edges_removed > 0 and replan.nodes_removed > 0
    assert planner.roadmap.n_edges == flat_planner.roadmap.n_edges - replan.edges_removed
    path = replan.plan.path_xy_yaw
    assert not walled.collides(path[:, 0], path[:, 1]).any()
    assert path[:, 1].min() < 12.0 - 1.7  # around the wall's open end
    assert replan.plan.length_m > before.length_m
    assert replan.plan.path_xy_yaw[-1, :2] == pytest.approx(goal[0])


# --- the battery ---------------------------------------------------------------------------------


def test_an_infeasible_mission_is_refused_with_its_energy_estimate(
    flat_planner: LongTermPlanner,
) -> None:
    tiny = small_config(400.0, battery_capacity_wh=5.0)
    planner = LongTermPlanner(flat_planner.terrain_map, tiny, flat_planner.roadmap)
    plan = planner.plan((5.0, 5.0), FIVE_GOALS)
    with pytest.raises(MissionInfeasible) as refused:
        planner.check_battery(plan)
    message = str(refused.value)
    assert f"{plan.energy_j / 3.6e6:.3f} kWh" in message
    assert "available" in message and "20% reserve" in message
    assert refused.value.check.needed_j == plan.energy_j
    assert isinstance(refused.value, ValueError)
    # The default 1.97 kWh carries it, with the default 20 % reserve.
    check = flat_planner.check_battery(plan)
    assert check.ok and check.available_j == pytest.approx(1970.0 * 3600.0 * 0.8)
    assert not flat_planner.check_battery(plan, 0.5).margin_j < 0
    with pytest.raises(MissionInfeasible):
        flat_planner.check_battery(plan, state_of_charge_ratio=0.2)


def test_assess_battery_arithmetic() -> None:
    check = assess_battery(3.6e6, 3600.0, 3600.0, 2000.0, 0.75, 0.25)
    assert check.ok and check.available_j == pytest.approx(3.6e6)
    assert not assess_battery(3.7e6, 1.0, 1.0, 2000.0, 0.75, 0.25).ok
    with pytest.raises(ValueError, match="state_of_charge"):
        assess_battery(1.0, 1.0, 1.0, 2000.0, 1.5, 0.2)


# --- the local goal ------------------------------------------------------------------------------


def test_local_goal_moves_ahead_along_the_path_and_is_clamped_at_the_end(
    flat_planner: LongTermPlanner,
) -> None:
    plan = flat_planner.plan((6.0, 20.0, 0.0), [[54.0, 20.0]])
    tracker = flat_planner.local_goal_tracker(plan)
    assert tracker.ahead_m == 10.0
    first = tracker.update(plan.path_xy_yaw[0, :2])
    assert first.progress_s_m == pytest.approx(0.0, abs=1e-9)
    assert first.s_m == pytest.approx(10.0)
    k = int(np.searchsorted(plan.s_m, 10.0))
    assert math.dist((first.x_m, first.y_m), plan.path_xy_yaw[k, :2]) < 0.5
    # A robot beside the path at s = 20 m: the goal is 10 m further along.
    k = int(np.searchsorted(plan.s_m, 20.0))
    x, y, yaw = plan.path_xy_yaw[k]
    moved = tracker.update((x - 0.5 * math.sin(yaw), y + 0.5 * math.cos(yaw)))
    assert moved.progress_s_m == pytest.approx(plan.s_m[k], abs=0.05)
    assert moved.s_m == pytest.approx(moved.progress_s_m + 10.0)
    assert moved.cross_track_m == pytest.approx(0.5, abs=0.05)
    # Progress never goes back.
    assert tracker.update(plan.path_xy_yaw[0, :2]).progress_s_m == moved.progress_s_m
    near_end = tracker.update(plan.path_xy_yaw[-3, :2])
    assert near_end.at_end
    assert near_end.s_m == pytest.approx(plan.s_m[-1])
    assert (near_end.x_m, near_end.y_m) == pytest.approx(tuple(plan.path_xy_yaw[-1, :2]))


def _polyline_plan(points: np.ndarray) -> Plan:
    steps = np.hypot(*np.diff(points, axis=0).T)
    heading = np.arctan2(*np.diff(points, axis=0).T[::-1])
    path = np.column_stack([points, np.append(heading, heading[-1])])
    return Plan(
        order=(0,),
        returns_to_start=False,
        start_xy_yaw=(float(points[0, 0]), float(points[0, 1]), None),
        goals_xy_m=points[-1:].copy(),
        path_xy_yaw=path,
        curvature_1pm=np.zeros(points.shape[0]),
        s_m=np.concatenate([[0.0], np.cumsum(steps)]),
        legs=(),
        length_m=float(steps.sum()),
        energy_j=0.0,
        time_s=0.0,
        weight="energy_j",
        tour_cost=0.0,
        cost_matrix=np.zeros((2, 2)),
        solver="test",
        optimal=True,
        curvature_limit_1pm=KAPPA_MAX,
    )


def test_local_goal_does_not_jump_where_the_path_crosses_itself() -> None:
    # A loop: east 20 m, north 10, west 10, south 20 (crossing the first leg at x = 10).
    corners = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 10.0], [10.0, 10.0], [10.0, -10.0]])
    points = np.concatenate(
        [np.linspace(a, b, 41)[:-1] for a, b in itertools.pairwise(corners)] + [corners[-1:]]
    )
    plan = _polyline_plan(points)
    tracker = LocalGoalTracker(plan, ahead_m=5.0)
    goal = tracker.update((10.0, 0.0))  # at the crossing, early in the mission
    assert goal.progress_s_m == pytest.approx(10.0)
    assert (goal.x_m, goal.y_m) == pytest.approx((15.0, 0.0))
    tracker.progress_s_m = 45.0  # later, on the way back south
    later = tracker.update((10.0, 0.1))
    assert later.progress_s_m == pytest.approx(49.9, abs=1e-6)
    assert (later.x_m, later.y_m) == pytest.approx((10.0, -4.9), abs=1e-6)
    whole = local_goal(plan, (10.0, 0.0), 5.0, progress_s_m=0.0, window_m=100.0)
    assert whole.cross_track_m == pytest.approx(0.0)


# --- the command line ----------------------------------------------------------------------------


def run_plan(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "swagbot_hw.cli", "plan", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=cwd,
    )


@pytest.fixture(scope="module")
def field_files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("plan")
    Heightmap.plane((30.0, 24.0), 0.5, origin_m=(0.0, 0.0)).save_npz(folder / "field.npz")
    mission = {
        "format": "swagbot-local-mission",
        "waypoints": [[6.0, 6.0], [24.0, 18.0], [6.0, 18.0]],
        "keep_order": False,
    }
    (folder / "mission.json").write_text(json.dumps(mission), encoding="utf-8")
    return folder


SMALL = ("--set", "planning.roadmap.samples_per_100_m2=300")


def test_cli_prints_the_tour_and_writes_the_plan(field_files: Path) -> None:
    result = run_plan(
        "--terrain",
        "field.npz",
        "--mission",
        "mission.json",
        "--start",
        "4,12,0",
        "--out",
        "plan.json",
        *SMALL,
        cwd=field_files,
    )
    assert result.returncode == 0, result.stderr
    assert "tour (held-karp, optimal, for energy_j): start →" in result.stdout
    assert "kJ" in result.stdout and "Wh" in result.stdout
    assert "mission fits the battery" in result.stdout
    document = json.loads((field_files / "plan.json").read_text(encoding="utf-8"))
    assert document["format"] == "swagbot-plan/1"
    assert sorted(document["order"]) == [0, 1, 2]
    assert document["battery"]["fits"] is True
    path = document["path"]
    assert len(path["x_m"]) == len(path["curvature_1pm"]) > 10
    assert (path["x_m"][0], path["y_m"][0]) == (4.0, 12.0)


def test_cli_plans_the_robots_mission_file(field_files: Path) -> None:
    from control.localisation import Localisation

    settings = config_with(
        control={
            "localisation": {
                "origin": "config",
                "origin_lat_deg": -34.0,
                "origin_lon_deg": 150.7,
                "origin_height_m": 50.0,
            }
        }
    ).control.localisation
    frame = Localisation(settings)
    items = []
    for seq, (x, y) in enumerate([(6.0, 6.0), (24.0, 12.0)]):
        lat, lon, _ = frame.to_geodetic(x, y, 0.0)
        items.append(
            MissionItem(seq, 0, 16, 0.0, 2.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 50.0)
        )
    (field_files / "robot_mission.json").write_text(
        plan_to_json(MissionPlan(tuple(items))), encoding="utf-8"
    )
    origin = (
        '--set=control.localisation.origin="config"',
        "--set=control.localisation.origin_lat_deg=-34.0",
        "--set=control.localisation.origin_lon_deg=150.7",
        "--set=control.localisation.origin_height_m=50.0",
    )
    result = run_plan(
        "--terrain",
        "field.npz",
        "--mission",
        "robot_mission.json",
        "--out",
        "robot_plan.json",
        *SMALL,
        *origin,
        cwd=field_files,
    )
    assert result.returncode == 0, result.stderr
    document = json.loads((field_files / "robot_plan.json").read_text(encoding="utf-8"))
    waypoints = document["waypoints"]
    assert (waypoints[1]["x_m"], waypoints[1]["y_m"]) == pytest.approx((24.0, 12.0), abs=0.01)
    assert waypoints[1]["acceptance_radius_m"] == 2.0
    # Without a fixed origin a WGS-84 mission cannot be placed on the terrain.
    refused = run_plan(
        "--terrain", "field.npz", "--mission", "robot_mission.json", *SMALL, cwd=field_files
    )
    assert refused.returncode == 2
    assert "robot_mission.json" in refused.stderr and 'origin = "config"' in refused.stderr


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("{not json", "not JSON"),
        ('{"format": "something-else"}', "not a mission file"),
        ('{"format": "swagbot-local-mission", "waypoints": []}', "non-empty list"),
        ('{"format": "swagbot-local-mission", "waypoints": [[1, "a"]]}', "waypoints[0]"),
    ],
)
def test_cli_bad_mission_file_exits_2_naming_it(
    field_files: Path, content: str, problem: str
) -> None:
    (field_files / "bad.json").write_text(content, encoding="utf-8")
    result = run_plan("--terrain", "field.npz", "--mission", "bad.json", cwd=field_files)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("swagbot plan: bad.json: ") and problem in lines[0]


def test_cli_refuses_a_mission_beyond_the_battery(field_files: Path) -> None:
    result = run_plan(
        "--terrain",
        "field.npz",
        "--mission",
        "mission.json",
        "--set",
        "robot.battery_capacity_wh=1.0",
        *SMALL,
        cwd=field_files,
    )
    assert result.returncode == 2
    assert "mission refused" in result.stdout
    assert result.stderr.startswith("swagbot plan: mission.json: mission refused: it needs")


def test_a_walled_in_waypoint_is_named() -> None:
    pen = Fence(((40.0, 25.0), (50.0, 25.0), (50.0, 35.0), (40.0, 35.0), (40.0, 25.0)))
    planner = LongTermPlanner(TerrainMap(flat(), fences=(pen,)), small_config(300.0))
    with pytest.raises(TourInfeasible, match="no roadmap path from the start to waypoint 1"):
        planner.plan((6.0, 20.0, 0.0), [[20.0, 10.0], [45.0, 30.0]])
