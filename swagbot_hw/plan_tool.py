"""`swagbot plan`: the long-term planner offline, on a terrain file and a mission file.

    swagbot plan --terrain FILE --mission FILE.json [--obstacles FILE.json]
                 [--start X,Y[,YAW_DEG]] [--end free|start|last] [--keep-order]
                 [--weight energy|length] [--state-of-charge RATIO]
                 [--roadmap FILE.npz] [--save-roadmap FILE.npz]
                 [--out plan.json] [--plot plan.png] [--config FILE] [--set KEY=VALUE]...

Prints the tour, its length, energy (kJ and Wh) and time, and whether it fits the battery;
writes the path (`--out`, JSON) and a picture (`--plot`, matplotlib). Exit 0 when the plan
fits the battery; 2 (one line on stderr naming the file and the problem) for a bad argument
or file, a mission the roadmap cannot serve, or a mission the battery cannot carry (the plan
and the plot are still written, marked as refused). File formats: `docs/planning.md`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from swagbot_hw.errors import UsageError
from swagbot_hw.json_files import one_line, read_json_file

if TYPE_CHECKING:
    from planning.long_term import BatteryCheck, End, Plan
    from planning.roadmap import Roadmap, Weight
    from swagbot_hw.config.model import SwagbotConfig
    from swagbot_hw.sim.terrain import Heightmap, TerrainMap

HELP = "plan a mission's tour and reference path on a terrain (energy-optimal PRM, §3.2)"

LOCAL_MISSION_FORMAT = "swagbot-local-mission"
OBSTACLES_FORMAT = "swagbot-obstacles"
PLAN_FORMAT = "swagbot-plan/1"
#: The plot draws at most this many roadmap edges (a random subset beyond).
PLOT_MAX_EDGES = 60_000

FloatArray = npt.NDArray[np.float64]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `plan` options (the caller adds --config and --set)."""
    parser.add_argument(
        "--terrain",
        required=True,
        metavar="FILE",
        help="heightmap: .npz or .csv (docs/terrain.md)",
    )
    parser.add_argument(
        "--mission",
        required=True,
        metavar="FILE.json",
        help="mission: the robot's mission file (swagbot-mission/1, WGS-84) or "
        f"{LOCAL_MISSION_FORMAT} (local x, y)",
    )
    parser.add_argument(
        "--obstacles",
        metavar="FILE.json",
        help=f"obstacles and no-go areas ({OBSTACLES_FORMAT}, docs/planning.md)",
    )
    parser.add_argument(
        "--start",
        metavar="X,Y[,YAW_DEG]",
        help="the robot's pose in the local frame (m, m, °); default: at the first waypoint",
    )
    parser.add_argument(
        "--end",
        choices=("free", "start", "last"),
        help="where the tour ends: wherever is cheapest, back at the start, or at the last "
        "waypoint; default: the mission's, else free",
    )
    parser.add_argument(
        "--keep-order",
        action="store_true",
        help="visit the waypoints in the mission's order instead of reordering them",
    )
    parser.add_argument(
        "--weight",
        choices=("energy", "length"),
        default="energy",
        help="optimise the tour for energy (default) or for distance",
    )
    parser.add_argument(
        "--state-of-charge",
        type=float,
        default=1.0,
        metavar="RATIO",
        help="battery charge at the start, 0..1 (default 1)",
    )
    parser.add_argument(
        "--roadmap", metavar="FILE.npz", help="use this saved roadmap instead of building one"
    )
    parser.add_argument(
        "--save-roadmap",
        metavar="FILE.npz",
        help="write the roadmap used (with the mission's goals) here",
    )
    parser.add_argument("--out", metavar="FILE.json", help="write the plan and its path here")
    parser.add_argument(
        "--plot", metavar="FILE.png", help="draw terrain, roadmap, tour and path (matplotlib)"
    )


