"""The GRNN response model: shapes, batching, zero-feed, covariances, model files, the shipped
model's accuracy against constant velocity, and MCTS-GRNN in the closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from planning.local.base import AgentObservation
from planning.local.grnn import (
    SHIPPED_MODEL_FILE,
    GrnnModel,
    GrnnModelError,
    grnn_from_settings,
    model_payload,
    padded_history,
)
from planning.local.grnn_network import GrnnHyperparameters, GrnnNetwork
from planning.local.mcts import MctsPlanner
from swagbot_hw.config.mcts import MctsSettings
from swagbot_hw.config.planning import LocalPlannerSettings
from swagbot_hw.errors import ConfigError
from swagbot_hw.train.grnn import evaluate_constant_velocity, evaluate_grnn
from swagbot_hw.train.grnn_data import EpisodeSettings, simulated_windows
from tests.planning.local.test_mcts import COLLISION_M, drive, frozen_clock

STEP_S = 0.2
HIDDEN = 16


def random_model(seed: int = 0) -> GrnnModel:
    """An untrained small network: the protocol's mechanics do not need a trained one."""
    torch.manual_seed(seed)
    network = GrnnNetwork(GrnnHyperparameters(hidden_size=HIDDEN, embedding_size=8))
    return GrnnModel(network, STEP_S, 12, torch_threads_count=None)


def walking(xy: tuple[float, float], velocity: tuple[float, float], steps: int = 12, k: int = 0):
    ago = STEP_S * np.arange(steps - 1, -1, -1)[:, None]
    return AgentObservation(k, np.asarray(xy) - ago * np.asarray(velocity))


@pytest.fixture(scope="module")
def shipped() -> GrnnModel:
    return GrnnModel.load(SHIPPED_MODEL_FILE, step_s=STEP_S, observed_steps=12)


def random_inputs(rng: np.random.Generator, model: GrnnModel, batch: int, agents: int):
    states = rng.normal(size=(batch, agents, model.state_size)).astype(np.float32)
    agent_xy = rng.uniform(-5.0, 5.0, (batch, agents, 2))
    robot_next = rng.uniform(-5.0, 5.0, (batch, 2))
    return states, agent_xy, robot_next


# --- the protocol -------------------------------------------------------------------------------


def test_encode_and_step_shapes_and_dtypes() -> None:
    model = random_model()
    agents = [
        walking((3.0, 1.0), (0.5, 0.0), 12, 1),
        walking((-2.0, 4.0), (0.0, -1.0), 5, 2),  # seen for 5 steps
        AgentObservation(3, np.array([[1.0, -3.0]])),  # seen once
        walking((6.0, 6.0), (0.2, 0.2), 20, 4),  # more than observed_steps
    ]
    robot_history = np.column_stack([np.linspace(-2.2, 0.0, 20), np.zeros(20)])
    states = model.encode(agents, robot_history)
    assert states.shape == (4, HIDDEN + 2) and states.dtype == np.float32
    # The stored displacement is each agent's last step (standing: zero).
    np.testing.assert_allclose(states[:, HIDDEN:], [[0.1, 0.0], [0.0, -0.2], [0, 0], [0.04, 0.04]])
    assert model.encode([], robot_history).shape == (0, HIDDEN + 2)

    batch = 7
    tiled = np.broadcast_to(states, (batch, *states.shape)).copy()
    agent_xy = np.broadcast_to([a.position_m for a in agents], (batch, 4, 2)).copy()
    result = model.step(tiled, agent_xy, np.zeros((batch, 2)), True)
    assert result.states.shape == (batch, 4, HIDDEN + 2) and result.states.dtype == np.float32
    assert result.mean_xy_m.shape == (batch, 4, 2) and result.mean_xy_m.dtype == np.float64
    assert result.covariance_m2.shape == (batch, 4, 2, 2)
    assert np.all(np.isfinite(result.mean_xy_m)) and np.all(np.isfinite(result.covariance_m2))
    # The stored displacement travels with the state.
    np.testing.assert_array_equal(result.states[..., HIDDEN:], tiled[..., HIDDEN:])


