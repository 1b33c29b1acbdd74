"""2D detection: the HOG backend on rendered frames, the dnn backend on tiny networks made
here (TorchScript and ONNX), the shared score threshold / NMS / cap, and bad configurations.

The dnn test network, `MomentBoxes`, is deterministic and needs no training: for each input
channel c it thresholds the (normalised) channel at 0.5 and returns one SSD row, class c + 1,
whose box is the bright region's bounding box recovered from its first and second moments
(a uniform w-wide strip has variance w² / 12) and whose score is the brightest pixel's
(value − 0.5) · 2. A pure red rectangle at full intensity is therefore class 1 with score 1,
exactly where it is drawn.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import torch

from perception.detection import (
    BACKENDS,
    Candidates,
    Detector,
    NullDetector,
    detector_from_settings,
    select_detections,
)
from swagbot_hw.config import load_config
from swagbot_hw.config.camera import (
    CameraExtrinsicsSettings,
    CameraIntrinsicsSettings,
    CameraSettings,
)
from swagbot_hw.config.model import SwagbotConfig
from swagbot_hw.config.perception import DETECTION_CLASSES, DetectionSettings
from swagbot_hw.errors import ConfigError, DriverInitError
from swagbot_hw.messages import Detections, ObjectClass
from swagbot_hw.sim.camera_render import render
from swagbot_hw.sim.raycast import Pose

Box = tuple[float, float, float, float]
ImageRgb = npt.NDArray[np.uint8]

# --- helpers -----------------------------------------------------------------------------------


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two (left, top, width, height) boxes."""
    width = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
    height = min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])
    inter = max(0.0, width) * max(0.0, height)
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def assert_well_formed(detections: Detections, width_px: int, height_px: int) -> None:
    scores = [d.score_ratio for d in detections.detections]
    assert scores == sorted(scores, reverse=True)
    for detection in detections.detections:
        left, top, width, height = detection.box_px
        assert width > 0.0 and height > 0.0
        assert left >= 0.0 and top >= 0.0
        assert left + width <= width_px + 1e-9 and top + height <= height_px + 1e-9
        assert 0.0 <= detection.score_ratio <= 1.0


CAMERA = CameraSettings(
    width_px=640,
    height_px=512,
    intrinsics=CameraIntrinsicsSettings(fx_px=600.0, fy_px=600.0, cx_px=320.0, cy_px=256.0),
    extrinsics=CameraExtrinsicsSettings(pitch_deg=0.0),
)


def person(x_m: float, y_m: float, height_m: float = 1.8) -> list[float]:
    return [x_m, y_m, 0.5, height_m]


# --- interface, factory, none ------------------------------------------------------------------


def test_backend_table_matches_the_config_choices() -> None:
    field = DetectionSettings.model_fields["backend"]
    assert set(BACKENDS) == set(field.annotation.__args__)  # type: ignore[union-attr]
    assert {c.value for c in ObjectClass} >= set(DETECTION_CLASSES)


def test_none_backend_detects_nothing_and_carries_stamp_and_sequence() -> None:
    detector = detector_from_settings(DetectionSettings(backend="none"))
    assert isinstance(detector, NullDetector)
    image = np.full((480, 640, 3), 255, np.uint8)
    assert detector.detect(image, 12.5, 7) == Detections(12.5, (), frame_sequence=7)


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((480, 640), np.uint8),
        np.zeros((480, 640, 4), np.uint8),
        np.zeros((480, 640, 3), np.float32),
        np.zeros((0, 640, 3), np.uint8),
    ],
    ids=["grey", "rgba", "float", "empty"],
)
def test_detect_rejects_anything_but_hxwx3_uint8(image: npt.NDArray[np.generic]) -> None:
    detector = detector_from_settings(DetectionSettings(backend="none"))
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        detector.detect(image, 0.0, 0)  # type: ignore[arg-type]


# --- shared selection: threshold, per-class NMS, cap -------------------------------------------