def run(args: argparse.Namespace, config: SwagbotConfig) -> int:
    """Plan and report; returns the exit code.

    Raises:
        UsageError: a bad argument or file, a mission the roadmap cannot serve or the battery
            cannot carry (the CLI prints it on one line and exits 2).
    """
    from planning.long_term import (
        LongTermPlanner,
        MissionInfeasible,
        StartPlacementError,
        format_duration,
    )
    from planning.roadmap import GoalPlacementError, RoadmapError
    from planning.tour import TourInfeasible

    if not (0.0 <= args.state_of_charge <= 1.0):
        raise UsageError(f"--state-of-charge {args.state_of_charge}: must be in [0, 1]")
    terrain_path = Path(args.terrain)
    mission_path = Path(args.mission)
    heightmap = load_heightmap(terrain_path)
    obstacles = load_obstacles(Path(args.obstacles)) if args.obstacles else {}
    terrain_map = terrain_map_of(heightmap, obstacles)
    mission = load_mission(mission_path, config)
    start = parse_start(args.start) if args.start else (*mission.goals_xy_m[0], None)
    end_name = args.end or mission.end
    end: End = {"free": None, "start": "start", "last": "last"}[end_name]
    keep_order: bool | None = True if (args.keep_order or mission.keep_order) else None
    weight: Weight = "energy_j" if args.weight == "energy" else "length_m"

    print(_describe_terrain(terrain_path, terrain_map))
    if args.roadmap:
        try:
            planner = LongTermPlanner.load(terrain_map, config, args.roadmap)
        except (RoadmapError, OSError) as error:
            raise UsageError(_named(args.roadmap, error)) from error
        print(
            f"roadmap: {planner.roadmap.n_nodes} nodes, {planner.roadmap.n_edges} edges, "
            f"loaded from {args.roadmap}"
        )
    else:
        planner = LongTermPlanner(terrain_map, config)
        try:
            report = planner.build(mission.goals_xy_m)
        except GoalPlacementError as error:
            raise UsageError(_named(mission_path, error)) from error
        except RoadmapError as error:
            raise UsageError(_named(terrain_path, error)) from error
        print(
            f"roadmap: {planner.roadmap.n_nodes} nodes, {planner.roadmap.n_edges} edges, "
            f"built in {report.timings_s.get('total_s', math.nan):.2f} s"
        )
    reordered = not (keep_order or not config.planning.long_term.reorder_goals)
    print(
        f"mission: {mission_path} ({mission.format}), {mission.goals_xy_m.shape[0]} waypoints; "
        f"start {_format_start(start)}; end {end_name}; "
        + ("reordered for " + args.weight if reordered else "mission order kept")
    )
    try:
        plan = planner.plan(
            start, mission.goals_xy_m, end=end, keep_order=keep_order, weight=weight
        )
    except (GoalPlacementError, TourInfeasible) as error:
        raise UsageError(_named(mission_path, error)) from error
    except StartPlacementError as error:
        raise UsageError(f"--start: {one_line(str(error))}") from error
    except RoadmapError as error:
        raise UsageError(_named(args.roadmap or terrain_path, error)) from error

    print(_format_tour(plan))
    speed = planner.roadmap.settings.planning_speed_mps
    print(
        f"total: {plan.length_m:.1f} m, {plan.energy_j / 1e3:.1f} kJ ({plan.energy_wh:.1f} Wh), "
        f"{format_duration(plan.time_s)} at {speed:g} m/s"
    )
    refused: MissionInfeasible | None = None
    try:
        check = planner.check_battery(plan, args.state_of_charge)
    except MissionInfeasible as error:
        refused, check = error, error.check
    print(f"battery: {check.message}")
    for note in plan.notes:
        print(f"note: {note}")

    if args.save_roadmap:
        try:
            planner.save_roadmap(args.save_roadmap)
        except OSError as error:
            raise UsageError(_named(args.save_roadmap, error)) from error
        print(f"wrote {args.save_roadmap}")
    if args.out:
        document = plan_document(plan, check, mission, terrain_path, mission_path)
        try:
            Path(args.out).write_text(json.dumps(document, indent=1) + "\n", encoding="utf-8")
        except OSError as error:
            raise UsageError(_named(args.out, error)) from error
        print(f"wrote {args.out}")
    if args.plot:
        plot_plan(Path(args.plot), terrain_map, planner.roadmap, plan, check)
        print(f"wrote {args.plot}")
    if refused is not None:
        raise UsageError(f"{mission_path}: {refused}")
    return 0


