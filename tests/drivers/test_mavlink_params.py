"""Config ↔ MAVLink parameters: the id mapping and PARAM_SET validated like the config file."""

from __future__ import annotations

import math
import re

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.mavlink_params import ParameterServer, build_table, param_id, setting_value
from swagbot_hw.config import SwagbotConfig

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


def test_every_number_and_boolean_has_a_unique_valid_id() -> None:
    specs = build_table(SwagbotConfig)
    ids = [spec.param_id for spec in specs]
    assert len(ids) == len(set(ids)), "collision"
    assert all(re.fullmatch(r"[A-Z0-9_]{1,16}", i) for i in ids)
    assert [spec.index for spec in specs] == list(range(len(specs)))
    keys = {spec.key_path for spec in specs}
    assert "safety.gate.max_wheel_speed_mps" in keys
    assert "robot.name" not in keys  # strings have no parameter form
    assert "loops.safety.cpus" not in keys  # nor arrays


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        ("loops.control.rate_hz", "LPCTL_RATE_HZ"),  # fits: kept whole, unit included
        ("safety.gate.max_wheel_speed_mps", "GATE_MAX_WHL_SPD"),  # abbreviated, unit dropped
        ("planning.mode_switcher.latch_s", "MSW_LATCH_S"),
        ("new_section.some_setting_m", "NEW_SOME_SETTING"),  # prefix fallback, unit dropped
    ],
)
def test_ids_follow_the_documented_rules(key: str, expected: str) -> None:
    assert param_id(key) == expected


def test_an_id_never_exceeds_16_characters() -> None:
    assert len(param_id("an_exceedingly_long_section.with_an_even_longer_leaf_name_mps")) == 16


def server() -> ParameterServer:
    return ParameterServer(SwagbotConfig())


def test_a_live_setting_is_set_through_config_validation() -> None:
    parameters = server()
    result = parameters.set("GATE_MAX_WHL_SPD", 1.2000000476837158, REAL32)  # float32 of 1.2
    assert result is not None and result.accepted and result.config is not None
    assert result.config.safety.gate.max_wheel_speed_mps == 1.2
    assert parameters.config.safety.gate.max_wheel_speed_mps == 1.5  # until committed
    parameters.commit(result.config)
    spec = parameters.find("GATE_MAX_WHL_SPD", -1)
    assert spec is not None and parameters.value_of(spec).value == 1.2


@pytest.mark.parametrize(
    ("param", "value", "param_type", "error", "reason"),
    [
        ("LPCTL_RATE_HZ", 60.0, REAL32, mavlink.MAV_PARAM_ERROR_READ_ONLY, "not live"),
        ("GATE_MAX_WHL_SPD", 9.0, REAL32, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "range"),
        (
            "GATE_MAX_WHL_SPD",
            math.nan,
            REAL32,
            mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
            "finite",
        ),
        ("GATE_MAX_WHL_SPD", 1.0, INT32, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "type"),
    ],
    ids=["not live", "out of range", "nan", "wrong type"],
)
def test_refused_sets_keep_the_value_and_say_why(
    param: str, value: float, param_type: int, error: int, reason: str
) -> None:
    parameters = server()
    result = parameters.set(param, value, param_type)
    assert result is not None and not result.accepted
    assert result.error == error and reason in result.reason
    spec = parameters.find(param, -1)
    assert spec is not None and result.value == parameters.value_of(spec)


@pytest.mark.parametrize(
    ("kind", "value", "expected"),
    [
        ("int", 3.0, 3),
        ("int", 2.5, "not an integer"),
        ("bool", 1.0, True),
        ("bool", 2.0, "not 0 or 1"),
        ("float", 1.2000000476837158, 1.2),
        ("float", math.inf, "not a finite number"),
    ],
)
def test_c_cast_values_become_setting_values(kind: str, value: float, expected: object) -> None:
    converted = setting_value(kind, value)  # type: ignore[arg-type]
    if isinstance(expected, str):
        assert isinstance(converted, str) and expected in converted
    else:
        assert converted == expected and type(converted) is type(expected)


def test_an_unknown_id_has_no_answer() -> None:
    assert server().set("NO_SUCH_PARAM", 1.0, REAL32) is None


def test_read_by_index_and_by_id() -> None:
    parameters = server()
    first = parameters.specs[0]
    assert parameters.find("", 0) == first
    assert parameters.find(first.param_id, -1) == first
    assert parameters.find("", len(parameters.specs)) is None


def test_an_enumeration_is_the_index_of_its_value_and_a_live_one_is_set_by_index() -> None:
    parameters = server()
    spec = parameters.find("LOC_PLANNER", -1)
    assert spec is not None and spec.kind == "enum" and spec.mav_type == INT32
    assert spec.choices == ("mcts_grnn", "mcts_cv", "potential_field", "failsafe_only")
    assert spec.live and parameters.value_of(spec).value == 3.0  # failsafe_only
    result = parameters.set("LOC_PLANNER", 1.0, INT32)
    assert result is not None and result.accepted and result.config is not None
    assert result.config.planning.local.planner == "mcts_cv"
    assert result.value.value == 1.0
    refused = parameters.set("LOC_PLANNER", 4.0, INT32)
    assert refused is not None and not refused.accepted
    assert refused.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert "4 is not an index of its 4 values (0-3)" in refused.reason
    assert refused.value.value == 3.0  # the value in force
    tracker = parameters.find("CTL_TRACKER", -1)
    assert tracker is not None and tracker.choices == ("pure_pursuit", "rhec")
    read_only = parameters.set("CTL_TRACKER", 1.0, INT32)
    assert read_only is not None and read_only.error == mavlink.MAV_PARAM_ERROR_READ_ONLY
