"""Bench emulators of the wheel bus: four wheel modules, the BMS, the e-stop relay, the weeder.

They speak the real wire format — frames built by the same DBC and mapping as the driver
(`drivers/can_protocol.py`) — on a real python-can bus: `socketcan:vcan0` (in their own
process, `CanEmulatorProcess`, entry point `emulator_process_main` or
`python -m swagbot_hw.bench.can_plant`) or an in-process `virtual` bus (`CanEmulators`, which
the driver's `emulated` backend starts itself).

What they model:
- **wheel module**: first-order steering (time constant, rate limit) and wheel speed towards the
  last valid command; a command older than `stale_timeout_s` (100 ms) makes the module brake to
  zero by itself, hold its steering and raise `command_timeout`. Commands with a wrong length,
  checksum, range or rolling counter are ignored (and counted), as a real drive would. Motor
  current follows the force at the wheel (rolling resistance plus acceleration of a quarter of
  the robot's mass); temperature follows I² with a slow time constant. Injected faults:
  over-temperature and over-current (fault flag set, drive disabled), silent (no frames),
  counter frozen. Without supply (relay open) it reports under-voltage and cannot drive.
- **BMS**: drains a `robot.battery_capacity_wh` battery by the paper's power model
  P = (sin ε + μ cos ε)·m·g·v + P_static (`robot.mass_kg`, `planning.energy`), with v the mean
  wheel speed of the emulated modules and ε = `slope_rad`, the slope along the body's travel
  that the body plant replies to the module states with (`ModuleStateSender.receive`, each
  tick; 0 on flat ground, without a body plant, and until its first reply); pack voltage from
  a 16-cell LiFePO4-like open-circuit curve minus I·R.
- **e-stop relay**: closed unless a button or the remote stop is pressed, or the controller's
  heartbeat is missing or its counter frozen for 0.5 s (open until it first appears).
- **weeder**: the tool moves down/up first-order; a stale command raises it.
- **heartbeats**: each node's NMT heartbeat with `send_periodic` (BCM on SocketCAN).

What they do not model: bus arbitration and timing, electrical errors (a bus-off is an
injected error frame), slip (the wheels do what the modules measure; the body plant slips),
the slope's load on the motors' current (only the BMS draws with it).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import multiprocessing
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

import can

from drivers.can_protocol import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_RESTARTED,
    FAULT_BIT,
    NMT_OPERATIONAL,
    FrameRejected,
    MessageCodec,
    Protocol,
    RxTracker,
    build_protocol,
    error_frame,
    module_status_values,
)
from drivers.wheel_can import open_bus, parse_interface
from swagbot_hw.config.can import CanSettings
from swagbot_hw.config.planning import EnergySettings
from swagbot_hw.config.robot import RobotSettings
from swagbot_hw.messages import MODULE_NAMES, ModuleStatus

if TYPE_CHECKING:
    from swagbot_hw.bench.body_plant import ModuleStateSender
    from swagbot_hw.bench.plant import Plant
    from swagbot_hw.bench.registry import FaultRequest

log = logging.getLogger(__name__)

#: Faults a module accepts (`WheelModuleEmulator.faults`).
MODULE_FAULT_KINDS = ("over_temperature", "over_current", "silent", "counter_frozen")


@dataclass(frozen=True)
class ModuleModel:
    """Constants of the emulated wheel module."""

    steer_time_constant_s: float = 0.08
    steer_rate_limit_radps: float = 3.0
    speed_time_constant_s: float = 0.15
    stale_timeout_s: float = 0.1
    force_per_amp_n: float = 5.0
    ambient_c: float = 25.0
    heating_c_per_a2: float = 0.02
    thermal_time_constant_s: float = 300.0
    over_temperature_c: float = 95.0
    over_current_a: float = 95.0
    minimum_supply_v: float = 40.0


def _first_order(value: float, target: float, dt_s: float, tau_s: float) -> float:
    return value + (target - value) * (1.0 - math.exp(-dt_s / tau_s))


class WheelModuleEmulator:
    """One steerable wheel module (see the module docstring)."""

    def __init__(
        self, name: str, mass_kg: float, friction_coeff: float, model: ModuleModel
    ) -> None:
        self.name = name
        self.model = model
        self.mass_kg = mass_kg
        self.friction_coeff = friction_coeff
        self.steer_angle_rad = 0.0
        self.wheel_speed_mps = 0.0
        self.motor_current_a = 0.0
        self.temperature_c = model.ambient_c
        self.bus_voltage_v = 0.0
        self.target_angle_rad = 0.0
        self.target_speed_mps = 0.0
        self.enabled = False
        self.last_command_s = -math.inf
        self.faults: dict[str, float] = {}  # kind → until (monotonic s)
        self.counter = 0

    def command(self, values: dict[str, float], now_s: float) -> None:
        """Take a valid decoded command."""
        self.target_angle_rad = values.get("steer_angle_rad", self.target_angle_rad)
        self.target_speed_mps = values.get("wheel_speed_mps", 0.0)
        self.enabled = bool(values.get("enable", 1.0))
        self.last_command_s = now_s

    def fault_active(self, kind: str, now_s: float) -> bool:
        """Whether an injected fault is on now."""
        until = self.faults.get(kind)
        if until is None:
            return False
        if now_s >= until:
            del self.faults[kind]
            return False
        return True

    def stale(self, now_s: float) -> bool:
        """No valid command within the stale timeout."""
        return now_s - self.last_command_s > self.model.stale_timeout_s

    def step(self, dt_s: float, now_s: float, supply_v: float) -> None:
        """Advance the dynamics by `dt_s`."""
        model = self.model
        self.bus_voltage_v = supply_v
        tripped = self.fault_active("over_temperature", now_s) or self.fault_active(
            "over_current", now_s
        )
        powered = supply_v >= model.minimum_supply_v
        drive = powered and self.enabled and not tripped and not self.stale(now_s)
        if powered and not self.stale(now_s):
            step = _first_order(
                self.steer_angle_rad, self.target_angle_rad, dt_s, model.steer_time_constant_s
            )
            limit = model.steer_rate_limit_radps * dt_s
            self.steer_angle_rad += max(-limit, min(limit, step - self.steer_angle_rad))
        previous = self.wheel_speed_mps
        target = self.target_speed_mps if drive else 0.0
        self.wheel_speed_mps = _first_order(previous, target, dt_s, model.speed_time_constant_s)
        if abs(self.wheel_speed_mps) < 1e-4 and target == 0.0:
            self.wheel_speed_mps = 0.0
        acceleration = (self.wheel_speed_mps - previous) / dt_s if dt_s > 0 else 0.0
        rolling = self.friction_coeff * self.mass_kg * 9.81 * math.copysign(1.0, previous)
        force = self.mass_kg * acceleration + (rolling if previous != 0.0 else 0.0)
        self.motor_current_a = force / model.force_per_amp_n if powered else 0.0
        if self.fault_active("over_current", now_s):
            self.motor_current_a = model.over_current_a
        heat_target = model.ambient_c + model.heating_c_per_a2 * self.motor_current_a**2
        self.temperature_c = _first_order(
            self.temperature_c, heat_target, dt_s, model.thermal_time_constant_s
        )
        if self.fault_active("over_temperature", now_s):
            self.temperature_c = max(self.temperature_c, model.over_temperature_c)

    def status(self, now_s: float) -> ModuleStatus:
        """The measured state it reports."""
        bits = 0
        if self.fault_active("over_temperature", now_s):
            bits |= FAULT_BIT["over_temperature"]
        if self.fault_active("over_current", now_s):
            bits |= FAULT_BIT["over_current"]
        if self.bus_voltage_v < self.model.minimum_supply_v:
            bits |= FAULT_BIT["under_voltage"]
        if self.stale(now_s):
            bits |= FAULT_BIT["command_timeout"]
        return ModuleStatus(
            self.steer_angle_rad,
            self.wheel_speed_mps,
            self.motor_current_a,
            self.bus_voltage_v,
            self.temperature_c,
            bits,
        )

    def next_counter(self, now_s: float) -> int:
        """The counter for the next status frame (frozen while that fault is on)."""
        if not self.fault_active("counter_frozen", now_s):
            self.counter += 1
        return self.counter


class BmsEmulator:
    """A battery drained by the paper's power model (§4.3)."""

    #: Pack: 16 LiFePO4-like cells, open-circuit 2.8 … 3.4 V per cell, internal resistance.
    EMPTY_V, FULL_V, RESISTANCE_OHM = 44.8, 54.4, 0.04

    def __init__(
        self, robot: RobotSettings, energy: EnergySettings, state_of_charge_ratio: float = 0.95
    ) -> None:
        self.capacity_j = robot.battery_capacity_wh * 3600.0
        self.energy_j = self.capacity_j * state_of_charge_ratio
        self.mass_kg = robot.mass_kg
        self.friction_coeff = energy.rolling_friction_coeff
        self.static_power_w = energy.static_power_w
        self.gravity_mps2 = energy.gravity_mps2
        self.slope_rad = 0.0
        self.power_w = self.static_power_w
        self.current_a = 0.0
        self.voltage_v = self.FULL_V
        self.temperature_c = 25.0
        self.used_j = 0.0

    def power(self, speed_mps: float) -> float:
        """P = (sin ε + μ cos ε)·m·g·v + P_static, never below zero (no regeneration)."""
        eps = self.slope_rad
        motion = (math.sin(eps) + self.friction_coeff * math.cos(eps)) * self.mass_kg
        return max(0.0, motion * self.gravity_mps2 * abs(speed_mps) + self.static_power_w)

    @property
    def state_of_charge_ratio(self) -> float:
        """Energy left over capacity."""
        return self.energy_j / self.capacity_j

    def step(self, dt_s: float, speed_mps: float) -> None:
        """Drain for `dt_s` at body speed `speed_mps`."""
        self.power_w = self.power(speed_mps)
        drawn = min(self.energy_j, self.power_w * dt_s)
        self.energy_j -= drawn
        self.used_j += drawn
        open_circuit = self.EMPTY_V + (self.FULL_V - self.EMPTY_V) * self.state_of_charge_ratio
        self.current_a = self.power_w / open_circuit
        self.voltage_v = open_circuit - self.current_a * self.RESISTANCE_OHM
        self.temperature_c = _first_order(
            self.temperature_c, 25.0 + 0.05 * self.current_a, dt_s, 600.0
        )

    def values(self) -> dict[str, float]:
        """The SI field values of its status frame."""
        return {
            "voltage_v": self.voltage_v,
            "current_a": self.current_a,
            "state_of_charge_ratio": self.state_of_charge_ratio,
            "temperature_c": self.temperature_c,
        }


