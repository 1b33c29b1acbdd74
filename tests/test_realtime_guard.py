"""The real-time guard (tests/realtime.py): a `realtime` test is skipped, with the figure, only
where the machine itself measures too slow; elsewhere its failure stays a failure."""

from __future__ import annotations

import pytest

from .conftest import REPO

TESTS = """
import pytest

@pytest.mark.realtime
def test_bench_in_real_time():
    assert False, "the controller missed its rate"

def test_not_real_time():
    assert False, "an ordinary failure"
"""


def run(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch, reference_s: str):  # type: ignore[no-untyped-def]
    monkeypatch.setenv("SWAGBOT_PROBE_REFERENCE_S", reference_s)
    monkeypatch.setenv("PYTHONPATH", str(REPO))  # the guard is tests.realtime
    pytester.makepyfile(test_guarded=TESTS)
    return pytester.runpytest_subprocess("-p", "tests.realtime", "-rs")


def test_on_a_machine_that_keeps_real_time_a_failure_stays_a_failure(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    result = run(pytester, monkeypatch, "1000")  # the probe's loop is far faster than 1000 s
    result.assert_outcomes(failed=2)


def test_on_a_machine_too_slow_only_the_real_time_test_is_skipped_with_the_figure(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    result = run(pytester, monkeypatch, "0.000001")  # the probe measures thousands of times slower
    result.assert_outcomes(failed=1, skipped=1)
    result.stdout.fnmatch_lines(["*x slower than the reference VM (limit 1.4x)*"])


def test_a_failure_while_the_machine_slowed_is_skipped_naming_the_failure(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Fast at set-up, slow when the test has failed: the machine slowed during the run.
    pytester.makeconftest(
        """
import tests.realtime as guard

calls = []

def slowdown():
    calls.append(1)
    return 1.0 if len(calls) == 1 else 5.0

guard.machine_slowdown = slowdown
"""
    )
    result = run(pytester, monkeypatch, "0.045")
    result.assert_outcomes(failed=1, skipped=1)
    result.stdout.fnmatch_lines(["*5.0x slower*it failed with: *the controller missed its rate*"])
