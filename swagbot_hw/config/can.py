"""Config section of the wheel CAN bus: transport, timeouts, reconnect, geometry, signal mapping.

The wire protocol itself is data: a DBC file (`dbc_path`, cantools reads it) plus the mapping
below, which names for every semantic field (a module's steering angle, a battery's voltage)
the DBC message and signal that carries it, with an extra scale, sign and offset on top of the
DBC's own scaling. The DBC signal's unit string (`deg`, `rpm`, `A`, `degC`, `%` …) converts the
value to SI units, so a field engineer re-targets the bus to another motor controller by editing
the DBC and this mapping, never the code (`docs/can.md`). The mapping is checked against the
DBC when the config is loaded: a misspelt message or signal, a missing required field or a unit
the driver does not know is a config problem that names its key.

Every module's mapping defaults to this project's `config/wheel_modules.dbc` with its own
message names and position; a TOML table such as `[can.modules.fr.status]` overrides only the
keys it sets, on top of that module's defaults.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import StringConstraints, model_validator

from swagbot_hw.config.fields import Section, merged_tables, setting
from swagbot_hw.errors import ConfigProblem

#: `virtual[:NAME]` python-can's in-process bus (the devices run elsewhere in this process);
#: `emulated` the in-process bus with the device emulators started by the driver itself;
#: `socketcan:IFACE` the kernel's SocketCAN (`can0` on the robot, `vcan0` on a bench);
#: `replay:FILE` a candump `.log`, `.asc` or `.blf` recording replayed at its own pace.
Interface = Annotated[
    str,
    StringConstraints(
        pattern=r"^(virtual(:[A-Za-z0-9_.-]{1,32})?|emulated|socketcan:[A-Za-z0-9_.-]{1,15}"
        r"|replay:.+)$"
    ),
]
#: A DBC message or signal name; empty means "this device does not provide it".
DbcName = Annotated[str, StringConstraints(pattern=r"^([A-Za-z_][A-Za-z0-9_]{0,63})?$")]
Checksum = Literal["none", "crc8_j1850", "xor8", "sum8"]

_PROJECT_ROOT = Path(__file__).resolve().parents[2]


def resolve_dbc_path(path: str) -> Path:
    """Where `dbc_path` points: as given when absolute or present from the working directory,
    else relative to the project root beside the package (where `config/` lives)."""
    candidate = Path(path)
    if candidate.is_absolute() or candidate.exists():
        return candidate
    return _PROJECT_ROOT / candidate


# --- one semantic field ↔ one DBC signal -------------------------------------------------------


class FlagSignal(Section):
    """A boolean field carried by one DBC signal (non-zero = true)."""

    message: DbcName = setting("", "DBC message carrying it; empty: the owning message.")
    signal: DbcName = setting("", "DBC signal name; empty: this device does not provide it.")
    invert: bool = setting(False, "The signal is active-low (0 = true).")


class _ScaledSignal(Section):
    """A numeric field: SI value = DBC value in SI units × scale × sign + offset."""

    message: DbcName = setting("", "DBC message carrying it; empty: the owning message.")
    signal: DbcName = setting("", "DBC signal name; empty: this device does not provide it.")
    scale_ratio: float = setting(
        1.0,
        "Extra factor after the DBC scaling and unit conversion (a gear ratio, a calibration).",
        gt=0.0,
        le=1.0e6,
    )
    invert: bool = setting(False, "Flip the sign (the device counts the other way round).")


class AngleSignal(_ScaledSignal):
    """An angle; the DBC unit may be `rad`, `mrad`, `deg` or `°`."""

    offset_rad: float = setting(
        0.0, "Added after scaling (steering encoder zero).", ge=-math.pi, le=math.pi
    )


class SpeedSignal(_ScaledSignal):
    """A wheel ground speed; the DBC unit may be `m/s`, `mm/s`, `km/h` or a wheel angular
    speed `rad/s`, `deg/s`, `rpm` (times `wheel_radius_m`)."""

    offset_mps: float = setting(0.0, "Added after scaling.", ge=-10.0, le=10.0)


class CurrentSignal(_ScaledSignal):
    """A current; the DBC unit may be `A` or `mA`."""

    offset_a: float = setting(0.0, "Added after scaling (sensor offset).", ge=-1000.0, le=1000.0)


class VoltageSignal(_ScaledSignal):
    """A voltage; the DBC unit may be `V` or `mV`."""

    offset_v: float = setting(0.0, "Added after scaling.", ge=-1000.0, le=1000.0)


class TemperatureSignal(_ScaledSignal):
    """A temperature; the DBC unit may be `degC`, `°C`, `C` or `K`."""

    offset_c: float = setting(0.0, "Added after scaling.", ge=-100.0, le=100.0)


class RatioSignal(_ScaledSignal):
    """A fraction 0…1; the DBC unit may be `%` or empty (already a ratio)."""

    offset_ratio: float = setting(0.0, "Added after scaling.", ge=-1.0, le=1.0)


# --- messages ----------------------------------------------------------------------------------


class _FramedMessage(Section):
    """A DBC message with its integrity signals."""

    message: DbcName = setting("", "DBC message name.")
    counter_signal: DbcName = setting(
        "Counter", "Rolling counter signal (+1 per frame, modulo 2^bits); empty: none."
    )
    checksum_signal: DbcName = setting("", "Checksum signal (one whole byte); empty: none.")
    checksum: Checksum = setting(
        "none",
        "Checksum over the frame ID (low, high byte) and every other data byte.",
    )


class ModuleCommandMap(_FramedMessage):
    """The setpoint frame the controller sends to one module every safety tick."""

    message: DbcName = setting("WM_FL_Cmd", "DBC message name.")
    checksum_signal: DbcName = setting("Checksum", "Checksum signal (one whole byte); empty: none.")
    checksum: Checksum = setting(
        "crc8_j1850",
        "Checksum over the frame ID (low, high byte) and every other data byte.",
    )
    steer_angle: AngleSignal = setting(
        AngleSignal(signal="SteerAngleCmd"), "Commanded steering angle (required)."
    )
    wheel_speed: SpeedSignal = setting(
        SpeedSignal(signal="WheelSpeedCmd"), "Commanded wheel ground speed (required)."
    )
    enable: FlagSignal = setting(
        FlagSignal(signal="Enable"), "Drive enable; the module freewheels while false."
    )


class ModuleFaultMap(Section):
    """Fault flags of a module; bit i of `ModuleStatus.fault_bits` is the i-th field here."""

    over_temperature: FlagSignal = setting(
        FlagSignal(signal="FaultOverTemperature"), "Bit 0: motor or inverter over-temperature."
    )
    over_current: FlagSignal = setting(
        FlagSignal(signal="FaultOverCurrent"), "Bit 1: current limit tripped."
    )
    under_voltage: FlagSignal = setting(
        FlagSignal(signal="FaultUnderVoltage"), "Bit 2: supply below the drive's minimum."
    )
    over_voltage: FlagSignal = setting(
        FlagSignal(signal="FaultOverVoltage"), "Bit 3: supply above the drive's maximum."
    )
    command_timeout: FlagSignal = setting(
        FlagSignal(signal="FaultCommandTimeout"), "Bit 4: stopped because commands went stale."
    )
    steer: FlagSignal = setting(
        FlagSignal(signal="FaultSteer"), "Bit 5: steering encoder or actuator fault."
    )


class ModuleStatusMap(_FramedMessage):
    """The measured-state frame(s) of one module; fields may name other messages."""

    message: DbcName = setting("WM_FL_Status", "DBC message name.")
    steer_angle: AngleSignal = setting(
        AngleSignal(signal="SteerAngle"), "Measured steering angle (required)."
    )
    wheel_speed: SpeedSignal = setting(
        SpeedSignal(signal="WheelSpeed"), "Measured wheel ground speed (required)."
    )
    motor_current: CurrentSignal = setting(
        CurrentSignal(signal="MotorCurrent"), "Drive motor current."
    )
    bus_voltage: VoltageSignal = setting(
        VoltageSignal(signal="BusVoltage"), "Supply voltage at the drive."
    )
    temperature: TemperatureSignal = setting(
        TemperatureSignal(signal="Temperature"), "Drive temperature."
    )
    faults: ModuleFaultMap = setting(ModuleFaultMap(), "Fault flags.")


class ModuleSettings(Section):
    """One steerable wheel module: where it is on the body and how it speaks."""

    x_m: float = setting(0.8, "Steering axis position forward of the body centre.", ge=-5, le=5)
    y_m: float = setting(0.9, "Steering axis position left of the body centre.", ge=-5, le=5)
    command: ModuleCommandMap = setting(ModuleCommandMap(), "Command frame mapping.")
    status: ModuleStatusMap = setting(ModuleStatusMap(), "Status frame mapping.")


def _module_defaults(name: str, x_m: float, y_m: float) -> ModuleSettings:
    return ModuleSettings(
        x_m=x_m,
        y_m=y_m,
        command=ModuleCommandMap(message=f"WM_{name}_Cmd"),
        status=ModuleStatusMap(message=f"WM_{name}_Status"),
    )


_MODULE_DEFAULTS: dict[str, ModuleSettings] = {
    "fl": _module_defaults("FL", 0.8, 0.9),
    "fr": _module_defaults("FR", 0.8, -0.9),
    "rl": _module_defaults("RL", -0.8, 0.9),
    "rr": _module_defaults("RR", -0.8, -0.9),
}


class ModulesSettings(Section):
    """The four modules, in `MODULE_NAMES` order (FL, FR, RL, RR)."""

    fl: ModuleSettings = setting(_MODULE_DEFAULTS["fl"], "Front-left module.")
    fr: ModuleSettings = setting(_MODULE_DEFAULTS["fr"], "Front-right module.")
    rl: ModuleSettings = setting(_MODULE_DEFAULTS["rl"], "Rear-left module.")
    rr: ModuleSettings = setting(_MODULE_DEFAULTS["rr"], "Rear-right module.")

    @model_validator(mode="before")
    @classmethod
    def _layer_over_module_defaults(cls, data: Any) -> Any:
        # A partial `[can.modules.fr]` table must keep FR's own message names and position,
        # not the generic class defaults.
        if not isinstance(data, dict):
            return data
        layered = dict(data)
        for name, default in _MODULE_DEFAULTS.items():
            value = layered.get(name)
            if isinstance(value, dict):
                layered[name] = merged_tables(default.model_dump(mode="python"), value)
        return layered

    def ordered(self) -> tuple[ModuleSettings, ModuleSettings, ModuleSettings, ModuleSettings]:
        """The four modules in `MODULE_NAMES` order."""
        return (self.fl, self.fr, self.rl, self.rr)


class BmsMap(_FramedMessage):
    """The battery management unit's status frame."""

    message: DbcName = setting("BMS_Status", "DBC message name.")
    voltage: VoltageSignal = setting(VoltageSignal(signal="PackVoltage"), "Pack voltage.")
    current: CurrentSignal = setting(
        CurrentSignal(signal="PackCurrent"), "Pack current, positive while discharging."
    )
    state_of_charge: RatioSignal = setting(RatioSignal(signal="StateOfCharge"), "State of charge.")
    temperature: TemperatureSignal = setting(
        TemperatureSignal(signal="Temperature"), "Pack temperature."
    )


