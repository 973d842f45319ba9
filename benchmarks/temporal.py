"""FSD++ measurements (issue "FSD++"), written to docs/benchmarks.md.

Part ``residual`` (no model): residual point ratio against the RPP quantization size on synthetic 64-beam logs
and on the real AV2 pair, with the dynamic / static keep rates from the AV2 flow labels; input points of FSD++
(residual points, max age 2, plus skeleton points of 6 previous frames cropped with the GT boxes as seeds)
against the 6-frame concatenation.

Part ``models``: trains single-frame FSD (as ``fsd demo`` does), FSD++ (offline predictions of that FSD as
seeds) and FSD_6f with the same step budget on synthetic logs, then runs the three side by side on held-out
logs (FSD++ as the online stream): accuracy, per-frame latency, input sizes, and recall of emerging objects
for max age 1, 2, 3. Trained models stay in ``--workdir`` and are reused by a later run.

    python benchmarks/temporal.py [--part residual|models|all] [--steps 400] [--workdir DIR]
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


# The data and the seed FSD are those of `fsd demo --steps STEPS --threads 1` with logs long enough for a
# temporal model: 16 training logs x 10 sweeps (the demo's 16 worlds, seed 0) and 3 held-out logs x 20 sweeps
# (seed 1000).
DEMO_ARGS = ["--frames", "10", "--val-logs", "3", "--val-frames", "20", "--workers", "1", "--keep-data"]
STEADY_FROM = (
    6  # sweeps of a log before every model has its full history (N = 6 skeleton sweeps, 5 + 1 concat)
)


def _train_models(steps: int, steps_6f: int, threads: int, workdir: Path) -> dict[str, float]:
    """Train (or reuse from ``workdir``) FSD, FSD++ and FSD_6f; -> training minutes per model."""
    import json

    from fsd.cli import main

    minutes: dict[str, float] = {}
    fsd_dir = workdir / "fsd"
    data = fsd_dir / "data"
    if not (fsd_dir / "demo.json").exists():  # written when the demo has finished
        args = ["demo", "--out", str(fsd_dir), "--steps", str(steps), "--threads", str(threads)]
        assert main([*args, *DEMO_ARGS, "--budget-minutes", "600"]) == 0
    minutes["fsd"] = json.loads((fsd_dir / "demo.json").read_text())["timings"]["train_s"] / 60
    offline = workdir / "offline_train.feather"
    if not offline.exists():
        ckpt = str(fsd_dir / "train/last.pt")
        cmd = [
            "predict",
            "small",
            "--ckpt",
            ckpt,
            "--data",
            str(data),
            "--split",
            "train",
            "--out",
            str(offline),
        ]
        assert main(cmd) == 0
    # The demo's training settings (fsd.cli.demo: seed, cached sweeps, one loader process).
    sets = [
        "train.device=cpu",
        "train.seed=0",
        "data.cache=true",
        "data.num_workers=1",
        "model.point_channels=[x, y, z, intensity, time]",
    ]
    runs = {
        "fsdpp": [
            "temporal.input=fsdpp",
            f"temporal.offline_predictions={offline}",
            f"train.max_steps={steps}",
        ],
        "fsd6f": ["temporal.input=concat", "temporal.concat_frames=6", f"train.max_steps={steps_6f}"],
    }
    common = ["--data", str(data)] + [x for kv in sets for x in ("--set", kv)]
    for name, extra in runs.items():
        out = workdir / name
        stamp = out / "train_minutes.txt"  # written when the training run has finished
        if not stamp.exists():
            t0 = time.monotonic()
            flags = [x for kv in extra for x in ("--set", kv)]
            assert main(["train", "small", *common, *flags, "--out", str(out)]) == 0
            stamp.write_text(f"{(time.monotonic() - t0) / 60:.2f}\n")
        minutes[name] = float(stamp.read_text())
    return minutes


def models_part(
    steps: int, steps_6f: int, threads: int, workdir: Path, eval_sweeps: int | None = None
) -> str:
    from collections import deque
    from dataclasses import replace

    from fsd.data.dataset import ClassMap, keep_mapped_boxes
    from fsd.data.transforms import range_crop
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split
    from fsd.engine.evaluate import waymo_metrics
    from fsd.structures import PointBatch
    from fsd.temporal.skeleton import select_seed_boxes
    from fsd.temporal.stream import TIME_CHANNEL, Stream

    minutes = _train_models(steps, steps_6f, threads, workdir)
    data = workdir / "fsd/data"
    fsd, fsd_ck = model_from_checkpoint(workdir / "fsd/train/last.pt")
    fsd6f, f6_ck = model_from_checkpoint(workdir / "fsd6f/last.pt")
    fsdpp, pp_ck = model_from_checkpoint(workdir / "fsdpp/last.pt")
    cfg = load_run_config("small", [f"data.root={data}"])
    cmap = ClassMap(fsd_ck.model.class_names, cfg.data.class_map)
    channels = tuple(fsd_ck.model.point_channels)
    stream_cfg = pp_ck.temporal.stream
    ages = (1, 2, 3)
    names = ["FSD (single sweep)", "FSD_6f (6-sweep concat)"] + [f"FSD++ stream (max age {a})" for a in ages]

    def batch(points: torch.Tensor, chans: tuple[str, ...]) -> PointBatch:
        return PointBatch(points, torch.zeros(points.shape[0], dtype=torch.long), 1, chans)

    frames: list[Frame] = []
    dets: dict[str, list] = {n: [] for n in names}  # type: ignore[type-arg]
    latency: dict[str, list[float]] = {n: [] for n in names}
    points: dict[str, list[int]] = {n: [] for n in names}
    stages: dict[int, list[dict[str, float]]] = {a: [] for a in ages}
    parts: dict[int, list[tuple[int, int, int, int, int]]] = {a: [] for a in ages}
    val = open_split(data, "val")
    eval_lens = [min(len(q), eval_sweeps or len(q)) for q in val]
    for seq in val:
        streams = {a: Stream(fsdpp, fsd, replace(stream_cfg, max_age=a), keep_inputs=True) for a in ages}
        previous: deque[TimedPoints] = deque(maxlen=5)
        for i in range(min(len(seq), eval_sweeps or len(seq))):
            frame = keep_mapped_boxes(range_crop(seq[i], cfg.data.point_range), cmap)
            gt_names = np.array([cmap.model_class(str(c)) for c in frame.class_names], dtype=str).reshape(-1)
            frames.append(replace(frame, class_names=gt_names))
            cols = [frame.channels.index(c) for c in channels]
            current = TimedPoints(
                torch.from_numpy(np.ascontiguousarray(frame.points[:, cols])),
                frame.city_T_ego,
                frame.timestamp_ns,
            )
            steady = i >= STEADY_FROM
            # One sweep, all models back to back (same machine state); each timed from the sweep in memory.
            with torch.no_grad():
                t0 = time.perf_counter()
                d = fsd.predict(batch(current.points, channels))[0]
                ms = (time.perf_counter() - t0) * 1e3
                dets[names[0]].append(d)
                if steady:
                    latency[names[0]].append(ms)
                    points[names[0]].append(int(current.points.shape[0]))
                t0 = time.perf_counter()
                concat = concat_frames(current, list(previous)[::-1])
                d = fsd6f.predict(batch(concat, (*channels, TIME_CHANNEL)))[0]
                ms = (time.perf_counter() - t0) * 1e3
                dets[names[1]].append(d)
                if steady:
                    latency[names[1]].append(ms)
                    points[names[1]].append(int(concat.shape[0]))
            previous.append(current)
            for a, name in zip(ages, names[2:]):
                out = streams[a].step(frame)
                dets[name].append(out.detections)
                if steady:
                    latency[name].append(out.latency_ms["total"])
                    points[name].append(out.num_input_points)
                    stages[a].append(out.latency_ms)
                    inp = out.super_sparse
                    assert inp is not None
                    d = out.detections
                    seeds = select_seed_boxes(
                        d.boxes,
                        d.scores,
                        d.labels,
                        stream_cfg.skeleton_score_threshold,
                        stream_cfg.skeleton_nms_iou,
                    )
                    parts[a].append(
                        (
                            inp.num_residual,
                            inp.num_past_residual,
                            inp.num_skeleton,
                            inp.num_padding,
                            int(seeds.shape[0]),
                        )
                    )

    ap_key = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"
    med = {n: float(np.median(latency[n])) for n in names}
    concat_pts = float(np.median(points[names[1]]))
    rows = []
    for n in names:
        m = waymo_metrics(frames, dets[n]) or {}
        emerging, existing = _emerging(frames, dets[n])
        p = float(np.median(points[n]))
        rows.append(
            [
                n,
                f"{m.get(ap_key, {}).get('AP', 0.0):.3f}",
                f"{med[n]:.0f}",
                f"{med[n] / med[names[0]]:.2f}",
                f"{med[n] / med[names[1]]:.2f}",
                int(p),
                f"{p / concat_pts:.2f}",
                f"{emerging:.3f}",
                f"{existing:.3f}",
            ]
        )
    table = markdown_table(
        [
            "model",
            "Vehicle L1 AP (IoU 0.7)",
            "median latency (ms)",
            "vs FSD",
            "vs FSD_6f",
            "median input points",
            "vs 6f input",
            "emerging recall (first 3 sweeps)",
            "existing recall",
        ],
        rows,
    )
    stage_rows = []
    for a in ages:
        st = {
            k: float(np.median([s.get(k, 0.0) for s in stages[a]])) for k in ("input", "detector", "skeleton")
        }
        pr = np.median(np.array(parts[a]), axis=0)
        stage_rows.append(
            [
                f"max age {a}",
                f"{st['input']:.0f}",
                f"{st['detector']:.0f}",
                f"{st['skeleton']:.0f}",
                *(int(x) for x in pr),
            ]
        )
    stage_table = markdown_table(
        [
            "FSD++ stream",
            "input building ms",
            "detector ms",
            "skeleton sampling ms",
            "residual pts",
            "past residual pts",
            "skeleton pts",
            "padding pts",
            "seed boxes",
        ],
        stage_rows,
    )
    n_steady = len(latency[names[0]])
    sc = stream_cfg
    demo_cmd = f"fsd demo --steps {steps} --threads {threads} {' '.join(DEMO_ARGS)}"
    training = " ".join(
        [
            "Training: the packaged small preset (`src/fsd/configs/small.yaml`), batch 2, 1 torch thread;",
            f"{steps} steps for FSD and FSD++, {steps_6f} for FSD_6f"
            + (" (a smaller budget)." if steps_6f != steps else "."),
            f"FSD is `{demo_cmd}` (16 synthetic logs x 10 sweeps, 40 m range,",
            f"copy-paste on); FSD++ (max age {sc.max_age}, trained on offline predictions of that FSD on the",
            "training split) and FSD_6f (6 sweeps concatenated) train on the same sweeps with the demo's",
            "settings and copy-paste off (multi-sweep inputs). Training minutes:",
            f"FSD {minutes['fsd']:.1f}, FSD++ {minutes['fsdpp']:.1f}, FSD_6f {minutes['fsd6f']:.1f}",
            f"(shared machine). Evaluation: {len(val)} held-out logs, {sum(eval_lens)} sweeps in all (seed",
            "1000), every sweep (the",
            "FSD++ stream is seeded by the FSD on the first sweep of a log); Waymo matching; recall at score",
            "0.3, an object is emerging in the first 3 sweeps of its track when the track starts after the",
            f"log's first sweep. The max-age rows run one FSD++ model (trained at max age {sc.max_age}; the",
            "paper trains one per age).",
        ]
    )
    timing = " ".join(
        [
            f"Latency and input points: medians over the {n_steady} sweeps with full history (index >=",
            f"{STEADY_FROM} in each log). All models run one after the other on each sweep in one process",
            "(1 torch thread), each timed from the sweep in memory to its detections: FSD_6f includes moving",
            "and concatenating the 5 cached previous sweeps, FSD++ the whole stream step (residual points,",
            "input assembly, detector, skeleton sampling for the next steps). Stream settings:",
            f"B = {sc.base_frames}, N = {sc.skeleton_frames}, s = {sc.cell_size}, skeleton points",
            f"{sc.skeleton.mode} with N_T = {sc.skeleton.max_points_per_box} in seed boxes enlarged by",
            f"{sc.skeleton.enlarge:g} m per side; seed boxes: score > {sc.skeleton_score_threshold:g},",
            f"class-wise rotated NMS {sc.skeleton_nms_iou} (the release's seeds are its FSD's final",
            "detections: NMS 0.25, score > 0.1). Targets: FSD++ input <= 0.25x the 6-frame concatenation,",
            "latency <= 1.2x FSD and <= 0.65x FSD_6f, AP >= FSD.",
        ]
    )
    return (
        f"{training}\n\n{timing}\n\n{table}\n\n"
        f"FSD++ stream per stage and input parts (medians over the same sweeps):\n\n{stage_table}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=("residual", "models", "all"), default="residual")
    ap.add_argument("--steps", type=int, default=400, help="training steps per model (part models)")
    ap.add_argument("--steps-6f", type=int, default=None, help="training steps of FSD_6f (default: --steps)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument(
        "--eval-sweeps", type=int, default=None, help="first sweeps of each held-out log (smoke runs)"
    )
    ap.add_argument(
        "--workdir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "fsd_temporal_bench",
        help="data and trained models (part models); existing checkpoints are reused",
    )
    ap.add_argument("--logs", type=int, default=3, help="synthetic logs for part residual")
    ap.add_argument("--frames", type=int, default=12, help="sweeps per synthetic log for part residual")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.part in ("residual", "all"):
        text = residual_part(args.logs, args.frames)
        print(text)
        write_section("FSD++ residual points and input size", text)
    if args.part in ("models", "all"):
        text = models_part(
            args.steps, args.steps_6f or args.steps, args.threads, args.workdir, args.eval_sweeps
        )
        print(text)
        write_section("FSD++ accuracy, latency and max age", text)
