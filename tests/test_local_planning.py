"""The local planner and mode switcher in the controller (`swagbot_hw/local_planning.py`):
decisions from tracks and the route, plans a step later, a raising planner and a stale
decision ending in named stops, and AUTO following what the decision names."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from planning.local.base import AgentObservation, LocalPlan, LocalPlanStatus, RobotState
from planning.local.factory import build_local_planner
from planning.mode_switcher import Mode, Problem, Reference
from swagbot_hw.config import SwagbotConfig, load_config, with_overrides
from swagbot_hw.local_planning import LocalPlanning, plan_path
from swagbot_hw.messages import Path, Track, Tracks
from swagbot_hw.sim.lockstep import SimOptions, run_sim

from .conftest import CONFIG_DIR
from .test_autopilot import in_auto_with_a_pose


def config(planner: str = "mcts_cv") -> SwagbotConfig:
    return with_overrides(
        SwagbotConfig(),
        {"planning.local.planner": planner, "planning.local.mcts.max_iterations_count": 40},
    )


ROUTE = Path(0.0, np.array([[0.0, 0.0], [40.0, 0.0]]), 1.0)


def walker(stamp_s: float, x: float, y: float) -> Tracks:
    return Tracks(stamp_s, (Track(7, (x, y, 0.0), (0.0, -0.5, 0.0), (1.0, 1.0, 1.7), 1.0),))


class _RaisingPlanner:
    """A planner with a bug: it raises (fault injection)."""

    name = "raising"

    def plan(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        occupancy: Any,
        local_goal_xy_m: tuple[float, float],
        budget_s: float,
    ) -> LocalPlan:
        raise ZeroDivisionError("bug in the planner")


def planning_with(planner: Any, tracks: list[Tracks | None], failsafe: list[bool]) -> LocalPlanning:
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    return LocalPlanning(
        config(),
        planner,
        robot_state=lambda: robot,
        tracks=lambda: tracks[0],
        occupancy=lambda: None,
        route=lambda: ROUTE,
        failsafe_active=lambda: failsafe[0],
    )


def test_an_agent_ahead_engages_the_planner_and_its_plan_is_followed_a_step_later() -> None:
    tracks: list[Tracks | None] = [None]
    planning = planning_with(build_local_planner("mcts_cv", config()), tracks, [False])
    first = planning.step(0.0)
    assert first is not None and first.mode is Mode.LONG_TERM
    assert first.reference is Reference.LONG_TERM_ROUTE and first.speed_ratio == 1.0
    tracks[0] = walker(0.2, 5.0, 1.0)  # inside the dynamic-planning area, walking across
    engaged = planning.step(0.2)
    assert engaged is not None and engaged.mode is Mode.DYNAMIC
    # Awaiting the first plan: the route, slowing over the planning delay.
    assert engaged.reference is Reference.LONG_TERM_ROUTE
    assert engaged.speed_ratio_at(0.4) < 1.0
    assert engaged.plan_from is not None and engaged.plan_from.stamp_s > 0.2
    following = planning.step(0.4)
    assert following is not None and following.reference is Reference.DYNAMIC_PLAN
    assert following.dynamic_plan is not None
    path = plan_path(following.dynamic_plan, 0.4, 1.0)
    assert path is not None and 0.1 <= path.speed_mps <= 1.0
    report = planning.report()["local_planning"]
    assert report["planner"] == "mcts_cv" and report["plans"]["ok"] >= 1
    assert [e["to"] for e in report["events"]] == ["dynamic"]


def test_a_planner_that_raises_stops_the_robot_with_the_named_problem() -> None:
    planning = planning_with(_RaisingPlanner(), [walker(0.0, 5.0, 1.0)], [False])
    planning.step(0.0)  # engages, asks for a plan: the planner raises
    stopped = planning.step(0.2)
    assert stopped is not None and stopped.mode is Mode.DYNAMIC_STOP
    assert stopped.reference is Reference.HOLD and stopped.problem is Problem.PLAN_FAILED
    assert "ZeroDivisionError: bug in the planner" in stopped.reason
    assert planning.planner_errors >= 1


def test_the_failsafe_holds_the_robot_whatever_the_planner() -> None:
    planning = planning_with(build_local_planner("mcts_cv", config()), [None], [True])
    decision = planning.step(0.0)
    assert decision is not None and decision.mode is Mode.FAILSAFE_STOP
    assert decision.reference is Reference.HOLD


def test_auto_waits_for_a_decision_drives_on_it_and_stops_on_a_stale_one() -> None:
    autopilot, now = in_auto_with_a_pose()
    planning = LocalPlanning(
        config(),
        build_local_planner("mcts_cv", config()),
        robot_state=lambda: autopilot.robot_state,
        tracks=lambda: None,
        occupancy=lambda: None,
        route=autopilot.reference_path.latest,
        failsafe_active=lambda: False,
    )
    autopilot.local_planning = planning
    command = autopilot.step(now)  # the route is made; no decision yet
    assert command is not None and command.max_wheel_speed_mps == 0.0
    assert autopilot.report()["tracking"]["followed_ticks"] == {"hold": 1}
    for k in range(1, 26):  # half a second: a decision every 0.2 s, ticks at 50 Hz
        t = now + 0.02 * k
        if k % 10 == 1:
            planning.step(t)
        command = autopilot.step(t)
    assert command is not None and command.max_wheel_speed_mps > 0.05
    assert autopilot.following == "long_term_route"
    late = now + 0.02 * 25 + planning.stale_after_s + 0.1  # the planning thread went silent
    command = autopilot.step(late)
    assert command is not None and command.max_wheel_speed_mps == 0.0
    assert autopilot.tracker_failed(late)  # the watchdog's tracker rule stops the robot
    assert "mode switcher decision" in autopilot.tracker_check(late)[1]


def sim_config(planner: str) -> SwagbotConfig:
    return with_overrides(
        load_config(CONFIG_DIR / "bench.toml", []),
        {"planning.local.planner": planner, "sim.trial.local_planner_iterations_count": 40},
    )


# MCTS-CV also drives the bench crowd (tests/bench/test_driving_bench.py) and the lock-step
# crowd mission below.
@pytest.mark.parametrize("planner", ["mcts_grnn", "potential_field"])
def test_the_lockstep_crowd_run_hands_encounters_to_the_planner_without_a_collision(
    planner: str,
) -> None:
    report = run_sim(sim_config(planner), SimOptions("crowd", 20.0, 1))
    local = report["local_planning"]
    assert local["planner"] == planner and local["planner_errors"] == 0
    assert local["modes"].get("dynamic", 0) > 0 and local["plans"].get("ok", 0) > 0
    assert report["tracking"]["followed_ticks"].get("dynamic_plan", 0) > 0
    assert report["collisions"] == 0
    assert report["tracking"]["progress_m"] > 3.0


def test_a_plan_becomes_one_tracker_path_and_a_non_finite_plan_holds() -> None:
    autopilot, now = in_auto_with_a_pose()
    plan = LocalPlan(np.array([[0.0, 0.0], [0.2, 0.0], [0.4, 0.0]]), LocalPlanStatus.OK, 0.2)
    first = autopilot._dynamic_path(plan, now)
    # The same object tick after tick: the trackers keep their progress and filters.
    assert first is not None and autopilot._dynamic_path(plan, now + 0.02) is first
    assert first.speed_mps == pytest.approx(1.0)
    broken = LocalPlan(np.array([[0.0, 0.0], [np.nan, 0.0]]), LocalPlanStatus.OK, 0.2)
    assert plan_path(broken, now, 1.0) is None  # the autopilot holds


# MCTS-GRNN drives the crowd mission on the bench (tests/bench/test_driving_bench.py).
@pytest.mark.parametrize("planner", ["mcts_cv", "potential_field"])
def test_the_lockstep_mission_among_the_crowd_reaches_a_waypoint(planner: str) -> None:
    report = run_sim(sim_config(planner), SimOptions("mission", 45.0, 1))
    local = report["local_planning"]
    assert local["planner_errors"] == 0 and local["modes"].get("dynamic", 0) > 0
    assert report["world"]["crowd"]["agents"] > 0
    assert report["collisions"] == 0
    assert report["mission"]["reached"] >= 1


def test_the_planner_policy_switches_at_a_waypoint_by_the_battery_and_the_estimate() -> None:
    from swagbot_hw.local_planner_runner import InlinePlannerRunner

    inline = config("mcts_cv")
    planning = LocalPlanning(
        inline,
        InlinePlannerRunner(build_local_planner("mcts_cv", inline), inline),
        robot_state=lambda: RobotState(0.0, 0.0, 0.0, 0.0),
        tracks=lambda: None,
        occupancy=lambda: None,
        route=lambda: ROUTE,
        failsafe_active=lambda: False,
    )
    capacity_j = inline.robot.battery_capacity_wh * 3600.0
    assert planning.apply_policy(2, None, (1e5, 100.0)) is None  # no battery reading
    assert planning.apply_policy(2, 0.9, None) is None  # no plan estimate
    # Bad input from the BMS or the plan is no reading, never an exception in the control
    # thread that calls this.
    assert planning.apply_policy(2, float("nan"), (1e5, 100.0)) is None
    assert planning.apply_policy(2, 0.9, (float("inf"), 100.0)) is None
    assert planning.policy_skips == 4
    assert planning.name == "mcts_cv"
    # Tight: 0.25 of the capacity above the 0.2 reserve, against a 0.22 estimate.
    tight = planning.apply_policy(3, 0.45, (0.22 * capacity_j, 600.0))
    assert tight is not None and tight.planner == "potential_field"
    assert "tight, time to spare" in tight.reason
    assert planning.name == "mcts_cv"  # the planning thread switches, at its next step
    planning.step(0.0)
    assert planning.name == "potential_field"
    at_reserve = planning.apply_policy(4, 0.2, (1e5, 100.0))
    assert at_reserve is not None and at_reserve.planner == "failsafe_only"
    planning.step(0.2)
    assert planning.name == "failsafe_only" and not planning.runner.engages_dynamic_mode
    report = planning.report()["local_planning"]
    assert [c["planner"] for c in report["policy_choices"]] == ["potential_field", "failsafe_only"]


def test_the_lockstep_mission_applies_the_planner_policy_at_its_first_waypoint() -> None:
    sets = {
        "planning.mode_switcher.policy_enabled": True,
        "sim.crowd.enabled": False,
    }
    report = run_sim(with_overrides(sim_config("mcts_cv"), sets), SimOptions("mission", 30.0, 1))
    assert report["mission"]["reached"] >= 1
    choices = report["local_planning"]["policy_choices"]
    # A full battery against a mission of a few percent of it: the paper's planner.
    assert choices and choices[0]["planner"] == "mcts_grnn", choices
    assert "healthy" in choices[0]["reason"]
    assert report["local_planning"]["planner"] == "mcts_grnn"
