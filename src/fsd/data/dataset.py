"""Training / evaluation samples from Sequences, and ``collate`` into a :class:`~fsd.structures.PointBatch`.

A sample is a :class:`Frame` after copy-paste, augmentation and range crop; its boxes keep their dataset class
names and :class:`ClassMap` turns them into model class indices in :func:`collate`.
Randomness of sample ``i`` in epoch ``e`` comes from ``numpy.random.default_rng([seed, e, i])``: the same
sample gets the same augmentation whatever the worker, process count or resume point.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.data.copy_paste import CopyPasteConfig, GTDatabase
from fsd.data.transforms import AugmentConfig, augment, dropout_only, range_crop
from fsd.structures import Frame, PointBatch, Sequence
from fsd.structures.classes import THREE_CLASS_MAPPING


@dataclass(frozen=True)
class ClassMap:
    """Dataset class name -> model class index.

    model_classes: the model's classes, in head order.
    mapping:       extra dataset-name -> model-class entries; names equal to a model class (case-insensitive)
                   and, for the classes Vehicle / Pedestrian / Cyclist, :data:`THREE_CLASS_MAPPING` apply
                   too. Names that map nowhere are dropped from the sample.
    """

    model_classes: tuple[str, ...]
    mapping: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, target in self.mapping.items():
            if target not in self.model_classes:
                raise ValueError(
                    f"class mapping {name!r} -> {target!r}: not a model class {self.model_classes}"
                )

    def model_class(self, name: str) -> str | None:
        """Model class for a dataset class name, or None."""
        if name in self.mapping:
            return self.mapping[name]
        for c in self.model_classes:
            if c.lower() == name.lower():
                return c
        target = THREE_CLASS_MAPPING.get(name)
        return target if target in self.model_classes else None

    def indices(self, names: NDArray[np.str_] | SequenceABC[str]) -> NDArray[np.int64]:
        """(M,) int64 model class index per name, -1 where unmapped."""
        lookup = {c: i for i, c in enumerate(self.model_classes)}
        out = np.full(len(names), -1, dtype=np.int64)
        for j, n in enumerate(names):
            c = self.model_class(str(n))
            if c is not None:
                out[j] = lookup[c]
        return out


def keep_mapped_boxes(frame: Frame, class_map: ClassMap) -> Frame:
    """Drop the boxes whose class maps to no model class."""
    if len(frame.boxes) == 0:
        return frame
    return frame.select_boxes(class_map.indices(frame.class_names) >= 0)


def drop_nlz_points(frame: Frame) -> Frame:
    """The frame without the points flagged as in a no-label zone (channel ``nlz`` > 0, Waymo); a frame
    without that channel has no such flag and is returned as it is."""
    if "nlz" not in frame.channels or frame.num_points == 0:
        return frame
    return frame.select_points(frame.channel("nlz") <= 0)


def drop_empty_boxes(frame: Frame) -> Frame:
    """The frame without the boxes known to hold no point (``num_interior_pts`` 0; -1, unknown, is kept)."""
    if len(frame.boxes) == 0:
        return frame
    return frame.select_boxes(frame.num_interior_pts != 0)


# Draws of another sample before ``skip_empty_samples`` gives up (the release's loop never does).
MAX_EMPTY_REDRAWS = 100


class DetectionDataset(torch.utils.data.Dataset[Frame]):
    """Every ``frame_stride``-th sweep of the given sequences, processed for training or evaluation.

    ``cache=True`` keeps every raw frame in memory after its first read.
    The raw frame is the sweep as the release's dataset converters leave it: with ``nlz_points=False`` the
    no-label-zone points are removed (``drop_nlz_points``), with ``empty_boxes=False`` the boxes without
    points (``drop_empty_boxes``). ``skip_empty_samples`` (training): a sample left without a box of a model
    class after processing is replaced by another sample drawn at random, as mmdet3d's ``filter_empty_gt``.
    Training order per sample: copy-paste (if a database is given and :meth:`set_epoch` did not switch it
    off), global augmentation (flips, rotation, scaling, translation unless switched off; point dropout),
    range crop, unmapped boxes dropped. Evaluation: range crop and unmapped boxes dropped only.
    """

    def __init__(
        self,
        sequences: SequenceABC[Sequence],
        class_map: ClassMap,
        point_range: tuple[float, ...],
        augment_config: AugmentConfig | None = None,
        database: GTDatabase | None = None,
        copy_paste: CopyPasteConfig | None = None,
        seed: int = 0,
        frame_stride: int = 1,
        cache: bool = False,
        nlz_points: bool = True,
        empty_boxes: bool = True,
        skip_empty_samples: bool = False,
    ) -> None:
        if frame_stride < 1:
            raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
        self.sequences = list(sequences)
        self.class_map = class_map
        self.point_range = tuple(point_range)
        self.augment_config = augment_config
        self.database = database
        self.copy_paste = copy_paste
        self.seed = seed
        self.nlz_points = nlz_points
        self.empty_boxes = empty_boxes
        self.skip_empty_samples = skip_empty_samples
        self.index = [
            (s, f) for s, seq in enumerate(self.sequences) for f in range(0, len(seq), frame_stride)
        ]
        self.epoch = 0
        # Raw frames kept in memory after the first read (small datasets: the demo, tests).
        self._cache: dict[int, Frame] | None = {} if cache else None
        self.paste_enabled = database is not None and copy_paste is not None and copy_paste.enabled
        self.transform_enabled = True

    def set_epoch(self, epoch: int, paste: bool = True, transform: bool = True) -> None:
        """Seeds the epoch's randomness. ``paste`` False: no copy-paste this epoch; ``transform`` False: no
        flip, rotation, scaling or translation (the point dropout stays), as the release's final epoch."""
        self.epoch = epoch
        self.paste_enabled = (
            self.database is not None and self.copy_paste is not None and self.copy_paste.enabled and paste
        )
        self.transform_enabled = transform

    def share_cache(self, other: DetectionDataset) -> None:
        """Use ``other``'s cache of raw frames (same sequences and stride)."""
        if self._cache is not None and other._cache is not None and other.index == self.index:
            self._cache = other._cache

    def __len__(self) -> int:
        return len(self.index)

    def raw_frame(self, i: int) -> Frame:
        if self._cache is not None and i in self._cache:
            return self._cache[i]
        s, f = self.index[i]
        frame = self.sequences[s][f]
        if not self.nlz_points:
            frame = drop_nlz_points(frame)
        if not self.empty_boxes:
            frame = drop_empty_boxes(frame)
        if self._cache is not None:
            self._cache[i] = frame
        return frame

    def __getitem__(self, i: int) -> Frame:
        sample = self._sample(i, np.random.default_rng([self.seed, self.epoch, i]))
        if not self.skip_empty_samples or len(sample.boxes):
            return sample
        redraw = np.random.default_rng([self.seed, self.epoch, i, len(self)])
        for _ in range(MAX_EMPTY_REDRAWS):
            j = int(redraw.integers(len(self)))
            sample = self._sample(j, np.random.default_rng([self.seed, self.epoch, j]))
            if len(sample.boxes):
                return sample
        raise ValueError(
            f"data.skip_empty_samples: sample {i} and {MAX_EMPTY_REDRAWS} samples drawn in its place have no "
            f"box of the model classes {self.class_map.model_classes} after processing; check data.class_map"
        )

    def _sample(self, i: int, rng: np.random.Generator) -> Frame:
        frame = self.raw_frame(i)
        if self.paste_enabled and self.database is not None and self.copy_paste is not None:
            frame = keep_mapped_boxes(frame, self.class_map)
            present = Counter(str(self.class_map.model_class(str(n))) for n in frame.class_names)
            frame = self.database.paste(frame, self.copy_paste.draw_counts(present), rng)
        if self.augment_config is not None:
            cfg = self.augment_config if self.transform_enabled else dropout_only(self.augment_config)
            frame = augment(frame, cfg, rng)
        return keep_mapped_boxes(range_crop(frame, self.point_range), self.class_map)


