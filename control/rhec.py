"""Receding-horizon estimation and control (RHEC): slip-compensating MPC path tracking.

Each tick (50 Hz) the tracker

1. **estimates** (MHE): fits the start pose of a window of the last M poses and the slip
   parameters (s_l, s_ψ, c) of `control/vehicle_model.py` to those poses, given the inputs it
   commanded (passed through the wheels' first-order lags), with an arrival cost that keeps
   the slip near its previous estimate;
2. **controls** (MPC): plans N steps of `mpc_step_s` of the Ackermann model with that slip,
   from the pose (state x, y, ψ, commanded speed v, bicycle steering δ; inputs acceleration
   and steering rate) against N+1 reference points along the path, and commands the plan's
   first step. The MPC is solved every `solve_period_s` (default: its own step, every fifth
   tick); the ticks in between command the last plan's v and δ at their time offset into
   it (interpolated, within the rate limits). A plan is dropped on a fallback, a new path
   or a reset, re-solved early when the pose leaves it by `replan_deviation_m`, and never
   driven past its horizon. Because the model maps the *commanded* (kinematic) speed and
   steering through the slip, the plan commands a faster wheel speed and more steering than
   the body should achieve: v_wheel ≈ v_body / (1 − s_l), tan δ ≈ tan δ_body / (1 − s_ψ).

Both casadi problems are built once at construction (parameters for the window, the start
state, the reference and the slip) and warm-started at every solve from the previous
solution, shifted by the time elapsed. Every tick, solving or following the plan, has a hard
budget: a failed solve (solver reports no success, an exception, a non-finite result), an
overrun of `solve_budget_ms`, or a forced failure (`inject_failure`) makes that tick's twist
the fallback tracker's, with status FALLBACK and a note; `health()` then reads degraded with
the reason for `health_hold_s`. Formulation, parameters and timings: `docs/rhec.md`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
import numpy.typing as npt

from control.swerve import SwerveDrive
from control.tracker import PathGeometry, Tracker, TrackerOutput, TrackerStatus, zero_output
from control.vehicle_model import SlipParameters
from swagbot_hw.config.rhec import RhecSettings
from swagbot_hw.messages import Path, Pose, Twist

FloatArray = npt.NDArray[np.float64]

#: Indices of the MPC state [x, y, ψ, v, δ] and input [a, δ̇].
_NX, _NU = 5, 2
#: Below this commanded speed (m/s) the steering angle of a fallback twist is not observable.
_STILL_MPS = 1e-3


# --- the model ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class AckermannGeometry:
    """The bicycle the RHEC models: wheelbase, rear axle and the steering limit."""

    wheelbase_m: float
    rear_axle_x_m: float
    max_steer_rad: float  # bicycle angle at which the inner front wheel reaches its limit

    @staticmethod
    def from_swerve(swerve: SwerveDrive) -> AckermannGeometry:
        """The bicycle of a swerve platform in Ackermann mode.

        The bicycle limit is where the *inner* front wheel reaches
        `ackermann_max_steer_angle` (the swerve would cut the yaw rate beyond that):
        tan δ_max = L·tan δ_w / (L + |y_front|·tan δ_w).
        """
        positions = swerve.geometry.positions_m
        rear_x = swerve.geometry.rear_axle_x_m
        wheelbase = float(np.mean(positions[:2, 0])) - rear_x
        if wheelbase <= 0.0:
            raise ValueError(f"front modules are not ahead of the rear axle ({wheelbase} m)")
        tan_wheel = math.tan(swerve.limits.ackermann_max_steer_angle_rad)
        half_track = float(np.max(np.abs(positions[:2, 1])))
        tan_bicycle = wheelbase * tan_wheel / (wheelbase + half_track * tan_wheel)
        return AckermannGeometry(wheelbase, rear_x, math.atan(tan_bicycle))

    def twist(self, speed_mps: float, steer_rad: float) -> tuple[float, float, float]:
        """Kinematic body twist (vx, vy = −ω·x_rear, ω) for speed and bicycle steering."""
        w = speed_mps * math.tan(steer_rad) / self.wheelbase_m
        return speed_mps, -w * self.rear_axle_x_m, w

    def steer_of(self, vx_mps: float, yaw_rate_radps: float) -> float | None:
        """The bicycle steering angle of a twist (None when standing: not observable)."""
        if vx_mps < _STILL_MPS:
            return None
        return math.atan(yaw_rate_radps * self.wheelbase_m / vx_mps)


def actual_twist(speed: Any, steer: Any, slip: Any, geometry: AckermannGeometry) -> Any:
    """The body's actual twist (vx, vy, ω) as a casadi expression: the Ackermann kinematic
    twist of (speed, steer) through `vehicle_model.apply_slip` with slip = (s_l, s_ψ, c)."""
    w_kin = speed * ca.tan(steer) / geometry.wheelbase_m
    vy_kin = -w_kin * geometry.rear_axle_x_m
    keep = 1.0 - slip[0]
    vx = keep * speed
    w = keep * (1.0 - slip[1]) * w_kin
    vy = keep * vy_kin - slip[2] * vx * w
    return ca.vertcat(vx, vy, w)


def pose_rate(pose: Any, twist: Any) -> Any:
    """d(x, y, ψ)/dt of a body twist in the world frame (casadi)."""
    c, s = ca.cos(pose[2]), ca.sin(pose[2])
    return ca.vertcat(c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2])


def rk4(rate: Any, state: Any, dt: Any) -> Any:
    """One classic Runge–Kutta step of `rate(state)` over `dt` (casadi)."""
    k1 = rate(state)
    k2 = rate(state + 0.5 * dt * k1)
    k3 = rate(state + 0.5 * dt * k2)
    k4 = rate(state + dt * k3)
    return state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def pose_step_function(geometry: AckermannGeometry) -> Any:
    """casadi Function (pose, speed, steer, slip, dt) → pose after dt at constant inputs."""
    pose, slip = ca.SX.sym("pose", 3), ca.SX.sym("slip", 3)
    speed, steer, dt = ca.SX.sym("v"), ca.SX.sym("delta"), ca.SX.sym("dt")
    twist = actual_twist(speed, steer, slip, geometry)
    after = rk4(lambda p: pose_rate(p, twist), pose, dt)
    return ca.Function("pose_step", [pose, speed, steer, slip, dt], [after])


def mpc_step_function(geometry: AckermannGeometry, dt_s: float) -> Any:
    """casadi Function (state [x, y, ψ, v, δ], input [a, δ̇], slip) → state after dt_s."""
    state, control, slip = ca.SX.sym("x", _NX), ca.SX.sym("u", _NU), ca.SX.sym("slip", 3)

    def rate(z: Any) -> Any:
        twist = actual_twist(z[3], z[4], slip, geometry)
        return ca.vertcat(pose_rate(z[:3], twist), control[0], control[1])

    return ca.Function("mpc_step", [state, control, slip], [rk4(rate, state, dt_s)])


# --- the reference -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """N+1 reference nodes along the path: position, heading (unwrapped), speed."""

    x_m: FloatArray
    y_m: FloatArray
    heading_rad: FloatArray
    speed_mps: FloatArray

    def stacked(self) -> FloatArray:
        """(4, N+1) rows x, y, heading, speed."""
        return np.vstack((self.x_m, self.y_m, self.heading_rad, self.speed_mps))


def braking_speed(speed_ref_mps: float, remaining_m: float, deceleration_mps2: float) -> float:
    """The reference speed that can still stop in `remaining_m` at `deceleration_mps2`."""
    return min(speed_ref_mps, math.sqrt(2.0 * deceleration_mps2 * max(remaining_m, 0.0)))


def reference_window(
    geometry: PathGeometry,
    s0_m: float,
    speed_ref_mps: float,
    steps: int,
    dt_s: float,
    deceleration_mps2: float,
    yaw_rad: float,
) -> Reference:
    """Nodes k = 0…steps along the path from arc length `s0_m`, spaced by the reference speed
    times `dt_s` (slowing to stop at the path's end), headings unwrapped to start within π of
    `yaw_rad`."""
    s = np.empty(steps + 1)
    speeds = np.empty(steps + 1)
    s[0] = min(max(s0_m, 0.0), geometry.length_m)
    for k in range(steps + 1):
        speeds[k] = braking_speed(speed_ref_mps, geometry.length_m - s[k], deceleration_mps2)
        if k < steps:
            s[k + 1] = min(s[k] + speeds[k] * dt_s, geometry.length_m)
    # Vectorised `point_at` / `heading_at`: linear interpolation along the polyline.
    x = np.interp(s, geometry.s_m, geometry.points_m[:, 0])
    y = np.interp(s, geometry.s_m, geometry.points_m[:, 1])
    segments = np.clip(
        np.searchsorted(geometry.s_m, s, side="right") - 1, 0, geometry.headings_rad.shape[0] - 1
    )
    headings = np.unwrap(geometry.headings_rad[segments])
    headings += math.tau * round((yaw_rad - headings[0]) / math.tau)
    return Reference(x, y, headings, speeds)


# --- the moving-horizon estimator --------------------------------------------------------------


@dataclass(frozen=True)
class EstimationResult:
    """One MHE solve."""

    ok: bool
    slip: SlipParameters
    pose: tuple[float, float, float]  # fitted pose at the window's newest sample
    solve_time_s: float
    iterations: int
    note: str = ""


def _solver_options(settings: RhecSettings, budget_s: float) -> tuple[str, dict[str, Any]]:
    options: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if settings.jit:
        options |= {
            "jit": True,
            "compiler": "shell",
            "jit_options": {"flags": ["-O2"], "verbose": False},
        }
    if settings.solver == "ipopt":
        options |= {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": settings.max_iterations_count,
            "ipopt.max_wall_time": budget_s,
            "ipopt.tol": 1e-6,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
            "ipopt.linear_solver": "mumps",
        }
        return "ipopt", options
    # qrqp (casadi's active-set QP solver) is the one that fits: qpOASES refuses the MHE's
    # bound-only QP in sparse mode and OSQP's inexact steps keep the SQP from converging.
    qp_options = {
        "error_on_fail": False,
        "print_iter": False,
        "print_header": False,
        "print_info": False,
    }
    options |= {
        "qpsol": "qrqp",
        "qpsol_options": qp_options,
        "max_iter": settings.max_iterations_count,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "tol_pr": 1e-6,
        "tol_du": 1e-4,
    }
    return "sqpmethod", options


def _iterations(stats: dict[str, Any]) -> int:
    return int(stats.get("iter_count", stats.get("iterations", {}).get("iter", [0])[-1] or 0))


class MovingHorizonEstimator:
    """Single-shooting MHE over M poses: unknowns (x₀, y₀, ψ₀, s_l, s_ψ, c).

    Cost: Σ_k m_k·(‖(x_k, y_k) − (x̂_k, ŷ_k)‖²/σ_p² + (ψ_k − ψ̂_k)²/σ_ψ²)
          + Σ_j (p_j − p̄_j)²/σ_walk,j²   with the poses propagated by the slip model
    through the window's inputs and stamps; m_k masks the entries of a window not yet full.
    Built once; `solve` only sets parameters.
    """

    def __init__(self, settings: RhecSettings, geometry: AckermannGeometry) -> None:
        self.points = settings.estimation_window_points
        m = self.points
        step = pose_step_function(geometry)
        pose0, slip = ca.SX.sym("pose0", 3), ca.SX.sym("slip", 3)
        measured = ca.SX.sym("measured", 3, m)
        inputs = ca.SX.sym("inputs", 2, m - 1)  # (speed, steer) over interval k → k+1
        dts = ca.SX.sym("dt", m - 1)
        mask = ca.SX.sym("mask", m)
        prior = ca.SX.sym("prior", 3)
        weight_p = 1.0 / settings.position_std_m**2
        weight_yaw = 1.0 / math.radians(settings.yaw_std_deg) ** 2
        walk = np.array(
            [settings.longitudinal_walk_ratio, settings.yaw_walk_ratio, settings.lateral_walk_s]
        )
        poses = [pose0]
        for k in range(m - 1):
            poses.append(step(poses[-1], inputs[0, k], inputs[1, k], slip, dts[k]))
        cost: Any = 0
        for k, pose in enumerate(poses):
            residual = pose - measured[:, k]
            cost += mask[k] * (
                weight_p * (residual[0] ** 2 + residual[1] ** 2) + weight_yaw * residual[2] ** 2
            )
        for j in range(3):
            cost += (slip[j] - prior[j]) ** 2 / walk[j] ** 2
        parameters = ca.vertcat(ca.vec(measured), ca.vec(inputs), dts, mask, prior)
        unknowns = ca.vertcat(pose0, slip)
        name, options = _solver_options(settings, 1e-3 * settings.solve_budget_ms)
        self._solver = ca.nlpsol(
            "rhec_mhe", name, {"x": unknowns, "f": cost, "p": parameters}, options
        )
        self._final_pose = ca.Function("rhec_mhe_final", [unknowns, parameters], [poses[-1]])
        self._lbx = np.array([-np.inf, -np.inf, -np.inf, 0.0, 0.0, 0.0])
        self._ubx = np.array(
            [
                np.inf,
                np.inf,
                np.inf,
                settings.longitudinal_slip_max_ratio,
                settings.yaw_slip_max_ratio,
                settings.lateral_slip_max_s,
            ]
        )

    def solve(
        self,
        measured: FloatArray,
        inputs: FloatArray,
        dts_s: FloatArray,
        mask: FloatArray,
        prior: SlipParameters,
    ) -> EstimationResult:
        """Fit the window (measured (3, M) x, y, unwrapped yaw; inputs (2, M−1); dts (M−1);
        mask (M) of 0/1) starting from the slip `prior`. Never raises: a failure comes back
        with ok False, the prior and a note."""
        prior_vector = np.clip(
            [prior.longitudinal_ratio, prior.yaw_ratio, prior.lateral_s],
            self._lbx[3:],
            self._ubx[3:],
        )
        first = int(np.argmax(mask > 0.0))
        guess = np.concatenate((measured[:, first], prior_vector))
        parameters = np.concatenate(
            (measured.ravel(order="F"), inputs.ravel(order="F"), dts_s, mask, prior_vector)
        )
        start = time.perf_counter()
        try:
            solution = self._solver(x0=guess, p=parameters, lbx=self._lbx, ubx=self._ubx)
            stats = self._solver.stats()
            unknowns = np.asarray(solution["x"], dtype=np.float64).ravel()
            final = np.asarray(self._final_pose(unknowns, parameters), dtype=np.float64).ravel()
        except RuntimeError as error:
            elapsed = time.perf_counter() - start
            return EstimationResult(False, prior, (math.nan,) * 3, elapsed, 0, f"mhe: {error}")
        elapsed = time.perf_counter() - start
        iterations = _iterations(stats)
        if not stats.get("success", False):
            note = f"mhe: {stats.get('return_status', 'no success')}"
            return EstimationResult(False, prior, (math.nan,) * 3, elapsed, iterations, note)
        if not (np.all(np.isfinite(unknowns)) and np.all(np.isfinite(final))):
            return EstimationResult(False, prior, (math.nan,) * 3, elapsed, iterations, "mhe: nan")
        slip = np.clip(unknowns[3:], self._lbx[3:], self._ubx[3:])
        estimate = SlipParameters(float(slip[0]), float(slip[1]), float(slip[2]))
        pose = (float(final[0]), float(final[1]), float(final[2]))
        return EstimationResult(True, estimate, pose, elapsed, iterations)


# --- the model-predictive controller -----------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """The state trajectory of one successful MPC solve: nodes k = 0…N at `stamp_s + k·step_s`.

    v and δ are piecewise linear between the nodes (the inputs a, δ̇ are constant over a
    step), so linear interpolation gives the planned command exactly at any offset; x, y, ψ
    interpolated linearly are the predicted pose to within ~(v·Δ)²·κ/8 (sub-millimetre).
    """

    stamp_s: float  # when it was made (the pose stamp of the solve)
    step_s: float  # node spacing (`mpc_step_s`)
    speed_mps: FloatArray  # (N+1,) commanded wheel speed v_k
    steer_rad: FloatArray  # (N+1,) bicycle steering δ_k
    poses: FloatArray  # (N+1, 3) x, y, ψ

    @property
    def horizon_s(self) -> float:
        """How far ahead of `stamp_s` it reaches."""
        return self.step_s * (self.speed_mps.shape[0] - 1)

    def _node(self, offset_s: float) -> tuple[int, float]:
        position = min(max(offset_s / self.step_s, 0.0), self.speed_mps.shape[0] - 1.0)
        k = min(int(position), self.speed_mps.shape[0] - 2)
        return k, position - k

    def command_at(self, offset_s: float) -> tuple[float, float]:
        """(v, δ) planned `offset_s` after `stamp_s` (clamped to the horizon)."""
        k, f = self._node(offset_s)
        v, d = self.speed_mps, self.steer_rad
        return float(v[k] + f * (v[k + 1] - v[k])), float(d[k] + f * (d[k + 1] - d[k]))

    def pose_at(self, offset_s: float) -> tuple[float, float, float]:
        """The pose (x, y, ψ) predicted `offset_s` after `stamp_s` (clamped to the horizon)."""
        k, f = self._node(offset_s)
        a, b = self.poses[k], self.poses[k + 1]
        return (
            float(a[0] + f * (b[0] - a[0])),
            float(a[1] + f * (b[1] - a[1])),
            float(a[2] + f * (b[2] - a[2])),
        )


@dataclass(frozen=True)
class ControlResult:
    """One MPC solve: the command for this tick and the plan it starts."""

    ok: bool
    speed_mps: float  # commanded (wheel, kinematic) speed for this tick
    steer_rad: float  # commanded bicycle steering angle for this tick
    solve_time_s: float
    iterations: int
    note: str = ""
    plan: Plan | None = None  # the whole trajectory (ok only)


class ModelPredictiveController:
    """Multiple-shooting MPC over N steps of the slip model.

    Decision variables z = (X₀, U₀, X₁, …, U_{N−1}, X_N), X = [x, y, ψ, v, δ], U = [a, δ̇];
    constraints X₀ = x̂₀ and X_{k+1} = F(X_k, U_k, slip); bounds 0 ≤ v ≤ v_max, |δ| ≤ δ_max,
    −a_dec ≤ a ≤ a_acc, |δ̇| ≤ δ̇_max. Cost, with e / l the cross / along-track error of node
    k against reference node k (heading θ_k) and the body speed (1 − s_l)·v:
        Σ_{k=1}^{N} q_k·(w_e e_k² + w_l l_k² + w_ψ (ψ_k − θ_k)² + w_v ((1 − s_l) v_k − v_ref,k)²)
        + Σ_{k=0}^{N−1} (w_a a_k² + w_δ̇ δ̇_k²),   q_N = terminal ratio, else 1.
    Parameters: x̂₀ (5), the reference (4, N+1), the slip (3). Built once.
    """

    def __init__(self, settings: RhecSettings, geometry: AckermannGeometry, tick_s: float) -> None:
        self.steps = n = settings.horizon_steps
        self.dt_s = settings.mpc_step_s
        self.tick_s = tick_s
        step = mpc_step_function(geometry, self.dt_s)
        z = ca.SX.sym("z", _NX * (n + 1) + _NU * n)
        x0 = ca.SX.sym("x0", _NX)
        reference = ca.SX.sym("reference", 4, n + 1)
        slip = ca.SX.sym("slip", 3)
        states = [z[k * (_NX + _NU) : k * (_NX + _NU) + _NX] for k in range(n + 1)]
        controls = [z[k * (_NX + _NU) + _NX : (k + 1) * (_NX + _NU)] for k in range(n)]
        constraints = [states[0] - x0]
        cost: Any = 0
        for k in range(n):
            constraints.append(states[k + 1] - step(states[k], controls[k], slip))
            cost += settings.acceleration_weight_coeff * controls[k][0] ** 2
            cost += settings.steer_rate_weight_coeff * controls[k][1] ** 2
        for k in range(1, n + 1):
            state, node = states[k], reference[:, k]
            c, s = ca.cos(node[2]), ca.sin(node[2])
            dx, dy = state[0] - node[0], state[1] - node[1]
            cross = -s * dx + c * dy
            along = c * dx + s * dy
            weight = settings.terminal_weight_ratio if k == n else 1.0
            cost += weight * (
                settings.cross_track_weight_coeff * cross**2
                + settings.along_track_weight_coeff * along**2
                + settings.heading_weight_coeff * (state[2] - node[2]) ** 2
                + settings.speed_weight_coeff * ((1.0 - slip[0]) * state[3] - node[3]) ** 2
            )
        parameters = ca.vertcat(x0, ca.vec(reference), slip)
        name, options = _solver_options(settings, 1e-3 * settings.solve_budget_ms)
        problem: dict[str, Any] = {
            "x": z,
            "f": cost,
            "g": ca.vertcat(*constraints),
            "p": parameters,
        }
        if name == "sqpmethod":
            # The cost is quadratic in z: its Hessian, without the dynamics' curvature, is a
            # positive semi-definite (constrained Gauss–Newton) Hessian for the SQP.
            lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", _NX * (n + 1))
            hessian = lam_f * ca.hessian(cost, z)[0]
            options["hess_lag"] = ca.Function(
                "rhec_mpc_hess", [z, parameters, lam_f, lam_g], [hessian]
            )
        self._solver = ca.nlpsol("rhec_mpc", name, problem, options)
        self.max_steer_rad = geometry.max_steer_rad
        self.max_speed_mps = settings.max_speed_mps
        state_low = [-np.inf, -np.inf, -np.inf, 0.0, -geometry.max_steer_rad]
        state_high = [np.inf, np.inf, np.inf, settings.max_speed_mps, geometry.max_steer_rad]
        rate = math.radians(settings.max_steer_rate_degps)
        control_low = [-settings.max_deceleration_mps2, -rate]
        control_high = [settings.max_acceleration_mps2, rate]
        self._lbz = np.array((state_low + control_low) * n + state_low)
        self._ubz = np.array((state_high + control_high) * n + state_high)
        self._zeros_g = np.zeros(_NX * (n + 1))
        self._step = step
        self._previous: tuple[float, FloatArray, FloatArray, FloatArray] | None = None

    def reset(self) -> None:
        """Forget the warm start."""
        self._previous = None

    def _guess(
        self, stamp_s: float, x0: FloatArray, reference: FloatArray, slip: FloatArray
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        n, width = self.steps, _NX + _NU
        if self._previous is not None:
            then, z, lam_x, lam_g = self._previous
            elapsed = stamp_s - then
            if 0.0 <= elapsed < 0.5 * n * self.dt_s:
                # Shift the previous plan by the time elapsed since it was made.
                full = np.concatenate((z, np.zeros(_NU))).reshape(n + 1, width)
                grid = np.arange(n + 1) * self.dt_s
                later = np.minimum(grid + elapsed, grid[-1])
                shifted = np.empty_like(full)
                for column in range(_NX):
                    shifted[:, column] = np.interp(later, grid, full[:, column])
                index = np.minimum((later / self.dt_s).astype(int), n - 1)
                shifted[:, _NX:] = full[index, _NX:]
                shifted[:, 2] += math.tau * round((x0[2] - shifted[0, 2]) / math.tau)
                shifted[0, :_NX] = x0
                return shifted.ravel()[:-_NU], lam_x, lam_g
        # Cold: the reference poses at the speed that achieves the reference speed.
        guess = np.zeros((n + 1, width))
        guess[:, 0:3] = reference[0:3].T
        guess[:, 3] = np.clip(reference[3] / (1.0 - slip[0]), 0.0, self.max_speed_mps)
        guess[:, 4] = x0[4]
        guess[0, :_NX] = x0
        return guess.ravel()[:-_NU], None, None

    def solve(
        self, stamp_s: float, x0: FloatArray, reference: Reference, slip: SlipParameters
    ) -> ControlResult:
        """Plan from `x0` = [x, y, ψ, v, δ] (v and δ the last command) and return this tick's
        command: the plan's first step after one tick. Never raises."""
        x0 = x0.copy()
        x0[3] = min(max(x0[3], 0.0), self.max_speed_mps)
        x0[4] = min(max(x0[4], -self.max_steer_rad), self.max_steer_rad)
        slip_vector = np.array([slip.longitudinal_ratio, slip.yaw_ratio, slip.lateral_s])
        stacked = reference.stacked()
        guess, lam_x, lam_g = self._guess(stamp_s, x0, stacked, slip_vector)
        parameters = np.concatenate((x0, stacked.ravel(order="F"), slip_vector))
        arguments: dict[str, Any] = {
            "x0": guess,
            "p": parameters,
            "lbx": self._lbz,
            "ubx": self._ubz,
            "lbg": self._zeros_g,
            "ubg": self._zeros_g,
        }
        if lam_x is not None:
            arguments |= {"lam_x0": lam_x, "lam_g0": lam_g}
        start = time.perf_counter()
        try:
            solution = self._solver(**arguments)
            stats = self._solver.stats()
            z = np.asarray(solution["x"], dtype=np.float64).ravel()
        except RuntimeError as error:
            self._previous = None
            return ControlResult(False, 0.0, 0.0, time.perf_counter() - start, 0, f"mpc: {error}")
        elapsed = time.perf_counter() - start
        iterations = _iterations(stats)
        if not stats.get("success", False):
            self._previous = None
            note = f"mpc: {stats.get('return_status', 'no success')} after {iterations} iterations"
            return ControlResult(False, 0.0, 0.0, elapsed, iterations, note)
        if not np.all(np.isfinite(z)):
            self._previous = None
            return ControlResult(False, 0.0, 0.0, elapsed, iterations, "mpc: non-finite plan")
        self._previous = (
            stamp_s,
            z,
            np.asarray(solution["lam_x"], dtype=np.float64).ravel(),
            np.asarray(solution["lam_g"], dtype=np.float64).ravel(),
        )
        acceleration, steer_rate = z[_NX], z[_NX + 1]
        speed = min(max(x0[3] + acceleration * self.tick_s, 0.0), self.max_speed_mps)
        steer = min(max(x0[4] + steer_rate * self.tick_s, -self.max_steer_rad), self.max_steer_rad)
        nodes = np.concatenate((z, np.zeros(_NU))).reshape(self.steps + 1, _NX + _NU)
        plan = Plan(
            stamp_s,
            self.dt_s,
            np.clip(nodes[:, 3], 0.0, self.max_speed_mps),
            np.clip(nodes[:, 4], -self.max_steer_rad, self.max_steer_rad),
            nodes[:, :3].copy(),
        )
        return ControlResult(True, float(speed), float(steer), elapsed, iterations, plan=plan)


# --- the tracker -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RhecCounters:
    """What the tracker has done since construction (or `reset_counters`)."""

    ticks: int = 0
    solves: int = 0  # MPC solves attempted
    plan_ticks: int = 0  # ticks driven from the last plan, without a solve
    replans: int = 0  # solves brought forward: the pose left the plan (`replan_deviation_m`)
    failures: int = 0  # MPC solves that failed (no success, exception, non-finite)
    overruns: int = 0  # ticks whose solves overran `solve_budget_ms`
    fallback_ticks: int = 0  # ticks driven by the fallback tracker
    injected_failures: int = 0  # ticks failed on purpose (`inject_failure`)
    estimations: int = 0  # MHE solves attempted
    estimation_failures: int = 0  # MHE solves that failed (the slip estimate was kept)


@dataclass(frozen=True)
class RhecHealth:
    """`ok`, or degraded with the reason (the last fallback's note)."""

    ok: bool
    state: str  # "ok" | "degraded"
    reason: str
    counters: RhecCounters


@dataclass(frozen=True)
class RhecTiming:
    """Wall times of the last tick (s)."""

    estimation_s: float = 0.0
    control_s: float = 0.0
    total_s: float = 0.0  # from the start of `update` to the decision (what the budget bounds)
    estimation_iterations: int = 0
    control_iterations: int = 0
    solved: bool = False  # whether this tick solved the MPC (else: from the plan, or neither)
    plan_offset_s: float = 0.0  # plan time of the command driven (≤ the plan's horizon)


@dataclass(frozen=True)
class _Sample:
    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float  # mean modelled wheel speed over the interval ending here
    steer_rad: float  # mean modelled steering over the interval ending here


class RhecTracker:
    """Slip-compensating receding-horizon tracker for Ackermann (forward-only) driving.

    Args:
        settings: `[control.rhec]`.
        swerve: the platform; its geometry and `ackermann_max_steer_angle` fix the bicycle.
        fallback: the tracker that drives a tick whose solve failed or overran (pure pursuit).
        tick_s: the control loop period (s): how long this tick's command holds. A
            `solve_period_s` shorter than it means a solve every tick (`solve_period_s`
            property: the period in effect).
    Raises:
        ValueError: the front modules are not ahead of the rear axle.
        RuntimeError: casadi cannot build a solver (e.g. JIT without a C compiler).
    """

    name = "rhec"

    def __init__(
        self,
        settings: RhecSettings,
        swerve: SwerveDrive,
        fallback: Tracker,
        *,
        tick_s: float = 0.02,
    ) -> None:
        self.settings = settings
        self.geometry = AckermannGeometry.from_swerve(swerve)
        self.fallback = fallback
        self.tick_s = tick_s
        self.solve_period_s = max(settings.solve_period_s, tick_s)
        self.build_count = 0
        self._estimator = MovingHorizonEstimator(settings, self.geometry)
        self._controller = ModelPredictiveController(settings, self.geometry, tick_s)
        self.build_count += 1
        self._counters = RhecCounters()
        self._forced_failures = 0
        self._timing = RhecTiming()
        self._slip = SlipParameters()
        self._path_points: FloatArray | None = None
        self._path_geometry: PathGeometry | None = None
        # Per-run state (`_reset_state`).
        self._s_hint_m: float | None = None
        self._samples: deque[_Sample] = deque(maxlen=settings.estimation_window_points)
        self._speed = 0.0  # last commanded speed (m/s)
        self._steer = 0.0  # last commanded bicycle steering (rad)
        self._wheel_speed = 0.0  # modelled wheel speed (lagging the command, m/s)
        self._wheel_steer = 0.0  # modelled bicycle steering (rad)
        self._sum_speed = 0.0  # ∫ modelled wheel speed dt since the last kept sample
        self._sum_steer = 0.0
        self._sum_s = 0.0
        self._last_stamp_s: float | None = None
        self._last_fallback_s: float | None = None
        self._last_fallback_note = ""
        self._falling_back = False
        self._plan: Plan | None = None  # the last successful solve's, None after a fallback
        self._plan_speed_ref = 0.0
        self._next_solve_s = -math.inf

    # --- public ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the path progress, the measurement window, the warm start and the slip
        estimate (the counters stay); resets the fallback too."""
        self._reset_state()
        self._slip = SlipParameters()
        self._controller.reset()
        self.fallback.reset()

    def slip_estimate(self) -> SlipParameters:
        """The current slip estimate (what the MPC compensates)."""
        return self._slip

    def counters(self) -> RhecCounters:
        """Solves, failures, overruns and fallback ticks so far."""
        return self._counters

    def last_timing(self) -> RhecTiming:
        """Wall times of the last tick."""
        return self._timing

    def last_plan(self) -> Plan | None:
        """The plan the ticks between solves drive (None before a solve or after a fallback)."""
        return self._plan

    def health(self) -> RhecHealth:
        """Degraded while a fallback tick lies within `health_hold_s`, with its note."""
        if self._last_fallback_s is not None and (
            self._last_stamp_s is None
            or self._last_stamp_s - self._last_fallback_s <= self.settings.health_hold_s
        ):
            return RhecHealth(False, "degraded", self._last_fallback_note, self._counters)
        return RhecHealth(True, "ok", "", self._counters)

    def inject_failure(self, ticks: int = 1) -> None:
        """Fail the next `ticks` ticks on purpose (tests, the bench's `tracker_failure`),
        solve ticks and plan ticks alike: those ticks fall back exactly as after a real
        failure (and the plan is dropped)."""
        self._forced_failures += max(ticks, 0)

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        """One tick: estimate, plan or follow the plan, command (see the module docstring).

        Returns the twist (vx = wheel speed, vy = −ω·x_rear, ω) with status OK, GOAL_REACHED,
        NO_PATH or FALLBACK (with the reason in `note`).
        """
        start = time.perf_counter()
        stamp = pose.stamp_s
        previous_stamp = self._last_stamp_s
        self._count(ticks=1)
        geometry = self._geometry_of(path)
        self._advance_inputs(stamp)
        self._last_stamp_s = stamp
        if geometry is None:
            self._plan = None
            self._command(0.0, self._steer)
            return zero_output(stamp, TrackerStatus.NO_PATH, "rhec: path too short")
        projection = geometry.project(
            pose.x_m, pose.y_m, self._s_hint_m, self.settings.projection_window_m
        )
        self._s_hint_m = projection.s_m
        committed = self._record(pose)
        if geometry.length_m - projection.s_m <= self.settings.goal_tolerance_m:
            self._plan = None
            self._command(0.0, self._steer)
            output = zero_output(stamp, TrackerStatus.GOAL_REACHED, "rhec: goal reached")
            return replace(output, cross_track_m=projection.cross_track_m)
        estimation = self._estimate() if committed else None
        speed_ref = max(speed_ref_mps, 0.0)
        budget_s = 1e-3 * self.settings.solve_budget_ms
        failure = ""
        control: ControlResult | None = None
        planned: tuple[float, float] | None = None
        offset = 0.0
        if self._forced_failures > 0:
            self._forced_failures -= 1
            self._count(injected_failures=1)
            failure = "rhec: injected failure"
        elif self._follows_plan(pose, speed_ref, estimation is not None):
            assert self._plan is not None
            offset = stamp - self._plan.stamp_s + self.tick_s
            planned = self._rate_limited(*self._plan.command_at(offset), stamp, previous_stamp)
        elif time.perf_counter() - start > budget_s:
            self._count(overruns=1)
            failure = "rhec: estimation overran the budget"
        else:
            x0 = np.array([pose.x_m, pose.y_m, pose.yaw_rad, self._speed, self._steer])
            reference = reference_window(
                geometry,
                projection.s_m,
                speed_ref,
                self._controller.steps,
                self._controller.dt_s,
                self.settings.max_deceleration_mps2,
                pose.yaw_rad,
            )
            control = self._controller.solve(stamp, x0, reference, self._slip)
            self._count(solves=1)
            if not control.ok:
                self._count(failures=1)
                failure = f"rhec: {control.note}"
            else:
                planned, offset = (control.speed_mps, control.steer_rad), self.tick_s
        total = time.perf_counter() - start
        if not failure and total > budget_s:
            self._count(overruns=1)
            what = "solve" if control is not None else "plan tick"
            failure = f"rhec: {what} took {1e3 * total:.1f} ms > {self.settings.solve_budget_ms} ms"
        self._timing = RhecTiming(
            estimation.solve_time_s if estimation else 0.0,
            control.solve_time_s if control else 0.0,
            total,
            estimation.iterations if estimation else 0,
            control.iterations if control else 0,
            control is not None,
            offset,
        )
        if failure:
            return self._fall_back(pose, path, speed_ref_mps, failure, total)
        assert planned is not None
        if control is not None:
            self._plan = control.plan
            self._plan_speed_ref = speed_ref
            self._next_solve_s = stamp + self.solve_period_s
        else:
            self._count(plan_ticks=1)
        self._falling_back = False
        self._command(*planned)
        vx, vy, w = self.geometry.twist(*planned)
        if self.settings.warm_fallback:
            # Shadow tick, outside the budget: the fallback's rate limits and integrators
            # follow the drive, so taking over is bumpless (its output is discarded).
            self.fallback.update(pose, path, speed_ref_mps)
        return TrackerOutput(
            Twist(stamp, vx, vy, w),
            TrackerStatus.OK,
            total,
            projection.cross_track_m,
            speed_ref_mps,
        )

    # --- internals ---------------------------------------------------------------------------

    def _follows_plan(self, pose: Pose, speed_ref_mps: float, estimated: bool) -> bool:
        """Whether this tick drives the last plan instead of solving: there is one (from a
        successful solve, not dropped by a fallback, path change or reset), for this speed
        reference, covering this tick's command, the pose is still on it, and the next solve
        is not due. A solve falling due on a tick that already ran the MHE waits one tick (unless
        solving every tick), so the two solves share no tick (they settle one tick apart)."""
        plan = self._plan
        if plan is None or speed_ref_mps != self._plan_speed_ref:
            return False
        age = pose.stamp_s - plan.stamp_s
        horizon = plan.horizon_s + 1e-9
        if not (age >= 0.0 and age + self.tick_s <= horizon):
            return False  # expired (or from the future): never driven
        late = pose.stamp_s - self._next_solve_s
        deferrable = (
            estimated
            and self.solve_period_s > 1.5 * self.tick_s  # not when solving every tick
            and late < 0.5 * self.tick_s
            and age + 2.0 * self.tick_s <= horizon
        )
        if late >= -0.5 * self.tick_s and not deferrable:
            return False  # due: the tick nearest the due time solves (stamps jitter)
        deviation = self.settings.replan_deviation_m
        if deviation > 0.0:
            x, y, _ = plan.pose_at(age)
            if math.hypot(pose.x_m - x, pose.y_m - y) > deviation:
                self._count(replans=1)
                return False
        return True

    def _rate_limited(
        self, speed_mps: float, steer_rad: float, stamp_s: float, previous_s: float | None
    ) -> tuple[float, float]:
        """A planned command within the speed and steering rate limits of the last command
        over the time since it (and within their bounds)."""
        dt = stamp_s - previous_s if previous_s is not None else self.tick_s
        dt = dt if dt > 0.0 else self.tick_s
        settings, limit = self.settings, self._controller.max_steer_rad
        low = self._speed - settings.max_deceleration_mps2 * dt
        high = self._speed + settings.max_acceleration_mps2 * dt
        speed = min(max(speed_mps, low, 0.0), high, settings.max_speed_mps)
        rate = math.radians(settings.max_steer_rate_degps) * dt
        steer = min(max(steer_rad, self._steer - rate, -limit), self._steer + rate, limit)
        return speed, steer

    def _reset_state(self) -> None:
        self._s_hint_m = None
        self._samples = deque(maxlen=self.settings.estimation_window_points)
        self._speed = 0.0
        self._steer = 0.0
        self._wheel_speed = 0.0
        self._wheel_steer = 0.0
        self._sum_speed = 0.0
        self._sum_steer = 0.0
        self._sum_s = 0.0
        self._last_stamp_s = None
        self._last_fallback_s = None
        self._last_fallback_note = ""
        self._falling_back = False
        self._plan = None
        self._plan_speed_ref = 0.0
        self._next_solve_s = -math.inf

    def _count(self, **increments: int) -> None:
        values = {key: getattr(self._counters, key) + value for key, value in increments.items()}
        self._counters = replace(self._counters, **values)

    def _geometry_of(self, path: Path) -> PathGeometry | None:
        points = path.points_m
        if self._path_points is not None and (
            points is self._path_points or np.array_equal(points, self._path_points)
        ):
            return self._path_geometry
        self._path_points = points
        self._s_hint_m = None
        self._plan = None  # planned along another path
        try:
            self._path_geometry = PathGeometry(points)
        except ValueError:
            self._path_geometry = None
        return self._path_geometry

    def _command(self, speed_mps: float, steer_rad: float) -> None:
        self._speed, self._steer = speed_mps, steer_rad

    def _advance_inputs(self, stamp_s: float) -> None:
        """Run the wheel-lag model over the time since the last tick under the last command,
        accumulating the mean input of the MHE interval under way."""
        if self._last_stamp_s is None:
            return
        dt = stamp_s - self._last_stamp_s
        if not dt > 0.0:
            return
        for name, target, lag in (
            ("speed", self._speed, self.settings.wheel_speed_lag_s),
            ("steer", self._steer, self.settings.steer_lag_s),
        ):
            before = getattr(self, f"_wheel_{name}")
            if lag > 0.0:
                decay = math.exp(-dt / lag)
                after = target + (before - target) * decay
                mean = target + (before - target) * lag / dt * (1.0 - decay)
            else:
                after = mean = target
            setattr(self, f"_wheel_{name}", after)
            setattr(self, f"_sum_{name}", getattr(self, f"_sum_{name}") + mean * dt)
        self._sum_s += dt

    def _record(self, pose: Pose) -> bool:
        """Keep the pose, with the mean modelled input since the last one kept, once
        `estimation_sample_s` has passed; whether it was kept (the window changed)."""
        last = self._samples[-1] if self._samples else None
        if (
            last is not None
            and pose.stamp_s - last.stamp_s < self.settings.estimation_sample_s - 1e-9
        ):
            return False
        mean_speed = self._sum_speed / self._sum_s if self._sum_s > 0.0 else self._wheel_speed
        mean_steer = self._sum_steer / self._sum_s if self._sum_s > 0.0 else self._wheel_steer
        sample = _Sample(pose.stamp_s, pose.x_m, pose.y_m, pose.yaw_rad, mean_speed, mean_steer)
        self._samples.append(sample)
        self._sum_speed = self._sum_steer = self._sum_s = 0.0
        return True

    def _window(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
        samples = list(self._samples)
        m = self.settings.estimation_window_points
        if len(samples) < 3:
            return None
        count = len(samples)
        measured = np.empty((3, m))
        inputs = np.zeros((2, m - 1))
        dts = np.zeros(m - 1)
        mask = np.zeros(m)
        pad = m - count
        yaws = np.unwrap([s.yaw_rad for s in samples])
        for k in range(m):
            sample = samples[max(k - pad, 0)]
            measured[:, k] = (sample.x_m, sample.y_m, yaws[max(k - pad, 0)])
        mask[pad:] = 1.0
        for j in range(1, count):
            k = pad + j - 1  # interval k ends at window index k + 1
            inputs[:, k] = (samples[j].speed_mps, samples[j].steer_rad)
            dts[k] = samples[j].stamp_s - samples[j - 1].stamp_s
        if float(np.max(inputs[0])) < self.settings.min_estimation_speed_mps:
            return None
        return measured, inputs, dts, mask

    def _estimate(self) -> EstimationResult | None:
        window = self._window()
        if window is None:
            return None
        result = self._estimator.solve(*window, self._slip)
        self._count(estimations=1)
        if result.ok:
            self._slip = result.slip
        else:
            self._count(estimation_failures=1)
        return result

    def _fall_back(
        self, pose: Pose, path: Path, speed_ref_mps: float, reason: str, elapsed_s: float
    ) -> TrackerOutput:
        if not self._falling_back and not self.settings.warm_fallback:
            self.fallback.reset()  # its state is stale after the ticks it did not see
        self._falling_back = True
        self._count(fallback_ticks=1)
        self._controller.reset()
        self._plan = None  # the fallback drives off it: the next tick solves
        note = f"{reason}; {self.fallback.name} fallback"
        self._last_fallback_s = pose.stamp_s
        self._last_fallback_note = note
        output = self.fallback.update(pose, path, speed_ref_mps)
        twist = output.twist
        steer = self.geometry.steer_of(twist.vx_mps, twist.yaw_rate_radps)
        self._command(max(twist.vx_mps, 0.0), self._steer if steer is None else steer)
        status = (
            output.status
            if output.status
            in (TrackerStatus.GOAL_REACHED, TrackerStatus.NO_PATH, TrackerStatus.FAILED)
            else TrackerStatus.FALLBACK
        )
        detail = f" ({output.note})" if output.note else ""
        return replace(
            output,
            status=status,
            solve_time_s=elapsed_s + output.solve_time_s,
            note=note + detail,
        )