# --- inputs --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MissionWaypoints:
    """A mission file's waypoints in the local frame, with what it asks of the tour."""

    format: str
    goals_xy_m: FloatArray
    """(G, 2) x east, y north (m)."""
    keep_order: bool
    end: str
    """"free", "start" or "last"."""
    weed: tuple[bool, ...]
    acceptance_radius_m: tuple[float | None, ...]
    """Per waypoint (None: the local format carries none)."""


def load_heightmap(path: Path) -> Heightmap:
    """The heightmap of a `.npz` or `.csv` file.

    Raises:
        UsageError: another suffix, or the file is missing or malformed.
    """
    from swagbot_hw.sim.terrain import Heightmap, TerrainFileError

    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise UsageError(f"{path}: a heightmap must be a .npz or .csv file")
    try:
        return Heightmap.load_npz(path) if suffix == ".npz" else Heightmap.load_csv(path)
    except (TerrainFileError, OSError, ValueError, UnicodeDecodeError) as error:
        raise UsageError(_named(path, error)) from error


def load_obstacles(path: Path) -> dict[str, tuple[Any, ...]]:
    """The obstacles file (`swagbot-obstacles`): {"cylinders": (...), "boxes": (...),
    "fences": (...), "no_go": (...)} of `swagbot_hw.sim.terrain` objects.

    Raises:
        UsageError: the file is missing, not JSON, of another format or has a bad entry.
    """
    from swagbot_hw.sim.terrain import BoxObstacle, CylinderObstacle, Fence, NoGoArea

    data = read_json_file(path)
    if not isinstance(data, dict) or data.get("format") != OBSTACLES_FORMAT:
        raise UsageError(f'{path}: not an obstacles file ("format": "{OBSTACLES_FORMAT}")')
    kinds: dict[str, Any] = {
        "cylinders": CylinderObstacle,
        "boxes": BoxObstacle,
        "fences": Fence,
        "no_go": NoGoArea,
    }
    unknown = set(data) - {"format", *kinds}
    if unknown:
        raise UsageError(f"{path}: unknown key(s) {sorted(unknown)} (allowed: {sorted(kinds)})")
    result: dict[str, tuple[Any, ...]] = {}
    for key, kind in kinds.items():
        entries = data.get(key, [])
        if not isinstance(entries, list):
            raise UsageError(f"{path}: {key} must be a list")
        built = []
        for number, entry in enumerate(entries):
            try:
                if not isinstance(entry, dict):
                    raise TypeError("not an object")
                known = {f.name: f for f in dataclasses.fields(kind)}
                required = {
                    name
                    for name, f in known.items()
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                }
                if set(entry) - set(known):
                    raise ValueError(
                        f"unknown key(s) {sorted(set(entry) - set(known))} "
                        f"(allowed: {', '.join(known)})"
                    )
                if required - set(entry):
                    raise ValueError(f"missing key(s) {sorted(required - set(entry))}")
                fields = dict(entry)
                if "vertices_m" in fields:
                    fields["vertices_m"] = tuple(
                        (float(x), float(y)) for x, y in fields["vertices_m"]
                    )
                for name, value in fields.items():
                    if name not in ("vertices_m", "name", "reflectivity"):
                        fields[name] = float(value)
                        if not math.isfinite(fields[name]):
                            raise ValueError(f"{name} is not finite")
                built.append(kind(**fields))
            except (TypeError, ValueError) as error:
                raise UsageError(f"{path}: {key}[{number}]: {one_line(str(error))}") from error
        result[key] = tuple(built)
    return result


