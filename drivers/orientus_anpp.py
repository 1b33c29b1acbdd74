"""Orientus V3 IMU driver: ANPP frames → samples, start-up configuration, emulated device.

Layers: `anpp_codec` (pure: CRC, frames, packet layouts, samples), `AnppDecoder` (a stream
of bytes → samples with every rejection counted), `OrientusModel` (the device's side, for the
emulators), `ImuSource` (`open_imu`: real / replay / emulated backends).

**Start-up** (real and emulated backends, in `open()`):
1. request the device information packet (3), and log what answered;
2. unless `configure` is false: set the packet timer period (180), then the packet periods
   (181, clearing the device's existing list) from `[imu.packets]`;
3. check that each configuration packet is acknowledged (0) with success, the acknowledge
   carrying the CRC of the packet sent.
Each request is sent up to `startup_attempts_count` times, each waited on for
`startup_timeout_s`; a failure raises `DriverInitError` naming the step, what came back, and
what to check. Data packets that arrive during start-up are counted and dropped. After a
reconnect, start-up runs again (a power-cycled device has lost a non-permanent
configuration).

Samples go to `sink` as the typed dataclasses of `anpp_codec` (`SystemState`,
`EulerOrientation`, …); acknowledgements and device information are not data and stay here.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.anpp_codec import (
    ORIENTUS_DEVICE_IDS,
    SENSOR_FAILURES,
    Acceleration,
    Acknowledge,
    AckResult,
    AngularVelocity,
    AnppFramer,
    AnppSample,
    DataSample,
    DeviceInformation,
    EulerOrientation,
    FilterStatus,
    GnssFixType,
    PacketDecodeError,
    PacketId,
    PacketsPeriod,
    PacketTimerPeriod,
    QuaternionOrientation,
    RawSensors,
    Request,
    Status,
    SystemState,
    SystemStatus,
    UnixTime,
    UnknownPacket,
    decode_packet,
    encode_packet_timer_period,
    encode_packets_period,
    encode_request,
    encode_sample,
    flag_names,
    packet_name,
    packet_unix_time_s,
)
from drivers.serial_link import (
    ByteLink,
    FileLink,
    LoopbackLink,
    RateLimitedLog,
    SerialLink,
    reopen_until,
)
from swagbot_hw.config.imu import ImuEmulatorSettings, ImuSettings
from swagbot_hw.errors import DriverInitError, DriverIOError

__all__ = [
    "AnppDecoder",
    "ImuSource",
    "ImuState",
    "OrientusModel",
    "model_from_settings",
    "open_imu",
]

log = logging.getLogger(__name__)

GRAVITY_MPS2 = 9.80665
_DATA_TYPES = (
    SystemState,
    UnixTime,
    Status,
    RawSensors,
    Acceleration,
    EulerOrientation,
    QuaternionOrientation,
    AngularVelocity,
)
#: Packets the model can stream (what a packets-period request may name).
STREAMABLE_IDS = frozenset(t.PACKET_ID for t in _DATA_TYPES)

_ACK_HINTS = {
    AckResult.FAILURE_CRC: "the device saw a corrupted packet: check the line (noise, baud)",
    AckResult.FAILURE_LENGTH: "the device expected another length: firmware mismatch?",
    AckResult.FAILURE_RANGE: "a value is out of the device's range: check imu.packets and "
    "imu.packet_timer_period_us",
    AckResult.FAILURE_FLASH: "the device could not write its flash: retry with "
    "imu.permanent = false",
    AckResult.FAILURE_NOT_READY: "the device is not ready: it may still be booting",
    AckResult.FAILURE_UNKNOWN_PACKET: "this device does not support the packet",
    AckResult.FAILURE_MODE: "the device is in a mode that refuses configuration",
}


# --- decoder ---------------------------------------------------------------------------------


class AnppDecoder:
    """Bytes → samples: framing, layout checks, counting. No exception escapes `feed`.

    Args:
        name: used in log lines.
    """

    def __init__(self, *, name: str = "imu") -> None:
        self.framer = AnppFramer()
        self._name = name
        self._reject_log = RateLimitedLog(log)
        self.packets = 0
        self.by_id: dict[int, int] = {}
        self.length_errors = 0
        self.unknown_packets = 0

    def feed(self, data: bytes, stamp_s: float) -> list[AnppSample]:
        """Add bytes that arrived at `stamp_s`; return every decoded packet they completed
        (unknown IDs as `UnknownPacket`)."""
        out: list[AnppSample] = []
        for frame in self.framer.feed(data):
            sample = self.decode_frame(frame.packet_id, frame.payload, stamp_s)
            if sample is not None:
                out.append(sample)
        return out

    def flush(self, stamp_s: float) -> list[AnppSample]:
        """End of stream: the frames still held behind a false header, decoded."""
        out: list[AnppSample] = []
        for frame in self.framer.flush():
            sample = self.decode_frame(frame.packet_id, frame.payload, stamp_s)
            if sample is not None:
                out.append(sample)
        return out

    def decode_frame(self, packet_id: int, payload: bytes, stamp_s: float) -> AnppSample | None:
        """Decode one valid frame; None (counted) when its length does not fit its layout."""
        try:
            sample = decode_packet(packet_id, payload, stamp_s)
        except PacketDecodeError as error:
            self.length_errors += 1
            self._reject_log.warning("length", "%s: rejected packet: %s", self._name, error)
            return None
        if isinstance(sample, UnknownPacket):
            self.unknown_packets += 1
        self.packets += 1
        self.by_id[packet_id] = self.by_id.get(packet_id, 0) + 1
        return sample

    def counters(self) -> dict[str, Any]:
        """Packets decoded (by ID), CRC errors, resyncs, discarded bytes, length errors."""
        return {
            "packets": self.packets,
            "by_id": {str(k): v for k, v in sorted(self.by_id.items())},
            **self.framer.counters(),
            "length_errors": self.length_errors,
            "unknown_packets": self.unknown_packets,
        }


# --- the device's side (emulators) -----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ImuState:
    """What the emulated IMU senses at one instant (NED, body frame x forward, z down)."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    heading_rad: float = 0.0
    angular_velocity_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lat_rad: float = 0.0
    lon_rad: float = 0.0
    height_m: float = 0.0
    velocity_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature_c: float = 35.0


