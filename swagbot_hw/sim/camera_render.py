"""The camera's image of the simulated world, by pinhole projection, with ground-truth boxes.

`CameraRenderer` draws what the Grasshopper3 would see from a robot standing at a `Pose`:
a sky gradient above the horizon, procedural grass below it and the crowd's agents as flat
upright silhouettes (a person: legs, an elliptical torso and a head; a cow, sheep or horse:
a horizontal elliptical body on four legs, a neck and a head), each in its class colours.
Agents are drawn far to near (painter's algorithm), so a nearer agent hides a farther one,
and every agent in view gets a box: its projected extent clipped to the image, with the
fraction of its silhouette that is visible (hidden by nearer agents, the terrain or the image
edge). The per-pixel agent index map, the sky mask and, on request, a depth image come with it.

Geometry goes through `drivers.camera.CameraCalibration` — the same object the camera driver
and the fusion project with — so a box lies exactly where `project_points` puts the agent:

- world → base: `Pose` (R = Rz(yaw)·Ry(pitch)·Rx(roll), p_world = R·p_base + t);
- base → camera body (x along the optical axis, y left, z up): the `[camera.extrinsics]`
  pose, Rz(yaw)·Ry(pitch)·Rx(roll), positive pitch looking down, positive yaw looking left;
- body → optical (x right, y down, z forward), then the intrinsics and the OpenCV distortion.

Ground: without a heightmap the world's ground is the plane z = 0 (agents' feet on it) and
the horizon is where the rays turn upward. With a heightmap each pixel's ray is intersected
with the terrain profile sampled along its bearing (one profile per image column's worth of
bearing, the running maximum of the elevation angle giving the hills' skyline), so the
ground/sky boundary follows the hills, agents stand on the terrain and hills hide them.

What it does not model: lighting and shading, shadows, exposure, motion blur, rolling
shutter, lens vignetting, sensor noise other than optional Gaussian noise, the silhouettes'
thickness (they are billboards facing the camera; an animal is always seen side-on, its head
to one side chosen by its index), animation (legs do not move), obstacles and fences (agents
only), and agents that cross the camera's near plane (they are skipped, not clipped).
Speed (640 × 512, 50 agents, one core): about 8–10 ms on flat ground, 22–27 ms on a
heightmap (`docs/camera_render.md`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from drivers.camera import CameraCalibration
from swagbot_hw.config.camera import CameraSettings
from swagbot_hw.sim.raycast import Pose
from swagbot_hw.sim.terrain import Heightmap

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
ImageRgb = npt.NDArray[np.uint8]

#: Classes the renderer can draw, and the class of an agent when none is given.
AGENT_CLASSES: tuple[str, ...] = ("person", "cow", "sheep", "horse")
DEFAULT_AGENT_CLASS = "person"

_SKY_ZENITH_RGB = np.array([70.0, 120.0, 200.0])
_SKY_HORIZON_RGB = np.array([190.0, 210.0, 230.0])
#: Grass colour stops for the texture's value 0, 128 and 255.
_GRASS_STOPS_RGB = np.array([[35.0, 70.0, 25.0], [75.0, 125.0, 45.0], [135.0, 160.0, 70.0]])
#: Side of the grass texture tile (texels, a power of two) and its mip levels.
_TEXTURE_SIZE = 512
_TEXTURE_LEVELS = 7
#: Haze bins over [0, _HAZE_SPAN · haze_m] of ray length, and sky bins over elevation.
_HAZE_BINS = 64
_HAZE_SPAN = 4.0
_SKY_BINS = 128
#: Rays whose upward component is above −this miss a flat ground (grazing, numerically).
_GRAZING_Z = 1e-6
#: Sub-pixel precision of the polygon vertices handed to cv2.fillPoly (bits).
_SHIFT_BITS = 4
#: Largest side (px) at which an agent's whole silhouette is rasterised for its area; larger
#: ones are rasterised scaled down (their visible fraction then has ~1 % quantisation).
_AREA_PATCH_PX = 256
#: Ellipse outlines are polygons of this many vertices (a multiple of 4: the extremes are on it).
_ELLIPSE_VERTICES = 24
#: Terrain slopes (tan of the elevation seen from the camera) are clipped to ±this.
_SLOPE_LIMIT = 50.0


@dataclass(frozen=True)
class RenderSettings:
    """How the world is drawn (not the camera: that is `CameraSettings`)."""

    max_range_m: float = 100.0
    """Agents farther than this from the camera, horizontally, are not drawn (m), > 0."""
    near_m: float = 0.2
    """An agent with any silhouette point nearer than this along the optical axis is
    skipped (behind the camera or crossing its near plane) (m), > 0."""
    texture_seed: int = 0
    """Seed of the grass texture (the same seed gives the same ground everywhere)."""
    grass_texel_m: float = 0.03
    """Side of one grass texel on the ground (m), > 0; the texture repeats every 512."""
    haze_m: float = 120.0
    """Ray length over which the ground fades towards the horizon colour (m), > 0."""
    haze_max_ratio: float = 0.7
    """Largest haze fraction, so that the ground stays distinct from the sky, in [0, 1]."""
    colour_jitter_ratio: float = 0.15
    """With an `rng`, each agent's colours are scaled by 1 ± up to this, in [0, 1)."""
    noise_sigma_count: float = 0.0
    """With an `rng`, Gaussian pixel noise of this standard deviation (grey levels), ≥ 0
    (off by default: drawing it costs as much as the rest of the frame)."""
    background_downsample_count: int = 2
    """Sky and ground are computed on a grid this many times coarser than the image, in
    1–4 (1 when it does not divide the image size): 2 costs a quarter of full resolution
    and blurs the horizon by about a pixel."""
    terrain_samples_count: int = 96
    """Samples along each bearing's terrain profile (heightmap only), ≥ 8."""
    terrain_first_m: float = 0.3
    """Nearest terrain sample along a bearing (m), > 0; farther ones are spaced
    geometrically out to `terrain_last_m`, and one more at 100 km makes the map's clamped
    edge a plane out to the horizon."""
    terrain_last_m: float = 300.0
    """Farthest regular terrain sample (m), > terrain_first_m."""

    def __post_init__(self) -> None:
        checks = (
            ("max_range_m", self.max_range_m > 0.0),
            ("near_m", self.near_m > 0.0),
            ("grass_texel_m", self.grass_texel_m > 0.0),
            ("haze_m", self.haze_m > 0.0),
            ("haze_max_ratio", 0.0 <= self.haze_max_ratio <= 1.0),
            ("colour_jitter_ratio", 0.0 <= self.colour_jitter_ratio < 1.0),
            ("noise_sigma_count", self.noise_sigma_count >= 0.0),
            ("background_downsample_count", 1 <= self.background_downsample_count <= 4),
            ("terrain_samples_count", self.terrain_samples_count >= 8),
            ("terrain_first_m", self.terrain_first_m > 0.0),
            ("terrain_last_m", self.terrain_last_m > self.terrain_first_m),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if not (ok and math.isfinite(value)):
                raise ValueError(f"RenderSettings.{name} out of range: {value!r}")


class AgentBox(NamedTuple):
    """One agent's ground truth in the image.

    `box_px` is (left, top, width, height) in pixels (floats, the projected silhouette's
    extent clipped to the image); `visible_fraction` is the part of the whole silhouette's
    area (the off-image part included) that is drawn, in [0, 1].
    """

    agent_index: int
    class_name: str
    box_px: tuple[float, float, float, float]
    visible_fraction: float


@dataclass(frozen=True, eq=False)
class Rendered:
    """One rendered frame.

    Attributes:
        image_rgb: (H, W, 3) uint8 RGB.
        boxes: the agents in view, nearest last (the drawing order).
        agent_index_map: (H, W) int32, the agent drawn at each pixel, −1 for none.
        sky_mask: (H, W) bool, pixels that show sky.
        agent_depth_m: (n,) depth of each agent's centre (at half its height) along the
            optical axis (m), NaN for agents not drawn.
        depth_m: (H, W) float32 depth along the optical axis (m; inf for sky; an agent's
            pixels carry its centre's depth), or None when not asked for.
    """

    image_rgb: ImageRgb
    boxes: list[AgentBox]
    agent_index_map: npt.NDArray[np.int32]
    sky_mask: npt.NDArray[np.bool_]
    agent_depth_m: FloatArray
    depth_m: Float32Array | None = None


# --- silhouettes -------------------------------------------------------------------------------


class _Part(NamedTuple):
    """One filled polygon of a silhouette template: (lateral, up) vertices, colour role.

    Lateral coordinates are in units of the agent's `lateral_scale` (its height for a
    person, its body length for an animal), up coordinates in units of its height.
    """

    vertices: FloatArray
    role: int


class _ClassStyle(NamedTuple):
    """A class's silhouette parts and colours (per role), and how its lateral size is set."""

    parts: tuple[_Part, ...]
    colours_rgb: FloatArray
    lateral_from_radius: bool


def _ellipse(centre: tuple[float, float], semi: tuple[float, float]) -> FloatArray:
    angles = np.linspace(0.0, 2.0 * np.pi, _ELLIPSE_VERTICES, endpoint=False)
    return np.column_stack(
        [centre[0] + semi[0] * np.cos(angles), centre[1] + semi[1] * np.sin(angles)]
    )


def _quad(left: float, right: float, bottom: float, top: float) -> FloatArray:
    return np.array([[left, bottom], [right, bottom], [right, top], [left, top]], np.float64)


_LEG, _BODY, _HEAD = 0, 1, 2

#: A person 1 unit tall: legs to 0.5, torso 0.45–0.85, head to 1.
_PERSON_PARTS = (
    _Part(_quad(-0.11, -0.015, 0.0, 0.52), _LEG),
    _Part(_quad(0.015, 0.11, 0.0, 0.52), _LEG),
    _Part(_ellipse((0.0, 0.65), (0.13, 0.2)), _BODY),
    _Part(_ellipse((0.0, 0.925), (0.055, 0.075)), _HEAD),
)


def _animal_parts(body_semi_up: float, leg_top: float) -> tuple[_Part, ...]:
    """A side-on quadruped 1 long (lateral, head towards +) and 1 tall."""
    body_centre_up = leg_top + body_semi_up * 0.8
    legs = tuple(
        _Part(_quad(x, x + 0.06, 0.0, leg_top + 0.05), _LEG) for x in (-0.36, -0.26, 0.16, 0.26)
    )
    neck = np.array(
        [[0.25, body_centre_up], [0.33, body_centre_up + 0.12], [0.42, 0.86], [0.34, 0.72]]
    )
    return (
        *legs,
        _Part(_ellipse((-0.04, body_centre_up), (0.38, body_semi_up)), _BODY),
        _Part(neck, _BODY),
        _Part(_ellipse((0.42, 0.9), (0.08, 0.1)), _HEAD),
    )


_STYLES: dict[str, _ClassStyle] = {
    # Colour roles: legs, body, head. A hi-vis jacket: people stand out from the grass.
    "person": _ClassStyle(
        _PERSON_PARTS, np.array([[45.0, 45.0, 70.0], [230, 90, 30], [225, 180, 150]]), False
    ),
    "cow": _ClassStyle(
        _animal_parts(0.2, 0.42), np.array([[40.0, 35.0, 30.0], [70, 50, 40], [60, 45, 35]]), True
    ),
    "sheep": _ClassStyle(
        _animal_parts(0.27, 0.3),
        np.array([[60.0, 55.0, 50.0], [225, 220, 200], [90, 80, 70]]),
        True,
    ),
    "horse": _ClassStyle(
        _animal_parts(0.16, 0.52),
        np.array([[90.0, 55.0, 30.0], [150, 85, 40], [135, 75, 35]]),
        True,
    ),
}


class _Templates(NamedTuple):
    """All parts of one class stacked: vertices (V, 2), part starts (P + 1,), roles (P,)."""

    vertices: FloatArray
    starts: npt.NDArray[np.intp]
    roles: npt.NDArray[np.intp]


def _stack(style: _ClassStyle) -> _Templates:
    sizes = [len(part.vertices) for part in style.parts]
    return _Templates(
        np.concatenate([part.vertices for part in style.parts]),
        np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp),
        np.array([part.role for part in style.parts], np.intp),
    )