def test_a_batched_step_equals_the_per_row_steps() -> None:
    model = random_model()
    rng = np.random.default_rng(3)
    states, agent_xy, robot_next = random_inputs(rng, model, 6, 5)
    for first in (True, False):
        batched = model.step(states, agent_xy, robot_next, first)
        for b in range(6):
            for n in range(5):
                single = model.step(
                    states[b : b + 1, n : n + 1], agent_xy[b : b + 1, n : n + 1],
                    robot_next[b : b + 1], first,
                )  # fmt: skip
                np.testing.assert_allclose(
                    single.mean_xy_m[0, 0], batched.mean_xy_m[b, n], rtol=1e-5, atol=1e-6
                )
                np.testing.assert_allclose(
                    single.covariance_m2[0, 0], batched.covariance_m2[b, n], rtol=1e-5, atol=1e-7
                )
                np.testing.assert_allclose(
                    single.states[0, 0], batched.states[b, n], rtol=1e-5, atol=1e-6
                )


def test_zero_feed_the_first_step_reads_the_displacement_later_steps_ignore_it() -> None:
    model = random_model()
    rng = np.random.default_rng(4)
    states, agent_xy, robot_next = random_inputs(rng, model, 3, 2)
    other = states.copy()
    other[..., HIDDEN:] += np.float32(0.3)  # another last observed displacement
    first_a = model.step(states, agent_xy, robot_next, True)
    first_b = model.step(other, agent_xy, robot_next, True)
    assert np.abs(first_a.mean_xy_m - first_b.mean_xy_m).max() > 1e-4
    assert np.abs(first_a.states[..., :HIDDEN] - first_b.states[..., :HIDDEN]).max() > 1e-4
    later_a = model.step(states, agent_xy, robot_next, False)
    later_b = model.step(other, agent_xy, robot_next, False)
    np.testing.assert_array_equal(later_a.mean_xy_m, later_b.mean_xy_m)
    np.testing.assert_array_equal(later_a.covariance_m2, later_b.covariance_m2)
    np.testing.assert_array_equal(later_a.states[..., :HIDDEN], later_b.states[..., :HIDDEN])
    # The robot's next position drives every step.
    moved = model.step(states, agent_xy, robot_next + 1.0, False)
    assert np.abs(moved.mean_xy_m - later_a.mean_xy_m).max() > 1e-4


def test_covariances_are_symmetric_positive_definite_even_when_saturated() -> None:
    model = random_model()
    with torch.no_grad():
        for parameter in model.network.head.parameters():
            parameter.mul_(200.0)  # drive σ and ρ to their limits
    rng = np.random.default_rng(5)
    states, agent_xy, robot_next = random_inputs(rng, model, 50, 4)
    covariance = model.step(states * 10, agent_xy, robot_next, True).covariance_m2
    np.testing.assert_array_equal(covariance[..., 0, 1], covariance[..., 1, 0])
    eigenvalues = np.linalg.eigvalsh(covariance)
    assert eigenvalues.min() > 0.0
    determinant = np.linalg.det(covariance)
    assert determinant.min() > 0.0


def test_predictions_do_not_depend_on_the_frames_origin() -> None:
    model = random_model()
    agents = [walking((3.0, 1.0), (0.5, 0.2), 12, 1), walking((-2.0, 4.0), (0.0, -1.0), 6, 2)]
    robot = np.column_stack([np.linspace(-2.2, 0.0, 12), np.zeros(12)])
    offset = np.array([2500.0, -1700.0])
    far = [AgentObservation(a.track_id, a.history_xy_m + offset) for a in agents]
    states = model.encode(agents, robot)
    np.testing.assert_allclose(model.encode(far, robot + offset), states, atol=1e-5)
    xy = np.array([[a.position_m for a in agents]])
    near_step = model.step(states[None], xy, np.array([[0.2, 0.0]]), True)
    far_step = model.step(states[None], xy + offset, np.array([[0.2, 0.0]]) + offset, True)
    np.testing.assert_allclose(far_step.mean_xy_m - offset, near_step.mean_xy_m, atol=1e-6)


