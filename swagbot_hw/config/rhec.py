"""Config section of the RHEC path tracker (`[control.rhec]`, `control/rhec.py`, `docs/rhec.md`).

Receding-horizon estimation and control: a moving-horizon estimator (MHE) fits the slip
parameters to the last `estimation_window_points` poses, then a model-predictive controller
(MPC) plans `horizon_steps` steps of `mpc_step_s` with that slip, re-solved every
`solve_period_s`; the ticks in between drive the last plan. Both casadi problems are built
once at start-up from these settings; nothing here is live.
"""

from __future__ import annotations

from typing import Literal

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem


class RhecSettings(Section):
    """The RHEC tracker: horizons, solver, time budget, MPC weights and limits, MHE noise."""

    # --- horizons ------------------------------------------------------------------------------
    horizon_steps: int = setting(
        20, "MPC horizon N (steps of mpc_step_s; 20 × 0.1 s looks 2 s ahead).", ge=5, le=60
    )
    mpc_step_s: float = setting(
        0.1,
        "MPC step, decoupled from the 50 Hz tick so the horizon sees the path ahead.",
        ge=0.02,
        le=0.5,
    )
    solve_period_s: float = setting(
        0.1,
        "MPC re-solve period; the ticks in between drive the last plan (interpolated). At "
        "least the control tick (shorter: every tick), at most horizon_steps × mpc_step_s.",
        ge=0.02,
        le=0.5,
    )
    replan_deviation_m: float = setting(
        0.1,
        "Re-solve before solve_period_s when the pose is this far from the plan's prediction "
        "(a localisation jump, a push); 0: only on the period.",
        ge=0.0,
        le=5.0,
    )
    estimation_window_points: int = setting(
        10,
        "MHE window M: poses kept in the ring buffer (the newest ends the window).",
        ge=3,
        le=50,
    )
    estimation_sample_s: float = setting(
        0.1,
        "Spacing of the poses kept for the MHE, which runs when one is kept (0: every tick).",
        ge=0.0,
        le=1.0,
    )
    # --- solver --------------------------------------------------------------------------------
    solver: Literal["sqpmethod", "ipopt"] = setting(
        "sqpmethod",
        "NLP solver of both problems: sqpmethod (SQP with the qrqp QP solver) or ipopt.",
    )
    jit: bool = setting(
        False, "Compile the problems' derivatives to C at start-up (needs a C compiler, cc)."
    )
    max_iterations_count: int = setting(
        20,
        "Iteration cap per solve (SQP or interior-point); reaching it is a failed solve.",
        ge=1,
        le=500,
    )
    solve_budget_ms: float = setting(
        6.0,
        "Hard budget of one tick's estimation + control solves; over it the fallback drives.",
        ge=0.5,
        le=50.0,
    )
    # --- MPC limits ----------------------------------------------------------------------------
    max_speed_mps: float = setting(
        1.5, "Largest commanded wheel (kinematic) speed; forward only.", gt=0.0, le=5.0
    )
    max_acceleration_mps2: float = setting(
        0.5, "Largest increase of the commanded speed.", gt=0.0, le=5.0
    )
    max_deceleration_mps2: float = setting(
        1.0,
        "Largest decrease of the commanded speed; also the braking profile to the goal.",
        gt=0.0,
        le=5.0,
    )
    max_steer_rate_degps: float = setting(
        60.0, "Largest rate of the bicycle steering angle.", gt=0.0, le=360.0
    )
    # --- MPC weights ---------------------------------------------------------------------------
    cross_track_weight_coeff: float = setting(
        200.0, "Cost per m² of cross-track error at each step.", ge=0.0, le=1e5
    )
    along_track_weight_coeff: float = setting(
        5.0, "Cost per m² of along-track error (lagging the moving reference).", ge=0.0, le=1e5
    )
    heading_weight_coeff: float = setting(
        5.0, "Cost per rad² of heading error against the path.", ge=0.0, le=1e5
    )
    speed_weight_coeff: float = setting(
        10.0, "Cost per (m/s)² of body speed error against the reference.", ge=0.0, le=1e5
    )
    acceleration_weight_coeff: float = setting(
        1.0, "Cost per (m/s²)² of commanded acceleration (smooths speed).", gt=0.0, le=1e5
    )
    steer_rate_weight_coeff: float = setting(
        2.0, "Cost per (rad/s)² of steering rate (smooths steering).", gt=0.0, le=1e5
    )
    terminal_weight_ratio: float = setting(
        5.0, "Tracking weights at the last step, relative to the others.", ge=0.0, le=100.0
    )
    # --- MHE -----------------------------------------------------------------------------------
    position_std_m: float = setting(
        0.02,
        "Expected pose noise in x and y (weights the MHE's position residuals).",
        gt=0.0,
        le=5.0,
    )
    yaw_std_deg: float = setting(
        0.5,
        "Expected pose noise in yaw (weights the MHE's heading residuals).",
        gt=0.0,
        le=30.0,
    )
    longitudinal_slip_max_ratio: float = setting(
        0.5, "Upper bound of the estimated longitudinal slip s_l.", ge=0.0, le=0.9
    )
    yaw_slip_max_ratio: float = setting(
        0.5, "Upper bound of the estimated yaw slip (understeer) s_psi.", ge=0.0, le=0.9
    )
    lateral_slip_max_s: float = setting(
        1.0,
        "Upper bound of the estimated lateral slip c (0 turns its estimation off).",
        ge=0.0,
        le=5.0,
    )
    longitudinal_walk_ratio: float = setting(
        0.02,
        "Arrival cost: how far s_l may move per estimation (std); smaller is steadier.",
        gt=0.0,
        le=1.0,
    )
    yaw_walk_ratio: float = setting(
        0.05, "Arrival cost: how far s_psi may move per estimation (std).", gt=0.0, le=1.0
    )
    lateral_walk_s: float = setting(
        0.1, "Arrival cost: how far c may move per estimation (std).", gt=0.0, le=5.0
    )
    min_estimation_speed_mps: float = setting(
        0.1,
        "Below this commanded speed in the whole window the MHE is skipped (no data).",
        ge=0.0,
        le=2.0,
    )
    wheel_speed_lag_s: float = setting(
        0.15,
        "First-order lag of the wheel speeds behind their command, as the MHE models it.",
        ge=0.0,
        le=2.0,
    )
    steer_lag_s: float = setting(
        0.08,
        "First-order lag of the steering behind its command, as the MHE models it.",
        ge=0.0,
        le=2.0,
    )
    # --- path and health -----------------------------------------------------------------------
    goal_tolerance_m: float = setting(
        0.2, "Goal reached once the remaining arc length is below this.", gt=0.0, le=5.0
    )
    projection_window_m: float = setting(
        4.0,
        "Arc length searched around the previous projection (figure-eight crossings).",
        gt=0.0,
        le=100.0,
    )
    warm_fallback: bool = setting(
        True,
        "Run the fallback every tick (output discarded) so a takeover is bumpless; off: it is "
        "reset when it takes over.",
    )
    health_hold_s: float = setting(
        1.0, "Health stays degraded this long after the last fallback tick.", ge=0.0, le=60.0
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """The re-solve period against the horizon (the tick is checked by the tracker)."""
        problems: list[ConfigProblem] = []
        horizon_s = self.horizon_steps * self.mpc_step_s
        if self.solve_period_s > horizon_s + 1e-9:
            problems.append(
                ConfigProblem(
                    f"{path}.solve_period_s",
                    f"{self.solve_period_s:g}",
                    f"longer than the MPC horizon ({horizon_s:g} s): the ticks before the next "
                    "solve would have no plan to drive",
                    f"solve_period_s ≤ horizon_steps × mpc_step_s = {horizon_s:g}",
                )
            )
        return problems
