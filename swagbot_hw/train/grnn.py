"""Training of the GRNN response model (`swagbot train grnn`, `docs/grnn.md`).

Windows of simulated robot–crowd episodes (`swagbot_hw.train.grnn_data`) are split by
episode: the last fifth of the episodes (at least one) are the validation set, never
trained on. The network (`planning.local.grnn_network`) is trained on the Gaussian negative
log-likelihood of the agents' true positions over the horizon, the decoder fed the robot's
true future positions (at planning time the tree's), its own predicted means as the agents'
positions and zeros after the first step, exactly as the planner runs it.

Each batch is augmented on the fly: a random rotation about the agent (ORCA has no
preferred direction; inputs are already translation invariant); in some rows the robot's
history is replaced by a constant-velocity extrapolation backwards from its last step (the
planner has no robot history and extrapolates one the same way), and in some the agent's
oldest positions are replaced by constant velocity (short tracks, as the history buffer
fills them in). Adam with a cosine learning-rate decay; the epoch with the best validation
NLL is kept.

Figures on the validation episodes, for the GRNN and the constant-velocity baseline
(`least_squares_velocity` over `ConstantVelocityModel`'s default window, its default
covariance for the NLL): ADE (mean distance between predicted and true position over the
horizon, m), FDE (at the horizon's end, m) and NLL (mean over the horizon, for densities in
m⁻²), for the *reacting* agents (within `reacting_distance_m` of the robot during the
horizon, where ORCA's agents respond to it) and for all windows.

Deterministic for a seed on a given machine and thread count (torch's CPU kernels may round
differently with other thread counts).
"""

from __future__ import annotations

import datetime
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from planning.local.grnn import GrnnModel, model_payload
from planning.local.grnn_network import GrnnHyperparameters, GrnnNetwork, gaussian_nll
from planning.local.response import ConstantVelocityModel, least_squares_velocity
from swagbot_hw.train.grnn_data import EpisodeSettings, Windows, simulated_windows

Progress = Callable[[str], None]


@dataclass(frozen=True)
class TrainingSettings:
    """One training run (the defaults made the shipped model, with 150 episodes, seed 1)."""

    episodes: int
    seed: int
    epochs: int = 16
    observed_steps: int = 12
    horizon_steps: int = 15
    """Decoded steps per window: 3 s at 0.2 s."""
    step_s: float = 0.2
    batch_rows: int = 512
    learning_rate: float = 4e-3
    validation_ratio: float = 0.2
    """Share of the episodes (the last ones, at least one) kept for validation."""
    near_distance_m: float = 6.0
    """Windows whose agent comes this close to the robot are kept (centres)."""
    reacting_distance_m: float = 4.0
    """Reacting agents come this close during the horizon: ORCA's neighbour distance (1.5 m
    between edges, 3.5 m between a 0.5 m agent's and the 1.5 m robot's centres) and a step."""
    robot_history_cv_ratio: float = 0.3
    short_history_ratio: float = 0.1
    selection_windows: int = 8192
    """Validation windows the best epoch is chosen on (the figures use them all)."""
    hyperparameters: GrnnHyperparameters = field(default_factory=GrnnHyperparameters)
    episode: EpisodeSettings = field(default_factory=EpisodeSettings)

    def __post_init__(self) -> None:
        if self.episodes < 2:
            raise ValueError(f"episodes must be ≥ 2 (training and validation), got {self.episodes}")
        if self.epochs < 1:
            raise ValueError(f"epochs must be ≥ 1, got {self.epochs}")
        if self.seed < 0:
            raise ValueError(f"seed must be ≥ 0, got {self.seed}")
        if not 0.0 < self.validation_ratio < 1.0:
            raise ValueError("validation_ratio must be in (0, 1)")

    @property
    def validation_episodes(self) -> list[int]:
        """The episodes kept for validation: the last ones."""
        count = max(1, round(self.episodes * self.validation_ratio))
        return list(range(self.episodes - count, self.episodes))


