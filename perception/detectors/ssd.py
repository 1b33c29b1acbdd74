"""Backend `dnn`: an SSD-style network (the paper's detector, §3.1.2) from a model file.

The file named by `perception.detection.model_path` is loaded once, at construction, by its
extension: `.onnx` through OpenCV's dnn module (`cv2.dnn.readNetFromONNX`, CPU), `.pt` as
TorchScript through torch (`torch.jit.load`, CPU; torch is imported only then). Nothing is
ever downloaded.

Input: the RGB frame is resized (stretched, not cropped or letterboxed) to `input_width_px`
× `input_height_px`, its channels reversed to BGR when `swap_rb`, `input_mean_count`
subtracted per channel (in the network's channel order) and the result multiplied by
`input_scale_coeff`: a float32 NCHW tensor (1, 3, H, W), exactly `cv2.dnn.blobFromImage`,
for both formats.

Output: one float tensor of shape (1, 1, N, 7), the layout of the SSD `DetectionOutput`
layer that OpenCV returns for Caffe and TensorFlow SSDs. Each row is

    image_id, class_index, score, x1, y1, x2, y2

with x1 < x2, y1 < y2 the box corners as fractions of the input's width and height (0..1;
the resize being a stretch, also fractions of the frame's), and the score in [0, 1]
(values outside are clipped). Rows with image_id < 0 (padding), a non-finite value, or a
class index that `label_map` does not list (the background, class 0, is never listed)
are ignored; the rest go through the shared score threshold, per-class NMS and cap, so a
network that ran its own NMS is unaffected by a second one at the same or a looser IoU.
Any other output shape is an error: at construction (a probe run on a blank input) a
`DriverInitError`, per frame a `DriverIOError`.
"""

from __future__ import annotations

import abc
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from perception.detection import (
    SETTINGS_PATH,
    Candidates,
    Detector,
    ImageRgb,
    clip_boxes,
)
from swagbot_hw.config.errors import format_value
from swagbot_hw.config.perception import DetectionSettings
from swagbot_hw.errors import ConfigError, ConfigProblem, DriverInitError, DriverIOError
from swagbot_hw.messages import ObjectClass

Float32Array = npt.NDArray[np.float32]

#: Values per output row: image_id, class_index, score, x1, y1, x2, y2.
ROW_VALUES = 7


class _Network(abc.ABC):
    """A loaded network: NCHW float32 blob in, the raw output array out."""

    format_name: str

    @abc.abstractmethod
    def __init__(self, model_file: Path) -> None:
        """Load the network from `model_file`; any exception means it cannot be loaded."""

    @abc.abstractmethod
    def forward(self, blob: Float32Array) -> npt.NDArray[Any]:
        """Run the network once."""


class _OpenCvNetwork(_Network):
    """ONNX through OpenCV's dnn module (CPU)."""

    format_name = "ONNX (OpenCV dnn)"

    def __init__(self, model_file: Path) -> None:
        self._net = cv2.dnn.readNetFromONNX(str(model_file))
        if self._net.empty():
            raise ValueError("OpenCV read no layers from it")

    def forward(self, blob: Float32Array) -> npt.NDArray[Any]:
        self._net.setInput(blob)
        return np.asarray(self._net.forward())


class _TorchScriptNetwork(_Network):
    """TorchScript through torch (CPU, inference mode)."""

    format_name = "TorchScript (torch)"

    def __init__(self, model_file: Path) -> None:
        import torch  # lazy: only a TorchScript model needs it

        self._torch = torch
        self._module = torch.jit.load(str(model_file), map_location="cpu")
        self._module.eval()

    def forward(self, blob: Float32Array) -> npt.NDArray[Any]:
        with self._torch.inference_mode():
            output = self._module(self._torch.from_numpy(blob))
        if not isinstance(output, self._torch.Tensor):
            raise TypeError(f"the module returned {type(output).__name__}, not one tensor")
        return output.detach().to("cpu").numpy()


_LOADERS: dict[str, type[_Network]] = {".onnx": _OpenCvNetwork, ".pt": _TorchScriptNetwork}


