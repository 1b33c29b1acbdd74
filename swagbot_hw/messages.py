"""Messages that cross threads and packages: frozen dataclasses with monotonic stamps.

Every message carries `stamp_s`, the `time.monotonic()` time at which the data it holds was
valid (a sensor sample's arrival, a command's creation). Health derives staleness from it, so a
component must never restamp old data. Physical fields carry their unit in the name. Arrays
are numpy arrays made read-only on construction, so a message can be shared between threads
without copies and without surprises.

Frames: `base` is the robot body frame (x forward, y left, z up, origin at the centre of the
wheel contact polygon on the ground); `local` is the local ENU frame of the field (x east,
y north, z up) whose origin the localisation fixes.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt


def _frozen_array(
    values: npt.ArrayLike, dtype: npt.DTypeLike, shape_tail: tuple[int, ...]
) -> npt.NDArray[Any]:
    array = np.array(values, dtype=dtype)
    if shape_tail and array.shape[-len(shape_tail) :] != shape_tail:
        raise ValueError(f"expected an array of shape (..., {shape_tail}), got {array.shape}")
    array.setflags(write=False)
    return array


# --- geometry and motion ---------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """Robot pose in the `local` frame with a 6×6 covariance over (x, y, z, roll, pitch, yaw)."""

    stamp_s: float
    x_m: float
    y_m: float
    z_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    covariance: npt.NDArray[np.float64] = field(
        default_factory=lambda: _frozen_array(np.eye(6), np.float64, (6, 6))
    )
    frame: str = "local"

    def __post_init__(self) -> None:
        object.__setattr__(self, "covariance", _frozen_array(self.covariance, np.float64, (6, 6)))


@dataclass(frozen=True)
class Twist:
    """Body-frame velocity: forward, leftward and yaw rate."""

    stamp_s: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float

    @property
    def speed_mps(self) -> float:
        """Planar speed of the body (m/s)."""
        return float(np.hypot(self.vx_mps, self.vy_mps))


@dataclass(frozen=True)
class Path:
    """A reference path: points (N, 2) in metres in `frame`, with a speed reference."""

    stamp_s: float
    points_m: npt.NDArray[np.float64]
    speed_mps: float
    frame: str = "local"
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "points_m", _frozen_array(self.points_m, np.float64, (2,)))


# --- point clouds ----------------------------------------------------------------------------

#: One LiDAR return in the `base` frame. `time_offset_s` is relative to the batch stamp;
#: `return_type` is 0 strongest, 1 last, 2 second strongest (dual return).
POINT_DTYPE = np.dtype(
    [
        ("x_m", np.float32),
        ("y_m", np.float32),
        ("z_m", np.float32),
        ("intensity", np.uint8),
        ("ring", np.uint8),
        ("azimuth_rad", np.float32),
        ("time_offset_s", np.float32),
        ("return_type", np.uint8),
    ]
)


@dataclass(frozen=True)
class PointBatch:
    """Points of one LiDAR packet or one assembled rotation, as a `POINT_DTYPE` array."""

    stamp_s: float
    points: npt.NDArray[np.void]
    frame: str = "base"
    sequence: int = 0

    def __post_init__(self) -> None:
        points = np.asarray(self.points)
        if points.dtype != POINT_DTYPE:
            raise ValueError(f"PointBatch.points must have POINT_DTYPE, got {points.dtype}")
        if points.flags.writeable:
            points = points.copy()
            points.setflags(write=False)
        object.__setattr__(self, "points", points)

    def __len__(self) -> int:
        return int(self.points.shape[0])


# --- perception ------------------------------------------------------------------------------


class ObjectClass(enum.Enum):
    """What a track or detection is believed to be."""

    UNKNOWN = "unknown"
    PERSON = "person"
    COW = "cow"
    SHEEP = "sheep"
    HORSE = "horse"


@dataclass(frozen=True)
class Track:
    """One tracked object in the `local` frame.

    `covariance` is the 6×6 state covariance over (x, y, z, vx, vy, vz) (m², m²/s, m²/s²),
    `age_s` the time since the track started, `coast_s` the time since a cluster last updated
    it (0: this rotation), `class_scores_ratio` the belief per `perception.fusion`'s class
    order (`perception.tracking.CLASS_ORDER`), empty where none is kept.
    """

    track_id: int
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    size_m: tuple[float, float, float]
    confidence_ratio: float
    object_class: ObjectClass = ObjectClass.UNKNOWN
    covariance: npt.NDArray[np.float64] = field(
        default_factory=lambda: _frozen_array(np.eye(6), np.float64, (6, 6))
    )
    age_s: float = 0.0
    coast_s: float = 0.0
    class_scores_ratio: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "covariance", _frozen_array(self.covariance, np.float64, (6, 6)))


@dataclass(frozen=True)
class Tracks:
    """Every live track at one instant."""

    stamp_s: float
    tracks: tuple[Track, ...]
    frame: str = "local"


@dataclass(frozen=True)
class Detection:
    """A 2D detection: pixel box (left, top, width, height), class and score."""

    box_px: tuple[float, float, float, float]
    object_class: ObjectClass
    score_ratio: float


@dataclass(frozen=True)
class Detections:
    """Every detection in one camera frame."""

    stamp_s: float
    detections: tuple[Detection, ...]
    frame_sequence: int = 0


# --- actuation -------------------------------------------------------------------------------

MODULE_NAMES: tuple[str, ...] = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class ModuleCommand:
    """Command for one steerable wheel module: steering angle and wheel ground speed."""

    steer_angle_rad: float
    wheel_speed_mps: float
    enable: bool = True


@dataclass(frozen=True)
class WheelCommand:
    """Commands for the four modules, in `MODULE_NAMES` order. `source` names who made it."""

    stamp_s: float
    modules: tuple[ModuleCommand, ModuleCommand, ModuleCommand, ModuleCommand]
    source: str = ""

    @staticmethod
    def stopped(
        stamp_s: float,
        steer_angles_rad: tuple[float, float, float, float] = (0.0,) * 4,
        source: str = "stop",
    ) -> WheelCommand:
        """Zero wheel speed, steering held where it is (turning a wheel is motion too)."""
        modules = tuple(ModuleCommand(angle, 0.0) for angle in steer_angles_rad)
        return WheelCommand(stamp_s, modules, source)  # type: ignore[arg-type]

    @property
    def max_wheel_speed_mps(self) -> float:
        """Largest wheel speed magnitude of the four modules (m/s)."""
        return max(abs(m.wheel_speed_mps) for m in self.modules)

    def steer_angles_rad(self) -> tuple[float, float, float, float]:
        """The four steering angles (rad)."""
        return tuple(m.steer_angle_rad for m in self.modules)  # type: ignore[return-value]


@dataclass(frozen=True)
class ModuleStatus:
    """Measured state of one wheel module."""

    steer_angle_rad: float
    wheel_speed_mps: float
    motor_current_a: float
    bus_voltage_v: float
    temperature_c: float
    fault_bits: int = 0


@dataclass(frozen=True)
class WheelStatus:
    """Status of the four modules, in `MODULE_NAMES` order."""

    stamp_s: float
    modules: tuple[ModuleStatus, ...]


@dataclass(frozen=True)
class Battery:
    """Battery management unit report."""

    stamp_s: float
    voltage_v: float
    current_a: float
    state_of_charge_ratio: float
    temperature_c: float


# --- mission and safety ----------------------------------------------------------------------


@dataclass(frozen=True)
class Waypoint:
    """A mission waypoint in WGS-84 with its acceptance radius and action."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    acceptance_radius_m: float
    weed: bool = False