class EstopEmulator:
    """The safety relay: opens on a button, the remote, or a lost controller heartbeat."""

    HEARTBEAT_TIMEOUT_S = 0.5

    def __init__(self) -> None:
        self.button_pressed = False
        self.remote_stop = False
        self.last_heartbeat_s = -math.inf
        self._last_counter: int | None = None

    def heartbeat(self, counter: int | None, now_s: float) -> None:
        """A controller heartbeat arrived; only a changed counter proves the loop runs."""
        if counter is None or counter != self._last_counter:
            self.last_heartbeat_s = now_s
        self._last_counter = counter

    def heartbeat_lost(self, now_s: float) -> bool:
        """No live controller heartbeat within the timeout."""
        return now_s - self.last_heartbeat_s > self.HEARTBEAT_TIMEOUT_S

    def relay_closed(self, now_s: float) -> bool:
        """Whether the motors have power."""
        return not (self.button_pressed or self.remote_stop or self.heartbeat_lost(now_s))

    def values(self, now_s: float) -> dict[str, float]:
        """The field values of its status frame."""
        return {
            "relay_closed": float(self.relay_closed(now_s)),
            "button_pressed": float(self.button_pressed),
            "remote_stop": float(self.remote_stop),
            "heartbeat_lost": float(self.heartbeat_lost(now_s)),
        }