def load_mission(path: Path, config: SwagbotConfig) -> MissionWaypoints:
    """A mission file: the robot's (`swagbot-mission/1`, converted to the local frame with
    the config's localisation origin) or `swagbot-local-mission`.

    Raises:
        UsageError: the file is missing, malformed, has no waypoints, or is in WGS-84 while
            the config has no fixed origin (`control.localisation.origin = "config"`).
    """
    from drivers.mavlink_mission import FILE_FORMAT, plan_from_json

    data = read_json_file(path)
    kind = data.get("format") if isinstance(data, dict) else None
    if kind == FILE_FORMAT:
        localisation = config.control.localisation
        if localisation.origin != "config":
            raise UsageError(
                f"{path}: a {FILE_FORMAT} mission is in WGS-84; converting it to the local "
                'frame needs control.localisation.origin = "config" (with origin_lat_deg, '
                f'origin_lon_deg, origin_height_m), not "{localisation.origin}"'
            )
        try:
            mission_plan = plan_from_json(
                path.read_text(encoding="utf-8"), config.mavlink.max_mission_items_count
            )
        except ValueError as error:
            raise UsageError(_named(path, error)) from error
        from control.localisation import Localisation

        frame = Localisation(localisation)
        waypoints = mission_plan.waypoints(config.mavlink.default_acceptance_radius_m)
        if not waypoints:
            raise UsageError(f"{path}: the mission has no waypoint")
        local = [
            frame.to_local(w.latitude_deg, w.longitude_deg, w.altitude_m)[:2] for w in waypoints
        ]
        return MissionWaypoints(
            format=FILE_FORMAT,
            goals_xy_m=np.array(local, np.float64),
            keep_order=False,
            end="free",
            weed=tuple(w.weed for w in waypoints),
            acceptance_radius_m=tuple(w.acceptance_radius_m for w in waypoints),
        )
    if kind == LOCAL_MISSION_FORMAT:
        assert isinstance(data, dict)
        return _local_mission(path, data)
    raise UsageError(
        f'{path}: not a mission file ("format" must be "{FILE_FORMAT}" or "{LOCAL_MISSION_FORMAT}")'
    )


def _local_mission(path: Path, data: dict[str, Any]) -> MissionWaypoints:
    unknown = set(data) - {"format", "waypoints", "keep_order", "end"}
    if unknown:
        raise UsageError(
            f"{path}: unknown key(s) {sorted(unknown)} (allowed: format, waypoints, "
            "keep_order, end)"
        )
    raw = data.get("waypoints")
    if not isinstance(raw, list) or not raw:
        raise UsageError(f"{path}: waypoints must be a non-empty list of [x, y] (m)")
    points = []
    for number, point in enumerate(raw):
        if (
            not isinstance(point, list)
            or len(point) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in point)
            or not all(math.isfinite(v) for v in point)
        ):
            raise UsageError(f"{path}: waypoints[{number}] must be [x, y] in m, not {point!r}")
        points.append((float(point[0]), float(point[1])))
    keep_order = data.get("keep_order", False)
    if not isinstance(keep_order, bool):
        raise UsageError(f"{path}: keep_order must be true or false, not {keep_order!r}")
    end = data.get("end", "free")
    end = "free" if end is None else end
    if end not in ("free", "start", "last"):
        raise UsageError(f'{path}: end must be "free", "start", "last" or null, not {end!r}')
    count = len(points)
    return MissionWaypoints(
        format=LOCAL_MISSION_FORMAT,
        goals_xy_m=np.array(points, np.float64),
        keep_order=keep_order,
        end=end,
        weed=(False,) * count,
        acceptance_radius_m=(None,) * count,
    )


def parse_start(text: str) -> tuple[float, float, float | None]:
    """`X,Y` or `X,Y,YAW_DEG` → (x m, y m, yaw rad or None).

    Raises:
        UsageError: not two or three finite numbers.
    """
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError as error:
        raise UsageError(f"--start {text}: must be X,Y or X,Y,YAW_DEG (numbers)") from error
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--start {text}: must be X,Y or X,Y,YAW_DEG (finite numbers)")
    yaw = math.radians(values[2]) if len(values) == 3 else None
    return values[0], values[1], yaw


