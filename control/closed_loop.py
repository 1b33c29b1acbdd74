"""A closed loop without the bench: tracker → swerve → module dynamics → slip → pose.

The same chain the bench runs across its wire protocols, compressed into one process and a
fixed step, for tracker tests, tuning sweeps and `benchmarks/trackers.py`:

- each tick the tracker sees the true pose (plus optional noise), stamped in simulated time;
- its twist goes through `SwerveDrive.setpoints` with the modules' present angles;
- each module follows its setpoint with first-order steering (time constant and rate limit)
  and first-order wheel speed, as the bench's CAN wheel-module emulator does;
- the modules' state gives the kinematic twist (swerve odometry) and `apply_slip` the body's
  actual one, integrated exactly over the tick.

What it does not model: the command gate's acceleration limits, CAN latency, sensor noise
beyond the pose noise, terrain.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from control.swerve import SwerveDrive
from control.tracker import PathGeometry, Tracker, TrackerStatus
from control.vehicle_model import NO_SLIP, SlipParameters, apply_slip, integrate_pose
from swagbot_hw.messages import Path, Pose

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ModuleDynamics:
    """First-order wheel-module response (defaults match the bench's CAN emulator)."""

    steer_time_constant_s: float = 0.08
    steer_rate_limit_radps: float = 3.0
    speed_time_constant_s: float = 0.15

    def step(
        self,
        angles_rad: FloatArray,
        speeds_mps: FloatArray,
        target_angles_rad: FloatArray,
        target_speeds_mps: FloatArray,
        dt_s: float,
    ) -> tuple[FloatArray, FloatArray]:
        """Module angles and speeds after `dt_s` towards their targets."""
        gain = 1.0 - math.exp(-dt_s / self.steer_time_constant_s)
        limit = self.steer_rate_limit_radps * dt_s
        angles = angles_rad + np.clip((target_angles_rad - angles_rad) * gain, -limit, limit)
        speed_gain = 1.0 - math.exp(-dt_s / self.speed_time_constant_s)
        speeds = speeds_mps + (target_speeds_mps - speeds_mps) * speed_gain
        return angles, speeds


def body_twist(
    swerve: SwerveDrive,
    angles_rad: FloatArray,
    speeds_mps: FloatArray,
    slip: SlipParameters,
) -> tuple[float, float, float]:
    """The body's actual twist (vx, vy, ω) for the modules' measured state under `slip`."""
    odometry = swerve.odometry(angles_rad, speeds_mps, 0.0)
    twist = odometry.twist
    if not math.isfinite(twist.vx_mps):
        return 0.0, 0.0, 0.0
    return apply_slip(twist.vx_mps, twist.vy_mps, twist.yaw_rate_radps, slip)


@dataclass
class ClosedLoopResult:
    """What a closed-loop run measured (arrays per tick)."""

    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    speed_mps: FloatArray
    cross_track_m: FloatArray
    progress_m: FloatArray
    solve_time_s: FloatArray
    statuses: Counter[str] = field(default_factory=Counter)
    speed_ref_mps: float = 0.0
    settle_s: float = 2.0
    goal_reached: bool = False

    def _window(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.t_s >= self.settle_s)

    @property
    def cross_track_rms_m(self) -> float:
        """RMS cross-track error after the settling time (m)."""
        return float(np.sqrt(np.mean(self.cross_track_m[self._window()] ** 2)))

    @property
    def cross_track_max_m(self) -> float:
        """Largest |cross-track error| after the settling time (m)."""
        return float(np.max(np.abs(self.cross_track_m[self._window()])))

    @property
    def speed_error_rms_mps(self) -> float:
        """RMS of actual planar speed − reference after the settling time (m/s)."""
        error = self.speed_mps[self._window()] - self.speed_ref_mps
        return float(np.sqrt(np.mean(error**2)))


def simulate(
    tracker: Tracker,
    path_points_m: npt.ArrayLike,
    speed_ref_mps: float,
    swerve: SwerveDrive,
    *,
    duration_s: float,
    dt_s: float = 0.02,
    slip: SlipParameters = NO_SLIP,
    modules: ModuleDynamics = ModuleDynamics(),
    start: tuple[float, float, float] | None = None,
    pose_noise_m: float = 0.0,
    settle_s: float = 2.0,
    seed: int = 0,
    stop_at_goal: bool = True,
) -> ClosedLoopResult:
    """Run `tracker` on the path for `duration_s` of simulated time.

    `start` is (x, y, yaw); by default the path's first point facing along it. The run ends
    early once the tracker reports the goal reached (with `stop_at_goal`).
    """
    points = np.asarray(path_points_m, dtype=np.float64)
    geometry = PathGeometry(points)
    path = Path(0.0, points, speed_ref_mps, source="closed_loop")
    if start is None:
        start = (float(points[0, 0]), float(points[0, 1]), geometry.heading_at(0.0))
    x, y, yaw = start
    rng = np.random.default_rng(seed)
    angles = np.zeros(4)
    speeds = np.zeros(4)
    steps = round(duration_s / dt_s)
    log: dict[str, list[float]] = {k: [] for k in ("t", "x", "y", "yaw", "v", "e", "s", "solve")}
    statuses: Counter[str] = Counter()
    s_hint: float | None = None
    reached = False
    tracker.reset()
    for step in range(steps):
        t = step * dt_s
        noise = rng.normal(0.0, pose_noise_m, 2) if pose_noise_m > 0.0 else np.zeros(2)
        pose = Pose(t, x + float(noise[0]), y + float(noise[1]), 0.0, 0.0, 0.0, yaw)
        output = tracker.update(pose, path, speed_ref_mps)
        statuses[output.status.value] += 1
        twist = output.twist
        setpoints = swerve.setpoints(twist.vx_mps, twist.vy_mps, twist.yaw_rate_radps, angles)
        angles, speeds = modules.step(
            angles, speeds, setpoints.steer_angles_rad, setpoints.wheel_speeds_mps, dt_s
        )
        vx, vy, w = body_twist(swerve, angles, speeds, slip)
        x, y, yaw = integrate_pose(x, y, yaw, vx, vy, w, dt_s)
        projection = geometry.project(x, y, s_hint, window_m=4.0)
        s_hint = projection.s_m
        for key, value in (
            ("t", t + dt_s),
            ("x", x),
            ("y", y),
            ("yaw", yaw),
            ("v", math.hypot(vx, vy)),
            ("e", projection.cross_track_m),
            ("s", projection.s_m),
            ("solve", output.solve_time_s),
        ):
            log[key].append(value)
        if output.status is TrackerStatus.GOAL_REACHED:
            reached = True
            if stop_at_goal:
                break
    arrays = {key: np.asarray(values, dtype=np.float64) for key, values in log.items()}
    return ClosedLoopResult(
        arrays["t"],
        arrays["x"],
        arrays["y"],
        arrays["yaw"],
        arrays["v"],
        arrays["e"],
        arrays["s"],
        arrays["solve"],
        statuses,
        speed_ref_mps,
        settle_s,
        reached,
    )
