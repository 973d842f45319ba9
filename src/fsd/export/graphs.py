"""The network stages in ONNX-exportable form ("graph twins").

Each twin holds the trained layers of one FSD submodule (the same ``nn.Module`` objects, so no weight is
copied) and computes what that submodule computes from dense tensors only: the indices the submodule derives
from its input (voxel ids, group ids, attention windows) arrive as graph inputs, computed on the host by
:mod:`fsd.export.stages`. Pooling is ONNX ``ScatterElements`` (``reduction="max"`` / ``"add"``, opset 18)
instead of the library's kernels (numba / Triton / sorted segments), which no exporter can trace.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fsd.models.box_coding import CODE_SIZE
from fsd.models.encoders.sparse_unet import SparseUNet, _BasicBlock, _Conv
from fsd.models.encoders.sst import SSTEncoder
from fsd.models.encoders.voxel_feature import DynamicVFE
from fsd.models.heads import SparseHead
from fsd.models.sir import SIR, SIRBlock
from fsd.nn import SparseConv3d, SparseInverseConv3d, SubMConv3d


def pool_max(values: torch.Tensor, ids: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(S, C) rows -> (M, C) per-group max, 0 for empty groups; M = ``like.shape[0]`` (a graph input)."""
    c = values.shape[1]
    init = torch.full((like.shape[0], c), float("-inf"), dtype=values.dtype)
    out = init.scatter_reduce(0, ids[:, None].expand(-1, c), values, "amax", include_self=True)
    return torch.where(torch.isinf(out), torch.zeros_like(out), out)


