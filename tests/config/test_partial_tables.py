"""A table that sets some keys of a sub-section keeps that field's own defaults for the rest
(not the sub-section class's generic ones)."""

from __future__ import annotations

from swagbot_hw.config import SwagbotConfig
from swagbot_hw.config.loader import validate_config


def test_a_partial_loop_table_keeps_the_loops_own_budget() -> None:
    config = validate_config({"loops": {"perception": {"rate_hz": 5.0}}})
    assert config.loops.perception.rate_hz == 5.0
    assert config.loops.perception.budget_ms == SwagbotConfig().loops.perception.budget_ms == 100.0
    # The class default (5 ms) is what a partial table used to give.
    assert config.loops.control.budget_ms == 5.0


def test_a_partial_size_gate_keeps_the_classes_other_bounds() -> None:
    default = SwagbotConfig().perception.fusion.person
    config = validate_config({"perception": {"fusion": {"person": {"max_height_m": 2.4}}}})
    person = config.perception.fusion.person
    assert person.max_height_m == 2.4
    assert person.min_height_m == default.min_height_m == 0.8
    assert person.max_extent_m == default.max_extent_m


def test_a_partial_wheel_module_table_keeps_its_own_position_and_messages() -> None:
    config = validate_config({"can": {"modules": {"fr": {"x_m": 0.7}}}})
    fr = config.can.modules.fr
    assert fr.x_m == 0.7 and fr.y_m == -0.9
    assert fr.command.message == "WM_FR_Cmd"
