"""`swagbot train …`: offline training of learnt models.

- `swagbot train grnn --episodes N --seed S --out FILE.pt [--epochs E] [--threads T]`
  simulates N robot–crowd episodes from seed S, trains the GRNN response model on them
  (`swagbot_hw/train/grnn.py`, `docs/grnn.md`), prints its progress and the validation
  figures (GRNN against constant velocity: ADE, FDE, NLL) and writes the model file
  atomically. Exit 0, or 2 with a message naming the argument when one is bad.

torch is imported only when a command runs, so `swagbot --help` stays fast.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from swagbot_hw.errors import UsageError

HELP = "train learnt models: the GRNN response model of MCTS-GRNN"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `grnn` action to the `train` subcommand's parser."""
    actions = parser.add_subparsers(dest="train_command", required=True, metavar="MODEL")
    grnn = actions.add_parser(
        "grnn",
        help="train the GRNN on simulated robot–crowd episodes and write the model file",
        description="Simulate robot–crowd episodes (ORCA agents reacting to a robot driven "
        "by random runs, stops, turns and close passes), train the GRNN response model on "
        "them and write it to FILE.pt (docs/grnn.md).",
    )
    grnn.add_argument(
        "--episodes", type=int, required=True, metavar="N", help="simulated episodes (≥ 2)"
    )
    grnn.add_argument("--seed", type=int, required=True, metavar="S", help="random seed (≥ 0)")
    grnn.add_argument("--out", required=True, metavar="FILE.pt", help="model file to write")
    grnn.add_argument(
        "--epochs", type=int, default=None, metavar="E", help="training epochs (default 16)"
    )
    grnn.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="T",
        help="torch threads while training (default 1: the matrices are small, and a second "
        "thread that waits for a busy core stalls every operation; measured 5× slower on a "
        "loaded 2-core machine)",
    )


def _checked(args: argparse.Namespace) -> Path:
    """The output path, after checking every argument.

    Raises:
        UsageError: naming the bad argument.
    """
    if args.episodes < 2:
        raise UsageError(f"--episodes {args.episodes}: need at least 2 (training and validation)")
    if args.episodes > 100_000:
        raise UsageError(f"--episodes {args.episodes}: at most 100000")
    if args.seed < 0 or args.seed >= 2**63:
        raise UsageError(f"--seed {args.seed}: must be in 0 … 2^63 − 1")
    if args.epochs is not None and not 1 <= args.epochs <= 10_000:
        raise UsageError(f"--epochs {args.epochs}: must be in 1 … 10000")
    if args.threads is not None and not 1 <= args.threads <= 256:
        raise UsageError(f"--threads {args.threads}: must be in 1 … 256")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {args.out}: is a directory")
    if not out.parent.is_dir():
        raise UsageError(f"--out {args.out}: no directory {str(out.parent)!r}")
    return out


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the exit code.

    Raises:
        UsageError: a bad argument (the CLI prints it and exits 2).
    """
    out = _checked(args)
    import torch

    from swagbot_hw.train.grnn import TrainingSettings, train_and_save

    torch.set_num_threads(args.threads if args.threads is not None else 1)
    settings = TrainingSettings(args.episodes, args.seed)
    if args.epochs is not None:
        settings = TrainingSettings(args.episodes, args.seed, epochs=args.epochs)
    words = ["swagbot", "train", "grnn", "--episodes", str(args.episodes), "--seed", str(args.seed)]
    if args.epochs is not None:
        words += ["--epochs", str(args.epochs)]
    if args.threads is not None:
        words += ["--threads", str(args.threads)]
    words += ["--out", str(args.out)]
    train_and_save(settings, out, shlex.join(words), lambda line: print(line, flush=True))
    return 0
