"""``make gpu-check``: everything that needs a CUDA card, in one run of at most 8 minutes.

1. the CUDA tests (``pytest -m "not slow"`` over the tests that skip without CUDA, and the device tests);
2. dynamic pooling: our ``scatter_amax`` (Triton kernel) against ``torch.scatter_reduce`` and torch_scatter
   when importable (``benchmarks/pooling_cuda.py --quick``, which writes its own section);
3. the pure-torch sparse conv against spconv when importable (one submanifold 3x3x3 layer);
4. FSD's waymo preset on a 150k-point synthetic sweep: inference latency, one training step, peak memory,
   in float32 and bfloat16 autocast.

Tables 3 and 4 go into the "GPU check" section of docs/benchmarks.md with the card's name. Without CUDA it
exits with status 3 and says so (nothing is written). ``--device cpu --points 3000 --no-section`` runs the
measuring code on the CPU (what the tests check).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _report import markdown_table, write_section  # noqa: E402
from fsd.engine.config import load_run_config  # noqa: E402
from fsd.models.build import build_model  # noqa: E402
from fsd.nn import SparseTensor, SubMConv3d  # noqa: E402
from fsd.ops.kernels.spconv_backend import spconv_available  # noqa: E402
from fsd.structures import PointBatch  # noqa: E402

BUDGET_S = 8 * 60
CUDA_TESTS = [
    "tests/test_ops_scatter.py",
    "tests/test_ops_ccl.py",
    "tests/test_ops_points_in_boxes.py",
    "tests/test_ops_rpp.py",
    "tests/test_ops_voxelize.py",
    "tests/test_sparse_conv.py",
    "tests/test_ops_triton_pooling.py",
]


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_ms(fn: Callable[[], object], device: torch.device, repeat: int) -> float:
    fn()  # warm-up (allocator, kernels, autotuning)
    times = []
    for _ in range(repeat):
        sync(device)
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def synthetic_sweep(points: int, channels: tuple[str, ...], seed: int = 0) -> np.ndarray:
    """(points, len(channels)) float32: a ground plane and box-shaped clusters within 60 m (a dense sweep)."""
    rng = np.random.default_rng(seed)
    n_obj = points // 4
    ground = np.column_stack(
        [
            rng.uniform(-60, 60, points - n_obj),
            rng.uniform(-60, 60, points - n_obj),
            rng.normal(-1.8, 0.05, points - n_obj),
        ]
    )
    centres = rng.uniform([-50, -50, -1.0], [50, 50, 0.0], (60, 3))
    obj = centres[rng.integers(0, 60, n_obj)] + rng.uniform([-2, -1, -0.8], [2, 1, 0.8], (n_obj, 3))
    xyz = np.concatenate([ground, obj])
    extra = rng.uniform(0, 1, (points, len(channels) - 3))
    return np.concatenate([xyz, extra], axis=1).astype(np.float32)


def detector_rows(device: torch.device, points: int, config: str, repeat: int) -> list[list[object]]:
    """[preset, points, dtype, inference ms, train step ms, peak inference MiB, peak train MiB] per dtype."""
    cfg = load_run_config(config)
    torch.manual_seed(0)
    model = build_model(cfg).to(device)
    pts = synthetic_sweep(points, cfg.model.point_channels)
    batch = PointBatch.from_points(pts, cfg.model.point_channels).to(device)
    # one GT box per class so that the training step has positives
    boxes = torch.tensor([[10.0, 5.0, -1.0, 4.5, 2.0, 1.6, 0.3], [-8.0, 3.0, -1.0, 0.8, 0.8, 1.8, 0.0]])
    batch.gt_boxes = [boxes.to(device)]
    batch.gt_labels = [torch.tensor([0, 1], device=device)]
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    rows: list[list[object]] = []
    for dtype in (torch.float32, torch.bfloat16):
        use_amp = dtype is torch.bfloat16

        def infer(dtype: torch.dtype = dtype, use_amp: bool = use_amp) -> object:
            with torch.autocast(device.type, dtype=dtype, enabled=use_amp):
                return model.predict(batch)

        def step(dtype: torch.dtype = dtype, use_amp: bool = use_amp) -> object:
            model.train()
            with torch.autocast(device.type, dtype=dtype, enabled=use_amp):
                loss = model(batch, 10**6)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return loss

        peak = []
        timings = []
        for fn in (infer, step):
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            timings.append(median_ms(fn, device, repeat))
            peak.append(
                torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else float("nan")
            )
        rows.append(
            [config, points, str(dtype).replace("torch.", ""), timings[0], timings[1], peak[0], peak[1]]
        )
        print(rows[-1], flush=True)
    return rows


def sparse_conv_rows(
    device: torch.device, repeat: int, sizes: tuple[int, ...] = (20_000, 100_000)
) -> list[list[object]]:
    """One submanifold 3x3x3 layer, 64 -> 64 channels: pure torch against spconv (when importable)."""
    gen = torch.Generator().manual_seed(0)
    rows: list[list[object]] = []
    shape = (40, 1600, 1600)
    for voxels in sizes:
        flat = torch.randperm(shape[0] * shape[1] * shape[2], generator=gen)[:voxels]
        z, rest = flat // (shape[1] * shape[2]), flat % (shape[1] * shape[2])
        coords = torch.stack([torch.zeros_like(z), z, rest // shape[2], rest % shape[2]], 1).to(device)
        feats = torch.randn(voxels, 64, generator=gen).to(device)
        times: dict[str, float] = {}
        for backend in ("torch", "spconv"):
            if backend == "spconv" and not (device.type == "cuda" and spconv_available()):
                continue
            conv = SubMConv3d(64, 64, 3, backend=backend).to(device)

            def run(
                conv: SubMConv3d = conv, feats: torch.Tensor = feats, coords: torch.Tensor = coords
            ) -> object:
                # a fresh tensor each call: the kernel map is built every time, as in a new sweep
                return conv(SparseTensor(feats, coords, shape, 1)).features

            times[backend] = median_ms(run, device, repeat)
        spc = times.get("spconv")
        rows.append(
            [
                voxels,
                times["torch"],
                spc if spc is not None else "n/a",
                times["torch"] / spc if spc else "n/a",
            ]
        )
        print(rows[-1], flush=True)
    return rows


def run_cuda_tests(timeout_s: float) -> str:
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:cacheprovider",
        "-rs",
        *CUDA_TESTS,
        "tests/test_device.py",
    ]
    try:
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"CUDA tests: did not finish within {timeout_s:.0f} s"
    tail = [line for line in res.stdout.splitlines() if line.strip()][-1:] or ["(no output)"]
    return f"CUDA tests (exit {res.returncode}): {tail[0]}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--points", type=int, default=150_000)
    ap.add_argument("--config", default="waymo")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-section", action="store_true", help="print only, do not write docs/benchmarks.md")
    ap.add_argument("--skip-tests", action="store_true")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(
            "gpu-check: no CUDA device on this machine; nothing was run or written (run it on a GPU machine)"
        )
        return 3
    t0 = time.monotonic()
    notes = []
    if not args.skip_tests:
        notes.append(run_cuda_tests(timeout_s=BUDGET_S * 0.35))
        print(notes[-1], flush=True)
    if device.type == "cuda":
        pooling = [sys.executable, "benchmarks/pooling_cuda.py", "--quick"] + (
            ["--no-section"] if args.no_section else []
        )
        left = BUDGET_S - (time.monotonic() - t0)
        try:
            res = subprocess.run(pooling, cwd=ROOT, timeout=max(left * 0.3, 30))
            notes.append(
                f"dynamic pooling: benchmarks/pooling_cuda.py --quick (exit {res.returncode}), own section"
            )
        except subprocess.TimeoutExpired:
            notes.append(
                "dynamic pooling: benchmarks/pooling_cuda.py --quick did not finish in its share of the time"
            )
    conv = sparse_conv_rows(device, args.repeat, (20_000, 100_000) if device.type == "cuda" else (2_000,))
    det = detector_rows(device, args.points, args.config, args.repeat)
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    md = (
        f"Card: {card}. {'; '.join(notes)}.\n\n"
        f"Sparse conv, one submanifold 3x3x3 layer 64 -> 64, median ms of {args.repeat} "
        "(kernel map included):\n\n"
        + markdown_table(["voxels", "pure torch ms", "spconv ms", "torch / spconv"], conv)
        + f"\n\nFSD {args.config} preset, untrained, one synthetic sweep of {args.points} points, batch 1; "
        f"median ms of {args.repeat} after a warm-up; bfloat16 = autocast; peak = max allocated:\n\n"
        + markdown_table(
            [
                "preset",
                "points",
                "dtype",
                "inference ms",
                "train step ms",
                "peak inference MiB",
                "peak train MiB",
            ],
            det,
        )
        + f"\n\nWhole check: {time.monotonic() - t0:.0f} s."
    )
    print(md)
    if not args.no_section:
        write_section("GPU check", md, command="make gpu-check")
    return 0


if __name__ == "__main__":
    sys.exit(main())
