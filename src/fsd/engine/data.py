"""From a config to datasets: which folder holds a split, the class map, training / evaluation samples."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from fsd.data.copy_paste import GTDatabase
from fsd.data.dataset import ClassMap, DetectionDataset
from fsd.engine.config import RunConfig
from fsd.structures import Sequence

log = logging.getLogger(__name__)


def split_dir(root: str | Path, split: str) -> Path:
    """``root/split`` when that folder exists, else ``root`` (itself one split or one log)."""
    if not str(root):
        raise ValueError("data.root is empty: pass --data DIR or set data.root in the config")
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"data root {root}: no such directory")
    return root / split if (root / split).is_dir() else root


def open_split(root: str | Path, split: str) -> list[Sequence]:
    """The logs of one split as lazy sequences (``fsd.data.loading.open_dataset``)."""
    from fsd.data.loading import open_dataset

    return open_dataset(split_dir(root, split))


def class_map(cfg: RunConfig) -> ClassMap:
    return ClassMap(cfg.model.class_names, cfg.data.class_map)


def train_dataset(cfg: RunConfig, sequences: list[Sequence]) -> DetectionDataset:
    """Augmented training samples; the copy-paste database is built here from these same sweeps."""
    cmap = class_map(cfg)
    base = DetectionDataset(sequences, cmap, cfg.data.point_range, frame_stride=cfg.data.frame_stride)
    cp = cfg.data.copy_paste
    database = None
    if cp.enabled and any(n > 0 for n in cp.sample_counts.values()):
        t0 = time.monotonic()
        database = GTDatabase.build(
            (base.raw_frame(i) for i in range(len(base))), cmap.model_class, cp.min_points
        )
        log.info(
            "copy-paste database from %d sweeps in %.1f s: %s",
            len(base),
            time.monotonic() - t0,
            database.counts(),
        )
    return DetectionDataset(
        sequences,
        cmap,
        cfg.data.point_range,
        augment_config=cfg.data.augment,
        database=database,
        copy_paste=cp if database is not None else None,
        seed=cfg.train.seed,
        frame_stride=cfg.data.frame_stride,
    )


def eval_dataset(cfg: RunConfig, sequences: list[Sequence]) -> DetectionDataset:
    """Un-augmented samples (range crop and class mapping only)."""
    return DetectionDataset(
        sequences, class_map(cfg), cfg.data.point_range, frame_stride=cfg.eval.frame_stride
    )
