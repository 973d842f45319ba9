"""Dynamic max pooling on a GPU: ours (`scatter_amax`, the Triton kernel on CUDA) against
`torch.scatter_reduce`, torch_scatter (when installed) and the read-once bound, in the layout of the paper's
appendix tables (feature dims 64 / 256 / 1024 x group sizes [1, 10) ... [1000, 10000), 100 groups,
balanced and imbalanced). The paper's claim to check: ahead of torch_scatter by 2.5x for the smallest groups
up to 30x for [1000, 10000).

    .venv/bin/python benchmarks/pooling_cuda.py            # on a CUDA machine, writes the section
    .venv/bin/python benchmarks/pooling_cuda.py --device cpu --quick --no-section   # the logic, on CPU

Writes the "dynamic pooling (CUDA)" section of docs/benchmarks.md with the card's name. Times: CUDA events
around each call (medians of interleaved runs after a warm-up), milliseconds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd.ops import triton_pooling  # noqa: E402
from fsd.ops.scatter import Groups, scatter_amax  # noqa: E402
from ops import appendix_cases  # noqa: E402

try:  # optional: never installed by this project
    import torch_scatter  # type: ignore[import-not-found]
except ImportError:
    torch_scatter = None


def _time_ms(fn: Callable[[], object], device: torch.device) -> float:
    if device.type == "cuda":
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        end.record()
        torch.cuda.synchronize()
        return float(start.elapsed_time(end))
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def medians_ms(fns: dict[str, Callable[[], object]], repeat: int, device: torch.device) -> dict[str, float]:
    """Median milliseconds per function, interleaved round by round after one warm-up call each."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            times[k].append(_time_ms(fn, device))
    return {k: statistics.median(v) for k, v in times.items()}


def case(x: torch.Tensor, ids: torch.Tensor, repeat: int) -> dict[str, float]:
    n, c = x.shape
    groups = Groups.from_ids(ids, 100)
    idx = ids[:, None].expand(n, c)
    fns: dict[str, Callable[[], object]] = {
        "read": lambda: x.sum(),
        "ours": lambda: scatter_amax(x, groups),
        "sr": lambda: torch.zeros(100, c, device=x.device).scatter_reduce_(
            0, idx, x, "amax", include_self=False
        ),
    }
    if torch_scatter is not None:
        fns["ts"] = lambda: torch_scatter.scatter_max(x, ids, 0, dim_size=100)
    out = medians_ms(fns, repeat, x.device)
    ref = torch.zeros(100, c, device=x.device).scatter_reduce_(0, idx, x, "amax", include_self=False)
    out["equal"] = float(torch.equal(scatter_amax(x, groups), ref))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--quick", action="store_true", help="dims 64 / 256, groups up to [100, 1000)")
    ap.add_argument("--repeat", type=int, default=25)
    ap.add_argument("--no-section", action="store_true", help="print only, do not write docs/benchmarks.md")
    args = ap.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        # not an error: `make bench` runs every script, on machines with and without a GPU
        print("pooling_cuda: skipped, no CUDA device (--device cpu checks the script's logic)")
        return
    dims = [64, 256] if args.quick else [64, 256, 1024]
    ranges = [(1, 10), (10, 100), (100, 1000)] + ([] if args.quick else [(1000, 10000)])
    gen = torch.Generator().manual_seed(0)
    rows = []
    for c, (lo, hi), balance, counts in appendix_cases(dims, ranges, gen):
        n = int(counts.sum())
        ids = torch.repeat_interleave(torch.arange(100), counts)[torch.randperm(n, generator=gen)]
        x = torch.randn(n, c, generator=gen)
        order = torch.argsort(ids, stable=True)
        for layout, xi, ii in (("grouped", x[order], ids[order]), ("shuffled", x, ids)):
            tm = case(xi.to(device), ii.to(device), args.repeat)
            ts = tm.get("ts")
            rows.append(
                [c, f"[{lo}, {hi})", balance, layout, n, tm["read"], tm["ours"], tm["sr"]]
                + ([ts, ts / tm["ours"]] if ts is not None else ["n/a", "n/a"])
                + [tm["ours"] / tm["read"], tm["sr"] / tm["ours"], bool(tm["equal"])]
            )
            print(rows[-1], flush=True)
    headers = [
        "C",
        "group size",
        "balance",
        "rows",
        "N",
        "read once ms",
        "ours ms",
        "torch.scatter_reduce ms",
        "torch_scatter ms",
        "torch_scatter / ours",
        "ours / read once",
        "scatter_reduce / ours",
        "equal to scatter_reduce",
    ]
    table = markdown_table(headers, rows)
    print(table)
    if args.no_section:
        return
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    kernel = "Triton kernel" if device.type == "cuda" and triton_pooling.available() else "torch path"
    note = (
        f"Device: {card}; ours = `scatter_amax` ({kernel}). 100 groups per case, float32; `grouped` = rows "
        "in group order (what SIR pools), `shuffled` = random order. Read once = `x.sum()`. Medians of "
        f"{args.repeat} interleaved runs (CUDA events). torch_scatter "
        + ("installed." if torch_scatter is not None else "is not installed (columns n/a).")
    )
    write_section("dynamic pooling (CUDA)", note + "\n\n" + table)


if __name__ == "__main__":
    main()
