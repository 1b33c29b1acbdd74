"""Built-in bench scenarios."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pymap3d

from control import reference_paths
from swagbot_hw.bench.body_plant import BodyPlant, add_body_plant
from swagbot_hw.bench.plant import Plant
from swagbot_hw.bench.registry import Scenario, register_report_section, register_scenario
from swagbot_hw.messages import Mission, Waypoint

if TYPE_CHECKING:
    from swagbot_hw.bench.world_plant import WorldPlant

#: Config sections of the devices the plant can emulate; a scenario without a device's
#: emulator turns that device off in the controller (nothing is connected).
DEVICE_SECTIONS: tuple[str, ...] = ("lidar", "camera", "gnss", "imu", "mavlink", "can")


#: Three waypoints around the emulated GNSS origin, the last with a "weed here" action: the
#: built-in GCS uploads it and arms, and the robot holds (the `static` scenario has no body
#: plant: the robot cannot move).
STATIC_MISSION = Mission(
    0.0,
    (
        Waypoint(-33.88860, 151.18730, 40.0, 2.0),
        Waypoint(-33.88838, 151.18730, 40.0, 2.0),
        Waypoint(-33.88838, 151.18757, 40.0, 1.0, weed=True),
    ),
)


def _without(plant: Plant, *devices: str) -> None:
    for device in devices:
        plant.override(f"{device}.enabled", False)


def _idle(plant: Plant) -> None:
    """No world and no devices: the controller holds; its loops and topics are measured."""
    _without(plant, *DEVICE_SECTIONS)


WorldFactory = Callable[[Plant, BodyPlant], "WorldPlant"]


def _static(
    plant: Plant,
    mission: Mission = STATIC_MISSION,
    *,
    moving: bool = False,
    world: WorldFactory | None = None,
) -> None:
    """A static scene seen through every emulated sensor; the controller holds. With
    `moving`, the body plant drives the GNSS and IMU emulators from the wheels' motion; with
    `world`, the LiDAR sees that world (terrain, crowd) from the body's true pose."""
    from drivers.vlp16_device import StaticScene
    from swagbot_hw.bench.camera_plant import add_camera_source
    from swagbot_hw.bench.gnss_imu_plant import add_gnss_emulator, add_imu_emulator
    from swagbot_hw.bench.lidar_plant import add_lidar_emulator
    from swagbot_hw.bench.obstacles import PopupScene

    body = add_body_plant(plant) if moving else None
    world_plant = None
    if world is not None:
        assert body is not None
        world_plant = world(plant, body)
        caster = world_plant.caster
        emulator = add_lidar_emulator(
            plant, plant.config.lidar, caster=caster, record_path=plant.record_path("lidar.pcap")
        )
    else:
        # Moving, the sensor-fixed static scene would travel with the robot: without a world
        # the courses are driven on open ground.
        scene = PopupScene(StaticScene() if moving else None)
        plant.world["lidar_scene"] = scene
        emulator = add_lidar_emulator(
            plant, plant.config.lidar, caster=scene, record_path=plant.record_path("lidar.pcap")
        )
        emulator.on_sent = scene.on_sent
    plant.world["lidar_emulator"] = emulator
    add_camera_source(
        plant, plant.config.camera, world_plant.camera_frame if world_plant is not None else None
    )
    from swagbot_hw.bench.can_plant import add_can_emulators

    add_can_emulators(plant, plant.config.can)
    if plant.with_gcs:
        from swagbot_hw.bench.gcs_client import add_bench_gcs

        plant.world["gcs"] = add_bench_gcs(
            plant, mission, record_dir=plant.record_dir, start_mission=moving
        )
    plant.world["gnss_emulator"] = add_gnss_emulator(
        plant,
        plant.config.gnss,
        trajectory=body.gnss_point if body is not None else None,
        record=plant.record_path("gnss.nmea"),
    )
    plant.world["imu_emulator"] = add_imu_emulator(
        plant,
        plant.config.imu,
        motion=body.imu_state if body is not None else None,
        record=plant.record_path("imu.anpp"),
    )


#: Mission waypoints are taken from the reference path every this many metres.
WAYPOINT_SPACING_M = 1.0
#: Acceptance radius of the course's waypoints (m).
COURSE_ACCEPTANCE_M = 0.5


