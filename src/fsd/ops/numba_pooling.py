"""Dynamic max pooling as numba CPU kernels: the CPU path of :func:`fsd.ops.scatter.scatter_amax` (and of
:func:`fsd.ops.scatter.scatter_max`).

Optional: used on CPU float32 / float64 inputs when ``numba`` is importable (``pip install fsd[cpu-kernels]``)
and not switched off by ``FSD_DISABLE_NUMBA=1`` (or :func:`set_enabled`); otherwise the pure-torch paths of
``fsd.ops.scatter`` run, as the Triton kernel is optional on CUDA. Forward only: ``scatter_amax`` keeps its
own backward. One pass over the rows, the output rows hot in cache:

- inputs that fit in the caches (at most 4 MiB) with rows of at least 256 bytes, either layout: group by
  group over the rows of ``Groups.order``, four rows per step into the group's output row (a quarter of the
  output loads and stores), the rows a few steps ahead prefetched (shuffled rows are read in group order);
- other grouped rows (``Groups.sorted_rows``): group by group over its contiguous rows, one per step (the
  four-row step measured slower here from memory, 1.2-1.3x);
- other shuffled rows: row by row in memory order, each row max-accumulated into its group's output row
  (initialised -inf, 0 for empty groups). Reading the input sequentially keeps this near the read-once
  bound; PyTorch's segment kernel reads it in group order instead (2-5x slower on shuffled rows).

Empty groups pool to 0.

NaN propagates as in ``torch.amax`` (a group with a NaN pools to NaN; its bit pattern may differ). The
argmax of ``scatter_max`` is the lowest row attaining the maximum, -1 for empty groups and NaN maxima, as
on the torch path.

Measured on the 2-core AMD EPYC of docs/benchmarks.md, 1 thread (``parallel=False``: what runs and is
benchmarked here), the full call on the paper's appendix grid, by median: 1.2-1.4x ``x.sum()`` on inputs past
the caches, 1.4-2.0x on small ones, where a call's fixed cost (about 8 us of Python, output allocation and
dispatch) is most of it (2-3x by the fastest run); PyTorch's ``scatter_reduce`` takes 1.1-5x as long,
torch_scatter's CPU ``scatter_max`` 30-120x.

Compiled on first use (all dtypes at once, about 2 s per kernel) and cached on disk (``cache=True``: next
to this file, else numba's user-wide cache directory or ``NUMBA_CACHE_DIR``; where no cache directory is
writable the kernels are compiled in memory in each process). Importing numba takes about 2 s more:
``fsd.ops.scatter`` imports this module on its first CPU pooling, not at ``import fsd``.
"""

from __future__ import annotations

import importlib
import os
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import torch
from torch import Tensor

if TYPE_CHECKING:
    from fsd.ops.groups import Groups

_disabled = [os.environ.get("FSD_DISABLE_NUMBA", "") == "1"]

# Optional (pip install numba); imported as Any: the kernels are typed by numba, not by mypy. Not imported at
# all under FSD_DISABLE_NUMBA=1 (then set_enabled(True) has nothing to switch on), and a broken installation
# (numba's import can fail with other errors than ImportError, e.g. a numpy it does not support) only warns:
# an optional kernel must not stop the torch path.
numba: Any = None
np: Any
if not _disabled[0]:
    try:
        numba = importlib.import_module("numba")
        np = importlib.import_module("numpy")
        _cgutils: Any = importlib.import_module("numba.core.cgutils")
        _types: Any = importlib.import_module("numba.core.types")
        _intrinsic: Any = importlib.import_module("numba.extending").intrinsic
        _ir: Any = importlib.import_module("llvmlite.ir")
    except ImportError:  # pragma: no cover - depends on the installation
        numba = None
    except Exception as err:  # noqa: BLE001  # pragma: no cover - a broken installation
        numba = None
        warnings.warn(f"numba failed to import ({err!r}); max pooling uses the torch path", stacklevel=2)

