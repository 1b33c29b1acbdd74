"""Response models: how agents move in reply to the robot, one planning step at a time (§3.3).

The MCTS planner (`planning.local.mcts`) treats a response model as a recurrent
encoder–decoder, the shape of the GRNN (a recurrent encoder–decoder after Becker et al.
2018, the paper's [Becker2018]):

- `encode` reads every agent's observed history (and the robot's) once per planning step and
  returns the root state, one row of S numbers per agent: for the GRNN the encoder's
  hidden vector, for the constant-velocity model the agent's velocity.
- `step` is the decoder run for one step, batched: B tree nodes × N agents in one call per
  MCTS iteration. It gets each node's per-agent state, the agents' positions at that node
  (B, N, 2) and the robot's position one step later (B, 2), and returns the states after the
  step and the predicted positions as a mean (B, N, 2) and a covariance (B, N, 2, 2). With
  `first` (the root's children, where the agents' positions are observed) the GRNN feeds the
  positions in; afterwards it feeds zeros (zero-feed, Zyner et al. 2018) and only the robot's
  positions drive it. The constant-velocity model ignores the robot and `first`.

States are numpy arrays (B, N, S): node, agent, state, of any floating type (the planner
keeps the type `encode` returns: a float32 model stays float32). The planner keeps one
(N, S) block per tree node and gathers those of the nodes it expands, so a model that runs
elsewhere (torch on a GPU) copies B × N × S numbers in and out per call (one call per
iteration). Means and covariances may be of any floating type too (the planner takes them
as float64).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from planning.local.base import AgentObservation
from swagbot_hw.config.mcts import MctsSettings

FloatArray = npt.NDArray[np.float64]
#: Model states (…, N, S), in the model's own floating precision.
StateArray = npt.NDArray[np.floating[Any]]


@dataclass(frozen=True)
class ResponseStep:
    """What one batched decoder step predicts.

    `states` (B, N, S) the model states after the step; `mean_xy_m` (B, N, 2) the agents'
    predicted positions in `local` (m); `covariance_m2` (B, N, 2, 2) their covariance (m²),
    whose √det is the uncertainty U of the cost (the area of the 1σ ellipse over π).
    """

    states: StateArray
    mean_xy_m: FloatArray
    covariance_m2: FloatArray


class ResponseModel(Protocol):
    """An agent-response model the MCTS planner simulates with (see the module docstring)."""

    name: str
    """Short name, part of the planner's name (`mcts_cv`, `mcts_grnn`)."""
    step_s: float
    """The step the model predicts over (a GRNN is trained for one step length)."""

    def encode(
        self, agents: Sequence[AgentObservation], robot_history_xy_m: FloatArray
    ) -> StateArray:
        """The root state (N, S) of the N agents, in their order.

        Args:
            agents: histories at `step_s` spacing, oldest first, the newest now; lengths
                may differ between agents.
            robot_history_xy_m: (T, 2) the robot's positions at the same stamps as the
                longest agent history, oldest first, the last now.
        """
        ...

    def step(
        self,
        states: StateArray,
        agent_xy_m: FloatArray,
        robot_next_xy_m: FloatArray,
        first: bool,
    ) -> ResponseStep:
        """One step for a batch of B nodes.

        Args:
            states: (B, N, S) each node's per-agent state.
            agent_xy_m: (B, N, 2) the agents' positions at each node (m).
            robot_next_xy_m: (B, 2) the robot's position one step after each node (m).
            first: the nodes are the root (the agents' positions are observed ones).
        """
        ...


def least_squares_velocity(
    history_xy_m: FloatArray, window_steps: int, step_s: float
) -> FloatArray:
    """Velocity (2,) (m/s) of the straight line fitted to the last `window_steps` + 1 rows of
    a (T, 2) history at `step_s` spacing; zero with a single row.

    A fit over several steps rather than the last difference: the tracker's positions jitter
    by a few centimetres, and one 0.2 s difference turns 5 cm into 0.25 m/s.
    """
    tail = history_xy_m[-(window_steps + 1) :]
    count = tail.shape[0]
    if count < 2:
        return np.zeros(2)
    t = (np.arange(count, dtype=np.float64) - (count - 1) / 2.0) * step_s
    centred = tail - tail.mean(axis=0)
    return np.asarray(t @ centred / (t @ t), np.float64)


