"""Field helpers shared by every config section.

A setting is declared once, with its default, its range and a one-line description; the
markdown reference (`swagbot config doc`) and the error messages are generated from that
declaration, so they cannot drift apart.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, model_validator

#: Name endings that carry a unit (or say that a number is dimensionless). Every numeric
#: setting ends in one of them; `tests/config/test_fields.py` enforces it.
UNIT_SUFFIXES: tuple[str, ...] = (
    "_m",
    "_m2",
    "_mps",
    "_mps2",
    "_mps3",
    "_rad",
    "_radps",
    "_radps2",
    "_deg",
    "_degps",
    "_s",
    "_ms",
    "_us",
    "_hz",
    "_w",
    "_j",
    "_wh",
    "_kg",
    "_v",
    "_a",
    "_c",
    "_bytes",
    "_px",
    "_ratio",
    "_coeff",
    "_count",
    "_periods",
    "_steps",
    "_points",
    "_cells",
)
#: Numeric settings that are identifiers, not quantities.
UNITLESS_NAMES: tuple[str, ...] = (
    "seed",
    "data_port",
    "position_port",
    "system_id",
    "component_id",
    "emulator_state_port",
)


class Section(BaseModel):
    """Base of every config section: strict types, unknown keys are errors, frozen.

    A table that gives only some keys of a sub-section keeps the other keys of that field's
    own default, not of the sub-section class: `[loops.perception]` with only `rate_hz` keeps
    perception's 100 ms budget (not LoopSettings' generic 5 ms), and
    `[perception.fusion.person]` with only `max_height_m` keeps the person's other gates.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _layer_over_field_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        layered = dict(data)
        for name, field in cls.model_fields.items():
            value = layered.get(name)
            if isinstance(value, dict) and isinstance(field.default, Section):
                layered[name] = merged_tables(field.default.model_dump(mode="python"), value)
        return layered


def merged_tables(default: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    """`given` over `default`, table by table (nested dicts merge, anything else replaces)."""
    merged = dict(default)
    for key, value in given.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merged_tables(merged[key], value)
        else:
            merged[key] = value
    return merged


#: A list of floats in TOML (TOML arrays arrive as lists; tuples keep the config frozen).
FloatTuple = Annotated[tuple[StrictFloat, ...], Field(strict=False)]
#: A list of CPU indices in TOML.
CpuTuple = Annotated[tuple[Annotated[StrictInt, Field(ge=0, le=1023)], ...], Field(strict=False)]


def setting(
    default: Any,
    description: str,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    live: bool = False,
    paper: str = "",
) -> Any:
    """Declare a setting.

    Args:
        default: the default value (the paper's number where the paper fixes one).
        description: one line, saying what the setting does; units are in the name.
        ge, gt, le, lt: the allowed range of a number (inclusive / exclusive bounds).
        live: whether it may be changed while running (MAVLink PARAM_SET).
        paper: the paper section the default comes from (`§3.4`), if any.
    """
    extra: dict[str, Any] = {"live": live}
    if paper:
        extra["paper"] = paper
    return Field(
        default, description=description, ge=ge, gt=gt, le=le, lt=lt, json_schema_extra=extra
    )
