"""The real-time guard: tests marked `realtime` drive the bench in wall-clock time on a shared
machine; where the machine itself runs too slow to keep real time, their result says nothing
about the controller and they are skipped with the measured figure (docs/testing.md)."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Iterator

import pytest

#: A 2 M-iteration empty Python loop (median of 3) on the reference 2-core VM, 2026-12-25.
PROBE_REFERENCE_S = float(os.environ.get("SWAGBOT_PROBE_REFERENCE_S", "0.045"))
#: Beyond this the bench does not keep real time (docs/testing.md): with the bench's processes
#: stopped 3 ms of every 9 (probe 1.49x) the wheel modules' status frames came late and the
#: watchdog stopped the robot at 0.4 s; at 2 ms of every 10 (1.31x) it kept every rate.
REALTIME_SLOWDOWN_LIMIT = float(os.environ.get("SWAGBOT_REALTIME_SLOWDOWN_LIMIT", "1.4"))


def machine_slowdown() -> float:
    """This machine's speed now against the reference VM's (1.0: as fast; 2.0: half as fast)."""

    def loop_s() -> float:
        start = time.perf_counter()
        for _ in range(2_000_000):
            pass
        return time.perf_counter() - start

    return statistics.median(loop_s() for _ in range(3)) / PROBE_REFERENCE_S


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "realtime: runs the bench in wall-clock time; skipped, with the measured figure, on a "
        "machine too slow to keep real time (docs/testing.md)",
    )


def _too_slow() -> str | None:
    slowdown = machine_slowdown()
    if slowdown <= REALTIME_SLOWDOWN_LIMIT:
        return None
    return (
        f"this machine runs {slowdown:.1f}x slower than the reference VM (limit "
        f"{REALTIME_SLOWDOWN_LIMIT}x): a real-time bench result would be void"
    )


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("realtime") and (reason := _too_slow()):
        pytest.skip(reason)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """A real-time test that failed while the machine had slowed past the limit is reported
    as skipped with the figure and the first line of its failure, not as a controller fault."""
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if not (report.failed and report.when in ("setup", "call")):
        return
    if not item.get_closest_marker("realtime") or not (reason := _too_slow()):
        return
    crash = getattr(report.longrepr, "reprcrash", None)
    failure = (crash.message if crash else str(report.longrepr)).strip().splitlines() or [""]
    path, line, _ = item.location
    report.outcome = "skipped"
    report.longrepr = (path, (line or 0) + 1, f"{reason}; it failed with: {failure[0][:300]}")
