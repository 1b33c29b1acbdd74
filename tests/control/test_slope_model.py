"""The slope model (`control/vehicle_model.apply_slope`): identity on flat ground, climbing
slips, descending never outruns the wheels, side slopes creep downhill, rest stays at rest."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from control.vehicle_model import (
    NO_SLIP,
    SlipParameters,
    SlopeParameters,
    apply_slip,
    apply_slope,
)
from swagbot_hw.config import load_config
from swagbot_hw.config.planning import EnergySettings
from swagbot_hw.config.sim import VehicleSimSettings
from swagbot_hw.errors import ConfigError

SLOPE = SlopeParameters()
SIX_DEG_TAN = math.tan(math.radians(6.0))
finite = st.floats(-3.0, 3.0, allow_nan=False)


def expected_keep(tan_along: float, slip: SlipParameters = NO_SLIP) -> float:
    """(1 − s)/(1 − s_l) of the module docstring, written out independently."""
    net = SLOPE.traction_coeff - SLOPE.rolling_resistance_coeff
    total = slip.longitudinal_ratio - SLOPE.traction_slip_coeff * math.log(1.0 - tan_along / net)
    total = min(1.0, max(0.0, total))
    return (1.0 - total) / (1.0 - slip.longitudinal_ratio)


def world_velocity(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx - s * vy, s * vx + c * vy


# --- flat ground and rest -----------------------------------------------------------------------


@given(finite, finite, finite, st.floats(-math.pi, math.pi))
def test_zero_gradient_returns_the_input_exactly(
    vx: float, vy: float, w: float, yaw: float
) -> None:
    twist = apply_slip(vx, vy, w, SlipParameters(0.05, 0.05, 0.3))
    assert apply_slope(*twist, 0.0, 0.0, yaw, SLOPE, SlipParameters(0.05, 0.05, 0.3)) == twist


@pytest.mark.parametrize("yaw_rate_radps", [0.0, 0.4, -0.4])
@pytest.mark.parametrize("uphill_deg", [0.0, 45.0, 90.0, 180.0, 270.0])
def test_standstill_stays_still_on_six_degrees(yaw_rate_radps: float, uphill_deg: float) -> None:
    gradient_x = SIX_DEG_TAN * math.cos(math.radians(uphill_deg))
    gradient_y = SIX_DEG_TAN * math.sin(math.radians(uphill_deg))
    twist = (0.0, 0.0, yaw_rate_radps)
    assert apply_slope(*twist, gradient_x, gradient_y, 0.3, SLOPE) == twist


def test_static_friction_holds_the_body_on_the_papers_terrain() -> None:
    # At rest on 6°: the downhill pull m·g·sin 6° (0.10 m·g) is far below what the ground
    # holds, μ_t·m·g·cos 6° (0.60 m·g); sliding would start past atan 0.6 ≈ 31°.
    assert SLOPE.holds_at_rest(SIX_DEG_TAN)
    assert SLOPE.holds_at_rest(-SIX_DEG_TAN)
    assert not SLOPE.holds_at_rest(math.tan(math.radians(35.0)))


def test_the_effect_vanishes_with_the_speed() -> None:
    vx, vy, _ = apply_slope(1e-6, 0.0, 0.0, SIX_DEG_TAN, SIX_DEG_TAN, 0.0, SLOPE)
    assert vx == pytest.approx(1e-6, rel=0.05)
    assert abs(vy) < 1e-7


# --- along the track --------------------------------------------------------------------------


@pytest.mark.parametrize("slope_deg", [1.0, 3.0, 6.0])
def test_uphill_slows_by_the_traction_law(slope_deg: float) -> None:
    tan_along = math.tan(math.radians(slope_deg))
    slip = SlipParameters(0.05, 0.05, 0.3)
    yaw = 0.7  # climbing along the body's heading, whatever it is
    gradient = (tan_along * math.cos(yaw), tan_along * math.sin(yaw))
    vx, vy, w = apply_slope(0.95, 0.0, 0.095, *gradient, yaw, SLOPE, slip)
    keep = expected_keep(tan_along, slip)
    assert keep < 1.0
    assert vx == pytest.approx(0.95 * keep * math.cos(math.radians(slope_deg)), rel=1e-12)
    assert vy == pytest.approx(0.0, abs=1e-12)
    assert w == pytest.approx(0.095 * keep, rel=1e-12)


def test_steeper_climbs_slow_more_and_six_degrees_costs_a_few_percent() -> None:
    speeds = [
        apply_slope(1.0, 0.0, 0.0, math.tan(math.radians(d)), 0.0, 0.0, SLOPE)[0]
        for d in (0.0, 2.0, 4.0, 6.0)
    ]
    assert speeds == sorted(speeds, reverse=True)
    # Default grass: 6° adds 2.2 points of slip and 0.55 % of projection onto the horizontal.
    assert speeds[-1] == pytest.approx(0.9725, abs=0.002)


@pytest.mark.parametrize("base_slip_ratio", [0.0, 0.05, 0.3])
@pytest.mark.parametrize("slope_deg", [-0.5, -3.0, -6.0])
def test_downhill_never_faster_than_the_wheels(base_slip_ratio: float, slope_deg: float) -> None:
    slip = SlipParameters(base_slip_ratio, 0.0, 0.0)
    wheels_mps = 1.0  # the kinematic speed the wheels give
    slipped = apply_slip(wheels_mps, 0.0, 0.0, slip)
    gradient_x = math.tan(math.radians(slope_deg))
    vx, _, _ = apply_slope(*slipped, gradient_x, 0.0, 0.0, SLOPE, slip)
    assert vx <= wheels_mps
    surface_mps = vx / math.cos(math.radians(slope_deg))
    assert surface_mps <= wheels_mps + 1e-12
    if base_slip_ratio > 0.0:  # descending reduces the slip a little: faster than on flat
        assert surface_mps > slipped[0]
        assert surface_mps - slipped[0] < 0.03


def test_reversing_up_a_slope_also_climbs() -> None:
    # The slope that counts is along the motion: backing up with the hill behind the body.
    vx, _, _ = apply_slope(-1.0, 0.0, 0.0, -SIX_DEG_TAN, 0.0, 0.0, SLOPE)
    assert -vx == pytest.approx(expected_keep(SIX_DEG_TAN) * math.cos(math.radians(6.0)))


def test_crabbing_uphill_is_climbing_too() -> None:
    # A swerve body moving sideways (body y) up a slope rising along world y at yaw 0.
    vx, vy, _ = apply_slope(0.0, 1.0, 0.0, 0.0, SIX_DEG_TAN, 0.0, SLOPE)
    assert vx == pytest.approx(0.0, abs=1e-12)
    assert vy == pytest.approx(expected_keep(SIX_DEG_TAN) * math.cos(math.radians(6.0)))


def test_traction_used_up_stalls_the_body() -> None:
    weak = SlopeParameters(traction_coeff=0.15)  # net traction 0.073 < tan 6° = 0.105
    assert apply_slope(1.0, 0.2, 0.3, SIX_DEG_TAN, 0.0, 0.0, weak) == (0.0, 0.0, 0.0)


# --- across the track ----------------------------------------------------------------------------


@pytest.mark.parametrize("yaw_rad", [0.0, 0.9, math.pi / 2, 2.5, -2.0])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_side_slope_drifts_downhill(yaw_rad: float, side: float) -> None:
    # The ground rises to the left (side = 1) or right of the travel direction.
    left = (math.cos(yaw_rad + math.pi / 2), math.sin(yaw_rad + math.pi / 2))
    gradient = (side * SIX_DEG_TAN * left[0], side * SIX_DEG_TAN * left[1])
    vx, vy, w = apply_slope(1.0, 0.0, 0.0, *gradient, yaw_rad, SLOPE)
    assert vx == pytest.approx(1.0, abs=1e-12)  # no climb along the contour
    assert w == 0.0
    creep_mps = SLOPE.side_creep_ratio * 1.0 * math.sin(math.radians(6.0))
    assert vy == pytest.approx(-side * creep_mps, rel=1e-12)
    east, north = world_velocity(0.0, vy, yaw_rad)
    assert east * gradient[0] + north * gradient[1] < 0.0  # downhill
    assert creep_mps == pytest.approx(0.0209, abs=1e-4)  # 2 cm/s at 1 m/s on 6°


def test_side_creep_grows_with_the_speed() -> None:
    slow = apply_slope(0.5, 0.0, 0.0, 0.0, SIX_DEG_TAN, 0.0, SLOPE)[1]
    fast = apply_slope(1.5, 0.0, 0.0, 0.0, SIX_DEG_TAN, 0.0, SLOPE)[1]
    assert fast == pytest.approx(3.0 * slow)


def test_zero_coefficients_leave_only_the_horizontal_projection() -> None:
    off = SlopeParameters(traction_slip_coeff=0.0, side_creep_ratio=0.0)
    gradient = (SIX_DEG_TAN, SIX_DEG_TAN)
    vx, vy, w = apply_slope(1.0, 0.0, 0.2, *gradient, 0.0, off)
    assert (vx, vy, w) == pytest.approx((math.cos(math.radians(6.0)), 0.0, 0.2))


# --- parameters and config ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "field",
    ["traction_coeff", "rolling_resistance_coeff", "traction_slip_coeff", "side_creep_ratio"],
)
@pytest.mark.parametrize("value", [-0.1, math.nan, math.inf])
def test_bad_parameters_raise_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SlopeParameters(**{field: value})


def test_traction_must_exceed_the_rolling_resistance() -> None:
    with pytest.raises(ValueError, match=r"traction_coeff 0\.05 is not above rolling_resistance"):
        SlopeParameters(traction_coeff=0.05, rolling_resistance_coeff=0.0767)


def test_config_defaults_are_the_models() -> None:
    settings, energy = VehicleSimSettings(), EnergySettings()
    assert (
        SlopeParameters(
            settings.traction_coeff,
            energy.rolling_friction_coeff,
            settings.traction_slip_coeff,
            settings.side_creep_ratio,
        )
        == SlopeParameters()
    )


@pytest.mark.parametrize(
    ("key", "value", "allowed"),
    [
        ("traction_coeff", "0.05", "0.1 ≤ value ≤ 1.5"),
        ("traction_coeff", "2.0", "0.1 ≤ value ≤ 1.5"),
        ("traction_slip_coeff", "-0.1", "0 ≤ value ≤ 1"),
        ("side_creep_ratio", "2.5", "0 ≤ value ≤ 2"),
    ],
)
def test_config_rejects_a_slope_setting_out_of_range(
    write_toml, key: str, value: str, allowed: str
) -> None:
    path: Path = write_toml("a.toml", f"[sim.vehicle]\n{key} = {value}\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    (problem,) = caught.value.problems
    assert (problem.path, problem.allowed) == (f"sim.vehicle.{key}", allowed)
