"""The controller's lifecycle: start, systemd notify, clean shutdown, task death, signals."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from swagbot_hw.app import Controller
from swagbot_hw.config import load_config
from swagbot_hw.messages import ModuleCommand, WheelCommand
from swagbot_hw.runtime.sd_notify import SystemdNotifier

from .conftest import CONFIG_DIR

DEVICES_OFF = [f"{d}.enabled=false" for d in ("lidar", "camera", "gnss", "imu", "mavlink", "can")]


def bench_config(*sets: str):  # type: ignore[no-untyped-def]
    """The bench config with no devices: these tests are about the controller's own loops."""
    return load_config(CONFIG_DIR / "bench.toml", ["runtime.realtime=false", *DEVICES_OFF, *sets])


class NotifyServer:
    """systemd's end of NOTIFY_SOCKET: reads every datagram as it arrives (the kernel queues
    only ~10 unread datagrams on a unix socket; systemd never lets them pile up)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.messages: list[str] = []
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(path))
        self._socket.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self._socket.recv(4096).decode())
            except TimeoutError:
                continue

    def close(self) -> list[str]:
        time.sleep(0.1)
        self._stop.set()
        self._thread.join()
        self._socket.close()
        return self.messages


@pytest.fixture
def notify_socket(tmp_path: Path):  # type: ignore[no-untyped-def]
    server = NotifyServer(tmp_path / "notify")
    yield server.path, server
    server.close()


def received(server: NotifyServer) -> list[str]:
    return server.close()


def test_start_notify_and_clean_shutdown(notify_socket) -> None:  # type: ignore[no-untyped-def]
    path, server = notify_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"})
    controller = Controller(bench_config("loops.supervisor.rate_hz=20"), notifier=notifier)
    closed: list[str] = []
    controller.add_closer("recording", lambda: closed.append("recording"))
    controller.add_closer("broken", lambda: 1 / 0)
    controller.add_closer("port", lambda: closed.append("port"))
    controller.start()
    time.sleep(0.6)
    names = {p.read_text().strip() for p in Path(f"/proc/{os.getpid()}/task").glob("*/comm")}
    assert {"safety", "control", "supervisor"} <= names  # visible to ps -L, top -H, chrt
    # A fresh, non-zero request just before shutdown: the latch must win over it.
    moving = WheelCommand(controller.clock(), (ModuleCommand(0.1, 1.0),) * 4, "test")  # type: ignore[arg-type]
    controller.wheel_cmd_request.publish(moving)
    controller.request_shutdown("SIGTERM")
    assert controller.shutdown() == 0
    assert closed == ["port", "recording"]  # reverse order; a failing closer stops no other
    final = controller.wheel_cmd.latest()
    assert final is not None and final.max_wheel_speed_mps == 0.0
    state = controller.safety_state.latest()
    assert state is not None and state.stopped
    assert [r.source for r in state.reasons] == ["shutdown"]
    messages = received(server)
    assert messages[0] == "STATUS=mode HOLD; starting"
    assert "READY=1" in messages
    assert messages.index("READY=1") < messages.index("WATCHDOG=1")
    assert "STATUS=mode HOLD; healthy" in messages
    assert messages.count("WATCHDOG=1") >= 3  # every 100 ms while healthy
    assert messages[-1] == "STOPPING=1", messages
    report = controller.report()
    assert set(report["loops"]) == {"safety", "control", "supervisor"}
    assert report["loops"]["control"]["frames"] >= 20
    assert report["topics"]["wheel_cmd"]["count"] >= 40


def test_warns_when_the_supervisor_is_too_slow_for_systemd(
    notify_socket,
    caplog: pytest.LogCaptureFixture,  # type: ignore[no-untyped-def]
) -> None:
    path, _ = notify_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"})
    controller = Controller(bench_config(), notifier=notifier)  # supervisor at 4 Hz
    controller.start()
    controller.request_shutdown("test")
    assert controller.shutdown() == 0
    assert any("raise loops.supervisor.rate_hz or WatchdogSec" in m for m in caplog.messages)


def test_task_death_stops_and_fails(notify_socket) -> None:  # type: ignore[no-untyped-def]
    path, server = notify_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"})
    controller = Controller(bench_config(), notifier=notifier)

    def explode() -> None:
        raise RuntimeError("boom")

    controller.tasks["control"].pre_step_hooks.append(explode)
    controller.start()
    assert controller.wait(5.0)
    assert controller.shutdown_reason == "task control died"
    sources = [e.source for e in controller.latch.events()]
    assert sources[0] == "task:control"
    assert controller.shutdown() == 1
    final = controller.wheel_cmd.latest()
    assert final is not None and final.max_wheel_speed_mps == 0.0
    messages = received(server)
    # Control died on its first frame: never healthy, so never READY and never fed.
    assert "READY=1" not in messages
    assert "WATCHDOG=1" not in messages


def test_swagbot_run_stops_cleanly_on_sigterm(swagbot_cmd: list[str]) -> None:
    process = subprocess.Popen(
        [*swagbot_cmd, "run", "--config", str(CONFIG_DIR / "bench.toml")],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert process.stderr is not None
    started = time.monotonic()
    for line in process.stderr:
        if "controller started" in line:
            break
        assert time.monotonic() - started < 30, "controller did not start"
    process.send_signal(signal.SIGTERM)
    stderr = process.communicate(timeout=10)[1]
    assert process.returncode == 0, stderr
    assert "STOP by shutdown: SIGTERM" in stderr
    assert "controller stopped (SIGTERM), exit code 0" in stderr


def test_effective_config_is_logged_once(swagbot_cmd: list[str]) -> None:
    process = subprocess.Popen(
        [
            *swagbot_cmd,
            "run",
            "--config",
            str(CONFIG_DIR / "bench.toml"),
            "--set",
            "loops.control.rate_hz=25",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert process.stderr is not None
    seen: list[str] = []
    started = time.monotonic()
    try:
        # Wait for the start, not a fixed time: a loaded CI machine takes seconds to import.
        for line in process.stderr:
            seen.append(line)
            if "controller started" in line:
                break
            assert time.monotonic() - started < 60, "controller did not start"
        process.send_signal(signal.SIGINT)
        stderr = "".join(seen) + process.communicate(timeout=30)[1]
    finally:
        if process.poll() is None:
            process.kill()
    lines = [line for line in stderr.splitlines() if "effective config:" in line]
    assert len(lines) == 1
    assert '"control":{"budget_ms":5.0,"cpus":[],"rate_hz":25.0}' in lines[0]


@pytest.mark.parametrize("after_s", [0.3, 1.0])
def test_a_sigint_during_start_up_ends_the_process(swagbot_cmd: list[str], after_s: float) -> None:
    # An operator's ^C while the controller is still being built (seconds on a loaded
    # machine) must end it, not be lost.
    process = subprocess.Popen(
        [*swagbot_cmd, "run", "--config", str(CONFIG_DIR / "bench.toml")],
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(after_s)
    process.send_signal(signal.SIGINT)
    try:
        process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode in (0, -signal.SIGINT, 128 + signal.SIGINT, 1)


def test_manual_joystick_drives_the_emulated_wheels_through_the_gate() -> None:
    from drivers.mavlink_vehicle import ArmRequest, ManualInput, Mode, ModeRequest

    config = load_config(
        CONFIG_DIR / "bench.toml",
        [
            "runtime.realtime=false",
            "camera.enabled=false",
            "lidar.enabled=false",
        ],
    )
    controller = Controller(config)
    controller.start()
    try:
        # Devices up and every watchdog rule healthy: 1 s when quiet, longer when loaded.
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and (
            time.monotonic() < deadline - 14.0 or controller.latch.active
        ):
            time.sleep(0.1)
        assert controller.vehicle.request_arm(ArmRequest(True, "test")).ok
        assert controller.vehicle.request_mode(ModeRequest(Mode.MANUAL, "test")).ok
        # Stick held forward for 4 s (the ramps take 1 s), longer if the wheels lag behind.
        start = time.monotonic()
        while True:
            controller.manual_input.publish(ManualInput(controller.clock(), 1.0, 0.0, 0.0, 0, "t"))
            time.sleep(0.05)
            sent = controller.wheel_cmd.latest()
            status = controller.wheel_status.latest() if controller.wheel_status else None
            elapsed = time.monotonic() - start
            settled = status is not None and all(
                abs(m.wheel_speed_mps - 0.5) < 0.1 for m in status.modules
            )
            if (elapsed > 4.0 and settled) or elapsed > 12.0:
                break
    finally:
        controller.request_shutdown("test")
        assert controller.shutdown() == 0
    assert sent is not None and status is not None
    # Full stick forward = manual.max_speed_mps (0.5 m/s), reached through the gate's ramps.
    assert sent.max_wheel_speed_mps == pytest.approx(0.5, abs=0.02)
    assert all(abs(m.wheel_speed_mps - 0.5) < 0.1 for m in status.modules)
    assert controller.stops.records[-1].source == "shutdown"


def test_a_failsafe_that_falls_behind_stops_the_robot() -> None:
    import numpy as np

    from swagbot_hw.messages import POINT_DTYPE, PointBatch

    config = bench_config("lidar.enabled=true")  # the emulated VLP-16, in-process
    controller = Controller(config)
    assert controller.lidar_packets is not None
    empty = np.zeros(0, dtype=POINT_DTYPE)
    for _ in range(200):  # a burst the fail-safe's 64-packet queue cannot hold
        controller.lidar_packets.publish(PointBatch(controller.clock(), empty))
    controller.start()
    try:
        time.sleep(0.5)
        sources = [r.source for r in controller.latch.reasons()]
        report = controller.report()
    finally:
        controller.request_shutdown("test")
        controller.shutdown()
    assert "watchdog:failsafe_queue" in sources
    # The burst alone drops 136; live packets from the emulated LiDAR may add a few.
    assert report["safety"]["failsafe"]["dropped_packets"] >= 200 - 64
    assert report["safety"]["failsafe"]["max_queue_depth"] == 64


def test_an_unarmed_robot_never_moves() -> None:
    controller = Controller(bench_config())  # no GCS: nothing can arm
    controller.start()
    try:
        for _ in range(50):
            moving = WheelCommand(controller.clock(), (ModuleCommand(0.0, 1.0),) * 4)  # type: ignore[arg-type]
            controller.wheel_cmd_request.publish(moving)
            time.sleep(0.01)
        sent = controller.wheel_cmd.latest()
        state = controller.safety_state.latest()
    finally:
        controller.request_shutdown("test")
        controller.shutdown()
    assert sent is not None and sent.max_wheel_speed_mps == 0.0
    assert state is not None and state.gate_note == "disarmed"


def test_a_live_planner_switch_is_refused_without_a_local_planner_task() -> None:
    from swagbot_hw.config import with_overrides

    controller = Controller(bench_config())  # failsafe_only: no local planner task
    assert controller.local_planning is None
    wanted = with_overrides(controller.config, {"planning.local.planner": "mcts_cv"})
    decision = controller._on_config_changed(wanted, "planning.local.planner")
    assert not decision.ok
    assert "no local planner task runs (started with failsafe_only" in decision.reason
    assert "set planning.local.planner to mcts_cv in the config and restart" in decision.reason
    assert controller.config.planning.local.planner == "failsafe_only"  # unchanged