def terrain_map_of(heightmap: Heightmap, obstacles: dict[str, tuple[Any, ...]]) -> TerrainMap:
    from swagbot_hw.sim.terrain import TerrainMap

    return TerrainMap(
        heightmap,
        cylinders=obstacles.get("cylinders", ()),
        boxes=obstacles.get("boxes", ()),
        fences=obstacles.get("fences", ()),
        no_go=obstacles.get("no_go", ()),
    )


def _named(path: str | Path, error: BaseException) -> str:
    """`PATH: problem` on one line, without naming the path twice."""
    text = one_line(str(error))
    if isinstance(error, OSError) and error.strerror:
        text = error.strerror
    prefix = str(path)
    if text.startswith(prefix):
        text = text[len(prefix) :].lstrip(": ")
    return f"{prefix}: {text}"


# --- outputs -------------------------------------------------------------------------------------


def _describe_terrain(path: Path, terrain_map: TerrainMap) -> str:
    hm = terrain_map.heightmap
    x0, x1, y0, y1 = hm.extent_m
    obstacles = (
        len(terrain_map.cylinders) + len(terrain_map.boxes) + len(terrain_map.fences),
        len(terrain_map.no_go),
    )
    return (
        f"terrain: {path} ({x1 - x0:.1f} × {y1 - y0:.1f} m, relief {hm.relief_m:.2f} m, "
        f"steepest {math.degrees(hm.max_slope_rad):.1f}°), {obstacles[0]} obstacle(s), "
        f"{obstacles[1]} no-go area(s)"
    )


def _format_start(start: Sequence[float | None]) -> str:
    x, y, yaw = start
    assert x is not None and y is not None
    heading = "" if yaw is None else f", {math.degrees(yaw):.1f}°"
    return f"({x:.2f}, {y:.2f} m{heading})"


def _format_tour(plan: Plan) -> str:
    steps = ["start", *(str(g) for g in plan.order)]
    if plan.returns_to_start:
        steps.append("start")
    optimal = "optimal" if plan.optimal else "not proven optimal"
    lines = [f"tour ({plan.solver}, {optimal}, for {plan.weight}): " + " → ".join(steps)]
    lines.append("  leg  from   to     length_m  energy_kJ  time_s")
    for number, leg in enumerate(plan.legs, start=1):
        origin = "start" if leg.from_goal < 0 else str(leg.from_goal)
        target = "start" if leg.to_goal < 0 else str(leg.to_goal)
        lines.append(
            f"  {number:<4} {origin:<6} {target:<6} {leg.length_m:>8.1f} "
            f"{leg.energy_j / 1e3:>10.2f} {leg.time_s:>7.1f}"
        )
    return "\n".join(lines)


def plan_document(
    plan: Plan,
    check: BatteryCheck,
    mission: MissionWaypoints,
    terrain_path: Path,
    mission_path: Path,
) -> dict[str, Any]:
    """The `--out` JSON (`swagbot-plan/1`, docs/planning.md)."""
    document: dict[str, Any] = {
        "format": PLAN_FORMAT,
        "terrain": str(terrain_path),
        "mission": str(mission_path),
        "waypoints": [
            {
                "x_m": round(float(x), 4),
                "y_m": round(float(y), 4),
                "weed": weed,
                "acceptance_radius_m": radius,
            }
            for (x, y), weed, radius in zip(
                mission.goals_xy_m.tolist(),
                mission.weed,
                mission.acceptance_radius_m,
                strict=True,
            )
        ],
        "battery": {
            "fits": check.ok,
            "needed_wh": round(check.needed_j / 3600.0, 3),
            "available_wh": round(check.available_j / 3600.0, 3),
            "capacity_wh": check.capacity_wh,
            "state_of_charge_ratio": check.state_of_charge_ratio,
            "reserve_ratio": check.reserve_ratio,
            "message": check.message,
        },
    }
    document.update(plan.to_json())
    return document


