"""The paper's analysis breakdowns (definitions and our choices where the paper gives none: docs/metrics.md).

- :func:`vehicle_length_ap` (Table 3): Waymo AP / APH of vehicles per length bin, COCO-style ignore rule (the
  paper's "customized evaluation tool ... following the COCO evaluation"). Matching is the official one over
  all vehicles (per frame, per cutoff, Hungarian, IoU >= 0.7); then, for bin B: a prediction matched to a
  ground truth in B is a TP; one matched to a ground truth outside B is ignored; an unmatched prediction is an
  FP only if its own length is in B (and it does not overlap a no-label zone); an unmatched ground truth in B
  is an FN at level L when its level <= L; ground truths outside B are ignored.
- :func:`emerging_recall` (Table 13): recall (official matching, LEVEL_2, score >= cutoff) of ground truths
  split into emerging and existing objects by track id. Paper definition (``k=None``): a track is emerging
  when it is absent from the first frame of its sequence, and all its boxes are emerging. With ``k``: a box is
  emerging when its track is emerging and the box is among the first ``k`` frames the track appears in; every
  other box is existing.
- :func:`av2_ap_by_range`: AV2 AP (mean over 0.5 / 1 / 2 / 4 m) per category and centre-distance bin, same
  ignore rule (av2 assignment over all ranges up to the last bin edge; a TP whose ground truth is outside the
  bin is ignored; an FP counts only in its own bin; ground truths count in their bin).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fsd.eval.av2 import assign_av2, average_precision
from fsd.eval.io import Av2Table, WaymoTable, waymo_tables_from_frames
from fsd.eval.waymo import (
    SCORE_CUTOFFS,
    WaymoMetric,
    active_counts,
    matched_sums,
    mean_average_precision,
    pr_curves,
    prepare,
)
from fsd.structures.batch import Detections
from fsd.structures.classes import AV2_COMPETITION_CATEGORIES, WAYMO_TYPES
from fsd.structures.frame import Frame

LENGTH_BINS_M: tuple[tuple[float, float], ...] = ((0.0, 4.0), (4.0, 8.0), (8.0, 12.0), (12.0, float("inf")))
AV2_RANGE_BINS_M: tuple[tuple[float, float], ...] = (
    (0.0, 50.0),
    (50.0, 100.0),
    (100.0, 150.0),
    (150.0, 200.0),
)


def bin_name(lo: float, hi: float) -> str:
    """``[0, 4)`` / ``[12, +inf)`` (integers printed without decimals)."""

    def fmt(v: float) -> str:
        return "+inf" if np.isinf(v) else (f"{v:g}")

    return f"[{fmt(lo)}, {fmt(hi)})"


def _in_bin(values: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.bool_]:
    return (values >= lo) & (values < hi)


def vehicle_length_ap(
    gt: WaymoTable, pred: WaymoTable, bins: Sequence[tuple[float, float]] = LENGTH_BINS_M
) -> dict[str, WaymoMetric]:
    """AP / APH of vehicles per length bin, LEVEL_1 and LEVEL_2: ``VEHICLE_LENGTH_[4, 8)_LEVEL_2`` -> metric.

    gt, pred: Waymo tables (all types; only vehicles are used). Lengths in metres (box ``length``).
    """
    prep = prepare(gt, pred)
    veh_g, veh_p = prep.g_type == 1, prep.p_type == 1
    e = prep.edges
    on = veh_p[e.pred] & veh_g[e.gt]
    p_shard = np.zeros(len(prep.p_type), np.int64)
    out: dict[str, WaymoMetric] = {}
    for lo, hi in bins:
        g_in = veh_g & _in_bin(prep.g_box[:, 3], lo, hi)
        p_in = veh_p & _in_bin(prep.p_box[:, 3], lo, hi) & ~prep.p_nlz
        gi, pi = e.gt[on], e.pred[on]
        values = np.stack(
            [
                g_in[gi].astype(float),
                g_in[gi] * e.accuracy[on].astype(np.float64),
                p_in[pi].astype(float),
                (g_in[gi] & (prep.g_level[gi] <= 1)).astype(float),
            ]
        )
        sub = type(e)(pi, gi, e.weight[on], e.accuracy[on])
        tp, sum_ha, matched_p_in, matched_l1 = matched_sums(
            sub, values, p_shard, prep.n_active, len(prep.p_type), len(prep.g_type), 1
        )[:, 0]
        fp = active_counts(p_shard, prep.n_active, p_in, 1)[0] - matched_p_in
        for lv in (1, 2):
            n_gt = float((g_in & (prep.g_level <= lv)).sum())
            fn = n_gt - (matched_l1 if lv == 1 else tp)
            prec, prec_ha, rec = pr_curves(tp, sum_ha, fp, fn)
            out[f"VEHICLE_LENGTH_{bin_name(lo, hi)}_LEVEL_{lv}"] = WaymoMetric(
                mean_average_precision(prec, rec), mean_average_precision(prec_ha, rec), prec, rec, prec_ha
            )
    return out


def vehicle_length_breakdown(
    frames: Sequence[Frame],
    detections: Sequence[Detections],
    bins: Sequence[tuple[float, float]] = LENGTH_BINS_M,
    class_to_type: Mapping[str, int] | None = None,
) -> dict[str, dict[str, float]]:
    """:func:`vehicle_length_ap` of frames (GT) and their detections as JSON: name -> {"AP", "APH"}.

    Empty when there is no ground truth. Class names map to Waymo types as in ``waymo_tables_from_frames``.
    """
    gt, pred = waymo_tables_from_frames(frames, detections, class_to_type)
    if len(gt) == 0:
        return {}
    return {name: m.to_json() for name, m in vehicle_length_ap(gt, pred, bins).items()}


@dataclass(frozen=True)
class Recall:
    """Recall (TP / objects) of one group at one score cutoff; ``num_objects`` ground truths in the group."""

    recall: float
    num_objects: int

    def to_json(self) -> dict[str, float]:
        return {"recall": self.recall, "num_objects": float(self.num_objects)}


def emerging_mask(
    track_id: NDArray[np.str_],
    sequence_id: NDArray[np.str_],
    timestamp: NDArray[np.int64],
    k: int | None = None,
) -> NDArray[np.bool_]:
    """(N,) bool: which ground-truth boxes are emerging (module docstring). Inputs (N,), one per GT box.

    The first frame of a sequence is its smallest ``timestamp`` among the given boxes.
    """
    n = len(track_id)
    if not (len(sequence_id) == len(timestamp) == n):
        raise ValueError(f"track_id, sequence_id, timestamp must have one entry per box ({n})")
    out = np.zeros(n, bool)
    seq_keys, seq_idx = np.unique(np.asarray(sequence_id, str), return_inverse=True)
    first_of_seq = np.full(len(seq_keys), np.iinfo(np.int64).max)
    np.minimum.at(first_of_seq, seq_idx, timestamp)
    tracks = np.char.add(np.char.add(np.asarray(sequence_id, str), "/"), np.asarray(track_id, str))
    t_keys, t_idx = np.unique(tracks, return_inverse=True)
    first_of_track = np.full(len(t_keys), np.iinfo(np.int64).max)
    np.minimum.at(first_of_track, t_idx, timestamp)
    emerging_track = first_of_track[t_idx] > first_of_seq[seq_idx]
    if k is None:
        return emerging_track
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    # Rank of each box among its track's appearances (0 = first frame the track appears in).
    order = np.lexsort((timestamp, t_idx))
    rank = np.empty(n, np.int64)
    starts = np.r_[0, np.flatnonzero(np.diff(t_idx[order])) + 1]
    counts = np.diff(np.r_[starts, n])
    rank[order] = np.arange(n) - np.repeat(starts, counts)
    out = emerging_track & (rank < k)
    return out


def emerging_recall(
    gt: WaymoTable,
    pred: WaymoTable,
    track_id: NDArray[np.str_],
    sequence_id: NDArray[np.str_],
    timestamp: NDArray[np.int64] | None = None,
    k: int | None = None,
    score_cutoff: float = 0.0,
) -> dict[str, Recall]:
    """Recall of emerging / existing ground truths per type: ``EMERGING_TYPE_VEHICLE`` -> Recall, ...

    track_id, sequence_id, timestamp: (N,) per row of ``gt`` (timestamp defaults to ``gt.frame_id``).
    Matching is the official Waymo one at ``score_cutoff`` (one of 0.00, 0.01, ..., 1.0); 0-point GTs dropped.
    """
    ts = gt.frame_id if timestamp is None else np.asarray(timestamp, np.int64)
    emerging_all = emerging_mask(np.asarray(track_id, str), np.asarray(sequence_id, str), ts, k)
    idx = int(np.searchsorted(SCORE_CUTOFFS, np.float32(score_cutoff)))
    if idx >= len(SCORE_CUTOFFS) or SCORE_CUTOFFS[idx] != np.float32(score_cutoff):
        raise ValueError(f"score_cutoff {score_cutoff} is not one of the Waymo cutoffs 0.00, 0.01, ..., 1.0")
    prep = prepare(gt, pred)
    emerging = emerging_all[prep.g_index]
    group = 2 * (prep.g_type - 1) + (~emerging).astype(np.int64)  # (type, emerging=0 / existing=1)
    e = prep.edges
    values = np.zeros((8, len(e.gt)))
    values[group[e.gt], np.arange(len(e.gt))] = 1.0
    matched = matched_sums(e, values, prep.p_type - 1, prep.n_active, len(prep.p_type), len(prep.g_type), 4)
    matched_at = matched[:, :, idx].sum(axis=1)
    total = np.bincount(group, minlength=8)
    out: dict[str, Recall] = {}
    for t, name in WAYMO_TYPES.items():
        for j, kind in enumerate(("EMERGING", "EXISTING")):
            g = 2 * (t - 1) + j
            out[f"{kind}_TYPE_{name}"] = Recall(
                float(matched_at[g] / total[g]) if total[g] else 0.0, int(total[g])
            )
    return out


def av2_ap_by_range(
    gt: Av2Table,
    pred: Av2Table,
    bins: Sequence[tuple[float, float]] = AV2_RANGE_BINS_M,
    categories: Sequence[str] = AV2_COMPETITION_CATEGORIES,
    max_detections_per_category: int = 100,
    dataset_dir: str | Path | None = None,
) -> dict[str, dict[str, float]]:
    """AV2 AP per range bin: ``{"[50, 100)": {"REGULAR_VEHICLE": ap, ..., "AVERAGE": mean}}``.

    ``AVERAGE`` is the mean over the categories that have ground truth in the bin (unlike av2's
    ``AVERAGE_METRICS`` over all 26). Range is the 3D centre distance from the ego origin, metres.
    """
    max_range = max(hi for _, hi in bins)
    asg = assign_av2(gt, pred, categories, max_range, max_detections_per_category, dataset_dir)
    g_range = np.linalg.norm(gt.translation, axis=1)
    p_range = np.linalg.norm(pred.translation, axis=1)
    out: dict[str, dict[str, float]] = {}
    for lo, hi in bins:
        g_in = asg.g_evaluated & _in_bin(g_range, lo, hi)
        per_cat: dict[str, float] = {}
        for cat in categories:
            num_gts = int((g_in & (gt.category == cat)).sum())
            if num_gts == 0:
                continue
            rows = asg.ranked[(pred.category[asg.ranked] == cat) & asg.p_evaluated[asg.ranked]]
            aps = []
            for i in range(len(asg.thresholds)):
                tp = asg.p_tp[rows, i]
                gt_in = np.zeros(len(rows), bool)
                has = asg.p_gt[rows] >= 0
                gt_in[has] = g_in[asg.p_gt[rows][has]]
                counted = np.where(tp, gt_in, _in_bin(p_range[rows], lo, hi))
                aps.append(average_precision(tp[counted], num_gts) if counted.any() else 0.0)
            per_cat[cat] = float(np.mean(aps))
        per_cat["AVERAGE"] = float(np.mean(list(per_cat.values()))) if per_cat else 0.0
        out[bin_name(lo, hi)] = per_cat
    return out
