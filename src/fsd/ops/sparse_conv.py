"""Sparse 3D convolution in pure torch: sparse tensors, kernel maps, gather-GEMM-scatter (CPU and CUDA).

A :class:`SparseTensor` holds active voxels: ``features (V, C)`` float and ``coords (V, 4)`` integer
``[batch, z, y, x]`` inside ``spatial_shape (Z, Y, X)``. A convolution is a :class:`KernelMap` (for every
kernel offset ``k``, the pairs ``(in_row, out_row)`` it connects) followed by ``out[o] += x[i] @ W[k]^T`` over
the pairs (gather rows, one ``torch.mm`` per offset, ``index_add_``). Maps are built from sorted packed
integer keys with ``torch.searchsorted`` (device-agnostic, no hash table) and cached on the tensor under an
``indice_key`` so that layers sharing the key reuse them and an inverse convolution can restore the sites of
its paired strided one.

Semantics match ``torch.nn.functional.conv3d`` on the densified grid (cross-correlation, input index
``i = o * stride - padding + k``):

- submanifold (:func:`subm_conv3d`): output sites = input sites, padding ``k // 2`` (odd kernels);
- strided (:func:`sparse_conv3d`): output sites = every site some active input reaches;
- inverse (:func:`sparse_inverse_conv3d`): ``conv_transpose3d`` with the paired conv's stride / padding,
  evaluated at that conv's input sites only.

Weights are ``[out, kz, ky, kx, in]`` (spconv 2.x "KRSC" layout), so checkpoints move between this and spconv.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "KernelMap",
    "SparseTensor",
    "apply_kernel_map",
    "build_strided_map",
    "build_subm_map",
    "conv_output_shape",
    "sparse_conv3d",
    "sparse_inverse_conv3d",
    "subm_conv3d",
]

Triple = tuple[int, int, int]

# Kernel maps use a dense key -> row table (int32) instead of binary search / sorting when the grid
# (batch x Z x Y x X) has at most max(_TABLE_MIN_CELLS, _TABLE_CELLS_PER_QUERY x queries) cells: filling the
# table then costs less than the searches it replaces, and its memory stays proportional to the queries.
_TABLE_MIN_CELLS = 1 << 16
_TABLE_CELLS_PER_QUERY = 8


def _triple(v: int | Sequence[int], name: str) -> Triple:
    t = [int(v)] * 3 if isinstance(v, int) else [int(x) for x in v]
    if len(t) != 3:
        raise ValueError(f"{name} must be an int or 3 ints (z, y, x), got {v!r}")
    return (t[0], t[1], t[2])


def conv_output_shape(spatial_shape: Triple, kernel_size: Triple, stride: Triple, padding: Triple) -> Triple:
    """Output grid ``(Z', Y', X')`` of a strided conv: ``(D + 2p - k) // s + 1`` per axis (dilation 1)."""
    out = tuple((d + 2 * p - k) // s + 1 for d, k, s, p in zip(spatial_shape, kernel_size, stride, padding))
    if min(out) <= 0:
        raise ValueError(
            f"conv with kernel {kernel_size}, stride {stride}, padding {padding} on spatial_shape "
            f"{spatial_shape} gives an empty output grid {out}"
        )
    return out  # type: ignore[return-value]


def _pack(batch: Tensor, zyx: Tensor, shape: Triple) -> Tensor:
    """Row-major integer key of ``[b, z, y, x]`` (int64); keys sort like (b, z, y, x) tuples."""
    z, y, x = shape
    return ((batch * z + zyx[..., 0]) * y + zyx[..., 1]) * x + zyx[..., 2]


def _unpack(keys: Tensor, shape: Triple) -> Tensor:
    z, y, x = shape
    xs = keys % x
    r = keys // x
    ys = r % y
    r = r // y
    return torch.stack([r // z, r % z, ys, xs], dim=1)


class SparseTensor:
    """Active voxels of a batch of 3D grids.

    features (V, C) float; coords (V, 4) int32/int64 ``[b, z, y, x]``, unique, ``0 <= b < batch_size`` and
    inside ``spatial_shape (Z, Y, X)``. ``indice_dict`` maps an indice key to the kernel map stored by the
    layer that built it; tensors derived by :meth:`replace_features` or by a convolution share the same dict.
    """

    def __init__(
        self,
        features: Tensor,
        coords: Tensor,
        spatial_shape: Sequence[int],
        batch_size: int,
        indice_dict: dict[str, object] | None = None,
        validate: bool = True,
    ) -> None:
        self.features = features
        self.coords = coords
        self.spatial_shape: Triple = _triple(tuple(spatial_shape), "spatial_shape")
        self.batch_size = int(batch_size)
        self.indice_dict: dict[str, object] = {} if indice_dict is None else indice_dict
        if validate:
            self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the field when shapes, dtypes, ranges or uniqueness are wrong."""
        f, c = self.features, self.coords
        if not isinstance(f, Tensor) or f.dim() != 2 or not f.is_floating_point():
            raise ValueError(f"features must be a (V, C) floating tensor, got {getattr(f, 'shape', type(f))}")
        if not isinstance(c, Tensor) or c.dim() != 2 or c.shape[1] != 4:
            raise ValueError(
                f"coords must have shape (V, 4) [b, z, y, x], got {getattr(c, 'shape', type(c))}"
            )
        if c.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"coords must be int32 or int64, got {c.dtype}")
        if c.shape[0] != f.shape[0]:
            raise ValueError(f"coords has {c.shape[0]} rows but features has {f.shape[0]}")
        if c.device != f.device:
            raise ValueError(f"coords on {c.device} but features on {f.device}")
        if min(self.spatial_shape) <= 0 or self.batch_size < 0:
            raise ValueError(f"bad spatial_shape {self.spatial_shape} / batch_size {self.batch_size}")
        if c.shape[0] == 0:
            return
        lo = c.amin(dim=0).tolist()
        hi = c.amax(dim=0).tolist()
        limits = (self.batch_size, *self.spatial_shape)
        for axis, name in enumerate("bzyx"):
            if lo[axis] < 0 or hi[axis] >= limits[axis]:
                raise ValueError(
                    f"coords[:, {axis}] ({name}) spans [{lo[axis]}, {hi[axis]}] outside [0, {limits[axis]}) "
                    f"(batch_size {self.batch_size}, spatial_shape {self.spatial_shape})"
                )
        keys = _pack(c[:, 0].long(), c[:, 1:].long(), self.spatial_shape)
        if torch.unique(keys).numel() != keys.numel():
            raise ValueError("coords contain duplicate sites; merge them (e.g. by voxelization) first")

    @property
    def device(self) -> torch.device:
        return self.features.device

    def replace_features(self, features: Tensor) -> SparseTensor:
        """Same sites (and shared kernel-map cache) with new features (V, C')."""
        if features.dim() != 2 or features.shape[0] != self.features.shape[0]:
            raise ValueError(f"features must be ({self.features.shape[0]}, C), got {tuple(features.shape)}")
        return SparseTensor(
            features, self.coords, self.spatial_shape, self.batch_size, self.indice_dict, False
        )

    def dense(self) -> Tensor:
        """Dense grid (B, C, Z, Y, X), zeros at inactive sites; differentiable w.r.t. features."""
        b, (z, y, x), ch = self.batch_size, self.spatial_shape, self.features.shape[1]
        flat = self.features.new_zeros(b * z * y * x, ch)
        c = self.coords.long()
        flat = flat.index_copy(0, _pack(c[:, 0], c[:, 1:], self.spatial_shape), self.features)
        return flat.reshape(b, z, y, x, ch).permute(0, 4, 1, 2, 3)

    def to_bev(self) -> Tensor:
        """BEV map (B, C * Z, Y, X) with channel index ``c * Z + z`` (height collapsed into channels)."""
        d = self.dense()
        b, c, z, y, x = d.shape
        return d.reshape(b, c * z, y, x)

    @staticmethod
    def from_dense(dense: Tensor) -> SparseTensor:
        """Sparse tensor of the sites of ``dense (B, C, Z, Y, X)`` where any channel is non-zero."""
        if dense.dim() != 5:
            raise ValueError(f"dense must be (B, C, Z, Y, X), got {tuple(dense.shape)}")
        grid = dense.permute(0, 2, 3, 4, 1)
        coords = torch.nonzero((grid != 0).any(dim=-1))
        feats = grid[coords[:, 0], coords[:, 1], coords[:, 2], coords[:, 3]]
        return SparseTensor(feats, coords, dense.shape[2:], dense.shape[0], validate=False)

    def __repr__(self) -> str:
        return (
            f"SparseTensor(V={self.features.shape[0]}, C={self.features.shape[1]}, "
            f"spatial_shape={self.spatial_shape}, batch_size={self.batch_size}, "
            f"keys={list(self.indice_dict)})"
        )


@dataclass(eq=False)
class KernelMap:
    """Pairs connecting input rows to output rows, grouped by kernel offset.

    Pairs of offset ``k`` (row-major over ``(kz, ky, kx)``, the weight's order) are
    ``in_idx[bounds[k]:bounds[k+1]]`` -> ``out_idx[...]`` (int64). ``identity_offset`` is the offset whose
    pairs are exactly ``i -> i`` (the centre of a submanifold conv), done as one dense GEMM.
    """

    in_idx: Tensor
    out_idx: Tensor
    bounds: list[int]
    num_in: int
    num_out: int
    in_coords: Tensor
    out_coords: Tensor
    in_shape: Triple
    out_shape: Triple
    kernel_size: Triple
    stride: Triple
    padding: Triple
    subm: bool
    identity_offset: int | None = None

    def inverted(self) -> KernelMap:
        """The same pairs read backwards (output sites -> input sites), for inverse convolution."""
        return KernelMap(
            self.out_idx,
            self.in_idx,
            self.bounds,
            self.num_out,
            self.num_in,
            self.out_coords,
            self.in_coords,
            self.out_shape,
            self.in_shape,
            self.kernel_size,
            self.stride,
            self.padding,
            self.subm,
            self.identity_offset,
        )


def _bounds(k_idx: Tensor, num_offsets: int) -> list[int]:
    counts = torch.bincount(k_idx, minlength=num_offsets)
    return [0, *torch.cumsum(counts, 0).tolist()]


def _axis_table(values: Tensor, deltas: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """values (V,) + deltas (D,) -> shifted (D, V) and its in-range mask [0, size)."""
    shifted = values[None, :] + deltas[:, None]
    return shifted, (shifted >= 0) & (shifted < size)


def _combine(tz: Tensor, ty: Tensor, tx: Tensor) -> Tensor:
    """(Dz, V), (Dy, V), (Dx, V) -> (Dz * Dy * Dx, V): all offset combinations, row-major like the weight."""
    return (tz[:, None, None, :] & ty[None, :, None, :] & tx[None, None, :, :]).reshape(-1, tz.shape[1])


def build_subm_map(coords: Tensor, spatial_shape: Triple, kernel_size: Triple) -> KernelMap:
    """Submanifold map: output sites = input sites, pairs ``(i, o)`` with ``c_i = c_o + k - kernel // 2``.

    coords (V, 4) int ``[b, z, y, x]``; kernel sizes must be odd. Neighbours are found by packed key, in a
    dense key -> row table on small grids, else by binary search in the sorted input keys. Only half of the
    offsets are searched: offset ``-d`` has the pairs of ``d`` reversed, and the centre is the identity.
    """
    if any(k % 2 == 0 for k in kernel_size):
        raise ValueError(f"submanifold convolution needs odd kernel sizes, got {kernel_size}")
    device, v = coords.device, coords.shape[0]
    half: Triple = (kernel_size[0] // 2, kernel_size[1] // 2, kernel_size[2] // 2)
    num_k = kernel_size[0] * kernel_size[1] * kernel_size[2]
    ident = num_k // 2  # the centre offset in row-major order; offset k mirrors offset num_k - 1 - k

    def make(in_idx: Tensor, out_idx: Tensor, bounds: list[int]) -> KernelMap:
        return KernelMap(
            in_idx,
            out_idx,
            bounds,
            v,
            v,
            coords,
            coords,
            spatial_shape,
            spatial_shape,
            kernel_size,
            (1, 1, 1),
            half,
            True,
            ident,
        )

    if v == 0:
        e = torch.zeros(0, dtype=torch.long, device=device)
        return make(e, e, [0] * (num_k + 1))
    c = coords.long()
    z, y, x = spatial_shape
    keys = _pack(c[:, 0], c[:, 1:], spatial_shape)
    # Per-axis in-range masks of the shifted coordinates, combined into (K/2, V) without a (K, V, 3) tensor.
    rng = [torch.arange(-h, h + 1, device=device) for h in half]
    inside = _combine(*(_axis_table(c[:, 1 + a], rng[a], spatial_shape[a])[1] for a in range(3)))[:ident]
    delta = ((rng[0][:, None, None] * y + rng[1][None, :, None]) * x + rng[2][None, None, :]).reshape(-1)
    query = keys[None, :] + delta[:ident, None]  # (K/2, V) packed keys of the neighbours c_o + d
    cells = (int(c[:, 0].max()) + 1) * z * y * x
    if cells <= max(_TABLE_MIN_CELLS, _TABLE_CELLS_PER_QUERY * query.numel()):
        # Small grid: a dense key -> row table is one memset plus one gather per query.
        table = torch.full((cells,), -1, dtype=torch.int32, device=device)
        table[keys] = torch.arange(v, dtype=torch.int32, device=device)
        row = table[query.clamp(0, cells - 1)].long()
        found = inside & (row >= 0)
    else:
        # Large grid: binary search of the packed keys in the sorted input keys.
        sorted_keys, perm = torch.sort(keys)
        pos = torch.searchsorted(sorted_keys, query).clamp(max=v - 1)
        found = inside & (sorted_keys[pos] == query)
        row = perm[pos]
    k_idx, site = torch.nonzero(found, as_tuple=True)  # row-major: grouped by offset
    nb = row[k_idx, site]  # the neighbour c_o + d of site o
    counts = torch.bincount(k_idx, minlength=ident)
    centre = torch.arange(v, device=device)
    # Offsets 0..ident-1 (neighbour is the input), the centre, then the mirrored offsets in ascending order
    # (flipping the concatenation of groups reverses the group order).
    in_idx = torch.cat([nb, centre, site.flip(0)])
    out_idx = torch.cat([site, centre, nb.flip(0)])
    all_counts = torch.cat([counts, torch.tensor([v], device=device), counts.flip(0)])
    return make(in_idx, out_idx, [0, *torch.cumsum(all_counts, 0).tolist()])


def build_strided_map(
    coords: Tensor,
    spatial_shape: Triple,
    batch_size: int,
    kernel_size: Triple,
    stride: Triple,
    padding: Triple,
) -> KernelMap:
    """Strided (regular sparse) conv map: pairs ``(i, o)`` with ``c_i = c_o * stride - padding + k``.

    Output sites are all grid cells of ``conv_output_shape`` reached by at least one input, sorted by
    ``(b, z, y, x)``; output coords keep the input coords' dtype.
    """
    out_shape = conv_output_shape(spatial_shape, kernel_size, stride, padding)
    device, v = coords.device, coords.shape[0]
    num_k = kernel_size[0] * kernel_size[1] * kernel_size[2]
    if v == 0:
        e = torch.zeros(0, dtype=torch.long, device=device)
        return KernelMap(
            e,
            e,
            [0] * (num_k + 1),
            0,
            0,
            coords,
            coords[:0],
            spatial_shape,
            out_shape,
            kernel_size,
            stride,
            padding,
            False,
        )
    c = coords.long()
    # Per axis and kernel tap kd: input coordinate c maps to output (c + p - kd) / s when that is an integer
    # inside the output grid.
    out_axis, ok_axis = [], []
    for a in range(3):
        num, _ = _axis_table(c[:, 1 + a], padding[a] - torch.arange(kernel_size[a], device=device), 1 << 62)
        oc = torch.div(num, stride[a], rounding_mode="floor")
        out_axis.append(oc)
        ok_axis.append((oc * stride[a] == num) & (oc >= 0) & (oc < out_shape[a]))
    valid = _combine(*ok_axis)  # (K, V)
    zo, yo, xo = out_shape
    # Packed output key of every (offset, input) combination, by broadcasting the per-axis outputs.
    base = c[:, 0] * zo
    kzy = (base[None, :] + out_axis[0])[:, None, :] * yo + out_axis[1][None, :, :]  # (kz, ky, V)
    okey_all = kzy[:, :, None, :] * xo + out_axis[2][None, None, :, :]  # (kz, ky, kx, V)
    okeys = okey_all.reshape(num_k, v)[valid]
    i_idx = torch.arange(v, device=device).expand(num_k, v)[valid]
    counts = valid.sum(dim=1)
    cells = (int(c[:, 0].max()) + 1) * zo * yo * xo
    if cells <= max(_TABLE_MIN_CELLS, _TABLE_CELLS_PER_QUERY * okeys.numel()):
        # Small output grid: unique via an occupancy table (no sort of the pairs).
        occupied = torch.zeros(cells, dtype=torch.bool, device=device)
        occupied[okeys] = True
        uniq = torch.nonzero(occupied).squeeze(1)
        lut = torch.empty(cells, dtype=torch.int32, device=device)
        lut[uniq] = torch.arange(uniq.numel(), dtype=torch.int32, device=device)
        out_idx = lut[okeys].long()
    else:
        uniq, out_idx = torch.unique(okeys, sorted=True, return_inverse=True)
    out_coords = _unpack(uniq, out_shape).to(coords.dtype)
    return KernelMap(
        i_idx,
        out_idx,
        [0, *torch.cumsum(counts, 0).tolist()],
        v,
        int(uniq.numel()),
        coords,
        out_coords,
        spatial_shape,
        out_shape,
        kernel_size,
        stride,
        padding,
        False,
    )


class _GatherGemmScatter(torch.autograd.Function):
    """out[o] = sum over pairs (i, o) of offset k of features[i] @ weight[k]; weight (K, Cin, Cout).

    A custom backward keeps only the inputs and the map alive (autograd through index_select would store every
    gathered block) and computes grad_x[i] += grad_out[o] @ weight[k]^T, grad_w[k] = x[i]^T @ grad_out[o].
    """

    @staticmethod
    def forward(ctx, features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
        ctx.kmap = kmap
        ctx.save_for_backward(features, weight)
        out = features.new_zeros(kmap.num_out, weight.shape[2])
        for k in range(weight.shape[0]):
            a, b = kmap.bounds[k], kmap.bounds[k + 1]
            if a == b:
                continue
            if k == kmap.identity_offset and b - a == kmap.num_in == kmap.num_out:
                out.addmm_(features, weight[k])
            else:
                rows = features.index_select(0, kmap.in_idx[a:b])
                out.index_add_(0, kmap.out_idx[a:b], torch.mm(rows, weight[k]))
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        features, weight = ctx.saved_tensors
        kmap: KernelMap = ctx.kmap
        grad_out = grad_out.contiguous()
        need_x, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_x = torch.zeros_like(features) if need_x else None
        grad_w = torch.zeros_like(weight) if need_w else None
        for k in range(weight.shape[0]):
            a, b = kmap.bounds[k], kmap.bounds[k + 1]
            if a == b:
                continue
            if k == kmap.identity_offset and b - a == kmap.num_in == kmap.num_out:
                if grad_x is not None:
                    grad_x.addmm_(grad_out, weight[k].t())
                if grad_w is not None:
                    grad_w[k] = features.t() @ grad_out
                continue
            g = grad_out.index_select(0, kmap.out_idx[a:b])
            if grad_x is not None:
                grad_x.index_add_(0, kmap.in_idx[a:b], torch.mm(g, weight[k].t()))
            if grad_w is not None:
                grad_w[k] = features.index_select(0, kmap.in_idx[a:b]).t() @ g
        return grad_x, grad_w, None


def apply_kernel_map(features: Tensor, weight: Tensor, kmap: KernelMap, bias: Tensor | None = None) -> Tensor:
    """Gather-GEMM-scatter: features (num_in, Cin), weight [out, kz, ky, kx, in] -> (num_out, Cout)."""
    cout, cin = weight.shape[0], weight.shape[-1]
    if features.shape[0] != kmap.num_in:
        raise ValueError(f"kernel map expects {kmap.num_in} input rows, features has {features.shape[0]}")
    if features.shape[1] != cin:
        raise ValueError(f"weight expects {cin} input channels, features has {features.shape[1]}")
    if tuple(weight.shape[1:4]) != kmap.kernel_size:
        raise ValueError(f"weight kernel {tuple(weight.shape[1:4])} != kernel map's {kmap.kernel_size}")
    # [out, K, in] -> (K, in, out): one contiguous (in, out) matrix per offset for torch.mm.
    w = weight.reshape(cout, -1, cin).permute(1, 2, 0).contiguous()
    out = _GatherGemmScatter.apply(features.contiguous(), w, kmap)
    return out if bias is None else out + bias


def _check_conv_input(x: SparseTensor, weight: Tensor) -> None:
    if not isinstance(x, SparseTensor):
        raise ValueError(f"expected a SparseTensor, got {type(x).__name__}")
    if weight.dim() != 5:
        raise ValueError(f"weight must be [out, kz, ky, kx, in], got {tuple(weight.shape)}")
    if x.features.shape[1] != weight.shape[-1]:
        raise ValueError(
            f"input has {x.features.shape[1]} channels but the weight expects {weight.shape[-1]}"
        )


def subm_conv3d(
    x: SparseTensor, weight: Tensor, bias: Tensor | None = None, indice_key: str | None = None
) -> SparseTensor:
    """Submanifold conv: output at the input sites only; weight [out, kz, ky, kx, in] (odd kernel).

    Equals ``conv3d(x.dense(), weight', padding=k // 2)`` read at the active sites. A map stored under
    ``indice_key`` by an earlier submanifold layer on the same sites is reused.
    """
    _check_conv_input(x, weight)
    ks: Triple = tuple(weight.shape[1:4])  # type: ignore[assignment]
    kmap = x.indice_dict.get(indice_key) if indice_key is not None else None
    if kmap is not None:
        if not isinstance(kmap, KernelMap) or not kmap.subm or kmap.kernel_size != ks:
            raise ValueError(f"indice_key {indice_key!r} holds a map that is not a {ks} submanifold map")
        if kmap.num_out != x.features.shape[0] or kmap.out_shape != x.spatial_shape:
            raise ValueError(f"indice_key {indice_key!r} was built on other sites ({kmap.num_out} voxels)")
    else:
        kmap = build_subm_map(x.coords, x.spatial_shape, ks)
        if indice_key is not None:
            x.indice_dict[indice_key] = kmap
    out = apply_kernel_map(x.features, weight, kmap, bias)
    return SparseTensor(out, x.coords, x.spatial_shape, x.batch_size, x.indice_dict, validate=False)


def sparse_conv3d(
    x: SparseTensor,
    weight: Tensor,
    bias: Tensor | None = None,
    stride: int | Sequence[int] = 1,
    padding: int | Sequence[int] = 0,
    indice_key: str | None = None,
) -> SparseTensor:
    """Regular (strided) sparse conv; output sites = every cell reached by an active input.

    Equals ``conv3d(x.dense(), weight', stride, padding)`` at those sites (and that conv is zero elsewhere
    apart from the bias). The map is stored under ``indice_key`` for a paired :func:`sparse_inverse_conv3d`.
    """
    _check_conv_input(x, weight)
    ks: Triple = tuple(weight.shape[1:4])  # type: ignore[assignment]
    kmap = build_strided_map(
        x.coords, x.spatial_shape, x.batch_size, ks, _triple(stride, "stride"), _triple(padding, "padding")
    )
    if indice_key is not None:
        x.indice_dict[indice_key] = kmap
    out = apply_kernel_map(x.features, weight, kmap, bias)
    return SparseTensor(out, kmap.out_coords, kmap.out_shape, x.batch_size, x.indice_dict, validate=False)


def sparse_inverse_conv3d(
    x: SparseTensor, weight: Tensor, indice_key: str, bias: Tensor | None = None
) -> SparseTensor:
    """Inverse of the strided conv stored under ``indice_key``: back to its input sites and grid.

    Equals ``conv_transpose3d(x.dense(), weight.permute(4, 0, 1, 2, 3), stride, padding)`` of the paired conv,
    read at the paired conv's input sites. The kernel size must equal the paired conv's.
    """
    _check_conv_input(x, weight)
    kmap = x.indice_dict.get(indice_key)
    if kmap is None:
        raise ValueError(f"no kernel map stored under indice_key {indice_key!r}; keys: {list(x.indice_dict)}")
    if not isinstance(kmap, KernelMap) or kmap.subm:
        raise ValueError(f"indice_key {indice_key!r} must name a strided sparse conv map (torch backend)")
    if tuple(weight.shape[1:4]) != kmap.kernel_size:
        raise ValueError(
            f"inverse conv kernel {tuple(weight.shape[1:4])} != paired conv's {kmap.kernel_size}"
        )
    if x.features.shape[0] != kmap.num_out or x.spatial_shape != kmap.out_shape:
        raise ValueError(
            f"inverse conv input ({x.features.shape[0]} voxels, {x.spatial_shape}) is not the output of the "
            f"conv stored under {indice_key!r} ({kmap.num_out} voxels, {kmap.out_shape})"
        )
    inv = kmap.inverted()
    out = apply_kernel_map(x.features, weight, inv, bias)
    return SparseTensor(out, inv.out_coords, inv.out_shape, x.batch_size, x.indice_dict, validate=False)
