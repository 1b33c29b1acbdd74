"""What AUTO drives: a mission as segments of reference path, and the planner's side of it.

A route (`Segment`) is a reference path with the waypoints (`Target`s) it leads to. Without
a long-term planner: straight legs through the remaining waypoints in upload order
(ArduPilot Rover's). With one: the planned legs joined (`planned_route`, which says why one
path and not one per leg).

`MissionPlanning` is the autopilot's conversation with the planner backend
(`swagbot_hw/mission_planner.py`), run in the control thread once per tick:

1. a new mission is planned at once, from the robot's pose, for the whole mission (the
   order and the battery check): the operator learns of a refusal, with the numbers, before
   AUTO, and AUTO is denied while it stands (`refusal`);
2. at AUTO start, that plan is driven when the robot still stands at its start and heads
   for its first waypoint; otherwise the route from where the robot is, through the rest
   of the sequence in the same order, is planned and the robot waits (zero twist) for it;
3. a failed plan (the planner raised) is retried every `plan_retry_s`; meanwhile the
   health item `planner` fails, which stops the robot (docs/safety.md).

The decisions are in `docs/planning-mission.md`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.localisation import LocalisationError
from control.tracker import PathGeometry
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.messages import Mission, MissionPlan, Path, PlanStatus, Pose
from swagbot_hw.mission_planner import MissionPlanner, PlanRequest
from swagbot_hw.runtime.topics import Topic

log = logging.getLogger(__name__)

#: A path point closer than this to the robot is where it already is (m).
AT_START_M = 0.5
#: A plan made from a pose is driven from there if the robot's heading is within this (rad).
_RESUME_YAW_RAD = math.radians(30.0)

ToLocal = Callable[[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class Target:
    """A waypoint on a segment: mission item `index` at arc length `s_m` of the path."""

    index: int
    s_m: float
    radius_m: float
    xy_m: tuple[float, float]


@dataclass(frozen=True)
class Segment:
    """A reference path and the waypoints it leads to, in the order they are reached."""

    path: Path
    geometry: PathGeometry
    targets: tuple[Target, ...]


def straight_route(
    mission: Mission, pose: Pose, current: int, to_local: ToLocal, speed_mps: float, now_s: float
) -> Segment:
    """One segment of straight legs from the robot through waypoints `current`… in upload
    order (from the first of them when the robot already stands there).

    Raises:
        LocalisationError: no local origin yet.
        ValueError: a degenerate path.
    """
    targets_xy = [
        (index, to_local(w.latitude_deg, w.longitude_deg, w.altitude_m)[:2], w.acceptance_radius_m)
        for index, w in enumerate(mission.waypoints)
        if index >= current
    ]
    if not targets_xy:
        raise ValueError(f"no waypoint from {current} on in a mission of {len(mission.waypoints)}")
    points: list[tuple[float, float]] = [xy for _, xy, _ in targets_xy]
    first = points[0]
    if math.hypot(first[0] - pose.x_m, first[1] - pose.y_m) > AT_START_M:
        points.insert(0, (pose.x_m, pose.y_m))
    if len(points) < 2:  # already at the only waypoint: a path of one step ahead of it
        heading = pose.yaw_rad
        points.append((first[0] + 0.1 * math.cos(heading), first[1] + 0.1 * math.sin(heading)))
    geometry = PathGeometry(np.asarray(points))
    targets = tuple(
        Target(index, geometry.project(*xy).s_m, radius, xy) for index, xy, radius in targets_xy
    )
    return Segment(Path(now_s, geometry.points_m, speed_mps, source="mission"), geometry, targets)


def planned_route(plan: MissionPlan, mission: Mission, speed_mps: float, now_s: float) -> Segment:
    """The planned legs joined into one segment, each leg's waypoint a target at its end.

    One path, not a segment per leg: a leg may leave its waypoint at another heading than
    the last one arrived (the robot may turn on the spot there, and the planner gives every
    waypoint several headings), and the tracker rounds that corner with its look-ahead at
    speed, where a new path per leg would start from rest facing the wrong way. A waypoint
    counts as reached within its acceptance radius, so the corner is cut inside it.

    Raises:
        ValueError: a plan without legs, or a leg to an item the mission does not have.
    """
    if not plan.legs:
        raise ValueError("plan has no legs")
    points = plan.route_points_m()
    geometry = PathGeometry(points)
    targets = []
    s_m = 0.0
    for leg in plan.legs:
        if not 0 <= leg.to_index < len(mission.waypoints):
            raise ValueError(f"plan leg to item {leg.to_index}: not in the mission")
        steps = np.hypot(*np.diff(leg.points_m, axis=0).T) if leg.points_m.shape[0] > 1 else []
        s_m += float(np.sum(steps))
        end = (float(leg.points_m[-1, 0]), float(leg.points_m[-1, 1]))
        radius = mission.waypoints[leg.to_index].acceptance_radius_m
        targets.append(Target(leg.to_index, min(s_m, geometry.length_m), radius, end))
    path = Path(now_s, geometry.points_m, speed_mps, source="long_term")
    return Segment(path, geometry, tuple(targets))


class MissionPlanning:
    """The planner's side of AUTO (module docstring). Control thread only, except `refusal`
    and `check`, which read what the control thread wrote."""

    def __init__(
        self,
        config: SwagbotConfig,
        backend: MissionPlanner,
        plans: Topic[MissionPlan],
        state_of_charge: Callable[[], float | None],
        notify: Callable[[str, str], None],
        set_order: Callable[[tuple[int, ...]], None],
    ) -> None:
        self.config = config
        self.backend = backend
        self.plans = plans
        self.state_of_charge = state_of_charge
        self.notify = notify
        self.set_order = set_order
        self._next_id = 1
        self._mission: Mission | None = None
        self._upload: MissionPlan | None = None
        self._route: MissionPlan | None = None
        self._awaiting: PlanRequest | None = None
        self._failure: tuple[PlanRequest, MissionPlan, float] | None = None
        self._requests: dict[int, PlanRequest] = {}
        self._upload_id: int | None = None
        self._route_taken: MissionPlan | None = None
        self._route_for: tuple[int, ...] = ()
        self.answers: list[MissionPlan] = []
        self.refusals = 0
        self.failures = 0

    # --- every tick ------------------------------------------------------------------------------

    def tick(
        self, mission: Mission | None, pose: Pose | None, to_local: ToLocal, now_s: float
    ) -> None:
        """Plan a new mission; take in answers; retry a failed request when due."""
        if mission is not self._mission:
            self._mission, self._upload, self._route, self._awaiting = mission, None, None, None
            self._failure, self._requests = None, {}
            self._upload_id, self._route_taken = None, None
        if (
            mission is not None
            and mission.waypoints
            and self._upload_id is None
            and pose is not None
        ):
            try:
                goals = [
                    to_local(w.latitude_deg, w.longitude_deg, w.altitude_m)[:2]
                    for w in mission.waypoints
                ]
            except LocalisationError as error:  # no origin yet: wait for the first fix
                log.debug("mission plan waits: %s", error)
            else:
                settings = self.config.planning.long_term
                request = self._send(
                    mission,
                    pose,
                    tuple(range(len(goals))),
                    goals,
                    keep_order=not settings.reorder_goals,
                    end=settings.mission_end,
                )
                self._upload_id = request.request_id
        for answer in self.backend.poll():
            self._take(answer, now_s)
        if self._failure is not None and now_s >= self._failure[2]:
            request = self._failure[0]
            retry = dataclasses.replace(request, request_id=self._new_id())
            log.info("retrying plan request %d as %d", request.request_id, retry.request_id)
            self._failure = (retry, self._failure[1], math.inf)
            self._requests[retry.request_id] = retry
            if self._upload_id == request.request_id:
                self._upload_id = retry.request_id
            if self._awaiting is not None and self._awaiting.request_id == request.request_id:
                self._awaiting = retry
            self.backend.request(retry)
        for answer in self.backend.poll():  # the inline backend answers at once
            self._take(answer, now_s)

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _send(
        self,
        mission: Mission,
        pose: Pose,
        indices: tuple[int, ...],
        goals: Sequence[tuple[float, float]],
        *,
        keep_order: bool,
        end: Any,
    ) -> PlanRequest:
        request = PlanRequest(
            self._new_id(),
            mission.stamp_s,
            (pose.x_m, pose.y_m, pose.yaw_rad),
            indices,
            tuple((float(x), float(y)) for x, y in goals),
            keep_order,
            end,
            self.state_of_charge(),
        )
        self._requests[request.request_id] = request
        self.backend.request(request)
        return request

    def _take(self, answer: MissionPlan, now_s: float) -> None:
        request = self._requests.pop(answer.request_id, None)
        if request is None or self._mission is None:
            return  # an answer for an earlier mission
        self.plans.publish(answer)
        self.answers.append(answer)
        upload = answer.request_id == self._upload_id
        if answer.status is PlanStatus.FAILED:
            self.failures += 1
            retry_s = self.config.planning.long_term.plan_retry_s
            self._failure = (request, answer, now_s + retry_s)
            self.notify(f"Mission plan failed: {answer.reason}; retrying in {retry_s:g} s", "error")
            return
        if self._failure is not None and self._failure[0].request_id == answer.request_id:
            self._failure = None
        if answer.status is PlanStatus.REFUSED:
            self.refusals += 1
            self.notify(f"Mission refused: {answer.reason}", "error")
        if upload:
            self._upload = answer
            if answer.status is PlanStatus.OK:
                try:
                    self.set_order(answer.order)
                except ValueError as error:  # the vehicle already holds a newer mission
                    log.warning("mission plan %d not applied: %s", answer.request_id, error)
                    return
                order = ", ".join(str(i) for i in answer.order)
                self.notify(
                    f"Mission planned: order {order}; {answer.length_m:.0f} m, "
                    f"{answer.energy_j / 3600.0:.0f} Wh, {answer.time_s / 60.0:.1f} min",
                    "info",
                )
        if self._awaiting is not None and answer.request_id == self._awaiting.request_id:
            self._awaiting = None
            self._route, self._route_for = answer, request.indices

    # --- what AUTO asks ---------------------------------------------------------------------------

    def order(self) -> tuple[int, ...] | None:
        """The mission's planned order (None until the upload plan is OK)."""
        upload = self._upload
        return upload.order if upload is not None and upload.status is PlanStatus.OK else None

    def route(
        self, mission: Mission, pose: Pose, remaining: tuple[int, ...], to_local: ToLocal
    ) -> MissionPlan | str:
        """A plan to drive now through `remaining` (mission items in order), or why the robot
        must wait ("planning…") or may not go (a refusal; `refused` says which)."""
        upload = self._upload
        if upload is None:
            return "waiting for the mission plan"
        if upload.status is PlanStatus.REFUSED:
            return f"mission refused: {upload.reason}"
        candidates = [(upload, tuple(range(len(mission.waypoints))))]
        if self._route is not None:
            candidates.insert(0, (self._route, self._route_for))
        for candidate, asked in candidates:
            usable = candidate.status is PlanStatus.OK and self._starts_here(candidate, pose)
            if usable and candidate.order == remaining:
                self._route_taken = candidate
                return candidate
            refused = candidate.status is PlanStatus.REFUSED
            if refused and candidate is self._route and asked == remaining:
                return f"route refused: {candidate.reason}"
        if self._awaiting is not None and self._awaiting.indices == remaining:
            return "planning the route from here"
        goals = [
            to_local(w.latitude_deg, w.longitude_deg, w.altitude_m)[:2]
            for w in (mission.waypoints[i] for i in remaining)
        ]
        self._awaiting = self._send(mission, pose, remaining, goals, keep_order=True, end="last")
        self._route = None
        return "planning the route from here"

    def replan(
        self, mission: Mission, pose: Pose, remaining: tuple[int, ...], to_local: ToLocal
    ) -> int:
        """Ask for the route from the robot's pose through `remaining` while it keeps driving
        (new obstacles, the bench's planner faults); `route` returns it once answered.
        Returns the request id."""
        goals = [
            to_local(w.latitude_deg, w.longitude_deg, w.altitude_m)[:2]
            for w in (mission.waypoints[i] for i in remaining)
        ]
        self._awaiting = self._send(mission, pose, remaining, goals, keep_order=True, end="last")
        return self._awaiting.request_id

    def remaining_estimate(self, reached_index: int) -> tuple[float, float] | None:
        """The driven plan's energy (J) and time (s) for its legs after the one to mission
        item `reached_index`; None without a plan or when that item is not in it."""
        plan = self._route_taken
        if plan is None:
            return None
        ends = [leg.to_index for leg in plan.legs]
        if reached_index not in ends:
            return None
        after = plan.legs[ends.index(reached_index) + 1 :]
        return sum(leg.energy_j for leg in after), sum(leg.time_s for leg in after)

    def fresh_route(self) -> MissionPlan | None:
        """A route answered since AUTO took the last one (a replan: OK to switch to, or
        REFUSED to stop for), once."""
        route = self._route
        if route is None or route is self._route_taken:
            return None
        self._route_taken = route
        return route

    @staticmethod
    def refused(reason: str) -> bool:
        """Whether a `route` answer is a refusal (the mission cannot be driven as asked)."""
        return reason.startswith(("mission refused", "route refused"))

    def refusal(self) -> str | None:
        """Why AUTO may not start now (a refused or failed mission plan), or None."""
        upload = self._upload
        if upload is not None and upload.status is PlanStatus.REFUSED:
            return f"mission refused: {upload.reason}"
        failure = self._failure
        if failure is not None:
            return f"mission plan failed: {failure[1].reason}"
        return None

    def check(self, now_s: float, *, maintain: bool = False) -> tuple[bool, str]:
        """The watchdog's `planner` rule (cheap): the backend (hung, dead) and the last plan
        (failed). With `maintain` (the supervisor's health item) a hung or dead backend is
        also restarted."""
        ok, detail = self.backend.maintain(now_s) if maintain else self.backend.check(now_s)
        if not ok:
            return ok, detail
        failure = self._failure
        if failure is not None:
            return False, f"plan failed: {failure[1].reason}"
        return True, detail

    def maintain(self, now_s: float) -> tuple[bool, str]:
        """The supervisor's health item `planner`: `check`, restarting a hung backend."""
        return self.check(now_s, maintain=True)

    def report(self) -> dict[str, Any]:
        """The bench report's `planning` section."""
        plans = [
            {
                "request_id": a.request_id,
                "status": a.status.value,
                "reason": a.reason,
                "order": list(a.order),
                "length_m": round(a.length_m, 2),
                "energy_wh": round(a.energy_j / 3600.0, 2),
                "time_s": round(a.time_s, 1),
                "elapsed_s": round(a.elapsed_s, 3),
                "battery": a.battery,
            }
            for a in self.answers
        ]
        return {
            "planning": {
                **self.backend.report(),
                "plans": plans,
                "refusals": self.refusals,
                "failures": self.failures,
            }
        }

    def _starts_here(self, plan: MissionPlan, pose: Pose) -> bool:
        x, y, yaw = plan.start_xy_yaw
        tolerance = self.config.planning.long_term.resume_tolerance_m
        turned = abs(math.remainder(pose.yaw_rad - yaw, math.tau))
        return math.hypot(pose.x_m - x, pose.y_m - y) <= tolerance and turned <= _RESUME_YAW_RAD
