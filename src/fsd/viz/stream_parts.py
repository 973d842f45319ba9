"""What one FSD++ stream step fed its model, kept for drawing: :class:`StreamParts`, saved one file per sweep.

``fsd stream --parts-out DIR`` writes ``DIR/{log_id}/{timestamp_ns}.npz`` per step; ``fsd view LOG
--stream-out DIR`` draws them with the log (``fsd stream --rrd`` draws them directly).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fsd.atomic import atomic_path
from fsd.structures.boxes import Boxes3D


@dataclass(frozen=True)
class StreamParts:
    """One step's FSD++ input parts and seeds, in the ego frame of its sweep.

    residual:  (R, 3) float32 residual points fed to the model (this sweep's and the previous max_age - 1).
    skeleton:  (S, 3) float32 skeleton points fed to the model (from the previous skeleton_frames steps).
    seeds:     (K, 7) the step's detections that seed the next skeletons (score threshold, class-wise NMS).
    A seed step's input is the raw sweep: no residual or skeleton points.
    Made from a stream step by :meth:`fsd.temporal.stream.StreamOutput.parts`.
    """

    residual: NDArray[np.float32]
    skeleton: NDArray[np.float32]
    seeds: Boxes3D

    def save(self, path: Path | str) -> Path:
        """Write an ``.npz`` atomically (a temporary name in the same folder, then renamed)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, tmp.open("wb") as f:
            np.savez(f, residual=self.residual, skeleton=self.skeleton, seeds=self.seeds.tensor)
        return path

    @staticmethod
    def load(path: Path | str) -> StreamParts:
        """Read a file written by :meth:`save`; ValueError naming the file and the missing array."""
        path = Path(path)
        with np.load(path, allow_pickle=False) as data:
            for key in ("residual", "skeleton", "seeds"):
                if key not in data:
                    raise ValueError(f"{path}: no array {key!r} (arrays: {sorted(data.files)})")
            return StreamParts(
                data["residual"].astype(np.float32).reshape(-1, 3),
                data["skeleton"].astype(np.float32).reshape(-1, 3),
                Boxes3D(data["seeds"].reshape(-1, 7)),
            )


def parts_path(root: Path | str, log_id: str, timestamp_ns: int) -> Path:
    """Where ``fsd stream --parts-out ROOT`` keeps one step: ``ROOT/{log_id}/{timestamp_ns}.npz``."""
    return Path(root) / log_id / f"{int(timestamp_ns)}.npz"
