"""Config sections of the planners: energy model, roadmap, long-term, local, mode switcher."""

from __future__ import annotations

from typing import Literal

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.config.grnn import GrnnSettings
from swagbot_hw.config.mcts import MctsSettings
from swagbot_hw.config.potential_field import PotentialFieldSettings
from swagbot_hw.errors import ConfigProblem


class EnergySettings(Section):
    """Power model P = (sin ε + μ cos ε) m g v + P_static (§4.3); m is `robot.mass_kg`."""

    rolling_friction_coeff: float = setting(
        0.0767,
        "Coefficient of rolling friction μ of the site.",
        ge=0.0,
        le=1.0,
        paper="§4.3",
    )
    static_power_w: float = setting(
        203.0,
        "Power drawn by computers, sensors and actuators at rest.",
        ge=0.0,
        le=10000.0,
        paper="§4.3",
    )
    gravity_mps2: float = setting(9.81, "Gravitational acceleration g.", gt=9.7, lt=9.9)


class RoadmapSettings(Section):
    """Probabilistic roadmap with clothoid edges (§3.2, §4.3)."""

    connection_radius_m: float = setting(
        4.0,
        "Nodes closer than this are joined by a clothoid edge (r_conn).",
        gt=0.0,
        le=50.0,
        paper="§4.3",
    )
    max_steering_angle_deg: float = setting(
        35.0,
        "Ackermann steering angle that sets the maximum edge curvature.",
        gt=0.0,
        lt=90.0,
        paper="§4.3",
    )
    samples_per_100_m2: float = setting(
        600.0,
        "Roadmap nodes sampled per 100 m² where the robot can stand: denser gives shorter, "
        "cheaper paths and better connectivity, but a slower build and slower queries.",
        gt=0.0,
        le=5000.0,
    )
    samples_count: int = setting(
        0,
        "Exact number of roadmap nodes to sample; 0 uses samples_per_100_m2.",
        ge=0,
        le=10_000_000,
    )
    max_sample_attempts_ratio: float = setting(
        20.0,
        "Rejection sampling gives up after this many draws per node wanted.",
        ge=1.0,
        le=1000.0,
    )
    goal_headings_count: int = setting(
        8,
        "Nodes per goal, at evenly spaced headings (the robot stops and can turn at a goal).",
        ge=1,
        le=64,
    )
    edge_step_m: float = setting(
        0.5,
        "Edges are checked for stability and collision at samples this far apart.",
        gt=0.0,
        le=5.0,
    )
    max_edge_turn_deg: float = setting(
        180.0,
        "An edge turns the robot by at most this much; larger turns are chains of edges.",
        gt=0.0,
        le=180.0,
    )
    max_tilt_deg: float = setting(
        15.0,
        "Steepest tilt of the robot on the terrain a node or edge sample may have.",
        gt=0.0,
        lt=60.0,
    )
    max_contact_residual_m: float = setting(
        0.1,
        "Largest distance of a wheel's ground from the fitted plane (or a ridge above it "
        "under the body) a node or edge sample may have.",
        ge=0.0,
        le=1.0,
    )
    clearance_m: float = setting(
        0.2,
        "Extra distance kept between the body circle and obstacles or no-go areas.",
        ge=0.0,
        le=5.0,
    )
    planning_speed_mps: float = setting(
        1.0,
        "Speed the edge time and energy costs are computed at.",
        gt=0.0,
        le=5.0,
    )
    seed: int = setting(
        0, "Random seed of the roadmap's sampling when none is given.", ge=0, le=2**32 - 1
    )


