"""Waymo AP/APH: the shared fixture, the official op (when its env exists), a brute-force reference."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from fsd.eval.io import WaymoTable, read_waymo_table, waymo_tables_from_frames
from fsd.eval.waymo import (
    IOU_THRESHOLDS,
    SCORE_CUTOFFS,
    evaluate_waymo,
    ground_truth_levels,
    heading_accuracy,
    mean_average_precision,
    prepare,
)
from fsd.ops.iou3d import iou_3d
from fsd.structures.batch import Detections
from fsd.structures.boxes import Boxes3D
from fsd.structures.frame import Frame

ROOT = Path(__file__).resolve().parents[1]


def _max_error(ours: dict, expected: dict) -> float:
    assert set(ours) == set(expected)
    return max(max(abs(ours[k].ap - v["AP"]), abs(ours[k].aph - v["APH"])) for k, v in expected.items())


def test_shared_fixture_reproduced(waymo_fixture: Path) -> None:
    gt = read_waymo_table(waymo_fixture / "ground_truths.parquet", "gt")
    pred = read_waymo_table(waymo_fixture / "predictions.parquet", "pred")
    expected = json.loads((waymo_fixture / "expected_metrics.json").read_text())
    err = _max_error(evaluate_waymo(gt, pred), expected)
    assert err < 5e-4, err
    assert err < 1e-6  # measured: 1.5e-8 (float32 round-off of the op)


def _waymo_python() -> str | None:
    env = os.environ.get("FSD_WAYMO_PYTHON")
    if env:
        if not Path(env).exists():
            pytest.skip(f"FSD_WAYMO_PYTHON={env} does not exist")
        return env
    local = ROOT / ".venv-waymo" / "bin" / "python"
    return str(local) if local.exists() else None


def test_official_op_agreement(tmp_path: Path) -> None:
    """Random scenes (clusters, duplicates, flipped headings, L2-only objects, NLZ predictions) vs the op."""
    python = _waymo_python()
    if python is None:
        pytest.skip("official Waymo env absent: set FSD_WAYMO_PYTHON or run `make waymo-env` (.venv-waymo)")
    proc = subprocess.run(
        [
            python,
            str(ROOT / "tools" / "waymo_agreement.py"),
            "--out",
            str(tmp_path),
            "--cases",
            "4",
            "--frames",
            "20",
            "--seed",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if proc.returncode != 0 and "No module named" in proc.stderr:
        pytest.skip(f"official Waymo env unusable: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    cases = sorted(tmp_path.glob("case_*"))
    assert len(cases) == 4
    for case in cases:
        ours = evaluate_waymo(
            read_waymo_table(case / "ground_truths.parquet", "gt"),
            read_waymo_table(case / "predictions.parquet", "pred"),
        )
        expected = json.loads((case / "expected_metrics.json").read_text())
        assert any(v["AP"] > 0.05 for v in expected.values())  # the cases are not degenerate
        assert _max_error(ours, expected) < 5e-4  # measured: <= 2.2e-8 on these cases


def _brute_force_counts(gt: WaymoTable, pred: WaymoTable) -> dict[str, np.ndarray]:
    """Per OBJECT_TYPE shard: TP / FP / FN_L2 per cutoff, dense Hungarian at every cutoff (slow reference)."""
    kept, level = ground_truth_levels(gt)
    out = {}
    assert pred.score is not None and pred.overlap_with_nlz is not None
    for t in (1, 2, 3, 4):
        counts = np.zeros((3, len(SCORE_CUTOFFS)))
        for f in np.union1d(gt.frame_id, pred.frame_id):
            g = np.flatnonzero(kept & (gt.type == t) & (gt.frame_id == f))
            p = np.flatnonzero((pred.type == t) & (pred.frame_id == f))
            gb = torch.from_numpy(gt.boxes[g].astype(np.float32).astype(np.float64))
            pb = torch.from_numpy(pred.boxes[p].astype(np.float32).astype(np.float64))
            iou = (
                iou_3d(pb, gb).numpy().astype(np.float32) if len(p) and len(g) else np.zeros((len(p), len(g)))
            )
            w = np.where(iou >= np.float32(IOU_THRESHOLDS[t]), np.floor(iou * 1e6 + 0.5), 0)
            for k, c in enumerate(SCORE_CUTOFFS):
                act = np.flatnonzero(pred.score[p].astype(np.float32) >= c)
                r, col = linear_sum_assignment(w[act], maximize=True) if len(act) and len(g) else ([], [])
                good = w[act][r, col] > 0 if len(r) else np.zeros(0, bool)
                tp = int(good.sum())
                matched_p = set(act[np.asarray(r)[good]].tolist()) if tp else set()
                fp = sum(1 for i in act if i not in matched_p and not pred.overlap_with_nlz[p][i])
                counts[:, k] += (tp, fp, len(g) - tp)
        out[t] = counts
    return out


def test_fast_matching_equals_dense_hungarian_per_cutoff() -> None:
    """Crowded frames (many-to-many valid pairs) so that the component shortcut is really exercised."""
    rng = np.random.default_rng(3)
    rows_g, rows_p = [], []
    for f in range(6):
        centers = rng.uniform(-6, 6, (12, 2))
        for x, y in centers:
            t = int(rng.choice([1, 2]))
            size = (4.0, 1.9, 1.6) if t == 1 else (0.9, 0.8, 1.7)
            yaw = rng.uniform(-np.pi, np.pi)
            rows_g.append((f, x, y, 0.0, *size, yaw, t, 0, int(rng.integers(0, 30))))
            if rng.random() < 0.25:  # a near-twin ground truth: predictions can match either (many-to-many)
                rows_g.append((f, x + 0.08, y, 0.0, *size, yaw + 0.02, t, 0, int(rng.integers(0, 30))))
            for _ in range(int(rng.integers(0, 5))):
                n = rng.normal(0, 0.15, 3)
                rows_p.append(
                    (
                        f,
                        x + n[0],
                        y + n[1],
                        n[2],
                        *size,
                        yaw + rng.normal(0, 0.4),
                        t,
                        float(rng.random()),
                        bool(rng.random() < 0.1),
                    )
                )
    g, p = np.array(rows_g, dtype=object), np.array(rows_p, dtype=object)
    gt = WaymoTable(
        g[:, 0].astype(int),
        g[:, 1:8].astype(float),
        g[:, 8].astype(int),
        difficulty=g[:, 9].astype(int),
        num_points=g[:, 10].astype(int),
    )
    pred = WaymoTable(
        p[:, 0].astype(int),
        p[:, 1:8].astype(float),
        p[:, 8].astype(int),
        score=p[:, 9].astype(float),
        overlap_with_nlz=p[:, 10].astype(bool),
    )
    # All three kinds of matching components occur: 1 prediction, 1 ground truth, several of both.
    e = prepare(gt, pred).edges
    n_p = len(pred)
    graph = coo_matrix((np.ones(len(e.pred)), (e.pred, n_p + e.gt)), shape=(n_p + len(gt),) * 2)
    label = connected_components(graph, directed=False)[1]
    n_pred = np.bincount(label[np.unique(e.pred)], minlength=label.max() + 1)[label[e.pred]]
    n_gt = np.bincount(label[n_p + np.unique(e.gt)], minlength=label.max() + 1)[label[e.pred]]
    assert ((n_pred == 1).any(), ((n_gt == 1) & (n_pred > 1)).any(), ((n_gt > 1) & (n_pred > 1)).any()) == (
        True,
        True,
        True,
    )
    ours = evaluate_waymo(gt, pred)
    ref = _brute_force_counts(gt, pred)
    names = {1: "VEHICLE", 2: "PEDESTRIAN"}
    for t, name in names.items():
        tp, fp, fn = ref[t]
        m = ours[f"OBJECT_TYPE_TYPE_{name}_LEVEL_2"]
        with np.errstate(invalid="ignore", divide="ignore"):
            rec = np.where(tp + fn > 0, tp / (tp + fn), 0).astype(np.float32)
            prec = np.where(rec == 0, 1.0, np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0)).astype(
                np.float32
            )
        np.testing.assert_allclose(m.recalls, rec, atol=1e-6)
        np.testing.assert_allclose(m.precisions, prec, atol=1e-6)
        assert 0.05 < m.ap < 1.0


def test_ap_envelope_hand_cases() -> None:
    one = np.ones(1, np.float32)
    assert mean_average_precision(one, one) == pytest.approx(1.0, abs=1e-6)
    half = np.full(1, 0.5, np.float32)
    # Envelope: precision 0.5 from recall 0.5 down to 0 (the recall-0 point takes the next point's precision).
    assert mean_average_precision(half, half) == pytest.approx(0.25, abs=1e-6)
    # (r=0.5, p=1) and (r=1, p=0.5): the gap is filled every 0.05 with the precision of the higher recall, so
    # p = 0.5 on [0.55, 1], one trapezoid on [0.5, 0.55], p = 1 below: 0.45*0.5 + 0.05*0.75 + 0.5 = 0.7625.
    assert mean_average_precision(np.array([0.5, 1.0], np.float32), np.array([1.0, 0.5], np.float32)) == (
        pytest.approx(0.7625, abs=1e-6)
    )
    assert mean_average_precision(np.zeros(0, np.float32), np.zeros(0, np.float32)) == 0.0


def test_heading_accuracy() -> None:
    acc = heading_accuracy(
        np.array([0.3, 0.3, np.pi - 0.1, 5.0]), np.array([0.3, 0.3 + np.pi, -np.pi + 0.1, 5.0])
    )
    np.testing.assert_allclose(acc, [1.0, 0.0, 1 - 0.2 / np.pi, 1.0], atol=1e-6)


def test_levels_and_dropped_ground_truth() -> None:
    gt = WaymoTable(
        np.zeros(4, int),
        np.tile([5, 0, 0, 4, 2, 1.5, 0], (4, 1)),
        np.ones(4, int),
        difficulty=np.array([0, 0, 2, 0]),
        num_points=np.array([0, 5, 50, 6]),
    )
    kept, level = ground_truth_levels(gt)
    assert kept.tolist() == [False, True, True, True]
    assert level[1:].tolist() == [2, 2, 1]


def _frame(boxes: np.ndarray, names: list[str]) -> Frame:
    return Frame(
        points=np.zeros((0, 3), np.float32),
        timestamp_ns=0,
        boxes=Boxes3D(boxes),
        class_names=np.array(names),
        num_interior_pts=np.full(len(names), 20),
    )


def test_perfect_predictions_from_frames_give_ap_one() -> None:
    boxes = np.array(
        [[10, 0, 0, 4.5, 2, 1.6, 0.2], [35, 3, 0, 0.9, 0.8, 1.7, 1.0], [60, -5, 0, 0.6, 0.6, 1.4, 0]]
    )
    frame = _frame(boxes, ["Vehicle", "Pedestrian", "Sign"])
    det = Detections(
        torch.from_numpy(boxes).float(),
        torch.tensor([0.9, 0.8, 0.7]),
        torch.tensor([0, 1, 2]),
        ("Vehicle", "Pedestrian", "Sign"),
    )
    gt, pred = waymo_tables_from_frames([frame], [det])
    m = evaluate_waymo(gt, pred)
    for name in (
        "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1",
        "RANGE_TYPE_PEDESTRIAN_[30, 50)_LEVEL_2",
        "RANGE_TYPE_SIGN_[50, +inf)_LEVEL_1",
    ):
        assert m[name].ap == pytest.approx(1.0, abs=1e-5) and m[name].aph == pytest.approx(1.0, abs=1e-5)
    assert m["OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2"].ap == 0.0


def test_bad_input_names_the_column() -> None:
    import pyarrow as pa

    good = {
        "frame_id": [0],
        "x": [1.0],
        "y": [0.0],
        "z": [0.0],
        "length": [4.0],
        "width": [2.0],
        "height": [1.5],
        "heading": [0.0],
        "type": [1],
        "difficulty": [0],
        "num_points": [10],
    }
    with pytest.raises(KeyError, match="num_points"):
        WaymoTable.from_arrow(pa.table({k: v for k, v in good.items() if k != "num_points"}), "gt")
    with pytest.raises(ValueError, match="'length'"):
        WaymoTable.from_arrow(pa.table({**good, "length": [float("nan")]}), "gt")
    with pytest.raises(ValueError, match="'width'.*negative"):
        WaymoTable.from_arrow(pa.table({**good, "width": [-1.0]}), "gt")
    with pytest.raises(ValueError, match="'type'.*7"):
        WaymoTable.from_arrow(pa.table({**good, "type": [7]}), "gt")
    gt = WaymoTable.from_arrow(pa.table(good), "gt")
    empty_gt = WaymoTable.from_arrow(
        pa.table({k: pa.array([], pa.table(good).schema.field(k).type) for k in good}), "gt"
    )
    pred_cols = {k: v for k, v in good.items() if k not in ("difficulty", "num_points")}
    empty_pred = WaymoTable(np.zeros(0, int), np.zeros((0, 7)), np.zeros(0, int), score=np.zeros(0))
    with pytest.raises(ValueError, match="empty"):
        evaluate_waymo(empty_gt, empty_pred)
    with pytest.warns(RuntimeWarning, match="no predictions"):
        m = evaluate_waymo(gt, empty_pred)
    assert all(v.ap == 0.0 for v in m.values())
    with pytest.raises(KeyError, match="score"):
        WaymoTable.from_arrow(pa.table(pred_cols), "pred")


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


def test_row_order_does_not_matter(waymo_fixture: Path) -> None:
    gt = read_waymo_table(waymo_fixture / "ground_truths.parquet", "gt")
    pred = read_waymo_table(waymo_fixture / "predictions.parquet", "pred")
    rng = np.random.default_rng(0)
    g, p = rng.permutation(len(gt)), rng.permutation(len(pred))
    assert pred.score is not None and pred.overlap_with_nlz is not None
    assert gt.difficulty is not None and gt.num_points is not None
    shuffled_gt = WaymoTable(
        gt.frame_id[g],
        gt.boxes[g],
        gt.type[g],
        difficulty=gt.difficulty[g],
        num_points=gt.num_points[g],
    )
    shuffled_pred = WaymoTable(
        pred.frame_id[p],
        pred.boxes[p],
        pred.type[p],
        score=pred.score[p],
        overlap_with_nlz=pred.overlap_with_nlz[p],
    )
    a, b = evaluate_waymo(gt, pred), evaluate_waymo(shuffled_gt, shuffled_pred)
    assert max(max(abs(a[k].ap - b[k].ap), abs(a[k].aph - b[k].aph)) for k in a) < 1e-6
