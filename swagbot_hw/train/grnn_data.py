"""Training data of the GRNN: robot–crowd interactions, as tracks and as training windows.

**Simulated episodes** (`simulate_episode`): the ORCA crowd of `swagbot_hw/sim/crowd.py` in a
square field, stepped at the world step (0.1 s, as the simulator's), seeing the robot and
leaving all the avoidance to themselves (`Crowd.step(..., robot_visible=True)`). The robot
does not avoid them; `RobotDriver` drives it through a random sequence of segments:

- *goal*: a straight run to a random point of the field at 0.3–1.2 m/s;
- *pass*: at an agent, aiming 0–2.5 m to one side of where it will be, at 0.5–1.2 m/s, for
  3–8 s (the close passes the planner's decisions are about);
- *stop*: brake to a stop and stand for 1–4 s, then the next segment sets off again;
- *turn*: swing 60–180° to one side at 0.3–0.9 m/s for 2–5 s.

It accelerates at 0.5 m/s², brakes at 1 m/s² and turns at up to 60°/s. Positions are kept
every `sample_step_s` (0.2 s, the planning step) after a warm-up.

**Recorded tracks** go through the same windowing: `Tracks` holds the robot's positions
(T, 2) and the agents' (T, N, 2), NaN where an agent was not tracked, at one step;
`load_tracks_npz` reads them from an `.npz` file with the arrays `robot_xy_m`, `agent_xy_m`
and the scalar `step_s`.

**Windows** (`windows_from_tracks`): every agent at every stamp t with `observed_steps`
positions up to t and `horizon_steps` after it, all finite, whose centre comes within
`near_distance_m` of the robot's in the window; positions are kept relative to the agent's
position at t (translation invariance), with the smallest robot–agent distance over the
horizon (the *reacting* agents are those that come within ORCA's reach of the robot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from swagbot_hw.sim.crowd import Crowd, FieldBounds, RobotBody

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class EpisodeSettings:
    """One simulated episode's world (defaults: what the shipped model was trained on)."""

    field_size_m: float = 16.0
    """Side of the square field the agents walk in and the robot drives in."""
    min_agents_count: int = 4
    max_agents_count: int = 12
    duration_s: float = 40.0
    """Recorded time, after the warm-up."""
    warmup_s: float = 1.0
    """Simulated before recording: the agents start at rest."""
    world_step_s: float = 0.1
    sample_step_s: float = 0.2
    robot_radius_m: float = 1.5
    max_robot_speed_mps: float = 1.2
    robot_acceleration_mps2: float = 0.5
    robot_deceleration_mps2: float = 1.0
    robot_turn_rate_degps: float = 60.0

    def __post_init__(self) -> None:
        ratio = self.sample_step_s / self.world_step_s
        if not (self.world_step_s > 0.0 and abs(ratio - round(ratio)) < 1e-9 and ratio >= 1):
            raise ValueError("sample_step_s must be a whole number of world steps")
        if not 1 <= self.min_agents_count <= self.max_agents_count:
            raise ValueError("need 1 ≤ min_agents_count ≤ max_agents_count")
        if not (self.duration_s > 0.0 and self.warmup_s >= 0.0 and self.field_size_m > 0.0):
            raise ValueError("duration_s and field_size_m must be > 0, warmup_s ≥ 0")


@dataclass(frozen=True)
class Tracks:
    """Positions at one step: the robot's (T, 2) and the agents' (T, N, 2), NaN where an
    agent was not tracked (recorded tracks; simulated ones are complete)."""

    robot_xy_m: FloatArray
    agent_xy_m: FloatArray
    step_s: float

    def __post_init__(self) -> None:
        robot = np.asarray(self.robot_xy_m, np.float64)
        agents = np.asarray(self.agent_xy_m, np.float64)
        if robot.ndim != 2 or robot.shape[1] != 2:
            raise ValueError(f"robot_xy_m must be (T, 2), got {robot.shape}")
        if agents.ndim != 3 or agents.shape[0] != robot.shape[0] or agents.shape[2] != 2:
            raise ValueError(f"agent_xy_m must be (T, N, 2) with T = {robot.shape[0]}")
        if not np.all(np.isfinite(robot)):
            raise ValueError("robot_xy_m must be finite")
        if not (math.isfinite(self.step_s) and self.step_s > 0.0):
            raise ValueError(f"step_s must be > 0, got {self.step_s}")
        object.__setattr__(self, "robot_xy_m", robot)
        object.__setattr__(self, "agent_xy_m", agents)


