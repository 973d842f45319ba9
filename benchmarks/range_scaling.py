"""Range scaling (paper Fig. "diff_range" / Table "map"): latency and peak memory of FSD and the dense
CenterPoint baseline at perception ranges 50 / 100 / 150 / 200 m, on a synthetic long-range scene and on the
real AV2 sweep, inference and one training step.

    .venv/bin/python benchmarks/range_scaling.py            # all settings, writes docs/benchmarks.md section
    .venv/bin/python benchmarks/range_scaling.py --ranges 50 100 --repeats 2

Method. Every (source, range, model) runs in a fresh Python subprocess with one torch thread: the input is
cropped to the square |x|, |y| < R (z in [-3, 3) m) and both models get ``point_range = (-R, -R, -3, R, R,
3)``. Latency: median process CPU time of ``--repeats`` runs after one warm-up (wall time also recorded).
Memory: ``resource.getrusage`` max RSS of the subprocess, reported as the peak *increment* over the RSS
measured just before the first run (model, weights and input already loaded) - the working memory of the
detector - and as the absolute peak. The workers run with glibc's mmap threshold fixed at its initial
128 KiB (``MALLOC_MMAP_THRESHOLD_``): by default glibc raises the threshold each time a large block is
freed, after which freed tensors stay in the heap and the peak RSS grows from run to run with the allocator's
history (the dense model's grew 376 -> 415 -> 456 MB over three identical runs) instead of following the
detector's memory. With the fixed threshold a freed tensor goes back to the OS and the peak RSS is the peak
of live tensors plus some 20 MB. That threshold costs page faults, so latency is measured in a separate
worker with glibc's defaults (whose peak RSS is reported too). ``--malloc default``: one worker per setting,
everything with glibc's defaults. Models: FSD is the ``small`` preset (SST encoder over 0.4 m pillars,
SIR over points pre-voxelized at 0.2 m, group correction), CenterPoint is ``dense_small`` (VFE 16/32, sparse
stages 16/32/64 at 0.3 m voxels, BEV stride 4 = 1.2 m cells, SECOND neck 64/128, heads 32). Weights: the
ones trained by benchmarks/large_vehicles.py (``--tag large40 --steps 400``, its split and recipe; trained
here with them when not cached); both models are range-independent convolutions / attention / point MLPs, so
weights trained at 51.2 m run at any range, and FSD's foreground selection is that of a trained model.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fsd import atomic

sys.path.insert(0, str(Path(__file__).resolve().parent))

AV2_LOG = Path("/work/shared/data/av2/val/7fab2350-7eaf-3b7e-a39d-6937a4c1bede")
IMG_DIR = Path(__file__).resolve().parents[1] / "docs" / "img"
MODELS = ("FSD", "CenterPoint")
# glibc's initial mmap threshold; setting it explicitly turns off the dynamic raise (see the docstring).
FIXED_MMAP_THRESHOLD = str(128 * 1024)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _frame(source: str):  # type: ignore[no-untyped-def]
    """The input sweep: the AV2 log's first sweep (intensity / 255) or a synthetic 200 m scene."""
    import dataclasses

    from fsd.data.synthetic import WorldConfig

    if source == "av2":
        from fsd.data.loading import open_log

        f = open_log(AV2_LOG)[0]
        pts = f.points.copy()
        pts[:, 3] = pts[:, 3] / 255.0
        return dataclasses.replace(f, points=pts)
    from _detectors import synthetic_logs

    w = WorldConfig.cpu_demo(max_range_m=200.0)
    w = dataclasses.replace(
        w, scene=dataclasses.replace(w.scene, building_density=0.3, num_vehicles=60, num_pedestrians=30)
    )
    return synthetic_logs(w, "long200", [0], 1, 1)[0][0]


