"""The hierarchical mode switcher (§3.4, Alg. 4) and the planner policy: the latch and the
edge of the area, the slow-down over the planning delay and the state planned from, the
fail-safe's priority, the weed cycle (done, timeout, fault), blocked and missing plans, the
area's dependence on speed and direction of travel, the policy's thresholds, and one event
per mode change."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from planning.local.base import LocalPlan, LocalPlanStatus, RobotState
from planning.mode_switcher import (
    PLANNER_FAILSAFE_ONLY,
    PLANNER_MCTS_GRNN,
    PLANNER_POTENTIAL_FIELD,
    Decision,
    Mode,
    ModeSwitcher,
    Problem,
    Reference,
    choose_planner,
    expected_state,
    local_to_base,
)
from swagbot_hw.config.loader import validate_config
from swagbot_hw.config.planning import ModeSwitcherSettings
from swagbot_hw.errors import ConfigError

NO_OBSTACLES = np.zeros((0, 2))


def state(
    t_s: float = 0.0,
    x_m: float = 0.0,
    y_m: float = 0.0,
    yaw_rad: float = 0.0,
    vx_mps: float = 0.0,
    vy_mps: float = 0.0,
) -> RobotState:
    return RobotState(t_s, x_m, y_m, yaw_rad, vx_mps, vy_mps)


def plan(status: LocalPlanStatus = LocalPlanStatus.OK, note: str = "") -> LocalPlan:
    return LocalPlan(np.array([[0.0, 0.0], [0.2, 0.0]]), status, 0.2, note=note)


class Drive:
    """Feeds a switcher step by step with defaults for the inputs a test does not vary."""

    def __init__(self, **settings: Any) -> None:
        self.switcher = ModeSwitcher(ModeSwitcherSettings(**settings))
        self.decisions: list[Decision] = []

    def step(
        self,
        t_s: float,
        obstacles: Any = NO_OBSTACLES,
        *,
        robot: RobotState | None = None,
        failsafe: bool = False,
        reached: bool = False,
        done: bool = False,
        local_plan: LocalPlan | None = None,
        fault: bool = False,
    ) -> Decision:
        robot = robot if robot is not None else state(t_s)
        decision = self.switcher.update(
            t_s, robot, obstacles, failsafe, reached, done, local_plan, weeder_fault=fault
        )
        self.decisions.append(decision)
        return decision

    def events(self) -> list[tuple[Mode, Mode]]:
        return [(e.from_mode, e.to_mode) for d in self.decisions for e in d.events]


AHEAD_3M = np.array([[3.0, 0.0]])


# --- latch ---------------------------------------------------------------------------------


def test_dynamic_mode_latches_two_seconds_after_the_last_trigger_then_releases() -> None:
    drive = Drive()
    assert drive.step(0.0, AHEAD_3M).mode is Mode.DYNAMIC
    assert drive.step(0.2, NO_OBSTACLES, local_plan=plan()).reference is Reference.DYNAMIC_PLAN
    for t_s in (0.4, 1.0, 1.5, 1.99):
        decision = drive.step(t_s, NO_OBSTACLES, local_plan=plan())
        assert decision.mode is Mode.DYNAMIC, t_s
        assert decision.latch_remaining_s == pytest.approx(2.0 - t_s)
        assert decision.plan_from is not None  # plans stay fresh while latched
    released = drive.step(2.0, NO_OBSTACLES, local_plan=plan())
    assert released.mode is Mode.LONG_TERM
    assert released.reference is Reference.LONG_TERM_ROUTE and released.speed_ratio == 1.0
    assert released.plan_from is None
    assert drive.events() == [(Mode.LONG_TERM, Mode.DYNAMIC), (Mode.DYNAMIC, Mode.LONG_TERM)]


def test_a_new_trigger_restarts_the_latch() -> None:
    drive = Drive()
    drive.step(0.0, AHEAD_3M)
    drive.step(1.5, AHEAD_3M)
    assert drive.step(3.4, NO_OBSTACLES).mode is Mode.DYNAMIC_STOP  # latched; no plan came
    assert drive.step(3.5, NO_OBSTACLES).mode is Mode.LONG_TERM


def flicker(drive: Drive, duration_s: float) -> None:
    """An obstacle on the edge of the semicircle, beside the robot (where the sector does
    not reach), in and out on alternate steps: a plan arrives each step."""
    for k in range(round(duration_s / 0.2)):
        y_m = 3.99 if k % 2 == 0 else 4.01
        drive.step(k * 0.2, np.array([[0.0, y_m]]), robot=state(k * 0.2), local_plan=plan())


def test_an_obstacle_on_the_edge_of_the_area_does_not_make_the_modes_oscillate() -> None:
    drive = Drive()
    flicker(drive, 10.0)
    assert [d.mode for d in drive.decisions[1:]] == [Mode.DYNAMIC] * (len(drive.decisions) - 1)
    assert drive.events() == [(Mode.LONG_TERM, Mode.DYNAMIC)]


def test_without_the_latch_the_same_edge_oscillates() -> None:
    drive = Drive(latch_s=0.0)
    flicker(drive, 10.0)
    assert len(drive.events()) >= 40  # the latch is what prevents it


def test_slowing_down_shrinks_the_area_and_the_latch_holds_the_mode() -> None:
    # 5 m ahead: inside the sector at 1 m/s (4 + 2·1 = 6 m), outside at 0.4 m/s (4.8 m).
    drive = Drive()
    ahead = np.array([[5.0, 0.0]])
    assert drive.step(0.0, ahead, robot=state(0.0, vx_mps=1.0)).mode is Mode.DYNAMIC
    for t_s in (0.2, 0.4, 1.8):
        decision = drive.step(t_s, ahead, robot=state(t_s, vx_mps=0.4), local_plan=plan())
        assert decision.area_obstacles_count == 0 and decision.mode is Mode.DYNAMIC
    assert drive.step(2.0, ahead, robot=state(2.0, vx_mps=0.4)).mode is Mode.LONG_TERM


# --- slow-down over the planning delay and the expected state ------------------------------


def test_engaging_slows_over_the_known_delay_and_plans_from_the_expected_state() -> None:
    drive = Drive(planning_delay_s=0.2, delay_speed_ratio=0.5)
    robot = state(10.0, x_m=2.0, y_m=1.0, yaw_rad=math.pi / 2, vy_mps=1.0)  # north, 1 m/s
    decision = drive.step(10.0, np.array([[2.0, 4.0]]), robot=robot)
    assert decision.mode is Mode.DYNAMIC
    assert decision.reference is Reference.LONG_TERM_ROUTE  # the current path
    assert decision.dynamic_plan is None
    assert decision.speed_ratio_at(10.0) == pytest.approx(1.0)
    assert decision.speed_ratio_at(10.1) == pytest.approx(0.75)
    assert decision.speed_ratio_at(10.2) == pytest.approx(0.5)
    assert decision.speed_ratio_at(12.0) == pytest.approx(0.5) == decision.speed_ratio
    start = decision.plan_from
    assert start is not None
    # 1 m/s ramping to 0.5 m/s over 0.2 s covers 0.15 m along the direction of travel.
    assert start.stamp_s == pytest.approx(10.2)
    assert (start.x_m, start.y_m) == pytest.approx((2.0, 1.15))
    assert (start.vx_mps, start.vy_mps) == pytest.approx((0.0, 0.5))
    assert start.yaw_rad == robot.yaw_rad


def test_the_expected_state_carries_the_pose_age_at_constant_velocity() -> None:
    moved = expected_state(state(9.9, vx_mps=2.0), now_s=10.0, delay_s=0.2, speed_factor=0.0)
    assert moved.x_m == pytest.approx(2.0 * 0.1 + 2.0 * 0.2 / 2)
    assert (moved.vx_mps, moved.stamp_s) == (0.0, pytest.approx(10.2))
    with pytest.raises(ValueError, match="speed factor"):
        expected_state(state(), 0.0, 0.2, 1.5)


def test_the_first_plan_ends_the_slow_down_and_a_stale_plan_is_never_followed() -> None:
    drive = Drive()
    old = plan()
    drive.step(0.0, NO_OBSTACLES, local_plan=old)
    waiting = drive.step(0.2, AHEAD_3M, local_plan=old)  # made before this encounter
    assert waiting.reference is Reference.LONG_TERM_ROUTE and waiting.dynamic_plan is None
    later = drive.step(0.4, AHEAD_3M, local_plan=old)
    assert later.dynamic_plan is None and later.speed_ratio == 0.5
    fresh = plan()
    following = drive.step(0.6, AHEAD_3M, local_plan=fresh)
    assert following.reference is Reference.DYNAMIC_PLAN and following.dynamic_plan is fresh
    assert following.speed_ratio_at(0.6) == 1.0


def test_engaging_from_standstill_holds_until_a_plan_arrives() -> None:
    drive = Drive()
    drive.step(0.0, AHEAD_3M, failsafe=True)
    decision = drive.step(0.2, AHEAD_3M)
    assert decision.mode is Mode.DYNAMIC and decision.reference is Reference.HOLD
    assert decision.speed_ratio_at(0.3) == 0.0  # never speeds up towards it without a plan


# --- fail-safe -------------------------------------------------------------------------------


def test_the_failsafe_stops_regardless_and_no_dynamic_plan_is_used() -> None:
    drive = Drive()
    drive.step(0.0, AHEAD_3M)
    current = plan()
    assert drive.step(0.2, AHEAD_3M, local_plan=current).dynamic_plan is current
    stopped = drive.step(0.4, AHEAD_3M, failsafe=True, local_plan=plan())
    assert stopped.mode is Mode.FAILSAFE_STOP and stopped.reference is Reference.HOLD
    assert stopped.speed_ratio_at(0.5) == 0.0
    assert stopped.dynamic_plan is None and stopped.plan_from is None
    resumed = drive.step(0.6, AHEAD_3M, local_plan=current)
    assert resumed.mode is Mode.DYNAMIC and resumed.dynamic_plan is None  # replan first
    assert drive.step(0.8, AHEAD_3M, local_plan=plan()).reference is Reference.DYNAMIC_PLAN


def test_the_failsafe_clears_back_to_the_long_term_route() -> None:
    drive = Drive(latch_s=0.0)
    assert drive.step(0.0, failsafe=True).mode is Mode.FAILSAFE_STOP
    assert drive.step(0.2).mode is Mode.LONG_TERM


def test_the_failsafe_pauses_the_weeder_and_the_cycle_is_asked_again() -> None:
    drive = Drive(weeder_timeout_s=5.0)
    assert drive.step(0.0, reached=True).weeder_request
    paused = drive.step(4.0, reached=True, failsafe=True)
    assert paused.mode is Mode.FAILSAFE_STOP and not paused.weeder_request
    again = drive.step(6.0, reached=True)
    assert again.mode is Mode.WEEDING and again.weeder_request  # a fresh timeout from 6 s
    assert drive.step(10.9, reached=True).mode is Mode.WEEDING


# --- weeding at a waypoint -----------------------------------------------------------------


def test_at_a_waypoint_the_robot_stops_then_weeds_until_done_then_drives_on() -> None:
    drive = Drive()
    moving = drive.step(0.0, reached=True, robot=state(0.0, vx_mps=0.5))
    assert moving.mode is Mode.WEEDING and moving.reference is Reference.HOLD
    assert not moving.weeder_request  # not while still moving
    # A done left over from the last waypoint does not end the new cycle.
    asked = drive.step(0.2, reached=True, done=True)
    assert asked.weeder_request
    assert drive.step(0.4, reached=True, done=True).mode is Mode.WEEDING
    assert drive.step(0.6, reached=True, done=False).weeder_request
    finished = drive.step(8.0, reached=True, done=True)
    assert finished.mode is Mode.LONG_TERM and finished.waypoint_complete
    assert not finished.weeder_request and finished.speed_ratio == 1.0
    assert finished.events[0].reason.startswith("weeded in 7.8 s")
    assert drive.switcher.weeded_count == 1
    # The flag still set afterwards does not weed the same waypoint twice.
    assert drive.step(8.2, reached=True, done=True).mode is Mode.LONG_TERM
    assert drive.step(8.4, reached=False).mode is Mode.LONG_TERM
    assert drive.step(30.0, reached=True).mode is Mode.WEEDING  # the next waypoint


def test_a_weeder_that_never_answers_ends_in_a_held_named_problem() -> None:
    drive = Drive(weeder_timeout_s=5.0)
    drive.step(0.0, reached=True)
    assert drive.step(4.99, reached=True).mode is Mode.WEEDING
    timed_out = drive.step(5.0, reached=True)
    assert timed_out.mode is Mode.FAULT_STOP and timed_out.problem is Problem.WEEDER_TIMEOUT
    assert not timed_out.weeder_request and timed_out.reference is Reference.HOLD
    assert "within 5 s" in timed_out.reason
    assert timed_out.events[0].level == "error"
    # Held: a late done, a clear area or time do not release it; the operator does.
    assert drive.step(6.0, reached=True, done=True).mode is Mode.FAULT_STOP
    assert drive.step(100.0).problem is Problem.WEEDER_TIMEOUT
    drive.switcher.clear_fault()
    cleared = drive.step(100.2)
    assert cleared.mode is Mode.LONG_TERM and cleared.waypoint_complete
    assert drive.switcher.weeded_count == 0


def test_clearing_a_fault_can_retry_the_weeder() -> None:
    drive = Drive(weeder_timeout_s=1.0)
    drive.step(0.0, reached=True)
    drive.step(1.0, reached=True)
    drive.switcher.clear_fault(retry_weeder=True)
    retry = drive.step(2.0, reached=True)
    assert retry.mode is Mode.WEEDING and retry.weeder_request


def test_with_skip_a_weeder_timeout_is_reported_and_the_robot_drives_on() -> None:
    drive = Drive(weeder_timeout_s=5.0, weeder_timeout_action="skip")
    drive.step(0.0, reached=True)
    skipped = drive.step(5.0, reached=True)
    assert skipped.mode is Mode.LONG_TERM and skipped.waypoint_complete
    assert skipped.problem is Problem.WEEDER_TIMEOUT and skipped.events[0].level == "error"
    assert "skipped" in skipped.reason


def test_a_weeder_fault_is_a_named_problem() -> None:
    drive = Drive()
    drive.step(0.0, reached=True)
    faulted = drive.step(0.2, reached=True, fault=True)
    assert faulted.mode is Mode.FAULT_STOP and faulted.problem is Problem.WEEDER_FAULT


def test_reaching_a_waypoint_in_dynamic_mode_weeds_and_resumes_dynamic() -> None:
    drive = Drive()
    drive.step(0.0, AHEAD_3M)
    weeding = drive.step(0.2, AHEAD_3M, reached=True, local_plan=plan())
    assert weeding.mode is Mode.WEEDING and weeding.weeder_request
    assert weeding.dynamic_plan is None and weeding.plan_from is None
    drive.step(0.4, AHEAD_3M, reached=True)
    after = drive.step(3.0, AHEAD_3M, reached=True, done=True, local_plan=plan())
    assert after.mode is Mode.DYNAMIC and after.reference is Reference.HOLD  # replans first


# --- plans that cannot be followed ---------------------------------------------------------


@pytest.mark.parametrize(
    ("status", "problem"),
    [
        (LocalPlanStatus.BLOCKED, Problem.PLAN_BLOCKED),
        (LocalPlanStatus.FAILED, Problem.PLAN_FAILED),
    ],
)
def test_a_blocked_or_failed_plan_stops_with_its_reason_until_a_good_one(
    status: LocalPlanStatus, problem: Problem
) -> None:
    drive = Drive()
    drive.step(0.0, AHEAD_3M)
    drive.step(0.2, AHEAD_3M, local_plan=plan())
    stopped = drive.step(0.4, AHEAD_3M, local_plan=plan(status, note="agents all around"))
    assert stopped.mode is Mode.DYNAMIC_STOP and stopped.problem is problem
    assert stopped.reference is Reference.HOLD and stopped.dynamic_plan is None
    assert stopped.reason == f"local plan {status.value}: agents all around"
    assert stopped.plan_from is not None and stopped.plan_from.vx_mps == 0.0  # keeps asking
    assert drive.step(0.6, AHEAD_3M).mode is Mode.DYNAMIC_STOP  # no new plan yet
    good = plan()
    assert drive.step(0.8, AHEAD_3M, local_plan=good).dynamic_plan is good
    assert drive.events() == [
        (Mode.LONG_TERM, Mode.DYNAMIC),
        (Mode.DYNAMIC, Mode.DYNAMIC_STOP),
        (Mode.DYNAMIC_STOP, Mode.DYNAMIC),
    ]


def test_a_silent_planner_stops_the_robot_after_the_plan_timeout() -> None:
    drive = Drive(plan_timeout_s=1.0)
    drive.step(0.0, AHEAD_3M)
    assert drive.step(1.0, AHEAD_3M).mode is Mode.DYNAMIC
    silent = drive.step(1.2, AHEAD_3M)
    assert silent.mode is Mode.DYNAMIC_STOP and silent.problem is Problem.PLAN_TIMEOUT
    assert drive.step(1.4, AHEAD_3M, local_plan=plan()).mode is Mode.DYNAMIC


# --- the area: speed, direction of travel, frames ------------------------------------------


def test_obstacles_are_turned_into_the_base_frame_with_the_pose() -> None:
    robot = state(x_m=10.0, y_m=5.0, yaw_rad=math.pi / 2)  # facing north
    base = local_to_base([[10.0, 8.0], [7.0, 5.0]], robot)
    assert base == pytest.approx(np.array([[3.0, 0.0], [0.0, 3.0]]))


def test_the_area_reaches_further_with_speed_along_the_direction_of_travel() -> None:
    switcher = ModeSwitcher(ModeSwitcherSettings())
    north_5m = [[10.0, 10.0]]
    standing = state(x_m=10.0, y_m=5.0, yaw_rad=math.pi / 2)
    rolling = state(x_m=10.0, y_m=5.0, yaw_rad=math.pi / 2, vy_mps=1.0)
    assert len(switcher.area_obstacles(standing, north_5m)) == 0  # 4 m at standstill
    assert len(switcher.area_obstacles(rolling, north_5m)) == 1  # 4 + 2·1 = 6 m


def test_forward_is_the_direction_of_travel_not_the_body_axis() -> None:
    switcher = ModeSwitcher(ModeSwitcherSettings())
    crabbing_west = state(yaw_rad=math.pi / 2, vx_mps=-1.0)  # facing north, moving west
    assert len(switcher.area_obstacles(crabbing_west, [[-5.0, 0.0]])) == 1
    assert len(switcher.area_obstacles(crabbing_west, [[0.0, 5.0]])) == 0
    reversing = state(vx_mps=-0.5)  # facing east, backing west
    assert len(switcher.area_obstacles(reversing, [[-3.0, 0.0]])) == 1
    assert len(switcher.area_obstacles(reversing, [[3.0, 0.0]])) == 0
    drive = Drive()
    behind = drive.step(0.0, np.array([[-3.0, 0.0]]), robot=state(0.0, vx_mps=1.0))
    assert behind.mode is Mode.LONG_TERM and behind.area_obstacles_count == 0


def test_without_a_local_planner_the_area_never_engages_dynamic() -> None:
    switcher = ModeSwitcher(ModeSwitcherSettings(), dynamic_planner=False)
    decision = switcher.update(0.0, state(), AHEAD_3M, False, False, False, None)
    assert decision.mode is Mode.LONG_TERM and decision.area_obstacles_count == 1
    assert "fail-safe only" in decision.reason


# --- events --------------------------------------------------------------------------------


def test_each_mode_change_emits_exactly_one_event_with_stamp_and_reason() -> None:
    drive = Drive(latch_s=0.0)
    drive.step(0.0)
    drive.step(0.2, AHEAD_3M)
    drive.step(0.4, AHEAD_3M, local_plan=plan())
    drive.step(0.6, AHEAD_3M, local_plan=plan())
    drive.step(0.8, AHEAD_3M, failsafe=True)
    drive.step(1.0, AHEAD_3M, failsafe=True)
    drive.step(1.2)
    drive.step(1.4)
    changes = [d for d in drive.decisions if d.events]
    assert [(d.stamp_s, d.events[0].from_mode, d.events[0].to_mode) for d in changes] == [
        (0.2, Mode.LONG_TERM, Mode.DYNAMIC),
        (0.8, Mode.DYNAMIC, Mode.FAILSAFE_STOP),
        (1.2, Mode.FAILSAFE_STOP, Mode.LONG_TERM),
    ]
    event = changes[0].events[0]
    assert event.stamp_s == 0.2 and event.level == "info"
    assert event.text == (
        "Mode dynamic: 1 obstacle in the dynamic-planning area, nearest 3.0 m: "
        "awaiting the first plan"
    )
    assert all(len(d.events) <= 1 for d in drive.decisions)


def test_time_must_not_go_backwards() -> None:
    drive = Drive()
    drive.step(1.0)
    with pytest.raises(ValueError, match="must be finite"):
        drive.step(0.5)


# --- planner policy ------------------------------------------------------------------------

SETTINGS = ModeSwitcherSettings()


def choose(
    remaining_kj: float,
    needed_kj: float = 1000.0,
    *,
    reserve_kj: float = 1000.0,
    remaining_time_s: float = math.inf,
    needed_time_s: float = 3600.0,
    crowd: int = 0,
    settings: ModeSwitcherSettings = SETTINGS,
) -> str:
    return choose_planner(
        settings,
        remaining_energy_j=remaining_kj * 1e3,
        needed_energy_j=needed_kj * 1e3,
        reserve_energy_j=reserve_kj * 1e3,
        remaining_time_s=remaining_time_s,
        needed_time_s=needed_time_s,
        crowd_agents_count=crowd,
    ).planner


def test_policy_energy_margin_thresholds() -> None:
    # usable = remaining − reserve (1000 kJ); needed 1000 kJ; healthy margin 25 %.
    assert choose(2250.0) == PLANNER_MCTS_GRNN  # +25 %: healthy
    assert choose(2249.0) == PLANNER_POTENTIAL_FIELD  # tight, no deadline
    assert choose(2000.0) == PLANNER_POTENTIAL_FIELD  # ±0 %
    assert choose(1999.0, remaining_time_s=3600.0) == PLANNER_POTENTIAL_FIELD  # short: energy
    assert choose(1000.0) == PLANNER_FAILSAFE_ONLY  # at reserve
    assert choose(900.0, crowd=10) == PLANNER_FAILSAFE_ONLY  # reserve wins over a crowd


def test_policy_time_margin_threshold_with_tight_energy() -> None:
    # 10 % short-time margin: 3960 s left for a 3600 s estimate is the boundary.
    assert choose(2100.0, remaining_time_s=3959.0) == PLANNER_MCTS_GRNN
    assert choose(2100.0, remaining_time_s=3960.0) == PLANNER_POTENTIAL_FIELD
    assert choose(2300.0, remaining_time_s=3000.0) == PLANNER_MCTS_GRNN  # healthy anyway
    quarter = ModeSwitcherSettings(policy_short_time_margin_ratio=0.25)  # exact in binary
    for remaining_time_s, planner in (
        (1249.0, PLANNER_MCTS_GRNN),
        (1250.0, PLANNER_POTENTIAL_FIELD),
    ):
        picked = choose(
            2100.0, remaining_time_s=remaining_time_s, needed_time_s=1000.0, settings=quarter
        )
        assert picked == planner, remaining_time_s


def test_policy_prefers_mcts_in_a_crowd_even_when_energy_is_short() -> None:
    assert choose(1500.0, crowd=1) == PLANNER_POTENTIAL_FIELD
    assert choose(1500.0, crowd=2) == PLANNER_MCTS_GRNN


def test_policy_thresholds_come_from_the_settings() -> None:
    strict = ModeSwitcherSettings(
        policy_healthy_energy_margin_ratio=1.0, policy_dense_crowd_count=5
    )
    assert choose(2500.0) == PLANNER_MCTS_GRNN
    assert choose(2500.0, settings=strict) == PLANNER_POTENTIAL_FIELD
    assert choose(1500.0, crowd=4, settings=strict) == PLANNER_POTENTIAL_FIELD
    assert choose(3000.0, settings=strict) == PLANNER_MCTS_GRNN


def test_policy_reports_its_margins_and_rejects_bad_inputs() -> None:
    picked = choose_planner(
        SETTINGS,
        remaining_energy_j=3e6,
        needed_energy_j=1e6,
        reserve_energy_j=1e6,
        remaining_time_s=7200.0,
        needed_time_s=3600.0,
        crowd_agents_count=0,
    )
    assert (picked.energy_margin_ratio, picked.time_margin_ratio) == (1.0, 1.0)
    assert "healthy" in picked.reason
    nothing_left = choose_planner(
        SETTINGS,
        remaining_energy_j=3e6,
        needed_energy_j=0.0,
        reserve_energy_j=1e6,
        remaining_time_s=0.0,
        needed_time_s=0.0,
        crowd_agents_count=0,
    )
    assert nothing_left.planner == PLANNER_MCTS_GRNN and math.isinf(
        nothing_left.energy_margin_ratio
    )
    with pytest.raises(ValueError, match="energies"):
        choose(-1.0)
    with pytest.raises(ValueError, match="NaN"):
        choose(2000.0, remaining_time_s=math.nan)


# --- settings ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("delay_speed_ratio", 1.5),
        ("plan_timeout_s", 0.0),
        ("standstill_speed_mps", 0.0),
        ("weeder_timeout_s", 0.0),
        ("weeder_timeout_action", "retry"),
        ("policy_healthy_energy_margin_ratio", -0.1),
        ("policy_short_time_margin_ratio", -0.1),
        ("policy_dense_crowd_count", 0),
    ],
)
def test_each_invalid_mode_switcher_value_is_rejected_by_name(key: str, value: Any) -> None:
    with pytest.raises(ConfigError) as caught:
        validate_config({"planning": {"mode_switcher": {key: value}}})
    assert [p.path for p in caught.value.problems] == [f"planning.mode_switcher.{key}"]


def test_a_plan_timeout_within_the_planning_delay_is_refused() -> None:
    with pytest.raises(ConfigError) as caught:
        validate_config({"planning": {"mode_switcher": {"plan_timeout_s": 0.2}}})
    (problem,) = caught.value.problems
    assert problem.path == "planning.mode_switcher.plan_timeout_s"
    assert "planning_delay_s = 0.2" in problem.allowed
