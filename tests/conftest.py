"""Shared fixtures."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO / "config"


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


@pytest.fixture
def write_toml(tmp_path: Path):  # type: ignore[no-untyped-def]
    """Write TOML text to a file in the test's temporary directory; returns its path."""

    def write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        return path

    return write
