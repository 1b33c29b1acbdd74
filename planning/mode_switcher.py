"""The hierarchical mode switcher (§3.4, Alg. 4) as a pure state machine, and the planner
selection policy (§6.2's online adaptive framework). `docs/mode-switcher.md` has the table.

`ModeSwitcher.update` is called once per planning step (5 Hz) with the time, the robot's
state, the obstacles near it and the flags of the fail-safe, the mission and the weeder; it
answers with a `Decision`: the mode, which reference the tracker follows (the long-term
route, the latest dynamic plan, or hold still), a speed ratio for that reference, the state
the local planner should plan from (when a plan is wanted), whether the weeder should work,
and the mode changes for the operator. No threads, no I/O, no clock but `now_s`.

Modes, highest priority first:

1. `FAILSAFE_STOP` while the fail-safe is active: stop, no dynamic plan, the weeder paused.
2. `FAULT_STOP` while a weeder problem is held (`weeder_timeout_action = "stop"`): stop
   until `clear_fault`.
3. `WEEDING` from a waypoint's arrival until the weeder is done: stop, wait for standstill,
   ask the weeder, wait for its done (or its timeout, a named problem).
4. `DYNAMIC` / `DYNAMIC_STOP` while an obstacle is in the dynamic-planning area or was in it
   less than `latch_s` ago: follow the latest local plan; before the first plan arrives,
   slow along the current path over the planner's known delay and ask for a plan from the
   state expected after it; a BLOCKED, FAILED or missing (`plan_timeout_s`) plan stops.
5. `LONG_TERM` otherwise: follow the long-term route at its own speed.

Frames: obstacles and the robot state are in `local` (ENU); the area check turns them into
`base` (x forward, y left) with the robot's pose, and "forward" is the direction of travel
(`safety.zones`). Units: metres, seconds, radians, m/s, joules.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from planning.local.base import LocalPlan, LocalPlanStatus, RobotState
from safety.zones import Area, dynamic_planning_area
from swagbot_hw.config.planning import ModeSwitcherSettings

FloatArray = npt.NDArray[np.float64]


class Mode(enum.Enum):
    """What the robot is doing, as the operator sees it."""

    LONG_TERM = "long_term"
    """Following the long-term route: nothing in the dynamic-planning area."""
    DYNAMIC = "dynamic"
    """The local planner is engaged (an obstacle in the area, or the latch holds)."""
    DYNAMIC_STOP = "dynamic_stop"
    """Engaged, but the latest plan is BLOCKED or FAILED, or none came in time: stopped."""
    FAILSAFE_STOP = "failsafe_stop"
    """The fail-safe area is occupied: stopped, waiting for it to clear."""
    WEEDING = "weeding"
    """At a waypoint: stopping, then the weeder works."""
    FAULT_STOP = "fault_stop"
    """A weeder problem holds the robot until the operator clears it."""


class Reference(enum.Enum):
    """Which path the tracker follows."""

    LONG_TERM_ROUTE = "long_term_route"
    DYNAMIC_PLAN = "dynamic_plan"
    HOLD = "hold"
    """Zero speed where the robot is (the speed ratio is 0)."""


class Problem(enum.Enum):
    """A named reason the switcher stopped the robot or gave up on a weed cycle."""

    PLAN_BLOCKED = "plan_blocked"
    PLAN_FAILED = "plan_failed"
    PLAN_TIMEOUT = "plan_timeout"
    WEEDER_TIMEOUT = "weeder_timeout"
    WEEDER_FAULT = "weeder_fault"


@dataclass(frozen=True)
class ModeEvent:
    """One mode change, for the operator (STATUSTEXT) and the report."""

    stamp_s: float
    from_mode: Mode
    to_mode: Mode
    reason: str
    problem: Problem | None = None

    @property
    def level(self) -> str:
        """'error' when the change is due to a problem, else 'info'."""
        return "error" if self.problem is not None else "info"

    @property
    def text(self) -> str:
        """The operator's one line (longer ones go out in STATUSTEXT chunks)."""
        return f"Mode {self.to_mode.value}: {self.reason}"