class SsdDetector(Detector):
    """An SSD-style network from `model_path`; the module docstring gives the layouts."""

    backend = "dnn"

    def __init__(self, settings: DetectionSettings, path: str = SETTINGS_PATH) -> None:
        """Load the model, check `label_map`, and probe the output layout once.

        Raises:
            ConfigError: `model_path` names no file or has an unknown extension, or
                `label_map` is malformed or names an unknown class (each names its key).
            DriverInitError: the file cannot be loaded as its format, or the network fails on
                a blank input or does not return the (1, 1, N, 7) layout (names the key).
        """
        super().__init__(settings, path)
        key = f"{path}.model_path"
        problems = settings.cross_check(path)
        if problems:
            raise ConfigError(problems)
        model_file = Path(settings.model_path)
        loader = _LOADERS.get(model_file.suffix)
        if not model_file.is_file() or loader is None:
            reason = "no such file" if not model_file.is_file() else "unknown model format"
            raise ConfigError(
                [
                    ConfigProblem(
                        key,
                        format_value(settings.model_path),
                        reason,
                        "an existing .onnx (OpenCV dnn) or .pt (TorchScript) file",
                    )
                ]
            )
        try:
            self._network = loader(model_file)
        except Exception as error:
            raise DriverInitError(
                f"{key}: {model_file} cannot be loaded as {loader.format_name}: {error}"
            ) from error
        self._classes = {
            index: ObjectClass(name) for index, name in settings.label_indices().items()
        }
        blank = np.zeros((settings.input_height_px, settings.input_width_px, 3), np.uint8)
        try:
            self._rows(blank)
        except DriverIOError as error:
            raise DriverInitError(f"{key}: {model_file}: {error}") from error

    def _blob(self, image_rgb: ImageRgb) -> Float32Array:
        settings = self.settings
        blob = cv2.dnn.blobFromImage(
            image_rgb,
            scalefactor=settings.input_scale_coeff,
            size=(settings.input_width_px, settings.input_height_px),
            mean=tuple(settings.input_mean_count),
            swapRB=settings.swap_rb,
            crop=False,
            ddepth=cv2.CV_32F,
        )
        return np.ascontiguousarray(blob, np.float32)

    def _rows(self, image_rgb: ImageRgb) -> npt.NDArray[np.float64]:
        """The network's (N, 7) output rows for one frame.

        Raises:
            DriverIOError: the network raised, or its output is not (1, 1, N, 7).
        """
        settings = self.settings
        blob = self._blob(image_rgb)
        try:
            output = self._network.forward(blob)
        except Exception as error:
            raise DriverIOError(
                f"the network failed on a {settings.input_width_px} × "
                f"{settings.input_height_px} input: {error}"
            ) from error
        shape = tuple(output.shape)
        if len(shape) != 4 or shape[:2] != (1, 1) or shape[3] != ROW_VALUES:
            raise DriverIOError(
                f"network output has shape {list(shape)}, not the [1, 1, N, 7] SSD "
                "DetectionOutput layout (image_id, class, score, x1, y1, x2, y2)"
            )
        return np.asarray(output, np.float64).reshape(-1, ROW_VALUES)

    def _candidates(self, image_rgb: ImageRgb) -> Candidates:
        height_px, width_px = image_rgb.shape[:2]
        rows = self._rows(image_rgb)
        rows = rows[np.all(np.isfinite(rows), axis=1) & (rows[:, 0] >= 0.0)]
        labels = np.rint(rows[:, 1]).astype(np.int64)
        known = np.array([int(label) in self._classes for label in labels], bool)
        rows, labels = rows[known], labels[known]
        corners = rows[:, 3:7] * np.array([width_px, height_px, width_px, height_px])
        boxes = np.column_stack(
            [
                corners[:, 0],
                corners[:, 1],
                corners[:, 2] - corners[:, 0],
                corners[:, 3] - corners[:, 1],
            ]
        )
        return Candidates(
            clip_boxes(boxes, width_px, height_px),
            np.clip(rows[:, 2], 0.0, 1.0),
            tuple(self._classes[int(label)] for label in labels),
        )