_failed: list[str] = []  # the first kernel error: the kernels are then not tried again in this process
_DTYPES = (torch.float32, torch.float64)
_ARGMAX_MAX_ROWS = 2**31 - 1  # the argmax pass counts rows in int32
_OPTS = {"nogil": True, "boundscheck": False, "error_model": "numpy"}
# Inputs up to this size take the four-row gather kernel (in the caches: L2 + L3 hold 9 MiB here); larger
# ones the one-row kernels, measured 1.2-1.5x faster from memory (the gather kernel's random reads of
# shuffled rows, and four interleaved row streams of grouped ones, defeat the hardware prefetcher there).
_GATHER_MAX_BYTES = 4 << 20
# ... and rows of at least this many bytes: shorter rows (C < 64 in float32) are cheaper read in memory order
# (measured 1.1-3x at C = 1-32: the prefetch and the indirection through ``order`` cost more than a row).
_GATHER_MIN_ROW_BYTES = 256
_PREFETCH_ROWS = 16  # how far ahead in ``Groups.order`` the gather kernel prefetches


def _jit_cached(fn: Any) -> Any:
    """``numba.njit`` with an on-disk cache where numba finds a writable cache directory."""
    try:
        return numba.njit(cache=True, **_OPTS)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available" (read-only install, no home)
        return numba.njit(**_OPTS)(fn)