def pool_mean(values: torch.Tensor, ids: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(S, C) rows -> (M, C) per-group mean (0 for empty groups)."""
    c = values.shape[1]
    m = like.shape[0]
    total = torch.zeros(m, c, dtype=values.dtype).scatter_add(0, ids[:, None].expand(-1, c), values)
    ones = torch.ones_like(values[:, :1])
    count = torch.zeros(m, 1, dtype=values.dtype).scatter_add(0, ids[:, None], ones)
    return total / count.clamp(min=1.0)


class VFEGraph(nn.Module):
    """DynamicVFE: points (N, C), point2voxel (N,), centres (V, 3) -> voxel features (V, F)."""

    def __init__(self, vfe: nn.Module) -> None:
        super().__init__()
        assert isinstance(vfe, DynamicVFE)
        self.vfe = vfe

    def forward(self, points: torch.Tensor, point2voxel: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
        xyz = points[:, :3]
        mean = pool_mean(xyz, point2voxel, centres)
        feats = torch.cat([points, xyz - mean[point2voxel], xyz - centres[point2voxel]], dim=1)
        pooled = feats
        layers = list(self.vfe.layers)
        for i, layer in enumerate(layers):
            feats = layer(feats)
            pooled = pool_max(feats, point2voxel, centres)
            if i < len(layers) - 1:
                feats = torch.cat([feats, pooled[point2voxel]], dim=1)
        return pooled


class SSTGraph(nn.Module):
    """SSTEncoder: voxel features (V, F) and, per attention layer, the position input ``rel_i`` (V, 3 or d),
    the voxel's slot ``slot_i`` (V,) in the (W_i, T_i) window tensor and its padding mask ``pad_i`` (W_i, T_i)
    -> (V, out_channels).

    Every window of a layer is padded to the layer's largest one (the module buckets windows by size to pad
    less); attention ignores padded keys, so the values are the same up to float rounding.
    """

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        assert isinstance(encoder, SSTEncoder)
        self.encoder = encoder

    def forward(self, feats: torch.Tensor, *plan: torch.Tensor) -> torch.Tensor:
        enc = self.encoder
        x = enc.proj_in(feats)
        d = x.shape[1]
        for i, layer in enumerate(enc.layers):
            rel, slot, pad = plan[3 * i : 3 * i + 3]
            pos = enc.position(rel)
            index = slot[:, None].expand(-1, d)
            flat = pad.reshape(-1)
            dense = torch.zeros_like(flat, dtype=x.dtype)[:, None].expand(-1, d).scatter(0, index, x)
            dense_pos = torch.zeros_like(flat, dtype=x.dtype)[:, None].expand(-1, d).scatter(0, index, pos)
            shape = (pad.shape[0], pad.shape[1], d)
            y = layer(dense.reshape(shape), dense_pos.reshape(shape), pad)
            x = y.reshape(-1, d)[slot]
        out: torch.Tensor = enc.proj_out(x)
        return out


def unet_map_names(unet: SparseUNet) -> list[str]:
    """The kernel maps a SparseUNet builds, in order: ``subm0``, ``down1``, ``subm1``, ... (its indice
    keys)."""
    names = []
    for i in range(len(unet.encoder)):
        names += ([f"down{i}"] if i > 0 else []) + [f"subm{i}"]
    return names


Pairs = list[tuple[torch.Tensor, torch.Tensor]]
KERNEL_OFFSETS = 27  # every conv of the U-Net is 3x3x3
CENTRE = KERNEL_OFFSETS // 2  # the identity offset of a submanifold map (i -> i)


def apply_map(
    feats: torch.Tensor,
    weight: torch.Tensor,
    pairs: Pairs,
    rows: torch.Tensor,
    subm: bool,
) -> torch.Tensor:
    """Gather-GEMM-scatter of one sparse conv: out[o] += feats[i] @ W_k over the pairs (i, o) of offset k.

    weight [out, kz, ky, kx, in]; pairs[k]: (in rows, out rows) of offset k (the centre of a submanifold map
    is the identity, a dense product); rows: an (M,) tensor whose length is the number of output sites.
    """
    cout, cin = weight.shape[0], weight.shape[-1]
    w = weight.reshape(cout, -1, cin).permute(1, 2, 0)
    out = torch.zeros(rows.shape[0], cout, dtype=feats.dtype)
    for k, (src, dst) in enumerate(pairs):
        if subm and k == CENTRE:
            out = out + feats @ w[k]
            continue
        out = out.scatter_add(0, dst[:, None].expand(-1, cout), feats[src] @ w[k])
    return out


class UNetGraph(nn.Module):
    """SparseUNet: voxel features (V, F) and its kernel maps (host inputs, see
    ``fsd.export.stages.unet_plan``: per map and offset k ``{map}_in_{k}`` / ``{map}_out_{k}`` (P_k,), and
    ``{map}_rows`` (M,)) -> (V, out_channels). The maps depend on the voxels only, not on features.

    A rewrite of :meth:`SparseUNet.forward` on these maps, layer type by layer type (``_Conv`` of a
    submanifold / strided / inverse conv, the residual ``_BasicBlock``); any other layer type is an error,
    and ``tests/test_export.py`` compares it with the module's forward for every preset's U-Net."""

    def __init__(self, unet: nn.Module) -> None:
        super().__init__()
        assert isinstance(unet, SparseUNet)
        self.unet = unet
        self.map_names = unet_map_names(unet)

    def _maps(self, plan: tuple[torch.Tensor, ...]) -> dict[str, tuple[Pairs, torch.Tensor]]:
        maps = {}
        at = 0
        for name in self.map_names:
            subm = name.startswith("subm")
            pairs = []
            for k in range(KERNEL_OFFSETS):
                if subm and k == CENTRE:
                    pairs.append((plan[0], plan[0]))  # unused: the identity
                    continue
                pairs.append((plan[at], plan[at + 1]))
                at += 2
            maps[name] = (pairs, plan[at])
            at += 1
        return maps

    def forward(self, feats: torch.Tensor, *plan: torch.Tensor) -> torch.Tensor:
        u = self.unet
        maps = self._maps(plan)

        def sparse(conv: nn.Module, x: torch.Tensor, key: str, inverse_of: str | None = None) -> torch.Tensor:
            """One sparse conv (no norm) on the map ``key`` (or the map ``inverse_of`` read backwards)."""
            if not isinstance(conv, SubMConv3d | SparseConv3d | SparseInverseConv3d) or conv.bias is not None:
                raise NotImplementedError(f"export: no ONNX form of {conv!r} (a bias-free sparse conv)")
            weight = conv.weight
            assert isinstance(weight, torch.Tensor)
            if inverse_of is None:
                pairs, rows = maps[key]
                return apply_map(x, weight, pairs, rows, key.startswith("subm"))
            # the strided map read backwards, onto the sites of ``key``
            fwd, _ = maps[inverse_of]
            return apply_map(x, weight, [(o, i) for i, o in fwd], maps[key][1], False)

        def layer(m: nn.Module, x: torch.Tensor, key: str, inverse_of: str | None = None) -> torch.Tensor:
            if isinstance(m, _Conv):  # conv -> BatchNorm -> ReLU
                out: torch.Tensor = m.post.act(m.post.norm(sparse(m.conv, x, key, inverse_of)))
                return out
            if isinstance(m, _BasicBlock):  # ReLU(x + BN(conv2(conv1 x))), both submanifold on ``key``
                y = sparse(m.conv2, layer(m.conv1, x, key), key)
                return torch.relu(m.norm2(y) + x)
            raise NotImplementedError(f"export: no ONNX form of U-Net layer {type(m).__name__}")

        x = feats
        if u.input_conv is not None:
            x = layer(u.input_conv, x, "subm0")
        skips = []
        for i, stage in enumerate(u.encoder):
            assert isinstance(stage, nn.Sequential)
            for j, m in enumerate(stage):
                x = layer(m, x, f"down{i}" if i > 0 and j == 0 else f"subm{i}")
            skips.append(x)
        for i in range(len(skips) - 1, -1, -1):
            lat = layer(u.lateral[i], skips[i], f"subm{i}")
            cat = torch.cat([x, lat], dim=1)
            merged = layer(u.merge[i], cat, f"subm{i}")
            c = merged.shape[1]
            x = merged + cat.reshape(-1, c, 2).sum(dim=2)
            if i > 0:
                x = layer(u.up[i - 1], x, f"subm{i - 1}", inverse_of=f"down{i}")
        return layer(u.out, x, "subm0")


class ModuleGraph(nn.Module):
    """A submodule's own method (``forward`` or e.g. ``SparseHead.forward_all``) on dense inputs, as it is:
    for the row-wise stages (segmentation head, every-class head, group correction's MLPs), whose code the
    exporter traces directly, so that no rewrite can drift from it."""

    def __init__(self, module: nn.Module, method: str = "forward") -> None:
        super().__init__()
        self.module_ = module
        self.method = method

    def forward(self, *inputs: torch.Tensor) -> Any:
        return getattr(self.module_, self.method)(*inputs)


class HeadGraph(nn.Module):
    """SparseHead.forward: group features (M, F), group class (M,) -> logits (M,), codes (M, 8)[, direction
    (M,)], as the outputs of the group's class among :meth:`SparseHead.forward_all`'s (the module runs each
    class head on its own groups only, a data-dependent split; rows are independent, so the values are the
    same)."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        assert isinstance(head, SparseHead)
        self.head = head

    def forward(self, feats: torch.Tensor, group_class: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits, codes, direction = self.head.forward_all(feats)
        cls = group_class[:, None]
        own_logits = logits.gather(1, cls).squeeze(1)
        own_codes = codes.gather(1, cls[:, :, None].expand(-1, 1, CODE_SIZE)).squeeze(1)
        if direction is None:
            return own_logits, own_codes
        return own_logits, own_codes, direction.gather(1, cls).squeeze(1)


class SIRGraph(nn.Module):
    """SIR: point features (S, C), relative positions (S, R), group ids (S,), a (M,) tensor giving the number
    of groups[, re-fed channels (S, F) where ``sir.refeed_channels``] -> point features (S, hidden), group
    features (M, 2 hidden blocks).

    :meth:`SIR.forward` with its block's own layers (``SIRBlock._first``: the input with or without R, times
    the relative MLP, LinNormAct; ``lin2``) and ScatterElements pooling instead of ``scatter_amax`` on
    :class:`Groups`; ``tests/test_export.py`` compares it with the module for every preset's SIR and SIR2."""

    def __init__(self, sir: nn.Module) -> None:
        super().__init__()
        assert isinstance(sir, SIR)
        self.sir = sir

    def forward(
        self, feats: torch.Tensor, rel: torch.Tensor, ids: torch.Tensor, group_rows: torch.Tensor,
        *refeed: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        if bool(self.sir.refeed_channels) != bool(refeed):
            raise ValueError(
                f"SIRGraph: refeed_channels {self.sir.refeed_channels}, {len(refeed)} refeed inputs"
            )
        pooled = []
        for i, block in enumerate(self.sir.blocks):
            assert isinstance(block, SIRBlock)
            if i > 0 and refeed:
                feats = torch.cat([refeed[0], feats], dim=1)
            f1 = block._first(feats, rel)
            g1 = pool_max(f1, ids, group_rows)
            feats = block.lin2(torch.cat([f1, g1[ids]], dim=1))
            pooled += [g1, pool_max(feats, ids, group_rows)]
        return feats, torch.cat(pooled, dim=1)
