"""Config section of the MCTS single-step-simulation planner (`planning/local/mcts.py`, §3.3).

The planner searches a tree of robot motions, `horizon_steps` deep, each step lasting
`planning.local.step_s`; every iteration expands `expand_nodes_count` nodes with all their
valid actions and simulates the agents' response for all of them in one model call. The
step length, the observed history, the influence distance d and whether the robot may
reverse are `planning.local`'s (`LocalPlannerSettings`); this section holds the search's own
knobs and those of the constant-velocity response model (MCTS-CV). Nothing here is live.
"""

from __future__ import annotations

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem


class MctsSettings(Section):
    """The MCTS planner: horizon, action space, search, cost and collision, CV model."""

    # --- horizon and time ----------------------------------------------------------------------
    horizon_steps: int = setting(
        20,
        "Deepest node of the tree, in planning steps (20 × 0.2 s looks 4 s ahead).",
        ge=1,
        le=100,
    )
    budget_s: float = setting(
        0.15,
        "Time budget the planning loop gives one plan() call: the 200 ms planning step (§3.3) "
        "less the time to observe and to hand the plan on.",
        gt=0.0,
        le=2.0,
    )
    max_iterations_count: int = setting(
        0,
        "Stop after this many iterations even with budget left (0: only the budget stops).",
        ge=0,
        le=1_000_000,
    )
    max_nodes_count: int = setting(
        50_000,
        "Stop growing the tree at this many nodes (bounds the memory of the model states).",
        ge=100,
        le=10_000_000,
    )
    # --- action space --------------------------------------------------------------------------
    max_speed_mps: float = setting(
        1.0,
        "Fastest planned speed along the heading of travel (the cruise speed).",
        gt=0.0,
        le=3.0,
        paper="§4.3",
    )
    max_reverse_speed_mps: float = setting(
        0.3,
        "Fastest planned reversing speed; used only with planning.local.allow_reversing.",
        ge=0.0,
        le=3.0,
    )
    max_acceleration_mps2: float = setting(
        0.5,
        "Speed gained by the accelerate action, per second (one step gains this × step_s).",
        gt=0.0,
        le=5.0,
    )
    max_deceleration_mps2: float = setting(
        1.0,
        "Speed lost by the brake action, per second (one step loses this × step_s).",
        gt=0.0,
        le=5.0,
    )
    heading_changes_count: int = setting(
        5,
        "Heading changes per step, evenly spaced over ±max_heading_change_deg (odd: one is "
        "straight on).",
        ge=1,
        le=31,
    )
    max_heading_change_deg: float = setting(
        15.0,
        "Largest change of the heading of travel in one step.",
        ge=0.0,
        le=90.0,
    )
    max_standing_turn_deg: float = setting(
        90.0,
        "Largest change of the heading of travel in one step from rest (a swerve base sets "
        "off in any direction; 90: never backwards of the heading it stopped with).",
        ge=0.0,
        le=180.0,
    )
    # --- search --------------------------------------------------------------------------------
    expand_nodes_count: int = setting(
        8,
        "K: nodes selected and expanded per iteration (all their actions in one model call).",
        ge=1,
        le=256,
    )
    exploration_ratio: float = setting(
        0.5,
        "Weight of the UCB exploration bonus against the spread of the frontier's path "
        "costs (0: pure best-first).",
        ge=0.0,
        le=10.0,
    )
    merge_distance_m: float = setting(
        0.1,
        "A new node in the depth, position cell (this size), heading bin and speed bin of an "
        "existing one is not added (0: no merging).",
        ge=0.0,
        le=1.0,
    )
    max_agents_count: int = setting(
        20,
        "Agents simulated: the nearest this many to the robot (the others are ignored).",
        ge=0,
        le=500,
    )
    # --- cost and collision --------------------------------------------------------------------
    robot_radius_m: float = setting(
        1.5,
        "Radius of the robot's body circle (normally robot.body_radius_m).",
        gt=0.0,
        le=5.0,
        paper="§4.2",
    )
    collision_margin_m: float = setting(
        0.1,
        "A step collides with an agent when the gap between body and agent circles falls to "
        "this or below during it (0.1 m: at 0 the circle crossing had grazes of 0.2-2.4 cm "
        "where a predicted gap of 0 was planned, BENCHMARKS.md).",
        ge=0.0,
        le=3.0,
    )
    collision_std_ratio: float = setting(
        1.0,
        "The collision gap also grows by this many standard deviations of the agent's "
        "predicted position (major axis): far-ahead steps keep clear of where it may be.",
        ge=0.0,
        le=5.0,
    )
    min_clearance_m: float = setting(
        0.05,
        "Gaps below this count as this in α = 1/gap (keeps the cost finite near contact).",
        gt=0.0,
        le=1.0,
    )
    agent_cost_weight_coeff: float = setting(
        1.0,
        "Weight of Σ U·α against (R − G)² in the node cost (the paper: 1).",
        ge=0.0,
        le=10_000.0,
        paper="§3.3",
    )
    rollout_steps: int = setting(
        10,
        "L: steps of each new node's braking rollout (the robot brakes to a stop, the agents "
        "keep their last predicted step); 0: none (the paper's evaluation alone).",
        ge=0,
        le=100,
    )
    rollout_collision_cost_m2: float = setting(
        100.0,
        "P: cost added to a node whose braking rollout collides at step j, × (L − j + 1)/L "
        "(m², the unit of (R − G)²; 100 is as bad as being 10 m from the goal).",
        ge=0.0,
        le=1e6,
    )
    # --- constant-velocity response model ------------------------------------------------------
    cv_initial_std_m: float = setting(
        0.1,
        "CV model: standard deviation of an agent's position at the root (tracking noise).",
        ge=0.0,
        le=5.0,
    )
    cv_velocity_std_mps: float = setting(
        0.3,
        "CV model: standard deviation of the velocity error; σ² = σ0² + (q·k·step_s)².",
        ge=0.0,
        le=5.0,
    )
    cv_velocity_window_steps: int = setting(
        4,
        "CV model: the velocity is the least-squares slope of the last this many history "
        "steps (this + 1 positions).",
        ge=1,
        le=100,
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """The heading changes must include straight on."""
        problems: list[ConfigProblem] = []
        if self.heading_changes_count % 2 == 0:
            problems.append(
                ConfigProblem(
                    f"{path}.heading_changes_count",
                    f"{self.heading_changes_count}",
                    "even: the evenly spaced heading changes would leave out straight on, so "
                    "the robot could never hold its heading",
                    "an odd count",
                )
            )
        return problems
