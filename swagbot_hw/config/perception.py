"""Config sections of the perception pipeline (§3.1)."""

from __future__ import annotations

from typing import Literal

from swagbot_hw.config.fields import FloatTuple, Section, setting
from swagbot_hw.errors import ConfigProblem


class GroundSettings(Section):
    """Ground segmentation (§3.1.1)."""

    thin_ratio: float = setting(
        0.25,
        "Fraction of the points kept before voxelising.",
        gt=0.0,
        le=1.0,
        paper="§3.1.1",
    )
    voxel_m: float = setting(
        1.0,
        "Edge of the square ground voxels.",
        gt=0.0,
        le=10.0,
        paper="§3.1.1",
    )
    height_tolerance_m: float = setting(
        0.2,
        "A point is ground if this close above the lowest point of its own and the "
        "adjacent voxels.",
        gt=0.0,
        le=2.0,
        paper="§3.1.1",
    )
    slope_allowance_deg: float = setting(
        6.0,
        "The reference height may rise at this slope from each voxel's lowest point to the "
        "point judged, so ground tilted against the base frame stays ground; 0 is the "
        "paper's plain rule.",
        ge=0.0,
        le=30.0,
        paper="§4.2",
    )
    max_extent_m: float = setting(
        150.0,
        "Points farther than this from the base origin in x or y are left out of the ground "
        "model and labelled unknown (bounds its grid).",
        gt=0.0,
        le=1000.0,
    )


class ClusteringSettings(Section):
    """Clustering of non-ground points by voxel adjacency (§3.1.1)."""

    neighbourhood_xy_m: float = setting(
        0.3,
        "Neighbourhood size in x and y.",
        gt=0.0,
        le=5.0,
        paper="§3.1.1",
    )
    neighbourhood_z_m: float = setting(
        0.5,
        "Neighbourhood size in z.",
        gt=0.0,
        le=5.0,
        paper="§3.1.1",
    )
    min_cluster_points: int = setting(
        20,
        "Smallest cluster kept.",
        ge=1,
        le=100000,
        paper="§3.1.1",
    )
    min_voxel_points: int = setting(
        2,
        "Smallest number of points for a voxel to count.",
        ge=1,
        le=1000,
        paper="§3.1.1",
    )
    adjacency: Literal["extent", "voxel"] = setting(
        "extent",
        "Which touching voxels join: 'extent' only when their points' bounds are within the "
        "neighbourhood in x, y and z; 'voxel' every 26-adjacent pair.",
    )


