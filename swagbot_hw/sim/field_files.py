"""A simulated field as the controller's files: the terrain and its cached roadmap.

The bench and the lock-step simulation hand the trial's terrain to the controller the way a
robot gets its field: `planning.field.terrain_file` (a heightmap `.npz`) and
`planning.field.roadmap_file`, in the local frame of a fixed origin (the GNSS emulator's).
Roadmaps take seconds to build (7 s and 0.85 GB for the 2 ha trial field), so they are kept
in a cache directory, named by a digest of everything they depend on, and built here, before
the controller starts, when missing: the controller's planner only loads them.

The cache is `$SWAGBOT_CACHE_DIR`, else `$XDG_CACHE_HOME/swagbot`, else `~/.cache/swagbot`;
deleting it is always safe.
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from swagbot_hw.config import SwagbotConfig, with_overrides
from swagbot_hw.sim.terrain import Heightmap, TerrainMap

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """Where simulated fields' terrain and roadmap files are kept."""
    explicit = os.environ.get("SWAGBOT_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "swagbot"


def _heightmap_digest(heightmap: Heightmap) -> str:
    hasher = hashlib.sha256()
    hasher.update(np.ascontiguousarray(heightmap.heights_m, np.float64).tobytes())
    hasher.update(np.array([*heightmap.origin_m, heightmap.resolution_m], np.float64).tobytes())
    return hasher.hexdigest()[:16]


#: The code a roadmap is built by: a cached roadmap of an older builder is not reused.
_BUILDER_MODULES = (
    "planning.roadmap",
    "planning.clothoid_edge",
    "planning.terrain_model",
    "swagbot_hw.sim.energy",
)


def _roadmap_digest(config: SwagbotConfig, terrain_digest: str) -> str:
    # Everything `Roadmap` checks or is built from: the robot, its modules, the roadmap
    # settings, the energy model (a mismatch would only be refused and rebuilt) and the
    # builder's own source, which the roadmap file does not record.
    import importlib.util

    hasher = hashlib.sha256(terrain_digest.encode())
    for name in _BUILDER_MODULES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.origin is not None:
            hasher.update(Path(spec.origin).read_bytes())
    for section in (
        config.planning.roadmap,
        config.planning.energy,
        config.robot,
        config.can.modules,
        config.planning.long_term.recover_descent_energy,
    ):
        text = section.model_dump_json() if hasattr(section, "model_dump_json") else repr(section)
        hasher.update(text.encode())
    return hasher.hexdigest()[:16]


def field_overrides(
    config: SwagbotConfig, heightmap: Heightmap, directory: Path | None = None
) -> dict[str, Any]:
    """The controller overrides that give it this field (the terrain written if missing),
    with the local frame fixed at the GNSS emulator's origin, where the world is."""
    folder = cache_dir() if directory is None else directory
    folder.mkdir(parents=True, exist_ok=True)
    digest = _heightmap_digest(heightmap)
    terrain = folder / f"terrain-{digest}.npz"
    if not terrain.is_file():
        partial = folder / f"terrain-{digest}.{os.getpid()}.partial.npz"
        heightmap.save_npz(partial)
        os.replace(partial, terrain)
    roadmap = folder / f"roadmap-{_roadmap_digest(config, digest)}.npz"
    emulator = config.gnss.emulator
    return {
        "planning.field.terrain_file": str(terrain),
        "planning.field.obstacles_file": "",
        "planning.field.roadmap_file": str(roadmap),
        "control.localisation.origin": "config",
        "control.localisation.origin_lat_deg": emulator.origin_lat_deg,
        "control.localisation.origin_lon_deg": emulator.origin_lon_deg,
        "control.localisation.origin_height_m": emulator.origin_alt_m,
    }


def prepare_field(config: SwagbotConfig, heightmap: Heightmap) -> dict[str, Any]:
    """`field_overrides`, with the field's roadmap built into the cache now when it is not
    there yet.

    Raises:
        RoadmapError: the terrain cannot carry a roadmap.
        OSError: the cache cannot be written.
    """
    from swagbot_hw.mission_planner import prepare_planner

    overrides = field_overrides(config, heightmap)
    if not Path(overrides["planning.field.roadmap_file"]).is_file():
        log.info("building the roadmap for this field (once; cached in %s)", cache_dir())
        _planner, line = prepare_planner(with_overrides(config, overrides), TerrainMap(heightmap))
        log.info("%s", line)
    return overrides