class LongTermSettings(Section):
    """The long-term planner (`planning/long_term.py`, `docs/planning.md`): tour, energy
    estimate against the battery, and its online output."""

    local_goal_ahead_m: float = setting(
        10.0,
        "The local goal moves along the reference path this far ahead of the robot.",
        gt=0.0,
        le=100.0,
        paper="§4.3",
    )
    reorder_goals: bool = setting(
        True,
        "Visit a mission's waypoints in the order of least energy (ATSP); false keeps the "
        "uploaded order (a mission or `swagbot plan --keep-order` may ask for it too). Read "
        "when a mission arrives.",
        live=True,
    )
    mission_end: Literal["last", "free"] = setting(
        "last",
        "Where a reordered MAVLink mission ends: at its last item, as the operator uploaded "
        "it (the gate, the shed), or 'free': after whichever waypoint is cheapest.",
    )
    plan_timeout_s: float = setting(
        10.0,
        "A plan request on which the planner process has spent this much CPU time without "
        "answering is a hung planner (a loop): the watchdog stops the robot and the process "
        "is restarted. CPU, not wall time: a process starved by a busy machine is slow, not "
        "hung (wall time where /proc is not readable).",
        gt=0.0,
        le=600.0,
    )
    plan_wall_timeout_s: float = setting(
        60.0,
        "A plan request not answered after this long however little CPU the process got (a "
        "deadlock, a stopped process) is a hung planner too.",
        gt=0.0,
        le=3600.0,
    )
    plan_retry_s: float = setting(
        5.0,
        "After a failed plan (an exception in the planner) the same request is sent again "
        "after this long; the robot stays stopped until one succeeds.",
        gt=0.0,
        le=600.0,
    )
    resume_tolerance_m: float = setting(
        1.0,
        "At AUTO start the mission's plan is driven as planned when the robot is within this "
        "of the plan's start (and heading the same way within 30°); otherwise the route from "
        "where it stands is planned again, in the plan's order.",
        gt=0.0,
        le=100.0,
    )
    battery_reserve_ratio: float = setting(
        0.2,
        "Share of robot.battery_capacity_wh a mission must leave unused: one whose estimated "
        "energy exceeds capacity × (state of charge − reserve) is refused before it starts.",
        ge=0.0,
        lt=1.0,
    )
    recover_descent_energy: bool = setting(
        False,
        "Plan with the paper's power model as is downhill, where its motion term goes "
        "negative (energy recovered); false floors it at 0 W. With recovery, a path's energy "
        "depends only on its plan length and net climb, so hills are never avoided, and "
        "descents steeper than about 10° give negative edge costs that the planner refuses.",
    )
    tour_time_limit_s: float = setting(
        1.0,
        "Time OR-Tools' guided local search runs on a tour of more than 16 places (the start, "
        "the waypoints and a return to the start); fewer are solved exactly in milliseconds.",
        gt=0.0,
        le=60.0,
    )


class LocalPlannerSettings(Section):
    """The response-aware local planner (MCTS over a GRNN response model, §3.3)."""

    planner: Literal["mcts_grnn", "mcts_cv", "potential_field", "failsafe_only"] = setting(
        "failsafe_only",
        "The local planner in AUTO (docs/planners.md): 'failsafe_only' follows the long-term "
        "route and only the fail-safe reacts (the behaviour before the local planners were "
        "wired in, kept as the default until MCTS-GRNN has passed the bench's crowd runs). "
        "Live (MAVLink LOC_PLANNER, the index of the name) between planners when the "
        "controller started with a dynamic one.",
        live=True,
        paper="§4",
    )
    backend: Literal["process", "inline"] = setting(
        "process",
        "Where the planner runs (swagbot_hw/local_planner_runner.py): 'process', a worker "
        "process of its own, so its Python and torch never hold the control and safety "
        "loops' interpreter; 'inline', in the local_planner thread (tests, measurements). "
        "The lock-step simulation always plans inline.",
    )
    process_hang_s: float = setting(
        3.0,
        "A worker process that holds a plan request this long without answering is killed "
        "and started again (the mode switcher's plan_timeout_s has stopped the robot by "
        "then); counted from the worker's ready, so building a planner (at start, after a "
        "switch) is not a hang.",
        gt=0.0,
        le=600.0,
    )
    step_s: float = setting(
        0.2,
        "Duration of one planning step (also the planning delay budget).",
        gt=0.0,
        le=2.0,
        paper="§3.3",
    )
    observed_steps: int = setting(
        12,
        "Observed steps of each agent's history fed to the response model.",
        ge=1,
        le=100,
        paper="§3.3",
    )
    influence_distance_m: float = setting(
        2.0,
        "Agents closer than d to a node add U·α with α = 1/|X − R| to its cost.",
        gt=0.0,
        le=20.0,
        paper="§3.3",
    )
    allow_reversing: bool = setting(
        False,
        "Whether plans may reverse (into the sensors' blind spot).",
        paper="§4.3",
    )
    mcts: MctsSettings = setting(
        MctsSettings(), "MCTS with single-step simulation (planning/local/mcts.py)."
    )
    grnn: GrnnSettings = setting(
        GrnnSettings(), "GRNN response model of MCTS-GRNN (planning/local/grnn.py)."
    )
    potential_field: PotentialFieldSettings = setting(
        PotentialFieldSettings(), "Potential-field planner (planning/local/potential_field.py)."
    )


