"""Multi-object tracking of LiDAR clusters (§3.1.1): Kuhn–Munkres association, 3D Kalman filters.

Once per LiDAR rotation the caller hands `MultiObjectTracker.update` the rotation's stamp and
its clusters (`perception.types.Cluster`), already transformed into the `local` ENU frame.
Tracking in `local` rather than `base` keeps the robot's own motion out of the object model.

- **Prediction.** Every track is a `filterpy.kalman.KalmanFilter` over (x, y, z, vx, vy, vz):
  constant velocity, continuous white-noise acceleration of spectral density
  q = `acceleration_noise_mps2`² × 1 s in each axis, dt from the stamps. The default is low
  (0.1 m/s²): it buys a velocity within 0.1 m/s of a steady walker's after 2 s, at the price
  of about 1 s of lag after a stop or a sharp turn (docs/perception.md has the numbers).
- **Association.** Cluster centroids are matched to the predicted positions by Kuhn–Munkres
  (`scipy.optimize.linear_sum_assignment`). The default gate is the χ² gate on the innovation
  covariance S = H P Hᵀ + R at `gate_probability_ratio`: it widens by itself for a track that
  has coasted (its P grew) and stays tight for a well-observed one, where one fixed distance
  is either too tight after a gap or too loose in a crowd. Two distances bound it: a cluster
  within `gate_min_distance_m` always passes (a low q makes S understate turns and stops, and
  losing the cluster there would cost the identity), and none beyond `gate_distance_m` does
  (a long-coasting track must not claim a far cluster). The cost of a gated pair is the
  negative log-likelihood d² + ln det S, so a vague track (a new or coasting one) does not win
  a cluster from a well-observed one merely by being vague. `gate = "euclidean"` uses the
  distance alone (cost: the squared distance; gate: `gate_distance_m`).
- **Confidence.** An associated track gains `hit_increment_ratio`; an unassociated one loses
  dt / `confidence_decay_s` (so its survival is a time, whatever the rotation rate), clamped to
  0..1; below `delete_confidence_ratio` it is deleted. An unassociated cluster starts a
  tentative track at `birth_confidence_ratio`. A track is *confirmed* (published) from the
  rotation its confidence reaches `confirm_confidence_ratio` until it is deleted: an occluded
  person the planner knows about does not blink out of its view while the tracker still
  believes in it. IDs count up from 1 and are never reused, not even after `reset`.
- **Class.** Each track holds scores over `CLASS_ORDER` (summing to 1, starting all on
  UNKNOWN) that the 3D–2D fusion stage moves with `update_class`.

Bad input never raises: a stamp that is not finite or not later than the previous accepted one
is ignored and counted (the rotation is a duplicate or from a restarted clock; resetting would
drop every identity on one glitch; a source whose clock really restarted calls `reset`); a
cluster whose centroid is not finite (one of its points was not) is dropped and counted; an
empty rotation predicts every track and lowers its confidence.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from perception.types import Cluster
from swagbot_hw.config.perception import TrackingSettings
from swagbot_hw.messages import ObjectClass, Track, Tracks

FloatArray = npt.NDArray[np.float64]

#: Order of the class scores of a track (`TrackState.class_scores_ratio`).
CLASS_ORDER: tuple[ObjectClass, ...] = (
    ObjectClass.PERSON,
    ObjectClass.COW,
    ObjectClass.SHEEP,
    ObjectClass.HORSE,
    ObjectClass.UNKNOWN,
)
_UNKNOWN_INDEX = CLASS_ORDER.index(ObjectClass.UNKNOWN)
_STATE_DIM = 6
_MEASUREMENT_DIM = 3
#: Cost of a pair outside the gate: far above any gated cost (d² ≤ a χ² quantile near 20 plus
#: ln det S of a few tens), so the solver only uses it where no gated pair is left.
_INFEASIBLE_COST = 1.0e9
#: Spectral density unit: q (m²/s³) = `acceleration_noise_mps2`² × this (s).
_SPECTRAL_DENSITY_TIME_S = 1.0


class UpdateStatus(enum.Enum):
    """Whether a rotation was used."""

    OK = "ok"
    STAMP_NOT_FINITE = "stamp_not_finite"
    STAMP_NOT_INCREASING = "stamp_not_increasing"


@dataclass(frozen=True)
class TrackState:
    """One track at one stamp, in the `local` frame.

    `covariance` is the 6×6 state covariance over (x, y, z, vx, vy, vz): m², m²/s, m²/s².
    `class_scores_ratio` follows `CLASS_ORDER` and sums to 1; `object_class` is its best class
    (UNKNOWN on a tie). `age_s` is the time since the track was started, `coast_s` the time
    since it was last associated with a cluster (0 on a rotation that associated it).
    """

    track_id: int
    stamp_s: float
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    covariance: FloatArray
    size_m: tuple[float, float, float]
    confidence_ratio: float
    confirmed: bool
    class_scores_ratio: tuple[float, ...]
    object_class: ObjectClass
    age_s: float
    coast_s: float
    hits_count: int

    def __post_init__(self) -> None:
        covariance = np.array(self.covariance, dtype=np.float64)
        if covariance.shape != (_STATE_DIM, _STATE_DIM):
            raise ValueError(f"track covariance must be 6×6, got shape {covariance.shape}")
        covariance.setflags(write=False)
        object.__setattr__(self, "covariance", covariance)

    @property
    def position_covariance_m2(self) -> FloatArray:
        """Covariance of the position (3×3, m²), a read-only view."""
        return self.covariance[:3, :3]

    def to_message(self) -> Track:
        """This track as a `messages.Track` (all but the hit count)."""
        return Track(
            track_id=self.track_id,
            position_m=self.position_m,
            velocity_mps=self.velocity_mps,
            size_m=self.size_m,
            confidence_ratio=self.confidence_ratio,
            object_class=self.object_class,
            covariance=self.covariance,
            age_s=self.age_s,
            coast_s=self.coast_s,
            class_scores_ratio=self.class_scores_ratio,
        )


@dataclass(frozen=True)
class TrackerCounters:
    """Totals since the tracker was made (`reset` keeps them); `updates_count` counts accepted
    rotations, `rejected_stamps_count` the rotations ignored for their stamp."""

    updates_count: int = 0
    rejected_stamps_count: int = 0
    rejected_clusters_count: int = 0
    refused_births_count: int = 0
    tracks_started_count: int = 0
    tracks_deleted_count: int = 0
    rejected_class_updates_count: int = 0


@dataclass(frozen=True)
class TrackingResult:
    """What one `update` did, and the confirmed tracks after it.

    For a rejected rotation (`ok` false) nothing changed and `tracks` is empty: publish
    only results that are `ok`, so the previous `Tracks` message keeps its own stamp.
    """

    stamp_s: float
    status: UpdateStatus
    tracks: tuple[TrackState, ...] = ()
    tentative_count: int = 0
    associated_count: int = 0
    started_count: int = 0
    deleted_count: int = 0
    rejected_clusters_count: int = 0
    refused_births_count: int = 0
    counters: TrackerCounters = field(default_factory=TrackerCounters)
    #: Per input cluster, in input order: the track it updated or started, -1 for none
    #: (a non-finite centroid, a refused birth). The fusion stage uses it to put the camera's
    #: class on the right track.
    cluster_track_ids: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        """True when the rotation was used."""
        return self.status is UpdateStatus.OK

    def to_message(self) -> Tracks:
        """The confirmed tracks as a `messages.Tracks` in the `local` frame.

        Raises:
            ValueError: the rotation was rejected (publishing it would announce no tracks).
        """
        if not self.ok:
            raise ValueError(f"rotation at {self.stamp_s} s was rejected ({self.status.value})")
        return Tracks(self.stamp_s, tuple(t.to_message() for t in self.tracks), frame="local")


# --- the maths, as free functions ------------------------------------------------------------


def constant_velocity_transition(dt_s: float) -> FloatArray:
    """State transition over dt (s) for (x, y, z, vx, vy, vz): position += velocity · dt."""
    transition = np.eye(_STATE_DIM)
    transition[:3, 3:] = np.eye(3) * dt_s
    return transition


def white_noise_acceleration_covariance(dt_s: float, spectral_density_m2ps3: float) -> FloatArray:
    """Process noise over dt (s) of a continuous white-noise acceleration (m²/s³ per axis).

    Per axis [[q dt³/3, q dt²/2], [q dt²/2, q dt]], laid out for (x, y, z, vx, vy, vz).
    """
    return np.asarray(
        Q_continuous_white_noise(
            dim=2,
            dt=dt_s,
            spectral_density=spectral_density_m2ps3,
            block_size=3,
            order_by_dim=False,
        ),
        dtype=np.float64,
    )


def mahalanobis_gate(probability_ratio: float) -> float:
    """Squared Mahalanobis distance that holds `probability_ratio` of 3D innovations (χ², 3 dof)."""
    return float(chi2.ppf(probability_ratio, df=_MEASUREMENT_DIM))


def association_costs(
    predicted_m: FloatArray,
    innovation_covariance_m2: FloatArray,
    centroids_m: FloatArray,
    *,
    gate: str,
    gate_squared_mahalanobis: float,
    gate_distance_m: float,
    gate_min_distance_m: float = 0.0,
) -> FloatArray:
    """Cost of each (track, cluster) pair; `_INFEASIBLE_COST` outside the gate.

    Args:
        predicted_m: (N, 3) predicted track positions (m).
        innovation_covariance_m2: (N, 3, 3) S = H P Hᵀ + R of each track (m²).
        centroids_m: (M, 3) cluster centroids (m).
        gate: "mahalanobis" (cost d² + ln det S, χ² gate and distance ceiling) or "euclidean"
            (cost: squared distance, distance gate).
        gate_squared_mahalanobis: χ² threshold on d².
        gate_distance_m: largest centroid distance from the prediction (m).
        gate_min_distance_m: a centroid this close to the prediction passes the χ² gate (m).

    Returns:
        (N, M) costs.
    """
    innovation_m = centroids_m[np.newaxis, :, :] - predicted_m[:, np.newaxis, :]
    distance_sq_m2 = np.einsum("nmi,nmi->nm", innovation_m, innovation_m)
    inside = distance_sq_m2 <= gate_distance_m**2
    if gate == "euclidean":
        cost = distance_sq_m2
    else:
        inverse = np.linalg.inv(innovation_covariance_m2)
        mahalanobis_sq = np.einsum("nmi,nij,nmj->nm", innovation_m, inverse, innovation_m)
        _, log_det = np.linalg.slogdet(innovation_covariance_m2)
        cost = mahalanobis_sq + log_det[:, np.newaxis]
        inside &= (mahalanobis_sq <= gate_squared_mahalanobis) | (
            distance_sq_m2 <= gate_min_distance_m**2
        )
    return np.where(inside, cost, _INFEASIBLE_COST)


def assign(costs: FloatArray) -> list[tuple[int, int]]:
    """Kuhn–Munkres on a (tracks × clusters) cost matrix; pairs outside the gate are dropped."""
    if costs.size == 0:
        return []
    rows, columns = linear_sum_assignment(costs)
    return [
        (int(r), int(c))
        for r, c in zip(rows, columns, strict=True)
        if costs[r, c] < _INFEASIBLE_COST
    ]


def blend_class_scores(
    scores_ratio: FloatArray, class_index: int, weight_ratio: float
) -> FloatArray:
    """Move class scores towards one class: p ← (1 − w) p + w e_class (stays summing to 1)."""
    blended = scores_ratio * (1.0 - weight_ratio)
    blended[class_index] += weight_ratio
    return blended


def best_class(scores_ratio: FloatArray) -> ObjectClass:
    """The class with the highest score; UNKNOWN when it ties for the highest."""
    best = float(np.max(scores_ratio))
    if scores_ratio[_UNKNOWN_INDEX] >= best:
        return ObjectClass.UNKNOWN
    return CLASS_ORDER[int(np.argmax(scores_ratio))]


# --- the tracker -----------------------------------------------------------------------------


class _Track:
    """A live track: its filter and bookkeeping (mutable, private to the tracker)."""

    __slots__ = (
        "class_scores",
        "confidence",
        "confirmed",
        "filter",
        "hits",
        "last_hit_s",
        "size_m",
        "started_s",
        "track_id",
    )

    def __init__(
        self,
        track_id: int,
        stamp_s: float,
        kalman: KalmanFilter,
        size_m: FloatArray,
        confidence: float,
        confirmed: bool,
    ) -> None:
        self.track_id = track_id
        self.filter = kalman
        self.started_s = stamp_s
        self.last_hit_s = stamp_s
        self.size_m = size_m
        self.confidence = confidence
        self.confirmed = confirmed
        self.hits = 1
        self.class_scores = np.zeros(len(CLASS_ORDER))
        self.class_scores[_UNKNOWN_INDEX] = 1.0


class MultiObjectTracker:
    """Tracks clusters across LiDAR rotations. Single-threaded: call from the perception thread.

    Does not model: merged or split clusters (two walkers in one cluster are one measurement;
    the other track coasts), motion other than constant velocity, or the robot's pose
    uncertainty (the caller's transform into `local` is taken as exact).
    """

    def __init__(self, settings: TrackingSettings) -> None:
        self._settings = settings
        self._spectral_density_m2ps3 = (
            settings.acceleration_noise_mps2**2 * _SPECTRAL_DENSITY_TIME_S
        )
        self._measurement_covariance_m2 = np.diag(
            [
                settings.measurement_noise_xy_m**2,
                settings.measurement_noise_xy_m**2,
                settings.measurement_noise_z_m**2,
            ]
        )
        self._initial_covariance = np.zeros((_STATE_DIM, _STATE_DIM))
        self._initial_covariance[:3, :3] = self._measurement_covariance_m2
        self._initial_covariance[3:, 3:] = np.eye(3) * settings.initial_velocity_sigma_mps**2
        self._measurement_matrix = np.hstack([np.eye(3), np.zeros((3, 3))])
        self._gate_squared_mahalanobis = mahalanobis_gate(settings.gate_probability_ratio)
        self._tracks: dict[int, _Track] = {}
        self._next_id = 1
        self._last_stamp_s: float | None = None
        self._counters = TrackerCounters()

    @property
    def counters(self) -> TrackerCounters:
        """Totals since construction."""
        return self._counters

    @property
    def last_stamp_s(self) -> float | None:
        """Stamp of the last accepted rotation (s), None before the first."""
        return self._last_stamp_s

    def reset(self) -> None:
        """Drop every track and forget the last stamp (a source's clock restarted).

        Counters are kept and IDs go on counting: an ID is never reused.
        """
        self._tracks.clear()
        self._last_stamp_s = None

    def tracks(self, *, include_tentative: bool = False) -> tuple[TrackState, ...]:
        """The live tracks at the last accepted stamp, confirmed ones only unless asked."""
        if self._last_stamp_s is None:
            return ()
        return tuple(
            self._state(track, self._last_stamp_s)
            for track in self._tracks.values()
            if include_tentative or track.confirmed
        )

    def update(self, stamp_s: float, clusters: Sequence[Cluster]) -> TrackingResult:
        """Predict every track to `stamp_s`, associate the clusters, start and delete tracks.

        Args:
            stamp_s: the rotation's stamp (s, monotonic clock); must increase.
            clusters: the rotation's clusters in the `local` frame (may be empty).

        Returns:
            The confirmed tracks and what changed; `ok` false when the stamp was rejected.
        """
        settings = self._settings
        if not math.isfinite(stamp_s):
            return self._rejected(stamp_s, UpdateStatus.STAMP_NOT_FINITE)
        if self._last_stamp_s is not None and stamp_s <= self._last_stamp_s:
            return self._rejected(stamp_s, UpdateStatus.STAMP_NOT_INCREASING)
        dt_s = 0.0 if self._last_stamp_s is None else stamp_s - self._last_stamp_s
        self._last_stamp_s = stamp_s

        # A centroid is finite only if every point is, and then so are the bounds.
        all_centroids_m = np.array([c.centroid_m for c in clusters]).reshape(-1, 3)
        finite = np.isfinite(all_centroids_m).all(axis=1)
        usable = [c for c, ok in zip(clusters, finite, strict=True) if ok]
        usable_index = np.flatnonzero(finite)
        cluster_track_ids = [-1] * len(clusters)
        centroids_m = all_centroids_m[finite]
        rejected = len(clusters) - len(usable)

        tracks = list(self._tracks.values())
        if tracks and dt_s > 0.0:
            transition = constant_velocity_transition(dt_s)
            process_noise = white_noise_acceleration_covariance(dt_s, self._spectral_density_m2ps3)
            for track in tracks:
                track.filter.predict(F=transition, Q=process_noise)

        pairs: list[tuple[int, int]] = []
        if tracks and usable:
            predicted_m = np.array([t.filter.x[:3, 0] for t in tracks])
            innovation_covariance = (
                np.array([t.filter.P[:3, :3] for t in tracks]) + self._measurement_covariance_m2
            )
            costs = association_costs(
                predicted_m,
                innovation_covariance,
                centroids_m,
                gate=settings.gate,
                gate_squared_mahalanobis=self._gate_squared_mahalanobis,
                gate_distance_m=settings.gate_distance_m,
                gate_min_distance_m=settings.gate_min_distance_m,
            )
            pairs = assign(costs)

        associated_tracks: set[int] = set()
        used_clusters: set[int] = set()
        for track_index, cluster_index in pairs:
            track, cluster = tracks[track_index], usable[cluster_index]
            cluster_track_ids[int(usable_index[cluster_index])] = track.track_id
            track.filter.update(cluster.centroid_m.reshape(3, 1))
            track.confidence = min(1.0, track.confidence + settings.hit_increment_ratio)
            track.confirmed |= track.confidence >= settings.confirm_confidence_ratio
            track.hits += 1
            track.last_hit_s = stamp_s
            weight = settings.size_smoothing_ratio
            track.size_m = (1.0 - weight) * track.size_m + weight * cluster.size_m
            associated_tracks.add(track_index)
            used_clusters.add(cluster_index)

        deleted = 0
        decay_ratio = dt_s / settings.confidence_decay_s
        for track_index, track in enumerate(tracks):
            if track_index not in associated_tracks:
                track.confidence = max(0.0, track.confidence - decay_ratio)
            diverged = not (np.isfinite(track.filter.x).all() and np.isfinite(track.filter.P).all())
            if track.confidence < settings.delete_confidence_ratio or diverged:
                del self._tracks[track.track_id]
                deleted += 1

        started = refused = 0
        for cluster_index, cluster in enumerate(usable):
            if cluster_index in used_clusters:
                continue
            if len(self._tracks) >= settings.max_tracks_count:
                refused += 1
                continue
            track_id = self._start_track(stamp_s, cluster)
            cluster_track_ids[int(usable_index[cluster_index])] = track_id
            started += 1

        counters = self._counters
        self._counters = replace(
            counters,
            updates_count=counters.updates_count + 1,
            rejected_clusters_count=counters.rejected_clusters_count + rejected,
            refused_births_count=counters.refused_births_count + refused,
            tracks_started_count=counters.tracks_started_count + started,
            tracks_deleted_count=counters.tracks_deleted_count + deleted,
        )
        confirmed = [t for t in self._tracks.values() if t.confirmed]
        return TrackingResult(
            stamp_s=stamp_s,
            status=UpdateStatus.OK,
            tracks=tuple(self._state(t, stamp_s) for t in confirmed),
            tentative_count=len(self._tracks) - len(confirmed),
            associated_count=len(pairs),
            started_count=started,
            deleted_count=deleted,
            rejected_clusters_count=rejected,
            refused_births_count=refused,
            counters=self._counters,
            cluster_track_ids=tuple(cluster_track_ids),
        )

    def update_class(self, track_id: int, object_class: ObjectClass, score_ratio: float) -> bool:
        """Fold one camera detection into a track's class scores (the 3D–2D fusion stage).

        The scores move towards `object_class` by w = `class_update_ratio` × `score_ratio`:
        p ← (1 − w) p + w e_class. They never decay without detections (an object does not
        change its class). Tentative tracks may be updated too.

        Args:
            track_id: the track the detection was associated with.
            object_class: the detection's class.
            score_ratio: the detector's score, 0..1.

        Returns:
            True when applied; False (counted) when no such track is live (deleted since the
            tracks were published) or the score is not within 0..1.
        """
        track = self._tracks.get(track_id)
        if track is None or not (0.0 <= score_ratio <= 1.0):
            self._counters = replace(
                self._counters,
                rejected_class_updates_count=self._counters.rejected_class_updates_count + 1,
            )
            return False
        track.class_scores = blend_class_scores(
            track.class_scores,
            CLASS_ORDER.index(object_class),
            self._settings.class_update_ratio * score_ratio,
        )
        return True

    # --- internals -----------------------------------------------------------------------------

    def _rejected(self, stamp_s: float, status: UpdateStatus) -> TrackingResult:
        self._counters = replace(
            self._counters, rejected_stamps_count=self._counters.rejected_stamps_count + 1
        )
        return TrackingResult(stamp_s=stamp_s, status=status, counters=self._counters)

    def _start_track(self, stamp_s: float, cluster: Cluster) -> int:
        kalman = KalmanFilter(dim_x=_STATE_DIM, dim_z=_MEASUREMENT_DIM)
        kalman.x = np.concatenate([cluster.centroid_m, np.zeros(3)]).reshape(_STATE_DIM, 1)
        kalman.P = self._initial_covariance.copy()
        kalman.H = self._measurement_matrix
        kalman.R = self._measurement_covariance_m2
        confidence = self._settings.birth_confidence_ratio
        track = _Track(
            self._next_id,
            stamp_s,
            kalman,
            np.array(cluster.size_m, dtype=np.float64),
            confidence,
            confirmed=confidence >= self._settings.confirm_confidence_ratio,
        )
        self._tracks[track.track_id] = track
        self._next_id += 1
        return track.track_id

    @staticmethod
    def _state(track: _Track, stamp_s: float) -> TrackState:
        state = track.filter.x[:, 0]
        return TrackState(
            track_id=track.track_id,
            stamp_s=stamp_s,
            position_m=(float(state[0]), float(state[1]), float(state[2])),
            velocity_mps=(float(state[3]), float(state[4]), float(state[5])),
            covariance=track.filter.P,
            size_m=(float(track.size_m[0]), float(track.size_m[1]), float(track.size_m[2])),
            confidence_ratio=track.confidence,
            confirmed=track.confirmed,
            class_scores_ratio=tuple(float(s) for s in track.class_scores),
            object_class=best_class(track.class_scores),
            age_s=stamp_s - track.started_s,
            coast_s=stamp_s - track.last_hit_s,
            hits_count=track.hits,
        )
