"""The local planner and the mode switcher in the controller: one planning step at 5 Hz.

`LocalPlanning.step` runs in the `local_planner` task (its own thread, `Priority.PLANNER`)
on the robot and the bench, and inline at its virtual time in the lock-step simulation:

1. reads the robot's state (published by the control thread each tick: the localiser is
   only touched there), the newest tracks into an `AgentHistoryBuffer`, the static map,
   the fail-safe's latch and the long-term route (`reference_path`);
2. picks the local goal 10 m ahead along the route from the robot's projection (§4.3);
3. asks the mode switcher (Alg. 4, `planning/mode_switcher.py`) for a `Decision` with the
   plan made at the previous step (the planning delay is one step), and publishes it;
4. when the decision asks for a plan, asks for one from the state it expects after the
   delay (`planning.local.planner`: `planning/local/factory.py`), and collects it at the
   next step: in the controller the planner runs in a worker process
   (`planning.local.backend`, `swagbot_hw/local_planner_runner.py`), elsewhere inline; a
   planner that raises gives a FAILED plan, which the switcher turns into a named stop.

The control thread's autopilot reads `latest()` each tick and follows what it names: the
long-term route at the decision's speed ratio, the latest dynamic plan, or a hold; a
decision older than `stale_after_s` stops it with that reason (`docs/planners.md`).
Mode changes reach the operator as STATUSTEXT and the report.

With `planning.mode_switcher.policy_enabled`, `apply_policy` chooses the planner at each
waypoint reached (the autopilot calls it). Not wired yet (issue 11): weeding at waypoints
(the switcher is told no waypoint is ever reached, so it never enters WEEDING).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from control.tracker import PathGeometry
from planning.local.base import LocalPlan, LocalPlanner, RobotState
from planning.local.history import AgentHistoryBuffer
from planning.mode_switcher import Decision, ModeSwitcher, PlannerChoice, choose_planner
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.local_planner_runner import PlannerRunner, PlanRequest, as_runner
from swagbot_hw.messages import Path, Tracks
from swagbot_hw.runtime.stats import RollingStats

log = logging.getLogger(__name__)

#: The local goal's distance ahead along the long-term route (§4.3).
LOCAL_GOAL_AHEAD_M = 10.0


class LocalPlanning:
    """One planning step at a time (see the module docstring).

    Args:
        config: the controller's config.
        planner: the local planner, or a runner that holds it (a bare planner plans inline).
        robot_state: the newest robot state (None before the localiser has a pose).
        tracks: the newest tracks (None without perception).
        occupancy: the newest static map (None without one).
        route: the long-term reference path in use (None before AUTO has one).
        failsafe_active: whether the fail-safe holds the robot.
        notify: (text, level) to the operator.
        clock: monotonic seconds, for the planner's own budget only.
    """

    def __init__(
        self,
        config: SwagbotConfig,
        planner: LocalPlanner | PlannerRunner,
        *,
        robot_state: Callable[[], RobotState | None],
        tracks: Callable[[], Tracks | None],
        occupancy: Callable[[], Any],
        route: Callable[[], Path | None],
        failsafe_active: Callable[[], bool],
        notify: Callable[[str, str], None] | None = None,
    ) -> None:
        self.config = config
        self.runner = as_runner(planner)
        self.local = config.planning.local
        self.switcher = ModeSwitcher(
            config.planning.mode_switcher, dynamic_planner=self.runner.engages_dynamic_mode
        )
        self.stale_after_s = 3.0 * self.local.step_s
        self._robot_state = robot_state
        self._tracks = tracks
        self._occupancy = occupancy
        self._route = route
        self._failsafe_active = failsafe_active
        self._notify = notify or (lambda text, level: log.info("%s", text))
        self.histories = AgentHistoryBuffer()
        self._last_tracks: Tracks | None = None
        self._path: Path | None = None
        self._geometry: PathGeometry | None = None
        self._s_hint: float | None = None
        self._plan: LocalPlan | None = None
        self._decision: Decision | None = None
        self.events: list[dict[str, Any]] = []
        self.plan_statuses: Counter[str] = Counter()
        self.modes: Counter[str] = Counter()
        self.plan_times = RollingStats(4096)
        self.iterations = RollingStats(4096)
        self.planner_errors = 0
        self.steps = 0
        self._seq = 0
        self.policy_choices: list[dict[str, Any]] = []
        self.policy_skips = 0
        self._switch_lock = threading.Lock()
        self._wanted_planner: str | None = None

    @property
    def name(self) -> str:
        """The planner's name."""
        return self.runner.name

    def close(self) -> None:
        """Stop the planner's worker, if it has one."""
        self.runner.close()

    def apply_policy(
        self,
        waypoint_index: int,
        state_of_charge_ratio: float | None,
        remaining: tuple[float, float] | None,
    ) -> PlannerChoice | None:
        """The planner policy at a waypoint reached (`planning.mode_switcher.policy_enabled`,
        docs/mode-switcher.md): choose by the battery, the driven plan's estimate for the
        rest of the mission (energy J, time s) and the tracked agents within
        `metrics.agents_radius_m`, and switch when the choice differs. None (and a log line)
        without a battery reading or an estimate."""
        if state_of_charge_ratio is not None and not math.isfinite(state_of_charge_ratio):
            state_of_charge_ratio = None  # a malformed BMS value: no reading, counted below
        if remaining is not None and not all(math.isfinite(v) for v in remaining):
            remaining = None
        if state_of_charge_ratio is None or remaining is None:
            self.policy_skips += 1
            log.info(
                "planner policy at waypoint %d: no %s, planner stays %s",
                waypoint_index,
                "battery reading" if state_of_charge_ratio is None else "plan estimate",
                self.name,
            )
            return None
        capacity_j = self.config.robot.battery_capacity_wh * 3600.0
        robot, tracks = self._robot_state(), self._last_tracks
        crowd = 0
        if robot is not None and tracks is not None:
            radius = self.config.metrics.agents_radius_m
            crowd = sum(
                math.hypot(t.position_m[0] - robot.x_m, t.position_m[1] - robot.y_m) <= radius
                for t in tracks.tracks
            )
        choice = choose_planner(
            self.config.planning.mode_switcher,
            remaining_energy_j=max(state_of_charge_ratio, 0.0) * capacity_j,
            needed_energy_j=max(remaining[0], 0.0),
            reserve_energy_j=capacity_j * self.config.planning.long_term.battery_reserve_ratio,
            remaining_time_s=math.inf,  # missions carry no deadline
            needed_time_s=max(remaining[1], 0.0),
            crowd_agents_count=crowd,
        )
        self.policy_choices.append(
            {"waypoint": waypoint_index, "planner": choice.planner, "reason": choice.reason}
        )
        if choice.planner != self.name:
            self._notify(
                f"Planner policy at waypoint {waypoint_index}: {choice.reason}: "
                f"{choice.planner} (was {self.name})",
                "info",
            )
            self.switch_planner(choice.planner)
        return choice

    def switch_planner(self, name: str) -> None:
        """Plan with `name` from now on (`planning.local.planner` set live, or the policy):
        any thread. The planning thread hands it to the runner at its next step (the runner
        and its pipe are that thread's alone), which switches once it has built it."""
        with self._switch_lock:
            self._wanted_planner = name

    def latest(self) -> Decision | None:
        """The newest decision (any thread)."""
        return self._decision

    def step(self, now_s: float) -> Decision | None:
        """One planning step at `now_s` (monotonic s); None while there is no robot state."""
        robot = self._robot_state()
        if robot is None:
            return None
        # The plan asked for at the previous step: its worker had the step less the time to
        # observe and hand on (step_s − budget_s) to answer.
        with self._switch_lock:
            wanted, self._wanted_planner = self._wanted_planner, None
        if wanted is not None:
            self.runner.switch(wanted)
        fresh = self.runner.collect(max(0.0, self.local.step_s - self.local.mcts.budget_s))
        if fresh is not None:
            self._plan = fresh
            self._count(fresh)
        self.switcher.set_dynamic_planner(self.runner.engages_dynamic_mode)  # after a switch
        tracks = self._tracks()
        if tracks is not None and tracks is not self._last_tracks:
            self._last_tracks = tracks
            self.histories.update(tracks.stamp_s, tracks.tracks)
        obstacles = np.array(
            [t.position_m[:2] for t in tracks.tracks] if tracks is not None else [], np.float64
        ).reshape(-1, 2)
        decision = self.switcher.update(
            now_s, robot, obstacles, self._failsafe_active(), False, False, self._plan
        )
        self._decision = decision  # one reference assignment: the control thread reads it
        self.steps += 1
        self.modes[decision.mode.value] += 1
        for event in decision.events:
            self.events.append(
                {
                    "t_s": round(event.stamp_s, 3),
                    "from": event.from_mode.value,
                    "to": event.to_mode.value,
                    "reason": event.reason,
                    **({"problem": event.problem.value} if event.problem is not None else {}),
                }
            )
            self._notify(event.text, event.level)
        if decision.plan_from is not None:
            goal = self._local_goal(robot)
            if goal is not None:
                self._ask(decision.plan_from, goal, now_s)
        return decision

    def _local_goal(self, robot: RobotState) -> tuple[float, float] | None:
        path = self._route()
        if path is None:
            return None
        if path is not self._path:
            self._path, self._s_hint = path, None
            try:
                self._geometry = PathGeometry(path.points_m)
            except ValueError:
                self._geometry = None
        if self._geometry is None:
            return None
        projection = self._geometry.project(robot.x_m, robot.y_m, self._s_hint, window_m=6.0)
        self._s_hint = projection.s_m
        ahead = min(projection.s_m + LOCAL_GOAL_AHEAD_M, self._geometry.length_m)
        return self._geometry.point_at(ahead)

    def _ask(self, start: RobotState, goal: tuple[float, float], now_s: float) -> None:
        self._seq += 1
        agents = self.histories.observations(now_s, self.local.observed_steps, self.local.step_s)
        self.runner.submit(
            PlanRequest(
                self._seq,
                start,
                tuple(agents),
                self._occupancy(),
                goal,
                self.local.mcts.budget_s,
                self.local.step_s,
            )
        )

    def _count(self, plan: LocalPlan) -> None:
        if "exception" in plan.stats:
            self.planner_errors += 1
        self.plan_statuses[plan.status.value] += 1
        elapsed = plan.stats.get("elapsed_s")
        if isinstance(elapsed, float) and math.isfinite(elapsed):
            self.plan_times.add(elapsed)
        iterations = plan.stats.get("iterations")
        if isinstance(iterations, int):
            self.iterations.add(float(iterations))

    def report(self) -> dict[str, Any]:
        """The report's `local_planning` section."""
        times = self.plan_times.summary_ms()
        return {
            "local_planning": {
                "planner": self.runner.name,
                "runner": self.runner.report(),
                "steps": self.steps,
                "modes": dict(self.modes),
                "plans": dict(self.plan_statuses),
                "planner_errors": self.planner_errors,
                "plan_time_ms": {
                    k: round(v, 2) if math.isfinite(v) else None for k, v in times.items()
                },
                "iterations_median": (
                    self.iterations.percentile(50.0) if self.iterations.count else None
                ),
                "events": self.events[-200:],
                "policy_choices": self.policy_choices[-100:],
                "policy_skips": self.policy_skips,
            }
        }


def plan_path(plan: LocalPlan, stamp_s: float, max_speed_mps: float) -> Path | None:
    """The dynamic plan as a reference path for the tracker: its points, at its mean speed
    (at least 0.1 m/s, at most `max_speed_mps`); None for a plan without two distinct
    points or with a non-finite one (the robot holds)."""
    points = plan.path_xy_m
    if points.shape[0] < 2 or not np.all(np.isfinite(points)):
        return None
    steps = np.diff(points, axis=0)
    length = float(np.hypot(steps[:, 0], steps[:, 1]).sum())
    if length < 1e-3:
        return None
    speed = min(max(length / (plan.step_s * (points.shape[0] - 1)), 0.1), max_speed_mps)
    return Path(stamp_s, points, speed, source="local_planner")
