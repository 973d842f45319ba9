"""Argoverse 2 3D detection metrics (AP, ATE, ASE, AOE, CDS), reproducing ``av2.evaluation.detection`` 0.3.x.

Rules (sources in ``docs/metrics.md``), per sweep and category:

- detections are ranked by score (``np.argsort(-score)``, as av2); a detection is evaluated when its centre is
  within ``max_range_m`` (3D Euclidean norm, strict ``<``) and it is among the first
  ``max_detections_per_category`` (100) such detections; a ground truth is evaluated when within range and
  ``num_interior_pts > 0``; optionally both must have a cuboid vertex inside the map's region of interest;
- every evaluated detection is assigned to its nearest evaluated ground truth (3D centre distance); a ground
  truth's candidate is the highest-ranked detection assigned to it, a TP at threshold t when its distance < t
  (t in 0.5, 1, 2, 4 m); every other detection is an FP;
- over the whole set, detections of a category are sorted by score (stable), precision
  ``cum_tp / (cum_tp + cum_fp + eps)`` is made monotone (running max from high recall), sampled at 101
  recalls in [0, 1] by linear interpolation (0 beyond the last recall), and averaged; AP is the mean over
  thresholds;
- ATE (3D centre distance), ASE (``1 - prod(min(dims)) / prod(max(dims))``) and AOE (absolute wrapped yaw
  error) are averaged over the TPs at 2 m (defaults 2 m, 1, pi without TPs); CDS = AP * mean(1 - ATE / 2,
  1 - ASE, 1 - AOE / pi);
- a category without evaluated ground truth gets AP 0, ATE 2, ASE 1, AOE pi, CDS 0; ``AVERAGE_METRICS`` is the
  plain mean over the evaluated category list (26 competition categories by default).

Region-of-interest filtering (``dataset_dir``) rebuilds av2's ROI raster from the log's vector map without
av2: drivable-area polygons filled at 10 px / m with PIL (as av2 does), dilated by 5 m exactly (see
``RoiRaster``); it is pixel-identical to av2's raster on the shared log.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.feather as feather
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from fsd.eval.io import Av2Table
from fsd.structures.classes import AV2_COMPETITION_CATEGORIES

AFFINITY_THRESHOLDS_M = (0.5, 1.0, 2.0, 4.0)
TP_THRESHOLD_M = 2.0
NUM_RECALL_SAMPLES = 101
MAX_RANGE_M = 150.0
MAX_DETECTIONS_PER_CATEGORY = 100
_EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class Av2Metric:
    """Summary of one category (or the average): AP in [0, 1], ATE metres, ASE in [0, 1], AOE radians, CDS."""

    ap: float
    ate: float
    ase: float
    aoe: float
    cds: float

    def to_json(self) -> dict[str, float]:
        return {"AP": self.ap, "ATE": self.ate, "ASE": self.ase, "AOE": self.aoe, "CDS": self.cds}


def yaw_from_quat(quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N,) yaw: z of the extrinsic xyz Euler angles (av2's ``mat_to_xyz(quat_to_mat(q))[..., 2]``)."""
    if len(quat_wxyz) == 0:
        return np.zeros(0)
    mat = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    return np.asarray(Rotation.from_matrix(mat).as_euler("xyz", degrees=False)[:, 2])


def wrap_angles(angles: NDArray[np.float64], period: float = np.pi) -> NDArray[np.float64]:
    """Absolute angle error mapped to [0, pi) as av2's ``wrap_angles``."""
    angles = np.abs(angles)
    divs, mods = np.divmod(angles, period)
    return np.where(divs != 0, period - mods, angles)


def average_precision(tps: NDArray[np.bool_], num_gts: int, num_samples: int = NUM_RECALL_SAMPLES) -> float:
    """AP of detections ``tps`` (K,) bool ranked by score against ``num_gts`` ground truths (VOC envelope)."""
    cum_tp = np.cumsum(tps)
    cum_fp = np.cumsum(~tps)
    precision = cum_tp / (cum_tp + cum_fp + _EPS)
    recall = cum_tp / num_gts
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    sampled = np.interp(np.linspace(0, 1, num_samples, endpoint=True), recall, precision, right=0)
    return float(np.mean(sampled))