if numba is not None:  # pragma: no cover - compiled by numba: coverage never sees these lines run
    # The entry points take raw addresses and sizes (Python ints) instead of numpy views of the tensors:
    # ``Tensor.numpy()`` and ``torch.from_numpy`` cost 2-3 us each here, a third of a 533 x 64 pooling.
    # The callers pass contiguous tensors that outlive the call and sizes checked against them, and the
    # kernels check the group ids / offsets they index with (bounds checks are off).

    @_intrinsic
    def _ptr(typingctx: Any, addr: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], _cgutils.voidptr_t)

        return _types.voidptr(addr), codegen

    @_intrinsic
    def _nanmax(typingctx: Any, acc: Any, v: Any) -> Any:
        """max(acc, v) of two floats of one type, NaN if either is NaN (as ``torch.amax``), in 3 vector ops:
        ``maxps(v, acc)`` (acc where unordered: a NaN acc stays) OR'ed with the all-ones mask of ``v != v``
        (a NaN v turns the result into a NaN, the all-ones bit pattern). ``np.maximum`` takes 6 (3 compares,
        3 blends) and ran 1.3-1.7x slower; a select between v and the loaded acc is turned by LLVM into a
        masked store (``vmaskmovps``), slower still on AMD."""
        if acc != v or not isinstance(acc, _types.Float):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            a, x = args
            as_int = _ir.IntType(acc.bitwidth)
            m = builder.select(builder.fcmp_ordered(">", x, a), x, a)
            nan = builder.sext(builder.fcmp_unordered("uno", x, x), as_int)
            return builder.bitcast(builder.or_(builder.bitcast(m, as_int), nan), x.type)

        return acc(acc, v), codegen

    @_intrinsic
    def _nanmax5(typingctx: Any, acc: Any, x0: Any, x1: Any, x2: Any, x3: Any) -> Any:
        """max(acc, x0, x1, x2, x3) of five floats of one type, NaN if any is NaN, in 8 vector ops where
        four :func:`_nanmax` take 12: plain maxima (``maxps``; the running ``acc`` as the operand returned
        when unordered, so a NaN acc stays) OR'ed with the all-ones masks of two pairwise unordered compares
        (``cmpunordps(x0, x1)`` is set where either is NaN). In cache the pooling is bound by these ops."""
        if not isinstance(acc, _types.Float) or any(v != acc for v in (x0, x1, x2, x3)):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            a, v0, v1, v2, v3 = args
            as_int = _ir.IntType(acc.bitwidth)

            def vmax(u: Any, w: Any) -> Any:  # u if u > w, else w (w where unordered)
                return builder.select(builder.fcmp_ordered(">", u, w), u, w)

            top = vmax(vmax(v0, v1), vmax(v2, v3))
            m = vmax(top, a)
            nan = builder.or_(
                builder.sext(builder.fcmp_unordered("uno", v0, v1), as_int),
                builder.sext(builder.fcmp_unordered("uno", v2, v3), as_int),
            )
            return builder.bitcast(builder.or_(builder.bitcast(m, as_int), nan), v0.type)

        return acc(acc, x0, x1, x2, x3), codegen

    @_intrinsic
    def _prefetch_row(typingctx: Any, x: Any, row: Any) -> Any:
        """Prefetch the first 256 bytes of row ``row`` of the C-contiguous 2-D array ``x`` (the hardware
        prefetcher follows a longer row once it is read; a prefetch never faults, past the end neither)."""

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            arr = context.make_array(signature.args[0])(context, builder, args[0])
            base = builder.bitcast(arr.data, _cgutils.voidptr_t)
            start = builder.gep(base, [builder.mul(args[1], builder.extract_value(arr.strides, 0))])
            i32 = _ir.IntType(32)
            fnty = _ir.FunctionType(_ir.VoidType(), [_cgutils.voidptr_t, i32, i32, i32])
            fn = _cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
            read, keep, data = _ir.Constant(i32, 0), _ir.Constant(i32, 3), _ir.Constant(i32, 1)
            for line in range(4):
                addr = builder.gep(start, [_ir.Constant(_ir.IntType(64), 64 * line)])
                builder.call(fn, [addr, read, keep, data])
            return context.get_dummy_value()

        return _types.none(x, row), codegen

    @numba.njit(**_OPTS)
    def _is_split(offsets: Any, m: int, n: int) -> bool:
        # Whether offsets (M + 1,) is a non-decreasing split of [0, N] into M segments.
        if m and (offsets[0] != 0 or offsets[m] != n):
            return False
        for g in range(m):
            if offsets[g + 1] < offsets[g]:
                return False
        return True

    @numba.njit(**_OPTS)
    def _gather_body(x: Any, order: Any, offsets: Any, out: Any) -> int:
        # x (N, C) in any order, order (N,) the rows group by group (checked in [0, N) by _index),
        # offsets (M + 1,) -> out (M, C); 0 for empty groups. Four rows per step, one load and store of
        # the output row per step (the first step only stores); a group's last step repeats its last row
        # where fewer than four are left (the max is idempotent), so a group of up to 4 rows is one pass. The
        # rows _PREFETCH_ROWS positions ahead in ``order`` are prefetched (shuffled rows are random reads).
        # Returns -1 on offsets that are not a non-decreasing split of [0, N].
        m, c = out.shape
        n = x.shape[0]
        ahead = _PREFETCH_ROWS
        if not _is_split(offsets, m, n):
            return -1
        for g in range(m):
            a = offsets[g]
            b = offsets[g + 1]
            if a == b:
                out[g, :] = 0.0
                continue
            last = b - 1
            r0, r1 = order[a], order[min(a + 1, last)]
            r2, r3 = order[min(a + 2, last)], order[min(a + 3, last)]
            for j in range(c):
                out[g, j] = _nanmax5(x[r0, j], x[r1, j], x[r1, j], x[r2, j], x[r3, j])
            for p in range(a + 4, b, 4):
                if p + ahead + 4 <= n:
                    for k in range(4):
                        _prefetch_row(x, order[p + ahead + k])
                r0, r1 = order[p], order[min(p + 1, last)]
                r2, r3 = order[min(p + 2, last)], order[min(p + 3, last)]
                for j in range(c):
                    out[g, j] = _nanmax5(out[g, j], x[r0, j], x[r1, j], x[r2, j], x[r3, j])
        return 0

    @numba.njit(**_OPTS)
    def _segment_body(x: Any, offsets: Any, out: Any) -> int:
        # x (N, C) in group order, offsets (M + 1,) -> out (M, C); 0 for empty groups. 2-D indexing, no row
        # views (a view costs a reference-count update per row). Returns -1 on offsets that are not a
        # non-decreasing split of [0, N].
        m, c = out.shape
        if not _is_split(offsets, m, x.shape[0]):
            return -1
        for g in range(m):
            a = offsets[g]
            b = offsets[g + 1]
            if a == b:
                out[g, :] = 0.0
                continue
            for j in range(c):
                out[g, j] = x[a, j]
            for p in range(a + 1, b):
                for j in range(c):
                    out[g, j] = _nanmax(out[g, j], x[p, j])
        return 0

    @numba.njit(**_OPTS)
    def _scatter_body(x: Any, ids: Any, counts: Any, out: Any) -> int:
        # x (N, C) in any order, ids (N,), counts (M,) -> out (M, C); 0 for empty groups. Rows in memory
        # order, each max-accumulated into its group's row. Returns -1 on an id outside [0, M).
        m, c = out.shape
        for g in range(m):
            start = -np.inf if counts[g] > 0 else 0.0
            for j in range(c):
                out[g, j] = start
        for i in range(x.shape[0]):
            g = ids[i]
            if g < 0 or g >= m:
                return -1
            for j in range(c):
                out[g, j] = _nanmax(out[g, j], x[i, j])
        return 0

    @numba.njit(**_OPTS)
    def _argmax_body(x: Any, ids: Any, out: Any, arg: Any, none: Any) -> int:
        # x (N, C), ids (N,), out (M, C) the group maxima -> arg (M, C) int64: the lowest row attaining the
        # maximum, -1 for empty groups and NaN maxima (NaN equals nothing); -1 returned on an id outside
        # [0, M). Branch-free in the inner loop:
        # the running minimum of ``i`` over the hits, in int32 lanes as wide as float32's (N < 2**31).
        # ``none`` (2**31 - 1, the value of a miss) comes from Python: as a constant LLVM proves that a miss
        # leaves the minimum as it is and turns the update into a masked store, 2.5x slower.
        m, c = out.shape
        first = np.full((m, c), none, np.int32)
        for i in range(x.shape[0]):
            g = ids[i]
            if g < 0 or g >= m:
                return -1
            row = np.int32(i)
            for j in range(c):
                hit = x[i, j] == out[g, j]
                first[g, j] = min(first[g, j], row if hit else none)
        for g in range(m):
            for j in range(c):
                arg[g, j] = -1 if first[g, j] == none else first[g, j]
        return 0

    # One compiled entry point per kernel for both dtypes (``wide``: float64): the addresses carry no type.
    @_jit_cached
    def _segment_amax(xp: int, n: int, c: int, offp: int, m: int, outp: int, wide: bool) -> int:
        off = numba.carray(_ptr(offp), (m + 1,), np.int64)
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            return _segment_body(x64, off, numba.carray(_ptr(outp), (m, c), np.float64))
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        return _segment_body(x32, off, numba.carray(_ptr(outp), (m, c), np.float32))

    @_jit_cached
    def _scatter_amax(xp: int, n: int, c: int, idp: int, cntp: int, m: int, outp: int, wide: bool) -> int:
        ids = numba.carray(_ptr(idp), (n,), np.int64)
        cnt = numba.carray(_ptr(cntp), (m,), np.int64)
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            return _scatter_body(x64, ids, cnt, numba.carray(_ptr(outp), (m, c), np.float64))
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        return _scatter_body(x32, ids, cnt, numba.carray(_ptr(outp), (m, c), np.float32))

    @_jit_cached
    def _gather_amax(xp: int, n: int, c: int, orderp: int, offp: int, m: int, outp: int, wide: bool) -> int:
        order = numba.carray(_ptr(orderp), (n,), np.int64)
        off = numba.carray(_ptr(offp), (m + 1,), np.int64)
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            return _gather_body(x64, order, off, numba.carray(_ptr(outp), (m, c), np.float64))
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        return _gather_body(x32, order, off, numba.carray(_ptr(outp), (m, c), np.float32))

    @_jit_cached
    def _max_argmax_kernel(
        xp: int,
        n: int,
        c: int,
        idp: int,
        cntp: int,
        offp: int,
        m: int,
        outp: int,
        argp: int,
        wide: bool,
        grouped: bool,
        none: int,
    ) -> int:
        # The max as in the two kernels above (``grouped``: by segments), then the argmax pass.
        ids = numba.carray(_ptr(idp), (n,), np.int64)
        cnt = numba.carray(_ptr(cntp), (m,), np.int64)
        off = numba.carray(_ptr(offp), (m + 1,), np.int64)
        arg = numba.carray(_ptr(argp), (m, c), np.int64)
        miss = np.int32(none)
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            out64 = numba.carray(_ptr(outp), (m, c), np.float64)
            err = _segment_body(x64, off, out64) if grouped else _scatter_body(x64, ids, cnt, out64)
            return err if err else _argmax_body(x64, ids, out64, arg, miss)
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        out32 = numba.carray(_ptr(outp), (m, c), np.float32)
        err = _segment_body(x32, off, out32) if grouped else _scatter_body(x32, ids, cnt, out32)
        return err if err else _argmax_body(x32, ids, out32, arg, miss)