@dataclass(frozen=True)
class Decision:
    """What the switcher decided for one planning step.

    The speed ratio scales the speed of the followed reference (1 = its own speed). The
    decision holds for a whole planning step while the tracker runs faster, so a slow-down
    is a ramp, not a sample: the ratio goes linearly from `ramp_from_ratio` at
    `ramp_start_s` to `speed_ratio` over `ramp_s` (0: a step), and the control loop reads
    it with `speed_ratio_at(t_s)`. `reference` is HOLD exactly when the ratio is 0
    throughout. `plan_from` is where the local planner should plan from (the state expected
    after the planning delay), None when no plan is wanted.
    `dynamic_plan` is the plan to follow when `reference` is DYNAMIC_PLAN.
    `waypoint_complete` is true on the step a waypoint's weed cycle ends (weeded, skipped
    after a problem, or cleared by the operator). `problem` names what stopped the robot
    or ended the cycle, `events` the mode changes of this step (at most one).
    """

    stamp_s: float
    mode: Mode
    reference: Reference
    speed_ratio: float
    reason: str
    dynamic_plan: LocalPlan | None = None
    plan_from: RobotState | None = None
    weeder_request: bool = False
    waypoint_complete: bool = False
    problem: Problem | None = None
    events: tuple[ModeEvent, ...] = ()
    area_obstacles_count: int = 0
    latch_remaining_s: float = 0.0
    ramp_from_ratio: float = math.nan
    ramp_start_s: float = 0.0
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        if math.isnan(self.ramp_from_ratio):
            object.__setattr__(self, "ramp_from_ratio", self.speed_ratio)

    def speed_ratio_at(self, t_s: float) -> float:
        """The speed ratio in force at `t_s` (s, the same clock as `stamp_s`)."""
        return ramp_ratio(
            self.ramp_from_ratio, self.speed_ratio, t_s - self.ramp_start_s, self.ramp_s
        )


class _WeedPhase(enum.Enum):
    NONE = "none"
    STOPPING = "stopping"
    WORKING = "working"


# --- geometry and kinematics (free functions) -----------------------------------------------


def local_to_base(points_xy_local_m: npt.ArrayLike, robot: RobotState) -> FloatArray:
    """(N, 2) points from the `local` frame into the robot's `base` frame (x forward)."""
    points = np.asarray(points_xy_local_m, dtype=np.float64).reshape(-1, 2)
    cos_yaw, sin_yaw = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
    dx = points[:, 0] - robot.x_m
    dy = points[:, 1] - robot.y_m
    return np.column_stack((cos_yaw * dx + sin_yaw * dy, -sin_yaw * dx + cos_yaw * dy))


def body_velocity_mps(robot: RobotState) -> tuple[float, float]:
    """The robot's velocity (local frame) in its `base` frame: (forward, leftward)."""
    cos_yaw, sin_yaw = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
    return (
        cos_yaw * robot.vx_mps + sin_yaw * robot.vy_mps,
        -sin_yaw * robot.vx_mps + cos_yaw * robot.vy_mps,
    )


def ramp_ratio(start_ratio: float, end_ratio: float, elapsed_s: float, duration_s: float) -> float:
    """Speed ratio `elapsed_s` into a linear ramp from `start_ratio` to `end_ratio` over
    `duration_s` (0: a step to `end_ratio`)."""
    if duration_s <= 0.0:
        return end_ratio
    progress = min(max(elapsed_s / duration_s, 0.0), 1.0)
    return start_ratio + (end_ratio - start_ratio) * progress


