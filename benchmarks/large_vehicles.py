"""Large vehicles (paper Table 3): FSD, FSD_nogc, FSD_plain and the dense CenterPoint baseline trained with
the same small CPU budget on a synthetic split rich in large vehicles (about half of the vehicles 8-18 m),
evaluated with the vehicle length breakdown (Waymo AP at 3D IoU 0.7, LEVEL_2) and, because a few-minute CPU
run rarely reaches IoU 0.7, also recall of vehicle centres (a detection within 2 m of the GT centre, BEV) per
length bin.

    .venv/bin/python benchmarks/large_vehicles.py --steps 60

Writes the "large_vehicles" section of docs/benchmarks.md. Weights are cached (see benchmarks/_detectors.py)
and reused by benchmarks/range_scaling.py and benchmarks/sir_granularity.py.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _detectors import MODEL_NAMES, SMALL_RANGE, cropped_frames, predict_frames, synthetic_logs, trained  # noqa: E402
from _report import markdown_table, write_section  # noqa: E402
from fsd.data.synthetic import WorldConfig  # noqa: E402
from fsd.eval.breakdowns import LENGTH_BINS_M, bin_name, vehicle_length_breakdown  # noqa: E402
from fsd.structures import Detections, Frame  # noqa: E402


def centre_recall(
    frames: list[Frame], dets: list[Detections], radius: float = 2.0, min_score: float = 0.1
) -> dict[str, float]:
    """Per length bin: share of Vehicle GT (> 5 points) with a Vehicle detection (score > ``min_score``)
    within ``radius`` metres of its BEV centre."""
    hit = {bin_name(lo, hi): [0, 0] for lo, hi in LENGTH_BINS_M}
    for f, d in zip(frames, dets):
        g = f.boxes.tensor[:, :7]
        keep = (f.class_names == "Vehicle") & (f.num_interior_pts > 5)
        g = g[keep]
        p = d.boxes[(d.names() == "Vehicle") & (d.scores.numpy() > min_score)].numpy()
        for box in g:
            name = next(bin_name(lo, hi) for lo, hi in LENGTH_BINS_M if lo <= box[3] < hi)
            hit[name][1] += 1
            if len(p) and float(np.min(np.linalg.norm(p[:, :2] - box[None, :2], axis=1))) < radius:
                hit[name][0] += 1
    return {k: (h / n if n else float("nan")) for k, (h, n) in hit.items()} | {
        f"n_{k}": float(n) for k, (_, n) in hit.items()
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60, help="training steps (batch 1) per model")
    ap.add_argument("--train-logs", type=int, default=4)
    ap.add_argument("--val-logs", type=int, default=2)
    ap.add_argument("--frames", type=int, default=5, help="frames per log")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--recall-score", type=float, default=0.1, help="score threshold of the centre recall")
    ap.add_argument("--models", nargs="*", default=list(MODEL_NAMES))
    ap.add_argument("--out", type=Path, default=None, help="also write the raw results as JSON here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    world = WorldConfig.large_vehicles_rich(WorldConfig.cpu_demo())
    t0 = time.time()
    train_logs = synthetic_logs(world, "large", range(args.train_logs), args.frames, 5)
    val_logs = synthetic_logs(world, "large", range(1000, 1000 + args.val_logs), args.frames, 5)
    val = [f for log in val_logs for f in log]
    gt = cropped_frames(val, SMALL_RANGE)
    print(f"data ready in {time.time() - t0:.0f}s", flush=True)
    results: dict[str, dict[str, object]] = {}
    for name in args.models:
        print(f"{name}: training {args.steps} steps", flush=True)
        model, info = trained(name, "large", train_logs, args.steps)
        from _detectors import model_config

        t1 = time.time()
        dets = predict_frames(model, val, model_config(name, steps=args.steps))
        pred_s = (time.time() - t1) / len(val)
        lengths = vehicle_length_breakdown(gt, dets)
        results[name] = {
            "train": info,
            "predict_s_per_frame": pred_s,
            "length_ap": lengths,
            "centre_recall": centre_recall(gt, dets, min_score=args.recall_score),
            "num_dets": sum(len(d) for d in dets),
        }
        print(json.dumps(results[name])[:600], flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))

    bins = [bin_name(lo, hi) for lo, hi in LENGTH_BINS_M]
    rows = []
    for name, r in results.items():
        la = r["length_ap"]
        cr = r["centre_recall"]
        assert isinstance(la, dict) and isinstance(cr, dict)
        ap_cells = [la.get(f"VEHICLE_LENGTH_{b}_LEVEL_2", {}).get("AP", float("nan")) for b in bins]
        rows.append([name, *ap_cells, *[cr[b] for b in bins], r["num_dets"], r["train"]["train_s"]])  # type: ignore[index]
    n_gt = results[next(iter(results))]["centre_recall"]
    assert isinstance(n_gt, dict)
    headers = [
        "model",
        *[f"AP L2 {b}" for b in bins],
        *[f"recall@2m {b}" for b in bins],
        "detections",
        "train s",
    ]
    md = (
        f"Synthetic split rich in large vehicles (`WorldConfig.large_vehicles_rich(cpu_demo())`, 32 beams): "
        f"{args.train_logs} training logs x {args.frames} frames, {args.val_logs} held-out logs x "
        f"{args.frames} frames ({len(val)} frames; vehicle GT with > 5 points per bin: "
        + ", ".join(f"{b}: {int(n_gt['n_' + b])}" for b in bins)
        + f"). Budget: **{args.steps} AdamW steps of batch 1 per model** (one-cycle, lr 3e-3, torch threads "
        f"{args.threads}), FSD warm-up shortened to steps/4. All models use the small preset's widths (VFE "
        "16/32, sparse stages 16/32/64, 0.3 m voxels, +-51.2 m). AP: Waymo vehicle AP at 3D IoU 0.7, "
        "LEVEL_2, per GT length bin (`fsd.eval.breakdowns.vehicle_length_breakdown`); recall@2m: share of "
        f"vehicle GT with a vehicle detection (score > {args.recall_score}) whose BEV centre is within 2 m."
        "\n\n"
        + markdown_table(headers, rows)
        + "\n\nThis budget is far below convergence (the paper trains 12-24 epochs on GPUs); read the "
        "numbers as a smoke test of the comparison, not as a reproduction of Table 3."
    )
    write_section("large_vehicles", md)


if __name__ == "__main__":
    main()
