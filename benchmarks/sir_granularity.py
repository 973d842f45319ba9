"""SIR granularity (paper Table 9): SIR latency and AP when SIR's input is voxelized at 0.3 / 0.2 / 0.1 m
against raw points.

    .venv/bin/python benchmarks/sir_granularity.py --steps 400 --out /tmp/sir.json

The switch is FSDConfig's own ``grouping.pre_voxel_size`` (the pre-voxelization of the points that grouping,
SIR and group correction see; None = raw points), so no model code is changed. One FSD per setting is
trained with the budget and recipe of benchmarks/large_vehicles.py (``fsd demo``'s) on the same synthetic
split (the 0.2 m model is the small preset, shared with that benchmark). SIR time: process CPU time inside
``model.sir`` (stage 1) and ``model.gc`` (group correction, SIR2), measured with forward hooks, one torch
thread, per frame, median over the held-out frames; AP: Waymo AP at LEVEL_2 (IoU 0.7 vehicles, 0.5
pedestrians / cyclists) on the held-out logs. ``--settings`` runs a subset; with ``--out`` the results of
earlier invocations in that file are kept and the section shows all of them. Writes the "sir_granularity"
section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _detectors import (  # noqa: E402
    DEFAULT_STEPS,
    SMALL_RANGE,
    build,
    cropped_frames,
    large_vehicle_world,
    model_config,
    shown_command,
    synthetic_logs,
    trained,
)
from _report import markdown_table, write_section  # noqa: E402
from fsd import atomic  # noqa: E402
from fsd.data.dataset import ClassMap, DetectionDataset, collate  # noqa: E402
from fsd.eval.breakdowns import vehicle_length_breakdown  # noqa: E402
from fsd.eval.io import waymo_tables_from_frames  # noqa: E402
from fsd.eval.waymo import evaluate_waymo  # noqa: E402

SETTINGS: tuple[float | None, ...] = (0.3, 0.2, 0.1, None)


class CpuTimer:
    """Process CPU seconds spent inside a module's forward, and the number of points fed to it."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.total = 0.0
        self.points = 0
        self._t = 0.0
        module.register_forward_pre_hook(self._pre)
        module.register_forward_hook(self._post)

    def _pre(self, _m: torch.nn.Module, inputs: tuple[object, ...]) -> None:
        first = inputs[0] if inputs else None
        if isinstance(first, torch.Tensor):
            self.points += int(first.shape[0])
        self._t = time.process_time()

    def _post(self, *_: object) -> None:
        self.total += time.process_time() - self._t

    def take(self) -> tuple[float, int]:
        out = (self.total, self.points)
        self.total, self.points = 0.0, 0
        return out


