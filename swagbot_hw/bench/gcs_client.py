"""The bench's built-in ground station: a pymavlink GCS over UDP on 127.0.0.1.

As a plant emulator (`name`, `start()`, `stop()`, `report()`) it binds a free port, points
the controller's link at it (`mavlink.connection = "udpout:127.0.0.1:PORT"` through the plant's
override), and from its own thread: waits for the robot's heartbeat, uploads the scenario's
mission (up to 3 attempts when a lossy link defeats one), arms, starts it (MISSION_START),
then keeps sending its 1 Hz GCS heartbeat until it is stopped. `--no-gcs` leaves it out, so
an external GCS can use the bench config's port.

It is also the GCS the link's tests drive, synchronously (`connect`, `upload`, `download`,
`command`, `params`, …): everything it does runs on the calling thread, and its heartbeat
goes out while it waits for an answer.

It uses pymavlink's own parser and signing (not the link's codec), so the two sides of a test
are independent implementations. With `record_path` it writes a tlog of every packet sent
and received (`mavlink.tlog` under `--record DIR`), readable by
`pymavlink.mavutil.mavlink_connection(path)` and MAVProxy.

Its report section `mavlink.gcs` holds what this side measured: packets in and out, packets it
dropped (bad signature, unparseable), the mission transfers with their durations and resends,
and the answers to arm and start.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.mavlink_mission import MissionItem
from drivers.mavlink_signing import read_key_file, timestamp_from_wall
from swagbot_hw.messages import Mission

if TYPE_CHECKING:
    from swagbot_hw.bench.plant import Plant

log = logging.getLogger(__name__)

#: Longest the bench GCS waits for the robot's STANDBY heartbeat before it arms, s.
READY_TIMEOUT_S = 10.0
#: How long and how often the built-in GCS asks again for a mission start the robot denied.
START_TIMEOUT_S = 60.0
START_RETRY_S = 1.0

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER, what QGroundControl uses
#: Whole-upload attempts of the emulator thread, and the results worth another attempt.
UPLOAD_ATTEMPTS = 3
TRANSIENT_RESULTS = frozenset({"timeout", "MAV_MISSION_OPERATION_CANCELLED"})


@dataclass
class Transfer:
    """One mission transfer as this GCS saw it."""

    kind: str
    items: int
    ok: bool = False
    result: str = ""
    duration_s: float = 0.0
    resends: int = 0

    def as_report(self) -> dict[str, Any]:
        """JSON-able figures."""
        return {
            "kind": self.kind,
            "items": self.items,
            "ok": self.ok,
            "result": self.result,
            "duration_s": round(self.duration_s, 4),
            "resends": self.resends,
        }


def mission_items(mission: Mission) -> list[MissionItem]:
    """A mission as the items the GCS uploads: each waypoint a NAV_WAYPOINT (param2: its
    acceptance radius), a weeding waypoint followed by DO_SET_ACTUATOR(1)."""
    items: list[MissionItem] = []
    for waypoint in mission.waypoints:
        items.append(
            MissionItem(
                len(items),
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                0.0,
                waypoint.acceptance_radius_m,
                0.0,
                math.nan,
                round(waypoint.latitude_deg * 1e7),
                round(waypoint.longitude_deg * 1e7),
                waypoint.altitude_m,
            )
        )
        if waypoint.weed:
            items.append(
                MissionItem(
                    len(items),
                    mavlink.MAV_FRAME_MISSION,
                    mavlink.MAV_CMD_DO_SET_ACTUATOR,
                    1.0,
                    math.nan,
                    math.nan,
                    math.nan,
                    2**31 - 1,
                    2**31 - 1,
                    0.0,
                )
            )
    return items


def add_bench_gcs(
    plant: Plant,
    mission: Mission | None = None,
    record_dir: str | Path | None = None,
    *,
    start_mission: bool = True,
) -> GcsClient:
    """Add the built-in GCS to the plant (call it from a scenario's setup unless `--no-gcs`).
    With `start_mission` False it uploads and arms but leaves the robot in HOLD.

    It signs with `mavlink.key_file` when the config names one, and records
    `RECORD_DIR/mavlink.tlog` when `record_dir` is given.

    Raises:
        DriverInitError: the configured key file is unusable.
    """
    settings = getattr(plant.config, "mavlink", None)
    key = None
    target = (1, 1)
    system_id = GCS_SYSTEM_ID
    if settings is not None:
        if settings.key_file:
            key = read_key_file(settings.key_file)
        target = (settings.system_id, settings.component_id)
        if settings.gcs_system_ids:
            system_id = settings.gcs_system_ids[0]
    gcs = GcsClient(
        mission=mission,
        key=key,
        record_path=Path(record_dir) / "mavlink.tlog" if record_dir is not None else None,
        override=plant.override,
        system_id=system_id,
        target_system=target[0],
        target_component=target[1],
        start_mission=start_mission,
    )
    plant.add_emulator(gcs)
    return gcs


@dataclass
class _Counts:
    packets_in: int = 0
    packets_out: int = 0
    dropped: int = 0
    vehicle_heartbeats: int = 0
    statustexts: deque[str] = field(default_factory=lambda: deque(maxlen=20))


class GcsClient:
    """A ground station on 127.0.0.1 (see the module docstring).

    Args:
        vehicle: the robot's udpin address; None to wait for the robot to send to us (the
            bench: `start()` overrides the controller's connection to reach us).
        mission: what the emulator thread uploads and starts (None: heartbeats only).
        start_mission: False: upload and arm, but do not start the mission.
        key: the signing key, or None for an unsigned link.
        record_path: where to write the tlog (None: no recording).
        override: the plant's `override` (bench emulator mode).
        timeout_s / retries: this side's mission and command timeouts and retries.
    """

    name = "mavlink"

    def __init__(
        self,
        *,
        vehicle: tuple[str, int] | None = None,
        mission: Mission | None = None,
        key: bytes | None = None,
        record_path: str | Path | None = None,
        override: Callable[[str, Any], None] | None = None,
        system_id: int = GCS_SYSTEM_ID,
        component_id: int = GCS_COMPONENT_ID,
        target_system: int = 1,
        target_component: int = 1,
        heartbeat_period_s: float = 1.0,
        timeout_s: float = 1.5,
        retries: int = 5,
        clock: Callable[[], float] = time.monotonic,
        start_mission: bool = True,
    ) -> None:
        self.vehicle = vehicle
        self.mission = mission
        self.start_mission = start_mission
        #: Called with MISSION_CURRENT's seq (the bench's truth follows the robot's order).
        self.on_mission_current: Callable[[int], None] | None = None
        self.record_path = Path(record_path) if record_path else None
        self.override = override
        self.target = (target_system, target_component)
        self.heartbeat_period_s = heartbeat_period_s
        self.heartbeats_enabled = True
        self.timeout_s = timeout_s
        self.retries = retries
        self._clock = clock
        self.mav = mavlink.MAVLink(None, system_id, component_id)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = timestamp_from_wall(time.time())
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind(("127.0.0.1", 0))
        self._socket.setblocking(False)
        self._inbox: deque[Any] = deque(maxlen=20000)
        self._next_heartbeat_s = -math.inf
        self._tlog: BinaryIO | None = None
        self._tlog_lock = threading.Lock()
        self._counts = _Counts()
        self.transfers: list[Transfer] = []
        self.answers: dict[str, str] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error = ""

    @property
    def port(self) -> int:
        """The UDP port this GCS listens on."""
        return int(self._socket.getsockname()[1])

    # --- emulator interface --------------------------------------------------------------

    def start(self) -> None:
        """Open the tlog, point the controller at us, start the GCS thread."""
        if self.record_path is not None:
            self.record_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = self.record_path.open("wb")
        if self.override is not None:
            self.override("mavlink.connection", f"udpout:127.0.0.1:{self.port}")
        self._thread = threading.Thread(target=self._run, name="bench-gcs", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread, close the socket and the tlog (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.close()

    def close(self) -> None:
        """Close the socket and the tlog (idempotent)."""
        self._socket.close()
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def report(self) -> dict[str, Any]:
        """The `mavlink` report section: this GCS's own figures."""
        counts = self._counts
        section: dict[str, Any] = {
            "gcs": {
                "packets_in": counts.packets_in,
                "packets_out": counts.packets_out,
                "dropped": counts.dropped,
                "vehicle_heartbeats": counts.vehicle_heartbeats,
                "mission_transfers": [t.as_report() for t in self.transfers],
                "answers": dict(self.answers),
                "statustexts": list(counts.statustexts),
            }
        }
        if self.error:
            section["gcs"]["error"] = self.error
        if self.record_path is not None:
            section["gcs"]["tlog"] = str(self.record_path)
        return section

    vehicle_state: int = -1

    @property
    def muted(self) -> bool:
        """True while the GCS sends no heartbeats (fault `gcs_loss`)."""
        return not self.heartbeats_enabled

    @muted.setter
    def muted(self, value: bool) -> None:
        self.heartbeats_enabled = not value

    def _run(self) -> None:
        try:
            if self.connect(timeout_s=30.0) is None:
                self.error = "no heartbeat from the robot within 30 s"
                log.error("bench GCS: %s", self.error)
                return
            if self.mission is not None and self.mission.waypoints:
                items = mission_items(self.mission)
                transfer = self.upload(items)
                for _ in range(UPLOAD_ATTEMPTS - 1):
                    # A lossy link may defeat one attempt's retries; a bad item would not
                    # get better by trying again.
                    if transfer.ok or transfer.result not in TRANSIENT_RESULTS:
                        break
                    transfer = self.upload(items)
                if transfer.ok:
                    # As an operator would: arm once the robot says it is ready (STANDBY).
                    deadline_s = time.monotonic() + READY_TIMEOUT_S
                    while (
                        self.vehicle_state != mavlink.MAV_STATE_STANDBY
                        and time.monotonic() < deadline_s
                        and not self._stop.is_set()
                    ):
                        self.pump(0.1)  # heartbeats go on while we wait, as a GCS's do
                    self.answers["arm"] = self._until_accepted(
                        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1
                    )
                    if self.start_mission:
                        self.answers["start"] = self._start_mission()
                    log.info(
                        "bench GCS: arm %s, start %s",
                        self.answers["arm"],
                        self.answers.get("start", "not asked"),
                    )
            while not self._stop.is_set():
                self.pump(0.1)
        except OSError as error:
            if not self._stop.is_set():
                self.error = f"socket error: {error}"
                log.error("bench GCS: %s", self.error)

    def _start_mission(self) -> str:
        return self._until_accepted(mavlink.MAV_CMD_MISSION_START, 0, 0)

    def _until_accepted(self, command: int, *params: float) -> str:
        # As an operator would: a command denied or unanswered because the robot is not
        # ready yet (no position in its first seconds, someone in front of it, a loaded
        # machine slow to answer) is asked again, every START_RETRY_S for up to
        # START_TIMEOUT_S.
        deadline_s = time.monotonic() + START_TIMEOUT_S
        while True:
            answer = self.result_name(self.command(command, *params))
            if answer == "MAV_RESULT_ACCEPTED" or time.monotonic() >= deadline_s:
                return answer
            self.pump(START_RETRY_S)
            if self._stop.is_set():
                return answer

    # --- the wire ------------------------------------------------------------------------

    def send(self, message: Any) -> None:
        """Send one message to the robot (dropped until its address is known)."""
        if self.vehicle is None:
            return
        packet = bytes(message.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self._socket.sendto(packet, self.vehicle)
        self._counts.packets_out += 1
        self._record(packet)

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (a replayed or malformed packet, in tests)."""
        if self.vehicle is not None:
            self._socket.sendto(data, self.vehicle)

    def _record(self, packet: bytes) -> None:
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + packet)

    def pump(self, duration_s: float) -> None:
        """Receive for `duration_s`, sending our heartbeat when it is due."""
        deadline = self._clock() + duration_s
        while (remaining := deadline - self._clock()) > 0:
            self._wait(remaining)

    def _wait(self, timeout_s: float) -> None:
        """Receive until something arrives or `timeout_s` passes; heartbeat when due."""
        deadline = self._clock() + timeout_s
        while True:
            now = self._clock()
            if self.heartbeats_enabled and now >= self._next_heartbeat_s:
                self.send(
                    self.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                    )
                )
                self._next_heartbeat_s = now + self.heartbeat_period_s
            remaining = deadline - now
            if remaining <= 0:
                return
            wait = min(remaining, max(0.0, self._next_heartbeat_s - now))
            readable, _, _ = select.select([self._socket], [], [], wait)
            if readable:
                self._receive()
                return

    def _receive(self) -> None:
        while True:
            try:
                data, address = self._socket.recvfrom(65535)
            except BlockingIOError:
                return
            except ConnectionRefusedError:
                continue
            if self.vehicle is None:
                self.vehicle = address
                self._next_heartbeat_s = -math.inf  # introduce ourselves at once
            messages = self.mav.parse_buffer(data) or []
            self.mav.buf = bytearray()  # one datagram, one parse: no leftovers
            self.mav.buf_index = 0
            for message in messages:
                if message.get_type() == "BAD_DATA":
                    self._counts.dropped += 1
                    continue
                self._counts.packets_in += 1
                self._record(bytes(message.get_msgbuf()))
                if message.get_type() == "HEARTBEAT":
                    self._counts.vehicle_heartbeats += 1
                    self.vehicle_state = int(message.system_status)
                if message.get_type() == "STATUSTEXT":
                    self._counts.statustexts.append(message.text)
                if message.get_type() == "MISSION_CURRENT" and self.on_mission_current:
                    self.on_mission_current(int(message.seq))
                self._inbox.append(message)

    def recv(
        self,
        types: str | Sequence[str],
        timeout_s: float,
        where: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The first received message of `types` (and matching `where`), waiting up to
        `timeout_s`; None on timeout. Other messages stay in the inbox."""
        wanted = {types} if isinstance(types, str) else set(types)
        deadline = self._clock() + timeout_s
        while True:
            for message in list(self._inbox):
                if message.get_type() in wanted and (where is None or where(message)):
                    self._inbox.remove(message)
                    return message
            remaining = deadline - self._clock()
            if remaining <= 0:
                return None
            self._wait(remaining)

    def drain(self) -> list[Any]:
        """Everything received so far (the inbox is emptied)."""
        messages = list(self._inbox)
        self._inbox.clear()
        return messages

    def connect(self, timeout_s: float = 5.0) -> Any:
        """Wait for the robot's HEARTBEAT (sending ours meanwhile)."""
        return self.recv("HEARTBEAT", timeout_s, lambda m: m.type != mavlink.MAV_TYPE_GCS)

    # --- services ------------------------------------------------------------------------

    @staticmethod
    def result_name(result: int | None) -> str:
        """MAV_RESULT name, or "no answer"."""
        if result is None:
            return "no answer"
        entry = mavlink.enums["MAV_RESULT"].get(result)
        return entry.name if entry else str(result)

    def command(self, command: int, *params: float) -> int | None:
        """COMMAND_LONG with retries; the COMMAND_ACK result, or None without an answer."""
        values = [*params, *([0.0] * (7 - len(params)))]
        for confirmation in range(self.retries + 1):
            self.send(self.mav.command_long_encode(*self.target, command, confirmation, *values))
            ack = self.recv("COMMAND_ACK", self.timeout_s, lambda m: m.command == command)
            if ack is not None:
                return int(ack.result)
        return None

    def upload(self, items: Sequence[MissionItem]) -> Transfer:
        """Upload a mission (this side resends COUNT or the last item on its timeout)."""
        transfer = Transfer("upload", len(items))
        started = self._clock()
        count = self.mav.mission_count_encode(
            *self.target, len(items), mavlink.MAV_MISSION_TYPE_MISSION
        )
        last = count
        self.send(count)
        retries = self.retries
        while True:
            message = self.recv(
                ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], self.timeout_s
            )
            if message is None:
                if retries == 0:
                    transfer.result = "timeout"
                    break
                retries -= 1
                transfer.resends += 1
                self.send(last)
                continue
            if message.get_type() == "MISSION_ACK":
                transfer.ok = message.type == mavlink.MAV_MISSION_ACCEPTED
                transfer.result = mavlink.enums["MAV_MISSION_RESULT"][message.type].name
                break
            if not 0 <= message.seq < len(items):
                continue
            retries = self.retries
            last = self._item_message(items[message.seq])
            self.send(last)
        transfer.duration_s = self._clock() - started
        self.transfers.append(transfer)
        return transfer

    def _item_message(self, item: MissionItem) -> Any:
        return self.mav.mission_item_int_encode(
            *self.target,
            item.seq,
            item.frame,
            item.command,
            0,
            item.autocontinue,
            item.param1,
            item.param2,
            item.param3,
            item.param4,
            item.x,
            item.y,
            item.z,
            mavlink.MAV_MISSION_TYPE_MISSION,
        )

    def download(self) -> list[MissionItem] | None:
        """Download the mission; None when the robot stops answering."""
        transfer = Transfer("download", 0)
        started = self._clock()
        count = None
        for _ in range(self.retries + 1):
            self.send(
                self.mav.mission_request_list_encode(*self.target, mavlink.MAV_MISSION_TYPE_MISSION)
            )
            count = self.recv("MISSION_COUNT", self.timeout_s)
            if count is not None:
                break
            transfer.resends += 1
        if count is None:
            transfer.result = "no MISSION_COUNT"
            self.transfers.append(transfer)
            return None
        transfer.items = count.count
        items: list[MissionItem] = []
        for seq in range(count.count):
            received = self._request_item(seq, transfer)
            if received is None:
                transfer.result = f"no item {seq}"
                self.transfers.append(transfer)
                return None
            items.append(
                MissionItem(
                    received.seq,
                    received.frame,
                    received.command,
                    received.param1,
                    received.param2,
                    received.param3,
                    received.param4,
                    received.x,
                    received.y,
                    received.z,
                    received.autocontinue,
                )
            )
        self.send(
            self.mav.mission_ack_encode(
                *self.target, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION
            )
        )
        transfer.ok, transfer.result = True, "MAV_MISSION_ACCEPTED"
        transfer.duration_s = self._clock() - started
        self.transfers.append(transfer)
        return items

    def _request_item(self, seq: int, transfer: Transfer) -> Any:
        for _ in range(self.retries + 1):
            self.send(
                self.mav.mission_request_int_encode(
                    *self.target, seq, mavlink.MAV_MISSION_TYPE_MISSION
                )
            )
            received = self.recv("MISSION_ITEM_INT", self.timeout_s, lambda m: m.seq == seq)
            if received is not None:
                return received
            transfer.resends += 1
        return None

    def params(self, timeout_s: float = 2.0) -> dict[str, Any]:
        """PARAM_REQUEST_LIST: every PARAM_VALUE by id (stops when param_count were seen)."""
        self.send(self.mav.param_request_list_encode(*self.target))
        values: dict[str, Any] = {}
        while True:
            message = self.recv("PARAM_VALUE", timeout_s)
            if message is None:
                return values
            values[message.param_id] = message
            if len(values) >= message.param_count:
                return values

    def set_param(self, param_id: str, value: float, param_type: int) -> Any:
        """PARAM_SET; the PARAM_VALUE answering it (None without an answer)."""
        self.send(self.mav.param_set_encode(*self.target, param_id.encode(), value, param_type))
        return self.recv("PARAM_VALUE", self.timeout_s, lambda m: m.param_id == param_id)
