"""3D–2D fusion: clusters paired with the detections of the same agents, by IoU and size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.camera import CameraCalibration
from perception.fusion import envelope_gate, fuse, iou_matrix, projected_boxes
from perception.types import Cluster
from swagbot_hw.config import load_config
from swagbot_hw.config.perception import FusionSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import Detection, ObjectClass
from swagbot_hw.sim.camera_render import render
from swagbot_hw.sim.raycast import Pose

from ..conftest import CONFIG_DIR

CONFIG = load_config(CONFIG_DIR / "bench.toml")
CALIBRATION = CameraCalibration.from_settings(CONFIG.camera)
SETTINGS = CONFIG.perception.fusion


def side_points(x_m: float, y_m: float, radius_m: float, height_m: float) -> Cluster:
    """The half of an upright cylinder's surface that faces the robot at the origin, from the
    ground tolerance (0.2 m, what ground segmentation leaves) to the top: a LiDAR's view."""
    facing = math.atan2(-y_m, -x_m)
    angles = facing + np.linspace(-math.pi / 2, math.pi / 2, 15)
    heights = np.linspace(0.2, height_m, 20)
    a, z = np.meshgrid(angles, heights)
    points = np.column_stack(
        [x_m + radius_m * np.cos(a).ravel(), y_m + radius_m * np.sin(a).ravel(), z.ravel()]
    )
    return Cluster(points)


def truth_detections(
    agents: list[tuple[float, float, float, float]], classes: list[str], score: float = 0.9
) -> list[Detection]:
    """What a perfect detector reports: the renderer's ground-truth boxes of the agents."""
    frame = render(Pose(), np.array(agents), CONFIG.camera, agent_classes=classes)
    by_index = {box.agent_index: box for box in frame.boxes}
    return [
        Detection(by_index[i].box_px, ObjectClass(classes[i]), score) for i in range(len(agents))
    ]


def test_a_person_and_a_cow_take_the_classes_of_their_own_detections() -> None:
    agents = [(6.0, 0.8, 0.3, 1.75), (11.0, -2.5, 0.6, 1.5)]
    clusters = [side_points(*agent) for agent in agents]
    detections = truth_detections(agents, ["person", "cow"])
    # Listed in the other order: the pairing follows the overlap, not the order.
    result = fuse(clusters, detections[::-1], CALIBRATION, SETTINGS, ground_z_m=[0.0, 0.0])
    classes = {o.cluster_index: (o.object_class, o.detection_index) for o in result.objects}
    assert classes == {0: (ObjectClass.PERSON, 1), 1: (ObjectClass.COW, 0)}
    assert (result.paired_count, result.unpaired_detections_count, result.gated_out_count) == (
        2,
        0,
        0,
    )
    # The cluster's projected box lies on the silhouette's box.
    boxes = projected_boxes(clusters[:1], CALIBRATION)
    assert boxes[0] is not None
    assert iou_matrix([boxes[0]], [detections[0].box_px])[0, 0] > 0.5


def test_unpaired_agents_pass_as_unknown_and_structures_are_left_to_the_map() -> None:
    person = side_points(7.0, -1.0, 0.3, 1.7)
    behind = side_points(-5.0, 0.0, 0.3, 1.7)  # not in the image: an agent all the same
    fence_points = np.column_stack(
        [np.full(200, 8.0), np.linspace(-5.0, 5.0, 200), np.tile([0.3, 0.9], 100)]
    )
    fence = Cluster(fence_points)
    stone = side_points(5.0, 2.0, 0.3, 0.35)
    result = fuse([person, behind, fence, stone], [], CALIBRATION, SETTINGS, [0.0] * 4)
    assert [(o.cluster_index, o.object_class) for o in result.objects] == [
        (0, ObjectClass.UNKNOWN),
        (1, ObjectClass.UNKNOWN),
    ]
    assert result.objects[1].box_px is None
    assert result.gated_out_count == 2


def test_a_detection_over_a_cluster_of_the_wrong_size_is_not_paired() -> None:
    # A 0.9 m tall cluster where the detector says "horse" (a horse's gate starts at 1.1 m):
    # the pair is refused, and the cluster still goes on, as an unknown agent.
    agent = (6.0, 0.0, 0.4, 0.9)
    detections = truth_detections([agent], ["horse"])
    result = fuse([side_points(*agent)], detections, CALIBRATION, SETTINGS, [0.0])
    assert result.paired_count == 0 and result.unpaired_detections_count == 1
    assert [o.object_class for o in result.objects] == [ObjectClass.UNKNOWN]
    # The same cluster under a sheep detection fits the sheep's gate.
    sheep = [Detection(detections[0].box_px, ObjectClass.SHEEP, 0.8)]
    result = fuse([side_points(*agent)], sheep, CALIBRATION, SETTINGS, [0.0])
    assert [o.object_class for o in result.objects] == [ObjectClass.SHEEP]


def test_a_weak_overlap_is_not_a_pair() -> None:
    agent = (6.0, 0.0, 0.3, 1.7)
    (detection,) = truth_detections([agent], ["person"])
    left, top, width, height = detection.box_px
    shifted = Detection((left + 0.8 * width, top, width, height), ObjectClass.PERSON, 0.9)
    result = fuse([side_points(*agent)], [shifted], CALIBRATION, SETTINGS, [0.0])
    assert result.paired_count == 0
    assert result.objects[0].object_class is ObjectClass.UNKNOWN


def test_without_ground_heights_the_cluster_bottom_is_the_ground() -> None:
    # Lifted by 0.2 m (its lowest point), a 0.55 m cluster is 0.35 m tall: below every gate.
    low = side_points(5.0, 0.0, 0.3, 0.55)
    assert fuse([low], [], CALIBRATION, SETTINGS).gated_out_count == 1
    assert fuse([low], [], CALIBRATION, SETTINGS, [0.0]).gated_out_count == 0
    with pytest.raises(ValueError, match="ground_z_m"):
        fuse([low], [], CALIBRATION, SETTINGS, [0.0, 0.0])


def test_iou_of_known_boxes() -> None:
    iou = iou_matrix([(0.0, 0.0, 10.0, 10.0)], [(5.0, 0.0, 10.0, 10.0), (20.0, 20.0, 1.0, 1.0)])
    assert iou[0, 0] == pytest.approx(50.0 / 150.0)
    assert iou[0, 1] == 0.0
    assert iou_matrix([], [(0.0, 0.0, 1.0, 1.0)]).shape == (0, 1)


def test_envelope_gate_and_a_gate_that_admits_nothing_is_refused(write_toml) -> None:  # type: ignore[no-untyped-def]
    gate = envelope_gate(FusionSettings())
    assert (gate.min_height_m, gate.max_height_m, gate.max_extent_m) == (0.4, 2.3, 3.2)
    path = write_toml(
        "bad.toml",
        f'include = ["{CONFIG_DIR / "bench.toml"}"]\n'
        "[perception.fusion.person]\nmin_height_m = 2.5\nmax_height_m = 2.0\n",
    )
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert "perception.fusion.person.min_height_m" in str(caught.value)
