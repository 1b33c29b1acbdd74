"""Config sections of motion control."""

from __future__ import annotations

from typing import Literal

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.config.localisation import LocalisationSettings
from swagbot_hw.config.pure_pursuit import PurePursuitSettings
from swagbot_hw.config.rhec import RhecSettings


class ManualSettings(Section):
    """MANUAL mode: the GCS joystick (MAVLink MANUAL_CONTROL) drives the base."""

    max_speed_mps: float = setting(
        0.5, "Body speed at full stick (forward and sideways).", gt=0.0, le=2.0, live=True
    )
    max_yaw_rate_degps: float = setting(
        30.0, "Yaw rate at full stick.", gt=0.0, le=180.0, live=True
    )
    input_timeout_s: float = setting(
        0.5, "Joystick input older than this counts as released (zero).", gt=0.0, le=5.0
    )


class ControlSettings(Section):
    """AUTO mode: localisation, the path tracker and the speed it drives at (`docs/tuning.md`)."""

    tracker: Literal["pure_pursuit", "rhec"] = setting(
        "pure_pursuit",
        "Path tracker: pure_pursuit (holonomic pure pursuit + PID, the field trials) or rhec "
        "(receding-horizon estimation and control, Ackermann with slip, the simulated trials). "
        "At runtime: `Autopilot.select_tracker` (not a MAVLink parameter: those are numbers).",
        paper="§4.3",
    )
    cruise_speed_mps: float = setting(
        1.0,
        "Constant speed along the reference path (the paper's trackers follow it at constant "
        "speed).",
        gt=0.0,
        le=3.0,
        live=True,
        paper="§4.3",
    )
    localisation: LocalisationSettings = setting(
        LocalisationSettings(), "GNSS + IMU + odometry fusion (`docs/localisation.md`)."
    )
    pure_pursuit: PurePursuitSettings = setting(
        PurePursuitSettings(), "Pure pursuit + PID tracker (`docs/tuning.md`)."
    )
    rhec: RhecSettings = setting(RhecSettings(), "RHEC tracker (`docs/rhec.md`).")
