"""Evaluation speed: 200 frames x 100 ground truths x 300 predictions, Waymo (AP/APH) and AV2 (AP/CDS).

    python benchmarks/eval.py [--frames 200] [--gt 100] [--pred 300] [--repeat 3]

Writes the "evaluation" section of docs/benchmarks.md. Scenes are synthetic: objects of all classes within
75 m, predictions = 2 noisy copies per object (some heading-flipped) + false positives, uniform scores.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import markdown_table, write_section  # noqa: E402
from fsd.eval.av2 import evaluate_av2  # noqa: E402
from fsd.eval.io import Av2Table, WaymoTable  # noqa: E402
from fsd.eval.waymo import evaluate_waymo, prepare  # noqa: E402
from fsd.structures.se3 import yaw_to_quat  # noqa: E402

SIZES = {1: (4.6, 2.0, 1.7), 2: (0.9, 0.8, 1.75), 3: (0.6, 0.6, 1.4), 4: (1.8, 0.7, 1.7)}
AV2_NAMES = {1: "REGULAR_VEHICLE", 2: "PEDESTRIAN", 3: "SIGN", 4: "BICYCLIST"}


def scene(frames: int, n_gt: int, n_pred: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n_copy = min(2 * n_gt, n_pred)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("g_f", "g_box", "g_t", "p_f", "p_box", "p_t", "p_s")}
    for f in range(frames):
        t = rng.choice([1, 2, 3, 4], n_gt, p=[0.5, 0.3, 0.1, 0.1])
        r, a = rng.uniform(3, 75, n_gt), rng.uniform(-np.pi, np.pi, n_gt)
        size = np.array([SIZES[int(i)] for i in t]) * rng.uniform(0.85, 1.15, (n_gt, 3))
        box = np.column_stack(
            [r * np.cos(a), r * np.sin(a), rng.normal(0.5, 0.3, n_gt), size, rng.uniform(-np.pi, np.pi, n_gt)]
        )
        src = rng.integers(0, n_gt, n_copy)
        pb = box[src].copy()
        pb[:, :3] += rng.normal(0, [0.2, 0.2, 0.1], (n_copy, 3))
        pb[:, 3:6] *= rng.uniform(0.9, 1.1, (n_copy, 3))
        pb[:, 6] += rng.normal(0, 0.2, n_copy) + np.pi * (rng.random(n_copy) < 0.1)
        n_fp = n_pred - n_copy
        fr, fa = rng.uniform(3, 75, n_fp), rng.uniform(-np.pi, np.pi, n_fp)
        ft = rng.choice([1, 2, 3, 4], n_fp)
        fb = np.column_stack(
            [
                fr * np.cos(fa),
                fr * np.sin(fa),
                np.full(n_fp, 0.5),
                np.array([SIZES[int(i)] for i in ft]).reshape(n_fp, 3),
                np.zeros(n_fp),
            ]
        )
        cols["g_f"].append(np.full(n_gt, f))
        cols["g_box"].append(box)
        cols["g_t"].append(t)
        cols["p_f"].append(np.full(n_pred, f))
        cols["p_box"].append(np.concatenate([pb, fb]))
        cols["p_t"].append(np.concatenate([t[src], ft]))
        cols["p_s"].append(rng.random(n_pred))
    return {k: np.concatenate(v) for k, v in cols.items()}


def best_of(fn: object, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--gt", type=int, default=100)
    parser.add_argument("--pred", type=int, default=300)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (IoU op)")
    parser.add_argument("--no-write", action="store_true", help="print only, do not touch docs/benchmarks.md")
    args = parser.parse_args()
    import os

    import torch

    # One thread by default: on the shared 2-core machine two threads oversubscribe and are 2-5x slower.
    torch.set_num_threads(args.threads)
    s = scene(args.frames, args.gt, args.pred)
    n = len(s["g_f"])
    w_gt = WaymoTable(s["g_f"], s["g_box"], s["g_t"], difficulty=np.zeros(n, int), num_points=np.full(n, 20))
    w_pred = WaymoTable(s["p_f"], s["p_box"], s["p_t"], score=s["p_s"])
    names = np.array([AV2_NAMES[int(t)] for t in s["g_t"]])
    a_gt = Av2Table(
        np.full(n, "log"),
        s["g_f"],
        names,
        s["g_box"][:, :3],
        s["g_box"][:, 3:6],
        yaw_to_quat(s["g_box"][:, 6]),
        num_interior_pts=np.full(n, 20),
    )
    p_names = np.array([AV2_NAMES[int(t)] for t in s["p_t"]])
    a_pred = Av2Table(
        np.full(len(p_names), "log"),
        s["p_f"],
        p_names,
        s["p_box"][:, :3],
        s["p_box"][:, 3:6],
        yaw_to_quat(s["p_box"][:, 6]),
        score=s["p_s"],
    )

    edges = prepare(w_gt, w_pred).edges
    t_waymo = best_of(lambda: evaluate_waymo(w_gt, w_pred), args.repeat)
    t_av2 = best_of(lambda: evaluate_av2(a_gt, a_pred), args.repeat)
    m = evaluate_waymo(w_gt, w_pred)["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
    a = evaluate_av2(a_gt, a_pred)["REGULAR_VEHICLE"]
    rows = [
        [
            "Waymo AP/APH (32 breakdowns, 101 cutoffs, Hungarian per cutoff)",
            f"{t_waymo:.2f}",
            f"vehicle L2 AP {m.ap:.3f}; {len(edges.pred)} valid pairs",
        ],
        [
            "AV2 AP/ATE/ASE/AOE/CDS (26 categories, 4 thresholds)",
            f"{t_av2:.2f}",
            f"REGULAR_VEHICLE AP {a.ap:.3f}",
        ],
    ]
    table = markdown_table(["evaluator", f"seconds (best of {args.repeat})", "check"], rows)
    load = os.getloadavg()[0]
    text = (
        f"{args.frames} frames x {args.gt} ground truths x {args.pred} predictions "
        f"({n} GT, {len(s['p_f'])} predictions), single process, torch.set_num_threads({args.threads}), "
        f"1-min load average {load:.1f} during the run (the machine is shared).\n\n{table}"
    )
    print(text)
    if not args.no_write:
        write_section("evaluation", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
