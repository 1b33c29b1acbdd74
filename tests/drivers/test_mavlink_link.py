"""The link back-to-back with a pymavlink ground station over UDP on 127.0.0.1.

The GCS is the bench's client (`swagbot_hw.bench.gcs_client`), which parses and signs with
pymavlink's own code, so neither side's bugs can hide the other's. The robot side is the real
`GcsLink` with its receive thread and a telemetry thread at 20 Hz; the controller is the
link's `SimpleVehicle`, and the world (position, safety state, health) is a few real samples
the test sets.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import select
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.mavlink_link import GcsLink, LinkCallbacks, LinkSources, start_tlog
from drivers.mavlink_mission import INT32_MAX, MissionItem
from drivers.mavlink_signing import key_from_passphrase, write_key_file
from drivers.mavlink_vehicle import Decision, GlobalPosition, Mode, SimpleVehicle
from swagbot_hw.bench.gcs_client import GcsClient, add_bench_gcs, mission_items
from swagbot_hw.bench.plant import Plant
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.config.mavlink import MavlinkSettings
from swagbot_hw.messages import Mission, SafetyState, StopReason, Waypoint
from swagbot_hw.runtime.driver_runner import SourceRunner
from swagbot_hw.runtime.health import HealthItem, HealthSnapshot

KEY = key_from_passphrase("bench")
TICK_HZ = 20.0
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED


@dataclass
class World:
    """What the controller would know: set by the test, stamped when read."""

    has_position: bool = True
    stopped: bool = False
    healthy: bool = True
    weeder_values: list[float] = field(default_factory=list)
    config_changes: list[str] = field(default_factory=list)

    def position(self) -> GlobalPosition | None:
        if not self.has_position:
            return None
        return GlobalPosition(time.monotonic(), 52.0, 5.0, 10.0, velocity_north_mps=0.5)

    def safety(self) -> SafetyState:
        reasons = (StopReason("failsafe", "obstacle 1.2 m ahead", 0.0),) if self.stopped else ()
        return SafetyState(time.monotonic(), self.stopped, reasons)

    def health(self) -> HealthSnapshot:
        item = HealthItem("loop:control", "loop", True, self.healthy, "running")
        return HealthSnapshot(time.monotonic(), (item,))

    def weeder(self, value: float) -> Decision:
        self.weeder_values.append(value)
        return Decision.accept()

    def config_changed(self, _config: SwagbotConfig, key: str) -> Decision:
        self.config_changes.append(key)
        return Decision.accept()


@dataclass
class Harness:
    link: GcsLink
    vehicle: SimpleVehicle
    world: World
    port: int
    missions: list[Mission]


@contextlib.contextmanager
def running(key_file: str = "", threads: bool = True, **overrides: Any) -> Iterator[Harness]:
    """A started link on a free port, with its receive and telemetry threads (or none)."""
    settings = MavlinkSettings(connection="udpin:127.0.0.1:0", key_file=key_file, **overrides)
    vehicle = SimpleVehicle()
    world = World()
    missions: list[Mission] = []

    def mission_changed(mission: Mission) -> None:
        missions.append(mission)
        vehicle.mission_changed(mission)

    link = GcsLink(
        settings,
        SwagbotConfig(),
        LinkSources(
            vehicle=vehicle.status,
            position=world.position,
            health=world.health,
            safety=world.safety,
        ),
        LinkCallbacks(
            mode_request=vehicle.request_mode,
            arm_request=vehicle.request_arm,
            mission_changed=mission_changed,
            weeder_request=world.weeder,
            config_changed=world.config_changed,
        ),
        telemetry_rate_hz=TICK_HZ,
    )
    link.open()
    transport = link.transport
    assert transport is not None
    port = transport.local_address[1]  # type: ignore[attr-defined]
    stop = threading.Event()

    def telemetry() -> None:
        while not stop.wait(1.0 / TICK_HZ):
            link.tick()

    workers = [
        threading.Thread(target=link.run, args=(stop,), name="mavlink-rx"),
        threading.Thread(target=telemetry, name="telemetry"),
    ]
    for worker in workers if threads else []:
        worker.start()
    try:
        yield Harness(link, vehicle, world, port, missions)
    finally:
        stop.set()
        for worker in workers if threads else []:
            worker.join(2.0)
        link.close()
    assert link.counters()["handler_errors"] == 0


def client(port: int, **kwargs: Any) -> GcsClient:
    kwargs.setdefault("heartbeat_period_s", 0.2)
    kwargs.setdefault("timeout_s", 0.5)
    return GcsClient(vehicle=("127.0.0.1", port), **kwargs)


def text_after(gcs: GcsClient, fragment: str, timeout_s: float = 2.0) -> str | None:
    message = gcs.recv("STATUSTEXT", timeout_s, lambda m: fragment in m.text)
    return None if message is None else str(message.text)


def field_mission(count: int) -> Mission:
    """`count` waypoints ~25 m apart, acceptance radii cycling through the paper's 5/2/1 m,
    every tenth one to weed."""
    waypoints = tuple(
        Waypoint(
            52.0 + 2.25e-4 * i, 5.0 + 1e-4 * (i % 7), 10.0, (5.0, 2.0, 1.0)[i % 3], i % 10 == 9
        )
        for i in range(count)
    )
    return Mission(0.0, waypoints)


def comparable(items: list[MissionItem]) -> list[tuple[Any, ...]]:
    """Items with NaN made comparable (NaN ≠ NaN)."""
    return [
        tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in vars(i).values())
        for i in items
    ]


# --- the QGroundControl connect sequence -----------------------------------------------------


def test_qgroundcontrol_connect_sequence() -> None:
    with running() as harness:
        gcs = client(harness.port)
        try:
            heartbeat = gcs.connect()
            assert heartbeat is not None
            assert (
                heartbeat.get_srcSystem() == 1 and heartbeat.type == mavlink.MAV_TYPE_GROUND_ROVER
            )
            assert heartbeat.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            assert heartbeat.custom_mode == Mode.HOLD.custom_mode
            # REQUEST_MESSAGE(AUTOPILOT_VERSION): COMMAND_ACK, then the message.
            assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
            version = gcs.recv("AUTOPILOT_VERSION", 1.0)
            assert version is not None
            needed = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            )
            assert version.capabilities & needed == needed
            params = gcs.params()
            first = next(iter(params.values()))
            assert len(params) == first.param_count > 50
            assert sorted(p.param_index for p in params.values()) == list(range(len(params)))
            gcs.send(gcs.mav.mission_request_list_encode(1, 1, 0))
            count = gcs.recv("MISSION_COUNT", 1.0)
            assert count is not None and count.count == 0
            # With no mission there is no home yet.
            assert gcs.command(mavlink.MAV_CMD_GET_HOME_POSITION) == mavlink.MAV_RESULT_FAILED
            # The map and HUD streams flow.
            for name in ("GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "GPS_RAW_INT", "VFR_HUD"):
                assert gcs.recv(name, 1.5) is not None, name
        finally:
            gcs.close()


def test_streams_follow_set_message_interval() -> None:
    with running() as harness:
        gcs = client(harness.port)
        try:
            assert gcs.connect() is not None
            gcs.drain()
            gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
            gcs.command(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1e5
            )
            gcs.drain()
            gcs.pump(1.0)
            received = [m.get_type() for m in gcs.drain()]
            assert received.count("ATTITUDE") == 0
            assert 7 <= received.count("SYS_STATUS") <= 12  # 10 Hz asked (20 Hz ticks)
            assert (
                gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYS_STATUS)
                == ACCEPTED
            )
            interval = gcs.recv("MESSAGE_INTERVAL", 1.0)
            assert interval is not None and interval.interval_us == 100_000
            assert (
                gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5)
                == mavlink.MAV_RESULT_UNSUPPORTED
            )
        finally:
            gcs.close()


# --- missions --------------------------------------------------------------------------------


def test_upload_and_download_100_waypoints_persisted_and_reloaded(tmp_path: Path) -> None:
    mission_file = tmp_path / "mission.json"
    mission = field_mission(100)
    items = mission_items(mission)
    with running(mission_file=str(mission_file)) as harness:
        gcs = client(harness.port)
        try:
            assert gcs.connect() is not None
            upload = gcs.upload(items)
            assert upload.ok, upload.result
            assert text_after(gcs, "Mission accepted: 100 waypoints, 10 to weed") is not None
            downloaded = gcs.download()
            assert downloaded is not None and comparable(downloaded) == comparable(items)
            gcs.pump(0.1)  # the robot counts the download complete on our final MISSION_ACK
            on_board = harness.missions[-1]
            assert on_board.waypoints == mission.waypoints
            assert on_board.mission_id == harness.link.plan.opaque_id
            counts = harness.link.counters()["mission"]
            assert counts["uploads_completed"] == 1 and counts["downloads_completed"] == 1
            assert counts["re_requests"] == 0
            print(
                f"\n100-waypoint upload ({len(items)} items): {upload.duration_s * 1e3:.0f} ms; "
                f"download: {gcs.transfers[-1].duration_s * 1e3:.0f} ms"
            )
        finally:
            gcs.close()
    assert mission_file.exists()
    with running(mission_file=str(mission_file)) as reloaded:
        assert reloaded.missions[0].waypoints == mission.waypoints
        status = reloaded.vehicle.status()
        assert status.mode is Mode.HOLD and status.current_waypoint is None  # never resumed


class LossyRelay:
    """Forwards UDP between the GCS and the robot, dropping packets at random (seeded)."""

    def __init__(self, robot_port: int, drop_ratio: float, seed: int) -> None:
        self.robot = ("127.0.0.1", robot_port)
        self.drop_ratio = drop_ratio
        self._rng_up = random.Random(seed)
        self._rng_down = random.Random(seed + 1)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.gcs: Any = None
        self.forwarded = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-relay")
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.front.getsockname()[1])

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in readable:
                data, address = sock.recvfrom(65535)
                upstream = sock is self.front
                if upstream:
                    self.gcs = address
                rng = self._rng_up if upstream else self._rng_down
                if rng.random() < self.drop_ratio:
                    self.dropped += 1
                    continue
                self.forwarded += 1
                if upstream:
                    self.back.sendto(data, self.robot)
                elif self.gcs is not None:
                    self.front.sendto(data, self.gcs)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.front.close()
        self.back.close()


def test_an_upload_over_a_link_dropping_20_percent_succeeds_by_retries() -> None:
    items = mission_items(field_mission(100))
    # Short timeouts keep the test quick; both sides retry (the GCS resends its last item).
    with running(mission_timeout_ms=150.0, mission_item_timeout_ms=50.0) as harness:
        relay = LossyRelay(harness.port, drop_ratio=0.2, seed=5)
        gcs = client(relay.port, timeout_s=0.05, retries=10)
        try:
            assert gcs.connect() is not None
            upload = gcs.upload(items)
            assert upload.ok, upload.result
            assert len(harness.link.plan.items) == len(items)
            counts = harness.link.counters()["mission"]
            assert counts["re_requests"] > 0 and relay.dropped > 0
            print(
                f"\nlossy upload of {len(items)} items: {upload.duration_s:.2f} s, "
                f"{relay.dropped} of {relay.dropped + relay.forwarded} packets dropped, "
                f"{counts['re_requests']} re-requests, {upload.resends} GCS resends"
            )
        finally:
            gcs.close()
            relay.close()


def test_bad_missions_are_rejected_over_the_wire_and_the_old_one_stays() -> None:
    with running() as harness:
        gcs = client(harness.port)
        try:
            assert gcs.connect() is not None
            good = mission_items(field_mission(3))
            assert gcs.upload(good).ok
            bad_lat = MissionItem(0, 3, 16, 0.0, 2.0, 0.0, math.nan, 910_000_000, 50_000_000, 0.0)
            result = gcs.upload([bad_lat])
            assert result.result == "MAV_MISSION_INVALID_PARAM5_X"
            nan_alt = MissionItem(
                0, 3, 16, 0.0, 2.0, 0.0, math.nan, 520_000_000, 50_000_000, math.nan
            )
            assert gcs.upload([nan_alt]).result == "MAV_MISSION_INVALID_PARAM7"
            gcs.send(gcs.mav.mission_count_encode(1, 1, 10_000, 0))
            ack = gcs.recv("MISSION_ACK", 1.0)
            assert ack is not None and ack.type == mavlink.MAV_MISSION_NO_SPACE
            assert len(harness.link.plan.items) == len(good)
            assert text_after(gcs, "Mission upload failed") is not None
            # The legacy MISSION_REQUEST is answered with the float MISSION_ITEM.
            gcs.send(gcs.mav.mission_request_encode(1, 1, 0, 0))
            legacy = gcs.recv("MISSION_ITEM", 1.0)
            assert legacy is not None and abs(legacy.x - good[0].x / 1e7) < 1e-6
            # Count 0 clears.
            assert gcs.upload([]).ok and harness.link.plan.items == ()
        finally:
            gcs.close()


# --- modes, commands, signing ----------------------------------------------------------------


def test_modes_are_denied_with_the_reason_until_their_requirements_hold() -> None:
    with running() as harness:
        gcs = client(harness.port)
        try:
            assert gcs.connect() is not None
            start = mavlink.MAV_CMD_MISSION_START
            assert gcs.command(start) == DENIED
            assert text_after(gcs, "AUTO denied: disarmed") is not None
            harness.world.stopped = True
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == DENIED
            assert text_after(gcs, "arming denied: safety stop (failsafe: obstacle") is not None
            harness.world.stopped = False
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            assert text_after(gcs, "Armed") is not None
            assert gcs.command(start) == DENIED
            assert text_after(gcs, "AUTO denied: no mission") is not None
            assert gcs.upload(mission_items(field_mission(3))).ok
            harness.world.has_position = False
            assert gcs.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == DENIED
            assert text_after(gcs, "RETURN denied: no position") is not None
            harness.world.has_position = True
            # MISSION_START from item 1, the second waypoint.
            assert gcs.command(start, 1) == ACCEPTED
            assert text_after(gcs, "Mode AUTO") is not None
            status = harness.vehicle.status()
            assert status.mode is Mode.AUTO and status.current_waypoint == 1
            heartbeat = gcs.recv("HEARTBEAT", 2.0, lambda m: m.custom_mode == Mode.AUTO.custom_mode)
            assert heartbeat is not None
            assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert heartbeat.system_status == mavlink.MAV_STATE_ACTIVE
            # Progress: the controller reports a waypoint reached.
            harness.link.waypoint_reached(1)
            reached = gcs.recv("MISSION_ITEM_REACHED", 1.0)
            assert reached is not None and reached.seq == harness.link.plan.waypoint_seqs[1]
            # DO_SET_MODE with ArduPilot Rover's HOLD number; an unknown mode is denied.
            custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, custom, 4) == ACCEPTED
            assert harness.vehicle.status().mode is Mode.HOLD
            assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, custom, 7) == DENIED
            # The weeder actuator, and a command this robot does not have.
            assert gcs.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 1.0) == ACCEPTED
            assert harness.world.weeder_values == [1.0]
            assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_UNSUPPORTED
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED
            assert not harness.vehicle.status().armed
        finally:
            gcs.close()


def test_commands_without_a_gcs_heartbeat_cannot_arm() -> None:
    with running() as harness:
        gcs = client(harness.port)
        gcs.heartbeats_enabled = False  # a script that commands but never says it is a GCS
        try:
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == DENIED
            assert text_after(gcs, "arming denied: no GCS heartbeat") is not None
        finally:
            gcs.close()


def test_parameters_set_live_and_refused(tmp_path: Path) -> None:
    with running() as harness:
        # A set is validated against the whole config (20 ms here, 160 ms the first time):
        # on a loaded CI machine that outlasted the default 0.5 s answer wait once.
        gcs = client(harness.port, timeout_s=2.0)
        try:
            assert gcs.connect() is not None
            real32 = mavlink.MAV_PARAM_TYPE_REAL32
            answer = gcs.set_param("GATE_MAX_WHL_SPD", 1.2, real32)
            assert answer is not None and abs(answer.param_value - 1.2) < 1e-6
            assert harness.world.config_changes == ["safety.gate.max_wheel_speed_mps"]
            refused = gcs.set_param("GATE_MAX_WHL_SPD", 1.0, mavlink.MAV_PARAM_TYPE_INT32)
            assert refused is not None and abs(refused.param_value - 1.2) < 1e-6
            error = gcs.recv("PARAM_ERROR", 1.0)
            assert error is not None and error.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
            read_only = gcs.set_param("LPCTL_RATE_HZ", 20.0, real32)
            assert read_only is not None and read_only.param_value == 50.0
            assert text_after(gcs, "not live-tunable") is not None
            gcs.drain()
            gcs.send(gcs.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, real32))
            error = gcs.recv("PARAM_ERROR", 1.0)
            assert error is not None and error.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
            params = harness.link.counters()["params"]
            assert (params["set_accepted"], params["set_refused"], params["unknown"]) == (1, 2, 1)
        finally:
            gcs.close()


def test_a_forged_unsigned_arm_is_rejected_when_a_key_is_set(tmp_path: Path) -> None:
    key_file = tmp_path / "robot.key"
    write_key_file(key_file, KEY)
    with running(key_file=str(key_file)) as harness:
        gcs = client(harness.port, key=KEY)
        attacker = client(harness.port)  # the same system id, no key
        wrong_key = client(harness.port, key=key_from_passphrase("guess"))
        try:
            assert gcs.connect() is not None
            attacker.heartbeats_enabled = wrong_key.heartbeats_enabled = False
            arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            attacker.retries = wrong_key.retries = 0
            assert attacker.command(arm, 1) is None  # no answer: dropped before decoding
            assert wrong_key.command(arm, 1) is None
            assert not harness.vehicle.status().armed
            # A replay of a genuine signed packet is dropped too.
            message = gcs.mav.command_long_encode(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
            genuine = bytes(message.pack(gcs.mav))
            gcs.send_raw(genuine)
            gcs.send_raw(genuine)
            gcs.pump(0.2)
            gcs.drain()
            dropped = harness.link.counters()["dropped"]
            assert dropped["unsigned"] >= 1 and dropped["bad_signature"] >= 1
            assert dropped["replayed"] == 1
            assert gcs.command(arm, 1) == ACCEPTED
            assert harness.vehicle.status().armed
            assert attacker.recv("HEARTBEAT", 0.5) is None  # unsigned peers get nothing
        finally:
            for each in (gcs, attacker, wrong_key):
                each.close()


def test_gcs_loss_triggers_and_clears_the_failsafe_once_each() -> None:
    with running(gcs_timeout_s=0.5) as harness:
        gcs = client(harness.port, heartbeat_period_s=0.1)
        try:
            assert gcs.connect() is not None
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert (
                gcs.command(mavlink.MAV_CMD_DO_SET_MODE, custom, Mode.MANUAL.custom_mode)
                == ACCEPTED
            )
            gcs.drain()
            gcs.heartbeats_enabled = False
            lost_at = time.monotonic()
            triggered = text_after(gcs, "GCS failsafe:", timeout_s=2.0)
            assert triggered is not None and "HOLD" in triggered
            assert 0.35 <= time.monotonic() - lost_at < 1.2
            assert harness.vehicle.status().mode is Mode.HOLD
            critical = mavlink.MAV_STATE_CRITICAL
            assert gcs.recv("HEARTBEAT", 1.5, lambda m: m.system_status == critical) is not None
            gcs.pump(0.6)  # still lost: announced once only
            gcs.heartbeats_enabled = True
            assert text_after(gcs, "GCS failsafe cleared") is not None
            gcs.pump(0.3)
            texts = [m.text for m in gcs.drain() if m.get_type() == "STATUSTEXT"]
            assert not any("GCS failsafe" in t for t in texts)
            assert harness.link.counters()["gcs"]["failsafe_events"] == 1
            assert harness.vehicle.status().mode is Mode.HOLD  # nothing restored on clear
        finally:
            gcs.close()


# --- bad input -------------------------------------------------------------------------------


def test_malformed_and_truncated_datagrams_are_counted_and_the_link_keeps_answering() -> None:
    with running() as harness:
        gcs = client(harness.port)
        try:
            assert gcs.connect() is not None
            message = gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
            good = bytes(message.pack(gcs.mav))
            for junk in (b"\xfd", good[:15], b"\x00" * 300, good[:-1] + bytes([good[-1] ^ 1]), b""):
                gcs.send_raw(junk)
            assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
            dropped = harness.link.counters()["dropped"]
            assert dropped["truncated"] == 2 and dropped["garbage"] == 1 and dropped["bad_crc"] == 1
        finally:
            gcs.close()


def _frame(mav: mavlink.MAVLink, msg_id: int, payload: bytes) -> bytes:
    """A MAVLink 2 frame of any message id with any payload and a correct CRC."""
    header = bytes([0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent])
    header += msg_id.to_bytes(3, "little")
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink.mavlink_map[msg_id].crc_extra]))
    return header + payload + crc.crc.to_bytes(2, "little")


HANDLED = sorted(
    getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT",
        "COMMAND_LONG",
        "COMMAND_INT",
        "SET_MODE",
        "MANUAL_CONTROL",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "PARAM_SET",
    )
)


def test_fuzzed_input_never_breaks_the_receive_path() -> None:
    with running(threads=False) as harness:
        link = harness.link
        gcs = client(harness.port)
        gcs_address = ("127.0.0.1", gcs.port)
        target = bytes([1, 1])
        try:
            # Be a known GCS peer, so the robot's answers reach the client.
            heartbeat = gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3)
            link.process_datagram(bytes(heartbeat.pack(gcs.mav)), gcs_address)

            @settings(
                max_examples=300,
                deadline=None,
                suppress_health_check=list(HealthCheck),
                database=None,
            )
            @given(
                raw=st.binary(max_size=300),
                msg_id=st.sampled_from(HANDLED),
                payload=st.binary(max_size=60),
                aim=st.booleans(),
            )
            def feed(raw: bytes, msg_id: int, payload: bytes, aim: bool) -> None:
                link.process_datagram(raw, gcs_address)
                # Well-framed messages with arbitrary fields, most addressed to the robot.
                body = (
                    target + payload
                    if aim and msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT
                    else payload
                )
                link.process_datagram(_frame(gcs.mav, msg_id, body[:255]), gcs_address)

            feed()
            gcs.pump(0.2)
            gcs.drain()
            # Still alive and answering.
            request = gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
            link.process_datagram(bytes(request.pack(gcs.mav)), gcs_address)
            assert gcs.recv("AUTOPILOT_VERSION", 1.0) is not None
            assert link.counters()["handler_errors"] == 0
        finally:
            gcs.close()


# --- the bench GCS and its tlog --------------------------------------------------------------


def test_the_bench_gcs_uploads_arms_and_starts_and_its_tlog_is_readable(tmp_path: Path) -> None:
    plant = Plant(SwagbotConfig(), seed=0)
    mission = field_mission(5)
    bench_gcs = add_bench_gcs(plant, mission, record_dir=tmp_path)
    plant.start()
    try:
        # What the controller process would get: the plant's override of the connection.
        connection = plant.controller_overrides["mavlink.connection"]
        assert connection == f"udpout:127.0.0.1:{bench_gcs.port}"
        world, vehicle = World(), SimpleVehicle()
        missions: list[Mission] = []

        def mission_changed(new: Mission) -> None:
            missions.append(new)
            vehicle.mission_changed(new)

        link = GcsLink(
            MavlinkSettings(connection=connection),
            SwagbotConfig(),
            LinkSources(vehicle.status, world.position, health=world.health, safety=world.safety),
            LinkCallbacks(vehicle.request_mode, vehicle.request_arm, mission_changed),
            telemetry_rate_hz=TICK_HZ,
        )
        link.open()
        robot_tlog = start_tlog(link, tmp_path / "robot.tlog")
        stop = threading.Event()
        receiver = threading.Thread(target=link.run, args=(stop,))
        receiver.start()
        try:
            deadline = time.monotonic() + 10.0
            while "start" not in bench_gcs.answers and time.monotonic() < deadline:
                link.tick()
                time.sleep(0.05)
        finally:
            stop.set()
            receiver.join(2.0)
            link.close()
            robot_tlog.close()
        assert bench_gcs.answers == {"arm": "MAV_RESULT_ACCEPTED", "start": "MAV_RESULT_ACCEPTED"}
        assert vehicle.status().mode is Mode.AUTO
        assert missions[-1].waypoints == mission.waypoints
    finally:
        plant.stop()
    report = plant.report()["mavlink"]["gcs"]
    assert report["mission_transfers"][0]["ok"] and report["packets_in"] > 0
    assert report["tlog"] == str(tmp_path / "mavlink.tlog")
    for path in (tmp_path / "mavlink.tlog", tmp_path / "robot.tlog"):
        log = mavutil.mavlink_connection(str(path))
        types: list[str] = []
        while (message := log.recv_match()) is not None:
            types.append(message.get_type())
        expected = {"HEARTBEAT", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK", "COMMAND_ACK"}
        assert expected <= set(types), path
        assert "BAD_DATA" not in types


def test_actuator_values_in_command_int_are_scaled() -> None:
    # COMMAND_INT carries actuators 5 and 6 in x and y, scaled by 1e7 with INT32_MAX unset.
    with running() as harness:
        gcs = client(harness.port)
        try:
            assert gcs.connect() is not None
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            command = mavlink.MAV_CMD_DO_SET_ACTUATOR
            gcs.send(
                gcs.mav.command_int_encode(
                    1,
                    1,
                    0,
                    command,
                    0,
                    0,
                    0.5,
                    math.nan,
                    math.nan,
                    math.nan,
                    INT32_MAX,
                    INT32_MAX,
                    0,
                )
            )
            ack = gcs.recv("COMMAND_ACK", 1.0, lambda m: m.command == command)
            assert ack is not None and ack.result == ACCEPTED
            gcs.send(
                gcs.mav.command_int_encode(
                    1,
                    1,
                    0,
                    command,
                    0,
                    0,
                    0.5,
                    math.nan,
                    math.nan,
                    math.nan,
                    5_000_000,
                    INT32_MAX,
                    0,
                )
            )
            ack = gcs.recv("COMMAND_ACK", 1.0, lambda m: m.command == command)
            assert ack is not None and ack.result == DENIED
            assert harness.world.weeder_values == [0.5]
        finally:
            gcs.close()


@pytest.mark.parametrize("action", ["RETURN", "DISARM"])
def test_failsafe_actions(action: str) -> None:
    with running(gcs_timeout_s=0.5, gcs_failsafe_action=action) as harness:
        gcs = client(harness.port, heartbeat_period_s=0.1)
        try:
            assert gcs.connect() is not None
            assert gcs.upload(mission_items(field_mission(2))).ok
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            assert gcs.command(mavlink.MAV_CMD_MISSION_START) == ACCEPTED
            gcs.heartbeats_enabled = False
            assert text_after(gcs, f"-> {action}") is not None
            status = harness.vehicle.status()
            if action == "RETURN":
                assert status.mode is Mode.RETURN and status.armed
            else:
                assert status.mode is Mode.HOLD and not status.armed
        finally:
            gcs.close()


def test_a_serial_radio_stream_is_reassembled_across_reads() -> None:
    # A pty stands in for the radio: frames arrive split at arbitrary byte boundaries.
    master, slave = os.openpty()
    settings = MavlinkSettings(connection=f"serial:{os.ttyname(slave)}:57600", allow_unsigned=True)
    vehicle = SimpleVehicle()
    link = GcsLink(settings, SwagbotConfig(), LinkSources(vehicle.status))
    link.open()
    stop = threading.Event()
    receiver = threading.Thread(target=link.run, args=(stop,))
    receiver.start()
    gcs = mavlink.MAVLink(None, 255, 190)
    try:
        heartbeat = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(gcs)
        request = gcs.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs)
        data = bytes(heartbeat + request)
        for chunk in (data[:5], data[5:17], data[17:]):
            os.write(master, chunk)
            time.sleep(0.02)
        received: list[str] = []
        deadline = time.monotonic() + 2.0
        while "AUTOPILOT_VERSION" not in received and time.monotonic() < deadline:
            if select.select([master], [], [], 0.1)[0]:
                received += [m.get_type() for m in gcs.parse_buffer(os.read(master, 4096)) or []]
        assert received[:2] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
        assert link.counters()["gcs"]["seen"]
    finally:
        stop.set()
        receiver.join(2.0)
        link.close()
        os.close(master)
        os.close(slave)


def test_the_driver_runner_reopens_a_lost_link_keeping_mission_and_failsafe() -> None:
    settings = MavlinkSettings(connection="udpin:127.0.0.1:0", gcs_timeout_s=0.5)
    world, vehicle = World(), SimpleVehicle()
    missions: list[Mission] = []
    link = GcsLink(
        settings,
        SwagbotConfig(),
        LinkSources(vehicle.status, world.position, health=world.health, safety=world.safety),
        LinkCallbacks(vehicle.request_mode, vehicle.request_arm, missions.append),
        telemetry_rate_hz=TICK_HZ,
    )
    runner = SourceRunner("mavlink", link, retry_s=0.2)
    stop = threading.Event()

    def telemetry() -> None:  # the telemetry task keeps ticking through the outage
        while not stop.wait(1.0 / TICK_HZ):
            link.tick()

    workers = [
        threading.Thread(target=runner.run, args=(stop,)),
        threading.Thread(target=telemetry),
    ]
    for worker in workers:
        worker.start()
    try:
        deadline = time.monotonic() + 2.0
        while link.transport is None and time.monotonic() < deadline:
            time.sleep(0.01)
        port = link.transport.local_address[1]  # type: ignore[union-attr]
        gcs = client(port, heartbeat_period_s=0.1)
        assert gcs.connect() is not None
        assert gcs.upload(mission_items(field_mission(2))).ok
        assert len(missions) == 2  # the empty one at open, then the upload
        link.transport.close()  # type: ignore[union-attr]  # the radio goes away
        deadline = time.monotonic() + 3.0
        while (runner.opens < 2 or not link.gcs_failsafe_active) and time.monotonic() < deadline:
            gcs.pump(0.05)
        assert runner.opens == 2 and runner.failures == 1
        assert link.gcs_failsafe_active  # the GCS on the old port is not heard any more
        assert len(missions) == 2 and len(link.plan.items) == 2  # kept, not re-announced
        gcs.close()
    finally:
        stop.set()
        for worker in workers:
            worker.join(2.0)


def test_other_systems_may_read_but_not_command() -> None:
    with running() as harness:
        gcs = client(harness.port)
        stranger = client(harness.port, system_id=42)
        try:
            assert gcs.connect() is not None
            assert stranger.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
            assert stranger.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == DENIED
            assert text_after(stranger, "system 42 is not a GCS") is not None
            assert stranger.upload(mission_items(field_mission(1))).result == "MAV_MISSION_DENIED"
            assert not harness.vehicle.status().armed and harness.link.plan.items == ()
            assert harness.link.counters()["ignored"]["not_gcs"] == 2
        finally:
            gcs.close()
            stranger.close()
