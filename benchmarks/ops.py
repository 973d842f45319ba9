"""Benchmarks of the sparse ops (dynamic pooling, connected components, residual point probing).

Writes three sections of docs/benchmarks.md: "dynamic pooling", "connected components" and "residual point
probing". Medians (and minima) of repeated, interleaved runs, milliseconds. ``--quick`` runs a reduced grid;
``--threads`` sets torch's intra-op threads (default 1: the machine is shared, single-threaded numbers are the
stable ones).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd.ops import numba_pooling  # noqa: E402
from fsd.ops.ccl import connected_components  # noqa: E402
from fsd.ops.rpp import cell_keys, residual_points_with_info  # noqa: E402
from fsd.ops.scatter import (  # noqa: E402
    _BLOCK_MAX_CHANNELS,
    Groups,
    _block_plan,
    scatter_amax,
    scatter_max,
)

try:  # optional: never installed by this project
    import torch_scatter  # type: ignore[import-not-found]
except ImportError:
    torch_scatter = None


def timings_ms(
    fns: dict[str, Callable[[], object]], repeat: int, warmup: int = 1, alternate: bool = False
) -> dict[str, tuple[float, float]]:
    """(median, min) milliseconds per function, the functions interleaved round by round.

    Interleaving gives every method the same share of the shared machine's load; the minimum is what a run
    without preemption costs (single-threaded runs of a few ms are often preempted for a whole time slice).
    ``alternate``: every other round in reverse order, so that each function runs as often after each
    neighbour (a call of tens of microseconds depends by 10-20 % on what ran just before it).
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    items = list(fns.items())
    for r in range(repeat):
        for k, fn in reversed(items) if alternate and r % 2 else items:
            t0 = time.perf_counter()
            fn()
            times[k].append((time.perf_counter() - t0) * 1e3)
    return {k: (statistics.median(v), min(v)) for k, v in times.items()}


# --------------------------------------------------------------------------------------------- dynamic
# pooling
# fwd+bwd timed up to this N * C (scatter_reduce's backward takes 30-60x its forward).
_BACKWARD_MAX_ELEMS = 1 << 23


