"""The driving scenarios' worlds, shared by the bench (`swagbot bench`) and the lock-step
simulation (`swagbot sim run`): what the robot is asked to do and what it drives through.

A `WorldSpec` is pure data built from the config and the seed: the mission the ground
station uploads, the polyline the true pose is measured against, the terrain, the crowd's
area and the mission truth. The same seed gives the same world in both engines, which is what
lets their reports be compared.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pymap3d

from control import reference_paths
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.messages import Mission, Waypoint
from swagbot_hw.sim.crowd import FieldBounds
from swagbot_hw.sim.terrain import Heightmap

#: Mission waypoints are taken from the reference path every this many metres.
WAYPOINT_SPACING_M = 1.0
#: Acceptance radius of the course's waypoints (m).
COURSE_ACCEPTANCE_M = 0.5
#: The `crowd` scenario: a 40 m course through a crowd in a 20 × 30 m area starting 5 m ahead.
CROWD_COURSE_M = 40.0
CROWD_AREA_M = (20.0, 30.0)
CROWD_AREA_AHEAD_M = 5.0
#: Crowd area of the `mission` scenario: the waypoints' bounding box grown by this (m).
MISSION_CROWD_MARGIN_M = 10.0
#: Tracking samples stop this far before a course's end (m): the stop at the goal.
COURSE_END_MARGIN_M = 2.0


@dataclass(frozen=True)
class WorldSpec:
    """One scenario's world (see the module docstring).

    Attributes:
        mission: what the ground station uploads (WGS-84, around the GNSS emulator's origin).
        course_m: the local polyline the true pose is measured against (`tracking`).
        end_margin_m: tracking samples stop this far before the course's end.
        heightmap: the terrain; None for open flat ground without a world (the bench then
            shows the LiDAR its static scene).
        crowd_bounds: the crowd's area (None: no crowd).
        truth_waypoints_m: the mission's waypoints for the report's `mission` and `metrics`
            (None: a course, measured by `tracking` only).
        acceptance_m: the truth's acceptance radius.
        plan_long_term: the controller gets the terrain as its field and plans the mission
            with the long-term planner (`swagbot_hw/sim/field_files.py`).
    """

    mission: Mission
    course_m: npt.NDArray[np.float64]
    end_margin_m: float = COURSE_END_MARGIN_M
    heightmap: Heightmap | None = None
    crowd_bounds: FieldBounds | None = None
    truth_waypoints_m: npt.NDArray[np.float64] | None = None
    acceptance_m: float = COURSE_ACCEPTANCE_M
    plan_long_term: bool = False


def _origin(config: SwagbotConfig) -> tuple[float, float, float]:
    emulator = config.gnss.emulator
    return emulator.origin_lat_deg, emulator.origin_lon_deg, emulator.origin_alt_m


def start_yaw_rad(config: SwagbotConfig) -> float:
    """The robot's starting yaw (ENU) from the emulated compass heading."""
    heading_deg = config.gnss.emulator.heading_deg
    return math.remainder(math.pi / 2 - math.radians(heading_deg), math.tau)


def waypoint_mission(
    config: SwagbotConfig, points_m: npt.NDArray[np.float64], acceptance_m: float
) -> Mission:
    """Local points (the GNSS emulator's origin) as a mission of NAV_WAYPOINTs."""
    origin = _origin(config)
    waypoints = []
    for x, y in points_m:
        lat, lon, alt = pymap3d.enu2geodetic(float(x), float(y), 0.0, *origin, deg=True)
        waypoints.append(Waypoint(float(lat), float(lon), float(alt), acceptance_m))
    return Mission(0.0, tuple(waypoints))


def course_mission(
    config: SwagbotConfig, points_m: npt.NDArray[np.float64]
) -> tuple[Mission, npt.NDArray[np.float64]]:
    """A course (local points starting where the robot stands) as the mission the ground
    station uploads, and the polyline the robot is measured against (its waypoints in the
    local frame after the 1e-7° rounding of MISSION_ITEM_INT: what it was asked to follow)."""
    step = max(1, round(WAYPOINT_SPACING_M / reference_paths.STEP_M))
    picked = points_m[::step]
    if not np.array_equal(picked[-1], points_m[-1]):
        picked = np.vstack((picked, points_m[-1]))
    mission = waypoint_mission(config, picked, COURSE_ACCEPTANCE_M)
    origin = _origin(config)
    local = [
        pymap3d.geodetic2enu(
            round(w.latitude_deg * 1e7) / 1e7,
            round(w.longitude_deg * 1e7) / 1e7,
            w.altitude_m,
            *origin,
            deg=True,
        )[:2]
        for w in mission.waypoints
    ]
    return mission, np.asarray(local, dtype=np.float64)


def _course(
    config: SwagbotConfig, build: Callable[[reference_paths.Start], npt.NDArray[np.float64]]
) -> WorldSpec:
    start = (0.0, 0.0, start_yaw_rad(config))
    mission, polyline = course_mission(config, build(start))
    return WorldSpec(mission, polyline)


def straight_world(config: SwagbotConfig, _seed: int) -> WorldSpec:
    """20 m straight ahead at the cruise speed."""
    return _course(config, lambda start: reference_paths.straight(20.0, start))


def track_world(config: SwagbotConfig, _seed: int) -> WorldSpec:
    """Straight, 20 m-radius arc, lane change, figure eight."""

    def build(start: reference_paths.Start) -> npt.NDArray[np.float64]:
        first = reference_paths.straight(10.0, start)
        bend = reference_paths.arc(20.0, math.pi / 2, reference_paths.end_pose(first))
        shift = reference_paths.lane_change(3.0, 12.0, 5.0, reference_paths.end_pose(bend))
        eight = reference_paths.figure_eight(8.0, reference_paths.end_pose(shift))
        return reference_paths.chain(first, bend, shift, eight)

    return _course(config, build)


def crowd_world(config: SwagbotConfig, _seed: int) -> WorldSpec:
    """A 40 m straight course on flat ground through a crowd in a 20 × 30 m area ahead."""
    yaw = start_yaw_rad(config)
    width, length = CROWD_AREA_M
    ahead = np.array([math.cos(yaw), math.sin(yaw)])
    side = np.array([-ahead[1], ahead[0]])
    corners = [
        ahead * (CROWD_AREA_AHEAD_M + a) + side * b
        for a in (0.0, length)
        for b in (-width / 2, width / 2)
    ]
    # Its bounding box, for oblique headings.
    low, high = np.min(corners, axis=0), np.max(corners, axis=0)
    bounds = FieldBounds(float(low[0]), float(low[1]), float(high[0]), float(high[1]))
    course = _course(config, lambda start: reference_paths.straight(CROWD_COURSE_M, start))
    return WorldSpec(
        course.mission,
        course.course_m,
        heightmap=Heightmap.plane((200.0, 200.0), 2.0),
        crowd_bounds=bounds,
    )


def mission_world(config: SwagbotConfig, seed: int) -> WorldSpec:
    """The paper's simulated trial as the stack stands: a generated 2 ha pasture, 5–12
    waypoints ≈ 25 m apart (`[sim.trial]`), a crowd around them (`[sim.crowd]`)."""
    from swagbot_hw.sim.mission import random_waypoints
    from swagbot_hw.sim.terrain import PastureSpec, generate_pasture

    trial, crowd = config.sim.trial, config.sim.crowd
    heightmap = generate_pasture(PastureSpec(seed=seed))
    x_min, x_max, y_min, y_max = heightmap.extent_m
    rng = np.random.default_rng(seed + 5)
    points = random_waypoints(
        rng,
        start_m=(0.0, 0.0),
        bounds_m=(x_min, x_max, y_min, y_max),
        min_count=trial.min_waypoints_count,
        max_count=trial.max_waypoints_count,
        spacing_m=trial.waypoint_spacing_m,
    )
    course = np.vstack(([0.0, 0.0], points))
    bounds = None
    if crowd.enabled:
        low = np.maximum(course.min(axis=0) - MISSION_CROWD_MARGIN_M, [x_min, y_min])
        high = np.minimum(course.max(axis=0) + MISSION_CROWD_MARGIN_M, [x_max, y_max])
        bounds = FieldBounds(float(low[0]), float(low[1]), float(high[0]), float(high[1]))
    return WorldSpec(
        waypoint_mission(config, points, trial.waypoint_accuracy_m),
        course,
        end_margin_m=trial.waypoint_accuracy_m,
        heightmap=heightmap,
        crowd_bounds=bounds,
        truth_waypoints_m=points,
        acceptance_m=trial.waypoint_accuracy_m,
        plan_long_term=trial.long_term_planner,
    )


#: The driving scenarios' worlds by scenario name.
WORLDS: dict[str, Callable[[SwagbotConfig, int], WorldSpec]] = {
    "straight": straight_world,
    "track": track_world,
    "crowd": crowd_world,
    "mission": mission_world,
}
