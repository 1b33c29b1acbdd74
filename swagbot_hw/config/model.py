"""The root config model and the checks that span sections."""

from __future__ import annotations

import math
from collections.abc import Iterator

from pydantic import BaseModel

from swagbot_hw.config.camera import CameraSettings
from swagbot_hw.config.can import CanSettings
from swagbot_hw.config.control import ControlSettings, ManualSettings
from swagbot_hw.config.fields import Section, setting
from swagbot_hw.config.gnss import GnssSettings
from swagbot_hw.config.imu import ImuSettings
from swagbot_hw.config.lidar import LidarSettings
from swagbot_hw.config.mavlink import MavlinkSettings
from swagbot_hw.config.perception import PerceptionSettings
from swagbot_hw.config.planning import PlanningSettings
from swagbot_hw.config.robot import RobotSettings
from swagbot_hw.config.runtime import (
    HealthSettings,
    LoggingSettings,
    LoopsSettings,
    RuntimeSettings,
)
from swagbot_hw.config.safety import SafetySettings
from swagbot_hw.config.sim import BenchSettings, MetricsSettings, SimSettings
from swagbot_hw.errors import ConfigProblem


class SwagbotConfig(Section):
    """The whole configuration of one controller (robot or bench)."""

    robot: RobotSettings = setting(RobotSettings(), "The machine.")
    runtime: RuntimeSettings = setting(RuntimeSettings(), "Process settings.")
    logging: LoggingSettings = setting(LoggingSettings(), "Logging.")
    loops: LoopsSettings = setting(LoopsSettings(), "Periodic tasks.")
    health: HealthSettings = setting(HealthSettings(), "Health derivation.")
    safety: SafetySettings = setting(SafetySettings(), "Safety layer.")
    planning: PlanningSettings = setting(PlanningSettings(), "Planners.")
    perception: PerceptionSettings = setting(PerceptionSettings(), "Perception pipeline.")
    sim: SimSettings = setting(SimSettings(), "Simulated world.")
    metrics: MetricsSettings = setting(MetricsSettings(), "Trial metrics.")
    bench: BenchSettings = setting(BenchSettings(), "Bench defaults.")
    camera: CameraSettings = setting(CameraSettings(), "Grasshopper3 camera.")
    gnss: GnssSettings = setting(GnssSettings(), "Trimble BD982 GNSS receiver.")
    imu: ImuSettings = setting(ImuSettings(), "Orientus V3 IMU.")
    lidar: LidarSettings = setting(LidarSettings(), "Velodyne VLP-16 LiDAR.")
    mavlink: MavlinkSettings = setting(MavlinkSettings(), "MAVLink ground-station link.")
    manual: ManualSettings = setting(ManualSettings(), "MANUAL mode (GCS joystick).")
    control: ControlSettings = setting(ControlSettings(), "AUTO mode: localisation, tracker.")
    can: CanSettings = setting(CanSettings(), "Wheel CAN bus: modules, BMS, e-stop, weeder.")

    def cross_check(self, path: str) -> list[ConfigProblem]:
        problems: list[ConfigProblem] = []
        control_period_s = 1.0 / self.loops.control.rate_hz
        timeout_s = self.safety.gate.command_timeout_s
        if timeout_s <= control_period_s:
            problems.append(
                ConfigProblem(
                    "safety.gate.command_timeout_s",
                    f"{timeout_s:g}",
                    f"not longer than one control period ({control_period_s:g} s): the gate "
                    "would stop the robot between two healthy control frames",
                    f"command_timeout_s > 1 / loops.control.rate_hz = {control_period_s:g}",
                )
            )
        problems.extend(self._failsafe_inside_dynamic_area())
        problems.extend(self._can_stop_inside_failsafe_area())
        problems.extend(self._field_has_a_fixed_origin())
        return problems

    def _field_has_a_fixed_origin(self) -> list[ConfigProblem]:
        # The field's terrain is in the local frame: a frame that moves to wherever the
        # first fix was at each start would move the whole map under the robot.
        terrain = self.planning.field.terrain_file
        origin = self.control.localisation.origin
        if not terrain or origin == "config":
            return []
        return [
            ConfigProblem(
                "control.localisation.origin",
                repr(origin),
                f"planning.field.terrain_file ({terrain}) is in the local frame, which needs a "
                "fixed origin",
                '"config" (with origin_lat_deg, origin_lon_deg, origin_height_m)',
            )
        ]

    def _can_stop_inside_failsafe_area(self) -> list[ConfigProblem]:
        # At top speed v, an obstacle first seen at the edge of the fail-safe sector
        # (base + gain·v beyond the body edge) must be cleared by the stopping distance:
        # v·t_latency + v²/(2·a_decel) ≤ base + gain·v (docs/safety.md).
        gate = self.safety.gate
        area = self.safety.failsafe_area
        v = gate.max_wheel_speed_mps
        stopping_m = v * gate.stop_latency_s + v * v / (2.0 * gate.max_decel_mps2)
        margin_m = area.sector_base_radius_m + area.sector_speed_gain_s * v
        if stopping_m <= margin_m:
            return []
        # The largest v that satisfies the inequality (positive root of the quadratic).
        a, t, g, b = (
            gate.max_decel_mps2,
            gate.stop_latency_s,
            area.sector_speed_gain_s,
            (area.sector_base_radius_m),
        )
        k = t - g
        v_max = a * (-k + math.sqrt(k * k + 2.0 * b / a))
        return [
            ConfigProblem(
                "safety.gate.max_wheel_speed_mps",
                f"{v:g}",
                f"cannot stop inside the fail-safe area: stopping distance {stopping_m:.2f} m "
                f"(v·stop_latency_s + v²/(2·max_decel_mps2)) > margin {margin_m:.2f} m "
                "(sector_base_radius_m + sector_speed_gain_s·v)",
                f"max_wheel_speed_mps ≤ {v_max:.2f} with these settings",
            )
        ]

    def _failsafe_inside_dynamic_area(self) -> list[ConfigProblem]:
        # The fail-safe is measured from the body edge, the dynamic-planning area from the
        # centre. If the fail-safe reached further, the robot would stop before the local
        # planner ever saw the obstacle, and the framework would degrade to fail-safe-only.
        body_m = self.robot.body_radius_m
        failsafe = self.safety.failsafe_area
        dynamic = self.planning.mode_switcher
        problems = []
        if failsafe.semicircle_radius_m + body_m > dynamic.semicircle_radius_m:
            problems.append(
                ConfigProblem(
                    "safety.failsafe_area.semicircle_radius_m",
                    f"{failsafe.semicircle_radius_m:g}",
                    "the fail-safe semicircle reaches beyond the dynamic-planning semicircle",
                    "semicircle_radius_m + robot.body_radius_m ≤ "
                    f"planning.mode_switcher.semicircle_radius_m = {dynamic.semicircle_radius_m:g}",
                )
            )
        if failsafe.sector_base_radius_m + body_m > dynamic.sector_base_radius_m:
            problems.append(
                ConfigProblem(
                    "safety.failsafe_area.sector_base_radius_m",
                    f"{failsafe.sector_base_radius_m:g}",
                    "the fail-safe sector reaches beyond the dynamic-planning sector at standstill",
                    "sector_base_radius_m + robot.body_radius_m ≤ planning.mode_switcher."
                    f"sector_base_radius_m = {dynamic.sector_base_radius_m:g}",
                )
            )
        if failsafe.sector_speed_gain_s > dynamic.sector_speed_gain_s:
            problems.append(
                ConfigProblem(
                    "safety.failsafe_area.sector_speed_gain_s",
                    f"{failsafe.sector_speed_gain_s:g}",
                    "the fail-safe sector grows with speed faster than the dynamic-planning sector",
                    "sector_speed_gain_s ≤ planning.mode_switcher.sector_speed_gain_s = "
                    f"{dynamic.sector_speed_gain_s:g}",
                )
            )
        return problems


def iter_sections(model: BaseModel, path: str = "") -> Iterator[tuple[str, BaseModel]]:
    """Every section of a config (the root first), with its dotted path."""
    yield path, model
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            yield from iter_sections(value, f"{path}.{name}" if path else name)


def cross_check(config: SwagbotConfig) -> list[ConfigProblem]:
    """Run every section's `cross_check`, returning all problems found."""
    problems: list[ConfigProblem] = []
    for path, section in iter_sections(config):
        check = getattr(section, "cross_check", None)
        if check is not None:
            problems.extend(check(path))
    return problems
