"""The per-packet fail-safe (§3.4): stop when non-ground points lie in the fail-safe area.

It acts on each LiDAR packet's points as they arrive (≈754 packets/s), without waiting for a
full rotation or for the planners. Per packet:

1. the cheap cuts, vectorised over the packet: points higher than `max_height_m` above the
   base frame's z = 0 cannot be hit; points inside the body radius are the robot itself, and
   returns at bearings beyond ±`obstructed_arc_deg` from the LiDAR's forward direction hit its
   chassis;
2. the ground plane: points not higher than `ground_clearance_m` above the base frame's z = 0
   are ground (the base frame sits on the wheel contact plane, so the LiDAR's mounting height
   is already in the extrinsic transform);
3. the fail-safe area check for the current body velocity (`safety.zones`);
4. the ground model, only for the points left after 1–3 and only while it is fresh: when
   `on_packet` is given the perception pipeline's last `StampedGroundModel` and it is at most
   `ground_model_max_age_s` old (0 turns the model off), the points it labels `GROUND` are
   dropped as well — but only those not higher than `ground_model_max_rise_m` above z = 0.
   `NON_GROUND` points stay; `UNKNOWN` ones (outside the rotation's scanned voxels) keep the
   plane rule's verdict. Without a fresh model, the plane rule alone decides (as before the
   model existed);
5. at least `min_points` intruding points trip the stop latch with the reason
   `obstacle in fail-safe area`.

Which ground rule, when: the plane always applies; the model can only take points away from
what the plane keeps, never add any (a point at or below `ground_clearance_m` is ground with
or without it), and never a point above `ground_model_max_rise_m`. So a stale, absent or wrong
model cannot make the fail-safe more sensitive, nor hide anything rising above the max rise
(a standing person). What it buys: on a 6° up-slope the plane sees the rising ground ahead as
an obstacle (0.47 m at 4.5 m), the model sees ground. The model is in the base frame of the
rotation it was built from; the motion since is not compensated (`docs/safety.md`, "The
fail-safe", says how far that is and why it is acceptable).

The stop releases only after the area has been clear for `clear_hold_s` AND at least
`clear_packets_count` clear packets arrived (one rotation: every bearing seen clear). No
packets, no release: a LiDAR that goes silent keeps the stop, and the watchdog adds its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from perception.ground import GroundLabel, GroundModel, StampedGroundModel
from safety.stop_latch import StopLatch
from safety.zones import Area
from swagbot_hw.config.safety import FailsafeSettings
from swagbot_hw.messages import PointBatch

SOURCE = "failsafe"
REASON = "obstacle in fail-safe area"


@dataclass(frozen=True)
class FailsafeResult:
    """What one packet did: how many points intruded, and whether the stop is set."""

    intruding_points: int
    stopped: bool
    changed: bool


class FailSafe:
    """Per-packet obstacle check driving the stop latch. Not thread-safe: one consumer.

    Counters (read them, never write them): `packets` checked, `trips` of the stop,
    `ground_model_packets` judged with a fresh ground model, `plane_packets` judged with the
    ground plane alone, and `stale_ground_models`, the packets among those that came with a
    model too old to use (older than `ground_model_max_age_s`, from more than that in the
    future, or any model while the max age is 0).
    """

    def __init__(
        self,
        settings: FailsafeSettings,
        area: Area,
        latch: StopLatch,
        sensor_xy_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self._settings = settings
        self._area = area
        self._latch = latch
        self._sensor_xy_m = np.array(sensor_xy_m, dtype=np.float64)
        self._body_radius_sq = area.edge_offset_m**2
        self._cos_arc = math.cos(math.radians(settings.obstructed_arc_deg))
        self._stopped = False
        self._last_intrusion_s = -math.inf
        self._clear_packets = 0
        self.packets = 0
        self.trips = 0
        self.ground_model_packets = 0
        self.plane_packets = 0
        self.stale_ground_models = 0

    @property
    def stopped(self) -> bool:
        """True while this fail-safe holds the stop."""
        return self._stopped

    def candidate_mask(
        self, batch: PointBatch, ground_model: GroundModel | None = None
    ) -> npt.NDArray[np.bool_]:
        """Points that could be an obstacle: above ground, below reach, not the robot.

        Ground is the plane rule, less what `ground_model` (if given; its age is the caller's
        business here) labels ground below the max rise.
        """
        keep = self._plane_mask(batch)
        if ground_model is not None:
            judged = np.flatnonzero(keep)
            keep[judged[self._model_ground(batch.points[judged], ground_model)]] = False
        return keep

    def fresh_model(self, ground: StampedGroundModel | None, now_s: float) -> GroundModel | None:
        """The model of `ground` if it may judge a packet at `now_s` (s), else None.

        Fresh means |now_s − stamp_s| ≤ `ground_model_max_age_s` and a max age above 0. A
        model from the future by more than that (another clock) is as unusable as an old one.
        """
        max_age_s = self._settings.ground_model_max_age_s
        if ground is None or max_age_s <= 0.0:
            return None
        # abs() of a NaN stamp is never ≤ the max age: such a model is stale too.
        if abs(now_s - ground.stamp_s) <= max_age_s:
            return ground.model
        return None

    def on_packet(
        self,
        batch: PointBatch,
        velocity_xy_mps: tuple[float, float],
        now_s: float,
        ground: StampedGroundModel | None = None,
    ) -> FailsafeResult:
        """Check one packet's points at body velocity `velocity_xy_mps` (base frame).

        Args:
            batch: the packet's points, base frame.
            velocity_xy_mps: body velocity (m/s), base frame: where "forward" is.
            now_s: the time of the check (s), on the clock of `ground.stamp_s`.
            ground: the perception pipeline's newest ground model, or None. It is used only
                while fresh (`fresh_model`); otherwise the ground plane alone decides, exactly
                as without one.
        """
        self.packets += 1
        model = self.fresh_model(ground, now_s)
        if model is not None:
            self.ground_model_packets += 1
        else:
            self.plane_packets += 1
            if ground is not None:
                self.stale_ground_models += 1
        # The cheap vectorised cuts and the area first: the model only labels what is left.
        keep = self._plane_mask(batch)
        intruding = 0
        if keep.any():
            points = batch.points[keep]
            xy = np.column_stack((points["x_m"], points["y_m"]))
            inside = self._area.contains(xy, velocity_xy_mps)
            if model is None:
                intruding = int(np.count_nonzero(inside))
            else:
                dropped = self._model_ground(points[inside], model)
                intruding = int(dropped.size - np.count_nonzero(dropped))
        changed = False
        if intruding >= self._settings.min_points:
            self._last_intrusion_s = now_s
            self._clear_packets = 0
            if not self._stopped:
                self._stopped = True
                self.trips += 1
                changed = True
                self._latch.trip(SOURCE, REASON)
        else:
            self._clear_packets += 1
            if (
                self._stopped
                and now_s - self._last_intrusion_s >= self._settings.clear_hold_s
                and self._clear_packets >= self._settings.clear_packets_count
            ):
                self._stopped = False
                changed = True
                self._latch.clear(SOURCE)
        return FailsafeResult(intruding, self._stopped, changed)

    def _plane_mask(self, batch: PointBatch) -> npt.NDArray[np.bool_]:
        """The rule without a model: above the ground plane, below reach, not the robot."""
        points = batch.points
        x = points["x_m"].astype(np.float64)
        y = points["y_m"].astype(np.float64)
        z = points["z_m"]
        settings = self._settings
        keep = (z > settings.ground_clearance_m) & (z < settings.max_height_m)
        keep &= x * x + y * y > self._body_radius_sq
        # Bearing from the sensor within ±arc of its forward (x) direction: dx ≥ |d| cos(arc).
        dx = x - self._sensor_xy_m[0]
        dy = y - self._sensor_xy_m[1]
        keep &= dx >= np.sqrt(dx * dx + dy * dy) * self._cos_arc
        return np.asarray(keep)

    def _model_ground(
        self, points: npt.NDArray[np.void], model: GroundModel
    ) -> npt.NDArray[np.bool_]:
        """Which of `points` (`POINT_DTYPE`) the model drops: labelled ground, and not higher
        than the max rise above z = 0 (a wrong model must not hide a standing person)."""
        dropped = np.zeros(points.shape[0], np.bool_)
        low = np.flatnonzero(points["z_m"] <= self._settings.ground_model_max_rise_m)
        if low.size:
            xyz = np.empty((low.size, 3), np.float64)
            xyz[:, 0] = points["x_m"][low]
            xyz[:, 1] = points["y_m"][low]
            xyz[:, 2] = points["z_m"][low]
            dropped[low] = model.labels(xyz) == GroundLabel.GROUND
        return dropped
