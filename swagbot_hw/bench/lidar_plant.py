"""The bench plant's VLP-16: the device model's packets sent over UDP on 127.0.0.1.

`Vlp16Emulator` runs `drivers.vlp16_device.Vlp16DeviceModel` on its own thread and sends its
data packets (≈754/s single return, ≈1508/s dual) and position packets to the controller's
ports on the loopback interface only, each packet at its own deadline on an absolute
schedule. Rays are cast a few packets ahead (one numpy call for several packets is cheaper);
after a stall the missed packets are skipped and counted, never sent in a burst: to the
driver it looks like loss on the wire, as it would from the real device.

Endpoints: by default the emulator reserves two free UDP ports on 127.0.0.1 (bind to port 0,
read the port, release it) and tells the controller through `plant.override` to bind them
(`lidar.bind_host`, `lidar.data_port`, `lidar.position_port`), so several benches and test
runs on one machine never collide on 2368/8308. There is a small window between releasing
a reserved port and the controller binding it in which another process could take it; the
controller then fails to start with a `DriverInitError` naming the port.

Not modelled: the network (no loss, no reordering), the device's web interface and settings
commands, a motor that changes speed.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers import pcap
from drivers.vlp16_device import (
    PacketSchedule,
    RayCaster,
    Vlp16DeviceModel,
    device_model_from_settings,
)
from swagbot_hw.config.lidar import LidarSettings

if TYPE_CHECKING:
    from swagbot_hw.bench.plant import Plant

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
#: Packets whose rays are cast together (≈5 ms of data single return).
CAST_AHEAD_PACKETS = 12


def reserve_udp_port(host: str = LOOPBACK) -> int:
    """A UDP port that was free on `host` a moment ago (bound to port 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


class Vlp16Emulator:
    """Sends a VLP-16's UDP stream to the controller on 127.0.0.1 at the device's rate.

    Args:
        settings: the controller's `[lidar]` section (emulator settings, extrinsic).
        override: the plant's `override(key_path, value)`; told the ports on `start`.
        data_port, position_port: where to send; None reserves free ports on `start`.
        host: the destination, a loopback address (anything else is refused: the emulator
            must never spray packets on a real network).
        caster: the world's ray caster; None for the scene `settings.emulator.scene` names.
        record_path: also write every packet sent to this pcap file (Wireshark, replay).
        clock: the monotonic clock of the schedule.

    Raises:
        ValueError: `host` is not a loopback address.
    """

    name = "lidar"

    def __init__(
        self,
        settings: LidarSettings,
        override: Callable[[str, Any], None] | None = None,
        *,
        data_port: int | None = None,
        position_port: int | None = None,
        host: str = LOOPBACK,
        caster: RayCaster | None = None,
        record_path: str | Path | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError(f"lidar emulator: {host} is not a loopback address")
        self.settings = settings
        self._override = override
        self.host = host
        self.data_port = data_port
        self.position_port = position_port
        self._caster = caster
        #: Called with every data and position payload after it was sent, with the monotonic
        #: time just before the send (latency measurements: the plant's obstacle notes when
        #: the first packet showing it left; the controller may react before this call).
        self.on_sent: Callable[[bytes, float], None] | None = None
        #: While True nothing is sent (fault `lidar_dropout`); `suppressed` counts the packets.
        self.silent = False
        self.suppressed = 0
        self._record_path = record_path
        self._clock = clock
        self.model: Vlp16DeviceModel | None = None
        self._socket: socket.socket | None = None
        self._recorder: pcap.PcapWriter | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.schedule: PacketSchedule | None = None
        self.sent = 0
        self.position_sent = 0
        self.send_errors = 0
        self.late_ms_max = 0.0
        self._started_s = float("nan")
        self._stopped_s = float("nan")
        self._error: BaseException | None = None

    def start(self) -> None:
        """Reserve ports if needed, point the controller at them, start sending.

        Raises:
            OSError: the sending socket cannot be made.
        """
        if self._thread is not None:
            return
        if self.data_port is None:
            self.data_port = reserve_udp_port(self.host)
        if self.position_port is None:
            self.position_port = reserve_udp_port(self.host)
        if self._override is not None:
            self._override("lidar.backend", "real")
            self._override("lidar.bind_host", self.host)
            self._override("lidar.data_port", self.data_port)
            self._override("lidar.position_port", self.position_port)
        self.model = device_model_from_settings(self.settings, caster=self._caster)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self._record_path is not None:
            self._recorder = pcap.PcapWriter(self._record_path)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="plant-lidar", daemon=True)
        self._thread.start()
        log.info(
            "plant lidar: %s return at %.1f packets/s to udp://%s:%d (data), :%d (position)",
            self.settings.emulator.return_mode,
            1.0 / self.model.packet_period_s,
            self.host,
            self.data_port,
            self.position_port,
        )

    def _run(self) -> None:
        try:
            self._send_loop()
        except BaseException as error:  # reported, not lost: the report carries it
            self._error = error
            log.exception("plant lidar stopped")

    def _send_loop(self) -> None:
        model, sock, clock = self.model, self._socket, self._clock
        assert model is not None and sock is not None and self.data_port is not None
        data_target = (self.host, self.data_port)
        position_target = (self.host, self.position_port or 0)
        interval = self.settings.emulator.position_interval_packets_count
        schedule = PacketSchedule(model.packet_period_s, clock())
        self.schedule = schedule
        self._started_s = schedule.start_s
        ahead: deque[bytes] = deque()
        while not self._stop.is_set():
            now = clock()
            send, skip = schedule.due(now)
            if skip:
                skip_ready = min(skip, len(ahead))
                for _ in range(skip_ready):
                    ahead.popleft()
                model.skip_packets(skip - skip_ready)
            for _ in range(send):
                if not ahead:
                    ahead.extend(model.next_data_packets(CAST_AHEAD_PACKETS, now))
                late_ms = (clock() - schedule.next_due_s()) * 1e3
                self.late_ms_max = max(self.late_ms_max, late_ms)
                self._send(sock, ahead.popleft(), data_target, 2368)
                schedule.sent += 1
                self.sent += 1
                if self.sent % interval == 0:
                    position = model.position_packet(time.time())
                    self._send(sock, position, position_target, 8308)
                    self.position_sent += 1
            if not ahead:
                ahead.extend(model.next_data_packets(CAST_AHEAD_PACKETS, now))
            remaining = schedule.next_due_s() - clock()
            if remaining > 0:
                self._stop.wait(remaining)

    def _send(
        self, sock: socket.socket, payload: bytes, target: tuple[str, int], device_port: int
    ) -> None:
        if self.silent:  # a fault: the cable is out
            self.suppressed += 1
            return
        sending_s = time.monotonic()
        try:
            sock.sendto(payload, target)
        except OSError:
            # ENOBUFS and the like: the packet is lost, as on a congested wire.
            self.send_errors += 1
        else:
            if self.on_sent is not None:
                self.on_sent(payload, sending_s)
        if self._recorder is not None:
            # Recorded as the device sends on the robot (its address, broadcast, default
            # ports), so the capture replays with the default settings.
            self._recorder.write_udp(
                time.time_ns(),
                payload,
                ("192.168.1.201", device_port),
                ("255.255.255.255", device_port),
            )

    def stop(self) -> None:
        """Stop sending and close the socket and the recording. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
            self._stopped_s = self._clock()
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None

    def rate_hz(self) -> float:
        """Data packets sent per second over the run so far (nan before the first)."""
        end_s = self._stopped_s if self._thread is None else self._clock()
        elapsed_s = end_s - self._started_s
        return self.sent / elapsed_s if elapsed_s > 0 else float("nan")

    def report(self) -> dict[str, Any]:
        """Packets sent, rate, skips and the error that stopped the emulator, if any."""
        section: dict[str, Any] = {
            "return_mode": self.settings.emulator.return_mode,
            "data_port": self.data_port,
            "position_port": self.position_port,
            "data_packets_sent": self.sent,
            "position_packets_sent": self.position_sent,
            "rate_hz": round(self.rate_hz(), 3) if self.sent else None,
            "skipped_packets": self.schedule.skipped if self.schedule else 0,
            "late_ms_max": round(self.late_ms_max, 3),
            "send_errors": self.send_errors,
        }
        if self._error is not None:
            section["error"] = repr(self._error)
        return section


def add_lidar_emulator(
    plant: Plant,
    settings: LidarSettings,
    *,
    caster: RayCaster | None = None,
    record_path: str | Path | None = None,
) -> Vlp16Emulator:
    """Add the VLP-16 emulator to the plant (call from a scenario's setup); returns it.

    On `start` it reserves two free ports on 127.0.0.1 and points the controller's
    `[lidar]` at them through `plant.override`; the controller's `lidar.backend` must be
    "real" (the default) to receive them.
    """
    emulator = Vlp16Emulator(
        settings, plant.override, caster=caster, record_path=record_path, clock=plant.clock
    )
    plant.add_emulator(emulator)
    return emulator
