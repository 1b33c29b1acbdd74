"""`swagbot mavlink …`: field tools of the ground-station link.

- `swagbot mavlink keygen FILE [--passphrase TEXT] [--force]` writes a 32-byte MAVLink 2
  signing key, mode 0600. The key is SHA-256 of a passphrase (random unless given), the same
  derivation MAVProxy (`signing setup PASSPHRASE`) and QGroundControl use; the passphrase is
  printed once so the ground station can be given the same key. Exit 0 on success, 2 when the
  file exists (without `--force`) or cannot be written.
- `swagbot mavlink params [--config FILE]` prints the parameter table: id, type, live, config
  key (the mapping of `drivers.mavlink_params`), and an enumeration's values by index. Exit 0,
  or 2 for a bad config.
"""

from __future__ import annotations

import argparse
import sys

HELP = "MAVLink link tools: signing keys, the parameter table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `keygen` and `params` actions to the `mavlink` subcommand's parser."""
    actions = parser.add_subparsers(dest="mavlink_command", required=True, metavar="ACTION")
    keygen = actions.add_parser(
        "keygen",
        help="write a 32-byte signing key file (mode 0600)",
        description="Write a MAVLink 2 signing key: SHA-256 of a passphrase (random unless "
        "given), printed once for the ground station.",
    )
    keygen.add_argument("file", metavar="FILE", help="key file to create")
    keygen.add_argument(
        "--passphrase", metavar="TEXT", help="derive the key from this passphrase instead"
    )
    keygen.add_argument("--force", action="store_true", help="replace an existing key file")
    params = actions.add_parser("params", help="print the MAVLink parameter table")
    params.add_argument("--config", metavar="FILE", help="config file (default: the defaults)")


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the exit code."""
    if args.mavlink_command == "keygen":
        return _keygen(args.file, args.passphrase, args.force)
    return _params(args.config)


def _keygen(path: str, passphrase: str | None, force: bool) -> int:
    from drivers.mavlink_signing import key_from_passphrase, random_passphrase, write_key_file

    chosen = passphrase if passphrase is not None else random_passphrase()
    if not chosen:
        print("swagbot mavlink keygen: the passphrase is empty", file=sys.stderr)
        return 2
    try:
        write_key_file(path, key_from_passphrase(chosen), overwrite=force)
    except FileExistsError as error:
        print(f"swagbot mavlink keygen: {error}; use --force to replace it", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"swagbot mavlink keygen: {path}: {error.strerror or error}", file=sys.stderr)
        return 2
    print(f"wrote signing key {path} (mode 0600)")
    if passphrase is None:
        print(f"passphrase for the ground station (shown once): {chosen}")
    print("MAVProxy: signing setup PASSPHRASE; QGroundControl: add the same passphrase as a key")
    return 0


def _params(config_path: str | None) -> int:
    from drivers.mavlink_params import ParameterServer
    from swagbot_hw.config import SwagbotConfig, load_config
    from swagbot_hw.errors import ConfigError

    try:
        config = load_config(config_path) if config_path else SwagbotConfig()
    except ConfigError as error:
        for problem in error.problems:
            print(f"  {problem}", file=sys.stderr)
        return 2
    server = ParameterServer(config)
    print(f"{'index':>5}  {'id':<16}  {'type':<6}  {'live':<4}  {'value':>12}  key")
    for spec in server.specs:
        value = server.value_of(spec).value
        values = (
            " (" + ", ".join(f"{i} {choice}" for i, choice in enumerate(spec.choices)) + ")"
            if spec.choices
            else ""
        )
        print(
            f"{spec.index:>5}  {spec.param_id:<16}  {spec.kind:<6}  "
            f"{'yes' if spec.live else 'no':<4}  {value:>12g}  {spec.key_path}{values}"
        )
    return 0
