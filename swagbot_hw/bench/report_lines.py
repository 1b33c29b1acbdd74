"""The terminal lines that say how a driving run went, shared by `swagbot bench` and
`swagbot sim run` (both write the same report sections)."""

from __future__ import annotations

from typing import Any


def outcome_lines(report: dict[str, Any]) -> list[str]:
    """Tracking, mission, the paper's metrics and the fail-safe, where the report has them."""
    lines = []
    tracking = report.get("tracking", {})
    cross = tracking.get("cross_track_m", {})
    if cross.get("rms") is not None:
        speed = tracking.get("speed_error_mps", {}).get("rms")
        lines.append(
            f"  tracking ({tracking.get('tracker', '?')}): cross-track RMS {cross['rms']:.3f} m, "
            f"max {cross['max']:.3f} m; speed error RMS {speed or 0.0:.3f} m/s; "
            f"{tracking['progress_m']:.1f} of {tracking['path_length_m']:.1f} m"
        )
    mission = report.get("mission")
    if mission:
        lines.append(
            f"  mission: {mission['reached']} of {mission['waypoints']} waypoints, "
            f"{mission['distance_m']:.1f} m driven, {mission['energy_j'] / 1e3:.1f} kJ, "
            f"collisions {report.get('collisions', 0)}"
        )
    metrics = report.get("metrics") or {}
    if metrics.get("windows"):
        lines.append(
            "  metrics (medians of 1 s windows): velocity to goal "
            f"{_figure(metrics['velocity_to_goal_mps'], '.2f')} m/s, "
            f"{_figure(metrics['j_per_m_to_goal'], '.0f')} J/m to goal, path deviation "
            f"{_figure(metrics['path_deviation_m'], '.2f')} m, closest agent "
            f"{_figure(metrics['min_agent_distance_m'], '.2f')} m"
        )
    failsafe = report.get("safety", {}).get("failsafe")
    if failsafe is not None:
        stopped = report["safety"].get("stopped_in_auto_s")
        lines.append(
            f"  fail-safe: {failsafe['trips']} trips over {failsafe['packets']} LiDAR packets"
            + (f", stopped {stopped:.1f} s in AUTO" if stopped is not None else "")
        )
    perception = report.get("perception")
    if perception and "recall" in perception:
        total = perception.get("stage_ms", {}).get("total", {})
        recall = _figure(perception["recall"]["front"]["0-4"], ".2f")
        precision = _figure(perception["precision"]["front"]["0-4"], ".2f")
        lines.append(
            f"  perception: front 0-4 m recall {recall}, precision {precision}; "
            f"{perception['rotations']} rotations, {_figure(total.get('p50'), '.1f')} ms "
            "median (swagbot eval perception REPORT: the whole table)"
        )
    return lines


def _figure(value: float | None, spec: str) -> str:
    return "—" if value is None else format(value, spec)
