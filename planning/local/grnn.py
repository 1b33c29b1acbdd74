"""The GRNN response model of MCTS-GRNN (§3.3): a learnt model of how agents respond to the
robot, behind the batched `planning.local.response.ResponseModel` protocol.

The network and its inputs are `planning.local.grnn_network`'s (read its docstring);
training is `swagbot train grnn` (`swagbot_hw/train/grnn.py`, `docs/grnn.md`). Here:

- `GrnnModel.encode` reads every agent's last `observed_steps` positions and the robot's at
  the same stamps in one batched GRU call; the state of an agent is the encoder's hidden
  vector followed by the agent's last observed displacement (S = hidden + 2 numbers,
  float32), which the first decoder step feeds in.
- `GrnnModel.step` runs the decoder one step for all B × N rows in one call under
  `torch.inference_mode()`: with `first` the stored displacement is fed, afterwards zeros.
  Relative positions are formed in float64 before the network's float32, so a local frame
  far from its origin loses no precision.
- Histories shorter than `observed_steps` are extended backwards at constant velocity (their
  first step repeated; one position: standing), the robot's the same way.
- `GrnnModel.load` reads a model file (`torch.save` of a plain dict, `torch.load(...,
  weights_only=True)`: no code is unpickled) and checks it; `grnn_from_settings` loads the
  one `planning.local.grnn` names, the shipped `models/grnn.pt` by default.

`torch.set_num_threads` is process-wide: the model sets it from `torch_threads_count` when
it is built, for every torch user of the process (one thread by default: the decoder's
matrices are too small to split, and the controller's other threads need the cores).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import torch

from planning.local.base import AgentObservation
from planning.local.grnn_network import (
    GrnnHyperparameters,
    GrnnNetwork,
    decoder_inputs_array,
    encoder_inputs,
    gaussian_of_array,
)
from planning.local.response import ResponseStep
from swagbot_hw.config.errors import format_value
from swagbot_hw.config.planning import LocalPlannerSettings
from swagbot_hw.errors import ConfigError, ConfigProblem, SwagbotError

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]

#: The model shipped with the package (`docs/grnn.md` gives the command that made it).
SHIPPED_MODEL_FILE: Final = Path(__file__).resolve().parent / "models" / "grnn.pt"
#: `format` of a model file, and the version this code reads.
MODEL_FORMAT: Final = "swagbot-grnn"
MODEL_VERSION: Final = 1
_REQUIRED_KEYS: Final = (
    "format",
    "version",
    "state_dict",
    "hyperparameters",
    "step_s",
    "observed_steps",
    "horizon_steps",
    "training",
)


class GrnnModelError(SwagbotError):
    """A GRNN model file cannot be used; the message names the file and what is wrong."""


def padded_history(history_xy_m: FloatArray, steps: int) -> FloatArray:
    """The last `steps` rows of a (T, 2) history, oldest first; a shorter one is extended
    backwards at the velocity of its first step (one row: standing still)."""
    history = np.asarray(history_xy_m, np.float64).reshape(-1, 2)[-steps:]
    missing = steps - history.shape[0]
    if missing <= 0:
        return history
    first_step = history[1] - history[0] if history.shape[0] > 1 else np.zeros(2)
    back = np.arange(missing, 0, -1, dtype=np.float64)[:, None]
    return np.concatenate([history[0] - back * first_step, history])


def model_payload(
    network: GrnnNetwork,
    step_s: float,
    observed_steps: int,
    horizon_steps: int,
    training: Mapping[str, Any],
) -> dict[str, Any]:
    """The plain dict a model file holds (what `torch.save` writes and `GrnnModel.load`
    reads): tensors, numbers, strings, lists and dicts only."""
    return {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "state_dict": {k: v.detach().clone() for k, v in network.state_dict().items()},
        "hyperparameters": network.hyperparameters.to_dict(),
        "step_s": float(step_s),
        "observed_steps": int(observed_steps),
        "horizon_steps": int(horizon_steps),
        "training": dict(training),
    }


class GrnnModel:
    """The GRNN as a `ResponseModel` (module docstring).

    Args:
        network: the trained network (put in eval mode; not trained further here).
        step_s: the step it was trained for (s).
        observed_steps: the history length it was trained on (T).
        metadata: the model file's `training` record (command, seed, figures), if any.
        torch_threads_count: sets `torch.set_num_threads` (process-wide); None leaves it.

    Raises:
        ValueError: a step ≤ 0, fewer than 2 observed steps, threads < 1.
    """

    name = "grnn"

    def __init__(
        self,
        network: GrnnNetwork,
        step_s: float,
        observed_steps: int,
        metadata: Mapping[str, Any] | None = None,
        torch_threads_count: int | None = 1,
    ) -> None:
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"step_s must be > 0, got {step_s}")
        if observed_steps < 2:
            raise ValueError(f"observed_steps must be ≥ 2, got {observed_steps}")
        if torch_threads_count is not None:
            if torch_threads_count < 1:
                raise ValueError(f"torch_threads_count must be ≥ 1, got {torch_threads_count}")
            torch.set_num_threads(torch_threads_count)
        self.network = network.eval()
        self.step_s = float(step_s)
        self.observed_steps = int(observed_steps)
        self.hidden_size = network.hyperparameters.hidden_size
        self.state_size = self.hidden_size + 2
        self.metadata: dict[str, Any] = dict(metadata or {})

    # --- the ResponseModel protocol ------------------------------------------------------------

    def encode(
        self, agents: Sequence[AgentObservation], robot_history_xy_m: FloatArray
    ) -> Float32Array:
        """The root states (N, hidden + 2), float32: each agent's encoder hidden vector and
        its last observed displacement (m).

        Raises:
            ValueError: a robot history without a row or not finite.
        """
        robot = np.asarray(robot_history_xy_m, np.float64).reshape(-1, 2)
        if robot.shape[0] == 0 or not np.all(np.isfinite(robot)):
            raise ValueError("the robot history must be finite and non-empty")
        if not agents:
            return np.zeros((0, self.state_size), np.float32)
        steps = self.observed_steps
        agent_xy = np.stack([padded_history(a.history_xy_m, steps) for a in agents])
        agent_step = np.empty_like(agent_xy)
        agent_step[:, 1:] = np.diff(agent_xy, axis=1)
        agent_step[:, 0] = agent_step[:, 1]
        robot_relative = padded_history(robot, steps)[None, :, :] - agent_xy
        with torch.inference_mode():
            hidden = self.network.encode(
                encoder_inputs(
                    torch.from_numpy(agent_step.astype(np.float32)),
                    torch.from_numpy(robot_relative.astype(np.float32)),
                )
            ).numpy()
        return np.concatenate([hidden, agent_step[:, -1].astype(np.float32)], axis=1)

    def step(
        self,
        states: npt.NDArray[np.floating[Any]],
        agent_xy_m: FloatArray,
        robot_next_xy_m: FloatArray,
        first: bool,
    ) -> ResponseStep:
        """One decoder step for (B, N) rows in one batched call (module docstring): the
        states after it (float32), the predicted means (B, N, 2) and covariances
        (B, N, 2, 2) (float64)."""
        batch, agents, size = states.shape
        hidden_size = self.hidden_size
        rows = batch * agents
        hidden = np.ascontiguousarray(states[..., :hidden_size], np.float32).reshape(rows, -1)
        relative = (np.asarray(robot_next_xy_m, np.float64)[:, None, :] - agent_xy_m).reshape(
            rows, 2
        )
        fed = states[..., hidden_size:].reshape(rows, 2) if first else np.zeros((rows, 2))
        inputs = decoder_inputs_array(relative, fed)
        with torch.inference_mode():
            new_hidden, outputs = self.network.decode_step(
                torch.from_numpy(hidden), torch.from_numpy(inputs)
            )
        step_m, std_m, correlation = gaussian_of_array(outputs.numpy().reshape(batch, agents, -1))
        mean = agent_xy_m + step_m
        covariance = np.empty((batch, agents, 2, 2))
        covariance[..., 0, 0] = std_m[..., 0] ** 2
        covariance[..., 1, 1] = std_m[..., 1] ** 2
        covariance[..., 0, 1] = covariance[..., 1, 0] = correlation * std_m[..., 0] * std_m[..., 1]
        new_states = np.empty((batch, agents, size), np.float32)
        new_states[..., :hidden_size] = new_hidden.numpy().reshape(batch, agents, hidden_size)
        new_states[..., hidden_size:] = states[..., hidden_size:]
        return ResponseStep(new_states, mean, covariance)

    # --- model files ---------------------------------------------------------------------------

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        step_s: float | None = None,
        observed_steps: int | None = None,
        torch_threads_count: int | None = 1,
    ) -> GrnnModel:
        """The model in a file written by `swagbot train grnn`.

        Args:
            path: the model file.
            step_s: the planning step the model must have been trained for (s); None: any.
            observed_steps: the history length it must have been trained on; None: any.
            torch_threads_count: as the constructor's.

        Raises:
            GrnnModelError: the file is missing, unreadable, not a GRNN model file, holds
                tensors of the wrong shape or non-finite ones, or was trained for another
                step or history length; the message names the file.
        """
        path = Path(path)

        def bad(reason: str) -> GrnnModelError:
            return GrnnModelError(f"GRNN model file {str(path)!r}: {reason}")

        if not path.is_file():
            raise bad("no such file")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch raises many kinds for a broken or foreign file
            raise bad(f"unreadable ({type(error).__name__}: {_first_line(error)})") from error
        if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
            raise bad(f"not a GRNN model file (no format {MODEL_FORMAT!r})")
        if payload.get("version") != MODEL_VERSION:
            raise bad(f"version {payload.get('version')!r}, this code reads {MODEL_VERSION}")
        missing = [key for key in _REQUIRED_KEYS if key not in payload]
        if missing:
            raise bad(f"missing {', '.join(missing)}")
        try:
            hyperparameters = GrnnHyperparameters.from_dict(payload["hyperparameters"])
        except (TypeError, ValueError) as error:
            raise bad(f"bad hyperparameters: {error}") from error
        file_step_s = payload["step_s"]
        if not (isinstance(file_step_s, float) and math.isfinite(file_step_s) and file_step_s > 0):
            raise bad(f"bad step_s {file_step_s!r}")
        if step_s is not None and not math.isclose(file_step_s, step_s, rel_tol=1e-9):
            raise bad(f"trained for a {file_step_s:g} s step, the planner steps {step_s:g} s")
        file_steps = payload["observed_steps"]
        if not (isinstance(file_steps, int) and file_steps >= 2):
            raise bad(f"bad observed_steps {file_steps!r}")
        if observed_steps is not None and file_steps != observed_steps:
            raise bad(
                f"trained on {file_steps} observed steps, the planner observes {observed_steps}"
            )
        state_dict = payload["state_dict"]
        if not isinstance(state_dict, dict) or not all(
            isinstance(v, torch.Tensor) for v in state_dict.values()
        ):
            raise bad("state_dict is not a dict of tensors")
        for key, tensor in state_dict.items():
            if not torch.all(torch.isfinite(tensor)):
                raise bad(f"non-finite weights in {key}")
        network = GrnnNetwork(hyperparameters)
        expected = network.state_dict()
        if set(state_dict) != set(expected):
            raise bad(
                f"weights {sorted(set(state_dict) ^ set(expected))} missing or unexpected "
                f"for {hyperparameters}"
            )
        for key, tensor in state_dict.items():
            if tuple(tensor.shape) != tuple(expected[key].shape):
                raise bad(
                    f"{key} has shape {tuple(tensor.shape)}, {hyperparameters} needs "
                    f"{tuple(expected[key].shape)}"
                )
        network.load_state_dict(state_dict)
        training = payload["training"]
        return cls(
            network,
            file_step_s,
            file_steps,
            training if isinstance(training, dict) else {},
            torch_threads_count,
        )


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else "no detail"


def grnn_from_settings(local: LocalPlannerSettings) -> GrnnModel:
    """The model `planning.local.grnn` names (the shipped one when `model_file` is empty),
    checked against the planner's step and history length.

    Raises:
        ConfigError: naming `planning.local.grnn.model_file` and its value, when the file
            cannot be used (`GrnnModel.load`).
    """
    settings = local.grnn
    path = Path(settings.model_file) if settings.model_file else SHIPPED_MODEL_FILE
    try:
        return GrnnModel.load(
            path,
            step_s=local.step_s,
            observed_steps=local.observed_steps,
            torch_threads_count=settings.torch_threads_count,
        )
    except GrnnModelError as error:
        raise ConfigError(
            [
                ConfigProblem(
                    "planning.local.grnn.model_file",
                    format_value(settings.model_file),
                    str(error),
                    "a model file written by `swagbot train grnn` (empty: the shipped model)",
                )
            ]
        ) from error
