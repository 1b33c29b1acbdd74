"""The config as MAVLink parameters: a deterministic mapping to 16-character ids, and the
server that answers PARAM_REQUEST_LIST / _READ / PARAM_SET.

Which settings: every number, boolean and enumeration of the config (strings and arrays have no
MAVLink parameter form and are not exposed). Types: float → REAL32, bool → UINT8 (0/1),
int → INT32 (UINT32 when its range does not fit INT32), an enumeration (a `Literal` of
strings) → INT32 holding the index of its value in the declared order, as ArduPilot exposes
its enumerations (`swagbot mavlink params` lists the values). Values travel C-cast in the
float field (ArduPilot's encoding, `MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST`); integers
beyond ±2^24 therefore read back rounded.

The id of `section.sub.leaf_name_unit` is `PREFIX_LEAF`, built by `param_id`:
1. PREFIX is `SECTION_PREFIXES[section path]`, or for a section not in the table the first
   three letters of each segment, upper-cased, at most 6 characters;
2. LEAF is the leaf name upper-cased, words joined by `_`. While the id is longer than 16:
   (a) words are replaced by `WORD_ABBREVIATIONS`, (b) the unit (the last word, when the name
   ends in a unit suffix) is dropped — the table still names it —, (c) the longest word loses
   its last letter, the rightmost one first among equals, down to one letter, (d) the id is
   cut at 16;
3. ids are unique: a collision (none in this tree; the tests check) replaces the last
   character by a digit 2–9 and is logged.
Parameter indices follow the config's declaration order. `swagbot mavlink params` prints the
table; `docs/gcs.md` has it.

Setting a parameter: only settings declared `live=True` may be set; the new value goes
through `validate_config`, exactly as if it came from the config file, so ranges and cross-
checks apply. PARAM_VALUE is always answered with the value in force afterwards, also when
the set was refused (MAVLink's parameter protocol).
"""

from __future__ import annotations

import logging
import math
import re
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import annotated_types
import numpy as np
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swagbot_hw.config import SwagbotConfig
from swagbot_hw.config.fields import UNIT_SUFFIXES
from swagbot_hw.config.loader import validate_config
from swagbot_hw.errors import ConfigError

log = logging.getLogger(__name__)

PARAM_ID_LENGTH = 16

#: Prefix of each config section's parameter ids.
SECTION_PREFIXES: dict[str, str] = {
    "robot": "ROBOT",
    "runtime": "RUN",
    "logging": "LOG",
    "loops.safety": "LPSAF",
    "loops.control": "LPCTL",
    "loops.supervisor": "LPSUP",
    "loops.perception": "LPPER",
    "loops.local_planner": "LPLOC",
    "loops.telemetry": "LPTEL",
    "health": "HLTH",
    "safety.failsafe": "FS",
    "safety.gate": "GATE",
    "safety.failsafe_area": "FSA",
    "planning.energy": "NRG",
    "planning.roadmap": "PRM",
    "planning.long_term": "LTP",
    "planning.local": "LOC",
    "planning.local.mcts": "MCTS",
    "planning.local.potential_field": "PF",
    "planning.mode_switcher": "MSW",
    "perception.ground": "GND",
    "perception.clustering": "CLU",
    "perception.static_map": "SMAP",
    "sim.crowd": "CRWD",
    "sim.trial": "TRIAL",
    "metrics": "MET",
    "bench": "BENCH",
    "mavlink": "MAV",
    "control": "CTL",
    "control.localisation": "LCLZ",
    "control.pure_pursuit": "PP",
    "control.rhec": "RHEC",
    "sim.vehicle": "SIMV",
}

