"""Offline training of learnt models (`swagbot train …`): the GRNN response model of
MCTS-GRNN (`swagbot_hw/train/grnn.py`, `docs/grnn.md`)."""
