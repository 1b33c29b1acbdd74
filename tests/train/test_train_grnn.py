"""`swagbot train grnn`: a tiny run through the CLI, determinism, the data windows, the
constant-velocity baseline's figures, argument refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from planning.local.base import AgentObservation
from planning.local.grnn import GrnnModel
from planning.local.response import ConstantVelocityModel
from swagbot_hw.cli import main
from swagbot_hw.train.grnn import (
    TrainingSettings,
    augmented,
    evaluate_constant_velocity,
    train_grnn,
)
from swagbot_hw.train.grnn_data import (
    EpisodeSettings,
    Tracks,
    load_tracks_npz,
    simulated_windows,
    windows_from_tracks,
)

SHORT = EpisodeSettings(duration_s=12.0, max_agents_count=6)


def test_a_tiny_training_run_writes_a_loadable_model_whose_loss_decreases(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "grnn.pt"
    argv = ["train", "grnn", "--episodes", "3", "--seed", "7", "--epochs", "3", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "epoch 3/3" in printed and "cv:" in printed and f"wrote {out}" in printed
    model = GrnnModel.load(out, step_s=0.2, observed_steps=12, torch_threads_count=None)
    record = model.metadata
    assert record["command"] == f"swagbot train grnn --episodes 3 --seed 7 --epochs 3 --out {out}"
    assert (record["seed"], record["episodes"], record["epochs"]) == (7, 3, 3)
    assert record["validation_episodes"] == [2]
    losses = record["loss_history"]
    assert len(losses) == 3 and losses[-1] < losses[0]
    for subset in ("reacting", "all"):
        for name in ("grnn", "cv"):
            assert math.isfinite(record["validation"][subset][name]["ade_m"])
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed


def test_training_is_deterministic_for_a_seed() -> None:
    windows = simulated_windows(3, range(2), SHORT, 12, 6, 6.0)
    train, validation = windows.subset(windows.episode == 0), windows.subset(windows.episode == 1)
    settings = TrainingSettings(2, 5, epochs=1, horizon_steps=6, batch_rows=128)
    first = train_grnn(train, validation, settings, progress=lambda _: None)
    again = train_grnn(train, validation, settings, progress=lambda _: None)
    for key, value in first.network.state_dict().items():
        torch.testing.assert_close(again.network.state_dict()[key], value, rtol=0, atol=0)
    assert first.loss_history == again.loss_history


@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        (["--episodes", "1", "--seed", "0"], "--episodes"),
        (["--episodes", "4", "--seed", "-3"], "--seed"),
        (["--episodes", "4", "--seed", "0", "--epochs", "0"], "--epochs"),
        (["--episodes", "4", "--seed", "0", "--threads", "0"], "--threads"),
    ],
)
def test_bad_arguments_exit_2_naming_the_argument(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], arguments: list[str], named: str
) -> None:
    out = tmp_path / "grnn.pt"
    assert main(["train", "grnn", *arguments, "--out", str(out)]) == 2
    assert named in capsys.readouterr().err
    assert not out.exists()


def test_a_missing_output_directory_or_a_malformed_number_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "absent" / "grnn.pt"
    assert main(["train", "grnn", "--episodes", "4", "--seed", "0", "--out", str(out)]) == 2
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit) as raised:
        main(["train", "grnn", "--episodes", "many", "--seed", "0", "--out", "x.pt"])
    assert raised.value.code == 2
    assert "--episodes" in capsys.readouterr().err


def test_windows_are_relative_to_the_agent_and_skip_untracked_steps(tmp_path: Path) -> None:
    steps = 30
    t = np.arange(steps, dtype=np.float64)[:, None]
    robot = np.hstack([0.2 * t, np.zeros((steps, 1))])
    agents = np.stack(
        [
            np.hstack([100.0 + 0.1 * t, np.full((steps, 1), 2.0)]),  # always far: never kept
            np.hstack([0.1 * t, np.full((steps, 1), 3.0)]),  # near the robot throughout
        ],
        axis=1,
    )
    agents[20, 1] = np.nan  # not tracked at step 20
    path = tmp_path / "tracks.npz"
    np.savez(path, robot_xy_m=robot, agent_xy_m=agents, step_s=0.2)
    tracks = load_tracks_npz(path)
    windows = windows_from_tracks(tracks, observed_steps=4, horizon_steps=3, near_distance_m=6.0)
    # Windows of 7 steps starting at 0 … 23; those covering step 20 (starts 14 … 20) dropped.
    assert len(windows) == 24 - 7
    np.testing.assert_allclose(windows.agent_xy_m[:, 3], 0.0)  # the agent's now at the origin
    np.testing.assert_allclose(windows.agent_xy_m[0, 4], [0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(windows.robot_xy_m[0, 3], [0.6 - 0.3, -3.0], atol=1e-6)
    with pytest.raises(ValueError, match="agent_xy_m"):
        Tracks(robot, agents[:5], 0.2)


def test_the_baseline_figures_are_the_constant_velocity_models_predictions() -> None:
    windows = simulated_windows(4, range(1), SHORT, 12, 5, 6.0).subset(np.arange(40))
    figures = evaluate_constant_velocity(windows)
    model = ConstantVelocityModel(0.2)
    agents = [
        AgentObservation(k, w[:12].astype(np.float64)) for k, w in enumerate(windows.agent_xy_m)
    ]
    states = model.encode(agents, np.zeros((12, 2)))[None]
    xy = np.array([[a.position_m for a in agents]])
    errors = []
    for step in range(5):
        result = model.step(states, xy, np.zeros((1, 2)), step == 0)
        states, xy = result.states, result.mean_xy_m
        errors.append(np.hypot(*(xy[0] - windows.agent_xy_m[:, 12 + step]).T))
    distance = np.stack(errors, axis=1)
    assert figures.ade_m == pytest.approx(distance.mean(), rel=1e-6)
    assert figures.fde_m == pytest.approx(distance[:, -1].mean(), rel=1e-6)


def test_augmentation_rotates_about_the_agent_and_fills_short_histories() -> None:
    windows = simulated_windows(5, range(1), SHORT, 12, 4, 6.0).subset(np.arange(64))
    agent = torch.from_numpy(windows.agent_xy_m)
    robot = torch.from_numpy(windows.robot_xy_m)
    settings = TrainingSettings(2, 0, robot_history_cv_ratio=0.0, short_history_ratio=0.0)
    rotated_agent, rotated_robot = augmented(agent, robot, 12, settings, torch.Generator())
    # Distances to the agent's position now (the origin) and between the two are kept.
    torch.testing.assert_close(rotated_agent.norm(dim=-1), agent.norm(dim=-1))
    torch.testing.assert_close(
        (rotated_agent - rotated_robot).norm(dim=-1), (agent - robot).norm(dim=-1)
    )
    settings = TrainingSettings(2, 0, robot_history_cv_ratio=1.0, short_history_ratio=1.0)
    filled_agent, filled_robot = augmented(agent, robot, 12, settings, torch.Generator())
    # Every observed history is a straight line at constant velocity before its kept part.
    steps = filled_robot[:, 1:12] - filled_robot[:, :11]
    torch.testing.assert_close(steps, steps[:, -1:].expand_as(steps))
    first_steps = filled_agent[:, 1] - filled_agent[:, 0]
    torch.testing.assert_close(filled_agent[:, 2] - filled_agent[:, 1], first_steps)