def plot_plan(
    path: Path, terrain_map: TerrainMap, roadmap: Roadmap, plan: Plan, check: BatteryCheck
) -> None:
    """Draw the heightmap, obstacles, roadmap edges (chords, thin), path and tour to `path`.

    Raises:
        UsageError: matplotlib is not installed, or the file cannot be written.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Circle, Polygon
    except ImportError as error:
        raise UsageError(
            f"--plot {path}: needs matplotlib (pip install matplotlib in this venv)"
        ) from error

    hm = terrain_map.heightmap
    x0, x1, y0, y1 = hm.extent_m
    half = hm.resolution_m / 2.0
    figure, axes = plt.subplots(figsize=(10, 10 * (y1 - y0) / max(x1 - x0, 1e-9) + 1.0))
    image = axes.imshow(
        hm.heights_m,
        origin="lower",
        extent=(x0 - half, x1 + half, y0 - half, y1 + half),
        cmap="terrain",
        interpolation="bilinear",
    )
    figure.colorbar(image, ax=axes, label="height (m)", shrink=0.8)
    edges = roadmap.edges
    rows = np.arange(len(edges))
    subset = ""
    if rows.size > PLOT_MAX_EDGES:
        rows = np.sort(np.random.default_rng(0).choice(rows, PLOT_MAX_EDGES, replace=False))
        subset = f" ({PLOT_MAX_EDGES} of {len(edges)} edges drawn)"
    nodes = roadmap.nodes
    chords = np.stack(
        [
            np.column_stack([nodes.x_m[edges.src[rows]], nodes.y_m[edges.src[rows]]]),
            np.column_stack([nodes.x_m[edges.dst[rows]], nodes.y_m[edges.dst[rows]]]),
        ],
        axis=1,
    )
    axes.add_collection(LineCollection(list(chords), colors="0.25", linewidths=0.15, alpha=0.35))
    for cylinder in terrain_map.cylinders:
        axes.add_patch(Circle((cylinder.x_m, cylinder.y_m), cylinder.radius_m, color="black"))
    for box in terrain_map.all_boxes():
        c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
        hl, hw = box.length_m / 2.0, box.width_m / 2.0
        corners = [
            (box.x_m + c * u - s * v, box.y_m + s * u + c * v)
            for u, v in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
        ]
        axes.add_patch(Polygon(corners, closed=True, color="black"))
    for area in terrain_map.no_go:
        axes.add_patch(
            Polygon(area.vertices_m, closed=True, fill=False, hatch="//", edgecolor="red")
        )
    path_xy = plan.path_xy_yaw[:, :2]
    axes.plot(path_xy[:, 0], path_xy[:, 1], color="crimson", linewidth=1.8, label="path")
    goals = plan.goals_xy_m
    axes.scatter(goals[:, 0], goals[:, 1], s=60, color="gold", edgecolors="black", zorder=5)
    for visit, goal in enumerate(plan.order, start=1):
        axes.annotate(
            f"{visit}: wp {goal}",
            goals[goal],
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=8,
            zorder=6,
        )
    x, y, yaw = plan.start_xy_yaw
    axes.scatter([x], [y], marker="s", s=70, color="deepskyblue", edgecolors="black", zorder=6)
    if yaw is not None:
        axes.arrow(x, y, 2.0 * math.cos(yaw), 2.0 * math.sin(yaw), width=0.2, color="deepskyblue")
    axes.set_xlim(x0, x1)
    axes.set_ylim(y0, y1)
    axes.set_aspect("equal")
    axes.set_xlabel("x east (m)")
    axes.set_ylabel("y north (m)")
    fits = "fits the battery" if check.ok else "REFUSED: does not fit the battery"
    axes.set_title(
        f"{plan.weight} tour: {plan.length_m:.0f} m, {plan.energy_j / 1e3:.1f} kJ "
        f"({plan.energy_wh:.1f} Wh); {fits}\nroadmap {roadmap.n_nodes} nodes, "
        f"{roadmap.n_edges} edges{subset}",
        fontsize=10,
    )
    try:
        figure.savefig(path, dpi=150, bbox_inches="tight")
    except OSError as error:
        raise UsageError(_named(path, error)) from error
    finally:
        plt.close(figure)
