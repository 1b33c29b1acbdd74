"""Camera rendering of the simulated world: projection, occlusion, horizon, terrain, Bayer."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from drivers.camera import encode_pixels, to_rgb
from swagbot_hw.config.camera import (
    CameraExtrinsicsSettings,
    CameraIntrinsicsSettings,
    CameraSettings,
)
from swagbot_hw.sim.camera_render import (
    AGENT_CLASSES,
    AgentBox,
    CameraRenderer,
    Rendered,
    RenderSettings,
    render,
)
from swagbot_hw.sim.raycast import Pose
from swagbot_hw.sim.terrain import Heightmap

WIDTH_PX, HEIGHT_PX = 640, 512
FOCAL_PX = 600.0
CX_PX, CY_PX = 320.0, 256.0
#: Camera position on the base (the config's defaults): forward and up (m).
CAMERA_X_M, CAMERA_Z_M = 0.9, 1.2


def camera(pitch_deg: float = 0.0, **extrinsics: float) -> CameraSettings:
    return CameraSettings(
        width_px=WIDTH_PX,
        height_px=HEIGHT_PX,
        intrinsics=CameraIntrinsicsSettings(
            fx_px=FOCAL_PX, fy_px=FOCAL_PX, cx_px=CX_PX, cy_px=CY_PX
        ),
        extrinsics=CameraExtrinsicsSettings(pitch_deg=pitch_deg, **extrinsics),
    )


def person(x_m: float, y_m: float, height_m: float = 1.8) -> list[float]:
    return [x_m, y_m, 0.5, height_m]


def only_box(rendered: Rendered) -> AgentBox:
    assert len(rendered.boxes) == 1, rendered.boxes
    return rendered.boxes[0]


def horizon_row(sky_mask: npt.NDArray[np.bool_], column: int) -> int:
    """The first row below the sky in a column."""
    rows = np.flatnonzero(~sky_mask[:, column])
    return int(rows[0])


# --- projection ---------------------------------------------------------------------------------


@pytest.mark.parametrize("distance_m", [5.0, 10.0, 20.0])
@pytest.mark.parametrize("height_m", [1.2, 1.8])
def test_agent_ahead_is_centred_and_f_h_over_d_tall(distance_m: float, height_m: float) -> None:
    agent = person(CAMERA_X_M + distance_m, 0.0, height_m)
    rendered = render(Pose(), [agent], camera())
    box = only_box(rendered)
    left, top, width, height = box.box_px
    assert left + width / 2 == pytest.approx(CX_PX, abs=1.0)
    assert height == pytest.approx(FOCAL_PX * height_m / distance_m, abs=2.0)
    # The feet are on the ground: bottom at cy + f·z_camera/d.
    assert top + height == pytest.approx(CY_PX + FOCAL_PX * CAMERA_Z_M / distance_m, abs=1.0)
    assert box.visible_fraction == pytest.approx(1.0, abs=0.02)
    assert rendered.agent_depth_m[0] == pytest.approx(distance_m)
    # The pixels at the box centre are the agent's.
    centre = rendered.agent_index_map[int(top + height * 0.35), int(left + width / 2)]
    assert centre == 0


def test_box_matches_the_calibration_projection_with_robot_pose() -> None:
    """A posed robot (yawed, pitched) and a yawed camera: the box's corners are where the
    driver's own calibration projects the agent's head and feet."""
    from drivers.camera import CameraCalibration

    settings = camera(pitch_deg=5.0, yaw_deg=10.0)
    pose = Pose(x_m=3.0, y_m=-2.0, yaw_rad=0.4, pitch_rad=0.05)
    world = np.array([3.0 + 12.0 * math.cos(0.55), -2.0 + 12.0 * math.sin(0.55)])
    rendered = render(pose, [[*world, 0.5, 1.7]], settings)
    box = only_box(rendered)
    calibration = CameraCalibration.from_settings(settings)
    ends_world = np.array([[*world, 0.0], [*world, 1.7]])
    ends_base = (ends_world - pose.translation_m()) @ pose.rotation()
    feet, head = calibration.project_points(ends_base).uv_px
    left, top, width, height = box.box_px
    assert left + width / 2 == pytest.approx((feet[0] + head[0]) / 2, abs=1.5)
    assert top == pytest.approx(head[1], abs=1.5)
    assert top + height == pytest.approx(feet[1], abs=1.5)


def test_left_is_left_and_right_is_right() -> None:
    rendered = render(Pose(), [person(10.0, 3.0), person(10.0, -3.0)], camera())
    by_index = {box.agent_index: box for box in rendered.boxes}
    left_box, right_box = by_index[0].box_px, by_index[1].box_px
    assert left_box[0] + left_box[2] < CX_PX < right_box[0]
    # Symmetric about the optical axis: u = cx ∓ f·y/d.
    expected = FOCAL_PX * 3.0 / (10.0 - CAMERA_X_M)
    assert CX_PX - (left_box[0] + left_box[2] / 2) == pytest.approx(expected, abs=1.5)
    assert (right_box[0] + right_box[2] / 2) - CX_PX == pytest.approx(expected, abs=1.5)


def test_robot_yaw_turns_the_view() -> None:
    """Turning the robot left by the bearing of an agent brings it to the image centre."""
    bearing_rad = math.radians(20.0)
    agent = person(CAMERA_X_M + 10.0 * math.cos(bearing_rad), 10.0 * math.sin(bearing_rad))
    straight = only_box(render(Pose(), [agent], camera()))
    assert straight.box_px[0] + straight.box_px[2] < CX_PX
    # Yaw about the base origin moves the camera too: aim the camera itself at the agent.
    turned_settings = camera(x_m=0.0)
    agent_from_origin = person(10.0 * math.cos(bearing_rad), 10.0 * math.sin(bearing_rad))
    turned = only_box(render(Pose(yaw_rad=bearing_rad), [agent_from_origin], turned_settings))
    assert turned.box_px[0] + turned.box_px[2] / 2 == pytest.approx(CX_PX, abs=1.0)


# --- occlusion and culling ------------------------------------------------------------------------


def test_nearer_agent_occludes_farther_one() -> None:
    rendered = render(Pose(), [person(16.0, 0.0), person(8.0, 0.2)], camera())
    by_index = {box.agent_index: box for box in rendered.boxes}
    far, near = by_index[0], by_index[1]
    assert near.visible_fraction == pytest.approx(1.0, abs=0.02)
    assert far.visible_fraction < 0.5
    # Drawn far to near: the near agent comes last.
    assert [box.agent_index for box in rendered.boxes] == [0, 1]
    # Side by side, neither hides the other.
    apart = render(Pose(), [person(16.0, 3.0), person(8.0, -2.0)], camera())
    assert all(box.visible_fraction > 0.98 for box in apart.boxes)


def test_image_edge_cuts_the_visible_fraction() -> None:
    # u = cx − f·y/d: at d = 10, y = −5.33 the centre lands on the right edge.
    rendered = render(Pose(), [person(CAMERA_X_M + 10.0, -5.33)], camera())
    box = only_box(rendered)
    left, _, width, _ = box.box_px
    assert left + width == pytest.approx(WIDTH_PX)
    assert 0.1 < box.visible_fraction < 0.9


def test_agents_behind_the_camera_or_beyond_range_get_no_box() -> None:
    rendered = render(
        Pose(),
        [person(-5.0, 0.0), person(CAMERA_X_M + 0.1, 0.0), person(150.0, 0.0), person(10.0, 0.0)],
        camera(),
    )
    assert [box.agent_index for box in rendered.boxes] == [3]
    assert np.isnan(rendered.agent_depth_m[:3]).all()
    assert set(np.unique(rendered.agent_index_map)) == {-1, 3}


def test_agents_outside_the_field_of_view_get_no_box() -> None:
    rendered = render(Pose(), [person(5.0, 20.0), person(5.0, -20.0)], camera())
    assert rendered.boxes == []
    assert (rendered.agent_index_map == -1).all()


# --- horizon ------------------------------------------------------------------------------------


@pytest.mark.parametrize("pitch_deg", [-5.0, 0.0, 10.0, 20.0])
def test_camera_pitch_moves_the_horizon_by_f_tan_pitch(pitch_deg: float) -> None:
    # Positive pitch looks down, so the horizon rises in the image (v decreases).
    rendered = render(Pose(), [], camera(pitch_deg))
    expected = CY_PX - FOCAL_PX * math.tan(math.radians(pitch_deg))
    for column in (0, WIDTH_PX // 2, WIDTH_PX - 1):
        assert horizon_row(rendered.sky_mask, column) == pytest.approx(expected, abs=2.0)


def test_full_resolution_background_puts_the_horizon_within_a_pixel() -> None:
    settings = RenderSettings(background_downsample_count=1)
    rendered = render(Pose(), [], camera(10.0), settings=settings)
    expected = CY_PX - FOCAL_PX * math.tan(math.radians(10.0))
    assert horizon_row(rendered.sky_mask, WIDTH_PX // 2) == pytest.approx(expected, abs=1.0)


def test_robot_roll_tilts_the_horizon() -> None:
    rendered = render(Pose(roll_rad=math.radians(5.0)), [], camera(x_m=0.0))
    left_row = horizon_row(rendered.sky_mask, 0)
    right_row = horizon_row(rendered.sky_mask, WIDTH_PX - 1)
    # With the camera on the roll axis the horizon stays through the centre and tilts by
    # the roll: tan(roll) across the image's width.
    assert abs(right_row - left_row) == pytest.approx(
        WIDTH_PX * math.tan(math.radians(5.0)), abs=3.0
    )


def test_sky_is_blue_above_and_grass_green_below() -> None:
    rendered = render(Pose(), [], camera(10.0))
    image = rendered.image_rgb.astype(int)
    sky, ground = image[rendered.sky_mask], image[~rendered.sky_mask]
    assert (sky[:, 2] > sky[:, 1]).mean() > 0.99
    assert (ground[:, 1] > ground[:, 2]).mean() > 0.99
    # The gradient: bluer towards the zenith.
    top_row, horizon = image[0, :, 2] - image[0, :, 0], image[150, :, 2] - image[150, :, 0]
    assert top_row.mean() > horizon.mean()


# --- terrain ------------------------------------------------------------------------------------


def ridge_map(ridge_height_m: float) -> Heightmap:
    """Flat at 0 with a ridge across x = 8–10 m."""
    x = np.arange(-50.0, 50.01, 0.5)
    heights = np.where((x >= 8.0) & (x <= 10.0), ridge_height_m, 0.0)
    return Heightmap(np.tile(heights, (len(x), 1)), origin_m=(-50.0, -50.0), resolution_m=0.5)


def test_flat_heightmap_matches_flat_ground() -> None:
    flat = Heightmap.plane((200.0, 200.0), 1.0)
    agents = [person(12.0, 1.0), person(20.0, -2.0)]
    with_map = render(Pose(), agents, camera(10.0), heightmap=flat)
    without = render(Pose(), agents, camera(10.0))
    for a, b in zip(with_map.boxes, without.boxes, strict=True):
        assert a.box_px == pytest.approx(b.box_px, abs=1e-6)
        assert a.visible_fraction == pytest.approx(b.visible_fraction)
    for column in (0, WIDTH_PX // 2, WIDTH_PX - 1):
        assert horizon_row(with_map.sky_mask, column) == pytest.approx(
            horizon_row(without.sky_mask, column), abs=2
        )


def test_agents_stand_on_the_terrain() -> None:
    """Everything raised by 0.5 m (terrain, robot) looks the same as the flat world."""
    raised = Heightmap.plane((200.0, 200.0), 1.0, height_m=0.5)
    agents = [person(12.0, 1.0)]
    on_map = only_box(render(Pose(z_m=0.5), agents, camera(), heightmap=raised))
    flat = only_box(render(Pose(), agents, camera()))
    assert on_map.box_px == pytest.approx(flat.box_px, abs=1e-6)


def test_ridge_raises_the_horizon_and_hides_what_is_behind_it() -> None:
    pose = Pose(x_m=-CAMERA_X_M)  # camera at x = 0
    agent = [person(20.0, 0.0)]
    # The ridge's near edge at 8 m, 1.35 m high, seen from 1.2 m: the sight line over it
    # passes 1.575 m at 20 m, so only the head and shoulders of a 1.8 m person there show.
    ridge = render(pose, agent, camera(), heightmap=ridge_map(1.35))
    open_field = render(pose, agent, camera())
    assert only_box(open_field).visible_fraction == pytest.approx(1.0, abs=0.02)
    hidden = only_box(ridge).visible_fraction
    assert 0.0 < hidden < 0.25
    # The horizon is the ridge's near top edge: (1.35 − 1.2)/8 above the optical axis.
    expected = CY_PX - FOCAL_PX * (1.35 - CAMERA_Z_M) / 8.0
    column = 100  # away from the person, whose head stands above the ridge
    assert horizon_row(ridge.sky_mask, column) == pytest.approx(expected, abs=2.0)
    # Agent pixels never sit where the ground is nearer.
    fully_hidden = only_box(render(pose, agent, camera(), heightmap=ridge_map(2.0)))
    assert fully_hidden.visible_fraction == 0.0


# --- depth ---------------------------------------------------------------------------------------


def test_depth_image_of_ground_and_agent() -> None:
    rendered = render(Pose(), [person(CAMERA_X_M + 10.0, 0.0)], camera(), with_depth=True)
    assert rendered.depth_m is not None
    depth = rendered.depth_m
    assert np.isinf(depth[0]).all()
    # Ground at row v: depth = f·z / (v − cy) (pitch 0), within the 2-pixel background grid.
    row = 400
    assert depth[row, 50] == pytest.approx(FOCAL_PX * CAMERA_Z_M / (row - CY_PX), rel=0.02)
    box = only_box(rendered)
    assert depth[int(box.box_px[1] + box.box_px[3] * 0.35), int(CX_PX)] == pytest.approx(10.0)


# --- Bayer ---------------------------------------------------------------------------------------


def test_bayer_mosaic_round_trip_recovers_colours() -> None:
    agents = [person(6.0, 0.0), [9.0, 2.0, 0.9, 1.4], [12.0, -3.0, 0.6, 0.9]]
    rendered = render(Pose(), agents, camera(10.0), agent_classes=["person", "cow", "sheep"])
    mosaic = encode_pixels(rendered.image_rgb, "BayerRG8")
    assert mosaic.shape == (HEIGHT_PX, WIDTH_PX)
    # BayerRG8: R at (even, even), B at (odd, odd).
    assert (mosaic[0::2, 0::2] == rendered.image_rgb[0::2, 0::2, 0]).all()
    assert (mosaic[1::2, 1::2] == rendered.image_rgb[1::2, 1::2, 2]).all()
    decoded = to_rgb(mosaic, "BayerRG8")
    error = np.abs(decoded.astype(int) - rendered.image_rgb.astype(int))
    assert error.mean() < 6.0
    # Inside the flat-coloured silhouettes and the sky the colours come back nearly exact.
    flat = (rendered.agent_index_map >= 0) | rendered.sky_mask
    flat = cv2.erode(flat.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert flat.sum() > 1000
    assert error[flat].mean() < 1.0
    assert np.percentile(error[flat], 99) <= 3


# --- determinism ---------------------------------------------------------------------------------


def crowd(count: int, seed: int = 7) -> tuple[npt.NDArray[np.float64], list[str]]:
    rng = np.random.default_rng(seed)
    agents = np.column_stack(
        [
            rng.uniform(4.0, 40.0, count),
            rng.uniform(-12.0, 12.0, count),
            np.full(count, 0.5),
            rng.uniform(0.9, 1.9, count),
        ]
    )
    return agents, [AGENT_CLASSES[i % len(AGENT_CLASSES)] for i in range(count)]


def test_deterministic_for_a_seed() -> None:
    agents, classes = crowd(20)
    settings = RenderSettings(noise_sigma_count=2.0)
    frames = [
        render(
            Pose(), agents, camera(10.0), None, classes, np.random.default_rng(3), settings=settings
        )
        for _ in range(2)
    ]
    assert np.array_equal(frames[0].image_rgb, frames[1].image_rgb)
    assert frames[0].boxes == frames[1].boxes
    other = render(
        Pose(), agents, camera(10.0), None, classes, np.random.default_rng(4), settings=settings
    )
    assert not np.array_equal(frames[0].image_rgb, other.image_rgb)
    assert other.boxes == frames[0].boxes  # noise and colours only, never geometry
    # Without an rng, only the texture seed matters.
    a = render(Pose(), agents, camera(10.0), None, classes)
    b = render(Pose(), agents, camera(10.0), None, classes)
    c = render(Pose(), agents, camera(10.0), None, classes, settings=RenderSettings(texture_seed=1))
    assert np.array_equal(a.image_rgb, b.image_rgb)
    assert not np.array_equal(a.image_rgb, c.image_rgb)


def test_ground_texture_is_anchored_in_the_world() -> None:
    """Moving the robot by one texture tile (15.36 m) shows the same ground."""
    tile_m = RenderSettings().grass_texel_m * 512
    a = render(Pose(), [], camera(30.0)).image_rgb
    b = render(Pose(x_m=tile_m), [], camera(30.0)).image_rgb
    c = render(Pose(x_m=0.37), [], camera(30.0)).image_rgb
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 3


# --- classes and inputs --------------------------------------------------------------------------


def test_every_class_is_drawn_in_its_colours() -> None:
    agents = [[8.0, 6.0 - 4.0 * i, 0.8, 1.6] for i in range(len(AGENT_CLASSES))]
    rendered = render(Pose(), agents, camera(), agent_classes=list(AGENT_CLASSES))
    means = []
    for box in rendered.boxes:
        pixels = rendered.image_rgb[rendered.agent_index_map == box.agent_index]
        assert len(pixels) > 200
        means.append(pixels.mean(axis=0))
    # Four visibly different colourings.
    for i in range(len(means)):
        for j in range(i + 1, len(means)):
            assert np.abs(means[i] - means[j]).sum() > 30


def test_animal_box_is_wider_than_a_person_box() -> None:
    rendered = render(
        Pose(),
        [[10.0, 2.0, 1.0, 1.5], [10.0, -2.0, 0.5, 1.5]],
        camera(),
        agent_classes=["cow", "person"],
    )
    by_index = {box.agent_index: box for box in rendered.boxes}
    assert by_index[0].box_px[2] > 2 * by_index[1].box_px[2]
    assert by_index[0].class_name == "cow"


@pytest.mark.parametrize(
    "agents",
    [np.zeros((2, 3)), [[1.0, 2.0, 0.5, math.nan]], [[1.0, 2.0, 0.0, 1.8]], [[1, 2, 0.5, -1]]],
)
def test_bad_agents_are_refused(agents: npt.ArrayLike) -> None:
    with pytest.raises(ValueError, match="agents"):
        render(Pose(), agents, camera())


def test_bad_classes_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown agent classes"):
        render(Pose(), [person(5.0, 0.0)], camera(), agent_classes=["dog"])
    with pytest.raises(ValueError, match="1 agent classes for 2 agents"):
        render(Pose(), [person(5.0, 0.0), person(6.0, 0.0)], camera(), agent_classes=["cow"])


@pytest.mark.parametrize(
    "field, value",
    [
        ("max_range_m", 0.0),
        ("near_m", -1.0),
        ("grass_texel_m", 0.0),
        ("haze_m", math.inf),
        ("haze_max_ratio", 1.5),
        ("colour_jitter_ratio", 1.0),
        ("noise_sigma_count", -1.0),
        ("background_downsample_count", 0),
        ("background_downsample_count", 5),
        ("terrain_samples_count", 4),
        ("terrain_first_m", 0.0),
        ("terrain_last_m", 0.1),
    ],
)
def test_bad_render_settings_are_refused(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        RenderSettings(**{field: value})  # type: ignore[arg-type]


def test_odd_sizes_fall_back_to_a_full_resolution_background() -> None:
    settings = CameraSettings(
        width_px=321,
        height_px=240,
        pixel_format="RGB8",
        intrinsics=CameraIntrinsicsSettings(fx_px=300.0, fy_px=300.0, cx_px=160.0, cy_px=120.0),
    )
    renderer = CameraRenderer(settings)
    assert renderer.background_step == 1
    assert renderer.render(Pose(), [person(6.0, 0.0)]).image_rgb.shape == (240, 321, 3)


# --- speed ----------------------------------------------------------------------------------------


def test_fifty_agents_at_640_by_512_render_fast() -> None:
    agents, classes = crowd(50)
    renderer = CameraRenderer(camera(10.0))
    rendered = renderer.render(Pose(), agents, None, classes)
    assert len(rendered.boxes) >= 40
    times_s = []
    for _ in range(10):
        start = time.perf_counter()
        renderer.render(Pose(yaw_rad=0.01), agents, None, classes)
        times_s.append(time.perf_counter() - start)
    # ~8 ms on an idle core; the bound leaves room for a loaded test machine.
    assert min(times_s) < 0.040
