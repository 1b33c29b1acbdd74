"""The long-term planner in the controller: mission plans made off the loops' interpreter.

A plan request (`PlanRequest`: the robot's pose, the mission's waypoints in the local frame,
keep order or not, the state of charge) is answered by a `MissionPlan` (swagbot_hw.messages):
the visit order, one reference path per leg, the energy and time estimate and the battery
check, or a refusal that names the waypoint or gives the numbers. `docs/planning-mission.md`
describes how the autopilot uses it.

Two backends share `solve`, the pure part:

- `ProcessMissionPlanner`, the controller's: a worker process holds the roadmap and answers
  over a pipe. Not a thread, because the planner's hot parts hold the GIL: scipy's Dijkstra
  over 96 sources of a 120 000-node graph kept the interpreter for 63 ms in one call
  (measured here), and a mission query on a 2 ha roadmap takes 0.2–0.5 s, so a planner
  thread would stall the 100 Hz control loop and the safety thread for that long. The worker
  runs at nice 5; a request on which it has spent `planning.long_term.plan_timeout_s` of CPU
  (read from /proc, so a worker starved by a busy machine is not taken for a hung one), or
  `plan_wall_timeout_s` of wall time however little it ran (a deadlock), is a hung planner:
  the health item `planner` fails (the watchdog stops the robot), the process is killed and
  started again, and the requests it held are sent to the new one.
- `InlineMissionPlanner`: answers in the caller's thread (the lock-step simulation, which
  has one thread and a virtual clock, and tests).

Faults for the bench (`planner_hang`, `planner_exception`) are injected into the backend, so
they take the same path as a real hang or a real exception.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from swagbot_hw.config import SwagbotConfig
from swagbot_hw.errors import ConfigError, ConfigProblem, SwagbotError
from swagbot_hw.messages import MissionPlan, PlannedLeg, PlanStatus

log = logging.getLogger(__name__)

MissionEnd = Literal["last", "free"]

#: The worker's nice: below the controller's SCHED_OTHER threads, but not so far that a busy
#: neighbour starves it (nice 10 has a third of nice 5's CFS weight: beside the bench's plant
#: on 2 cores a 2 s plan took over 10 s there, and the plan timeout restarted it in a loop).
_WORKER_NICE = 5
#: Kernel clock ticks per second, the unit of /proc/PID/stat's CPU times.
_CLOCK_TICKS_HZ = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0
#: How long `close` waits for the worker to exit before killing it (s).
_CLOSE_WAIT_S = 2.0


@dataclass(frozen=True)
class PlanRequest:
    """Plan a route from `start_xy_yaw` through the waypoints `goals_xy_m` (local, m), which
    are mission items `indices` (MAVLink seq), in that order when `keep_order`."""

    request_id: int
    mission_stamp_s: float
    start_xy_yaw: tuple[float, float, float]
    indices: tuple[int, ...]
    goals_xy_m: tuple[tuple[float, float], ...]
    keep_order: bool
    end: MissionEnd
    state_of_charge_ratio: float | None
    """None: no battery reading; checked against a full battery, and the plan says so."""


# --- the pure part -----------------------------------------------------------------------------


def solve(planner: Any, request: PlanRequest) -> MissionPlan:
    """Answer one request with `planner` (a `planning.long_term.LongTermPlanner`); every
    error becomes a refusal (the mission cannot be done as asked) or a failure (the planner
    broke), never an exception."""
    from planning.long_term import MissionInfeasible, StartPlacementError
    from planning.roadmap import GoalPlacementError
    from planning.tour import TourInfeasible

    started = time.perf_counter()
    try:
        plan = planner.plan(
            request.start_xy_yaw,
            np.asarray(request.goals_xy_m, dtype=np.float64).reshape(-1, 2),
            end="last" if request.end == "last" else None,
            keep_order=request.keep_order,
        )
    except GoalPlacementError as error:
        problems = "; ".join(
            f"waypoint {request.indices[goal]}: {why}"
            for goal, why in sorted(error.problems.items())
        )
        return _answer(request, PlanStatus.REFUSED, started, f"waypoints off the map: {problems}")
    except TourInfeasible as error:
        return _answer(request, PlanStatus.REFUSED, started, _renumbered(str(error), request))
    except StartPlacementError as error:
        return _answer(
            request, PlanStatus.REFUSED, started, f"the robot's position: {_one_line(error)}"
        )
    except Exception as error:  # the planner broke: a fault, not the mission's
        log.exception("long-term planner failed on request %d", request.request_id)
        return failed(request, error, started)

    legs = tuple(
        PlannedLeg(
            request.indices[leg.to_goal],
            plan.path_xy_yaw[leg.first_sample : leg.last_sample + 1, :2],
            leg.length_m,
            leg.energy_j,
            leg.time_s,
        )
        for leg in plan.legs
        if leg.to_goal >= 0
    )
    notes = list(plan.notes)
    soc = request.state_of_charge_ratio
    if soc is None:
        notes.append("no state of charge from the BMS: checked against a full battery")
    status, reason = PlanStatus.OK, ""
    try:
        battery = planner.check_battery(plan, 1.0 if soc is None else min(max(soc, 0.0), 1.0))
    except MissionInfeasible as refusal:
        battery = refusal.check
        status, reason = PlanStatus.REFUSED, refusal.check.message
    x, y, yaw = request.start_xy_yaw
    return dataclasses.replace(
        _answer(request, status, started, reason),
        order=tuple(leg.to_index for leg in legs),
        legs=legs,
        start_xy_yaw=(float(x), float(y), float(yaw)),
        length_m=plan.length_m,
        energy_j=plan.energy_j,
        time_s=plan.time_s,
        battery=battery.message,
        notes=tuple(notes),
    )


def failed(request: PlanRequest, error: BaseException, started: float | None = None) -> MissionPlan:
    """The answer when the planner raised `error`."""
    begun = time.perf_counter() if started is None else started
    return _answer(request, PlanStatus.FAILED, begun, f"{type(error).__name__}: {_one_line(error)}")


def _answer(request: PlanRequest, status: PlanStatus, started: float, reason: str) -> MissionPlan:
    return MissionPlan(
        0.0,
        request.request_id,
        request.mission_stamp_s,
        status,
        reason,
        elapsed_s=time.perf_counter() - started,
    )


def _renumbered(text: str, request: PlanRequest) -> str:
    """The planner numbers the request's goals 0…; the operator knows mission items."""

    def item(match: re.Match[str]) -> str:
        goal = int(match.group(1))
        return f"waypoint {request.indices[goal]}" if goal < len(request.indices) else match[0]

    return re.sub(r"waypoint (\d+)", item, _one_line(text))