def course_mission(plant: Plant, points_m: npt.NDArray[np.float64]) -> tuple[Mission, Any]:
    """A course (points in the local frame of the GNSS emulator's origin, starting where the
    robot stands) as the mission the bench GCS uploads, and the polyline the robot is
    measured against (its waypoints in the local frame)."""
    step = max(1, round(WAYPOINT_SPACING_M / reference_paths.STEP_M))
    picked = points_m[::step]
    if not np.array_equal(picked[-1], points_m[-1]):
        picked = np.vstack((picked, points_m[-1]))
    mission = waypoint_mission(plant, picked, COURSE_ACCEPTANCE_M)
    # The robot is measured against what it was asked to follow: the waypoints' polyline
    # after the 1e-7° rounding of MISSION_ITEM_INT.
    emulator = plant.config.gnss.emulator
    origin = (emulator.origin_lat_deg, emulator.origin_lon_deg, emulator.origin_alt_m)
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
    plant: Plant,
    build: Callable[[reference_paths.Start], npt.NDArray[np.float64]],
    world: WorldFactory | None = None,
) -> None:
    from swagbot_hw.bench.body_plant import TrackingRecorder

    heading_deg = plant.config.gnss.emulator.heading_deg
    start = (0.0, 0.0, math.remainder(math.pi / 2 - math.radians(heading_deg), math.tau))
    mission, polyline = course_mission(plant, build(start))
    _static(plant, mission, moving=True, world=world)
    plant.world["body"].tracking = TrackingRecorder(polyline, plant.config.control.cruise_speed_mps)


def _straight(plant: Plant) -> None:
    """20 m straight ahead at the cruise speed."""
    _course(plant, lambda start: reference_paths.straight(20.0, start))


def _track(plant: Plant) -> None:
    """The tracking course: straight, 20 m-radius arc, lane change, figure eight."""

    def build(start: reference_paths.Start) -> npt.NDArray[np.float64]:
        first = reference_paths.straight(10.0, start)
        bend = reference_paths.arc(20.0, math.pi / 2, reference_paths.end_pose(first))
        shift = reference_paths.lane_change(3.0, 12.0, 5.0, reference_paths.end_pose(bend))
        eight = reference_paths.figure_eight(8.0, reference_paths.end_pose(shift))
        return reference_paths.chain(first, bend, shift, eight)

    _course(plant, build)


#: The `crowd` scenario: a 40 m course through a crowd in a 20 × 30 m area starting 5 m ahead.
CROWD_COURSE_M = 40.0
CROWD_AREA_M = (20.0, 30.0)
CROWD_AREA_AHEAD_M = 5.0


def _crowd(plant: Plant) -> None:
    """A 40 m straight course on flat ground through an ORCA crowd; no local planner yet:
    the fail-safe alone keeps the robot off people (the paper's fail-safe-only baseline)."""
    from swagbot_hw.bench.world_plant import add_world_plant
    from swagbot_hw.sim.crowd import FieldBounds
    from swagbot_hw.sim.terrain import Heightmap, TerrainMap

    heading_deg = plant.config.gnss.emulator.heading_deg
    yaw = math.remainder(math.pi / 2 - math.radians(heading_deg), math.tau)

    def world(plant: Plant, body: BodyPlant) -> WorldPlant:
        # The crowd's area ahead along the course (its bounding box for oblique headings).
        width, length = CROWD_AREA_M
        ahead = np.array([math.cos(yaw), math.sin(yaw)])
        side = np.array([-ahead[1], ahead[0]])
        corners = [
            ahead * (CROWD_AREA_AHEAD_M + a) + side * b
            for a in (0.0, length)
            for b in (-width / 2, width / 2)
        ]
        low, high = np.min(corners, axis=0), np.max(corners, axis=0)
        bounds = FieldBounds(float(low[0]), float(low[1]), float(high[0]), float(high[1]))
        flat = Heightmap.plane((200.0, 200.0), 2.0)
        return add_world_plant(plant, body, TerrainMap(flat), bounds)

    _course(plant, lambda start: reference_paths.straight(CROWD_COURSE_M, start), world)


def waypoint_mission(
    plant: Plant, points_m: npt.NDArray[np.float64], acceptance_m: float
) -> Mission:
    """Local points (the GNSS emulator's origin) as a mission of NAV_WAYPOINTs."""
    emulator = plant.config.gnss.emulator
    origin = (emulator.origin_lat_deg, emulator.origin_lon_deg, emulator.origin_alt_m)
    waypoints = []
    for x, y in points_m:
        lat, lon, alt = pymap3d.enu2geodetic(float(x), float(y), 0.0, *origin, deg=True)
        waypoints.append(Waypoint(float(lat), float(lon), float(alt), acceptance_m))
    return Mission(0.0, tuple(waypoints))


#: Crowd area of the `mission` scenario: the waypoints' bounding box grown by this (m).
MISSION_CROWD_MARGIN_M = 10.0