def _cuboid_vertices(
    translation: NDArray[np.float64], dims: NDArray[np.float64], quat_wxyz: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(N, 8, 3) cuboid corners in the frame of ``translation``."""
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], float) / 2.0
    rot = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    local = signs[None] * dims[:, None, :]
    return np.einsum("nij,nkj->nki", rot, local) + translation[:, None, :]


RASTER_SCALE = 1 / 0.1  # av2's ONLINE_RASTER_RESOLUTION_SCALE: 10 pixels per metre
ROI_DILATION_PX = 5.0 * RASTER_SCALE  # av2's ROI_ISOCONTOUR_GRID: drivable area dilated by 5 m


@dataclass(frozen=True)
class RoiRaster:
    """av2's ROI raster of one log map, queried exactly without building the dilated image.

    drivable: (H, W) uint8 drivable-area mask at 10 px / m (PIL polygon fill + outline, as av2 rasterises it);
    origin: (x_min, y_min) city metres of pixel (0, 0); boundary: cKDTree of drivable pixels with a
    non-drivable 4-neighbour. A pixel is in the ROI when its Euclidean pixel distance to the drivable area is
    <= 50 (av2 dilates with OpenCV's exact distance transform); the nearest drivable pixel of an outside pixel
    is always a boundary pixel, so the tree answers exactly.
    """

    drivable: NDArray[np.uint8]
    origin: tuple[int, int]
    boundary: cKDTree

    @staticmethod
    def from_map_dir(map_dir: Path) -> RoiRaster:
        files = sorted(map_dir.glob("log_map_archive_*.json"))
        if not files:
            raise FileNotFoundError(f"{map_dir}: no log_map_archive_*.json vector map")
        areas = json.loads(files[0].read_text()).get("drivable_areas")
        if not areas:
            raise ValueError(f"{files[0]}: no 'drivable_areas' in the vector map")
        polys = [np.array([[v["x"], v["y"]] for v in a["area_boundary"]], float) for a in areas.values()]
        pts = np.concatenate(polys)
        x_min, y_min = math.floor(pts[:, 0].min()), math.floor(pts[:, 1].min())
        x_max, y_max = math.ceil(pts[:, 0].max()), math.ceil(pts[:, 1].max())
        h, w = int((y_max - y_min + 1) * RASTER_SCALE), int((x_max - x_min + 1) * RASTER_SCALE)
        from PIL import Image, ImageDraw  # matplotlib's dependency; only needed for ROI filtering

        img = Image.new("L", size=(w, h), color=0)
        draw = ImageDraw.Draw(img)
        for p in polys:
            q = np.round((p - np.array([x_min, y_min])) * RASTER_SCALE).astype(np.int32)
            draw.polygon([(int(x), int(y)) for x, y in q], outline=1, fill=1)
        da = np.asarray(img, dtype=np.uint8)
        pad = np.pad(da, 1, constant_values=1)  # outside the image is not "non-drivable" for a neighbour test
        interior = pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
        by, bx = np.nonzero(da & (1 - interior))
        return RoiRaster(da, (x_min, y_min), cKDTree(np.column_stack([bx, by]).astype(float)))

    def contains(self, xy_city: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N,) bool for (N, 2) city coordinates (metres): av2's ``get_raster_layer_points_boolean(ROI)``."""
        pix = ((xy_city - np.array(self.origin, float)) * RASTER_SCALE).astype(np.int64)
        h, w = self.drivable.shape
        valid = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
        out = np.zeros(len(pix), bool)
        vi = np.flatnonzero(valid)
        on_da = self.drivable[pix[vi, 1], pix[vi, 0]] == 1
        out[vi[on_da]] = True
        rest = vi[~on_da]
        if len(rest) and self.boundary.n:
            d, _ = self.boundary.query(
                pix[rest].astype(float), k=1, distance_upper_bound=ROI_DILATION_PX + 0.5
            )
            out[rest] = np.asarray(d) <= ROI_DILATION_PX + 1e-9  # squared distances are integers
        return out


def read_city_poses(log_dir: Path) -> dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """timestamp_ns -> (rotation (3, 3), translation (3,)) of city_SE3_egovehicle.feather."""
    path = log_dir / "city_SE3_egovehicle.feather"
    if not path.exists():
        raise FileNotFoundError(f"no ego poses: {path}")
    t = feather.read_table(path)
    cols = {
        c: t.column(c).to_numpy() for c in ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
    }
    rot = Rotation.from_quat(np.column_stack([cols["qx"], cols["qy"], cols["qz"], cols["qw"]])).as_matrix()
    trans = np.column_stack([cols["tx_m"], cols["ty_m"], cols["tz_m"]])
    return {int(ts): (rot[i], trans[i]) for i, ts in enumerate(cols["timestamp_ns"])}


class RoiFilter:
    """Region-of-interest test from each log's map, as av2's ``compute_objects_in_roi_mask``.

    ``mask(table)`` -> (N,) bool: True when any cuboid vertex lies in the ROI raster. Needs
    ``<dataset_dir>/<log_id>/map/log_map_archive_*.json`` and ``city_SE3_egovehicle.feather``; not av2.
    """

    def __init__(self, dataset_dir: str | Path) -> None:
        self._root = Path(dataset_dir)
        if not self._root.is_dir():
            raise FileNotFoundError(f"dataset directory not found: {self._root}")
        self._cache: dict[
            str, tuple[RoiRaster, dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]]
        ] = {}

    def _log(
        self, log_id: str
    ) -> tuple[RoiRaster, dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]]:
        if log_id not in self._cache:
            log_dir = self._root / log_id
            if not (log_dir / "map").is_dir():
                raise FileNotFoundError(f"log {log_id}: no map folder under {log_dir}")
            self._cache[log_id] = (RoiRaster.from_map_dir(log_dir / "map"), read_city_poses(log_dir))
        return self._cache[log_id]

    def mask(self, table: Av2Table) -> NDArray[np.bool_]:
        out = np.zeros(len(table), bool)
        keys = np.char.add(np.char.add(table.log_id, ":"), table.timestamp_ns.astype(str))
        for key in np.unique(keys):
            rows = np.flatnonzero(keys == key)
            log_id, ts = str(key).rsplit(":", 1)
            raster, poses = self._log(log_id)
            if int(ts) not in poses:
                raise KeyError(f"log {log_id}: no ego pose at timestamp_ns {ts}")
            rot, trans = poses[int(ts)]
            verts = _cuboid_vertices(table.translation[rows], table.dims[rows], table.quat_wxyz[rows])
            city = verts.reshape(-1, 3) @ rot.T + trans
            out[rows] = raster.contains(city[:, :2]).reshape(-1, 8).any(axis=1)
        return out