def test_the_planners_step_by_step_use_equals_the_training_rollout() -> None:
    """Encode + step, as the planner calls them, give what training optimised."""
    model = random_model()
    rng = np.random.default_rng(6)
    agents = [
        walking(tuple(rng.uniform(-4, 4, 2)), tuple(rng.uniform(-1, 1, 2)), 12, k) for k in range(3)
    ]
    robot = np.cumsum(rng.uniform(-0.2, 0.2, (12 + 5, 2)), axis=0)
    history, future = robot[:12], robot[12:]
    states = model.encode(agents, history)[None]
    xy = np.array([[a.position_m for a in agents]])
    means, covariances = [], []
    for k in range(5):
        result = model.step(states, xy, future[k][None], k == 0)
        states, xy = result.states, result.mean_xy_m
        means.append(xy[0])
        covariances.append(result.covariance_m2[0])
    agent_tensor = torch.tensor(np.stack([a.history_xy_m for a in agents]), dtype=torch.float32)
    robot_tensor = torch.tensor(np.broadcast_to(history, (3, 12, 2)).copy(), dtype=torch.float32)
    future_tensor = torch.tensor(np.broadcast_to(future, (3, 5, 2)).copy(), dtype=torch.float32)
    with torch.no_grad():
        rolled, std, correlation = model.network.rollout(agent_tensor, robot_tensor, future_tensor)
    np.testing.assert_allclose(np.stack(means, 1), rolled.numpy(), atol=1e-5)
    covariance = np.stack(covariances, 1)
    np.testing.assert_allclose(np.sqrt(covariance[..., 0, 0]), std[..., 0].numpy(), rtol=1e-5)
    np.testing.assert_allclose(np.sqrt(covariance[..., 1, 1]), std[..., 1].numpy(), rtol=1e-5)
    np.testing.assert_allclose(
        covariance[..., 0, 1],
        (correlation * std[..., 0] * std[..., 1]).numpy(),
        rtol=1e-4,
        atol=1e-7,
    )


def test_short_histories_are_extended_at_constant_velocity() -> None:
    history = np.array([[1.0, 1.0], [1.5, 1.0], [2.5, 1.0]])
    np.testing.assert_allclose(
        padded_history(history, 5), [[0.0, 1.0], [0.5, 1.0], [1.0, 1.0], [1.5, 1.0], [2.5, 1.0]]
    )
    np.testing.assert_allclose(padded_history(np.array([[3.0, 4.0]]), 3), [[3.0, 4.0]] * 3)
    np.testing.assert_allclose(
        padded_history(np.arange(20.0).reshape(10, 2), 2), [[16, 17], [18, 19]]
    )


# --- the shipped model --------------------------------------------------------------------------


def test_the_shipped_model_loads_with_its_training_record(shipped: GrnnModel) -> None:
    assert SHIPPED_MODEL_FILE.stat().st_size < 1_000_000
    assert shipped.step_s == STEP_S and shipped.observed_steps == 12
    record = shipped.metadata
    assert record["command"].startswith("swagbot train grnn --episodes")
    assert record["seed"] not in (None, 12345)
    assert record["episodes"] >= 10
    reacting = record["validation"]["reacting"]
    for model in ("grnn", "cv"):
        figures = reacting[model]
        assert figures["windows"] > 1000
        assert all(math.isfinite(figures[key]) for key in ("ade_m", "fde_m", "nll"))
    assert reacting["grnn"]["ade_m"] < reacting["cv"]["ade_m"]
    assert reacting["grnn"]["nll"] < reacting["cv"]["nll"]
    assert grnn_from_settings(LocalPlannerSettings()).metadata == record


