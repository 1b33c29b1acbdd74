"""The long-term planner in the controller: a mission is planned as it arrives (order,
route, battery), an infeasible one is refused with its numbers, a failed plan is retried,
a hung planner process is detected and restarted, and the vehicle flies the planned
sequence (docs/planning-mission.md)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.mavlink_vehicle import ArmRequest, Mode, ModeRequest, SimpleVehicle
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.config.loader import validate_config
from swagbot_hw.errors import ConfigError
from swagbot_hw.messages import Mission, MissionPlan, PlanStatus, Pose, Waypoint
from swagbot_hw.mission_planner import (
    InlineMissionPlanner,
    PlanRequest,
    ProcessMissionPlanner,
    load_field,
    make_mission_planner,
)
from swagbot_hw.mission_route import MissionPlanning, planned_route
from swagbot_hw.runtime.topics import TopicBus
from swagbot_hw.sim.terrain import Heightmap

#: Waypoints on a flat 60 × 40 m field (local, m): the reordered tour is 2, 0, 1 or so.
GOALS = [(50.0, 30.0), (10.0, 30.0), (30.0, 8.0)]


def field_config(tmp_path: Path, **long_term: Any) -> SwagbotConfig:
    terrain = tmp_path / "field.npz"
    if not terrain.exists():
        Heightmap.plane((60.0, 40.0), 0.5, origin_m=(0.0, 0.0)).save_npz(terrain)
    return validate_config(
        {
            "control": {
                "localisation": {
                    "origin": "config",
                    "origin_lat_deg": -33.8886,
                    "origin_lon_deg": 151.1873,
                }
            },
            "planning": {
                "field": {
                    "terrain_file": str(terrain),
                    "roadmap_file": str(tmp_path / "roadmap.npz"),
                },
                "roadmap": {"samples_per_100_m2": 400.0},
                "long_term": long_term,
            },
        }
    )


def local(x: float, y: float, z: float) -> tuple[float, float, float]:
    return x, y, z


def mission_of(points: list[tuple[float, float]]) -> Mission:
    # The tests' to_local is the identity: "latitude" x, "longitude" y.
    return Mission(1.0, tuple(Waypoint(x, y, 0.0, 1.0) for x, y in points))


def pose(x: float, y: float, yaw: float = 0.0) -> Pose:
    return Pose(1.0, x, y, 0.0, 0.0, 0.0, yaw)


class Recorder:
    def __init__(self) -> None:
        self.texts: list[tuple[str, str]] = []
        self.orders: list[tuple[int, ...]] = []

    def notify(self, text: str, level: str) -> None:
        self.texts.append((text, level))

    def set_order(self, order: tuple[int, ...]) -> None:
        self.orders.append(order)


def planning_with(
    config: SwagbotConfig, soc: float | None = 0.9
) -> tuple[MissionPlanning, Recorder, InlineMissionPlanner]:
    backend = make_mission_planner(config, lambda: 0.0, inline=True)
    assert isinstance(backend, InlineMissionPlanner)
    recorder = Recorder()
    bus = TopicBus()
    planning = MissionPlanning(
        config,
        backend,
        bus.declare("mission_plan", MissionPlan, None),
        lambda: soc,
        recorder.notify,
        recorder.set_order,
    )
    return planning, recorder, backend


def test_a_new_mission_is_planned_at_once_and_its_order_set(tmp_path: Path) -> None:
    config = field_config(tmp_path)
    planning, recorder, _ = planning_with(config)
    mission = mission_of(GOALS)
    planning.tick(mission, pose(5.0, 5.0), local, 1.0)
    answer = planning.answers[-1]
    assert answer.status is PlanStatus.OK, answer.reason
    assert sorted(answer.order) == [0, 1, 2]
    assert recorder.orders == [answer.order]
    assert answer.order[-1] == 2  # planning.long_term.mission_end = "last"
    assert recorder.texts[-1][0].startswith("Mission planned: order ")
    assert planning.refusal() is None
    assert planning.check(1.0)[0]
    # The route is one path through every waypoint, each a target at its leg's end.
    segment = planned_route(answer, mission, 1.0, 1.0)
    assert [t.index for t in segment.targets] == list(answer.order)
    ends = [
        np.hypot(t.xy_m[0] - GOALS[t.index][0], t.xy_m[1] - GOALS[t.index][1])
        for t in segment.targets
    ]
    assert max(ends) < 0.01
    assert segment.geometry.length_m == pytest.approx(answer.length_m, rel=0.05)
    # Driven from where it was planned, in that order: no new request.
    requests = len(planning.answers)
    assert planning.route(mission, pose(5.0, 5.0), answer.order, local) is answer
    # From elsewhere: the route from here is planned (inline: answered at the next tick).
    waiting = planning.route(mission, pose(20.0, 20.0), answer.order[1:], local)
    assert waiting == "planning the route from here"
    planning.tick(mission, pose(20.0, 20.0), local, 2.0)
    assert len(planning.answers) == requests + 1
    route = planning.route(mission, pose(20.0, 20.0), answer.order[1:], local)
    assert isinstance(route, MissionPlan) and route.order == answer.order[1:]


def test_an_infeasible_mission_is_refused_with_its_numbers_and_auto_denied(
    tmp_path: Path,
) -> None:
    config = field_config(tmp_path, battery_reserve_ratio=0.2)
    planning, recorder, _ = planning_with(config, soc=0.2)  # nothing above the reserve
    mission = mission_of(GOALS)
    planning.tick(mission, pose(5.0, 5.0), local, 1.0)
    answer = planning.answers[-1]
    assert answer.status is PlanStatus.REFUSED
    assert "mission refused: it needs an estimated" in answer.reason
    assert "kWh" in answer.reason and "20% reserve" in answer.reason
    refusal = planning.refusal()
    assert refusal is not None and refusal.startswith("mission refused")
    assert recorder.texts[-1] == (f"Mission refused: {answer.reason}", "error")
    assert recorder.orders == []  # the sequence stays the upload order
    route = planning.route(mission, pose(5.0, 5.0), (0, 1, 2), local)
    assert isinstance(route, str) and planning.refused(route)


def test_a_waypoint_off_the_field_is_refused_by_its_mission_number(tmp_path: Path) -> None:
    planning, _, _ = planning_with(field_config(tmp_path))
    planning.tick(mission_of([GOALS[0], (500.0, 500.0)]), pose(5.0, 5.0), local, 1.0)
    answer = planning.answers[-1]
    assert answer.status is PlanStatus.REFUSED
    assert "waypoint 1" in answer.reason


def test_a_failed_plan_fails_the_planner_item_until_its_retry_succeeds(tmp_path: Path) -> None:
    config = field_config(tmp_path, plan_retry_s=5.0)
    planning, recorder, backend = planning_with(config)
    backend.inject_exception()
    mission = mission_of(GOALS)
    planning.tick(mission, pose(5.0, 5.0), local, 1.0)
    assert planning.answers[-1].status is PlanStatus.FAILED
    ok, detail = planning.check(1.0)
    assert not ok and "RuntimeError: injected fault planner_exception" in detail
    assert planning.refusal() is not None
    assert recorder.texts[-1][1] == "error" and "retrying in 5 s" in recorder.texts[-1][0]
    planning.tick(mission, pose(5.0, 5.0), local, 3.0)  # not yet due
    assert len(planning.answers) == 1
    planning.tick(mission, pose(5.0, 5.0), local, 6.5)
    assert planning.answers[-1].status is PlanStatus.OK
    assert planning.check(6.5)[0] and planning.refusal() is None
    assert recorder.orders == [planning.answers[-1].order]


def test_the_vehicle_flies_the_planned_sequence() -> None:
    vehicle = SimpleVehicle()
    vehicle.mission_changed(mission_of([(0.0, 0.0)] * 4))
    vehicle.request_arm(ArmRequest(True, "t"))
    assert vehicle.request_mode(ModeRequest(Mode.AUTO, "t", 0)).ok
    assert vehicle.status().current_waypoint == 0
    vehicle.set_sequence((2, 0, 3, 1))  # arrives after AUTO, before any waypoint
    assert vehicle.status().current_waypoint == 2
    reached = []
    while not vehicle.status().mission_complete:
        index = vehicle.status().current_waypoint
        assert index is not None
        reached.append(index)
        vehicle.waypoint_reached(index)
    assert reached == [2, 0, 3, 1]
    assert vehicle.status().mode is Mode.HOLD
    with pytest.raises(ValueError, match="not an order"):
        vehicle.set_sequence((0, 1))
    # A start at item N > 0 continues from N in the sequence.
    vehicle.request_arm(ArmRequest(True, "t"))
    assert vehicle.request_mode(ModeRequest(Mode.AUTO, "t", 3)).ok
    vehicle.waypoint_reached(3)
    assert vehicle.status().current_waypoint == 1


def test_a_bad_field_file_names_the_key_and_a_moving_origin_is_refused(tmp_path: Path) -> None:
    config = field_config(tmp_path)
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a heightmap")
    data = config.model_dump(mode="python")
    data["planning"]["field"]["terrain_file"] = str(broken)
    with pytest.raises(ConfigError, match=r"planning\.field\.terrain_file"):
        load_field(validate_config(data))
    data["planning"]["field"]["terrain_file"] = str(tmp_path / "field.npz")
    data["control"]["localisation"]["origin"] = "first_fix"
    with pytest.raises(ConfigError, match=r"control\.localisation\.origin"):
        validate_config(data)


def wait_for(predicate: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def request(request_id: int) -> PlanRequest:
    return PlanRequest(
        request_id, 1.0, (5.0, 5.0, 0.0), (0, 1, 2), tuple(GOALS), False, "last", 0.9
    )


def test_the_planner_process_answers_and_a_hang_is_detected_and_restarted(
    tmp_path: Path,
) -> None:
    config = field_config(tmp_path, plan_timeout_s=1.0)
    backend = ProcessMissionPlanner(config, time.monotonic)
    answers: list[MissionPlan] = []
    details: list[str] = []

    def answered() -> bool:
        backend.maintain(time.monotonic())
        answers.extend(backend.poll())
        return bool(answers)

    def hung() -> bool:
        ok, detail = backend.maintain(time.monotonic())  # the supervisor's health item
        details.append(detail)
        return not ok

    try:
        backend.request(request(1))
        assert wait_for(answered, 120.0)
        assert answers[0].status is PlanStatus.OK and answers[0].request_id == 1
        assert backend.check(time.monotonic()) == (True, "ready")
        assert (tmp_path / "roadmap.npz").is_file()  # built once, kept for the next start
        # Starved is not hung: a stopped worker uses no CPU, so 3 s without an answer (3×
        # the timeout) is only slow; it answers once it runs again.
        os.kill(backend._process.pid, signal.SIGSTOP)
        backend.request(request(2))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            assert backend.maintain(time.monotonic())[0]
            time.sleep(0.1)
        os.kill(backend._process.pid, signal.SIGCONT)
        answers.clear()
        assert wait_for(answered, 60.0) and answers[0].request_id == 2
        assert backend.restarts == 0
        # A worker spinning on a request is hung after 1 s of its CPU: killed and restarted.
        backend.inject_hang(60.0)
        backend.request(request(3))
        assert wait_for(hung, 20.0)
        assert "planner hung: no answer to plan request 3" in details[-1]
        assert "of CPU" in details[-1] and details[-1].endswith("restarted")
        assert backend.restarts == 1
        # The new process loads the saved roadmap and answers the request it was handed.
        answers.clear()
        assert wait_for(answered, 120.0)
        assert answers[0].request_id == 3 and answers[0].status is PlanStatus.OK
        assert backend.check(time.monotonic())[0]
        assert "roadmap " in backend.ready_line and "built" not in backend.ready_line
    finally:
        backend.close()
    assert not backend._process.is_alive()


def test_a_plan_for_a_mission_the_vehicle_no_longer_holds_is_not_applied(tmp_path: Path) -> None:
    # The link thread replaces the vehicle's mission just before the control thread takes
    # the old mission's plan: the order no longer fits, and must not kill the control task.
    config = field_config(tmp_path)
    backend = make_mission_planner(config, lambda: 0.0, inline=True)
    assert backend is not None
    vehicle = SimpleVehicle()
    vehicle.mission_changed(mission_of(GOALS[:2]))  # the newer, two-item mission
    planning = MissionPlanning(
        config,
        backend,
        TopicBus().declare("mission_plan", MissionPlan, None),
        lambda: 0.9,
        lambda text, level: None,
        vehicle.set_sequence,
    )
    planning.tick(mission_of(GOALS), pose(5.0, 5.0), local, 1.0)  # the older, three items
    assert planning.answers[-1].status is PlanStatus.OK
    assert vehicle.sequence() == (0, 1)  # untouched
