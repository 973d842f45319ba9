"""``fsd demo-temporal --out runs/demo_temporal``: FSD++ online on a held-out synthetic log, with a report.

Runs the online :class:`fsd.temporal.stream.Stream` over a synthetic log from a seed no training run uses,
next to single-frame FSD on the same sweeps, and writes ``OUT/report.md``: per-frame residual point ratio,
input size, per-stage latency and detection counts, the Vehicle AP of both on that log, and BEV images of the
FSD++ input (residual points red, skeleton points blue) with GT and predicted boxes.

The single-frame FSD (seed detector) is, in this order: ``--ckpt``; ``runs/demo/train/last.pt`` (written by
``make demo``); ``OUT/fsd/train/last.pt`` from an earlier run of this command; or a short small FSD trained
here by ``fsd demo`` itself within the budget. The FSD++ detector is ``--fsdpp-ckpt`` (a model trained with
``temporal.input=fsdpp``, docs/temporal.md) or, by default, the same single-frame FSD weights run on the super
sparse input (they ignore the time channel): the budget does not fit training a second model.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from fsd.data.synthetic import WorldConfig
    from fsd.engine.config import RunConfig
    from fsd.structures import Detections, Frame
    from fsd.temporal.stream import StreamConfig, StreamOutput

log = logging.getLogger(__name__)

SENSORS = {
    "av2": "AV2's rig (two VLP-32C, one inverted) at its real density (0.2 deg azimuth)",
    "av2-light": "AV2's rig at half its azimuth resolution (0.4 deg), as `fsd demo` trains on",
    "cpu-demo": "32 uniform beams at 0.3 deg",
    "waymo": "Waymo's top lidar (64 beams, 2650 firings per revolution), the sensor of the paper's claims",
}
DEMO_CHECKPOINT = Path("runs/demo/train/last.pt")
# The release seeds skeleton points with a trained FSD's final detections, a few confident boxes per object.
# An FSD trained for minutes on CPU predicts many low-score boxes instead (about 90 per sweep at the stream's
# 0.1), and their skeleton points then dominate the input; at 0.3 its seeds number about the objects in view.
DEMO_SEED_SCORE = 0.3
# The release feeds the residual points of the current step only (max age 1; the paper's analysis uses 2, the
# StreamConfig default).
RELEASE_MAX_AGE = 1
# Sweeps the FSD_6f baseline concatenates (the current one and 5 before it), as the paper's FSD_6f.
CONCAT_FRAMES = 6
# Held-out worlds: `fsd demo` uses seeds S (train) and S + 1000 (val); this log uses S + 2000.
HELD_OUT_SEED_OFFSET = 2000
VEHICLE_L1 = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"
# Colours on the dark BEV background: residual red, skeleton blue (as the paper's figures), boxes apart.
RESIDUAL_COLOR = "#ff2a2a"
PAST_RESIDUAL_COLOR = "#ff9a8a"
SKELETON_COLOR = "#3d8bff"
PADDING_COLOR = "#d8d8d8"
RAW_COLOR = (0.5, 0.5, 0.55, 0.35)  # under the FSD++ input: dim
RAW_COLOR_BRIGHT = (0.75, 0.75, 0.8, 0.7)  # the single-frame FSD input
GT_COLOR = "#3ddc5a"
PRED_COLOR = "#ffd60a"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo-temporal",
        help="run FSD++ online on a held-out synthetic log and write a report with BEV images",
        description="FSD++ (the online stream) against single-frame FSD on a held-out synthetic log: "
        "residual ratio, input size, per-stage latency, detections, AP; trains a short small FSD when no "
        "checkpoint exists.",
    )
    p.add_argument("--out", default="runs/demo_temporal", help="output folder (data/, report.md, images)")
    p.add_argument(
        "--ckpt",
        help=f"single-frame FSD checkpoint (default: {DEMO_CHECKPOINT} when it exists, else OUT/fsd/train/"
        "last.pt from an earlier run, else one trained here)",
    )
    p.add_argument(
        "--fsdpp-ckpt",
        help="FSD++ checkpoint (trained with temporal.input=fsdpp); default: the single-frame FSD weights",
    )
    p.add_argument("--retrain", action="store_true", help="train a fresh FSD even when a checkpoint exists")
    p.add_argument("--frames", type=int, default=20, help="sweeps of the held-out log")
    p.add_argument(
        "--sensor",
        choices=sorted(SENSORS),
        default="waymo",
        help="held-out log's lidar: waymo (the top lidar of the paper's claims, 64 beams; the default), av2 "
        "(AV2's two VLP-32C at their real density), av2-light (the same at half the azimuth resolution, as "
        "`fsd demo` trains on), cpu-demo (32 uniform beams)",
    )
    p.add_argument(
        "--seed-score",
        type=float,
        default=DEMO_SEED_SCORE,
        help="score a single-frame FSD box needs to seed skeleton points (default %(default)s; "
        "--set skeleton_score_threshold=... overrides it)",
    )
    p.add_argument("--range", type=float, default=40.0, dest="max_range", help="sensor range, metres")
    p.add_argument("--seed", type=int, default=0, help="seed of the worlds (the held-out log uses SEED+2000)")
    p.add_argument("--budget-minutes", type=float, default=10.0, help="whole-command wall-clock budget")
    p.add_argument("--score-threshold", type=float, default=0.3, help="boxes drawn and counted as confident")
    p.add_argument("--images", type=int, default=2, help="BEV images of steady-state FSD++ steps")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="stream settings, e.g. max_age=1 or skeleton.mode=fps (fsd.temporal.stream.StreamConfig)",
    )
    p.add_argument(
        "--threads", type=int, default=0, help="torch threads (default: all, 1 when the machine is busy)"
    )
    p.add_argument("--workers", type=int, default=2, help="processes simulating the synthetic logs")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class Checkpoint:
    """Which single-frame FSD the demo uses and where it came from (for the report)."""

    path: Path
    origin: str
    step: int | None


def held_out_world(sensor: str, max_range: float) -> WorldConfig:
    """The held-out log's world for ``--sensor`` (``SENSORS``)."""
    from fsd.data.synthetic import WorldConfig

    if sensor == "av2":
        return WorldConfig.av2(max_range)
    if sensor == "av2-light":
        return WorldConfig.av2_light(max_range)
    if sensor == "cpu-demo":
        return WorldConfig.cpu_demo(max_range)
    if sensor == "waymo":
        return WorldConfig.waymo(max_range)
    raise ValueError(f"--sensor must be one of {sorted(SENSORS)}, got {sensor!r}")


