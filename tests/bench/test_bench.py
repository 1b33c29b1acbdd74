"""`swagbot bench`: the contract's options, the report's measured figures, faults, exit codes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from swagbot_hw.cli import main as cli_main

from ..conftest import CONFIG_DIR


def bench(
    swagbot_cmd: list[str], *args: str, timeout_s: float = 90
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*swagbot_cmd, "bench", "--config", str(CONFIG_DIR / "bench.toml"), *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


@pytest.mark.realtime
def test_idle_report_comes_from_the_loops_own_measurements(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--scenario",
        "idle",
        "--duration",
        "3",
        "--seed",
        "7",
        "--report",
        str(report_path),
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    assert (report["scenario"], report["seed"]) == ("idle", 7)
    assert 3.0 <= report["duration_s"] < 4.0
    control = report["loops"]["control"]
    assert control["nominal_rate_hz"] == 50.0
    assert 45.0 < control["rate_hz"] < 55.0
    assert 18.0 < control["period_ms"]["p50"] < 22.0
    assert control["period_ms"]["p50"] <= control["period_ms"]["p99"] <= control["period_ms"]["max"]
    # One wheel command request per control frame: the loop's own count is the topic's count.
    assert abs(control["frames"] - report["topics"]["wheel_cmd_request"]["count"]) <= 1
    assert abs(report["loops"]["safety"]["frames"] - report["topics"]["wheel_cmd"]["count"]) <= 2
    assert set(report["topics"]["wheel_cmd"]) == {"count", "rate_hz", "max_age_ms"}
    assert "bench: scenario idle" in result.stdout
    assert "control" in result.stdout


@pytest.mark.realtime
def test_control_stall_is_counted_and_resynced(swagbot_cmd: list[str], tmp_path: Path) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--duration",
        "3",
        "--fault",
        "control_stall@1:0.5",
        "--report",
        str(report_path),
    )
    assert result.returncode == 0, result.stderr
    control = json.loads(report_path.read_text())["loops"]["control"]
    assert control["overruns"] == 1
    # 0.5 s of 20 ms frames are skipped, not run in a catch-up burst (a loaded machine may
    # oversleep a little).
    assert 23 <= control["skipped_frames"] <= 30
    assert control["period_ms"]["max"] > 500.0


def test_control_exception_fails_the_run(swagbot_cmd: list[str], tmp_path: Path) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--duration",
        "10",
        "--fault",
        "control_exception@1",
        "--report",
        str(report_path),
    )
    assert result.returncode == 1
    assert "task control died" in result.stderr
    assert "RuntimeError: injected fault control_exception" in result.stderr
    report = json.loads(report_path.read_text())
    assert report["duration_s"] < 5.0  # ended when the controller did, not at --duration


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nowhere"], "--scenario nowhere: unknown scenario (available: crowd, idle"),
        (["--fault", "meteor@1"], "--fault meteor@1: unknown fault"),
        (["--fault", "control_stall"], "expected NAME@T[:D]"),
        (["--fault", "control_stall@x"], "T and D must be numbers"),
        (["--duration", "5", "--fault", "control_stall@9"], "is not inside the run"),
        (["--duration", "0"], "--duration 0: must be > 0"),
        (["--seed", "-1"], "--seed -1"),
        (["--set", "loops.control.rate_hz=-1"], "loops.control.rate_hz: -1 — out of range"),
    ],
)
def test_bad_arguments_exit_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # In this process: the console script's exit code is `main`'s return value (a process per
    # case spent seconds importing; test_list_faults_and_scenarios runs the real entry point).
    code: int | str | None
    try:
        code = cli_main(["bench", "--config", str(CONFIG_DIR / "bench.toml"), *args])
    except SystemExit as stop:  # argparse's own refusals
        code = stop.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_list_faults_and_scenarios(swagbot_cmd: list[str]) -> None:
    faults = bench(swagbot_cmd, "--list-faults", timeout_s=30)
    assert faults.returncode == 0
    assert "control_stall [controller] (default D 0.5 s)" in faults.stdout
    assert "reaction:" in faults.stdout
    scenarios = bench(swagbot_cmd, "--list-scenarios", timeout_s=30)
    names = [line.split(":")[0] for line in scenarios.stdout.splitlines()]
    assert {"idle", "static", "straight", "track", "obstacle", "crowd", "mission"} <= set(names)
    assert names == sorted(names)


@pytest.mark.realtime
def test_static_scenario_shows_every_device_at_its_rate(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd, "--scenario", "static", "--duration", "4", "--report", str(report_path)
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    topics = report["topics"]
    assert 680 < topics["lidar_packets"]["rate_hz"] < 830  # ≈754 packets/s
    assert 9.0 < topics["lidar_rotations"]["rate_hz"] < 11.0
    assert 9.0 < topics["gnss"]["rate_hz"] < 11.0  # gnss.rate_hz = 10
    assert 45.0 < topics["imu_system_state"]["rate_hz"] < 55.0  # packets.system_state 50 Hz
    assert 8.0 < topics["camera_frames"]["rate_hz"] < 12.0
    drivers = report["drivers"]
    assert drivers["lidar"]["bad_packets"] == 0 and drivers["lidar"]["backend"] == "real"
    assert drivers["gnss"]["checksum_errors"] == 0 and drivers["gnss"]["fixes"] > 30
    assert drivers["imu"]["crc_errors"] == 0
    assert all(d["failures"] == 0 for d in drivers.values())
    # The static scene keeps its objects outside the fail-safe area: no stop but shutdown.
    assert "STOP by failsafe" not in result.stderr


@pytest.mark.realtime
def test_obstacle_popup_stops_and_releases_with_measured_latency(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--scenario",
        "static",
        "--duration",
        "5",
        "--fault",
        "obstacle_popup@1.5:1",
        "--report",
        str(report_path),
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    failsafe = [e for e in report["safety"]["events"] if e["source"] == "failsafe"]
    assert [e["action"] for e in failsafe] == ["trip", "clear"]
    trip, clear = failsafe
    assert trip["reason"] == "obstacle in fail-safe area"
    assert 1.5 <= trip["t_s"] < 1.7
    assert trip["time_to_zero_speed_s"] is not None
    assert clear["t_s"] - trip["t_s"] >= 1.0  # held for clear_hold_s after the box went
    latency = report["latency_ms"]["failsafe_packet_to_stop"]
    assert latency["n"] == 1
    assert 0.0 < latency["max"] < 100.0  # measured figure; the goal (p99 ≤ 5 ms) is a benchmark


@pytest.mark.realtime
def test_obstacle_scenario_holds_the_stop(swagbot_cmd: list[str], tmp_path: Path) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd, "--scenario", "obstacle", "--duration", "3", "--report", str(report_path)
    )
    assert result.returncode == 0, result.stderr
    events = json.loads(report_path.read_text())["safety"]["events"]
    failsafe = [e for e in events if e["source"] == "failsafe"]
    assert [e["action"] for e in failsafe] == ["trip"]  # never released while the box stands
    assert failsafe[0]["t_s"] < 0.5


def test_obstacle_popup_needs_the_lidar_emulator(swagbot_cmd: list[str]) -> None:
    result = bench(
        swagbot_cmd, "--scenario", "idle", "--duration", "3", "--fault", "obstacle_popup@1"
    )
    assert result.returncode != 0


@pytest.mark.realtime
def test_silent_wheel_module_trips_the_watchdog_and_recovers(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--scenario",
        "static",
        "--duration",
        "7",  # clear due at ~3.5 s: the margin is for a loaded machine's slow status frames
        "--fault",
        "can_silent_module@1.5:1",
        "--report",
        str(report_path),
    )
    assert result.returncode == 0, result.stderr
    events = json.loads(report_path.read_text())["safety"]["events"]
    modules = [e for e in events if e["source"] == "watchdog:wheel_modules"]
    assert [e["action"] for e in modules] == ["trip", "clear"]
    trip, clear = modules
    assert "can:module:FL" in trip["reason"]
    assert 1.5 < trip["t_s"] < 2.0  # 50 ms status timeout + 0.2 s persistence
    assert clear["t_s"] - trip["t_s"] > 1.0  # silent for 1 s, then healthy for recover_s
    # The e-stop relay's status is checked like any source: it must never have tripped here.
    assert not any(e["source"] == "watchdog:estop" and e["t_s"] > 0.5 for e in events)


def test_record_writes_what_crossed_the_wires(
    swagbot_cmd: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    record = tmp_path / "rec"
    result = bench(swagbot_cmd, "--scenario", "static", "--duration", "3", "--record", str(record))
    assert result.returncode == 0, result.stderr
    names = {p.name for p in record.iterdir()}
    assert {"lidar.pcap", "gnss.nmea", "imu.anpp", "can.log", "mavlink.tlog"} <= names
    for kind, name in (
        ("lidar", "lidar.pcap"),
        ("nmea", "gnss.nmea"),
        ("anpp", "imu.anpp"),
        ("can", "can.log"),
    ):
        code = cli_main(["decode", kind, str(record / name)])  # `swagbot decode`, in-process
        decoded = capsys.readouterr()
        assert code == 0, (kind, decoded.err)
        assert len(decoded.out.splitlines()) > 2, kind
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(record / "mavlink.tlog"))
    assert tlog.recv_match(type="HEARTBEAT", blocking=False) is not None


@pytest.mark.realtime
def test_sensor_dropouts_and_estop_each_stop_with_their_named_reason(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--scenario",
        "static",
        "--duration",
        "9",
        "--fault",
        "lidar_dropout@1:1",
        "--fault",
        "imu_stale@3.5:2",
        "--fault",
        "estop@7:0.5",
        "--report",
        str(report_path),
    )
    assert result.returncode == 0, result.stderr
    events = json.loads(report_path.read_text())["safety"]["events"]

    def first(source: str, action: str) -> dict[str, object]:
        return next(e for e in events if e["source"] == source and e["action"] == action)

    lidar = first("watchdog:lidar", "trip")
    assert 1.5 < float(lidar["t_s"]) < 2.0  # 0.5 s without packets + 0.2 s persistence
    assert float(first("watchdog:lidar", "clear")["t_s"]) > 2.5
    assert float(first("watchdog:imu", "slow")["t_s"]) < float(first("watchdog:imu", "trip")["t_s"])
    assert "button pressed" in str(first("watchdog:estop", "trip")["reason"])
    assert all(e["time_to_zero_speed_s"] is not None for e in events if e["action"] == "trip")


@pytest.mark.realtime
def test_gnss_loss_slows_and_critical_battery_disarms(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report_path = tmp_path / "r.json"
    result = bench(
        swagbot_cmd,
        "--scenario",
        "static",
        "--duration",
        "6",
        "--fault",
        "gnss_loss@1:2",
        "--fault",
        "battery_critical@2.5",
        "--report",
        str(report_path),
    )
    assert result.returncode == 0, result.stderr
    events = json.loads(report_path.read_text())["safety"]["events"]
    gnss = [e for e in events if e["source"] == "watchdog:gnss"]
    assert gnss and gnss[0]["action"] == "slow"  # 2 s < gnss_stop_after_s: never a stop
    assert 1.9 < float(gnss[0]["t_s"]) < 2.6  # 10 periods at 10 Hz + 0.2 s persistence
    battery = [e for e in events if e["source"] == "watchdog:battery"]
    assert battery and battery[0]["action"] == "trip"
    assert "state of charge 2%" in str(battery[0]["reason"])
    assert 4.3 < float(battery[0]["t_s"]) < 5.5  # low for 2 s (10 × persist) before acting
