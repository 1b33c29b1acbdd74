"""Ground segmentation: ray-cast VLP-16 rotations of slopes and pasture, the rule itself, inputs."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pydantic
import pytest

from drivers.vlp16_codec import Extrinsic, Vlp16Decoder, records_from_payloads
from drivers.vlp16_device import Vlp16DeviceModel
from perception.ground import (
    GroundLabel,
    GroundModel,
    segment_ground,
    thinning_indices,
    xyz_of,
)
from swagbot_hw.config.perception import GroundSettings
from swagbot_hw.messages import POINT_DTYPE, PointBatch
from swagbot_hw.sim.raycast import Pose, WorldCaster
from swagbot_hw.sim.terrain import (
    REFLECTIVITY_AGENT,
    REFLECTIVITY_GROUND,
    BoxObstacle,
    Heightmap,
    PastureSpec,
    TerrainMap,
    generate_pasture,
)

FloatArray = npt.NDArray[np.float64]

#: The sensor 1 m above the ground, upright (the default `[lidar.extrinsic]`).
MOUNT = Extrinsic(z_m=1.0)
SLOPE_TAN = math.tan(math.radians(6.0))
#: Person stand-ins (x, y, radius, height) around the robot, 4–12 m away.
PEOPLE = np.array(
    [
        [r * math.cos(bearing), r * math.sin(bearing), 0.25, 1.7]
        for r, bearing in ((4.0, 0.3), (7.0, 2.0), (10.0, -2.2), (6.0, -0.9), (12.0, 1.1))
    ]
)


class Scan:
    """One decoded rotation (base frame) and, per point, what the ray really hit."""

    def __init__(self, caster: WorldCaster, pose: Pose) -> None:
        model = Vlp16DeviceModel(caster, extrinsic=MOUNT)
        payloads: list[bytes] = []
        for _ in range(19):  # 76 packets: one 10 Hz rotation
            payloads.extend(model.next_data_packets(4, 0.0))
        self.batch = PointBatch(
            0.0, Vlp16Decoder(MOUNT).decode(records_from_payloads(payloads)).points
        )
        self.points = xyz_of(self.batch)
        # The ray caster codes what it hit in the reflectivity: our truth per ray.
        intensity = self.batch.points["intensity"]
        self.ground = intensity == REFLECTIVITY_GROUND
        self.agent = intensity == REFLECTIVITY_AGENT
        world = pose.to_world(self.points)
        self.height_above_terrain_m = world[:, 2] - caster.heightmap.height_at(
            world[:, 0], world[:, 1]
        )


def scan(
    heightmap: Heightmap, pose: Pose, agents: FloatArray | None = None, **world: object
) -> Scan:
    caster = WorldCaster(TerrainMap(heightmap, **world), pose=pose, agents=agents)  # type: ignore[arg-type]
    return Scan(caster, pose)


def tilted_plane(bearing_deg: float) -> Heightmap:
    """A 6° plane rising towards `bearing_deg`, 240 m square around the origin."""
    bearing = math.radians(bearing_deg)
    return Heightmap.plane(
        (240.0, 240.0),
        1.0,
        slope_x=SLOPE_TAN * math.cos(bearing),
        slope_y=SLOPE_TAN * math.sin(bearing),
    )


def recall(result_mask: npt.NDArray[np.bool_], truth: npt.NDArray[np.bool_]) -> float:
    return float(np.count_nonzero(result_mask & truth) / np.count_nonzero(truth))


def check_people(result_non_ground: npt.NDArray[np.bool_], shot: Scan, tolerance_m: float) -> None:
    """≥ 90 % of the person points higher than the tolerance above the terrain are non-ground.

    Returns within the tolerance of the ground (a person's feet and ankles, about 12 % of a
    1.7 m person's returns) are ground by the rule's definition, on flat ground too; all the
    person points together must still be ≥ 80 % non-ground.
    """
    above = shot.agent & (shot.height_above_terrain_m > tolerance_m)
    assert np.count_nonzero(above) > 100
    assert recall(result_non_ground, above) >= 0.90
    assert recall(result_non_ground, shot.agent) >= 0.80


# --- the requirement: ≥ 98 % of the ground kept, people stay obstacles ------------------------


@pytest.mark.parametrize("bearing_deg", [0.0, 30.0, 45.0, 135.0])
def test_a_6_degree_slope_tilted_against_the_robot_keeps_98_percent_of_its_ground(
    bearing_deg: float,
) -> None:
    # The robot level, the whole scene tilted 6° in its base frame (the worst case: the foot
    # of a 6° hill seen from flat ground, continued over the whole field of view).
    shot = scan(tilted_plane(bearing_deg), Pose(), PEOPLE)
    settings = GroundSettings()
    result = segment_ground(shot.points, settings)
    assert recall(result.ground_mask, shot.ground) >= 0.98
    check_people(result.non_ground_mask, shot, settings.height_tolerance_m)


@pytest.mark.parametrize("bearing_deg", [30.0, 45.0])
def test_the_paper_rule_alone_loses_the_ground_of_a_diagonal_6_degree_slope(
    bearing_deg: float,
) -> None:
    # Why the slope allowance is on by default: the 3 × 3 minimum lies up to 2·√2 voxels
    # downhill, 0.30 m lower than a point at 6°.
    shot = scan(tilted_plane(bearing_deg), Pose(), PEOPLE)
    result = segment_ground(shot.points, GroundSettings(slope_allowance_deg=0.0))
    assert recall(result.ground_mask, shot.ground) < 0.90


def test_a_robot_standing_on_a_6_degree_slope_sees_it_as_ground() -> None:
    heightmap = tilted_plane(45.0)
    pose = Pose.on_terrain(heightmap, 0.0, 0.0, math.radians(20.0))
    shot = scan(heightmap, pose, PEOPLE)
    settings = GroundSettings()
    result = segment_ground(shot.points, settings)
    assert recall(result.ground_mask, shot.ground) >= 0.98
    check_people(result.non_ground_mask, shot, settings.height_tolerance_m)


@pytest.fixture(scope="module")
def pasture() -> Heightmap:
    return generate_pasture(PastureSpec(size_x_m=120.0, size_y_m=120.0, seed=3))


@pytest.mark.parametrize(
    ("x_m", "y_m", "yaw_deg"), [(0.0, 0.0, 0.0), (-25.0, 18.0, 140.0), (30.0, -20.0, -60.0)]
)
def test_a_generated_pasture_keeps_98_percent_of_its_ground(
    pasture: Heightmap, x_m: float, y_m: float, yaw_deg: float
) -> None:
    pose = Pose.on_terrain(pasture, x_m, y_m, math.radians(yaw_deg))
    people = PEOPLE.copy()
    people[:, :2] += (x_m, y_m)
    shot = scan(pasture, pose, people)
    settings = GroundSettings()
    result = segment_ground(shot.points, settings)
    assert recall(result.ground_mask, shot.ground) >= 0.98
    check_people(result.non_ground_mask, shot, settings.height_tolerance_m)


def test_flat_ground_is_ground_and_a_knee_high_box_is_not() -> None:
    flat = Heightmap.plane((240.0, 240.0), 1.0)
    box = BoxObstacle(6.0, 2.0, 1.0, 1.0, 0.5)
    shot = scan(flat, Pose(), boxes=(box,))
    result = segment_ground(shot.points, GroundSettings())
    assert recall(result.ground_mask, shot.ground) >= 0.999
    on_box = ~shot.ground & (shot.points[:, 2] > 0.3)
    assert np.count_nonzero(on_box) > 50
    assert np.all(result.non_ground_mask[on_box])
    assert result.invalid_count == 0
    assert result.unknown_count == 0


# --- the rule, against a loop-per-point reference ---------------------------------------------


def reference_labels(points: FloatArray, settings: GroundSettings) -> npt.NDArray[np.bool_]:
    """Ground per point, one point at a time (slow, obvious): voxel minima of the thinned
    points (voxels that thinning emptied from all their points), then the 3 × 3 rule with the
    slope cone."""
    voxel = settings.voxel_m
    lowest: dict[tuple[int, int], FloatArray] = {}

    def key(p: FloatArray) -> tuple[int, int]:
        return (math.floor(p[0] / voxel), math.floor(p[1] / voxel))

    for i in thinning_indices(points.shape[0], settings.thin_ratio):
        k = key(points[i])
        if k not in lowest or points[i, 2] < lowest[k][2]:
            lowest[k] = points[i]
    emptied: dict[tuple[int, int], FloatArray] = {}
    for p in points:
        k = key(p)
        if k not in lowest and (k not in emptied or p[2] < emptied[k][2]):
            emptied[k] = p
    lowest.update(emptied)
    slope = math.tan(math.radians(settings.slope_allowance_deg))
    ground = np.zeros(points.shape[0], np.bool_)
    for i, p in enumerate(points):
        kx, ky = key(p)
        reference = math.inf
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                q = lowest.get((kx + dx, ky + dy))
                if q is not None:
                    reference = min(reference, q[2] + slope * math.hypot(p[0] - q[0], p[1] - q[1]))
        ground[i] = p[2] - reference < settings.height_tolerance_m
    return ground


@pytest.mark.parametrize("slope_allowance_deg", [0.0, 6.0, 20.0])
def test_every_point_is_judged_against_the_thinned_minima_of_its_3x3_voxels(
    slope_allowance_deg: float,
) -> None:
    rng = np.random.default_rng(7)
    points = np.column_stack(
        [rng.uniform(-6.0, 6.0, 600), rng.uniform(-4.0, 5.0, 600), rng.uniform(-0.3, 0.6, 600)]
    )
    settings = GroundSettings(slope_allowance_deg=slope_allowance_deg)
    result = segment_ground(points, settings)
    np.testing.assert_array_equal(result.ground_mask, reference_labels(points, settings))
    assert 100 < result.thinned_count < 200  # a quarter of 600


def test_the_slope_allowance_only_adds_ground() -> None:
    shot = scan(tilted_plane(30.0), Pose(), PEOPLE)
    plain = segment_ground(shot.points, GroundSettings(slope_allowance_deg=0.0))
    relaxed = segment_ground(shot.points, GroundSettings(slope_allowance_deg=6.0))
    assert np.all(relaxed.ground_mask[plain.ground_mask])
    assert np.count_nonzero(relaxed.ground_mask) > np.count_nonzero(plain.ground_mask)


def test_thinning_keeps_a_quarter_of_every_laser_not_a_quarter_of_the_lasers() -> None:
    kept = thinning_indices(28_800, 0.25)
    assert abs(kept.size - 7200) <= 5
    np.testing.assert_array_equal(kept, thinning_indices(28_800, 0.25))
    per_laser = np.bincount(kept % 16, minlength=16)
    assert per_laser.min() >= 0.24 * 1800 and per_laser.max() <= 0.26 * 1800
    assert thinning_indices(10, 1.0).tolist() == list(range(10))


# --- the model, for the fail-safe's packets ---------------------------------------------------


def test_the_model_labels_packets_one_at_a_time_as_the_rotation_was_labelled() -> None:
    # What the fail-safe does: each packet's points against the last rotation's model.
    shot = scan(tilted_plane(45.0), Pose(), PEOPLE)
    result = segment_ground(shot.points, GroundSettings())
    packets = range(0, len(shot.points), 384)
    labels = np.concatenate([result.model.labels(shot.points[i : i + 384]) for i in packets])
    np.testing.assert_array_equal(labels, result.labels)
    assert np.all(result.model.is_ground(shot.points) == result.ground_mask)
    packet = xyz_of(shot.batch.points[:384])
    np.testing.assert_array_equal(result.model.labels(packet), result.labels[:384])
    people = result.model.labels(shot.points[shot.agent & (shot.height_above_terrain_m > 0.3)])
    assert np.all(people == GroundLabel.NON_GROUND)


def test_the_model_knows_nothing_off_its_grid_and_says_so() -> None:
    shot = scan(Heightmap.plane((240.0, 240.0), 1.0), Pose())
    model = segment_ground(shot.points, GroundSettings()).model
    far = np.array([[500.0, 0.0, 0.0], [0.0, -500.0, 3.0], [np.nan, 0.0, 0.0]])
    labels = model.labels(far)
    assert labels.tolist() == [GroundLabel.UNKNOWN, GroundLabel.UNKNOWN, GroundLabel.INVALID]
    assert not model.is_ground(far).any()
    assert np.all(np.isnan(model.reference_height_m(far[:, 0], far[:, 1])))
    near = model.reference_height_m([3.0, -5.0], [1.0, 2.0])
    assert np.all(np.abs(near) < 0.3)
    ny, nx = model.shape
    assert model.lowest_m.shape == (ny, nx)
    assert model.lowest_xy_m.shape == (ny, nx, 2)
    empty = GroundModel.empty(GroundSettings())
    assert empty.labels(shot.points[:10]).tolist() == [GroundLabel.UNKNOWN] * 10


def test_a_model_rebuilt_from_its_public_grids_labels_the_same() -> None:
    shot = scan(tilted_plane(30.0), Pose(), PEOPLE)
    settings = GroundSettings()
    model = segment_ground(shot.points, settings).model
    rebuilt = GroundModel(
        model.origin_m,
        model.voxel_m,
        model.lowest_m,
        model.lowest_xy_m,
        settings.height_tolerance_m,
        settings.slope_allowance_deg,
    )
    np.testing.assert_array_equal(rebuilt.labels(shot.points), model.labels(shot.points))


# --- inputs -----------------------------------------------------------------------------------


def test_an_empty_cloud_gives_an_empty_result() -> None:
    result = segment_ground(np.empty((0, 3)), GroundSettings())
    assert result.labels.shape == (0,)
    assert result.ground_m.shape == (0, 3)
    assert result.non_ground_m.shape == (0, 3)
    assert result.thinned_count == 0
    assert result.model.labels([[0.0, 0.0, 0.0]]).tolist() == [GroundLabel.UNKNOWN]


def test_rows_with_nan_are_dropped_and_counted_not_raised_on() -> None:
    shot = scan(Heightmap.plane((240.0, 240.0), 1.0), Pose(), PEOPLE)
    clean = segment_ground(shot.points, GroundSettings())
    points = shot.points.copy()
    bad = np.arange(0, len(points), 97)
    points[bad, bad % 3] = np.nan
    points[bad[::2], 2] = np.inf
    result = segment_ground(points, GroundSettings())
    assert result.invalid_count == bad.size
    assert np.all(result.labels[bad] == GroundLabel.INVALID)
    assert np.all(np.isfinite(result.ground_m)) and np.all(np.isfinite(result.non_ground_m))
    assert len(result.ground_m) + len(result.non_ground_m) == len(points) - bad.size
    # The other points are labelled (nearly) as without the bad rows: thinning shifts a little.
    good = np.setdiff1d(np.arange(len(points)), bad)
    assert np.mean(result.labels[good] == clean.labels[good]) > 0.99


@pytest.mark.parametrize("shape", [(10,), (10, 2), (10, 4), (2, 3, 3)])
def test_a_cloud_that_is_not_n_by_3_is_refused(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        segment_ground(np.zeros(shape), GroundSettings())


def test_points_beyond_the_extent_are_unknown_and_kept_as_non_ground() -> None:
    points = np.array([[1.0, 1.0, 0.0], [1.5, 1.0, 0.05], [400.0, 0.0, 0.0]])
    result = segment_ground(points, GroundSettings(max_extent_m=150.0))
    assert result.labels.tolist() == [GroundLabel.GROUND, GroundLabel.GROUND, GroundLabel.UNKNOWN]
    assert result.unknown_count == 1
    np.testing.assert_array_equal(result.non_ground_m, points[2:])


def test_a_point_batch_converts_to_float64_xyz() -> None:
    array = np.zeros(3, POINT_DTYPE)
    array["x_m"], array["y_m"], array["z_m"] = [1.5, 2.0, -3.0], [0.0, 1.0, 2.0], [0.1, 0.2, 0.3]
    xyz = xyz_of(PointBatch(0.0, array))
    assert xyz.dtype == np.float64
    np.testing.assert_allclose(xyz, [[1.5, 0.0, 0.1], [2.0, 1.0, 0.2], [-3.0, 2.0, 0.3]], rtol=1e-6)
    np.testing.assert_array_equal(xyz_of(array), xyz)
    with pytest.raises(ValueError, match="POINT_DTYPE"):
        xyz_of(np.zeros((3, 3)))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "value"),
    [("slope_allowance_deg", -1.0), ("slope_allowance_deg", 31.0), ("max_extent_m", 0.0)],
)
def test_an_out_of_range_ground_setting_is_refused(name: str, value: float) -> None:
    with pytest.raises(pydantic.ValidationError):
        GroundSettings(**{name: value})  # type: ignore[arg-type]


def test_the_result_points_are_a_read_only_copy() -> None:
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 1.0]])
    result = segment_ground(points, GroundSettings())
    points[0, 2] = 5.0
    assert result.points_m[0, 2] == 0.0
    with pytest.raises(ValueError):
        result.points_m[0, 0] = 1.0