def synthesize_held_out(out: Path, num_frames: int, max_range: float, seed: int, sensor: str = "av2") -> Path:
    """Write one synthetic log of ``num_frames`` sweeps (``sensor``'s world) to ``out/val``; -> the split
    dir."""
    from fsd.data.synthetic import write_dataset

    if num_frames < 2:
        raise ValueError(f"--frames must be >= 2 (a seed sweep and one FSD++ step), got {num_frames}")
    world = held_out_world(sensor, max_range)
    split = out / "val"
    if split.exists():
        shutil.rmtree(split)  # a stale log of another length or seed would be evaluated too
    write_dataset(out, "val", 1, num_frames, seed=seed, config=world, progress=None)
    return split


def _train_with_demo(args: argparse.Namespace, out: Path, budget_minutes: float) -> None:
    """A short small FSD trained by ``fsd demo`` in-process (its data, calibration and report in ``out``)."""
    from fsd.cli import demo

    parser = argparse.ArgumentParser()
    demo.add_parser(parser.add_subparsers())
    demo_args = parser.parse_args(
        [
            "demo",
            "--out",
            str(out),
            "--budget-minutes",
            f"{budget_minutes:.2f}",
            "--seed",
            str(args.seed),
            "--range",
            str(args.max_range),
            "--workers",
            str(args.workers),
            "--threads",
            str(args.threads),
        ]
    )
    rc = demo.run(demo_args)
    if rc != 0:
        raise ValueError(f"fsd demo --out {out} failed with exit code {rc}")


def _demo_summary(demo_out: Path) -> str:
    """ "; N steps in T s, held-out AP x (report: ...)" from an ``fsd demo`` output folder, or ""."""
    try:
        d = json.loads((demo_out / "demo.json").read_text())
        ap = d.get("vehicle_l1_ap")
        return (
            f"; {d['steps']} steps in {d['timings']['train_s']:.0f} s, Vehicle L1 AP on its own held-out "
            f"logs {'n/a' if ap is None else f'{ap:.3f}'} (its report: `{demo_out / 'report.md'}`)"
        )
    except (OSError, KeyError, TypeError, ValueError):
        return ""