def test_the_shipped_model_beats_constant_velocity_on_fresh_reacting_agents(
    shipped: GrnnModel,
) -> None:
    """Episodes of a seed the shipped model never saw; agents that come within ORCA's reach
    of the robot during the horizon."""
    windows = simulated_windows(12345, range(3), EpisodeSettings(), 12, 15, 6.0)
    reacting = windows.subset(windows.min_distance_m <= 4.0)
    assert len(reacting) > 500
    grnn = evaluate_grnn(shipped.network, reacting)
    cv = evaluate_constant_velocity(reacting)
    assert grnn.ade_m < cv.ade_m
    assert grnn.fde_m < cv.fde_m
    assert grnn.nll < cv.nll


# --- bad model files ----------------------------------------------------------------------------


def saved(path: Path, payload: object) -> Path:
    torch.save(payload, path)
    return path


def good_payload(**changes: object) -> dict:
    payload = model_payload(random_model().network, STEP_S, 12, 15, {"command": "test"})
    return {**payload, **changes}


def with_nan_weights(path: Path) -> Path:
    weights = {**good_payload()["state_dict"], "head.bias": torch.full((5,), math.nan)}
    return saved(path, good_payload(state_dict=weights))


def without_training_record(path: Path) -> Path:
    payload = good_payload()
    del payload["training"]
    return saved(path, payload)


BAD_FILES = {
    "missing": (lambda path: path, "no such file"),
    "garbage": (lambda path: (path.write_bytes(b"not a torch file"), path)[1], "unreadable"),
    "foreign": (lambda path: saved(path, [1, 2, 3]), "not a GRNN model file"),
    "version": (lambda path: saved(path, good_payload(version=7)), "version 7"),
    "step": (lambda path: saved(path, good_payload(step_s=0.1)), "0.1 s step"),
    "history": (lambda path: saved(path, good_payload(observed_steps=8)), "8 observed steps"),
    "shape": (
        lambda path: saved(
            path, good_payload(hyperparameters={"hidden_size": 32, "embedding_size": 8})
        ),
        "has shape",
    ),
    "nan": (with_nan_weights, "non-finite weights in head.bias"),
    "keys": (without_training_record, "missing training"),
}


@pytest.mark.parametrize(("make", "reason"), BAD_FILES.values(), ids=BAD_FILES.keys())
def test_a_bad_model_file_is_refused_naming_the_file_and_the_problem(
    tmp_path: Path, make, reason: str
) -> None:
    path = make(tmp_path / "model.pt")
    with pytest.raises(GrnnModelError, match=reason) as raised:
        GrnnModel.load(path, step_s=STEP_S, observed_steps=12)
    assert str(path) in str(raised.value)


def test_a_good_file_loads_and_a_bad_configured_one_is_a_config_error(tmp_path: Path) -> None:
    good = saved(tmp_path / "good.pt", good_payload())
    local = LocalPlannerSettings.model_validate({"grnn": {"model_file": str(good)}})
    assert grnn_from_settings(local).metadata == {"command": "test"}
    bad = tmp_path / "absent.pt"
    local = LocalPlannerSettings.model_validate({"grnn": {"model_file": str(bad)}})
    with pytest.raises(ConfigError) as raised:
        grnn_from_settings(local)
    (problem,) = raised.value.problems
    assert problem.path == "planning.local.grnn.model_file"
    assert problem.value == f'"{bad}"' and "no such file" in problem.reason


# --- MCTS-GRNN ----------------------------------------------------------------------------------


@pytest.mark.parametrize("agent_speed_mps", [0.5, 1.0])
def test_mcts_grnn_plans_around_an_agent_crossing_its_path(
    shipped: GrnnModel, agent_speed_mps: float
) -> None:
    # As test_mcts's crossing: timed to meet a robot that drives straight at x = 5 m; the
    # agent walks on whatever the robot does (it does not react).
    mcts = MctsPlanner(MctsSettings(max_iterations_count=20), shipped, frozen_clock)
    assert mcts.name == "mcts_grnn"
    start = (5.0, -agent_speed_mps * 6.5)
    episode = drive(mcts, (0.0, 0.0), (10.0, 0.0), [start], [(0.0, agent_speed_mps)])
    assert episode.reached
    assert episode.min_distance_m > COLLISION_M