def test_selection_thresholds_suppresses_within_a_class_only_and_caps() -> None:
    boxes = np.array(
        [
            [10.0, 10.0, 50.0, 100.0],  # person, best
            [14.0, 12.0, 50.0, 100.0],  # person, overlaps the best: suppressed
            [12.0, 10.0, 50.0, 100.0],  # cow on the same spot: another class, kept
            [300.0, 10.0, 50.0, 100.0],  # person elsewhere, kept
            [400.0, 10.0, 50.0, 100.0],  # person, below the threshold
            [500.0, 10.0, 0.0, 100.0],  # no area
            [500.0, 10.0, np.nan, 100.0],  # not finite
        ]
    )
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.4, 0.95, 0.95])
    p, c = ObjectClass.PERSON, ObjectClass.COW
    candidates = Candidates(boxes, scores, (p, p, c, p, p, p, p))
    selection = select_detections(
        candidates, min_score_ratio=0.5, nms_overlap_ratio=0.3, max_count=10
    )
    assert [(d.object_class, d.score_ratio) for d in selection.detections] == [
        (p, 0.9),
        (c, 0.7),
        (p, 0.6),
    ]
    assert selection.detections[0].box_px == (10.0, 10.0, 50.0, 100.0)
    assert (selection.below_score_count, selection.suppressed_count) == (1, 1)
    capped = select_detections(candidates, min_score_ratio=0.5, nms_overlap_ratio=0.3, max_count=2)
    assert [d.score_ratio for d in capped.detections] == [0.9, 0.7]
    assert capped.over_cap_count == 1
    loose = select_detections(candidates, min_score_ratio=0.5, nms_overlap_ratio=0.95, max_count=10)
    assert len(loose.detections) == 4  # IoU of the two person boxes is ~0.85 < 0.95


# --- hog on the project's own renderer ---------------------------------------------------------


@pytest.fixture(scope="module")
def hog() -> Detector:
    return detector_from_settings(DetectionSettings())


@pytest.mark.parametrize("distance_m", [4.0, 6.0, 8.0, 10.0, 12.0])
@pytest.mark.parametrize("lateral_m", [0.0, -1.2])
def test_hog_finds_a_rendered_person(hog: Detector, distance_m: float, lateral_m: float) -> None:
    rendered = render(Pose(), [person(distance_m, lateral_m)], CAMERA)
    (truth,) = rendered.boxes
    found = hog.detect(rendered.image_rgb, 3.0, 42)
    assert (found.stamp_s, found.frame_sequence) == (3.0, 42)
    assert_well_formed(found, 640, 512)
    assert found.detections, "no person found"
    best = found.detections[0]
    assert best.object_class is ObjectClass.PERSON
    assert best.score_ratio > 0.8
    # The window shrunk to the person inside Dalal & Triggs' margin fits the silhouette.
    assert iou(best.box_px, truth.box_px) > 0.5, (best, truth)


def test_hog_finds_two_people_and_keeps_no_overlapping_pair(hog: Detector) -> None:
    rendered = render(Pose(), [person(6.0, 1.5), person(8.0, -1.5, 1.7)], CAMERA)
    found = hog.detect(rendered.image_rgb, 0.0, 0).detections
    for truth in rendered.boxes:
        assert max(iou(d.box_px, truth.box_px) for d in found) > 0.5
    overlap = hog.settings.nms_overlap_ratio
    for i, a in enumerate(found):
        for b in found[i + 1 :]:
            assert iou(a.box_px, b.box_px) <= overlap + 1e-6


@pytest.mark.parametrize("pitch_deg", [-5.0, 0.0, 10.0, 25.0])
def test_hog_finds_nobody_in_sky_and_grass(hog: Detector, pitch_deg: float) -> None:
    camera = CAMERA.model_copy(update={"extrinsics": CameraExtrinsicsSettings(pitch_deg=pitch_deg)})
    empty = render(Pose(), [], camera, rng=np.random.default_rng(5)).image_rgb
    assert hog.detect(empty, 0.0, 0).detections == ()


