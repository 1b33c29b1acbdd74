"""Recall and precision of the perception output against ground truth (paper §4.2, Table 1).

The paper labelled every agent's position from an aerial video and compared the labels with
the pipeline's detections at 2 Hz: a labelled position counts as *detected* if a detection lies
within 1 m of it with at most 0.5 s between the two timestamps. Results are binned by quadrant
of the robot's sensing space (front |φ| ≤ 45°, sides 45° < |φ| ≤ 135°, rear |φ| > 135°) and by
range (0-4 m, 4-8 m, 8 m+), up to 15 m.

Everything here is in the robot's `base` frame (x forward, y left, origin the robot centre,
φ = atan2(y, x)), and each position is compared at its own timestamp: a truth position and a
detection up to `match_time_s` apart are compared as they are, without moving either by the
robot's motion between the two stamps. A robot turning at ω rad/s shifts a point at range r by
about r·ω·Δt between two stamps Δt apart (0.5 rad/s over 0.5 s moves a point at 10 m by
2.5 m), so far points in a turn can miss; sample truth and detections close in time (a bench
report should) and keep the tolerance for labelled recordings, whose clocks differ.

Bins include their upper edge, as the paper's quadrants do: φ = 45° is *front*, φ = 135° is
*sides*, a range of exactly 4 m is *0-4*, exactly `max_range_m` is still counted. The range
filter only decides what is counted; a counted position may be matched by one beyond
`max_range_m` (a person at 14.9 m detected at 15.2 m is a hit).

`samples_from_report()` and `samples_from_recording()` parse the two input formats
(`docs/perception-evaluation.md`); they raise `ValueError` naming the file, line and field.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Quadrant names, in table order.
QUADRANTS: tuple[str, ...] = ("front", "sides", "rear")

#: File names of a recording directory's two series (one JSON object per line).
TRUTH_FILE = "perception_truth.jsonl"
DETECTIONS_FILE = "perception_detections.jsonl"


@dataclass(frozen=True, eq=False)
class Frame:
    """Positions at one instant in the robot's `base` frame.

    `t_s`: timestamp (s), any origin shared by both series (a report's are relative to the run
    start). `xy_m`: (N, 2) x forward / y left (m), N ≥ 0; stored as a read-only float64 copy.

    Raises:
        ValueError: `t_s` not finite, `xy_m` not (N, 2) or not finite.
    """

    t_s: float
    xy_m: FloatArray

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_s):
            raise ValueError(f"t_s must be finite, got {self.t_s}")
        xy = np.array(self.xy_m, dtype=np.float64)
        if xy.ndim == 1 and xy.size == 0:
            xy = xy.reshape(0, 2)  # `[]`, the JSON of a frame without positions
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy_m must be (N, 2), got shape {xy.shape}")
        if not np.isfinite(xy).all():
            raise ValueError("xy_m must be finite")
        xy.setflags(write=False)
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "xy_m", xy)


@dataclass(frozen=True, eq=False)
class PerceptionSamples:
    """The two series to compare: ground-truth positions and the pipeline's detections."""

    truth: tuple[Frame, ...]
    detections: tuple[Frame, ...]


