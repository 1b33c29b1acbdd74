"""Built-in faults of the controller's own loops.

Controller-side faults install a pre-step hook on a task (see `TaskThread.pre_step_hooks`):
the hook does nothing until its time, then stalls or raises once.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

from swagbot_hw.bench.registry import FaultRequest, FaultSpec, register_fault

log = logging.getLogger(__name__)


def _hook_at(controller: Any, task: str, request: FaultRequest, t0_s: float, act: Any) -> None:
    fired = False
    clock = controller.clock

    def hook() -> None:
        nonlocal fired
        if not fired and clock() - t0_s >= request.at_s:
            fired = True
            act()

    controller.tasks[task].pre_step_hooks.append(hook)


def _control_stall(controller: Any, request: FaultRequest, t0_s: float) -> None:
    duration_s = request.duration_s if request.duration_s is not None else 0.5
    _hook_at(controller, "control", request, t0_s, lambda: time.sleep(duration_s))


def _control_exception(controller: Any, request: FaultRequest, t0_s: float) -> None:
    def act() -> None:
        raise RuntimeError("injected fault control_exception")

    _hook_at(controller, "control", request, t0_s, act)


def _cpu_load(controller: Any, request: FaultRequest, t0_s: float) -> None:
    def burn() -> None:
        end_s = math.inf if request.duration_s is None else t0_s + request.at_s + request.duration_s
        delay_s = t0_s + request.at_s - time.monotonic()
        if delay_s > 0 and controller.stop_event.wait(delay_s):
            return
        total = 0
        while time.monotonic() < end_s and not controller.stop_event.is_set():
            for i in range(10000):  # pure Python: holds the GIL like a busy planner would
                total += i * i

    threading.Thread(target=burn, name="cpu_load", daemon=True).start()


register_fault(
    FaultSpec(
        "cpu_load",
        "A CPU-bound pure-Python thread runs in the controller from T for D seconds (default: "
        "to the end), as a planner hogging the interpreter would.",
        "Nothing may break: loops keep their rates (lag grows by up to one GIL switch "
        "interval), the fail-safe keeps reacting per packet; the figures show the cost.",
        "controller",
        _cpu_load,
    )
)
register_fault(
    FaultSpec(
        "control_stall",
        "The control step blocks for D seconds (default 0.5) once, at T.",
        "The gate sends zero speed once the request is older than safety.gate.command_timeout_s; "
        "the control loop then resyncs to its grid (no burst) and counts the overrun and the "
        "skipped frames in loops.control.",
        "controller",
        _control_stall,
        default_duration_s=0.5,
    )
)
register_fault(
    FaultSpec(
        "control_exception",
        "The control step raises an exception at T.",
        "The control thread dies: the stop latch is set (source task:control), the controller "
        "shuts down cleanly and exits 1; the bench exits 1.",
        "controller",
        _control_exception,
    )
)


def _tracker_failure(controller: Any, request: FaultRequest, t0_s: float) -> None:
    duration_s = request.duration_s if request.duration_s is not None else 2.0
    if controller.autopilot is None:
        raise RuntimeError("tracker_failure: this controller has no autopilot (gnss/imu off)")
    _hook_at(
        controller,
        "control",
        request,
        t0_s,
        lambda: controller.autopilot.inject_tracker_failure(duration_s),
    )


register_fault(
    FaultSpec(
        "tracker_failure",
        "From T for D seconds (default 2) the active tracker fails every tick: RHEC's solver "
        "reports failure, pure pursuit produces nothing.",
        "RHEC falls back to pure pursuit in the same tick (health item tracker says so, the "
        "robot keeps driving); pure pursuit: zero twist, and the watchdog stops the robot "
        "(source watchdog:tracker) until the tracker works again.",
        "controller",
        _tracker_failure,
        default_duration_s=2.0,
    )
)


def _planning(controller: Any, fault: str) -> Any:
    autopilot = controller.autopilot
    if autopilot is None or autopilot.planning is None:
        raise RuntimeError(
            f"{fault}: this controller has no long-term planner (planning.field.terrain_file; "
            "the mission scenario gives it one)"
        )
    return autopilot


def _planner_fault(fault: str, inject: Any) -> Any:
    def install(controller: Any, request: FaultRequest, t0_s: float) -> None:
        autopilot = _planning(controller, fault)
        fired = False

        def hook() -> None:
            # At T, or once the robot drives a planned route if it does not yet: a replan
            # is only asked of a robot on its way.
            nonlocal fired
            now = controller.clock()
            if fired or now - t0_s < request.at_s or not autopilot.can_replan():
                return
            fired = True
            inject(autopilot.planning.backend, request)
            asked = autopilot.request_replan(now)
            log.warning("fault %s at %.1f s: replan request %s", fault, now - t0_s, asked)

        controller.tasks["control"].pre_step_hooks.append(hook)

    return install


register_fault(
    FaultSpec(
        "planner_hang",
        "At T (or once the robot drives its planned route) the long-term planner is asked "
        "for the route from the robot's pose, as after a new obstacle, and its process spins "
        "on it for D seconds (default 60), as a planner stuck in a loop would.",
        "The robot drives on while the request is pending; after "
        "planning.long_term.plan_timeout_s of the planner's CPU the watchdog stops it "
        "(source watchdog:planner, "
        "'planner hung: no answer to plan request N'), the supervisor kills and restarts the "
        "planner process and sends the request again; once answered and healthy for "
        "watchdog recover time the robot resumes on the new route.",
        "controller",
        _planner_fault(
            "planner_hang", lambda backend, r: backend.inject_hang(r.duration_s or 60.0)
        ),
        default_duration_s=60.0,
    )
)
register_fault(
    FaultSpec(
        "planner_exception",
        "At T (or once the robot drives its planned route) the long-term planner is asked "
        "for the route from the robot's pose and raises an exception on it.",
        "The failed plan is announced (STATUSTEXT 'Mission plan failed'); the watchdog stops "
        "the robot (source watchdog:planner, 'plan failed: RuntimeError: …'); the request is "
        "retried after planning.long_term.plan_retry_s, and once it succeeds and the item "
        "has been healthy for the watchdog's recover time the robot resumes.",
        "controller",
        _planner_fault("planner_exception", lambda backend, _r: backend.inject_exception()),
    )
)


def _obstacle_popup(plant: Any, request: FaultRequest, _t0_s: float) -> None:
    scene = plant.world["lidar_scene"]
    scene.show()
    if request.duration_s is not None:
        plant.at(request.at_s + request.duration_s, "obstacle_popup ends", scene.hide)


register_fault(
    FaultSpec(
        "obstacle_popup",
        "A box appears 2.5 m ahead of the robot's centre (inside the fail-safe area) at T, "
        "for D seconds (default: stays).",
        "The fail-safe stops on the first packet holding its points (source failsafe, "
        "reason 'obstacle in fail-safe area'); latency_ms.failsafe_packet_to_stop measures "
        "packet send → first stopping command; the stop releases once the area has been "
        "clear for safety.failsafe.clear_hold_s.",
        "plant",
        _obstacle_popup,
        requires=("lidar_scene",),
    )
)


def _silence(key: str, attribute: str, default_duration_s: float) -> Any:
    """A plant fault that makes `plant.world[key].<attribute>` True from T for D seconds."""

    def apply(plant: Any, request: FaultRequest, _t0_s: float) -> None:
        device = plant.world[key]
        setattr(device, attribute, True)
        duration_s = request.duration_s if request.duration_s is not None else default_duration_s
        plant.at(
            request.at_s + duration_s, f"{key} back", lambda: setattr(device, attribute, False)
        )

    return apply


for _name, _key, _attribute, _duration_s, _what, _reaction in (
    (
        "lidar_dropout",
        "lidar_emulator",
        "silent",
        2.0,
        "The LiDAR stops sending",
        "lidar goes stale after lidar.timeout_s (0.5 s); the watchdog stops (watchdog:lidar) "
        "after safety.watchdog.persist_s and releases 1 s after packets return.",
    ),
    (
        "gnss_loss",
        "gnss_emulator",
        "silent",
        2.0,
        "The GNSS receiver goes silent",
        "topic gnss goes stale after 10 periods; watchdog:gnss SLOWs at once and STOPs after "
        "safety.watchdog.gnss_stop_after_s; it clears 1 s after epochs return.",
    ),
    (
        "imu_stale",
        "imu_emulator",
        "silent",
        2.0,
        "The IMU stops sending",
        "imu_system_state goes stale after 10 periods; watchdog:imu SLOWs, then STOPs after 1 s; "
        "it clears 1 s after packets return.",
    ),
    (
        "gcs_loss",
        "gcs",
        "muted",
        7.0,
        "The ground station stops sending heartbeats",
        "after mavlink.gcs_timeout_s (5 s) the GCS-loss failsafe takes its action (HOLD), "
        "announced once; announced once again when heartbeats return.",
    ),
):
    register_fault(
        FaultSpec(
            _name,
            f"{_what} at T for D seconds (default {_duration_s:g}).",
            _reaction,
            "plant",
            _silence(_key, _attribute, _duration_s),
            _duration_s,
            requires=(_key,),
        )
    )


def _can_devices(controller: Any) -> Any:
    driver = getattr(controller, "wheel_can", None)
    return None if driver is None else driver.emulators


def _estop(controller: Any, request: FaultRequest, t0_s: float) -> None:
    duration_s = request.duration_s if request.duration_s is not None else 1.0
    state = {"pressed": False, "released": False}

    def hook() -> None:
        elapsed = controller.clock() - t0_s
        devices = _can_devices(controller)
        if devices is None or state["released"]:
            return
        if not state["pressed"] and elapsed >= request.at_s:
            state["pressed"] = True
            devices.press_estop(True)
        elif state["pressed"] and elapsed >= request.at_s + duration_s:
            state["released"] = True
            devices.press_estop(False)

    controller.tasks["safety"].pre_step_hooks.append(hook)


def _battery_critical(controller: Any, request: FaultRequest, t0_s: float) -> None:
    fired = False

    def hook() -> None:
        nonlocal fired
        devices = _can_devices(controller)
        if fired or devices is None or controller.clock() - t0_s < request.at_s:
            return
        fired = True
        devices.bms.energy_j = 0.02 * devices.bms.capacity_j

    controller.tasks["safety"].pre_step_hooks.append(hook)


register_fault(
    FaultSpec(
        "estop",
        "The e-stop button is pressed at T and released after D seconds (default 1).",
        "watchdog:estop DISARMs (the gate stops a disarmed robot); when released the stop "
        "clears after recover_s, and the robot stays disarmed until the operator arms again.",
        "controller",
        _estop,
        1.0,
    )
)
register_fault(
    FaultSpec(
        "battery_critical",
        "The emulated battery drops to 2 % state of charge at T.",
        "After 2 s below safety.watchdog.battery_critical_ratio, watchdog:battery DISARMs.",
        "controller",
        _battery_critical,
    )
)


def _register_can_faults() -> None:
    # The bench's default CAN is `emulated` (the devices run inside the controller process),
    # so the CAN faults act there; with `--can socketcan:…` they are not available yet.
    from swagbot_hw.bench.can_plant import CAN_FAULTS

    for fault in CAN_FAULTS:
        register_fault(
            FaultSpec(
                fault.name,
                fault.description,
                fault.reaction,
                "controller",
                fault.controller,
                fault.default_duration_s,
            )
        )


_register_can_faults()
