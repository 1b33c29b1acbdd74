"""Config section of the potential-field local planner (`planning/local/potential_field.py`).

Every gain, radius and limit the planner uses is declared here once, with its default and
range; the planner's module docstring gives the potentials these numbers enter. The
planning step (`planning.local.step_s`) and the body radius (`robot.body_radius_m`) are not
repeated here: the planner takes them from their own sections.
"""

from __future__ import annotations

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem


class PotentialFieldSettings(Section):
    """Potential-field planner: attraction to the local goal, repulsion from agents
    (predicted at constant velocity) and from the dilated static map, integrated forward
    under the machine's speed, acceleration and turn-rate limits."""

    # --- horizon and goal ---------------------------------------------------------------------
    horizon_s: float = setting(
        15.0,
        "Time the robot is integrated forward per plan: past the 4 + 2v m dynamic-planning "
        "area, and longer than progress_window_s so that one plan can show a trap.",
        gt=0.0,
        le=60.0,
    )
    goal_tolerance_m: float = setting(
        0.5,
        "The plan ends when the robot comes this close to the local goal.",
        gt=0.0,
        le=10.0,
    )
    # --- attraction ---------------------------------------------------------------------------
    attraction_speed_mps: float = setting(
        1.0,
        "Speed the attraction alone asks for beyond arrival_radius_m (the cruise speed).",
        gt=0.0,
        le=3.0,
    )
    arrival_radius_m: float = setting(
        2.0,
        "Inside this distance of the goal the attraction falls linearly to zero at the goal.",
        gt=0.0,
        le=20.0,
    )
    # --- motion limits of the machine --------------------------------------------------------
    max_speed_mps: float = setting(
        1.2,
        "Top speed of a plan (attraction plus repulsion may ask for more; it is clamped).",
        gt=0.0,
        le=3.0,
    )
    max_accel_mps2: float = setting(
        0.5, "Largest rise of the planned speed per second.", gt=0.0, le=5.0
    )
    max_decel_mps2: float = setting(
        1.0, "Largest fall of the planned speed per second.", gt=0.0, le=5.0
    )
    max_turn_rate_degps: float = setting(
        45.0,
        "Largest rate of change of the direction of travel (the body turns with it).",
        gt=0.0,
        le=360.0,
    )
    max_lateral_accel_mps2: float = setting(
        0.5,
        "Largest v·ω while turning at speed: caps the turn rate at max_lateral_accel / v.",
        gt=0.0,
        le=5.0,
    )
    # --- repulsion from agents ---------------------------------------------------------------
    agent_influence_m: float = setting(
        4.0,
        "Gap between the body circle and an agent's circle beyond which the agent does not "
        "repel (ρ0); 4 m passes a person more than the fail-safe's 2 m from the body.",
        gt=0.0,
        le=20.0,
    )
    agent_repulsion_mps: float = setting(
        1.0,
        "Repulsion of an agent at half agent_influence_m (k in k·(ρ0/ρ − 1)).",
        ge=0.0,
        le=20.0,
    )
    agent_circulation_ratio: float = setting(
        1.0,
        "Sideways push around an agent, as a share of its repulsion (passes people on one "
        "side instead of stopping in front of them).",
        ge=0.0,
        le=10.0,
    )
    agent_lookahead_s: float = setting(
        1.5,
        "An agent closing in at speed c repels as if its gap were already c·τ smaller (τ), so "
        "that the robot turns away from an oncoming person in time.",
        ge=0.0,
        le=10.0,
    )
    velocity_window_steps: int = setting(
        4,
        "An agent's constant velocity is its mean over this many of its latest history steps.",
        ge=1,
        le=100,
    )
    # --- repulsion from the static map -------------------------------------------------------
    map_influence_m: float = setting(
        1.0,
        "Distance from the robot's centre to the nearest dilated cell beyond which a static "
        "obstacle does not repel (ρ0; the dilation already holds the body radius).",
        gt=0.0,
        le=10.0,
    )
    map_repulsion_mps: float = setting(
        1.0,
        "Repulsion of a static obstacle at half map_influence_m (k in k·(ρ0/ρ − 1)).",
        ge=0.0,
        le=20.0,
    )
    map_circulation_ratio: float = setting(
        1.0,
        "Sideways push along static obstacles, as a share of their repulsion (slides along "
        "a wall across the way instead of stopping at it).",
        ge=0.0,
        le=10.0,
    )
    min_clearance_m: float = setting(
        0.05,
        "Clearances are floored at this in the repulsion, so that the field stays finite.",
        gt=0.0,
        le=1.0,
    )
    # --- local minima ------------------------------------------------------------------------
    stall_window_s: float = setting(
        1.0,
        "The robot is stalled when it moved less than stall_distance_m over this long and "
        "did not turn round in place (net turn below half max_turn_rate_degps over it).",
        gt=0.0,
        le=30.0,
    )
    stall_distance_m: float = setting(
        0.1,
        "Net displacement over stall_window_s below which the robot is stalled.",
        gt=0.0,
        le=5.0,
    )

    progress_window_s: float = setting(
        12.0,
        "The robot is trapped when its distance to the goal has not fallen by "
        "progress_distance_m for this long away from agents (cycles in a concave obstacle).",
        gt=0.0,
        le=60.0,
    )
    progress_distance_m: float = setting(
        0.2,
        "Fall of the distance to the goal that counts as progress.",
        gt=0.0,
        le=10.0,
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """Goal radii, speeds and the stall window against each other."""
        problems: list[ConfigProblem] = []
        if self.goal_tolerance_m >= self.arrival_radius_m:
            problems.append(
                ConfigProblem(
                    f"{path}.goal_tolerance_m",
                    f"{self.goal_tolerance_m:g}",
                    "not below arrival_radius_m: the plan would end before the robot slows",
                    f"goal_tolerance_m < arrival_radius_m = {self.arrival_radius_m:g}",
                )
            )
        if self.attraction_speed_mps > self.max_speed_mps:
            problems.append(
                ConfigProblem(
                    f"{path}.attraction_speed_mps",
                    f"{self.attraction_speed_mps:g}",
                    "above max_speed_mps: the attraction alone would ask for more than the "
                    "top speed, and repulsion could no longer be seen in the speed",
                    f"attraction_speed_mps ≤ max_speed_mps = {self.max_speed_mps:g}",
                )
            )
        for name in ("stall_window_s", "progress_window_s"):
            window_s = getattr(self, name)
            if window_s > self.horizon_s:
                problems.append(
                    ConfigProblem(
                        f"{path}.{name}",
                        f"{window_s:g}",
                        "above horizon_s: the rule could never fire within one plan",
                        f"{name} ≤ horizon_s = {self.horizon_s:g}",
                    )
                )
        return problems
