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
from fsd.structures import Detections, Frame, PointBatch  # noqa: E402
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


def sweep_points(frame: Frame, channels: tuple[str, ...]) -> TimedPoints:
    """The sweep's ``channels`` (N, C) float32 with its pose and time, as the stream and FSD_6f cache them."""
    cols = [frame.channels.index(c) for c in channels]
    points = torch.from_numpy(np.ascontiguousarray(frame.points[:, cols]))
    return TimedPoints(points, frame.city_T_ego, frame.timestamp_ns)


def one_sample(points: torch.Tensor, channels: tuple[str, ...]) -> PointBatch:
    """A batch of one sample: points (N, C) with channel names ``channels``."""
    return PointBatch(points, torch.zeros(points.shape[0], dtype=torch.long), 1, channels)


def require_models(workdir: Path, runs: tuple[str, ...]) -> None:
    """Exit (status 0, so that ``make bench`` goes on) with a message when a run directory of
    ``benchmarks/temporal.py --part models`` lacks its checkpoint: the scripts reading them train nothing."""
    paths = [workdir / ("fsd/train" if r == "fsd" else r) / "last.pt" for r in runs]
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        print(
            f"skipped: no trained models at {', '.join(missing)}; train them first with "
            f"`python benchmarks/temporal.py --part models --workdir {workdir}`"
        )
        sys.exit(0)


def _train_one(overrides: list[str], out: Path, init: Path | None) -> None:
    """``fsd train small --set ...`` (what fsd.cli.train does), optionally initialised from a single-frame
    FSD checkpoint (:func:`fsd.temporal.training.init_from_single_frame`)."""
    from fsd.engine.checkpoint import build_model, model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split, train_dataset
    from fsd.engine.train import seed_everything, train
    from fsd.temporal.training import init_from_single_frame

    cfg = load_run_config("small", overrides)
    seed_everything(cfg.train.seed)
    model = build_model(cfg)
    if init is not None:
        single, single_cfg = model_from_checkpoint(init)
        left = init_from_single_frame(
            model,
            single.state_dict(),
            tuple(single_cfg.model.point_channels),
            tuple(cfg.model.point_channels),
        )
        assert not left, f"not initialised from {init}: {left}"
    dataset = train_dataset(cfg, open_split(cfg.data.root, cfg.data.train_split))
    # a run killed part-way (its train_minutes.txt not written) continues from its last checkpoint
    train(cfg, model, dataset, out, resume=(out / "last.pt").exists())


MODELS = (
    "fsdpp",
    "fsdpp_release",
    "fsdpp_init",
    "fsdpp_init_false_seeds",
    "fsdpp_init_false_seeds_paste",
    "fsd6f",
)
# The waymo_fsdpp preset's training and input settings that carry over to the small CPU model (the release's
# configs/fsdpp/fsdpp_waymoD1_1x_7f_6base.py): every channel averaged per 0.05 m voxel, 5 % of the points
# dropped, copy-paste of objects cut from the FSD++ inputs, 512 RoIs per sample, max age 1. Its 0.2 m voxels,
# thresholds and top-k belong to the full-size model and stay the small preset's.
RELEASE_FSDPP = (
    "model.input_voxel_size=[0.05, 0.05, 0.05]",
    "data.augment.point_dropout=0.05",
    "data.copy_paste.multi_sweep=true",
    "model.gc.rois_per_sample=512",
    "temporal.stream.max_age=1",
)
FALSE_SEEDS = 0.5  # temporal.stream.train_seed_insert_fraction of "fsdpp_init_false_seeds"


