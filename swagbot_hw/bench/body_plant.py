"""The robot's body on the bench: wheel-module state in, true pose out.

The wheel-module emulators (in the controller process with the `emulated` CAN backend, in
their own process with SocketCAN) send their measured steering angles and wheel speeds to
this plant over UDP on 127.0.0.1 — the "axles" between the emulated drives and the emulated
ground (`can.emulator_state_port`, set by `start()`). At `rate_hz` the plant fits the body
twist to them (swerve odometry), applies the configured slip (`control/vehicle_model.py`,
`[sim.vehicle]`) and, with a world, the slope's effects, and integrates the true pose in the
local ENU frame whose origin is the GNSS emulator's origin.

The GNSS and IMU emulators take their trajectory from here (`gnss_point`, `imu_state`), with
noise of the configured size on what they report; the true pose goes only to the report's
`tracking` section and never to the controller. With a world (`heightmap` set), the body
stands on the terrain: GNSS height and IMU roll and pitch follow it, and after the slip the
twist goes through `apply_slope` with the terrain's gradient under the body (`[sim.vehicle]`
`traction_coeff`, `traction_slip_coeff`, `side_creep_ratio`; μ_r from `planning.energy`):
climbing slips more, descending a little less (never faster than the wheels), the surface
speed projects onto the horizontal by cos ε, and a side slope makes the body creep downhill
in proportion to its speed; at rest nothing moves. The pose stays planar (x, y, yaw in the
horizontal plane; the height is the terrain's), and the GNSS antenna sits at the body origin.

Datagrams, little-endian, on the one socket pair (the plant's socket and the sender's):

- module state, emulators → plant: `<d4d4d` = sender's monotonic stamp (s), four steering
  angles (rad), four wheel speeds (m/s), `MODULE_NAMES` order (72 bytes);
- slope reply, plant → the sender's address (from `recvfrom`), one per valid state:
  `<dd` = the stamp of the state it answers (the sender's clock, s), the slope ε along the
  body's direction of travel (rad, signed, uphill positive, 0 at rest or on flat ground,
  as `sim/energy.py`) at the last step (16 bytes). `ModuleStateSender.receive` feeds it to
  the BMS emulator (`BmsEmulator.slope_rad`), which may live in another process.

Either end counts a datagram of the wrong size, with a non-finite field or (a reply) from
another address or with |ε| ≥ π/2, and drops it; nothing raises.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import socket
import struct
import threading
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pymap3d

from control.closed_loop import body_twist
from control.swerve import SwerveDrive
from control.tracker import PathGeometry
from control.vehicle_model import SlipParameters, SlopeParameters, apply_slope, integrate_pose
from drivers.gnss_nmea import FixQuality, TrajectoryPoint
from drivers.orientus_anpp import ImuState
from swagbot_hw.bench.plant import Plant
from swagbot_hw.errors import ConfigError, ConfigProblem

if TYPE_CHECKING:
    from swagbot_hw.sim.terrain import Heightmap

log = logging.getLogger(__name__)

STATE_FORMAT = struct.Struct("<d4d4d")
REPLY_FORMAT = struct.Struct("<dd")


def pack_module_state(stamp_s: float, angles_rad: Any, speeds_mps: Any) -> bytes:
    """One module-state datagram (see the module docstring)."""
    return STATE_FORMAT.pack(stamp_s, *angles_rad, *speeds_mps)


def pack_slope_reply(stamp_s: float, slope_rad: float) -> bytes:
    """One slope-reply datagram (see the module docstring)."""
    return REPLY_FORMAT.pack(stamp_s, slope_rad)


def unpack_slope_reply(data: bytes) -> tuple[float, float]:
    """(stamp (s), slope along travel (rad)) of a slope-reply datagram.

    Raises:
        ValueError: the wrong size, a non-finite field or a slope of π/2 or more.
    """
    if len(data) != REPLY_FORMAT.size:
        raise ValueError(f"slope reply of {len(data)} bytes, not {REPLY_FORMAT.size}")
    stamp_s, slope_rad = REPLY_FORMAT.unpack(data)
    if not (math.isfinite(stamp_s) and math.isfinite(slope_rad)):
        raise ValueError(f"slope reply with a non-finite field ({stamp_s}, {slope_rad})")
    if not abs(slope_rad) < math.pi / 2:
        raise ValueError(f"slope reply of {slope_rad} rad, not within ±π/2")
    return stamp_s, slope_rad


class ModuleStateSender:
    """The emulators' end: sends module states to 127.0.0.1:`port` and takes the plant's slope
    replies (never blocks, never raises: the plant may not be listening).

    `slope_rad` is the newest reply's slope (0 until one arrives; kept when the plant goes
    quiet), `slope_stamp_s` the stamp of the state it answered.
    """

    def __init__(self, port: int) -> None:
        self.port = port
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.setblocking(False)
        self.sent = 0
        self.errors = 0
        self.slope_rad = 0.0
        self.slope_stamp_s = -math.inf
        self.replies = 0
        self.bad_replies = 0

    def send(self, stamp_s: float, angles_rad: Any, speeds_mps: Any) -> None:
        """Send one state."""
        try:
            self._socket.sendto(
                pack_module_state(stamp_s, angles_rad, speeds_mps), ("127.0.0.1", self.port)
            )
            self.sent += 1
        except OSError:
            self.errors += 1

    def receive(self) -> int:
        """Take every waiting slope reply (non-blocking); returns how many were valid.

        A reply updates `slope_rad` unless it answers an older state than the one already
        taken; malformed ones and any from another address than the plant's are counted in
        `bad_replies` and dropped.
        """
        valid = 0
        while True:
            try:
                data, address = self._socket.recvfrom(64)
            except OSError:  # nothing waiting (BlockingIOError), not bound yet, closed
                return valid
            if address[:2] != ("127.0.0.1", self.port):
                self.bad_replies += 1
                continue
            try:
                stamp_s, slope_rad = unpack_slope_reply(data)
            except ValueError:
                self.bad_replies += 1
                continue
            valid += 1
            self.replies += 1
            if stamp_s >= self.slope_stamp_s:
                self.slope_stamp_s, self.slope_rad = stamp_s, slope_rad

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()


class TrackingRecorder:
    """Cross-track and speed error of the true pose against the scenario's reference path.

    Samples count from the first motion (speed above `moving_mps`) until the robot is within
    `end_margin_m` of the path's end, so the start from rest and the stop at the goal do not
    enter the speed figures.
    """

    def __init__(
        self,
        points_m: npt.ArrayLike,
        speed_ref_mps: float,
        moving_mps: float = 0.05,
        end_margin_m: float = 2.0,
        settle_s: float = 3.0,
    ) -> None:
        self.geometry = PathGeometry(points_m)
        self.speed_ref_mps = speed_ref_mps
        self.moving_mps = moving_mps
        self.end_margin_m = end_margin_m
        self.settle_s = settle_s
        self._s_hint = 0.0  # courses start where the robot stands
        self._moving_since_s: float | None = None
        self.cross_track_m: list[float] = []
        self.speed_error_mps: list[float] = []
        self.progress_m = 0.0

    def sample(self, t_s: float, x_m: float, y_m: float, speed_mps: float) -> None:
        """One true state."""
        projection = self.geometry.project(x_m, y_m, self._s_hint, window_m=4.0)
        self._s_hint = projection.s_m
        self.progress_m = projection.s_m
        if self._moving_since_s is None:
            if speed_mps < self.moving_mps:
                return
            self._moving_since_s = t_s
        if projection.s_m > self.geometry.length_m - self.end_margin_m:
            return
        self.cross_track_m.append(projection.cross_track_m)
        if t_s - self._moving_since_s >= self.settle_s:
            self.speed_error_mps.append(speed_mps - self.speed_ref_mps)

    def report(self) -> dict[str, Any]:
        """The `tracking` figures (None where nothing was measured)."""
        cross = np.asarray(self.cross_track_m)
        speed = np.asarray(self.speed_error_mps)
        return {
            "cross_track_m": {
                "rms": round(float(np.sqrt(np.mean(cross**2))), 4) if cross.size else None,
                "max": round(float(np.max(np.abs(cross))), 4) if cross.size else None,
            },
            "speed_error_mps": {
                "rms": round(float(np.sqrt(np.mean(speed**2))), 4) if speed.size else None
            },
            "samples": int(cross.size),
            "progress_m": round(self.progress_m, 2),
            "path_length_m": round(self.geometry.length_m, 2),
        }


class BodyPlant:
    """The robot's true planar motion, on flat ground or a world's terrain (an `Emulator` of
    the plant).

    Raises:
        ConfigError: `sim.vehicle.traction_coeff` not above
            `planning.energy.rolling_friction_coeff` (no traction left to climb with).
    """

    name = "body"

    def __init__(self, plant: Plant) -> None:
        config = plant.config
        settings = config.sim.vehicle
        emulator = config.gnss.emulator
        self.plant = plant
        self.settings = settings
        self.swerve = SwerveDrive.from_settings(config.can)
        self.slip = SlipParameters(
            settings.longitudinal_slip_ratio, settings.yaw_slip_ratio, settings.lateral_slip_s
        )
        rolling = config.planning.energy.rolling_friction_coeff
        if not settings.traction_coeff > rolling:
            raise ConfigError(
                [
                    ConfigProblem(
                        "sim.vehicle.traction_coeff",
                        f"{settings.traction_coeff:g}",
                        "not above planning.energy.rolling_friction_coeff",
                        f"traction_coeff > {rolling:g}",
                    )
                ]
            )
        self.slope = SlopeParameters(
            settings.traction_coeff,
            rolling,
            settings.traction_slip_coeff,
            settings.side_creep_ratio,
        )
        self.origin = (emulator.origin_lat_deg, emulator.origin_lon_deg, emulator.origin_alt_m)
        self.horizontal_sigma_m = emulator.horizontal_sigma_m
        self.quality = FixQuality(emulator.quality)
        self._rng = np.random.default_rng(plant.seed + 7)
        self._lock = threading.Lock()
        # True state: ENU pose, body twist; compass heading of the start from the emulator.
        self.x_m, self.y_m = 0.0, 0.0
        self.yaw_rad = math.remainder(math.pi / 2 - math.radians(emulator.heading_deg), math.tau)
        self.twist = (0.0, 0.0, 0.0)
        #: Slope ε along the direction of travel at the last step (rad, uphill +): the replies'.
        self.slope_along_travel_rad = 0.0
        self.distance_m = 0.0
        self._angles = np.zeros(4)
        self._speeds = np.zeros(4)
        self.states_received = 0
        self.bad_datagrams = 0
        self.replies_sent = 0
        self.reply_errors = 0
        self.tracking: TrackingRecorder | None = None
        self._heightmap: Heightmap | None = None
        self._socket: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def heightmap(self) -> Heightmap | None:
        """The terrain the body stands on (the world sets it): GNSS height, IMU tilt, slope."""
        return self._heightmap

    @heightmap.setter
    def heightmap(self, heightmap: Heightmap | None) -> None:
        if heightmap is not None and not self.slope.holds_at_rest(heightmap.max_slope_tan):
            log.warning(
                "terrain up to %.1f° is steeper than static friction holds (atan μ_t = %.1f°): "
                "the body model does not slide there",
                math.degrees(heightmap.max_slope_rad),
                math.degrees(math.atan(self.slope.traction_coeff)),
            )
        self._heightmap = heightmap

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Listen for module states and tell the controller's emulators where to send them."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        self._socket = sock
        self.plant.override("can.emulator_state_port", sock.getsockname()[1])
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="plant-body", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and close the socket (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def report(self) -> dict[str, Any]:
        """Where the body went (true figures, for the report only)."""
        with self._lock:
            return {
                "pose": {
                    "x_m": round(self.x_m, 3),
                    "y_m": round(self.y_m, 3),
                    "yaw_deg": round(math.degrees(self.yaw_rad), 2),
                },
                "distance_m": round(self.distance_m, 3),
                "module_states_received": self.states_received,
                "bad_datagrams": self.bad_datagrams,
                "slope_replies_sent": self.replies_sent,
                "slope_reply_errors": self.reply_errors,
                "slip": {
                    "longitudinal_ratio": self.slip.longitudinal_ratio,
                    "yaw_ratio": self.slip.yaw_ratio,
                    "lateral_s": self.slip.lateral_s,
                },
                "slope": {
                    "traction_coeff": self.slope.traction_coeff,
                    "rolling_resistance_coeff": self.slope.rolling_resistance_coeff,
                    "traction_slip_coeff": self.slope.traction_slip_coeff,
                    "side_creep_ratio": self.slope.side_creep_ratio,
                },
            }

    # --- the loop ------------------------------------------------------------------------------

    def _receive(self) -> None:
        sock = self._socket
        assert sock is not None
        while True:
            try:
                data, address = sock.recvfrom(256)
            except OSError:  # nothing waiting (BlockingIOError), interrupted, closed
                return
            if len(data) != STATE_FORMAT.size:
                self.bad_datagrams += 1
                continue
            fields = STATE_FORMAT.unpack(data)
            values = np.array(fields[1:])
            if not (math.isfinite(fields[0]) and np.all(np.isfinite(values))):
                self.bad_datagrams += 1
                continue
            self.set_module_state(values[:4], values[4:])
            with self._lock:
                slope_rad = self.slope_along_travel_rad
            try:
                sock.sendto(pack_slope_reply(fields[0], slope_rad), address)
                self.replies_sent += 1
            except OSError:  # the sender went away: its next state is answered again
                self.reply_errors += 1

    def set_module_state(self, angles_rad: npt.ArrayLike, speeds_mps: npt.ArrayLike) -> None:
        """The modules' measured steering angles and wheel speeds (`MODULE_NAMES` order): the
        datagram's content, or the lock-step simulation's modules directly."""
        self._angles = np.asarray(angles_rad, dtype=np.float64)
        self._speeds = np.asarray(speeds_mps, dtype=np.float64)
        self.states_received += 1

    def _run(self) -> None:
        period_s = 1.0 / self.settings.rate_hz
        clock = self.plant.clock
        last_s = clock()
        while not self._stop.is_set():
            assert self._socket is not None
            with contextlib.suppress(OSError, ValueError):
                select.select([self._socket], [], [], period_s)
            self._receive()
            now = clock()
            self.step(now - last_s, now)
            last_s = now

    def step(self, dt_s: float, now_s: float) -> None:
        """Advance the true state by `dt_s` with the latest module state (slip, then the slope
        under the body at the step's start when a heightmap is set)."""
        vx, vy, w = body_twist(self.swerve, self._angles, self._speeds, self.slip)
        heightmap = self._heightmap
        slope_rad = 0.0
        if heightmap is not None:
            x0, y0, yaw0 = self.x_m, self.y_m, self.yaw_rad  # only this thread writes them
            gradient = heightmap.gradient_at(x0, y0)
            gradient_x, gradient_y = float(gradient[0]), float(gradient[1])
            vx, vy, w = apply_slope(vx, vy, w, gradient_x, gradient_y, yaw0, self.slope, self.slip)
            slope_rad = slope_along_travel_rad(vx, vy, yaw0, gradient_x, gradient_y)
        with self._lock:
            self.x_m, self.y_m, self.yaw_rad = integrate_pose(
                self.x_m, self.y_m, self.yaw_rad, vx, vy, w, dt_s
            )
            self.twist = (vx, vy, w)
            self.slope_along_travel_rad = slope_rad
            speed = math.hypot(vx, vy)
            self.distance_m += speed * dt_s
            x, y = self.x_m, self.y_m
        if self.tracking is not None and math.isfinite(self.plant.t0_s):
            self.tracking.sample(now_s - self.plant.t0_s, x, y, speed)

    # --- what the sensors see --------------------------------------------------------------

    def state(self) -> tuple[float, float, float, tuple[float, float, float]]:
        """The true (x, y, yaw, body twist (vx, vy, ω)) now, one consistent snapshot."""
        with self._lock:
            return self.x_m, self.y_m, self.yaw_rad, self.twist

    def _world_velocity(self) -> tuple[float, float, float, float, float]:
        x, y, yaw, (vx, vy, _) = self.state()
        c, s = math.cos(yaw), math.sin(yaw)
        return x, y, yaw, c * vx - s * vy, s * vx + c * vy

    def ground_pose(self, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float, float]:
        """(z, roll, pitch) of the body standing on the terrain at (x, y) (zeros on flat)."""
        if self.heightmap is None:
            return 0.0, 0.0, 0.0
        from swagbot_hw.sim.raycast import Pose

        pose = Pose.on_terrain(self.heightmap, x_m, y_m, yaw_rad)
        return pose.z_m, pose.roll_rad, pose.pitch_rad

    def gnss_point(self, _t_s: float) -> TrajectoryPoint:
        """What the GNSS receiver reports now: the true position with σ-sized noise."""
        x, y, yaw, ve, vn = self._world_velocity()
        sigma = self.horizontal_sigma_m
        noise = self._rng.normal(0.0, sigma, 2)
        lat, lon, alt = pymap3d.enu2geodetic(
            x + noise[0], y + noise[1], self.ground_pose(x, y, yaw)[0], *self.origin, deg=True
        )
        heading = math.degrees(math.pi / 2 - yaw + self._rng.normal(0.0, math.radians(0.1)))
        return TrajectoryPoint(
            float(lat),
            float(lon),
            float(alt),
            speed_mps=math.hypot(ve, vn),
            course_deg=math.degrees(math.atan2(ve, vn)) % 360.0,
            heading_deg=heading % 360.0,
            quality=self.quality,
            horizontal_sigma_m=sigma,
        )

    def imu_state(self, _t_s: float) -> ImuState:
        """What the IMU senses now (NED, body z down), with small gyro and heading noise."""
        x, y, yaw, ve, vn = self._world_velocity()
        w = self.state()[3][2]
        z, roll, pitch = self.ground_pose(x, y, yaw)
        lat, lon, alt = pymap3d.enu2geodetic(x, y, z, *self.origin, deg=True)
        heading = (math.pi / 2 - yaw + self._rng.normal(0.0, math.radians(0.2))) % math.tau
        return ImuState(
            roll_rad=roll,
            pitch_rad=-pitch,  # ANPP: nose up positive; base (about y left): nose down positive
            heading_rad=heading,
            angular_velocity_radps=(0.0, 0.0, -w + self._rng.normal(0.0, 0.002)),
            lat_rad=math.radians(float(lat)),
            lon_rad=math.radians(float(lon)),
            height_m=float(alt),
            velocity_ned_mps=(vn, ve, 0.0),
        )


def slope_along_travel_rad(
    vx_mps: float, vy_mps: float, yaw_rad: float, gradient_x: float, gradient_y: float
) -> float:
    """Slope ε (rad, uphill positive) along the motion of body twist (vx, vy) at yaw `yaw_rad`
    on terrain of ENU gradient (∂h/∂x, ∂h/∂y): atan(∇h · û), 0 at rest (`sim/energy.py`)."""
    speed = math.hypot(vx_mps, vy_mps)
    if speed == 0.0:
        return 0.0
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    east, north = c * vx_mps - s * vy_mps, s * vx_mps + c * vy_mps
    return math.atan((gradient_x * east + gradient_y * north) / speed)


def add_body_plant(plant: Plant) -> BodyPlant:
    """Add the body to the plant (before the GNSS and IMU emulators, which read it)."""
    body = BodyPlant(plant)
    plant.add_emulator(body)
    plant.world["body"] = body
    return body