#: Seconds since the model started → what the IMU senses.
ImuMotion = Callable[[float], ImuState]


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class OrientusModel:
    """The emulated Orientus V3: answers requests and configuration, streams packets.

    Implements `serial_link.DeviceModel`. Models: device information, request (1) of any
    streamable packet or 3, the packet timer (180) and packets period (181) with their
    acknowledgements, streaming on the configured grid. Not modelled: the filter itself
    (orientation comes from `motion`), flash, baud-rate changes, reset, sensor noise.

    Args:
        motion: what the IMU senses, from seconds since the model was made.
        periods: the stored packet periods {packet ID: ticks} it streams before any 181.
        timer_period_us: the stored packet timer period (µs).
        device_id: 11 Orientus V3, 3 Orientus.
        ack_results: forced result codes {packet ID: code} for tests of refused
            configuration (success otherwise).
        clock: monotonic clock (s). utc_clock: UTC wall clock (s since the Unix epoch).
    """

    def __init__(
        self,
        motion: ImuMotion,
        *,
        periods: dict[int, int] | None = None,
        timer_period_us: int = 1000,
        device_id: int = 11,
        ack_results: dict[int, int] | None = None,
        clock: Callable[[], float] = time.monotonic,
        utc_clock: Callable[[], float] = time.time,
    ) -> None:
        self.motion = motion
        self.device_id = device_id
        self.ack_results = dict(ack_results or {})
        self._clock_start_s = clock()
        self._utc_offset_s = utc_clock() - self._clock_start_s
        self._framer = AnppFramer()
        self._outbox = bytearray()
        self._timer_period_us = timer_period_us
        self._periods: dict[int, int] = {}
        self._next_due: dict[int, float] = {}
        #: Reported in packets 20 and 23; set bits to emulate a failing sensor (bench faults).
        self.system_status = SystemStatus(0)
        self.requests = 0
        self.configurations = 0
        self.packets_sent = 0
        self.skipped_packets = 0
        self._set_periods(dict(periods or {}), self._clock_start_s)

    # -- host → device

    def receive(self, data: bytes, now_s: float) -> None:
        """Handle the host's bytes: requests and configuration packets."""
        for frame in self._framer.feed(data):
            try:
                sample = decode_packet(frame.packet_id, frame.payload, now_s)
            except PacketDecodeError:
                self._ack(frame.packet_id, frame.crc, AckResult.FAILURE_LENGTH)
                continue
            self._handle(sample, frame.crc, now_s)

    def _handle(self, sample: AnppSample, crc: int, now_s: float) -> None:
        if isinstance(sample, Request):
            self.requests += 1
            for packet_id in sample.packet_ids:
                packet = self._packet(packet_id, now_s)
                if packet is None:
                    self._ack(PacketId.REQUEST, crc, AckResult.FAILURE_UNKNOWN_PACKET)
                else:
                    self._outbox += encode_sample(packet)
            return
        if isinstance(sample, PacketTimerPeriod):
            result = self.ack_results.get(sample.PACKET_ID, AckResult.SUCCESS)
            if result == AckResult.SUCCESS and sample.period_us < 100:
                result = AckResult.FAILURE_RANGE
            if result == AckResult.SUCCESS:
                self._timer_period_us = sample.period_us
                self._set_periods(dict(self._periods), now_s)
            self._ack(sample.PACKET_ID, crc, result)
            return
        if isinstance(sample, PacketsPeriod):
            result = self.ack_results.get(sample.PACKET_ID, AckResult.SUCCESS)
            if result == AckResult.SUCCESS and any(
                pid not in STREAMABLE_IDS for pid, _ticks in sample.periods
            ):
                result = AckResult.FAILURE_RANGE
            if result == AckResult.SUCCESS:
                periods = {} if sample.clear_existing else dict(self._periods)
                periods.update(dict(sample.periods))
                self._set_periods(periods, now_s)
                self.configurations += 1
            self._ack(sample.PACKET_ID, crc, result)
            return
        packet_id = sample.packet_id if isinstance(sample, UnknownPacket) else sample.PACKET_ID
        self._ack(packet_id, crc, AckResult.FAILURE_UNKNOWN_PACKET)

    def _ack(self, packet_id: int, crc: int, result: int) -> None:
        self._outbox += encode_sample(Acknowledge(0.0, packet_id, crc, int(result)))

    def _set_periods(self, periods: dict[int, int], now_s: float) -> None:
        self._periods = {pid: ticks for pid, ticks in periods.items() if ticks > 0}
        tick_s = self._timer_period_us * 1e-6
        self._next_due = {
            pid: self._grid_after(now_s, ticks * tick_s) for pid, ticks in self._periods.items()
        }

    def _grid_after(self, now_s: float, period_s: float) -> float:
        """The first point of the UTC-aligned grid of `period_s` after `now_s` (monotonic)."""
        utc_s = now_s + self._utc_offset_s
        return (math.floor(utc_s / period_s) + 1) * period_s - self._utc_offset_s

    # -- device → host

    def next_due_s(self, now_s: float) -> float:
        """When the next packet is due (now when answers wait in the outbox)."""
        if self._outbox:
            return now_s
        return min(self._next_due.values(), default=now_s + 1.0)

    def poll(self, now_s: float) -> bytes:
        """Pending answers, then every streamed packet due by `now_s` (one per ID; a late poll
        skips the missed ones and counts them)."""
        tick_s = self._timer_period_us * 1e-6
        for packet_id, due_s in self._next_due.items():
            if due_s > now_s:
                continue
            period_s = self._periods[packet_id] * tick_s
            missed = math.floor((now_s - due_s) / period_s)
            self.skipped_packets += missed
            packet = self._packet(packet_id, due_s + missed * period_s)
            if packet is not None:
                self._outbox += encode_sample(packet)
                self.packets_sent += 1
            self._next_due[packet_id] = due_s + (missed + 1) * period_s
        out = bytes(self._outbox)
        self._outbox.clear()
        return out

    def _packet(self, packet_id: int, at_s: float) -> AnppSample | None:
        if packet_id == PacketId.DEVICE_INFORMATION:
            return DeviceInformation(at_s, 7300, self.device_id, 3, (0x5357, 0x4147, 1))
        if packet_id not in STREAMABLE_IDS:
            return None
        state = self.motion(at_s - self._clock_start_s)
        utc_s = at_s + self._utc_offset_s
        seconds = int(utc_s)
        microseconds = min(999_999, round((utc_s - seconds) * 1e6))
        system_status = self.system_status
        filter_status = (
            FilterStatus.ORIENTATION_FILTER_INITIALISED
            | FilterStatus.INS_FILTER_INITIALISED
            | FilterStatus.HEADING_INITIALISED
            | FilterStatus.UTC_TIME_INITIALISED
        )
        fix = GnssFixType.NONE
        roll, pitch, heading = state.roll_rad, state.pitch_rad, state.heading_rad
        g = GRAVITY_MPS2
        specific_force = (
            g * math.sin(pitch),
            -g * math.sin(roll) * math.cos(pitch),
            -g * math.cos(roll) * math.cos(pitch),
        )
        rates = state.angular_velocity_radps
        if packet_id == PacketId.SYSTEM_STATE:
            return SystemState(
                at_s,
                system_status,
                filter_status,
                fix,
                seconds,
                microseconds,
                state.lat_rad,
                state.lon_rad,
                state.height_m,
                state.velocity_ned_mps,
                specific_force,
                1.0,
                roll,
                pitch,
                heading,
                rates,
                0.5,
                0.5,
                1.0,
            )
        if packet_id == PacketId.UNIX_TIME:
            return UnixTime(at_s, seconds, microseconds)
        if packet_id == PacketId.STATUS:
            return Status(at_s, system_status, filter_status, fix)
        if packet_id == PacketId.RAW_SENSORS:
            magnetometer = (
                250.0 * math.cos(heading),
                -250.0 * math.sin(heading),
                -450.0,
            )
            return RawSensors(
                at_s, specific_force, rates, magnetometer, state.temperature_c, 101325.0, 30.0
            )
        if packet_id == PacketId.ACCELERATION:
            return Acceleration(at_s, specific_force)
        if packet_id == PacketId.EULER_ORIENTATION:
            return EulerOrientation(at_s, roll, pitch, heading)
        if packet_id == PacketId.QUATERNION_ORIENTATION:
            return QuaternionOrientation(at_s, *_quaternion(roll, pitch, heading))
        return AngularVelocity(at_s, rates)

    @property
    def periods(self) -> dict[int, int]:
        """The packet periods in force {packet ID: ticks}."""
        return dict(self._periods)

    @property
    def timer_period_us(self) -> int:
        """The packet timer period in force (µs)."""
        return self._timer_period_us

    def report(self) -> dict[str, Any]:
        """Requests and configurations handled, packets streamed and skipped."""
        return {
            "requests": self.requests,
            "configurations": self.configurations,
            "packets_sent": self.packets_sent,
            "skipped_packets": self.skipped_packets,
            "periods": {packet_name(k): v for k, v in sorted(self._periods.items())},
        }


