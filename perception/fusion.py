"""3D–2D fusion (§3.1.3): which clusters are people or animals, by what the camera saw.

Each cluster's axis-aligned box (its 8 corners, in `base`) is projected into the image with
the camera's calibration (`drivers.camera.CameraCalibration`, the same object the camera
driver and the simulated renderer use); the projected box is the corners' pixel bounds,
clipped to the image. Clusters and detections are paired by Kuhn–Munkres
(`scipy.optimize.linear_sum_assignment`) on 1 − IoU, one detection per cluster at most, and a
pair counts only with IoU ≥ `min_iou_ratio` and when the cluster passes the size gate of the
detection's class. Unpaired clusters still go on as `UNKNOWN` agents when they fit the
envelope of every class's gate (lowest minimum height, highest maximum height, longest
extent). §3.1.3 says "the geometric threshold filter of the largest expected class"; taken
literally the largest class's minimum height (a horse's) would drop an undetected sheep or a
crouching person, so the envelope keeps the largest class's upper bounds and the smallest
lower one. Clusters that fit no gate (a fence, a shed, a hedge) are left to the static map.

A cluster's height is its top above the ground under it: `ground_z_m` per cluster when the
caller has the ground model, else the cluster's own lowest point (which sits ≈ the ground
tolerance above the ground, ground segmentation having taken the points below).

A paired cluster's class goes to its track (`MultiObjectTracker.update_class`), which keeps
the class scores across frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from drivers.camera import CameraCalibration
from perception.types import Cluster
from swagbot_hw.config.perception import FusionSettings, SizeGateSettings
from swagbot_hw.messages import Detection, ObjectClass

FloatArray = npt.NDArray[np.float64]

#: The classes with a size gate, in `FusionSettings` field order.
GATED_CLASSES: tuple[ObjectClass, ...] = (
    ObjectClass.PERSON,
    ObjectClass.SHEEP,
    ObjectClass.COW,
    ObjectClass.HORSE,
)
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


@dataclass(frozen=True)
class FusedObject:
    """One cluster after fusion: its class (`UNKNOWN` when no detection was paired), the
    paired detection's score (0 without), its index in the input and in the detections
    (-1 without), and the projected box (left, top, width, height px; None when the cluster
    is not in the image)."""

    cluster_index: int
    object_class: ObjectClass
    score_ratio: float
    detection_index: int
    box_px: tuple[float, float, float, float] | None


@dataclass(frozen=True)
class FusionResult:
    """The agents passed on (paired or gated unknowns, in cluster order) and the counts."""

    objects: tuple[FusedObject, ...]
    paired_count: int
    unpaired_detections_count: int
    gated_out_count: int


def gate_of(settings: FusionSettings, object_class: ObjectClass) -> SizeGateSettings:
    """The size gate of a gated class.

    Raises:
        KeyError: a class without a gate (`UNKNOWN`).
    """
    gates = {
        ObjectClass.PERSON: settings.person,
        ObjectClass.SHEEP: settings.sheep,
        ObjectClass.COW: settings.cow,
        ObjectClass.HORSE: settings.horse,
    }
    return gates[object_class]


def envelope_gate(settings: FusionSettings) -> SizeGateSettings:
    """The gate every class's cluster passes: the unknown agents' (module docstring)."""
    gates = [gate_of(settings, c) for c in GATED_CLASSES]
    return SizeGateSettings(
        min_height_m=min(g.min_height_m for g in gates),
        max_height_m=max(g.max_height_m for g in gates),
        max_extent_m=max(g.max_extent_m for g in gates),
    )


def passes_gate(gate: SizeGateSettings, height_m: float, extent_m: float) -> bool:
    """Whether a cluster `height_m` tall with its longest side `extent_m` fits the gate."""
    return gate.min_height_m <= height_m <= gate.max_height_m and extent_m <= gate.max_extent_m


def projected_boxes(
    clusters: Sequence[Cluster], calibration: CameraCalibration
) -> list[tuple[float, float, float, float] | None]:
    """Each cluster's box corners projected and clipped to the image (left, top, width,
    height px), or None when no corner is in front of the camera or the box misses the image.
    Clusters are in `base`."""
    if not clusters:
        return []
    low = np.stack([c.min_m for c in clusters])
    size = np.stack([c.max_m - c.min_m for c in clusters])
    corners = low[:, None, :] + _CORNERS[None, :, :] * size[:, None, :]
    projected = calibration.project_points(corners.reshape(-1, 3))
    uv = projected.uv_px.reshape(len(clusters), 8, 2)
    ahead = (projected.depth_m > 1e-6).reshape(len(clusters), 8)
    width, height = calibration.width_px, calibration.height_px
    boxes: list[tuple[float, float, float, float] | None] = []
    for index in range(len(clusters)):
        # A box partly behind the camera projects wrongly; keep only clusters wholly ahead.
        if not ahead[index].all():
            boxes.append(None)
            continue
        left, top = np.clip(uv[index].min(axis=0), 0.0, [width, height])
        right, bottom = np.clip(uv[index].max(axis=0), 0.0, [width, height])
        if right - left < 1.0 or bottom - top < 1.0:
            boxes.append(None)
            continue
        boxes.append((float(left), float(top), float(right - left), float(bottom - top)))
    return boxes


def iou_matrix(
    boxes_a: Sequence[tuple[float, float, float, float]],
    boxes_b: Sequence[tuple[float, float, float, float]],
) -> FloatArray:
    """Intersection over union of every (left, top, width, height) pair, shape (A, B)."""
    if not boxes_a or not boxes_b:
        return np.zeros((len(boxes_a), len(boxes_b)))
    a, b = np.asarray(boxes_a, dtype=float), np.asarray(boxes_b, dtype=float)
    a_low, a_high = a[:, None, :2], a[:, None, :2] + a[:, None, 2:]
    b_low, b_high = b[None, :, :2], b[None, :, :2] + b[None, :, 2:]
    overlap = np.clip(np.minimum(a_high, b_high) - np.maximum(a_low, b_low), 0.0, None)
    inter = overlap[..., 0] * overlap[..., 1]
    union = (a[:, None, 2] * a[:, None, 3]) + (b[None, :, 2] * b[None, :, 3]) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def fuse(
    clusters: Sequence[Cluster],
    detections: Sequence[Detection],
    calibration: CameraCalibration | None,
    settings: FusionSettings,
    ground_z_m: npt.ArrayLike | None = None,
) -> FusionResult:
    """Pair clusters (in `base`) with one frame's detections; see the module docstring.
    Without detections (or a calibration) nothing is projected: the gates alone decide."""
    count = len(clusters)
    if ground_z_m is None:
        ground = np.array([c.min_m[2] for c in clusters], dtype=float)
    else:
        ground = np.asarray(ground_z_m, dtype=float).reshape(-1)
        if ground.shape[0] != count:
            raise ValueError(f"ground_z_m has {ground.shape[0]} values for {count} clusters")
    heights = [float(c.max_m[2] - g) for c, g in zip(clusters, ground, strict=True)]
    extents = [float(max(c.size_m[0], c.size_m[1])) for c in clusters]
    boxes: list[tuple[float, float, float, float] | None] = [None] * count
    if calibration is not None and detections:
        boxes = projected_boxes(clusters, calibration)
    visible = [i for i, box in enumerate(boxes) if box is not None]
    pairs: dict[int, int] = {}
    if visible and detections:
        iou = iou_matrix([boxes[i] for i in visible], [d.box_px for d in detections])  # type: ignore[misc]
        rows, columns = linear_sum_assignment(1.0 - iou)
        for row, column in zip(rows, columns, strict=True):
            cluster_index = visible[row]
            detection = detections[column]
            if iou[row, column] < settings.min_iou_ratio:
                continue
            if detection.object_class in GATED_CLASSES and not passes_gate(
                gate_of(settings, detection.object_class),
                heights[cluster_index],
                extents[cluster_index],
            ):
                continue
            pairs[cluster_index] = int(column)
    unknown_gate = envelope_gate(settings)
    objects: list[FusedObject] = []
    gated_out = 0
    for index in range(count):
        column = pairs.get(index)
        if column is not None:
            detection = detections[column]
            objects.append(
                FusedObject(
                    index, detection.object_class, detection.score_ratio, column, boxes[index]
                )
            )
        elif passes_gate(unknown_gate, heights[index], extents[index]):
            objects.append(FusedObject(index, ObjectClass.UNKNOWN, 0.0, -1, boxes[index]))
        else:
            gated_out += 1
    return FusionResult(tuple(objects), len(pairs), len(detections) - len(pairs), gated_out)
