"""Torch containers: flat batch of points (:class:`PointBatch`) and model outputs (:class:`Detections`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from fsd.structures.boxes import Boxes3D


@dataclass
class PointBatch:
    """B sweeps as flat points plus a batch index (the official code's layout).

    points:     (N, 3 + C) float32, x/y/z metres then channels ``channels[3:]``.
    batch_idx:  (N,) int64 in [0, batch_size).
    gt_boxes:   per sample (M_b, 7 | 9) float32 boxes, internal convention; ``gt_labels`` (M_b,) int64 class
                indices into the model's class list (-1 = ignore).
    """

    points: torch.Tensor
    batch_idx: torch.Tensor
    batch_size: int
    channels: tuple[str, ...] = ("x", "y", "z")
    gt_boxes: list[torch.Tensor] = field(default_factory=list)
    gt_labels: list[torch.Tensor] = field(default_factory=list)
    meta: list[dict[str, object]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != len(self.channels):
            raise ValueError(f"points {tuple(self.points.shape)} do not match channels {self.channels}")
        if self.batch_idx.shape != (self.points.shape[0],):
            raise ValueError(f"batch_idx {tuple(self.batch_idx.shape)} != ({self.points.shape[0]},)")

    @property
    def device(self) -> torch.device:
        return self.points.device

    def to(self, device: torch.device | str) -> PointBatch:
        return PointBatch(
            points=self.points.to(device),
            batch_idx=self.batch_idx.to(device),
            batch_size=self.batch_size,
            channels=self.channels,
            gt_boxes=[b.to(device) for b in self.gt_boxes],
            gt_labels=[lab.to(device) for lab in self.gt_labels],
            meta=self.meta,
        )


@dataclass
class Detections:
    """Detections of one sweep.

    boxes:   (K, 7) float32 internal-convention boxes in the ego frame.
    scores:  (K,) float32 in [0, 1]; labels: (K,) int64 indices into ``class_names``.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    class_names: tuple[str, ...]

    def __post_init__(self) -> None:
        k = self.boxes.shape[0]
        if self.boxes.ndim != 2 or self.boxes.shape[1] < 7:
            raise ValueError(f"boxes must be (K, 7+), got {tuple(self.boxes.shape)}")
        if self.scores.shape != (k,) or self.labels.shape != (k,):
            raise ValueError("scores and labels must be (K,) like boxes")

    @staticmethod
    def empty(class_names: tuple[str, ...], device: torch.device | str = "cpu") -> Detections:
        return Detections(
            torch.zeros(0, 7, device=device),
            torch.zeros(0, device=device),
            torch.zeros(0, dtype=torch.long, device=device),
            class_names,
        )

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def to_boxes3d(self) -> Boxes3D:
        return Boxes3D(self.boxes.detach().cpu().double().numpy()[:, :7])

    def names(self) -> np.ndarray:
        """(K,) str class name per detection."""
        names = np.asarray(self.class_names, dtype=str)
        return names[self.labels.cpu().numpy()] if len(self) else np.zeros(0, dtype=str)