def _train_models(
    steps: int, steps_6f: int, threads: int, workdir: Path, models: tuple[str, ...] = MODELS
) -> dict[str, float]:
    """Train (or reuse from ``workdir``) FSD and the multi-sweep ``models`` (FSD++ from scratch, FSD++
    initialised from the FSD, FSD_6f); -> training minutes per model."""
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
    runs["fsdpp_release"] = [*runs["fsdpp"], *RELEASE_FSDPP]
    # FSD++ initialised from the trained FSD's weights (not in the paper), then the same schedule as "fsdpp":
    # its weights have seen the FSD's steps plus its own.
    runs["fsdpp_init"] = runs["fsdpp"]
    # ... and with false seeds added to the offline ones in training (not in the paper either).
    runs["fsdpp_init_false_seeds"] = [
        *runs["fsdpp"],
        f"temporal.stream.train_seed_insert_fraction={FALSE_SEEDS}",
    ]
    # ... and with copy-paste of objects cut from the FSD++ inputs (`data.copy_paste.multi_sweep`).
    runs["fsdpp_init_false_seeds_paste"] = [
        *runs["fsdpp_init_false_seeds"],
        "data.copy_paste.multi_sweep=true",
    ]
    common = [f"data.root={data}", *sets]
    for name in models:
        extra = runs[name]
        out = workdir / name
        stamp = out / "train_minutes.txt"  # written when the training run has finished
        if not stamp.exists():
            t0 = time.monotonic()
            _train_one(
                [*common, *extra],
                out,
                init=fsd_dir / "train/last.pt" if name.startswith("fsdpp_init") else None,
            )
            stamp.write_text(f"{(time.monotonic() - t0) / 60:.2f}\n")
        minutes[name] = float(stamp.read_text())
    return minutes


class _Probe:
    """A detector for the stream and the benchmark: ``predict`` as the model's, also keeping the detector's
    per-stage seconds, stage-1 proposals and foreground (grouped) points of the last call."""

    def __init__(self, model: torch.nn.Module) -> None:
        self.model = model
        self.last: dict[str, float] = {}

    def predict(self, batch: PointBatch) -> list[Detections]:
        dets, inter = self.model.predict_with_intermediates(batch)  # type: ignore[operator]
        g = inter.grouping
        self.last = {k: v * 1e3 for k, v in inter.timings.items()}
        self.last["proposals"] = float(-1 if inter.proposals is None else len(inter.proposals))
        self.last["foreground"] = float(0 if g is None else g.point_idx.shape[0])
        return dets


class _GTSeeds:
    """Diagnostic: runs ``inner`` (kept in ``real``) but hands the stream the current sweep's GT boxes, so
    that every seed is a GT box (the stream's own boxes, good or bad, never seed it)."""

    def __init__(self, inner: _Probe) -> None:
        self.inner = inner
        self.frame: Frame | None = None
        self.real: Detections | None = None

    @property
    def last(self) -> dict[str, float]:
        return self.inner.last

    def predict(self, batch: PointBatch) -> list[Detections]:
        self.real = self.inner.predict(batch)[0]
        assert self.frame is not None
        names = list(self.real.class_names)
        labels = [names.index(str(c)) if str(c) in names else -1 for c in self.frame.class_names]
        keep = torch.tensor([x >= 0 for x in labels], dtype=torch.bool)
        boxes = torch.from_numpy(np.ascontiguousarray(self.frame.boxes.tensor[:, :7])).float()[keep]
        lab = torch.tensor(labels, dtype=torch.long)[keep]
        return [Detections(boxes, torch.ones(len(boxes)), lab, self.real.class_names)]


DETECTOR_STAGES = ("voxelize+encoder", "seg+vote", "grouping", "sir", "nms", "group_correction")
LABELS = {
    "fsdpp": "FSD++ from scratch",
    "fsdpp_release": "FSD++ release settings",
    "fsdpp_init": "FSD++ init from FSD",
    "fsdpp_init_false_seeds": f"FSD++ init from FSD, {FALSE_SEEDS:g} false training seeds",
    "fsdpp_init_false_seeds_paste": f"FSD++ init from FSD, {FALSE_SEEDS:g} false training seeds, copy-paste",
}