def load_tracks_npz(path: str | Path) -> Tracks:
    """Recorded tracks from an `.npz` file: `robot_xy_m` (T, 2), `agent_xy_m` (T, N, 2) with
    NaN where not tracked, `step_s` (module docstring).

    Raises:
        ValueError: a missing array or bad shapes, naming the file.
    """
    with np.load(Path(path)) as data:
        try:
            return Tracks(data["robot_xy_m"], data["agent_xy_m"], float(data["step_s"]))
        except (KeyError, ValueError) as error:
            raise ValueError(f"{path}: not a tracks file ({error})") from error


class RobotDriver:
    """The robot's random segments (module docstring) and its kinematics: a unicycle with
    speed and turn-rate limits, one `advance` per world step."""

    def __init__(
        self, settings: EpisodeSettings, rng: np.random.Generator, start_xy_m: FloatArray
    ) -> None:
        self.settings = settings
        self.rng = rng
        self.xy_m = np.array(start_xy_m, np.float64)
        self.heading_rad = float(rng.uniform(-math.pi, math.pi))
        self.speed_mps = 0.0
        self._kind = ""
        self._left_s = 0.0
        self._target_xy_m = self.xy_m.copy()
        self._target_speed_mps = 0.0
        self._agent = 0
        self._offset_m = 0.0

    @property
    def velocity_mps(self) -> FloatArray:
        """The robot's velocity (m/s)."""
        return self.speed_mps * np.array([math.cos(self.heading_rad), math.sin(self.heading_rad)])

    def _next_segment(self, agents_xy_m: FloatArray) -> None:
        rng, settings = self.rng, self.settings
        size = settings.field_size_m
        kind = str(rng.choice(["goal", "pass", "stop", "turn"], p=[0.3, 0.4, 0.15, 0.15]))
        top = settings.max_robot_speed_mps
        if kind == "goal":
            self._target_xy_m = rng.uniform(1.0, size - 1.0, 2)
            self._target_speed_mps = float(rng.uniform(0.3, top))
            self._left_s = 25.0
        elif kind == "pass" and agents_xy_m.shape[0]:
            distance = np.hypot(*(agents_xy_m - self.xy_m).T)
            nearest = np.argsort(distance)[: min(3, distance.size)]
            self._agent = int(rng.choice(nearest))
            self._offset_m = float(rng.uniform(-2.5, 2.5))
            self._target_speed_mps = float(rng.uniform(0.5, top))
            self._left_s = float(rng.uniform(3.0, 8.0))
        elif kind == "turn":
            turn = float(rng.uniform(math.radians(60.0), math.pi)) * float(rng.choice([-1, 1]))
            heading = self.heading_rad + turn
            self._target_xy_m = self.xy_m + 6.0 * np.array([math.cos(heading), math.sin(heading)])
            self._target_speed_mps = float(rng.uniform(0.3, 0.9))
            self._left_s = float(rng.uniform(2.0, 5.0))
        else:
            kind = "stop"
            self._target_speed_mps = 0.0
            self._left_s = float(rng.uniform(1.0, 4.0))
        self._kind = kind

    def advance(
        self, dt_s: float, agents_xy_m: FloatArray, agents_velocity_mps: FloatArray
    ) -> None:
        """Move one world step, picking the next segment when the current one is over."""
        settings = self.settings
        self._left_s -= dt_s
        if self._left_s <= 0.0 or (
            self._kind in ("goal", "turn") and np.hypot(*(self._target_xy_m - self.xy_m)) < 1.0
        ):
            self._next_segment(agents_xy_m)
        target_speed = self._target_speed_mps
        if self._kind == "pass" and self._agent < agents_xy_m.shape[0]:
            agent_xy = agents_xy_m[self._agent]
            agent_velocity = agents_velocity_mps[self._agent]
            distance = float(np.hypot(*(agent_xy - self.xy_m)))
            lead_s = min(distance / max(target_speed, 0.3), 4.0)
            ahead = agent_xy + lead_s * agent_velocity
            across = ahead - self.xy_m
            norm = float(np.hypot(*across))
            side = np.array([-across[1], across[0]]) / norm if norm > 1e-6 else np.zeros(2)
            self._target_xy_m = ahead + self._offset_m * side
        if self._kind != "stop":
            to_target = self._target_xy_m - self.xy_m
            wanted = math.atan2(to_target[1], to_target[0])
            turn = (wanted - self.heading_rad + math.pi) % (2.0 * math.pi) - math.pi
            limit = math.radians(settings.robot_turn_rate_degps) * dt_s
            self.heading_rad += max(-limit, min(limit, turn))
            if self._kind == "goal":
                remaining = float(np.hypot(*to_target))
                brake = math.sqrt(2.0 * settings.robot_deceleration_mps2 * remaining)
                target_speed = min(target_speed, brake)
        if target_speed > self.speed_mps:
            self.speed_mps = min(
                target_speed, self.speed_mps + settings.robot_acceleration_mps2 * dt_s
            )
        else:
            self.speed_mps = max(
                target_speed, self.speed_mps - settings.robot_deceleration_mps2 * dt_s
            )
        self.xy_m = self.xy_m + self.velocity_mps * dt_s


