"""Roadmap edges (§3.2, Alg. 1 `CollisionCheck`): the G1 clothoid between two poses, its
curvature, its samples along the length and its length, time and energy costs.

A clothoid (Euler spiral) has curvature linear in arc length s:

    θ(s) = θ0 + κ0·s + ½·dk·s²,   x(s) = x0 + ∫ cos θ,   y(s) = y0 + ∫ sin θ,   s ∈ [0, L]

so its largest |κ| is at one of its ends: max(|κ0|, |κ0 + dk·L|). The edge between two poses
is the G1 Hermite clothoid (Bertolazzi & Frego 2015, "G1 fitting with clothoids"): a
clothoid that leaves (x0, y0) at heading θ0 and arrives at (x1, y1) at heading θ1. Of the
family of such clothoids (one per extra full turn) it is the one whose start and end angles
to the chord are both taken in [−π, π], so it turns by exactly φ1 − φ0: the one without
loops, which we take as the paper's "minimum-curvature clothoid".
`pyclothoids.Clothoid.G1Hermite` solves it in C++ one pose pair per Python call (15–45 µs);
a 2 ha roadmap needs millions of candidate pairs, so `fit_g1` solves the same equations
vectorised over arrays with numpy (Newton on A with Gauss–Legendre quadrature of the Fresnel
integrals), and falls back to pyclothoids for the rare pairs it cannot resolve to full
precision. `tests/planning/test_roadmap.py` checks both against each other.

Most candidate pairs of a random-heading roadmap cannot be joined within the curvature limit
(about 1 in 70 at r_conn 4 m and 35° steering); `linearised_max_curvature_1pm` is the cheap
small-angle estimate that rejects them before any fit, with the margin of
`prefilter_bound_1pm`.

Units: metres, radians, 1/m for curvature, 1/m² for its rate. The robot drives forward along
the clothoid (no reversing), so the edge j→i is a different clothoid from i→j.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.polynomial.legendre import leggauss

from swagbot_hw.sim.energy import PowerModel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]
ArrayLike = npt.ArrayLike

#: Gauss–Legendre rules on [0, 1] for the Fresnel-type integrals of the fit, each with the
#: steepest phase slope over [0, 1] (rad) it integrates sin/cos of a quadratic phase to
#: ~1e-14 at (the error falls like (slope/2)^(2n)/(2n)! for n nodes). A pair is solved with
#: the first rule that holds its slope; beyond the last it goes to pyclothoids.
_FIT_RULES: tuple[tuple[FloatArray, FloatArray, float], ...] = tuple(
    (0.5 * (nodes + 1.0), 0.5 * weights, max_slope)
    for (nodes, weights), max_slope in ((leggauss(10), 3.5), (leggauss(16), 8.0))
)
_FIT_MAX_ITERATIONS = 30
#: Newton stops after a step smaller than this (rad): convergence is quadratic, so the error
#: left after it is of order its square.
_FIT_TOLERANCE_RAD = 1e-9

#: Gauss–Legendre rules on [0, 1] for the positions between two samples h apart, each with
#: the largest heading change ω over the interval (rad) it takes: the error is about
#: h·ω^(2n)·(n!)⁴/((2n + 1)·((2n)!)³), ~1e-10 m or less. A roadmap edge (≤ 0.44 1/m, 0.5 m)
#: turns by 0.22 rad at most between samples and takes 3 nodes.
_PATH_RULES: tuple[tuple[FloatArray, FloatArray, float], ...] = tuple(
    (0.5 * (nodes + 1.0), 0.5 * weights, max_turn)
    for (nodes, weights), max_turn in ((leggauss(3), 0.25), (leggauss(8), 1.5), (leggauss(16), 4.0))
)

#: Bertolazzi & Frego's initial guess of A(φ0, φ1) (their eq. 18).
_GUESS_C1, _GUESS_C2, _GUESS_C3 = 3.070645, 0.947923, -0.673029


def wrap_angle_rad(angle_rad: ArrayLike) -> FloatArray:
    """Angle(s) wrapped into [−π, π)."""
    angle = np.asarray(angle_rad, np.float64)
    wrapped: FloatArray = (angle + math.pi) % (2.0 * math.pi) - math.pi
    return wrapped


def curvature_limit_1pm(max_steering_angle_deg: float, wheelbase_m: float) -> float:
    """Largest curvature an Ackermann vehicle of this steering angle and wheelbase can drive:
    κ_max = tan(δ_max) / wheelbase (1/m). 35° and 1.6 m give 0.438 1/m (a 2.28 m radius).

    Raises:
        ValueError: a wheelbase ≤ 0 or a steering angle outside (0°, 90°).
    """
    if not wheelbase_m > 0.0:
        raise ValueError(f"wheelbase_m must be > 0, not {wheelbase_m}")
    if not 0.0 < max_steering_angle_deg < 90.0:
        raise ValueError(f"max_steering_angle_deg must be in (0, 90), not {max_steering_angle_deg}")
    return math.tan(math.radians(max_steering_angle_deg)) / wheelbase_m


def chord_angles(
    x0_m: ArrayLike,
    y0_m: ArrayLike,
    theta0_rad: ArrayLike,
    x1_m: ArrayLike,
    y1_m: ArrayLike,
    theta1_rad: ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(chord length (m), chord direction (rad), φ0, φ1): the start and end headings relative
    to the chord, each in [−π, π). The G1 clothoid turns by exactly φ1 − φ0."""
    dx = np.asarray(x1_m, np.float64) - np.asarray(x0_m, np.float64)
    dy = np.asarray(y1_m, np.float64) - np.asarray(y0_m, np.float64)
    chord = np.hypot(dx, dy)
    direction = np.arctan2(dy, dx)
    phi0 = wrap_angle_rad(np.asarray(theta0_rad, np.float64) - direction)
    phi1 = wrap_angle_rad(np.asarray(theta1_rad, np.float64) - direction)
    return chord, direction, phi0, phi1


