"""FSD++ training samples from offline predictions (paper Sec. 4.5.1).

A trained FSD writes predictions for a whole split (``fsd predict``, AV2 feather format); each training sample
then rebuilds the super sparse input of its sweep from the raw previous sweeps and those offline predictions,
so samples stay independent and can be shuffled. Missing previous sweeps (start of a log) are padded with the
current one, as the release does.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fsd.data.av2 import read_predictions
from fsd.structures.frame import Frame, Sequence
from fsd.temporal.skeleton import sample_skeleton_points, select_seed_boxes
from fsd.temporal.stream import TIME_CHANNEL, StreamConfig
from fsd.temporal.super_sparse import TimedPoints, build_super_sparse_input, concat_frames


@dataclass(frozen=True)
class OfflinePredictions:
    """Boxes (K, 7) float32, scores (K,) float32 and labels (K,) int64 (an index per category, for class-wise
    NMS) per (log_id, timestamp_ns) from an AV2 predictions file."""

    by_sweep: dict[tuple[str, int], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]

    @staticmethod
    def read(path: str | Path) -> OfflinePredictions:
        preds = read_predictions(path)
        boxes = torch.from_numpy(preds.boxes.tensor[:, :7].astype(np.float32))
        scores = torch.from_numpy(preds.scores.astype(np.float32))
        labels = torch.from_numpy(
            np.unique(preds.categories.astype(str), return_inverse=True)[1].astype(np.int64)
        )
        out: dict[tuple[str, int], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        keys = np.char.add(np.char.add(preds.log_ids.astype(str), "/"), preds.timestamps_ns.astype(str))
        uniq, inverse = np.unique(keys, return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        groups = np.split(order, np.cumsum(np.bincount(inverse, minlength=len(uniq)))[:-1])
        for key, members in zip(uniq, groups):
            idx = torch.from_numpy(members)
            log_id, ts = str(key).rsplit("/", 1)
            out[(log_id, int(ts))] = (boxes[idx], scores[idx], labels[idx])
        return OfflinePredictions(out)

    def get(self, log_id: str, timestamp_ns: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(boxes (K, 7), scores (K,), labels (K,)) of one sweep; empty when it has no predictions."""
        empty = (torch.zeros(0, 7), torch.zeros(0), torch.zeros(0, dtype=torch.long))
        return self.by_sweep.get((log_id, timestamp_ns), empty)


def _with_false_seeds(
    seeds: torch.Tensor, fraction: float, generator: torch.Generator | None
) -> torch.Tensor:
    """(K, 7) seed boxes plus round(fraction * K) false ones: copies moved 5-30 m away in a random direction
    (:func:`fsd.temporal.stream.perturb_seed`'s insertion), drawn from ``generator``."""
    k = int(seeds.shape[0])
    n = int(round(fraction * k))
    if n == 0:
        return seeds
    src = torch.randint(0, k, (n,), generator=generator)
    u = torch.rand((n, 2), generator=generator, dtype=torch.float64)
    angle, dist = (u[:, 0] * 2 - 1) * np.pi, 5 + 25 * u[:, 1]
    fake = seeds[src].clone()
    fake[:, 0] += (dist * torch.cos(angle)).to(fake.dtype)
    fake[:, 1] += (dist * torch.sin(angle)).to(fake.dtype)
    return torch.cat([seeds, fake])


def temporal_training_frame(
    sequence: Sequence,
    index: int,
    predictions: OfflinePredictions,
    config: StreamConfig,
    generator: torch.Generator | None = None,
) -> Frame:
    """The sweep ``sequence[index]`` with its points replaced by the FSD++ super sparse input.

    Channels become ``config.point_channels + ("time",)``; GT boxes and labels are those of the current sweep.
    """

    # A sample touches each past sweep up to three times (base frame, skeleton crop, residual of a past step):
    # read every sweep from disk once.
    loaded: dict[int, tuple[Frame, torch.Tensor]] = {}

    def load(i: int) -> tuple[Frame, torch.Tensor]:
        i = i if i >= 0 else index  # before the log starts: the current sweep
        if i not in loaded:
            f = sequence[i]
            cols = [f.channels.index(c) for c in config.point_channels]
            loaded[i] = (f, torch.from_numpy(np.ascontiguousarray(f.points[:, cols])))
        return loaded[i]

    def timed(i: int) -> TimedPoints:
        f, pts = load(i)
        return TimedPoints(pts, f.city_T_ego, f.timestamp_ns)

    def residual_of(i: int) -> TimedPoints:
        bases = [timed(i - k) for k in range(1, config.base_frames + 1)]
        cur = timed(i)
        inp = build_super_sparse_input(cur, bases, [], [], config.cell_size, min_points=0)
        return TimedPoints(inp.residual, cur.city_T_ego, cur.timestamp_ns)

    current_frame, _ = load(index)
    skeletons = []
    for k in range(1, config.skeleton_frames + 1):
        f, pts = load(index - k)
        boxes, scores, labels = predictions.get(f.log_id or sequence.log_id, f.timestamp_ns)
        seeds = select_seed_boxes(
            boxes, scores, labels, config.skeleton_score_threshold, config.skeleton_nms_iou
        )
        if config.train_seed_insert_fraction > 0.0 and seeds.shape[0]:
            seeds = _with_false_seeds(seeds, config.train_seed_insert_fraction, generator)
        skel = sample_skeleton_points(pts, seeds, config.skeleton, generator)
        skeletons.append(TimedPoints(skel, f.city_T_ego, f.timestamp_ns))
    past_residuals = [residual_of(index - a) for a in range(1, config.max_age)]
    inp = build_super_sparse_input(
        timed(index),
        [timed(index - k) for k in range(1, config.base_frames + 1)],
        past_residuals,
        skeletons,
        config.cell_size,
        config.min_points,
    )
    return replace(
        current_frame,
        points=inp.points.numpy(),
        channels=(*config.point_channels, TIME_CHANNEL),
        point_labels=None,
    )


