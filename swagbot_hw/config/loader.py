"""Load a config: read TOML layers, merge them, validate, and report every problem at once.

Layering, lowest precedence first:
1. the defaults declared in the models;
2. the base file;
3. the files its top-level `include = ["a.toml", ...]` names, in order, each relative to the
   file that includes it (an included file may include others; they apply right after it);
4. `--set key.path=value` expressions, in command-line order. The value is a TOML value
   (`50`, `1.5`, `true`, `"text"`, `[0, 1]`); a bare word is taken as a string.

Tables merge key by key; any other value replaces what was there. Unknown keys are errors.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from swagbot_hw.config.errors import format_value, problems_from_validation
from swagbot_hw.config.model import SwagbotConfig, cross_check
from swagbot_hw.errors import ConfigError, ConfigProblem

_KEY_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_BARE_WORD = re.compile(r"^[A-Za-z0-9_./:@+-]+$")

#: Where each leaf value came from, keyed by its key path.
Provenance = dict[tuple[str, ...], str]


def parse_set_expression(expression: str) -> tuple[tuple[str, ...], Any]:
    """Parse `key.path=value` into the key path and the TOML value.

    Raises:
        ConfigError: the expression has no `=`, a malformed key path, or an unparseable value.
    """
    key, sep, raw = expression.partition("=")
    key, raw = key.strip(), raw.strip()
    where = f"--set {expression}"
    if not sep:
        raise ConfigError([ConfigProblem(where, "", "missing '='", "key.path=value")])
    if not _KEY_PATH.match(key):
        raise ConfigError(
            [
                ConfigProblem(
                    where,
                    repr(key),
                    "malformed key path",
                    "dotted names such as loops.control.rate_hz",
                )
            ]
        )
    if key == "include" or key.startswith("include."):
        raise ConfigError([ConfigProblem(where, "", "include is only allowed in files")])
    if not raw:
        raise ConfigError([ConfigProblem(where, "", "empty value", "a TOML value")])
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError as error:
        if not _BARE_WORD.match(raw):
            raise ConfigError(
                [
                    ConfigProblem(
                        where,
                        raw,
                        f"not a TOML value ({error})",
                        'a TOML value: 50, 1.5, true, "text", [0, 1]',
                    )
                ]
            ) from error
        value = raw
    return tuple(key.split(".")), value


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        raise ConfigError([ConfigProblem(str(path), "", f"cannot read: {reason}")]) from error
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError([ConfigProblem(str(path), "", f"invalid TOML: {error}")]) from error


def _merge(
    target: dict[str, Any],
    layer: dict[str, Any],
    source: str,
    provenance: Provenance,
    prefix: tuple[str, ...] = (),
) -> None:
    for key, value in layer.items():
        path = (*prefix, key)
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            _merge(target[key], value, source, provenance, path)
            continue
        target[key] = _deep_copy(value)
        for leaf in _leaves(value, path):
            provenance[leaf] = source
        provenance[path] = source


def _deep_copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
    return value


def _leaves(value: Any, path: tuple[str, ...]) -> list[tuple[str, ...]]:
    if isinstance(value, dict):
        return [leaf for k, v in value.items() for leaf in _leaves(v, (*path, k))]
    return [path]


def _load_file(
    path: Path,
    merged: dict[str, Any],
    provenance: Provenance,
    problems: list[ConfigProblem],
    chain: tuple[Path, ...],
) -> None:
    resolved = path.resolve()
    if resolved in chain:
        cycle = " → ".join(str(p) for p in (*chain, resolved))
        problems.append(ConfigProblem(str(path), "", f"include cycle: {cycle}"))
        return
    try:
        data = _read_toml(path)
    except ConfigError as error:
        problems.extend(error.problems)
        return
    includes = data.pop("include", [])
    if isinstance(includes, str):
        includes = [includes]
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        problems.append(
            ConfigProblem(
                "include",
                format_value(includes),
                "must be a file name or a list of file names",
                "a string or an array of strings",
                str(path),
            )
        )
        includes = []
    _merge(merged, data, str(path), provenance)
    for include in includes:
        _load_file(path.parent / include, merged, provenance, problems, (*chain, resolved))


def load_config_layers(
    path: str | Path, sets: Sequence[str] = ()
) -> tuple[dict[str, Any], Provenance, list[ConfigProblem]]:
    """Read and merge the base file, its includes and the `--set` expressions.

    Returns the merged raw data, where each value came from, and the problems found so far
    (unreadable files, invalid TOML, include cycles, bad `--set` expressions). Never raises
    for bad input: the caller decides whether to validate what could be read.
    """
    merged: dict[str, Any] = {}
    provenance: Provenance = {}
    problems: list[ConfigProblem] = []
    _load_file(Path(path), merged, provenance, problems, ())
    for expression in sets:
        try:
            key_path, value = parse_set_expression(expression)
        except ConfigError as error:
            problems.extend(error.problems)
            continue
        layer: dict[str, Any] = {key_path[-1]: value}
        for key in reversed(key_path[:-1]):
            layer = {key: layer}
        _merge(merged, layer, "--set", provenance)
    return merged, provenance, problems


def validate_config(data: dict[str, Any], provenance: Provenance | None = None) -> SwagbotConfig:
    """Validate merged raw data into a frozen `SwagbotConfig`.

    Raises:
        ConfigError: listing every invalid value, unknown key and failed cross-check.
    """
    try:
        config = SwagbotConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(
            problems_from_validation(error, SwagbotConfig, provenance or {})
        ) from error
    problems = cross_check(config)
    if problems:
        for i, problem in enumerate(problems):
            source = (provenance or {}).get(tuple(problem.path.split(".")), "")
            if source and not problem.source:
                problems[i] = ConfigProblem(
                    problem.path, problem.value, problem.reason, problem.allowed, source
                )
        raise ConfigError(problems)
    return config


def load_config(path: str | Path, sets: Sequence[str] = ()) -> SwagbotConfig:
    """Load, merge and validate a config file with its includes and `--set` overrides.

    Raises:
        ConfigError: with every problem found (files, TOML, includes, values, cross-checks).
    """
    data, provenance, problems = load_config_layers(path, sets)
    if problems and not data:
        raise ConfigError(problems)
    try:
        config = validate_config(data, provenance)
    except ConfigError as error:
        raise ConfigError(problems + error.problems) from None
    if problems:
        raise ConfigError(problems)
    return config


def with_overrides(config: SwagbotConfig, overrides: dict[str, Any]) -> SwagbotConfig:
    """`config` with dotted-key values replaced (the bench plant's endpoints and field files),
    validated again.

    Raises:
        ConfigError: the result is not a valid config (naming the key).
    """
    if not overrides:
        return config
    data = config.model_dump(mode="python")
    for key_path, value in overrides.items():
        *parents, leaf = key_path.split(".")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return validate_config(data)