class EstopMap(_FramedMessage):
    """The e-stop relay's status frame."""

    message: DbcName = setting("ESTOP_Status", "DBC message name.")
    relay_closed: FlagSignal = setting(
        FlagSignal(signal="RelayClosed"), "Motor supply relay closed (required)."
    )
    button_pressed: FlagSignal = setting(
        FlagSignal(signal="ButtonPressed"), "A body-mounted e-stop button is pressed."
    )
    remote_stop: FlagSignal = setting(FlagSignal(signal="RemoteStop"), "The remote stop is on.")
    heartbeat_lost: FlagSignal = setting(
        FlagSignal(signal="HeartbeatLost"), "The relay opened because the controller went quiet."
    )


class WeederCommandMap(_FramedMessage):
    """The weeder's command frame."""

    message: DbcName = setting("WEEDER_Cmd", "DBC message name.")
    tool_down: FlagSignal = setting(FlagSignal(signal="ToolDown"), "Lower the tool (required).")
    enable: FlagSignal = setting(FlagSignal(signal="Enable"), "Tool motor enable.")


class WeederStatusMap(_FramedMessage):
    """The weeder's status frame."""

    message: DbcName = setting("WEEDER_Status", "DBC message name.")
    tool_position: RatioSignal = setting(
        RatioSignal(signal="ToolPosition"), "Tool height: 0 raised … 1 fully down (required)."
    )
    tool_down: FlagSignal = setting(FlagSignal(signal="ToolDown"), "The tool reached the ground.")
    fault: FlagSignal = setting(FlagSignal(signal="Fault"), "The weeder reports a fault.")
    motor_current: CurrentSignal = setting(
        CurrentSignal(signal="MotorCurrent"), "Tool motor current."
    )


