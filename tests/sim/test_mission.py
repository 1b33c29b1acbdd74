"""The simulated trial's waypoints: count, spacing and field bounds as §4.2 asks."""

from __future__ import annotations

import numpy as np
import pytest

from swagbot_hw.sim.mission import random_waypoints

FIELD = (-70.0, 70.0, -70.0, 70.0)


@pytest.mark.parametrize("seed", range(20))
def test_waypoints_are_spaced_and_inside_the_field(seed: int) -> None:
    points = random_waypoints(np.random.default_rng(seed), start_m=(0.0, 0.0), bounds_m=FIELD)
    assert 5 <= len(points) <= 12
    steps = np.hypot(*np.diff(np.vstack(([0.0, 0.0], points)), axis=0).T)
    assert np.all(steps <= 25.0 * 1.2 + 1e-9)
    assert np.median(steps) >= 25.0 * 0.8 - 1e-9
    assert np.all(np.abs(points) <= 65.0 + 1e-9)  # 5 m margin


def test_deterministic_for_a_seed_and_checked() -> None:
    a = random_waypoints(np.random.default_rng(3), start_m=(0.0, 0.0), bounds_m=FIELD)
    b = random_waypoints(np.random.default_rng(3), start_m=(0.0, 0.0), bounds_m=FIELD)
    assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="min_count"):
        random_waypoints(np.random.default_rng(0), start_m=(0, 0), bounds_m=FIELD, min_count=0)
    with pytest.raises(ValueError, match="margins"):
        random_waypoints(np.random.default_rng(0), start_m=(0, 0), bounds_m=(0, 8, 0, 8))


def test_a_small_field_still_gives_waypoints_inside_it() -> None:
    points = random_waypoints(
        np.random.default_rng(1), start_m=(0.0, 0.0), bounds_m=(-15.0, 15.0, -15.0, 15.0)
    )
    assert np.all(np.abs(points) <= 10.0 + 1e-9)
