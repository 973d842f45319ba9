"""Residual point probing (FSD++): current-frame points whose cell no base frame occupies.

Cells are quantized over ``point_range`` with ``cell_size``; a cell's key is ``x * (ny * nz) + y * nz + z``
(the release's packing). Base keys go into a hash table with open addressing and double hashing, sized from
the actual number of base keys and a load factor (the release sizes it from a fixed 100,000 regardless of
input). Build and probe are vectorised: every pending key tries one slot per round, claims of empty slots are
resolved by a scatter (one writer wins, the others retry), so the number of rounds is the longest probe
sequence. For small bounded grids an occupancy array is an alternative: bit-packed (``method="bitset"``, one
bit per cell) or one byte per cell (``method="dense"``).

Out-of-range policy: only points inside ``[min, max)`` on every axis have a cell. Base points outside are
ignored; current points outside are dropped (``outside="drop"``, mask False) or kept as residual
(``outside="keep"``: no base frame can occupy a cell that does not exist).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

_EMPTY = -1
# 64-bit mixing constants (splitmix64's), as signed int64.
_M1 = 0xBF58476D1CE4E5B9 - (1 << 64)
_M2 = 0x94D049BB133111EB - (1 << 64)


@dataclass(frozen=True)
class HashTable:
    """Open-addressing table of int64 keys (>= 0) with double hashing.

    Attributes:
        slots: (S,) int32 (when every key < 2**31 - 1) or int64, S a power of two, -1 for empty.
        num_keys: distinct keys stored.
        max_probes: longest probe sequence used when building (a probe needs at most this many rounds to hit).
    """

    slots: Tensor
    num_keys: int
    max_probes: int

    @property
    def memory_bytes(self) -> int:
        return int(self.slots.numel() * self.slots.element_size())

    @property
    def load_factor(self) -> float:
        return self.num_keys / max(1, self.slots.numel())


@dataclass(frozen=True)
class ProbeInfo:
    """What :func:`residual_points` built: method, table memory in bytes, keys stored, slots, probe rounds."""

    method: str
    memory_bytes: int
    num_base_keys: int
    num_slots: int
    max_probes: int


def _hash1(keys: Tensor, mask: int) -> Tensor:
    """Home slot: the high bits of a 64-bit multiplicative (Fibonacci-style) hash, in ``[0, mask]``."""
    return ((keys * _M1) >> (64 - max(mask.bit_length(), 1))) & mask


def _hash2(keys: Tensor, mask: int) -> Tensor:
    """Probe step: a second multiplicative hash, odd, so it visits every slot of a power-of-two table."""
    return (((keys * _M2) >> (64 - max(mask.bit_length(), 1))) & mask) | 1


def build_hash_table(keys: Tensor, load_factor: float = 0.5) -> HashTable:
    """Hash table of the distinct values of ``keys`` ((K,) int64, >= 0; duplicates allowed).

    Slots: the next power of two >= K / load_factor (K counts duplicates, an upper bound on distinct keys).
    """
    if keys.dtype != torch.int64 or keys.dim() != 1:
        raise ValueError(
            f"build_hash_table: keys must be a 1-D int64 tensor, got {keys.dtype} {tuple(keys.shape)}"
        )
    if not 0.0 < load_factor < 1.0:
        raise ValueError(f"build_hash_table: load_factor must be in (0, 1), got {load_factor}")
    if keys.numel() and int(keys.min()) < 0:
        raise ValueError(f"build_hash_table: keys must be >= 0, got {int(keys.min())}")
    size = 1 << max(1, int(max(1.0, keys.numel() / load_factor) - 1).bit_length())
    mask = size - 1
    # int32 slots when every key fits: half the memory and half the random-access traffic.
    small = keys.numel() == 0 or int(keys.max()) < 2**31 - 1
    dtype = torch.int32 if small else torch.int64
    slots = torch.full((size,), _EMPTY, dtype=dtype, device=keys.device)
    pend = keys.to(dtype)
    slot = _hash1(keys, mask)
    step = keys  # replaced by the probe step after the first round (most keys never need it)
    rounds = 0
    while pend.numel():
        if rounds == 0:
            slots.index_copy_(0, slot, pend)  # every slot is free in the first round
        else:
            cur = torch.index_select(slots, 0, slot)
            # Claim free slots. Claimants of an occupied slot all write back what is there (a no-op); of a
            # free slot, one write survives and the others see a different key below and retry.
            slots.index_copy_(0, slot, torch.where(cur == _EMPTY, pend, cur))
        rounds += 1
        # Done: stored now, or already stored by an earlier round or by a duplicate key.
        keep = torch.nonzero(torch.index_select(slots, 0, slot) != pend).squeeze(1)
        pend, step, slot = pend.index_select(0, keep), step.index_select(0, keep), slot.index_select(0, keep)
        if rounds == 1:
            step = _hash2(step, mask)
        slot = (slot + step) & mask
    num = int((slots != _EMPTY).sum())
    return HashTable(slots=slots, num_keys=num, max_probes=rounds)


def hash_contains(table: HashTable, queries: Tensor) -> Tensor:
    """(Q,) bool: whether each int64 query (>= 0) is stored in ``table``."""
    slots = table.slots
    mask = slots.numel() - 1
    found = torch.zeros(queries.shape, dtype=torch.bool, device=queries.device)
    if slots.dtype == torch.int32:
        # Keys too large for the table cannot be in it (and must not wrap onto stored ones).
        fits = queries < 2**31 - 1
        idx = torch.nonzero(fits).squeeze(1)
        q = queries[fits]
    else:
        idx = torch.arange(queries.numel(), device=queries.device)
        q = queries
    slot = _hash1(q, mask)
    step = q  # the probe step is computed after the first round, for the queries still going
    q = q.to(slots.dtype)
    rounds = 0
    while q.numel():
        cur = torch.index_select(slots, 0, slot)
        hit = cur == q
        found.index_fill_(0, idx[hit], True)
        # Stop at a hit or at an empty slot (the key would have been placed there).
        go = torch.nonzero(~hit & (cur != _EMPTY)).squeeze(1)
        q, idx, step, slot = (t.index_select(0, go) for t in (q, idx, step, slot))
        rounds += 1
        if rounds == 1:
            step = _hash2(step, mask)
        slot = (slot + step) & mask
    return found


def _grid(
    cell_size: Sequence[float] | Tensor, point_range: Sequence[float] | Tensor
) -> tuple[list[float], list[float], list[int]]:
    size = [float(v) for v in (cell_size.tolist() if isinstance(cell_size, Tensor) else cell_size)]
    rng = [float(v) for v in (point_range.tolist() if isinstance(point_range, Tensor) else point_range)]
    if len(size) != 3 or min(size) <= 0 or not all(map(_finite, size)):
        raise ValueError(f"residual_points: cell_size must be 3 finite values > 0, got {size}")
    if len(rng) != 6 or not all(map(_finite, rng)) or any(rng[i + 3] <= rng[i] for i in range(3)):
        raise ValueError(f"residual_points: point_range must be 6 finite values with max > min, got {rng}")
    shape = [max(1, round((rng[i + 3] - rng[i]) / size[i])) for i in range(3)]
    return size, rng, shape


def grid_cells(cell_size: Sequence[float] | Tensor, point_range: Sequence[float] | Tensor) -> int:
    """Number of cells of the grid that :func:`cell_keys` quantizes ``point_range`` into."""
    _, _, (nx, ny, nz) = _grid(cell_size, point_range)
    return nx * ny * nz


def _finite(v: float) -> bool:
    return v == v and abs(v) != float("inf")


def cell_keys(
    xyz: Tensor, cell_size: Sequence[float] | Tensor, point_range: Sequence[float] | Tensor
) -> tuple[Tensor, Tensor]:
    """Packed cell keys ``x * (ny * nz) + y * nz + z``.

    Returns ((N,) int64 keys, -1 out of range; (N,) bool in range).
    """
    size, rng, (nx, ny, nz) = _grid(cell_size, point_range)
    if not isinstance(xyz, Tensor) or not xyz.is_floating_point() or xyz.dim() != 2 or xyz.shape[1] < 3:
        raise ValueError(
            "residual_points: points must be a float (N, >=3) tensor, got "
            f"{getattr(xyz, 'dtype', type(xyz))} "
            f"{tuple(getattr(xyz, 'shape', ()))}"
        )
    p = xyz[:, :3]
    # Float work in float32 when every packed key is exact there (< 2**24), else float64.
    fdtype = torch.float32 if nx * ny * nz < 2**24 and p.dtype != torch.float64 else torch.float64
    lo = torch.tensor(rng[:3], dtype=p.dtype, device=p.device)
    inv = torch.tensor([1.0 / v for v in size], dtype=p.dtype, device=p.device)
    t = ((p - lo) * inv).to(fdtype)
    # floor(t) is in [0, n) exactly when t is in [0, n) (n integer): the range test needs no floor.
    hi = torch.tensor([nx, ny, nz], dtype=fdtype, device=p.device)
    ok = ((t >= 0) & (t < hi)).all(1)
    key_f = torch.floor(t) @ torch.tensor([float(ny * nz), float(nz), 1.0], dtype=fdtype, device=p.device)
    if key_f.numel() and not bool(torch.isfinite(key_f.sum())):
        bad = int(torch.nonzero(~torch.isfinite(p).all(1))[0, 0])
        raise ValueError(f"residual_points: points has a non-finite coordinate at row {bad}")
    key = torch.where(ok, key_f, -1.0).to(torch.int64)
    return key, ok


Method = Literal["hash", "bitset", "dense"]


def residual_points(
    current: Tensor,
    base: Sequence[Tensor],
    cell_size: Sequence[float] | Tensor,
    point_range: Sequence[float] | Tensor,
    load_factor: float = 0.5,
    method: Method = "hash",
    outside: Literal["drop", "keep"] = "drop",
) -> Tensor:
    """Keep mask of current points whose cell is occupied by none of the base frames.

    Args:
        current: (N, >=3) float current-frame points (x, y, z metres; further columns ignored).
        base: B tensors (N_i, >=3) of previous frames' points, already in the current frame's coordinates.
        cell_size: (sx, sy, sz) metres (release: 0.25, 0.25, 0.4).
        point_range: (xmin, ymin, zmin, xmax, ymax, zmax) metres.
        load_factor: hash table fill target (slots = next power of two >= base keys / load_factor).
        method: "hash" (open addressing, double hashing), "bitset" (one bit per grid cell) or "dense" (one
            byte per grid cell).
        outside: policy for current points outside the range: "drop" (False) or "keep" (True).

    Returns:
        (N,) bool keep mask. See :func:`residual_points_with_info` for the table's memory.
    """
    return residual_points_with_info(current, base, cell_size, point_range, load_factor, method, outside)[0]


def residual_points_with_info(
    current: Tensor,
    base: Sequence[Tensor],
    cell_size: Sequence[float] | Tensor,
    point_range: Sequence[float] | Tensor,
    load_factor: float = 0.5,
    method: Method = "hash",
    outside: Literal["drop", "keep"] = "drop",
) -> tuple[Tensor, ProbeInfo]:
    """:func:`residual_points` plus a :class:`ProbeInfo` (method, memory bytes, keys, slots, probe rounds)."""
    if method not in ("hash", "bitset", "dense"):
        raise ValueError(f"residual_points: method must be 'hash', 'bitset' or 'dense', got {method!r}")
    if outside not in ("drop", "keep"):
        raise ValueError(f"residual_points: outside must be 'drop' or 'keep', got {outside!r}")
    cur_key, cur_ok = cell_keys(current, cell_size, point_range)
    frames = []
    for k, frame in enumerate(base):
        if not isinstance(frame, Tensor) or frame.dim() != 2 or frame.shape[1] < 3:
            raise ValueError(f"residual_points: base[{k}] must be a (N, >=3) tensor, got {type(frame)}")
        if frame.device != current.device:
            raise ValueError(f"residual_points: base[{k}] on {frame.device}, current on {current.device}")
        frames.append(frame[:, :3])
    keys = torch.zeros(0, dtype=torch.int64, device=current.device)
    if frames:
        # One pass over all base points (fewer, larger ops than one per frame).
        all_keys, all_ok = cell_keys(
            torch.cat(frames) if len(frames) > 1 else frames[0], cell_size, point_range
        )
        keys = all_keys.index_select(0, torch.nonzero(all_ok).squeeze(1))
    cur_in = torch.nonzero(cur_ok).squeeze(1)
    cur_key = cur_key.index_select(0, cur_in)
    if method == "hash":
        table = build_hash_table(keys, load_factor)
        occupied = hash_contains(table, cur_key)
        info = ProbeInfo(
            "hash", table.memory_bytes, table.num_keys, int(table.slots.numel()), table.max_probes
        )
    elif method == "dense":
        cells = grid_cells(cell_size, point_range)
        grid = torch.zeros(cells, dtype=torch.bool, device=current.device)
        grid[keys] = True
        occupied = grid[cur_key]
        info = ProbeInfo("dense", cells, int(grid.sum()), cells, 1)
    else:
        _, _, (nx, ny, nz) = _grid(cell_size, point_range)
        words = bitset_build(keys, nx * ny * nz)
        occupied = bitset_contains(words, cur_key)
        info = ProbeInfo("bitset", int(words.numel() * 8), int(torch.unique(keys).numel()), nx * ny * nz, 1)
    keep = torch.full(cur_ok.shape, outside == "keep", dtype=torch.bool, device=current.device)
    keep.index_copy_(0, cur_in, ~occupied)
    return keep, info


def bitset_build(keys: Tensor, num_cells: int) -> Tensor:
    """One bit per cell in ``ceil(num_cells / 64)`` int64 words; bit ``k & 63`` of word ``k >> 6``: key k."""
    words = torch.zeros((num_cells + 63) // 64, dtype=torch.int64, device=keys.device)
    uniq = torch.unique(keys)  # distinct bits: adding them is OR (no carries)
    words.index_add_(0, uniq >> 6, torch.ones_like(uniq) << (uniq & 63))
    return words


def bitset_contains(words: Tensor, queries: Tensor) -> Tensor:
    """(Q,) bool: whether the bit of each query key is set."""
    return ((words[queries >> 6] >> (queries & 63)) & 1).bool()