#: Word abbreviations used when an id would be longer than 16 characters.
WORD_ABBREVIATIONS: dict[str, str] = {
    "ACCEL": "ACC",
    "ACCEPTANCE": "ACC",
    "ACCURACY": "ACC",
    "AGENT": "AG",
    "AGENTS": "AG",
    "ANGLE": "ANG",
    "BATTERY": "BATT",
    "BUDGET": "BUD",
    "CAPACITY": "CAP",
    "CLEARANCE": "CLR",
    "CLUSTER": "CLU",
    "COMMAND": "CMD",
    "CONNECTION": "CONN",
    "CONTROLLER": "CTL",
    "DECEL": "DEC",
    "DEADLINE": "DL",
    "DEFAULT": "DEF",
    "DISTANCE": "DIST",
    "FRICTION": "FRIC",
    "GOAL": "GL",
    "GRAVITY": "GRAV",
    "GROUND": "GND",
    "HEARTBEAT": "HB",
    "HEIGHT": "HGT",
    "INFLUENCE": "INFL",
    "INTERVAL": "INT",
    "MAXIMUM": "MAX",
    "MINIMUM": "MIN",
    "MISSION": "MIS",
    "NEIGHBOUR": "NB",
    "NEIGHBOURHOOD": "NB",
    "OBSERVED": "OBS",
    "OBSTRUCTED": "OBST",
    "PACKETS": "PKT",
    "PERIODS": "PER",
    "PLANNING": "PLAN",
    "POSITION": "POS",
    "RADIUS": "RAD",
    "RATE": "RT",
    "RESOLUTION": "RES",
    "RETRIES": "RETRY",
    "ROLLING": "ROLL",
    "REVERSING": "REV",
    "SAMPLES": "SMP",
    "SECTOR": "SEC",
    "SEMICIRCLE": "SEMI",
    "SHUTDOWN": "SHDN",
    "SPACING": "SPC",
    "SPEED": "SPD",
    "STATIC": "STAT",
    "STATUS": "STAT",
    "STEER": "STR",
    "STEERING": "STR",
    "SWITCH": "SW",
    "TIMEOUT": "TMO",
    "TOLERANCE": "TOL",
    "VOXEL": "VOX",
    "WAYPOINT": "WP",
    "WAYPOINTS": "WP",
    "WHEEL": "WHL",
    "WIDTH": "W",
    "WINDOW": "WIN",
}

_UNIT_WORDS = {suffix.lstrip("_").upper() for suffix in UNIT_SUFFIXES}


def _prefix(section_path: str) -> str:
    if section_path in SECTION_PREFIXES:
        return SECTION_PREFIXES[section_path]
    return "".join(segment.replace("_", "")[:3] for segment in section_path.split(".")).upper()[:6]


def param_id(key_path: str) -> str:
    """The parameter id of a dotted config key (steps 1 and 2 of the module docstring)."""
    section, _, leaf = key_path.rpartition(".")
    prefix = _prefix(section) if section else ""
    words = leaf.upper().split("_")
    has_unit = len(words) > 1 and words[-1] in _UNIT_WORDS

    def join() -> str:
        body = "_".join(w for w in words if w)
        return f"{prefix}_{body}" if prefix else body

    if len(join()) > PARAM_ID_LENGTH:
        words = [WORD_ABBREVIATIONS.get(w, w) for w in words]
    if len(join()) > PARAM_ID_LENGTH and has_unit:
        words = words[:-1]
    shortenable = range(len(words))
    while len(join()) > PARAM_ID_LENGTH:
        longest = max(shortenable, key=lambda i: (len(words[i]), i), default=None)
        if longest is None or len(words[longest]) <= 1:
            break
        words[longest] = words[longest][:-1]
    return join()[:PARAM_ID_LENGTH]


# --- the table -------------------------------------------------------------------------------

Kind = typing.Literal["float", "int", "bool", "enum"]


@dataclass(frozen=True)
class ParamSpec:
    """One exposed setting."""

    index: int
    param_id: str
    key_path: str
    kind: Kind
    mav_type: int
    live: bool
    description: str
    choices: tuple[str, ...] = ()
    """An enumeration's values; the parameter is the index of one."""


def _choices(field: FieldInfo) -> tuple[str, ...]:
    annotation = field.annotation
    if typing.get_origin(annotation) is typing.Literal:
        values = typing.get_args(annotation)
        if values and all(isinstance(value, str) for value in values):
            return tuple(values)
    return ()


