"""Typed configuration: pydantic models, TOML layering, validation with named errors.

Precedence (lowest first): field defaults → the base file → its `include`d files, in order →
`--set key.path=value` overrides from the command line. See `docs/config.md`.
"""

from swagbot_hw.config.loader import (
    load_config,
    load_config_layers,
    parse_set_expression,
    with_overrides,
)
from swagbot_hw.config.model import SwagbotConfig

__all__ = [
    "SwagbotConfig",
    "load_config",
    "load_config_layers",
    "parse_set_expression",
    "with_overrides",
]