def available() -> bool:
    """Whether the kernels can run: numba importable, not switched off (``FSD_DISABLE_NUMBA=1`` or
    :func:`set_enabled`), no earlier kernel failure in this process."""
    return numba is not None and not _disabled[0] and not _failed


# available(), kept up to date by set_enabled and _failure: the one flag the pooling hot path reads.
_active = [available()]


def set_enabled(enabled: bool) -> None:
    """Switch the kernels on or off for this process (the benchmarks time both paths side by side). Under
    ``FSD_DISABLE_NUMBA=1`` numba is never imported and this cannot switch them on."""
    _disabled[0] = not enabled
    _active[0] = available()


# The kernels run on one thread. With more torch threads, PyTorch's parallel sorted-segment kernels beat
# them on grouped rows from about 3M elements (2 threads, measured: 1.0x at 3.7M, 1.2-1.5x at 15-36M elements;
# 0.75x at 0.36M); on shuffled rows the kernels stay ahead (0.35-0.95x). Grouped rows from this many
# elements then take the torch path when torch has several threads.
_GROUPED_THREADED_TORCH_FROM = 1 << 21


def use_for(values: Tensor, groups: Groups | None = None) -> bool:
    """Whether ``fsd.ops.scatter``'s max pooling of ``values`` (over ``groups``, when given) runs the
    kernels: float32 / float64 on CPU, numba available, and not large grouped rows with several torch
    threads."""
    if not (values.is_cpu and values.dtype in _DTYPES and available()):
        return False
    return groups is None or not _threaded_torch_is_faster(groups.sorted_rows, values.numel())


