"""The local planner in its own process (`swagbot_hw/local_planner_runner.py`): answers a
step later, plans the newest request, survives a dead or hung worker, refuses a bad model
file at start, and the inline runner plans at submit."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest

from planning.local.base import AgentObservation, LocalPlan, LocalPlanStatus, RobotState
from swagbot_hw.config import SwagbotConfig, with_overrides
from swagbot_hw.errors import ConfigError
from swagbot_hw.local_planner_runner import (
    InlinePlannerRunner,
    PlanRequest,
    ProcessPlannerRunner,
)
from swagbot_hw.local_planning import LocalPlanning
from swagbot_hw.messages import Path, Track, Tracks

from .test_local_planning import _RaisingPlanner


def config(**overrides: object) -> SwagbotConfig:
    return with_overrides(
        SwagbotConfig(),
        {
            "planning.local.planner": "mcts_cv",
            "planning.local.mcts.max_iterations_count": 40,
            **overrides,
        },
    )


def request(seq: int, x_m: float = 0.0) -> PlanRequest:
    agent = AgentObservation(3, np.array([[6.0, 2.0 - 0.1 * k] for k in range(12)]))
    robot = RobotState(0.0, x_m, 0.0, 0.0, 1.0)
    return PlanRequest(seq, robot, (agent,), None, (10.0, 0.0), 0.1, 0.2)


def wait_for_plan(runner: ProcessPlannerRunner, timeout_s: float = 20.0) -> LocalPlan:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        plan = runner.collect()
        if plan is not None:
            return plan
        time.sleep(0.01)
    raise AssertionError(f"no plan in {timeout_s} s: {runner.report()}")


@pytest.fixture
def runner() -> Iterator[ProcessPlannerRunner]:
    notices: list[str] = []
    runner = ProcessPlannerRunner(
        config(**{"planning.local.process_hang_s": 1.0}),
        notify=lambda text, level: notices.append(text),
    )
    runner.notices = notices  # type: ignore[attr-defined]
    try:
        yield runner
    finally:
        runner.close()


def test_the_worker_answers_a_request_with_the_planners_plan(runner: ProcessPlannerRunner) -> None:
    assert runner.name == "mcts_cv" and runner.engages_dynamic_mode
    assert runner.collect() is None  # nothing asked yet
    runner.submit(request(1))
    plan = wait_for_plan(runner)
    assert plan.status is LocalPlanStatus.OK
    assert plan.path_xy_m.shape[0] >= 2 and tuple(plan.path_xy_m[0]) == (0.0, 0.0)
    assert plan.stats["iterations"] == 40
    assert runner.collect() is None  # collected once
    assert runner.report() == {
        "backend": "process",
        "requests": 1,
        "answers": 1,
        "late_answers": 0,
        "dropped_requests": 0,
        "restarts": 0,
        "switches": 0,
    }


def test_the_newest_request_wins_and_older_ones_are_dropped_or_counted_late(
    runner: ProcessPlannerRunner,
) -> None:
    for seq in range(1, 6):  # faster than the worker plans
        runner.submit(request(seq, x_m=float(seq)))
    deadline = time.monotonic() + 20.0
    last = None
    while runner._collected_seq < 5 and time.monotonic() < deadline:
        last = runner.collect() or last
        time.sleep(0.01)
    assert last is not None and tuple(last.path_xy_m[0]) == (5.0, 0.0)  # planned from seq 5
    report = runner.report()
    assert report["answers"] + report["dropped_requests"] == 5
    assert report["dropped_requests"] >= 1


def test_a_killed_worker_is_restarted_announced_and_answers_again(
    runner: ProcessPlannerRunner,
) -> None:
    os.kill(runner._process.pid, signal.SIGKILL)
    runner._process.join(5.0)
    assert runner.collect() is None
    assert runner.restarts == 1
    assert "local planner process died (exit code -9): restarting it" in runner.notices  # type: ignore[attr-defined]
    runner.submit(request(1))
    assert wait_for_plan(runner).status is LocalPlanStatus.OK  # after the new worker's start


def test_a_stopped_worker_is_a_hang_after_process_hang_s(runner: ProcessPlannerRunner) -> None:
    pid = runner._process.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        runner.submit(request(1))
        time.sleep(1.2)  # process_hang_s 1.0
        assert runner.collect() is None
    finally:
        with contextlib.suppress(ProcessLookupError):  # killed by the restart
            os.kill(pid, signal.SIGCONT)
    assert runner.restarts == 1
    assert "hung: no answer in 1." in runner.last_restart_reason
    assert "(planning.local.process_hang_s 1 s)" in runner.last_restart_reason
    runner.submit(request(2))
    assert wait_for_plan(runner).status is LocalPlanStatus.OK


def test_a_bad_model_file_refuses_the_start_naming_the_key(tmp_path: object) -> None:
    bad = os.path.join(str(tmp_path), "grnn.pt")
    with open(bad, "wb") as file:
        file.write(b"not a model")
    with pytest.raises(ConfigError) as caught:
        ProcessPlannerRunner(
            config(**{"planning.local.planner": "mcts_grnn", "planning.local.grnn.model_file": bad})
        )
    assert caught.value.problems[0].path == "planning.local.grnn.model_file"


def test_the_inline_runner_plans_at_submit_and_a_raising_planner_gives_a_failed_plan() -> None:
    runner = InlinePlannerRunner(_RaisingPlanner())
    runner.submit(request(1))
    plan = runner.collect()
    assert plan is not None and plan.status is LocalPlanStatus.FAILED
    assert plan.note == "ZeroDivisionError: bug in the planner"
    assert plan.stats == {"exception": "ZeroDivisionError"} and plan.step_s == 0.2
    assert runner.collect() is None


def test_local_planning_follows_the_workers_plan_a_step_later(runner: ProcessPlannerRunner) -> None:
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    walker = Tracks(0.0, (Track(7, (5.0, 1.0, 0.0), (0.0, -0.5, 0.0), (1.0, 1.0, 1.7), 1.0),))
    planning = LocalPlanning(
        config(),
        runner,
        robot_state=lambda: robot,
        tracks=lambda: walker,
        occupancy=lambda: None,
        route=lambda: Path(0.0, np.array([[0.0, 0.0], [40.0, 0.0]]), 1.0),
        failsafe_active=lambda: False,
    )
    engaged = planning.step(0.0)
    assert engaged is not None and engaged.plan_from is not None  # asked for a plan
    wait_for = time.monotonic() + 20.0
    decision, now_s = engaged, 0.0
    while decision.dynamic_plan is None and time.monotonic() < wait_for:
        time.sleep(0.2)  # a planning step
        now_s += 0.2
        decision = planning.step(now_s) or decision
    assert decision.dynamic_plan is not None
    report = planning.report()["local_planning"]
    assert report["runner"]["backend"] == "process" and report["plans"]["ok"] >= 1


def test_the_worker_switches_planner_and_announces_it(runner: ProcessPlannerRunner) -> None:
    runner.switch("potential_field")
    runner.submit(request(1))
    plan = wait_for_plan(runner)  # the switch is handled before the request
    assert runner.name == "potential_field" and runner.report()["switches"] == 1
    assert "Local planner now potential_field (was mcts_cv)" in runner.notices  # type: ignore[attr-defined]
    assert "iterations" not in plan.stats  # not an MCTS plan
    runner.switch("failsafe_only")
    runner.submit(request(2))
    wait_for_plan(runner)
    assert runner.name == "failsafe_only" and not runner.engages_dynamic_mode


def test_a_switch_to_a_planner_that_cannot_be_built_keeps_the_old_one(tmp_path: object) -> None:
    bad = os.path.join(str(tmp_path), "grnn.pt")
    with open(bad, "wb") as file:
        file.write(b"not a model")
    notices: list[str] = []
    runner = ProcessPlannerRunner(
        config(**{"planning.local.grnn.model_file": bad}),
        notify=lambda text, level: notices.append(text),
    )
    try:
        runner.switch("mcts_grnn")
        runner.submit(request(1))
        assert wait_for_plan(runner).stats["iterations"] == 40  # still MCTS-CV
        assert runner.name == "mcts_cv"
        assert any(
            n.startswith("Local planner stays mcts_cv: mcts_grnn failed (ConfigError: ")
            for n in notices
        ), notices
    finally:
        runner.close()


def test_local_planning_switches_its_inline_planner_and_the_switcher_follows() -> None:
    from swagbot_hw.local_planner_runner import make_runner

    inline = config(**{"planning.local.backend": "inline"})
    planning = LocalPlanning(
        inline,
        make_runner(inline),
        robot_state=lambda: RobotState(0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        tracks=lambda: Tracks(0.0, (Track(7, (5.0, 1.0, 0.0), (0.0, 0.0, 0.0), (1, 1, 1.7), 1.0),)),
        occupancy=lambda: None,
        route=lambda: Path(0.0, np.array([[0.0, 0.0], [40.0, 0.0]]), 1.0),
        failsafe_active=lambda: False,
    )
    engaged = planning.step(0.0)
    assert engaged is not None and engaged.plan_from is not None  # MCTS-CV engages
    planning.switch_planner("failsafe_only")
    decision = planning.step(0.2)
    assert planning.name == "failsafe_only"
    assert decision is not None and decision.plan_from is None  # nothing to plan with