class ModeSwitcherSettings(Section):
    """The hierarchical mode switcher (§3.4, Alg. 4, `docs/mode-switcher.md`): dynamic-planning
    area, latch, slow-down over the planning delay, weeding at waypoints, planner policy."""

    semicircle_radius_m: float = setting(
        4.0,
        "Radius of the forward semicircle of the dynamic-planning area, from the centre.",
        gt=0.0,
        le=50.0,
        paper="§3.4",
    )
    sector_angle_deg: float = setting(
        135.0,
        "Full angle of the forward sector of the dynamic-planning area.",
        gt=0.0,
        le=360.0,
        paper="§3.4",
    )
    sector_base_radius_m: float = setting(
        4.0,
        "Sector radius at standstill, from the centre: r = base + gain · v.",
        gt=0.0,
        le=50.0,
        paper="§3.4",
    )
    sector_speed_gain_s: float = setting(
        2.0,
        "Sector radius growth with speed: r = base + gain · v.",
        ge=0.0,
        le=20.0,
        paper="§3.4",
    )
    latch_s: float = setting(
        2.0,
        "Dynamic mode stays engaged this long after the last trigger.",
        ge=0.0,
        le=60.0,
        paper="§3.4",
    )
    planning_delay_s: float = setting(
        0.2,
        "Expected planner delay: slow along the current path and plan from the state "
        "expected after it.",
        ge=0.0,
        le=2.0,
        paper="§3.4",
    )
    delay_speed_ratio: float = setting(
        0.5,
        "When dynamic planning engages, the reference speed ramps down to this share of "
        "itself over planning_delay_s, along the current path, until the first plan arrives.",
        ge=0.0,
        le=1.0,
    )
    plan_timeout_s: float = setting(
        1.0,
        "In dynamic mode, no new local plan for this long stops the robot (a silent "
        "planner), until one arrives.",
        gt=0.0,
        le=10.0,
    )
    standstill_speed_mps: float = setting(
        0.05,
        "At a waypoint the weeder is asked to work only once the robot is slower than this.",
        gt=0.0,
        le=0.5,
    )
    weeder_timeout_s: float = setting(
        30.0,
        "A weeder that has not reported done this long after it was asked is a problem "
        "(weeder_timeout_action).",
        gt=0.0,
        le=600.0,
    )
    weeder_timeout_action: Literal["stop", "skip"] = setting(
        "stop",
        "After a weeder timeout or fault: 'stop' holds the robot with the problem named until "
        "the operator clears it; 'skip' raises the tool, reports it and drives on.",
    )
    policy_healthy_energy_margin_ratio: float = setting(
        0.25,
        "Planner policy: MCTS-GRNN while the usable energy (above the reserve) exceeds the "
        "mission's remaining estimate by at least this share of it.",
        ge=0.0,
        le=10.0,
    )
    policy_short_time_margin_ratio: float = setting(
        0.1,
        "Planner policy: with a tight energy margin, MCTS-GRNN (faster) rather than the "
        "potential field when the remaining time exceeds the estimate by less than this share.",
        ge=0.0,
        le=10.0,
    )
    policy_dense_crowd_count: int = setting(
        2,
        "Planner policy: this many agents within metrics.agents_radius_m (8 m) is a crowd, "
        "where MCTS-GRNN is both the fastest and the most frugal planner (§5.2).",
        ge=1,
        le=1000,
    )
    policy_enabled: bool = setting(
        False,
        "At each waypoint reached (the last excepted), choose the local planner by the policy "
        "(docs/mode-switcher.md) and switch to it; off: planning.local.planner stays as set. "
        "Needs a controller started with a dynamic planner and a long-term plan (its energy "
        "and time estimate for the rest of the mission).",
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """The plan timeout must leave the planner its known delay."""
        if self.plan_timeout_s > self.planning_delay_s:
            return []
        return [
            ConfigProblem(
                f"{path}.plan_timeout_s",
                f"{self.plan_timeout_s:g}",
                "not longer than the planner's known delay: the robot would stop before the "
                "first plan could arrive",
                f"plan_timeout_s > planning_delay_s = {self.planning_delay_s:g}",
            )
        ]


class FieldSettings(Section):
    """The field the robot works in, for the long-term planner (`docs/planning-mission.md`):
    its terrain in the local frame (the localisation origin), its fixed obstacles and the
    roadmap saved for it. Without a terrain file, AUTO drives straight legs in upload order."""

    terrain_file: str = setting(
        "",
        "Heightmap of the field (.npz or .csv, `swagbot plan --terrain`), x east and y north "
        "of the localisation origin; empty: no long-term planner.",
    )
    obstacles_file: str = setting(
        "", "Fixed obstacles and no-go areas (swagbot-obstacles JSON); empty: none."
    )
    roadmap_file: str = setting(
        "",
        "Roadmap saved for this field (`swagbot plan --save-roadmap`): loaded at start when it "
        "was built on this terrain, else built (tens of seconds for hectares) and written "
        "here; empty: built at every start and not kept.",
    )


class PlanningSettings(Section):
    """Every planner."""

    field: FieldSettings = setting(FieldSettings(), "The field: terrain, obstacles, roadmap.")
    energy: EnergySettings = setting(EnergySettings(), "Energy model of motion.")
    roadmap: RoadmapSettings = setting(RoadmapSettings(), "Roadmap generation.")
    long_term: LongTermSettings = setting(LongTermSettings(), "Long-term planner.")
    local: LocalPlannerSettings = setting(LocalPlannerSettings(), "Local dynamic planner.")
    mode_switcher: ModeSwitcherSettings = setting(
        ModeSwitcherSettings(), "Hierarchical mode switcher."
    )
