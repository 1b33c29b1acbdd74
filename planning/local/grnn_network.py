"""The GRNN's network and its inputs (§3.3): an RNN encoder–decoder after Becker et al. 2018
(the paper's [Becker2018] "RED" baseline), with a zero-feed decoder (Zyner et al. 2018).

Shared by inference (`planning.local.grnn.GrnnModel`) and training (`swagbot_hw.train.grnn`),
so both build the same inputs. Every input is a difference of positions, never a position,
so the model is translation invariant (it does not care where the local frame's origin is):

- **encoder**, one step per observed position k = 0 … T − 1 (T = `observed_steps`, 12):
  the agent's displacement over the step, d_k = X_k − X_{k−1} (d_0 = d_1: the position before
  the history is filled in at constant velocity, as the history buffer fills in short
  tracks), divided by `DISPLACEMENT_SCALE_M`; and the robot's position relative to the
  agent, R_k − X_k, divided by `POSITION_SCALE_M`. An embedding layer (linear + ReLU) feeds
  a GRU; its last hidden vector h is the agent's state.
- **decoder**, one step: the robot's position one step ahead relative to the agent's current
  position, R_{t+1} − X_t (over `POSITION_SCALE_M`), and — on the first step only — the
  agent's last observed displacement d_{T−1} (over `DISPLACEMENT_SCALE_M`); on later steps
  zeros (zero-feed: the agent's own future positions are never fed back, only the robot's
  drive the decoder). The same embedding + GRU cell shape as the encoder, then a linear head
  of 5 numbers per agent.
- **output**: a bivariate Gaussian of the agent's next position. The mean is X_t + Δ, Δ the
  first two outputs × `DISPLACEMENT_SCALE_M`; σx, σy = `MIN_STD_M` + softplus(·) (m) and
  ρ = `MAX_CORRELATION` · tanh(·), so the covariance [[σx², ρσxσy], [ρσxσy, σy²]] is always
  positive definite. It is the distribution of the agent's position after the steps decoded
  so far (its spread grows with the horizon), trained with the Gaussian negative
  log-likelihood of the true positions (`gaussian_nll`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

#: Displacements are divided by this: one 0.2 s step at 1.5 m/s, the crowd's fastest walk.
DISPLACEMENT_SCALE_M = 0.3
#: Relative robot positions are divided by this: the distance at which agents react.
POSITION_SCALE_M = 4.0
#: Smallest predicted standard deviation: keeps the likelihood finite for a perfect fit.
MIN_STD_M = 0.01
#: |ρ| stays below this: the covariance's determinant stays well above rounding.
MAX_CORRELATION = 0.95
#: Encoder and decoder inputs per step: a displacement and a relative position.
INPUT_SIZE = 4
#: Outputs per step: Δx, Δy, σx, σy, ρ (before their transforms).
OUTPUT_SIZE = 5


@dataclass(frozen=True)
class GrnnHyperparameters:
    """The network's sizes (stored in the model file)."""

    hidden_size: int = 32
    """GRU hidden vector: the per-agent state the planner carries (plus 2 numbers). 32 costs
    half of 48 per decoder row and predicted as well (`docs/grnn.md`)."""
    embedding_size: int = 32
    """Width of the input embedding of encoder and decoder."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, int) and 1 <= value <= 1024):
                raise ValueError(f"{name} must be an integer in 1 … 1024, got {value!r}")

    def to_dict(self) -> dict[str, int]:
        """Plain values for the model file."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> GrnnHyperparameters:
        """From a model file's values.

        Raises:
            ValueError: unknown or missing keys, values out of range.
        """
        if not isinstance(values, dict) or set(values) != set(cls.__dataclass_fields__):
            raise ValueError(
                f"hyperparameters must be {sorted(cls.__dataclass_fields__)}, got {values!r}"
            )
        return cls(**values)


