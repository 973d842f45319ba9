"""Dynamic max pooling as numba CPU kernels: the CPU path of :func:`fsd.ops.scatter.scatter_amax` (and of
:func:`fsd.ops.scatter.scatter_max`'s argmax).

Optional: used on CPU float32 / float64 inputs when ``numba`` is importable (``pip install fsd[cpu-kernels]``)
and not switched off by ``FSD_DISABLE_NUMBA=1``; otherwise the pure-torch paths of ``fsd.ops.scatter`` run,
as the Triton kernel is optional on CUDA. One pass over the rows, in memory order, with the output rows hot
in cache:

- grouped rows (``Groups.sorted_rows``): group by group over its contiguous segment of rows, each output
  row written once (empty groups written 0 there too);
- shuffled rows: row by row in memory order, each row max-accumulated into the output row of its group
  (the output, M x C, is initialised -inf for non-empty groups and 0 for empty ones first). Reading the
  input sequentially is what makes this near the read-once bound; PyTorch's segment kernel reads it in
  group order instead (2-4x slower on shuffled rows).

The max is ``np.maximum`` (NaN propagates, as in ``torch.amax``; numba vectorises it with AVX blends).
Measured on the 2-core AMD EPYC of docs/benchmarks.md with 1 thread: the kernels run at about 1.3-1.4x
``x.sum()`` on inputs past the caches and about 3x on cache-resident ones with C = 64 (the per-row loop
overhead of a 64-float row), against 2.5-7x for PyTorch's segment kernel. ``parallel=False``: one thread
is what runs here and what is benchmarked.

Compiled on first use per dtype (about a second each) and cached on disk (``cache=True``: next to this file,
else numba's user-wide cache directory or ``NUMBA_CACHE_DIR``; without a usable cache directory the kernels
are compiled in memory each process).
"""

from __future__ import annotations

import importlib
import os
import warnings
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

if TYPE_CHECKING:
    from fsd.ops.scatter import Groups

# Optional (pip install numba); imported as Any: the kernels are typed by numba, not by mypy.
numba: Any
np: Any
try:
    numba = importlib.import_module("numba")
    np = importlib.import_module("numpy")
    _cgutils: Any = importlib.import_module("numba.core.cgutils")
    _types: Any = importlib.import_module("numba.core.types")
    _intrinsic: Any = importlib.import_module("numba.extending").intrinsic
except ImportError:  # pragma: no cover - depends on the installation
    numba = None

_disabled = [os.environ.get("FSD_DISABLE_NUMBA", "") == "1"]
_failed: list[str] = []  # the first kernel error: the kernels are then not tried again in this process
_DTYPES = (torch.float32, torch.float64)
_OPTS = {"nogil": True, "boundscheck": False, "error_model": "numpy"}


def _jit_cached(fn: Any) -> Any:
    """``numba.njit`` with an on-disk cache where numba finds a writable cache directory."""
    try:
        return numba.njit(cache=True, **_OPTS)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available" (read-only install, no home)
        return numba.njit(**_OPTS)(fn)


