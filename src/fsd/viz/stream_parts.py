"""What one FSD++ stream step fed its model, kept for drawing: :class:`StreamParts`, saved one file per sweep.

``fsd stream --parts-out DIR`` writes ``DIR/{log_id}/{timestamp_ns}.npz`` per step; ``fsd view LOG
--stream-out DIR`` draws them with the log (``fsd stream --rrd`` draws them directly).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fsd.structures.boxes import Boxes3D


@dataclass(frozen=True)
class StreamParts:
    """One step's FSD++ input parts and seeds, in the ego frame of its sweep.

    residual:  (R, 3) float32 residual points fed to the model (this sweep's and the previous max_age - 1).
    skeleton:  (S, 3) float32 skeleton points fed to the model (from the previous skeleton_frames steps).
    seeds:     (K, 7) the step's detections that seed the next skeletons (score threshold, class-wise NMS).
    A seed step's input is the raw sweep: no residual or skeleton points.
    """

    residual: NDArray[np.float32]
    skeleton: NDArray[np.float32]
    seeds: Boxes3D

    @staticmethod
    def from_step(step: Any, config: Any | None = None) -> StreamParts:
        """From a :class:`fsd.temporal.stream.StreamOutput` of ``Stream(..., keep_inputs=True)`` and its
        :class:`StreamConfig` (None: the defaults)."""
        from fsd.temporal.skeleton import select_seed_boxes
        from fsd.temporal.stream import StreamConfig

        empty = np.zeros((0, 3), np.float32)
        if step.super_sparse is not None:
            parts = step.input_parts()
            residual = np.concatenate(
                [parts["residual"][:, :3].cpu().numpy(), parts["past_residual"][:, :3].cpu().numpy()]
            )
            skeleton = parts["skeleton"][:, :3].cpu().numpy()
        else:
            residual, skeleton = empty, empty
        cfg = config or StreamConfig()
        d = step.detections
        seeds = select_seed_boxes(
            d.boxes, d.scores, d.labels, cfg.skeleton_score_threshold, cfg.skeleton_nms_iou
        )
        return StreamParts(
            residual.astype(np.float32), skeleton.astype(np.float32),
            Boxes3D(seeds.detach().cpu().double().numpy().reshape(-1, 7)),
        )  # fmt: skip

    def save(self, path: Path | str) -> Path:
        """Write an ``.npz`` atomically (a temporary name in the same folder, then renamed)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".npz", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, residual=self.residual, skeleton=self.skeleton, seeds=self.seeds.tensor)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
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
