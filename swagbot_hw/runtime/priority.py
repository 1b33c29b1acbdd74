"""Named thread priority levels and the one function that applies them to the calling thread.

Each level names a SCHED_FIFO priority (or none: SCHED_OTHER) and a nice value to fall back
on. Real-time scheduling needs CAP_SYS_NICE or an RLIMIT_RTPRIO (systemd `LimitRTPRIO=`);
without it the thread gets its nice value instead, and the process logs one warning saying
what it wanted. Permission problems never raise: a robot on a developer's laptop must still
run, only with worse timing.

On Linux, scheduling policy, CPU affinity and nice are per thread: `sched_setscheduler(0)`
and `sched_setaffinity(0)` act on the calling thread, and `setpriority(PRIO_PROCESS, tid)`
with the thread's native id sets that thread's nice value only.
"""

import errno
import logging
import os
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum, unique

_log = logging.getLogger(__name__)


@unique
class Priority(Enum):
    """Thread priority levels, highest first; see `policy` for what each one asks for."""

    SAFETY = "safety"
    CONTROL = "control"
    DRIVERS = "drivers"
    PERCEPTION = "perception"
    PLANNER = "planner"
    LONG_TERM = "long_term"
    TELEMETRY = "telemetry"
    SUPERVISOR = "supervisor"

    @property
    def policy(self) -> "ThreadPolicy":
        """The scheduling this level asks for."""
        return _POLICIES[self]

    @property
    def fifo_priority(self) -> int | None:
        """SCHED_FIFO priority (1..99), or None for SCHED_OTHER."""
        return _POLICIES[self].fifo_priority

    @property
    def nice(self) -> int:
        """Nice value used without SCHED_FIFO (-20..19, lower runs first)."""
        return _POLICIES[self].nice

    def describe(self) -> str:
        """What this level asks for, e.g. "SCHED_FIFO 80 / nice -15" or "nice 5"."""
        return _POLICIES[self].describe()


@dataclass(frozen=True)
class ThreadPolicy:
    """Scheduling asked for by one priority level.

    Attributes:
        fifo_priority: SCHED_FIFO priority 1..99, or None for SCHED_OTHER.
        nice: nice value -20..19 used when SCHED_FIFO is not asked for or not permitted.
    """

    fifo_priority: int | None
    nice: int

    def describe(self) -> str:
        """E.g. "SCHED_FIFO 80 / nice -15" or "nice 5"."""
        if self.fifo_priority is None:
            return f"nice {self.nice}"
        return f"SCHED_FIFO {self.fifo_priority} / nice {self.nice}"


# The enum values are names, not these policies: several levels share a policy and equal
# enum values would silently become aliases of one member.
_POLICIES: dict[Priority, ThreadPolicy] = {
    Priority.SAFETY: ThreadPolicy(fifo_priority=80, nice=-15),
    Priority.CONTROL: ThreadPolicy(fifo_priority=70, nice=-10),
    Priority.DRIVERS: ThreadPolicy(fifo_priority=60, nice=-5),
    Priority.SUPERVISOR: ThreadPolicy(fifo_priority=None, nice=0),
    # SCHED_FIFO, low: a perception thread holds the GIL for most of its 15–60 ms a rotation,
    # and one that another process preempts while holding it stalls the FIFO control loop
    # behind it (no priority inheritance for the GIL). Measured: BENCHMARKS.md, perception.
    Priority.PERCEPTION: ThreadPolicy(fifo_priority=10, nice=0),
    Priority.TELEMETRY: ThreadPolicy(fifo_priority=None, nice=5),
    Priority.PLANNER: ThreadPolicy(fifo_priority=None, nice=5),
    Priority.LONG_TERM: ThreadPolicy(fifo_priority=None, nice=10),
}

_warned_lock = threading.Lock()
_warned = False


def describe_levels() -> list[tuple[str, str]]:
    """(level name, what it asks for) for every level, highest first, for printing."""
    return [(level.name, level.describe()) for level in Priority]


