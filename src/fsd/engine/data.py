"""From a config to datasets: which folder holds a split, the class map, training / evaluation samples."""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

from fsd.data.copy_paste import GTDatabase
from fsd.data.dataset import ClassMap, DetectionDataset, drop_nlz_points, keep_mapped_boxes
from fsd.data.transforms import range_crop
from fsd.engine.config import RunConfig
from fsd.structures import Frame, Sequence

log = logging.getLogger(__name__)


def split_dir(root: str | Path, split: str, field: str = "split", *, explicit: bool = False) -> Path:
    """``root/split`` when that folder exists; else ``root`` itself when it is one split or one log (it holds
    no split folders) and the split was not asked for explicitly (``explicit``: a ``--split`` option).

    An unknown split is an error naming ``field`` (e.g. ``data.train_split``), the value and the splits that
    are there: falling back to the root would train or evaluate on every split at once.
    """
    if not str(root):
        raise ValueError("data.root is empty: pass --data DIR or set data.root in the config")
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"data root {root}: no such directory")
    if (root / split).is_dir():
        return root / split
    splits = split_folders(root)
    if splits:
        raise ValueError(
            f"{field} {split!r}: no folder {root / split}; {root} holds the splits {', '.join(splits)}"
        )
    if explicit:
        raise ValueError(
            f"{field} {split!r}: {root} holds no split folders (it is one split or log); drop {field}"
        )
    log.info("%s: no %s folder %r; %s is read as one split", root, field, split, root)
    return root


def split_folders(root: Path) -> list[str]:
    """Names of the folders of ``root`` that hold a dataset split (not the logs of a split, nor a log's own
    folders)."""
    from fsd.data import av2
    from fsd.data.loading import detect_layout

    if not root.is_dir() or av2.is_av2_log(root):
        return []
    names = []
    for d in sorted(root.iterdir()):
        if not d.is_dir() or d.name.startswith(".") or av2.is_av2_log(d):
            continue
        try:
            detect_layout(d)
        except (OSError, ValueError):
            continue
        names.append(d.name)
    return names


def open_split(
    root: str | Path, split: str, field: str = "split", *, explicit: bool = False
) -> list[Sequence]:
    """The logs of one split as lazy sequences (``fsd.data.loading.open_dataset``; a custom root's split is
    its ``ImageSets/{split}.txt``); see :func:`split_dir`."""
    from fsd.data.custom import is_custom_root, open_custom
    from fsd.data.loading import open_dataset

    if is_custom_root(root) and (Path(root) / "ImageSets" / f"{split}.txt").is_file():
        return open_custom(root, split)
    return open_dataset(split_dir(root, split, field, explicit=explicit))


def require_timed(sequences: list[Sequence], who: str) -> None:
    """Multi-sweep inputs need time-ordered logs: refuse collections of independent samples
    (``Sequence.timed`` False, e.g. KITTI object detection) instead of treating them as consecutive sweeps."""
    for seq in sequences:
        if not seq.timed:
            raise ValueError(
                f"{who}: log {seq.log_id} is a set of independent samples (sample ids, identity poses), not "
                "a time-ordered log; use logs of consecutive sweeps (AV2, Waymo, synthetic)"
            )


def class_map(cfg: RunConfig) -> ClassMap:
    return ClassMap(cfg.model.class_names, cfg.data.class_map)


def model_input_sequences(cfg: RunConfig, sequences: list[Sequence]) -> list[Sequence]:
    """The sequences as the model sees them: raw sweeps, FSD++ super sparse inputs (built with the offline
    predictions of ``temporal.offline_predictions``) or N-frame concatenations (``temporal.input``)."""
    t = cfg.temporal
    if t.input == "single":
        return sequences
    require_timed(sequences, f"temporal.input={t.input}")
    from fsd.temporal import training

    raw_channels = tuple(c for c in cfg.model.point_channels if c != "time")
    if t.input == "concat":
        return [training.concat_sequence(s, t.concat_frames, raw_channels) for s in sequences]
    if not t.offline_predictions:
        raise ValueError("temporal.input=fsdpp needs temporal.offline_predictions (fsd predict of an FSD)")
    predictions = training.OfflinePredictions.read(t.offline_predictions)
    stream = replace(t.stream, point_channels=raw_channels)
    return [training.temporal_sequence(s, predictions, stream) for s in sequences]


def train_dataset(cfg: RunConfig, sequences: list[Sequence]) -> DetectionDataset:
    """Augmented training samples; the copy-paste database is built here from these same samples.

    Multi-sweep inputs (FSD++, concat) cut the database's objects from those inputs, so that a pasted object
    brings every sweep's points with their time offsets: for FSD++ its residual points and the skeleton
    points of the sweeps where the offline predictions found it, as the input builder left them; only with
    ``data.copy_paste.multi_sweep = true`` (default: they train without copy-paste).
    """
    cmap = class_map(cfg)
    if cfg.temporal.input != "single":
        sequences = model_input_sequences(cfg, sequences)
        if not cfg.data.copy_paste.multi_sweep:
            cfg = replace(cfg, data=replace(cfg.data, copy_paste=replace(cfg.data.copy_paste, enabled=False)))
    # With data.cache the samples read for the database stay in memory for training.
    d = cfg.data
    # The converters' filters apply to the raw frames, so the copy-paste database is cut from filtered sweeps.
    base = DetectionDataset(
        sequences,
        cmap,
        cfg.crop_range,
        frame_stride=d.frame_stride,
        cache=d.cache,
        nlz_points=not d.drop_nlz_points,
        empty_boxes=not d.drop_empty_boxes,
    )
    cp = d.copy_paste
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
    ds = DetectionDataset(
        sequences,
        cmap,
        cfg.crop_range,
        augment_config=cfg.data.augment,
        database=database,
        copy_paste=cp if database is not None else None,
        seed=cfg.train.seed,
        frame_stride=d.frame_stride,
        cache=d.cache,
        nlz_points=not d.drop_nlz_points,
        empty_boxes=not d.drop_empty_boxes,
        skip_empty_samples=d.skip_empty_samples,
    )
    ds.share_cache(base)
    return ds


def eval_dataset(cfg: RunConfig, sequences: list[Sequence]) -> DetectionDataset:
    """Un-augmented samples (range crop and class mapping only; no-label-zone points removed with
    ``data.drop_nlz_points``, as the release's test samples)."""
    return DetectionDataset(
        model_input_sequences(cfg, sequences),
        class_map(cfg),
        cfg.crop_range,
        frame_stride=cfg.eval.frame_stride,
        nlz_points=not cfg.data.drop_nlz_points,
    )


def eval_frame(cfg: RunConfig, frame: Frame, class_map: ClassMap) -> Frame:
    """One sweep as :func:`eval_dataset` presents it: no-label-zone points removed with
    ``data.drop_nlz_points``, the range crop, boxes of no model class dropped (for loops over sweeps that do
    not go through a dataset: ``fsd stream``, the temporal demo)."""
    if cfg.data.drop_nlz_points:
        frame = drop_nlz_points(frame)
    return keep_mapped_boxes(range_crop(frame, cfg.crop_range), class_map)