def kernel_for(values: Tensor, groups: Groups) -> str | None:
    """Which kernel max-pools ``values`` over ``groups`` (the rule of the pooling hot path): ``"gather"``
    (inputs of at most 4 MiB with rows of at least 256 bytes), ``"segments"`` (other grouped rows),
    ``"row scatter"`` (other shuffled rows), or None where the torch path runs (see :func:`use_for`)."""
    if not use_for(values, groups):
        return None
    row_bytes = (values.shape[1] if values.dim() == 2 else 1) * values.element_size()
    if _gathers(values.shape[0], row_bytes):
        return "gather"
    return "segments" if groups.sorted_rows else "row scatter"


def _gathers(rows: int, row_bytes: int) -> bool:
    """Whether (rows, row_bytes) inputs take the gather kernel: in cache, and rows long enough."""
    return rows * row_bytes <= _GATHER_MAX_BYTES and row_bytes >= _GATHER_MIN_ROW_BYTES


def _threaded_torch_is_faster(sorted_rows: bool, elements: int) -> bool:
    """Whether PyTorch's parallel kernel beats the kernels on these rows (grouped, large, several threads)."""
    return sorted_rows and elements >= _GROUPED_THREADED_TORCH_FROM and torch.get_num_threads() > 1


@dataclass(frozen=True)
class _Index:
    """The groups' contiguous int64 index tensors that the kernels read and their addresses, cached on the
    ``Groups`` (which keeps the tensors alive while their addresses are used)."""

    tensors: tuple[Tensor, Tensor, Tensor, Tensor]  # offsets (M + 1,), ids (N,), counts (M,), order (N,)
    offsets: int
    ids: int
    counts: int
    order: int
    num_rows: int  # N
    num_groups: int  # M
    sorted_rows: bool