def _torch_path(fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` with fsd's numba kernels switched off: the pure-torch path of the same call."""

    def run() -> object:
        numba_pooling.set_enabled(False)
        try:
            return fn()
        finally:
            numba_pooling.set_enabled(True)

    return run


def _pool_case(x: torch.Tensor, ids: torch.Tensor, repeat: int) -> dict[str, tuple[float, float]]:
    """(median, min) ms: read once, scatter_amax and scatter_max (default path, and the pure-torch path with
    the numba kernels off), torch.scatter_reduce, torch_scatter, Groups, and forward + backward of
    scatter_amax and of torch.scatter_reduce."""
    n, c = x.shape
    groups = Groups.from_ids(ids, 100)
    xin = x[:, :8].contiguous()  # stands for SIR's per-point inputs (coordinates and a few fields)
    idx = ids[:, None].expand(n, c)
    # A small pooling's time depends by 10-30 % on what ran just before it (the first scatter after other
    # work is ~3 us slower, after a backward pass ~15 us): the order alternates round by round, and the
    # forward-and-backward runs are timed separately.
    fns: dict[str, Callable[[], object]] = {
        "amax0": lambda: x.amax(0),
        "sum": lambda: x.sum(),
        "ours": lambda: scatter_amax(x, groups),
        "ours_torch": _torch_path(lambda: scatter_amax(x, groups)),
        "sr": lambda: torch.zeros(100, c).scatter_reduce_(0, idx, x, "amax", include_self=False),
        "arg": lambda: scatter_max(x, groups),
        "arg_torch": _torch_path(lambda: scatter_max(x, groups)),
        "groups": lambda: Groups.from_ids(ids, 100),
        "groups_plan": lambda: _block_plan(Groups.from_ids(ids, 100)),
        "sort_rows": lambda: groups.sort_rows(x),
        "sort_inputs": lambda: groups.sort_rows(xin),
    }
    if torch_scatter is not None:
        fns["ts"] = lambda: torch_scatter.scatter_max(x, ids, 0, dim_size=100)
    out = timings_ms(fns, repeat, alternate=True)
    if n * c <= _BACKWARD_MAX_ELEMS:
        xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
        up = torch.randn(100, c)

        def ours_fb() -> None:
            xa.grad = None
            scatter_amax(xa, groups).backward(up)

        def sr_fb() -> None:
            xb.grad = None
            torch.zeros(100, c).scatter_reduce(0, idx, xb, "amax", include_self=False).backward(up)

        out.update(timings_ms({"ours_fb": ours_fb, "sr_fb": sr_fb}, repeat, alternate=True))
    return out


def _path(groups: Groups, x: torch.Tensor) -> str:
    """Which kernel scatter_amax takes for these groups and values (see fsd.ops.scatter)."""
    kernel = numba_pooling.kernel_for(x, groups)
    return f"numba {kernel}" if kernel else _torch_kernel(groups, x.shape[1])


def _torch_kernel(groups: Groups, c: int) -> str:
    """Which kernel scatter_amax's pure-torch path takes for these groups and C."""
    plan = _block_plan(groups) if groups.sorted_rows and c <= _BLOCK_MAX_CHANNELS else None
    if plan is None:
        return "segment kernel"
    if plan.identity:
        return "blocks (one per group)"
    return f"blocks of {plan.size} + {plan.edge_rows.numel() / groups.num_rows:.0%} edge rows"


def appendix_cases(
    dims: list[int], ranges: list[tuple[int, int]], gen: torch.Generator
) -> Iterator[tuple[int, tuple[int, int], str, torch.Tensor]]:
    """The paper's appendix grid: (C, group-size range, balance, (100,) rows per group) for every feature dim,
    range and balance, drawn from ``gen`` lazily (callers draw their inputs from it in between)."""
    for c in dims:
        for lo, hi in ranges:
            for balance in ("balanced", "imbalanced"):
                counts = torch.randint(lo, hi, (100,), generator=gen)
                if balance == "imbalanced":
                    counts[:10] *= 10  # one tenth of the groups ten times larger
                yield c, (lo, hi), balance, counts


def pooling(quick: bool) -> str:
    dims = [64, 256] if quick else [64, 256, 1024]
    ranges = [(1, 10), (10, 100), (100, 1000)] + ([] if quick else [(1000, 10000)])
    max_elems = 1 << 27 if quick else 1 << 28  # skip inputs over 0.5 / 1 GiB (shared machine)
    load_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows: list[list[object]] = []
    worst: dict[str, float] = {}  # the largest ratio of each kind over the grid
    t_groups = t_plan = t_sort = t_sort_in = float("nan")
    gen = torch.Generator().manual_seed(0)
    for c, (lo, hi), balance, counts in appendix_cases(dims, ranges, gen):
        n = int(counts.sum())
        label = f"[{lo}, {hi})"
        if n * c > max_elems:
            rows.append([c, label, balance, "", n, "skipped (memory)"] + [""] * 20)
            continue
        ids = torch.repeat_interleave(torch.arange(100), counts)[torch.randperm(n, generator=gen)]
        x = torch.randn(n, c, generator=gen)
        # Calls of 10-50 us (and the read-once bound at that size) vary by 20-30 % from one run to the
        # next with what ran before them: many runs there, so that their medians settle.
        repeat = 5 if n * c > 1 << 24 else (15 if n * c > 1 << 18 else 301)
        # The same rows twice: grouped (ids in group order: what SIR pools since the grouping sorts
        # its copies once) and shuffled (ids in random order: what SIR pooled before).
        order = torch.argsort(ids, stable=True)
        for layout, xi, ii in (("grouped (SIR)", x[order], ids[order]), ("shuffled", x, ids)):
            tm = _pool_case(xi, ii, repeat)
            if layout == "grouped (SIR)":
                t_plan = tm["groups_plan"][0] - tm["groups"][0]
            else:
                t_groups, t_sort, t_sort_in = (tm[k][0] for k in ("groups", "sort_rows", "sort_inputs"))
            ts = f"{tm['ts'][0]:.3g}" if "ts" in tm else "n/a"
            ts_ratio = "n/a"
            if "ts" in tm:
                ours_ts = tm["ours"][0] / tm["ts"][0]
                ts_ratio = f"{ours_ts:.3g}"
                worst["ours/ts med"] = max(worst.get("ours/ts med", 0.0), ours_ts)
            med = {k: v[0] for k, v in tm.items()}
            best = {k: v[1] for k, v in tm.items()}
            # The read-once bound: the faster of two full reads of x.
            med["read"] = min(med.pop("amax0"), med.pop("sum"))
            best["read"] = min(best.pop("amax0"), best.pop("sum"))
            if "ours_fb" in med:
                fb: list[object] = [med["ours_fb"], med["sr_fb"], best["ours_fb"] / best["sr_fb"]]
            else:
                fb = ["not run", "", ""]
            ratios = {
                "ours/read med": med["ours"] / med["read"],
                "ours/read min": best["ours"] / best["read"],
                "ours/sr med": med["ours"] / med["sr"],
                "ours/sr min": best["ours"] / best["sr"],
                "torch/read med": med["ours_torch"] / med["read"],
                "torch/read min": best["ours_torch"] / best["read"],
                "torch/sr med": med["ours_torch"] / med["sr"],
                "torch/sr min": best["ours_torch"] / best["sr"],
            }
            for k, v in ratios.items():
                worst[k] = max(worst.get(k, 0.0), v)
            g = Groups.from_ids(ii, 100)
            rows.append(
                [c, label, balance, layout, n, _path(g, xi), med["read"], med["ours"]]
                + list(ratios.values())[:4]
                + [_torch_kernel(g, c), med["ours_torch"]]
                + list(ratios.values())[4:]
                + [med["arg"], med["arg_torch"], med["sr"], ts, ts_ratio]
                + fb
            )
            print("pooling", rows[-1], flush=True)
    table = markdown_table(
        [
            "C",
            "group size",
            "balance",
            "rows",
            "N",
            "ours: path",
            "read once ms",
            "ours scatter_amax ms",
            "ours / read once (median)",
            "(min)",
            "ours / scatter_reduce (median)",
            "(min)",
            "torch path (numba off): kernel",
            "torch path ms",
            "torch path / read once (median)",
            "(min)",
            "torch path / scatter_reduce (median)",
            "(min)",
            "ours scatter_max (+argmax) ms",
            "scatter_max torch path ms",
            "torch.scatter_reduce ms",
            "torch_scatter ms",
            "ours / torch_scatter (median)",
            "fwd+bwd ours ms",
            "fwd+bwd scatter_reduce ms",
            "fwd+bwd ours / scatter_reduce (min)",
        ],
        rows,
    )
    kernels = (
        f"numba {numba_pooling.numba.__version__} installed: `ours` is the numba kernels"
        if numba_pooling.available()
        else "numba not installed: `ours` is the pure-torch path (the two column groups agree)"
    )
    w = worst
    summary = (
        f"Worst case over the grid: ours / read once {w['ours/read med']:.2f} (median) / "
        f"{w['ours/read min']:.2f} (min), ours / scatter_reduce {w['ours/sr med']:.2f} / "
        f"{w['ours/sr min']:.2f}; torch path / read once {w['torch/read med']:.2f} / "
        f"{w['torch/read min']:.2f}, torch path / scatter_reduce {w['torch/sr med']:.2f} / "
        f"{w['torch/sr min']:.2f}"
        + (f"; ours / torch_scatter {w['ours/ts med']:.2f} (median). " if "ours/ts med" in w else ". ")
    )
    note = (
        f"{kernels} (`fsd.ops.numba_pooling`, optional: `pip install fsd[cpu-kernels]`; "
        "`FSD_DISABLE_NUMBA=1` switches them off), the `torch path` columns the same calls with the kernels "
        "switched off, timed interleaved with everything else. " + summary + "100 groups per case, float32 "
        "features. Each case twice, the same rows: `grouped (SIR)` (ids in "
        "group order; **what SIR pools now**: `fsd.models.grouping.finish_groups` puts the copies in group "
        "order once per grouping, group correction's RoI points come sorted by RoI) and `shuffled` (ids in "
        "random order, what SIR pooled before). Every method reads the same layout. Read once = the faster "
        "of `x.sum()` and `x.amax(0)`. `scatter_amax` is the pooling SIR uses (value + gradient). Its paths: "
        "`numba gather` (inputs of at most 4 MiB, rows of 256 B or more, either layout: group by group over"
        " `Groups.order`, four rows per step into the group's output row, rows ahead prefetched), `numba "
        "segments` (other grouped rows: each group's contiguous rows max-reduced into its output row, one "
        "per step), `numba row scatter` (other shuffled rows: read in memory order, each max-accumulated "
        "into its group's output row, which stays in cache); without numba, on grouped rows with C <= 128 "
        "the sorted-segment block path (strided (N/B, B, C) `amax(1)` of the blocks inside one group, then "
        "a scatter of the block maxima and of the edge rows), else PyTorch's segment kernel "
        "(`scatter_reduce`). `scatter_max` also returns the argmax (numba: the max, then a pass for the "
        "first row attaining it; torch path: one more max pooling). fwd+bwd: forward and backward of "
        "`scatter_amax` (its own backward, the same on both paths) and of `torch.scatter_reduce` (PyTorch's"
        " backward), timed up to N x C = 2^23. "
        + (
            f"torch_scatter {torch_scatter.__version__} (`scatter_max`, built from source, CPU). "
            if torch_scatter is not None
            else "torch_scatter is not installed here (column n/a). "
        )
        + "Once per grouping, not included above: "
        f"`Groups.from_ids` (sort + counts) costs {t_groups:.3g} ms for the last shuffled row, and the block "
        f"plan, built on the first torch-path pooling of a grouped `Groups`, {t_plan:.3g} ms for the last "
        f"grouped row. Permuting that row's (N, C) features into group order (`sort_rows`) costs "
        f"{t_sort:.3g} ms, its (N, 8) inputs {t_sort_in:.3g} ms: permute the inputs once per grouping, as "
        "the grouping does, not features. "
        f"The run took {time.perf_counter() - t0:.0f} s; 1-minute load average "
        f"{load_start:.1f} at its start, {os.getloadavg()[0]:.1f} at its end."
    )
    return note + "\n\n" + table


