"""What the ground-station link knows about the vehicle: modes, their requirements as data,
the samples the link reads, the requests it makes, and the MAVLink system status.

Like ArduPilot Rover's `Mode::requires_position()`, each mode and each action lists what it
requires (`MODE_REQUIREMENTS`, `ACTION_REQUIREMENTS`); `unmet_requirement` checks them against
one `RequirementContext` and returns the first one that fails, with the reason the GCS is told
(COMMAND_ACK DENIED + STATUSTEXT). Custom mode numbers are ArduPilot Rover's, so MAVProxy and
pymavlink name our modes without extra tables.

`SimpleVehicle` is the smallest vehicle state that satisfies the link's callbacks (mode,
armed, mission progress); the controller can hold one until its own mode manager exists, and
the tests drive the link with it.

Pure: no sockets, no threads (one lock in `SimpleVehicle`).
"""

from __future__ import annotations

import enum
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swagbot_hw.messages import Mission, SafetyState

if TYPE_CHECKING:
    from swagbot_hw.runtime.health import HealthSnapshot


class Mode(enum.Enum):
    """Driving modes. The value is the name the controller and the GCS use."""

    HOLD = "HOLD"
    AUTO = "AUTO"
    MANUAL = "MANUAL"
    RETURN = "RETURN"

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode (ArduPilot Rover's numbers)."""
        return CUSTOM_MODES[self]

    @staticmethod
    def from_custom_mode(number: int) -> Mode | None:
        """The mode with this custom_mode number, or None."""
        for mode, value in CUSTOM_MODES.items():
            if value == number:
                return mode
        return None


#: HEARTBEAT custom_mode per mode: ArduPilot Rover's MANUAL 0, HOLD 4, AUTO 10, RTL 11.
CUSTOM_MODES: dict[Mode, int] = {Mode.MANUAL: 0, Mode.HOLD: 4, Mode.AUTO: 10, Mode.RETURN: 11}


class Requirement(enum.Enum):
    """Something a mode or an action needs. The value completes "… denied: no …"."""

    GCS = "GCS heartbeat"
    ARMED = "arming (the robot is disarmed)"
    DISARMED_MODE_HOLD = "HOLD mode (arm in HOLD)"
    POSITION = "position fix"
    MISSION = "mission"
    NO_SAFETY_STOP = "safety stop"
    HEALTHY = "healthy critical item"


#: What each mode requires before it may be entered. HOLD requires nothing: it is always
#: available, as the safe state every failsafe falls back to.
MODE_REQUIREMENTS: dict[Mode, tuple[Requirement, ...]] = {
    Mode.HOLD: (),
    Mode.MANUAL: (Requirement.GCS, Requirement.ARMED, Requirement.NO_SAFETY_STOP),
    Mode.AUTO: (
        Requirement.GCS,
        Requirement.ARMED,
        Requirement.POSITION,
        Requirement.MISSION,
        Requirement.NO_SAFETY_STOP,
    ),
    Mode.RETURN: (
        Requirement.GCS,
        Requirement.ARMED,
        Requirement.POSITION,
        Requirement.MISSION,
        Requirement.NO_SAFETY_STOP,
    ),
}

#: What each action requires. Disarming and switching the weeder off require nothing.
ACTION_REQUIREMENTS: dict[str, tuple[Requirement, ...]] = {
    "arm": (
        Requirement.GCS,
        Requirement.DISARMED_MODE_HOLD,
        Requirement.HEALTHY,
        Requirement.NO_SAFETY_STOP,
    ),
    "disarm": (),
    "weeder_on": (Requirement.GCS, Requirement.ARMED, Requirement.NO_SAFETY_STOP),
    "weeder_off": (),
}


# --- samples the link reads ------------------------------------------------------------------


@dataclass(frozen=True)
class GlobalPosition:
    """Where the robot is in WGS-84, how it moves and how it is oriented.

    Velocities are east/north/up; roll, pitch and yaw are those of `messages.Pose` (ENU: yaw 0
    facing east, counter-clockwise positive). The link converts to MAVLink's NED.
    `fix_type` is MAVLink's GPS_FIX_TYPE (3: 3D fix, 5: RTK float, 6: RTK fixed).
    """

    stamp_s: float
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity_east_mps: float = 0.0
    velocity_north_mps: float = 0.0
    velocity_up_mps: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    fix_type: int = 3
    satellites_count: int = 255
    horizontal_accuracy_m: float = math.nan
    vertical_accuracy_m: float = math.nan

    @property
    def ground_speed_mps(self) -> float:
        """Horizontal speed (m/s)."""
        return math.hypot(self.velocity_east_mps, self.velocity_north_mps)

    @property
    def heading_rad(self) -> float:
        """Compass heading: 0 north, clockwise positive, in [0, 2π) (rad)."""
        return (math.pi / 2.0 - self.yaw_rad) % (2.0 * math.pi)


@dataclass(frozen=True)
class NavigationStatus:
    """The path tracker's view of the current leg, for NAV_CONTROLLER_OUTPUT."""

    stamp_s: float
    target_bearing_deg: float
    nav_bearing_deg: float
    waypoint_distance_m: float
    cross_track_error_m: float


@dataclass(frozen=True)
class VehicleStatus:
    """Mode, arming and mission progress as the controller holds them.

    `current_waypoint` is the index into the mission's waypoints the robot is heading for
    (None: not started); `mission_complete` is True once the last waypoint was reached.
    """

    mode: Mode = Mode.HOLD
    armed: bool = False
    current_waypoint: int | None = None
    mission_complete: bool = False


# --- requests the link makes -----------------------------------------------------------------


@dataclass(frozen=True)
class Decision:
    """The answer to a request: accepted, or denied with a reason for the GCS."""

    ok: bool
    reason: str = ""

    @staticmethod
    def accept() -> Decision:
        """An accepted request."""
        return Decision(True)

    @staticmethod
    def deny(reason: str) -> Decision:
        """A denied request; `reason` is shown to the operator."""
        return Decision(False, reason)


@dataclass(frozen=True)
class ModeRequest:
    """A request to enter `mode`. `start_waypoint` (AUTO only) is where the mission starts:
    an index into the waypoints, or None to continue from the current one. `source` says who
    asked ("GCS 255/190", "GCS failsafe")."""

    mode: Mode
    source: str
    start_waypoint: int | None = None


@dataclass(frozen=True)
class ArmRequest:
    """A request to arm (`arm=True`) or disarm."""

    arm: bool
    source: str


@dataclass(frozen=True)
class ManualInput:
    """One MANUAL_CONTROL sample, normalised to [-1, 1]; axes the GCS marks invalid are 0.

    `forward_ratio` is MAVLink's x (pitch stick), `lateral_ratio` y (roll stick, right
    positive), `yaw_ratio` r (clockwise positive). The controller must treat a sample older than
    its own timeout as zero input, and pass the result through the command gate.
    """

    stamp_s: float
    forward_ratio: float
    lateral_ratio: float
    yaw_ratio: float
    buttons: int
    source: str


# --- requirement checks ----------------------------------------------------------------------


@dataclass(frozen=True)
class RequirementContext:
    """Everything requirements are checked against, gathered at one instant."""

    now_s: float
    vehicle: VehicleStatus
    gcs_fresh: bool
    position: GlobalPosition | None
    position_timeout_s: float
    mission: Mission
    safety: SafetyState | None
    health: HealthSnapshot | None
    waived: frozenset[Requirement] = field(default_factory=frozenset)


def _reason(requirement: Requirement, context: RequirementContext) -> str | None:
    """None when `requirement` holds, else why not."""
    if requirement is Requirement.GCS:
        return None if context.gcs_fresh else "no GCS heartbeat"
    if requirement is Requirement.ARMED:
        return None if context.vehicle.armed else "disarmed"
    if requirement is Requirement.DISARMED_MODE_HOLD:
        if context.vehicle.mode is not Mode.HOLD:
            return f"in {context.vehicle.mode.value}: arm in HOLD"
        return None
    if requirement is Requirement.POSITION:
        position = context.position
        if position is None:
            return "no position"
        age_s = context.now_s - position.stamp_s
        if age_s > context.position_timeout_s:
            return f"position {age_s:.1f} s old"
        if position.fix_type < mavlink.GPS_FIX_TYPE_3D_FIX:
            return f"no 3D fix (fix type {position.fix_type})"
        return None
    if requirement is Requirement.MISSION:
        return None if context.mission.waypoints else "no mission"
    if requirement is Requirement.NO_SAFETY_STOP:
        safety = context.safety
        if safety is None:
            return "safety state unknown"
        if safety.stopped:
            names = ", ".join(f"{r.source}: {r.reason}" for r in safety.reasons) or "stop latched"
            return f"safety stop ({names})"
        return None
    if requirement is Requirement.HEALTHY:
        health = context.health
        if health is None:
            return "health unknown"
        failures = health.failures()
        if failures:
            return f"unhealthy: {failures[0].name}: {failures[0].detail}"
        return None
    raise AssertionError(f"unhandled requirement {requirement}")


def unmet_requirement(
    requirements: tuple[Requirement, ...], context: RequirementContext
) -> tuple[Requirement, str] | None:
    """The first requirement that does not hold (skipping waived ones), with its reason."""
    for requirement in requirements:
        if requirement in context.waived:
            continue
        reason = _reason(requirement, context)
        if reason is not None:
            return requirement, reason
    return None


# --- MAVLink identity ------------------------------------------------------------------------


def base_mode_flags(status: VehicleStatus) -> int:
    """HEARTBEAT base_mode: custom modes, armed, and what drives the robot."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if status.armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if status.mode in (Mode.AUTO, Mode.RETURN):
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if status.mode is Mode.MANUAL:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    return flags


def system_status(
    status: VehicleStatus,
    health: HealthSnapshot | None,
    safety: SafetyState | None,
    gcs_failsafe: bool,
    now_s: float,
    health_timeout_s: float,
) -> int:
    """HEARTBEAT system_status from what the controller knows about itself.

    BOOT until the first health snapshot; EMERGENCY while a critical health item fails or the
    snapshot is older than `health_timeout_s` (the robot cannot vouch for its own control);
    CRITICAL while the stop latch is set or the GCS failsafe is active (in a failsafe, still in
    control); otherwise ACTIVE when armed, STANDBY when disarmed.
    """
    if health is None:
        return int(mavlink.MAV_STATE_BOOT)
    if not health.critical_ok or now_s - health.stamp_s > health_timeout_s:
        return int(mavlink.MAV_STATE_EMERGENCY)
    if gcs_failsafe or safety is None or safety.stopped:
        return int(mavlink.MAV_STATE_CRITICAL)
    return int(mavlink.MAV_STATE_ACTIVE if status.armed else mavlink.MAV_STATE_STANDBY)


# --- the smallest vehicle state --------------------------------------------------------------


class SimpleVehicle:
    """Thread-safe mode, arming and mission progress that obeys the link's requests.

    The link has checked the requirements before it asks; this class adds the rules that
    belong to the state itself: disarming returns to HOLD, a new mission stops an active one
    (HOLD, progress reset: a mission never resumes without a new start command).

    The mission is flown in its *sequence*: the uploaded order, or the order the long-term
    planner chose (`set_sequence`). AUTO begins at the sequence's first item, and so does a
    start at item 0 (a GCS's "start mission"); a start at item N > 0 (MAV_CMD_MISSION_START,
    MISSION_SET_CURRENT) continues from N in the sequence, so the items before N in the
    sequence are skipped, as ArduPilot skips those before N. A sequence that arrives after
    AUTO began but before any waypoint was reached moves a start at item 0 to its first item.
    """

    def __init__(self, on_change: Callable[[VehicleStatus], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._status = VehicleStatus()
        self._waypoints = 0
        self._sequence: tuple[int, ...] = ()
        self._begun = False  # a waypoint of this mission was reached
        self._on_change = on_change

    def status(self) -> VehicleStatus:
        """The current status."""
        with self._lock:
            return self._status

    def _set(self, status: VehicleStatus) -> None:
        with self._lock:
            self._status = status
        if self._on_change is not None:
            self._on_change(status)

    def request_mode(self, request: ModeRequest) -> Decision:
        """Enter the mode; AUTO starts at `start_waypoint` or continues (from 0 if not begun)."""
        status = self.status()
        if request.mode is not Mode.HOLD and not status.armed:
            return Decision.deny("disarmed")
        current = status.current_waypoint
        complete = status.mission_complete
        if request.mode is Mode.AUTO:
            sequence = self.sequence()
            first = sequence[0] if sequence else 0
            if request.start_waypoint is not None:
                current, complete = request.start_waypoint or first, False
            elif current is None or complete:
                current, complete = first, False
        self._set(
            replace(status, mode=request.mode, current_waypoint=current, mission_complete=complete)
        )
        return Decision.accept()

    def request_arm(self, request: ArmRequest) -> Decision:
        """Arm or disarm; disarming also returns to HOLD."""
        status = self.status()
        if request.arm:
            self._set(replace(status, armed=True))
        else:
            self._set(replace(status, armed=False, mode=Mode.HOLD))
        return Decision.accept()

    def mission_changed(self, mission: Mission) -> None:
        """A new mission: progress restarts; an active mission stops in HOLD."""
        status = self.status()
        mode = Mode.HOLD if status.mode in (Mode.AUTO, Mode.RETURN) else status.mode
        with self._lock:
            self._waypoints = len(mission.waypoints)
            self._sequence = ()
            self._begun = False
        self._set(replace(status, mode=mode, current_waypoint=None, mission_complete=False))

    def sequence(self) -> tuple[int, ...]:
        """The order the mission's items are flown in."""
        with self._lock:
            return self._sequence or tuple(range(self._waypoints))

    def set_sequence(self, order: tuple[int, ...]) -> None:
        """Fly the current mission in `order` (a permutation of its items) from now on; a
        mission not yet begun starts at `order[0]`.

        Raises:
            ValueError: not a permutation of the mission's items.
        """
        with self._lock:
            if sorted(order) != list(range(self._waypoints)):
                raise ValueError(f"{order} is not an order of {self._waypoints} mission items")
            self._sequence = tuple(order)
            begun = self._begun
        status = self.status()
        if not begun and status.current_waypoint == 0 and order:
            self._set(replace(status, current_waypoint=order[0]))

    def waypoint_reached(self, index: int) -> None:
        """The controller reached waypoint `index`: head for the next one in the sequence, or
        finish in HOLD after the sequence's last."""
        status = self.status()
        sequence = self.sequence()
        with self._lock:
            self._begun = True
        position = sequence.index(index) if index in sequence else len(sequence) - 1
        if position + 1 >= len(sequence):
            self._set(
                replace(status, current_waypoint=index, mission_complete=True, mode=Mode.HOLD)
            )
        else:
            self._set(replace(status, current_waypoint=sequence[position + 1]))
