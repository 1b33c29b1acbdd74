"""The paper's power model (§4.3): hand-computed values, slope along travel, config helper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swagbot_hw.config.planning import EnergySettings
from swagbot_hw.config.robot import RobotSettings
from swagbot_hw.errors import SwagbotError
from swagbot_hw.sim.energy import (
    EnergyModelError,
    PowerModel,
    power_model_from_settings,
    power_w,
    slope_along_heading_rad,
    slope_along_rad,
)
from swagbot_hw.sim.terrain import Heightmap

# The paper's constants (§4.3), written out here so the tests check the config too.
MASS_KG = 220.6
MU = 0.0767
STATIC_W = 203.0
G = 9.81
PAPER = (MASS_KG, MU, STATIC_W, G)
SIX_DEG = math.radians(6.0)


@pytest.fixture
def model() -> PowerModel:
    return power_model_from_settings(EnergySettings(), RobotSettings().mass_kg)


def test_config_defaults_are_the_paper_constants(model: PowerModel) -> None:
    assert (model.mass_kg, model.rolling_friction_coeff, model.static_power_w) == PAPER[:3]
    assert model.gravity_mps2 == G
    assert model.clamp_motion_at_zero is False


def test_flat_ground_at_1_mps_is_about_369_w() -> None:
    # μ·m·g·v + P_static = 0.0767 · 220.6 · 9.81 · 1 + 203 = 165.985 + 203
    assert float(power_w(1.0, 0.0, *PAPER)) == pytest.approx(368.985, abs=1e-3)


def test_standing_still_draws_the_static_power(model: PowerModel) -> None:
    for slope in (-SIX_DEG, 0.0, SIX_DEG):
        assert model.power_w(0.0, slope) == STATIC_W


def test_six_degrees_uphill() -> None:
    # (sin 6° + μ cos 6°) m g v + 203 = (0.104528 + 0.076280) · 2164.086 + 203 = 594.28 W
    assert float(power_w(1.0, SIX_DEG, *PAPER)) == pytest.approx(594.28, abs=0.01)
    assert float(power_w(0.5, SIX_DEG, *PAPER)) == pytest.approx(203.0 + 391.28 / 2, abs=0.01)


def test_downhill_follows_the_equation_below_static_power() -> None:
    # (−0.104528 + 0.076280) · 2164.086 = −61.13 W: P = 141.87 W < P_static, as the paper's
    # equation gives it (no floor); the clamped variant keeps P_static.
    assert float(power_w(1.0, -SIX_DEG, *PAPER)) == pytest.approx(141.87, abs=0.01)
    clamped = power_w(1.0, -SIX_DEG, *PAPER, clamp_motion_at_zero=True)
    assert float(clamped) == STATIC_W
    # Gentle descents (above −atan μ = −4.39°) still cost motion power, clamped or not.
    gentle = math.radians(-3.0)
    assert float(power_w(1.0, gentle, *PAPER, clamp_motion_at_zero=True)) == pytest.approx(
        float(power_w(1.0, gentle, *PAPER))
    )
    assert float(power_w(1.0, -math.atan(MU), *PAPER)) == pytest.approx(STATIC_W)


def test_power_is_vectorised_and_uses_the_speed_magnitude(model: PowerModel) -> None:
    speeds = np.array([0.0, 0.5, 1.0, 1.5])
    slopes = np.array([[-SIX_DEG], [0.0], [SIX_DEG]])
    grid = power_w(speeds, slopes, *PAPER)
    assert grid.shape == (3, 4)
    for i, slope in enumerate(slopes[:, 0]):
        for j, speed in enumerate(speeds):
            assert grid[i, j] == pytest.approx(model.power_w(float(speed), float(slope)))
    assert float(power_w(-1.0, 0.0, *PAPER)) == float(power_w(1.0, 0.0, *PAPER))
    np.testing.assert_allclose(model.power_array_w(speeds, 0.0), power_w(speeds, 0.0, *PAPER))


def test_slope_along_travel_from_a_gradient() -> None:
    gradient = (0.1, 0.0)  # h rises 0.1 m per metre east
    assert float(slope_along_rad(gradient, (1.0, 0.0))) == pytest.approx(math.atan(0.1))
    assert float(slope_along_rad(gradient, (-2.0, 0.0))) == pytest.approx(-math.atan(0.1))
    assert float(slope_along_rad(gradient, (0.0, 3.0))) == pytest.approx(0.0)
    assert float(slope_along_rad(gradient, (1.0, 1.0))) == pytest.approx(
        math.atan(0.1 / math.sqrt(2.0))
    )
    assert float(slope_along_rad(gradient, (0.0, 0.0))) == 0.0
    headings = np.array([0.0, math.pi / 2, math.pi])
    np.testing.assert_allclose(
        slope_along_heading_rad(gradient, headings),
        [math.atan(0.1), 0.0, -math.atan(0.1)],
        atol=1e-12,
    )


def test_slope_along_travel_on_a_heightmap_plane() -> None:
    tan6 = math.tan(SIX_DEG)
    plane = Heightmap.plane((40.0, 40.0), 1.0, slope_x=0.0, slope_y=tan6)
    gradient = plane.gradient_at(np.array([1.3, -4.2]), np.array([2.7, 8.1]))
    up = slope_along_rad(gradient, (np.array([0.0, 0.0]), np.array([0.8, 0.8])))
    np.testing.assert_allclose(up, [SIX_DEG, SIX_DEG], atol=1e-9)
    across = slope_along_rad(gradient, (np.array([1.0, -1.0]), np.array([0.0, 0.0])))
    np.testing.assert_allclose(across, [0.0, 0.0], atol=1e-12)


def test_power_on_gradient_uses_slope_and_surface_speed(model: PowerModel) -> None:
    assert model.power_on_gradient_w(0.6, 0.8, 0.0, 0.0) == pytest.approx(model.power_w(1.0, 0.0))
    assert model.power_on_gradient_w(0.0, 0.0, 0.3, 0.3) == STATIC_W
    tan6 = math.tan(SIX_DEG)
    climbing = model.power_on_gradient_w(math.cos(SIX_DEG), 0.0, tan6, 0.0)
    assert climbing == pytest.approx(model.power_w(1.0, SIX_DEG))
    descending = model.power_on_gradient_w(-math.cos(SIX_DEG), 0.0, tan6, 0.0)
    assert descending == pytest.approx(model.power_w(1.0, -SIX_DEG))


@pytest.mark.parametrize(
    ("mass_kg", "energy"),
    [
        (0.0, EnergySettings()),
        (-1.0, EnergySettings()),
        (math.nan, EnergySettings()),
        (220.6, EnergySettings.model_construct(rolling_friction_coeff=-0.1)),
        (220.6, EnergySettings.model_construct(static_power_w=math.inf)),
    ],
)
def test_unusable_constants_are_refused(mass_kg: float, energy: EnergySettings) -> None:
    with pytest.raises(EnergyModelError) as raised:
        power_model_from_settings(energy, mass_kg)
    assert isinstance(raised.value, SwagbotError)
