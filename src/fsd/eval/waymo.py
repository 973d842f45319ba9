"""Waymo Open Dataset 3D detection AP / APH at LEVEL_1 and LEVEL_2, reproducing the official metric op.

Rules (each with its source in ``docs/metrics.md``):

- ground truths with ``num_points == 0`` are dropped; difficulty is the stored one, else
  ``num_points <= 5`` is LEVEL_2 and otherwise LEVEL_1;
- boxes are float32 (the op reads float tensors); IoU is the rotated 3D IoU (BEV polygon intersection x z
  overlap / union of volumes), 0 when a dimension is <= 0.01 m or >= 1e6 m or the types differ;
- a prediction can match a ground truth of its type when IoU >= 0.7 (vehicle) / 0.5 (pedestrian, sign,
  cyclist);
- per frame, per breakdown shard and per score cutoff (0.00, 0.01, ..., 0.99, 1.0; score >= cutoff) the
  predictions are matched to the ground truths by the Hungarian algorithm maximising the sum of
  ``round(IoU * 1e6)`` over valid pairs;
- TP: matched prediction (whatever the ground truth's level); FP: unmatched prediction without
  ``overlap_with_nlz``; FN at level L: unmatched ground truth of level <= L; APH weights a TP by
  ``1 - |heading error| / pi``;
- precision / recall per cutoff (precision 1 where recall is 0), then the official envelope (running max
  from high recall, gaps wider than 0.05 filled) and trapezoid integration, in float32 like the op.

Breakdowns: OBJECT_TYPE (by type) and RANGE (by type x centre distance ``sqrt(x^2 + y^2 + z^2)`` in [0, 30),
[30, 50), [50, +inf); predictions and ground truths are both sharded by their own centre), each at LEVEL_1 and
LEVEL_2, named as the op names them (``OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1``,
``RANGE_TYPE_SIGN_[30, 50)_LEVEL_2``).

Speed: the per-cutoff Hungarian matching is computed exactly but only where it can change: valid (IoU >=
threshold) pairs form a bipartite graph; a connected component with one edge matches for every cutoff up
to the prediction's score (vectorised), and a larger component is solved once per distinct active set of
its predictions.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from fsd.eval.io import WaymoTable
from fsd.ops.iou3d import iou_3d_aligned
from fsd.structures.classes import WAYMO_TYPES

log = logging.getLogger(__name__)

IOU_THRESHOLDS: dict[int, float] = {1: 0.7, 2: 0.5, 3: 0.5, 4: 0.5}
# The cutoffs are float32 in the op's config proto; a prediction counts at a cutoff when score >= cutoff.
SCORE_CUTOFFS: NDArray[np.float32] = np.array([i * 0.01 for i in range(100)] + [1.0], dtype=np.float32)
RANGE_EDGES_M = (30.0, 50.0)
RANGE_NAMES = ("[0, 30)", "[30, 50)", "[50, +inf)")
MAX_RECALL_DELTA = np.float32(0.05)
LEVELS = (1, 2)
_MIN_BOX_DIM, _MAX_BOX_DIM, _MAX_IOU = 1e-2, 1e6, 1_000_000


@dataclass(frozen=True)
class WaymoMetric:
    """AP and APH of one breakdown shard at one difficulty level, with the per-cutoff P/R behind them.

    precisions, recalls, precisions_ha: (101,) float32, one per score cutoff (``SCORE_CUTOFFS``).
    """

    ap: float
    aph: float
    precisions: NDArray[np.float32] = field(repr=False, default_factory=lambda: np.zeros(0, np.float32))
    recalls: NDArray[np.float32] = field(repr=False, default_factory=lambda: np.zeros(0, np.float32))
    precisions_ha: NDArray[np.float32] = field(repr=False, default_factory=lambda: np.zeros(0, np.float32))

    def to_json(self) -> dict[str, float]:
        return {"AP": float(self.ap), "APH": float(self.aph)}


def ground_truth_levels(gt: WaymoTable) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """(kept (N,) bool, level (N,) int64): 0-point boxes dropped; stored level, else <= 5 points is L2."""
    n = len(gt)
    pts = gt.num_points
    kept = np.ones(n, bool) if pts is None else pts > 0
    stored = np.zeros(n, np.int64) if gt.difficulty is None else gt.difficulty
    from_points = np.ones(n, np.int64) if pts is None else np.where(pts <= 5, 2, 1)
    return kept, np.where(stored > 0, stored, from_points)


def _normalize_angle(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wrap to [-pi, pi) exactly like the op's PositiveModulo-based NormalizeAngle (double)."""
    y = 2.0 * np.pi
    xm = x + np.pi
    modulo = xm - np.trunc(xm * (1.0 / y)) * y
    shifted = y + modulo
    out = np.where(modulo >= 0, modulo, np.where(shifted >= y, 0.0, shifted))
    return out - np.pi