def worker(args: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(1)
    from _detectors import CLASSES, build, model_config, weights_path
    from fsd.data.dataset import ClassMap, collate
    from fsd.data.transforms import range_crop

    r = float(args.range)
    pr = (-r, -r, -3.0, r, r, 3.0)
    cfg = model_config(args.model, point_range=pr, steps=args.steps)
    model = build(cfg)
    wp = weights_path(f"{args.model}_{args.steps}_pvdefault", args.tag)
    missing: list[str] = []
    if wp.exists():
        # strict=False: the model code moves on in parallel; parameters added since the weights were trained
        # keep their initial values (counted in the output).
        res = model.load_state_dict(torch.load(wp, weights_only=True)["model"], strict=False)
        missing = list(res.missing_keys) + list(res.unexpected_keys)
    frame = range_crop(_frame(args.source), pr)
    batch = collate([frame], ClassMap(CLASSES), cfg.point_channels)
    n_points = int(batch.points.shape[0])
    cuda = args.device == "cuda"
    if cuda:
        model.cuda()
        batch = batch.to("cuda")

    def infer() -> None:
        model.predict(batch)

    def train_step() -> None:
        model.train()
        losses = model(batch, 10**6)
        model.zero_grad(set_to_none=True)
        losses["loss"].backward()

    def timed(fn, n: int, warmup: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
        cpu, wall = [], []
        for i in range(n + warmup):
            t, c = time.perf_counter(), time.process_time()
            fn()
            if cuda:
                torch.cuda.synchronize()
            if i >= warmup:
                cpu.append(time.process_time() - c)
                wall.append(time.perf_counter() - t)
        return 1000 * float(np.median(cpu)), 1000 * float(np.median(wall))

    def mem_mb() -> float:
        # CUDA: peak allocated device memory; CPU: max RSS of this process.
        return torch.cuda.max_memory_allocated() / 2**20 if cuda else _rss_mb()

    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    base = mem_mb()
    out: dict[str, object] = {
        "points": n_points,
        "trained": wp.exists(),
        "base_mb": base,
        "weights_mismatch": len(missing),
        "malloc": "fixed" if os.environ.get("MALLOC_MMAP_THRESHOLD_") == FIXED_MMAP_THRESHOLD else "default",
    }
    cpu, wall = timed(infer, args.repeats, 1)
    peak = mem_mb()
    if cuda:  # on a GPU the host CPU time is not the latency
        cpu = wall
    out.update({"latency_ms": cpu, "wall_ms": wall, "peak_mb": peak, "delta_mb": peak - base})
    if args.train:
        cpu, wall = timed(train_step, 1, 0)
        tpeak = mem_mb()
        if cuda:
            cpu = wall
        out.update(
            {
                "train_ms": cpu,
                "train_wall_ms": wall,
                "train_peak_mb": tpeak,
                "train_delta_mb": tpeak - base,
                "train_peak_above_infer": tpeak > peak,
            }
        )
    print(json.dumps(out))


def fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares y = a x + b; returns a, b, R^2."""
    a, b = np.polyfit(x, y, 1)
    pred = a * x + b
    ss = float(((y - y.mean()) ** 2).sum())
    return float(a), float(b), 1.0 - float(((y - pred) ** 2).sum()) / ss if ss > 0 else 1.0


def ensure_weights(steps: int, tag: str) -> dict[str, str]:
    """Train the missing weights (benchmarks/large_vehicles.py's split and recipe when ``tag`` is its
    ``large40``) and return, per model, how the cached weights' run config differs from the current recipe
    ("" when it does not)."""
    import torch

    from _detectors import _training_part, recipe_diff, run_config, trained, weights_path
    from fsd.config import to_dict

    missing = [m for m in MODELS if not weights_path(f"{m}_{steps}_pvdefault", tag).exists()]
    if missing:
        from _detectors import large_vehicle_world, synthetic_logs

        logs = synthetic_logs(large_vehicle_world(), tag, range(16), 5, 5)
        for m in missing:
            print(f"training {m} for {steps} steps (no cached weights)", flush=True)
            trained(m, tag, logs, steps)
    out = {}
    for m in MODELS:
        state = torch.load(weights_path(f"{m}_{steps}_pvdefault", tag), weights_only=True)
        want = _training_part(to_dict(run_config(m, steps=steps)))
        out[m] = "; ".join(recipe_diff(_training_part(state.get("run_config")), want))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranges", type=float, nargs="*", default=[50.0, 100.0, 150.0, 200.0])
    ap.add_argument("--sources", nargs="*", default=["synthetic", "av2"])
    ap.add_argument("--no-train", action="store_true", help="skip the training-step measurement")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--device",
        choices=["cpu", "cuda"],
        default="cpu",
        help="cuda: wall time after synchronize, memory = torch.cuda.max_memory_allocated",
    )
    ap.add_argument("--steps", type=int, default=400, help="training steps of the cached weights")
    ap.add_argument(
        "--tag",
        default="large40",
        help="cache tag of the weights (large40: benchmarks/large_vehicles.py's; trained there if missing)",
    )
    ap.add_argument(
        "--malloc",
        choices=["fixed", "default"],
        default="fixed",
        help="fixed: workers run with MALLOC_MMAP_THRESHOLD_=128 KiB (freed tensors go back to the OS); "
        "default: glibc's dynamic threshold",
    )
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--model", default="FSD", help=argparse.SUPPRESS)
    ap.add_argument("--range", type=float, default=50.0, help=argparse.SUPPRESS)
    ap.add_argument("--source", default="synthetic", help=argparse.SUPPRESS)
    ap.add_argument("--train", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=None, help="also write raw results as JSON")
    ap.add_argument("--from-json", type=Path, default=None, help="rewrite the section from saved --out")
    ap.add_argument("--note", default="", help="a paragraph appended to the section (e.g. provenance)")
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    if args.from_json:
        saved: list[dict[str, object]] = json.loads(args.from_json.read_text())
        if saved and "tag" in saved[0]:
            # The recipe check against the current code (the weights are the ones that were timed).
            recipe = ensure_weights(int(str(saved[0]["steps"])), str(saved[0]["tag"]))
            for x in saved:
                x["recipe_diff"] = recipe[str(x["model"])]
        report(saved, args)
        return
    args.code = _code_version()
    if "av2" in args.sources and not AV2_LOG.exists():
        print(f"{AV2_LOG} not found: skipping the AV2 sweep", flush=True)
        args.sources = [s for s in args.sources if s != "av2"]
    recipe = ensure_weights(args.steps, args.tag)
    _frame("synthetic")  # simulate (and cache) the long-range scene once, outside the timed workers
    rows: list[dict[str, object]] = []
    mem_keys = ("base_mb", "peak_mb", "delta_mb", "train_peak_mb", "train_delta_mb", "train_peak_above_infer")
    for source in args.sources:
        for r in args.ranges:
            for m in MODELS:
                # Latency (and glibc-default memory) with the default allocator; with --malloc fixed the
                # memory columns come from a second run with the fixed mmap threshold (whose page faults and
                # unmaps would slow the timed runs down).
                res = _run_worker(args, source, r, m, fixed_malloc=False)
                res["default_delta_mb"] = res["delta_mb"]
                res["default_train_delta_mb"] = res.get("train_delta_mb")
                if args.malloc == "fixed" and args.device == "cpu":
                    mem = _run_worker(args, source, r, m, fixed_malloc=True)
                    res.update({k: mem[k] for k in mem_keys if k in mem})
                    res["malloc"] = mem["malloc"]
                res.update({"source": source, "range": r, "model": m, "code": args.code})
                res.update({"tag": args.tag, "steps": args.steps, "recipe_diff": recipe[m]})
                rows.append(res)
                print(json.dumps(res), flush=True)
    if args.out:
        atomic.write_text(args.out, json.dumps(rows, indent=1))
    report(rows, args)


def _code_version() -> str:
    """The commit the workers run (taken before they start: the section's own commit is taken at writing),
    and where the fsd package is imported from when it is not this checkout's src/ or has local changes."""
    import fsd

    root = Path(__file__).resolve().parents[1]
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root)
    out = f"commit {git.stdout.strip() or '?'}"
    pkg = Path(fsd.__file__).resolve().parents[1]
    if pkg != root / "src":
        return out + f", fsd imported from {pkg}"
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--", "src"], capture_output=True, text=True, cwd=root
    ).stdout.split()
    return out + (f" plus uncommitted changes in {', '.join(dirty[1::2])}" if dirty else "")


def _run_worker(
    args: argparse.Namespace, source: str, r: float, model: str, fixed_malloc: bool
) -> dict[str, object]:
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        "--model",
        model,
        "--range",
        str(r),
        "--source",
        source,
        "--repeats",
        str(args.repeats),
        "--steps",
        str(args.steps),
        "--tag",
        args.tag,
        "--device",
        args.device,
    ]
    if not args.no_train:
        cmd.append("--train")
    env = dict(os.environ)
    env.pop("MALLOC_MMAP_THRESHOLD_", None)
    if fixed_malloc:
        env["MALLOC_MMAP_THRESHOLD_"] = FIXED_MMAP_THRESHOLD
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        print(out.stderr[-2000:], flush=True)
        raise SystemExit(f"worker failed: {' '.join(cmd)}")
    res: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return res