_TEMPLATES: dict[str, _Templates] = {name: _stack(style) for name, style in _STYLES.items()}


# --- ground texture ----------------------------------------------------------------------------


def grass_texture(seed: int, size: int = _TEXTURE_SIZE, levels: int = _TEXTURE_LEVELS) -> ImageRgb:
    """A periodic grass-noise tile and its blurred levels: (levels, size, size) uint8.

    Pink-ish noise shaped in the frequency domain (so it tiles), level k blurred with a
    Gaussian of 2^k − 1 texels, so far ground, where a pixel covers many texels, shows the
    local average instead of aliasing. Deterministic for `seed`.
    """
    rng = np.random.default_rng(seed)
    white = rng.standard_normal((size, size))
    spectrum = np.fft.fft2(white)
    frequency = np.hypot(*np.meshgrid(np.fft.fftfreq(size), np.fft.fftfreq(size)))
    frequency[0, 0] = 1.0 / size
    shaped = spectrum / frequency**0.8
    out = np.empty((levels, size, size), np.uint8)
    base = np.real(np.fft.ifft2(shaped))
    scale = 3.0 * float(base.std())
    for level in range(levels):
        sigma = 2.0**level - 1.0
        blur = np.exp(-2.0 * (np.pi * sigma * frequency) ** 2) if sigma > 0 else 1.0
        field = np.real(np.fft.ifft2(shaped * blur))
        out[level] = np.clip(128.0 + 127.0 * field / scale, 0, 255).astype(np.uint8)
    return out


