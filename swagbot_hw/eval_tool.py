"""`swagbot eval …`: offline evaluations of recorded or simulated runs.

- `swagbot eval perception PATH [--radius M] [--time S] [--max-range M] [--json]` compares
  ground-truth positions with the perception output as the paper's §4.2 does (Table 1:
  recall and precision by quadrant and range; `perception/evaluation.py`,
  `docs/perception-evaluation.md`). PATH is a bench report (JSON, `perception.samples`) or a
  recording directory (`perception_truth.jsonl`, `perception_detections.jsonl`). Prints the
  markdown table, or the evaluation as JSON with `--json`. Exit 0, or 2 (one line on stderr
  naming PATH and the problem) when PATH is missing or its content is bad.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from swagbot_hw.errors import UsageError
from swagbot_hw.json_files import one_line, read_json_file

HELP = "offline evaluations: perception recall and precision (paper Table 1)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `perception` action to the `eval` subcommand's parser."""
    actions = parser.add_subparsers(dest="eval_command", required=True, metavar="ACTION")
    perception = actions.add_parser(
        "perception",
        help="recall and precision of detections against ground truth, by quadrant and range",
        description="Compare ground-truth positions with detections (paper §4.2, Table 1): a "
        "truth position is detected if a detection lies within --radius with at most --time "
        "between their stamps. PATH is a bench report JSON file (perception.samples) or a "
        "recording directory (perception_truth.jsonl, perception_detections.jsonl).",
    )
    perception.add_argument("path", metavar="PATH", help="report JSON file or recording directory")
    perception.add_argument(
        "--radius", type=float, default=1.0, metavar="M", help="match radius in m (default 1)"
    )
    perception.add_argument(
        "--time",
        type=float,
        default=0.5,
        metavar="S",
        help="largest timestamp difference of a match in s (default 0.5)",
    )
    perception.add_argument(
        "--max-range",
        type=float,
        default=15.0,
        metavar="M",
        help="count positions up to this range in m (default 15)",
    )
    perception.add_argument(
        "--json", action="store_true", help="print the evaluation as JSON instead of the table"
    )


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the exit code.

    Raises:
        UsageError: PATH is missing or unreadable, its content is bad, or an option is out of
            range (the CLI prints it on one line and exits 2).
    """
    return _perception(Path(args.path), args.radius, args.time, args.max_range, args.json)


def _perception(
    path: Path, radius_m: float, time_s: float, max_range_m: float, as_json: bool
) -> int:
    from perception.evaluation import (
        EvaluationSettings,
        evaluate_perception,
        format_table,
        samples_from_recording,
        samples_from_report,
    )

    for option, value, low in (("--radius", radius_m, "> 0"), ("--max-range", max_range_m, "> 0")):
        if not (value > 0 and math.isfinite(value)):
            raise UsageError(f"{option} {value}: must be a number {low}")
    if not (time_s >= 0 and math.isfinite(time_s)):
        raise UsageError(f"--time {time_s}: must be a number ≥ 0")
    settings = EvaluationSettings(
        match_radius_m=radius_m, match_time_s=time_s, max_range_m=max_range_m
    )
    try:
        if path.is_dir():
            samples = samples_from_recording(path)
        else:
            samples = samples_from_report(read_json_file(path), source=str(path))
    except ValueError as error:
        raise UsageError(one_line(str(error))) from error
    evaluation = evaluate_perception(samples.truth, samples.detections, settings)
    if as_json:
        print(json.dumps(evaluation.as_report(), indent=2))
    else:
        print(format_table(evaluation))
    return 0
