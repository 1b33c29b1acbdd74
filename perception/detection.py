"""2D object detection in the camera image (§3.1.2): one interface, backends picked by config.

`Detector.detect(image_rgb, stamp_s, sequence)` is written once here: it checks the image,
asks the backend's one hook, `_candidates()`, for scored boxes in full-resolution pixels,
and keeps what passes the score threshold, the per-class non-maximum suppression and the
per-frame cap (`select_detections`, shared by every backend). Backends, by
`perception.detection.backend`, imported only when chosen:

- `hog`  `perception.detectors.hog.HogDetector`: OpenCV's HOG + linear SVM people detector
  (Dalal & Triggs, the default people model that ships with OpenCV 4). Person only.
- `dnn`  `perception.detectors.ssd.SsdDetector`: an SSD-style network (the paper's detector)
  from a model file, ONNX through OpenCV's dnn module or TorchScript through torch.
- `none` `NullDetector`: never detects anything (fail-safe-only configurations).

Boxes are (left, top, width, height) in pixels of the image given to `detect`, inside it.
"""

from __future__ import annotations

import abc
import importlib
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from swagbot_hw.config.errors import format_value
from swagbot_hw.config.perception import DetectionSettings
from swagbot_hw.errors import ConfigError, ConfigProblem, DriverInitError
from swagbot_hw.messages import Detection, Detections, ObjectClass

ImageRgb = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float64]

#: Where the settings live in the config file (named in error messages).
SETTINGS_PATH = "perception.detection"

#: backend name → (module, class), imported only when the backend is chosen.
BACKENDS: dict[str, tuple[str, str]] = {
    "hog": ("perception.detectors.hog", "HogDetector"),
    "dnn": ("perception.detectors.ssd", "SsdDetector"),
    "none": ("perception.detection", "NullDetector"),
}


@dataclass(frozen=True)
class Candidates:
    """A backend's raw output for one frame, before thresholding and NMS.

    `boxes_px` is (N, 4) left, top, width, height in full-resolution pixels, `scores_ratio`
    (N,) in [0, 1], `classes` N object classes.
    """

    boxes_px: FloatArray
    scores_ratio: FloatArray
    classes: tuple[ObjectClass, ...]

    @staticmethod
    def empty() -> Candidates:
        """No candidates."""
        return Candidates(np.zeros((0, 4)), np.zeros(0), ())


@dataclass(frozen=True)
class Selection:
    """What `select_detections` kept, best first, and how many it dropped at each step."""

    detections: tuple[Detection, ...]
    below_score_count: int = 0
    suppressed_count: int = 0
    over_cap_count: int = 0


def clip_boxes(boxes_px: FloatArray, width_px: int, height_px: int) -> FloatArray:
    """(N, 4) left, top, width, height boxes clipped to a `width_px` × `height_px` image."""
    boxes = np.asarray(boxes_px, np.float64).reshape(-1, 4)
    left = np.clip(boxes[:, 0], 0.0, width_px)
    top = np.clip(boxes[:, 1], 0.0, height_px)
    right = np.clip(boxes[:, 0] + boxes[:, 2], 0.0, width_px)
    bottom = np.clip(boxes[:, 1] + boxes[:, 3], 0.0, height_px)
    return np.column_stack([left, top, right - left, bottom - top])


def select_detections(
    candidates: Candidates,
    *,
    min_score_ratio: float,
    nms_overlap_ratio: float,
    max_count: int,
) -> Selection:
    """Score threshold, then NMS within each class (`cv2.dnn.NMSBoxes`), then the cap.

    A candidate is kept when its score is ≥ `min_score_ratio`, its box has a positive area
    and finite values, and no higher-scoring box of its class overlaps it by more than
    `nms_overlap_ratio` (intersection over union); of those, the `max_count` best.
    Classes do not suppress each other: a person beside a cow keeps both boxes.
    """
    import cv2  # lazy: the `none` backend needs no OpenCV

    boxes = np.asarray(candidates.boxes_px, np.float64).reshape(-1, 4)
    scores = np.asarray(candidates.scores_ratio, np.float64).reshape(-1)
    finite = np.all(np.isfinite(boxes), axis=1) & np.isfinite(scores)
    sized = finite & (boxes[:, 2] > 0.0) & (boxes[:, 3] > 0.0)
    passing = sized & (scores >= min_score_ratio)
    below_score = int(np.count_nonzero(sized & ~passing))
    kept: list[int] = []
    for object_class in dict.fromkeys(candidates.classes):
        members = [
            int(index)
            for index in np.flatnonzero(passing)
            if candidates.classes[index] is object_class
        ]
        if not members:
            continue
        # Scores already passed the threshold; NMSBoxes' own is strict (>) and must be ≥ 0,
        # so it sees the scores shifted by one: the order, all that NMS uses, is unchanged.
        chosen = cv2.dnn.NMSBoxes(
            [[float(v) for v in boxes[i]] for i in members],
            [float(scores[i]) + 1.0 for i in members],
            0.0,
            float(nms_overlap_ratio),
        )
        kept.extend(members[int(j)] for j in np.asarray(chosen).reshape(-1))
    kept.sort(key=lambda index: (-scores[index], index))
    suppressed = int(np.count_nonzero(passing)) - len(kept)
    over_cap = max(0, len(kept) - max_count)
    detections = tuple(
        Detection(
            box_px=(
                float(boxes[i, 0]),
                float(boxes[i, 1]),
                float(boxes[i, 2]),
                float(boxes[i, 3]),
            ),
            object_class=candidates.classes[i],
            score_ratio=float(scores[i]),
        )
        for i in kept[:max_count]
    )
    return Selection(detections, below_score, suppressed, over_cap)


