"""Config sections of the simulated world, the trials' metrics and the bench."""

from __future__ import annotations

from typing import Annotated

from pydantic import StringConstraints

from swagbot_hw.config.fields import Section, setting
from swagbot_hw.errors import ConfigProblem

ScenarioName = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,31}$")]


class CrowdSettings(Section):
    """The simulated ORCA crowd (§4.2)."""

    agent_min_speed_mps: float = setting(
        0.1,
        "Slowest preferred agent speed.",
        ge=0.0,
        le=5.0,
        paper="§4.2",
    )
    agent_max_speed_mps: float = setting(
        1.5,
        "Fastest preferred agent speed.",
        gt=0.0,
        le=5.0,
        paper="§4.2",
    )
    agent_radius_m: float = setting(0.5, "Agent radius.", gt=0.0, le=3.0, paper="§4.2")
    neighbour_distance_m: float = setting(
        1.5,
        "ORCA neighbour distance, measured between edges (not centres).",
        gt=0.0,
        le=20.0,
        paper="§4.2",
    )
    density_m2: float = setting(
        10.0,
        "Area per agent (10 dense, 25 sparse).",
        gt=0.0,
        le=10000.0,
        paper="§4.2",
    )

    enabled: bool = setting(True, "Scenarios that can have a crowd (mission) put one in.")
    max_agents_count: int = setting(
        100,
        "At most this many agents whatever the area and density (the bench casts every "
        "agent's rays in real time on one core).",
        ge=0,
        le=5000,
    )
    robot_visible: bool = setting(
        True,
        "Agents see the robot and avoid it (taking the whole avoidance: the robot runs no "
        "ORCA); false: they walk as if it were not there.",
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        if self.agent_min_speed_mps > self.agent_max_speed_mps:
            return [
                ConfigProblem(
                    f"{path}.agent_min_speed_mps",
                    f"{self.agent_min_speed_mps:g}",
                    "faster than agent_max_speed_mps",
                    f"agent_min_speed_mps ≤ agent_max_speed_mps = {self.agent_max_speed_mps:g}",
                )
            ]
        return []


class TrialSettings(Section):
    """The simulated trial's mission (§4.2)."""

    long_term_planner: bool = setting(
        True,
        "Plan the mission with the long-term planner on the trial's terrain (the roadmap is "
        "cached, `docs/bench.md`); false: AUTO drives straight legs in upload order.",
    )
    local_planner_iterations_count: int = setting(
        100,
        "MCTS iterations per decision in the lock-step sim, unless "
        "planning.local.mcts.max_iterations_count sets its own cap: the sim's planner runs on a "
        "frozen clock (the same run on any machine), so its time budget never stops it (a 0.2 s "
        "budget buys ≈ 300 on the 2-core VM with 5 agents, BENCHMARKS.md).",
        ge=1,
        le=100_000,
    )
    min_waypoints_count: int = setting(5, "Fewest waypoints.", ge=1, le=1000, paper="§4.2")
    max_waypoints_count: int = setting(12, "Most waypoints.", ge=1, le=1000, paper="§4.2")
    waypoint_spacing_m: float = setting(
        25.0,
        "Typical distance between consecutive waypoints.",
        gt=0.0,
        le=10000.0,
        paper="§4.2",
    )
    waypoint_accuracy_m: float = setting(
        5.0,
        "Acceptance radius of each waypoint (the paper uses 5, 2 and 1).",
        gt=0.0,
        le=100.0,
        paper="§4.2",
    )

    def cross_check(self, path: str) -> list[ConfigProblem]:
        if self.min_waypoints_count > self.max_waypoints_count:
            return [
                ConfigProblem(
                    f"{path}.min_waypoints_count",
                    str(self.min_waypoints_count),
                    "more than max_waypoints_count",
                    f"min_waypoints_count ≤ max_waypoints_count = {self.max_waypoints_count}",
                )
            ]
        return []


class VehicleSimSettings(Section):
    """The simulated robot body (`swagbot_hw/bench/body_plant.py`): how the ground answers
    the wheels (`control/vehicle_model.py`)."""

    longitudinal_slip_ratio: float = setting(
        0.05, "Fraction of wheel ground speed lost to slip (0: none).", ge=0.0, le=0.5
    )
    yaw_slip_ratio: float = setting(
        0.05,
        "Fraction of the wheels' yaw rate the body does not turn (understeer).",
        ge=0.0,
        le=0.5,
    )
    lateral_slip_s: float = setting(
        0.3,
        "Outward sliding per lateral acceleration: vy = −this · vx · yaw rate.",
        ge=0.0,
        le=5.0,
    )
    # Slope (`control/vehicle_model.py`, `apply_slope`); μ_r is planning.energy's.
    traction_coeff: float = setting(
        0.6,
        "Traction coefficient μ_t of the wheels on the ground (most tractive force over "
        "normal load; ≈ 0.6 tyres on grass, 0.3 wet grass, 0.8 dry soil); must exceed "
        "planning.energy.rolling_friction_coeff.",
        ge=0.1,
        le=1.5,
    )
    traction_slip_coeff: float = setting(
        0.1,
        "κ of the slope's slip Δs = −κ·ln(1 − tan ε/(μ_t − μ)) (Janosi–Hanamoto shear "
        "law: shear modulus ≈ 2 cm over a ≈ 0.2 m contact length); 0: slope adds no slip.",
        ge=0.0,
        le=1.0,
    )
    side_creep_ratio: float = setting(
        0.2,
        "Downhill creep across the track per speed per sine of the side slope: "
        "m·g/C_α (2.2 kN over ≈ 10 kN/rad cornering stiffness of four tyres on grass); "
        "0: none.",
        ge=0.0,
        le=2.0,
    )
    rate_hz: float = setting(100.0, "Integration rate of the body's motion.", ge=10.0, le=1000.0)


class SimSettings(Section):
    """The simulated world."""

    vehicle: VehicleSimSettings = setting(
        VehicleSimSettings(), "Robot body: wheel slip and the slope's effects."
    )
    crowd: CrowdSettings = setting(CrowdSettings(), "Crowd model.")
    trial: TrialSettings = setting(TrialSettings(), "Trial mission.")


class MetricsSettings(Section):
    """Trial metrics (§4.3)."""

    window_s: float = setting(
        1.0,
        "Length of the windows velocity and energy are averaged over.",
        gt=0.0,
        le=600.0,
        paper="§4.3",
    )
    agents_radius_m: float = setting(
        8.0,
        "Agents within this radius of the robot are counted for each window.",
        gt=0.0,
        le=100.0,
        paper="§4.3",
    )


class BenchSettings(Section):
    """The bench (`swagbot bench`); command-line options override these."""

    scenario: ScenarioName = setting("idle", "Scenario run when --scenario is not given.")
    duration_s: float = setting(
        30.0,
        "Run length when --duration is not given (from controller ready).",
        gt=0.0,
        le=86400.0,
    )
    seed: int = setting(0, "Random seed of the plant when --seed is not given.", ge=0, le=2**32 - 1)
    controller_start_timeout_s: float = setting(
        60.0,
        "Longest wait for the controller process to report ready.",
        gt=0.0,
        le=600.0,
    )
