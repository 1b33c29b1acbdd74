"""Build a local planner by name from the config (`planning.local.planner`, `docs/planners.md`).

The names are the paper's planners: `mcts_grnn` (MCTS over the learnt response model),
`mcts_cv` (MCTS over constant-velocity agents), `potential_field` and `failsafe_only` (no
dynamic planning: the fail-safe is the only reaction). torch is imported only for
`mcts_grnn`.
"""

from __future__ import annotations

import time
from typing import Final

from planning.local.base import Clock, LocalPlanner
from swagbot_hw.config import SwagbotConfig

PLANNER_NAMES: Final = ("mcts_grnn", "mcts_cv", "potential_field", "failsafe_only")


def engages_dynamic_mode(planner: LocalPlanner) -> bool:
    """Whether the mode switcher should enter dynamic mode with this planner (not with the
    fail-safe-only baseline)."""
    return bool(getattr(planner, "engages_dynamic_mode", True))


def build_local_planner(
    name: str, config: SwagbotConfig, clock: Clock = time.perf_counter
) -> LocalPlanner:
    """The planner called `name`, set up from `config`.

    Raises:
        ValueError: an unknown name.
        ConfigError: a planner whose settings or model file are bad (named by key).
    """
    local = config.planning.local
    if name in ("mcts_cv", "mcts_grnn"):
        from planning.local.mcts import MctsPlanner
        from planning.local.response import ConstantVelocityModel, ResponseModel

        model: ResponseModel
        if name == "mcts_cv":
            model = ConstantVelocityModel.from_settings(local.mcts, local.step_s)
        else:
            from planning.local.grnn import grnn_from_settings

            model = grnn_from_settings(local)
        return MctsPlanner(local.mcts, model, clock, local)
    if name == "potential_field":
        from planning.local.potential_field import PotentialFieldPlanner

        return PotentialFieldPlanner(
            local.potential_field,
            local=local,
            body_radius_m=config.robot.body_radius_m,
            clock=clock,
        )
    if name == "failsafe_only":
        from planning.local.failsafe_only import FailSafeOnlyPlanner

        return FailSafeOnlyPlanner(
            cruise_speed_mps=config.control.cruise_speed_mps, local=local, clock=clock
        )
    raise ValueError(f"unknown local planner {name!r} (known: {', '.join(PLANNER_NAMES)})")