def _index(groups: Groups) -> _Index:
    index = groups._cache.get("numba_index")
    if not isinstance(index, _Index):
        t = tuple(x.contiguous() for x in (groups.offsets, groups.ids, groups.counts, groups.order))
        n, m = groups.ids.shape[0], groups.num_groups
        # Once per Groups: the kernels read these through raw addresses with the sizes below.
        if any(x.dtype != torch.int64 or x.device.type != "cpu" for x in t) or (
            t[0].shape != (m + 1,) or t[1].shape != (n,) or t[2].shape != (m,) or t[3].shape != (n,)
        ):
            raise ValueError(
                f"numba max pooling: groups need int64 CPU offsets ({m + 1},), ids ({n},), counts ({m},), "
                f"order ({n},), got {[(tuple(x.shape), x.dtype) for x in t]}"
            )
        # The gather kernel reads rows at ``order`` unchecked: checked here, once.
        if n and not (0 <= int(t[3].min()) and int(t[3].max()) < n):
            raise ValueError(f"numba max pooling: groups' order has rows out of range for {n} rows")
        ptrs = (t[0].data_ptr(), t[1].data_ptr(), t[2].data_ptr(), t[3].data_ptr())
        index = _Index((t[0], t[1], t[2], t[3]), *ptrs, n, m, groups.sorted_rows)
        groups._cache["numba_index"] = index
    return index


def _check(values: Tensor, groups: Groups, op: str) -> None:
    if not isinstance(values, Tensor) or not values.is_cpu or values.dtype not in _DTYPES:
        raise ValueError(
            f"{op}: values must be a float32 / float64 CPU tensor, got "
            f"{getattr(values, 'dtype', type(values))} on {getattr(values, 'device', None)}"
        )
    if values.dim() not in (1, 2) or values.shape[0] != groups.ids.shape[0]:
        raise ValueError(
            f"{op}: values must be (N, C) or (N,) with N = {groups.ids.shape[0]} rows of the groups, got "
            f"{tuple(values.shape)}"
        )
    if numba is None:
        raise RuntimeError(f"{op}: numba is not installed (pip install numba)")


def _amax(values: Tensor, groups: Groups) -> Tensor:
    # values checked by the caller: (N, C) or (N,) float32 / float64 on CPU, N = len(ids).
    if values.dim() == 1:
        return _amax(values.unsqueeze(1), groups).squeeze(1)
    v = values if values.is_contiguous() else values.contiguous()
    n, c = v.shape
    return _amax_kernel(v, n, c, v.dtype is torch.float64, _index(groups))


def _amax_kernel(v: Tensor, n: int, c: int, wide: bool, index: _Index) -> Tensor:
    """The kernel call: v (N, C) = (n, c) contiguous, float64 if ``wide`` else float32, on CPU, with
    N = index.num_rows (the shape and dtype passed in: the hot path has read them already)."""
    m = index.num_groups
    out = v.new_empty(m, c)  # plain ints, no dtype keyword: each costs about 1 us here
    if _gathers(n, c * (8 if wide else 4)):
        err = _gather_amax(v.data_ptr(), n, c, index.order, index.offsets, m, out.data_ptr(), wide)
    elif index.sorted_rows:
        err = _segment_amax(v.data_ptr(), n, c, index.offsets, m, out.data_ptr(), wide)
    else:
        err = _scatter_amax(v.data_ptr(), n, c, index.ids, index.counts, m, out.data_ptr(), wide)
    if err:
        raise ValueError(f"numba max pooling: group ids / offsets out of range for {m} groups and {n} rows")
    return out