if numba is not None:
    # The entry points take raw addresses and sizes (Python ints) instead of numpy views of the tensors:
    # ``Tensor.numpy()`` and ``torch.from_numpy`` cost 2-3 us each here, a third of a 533 x 64 pooling.
    # The callers pass contiguous tensors that outlive the call and sizes checked against them, and the
    # kernels check the group ids / offsets they index with (bounds checks are off).

    @_intrinsic
    def _ptr(typingctx: Any, addr: Any) -> Any:  # pragma: no cover - compiled by numba
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], _cgutils.voidptr_t)

        return _types.voidptr(addr), codegen

    @numba.njit(**_OPTS)
    def _segment_body(x: Any, offsets: Any, out: Any) -> int:  # pragma: no cover - compiled by numba
        # x (N, C) in group order, offsets (M + 1,) -> out (M, C); 0 for empty groups. 2-D indexing, no row
        # views (a view costs a reference-count update per row). Returns -1 on offsets that are not a
        # non-decreasing split of [0, N].
        m, c = out.shape
        n = x.shape[0]
        if m and (offsets[0] != 0 or offsets[m] != n):
            return -1
        for g in range(m):
            a = offsets[g]
            b = offsets[g + 1]
            if b < a or b > n:
                return -1
            if a == b:
                for j in range(c):
                    out[g, j] = 0.0
                continue
            for j in range(c):
                out[g, j] = x[a, j]
            for p in range(a + 1, b):
                for j in range(c):
                    out[g, j] = np.maximum(out[g, j], x[p, j])
        return 0

    @numba.njit(**_OPTS)
    def _scatter_body(x: Any, ids: Any, counts: Any, out: Any) -> int:  # pragma: no cover - numba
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
                out[g, j] = np.maximum(out[g, j], x[i, j])
        return 0

    @numba.njit(**_OPTS)
    def _argmax_body(x: Any, ids: Any, out: Any, arg: Any) -> int:  # pragma: no cover - numba
        # x (N, C), ids (N,) -> out (M, C) max (0 for empty groups, NaN where a group has a NaN) and arg
        # (M, C) the lowest row attaining it (rows in increasing order, only a strictly greater value moves
        # it), -1 for empty groups and NaN maxima. Returns -1 on an id outside [0, M).
        m, c = out.shape
        for g in range(m):
            for j in range(c):
                out[g, j] = 0.0
                arg[g, j] = -1
        for i in range(x.shape[0]):
            g = ids[i]
            if g < 0 or g >= m:
                return -1
            for j in range(c):
                v = x[i, j]
                if arg[g, j] < 0 or v > out[g, j]:
                    out[g, j] = v
                    arg[g, j] = i
                elif v != v:
                    out[g, j] = v  # NaN sticks: nothing compares greater than it afterwards
        for g in range(m):
            for j in range(c):
                if out[g, j] != out[g, j]:
                    arg[g, j] = -1
        return 0

    # One compiled entry point per kernel for both dtypes (``wide``: float64): the addresses carry no type.
    @_jit_cached
    def _segment_amax(xp: int, n: int, c: int, offp: int, m: int, outp: int, wide: bool) -> int:
        off = numba.carray(_ptr(offp), (m + 1,), np.int64)  # pragma: no cover - compiled by numba
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            return _segment_body(x64, off, numba.carray(_ptr(outp), (m, c), np.float64))
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        return _segment_body(x32, off, numba.carray(_ptr(outp), (m, c), np.float32))

    @_jit_cached
    def _scatter_amax(xp: int, n: int, c: int, idp: int, cntp: int, m: int, outp: int, wide: bool) -> int:
        ids = numba.carray(_ptr(idp), (n,), np.int64)  # pragma: no cover - compiled by numba
        cnt = numba.carray(_ptr(cntp), (m,), np.int64)
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            return _scatter_body(x64, ids, cnt, numba.carray(_ptr(outp), (m, c), np.float64))
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        return _scatter_body(x32, ids, cnt, numba.carray(_ptr(outp), (m, c), np.float32))

    @_jit_cached
    def _scatter_argmax(xp: int, n: int, c: int, idp: int, m: int, outp: int, argp: int, wide: bool) -> int:
        ids = numba.carray(_ptr(idp), (n,), np.int64)  # pragma: no cover - compiled by numba
        arg = numba.carray(_ptr(argp), (m, c), np.int64)
        if wide:
            x64 = numba.carray(_ptr(xp), (n, c), np.float64)
            return _argmax_body(x64, ids, numba.carray(_ptr(outp), (m, c), np.float64), arg)
        x32 = numba.carray(_ptr(xp), (n, c), np.float32)
        return _argmax_body(x32, ids, numba.carray(_ptr(outp), (m, c), np.float32), arg)


