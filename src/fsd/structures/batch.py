"""Torch containers: flat batch of points (:class:`PointBatch`) and model outputs (:class:`Detections`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from fsd.structures.boxes import Boxes3D
from fsd.structures.classes import WAYMO_TYPE_BY_NAME, av2_name, waymo_name
from fsd.structures.se3 import yaw_to_quat

if TYPE_CHECKING:
    import pandas as pd

# The box columns of the evaluation tables and prediction files (``fsd.eval.io``, ``fsd predict``).
WAYMO_BOX_COLUMNS = ("x", "y", "z", "length", "width", "height", "heading")
AV2_POSE_COLUMNS = ("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz")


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

    @staticmethod
    def from_points(
        points: np.ndarray | torch.Tensor | Sequence[np.ndarray | torch.Tensor], channels: Sequence[str]
    ) -> PointBatch:
        """A batch of one sweep (an (N, C) array or tensor) or of several (a list of them), no ground truth.

        channels: the C column names, starting with x, y, z (e.g. ``("x", "y", "z", "intensity")``).
        Points become float32; the batch stays on the device of the given tensors (CPU for numpy arrays).
        """
        channels = tuple(channels)
        if channels[:3] != ("x", "y", "z"):
            raise ValueError(f"PointBatch.from_points: channels must start with x, y, z, got {channels}")
        sweeps = [points] if isinstance(points, np.ndarray | torch.Tensor) else list(points)
        tensors = []
        for i, p in enumerate(sweeps):
            t = torch.from_numpy(np.ascontiguousarray(p)) if isinstance(p, np.ndarray) else p
            if not isinstance(t, torch.Tensor) or t.ndim != 2 or t.shape[1] != len(channels):
                shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(p).__name__
                raise ValueError(
                    f"PointBatch.from_points: sweep {i} is {shape}, expected (N, {len(channels)}) "
                    f"for channels {channels}"
                )
            tensors.append(t.to(torch.float32))
        if not tensors:
            raise ValueError("PointBatch.from_points: no sweeps given")
        device = tensors[0].device
        if any(t.device != device for t in tensors):
            raise ValueError("PointBatch.from_points: the sweeps are on different devices")
        batch_idx = torch.cat(
            [torch.full((t.shape[0],), b, dtype=torch.int64, device=device) for b, t in enumerate(tensors)]
        )
        return PointBatch(torch.cat(tensors), batch_idx, len(tensors), channels)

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

    @property
    def device(self) -> torch.device:
        return self.boxes.device

    def to(self, device: torch.device | str) -> Detections:
        return Detections(
            self.boxes.to(device), self.scores.to(device), self.labels.to(device), self.class_names
        )

    def cpu(self) -> Detections:
        return self.to("cpu")

    def __getitem__(self, item: int | slice | torch.Tensor | np.ndarray | Sequence[int]) -> Detections:
        """The detections selected by an index, a slice, an index array or a boolean mask (K,)."""
        if isinstance(item, int):
            if not -len(self) <= item < len(self):
                raise IndexError(f"Detections index {item} out of range for {len(self)} detections")
            item = slice(item, item + 1 if item != -1 else None)
        elif not isinstance(item, slice):
            idx = torch.as_tensor(np.asarray(item) if not isinstance(item, torch.Tensor) else item)
            if idx.dtype == torch.bool and idx.shape != (len(self),):
                raise IndexError(f"Detections mask of shape {tuple(idx.shape)}, expected ({len(self)},)")
            item = idx.to(self.boxes.device)
        return Detections(self.boxes[item], self.scores[item], self.labels[item], self.class_names)

    @staticmethod
    def cat(parts: Sequence[Detections]) -> Detections:
        """One Detections of several with the same class names (e.g. tiles of one sweep)."""
        if not parts:
            raise ValueError("Detections.cat: nothing to concatenate")
        names = parts[0].class_names
        if any(p.class_names != names for p in parts):
            raise ValueError("Detections.cat: the parts have different class_names")
        return Detections(
            torch.cat([p.boxes for p in parts]),
            torch.cat([p.scores for p in parts]),
            torch.cat([p.labels for p in parts]),
            names,
        )

    def numpy(self) -> dict[str, np.ndarray]:
        """``boxes`` (K, 7+) float32, ``scores`` (K,) float32, ``labels`` (K,) int64, ``names`` (K,) str."""
        return {
            "boxes": self.boxes.detach().cpu().numpy(),
            "scores": self.scores.detach().cpu().numpy(),
            "labels": self.labels.detach().cpu().numpy(),
            "names": self.names(),
        }

    def to_dataframe(self, style: Literal["av2", "waymo"] = "av2", **constants: Any) -> pd.DataFrame:
        """A pandas table in the columns of ``fsd predict``'s files.

        av2:   ``category`` (the AV2 category of each class), ``tx_m ty_m tz_m length_m width_m height_m``,
               ``qw qx qy qz`` (yaw as a quaternion), ``score``.
        waymo: ``x y z length width height heading``, ``type`` (Waymo ``Label.Type``), ``score``.
        Detections whose class has no name in that convention are left out, as in the files.
        ``constants`` become columns of one value (e.g. ``log_id=..., timestamp_ns=...`` or ``frame_id=...``).
        """
        import pandas as pd

        if style not in ("av2", "waymo"):
            raise ValueError(f"Detections.to_dataframe: style {style!r} is not av2 or waymo")
        rename = av2_name if style == "av2" else waymo_name
        mapped = [rename(n) for n in self.names()]
        keep = np.array([m is not None for m in mapped], dtype=bool).reshape(-1)
        boxes = self.boxes.detach().cpu().double().numpy()[keep, :7].reshape(-1, 7)
        scores = self.scores.detach().cpu().double().numpy()[keep]
        kept = [m for m in mapped if m is not None]
        cols: dict[str, Any] = {k: [v] * len(kept) for k, v in constants.items()}
        if style == "av2":
            pose = np.concatenate([boxes[:, :6], yaw_to_quat(boxes[:, 6]).reshape(-1, 4)], axis=1)
            cols["category"] = np.array(kept, dtype=str)
            cols.update({c: pose[:, i] for i, c in enumerate(AV2_POSE_COLUMNS)})
        else:
            cols.update({c: boxes[:, i] for i, c in enumerate(WAYMO_BOX_COLUMNS)})
            cols["type"] = np.array([WAYMO_TYPE_BY_NAME[m] for m in kept], dtype=np.int64)
        cols["score"] = scores
        return pd.DataFrame(cols)

    def to_boxes3d(self) -> Boxes3D:
        return Boxes3D(self.boxes.detach().cpu().double().numpy()[:, :7])

    def names(self) -> np.ndarray:
        """(K,) str class name per detection."""
        names = np.asarray(self.class_names, dtype=str)
        return names[self.labels.cpu().numpy()] if len(self) else np.zeros(0, dtype=str)
