"""GNSS + IMU + wheel-odometry fusion: an extended Kalman filter on the plane (`Pose` in `local`).

Frames: `local` is ENU (x east, y north, z up) around an origin from config or the first
usable fix (`to_local` / `to_geodetic`, pymap3d, WGS-84 ellipsoidal height); `base` is the
body (x forward, y left, z up). Conversions from the sensors' conventions:

- GNSS heading h (clockwise from true north, already turned onto the body x axis by
  `gnss.heading_offset_deg` in the decoder): yaw = π/2 − h.
- ANPP orientation is NED with an FRD body (x forward, y right, z down): roll_base = roll,
  pitch_base = −pitch (ANPP: nose up positive; base: nose down positive, about y left),
  yaw = π/2 − heading. Body rates (p, q, r) in FRD: the yaw rate is the rate of the ENU yaw,
  −(q·sin roll + r·cos roll) / cos pitch (exact Euler kinematics, not just −r).

State (8): x, y (m, local), yaw (rad), body vx, vy (m/s), yaw rate (rad/s), odometry scale
(ratio: odometry reads scale × true velocity; wheel radius, load, soil) and IMU yaw offset
(rad: IMU heading − true yaw, magnetic disturbance). The two calibration states are learnt
while GNSS is good and make dead reckoning use corrected odometry and IMU heading. Height is a
low-pass of the GNSS height outside the filter; roll and pitch come straight from the IMU.

Measurements are fused one sensor sample at a time, after predicting the filter to the
sample's stamp, with filterpy's functional `predict` / `update` (per-measurement F, Q, H, R;
the EKF's nonlinear mean and wrapped innovation are ours, the covariance algebra filterpy's).
The `ExtendedKalmanFilter` class was not used: per update it deep-copies z, stores posterior
copies and inverts through scipy, three times the cost of the functions in a 50 Hz loop.

Every group of rows (GNSS position, GNSS heading, IMU yaw, IMU yaw rate, odometry twist) is
gated on its Mahalanobis distance (χ²); a run of `reset_after_rejections_count` rejections
in a row resets that part of the state to the measurement (a real jump). A sample older than
the filter time is applied now (a GNSS position shifted forward by the estimated motion over
its lateness, a heading by the yaw rate), or dropped and counted when it is later than
`late_limit_s`. A sample whose stamp is not newer than its sensor's previous one is a
duplicate (topics are latest-value slots read every tick) and is skipped.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d
from filterpy.kalman import predict as kalman_predict
from filterpy.kalman import update as kalman_update

from drivers.anpp_codec import (
    SENSOR_FAILURES,
    AngularVelocity,
    AnppSample,
    EulerOrientation,
    FilterStatus,
    SystemState,
)
from drivers.gnss_nmea import Fix, GnssEpoch
from drivers.nmea_codec import FixQuality
from swagbot_hw.config.localisation import LocalisationSettings
from swagbot_hw.errors import SwagbotError
from swagbot_hw.messages import Pose, Twist

FloatArray = npt.NDArray[np.float64]

X, Y, YAW, VX, VY, WZ, SCALE, IMU_OFFSET = range(8)
_DIM = 8
#: Vertical σ of a fix without GST, relative to its horizontal σ (GNSS geometry).
_VERTICAL_SIGMA_RATIO = 1.5
#: Growth of the height variance while no fix is fused (m²/s): the ground is not flat.
_HEIGHT_DRIFT_M2PS = 0.01
#: Roll / pitch variance before the IMU has reported orientation (rad²).
_UNKNOWN_TILT_VAR_RAD2 = 0.25
#: Velocity σ at initialisation when no odometry has been seen (m/s, rad/s).
_UNKNOWN_VELOCITY_SIGMA = 1.0
#: Measurement groups, each gated on its own.
_GROUPS = ("gnss", "gnss_heading", "imu_yaw", "imu_rate", "odometry")
#: Counter names: per measurement group used / gated, then per sample.
_COUNTERS = (
    *(f"{group}_{verdict}" for group in _GROUPS for verdict in ("used", "gated")),
    *("gnss_unusable", "imu_used", "imu_unusable", "invalid", "duplicates"),
    *("late_applied", "late_dropped", "resets"),
)
#: Fix qualities best first: the rank used by `ok_min_quality`.
_QUALITY_RANK = ("rtk_fixed", "rtk_float", "dgps", "autonomous")


class LocalisationError(SwagbotError):
    """The local frame has no origin yet (no config origin, no usable fix)."""


class HealthState(enum.Enum):
    """How far the pose can be trusted."""

    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


class UpdateResult(enum.Enum):
    """What became of one sample."""

    USED = "used"  # fused (at least one of its measurement groups)
    GATED = "gated"  # rejected by the Mahalanobis gate
    RESET = "reset"  # a run of rejections ended in a reset to this sample
    STORED = "stored"  # kept for initialisation, or nothing to fuse (roll/pitch only)
    UNUSABLE = "unusable"  # NoFix, unusable quality, IMU failure flags
    INVALID = "invalid"  # a non-finite number
    DUPLICATE = "duplicate"  # not newer than its sensor's previous sample
    LATE = "late"  # older than the filter time by more than late_limit_s: dropped


@dataclass(frozen=True)
class LocalisationHealth:
    """Health of the estimate: `gnss_age_s` is since the last fused fix (inf: never)."""

    state: HealthState
    reason: str
    position_sigma_m: float
    gnss_age_s: float


def wrap_angle(angle_rad: float) -> float:
    """An angle wrapped into [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def heading_to_yaw(heading_rad: float) -> float:
    """Clockwise-from-north heading → ENU yaw (counter-clockwise from east), wrapped."""
    return wrap_angle(math.pi / 2.0 - heading_rad)


def ned_rates_to_yaw_rate(roll_rad: float, pitch_rad: float, rates_frd: Any) -> float:
    """ENU yaw rate (rad/s) from FRD body rates (p, q, r) and NED roll and pitch."""
    _, q, r = rates_frd
    return -(q * math.sin(roll_rad) + r * math.cos(roll_rad)) / math.cos(pitch_rad)


def tilted_lever_arm(
    lever_m: tuple[float, float, float], roll_rad: float, pitch_rad: float
) -> tuple[float, float, float]:
    """The base-frame lever arm rotated by roll then pitch (base convention), before yaw."""
    lx, ly, lz = lever_m
    sr, cr, sp, cp = (
        math.sin(roll_rad),
        math.cos(roll_rad),
        math.sin(pitch_rad),
        math.cos(pitch_rad),
    )
    z_after_roll = ly * sr + lz * cr
    return lx * cp + z_after_roll * sp, ly * cr - lz * sr, -lx * sp + z_after_roll * cp


def motion(state: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Constant body twist over dt (midpoint yaw): the next state and its Jacobian F."""
    x = state.copy()
    yaw, vx, vy, wz = state[YAW], state[VX], state[VY], state[WZ]
    mid = yaw + 0.5 * wz * dt_s
    c, s = math.cos(mid), math.sin(mid)
    x[X] += (vx * c - vy * s) * dt_s
    x[Y] += (vx * s + vy * c) * dt_s
    x[YAW] = wrap_angle(yaw + wz * dt_s)
    f = np.eye(_DIM)
    dx_dyaw, dy_dyaw = (-vx * s - vy * c) * dt_s, (vx * c - vy * s) * dt_s
    f[X, YAW], f[X, VX], f[X, VY], f[X, WZ] = dx_dyaw, c * dt_s, -s * dt_s, 0.5 * dx_dyaw * dt_s
    f[Y, YAW], f[Y, VX], f[Y, VY], f[Y, WZ] = dy_dyaw, s * dt_s, c * dt_s, 0.5 * dy_dyaw * dt_s
    f[YAW, WZ] = dt_s
    return x, f


@dataclass(frozen=True)
class _Measurement:
    """Rows of one sample that are gated together: measured z, predicted hx, H, variances."""

    name: str  # for the counters and the rejection runs
    z: FloatArray
    hx: FloatArray
    h: FloatArray
    variance: FloatArray
    gate_chi2: float
    angle: bool = False  # the innovation is an angle: wrapped


def _rows(*columns: tuple[int, ...]) -> FloatArray:
    """H of a measurement that reads sums of state components (one tuple per row)."""
    h = np.zeros((len(columns), _DIM))
    for row, cols in enumerate(columns):
        h[row, list(cols)] = 1.0
    return h


def _height(fix: Fix) -> float:
    """Ellipsoidal height of a fix; above mean sea level when the receiver gives only that."""
    if fix.ellipsoid_height_m is not None:
        return fix.ellipsoid_height_m
    return fix.alt_m if fix.alt_m is not None else 0.0


_H_YAW = _rows((YAW,))
_H_IMU_YAW = _rows((YAW, IMU_OFFSET))
_H_YAW_RATE = _rows((WZ,))


class Localisation:
    """The fusion filter. Feed it samples in any order; read the pose at any time.

    Args:
        settings: the `[control.localisation]` section.
    """

    def __init__(self, settings: LocalisationSettings) -> None:
        self.settings = s = settings
        self._lever_m = (s.antenna_x_m, s.antenna_y_m, s.antenna_z_m)
        self._quality_sigma_m = {
            FixQuality.RTK_FIXED: s.rtk_fixed_sigma_m,
            FixQuality.RTK_FLOAT: s.rtk_float_sigma_m,
            FixQuality.DGPS: s.dgps_sigma_m,
            FixQuality.SBAS: s.dgps_sigma_m,
            FixQuality.PPS: s.dgps_sigma_m,
            FixQuality.AUTONOMOUS: s.autonomous_sigma_m,
        }  # dead reckoning, manual, simulation, unknown: not a measurement of where we are
        self._ok_qualities = {
            FixQuality(name) for name in _QUALITY_RANK[: _QUALITY_RANK.index(s.ok_min_quality) + 1]
        }
        self._origin: tuple[float, float, float] | None = None
        if s.origin == "config":
            self._origin = (s.origin_lat_deg, s.origin_lon_deg, s.origin_height_m)
        self._x = np.zeros(_DIM)  # the state, in STATE order
        self._p = np.eye(_DIM)  # its covariance
        self._initialised = False
        self._time_s = -math.inf
        self._last_stamp_s: dict[str, float] = {}
        self._rejections: dict[str, int] = {"gnss": 0, "gnss_heading": 0, "imu_yaw": 0}
        # Latest raw values, kept for initialisation, the lever arm and the pose's tilt.
        self._roll_ned_rad = self._pitch_ned_rad = 0.0
        self._tilt_known = False
        self._imu_yaw: tuple[float, float] | None = None  # (stamp, yaw)
        self._odometry: Twist | None = None
        # The newest usable fix: stamp, antenna in local (m), east/north variance (m²), fix.
        self._fix: tuple[float, FloatArray, FloatArray, Fix] | None = None
        self._height_m = 0.0
        self._height_var_m2 = math.inf
        self._height_stamp_s = -math.inf
        self._last_fix_used_s = -math.inf
        self._last_good_fix_s = -math.inf
        self._last_quality = FixQuality.NONE
        self._counters = dict.fromkeys(_COUNTERS, 0)

    # --- frames ----------------------------------------------------------------------------

    @property
    def origin(self) -> tuple[float, float, float] | None:
        """(lat deg, lon deg, ellipsoidal height m) of the local frame, None until known."""
        return self._origin

    def to_local(
        self, lat_deg: float, lon_deg: float, height_m: float
    ) -> tuple[float, float, float]:
        """WGS-84 (deg, deg, ellipsoidal m) → local ENU (m).

        Raises:
            LocalisationError: the origin is not known yet.
        """
        lat0, lon0, h0 = self._require_origin()
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, height_m, lat0, lon0, h0)
        return float(e), float(n), float(u)

    def to_geodetic(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """Local ENU (m) → WGS-84 (lat deg, lon deg, ellipsoidal height m).

        Raises:
            LocalisationError: the origin is not known yet.
        """
        lat0, lon0, h0 = self._require_origin()
        lat, lon, h = pymap3d.enu2geodetic(x_m, y_m, z_m, lat0, lon0, h0)
        return float(lat), float(lon), float(h)

    def _require_origin(self) -> tuple[float, float, float]:
        if self._origin is None:
            raise LocalisationError("localisation: no origin yet (origin = first_fix, no fix)")
        return self._origin

    # --- inputs ----------------------------------------------------------------------------

    def update_gnss(self, epoch: GnssEpoch) -> UpdateResult:
        """Fuse one GNSS epoch: the antenna position (lever arm) and, when valid, the heading."""
        if not isinstance(epoch, Fix) or epoch.quality not in self._quality_sigma_m:
            return self._count(UpdateResult.UNUSABLE, "gnss_unusable")
        height_m = _height(epoch)
        stamp_s = epoch.stamp_s - self.settings.gnss_latency_s  # when the position was valid
        numbers = (stamp_s, epoch.lat_deg, epoch.lon_deg, height_m, epoch.heading_deg)
        if not all(v is None or math.isfinite(v) for v in numbers):
            return self._count(UpdateResult.INVALID, "invalid")
        if self._duplicate("gnss", stamp_s):
            return UpdateResult.DUPLICATE
        if self._origin is None:
            self._origin = (epoch.lat_deg, epoch.lon_deg, height_m)
        local_m = np.array(self.to_local(epoch.lat_deg, epoch.lon_deg, height_m))
        east_m, north_m = local_m[0], local_m[1]
        floor_m, sigma_m = self.settings.gnss_sigma_floor_m, self._quality_sigma_m[epoch.quality]
        variance = np.array(
            [
                (sigma_m if sigma is None else max(sigma, floor_m)) ** 2
                for sigma in (epoch.lon_sigma_m, epoch.lat_sigma_m)  # east, north
            ]
        )
        self._fix = (stamp_s, local_m, variance, epoch)
        self._last_quality = epoch.quality
        heading = self._gnss_heading(epoch)
        if not self._initialised:
            if heading is not None:
                self._initialise(stamp_s, heading[0], heading[1] ** 2, from_imu=False)
            else:
                self._try_initialise_from_imu()
            if not self._initialised:
                return UpdateResult.STORED
            return self._count(UpdateResult.USED, "gnss_used")
        lateness_s = self._advance(stamp_s)
        if lateness_s is None:
            return UpdateResult.LATE
        state, offset = self._state(), self._antenna_offset()
        # Where the antenna is now, not where it was when measured (lateness ≤ late_limit_s).
        shift = self._rotation() @ state[VX : VY + 1] * lateness_s
        h = _rows((X,), (Y,))
        h[0, YAW], h[1, YAW] = -offset[1], offset[0]
        s = self.settings
        measurements = [
            _Measurement(
                "gnss",
                np.array([east_m, north_m]) + shift,
                state[X : Y + 1] + offset,
                h,
                variance,
                s.gnss_gate_chi2_ratio,
            )
        ]
        if heading is not None:
            z_yaw = np.array([heading[0] + state[WZ] * lateness_s])
            measurements.append(
                _Measurement(
                    "gnss_heading",
                    z_yaw,
                    state[[YAW]],
                    _H_YAW,
                    np.array([heading[1] ** 2]),
                    s.heading_gate_chi2_ratio,
                    angle=True,
                )
            )
        result = self._fuse(measurements)
        if {"gnss"} & {*result.used, *result.reset}:
            self._mark_fix_used(stamp_s, epoch, local_m[2])
        return result.outcome

    def update_imu(self, sample: AnppSample) -> UpdateResult:
        """Fuse an ANPP system state (20), Euler orientation (39) or angular velocity (42):
        yaw (through the learnt offset) and yaw rate; roll and pitch are kept for the pose."""
        rates: tuple[float, float, float] | None = None
        orientation: tuple[float, float, float] | None = None
        heading_valid = True
        if isinstance(sample, SystemState):
            if sample.system_status & SENSOR_FAILURES:
                return self._count(UpdateResult.UNUSABLE, "imu_unusable")
            if FilterStatus.ORIENTATION_FILTER_INITIALISED in sample.filter_status:
                orientation = (sample.roll_rad, sample.pitch_rad, sample.heading_rad)
                heading_valid = FilterStatus.HEADING_INITIALISED in sample.filter_status
            rates = sample.angular_velocity_radps
        elif isinstance(sample, EulerOrientation):
            orientation = (sample.roll_rad, sample.pitch_rad, sample.heading_rad)
        elif isinstance(sample, AngularVelocity):
            rates = sample.angular_velocity_radps
        else:
            return self._count(UpdateResult.UNUSABLE, "imu_unusable")
        if not all(
            math.isfinite(v) for v in (sample.stamp_s, *(orientation or ()), *(rates or ()))
        ):
            return self._count(UpdateResult.INVALID, "invalid")
        if self._duplicate(f"imu_{sample.PACKET_ID}", sample.stamp_s):
            return UpdateResult.DUPLICATE
        imu_yaw = None
        if orientation is not None:
            self._roll_ned_rad, self._pitch_ned_rad = orientation[0], orientation[1]
            self._tilt_known = True
            if heading_valid and self.settings.fuse_imu_yaw:
                imu_yaw = heading_to_yaw(orientation[2])
                self._imu_yaw = (sample.stamp_s, imu_yaw)
        if not self._initialised:
            self._try_initialise_from_imu()
            return UpdateResult.STORED
        lateness_s = self._advance(sample.stamp_s)
        if lateness_s is None:
            return UpdateResult.LATE
        s, state = self.settings, self._state()
        measurements = []
        if imu_yaw is not None:
            measurements.append(
                _Measurement(
                    "imu_yaw",
                    np.array([imu_yaw + state[WZ] * lateness_s]),
                    np.array([state[YAW] + state[IMU_OFFSET]]),
                    _H_IMU_YAW,
                    np.array([math.radians(s.imu_yaw_sigma_deg) ** 2]),
                    s.heading_gate_chi2_ratio,
                    angle=True,
                )
            )
        if rates is not None:
            rate = ned_rates_to_yaw_rate(self._roll_ned_rad, self._pitch_ned_rad, rates)
            measurements.append(
                _Measurement(
                    "imu_rate",
                    np.array([rate]),
                    state[[WZ]],
                    _H_YAW_RATE,
                    np.array([math.radians(s.imu_yaw_rate_sigma_degps) ** 2]),
                    s.rate_gate_chi2_ratio,
                )
            )
        if not measurements:
            return UpdateResult.STORED
        result = self._fuse(measurements)
        if result.used:
            self._counters["imu_used"] += 1
        return result.outcome

    def update_odometry(self, twist: Twist) -> UpdateResult:
        """Fuse one body twist from the swerve odometry (it reads scale × true twist)."""
        values = (twist.vx_mps, twist.vy_mps, twist.yaw_rate_radps)
        if not all(math.isfinite(v) for v in (twist.stamp_s, *values)):
            return self._count(UpdateResult.INVALID, "invalid")
        if self._duplicate("odometry", twist.stamp_s):
            return UpdateResult.DUPLICATE
        self._odometry = twist
        if not self._initialised:
            return UpdateResult.STORED
        lateness_s = self._advance(twist.stamp_s)
        if lateness_s is None:
            return UpdateResult.LATE
        s, state = self.settings, self._state()
        h = _rows((VX,), (VY,), (WZ,)) * state[SCALE]
        h[:, SCALE] = state[VX : WZ + 1]
        velocity_var = s.odometry_velocity_sigma_mps**2
        yaw_rate_var = math.radians(s.odometry_yaw_rate_sigma_degps) ** 2
        measurement = _Measurement(
            "odometry",
            np.array(values),
            state[SCALE] * state[VX : WZ + 1],
            h,
            np.array([velocity_var, velocity_var, yaw_rate_var]),
            s.odometry_gate_chi2_ratio,
        )
        return self._fuse([measurement]).outcome

    # --- outputs ---------------------------------------------------------------------------

    def pose(self, now_s: float) -> Pose | None:
        """The pose at `now_s` (predicted from the filter time, which it does not move); None
        until a position fix and a yaw (GNSS heading or IMU) have arrived."""
        if not self._initialised:
            return None
        stamp_s, state, p = self._extrapolated(now_s)
        covariance = np.zeros((6, 6))
        index = [0, 1, 5]  # x, y, yaw in the pose's (x, y, z, roll, pitch, yaw)
        covariance[np.ix_(index, index)] = p[np.ix_([X, Y, YAW], [X, Y, YAW])]
        covariance[2, 2] = self._height_var_m2 + _HEIGHT_DRIFT_M2PS * max(
            0.0, stamp_s - self._height_stamp_s
        )
        tilt_sigma_rad = math.radians(self.settings.imu_roll_pitch_sigma_deg)
        covariance[3, 3] = covariance[4, 4] = (
            tilt_sigma_rad**2 if self._tilt_known else _UNKNOWN_TILT_VAR_RAD2
        )
        return Pose(
            stamp_s,
            float(state[X]),
            float(state[Y]),
            self._height_m,
            self._roll_ned_rad,
            -self._pitch_ned_rad,
            float(state[YAW]),
            covariance,
        )

    def twist(self, now_s: float) -> Twist | None:
        """The body twist estimate (odometry corrected by the learnt scale); None until
        initialised."""
        if not self._initialised:
            return None
        stamp_s, state, _ = self._extrapolated(now_s)
        return Twist(stamp_s, float(state[VX]), float(state[VY]), float(state[WZ]))

    def health(self, now_s: float) -> LocalisationHealth:
        """ok / degraded / lost at `now_s`, with the reason (see `docs/localisation.md`)."""
        s = self.settings
        gnss_age_s = now_s - self._last_fix_used_s
        if not self._initialised:
            missing = "a position fix" if self._fix is None else "a heading (GNSS or IMU)"
            return LocalisationHealth(
                HealthState.LOST, f"not initialised: waiting for {missing}", math.inf, gnss_age_s
            )
        p = self._extrapolated(now_s)[2]
        sigma_m = math.sqrt(max(np.linalg.eigvalsh(p[:2, :2])))
        if gnss_age_s > s.dead_reckoning_max_s:
            state = HealthState.LOST
            reason = f"dead reckoning for {gnss_age_s:.1f} s (> {s.dead_reckoning_max_s:g} s)"
        elif sigma_m > s.lost_position_sigma_m:
            state = HealthState.LOST
            reason = f"position σ {sigma_m:.2f} m (> {s.lost_position_sigma_m:g} m)"
        elif gnss_age_s > s.gnss_timeout_s:
            state = HealthState.DEGRADED
            reason = f"no GNSS position for {gnss_age_s:.1f} s: dead reckoning"
        elif now_s - self._last_good_fix_s > s.gnss_timeout_s:
            state = HealthState.DEGRADED
            reason = f"only {self._last_quality.value} fixes (ok needs {s.ok_min_quality})"
        elif self._odometry is None or now_s - self._odometry.stamp_s > s.odometry_timeout_s:
            state = HealthState.DEGRADED
            reason = "no odometry: coasting on the last velocity"
        else:
            state = HealthState.OK
            reason = f"{self._last_quality.value}, σ {sigma_m:.3f} m"
        return LocalisationHealth(state, reason, sigma_m, gnss_age_s)

    def counters(self) -> dict[str, int]:
        """Samples used, gated, unusable, invalid, late, duplicate; resets (for the report)."""
        return dict(self._counters)

    # --- the filter ------------------------------------------------------------------------

    def _state(self) -> FloatArray:
        return self._x

    def _rotation(self) -> FloatArray:
        yaw = self._x[YAW]
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s], [s, c]])

    def _tilted_lever(self) -> tuple[float, float, float]:
        return tilted_lever_arm(self._lever_m, self._roll_ned_rad, -self._pitch_ned_rad)

    def _antenna_offset(self) -> FloatArray:
        """Antenna minus base position in `local` (m), horizontal."""
        return self._rotation() @ np.array(self._tilted_lever()[:2])

    def _process_noise(self, dt_s: float) -> FloatArray:
        s = self.settings
        accel_var, yaw_accel_var = s.acceleration_sigma_mps2**2, s.yaw_acceleration_sigma_radps2**2
        q = np.empty(_DIM)
        q[X] = q[Y] = accel_var * dt_s**3 / 3.0
        q[YAW] = yaw_accel_var * dt_s**3 / 3.0
        q[VX] = q[VY] = accel_var * dt_s
        q[WZ] = yaw_accel_var * dt_s
        q[SCALE] = s.odometry_scale_drift_ratio**2 * dt_s
        q[IMU_OFFSET] = math.radians(s.imu_yaw_offset_drift_degps) ** 2 * dt_s
        return np.diag(q)

    def _advance(self, stamp_s: float) -> float | None:
        """Predict to `stamp_s`; the sample's lateness (s), or None (dropped) if too late."""
        if stamp_s > self._time_s:
            dt_s = stamp_s - self._time_s
            x, f = motion(self._x, dt_s)
            # filterpy propagates the covariance with the Jacobian; the mean is the nonlinear x.
            self._p = kalman_predict(self._x, self._p, f, self._process_noise(dt_s))[1]
            self._x = x
            self._time_s = stamp_s
            return 0.0
        lateness_s = self._time_s - stamp_s
        if lateness_s > self.settings.late_limit_s:
            self._counters["late_dropped"] += 1
            return None
        if lateness_s > 0.0:
            self._counters["late_applied"] += 1
        return lateness_s

    def _extrapolated(self, now_s: float) -> tuple[float, FloatArray, FloatArray]:
        state, p = self._x, self._p
        dt_s = now_s - self._time_s
        if dt_s <= 0.0:
            return self._time_s, state, p
        predicted, f = motion(state, dt_s)
        p = kalman_predict(state, p, f, self._process_noise(dt_s))[1]
        return now_s, predicted, p

    def _fuse(self, measurements: list[_Measurement]) -> _FuseResult:
        """Gate each measurement on its Mahalanobis distance; fuse those that pass together,
        then reset what a run of rejections calls for."""
        single = len(measurements) == 1  # most samples: skip stacking
        h_all = measurements[0].h if single else np.vstack([m.h for m in measurements])
        s_all = h_all @ self._p @ h_all.T  # + R, block by block below
        result, used_rows, innovations, resets = _FuseResult([], []), [], [], []
        start = 0
        for m in measurements:
            rows = list(range(start, start + len(m.z)))
            start += len(m.z)
            y = m.z - m.hx
            if m.angle:
                y = (y + math.pi) % (2.0 * math.pi) - math.pi
            s_matrix = s_all[rows[0] : start, rows[0] : start] + np.diag(m.variance)
            if len(rows) == 1:  # most measurements: skip the solver's overhead
                distance = float(y[0] ** 2 / s_matrix[0, 0])
            else:
                distance = float(y @ np.linalg.solve(s_matrix, y))
            if distance <= m.gate_chi2:
                result.used.append(m.name)
                used_rows += rows
                innovations.append(y)
                self._counters[f"{m.name}_used"] += 1
                self._rejections[m.name] = 0
                continue
            self._counters[f"{m.name}_gated"] += 1
            if m.name in self._rejections:
                self._rejections[m.name] += 1
                if self._rejections[m.name] >= self.settings.reset_after_rejections_count:
                    resets.append(m)
                    result.reset.append(m.name)
        if used_rows:
            # filterpy's linear update forms z − H·x; giving it z = H·x + (z − h(x)), with the
            # angles already wrapped, makes that the EKF's innovation.
            if single:
                h, variance, y_used = h_all, measurements[0].variance, innovations[0]
            else:
                h = h_all[used_rows]
                variance = np.concatenate([m.variance for m in measurements])[used_rows]
                y_used = np.concatenate(innovations)
            z = h @ self._x + y_used
            self._x, self._p = kalman_update(self._x, self._p, z, np.diag(variance), h)
            self._x[YAW] = wrap_angle(self._x[YAW])
        for m in resets:
            self._reset(m)
        return result

    def _reset(self, m: _Measurement) -> None:
        """Take a measurement rejected too often in a row as the truth for what it observes
        (a real jump: an RTK re-fix, a moved antenna, a magnetic disturbance of the IMU)."""
        self._rejections[m.name] = 0
        self._counters["resets"] += 1
        x, p = self._x, self._p
        if m.name == "gnss":
            columns, values = [X, Y], m.z - self._antenna_offset()
        elif m.name == "gnss_heading":
            columns, values = [YAW], m.z
        else:  # imu_yaw: the IMU's offset moved, not the robot
            columns, values = [IMU_OFFSET], np.array([wrap_angle(m.z[0] - x[YAW])])
        for column, value, variance in zip(columns, values, m.variance, strict=True):
            x[column] = value
            p[column, :] = 0.0
            p[:, column] = 0.0
            p[column, column] = variance

    # --- helpers ---------------------------------------------------------------------------

    def _count(self, result: UpdateResult, counter: str) -> UpdateResult:
        self._counters[counter] += 1
        return result

    def _duplicate(self, sensor: str, stamp_s: float) -> bool:
        if stamp_s <= self._last_stamp_s.get(sensor, -math.inf):
            self._counters["duplicates"] += 1
            return True
        self._last_stamp_s[sensor] = stamp_s
        return False

    def _gnss_heading(self, fix: Fix) -> tuple[float, float] | None:
        """(ENU yaw, σ rad) of a dual-antenna heading worth fusing, else None."""
        if fix.heading_deg is None:
            return None
        quality = fix.heading_quality or fix.quality  # HDT has no quality of its own
        if quality is FixQuality.RTK_FIXED:
            sigma_deg = self.settings.gnss_heading_sigma_deg
        elif quality is FixQuality.RTK_FLOAT:
            sigma_deg = self.settings.gnss_heading_float_sigma_deg
        else:
            return None
        return heading_to_yaw(math.radians(fix.heading_deg)), math.radians(sigma_deg)

    def _try_initialise_from_imu(self) -> None:
        s = self.settings
        if self._fix is None or self._imu_yaw is None:
            return
        # IMU yaw = yaw + offset, offset ~ N(0, σ_b²): yaw and offset start anti-correlated.
        offset_var = math.radians(s.imu_yaw_offset_sigma_deg) ** 2
        yaw_var = math.radians(s.imu_yaw_sigma_deg) ** 2 + offset_var
        stamp_s = max(self._fix[0], self._imu_yaw[0])
        self._initialise(stamp_s, self._imu_yaw[1], yaw_var, from_imu=True)

    def _initialise(self, stamp_s: float, yaw: float, yaw_var: float, *, from_imu: bool) -> None:
        assert self._fix is not None
        s = self.settings
        fix_stamp_s, local_m, variance, fix = self._fix
        x = np.zeros(_DIM)
        x[YAW], x[SCALE] = yaw, 1.0
        rotation = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        x[X : Y + 1] = local_m[:2] - rotation @ np.array(self._tilted_lever()[:2])
        p = np.zeros((_DIM, _DIM))
        p[X, X], p[Y, Y], p[YAW, YAW] = variance[0], variance[1], yaw_var
        velocity_var = _UNKNOWN_VELOCITY_SIGMA**2
        odometry = self._odometry
        if odometry is not None and stamp_s - odometry.stamp_s <= s.odometry_timeout_s:
            x[VX : WZ + 1] = odometry.vx_mps, odometry.vy_mps, odometry.yaw_rate_radps
            velocity_var = s.odometry_velocity_sigma_mps**2
        p[VX, VX] = p[VY, VY] = p[WZ, WZ] = velocity_var
        p[SCALE, SCALE] = s.odometry_scale_sigma_ratio**2
        p[IMU_OFFSET, IMU_OFFSET] = math.radians(s.imu_yaw_offset_sigma_deg) ** 2
        if from_imu:
            p[YAW, IMU_OFFSET] = p[IMU_OFFSET, YAW] = -p[IMU_OFFSET, IMU_OFFSET]
        self._x, self._p = x, p
        self._time_s = stamp_s
        self._initialised = True
        self._mark_fix_used(fix_stamp_s, fix, local_m[2])

    def _mark_fix_used(self, stamp_s: float, fix: Fix, up_m: float) -> None:
        self._last_fix_used_s = max(self._last_fix_used_s, stamp_s)
        if fix.quality in self._ok_qualities:
            self._last_good_fix_s = max(self._last_good_fix_s, stamp_s)
        # Height: low-pass of the base's height; its variance is the fix's (GNSS height errors
        # are correlated over minutes, so averaging does not make them smaller).
        if fix.ellipsoid_height_m is None and fix.alt_m is None:
            return
        measured_m = up_m - self._tilted_lever()[2]
        sigma_m = fix.alt_sigma_m
        if sigma_m is None:
            sigma_m = _VERTICAL_SIGMA_RATIO * self._quality_sigma_m[fix.quality]
        dt_s = max(0.0, stamp_s - self._height_stamp_s)
        tau_s = self.settings.gnss_height_time_constant_s
        alpha = 1.0 if not math.isfinite(dt_s) or tau_s <= 0.0 else dt_s / (tau_s + dt_s)
        self._height_m += alpha * (measured_m - self._height_m)
        self._height_var_m2 = max(sigma_m, self.settings.gnss_sigma_floor_m) ** 2
        self._height_stamp_s = stamp_s


@dataclass(frozen=True)
class _FuseResult:
    used: list[str]
    reset: list[str]

    @property
    def outcome(self) -> UpdateResult:
        if self.used:
            return UpdateResult.USED
        return UpdateResult.RESET if self.reset else UpdateResult.GATED