class ConstantVelocityModel:
    """Every agent keeps the velocity fitted to its history, whatever the robot does (the
    paper's MCTS-CV, [Eiffert2020a]).

    State per agent: (vx, vy, k), the velocity (m/s) and the steps predicted so far. The mean
    moves by v·step_s each step from the positions it is given. The covariance is isotropic,
    σ²(k) · I with σ²(k) = σ0² + (q·k·step_s)²: the root's tracking noise σ0 plus the position
    error of a velocity that is wrong by q (m/s, one standard deviation), which grows
    linearly with the time predicted. U = √det = σ²(k) grows from σ0² at the root to
    σ0² + (q·T)² at horizon T (0.82 m² at 3 s with the defaults, a 1σ radius of 0.9 m: under
    the influence distance, as the paper observes of the GRNN up to 3 s).

    Args:
        step_s: the planning step (s).
        initial_std_m: σ0 (m).
        velocity_std_mps: q (m/s).
        velocity_window_steps: history steps the velocity is fitted over.

    Raises:
        ValueError: a step ≤ 0, a negative deviation, a window < 1.
    """

    name = "cv"

    def __init__(
        self,
        step_s: float,
        initial_std_m: float = 0.1,
        velocity_std_mps: float = 0.3,
        velocity_window_steps: int = 4,
    ) -> None:
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"step_s must be > 0, got {step_s}")
        if not (initial_std_m >= 0.0 and velocity_std_mps >= 0.0):
            raise ValueError("standard deviations must be ≥ 0")
        if velocity_window_steps < 1:
            raise ValueError(f"velocity_window_steps must be ≥ 1, got {velocity_window_steps}")
        self.step_s = float(step_s)
        self.initial_std_m = float(initial_std_m)
        self.velocity_std_mps = float(velocity_std_mps)
        self.velocity_window_steps = int(velocity_window_steps)

    @classmethod
    def from_settings(cls, settings: MctsSettings, step_s: float) -> ConstantVelocityModel:
        """The model with the `cv_*` settings of `settings`, stepping `step_s`."""
        return cls(
            step_s,
            initial_std_m=settings.cv_initial_std_m,
            velocity_std_mps=settings.cv_velocity_std_mps,
            velocity_window_steps=settings.cv_velocity_window_steps,
        )

    def variance_m2(self, steps: npt.ArrayLike) -> FloatArray:
        """σ²(k) (m²) after `steps` predicted steps, element-wise."""
        elapsed_s = np.asarray(steps, np.float64) * self.step_s
        return np.asarray(
            self.initial_std_m**2 + (self.velocity_std_mps * elapsed_s) ** 2, np.float64
        )

    def encode(
        self, agents: Sequence[AgentObservation], robot_history_xy_m: FloatArray
    ) -> FloatArray:
        """(N, 3): each agent's fitted velocity and k = 0; the robot's history is unused."""
        states = np.zeros((len(agents), 3))
        for row, agent in enumerate(agents):
            states[row, :2] = least_squares_velocity(
                agent.history_xy_m, self.velocity_window_steps, self.step_s
            )
        return states

    def step(
        self,
        states: StateArray,
        agent_xy_m: FloatArray,
        robot_next_xy_m: FloatArray,
        first: bool,
    ) -> ResponseStep:
        """Move every agent by v·step_s and count the step (see the class docstring)."""
        velocity = states[..., :2]
        steps = states[..., 2] + 1.0
        mean = agent_xy_m + velocity * self.step_s
        variance = self.variance_m2(steps)
        covariance = np.zeros((*variance.shape, 2, 2))
        covariance[..., 0, 0] = variance
        covariance[..., 1, 1] = variance
        new_states = np.concatenate([velocity, steps[..., None]], axis=-1)
        return ResponseStep(new_states, mean, covariance)


def uncertainty_m2(covariance_m2: FloatArray) -> FloatArray:
    """U = √det(cov) (m²) of (..., 2, 2) covariances, element-wise (0 for a degenerate or
    slightly indefinite one)."""
    det = (
        covariance_m2[..., 0, 0] * covariance_m2[..., 1, 1]
        - covariance_m2[..., 0, 1] * covariance_m2[..., 1, 0]
    )
    return np.asarray(np.sqrt(np.maximum(det, 0.0)), np.float64)