def still_motion(settings: ImuEmulatorSettings) -> ImuMotion:
    """The default motion: standing still at the configured attitude and position."""
    state = ImuState(
        roll_rad=math.radians(settings.roll_deg),
        pitch_rad=math.radians(settings.pitch_deg),
        heading_rad=math.radians(settings.heading_deg),
        lat_rad=math.radians(settings.origin_lat_deg),
        lon_rad=math.radians(settings.origin_lon_deg),
        height_m=settings.origin_height_m,
        temperature_c=settings.temperature_c,
    )

    def motion(_t_s: float) -> ImuState:
        return state

    return motion


def model_from_settings(
    settings: ImuSettings,
    motion: ImuMotion | None = None,
    *,
    clock: Callable[[], float] = time.monotonic,
    utc_clock: Callable[[], float] = time.time,
    ack_results: dict[int, int] | None = None,
) -> OrientusModel:
    """The emulated IMU as configured: it streams `[imu.packets]` as its stored setting."""
    emulator = settings.emulator
    return OrientusModel(
        motion or still_motion(emulator),
        periods=dict(settings.packet_periods()),
        timer_period_us=settings.packet_timer_period_us,
        device_id=11 if emulator.device == "orientus_v3" else 3,
        ack_results=ack_results,
        clock=clock,
        utc_clock=utc_clock,
    )


