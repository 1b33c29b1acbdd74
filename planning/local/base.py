"""The interface every local dynamic planner implements (§3.3, `docs/planners.md`).

A planner gets, once per planning step (200 ms, `planning.local.step_s`):

- the robot's state (`RobotState`): where it is, or where the mode switcher expects it to be
  after the planning delay (§3.4), in the `local` frame;
- the agents (`AgentObservation`): each tracked agent's last `observed_steps` positions at
  the planning step's spacing, oldest first, the newest at the robot state's stamp;
- the static map (`perception.static_map.OccupancyGrid`, its `dilated` cells are where the
  robot's centre must not be), or None;
- the local goal (x, y), 10 m ahead along the long-term route (§4.3);
- a time budget (s).

It answers with a `LocalPlan`: positions at the planning step's spacing from the robot's
state onwards, a status and counters. Planners are pure (no threads, no I/O, no clock but
the one they are given), so the same plan comes from the same inputs, and anytime planners
read elapsed time only through `clock`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RobotState:
    """The robot in the `local` frame: position (m), heading (rad, ENU), velocity (m/s,
    local frame, not body), at `stamp_s`."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0

    @property
    def speed_mps(self) -> float:
        """Planar speed (m/s)."""
        return float(np.hypot(self.vx_mps, self.vy_mps))


@dataclass(frozen=True)
class AgentObservation:
    """One tracked agent: `history_xy_m` (T, 2) in `local`, oldest first, one row per
    planning step, the last at the robot state's stamp (rows before the track began are
    filled in at constant velocity); `radius_m` its footprint."""

    track_id: int
    history_xy_m: FloatArray
    radius_m: float = 0.5

    def __post_init__(self) -> None:
        history = np.array(self.history_xy_m, dtype=np.float64).reshape(-1, 2)
        if history.shape[0] == 0 or not np.all(np.isfinite(history)):
            raise ValueError(f"agent {self.track_id}: history must be finite and non-empty")
        history.setflags(write=False)
        object.__setattr__(self, "history_xy_m", history)

    @property
    def position_m(self) -> tuple[float, float]:
        """The newest position."""
        return float(self.history_xy_m[-1, 0]), float(self.history_xy_m[-1, 1])


class LocalPlanStatus(enum.Enum):
    """How a planning step ended."""

    OK = "ok"
    """A path towards the goal."""
    BLOCKED = "blocked"
    """No valid action from the robot's state (the static map or agents all around): the
    path is the robot's own position; the mode switcher stops."""
    FAILED = "failed"
    """The planner broke (a model error, non-finite output): no usable path."""


@dataclass(frozen=True)
class LocalPlan:
    """Positions (N, 2) in `local` at the planning step's spacing, the first the robot
    state's own position; `stats` counts the work (iterations, nodes, model calls, elapsed
    time) for `benchmarks/local_planners.py` and the report."""

    path_xy_m: FloatArray
    status: LocalPlanStatus
    step_s: float
    stats: dict[str, Any] = field(default_factory=dict)
    note: str = ""

    def __post_init__(self) -> None:
        path = np.array(self.path_xy_m, dtype=np.float64).reshape(-1, 2)
        path.setflags(write=False)
        object.__setattr__(self, "path_xy_m", path)


class LocalPlanner(Protocol):
    """A local dynamic planner (see the module docstring)."""

    name: str

    def plan(
        self,
        robot: RobotState,
        agents: Sequence[AgentObservation],
        occupancy: Any,
        local_goal_xy_m: tuple[float, float],
        budget_s: float,
    ) -> LocalPlan:
        """One planning step; never raises for bad input it can name (a FAILED plan
        instead)."""
        ...


Clock = Callable[[], float]
