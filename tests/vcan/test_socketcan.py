"""The real SocketCAN path on `vcan0`: two processes, the kernel's BCM, ENOBUFS and bursts.

Run inside the VM by `make vcan` (one pytest session; Python is slow under TCG, so timing
margins here are wide and processes are forked from this one rather than spawned).
"""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pytest
from can.interfaces.socketcan import CyclicSendTask

from control.swerve import SwerveDrive
from drivers.wheel_can import WheelModulesCan
from swagbot_hw.bench.can_plant import CanEmulatorProcess, CanEmulators
from swagbot_hw.config.can import CanSettings
from swagbot_hw.messages import WheelCommand, WheelStatus

SETTINGS = CanSettings(interface="socketcan:vcan0", steering_mode="holonomic")
PERIOD_S = 0.01


def latest_status(samples: list[Any]) -> WheelStatus | None:
    return next((s for s in reversed(samples) if isinstance(s, WheelStatus)), None)


def drive(
    driver: WheelModulesCan,
    swerve: SwerveDrive,
    samples: list[Any],
    twist: tuple[float, float, float],
    duration_s: float,
) -> None:
    start = deadline = time.monotonic()
    while time.monotonic() - start < duration_s:
        status = latest_status(samples)
        angles = np.zeros(4) if status is None else [m.steer_angle_rad for m in status.modules]
        driver.send_command(swerve.setpoints(*twist, angles).to_command(time.monotonic()))
        deadline += PERIOD_S
        time.sleep(max(0.0, deadline - time.monotonic()))


def test_driver_and_emulators_in_two_processes(vcan0: str) -> None:
    # Fork the emulator process first, while this process has no threads of its own.
    emulators = CanEmulatorProcess(SETTINGS, context="fork", start_timeout_s=60.0)
    emulators.start()
    samples: list[Any] = []
    driver = WheelModulesCan(SETTINGS, samples.append)
    try:
        driver.open()
        swerve = SwerveDrive.from_settings(SETTINGS)
        twist = (0.5, 0.2, 0.2)
        drive(driver, swerve, samples, twist, 3.0)
        # A TCG guest that stalls past the modules' 100 ms command deadline has them stop
        # (command_timeout) for a moment: one CI run read a zero twist right at 3 s. Keep
        # driving and read again, for up to 5 s more; a transport bug never matches.
        for _ in range(10):
            status = latest_status(samples)
            assert status is not None
            odometry = swerve.odometry_from_status(status)
            got = (odometry.twist.vx_mps, odometry.twist.vy_mps, odometry.twist.yaw_rate_radps)
            if got == pytest.approx(twist, abs=0.05):
                break
            drive(driver, swerve, samples, twist, 0.5)
        assert got == pytest.approx(twist, abs=0.05), odometry
        # Under TCG the guest may miss a 100 ms command deadline now and then (the module
        # then reports command_timeout) or stall a status frame past the 50 ms freshness
        # limit for a moment. A transport bug stays: ask again for up to 1 s.
        for _ in range(20):
            now = time.monotonic()
            checks = {name: check(now) for name, (check, _critical) in driver.checks().items()}
            modules_ok = all(
                checks[f"can:module:{name}"][0]
                or checks[f"can:module:{name}"][1] == f"{name} reports faults: command_timeout"
                for name in ("FL", "FR", "RL", "RR")
            )
            if modules_ok and checks["can:link"] == (True, "error-active"):
                break
            drive(driver, swerve, samples, twist, 0.05)
        assert checks["can:link"] == (True, "error-active") and checks["can:estop"][0], checks
        assert modules_ok, checks
        counters = driver.counters()
        assert counters["bus"]["interface"] == "socketcan:vcan0"
        assert counters["errors"]["rejected"] == {} and counters["tx"]["frames"] > 100

        emulators.module_fault("RR", "silent", 30.0)
        drive(driver, swerve, samples, twist, 0.5)
        ok, detail = driver.checks()["can:module:RR"][0](time.monotonic())
        assert not ok and "WM_RR_Status stale" in detail

        # Long enough to be seen even when the guest's receive thread lags (TCG is slow).
        emulators.bus_off(2.0)
        link = driver.checks()["can:link"][0]
        deadline = time.monotonic() + 5.0
        # Seen either as the link's state or, if the guest polled only after it cleared, in
        # the counters (the detection is what matters; recovery is checked below).
        while not (
            link(time.monotonic())[1].startswith("bus-off")
            or driver.counters()["errors"]["bus_off"] >= 1
        ):
            assert time.monotonic() < deadline, ("bus-off never reported", driver.counters())
            drive(driver, swerve, samples, twist, 0.05)
        while not link(time.monotonic())[0]:
            assert time.monotonic() < deadline + 6.0, "bus never restarted"
            drive(driver, swerve, samples, twist, 0.05)
        assert driver.counters()["errors"]["bus_off"] == 1
    finally:
        driver.close()
        emulators.stop()
    report = emulators.report()
    assert report["commands_accepted"] > 100 and report["commands_rejected"] == {}


