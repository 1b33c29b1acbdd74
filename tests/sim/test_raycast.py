"""World ray casting: the VLP-16's packets of a posed robot, terrain accuracy, occlusion."""

from __future__ import annotations

import math
import threading

import numpy as np
import numpy.typing as npt
import pytest

from drivers.vlp16_codec import Extrinsic, Vlp16Decoder, records_from_payloads
from drivers.vlp16_device import Vlp16DeviceModel
from swagbot_hw.sim.raycast import (
    MAX_RANGE_M,
    HitKind,
    Pose,
    WorldCaster,
    _RayBearings,
    cast_solids,
    cast_terrain,
    hit_cylinders,
)
from swagbot_hw.sim.terrain import (
    REFLECTIVITY_AGENT,
    REFLECTIVITY_GROUND,
    REFLECTIVITY_OBSTACLE,
    BoxObstacle,
    CylinderObstacle,
    Fence,
    Heightmap,
    PastureSpec,
    TerrainMap,
    generate_pasture,
)

FloatArray = npt.NDArray[np.float64]

#: A mounting that is not the identity (decoded back with the same extrinsic).
MOUNT = Extrinsic(x_m=0.3, y_m=-0.1, z_m=1.0, pitch_deg=2.0, yaw_deg=10.0)
BOX_REFLECTIVITY = 120


def unit(v: FloatArray) -> FloatArray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rays_from(
    origin: tuple[float, float, float], elevation_deg: FloatArray, azimuth_deg: FloatArray
) -> tuple[FloatArray, FloatArray]:
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return np.tile(np.array(origin, np.float64), (directions.shape[0], 1)), directions


def one_rotation(caster: WorldCaster) -> np.ndarray:
    """The decoded points (base frame) of one 10 Hz rotation, through packets."""
    model = Vlp16DeviceModel(caster, extrinsic=MOUNT)
    payloads: list[bytes] = []
    for _ in range(19):
        payloads.extend(model.next_data_packets(4, 0.0))
    batch = Vlp16Decoder(MOUNT).decode(records_from_payloads(payloads))
    assert np.all(batch.status == 0)
    return batch.points


def box_surface_distance(
    points: FloatArray, box: BoxObstacle, z_range: tuple[float, float]
) -> FloatArray:
    """Distance (m) from world points to the surface of a yawed box."""
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    rx, ry = points[:, 0] - box.x_m, points[:, 1] - box.y_m
    local = np.stack(
        [c * rx + s * ry, -s * rx + c * ry, points[:, 2] - 0.5 * (z_range[0] + z_range[1])], axis=1
    )
    half = np.array([box.length_m / 2, box.width_m / 2, 0.5 * (z_range[1] - z_range[0])])
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


# --- the bar: a known box, through packets and our decoder --------------------------


@pytest.mark.parametrize(
    "heightmap",
    [
        Heightmap.plane((120.0, 120.0), 1.0, origin_m=(-40.0, -60.0), height_m=2.5),
        Heightmap.plane(
            (120.0, 120.0), 1.0, origin_m=(-40.0, -60.0), height_m=2.5, slope_x=0.08, slope_y=-0.05
        ),
    ],
    ids=["flat", "sloped"],
)
def test_a_scanned_box_lies_on_the_box_within_3_cm(heightmap: Heightmap) -> None:
    pose = Pose.on_terrain(heightmap, 12.3, -7.1, math.radians(37.0))
    heading = np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)])
    left = np.array([-heading[1], heading[0]])
    centre = np.array([pose.x_m, pose.y_m]) + 7.0 * heading + 1.5 * left
    box = BoxObstacle(
        float(centre[0]), float(centre[1]), 1.2, 2.0, 0.6, math.radians(20.0), BOX_REFLECTIVITY
    )
    world = TerrainMap(heightmap, boxes=(box,))
    caster = WorldCaster(world, pose=pose)
    points = one_rotation(caster)
    xyz = np.stack([points["x_m"], points["y_m"], points["z_m"]], axis=1).astype(np.float64)
    world_xyz = pose.to_world(xyz)

    on_box = points["intensity"] == BOX_REFLECTIVITY
    z_range = (float(world.solids().box_z_m[0, 0]), world.top_z_m(box))
    distance = box_surface_distance(world_xyz[on_box], box, z_range)
    assert on_box.sum() > 200
    assert distance.max() <= 0.03
    # Both a side and the top were seen, and nothing of the buried foot.
    assert np.sum(np.abs(world_xyz[on_box, 2] - z_range[1]) < 0.01) > 10
    ground_z = heightmap.height_at(world_xyz[on_box, 0], world_xyz[on_box, 1])
    assert np.all(world_xyz[on_box, 2] >= ground_z - 0.03)

    ground = points["intensity"] == REFLECTIVITY_GROUND
    gap = world_xyz[ground, 2] - heightmap.height_at(world_xyz[ground, 0], world_xyz[ground, 1])
    assert ground.sum() > 5000 and np.abs(gap).max() <= 0.03
    assert set(np.unique(points["intensity"])) == {REFLECTIVITY_GROUND, BOX_REFLECTIVITY}