def _one_line(error: BaseException | str) -> str:
    return " ".join(str(error).split())


# --- the field ---------------------------------------------------------------------------------


def load_field(config: SwagbotConfig) -> Any | None:
    """The field's `TerrainMap` from `planning.field` (None without a terrain file).

    Raises:
        ConfigError: a terrain or obstacles file that is missing or malformed (naming the key).
    """
    from swagbot_hw.errors import UsageError
    from swagbot_hw.plan_tool import load_heightmap, load_obstacles, terrain_map_of

    field = config.planning.field
    if not field.terrain_file:
        return None
    try:
        heightmap = load_heightmap(Path(field.terrain_file))
    except UsageError as error:
        raise _file_problem("terrain_file", field.terrain_file, error) from error
    obstacles: dict[str, tuple[Any, ...]] = {}
    if field.obstacles_file:
        try:
            obstacles = load_obstacles(Path(field.obstacles_file))
        except UsageError as error:
            raise _file_problem("obstacles_file", field.obstacles_file, error) from error
    return terrain_map_of(heightmap, obstacles)


def _file_problem(key: str, value: str, error: BaseException) -> ConfigError:
    return ConfigError(
        [
            ConfigProblem(
                f"planning.field.{key}",
                repr(value),
                _one_line(error),
                "a readable file in the format docs/planning.md gives",
            )
        ]
    )


def prepare_planner(config: SwagbotConfig, terrain_map: Any) -> tuple[Any, str]:
    """A `LongTermPlanner` with the field's roadmap: loaded from `planning.field.roadmap_file`
    when that was built on this terrain, else built without goals (missions add theirs) and
    written there. Returns the planner and one line saying which.

    Raises:
        RoadmapError: the terrain cannot carry a roadmap (smaller than the robot).
        OSError: the roadmap file cannot be written.
    """
    from planning.long_term import LongTermPlanner
    from planning.roadmap import RoadmapError

    path = config.planning.field.roadmap_file
    if path and Path(path).is_file():
        try:
            planner = LongTermPlanner.load(terrain_map, config, path)
        except (RoadmapError, OSError, ValueError) as error:
            log.warning("roadmap %s not used (%s): building a new one", path, _one_line(error))
        else:
            roadmap = planner.roadmap
            return planner, f"roadmap {path}: {roadmap.n_nodes} nodes, {roadmap.n_edges} edges"
    planner = LongTermPlanner(terrain_map, config)
    report = planner.build(np.zeros((0, 2)))
    roadmap = planner.roadmap
    line = (
        f"roadmap built: {roadmap.n_nodes} nodes, {roadmap.n_edges} edges in "
        f"{report.timings_s.get('total_s', math.nan):.1f} s"
    )
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        partial = f"{path}.{os.getpid()}.partial.npz"  # np.savez keeps a .npz name as is
        planner.save_roadmap(partial)
        os.replace(partial, path)
        line += f", saved to {path}"
    return planner, line