def test_hog_at_half_resolution_reports_full_resolution_boxes() -> None:
    half = detector_from_settings(DetectionSettings(hog_downscale_ratio=0.5))
    for distance_m in (4.0, 5.0, 6.0):
        rendered = render(Pose(), [person(distance_m, 0.5)], CAMERA)
        (truth,) = rendered.boxes
        found = half.detect(rendered.image_rgb, 0.0, 0)
        assert_well_formed(found, 640, 512)
        assert iou(found.detections[0].box_px, truth.box_px) > 0.5


def test_hog_hit_threshold_and_score_threshold_remove_detections() -> None:
    rendered = render(Pose(), [person(6.0, 0.0)], CAMERA)
    for settings in (
        DetectionSettings(hog_hit_threshold_coeff=10.0),
        DetectionSettings(min_score_ratio=1.0),
    ):
        assert detector_from_settings(settings).detect(rendered.image_rgb, 0, 0).detections == ()


def test_hog_raw_window_is_larger_than_the_shrunk_box() -> None:
    rendered = render(Pose(), [person(8.0, 0.0)], CAMERA)
    shrunk = detector_from_settings(DetectionSettings()).detect(rendered.image_rgb, 0, 0)
    raw = detector_from_settings(
        DetectionSettings(hog_box_width_ratio=1.0, hog_box_height_ratio=1.0)
    ).detect(rendered.image_rgb, 0, 0)
    a, b = shrunk.detections[0].box_px, raw.detections[0].box_px
    assert a[2] == pytest.approx(b[2] * 0.5) and a[3] == pytest.approx(b[3] * 0.75)
    assert a[0] + a[2] / 2 == pytest.approx(b[0] + b[2] / 2)  # same centre


def test_hog_on_an_image_smaller_than_its_window_finds_nothing(hog: Detector) -> None:
    assert hog.detect(np.zeros((100, 60, 3), np.uint8), 0.0, 0).detections == ()


# --- dnn: tiny deterministic networks ----------------------------------------------------------

#: The test network's input (width, height): the frames below are 5 × (320 × 240) and
#: 10 × (640 × 512) of it, so the rectangles' edges fall on its pixel edges.
NET_W, NET_H = 64, 48


class MomentBoxes(torch.nn.Module):
    """One SSD row per input channel: class c + 1, box and score of the bright region."""

    def __init__(self, width: int, height: int) -> None:
        super().__init__()
        xs = (torch.arange(width, dtype=torch.float32) + 0.5) / width
        ys = (torch.arange(height, dtype=torch.float32) + 0.5) / height
        self.register_buffer("xs", xs.view(1, 1, 1, width).expand(1, 1, height, width).clone())
        self.register_buffer("ys", ys.view(1, 1, height, 1).expand(1, 1, height, width).clone())
        self.register_buffer("labels", torch.tensor([1.0, 2.0, 3.0]).view(1, 3, 1, 1))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        mask = torch.relu(image - 0.5) * 2.0
        mass = mask.sum(dim=(2, 3), keepdim=True) + 1e-6
        cx = (mask * self.xs).sum(dim=(2, 3), keepdim=True) / mass
        cy = (mask * self.ys).sum(dim=(2, 3), keepdim=True) / mass
        var_x = (mask * self.xs * self.xs).sum(dim=(2, 3), keepdim=True) / mass - cx * cx
        var_y = (mask * self.ys * self.ys).sum(dim=(2, 3), keepdim=True) / mass - cy * cy
        half_w = torch.sqrt(torch.relu(var_x) * 3.0)  # w / 2 = √(12 var) / 2
        half_h = torch.sqrt(torch.relu(var_y) * 3.0)
        score = mask.amax(dim=(2, 3), keepdim=True)
        rows = torch.cat(
            [
                torch.zeros_like(score),
                self.labels,
                score,
                cx - half_w,
                cy - half_h,
                cx + half_w,
                cy + half_h,
            ],
            dim=2,
        )
        return rows.view(1, 1, 3, 7)