def check_image(image_rgb: ImageRgb) -> ImageRgb:
    """The image as a C-contiguous (H, W, 3) uint8 array.

    Raises:
        ValueError: not an (H, W, 3) uint8 array with H, W ≥ 1.
    """
    if (
        not isinstance(image_rgb, np.ndarray)
        or image_rgb.dtype != np.uint8
        or image_rgb.ndim != 3
        or image_rgb.shape[2] != 3
        or image_rgb.shape[0] < 1
        or image_rgb.shape[1] < 1
    ):
        shape = getattr(image_rgb, "shape", None)
        dtype = getattr(image_rgb, "dtype", type(image_rgb).__name__)
        raise ValueError(f"detector input must be an HxWx3 uint8 RGB image, got {shape} {dtype}")
    return np.ascontiguousarray(image_rgb)


class Detector(abc.ABC):
    """A 2D object detector; build with `detector_from_settings`, call `detect` per frame.

    Not thread-safe: one detector per thread (the perception thread owns it).
    """

    #: The `backend` name that selects this class.
    backend: ClassVar[str]

    def __init__(self, settings: DetectionSettings, path: str = SETTINGS_PATH) -> None:
        """Keep the settings; `path` is their key path, for error messages."""
        self.settings = settings
        self.path = path
        self.last_selection = Selection(())

    def detect(self, image_rgb: ImageRgb, stamp_s: float, sequence: int) -> Detections:
        """Detect objects in one RGB frame.

        Args:
            image_rgb: (H, W, 3) uint8 RGB, as the camera driver delivers it.
            stamp_s: the frame's monotonic stamp (s), carried into the result.
            sequence: the frame's sequence number, carried into the result.

        Returns:
            `Detections` with boxes in pixels of `image_rgb`, best score first.

        Raises:
            ValueError: `image_rgb` is not an (H, W, 3) uint8 array.
            DriverIOError: the backend failed on this frame (dnn: the network raised or its
                output is not the documented layout).
        """
        image = check_image(image_rgb)
        settings = self.settings
        self.last_selection = select_detections(
            self._candidates(image),
            min_score_ratio=settings.min_score_ratio,
            nms_overlap_ratio=settings.nms_overlap_ratio,
            max_count=settings.max_detections_count,
        )
        return Detections(
            stamp_s=stamp_s, detections=self.last_selection.detections, frame_sequence=sequence
        )

    @abc.abstractmethod
    def _candidates(self, image_rgb: ImageRgb) -> Candidates:
        """Scored boxes in pixels of `image_rgb` (a checked, contiguous RGB image)."""


class NullDetector(Detector):
    """Detects nothing, always: for configurations that run on the LiDAR fail-safe alone.

    Every track then stays `unknown`; it models no camera failure (a detector that is
    configured but broken raises instead).
    """

    backend = "none"

    def _candidates(self, image_rgb: ImageRgb) -> Candidates:
        return Candidates.empty()


def detector_from_settings(settings: DetectionSettings, path: str = SETTINGS_PATH) -> Detector:
    """Build the detector `settings.backend` names (loading its model, if any).

    Raises:
        ConfigError: the settings fail their cross-checks (for example an unknown class in
            `label_map`, an empty or missing `model_path` with backend dnn), or the backend
            is unknown; each problem names its key under `path`.
        DriverInitError: the backend's module cannot be imported, or its model file exists
            but cannot be loaded or does not produce the documented output layout.
    """
    problems = settings.cross_check(path)
    if problems:
        raise ConfigError(problems)
    try:
        module_name, class_name = BACKENDS[settings.backend]
    except KeyError:
        raise ConfigError(
            [
                ConfigProblem(
                    f"{path}.backend",
                    format_value(settings.backend),
                    "unknown detector backend",
                    " | ".join(format_value(name) for name in BACKENDS),
                )
            ]
        ) from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise DriverInitError(
            f"{path}.backend = {settings.backend}: cannot import {module_name}: {error}"
        ) from error
    detector: Detector = getattr(module, class_name)(settings, path)
    return detector