def _group_bounds(keys: Sequence[NDArray[np.generic]]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Stable lexicographic order of rows by ``keys`` (first key most significant) and group start offsets."""
    n = len(keys[0])
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(1, np.int64)
    order = np.lexsort(tuple(reversed(keys)))
    change = np.zeros(n, bool)
    change[0] = True
    for k in keys:
        ks = k[order]
        change[1:] |= ks[1:] != ks[:-1]
    starts = np.flatnonzero(change)
    return order.astype(np.int64), np.append(starts, n).astype(np.int64)


@dataclass(frozen=True)
class Av2Assignment:
    """Per-object outcome of av2's filtering and assignment (shared by the summary and the breakdowns).

    g_evaluated (M,) bool; p_evaluated (N,) bool; p_tp (N, T) bool TP at each threshold; p_gt (N,) int64 the
    ground truth a detection is the (highest-ranked) candidate of, -1 otherwise; p_err (N, 3) ATE / ASE / AOE
    of TPs at the middle threshold; ranked (N,) int64 the global score ranking av2 uses.
    """

    thresholds: tuple[float, ...]
    tp_index: int
    g_evaluated: NDArray[np.bool_]
    p_evaluated: NDArray[np.bool_]
    p_tp: NDArray[np.bool_]
    p_gt: NDArray[np.int64]
    p_err: NDArray[np.float64]
    ranked: NDArray[np.int64]


def assign_av2(
    gt: Av2Table,
    pred: Av2Table,
    categories: Sequence[str] = AV2_COMPETITION_CATEGORIES,
    max_range_m: float = MAX_RANGE_M,
    max_detections_per_category: int = MAX_DETECTIONS_PER_CATEGORY,
    dataset_dir: str | Path | None = None,
    affinity_thresholds_m: Sequence[float] = AFFINITY_THRESHOLDS_M,
) -> Av2Assignment:
    """Filter (range, per-sweep cap, points, optional ROI) and assign detections as av2 does."""
    if pred.score is None:
        raise KeyError(f"{pred.source}: prediction table has no column 'score'")
    if gt.num_interior_pts is None:
        raise KeyError(f"{gt.source}: ground-truth table has no column 'num_interior_pts'")
    if len(gt) == 0:
        raise ValueError(f"{gt.source}: the ground-truth table is empty; nothing to evaluate")
    if len(pred) == 0:
        warnings.warn(f"{pred.source}: no predictions; every AP is 0", RuntimeWarning, stacklevel=3)
    unknown = sorted(set(categories) - set(AV2_COMPETITION_CATEGORIES))
    if unknown:
        raise ValueError(f"categories: unknown AV2 competition categories {unknown}")
    thresholds = tuple(float(t) for t in affinity_thresholds_m)
    tp_index = len(thresholds) // 2  # av2 reads the TP errors at the middle threshold (2 m by default)
    tp_threshold = thresholds[tp_index]

    roi = RoiFilter(dataset_dir) if dataset_dir is not None else None
    g_ok = (np.linalg.norm(gt.translation, axis=1) < max_range_m) & (gt.num_interior_pts > 0)
    if roi is not None:
        g_ok &= roi.mask(gt)
    p_roi = roi.mask(pred) if roi is not None else np.ones(len(pred), bool)
    p_in_range = np.linalg.norm(pred.translation, axis=1) < max_range_m

    p_tp = np.zeros((len(pred), len(thresholds)), bool)
    p_gt = np.full(len(pred), -1, np.int64)
    p_err = np.tile([tp_threshold, 1.0, np.pi], (len(pred), 1))
    p_eval = np.zeros(len(pred), bool)
    p_yaw, g_yaw = yaw_from_quat(pred.quat_wxyz), yaw_from_quat(gt.quat_wxyz)

    # Group both tables by (log_id, timestamp_ns, category) in av2's (stable, lexicographic) order.
    g_order, g_starts = _group_bounds([gt.log_id, gt.timestamp_ns, gt.category])
    g_groups = {
        (str(gt.log_id[g_order[a]]), int(gt.timestamp_ns[g_order[a]]), str(gt.category[g_order[a]])): g_order[
            a:b
        ]
        for a, b in zip(g_starts[:-1], g_starts[1:])
    }
    p_order, p_starts = _group_bounds([pred.log_id, pred.timestamp_ns, pred.category])
    wanted = set(categories)
    for a, b in zip(p_starts[:-1], p_starts[1:]):
        rows = p_order[a:b]
        key = (str(pred.log_id[rows[0]]), int(pred.timestamp_ns[rows[0]]), str(pred.category[rows[0]]))
        if key[2] not in wanted:
            continue
        rows = rows[np.argsort(-pred.score[rows])]  # av2's (unstable) ranking, on the same array order
        ok = p_in_range[rows] & p_roi[rows]
        over = np.flatnonzero(np.cumsum(ok) > max_detections_per_category)
        if len(over):
            ok[over[0] :] = False
        p_eval[rows] = ok
        g_rows = g_groups.get(key, np.zeros(0, np.int64))
        g_rows = g_rows[g_ok[g_rows]]
        d_rows = rows[ok]
        if len(d_rows) == 0 or len(g_rows) == 0:
            continue
        dist = cdist(pred.translation[d_rows], gt.translation[g_rows])
        nearest = dist.argmin(axis=1)
        nearest_dist = dist[np.arange(len(d_rows)), nearest]
        assigned_gt, first_dt = np.unique(nearest, return_index=True)
        p_gt[d_rows[first_dt]] = g_rows[assigned_gt]
        for i, t in enumerate(thresholds):
            hit = nearest_dist[first_dt] < t
            p_tp[d_rows[first_dt[hit]], i] = True
            if i == tp_index and hit.any():
                dts, gts = d_rows[first_dt[hit]], g_rows[assigned_gt[hit]]
                ate = np.linalg.norm(pred.translation[dts] - gt.translation[gts], axis=1)
                inter = np.minimum(pred.dims[dts], gt.dims[gts]).prod(axis=1)
                union = np.maximum(pred.dims[dts], gt.dims[gts]).prod(axis=1)
                aoe = wrap_angles(p_yaw[dts] - g_yaw[gts])
                p_err[dts] = np.stack([ate, 1.0 - inter / union, aoe], axis=1)

    # Global ranking: av2 stable-sorts by score the table already sorted by (log_id, timestamp_ns, category).
    ranked = p_order[np.argsort(-pred.score[p_order], kind="stable")] if len(pred) else p_order
    return Av2Assignment(thresholds, tp_index, g_ok, p_eval, p_tp, p_gt, p_err, ranked)


def evaluate_av2(
    gt: Av2Table,
    pred: Av2Table,
    categories: Sequence[str] = AV2_COMPETITION_CATEGORIES,
    max_range_m: float = MAX_RANGE_M,
    max_detections_per_category: int = MAX_DETECTIONS_PER_CATEGORY,
    dataset_dir: str | Path | None = None,
    affinity_thresholds_m: Sequence[float] = AFFINITY_THRESHOLDS_M,
    num_recall_samples: int = NUM_RECALL_SAMPLES,
) -> dict[str, Av2Metric]:
    """AV2 metrics per category and ``AVERAGE_METRICS`` (see the module docstring for every rule).

    gt, pred: validated tables (``num_interior_pts`` / ``score``). ``dataset_dir``: the split root holding
    ``<log_id>/map`` and ``<log_id>/city_SE3_egovehicle.feather``; when given, only objects in the ROI count.
    """
    asg = assign_av2(
        gt, pred, categories, max_range_m, max_detections_per_category, dataset_dir, affinity_thresholds_m
    )
    tp_threshold = asg.thresholds[asg.tp_index]
    norm = np.array([tp_threshold, 1.0, np.pi])
    out: dict[str, Av2Metric] = {}
    for cat in categories:
        num_gts = int((asg.g_evaluated & (gt.category == cat)).sum())
        if num_gts == 0:
            out[cat] = Av2Metric(0.0, tp_threshold, 1.0, float(np.pi), 0.0)
            continue
        rows = asg.ranked[(pred.category[asg.ranked] == cat) & asg.p_evaluated[asg.ranked]]
        aps = [
            average_precision(asg.p_tp[rows, i], num_gts, num_recall_samples) if len(rows) else 0.0
            for i in range(len(asg.thresholds))
        ]
        mean_ap = float(np.mean(aps))
        is_tp = asg.p_tp[rows, asg.tp_index]
        errors = asg.p_err[rows[is_tp]].mean(axis=0) if is_tp.any() else norm.copy()
        cds = mean_ap * float(np.mean(1.0 - errors / norm))
        out[cat] = Av2Metric(mean_ap, float(errors[0]), float(errors[1]), float(errors[2]), cds)
    values = np.array([[m.ap, m.ate, m.ase, m.aoe, m.cds] for m in out.values()])
    out["AVERAGE_METRICS"] = Av2Metric(*(float(v) for v in values.mean(axis=0)))
    return out


def metrics_to_json(metrics: dict[str, Av2Metric]) -> dict[str, dict[str, float]]:
    """The CLI's JSON: category (and ``AVERAGE_METRICS``) -> {"AP", "ATE", "ASE", "AOE", "CDS"}."""
    return {name: m.to_json() for name, m in metrics.items()}