def expected_state(
    robot: RobotState, now_s: float, delay_s: float, speed_factor: float
) -> RobotState:
    """Where the robot is expected after the planning delay, to plan from (§3.4).

    The state is carried at constant velocity from its stamp to `now_s` (the pose's age),
    then along the same direction while the speed ramps linearly to `speed_factor` times
    itself over `delay_s`: distance v·delay·(1 + factor)/2. The heading is kept.

    Raises:
        ValueError: for a negative delay or a speed factor outside [0, 1].
    """
    if delay_s < 0.0 or not 0.0 <= speed_factor <= 1.0:
        raise ValueError(f"delay {delay_s} s must be ≥ 0 and speed factor {speed_factor} in [0, 1]")
    lag_s = max(now_s - robot.stamp_s, 0.0)
    travel_s = lag_s + delay_s * (1.0 + speed_factor) / 2.0
    return RobotState(
        stamp_s=now_s + delay_s,
        x_m=robot.x_m + robot.vx_mps * travel_s,
        y_m=robot.y_m + robot.vy_mps * travel_s,
        yaw_rad=robot.yaw_rad,
        vx_mps=robot.vx_mps * speed_factor,
        vy_mps=robot.vy_mps * speed_factor,
    )


def area_from_settings(settings: ModeSwitcherSettings) -> Area:
    """The dynamic-planning area the settings describe (from the robot's centre)."""
    return dynamic_planning_area(
        settings.semicircle_radius_m,
        settings.sector_angle_deg,
        settings.sector_base_radius_m,
        settings.sector_speed_gain_s,
    )


# --- the state machine -----------------------------------------------------------------------


