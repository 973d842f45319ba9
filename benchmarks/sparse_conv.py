"""Sparse convolution vs dense conv3d at several sparsities, plus rotated IoU / NMS timing.

Writes the section "sparse convolution" of docs/benchmarks.md. Runs single-threaded (torch.set_num_threads(1))
so numbers are comparable on a shared machine; pass --threads N to change that.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial

import torch
import torch.nn.functional as F

from _report import markdown_table, write_section
from fsd.ops.iou3d import bev_iou, iou_3d, iou_3d_aligned, nms_rotated
from fsd.ops.sparse_conv import (
    SparseTensor,
    apply_kernel_map,
    build_strided_map,
    build_subm_map,
    sparse_conv3d,
    subm_conv3d,
)


def median_ms(fn: Callable[[], object], repeats: int, device: torch.device) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def _backward(fn: Callable[..., torch.Tensor], *args: object, **kwargs: object) -> None:
    fn(*args, **kwargs).sum().backward()


def random_sites(
    shape: tuple[int, int, int], density: float, seed: int, device: torch.device
) -> torch.Tensor:
    """Surface-like occupancy: a random subset of (y, x) columns, each occupied over a short z range."""
    g = torch.Generator().manual_seed(seed)
    z, y, x = shape
    mask = torch.zeros(z, y, x, dtype=torch.bool)
    cols = torch.rand(y, x, generator=g) < min(1.0, density * z / 3)
    z0 = torch.randint(0, max(1, z - 3), (y, x), generator=g)
    yy, xx = torch.nonzero(cols, as_tuple=True)
    for dz in range(3):
        mask[(z0[yy, xx] + dz).clamp(max=z - 1), yy, xx] = True
    coords = torch.nonzero(mask[None])
    return coords.to(device)


def conv_rows(device: torch.device, repeats: int) -> list[list[object]]:
    rows: list[list[object]] = []
    for shape, channels in [((16, 128, 128), 16), ((32, 128, 128), 32)]:
        for density in [0.01, 0.05, 0.2]:
            coords = random_sites(shape, density, 0, device)
            v = coords.shape[0]
            feats = torch.randn(v, channels, device=device)
            x = SparseTensor(feats, coords, shape, 1)
            dense_in = x.dense()
            w = torch.randn(channels, 3, 3, 3, channels, device=device) * 0.1
            wd = w.permute(0, 4, 1, 2, 3).contiguous()
            kmap = build_subm_map(coords, shape, (3, 3, 3))
            smap = build_strided_map(coords, shape, 1, (3, 3, 3), (2, 2, 2), (1, 1, 1))
            t_dense = median_ms(partial(F.conv3d, dense_in, wd, padding=1), repeats, device)
            t_dense_s = median_ms(partial(F.conv3d, dense_in, wd, stride=2, padding=1), repeats, device)
            t_map = median_ms(partial(build_subm_map, coords, shape, (3, 3, 3)), repeats, device)
            t_gemm = median_ms(partial(apply_kernel_map, feats, w, kmap), repeats, device)
            t_subm = median_ms(partial(subm_conv3d, x, w), repeats, device)
            strided = partial(build_strided_map, coords, shape, 1, (3, 3, 3), (2, 2, 2), (1, 1, 1))
            t_smap = median_ms(strided, repeats, device)
            t_strided = median_ms(partial(sparse_conv3d, x, w, None, 2, 1), repeats, device)
            fw = feats.clone().requires_grad_(True)
            ww = w.clone().requires_grad_(True)
            t_bwd = median_ms(partial(_backward, apply_kernel_map, fw, ww, kmap), repeats, device)
            dense_g = dense_in.clone().requires_grad_(True)
            wdg = wd.clone().requires_grad_(True)
            t_dense_bwd = median_ms(partial(_backward, F.conv3d, dense_g, wdg, padding=1), repeats, device)
            occ = v / (shape[0] * shape[1] * shape[2])
            rows.append(
                [
                    f"{shape} C={channels}",
                    f"{100 * occ:.2f}%",
                    v,
                    kmap.in_idx.numel(),
                    t_map,
                    t_gemm,
                    t_subm,
                    t_dense,
                    t_dense / t_subm,
                    t_bwd,
                    t_dense_bwd,
                    t_smap,
                    t_strided,
                    t_dense_s,
                    t_dense_s / t_strided,
                    smap.num_out,
                ]
            )
    return rows


def random_boxes(n: int, spread: float, dtype: torch.dtype, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    b = torch.rand(n, 7, generator=g, dtype=torch.float64)
    b[:, 0:2] = (b[:, 0:2] - 0.5) * 2 * spread
    b[:, 2] = b[:, 2] * 2 - 1
    b[:, 3] = 1 + 4 * b[:, 3]
    b[:, 4] = 0.5 + 2 * b[:, 4]
    b[:, 5] = 1 + b[:, 5]
    b[:, 6] = (b[:, 6] - 0.5) * 6.3
    return b.to(dtype)


def iou_rows(repeats: int) -> list[list[object]]:
    rows: list[list[object]] = []
    dev = torch.device("cpu")
    for dtype in [torch.float32, torch.float64]:
        name = str(dtype).replace("torch.", "")
        # Scene scale (150 m): few candidate pairs survive the circle pre-filter.
        a, b = random_boxes(500, 75.0, dtype, 0), random_boxes(500, 75.0, dtype, 1)
        # Dense clutter: every pair passes the pre-filter, the worst case for the clipping kernel.
        c, d = random_boxes(300, 3.0, dtype, 2), random_boxes(300, 3.0, dtype, 3)
        e, f = random_boxes(100_000, 3.0, dtype, 4), random_boxes(100_000, 3.0, dtype, 5)
        boxes = random_boxes(2000, 40.0, dtype, 6)
        scores = torch.rand(2000, generator=torch.Generator().manual_seed(7), dtype=dtype)
        cases: list[tuple[str, Callable[[], object]]] = [
            ("bev_iou 500x500, 150 m scene", partial(bev_iou, a, b)),
            ("iou_3d 500x500, 150 m scene", partial(iou_3d, a, b)),
            ("bev_iou 300x300, 6 m clutter (all pairs clipped)", partial(bev_iou, c, d)),
            ("iou_3d_aligned 100k pairs", partial(iou_3d_aligned, e, f)),
            ("nms_rotated 2000 boxes (80 m), thr 0.1", partial(nms_rotated, boxes, scores, 0.1)),
        ]
        rows += [[f"{label}, {name}", median_ms(fn, repeats, dev)] for label, fn in cases]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    load_before = os.getloadavg()[0]
    conv = conv_rows(device, args.repeats)
    iou = iou_rows(args.repeats)
    load_after = os.getloadavg()[0]
    headers = [
        "grid",
        "occupancy",
        "voxels",
        "subm pairs",
        "subm map ms",
        "gather-GEMM-scatter ms",
        "subm total ms",
        "dense conv3d ms",
        "dense/subm",
        "subm fwd+bwd ms",
        "dense fwd+bwd ms",
        "strided map ms",
        "strided total ms",
        "dense stride-2 ms",
        "dense/strided",
        "strided out voxels",
    ]
    md = (
        f"Device {device}, torch threads {args.threads}, median of {args.repeats} runs (after a warm-up). "
        "3x3x3 kernels, C_in = C_out = C, float32, batch 1; 'total' includes building the kernel map "
        "(a U-Net reuses one map per indice_key across layers, so per-layer cost is closer to the GEMM "
        "column). "
        "Dense conv3d runs on the whole grid. The machine is shared: 1-minute load average "
        f"{load_before:.1f} before and {load_after:.1f} after the run, so absolute times are inflated and "
        "noisy; compare ratios within a row.\n\n"
        + markdown_table(headers, conv)
        + "\n\nRotated IoU / NMS (`fsd.ops.iou3d`, CPU):\n\n"
        + markdown_table(["operation", "median ms"], iou)
    )
    print(md)
    write_section("sparse convolution", md)


if __name__ == "__main__":
    main()
