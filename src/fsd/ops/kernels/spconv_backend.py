"""Optional spconv 2.x backend for :mod:`fsd.ops.sparse_conv` (CUDA); weight layout ``[out, kz, ky, kx, in]``.

Each of our convs maps one-to-one onto the spconv module of the same name, called with *our* weight and bias
through ``SparseConvolution._conv_forward(training, input, weight, bias)`` (spconv >= 2.2, where every weight
is KRSC, i.e. ``[out, *kernel, in]``), so parameters, checkpoints and gradients stay in our modules. spconv's
kernel maps live in the same ``SparseTensor.indice_dict`` under the same keys as ours.

Selection (:func:`use_spconv`): ``backend="auto"`` uses spconv on CUDA tensors when ``spconv.pytorch``
imports; the environment variable ``FSD_SPARSE_BACKEND=torch|spconv|auto`` overrides ``"auto"``.
"""

from __future__ import annotations

import functools
import os
from typing import Any, Literal

import torch
from torch import Tensor

from fsd.ops.sparse_conv import KernelMap, SparseTensor, Triple

Backend = Literal["auto", "torch", "spconv"]
ENV_VAR = "FSD_SPARSE_BACKEND"


@functools.cache
def spconv_available() -> bool:
    """True when ``spconv.pytorch`` imports (it needs a CUDA build of spconv and cumm)."""
    try:
        import spconv.pytorch  # noqa: F401
    except Exception:  # any import failure (missing package, CUDA/ABI mismatch) means "not available"
        return False
    return True


def use_spconv(device: torch.device, backend: str = "auto") -> bool:
    """Whether a conv on ``device`` should run through spconv for the requested ``backend``."""
    if backend == "auto":
        backend = os.environ.get(ENV_VAR, "auto") or "auto"
    if backend not in ("auto", "torch", "spconv"):
        raise ValueError(
            f"sparse conv backend must be 'auto', 'torch' or 'spconv', got {backend!r} ({ENV_VAR}?)"
        )
    if backend == "torch":
        return False
    if backend == "spconv":
        if not spconv_available():
            raise ValueError("sparse conv backend 'spconv' requested but spconv.pytorch cannot be imported")
        if device.type != "cuda":
            raise ValueError(f"sparse conv backend 'spconv' needs CUDA tensors, got device {device}")
        return True
    return device.type == "cuda" and spconv_available()


@functools.lru_cache(maxsize=256)
def _spconv_module(
    kind: str, cin: int, cout: int, ks: Triple, stride: Triple, padding: Triple, key: str | None
) -> Any:
    """A parameter-less stand-in spconv module holding the conv's hyper-parameters (weights are ours)."""
    import spconv.pytorch as spc

    if kind == "subm":
        mod = spc.SubMConv3d(
            cin, cout, ks, stride=1, padding=tuple(k // 2 for k in ks), bias=False, indice_key=key
        )
    elif kind == "conv":
        mod = spc.SparseConv3d(cin, cout, ks, stride=stride, padding=padding, bias=False, indice_key=key)
    elif kind == "inverse":
        mod = spc.SparseInverseConv3d(cin, cout, ks, indice_key=key, bias=False)
    else:
        raise ValueError(f"unknown spconv conv kind {kind!r}")
    # Our weight is used instead; drop spconv's so it does not hold memory or look trainable.
    mod.weight = None
    return mod


def spconv_conv3d(
    kind: Literal["subm", "conv", "inverse"],
    x: SparseTensor,
    weight: Tensor,
    bias: Tensor | None,
    stride: Triple = (1, 1, 1),
    padding: Triple = (0, 0, 0),
    indice_key: str | None = None,
    training: bool = False,
) -> SparseTensor:
    """Run one conv of ``kind`` through spconv; same semantics and weight layout as the torch backend."""
    import spconv.pytorch as spc

    ks: Triple = tuple(weight.shape[1:4])  # type: ignore[assignment]
    if indice_key is not None and isinstance(x.indice_dict.get(indice_key), KernelMap):
        raise ValueError(
            f"indice_key {indice_key!r} was built by the torch backend; use one backend per network"
        )
    mod = _spconv_module(kind, weight.shape[-1], weight.shape[0], ks, stride, padding, indice_key)
    st = spc.SparseConvTensor(
        x.features.contiguous(), x.coords.int().contiguous(), list(x.spatial_shape), x.batch_size
    )
    st.indice_dict = {k: v for k, v in x.indice_dict.items() if not isinstance(v, KernelMap)}
    out = mod._conv_forward(training, st, weight, bias)
    x.indice_dict.update(out.indice_dict)
    return SparseTensor(
        out.features, out.indices, tuple(out.spatial_shape), x.batch_size, x.indice_dict, validate=False
    )
