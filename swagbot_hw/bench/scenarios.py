"""Built-in bench scenarios."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from swagbot_hw.bench.body_plant import BodyPlant, add_body_plant
from swagbot_hw.bench.plant import Plant
from swagbot_hw.bench.registry import Scenario, register_report_section, register_scenario
from swagbot_hw.messages import Mission, Waypoint
from swagbot_hw.sim.worlds import WORLDS, WorldSpec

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


def _driving(plant: Plant, spec: WorldSpec) -> None:
    """A driving scenario on the bench: the GCS uploads `spec.mission`, arms and starts AUTO;
    with a heightmap the LiDAR sees that world (terrain, crowd) from the body's true pose."""
    from swagbot_hw.bench.body_plant import TrackingRecorder
    from swagbot_hw.bench.world_plant import add_world_plant
    from swagbot_hw.sim.terrain import TerrainMap

    world: WorldFactory | None = None
    if spec.heightmap is not None:
        heightmap = spec.heightmap
        if spec.plan_long_term:
            from swagbot_hw.sim.field_files import prepare_field

            for key, value in prepare_field(plant.config, heightmap).items():
                plant.override(key, value)

        def world(plant: Plant, body: BodyPlant) -> WorldPlant:
            made = add_world_plant(plant, body, TerrainMap(heightmap), spec.crowd_bounds)
            if spec.truth_waypoints_m is not None:
                made.set_mission(spec.truth_waypoints_m, spec.acceptance_m)
            return made

    _static(plant, spec.mission, moving=True, world=world)
    gcs, made_world = plant.world.get("gcs"), plant.world.get("world")
    if gcs is not None and made_world is not None:
        gcs.on_mission_current = made_world.heading_for
    if not spec.plan_long_term:  # else measured against the controller's route, once sent
        plant.world["body"].tracking = TrackingRecorder(
            spec.course_m, plant.config.control.cruise_speed_mps, end_margin_m=spec.end_margin_m
        )


def _world_scenario(name: str) -> Callable[[Plant], None]:
    def setup(plant: Plant) -> None:
        _driving(plant, WORLDS[name](plant.config, plant.seed))

    setup.__doc__ = WORLDS[name].__doc__
    return setup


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
        _world_scenario("straight"),
    )
)
register_scenario(
    Scenario(
        "track",
        "Like straight on the tracking course: 10 m straight, a 20 m-radius 90° arc, a 3 m "
        "lane change and an 8 m-radius figure eight (≈170 m; --duration 200 for all of it).",
        _world_scenario("track"),
    )
)
register_scenario(
    Scenario(
        "crowd",
        "A 40 m straight course on flat ground through an ORCA crowd (`[sim.crowd]`: "
        "density_m2 per agent in a 20 × 30 m area 5 m ahead); the LiDAR sees the crowd; with "
        "no local planner yet the fail-safe alone keeps the robot off people. The report adds "
        "`collisions` and `world.crowd` (min agent distance beyond the body).",
        _world_scenario("crowd"),
    )
)
register_scenario(
    Scenario(
        "mission",
        "The simulated trial as the stack stands: a generated 2 ha pasture (≤ 5 m relief, "
        "≤ 6°), 5–12 waypoints ≈ 25 m apart (`[sim.trial]`), an ORCA crowd around them "
        "(`[sim.crowd]`, off with sim.crowd.enabled=false). The long-term planner plans the "
        "mission on the pasture (order, clothoid legs, battery check; "
        "sim.trial.long_term_planner=false: straight legs); no local planner yet: the "
        "fail-safe stops for agents. The report adds `planning` (the plans), `mission` "
        "(waypoints, reached, distance, energy, duration) and `collisions`.",
        _world_scenario("mission"),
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
