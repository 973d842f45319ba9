"""``nn.Module`` wrappers of :mod:`fsd.ops.sparse_conv`: spconv-compatible layers and a sparse Sequential.

Parameters are named and shaped like spconv 2.x (``weight [out, kz, ky, kx, in]``, ``bias [out]``), so state
dicts load into either backend. Each conv picks its backend per call (:func:`use_spconv`): spconv on CUDA when
installed, otherwise the pure-torch gather-GEMM-scatter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from fsd.ops.kernels.spconv_backend import spconv_conv3d, use_spconv
from fsd.ops.sparse_conv import (
    SparseTensor,
    Triple,
    _triple,
    sparse_conv3d,
    sparse_inverse_conv3d,
    subm_conv3d,
)

__all__ = [
    "apply_features",
    "SparseConv3d",
    "SparseInverseConv3d",
    "SparseModule",
    "SparseSequential",
    "SubMConv3d",
]


class SparseModule(nn.Module):
    """Marker base: modules that take and return a :class:`SparseTensor` (others act on its features)."""


class _SparseConvBase(SparseModule):
    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int],
        bias: bool,
        indice_key: str | None,
        backend: str,
    ) -> None:
        super().__init__()
        if in_channels <= 0 or out_channels <= 0:
            raise ValueError(f"channels must be positive, got in={in_channels}, out={out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size: Triple = _triple(kernel_size, "kernel_size")
        self.indice_key = indice_key
        self.backend = backend
        self.weight = nn.Parameter(torch.empty(out_channels, *self.kernel_size, in_channels))
        self.bias: nn.Parameter | None = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Same scheme as nn.Conv3d: kaiming-uniform with fan_in = in_channels * kernel volume.
        fan_in = self.in_channels * math.prod(self.kernel_size)
        bound = 1.0 / math.sqrt(fan_in)
        nn.init.kaiming_uniform_(self.weight.view(self.out_channels, -1), a=math.sqrt(5))
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def _check(self, x: SparseTensor) -> None:
        if not isinstance(x, SparseTensor):
            raise ValueError(f"{type(self).__name__} expects a SparseTensor, got {type(x).__name__}")
        if x.features.shape[1] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__}(in_channels={self.in_channels}) got features with "
                f"{x.features.shape[1]} channels"
            )

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"bias={self.bias is not None}, indice_key={self.indice_key!r}"
        )


class SubMConv3d(_SparseConvBase):
    """Submanifold 3D conv (output sites = input sites), odd kernel, implicit padding ``k // 2``.

    Input/output :class:`SparseTensor` with features (V, in_channels) -> (V, out_channels). Layers given the
    same ``indice_key`` on the same sites share one kernel map (built by the first, cached on the tensor).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        stride: int | Sequence[int] = 1,
        padding: int | Sequence[int] | None = None,
        bias: bool = True,
        indice_key: str | None = None,
        backend: str = "auto",
    ) -> None:
        super().__init__(in_channels, out_channels, kernel_size, bias, indice_key, backend)
        # stride / padding exist only so spconv-style calls work: a submanifold conv has stride 1 and its
        # padding is implied (k // 2), as in spconv, which also ignores it.
        if _triple(stride, "stride") != (1, 1, 1):
            raise ValueError(f"SubMConv3d has stride 1, got {stride}; use SparseConv3d to downsample")
        del padding
        if any(k % 2 == 0 for k in self.kernel_size):
            raise ValueError(f"SubMConv3d needs odd kernel sizes, got {self.kernel_size}")

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check(x)
        if self.kernel_size == (1, 1, 1):  # a per-voxel linear layer on either backend
            w = self.weight.reshape(self.out_channels, self.in_channels)
            return x.replace_features(nn.functional.linear(x.features, w, self.bias))
        if use_spconv(x.device, self.backend):
            return spconv_conv3d(
                "subm", x, self.weight, self.bias, indice_key=self.indice_key, training=self.training
            )
        return subm_conv3d(x, self.weight, self.bias, self.indice_key)


class SparseConv3d(_SparseConvBase):
    """Regular sparse 3D conv with stride / padding; output sites = every cell reached by an active input.

    The kernel map is stored under ``indice_key`` so a :class:`SparseInverseConv3d` with that key can undo it.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        stride: int | Sequence[int] = 1,
        padding: int | Sequence[int] = 0,
        bias: bool = True,
        indice_key: str | None = None,
        backend: str = "auto",
    ) -> None:
        super().__init__(in_channels, out_channels, kernel_size, bias, indice_key, backend)
        self.stride: Triple = _triple(stride, "stride")
        self.padding: Triple = _triple(padding, "padding")
        if min(self.stride) <= 0 or min(self.padding) < 0:
            raise ValueError(f"stride must be positive and padding non-negative, got {stride}, {padding}")

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check(x)
        if use_spconv(x.device, self.backend):
            return spconv_conv3d(
                "conv", x, self.weight, self.bias, self.stride, self.padding, self.indice_key, self.training
            )
        return sparse_conv3d(x, self.weight, self.bias, self.stride, self.padding, self.indice_key)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, stride={self.stride}, padding={self.padding}"


class SparseInverseConv3d(_SparseConvBase):
    """Inverse of the :class:`SparseConv3d` that stored ``indice_key``: restores its input sites and grid.

    ``kernel_size`` must equal the paired conv's; stride and padding are taken from the stored map.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        indice_key: str | None = None,
        bias: bool = True,
        backend: str = "auto",
    ) -> None:
        if indice_key is None:
            raise ValueError("SparseInverseConv3d needs the indice_key of its paired SparseConv3d")
        super().__init__(in_channels, out_channels, kernel_size, bias, indice_key, backend)
        self.indice_key: str = indice_key

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check(x)
        if use_spconv(x.device, self.backend):
            return spconv_conv3d(
                "inverse", x, self.weight, self.bias, indice_key=self.indice_key, training=self.training
            )
        return sparse_inverse_conv3d(x, self.weight, self.indice_key, self.bias)


class SparseSequential(nn.Sequential):
    """Sequential over a :class:`SparseTensor`: sparse modules get the tensor, any other module (BatchNorm1d,
    ReLU, Linear, Dropout, ...) is applied to its features (V, C), keeping sites and kernel-map cache."""

    def forward(self, x: SparseTensor) -> SparseTensor:
        for module in self:
            if isinstance(module, (SparseModule, SparseSequential)):
                x = module(x)
            elif x.features.shape[0] == 0 and isinstance(module, nn.modules.batchnorm._NormBase):
                continue  # batch norm refuses 0 rows in training; an empty input stays empty
            else:
                x = x.replace_features(module(x.features))
        return x


def apply_features(x: SparseTensor, fn: nn.Module) -> SparseTensor:
    """``fn`` applied to the features (V, C) of ``x`` (e.g. a BatchNorm1d or ReLU); sites are kept."""
    out: Tensor = fn(x.features)
    return x.replace_features(out)
