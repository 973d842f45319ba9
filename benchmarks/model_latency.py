"""FSD per-stage latency and peak memory on the real AV2 sweep, and training throughput on synthetic frames.

Writes the section "FSD per-stage latency" of docs/benchmarks.md. Each configuration runs in a fresh process
(peak RSS is per process; on CUDA the peak allocated memory is reported). Without ``--ckpt`` the model is
randomly initialised; then the segmentation bias is calibrated so that ``--fg-fraction`` of the points pass
each class's threshold, which gives grouping / SIR / group correction a realistic amount of work.

    .venv/bin/python benchmarks/model_latency.py --threads 1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

SHARED = Path(os.environ.get("FSD_SHARED", Path(__file__).resolve().parents[2] / "shared"))
AV2_LOG = SHARED / "data" / "av2" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
STAGES = ("voxelize+encoder", "seg+vote", "grouping", "sir", "nms", "group_correction")


def build(name: str):  # type: ignore[no-untyped-def]
    from fsd.models.config import FSDConfig, small_config

    if name == "ckpt":  # replaced by the checkpoint's own config
        return small_config()
    if name == "small-unet":
        cfg = small_config()
        enc = dataclasses.replace(cfg.encoder, kind="unet", voxel_size=(0.3, 0.3, 0.3))
        return dataclasses.replace(cfg, encoder=enc)
    if name == "small-sst":
        return small_config()
    if name == "waymo-unet":
        return dataclasses.replace(
            FSDConfig(), point_channels=("x", "y", "z", "intensity"), tanh_channels=("intensity",)
        )
    raise ValueError(f"unknown configuration {name!r}")


def calibrate(model, batch, fraction: float) -> None:  # type: ignore[no-untyped-def]
    """Shift the segmentation bias so that ``fraction`` of the points exceed each class's threshold."""
    import torch

    cfg = model.config
    with torch.no_grad():
        model.eval()
        pts, bidx = model.prepare(batch)
        feat = model.encode(pts, model.voxelize(pts, bidx, batch.batch_size))
        logits, _ = model.seg_head(feat)
        for c, thr in enumerate(cfg.grouping.score_thresholds):
            q = torch.quantile(logits[:, c], 1 - fraction)
            model.seg_head.seg.bias[c] += float(torch.logit(torch.tensor(thr))) - float(q) + 1e-3


def child(name: str, ckpt: str | None, repeats: int, fraction: float, threads: int, device: str) -> None:
    import torch

    from fsd.data.av2 import read_sweep
    from fsd.models.fsd import FSD
    from fsd.structures import PointBatch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    sweep = sorted((AV2_LOG / "sensors" / "lidar").glob("*.feather"))[0]
    pts = read_sweep(sweep, ("x", "y", "z", "intensity"))
    cfg = build(name)
    state = None
    if ckpt:
        from fsd.config import from_dict
        from fsd.models.config import FSDConfig

        state = torch.load(ckpt, map_location="cpu")
        if name == "ckpt":
            # `fsd train` / `fsd demo` store the whole run config, benchmarks/train_small.py the model's only
            model_cfg = state["config"].get("model", state["config"])
            cfg = from_dict(FSDConfig, model_cfg)
    model = FSD(cfg)
    if state is not None and name == "ckpt":
        model.load_state_dict(state["model"])
    model.to(device)
    batch = PointBatch(
        torch.from_numpy(pts), torch.zeros(len(pts), dtype=torch.long), 1, ("x", "y", "z", "intensity")
    ).to(device)
    if name != "ckpt":
        calibrate(model, batch, fraction)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    runs = []
    for i in range(repeats + 1):
        t = time.perf_counter()
        dets, inter = model.predict_with_intermediates(batch)
        total = time.perf_counter() - t
        if i:
            runs.append((inter.timings, total))
    med = {s: statistics.median(r[0].get(s, 0.0) for r in runs) * 1000 for s in STAGES}
    med["total"] = statistics.median(r[1] for r in runs) * 1000
    peak = (
        torch.cuda.max_memory_allocated() / 2**20
        if device.startswith("cuda")
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    )
    out = {
        "name": name,
        "points_in_range": int(inter.xyz.shape[0]),
        "points": int(len(pts)),
        "groups": inter.grouping.num_groups if inter.grouping is not None else 0,
        "proposals": len(inter.proposals) if inter.proposals is not None else 0,
        "detections": len(dets[0]),
        "ms": med,
        "peak_mb": peak,
        "rss_before_mb": rss0,
        "train_fps": train_throughput(cfg, threads, device),
    }
    print("RESULT " + json.dumps(out), flush=True)