# --- the source ------------------------------------------------------------------------------

ImuSink = Callable[[DataSample], None]


class ImuSource:
    """The IMU behind one interface: `open()` (with start-up), `run(stop)`, `close()`,
    `counters()`. Data samples go to `sink` on the thread that calls `run`.

    Args:
        settings: the `[imu]` section.
        sink: receives every data sample (`SystemState`, `EulerOrientation`, …).
        clock: monotonic clock used for `stamp_s` (s).
        link: the byte link (chosen from `settings.backend` by `open_imu`).
    """

    def __init__(
        self,
        settings: ImuSettings,
        sink: ImuSink,
        clock: Callable[[], float],
        link: ByteLink,
    ) -> None:
        self.settings = settings
        self.sink = sink
        self.clock = clock
        self.link = link
        self.decoder = AnppDecoder()
        self.device: DeviceInformation | None = None
        self.delivered = 0
        self.startup_dropped = 0
        self.acks = 0
        self.reconnects = 0
        self.replay_finished = False
        self.last_system_status = SystemStatus(0)
        self.last_error = ""
        self.last_stamp_s: float | None = None

    # -- start-up

    def open(self) -> None:
        """Open the link and, for the real and emulated backends, run the start-up sequence.

        Raises:
            DriverInitError: the port or file cannot be opened, the device does not answer,
                or it refuses the configuration (the message names the step).
        """
        self.link.open()
        if self.settings.backend == "replay":
            return
        try:
            self._start_up()
        except DriverIOError as error:
            self.link.close()
            raise DriverInitError(f"imu: start-up on {self.link.endpoint}: {error}") from error
        except DriverInitError:
            self.link.close()
            raise

    def _start_up(self) -> None:
        settings = self.settings
        request = encode_request([PacketId.DEVICE_INFORMATION])
        device = self._exchange(
            request,
            lambda s: isinstance(s, DeviceInformation),
            "device information request (packet 3)",
        )
        assert isinstance(device, DeviceInformation)
        self.device = device
        log.info(
            "imu: %s on %s, software %d, hardware %d, serial %s",
            device.device_name,
            self.link.endpoint,
            device.software_version,
            device.hardware_revision,
            "-".join(f"{part:08X}" for part in device.serial_number),
        )
        if device.device_id not in ORIENTUS_DEVICE_IDS:
            log.warning(
                "imu: the device on %s is a %s, not an Orientus; ANPP is shared, carrying on",
                self.link.endpoint,
                device.device_name,
            )
        if not settings.configure:
            return
        self._configure(
            encode_packet_timer_period(
                settings.packet_timer_period_us, permanent=settings.permanent
            ),
            PacketId.PACKET_TIMER_PERIOD,
            f"packet timer period (packet 180, {settings.packet_timer_period_us} µs)",
        )
        periods = settings.packet_periods()
        self._configure(
            encode_packets_period(periods, clear_existing=True, permanent=settings.permanent),
            PacketId.PACKETS_PERIOD,
            "packets period (packet 181: "
            + ", ".join(f"{packet_name(pid)} every {ticks}" for pid, ticks in periods)
            + " ticks)",
        )

    def _configure(self, frame: bytes, packet_id: int, what: str) -> None:
        crc = frame[3] | (frame[4] << 8)
        ack = self._exchange(
            frame,
            lambda s: isinstance(s, Acknowledge) and s.packet_id == packet_id,
            what,
        )
        assert isinstance(ack, Acknowledge)
        if ack.packet_crc != crc:
            raise DriverInitError(
                f"imu: the acknowledgement of the {what} carries CRC {ack.packet_crc:04X}, "
                f"not that of the packet sent ({crc:04X}): another host on the port?"
            )
        if not ack.succeeded:
            try:
                hint = _ACK_HINTS.get(AckResult(ack.result_code), "")
            except ValueError:
                hint = ""
            raise DriverInitError(
                f"imu: the device on {self.link.endpoint} refused the {what}: "
                f"{ack.result_name}" + (f"; {hint}" if hint else "")
            )

    def _exchange(
        self, frame: bytes, wanted: Callable[[AnppSample], bool], what: str
    ) -> AnppSample:
        settings = self.settings
        bytes_before = self.link.counters().get("bytes_in", 0)
        frames_before = self.decoder.framer.frames
        for _attempt in range(settings.startup_attempts_count):
            self.link.write(frame)
            deadline_s = time.monotonic() + settings.startup_timeout_s
            while time.monotonic() < deadline_s:
                data = self.link.read(min(settings.read_timeout_s, settings.startup_timeout_s))
                if not data:
                    continue
                for sample in self.decoder.feed(data, self.clock()):
                    if wanted(sample):
                        return sample
                    if isinstance(sample, _DATA_TYPES):
                        self.startup_dropped += 1
        received = self.link.counters().get("bytes_in", 0) - bytes_before
        frames = self.decoder.framer.frames - frames_before
        if received == 0:
            check = (
                "nothing at all came back: check power, the cable, and that "
                f"{self.link.endpoint} is the IMU's port"
            )
        elif frames == 0:
            check = (
                f"{received} bytes came back but not one valid frame: is imu.baud_rate_hz "
                f"({settings.baud_rate_hz}) the device's baud rate?"
            )
        else:
            check = f"{frames} other valid frames came back"
        raise DriverInitError(
            f"imu: no answer from {self.link.endpoint} to the {what} after "
            f"{settings.startup_attempts_count} attempt(s) of {settings.startup_timeout_s:g} s; "
            f"{check}"
        )

    # -- receiving

    def run(self, stop: threading.Event) -> None:
        """Receive until `stop` is set (returns within 0.1 s of it).

        Raises:
            DriverIOError: the port was lost and `reconnect_interval_s` is 0.
        """
        if self.settings.backend == "replay":
            self._run_replay(stop)
            return
        timeout_s = self.settings.read_timeout_s
        while not stop.is_set():
            try:
                data = self.link.read(timeout_s)
            except DriverIOError as error:
                if self.settings.reconnect_interval_s <= 0:
                    raise
                self.last_error = str(error)
                log.warning(
                    "%s; reconnecting every %g s", error, self.settings.reconnect_interval_s
                )
                self._reconnect(stop)
                continue
            if data:
                for sample in self.decoder.feed(data, self.clock()):
                    self._deliver(sample)

    def _reconnect(self, stop: threading.Event) -> None:
        while reopen_until(self.link, stop, self.settings.reconnect_interval_s, log, "imu"):
            try:
                self._start_up()
            except (DriverInitError, DriverIOError) as error:
                self.last_error = str(error)
                log.warning("imu: start-up after reconnect failed: %s", error)
                self.link.close()
                continue
            self.reconnects += 1
            return

    def _deliver(self, sample: AnppSample) -> None:
        if isinstance(sample, _DATA_TYPES):
            if isinstance(sample, SystemState | Status):
                self.last_system_status = sample.system_status
            self.delivered += 1
            self.last_stamp_s = sample.stamp_s
            self.sink(sample)
        elif isinstance(sample, Acknowledge):
            self.acks += 1

    def health(self, now_s: float, max_age_s: float | None = None) -> tuple[bool, str]:
        """Healthy while data arrives (newest sample younger than `max_age_s`, default ten
        periods of the fastest configured packet) and no sensor failure bit is set."""
        if max_age_s is None:
            rates = self.settings.packets.enabled().values()
            max_age_s = 10.0 / max(rates) if rates else 1.0
        if self.last_stamp_s is None:
            return False, "no data yet" + (f" ({self.last_error})" if self.last_error else "")
        age_s = now_s - self.last_stamp_s
        if age_s > max_age_s:
            return False, f"no data for {age_s:.1f} s" + (
                f" ({self.last_error})" if self.last_error else ""
            )
        failures = self.last_system_status & SENSOR_FAILURES
        if failures:
            return False, "sensor failure: " + ", ".join(flag_names(failures))
        alarms = flag_names(self.last_system_status)
        return True, ", ".join(alarms) if alarms else "ok"

    def _run_replay(self, stop: threading.Event) -> None:
        replay = self.settings.replay
        paced = replay.pacing == "recorded"
        reference: tuple[float, float] | None = None  # (recorded UTC, clock)
        framer = self.decoder.framer
        while not stop.is_set():
            if self.replay_finished:
                stop.wait(0.05)
                continue
            data = self.link.read(0.0)
            if not data:
                for sample in self.decoder.flush(self.clock()):
                    self._deliver(sample)
                if replay.loop:
                    self._reopen_replay()
                    reference = None
                    continue
                self.replay_finished = True
                log.info("imu: replay of %s finished", self.link.endpoint)
                continue
            for frame in framer.feed(data):
                if paced:
                    utc_s = packet_unix_time_s(frame.packet_id, frame.payload)
                    if utc_s is not None:
                        if reference is None or utc_s < reference[0]:
                            reference = (utc_s, self.clock())
                        target_s = reference[1] + (utc_s - reference[0]) / replay.speed_ratio
                        while (remaining_s := target_s - self.clock()) > 0:
                            if stop.wait(min(0.05, remaining_s)):
                                return
                decoded = self.decoder.decode_frame(frame.packet_id, frame.payload, self.clock())
                if decoded is not None:
                    self._deliver(decoded)

    def _reopen_replay(self) -> None:
        try:
            self.link.open()
        except DriverInitError as error:  # the file went away between two passes
            raise DriverIOError(str(error)) from error

    def close(self) -> None:
        """Close the link (idempotent)."""
        self.link.close()

    def counters(self) -> dict[str, Any]:
        """Link and decoder counters, the device, delivered samples, reconnects, status."""
        device = self.device
        counters = {
            "backend": self.settings.backend,
            **self.link.counters(),
            **self.decoder.counters(),
            "delivered": self.delivered,
            "startup_dropped": self.startup_dropped,
            "acks": self.acks,
            "reconnects": self.reconnects,
            "device": None
            if device is None
            else {
                "name": device.device_name,
                "software_version": device.software_version,
                "hardware_revision": device.hardware_revision,
                "serial_number": list(device.serial_number),
            },
            "system_status": flag_names(self.last_system_status),
            "sensor_failure": bool(self.last_system_status & SENSOR_FAILURES),
            "last_error": self.last_error,
        }
        if self.settings.backend == "replay":
            counters["replay_finished"] = self.replay_finished
        return counters