class ModeSwitcher:
    """Alg. 4 as a state machine; see the module docstring and `docs/mode-switcher.md`.

    A local plan counts as new when `latest_local_plan` is a different object from the one
    passed before (the planner makes one `LocalPlan` per step; pass the same object until
    the next one). A plan already there when dynamic mode engages was made for an earlier
    encounter and is never followed.

    `waypoint_reached` may be a pulse or a level: a weed cycle starts on its rising edge, so
    a flag still set after the cycle does not weed the same waypoint twice. `weeder_done` is
    a level from the weeder's status: a cycle ends when it is seen set after having been
    seen clear since the request (a done left over from the last waypoint does not count).
    """

    def __init__(self, settings: ModeSwitcherSettings, *, dynamic_planner: bool = True) -> None:
        """`dynamic_planner` false: the fail-safe-only configuration (no local planner to
        ask), where an obstacle in the dynamic-planning area never engages DYNAMIC."""
        self.settings = settings
        self.area = area_from_settings(settings)
        self._dynamic_planner = dynamic_planner
        self._mode = Mode.LONG_TERM
        self._ratio = 1.0
        self._last_now_s = -math.inf
        self._last_trigger_s: float | None = None
        self._engaged_s = 0.0
        self._engage_ratio = 1.0
        self._plan: LocalPlan | None = None
        self._plan_problem: tuple[Problem, str] | None = None
        self._seen_plan: LocalPlan | None = None
        self._last_plan_s = 0.0
        self._weed_phase = _WeedPhase.NONE
        self._weed_requested_s = 0.0
        self._done_armed = False
        self._reached_before = False
        self._held: tuple[Problem, str] | None = None
        self._cycle_end: tuple[str, Problem | None] | None = None
        self._weeded_count = 0

    @property
    def mode(self) -> Mode:
        """The mode of the last decision."""
        return self._mode

    @property
    def weeded_count(self) -> int:
        """Waypoints where the weeder reported done."""
        return self._weeded_count

    @property
    def held_problem(self) -> Problem | None:
        """The problem holding the robot in FAULT_STOP, if any."""
        return self._held[0] if self._held is not None else None

    def set_dynamic_planner(self, enabled: bool) -> None:
        """Switch between a planner being available and the fail-safe-only configuration
        (the policy's choice); the next update leaves DYNAMIC when it is switched off."""
        self._dynamic_planner = enabled
        if not enabled:
            self._last_trigger_s = None

    def clear_fault(self, *, retry_weeder: bool = False) -> None:
        """The operator clears a held weeder problem: the robot drives on (the waypoint
        counts as complete, unweeded), or with `retry_weeder` the cycle starts again."""
        if self._held is None:
            return
        problem, _ = self._held
        self._held = None
        if retry_weeder:
            self._weed_phase = _WeedPhase.STOPPING
        else:
            self._cycle_end = (f"{problem.value} cleared by the operator", None)

    def area_obstacles(self, robot: RobotState, obstacles_xy_local_m: npt.ArrayLike) -> FloatArray:
        """The obstacles (base frame, (M, 2)) inside the dynamic-planning area at the
        robot's speed and direction of travel."""
        points = local_to_base(obstacles_xy_local_m, robot)
        inside = self.area.contains(points, body_velocity_mps(robot))
        return points[inside]

    def update(
        self,
        now_s: float,
        robot: RobotState,
        obstacles_xy_local_m: npt.ArrayLike,
        failsafe_active: bool,
        waypoint_reached: bool,
        weeder_done: bool,
        latest_local_plan: LocalPlan | None,
        *,
        weeder_fault: bool = False,
    ) -> Decision:
        """One planning step.

        Args:
            now_s: monotonic time of this step (s); never decreasing.
            robot: the robot's state in `local`.
            obstacles_xy_local_m: (N, 2) tracked agents and static obstacles near the robot.
            failsafe_active: the fail-safe area is occupied.
            waypoint_reached: the robot is at (or has just reached) the current waypoint.
            weeder_done: the weeder reports its cycle done (tool raised).
            latest_local_plan: the local planner's latest plan, or None.
            weeder_fault: the weeder reports a fault.

        Raises:
            ValueError: when `now_s` is not finite or goes backwards.
        """
        if not math.isfinite(now_s) or now_s < self._last_now_s:
            raise ValueError(f"now_s {now_s} must be finite and ≥ the last ({self._last_now_s})")
        self._last_now_s = now_s

        hits = self.area_obstacles(robot, obstacles_xy_local_m)
        if len(hits) and self._dynamic_planner:
            self._last_trigger_s = now_s
        since_trigger_s = (
            now_s - self._last_trigger_s if self._last_trigger_s is not None else math.inf
        )
        latch_remaining_s = max(self.settings.latch_s - since_trigger_s, 0.0)
        dynamic_wanted = since_trigger_s == 0.0 or latch_remaining_s > 0.0

        new_plan = None
        if latest_local_plan is not None and latest_local_plan is not self._seen_plan:
            new_plan = latest_local_plan
            self._seen_plan = latest_local_plan

        arrived = waypoint_reached and not self._reached_before
        if arrived and self._held is None and self._weed_phase is _WeedPhase.NONE:
            self._weed_phase = _WeedPhase.STOPPING
        self._reached_before = waypoint_reached

        decision = self._decide(
            now_s,
            robot,
            hits,
            latch_remaining_s,
            dynamic_wanted=dynamic_wanted,
            new_plan=new_plan,
            weeder_done=weeder_done,
            weeder_fault=weeder_fault,
            failsafe_active=failsafe_active,
        )
        decision = replace(
            decision, area_obstacles_count=len(hits), latch_remaining_s=latch_remaining_s
        )
        return self._commit(decision)

    # --- one step, by priority ---

    def _decide(
        self,
        now_s: float,
        robot: RobotState,
        hits: FloatArray,
        latch_remaining_s: float,
        *,
        dynamic_wanted: bool,
        new_plan: LocalPlan | None,
        weeder_done: bool,
        weeder_fault: bool,
        failsafe_active: bool,
    ) -> Decision:
        if failsafe_active:
            if self._weed_phase is _WeedPhase.WORKING:
                # The tool stops while something is within the fail-safe area; the cycle is
                # asked again (with a fresh timeout) once it clears.
                self._weed_phase = _WeedPhase.STOPPING
            self._leave_dynamic()
            return self._stop(now_s, Mode.FAILSAFE_STOP, "fail-safe area occupied")
        if self._held is not None:
            problem, reason = self._held
            return self._stop(now_s, Mode.FAULT_STOP, reason, problem=problem)
        if self._weed_phase is not _WeedPhase.NONE:
            weeding = self._weed(now_s, robot, weeder_done, weeder_fault)
            if weeding is not None:
                self._leave_dynamic()
                return weeding

        complete = self._cycle_end is not None
        ended_reason, ended_problem = self._cycle_end or ("", None)
        self._cycle_end = None
        if dynamic_wanted:
            decision = self._dynamic(now_s, robot, hits, latch_remaining_s, new_plan)
        else:
            self._leave_dynamic()
            reason = (
                "dynamic-planning area clear"
                if len(hits) == 0
                else "obstacle in the dynamic-planning area, no local planner (fail-safe only)"
            )
            decision = Decision(now_s, Mode.LONG_TERM, Reference.LONG_TERM_ROUTE, 1.0, reason)
        if complete:
            decision = replace(
                decision,
                reason=f"{ended_reason}; {decision.reason}",
                waypoint_complete=True,
                problem=decision.problem or ended_problem,
            )
        return decision

    def _weed(
        self, now_s: float, robot: RobotState, weeder_done: bool, weeder_fault: bool
    ) -> Decision | None:
        """The weed cycle; None once it has ended and the robot may drive on."""
        if self._weed_phase is _WeedPhase.STOPPING:
            if robot.speed_mps > self.settings.standstill_speed_mps:
                return self._stop(now_s, Mode.WEEDING, "waypoint reached: stopping to weed")
            self._weed_phase = _WeedPhase.WORKING
            self._weed_requested_s = now_s
            self._done_armed = False
        elapsed_s = now_s - self._weed_requested_s
        if weeder_fault:
            return self._weed_problem(now_s, Problem.WEEDER_FAULT, "weeder reported a fault")
        if weeder_done and self._done_armed:
            self._weed_phase = _WeedPhase.NONE
            self._weeded_count += 1
            self._cycle_end = (f"weeded in {elapsed_s:.1f} s", None)
            return None
        if elapsed_s >= self.settings.weeder_timeout_s:
            return self._weed_problem(
                now_s,
                Problem.WEEDER_TIMEOUT,
                f"weeder did not report done within {self.settings.weeder_timeout_s:g} s",
            )
        if not weeder_done:
            self._done_armed = True
        return replace(self._stop(now_s, Mode.WEEDING, "weeding"), weeder_request=True)

    def _weed_problem(self, now_s: float, problem: Problem, reason: str) -> Decision | None:
        self._weed_phase = _WeedPhase.NONE
        if self.settings.weeder_timeout_action == "stop":
            self._held = (problem, f"{reason}: holding until cleared")
            return self._stop(now_s, Mode.FAULT_STOP, self._held[1], problem=problem)
        self._cycle_end = (f"{reason}: waypoint skipped", problem)
        return None

    def _dynamic(
        self,
        now_s: float,
        robot: RobotState,
        hits: FloatArray,
        latch_remaining_s: float,
        new_plan: LocalPlan | None,
    ) -> Decision:
        settings = self.settings
        delay_s = settings.planning_delay_s
        if self._mode not in (Mode.DYNAMIC, Mode.DYNAMIC_STOP):
            self._engaged_s = now_s
            self._engage_ratio = self._ratio
            self._plan = None
            self._plan_problem = None
            self._last_plan_s = now_s
            new_plan = None  # made for an earlier encounter, before this request
        if new_plan is not None:
            self._last_plan_s = now_s
            if new_plan.status is LocalPlanStatus.OK:
                self._plan, self._plan_problem = new_plan, None
            else:
                problem = (
                    Problem.PLAN_BLOCKED
                    if new_plan.status is LocalPlanStatus.BLOCKED
                    else Problem.PLAN_FAILED
                )
                note = f": {new_plan.note}" if new_plan.note else ""
                self._plan = None
                self._plan_problem = (problem, f"local plan {new_plan.status.value}{note}")
        elif now_s - self._last_plan_s > settings.plan_timeout_s:
            self._plan = None
            self._plan_problem = (
                Problem.PLAN_TIMEOUT,
                f"no local plan for {now_s - self._last_plan_s:.1f} s",
            )

        if self._plan_problem is not None:
            problem, reason = self._plan_problem
            return self._stop(
                now_s,
                Mode.DYNAMIC_STOP,
                reason,
                problem=problem,
                plan_from=expected_state(robot, now_s, delay_s, 0.0),
            )
        trigger = _trigger_reason(hits, latch_remaining_s)
        if self._plan is not None:
            return Decision(
                now_s,
                Mode.DYNAMIC,
                Reference.DYNAMIC_PLAN,
                1.0,
                trigger,
                dynamic_plan=self._plan,
                plan_from=expected_state(robot, now_s, delay_s, 1.0),
            )
        # Awaiting the first plan: slow along the current path over the known delay, from
        # the ratio in force when dynamic mode engaged. It never rises: a robot already
        # slower (stopped at a waypoint, after the fail-safe) keeps its own ratio, and a
        # planner without delay needs no slow-down.
        start = self._engage_ratio
        end = min(start, settings.delay_speed_ratio) if delay_s > 0.0 else start
        waiting = Decision(
            now_s,
            Mode.DYNAMIC,
            Reference.LONG_TERM_ROUTE if max(start, end) > 0.0 else Reference.HOLD,
            end,
            f"{trigger}: awaiting the first plan",
            ramp_from_ratio=start,
            ramp_start_s=self._engaged_s,
            ramp_s=delay_s,
        )
        ratio_now = waiting.speed_ratio_at(now_s)
        ratio_after = waiting.speed_ratio_at(now_s + delay_s)
        factor = ratio_after / ratio_now if ratio_now > 0.0 else 0.0
        return replace(waiting, plan_from=expected_state(robot, now_s, delay_s, factor))

    def _leave_dynamic(self) -> None:
        self._plan = None
        self._plan_problem = None

    def _stop(
        self,
        now_s: float,
        mode: Mode,
        reason: str,
        *,
        problem: Problem | None = None,
        plan_from: RobotState | None = None,
    ) -> Decision:
        return Decision(
            now_s, mode, Reference.HOLD, 0.0, reason, plan_from=plan_from, problem=problem
        )

    def _commit(self, decision: Decision) -> Decision:
        if decision.mode is not self._mode:
            event = ModeEvent(
                decision.stamp_s, self._mode, decision.mode, decision.reason, decision.problem
            )
            decision = replace(decision, events=(event,))
        self._mode = decision.mode
        self._ratio = decision.speed_ratio
        return decision