def _colour_table(settings: RenderSettings) -> ImageRgb:
    """Colours indexed by haze bin · 256 + texture value (ground), then by sky bin."""
    value = np.arange(256.0)[:, None]
    low = _GRASS_STOPS_RGB[0] + (_GRASS_STOPS_RGB[1] - _GRASS_STOPS_RGB[0]) * value / 128.0
    high = _GRASS_STOPS_RGB[1] + (_GRASS_STOPS_RGB[2] - _GRASS_STOPS_RGB[1]) * (value - 128) / 127
    grass = np.where(value < 128, low, high)
    ray_length = (np.arange(_HAZE_BINS) + 0.5) * (_HAZE_SPAN * settings.haze_m / _HAZE_BINS)
    haze = settings.haze_max_ratio * (1.0 - np.exp(-ray_length / settings.haze_m))
    haze = haze[:, None, None]
    ground = grass[None] * (1.0 - haze) + _SKY_HORIZON_RGB * haze
    elevation = ((np.arange(_SKY_BINS) + 0.5) / _SKY_BINS)[:, None]
    sky = _SKY_HORIZON_RGB + (_SKY_ZENITH_RGB - _SKY_HORIZON_RGB) * np.sqrt(elevation)
    table = np.concatenate([ground.reshape(-1, 3), sky])
    return np.ascontiguousarray(np.clip(np.rint(table), 0, 255).astype(np.uint8))