def report(rows: list[dict[str, object]], args: argparse.Namespace) -> None:
    from _detectors import shown_command
    from _report import markdown_table, write_section

    def get(source: str, r: float, m: str) -> dict[str, float] | None:
        for x in rows:
            if (x["source"], x["range"], x["model"]) == (source, r, m):
                return x  # type: ignore[return-value]
        return None

    table = []
    for source in args.sources:
        for r in args.ranges:
            f, d = get(source, r, "FSD"), get(source, r, "CenterPoint")
            if f is None or d is None:
                continue
            row: list[object] = [
                source,
                int(r),
                int(f["points"]),
                f["latency_ms"],
                d["latency_ms"],
                d["latency_ms"] / f["latency_ms"],
                f["delta_mb"],
                d["delta_mb"],
                d["delta_mb"] / max(f["delta_mb"], 1e-3),
                d.get("default_delta_mb", d["delta_mb"])
                / max(f.get("default_delta_mb", f["delta_mb"]), 1e-3),
                f["peak_mb"],
                d["peak_mb"],
            ]
            if "train_ms" in f and "train_ms" in d:
                row += [
                    f["train_ms"],
                    d["train_ms"],
                    f["train_delta_mb"],
                    d["train_delta_mb"],
                    d["train_delta_mb"] / max(f["train_delta_mb"], 1e-3),
                ]
            else:
                row += ["-"] * 5
            table.append(row)
    headers = [
        "source",
        "range m",
        "points",
        "FSD ms",
        "dense ms",
        "dense/FSD time",
        "FSD peak +MB",
        "dense peak +MB",
        "dense/FSD mem",
        "dense/FSD mem, glibc default",
        "FSD max RSS MB",
        "dense max RSS MB",
        "FSD train ms",
        "dense train ms",
        "FSD train +MB",
        "dense train +MB",
        "dense/FSD train mem",
    ]

    def col(m: str, key: str) -> np.ndarray:
        return np.array([x[key] for x in rows if x["model"] == m], float)

    fits = []
    if len(col("FSD", "points")) >= 3:
        for label, m, xkey, scale, unit in (
            ("FSD", "FSD", "points", 1e3, "per 1k points"),
            ("dense", "CenterPoint", "range2", 1e4, "per (100 m)^2"),
        ):
            x = col(m, "points") if xkey == "points" else col(m, "range") ** 2
            for what, key, u in (("latency", "latency_ms", "ms"), ("peak memory", "delta_mb", "MB")):
                a, b, r2 = fit(x, col(m, key))
                fits.append(
                    f"{label} {what} vs {'number of points' if xkey == 'points' else 'range^2'}: "
                    f"{a * scale:.3g} {u} {unit} + {b:.3g} {u}, R^2 = {r2:.3f}"
                )
        # For contrast: the other model against the other variable.
        _, _, r2a = fit(col("CenterPoint", "points"), col("CenterPoint", "latency_ms"))
        _, _, r2b = fit(col("FSD", "range") ** 2, col("FSD", "latency_ms"))
        fits.append(
            f"(contrast) dense latency vs points R^2 = {r2a:.3f}; FSD latency vs range^2 R^2 = {r2b:.3f}"
        )
    plot(rows, args)
    far = [t for t in table if t[1] == int(max(args.ranges))]
    headline = "; ".join(
        f"{t[0]} at {t[1]} m: dense / FSD time {t[5]:.2f}x, memory {t[8]:.2f}x"
        + (f" ({t[9]:.2f}x with glibc's default allocator)" if args.malloc == "fixed" else "")
        for t in far
    )
    mismatch = sorted({f"{x['model']}: {x['weights_mismatch']}" for x in rows if x.get("weights_mismatch")})
    if mismatch:
        fits.append(
            "weights loaded with strict=False; parameters missing / unexpected in the cached weights "
            "(model code changed after training, those keep their init): " + ", ".join(mismatch)
        )
    far_r = max(args.ranges)
    alloc_lines = []
    for source in args.sources:
        f, d = get(source, far_r, "FSD"), get(source, far_r, "CenterPoint")
        if f is None or d is None or f.get("malloc") != "fixed":
            continue
        if f.get("default_delta_mb") is not None and d.get("default_delta_mb") is not None:
            alloc_lines.append(
                f"{source} at {int(far_r)} m, inference: FSD peak +{f['default_delta_mb']:.0f} MB, dense "
                f"+{d['default_delta_mb']:.0f} MB, dense/FSD memory "
                f"{d['default_delta_mb'] / max(f['default_delta_mb'], 1e-3):.2f}x"
                + (
                    f"; training step: FSD +{f['default_train_delta_mb']:.0f} MB, dense "
                    f"+{d['default_train_delta_mb']:.0f} MB"
                    if f.get("default_train_delta_mb") is not None
                    and d.get("default_train_delta_mb") is not None
                    else ""
                )
            )
    malloc_note = (
        " with glibc's mmap threshold fixed at 128 KiB (`MALLOC_MMAP_THRESHOLD_=131072`, both models), so "
        "that freed tensors go back to the OS and the peak RSS follows the peak of live tensors (glibc's "
        "default raises the threshold each time a large block is freed; the peak RSS then grows from run to "
        "run with the allocator's history: the dense model's grew 376 -> 415 -> 456 MB over three identical "
        "runs; the latency runs use glibc's defaults, in a separate process; their peak RSS at the largest "
        "range is listed below the table)"
        if args.malloc == "fixed"
        else " with glibc's default allocator settings"
    )
    trained_note = (
        "trained weights"
        if all(x.get("trained") for x in rows)
        else "UNTRAINED weights for some runs (no cached weights)"
    )
    steps = rows[0].get("steps", args.steps) if rows else args.steps
    tag = rows[0].get("tag", "large") if rows else args.tag
    diffs = sorted({f"{x['model']}: {x['recipe_diff']}" for x in rows if x.get("recipe_diff")})
    recipe_note = (
        "cached weights of an earlier recipe: " + "; ".join(diffs)
        if diffs
        else "trained with the current recipe"
        if all("recipe_diff" in x for x in rows)
        else "recipe not checked"
    )
    code = rows[0].get("code") if rows else None
    md = (
        (f"Workers ran the code of {code}.\n\n" if code else "")
        + "Inference latency and peak memory of FSD and the dense CenterPoint baseline vs perception range R "
        "(square crop |x|, |y| < R). One torch thread; latency = median **process CPU time** "
        f"(`time.process_time`) of {args.repeats} runs after a warm-up (the machine is shared, so CPU time "
        "is robust where wall time is not); each (source, range, model) in a fresh subprocess; memory = peak "
        "RSS increment over the RSS just before the first run (model and input loaded), via "
        f"`resource.getrusage` (absolute max RSS also listed){malloc_note}. Training = one forward + "
        "backward step measured after the inference runs in the same process (its peak increment is over "
        "the same baseline). Models: FSD = the `small` preset (VFE 16/32, SST encoder of 2 layers of "
        "d_model 32 in 8 x 8 windows over 0.4 m pillars, SIR 64 over points pre-voxelized at 0.2 m, group "
        "correction, 2 rounds at test time); CenterPoint = `dense_small` (VFE 16/32, sparse stages "
        "16/32/64 at 0.3 m voxels, BEV stride 4 = 1.2 m cells, SECOND neck 64/128, heads 32); "
        f"{trained_note}: {steps} steps of batch 2 on benchmarks/large_vehicles.py's split with its recipe "
        f"(cache tag `{tag}`; {recipe_note}). Synthetic scene: `cpu_demo(max_range_m=200)` (32 beams), "
        "open street "
        "(building density 0.3), 60 vehicles; AV2: the first sweep of log 7fab2350 (two 32-beam lidars).\n\n"
        f"**Headline** ({headline}).\n\n"
        + markdown_table(headers, table)
        + "\n\nFits over all runs (both sources, all ranges):\n\n"
        + "\n".join(f"- {s}" for s in fits)
        + (
            "\n\nPeak RSS increments with glibc's default (dynamic) mmap threshold, from the latency runs "
            "(freed tensors partly stay in the heap, so these depend on the allocator's history):\n\n"
            if alloc_lines
            else ""
        )
        + "\n".join(f"- {s}" for s in alloc_lines)
        + f"\n\n![range scaling](img/range_scaling{'_cuda' if args.device == 'cuda' else ''}.png)\n"
        + (f"\n{args.note}\n" if args.note else "")
    )
    if args.device == "cuda":
        md = (
            "**CUDA run**: latency = median wall time after `torch.cuda.synchronize()`, memory = "
            "`torch.cuda.max_memory_allocated` increment over the loaded model and input (the CPU wording "
            "below does not apply).\n\n" + md
        )
    write_section("range_scaling_cuda" if args.device == "cuda" else "range_scaling", md, shown_command())