@dataclass(frozen=True)
class Figures:
    """Prediction errors over a set of windows (module docstring)."""

    windows: int
    ade_m: float
    fde_m: float
    nll: float

    def __str__(self) -> str:
        return f"ADE {self.ade_m:.3f} m, FDE {self.fde_m:.3f} m, NLL {self.nll:.3f}"


@dataclass
class TrainingResult:
    """The trained network, its per-epoch losses and its validation figures."""

    network: GrnnNetwork
    loss_history: list[float]
    validation_nll_history: list[float]
    best_epoch: int
    figures: dict[str, dict[str, Figures]]
    """`reacting` / `all` → `grnn` / `cv` → figures."""
    train_windows: int
    validation_windows: int
    elapsed_s: float


def _tensors(windows: Windows) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(windows.agent_xy_m), torch.from_numpy(windows.robot_xy_m)


def _split(
    agent: torch.Tensor, robot: torch.Tensor, observed: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Observed agent, observed robot, future robot, future agent."""
    return agent[:, :observed], robot[:, :observed], robot[:, observed:], agent[:, observed:]


def evaluate_grnn(network: GrnnNetwork, windows: Windows, batch_rows: int = 4096) -> Figures:
    """ADE, FDE and NLL of the network's predictions over `windows`."""
    if len(windows) == 0:
        return Figures(0, math.nan, math.nan, math.nan)
    agent, robot = _tensors(windows)
    total_error = total_final = total_nll = 0.0
    network.eval()
    with torch.inference_mode():
        for start in range(0, len(windows), batch_rows):
            observed, robot_observed, robot_future, truth = _split(
                agent[start : start + batch_rows],
                robot[start : start + batch_rows],
                windows.observed_steps,
            )
            mean, std, correlation = network.rollout(observed, robot_observed, robot_future)
            error = truth - mean
            distance = torch.linalg.vector_norm(error, dim=-1)
            total_error += float(distance.mean(dim=1).sum())
            total_final += float(distance[:, -1].sum())
            total_nll += float(gaussian_nll(error, std, correlation).mean(dim=1).sum())
    count = len(windows)
    return Figures(count, total_error / count, total_final / count, total_nll / count)


def evaluate_constant_velocity(windows: Windows) -> Figures:
    """The same figures for `ConstantVelocityModel` with its defaults: the velocity fitted
    by `least_squares_velocity` over its window, the covariance σ²(k)·I."""
    model = ConstantVelocityModel(windows.step_s)
    observed = windows.observed_steps
    if len(windows) == 0:
        return Figures(0, math.nan, math.nan, math.nan)
    velocity = np.array(
        [
            least_squares_velocity(
                history.astype(np.float64), model.velocity_window_steps, model.step_s
            )
            for history in windows.agent_xy_m[:, :observed]
        ]
    )
    steps = np.arange(1, windows.horizon_steps + 1, dtype=np.float64)
    mean = windows.agent_xy_m[:, observed - 1 : observed].astype(np.float64) + (
        steps[None, :, None] * model.step_s * velocity[:, None, :]
    )
    error = windows.agent_xy_m[:, observed:].astype(np.float64) - mean
    distance = np.hypot(error[..., 0], error[..., 1])
    variance = model.variance_m2(steps)[None, :]
    nll = np.log(2.0 * math.pi * variance) + (distance**2) / (2.0 * variance)
    return Figures(
        len(windows),
        float(distance.mean()),
        float(distance[:, -1].mean()),
        float(nll.mean()),
    )


def augmented(
    agent: torch.Tensor,
    robot: torch.Tensor,
    observed: int,
    settings: TrainingSettings,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch's (M, L, 2) agent and robot windows rotated about the agent by random angles,
    with constant-velocity robot histories and short agent histories in some rows (module
    docstring)."""
    rows = agent.shape[0]
    angle = 2.0 * math.pi * torch.rand(rows, generator=generator)
    cos, sin = torch.cos(angle), torch.sin(angle)
    rotation = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
    agent = torch.einsum("mij,mlj->mli", rotation, agent)
    robot = torch.einsum("mij,mlj->mli", rotation, robot)

    back = torch.arange(observed - 1, -1, -1, dtype=agent.dtype)[None, :, None]
    robot_now = robot[:, observed - 1 : observed]
    robot_step = robot_now - robot[:, observed - 2 : observed - 1]
    cv_robot = torch.rand(rows, generator=generator) < settings.robot_history_cv_ratio
    robot_history = torch.where(
        cv_robot[:, None, None], robot_now - back * robot_step, robot[:, :observed]
    )
    robot = torch.cat([robot_history, robot[:, observed:]], dim=1)

    short = torch.rand(rows, generator=generator) < settings.short_history_ratio
    kept = torch.randint(2, observed, (rows,), generator=generator)
    first = observed - kept
    index = torch.arange(observed)[None, :]
    row = torch.arange(rows)
    first_xy = agent[row, first][:, None, :]
    first_step = (agent[row, first + 1] - agent[row, first])[:, None, :]
    before = (first[:, None] - index).clamp(min=0).to(agent.dtype)[..., None]
    filled = first_xy - before * first_step
    replace = (short[:, None] & (index < first[:, None]))[..., None]
    agent_history = torch.where(replace, filled, agent[:, :observed])
    return torch.cat([agent_history, agent[:, observed:]], dim=1), robot


def train_grnn(
    train: Windows,
    validation: Windows,
    settings: TrainingSettings,
    progress: Progress = print,
) -> TrainingResult:
    """Train a network on `train`, choosing the epoch on `validation` (module docstring).

    Raises:
        ValueError: no training or no validation windows.
    """
    if len(train) == 0 or len(validation) == 0:
        raise ValueError(
            f"{len(train)} training and {len(validation)} validation windows: need both "
            "(more episodes)"
        )
    started = time.perf_counter()
    torch.manual_seed(settings.seed)
    generator = torch.Generator().manual_seed(settings.seed)
    network = GrnnNetwork(settings.hyperparameters)
    optimiser = torch.optim.Adam(network.parameters(), lr=settings.learning_rate)
    batches = math.ceil(len(train) / settings.batch_rows)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimiser, T_max=settings.epochs * batches, eta_min=0.05 * settings.learning_rate
    )
    agent, robot = _tensors(train)
    observed = settings.observed_steps
    selection_rows = np.random.default_rng(settings.seed).permutation(len(validation))
    selection = validation.subset(np.sort(selection_rows[: settings.selection_windows]))
    best_nll, best_epoch, best_state = math.inf, 0, network.state_dict()
    loss_history: list[float] = []
    nll_history: list[float] = []
    for epoch in range(1, settings.epochs + 1):
        network.train()
        order = torch.randperm(len(train), generator=generator)
        total = 0.0
        for start in range(0, len(train), settings.batch_rows):
            rows = order[start : start + settings.batch_rows]
            batch_agent, batch_robot = augmented(
                agent[rows], robot[rows], observed, settings, generator
            )
            history, robot_history, robot_future, truth = _split(batch_agent, batch_robot, observed)
            mean, std, correlation = network.rollout(history, robot_history, robot_future)
            loss = gaussian_nll(truth - mean, std, correlation).mean()
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(network.parameters(), 1.0)
            optimiser.step()
            schedule.step()
            total += loss.item() * rows.shape[0]
        loss_history.append(total / len(train))
        figures = evaluate_grnn(network, selection)
        nll_history.append(figures.nll)
        if figures.nll < best_nll:
            best_nll, best_epoch = figures.nll, epoch
            best_state = {k: v.detach().clone() for k, v in network.state_dict().items()}
        progress(
            f"epoch {epoch}/{settings.epochs}: training NLL {loss_history[-1]:.3f}, "
            f"validation {figures} ({time.perf_counter() - started:.0f} s)"
        )
    network.load_state_dict(best_state)
    network.eval()
    reacting = validation.subset(validation.min_distance_m <= settings.reacting_distance_m)
    result_figures = {
        name: {"grnn": evaluate_grnn(network, part), "cv": evaluate_constant_velocity(part)}
        for name, part in (("reacting", reacting), ("all", validation))
    }
    return TrainingResult(
        network,
        loss_history,
        nll_history,
        best_epoch,
        result_figures,
        len(train),
        len(validation),
        time.perf_counter() - started,
    )


def training_windows(
    settings: TrainingSettings, progress: Progress = print
) -> tuple[Windows, Windows]:
    """The training and validation windows of `settings.episodes` simulated episodes."""
    started = time.perf_counter()
    validation_episodes = settings.validation_episodes
    training_episodes = [k for k in range(settings.episodes) if k not in validation_episodes]
    parts = []
    for name, episodes in (("training", training_episodes), ("validation", validation_episodes)):
        windows = simulated_windows(
            settings.seed,
            episodes,
            settings.episode,
            settings.observed_steps,
            settings.horizon_steps,
            settings.near_distance_m,
        )
        progress(
            f"{name}: {len(episodes)} episodes, {len(windows)} windows "
            f"({time.perf_counter() - started:.0f} s)"
        )
        parts.append(windows)
    return parts[0], parts[1]


#: `data` of a model trained on `simulate_episode`'s episodes.
SIMULATED_DATA = "simulated ORCA crowd reacting to the robot (swagbot_hw/sim/crowd.py)"


def training_record(
    result: TrainingResult,
    settings: TrainingSettings,
    command: str,
    data_s: float,
    data: str = SIMULATED_DATA,
) -> dict[str, Any]:
    """The model file's `training` dict: how it was made (`data` says from what: recorded
    tracks name themselves) and what it measured."""
    return {
        "command": command,
        "seed": settings.seed,
        "episodes": settings.episodes,
        "validation_episodes": settings.validation_episodes,
        "epochs": settings.epochs,
        "best_epoch": result.best_epoch,
        "horizon_steps": settings.horizon_steps,
        "data": data,
        "episode_settings": asdict(settings.episode) if data == SIMULATED_DATA else {},
        "train_windows": result.train_windows,
        "validation_windows": result.validation_windows,
        "reacting_distance_m": settings.reacting_distance_m,
        "loss_history": result.loss_history,
        "validation_nll_history": result.validation_nll_history,
        "validation": {
            subset: {model: asdict(figures) for model, figures in models.items()}
            for subset, models in result.figures.items()
        },
        "data_time_s": round(data_s, 1),
        "training_time_s": round(result.elapsed_s, 1),
        "torch_version": str(torch.__version__),
        "torch_threads": torch.get_num_threads(),
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def write_model_file(path: Path, payload: Mapping[str, Any]) -> None:
    """`torch.save` the payload to `path` atomically (a temporary file beside it, renamed)."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(dict(payload), temporary)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def train_and_save(
    settings: TrainingSettings, out: Path, command: str, progress: Progress = print
) -> TrainingResult:
    """Simulate, train, write the model file to `out`, and check that it loads."""
    started = time.perf_counter()
    train, validation = training_windows(settings, progress)
    data_s = time.perf_counter() - started
    result = train_grnn(train, validation, settings, progress)
    payload = model_payload(
        result.network,
        settings.step_s,
        settings.observed_steps,
        settings.horizon_steps,
        training_record(result, settings, command, data_s),
    )
    write_model_file(out, payload)
    GrnnModel.load(out, torch_threads_count=None)
    for subset, models in result.figures.items():
        count = models["grnn"].windows
        progress(f"validation, {subset} ({count} windows):")
        for name, figures in models.items():
            progress(f"  {name:>4}: {figures}")
    progress(
        f"wrote {out} (best epoch {result.best_epoch}; data {data_s:.0f} s, "
        f"training {result.elapsed_s:.0f} s)"
    )
    return result
