"""`swagbot sim run`: the lock-step engine drives the same plant and controller as the bench."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from swagbot_hw.cli import main as cli_main
from swagbot_hw.config import load_config
from swagbot_hw.sim.lockstep import SimOptions, run_sim

from ..conftest import CONFIG_DIR, QUIET_MISSION_SEED

BENCH_TOML = CONFIG_DIR / "bench.toml"
NO_CROWD = ["sim.crowd.enabled=false"]
# The lock-step run starts AUTO at 1 s of its virtual time; the robot passes 0.05 m/s 0.4 s later.
SIM_FIRST_MOTION_S = 1.4


def sim(scenario: str, duration_s: float, seed: int = 0, sets: list[str] | None = None) -> Any:
    config = load_config(BENCH_TOML, sets or [])
    return run_sim(config, SimOptions(scenario, duration_s, seed))


def test_straight_course_is_driven_to_its_end_faster_than_real_time() -> None:
    report = sim("straight", 60.0)
    assert report["engine"] == "sim"
    tracking = report["tracking"]
    assert tracking["cross_track_m"]["rms"] < 0.05
    assert tracking["cross_track_m"]["max"] < 0.2
    # The course is complete: the autopilot said so, the run ended 2 s later, not at 60 s.
    assert report["sim"]["mission_complete_s"] is not None
    assert report["duration_s"] == pytest.approx(report["sim"]["mission_complete_s"] + 2.0)
    assert tracking["progress_m"] > 0.95 * tracking["path_length_m"]
    assert report["sim"]["speed_up"] > 1.0  # no wall-clock pacing, even on a loaded machine
    # The fail-safe saw every packet of the device's schedule (754 packets/s), and nothing in
    # open ground tripped it.
    packets = report["safety"]["failsafe"]["packets"]
    assert packets == pytest.approx(754 * report["duration_s"], rel=0.01)
    assert report["safety"]["failsafe"]["trips"] == 0
    assert report["collisions"] == 0
    assert report["battery"]["used_j"] > 0.0


def test_the_same_seed_gives_the_same_run() -> None:
    # Seed 1: its roadmap is in the session's cache already (the quiet mission bench run).
    first, second = (sim("mission", 8.0, seed=1) for _ in range(2))
    for report in (first, second):  # the wall-clock figures, and only those, differ
        report["sim"].pop("wall_s")
        report["sim"].pop("speed_up")
        report["tracking"].pop("solve_time_ms")
        report["planning"].pop("roadmap")  # built or loaded
        for plan in report["planning"]["plans"]:
            plan.pop("elapsed_s")
    assert first == second
    assert first["planning"]["plans"][0]["status"] == "ok"  # planned by the long-term planner
    assert first["world"]["crowd"]["agents"] > 0  # the crowd's randomised starts included
    other = sim("mission", 8.0, seed=5, sets=["sim.trial.long_term_planner=false"])
    assert other["body"] != first["body"]


@pytest.mark.realtime
def test_bench_and_sim_agree_on_the_metrics_for_the_same_seed(quiet_mission_bench: Any) -> None:
    # Crowd off: agents that react to the robot make two runs diverge chaotically (a 5 ms
    # difference in a stop changes who goes first); the metrics of crowd runs agree only
    # statistically (docs/bench.md).
    bench = quiet_mission_bench  # seed 1, 40 s, no crowd, no camera (tests/conftest.py)
    seed = QUIET_MISSION_SEED
    # The bench starts moving when its planner process has answered and its ground station has
    # started AUTO (seconds of wall time, more on a loaded machine), the sim at 1 s: the sim runs
    # for the bench's time in motion, so that both cover the same stretch of the same route (the
    # speed along it varies with its curvature).
    moving_b = bench["mission"]["moving_s"]
    assert moving_b > 20.0, bench["mission"]
    simulated = sim("mission", round(moving_b + SIM_FIRST_MOTION_S, 2), seed=seed, sets=NO_CROWD)
    moving_s = simulated["mission"]["moving_s"]
    assert moving_s == pytest.approx(moving_b, abs=0.5), simulated["mission"]
    # The long-term planner's order starts with waypoint 1, reached ≈ 17 s into the run; the
    # next only after ≈ 45 s, beyond these runs: the count is not on a knife's edge.
    assert bench["mission"]["reached"] == simulated["mission"]["reached"] == 1, (
        bench["mission"],
        simulated["mission"],
    )
    assert bench["mission"]["waypoints"] == simulated["mission"]["waypoints"]
    for key in ("distance_m", "energy_j"):
        assert bench["mission"][key] / moving_b == pytest.approx(
            simulated["mission"][key] / moving_s, rel=0.05
        ), (key, bench["mission"], simulated["mission"])
    assert bench["mission"]["duration_s"] == pytest.approx(
        simulated["mission"]["duration_s"], rel=0.05
    )  # first motion to the first waypoint
    # The per-window figures: turns at the waypoints make the velocity bimodal (≈ 0 turning,
    # ≈ cruise driving), so its median jumps between the modes on one window; compare the
    # pooled energy per metre and the upper quartiles instead.
    b, s = (r["metrics"]["by_agents_in_vicinity"][0] for r in (bench, simulated))
    assert b["agents_in_vicinity_count"] == s["agents_in_vicinity_count"] == 0
    # 1 s windows from the first motion, over the same time in motion. A window ends at the
    # first truth sample 1 s or more after its start: the sim's come on exact 0.1 s steps, the
    # bench's on its world plant's wall-clock steps, later on a loaded machine, so the bench's
    # windows run a little over 1 s and fewer fit (CI: 32 against the sim's 36, here 33
    # against 35); goal changes cut windows short in both (`partial_windows`, left out).
    assert s["windows"] - 5 <= b["windows"] <= s["windows"] + 2, (b["windows"], s["windows"])
    assert b["pooled_j_per_m_to_goal"] == pytest.approx(s["pooled_j_per_m_to_goal"], rel=0.1)
    assert b["velocity_to_goal_mps"]["q3"] == pytest.approx(
        s["velocity_to_goal_mps"]["q3"], rel=0.05
    )
    # Most windows are on the line (the median); the turns' excursions are a few windows.
    assert b["path_deviation_m"]["median"] == pytest.approx(
        s["path_deviation_m"]["median"], abs=0.15
    ), (b["path_deviation_m"], s["path_deviation_m"])
    cross_b, cross_s = (r["tracking"]["cross_track_m"]["rms"] for r in (bench, simulated))
    assert cross_b == pytest.approx(cross_s, rel=0.15, abs=0.05)
    assert bench["collisions"] == simulated["collisions"] == 0


def test_cli_runs_a_scenario_and_refuses_a_bad_duration(
    swagbot_cmd: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report_path = tmp_path / "r.json"
    base = [*swagbot_cmd, "sim", "run", "--scenario", "straight", "--seed", "2"]
    result = subprocess.run(
        [*base, "--duration", "3", "--report", str(report_path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "sim: scenario straight, 3.0 s simulated" in result.stdout
    report = json.loads(report_path.read_text())
    assert (report["scenario"], report["seed"], report["engine"]) == ("straight", 2, "sim")
    assert {"tracking", "localisation", "body", "safety", "sim"} <= set(report)
    for bad in ("0", "-5", "nan"):  # in-process: `main`'s return value is the exit code
        assert cli_main(["sim", "run", "--scenario", "straight", "--duration", bad]) == 2
        assert "--duration" in capsys.readouterr().err