def resolve_checkpoint(args: argparse.Namespace, out: Path, train_budget_minutes: float) -> Checkpoint:
    """The single-frame FSD checkpoint: given, ``make demo``'s, an earlier run's, or trained now."""
    from fsd.engine.checkpoint import load_checkpoint

    own = out / "fsd" / "train" / "last.pt"
    if args.ckpt:
        path, origin = Path(args.ckpt), f"given with --ckpt ({args.ckpt})"
    elif not args.retrain and DEMO_CHECKPOINT.is_file():
        path, origin = DEMO_CHECKPOINT, f"`{DEMO_CHECKPOINT}`, written by `make demo`"
        origin += _demo_summary(DEMO_CHECKPOINT.parent.parent)
    elif not args.retrain and own.is_file():
        path, origin = own, f"`{own}`, trained by `fsd demo` in an earlier `fsd demo-temporal` run"
        origin += _demo_summary(out / "fsd") + " (`--retrain` to redo)"
    else:
        log.info(
            "no FSD checkpoint: training a short small FSD with fsd demo (%.1f min)", train_budget_minutes
        )
        t0 = time.monotonic()
        _train_with_demo(args, out / "fsd", train_budget_minutes)
        path = own
        origin = (
            f"`{own}`, trained here by `fsd demo --budget-minutes {train_budget_minutes:.1f}` in "
            f"{(time.monotonic() - t0) / 60:.1f} min" + _demo_summary(out / "fsd")
        )
    state = load_checkpoint(path)
    step = state.get("step")
    return Checkpoint(path, origin, None if step is None else int(step))


def stream_config(base: StreamConfig, overrides: list[str]) -> StreamConfig:
    """``base`` with ``key=value`` overrides (keys of :class:`StreamConfig`, dotted for ``skeleton.*``)."""
    from fsd.config import apply_overrides, from_dict, to_dict
    from fsd.temporal.stream import StreamConfig

    return from_dict(StreamConfig, apply_overrides(to_dict(base), overrides), "stream")


def held_out_frames(cfg: RunConfig, split: Path) -> list[Frame]:
    """The sweeps as the models see them: range-cropped, unmapped boxes dropped, names = model classes."""
    from fsd.data.dataset import ClassMap
    from fsd.data.loading import open_dataset
    from fsd.engine.data import eval_frame

    cmap = ClassMap(cfg.model.class_names, cfg.data.class_map)
    frames = []
    for seq in open_dataset(split):
        for i in range(len(seq)):
            f = eval_frame(cfg, seq[i], cmap)
            names = np.array([cmap.model_class(str(c)) for c in f.class_names], dtype=str).reshape(-1)
            frames.append(replace(f, class_names=names))
    if not frames:
        raise ValueError(f"{split}: no sweeps")
    return frames


def _cpu(d: Detections) -> Detections:
    from fsd.structures import Detections

    boxes, scores = d.boxes.detach().cpu().float(), d.scores.detach().cpu().float()
    return Detections(boxes, scores, d.labels.cpu(), tuple(d.class_names))


def single_frame_predictions(
    model: Any, frames: list[Frame], channels: tuple[str, ...]
) -> tuple[list[Detections], list[float]]:
    """Single-frame FSD on every sweep; -> detections and per-sweep latency (ms)."""
    import torch

    from fsd.models.build import model_device
    from fsd.structures import PointBatch

    dets, latency = [], []
    with torch.no_grad():
        for f in frames:
            cols = [f.channels.index(c) for c in channels]
            pts = torch.from_numpy(np.ascontiguousarray(f.points[:, cols]))
            batch = PointBatch.from_points(pts, channels).to(model_device(model))
            t0 = time.perf_counter()
            d = model.predict(batch)[0]
            latency.append((time.perf_counter() - t0) * 1e3)
            dets.append(_cpu(d))
    return dets, latency


def _warm_up_fsdpp(model: Any, frame: Frame, config: StreamConfig) -> None:
    """One throwaway FSD++ prediction on the raw sweep with a zero time channel."""
    import torch

    from fsd.models.build import model_device
    from fsd.structures import PointBatch
    from fsd.temporal.stream import TIME_CHANNEL

    cols = [frame.channels.index(c) for c in config.point_channels]
    pts = torch.from_numpy(np.ascontiguousarray(frame.points[:, cols]))
    pts = torch.cat([pts, torch.zeros((pts.shape[0], 1), dtype=pts.dtype)], dim=1)
    channels = (*config.point_channels, TIME_CHANNEL)
    with torch.no_grad():
        model.predict(PointBatch.from_points(pts, channels).to(model_device(model)))


@dataclass(frozen=True)
class Baselines:
    """Per sweep, next to the stream: single-frame FSD on the raw sweep and FSD_6f on the last
    ``CONCAT_FRAMES`` sweeps (detections, latency ms, input points)."""

    fsd: list[Detections]
    fsd_ms: list[float]
    fsd6f: list[Detections]
    fsd6f_ms: list[float]
    fsd6f_points: list[int]