def train_throughput(cfg, threads: int, device: str, steps: int = 3) -> float:  # type: ignore[no-untyped-def]
    """Frames per second of training steps (batch 2, AdamW) on synthetic 32-beam frames."""
    import torch

    from fsd.data.dataset import ClassMap, DetectionDataset, collate
    from fsd.data.synthetic import WorldConfig, simulate_log
    from fsd.models.fsd import FSD

    frames = list(simulate_log(WorldConfig.cpu_demo(), seed=7, num_frames=4))
    cmap = ClassMap(cfg.class_names)
    ds = DetectionDataset([frames], cmap, cfg.point_range)
    model = FSD(cfg).to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    times = []
    for s in range(steps + 1):
        batch = collate([ds[(2 * s) % 4], ds[(2 * s + 1) % 4]], cmap, cfg.point_channels).to(device)
        t = time.perf_counter()
        loss = model(batch, s)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if s:
            times.append(time.perf_counter() - t)
    return 2 / statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="*", default=["small-unet", "small-sst"])
    ap.add_argument("--ckpt", default=None, help="checkpoint of fsd train / fsd demo / train_small.py")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fg-fraction", type=float, default=0.05)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.ckpt, args.repeats, args.fg_fraction, args.threads, args.device)
        return
    if not AV2_LOG.exists():
        print(f"skipped: the AV2 log {AV2_LOG} is absent (set FSD_SHARED)")
        return
    rows = []
    for name in args.configs:
        cmd = [
            sys.executable,
            __file__,
            "--child",
            name,
            "--repeats",
            str(args.repeats),
            "--fg-fraction",
            str(args.fg_fraction),
            "--threads",
            str(args.threads),
            "--device",
            args.device,
        ]
        if args.ckpt:
            cmd += ["--ckpt", args.ckpt]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
        if proc.returncode or not line:
            print(proc.stdout, proc.stderr)
            raise SystemExit(f"{name} failed")
        r = json.loads(line[0][7:])
        print(r, flush=True)
        rows.append(
            [r["name"], f"{r['points_in_range']}/{r['points']}", r["groups"], r["proposals"]]
            + [round(r["ms"][s], 1) for s in (*STAGES, "total")]
            + [round(r["peak_mb"]), round(r["train_fps"], 3)]
        )
    from _report import markdown_table, write_section

    headers = [
        "config",
        "points (in range / sweep)",
        "groups",
        "proposals",
        *[f"{s} ms" for s in STAGES],
        "total ms",
        "peak MB",
        "train frames/s",
    ]
    note = (
        f"One AV2 val sweep, batch 1, device {args.device}, torch threads {args.threads}, median of "
        f"{args.repeats} runs after one warm-up. "
        + "Config `ckpt`: the weights and config of `--ckpt` (of `fsd train` / `fsd demo` / train_small.py). "
        "Other "
        f"configs: random weights, segmentation bias calibrated so that {args.fg_fraction:.0%} of the points "
        "are foreground per class."
        + " Peak MB: process peak RSS on CPU (includes the interpreter and torch, about 400 MB), peak "
        "allocated on CUDA. Train frames/s: training steps of batch 2 on synthetic 32-beam sweeps (~30k "
        "points). The shared 2-core machine was heavily loaded by other jobs: absolute CPU numbers are "
        "pessimistic and noisy."
    )
    write_section("FSD per-stage latency", note + "\n\n" + markdown_table(headers, rows))


if __name__ == "__main__":
    main()