def _numeric_kind(field: FieldInfo) -> Kind | None:
    annotation = field.annotation
    while typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if _choices(field):
        return "enum"
    if annotation is bool:
        return "bool"
    if annotation is int:
        return "int"
    if annotation is float:
        return "float"
    return None


def _int_type(field: FieldInfo) -> int:
    upper = math.inf
    lower = -math.inf
    for item in field.metadata:
        if isinstance(item, annotated_types.Le):
            upper = float(item.le)  # type: ignore[arg-type]
        elif isinstance(item, annotated_types.Lt):
            upper = float(item.lt) - 1  # type: ignore[arg-type]
        elif isinstance(item, annotated_types.Ge):
            lower = float(item.ge)  # type: ignore[arg-type]
        elif isinstance(item, annotated_types.Gt):
            lower = float(item.gt) + 1  # type: ignore[arg-type]
    if lower >= 0 and upper > 2**31 - 1:
        return int(mavlink.MAV_PARAM_TYPE_UINT32)
    return int(mavlink.MAV_PARAM_TYPE_INT32)


def _leaves(model: type[BaseModel], path: str = "") -> Iterator[tuple[str, FieldInfo]]:
    for name, field in model.model_fields.items():
        key = f"{path}.{name}" if path else name
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield from _leaves(annotation, key)
        else:
            yield key, field


_SUFFIXES = "23456789ABCDEFGHJKLMNPQRSTUVWXYZ"