class FixedRows(torch.nn.Module):
    """Returns the given rows as [1, 1, N, 7] whatever the input (edge cases of decoding)."""

    def __init__(self, rows: list[list[float]], shape: tuple[int, ...] | None = None) -> None:
        super().__init__()
        self.register_buffer("rows", torch.tensor(rows, dtype=torch.float32))
        self.shape = shape or (1, 1, len(rows), 7)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.rows.view(self.shape) + 0.0 * image.mean()


def save_torchscript(module: torch.nn.Module, path: Path) -> Path:
    torch.jit.save(torch.jit.script(module.eval()), str(path))
    return path


def save_onnx(module: torch.nn.Module, path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Export with torch's TorchScript-based ONNX exporter.

    Its last step, which inserts custom onnxscript functions into the model (this model
    has none), imports the `onnx` package; the project does not depend on it, so without
    it that step is skipped: the bytes it would receive are already the complete model.
    """
    try:
        import onnx  # noqa: F401
    except ImportError:
        from torch.onnx._internal.torchscript_exporter import onnx_proto_utils

        monkeypatch.setattr(onnx_proto_utils, "_add_onnxscript_fn", lambda proto, opsets: proto)
    torch.onnx.export(
        module.eval(),
        (torch.zeros(1, 3, NET_H, NET_W),),
        str(path),
        dynamo=False,
        opset_version=13,
        input_names=["image"],
        output_names=["detections"],
    )
    return path


@pytest.fixture(scope="module")
def moment_models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("models")
    module = MomentBoxes(NET_W, NET_H)
    with pytest.MonkeyPatch.context() as monkeypatch:
        onnx_file = save_onnx(module, folder / "moments.onnx", monkeypatch)
    return {"pt": save_torchscript(module, folder / "moments.pt"), "onnx": onnx_file}


@pytest.fixture(params=["pt", "onnx"])
def dnn(request: pytest.FixtureRequest, moment_models: dict[str, Path]) -> Callable[..., Detector]:
    """A factory of dnn detectors on the moment network, in both formats."""

    def make(**overrides: object) -> Detector:
        values: dict[str, object] = {
            "backend": "dnn",
            "model_path": str(moment_models[request.param]),
            "input_width_px": NET_W,
            "input_height_px": NET_H,
            "input_mean_count": (0.0, 0.0, 0.0),
            "input_scale_coeff": 1.0 / 255.0,
            "label_map": "1=person,2=cow",
            **overrides,
        }
        return detector_from_settings(DetectionSettings.model_validate(values))

    return make


def frame(
    rectangles: list[tuple[Box, tuple[int, int, int]]], size: tuple[int, int] = (320, 240)
) -> ImageRgb:
    """A black RGB frame with filled (left, top, width, height) rectangles."""
    image = np.zeros((size[1], size[0], 3), np.uint8)
    for (left, top, width, height), rgb in rectangles:
        image[int(top) : int(top + height), int(left) : int(left + width)] = np.maximum(
            image[int(top) : int(top + height), int(left) : int(left + width)], rgb
        )
    return image


RED_BOX: Box = (100.0, 50.0, 60.0, 100.0)
GREEN_BOX: Box = (200.0, 100.0, 80.0, 60.0)
BLUE_BOX: Box = (20.0, 150.0, 40.0, 60.0)


def test_dnn_maps_boxes_to_pixels_and_classes_through_the_label_map(
    dnn: Callable[..., Detector],
) -> None:
    image = frame([(RED_BOX, (255, 0, 0)), (GREEN_BOX, (0, 204, 0)), (BLUE_BOX, (0, 0, 255))])
    found = dnn().detect(image, 1.5, 9)
    assert (found.stamp_s, found.frame_sequence) == (1.5, 9)
    # Class 3 (blue) is not in the label map: ignored.
    (first, second) = found.detections
    assert first.object_class is ObjectClass.PERSON
    assert first.score_ratio == pytest.approx(1.0, abs=1e-5)
    assert first.box_px == pytest.approx(RED_BOX, abs=1.0)
    assert second.object_class is ObjectClass.COW
    assert second.score_ratio == pytest.approx(0.6, abs=0.01)  # (204 / 255 − 0.5) · 2
    assert second.box_px == pytest.approx(GREEN_BOX, abs=1.0)
    third = dnn(label_map="3=sheep").detect(image, 0.0, 0).detections
    assert [(d.object_class, d.box_px) for d in third] == [
        (ObjectClass.SHEEP, pytest.approx(BLUE_BOX, abs=1.0))
    ]


def test_dnn_boxes_scale_with_the_frame_size(dnn: Callable[..., Detector]) -> None:
    box: Box = (200.0, 128.0, 120.0, 128.0)
    found = dnn().detect(frame([(box, (255, 0, 0))], size=(640, 512)), 0.0, 0).detections
    assert [d.object_class for d in found] == [ObjectClass.PERSON]
    assert found[0].box_px == pytest.approx(box, abs=2.0)


def test_dnn_score_threshold(dnn: Callable[..., Detector]) -> None:
    image = frame([(RED_BOX, (255, 0, 0)), (GREEN_BOX, (0, 204, 0))])
    found = dnn(min_score_ratio=0.7).detect(image, 0.0, 0).detections
    assert [d.object_class for d in found] == [ObjectClass.PERSON]


def test_dnn_nms_within_a_class_after_the_label_map(dnn: Callable[..., Detector]) -> None:
    # One yellow rectangle: classes 1 and 2 report the same box, scores 1 and 0.8.
    yellow = frame([(RED_BOX, (255, 230, 0))])
    as_two = dnn(label_map="1=person,2=cow").detect(yellow, 0.0, 0).detections
    assert [d.object_class for d in as_two] == [ObjectClass.PERSON, ObjectClass.COW]
    as_one = dnn(label_map="1=person,2=person")
    found = as_one.detect(yellow, 0.0, 0).detections
    assert [(d.object_class, round(d.score_ratio, 2)) for d in found] == [(ObjectClass.PERSON, 1.0)]
    assert as_one.last_selection.suppressed_count == 1
    # Two rectangles overlapping by IoU 1/3: kept at overlap 0.45, one suppressed at 0.2.
    a: Box = (100.0, 50.0, 60.0, 100.0)
    b: Box = (130.0, 50.0, 60.0, 100.0)
    pair = frame([(a, (255, 0, 0)), (b, (0, 230, 0))])
    assert iou(a, b) == pytest.approx(1 / 3)
    loose = dnn(label_map="1=person,2=person", nms_overlap_ratio=0.45).detect(pair, 0, 0)
    assert len(loose.detections) == 2
    tight = dnn(label_map="1=person,2=person", nms_overlap_ratio=0.2).detect(pair, 0, 0)
    assert [d.box_px for d in tight.detections] == [pytest.approx(a, abs=1.0)]


def test_dnn_input_normalisation_and_channel_order(dnn: Callable[..., Detector]) -> None:
    image = frame([(RED_BOX, (255, 0, 0)), (GREEN_BOX, (0, 204, 0))])
    # swap_rb: the network sees BGR, the red rectangle in its channel 3.
    swapped = dnn(swap_rb=True, label_map="3=sheep").detect(image, 0, 0).detections
    assert [(d.object_class, d.box_px) for d in swapped] == [
        (ObjectClass.SHEEP, pytest.approx(RED_BOX, abs=1.0))
    ]
    # The mean is in the network's channel order: 127.5 off channel 1 puts red at 0.5.
    meaned = dnn(input_mean_count=(127.5, 0.0, 0.0)).detect(image, 0, 0).detections
    assert [d.object_class for d in meaned] == [ObjectClass.COW]
    # Half the scale puts every value at or below 0.5: nothing is bright.
    assert dnn(input_scale_coeff=0.5 / 255.0).detect(image, 0, 0).detections == ()


def test_dnn_decoding_edge_rows(tmp_path: Path) -> None:
    rows = [
        [0, 1, 0.9, -0.1, 0.2, 0.5, 1.3],  # sticks out: clipped to the frame
        [-1, 1, 0.95, 0.1, 0.1, 0.2, 0.2],  # image_id −1: padding
        [0, 0, 0.99, 0.1, 0.1, 0.3, 0.3],  # background: not in the map
        [0, 1, float("nan"), 0.1, 0.1, 0.3, 0.3],  # not finite
        [0, 1, 0.8, 0.6, 0.6, 0.6, 0.9],  # no width
        [0, 2.0001, 1.5, 0.7, 0.1, 0.9, 0.3],  # class index rounded, score clipped to 1
        [0, 1, 0.7, 0.6, 0.5, 0.55, 0.9],  # reversed corners: no area
    ]
    model = save_torchscript(FixedRows(rows), tmp_path / "fixed.pt")
    settings = DetectionSettings(
        backend="dnn",
        model_path=str(model),
        input_width_px=32,
        input_height_px=32,
        label_map="1=person,2=horse",
    )
    found = detector_from_settings(settings).detect(np.zeros((100, 200, 3), np.uint8), 0, 0)
    assert [(d.object_class, d.score_ratio) for d in found.detections] == [
        (ObjectClass.HORSE, 1.0),
        (ObjectClass.PERSON, pytest.approx(0.9)),
    ]
    assert found.detections[0].box_px == pytest.approx((140.0, 10.0, 40.0, 20.0), abs=1e-4)
    assert found.detections[1].box_px == pytest.approx((0.0, 20.0, 100.0, 80.0), abs=1e-4)
    capped = settings.model_copy(update={"max_detections_count": 1})
    found = detector_from_settings(capped).detect(np.zeros((100, 200, 3), np.uint8), 0, 0)
    assert [d.object_class for d in found.detections] == [ObjectClass.HORSE]


# --- bad configuration -------------------------------------------------------------------------


def config_problem(error: ConfigError, key: str) -> str:
    matching = [str(p) for p in error.problems if p.path == key]
    assert matching, [str(p) for p in error.problems]
    return matching[0]


def test_unknown_backend_is_named_at_load(write_toml: Callable[[str, str], Path]) -> None:
    with pytest.raises(ConfigError) as caught:
        load_config(write_toml("a.toml", ""), ['perception.detection.backend="yolo"'])
    text = config_problem(caught.value, "perception.detection.backend")
    assert '"yolo"' in text and '"hog" | "dnn" | "none"' in text


def test_unknown_backend_is_named_by_the_factory() -> None:
    settings = DetectionSettings.model_construct(backend="yolo")  # bypasses validation
    with pytest.raises(ConfigError) as caught:
        detector_from_settings(settings)
    assert "unknown detector backend" in config_problem(
        caught.value, "perception.detection.backend"
    )


def test_missing_model_file_is_named(tmp_path: Path) -> None:
    settings = DetectionSettings(backend="dnn", model_path=str(tmp_path / "gone.onnx"))
    with pytest.raises(ConfigError) as caught:
        detector_from_settings(settings)
    text = config_problem(caught.value, "perception.detection.model_path")
    assert "gone.onnx" in text and "no such file" in text


def test_empty_model_path_with_dnn_is_named(write_toml: Callable[[str, str], Path]) -> None:
    with pytest.raises(ConfigError) as caught:
        detector_from_settings(DetectionSettings(backend="dnn"))
    assert "empty" in config_problem(caught.value, "perception.detection.model_path")
    with pytest.raises(ConfigError) as caught:
        load_config(write_toml("a.toml", '[perception.detection]\nbackend = "dnn"\n'))
    assert "empty" in config_problem(caught.value, "perception.detection.model_path")


def test_unknown_model_extension_is_named(tmp_path: Path) -> None:
    model = tmp_path / "ssd.caffemodel"
    model.write_bytes(b"\0" * 16)
    with pytest.raises(ConfigError) as caught:
        detector_from_settings(DetectionSettings(backend="dnn", model_path=str(model)))
    assert "unknown model format" in config_problem(caught.value, "perception.detection.model_path")


@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
def test_unreadable_model_file_is_a_driver_init_error_naming_the_key(
    tmp_path: Path, suffix: str
) -> None:
    model = tmp_path / f"broken{suffix}"
    model.write_bytes(b"this is not a network")
    with pytest.raises(DriverInitError, match=r"^perception\.detection\.model_path: .*broken"):
        detector_from_settings(DetectionSettings(backend="dnn", model_path=str(model)))


@pytest.mark.parametrize("shape", [(1, 3, 7), (1, 1, 3, 6), (3, 7)], ids=["3d", "six-values", "2d"])
def test_wrong_output_layout_is_refused_at_construction(
    tmp_path: Path, shape: tuple[int, ...]
) -> None:
    count = int(np.prod(shape))
    rows = np.arange(count, dtype=np.float32).reshape(-1, 1).tolist()
    model = save_torchscript(FixedRows(rows, shape), tmp_path / "layout.pt")
    with pytest.raises(DriverInitError, match=r"model_path: .*not the \[1, 1, N, 7\]"):
        detector_from_settings(
            DetectionSettings(
                backend="dnn", model_path=str(model), input_width_px=32, input_height_px=32
            )
        )


def test_network_failing_on_the_configured_input_size_is_refused(
    moment_models: dict[str, Path],
) -> None:
    # The moment network only takes 64 × 48 inputs.
    settings = DetectionSettings(backend="dnn", model_path=str(moment_models["pt"]))
    with pytest.raises(DriverInitError, match=r"model_path: .*failed on a 300 × 300 input"):
        detector_from_settings(settings)


@pytest.mark.parametrize(
    ("label_map", "reason"),
    [
        ("1=person,2=dog", "unknown class 'dog'"),
        ("person", "malformed pair 'person'"),
        ("1=person,,2=cow", "malformed pair ''"),
        ("x=person", "malformed pair 'x=person'"),
        ("1=person,1=cow", "index 1 given twice"),
    ],
)
def test_bad_label_map_is_named(
    write_toml: Callable[[str, str], Path], label_map: str, reason: str
) -> None:
    settings = DetectionSettings(backend="hog", label_map=label_map)
    with pytest.raises(ConfigError) as caught:
        detector_from_settings(settings)
    text = config_problem(caught.value, "perception.detection.label_map")
    assert reason in text and "person | cow | sheep | horse" in text
    with pytest.raises(ConfigError) as caught:
        load_config(write_toml("a.toml", ""), [f'perception.detection.label_map="{label_map}"'])
    assert reason in config_problem(caught.value, "perception.detection.label_map")


def test_label_map_tolerates_spaces() -> None:
    settings = DetectionSettings(label_map=" 15 = person , 10 = cow ")
    assert settings.cross_check("p") == []
    assert settings.label_indices() == {15: "person", 10: "cow"}


@pytest.mark.parametrize("mean", [(127.5, 127.5), (0.0, 0.0, 300.0)])
def test_bad_input_mean_is_named(mean: tuple[float, ...]) -> None:
    with pytest.raises(ConfigError) as caught:
        detector_from_settings(DetectionSettings(input_mean_count=mean))
    assert "3 numbers" in config_problem(caught.value, "perception.detection.input_mean_count")


def test_out_of_range_setting_is_named_at_load(write_toml: Callable[[str, str], Path]) -> None:
    with pytest.raises(ConfigError) as caught:
        load_config(write_toml("a.toml", "[perception.detection]\nhog_downscale_ratio = 0.0\n"))
    text = config_problem(caught.value, "perception.detection.hog_downscale_ratio")
    assert "out of range" in text and "0.1 ≤ value ≤ 1" in text


def test_default_config_builds_the_hog_detector() -> None:
    detector = detector_from_settings(SwagbotConfig().perception.detection)
    assert detector.backend == "hog"
    assert detector.detect(np.zeros((512, 640, 3), np.uint8), 0.0, 0).detections == ()
