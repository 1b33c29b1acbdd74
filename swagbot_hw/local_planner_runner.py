"""Where the local planner runs: beside the caller, or in its own process.

`LocalPlanning` (swagbot_hw/local_planning.py) submits one `PlanRequest` per planning step and
collects the answer at the next step: the paper's one-step planning delay (§3.4), so the
mode switcher follows a plan made from the state it expected the robot to be in by now.

- `ProcessPlannerRunner`, the controller's (`planning.local.backend = "process"`): a spawned
  worker process holds the planner and answers over a pipe, so the planner's 150 ms of
  Python and torch per step never hold the controller's interpreter. As a thread, MCTS-CV
  stretched a 1 ms sleeper's p99 wake-up from 2.7 ms to 10.2 ms and its worst to 112 ms
  (`benchmarks/local_planner_gil.py`, BENCHMARKS.md); the safety and control loops run on
  that interpreter. At each step the thread waits up to `step_s − budget_s` (50 ms) on the
  pipe for the previous step's answer. The worker plans the newest request it holds (older
  ones are dropped, counted), and an answer that comes a step late is still taken, counted
  as late. A worker
  that dies, or holds a request for `planning.local.process_hang_s`, is killed and started
  again, counted and announced; while no plan comes, the mode switcher's
  `plan_timeout_s` stops the robot in dynamic mode (docs/planners.md).
- `InlinePlannerRunner`: plans in the caller's thread at submit (the lock-step simulation,
  whose one thread and virtual clock need no process, and tests).
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing
import multiprocessing.connection
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from planning.local.base import (
    AgentObservation,
    LocalPlan,
    LocalPlanner,
    LocalPlanStatus,
    RobotState,
)
from planning.local.factory import build_local_planner, engages_dynamic_mode
from swagbot_hw.config import SwagbotConfig, with_overrides
from swagbot_hw.errors import ConfigError, SwagbotError

log = logging.getLogger(__name__)

#: How long a stopping worker gets to exit before it is killed (s).
_CLOSE_WAIT_S = 2.0


@dataclass(frozen=True)
class PlanRequest:
    """One planning step's inputs (see planning/local/base.py); `seq` orders them."""

    seq: int
    robot: RobotState
    agents: tuple[AgentObservation, ...]
    occupancy: Any
    local_goal_xy_m: tuple[float, float]
    budget_s: float
    step_s: float


def solve(planner: LocalPlanner, request: PlanRequest) -> LocalPlan:
    """The planner's answer; an exception becomes a FAILED plan that names it (the mode
    switcher stops on it), never an exception in the caller."""
    try:
        return planner.plan(
            request.robot,
            request.agents,
            request.occupancy,
            request.local_goal_xy_m,
            request.budget_s,
        )
    except Exception as error:
        log.exception("local planner %s raised", planner.name)
        robot = request.robot
        return LocalPlan(
            np.array([[robot.x_m, robot.y_m]]),
            LocalPlanStatus.FAILED,
            request.step_s,
            stats={"exception": type(error).__name__},
            note=f"{type(error).__name__}: {error}",
        )


class PlannerRunner(Protocol):
    """Runs a local planner for `LocalPlanning` (module docstring)."""

    name: str
    engages_dynamic_mode: bool

    def submit(self, request: PlanRequest) -> None:
        """Ask for a plan; never blocks on the planner's work in the process backend."""
        ...

    def collect(self, wait_s: float = 0.0) -> LocalPlan | None:
        """The newest answer not yet collected, or None; waits up to `wait_s` for the answer
        to the newest request (the process backend: a wait on the pipe, not the GIL)."""
        ...

    def switch(self, name: str) -> None:
        """Plan with the planner called `name` from now on (the process backend: once its
        worker has built it; until then, and if it cannot, with the old one)."""
        ...

    def report(self) -> dict[str, Any]:
        """Counters for the report's `local_planning.runner`."""
        ...

    def close(self) -> None:
        """Stop the planner (idempotent)."""
        ...