# --- the backends ------------------------------------------------------------------------------


class MissionPlanner(Protocol):
    """What the autopilot asks of a backend."""

    def request(self, request: PlanRequest) -> None:
        """Ask for a plan (never blocks on the planning itself)."""

    def poll(self) -> list[MissionPlan]:
        """Answers that arrived since the last poll, stamped on arrival."""

    def check(self, now_s: float) -> tuple[bool, str]:
        """Ok, or why not (a hang, a dead worker); cheap enough for the safety thread."""

    def maintain(self, now_s: float) -> tuple[bool, str]:
        """`check`, restarting a hung or dead worker (the supervisor's health item)."""

    def inject_hang(self, duration_s: float) -> None:
        """Bench fault: the next request is answered only after `duration_s`."""

    def inject_exception(self) -> None:
        """Bench fault: the next request raises inside the planner."""

    def report(self) -> dict[str, Any]:
        """Counters for the bench report."""

    def close(self) -> None:
        """Stop the planner (idempotent)."""


class InlineMissionPlanner:
    """Answers in the caller's thread; an injected hang advances `sleep` (the lock-step
    simulation's virtual time does not pass during a call, so a hang is only counted)."""

    def __init__(self, planner: Any, clock: Callable[[], float], ready_line: str = "") -> None:
        self.planner = planner
        self.clock = clock
        self.ready_line = ready_line
        self._answers: list[MissionPlan] = []
        self._raise_next = False
        self.requests = 0
        self.hangs_injected = 0

    def request(self, request: PlanRequest) -> None:
        self.requests += 1
        if self._raise_next:
            self._raise_next = False
            answer = failed(request, RuntimeError("injected fault planner_exception"))
        else:
            answer = solve(self.planner, request)
        self._answers.append(dataclasses.replace(answer, stamp_s=self.clock()))

    def poll(self) -> list[MissionPlan]:
        answers, self._answers = self._answers, []
        return answers

    def check(self, now_s: float) -> tuple[bool, str]:
        return True, "ready"

    def maintain(self, now_s: float) -> tuple[bool, str]:
        return True, "ready"

    def inject_hang(self, duration_s: float) -> None:
        self.hangs_injected += 1

    def inject_exception(self) -> None:
        self._raise_next = True

    def report(self) -> dict[str, Any]:
        return {"backend": "inline", "requests": self.requests, "roadmap": self.ready_line}

    def close(self) -> None:
        return None


def _spin(duration_s: float) -> None:
    """The injected hang: a planner stuck in a loop, burning CPU as a real one would."""
    end_s = time.monotonic() + duration_s
    total = 0
    while time.monotonic() < end_s:
        for i in range(10_000):
            total += i


def _cpu_time_s(pid: int | None) -> float | None:
    """CPU time (user + system) a process has used, from /proc (None where unreadable)."""
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    # After the command name: state is field 3, utime 14 and stime 15 (proc(5)).
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS_HZ


def _worker_main(conn: multiprocessing.connection.Connection, config: SwagbotConfig) -> None:
    """The planner process: load the field, prepare the roadmap, then answer requests until
    told to stop."""
    with contextlib.suppress(OSError):
        os.nice(_WORKER_NICE)
    try:
        planner, line = prepare_planner(config, load_field(config))
    except Exception as error:  # reported to the controller, which shows it in health
        conn.send(("error", f"{type(error).__name__}: {_one_line(error)}"))
        return
    conn.send(("ready", line))
    hang_s, raise_next = 0.0, False
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        kind = message[0]
        if kind == "stop":
            return
        if kind == "hang":
            hang_s = float(message[1])
        elif kind == "raise":
            raise_next = True
        elif kind == "plan":
            request: PlanRequest = message[1]
            if hang_s > 0.0:
                _spin(hang_s)
                hang_s = 0.0
            if raise_next:
                raise_next = False
                answer = failed(request, RuntimeError("injected fault planner_exception"))
            else:
                answer = solve(planner, request)
            try:
                conn.send(("plan", answer))
            except (BrokenPipeError, OSError):
                return


