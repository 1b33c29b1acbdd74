"""The paper's power model of motion (§4.3, Eq. ptmass2) and the slope along travel.

    P = (sin ε + μ cos ε) · m · g · v + P_static

with v the speed (m/s), ε the slope of the terrain along the direction of motion (rad), m the
platform mass (`robot.mass_kg`), μ the rolling friction coefficient and P_static the static
power draw of computers, sensors and actuators (`planning.energy`). Pure maths, no I/O.

Conventions (also in `docs/metrics.md`):

- **Sign of ε: uphill positive.** ε is the angle of the path above the horizontal along the
  direction of travel: ε > 0 climbing, ε < 0 descending. A terrain gradient ∇h = (∂h/∂x,
  ∂h/∂y) and a unit direction u give tan ε = ∇h · u (`slope_along_rad`).
- **v is a speed (≥ 0).** The direction of travel is carried by ε, never by the sign of v;
  a negative speed is taken by its magnitude (a robot reversing up a hill still climbs: pass
  the slope along its velocity, not along its heading).
- **Downhill: the paper's equation as is.** Below ε = −atan μ (−4.39° for μ = 0.0767) the
  motion term (sin ε + μ cos ε)·m·g·v is negative and P falls below P_static. The paper
  (§4.3) states the equation without a floor, calls it the "learnt energy cost of motion
  model" fitted to measured draw (Wallace et al.), and uses it unchanged both for the
  planner's edge costs and for the trial metric (J/m), so the metric module follows it
  exactly. There is no regeneration limit in the model; `clamp_motion_at_zero=True` is the
  conservative alternative (no energy recovered: the motion part is floored at 0 W, P ≥
  P_static) for a study that wants it. Within the paper's terrain (no slope over 6°) the
  total stays positive at any realistic speed: at −6° and 1 m/s, P = 203 − 61 = 142 W.
  (The bench BMS emulator floors the *total* at 0 W, which only matters on slopes far
  steeper than the paper's.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from swagbot_hw.errors import SwagbotError

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike


class EnergyModelError(SwagbotError, ValueError):
    """Power model constants that cannot describe a robot (non-positive mass, NaN, …)."""


class EnergySettingsLike(Protocol):
    """What `power_model_from_settings` reads: `swagbot_hw.config.planning.EnergySettings`."""

    @property
    def rolling_friction_coeff(self) -> float: ...

    @property
    def static_power_w(self) -> float: ...

    @property
    def gravity_mps2(self) -> float: ...


def power_w(
    speed_mps: ArrayLike,
    slope_rad: ArrayLike,
    mass_kg: float,
    rolling_friction_coeff: float,
    static_power_w: float,
    gravity_mps2: float,
    *,
    clamp_motion_at_zero: bool = False,
) -> FloatArray:
    """Instantaneous power draw P (W) of the paper's model, broadcast over speed and slope.

    Args:
        speed_mps: speed v (m/s); its magnitude is used.
        slope_rad: slope ε along the direction of travel (rad), uphill positive.
        mass_kg: platform mass m (kg).
        rolling_friction_coeff: rolling friction coefficient μ (dimensionless).
        static_power_w: static power draw P_static (W).
        gravity_mps2: gravitational acceleration g (m/s²).
        clamp_motion_at_zero: floor the motion term at 0 W (no energy recovered downhill);
            off by default: the paper's equation as is.

    Returns:
        P (W), an array of the broadcast shape of `speed_mps` and `slope_rad` (0-d for scalars).
    """
    speed = np.abs(np.asarray(speed_mps, dtype=np.float64))
    slope = np.asarray(slope_rad, dtype=np.float64)
    motion = (np.sin(slope) + rolling_friction_coeff * np.cos(slope)) * (
        mass_kg * gravity_mps2 * speed
    )
    if clamp_motion_at_zero:
        motion = np.maximum(motion, 0.0)
    result: FloatArray = motion + static_power_w
    return result


def slope_along_rad(
    gradient: tuple[ArrayLike, ArrayLike], direction: tuple[ArrayLike, ArrayLike]
) -> FloatArray:
    """Slope ε (rad) of the terrain along a direction of travel, uphill positive.

    ε = atan(∇h · u), u the unit vector of `direction`: the angle above the horizontal of the
    curve the robot follows on the surface (not the surface's steepest slope, atan |∇h|).

    Args:
        gradient: (∂h/∂x, ∂h/∂y) of the terrain (m/m), e.g. `Heightmap.gradient_at`.
        direction: (dx, dy) of travel in the world frame, any length (a velocity in m/s);
            where it is zero the slope is 0 (a robot at rest has no direction, and its motion
            power is 0 whatever ε is).

    Returns:
        ε (rad), broadcast over the inputs.
    """
    gx = np.asarray(gradient[0], dtype=np.float64)
    gy = np.asarray(gradient[1], dtype=np.float64)
    dx = np.asarray(direction[0], dtype=np.float64)
    dy = np.asarray(direction[1], dtype=np.float64)
    norm = np.hypot(dx, dy)
    safe = np.where(norm > 0.0, norm, 1.0)
    rise = np.where(norm > 0.0, (gx * dx + gy * dy) / safe, 0.0)
    result: FloatArray = np.arctan(rise)
    return result


def slope_along_heading_rad(
    gradient: tuple[ArrayLike, ArrayLike], heading_rad: ArrayLike
) -> FloatArray:
    """Slope ε (rad) along a heading (rad, counter-clockwise from world x), uphill positive.

    Use the velocity direction (`slope_along_rad`) when the robot may move sideways or
    reverse (swerve drive): the model needs the slope along the *motion*, not the body axis.
    """
    heading = np.asarray(heading_rad, dtype=np.float64)
    return slope_along_rad(gradient, (np.cos(heading), np.sin(heading)))


@dataclass(frozen=True)
class PowerModel:
    """The paper's power model with its constants bound; cheap scalar calls for the plant loop."""

    mass_kg: float
    """Platform mass m (kg), `robot.mass_kg` (220.6 kg in the paper)."""
    rolling_friction_coeff: float
    """Rolling friction coefficient μ, `planning.energy.rolling_friction_coeff` (0.0767)."""
    static_power_w: float
    """Static power draw P_static (W), `planning.energy.static_power_w` (203 W)."""
    gravity_mps2: float = 9.81
    """Gravitational acceleration g (m/s²), `planning.energy.gravity_mps2`."""
    clamp_motion_at_zero: bool = False
    """Floor the motion term at 0 W downhill (no regeneration); off = the paper's equation."""

    def power_w(self, speed_mps: float, slope_rad: float) -> float:
        """P (W) for one speed (m/s, magnitude used) and slope along travel (rad, uphill +)."""
        motion = (
            (math.sin(slope_rad) + self.rolling_friction_coeff * math.cos(slope_rad))
            * self.mass_kg
            * self.gravity_mps2
            * abs(speed_mps)
        )
        if self.clamp_motion_at_zero and motion < 0.0:
            motion = 0.0
        return motion + self.static_power_w

    def power_array_w(self, speed_mps: ArrayLike, slope_rad: ArrayLike) -> FloatArray:
        """P (W), vectorised over speeds (m/s) and slopes along travel (rad, uphill +)."""
        return power_w(
            speed_mps,
            slope_rad,
            self.mass_kg,
            self.rolling_friction_coeff,
            self.static_power_w,
            self.gravity_mps2,
            clamp_motion_at_zero=self.clamp_motion_at_zero,
        )

    def power_on_gradient_w(
        self, vx_mps: float, vy_mps: float, gradient_x: float, gradient_y: float
    ) -> float:
        """P (W) from a horizontal world velocity (m/s) on terrain of gradient (∂h/∂x, ∂h/∂y).

        ε is the slope along the velocity; the speed along the surface is the horizontal
        speed divided by cos ε (a horizontal speed under-reads it by 1 − cos ε, 0.55 % at 6°).
        """
        speed_h = math.hypot(vx_mps, vy_mps)
        if speed_h == 0.0:
            return self.power_w(0.0, 0.0)
        rise = (gradient_x * vx_mps + gradient_y * vy_mps) / speed_h
        slope = math.atan(rise)
        return self.power_w(speed_h * math.sqrt(1.0 + rise * rise), slope)


def power_model_from_settings(
    energy: EnergySettingsLike, mass_kg: float, *, clamp_motion_at_zero: bool = False
) -> PowerModel:
    """The power model of a config: `planning.energy` and `robot.mass_kg`.

    Args:
        energy: the `planning.energy` section (`EnergySettings`) or anything with its fields.
        mass_kg: `robot.mass_kg` (kg).
        clamp_motion_at_zero: see `PowerModel.clamp_motion_at_zero`.

    Raises:
        EnergyModelError: when the mass is not positive or a constant is negative or not finite
            (the config validates its own fields; this guards hand-built arguments).
    """
    values = (mass_kg, energy.rolling_friction_coeff, energy.static_power_w, energy.gravity_mps2)
    if not all(math.isfinite(v) for v in values):
        raise EnergyModelError(f"power model constants must be finite, got {values}")
    if mass_kg <= 0.0 or energy.gravity_mps2 <= 0.0:
        raise EnergyModelError(
            f"mass_kg and gravity_mps2 must be > 0, got {mass_kg}, {energy.gravity_mps2}"
        )
    if energy.rolling_friction_coeff < 0.0 or energy.static_power_w < 0.0:
        raise EnergyModelError(
            "rolling_friction_coeff and static_power_w must be ≥ 0, got "
            f"{energy.rolling_friction_coeff}, {energy.static_power_w}"
        )
    return PowerModel(
        mass_kg=mass_kg,
        rolling_friction_coeff=energy.rolling_friction_coeff,
        static_power_w=energy.static_power_w,
        gravity_mps2=energy.gravity_mps2,
        clamp_motion_at_zero=clamp_motion_at_zero,
    )