def temporal_sequence(sequence: Sequence, predictions: OfflinePredictions, config: StreamConfig) -> Sequence:
    """``sequence`` whose sweeps load as FSD++ training inputs (see :func:`temporal_training_frame`)."""

    def load(timestamp_ns: int) -> Frame:
        gen = torch.Generator().manual_seed(int(timestamp_ns) % (2**31))
        return temporal_training_frame(sequence, sequence.index_of(timestamp_ns), predictions, config, gen)

    return Sequence(sequence.log_id, sequence.timestamps_ns, sequence.poses, load)


def init_from_single_frame(
    model: nn.Module,
    single_frame_state: dict[str, torch.Tensor],
    single_frame_channels: tuple[str, ...],
    channels: tuple[str, ...],
) -> list[str]:
    """Initialise a multi-sweep FSD (FSD++ or FSD_Nf: the single-frame channels plus e.g. ``time``) from a
    trained single-frame FSD's ``state_dict``, in place; returns the names of the tensors left as initialised.

    Tensors of equal shape are copied. A tensor that differs from the single-frame one only in its input width
    (dim 1 of a 2-D weight) or its output width (dim 0) by the number of new channels belongs to a layer whose
    input or output starts with the raw point channels (the VFE's first linear; SIR's first layer and the
    last layer of its relative-position MLP, whose output scales those inputs). The single-frame entries are
    copied to the old channels' places; new input columns are set to zero (so that the model gives the
    single-frame FSD's output on points whose new channels are 0, checked in tests/test_temporal_training.py)
    and new output rows keep their fresh initialisation (zero rows there would never receive a gradient).
    Not in the paper (its FSD++ trains from scratch); benchmarks/temporal.py states which budget each had.
    """
    missing = [c for c in single_frame_channels if c not in channels]
    if missing or list(single_frame_channels) != [c for c in channels if c in single_frame_channels]:
        raise ValueError(
            f"channels {channels} must hold the single-frame channels {single_frame_channels} in their order"
        )
    extra = len(channels) - len(single_frame_channels)
    old_idx = [i for i, c in enumerate(channels) if c in single_frame_channels]

    def old_places(width: int) -> torch.Tensor:
        """Where the single-frame entries 0..width-extra-1 go in a new axis of ``width`` entries."""
        return torch.tensor(old_idx + list(range(len(channels), width)), dtype=torch.long)

    left: list[str] = []
    own = model.state_dict()
    with torch.no_grad():
        for name, target in own.items():
            src = single_frame_state.get(name)
            if src is None or src.dim() != target.dim():
                left.append(name)
            elif src.shape == target.shape:
                target.copy_(src)
            elif (
                target.dim() == 2
                and src.shape[0] == target.shape[0]
                and target.shape[1] == src.shape[1] + extra
            ):
                target.zero_()
                target[:, old_places(target.shape[1])] = src
            elif target.shape[1:] == src.shape[1:] and target.shape[0] == src.shape[0] + extra:
                target[old_places(target.shape[0])] = src
            else:
                left.append(name)
    return left


def concat_sequence(sequence: Sequence, num_frames: int, channels: tuple[str, ...]) -> Sequence:
    """``sequence`` whose sweeps load as the last ``num_frames`` sweeps concatenated (FSD_Nf baseline) with
    the time channel; near the start of a log fewer sweeps exist and fewer are concatenated."""
    if num_frames < 1:
        raise ValueError(f"concat_frames must be >= 1, got {num_frames}")

    def timed(i: int) -> tuple[Frame, TimedPoints]:
        f = sequence[max(i, 0)]
        cols = [f.channels.index(c) for c in channels]
        return f, TimedPoints(
            torch.from_numpy(np.ascontiguousarray(f.points[:, cols])), f.city_T_ego, f.timestamp_ns
        )

    def load(timestamp_ns: int) -> Frame:
        i = sequence.index_of(timestamp_ns)
        frame, current = timed(i)
        previous = [timed(i - k)[1] for k in range(1, num_frames) if i - k >= 0]
        points = concat_frames(current, previous)
        return replace(frame, points=points.numpy(), channels=(*channels, TIME_CHANNEL), point_labels=None)

    return Sequence(sequence.log_id, sequence.timestamps_ns, sequence.poses, load)