class WeederMap(Section):
    """The weeder actuator."""

    command: WeederCommandMap = setting(WeederCommandMap(), "Command frame mapping.")
    status: WeederStatusMap = setting(WeederStatusMap(), "Status frame mapping.")


class HeartbeatSettings(Section):
    """The controller's own heartbeat (kernel BCM on SocketCAN) and the devices' heartbeats."""

    enabled: bool = setting(True, "Send the controller heartbeat with send_periodic.")
    period_s: float = setting(0.1, "Controller heartbeat period.", ge=0.01, le=10.0)
    message: DbcName = setting("CTRL_Heartbeat", "DBC message of the controller heartbeat.")
    state_signal: DbcName = setting("State", "NMT state signal (5 = operational).")
    counter_signal: DbcName = setting(
        "Counter", "Counter advanced by the safety tick: frozen means the loop stopped."
    )
    device_suffix: DbcName = setting(
        "_Heartbeat",
        "DBC messages named …SUFFIX (but the controller's) are device heartbeats: counted, "
        "reported, not gated.",
    )


# --- the section -------------------------------------------------------------------------------


class CanSettings(Section):
    """The wheel CAN bus: four steerable modules, BMS, e-stop relay and weeder (`docs/can.md`)."""

    enabled: bool = setting(True, "Whether the controller runs the wheel CAN bus at all.")
    interface: Interface = setting(
        "socketcan:can0",
        "Transport: virtual[:NAME] | emulated | socketcan:IFACE | replay:FILE.",
    )
    bitrate_hz: int = setting(
        1_000_000,
        "Nominal bit rate (bit/s): set on the link with `ip link`; used for the bus-load figure.",
        ge=10_000,
        le=1_000_000,
    )
    dbc_path: str = setting(
        "config/wheel_modules.dbc",
        "The DBC file (relative: from the working directory, else the package's config/).",
    )
    command_period_s: float = setting(
        0.01,
        "Period at which the safety tick sends module commands (the DBC cycle time should match).",
        ge=0.001,
        le=1.0,
    )
    status_timeout_periods: float = setting(
        5.0,
        "A status frame older than this many of its DBC cycle times (GenMsgCycleTime) is stale.",
        ge=1.0,
        le=100.0,
    )
    invalid_after_bad_frames_count: int = setting(
        5,
        "A device is invalid once its bad-frame score reaches this (+1 bad, −1 good frame).",
        ge=1,
        le=1000,
    )
    error_passive_hold_s: float = setting(
        1.0,
        "Error-passive / warning state clears after this long without error frames.",
        ge=0.01,
        le=60.0,
    )
    reconnect_initial_s: float = setting(
        0.1, "First wait before reopening a lost transport; doubles per failure.", ge=0.01, le=10.0
    )
    reconnect_max_s: float = setting(
        5.0, "Longest wait between reopen attempts.", ge=0.01, le=300.0
    )
    wheel_radius_m: float = setting(
        0.25,
        "Wheel rolling radius: converts a wheel angular speed (rpm, rad/s) to ground speed.",
        gt=0.01,
        le=2.0,
    )
    max_steer_angle_deg: float = setting(
        90.0,
        "Mechanical steering range of a module: ±this angle.",
        gt=0.0,
        le=180.0,
    )
    ackermann_max_steer_angle_deg: float = setting(
        35.0,
        "Largest front steering angle in Ackermann mode (sets the minimum turning radius).",
        gt=0.0,
        lt=90.0,
        paper="§4.3",
    )
    steering_mode: Literal["ackermann", "holonomic"] = setting(
        "ackermann",
        "ackermann: front steer, rear straight, forward only (the paper's trials); holonomic: "
        "every module steers.",
    )
    steer_tolerance_deg: float = setting(
        5.0,
        "Wheel speed is not reduced while every module is within this of its commanded angle.",
        ge=0.0,
        le=90.0,
    )
    steer_stop_error_deg: float = setting(
        45.0,
        "Wheel speed falls linearly to zero as the worst steering error grows to this.",
        gt=0.0,
        le=180.0,
    )
    slip_residual_mps: float = setting(
        0.05,
        "Odometry flags slip when the RMS least-squares residual exceeds this …",
        gt=0.0,
        le=10.0,
    )
    slip_residual_ratio: float = setting(
        0.1, "… plus this fraction of the body speed.", ge=0.0, le=10.0
    )
    expect_bms: bool = setting(True, "A BMS is on the bus: its status is checked for staleness.")
    expect_estop: bool = setting(
        True, "An e-stop relay is on the bus: its status is critical for health."
    )
    expect_weeder: bool = setting(True, "A weeder is on the bus: its status is checked.")
    emulator_state_port: int = setting(
        0,
        "Bench only: the emulated wheel modules send their measured angles and speeds to this "
        "UDP port on 127.0.0.1 (the plant's body dynamics; the bench sets it). 0: off.",
        ge=0,
        le=65535,
    )
    modules: ModulesSettings = setting(ModulesSettings(), "The four wheel modules.")
    bms: BmsMap = setting(BmsMap(), "Battery management unit.")
    estop: EstopMap = setting(EstopMap(), "E-stop relay.")
    weeder: WeederMap = setting(WeederMap(), "Weeder actuator.")
    heartbeat: HeartbeatSettings = setting(HeartbeatSettings(), "Heartbeats.")

    def cross_check(self, path: str) -> list[ConfigProblem]:
        """Check the steering limits against each other and the mapping against the DBC."""
        problems: list[ConfigProblem] = []
        if self.ackermann_max_steer_angle_deg > self.max_steer_angle_deg:
            problems.append(
                ConfigProblem(
                    f"{path}.ackermann_max_steer_angle_deg",
                    f"{self.ackermann_max_steer_angle_deg:g}",
                    "beyond the modules' mechanical steering range",
                    f"≤ max_steer_angle_deg = {self.max_steer_angle_deg:g}",
                )
            )
        if self.steer_tolerance_deg >= self.steer_stop_error_deg:
            problems.append(
                ConfigProblem(
                    f"{path}.steer_tolerance_deg",
                    f"{self.steer_tolerance_deg:g}",
                    "not below steer_stop_error_deg: the speed ramp would be empty",
                    f"< steer_stop_error_deg = {self.steer_stop_error_deg:g}",
                )
            )
        if self.reconnect_initial_s > self.reconnect_max_s:
            problems.append(
                ConfigProblem(
                    f"{path}.reconnect_initial_s",
                    f"{self.reconnect_initial_s:g}",
                    "longer than reconnect_max_s",
                    f"≤ reconnect_max_s = {self.reconnect_max_s:g}",
                )
            )
        # Imported here: the config package must not import drivers at module level.
        from drivers.can_protocol import MappingError, build_protocol

        try:
            build_protocol(self)
        except MappingError as error:
            problems.extend(
                ConfigProblem(f"{path}.{p.key}" if path else p.key, p.value, p.reason)
                for p in error.problems
            )
        return problems
