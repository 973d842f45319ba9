"""Sparse convolution against dense conv3d / conv_transpose3d on the densified grid (values and gradients)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from fsd.nn import (
    SparseConv3d,
    SparseInverseConv3d,
    SparseSequential,
    SparseTensor,
    SubMConv3d,
    apply_features,
)
from fsd.ops.kernels.spconv_backend import spconv_available, use_spconv
from fsd.ops.sparse_conv import (
    apply_kernel_map,
    build_subm_map,
    sparse_conv3d,
    sparse_inverse_conv3d,
    subm_conv3d,
)

DT = torch.float64


def _random_sparse(
    b: int, c: int, shape: tuple[int, int, int], density: float, seed: int, device: str = "cpu"
) -> tuple[SparseTensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(b, *shape, generator=g) < density
    coords = torch.nonzero(mask).int()
    feats = torch.randn(coords.shape[0], c, generator=g, dtype=DT)
    x = SparseTensor(feats.to(device).requires_grad_(True), coords.to(device), shape, b)
    return x, mask.to(device)


def _dense_weight(w: torch.Tensor) -> torch.Tensor:
    """[out, kz, ky, kx, in] -> conv3d's [out, in, kz, ky, kx]."""
    return w.permute(0, 4, 1, 2, 3)


def _site_values(dense: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    c = coords.long()
    return dense.permute(0, 2, 3, 4, 1)[c[:, 0], c[:, 1], c[:, 2], c[:, 3]]


def _grads(out: torch.Tensor, r: torch.Tensor, *params: torch.Tensor) -> list[torch.Tensor]:
    return list(torch.autograd.grad((out * r).sum(), params))


@pytest.mark.parametrize("kernel", [(3, 3, 3), (1, 3, 3), (3, 1, 5)])
def test_subm_equals_masked_dense_conv(kernel: tuple[int, int, int]) -> None:
    x, mask = _random_sparse(2, 3, (5, 7, 6), 0.25, seed=0)
    w = torch.randn(4, *kernel, 3, dtype=DT, requires_grad=True)
    bias = torch.randn(4, dtype=DT, requires_grad=True)
    y = subm_conv3d(x, w, bias)
    assert torch.equal(y.coords, x.coords) and y.spatial_shape == x.spatial_shape
    dense_in = SparseTensor(x.features, x.coords, x.spatial_shape, 2).dense()
    ref = _site_values(F.conv3d(dense_in, _dense_weight(w), bias, padding=[k // 2 for k in kernel]), x.coords)
    torch.testing.assert_close(y.features, ref, rtol=1e-10, atol=1e-10)
    r = torch.randn_like(ref)
    for g, gr in zip(_grads(y.features, r, x.features, w, bias), _grads(ref, r, x.features, w, bias)):
        torch.testing.assert_close(g, gr, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize(
    "kernel,stride,padding",
    [
        ((3, 3, 3), (2, 2, 2), (1, 1, 1)),
        ((2, 2, 2), (2, 2, 2), (0, 0, 0)),
        ((3, 1, 1), (2, 1, 1), (0, 0, 0)),
        ((3, 3, 3), (1, 1, 1), (0, 0, 0)),
        ((3, 3, 3), (2, 1, 2), (1, 0, 1)),
    ],
)
def test_strided_equals_dense_conv_and_reachable_sites(
    kernel: tuple[int, int, int], stride: tuple[int, int, int], padding: tuple[int, int, int]
) -> None:
    x, mask = _random_sparse(2, 3, (6, 7, 5), 0.15, seed=1)
    w = torch.randn(4, *kernel, 3, dtype=DT, requires_grad=True)
    y = sparse_conv3d(x, w, None, stride, padding)
    dense = F.conv3d(x.dense(), _dense_weight(w), stride=stride, padding=padding)
    assert y.spatial_shape == tuple(dense.shape[2:])
    reach = F.conv3d(
        mask[:, None].to(DT), torch.ones(1, 1, *kernel, dtype=DT), stride=stride, padding=padding
    )[:, 0]
    assert torch.equal(y.coords.long(), torch.nonzero(reach > 0))  # the reachable set, sorted (b, z, y, x)
    torch.testing.assert_close(y.dense(), dense, rtol=1e-10, atol=1e-10)  # zero elsewhere too
    r = torch.randn_like(y.features)
    ref = _site_values(dense, y.coords)
    for g, gr in zip(_grads(y.features, r, x.features, w), _grads(ref, r, x.features, w)):
        torch.testing.assert_close(g, gr, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("kernel,stride,padding", [(3, 2, 1), (2, 2, 0), ((3, 3, 1), (2, 2, 1), (1, 1, 0))])
def test_inverse_equals_conv_transpose_at_paired_sites(
    kernel: object, stride: object, padding: object
) -> None:
    x, mask = _random_sparse(1, 2, (6, 5, 7), 0.2, seed=2)
    ks = (kernel,) * 3 if isinstance(kernel, int) else kernel
    st_ = (stride,) * 3 if isinstance(stride, int) else stride
    pd = (padding,) * 3 if isinstance(padding, int) else padding
    w_down = torch.randn(3, *ks, 2, dtype=DT)
    down = sparse_conv3d(x, w_down, None, st_, pd, indice_key="d1")
    mid = down.replace_features(down.features.detach().requires_grad_(True))
    w_up = torch.randn(4, *ks, 3, dtype=DT, requires_grad=True)
    b_up = torch.randn(4, dtype=DT, requires_grad=True)
    up = sparse_inverse_conv3d(mid, w_up, "d1", b_up)
    assert torch.equal(up.coords, x.coords) and up.spatial_shape == x.spatial_shape
    out_pad = [
        d - ((o - 1) * s - 2 * p + k)
        for d, o, s, p, k in zip(x.spatial_shape, mid.spatial_shape, st_, pd, ks)
    ]
    dense = F.conv_transpose3d(mid.dense(), w_up.permute(4, 0, 1, 2, 3), b_up, st_, pd, out_pad)
    ref = _site_values(dense, x.coords)
    torch.testing.assert_close(up.features, ref, rtol=1e-10, atol=1e-10)
    r = torch.randn_like(ref)
    for g, gr in zip(
        _grads(up.features, r, mid.features, w_up, b_up), _grads(ref, r, mid.features, w_up, b_up)
    ):
        torch.testing.assert_close(g, gr, rtol=1e-10, atol=1e-10)


def test_gradcheck_gather_gemm_scatter() -> None:
    x, _ = _random_sparse(1, 2, (3, 4, 3), 0.5, seed=3)
    kmap = build_subm_map(x.coords, x.spatial_shape, (3, 3, 3))
    w = torch.randn(2, 3, 3, 3, 2, dtype=DT, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f, ww: apply_kernel_map(f, ww, kmap), (x.features, w))


def test_indice_key_reuse_and_unet_roundtrip() -> None:
    torch.manual_seed(0)
    x, _ = _random_sparse(2, 4, (8, 12, 12), 0.08, seed=4)
    x = SparseTensor(x.features.float().detach(), x.coords, x.spatial_shape, 2)
    net = SparseSequential(
        SubMConv3d(4, 8, 3, bias=False, indice_key="s0"),
        nn.BatchNorm1d(8),
        nn.ReLU(),
        SubMConv3d(8, 8, 3, bias=False, indice_key="s0"),
        nn.BatchNorm1d(8),
        nn.ReLU(),
        SparseConv3d(8, 16, 3, stride=2, padding=1, bias=False, indice_key="down0"),
        nn.BatchNorm1d(16),
        nn.ReLU(),
        SubMConv3d(16, 16, 3, indice_key="s1"),
        SparseInverseConv3d(16, 8, 3, indice_key="down0"),
        SubMConv3d(8, 2, 1),
    )
    y = net(x)
    assert torch.equal(y.coords, x.coords) and y.features.shape == (x.features.shape[0], 2)
    assert set(x.indice_dict) == {"s0", "down0", "s1"}  # one map per key, shared by all derived tensors
    s0 = x.indice_dict["s0"]
    y.features.square().sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    # Reusing the cached map gives the same result as building it again.
    conv = net[3]
    feats = torch.randn(x.features.shape[0], 8)
    again = conv(x.replace_features(feats))
    assert x.indice_dict["s0"] is s0
    fresh = subm_conv3d(SparseTensor(feats, x.coords, x.spatial_shape, 2), conv.weight, conv.bias)
    torch.testing.assert_close(again.features, fresh.features)
    assert net[0].weight.shape == (8, 3, 3, 3, 4)  # spconv 2.x layout [out, kz, ky, kx, in]
    relu = apply_features(again, nn.ReLU())
    assert (relu.features >= 0).all()


@settings(max_examples=25, deadline=None)
@given(
    st.integers(1, 2),
    st.integers(1, 5),
    st.integers(1, 5),
    st.integers(1, 5),
    st.floats(0.0, 1.0),
    st.integers(0, 10_000),
    st.sampled_from([(3, 1, 1), (3, 2, 1), (2, 2, 0), (1, 1, 0)]),
)
def test_property_random_grids(
    b: int, z: int, y: int, x_: int, density: float, seed: int, ksp: tuple[int, int, int]
) -> None:
    x, mask = _random_sparse(b, 2, (z, y, x_), density, seed)
    k, s, p = ksp
    w = torch.randn(3, k, k, k, 2, dtype=DT)
    if k % 2 == 1:
        sub = subm_conv3d(x, w)
        ref = _site_values(F.conv3d(x.dense(), _dense_weight(w), padding=k // 2), x.coords)
        torch.testing.assert_close(sub.features, ref, rtol=1e-10, atol=1e-10)
    if min(z, y, x_) + 2 * p < k:
        with pytest.raises(ValueError, match="empty output grid"):
            sparse_conv3d(x, w, None, s, p)
        return
    down = sparse_conv3d(x, w, None, s, p, indice_key="k")
    torch.testing.assert_close(
        down.dense(), F.conv3d(x.dense(), _dense_weight(w), stride=s, padding=p), rtol=1e-10, atol=1e-10
    )
    up = sparse_inverse_conv3d(down, torch.randn(2, k, k, k, 3, dtype=DT), "k")
    assert torch.equal(up.coords, x.coords) and up.features.shape == x.features.shape


def test_dense_bev_and_from_dense() -> None:
    x, mask = _random_sparse(2, 3, (4, 5, 6), 0.3, seed=5)
    d = x.dense()
    assert d.shape == (2, 3, 4, 5, 6)
    assert torch.equal((d != 0).any(dim=1), mask)
    bev = x.to_bev()
    assert bev.shape == (2, 12, 5, 6)
    c = x.coords[0].long()
    assert torch.equal(bev[c[0], 1 * 4 + c[1], c[2], c[3]], x.features[0, 1])  # channel index c * Z + z
    back = SparseTensor.from_dense(d.detach())
    assert torch.equal(back.coords, x.coords.long()) and torch.equal(back.features, x.features.detach())


def test_empty_inputs_give_empty_outputs() -> None:
    e = SparseTensor(torch.zeros(0, 3), torch.zeros(0, 4, dtype=torch.int32), (4, 4, 4), 1)
    w = torch.randn(5, 3, 3, 3, 3)
    assert subm_conv3d(e, w).features.shape == (0, 5)
    down = sparse_conv3d(e, w, None, 2, 1, indice_key="d")
    assert down.features.shape == (0, 5) and down.spatial_shape == (2, 2, 2)
    up = sparse_inverse_conv3d(down, torch.randn(3, 3, 3, 3, 5), "d")
    assert up.features.shape == (0, 3)
    assert e.dense().shape == (1, 3, 4, 4, 4)
    net = SparseSequential(SubMConv3d(3, 4), nn.BatchNorm1d(4), nn.ReLU())  # training-mode BN
    assert net(e).features.shape == (0, 4)


def test_bad_input_errors() -> None:
    f = torch.zeros(2, 3)
    good = torch.tensor([[0, 0, 0, 0], [0, 1, 1, 1]], dtype=torch.int32)
    with pytest.raises(ValueError, match="int32 or int64"):
        SparseTensor(f, good.float(), (4, 4, 4), 1)
    with pytest.raises(ValueError, match=r"\(V, 4\)"):
        SparseTensor(f, good[:, :3], (4, 4, 4), 1)
    with pytest.raises(ValueError, match="outside"):
        SparseTensor(f, good + torch.tensor([0, 0, 0, 3], dtype=torch.int32), (4, 4, 4), 1)
    with pytest.raises(ValueError, match=r"\(b\)"):
        SparseTensor(f, good + torch.tensor([1, 0, 0, 0], dtype=torch.int32), (4, 4, 4), 1)
    with pytest.raises(ValueError, match="duplicate"):
        SparseTensor(f, torch.zeros(2, 4, dtype=torch.int32), (4, 4, 4), 1)
    with pytest.raises(ValueError, match="rows"):
        SparseTensor(torch.zeros(3, 3), good, (4, 4, 4), 1)
    x = SparseTensor(f, good, (4, 4, 4), 1)
    with pytest.raises(ValueError, match="channels"):
        SubMConv3d(5, 2)(x)
    with pytest.raises(ValueError, match="channels"):
        subm_conv3d(x, torch.zeros(2, 3, 3, 3, 5))
    with pytest.raises(ValueError, match="odd"):
        SubMConv3d(3, 2, 2)
    with pytest.raises(ValueError, match="stride 1"):
        SubMConv3d(3, 2, 3, stride=2)
    spconv_style = SubMConv3d(3, 2, 3, padding=1, bias=False, indice_key="k")
    assert spconv_style(x).features.shape == (2, 2)
    with pytest.raises(ValueError, match="no kernel map"):
        sparse_inverse_conv3d(x, torch.zeros(2, 3, 3, 3, 3), "missing")
    down = sparse_conv3d(x, torch.zeros(2, 3, 3, 3, 3), None, 2, 1, indice_key="d")
    with pytest.raises(ValueError, match="paired"):
        sparse_inverse_conv3d(down, torch.zeros(3, 2, 2, 2, 2), "d")
    with pytest.raises(ValueError, match="is not the output"):
        sparse_inverse_conv3d(x.replace_features(torch.zeros(2, 2)), torch.zeros(3, 3, 3, 3, 2), "d")
    with pytest.raises(ValueError, match="needs the indice_key"):
        SparseInverseConv3d(3, 2, 3)
    subm_conv3d(x, torch.zeros(2, 3, 3, 3, 3), indice_key="s")
    with pytest.raises(ValueError, match="other sites"):
        subm_conv3d(
            down.replace_features(torch.zeros(down.features.shape[0], 3)),
            torch.zeros(2, 3, 3, 3, 3),
            indice_key="s",
        )


def test_backend_selection(monkeypatch: pytest.MonkeyPatch) -> None:
    cpu = torch.device("cpu")
    assert not use_spconv(cpu, "torch")
    assert not use_spconv(cpu, "auto")  # spconv is only used on CUDA
    with pytest.raises(ValueError, match="backend"):
        use_spconv(cpu, "bogus")
    monkeypatch.setenv("FSD_SPARSE_BACKEND", "spconv")
    with pytest.raises(ValueError, match="spconv"):
        use_spconv(cpu, "auto")
    monkeypatch.setenv("FSD_SPARSE_BACKEND", "torch")
    assert not use_spconv(torch.device("cuda"), "auto")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_torch_backend_on_cuda_matches_cpu() -> None:
    x, _ = _random_sparse(2, 3, (6, 8, 8), 0.2, seed=6)
    w = torch.randn(4, 3, 3, 3, 3, dtype=DT)
    cpu = sparse_conv3d(x, w, None, 2, 1)
    xc = SparseTensor(x.features.detach().cuda(), x.coords.cuda(), x.spatial_shape, 2)
    gpu = sparse_conv3d(xc, w.cuda(), None, 2, 1)
    assert torch.equal(gpu.coords.cpu(), cpu.coords)
    torch.testing.assert_close(gpu.features.cpu(), cpu.features.detach())
    torch.testing.assert_close(subm_conv3d(xc, w.cuda()).features.cpu(), subm_conv3d(x, w).features.detach())


@pytest.mark.skipif(
    not (torch.cuda.is_available() and spconv_available()), reason="needs CUDA and spconv (spconv.pytorch)"
)
def test_spconv_backend_matches_torch_backend() -> None:
    torch.manual_seed(0)
    x, _ = _random_sparse(2, 4, (10, 16, 16), 0.1, seed=7)
    xc = SparseTensor(x.features.detach().float().cuda(), x.coords.cuda(), x.spatial_shape, 2)
    layers = [
        SubMConv3d(4, 8, 3, indice_key="s"),
        SparseConv3d(8, 8, 3, 2, 1, indice_key="d"),
        SparseInverseConv3d(8, 4, 3, indice_key="d"),
    ]
    ours = SparseSequential(*[lay.cuda() for lay in layers])
    theirs = SparseSequential(
        SubMConv3d(4, 8, 3, indice_key="s", backend="spconv"),
        SparseConv3d(8, 8, 3, 2, 1, indice_key="d", backend="spconv"),
        SparseInverseConv3d(8, 4, 3, indice_key="d", backend="spconv"),
    ).cuda()
    for mod in ours:
        mod.backend = "torch"
    theirs.load_state_dict(ours.state_dict())  # same parameter names and layout
    a = ours(SparseTensor(xc.features, xc.coords, xc.spatial_shape, 2))
    b = theirs(SparseTensor(xc.features, xc.coords, xc.spatial_shape, 2))
    torch.testing.assert_close(b.dense(), a.dense(), rtol=1e-3, atol=1e-3)


def test_binary_search_path_equals_table_path(monkeypatch: pytest.MonkeyPatch) -> None:
    import fsd.ops.sparse_conv as sc

    x, _ = _random_sparse(2, 1, (5, 9, 7), 0.3, seed=8)
    table = build_subm_map(x.coords, x.spatial_shape, (3, 3, 3))
    strided_table = sc.build_strided_map(x.coords, x.spatial_shape, 2, (3, 3, 3), (2, 2, 2), (1, 1, 1))
    monkeypatch.setattr(sc, "_TABLE_MIN_CELLS", 0)
    monkeypatch.setattr(sc, "_TABLE_CELLS_PER_QUERY", 0)
    search = build_subm_map(x.coords, x.spatial_shape, (3, 3, 3))
    strided_sort = sc.build_strided_map(x.coords, x.spatial_shape, 2, (3, 3, 3), (2, 2, 2), (1, 1, 1))
    for name in ["in_idx", "out_idx", "out_coords"]:
        assert torch.equal(getattr(strided_table, name), getattr(strided_sort, name))
    assert strided_table.bounds == strided_sort.bounds
    assert table.bounds == search.bounds
    for k in range(27):
        a, b = table.bounds[k], table.bounds[k + 1]
        pt = sorted(zip(table.in_idx[a:b].tolist(), table.out_idx[a:b].tolist()))
        ps = sorted(zip(search.in_idx[a:b].tolist(), search.out_idx[a:b].tolist()))
        assert pt == ps


def test_spconv_glue_with_a_stand_in_module(monkeypatch: pytest.MonkeyPatch) -> None:
    """The backend's mapping onto spconv (module kinds, arguments, indice_dict round trip), with a stand-in
    ``spconv.pytorch`` that computes with the torch backend; the real equality test needs CUDA + spconv."""
    import sys
    import types

    import fsd.ops.kernels.spconv_backend as sb

    created: list[tuple[str, tuple[object, ...], dict[str, object]]] = []

    class FakeTensor:
        def __init__(
            self, features: torch.Tensor, indices: torch.Tensor, shape: list[int], batch: int
        ) -> None:
            assert indices.dtype == torch.int32  # spconv wants int32 indices
            self.features, self.indices, self.spatial_shape, self.batch_size = features, indices, shape, batch
            self.indice_dict: dict[str, object] = {}

    def make(kind: str) -> type:
        class FakeConv(nn.Module):
            def __init__(self, *args: object, **kwargs: object) -> None:
                super().__init__()
                created.append((kind, args, kwargs))
                self.kwargs = kwargs
                self.weight = nn.Parameter(torch.zeros(1))

            def _conv_forward(
                self, training: bool, st: FakeTensor, weight: torch.Tensor, bias: torch.Tensor | None
            ) -> FakeTensor:
                x = SparseTensor(
                    st.features,
                    st.indices,
                    st.spatial_shape,
                    st.batch_size,
                    {k: v[1] for k, v in st.indice_dict.items()},
                )
                key = self.kwargs.get("indice_key")
                if kind == "subm":
                    y = subm_conv3d(x, weight, bias, key)  # type: ignore[arg-type]
                elif kind == "conv":
                    y = sparse_conv3d(x, weight, bias, self.kwargs["stride"], self.kwargs["padding"], key)  # type: ignore[arg-type]
                else:
                    y = sparse_inverse_conv3d(x, weight, key, bias)  # type: ignore[arg-type]
                out = FakeTensor(y.features, y.coords.int(), list(y.spatial_shape), y.batch_size)
                out.indice_dict = {k: ("spconv", v) for k, v in y.indice_dict.items()}
                return out

        return FakeConv

    fake = types.ModuleType("spconv.pytorch")
    fake.SparseConvTensor = FakeTensor  # type: ignore[attr-defined]
    fake.SubMConv3d = make("subm")  # type: ignore[attr-defined]
    fake.SparseConv3d = make("conv")  # type: ignore[attr-defined]
    fake.SparseInverseConv3d = make("inverse")  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "spconv", types.ModuleType("spconv"))
    monkeypatch.setitem(sys.modules, "spconv.pytorch", fake)
    sb._spconv_module.cache_clear()

    x, _ = _random_sparse(1, 2, (6, 6, 6), 0.3, seed=9)
    x = SparseTensor(x.features.detach(), x.coords, x.spatial_shape, 1)
    w1, w2, w3 = (
        torch.randn(3, 3, 3, 3, 2, dtype=DT),
        torch.randn(4, 3, 3, 3, 3, dtype=DT),
        torch.randn(2, 3, 3, 3, 4, dtype=DT),
    )
    a = sb.spconv_conv3d("subm", x, w1, None, indice_key="s")
    b = sb.spconv_conv3d("conv", a, w2, None, (2, 2, 2), (1, 1, 1), indice_key="d")
    c = sb.spconv_conv3d("inverse", b, w3, None, indice_key="d")
    assert [k for k, _, _ in created] == ["subm", "conv", "inverse"]
    assert created[1][1] == (3, 4, (3, 3, 3)) and created[1][2]["stride"] == (2, 2, 2)
    assert set(x.indice_dict) == {"s", "d"}  # spconv's maps are kept in our shared dict
    ref = sparse_inverse_conv3d(sparse_conv3d(subm_conv3d(x, w1), w2, None, 2, 1, "d2"), w3, "d2")
    torch.testing.assert_close(c.features, ref.features)
    with pytest.raises(ValueError, match="torch backend"):
        subm_conv3d(x, w1, indice_key="t")
        sb.spconv_conv3d("subm", x, w1, None, indice_key="t")
    sb._spconv_module.cache_clear()
