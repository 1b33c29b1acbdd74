"""Config section of the GNSS + IMU + wheel-odometry fusion (`[control.localisation]`).

Read by `control/localisation.py`; `docs/localisation.md` explains what each group of settings
does and how to tune it in the field. The GNSS heading offset (antenna baseline → body x axis)
is not here: the NMEA decoder already adds `gnss.heading_offset_deg` to every heading.
"""

from __future__ import annotations

from typing import Literal

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem

#: Fix qualities, best first, that `ok_min_quality` may name.
QualityName = Literal["rtk_fixed", "rtk_float", "dgps", "autonomous"]


class LocalisationSettings(Section):
    """Fusion of GNSS position and heading, IMU orientation and rate, and wheel odometry."""

    # --- the local ENU frame ---
    origin: Literal["first_fix", "config"] = setting(
        "first_fix",
        "first_fix: the local frame's origin is the first usable fix; config: origin_lat_deg, "
        "origin_lon_deg, origin_height_m (same coordinates across restarts).",
    )
    origin_lat_deg: float = setting(
        0.0, "Latitude of the local frame's origin (origin = config).", ge=-90.0, le=90.0
    )
    origin_lon_deg: float = setting(
        0.0, "Longitude of the local frame's origin (origin = config).", ge=-180.0, le=180.0
    )
    origin_height_m: float = setting(
        0.0,
        "Ellipsoidal (WGS-84) height of the local frame's origin (origin = config).",
        ge=-500.0,
        le=9000.0,
    )

    # --- GNSS ---
    antenna_x_m: float = setting(
        0.0, "GNSS position antenna in the base frame: forward of the origin.", ge=-5.0, le=5.0
    )
    antenna_y_m: float = setting(
        0.0, "GNSS position antenna in the base frame: left of the origin.", ge=-5.0, le=5.0
    )
    antenna_z_m: float = setting(
        0.0, "GNSS position antenna in the base frame: above the ground.", ge=-1.0, le=5.0
    )
    rtk_fixed_sigma_m: float = setting(
        0.02, "1σ horizontal error of an RTK fixed fix without GST.", gt=0.0, le=100.0
    )
    rtk_float_sigma_m: float = setting(
        0.3, "1σ horizontal error of an RTK float fix without GST.", gt=0.0, le=100.0
    )
    dgps_sigma_m: float = setting(
        0.7, "1σ horizontal error of a DGPS, SBAS or PPS fix without GST.", gt=0.0, le=100.0
    )
    autonomous_sigma_m: float = setting(
        2.5, "1σ horizontal error of an autonomous fix without GST.", gt=0.0, le=100.0
    )
    gnss_sigma_floor_m: float = setting(
        0.01, "Smallest 1σ taken from GST (receivers round and can be optimistic).", ge=0.0, le=1.0
    )
    gnss_latency_s: float = setting(
        0.0,
        "Age of a fix when its first sentence arrives (the fix is fused at arrival − this).",
        ge=0.0,
        le=0.5,
    )
    gnss_height_time_constant_s: float = setting(
        2.0, "Time constant of the low-pass filter on the GNSS height.", ge=0.0, le=600.0
    )
    gnss_heading_sigma_deg: float = setting(
        0.3, "1σ error of an RTK fixed dual-antenna heading.", gt=0.0, le=45.0
    )
    gnss_heading_float_sigma_deg: float = setting(
        2.0,
        "1σ error of an RTK float dual-antenna heading (others are not fused).",
        gt=0.0,
        le=45.0,
    )
    ok_min_quality: QualityName = setting(
        "rtk_fixed", "Worst fix quality that still counts as ok (worse ones: degraded)."
    )

    # --- IMU ---
    fuse_imu_yaw: bool = setting(
        True, "Fuse the IMU heading (through an estimated offset to the GNSS heading)."
    )
    imu_yaw_sigma_deg: float = setting(
        1.0, "1σ noise of the IMU heading around its slowly varying offset.", gt=0.0, le=90.0
    )
    imu_yaw_offset_sigma_deg: float = setting(
        5.0, "1σ of the IMU heading offset before any GNSS heading.", gt=0.0, le=180.0
    )
    imu_yaw_offset_drift_degps: float = setting(
        0.05, "Random walk of the IMU heading offset (σ grows by this per √s).", ge=0.0, le=10.0
    )
    imu_yaw_rate_sigma_degps: float = setting(
        0.5, "1σ noise of one IMU yaw rate sample.", gt=0.0, le=90.0
    )
    imu_roll_pitch_sigma_deg: float = setting(
        0.5, "1σ of the IMU roll and pitch (reported in the pose covariance).", gt=0.0, le=90.0
    )

    # --- wheel odometry ---
    odometry_velocity_sigma_mps: float = setting(
        0.05, "1σ noise of one odometry body velocity sample (each axis).", gt=0.0, le=10.0
    )
    odometry_yaw_rate_sigma_degps: float = setting(
        3.0, "1σ noise of one odometry yaw rate sample.", gt=0.0, le=180.0
    )
    odometry_scale_sigma_ratio: float = setting(
        0.05,
        "1σ of the odometry scale error (wheel radius) before GNSS corrects it.",
        ge=0.0,
        le=0.5,
    )
    odometry_scale_drift_ratio: float = setting(
        0.0005, "Random walk of the odometry scale (σ grows by this per √s).", ge=0.0, le=0.1
    )

    # --- process model ---
    acceleration_sigma_mps2: float = setting(
        0.5, "Process noise: 1σ body acceleration the model does not predict.", gt=0.0, le=20.0
    )
    yaw_acceleration_sigma_radps2: float = setting(
        0.5, "Process noise: 1σ yaw acceleration the model does not predict.", gt=0.0, le=20.0
    )

    # --- gating and recovery ---
    gnss_gate_chi2_ratio: float = setting(
        13.8, "Mahalanobis gate of a GNSS position (χ², 2 dof; 13.8 = 99.9 %).", gt=0.0, le=1000.0
    )
    heading_gate_chi2_ratio: float = setting(
        10.8,
        "Mahalanobis gate of a GNSS or IMU heading (χ², 1 dof; 10.8 = 99.9 %).",
        gt=0.0,
        le=1000.0,
    )
    rate_gate_chi2_ratio: float = setting(
        10.8, "Mahalanobis gate of an IMU yaw rate (χ², 1 dof).", gt=0.0, le=1000.0
    )
    odometry_gate_chi2_ratio: float = setting(
        16.3,
        "Mahalanobis gate of an odometry twist (χ², 3 dof; 16.3 = 99.9 %).",
        gt=0.0,
        le=1000.0,
    )
    reset_after_rejections_count: int = setting(
        10,
        "Consecutive gated GNSS positions (or headings) after which the estimate is reset to "
        "the GNSS (a real jump, e.g. an RTK re-fix).",
        ge=1,
        le=1000,
    )
    late_limit_s: float = setting(
        0.2,
        "A measurement older than the filter time by more than this is dropped (counted); "
        "younger ones are applied now.",
        ge=0.0,
        le=5.0,
    )

    # --- health ---
    gnss_timeout_s: float = setting(
        0.5, "No fix of ok quality for this long: degraded.", gt=0.0, le=60.0
    )
    dead_reckoning_max_s: float = setting(
        10.0, "No GNSS position fused for this long: lost.", gt=0.0, le=600.0
    )
    lost_position_sigma_m: float = setting(
        0.5, "Horizontal position 1σ (larger axis) above this: lost.", gt=0.0, le=100.0
    )
    odometry_timeout_s: float = setting(
        0.2, "No odometry for this long: degraded (the model coasts).", gt=0.0, le=60.0
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        problems = []
        if self.origin == "config" and self.origin_lat_deg == 0.0 and self.origin_lon_deg == 0.0:
            problems.append(
                ConfigProblem(
                    f"{path}.origin_lat_deg",
                    "0",
                    "origin is config but origin_lat_deg and origin_lon_deg are both 0 (the "
                    "Gulf of Guinea): the field's coordinates were most likely not set",
                    "the surveyed latitude and longitude of the field's origin",
                )
            )
        if self.dead_reckoning_max_s <= self.gnss_timeout_s:
            problems.append(
                ConfigProblem(
                    f"{path}.dead_reckoning_max_s",
                    f"{self.dead_reckoning_max_s:g}",
                    f"not longer than gnss_timeout_s ({self.gnss_timeout_s:g} s): the "
                    "estimate would go lost without ever being degraded",
                    f"dead_reckoning_max_s > gnss_timeout_s = {self.gnss_timeout_s:g}",
                )
            )
        return problems