def _mission(plant: Plant) -> None:
    """The paper's simulated trial as the stack stands: a 2 ha undulating pasture, 5–12
    waypoints ≈ 25 m apart, an optional crowd around them; AUTO follows straight legs."""
    from swagbot_hw.bench.body_plant import TrackingRecorder
    from swagbot_hw.bench.world_plant import add_world_plant
    from swagbot_hw.sim.crowd import FieldBounds
    from swagbot_hw.sim.mission import random_waypoints
    from swagbot_hw.sim.terrain import PastureSpec, TerrainMap, generate_pasture

    trial, crowd = plant.config.sim.trial, plant.config.sim.crowd
    heightmap = generate_pasture(PastureSpec(seed=plant.seed))
    x_min, x_max, y_min, y_max = heightmap.extent_m
    rng = np.random.default_rng(plant.seed + 5)
    points = random_waypoints(
        rng,
        start_m=(0.0, 0.0),
        bounds_m=(x_min, x_max, y_min, y_max),
        min_count=trial.min_waypoints_count,
        max_count=trial.max_waypoints_count,
        spacing_m=trial.waypoint_spacing_m,
    )
    mission = waypoint_mission(plant, points, trial.waypoint_accuracy_m)
    course = np.vstack(([0.0, 0.0], points))

    def world(plant: Plant, body: BodyPlant) -> WorldPlant:
        bounds = None
        if crowd.enabled:
            low = np.maximum(course.min(axis=0) - MISSION_CROWD_MARGIN_M, [x_min, y_min])
            high = np.minimum(course.max(axis=0) + MISSION_CROWD_MARGIN_M, [x_max, y_max])
            bounds = FieldBounds(float(low[0]), float(low[1]), float(high[0]), float(high[1]))
        world = add_world_plant(plant, body, TerrainMap(heightmap), bounds)
        world.set_mission(points, trial.waypoint_accuracy_m)
        return world

    _static(plant, mission, moving=True, world=world)
    plant.world["body"].tracking = TrackingRecorder(
        course, plant.config.control.cruise_speed_mps, end_margin_m=trial.waypoint_accuracy_m
    )


def _tracking_section(plant: Plant) -> dict[str, Any]:
    body = plant.world.get("body")
    if body is None or body.tracking is None:
        return {}
    return {"tracking": body.tracking.report()}


register_report_section(_tracking_section)


def _world_section(plant: Plant) -> dict[str, Any]:
    world = plant.world.get("world")
    if world is None:
        return {}
    section: dict[str, Any] = {"collisions": world.collisions}
    if world.has_mission:
        section["mission"] = world.mission_report()
        section["metrics"] = world.metrics_report()
    return section


register_report_section(_world_section)


def _obstacle(plant: Plant) -> None:
    """The static scene with a box 2.5 m ahead from the start: the fail-safe must hold."""
    _static(plant)
    plant.world["lidar_scene"].show()


register_scenario(
    Scenario(
        "idle",
        "No world, no devices and no mission: the controller holds; loops and topics are measured.",
        _idle,
    )
)
register_scenario(
    Scenario(
        "static",
        "A static scene (flat ground, boxes) seen by the emulated sensors; the controller "
        "holds; the report's topics show each device's rate.",
        _static,
    )
)
register_scenario(
    Scenario(
        "straight",
        "The static scene; the GCS uploads a 20 m straight course (waypoints every 1 m), arms "
        "and starts AUTO: the tracker drives it on slipping wheels (`[sim.vehicle]`); the "
        "report's `tracking` has the cross-track and speed errors of the true pose.",
        _straight,
    )
)
register_scenario(
    Scenario(
        "track",
        "Like straight on the tracking course: 10 m straight, a 20 m-radius 90° arc, a 3 m "
        "lane change and an 8 m-radius figure eight (≈170 m; --duration 200 for all of it).",
        _track,
    )
)
register_scenario(
    Scenario(
        "crowd",
        "A 40 m straight course on flat ground through an ORCA crowd (`[sim.crowd]`: "
        "density_m2 per agent in a 20 × 30 m area 5 m ahead); the LiDAR sees the crowd; with "
        "no local planner yet the fail-safe alone keeps the robot off people. The report adds "
        "`collisions` and `world.crowd` (min agent distance beyond the body).",
        _crowd,
    )
)
register_scenario(
    Scenario(
        "mission",
        "The simulated trial as the stack stands: a generated 2 ha pasture (≤ 5 m relief, "
        "≤ 6°), 5–12 waypoints ≈ 25 m apart (`[sim.trial]`), an ORCA crowd around them "
        "(`[sim.crowd]`, off with sim.crowd.enabled=false). No long-term or local planner "
        "yet: AUTO drives straight legs and the fail-safe stops for agents. The report adds "
        "`mission` (waypoints, reached, distance, energy, duration) and `collisions`.",
        _mission,
    )
)
register_scenario(
    Scenario(
        "obstacle",
        "The static scene with a box 2.5 m ahead of the robot from the start: the fail-safe "
        "stops the robot and keeps it stopped.",
        _obstacle,
    )
)
