"""SIR granularity (paper Table 9): SIR latency and AP when SIR's input is voxelized at 0.3 / 0.2 / 0.1 m
against raw points.

    .venv/bin/python benchmarks/sir_granularity.py --steps 60

The switch is FSDConfig's own ``grouping.pre_voxel_size`` (the pre-voxelization of the points that grouping,
SIR and group correction see; None = raw points), so no model code is changed. One FSD per setting is
trained with the budget of benchmarks/large_vehicles.py on the same synthetic split (the 0.2 m model is the
small preset, shared with that benchmark). SIR time: process CPU time inside ``model.sir`` (stage 1) and
``model.gc`` (group correction, SIR2), measured with forward hooks, one torch thread, per frame, median over
the held-out frames; AP: Waymo AP at LEVEL_2 (IoU 0.7 vehicles, 0.5 pedestrians / cyclists) on the held-out
logs. Writes the "sir_granularity" section of docs/benchmarks.md.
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
from _detectors import SMALL_RANGE, cropped_frames, model_config, synthetic_logs, trained  # noqa: E402
from _report import markdown_table, write_section  # noqa: E402
from fsd.data.dataset import ClassMap, DetectionDataset, collate  # noqa: E402
from fsd.data.synthetic import WorldConfig  # noqa: E402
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60, help="training steps (batch 1) per setting")
    ap.add_argument("--train-logs", type=int, default=4)
    ap.add_argument("--val-logs", type=int, default=2)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    world = WorldConfig.large_vehicles_rich(WorldConfig.cpu_demo())
    train_logs = synthetic_logs(world, "large", range(args.train_logs), args.frames, 5)
    val = [f for log in synthetic_logs(world, "large", range(1000, 1000 + args.val_logs), args.frames, 5)
           for f in log]
    gt = cropped_frames(val, SMALL_RANGE)
    rows, raw = [], {}
    for pv in SETTINGS:
        key: float | None | str = "default" if pv == 0.2 else pv  # 0.2 m is the small preset's own setting
        print(f"pre_voxel_size={pv}: training {args.steps} steps", flush=True)
        model, info = trained("FSD", "large", train_logs, args.steps, pre_voxel_size=key)
        cfg = model_config("FSD", steps=args.steps, pre_voxel_size=key)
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
        raw[str(pv)] = {"train": info, "metrics": metrics, "sir_ms": sir_ms, "gc_ms": gc_ms,
                        "total_ms": tot_ms, "sir_points": n_in}

        def ap_of(name: str, metrics: dict[str, dict[str, float]] = metrics) -> float:
            m = metrics.get(name)
            return float(m["AP"]) if m else float("nan")

        rows.append([
            "raw points" if pv is None else f"{pv} m",
            float(np.median(n_in)),
            float(np.median(sir_ms)),
            float(np.median(gc_ms)),
            float(np.median(tot_ms)),
            ap_of("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"),
            ap_of("OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2"),
            ap_of("OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2"),
        ])
        print(json.dumps(rows[-1]), sorted(metrics)[:8], flush=True)
    if args.out:
        args.out.write_text(json.dumps(raw, indent=1))
    headers = ["SIR input", "SIR points / frame", "SIR ms", "group correction ms", "FSD total ms",
               "Vehicle AP L2", "Pedestrian AP L2", "Cyclist AP L2"]
    md = (
        "SIR's input voxelized at 0.3 / 0.2 / 0.1 m vs raw points (`FSDConfig.grouping.pre_voxel_size`, None "
        f"= raw). Small FSD preset, one model per setting trained **{args.steps} AdamW steps of batch 1** on "
        f"the large-vehicle synthetic split ({args.train_logs} logs x {args.frames} frames), evaluated on "
        f"{len(val)} held-out frames. Times are medians per frame of process CPU time (one torch thread) "
        "inside `model.sir` (stage 1) and `model.gc` (group correction), via forward hooks; 'SIR points' "
        "counts the points fed to stage-1 SIR. AP: Waymo LEVEL_2.\n\n"
        + markdown_table(headers, rows)
        + "\n\nAt this budget AP is near zero for every setting, so only the cost column is informative; the "
        "paper's Table 9 finding (0.2 m and finer equal raw points in AP, coarser loses AP) needs a real "
        "training run."
    )
    write_section("sir_granularity", md)


if __name__ == "__main__":
    main()