def build_imu(
    settings: ImuSettings,
    sink: ImuSink,
    clock: Callable[[], float] = time.monotonic,
    *,
    link: ByteLink | None = None,
) -> ImuSource:
    """Build the configured backend, unopened (the controller's driver runner opens it and
    runs start-up). `link` replaces the configured transport (tests).

    Raises:
        DriverInitError: backend replay without a file.
    """
    if link is None:
        if settings.backend == "real":
            link = SerialLink(settings.port, settings.baud_rate_hz, name="imu")
        elif settings.backend == "replay":
            if not settings.replay.file:
                raise DriverInitError("imu: backend replay needs imu.replay.file")
            link = FileLink(settings.replay.file, name="imu", chunk_bytes=65536)
        else:
            link = LoopbackLink(model_from_settings(settings, clock=clock), name="imu", clock=clock)
    return ImuSource(settings, sink, clock, link)


def open_imu(
    settings: ImuSettings,
    sink: ImuSink,
    clock: Callable[[], float] = time.monotonic,
    *,
    link: ByteLink | None = None,
) -> ImuSource:
    """Build the configured backend, open it and run start-up; run it with `source.run(stop)`.

    `link` replaces the configured transport (tests: a `LoopbackLink` to a model that
    refuses configuration).

    Raises:
        DriverInitError: the port or file cannot be opened, or start-up failed.
    """
    source = build_imu(settings, sink, clock, link=link)
    source.open()
    return source