def run_side_by_side(
    detector: Any,
    seed_detector: Any,
    config: StreamConfig,
    frames: list[Frame],
    channels: tuple[str, ...],
    fsd6f: Any | None = None,
) -> tuple[list[StreamOutput], Baselines]:
    """The online FSD++ stream over ``frames`` in order (keeping each step's input for drawing), and right
    after each stream step single-frame FSD (``seed_detector``) on the sweep and FSD_6f (``fsd6f``, default
    the single-frame weights) on it concatenated with the previous sweeps moved into its frame, so that all
    latencies see the same machine load."""
    from collections import deque

    import torch

    from fsd.temporal.stream import Stream
    from fsd.temporal.super_sparse import TimedPoints

    stream = Stream(detector, seed_detector, config, keep_inputs=True)
    outputs: list[StreamOutput] = []
    base = Baselines([], [], [], [], [])
    previous: deque[TimedPoints] = deque(maxlen=CONCAT_FRAMES - 1)
    for f in frames:
        outputs.append(stream.step(f))
        d, ms = single_frame_predictions(seed_detector, [f], channels)
        base.fsd.extend(d)
        base.fsd_ms.extend(ms)
        cols = [f.channels.index(c) for c in channels]
        current = TimedPoints(
            torch.from_numpy(np.ascontiguousarray(f.points[:, cols])), f.city_T_ego, f.timestamp_ns
        )
        d6, ms6, n6 = _fsd6f_prediction(fsd6f or seed_detector, current, list(previous)[::-1], channels)
        base.fsd6f.append(d6)
        base.fsd6f_ms.append(ms6)
        base.fsd6f_points.append(n6)
        previous.append(current)
    return outputs, base


def _fsd6f_prediction(
    model: Any, current: Any, previous: list[Any], channels: tuple[str, ...]
) -> tuple[Detections, float, int]:
    """FSD_6f on ``current`` and ``previous`` (newest first) -> detections, latency (ms, including the
    concatenation), input points."""
    import torch

    from fsd.models.build import model_device
    from fsd.structures import PointBatch
    from fsd.temporal.stream import TIME_CHANNEL
    from fsd.temporal.super_sparse import concat_frames

    with torch.no_grad():
        t0 = time.perf_counter()
        pts = concat_frames(current, previous)
        batch = PointBatch(pts, torch.zeros(pts.shape[0], dtype=torch.long), 1, (*channels, TIME_CHANNEL))
        d = model.predict(batch.to(model_device(model)))[0]
        ms = (time.perf_counter() - t0) * 1e3
    return _cpu(d), ms, int(pts.shape[0])


def vehicle_ap(frames: list[Frame], dets: list[Detections]) -> dict[str, float] | None:
    """Waymo-style Vehicle LEVEL_1 AP / APH at IoU 0.7 (``fsd.eval.waymo``), or None without vehicle GT."""
    from fsd.engine.evaluate import waymo_metrics

    m = waymo_metrics(frames, dets)
    if not m or VEHICLE_L1 not in m:
        return None
    return {"AP": float(m[VEHICLE_L1]["AP"]), "APH": float(m[VEHICLE_L1]["APH"])}


def frame_rows(
    outputs: list[StreamOutput], base: Baselines, thr: float, seed_score: float, seed_nms: float | None
) -> list[dict[str, Any]]:
    """Per-frame figures of the stream (and single-frame FSD and FSD_6f on the same sweep)."""
    from fsd.temporal.skeleton import select_seed_boxes

    rows = []
    for i, (o, d, ms) in enumerate(zip(outputs, base.fsd, base.fsd_ms)):
        parts = {} if o.super_sparse is None else {k: int(v.shape[0]) for k, v in o.input_parts().items()}
        dets = o.detections
        seeds = select_seed_boxes(dets.boxes, dets.scores, dets.labels, seed_score, seed_nms).shape[0]
        rows.append(
            {
                "frame": i,
                "seed": o.is_seed,
                "raw_points": o.num_raw_points,
                "input_points": o.num_input_points,
                "residual_ratio": o.residual_ratio if not o.is_seed else None,
                "input_parts": parts,
                "detections": len(dets),
                "confident_detections": int((dets.scores >= thr).sum()),
                "skeleton_seed_boxes": int(seeds),
                "latency_ms": {k: round(v, 1) for k, v in o.latency_ms.items()},
                "fsd_detections": len(d),
                "fsd_confident_detections": int((d.scores >= thr).sum()),
                "fsd_latency_ms": round(ms, 1),
                "fsd6f_input_points": base.fsd6f_points[i],
                "fsd6f_latency_ms": round(base.fsd6f_ms[i], 1),
                "fsd6f_confident_detections": int((base.fsd6f[i].scores >= thr).sum()),
            }
        )
    return rows