@dataclass(frozen=True)
class Mission:
    """An uploaded mission: ordered waypoints."""

    stamp_s: float
    waypoints: tuple[Waypoint, ...]
    mission_id: int = 0


class PlanStatus(enum.Enum):
    """How a mission plan request ended."""

    OK = "ok"
    REFUSED = "refused"
    """The mission cannot be done as asked: the battery, a waypoint the robot cannot stand on
    or reach; the operator must change it."""
    FAILED = "failed"
    """The planner itself failed (an exception): a fault, retried."""


@dataclass(frozen=True)
class PlannedLeg:
    """One leg of a mission plan: the reference path (N, 2) in `local` to mission item
    `to_index` (N ≥ 1: a leg to a waypoint where the previous one already is has one point)."""

    to_index: int
    points_m: npt.NDArray[np.float64]
    length_m: float
    energy_j: float
    time_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "points_m", _frozen_array(self.points_m, np.float64, (2,)))


@dataclass(frozen=True)
class MissionPlan:
    """The long-term planner's answer to one request (`swagbot_hw/mission_planner.py`).

    `order` lists mission item indices in visit order (the legs' `to_index`); the totals
    and `battery` (one line with the numbers) hold for OK and for a battery refusal."""

    stamp_s: float
    request_id: int
    mission_stamp_s: float
    status: PlanStatus
    reason: str = ""
    order: tuple[int, ...] = ()
    legs: tuple[PlannedLeg, ...] = ()
    start_xy_yaw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    length_m: float = 0.0
    energy_j: float = 0.0
    time_s: float = 0.0
    battery: str = ""
    elapsed_s: float = 0.0
    notes: tuple[str, ...] = ()

    def route_points_m(self) -> npt.NDArray[np.float64]:
        """Every leg's points joined (M, 2), the junctions once."""
        if not self.legs:
            return np.zeros((0, 2))
        parts = [self.legs[0].points_m] + [leg.points_m[1:] for leg in self.legs[1:]]
        return np.vstack(parts)


@dataclass(frozen=True)
class StopReason:
    """Why motion is stopped: which source tripped, and a human-readable reason."""

    source: str
    reason: str
    since_s: float


@dataclass(frozen=True)
class SafetyState:
    """The stop latch and the gate as the safety thread last saw them."""

    stamp_s: float
    stopped: bool
    reasons: tuple[StopReason, ...] = ()
    gate_note: str = ""