def linearised_max_curvature_1pm(
    chord_m: ArrayLike, phi0: ArrayLike, phi1: ArrayLike
) -> FloatArray:
    """Small-angle estimate of the G1 clothoid's largest |κ|: max(|4φ0 + 2φ1|, |2φ0 + 4φ1|)/d.

    The linearised clothoid (y' = θ, y(0) = y(d) = 0) has κ0 = −(4φ0 + 2φ1)/d and κ1 =
    (2φ0 + 4φ1)/d. `prefilter_bound_1pm` says how far above the exact value it can be.
    """
    p0 = np.asarray(phi0, np.float64)
    p1 = np.asarray(phi1, np.float64)
    chord = np.asarray(chord_m, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        estimate: FloatArray = np.maximum(np.abs(4 * p0 + 2 * p1), np.abs(2 * p0 + 4 * p1)) / chord
    return estimate


#: (upper end of a range of c = κ_max·d, largest estimate / c there among feasible pairs ×
#: 1.05); beyond the last range there is no pre-filter. See `prefilter_bound_1pm`.
_PREFILTER_RATIOS: tuple[tuple[float, float], ...] = (
    (0.5, 1.06),
    (1.0, 1.10),
    (1.5, 1.19),
    (1.75, 1.27),
    (2.5, 1.72),
    (3.5, 1.82),
    (5.0, 1.93),
)


def prefilter_bound_1pm(chord_m: ArrayLike, limit_1pm: float) -> FloatArray:
    """A value of `linearised_max_curvature_1pm` above which the exact clothoid of a pair
    `chord_m` apart surely breaks `limit_1pm` (given a turn |φ1 − φ0| ≤ π); +∞ where no such
    value is known (κ_max·d > 5: long edges with loose curvature limits).

    The ratio estimate / exact depends only on (φ0, φ1) (the problem scales with d). On a
    1200 × 1200 grid of (φ0, φ1) with |φ1 − φ0| ≤ π, among the pairs whose exact maximum is
    within c = κ_max·d, the estimate reached at most 1.004·c for c ≤ 0.5, 1.04·c (≤ 1),
    1.13·c (≤ 1.5), 1.21·c (≤ 1.75: 35° steering, 1.6 m wheelbase, 4 m), 1.63·c (≤ 2.5),
    1.73·c (≤ 3.5) and 1.84·c (≤ 5); up to 2.6·c beyond (pairs facing away from each other
    joined by an S-bend). The bounds are these × 1.05; a test repeats the check on other grids.
    """
    c = limit_1pm * np.asarray(chord_m, np.float64)
    ratio = np.full(c.shape, np.inf)
    for upper, bound_ratio in reversed(_PREFILTER_RATIOS):
        ratio[c <= upper] = bound_ratio
    bound: FloatArray = ratio * limit_1pm
    return bound


@dataclass(frozen=True, eq=False)
class Clothoids:
    """Planar clothoids, one per row (arrays of one length n).

    θ(s) = theta0 + kappa0·s + ½·dkappa·s² for s ∈ [0, length]; `valid` is False where no G1
    clothoid was found (coincident points); the other values of such a row are NaN.
    """

    x0_m: FloatArray
    y0_m: FloatArray
    theta0_rad: FloatArray
    kappa0_1pm: FloatArray
    dkappa_1pm2: FloatArray
    length_m: FloatArray
    valid: BoolArray

    def __len__(self) -> int:
        return int(self.x0_m.shape[0])

    @property
    def kappa1_1pm(self) -> FloatArray:
        """Curvature at the end (1/m)."""
        result: FloatArray = self.kappa0_1pm + self.dkappa_1pm2 * self.length_m
        return result

    @property
    def max_curvature_1pm(self) -> FloatArray:
        """Largest |κ| along each clothoid (1/m): at one of its ends, κ being linear in s."""
        result: FloatArray = np.maximum(np.abs(self.kappa0_1pm), np.abs(self.kappa1_1pm))
        return result

    @property
    def turn_rad(self) -> FloatArray:
        """Total heading change θ(L) − θ0 (rad), signed, counter-clockwise positive."""
        length = self.length_m
        result: FloatArray = self.kappa0_1pm * length + 0.5 * self.dkappa_1pm2 * length * length
        return result

    def subset(self, rows: BoolArray | IntArray) -> Clothoids:
        """The clothoids of the selected rows (a mask or indices)."""
        return Clothoids(
            self.x0_m[rows],
            self.y0_m[rows],
            self.theta0_rad[rows],
            self.kappa0_1pm[rows],
            self.dkappa_1pm2[rows],
            self.length_m[rows],
            self.valid[rows],
        )


def _fresnel_xy(
    a: FloatArray, b: FloatArray, c: FloatArray, t: FloatArray, w: FloatArray, *, derivative: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """X = ∫₀¹ cos(a t² + b t + c) dt, Y = ∫₀¹ sin(…) dt and, if asked, ∫ (t² − t) cos(…) dt
    (∂Y/∂A in the fit's parametrisation), per row, by the quadrature rule (t, w)."""
    phase = a[:, None] * t**2 + b[:, None] * t + c[:, None]
    cos_phase = np.cos(phase)
    x = cos_phase @ w
    y = np.sin(phase) @ w
    dy = cos_phase @ (w * (t**2 - t)) if derivative else np.empty(0)
    return x, y, dy


def _solve_a(
    phi0: FloatArray, delta: FloatArray, rule: tuple[FloatArray, FloatArray, float]
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Newton on A for Y(A) = 0 from Bertolazzi & Frego's guess: (A, X(A), solved), solved
    False where Newton did not converge or the phase is too steep for the rule."""
    t, w, max_slope = rule
    phi1 = phi0 + delta
    a = (phi0 + phi1) * (_GUESS_C1 + _GUESS_C2 * phi0 * phi1 + _GUESS_C3 * (phi0**2 + phi1**2))
    active = np.arange(a.shape[0])
    converged = np.zeros(a.shape, np.bool_)
    for _ in range(_FIT_MAX_ITERATIONS):
        if active.size == 0:
            break
        aa = a[active]
        _, g, dg = _fresnel_xy(aa, delta[active] - aa, phi0[active], t, w, derivative=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = g / dg
        bad = ~np.isfinite(step)
        step[bad] = 0.0
        a[active] = aa - step
        done = (np.abs(step) < _FIT_TOLERANCE_RAD) & ~bad
        converged[active[done]] = True
        active = active[~done & ~bad]
    x_integral, _, _ = _fresnel_xy(a, delta - a, phi0, t, w, derivative=False)
    slope = np.abs(delta - a) + 2.0 * np.abs(a)
    solved = converged & (slope <= max_slope) & (x_integral > 0.0)
    return a, x_integral, solved


def fit_g1(
    x0_m: ArrayLike,
    y0_m: ArrayLike,
    theta0_rad: ArrayLike,
    x1_m: ArrayLike,
    y1_m: ArrayLike,
    theta1_rad: ArrayLike,
) -> Clothoids:
    """The G1 Hermite clothoid of each pose pair (arrays of one shape, flattened), vectorised.

    In the chord frame (length d, angles φ0, φ1 to the chord, δ = φ1 − φ0) the clothoid is
    θ(t) = φ0 + (δ − A)·t + A·t² over t ∈ [0, 1]; A solves Y(A) = ∫₀¹ sin θ(t) dt = 0 (the end
    lies on the chord), found by Newton from Bertolazzi & Frego's guess; then
    L = d / ∫₀¹ cos θ(t) dt, κ0 = (δ − A)/L, dk = 2A/L². Pairs that do not converge, or whose
    phase is too steep for the quadrature, are solved by `fit_g1_reference` (pyclothoids).
    Coincident points give a row with `valid` False.
    """
    x0 = np.asarray(x0_m, np.float64).ravel()
    y0 = np.asarray(y0_m, np.float64).ravel()
    th0 = np.asarray(theta0_rad, np.float64).ravel()
    x1 = np.asarray(x1_m, np.float64).ravel()
    y1 = np.asarray(y1_m, np.float64).ravel()
    th1 = np.asarray(theta1_rad, np.float64).ravel()
    chord, _, phi0, phi1 = chord_angles(x0, y0, th0, x1, y1, th1)
    delta = phi1 - phi0
    a = np.zeros(x0.shape)
    x_integral = np.zeros(x0.shape)
    good = np.zeros(x0.shape, np.bool_)
    pending = np.flatnonzero(chord > 0.0)
    for rule in _FIT_RULES:
        if pending.size == 0:
            break
        a_rule, x_rule, solved = _solve_a(phi0[pending], delta[pending], rule)
        done = pending[solved]
        a[done], x_integral[done], good[done] = a_rule[solved], x_rule[solved], True
        pending = pending[~solved]
    with np.errstate(divide="ignore", invalid="ignore"):
        length = np.where(good, chord / np.where(good, x_integral, 1.0), np.nan)
        kappa0 = (delta - a) / length
        dkappa = 2.0 * a / (length * length)
    result = Clothoids(x0, y0, th0, kappa0, dkappa, length, good)
    if pending.size:
        rows = pending
        reference = fit_g1_reference(x0[rows], y0[rows], th0[rows], x1[rows], y1[rows], th1[rows])
        result.kappa0_1pm[rows] = reference.kappa0_1pm
        result.dkappa_1pm2[rows] = reference.dkappa_1pm2
        result.length_m[rows] = reference.length_m
        result.valid[rows] = reference.valid
    return result


def fit_g1_reference(
    x0_m: ArrayLike,
    y0_m: ArrayLike,
    theta0_rad: ArrayLike,
    x1_m: ArrayLike,
    y1_m: ArrayLike,
    theta1_rad: ArrayLike,
) -> Clothoids:
    """The G1 Hermite clothoid of each pose pair by `pyclothoids.Clothoid.G1Hermite`, one Python
    call per pair (the reference and fallback of `fit_g1`). A pair it refuses (coincident
    points) gives a row with `valid` False."""
    from pyclothoids import Clothoid

    x0 = np.asarray(x0_m, np.float64).ravel()
    y0 = np.asarray(y0_m, np.float64).ravel()
    th0 = np.asarray(theta0_rad, np.float64).ravel()
    x1 = np.asarray(x1_m, np.float64).ravel()
    y1 = np.asarray(y1_m, np.float64).ravel()
    th1 = np.asarray(theta1_rad, np.float64).ravel()
    n = x0.shape[0]
    kappa0 = np.full(n, np.nan)
    dkappa = np.full(n, np.nan)
    length = np.full(n, np.nan)
    valid = np.zeros(n, np.bool_)
    for k in range(n):
        try:
            parameters = Clothoid.G1Hermite(x0[k], y0[k], th0[k], x1[k], y1[k], th1[k]).Parameters
        except RuntimeError:
            continue  # coincident points: "Negative length L = 0"
        kappa0[k], dkappa[k], length[k] = parameters[3], parameters[4], parameters[5]
        valid[k] = length[k] > 0.0
    return Clothoids(x0, y0, th0, kappa0, dkappa, length, valid)


@dataclass(frozen=True, eq=False)
class ClothoidSamples:
    """Samples along many clothoids, concatenated: clothoid k owns rows
    `offsets[k]:offsets[k + 1]`, from s = 0 to s = L inclusive, evenly spaced."""

    x_m: FloatArray
    y_m: FloatArray
    heading_rad: FloatArray
    s_m: FloatArray
    offsets: IntArray

    @property
    def owner(self) -> IntArray:
        """Index of the clothoid of each sample."""
        counts = np.diff(self.offsets)
        owner: IntArray = np.repeat(np.arange(counts.shape[0]), counts)
        return owner

    def of(self, k: int) -> FloatArray:
        """(N, 3) x (m), y (m), heading (rad) of clothoid k."""
        rows = slice(int(self.offsets[k]), int(self.offsets[k + 1]))
        return np.stack([self.x_m[rows], self.y_m[rows], self.heading_rad[rows]], axis=1)


def sample_clothoids(clothoids: Clothoids, step_m: float) -> ClothoidSamples:
    """Samples every ≤ `step_m` along each (valid) clothoid, both ends included.

    Clothoid k gets max(2, ⌈L/step⌉ + 1) samples at even spacing. Headings are exact; positions
    integrate cos θ and sin θ between consecutive samples by Gauss–Legendre (3 to 16 nodes,
    from the largest turn between two samples; accurate to ~1e-10 m up to 4 rad per step).

    Raises:
        ValueError: `step_m` ≤ 0 or an invalid clothoid among the rows.
    """
    if not step_m > 0.0:
        raise ValueError(f"step_m must be > 0, not {step_m}")
    if not np.all(clothoids.valid):
        raise ValueError("cannot sample an invalid clothoid")
    length = clothoids.length_m
    counts = np.maximum(2, np.ceil(length / step_m - 1e-9).astype(np.intp) + 1)
    offsets = np.zeros(counts.shape[0] + 1, np.intp)
    np.cumsum(counts, out=offsets[1:])
    owner = np.repeat(np.arange(counts.shape[0]), counts)
    index = np.arange(offsets[-1]) - offsets[owner]
    spacing = length / (counts - 1)
    s = index * spacing[owner]
    kappa0 = clothoids.kappa0_1pm[owner]
    dkappa = clothoids.dkappa_1pm2[owner]
    theta0 = clothoids.theta0_rad[owner]
    heading = theta0 + kappa0 * s + 0.5 * dkappa * s * s
    # Position increments over the interval ending at each sample (0 at each clothoid's start),
    # by the first rule that holds the largest turn over one interval (the last one beyond).
    turn = float((clothoids.max_curvature_1pm * spacing).max()) if spacing.size else 0.0
    t, w, _ = next((rule for rule in _PATH_RULES if turn <= rule[2]), _PATH_RULES[-1])
    h = spacing[owner]
    u = (s - h)[:, None] + h[:, None] * t
    theta = theta0[:, None] + kappa0[:, None] * u + 0.5 * dkappa[:, None] * u * u
    dx = (np.cos(theta) @ w) * h
    dy = (np.sin(theta) @ w) * h
    first = offsets[:-1]
    dx[first] = 0.0
    dy[first] = 0.0
    x = np.cumsum(dx)
    y = np.cumsum(dy)
    x += (clothoids.x0_m - x[first])[owner]
    y += (clothoids.y0_m - y[first])[owner]
    return ClothoidSamples(x, y, heading, s, offsets)


@dataclass(frozen=True, eq=False)
class EdgeCosts:
    """Per edge: distance driven along the surface (m), time (s) and energy (J)."""

    length_m: FloatArray
    time_s: FloatArray
    energy_j: FloatArray


def edge_costs(
    samples: ClothoidSamples, z_m: FloatArray, speed_mps: float, power_model: PowerModel
) -> EdgeCosts:
    """Length, time and energy of each sampled edge at a constant speed, by the paper's power
    model (§4.3) between consecutive samples.

    Between two samples Δs apart horizontally whose body heights differ by Δz (the relaxed
    height under the body centre, `z_m`, one per sample), the robot climbs at ε = atan2(Δz, Δs)
    (uphill positive) over a surface distance √(Δs² + Δz²), taking that over v seconds at power
    P(v, ε): E = Σ P·√(Δs² + Δz²)/v. The length is the distance along the surface (longer than
    the plan view by 1/cos ε: 0.55 % at 6°), the time is length/v.

    Raises:
        ValueError: `speed_mps` ≤ 0 or `z_m` not one value per sample.
    """
    if not speed_mps > 0.0:
        raise ValueError(f"speed_mps must be > 0, not {speed_mps}")
    z = np.asarray(z_m, np.float64)
    if z.shape != samples.x_m.shape:
        raise ValueError(f"z_m must hold one height per sample, not shape {z.shape}")
    ds = np.diff(samples.s_m)
    dz = np.diff(z)
    # An interval that crosses into the next edge is not driven: drop it from the sums.
    last = samples.offsets[1:-1] - 1
    driven = np.ones(ds.shape[0], np.bool_)
    driven[last] = False
    surface = np.where(driven, np.hypot(ds, dz), 0.0)
    slope = np.arctan2(dz, np.where(driven, ds, 1.0))
    energy = power_model.power_array_w(speed_mps, slope) * surface / speed_mps
    starts = samples.offsets[:-1]
    length = np.add.reduceat(surface, starts) if surface.size else np.zeros(starts.shape[0])
    energy_sum = np.add.reduceat(energy, starts) if energy.size else np.zeros(starts.shape[0])
    return EdgeCosts(length, length / speed_mps, energy_sum)


def path_curvature_1pm(xy_m: ArrayLike) -> FloatArray:
    """Signed curvature (1/m) of a polyline at each interior vertex (N − 2 values): the Menger
    curvature of each three consecutive points, 4·area / (|ab|·|bc|·|ca|), left turns positive.
    For checks on sampled paths; on a clothoid sampled every h it is κ(s) to O(h²)."""
    points = np.asarray(xy_m, np.float64)
    a, b, c = points[:-2], points[1:-1], points[2:]
    ab, bc, ca = b - a, c - b, a - c
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    denominator = (
        np.linalg.norm(ab, axis=1) * np.linalg.norm(bc, axis=1) * np.linalg.norm(ca, axis=1)
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature: FloatArray = np.where(denominator > 0, 2.0 * cross / denominator, 0.0)
    return curvature
