"""The perception evaluation (paper §4.2, Table 1): matching, binning, the report, parsing, CLI.

Every expected number here is worked out by hand from the matching rule: a truth position is
detected if a detection lies within 1 m with at most 0.5 s between the stamps (both inclusive).
Bins include their upper edge: φ = 45° is front, φ = 135° sides, range 4 m is 0-4.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perception.evaluation import (
    EvaluationSettings,
    Frame,
    PerceptionEvaluation,
    evaluate_perception,
    evaluate_report_samples,
    format_table,
    frames_to_jsonl,
    quadrant_and_range_bins,
    samples_from_recording,
    samples_from_report,
)
from swagbot_hw.cli import main


def frame(t_s: float, *points: tuple[float, float]) -> Frame:
    return Frame(t_s, np.array(points, dtype=np.float64).reshape(-1, 2))


def one_truth_one_detection(
    truth_xy: tuple[float, float], detection_xy: tuple[float, float], dt_s: float
) -> PerceptionEvaluation:
    return evaluate_perception([frame(10.0, truth_xy)], [frame(10.0 + dt_s, detection_xy)])


# --- Matching ----------------------------------------------------------------------------------


def test_a_detection_0_9_m_away_0_4_s_later_counts() -> None:
    evaluation = one_truth_one_detection((2.0, 0.0), (2.0, 0.9), 0.4)
    item = evaluation.bin("front", "0-4")
    assert (item.truth_count, item.detected_count) == (1, 1)
    assert (item.detection_count, item.true_positive_count) == (1, 1)
    assert item.recall == 1.0 and item.precision == 1.0


def test_a_detection_earlier_counts_too() -> None:
    assert one_truth_one_detection((2.0, 0.0), (2.0, 0.9), -0.4).bin("front", "0-4").recall == 1.0


@pytest.mark.parametrize(
    ("detection_xy", "dt_s"),
    [((2.0, 1.1), 0.0), ((2.0, 0.9), 0.6), ((2.0, 0.9), -0.6)],
    ids=["1.1 m away", "0.6 s later", "0.6 s earlier"],
)
def test_too_far_in_space_or_time_does_not_count(
    detection_xy: tuple[float, float], dt_s: float
) -> None:
    item = one_truth_one_detection((2.0, 0.0), detection_xy, dt_s).bin("front", "0-4")
    assert (item.truth_count, item.detected_count) == (1, 0)
    assert item.recall == 0.0
    assert (item.detection_count, item.true_positive_count) == (1, 0)
    assert item.precision == 0.0


def test_the_limits_themselves_count() -> None:
    # 1 m exactly and 0.5 s exactly (both exact in binary floating point).
    item = one_truth_one_detection((2.0, 0.0), (2.0, 1.0), 0.5).bin("front", "0-4")
    assert item.recall == 1.0 and item.precision == 1.0


def test_the_settings_change_the_limits() -> None:
    truth, detections = [frame(10.0, (2.0, 0.0))], [frame(10.4, (2.0, 0.9))]
    tight = EvaluationSettings(match_radius_m=0.5)
    assert evaluate_perception(truth, detections, tight).bin("front", "0-4").recall == 0.0
    quick = EvaluationSettings(match_time_s=0.2)
    assert evaluate_perception(truth, detections, quick).bin("front", "0-4").recall == 0.0


def test_any_detection_frame_in_the_window_matches_and_each_position_counts_once() -> None:
    # The detection frame at the truth's own time has nothing near; the one 0.3 s later does,
    # twice; the one 0.7 s later is outside the window.
    truth = [frame(5.0, (6.0, 0.0))]
    detections = [
        frame(5.0, (-6.0, 0.0)),
        frame(5.3, (6.2, 0.0), (5.8, 0.1)),
        frame(5.7, (6.0, 0.0)),
    ]
    evaluation = evaluate_perception(truth, detections)
    front = evaluation.bin("front", "4-8")
    assert (front.truth_count, front.detected_count) == (1, 1)
    assert (front.detection_count, front.true_positive_count) == (3, 2)
    rear = evaluation.bin("rear", "4-8")
    assert (rear.detection_count, rear.true_positive_count) == (1, 0)


def test_precision_with_a_false_positive() -> None:
    # Two agents in front; the pipeline finds one and also reports a ghost in the rear.
    truth = [frame(0.0, (5.0, 0.0), (2.0, 0.5))]
    detections = [frame(0.1, (5.3, 0.2), (-6.0, 1.0))]
    evaluation = evaluate_perception(truth, detections)
    assert evaluation.bin("front", "4-8").precision == 1.0
    assert evaluation.bin("rear", "4-8").precision == 0.0
    assert evaluation.bin("front", "4-8").recall == 1.0
    assert evaluation.bin("front", "0-4").recall == 0.0
    assert evaluation.bin("front", "0-4").precision is None  # no detection there
    total = evaluation.total
    assert (total.truth_count, total.detected_count) == (2, 1)
    assert (total.detection_count, total.true_positive_count) == (2, 1)


def test_frame_order_and_empty_frames_do_not_matter() -> None:
    truth = [frame(1.0, (3.0, 0.0)), frame(0.0), frame(2.0, (0.0, 3.0))]
    detections = [frame(2.2, (0.0, 3.5)), frame(1.0), frame(0.8, (3.0, 0.5))]
    shuffled = evaluate_perception(truth[::-1], detections[::-1]).as_report()
    assert evaluate_perception(truth, detections).as_report() == shuffled
    assert shuffled["recall"]["front"]["0-4"] == 1.0
    assert shuffled["recall"]["sides"]["0-4"] == 1.0
    assert (shuffled["truth_frames"], shuffled["detection_frames"]) == (3, 3)


def test_no_series_at_all_gives_none_everywhere() -> None:
    report = evaluate_perception([], []).as_report()
    for kind in ("recall", "precision"):
        assert all(value is None for row in report[kind].values() for value in row.values())
    assert (report["truth_frames"], report["detection_frames"]) == (0, 0)


# --- Binning -----------------------------------------------------------------------------------


def test_quadrant_and_range_boundaries() -> None:
    points = np.array(
        [
            [4.0, 0.0],  # φ 0°, 4 m exactly: front 0-4 (bins include their upper edge)
            [3.0, 3.0],  # φ 45° exactly: front; 4.24 m: 4-8
            [1.0, 1.00001],  # just over 45°: sides
            [-1.0, 1.0],  # φ 135° exactly: sides
            [-1.0, 0.99999],  # just over 135°: rear
            [-4.0, -0.0],  # φ -180°: rear
            [0.0, -8.0],  # φ -90°, 8 m exactly: sides 4-8
            [0.0, 8.001],  # just over 8 m: 8+
            [0.0, 0.0],  # the robot centre: front 0-4
        ]
    )
    quadrant, range_bin, in_range = quadrant_and_range_bins(points, EvaluationSettings())
    assert quadrant.tolist() == [0, 0, 1, 1, 2, 2, 1, 1, 0]
    assert range_bin.tolist() == [0, 1, 0, 0, 0, 0, 1, 2, 0]
    assert in_range.all()


def test_the_binning_reaches_the_counts() -> None:
    truth = [frame(0.0, (4.0, 0.0), (3.0, 3.0), (-1.0, 1.0), (-4.0, 0.0), (0.0, -9.0))]
    counts = evaluate_perception(truth, []).as_report()["counts"]["truth"]
    assert counts == {
        "front": {"0-4": 1, "4-8": 1, "8+": 0},
        "sides": {"0-4": 1, "4-8": 0, "8+": 1},
        "rear": {"0-4": 1, "4-8": 0, "8+": 0},
    }


def test_max_range_filters_what_is_counted_not_what_matches() -> None:
    # 15 m exactly is counted, 16.5 m is not; a detection at 15.5 m beyond the limit still
    # detects the person at 14.8 m but is not itself counted for precision.
    truth = [frame(0.0, (15.0, 0.0), (16.5, 0.0), (0.0, 14.8))]
    detections = [frame(0.0, (15.0, 0.0), (0.0, 15.5))]
    evaluation = evaluate_perception(truth, detections)
    assert evaluation.bin("front", "8+").truth_count == 1
    assert evaluation.bin("front", "8+").detected_count == 1
    assert evaluation.bin("sides", "8+").truth_count == 1
    assert evaluation.bin("sides", "8+").detected_count == 1
    assert evaluation.bin("sides", "8+").detection_count == 0
    assert evaluation.total.truth_count == 2
    assert evaluation.total.detection_count == 1
    near = evaluate_perception(truth, detections, EvaluationSettings(max_range_m=20.0))
    assert near.total.truth_count == 3 and near.total.detection_count == 2


def test_range_labels_come_from_the_edges() -> None:
    assert EvaluationSettings().range_labels == ("0-4", "4-8", "8+")
    assert EvaluationSettings(range_edges_m=(2.5, 5, 10)).range_labels == (
        "0-2.5",
        "2.5-5",
        "5-10",
        "10+",
    )


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("match_radius_m", 0.0),
        ("match_radius_m", math.nan),
        ("match_time_s", -0.1),
        ("max_range_m", 0.0),
        ("range_edges_m", (8.0, 4.0)),
        ("range_edges_m", (0.0, 4.0)),
        ("front_half_angle_deg", 0.0),
        ("rear_half_angle_deg", 140.0),
    ],
)
def test_invalid_settings_are_refused_by_name(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        EvaluationSettings(**{field: value})


def test_frame_refuses_bad_positions() -> None:
    with pytest.raises(ValueError, match="xy_m"):
        Frame(0.0, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="xy_m"):
        Frame(0.0, np.array([[0.0, math.inf]]))
    with pytest.raises(ValueError, match="t_s"):
        Frame(math.nan, np.zeros((0, 2)))
    assert Frame(1.0, np.array([])).xy_m.shape == (0, 2)


# --- The report and the table ------------------------------------------------------------------


def test_report_shape_and_rounding() -> None:
    # Three people in front at 2 m, one detected: recall 1/3 → 0.3333.
    truth = [frame(0.0, (2.0, 0.0), (2.0, 1.5), (2.0, -1.5))]
    detections = [frame(0.0, (2.0, 0.1))]
    report = evaluate_perception(truth, detections).as_report()
    assert list(report) == [
        "recall",
        "precision",
        "counts",
        "match_radius_m",
        "match_time_s",
        "max_range_m",
        "truth_frames",
        "detection_frames",
    ]
    assert list(report["counts"]) == ["truth", "detected", "detections", "true_positive"]
    for table in (report["recall"], report["precision"], *report["counts"].values()):
        assert list(table) == ["front", "sides", "rear"]
        assert all(list(row) == ["0-4", "4-8", "8+"] for row in table.values())
    assert report["recall"]["front"]["0-4"] == 0.3333
    assert report["precision"]["front"]["0-4"] == 1.0
    assert report["recall"]["sides"]["0-4"] is None
    assert report["counts"]["truth"]["front"]["0-4"] == 3
    assert report["counts"]["detected"]["front"]["0-4"] == 1
    assert (report["match_radius_m"], report["match_time_s"], report["max_range_m"]) == (
        1.0,
        0.5,
        15.0,
    )
    assert (report["truth_frames"], report["detection_frames"]) == (1, 1)
    json.dumps(report, allow_nan=False)


def test_table_has_the_papers_layout() -> None:
    truth = [frame(0.0, (2.0, 0.0), (2.0, 1.5), (2.0, -1.5))]
    table = format_table(evaluate_perception(truth, [frame(0.0, (2.0, 0.1))]))
    lines = table.splitlines()
    assert lines[0] == (
        "| quadrant | recall 0-4 m | recall 4-8 m | recall 8+ m "
        "| precision 0-4 m | precision 4-8 m | precision 8+ m |"
    )
    assert lines[2] == "| front | 0.333 (1/3) | — | — | 1.000 (1/1) | — | — |"
    assert lines[3].startswith("| sides | — |") and lines[4].startswith("| rear | — |")
    assert "1 truth frames, 1 detection frames" in table


def test_a_120_s_run_evaluates_well_under_a_second() -> None:
    truth, detections = synthetic_run(duration_s=120.0, agents=40)
    assert (len(truth), len(detections)) == (240, 600)
    start_s = time.perf_counter()
    evaluation = evaluate_perception(truth, detections)
    elapsed_s = time.perf_counter() - start_s
    assert elapsed_s < 1.0, f"{elapsed_s:.3f} s"
    # Detections are the truth with 0.2 m noise and 20 % dropped: recall ≈ 0.8 or better
    # (the window holds several detection frames), precision ≈ 1.
    total = evaluation.total
    assert total.recall is not None and total.recall > 0.9
    assert total.precision is not None and total.precision > 0.99


def synthetic_run(duration_s: float, agents: int) -> tuple[list[Frame], list[Frame]]:
    """Agents walking at ~1 m/s around the robot; truth at 2 Hz, noisy detections at 5 Hz."""
    rng = np.random.default_rng(0)
    start_m = rng.uniform(-15.0, 15.0, (agents, 2))
    velocity_mps = rng.normal(0.0, 1.0, (agents, 2))
    truth = [Frame(t, start_m + velocity_mps * t) for t in np.arange(0.0, duration_s, 0.5)]
    detections = []
    for t in np.arange(0.0, duration_s, 0.2):
        seen = rng.random(agents) < 0.8
        noisy = start_m + velocity_mps * t + rng.normal(0.0, 0.2, (agents, 2))
        detections.append(Frame(t, noisy[seen]))
    return truth, detections


# --- Parsing -----------------------------------------------------------------------------------


def report_with(samples: Any) -> dict[str, Any]:
    return {"scenario": "crowd", "perception": {"rotations": 10, "samples": samples}}


GOOD_SAMPLES = {
    "truth": [[0.0, [[2.0, 0.0], [-6.0, 1.0]]], [0.5, []]],
    "detections": [[0.1, [[2.2, 0.1]]], [0.3, [[9.0, 9.0]]]],
}


def test_samples_from_report() -> None:
    samples = samples_from_report(report_with(GOOD_SAMPLES))
    assert [f.t_s for f in samples.truth] == [0.0, 0.5]
    assert samples.truth[0].xy_m.tolist() == [[2.0, 0.0], [-6.0, 1.0]]
    assert samples.truth[1].xy_m.shape == (0, 2)
    assert len(samples.detections) == 2
    report = evaluate_report_samples(GOOD_SAMPLES)
    assert report["recall"]["front"]["0-4"] == 1.0
    assert report["recall"]["rear"]["4-8"] == 0.0
    assert report["precision"]["front"]["8+"] == 0.0


@pytest.mark.parametrize(
    ("report", "field"),
    [
        ({"scenario": "crowd"}, "perception: missing"),
        ({"perception": {"rotations": 3}}, "perception.samples: missing"),
        (report_with({"truth": []}), "perception.samples.detections: missing"),
        (report_with({"truth": {}, "detections": []}), "perception.samples.truth: expected"),
        (report_with({"truth": [[0.0]], "detections": []}), r"perception.samples.truth\[0\]: "),
        (
            report_with({"truth": [["now", []]], "detections": []}),
            r"perception.samples.truth\[0\]\[0\] \(t_s\): expected a number",
        ),
        (
            report_with({"truth": [], "detections": [[1.0, [[1.0, "a"]]]]}),
            r"perception.samples.detections\[0\]\[1\] \(xy\)\[0\]\[1\]: expected a number",
        ),
        (
            report_with({"truth": [[0.0, [[1.0, math.nan]]]], "detections": []}),
            r"perception.samples.truth\[0\]\[1\] \(xy\)\[0\]\[1\]: not a finite number",
        ),
        (
            report_with({"truth": [[0.0, [[1.0, 2.0, 3.0]]]], "detections": []}),
            r"perception.samples.truth\[0\]\[1\] \(xy\)\[0\]: expected \[x, y\]",
        ),
        (
            report_with({"truth": [[0.0, [[1.0, True]]]], "detections": []}),
            r"perception.samples.truth\[0\]\[1\] \(xy\)\[0\]\[1\]: expected a number",
        ),
        (
            report_with({"truth": [[0.0, [[1.0, 10**400]]]], "detections": []}),
            r"perception.samples.truth\[0\]\[1\] \(xy\)\[0\]\[1\]: not a finite number",
        ),
    ],
)
def test_bad_reports_name_the_field(report: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=f"^run.json: {field}"):
        samples_from_report(report, source="run.json")


def write_recording(directory: Path, truth: str, detections: str) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "perception_truth.jsonl").write_text(truth, encoding="utf-8")
    (directory / "perception_detections.jsonl").write_text(detections, encoding="utf-8")
    return directory


def test_samples_from_recording_reads_what_frames_to_jsonl_writes(tmp_path: Path) -> None:
    truth = [frame(0.0, (2.0, 0.0)), frame(0.5), frame(1.0, (-6.0, 1.0), (0.0, 3.0))]
    detections = [frame(0.2, (2.1, 0.0))]
    directory = write_recording(
        tmp_path / "rec", frames_to_jsonl(truth) + "\n", frames_to_jsonl(detections)
    )
    samples = samples_from_recording(directory)
    assert [f.t_s for f in samples.truth] == [0.0, 0.5, 1.0]
    assert samples.truth[2].xy_m.tolist() == [[-6.0, 1.0], [0.0, 3.0]]
    assert samples.detections[0].xy_m.tolist() == [[2.1, 0.0]]


@pytest.mark.parametrize(
    ("truth_text", "message"),
    [
        ('{"t_s": 0.0, "xy_m": []}\n{"t_s": 0.5, "xy_m": [[1, 2]\n', r"truth.jsonl:2: not JSON"),
        ('{"t_s": 0.0}\n', r"truth.jsonl:1: xy_m: missing"),
        ('{"xy_m": []}\n', r"truth.jsonl:1: t_s: missing"),
        ("[0.0, []]\n", r"truth.jsonl:1: expected an object"),
        ('{"t_s": 0.0, "xy_m": [[1, NaN]]}\n', r"truth.jsonl:1: xy_m\[0\]\[1\]: not a finite"),
        ('{"t_s": Infinity, "xy_m": []}\n', r"truth.jsonl:1: t_s: not a finite"),
        ('\n{"t_s": 0.0, "xy_m": [1, 2]}\n', r"truth.jsonl:2: xy_m\[0\]: expected \[x, y\]"),
    ],
)
def test_bad_recordings_name_the_file_line_and_field(
    tmp_path: Path, truth_text: str, message: str
) -> None:
    directory = write_recording(tmp_path / "rec", truth_text, "")
    with pytest.raises(ValueError, match=message) as caught:
        samples_from_recording(directory)
    assert str(directory / "perception_truth.jsonl") in str(caught.value)


def test_a_missing_recording_file_is_named(tmp_path: Path) -> None:
    (tmp_path / "perception_truth.jsonl").write_text("", encoding="utf-8")
    with pytest.raises(ValueError, match=r"perception_detections.jsonl: missing"):
        samples_from_recording(tmp_path)


# --- The command -------------------------------------------------------------------------------


def write_report(path: Path, samples: Any = GOOD_SAMPLES) -> Path:
    path.write_text(json.dumps(report_with(samples)), encoding="utf-8")
    return path


def test_cli_prints_the_table_of_a_report(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = write_report(tmp_path / "report.json")
    assert main(["eval", "perception", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| quadrant | recall 0-4 m |")
    assert "| front | 1.000 (1/1) | — | — | 1.000 (1/1) | — | 0.000 (0/1) |" in out
    assert "| rear | — | 0.000 (0/1) | — |" in out


def test_cli_json_and_options(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = write_report(tmp_path / "report.json")
    assert main(["eval", "perception", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == evaluate_report_samples(GOOD_SAMPLES)
    # The detection 0.22 m from the truth at 0.1 s: out of a 0.2 m radius, and of a 0.05 s
    # window; the max range drops the truth at 6.08 m.
    args = ["eval", "perception", str(path), "--json", "--radius", "0.2"]
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["recall"]["front"]["0-4"] == 0.0
    assert main(["eval", "perception", str(path), "--json", "--time", "0.05"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["recall"]["front"]["0-4"] == 0.0 and report["match_time_s"] == 0.05
    assert main(["eval", "perception", str(path), "--json", "--max-range", "6"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["counts"]["truth"]["rear"]["4-8"] == 0 and report["max_range_m"] == 6.0


def test_cli_on_a_recording_directory(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    directory = write_recording(
        tmp_path / "rec",
        frames_to_jsonl([frame(1.0, (0.0, 5.0))]),
        frames_to_jsonl([frame(1.3, (0.0, 5.6))]),
    )
    assert main(["eval", "perception", str(directory), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["recall"]["sides"]["4-8"] == 1.0
    assert report["precision"]["sides"]["4-8"] == 1.0
    assert (report["truth_frames"], report["detection_frames"]) == (1, 1)


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (None, "no such file or directory"),
        ("{not json", "not JSON"),
        ("[1, 2]", "expected a JSON object"),
        (json.dumps({"perception": {}}), "perception.samples: missing"),
        (
            json.dumps(report_with({"truth": [[0.0, [[1.0]]]], "detections": []})),
            "perception.samples.truth[0][1] (xy)[0]: expected [x, y]",
        ),
    ],
)
def test_cli_bad_report_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, content: str | None, problem: str
) -> None:
    path = tmp_path / "report.json"
    if content is not None:
        path.write_text(content, encoding="utf-8")
    assert main(["eval", "perception", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"swagbot eval: {path}: ")
    assert problem in lines[0]


def test_cli_bad_recording_and_bad_options_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    directory = write_recording(tmp_path / "rec", '{"t_s": 0.0}\n', "")
    assert main(["eval", "perception", str(directory)]) == 2
    err = capsys.readouterr().err
    assert "perception_truth.jsonl:1: xy_m: missing" in err and len(err.splitlines()) == 1
    path = write_report(tmp_path / "report.json")
    for option, value in (("--radius", "0"), ("--time", "-1"), ("--max-range", "nan")):
        assert main(["eval", "perception", str(path), option, value]) == 2
        assert capsys.readouterr().err.startswith(f"swagbot eval: {option} ")


def test_cli_help(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "perception", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: swagbot eval perception")
    assert "--max-range" in out