class StaticMapSettings(Section):
    """Static occupancy map projected around the robot (§3.1.4)."""

    grid_width_cells: int = setting(
        60,
        "Cells along each side of the square grid centred on the robot.",
        ge=4,
        le=1000,
        paper="§3.1.4",
    )
    resolution_m: float = setting(
        0.5,
        "Edge of one grid cell, and of the map's cubic voxels.",
        gt=0.0,
        le=5.0,
        paper="§3.1.4",
    )
    hit_probability_ratio: float = setting(
        0.7,
        "Occupancy probability of a voxel that holds a return, per rotation (OctoMap p_hit).",
        gt=0.5,
        lt=1.0,
        paper="§3.1.4",
    )
    miss_probability_ratio: float = setting(
        0.4,
        "Occupancy probability of a voxel a ray passed through, per rotation (OctoMap p_miss).",
        gt=0.0,
        lt=0.5,
        paper="§3.1.4",
    )
    clamp_min_probability_ratio: float = setting(
        0.12,
        "Lower clamp of a voxel's occupancy: a free voxel stays revivable by a few hits.",
        gt=0.0,
        lt=0.5,
        paper="§3.1.4",
    )
    clamp_max_probability_ratio: float = setting(
        0.97,
        "Upper clamp of a voxel's occupancy: an occupied voxel stays clearable by a few misses.",
        gt=0.5,
        lt=1.0,
        paper="§3.1.4",
    )
    occupied_probability_ratio: float = setting(
        0.5,
        "A voxel is occupied above this probability (unobserved voxels sit at 0.5: free).",
        ge=0.5,
        lt=1.0,
        paper="§3.1.4",
    )
    max_range_m: float = setting(
        30.0,
        "Rays are cut at this range: a return beyond it only clears space up to it.",
        gt=0.0,
        le=100.0,
    )
    map_width_m: float = setting(
        80.0,
        "Edge of the square window of voxels kept, centred on the sensor; it scrolls with "
        "the robot and forgets what falls out.",
        gt=0.0,
        le=1000.0,
    )
    map_below_sensor_m: float = setting(
        3.0,
        "The window reaches this far below the sensor; returns lower are not mapped.",
        gt=0.0,
        le=20.0,
    )
    map_above_sensor_m: float = setting(
        1.0,
        "The window reaches this far above the sensor; anything higher (a canopy the robot "
        "passes under) is no obstacle.",
        gt=0.0,
        le=20.0,
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """Problems that span fields: thresholds inside the clamps, the grid inside the map."""
        problems = []
        if not (
            self.clamp_min_probability_ratio
            < self.occupied_probability_ratio
            < self.clamp_max_probability_ratio
        ):
            problems.append(
                ConfigProblem(
                    f"{path}.occupied_probability_ratio",
                    f"{self.occupied_probability_ratio:g}",
                    "outside the clamps: a voxel could never become occupied (or never free)",
                    f"clamp_min_probability_ratio = {self.clamp_min_probability_ratio:g} < "
                    f"occupied_probability_ratio < clamp_max_probability_ratio = "
                    f"{self.clamp_max_probability_ratio:g}",
                )
            )
        grid_m = self.grid_width_cells * self.resolution_m
        if self.map_width_m < grid_m:
            problems.append(
                ConfigProblem(
                    f"{path}.map_width_m",
                    f"{self.map_width_m:g}",
                    f"narrower than the projected grid ({grid_m:g} m): its edges would always "
                    "read as unobserved",
                    f"map_width_m ≥ grid_width_cells · resolution_m = {grid_m:g}",
                )
            )
        # The map is a dense float32 array: bound it (16 M voxels = 64 MiB).
        max_voxels = 16_000_000
        side = int(-(-self.map_width_m // self.resolution_m))
        height_m = self.map_below_sensor_m + self.map_above_sensor_m
        layers = int(-(-height_m // self.resolution_m))
        if side * side * layers > max_voxels:
            problems.append(
                ConfigProblem(
                    f"{path}.map_width_m",
                    f"{self.map_width_m:g}",
                    f"{side}² × {layers} voxels of {self.resolution_m:g} m: more than "
                    f"{max_voxels:,} (64 MiB)",
                    "a smaller map_width_m or window height, or a coarser resolution_m",
                )
            )
        return problems


class TrackingSettings(Section):
    """Multi-object tracking of the clusters (§3.1.1).

    Kuhn–Munkres association, one constant-velocity Kalman filter per track, confidence
    raised on association and lowered otherwise; docs/perception.md says how they interact.
    """

    gate: Literal["mahalanobis", "euclidean"] = setting(
        "mahalanobis",
        "Association gate: χ² on the innovation covariance (between gate_min_distance_m and "
        "gate_distance_m), or gate_distance_m alone.",
    )
    gate_probability_ratio: float = setting(
        0.99,
        "Mahalanobis gate: probability that a true cluster falls inside it (χ², 3 dof).",
        ge=0.5,
        lt=1.0,
    )
    gate_distance_m: float = setting(
        2.0,
        "Largest distance from a track's predicted position to an associated cluster centroid.",
        gt=0.0,
        le=20.0,
    )
    gate_min_distance_m: float = setting(
        0.7,
        "Mahalanobis gate: a cluster this close to the prediction passes whatever the "
        "covariance says (turns and stops outrun the constant-velocity model).",
        ge=0.0,
        le=20.0,
    )
    acceleration_noise_mps2: float = setting(
        0.1,
        "White-noise acceleration: the spectral density is this squared times 1 s (m²/s³).",
        gt=0.0,
        le=20.0,
    )
    measurement_noise_xy_m: float = setting(
        0.1,
        "Standard deviation of a cluster centroid in x and y.",
        gt=0.0,
        le=5.0,
    )
    measurement_noise_z_m: float = setting(
        0.2,
        "Standard deviation of a cluster centroid in z (partial occlusion moves it most).",
        gt=0.0,
        le=5.0,
    )
    initial_velocity_sigma_mps: float = setting(
        1.5,
        "Standard deviation of each velocity component of a new track (it starts at rest).",
        gt=0.0,
        le=30.0,
    )
    birth_confidence_ratio: float = setting(
        0.3,
        "Confidence of a track started from an unassociated cluster.",
        gt=0.0,
        le=1.0,
    )
    hit_increment_ratio: float = setting(
        0.2,
        "Confidence added when a track is associated with a cluster (clamped to 1).",
        gt=0.0,
        le=1.0,
    )
    confidence_decay_s: float = setting(
        2.5,
        "Time unassociated in which a track loses a confidence of 1 (dt / this per miss).",
        gt=0.0,
        le=60.0,
    )
    confirm_confidence_ratio: float = setting(
        0.6,
        "A track is published once its confidence reaches this, until it is deleted.",
        gt=0.0,
        le=1.0,
    )
    delete_confidence_ratio: float = setting(
        0.2,
        "A track whose confidence falls below this is deleted.",
        ge=0.0,
        lt=1.0,
    )
    size_smoothing_ratio: float = setting(
        0.3,
        "Weight of the newest associated cluster in a track's smoothed size.",
        gt=0.0,
        le=1.0,
    )
    class_update_ratio: float = setting(
        0.5,
        "Weight of one camera detection (times its score) in a track's class scores.",
        gt=0.0,
        le=1.0,
    )
    max_tracks_count: int = setting(
        200,
        "Most live tracks; clusters beyond it start no track (counted), bounding the work.",
        ge=1,
        le=10000,
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        problems = []
        if self.birth_confidence_ratio >= self.confirm_confidence_ratio:
            problems.append(
                ConfigProblem(
                    f"{path}.birth_confidence_ratio",
                    f"{self.birth_confidence_ratio:g}",
                    "a single cluster would be published at once: a one-rotation ghost "
                    "becomes a confirmed track",
                    f"birth_confidence_ratio < confirm_confidence_ratio = "
                    f"{self.confirm_confidence_ratio:g}",
                )
            )
        if self.delete_confidence_ratio >= self.birth_confidence_ratio:
            problems.append(
                ConfigProblem(
                    f"{path}.delete_confidence_ratio",
                    f"{self.delete_confidence_ratio:g}",
                    "a new track would be deleted at its first missed rotation",
                    f"delete_confidence_ratio < birth_confidence_ratio = "
                    f"{self.birth_confidence_ratio:g}",
                )
            )
        if self.gate_min_distance_m > self.gate_distance_m:
            problems.append(
                ConfigProblem(
                    f"{path}.gate_min_distance_m",
                    f"{self.gate_min_distance_m:g}",
                    "the floor of the gate lies above its ceiling",
                    f"gate_min_distance_m ≤ gate_distance_m = {self.gate_distance_m:g}",
                )
            )
        return problems


#: The classes a 2D detector may report (the values of `swagbot_hw.messages.ObjectClass`
#: that a label map can name; `unknown` is what fusion gives an unmatched track).
DETECTION_CLASSES: tuple[str, ...] = ("person", "cow", "sheep", "horse")


class DetectionSettings(Section):
    """2D object detection in the camera image (§3.1.2); docs/perception.md explains it.

    `backend` picks the detector: `hog` (OpenCV's HOG + linear SVM people detector, no model
    file), `dnn` (an SSD-style network from `model_path`, ONNX through OpenCV's dnn module or
    TorchScript through torch) or `none` (no detections: fail-safe-only configurations).
    The `hog_*` settings belong to `hog`, the `model_path`, `input_*`, `swap_rb` and
    `label_map` settings to `dnn`; the score threshold, the NMS and the cap apply to both.
    """

    backend: Literal["hog", "dnn", "none"] = setting(
        "hog", "hog (OpenCV people detector), dnn (SSD network from model_path) or none."
    )
    min_score_ratio: float = setting(
        0.5,
        "Detections scoring below this are dropped (hog: logistic of the SVM margin).",
        ge=0.0,
        le=1.0,
    )
    nms_overlap_ratio: float = setting(
        0.3,
        "Non-maximum suppression: of two same-class boxes overlapping by more than this IoU, "
        "the lower-scoring one is dropped (SSD's own NMS uses 0.45).",
        gt=0.0,
        le=1.0,
    )
    max_detections_count: int = setting(
        50, "Most detections reported per frame (the highest-scoring ones).", ge=1, le=1000
    )
    threads_count: int = setting(
        1,
        "OpenCV worker threads (cv2.setNumThreads, process-wide): 1 keeps the detector and "
        "the camera's conversions on their own thread, off the cores the control loops need; "
        "0 lets OpenCV use every core.",
        ge=0,
        le=64,
    )
    max_rate_hz: float = setting(
        5.0,
        "The detector thread detects on at most this many frames a second (the newest "
        "frame each time; the others are skipped and counted): it bounds the detector's "
        "share of the CPU. The paper's pipeline ran at 5 Hz.",
        gt=0.0,
        le=500.0,
        paper="§4.2",
    )
    hog_win_stride_px: int = setting(
        8, "hog: step of the 64 × 128 detection window (smaller: slower, denser).", ge=1, le=64
    )
    hog_padding_px: int = setting(
        8, "hog: border added around the image so people at its edge are found.", ge=0, le=64
    )
    hog_scale_step_ratio: float = setting(
        1.05,
        "hog: ratio between consecutive image pyramid levels (larger: faster, coarser).",
        gt=1.0,
        le=2.0,
    )
    hog_hit_threshold_coeff: float = setting(
        0.0,
        "hog: smallest SVM margin of a window kept as a candidate.",
        ge=-5.0,
        le=10.0,
    )
    hog_downscale_ratio: float = setting(
        1.0,
        "hog: the image is resized by this before detection, boxes mapped back (0.5: half).",
        ge=0.1,
        le=1.0,
    )
    hog_box_width_ratio: float = setting(
        0.5,
        "hog: reported box width as a fraction of the window's (the person inside its margin).",
        gt=0.0,
        le=1.0,
    )
    hog_box_height_ratio: float = setting(
        0.75,
        "hog: reported box height as a fraction of the window's (96 of its 128 px).",
        gt=0.0,
        le=1.0,
    )
    model_path: str = setting(
        "",
        "dnn: the network, .onnx (OpenCV dnn) or .pt (TorchScript), output [1, 1, N, 7].",
    )
    input_width_px: int = setting(300, "dnn: network input width.", ge=16, le=4096)
    input_height_px: int = setting(300, "dnn: network input height.", ge=16, le=4096)
    input_mean_count: FloatTuple = setting(
        (127.5, 127.5, 127.5),
        "dnn: grey levels subtracted from each channel, in the network's channel order.",
    )
    input_scale_coeff: float = setting(
        1.0 / 127.5,
        "dnn: factor applied after the mean is subtracted.",
        gt=0.0,
        le=100.0,
    )
    swap_rb: bool = setting(
        False, "dnn: feed the network BGR (Caffe-trained models) instead of RGB."
    )
    label_map: str = setting(
        "10=cow,13=horse,15=person,17=sheep",
        "dnn: network class index = class name pairs; unlisted indices are ignored.",
    )

    def label_indices(self) -> dict[int, str]:
        """`label_map` as {class index: class name} (the pattern makes it parse).

        Raises:
            ValueError: `label_map` is not comma-separated `index=name` pairs.
        """
        indices: dict[int, str] = {}
        for pair in self.label_map.split(","):
            index, _, name = pair.partition("=")
            indices[int(index)] = name.strip()
        return indices

    def cross_check(self, path: str) -> list[ConfigProblem]:
        problems: list[ConfigProblem] = []
        if self.backend == "dnn" and not self.model_path.strip():
            problems.append(
                ConfigProblem(
                    f"{path}.model_path",
                    '""',
                    "empty, but backend = dnn loads the network from it",
                    "an .onnx or .pt file path",
                )
            )
        if self.model_path.strip() and not self.model_path.endswith((".onnx", ".pt")):
            problems.append(
                ConfigProblem(
                    f"{path}.model_path",
                    f'"{self.model_path}"',
                    "unknown model format: the file extension picks the loader",
                    ".onnx (OpenCV dnn) | .pt (TorchScript)",
                )
            )
        if len(self.input_mean_count) != 3 or not all(
            0.0 <= value <= 255.0 for value in self.input_mean_count
        ):
            problems.append(
                ConfigProblem(
                    f"{path}.input_mean_count",
                    "[" + ", ".join(f"{value:g}" for value in self.input_mean_count) + "]",
                    "not one grey level per channel",
                    "3 numbers, each 0 ≤ value ≤ 255",
                )
            )
        problems.extend(self._label_map_problems(path))
        return problems

    def _label_map_problems(self, path: str) -> list[ConfigProblem]:
        key, value = f"{path}.label_map", f'"{self.label_map}"'
        allowed = "index=name pairs separated by commas, names: " + " | ".join(DETECTION_CLASSES)
        seen: set[int] = set()
        for pair in self.label_map.split(","):
            index_text, equals, name = (part.strip() for part in pair.partition("="))
            if not (equals and index_text.isdigit() and name):
                return [ConfigProblem(key, value, f"malformed pair {pair.strip()!r}", allowed)]
            if name not in DETECTION_CLASSES:
                return [ConfigProblem(key, value, f"unknown class {name!r}", allowed)]
            if int(index_text) in seen:
                return [ConfigProblem(key, value, f"index {index_text} given twice", allowed)]
            seen.add(int(index_text))
        return []


class SizeGateSettings(Section):
    """The dimensions a cluster of one class may have (§3.1.3): a LiDAR sees one side of an
    object, so only the height has a lower bound."""

    min_height_m: float = setting(0.5, "Lowest top above the ground.", ge=0.0, le=10.0)
    max_height_m: float = setting(2.2, "Highest top above the ground.", gt=0.0, le=10.0)
    max_extent_m: float = setting(
        1.2, "Longest horizontal side of the cluster's box.", gt=0.0, le=20.0
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        if self.min_height_m < self.max_height_m:
            return []
        return [
            ConfigProblem(
                f"{path}.min_height_m",
                f"{self.min_height_m:g}",
                "no height passes the gate",
                f"min_height_m < max_height_m = {self.max_height_m:g}",
            )
        ]


class FusionSettings(Section):
    """3D–2D fusion (§3.1.3): projected clusters against 2D detections."""

    min_iou_ratio: float = setting(
        0.3,
        "Least intersection over union of a projected cluster box and a detection to pair them.",
        gt=0.0,
        le=1.0,
        paper="§3.1.3",
    )
    max_detection_age_s: float = setting(
        0.15,
        "A camera frame fuses with a rotation only if their stamps are this close (a person "
        "walking at 1.5 m/s moves 0.2 m in that time).",
        ge=0.0,
        le=2.0,
    )
    person: SizeGateSettings = setting(
        SizeGateSettings(min_height_m=0.8, max_height_m=2.2, max_extent_m=1.2), "Person."
    )
    sheep: SizeGateSettings = setting(
        SizeGateSettings(min_height_m=0.4, max_height_m=1.3, max_extent_m=1.8), "Sheep."
    )
    cow: SizeGateSettings = setting(
        SizeGateSettings(min_height_m=0.9, max_height_m=2.0, max_extent_m=3.2), "Cow."
    )
    horse: SizeGateSettings = setting(
        SizeGateSettings(min_height_m=1.1, max_height_m=2.3, max_extent_m=3.2), "Horse."
    )


class PerceptionSettings(Section):
    """The perception pipeline."""

    ground: GroundSettings = setting(GroundSettings(), "Ground segmentation.")
    clustering: ClusteringSettings = setting(ClusteringSettings(), "Clustering.")
    static_map: StaticMapSettings = setting(StaticMapSettings(), "Static map.")
    tracking: TrackingSettings = setting(TrackingSettings(), "Tracking.")
    detection: DetectionSettings = setting(DetectionSettings(), "2D detection.")
    fusion: FusionSettings = setting(FusionSettings(), "3D–2D fusion.")
    tracks_rate_hz: float = setting(
        5.0,
        "Rate the `tracks` and `occupancy` topics are published at (every rotation is still "
        "processed; DESIGN: output 5 Hz). At most the LiDAR's rotation rate.",
        gt=0.0,
        le=20.0,
    )
    tracks_max_coast_s: float = setting(
        0.5,
        "Tracks no cluster updated for longer than this are kept (an agent behind another "
        "keeps its ID when it reappears) but left out of the `tracks` topic: a constant-"
        "velocity guess drifts metres within a second of an agent turning.",
        ge=0.0,
        le=10.0,
    )
    pose_max_age_s: float = setting(
        0.2,
        "A rotation is tracked and mapped only with a pose this close to its stamp; without "
        "one only the ground model is published (counted as rotations_without_pose).",
        gt=0.0,
        le=5.0,
    )
