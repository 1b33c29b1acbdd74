"""Local dynamic planners (§3.3): MCTS over a response model (GRNN, constant velocity),
potential field, SARL, fail-safe only; all behind `planning.local.base.LocalPlanner`."""