def models_part(
    steps: int,
    steps_6f: int,
    threads: int,
    workdir: Path,
    eval_sweeps: int | None = None,
    models: tuple[str, ...] = MODELS,
    seed_thresholds: tuple[float, ...] = (),
    gt_seeds: bool = False,
    skeleton_caps: tuple[int, ...] = (),
) -> str:
    """Train (or reuse) the models, run them side by side on the held-out logs -> the markdown section.

    The first FSD++ of ``models`` is the main one: it runs at max age 1, 2, 3; at its trained max age and at
    1 with every test-time seed threshold of ``seed_thresholds``; at those two max ages with every test-time
    skeleton cap N_T of ``skeleton_caps``; and (``gt_seeds``, a diagnostic) with the GT boxes of every sweep
    as its seeds. Any other FSD++ runs at its trained settings.
    """
    from collections import deque
    from dataclasses import replace

    from fsd.data.dataset import ClassMap, keep_mapped_boxes
    from fsd.data.transforms import range_crop
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split
    from fsd.engine.evaluate import waymo_metrics
    from fsd.temporal.skeleton import select_seed_boxes
    from fsd.temporal.stream import TIME_CHANNEL, Stream, StreamConfig
    from fsd.temporal.training import OfflinePredictions

    minutes = _train_models(steps, steps_6f, threads, workdir, models)
    data = workdir / "fsd/data"
    fsd_model, fsd_ck = model_from_checkpoint(workdir / "fsd/train/last.pt")
    fsd = _Probe(fsd_model)
    fsd6f = _Probe(model_from_checkpoint(workdir / "fsd6f/last.pt")[0]) if "fsd6f" in models else None
    cfg = load_run_config("small", [f"data.root={data}"])
    cmap = ClassMap(fsd_ck.model.class_names, cfg.data.class_map)
    channels = tuple(fsd_ck.model.point_channels)
    n_fsd, n_6f = "FSD (single sweep)", "FSD_6f (6-sweep concat)"
    # (row name, FSD++ detector, stream settings)
    runs: list[tuple[str, _Probe | _GTSeeds, StreamConfig]] = []
    trained: dict[str, StreamConfig] = {}
    for k, name in enumerate(m for m in models if m in LABELS):
        model, ck = model_from_checkpoint(workdir / name / "last.pt")
        model_probe = _Probe(model)
        sc = ck.temporal.stream
        trained[name] = sc
        if k == 0:
            runs += [
                (f"{LABELS[name]} (max age {a})", model_probe, replace(sc, max_age=a)) for a in (1, 2, 3)
            ]
            # At the trained max age and at the release's 1.
            ages = sorted({sc.max_age, 1}, reverse=True)
            runs += [
                (
                    f"{LABELS[name]} (max age {a}, seeds score > {t:g})",
                    model_probe,
                    replace(sc, skeleton_score_threshold=t, max_age=a),
                )
                for t in seed_thresholds
                for a in ages
            ]
            runs += [
                (
                    f"{LABELS[name]} (max age {a}, N_T = {cap} at test)",
                    model_probe,
                    replace(sc, skeleton=replace(sc.skeleton, max_points_per_box=cap), max_age=a),
                )
                for cap in skeleton_caps
                for a in ages
            ]
            if gt_seeds:
                runs.append(
                    (f"{LABELS[name]} (max age {sc.max_age}, GT boxes as seeds)", _GTSeeds(model_probe), sc)
                )
        else:
            runs.append((f"{LABELS[name]} (max age {sc.max_age})", model_probe, sc))
    names = [n_fsd] + ([n_6f] if fsd6f is not None else []) + [r[0] for r in runs]

    frames: list[Frame] = []
    dets: dict[str, list] = {n: [] for n in names}  # type: ignore[type-arg]
    latency: dict[str, list[float]] = {n: [] for n in names}
    points: dict[str, list[int]] = {n: [] for n in names}
    detector: dict[str, list[dict[str, float]]] = {n: [] for n in names}
    stages: dict[str, list[dict[str, float]]] = {r[0]: [] for r in runs}
    parts: dict[str, list[tuple[int, int, int, int, int]]] = {r[0]: [] for r in runs}
    fsd_seeds: list[int] = []  # the release's selection (score > 0.1, NMS 0.25) of the FSD's boxes
    val = open_split(data, "val")
    eval_lens = [min(len(q), eval_sweeps or len(q)) for q in val]
    for seq in val:
        seeders = {n: _GTSeeds(fsd) if isinstance(p, _GTSeeds) else fsd for n, p, _ in runs}
        streams = {n: Stream(probe, seeders[n], sc, keep_inputs=True) for n, probe, sc in runs}
        previous: deque[TimedPoints] = deque(maxlen=5)
        for i in range(min(len(seq), eval_sweeps or len(seq))):
            frame = keep_mapped_boxes(range_crop(seq[i], cfg.crop_range), cmap)
            gt_names = np.array([cmap.model_class(str(c)) for c in frame.class_names], dtype=str).reshape(-1)
            frames.append(replace(frame, class_names=gt_names))
            current = sweep_points(frame, channels)
            steady = i >= STEADY_FROM
            # One sweep, all models back to back (same machine state); each timed from the sweep in memory.
            with torch.no_grad():
                t0 = time.perf_counter()
                d = fsd.predict(one_sample(current.points, channels))[0]
                ms = (time.perf_counter() - t0) * 1e3
                dets[n_fsd].append(d)
                if steady:
                    fsd_seeds.append(int(select_seed_boxes(d.boxes, d.scores, d.labels, 0.1, 0.25).shape[0]))
                    latency[n_fsd].append(ms)
                    points[n_fsd].append(int(current.points.shape[0]))
                    detector[n_fsd].append(fsd.last)
                if fsd6f is not None:
                    t0 = time.perf_counter()
                    concat = concat_frames(current, list(previous)[::-1])
                    d = fsd6f.predict(one_sample(concat, (*channels, TIME_CHANNEL)))[0]
                    ms = (time.perf_counter() - t0) * 1e3
                    dets[n_6f].append(d)
                    if steady:
                        latency[n_6f].append(ms)
                        points[n_6f].append(int(concat.shape[0]))
                        detector[n_6f].append(fsd6f.last)
            previous.append(current)
            for name, probe, sc in runs:
                seeder = seeders[name]
                if isinstance(probe, _GTSeeds) and isinstance(seeder, _GTSeeds):
                    probe.frame = seeder.frame = frames[-1]
                out = streams[name].step(frame)
                if isinstance(probe, _GTSeeds) and isinstance(seeder, _GTSeeds):
                    real = seeder.real if out.is_seed else probe.real
                    assert real is not None
                    dets[name].append(real)
                else:
                    dets[name].append(out.detections)
                if steady:
                    latency[name].append(out.latency_ms["total"])
                    points[name].append(out.num_input_points)
                    stages[name].append(out.latency_ms)
                    detector[name].append(probe.last)
                    inp = out.super_sparse
                    assert inp is not None
                    d = out.detections
                    seeds = select_seed_boxes(
                        d.boxes, d.scores, d.labels, sc.skeleton_score_threshold, sc.skeleton_nms_iou
                    )
                    parts[name].append(
                        (
                            inp.num_residual,
                            inp.num_past_residual,
                            inp.num_skeleton,
                            inp.num_padding,
                            int(seeds.shape[0]),
                        )
                    )

    vehicle = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"
    others = ("OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_1", "OBJECT_TYPE_TYPE_CYCLIST_LEVEL_1")
    med = {n: float(np.median(latency[n])) for n in names}
    ref_6f = n_6f if fsd6f is not None else None
    concat_pts = float(np.median(points[n_6f])) if ref_6f else float("nan")
    rows = []
    for n in names:
        m = waymo_metrics(frames, dets[n]) or {}
        emerging, existing = _emerging(frames, dets[n])
        p = float(np.median(points[n]))
        rows.append(
            [
                n,
                f"{m.get(vehicle, {}).get('AP', 0.0):.3f}",
                " / ".join(f"{m.get(k, {}).get('AP', 0.0):.3f}" for k in others),
                f"{med[n]:.0f}",
                f"{med[n] / med[n_fsd]:.2f}",
                f"{med[n] / med[ref_6f]:.2f}" if ref_6f else "",
                int(p),
                f"{p / concat_pts:.2f}" if ref_6f else "",
                f"{emerging:.3f}",
                f"{existing:.3f}",
            ]
        )
    table = markdown_table(
        [
            "model",
            "Vehicle L1 AP (IoU 0.7)",
            "Ped / Cyc L1 AP (IoU 0.5)",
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
    for name, _, _ in runs:
        st = {
            k: float(np.median([s.get(k, 0.0) for s in stages[name]]))
            for k in ("input", "detector", "skeleton")
        }
        pr = np.median(np.array(parts[name]), axis=0)
        stage_rows.append(
            [
                name,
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
    det_rows = []
    for n in names:
        vals = {k: float(np.median([s.get(k, 0.0) for s in detector[n]])) for k in detector[n][0]}
        det_rows.append(
            [
                n,
                *(f"{vals.get(k, 0.0):.0f}" for k in DETECTOR_STAGES),
                int(vals["proposals"]),
                int(vals["foreground"]),
            ]
        )
    det_table = markdown_table(
        ["model", *(f"{k} ms" for k in DETECTOR_STAGES), "stage-1 proposals", "foreground points"], det_rows
    )
    n_steady = len(latency[n_fsd])
    offline = OfflinePredictions.read(workdir / "offline_train.feather")
    train_seeds = [
        int(select_seed_boxes(bx, sc_, lb, 0.1, 0.25).shape[0]) for bx, sc_, lb in offline.by_sweep.values()
    ]
    seeds_text = " ".join(
        [
            "Seeds (score > 0.1, class-wise NMS 0.25), medians per sweep: FSD++ trains on the FSD's offline",
            f"predictions of its own training sweeps, {np.median(train_seeds):.0f}; the FSD on the held-out",
            f"sweeps gives {np.median(fsd_seeds):.0f}; the FSD++ stream seeds itself with its own boxes",
            '(column "seed boxes" below).',
        ]
    )
    main_name = next((m for m in models if m in LABELS), None)
    sc = trained[main_name] if main_name else StreamConfig()
    demo_cmd = f"fsd demo --steps {steps} --threads {threads} {' '.join(DEMO_ARGS)}"
    budgets = [f"FSD {steps} steps ({minutes['fsd']:.1f} min)"]
    if "fsdpp" in models:
        budgets.append(f"FSD++ from scratch {steps} steps ({minutes['fsdpp']:.1f} min)")
    if "fsdpp_release" in models:
        budgets.append(
            f"FSD++ with the release's settings from scratch {steps} steps "
            f"({minutes['fsdpp_release']:.1f} min): the small model with the waymo_fsdpp preset's input and "
            "training settings that carry over to it (`RELEASE_FSDPP`: "
            + ", ".join(f"`{o}`" for o in RELEASE_FSDPP)
            + "; the copy-paste pastes the demo's counts, objects cut from the FSD++ inputs with every "
            "sweep's points and time offsets)"
        )
    if "fsdpp_init" in models:
        budgets.append(
            f"FSD++ init from FSD: the FSD's {steps} steps, then {steps} FSD++ steps with the same schedule "
            f"({minutes['fsdpp_init']:.1f} min; its weights have seen {2 * steps} steps in all)"
        )
    if "fsdpp_init_false_seeds" in models:
        budgets.append(
            f"FSD++ init from FSD with false training seeds: the same, plus {FALSE_SEEDS:g} false seed boxes "
            "per offline seed in training (`temporal.stream.train_seed_insert_fraction`) "
            f"({minutes['fsdpp_init_false_seeds']:.1f} min)"
        )
    if "fsdpp_init_false_seeds_paste" in models:
        budgets.append(
            "FSD++ init from FSD with false training seeds and copy-paste: the same, plus the demo's "
            "copy-paste (3 vehicles, 3 pedestrians, 2 cyclists per sample) of objects cut from the FSD++ "
            "training inputs, with every sweep's points and time offsets (`data.copy_paste.multi_sweep`) "
            f"({minutes['fsdpp_init_false_seeds_paste']:.1f} min)"
        )
    if "fsd6f" in models:
        budgets.append(
            f"FSD_6f {steps_6f} steps ({minutes['fsd6f']:.1f} min"
            + (
                ", a smaller budget: a latency and input-size reference, not an accuracy one)"
                if steps_6f != steps
                else ")"
            )
        )
    training = " ".join(
        [
            "Training: the packaged small preset (`src/fsd/configs/small.yaml`), batch 2, 1 torch thread,",
            "shared machine. Budgets:",
            "; ".join(budgets) + ".",
            f"FSD is `{demo_cmd}` (16 synthetic logs x 10 sweeps, 40 m range,",
            f"copy-paste on); FSD++ (max age {sc.max_age}, trained on offline predictions of that FSD on the",
            "training split) and FSD_6f (6 sweeps concatenated) train on the same sweeps with the demo's",
            "settings and copy-paste off (`data.copy_paste.multi_sweep` false, the default; the FSD's",
            "samples get 3 vehicles, 3 pedestrians and 2 cyclists pasted, theirs none unless the row says",
            "copy-paste). 'Init from FSD' copies the FSD's weights",
            "into FSD++ (the time channel's input columns zero:",
            "`fsd.temporal.training.init_from_single_frame`;",
            f"not in the paper). Evaluation: {len(val)} held-out logs, {sum(eval_lens)} sweeps in all (seed",
            "1000), every sweep (the FSD++ stream is seeded by the FSD on the first sweep of a log); Waymo",
            "matching; recall at score 0.3, an object is emerging in the first 3 sweeps of its track when",
            "the track starts after the",
            f"log's first sweep. The max-age rows run one FSD++ model (trained at max age {sc.max_age}; the",
            'paper trains one per age); a "seeds score >" row changes only the stream\'s test-time',
            '`skeleton_score_threshold` (trained with the release\'s 0.1); a "GT boxes as seeds" row is a',
            "diagnostic: the stream is seeded with every sweep's GT boxes instead of its own (its latency",
            "includes that), the detections scored are still the model's.",
        ]
    )
    timing = " ".join(
        [
            f"Latency and input points: medians over the {n_steady} sweeps with full history (index >=",
            f"{STEADY_FROM} in each log). All models run one after the other on each sweep in one process",
            f"({threads} torch thread(s)), each timed from the sweep in memory to its detections: FSD_6f",
            "includes moving and concatenating the 5 cached previous sweeps, FSD++ the whole stream step",
            "(residual points, input assembly, detector, skeleton sampling for the next steps). Stream",
            "settings:",
            f"B = {sc.base_frames}, N = {sc.skeleton_frames}, s = {sc.cell_size}, skeleton points",
            f"{sc.skeleton.mode} with N_T = {sc.skeleton.max_points_per_box} in seed boxes enlarged by",
            f"{sc.skeleton.enlarge:g} m per side; seed boxes: score > {sc.skeleton_score_threshold:g},",
            f"class-wise rotated NMS {sc.skeleton_nms_iou} (the release's seeds are its FSD's final",
            "detections: NMS 0.25, score > 0.1). Targets: FSD++ input <= 0.25x the 6-frame concatenation,",
            "latency <= 1.2x FSD and <= 0.65x FSD_6f, AP >= FSD.",
        ]
    )
    return (
        f"{training}\n\n{timing}\n\n{table}\n\n{seeds_text}\n\n"
        f"FSD++ stream per stage and input parts (medians over the same sweeps):\n\n{stage_table}\n\n"
        "Inside the detector (`FSD.predict`'s stage timer; medians over the same sweeps; stage-1 proposals "
        "are what group correction refines, at most `head.max_proposals` = 500; foreground points are the "
        f"grouped pre-voxelized points):\n\n{det_table}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=("residual", "models", "all"), default="residual")
    ap.add_argument("--steps", type=int, default=400, help="training steps per model (part models)")
    ap.add_argument("--steps-6f", type=int, default=None, help="training steps of FSD_6f (default: --steps)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument(
        "--models",
        default=",".join(MODELS),
        help=f"multi-sweep models to train and evaluate (part models), in training order; of {MODELS}",
    )
    ap.add_argument(
        "--seed-thresholds",
        default="",
        help="part models: extra rows of the main FSD++ with these test-time seed score thresholds (0.3,0.5)",
    )
    ap.add_argument(
        "--skeleton-caps",
        default="",
        help="part models: extra rows of the main FSD++ with these test-time skeleton caps N_T (64,32)",
    )
    ap.add_argument(
        "--gt-seeds",
        action="store_true",
        help="part models: a diagnostic row of the main FSD++ with GT seeds",
    )
    ap.add_argument("--train-only", action="store_true", help="part models: train, do not evaluate")
    ap.add_argument(
        "--eval-sweeps", type=int, default=None, help="first sweeps of each held-out log (smoke runs)"
    )
    ap.add_argument(
        "--workdir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "fsd_temporal_bench",
        help="data and trained models (part models); existing checkpoints are reused",
    )
    ap.add_argument(
        "--section",
        default="FSD++ accuracy, latency and max age",
        help="part models: the docs/benchmarks.md section to write (another name keeps the default one)",
    )
    ap.add_argument("--logs", type=int, default=3, help="synthetic logs for part residual")
    ap.add_argument("--frames", type=int, default=12, help="sweeps per synthetic log for part residual")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.part in ("residual", "all"):
        text = residual_part(args.logs, args.frames)
        print(text)
        write_section("FSD++ residual points and input size", text)
    models = tuple(m for m in args.models.split(",") if m)
    unknown = [m for m in models if m not in MODELS]
    if unknown:
        ap.error(f"--models: unknown {unknown}; choose from {MODELS}")
    if args.part in ("models", "all") and args.train_only:
        print(_train_models(args.steps, args.steps_6f or args.steps, args.threads, args.workdir, models))
    elif args.part in ("models", "all"):
        text = models_part(
            args.steps,
            args.steps_6f or args.steps,
            args.threads,
            args.workdir,
            args.eval_sweeps,
            models,
            tuple(float(t) for t in args.seed_thresholds.split(",") if t),
            args.gt_seeds,
            tuple(int(k) for k in args.skeleton_caps.split(",") if k),
        )
        print(text)
        write_section(args.section, text)
