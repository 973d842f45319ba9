"""Generate Waymo metric agreement cases with the official metric op (run it with the Waymo env's python).

    .venv-waymo/bin/python tools/waymo_agreement.py --out DIR --cases 6 --seed 0
    .venv-waymo/bin/python tools/waymo_agreement.py --out DIR --gt GT.parquet --pred PRED.parquet

Writes ``DIR/case_<k>/{ground_truths,predictions}.parquet`` (the CLI contract's columns) and
``expected_metrics.json`` (breakdown name -> {"AP", "APH"}) computed by ``waymo_open_dataset``'s
``detection_metrics`` op with the leaderboard config (OBJECT_TYPE and RANGE breakdowns at LEVEL_1 and
LEVEL_2, Hungarian matching, 3D boxes, IoU 0.7 / 0.5 / 0.5 / 0.5, score cutoffs 0.00 .. 0.99 and 1.0). The
ground-truth preparation of ``fsd.eval.waymo`` (0-point boxes dropped, <= 5 points is LEVEL_2 when no
difficulty is stored) is applied before the op, as OpenPCDet-style evaluation scripts do. Scenes are random:
clustered objects of all four types at 0-80 m, predictions perturbed / duplicated / flipped in heading, false
positives, LEVEL_2-only objects, no-label-zone predictions. Only numpy, pyarrow and the Waymo package are
used (no fsd import: it runs in the TensorFlow environment).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

MEAN_SIZE = {1: (4.5, 2.0, 1.7), 2: (0.9, 0.8, 1.75), 3: (0.6, 0.6, 1.4), 4: (1.8, 0.7, 1.7)}


def make_case(rng: np.random.Generator, num_frames: int, kind: str) -> tuple[dict, dict]:
    """Random ground truths and predictions (column dicts) for ``num_frames`` frames."""
    gt: dict[str, list] = {
        k: []
        for k in (
            "frame_id",
            "x",
            "y",
            "z",
            "length",
            "width",
            "height",
            "heading",
            "type",
            "difficulty",
            "num_points",
        )
    }
    pd: dict[str, list] = {
        k: []
        for k in (
            "frame_id",
            "x",
            "y",
            "z",
            "length",
            "width",
            "height",
            "heading",
            "type",
            "score",
            "overlap_with_nlz",
        )
    }
    for f in range(num_frames):
        m = int(rng.integers(5, 40))
        types = rng.choice([1, 2, 3, 4], size=m, p=[0.45, 0.3, 0.15, 0.1])
        rng_m = rng.uniform(2, 80, m)
        ang = rng.uniform(-np.pi, np.pi, m)
        # Clusters of nearby objects make multi-way matching components.
        cluster = rng.random(m) < 0.3
        base = np.stack([rng_m * np.cos(ang), rng_m * np.sin(ang)], 1)
        for i in np.flatnonzero(cluster)[1:]:
            base[i] = base[i - 1] + rng.normal(0, 1.0, 2)
        size = np.array([MEAN_SIZE[int(t)] for t in types]) * rng.uniform(0.8, 1.25, (m, 3))
        z = rng.normal(0.5, 0.5, m)
        yaw = rng.uniform(-np.pi, np.pi, m)
        pts = rng.integers(0, 200, m)
        low = rng.random(m) < 0.2
        pts[low] = rng.integers(1, 6, int(low.sum()))
        pts[rng.random(m) < 0.1] = 0
        diff = np.zeros(m, np.int64)
        if kind in ("l2", "mixed"):
            diff[rng.random(m) < 0.3] = 2
            diff[rng.random(m) < 0.2] = 1
        for i in range(m):
            for k, v in zip(
                (
                    "frame_id",
                    "x",
                    "y",
                    "z",
                    "length",
                    "width",
                    "height",
                    "heading",
                    "type",
                    "difficulty",
                    "num_points",
                ),
                (f, base[i, 0], base[i, 1], z[i], *size[i], yaw[i], int(types[i]), int(diff[i]), int(pts[i])),
            ):
                gt[k].append(v)
        # Predictions: perturbed copies (some dropped, duplicated, heading-flipped), plus false positives.
        for i in range(m):
            for _ in range(int(rng.choice([0, 1, 1, 1, 2, 3]))):
                noise = rng.normal(0, [0.25, 0.25, 0.1])
                s = size[i] * rng.uniform(0.85, 1.15, 3)
                h = yaw[i] + rng.normal(0, 0.3) + (np.pi if rng.random() < 0.15 else 0.0)
                score = float(np.clip(rng.beta(3, 2), 0, 1))
                nlz = bool(kind in ("nlz", "mixed") and rng.random() < 0.1)
                for k, v in zip(
                    pd, (f, *(base[i] + noise[:2]), z[i] + noise[2], *s, h, int(types[i]), score, nlz)
                ):
                    pd[k].append(v)
        for _ in range(int(rng.integers(0, 15))):
            t = int(rng.choice([1, 2, 3, 4]))
            r, a = rng.uniform(2, 80), rng.uniform(-np.pi, np.pi)
            s = np.array(MEAN_SIZE[t]) * rng.uniform(0.8, 1.2, 3)
            nlz = bool(kind in ("nlz", "mixed") and rng.random() < 0.3)
            vals = (
                f,
                r * np.cos(a),
                r * np.sin(a),
                rng.normal(0.5, 0.5),
                *s,
                rng.uniform(-np.pi, np.pi),
                t,
                float(rng.random() * 0.7),
                nlz,
            )
            for k, v in zip(pd, vals):
                pd[k].append(v)
    return gt, pd


def official_metrics(gt: dict, pd: dict) -> dict[str, dict[str, float]]:
    import tensorflow as tf
    from waymo_open_dataset import label_pb2
    from waymo_open_dataset.metrics.ops import py_metrics_ops
    from waymo_open_dataset.metrics.python import config_util_py as config_util
    from waymo_open_dataset.protos import breakdown_pb2, metrics_pb2

    config = metrics_pb2.Config()
    config.breakdown_generator_ids.append(breakdown_pb2.Breakdown.OBJECT_TYPE)
    config.difficulties.append(metrics_pb2.Difficulty(levels=[1, 2]))
    config.breakdown_generator_ids.append(breakdown_pb2.Breakdown.RANGE)
    config.difficulties.append(metrics_pb2.Difficulty(levels=[1, 2]))
    config.matcher_type = metrics_pb2.MatcherProto.TYPE_HUNGARIAN
    config.iou_thresholds.extend([0.0, 0.7, 0.5, 0.5, 0.5])
    config.box_type = label_pb2.Label.Box.TYPE_3D
    config.score_cutoffs.extend([i * 0.01 for i in range(100)] + [1.0])

    g = {k: np.asarray(v) for k, v in gt.items()}
    keep = g["num_points"] > 0
    level = np.where(g["difficulty"] > 0, g["difficulty"], np.where(g["num_points"] <= 5, 2, 1))
    box_cols = ("x", "y", "z", "length", "width", "height", "heading")
    g_box = np.stack([g[c] for c in box_cols], 1)[keep]
    p = {k: np.asarray(v) for k, v in pd.items()}
    p_box = np.stack([p[c] for c in box_cols], 1) if len(p["x"]) else np.zeros((0, 7))
    outputs = py_metrics_ops.detection_metrics(
        prediction_bbox=tf.constant(p_box, tf.float32),
        prediction_type=tf.constant(p["type"], tf.uint8),
        prediction_score=tf.constant(p["score"], tf.float32),
        prediction_frame_id=tf.constant(p["frame_id"], tf.int64),
        prediction_overlap_nlz=tf.constant(p["overlap_with_nlz"], tf.bool),
        ground_truth_bbox=tf.constant(g_box, tf.float32),
        ground_truth_type=tf.constant(g["type"][keep], tf.uint8),
        ground_truth_frame_id=tf.constant(g["frame_id"][keep], tf.int64),
        ground_truth_difficulty=tf.constant(level[keep], tf.uint8),
        config=config.SerializeToString(),
    )
    ap, aph = outputs[0], outputs[1]  # (average_precision, average_precision_ha_weighted, pr curves, ...)
    names = config_util.get_breakdown_names_from_config(config)
    return {n: {"AP": float(a), "APH": float(h)} for n, a, h in zip(names, ap.numpy(), aph.numpy())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--cases", type=int, default=6)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gt", type=Path, help="no random cases: the official metrics of this GT table")
    parser.add_argument("--pred", type=Path, help="and this prediction table, to OUT/expected_metrics.json")
    args = parser.parse_args()
    import pyarrow as pa
    import pyarrow.parquet as pq

    if args.gt is not None or args.pred is not None:
        if args.gt is None or args.pred is None:
            parser.error("--gt and --pred go together")
        gt = pq.read_table(args.gt).to_pydict()
        pd = pq.read_table(args.pred).to_pydict()
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "expected_metrics.json").write_text(json.dumps(official_metrics(gt, pd), indent=1))
        print(f"official metrics of {args.gt} / {args.pred} -> {args.out / 'expected_metrics.json'}")
        return 0

    kinds = ("plain", "l2", "nlz", "mixed")
    for c in range(args.cases):
        rng = np.random.default_rng(args.seed * 1000 + c)
        gt, pd = make_case(rng, args.frames, kinds[c % len(kinds)])
        out = args.out / f"case_{c}"
        out.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(gt), out / "ground_truths.parquet")
        pq.write_table(pa.table(pd), out / "predictions.parquet")
        (out / "expected_metrics.json").write_text(json.dumps(official_metrics(gt, pd), indent=1))
        print(f"case {c} ({kinds[c % len(kinds)]}): {len(gt['x'])} GT, {len(pd['x'])} predictions -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
