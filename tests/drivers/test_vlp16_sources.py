"""VLP-16 sources: driver ↔ emulator over UDP on 127.0.0.1, paced replay, emulated backend,
and the `swagbot decode lidar` output contract."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import velodyne_decoder as vd

from drivers import pcap
from drivers.vlp16 import (
    Vlp16EmulatedSource,
    Vlp16ReplaySource,
    Vlp16UdpSource,
    open_lidar,
)
from drivers.vlp16_codec import PositionPacket, PpsStatus
from drivers.vlp16_device import device_model_from_settings
from swagbot_hw.bench.lidar_plant import Vlp16Emulator, add_lidar_emulator
from swagbot_hw.cli import main as swagbot
from swagbot_hw.config.lidar import LidarSettings
from swagbot_hw.errors import DriverInitError
from swagbot_hw.messages import PointBatch

LOOPBACK = "127.0.0.1"
MOUNTED = {"x_m": 0.3, "y_m": -0.1, "z_m": 1.2, "pitch_deg": 3.0, "yaw_deg": 15.0}
FIXTURE = Path(__file__).parent / "fixtures" / "vlp16_packets.pcap"


class Running:
    """A source running on its own thread, with sinks that record what it delivered."""

    def __init__(self, settings: LidarSettings, **kwargs: object) -> None:
        self.packets: list[PointBatch] = []
        self.rotations: list[PointBatch] = []
        self.positions: list[PositionPacket] = []
        self.source = open_lidar(
            settings,
            self.packets.append,
            rotation_sink=self.rotations.append,
            position_sink=self.positions.append,
        )
        self.source.open()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.source.run, args=(self.stop,), daemon=True)

    def __enter__(self) -> Running:
        self.thread.start()
        return self

    def stop_within_s(self) -> float:
        """Set stop; returns how long `run` took to return."""
        start = time.monotonic()
        self.stop.set()
        self.thread.join(timeout=2.0)
        assert not self.thread.is_alive()
        return time.monotonic() - start

    def __exit__(self, *exc: object) -> None:
        if self.thread.is_alive():
            self.stop_within_s()
        self.source.close()


def udp_settings(**values: object) -> LidarSettings:
    """UDP on 127.0.0.1 only, on free ports unless told otherwise."""
    return LidarSettings(**{"bind_host": LOOPBACK, "data_port": 0, "position_port": 0, **values})


# --- real backend against the plant's emulator -----------------------------------------------


def test_back_to_back_with_the_emulator_over_udp() -> None:
    settings = udp_settings(extrinsic=MOUNTED)
    with Running(settings) as running:
        source = running.source
        assert isinstance(source, Vlp16UdpSource)
        host, data_port = source.data_address
        assert host == LOOPBACK and data_port != 0
        emulator = Vlp16Emulator(
            settings, data_port=data_port, position_port=source.position_address[1]
        )
        emulator.start()
        try:
            time.sleep(1.3)
        finally:
            emulator.stop()
        deadline = time.monotonic() + 2.0
        while source.counters()["data_packets"] < emulator.sent and time.monotonic() < deadline:
            time.sleep(0.01)
        assert running.stop_within_s() < 0.1
    counters = source.counters()
    assert counters["bad_packets"] == 0
    assert counters["decoded_packets"] == emulator.sent
    assert counters["rcvbuf_granted_bytes"]["data"] >= 65536
    # The device's schedule holds 753.5 packets/s: each packet is sent, or skipped and counted
    # where this shared machine stalled the emulator past 50 ms -- never sent in a burst.
    report = emulator.report()
    sent, skipped = report["data_packets_sent"], report["skipped_packets"]
    scheduled_hz = report["rate_hz"] * (sent + skipped) / sent
    assert scheduled_hz == pytest.approx(753.5, rel=0.02), report
    # What arrived, from the driver's own stamps: never faster than the device, and most of it
    # even on a loaded machine (the exact rate is measured in benchmarks/, not asserted here).
    stamps = np.array([batch.stamp_s for batch in running.packets])
    arrival_hz = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 0.5 * 753.5 < arrival_hz < 810, (arrival_hz, report)
    # The scene, in the base frame: ground, the box's front face, a post.
    assert len(running.rotations) >= 10
    points = running.rotations[-1].points
    assert np.abs(points[points["intensity"] == 30]["z_m"]).max() < 0.005
    box = points[points["intensity"] == 90]
    assert np.sum(np.abs(box["x_m"] - 5.5) < 0.005) > 50
    post = points[(points["intensity"] == 150) & (points["z_m"] < 1.79)]
    assert np.abs(np.hypot(post["x_m"] - 3.0, post["y_m"] + 3.0) - 0.25).max() < 0.005
    assert running.positions and running.positions[-1].pps_status == PpsStatus.LOCKED
    assert running.positions[-1].nmea_sentence.startswith("$GPRMC,")


def test_garbage_on_the_ports_is_counted_and_the_stream_recovers() -> None:
    valid = fixture_payloads()[0]
    with Running(udp_settings()) as running:
        source = running.source
        assert isinstance(source, Vlp16UdpSource)
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data, position = source.data_address, source.position_address
        for payload in (b"", b"x" * 100, valid, b"y" * 1500, valid[:-1] + b"\x99", valid):
            sender.sendto(payload, data)
        sender.sendto(b"z" * 100, position)
        sender.sendto(bytes(512), position)
        sender.close()
        deadline = time.monotonic() + 2.0
        while source.counters()["data_packets"] < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert running.stop_within_s() < 0.1
    counters = source.counters()
    assert counters["data_packets"] == 6 and counters["decoded_packets"] == 2
    assert counters["bad_by_reason"]["size"] == 3
    assert counters["bad_by_reason"]["product"] == 1
    assert counters["position_packets"] == 1 and counters["bad_position_packets"] == 1
    assert counters["kernel_drops"]["data"] == 0  # read from /proc/net/udp


def test_a_port_in_use_is_a_driver_init_error_naming_it() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((LOOPBACK, 0))
        port = taken.getsockname()[1]
        source = open_lidar(udp_settings(data_port=port), lambda _b: None)
        with pytest.raises(DriverInitError, match=f"udp://127.0.0.1:{port}"):
            source.open()
        source.close()
        source.close()  # idempotent


def test_emulator_refuses_anything_but_loopback() -> None:
    with pytest.raises(ValueError, match="loopback"):
        Vlp16Emulator(LidarSettings(), host="192.168.1.100")


def test_add_lidar_emulator_points_the_controller_at_its_ports() -> None:
    class FakePlant:
        def __init__(self) -> None:
            self.overrides: dict[str, object] = {}
            self.emulators: list[object] = []
            self.clock = time.monotonic

        def override(self, key: str, value: object) -> None:
            self.overrides[key] = value

        def add_emulator(self, emulator: object) -> None:
            self.emulators.append(emulator)

    plant = FakePlant()
    emulator = add_lidar_emulator(plant, LidarSettings())  # type: ignore[arg-type]
    assert plant.emulators == [emulator]
    emulator.start()
    emulator.stop()
    emulator.stop()
    assert plant.overrides["lidar.bind_host"] == LOOPBACK
    ports = plant.overrides["lidar.data_port"], plant.overrides["lidar.position_port"]
    assert all(isinstance(p, int) and p > 0 for p in ports) and ports[0] != ports[1]
    LidarSettings(data_port=ports[0], position_port=ports[1])  # valid as overrides


# --- replay ----------------------------------------------------------------------------------


def write_capture(path: Path, seconds: float, mode: str = "strongest") -> float:
    """A capture of the device model, `seconds` long; returns its span (s)."""
    settings = LidarSettings(emulator={"return_mode": mode})
    model = device_model_from_settings(settings, utc_s=1000.0)
    count = round(seconds / model.packet_period_s) + 1
    t0_ns = 1_772_362_799_000_000_000
    with pcap.PcapWriter(path) as writer:
        for index, payload in enumerate(model.next_data_packets(count, 0.0)):
            t_ns = t0_ns + round(index * model.packet_period_s * 1e9)
            writer.write_udp(t_ns, payload)
            if index % 14 == 0:
                port = ("192.168.1.201", 8308), ("255.255.255.255", 8308)
                writer.write_udp(t_ns, model.position_packet(1000.0), *port)
    return (count - 1) * model.packet_period_s


def replay(path: Path, **replay_settings: object) -> tuple[Running, float]:
    settings = LidarSettings(backend="replay", replay={"path": str(path), **replay_settings})
    running = Running(settings)
    start = time.monotonic()
    with running:
        running.thread.join(timeout=10.0)
    return running, time.monotonic() - start


def test_paced_replay_takes_the_capture_span(tmp_path: Path) -> None:
    path = tmp_path / "lidar.pcap"
    span_s = write_capture(path, 0.6)
    running, elapsed_s = replay(path)
    source = running.source
    assert isinstance(source, Vlp16ReplaySource) and source.finished
    assert elapsed_s == pytest.approx(span_s, abs=0.08)
    counters = source.counters()
    assert counters["decoded_packets"] == round(span_s / 0.001327104) + 1
    assert counters["gaps"] == 0 and counters["bad_packets"] == 0
    assert counters["position_packets"] > 0 and counters["capture"]["stopped"] == ""
    stamps = np.array([b.stamp_s for b in running.packets])
    assert stamps[-1] - stamps[0] == pytest.approx(span_s, abs=0.05)
    assert len(running.rotations) >= 4


def test_faster_and_unpaced_replay(tmp_path: Path) -> None:
    path = tmp_path / "lidar.pcap"
    span_s = write_capture(path, 0.6, mode="dual")
    _, twice_s = replay(path, speed_ratio=2.0)
    assert twice_s == pytest.approx(span_s / 2, abs=0.06)
    running, unpaced_s = replay(path, pacing="unpaced")
    assert unpaced_s < span_s / 2
    assert running.source.counters()["decoded_packets"] == round(span_s / 0.000663552) + 1
    assert running.source.counters()["last_return_mode"] == "dual"


def test_replay_stops_within_a_tenth_of_a_second(tmp_path: Path) -> None:
    path = tmp_path / "lidar.pcap"
    write_capture(path, 1.0)
    settings = LidarSettings(backend="replay", replay={"path": str(path), "loop": True})
    with Running(settings) as running:
        time.sleep(0.3)
        assert running.stop_within_s() < 0.1
    source = running.source
    assert isinstance(source, Vlp16ReplaySource) and not source.finished


def test_replay_of_a_missing_or_foreign_file_is_a_driver_init_error(tmp_path: Path) -> None:
    for path in (tmp_path / "missing.pcap", Path(__file__)):
        source = open_lidar(
            LidarSettings(backend="replay", replay={"path": str(path)}), lambda _b: None
        )
        with pytest.raises(DriverInitError, match=str(path.name)):
            source.open()


# --- emulated backend ------------------------------------------------------------------------


def test_emulated_backend_runs_the_codec_at_the_device_rate() -> None:
    settings = LidarSettings(backend="emulated", extrinsic=MOUNTED)
    with Running(settings) as running:
        assert isinstance(running.source, Vlp16EmulatedSource)
        time.sleep(0.8)
        assert running.stop_within_s() < 0.1
    counters = running.source.counters()
    assert counters["backend"] == "emulated" and counters["bad_packets"] == 0
    assert counters["decoded_packets"] == pytest.approx(0.8 * 753.5, rel=0.12)
    assert len(running.rotations) >= 6 and running.positions
    points = running.rotations[-1].points
    assert np.sum(np.abs(points[points["intensity"] == 90]["x_m"] - 5.5) < 0.005) > 50


# --- swagbot decode lidar --------------------------------------------------------------------


def fixture_payloads() -> list[bytes]:
    return [datagram.payload for datagram in pcap.read_udp(FIXTURE)]


def decode_lines(capsys: pytest.CaptureFixture[str], *args: str) -> list[dict[str, Any]]:
    assert swagbot(["decode", "lidar", *args]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_decode_contract_on_a_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "lidar.pcap"
    write_capture(path, 0.75)
    lines = decode_lines(capsys, str(path))
    scans, summary = lines[:-1], lines[-1]
    for index, scan in enumerate(scans):
        assert set(scan) == {"scan", "points", "stamp_s", "return_mode"}
        assert scan["scan"] == index and scan["return_mode"] == "strongest"
    stamps = [float(scan["stamp_s"]) for scan in scans]
    assert stamps == sorted(stamps) and stamps[0] > 1.7e9
    assert summary["packets"] == 566 and summary["bad_packets"] == 0
    assert summary["scans"] == len(scans) and summary["partial_scans"] == 2
    # velodyne-decoder cuts between packets, we cut per point: the same points in all, and
    # rotations that differ by at most the packet straddling each cut (here the capture ends
    # just after a cut, which gives us one more, tiny, last rotation).
    theirs = list(vd.read_pcap(str(path), vd.Config(model=vd.Model.VLP16, cut_angle=180.0)))
    assert len(scans) == len(theirs) + 1 and int(scans[-1]["points"]) < 384
    assert sum(len(points) for _, points in theirs) == summary["points"]
    assert sum(int(scan["points"]) for scan in scans) == summary["points"]
    for (stamp, points), scan in zip(theirs, scans, strict=False):
        assert abs(len(points) - int(scan["points"])) < 384
        assert stamp.host == pytest.approx(scan["stamp_s"], abs=1e-5)


def test_decode_fixture_with_and_without_the_forced_model(
    capsys: pytest.CaptureFixture[str],
) -> None:
    auto = decode_lines(capsys, str(FIXTURE))[-1]
    assert auto["packets"] == 7 and auto["bad_packets"] == 2
    assert auto["bad_by_reason"] == {
        "size": 0,
        "block_flag": 1,
        "azimuth": 0,
        "return_mode": 0,
        "product": 1,
    }
    assert auto["position_packets"] == 2
    forced = decode_lines(capsys, str(FIXTURE), "--model", "vlp16")[-1]
    assert forced["bad_packets"] == 1 and forced["product_mismatch"] == 1


def test_decode_of_a_foreign_file_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert swagbot(["decode", "lidar", __file__]) == 2
    assert "not a capture file" in capsys.readouterr().err
