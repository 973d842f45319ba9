"""The Python front door: ``det = fsd.load(path)``, then ``det(points)`` -> :class:`Detections`.

    import fsd
    det = fsd.load("runs/demo/train/last.pt", device="cpu")
    out = det(points)  # (N, C) numpy array or tensor, columns named by the checkpoint's point channels

``path`` is a checkpoint written by ``fsd train`` (the PyTorch model) or a folder written by ``fsd export``
(the ONNX graphs, run by onnxruntime). Inputs are moved to the detector's device; outputs stay there
(``.cpu()`` / ``.numpy()`` / ``.to_dataframe()`` on the result).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import overload

import numpy as np
import torch

from fsd.engine.checkpoint import model_from_checkpoint
from fsd.engine.distributed import pick_device
from fsd.export.runtime import OnnxDetector
from fsd.models.build import model_device
from fsd.models.detector import Detector
from fsd.structures.batch import Detections, PointBatch
from fsd.structures.task import Task

Points = np.ndarray | torch.Tensor


class Predictor:
    """A detector with its task, called on raw sweeps.

    detector: anything with ``predict(PointBatch) -> list[Detections]`` (FSD, a dense baseline, the
              onnxruntime detector of an exported model); task: its class names, point channels and range;
    device:   where the detector's inputs must be.
    """

    def __init__(self, detector: Detector, task: Task, device: torch.device | str = "cpu") -> None:
        self.detector = detector
        self.task = task
        self.device = torch.device(device)

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.task.class_names

    @overload
    def __call__(self, points: Points, channels: Sequence[str] | None = None) -> Detections: ...

    @overload
    def __call__(self, points: list[Points], channels: Sequence[str] | None = None) -> list[Detections]: ...

    def __call__(
        self, points: Points | list[Points], channels: Sequence[str] | None = None
    ) -> Detections | list[Detections]:
        """Detections of one sweep (N, C), or one per sweep for a list of sweeps.

        channels: names of the C columns (default: the detector's point channels, ``task.point_channels``);
        the detector picks the channels it reads by name, so extra columns are fine and a missing one is an
        error naming it.
        """
        names = tuple(channels) if channels is not None else self.task.point_channels
        batch = PointBatch.from_points(points, names).to(self.device)
        with torch.no_grad():
            dets = self.detector.predict(batch)
        return dets[0] if isinstance(points, np.ndarray | torch.Tensor) else dets

    def __repr__(self) -> str:
        kind = type(self.detector).__name__
        return f"Predictor({kind}, classes={self.task.class_names}, channels={self.task.point_channels})"


def load(path: str | Path, device: str | torch.device = "auto") -> Predictor:
    """The detector stored at ``path``: a checkpoint of ``fsd train``, or a folder of ``fsd export``.

    device: ``auto`` (CUDA when available, else CPU), ``cpu``, ``cuda``, ``cuda:1``, ...; an exported model
    runs on onnxruntime's CPU provider whatever the device (its outputs are CPU tensors).
    """
    path = Path(path)
    if path.is_dir():
        onnx = OnnxDetector(path)
        return Predictor(onnx, onnx.task, "cpu")
    dev = pick_device(device) if isinstance(device, str) else device
    model, cfg = model_from_checkpoint(path, dev)
    return Predictor(model, cfg.task, model_device(model))
