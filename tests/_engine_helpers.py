"""A tiny detector with the FSD interface and hand-made sequences, for engine tests (no FSD model needed)."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from fsd.data.dataset import ClassMap, DetectionDataset
from fsd.data.transforms import AugmentConfig
from fsd.structures import Boxes3D, Detections, Frame, PointBatch, Sequence

CLASSES = ("Vehicle", "Pedestrian", "Cyclist")


class TinyDetector(nn.Module):
    """Per-point MLP, mean-pooled per sample, regressing the sample's first GT box.

    The loss is the mean over samples of a per-sample L1, so a global batch split across processes gives the
    same gradient as one process holding all of it. Dropout makes the model consume the torch RNG.
    """

    def __init__(
        self, in_channels: int = 4, class_names: tuple[str, ...] = CLASSES, nan_at_step: int = -1
    ) -> None:
        super().__init__()
        self.class_names = class_names
        self.mlp = nn.Sequential(nn.Linear(in_channels, 32), nn.LayerNorm(32), nn.ReLU(), nn.Linear(32, 32))
        self.dropout = nn.Dropout(0.2)
        self.head = nn.Linear(32, 8)
        self.nan_at_step = nan_at_step

    def _pooled(self, batch: PointBatch) -> torch.Tensor:
        feats = self.mlp(batch.points)
        pooled = torch.zeros(batch.batch_size, feats.shape[1], device=feats.device)
        pooled = pooled.index_add(0, batch.batch_idx, feats)
        counts = torch.bincount(batch.batch_idx, minlength=batch.batch_size).clamp(min=1)
        return pooled / counts[:, None]

    def forward(self, batch: PointBatch, step: int) -> dict[str, torch.Tensor]:
        pred = self.head(self.dropout(self._pooled(batch)))
        per_sample = []
        for b in range(batch.batch_size):
            gt = batch.gt_boxes[b]
            target = gt[0, :7] if len(gt) else torch.zeros(7, device=pred.device)
            per_sample.append((pred[b, :7] - target).abs().mean())
        loss = torch.stack(per_sample).mean()
        if step == self.nan_at_step:
            loss = loss * float("nan")
        return {"loss": loss, "l1": loss.detach()}

    @torch.no_grad()
    def predict(self, batch: PointBatch) -> list[Detections]:
        pred = self.head(self._pooled(batch))
        out = []
        for b in range(batch.batch_size):
            box = pred[b : b + 1, :7].clone()
            box[:, 3:6] = box[:, 3:6].abs() + 0.1
            out.append(
                Detections(
                    box, torch.sigmoid(pred[b : b + 1, 7]), torch.zeros(1, dtype=torch.long), self.class_names
                )
            )
        return out


def make_frame(rng: np.random.Generator, log_id: str, t: int, n_boxes: int = 3, n_points: int = 400) -> Frame:
    boxes = np.zeros((n_boxes, 7))
    boxes[:, 0] = rng.uniform(-30, 30, n_boxes)
    boxes[:, 1] = rng.uniform(-30, 30, n_boxes)
    boxes[:, 3:6] = [4.5, 1.9, 1.6]
    boxes[:, 6] = rng.uniform(-math.pi, math.pi, n_boxes)
    xyz = np.concatenate(
        [
            rng.normal(size=(n_points // 2, 3)) + boxes[rng.integers(0, n_boxes, n_points // 2), :3],
            rng.uniform([-40, -40, -2], [40, 40, 2], size=(n_points - n_points // 2, 3)),
        ]
    )
    pts = np.concatenate([xyz, rng.uniform(0, 1, (len(xyz), 1))], axis=1).astype(np.float32)
    return Frame(
        points=pts,
        timestamp_ns=t,
        channels=("x", "y", "z", "intensity"),
        boxes=Boxes3D(boxes),
        class_names=np.array(["REGULAR_VEHICLE"] * n_boxes),
        log_id=log_id,
    )


def make_sequences(n_logs: int = 2, n_frames: int = 4, seed: int = 0) -> list[Sequence]:
    rng = np.random.default_rng(seed)
    seqs = []
    for k in range(n_logs):
        frames = {t: make_frame(rng, f"log{k}", t) for t in range(1, n_frames + 1)}
        seqs.append(
            Sequence(
                f"log{k}",
                np.arange(1, n_frames + 1),
                np.tile(np.eye(4), (n_frames, 1, 1)),
                frames.__getitem__,
            )
        )
    return seqs


def make_dataset(seqs: list[Sequence], augment: bool = True) -> DetectionDataset:
    return DetectionDataset(
        seqs,
        ClassMap(CLASSES),
        (-50, -50, -3, 50, 50, 3),
        AugmentConfig(point_dropout=0.05) if augment else None,
        seed=0,
    )
