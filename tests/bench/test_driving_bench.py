"""Closed-loop bench runs that drive: the whole controller follows a course through its wire
protocols (GNSS NMEA, IMU ANPP, wheel CAN, MAVLink mission), on wheels that slip; faults
injected on the way end in named stops or fallbacks, and the mission still completes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from .test_bench import bench

#: Every test here drives the bench in wall-clock time (tests/conftest.py, docs/testing.md).
pytestmark = pytest.mark.realtime


def run(swagbot_cmd: list[str], tmp_path: Path, *args: str, timeout_s: float = 150) -> Any:
    report_path = tmp_path / "r.json"
    result = bench(swagbot_cmd, *args, "--report", str(report_path), timeout_s=timeout_s)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(report_path.read_text())


def events_of(report: Any, source: str) -> list[dict[str, Any]]:
    return [e for e in report["safety"]["events"] if e["source"] == source]


def test_pure_pursuit_drives_the_straight_through_a_tracker_failure_and_a_module_fault(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "straight",
        "--duration",
        # ≈ 29 s with both stops; the rest is margin for a cold first bench of a session (one
        # fail-safe queue drop at start-up cost a 2 s stop in one CI run).
        "36",
        "--fault",
        "tracker_failure@8:1",
        "--fault",
        "can_module_fault@15:1",
    )
    tracking = report["tracking"]
    assert tracking["tracker"] == "pure_pursuit"
    assert tracking["statuses"]["goal_reached"] == 1  # the mission completed despite both
    assert tracking["progress_m"] > tracking["path_length_m"] - 0.5
    assert tracking["cross_track_m"]["rms"] <= 0.10
    assert tracking["cross_track_m"]["max"] <= 0.20
    # The failing tracker produced nothing usable: the watchdog stopped the robot by the
    # gate's deceleration, and released it once the tracker worked again.
    tracker = events_of(report, "watchdog:tracker")
    assert [e["action"] for e in tracker] == ["trip", "clear"]
    assert 8.0 < tracker[0]["t_s"] < 8.6  # persistence 0.2 s
    assert "injected tracker failure" in tracker[0]["reason"]
    assert tracker[0]["time_to_zero_speed_s"] < 1.5  # 1 m/s at 1 m/s²
    assert tracking["statuses"]["failed"] >= 40  # 1 s of 50 Hz ticks
    module = events_of(report, "watchdog:wheel_modules")
    assert [e["action"] for e in module] == ["trip", "clear"]
    assert "over_temperature" in module[0]["reason"]
    texts = report["mavlink"]["gcs"]["statustexts"]
    assert "Mode AUTO" in texts and texts[-1] == "Mode HOLD"  # the mission ended in HOLD
    # The χ² gate (13.8, 2 dof) rejects ~0.1 % of honest fixes: a few in 300, not dozens.
    assert report["localisation"]["gnss_gated"] <= 3
    assert report["localisation"]["gnss_used"] > 250
    assert report["body"]["distance_m"] > 19.0


def test_rhec_falls_back_to_pure_pursuit_within_the_tick_and_keeps_driving(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "straight",
        "--tracker",
        "rhec",
        "--duration",
        "30",
        "--fault",
        "tracker_failure@8:1",
    )
    tracking = report["tracking"]
    assert tracking["tracker"] == "rhec"
    assert tracking["statuses"]["goal_reached"] == 1
    assert tracking["statuses"].get("failed", 0) == 0  # never a tick without a twist
    assert tracking["statuses"]["fallback"] >= 40
    assert not events_of(report, "watchdog:tracker")  # a fallback is not a stop
    assert tracking["cross_track_m"]["rms"] <= 0.10
    assert tracking["solver"]["injected_failures"] >= 40
    assert tracking["solver"]["fallback_ticks"] >= tracking["solver"]["injected_failures"]


def test_track_course_arc_and_lane_change_within_ten_centimetres(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    # 70 s covers the straight, the 20 m-radius arc and the lane change (≈ 63 m of course).
    report = run(swagbot_cmd, tmp_path, "--scenario", "track", "--duration", "70", timeout_s=200)
    tracking = report["tracking"]
    assert tracking["progress_m"] > 55.0
    assert tracking["cross_track_m"]["rms"] <= 0.10
    assert tracking["cross_track_m"]["max"] <= 0.25
    # Pure pursuit has no speed loop: the 5 % longitudinal slip shows as speed error (≈ 0.05
    # m/s quiet; late control frames on a loaded machine add to it).
    assert tracking["speed_error_mps"]["rms"] < 0.25
    # Overruns are counted, not hidden; a loaded 2-core machine (plant and controller share
    # it) overruns a few frames in a thousand, and BENCHMARKS.md has the quiet figures.
    control = report["loops"]["control"]
    assert control["overruns"] <= 0.01 * control["frames"]


def test_gcs_loss_holds_the_mission_and_it_does_not_resume(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "straight",
        "--duration",
        "22",
        "--fault",
        "gcs_loss@6:5",
    )
    # After mavlink.gcs_timeout_s (5 s) the link's failsafe switches to HOLD: the robot stops
    # short of the end and stays stopped when heartbeats return (no mode is restored).
    tracking = report["tracking"]
    assert "goal_reached" not in tracking["statuses"]
    assert 3.0 < tracking["progress_m"] < tracking["path_length_m"] - 3.0
    assert report["mavlink"]["link"]["gcs"]["failsafe_events"] == 1
    texts = report["mavlink"]["gcs"]["statustexts"]
    lost = next(i for i, text in enumerate(texts) if text.startswith("GCS failsafe: no GCS"))
    assert texts[lost - 1] == "Mode HOLD"
    assert "Mode AUTO" not in texts[lost:]


def test_bus_off_while_driving_stops_and_needs_a_re_arm(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "straight",
        "--duration",
        "16",
        "--fault",
        "can_bus_off@8:0.5",
    )
    modules = events_of(report, "watchdog:wheel_modules")
    assert [e["action"] for e in modules] == ["trip", "clear"]
    assert "bus-off" in modules[0]["reason"]
    assert 8.0 < modules[0]["t_s"] < 8.6
    assert modules[0]["time_to_zero_speed_s"] < 1.5
    # The e-stop relay's status travels on the same bus: without it nobody knows whether the
    # button is pressed, so the robot disarms and waits for the operator, bus back or not.
    estop = events_of(report, "watchdog:estop")
    assert [e["action"] for e in estop] == ["trip", "clear"]
    tracking = report["tracking"]
    assert "goal_reached" not in tracking["statuses"]
    assert tracking["progress_m"] < tracking["path_length_m"] - 5.0
    assert report["can"]["errors"]["bus_off"] == 1


def test_crowd_scenario_the_lidar_sees_the_crowd_and_the_failsafe_keeps_people_clear(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    # Without the camera: rendering 60 agents at 10 Hz costs the plant more than the LiDAR
    # does, and this test is about what the LiDAR sees (the camera plant has its own tests).
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "crowd",
        "--duration",
        "25",
        "--set",
        "camera.enabled=false",
    )
    crowd = report["world"]["crowd"]
    assert crowd["agents"] == 60  # 20 × 30 m at 10 m² per agent
    assert crowd["steps"] > 200  # 10 Hz for most of the run
    # Without a local planner only the fail-safe stands between the robot and the crowd: it
    # trips on agents ahead (as seen through the emulated VLP-16's packets) and releases.
    trips = [e for e in events_of(report, "failsafe") if e["action"] == "trip"]
    assert trips
    assert report["collisions"] == 0
    assert crowd["min_agent_distance_m"] >= 0.0  # never inside the body
    # Every packet that arrived was checked. How many arrive is the plant's speed: 754/s
    # on a quiet machine, about half on a loaded 2-core one (BENCHMARKS.md); below 40 % the
    # run would not be a test of the fail-safe any more.
    assert report["topics"]["lidar_packets"]["rate_hz"] > 300.0
    assert report["safety"]["failsafe"]["dropped_packets"] == 0
    # Perception ran on every rotation and its tracks were scored against the world's truth
    # (the bar, 0.95, is held by tests/perception/test_crowd_evaluation.py without
    # the machine's load; here the real-time run must come close).
    perception = report["perception"]
    assert perception["rotations"] > 100 and perception["tracks_published"] > 50
    assert perception["dropped_rotations"] <= 0.1 * perception["rotations"]
    assert report["safety"]["failsafe"]["ground_model_packets"] > 0
    counts = perception["counts"]
    if counts["truth"]["front"]["0-4"] >= 20:
        assert perception["recall"]["front"]["0-4"] >= 0.9
    if counts["detections"]["front"]["0-4"] >= 20:
        assert perception["precision"]["front"]["0-4"] >= 0.9
    # The report is its own evaluation input: the command prints the same table.
    result = subprocess.run(
        [*swagbot_cmd, "eval", "perception", str(tmp_path / "r.json")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "| front |" in result.stdout


def test_mission_on_pasture_reaches_its_first_waypoint_and_the_plant_keeps_up(
    quiet_mission_bench: Any,
) -> None:
    report = quiet_mission_bench  # 40 s, no crowd, no camera (tests/conftest.py)
    world = report["world"]
    assert 0.0 < world["terrain"]["relief_m"] <= 5.0
    assert world["terrain"]["max_slope_deg"] <= 6.0
    mission = report["mission"]
    assert 5 <= mission["waypoints"] <= 12
    # The long-term planner process planned it (order, clothoid legs, battery) and the robot
    # drives that route: its true pose stays on it.
    plan = report["planning"]["plans"][0]
    assert report["planning"]["backend"] == "process"
    assert plan["status"] == "ok" and sorted(plan["order"]) == list(range(mission["waypoints"]))
    assert "mission fits the battery" in plan["battery"]
    assert report["tracking"]["cross_track_m"]["rms"] < 0.5
    assert mission["reached"] >= 1
    # The paper's power model over the time in motion: at least P_static the whole time, and
    # about 370 W at 1 m/s on the flat (≤ 6° slopes move it by less than ±60 %).
    assert 203.0 * mission["moving_s"] <= mission["energy_j"] <= 600.0 * mission["moving_s"]
    metrics = report["metrics"]
    assert metrics["windows"] >= 20  # 1 s windows in motion, once the planner has answered
    # Medians over 1 s windows, below cruise: the clothoid legs curve towards their goal.
    assert 0.05 < metrics["velocity_to_goal_mps"] <= 1.1
    assert 100.0 < metrics["j_per_m_to_goal"] < 5000.0
    assert metrics["path_deviation_m"] is not None
    assert report["collisions"] == 0
    # Undulating ground seen by the tilted LiDAR is not an obstacle to the fail-safe.
    assert report["safety"]["failsafe"]["trips"] == 0
    # The LiDAR kept streaming: the watchdog never stopped the robot for it (its rate on a
    # quiet machine, 754 packets/s, is in BENCHMARKS.md).
    assert not events_of(report, "watchdog:lidar")
    assert report["topics"]["lidar_packets"]["rate_hz"] > 300.0


def local_planning_worked(report: Any, planner: str, *, followed: bool = True) -> None:
    """The local planner ran in its worker process, answered, and never failed; with
    `followed`, AUTO drove on one of its plans."""
    local = report["local_planning"]
    assert local["planner"] == planner and local["planner_errors"] == 0
    runner = local["runner"]
    assert runner["backend"] == "process" and runner["restarts"] == 0, runner
    # Every request answered, or dropped for a newer one by a worker that fell behind, but
    # for those still in flight at the end: one, or two when the worker runs a step late
    # (CI, loaded: 48 requests, 46 answers, 19 of them a step late).
    answered = runner["answers"] + runner["dropped_requests"]
    assert runner["requests"] > 0 and answered >= runner["requests"] - 2, runner
    assert sum(local["plans"].values()) == runner["answers"], local
    if followed:
        assert local["plans"].get("ok", 0) > 0, local
        assert report["tracking"]["followed_ticks"].get("dynamic_plan", 0) > 0


@pytest.mark.parametrize("planner", ["mcts_cv", "potential_field"])
def test_crowd_scenario_with_a_local_planner_in_its_process_keeps_people_clear(
    swagbot_cmd: list[str], tmp_path: Path, planner: str
) -> None:
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "crowd",
        "--duration",
        "15",
        "--set",
        "camera.enabled=false",
        "--set",
        f'planning.local.planner="{planner}"',
    )
    local_planning_worked(report, planner)
    assert report["collisions"] == 0
    assert report["world"]["crowd"]["min_agent_distance_m"] >= 0.0
    assert report["tracking"]["progress_m"] > 1.0


def test_mission_with_a_crowd_starts_clear_and_never_touches_anyone(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    # The paper's planner, MCTS-GRNN, in its worker process beside the whole controller.
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "mission",
        "--duration",
        "30",
        "--set",
        'planning.local.planner="mcts_grnn"',
    )
    # Among 100 people the fail-safe holds the robot most of the time, and a plan may find
    # every way blocked (one run: 10 plans, all BLOCKED, the robot held): not asserted.
    local_planning_worked(report, "mcts_grnn", followed=False)
    crowd = report["world"]["crowd"]
    assert crowd["agents"] == 100  # capped by sim.crowd.max_agents_count
    assert report["collisions"] == 0
    assert crowd["min_agent_distance_m"] >= 0.0
    assert report["mavlink"]["gcs"]["answers"]["start"] == "MAV_RESULT_ACCEPTED"
    # The camera shows the same world, rendered from the true pose (10 Hz when quiet).
    assert report["world"]["camera_frames_rendered"] > 75
    # ... and the detector found people in it, paired with LiDAR rotations for fusion.
    perception = report["perception"]
    assert perception["detector"]["frames"] > 20
    assert perception["fused_rotations"] > 20


def test_planner_faults_stop_the_robot_with_named_reasons_and_it_resumes(
    swagbot_cmd: list[str], tmp_path: Path
) -> None:
    report = run(
        swagbot_cmd,
        tmp_path,
        "--scenario",
        "mission",
        "--duration",
        "60",
        "--set",
        "sim.crowd.enabled=false",
        "--set",
        "planning.long_term.plan_retry_s=2",
        "--set",
        "planning.long_term.plan_timeout_s=5",
        "--fault",
        "planner_exception@10",
        "--fault",
        "planner_hang@26:60",
        timeout_s=200,
    )
    planner = events_of(report, "watchdog:planner")
    assert [e["action"] for e in planner] == ["trip", "clear", "trip", "clear"], planner
    failed, hung = planner[0], planner[2]
    assert "plan failed: RuntimeError: injected fault planner_exception" in failed["reason"]
    assert failed["t_s"] > 10.0  # at 10 s, or once the mission plan made the robot drive
    assert "planner hung: no answer to plan request" in hung["reason"]
    assert "of CPU" in hung["reason"]
    assert hung["t_s"] > 31.0  # 5 s of the worker's CPU after the request at 26 s at least
    for trip in (failed, hung):
        assert trip["time_to_zero_speed_s"] is not None and trip["time_to_zero_speed_s"] < 2.0
    planning = report["planning"]
    assert planning["restarts"] == 1 and planning["hangs_detected"] == 1
    assert planning["failures"] == 1
    statuses = [plan["status"] for plan in planning["plans"]]
    assert statuses[0] == "ok" and "failed" in statuses and statuses[-1] == "ok"
    # (The STATUSTEXT "Mission plan failed: …" is checked in tests/test_mission_planning.py:
    # the bench GCS keeps only its last 20 texts, and the stops' texts come after it.)
    # Both stops released once the planner answered again: the robot drove on after them.
    assert report["mission"]["reached"] >= 1
    assert report["body"]["distance_m"] > 15.0
