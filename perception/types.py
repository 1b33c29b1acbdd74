"""The values that pass between the perception stages (ground → clusters → tracks, fusion).

Points are `float64` arrays of shape (N, 3), x/y/z in metres, in the frame the caller names
(the robot's `base` frame for one rotation, `local` ENU once the pose is applied).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Cluster:
    """One cluster of non-ground points (§3.1.1): its points and their axis-aligned bounds.

    `points_m` is (K, 3); `centroid_m` the mean point; `min_m`/`max_m` the bounds' corners;
    `size_m` = `max_m - min_m` (m). Read-only arrays.
    """

    points_m: FloatArray
    centroid_m: FloatArray = field(init=False)
    min_m: FloatArray = field(init=False)
    max_m: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        points = np.array(self.points_m, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
            raise ValueError(f"cluster points must be (K>0, 3), got shape {points.shape}")
        values = {
            "points_m": points,
            "centroid_m": points.mean(axis=0),
            "min_m": points.min(axis=0),
            "max_m": points.max(axis=0),
        }
        for name, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def size_m(self) -> FloatArray:
        """Extent along x, y, z (m)."""
        return self.max_m - self.min_m

    def __len__(self) -> int:
        return int(self.points_m.shape[0])
