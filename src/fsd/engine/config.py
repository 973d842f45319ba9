"""The run config: data, model, train and eval sections, loaded from YAML (``fsd train CONFIG --set k=v``).

The ``model`` section is :class:`fsd.models.config.FSDConfig`; everything else is defined here.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from fsd.config import from_dict, load_config
from fsd.data.copy_paste import CopyPasteConfig
from fsd.data.transforms import AugmentConfig
from fsd.models.config import FSDConfig
from fsd.models.dense.config import DenseConfig
from fsd.structures.task import Task
from fsd.temporal.config import TemporalConfig


@dataclass(frozen=True)
class DataConfig:
    """Where the logs are and how training samples are made.

    root:          dataset folder read by ``fsd.data.loading.open_dataset``; ``root/<split>`` is used when it
                   exists, else ``root`` itself.
    point_range:   (6,) crop of the samples, metres (x_min, y_min, z_min, x_max, y_max, z_max), when it should
                   be smaller than the model's range (the Waymo preset crops at 74.88 m inside an 80 m grid);
                   None (default): the model's range, ``RunConfig.task.point_range``.
    class_map:     extra dataset-class -> model-class names (see :class:`fsd.data.dataset.ClassMap`).
    frame_stride:  use every k-th sweep of each log for training.
    num_workers:   DataLoader worker processes (0 = load in the training process).
    cache:         keep raw sweeps in memory after their first read (small datasets).
    drop_nlz_points:    remove the points flagged as in a no-label zone (channel ``nlz``, Waymo) from every
                   training and evaluation sample, as the release's Waymo converter
                   (``filter_no_label_zone_points``); frames without the channel are unchanged.
    drop_empty_boxes:   training: remove the GT boxes known to hold no point (``num_interior_pts`` 0), as
                   the release's converters (Waymo ``filter_empty_3dboxes``, AV2 ``num_interior_pts > 0``).
    skip_empty_samples: training: a sample with no box of a model class after copy-paste, augmentation and
                   the range crop is replaced by another drawn at random (mmdet3d's ``filter_empty_gt``).
    """

    root: str = ""
    train_split: str = "train"
    val_split: str = "val"
    point_range: tuple[float, float, float, float, float, float] | None = None
    class_map: dict[str, str] = field(default_factory=dict)
    frame_stride: int = 1
    num_workers: int = 0
    cache: bool = False
    drop_nlz_points: bool = True
    drop_empty_boxes: bool = True
    skip_empty_samples: bool = True
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    copy_paste: CopyPasteConfig = field(
        default_factory=lambda: CopyPasteConfig(sample_counts={"Vehicle": 5, "Pedestrian": 5, "Cyclist": 3})
    )


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (authors' Waymo defaults: AdamW, one-cycle 3e-5 -> 3e-3 -> 3e-8, clip 10, 12 epochs).

    batch_size is per process; the global batch is ``batch_size * world_size``. ``max_steps`` (when set)
    replaces ``epochs`` as the length of the run. ``lr`` is the peak of the one-cycle schedule.
    ``copy_paste_off_epochs``: copy-paste is switched off for this many final epochs;
    ``augment_off_epochs``: the flips, rotation, scaling and translation (``data.augment``) for this many (the
    release's DisableAugmentationHook skips ObjectSample, RandomFlip3D and GlobalRotScaleTrans in the last
    Waymo epoch; its AV2 configs have no such hook). The point dropout stays on, as the release's FSD++ point
    drop (a model setting, not a pipeline step) does.
    ``deterministic``: ``torch.use_deterministic_algorithms`` during training, so that a run (and a killed and
    resumed run) is bit-identical at any thread count; None = on for CPU, off for CUDA (see
    docs/reliability.md for its cost).
    """

    epochs: int = 12
    max_steps: int | None = None
    batch_size: int = 2
    lr: float = 3e-3
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.99)
    # Parameters without weight decay: "norm_and_bias" or "norm" (the release: norm layers only).
    no_decay: Literal["norm", "norm_and_bias"] = "norm_and_bias"
    # A checkpoint whose matching weights start the run (``fsd train --init`` overrides it), e.g. the AV2
    # segmentation pretraining (preset av2_seg_pretrain) for the av2 detector; "" = none.
    init_from: str = ""
    pct_start: float = 0.1
    div_factor: float = 100.0
    final_div_factor: float = 1000.0
    grad_clip: float | None = 10.0
    amp: bool = True
    amp_dtype: Literal["bf16", "fp16"] = "bf16"
    seed: int = 0
    device: str = "auto"
    log_every: int = 10
    ckpt_every: int = 500
    copy_paste_off_epochs: int = 1
    augment_off_epochs: int = 1
    deterministic: bool | None = None

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"train.batch_size must be >= 1, got {self.batch_size}")
        if self.epochs < 1:
            raise ValueError(f"train.epochs must be >= 1, got {self.epochs}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"train.max_steps must be >= 1, got {self.max_steps}")
        if self.ckpt_every < 1 or self.log_every < 1:
            raise ValueError("train.ckpt_every and train.log_every must be >= 1")
        for name in ("copy_paste_off_epochs", "augment_off_epochs"):
            if getattr(self, name) < 0:
                raise ValueError(f"train.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation: which split, batch size, and the AV2-style maximum range (metres).

    IoU thresholds are Waymo's (0.7 vehicle, 0.5 pedestrian / cyclist), fixed in ``fsd.eval.waymo``.
    """

    split: str = "val"
    batch_size: int = 1
    frame_stride: int = 1
    max_range: float = 200.0


@dataclass(frozen=True)
class RunConfig:
    """``architecture`` picks the detector (``fsd.models.build.build_model``): ``fsd`` uses ``model``;
    ``centerpoint`` / ``sst_center`` use ``dense`` (class list and channels still come from ``model``)."""

    architecture: Literal["fsd", "centerpoint", "sst_center"] = "fsd"
    data: DataConfig = field(default_factory=DataConfig)
    model: FSDConfig = field(default_factory=FSDConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    dense: DenseConfig = field(default_factory=DenseConfig)
    temporal: TemporalConfig = field(default_factory=TemporalConfig)

    @property
    def task(self) -> Task:
        """What the detector solves: the model section's class names and point channels (the batches carry
        them), and the range of the detector ``architecture`` picks."""
        r = self.model.point_range if self.architecture == "fsd" else self.dense.point_range
        return Task(self.model.class_names, self.model.point_channels, r)

    @property
    def crop_range(self) -> tuple[float, float, float, float, float, float]:
        """The range samples are cropped to: ``data.point_range``, else the task's."""
        return self.data.point_range if self.data.point_range is not None else self.task.point_range


def load_run_config(path: str | Path | None, overrides: list[str] | None = None) -> RunConfig:
    """A :class:`RunConfig` from a YAML file or packaged name (small / waymo / av2) plus overrides."""
    return load_config(RunConfig, path, overrides)


# Fields added after configs were first stored (in checkpoints, run folders and export manifests), with the
# value that computes what the code did before the field existed. A stored config without one gets that
# value, not today's default, so an older checkpoint builds and predicts as it was trained. Fields whose
# default is their old behaviour (e.g. ``model.input_voxel_size`` None, ``model.class_groups`` empty) and
# settings without effect under the old values (``sst.tau_min`` with dot attention) are not listed.
# ("background": `fsd train` drops the boxes of unmapped classes before the model, so that is what training
# saw.) Issue #17's release components: the values of ``RELEASE_SWITCHES`` in tests/_fsd_reference.py,
# which reproduce the model of cf14860; #21: the stage-1 direction target; this stop: the rest.
_UNET_BEFORE = {"input_conv": False, "lateral": "subm", "no_z_pad_stages": [], "grid_z": None}
_SST_BEFORE = {
    "attention": "dot",
    "norm": "layer",
    "position": "learned",
    "token_caps_train": None,
    "token_caps_test": None,
    "projections": True,
}
_SIR_BEFORE = {"refeed_raw": False, "concat_rel": True, "rel_mlp_norm": False, "linear_bias": True}
ADDED_FIELDS: dict[str, object] = {
    **{f"model.encoder.unet.{k}": v for k, v in _UNET_BEFORE.items()},
    **{f"dense.encoder.{k}": v for k, v in _UNET_BEFORE.items()},
    **{f"model.encoder.sst.{k}": v for k, v in _SST_BEFORE.items()},
    **{f"dense.sst.{k}": v for k, v in _SST_BEFORE.items()},
    **{f"model.sir.{k}": v for k, v in _SIR_BEFORE.items()},
    **{f"model.gc.sir.{k}": v for k, v in _SIR_BEFORE.items()},
    "model.seg.seg_norm": "foreground",
    "model.seg.output_init": "prior",
    "model.seg.ignored_boxes": "background",
    "model.grouping.plain_units": "pre_voxels",
    "model.grouping.plain_centre": "vote",
    "model.head.class_hidden": [],
    "model.head.score_all_classes": False,
    "model.head.cls_norm": "positives",
    "model.head.assign_rule": "nearest",
    "model.head.max_proposals_per": "sample",
    "model.head.direction_target": "regressed",
    "model.head.output_init": "prior",
    "model.gc.train_score_threshold": None,
    "model.gc.train_max_proposals": None,
    "model.gc.drop_empty_rois": False,
    "model.gc.residual_code": "metric",
    "model.gc.raw_channels": False,
    "model.gc.final_nms_rank": "final",
    "model.gc.final_score_threshold": 0.0,
    "model.gc.output_init": "prior",
    "model.encoder.vfe.norm_momentum": 0.1,
    "dense.vfe.norm_momentum": 0.1,
    "model.encoder.unet.norm_momentum": 0.1,
    "dense.encoder.norm_momentum": 0.01,  # the dense encoder's norms had the release's momentum already
    "model.seg.norm_eps": 1e-3,
    "model.seg.handoff": "attached_votes",
    "model.head.norm_eps": 1e-3,
    "model.gc.corner_loss": "box_min",
    "model.grouping.warmup_scope": "sample",
    "model.gc.bottom_frame": "roi",
    "model.gc.point_copies": "last",
    "model.gc.train_max_proposals_per": "sample",
    "train.augment_off_epochs": 0,
    "data.copy_paste.count_rule": "add",
    "data.drop_nlz_points": False,
    "data.drop_empty_boxes": False,
    "data.skip_empty_samples": False,
}


def with_added_fields(stored: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of the stored config dict ``stored`` with every :data:`ADDED_FIELDS` entry it lacks (inside a
    section it has) set to the entry's value."""
    out: dict[str, Any] = copy.deepcopy(dict(stored))
    for dotted, value in ADDED_FIELDS.items():
        *parents, leaf = dotted.split(".")
        d: Any = out
        for p in parents:
            d = d.get(p) if isinstance(d, dict) else None
        if isinstance(d, dict) and leaf not in d:
            d[leaf] = copy.deepcopy(value)  # the table's lists stay unshared
    return out


def stored_run_config(stored: Mapping[str, Any], where: str = "") -> RunConfig:
    """The :class:`RunConfig` of a config dict stored by an earlier run (checkpoint, run folder, export
    manifest): :func:`with_added_fields`, then :func:`fsd.config.from_dict`."""
    return from_dict(RunConfig, with_added_fields(stored), where)