def claims(summary: dict[str, Any], trained_fsdpp: bool) -> list[tuple[str, str, str]]:
    """(claim, what this run measured, shown / not shown) for the paper's FSD++ claims this run can test."""
    ratio, lat, lat_fsd = (
        summary["median_input_ratio"],
        summary["median_latency_ms"],
        summary["median_fsd_latency_ms"],
    )
    rows = [
        (
            "super sparse input: at most 50 % of the raw sweep",
            f"median {ratio:.1%} of {summary['median_raw_points']} points",
            "shown" if ratio <= 0.5 else "NOT shown",
        ),
        (
            "stream latency at most 1.2x single-frame FSD's",
            f"{lat:.0f} ms vs {lat_fsd:.0f} ms ({lat / lat_fsd:.2f}x)",
            "shown" if lat <= 1.2 * lat_fsd else "NOT shown",
        ),
        (
            "FSD++ far cheaper than FSD_6f (the multi-frame baseline)",
            f"input {summary['median_input_points']} vs {summary['median_fsd6f_input_points']} points, "
            f"latency {lat:.0f} vs {summary['median_fsd6f_latency_ms']:.0f} ms",
            "shown" if lat < summary["median_fsd6f_latency_ms"] else "NOT shown",
        ),
        (
            "FSD++ more accurate than FSD (and on par with FSD_6f)",
            "the FSD++ detector here is "
            + (
                "the given FSD++ model"
                if trained_fsdpp
                else "the single-frame FSD weights on the sparse input"
            )
            + "; FSD_6f is the single-frame weights on 6 sweeps (no FSD_6f trained)",
            "cannot be shown within this budget"
            + ("" if trained_fsdpp else " (no FSD++ or FSD_6f model trained)"),
        ),
    ]
    return rows


def draw_step(
    path: Path,
    frame: Frame,
    output: StreamOutput,
    single: Detections,
    thr: float,
    extent: float,
    title: str,
) -> Path:
    """Two panels: the FSD++ input (residual red, skeleton blue over the grey raw sweep) with FSD++ boxes, and
    the raw sweep with single-frame FSD boxes; GT solid green, predictions dashed yellow."""
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from fsd.viz.bev import BACKGROUND, PointLayer, draw_bev

    parts = {k: v.numpy() for k, v in output.input_parts().items()}
    layers = [
        PointLayer(parts["padding"], PADDING_COLOR, "padding (raw, non-residual)", size=1.0),
        PointLayer(parts["skeleton"], SKELETON_COLOR, "skeleton points (past N sweeps)", size=2.0),
        PointLayer(parts["past_residual"], PAST_RESIDUAL_COLOR, "residual points, earlier steps", size=1.6),
        PointLayer(parts["residual"], RESIDUAL_COLOR, "residual points, this sweep", size=1.6),
    ]
    dim = np.tile(np.asarray(RAW_COLOR), (frame.num_points, 1))
    bright = np.tile(np.asarray(RAW_COLOR_BRIGHT), (frame.num_points, 1))
    fig = Figure(figsize=(16.0, 8.2), dpi=100, facecolor=BACKGROUND)
    FigureCanvasAgg(fig)
    left = fig.add_axes((0.04, 0.05, 0.44, 0.88))
    right = fig.add_axes((0.54, 0.05, 0.44, 0.88))

    def panel(
        ax: Axes, colors: np.ndarray, dets: Detections, panel_layers: list[PointLayer], panel_title: str
    ) -> None:
        draw_bev(
            ax,
            frame.points,
            point_colors=colors,
            layers=panel_layers,
            gt_boxes=frame.boxes.tensor,
            gt_names=frame.class_names,
            pred_boxes=dets.boxes.numpy(),
            pred_scores=dets.scores.numpy(),
            pred_names=dets.names() if len(dets) else None,
            score_threshold=thr,
            extent=extent,
            gt_color=GT_COLOR,
            pred_color=PRED_COLOR,
            title=panel_title,
        )

    inp = f"FSD++ input ({output.num_input_points} of {output.num_raw_points} points) and detections"
    panel(left, dim, output.detections, layers, inp)
    panel(right, bright, single, [], "single-frame FSD on the raw sweep (grey)")
    fig.suptitle(title, color="white", fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, facecolor=BACKGROUND)
    return path


def _pick_frames(outputs: list[StreamOutput], count: int) -> list[int]:
    """Steady-state FSD++ steps spread over the log, the last one included."""
    steps = [i for i, o in enumerate(outputs) if not o.is_seed]
    if not steps or count < 1:
        return []
    picks = np.linspace(len(steps) / (count + 1), len(steps) - 1, count) if count > 1 else [len(steps) - 1]
    return sorted({steps[int(round(k))] for k in picks})


def _fmt_ap(ap: dict[str, float] | None) -> str:
    return "n/a (no vehicle GT)" if ap is None else f"{ap['AP']:.4f}"


def _table(headers: list[str], rows: list[list[Any]]) -> list[str]:
    return [
        "| " + " | ".join(headers) + " |",
        "|" + "---|" * len(headers),
        *["| " + " | ".join(str(c) for c in r) + " |" for r in rows],
    ]