def heading_accuracy(
    pred_heading: NDArray[np.float64], gt_heading: NDArray[np.float64]
) -> NDArray[np.float32]:
    """(E,) float32 ``1 - |wrapped heading error| / pi`` in [0, 1], with the op's float32 steps."""
    pd = _normalize_angle(pred_heading).astype(np.float32)
    gt = _normalize_angle(gt_heading).astype(np.float32)
    diff = np.abs(pd - gt)  # float32, as in the op
    diff = np.where(diff > np.pi, (2.0 * np.pi - diff.astype(np.float64)).astype(np.float32), diff)
    return np.clip(1.0 - diff.astype(np.float64) / np.pi, 0.0, 1.0).astype(np.float32)


def mean_average_precision(
    precisions: NDArray[np.float32],
    recalls: NDArray[np.float32],
    max_recall_delta: np.float32 = MAX_RECALL_DELTA,
) -> float:
    """The op's AP: max precision per recall, envelope from high recall with gaps > delta filled, trapezoids.

    precisions, recalls: (K,) float32, one per score cutoff. Computed in float32 like the op.
    """
    f32 = np.float32
    if len(precisions) == 0:
        return 0.0
    best: dict[float, np.float32] = {0.0: f32(1.0)}
    for p, r in zip(precisions.astype(np.float32), recalls.astype(np.float32)):
        best[float(r)] = max(best.get(float(r), f32(0.0)), p)
    keys = sorted(best)
    pr: list[tuple[np.float32, np.float32]] = []
    last_recall = f32(keys[0])
    max_precision = f32(0.0)
    gap = f32(max_recall_delta + f32(1e-6))
    for r in reversed(keys):
        r32 = f32(r)
        while f32(last_recall - r32) > gap:
            last_recall = f32(last_recall - max_recall_delta)
            pr.append((max_precision, last_recall))
        max_precision = max(best[r], max_precision)
        pr.append((max_precision, r32))
        last_recall = r32
    if len(pr) >= 2:
        pr[-1] = (pr[-2][0], pr[-1][1])
    ap = f32(0.0)
    for (p0, r0), (p1, r1) in zip(pr[:-1], pr[1:]):
        ap = f32(float(ap) + 0.5 * float(f32(r0 - r1)) * float(f32(p0 + p1)))
    return float(ap)


@dataclass(frozen=True)
class Edges:
    """Valid (IoU >= threshold) pred / GT pairs: indices (E,), quantized IoU (E,), heading accuracy (E,)."""

    pred: NDArray[np.int64]
    gt: NDArray[np.int64]
    weight: NDArray[np.int64]
    accuracy: NDArray[np.float32]