def collate(
    frames: SequenceABC[Frame], class_names: SequenceABC[str] | ClassMap, channels: SequenceABC[str]
) -> PointBatch:
    """Stack B frames into one flat :class:`PointBatch`.

    class_names: the model's classes (or a :class:`ClassMap`); boxes of other classes are dropped.
    channels:    point columns to feed, starting with x, y, z (a missing channel is a KeyError naming it).
    Result: points (N, len(channels)) float32, batch_idx (N,) int64, per-sample gt_boxes (M_b, 7 | 9) float32
    and gt_labels (M_b,) int64; meta holds log_id, timestamp_ns, num_points per sample.
    """
    cmap = class_names if isinstance(class_names, ClassMap) else ClassMap(tuple(class_names))
    channels = tuple(channels)
    if channels[:3] != ("x", "y", "z"):
        raise ValueError(f"channels must start with x, y, z, got {channels}")
    pts, bidx, boxes, labels, meta = [], [], [], [], []
    for b, frame in enumerate(frames):
        cols = []
        for c in channels:
            if c not in frame.channels:
                raise KeyError(
                    f"frame {frame.log_id}/{frame.timestamp_ns} has no channel {c!r}; it has {frame.channels}"
                )
            cols.append(frame.channels.index(c))
        pts.append(torch.from_numpy(np.ascontiguousarray(frame.points[:, cols], dtype=np.float32)))
        bidx.append(torch.full((frame.num_points,), b, dtype=torch.int64))
        lab = cmap.indices(frame.class_names)
        keep = lab >= 0
        boxes.append(
            torch.from_numpy(frame.boxes.tensor[keep].astype(np.float32)).reshape(
                -1, frame.boxes.tensor.shape[1]
            )
        )
        labels.append(torch.from_numpy(lab[keep]))
        meta.append(
            {"log_id": frame.log_id, "timestamp_ns": frame.timestamp_ns, "num_points": frame.num_points}
        )
    points = torch.cat(pts) if pts else torch.zeros(0, len(channels))
    batch_idx = torch.cat(bidx) if bidx else torch.zeros(0, dtype=torch.int64)
    return PointBatch(
        points=points,
        batch_idx=batch_idx,
        batch_size=len(frames),
        channels=channels,
        gt_boxes=boxes,
        gt_labels=labels,
        meta=meta,
    )