def simulate_episode(rng: np.random.Generator, settings: EpisodeSettings) -> Tracks:
    """One episode (module docstring): the robot and the crowd at `sample_step_s`."""
    size = settings.field_size_m
    bounds = FieldBounds(0.0, 0.0, size, size)
    count = int(rng.integers(settings.min_agents_count, settings.max_agents_count + 1))
    crowd = Crowd(bounds, rng, count=count)
    start = bounds.sample_m(rng, 1)[0]
    clear_m = settings.robot_radius_m + 0.5 + 0.5
    for _ in range(200):
        if np.hypot(*(crowd.positions_m - start).T).min() > clear_m:
            break
        start = bounds.sample_m(rng, 1)[0]
    driver = RobotDriver(settings, rng, start)
    substeps = round(settings.sample_step_s / settings.world_step_s)
    warmup = round(settings.warmup_s / settings.world_step_s)
    samples = round(settings.duration_s / settings.sample_step_s)
    robot_xy = np.empty((samples, 2))
    agent_xy = np.empty((samples, count, 2))
    recorded = 0
    step = 0
    while recorded < samples:
        if step >= warmup and (step - warmup) % substeps == 0:
            robot_xy[recorded] = driver.xy_m
            agent_xy[recorded] = crowd.positions_m
            recorded += 1
        body = RobotBody(driver.xy_m.copy(), driver.velocity_mps, settings.robot_radius_m)
        crowd.step(settings.world_step_s, body, robot_visible=True)
        driver.advance(settings.world_step_s, crowd.positions_m, crowd.velocities_mps)
        step += 1
    return Tracks(robot_xy, agent_xy, settings.sample_step_s)


@dataclass(frozen=True)
class Windows:
    """Training windows (module docstring): M rows of `observed_steps` + `horizon_steps`
    positions, relative to the agent's position at the last observed step (index
    `observed_steps` − 1).

    `agent_xy_m`, `robot_xy_m` (M, O + H, 2) float32; `episode` (M,) the episode or track
    file each came from; `min_distance_m` (M,) the smallest robot–agent centre distance over
    the horizon.
    """

    agent_xy_m: Float32Array
    robot_xy_m: Float32Array
    episode: IntArray
    min_distance_m: Float32Array
    observed_steps: int
    horizon_steps: int
    step_s: float

    def __len__(self) -> int:
        return int(self.episode.shape[0])

    def subset(self, rows: npt.NDArray[np.bool_] | IntArray) -> Windows:
        """The chosen rows (a mask or indices)."""
        return Windows(
            self.agent_xy_m[rows],
            self.robot_xy_m[rows],
            self.episode[rows],
            self.min_distance_m[rows],
            self.observed_steps,
            self.horizon_steps,
            self.step_s,
        )


