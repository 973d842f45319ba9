"""Sim-to-real: a detector trained only on synthetic logs, evaluated on the real Argoverse 2 sweeps.

Training is `fsd demo`'s recipe (its synthetic world ``WorldConfig.av2_light``: AV2's rig and ego frame,
urban layouts; its small config, its budget-calibrated step count): either an existing demo checkpoint
(``--ckpt runs/demo/train/last.pt``) or a run made here (``--train-minutes M``, with ``--train-logs``
synthetic logs). Evaluation is ``fsd eval small --data ../shared/data/av2 --split val`` (the CLI, run as a
subprocess) on the real sweeps, which are read from there and never copied. Reported for vehicles:

- AV2-style AP of REGULAR_VEHICLE (``fsd eval``'s AV2 table; the three-class model's Vehicle is named
  REGULAR_VEHICLE) and the Waymo-style Vehicle LEVEL_1 3D AP at IoU 0.7 (``fsd eval``'s headline);
- 3D AP at IoU 0.7 and 0.5 over all vehicle GT boxes with points in range (all-point interpolated AP, greedy
  matching by score; computed here from the same model's detections on the same samples);
- per sweep: confident detections (score >= 0.3, all classes and vehicles), false positives (confident vehicle
  detections overlapping no GT vehicle box at 3D IoU >= 0.1) and GT vehicle boxes in range.

Writes section "sim_to_real" of docs/benchmarks.md (``--no-write`` prints only) and OUT/sim_to_real.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd import atomic  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_AV2 = ROOT.parent / "shared" / "data" / "av2"
SCORE_THRESHOLD = 0.3
FP_IOU = 0.1


def fsd_command(*args: str) -> list[str]:
    """``fsd ARGS`` with this tree's sources first on the path (as the venv's entry point does)."""
    return [sys.executable, "-c", "import sys; from fsd.cli import main; sys.exit(main())", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def train_with_demo(out: Path, minutes: float, train_logs: int, seed: int) -> Path:
    """`fsd demo` (its recipe, ``minutes`` of budget) in ``out``; -> its last checkpoint."""
    cmd = fsd_command(
        "demo", "--out", str(out), "--budget-minutes", f"{minutes:g}", "--train-logs", str(train_logs),
        "--seed", str(seed),
    )  # fmt: skip
    print("+", " ".join(cmd[3:]), flush=True)
    subprocess.run(cmd, check=True, env=_env())
    return out / "train" / "last.pt"


def run_fsd_eval(ckpt: Path, av2_root: Path, out: Path) -> dict[str, Any]:
    """``fsd eval small --ckpt CKPT --data AV2 --split val --out OUT``; -> its metrics.json."""
    cmd = fsd_command("eval", "small", "--ckpt", str(ckpt), "--data", str(av2_root), "--split", "val",
                      "--out", str(out), "--device", "cpu")  # fmt: skip
    print("+", " ".join(cmd[3:]), flush=True)
    subprocess.run(cmd, check=True, env=_env(), stdout=subprocess.DEVNULL)
    return json.loads((out / "metrics.json").read_text())


def average_precision(scores: np.ndarray, matched: np.ndarray, num_gt: int) -> float:
    """All-point interpolated AP of detections ranked by ``scores`` with true-positive flags ``matched``."""
    if num_gt == 0:
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    tp = matched[order].astype(np.float64)
    recall = np.concatenate([[0.0], np.cumsum(tp) / num_gt])
    precision = np.concatenate([[1.0], np.cumsum(tp) / np.arange(1, len(tp) + 1)])
    for i in range(len(precision) - 2, -1, -1):
        precision[i] = max(precision[i], precision[i + 1])
    return float(np.sum(np.diff(recall) * precision[1:]))


def vehicle_figures(ckpt: Path, av2_root: Path) -> dict[str, Any]:
    """3D AP at IoU 0.7 / 0.5 and per-sweep detection / false-positive counts of the checkpoint's vehicles on
    the real sweeps (the same samples as ``fsd eval small --data AV2 --split val``)."""
    from dataclasses import replace

    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import eval_dataset, open_split
    from fsd.engine.evaluate import run_inference
    from fsd.ops.iou3d import iou_3d

    cfg = load_run_config("small", [f"data.root={av2_root}"])
    model, ckpt_cfg = model_from_checkpoint(ckpt, torch.device("cpu"))
    cfg = replace(cfg, model=ckpt_cfg.model)
    frames, dets = run_inference(
        model, eval_dataset(cfg, open_split(av2_root, "val")), cfg.model.point_channels
    )
    scores: list[np.ndarray] = []
    hits: dict[float, list[np.ndarray]] = {0.7: [], 0.5: []}
    num_gt, confident, confident_veh, false_pos, gt_in_range = 0, [], [], [], []
    for f, d in zip(frames, dets):
        veh_gt = f.boxes.tensor[(f.class_names == "Vehicle") & (np.asarray(f.num_interior_pts) > 0), :7]
        names = np.asarray(d.names()) if len(d) else np.zeros(0, dtype=str)
        veh = names == "Vehicle"
        boxes = d.boxes.numpy()[veh, :7].astype(np.float64)
        s = d.scores.numpy()[veh].astype(np.float64)
        iou = (
            iou_3d(torch.from_numpy(boxes), torch.from_numpy(veh_gt.astype(np.float64))).numpy()
            if len(boxes) and len(veh_gt)
            else np.zeros((len(boxes), len(veh_gt)))
        )
        for thr, out in hits.items():
            taken = np.zeros(len(veh_gt), dtype=bool)
            tp = np.zeros(len(boxes), dtype=bool)
            for i in np.argsort(-s, kind="stable"):
                cand = np.where(~taken & (iou[i] >= thr), iou[i], -1.0)
                if len(cand) and cand.max() >= thr:
                    taken[int(cand.argmax())] = True
                    tp[i] = True
            out.append(tp)
        scores.append(s)
        num_gt += len(veh_gt)
        conf = s >= SCORE_THRESHOLD
        confident.append(int((d.scores.numpy() >= SCORE_THRESHOLD).sum()))
        confident_veh.append(int(conf.sum()))
        overlap = iou.max(axis=1) if iou.shape[1] else np.zeros(len(boxes))
        false_pos.append(int((conf & (overlap < FP_IOU)).sum()))
        gt_in_range.append(len(veh_gt))
    all_scores = np.concatenate(scores) if scores else np.zeros(0)
    return {
        "sweeps": len(frames),
        "vehicle_gt_boxes": num_gt,
        "ap3d_iou07": average_precision(all_scores, np.concatenate(hits[0.7]), num_gt),
        "ap3d_iou05": average_precision(all_scores, np.concatenate(hits[0.5]), num_gt),
        "confident_detections_per_sweep": float(np.mean(confident)),
        "confident_vehicle_detections_per_sweep": float(np.mean(confident_veh)),
        "false_positives_per_sweep": float(np.mean(false_pos)),
        "vehicle_gt_per_sweep": float(np.mean(gt_in_range)),
    }


def evaluate_checkpoint(label: str, ckpt: Path, av2_root: Path, out: Path, recipe: str) -> dict[str, Any]:
    t0 = time.monotonic()
    metrics = run_fsd_eval(ckpt, av2_root, out / f"eval_{label}")
    av2 = (metrics.get("av2") or {}).get("REGULAR_VEHICLE", {})
    waymo = (metrics.get("waymo") or {}).get("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1", {})
    step = torch.load(ckpt, map_location="cpu", weights_only=False).get("step")
    row = {
        "label": label,
        "checkpoint": str(ckpt),
        "recipe": recipe,
        "step": step,
        "av2_ap_regular_vehicle": av2.get("AP"),
        "av2_aoe_regular_vehicle": av2.get("AOE"),
        "waymo_vehicle_l1_ap": waymo.get("AP"),
        "waymo_vehicle_l1_aph": waymo.get("APH"),
        **vehicle_figures(ckpt, av2_root),
        "eval_seconds": time.monotonic() - t0,
    }
    print(json.dumps(row, indent=2), flush=True)
    return row


def with_final_nms(ckpt: Path, iou: float, out: Path) -> Path:
    """A copy of ``ckpt`` at ``out`` whose stored model config has ``gc.final_nms_iou = iou`` (the second NMS
    on the refined boxes, a test-time setting; the weights are the same)."""
    from fsd.engine.checkpoint import load_checkpoint, save_checkpoint

    state = load_checkpoint(ckpt)
    state.pop("format_version", None)
    gc = state.get("config", {}).get("model", {}).get("gc")
    if not isinstance(gc, dict):
        raise SystemExit(f"--final-nms-iou: {ckpt} stores no model.gc config (not an FSD checkpoint)")
    gc["final_nms_iou"] = iou
    return save_checkpoint(out, state)


def _demo_recipe(ckpt: Path) -> str:
    demo = ckpt.parent.parent / "demo.json"
    try:
        d = json.loads(demo.read_text())
        return (
            f"`fsd demo` ({d['steps']} steps in {d['timings']['train_s']:.0f} s; held-out synthetic Vehicle "
            f"L1 AP {d['vehicle_l1_ap']:.3f})"
        )
    except (OSError, KeyError, TypeError, ValueError):
        return "given checkpoint"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ckpt", type=Path, action="append", default=[], help="checkpoint(s) to evaluate")
    parser.add_argument(
        "--train-minutes", type=float, default=0.0, help="also train a demo-recipe run this long"
    )
    parser.add_argument("--train-logs", type=int, default=48, help="synthetic training logs of that run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--av2", type=Path, default=DEFAULT_AV2, help="real AV2 root (a val/ split inside)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "sim_to_real")
    parser.add_argument("--no-write", action="store_true", help="print only, do not touch docs/benchmarks.md")
    parser.add_argument(
        "--final-nms-iou",
        type=float,
        default=None,
        help="also evaluate every checkpoint with this second NMS on the refined boxes (gc.final_nms_iou)",
    )
    args = parser.parse_args()
    if not (args.av2 / "val").is_dir():
        raise SystemExit(f"--av2 {args.av2}: no val/ split (the real AV2 sample is not there)")
    if not args.ckpt and args.train_minutes <= 0:
        raise SystemExit("give --ckpt (e.g. runs/demo/train/last.pt) and/or --train-minutes")
    for c in args.ckpt:
        if not c.is_file():
            raise SystemExit(f"--ckpt {c}: no such file")
    if args.final_nms_iou is not None and not 0.0 < args.final_nms_iou <= 1.0:
        raise SystemExit(f"--final-nms-iou {args.final_nms_iou}: must lie in (0, 1]")
    args.out.mkdir(parents=True, exist_ok=True)
    runs = [(f"ckpt{i}", c, _demo_recipe(c)) for i, c in enumerate(args.ckpt)]
    if args.train_minutes > 0:
        ckpt = train_with_demo(args.out / "long", args.train_minutes, args.train_logs, args.seed)
        recipe = f"`fsd demo --budget-minutes {args.train_minutes:g} --train-logs {args.train_logs}`"
        runs.append(("long", ckpt, f"{recipe}: {_demo_recipe(ckpt)}"))
    rows = []
    for label, c, recipe in runs:
        rows.append(evaluate_checkpoint(label, c, args.av2, args.out, recipe))
        if args.final_nms_iou is not None:
            nms = with_final_nms(c, args.final_nms_iou, args.out / f"{label}_final_nms.pt")
            rows.append(
                evaluate_checkpoint(
                    f"{label}_final_nms", nms, args.av2, args.out,
                    f"{recipe}, tested with the second NMS {args.final_nms_iou:g} (`gc.final_nms_iou`)",
                )
            )  # fmt: skip
    atomic.write_text(args.out / "sim_to_real.json", json.dumps(rows, indent=2))

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.3f}"

    headers = [
        "training (synthetic only)", "step", "AV2 AP REGULAR_VEHICLE", "AV2 AOE (rad)", "Waymo L1 AP@0.7",
        "3D AP@0.7", "3D AP@0.5", "FP / sweep", "confident vehicles / sweep", "confident all / sweep",
        "GT vehicles / sweep",
    ]  # fmt: skip
    table = [
        [r["recipe"], r["step"], f(r["av2_ap_regular_vehicle"]), f(r["av2_aoe_regular_vehicle"]),
         f(r["waymo_vehicle_l1_ap"]), f(r["ap3d_iou07"]), f(r["ap3d_iou05"]),
         f"{r['false_positives_per_sweep']:.1f}", f"{r['confident_vehicle_detections_per_sweep']:.1f}",
         f"{r['confident_detections_per_sweep']:.1f}",
         f"{r['vehicle_gt_per_sweep']:.1f}"]
        for r in rows
    ]  # fmt: skip
    best = max((r["av2_ap_regular_vehicle"] or 0.0) for r in rows)
    text = (
        f"Detectors trained only on synthetic logs (`fsd demo`'s world `WorldConfig.av2_light` and recipe), "
        f"evaluated with `fsd eval small --data {args.av2} --split val` on the real AV2 sample "
        f"({rows[0]['sweeps']} sweeps, {rows[0]['vehicle_gt_boxes']} vehicle GT boxes with points within the "
        f"small config's ±51.2 m). Confident = score >= {SCORE_THRESHOLD}; a false positive is a confident "
        f"vehicle detection overlapping no GT vehicle at 3D IoU >= {FP_IOU}. Best AV2-style REGULAR_VEHICLE "
        f"AP {best:.3f} against the goal of 0.5 ({'met' if best >= 0.5 else 'NOT met'}). The real sample is "
        "small: the figures move by several points with a single detection.\n\n"
        + markdown_table(headers, table)
    )
    print(text)
    if not args.no_write:
        write_section("sim_to_real", text)


if __name__ == "__main__":
    main()
