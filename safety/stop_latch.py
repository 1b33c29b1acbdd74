"""The stop latch: while any reason is active, the command gate lets no motion through.

Any component may trip the latch with a named source and reason; only that source clears its
own reason (a fail-safe that sees a clear path cannot clear a watchdog's stale-sensor stop).
Each trip and clear is announced once in the log and kept as an event for the report.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from swagbot_hw.messages import StopReason

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LatchEvent:
    """One change of the latch: `action` is 'trip' or 'clear'."""

    stamp_s: float
    source: str
    reason: str
    action: str


class StopLatch:
    """Thread-safe set of active stop reasons, one per source."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._reasons: dict[str, StopReason] = {}
        self._events: list[LatchEvent] = []

    def trip(self, source: str, reason: str) -> bool:
        """Set the stop for `source`. Returns True if this changed anything.

        A source that is already tripped keeps its first reason and time; the repeat is not
        announced again.
        """
        now = self._clock()
        with self._lock:
            if source in self._reasons:
                return False
            self._reasons[source] = StopReason(source, reason, now)
            self._events.append(LatchEvent(now, source, reason, "trip"))
        log.warning("STOP by %s: %s", source, reason)
        return True

    def clear(self, source: str) -> bool:
        """Clear the stop of `source`. Returns True if it was set."""
        now = self._clock()
        with self._lock:
            stop = self._reasons.pop(source, None)
            if stop is None:
                return False
            self._events.append(LatchEvent(now, source, stop.reason, "clear"))
        log.warning("stop cleared by %s (was: %s)", source, stop.reason)
        return True

    @property
    def active(self) -> bool:
        """True while any reason is set."""
        return bool(self._reasons)

    def held_by(self, source: str) -> bool:
        """Whether `source` holds a stop now."""
        with self._lock:
            return source in self._reasons

    def reasons(self) -> tuple[StopReason, ...]:
        """Every active reason, oldest first."""
        with self._lock:
            return tuple(sorted(self._reasons.values(), key=lambda r: r.since_s))

    def events(self, start: int = 0) -> tuple[LatchEvent, ...]:
        """Every trip and clear since start (from index `start` on)."""
        with self._lock:
            return tuple(self._events[start:])

    @property
    def event_count(self) -> int:
        """Trips and clears so far (cheap: for polling with `events(start)`)."""
        return len(self._events)
