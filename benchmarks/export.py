"""PyTorch against onnxruntime (CPU) per stage of FSD: the exported graphs vs the submodules they replace.

The small preset with random weights, the segmentation bias calibrated so that 5% of the points are
foreground (as ``benchmarks/model_latency.py`` does), exported once; then on a 35k- and a 100k-point
synthetic sweep each stage's inputs are recorded from one PyTorch prediction and both backends are timed on
them, interleaved, one thread each (the machine is shared: compare the ratios). "host prep" is the part of the
onnxruntime column spent building the graph's inputs (kernel maps, windows, indices) on the host.
Writes the section "ONNX export latency (CPU)" of docs/benchmarks.md.

    .venv/bin/python benchmarks/export.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd.engine.config import load_run_config  # noqa: E402
from fsd.export.exporter import example_batch, export_fsd, record_calls  # noqa: E402
from fsd.export.runtime import OnnxDetector, OrtForward  # noqa: E402
from fsd.export.stages import stages_of, submodule  # noqa: E402
from fsd.models.build import build_model  # noqa: E402
from fsd.models.fsd import FSD  # noqa: E402
from model_latency import calibrate  # noqa: E402


def interleaved_ms(calls: dict[str, tuple[Any, tuple[Any, ...]]], repeats: int) -> dict[str, float]:
    """Median ms of each ``fn(*args)``, the calls interleaved round by round (after one warm-up each)."""
    times: dict[str, list[float]] = {k: [] for k in calls}
    for fn, a in calls.values():
        fn(*a)
    for _ in range(repeats):
        for k, (fn, a) in calls.items():
            t0 = time.perf_counter()
            fn(*a)
            times[k].append((time.perf_counter() - t0) * 1e3)
    return {k: statistics.median(v) for k, v in times.items()}


def stage_calls(model: FSD, batch: Any) -> dict[str, tuple[Any, ...]]:
    return {name: args for name, (args, _) in record_calls(model, stages_of(model), batch).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[35_000, 100_000])
    ap.add_argument("--no-section", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_run_config("small")
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model, FSD)
    model.eval()
    calibrate(model, example_batch(model, args.sizes[0], 0), 0.05)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        folder = export_fsd(model, cfg, Path(tmp) / "small", example_batch(model, 8000, 0))
        export_s = time.perf_counter() - t0
        det = OnnxDetector(folder, threads=1)
        rows = []
        for n in args.sizes:
            batch = example_batch(model, n, 1)
            calls = stage_calls(model, batch)
            with torch.no_grad():
                for stage in stages_of(model):
                    if stage.name not in calls:
                        continue
                    a = calls[stage.name]
                    torch_mod = submodule(model, stage.name)
                    ort_fwd = getattr(submodule(det.model, stage.name), stage.method)
                    assert isinstance(ort_fwd, OrtForward)
                    prep = (stage.inputs, (torch_mod, a))
                    fns = {"torch": (getattr(torch_mod, stage.method), a), "ort": (ort_fwd, a), "prep": prep}
                    t = interleaved_ms(fns, args.repeats)
                    rows.append([n, stage.name, t["torch"], t["ort"], t["prep"], t["ort"] / t["torch"]])
                    print(rows[-1], flush=True)
                t = interleaved_ms({"torch": (model.predict, (batch,)), "ort": (det.predict, (batch,))}, 3)
                rows.append([n, "whole predict", t["torch"], t["ort"], "", t["ort"] / t["torch"]])
                print(rows[-1], flush=True)
    md = (
        f"FSD small preset (SST encoder), random weights with 5% foreground, synthetic sweeps; export took "
        f"{export_s:.0f} s. torch and onnxruntime (CPUExecutionProvider) one thread each, median of "
        f"{args.repeats} interleaved runs after a warm-up, milliseconds. The machine is shared by several "
        "engineers: absolute times are inflated; the ratio column is measured side by side.\n\n"
        + markdown_table(
            [
                "points",
                "stage",
                "PyTorch ms",
                "onnxruntime ms",
                "of which host prep ms",
                "onnxruntime / PyTorch",
            ],
            rows,
        )
    )
    print(md)
    if not args.no_section:
        write_section("ONNX export latency (CPU)", md)


if __name__ == "__main__":
    main()
