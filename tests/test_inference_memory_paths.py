"""The memory-lean inference paths give the values of the straightforward formulas they replace.

Points in boxes without the (chunk, M, 3) offset tensor, SIR blocks computed on row blocks when autograd is
off, the segmentation head on row blocks in eval, pre-voxelization pooled column by column, voxel means
without a copy of the kept points (bitwise equal, except where a GEMM runs on fewer rows: float rounding).
"""

from __future__ import annotations

import pytest
import torch

import fsd.models.sir as sir_module
import fsd.ops.points_in_boxes as pib
from fsd.models.config import SegVoteConfig, SIRConfig
from fsd.models.grouping import pre_voxelize
from fsd.models.segmentation import SegVoteHead
from fsd.models.sir import SIR
from fsd.ops.scatter import Groups, scatter_mean
from fsd.ops.voxelize import voxelize


def _broadcast_inside(xyz: torch.Tensor, boxes: torch.Tensor, margin: float) -> torch.Tensor:
    """The earlier formula: one (N, M, 3) offset tensor, rotation by -yaw, half extents plus margin."""
    half = boxes[:, 3:6] / 2 + margin
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    d = xyz[:, None, :] - boxes[None, :, :3]
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    return (lx.abs() <= half[:, 0]) & (ly.abs() <= half[:, 1]) & (d[..., 2].abs() <= half[:, 2])


@pytest.mark.parametrize("chunk_pairs", [7, 1000, 1 << 18])
@pytest.mark.parametrize("margin", [0.0, 0.25])
def test_points_in_boxes_equals_broadcast_formula(
    monkeypatch: pytest.MonkeyPatch, chunk_pairs: int, margin: float
) -> None:
    g = torch.Generator().manual_seed(0)
    boxes = torch.cat(
        [
            torch.rand(40, 3, generator=g) * 60 - 30,
            torch.rand(40, 3, generator=g) * 6 + 0.5,
            torch.rand(40, 1, generator=g) * 6.3 - 3.15,
        ],
        dim=1,
    )
    pts = torch.rand(3000, 3, generator=g) * 70 - 35
    # Points exactly on faces and corners of axis-aligned copies (boundaries count as inside).
    aligned = boxes.clone()
    aligned[:, 6] = 0
    face = aligned[:, :3] + aligned[:, 3:6] / 2
    near = boxes[:, :3].repeat(20, 1) + (torch.rand(800, 3, generator=g) - 0.5) * boxes[:, 3:6].repeat(20, 1)
    pts = torch.cat([pts, near, face, aligned[:, :3] - aligned[:, 3:6] / 2])
    all_boxes = torch.cat([boxes, aligned])
    monkeypatch.setattr(pib, "_CHUNK_PAIRS", chunk_pairs)
    ref = _broadcast_inside(pts, all_boxes, margin)
    assert torch.equal(pib.points_in_boxes_mask(pts, all_boxes, margin), ref)
    pi, bi = pib.points_in_boxes_pairs(pts, all_boxes, margin)
    nz = torch.nonzero(ref)
    assert torch.equal(pi, nz[:, 0]) and torch.equal(bi, nz[:, 1])
    assert torch.equal(pib.count_points_in_boxes(pts, all_boxes, margin), ref.sum(0))
    first = torch.where(ref.any(1), torch.argmax(ref.to(torch.uint8), 1), -1)
    assert torch.equal(pib.points_in_boxes_first(pts, all_boxes, margin), first)
    assert int(ref.sum()) > 500  # the case exercises many inside pairs