@dataclass(frozen=True)
class EvaluationSettings:
    """How positions are matched and binned; the defaults are the paper's (§4.2, Table 1).

    Raises:
        ValueError: a value outside its range (each field says which), on construction.
    """

    #: A truth position and a detection match within this distance (m), inclusive; > 0.
    match_radius_m: float = 1.0
    #: ... and at most this far apart in time (s), inclusive; ≥ 0.
    match_time_s: float = 0.5
    #: Only positions at most this far from the robot centre (m) are counted; > 0.
    max_range_m: float = 15.0
    #: Inner edges of the range bins (m), strictly increasing, > 0: (4, 8) → 0-4, 4-8, 8+.
    range_edges_m: tuple[float, ...] = (4.0, 8.0)
    #: The front quadrant is |φ| ≤ this (deg); in (0, 180].
    front_half_angle_deg: float = 45.0
    #: The rear quadrant is |φ| > 180° − this (deg); in [0, 180 − front_half_angle_deg].
    rear_half_angle_deg: float = 45.0

    def __post_init__(self) -> None:
        problems = []
        if not (self.match_radius_m > 0 and math.isfinite(self.match_radius_m)):
            problems.append(f"match_radius_m {self.match_radius_m}: must be > 0")
        if not (self.match_time_s >= 0 and math.isfinite(self.match_time_s)):
            problems.append(f"match_time_s {self.match_time_s}: must be ≥ 0")
        if not (self.max_range_m > 0 and math.isfinite(self.max_range_m)):
            problems.append(f"max_range_m {self.max_range_m}: must be > 0")
        edges = tuple(float(edge) for edge in self.range_edges_m)
        if not all(math.isfinite(edge) and edge > 0 for edge in edges) or any(
            b <= a for a, b in itertools.pairwise(edges)
        ):
            problems.append(f"range_edges_m {edges}: must be positive and strictly increasing")
        if not 0 < self.front_half_angle_deg <= 180:
            problems.append(
                f"front_half_angle_deg {self.front_half_angle_deg}: must be in (0, 180]"
            )
        if not 0 <= self.rear_half_angle_deg <= 180 - self.front_half_angle_deg:
            problems.append(
                f"rear_half_angle_deg {self.rear_half_angle_deg}: must be in "
                f"[0, 180 - front_half_angle_deg] (the quadrants must not overlap)"
            )
        if problems:
            raise ValueError("; ".join(problems))
        object.__setattr__(self, "range_edges_m", edges)

    @property
    def range_labels(self) -> tuple[str, ...]:
        """Labels of the range bins: ("0-4", "4-8", "8+") for edges (4, 8)."""
        bounds = (0.0, *self.range_edges_m)
        labels = [f"{lo:g}-{hi:g}" for lo, hi in itertools.pairwise(bounds)]
        return (*labels, f"{bounds[-1]:g}+")


@dataclass(frozen=True)
class BinCounts:
    """The counts of one quadrant × range bin.

    `truth_count`: truth positions in the bin; `detected_count`: those matched by a detection;
    `detection_count`: detections in the bin (by their own position); `true_positive_count`:
    those matched by a truth position.
    """

    quadrant: str
    range_label: str
    truth_count: int
    detected_count: int
    detection_count: int
    true_positive_count: int

    @property
    def recall(self) -> float | None:
        """detected / truth, None for a bin without truth positions."""
        return self.detected_count / self.truth_count if self.truth_count else None

    @property
    def precision(self) -> float | None:
        """true positives / detections, None for a bin without detections."""
        return self.true_positive_count / self.detection_count if self.detection_count else None


@dataclass(frozen=True)
class PerceptionEvaluation:
    """Result of `evaluate_perception()`: per-bin counts, the settings and the frame counts."""

    settings: EvaluationSettings
    bins: tuple[BinCounts, ...]
    truth_frames: int
    detection_frames: int
    _index: dict[tuple[str, str], BinCounts] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "_index", {(item.quadrant, item.range_label): item for item in self.bins}
        )

    def bin(self, quadrant: str, range_label: str) -> BinCounts:
        """The bin `quadrant` ("front", "sides", "rear") × `range_label` ("0-4", …).

        Raises:
            KeyError: no such bin.
        """
        return self._index[(quadrant, range_label)]

    @property
    def total(self) -> BinCounts:
        """All bins summed (quadrant and range label "all")."""
        return BinCounts(
            "all",
            "all",
            sum(item.truth_count for item in self.bins),
            sum(item.detected_count for item in self.bins),
            sum(item.detection_count for item in self.bins),
            sum(item.true_positive_count for item in self.bins),
        )

    def as_report(self) -> dict[str, Any]:
        """The evaluation as JSON-ready data; ratios rounded to 4 decimals, None for empty bins."""
        labels = self.settings.range_labels

        def table(value: Any) -> dict[str, dict[str, Any]]:
            return {q: {r: value(self.bin(q, r)) for r in labels} for q in QUADRANTS}

        def rounded(ratio: float | None) -> float | None:
            return None if ratio is None else round(ratio, 4)

        return {
            "recall": table(lambda item: rounded(item.recall)),
            "precision": table(lambda item: rounded(item.precision)),
            "counts": {
                "truth": table(lambda item: item.truth_count),
                "detected": table(lambda item: item.detected_count),
                "detections": table(lambda item: item.detection_count),
                "true_positive": table(lambda item: item.true_positive_count),
            },
            "match_radius_m": self.settings.match_radius_m,
            "match_time_s": self.settings.match_time_s,
            "max_range_m": self.settings.max_range_m,
            "truth_frames": self.truth_frames,
            "detection_frames": self.detection_frames,
        }