class WeederEmulator:
    """The weeding tool: moves down/up first-order; raises itself when commands go stale."""

    STALE_S, TIME_CONSTANT_S = 0.5, 0.4

    def __init__(self) -> None:
        self.position_ratio = 0.0
        self.target_ratio = 0.0
        self.enabled = False
        self.last_command_s = -math.inf

    def command(self, values: dict[str, float], now_s: float) -> None:
        """Take a valid decoded command."""
        self.target_ratio = 1.0 if values.get("tool_down") else 0.0
        self.enabled = bool(values.get("enable", 1.0))
        self.last_command_s = now_s

    def step(self, dt_s: float, now_s: float) -> None:
        """Advance the tool."""
        target = 0.0 if now_s - self.last_command_s > self.STALE_S else self.target_ratio
        self.position_ratio = _first_order(self.position_ratio, target, dt_s, self.TIME_CONSTANT_S)

    def values(self) -> dict[str, float]:
        """The SI field values of its status frame."""
        down = self.position_ratio > 0.95
        return {
            "tool_position_ratio": self.position_ratio,
            "tool_down": float(down),
            "fault": 0.0,
            "motor_current_a": 3.0 if down and self.enabled else 0.0,
        }


class CanEmulators:
    """Every device of the wheel bus on one python-can bus, stepped by one thread.

    Implements the plant's `Emulator` protocol (`name`, `start`, `stop`, `report`); the fault
    methods may be called from any thread.
    """

    name = "can"

    def __init__(
        self,
        settings: CanSettings,
        interface: str | None = None,
        *,
        robot: RobotSettings | None = None,
        energy: EnergySettings | None = None,
        model: ModuleModel | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Build the devices (no I/O yet); `interface` defaults to `settings.interface`.

        Raises:
            MappingError: the DBC or the `[can]` mapping is unusable.
        """
        self.settings = settings
        self.interface = interface or settings.interface
        self.protocol: Protocol = build_protocol(settings)
        robot = robot or RobotSettings()
        energy = energy or EnergySettings()
        self.model = model or ModuleModel()
        self.clock = clock
        quarter = robot.mass_kg / len(MODULE_NAMES)
        self.modules = [
            WheelModuleEmulator(name, quarter, energy.rolling_friction_coeff, self.model)
            for name in MODULE_NAMES
        ]
        self.bms = BmsEmulator(robot, energy)
        self.estop = EstopEmulator()
        self.weeder = WeederEmulator()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._heartbeats: list[Any] = []
        self._command_trackers = [
            RxTracker(c.name, c.period_s, 10.0, 1_000_000) for c in self.protocol.module_commands
        ]
        weeder_command = self.protocol.weeder_command
        self._weeder_tracker = RxTracker(
            weeder_command.name if weeder_command else "",
            weeder_command.period_s if weeder_command else math.nan,
            10.0,
            10**6,
        )
        self._counters = {"bms": 0, "estop": 0, "weeder": 0}
        self._next_due: dict[str, float] = {}
        self._bus_off_until_s = -math.inf
        self._bus_off_pending_restart = False
        self._qdisc_until_s = -math.inf
        self._state_sender: ModuleStateSender | None = None
        #: The body plant's slope replies taken (valid) and dropped (malformed), all senders.
        self.slope_replies = 0
        self.bad_slope_replies = 0
        self.frames_sent = 0
        self.send_errors = 0
        self.commands_accepted = 0
        self.commands_rejected: dict[str, int] = {}
        self.errors: list[str] = []

    # --- lifecycle -----------------------------------------------------------------------------

    def start(self) -> None:
        """Open the bus, start the heartbeats and the stepping thread.

        Raises:
            DriverInitError: the bus could not be opened.
        """
        if self._thread is not None:
            return
        self._bus = open_bus(self.interface)
        if self.settings.emulator_state_port and self._state_sender is None:
            from swagbot_hw.bench.body_plant import ModuleStateSender

            self._state_sender = ModuleStateSender(self.settings.emulator_state_port)
        self._notifier = can.Notifier(self._bus, [self._on_message], timeout=0.05)
        for codec in self.protocol.device_heartbeats:
            data = codec.encode({"state": float(NMT_OPERATIONAL)})
            message = can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False)
            period_s = codec.period_s if math.isfinite(codec.period_s) else 1.0
            self._heartbeats.append(self._bus.send_periodic(message, period_s))
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="can-emulators", daemon=True)
        self._thread.start()
        log.info("CAN emulators on %s", self.interface)

    def stop(self) -> None:
        """Stop the thread, the heartbeats and the bus; restore a throttled link (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        for task in self._heartbeats:
            with contextlib.suppress(can.CanError, OSError):
                task.stop()
        self._heartbeats.clear()
        if self._notifier is not None:
            self._notifier.stop(1.0)
            self._notifier = None
        if self._bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                self._bus.shutdown()
            self._bus = None
        if self._qdisc_until_s > -math.inf:
            self._restore_qdisc()
        if self._state_sender is not None:
            self._state_sender.close()
            self._state_sender = None

    def report(self) -> dict[str, Any]:
        """Plant-side figures: frames, commands, battery use, module states."""
        now = self.clock()
        with self._lock:
            return {
                "interface": self.interface,
                "frames_sent": self.frames_sent,
                "send_errors": self.send_errors,
                "commands_accepted": self.commands_accepted,
                "commands_rejected": dict(self.commands_rejected),
                "battery": {
                    "state_of_charge_ratio": round(self.bms.state_of_charge_ratio, 5),
                    "energy_used_j": round(self.bms.used_j, 1),
                    "slope_rad": round(self.bms.slope_rad, 5),
                    "slope_replies": self.slope_replies,
                    "bad_slope_replies": self.bad_slope_replies,
                },
                "estop_relay_closed": self.estop.relay_closed(now),
                "modules": {
                    m.name: {
                        "steer_angle_rad": round(m.steer_angle_rad, 4),
                        "wheel_speed_mps": round(m.wheel_speed_mps, 4),
                        "temperature_c": round(m.temperature_c, 2),
                    }
                    for m in self.modules
                },
                "errors": list(self.errors[-10:]),
            }

    # --- faults --------------------------------------------------------------------------------

    def module_fault(self, module: str, kind: str, duration_s: float = math.inf) -> None:
        """Inject `kind` (one of `MODULE_FAULT_KINDS`) into a module for `duration_s`.

        Raises:
            ValueError: unknown module or fault kind.
        """
        if kind not in MODULE_FAULT_KINDS:
            raise ValueError(f"unknown module fault {kind!r} (known: {MODULE_FAULT_KINDS})")
        index = MODULE_NAMES.index(module)
        with self._lock:
            self.modules[index].faults[kind] = self.clock() + duration_s

    def press_estop(self, pressed: bool = True) -> None:
        """Press or release the body e-stop button."""
        with self._lock:
            self.estop.button_pressed = pressed

    def bus_off(self, duration_s: float) -> None:
        """Report the controller's CAN controller bus-off (error frame) for `duration_s`: no
        frame crosses between it and the devices meanwhile (the modules stop by command
        timeout); then `restarted` and `active` error frames."""
        with self._lock:
            # Under the lock: no status frame of a tick in progress can follow this one.
            self._bus_off_until_s = self.clock() + duration_s
            self._bus_off_pending_restart = True
            self._send_error(CAN_ERR_BUSOFF)
        for task in self._heartbeats:
            with contextlib.suppress(can.CanError, OSError):
                task.stop()

    def enobufs_storm(self, duration_s: float) -> bool:
        """Throttle the SocketCAN link (a tiny `tbf` qdisc: every sender's queue overflows and
        gets ENOBUFS) for `duration_s`. Needs root and `tc`; on a virtual bus there is no
        queue to overflow and nothing happens (returns False)."""
        kind, channel = parse_interface(self.interface)
        tc = shutil.which("tc")
        if kind != "socketcan" or tc is None:
            log.warning("enobufs_storm needs socketcan and tc; ignored on %s", self.interface)
            return False
        command = [tc, "qdisc", "replace", "dev", channel, "root", "tbf"]
        command += ["rate", "10kbit", "burst", "160", "limit", "160"]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            log.warning("enobufs_storm: %s", result.stderr.strip())
            return False
        with self._lock:
            self._qdisc_until_s = self.clock() + duration_s
        return True

    def _restore_qdisc(self) -> None:
        _, channel = parse_interface(self.interface)
        tc = shutil.which("tc") or "tc"
        subprocess.run(
            [tc, "qdisc", "del", "dev", channel, "root"], capture_output=True, check=False
        )
        self._qdisc_until_s = -math.inf

    # --- the bus -------------------------------------------------------------------------------

    def _send(self, codec: MessageCodec, values: dict[str, float], counter: int | None) -> None:
        bus = self._bus
        if bus is None:
            return
        data = codec.encode(values, counter)
        message = can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False)
        with self._lock:
            if self.clock() < self._bus_off_until_s:
                return  # the controller's side of the bus is off: it hears nobody
            try:
                bus.send(message)
            except (can.CanError, OSError):
                self.send_errors += 1
                return
            self.frames_sent += 1

    def _send_error(self, error_class: int, controller: int = 0) -> None:
        bus = self._bus
        if bus is None:
            return
        arbitration_id, data = error_frame(error_class, controller)
        message = can.Message(
            arbitration_id=arbitration_id, data=data, is_error_frame=True, is_extended_id=False
        )
        try:
            bus.send(message)
        except (can.CanError, OSError):
            self.send_errors += 1

    def _on_message(self, message: can.Message) -> None:
        if message.is_error_frame or message.is_extended_id or message.is_remote_frame:
            return
        now = self.clock()
        routes = self.protocol.routes.get(message.arbitration_id, ())
        with self._lock:
            if now < self._bus_off_until_s:
                return  # the sender is bus-off: nothing it sends reaches the bus
            for route in routes:
                if route.kind == "module_command":
                    tracker = self._command_trackers[route.index]
                elif route.kind == "weeder_command":
                    tracker = self._weeder_tracker
                elif route.kind == "controller_heartbeat":
                    try:
                        _, counter = route.codec.decode(message.data)
                    except FrameRejected:
                        continue
                    self.estop.heartbeat(counter, now)
                    continue
                else:
                    continue
                try:
                    values, counter = route.codec.decode(message.data)
                    tracker.check_counter(counter, route.codec.counter_modulus, now)
                except FrameRejected as rejected:
                    tracker.reject(rejected.reason)
                    key = rejected.reason
                    self.commands_rejected[key] = self.commands_rejected.get(key, 0) + 1
                    continue
                tracker.accept(now)
                self.commands_accepted += 1
                if route.kind == "module_command":
                    self.modules[route.index].command(values, now)
                else:
                    self.weeder.command(values, now)

    def _run(self) -> None:
        period_s = 0.005
        last_s = self.clock()
        deadline_s = last_s
        while not self._stop.is_set():
            deadline_s += period_s
            remaining = deadline_s - self.clock()
            if remaining < -period_s:
                deadline_s = self.clock()  # late by more than a period: resync, no burst
            elif remaining > 0 and self._stop.wait(remaining):
                break
            now = self.clock()
            try:
                self._tick(now, now - last_s)
            except Exception as error:  # keep emulating; the report says what went wrong
                log.exception("CAN emulator tick failed")
                self.errors.append(f"{type(error).__name__}: {error}")
            last_s = now

    def _due(self, key: str, period_s: float, now_s: float) -> bool:
        due = self._next_due.get(key, now_s)
        if now_s + 1e-4 < due:
            return False
        # Next due on the period grid; after a stall start afresh instead of bursting.
        self._next_due[key] = due + period_s if now_s - due < period_s else now_s + period_s
        return True

    def _tick(self, now: float, dt_s: float) -> None:
        protocol = self.protocol
        with self._lock:
            if self._bus_off_pending_restart and now >= self._bus_off_until_s:
                self._bus_off_pending_restart = False
                restart = True
            else:
                restart = False
            if self._qdisc_until_s > -math.inf and now >= self._qdisc_until_s:
                self._restore_qdisc()
            relay = self.estop.relay_closed(now)
            supply_v = self.bms.voltage_v if relay else 0.0
            for module in self.modules:
                module.step(dt_s, now, supply_v)
            sender = self._state_sender
            if sender is not None:  # the axles to the plant's ground
                sender.send(
                    now,
                    [m.steer_angle_rad for m in self.modules],
                    [m.wheel_speed_mps for m in self.modules],
                )
                # The plant's answers to earlier states: the slope the battery climbs.
                bad_before = sender.bad_replies
                self.slope_replies += sender.receive()
                self.bad_slope_replies += sender.bad_replies - bad_before
                self.bms.slope_rad = sender.slope_rad
            speed = sum(abs(m.wheel_speed_mps) for m in self.modules) / len(self.modules)
            self.bms.step(dt_s, speed)
            self.weeder.step(dt_s, now)
            outgoing: list[tuple[MessageCodec, dict[str, float], int | None]] = []
            for index, module in enumerate(self.modules):
                codecs = protocol.module_status[index]
                if not self._due(module.name, codecs[0].period_s, now):
                    continue
                if module.fault_active("silent", now):
                    continue
                values = module_status_values(module.status(now))
                counter = module.next_counter(now)
                outgoing.extend(
                    (codec, values, counter if i == 0 else None) for i, codec in enumerate(codecs)
                )
            for key, codecs, values in (
                ("bms", protocol.bms, self.bms.values()),
                ("estop", protocol.estop, self.estop.values(now)),
                ("weeder", protocol.weeder_status, self.weeder.values()),
            ):
                if codecs and self._due(key, codecs[0].period_s, now):
                    self._counters[key] += 1
                    outgoing.extend(
                        (codec, values, self._counters[key] if i == 0 else None)
                        for i, codec in enumerate(codecs)
                    )
        if restart:
            self._send_error(CAN_ERR_RESTARTED)
            self._send_error(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE)
            for task in self._heartbeats:
                with contextlib.suppress(can.CanError, OSError):
                    task.start()
        for codec, values, frame_counter in outgoing:
            self._send(codec, values, frame_counter)


# --- in their own process (socketcan) ----------------------------------------------------------


def emulator_process_main(
    settings: CanSettings,
    interface: str,
    connection: Connection,
    robot: RobotSettings | None = None,
    energy: EnergySettings | None = None,
) -> None:
    """Entry point of the emulator process: run the emulators on `interface` and obey the
    parent over `connection`: `("fault", method, args)` calls a fault method, `("report",)`
    and `("stop",)` answer `("report", dict)` (after `stop` the process exits)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s can-emulators %(message)s")
    emulators = CanEmulators(settings, interface, robot=robot, energy=energy)
    try:
        emulators.start()
    except Exception as error:
        connection.send(("failed", f"{type(error).__name__}: {error}"))
        return
    connection.send(("ready", interface))
    try:
        while True:
            if not connection.poll(0.1):
                continue
            request = connection.recv()
            if request[0] == "fault":
                getattr(emulators, request[1])(*request[2])
            elif request[0] == "report":
                connection.send(("report", emulators.report()))
            elif request[0] == "stop":
                break
    except (EOFError, OSError):
        pass  # the parent went away: stop
    finally:
        emulators.stop()
        with contextlib.suppress(OSError, EOFError):
            connection.send(("report", emulators.report()))
        connection.close()


_FAULT_METHODS = ("module_fault", "press_estop", "bus_off", "enobufs_storm")


class CanEmulatorProcess:
    """`CanEmulators` in a child process (the plant's `Emulator` protocol), for SocketCAN.

    `context` is the multiprocessing start method: `spawn` (default: a clean interpreter,
    as the bench uses) or `fork` (fast where the parent has no threads yet, as in the VM test).
    """

    name = "can"

    def __init__(
        self,
        settings: CanSettings,
        interface: str | None = None,
        *,
        robot: RobotSettings | None = None,
        energy: EnergySettings | None = None,
        context: str = "spawn",
        start_timeout_s: float = 60.0,
    ) -> None:
        self.settings = settings
        self.interface = interface or settings.interface
        self._robot, self._energy = robot, energy
        self._context: Any = multiprocessing.get_context(context)
        self._start_timeout_s = start_timeout_s
        self._process: multiprocessing.process.BaseProcess | None = None
        self._connection: Connection | None = None
        self._report: dict[str, Any] = {}

    def start(self) -> None:
        """Start the process and wait until its bus is open.

        Raises:
            RuntimeError: it failed to open the bus or did not report in time.
        """
        parent, child = self._context.Pipe()
        self._process = self._context.Process(
            target=emulator_process_main,
            args=(self.settings, self.interface, child, self._robot, self._energy),
            name="can-emulators",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._connection = parent
        if not parent.poll(self._start_timeout_s):
            self.stop()
            raise RuntimeError(f"CAN emulator process on {self.interface} did not start")
        answer = parent.recv()
        if answer[0] != "ready":
            self.stop()
            raise RuntimeError(f"CAN emulator process on {self.interface}: {answer[1]}")

    def fault(self, method: str, *args: Any) -> None:
        """Call one of the emulators' fault methods in the child.

        Raises:
            ValueError: not a fault method.
        """
        if method not in _FAULT_METHODS:
            raise ValueError(f"{method} is not a CAN fault (known: {_FAULT_METHODS})")
        if self._connection is not None:
            self._connection.send(("fault", method, args))

    def module_fault(self, module: str, kind: str, duration_s: float = math.inf) -> None:
        """See `CanEmulators.module_fault`."""
        self.fault("module_fault", module, kind, duration_s)

    def press_estop(self, pressed: bool = True) -> None:
        """See `CanEmulators.press_estop`."""
        self.fault("press_estop", pressed)

    def bus_off(self, duration_s: float) -> None:
        """See `CanEmulators.bus_off`."""
        self.fault("bus_off", duration_s)

    def enobufs_storm(self, duration_s: float) -> None:
        """See `CanEmulators.enobufs_storm`."""
        self.fault("enobufs_storm", duration_s)

    def stop(self) -> None:
        """Stop the child and keep its last report (idempotent)."""
        connection, process = self._connection, self._process
        self._connection, self._process = None, None
        if connection is not None:
            with contextlib.suppress(OSError, EOFError, BrokenPipeError):
                connection.send(("stop",))
                while connection.poll(5.0):
                    answer = connection.recv()
                    if answer[0] == "report":
                        self._report = answer[1]
                        break
            connection.close()
        if process is not None:
            process.join(5.0)
            if process.is_alive():
                process.kill()
                process.join(2.0)

    def report(self) -> dict[str, Any]:
        """The child's report (after `stop`, its last one)."""
        if self._connection is not None:
            with contextlib.suppress(OSError, EOFError):
                self._connection.send(("report",))
                if self._connection.poll(2.0):
                    answer = self._connection.recv()
                    if answer[0] == "report":
                        self._report = answer[1]
        return dict(self._report)


# --- bench wiring ------------------------------------------------------------------------------

Emulators = CanEmulators | CanEmulatorProcess


def add_can_emulators(plant: Plant, settings: CanSettings) -> Emulators | None:
    """Put the wheel-bus devices on the bench for the controller's `settings.interface`.

    - `socketcan:IFACE`: a `CanEmulatorProcess` on that interface is added to the plant;
    - `virtual[:NAME]`: python-can's virtual bus cannot leave a process, and the bench's
      controller runs in its own: the controller's interface is overridden to `emulated`, so
      its driver runs the same emulators in the controller process (returns None);
    - `emulated`, `replay:FILE`: the controller brings its own devices (returns None).

    The robot's mass and battery come from `plant.config.robot`, μ and P_static from
    `plant.config.planning.energy`.
    """
    kind, _ = parse_interface(settings.interface)
    robot, energy = plant.config.robot, plant.config.planning.energy
    if kind == "socketcan":
        emulators = CanEmulatorProcess(settings, robot=robot, energy=energy)
        plant.add_emulator(emulators)
        return emulators
    if kind == "virtual":
        plant.override("can.interface", "emulated")
    return None


# --- faults: the bench's registries take these (`FaultSpec(name, description, reaction, …)`) ---


@dataclass(frozen=True)
class CanFault:
    """One CAN fault for the bench: `plant` acts on the plant's emulator process at T,
    `controller` installs a hook acting on the driver's own emulators (`emulated` backend)."""

    name: str
    description: str
    reaction: str
    default_duration_s: float
    act: Callable[[Emulators, float], object]

    def plant(self, plant: Plant, request: FaultRequest, _t0_s: float) -> None:
        """Plant-side `apply` (called at T): acts on the plant's CAN emulators.

        Raises:
            RuntimeError: the plant has no CAN emulators (the controller runs them: use the
                controller-side variant).
        """
        emulators = next(
            (e for e in plant.emulators if isinstance(e, CanEmulators | CanEmulatorProcess)),
            None,
        )
        if emulators is None:
            raise RuntimeError(f"fault {self.name}: no CAN emulators in the plant")
        self.act(emulators, self._duration(request))

    def controller(self, controller: Any, request: FaultRequest, t0_s: float) -> None:
        """Controller-side `apply`: at T, acts on the driver's in-process emulators."""
        from drivers.wheel_can import WheelModulesCan

        duration_s = self._duration(request)
        fired = False

        def hook() -> None:
            nonlocal fired
            if fired or controller.clock() - t0_s < request.at_s:
                return
            fired = True
            driver = next(
                (v for v in vars(controller).values() if isinstance(v, WheelModulesCan)), None
            )
            if driver is None or driver.emulators is None:
                log.error("fault %s: the controller has no emulated CAN devices", self.name)
                return
            self.act(driver.emulators, duration_s)

        controller.tasks["safety"].pre_step_hooks.append(hook)

    def _duration(self, request: FaultRequest) -> float:
        return request.duration_s if request.duration_s is not None else self.default_duration_s


CAN_FAULTS: tuple[CanFault, ...] = (
    CanFault(
        "can_silent_module",
        "Wheel module FL stops sending status frames at T for D seconds (default 1).",
        "Health item can:module:FL turns unhealthy within can.status_timeout_periods × 10 ms "
        "(50 ms); wheel_status stops; it recovers when frames return.",
        1.0,
        lambda e, d: e.module_fault("FL", "silent", d),
    ),
    CanFault(
        "can_module_fault",
        "Wheel module FL reports over-temperature and disables its drive at T for D (default 2).",
        "Health item can:module:FL unhealthy ('reports faults: over_temperature') from the next "
        "status frame (≤ 10 ms); FL's wheel stops.",
        2.0,
        lambda e, d: e.module_fault("FL", "over_temperature", d),
    ),
    CanFault(
        "can_bus_off",
        "The controller's CAN controller goes bus-off at T (error frame) and restarts after D "
        "(default 0.5); no command reaches the modules meanwhile.",
        "Health item can:link unhealthy ('bus-off') until the restart; the modules stop by "
        "themselves within 100 ms (command timeout).",
        0.5,
        lambda e, d: e.bus_off(d),
    ),
    CanFault(
        "can_enobufs_storm",
        "SocketCAN only: the link's queue is throttled at T for D (default 1): every send gets "
        "ENOBUFS.",
        "Frames dropped and counted (can.tx.dropped_enobufs) without stalling the safety loop; "
        "can:link unhealthy ('tx blocked') after 50 ms; the modules stop by command timeout.",
        1.0,
        lambda e, d: e.enobufs_storm(d),
    ),
)


# --- command line ------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """`python -m swagbot_hw.bench.can_plant --interface socketcan:vcan0 [--config FILE]`:
    run the emulators until SIGINT or `--duration` (a manual bench against `swagbot run`)."""
    parser = argparse.ArgumentParser(prog="python -m swagbot_hw.bench.can_plant")
    parser.add_argument("--interface", required=True, help="e.g. socketcan:vcan0")
    parser.add_argument("--config", help="TOML config whose [can] section to use")
    parser.add_argument("--duration", type=float, default=math.inf, metavar="S")
    args = parser.parse_args(argv)
    settings = CanSettings()
    robot, energy = RobotSettings(), EnergySettings()
    if args.config:
        import tomllib

        with open(args.config, "rb") as handle:
            data = tomllib.load(handle)
        settings = CanSettings.model_validate(data.get("can", {}))
        robot = RobotSettings.model_validate(data.get("robot", {}))
        energy = EnergySettings.model_validate(data.get("planning", {}).get("energy", {}))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    emulators = CanEmulators(settings, args.interface, robot=robot, energy=energy)
    emulators.start()
    try:
        deadline = time.monotonic() + args.duration
        while time.monotonic() < deadline:
            time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        emulators.stop()
    print(emulators.report())
    return 0


if __name__ == "__main__":
    sys.exit(main())
