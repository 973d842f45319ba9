"""The task a detector solves: which classes, from which point channels, inside which range.

The ground floor of the library: the data pipeline, FSD and the dense baselines all read this one description
(``FSDConfig.task``, ``DenseConfig.task``, ``RunConfig.task``), so that a class list or a range is not kept in
two places that can drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Task:
    """class_names:    the detector's classes, in head order (``Detections.labels`` index them).
    point_channels: the per-point columns the detector reads, starting with x, y, z (metres).
    point_range:    (x_min, y_min, z_min, x_max, y_max, z_max) metres, ego frame; points outside are dropped.
    """

    class_names: tuple[str, ...]
    point_channels: tuple[str, ...]
    point_range: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        if not self.class_names:
            raise ValueError("Task.class_names: at least one class is required")
        if len(set(self.class_names)) != len(self.class_names):
            raise ValueError(f"Task.class_names {self.class_names}: a class is listed twice")
        if tuple(self.point_channels[:3]) != ("x", "y", "z"):
            raise ValueError(f"Task.point_channels must start with x, y, z, got {self.point_channels}")
        r = self.point_range
        if len(r) != 6 or not (r[0] < r[3] and r[1] < r[4] and r[2] < r[5]):
            raise ValueError(f"Task.point_range {r} must be (xmin, ymin, zmin, xmax, ymax, zmax), max > min")