# ------------------------------------------------------------------------------------- connected components
def voted_centres(n: int, rng: np.random.Generator) -> np.ndarray:
    """BEV votes: objects of ~40 votes spread 0.15 m around their centre, plus 20 % scattered votes."""
    n_obj = int(n * 0.8)
    side = 100.0 * (n / 100_000) ** 0.5  # keep the object density of 100k votes over 100 m x 100 m
    centres = rng.uniform(-side / 2, side / 2, (max(1, n_obj // 40), 2))
    votes = centres[rng.integers(0, len(centres), n_obj)] + rng.normal(0, 0.15, (n_obj, 2))
    noise = rng.uniform(-side / 2, side / 2, (n - n_obj, 2))
    return np.concatenate([votes, noise])


def scipy_ccl(p: np.ndarray, radius: float) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as scc
    from scipy.spatial import cKDTree

    n = len(p)
    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return scc(graph, directed=False)[1]


def av2_points() -> np.ndarray | None:
    import os

    shared = Path(os.environ.get("FSD_SHARED", Path(__file__).resolve().parents[2] / "shared"))
    sweeps = sorted(
        (shared / "data/av2/val/7fab2350-7eaf-3b7e-a39d-6937a4c1bede/sensors/lidar").glob("*.feather")
    )
    if not sweeps:
        return None
    import pyarrow.feather as feather

    t = feather.read_table(sweeps[0], columns=["x", "y", "z"])
    return np.stack([t[c].to_numpy().astype(np.float64) for c in "xyz"], 1)


def ccl(quick: bool) -> str:
    rng = np.random.default_rng(0)
    cases: list[tuple[str, np.ndarray, float]] = []
    for n in [10_000, 100_000] + ([] if quick else [1_000_000]):
        for radius in (0.6, 0.2):
            cases.append((f"voted centres BEV, {n // 1000}k", voted_centres(n, rng), radius))
    real = av2_points()
    if real is not None:
        cases.append((f"AV2 sweep 3D, {len(real) // 1000}k", real, 0.3))
        cases.append((f"AV2 sweep BEV, {len(real) // 1000}k", real[:, :2], 0.1))
    rows = []
    for name, p, radius in cases:
        repeat = 1 if len(p) >= 1_000_000 else 5
        pt = torch.from_numpy(p)
        ref = scipy_ccl(p, radius)
        ours = connected_components(pt, radius).numpy()
        same = bool(np.array_equal(ref, ours))  # scipy's labels are also in order of first appearance
        tm = timings_ms(
            {"scipy": lambda: scipy_ccl(p, radius), "ours": lambda: connected_components(pt, radius)},  # noqa: B023
            repeat,
            warmup=0,
        )
        (t_scipy, b_scipy), (t_ours, b_ours) = tm["scipy"], tm["ours"]
        rows.append(
            [name, radius, int(ref.max()) + 1, t_scipy, t_ours, t_scipy / t_ours, b_scipy / b_ours, same]
        )
        print("ccl", rows[-1], flush=True)
    table = markdown_table(
        [
            "points",
            "radius m",
            "components",
            "scipy ms",
            "ours ms",
            "speed-up (median)",
            "(min)",
            "identical partition",
        ],
        rows,
    )
    note = (
        "scipy = `cKDTree.query_pairs(r, output_type='ndarray')` + `csgraph.connected_components` (its "
        "fastest form). Ours (`fsd.ops.ccl`, pure torch with numpy's sort / search / nonzero on CPU): "
        "sub-cells of side r/sqrt(D) as graph nodes, neighbour runs from per-row prefix counts, a "
        "first-point test on every candidate cell pair, then exact box / point checks only for the pairs "
        "whose cells are still in different components, hooking + pointer jumping. Both sides take the "
        "same float64 points; partitions compared label for label."
    )
    return note + "\n\n" + table


# ------------------------------------------------------------------------------------ residual point probing
CELL = (0.25, 0.25, 0.4)
RANGE = (-75.2, -75.2, -2.0, 75.2, 75.2, 4.0)


def synthetic_frames(
    n: int, frames: int, rng: np.random.Generator
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """A static world (ground + structures) seen by frames moving 1 m/frame, plus moving objects."""
    ground = np.c_[rng.uniform(-75, 75, (3 * n // 4, 2)), rng.normal(-1.6, 0.05, 3 * n // 4)]
    walls = np.c_[rng.uniform(-75, 75, (n // 4, 2)), rng.uniform(-1.6, 3.5, n // 4)]
    world = np.concatenate([ground, walls])

    def frame(k: int) -> torch.Tensor:
        p = world[rng.integers(0, len(world), n)] + rng.normal(0, 0.03, (n, 3))
        movers = rng.uniform(-40, 40, (50, 2)) + np.array([2.0 * k, 0.0])  # 50 objects, 2 m/frame
        m = n // 20
        p[:m, :2] = movers[rng.integers(0, 50, m)] + rng.normal(0, 0.8, (m, 2))
        p[:m, 2] = rng.uniform(-1.5, 0.5, m)
        return torch.from_numpy(p).float()

    return frame(0), [frame(-k) for k in range(1, frames + 1)]


def kdtree_probe(cur: torch.Tensor, base: list[torch.Tensor]) -> np.ndarray:
    """KD-tree ball query on integer cell coordinates (base built once, current points queried)."""
    from scipy.spatial import cKDTree

    def cells(p: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array(RANGE[:3], dtype=np.float32)
        inv = np.array([1.0 / v for v in CELL], dtype=np.float32)
        g = np.floor((p.numpy() - lo) * inv)
        shape = np.round((np.array(RANGE[3:]) - np.array(RANGE[:3])) / np.array(CELL))
        return g, ((g >= 0) & (g < shape)).all(1)

    bc = [g[ok] for g, ok in map(cells, base)]
    cc, ok = cells(cur)
    dist, _ = cKDTree(np.concatenate(bc)).query(cc, k=1, distance_upper_bound=0.5)
    return ok & ~(dist < 0.5)


def dense_probe(cur: torch.Tensor, base: list[torch.Tensor]) -> torch.Tensor:
    """Dense bool occupancy grid over the whole range."""
    nx, ny, nz = (round((RANGE[i + 3] - RANGE[i]) / CELL[i]) for i in range(3))
    grid = torch.zeros(nx * ny * nz, dtype=torch.bool)
    for b in base:
        k, ok = cell_keys(b, CELL, RANGE)
        grid[k[ok]] = True
    k, ok = cell_keys(cur, CELL, RANGE)
    return ok & ~grid[k.clamp(min=0)]


def rpp(quick: bool) -> str:
    rng = np.random.default_rng(0)
    n = 50_000 if quick else 200_000
    cur, base = synthetic_frames(n, 5, rng)
    ours, info = residual_points_with_info(cur, base, CELL, RANGE)
    bits, binfo = residual_points_with_info(cur, base, CELL, RANGE, method="bitset")
    kd = kdtree_probe(cur, base)
    dense = dense_probe(cur, base)
    same = bool(np.array_equal(ours.numpy(), kd) and torch.equal(ours, dense) and torch.equal(ours, bits))
    tm = timings_ms(
        {
            "hash": lambda: residual_points_with_info(cur, base, CELL, RANGE),
            "bits": lambda: residual_points_with_info(cur, base, CELL, RANGE, method="bitset"),
            "dense": lambda: dense_probe(cur, base),
            "kd": lambda: kdtree_probe(cur, base),
        },
        5,
    )
    t_hash, t_bits, t_dense, t_kd = (tm[k][0] for k in ("hash", "bits", "dense", "kd"))
    b_hash, b_bits, b_dense, b_kd = (tm[k][1] for k in ("hash", "bits", "dense", "kd"))
    grid_bytes = int(np.prod([round((RANGE[i + 3] - RANGE[i]) / CELL[i]) for i in range(3)]))
    mib = info.memory_bytes / 2**20
    rows = [
        ["ours: hash table (load factor 0.5)", t_hash, t_kd / t_hash, b_kd / b_hash, mib, same],
        [
            "ours: bit-packed occupancy",
            t_bits,
            t_kd / t_bits,
            b_kd / b_bits,
            binfo.memory_bytes / 2**20,
            same,
        ],
        ["dense bool occupancy grid", t_dense, t_kd / t_dense, b_kd / b_dense, grid_bytes / 2**20, same],
        ["KD-tree (cKDTree on base cells, query current)", t_kd, 1.0, 1.0, float("nan"), same],
    ]
    print("rpp", rows, info, flush=True)
    headers = [
        "method",
        "ms (median)",
        "speed-up vs KD-tree (median)",
        "(min)",
        "table MiB",
        "identical output",
    ]
    table = markdown_table(headers, rows)
    note = (
        f"Current frame {n // 1000}k points, 5 base frames x {n // 1000}k points (float32, already in the "
        "current "
        f"frame), cell {CELL} m over range {RANGE}. Hash table: {info.num_base_keys} distinct keys in "
        f"{info.num_slots} slots (sized from the in-range base points, {sum(len(b) for b in base)} here, "
        "/ 0.5), "
        f"longest probe {info.max_probes}. Every time includes quantising all points."
    )
    return note + "\n\n" + table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="reduced grid (minutes -> seconds)")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--only", choices=["pooling", "ccl", "rpp"], action="append", help="run only these")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    only = set(args.only or ["pooling", "ccl", "rpp"])
    suffix = (
        f"\n\ntorch threads: {args.threads}{' (quick grid)' if args.quick else ''}. Times are medians of "
        "runs interleaved across methods; the (min) ratios use each method's fastest run. The machine is "
        "shared (2 cores, several jobs): medians of runs of a few ms include preemption, minima do not."
    )
    if "pooling" in only:
        write_section("dynamic pooling", pooling(args.quick) + suffix)
    if "ccl" in only:
        write_section("connected components", ccl(args.quick) + suffix)
    if "rpp" in only:
        write_section("residual point probing", rpp(args.quick) + suffix)


if __name__ == "__main__":
    main()