def render_report(
    rows: list[dict[str, Any]],
    summary: dict[str, Any],
    settings: list[str],
    images: list[Path],
) -> str:
    """The markdown report."""
    per_frame = []
    for r in rows:
        lat = r["latency_ms"]
        parts = r["input_parts"]
        per_frame.append(
            [
                r["frame"],
                "seed (FSD)" if r["seed"] else "FSD++",
                r["raw_points"],
                r["input_points"],
                f"{r['input_points'] / max(r['raw_points'], 1):.1%}",
                "-" if r["residual_ratio"] is None else f"{r['residual_ratio']:.1%}",
                parts.get("past_residual", "-"),
                parts.get("skeleton", "-"),
                f"{r['detections']} / {r['confident_detections']}",
                f"{lat['input']:.0f}" if "input" in lat else "-",
                f"{lat['detector']:.0f}",
                f"{lat['skeleton']:.0f}",
                f"{lat['total']:.0f}",
                f"{r['fsd_detections']} / {r['fsd_confident_detections']}",
                f"{r['fsd_latency_ms']:.0f}",
            ]
        )
    thr = summary["score_threshold"]
    s = summary
    claim_rows = [list(c) for c in summary.get("claims", [])]
    lines = [
        "# fsd demo-temporal: FSD++ online on a held-out synthetic log",
        "",
        f"**Vehicle LEVEL_1 3D AP at IoU 0.7 on the held-out log: FSD++ stream {_fmt_ap(s['ap_fsdpp'])}, "
        f"single-frame FSD {_fmt_ap(s['ap_fsd'])}** ({s['frames']} sweeps; the first is the stream's seed "
        "sweep, where both run the same FSD).",
        "",
        *[f"- {x}" for x in settings],
        "",
        "## The paper's claims: what this run shows",
        "",
        *_table(["claim", "measured here", "verdict"], claim_rows),
        "",
        "## Steady state (FSD++ steps, medians)",
        "",
        *_table(
            ["figure", "FSD++ stream", "single-frame FSD", f"FSD_{CONCAT_FRAMES}f (single-frame weights)"],
            [
                [
                    "input points",
                    s["median_input_points"],
                    s["median_raw_points"],
                    s["median_fsd6f_input_points"],
                ],
                [
                    "input / raw sweep",
                    f"{s['median_input_ratio']:.1%}",
                    "100%",
                    f"{s['median_fsd6f_input_points'] / max(s['median_raw_points'], 1):.0%}",
                ],
                ["residual ratio (ΔP_t / raw sweep)", f"{s['median_residual_ratio']:.1%}", "-", "-"],
                [
                    "latency, total (ms)",
                    f"{s['median_latency_ms']:.0f}",
                    f"{s['median_fsd_latency_ms']:.0f}",
                    f"{s['median_fsd6f_latency_ms']:.0f}",
                ],
                [
                    f"detections (all / score >= {thr:g})",
                    s["median_detections"],
                    s["median_fsd_detections"],
                    "-",
                ],
                [
                    "skeleton seed boxes per sweep / GT boxes per sweep",
                    f"{s['median_skeleton_seed_boxes']:.0f} / {s['median_gt_boxes']:.0f}",
                    "-",
                    "-",
                ],
            ],
        ),
        "",
        "## Per frame",
        "",
        "Latency in ms per stage of the stream: input (RPP and the super sparse input), detector, skeleton "
        f"sampling, total; detections as all / score >= {thr:g}.",
        "",
        *_table(
            [
                "frame",
                "step",
                "raw pts",
                "input pts",
                "input / raw",
                "residual ratio",
                "past residual pts",
                "skeleton pts",
                "detections",
                "input ms",
                "detector ms",
                "skeleton ms",
                "total ms",
                "FSD detections",
                "FSD ms",
            ],
            per_frame,
        ),
        "",
        "## BEV images",
        "",
        "Left: the FSD++ input of that step over the raw sweep (grey, not fed to FSD++): residual points of "
        "this sweep red, residual points of the previous M - 1 steps light red, skeleton points of the "
        "previous N steps blue, padding white; FSD++ detections dashed yellow. Right: single-frame FSD on "
        f"the raw sweep. GT boxes solid green; boxes with score >= {thr:g}.",
        "",
        *[f"![{p.stem}]({p.name})" for p in images],
        "",
    ]
    return "\n".join(lines)


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def run(args: argparse.Namespace) -> int:
    import torch

    from fsd.engine.checkpoint import model_from_checkpoint

    t_start = time.monotonic()
    if args.threads:
        torch.set_num_threads(args.threads)
    elif os.getloadavg()[0] > (os.cpu_count() or 1):
        # Oversubscribed: intra-op threads spin against each other and small ops get much slower.
        torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    t0 = time.monotonic()
    held_out_seed = args.seed + HELD_OUT_SEED_OFFSET
    split = synthesize_held_out(out / "data", args.frames, args.max_range, held_out_seed, args.sensor)
    timings["synthesize_s"] = time.monotonic() - t0

    # What training may use: the budget less what is spent, an allowance for the stream, the single-frame
    # pass, the metrics and the images (a few seconds per sweep on a busy 2-core machine), and a margin.
    allowance_s = 40.0 + 3.0 * args.frames
    train_minutes = max(1.0, (args.budget_minutes * 60.0 - (time.monotonic() - t_start) - allowance_s) / 60.0)
    t0 = time.monotonic()
    ckpt = resolve_checkpoint(args, out, train_minutes)
    timings["checkpoint_s"] = time.monotonic() - t0

    seed_model, cfg = model_from_checkpoint(ckpt.path)
    if args.fsdpp_ckpt:
        fsdpp_model, fsdpp_cfg = model_from_checkpoint(args.fsdpp_ckpt)
        base_stream = fsdpp_cfg.temporal.stream  # the settings it was trained with
        detector_note = f"FSD++ model `{args.fsdpp_ckpt}` (trained on the super sparse input)"
    else:
        fsdpp_model, base_stream = seed_model, cfg.temporal.stream
        detector_note = (
            "the single-frame FSD weights above, run on the super sparse input (they read x, y, z, intensity "
            "and ignore the time channel); no FSD++ model was trained: the budget does not fit a second "
            "training run. Pass `--fsdpp-ckpt` for one trained with `temporal.input=fsdpp` (docs/temporal.md)"
        )
    if "time" in cfg.model.point_channels:
        raise ValueError(
            f"{ckpt.path}: a model with a time channel cannot seed the stream; pass a single-frame FSD"
        )
    # Seeds as confident as the release's (DEMO_SEED_SCORE) and, for the single-frame weights (no FSD++
    # model whose training fixed them), the release's max age; an explicit --set wins.
    base_stream = replace(
        base_stream, skeleton_score_threshold=max(base_stream.skeleton_score_threshold, args.seed_score)
    )
    if not args.fsdpp_ckpt:
        base_stream = replace(base_stream, max_age=RELEASE_MAX_AGE)
    sc = stream_config(base_stream, args.overrides)
    frames = held_out_frames(cfg, split)

    # One-off costs (allocator, first-call paths) out of the per-frame latencies of both.
    single_frame_predictions(seed_model, frames[:1], tuple(cfg.model.point_channels))
    if fsdpp_model is not seed_model:
        _warm_up_fsdpp(fsdpp_model, frames[0], sc)
    t0 = time.monotonic()
    channels = tuple(cfg.model.point_channels)
    outputs, base = run_side_by_side(fsdpp_model, seed_model, sc, frames, channels)
    single = base.fsd
    timings["inference_s"] = time.monotonic() - t0
    fsdpp_dets = [_cpu(o.detections) for o in outputs]
    t0 = time.monotonic()
    ap_fsdpp, ap_fsd = vehicle_ap(frames, fsdpp_dets), vehicle_ap(frames, single)
    ap_fsd6f = vehicle_ap(frames, base.fsd6f)
    timings["metrics_s"] = time.monotonic() - t0

    thr = args.score_threshold
    rows = frame_rows(outputs, base, thr, sc.skeleton_score_threshold, sc.skeleton_nms_iou)
    t0 = time.monotonic()
    extent = float(np.ceil(args.max_range / 10.0) * 10.0)
    images = [
        draw_step(
            out / f"bev_{k}.png",
            frames[i],
            outputs[i],
            single[i],
            thr,
            extent,
            f"log {frames[i].log_id[:8]}, frame {i} (frames 0-{len(frames) - 1}) "
            f"(t = {(frames[i].timestamp_ns - frames[0].timestamp_ns) * 1e-9:.1f} s)",
        )
        for k, i in enumerate(_pick_frames(outputs, args.images))
    ]
    timings["images_s"] = time.monotonic() - t0
    timings["total_s"] = time.monotonic() - t_start

    steady = [r for r in rows if not r["seed"]]
    summary: dict[str, Any] = {
        "frames": len(frames),
        "sensor": args.sensor,
        "score_threshold": thr,
        "ap_fsdpp": ap_fsdpp,
        "ap_fsd": ap_fsd,
        "ap_fsd6f_single_frame_weights": ap_fsd6f,
        "median_raw_points": int(_median([r["raw_points"] for r in steady])),
        "median_input_points": int(_median([r["input_points"] for r in steady])),
        "median_input_ratio": _median([r["input_points"] / max(r["raw_points"], 1) for r in steady]),
        "median_residual_ratio": _median([r["residual_ratio"] for r in steady]),
        "median_latency_ms": _median([r["latency_ms"]["total"] for r in steady]),
        "median_fsd_latency_ms": _median([r["fsd_latency_ms"] for r in steady]),
        "median_fsd6f_latency_ms": _median([r["fsd6f_latency_ms"] for r in steady]),
        "median_fsd6f_input_points": int(_median([r["fsd6f_input_points"] for r in steady])),
        "median_detections": f"{_median([r['detections'] for r in steady]):.0f} / "
        f"{_median([r['confident_detections'] for r in steady]):.0f}",
        "median_fsd_detections": f"{_median([r['fsd_detections'] for r in steady]):.0f} / "
        f"{_median([r['fsd_confident_detections'] for r in steady]):.0f}",
        "median_skeleton_seed_boxes": _median([r["skeleton_seed_boxes"] for r in rows]),
        "median_gt_boxes": _median([len(f.boxes) for f in frames]),
    }
    summary["claims"] = claims(summary, bool(args.fsdpp_ckpt))
    gt_boxes = sum(len(f.boxes) for f in frames)
    seeds = summary["median_skeleton_seed_boxes"]
    settings = [
        f"held-out log: 1 synthetic log x {len(frames)} sweeps (seed {held_out_seed}: a world no training "
        f"run uses), {SENSORS[args.sensor]} (`--sensor {args.sensor}`), {args.max_range:.0f} m range, "
        f"{gt_boxes} GT boxes in all",
        f"single-frame FSD (and seed detector): {ckpt.origin}; training step "
        f"{ckpt.step if ckpt.step is not None else '?'}, config classes {list(cfg.model.class_names)}",
        f"FSD++ detector: {detector_note}",
        f"stream: B = {sc.base_frames} base sweeps, N = {sc.skeleton_frames} skeleton sweeps, max age M = "
        f"{sc.max_age}, s = {tuple(sc.cell_size)} m, skeleton sampling {sc.skeleton.mode} (cap "
        f"{sc.skeleton.max_points_per_box} per box, boxes + {sc.skeleton.enlarge} m per side, seeds: score > "
        f"{sc.skeleton_score_threshold:g} then rotated NMS {sc.skeleton_nms_iou}, as the release's final "
        f"detections), min points {sc.min_points}, keyframes {sc.keyframe_interval or 'off'}; median "
        f"{seeds:.0f} boxes per sweep seed skeleton points against {summary['median_gt_boxes']:.0f} GT "
        f"boxes (seed score {sc.skeleton_score_threshold:g}: an FSD trained for minutes predicts many "
        "low-score boxes, whose skeleton points would dominate the input; the release's trained FSD gives "
        "few confident ones; `--seed-score` sets it)",
        f"FSD_{CONCAT_FRAMES}f: the single-frame FSD weights on the current sweep concatenated with the "
        f"{CONCAT_FRAMES - 1} before it (moved into its frame, time channel ignored): its input size and "
        "latency are those of the paper's baseline, its accuracy is not (no FSD_6f is trained here); Vehicle "
        "L1 AP "
        f"{_fmt_ap(ap_fsd6f)}",
        "latency: single-frame FSD runs on each sweep right after the stream step on it (same machine load); "
        "wall time on this CPU",
        "timings (s): " + ", ".join(f"{k[:-2]} {v:.0f}" for k, v in timings.items()),
        f"machine: {torch.get_num_threads()} torch threads, load average {os.getloadavg()[0]:.1f} at the end",
    ]
    report = out / "report.md"
    report.write_text(render_report(rows, summary, settings, images))
    (out / "demo_temporal.json").write_text(
        json.dumps(
            {"summary": summary, "frames": rows, "checkpoint": str(ckpt.path), "timings": timings}, indent=2
        )
    )
    for r in rows:
        lat = r["latency_ms"]
        print(
            f"sweep {r['frame']:2d}: {'seed ' if r['seed'] else 'FSD++'} input {r['input_points']:6d} of "
            f"{r['raw_points']:6d} points"
            + (f", residual {r['residual_ratio']:.1%}" if r["residual_ratio"] is not None else "")
            + f", {r['detections']} boxes ({r['confident_detections']} >= {thr:g}), "
            + ", ".join(f"{k} {v:.0f}" for k, v in lat.items())
            + f" ms; FSD {r['fsd_latency_ms']:.0f} ms"
        )
    print(
        f"Vehicle L1 AP (IoU 0.7) on the held-out log: FSD++ {_fmt_ap(ap_fsdpp)}, FSD {_fmt_ap(ap_fsd)}; "
        f"median FSD++ input {summary['median_input_ratio']:.1%} of the raw sweep, residual "
        f"{summary['median_residual_ratio']:.1%}, latency {summary['median_latency_ms']:.0f} ms vs FSD "
        f"{summary['median_fsd_latency_ms']:.0f} ms; total {timings['total_s']:.0f} s"
    )
    print(f"wrote {report}")
    return 0
