"""Shared fixtures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO / "config"

#: The real-time guard for the bench tests (the `realtime` marker); pytester for its own test.
pytest_plugins = ["tests.realtime", "pytester"]


@pytest.fixture(scope="session", autouse=True)
def _fresh_field_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The simulated fields' terrain and roadmap files (`swagbot_hw/sim/field_files.py`) are
    built afresh in each test session, so the suite never rests on a cache an earlier run
    left; an explicit SWAGBOT_CACHE_DIR is kept (a developer's faster reruns)."""
    if os.environ.get("SWAGBOT_CACHE_DIR"):
        yield
        return
    os.environ["SWAGBOT_CACHE_DIR"] = str(tmp_path_factory.mktemp("swagbot-cache"))
    try:
        yield
    finally:
        os.environ.pop("SWAGBOT_CACHE_DIR", None)


@pytest.fixture
def swagbot_cmd() -> list[str]:
    """The `swagbot` console script of this venv, as a subprocess command prefix."""
    return [sys.executable, "-m", "swagbot_hw.cli"]


#: The quiet mission bench run: seed 1, 40 s, no crowd, no camera (the lock-step sim has none).
QUIET_MISSION_SEED = 1
QUIET_MISSION_DURATION_S = 40.0


@pytest.fixture(scope="session")
def quiet_mission_bench(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The report of one bench `mission` run without a crowd or a camera, shared by the tests
    that read it (tests/bench/test_driving_bench.py checks the mission, tests/sim/test_lockstep.py
    compares it with the lock-step sim): a bench run is real time, the suite's scarcest
    resource. Without the camera the bench's plant also keeps up on a loaded 2-core machine,
    which the comparison needs (a starved bench stops and goes)."""
    report_path = tmp_path_factory.mktemp("quiet-mission") / "report.json"
    command = [
        sys.executable,
        "-m",
        "swagbot_hw.cli",
        "bench",
        "--config",
        str(CONFIG_DIR / "bench.toml"),
        "--scenario",
        "mission",
        "--duration",
        str(QUIET_MISSION_DURATION_S),
        "--seed",
        str(QUIET_MISSION_SEED),
        "--set",
        "sim.crowd.enabled=false",
        "--set",
        "camera.enabled=false",
        "--report",
        str(report_path),
    ]
    result = subprocess.run(
        command,
        capture_output=True,
        text=True,
        timeout=QUIET_MISSION_DURATION_S + 120,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(report_path.read_text())


@pytest.fixture
def write_toml(tmp_path: Path):  # type: ignore[no-untyped-def]
    """Write TOML text to a file in the test's temporary directory; returns its path."""

    def write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        return path

    return write