def _unique_id(identifier: str, taken: set[str]) -> str:
    """`identifier` with its tail replaced by the first free suffix (deterministic: the
    table is built in declaration order)."""
    for width in (1, 2):
        base = identifier[: PARAM_ID_LENGTH - width]
        for index in range(len(_SUFFIXES) ** width):
            suffix = "".join(
                _SUFFIXES[(index // len(_SUFFIXES) ** k) % len(_SUFFIXES)] for k in range(width)
            )
            if f"{base}{suffix}" not in taken:
                return f"{base}{suffix}"
    raise ValueError(f"no free parameter id near {identifier}")


def build_table(model: type[BaseModel]) -> tuple[ParamSpec, ...]:
    """Every exposed setting of `model`, in declaration order, with unique ids."""
    specs: list[ParamSpec] = []
    taken: set[str] = set()
    for key_path, field in _leaves(model):
        kind = _numeric_kind(field)
        if kind is None:
            continue
        identifier = param_id(key_path)
        if identifier in taken:
            identifier = _unique_id(identifier, taken)
            log.debug("parameter id of %s collides; using %s", key_path, identifier)
        taken.add(identifier)
        mav_type = {
            "float": int(mavlink.MAV_PARAM_TYPE_REAL32),
            "bool": int(mavlink.MAV_PARAM_TYPE_UINT8),
            "int": _int_type(field) if kind == "int" else 0,
            "enum": int(mavlink.MAV_PARAM_TYPE_INT32),
        }[kind]
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        specs.append(
            ParamSpec(
                len(specs),
                identifier,
                key_path,
                kind,
                mav_type,
                bool(extra.get("live", False)),
                field.description or "",
                _choices(field),
            )
        )
    return tuple(specs)


def _get(config: BaseModel, key_path: str) -> Any:
    value: Any = config
    for part in key_path.split("."):
        value = getattr(value, part)
    return value


def _with(data: dict[str, Any], key_path: str, value: Any) -> dict[str, Any]:
    node = data
    *parents, leaf = key_path.split(".")
    for part in parents:
        node = node[part]
    node[leaf] = value
    return data


@dataclass(frozen=True)
class ParamValue:
    """What PARAM_VALUE carries for one parameter."""

    spec: ParamSpec
    value: float
    count: int


@dataclass(frozen=True)
class SetResult:
    """The outcome of a PARAM_SET: the value in force afterwards, and if refused, why.

    `error` is a MAV_PARAM_ERROR (0 when accepted); `config` is the new config when accepted.
    """

    value: ParamValue
    accepted: bool
    error: int = 0
    reason: str = ""
    config: SwagbotConfig | None = None


_VALID_ID = re.compile(r"^[A-Z0-9_]{1,16}$")


class ParameterServer:
    """The parameters of one config, and the rules for changing them."""

    def __init__(
        self,
        config: SwagbotConfig,
        validate: Callable[[dict[str, Any]], SwagbotConfig] = validate_config,
    ) -> None:
        self.config = config
        self._validate = validate
        self.specs = build_table(type(config))
        self._by_id = {spec.param_id: spec for spec in self.specs}
        for spec in self.specs:
            assert _VALID_ID.match(spec.param_id), spec.param_id

    def value_of(self, spec: ParamSpec) -> ParamValue:
        """The current value of one parameter, as the float PARAM_VALUE carries."""
        value = _get(self.config, spec.key_path)
        if spec.choices:
            value = spec.choices.index(value)
        return ParamValue(spec, float(value), len(self.specs))

    def all_values(self) -> list[ParamValue]:
        """Every parameter, in index order (PARAM_REQUEST_LIST)."""
        return [self.value_of(spec) for spec in self.specs]

    def find(self, param_id: str, index: int) -> ParamSpec | None:
        """The parameter at `index` (if ≥ 0) or with `param_id` (PARAM_REQUEST_READ rules)."""
        if index >= 0:
            return self.specs[index] if index < len(self.specs) else None
        return self._by_id.get(param_id)

    def set(self, param_id: str, value: float, param_type: int) -> SetResult | None:
        """Apply a PARAM_SET. None when no parameter has that id (nothing to answer with).

        Refused, with the current value, when the setting is not live, the type is not the
        parameter's, the value is not a valid value of the type, or the config rejects it.
        """
        spec = self._by_id.get(param_id)
        if spec is None:
            return None
        current = self.value_of(spec)

        def refuse(error: int, reason: str) -> SetResult:
            return SetResult(current, False, error, f"{param_id}: {reason}")

        if not spec.live:
            return refuse(mavlink.MAV_PARAM_ERROR_READ_ONLY, "not live-tunable (config file only)")
        if param_type != spec.mav_type:
            names = mavlink.enums["MAV_PARAM_TYPE"]
            given = names[param_type].name if param_type in names else str(param_type)
            return refuse(
                mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                f"type {given}, expected {names[spec.mav_type].name}",
            )
        converted = setting_value(spec.kind, value, len(spec.choices))
        if isinstance(converted, str):
            return refuse(mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, converted)
        setting = spec.choices[int(converted)] if spec.choices else converted
        data = _with(self.config.model_dump(mode="python"), spec.key_path, setting)
        try:
            config = self._validate(data)
        except ConfigError as error:
            first = error.problems[0] if error.problems else None
            text = f"{first.reason} (allowed: {first.allowed})" if first and first.allowed else ""
            return refuse(
                mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                text or (first.reason if first else "rejected by the config"),
            )
        return SetResult(ParamValue(spec, float(converted), len(self.specs)), True, config=config)

    def commit(self, config: SwagbotConfig) -> None:
        """Make an accepted set's config the one in force."""
        self.config = config


def setting_value(kind: Kind, value: float, choices_count: int = 0) -> float | int | bool | str:
    """The setting's Python value of a C-cast PARAM_SET value (an enumeration's: the index
    of its value, of `choices_count`), or why it is not one."""
    if not math.isfinite(value):
        return f"{value} is not a finite number"
    if kind == "float":
        # The value came as a float32: keep its shortest decimal form (1.2, not 1.2000000477).
        return float(str(np.float32(value)))
    if value != int(value):
        return f"{value:g} is not an integer"
    if kind == "bool":
        if value not in (0.0, 1.0):
            return f"{value:g} is not 0 or 1"
        return value == 1.0
    if kind == "enum" and not 0 <= value < choices_count:
        return f"{value:g} is not an index of its {choices_count} values (0-{choices_count - 1})"
    return int(value)
