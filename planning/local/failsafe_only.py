"""Fail-safe only: the paper's "FS" baseline (§4), no dynamic planning, behind `LocalPlanner`.

In the FS trials the robot follows the long-term route at its nominal speed and the only
reaction to people and unexpected obstacles is the fail-safe (§3.4): it stops the robot when
anything enters the fail-safe area and waits for the path to clear. This planner is that
baseline put behind the same interface as the others, so that `--planner failsafe_only` runs
through the same code path, benchmarks and report: each step it returns the straight path
from the robot's state to the local goal at `cruise_speed_mps`, one point per planning step,
the last on the goal. It looks at neither the agents nor the static map, by design, so it is
never BLOCKED; it is FAILED only for non-finite input.

What the mode switcher (Alg. 4) does with it: `engages_dynamic_mode` is False, so the
switcher never enters dynamic mode with this planner:

- it skips the dynamic-planning area check, never slows for a planning delay (there is
  none) and never latches;
- it sends the tracker the long-term plan, as in its long-term mode ("path = LT.localGoal"):
  the reference route itself, not this plan's chord (on a bend the 10 m chord to the local
  goal cuts inside the route by its sagitta, 1.3 m on a 10 m radius);
- the fail-safe stays the only thing between the robot and a person.

A switcher that calls `plan` anyway (treating every planner alike) gets the straight path to
the local goal, which is what its long-term mode would send; that is why the plan is OK and
the path is straight rather than empty.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from planning.local.base import AgentObservation, Clock, LocalPlan, LocalPlanStatus, RobotState
from swagbot_hw.config.planning import LocalPlannerSettings


class FailSafeOnlyPlanner:
    """The FS baseline (see the module docstring).

    Args:
        cruise_speed_mps: the nominal speed along the route (`control.cruise_speed_mps`).
        local: the local planners' shared settings; only `step_s` is read.
        clock: read for `elapsed_s` only.

    Raises:
        ValueError: a cruise speed that is not finite and > 0.
    """

    name = "failsafe_only"
    engages_dynamic_mode = False
    """The mode switcher never enters dynamic mode with this planner."""

    def __init__(
        self,
        *,
        cruise_speed_mps: float = 1.0,
        local: LocalPlannerSettings | None = None,
        clock: Clock = time.perf_counter,
    ) -> None:
        if not (math.isfinite(cruise_speed_mps) and cruise_speed_mps > 0.0):
            raise ValueError(f"cruise_speed_mps must be finite and > 0, got {cruise_speed_mps}")
        self.cruise_speed_mps = float(cruise_speed_mps)
        self.step_s = (local if local is not None else LocalPlannerSettings()).step_s
        self._clock = clock

    def plan(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        occupancy: Any,
        local_goal_xy_m: tuple[float, float],
        budget_s: float,
    ) -> LocalPlan:
        """The straight path to the local goal at the cruise speed; `agents`, `occupancy`
        and `budget_s` are ignored. `stats`: `steps` (path steps), `elapsed_s`."""
        started_s = self._clock()
        start = np.array([robot.x_m, robot.y_m], dtype=np.float64)
        goal = np.asarray(local_goal_xy_m, dtype=np.float64)
        if not (np.all(np.isfinite(start)) and goal.shape == (2,) and np.all(np.isfinite(goal))):
            return self._result(
                start[None],
                LocalPlanStatus.FAILED,
                f"non-finite robot position {tuple(start)} or local goal {local_goal_xy_m}",
                started_s,
            )
        distance_m = math.hypot(*(goal - start))
        step_m = self.cruise_speed_mps * self.step_s
        steps = math.ceil(distance_m / step_m)
        along_m = np.minimum(np.arange(steps + 1, dtype=np.float64) * step_m, distance_m)
        direction = (goal - start) / distance_m if distance_m > 0.0 else np.zeros(2)
        path = start + along_m[:, None] * direction
        note = (
            f"straight to the local goal at {self.cruise_speed_mps:g} m/s; agents and the "
            "static map are not looked at (the fail-safe stops for them)"
        )
        return self._result(path, LocalPlanStatus.OK, note, started_s)

    def _result(
        self, path: np.ndarray, status: LocalPlanStatus, note: str, started_s: float
    ) -> LocalPlan:
        stats = {"steps": int(path.shape[0] - 1), "elapsed_s": self._clock() - started_s}
        return LocalPlan(path, status, self.step_s, stats, note)