def setting_name(pv: float | None) -> str:
    return "raw" if pv is None else f"{pv:g}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps (batch 2) per setting")
    ap.add_argument("--train-logs", type=int, default=16)
    ap.add_argument("--val-logs", type=int, default=6)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--settings", nargs="*", default=[setting_name(v) for v in SETTINGS], help="0.3 0.2 0.1 raw"
    )
    ap.add_argument("--out", type=Path, default=None, help="raw results as JSON, merged, after every setting")
    ap.add_argument(
        "--test-time",
        nargs="*",
        default=[],
        help="settings also evaluated with the 0.2 m model's weights (switched at test time, no training)",
    )
    ap.add_argument("--any-recipe", action="store_true", help="use cached weights of an older recipe (noted)")
    ap.add_argument("--no-section", action="store_true")
    ap.add_argument("--note", default="", help="a paragraph appended to the section (e.g. provenance)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    world = large_vehicle_world()
    train_logs = synthetic_logs(world, "large40", range(args.train_logs), args.frames, 5)
    val = [
        f
        for log in synthetic_logs(world, "large40", range(1000, 1000 + args.val_logs), args.frames, 5)
        for f in log
    ]
    gt = cropped_frames(val, SMALL_RANGE)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout
    raw: dict[str, dict[str, object]] = {}
    if args.out and args.out.exists():
        raw = json.loads(args.out.read_text())
    by_name = {setting_name(v): v for v in SETTINGS}
    unknown = [s for s in args.settings if s not in by_name]
    if unknown:
        raise ValueError(f"--settings: unknown {unknown}; choose from {list(by_name)}")
    unknown = [s for s in args.test_time if s not in by_name]
    if unknown:
        raise ValueError(f"--test-time: unknown {unknown}; choose from {list(by_name)}")
    runs = [(by_name[s], False) for s in args.settings] + [(by_name[s], True) for s in args.test_time]
    for pv, test_time in runs:  # in the order given (a cut-short run keeps the first)
        key: float | None | str = "default" if pv == 0.2 else pv  # 0.2 m is the small preset's own setting
        what = "0.2 m weights" if test_time else f"training {args.steps} steps"
        print(f"pre_voxel_size={pv}: {what}", flush=True)
        trained_key = "default" if test_time else key
        model, info = trained(
            "FSD", "large40", train_logs, args.steps, pre_voxel_size=trained_key, any_recipe=args.any_recipe
        )
        cfg = model_config("FSD", steps=args.steps, pre_voxel_size=key)
        if test_time:
            state = model.state_dict()
            model = build(cfg)
            model.load_state_dict(state)
        assert model.sir is not None and model.gc is not None  # type: ignore[union-attr]
        t_sir, t_gc = CpuTimer(model.sir), CpuTimer(model.gc)  # type: ignore[union-attr,arg-type]
        cmap = ClassMap(cfg.class_names)
        ds = DetectionDataset([val], cmap, cfg.point_range)
        model.eval()
        dets, sir_ms, gc_ms, tot_ms, n_in = [], [], [], [], []
        for i in range(len(ds)):
            batch = collate([ds[i]], cmap, cfg.point_channels)
            c = time.process_time()
            dets.append(model.predict(batch)[0])  # type: ignore[index]
            tot_ms.append(1000 * (time.process_time() - c))
            s, n = t_sir.take()
            g, _ = t_gc.take()
            sir_ms.append(1000 * s)
            gc_ms.append(1000 * g)
            n_in.append(n)
        g_tab, p_tab = waymo_tables_from_frames(gt, dets)
        metrics = {k: v.to_json() for k, v in evaluate_waymo(g_tab, p_tab).items()}
        name = setting_name(pv) + ("@0.2w" if test_time else "")
        raw[name] = {
            "train": info,
            "metrics": metrics,
            "length_ap": vehicle_length_breakdown(gt, dets),
            "sir_ms": sir_ms,
            "gc_ms": gc_ms,
            "total_ms": tot_ms,
            "sir_points": n_in,
            "steps": args.steps,
            "commit": commit.strip(),
        }
        brief = {k: v for k, v in raw[name].items() if k != "metrics"}
        print(json.dumps(brief)[:800], flush=True)
        if args.out:
            atomic.write_text(args.out, json.dumps(raw, indent=1))
    if not args.no_section:
        write_section("sir_granularity", section(raw, args, len(val), commit.strip()), shown_command())


def section(raw: dict[str, dict[str, object]], args: argparse.Namespace, n_val: int, commit: str) -> str:
    rows = []
    for pv, suffix in [(v, sfx) for sfx in ("", "@0.2w") for v in SETTINGS]:
        r = raw.get(setting_name(pv) + suffix)
        if r is None or (suffix and pv == 0.2):
            continue
        metrics, la, tr = r["metrics"], r["length_ap"], r["train"]
        assert isinstance(metrics, dict) and isinstance(la, dict) and isinstance(tr, dict)

        def ap_of(name: str, metrics: dict[str, dict[str, float]] = metrics) -> float:
            m = metrics.get(name)
            return round(float(m["AP"]), 3) if m else float("nan")

        def med(k: str, r: dict[str, object] = r) -> float:
            return round(float(np.median(r[k])), 1)  # type: ignore[arg-type]

        rows.append(
            [
                ("raw points" if pv is None else f"{pv} m") + (" (0.2 m weights)" if suffix else ""),
                med("sir_points"),
                med("sir_ms"),
                med("gc_ms"),
                med("total_ms"),
                ap_of("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"),
                ap_of("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"),
                round(la.get("VEHICLE_LENGTH_[8, 12)_LEVEL_2", {}).get("AP", float("nan")), 3),
                round(la.get("VEHICLE_LENGTH_[12, +inf)_LEVEL_2", {}).get("AP", float("nan")), 3),
                ap_of("OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2"),
                ap_of("OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2"),
                int(r["steps"]),  # type: ignore[call-overload]
                round(float(tr["train_s"]) / 60.0, 1),
                "; ".join(tr.get("recipe_diff", [])) or "-",
            ]
        )
    headers = [
        "SIR input",
        "SIR points / frame",
        "SIR ms",
        "group correction ms",
        "FSD total ms",
        "Vehicle AP L1",
        "Vehicle AP L2",
        "Vehicle AP L2 [8, 12)",
        "Vehicle AP L2 [12, +inf)",
        "Pedestrian AP L2",
        "Cyclist AP L2",
        "steps",
        "train min",
        "trained with (cached -> current recipe)",
    ]
    return (
        "Rows of earlier invocations with the same --out file are merged in.\n\n"
        "SIR's input voxelized at 0.3 / 0.2 / 0.1 m vs raw points (`FSDConfig.grouping.pre_voxel_size`, None "
        "= raw). Small FSD preset, one model per setting trained with `fsd demo`'s recipe (batch 2, peak lr "
        "1e-2, copy-paste; benchmarks/large_vehicles.py's split and budget: "
        f"{args.train_logs} logs x {args.frames} sweeps of the 40 m large-vehicle world), evaluated on "
        f"{n_val} held-out frames. Times are medians per frame of process CPU time (one torch thread) inside "
        "`model.sir` (stage 1) and `model.gc` (group correction), via forward hooks; 'SIR points' counts the "
        "points fed to stage-1 SIR; group correction runs `gc.refine_rounds` = 2 rounds (the small preset). "
        "Rows marked '(0.2 m weights)' switch the SIR input at test time only, on the 0.2 m model. AP: "
        "Waymo AP (IoU 0.7 vehicles, 0.5 pedestrians / cyclists).\n\n"
        + markdown_table(headers, rows)
        + (f"\n\n{args.note}" if args.note else "")
    )


if __name__ == "__main__":
    main()
