"""Localisation: a simulated drive through the real NMEA and ANPP codecs, with thresholds.

The truth is a base driving 1 m/s straight, then on a 20 m-radius circle, slightly tilted.
GNSS epochs are NMEA bytes from `NmeaGenerator` decoded by `NmeaDecoder` (RTK fixed, σ 15 mm,
heading σ 0.2°, 30 ms latency); IMU samples are ANPP system state frames through the codec
(heading offset 2°, noise, gyro bias); odometry reads 3 % high with noise. The antenna sits
0.5 m ahead of and 1.2 m above the base origin, so lever arm and tilt matter.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from collections.abc import Callable

import numpy as np
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from control.localisation import (
    HealthState,
    Localisation,
    LocalisationError,
    UpdateResult,
    heading_to_yaw,
    wrap_angle,
)
from drivers.anpp_codec import (
    AngularVelocity,
    AnppFramer,
    FilterStatus,
    GnssFixType,
    SystemState,
    SystemStatus,
    decode_packet,
    encode_sample,
)
from drivers.gnss_nmea import Fix, NmeaDecoder, NmeaGenerator, TrajectoryPoint
from drivers.nmea_codec import FixQuality
from swagbot_hw.config.localisation import LocalisationSettings
from swagbot_hw.messages import Twist

ORIGIN = (-33.8886, 151.1873, 62.0)  # lat, lon, ellipsoidal height
GEOID_M = 22.0
LEVER_M = (0.5, 0.0, 1.2)
ROLL_RAD, PITCH_RAD = math.radians(2.0), math.radians(-1.5)  # base convention
T0_S = 1000.0
GNSS_LATENCY_S = 0.03
ODOMETRY_SCALE = 1.03
IMU_HEADING_OFFSET_RAD = math.radians(2.0)
GYRO_BIAS_RADPS = math.radians(0.05)


def settings(**overrides: object) -> LocalisationSettings:
    base: dict[str, object] = {
        "antenna_x_m": LEVER_M[0],
        "antenna_y_m": LEVER_M[1],
        "antenna_z_m": LEVER_M[2],
        "gnss_latency_s": GNSS_LATENCY_S,
        "origin": "config",  # the truth's frame; test_origin_from_the_first_fix checks the other
        "origin_lat_deg": ORIGIN[0],
        "origin_lon_deg": ORIGIN[1],
        "origin_height_m": ORIGIN[2],
    }
    return LocalisationSettings.model_validate({**base, **overrides})


@dataclasses.dataclass
class Truth:
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    yaw_rate_radps: float


def drive(duration_s: float, straight_s: float = 10.0, dt_s: float = 0.02) -> list[Truth]:
    """1 m/s: straight for `straight_s`, then a 20 m-radius left circle (exact integration)."""
    states, x, y, yaw = [], 0.0, 0.0, math.radians(30.0)
    for k in range(round(duration_s / dt_s) + 1):
        t = k * dt_s
        rate = 0.0 if t < straight_s else 1.0 / 20.0
        states.append(Truth(T0_S + t, x, y, yaw, 1.0, rate))
        x += math.cos(yaw + 0.5 * rate * dt_s) * dt_s
        y += math.sin(yaw + 0.5 * rate * dt_s) * dt_s
        yaw = wrap_angle(yaw + rate * dt_s)
    return states


def antenna(truth: Truth) -> np.ndarray:
    """Antenna position in local from an independent rotation (scipy, ZYX = yaw, pitch, roll)."""
    rotation = Rotation.from_euler("ZYX", [truth.yaw_rad, PITCH_RAD, ROLL_RAD])
    return np.array([truth.x_m, truth.y_m, 0.0]) + rotation.apply(LEVER_M)


@dataclasses.dataclass
class Run:
    """What a simulated drive produced, sampled after each GNSS epoch time."""

    loc: Localisation
    times_s: list[float] = dataclasses.field(default_factory=list)
    position_error_m: list[float] = dataclasses.field(default_factory=list)
    yaw_error_rad: list[float] = dataclasses.field(default_factory=list)
    sigma_m: list[float] = dataclasses.field(default_factory=list)
    health: list[HealthState] = dataclasses.field(default_factory=list)
    reasons: list[str] = dataclasses.field(default_factory=list)

    def window(self, start_s: float, end_s: float) -> np.ndarray:
        t = np.array(self.times_s) - T0_S
        return (t >= start_s) & (t < end_s)


FixEdit = Callable[[float, np.ndarray], np.ndarray | None]


def simulate(
    loc: Localisation,
    duration_s: float,
    *,
    seed: int = 1,
    fix_edit: FixEdit | None = None,
    straight_s: float = 10.0,
) -> Run:
    """Drive, feeding the filter in stamp order; `fix_edit(t, antenna)` moves or drops fixes."""
    rng = np.random.default_rng(seed)
    generator = NmeaGenerator(geoid_separation_m=GEOID_M)
    decoder = NmeaDecoder(epoch_gap_s=0.02)
    framer = AnppFramer()
    run = Run(loc)
    for k, truth in enumerate(drive(duration_s, straight_s)):
        t = truth.t_s
        loc.update_odometry(
            Twist(
                t + 0.004,
                ODOMETRY_SCALE * truth.vx_mps + rng.normal(0.0, 0.02),
                rng.normal(0.0, 0.02),
                ODOMETRY_SCALE * truth.yaw_rate_radps + rng.normal(0.0, math.radians(1.0)),
            )
        )
        loc.update_imu(imu_sample(truth, rng, framer))
        if k % 5:
            continue
        point = antenna(truth) + np.append(rng.normal(0.0, 0.015, 2), rng.normal(0.0, 0.03))
        if fix_edit is not None:
            edited = fix_edit(t - T0_S, point)
            if edited is None:
                record(run, truth)
                continue
            point = edited
        lat, lon, height = pymap3d.enu2geodetic(*point, *ORIGIN)
        heading_deg = (90.0 - math.degrees(truth.yaw_rad) + rng.normal(0.0, 0.2)) % 360.0
        trajectory_point = TrajectoryPoint(
            float(lat), float(lon), float(height) - GEOID_M, 1.0, 0.0, heading_deg,
            FixQuality.RTK_FIXED, horizontal_sigma_m=0.015, vertical_sigma_m=0.03,
        )  # fmt: skip
        utc = dt.datetime(2025, 5, 1, 2, 0, tzinfo=dt.UTC) + dt.timedelta(seconds=t - T0_S)
        arrival_s = t + GNSS_LATENCY_S
        epochs = decoder.feed(generator.epoch(utc, trajectory_point), arrival_s)
        epochs += decoder.poll(arrival_s + 0.05)
        assert len(epochs) == 1 and isinstance(epochs[0], Fix)
        loc.update_gnss(epochs[0])
        record(run, truth)
    return run


def imu_sample(truth: Truth, rng: np.random.Generator, framer: AnppFramer) -> SystemState:
    """One ANPP system state (NED, FRD body) of the truth, encoded and decoded again."""
    roll_ned, pitch_ned = ROLL_RAD, -PITCH_RAD
    heading = math.pi / 2.0 - truth.yaw_rad + IMU_HEADING_OFFSET_RAD + rng.normal(0.0, 0.005)
    # ψ̇_ned = (q sin φ + r cos φ) / cos θ with q = 0, and ψ̇_ned = −yaw rate.
    r = -truth.yaw_rate_radps * math.cos(pitch_ned) / math.cos(roll_ned)
    r += GYRO_BIAS_RADPS + rng.normal(0.0, math.radians(0.2))
    state = SystemState(
        truth.t_s + 0.008,
        SystemStatus(0),
        FilterStatus.ORIENTATION_FILTER_INITIALISED | FilterStatus.HEADING_INITIALISED,
        GnssFixType.NONE,
        0, 0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0,
        roll_ned, pitch_ned, heading % (2.0 * math.pi), (0.0, 0.0, r), 0.0, 0.0, 0.0,
    )  # fmt: skip
    (frame,) = framer.feed(encode_sample(state))
    decoded = decode_packet(frame.packet_id, frame.payload, state.stamp_s)
    assert isinstance(decoded, SystemState)
    return decoded


def record(run: Run, truth: Truth) -> None:
    now_s = truth.t_s + 0.01
    pose = run.loc.pose(now_s)
    health = run.loc.health(now_s)
    run.times_s.append(truth.t_s)
    run.health.append(health.state)
    run.reasons.append(health.reason)
    run.sigma_m.append(health.position_sigma_m)
    if pose is None:
        run.position_error_m.append(math.inf)
        run.yaw_error_rad.append(math.inf)
        return
    # The truth 10 ms later, at the pose's stamp (1 m/s straight or on the circle).
    x = truth.x_m + 0.01 * math.cos(truth.yaw_rad)
    y = truth.y_m + 0.01 * math.sin(truth.yaw_rad)
    run.position_error_m.append(math.hypot(pose.x_m - x, pose.y_m - y))
    run.yaw_error_rad.append(abs(wrap_angle(pose.yaw_rad - truth.yaw_rad)))


# --- accuracy ---------------------------------------------------------------------------------


def test_rtk_fixed_tracks_within_5_cm_on_straight_and_circle() -> None:
    run = simulate(Localisation(settings()), 60.0)
    converged = run.window(5.0, 60.0)
    errors = np.array(run.position_error_m)[converged]
    yaw_errors = np.degrees(np.array(run.yaw_error_rad)[converged])
    assert np.percentile(errors, 95) <= 0.05, f"p95 {np.percentile(errors, 95):.3f} m"
    assert errors.max() <= 0.08
    assert np.percentile(yaw_errors, 95) <= 0.3
    assert all(h is HealthState.OK for h in np.array(run.health)[converged])
    counters = run.loc.counters()
    assert counters["gnss_used"] >= 595 and counters["gnss_gated"] <= 3
    assert counters["odometry_used"] >= 2900 and counters["imu_used"] >= 2900
    assert counters["resets"] == 0
    # The calibration states learnt the 3 % odometry scale and the 2° IMU heading offset.
    state = run.loc._state()
    assert state[6] == pytest.approx(ODOMETRY_SCALE, abs=0.01)
    assert math.degrees(state[7]) == pytest.approx(-2.0, abs=0.5)


def test_pose_height_roll_pitch_and_covariance() -> None:
    loc = Localisation(settings())
    run = simulate(loc, 20.0)
    pose = loc.pose(run.times_s[-1] + 0.01)
    assert pose is not None
    assert pose.z_m == pytest.approx(0.0, abs=0.05)  # the base origin is on the ground
    assert pose.roll_rad == pytest.approx(ROLL_RAD, abs=1e-4)
    assert pose.pitch_rad == pytest.approx(PITCH_RAD, abs=1e-4)
    sigmas = np.sqrt(np.diag(pose.covariance))
    assert 0.002 < sigmas[0] < 0.03 and 0.002 < sigmas[1] < 0.03
    assert 0.01 < sigmas[2] < 0.1
    assert np.allclose(pose.covariance, pose.covariance.T)
    twist = loc.twist(run.times_s[-1] + 0.01)
    assert twist is not None and twist.vx_mps == pytest.approx(1.0, abs=0.03)
    assert twist.yaw_rate_radps == pytest.approx(0.05, abs=0.005)


# --- GNSS loss -------------------------------------------------------------------------------


def test_gnss_loss_dead_reckons_degrades_loses_and_recovers() -> None:
    loss = (30.0, 45.0)  # 15 s without fixes, on the circle
    run = simulate(
        Localisation(settings()),
        60.0,
        fix_edit=lambda t, p: None if loss[0] <= t < loss[1] else p,
    )
    t = np.array(run.times_s) - T0_S
    errors, sigma = np.array(run.position_error_m), np.array(run.sigma_m)
    during = run.window(*loss)
    # Dead reckoning on the learnt odometry scale and IMU heading offset: measured 7–22 mm
    # after 5 s and 2–41 mm after 15 s (seeds 1–3); without them 3 % scale alone is 0.45 m.
    assert errors[during].max() <= 0.12
    assert errors[run.window(loss[0], loss[0] + 5.0)].max() <= 0.05
    assert np.all(np.diff(sigma[during]) > 0.0), "σ must grow while dead reckoning"
    assert sigma[during][-1] > 5.0 * sigma[run.window(20.0, 30.0)].max()
    # Health: ok → degraded after gnss_timeout_s (0.5 s) → lost after dead_reckoning_max_s (10 s).
    states = dict(zip(np.round(t, 1), run.health, strict=True))
    reasons = dict(zip(np.round(t, 1), run.reasons, strict=True))
    assert states[29.9] is HealthState.OK
    assert states[30.3] is HealthState.OK
    assert states[30.6] is HealthState.DEGRADED and "dead reckoning" in reasons[30.6]
    assert states[39.8] is HealthState.DEGRADED
    assert states[40.1] is HealthState.LOST and "dead reckoning for" in reasons[40.1]
    assert states[44.9] is HealthState.LOST
    # Fixes return: the first one is accepted (the gate grew with σ) and health is ok again.
    assert states[45.0] is HealthState.OK
    assert errors[run.window(46.0, 60.0)].max() <= 0.06
    assert run.loc.counters()["resets"] == 0


def test_lost_on_position_sigma_before_the_time_limit() -> None:
    loc = Localisation(settings(lost_position_sigma_m=0.05, dead_reckoning_max_s=60.0))
    run = simulate(loc, 30.0, fix_edit=lambda t, p: None if t >= 15.0 else p)
    lost = [r for h, r in zip(run.health, run.reasons, strict=True) if h is HealthState.LOST]
    assert lost and all("position σ" in r for r in lost)


# --- outliers --------------------------------------------------------------------------------


def jumped(start_s: float, end_s: float) -> FixEdit:
    def edit(t: float, point: np.ndarray) -> np.ndarray:
        return point + np.array([5.0, 0.0, 0.0]) if start_s <= t < end_s else point

    return edit


def test_single_5_m_jump_is_gated_and_does_not_move_the_pose() -> None:
    run = simulate(Localisation(settings()), 30.0, fix_edit=jumped(20.0, 20.05))
    counters = run.loc.counters()
    assert counters["gnss_gated"] == 1
    assert counters["resets"] == 0
    assert np.array(run.position_error_m)[run.window(19.0, 30.0)].max() <= 0.08


def test_persistent_jump_reinitialises_after_the_configured_count() -> None:
    loc = Localisation(settings(reset_after_rejections_count=5))
    run = simulate(loc, 30.0, fix_edit=jumped(20.0, 99.0))
    counters = loc.counters()
    assert counters["resets"] == 1
    assert counters["gnss_gated"] == 5
    errors = np.array(run.position_error_m)
    # Until the reset the pose ignores the jump; after it the pose follows the new position.
    assert errors[run.window(19.0, 20.35)].max() <= 0.08
    assert np.abs(errors[run.window(21.0, 30.0)] - 5.0).max() <= 0.1


# --- origin and frames -----------------------------------------------------------------------


def test_origin_from_the_first_fix_and_round_trip() -> None:
    loc = Localisation(settings(origin="first_fix"))
    with pytest.raises(LocalisationError):
        loc.to_local(*ORIGIN)
    run = simulate(loc, 2.0)
    assert loc.origin is not None
    first = antenna(drive(0.0)[0])
    lat, lon, _ = pymap3d.enu2geodetic(*first, *ORIGIN)
    assert loc.origin[0] == pytest.approx(lat, abs=1e-6)  # the noisy first fix
    assert loc.origin[1] == pytest.approx(lon, abs=1e-6)
    point = loc.to_geodetic(12.5, -40.25, 1.5)
    assert loc.to_local(*point) == pytest.approx((12.5, -40.25, 1.5), abs=1e-6)
    pose = loc.pose(run.times_s[-1])
    assert pose is not None
    lat, lon, height = loc.to_geodetic(pose.x_m, pose.y_m, pose.z_m)
    truth = drive(2.0)[-1]
    assert pymap3d.geodetic2enu(lat, lon, height, *ORIGIN) == pytest.approx(
        (truth.x_m, truth.y_m, 0.0), abs=0.06
    )


def test_origin_from_config_gives_surveyed_coordinates() -> None:
    loc = Localisation(settings())
    assert loc.origin == ORIGIN
    assert loc.to_local(*ORIGIN) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    east = loc.to_local(ORIGIN[0], ORIGIN[1] + 1e-4, ORIGIN[2])
    assert east[0] == pytest.approx(9.25, abs=0.05) and abs(east[1]) < 0.01
    run = simulate(loc, 10.0)
    pose = loc.pose(run.times_s[-1] + 0.01)
    assert pose is not None
    truth = drive(10.0)[-1]
    assert math.hypot(pose.x_m - truth.x_m, pose.y_m - truth.y_m) < 0.06


def test_conversions_of_sensor_conventions() -> None:
    assert heading_to_yaw(0.0) == pytest.approx(math.pi / 2.0)  # north
    assert heading_to_yaw(math.pi / 2.0) == pytest.approx(0.0)  # east
    assert heading_to_yaw(math.pi) == pytest.approx(-math.pi / 2.0)  # south


def test_config_cross_checks() -> None:
    assert LocalisationSettings().cross_check("control.localisation") == []
    problems = LocalisationSettings(origin="config").cross_check("control.localisation")
    assert [p.path for p in problems] == ["control.localisation.origin_lat_deg"]
    problems = LocalisationSettings(dead_reckoning_max_s=0.5).cross_check("c")
    assert [p.path for p in problems] == ["c.dead_reckoning_max_s"]


# --- initialisation and bad input ------------------------------------------------------------


def first_fix(heading_deg: float | None = 90.0) -> Fix:
    generator = NmeaGenerator(
        ("GGA", "GST", "ZDA", "HDT") if heading_deg is not None else ("GGA", "GST", "ZDA"),
        geoid_separation_m=GEOID_M,
    )
    decoder = NmeaDecoder(0.02)
    point = TrajectoryPoint(ORIGIN[0], ORIGIN[1], ORIGIN[2] - GEOID_M, heading_deg=heading_deg)
    utc = dt.datetime(2025, 5, 1, 2, 0, tzinfo=dt.UTC)
    epochs = decoder.feed(generator.epoch(utc, point), T0_S) + decoder.poll(T0_S + 1.0)
    assert isinstance(epochs[0], Fix)
    return epochs[0]


def test_no_pose_until_position_and_yaw() -> None:
    loc = Localisation(LocalisationSettings())
    assert loc.pose(T0_S) is None and loc.twist(T0_S) is None
    assert loc.health(T0_S).state is HealthState.LOST
    assert loc.update_odometry(Twist(T0_S, 0.0, 0.0, 0.0)) is UpdateResult.STORED
    assert loc.update_gnss(first_fix(heading_deg=None)) is UpdateResult.STORED
    assert loc.pose(T0_S + 0.1) is None
    assert "heading" in loc.health(T0_S + 0.1).reason
    framer = AnppFramer()
    truth = Truth(T0_S + 0.05, 0.0, 0.0, 0.0, 0.0, 0.0)
    loc.update_imu(imu_sample(truth, np.random.default_rng(0), framer))
    pose = loc.pose(T0_S + 0.1)
    assert pose is not None  # yaw from the IMU, its offset still unknown
    assert math.degrees(math.sqrt(pose.covariance[5, 5])) > 4.0


def test_gnss_heading_alone_initialises_with_a_tight_yaw() -> None:
    loc = Localisation(LocalisationSettings())
    assert loc.update_gnss(first_fix(heading_deg=90.0)) is UpdateResult.USED
    pose = loc.pose(T0_S)
    assert pose is not None
    assert pose.yaw_rad == pytest.approx(0.0, abs=1e-6)  # heading east
    assert (pose.x_m, pose.y_m) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_non_finite_stale_and_late_inputs_are_counted_not_fused() -> None:
    loc = Localisation(settings())
    run = simulate(loc, 5.0)
    now_s = run.times_s[-1] + 0.02
    before = loc.pose(now_s)
    fix = first_fix()
    nan = math.nan
    results = [
        loc.update_odometry(Twist(now_s, nan, 0.0, 0.0)),
        loc.update_odometry(Twist(now_s, 0.0, math.inf, 0.0)),
        loc.update_gnss(dataclasses.replace(fix, stamp_s=now_s, lat_deg=nan)),
        loc.update_gnss(dataclasses.replace(fix, stamp_s=now_s, heading_deg=math.inf)),
        loc.update_imu(
            dataclasses.replace(
                imu_sample(run_truth(now_s), np.random.default_rng(0), AnppFramer()), roll_rad=nan
            )
        ),
    ]
    assert results == [UpdateResult.INVALID] * 5
    assert loc.counters()["invalid"] == 5
    after = loc.pose(now_s)
    assert before is not None and after is not None
    assert (after.x_m, after.y_m, after.yaw_rad) == (before.x_m, before.y_m, before.yaw_rad)
    # A sample not newer than its sensor's last one is a duplicate (a topic read twice).
    assert loc.update_odometry(Twist(now_s - 0.5, 1.0, 0.0, 0.0)) is UpdateResult.DUPLICATE
    # The first of its stream but older than the filter time by more than late_limit_s.
    late_applied = loc.counters()["late_applied"]  # every fix so far: 30 ms latency
    assert late_applied >= 50
    late = loc.update_imu(AngularVelocity(now_s - 0.3, (0.0, 0.0, 0.0)))
    assert late is UpdateResult.LATE and loc.counters()["late_dropped"] == 1
    slightly_late = loc.update_imu(AngularVelocity(now_s - 0.1, (0.0, 0.0, 0.0)))
    assert slightly_late is UpdateResult.USED and loc.counters()["late_applied"] == late_applied + 1
    unusable = dataclasses.replace(fix, stamp_s=now_s + 0.1, quality=FixQuality.DEAD_RECKONING)
    assert loc.update_gnss(unusable) is UpdateResult.UNUSABLE
    failed = dataclasses.replace(
        imu_sample(run_truth(now_s + 0.1), np.random.default_rng(0), AnppFramer()),
        system_status=SystemStatus.GYROSCOPE_FAILURE,
    )
    assert loc.update_imu(failed) is UpdateResult.UNUSABLE
    assert np.all(np.isfinite(loc.pose(now_s + 0.2).covariance))  # type: ignore[union-attr]


def run_truth(t_s: float) -> Truth:
    return Truth(t_s, 0.0, 0.0, 0.0, 1.0, 0.0)
