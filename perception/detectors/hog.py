"""Backend `hog`: OpenCV's HOG + linear SVM people detector (Dalal & Triggs 2005).

The SVM is `cv2.HOGDescriptor.getDefaultPeopleDetector()`, trained on INRIA pedestrians and
shipped inside OpenCV 4 (OpenCV 5 dropped `HOGDescriptor`; the project pins < 5), so this
backend needs no model file. The 64 × 128 window slides over an image pyramid; OpenCV's own
grouping is off, so every window whose SVM margin exceeds the hit threshold comes back and
the shared score threshold + NMS (`perception.detection.select_detections`) pick the boxes.

- Score: the logistic of the SVM margin, σ(m) = 1 / (1 + e^−m), so margin 0 is 0.5. It is
  monotonic, not a calibrated probability.
- Box: the window holds a person about 96 px tall and 32 px wide inside a 16 px margin
  (Dalal & Triggs §3), so the reported box is the window shrunk about its centre by
  `hog_box_width_ratio` × `hog_box_height_ratio` (1 × 1 keeps the whole window).
- Size limits: the smallest person found is about 96 px tall in the image HOG sees, that is
  96 / `hog_downscale_ratio` px in the full frame; the image is given as RGB (HOG takes the
  strongest gradient over the channels, so their order does not matter).

What it does not do: classes other than person, occluded or sitting people (it was trained
on upright, mostly unoccluded pedestrians), any GPU path.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from perception.detection import (
    SETTINGS_PATH,
    Candidates,
    Detector,
    FloatArray,
    ImageRgb,
    clip_boxes,
)
from swagbot_hw.config.perception import DetectionSettings
from swagbot_hw.messages import ObjectClass

#: The default people detector's window (px): width, height.
WINDOW_PX = (64, 128)


class HogDetector(Detector):
    """People by HOG + linear SVM; settings `perception.detection.hog_*`."""

    backend = "hog"

    def __init__(self, settings: DetectionSettings, path: str = SETTINGS_PATH) -> None:
        """Build the descriptor with OpenCV's default people SVM (no file is read)."""
        super().__init__(settings, path)
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(np.asarray(cv2.HOGDescriptor.getDefaultPeopleDetector()))

    def _candidates(self, image_rgb: ImageRgb) -> Candidates:
        settings = self.settings
        height_px, width_px = image_rgb.shape[:2]
        ratio = settings.hog_downscale_ratio
        image: npt.NDArray[Any] = image_rgb
        if ratio < 1.0:
            size = (max(1, round(width_px * ratio)), max(1, round(height_px * ratio)))
            image = cv2.resize(image_rgb, size, interpolation=cv2.INTER_AREA)
        seen_height_px, seen_width_px = image.shape[:2]
        if seen_width_px < WINDOW_PX[0] or seen_height_px < WINDOW_PX[1]:
            return Candidates.empty()
        stride, padding = settings.hog_win_stride_px, settings.hog_padding_px
        rects, margins = self._hog.detectMultiScale(
            image,
            hitThreshold=settings.hog_hit_threshold_coeff,
            winStride=(stride, stride),
            padding=(padding, padding),
            scale=settings.hog_scale_step_ratio,
            groupThreshold=0,
        )
        if len(rects) == 0:
            return Candidates.empty()
        windows = np.asarray(rects, np.float64).reshape(-1, 4)
        # Back to full-resolution pixels, axis by axis (rounding made the factors differ).
        windows *= np.array(
            [
                width_px / seen_width_px,
                height_px / seen_height_px,
                width_px / seen_width_px,
                height_px / seen_height_px,
            ]
        )
        boxes = _shrink(windows, settings.hog_box_width_ratio, settings.hog_box_height_ratio)
        scores = 1.0 / (1.0 + np.exp(-np.asarray(margins, np.float64).reshape(-1)))
        return Candidates(
            clip_boxes(boxes, width_px, height_px),
            scores,
            (ObjectClass.PERSON,) * len(boxes),
        )


def _shrink(boxes_px: FloatArray, width_ratio: float, height_ratio: float) -> FloatArray:
    """(N, 4) boxes scaled about their centres by the two ratios."""
    out = boxes_px.copy()
    out[:, 0] += boxes_px[:, 2] * (1.0 - width_ratio) / 2.0
    out[:, 1] += boxes_px[:, 3] * (1.0 - height_ratio) / 2.0
    out[:, 2] *= width_ratio
    out[:, 3] *= height_ratio
    return out
