"""FSD++ measurements (issue "FSD++"), written to docs/benchmarks.md.

Part ``residual`` (no model): residual point ratio against the RPP quantization size on synthetic 64-beam logs
and on the real AV2 pair, with the dynamic / static keep rates from the AV2 flow labels; input points of FSD++
(residual points, max age 2, plus skeleton points of 6 previous frames cropped with the GT boxes as seeds)
against the 6-frame concatenation.

Part ``models``: trains single-frame FSD, FSD++ (offline predictions of that FSD as seeds) and FSD_6f with the
same step budget on synthetic logs, then measures accuracy on held-out logs (FSD++ runs as the online stream),
per-frame latency, input sizes, and recall of emerging objects for max age 1, 2, 3.

    python benchmarks/temporal.py [--part residual|models|all] [--steps 300]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pyarrow.feather as feather  # noqa: E402

from _report import markdown_table, write_section  # noqa: E402
from fsd.data.loading import open_log  # noqa: E402
from fsd.data.synthetic import WorldConfig, simulate_log  # noqa: E402
from fsd.structures import Frame  # noqa: E402
from fsd.temporal.residual import residual_mask, to_current_frame  # noqa: E402
from fsd.temporal.skeleton import SkeletonConfig, sample_skeleton_points  # noqa: E402
from fsd.temporal.super_sparse import TimedPoints, build_super_sparse_input, concat_frames  # noqa: E402

AV2_LOG = Path(__file__).resolve().parents[2] / "shared/data/av2/val/7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
CELLS = (0.15, 0.25, 0.35)


def _timed(frame: Frame, channels: int = 4) -> TimedPoints:
    return TimedPoints(
        torch.from_numpy(frame.points[:, :channels].copy()), frame.city_T_ego, frame.timestamp_ns
    )


def residual_part(num_logs: int, num_frames: int) -> str:
    rows = []
    world = WorldConfig()
    logs = [list(simulate_log(world, seed=100 + k, num_frames=num_frames)) for k in range(num_logs)]
    for s in CELLS:
        cell = (s, s, 0.4)
        ratios = []
        for frames in logs:
            tp = [_timed(f, 3) for f in frames]
            for i in range(5, len(tp)):
                inp = build_super_sparse_input(tp[i], tp[i - 5 : i][::-1], [], [], cell, 0)
                ratios.append(inp.num_residual / len(tp[i].points))
        rows.append(["synthetic 64-beam, B = 5", f"{s}", f"{np.median(ratios):.1%}", "", ""])
    if AV2_LOG.exists():
        seq = open_log(AV2_LOG)
        t0, t1 = seq[0], seq[1]
        dynamic = feather.read_table(AV2_LOG / "flow_labels.feather").column("dynamic").to_numpy()
        # Flow labels belong to t0: t0 is the current sweep, t1 the base frame.
        base = to_current_frame(torch.from_numpy(t1.xyz.copy()), t1.city_T_ego, t0.city_T_ego)
        for s in CELLS:
            keep = residual_mask(torch.from_numpy(t0.xyz.copy()), [base], (s, s, 0.4)).numpy()
            rows.append(
                [
                    "real AV2 pair (t0 vs t1), B = 1",
                    f"{s}",
                    f"{keep.mean():.1%}",
                    f"{keep[dynamic].mean():.1%}",
                    f"{keep[~dynamic].mean():.1%}",
                ]
            )
    table = markdown_table(["input", "s (m, xy)", "residual ratio", "dynamic kept", "static kept"], rows)

    # Input points: FSD++ (M = 2, N = 6, random skeleton sampling in GT boxes + 1 m) vs 6-frame concatenation.
    sizes: dict[str, list[int]] = {"single": [], "fsdpp": [], "concat6": []}
    gen = torch.Generator().manual_seed(0)
    for frames in logs:
        tp = [_timed(f) for f in frames]
        skel = [
            TimedPoints(
                sample_skeleton_points(
                    t.points, torch.from_numpy(f.boxes.tensor[:, :7]).float(), SkeletonConfig(), gen
                ),
                t.city_T_ego,
                t.timestamp_ns,
            )
            for t, f in zip(tp, frames)
        ]
        residuals = [
            build_super_sparse_input(tp[i], tp[max(0, i - 5) : i][::-1], [], [], (0.25, 0.25, 0.4), 0)
            for i in range(len(tp))
        ]
        for i in range(6, len(tp)):
            past_res = [TimedPoints(residuals[i - 1].residual, tp[i - 1].city_T_ego, tp[i - 1].timestamp_ns)]
            inp = build_super_sparse_input(
                tp[i], tp[i - 5 : i][::-1], past_res, skel[i - 6 : i][::-1], (0.25, 0.25, 0.4), 500
            )
            sizes["single"].append(len(tp[i].points))
            sizes["fsdpp"].append(int(inp.points.shape[0]))
            sizes["concat6"].append(int(concat_frames(tp[i], tp[i - 5 : i][::-1]).shape[0]))
    med = {k: float(np.median(v)) for k, v in sizes.items()}
    size_table = markdown_table(
        ["input", "median points per frame", "vs 6-frame concat"],
        [
            ["single sweep", int(med["single"]), f"{med['single'] / med['concat6']:.2f}"],
            ["FSD++ (M = 2, N = 6, s = 0.25 m)", int(med["fsdpp"]), f"{med['fsdpp'] / med['concat6']:.2f}"],
            ["6-frame concatenation", int(med["concat6"]), "1.00"],
        ],
    )
    return (
        f"Residual point ratio (paper on Waymo: 17.4 %, 9.6 %, 6.0 % for s = 0.15, 0.25, 0.35 m); synthetic: "
        f"{num_logs} logs x {num_frames} sweeps of the default 64-beam world, median over sweeps.\n\n"
        f"{table}\n\n"
        f"Input size (skeleton points cropped with the GT boxes as seed predictions; target: FSD++ at most a "
        f"quarter of the 6-frame concatenation).\n\n{size_table}"
    )


def _evaluate_stream(cfg, model, seed_model, sequences, max_age):  # type: ignore[no-untyped-def]
    """Run the online stream over every held-out log; -> frames, detections, per-frame stats."""
    from dataclasses import replace

    from fsd.data.dataset import ClassMap, keep_mapped_boxes
    from fsd.data.transforms import range_crop
    from fsd.temporal.stream import Stream

    cmap = ClassMap(cfg.model.class_names, cfg.data.class_map)
    stream = Stream(model, seed_model, replace(cfg.temporal.stream, max_age=max_age))
    frames, dets, stats = [], [], []
    for seq in sequences:
        for i in range(len(seq)):
            frame = keep_mapped_boxes(range_crop(seq[i], cfg.data.point_range), cmap)
            out = stream.step(frame)
            names = np.array([cmap.model_class(str(c)) for c in frame.class_names], dtype=str).reshape(-1)
            frames.append(replace(frame, class_names=names))
            dets.append(out.detections)
            stats.append(out)
    return frames, dets, stats


def _emerging(frames, dets):  # type: ignore[no-untyped-def]
    from fsd.engine.evaluate import rename_classes, waymo_name
    from fsd.eval.breakdowns import emerging_recall
    from fsd.eval.io import waymo_tables_from_frames

    f, d = rename_classes(frames, dets, waymo_name)
    gt, pred = waymo_tables_from_frames(f, d)
    tracks = np.concatenate([x.track_ids for x in f])
    logs = np.concatenate([np.full(len(x.boxes), x.log_id) for x in f])
    ts = np.concatenate([np.full(len(x.boxes), x.timestamp_ns, np.int64) for x in f])
    r = emerging_recall(gt, pred, tracks, logs, ts, k=3, score_cutoff=0.3)
    return r["EMERGING_TYPE_VEHICLE"].recall, r["EXISTING_TYPE_VEHICLE"].recall


def models_part(steps: int, workdir: Path) -> str:
    from dataclasses import replace

    from fsd.cli import main
    from fsd.data.synthetic import write_dataset
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import eval_dataset, open_split
    from fsd.engine.evaluate import run_inference, waymo_metrics

    data = workdir / "data"
    world = WorldConfig.cpu_demo(40.0)
    write_dataset(data, "train", 6, 20, seed=0, config=world, progress=print)
    write_dataset(data, "val", 2, 20, seed=1000, config=world, progress=print)
    common = ["--data", str(data), "--set", f"train.max_steps={steps}", "--set", "train.device=cpu"]
    temporal = ["--set", "model.point_channels=[x, y, z, intensity, time]"]
    t0 = time.monotonic()
    assert main(["train", "small", *common, "--out", str(workdir / "fsd")]) == 0
    offline = workdir / "offline_train.feather"
    assert (
        main(
            [
                "predict",
                "small",
                "--ckpt",
                str(workdir / "fsd/last.pt"),
                "--data",
                str(data),
                "--split",
                "train",
                "--out",
                str(offline),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "train",
                "small",
                *common,
                *temporal,
                "--out",
                str(workdir / "fsdpp"),
                "--set",
                "temporal.input=fsdpp",
                "--set",
                f"temporal.offline_predictions={offline}",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "train",
                "small",
                *common,
                *temporal,
                "--out",
                str(workdir / "fsd6f"),
                "--set",
                "temporal.input=concat",
                "--set",
                "temporal.concat_frames=6",
            ]
        )
        == 0
    )
    train_s = time.monotonic() - t0

    val = open_split(data, "val")
    rows = []
    ap_key = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"

    def timed_inference(name: str, ckpt: Path, overrides: list[str]) -> None:
        model, ck = model_from_checkpoint(ckpt)
        cfg = replace(load_run_config("small", [f"data.root={data}", *overrides]), model=ck.model)
        ds = eval_dataset(cfg, val)
        times: list[float] = []
        sizes: list[int] = []

        def progress(done: int, total: int) -> None:
            times.append(time.perf_counter())

        start = time.perf_counter()
        frames, dets = run_inference(model, ds, cfg.model.point_channels, "cpu", 1, progress)
        lat = np.diff([start, *times]) * 1e3
        sizes = [f.num_points for f in frames]
        m = waymo_metrics(frames, dets) or {}
        emerging, existing = _emerging(frames, dets)
        rows.append(
            [
                name,
                f"{m.get(ap_key, {}).get('AP', 0.0):.3f}",
                f"{np.median(lat):.0f}",
                int(np.median(sizes)),
                f"{emerging:.3f}",
                f"{existing:.3f}",
            ]
        )

    timed_inference("FSD (single sweep)", workdir / "fsd/last.pt", [])
    timed_inference(
        "FSD_6f (6-sweep concat)",
        workdir / "fsd6f/last.pt",
        ["temporal.input=concat", "temporal.concat_frames=6", "model.point_channels=[x,y,z,intensity,time]"],
    )
    model, ck = model_from_checkpoint(workdir / "fsdpp/last.pt")
    seed_model, _ = model_from_checkpoint(workdir / "fsd/last.pt")
    cfg = replace(load_run_config("small", [f"data.root={data}"]), model=ck.model, temporal=ck.temporal)
    for age in (1, 2, 3):
        frames, dets, stats = _evaluate_stream(cfg, model, seed_model, val, age)
        steady = [s for s in stats if not s.is_seed]
        m = waymo_metrics(frames, dets) or {}
        emerging, existing = _emerging(frames, dets)
        rows.append(
            [
                f"FSD++ stream (max age {age})",
                f"{m.get(ap_key, {}).get('AP', 0.0):.3f}",
                f"{np.median([s.latency_ms['total'] for s in steady]):.0f}",
                int(np.median([s.num_input_points for s in steady])),
                f"{emerging:.3f}",
                f"{existing:.3f}",
            ]
        )
    table = markdown_table(
        [
            "model",
            "Vehicle L1 AP (IoU 0.7)",
            "median latency (ms)",
            "median input points",
            "emerging recall (first 3 sweeps)",
            "existing recall",
        ],
        rows,
    )
    return (
        f"Small CPU config, {steps} training steps per model on 6 synthetic logs x 20 sweeps (40 m range), "
        f"held-out 2 logs x 20 sweeps; training took {train_s / 60:.1f} min in all. FSD++ is trained with "
        f"max age 2 on offline predictions of the FSD above and run as the online stream seeded by it; the "
        f"max-age rows reuse one FSD++ model (the paper trains one per age). Recall at score 0.3, Waymo "
        f"matching; an object is emerging in the first 3 sweeps of its track when the track starts after the "
        f"log's first sweep.\n\n{table}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=("residual", "models", "all"), default="residual")
    ap.add_argument("--steps", type=int, default=300, help="training steps per model (part models)")
    ap.add_argument("--logs", type=int, default=3, help="synthetic logs for part residual")
    ap.add_argument("--frames", type=int, default=12, help="sweeps per synthetic log for part residual")
    args = ap.parse_args()
    if args.part in ("residual", "all"):
        text = residual_part(args.logs, args.frames)
        print(text)
        write_section("FSD++ residual points and input size", text)
    if args.part in ("models", "all"):
        with tempfile.TemporaryDirectory() as tmp:
            text = models_part(args.steps, Path(tmp))
        print(text)
        write_section("FSD++ accuracy, latency and max age", text)