class ProcessMissionPlanner:
    """The controller's backend: a worker process holding the roadmap (module docstring).

    Thread-safe: the control thread requests and polls, the supervisor's health check may
    restart the worker.
    """

    def __init__(self, config: SwagbotConfig, clock: Callable[[], float]) -> None:
        self.config = config
        self.clock = clock
        self.timeout_s = config.planning.long_term.plan_timeout_s
        self._context = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        # request id → (request, sent at (s), the worker's CPU time when it could start on it)
        self._pending: dict[int, tuple[PlanRequest, float, float | None]] = {}
        self._cpu_s: float | None = None  # the worker's CPU time at the last maintain()
        self._answers: list[MissionPlan] = []
        self._closed = False
        self._restarting = False
        self._recovering = ""
        self.ready_line = ""
        self.error = ""
        self.requests = 0
        self.answers = 0
        self.restarts = 0
        self.hangs_detected = 0
        self._start_worker()

    def _start_worker(self) -> None:
        # Only the config crosses: the worker loads the field's files itself, so starting it
        # (also from the supervisor, after a hang) never blocks on a large pickle.
        parent, child = self._context.Pipe()
        process = self._context.Process(
            target=_worker_main,
            args=(child, self.config),
            name="swagbot-planner",
            daemon=True,
        )
        process.start()
        child.close()
        self._conn, self._process = parent, process
        self._ready_s: float | None = None
        self._started_s = self.clock()

    def request(self, request: PlanRequest) -> None:
        with self._lock:
            self.requests += 1
            self._pending[request.request_id] = (request, self.clock(), None)
            self._send(("plan", request))

    def _send(self, message: tuple[Any, ...]) -> None:
        try:
            self._conn.send(message)
        except (BrokenPipeError, OSError) as error:  # a dead worker: check() restarts it
            log.warning("planner process: send failed (%s)", error)

    def poll(self) -> list[MissionPlan]:
        # Never wait behind a restart (the supervisor's): the answers keep until next tick.
        if not self._lock.acquire(blocking=False):
            return []
        try:
            self._receive()
            answers, self._answers = self._answers, []
        finally:
            self._lock.release()
        return answers

    def _receive(self) -> None:
        try:
            while self._conn.poll():
                kind, body = self._conn.recv()
                if kind == "ready":
                    self._ready_s, self.ready_line, self.error = self.clock(), body, ""
                    log.info("planner process ready: %s", body)
                    if not self._pending:
                        self._recovering = ""
                elif kind == "error":
                    self.error = body
                    log.error("planner process: %s", body)
                elif kind == "plan" and self._pending.pop(body.request_id, None) is not None:
                    self.answers += 1
                    self._answers.append(dataclasses.replace(body, stamp_s=self.clock()))
                    if not self._pending:
                        self._recovering = ""
        except (EOFError, OSError):
            pass  # the worker is gone; maintain() restarts it

    def check(self, now_s: float) -> tuple[bool, str]:
        # The watchdog calls this from the safety thread: no lock, no I/O but a waitpid.
        kind, detail = self._state(now_s)
        return kind in ("ok", "closed", "preparing"), detail

    def _state(self, now_s: float) -> tuple[str, str]:
        if self._closed:
            return "closed", "closed"
        if self._restarting:  # the old process is killed before the new one exists
            return "restarting", f"{self._recovering}: restarting the planner process"
        if self.error:
            return "error", f"planner process failed: {self.error}"
        if not self._process.is_alive():
            return "dead", f"planner process died (exit code {self._process.exitcode})"
        # A hang or a death is over only once the requests it held are answered.
        recovering = f"{self._recovering}: restarted, waiting for the answer"
        ready_s = self._ready_s
        if ready_s is None:
            if self._recovering:
                return "recovering", recovering
            return "preparing", f"preparing the roadmap ({now_s - self._started_s:.0f} s)"
        wall_limit_s = self.config.planning.long_term.plan_wall_timeout_s
        for request, sent_s, cpu_start_s in tuple(self._pending.values()):
            waited_s = now_s - max(sent_s, ready_s)
            cpu_now_s = self._cpu_s
            if cpu_start_s is not None and cpu_now_s is not None:
                used_s = cpu_now_s - cpu_start_s
                if used_s > self.timeout_s:
                    return "hung", (
                        f"planner hung: no answer to plan request {request.request_id} after "
                        f"{used_s:.1f} s of CPU in {waited_s:.1f} s "
                        f"(planning.long_term.plan_timeout_s {self.timeout_s:g} s)"
                    )
            elif waited_s > self.timeout_s:  # no CPU times here: wall time it is
                return "hung", (
                    f"planner hung: no answer to plan request {request.request_id} after "
                    f"{waited_s:.1f} s (planning.long_term.plan_timeout_s {self.timeout_s:g} s)"
                )
            if waited_s > wall_limit_s:
                return "hung", (
                    f"planner hung: no answer to plan request {request.request_id} after "
                    f"{waited_s:.1f} s (planning.long_term.plan_wall_timeout_s "
                    f"{wall_limit_s:g} s)"
                )
        if self._recovering:
            return "recovering", recovering
        return "ok", "ready"

    def maintain(self, now_s: float) -> tuple[bool, str]:
        self._sample_cpu()
        kind, detail = self._state(now_s)
        if kind not in ("hung", "dead"):  # a worker that could not prepare stays failed
            return kind in ("ok", "closed", "preparing"), detail
        with self._lock:
            if kind == "hung":
                self.hangs_detected += 1
            self._restart(detail)
        return False, f"{detail}: restarted"

    def _sample_cpu(self) -> None:
        # A worker that is slow because it is starved is not hung: its requests are timed in
        # the CPU it got. Sampled here, in the supervisor, so the watchdog's check reads none.
        process = self._process
        self._cpu_s = _cpu_time_s(process.pid if process.is_alive() else None)
        if self._cpu_s is None or self._ready_s is None:
            return
        # Under the lock: an answer popped by `poll` in between must not come back as pending
        # (it would never be answered again, and the wall limit would call the worker hung).
        with self._lock:
            for key, (request, sent_s, cpu_start_s) in tuple(self._pending.items()):
                if cpu_start_s is None:
                    self._pending[key] = (request, sent_s, self._cpu_s)

    def _restart(self, why: str) -> None:
        log.error("%s: restarting the planner process", why)
        self.restarts += 1
        self._recovering = why
        self._restarting = True
        try:
            self._process.kill()  # a hung worker would not read a stop
            self._process.join(timeout=_CLOSE_WAIT_S)
            self._conn.close()
            self._start_worker()
        finally:
            self._restarting = False
        now = self.clock()
        self._pending = {key: (entry[0], now, None) for key, entry in self._pending.items()}
        for request, _sent_s, _cpu in self._pending.values():
            self._send(("plan", request))

    def inject_hang(self, duration_s: float) -> None:
        with self._lock:
            self._send(("hang", duration_s))

    def inject_exception(self) -> None:
        with self._lock:
            self._send(("raise",))

    def report(self) -> dict[str, Any]:
        with self._lock:
            return {
                "backend": "process",
                "roadmap": self.ready_line,
                "requests": self.requests,
                "answers": self.answers,
                "restarts": self.restarts,
                "hangs_detected": self.hangs_detected,
            }

    def _stop_worker(self) -> None:
        self._send(("stop",))
        self._process.join(timeout=_CLOSE_WAIT_S if self._process.is_alive() else 0.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=_CLOSE_WAIT_S)
        self._conn.close()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop_worker()


def make_mission_planner(
    config: SwagbotConfig, clock: Callable[[], float], *, inline: bool = False
) -> MissionPlanner | None:
    """The backend for `planning.field` (None without a terrain file): the worker process
    (the field's files are checked here, so a bad one stops the start), or with `inline` the
    in-thread planner (its roadmap prepared now).

    Raises:
        ConfigError: a terrain or obstacles file that cannot be used.
        SwagbotError: inline, the roadmap cannot be prepared.
    """
    terrain_map = load_field(config)
    if terrain_map is None:
        return None
    if not inline:
        return ProcessMissionPlanner(config, clock)
    try:
        planner, line = prepare_planner(config, terrain_map)
    except OSError as error:
        raise SwagbotError(f"planning.field.roadmap_file: cannot write: {error}") from error
    log.info("long-term planner: %s", line)
    return InlineMissionPlanner(planner, clock, line)
