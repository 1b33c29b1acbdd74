"""Thread priority levels: what each asks for, what the calling thread gets, the fallback.

Every call that changes scheduling runs in a fresh thread that ends straight after, so the
pytest thread never becomes real-time. SCHED_FIFO may or may not be permitted where the tests
run (root in a container usually may); the tests accept either outcome but check that the
description matches what the thread really got, and force the refusal with monkeypatch.
"""

import errno
import logging
import os
import threading
from collections.abc import Callable
from typing import TypeVar

import pytest

from swagbot_hw.runtime import priority
from swagbot_hw.runtime.priority import Priority, apply_thread_priority, describe_levels

T = TypeVar("T")

SPEC = {
    Priority.SAFETY: (80, -15),
    Priority.CONTROL: (70, -10),
    Priority.DRIVERS: (60, -5),
    Priority.SUPERVISOR: (None, 0),
    Priority.PERCEPTION: (10, 0),
    Priority.TELEMETRY: (None, 5),
    Priority.PLANNER: (None, 5),
    Priority.LONG_TERM: (None, 10),
}


def in_fresh_thread(function: Callable[[], T]) -> T:
    """Run `function` in a new thread and return its result or raise its exception."""
    outcome: list[T] = []
    failure: list[BaseException] = []

    def target() -> None:
        try:
            outcome.append(function())
        except BaseException as error:
            failure.append(error)

    thread = threading.Thread(target=target, name="priority-test")
    thread.start()
    thread.join(timeout=10.0)
    assert not thread.is_alive()
    if failure:
        raise failure[0]
    return outcome[0]


def own_scheduling() -> tuple[int, int, int]:
    """(policy, SCHED_FIFO priority, nice) of the calling thread."""
    return (
        os.sched_getscheduler(0),
        os.sched_getparam(0).sched_priority,
        os.getpriority(os.PRIO_PROCESS, threading.get_native_id()),
    )


def refuse(*args: object) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


@pytest.fixture
def warned_reset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(priority, "_warned", False)


@pytest.mark.parametrize("level", list(Priority))
def test_each_level_asks_for_the_documented_scheduling(level: Priority) -> None:
    assert (level.fifo_priority, level.nice) == SPEC[level]


def test_levels_are_distinct_members() -> None:
    # Equal enum values would make aliases; every level must be its own member.
    assert len(Priority) == len(SPEC) == 8


def test_describe_levels_lists_every_level_highest_first() -> None:
    levels = describe_levels()
    assert [name for name, _ in levels] == [level.name for level in Priority]
    assert levels[0] == ("SAFETY", "SCHED_FIFO 80 / nice -15")
    assert Priority.TELEMETRY.describe() == "nice 5"
    assert dict(levels)["PERCEPTION"] == "SCHED_FIFO 10 / nice 0"
    assert dict(levels)["LONG_TERM"] == "nice 10"


@pytest.mark.parametrize("level", list(Priority))
def test_description_matches_what_the_thread_got(level: Priority) -> None:
    main_before = own_scheduling()

    def apply() -> tuple[str, tuple[int, int, int]]:
        return apply_thread_priority(level), own_scheduling()

    description, (policy, fifo_priority, nice) = in_fresh_thread(apply)
    if description.startswith("SCHED_FIFO"):
        assert description == f"SCHED_FIFO {level.fifo_priority}"
        assert (policy, fifo_priority) == (os.SCHED_FIFO, level.fifo_priority)
    else:
        assert policy == os.SCHED_OTHER
        assert description.startswith(f"nice {nice}")
        if "(" not in description:
            assert nice == level.nice
    assert own_scheduling() == main_before  # only the calling thread changed


def test_refused_fifo_falls_back_to_nice(
    monkeypatch: pytest.MonkeyPatch, warned_reset: None
) -> None:
    calls: list[tuple[int, int, int]] = []
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", lambda *args: calls.append(args))

    def apply() -> tuple[str, int]:
        return apply_thread_priority(Priority.SAFETY), threading.get_native_id()

    description, thread_id = in_fresh_thread(apply)
    assert description == "nice -15 (SCHED_FIFO 80: not permitted)"
    assert calls == [(os.PRIO_PROCESS, thread_id, -15)]


def test_refused_fifo_and_nice_keeps_the_current_nice(
    monkeypatch: pytest.MonkeyPatch, warned_reset: None
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", refuse)

    def apply() -> tuple[str, int]:
        return apply_thread_priority(Priority.SAFETY), own_scheduling()[2]

    description, nice = in_fresh_thread(apply)
    assert description == f"nice {nice} (wanted SCHED_FIFO 80 / nice -15: not permitted)"


def test_refusals_log_one_warning_per_process(
    monkeypatch: pytest.MonkeyPatch, warned_reset: None, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", refuse)
    levels = [Priority.SAFETY, Priority.CONTROL, Priority.DRIVERS] * 3
    barrier = threading.Barrier(len(levels))
    descriptions: list[str] = []

    def apply(level: Priority) -> None:
        barrier.wait()
        descriptions.append(apply_thread_priority(level))

    with caplog.at_level(logging.DEBUG, logger=priority.__name__):
        threads = [threading.Thread(target=apply, args=(level,)) for level in levels]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=10.0)
    assert len(descriptions) == len(levels)
    warnings = [record for record in caplog.records if record.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "wanted SCHED_FIFO" in warnings[0].getMessage()
    assert "not permitted" in warnings[0].getMessage()
    debug_records = [record for record in caplog.records if record.levelno == logging.DEBUG]
    assert len(debug_records) == len(levels) - 1


def test_a_normal_level_leaves_inherited_real_time_scheduling() -> None:
    def parent() -> tuple[str, tuple[int, int, int]]:
        # A thread started by a SCHED_FIFO thread inherits SCHED_FIFO (where it was granted).
        apply_thread_priority(Priority.SAFETY)
        return in_fresh_thread(lambda: (apply_thread_priority(Priority.PLANNER), own_scheduling()))

    description, (policy, _, nice) = in_fresh_thread(parent)
    assert policy == os.SCHED_OTHER
    assert description == f"nice {nice}"
    assert nice == 5


def test_cpus_pin_the_calling_thread_only() -> None:
    main_affinity = os.sched_getaffinity(0)

    def apply() -> tuple[str, set[int]]:
        return apply_thread_priority(Priority.LONG_TERM, cpus=[0]), os.sched_getaffinity(0)

    description, affinity = in_fresh_thread(apply)
    assert affinity == {0}
    assert description == "nice 10, cpus 0"
    assert os.sched_getaffinity(0) == main_affinity


@pytest.mark.parametrize("cpus", [[], [-1], [os.cpu_count() or 1], [0.5], ["0"], [True]])
def test_invalid_cpu_set_raises_and_changes_nothing(cpus: list[object]) -> None:
    def apply() -> tuple[int, int, int]:
        before = own_scheduling()
        with pytest.raises(ValueError, match="cpus"):
            apply_thread_priority(Priority.LONG_TERM, cpus=cpus)  # type: ignore[arg-type]
        assert own_scheduling() == before
        return before

    in_fresh_thread(apply)


def test_cpu_set_the_kernel_rejects_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    def reject(pid: int, cpus: set[int]) -> None:
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(os, "sched_setaffinity", reject)
    with pytest.raises(ValueError, match="cpus"):
        in_fresh_thread(lambda: apply_thread_priority(Priority.LONG_TERM, cpus={0}))
