"""Train the small FSD on synthetic logs on CPU and measure Vehicle LEVEL_1 3D AP at IoU 0.7 on held-out logs.

The model engineer's quick loop for tuning the small preset (the real demo is ``fsd demo`` / ``make demo``).
Frames are simulated once and cached under ``--cache``. AP here: all frames pooled, predictions sorted by
score, greedy matching at 3D IoU >= 0.7 to Vehicle GT; GT with <= 5 points (LEVEL_2) are ignored (a prediction
matching one is neither TP nor FP); AP = area under the monotone precision envelope.

    .venv/bin/python benchmarks/train_small.py --minutes 6 --threads 1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pickle
import time
from pathlib import Path

import numpy as np
import torch

from fsd import atomic
from fsd.data.dataset import ClassMap, DetectionDataset, collate
from fsd.data.synthetic import WorldConfig, simulate_log
from fsd.data.transforms import AugmentConfig
from fsd.models.config import FSDConfig, small_config
from fsd.models.fsd import FSD
from fsd.ops.iou3d import iou_3d
from fsd.structures import Frame


def make_frames(
    cache: Path, logs: range, frames_per_log: int, stride: int, max_range: float = 75.0
) -> list[list[Frame]]:
    cache.mkdir(parents=True, exist_ok=True)
    out = []
    for i in logs:
        f = cache / f"log{i}_{frames_per_log}_{stride}_{max_range:g}.pkl"
        if f.exists():
            out.append(pickle.loads(f.read_bytes()))
            continue
        frames = list(
            simulate_log(
                WorldConfig.cpu_demo(max_range), seed=1234, num_frames=frames_per_log * stride, log_index=i
            )
        )
        frames = frames[::stride]
        atomic.write_bytes(f, pickle.dumps(frames))
        out.append(frames)
    return out


def vehicle_ap(
    preds: list[tuple[np.ndarray, np.ndarray]], gts: list[tuple[np.ndarray, np.ndarray]], iou_thr: float = 0.7
) -> float:
    """preds: per frame (boxes (K, 7), scores (K,)); gts: per frame (boxes (M, 7), num_points (M,))."""
    records = []
    num_gt = 0
    for (pb, ps), (gb, gn) in zip(preds, gts):
        level1 = gn > 5
        num_gt += int(level1.sum())
        order = np.argsort(-ps)
        pb, ps = pb[order], ps[order]
        if len(gb) and len(pb):
            iou = iou_3d(torch.from_numpy(pb).double(), torch.from_numpy(gb).double()).numpy()
        else:
            iou = np.zeros((len(pb), len(gb)))
        used = np.zeros(len(gb), dtype=bool)
        for k in range(len(pb)):
            cand = np.where((iou[k] >= iou_thr) & ~used)[0]
            if len(cand):
                j = cand[np.argmax(iou[k, cand])]
                used[j] = True
                if level1[j]:
                    records.append((ps[k], 1))
                # matched to a LEVEL_2 GT: ignored
            else:
                records.append((ps[k], 0))
    if num_gt == 0:
        return float("nan")
    if not records:
        return 0.0
    rec = np.array(sorted(records, key=lambda r: -r[0]))
    tp = np.cumsum(rec[:, 1])
    fp = np.cumsum(1 - rec[:, 1])
    recall = tp / num_gt
    precision = tp / np.maximum(tp + fp, 1e-9)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    r_prev = np.concatenate([[0.0], recall[:-1]])
    return float(np.sum((recall - r_prev) * envelope))


def evaluate(model: FSD, frames: list[Frame], cfg: FSDConfig, cmap: ClassMap) -> dict[str, float]:
    ds = DetectionDataset([frames], cmap, cfg.point_range)
    preds, gts = [], []
    vid = cfg.class_names.index("Vehicle")
    t0 = time.time()
    for i in range(len(ds)):
        fr = ds[i]
        batch = collate([fr], cmap, cfg.point_channels)
        out = model.predict(batch)
        assert isinstance(out, list)
        det = out[0]
        m = det.labels == vid
        preds.append((det.boxes[m].double().numpy(), det.scores[m].double().numpy()))
        lab = cmap.indices(fr.class_names)
        gm = lab == vid
        gts.append((fr.boxes.tensor[gm, :7], fr.num_interior_pts[gm]))
    n_pred = sum(len(p[1]) for p in preds)
    return {
        "vehicle_l1_ap70": vehicle_ap(preds, gts, 0.7),
        "vehicle_l1_ap50": vehicle_ap(preds, gts, 0.5),
        "num_pred": n_pred,
        "num_gt_l1": int(sum((g[1] > 5).sum() for g in gts)),
        "eval_s": time.time() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=6.0, help="training wall budget")
    ap.add_argument("--train-logs", type=int, default=8)
    ap.add_argument("--val-logs", type=int, default=2)
    ap.add_argument("--frames", type=int, default=12, help="frames per log")
    ap.add_argument("--stride", type=int, default=5, help="keep every k-th simulated sweep")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument(
        "--range", type=float, default=40.0, dest="max_range", help="sensor range (m), as the demo"
    )
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--rotation", type=float, default=math.pi / 4, help="global rotation augmentation, radians"
    )
    ap.add_argument("--encoder", choices=["unet", "sst"], default=None)
    ap.add_argument("--variant", choices=["plain", "agg", "nogc", "fsd"], default=None)
    ap.add_argument("--voxel", type=float, nargs=3, default=None)
    ap.add_argument(
        "--set", nargs="*", default=[], help="dotted model overrides, e.g. grouping.warmup_iters=50"
    )
    ap.add_argument("--cache", type=Path, default=Path("/tmp/fsd_train_small_cache"))
    ap.add_argument("--out", type=Path, default=None, help="write the result JSON here")
    ap.add_argument("--save", type=Path, default=None, help="write {'model': state_dict, 'config': ...} here")
    ap.add_argument("--section", action="store_true", help="write the result into docs/benchmarks.md")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    cfg = small_config()
    enc = cfg.encoder
    if args.encoder:
        enc = dataclasses.replace(enc, kind=args.encoder)
    if args.voxel:
        enc = dataclasses.replace(enc, voxel_size=tuple(args.voxel))
    cfg = dataclasses.replace(cfg, encoder=enc, variant=args.variant or cfg.variant)
    if args.set:
        from fsd.config import apply_overrides, from_dict, to_dict

        cfg = from_dict(FSDConfig, apply_overrides(to_dict(cfg), args.set))
    cmap = ClassMap(cfg.class_names)

    t0 = time.time()
    train_logs = make_frames(args.cache, range(args.train_logs), args.frames, args.stride, args.max_range)
    val_logs = make_frames(
        args.cache, range(1000, 1000 + args.val_logs), args.frames, args.stride, args.max_range
    )
    print(f"data ready in {time.time() - t0:.0f}s", flush=True)
    aug = AugmentConfig(rotation=(-args.rotation, args.rotation))
    ds = DetectionDataset(train_logs, cmap, cfg.point_range, augment_config=aug)

    model = FSD(cfg)
    model.train()
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": 0.01}, {"params": no_decay, "weight_decay": 0.0}],
        lr=args.lr,
        betas=(0.9, 0.99),
    )
    budget = args.minutes * 60
    # Step time is unknown up front: schedule on elapsed time (one-cycle over the wall budget).
    start = time.time()
    step = 0
    rng = np.random.default_rng(0)
    hist: list[float] = []
    while True:
        frac = (time.time() - start) / budget
        if frac >= 1:
            break
        warm = 0.1
        if frac < warm:
            lr = args.lr * (0.1 + 0.9 * frac / warm)
        else:
            lr = args.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * (frac - warm) / (1 - warm))))
        for g in opt.param_groups:
            g["lr"] = lr
        ds.set_epoch(step)
        idx = rng.choice(len(ds), size=args.batch, replace=False)
        batch = collate([ds[int(i)] for i in idx], cmap, cfg.point_channels)
        losses = model(batch, step)
        opt.zero_grad()
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        hist.append(float(losses["loss"].detach()))
        if step % 20 == 0:
            parts = " ".join(f"{k[5:]}={float(v):.3f}" for k, v in losses.items() if k != "loss")
            print(
                f"step {step} t={time.time() - start:.0f}s lr={lr:.2e} "
                f"loss={np.mean(hist[-20:]):.3f} {parts}",
                flush=True,
            )
        step += 1
    train_s = time.time() - start
    model.eval()
    res = evaluate(model, [f for log in val_logs for f in log], cfg, cmap)
    res.update({"steps": step, "train_s": train_s, "frames_per_s": step * args.batch / train_s})
    print(json.dumps(res), flush=True)
    if args.save:
        from fsd.config import to_dict

        with atomic.atomic_path(args.save) as tmp:
            torch.save({"model": model.state_dict(), "config": to_dict(cfg)}, tmp)
    if args.section:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _report import markdown_table, write_section

        rows = [
            [
                cfg.variant,
                cfg.encoder.kind,
                str(cfg.encoder.voxel_size),
                step,
                round(train_s),
                round(res["frames_per_s"], 3),
                round(res["vehicle_l1_ap70"], 3),
                round(res["vehicle_l1_ap50"], 3),
            ]
        ]
        note = (
            f"{args.train_logs} training logs x {args.frames} sweeps, {args.val_logs} held-out logs, batch "
            f"{args.batch}, peak lr {args.lr}, torch threads {args.threads}; AP pooled over held-out sweeps, "
            "LEVEL_1 = GT with > 5 points. The 2-core machine was shared with other jobs."
        )
        write_section(
            "FSD small training on synthetic logs",
            note
            + "\n\n"
            + markdown_table(
                [
                    "variant",
                    "encoder",
                    "voxel",
                    "steps",
                    "train s",
                    "frames/s",
                    "Vehicle L1 AP@0.7",
                    "AP@0.5",
                ],
                rows,
            ),
        )
    if args.out:
        atomic.write_text(
            args.out,
            json.dumps(
                {"result": res, "args": {k: str(v) for k, v in vars(args).items()}},
                indent=1,
            ),
        )


if __name__ == "__main__":
    main()