# --- terrain accuracy ------------------------------------------------------------------------


def test_ground_hits_on_a_tilted_plane_lie_on_it_within_1_cm() -> None:
    slope_x, slope_y = 0.09, -0.06
    plane = Heightmap.plane((400.0, 400.0), 2.0, height_m=1.0, slope_x=slope_x, slope_y=slope_y)
    rng = np.random.default_rng(11)
    n = 20_000
    origins = np.stack([rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), np.zeros(n)], axis=1)
    origins[:, 2] = plane.height_at(origins[:, 0], origins[:, 1]) + rng.uniform(0.2, 3.0, n)
    directions = unit(rng.normal(size=(n, 3)) * [1.0, 1.0, 0.3])
    t = cast_terrain(plane, origins, directions, np.full(n, MAX_RANGE_M))
    # Exact: (o + t·d)·(-sx, -sy, 1) = height.
    normal = np.array([-slope_x, -slope_y, 1.0])
    with np.errstate(divide="ignore"):
        exact = (1.0 - origins @ normal) / (directions @ normal)
    exact = np.where((exact > 0) & (exact <= MAX_RANGE_M), exact, np.inf)
    hit = np.isfinite(t)
    assert np.array_equal(hit, np.isfinite(exact))
    assert hit.sum() > 5000
    points = origins[hit] + t[hit, None] * directions[hit]
    distance = (points @ normal - 1.0) / np.linalg.norm(normal)
    assert np.abs(distance).max() <= 0.01
    assert np.abs(t[hit] - exact[hit]).max() <= 0.01


def brute_force_terrain(
    heightmap: Heightmap, origins: FloatArray, directions: FloatArray
) -> FloatArray:
    """First 1 cm sample below the terrain along each ray (the reference), inf for none."""
    steps = np.arange(0.0, MAX_RANGE_M, 0.01)
    reference = np.full(origins.shape[0], np.inf)
    for start in range(0, origins.shape[0], 50):
        rows = slice(start, start + 50)
        p = origins[rows, None, :] + steps[None, :, None] * directions[rows, None, :]
        below = p[..., 2] < heightmap.height_at(p[..., 0], p[..., 1])
        reference[rows] = np.where(below.any(axis=1), steps[np.argmax(below, axis=1)], np.inf)
    return reference


def test_pasture_hits_match_a_brute_force_march() -> None:
    pasture = generate_pasture(PastureSpec(seed=3))
    rng = np.random.default_rng(1)
    n = 1500
    origins = np.stack([rng.uniform(-60, 60, n), rng.uniform(-60, 60, n), np.zeros(n)], axis=1)
    origins[:, 2] = pasture.height_at(origins[:, 0], origins[:, 1]) + rng.uniform(0.3, 2.0, n)
    _, directions = rays_from((0, 0, 0), rng.uniform(-20, 12, n), rng.uniform(-180, 180, n))
    t = cast_terrain(pasture, origins, directions, np.full(n, MAX_RANGE_M))
    reference = brute_force_terrain(pasture, origins, directions)
    hit = np.isfinite(t)
    assert np.mean(hit == np.isfinite(reference)) >= 0.995
    assert hit.sum() > 500 and (~hit).sum() > 200  # up rays from hollows do hit hillsides
    points = origins[hit] + t[hit, None] * directions[hit]
    gap = points[:, 2] - pasture.height_at(points[:, 0], points[:, 1])
    assert np.abs(gap).max() <= 0.01
    both = hit & np.isfinite(reference)
    assert np.mean(np.abs(t[both] - reference[both]) <= 0.011) >= 0.99


