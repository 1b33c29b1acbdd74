"""The body plant on slopes, and its slope replies to the CAN emulators' BMS.

Motion: `BodyPlant.step` driven directly (no thread, no sleeps). Replies: real UDP on
127.0.0.1 between the plant's thread and a `ModuleStateSender` (or a test socket playing
one end), waiting only until the datagram has arrived.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from control.vehicle_model import SlopeParameters, apply_slip, apply_slope
from swagbot_hw.bench.body_plant import (
    BodyPlant,
    ModuleStateSender,
    pack_module_state,
    pack_slope_reply,
    unpack_slope_reply,
)
from swagbot_hw.bench.can_plant import BmsEmulator, CanEmulators
from swagbot_hw.bench.plant import Plant
from swagbot_hw.config import SwagbotConfig, load_config
from swagbot_hw.config.can import CanSettings
from swagbot_hw.config.planning import EnergySettings
from swagbot_hw.config.robot import RobotSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.sim.energy import power_model_from_settings
from swagbot_hw.sim.terrain import Heightmap

SIX_DEG_TAN = math.tan(math.radians(6.0))
STRAIGHT = np.zeros(4)
ONE_MPS = np.ones(4)


def wait_until(condition: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    """Poll `condition` every millisecond until it holds (True) or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def body_on(heightmap: Heightmap | None) -> BodyPlant:
    body = BodyPlant(Plant(SwagbotConfig(), seed=0))
    body.heightmap = heightmap
    return body


def plane_along_heading(body: BodyPlant, tan_along: float, tan_left: float = 0.0) -> Heightmap:
    """A plane rising `tan_along` along the body's start heading and `tan_left` to its left."""
    c, s = math.cos(body.yaw_rad), math.sin(body.yaw_rad)
    return Heightmap.plane(
        (200.0, 200.0),
        5.0,
        slope_x=tan_along * c - tan_left * s,
        slope_y=tan_along * s + tan_left * c,
    )


def drive(body: BodyPlant, seconds: float, speeds: np.ndarray = ONE_MPS) -> None:
    body.set_module_state(STRAIGHT, speeds)
    for i in range(round(seconds * 100)):
        body.step(0.01, i * 0.01)