class InlinePlannerRunner:
    """Plans at submit, in the caller's thread; collect returns that plan once."""

    def __init__(
        self,
        planner: LocalPlanner,
        config: SwagbotConfig | None = None,
        *,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.planner = planner
        self.config = config
        self.clock = clock  # the clock a planner switched to plans on
        self.name = planner.name
        self.engages_dynamic_mode = engages_dynamic_mode(planner)
        self._answer: LocalPlan | None = None
        self.requests = 0

    def submit(self, request: PlanRequest) -> None:
        self.requests += 1
        self._answer = solve(self.planner, request)

    def collect(self, wait_s: float = 0.0) -> LocalPlan | None:
        answer, self._answer = self._answer, None
        return answer

    def switch(self, name: str) -> None:
        """Raises ConfigError (a planner that cannot be built), SwagbotError (no config)."""
        if self.config is None:
            raise SwagbotError("this inline runner was given a planner, not a config")
        self.planner = build_local_planner(name, self.config, self.clock)
        self.name = self.planner.name
        self.engages_dynamic_mode = engages_dynamic_mode(self.planner)

    def report(self) -> dict[str, Any]:
        return {"backend": "inline", "requests": self.requests}

    def close(self) -> None:
        return None


def _worker_main(conn: multiprocessing.connection.Connection, config: SwagbotConfig) -> None:
    """The planner process: build the planner, then answer the newest request until told to
    stop (or the controller's end of the pipe closes)."""
    # ^C reaches the whole process group: the controller stops this worker itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        planner = build_local_planner(config.planning.local.planner, config)
    except ConfigError as error:  # the controller refuses to start, naming the key
        conn.send(("config_error", error.problems))
        return
    except Exception as error:
        conn.send(("error", f"{type(error).__name__}: {error}"))
        return
    conn.send(("ready", planner.name, engages_dynamic_mode(planner)))
    while True:
        try:
            message = conn.recv()
            dropped = 0
            while message[0] == "plan" and conn.poll():  # plan the newest, drop the older
                message = conn.recv()
                dropped += 1
        except (EOFError, OSError):
            return
        if message[0] == "stop":
            return
        if message[0] == "use":
            try:
                planner = build_local_planner(message[1], config)
            except Exception as error:  # the old planner stays
                conn.send(("switch_failed", message[1], f"{type(error).__name__}: {error}"))
            else:
                conn.send(("ready", planner.name, engages_dynamic_mode(planner)))
            continue
        request: PlanRequest = message[1]
        plan = solve(planner, request)
        try:
            conn.send(("plan", request.seq, plan, dropped))
        except (BrokenPipeError, OSError):
            return


class ProcessPlannerRunner:
    """The controller's backend: the planner in a worker process (module docstring).

    Used from one thread (the `local_planner` task's); `report` may be read from another.
    The first start waits for the worker to build its planner; a restart does not (the
    worker's "ready" is read by a later `collect`).

    Raises (at construction):
        ConfigError: the worker could not build the planner (a bad model file, named).
        SwagbotError: the worker failed otherwise, or did not start in `start_timeout_s`.
    """

    def __init__(
        self,
        config: SwagbotConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        notify: Callable[[str, str], None] | None = None,
        start_timeout_s: float = 120.0,
    ) -> None:
        self.config = config
        self.clock = clock
        self.hang_s = config.planning.local.process_hang_s
        self._notify = notify or (lambda text, level: log.warning("%s", text))
        self._context = multiprocessing.get_context("spawn")
        self.name: str = config.planning.local.planner
        self.engages_dynamic_mode = True
        self._closed = False
        self.error = ""
        self.requests = 0
        self.answers = 0
        self.late_answers = 0
        self.dropped_requests = 0
        self.restarts = 0
        self.switches = 0
        self._switching = ""
        self.last_restart_reason = ""
        self._last_seq = 0
        self._collected_seq = 0
        self._sent: dict[int, float] = {}  # seq → sent at (s), until answered or superseded
        self._spawn()
        if not self._conn.poll(start_timeout_s):
            self._kill()
            raise SwagbotError(f"local planner process did not start in {start_timeout_s:g} s")
        try:
            self._receive()
        except ConfigError:
            self._kill()
            raise
        if self.error or not self._ready:
            self._kill()
            raise SwagbotError(self.error or "local planner process ended at start")

    def _spawn(self) -> None:
        parent, child = self._context.Pipe()
        process = self._context.Process(
            target=_worker_main, args=(child, self.config), name="swagbot-local-planner"
        )
        process.daemon = True
        process.start()
        child.close()
        self._conn, self._process = parent, process
        self._ready = False
        self._ready_s = math.inf  # when the worker said ready: it answers nothing before

    def submit(self, request: PlanRequest) -> None:
        if self._closed:
            return
        self.requests += 1
        self._last_seq = request.seq
        self._sent[request.seq] = self.clock()
        with contextlib.suppress(BrokenPipeError, OSError):  # a dead worker: collect restarts it
            self._conn.send(("plan", request))

    def switch(self, name: str) -> None:
        if self._closed or name == self.name:
            return
        self._switching = name
        self._ready_s = math.inf  # building a planner (seconds for torch) is not a hang
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(("use", name))

    def collect(self, wait_s: float = 0.0) -> LocalPlan | None:
        if self._closed:
            return None
        if wait_s > 0.0 and self._ready and self._collected_seq < self._last_seq:
            with contextlib.suppress(EOFError, OSError):
                self._conn.poll(wait_s)
        newest = self._receive()
        self._check_health()
        return newest

    def _receive(self) -> LocalPlan | None:
        newest: LocalPlan | None = None
        try:
            while self._conn.poll():
                message = self._conn.recv()
                if message[0] == "plan":
                    newest = self._answer(*message[1:]) or newest
                elif message[0] == "ready":
                    previous = self.name
                    _, self.name, self.engages_dynamic_mode = message
                    self._ready, self._ready_s = True, self.clock()
                    if self.restarts:
                        log.info("local planner process ready again: %s", self.name)
                    if self._switching and self.name == self._switching:
                        self._switching = ""
                        self.switches += 1
                        # Only a planner built is the one a restarted worker builds.
                        self.config = with_overrides(
                            self.config, {"planning.local.planner": self.name}
                        )
                        self._notify(f"Local planner now {self.name} (was {previous})", "info")
                elif message[0] == "switch_failed":
                    self._switching = ""
                    self._ready_s = self.clock()
                    self._notify(
                        f"Local planner stays {self.name}: {message[1]} failed ({message[2]})",
                        "error",
                    )
                elif message[0] == "config_error":
                    if not self.restarts:
                        raise ConfigError(message[1])
                    self.error = "; ".join(str(problem) for problem in message[1])
                else:
                    self.error = f"local planner process failed: {message[1]}"
        except (EOFError, OSError):
            pass  # the worker died: the liveness check restarts it
        return newest

    def _answer(self, seq: int, plan: LocalPlan, dropped: int) -> LocalPlan | None:
        self.dropped_requests += dropped
        if seq <= self._collected_seq:
            return None
        self.answers += 1
        if seq < self._last_seq:
            self.late_answers += 1  # a newer request is already waiting
        self._collected_seq = seq
        for older in [s for s in self._sent if s <= seq]:
            del self._sent[older]
        return plan

    def _check_health(self) -> None:
        if self.error:
            return  # a worker that cannot build its planner is not restarted in a loop
        if not self._process.is_alive():
            self._restart(f"local planner process died (exit code {self._process.exitcode})")
            return
        if self._ready and self._sent:
            # Timed from the worker's ready: a starting worker (seconds of imports on a
            # loaded machine) is not a hung one.
            waited_s = self.clock() - max(min(self._sent.values()), self._ready_s)
            if waited_s > self.hang_s:
                self._restart(
                    f"local planner process hung: no answer in {waited_s:.1f} s "
                    f"(planning.local.process_hang_s {self.hang_s:g} s)"
                )

    def _restart(self, why: str) -> None:
        self.restarts += 1
        self.last_restart_reason = why
        log.error("%s: restarting it", why)
        self._notify(f"{why}: restarting it", "error")
        self._kill()
        self._sent.clear()  # the old worker's requests are gone; the next step asks anew
        self._spawn()
        if self._switching:  # asked of the old worker: ask the new one
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(("use", self._switching))

    def _kill(self) -> None:
        with contextlib.suppress(Exception):
            if self._process.is_alive():
                self._process.kill()
            self._process.join(timeout=_CLOSE_WAIT_S)
        with contextlib.suppress(OSError):
            self._conn.close()

    def report(self) -> dict[str, Any]:
        return {
            "backend": "process",
            "requests": self.requests,
            "answers": self.answers,
            "late_answers": self.late_answers,
            "dropped_requests": self.dropped_requests,
            "restarts": self.restarts,
            "switches": self.switches,
            **({"last_restart_reason": self.last_restart_reason} if self.restarts else {}),
            **({"error": self.error} if self.error else {}),
        }

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(("stop",))
        self._process.join(timeout=_CLOSE_WAIT_S)
        self._kill()


def make_runner(
    config: SwagbotConfig, *, notify: Callable[[str, str], None] | None = None
) -> PlannerRunner:
    """The runner `planning.local.backend` names, for `planning.local.planner`.

    Raises:
        ConfigError: a planner that cannot be built (named by key).
        SwagbotError: the worker process did not start.
    """
    if config.planning.local.backend == "process":
        return ProcessPlannerRunner(config, notify=notify)
    return InlinePlannerRunner(build_local_planner(config.planning.local.planner, config), config)


def as_runner(planner: LocalPlanner | PlannerRunner) -> PlannerRunner:
    """A runner as is; a bare planner wrapped to plan inline."""
    if isinstance(planner, (InlinePlannerRunner, ProcessPlannerRunner)):
        return planner
    if hasattr(planner, "submit") and hasattr(planner, "collect"):  # another runner
        return cast(PlannerRunner, planner)
    return InlinePlannerRunner(planner)