def valid_edges(
    gt_boxes: NDArray[np.float64],
    gt_type: NDArray[np.int64],
    gt_frame: NDArray[np.int64],
    pd_boxes: NDArray[np.float64],
    pd_type: NDArray[np.int64],
    pd_frame: NDArray[np.int64],
) -> Edges:
    """Same-frame, same-type pairs whose 3D IoU reaches the type's threshold (boxes float32-rounded)."""
    pi_list, gi_list = [], []
    g_order = np.argsort(gt_frame, kind="stable")
    p_order = np.argsort(pd_frame, kind="stable")
    g_frames, g_start = np.unique(gt_frame[g_order], return_index=True)
    p_frames, p_start = np.unique(pd_frame[p_order], return_index=True)
    g_bounds = dict(zip(g_frames.tolist(), zip(g_start.tolist(), [*g_start[1:].tolist(), len(g_order)])))
    p_bounds = dict(zip(p_frames.tolist(), zip(p_start.tolist(), [*p_start[1:].tolist(), len(p_order)])))
    g_radius = 0.5 * np.hypot(gt_boxes[:, 3], gt_boxes[:, 4])
    p_radius = 0.5 * np.hypot(pd_boxes[:, 3], pd_boxes[:, 4])
    for frame, (ps, pe) in p_bounds.items():
        if frame not in g_bounds:
            continue
        gs, ge = g_bounds[frame]
        gi, pi = g_order[gs:ge], p_order[ps:pe]
        gb, pb = gt_boxes[gi], pd_boxes[pi]
        # Cheap necessary conditions for a non-zero IoU: same type, BEV circumcircles and z extents overlap.
        d2 = (pb[:, None, 0] - gb[None, :, 0]) ** 2 + (pb[:, None, 1] - gb[None, :, 1]) ** 2
        near = d2 <= (p_radius[pi][:, None] + g_radius[gi][None, :]) ** 2
        near &= pd_type[pi][:, None] == gt_type[gi][None, :]
        near &= np.abs(pb[:, None, 2] - gb[None, :, 2]) <= 0.5 * (pb[:, None, 5] + gb[None, :, 5])
        a, b = np.nonzero(near)
        pi_list.append(pi[a])
        gi_list.append(gi[b])
    pred = np.concatenate(pi_list) if pi_list else np.zeros(0, np.int64)
    gt = np.concatenate(gi_list) if gi_list else np.zeros(0, np.int64)
    thresholds = np.array([0.0, *(IOU_THRESHOLDS[t] for t in sorted(IOU_THRESHOLDS))])
    # Necessary condition for IoU >= thr: intersection >= thr (Va + Vb) / (1 + thr); the axis-aligned BEV
    # bounding-box overlap times the z overlap bounds the intersection from above (margin for float32).
    pb, gb = pd_boxes[pred], gt_boxes[gt]
    thr = thresholds[gt_type[gt]] - 1e-6

    def half_extent(b: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        c, s = np.abs(np.cos(b[:, 6])), np.abs(np.sin(b[:, 6]))
        return 0.5 * (b[:, 3] * c + b[:, 4] * s), 0.5 * (b[:, 3] * s + b[:, 4] * c)

    (phx, phy), (ghx, ghy) = half_extent(pb), half_extent(gb)
    ox = np.minimum(pb[:, 0] + phx, gb[:, 0] + ghx) - np.maximum(pb[:, 0] - phx, gb[:, 0] - ghx)
    oy = np.minimum(pb[:, 1] + phy, gb[:, 1] + ghy) - np.maximum(pb[:, 1] - phy, gb[:, 1] - ghy)
    oz = np.minimum(pb[:, 2] + pb[:, 5] / 2, gb[:, 2] + gb[:, 5] / 2) - np.maximum(
        pb[:, 2] - pb[:, 5] / 2, gb[:, 2] - gb[:, 5] / 2
    )
    upper = np.clip(ox, 0, None) * np.clip(oy, 0, None) * np.clip(oz, 0, None)
    volumes = pb[:, 3:6].prod(axis=1) + gb[:, 3:6].prod(axis=1)
    maybe = upper * (1 + 1e-9) >= thr * volumes / (1 + thr)
    pred, gt = pred[maybe], gt[maybe]
    if len(pred):
        iou = iou_3d_aligned(torch.from_numpy(pd_boxes[pred]), torch.from_numpy(gt_boxes[gt])).numpy()
    else:
        iou = np.zeros(0)
    dims = np.concatenate([pd_boxes[pred, 3:6], gt_boxes[gt, 3:6]], axis=1)
    iou = np.where(((dims <= _MIN_BOX_DIM) | (dims >= _MAX_BOX_DIM)).any(axis=1), 0.0, np.clip(iou, 0.0, 1.0))
    iou32 = iou.astype(np.float32)
    ok = iou32 >= thresholds.astype(np.float32)[gt_type[gt]]
    pred, gt, iou32 = pred[ok], gt[ok], iou32[ok]
    weight = np.floor(iou32.astype(np.float64) * np.float32(_MAX_IOU).astype(np.float32) + 0.5).astype(
        np.int64
    )
    acc = heading_accuracy(pd_boxes[pred, 6], gt_boxes[gt, 6])
    return Edges(pred.astype(np.int64), gt.astype(np.int64), weight, acc)


def matched_sums(
    edges: Edges,
    edge_values: NDArray[np.float64],
    pd_shard: NDArray[np.int64],
    n_active: NDArray[np.int64],
    n_pd: int,
    n_gt: int,
    n_shards: int,
) -> NDArray[np.float64]:
    """Sum of ``edge_values`` over the Hungarian-matched pairs, per shard and score cutoff.

    edges: valid pairs (each inside one shard); edge_values: (C, E) what a pair adds when it is matched;
    pd_shard: (n_pd,) shard of each prediction; n_active: (n_pd,) number of cutoffs the prediction passes.
    Returns (C, n_shards, K) float64, K = len(SCORE_CUTOFFS).
    """
    k = len(SCORE_CUTOFFS)
    n_val = edge_values.shape[0]
    diff = np.zeros((n_val, n_shards, k + 1))
    if len(edges.pred) == 0:
        return diff[:, :, :k]
    graph = coo_matrix((np.ones(len(edges.pred)), (edges.pred, n_pd + edges.gt)), shape=(n_pd + n_gt,) * 2)
    _, label = connected_components(graph, directed=False)
    comp = label[edges.pred]
    n_comp = int(label.max()) + 1
    # Distinct predictions / ground truths per component (nodes are counted once each).
    preds_per = np.bincount(label[np.unique(edges.pred)], minlength=n_comp)
    gts_per = np.bincount(label[n_pd + np.unique(edges.gt)], minlength=n_comp)
    size = n_shards * (k + 1)

    def add(edge_idx: NDArray[np.int64], lo: NDArray[np.int64], hi: NDArray[np.int64]) -> None:
        """Edge ``edge_idx[i]`` is matched for the cutoff indices [lo[i], hi[i]) (difference arrays)."""
        shard = pd_shard[edges.pred[edge_idx]] * (k + 1)
        for c in range(n_val):
            v = edge_values[c, edge_idx]
            diff[c] += np.bincount(shard + lo, v, size).reshape(n_shards, k + 1)
            diff[c] -= np.bincount(shard + hi, v, size).reshape(n_shards, k + 1)

    # One prediction, one or more ground truths: it takes its best ground truth at every cutoff it passes.
    star_p = np.flatnonzero(preds_per[comp] == 1)
    if len(star_p):
        o = star_p[np.lexsort((-edges.weight[star_p], comp[star_p]))]
        first = np.r_[True, comp[o][1:] != comp[o][:-1]]
        best = o[first]
        add(best, np.zeros(len(best), np.int64), n_active[edges.pred[best]])
    # One ground truth, several predictions: as the cutoff rises predictions drop out (lowest n_active
    # first) and the ground truth goes to the best remaining one. Sort each component by n_active
    # descending; position i is the active set for cutoffs [n_active of the next position, n_active[i]);
    # its match is the running best weight (first one on ties).
    star_g = np.flatnonzero((gts_per[comp] == 1) & (preds_per[comp] > 1))
    if len(star_g):
        o = star_g[np.lexsort((-n_active[edges.pred[star_g]], comp[star_g]))]
        c_o = comp[o]
        new_comp = np.r_[True, c_o[1:] != c_o[:-1]]
        pos = np.arange(len(o)) - np.maximum.accumulate(np.where(new_comp, np.arange(len(o)), 0))
        # Running argmax of the weight within each component, earliest position on ties.
        key = (c_o.astype(np.int64) << 41) | (edges.weight[o].astype(np.int64) << 20) | ((1 << 20) - 1 - pos)
        run = np.maximum.accumulate(key)
        best_pos = (1 << 20) - 1 - (run & ((1 << 20) - 1))
        start = np.flatnonzero(new_comp)
        best = o[start[np.cumsum(new_comp) - 1] + best_pos]
        hi = n_active[edges.pred[o]]
        last = np.r_[c_o[1:] != c_o[:-1], True]
        lo = np.where(last, 0, np.r_[hi[1:], 0])
        add(best, lo, hi)

    # General components (several predictions and several ground truths): one exact assignment per
    # distinct set of active predictions.
    multi = np.flatnonzero((preds_per[comp] > 1) & (gts_per[comp] > 1))
    order = multi[np.argsort(comp[multi], kind="stable")]
    bounds = np.flatnonzero(np.diff(comp[order])) + 1
    for idx in np.split(order, bounds) if len(order) else []:
        preds, p_local = np.unique(edges.pred[idx], return_inverse=True)
        gts, g_local = np.unique(edges.gt[idx], return_inverse=True)
        w = np.zeros((len(preds), len(gts)), np.int64)
        edge_of = np.full((len(preds), len(gts)), -1, np.int64)
        w[p_local, g_local] = edges.weight[idx]
        edge_of[p_local, g_local] = idx
        s_comp = int(pd_shard[preds[0]])
        act = n_active[preds]
        levels = sorted(set(act.tolist()), reverse=True)
        for j, d in enumerate(levels):
            lo_level = levels[j + 1] if j + 1 < len(levels) else 0
            rows = np.flatnonzero(act >= d)
            sub = w[rows]
            r, c = linear_sum_assignment(sub, maximize=True)
            keep = sub[r, c] > 0
            v = edge_values[:, edge_of[rows[r[keep]], c[keep]]].sum(axis=1)
            diff[:, s_comp, lo_level] += v
            diff[:, s_comp, d] -= v
    return np.cumsum(diff, axis=2)[:, :, :k]


def active_counts(
    pd_shard: NDArray[np.int64], n_active: NDArray[np.int64], counted: NDArray[np.bool_], n_shards: int
) -> NDArray[np.float64]:
    """(n_shards, K) number of ``counted`` predictions of each shard passing each score cutoff."""
    k = len(SCORE_CUTOFFS)
    size, s = n_shards * (k + 1), pd_shard[counted]
    act = np.bincount(s * (k + 1), None, size) - np.bincount(s * (k + 1) + n_active[counted], None, size)
    return np.cumsum(act.reshape(n_shards, k + 1), axis=1)[:, :k]


def pr_curves(
    tp: NDArray[np.float64], sum_ha: NDArray[np.float64], fp: NDArray[np.float64], fn: NDArray[np.float64]
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """(precision, precision_ha, recall) per cutoff as the op computes them (float32, p = 1 at recall 0)."""
    f32 = np.float32
    tp_fp, tp_fn = tp + fp, tp + fn
    with np.errstate(divide="ignore", invalid="ignore"):
        prec = np.where(tp_fp > 0, tp.astype(f32) / tp_fp.astype(f32), f32(0)).astype(f32)
        prec_ha = np.where(tp_fp > 0, sum_ha.astype(f32) / tp_fp.astype(f32), f32(0)).astype(f32)
        rec = np.where(tp_fn > 0, tp.astype(f32) / tp_fn.astype(f32), f32(0)).astype(f32)
    prec = np.where(rec == 0, f32(1), prec).astype(f32)
    prec_ha = np.where(rec == 0, f32(1), prec_ha).astype(f32)
    return prec, prec_ha, rec


@dataclass(frozen=True)
class Prepared:
    """Inputs as the op sees them: kept ground truths (0-point boxes dropped), float32-rounded boxes.

    g_index (G,) rows of the original GT table; g_box (G, 7); g_type, g_frame, g_level (G,);
    p_box (P, 7); p_type, p_frame (P,); p_nlz (P,) bool; n_active (P,) cutoffs passed; edges: valid pairs.
    """

    g_index: NDArray[np.int64]
    g_box: NDArray[np.float64]
    g_type: NDArray[np.int64]
    g_frame: NDArray[np.int64]
    g_level: NDArray[np.int64]
    p_box: NDArray[np.float64]
    p_type: NDArray[np.int64]
    p_frame: NDArray[np.int64]
    p_nlz: NDArray[np.bool_]
    n_active: NDArray[np.int64]
    edges: Edges


def prepare(gt: WaymoTable, pred: WaymoTable) -> Prepared:
    """Validate, apply the ground-truth rules, round boxes to float32 and find the valid pairs."""
    if pred.score is None or pred.overlap_with_nlz is None:
        raise KeyError(f"{pred.source}: prediction table has no column 'score'")
    if len(gt) == 0:
        raise ValueError(f"{gt.source}: the ground-truth table is empty; nothing to evaluate")
    if len(pred) == 0:
        warnings.warn(f"{pred.source}: no predictions; every AP is 0", RuntimeWarning, stacklevel=3)
    kept, level = ground_truth_levels(gt)
    if (~kept).any():
        log.info("dropped %d ground truths with 0 points", int((~kept).sum()))
    g_box = gt.boxes[kept].astype(np.float32).astype(np.float64)
    p_box = pred.boxes.astype(np.float32).astype(np.float64)
    g_type, g_frame = gt.type[kept], gt.frame_id[kept]
    n_active = np.searchsorted(SCORE_CUTOFFS, pred.score.astype(np.float32), side="right").astype(np.int64)
    edges = valid_edges(g_box, g_type, g_frame, p_box, pred.type, pred.frame_id)
    return Prepared(
        np.flatnonzero(kept),
        g_box,
        g_type,
        g_frame,
        level[kept],
        p_box,
        pred.type,
        pred.frame_id,
        pred.overlap_with_nlz,
        n_active,
        edges,
    )


def evaluate_waymo(gt: WaymoTable, pred: WaymoTable) -> dict[str, WaymoMetric]:
    """AP / APH of every OBJECT_TYPE and RANGE breakdown shard at LEVEL_1 and LEVEL_2 (32 entries).

    gt: ground-truth table (``difficulty`` / ``num_points`` optional); pred: prediction table (``score``).
    Raises ValueError for an empty ground truth; warns and returns zero AP for empty predictions.
    """
    prep = prepare(gt, pred)
    g_box, g_type, g_level, p_box, p_type = prep.g_box, prep.g_type, prep.g_level, prep.p_box, prep.p_type
    p_nlz, n_active, edges = prep.p_nlz, prep.n_active, prep.edges

    def range_bin(boxes: NDArray[np.float64]) -> NDArray[np.int64]:
        dist = np.sqrt((boxes[:, :3] ** 2).sum(axis=1))
        return np.searchsorted(np.array(RANGE_EDGES_M), dist, side="right").astype(np.int64)

    types = sorted(WAYMO_TYPES)
    generators = {
        "OBJECT_TYPE": (g_type - 1, p_type - 1, [f"OBJECT_TYPE_TYPE_{WAYMO_TYPES[t]}" for t in types]),
        "RANGE": (
            3 * (g_type - 1) + range_bin(g_box),
            3 * (p_type - 1) + range_bin(p_box),
            [f"RANGE_TYPE_{WAYMO_TYPES[t]}_{r}" for t in types for r in RANGE_NAMES],
        ),
    }
    out: dict[str, WaymoMetric] = {}
    for g_shard, p_shard, names in generators.values():
        n_shards = len(names)
        inside = p_shard[edges.pred] == g_shard[edges.gt]
        sub = Edges(edges.pred[inside], edges.gt[inside], edges.weight[inside], edges.accuracy[inside])
        values = np.stack(
            [
                np.ones(len(sub.pred)),
                sub.accuracy.astype(np.float64),
                (~p_nlz[sub.pred]).astype(float),
                (g_level[sub.gt] <= 1).astype(float),
            ]
        )
        tp, sum_ha, matched_non_nlz, matched_l1 = matched_sums(
            sub, values, p_shard, n_active, len(pred), len(g_box), n_shards
        )
        fp = active_counts(p_shard, n_active, ~p_nlz, n_shards) - matched_non_nlz
        for s, name in enumerate(names):
            for lv in LEVELS:
                n_gt = float(((g_shard == s) & (g_level <= lv)).sum())
                fn = n_gt - (matched_l1[s] if lv == 1 else tp[s])
                prec, prec_ha, rec = pr_curves(tp[s], sum_ha[s], fp[s], fn)
                out[f"{name}_LEVEL_{lv}"] = WaymoMetric(
                    mean_average_precision(prec, rec),
                    mean_average_precision(prec_ha, rec),
                    prec,
                    rec,
                    prec_ha,
                )
    return out


def metrics_to_json(metrics: dict[str, WaymoMetric]) -> dict[str, dict[str, float]]:
    """The CLI's JSON: breakdown name -> {"AP": float, "APH": float}."""
    return {name: m.to_json() for name, m in metrics.items()}