def plot(rows: list[dict[str, object]], args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(19, 4.2))
    for source, ls in zip(args.sources, ("-", "--")):
        for m, color in zip(MODELS, ("tab:blue", "tab:red")):
            sel = [x for x in rows if x["source"] == source and x["model"] == m]
            rr = [x["range"] for x in sel]
            lab = f"{m} {source}"
            axes[0].plot(rr, [x["latency_ms"] for x in sel], ls, color=color, marker="o", label=lab)
            axes[1].plot(rr, [x["delta_mb"] for x in sel], ls, color=color, marker="o", label=lab)
            if all("train_delta_mb" in x for x in sel):
                axes[2].plot(rr, [x["train_delta_mb"] for x in sel], ls, color=color, marker="s", label=lab)
            axes[3].plot(
                [x["points"] / 1e3 for x in sel],
                [x["latency_ms"] for x in sel],
                ls,
                color=color,
                marker="o",
                label=lab,
            )
    fsd_rows = [x for x in rows if x["model"] == "FSD"]
    if len(fsd_rows) >= 3:
        # The linear fit of FSD's latency over the number of points (the same fit as in the section).
        n = np.array([x["points"] for x in fsd_rows], float)
        a, b, r2 = fit(n / 1e3, np.array([x["latency_ms"] for x in fsd_rows], float))
        xs = np.linspace(0.0, float(n.max()) / 1e3 * 1.05, 50)
        label = f"FSD fit {a:.3g} ms/1k pts + {b:.3g} ms, R^2 {r2:.3f}"
        axes[3].plot(xs, a * xs + b, ":", color="tab:blue", label=label)
    axes[0].set(xlabel="perception range R (m)", ylabel="inference CPU time (ms)", title="latency")
    axes[1].set(xlabel="perception range R (m)", ylabel="peak RSS increment (MB)", title="inference memory")
    axes[2].set(
        xlabel="perception range R (m)", ylabel="peak RSS increment (MB)", title="training-step memory"
    )
    axes[3].set(
        xlabel="points in range (thousands)", ylabel="inference CPU time (ms)", title="latency vs points"
    )
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(
        f"FSD vs dense CenterPoint baseline ({'CUDA' if args.device == 'cuda' else 'CPU, 1 thread'})"
    )
    fig.tight_layout()
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    fig.savefig(
        IMG_DIR / ("range_scaling_cuda.png" if args.device == "cuda" else "range_scaling.png"), dpi=110
    )


if __name__ == "__main__":
    main()
