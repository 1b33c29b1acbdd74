"""The command line: version, help everywhere, the task table, the package layout."""

from __future__ import annotations

import subprocess
import sys

import pytest

from swagbot_hw import __version__
from swagbot_hw.config.model import SwagbotConfig
from swagbot_hw.runtime.priority import Priority
from swagbot_hw.tasks import task_table

from .conftest import CONFIG_DIR


def run(swagbot_cmd: list[str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*swagbot_cmd, *args], capture_output=True, text=True, timeout=60, check=False
    )


def test_version(swagbot_cmd: list[str]) -> None:
    result = run(swagbot_cmd, "--version")
    assert result.stdout.strip() == f"swagbot-hw {__version__}"


@pytest.mark.parametrize(
    "command",
    [
        [],
        ["run"],
        ["bench"],
        ["config"],
        ["config", "check"],
        ["config", "show"],
        ["config", "doc"],
        ["tasks"],
        ["eval", "perception"],
        ["plan"],
    ],
)
def test_help_everywhere(swagbot_cmd: list[str], command: list[str]) -> None:
    result = run(swagbot_cmd, *command, "--help")
    assert result.returncode == 0
    assert result.stdout.startswith("usage: swagbot")


def test_no_command_is_a_usage_error(swagbot_cmd: list[str]) -> None:
    assert run(swagbot_cmd).returncode == 2


def test_tasks_prints_the_table_from_the_config(swagbot_cmd: list[str], write_toml) -> None:
    path = write_toml("c.toml", "[loops.control]\nrate_hz = 25\n")
    result = run(swagbot_cmd, "tasks", "--config", str(path))
    assert result.returncode == 0
    lines = result.stdout.splitlines()
    assert lines[0].split()[:4] == ["task", "trigger", "priority", "budget"]
    control = next(line for line in lines if line.startswith("control "))
    assert "25 Hz" in control and "5 ms" in control
    assert run(swagbot_cmd, "tasks", "--config", str(CONFIG_DIR / "robot.toml")).returncode == 0


def test_task_table_priorities_follow_design() -> None:
    tasks = {t.name: t for t in task_table(SwagbotConfig())}
    assert tasks["safety"].priority is Priority.SAFETY
    assert tasks["safety"].rate_hz == 100.0 and tasks["safety"].budget_ms == 2.0
    assert tasks["control"].rate_hz == 50.0 and tasks["control"].budget_ms == 5.0
    assert all(tasks[name].critical for name in ("safety", "control", "supervisor"))
    assert tasks["camera"].priority is Priority.DRIVERS and not tasks["camera"].critical


def test_the_six_packages_import() -> None:
    subprocess.run(
        [sys.executable, "-c", "import swagbot_hw, drivers, control, planning, perception, safety"],
        check=True,
        timeout=60,
    )


FIXTURES = CONFIG_DIR.parent / "tests" / "drivers" / "fixtures"


@pytest.mark.parametrize(
    ("kind", "fixture", "summary_keys"),
    [
        ("lidar", "vlp16_packets.pcap", {"scans", "packets", "bad_packets"}),
        ("nmea", "nmea_bd982_midnight.nmea", {"checksum_errors", "unknown_sentences"}),
        ("anpp", "anpp_orientus_stream.bin", {"packets", "crc_errors", "resyncs"}),
    ],
)
def test_decode_tools_print_json_lines_then_a_summary(
    swagbot_cmd: list[str], kind: str, fixture: str, summary_keys: set[str]
) -> None:
    import json

    result = run(swagbot_cmd, "decode", kind, str(FIXTURES / fixture))
    assert result.returncode == 0, result.stderr
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(lines) >= 2
    assert summary_keys <= set(lines[-1])
