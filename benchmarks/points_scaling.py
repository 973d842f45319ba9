"""FSD's latency against the number of input points at a fixed 200 m range: the real AV2 sweep and the
synthetic long-range scene, each randomly subsampled to 1/16 ... 1 of its points, with a least-squares fit.

    .venv/bin/python benchmarks/points_scaling.py

range_scaling.py shows the dense baseline's cost growing with range squared while FSD's stays flat, but its
inputs hold only two point counts (one per source), too few to show that FSD's cost is linear in the points.
Here the points vary at a fixed range. Weights: range_scaling's (benchmarks/large_vehicles.py's 400-step
FSD, ``--tag large40``). One torch thread; latency = median process CPU time of ``--repeats`` runs after a
warm-up, all in this process. Subsampling keeps the scene but thins every object alike, so the foreground
(and the proposals) shrink with the points, as they would with a sparser sensor. Writes the "FSD latency vs
points" section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _detectors import CLASSES, build, model_config, shown_command, weights_path  # noqa: E402
from _report import markdown_table, write_section  # noqa: E402
from fsd.data.dataset import ClassMap, collate  # noqa: E402
from fsd.data.transforms import range_crop  # noqa: E402
from fsd.models.config import FSDConfig  # noqa: E402
from fsd.models.fsd import FSD  # noqa: E402
from range_scaling import AV2_LOG, _frame, fit  # noqa: E402


def occupied_voxels(xyz: np.ndarray, voxel_size: tuple[float, float, float]) -> int:
    """Distinct voxels of (N, 3) metres at ``voxel_size`` (the encoder's grid)."""
    keys = np.floor(xyz / np.asarray(voxel_size)).astype(np.int64)
    return int(len(np.unique(keys, axis=0)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fractions", type=float, nargs="*", default=[1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0])
    ap.add_argument("--sources", nargs="*", default=["synthetic", "av2"])
    ap.add_argument("--range", type=float, default=200.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--tag", default="large40")
    ap.add_argument("--no-section", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    r = args.range
    pr = (-r, -r, -3.0, r, r, 3.0)
    cfg = model_config("FSD", point_range=pr, steps=args.steps)
    model = build(cfg)
    assert isinstance(model, FSD) and isinstance(cfg, FSDConfig)
    max_props = cfg.head.max_proposals
    voxel_size = cfg.encoder.voxel_size
    wp = weights_path(f"FSD_{args.steps}_pvdefault", args.tag)
    if not wp.exists():
        sys.exit(f"{wp} not found: run benchmarks/range_scaling.py (it trains the weights) first")
    model.load_state_dict(torch.load(wp, weights_only=True)["model"], strict=False)
    model.eval()
    sources = [s for s in args.sources if s != "av2" or AV2_LOG.exists()]
    rows: list[list[object]] = []
    xs: list[int] = []
    ys: list[float] = []
    vs: list[int] = []  # occupied encoder voxels, for the table
    ps: list[int] = []
    gen = np.random.default_rng(0)
    for source in sources:
        full = range_crop(_frame(source), pr)
        for frac in args.fractions:
            keep = np.sort(gen.permutation(len(full.points))[: max(1, round(frac * len(full.points)))])
            frame = full.select_points(keep)
            batch = collate([frame], ClassMap(CLASSES), cfg.point_channels)
            times, props = [], 0
            for i in range(args.repeats + 1):
                c = time.process_time()
                with torch.no_grad():
                    _, inter = model.predict_with_intermediates(batch)
                if i:
                    times.append(1000 * (time.process_time() - c))
                props = len(inter.proposals) if inter.proposals is not None else 0
            n = int(batch.points.shape[0])
            ms = float(np.median(times))
            vox = occupied_voxels(batch.points[:, :3].numpy(), voxel_size)
            rows.append([source, f"{frac:.4g}", n, vox, props, ms, ms / n * 1000])
            xs.append(n)
            ys.append(ms)
            vs.append(vox)
            ps.append(props)
            print(rows[-1], flush=True)
    y = np.array(ys, float)
    a, b, r2 = fit(np.array(xs, float), y)
    # Group correction's cost follows the proposals, which grow with the points until head.max_proposals
    # caps them: a fit on both.
    design = np.stack([np.array(xs, float), np.array(ps, float), np.ones(len(y))], 1)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    r2_pp = 1.0 - float(((y - design @ coef) ** 2).sum()) / float(((y - y.mean()) ** 2).sum())
    table = markdown_table(
        ["source", "fraction", "points", "occupied voxels", "proposals", "FSD ms (CPU)", "ms per 1k points"],
        rows,
    )
    text = (
        f"FSD (the 400-step `large40` weights of range_scaling) at range {r:g} m, every input randomly "
        f"subsampled; one torch thread, median process CPU time of {args.repeats} runs after a warm-up.\n\n"
        + table
        + f"\n\nFits over all rows: latency vs points alone {a * 1000:.3g} ms per 1k points + {b:.3g} ms, "
        f"R^2 = {r2:.3f}; **latency vs points and group-correction proposals: {coef[0] * 1000:.3g} ms per 1k "
        f"points + {coef[1]:.3g} ms per proposal + {coef[2]:.3g} ms, R^2 = {r2_pp:.3f}**. The proposals grow "
        f"with the points until the cap (head.max_proposals = {max_props}); above it the cost per "
        "point falls further as the encoder's voxels fill up (occupied voxels grow slower than the points)."
    )
    print(text)
    if not args.no_section:
        write_section("FSD latency vs points", text, command=shown_command())


if __name__ == "__main__":
    main()