def _trigger_reason(hits: FloatArray, latch_remaining_s: float) -> str:
    if len(hits) == 0:
        return f"latched {latch_remaining_s:.1f} s more after the last obstacle"
    nearest_m = float(np.min(np.hypot(hits[:, 0], hits[:, 1])))
    plural = "s" if len(hits) > 1 else ""
    return f"{len(hits)} obstacle{plural} in the dynamic-planning area, nearest {nearest_m:.1f} m"


# --- planner selection policy ----------------------------------------------------------------

PLANNER_MCTS_GRNN = "mcts_grnn"
PLANNER_POTENTIAL_FIELD = "potential_field"
PLANNER_FAILSAFE_ONLY = "failsafe_only"


@dataclass(frozen=True)
class PlannerChoice:
    """The policy's answer: the planner's name, why, and the margins it was judged on.

    `energy_margin_ratio` = (remaining − reserve) / needed − 1 and `time_margin_ratio` =
    remaining / needed − 1 (infinite when nothing is needed or there is no deadline)."""

    planner: str
    reason: str
    energy_margin_ratio: float
    time_margin_ratio: float


def choose_planner(
    settings: ModeSwitcherSettings,
    *,
    remaining_energy_j: float,
    needed_energy_j: float,
    reserve_energy_j: float,
    remaining_time_s: float,
    needed_time_s: float,
    crowd_agents_count: int,
) -> PlannerChoice:
    """Which local planner to run, from the resource margins and the crowd (§6.2).

    Rules, first match wins (`docs/mode-switcher.md`):

    1. battery at reserve (remaining ≤ reserve) → fail-safe only: no deviation from the
       energy-optimal route and no planner computation;
    2. a crowd (≥ `policy_dense_crowd_count` agents within 8 m) → MCTS-GRNN: in crowds it is
       the fastest and also the most frugal (§5.2: +33.5 % J/m at 5 agents, PF +178 %);
    3. energy margin ≥ `policy_healthy_energy_margin_ratio` → MCTS-GRNN;
    4. energy margin < 0 (the battery is short of the estimate) → potential field: it keeps
       closest to the energy-optimal route; time yields to energy;
    5. tight energy, time margin < `policy_short_time_margin_ratio` → MCTS-GRNN (the deadline
       binds and there is energy for it);
    6. tight energy, time to spare → potential field.

    Call it where a planner change is cheap (at a waypoint), not every step: the margins
    move slowly and a change in the middle of an encounter would drop the planner's tree.

    Args:
        remaining_energy_j: energy left in the battery.
        needed_energy_j: the long-term planner's estimate for the rest of the mission.
        reserve_energy_j: energy that must stay unused (capacity × battery_reserve_ratio).
        remaining_time_s: time left until the mission's deadline (math.inf: none).
        needed_time_s: the estimate of the time the rest of the mission takes.
        crowd_agents_count: tracked agents within metrics.agents_radius_m (8 m).

    Raises:
        ValueError: for a negative or non-finite energy, a negative or NaN time, or a
            negative agent count.
    """
    energies = (remaining_energy_j, needed_energy_j, reserve_energy_j)
    if not all(math.isfinite(e) and e >= 0.0 for e in energies):
        raise ValueError(f"energies must be finite and ≥ 0, got {energies}")
    if math.isnan(remaining_time_s) or math.isnan(needed_time_s):
        raise ValueError("times must not be NaN")
    if remaining_time_s < 0.0 or needed_time_s < 0.0 or crowd_agents_count < 0:
        raise ValueError("times and the agent count must be ≥ 0")
    usable_j = remaining_energy_j - reserve_energy_j
    energy_margin = usable_j / needed_energy_j - 1.0 if needed_energy_j > 0.0 else math.inf
    time_margin = (
        remaining_time_s / needed_time_s - 1.0
        if needed_time_s > 0.0 and math.isfinite(remaining_time_s)
        else math.inf
    )

    def choice(planner: str, reason: str) -> PlannerChoice:
        return PlannerChoice(planner, reason, energy_margin, time_margin)

    energy_text = f"energy margin {energy_margin:+.0%}"
    if usable_j <= 0.0:
        return choice(
            PLANNER_FAILSAFE_ONLY,
            f"battery at reserve ({remaining_energy_j / 1e3:.0f} kJ ≤ "
            f"{reserve_energy_j / 1e3:.0f} kJ)",
        )
    if crowd_agents_count >= settings.policy_dense_crowd_count:
        return choice(PLANNER_MCTS_GRNN, f"crowd of {crowd_agents_count} agents within 8 m")
    if energy_margin >= settings.policy_healthy_energy_margin_ratio:
        return choice(PLANNER_MCTS_GRNN, f"{energy_text}: healthy")
    if energy_margin < 0.0:
        return choice(PLANNER_POTENTIAL_FIELD, f"{energy_text}: short of the estimate")
    if time_margin < settings.policy_short_time_margin_ratio:
        return choice(
            PLANNER_MCTS_GRNN, f"{energy_text}: tight, time margin {time_margin:+.0%}: short"
        )
    return choice(PLANNER_POTENTIAL_FIELD, f"{energy_text}: tight, time to spare")
