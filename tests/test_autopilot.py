"""The autopilot's wiring that the bench runs cannot isolate: what reaches the localiser per
tick, and that nothing drives outside AUTO or without wheels."""

from __future__ import annotations

import math

import pymap3d

from control.localisation import Localisation
from control.swerve import SwerveDrive
from control.tracker import TrackerOutput, TrackerStatus
from drivers.anpp_codec import AngularVelocity
from drivers.gnss_nmea import NoFix
from drivers.mavlink_vehicle import ArmRequest, Mode, ModeRequest, SimpleVehicle
from drivers.nmea_codec import FixQuality
from swagbot_hw.autopilot import Autopilot, _decimated
from swagbot_hw.config import SwagbotConfig
from swagbot_hw.messages import Mission, Path, Pose, Twist, Waypoint
from swagbot_hw.runtime.health import HealthRegistry
from swagbot_hw.runtime.topics import TopicBus


def no_fix(stamp_s: float) -> NoFix:
    return NoFix(stamp_s, None, None, ("GGA",), "no fix", FixQuality.NONE, 0)


def test_one_fusion_per_sensor_and_tick_but_every_gnss_epoch() -> None:
    samples = [
        Twist(1.00, 1.0, 0.0, 0.1),
        AngularVelocity(1.001, (0.0, 0.0, 0.1)),
        no_fix(1.002),
        Twist(1.01, 2.0, 0.2, 0.3),
        AngularVelocity(1.011, (0.0, 0.0, 0.2)),
        no_fix(1.012),
        Twist(1.02, math.nan, 0.0, 0.0),  # a bad twist does not poison the mean
    ]
    kept = _decimated(samples)
    twists = [s for s in kept if isinstance(s, Twist)]
    assert len(twists) == 1
    assert twists[0].stamp_s == 1.01
    assert (twists[0].vx_mps, twists[0].vy_mps, twists[0].yaw_rate_radps) == (1.5, 0.1, 0.2)
    rates = [s for s in kept if isinstance(s, AngularVelocity)]
    assert [r.stamp_s for r in rates] == [1.011]  # the newest only
    assert [s.stamp_s for s in kept if isinstance(s, NoFix)] == [1.002, 1.012]


def test_only_bad_twists_reach_the_localiser_to_be_counted() -> None:
    kept = _decimated([Twist(2.0, math.inf, 0.0, 0.0)])
    assert len(kept) == 1 and not math.isfinite(kept[0].vx_mps)


def make_autopilot(swerve: SwerveDrive | None) -> tuple[Autopilot, TopicBus, SimpleVehicle]:
    from swagbot_hw.messages import Mission

    config = SwagbotConfig()
    bus = TopicBus()
    bus.declare("mission", Mission, None)
    bus.declare("odometry", Twist, 100.0, queue=True)
    vehicle = SimpleVehicle()
    autopilot = Autopilot(
        config,
        bus,
        HealthRegistry(),
        vehicle,
        swerve,
        None,
        clock=lambda: 0.0,
    )
    return autopilot, bus, vehicle


def test_nothing_drives_outside_auto_and_the_inputs_are_drained() -> None:
    autopilot, bus, _ = make_autopilot(SwerveDrive.from_settings(SwagbotConfig().can))
    odometry = bus.get("odometry", Twist)
    for k in range(5):
        odometry.publish(Twist(0.01 * k, 0.5, 0.0, 0.0))
    assert autopilot.step(1.0) is None  # HOLD: the control step keeps its own zero command
    assert (
        autopilot.localiser.counters()["odometry_used"] + autopilot.localiser.counters()["invalid"]
        <= 1
    )  # one (mean) twist per tick at most, however many arrived
    assert autopilot.localisation_check(1.0)[0] is False  # no fix yet: not ok, says why
    assert "fix" in autopilot.localisation_check(1.0)[1]
    assert autopilot.global_position() is None
    assert autopilot.tracker_check(1.0) == (True, "idle")


def test_both_trackers_are_built_even_without_wheels() -> None:
    autopilot, _, _ = make_autopilot(None)
    assert set(autopilot.trackers) == {"pure_pursuit", "rhec"}
    autopilot.select_tracker("rhec")
    assert autopilot.tracker_name == "rhec"
    try:
        autopilot.select_tracker("teleport")
    except ValueError as error:
        assert "pure_pursuit" in str(error)
    else:
        raise AssertionError("an unknown tracker must be refused")
    assert autopilot.report()["tracking"]["tracker"] == "rhec"


class _BrokenTracker:
    """A tracker with a bug: it returns a non-finite twist (fault injection, not a mock)."""

    name = "broken"

    def reset(self) -> None:
        pass

    def update(self, pose: Pose, path: Path, speed_ref_mps: float) -> TrackerOutput:
        return TrackerOutput(Twist(pose.stamp_s, math.nan, 0.0, 0.0), TrackerStatus.OK)


def in_auto_with_a_pose() -> tuple[Autopilot, float]:
    from tests.control.test_localisation import ORIGIN, T0_S, settings, simulate

    autopilot, bus, vehicle = make_autopilot(SwerveDrive.from_settings(SwagbotConfig().can))
    localiser = Localisation(settings())
    simulate(localiser, 3.0)  # a real fused pose through the NMEA and ANPP codecs
    autopilot.localiser = localiser
    lat, lon, alt = pymap3d.enu2geodetic(20.0, 0.0, 0.0, *ORIGIN)
    bus.get("mission", Mission).publish(
        Mission(0.0, (Waypoint(float(lat), float(lon), float(alt), 1.0),))
    )
    vehicle.request_arm(ArmRequest(True, "test"))
    assert vehicle.request_mode(ModeRequest(Mode.AUTO, "test")).ok
    return autopilot, T0_S + 3.01


def test_a_non_finite_twist_becomes_a_counted_stop_not_a_crash() -> None:
    autopilot, now = in_auto_with_a_pose()
    autopilot.trackers["pure_pursuit"] = _BrokenTracker()
    command = autopilot.step(now)
    assert command is not None and command.max_wheel_speed_mps == 0.0
    assert autopilot.statuses["non_finite"] == 1
    assert autopilot.tracker_failed(now)  # the watchdog's tracker rule stops the robot
    assert "non-finite twist" in autopilot.tracker_check(now)[1]


def test_auto_drives_a_real_tracker_towards_the_waypoint() -> None:
    autopilot, now = in_auto_with_a_pose()
    command = None
    for k in range(25):  # half a second of ticks: the tracker ramps up from rest
        command = autopilot.step(now + 0.02 * k)
    assert command is not None and command.max_wheel_speed_mps > 0.05
    assert autopilot.paths_built == 1
    assert autopilot.statuses["ok"] == 25