def quadrant_and_range_bins(
    xy_m: FloatArray, settings: EvaluationSettings
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
    """Quadrant index (into `QUADRANTS`), range-bin index and in-range mask of (N, 2) points.

    Bins include their upper edge (φ = 45° is front, 135° sides, 4 m is 0-4).
    """
    angle_deg = np.abs(np.degrees(np.arctan2(xy_m[:, 1], xy_m[:, 0])))
    quadrant = np.where(
        angle_deg <= settings.front_half_angle_deg,
        0,
        np.where(angle_deg <= 180.0 - settings.rear_half_angle_deg, 1, 2),
    ).astype(np.intp)
    range_m = np.hypot(xy_m[:, 0], xy_m[:, 1])
    range_bin = np.searchsorted(np.asarray(settings.range_edges_m), range_m, side="left")
    return quadrant, range_bin.astype(np.intp), range_m <= settings.max_range_m


class _SortedSeries:
    """A series sorted by time with its points concatenated, so a time window is one slice."""

    def __init__(self, frames: Sequence[Frame]) -> None:
        ordered = sorted(frames, key=lambda frame: frame.t_s)
        self.t_s = np.array([frame.t_s for frame in ordered], dtype=np.float64)
        sizes = [frame.xy_m.shape[0] for frame in ordered]
        self.offsets = np.concatenate(([0], np.cumsum(sizes, dtype=np.intp)))
        self.xy_m = (
            np.concatenate([frame.xy_m for frame in ordered])
            if ordered
            else np.empty((0, 2), dtype=np.float64)
        )

    def window(self, t_s: float, half_width_s: float) -> FloatArray:
        """All points of the frames with |t − t_s| ≤ half_width_s."""
        first = int(np.searchsorted(self.t_s, t_s - half_width_s, side="left"))
        end = int(np.searchsorted(self.t_s, t_s + half_width_s, side="right"))
        return self.xy_m[self.offsets[first] : self.offsets[end]]

    def matched(self, other: _SortedSeries, settings: EvaluationSettings) -> npt.NDArray[np.bool_]:
        """For each of this series' points: is one of `other`'s within radius and time?"""
        matched = np.zeros(self.xy_m.shape[0], dtype=np.bool_)
        radius_sq = settings.match_radius_m**2
        for index, t_s in enumerate(self.t_s):
            start, stop = self.offsets[index], self.offsets[index + 1]
            if start == stop:
                continue
            candidates = other.window(float(t_s), settings.match_time_s)
            if candidates.shape[0] == 0:
                continue
            # Brute force: a frame has tens of positions and a window a few frames, so the
            # (N, M) distance matrix is small; a tree would cost more to build than it saves.
            points = self.xy_m[start:stop]
            dx = points[:, 0, None] - candidates[None, :, 0]
            dy = points[:, 1, None] - candidates[None, :, 1]
            matched[start:stop] = (dx * dx + dy * dy <= radius_sq).any(axis=1)
        return matched


def _count_bins(
    xy_m: FloatArray, matched: npt.NDArray[np.bool_], settings: EvaluationSettings
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(quadrants × range bins) counts of the in-range points and of the matched ones."""
    shape = (len(QUADRANTS), len(settings.range_edges_m) + 1)
    quadrant, range_bin, in_range = quadrant_and_range_bins(xy_m, settings)
    flat = np.ravel_multi_index((quadrant[in_range], range_bin[in_range]), shape)
    size = shape[0] * shape[1]
    counted = np.bincount(flat, minlength=size).reshape(shape)
    hits = np.bincount(flat[matched[in_range]], minlength=size).reshape(shape)
    return counted.astype(np.int64), hits.astype(np.int64)


def evaluate_perception(
    truth: Sequence[Frame],
    detections: Sequence[Frame],
    settings: EvaluationSettings | None = None,
) -> PerceptionEvaluation:
    """Recall and precision by quadrant and range of `detections` against `truth`.

    A truth position is *detected* if some detection of a frame at most `match_time_s` away
    lies within `match_radius_m` of it; a detection is a *true positive* if some truth position
    of a frame at most `match_time_s` away lies within `match_radius_m` of it. Recall bins by
    the truth position, precision by the detection's own position; only positions within
    `max_range_m` are counted. Both series are in `base`, compared at their own times (see the
    module docstring). Frames may come in any order.

    Cost: O(frames × window frames × positions²) with numpy per frame; a 120 s run (240 truth
    frames × 40 agents, 600 detection frames × 40 tracks) takes a few tens of milliseconds.
    """
    settings = settings if settings is not None else EvaluationSettings()
    truth_series = _SortedSeries(truth)
    detection_series = _SortedSeries(detections)
    truth_counts, detected = _count_bins(
        truth_series.xy_m, truth_series.matched(detection_series, settings), settings
    )
    detection_counts, true_positive = _count_bins(
        detection_series.xy_m, detection_series.matched(truth_series, settings), settings
    )
    bins = tuple(
        BinCounts(
            quadrant,
            label,
            int(truth_counts[q, r]),
            int(detected[q, r]),
            int(detection_counts[q, r]),
            int(true_positive[q, r]),
        )
        for q, quadrant in enumerate(QUADRANTS)
        for r, label in enumerate(settings.range_labels)
    )
    return PerceptionEvaluation(settings, bins, len(truth), len(detections))


def format_table(evaluation: PerceptionEvaluation) -> str:
    """A markdown table like the paper's Table 1, each cell "ratio (hits/count)", "—" if empty."""
    labels = evaluation.settings.range_labels
    header = ["quadrant"]
    header += [f"recall {label} m" for label in labels]
    header += [f"precision {label} m" for label in labels]

    def cell(ratio: float | None, hits: int, count: int) -> str:
        return "—" if ratio is None else f"{ratio:.3f} ({hits}/{count})"

    rows = [header, ["---"] * len(header)]
    for quadrant in QUADRANTS:
        items = [evaluation.bin(quadrant, label) for label in labels]
        rows.append(
            [
                quadrant,
                *(cell(item.recall, item.detected_count, item.truth_count) for item in items),
                *(
                    cell(item.precision, item.true_positive_count, item.detection_count)
                    for item in items
                ),
            ]
        )
    lines = ["| " + " | ".join(row) + " |" for row in rows]
    total = evaluation.total
    settings = evaluation.settings
    lines += [
        "",
        f"all bins: recall {cell(total.recall, total.detected_count, total.truth_count)}, "
        f"precision {cell(total.precision, total.true_positive_count, total.detection_count)}",
        f"{evaluation.truth_frames} truth frames, {evaluation.detection_frames} detection frames; "
        f"match within {settings.match_radius_m:g} m and {settings.match_time_s:g} s; "
        f"positions up to {settings.max_range_m:g} m",
    ]
    return "\n".join(lines)


# --- Parsing ------------------------------------------------------------------------------------


def _show(value: object) -> str:
    """A short rendering of a bad value for an error message."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: object, where: str) -> float:
    """A finite JSON number (bool excluded) as float; ValueError naming `where` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: expected a number, got {_show(value)}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond float's range
        number = math.inf
    if not math.isfinite(number):
        raise ValueError(f"{where}: not a finite number ({_show(value)})")
    return number


def _positions(value: object, where: str) -> FloatArray:
    """A JSON list of [x, y] pairs as an (N, 2) array; ValueError naming the element otherwise."""
    if not isinstance(value, list | tuple):
        raise ValueError(f"{where}: expected a list of [x, y], got {_show(value)}")
    if not value:
        return np.empty((0, 2), dtype=np.float64)
    # Fast path for a 4 h run's ~70 000 frames: numpy converts well-formed numbers in one go.
    # It would take a bool among numbers as 0/1, hence the type check (a few µs a frame).
    try:
        fast = np.array(value)
    except ValueError:  # ragged
        fast = None
    if (
        fast is not None
        and fast.dtype.kind in "fi"
        and fast.ndim == 2
        and fast.shape[1] == 2
        and np.isfinite(fast).all()
        and bool not in {type(number) for pair in value for number in pair}
    ):
        return fast.astype(np.float64)
    # The slow path finds the first bad element and names it.
    xy = np.empty((len(value), 2), dtype=np.float64)
    for index, pair in enumerate(value):
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            raise ValueError(f"{where}[{index}]: expected [x, y], got {_show(pair)}")
        xy[index, 0] = _number(pair[0], f"{where}[{index}][0]")
        xy[index, 1] = _number(pair[1], f"{where}[{index}][1]")
    return xy


def _report_series(value: object, where: str) -> tuple[Frame, ...]:
    """A report's series `[[t_s, [[x, y], ...]], ...]` as frames."""
    if not isinstance(value, list | tuple):
        raise ValueError(f"{where}: expected a list of [t_s, [[x, y], ...]], got {_show(value)}")
    frames = []
    for index, item in enumerate(value):
        if not isinstance(item, list | tuple) or len(item) != 2:
            raise ValueError(f"{where}[{index}]: expected [t_s, [[x, y], ...]], got {_show(item)}")
        t_s = _number(item[0], f"{where}[{index}][0] (t_s)")
        frames.append(Frame(t_s, _positions(item[1], f"{where}[{index}][1] (xy)")))
    return tuple(frames)


def samples_from_mapping(samples: object, source: str = "samples") -> PerceptionSamples:
    """The series of a `{"truth": [[t_s, [[x, y], ...]], ...], "detections": [...]}` object.

    Raises:
        ValueError: a key is missing or a value has the wrong shape or is not finite; the
            message starts with `source` and names the field (`truth[3][1] (xy)[0][1]`).
    """
    if not isinstance(samples, Mapping):
        raise ValueError(f"{source}: expected an object with truth and detections")
    series = []
    for key in ("truth", "detections"):
        if key not in samples:
            raise ValueError(f"{source}.{key}: missing")
        series.append(_report_series(samples[key], f"{source}.{key}"))
    return PerceptionSamples(series[0], series[1])


def evaluate_report_samples(
    samples: object, settings: EvaluationSettings | None = None
) -> dict[str, Any]:
    """`evaluate_perception(...).as_report()` of a report's `perception.samples` object.

    Raises:
        ValueError: as `samples_from_mapping()`.
    """
    parsed = samples_from_mapping(samples, "perception.samples")
    return evaluate_perception(parsed.truth, parsed.detections, settings).as_report()


def samples_from_report(report: Mapping[str, Any], source: str = "report") -> PerceptionSamples:
    """The series of a bench report: `report["perception"]["samples"]`.

    Shape: `{"truth": [[t_s, [[x, y], ...]], ...], "detections": [...]}`, t_s relative to the
    run start, x/y in `base` (m). `source` (the file name) prefixes error messages.

    Raises:
        ValueError: a key is missing or a value has the wrong shape or is not finite; the
            message names `source` and the field
            (`report.json: perception.samples.truth[3][1] (xy)[0][1]: not a finite number`).
    """
    if not isinstance(report, Mapping):
        raise ValueError(f"{source}: expected a JSON object at the top level")
    perception = report.get("perception")
    if not isinstance(perception, Mapping):
        raise ValueError(f"{source}: perception: missing (no perception section)")
    if "samples" not in perception:
        raise ValueError(
            f"{source}: perception.samples: missing (a report without the evaluation's series)"
        )
    return samples_from_mapping(perception["samples"], f"{source}: perception.samples")


def _jsonl_series(path: Path) -> tuple[Frame, ...]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as error:
        raise ValueError(f"{path}: missing") from error
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise ValueError(f"{path}: cannot be read ({reason})") from error
    frames = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path}:{number}"
        try:
            item = json.loads(line)
        except json.JSONDecodeError as error:
            raise ValueError(f"{where}: not JSON ({error.msg})") from error
        if not isinstance(item, dict):
            raise ValueError(f"{where}: expected an object with t_s and xy_m")
        for key in ("t_s", "xy_m"):
            if key not in item:
                raise ValueError(f"{where}: {key}: missing")
        frames.append(
            Frame(_number(item["t_s"], f"{where}: t_s"), _positions(item["xy_m"], f"{where}: xy_m"))
        )
    return tuple(frames)


def samples_from_recording(directory: str | Path) -> PerceptionSamples:
    """The series of a recording directory: `perception_truth.jsonl` and
    `perception_detections.jsonl`, one `{"t_s": float, "xy_m": [[x, y], ...]}` per line.

    Blank lines are skipped.

    Raises:
        ValueError: a file is missing or unreadable, a line is not JSON, a key is missing or
            a value has the wrong shape or is not finite; the message names the file, the line
            and the field (`DIR/perception_truth.jsonl:12: xy_m[0][1]: ...`).
    """
    root = Path(directory)
    return PerceptionSamples(
        _jsonl_series(root / TRUTH_FILE), _jsonl_series(root / DETECTIONS_FILE)
    )


def frames_to_jsonl(frames: Iterable[Frame]) -> str:
    """The text of a recording's series file: one `{"t_s", "xy_m"}` object per frame and line
    (what `samples_from_recording()` reads)."""
    return "".join(
        json.dumps({"t_s": frame.t_s, "xy_m": frame.xy_m.tolist()}) + "\n" for frame in frames
    )
