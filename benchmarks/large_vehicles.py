"""Large vehicles (paper Table 3): FSD, FSD_nogc, FSD_plain and the dense CenterPoint baseline trained with
the same budget and recipe (``fsd demo``'s: the small run config, batch 2, peak lr 1e-2, see
benchmarks/_detectors.py) on a synthetic split rich in large vehicles (about half of the vehicles 8-18 m),
evaluated with the vehicle length breakdown (Waymo AP at 3D IoU 0.7, LEVEL_2) and the recall of vehicle
centres (a detection within 2 m of the GT centre, BEV) per length bin.

    .venv/bin/python benchmarks/large_vehicles.py --steps 400 --out /tmp/lv.json

Writes the "large_vehicles" section of docs/benchmarks.md. Weights are cached (see benchmarks/_detectors.py):
a rerun only evaluates, and the FSD weights are shared with benchmarks/sir_granularity.py (0.2 m).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _detectors import (  # noqa: E402
    DEFAULT_STEPS,
    MODEL_NAMES,
    PLAIN_PRE_NMS_TOP_K,
    SMALL_RANGE,
    build,
    cropped_frames,
    large_vehicle_world,
    model_config,
    predict_frames,
    run_config,
    shown_command,
    synthetic_logs,
    trained,
)
from _report import markdown_table, write_section  # noqa: E402
from fsd import atomic  # noqa: E402
from fsd.eval.breakdowns import LENGTH_BINS_M, bin_name, vehicle_length_breakdown  # noqa: E402
from fsd.eval.io import waymo_tables_from_frames  # noqa: E402
from fsd.eval.waymo import evaluate_waymo  # noqa: E402
from fsd.models.config import FSDConfig  # noqa: E402
from fsd.ops.iou3d import iou_3d_aligned  # noqa: E402
from fsd.structures import Detections, Frame  # noqa: E402


def centre_recall(
    frames: list[Frame], dets: list[Detections], radius: float = 2.0, min_score: float = 0.1
) -> dict[str, float]:
    """Per length bin, over Vehicle GT with > 5 points and Vehicle detections with score > ``min_score``:
    ``<bin>`` share of GT with a detection within ``radius`` metres of its BEV centre; ``iou_med_<bin>``
    median over those GT of the best 3D IoU among the detections within ``radius``; ``iou70_<bin>`` share of
    all GT with a detection at 3D IoU >= 0.7 (the recall that AP at IoU 0.7 can reach); ``split_<bin>`` share
    of GT with two or more detections whose BEV centre lies inside the GT box (a vehicle broken into parts);
    ``short_<bin>`` share of GT whose detection nearest the centre among those inside is shorter than 0.8 of
    the GT length (a part taken for the whole); ``n_<bin>`` GT."""
    names = [bin_name(lo, hi) for lo, hi in LENGTH_BINS_M]
    hit = {k: 0 for k in names}
    n = {k: 0 for k in names}
    ious: dict[str, list[float]] = {k: [] for k in names}
    tight = {k: 0 for k in names}
    split = {k: 0 for k in names}
    short = {k: 0 for k in names}
    for f, d in zip(frames, dets):
        keep = (f.class_names == "Vehicle") & (f.num_interior_pts > 5)
        g = torch.as_tensor(f.boxes.tensor[keep][:, :7], dtype=torch.float32)
        sel = torch.as_tensor((d.names() == "Vehicle") & (d.scores.numpy() > min_score))
        p = d.boxes[sel][:, :7].float()
        for box in g:
            name = next(bin_name(lo, hi) for lo, hi in LENGTH_BINS_M if lo <= float(box[3]) < hi)
            n[name] += 1
            if not len(p):
                continue
            iou = iou_3d_aligned(p, box[None].expand(len(p), 7))
            near = torch.linalg.norm(p[:, :2] - box[None, :2], dim=1) < radius
            if bool(near.any()):
                hit[name] += 1
                ious[name].append(float(iou[near].max()))
            tight[name] += int(bool((iou >= 0.7).any()))
            c, s = math.cos(float(box[6])), math.sin(float(box[6]))
            dx, dy = p[:, 0] - box[0], p[:, 1] - box[1]
            inside = ((c * dx + s * dy).abs() < box[3] / 2) & ((-s * dx + c * dy).abs() < box[4] / 2)
            split[name] += int(int(inside.sum()) >= 2)
            if bool(inside.any()):
                dist = torch.hypot(dx, dy).masked_fill(~inside, float("inf"))
                short[name] += int(float(p[int(dist.argmin()), 3]) < 0.8 * float(box[3]))
    out: dict[str, float] = {}
    for k in names:
        out[k] = hit[k] / n[k] if n[k] else float("nan")
        out[f"iou_med_{k}"] = float(np.median(ious[k])) if ious[k] else float("nan")
        out[f"iou70_{k}"] = tight[k] / n[k] if n[k] else float("nan")
        out[f"split_{k}"] = split[k] / n[k] if n[k] else float("nan")
        out[f"short_{k}"] = short[k] / n[k] if n[k] else float("nan")
        out[f"n_{k}"] = float(n[k])
    return out


def bootstrap_length_ap(
    gt: list[Frame], dets: list[Detections], frames_per_log: int, resamples: int, seed: int = 0
) -> dict[str, list[float]]:
    """Vehicle AP L2 per length bin on ``resamples`` bootstrap draws of the held-out logs: whole logs drawn
    with replacement (a log's sweeps share their vehicles, so a sweep is not an independent sample). ``gt``
    and ``dets`` hold the logs' frames in order, ``frames_per_log`` each. The draws depend only on ``seed``
    and the number of logs, so models evaluated on the same logs get the same draws: the difference of two
    models on one draw is a paired sample of their difference."""
    n_logs = len(gt) // frames_per_log
    if n_logs * frames_per_log != len(gt) or len(dets) != len(gt):
        raise ValueError(f"{len(gt)} frames / {len(dets)} detection sets are not {frames_per_log} per log")
    draws = np.random.default_rng(seed).integers(0, n_logs, size=(resamples, n_logs))
    names = [bin_name(lo, hi) for lo, hi in LENGTH_BINS_M]
    out: dict[str, list[float]] = {b: [] for b in names}
    for draw in draws:
        idx = [log * frames_per_log + k for log in draw for k in range(frames_per_log)]
        la = vehicle_length_breakdown([gt[i] for i in idx], [dets[i] for i in idx])
        for b in names:
            out[b].append(float(la.get(f"VEHICLE_LENGTH_{b}_LEVEL_2", {}).get("AP", float("nan"))))
    return out


def overall(frames: list[Frame], dets: list[Detections]) -> dict[str, float]:
    """Waymo AP (IoU 0.7 vehicles, 0.5 pedestrians / cyclists) of every class at LEVEL_1 / LEVEL_2."""
    g, p = waymo_tables_from_frames(frames, dets)
    m = evaluate_waymo(g, p)
    return {k: float(v.to_json()["AP"]) for k, v in m.items() if k.startswith("OBJECT_TYPE")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps (batch 2) per model")
    ap.add_argument("--train-logs", type=int, default=16)
    ap.add_argument("--val-logs", type=int, default=6)
    ap.add_argument("--frames", type=int, default=5, help="frames per log (every 5th sweep)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--recall-score", type=float, default=0.1, help="score threshold of the centre recall")
    ap.add_argument("--models", nargs="*", default=list(MODEL_NAMES))
    ap.add_argument("--out", type=Path, default=None, help="raw results as JSON, rewritten after every model")
    ap.add_argument("--any-recipe", action="store_true", help="use cached weights of an older recipe (noted)")
    ap.add_argument("--no-section", action="store_true", help="do not write docs/benchmarks.md")
    ap.add_argument("--note", default="", help="a paragraph appended to the section (e.g. what was not run)")
    ap.add_argument(
        "--from-json",
        type=Path,
        nargs="+",
        default=None,
        help="rewrite the section from saved --out files (any number, e.g. one per seed and model set)",
    )
    ap.add_argument("--seed", type=int, default=None, help="train.seed (weights cached apart; default: 0)")
    ap.add_argument(
        "--set",
        dest="extra",
        action="append",
        default=[],
        help="KEY=VALUE override of the FSD variants' run config, an ablation (weights cached apart)",
    )
    ap.add_argument(
        "--plain-top-k",
        type=int,
        default=PLAIN_PRE_NMS_TOP_K,
        help="FSD_plain's head.pre_nms_top_k at prediction (test-time: the cached weights are used)",
    )
    ap.add_argument(
        "--bootstrap",
        type=int,
        default=500,
        help="bootstrap draws of the held-out logs for the per-bin AP intervals (0: none)",
    )
    args = ap.parse_args()
    if args.from_json:
        saved = [json.loads(p.read_text()) for p in args.from_json]
        runs = [(name, int(r.get("seed") or 0), r) for d in saved for name, r in d.items()]
        dup = {(n, sd) for n, sd, _ in runs if sum(1 for m, t, _ in runs if (m, t) == (n, sd)) > 1}
        if dup:
            ap.error(f"--from-json: {sorted(dup)} appear in more than one file")
        val_logs = {int(r.get("val_logs") or 6) for _, _, r in runs}  # runs saved before val_logs: 6
        if len(val_logs) > 1:
            ap.error(f"--from-json: the runs were evaluated on different numbers of held-out logs {val_logs}")
        args.val_logs = val_logs.pop()
        commits = sorted({str(r["commit"]) for _, _, r in runs})
        write_section(
            "large_vehicles",
            section(runs, args, args.val_logs * args.frames, ", ".join(commits)),
            shown_command(),
        )
        return
    torch.set_num_threads(args.threads)
    world = large_vehicle_world()
    t0 = time.time()
    train_logs = synthetic_logs(world, "large40", range(args.train_logs), args.frames, 5)
    val_logs = synthetic_logs(world, "large40", range(1000, 1000 + args.val_logs), args.frames, 5)
    val = [f for log in val_logs for f in log]
    gt = cropped_frames(val, SMALL_RANGE)
    print(f"data ready in {time.time() - t0:.0f}s", flush=True)
    results: dict[str, dict[str, object]] = {}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout
    for name in args.models:
        print(f"{name}: training {args.steps} steps", flush=True)
        model, info = trained(
            name,
            "large40",
            train_logs,
            args.steps,
            any_recipe=args.any_recipe,
            seed=args.seed,
            extra=args.extra,
        )
        cfg = model_config(name, steps=args.steps, extra=args.extra)
        if name == "FSD_plain" and args.plain_top_k != PLAIN_PRE_NMS_TOP_K:
            assert isinstance(cfg, FSDConfig)
            cfg = dataclasses.replace(cfg, head=dataclasses.replace(cfg.head, pre_nms_top_k=args.plain_top_k))
            state = model.state_dict()
            model = build(cfg)
            model.load_state_dict(state)
        t1 = time.process_time()
        dets = predict_frames(model, val, cfg)
        pred_s = (time.process_time() - t1) / len(val)
        results[name] = {
            "train": info,
            "predict_cpu_s_per_frame": pred_s,
            "length_ap": vehicle_length_breakdown(gt, dets),
            "overall_ap": overall(gt, dets),
            "centre_recall": centre_recall(gt, dets, min_score=args.recall_score),
            "bootstrap_length_ap": bootstrap_length_ap(gt, dets, args.frames, args.bootstrap),
            "val_logs": args.val_logs,
            "num_dets": sum(len(d) for d in dets),
            "commit": commit.strip(),
            "pre_nms_top_k": cfg.head.pre_nms_top_k if isinstance(cfg, FSDConfig) else None,
            "seed": args.seed,
            "extra": args.extra,
        }
        print(json.dumps(results[name])[:900], flush=True)
        if args.out:
            atomic.write_text(args.out, json.dumps(results, indent=1))
    if not args.no_section:
        runs = [(name, int(args.seed or 0), r) for name, r in results.items()]
        write_section("large_vehicles", section(runs, args, len(val), commit.strip()), shown_command())


# Paper Table 3 on the large-vehicle bins: FSD > FSD_nogc > CenterPoint (their dense baseline) > FSD_plain.
PAPER_ORDER = ("FSD", "FSD_nogc", "CenterPoint", "FSD_plain")


def _bin_ap(r: dict[str, object], b: str) -> float:
    la = r["length_ap"]
    assert isinstance(la, dict)
    return float(la.get(f"VEHICLE_LENGTH_{b}_LEVEL_2", {}).get("AP", float("nan")))


def orderings(runs: list[tuple[str, int, dict[str, object]]], bins: list[str]) -> str:
    """Per length bin: each seed's ranking by Vehicle AP L2, whether it is the same in every seed, and every
    pair of the paper's order (``PAPER_ORDER``) as it falls in each seed."""
    seeds = sorted({sd for _, sd, _ in runs})
    ap = {(n, sd, b): _bin_ap(r, b) for n, sd, r in runs for b in bins}
    models = [m for m in PAPER_ORDER if any(n == m for n, _, _ in runs)]
    rank_rows, pair_rows = [], []
    for b in bins:
        ranks = []
        for sd in seeds:
            have = [m for m in models if (m, sd, b) in ap]
            ranks.append(" > ".join(sorted(have, key=lambda m: -ap[(m, sd, b)])))
        same = "yes" if len(set(ranks)) == 1 else "no"
        rank_rows.append([b, *ranks, same])
    for hi, lo in itertools.combinations(models, 2):
        cells = []
        for b in bins:
            got = [
                ap[(hi, sd, b)] > ap[(lo, sd, b)] for sd in seeds if (hi, sd, b) in ap and (lo, sd, b) in ap
            ]
            cells.append(" / ".join("yes" if g else "no" for g in got))
        pair_rows.append([f"{hi} > {lo}", *cells])
    return (
        "Orderings by Vehicle AP L2 per length bin (computed from the tables above):\n\n"
        + markdown_table(["bin", *[f"seed {sd}" for sd in seeds], "same in every seed"], rank_rows)
        + "\n\nThe paper's order (Table 3: FSD > FSD_nogc > CenterPoint > FSD_plain), pair by pair, "
        + "per seed ("
        + " / ".join(f"seed {sd}" for sd in seeds)
        + "):\n\n"
        + markdown_table(["pair", *bins], pair_rows)
    )


def bootstrap_pairs(runs: list[tuple[str, int, dict[str, object]]], bins: list[str]) -> str:
    """Per pair of the paper's order, bin and seed: the AP difference (first minus second) as the median and
    5-95 % range over the paired bootstrap draws of the held-out logs, and the share of draws in which the
    first model leads; the last column says whether the pair keeps one order in every seed with each seed's
    5-95 % range on that side of 0. Empty when the runs carry no draws."""
    draws = {
        (n, sd): r["bootstrap_length_ap"]
        for n, sd, r in runs
        if isinstance(r.get("bootstrap_length_ap"), dict)
    }
    seeds = sorted({sd for _, sd in draws})
    models = [m for m in PAPER_ORDER if any(n == m for n, _ in draws)]
    rows = []
    for hi, lo in itertools.combinations(models, 2):
        for b in bins:
            cells, sides = [], []
            for sd in seeds:
                if (hi, sd) not in draws or (lo, sd) not in draws:
                    cells.append("-")
                    continue
                d = np.asarray(draws[(hi, sd)][b], float) - np.asarray(draws[(lo, sd)][b], float)  # type: ignore[index]
                d = d[np.isfinite(d)]
                if not len(d):
                    cells.append("-")
                    continue
                p5, p50, p95 = np.percentile(d, [5, 50, 95])
                cells.append(f"{p50:+.3f} [{p5:+.3f}, {p95:+.3f}] {np.mean(d > 0):.0%}")
                sides.append(1 if p5 > 0 else -1 if p95 < 0 else 0)
            clear = len(sides) == len(seeds) and len(set(sides)) == 1 and sides[0] != 0
            held = ("yes, " + (hi if sides[0] > 0 else lo) + " ahead") if clear else "no"
            rows.append([f"{hi} - {lo}", b, *cells, held])
    if not rows:
        return ""
    n = len(next(iter(draws.values()))[bins[0]])  # type: ignore[index]
    return (
        f"\n\nAP L2 differences over {n} bootstrap draws of the held-out logs (whole logs drawn with "
        "replacement, the same draws for every model of a seed): median [5 %, 95 %] and the share of draws "
        "in which the first model leads. 'clear in every seed': the 5-95 % range lies on the same side of 0 "
        "in every seed.\n\n"
        + markdown_table(["pair", "bin", *[f"seed {sd}" for sd in seeds], "clear in every seed"], rows)
    )


def section(
    runs: list[tuple[str, int, dict[str, object]]], args: argparse.Namespace, n_val: int, commit: str
) -> str:
    """The markdown of ``runs`` (model, seed, saved result), one row per model and seed."""
    bins = [bin_name(lo, hi) for lo, hi in LENGTH_BINS_M]
    rows, loc_rows = [], []
    results = {f"{name} (seed {sd})": r for name, sd, r in sorted(runs, key=lambda t: t[1])}
    for name, r in results.items():
        la, cr, ov, tr = r["length_ap"], r["centre_recall"], r["overall_ap"], r["train"]
        assert isinstance(la, dict) and isinstance(cr, dict) and isinstance(ov, dict) and isinstance(tr, dict)
        ap_cells = [_bin_ap(r, b) for b in bins]
        rows.append(
            [
                name,
                *[round(v, 3) for v in ap_cells],
                round(ov.get("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2", float("nan")), 3),
                round(ov.get("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1", float("nan")), 3),
                round(ov.get("OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2", float("nan")), 3),
                round(ov.get("OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2", float("nan")), 3),
                r["num_dets"],
                round(tr["train_s"] / 60.0, 1),
                round(1000 * float(r["predict_cpu_s_per_frame"]), 0),  # type: ignore[arg-type]
            ]
        )
        loc_rows.append(
            [
                name,
                *[round(cr[b], 2) for b in bins],
                *[round(cr.get(f"iou_med_{b}", float("nan")), 2) for b in bins],
                *[round(cr.get(f"iou70_{b}", float("nan")), 2) for b in bins],
                *[round(cr.get(f"split_{b}", float("nan")), 2) for b in bins[2:]],
                *[round(cr.get(f"short_{b}", float("nan")), 2) for b in bins[2:]],
            ]
        )
    n_gt = results[next(iter(results))]["centre_recall"]
    assert isinstance(n_gt, dict)
    headers = [
        "model",
        *[f"Vehicle AP L2 {b}" for b in bins],
        "Vehicle AP L2 all",
        "Vehicle AP L1 all",
        "Ped. AP L2",
        "Cyc. AP L2",
        "detections",
        "train min",
        "predict ms (CPU)",
    ]
    loc_headers = [
        "model",
        *[f"recall@2m {b}" for b in bins],
        *[f"median IoU {b}" for b in bins],
        *[f"IoU>=0.7 {b}" for b in bins],
        *[f"split {b}" for b in bins[2:]],
        *[f"short {b}" for b in bins[2:]],
    ]
    cfg = run_config("FSD", steps=args.steps)
    tc = cfg.train
    return (
        f"Evaluated at commit {commit} (the saved runs' `commit`; the training runs' commits are in the "
        "provenance below). "
        f"Synthetic split rich in large vehicles (`WorldConfig.large_vehicles_rich(cpu_demo(40.0))`: the "
        f"demo's 32-beam, 40 m world with about half of the vehicles 8-18 m long): {args.train_logs} "
        f"training logs x {args.frames} sweeps, {args.val_logs} held-out logs x {args.frames} sweeps "
        f"({n_val} frames; vehicle GT with > 5 points per bin: "
        + ", ".join(f"{b}: {int(n_gt['n_' + b])}" for b in bins)
        + f"). Budget and recipe: **{args.steps} steps of batch {tc.batch_size} per model**, `fsd demo`'s "
        "recipe (the `small` run config's data and train sections through `fsd.engine.train`: copy-paste, "
        f"flips, rotation +-0.1 rad, scaling; AdamW, one-cycle to peak lr {tc.lr:g}, clip {tc.grad_clip:g}; "
        f"torch threads {args.threads}). FSD / FSD_nogc / FSD_plain: the small preset (SST over 0.4 m "
        "pillars, flip-aware yaw, GELU heads, 256 group-correction RoIs per sample, stage-1 NMS 0.7), only "
        "`model.variant` changed; FSD_plain is the paper's (`grouping.plain_units: encoder_voxels`): a box "
        "per foreground encoder voxel (0.4 m pillar) and class, coded from the voxel's point mean and "
        "positive when that lies in a GT box of the class (`grouping.plain_centre: voxel`), and "
        f"predicts with `head.pre_nms_top_k` = {PLAIN_PRE_NMS_TOP_K} (the sample's best stage-1 boxes that "
        "enter NMS, a test-time setting). CenterPoint: `dense_small` (the sparse U-Net's encoder half at "
        "0.3 m voxels, 1.2 m BEV cells, SECOND neck, centre heads) with an axis-only yaw target (sin / cos "
        "of 2 yaw, the dense counterpart of FSD's flip-aware yaw; AP does not depend on yaw vs yaw + pi). "
        "AP: Waymo vehicle AP at 3D IoU 0.7 per GT length bin at LEVEL_2 (`fsd.eval.breakdowns."
        "vehicle_length_breakdown`) and over all vehicles; recall@2m: share of vehicle GT (> 5 points) "
        f"with a vehicle detection (score > {args.recall_score}) whose BEV centre is within 2 m. 'train min' "
        "is wall time on the shared machine."
        " 'median IoU': median over the centre-matched GT of the best 3D IoU of a detection within 2 m; "
        "'IoU>=0.7': share of the bin's GT with a detection at 3D IoU >= 0.7 (what AP at 0.7 can recall); "
        "'split': share with two or more detections centred inside the GT box (BEV); 'short': share whose "
        "detection nearest the centre among those inside is shorter than 0.8 of the GT length."
        "\n\n"
        + markdown_table(headers, rows)
        + "\n\n"
        + markdown_table(loc_headers, loc_rows)
        + "\n\n"
        + orderings(runs, bins)
        + bootstrap_pairs(runs, bins)
        + "".join(
            f"\n\n{name} weights come from an earlier recipe: " + "; ".join(r["train"]["recipe_diff"])  # type: ignore[index]
            for name, r in results.items()
            if isinstance(r["train"], dict) and r["train"].get("recipe_diff")
        )
        + "".join(
            f"\n\n{name} weights were trained before a change of settings of a part the variant does not "
            "build (no recipe change for it, the weights are the current recipe's): "
            + "; ".join(r["train"]["unbuilt_diff"])  # type: ignore[index]
            for name, r in results.items()
            if isinstance(r["train"], dict) and r["train"].get("unbuilt_diff")
        )
        + (f"\n\n{args.note}" if args.note else "")
    )


if __name__ == "__main__":
    main()
