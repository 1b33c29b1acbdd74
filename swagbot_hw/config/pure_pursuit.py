"""Config section of the pure-pursuit + PID path tracker (`control/pure_pursuit.py`).

Every parameter is declared here once, with its default and range; `docs/tuning.md` says
what each one does on the machine and how to tune it on grass.
"""

from __future__ import annotations

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem


class PurePursuitSettings(Section):
    """Pure pursuit with a lateral PID and Nav2 Regulated-Pure-Pursuit speed regulation."""

    # --- lookahead ----------------------------------------------------------------------------
    lookahead_time_s: float = setting(
        1.5,
        "Lookahead distance per unit speed: L = lookahead_time_s · v, clamped to the min/max.",
        gt=0.0,
        le=10.0,
    )
    min_lookahead_m: float = setting(
        1.2, "Shortest lookahead distance (at low speed).", gt=0.0, le=20.0
    )
    max_lookahead_m: float = setting(
        4.0, "Longest lookahead distance (at high speed).", gt=0.0, le=30.0
    )
    projection_window_m: float = setting(
        4.0,
        "The closest path point is searched this far ahead of the last one (and a quarter of it "
        "behind), so a path that crosses itself cannot make the tracker jump.",
        gt=0.0,
        le=100.0,
    )
    # --- lateral PID on the signed cross-track error ------------------------------------------
    lateral_kp_coeff: float = setting(
        1.0,
        "Proportional gain (1/s): lateral correction speed per metre of cross-track error.",
        ge=0.0,
        le=20.0,
    )
    lateral_ki_coeff: float = setting(
        0.3,
        "Integral gain (1/s²): removes the steady offset that slip leaves on a curve.",
        ge=0.0,
        le=20.0,
    )
    lateral_kd_coeff: float = setting(
        0.1,
        "Derivative gain (m/s of correction per m/s of cross-track rate, filtered).",
        ge=0.0,
        le=10.0,
    )
    derivative_filter_s: float = setting(
        0.3,
        "Time constant of the first-order filter on the cross-track rate (pose noise).",
        ge=0.0,
        le=2.0,
    )
    lateral_integral_limit_mps: float = setting(
        0.15,
        "Largest magnitude of the integral term's correction speed (integrator clamp).",
        ge=0.0,
        le=2.0,
    )
    max_lateral_speed_mps: float = setting(
        0.3,
        "Largest lateral correction speed: the holonomic vy limit, and in ackermann mode the "
        "limit of the equivalent pursuit-target shift (anti-windup stops integrating at it).",
        ge=0.0,
        le=2.0,
    )
    heading_kp_coeff: float = setting(
        0.3,
        "Yaw rate per radian of heading error to the path direction (1/s): turns a body that "
        "faces away from the path.",
        ge=0.0,
        le=10.0,
    )
    # --- regulation (Nav2 RPP) ----------------------------------------------------------------
    regulated_min_radius_m: float = setting(
        6.0,
        "Below this path radius ahead the speed scales by r / regulated_min_radius_m.",
        gt=0.0,
        le=200.0,
    )
    min_speed_mps: float = setting(
        0.2,
        "Floor of the curvature slow-down (never above the speed reference).",
        gt=0.0,
        le=3.0,
    )
    approach_distance_m: float = setting(
        2.0,
        "Within this arc length of the path end the speed ramps down linearly.",
        gt=0.0,
        le=50.0,
    )
    min_approach_speed_mps: float = setting(
        0.1,
        "Floor of the goal-approach ramp, so the robot still reaches the goal tolerance.",
        gt=0.0,
        le=1.0,
    )
    goal_tolerance_m: float = setting(
        0.15,
        "Within this distance of the path end (and this arc length of it) the goal is reached.",
        gt=0.0,
        le=5.0,
    )
    min_path_length_m: float = setting(
        0.2, "A path shorter than this is no path (NO_PATH, zero twist).", gt=0.0, le=10.0
    )
    max_accel_mps2: float = setting(
        0.5, "Largest rise of the commanded speed per second.", gt=0.0, le=10.0
    )
    max_decel_mps2: float = setting(
        1.0, "Largest fall of the commanded speed per second.", gt=0.0, le=10.0
    )
    max_tick_gap_s: float = setting(
        0.2,
        "A gap between pose stamps longer than this (or not positive) counts as one nominal "
        "period for the ramps and the PID, so a stall cannot release a speed jump.",
        gt=0.0,
        le=5.0,
    )
    nominal_period_s: float = setting(
        0.02, "The control loop's period, used where the stamps give no usable dt.", gt=0.0, le=1.0
    )
    # --- optional slip compensation -----------------------------------------------------------
    speed_ki_coeff: float = setting(
        0.0,
        "Integral gain (1/s) of the speed PI on measured progress speed; 0 switches it off.",
        ge=0.0,
        le=10.0,
    )
    max_speed_compensation_ratio: float = setting(
        0.2,
        "Largest fraction the speed PI may add to the commanded speed (slip it may make up).",
        ge=0.0,
        le=1.0,
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """Lookahead range, goal tolerance and ramp floors against each other."""
        problems: list[ConfigProblem] = []
        if self.max_lookahead_m < self.min_lookahead_m:
            problems.append(
                ConfigProblem(
                    f"{path}.max_lookahead_m",
                    f"{self.max_lookahead_m:g}",
                    "below min_lookahead_m: the lookahead range is empty",
                    f"max_lookahead_m ≥ min_lookahead_m = {self.min_lookahead_m:g}",
                )
            )
        if self.goal_tolerance_m >= self.approach_distance_m:
            problems.append(
                ConfigProblem(
                    f"{path}.goal_tolerance_m",
                    f"{self.goal_tolerance_m:g}",
                    "not below approach_distance_m: the robot would stop before it slows down",
                    f"goal_tolerance_m < approach_distance_m = {self.approach_distance_m:g}",
                )
            )
        if self.min_path_length_m > self.approach_distance_m:
            problems.append(
                ConfigProblem(
                    f"{path}.min_path_length_m",
                    f"{self.min_path_length_m:g}",
                    "above approach_distance_m: a short path could never be driven to its end",
                    f"min_path_length_m ≤ approach_distance_m = {self.approach_distance_m:g}",
                )
            )
        if self.min_approach_speed_mps > self.min_speed_mps:
            problems.append(
                ConfigProblem(
                    f"{path}.min_approach_speed_mps",
                    f"{self.min_approach_speed_mps:g}",
                    "above min_speed_mps: the goal approach would arrive faster than the "
                    "slowest curve speed",
                    f"min_approach_speed_mps ≤ min_speed_mps = {self.min_speed_mps:g}",
                )
            )
        return problems
