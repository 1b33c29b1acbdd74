"""The circle-crossing scenario of the local planners (`swagbot_hw/sim/circle_crossing.py`).

A few seeds with a fixed iteration count on a frozen clock (load-independent); the 100-seed
comparison is `benchmarks/circle_crossing.py` (figures in docs/planners.md)."""

from __future__ import annotations

import pytest

from planning.local.factory import build_local_planner
from swagbot_hw.config import load_config
from swagbot_hw.sim.circle_crossing import CircleCrossing, run_crossing, success_rate

from ..conftest import CONFIG_DIR

SEEDS = (0, 3, 4)  # seeds on which the straight line meets someone (see the FS test)


def config_with(iterations: int = 40):  # type: ignore[no-untyped-def]
    return load_config(
        CONFIG_DIR / "bench.toml", [f"planning.local.mcts.max_iterations_count={iterations}"]
    )


def test_the_straight_line_meets_the_crowd_without_a_planner() -> None:
    # The scenario is not trivial: driving the route blind, with no fail-safe, collides on
    # these seeds even though the agents try to avoid the robot.
    config = config_with()
    planner = build_local_planner("failsafe_only", config, clock=lambda: 0.0)
    results = [run_crossing(planner, config, seed) for seed in SEEDS]
    assert all(r.reached and r.collided for r in results), [r.summary() for r in results]
    assert all(r.dynamic_s == 0.0 for r in results)  # the switcher never engaged


def test_the_failsafe_stops_the_blind_robot_short_of_everyone() -> None:
    config = config_with()
    planner = build_local_planner("failsafe_only", config, clock=lambda: 0.0)
    result = run_crossing(planner, config, SEEDS[0], CircleCrossing(failsafe=True))
    assert not result.collided and result.failsafe_stop_s > 1.0, result.summary()


@pytest.mark.parametrize("name", ["mcts_cv", "potential_field"])
def test_a_local_planner_crosses_without_a_collision(name: str) -> None:
    config = config_with()
    planner = build_local_planner(name, config, clock=lambda: 0.0)
    results = [run_crossing(planner, config, seed) for seed in SEEDS]
    assert success_rate(results) == 1.0, [r.summary() for r in results]
    for result in results:
        assert result.dynamic_s > 2.0  # the mode switcher handed the crossing to the planner
        assert result.min_clearance_m > 0.0
        assert result.time_s < 45.0
