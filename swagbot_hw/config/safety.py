"""Config sections of the safety layer: the command gate and the fail-safe area."""

from __future__ import annotations

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem


class GateSettings(Section):
    """Limits of the command gate, the only path to the wheel CAN frames."""

    max_wheel_speed_mps: float = setting(
        1.5,
        "Largest wheel ground speed the gate lets through; faster commands are clamped.",
        gt=0.0,
        le=5.0,
        live=True,
    )
    max_steer_angle_deg: float = setting(
        90.0,
        "Largest steering angle magnitude of a module; larger commands are clamped.",
        gt=0.0,
        le=180.0,
    )
    command_timeout_s: float = setting(
        0.1,
        "If the control loop has not fed the gate for this long, the gate itself sends zero speed.",
        gt=0.0,
        le=2.0,
    )
    max_accel_mps2: float = setting(
        0.5, "Largest rise of a wheel's speed magnitude per second.", gt=0.0, le=10.0, live=True
    )
    max_decel_mps2: float = setting(
        1.0,
        "Largest fall of a wheel's speed magnitude per second, in normal driving and when "
        "stopping (a 220 kg machine cannot stop instantly; the modules' brakes are sized for it).",
        gt=0.0,
        le=10.0,
    )
    max_jerk_mps3: float = setting(
        2.0,
        "Largest change of a wheel's acceleration per second in normal driving (stops are not "
        "jerk-limited: they brake at max_decel_mps2 at once).",
        gt=0.0,
        le=100.0,
    )
    max_steer_rate_degps: float = setting(
        90.0, "Largest steering rate of a module.", gt=0.0, le=1000.0
    )
    slow_speed_ratio: float = setting(
        0.3,
        "Fraction of max_wheel_speed_mps allowed while a watchdog rule asks to SLOW.",
        gt=0.0,
        le=1.0,
    )
    stop_latency_s: float = setting(
        0.1,
        "Worst time from an obstacle entering the fail-safe area to braking: packet, check, "
        "gate, CAN and module reaction. Used by the stopping-distance check.",
        gt=0.0,
        le=2.0,
    )


class FailsafeAreaSettings(Section):
    """The fail-safe area (§3.4): forward semicircle ∪ forward sector, from the body edge."""

    semicircle_radius_m: float = setting(
        2.0,
        "Radius of the forward semicircle, measured from the body edge.",
        gt=0.0,
        le=20.0,
        paper="§3.4",
    )
    sector_angle_deg: float = setting(
        90.0,
        "Full angle of the forward sector.",
        gt=0.0,
        le=360.0,
        paper="§3.4",
    )
    sector_base_radius_m: float = setting(
        2.0,
        "Sector radius at standstill, from the body edge: r = base + gain · v.",
        gt=0.0,
        le=20.0,
        paper="§3.4",
    )
    sector_speed_gain_s: float = setting(
        1.0,
        "Sector radius growth with speed: r = base + gain · v.",
        ge=0.0,
        le=20.0,
        paper="§3.4",
    )


class FailsafeSettings(Section):
    """The per-packet fail-safe: which points count, and when the stop releases."""

    min_points: int = setting(
        3,
        "Intruding points in one packet needed to stop (a single noisy return is not an obstacle).",
        ge=1,
        le=1000,
    )
    ground_clearance_m: float = setting(
        0.2,
        "Points lower than this above the ground plane are ground (the perception ground "
        "model's tolerance, §3.1.1).",
        gt=0.0,
        le=2.0,
        paper="§3.1.1",
    )
    max_height_m: float = setting(
        2.5,
        "Points higher than this above the ground plane cannot be hit (branches, wires).",
        gt=0.0,
        le=20.0,
    )
    ground_model_max_age_s: float = setting(
        0.3,
        "Use the perception ground model of the last rotation to remove ground while it is at "
        "most this old (a rotation takes 0.1 s, perception up to 0.1 s, the next model follows "
        "0.1 s later); older or absent, the ground plane alone decides. 0 turns the model off.",
        ge=0.0,
        le=2.0,
    )
    ground_model_max_rise_m: float = setting(
        0.6,
        "Points higher than this above the ground plane are never dropped as ground by the "
        "model, whatever it says (a wrong model cannot hide a standing person; a 6° slope "
        "rises 0.47 m at 4.5 m).",
        gt=0.0,
        le=3.0,
    )
    obstructed_arc_deg: float = setting(
        140.0,
        "Returns at bearings beyond ±this from the LiDAR's forward direction hit the "
        "robot's own chassis and are ignored.",
        gt=0.0,
        le=180.0,
    )
    clear_hold_s: float = setting(
        1.0,
        "The stop releases once the area has been clear for this long (hysteresis "
        "against flapping).",
        gt=0.0,
        le=60.0,
    )
    clear_packets_count: int = setting(
        76,
        "...and at least this many clear packets arrived (76 ≈ one 10 Hz rotation at "
        "754 packets/s), so every bearing was seen clear.",
        ge=1,
        le=100000,
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        problems: list[ConfigProblem] = []
        if self.max_height_m <= self.ground_clearance_m:
            problems.append(
                ConfigProblem(
                    f"{path}.max_height_m",
                    f"{self.max_height_m:g}",
                    "not above ground_clearance_m: no point could ever stop the robot",
                    f"max_height_m > ground_clearance_m = {self.ground_clearance_m:g}",
                )
            )
        if (
            self.ground_model_max_age_s > 0
            and self.ground_model_max_rise_m <= self.ground_clearance_m
        ):
            # Safe, but the model could never drop a point: the robot still stops on every
            # hill while the config says the model is on. Off is spelled max age 0.
            problems.append(
                ConfigProblem(
                    f"{path}.ground_model_max_rise_m",
                    f"{self.ground_model_max_rise_m:g}",
                    "not above ground_clearance_m: the ground model could never drop a point "
                    "(to turn it off, set ground_model_max_age_s = 0)",
                    f"ground_model_max_rise_m > ground_clearance_m = {self.ground_clearance_m:g}",
                )
            )
        return problems


class WatchdogSettings(Section):
    """The watchdog's rules (`docs/safety.md`): persistence, escalation and recovery."""

    persist_s: float = setting(
        0.2,
        "A source must be failing this long before its rule acts (a glitch is not a fault).",
        ge=0.0,
        le=10.0,
    )
    recover_s: float = setting(
        1.0,
        "A failed source must be healthy this long before its stop releases.",
        ge=0.0,
        le=60.0,
    )
    gnss_stop_after_s: float = setting(
        10.0,
        "GNSS loss slows at once and stops after this long (dead reckoning meanwhile).",
        ge=0.0,
        le=600.0,
    )
    battery_critical_ratio: float = setting(
        0.05,
        "State of charge below which the robot stops and disarms.",
        ge=0.0,
        le=0.5,
    )


class SafetySettings(Section):
    """Safety layer: stop latch, fail-safe, watchdog and command gate."""

    gate: GateSettings = setting(GateSettings(), "Command gate limits.")
    failsafe_area: FailsafeAreaSettings = setting(
        FailsafeAreaSettings(), "Fail-safe area: any non-ground point inside stops the robot."
    )
    failsafe: FailsafeSettings = setting(FailsafeSettings(), "Per-packet fail-safe.")
    watchdog: WatchdogSettings = setting(WatchdogSettings(), "Watchdog rules.")
