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
