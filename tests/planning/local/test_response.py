"""The constant-velocity response model (MCTS-CV): velocity fit, batched step, growing U."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.local.base import AgentObservation
from planning.local.response import (
    ConstantVelocityModel,
    least_squares_velocity,
    uncertainty_m2,
)
from swagbot_hw.config.mcts import MctsSettings

STEP_S = 0.2


def walking(start_xy: tuple[float, float], velocity_mps: tuple[float, float], steps: int = 12):
    """A history at STEP_S spacing ending at `start_xy` + (steps − 1)·v·STEP_S."""
    k = np.arange(steps)[:, None]
    return np.asarray(start_xy) + k * STEP_S * np.asarray(velocity_mps)


def test_encode_fits_each_agents_velocity() -> None:
    model = ConstantVelocityModel(STEP_S)
    agents = [
        AgentObservation(1, walking((0.0, 0.0), (1.0, 0.0))),
        AgentObservation(2, walking((5.0, 5.0), (-0.3, 0.4))),
        AgentObservation(3, np.array([[2.0, 2.0]])),  # seen once: standing
    ]
    states = model.encode(agents, np.zeros((12, 2)))
    assert states.shape == (3, 3)
    np.testing.assert_allclose(states[:, :2], [[1.0, 0.0], [-0.3, 0.4], [0.0, 0.0]], atol=1e-12)
    np.testing.assert_array_equal(states[:, 2], 0.0)


def test_velocity_fit_uses_only_the_recent_window_and_averages_noise() -> None:
    # Standing for 8 steps, then walking at 1 m/s: a 4-step window sees only the walk.
    history = np.vstack([np.zeros((8, 2)), walking((0.2, 0.0), (1.0, 0.0), 4)])
    np.testing.assert_allclose(least_squares_velocity(history, 3, STEP_S), [1.0, 0.0])
    # ±5 cm alternating jitter: the last difference says 0.5 m/s off, the fit much less.
    jitter = np.array([[0.0, 0.05 * (-1) ** k] for k in range(12)])
    noisy = walking((0.0, 0.0), (1.0, 0.0)) + jitter
    fitted = least_squares_velocity(noisy, 4, STEP_S)
    last_difference = (noisy[-1] - noisy[-2]) / STEP_S
    assert abs(fitted[1]) < 0.1 < abs(last_difference[1])


def test_step_moves_every_node_and_agent_at_its_velocity_whatever_the_robot_does() -> None:
    model = ConstantVelocityModel(STEP_S, initial_std_m=0.1, velocity_std_mps=0.3)
    root = np.array([[1.0, 0.0, 0.0], [0.0, -0.5, 0.0]])  # (N=2, S=3)
    batch = 4
    states = np.broadcast_to(root, (batch, 2, 3)).copy()
    agent_xy = np.arange(batch * 2 * 2, dtype=np.float64).reshape(batch, 2, 2)
    robot_a = np.zeros((batch, 2))
    robot_b = np.full((batch, 2), 7.0)
    first = model.step(states, agent_xy, robot_a, True)
    other = model.step(states, agent_xy, robot_b, False)
    assert first.mean_xy_m.shape == (batch, 2, 2)
    assert first.covariance_m2.shape == (batch, 2, 2, 2)
    assert first.states.shape == (batch, 2, 3)
    np.testing.assert_allclose(first.mean_xy_m, agent_xy + STEP_S * root[None, :, :2])
    np.testing.assert_array_equal(first.mean_xy_m, other.mean_xy_m)
    np.testing.assert_array_equal(first.covariance_m2, other.covariance_m2)


def test_covariance_grows_as_documented_and_u_is_its_area() -> None:
    model = ConstantVelocityModel(STEP_S, initial_std_m=0.1, velocity_std_mps=0.3)
    states = np.array([[[0.5, 0.5, 0.0]]])
    xy = np.zeros((1, 1, 2))
    variances = []
    for _ in range(15):
        result = model.step(states, xy, np.zeros((1, 2)), False)
        states, xy = result.states, result.mean_xy_m
        variances.append(result.covariance_m2[0, 0])
    for k, covariance in enumerate(variances, start=1):
        expected = 0.1**2 + (0.3 * k * STEP_S) ** 2
        np.testing.assert_allclose(covariance, expected * np.eye(2))
        assert uncertainty_m2(covariance) == pytest.approx(expected)
    # After 3 s the 1σ radius is below the influence distance (2 m), as the paper observes.
    assert math.sqrt(variances[14][0, 0]) < 2.0
    np.testing.assert_allclose(xy[0, 0], 15 * STEP_S * np.array([0.5, 0.5]))


def test_uncertainty_of_a_general_covariance() -> None:
    covariance = np.array([[4.0, 1.0], [1.0, 1.0]])
    assert uncertainty_m2(covariance) == pytest.approx(math.sqrt(3.0))
    assert uncertainty_m2(np.array([[1.0, 2.0], [2.0, 1.0]])) == 0.0  # indefinite: 0


def test_from_settings_and_invalid_arguments() -> None:
    settings = MctsSettings(
        cv_initial_std_m=0.2, cv_velocity_std_mps=0.5, cv_velocity_window_steps=6
    )
    model = ConstantVelocityModel.from_settings(settings, 0.1)
    assert (model.step_s, model.initial_std_m, model.velocity_std_mps) == (0.1, 0.2, 0.5)
    assert model.velocity_window_steps == 6
    with pytest.raises(ValueError, match="step_s"):
        ConstantVelocityModel(0.0)
    with pytest.raises(ValueError, match="deviations"):
        ConstantVelocityModel(0.2, initial_std_m=-1.0)
    with pytest.raises(ValueError, match="window"):
        ConstantVelocityModel(0.2, velocity_window_steps=0)