def test_the_heartbeat_is_a_kernel_bcm_task_that_outlives_a_python_stall(vcan0: str) -> None:
    listener = can.Bus(interface="socketcan", channel=vcan0)
    driver = WheelModulesCan(SETTINGS, lambda _s: None)
    heartbeat = driver.protocol.controller_heartbeat
    assert heartbeat is not None
    try:
        driver.open()
        assert isinstance(driver._heartbeat_task, CyclicSendTask)  # the kernel's BCM
        stall_end = time.monotonic() + 1.0
        total = 0
        while time.monotonic() < stall_end:  # pure Python holding the GIL for a second
            total += 1
        stamps = []
        while (message := listener.recv(0.0)) is not None:  # what queued during the stall
            if message.arbitration_id == heartbeat.frame_id:
                stamps.append(message.timestamp)  # kernel receive time
        gaps = np.diff(stamps)
        assert len(stamps) >= 9, stamps
        assert np.median(gaps) == pytest.approx(0.1, abs=0.02)
    finally:
        driver.close()
        listener.shutdown()
    assert total > 0


@pytest.fixture
def tc(vcan0: str) -> Iterator[str]:
    """The `tc` binary; whatever a test leaves on vcan0's root qdisc is removed after it."""
    path = shutil.which("tc")
    if path is None:
        pytest.fail("tc (iproute2) is needed to throttle vcan0")
    yield path
    subprocess.run([path, "qdisc", "del", "dev", vcan0, "root"], capture_output=True, check=False)


def test_enobufs_is_counted_and_never_blocks_the_caller(vcan0: str, tc: str) -> None:
    driver = WheelModulesCan(SETTINGS, lambda _s: None)
    try:
        driver.open()
        # A queue of 160 bytes (10 frames) that drains one frame in 16 s: a stuck bus.
        throttle = [tc, "qdisc", "replace", "dev", vcan0, "root", "tbf", "rate", "8bit"]
        subprocess.run([*throttle, "burst", "160", "limit", "160"], check=True)
        command = WheelCommand.stopped(time.monotonic())
        longest_s = 0.0
        for _ in range(100):
            start = time.perf_counter()
            driver.send_command(command)
            longest_s = max(longest_s, time.perf_counter() - start)
        tx = driver.counters()["tx"]
        assert tx["dropped_enobufs"] >= 370, tx  # ~20 frames fit (burst + queue), then ENOBUFS
        assert longest_s < 0.05  # one tick's four sends, dropped at once (generous for TCG)
        assert driver.counters()["bus"]["link"] == "up"
        ok, detail = driver.checks()["can:link"][0](time.monotonic() + 1.0)
        assert not ok and detail.startswith("tx blocked")
        subprocess.run([tc, "qdisc", "del", "dev", vcan0, "root"], check=True)
        sent = tx["frames"]
        driver.send_command(command)
        assert driver.counters()["tx"]["frames"] == sent + 4
    finally:
        driver.close()


def test_the_enobufs_storm_fault_throttles_and_restores_the_link(vcan0: str, tc: str) -> None:
    emulators = CanEmulators(SETTINGS)
    driver = WheelModulesCan(SETTINGS, lambda _s: None)
    try:
        emulators.start()
        driver.open()
        assert emulators.enobufs_storm(0.5)
        for _ in range(20):
            driver.send_command(WheelCommand.stopped(time.monotonic()))
            time.sleep(PERIOD_S)
        assert driver.counters()["tx"]["dropped_enobufs"] > 0
        time.sleep(1.0)  # the emulators remove the qdisc after 0.5 s
        qdisc = subprocess.run(
            [tc, "qdisc", "show", "dev", vcan0], capture_output=True, text=True, check=True
        )
        assert "tbf" not in qdisc.stdout
    finally:
        driver.close()
        emulators.stop()


def test_paced_bursts_arrive_whole_and_unpaced_ones_overflow_the_receiver(vcan0: str) -> None:
    sender = can.Bus(interface="socketcan", channel=vcan0)
    receiver = can.Bus(interface="socketcan", channel=vcan0)
    try:
        received: list[int] = []
        done = threading.Event()

        def read() -> None:
            while not done.is_set() or len(received) < 1000:
                message = receiver.recv(0.5)
                if message is None:
                    return
                received.append(message.data[0] | message.data[1] << 8)

        reader = threading.Thread(target=read)
        reader.start()
        for chunk in range(20):  # 20 × 50 frames, waiting for the reader between chunks
            for index in range(chunk * 50, chunk * 50 + 50):
                data = bytes([index & 0xFF, index >> 8])
                sender.send(can.Message(arbitration_id=0x123, data=data, is_extended_id=False))
            while len(received) < chunk * 50 + 50 and reader.is_alive():
                time.sleep(0.001)
        done.set()
        reader.join(5.0)
        assert received == list(range(1000))

        for _ in range(1000):  # nobody reads meanwhile: the receive buffer overflows
            sender.send(can.Message(arbitration_id=0x124, data=b"\x00", is_extended_id=False))
        kept = 0
        while receiver.recv(0.2) is not None:
            kept += 1
        assert 100 < kept < 1000, kept
    finally:
        sender.shutdown()
        receiver.shutdown()