def test_rays_that_climb_or_reach_past_100_m_return_nothing() -> None:
    flat = TerrainMap(
        Heightmap.plane((400.0, 400.0), 4.0),
        boxes=(BoxObstacle(120.0, 0.0, 2.0, 2.0, 3.0), BoxObstacle(0.0, 95.0, 2.0, 2.0, 3.0)),
    )
    caster = WorldCaster(flat)
    origins, directions = rays_from(
        (0.0, 0.0, 1.0), np.array([5.0, 0.5, -0.3, -1.0, 0.0, 0.0]), np.array([0, 0, 0, 0, 0, 90])
    )
    result = caster.cast(origins, directions)
    assert result.kind.tolist() == [0, 0, 0, HitKind.GROUND, 0, HitKind.OBSTACLE]
    assert result.range_m[3] == pytest.approx(1.0 / math.sin(math.radians(1.0)), abs=0.01)
    assert result.range_m[5] == pytest.approx(94.0, abs=1e-6)
    assert np.all(np.isinf(result.range_m[[0, 1, 2, 4]]))
    assert np.all(result.reflectivity[[0, 1, 2, 4]] == 0)


# --- obstacles, agents, occlusion ------------------------------------------------------------


def test_agents_and_obstacles_occlude_the_ground_and_each_other() -> None:
    ground = Heightmap.plane((100.0, 100.0), 1.0, height_m=0.5, slope_y=0.05)
    world = TerrainMap(
        ground,
        cylinders=(CylinderObstacle(6.0, 0.0, 0.2, 2.0),),
        fences=(Fence(((-5.0, -3.0), (-5.0, 3.0)), height_m=1.0, reflectivity=95),),
    )
    agents = np.array([[0.0, 8.0, 0.3, 1.7], [10.0, 0.0, 0.4, 1.5]])  # the second behind the post
    caster = WorldCaster(world, pose=Pose.on_terrain(ground, 0.0, 0.0), agents=agents)
    origin = (0.0, 0.0, 1.5)
    origins, directions = rays_from(
        origin,
        np.array([-3.0, -3.0, -3.0, -3.0, -60.0]),
        np.array([90.0, 0.0, 180.0, 45.0, 90.0]),
    )
    result = caster.cast(origins, directions, caster.snapshot(0.0)[1])
    assert result.kind.tolist() == [
        HitKind.AGENT,
        HitKind.OBSTACLE,
        HitKind.OBSTACLE,
        HitKind.GROUND,
        HitKind.GROUND,
    ]
    assert result.reflectivity.tolist() == [
        REFLECTIVITY_AGENT,
        REFLECTIVITY_OBSTACLE,
        95,
        REFLECTIVITY_GROUND,
        REFLECTIVITY_GROUND,
    ]
    assert result.range_m[0] == pytest.approx((8.0 - 0.3) / math.cos(math.radians(3.0)), abs=1e-6)
    assert result.range_m[1] == pytest.approx(5.8 / math.cos(math.radians(3.0)), abs=1e-6)
    assert result.range_m[2] == pytest.approx(4.95 / math.cos(math.radians(3.0)), abs=1e-6)
    # Without the agent and the post the same rays reach the ground beyond them.
    bare = WorldCaster(TerrainMap(ground)).cast(origins, directions)
    assert np.all(bare.kind == HitKind.GROUND)
    assert np.all(bare.range_m[:3] > result.range_m[:3])
    # An agent hidden behind a crest is not seen: a ridge between the robot and it.
    ridge = Heightmap(np.array([[0.0, 0.0, 3.0, 0.0, 0.0]] * 2), (-10.0, -1.0), 5.0)
    hidden = WorldCaster(TerrainMap(ridge), agents=[[8.0, 0.0, 0.3, 1.7]])
    behind = hidden.cast(*rays_from((-8.0, 0.0, 1.0), np.array([0.0]), np.array([0.0])),
                         hidden.snapshot(0.0)[1])  # fmt: skip
    assert behind.kind.tolist() == [HitKind.GROUND]