def available() -> bool:
    """Whether the kernels can run: numba importable, not switched off (``FSD_DISABLE_NUMBA=1`` or
    :func:`set_enabled`), no earlier kernel failure in this process."""
    return numba is not None and not _disabled[0] and not _failed


def set_enabled(enabled: bool) -> None:
    """Switch the kernels on or off for this process (the benchmarks time both paths side by side)."""
    _disabled[0] = not enabled


def use_for(values: Tensor) -> bool:
    """Whether ``fsd.ops.scatter`` pools ``values`` with the kernels: float32 / float64 on CPU, numba
    available."""
    return values.is_cpu and values.dtype in _DTYPES and available()


def _index(groups: Groups) -> tuple[Tensor, Tensor, Tensor]:
    """The groups' contiguous int64 (offsets, ids, counts) that the kernels read, cached on the ``Groups``
    (which keeps them alive while their addresses are used)."""
    index = groups._cache.get("numba_index")
    if not isinstance(index, tuple):
        index = (groups.offsets.contiguous(), groups.ids.contiguous(), groups.counts.contiguous())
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
    v = values if values.dim() == 2 else values.unsqueeze(1)
    if not v.is_contiguous():
        v = v.contiguous()
    n, c = v.shape
    m = groups.num_groups
    out = v.new_empty(m, c)  # no autograd here: new_empty never requires grad, data_ptr needs no detach
    offsets, ids, counts = _index(groups)
    wide = v.dtype == torch.float64
    if groups.sorted_rows:
        err = _segment_amax(v.data_ptr(), n, c, offsets.data_ptr(), m, out.data_ptr(), wide)
    else:
        err = _scatter_amax(v.data_ptr(), n, c, ids.data_ptr(), counts.data_ptr(), m, out.data_ptr(), wide)
    if err:
        raise ValueError(f"numba max pooling: group ids / offsets out of range for {m} groups and {n} rows")
    return out if values.dim() == 2 else out.squeeze(1)


def _max_argmax(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor]:
    v = values if values.dim() == 2 else values.unsqueeze(1)
    if not v.is_contiguous():
        v = v.contiguous()
    n, c = v.shape
    m = groups.num_groups
    out = v.new_empty(m, c)
    arg = torch.empty(m, c, dtype=torch.int64)
    ids = _index(groups)[1]
    wide = v.dtype == torch.float64
    if _scatter_argmax(v.data_ptr(), n, c, ids.data_ptr(), m, out.data_ptr(), arg.data_ptr(), wide):
        raise ValueError(f"numba max pooling: group ids out of range for {m} groups")
    if values.dim() == 1:
        return out.squeeze(1), arg.squeeze(1)
    return out, arg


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
    return _max_argmax(values, groups)


def _failure(err: Exception) -> None:
    _failed.append(repr(err))
    warnings.warn(f"numba max pooling failed ({err!r}); using the torch path", stacklevel=3)


def try_numba_amax(values: Tensor, groups: Groups) -> Tensor | None:
    """:func:`numba_amax` where :func:`use_for` allows it, else None (the caller's torch path runs).

    For ``fsd.ops.scatter``, which has checked the shapes (O(1) here: this runs in every SIR layer). A
    compile or run error (an unsupported numba / numpy version) warns once and switches the kernels off for
    the process instead of stopping a training run; bad group ids stay a ValueError.
    """
    if _disabled[0] or _failed or numba is None or values.dtype not in _DTYPES or not values.is_cpu:
        return None
    try:
        return _amax(values, groups)
    except ValueError:
        raise
    except Exception as err:  # noqa: BLE001 - numba's typing / lowering errors have no common base class
        _failure(err)
        return None


def try_numba_max_argmax(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor] | None:
    """:func:`numba_max_argmax` where :func:`use_for` allows it, else None (as :func:`try_numba_amax`)."""
    if not use_for(values):
        return None
    try:
        return _max_argmax(values, groups)
    except ValueError:
        raise
    except Exception as err:  # noqa: BLE001
        _failure(err)
        return None