def _max_argmax(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor]:
    two_d = values.dim() == 2
    v = values if two_d else values.unsqueeze(1)
    if not v.is_contiguous():
        v = v.contiguous()
    n, c = v.shape
    m = groups.num_groups
    out = v.new_empty(m, c)
    arg = torch.empty(m, c, dtype=torch.int64)
    ix = _index(groups)
    ptrs = (v.data_ptr(), n, c, ix.ids, ix.counts, ix.offsets, m, out.data_ptr(), arg.data_ptr())
    if _max_argmax_kernel(*ptrs, v.dtype is torch.float64, groups.sorted_rows, _ARGMAX_MAX_ROWS):
        raise ValueError(f"numba max pooling: group ids / offsets out of range for {m} groups and {n} rows")
    return (out, arg) if two_d else (out.squeeze(1), arg.squeeze(1))


def numba_amax(values: Tensor, groups: Groups) -> Tensor:
    """Per-group maximum: values (N, C) or (N,) float32 / float64 on CPU -> (M, C) or (M,); 0 for empty
    groups, NaN where a group has a NaN (as ``torch.amax``). No autograd (``scatter_amax`` adds its own).

    Equal to ``torch.zeros(M, C).scatter_reduce_(0, ids, values, "amax", include_self=False)``.
    """
    _check(values, groups, "numba_amax")
    return _amax(values, groups)


def numba_max_argmax(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor]:
    """Per-group maximum and its first argmax: values (N, C) or (N,) float32 / float64 on CPU -> pooled
    (M, C) or (M,) (0 for empty groups, NaN where a group has a NaN) and argmax of the same shape, int64:
    the lowest row index attaining the maximum, -1 for empty groups and NaN maxima (what
    ``fsd.ops.scatter.scatter_max`` returns). No autograd."""
    _check(values, groups, "numba_max_argmax")
    if values.shape[0] >= _ARGMAX_MAX_ROWS:
        raise ValueError(f"numba_max_argmax: at most {_ARGMAX_MAX_ROWS - 1} rows, got {values.shape[0]}")
    return _max_argmax(values, groups)


def _failure(err: Exception) -> None:
    _failed.append(repr(err))
    _active[0] = False
    warnings.warn(f"numba max pooling failed ({err!r}); using the torch path", stacklevel=3)


def try_numba_amax(values: Tensor, groups: Groups) -> Tensor | None:
    """:func:`numba_amax` where :func:`use_for` allows it, else None (the caller's torch path runs).

    For ``fsd.ops.scatter``, which has checked the shapes: values (N, C) or (N,) floating point, N =
    len(ids) > 0. A compile or run error (an unsupported numba / numpy version) warns once and switches the
    kernels off for the process instead of stopping a training run; bad group ids stay a ValueError.
    """
    # The hot path of every SIR layer in inference, each check inline and read once: calls on a few hundred
    # rows take about 10 us, a tensor attribute read 0.2-0.4 us, a Python call 0.1 us.
    if not _active[0]:
        return None
    dtype = values.dtype
    if (dtype is not torch.float32 and dtype is not torch.float64) or not values.is_cpu:
        return None
    index = cast(_Index, groups._cache.get("numba_index") or _index(groups))
    shape = values.shape
    try:
        plain = len(shape) == 2 and values.is_contiguous()  # (N, C) contiguous: the kernel takes it as is
        if _threaded_torch_is_faster(index.sorted_rows, shape[0] * shape[1] if plain else values.numel()):
            return None
        if not plain:
            return _amax(values, groups)
        n, c = shape
        return _amax_kernel(values, n, c, dtype is torch.float64, index)
    except ValueError:
        raise
    except Exception as err:  # noqa: BLE001 - numba's typing / lowering errors have no common base class
        _failure(err)
        return None


def try_numba_max_argmax(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor] | None:
    """:func:`numba_max_argmax` where :func:`use_for` allows it, else None (as :func:`try_numba_amax`)."""
    if not use_for(values) or values.shape[0] >= _ARGMAX_MAX_ROWS:
        return None
    try:
        return _max_argmax(values, groups)
    except ValueError:
        raise
    except Exception as err:  # noqa: BLE001
        _failure(err)
        return None