class GrnnNetwork(nn.Module):
    """Encoder GRU and decoder GRU cell sharing the hidden vector (module docstring)."""

    def __init__(self, hyperparameters: GrnnHyperparameters) -> None:
        super().__init__()
        self.hyperparameters = hyperparameters
        hidden, embedding = hyperparameters.hidden_size, hyperparameters.embedding_size
        self.encoder_embedding = nn.Linear(INPUT_SIZE, embedding)
        self.encoder = nn.GRU(embedding, hidden, batch_first=True)
        self.decoder_embedding = nn.Linear(INPUT_SIZE, embedding)
        self.decoder = nn.GRUCell(embedding, hidden)
        self.head = nn.Linear(hidden, OUTPUT_SIZE)

    def encode(self, inputs: torch.Tensor) -> torch.Tensor:
        """(M, T, 4) encoder inputs (`encoder_inputs`) → (M, H) hidden vectors."""
        embedded = torch.relu(self.encoder_embedding(inputs))
        _, hidden = self.encoder(embedded)
        return hidden[0]

    def decode_step(
        self, hidden: torch.Tensor, inputs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One decoder step for M rows: (M, H) hidden and (M, 4) inputs (`decoder_inputs`)
        → the new hidden (M, H) and the raw outputs (M, 5) (`gaussian_of`)."""
        # The layers' functions rather than their modules: the planner calls this once per
        # MCTS iteration on a few hundred rows, where module dispatch is a third of the cost.
        embedding, cell, head = self.decoder_embedding, self.decoder, self.head
        embedded = torch.relu(nn.functional.linear(inputs, embedding.weight, embedding.bias))
        new_hidden = torch.gru_cell(
            embedded, hidden, cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh
        )
        return new_hidden, nn.functional.linear(new_hidden, head.weight, head.bias)

    def rollout(
        self,
        agent_xy_m: torch.Tensor,
        robot_xy_m: torch.Tensor,
        robot_future_xy_m: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Encode and decode a whole horizon, as the planner does one step at a time.

        Args:
            agent_xy_m: (M, T, 2) the agents' observed positions, oldest first (m).
            robot_xy_m: (M, T, 2) the robot's at the same stamps (m).
            robot_future_xy_m: (M, K, 2) the robot's positions at the K steps after (m).

        Returns:
            The predicted means (M, K, 2) (m), standard deviations (M, K, 2) (m) and
            correlations (M, K), each step's mean the last one plus the step predicted.
        """
        agent_step = agent_displacements(agent_xy_m)
        hidden = self.encode(encoder_inputs(agent_step, robot_xy_m - agent_xy_m))
        position = agent_xy_m[:, -1]
        fed = agent_step[:, -1]
        means, stds, correlations = [], [], []
        for step in range(robot_future_xy_m.shape[1]):
            hidden, outputs = self.decode_step(
                hidden, decoder_inputs(robot_future_xy_m[:, step] - position, fed)
            )
            step_m, std_m, correlation = gaussian_of(outputs)
            position = position + step_m
            fed = torch.zeros_like(fed)
            means.append(position)
            stds.append(std_m)
            correlations.append(correlation)
        return torch.stack(means, 1), torch.stack(stds, 1), torch.stack(correlations, 1)


def agent_displacements(agent_xy_m: torch.Tensor) -> torch.Tensor:
    """(M, T, 2) displacements d_k = X_k − X_{k−1} of (M, T, 2) positions, d_0 = d_1 (T ≥ 2)."""
    steps = agent_xy_m[:, 1:] - agent_xy_m[:, :-1]
    return torch.cat([steps[:, :1], steps], dim=1)


def encoder_inputs(agent_step_m: torch.Tensor, robot_relative_m: torch.Tensor) -> torch.Tensor:
    """(M, T, 4) from the agent's displacements d_k (M, T, 2) and the robot's positions
    relative to the agent R_k − X_k (M, T, 2), both m (module docstring)."""
    return torch.cat(
        [agent_step_m / DISPLACEMENT_SCALE_M, robot_relative_m / POSITION_SCALE_M], dim=-1
    )


def decoder_inputs(robot_next_relative_m: torch.Tensor, fed_step_m: torch.Tensor) -> torch.Tensor:
    """(M, 4) from R_{t+1} − X_t (M, 2) and the displacement fed in (M, 2): the last observed
    one on the first step, zeros afterwards (m)."""
    return torch.cat(
        [robot_next_relative_m / POSITION_SCALE_M, fed_step_m / DISPLACEMENT_SCALE_M], dim=-1
    )


def decoder_inputs_array(
    robot_next_relative_m: npt.NDArray[np.floating[Any]], fed_step_m: npt.NDArray[np.floating[Any]]
) -> npt.NDArray[np.float32]:
    """`decoder_inputs` in numpy, float32 (M, 4): the planner's per-call path, where a torch
    operation costs several times a numpy one on arrays this small."""
    inputs = np.empty((robot_next_relative_m.shape[0], INPUT_SIZE), np.float32)
    inputs[:, :2] = robot_next_relative_m / POSITION_SCALE_M
    inputs[:, 2:] = fed_step_m / DISPLACEMENT_SCALE_M
    return inputs


def gaussian_of_array(
    outputs: npt.NDArray[np.floating[Any]],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """`gaussian_of` in numpy, float64 (the planner's per-call path)."""
    raw = np.asarray(outputs, np.float64)
    step_m = raw[..., :2] * DISPLACEMENT_SCALE_M
    std_m = MIN_STD_M + np.logaddexp(0.0, raw[..., 2:4])
    correlation = MAX_CORRELATION * np.tanh(raw[..., 4])
    return step_m, std_m, correlation


def gaussian_of(outputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw outputs (..., 5) → the mean's displacement Δ (..., 2) (m), the standard deviations
    σx, σy (..., 2) (m, ≥ `MIN_STD_M`) and the correlation ρ (...,) (|ρ| < 0.95)."""
    step_m = outputs[..., :2] * DISPLACEMENT_SCALE_M
    std_m = MIN_STD_M + nn.functional.softplus(outputs[..., 2:4])
    correlation = MAX_CORRELATION * torch.tanh(outputs[..., 4])
    return step_m, std_m, correlation


def gaussian_nll(
    error_m: torch.Tensor, std_m: torch.Tensor, correlation: torch.Tensor
) -> torch.Tensor:
    """Negative log-likelihood (...,) of the errors (true − mean, (..., 2), m) under
    bivariate Gaussians (σx, σy) (..., 2) and ρ (...,) (density per m²)."""
    z = error_m / std_m
    one_less = 1.0 - correlation**2
    quadratic = (z[..., 0] ** 2 - 2.0 * correlation * z[..., 0] * z[..., 1] + z[..., 1] ** 2) / (
        2.0 * one_less
    )
    return (
        math.log(2.0 * math.pi)
        + torch.log(std_m[..., 0])
        + torch.log(std_m[..., 1])
        + 0.5 * torch.log(one_less)
        + quadratic
    )
