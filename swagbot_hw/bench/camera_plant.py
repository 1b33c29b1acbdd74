"""The bench plant's camera: renders the scene and hands the frames to the controller.

The camera's real wire, USB3 Vision, cannot be emulated here: a GenTL producer is a vendor's
shared library, and the only one at hand, the genicam wheel's `viky.cti` simulator, shows
its own bouncing ball, not our world. So on the bench the plant's camera **renders** (until
a scenario has a world, `DEFAULT_SCENE`: horizon, crop rows, coloured boxes, one of them
swaying; with a world, `sim/camera_render.py`'s view of the terrain and the crowd from the
robot's true pose) through the configured calibration, encodes each frame as the configured camera
sends it (a Bayer mosaic for a Bayer format) and writes it into a spool folder, one
`frame_NNNNNNNNN.pgm` (or `.ppm` for colour) per frame, renamed into place atomically, the
newest `ring_count` kept. The controller reads that folder with the `folder` backend in
`follow` mode: a real inter-process path through the same decode, stamping and drop counting
as on the robot, and the controller sees pixels only, never the scene. The plant points the
controller at the spool with `camera.backend = "folder"`, `camera.replay.folder_path` and
`camera.replay.follow = true` (its endpoint, like a pty's path). The GenTL code path itself is
covered by the driver tests against `viky.cti`; `docs/drivers/camera.md` says how to run the
bench against it instead.

What this source does not model: USB bandwidth limits, exposure, noise, a device clock.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import numpy.typing as npt

from drivers.camera import CameraCalibration, encode_pixels
from drivers.camera_synthetic import DEFAULT_SCENE, SceneBox, SceneRenderer
from swagbot_hw.config.camera import CameraSettings
from swagbot_hw.runtime.rate_loop import RateLoop

if TYPE_CHECKING:
    from swagbot_hw.bench.plant import Plant

log = logging.getLogger(__name__)

#: Seconds since the camera started → the RGB image (H, W, 3) uint8 it sees.
FrameSource = Callable[[float], npt.NDArray[np.uint8]]

#: Where spool folders go when the caller names none: memory-backed where the system has it.
_SHM = Path("/dev/shm")
#: The prefix of the spool's frame files (the controller's glob).
FRAME_PREFIX = "frame_"


def spool_file_name(sequence: int, pixels: npt.NDArray[np.uint8]) -> str:
    """`frame_NNNNNNNNN.pgm` for one-channel frames (mosaic, mono), `.ppm` for colour."""
    return f"{FRAME_PREFIX}{sequence:09d}{'.pgm' if pixels.ndim == 2 else '.ppm'}"


class PlantCamera:
    """Renders frames at the camera's rate into a spool folder the controller follows."""

    name = "camera"

    def __init__(
        self,
        settings: CameraSettings,
        override: Callable[[str, Any], None] | None = None,
        *,
        spool_root: Path | None = None,
        ring_count: int = 8,
        boxes: Sequence[SceneBox] = DEFAULT_SCENE,
        frames: FrameSource | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Prepare the source; nothing is rendered or written before `start`.

        Args:
            settings: the controller's camera settings (size, rate, pixel format, calibration).
            override: the plant's `override(key_path, value)`, told the spool's path on start.
            spool_root: where to make the spool folder; /dev/shm when writable, else the
                system's temporary folder.
            ring_count: frames kept in the spool; a reader more than this many frames behind
                loses frames (counted as dropped on its side).
            boxes: the stand-in scene (used without `frames`).
            frames: seconds since start → an RGB image of the camera's size: the world's view
                (`WorldPlant.camera_frame`); None: the stand-in scene.
            clock: monotonic clock (s).

        Raises:
            ValueError: ring_count < 2.
        """
        if ring_count < 2:
            raise ValueError(f"ring_count must be ≥ 2, got {ring_count}")
        self.settings = settings
        self._override = override
        self._spool_root = spool_root
        self._ring_count = ring_count
        self._boxes = tuple(boxes)
        self._frames = frames
        self._clock = clock
        self._loop = RateLoop("plant_camera", settings.frame_rate_hz, clock=clock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.spool: Path | None = None
        self._written = 0
        self._write_errors = 0
        self._sequence = 0
        self._t0_s = 0.0
        self._error: BaseException | None = None

    def start(self) -> None:
        """Render the static scene, make the spool, point the controller at it, start writing.

        Raises:
            OSError: the spool folder cannot be made.
        """
        if self._thread is not None:
            return
        if self._frames is None:
            renderer = SceneRenderer(CameraCalibration.from_settings(self.settings), self._boxes)
            self._frames = renderer.render
        root = self._spool_root
        if root is None and _SHM.is_dir() and os.access(_SHM, os.W_OK):
            root = _SHM
        self.spool = Path(tempfile.mkdtemp(prefix="swagbot-camera-", dir=root))
        if self._override is not None:
            self._override("camera.backend", "folder")
            self._override("camera.replay.folder_path", str(self.spool))
            self._override("camera.replay.folder_glob", f"{FRAME_PREFIX}*")
            self._override("camera.replay.follow", True)
        self._stop.clear()
        self._t0_s = self._clock()
        self._thread = threading.Thread(target=self._run, name="plant-camera", daemon=True)
        self._thread.start()
        log.info(
            "plant camera: %dx%d %s at %g Hz into %s",
            self.settings.width_px,
            self.settings.height_px,
            self.settings.pixel_format,
            self.settings.frame_rate_hz,
            self.spool,
        )

    def _run(self) -> None:
        try:
            self._loop.run(self._step, self._stop)
        except BaseException as error:  # reported, not lost: the report carries it
            self._error = error
            log.exception("plant camera stopped")

    def _step(self) -> None:
        self.write_frame()

    def write_frame(self) -> Path:
        """Render and write the next frame into the spool, and recycle the oldest.

        Returns the path written. Called by the source's own thread; public so a test can
        drive it step by step.

        Raises:
            RuntimeError: before `start`.
        """
        if self._frames is None or self.spool is None:
            raise RuntimeError("plant camera: write_frame before start")
        sequence = self._sequence
        self._sequence += 1
        rgb = self._frames(self._clock() - self._t0_s)
        pixel_format = self.settings.pixel_format
        if not (pixel_format.startswith("Bayer") or pixel_format == "Mono8"):
            # A file keeps colour but not the channel order a camera sent: OpenCV writes BGR
            # and the folder backend decodes it back to RGB.
            pixel_format = "BGR8"
        pixels = encode_pixels(rgb, pixel_format)
        name = spool_file_name(sequence, pixels)
        final = self.spool / name
        partial = self.spool / f".{name}"
        if not cv2.imwrite(str(partial), pixels):
            self._write_errors += 1
            raise OSError(f"plant camera: cannot write {partial}")
        os.replace(partial, final)
        self._written += 1
        if sequence >= self._ring_count:
            old = self.spool / spool_file_name(sequence - self._ring_count, pixels)
            with contextlib.suppress(FileNotFoundError):
                old.unlink()
        return final

    def stop(self) -> None:
        """Stop writing and remove the spool. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self.spool is not None:
            shutil.rmtree(self.spool, ignore_errors=True)

    def report(self) -> dict[str, Any]:
        """Frames written, the writer loop's timing, and the error that stopped it, if any."""
        section: dict[str, Any] = {
            "frames_written": self._written,
            "write_errors": self._write_errors,
            "pixel_format": self.settings.pixel_format,
            "size_px": [self.settings.width_px, self.settings.height_px],
            "loop": self._loop.stats().as_report(),
        }
        if self._error is not None:
            section["error"] = repr(self._error)
        return section


def add_camera_source(
    plant: Plant, settings: CameraSettings, frames: FrameSource | None = None
) -> PlantCamera:
    """Add the camera to the plant (call from a scenario's setup); returns it.

    On `start` it points the controller's camera at its spool through `plant.override`.
    `frames` renders what the camera sees (the world's view); None: the stand-in scene.
    """
    camera = PlantCamera(settings, plant.override, frames=frames, clock=plant.clock)
    plant.add_emulator(camera)
    return camera