def windows_from_tracks(
    tracks: Tracks,
    observed_steps: int,
    horizon_steps: int,
    near_distance_m: float,
    episode: int = 0,
) -> Windows:
    """Every complete window of every agent that comes within `near_distance_m` of the
    robot (module docstring)."""
    length = observed_steps + horizon_steps
    steps = tracks.robot_xy_m.shape[0]
    agents = tracks.agent_xy_m.shape[1]
    if steps < length or agents == 0:
        return empty_windows(observed_steps, horizon_steps, tracks.step_s)
    view = np.lib.stride_tricks.sliding_window_view
    robot = view(tracks.robot_xy_m, length, axis=0).transpose(0, 2, 1)  # (W, L, 2)
    agent_rows, robot_rows, distances = [], [], []
    for index in range(agents):
        agent = view(tracks.agent_xy_m[:, index], length, axis=0).transpose(0, 2, 1)
        complete = np.all(np.isfinite(agent), axis=(1, 2))
        distance = np.hypot(*(agent - robot).transpose(2, 0, 1))  # (W, L)
        near = complete & (
            np.where(np.isfinite(distance), distance, np.inf).min(axis=1) <= near_distance_m
        )
        if not near.any():
            continue
        origin = agent[near, observed_steps - 1 : observed_steps, :]
        agent_rows.append(agent[near] - origin)
        robot_rows.append(robot[near] - origin)
        distances.append(distance[near, observed_steps:].min(axis=1))
    if not agent_rows:
        return empty_windows(observed_steps, horizon_steps, tracks.step_s)
    agent_xy = np.concatenate(agent_rows).astype(np.float32)
    return Windows(
        agent_xy,
        np.concatenate(robot_rows).astype(np.float32),
        np.full(agent_xy.shape[0], episode, np.intp),
        np.concatenate(distances).astype(np.float32),
        observed_steps,
        horizon_steps,
        tracks.step_s,
    )


def empty_windows(observed_steps: int, horizon_steps: int, step_s: float) -> Windows:
    """No windows."""
    length = observed_steps + horizon_steps
    return Windows(
        np.zeros((0, length, 2), np.float32),
        np.zeros((0, length, 2), np.float32),
        np.zeros(0, np.intp),
        np.zeros(0, np.float32),
        observed_steps,
        horizon_steps,
        step_s,
    )


def concatenate_windows(parts: Sequence[Windows]) -> Windows:
    """The windows of several episodes in one (they must share their lengths and step).

    Raises:
        ValueError: no parts, or parts of different lengths or steps.
    """
    if not parts:
        raise ValueError("no windows to concatenate")
    first = parts[0]
    for part in parts:
        if (part.observed_steps, part.horizon_steps, part.step_s) != (
            first.observed_steps,
            first.horizon_steps,
            first.step_s,
        ):
            raise ValueError("windows of different lengths or steps")
    return Windows(
        np.concatenate([p.agent_xy_m for p in parts]),
        np.concatenate([p.robot_xy_m for p in parts]),
        np.concatenate([p.episode for p in parts]),
        np.concatenate([p.min_distance_m for p in parts]),
        first.observed_steps,
        first.horizon_steps,
        first.step_s,
    )


def simulated_windows(
    seed: int,
    episodes: Sequence[int],
    settings: EpisodeSettings,
    observed_steps: int,
    horizon_steps: int,
    near_distance_m: float,
) -> Windows:
    """The windows of the simulated episodes numbered `episodes` of `seed`: episode k runs
    on `np.random.default_rng([seed, k])`, so each is the same whichever others are made."""
    parts = [
        windows_from_tracks(
            simulate_episode(np.random.default_rng([seed, k]), settings),
            observed_steps,
            horizon_steps,
            near_distance_m,
            episode=k,
        )
        for k in episodes
    ]
    return concatenate_windows(parts)
