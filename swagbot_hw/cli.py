"""The `swagbot` command line.

Exit codes: 0 success; 1 the controller crashed or a thread died; 2 bad arguments or config.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from swagbot_hw import __version__
from swagbot_hw.errors import ConfigError, UsageError

EXIT_USAGE = 2
_REPO_CONFIG = Path(__file__).resolve().parent.parent / "config"


def default_config(name: str) -> Path:
    """`config/NAME` in the working directory if it exists, else the one beside the package."""
    local = Path("config") / name
    return local if local.exists() else _REPO_CONFIG / name


def _add_config_options(
    parser: argparse.ArgumentParser, *, required: bool, default: str | None = None
) -> None:
    parser.add_argument(
        "--config",
        required=required,
        default=default,
        metavar="FILE",
        help="config file (TOML)" + (f"; default {default}" if default else ""),
    )
    _add_set_option(parser)


def _add_set_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        dest="sets",
        help="override one setting (TOML value); applied after the files, in order",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swagbot",
        description="Controller of an agricultural ground robot.",
    )
    parser.add_argument("--version", action="version", version=f"swagbot-hw {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = commands.add_parser("run", help="run the controller (on the robot, under systemd)")
    _add_config_options(run, required=True)

    bench = commands.add_parser(
        "bench",
        help="run the controller against the plant's emulators",
        description="Run the controller against emulators that speak the real wire formats.",
    )
    _add_config_options(bench, required=False, default=str(default_config("bench.toml")))
    bench.add_argument("--scenario", help="scenario name (see --list-scenarios)")
    bench.add_argument("--duration", type=float, metavar="S", help="run length in seconds")
    bench.add_argument("--seed", type=int, metavar="N", help="random seed of the plant")
    bench.add_argument("--report", metavar="FILE.json", help="write the measured report here")
    bench.add_argument(
        "--record",
        metavar="DIR",
        help="write what crossed the wires: lidar.pcap, gnss.nmea, imu.anpp, can.log, mavlink.tlog",
    )
    bench.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="NAME@T[:D]",
        help="inject a fault at T s after ready, for D s (see --list-faults)",
    )
    bench.add_argument(
        "--can",
        metavar="virtual|emulated|socketcan:CHANNEL",
        help="the wheel CAN bus (sets can.interface)",
    )
    bench.add_argument(
        "--tracker",
        choices=("pure_pursuit", "rhec"),
        help="the path tracker (sets control.tracker)",
    )
    bench.add_argument(
        "--no-gcs",
        action="store_true",
        help="no built-in ground station: leave the MAVLink port to QGC/MAVProxy",
    )
    bench.add_argument("--list-faults", action="store_true", help="list faults and exit")
    bench.add_argument("--list-scenarios", action="store_true", help="list scenarios and exit")

    sim = commands.add_parser(
        "sim",
        help="fast lock-step simulation (no wire protocols, no wall-clock pacing)",
        description="The bench's plant and the controller's algorithms on one virtual clock.",
    )
    sim_commands = sim.add_subparsers(dest="sim_command", required=True, metavar="ACTION")
    sim_run = sim_commands.add_parser(
        "run", help="run one scenario as fast as the machine allows; writes the bench report"
    )
    _add_config_options(sim_run, required=False, default=str(default_config("bench.toml")))
    sim_run.add_argument(
        "--scenario",
        default="mission",
        choices=("straight", "track", "crowd", "mission"),
        help="scenario (as swagbot bench's; default mission)",
    )
    sim_run.add_argument(
        "--duration",
        type=float,
        default=600.0,
        metavar="S",
        help="simulated seconds at most (default 600; ends early when the mission is complete)",
    )
    sim_run.add_argument("--seed", type=int, default=0, metavar="N", help="random seed")
    sim_run.add_argument("--report", metavar="FILE.json", help="write the report here")
    sim_run.add_argument(
        "--tracker",
        choices=("pure_pursuit", "rhec"),
        help="the path tracker (sets control.tracker)",
    )
    sim_run.add_argument(
        "--full-duration",
        action="store_true",
        help="run the whole duration even after the mission is complete",
    )

    config = commands.add_parser("config", help="check, show or document config files")
    config_commands = config.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    check = config_commands.add_parser("check", help="validate config files (exit 2 if bad)")
    check.add_argument("files", nargs="+", metavar="FILE")
    _add_set_option(check)
    show = config_commands.add_parser("show", help="print the effective config as TOML")
    show.add_argument("file", metavar="FILE")
    _add_set_option(show)
    config_commands.add_parser("doc", help="print the config reference (markdown)")

    from swagbot_hw.decode import available

    decoders = available()
    if decoders:
        decode = commands.add_parser("decode", help="decode a recording (JSON lines)")
        kinds = decode.add_subparsers(dest="decode_kind", required=True, metavar="KIND")
        for kind, module in decoders.items():
            module.add_arguments(kinds.add_parser(kind, help=module.HELP, description=module.HELP))

    from swagbot_hw import mavlink_tool

    mavlink_parser = commands.add_parser("mavlink", help=mavlink_tool.HELP)
    mavlink_tool.add_arguments(mavlink_parser)

    from swagbot_hw import eval_tool

    eval_parser = commands.add_parser("eval", help=eval_tool.HELP)
    eval_tool.add_arguments(eval_parser)

    from swagbot_hw import plan_tool

    plan_parser = commands.add_parser(
        "plan",
        help=plan_tool.HELP,
        description="Plan a mission on a terrain file: the energy-optimal (or shortest) tour "
        "through its waypoints and the curvature-limited path (docs/planning.md).",
    )
    plan_tool.add_arguments(plan_parser)
    _add_config_options(plan_parser, required=False, default=str(default_config("robot.toml")))

    from swagbot_hw.train import command as train_command

    train_parser = commands.add_parser("train", help=train_command.HELP)
    train_command.add_arguments(train_parser)

    tasks = commands.add_parser("tasks", help="print the task table")
    _add_config_options(tasks, required=False)
    return parser


def _config_check(files: list[str], sets: list[str]) -> int:
    from swagbot_hw.config import load_config

    failed = False
    for file in files:
        try:
            load_config(file, sets)
        except ConfigError as error:
            failed = True
            print(f"{file}: {len(error.problems)} problem(s)", file=sys.stderr)
            for problem in error.problems:
                print(f"  {problem}", file=sys.stderr)
        else:
            print(f"{file}: OK")
    return EXIT_USAGE if failed else 0


def _dispatch(args: argparse.Namespace) -> int:
    from swagbot_hw.config import SwagbotConfig, load_config
    from swagbot_hw.logs import setup_logging

    if args.command == "config":
        if args.config_command == "check":
            return _config_check(args.files, args.sets)
        from swagbot_hw.config.doc import reference_markdown, to_toml

        if args.config_command == "show":
            print(to_toml(load_config(args.file, args.sets)), end="")
        else:
            print(reference_markdown(), end="")
        return 0
    if args.command == "decode":
        from swagbot_hw.decode import available

        return int(available()[args.decode_kind].run(args))
    if args.command == "mavlink":
        from swagbot_hw import mavlink_tool

        return int(mavlink_tool.run(args))
    if args.command == "eval":
        from swagbot_hw import eval_tool

        return int(eval_tool.run(args))
    if args.command == "plan":
        from swagbot_hw import plan_tool

        return int(plan_tool.run(args, load_config(args.config, args.sets)))
    if args.command == "train":
        from swagbot_hw.train import command as train_command

        return int(train_command.run(args))
    if args.command == "tasks":
        from swagbot_hw.tasks import format_task_table, task_table

        config = load_config(args.config, args.sets) if args.config else SwagbotConfig()
        print(format_task_table(task_table(config)))
        return 0
    if args.command == "run":
        from swagbot_hw.app import run_controller

        config = load_config(args.config, args.sets)
        setup_logging(config.logging.level, config.logging.repeat_window_s)
        return run_controller(config)
    if args.command == "sim":
        from swagbot_hw.sim import lockstep

        sets = [*args.sets, *([f'control.tracker="{args.tracker}"'] if args.tracker else [])]
        config = load_config(args.config, sets)
        if not (args.duration > 0 and math.isfinite(args.duration)):
            raise UsageError(f"--duration {args.duration}: must be a positive number of seconds")
        setup_logging(config.logging.level, config.logging.repeat_window_s, process_name="sim")
        report_path = Path(args.report) if args.report else None
        report = lockstep.run_sim(
            config,
            lockstep.SimOptions(
                args.scenario,
                args.duration,
                args.seed,
                report_path,
                stop_when_complete=not args.full_duration,
            ),
        )
        print(lockstep.summary(report, report_path))
        return 0
    if args.command == "bench":
        from swagbot_hw.bench import runner

        if args.list_faults:
            print(runner.list_faults())
            return 0
        if args.list_scenarios:
            print(runner.list_scenarios())
            return 0
        sets = [
            *args.sets,
            *([f'can.interface="{args.can}"'] if args.can else []),
            *([f'control.tracker="{args.tracker}"'] if args.tracker else []),
        ]
        config = load_config(args.config, sets)
        options = runner.resolve_options(
            config,
            args.scenario,
            args.duration,
            args.seed,
            args.report,
            args.fault,
            with_gcs=not args.no_gcs,
            record=args.record,
        )
        setup_logging(config.logging.level, config.logging.repeat_window_s, process_name="bench")
        return runner.run_bench(config, options)
    raise AssertionError(f"unhandled command {args.command}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `swagbot` console script."""
    args = _parser().parse_args(argv)
    try:
        return _dispatch(args)
    except ConfigError as error:
        print(f"configuration error: {len(error.problems)} problem(s)", file=sys.stderr)
        for problem in error.problems:
            print(f"  {problem}", file=sys.stderr)
        return EXIT_USAGE
    except UsageError as error:
        print(f"swagbot {args.command}: {error}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
