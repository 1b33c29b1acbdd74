"""The planar motion model with wheel slip, shared by the bench plant and the RHEC tracker.

The modules' measured steering and wheel speeds give a kinematic body twist (swerve odometry,
`control/swerve.py`). On grass the body does not quite do that; three slip parameters turn
the kinematic twist (vx, vy, ω) into the body's actual motion:

- `longitudinal_ratio` s_l ∈ [0, 1): every wheel's ground speed falls short by that fraction,
  so the whole twist scales by (1 − s_l);
- `yaw_ratio` s_ψ ∈ [0, 1): the body turns that fraction less than the wheels say
  (understeer), on top of s_l;
- `lateral_s` c ≥ 0 (s): under a lateral acceleration a = v_x·ω the body slides outwards at
  c·a (m/s), i.e. vy_actual = (1 − s_l)·vy − c·v_x·ω.

      vx_a = (1 − s_l)·vx
      ω_a  = (1 − s_l)(1 − s_ψ)·ω
      vy_a = (1 − s_l)·vy − c·vx_a·ω_a

Poses integrate the actual twist in the local frame exactly for constant twist over a step
(an arc), so the model has no integration drift at the tracker's rates.

The Ackermann form (the paper's simulated platform, used by RHEC): inputs speed v and a
yaw rate ω = v·tan δ / L, with the body's lateral velocity fixed by the rear-axle constraint
vy = −ω·x_rear (swerve's `ackermann` mode does the same).

Slope (`apply_slope`, `SlopeParameters`): on terrain of ENU gradient ∇h = (∂h/∂x, ∂h/∂y)
the slipped twist changes once more. ∇h is turned into the body frame with the yaw and split
along the direction of travel û = (vx, vy)/|v| (the motion, not the body axis: a swerve body
crabs and reverses) into tan ε = ∇h_b·û (along track, uphill positive, as `sim/energy.py`)
and tan φ = ∇h_b·n̂ (across it, n̂ = û turned +90°, rising to the left positive):

- **along track, traction.** Holding the body on the slope takes a tractive force
  m·g·(sin ε + μ_r cos ε) out of a capacity μ_t·m·g·cos ε (μ_t the traction coefficient,
  μ_r the rolling resistance `planning.energy.rolling_friction_coeff`): the traction
  reserve 1 − (tan ε + μ_r)/μ_t shrinks by tan ε/μ_t ≈ sin ε/μ_t climbing and grows
  descending. With the Janosi–Hanamoto shear law F/F_max = 1 − exp(−s/κ) (Wong, *Theory of
  Ground Vehicles*; κ = K/l, shear deformation modulus over contact length) the slip that
  changes is

      Δs = −κ·ln(1 − tan ε/(μ_t − μ_r))

  on top of the flat-ground `longitudinal_ratio` s_l (which also holds what does not depend
  on traction: rolling radius, grass deformation). The total s = s_l + Δs is clamped to
  [0, 1]: descending reduces the slip but the body never outruns its wheels (braking slip is
  not modelled), and where the reserve is used up (tan ε ≥ μ_t − μ_r) the wheels spin and
  the body stalls. The whole twist scales by (1 − s)/(1 − s_l) (every wheel slips), and the
  surface speed projects onto the horizontal plane the pose lives in: × cos ε.
- **across track, creep.** The tyres hold the downhill force m·g·sin φ with a slip angle
  α = m·g·sin φ/C_α (C_α the four tyres' cornering stiffness), so the body creeps downhill
  across its track at c·|v|·sin φ (m/s), c = m·g/C_α (`side_creep_ratio`).
- **at rest nothing moves**: the creep and the slip scale with the speed; turning on the
  spot has no direction of travel and is left alone. That is static friction holding: the
  body stays put where tan(slope) ≤ μ_t (`SlopeParameters.holds_at_rest`), 31° for μ_t = 0.6
  and far beyond the paper's ≤ 6° terrain. Sliding on steeper ground is not modelled.

At zero gradient the input is returned unchanged (bit for bit). Cost: some twenty float
operations, two square roots and a logarithm (the plant calls it at 100 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SlipParameters:
    """How the body's motion falls short of the wheels' (see the module docstring)."""

    longitudinal_ratio: float = 0.0
    yaw_ratio: float = 0.0
    lateral_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.longitudinal_ratio < 1.0:
            raise ValueError(f"longitudinal_ratio {self.longitudinal_ratio} not in [0, 1)")
        if not 0.0 <= self.yaw_ratio < 1.0:
            raise ValueError(f"yaw_ratio {self.yaw_ratio} not in [0, 1)")
        if not self.lateral_s >= 0.0:  # also refuses nan
            raise ValueError(f"lateral_s {self.lateral_s} is negative")


NO_SLIP = SlipParameters()


@dataclass(frozen=True)
class SlopeParameters:
    """How the terrain's slope changes the body's motion (see the module docstring).

    Raises:
        ValueError: a coefficient that is negative, not finite, or a traction coefficient not
            above the rolling resistance (the robot could not roll on flat ground); the
            message names the field.
    """

    traction_coeff: float = 0.6
    """μ_t: the most tractive force the wheels get from the ground over the normal load."""
    rolling_resistance_coeff: float = 0.0767
    """μ_r: rolling resistance over normal load (`planning.energy.rolling_friction_coeff`)."""
    traction_slip_coeff: float = 0.1
    """κ = K/l of the shear law: how fast slip grows as the traction reserve shrinks."""
    side_creep_ratio: float = 0.2
    """c = m·g/C_α: downhill creep (m/s) per m/s of speed per unit sine of the side slope."""

    def __post_init__(self) -> None:
        for name in (
            "traction_coeff",
            "rolling_resistance_coeff",
            "traction_slip_coeff",
            "side_creep_ratio",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):  # also refuses nan
                raise ValueError(f"{name} {value} is negative or not finite")
        if not self.traction_coeff > self.rolling_resistance_coeff:
            raise ValueError(
                f"traction_coeff {self.traction_coeff} is not above rolling_resistance_coeff "
                f"{self.rolling_resistance_coeff}: no traction left to roll on flat ground"
            )

    def holds_at_rest(self, slope_tan: float) -> bool:
        """Whether static friction holds the body at rest on a slope of tangent `slope_tan`
        (rise over run, e.g. `Heightmap.max_slope_tan`): |tan| ≤ μ_t."""
        return abs(slope_tan) <= self.traction_coeff


def apply_slope(
    vx_mps: float,
    vy_mps: float,
    yaw_rate_radps: float,
    gradient_x: float,
    gradient_y: float,
    yaw_rad: float,
    slope: SlopeParameters,
    slip: SlipParameters = NO_SLIP,
) -> tuple[float, float, float]:
    """The body's twist (vx, vy, ω) on terrain of ENU gradient (∂h/∂x, ∂h/∂y) (m/m).

    Args:
        vx_mps, vy_mps, yaw_rate_radps: the twist after `apply_slip` with `slip` (body frame).
        gradient_x, gradient_y: the terrain's gradient under the body, east and north.
        yaw_rad: the body's yaw (x axis from east, counter-clockwise).
        slope: the slope model's parameters.
        slip: the flat-ground slip already applied (its `longitudinal_ratio` is the floor
            the slope's slip adds to: the body never moves faster than its wheels).

    Returns:
        The twist with the slope's slip, horizontal projection and downhill creep; the input
        unchanged at zero gradient or at rest.
    """
    speed = math.hypot(vx_mps, vy_mps)
    if speed == 0.0 or (gradient_x == 0.0 and gradient_y == 0.0):
        return vx_mps, vy_mps, yaw_rate_radps
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    gradient_bx = c * gradient_x + s * gradient_y
    gradient_by = -s * gradient_x + c * gradient_y
    ux, uy = vx_mps / speed, vy_mps / speed
    tan_along = gradient_bx * ux + gradient_by * uy
    tan_cross = gradient_by * ux - gradient_bx * uy  # rising to the left of travel: positive
    base = slip.longitudinal_ratio
    reserve = 1.0 - tan_along / (slope.traction_coeff - slope.rolling_resistance_coeff)
    if reserve <= 0.0:
        total = 1.0  # the traction is used up: the wheels spin, the body stalls
    else:
        total = min(1.0, max(0.0, base - slope.traction_slip_coeff * math.log(reserve)))
    keep = (1.0 - total) / (1.0 - base)
    along = keep / math.sqrt(1.0 + tan_along * tan_along)  # surface speed → horizontal
    vx, vy = along * vx_mps, along * vy_mps
    # Downhill across the track (−n̂ = (uy, −ux)) at c·|v|·sin φ.
    creep = slope.side_creep_ratio * keep * speed * tan_cross / math.sqrt(1.0 + tan_cross**2)
    return vx + creep * uy, vy - creep * ux, keep * yaw_rate_radps


def apply_slip(
    vx_mps: float, vy_mps: float, yaw_rate_radps: float, slip: SlipParameters
) -> tuple[float, float, float]:
    """The body's actual twist (vx, vy, ω) for the wheels' kinematic twist."""
    keep = 1.0 - slip.longitudinal_ratio
    vx = keep * vx_mps
    w = keep * (1.0 - slip.yaw_ratio) * yaw_rate_radps
    vy = keep * vy_mps - slip.lateral_s * vx * w
    return vx, vy, w


def integrate_pose(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    vx_mps: float,
    vy_mps: float,
    yaw_rate_radps: float,
    dt_s: float,
) -> tuple[float, float, float]:
    """The pose after driving a constant body twist for `dt_s` (exact arc integration)."""
    dyaw = yaw_rate_radps * dt_s
    if abs(dyaw) < 1e-9:
        sin_term, cos_term = dt_s, 0.5 * yaw_rate_radps * dt_s * dt_s
    else:
        sin_term = math.sin(dyaw) / yaw_rate_radps
        cos_term = (1.0 - math.cos(dyaw)) / yaw_rate_radps
    # Body-frame displacement of an arc: (vx·sin_term − vy·cos_term, vx·cos_term + vy·sin_term).
    dx_body = vx_mps * sin_term - vy_mps * cos_term
    dy_body = vx_mps * cos_term + vy_mps * sin_term
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        x_m + c * dx_body - s * dy_body,
        y_m + s * dx_body + c * dy_body,
        math.remainder(yaw_rad + dyaw, math.tau),
    )


def ackermann_twist(
    speed_mps: float, steer_angle_rad: float, wheelbase_m: float, rear_axle_x_m: float
) -> tuple[float, float, float]:
    """Body twist (vx, vy, ω) of the Ackermann model for speed and bicycle steering angle."""
    w = speed_mps * math.tan(steer_angle_rad) / wheelbase_m
    return speed_mps, -w * rear_axle_x_m, w