# --- the renderer ------------------------------------------------------------------------------


class CameraRenderer:
    """Renders frames for one camera calibration; build once, call `render` per frame.

    The per-pixel rays (distortion undone), the grass texture and the colour table are made
    here, once; a frame only rotates the rays into the world. Sky and ground are computed on
    a grid `background_downsample_count` times coarser and scaled up (bilinear colour,
    nearest ray length); agents are drawn at full resolution.
    """

    def __init__(
        self, camera_settings: CameraSettings, settings: RenderSettings | None = None
    ) -> None:
        """Prepare the rays and textures of `camera_settings` (size, intrinsics, extrinsics).

        Raises:
            ValueError: a `RenderSettings` value out of range (from its constructor).
        """
        self.settings = settings if settings is not None else RenderSettings()
        self.calibration = CameraCalibration.from_settings(camera_settings)
        self.width_px = self.calibration.width_px
        self.height_px = self.calibration.height_px
        step = self.settings.background_downsample_count
        if self.width_px % step or self.height_px % step:
            step = 1  # a coarse grid that does not tile the image would shift the ground
        self.background_step = step
        self._low_shape = (self.height_px // step, self.width_px // step)
        rays = _pixel_rays_base(self.calibration, step).reshape(-1, 3)
        self._rays_base = [np.ascontiguousarray(rays[:, axis], np.float32) for axis in range(3)]
        optical_axis_base = self.calibration.base_from_optical[:3, 2]
        self._optical_z = np.ascontiguousarray(rays @ optical_axis_base, np.float32)
        self._texture = grass_texture(self.settings.texture_seed).reshape(-1)
        self._colours = _colour_table(self.settings)
        self._focal_px = float(self.calibration.camera_matrix[0, 0]) / step
        self._part_colours = {
            name: [tuple(float(c) for c in rgb) for rgb in style.colours_rgb]
            for name, style in _STYLES.items()
        }

    def render(
        self,
        pose: Pose,
        agents: npt.ArrayLike,
        heightmap: Heightmap | None = None,
        agent_classes: Sequence[str] | None = None,
        rng: np.random.Generator | None = None,
        *,
        with_depth: bool = False,
    ) -> Rendered:
        """The camera's image of the world from a robot at `pose`.

        Args:
            pose: the robot's base frame in the world.
            agents: (n, 4) rows (x_m, y_m, radius_m, height_m) in the world, feet on the
                ground (z = 0, or the heightmap's height at (x, y)).
            heightmap: the terrain; None: the flat ground z = 0.
            agent_classes: n names from `AGENT_CLASSES`; None: all `person`.
            rng: per-agent colour jitter and pixel noise (see `RenderSettings`); None: none,
                and the frame depends on its inputs and the texture seed only.
            with_depth: also return the per-pixel depth image.

        Raises:
            ValueError: `agents` not (n, 4) or not finite, a radius or height ≤ 0,
                `agent_classes` of another length or naming an unknown class.
        """
        agent_rows = _checked_agents(agents)
        classes = _checked_classes(agent_classes, len(agent_rows))
        rotation = pose.rotation()
        camera_world = rotation @ self.calibration.position_m + pose.translation_m()
        wx, wy, wz = self._world_rays(rotation)
        if heightmap is None:
            low_length = _flat_ground(wz, float(camera_world[2]))
        else:
            low_length = self._terrain_ground(wx, wy, wz, camera_world, heightmap)
        low_image = self._background(camera_world, wx, wy, wz, low_length)
        size = (self.width_px, self.height_px)
        background: ImageRgb = low_image
        ray_length: Float32Array = low_length
        if self.background_step > 1:
            background = np.asarray(
                cv2.resize(low_image, size, interpolation=cv2.INTER_LINEAR), np.uint8
            )
            ray_length = np.asarray(
                cv2.resize(
                    low_length.reshape(self._low_shape), size, interpolation=cv2.INTER_NEAREST
                ),
                np.float32,
            ).reshape(-1)
        # Only the terrain test needs the background again after the agents are drawn.
        image = background.copy() if heightmap is not None else background
        labels = np.zeros((self.height_px, self.width_px), np.uint16)
        drawn = self._draw_agents(
            image, labels, pose, camera_world, agent_rows, classes, heightmap, rng
        )
        if heightmap is not None:
            # Hills hide agents: restore the ground where it is nearer than the agent.
            length_image = ray_length.reshape(self.height_px, self.width_px)
            for index in drawn.order:
                rows, columns = _box_slices(drawn.boxes_px[index])
                hidden = (labels[rows, columns] == index + 1) & (
                    length_image[rows, columns] < drawn.near_range_m[index]
                )
                if hidden.any():
                    image[rows, columns][hidden] = background[rows, columns][hidden]
                    labels[rows, columns][hidden] = 0
        visible_labels = labels.reshape(-1)
        label_image = visible_labels.reshape(self.height_px, self.width_px)
        boxes = [
            AgentBox(
                int(index),
                classes[index],
                drawn.boxes_px[index],
                min(
                    1.0,
                    _count_in_box(label_image, drawn.boxes_px[index], index + 1)
                    / float(drawn.area_px[index]),
                ),
            )
            for index in drawn.order
        ]
        if rng is not None and self.settings.noise_sigma_count > 0.0:
            noise = rng.standard_normal(image.shape, dtype=np.float32)
            noisy = image + noise * np.float32(self.settings.noise_sigma_count)
            image = np.clip(noisy, 0, 255).astype(np.uint8)
        index_map = visible_labels.reshape(self.height_px, self.width_px).astype(np.int32) - 1
        sky = np.isinf(ray_length).reshape(self.height_px, self.width_px) & (index_map < 0)
        depth = None
        if with_depth:
            optical_z: Float32Array = self._optical_z
            if self.background_step > 1:
                optical_z = np.asarray(
                    cv2.resize(
                        optical_z.reshape(self._low_shape), size, interpolation=cv2.INTER_NEAREST
                    ),
                    np.float32,
                ).reshape(-1)
            depth_flat = ray_length * optical_z
            agent_depth = np.concatenate([[np.inf], drawn.depth_m]).astype(np.float32)
            on_agent = visible_labels > 0
            depth_flat[on_agent] = agent_depth[visible_labels[on_agent]]
            depth = depth_flat.astype(np.float32).reshape(self.height_px, self.width_px)
        return Rendered(image, boxes, index_map, sky, drawn.depth_m, depth)

    # --- background ----------------------------------------------------------------------------

    def _world_rays(self, rotation: FloatArray) -> tuple[Float32Array, Float32Array, Float32Array]:
        rx, ry, rz = self._rays_base
        r = rotation.astype(np.float32)
        return (
            r[0, 0] * rx + r[0, 1] * ry + r[0, 2] * rz,
            r[1, 0] * rx + r[1, 1] * ry + r[1, 2] * rz,
            r[2, 0] * rx + r[2, 1] * ry + r[2, 2] * rz,
        )

    def _background(
        self,
        camera_world: FloatArray,
        wx: Float32Array,
        wy: Float32Array,
        wz: Float32Array,
        ray_length: Float32Array,
    ) -> ImageRgb:
        """Sky and textured ground on the background grid: (h, w, 3) uint8."""
        settings = self.settings
        ground = np.isfinite(ray_length)
        length = np.where(ground, ray_length, np.float32(0.0))
        inverse_texel = np.float32(1.0 / settings.grass_texel_m)
        mask = _TEXTURE_SIZE - 1
        # World position of the ground point, in texels; the texture tiles, so only the
        # position modulo the tile matters (taken before scaling, to keep float32 precise).
        tile_m = settings.grass_texel_m * _TEXTURE_SIZE
        origin = np.mod(camera_world[:2], tile_m) * inverse_texel
        u = (np.float32(origin[0]) + length * wx * inverse_texel).astype(np.int32) & mask
        v = (np.float32(origin[1]) + length * wy * inverse_texel).astype(np.int32) & mask
        # Mip level from the pixel's footprint on the ground (across × along the ray).
        footprint = length * np.float32(inverse_texel / self._focal_px)
        footprint /= np.sqrt(np.maximum(np.abs(wz), np.float32(1e-3)))
        level = np.log2(np.maximum(footprint, np.float32(1e-6)))
        level_index = np.clip(level + np.float32(1.0), 0, _TEXTURE_LEVELS - 1).astype(np.int32)
        texel = level_index * (_TEXTURE_SIZE * _TEXTURE_SIZE) + v * _TEXTURE_SIZE + u
        value = self._texture[texel].astype(np.int32)
        haze_bin = np.minimum(
            length * np.float32(_HAZE_BINS / (_HAZE_SPAN * settings.haze_m)), _HAZE_BINS - 1
        ).astype(np.int32)
        sky_bin = np.clip(wz * np.float32(_SKY_BINS), 0, _SKY_BINS - 1).astype(np.int32)
        index = np.where(ground, haze_bin * 256 + value, _HAZE_BINS * 256 + sky_bin)
        colours: ImageRgb = self._colours[index]
        return colours.reshape(*self._low_shape, 3)

    def _terrain_ground(
        self,
        wx: Float32Array,
        wy: Float32Array,
        wz: Float32Array,
        camera_world: FloatArray,
        heightmap: Heightmap,
    ) -> Float32Array:
        """Ray length to the terrain per pixel (m), inf for sky.

        Along B bearings spanning the image, the terrain is sampled at K distances; the
        running maximum of the slope (h − z_camera)/d is the skyline seen so far. A ray of
        slope s hits the ground between the last sample whose running maximum is below s and
        the next; the crossing is interpolated linearly between them.
        """
        settings = self.settings
        horizontal = np.sqrt(wx * wx + wy * wy)
        bearing = np.arctan2(wy, wx)
        # Bearings relative to the median one, so the image's span does not wrap at ±π.
        centre = float(np.arctan2(np.mean(wy), np.mean(wx)))
        relative = np.mod(bearing - np.float32(centre) + np.float32(np.pi), np.float32(2 * np.pi))
        relative -= np.float32(np.pi)
        low, high = float(relative.min()), float(relative.max())
        bins = max(2, self._low_shape[1])
        step = max((high - low) / (bins - 1), 1e-9)
        bin_index = np.rint((relative - np.float32(low)) / np.float32(step)).astype(np.int64)
        bin_bearing = centre + low + step * np.arange(bins)
        distances = np.concatenate(
            [
                [0.0],
                np.geomspace(
                    settings.terrain_first_m,
                    settings.terrain_last_m,
                    settings.terrain_samples_count,
                ),
                [1e5],
            ]
        )
        xs = camera_world[0] + np.cos(bin_bearing)[:, None] * distances[None, :]
        ys = camera_world[1] + np.sin(bin_bearing)[:, None] * distances[None, :]
        heights = heightmap.height_at(xs, ys)
        height_above = camera_world[2] - heights
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.clip(-height_above / distances, -_SLOPE_LIMIT, _SLOPE_LIMIT)
        slope[:, 0] = -_SLOPE_LIMIT
        skyline = np.maximum.accumulate(slope, axis=1)
        count = distances.size
        offset = 4.0 * _SLOPE_LIMIT
        keys = np.clip(wz / np.maximum(horizontal, np.float32(1e-6)), -_SLOPE_LIMIT, _SLOPE_LIMIT)
        # One sorted array for all bearings: bearing b's skyline shifted by b · offset.
        shifted = (skyline + offset * np.arange(bins)[:, None]).reshape(-1)
        key_shifted = keys.astype(np.float64) + offset * bin_index
        key_shifted = np.maximum(key_shifted, offset * bin_index - _SLOPE_LIMIT + 1e-9)
        found = np.searchsorted(shifted, key_shifted, side="left")
        sample = found - bin_index * count
        hit = sample < count
        sample = np.clip(sample, 1, count - 1)
        flat_index = bin_index * count + sample
        above = height_above.reshape(-1)
        d_far = distances[sample]
        d_near = distances[sample - 1]
        # Gap between ray and terrain at both samples: positive above the ground.
        gap_near = above[flat_index - 1] + keys * d_near
        gap_far = above[flat_index] + keys * d_far
        with np.errstate(divide="ignore", invalid="ignore"):
            fraction = np.clip(gap_near / (gap_near - gap_far), 0.0, 1.0)
        fraction = np.nan_to_num(fraction, nan=1.0)
        distance = d_near + (d_far - d_near) * fraction
        with np.errstate(divide="ignore"):
            length = distance / np.maximum(horizontal, 1e-6)
        return np.where(hit, length, np.inf).astype(np.float32)

    # --- agents --------------------------------------------------------------------------------

    def _draw_agents(
        self,
        image: ImageRgb,
        labels: npt.NDArray[np.uint16],
        pose: Pose,
        camera_world: FloatArray,
        agents: FloatArray,
        classes: list[str],
        heightmap: Heightmap | None,
        rng: np.random.Generator | None,
    ) -> _DrawnAgents:
        """Draw the agents in view far to near into `image` and `labels` (agent index + 1)."""
        count = len(agents)
        settings = self.settings
        drawn = _DrawnAgents(
            np.zeros(0, np.intp),
            np.full(count, np.nan),
            np.full(count, np.inf),
            [(0.0, 0.0, 0.0, 0.0)] * count,
            np.ones(count),
        )
        if count == 0:
            return drawn
        x, y, radius, height = agents.T
        feet_z = np.zeros(count) if heightmap is None else heightmap.height_at(x, y)
        offset_xy = np.column_stack([x - camera_world[0], y - camera_world[1]])
        horizontal_m = np.hypot(offset_xy[:, 0], offset_xy[:, 1])
        in_range = (horizontal_m <= settings.max_range_m) & (horizontal_m > 0.0)
        # Billboards face the camera: lateral axis perpendicular to the line of sight.
        lateral = (
            np.column_stack([-offset_xy[:, 1], offset_xy[:, 0]])
            / np.maximum(horizontal_m, 1e-9)[:, None]
        )
        facing = np.where(np.arange(count) % 2 == 0, 1.0, -1.0)
        # Vertices of every agent in range, class by class: (agent, vertex, xyz) blocks.
        blocks: list[FloatArray] = []
        members: list[npt.NDArray[np.intp]] = []
        for name in AGENT_CLASSES:
            chosen = np.flatnonzero(in_range & (np.asarray(classes) == name))
            if chosen.size == 0:
                continue
            template = _TEMPLATES[name].vertices
            if _STYLES[name].lateral_from_radius:
                scale = np.minimum(2.0 * radius[chosen], 2.5 * height[chosen])
            else:
                scale = height[chosen]
            along = template[None, :, 0] * (scale * facing[chosen])[:, None]
            block = np.empty((chosen.size, len(template), 3))
            block[..., 0] = x[chosen, None] + along * lateral[chosen, 0, None]
            block[..., 1] = y[chosen, None] + along * lateral[chosen, 1, None]
            block[..., 2] = feet_z[chosen, None] + template[None, :, 1] * height[chosen, None]
            blocks.append(block.reshape(-1, 3))
            members.append(chosen)
        if not members:
            return drawn
        candidates = np.concatenate(members)
        sizes = np.concatenate(
            [np.full(m.size, len(_TEMPLATES[classes[m[0]]].vertices)) for m in members]
        )
        starts = np.concatenate([[0], np.cumsum(sizes)])
        centres_world = np.column_stack([x, y, feet_z + height / 2.0])[candidates]
        all_world = np.concatenate([*blocks, centres_world])
        base_points = (all_world - pose.translation_m()) @ pose.rotation()
        projected = self.calibration.project_points(base_points)
        vertex_count = int(starts[-1])
        uv, depth = projected.uv_px[:vertex_count], projected.depth_m[:vertex_count]
        centre_depth = projected.depth_m[vertex_count:]
        lows = np.minimum.reduceat(uv, starts[:-1], axis=0)
        highs = np.maximum.reduceat(uv, starts[:-1], axis=0)
        nearest = np.minimum.reduceat(depth, starts[:-1])
        left = np.maximum(lows[:, 0], 0.0)
        top = np.maximum(lows[:, 1], 0.0)
        right = np.minimum(highs[:, 0], float(self.width_px))
        bottom = np.minimum(highs[:, 1], float(self.height_px))
        shown = (nearest >= settings.near_m) & (right > left) & (bottom > top)
        near_range = np.linalg.norm(centres_world - camera_world, axis=1) - radius[candidates]
        for slot in np.flatnonzero(shown):
            index = int(candidates[slot])
            drawn.boxes_px[index] = (
                float(left[slot]),
                float(top[slot]),
                float(right[slot] - left[slot]),
                float(bottom[slot] - top[slot]),
            )
        shown_slots = np.flatnonzero(shown)
        drawn.depth_m[candidates[shown_slots]] = centre_depth[shown_slots]
        drawn.near_range_m[candidates[shown_slots]] = near_range[shown_slots]
        # Far to near; ties by index, so the order (and the image) is reproducible.
        order_slots = shown_slots[np.lexsort((candidates[shown_slots], -centre_depth[shown_slots]))]
        fixed = np.rint(uv * float(1 << _SHIFT_BITS)).astype(np.int32)
        jitter = settings.colour_jitter_ratio if rng is not None else 0.0
        for slot in order_slots:
            index = int(candidates[slot])
            parts = _TEMPLATES[classes[index]]
            colours = self._part_colours[classes[index]]
            if rng is not None and jitter > 0.0:
                factor = rng.uniform(1.0 - jitter, 1.0 + jitter, size=3)
                colours = [
                    tuple(float(c) for c in np.clip(np.array(rgb) * factor, 0, 255))
                    for rgb in colours
                ]
            agent_points = fixed[starts[slot] : starts[slot + 1]]
            polygons = [
                agent_points[parts.starts[part] : parts.starts[part + 1]]
                for part in range(len(parts.roles))
            ]
            label = index + 1
            for polygon, role in zip(polygons, parts.roles, strict=True):
                cv2.fillPoly(image, [polygon], colours[role], cv2.LINE_8, _SHIFT_BITS)
                cv2.fillPoly(labels, [polygon], label, cv2.LINE_8, _SHIFT_BITS)
            drawn.area_px[index] = _silhouette_area_px(agent_points, polygons)
        return drawn._replace(order=candidates[order_slots].astype(np.intp))


class _DrawnAgents(NamedTuple):
    """Per agent (indexed by agent): depth, range to its near side, box, whole area."""

    order: npt.NDArray[np.intp]
    depth_m: FloatArray
    near_range_m: FloatArray
    boxes_px: list[tuple[float, float, float, float]]
    area_px: FloatArray


def _box_slices(box_px: tuple[float, float, float, float]) -> tuple[slice, slice]:
    """Rows and columns of the pixels a box touches (every pixel of its agent among them)."""
    left, top = math.floor(box_px[0]), math.floor(box_px[1])
    right, bottom = math.ceil(box_px[0] + box_px[2]) + 1, math.ceil(box_px[1] + box_px[3]) + 1
    return slice(top, bottom), slice(left, right)


def _count_in_box(
    labels: npt.NDArray[np.uint16], box_px: tuple[float, float, float, float], label: int
) -> int:
    """Pixels of `labels` equal to `label` inside the box."""
    rows, columns = _box_slices(box_px)
    return int(np.count_nonzero(labels[rows, columns] == label))


def _silhouette_area_px(
    points: npt.NDArray[np.int32], polygons: list[npt.NDArray[np.int32]]
) -> float:
    """Pixels the whole silhouette covers (off-image parts included), by rasterising it
    alone, shifted by whole pixels so that the rasterisation matches the image's exactly;
    scaled down when it is larger than `_AREA_PATCH_PX`.

    `points` are all its vertices and `polygons` its parts, fixed point (`_SHIFT_BITS`)."""
    one = 1 << _SHIFT_BITS
    low = points.min(axis=0) // one
    high = -(-points.max(axis=0) // one)
    width, height = int(high[0] - low[0]) + 2, int(high[1] - low[1]) + 2
    shrink = min(1.0, _AREA_PATCH_PX / max(width, height))
    patch = np.zeros(
        (max(1, math.ceil(height * shrink)), max(1, math.ceil(width * shrink))), np.uint8
    )
    origin = (low * one).astype(np.int32)
    for polygon in polygons:
        shifted = polygon - origin
        if shrink < 1.0:
            shifted = np.rint(shifted * shrink).astype(np.int32)
        cv2.fillPoly(patch, [shifted], 1, cv2.LINE_8, _SHIFT_BITS)
    return max(1.0, float(np.count_nonzero(patch)) / (shrink * shrink))


def _pixel_rays_base(calibration: CameraCalibration, step: int) -> FloatArray:
    """Unit rays in `base` through the centres of the `step` × `step` pixel blocks, distortion
    undone: (H / step, W / step, 3). Step 1 is `CameraCalibration.pixel_rays_base`."""
    if step == 1:
        return calibration.pixel_rays_base()
    centre = (step - 1) / 2.0
    columns, rows = np.meshgrid(
        np.arange(0, calibration.width_px, step, dtype=np.float64) + centre,
        np.arange(0, calibration.height_px, step, dtype=np.float64) + centre,
    )
    pixels = np.stack([columns, rows], axis=-1).reshape(-1, 1, 2)
    k = calibration.camera_matrix
    if np.any(calibration.distortion_coeff):
        normalised = cv2.undistortPoints(pixels, k, calibration.distortion_coeff).reshape(-1, 2)
    else:
        normalised = (pixels.reshape(-1, 2) - k[:2, 2]) / np.array([k[0, 0], k[1, 1]])
    optical = np.column_stack([normalised, np.ones(len(normalised))])
    rays = optical @ calibration.base_from_optical[:3, :3].T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays.reshape(*columns.shape, 3)


def _flat_ground(wz: Float32Array, camera_height_m: float) -> Float32Array:
    """Ray length to the plane z = 0 (m), inf where the ray misses it."""
    if camera_height_m <= 0.0:
        return np.full(wz.shape, np.inf, np.float32)
    with np.errstate(divide="ignore"):
        length = np.float32(-camera_height_m) / wz
    return np.where(wz < -_GRAZING_Z, length, np.float32(np.inf)).astype(np.float32)


def _checked_agents(agents: npt.ArrayLike) -> FloatArray:
    rows = np.asarray(agents, np.float64)
    if rows.size == 0:
        return np.zeros((0, 4))
    if rows.ndim != 2 or rows.shape[1] != 4:
        raise ValueError(f"agents must be (n, 4) rows (x, y, radius, height), not {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise ValueError("agents must be finite")
    if np.any(rows[:, 2:] <= 0.0):
        raise ValueError("agents' radius and height must be > 0")
    return rows


def _checked_classes(agent_classes: Sequence[str] | None, count: int) -> list[str]:
    if agent_classes is None:
        return [DEFAULT_AGENT_CLASS] * count
    classes = list(agent_classes)
    if len(classes) != count:
        raise ValueError(f"{len(classes)} agent classes for {count} agents")
    unknown = sorted(set(classes) - set(AGENT_CLASSES))
    if unknown:
        raise ValueError(f"unknown agent classes {unknown}; known: {list(AGENT_CLASSES)}")
    return classes


@functools.lru_cache(maxsize=4)
def _renderer_for(camera_settings: CameraSettings, settings: RenderSettings) -> CameraRenderer:
    return CameraRenderer(camera_settings, settings)


def render(
    pose: Pose,
    agents: npt.ArrayLike,
    camera_settings: CameraSettings,
    heightmap: Heightmap | None = None,
    agent_classes: Sequence[str] | None = None,
    rng: np.random.Generator | None = None,
    *,
    settings: RenderSettings | None = None,
    with_depth: bool = False,
) -> Rendered:
    """One frame: `CameraRenderer.render` with a renderer cached per camera and settings.

    Raises:
        ValueError: see `CameraRenderer.render`.
    """
    renderer = _renderer_for(
        camera_settings, settings if settings is not None else RenderSettings()
    )
    return renderer.render(pose, agents, heightmap, agent_classes, rng, with_depth=with_depth)