def test_bearing_pruning_finds_every_hit_that_brute_force_does() -> None:
    rng = np.random.default_rng(4)
    m = 60
    xy = rng.uniform(-30, 30, (m, 2))
    xy[:3] = [[-20.0, 0.05], [-20.0, -0.05], [0.1, 0.2]]  # across ±π, and around the origin
    radius = rng.uniform(0.1, 1.0, m)
    z = np.stack([np.full(m, -1.0), rng.uniform(0.5, 3.0, m)], axis=1)
    reflectivity = np.arange(m, dtype=np.float64)
    n = 4000
    origins = np.tile([0.0, 0.0, 1.0], (n, 1)) + rng.normal(0, 0.01, (n, 3))
    _, directions = rays_from((0, 0, 0), rng.uniform(-89, 30, n), rng.uniform(-180, 180, n))
    best, chosen = cast_solids(
        origins, directions, _RayBearings.of(origins, directions), xy, radius, z, reflectivity,
        None, MAX_RANGE_M,
    )  # fmt: skip
    ray = np.repeat(np.arange(n), m)
    obj = np.tile(np.arange(m), n)
    t = hit_cylinders(origins[ray], directions[ray], xy[obj], radius[obj], z[obj]).reshape(n, m)
    expected = t.min(axis=1)
    assert np.isfinite(expected).sum() > 150
    assert np.array_equal(best, expected)
    hit = np.isfinite(expected)
    assert np.array_equal(chosen[hit], np.argmin(t, axis=1)[hit].astype(np.float64))


# --- the caster's interface ------------------------------------------------------------------


def test_pose_and_crowd_are_one_snapshot_per_call() -> None:
    world = TerrainMap(Heightmap.plane((60.0, 60.0), 1.0))
    stamps: list[float] = []

    def pose_at(stamp_s: float) -> Pose:
        stamps.append(stamp_s)
        return Pose(x_m=stamp_s)

    caster = WorldCaster(world, pose=pose_at, agents=lambda stamp_s: [[stamp_s + 5.0, 0, 0.5, 2]])
    origins, directions = rays_from((0.0, 0.0, 1.0), np.zeros(3), np.zeros(3))
    ranges, reflectivity = caster(2.0, origins, directions)
    assert stamps == [2.0]
    assert np.allclose(ranges, 4.5) and np.all(reflectivity == REFLECTIVITY_AGENT)
    caster.set_pose(Pose(x_m=1.0, yaw_rad=math.pi))  # facing away from the agent at 5 m
    caster.set_agents([[5.0, 0.0, 0.5, 2.0]])
    ranges, _ = caster(0.0, origins, directions)
    assert np.all(np.isinf(ranges))
    with pytest.raises(ValueError, match="radius"):
        caster.set_agents([[0.0, 0.0, -1.0, 1.0]])

    errors: list[BaseException] = []

    def mover() -> None:
        try:
            for k in range(200):
                caster.set_pose(Pose(x_m=float(k % 7)))
        except BaseException as error:
            errors.append(error)

    thread = threading.Thread(target=mover)
    thread.start()
    for _ in range(50):
        caster(0.0, origins, directions)
    thread.join()
    assert not errors and caster.rays == 3 * 52


def test_a_robot_on_a_slope_stands_along_its_normal() -> None:
    slope = Heightmap.plane((50.0, 50.0), 1.0, slope_x=0.1, slope_y=0.05)
    pose = Pose.on_terrain(slope, 3.0, 4.0, math.radians(30.0))
    rotation = pose.rotation()
    assert np.allclose(rotation[:, 2], slope.normal_at(3.0, 4.0))
    heading = rotation[:2, 0] / np.linalg.norm(rotation[:2, 0])
    assert np.allclose(heading, [math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert pose.z_m == pytest.approx(0.5)
    assert np.allclose(pose.to_world([0.0, 0.0, 0.0]), [3.0, 4.0, 0.5])


def test_non_finite_rays_return_nothing_and_do_not_touch_memory_outside_the_map() -> None:
    plane = Heightmap.plane((40.0, 40.0), 1.0)
    origins = np.array([[np.nan, 0.0, 1.0], [0.0, np.inf, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    down = np.array([0.6, 0.0, -0.8])
    directions = np.array([down, down, [np.nan, 0.0, -1.0], down])
    t = cast_terrain(plane, origins, directions, np.full(4, MAX_RANGE_M))
    assert np.isinf(t[:3]).all()
    assert t[3] == pytest.approx(1.25, abs=0.01)  # the finite ray still hits, 1 m / 0.8