def along_and_left(body: BodyPlant, yaw_rad: float) -> tuple[float, float]:
    """The body's displacement along and to the left of the start heading `yaw_rad`."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * body.x_m + s * body.y_m, -s * body.x_m + c * body.y_m


@pytest.fixture
def running_body() -> Iterator[BodyPlant]:
    body = BodyPlant(Plant(SwagbotConfig(), seed=0))
    body.heightmap = plane_along_heading(body, SIX_DEG_TAN)
    body.start()
    yield body
    body.stop()


def port_of(body: BodyPlant) -> int:
    port = body.plant.controller_overrides["can.emulator_state_port"]
    assert isinstance(port, int)
    return port


# --- motion -----------------------------------------------------------------------------------


def test_driving_straight_uphill_covers_less_than_on_flat_ground() -> None:
    flat, hill = body_on(None), body_on(None)
    hill.heightmap = plane_along_heading(hill, SIX_DEG_TAN)
    yaw = flat.yaw_rad
    drive(flat, 10.0)
    drive(hill, 10.0)
    flat_along, flat_left = along_and_left(flat, yaw)
    hill_along, hill_left = along_and_left(hill, yaw)
    assert flat_along == pytest.approx(9.5)  # the configured 5 % slip
    slip = hill.slip
    expected = apply_slope(
        *apply_slip(1.0, 0.0, 0.0, slip), SIX_DEG_TAN, 0.0, 0.0, hill.slope, slip
    )
    assert hill_along == pytest.approx(10.0 * expected[0], rel=1e-9)
    assert hill_along < 0.98 * flat_along
    assert abs(hill_left) < 1e-9 and abs(flat_left) < 1e-9  # straight up: no creep
    assert hill.slope_along_travel_rad == pytest.approx(math.radians(6.0))
    assert flat.slope_along_travel_rad == 0.0


def test_driving_downhill_is_never_faster_than_the_wheels() -> None:
    down = body_on(None)
    yaw = down.yaw_rad
    down.heightmap = plane_along_heading(down, -SIX_DEG_TAN)
    drive(down, 10.0)
    along, _ = along_and_left(down, yaw)
    assert 9.5 < along / math.cos(math.radians(6.0)) <= 10.0  # less slip, not below the wheels
    assert down.slope_along_travel_rad == pytest.approx(-math.radians(6.0))


def test_a_side_slope_drifts_the_body_downhill() -> None:
    body = body_on(None)
    yaw = body.yaw_rad
    body.heightmap = plane_along_heading(body, 0.0, tan_left=SIX_DEG_TAN)  # rising to the left
    drive(body, 10.0)
    along, left = along_and_left(body, yaw)
    assert along == pytest.approx(9.5, rel=1e-6)
    creep_m = 10.0 * body.slope.side_creep_ratio * 0.95 * math.sin(math.radians(6.0))
    assert left == pytest.approx(-creep_m, rel=0.01)  # to the right: downhill
    assert body.slope_along_travel_rad == pytest.approx(0.0, abs=0.03)


def test_at_rest_on_a_slope_the_body_does_not_move() -> None:
    body = body_on(None)
    body.heightmap = plane_along_heading(body, SIX_DEG_TAN, SIX_DEG_TAN)
    drive(body, 2.0, speeds=np.zeros(4))
    assert (body.x_m, body.y_m, body.distance_m) == (0.0, 0.0, 0.0)
    assert body.slope_along_travel_rad == 0.0


def test_traction_below_rolling_resistance_is_a_config_error(write_toml) -> None:
    path: Path = write_toml(
        "a.toml",
        "[sim.vehicle]\ntraction_coeff = 0.3\n[planning.energy]\nrolling_friction_coeff = 0.4\n",
    )
    with pytest.raises(ConfigError) as caught:
        BodyPlant(Plant(load_config(path), seed=0))
    (problem,) = caught.value.problems
    assert problem.path == "sim.vehicle.traction_coeff"


def test_terrain_steeper_than_static_friction_is_announced(
    caplog: pytest.LogCaptureFixture,
) -> None:
    body = body_on(None)
    with caplog.at_level(logging.WARNING, logger="swagbot_hw.bench.body_plant"):
        body.heightmap = Heightmap.plane((20.0, 20.0), 1.0, slope_x=0.7)
    assert "steeper than static friction holds" in caplog.text
    assert body.slope == SlopeParameters()  # the defaults: μ_t 0.6 holds up to 31°


# --- the slope reply ------------------------------------------------------------------------


def test_slope_reply_codec() -> None:
    data = pack_slope_reply(12.5, -0.1)
    assert data == struct.pack("<dd", 12.5, -0.1) and len(data) == 16
    assert unpack_slope_reply(data) == (12.5, -0.1)
    for bad in (data[:15], data + b"\0", struct.pack("<dd", math.nan, 0.0)):
        with pytest.raises(ValueError):
            unpack_slope_reply(bad)
    for slope in (math.inf, 2.0):
        with pytest.raises(ValueError):
            unpack_slope_reply(struct.pack("<dd", 1.0, slope))


def test_the_reply_reaches_the_sender_and_sets_the_bms_slope(running_body: BodyPlant) -> None:
    sender = ModuleStateSender(port_of(running_body))
    try:
        stamps: list[float] = []

        def climbing() -> bool:
            stamps.append(time.monotonic())
            sender.send(stamps[-1], STRAIGHT, ONE_MPS)
            sender.receive()
            return sender.slope_rad > 0.0

        assert wait_until(climbing)
        assert sender.slope_rad == pytest.approx(math.radians(6.0))
        assert sender.slope_stamp_s in stamps and sender.bad_replies == 0
        robot, energy = RobotSettings(), EnergySettings()
        bms = BmsEmulator(robot, energy)
        bms.slope_rad = sender.slope_rad
        model = power_model_from_settings(energy, robot.mass_kg)
        assert bms.power(1.0) == pytest.approx(model.power_w(1.0, math.radians(6.0)), rel=1e-9)
        eps = math.radians(6.0)  # P = (sin ε + μ cos ε)·m·g·v + P_static, spelt out
        assert bms.power(1.0) == pytest.approx(
            (math.sin(eps) + 0.0767 * math.cos(eps)) * 220.6 * 9.81 + 203.0
        )
        assert running_body.report()["slope_replies_sent"] >= 1
    finally:
        sender.close()


def test_the_can_emulators_feed_the_reply_to_their_bms() -> None:
    # A test socket plays the body plant: it answers the emulators' states with ε = 0.1 rad.
    plant_end = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plant_end.bind(("127.0.0.1", 0))
    plant_end.settimeout(2.0)
    settings = CanSettings(
        interface=f"virtual:slope-{uuid.uuid4().hex[:8]}",
        emulator_state_port=plant_end.getsockname()[1],
    )
    emulators = CanEmulators(settings)
    emulators.start()
    try:
        data, address = plant_end.recvfrom(256)
        stamp_s = struct.unpack("<d4d4d", data)[0]
        plant_end.sendto(b"garbage", address)
        plant_end.sendto(pack_slope_reply(stamp_s, 0.1), address)
        assert wait_until(lambda: emulators.bms.slope_rad == 0.1)
        assert wait_until(lambda: emulators.report()["battery"]["bad_slope_replies"] == 1)
        battery = emulators.report()["battery"]
        assert (battery["slope_rad"], battery["slope_replies"]) == (0.1, 1)
        model = power_model_from_settings(EnergySettings(), RobotSettings().mass_kg)
        assert emulators.bms.power(0.8) == pytest.approx(model.power_w(0.8, 0.1), rel=1e-9)
    finally:
        emulators.stop()
        plant_end.close()


def test_the_real_pair_talks_and_a_body_at_rest_has_no_slope(running_body: BodyPlant) -> None:
    settings = CanSettings(
        interface=f"virtual:slope-{uuid.uuid4().hex[:8]}", emulator_state_port=port_of(running_body)
    )
    emulators = CanEmulators(settings)
    emulators.start()
    try:
        assert wait_until(lambda: emulators.report()["battery"]["slope_replies"] >= 3)
        assert emulators.bms.slope_rad == 0.0  # on 6°, but standing still: no direction
        assert emulators.report()["battery"]["bad_slope_replies"] == 0
        assert running_body.report()["bad_datagrams"] == 0
    finally:
        emulators.stop()


def test_garbage_to_the_plant_is_counted_and_not_answered(running_body: BodyPlant) -> None:
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.setblocking(False)
    try:
        port = port_of(running_body)
        nan_stamp = pack_module_state(math.nan, STRAIGHT, ONE_MPS)
        nan_speed = pack_module_state(1.0, STRAIGHT, [1.0, math.inf, 1.0, 1.0])
        for garbage in (b"", b"x" * 71, b"x" * 73, nan_stamp, nan_speed):
            client.sendto(garbage, ("127.0.0.1", port))
        assert wait_until(lambda: running_body.bad_datagrams == 5)
        with pytest.raises(BlockingIOError):
            client.recv(64)  # none of them answered
        client.sendto(pack_module_state(7.0, STRAIGHT, ONE_MPS), ("127.0.0.1", port))
        client.setblocking(True)
        client.settimeout(2.0)
        assert unpack_slope_reply(client.recv(64))[0] == 7.0  # the thread lives on
        assert running_body.states_received == 1
    finally:
        client.close()


def test_garbage_replies_are_counted_and_ignored() -> None:
    plant_end = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plant_end.bind(("127.0.0.1", 0))
    plant_end.settimeout(2.0)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender = ModuleStateSender(plant_end.getsockname()[1])
    try:
        assert sender.receive() == 0  # not bound yet: nothing, no error
        sender.send(5.0, STRAIGHT, ONE_MPS)
        _, address = plant_end.recvfrom(256)
        for garbage in (
            b"",
            b"x" * 15,
            b"x" * 17,
            struct.pack("<dd", math.nan, 0.1),
            struct.pack("<dd", 5.0, math.inf),
            struct.pack("<dd", 5.0, 2.0),
        ):
            plant_end.sendto(garbage, address)
        stranger.sendto(pack_slope_reply(5.0, 0.2), address)  # right shape, wrong sender
        plant_end.sendto(pack_slope_reply(5.0, 0.05), address)
        plant_end.sendto(pack_slope_reply(4.0, 0.3), address)  # answers an older state
        taken = 0

        def all_in() -> bool:
            nonlocal taken
            taken += sender.receive()
            return taken + sender.bad_replies == 9

        assert wait_until(all_in)
        assert (taken, sender.replies, sender.bad_replies) == (2, 2, 7)
        assert (sender.slope_stamp_s, sender.slope_rad) == (5.0, 0.05)
    finally:
        sender.close()
        stranger.close()
        plant_end.close()