def apply_thread_priority(level: Priority, cpus: Iterable[int] | None = None) -> str:
    """Apply a priority level (and optionally a CPU set) to the calling thread.

    SCHED_FIFO is tried where the level has one; otherwise, or when it is refused, the thread
    runs SCHED_OTHER at the level's nice value. A refusal is logged as one warning per
    process; later refusals in other threads are logged at debug level only.

    Args:
        level: the priority level.
        cpus: CPU numbers to pin the thread to; None leaves the affinity unchanged.

    Returns:
        What is now in effect, e.g. "SCHED_FIFO 80", "nice 5",
        "nice 0 (wanted SCHED_FIFO 80 / nice -15: not permitted)", with ", cpus 0,1" appended
        when `cpus` was given.

    Raises:
        ValueError: if `cpus` is empty, holds something other than CPU numbers of this machine,
            or names no CPU this process may use.
    """
    cpu_suffix = "" if cpus is None else _apply_affinity(_validated_cpus(cpus))
    policy = level.policy
    fifo_refusal: str | None = None
    if policy.fifo_priority is None:
        _leave_real_time()
    else:
        fifo_refusal = _try_fifo(policy.fifo_priority)
        if fifo_refusal is None:
            return f"SCHED_FIFO {policy.fifo_priority}{cpu_suffix}"
    applied_nice, nice_refusal = _apply_nice(policy.nice)
    if fifo_refusal is None and nice_refusal is None:
        return f"nice {applied_nice}{cpu_suffix}"
    if nice_refusal is None:
        description = f"nice {applied_nice} (SCHED_FIFO {policy.fifo_priority}: {fifo_refusal})"
    else:
        description = f"nice {applied_nice} (wanted {policy.describe()}: {nice_refusal})"
    _warn_once(level, description)
    return description + cpu_suffix


def _validated_cpus(cpus: Iterable[int]) -> set[int]:
    cpu_set = set(cpus)
    if not cpu_set:
        raise ValueError("cpus must name at least one CPU, got an empty set")
    cpu_count = os.cpu_count() or 1
    for cpu in cpu_set:
        if isinstance(cpu, bool) or not isinstance(cpu, int) or not 0 <= cpu < cpu_count:
            raise ValueError(f"cpus: {cpu!r} is not a CPU number in 0..{cpu_count - 1}")
    return cpu_set


def _apply_affinity(cpu_set: set[int]) -> str:
    if not hasattr(os, "sched_setaffinity"):
        return ", cpus unchanged (affinity not supported here)"
    try:
        os.sched_setaffinity(0, cpu_set)
    except OSError as error:
        if error.errno == errno.EINVAL:
            # Offline or outside this process's cpuset (container, systemd CPUAffinity=).
            raise ValueError(f"cpus {sorted(cpu_set)}: none is usable by this process") from error
        return f", cpus unchanged ({_reason(error)})"
    return ", cpus " + ",".join(str(cpu) for cpu in sorted(cpu_set))


def _try_fifo(fifo_priority: int) -> str | None:
    """Switch the calling thread to SCHED_FIFO; return None, or why it was refused."""
    if not hasattr(os, "sched_setscheduler"):
        return "not supported on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
    except OSError as error:
        return _reason(error)
    return None


def _leave_real_time() -> None:
    # A thread may inherit SCHED_FIFO from the thread that created it; a SCHED_OTHER level
    # must not keep it, and dropping real-time scheduling is always permitted.
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _apply_nice(nice: int) -> tuple[int, str | None]:
    """Set the calling thread's nice value; return the value in effect and any refusal."""
    thread_id = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, thread_id, nice)
    except OSError as error:
        return os.getpriority(os.PRIO_PROCESS, thread_id), _reason(error)
    return nice, None


def _reason(error: OSError) -> str:
    if error.errno in (errno.EPERM, errno.EACCES):
        return "not permitted"
    return error.strerror or str(error)


def _warn_once(level: Priority, description: str) -> None:
    global _warned
    with _warned_lock:
        first = not _warned
        _warned = True
    thread_name = threading.current_thread().name
    if first:
        _log.warning(
            "thread priority for %s in thread %r: %s; grant CAP_SYS_NICE or LimitRTPRIO= / "
            "LimitNICE= for real-time scheduling (further refusals are logged at debug level)",
            level.name,
            thread_name,
            description,
        )
    else:
        _log.debug("thread priority for %s in thread %r: %s", level.name, thread_name, description)