@pytest.mark.parametrize("rows", [64, 4096])
@pytest.mark.parametrize("rel_mlp", [True, False])
@pytest.mark.parametrize("n", [0, 500])
def test_sir_without_autograd_equals_autograd_path(
    monkeypatch: pytest.MonkeyPatch, rows: int, rel_mlp: bool, n: int
) -> None:
    monkeypatch.setattr(sir_module, "_ROWS", rows)  # 64: many row blocks, the last one partial
    torch.manual_seed(0)
    sir = SIR(20, 3, SIRConfig(num_blocks=3, hidden=32, rel_mlp=rel_mlp)).eval()
    ids = torch.randint(0, 30, (n,))
    groups = Groups.from_ids(ids, 30)
    feats, rel = torch.randn(n, 20), torch.randn(n, 3) * 5
    f_grad, g_grad = sir(feats, rel, ids, groups)
    with torch.no_grad():
        f_inf, g_inf = sir(feats, rel, ids, groups)
    # Bitwise equal with one MKL thread here; a BLAS may order a GEMM's sums by the row count, hence the
    # float32 rounding-level tolerance.
    torch.testing.assert_close(f_inf, f_grad.detach(), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(g_inf, g_grad.detach(), rtol=1e-6, atol=1e-6)
    assert f_grad.requires_grad and f_inf.shape == (n, 32) and g_inf.shape == (30, 192)


def test_pre_voxelize_equals_joint_mean() -> None:
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(5000, 3, generator=g) * torch.tensor([40.0, 40.0, 4.0]) - torch.tensor([20.0, 20.0, 2.0])
    bidx = torch.randint(0, 2, (5000,), generator=g)
    fields = torch.randn(5000, 11, generator=g)
    rng = (-20.0, -20.0, -2.0, 20.0, 20.0, 2.0)
    pre = pre_voxelize(xyz, bidx, fields, 0.5, rng)
    vox = voxelize(xyz, bidx, (0.5, 0.5, 0.5), rng, policy="clamp")
    joint = scatter_mean(torch.cat([xyz, fields], dim=1), Groups.from_ids(vox.point2voxel, len(vox)))
    assert torch.equal(pre.xyz, joint[:, :3]) and torch.equal(pre.fields, joint[:, 3:])
    assert torch.equal(pre.batch_idx, vox.coords[:, 0]) and torch.equal(pre.source, vox.point2voxel)


@pytest.mark.parametrize("policy", ["clamp", "drop"])
def test_voxel_means_equal_mean_of_kept_points(policy: str) -> None:
    g = torch.Generator().manual_seed(2)
    pts = torch.rand(4000, 4, generator=g) * 24 - 12  # some points outside the range
    vox = voxelize(pts, None, (0.7, 0.7, 0.7), (-10, -10, -10, 10, 10, 10), policy=policy)  # type: ignore[arg-type]
    kept = pts[vox.kept, :3].contiguous()
    ref = scatter_mean(kept, Groups.from_ids(vox.point2voxel[vox.kept], len(vox)))
    assert torch.equal(vox.means, ref)


def test_pre_voxelize_pieces_equal_one_tensor() -> None:
    g = torch.Generator().manual_seed(3)
    xyz = torch.rand(3000, 3, generator=g) * 20 - 10
    bidx = torch.zeros(3000, dtype=torch.long)
    pieces = [torch.randn(3000, c, generator=g) for c in (3, 1, 9)]
    rng = (-10.0, -10.0, -10.0, 10.0, 10.0, 10.0)
    for size in (0.4, None):
        one = pre_voxelize(xyz, bidx, torch.cat(pieces, dim=1), size, rng)
        many = pre_voxelize(xyz, bidx, pieces, size, rng)
        assert torch.equal(one.fields, many.fields) and torch.equal(one.xyz, many.xyz)


@pytest.mark.parametrize("n", [0, 20000])
def test_seg_head_inference_rows_equal_batched(n: int) -> None:
    torch.manual_seed(0)
    head = SegVoteHead(35, 3, SegVoteConfig()).eval()
    with torch.no_grad():  # non-trivial running statistics
        for m in head.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                assert m.running_mean is not None and m.running_var is not None
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.5, 2)
    feats = torch.randn(n, 35)
    ref_logits, ref_votes = head(feats)  # grad enabled: the batched path
    with torch.no_grad():
        logits, votes = head(feats)  # row blocks
    torch.testing.assert_close(logits, ref_logits.detach(), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(votes, ref_votes.detach(), rtol=1e-6, atol=1e-6)
