"""FSD model parts against slow references: box codes, VFE, seg/vote targets and loss masking, foreground
selection, CCL grouping, SIR (Eq. 1-2 with per-group loops), stage-1 assignment, group-correction geometry and
RoI point sets, SST windows, sparse U-Net shapes and gradients."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from fsd.data.transforms import points_in_boxes as np_points_in_boxes
from fsd.models.box_coding import (
    decode_group,
    decode_residual,
    direction_bin,
    encode_group,
    encode_residual,
    flip_min_corner_loss,
    flip_min_l1,
    flip_to_nearest,
    heading_from_bin,
)
from fsd.models.config import GroupingConfig, HeadConfig, SegVoteConfig, SIRConfig, SSTConfig, UNetConfig
from fsd.models.encoders.sst import SSTEncoder, window_partition
from fsd.models.encoders.voxel_feature import DynamicVFE, make_grid
from fsd.models.group_correction import points_in_rois, roi_geometry
from fsd.models.grouping import make_groups, pre_voxelize, score_buffer, select_foreground
from fsd.models.heads import SparseHead, assign_groups_to_gt
from fsd.models.losses import paper_iou_label, release_iou_label
from fsd.models.segmentation import BACKGROUND, IGNORE, SegVoteHead, decode_votes, encode_votes, point_targets
from fsd.models.sir import SIRBlock
from fsd.ops.iou3d import box_corners
from fsd.ops.scatter import Groups
from fsd.structures import Boxes3D

pytestmark = pytest.mark.usefixtures("one_thread_seed0")


def random_boxes(n: int, gen: torch.Generator) -> torch.Tensor:
    c = torch.rand(n, 3, generator=gen) * 40 - 20
    d = torch.rand(n, 3, generator=gen) * 4 + 0.5
    yaw = torch.rand(n, 1, generator=gen) * 2 * math.pi - math.pi
    return torch.cat([c, d, yaw], 1).double()


def test_flip_aware_yaw_helpers_against_loops():
    g = torch.Generator().manual_seed(3)
    boxes = random_boxes(40, g)
    # corners equal the numpy structure's (same order)
    np.testing.assert_allclose(box_corners(boxes).numpy(), Boxes3D(boxes.numpy()).corners(), atol=1e-12)
    yaw, ref = boxes[:, 6], random_boxes(40, g)[:, 6]
    near = flip_to_nearest(yaw, ref)
    for y, r, n in zip(yaw.tolist(), ref.tolist(), near.tolist()):
        cands = [y, y + math.pi]
        best = min(cands, key=lambda a: abs(math.remainder(a - r, 2 * math.pi)))
        assert abs(math.remainder(n - best, 2 * math.pi)) < 1e-9 and -math.pi <= n < math.pi
    pred = torch.randn(40, 2, generator=g, dtype=torch.float64)
    ref_l1 = [
        min(abs(p0 - math.sin(y)) + abs(p1 - math.cos(y)), abs(p0 + math.sin(y)) + abs(p1 + math.cos(y)))
        for (p0, p1), y in zip(pred.tolist(), yaw.tolist())
    ]
    np.testing.assert_allclose(flip_min_l1(pred, yaw).numpy(), ref_l1, atol=1e-12)
    # the corner loss is zero for the box and for its heading-flipped copy, positive for a shifted box
    flipped = boxes.clone()
    flipped[:, 6] += math.pi
    assert flip_min_corner_loss(boxes, boxes).abs().max() < 1e-12
    assert flip_min_corner_loss(flipped, boxes).abs().max() < 1e-9
    shifted = boxes.clone()
    shifted[:, 0] += 0.5
    np.testing.assert_allclose(flip_min_corner_loss(shifted, boxes).numpy(), 0.125, atol=1e-9)


def test_direction_bin_and_decode_round_trip_every_heading():
    # Reference by formula: the half-turn index floor(((yaw - offset) mod 2 pi) / pi); the decoded heading is
    # the regressed axis (either mode, any wrap) put into that half-turn, i.e. the GT heading itself.
    g = torch.Generator().manual_seed(0)
    yaw = (torch.rand(4000, generator=g, dtype=torch.float64) * 6 - 3) * math.pi
    for offset in (0.0, math.pi / 4, -1.0):
        ref = [math.fmod(y - offset + 8 * math.pi, 2 * math.pi) // math.pi == 1 for y in yaw.tolist()]
        upper = direction_bin(yaw, offset)
        assert upper.tolist() == ref
        for shift in (0.0, math.pi, -math.pi, 2 * math.pi):
            back = heading_from_bin(yaw + shift, upper, offset)
            err = torch.remainder(back - yaw + math.pi, 2 * math.pi) - math.pi
            assert err.abs().max() < 1e-9 and back.min() >= -math.pi and back.max() < math.pi
        # the decoded heading lies in the chosen half-turn
        for flag in (False, True):
            out = heading_from_bin(yaw, torch.full_like(upper, flag), offset)
            assert bool((direction_bin(out, offset) == flag).all())


def test_direction_bin_target_ignores_the_regressed_mode_and_decodes_the_gt():
    cfg = HeadConfig(shared=(16,), yaw_loss="flip_min", direction_weight=0.2, direction_target="bin")
    head = SparseHead(8, 1, cfg)
    g = torch.Generator().manual_seed(3)
    n = 64
    gt = random_boxes(n, g).float()
    centres = gt[:, :3].clone()
    pos = torch.ones(n, dtype=torch.bool)
    logits = torch.zeros(n)
    direction = torch.randn(n, generator=g)
    codes = encode_group(gt, centres)
    flipped = codes.clone()
    flipped[:, 6:8] = -flipped[:, 6:8]  # the other mode of the axis: yaw + pi
    a = head.loss(logits, codes, centres, pos, gt, direction)
    b = head.loss(logits, flipped, centres, pos, gt, direction)
    # flip_min: both modes are exact; the direction target is the GT's half-turn in both cases
    assert float(a["loss_rot"]) < 1e-5 and float(b["loss_rot"]) < 1e-5
    assert torch.equal(a["loss_dir"], b["loss_dir"])
    upper = direction_bin(gt[:, 6], cfg.direction_offset).float()
    ref = 0.2 * torch.nn.functional.binary_cross_entropy_with_logits(direction, upper, reduction="sum") / n
    torch.testing.assert_close(a["loss_dir"], ref)
    # a logit that agrees with the target decodes the GT heading from either mode
    sure = (upper * 2 - 1) * 5
    for c in (codes, flipped):
        err = torch.remainder(head.decode(c, centres, sure)[:, 6] - gt[:, 6] + math.pi, 2 * math.pi) - math.pi
        assert err.abs().max() < 1e-4


def test_direction_logit_flips_decoded_heading():
    cfg = HeadConfig(shared=(16,), yaw_loss="flip_min", direction_weight=0.2, direction_target="regressed")
    head = SparseHead(8, 2, cfg)
    codes = torch.zeros(3, 8)
    codes[:, 7] = 1.0  # yaw 0
    boxes = head.decode(codes, torch.zeros(3, 3), torch.tensor([-1.0, 2.0, 0.5]))
    np.testing.assert_allclose(boxes[:, 6].abs().numpy(), [0.0, math.pi, math.pi], atol=1e-6)
    feats = torch.randn(5, 8, requires_grad=True)
    logits, codes, direction = head(feats, torch.tensor([0, 1, 0, 1, 1]))
    assert direction is not None and direction.shape == (5,)
    target = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 3.0]]).repeat(5, 1)
    pos = torch.tensor([True, True, False, True, False])
    loss = head.loss(logits, codes, torch.zeros(5, 3), pos, target, direction)
    assert set(loss) >= {"loss_dir", "loss_rot"}
    sum(loss.values()).backward()
    d0 = head.classes[0].direction
    assert feats.grad is not None and d0 is not None and d0[-1].weight.grad is not None


def test_box_codes_round_trip():
    g = torch.Generator().manual_seed(1)
    boxes = random_boxes(50, g)
    centres = boxes[:, :3] + torch.randn(50, 3, generator=g, dtype=torch.float64)
    codes = encode_group(boxes, centres)
    assert codes.shape == (50, 8)
    torch.testing.assert_close(codes[:, :3], boxes[:, :3] - centres)
    torch.testing.assert_close(decode_group(codes, centres), boxes)
    rois = random_boxes(50, g)
    res = encode_residual(boxes, rois)
    torch.testing.assert_close(decode_residual(res, rois), boxes)
    # The residual of a RoI to itself is the identity code.
    ident = encode_residual(rois, rois)
    torch.testing.assert_close(ident, torch.tensor([0.0] * 7 + [1.0], dtype=torch.float64).expand(50, 8))
    # Canonical frame: a target 1 m ahead along the RoI heading is +x local.
    ahead = rois.clone()
    ahead[:, 0] += rois[:, 6].cos()
    ahead[:, 1] += rois[:, 6].sin()
    torch.testing.assert_close(
        encode_residual(ahead, rois)[:, :3], torch.tensor([1.0, 0, 0], dtype=torch.float64).expand(50, 3)
    )


def test_vfe_matches_reference():
    g = torch.Generator().manual_seed(2)
    pts = torch.cat([torch.rand(300, 3, generator=g) * 4, torch.rand(300, 1, generator=g)], 1)
    b = (torch.rand(300, generator=g) < 0.5).long()
    rng = (0.0, 0.0, 0.0, 4.0, 4.0, 4.0)
    grid = make_grid(pts[:, :3], b, 2, (1.0, 1.0, 1.0), rng)
    vfe = DynamicVFE(4, (8, 16)).eval()
    out = vfe(pts, grid)
    assert out.shape == (grid.coords.shape[0], 16)
    # Reference: loop over voxels.
    key = [tuple(x) for x in grid.coords.tolist()]
    for v in range(0, len(key), 7):
        m = grid.point2voxel == v
        p = pts[m]
        centre = grid.coords[v, [3, 2, 1]].float() + 0.5
        f = torch.cat([p, p[:, :3] - p[:, :3].mean(0), p[:, :3] - centre], 1)
        h1 = vfe.layers[0](f)
        f2 = torch.cat([h1, h1.max(0).values.expand_as(h1)], 1)
        h2 = vfe.layers[1](f2)
        torch.testing.assert_close(out[v], h2.max(0).values, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("ignored_boxes", ["background", "ignore"])
def test_point_targets_and_vote_loss_masking(ignored_boxes):
    g = torch.Generator().manual_seed(3)
    boxes = torch.tensor(
        [
            [0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3],
            [6.0, 0.0, 0.0, 1.0, 1.0, 1.8, 0.0],
            [0.0, 6.0, 0.0, 2.0, 2.0, 2.0, 0.0],
        ]
    )
    labels = torch.tensor([0, 1, -1])
    xyz = torch.rand(500, 3, generator=g) * torch.tensor([12.0, 12.0, 2.0]) - torch.tensor([3.0, 3.0, 1.0])
    b = torch.zeros(500, dtype=torch.long)
    lab, off = point_targets(xyz, b, [boxes], [labels], ignored_boxes)
    inside = np_points_in_boxes(xyz.numpy(), boxes.numpy())
    expect = np.full(500, BACKGROUND)
    for j in range(3):
        if labels[j] < 0 and ignored_boxes == "background":
            continue  # the release drops boxes labelled -1 before the targets: their points stay background
        expect[inside[:, j] & (expect == BACKGROUND)] = labels[j].item() if labels[j] >= 0 else IGNORE
    assert (expect == IGNORE).any() == (ignored_boxes == "ignore")
    np.testing.assert_array_equal(lab.numpy(), expect)
    fg = lab >= 0
    torch.testing.assert_close(off[fg], boxes[lab[fg], :3] - xyz[fg])
    # sign*sqrt encoding round trip
    d = torch.randn(100, 3) * 5
    torch.testing.assert_close(decode_votes(encode_votes(d, True), True), d)
    # the vote loss only reaches foreground points and only their class's channels
    head = SegVoteHead(8, 3, SegVoteConfig(hidden=(16,)))
    logits = torch.zeros(500, 3, requires_grad=True)
    votes = torch.zeros(500, 9, requires_grad=True)
    loss = head.loss(logits, votes, lab, off)
    assert set(loss) == {"loss_seg", "loss_vote"}
    loss["loss_vote"].backward()
    grad = votes.grad.abs() > 0
    assert not grad[~fg].any()
    for i in fg.nonzero().flatten().tolist():
        c = int(lab[i])
        assert not grad[i, [k for k in range(9) if k // 3 != c]].any()
    # ignored points get no segmentation gradient
    logits.grad = None
    head.loss(logits, votes, lab, off)["loss_seg"].backward()
    assert (logits.grad[lab == IGNORE] == 0).all() and (logits.grad[lab == BACKGROUND] != 0).all()


def test_pre_voxelize_averages_fields():
    xyz = torch.tensor([[0.01, 0.01, 0.01], [0.05, 0.05, 0.05], [0.5, 0.5, 0.5]])
    fields = torch.tensor([[1.0], [3.0], [10.0]])
    pre = pre_voxelize(xyz, torch.zeros(3, dtype=torch.long), fields, 0.1, (0.0, 0.0, 0.0, 1.0, 1.0, 1.0))
    assert pre.xyz.shape == (2, 3)
    order = torch.argsort(pre.fields[:, 0])
    torch.testing.assert_close(pre.fields[order, 0], torch.tensor([2.0, 10.0]))
    torch.testing.assert_close(pre.xyz[order[0]], torch.tensor([0.03, 0.03, 0.03]))
    assert pre.source[0] == pre.source[1] != pre.source[2]


def test_foreground_selection_warmup_threshold_and_buffer():
    cfg = GroupingConfig(
        score_thresholds=(0.5, 0.5),
        warmup_iters=10,
        warmup_topk=(2, 1),
        warmup_scope="sample",
        buffer_start=0.2,
        buffer_decay_iters=10,
        vote_voxel_sizes=(0.1, 0.1),
        connect_dists=(0.5, 0.5),
    )
    scores = torch.tensor([[0.9, 0.1], [0.8, 0.6], [0.1, 0.65], [0.05, 0.01], [0.02, 0.03]])
    b = torch.tensor([0, 0, 0, 1, 1])
    pi, ci = select_foreground(scores, b, 2, cfg, step=0, training=True)
    got = set(zip(pi.tolist(), ci.tolist()))
    # top-2 class 0 and top-1 class 1 per sample
    assert got == {(0, 0), (1, 0), (2, 1), (3, 0), (4, 0), (4, 1)}
    # the release's scope: the k best of the batch per class, then at least one pair per sample
    batch_cfg = dataclasses.replace(cfg, warmup_scope="batch")
    pi, ci = select_foreground(scores, b, 2, batch_cfg, step=0, training=True)
    assert set(zip(pi.tolist(), ci.tolist())) == {(0, 0), (1, 0), (2, 1), (3, 0)}
    assert score_buffer(cfg, 15) == pytest.approx(0.1) and score_buffer(cfg, 25) == 0.0
    pi, ci = select_foreground(scores, b, 2, cfg, step=15, training=True)  # threshold 0.6
    got = set(zip(pi.tolist(), ci.tolist()))
    # sample 1 keeps its single best (point, class) pair
    assert got == {(0, 0), (1, 0), (2, 1), (3, 0)}
    pi, ci = select_foreground(scores, b, 2, cfg, step=15, training=False)  # threshold 0.5, no minimum
    assert set(zip(pi.tolist(), ci.tolist())) == {(0, 0), (1, 0), (1, 1), (2, 1)}


def test_grouping_ccl_per_class_and_sample():
    cfg = GroupingConfig(
        score_thresholds=(0.5, 0.5),
        warmup_topk=(1, 1),
        vote_voxel_sizes=(0.3, 0.05),
        connect_dists=(0.6, 0.1),
        min_votes=2,
    )
    # class 0: two clusters 0.5 m apart (one group at 0.6 m), plus a lone vote (dropped: < 2 votes)
    c0 = torch.tensor([[0.0, 0.0], [0.05, 0.02], [0.5, 0.0], [0.52, 0.03], [10.0, 10.0]])
    # class 1: the same two clusters but 0.1 m distance -> two groups
    c1 = torch.tensor([[0.0, 0.0], [0.01, 0.01], [0.5, 0.0], [0.51, 0.01]])
    centres = torch.cat([torch.cat([c0, torch.zeros(5, 1)], 1), torch.cat([c1, torch.zeros(4, 1)], 1)])
    cls = torch.tensor([0] * 5 + [1] * 4)
    point_idx = torch.arange(9)
    g = make_groups(point_idx, cls, centres, torch.zeros(9, dtype=torch.long), 2, cfg)
    assert g.num_groups == 3
    assert 4 not in g.point_idx.tolist()
    assert sorted(g.group_class.tolist()) == [0, 1, 1]
    # same centres in two samples never merge
    g2 = make_groups(
        torch.arange(4), torch.zeros(4, dtype=torch.long), centres[:4], torch.tensor([0, 0, 1, 1]), 2, cfg
    )
    assert g2.num_groups == 2 and sorted(g2.group_batch.tolist()) == [0, 1]
    # group centre is the mean voted centre of its members
    for m in range(g.num_groups):
        mem = g.group_ids == m
        torch.testing.assert_close(g.group_centre[m], g.centres[mem].mean(0))


def test_sir_block_matches_equations():
    torch.manual_seed(4)
    s, c, h = 40, 6, 8
    feats = torch.randn(s, c, requires_grad=True)
    xyz = torch.randn(s, 3)
    ids = torch.randint(0, 5, (s,))
    votes = torch.randn(s, 3)
    groups = Groups.from_ids(ids, 5)
    block = SIRBlock(c, 3, h, SIRConfig(rel_mlp=False, concat_rel=True))
    centre = torch.stack([votes[ids == m].mean(0) if (ids == m).any() else torch.zeros(3) for m in range(5)])
    rel = xyz - centre[ids]
    out, pooled = block(feats, rel, ids, groups)
    assert out.shape == (s, h) and pooled.shape == (5, 2 * h)
    # Eq. 1 / Eq. 2 with an explicit loop over groups
    f1 = block.lin1(torch.cat([feats, rel], 1))
    for m in range(5):
        mem = ids == m
        if not mem.any():
            torch.testing.assert_close(pooled[m], torch.zeros(2 * h))
            continue
        g1 = f1[mem].max(0).values
        f2 = block.lin2(torch.cat([f1[mem], g1.expand(int(mem.sum()), h)], 1))
        torch.testing.assert_close(out[mem], f2)
        torch.testing.assert_close(pooled[m], torch.cat([g1, f2.max(0).values]))
    out.sum().backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0
    assert all(p.grad is not None for p in block.parameters())


def test_stage1_assignment_centre_inside_box_same_class():
    boxes = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0], [10.0, 0.0, 0.0, 1.0, 1.0, 2.0, 0.0]])
    labels = torch.tensor([0, 1])
    centres = torch.tensor([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [10.1, 0.0, 0.0], [5.0, 5.0, 0.0]])
    gclass = torch.tensor([0, 1, 1, 0])
    pos, target = assign_groups_to_gt(centres, gclass, torch.zeros(4, dtype=torch.long), [boxes], [labels])
    assert pos.tolist() == [True, False, True, False]
    torch.testing.assert_close(target[0], boxes[0])
    torch.testing.assert_close(target[2], boxes[1])


def test_roi_geometry_and_points_in_rois_copies():
    rois = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0, 2.0, math.pi / 2], [1.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0]])
    xyz = torch.tensor([[0.5, 1.5, 0.5]])
    geo = roi_geometry(xyz, rois[:1])
    # heading +y: the point 1.5 m along +y is 1.5 m ahead, 0.5 m to the right (local y = -0.5)
    torch.testing.assert_close(geo[0, :3], torch.tensor([1.5, -0.5, 0.5]))
    torch.testing.assert_close(geo[0, 3:9], torch.tensor([0.5, 1.5, 0.5, 3.5, 0.5, 1.5]))
    assert geo[0, 9] == 0 and geo[0, 12] == pytest.approx(1.5)
    # the release's last three: the point minus the RoI's bottom centre, not rotated (ego frame)
    ego = roi_geometry(xyz, rois[:1], "ego")
    torch.testing.assert_close(ego[0, 10:], torch.tensor([0.5, 1.5, 1.5]))
    torch.testing.assert_close(ego[0, :10], geo[0, :10])
    outside = roi_geometry(torch.tensor([[0.0, 2.1, 0.0]]), rois[:1])
    assert outside[0, 9] == 1.0
    pts = torch.tensor([[0.5, 0.0, 0.0], [2.5, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    pi, ri = points_in_rois(
        pts, torch.zeros(3, dtype=torch.long), rois, torch.zeros(2, dtype=torch.long), 10, False
    )
    assert sorted(zip(pi.tolist(), ri.tolist())) == [(0, 0), (0, 1), (1, 1)]
    many = torch.rand(200, 3) - 0.5
    pi, ri = points_in_rois(
        many, torch.zeros(200, dtype=torch.long), rois, torch.zeros(2, dtype=torch.long), 16, True
    )
    assert torch.bincount(ri, minlength=2).tolist() == [16, 16]


def test_soft_iou_labels():
    iou = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0])
    torch.testing.assert_close(paper_iou_label(iou), torch.tensor([0.0, 0.0, 0.5, 1.0, 1.0]))
    pos, neg = torch.full((5,), 0.8), torch.full((5,), 0.2)
    torch.testing.assert_close(
        release_iou_label(iou, pos, neg), torch.tensor([0.0, 0.05 / 0.6, 0.5, 0.55 / 0.6, 1.0])
    )


def test_sst_windows_and_locality():
    coords = torch.tensor([[0, 0, 0, 0], [0, 0, 1, 11], [0, 0, 0, 12], [1, 0, 0, 0]])
    win, local = window_partition(coords, (12, 12), shift=False)
    assert win[0] == win[1] != win[2] and win[0] != win[3]
    assert local[1].tolist() == [11, 1]
    win_s, _ = window_partition(coords, (12, 12), shift=True)
    assert win_s[1] == win_s[2]
    # attention never crosses windows: with one layer, changing a voxel in another window changes nothing
    enc = SSTEncoder(
        4,
        SSTConfig(d_model=16, num_heads=2, num_layers=1, ffn_channels=16, out_channels=8, projections=True),
        1,
    ).eval()
    feats = torch.randn(4, 4, requires_grad=True)
    out = enc(feats, coords)
    assert out.shape == (4, 8)
    feats2 = feats.detach().clone()
    feats2[2] += 5.0
    out2 = enc(feats2, coords)
    torch.testing.assert_close(out[[0, 1, 3]], out2[[0, 1, 3]])
    out.sum().backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0


def test_sparse_unet_shapes_and_gradients():
    pytest.importorskip("fsd.nn")
    from fsd.models.encoders.sparse_unet import SparseUNet

    g = torch.Generator().manual_seed(5)
    coords = torch.unique(
        torch.cat(
            [torch.randint(0, 2, (150, 1), generator=g), torch.randint(0, 8, (150, 3), generator=g)], 1
        ),
        dim=0,
    )
    net = SparseUNet(
        4, UNetConfig(stage_channels=(4, 8, 8), stage_blocks=(1, 1, 1), out_channels=6), (8, 8, 8)
    )
    feats = torch.randn(coords.shape[0], 4, requires_grad=True)
    out = net(feats, coords, 2)
    assert out.shape == (coords.shape[0], 6) and torch.isfinite(out).all()
    out.sum().backward()
    assert feats.grad is not None and all(p.grad is not None for p in net.parameters())
    # voxels of one sample do not see the other sample
    net.eval()
    a = net(feats.detach(), coords, 2)
    f2 = feats.detach().clone()
    f2[coords[:, 0] == 1] += 3.0
    b = net(f2, coords, 2)
    torch.testing.assert_close(a[coords[:, 0] == 0], b[coords[:, 0] == 0])


@pytest.mark.parametrize("soft_label", ["paper", "release"])
def test_group_correction_forward_loss_and_gradients(soft_label: str):
    from fsd.models.config import GroupCorrectionConfig, SIRConfig
    from fsd.models.group_correction import GroupCorrection, sample_rois

    cfg = GroupCorrectionConfig(
        max_points_per_roi=32,
        sir=SIRConfig(num_blocks=2, hidden=16),
        mlp=(16,),
        dropout=0.0,
        assign_iou=(0.45,),
        release_pos_iou=(0.8,),
        release_neg_iou=(0.2,),
        soft_label=soft_label,  # type: ignore[arg-type]
        rois_per_sample=8,
    )
    gt = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3]])
    rois = torch.cat([gt + torch.tensor([0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.05]), gt + 3.0, gt * 0 + 30.0 + 1.0])
    roi_class = torch.zeros(3, dtype=torch.long)
    xyz = torch.rand(400, 3) * torch.tensor([5.0, 3.0, 1.5]) - torch.tensor([2.5, 1.5, 0.75])
    feats = torch.randn(400, 5, requires_grad=True)
    gc = GroupCorrection(5, cfg)
    t = sample_rois(rois, torch.zeros(3, dtype=torch.long), roi_class, [gt], [torch.tensor([0])], cfg)
    assert t.positive.sum() == 1 and t.index.numel() == 3
    logits, codes, has_points = gc(
        rois[t.index], torch.zeros(3, dtype=torch.long), xyz, torch.zeros(400, dtype=torch.long), feats
    )
    assert logits.shape == (3,) and codes.shape == (3, gc.code_size)
    # the far RoI holds no point
    assert has_points.tolist() == [r != 2 for r in t.index.tolist()]
    loss = gc.loss(logits, codes, rois[t.index], roi_class, t)
    assert set(loss) == {"loss_iou", "loss_res", "loss_corner"}
    assert all(torch.isfinite(v) for v in loss.values())
    sum(loss.values()).backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0


def test_select_boxes_pre_nms_top_k_equals_nms_of_the_top_boxes() -> None:
    from fsd.models.postprocess import select_boxes
    from fsd.ops.iou3d import batched_nms_rotated

    gen = torch.Generator().manual_seed(0)
    n = 300
    xy, yaw = torch.rand(n, 2, generator=gen) * 20, torch.rand(n, 1, generator=gen)
    boxes = torch.cat([xy, torch.zeros(n, 1), torch.full((n, 3), 2.0), yaw], 1)
    scores = torch.rand(n, generator=gen)
    labels = torch.randint(0, 3, (n,), generator=gen)
    batch = torch.randint(0, 2, (n,), generator=gen)
    kept = select_boxes(boxes, scores, labels, batch, 0.25, 0.0, 1000, pre_nms_top_k=50)
    for b in (0, 1):
        idx = (batch == b).nonzero().flatten()
        top = idx[torch.topk(scores[idx], 50).indices]
        ref = top[batched_nms_rotated(boxes[top], scores[top], labels[top], 0.25)]
        assert torch.equal(kept[batch[kept] == b], ref)
    # without the cap every box is a candidate
    assert select_boxes(boxes, scores, labels, batch, 0.25, 0.0, 1000).numel() > kept.numel()


def test_soft_bce_excess_is_the_kl_divergence_with_the_cross_entropys_gradient() -> None:
    from fsd.models.losses import soft_bce_excess_sum, soft_bce_sum

    q = torch.tensor([0.0, 0.2, 0.5, 0.9, 1.0], dtype=torch.float64)
    logits = torch.randn(5, dtype=torch.float64, requires_grad=True)
    p = torch.sigmoid(logits.detach())
    pos_term = q * torch.log(torch.where(q > 0, q / p, 1.0))
    neg_term = (1 - q) * torch.log(torch.where(q < 1, (1 - q) / (1 - p), 1.0))
    kl = pos_term + neg_term
    excess = soft_bce_excess_sum(logits, q)
    assert torch.allclose(excess, kl.sum())
    (g_excess,) = torch.autograd.grad(excess, logits)
    (g_bce,) = torch.autograd.grad(soft_bce_sum(logits, q), logits)
    assert torch.allclose(g_excess, g_bce)
    # zero at the label (the interior labels; 0 and 1 are reached only in the limit)
    inner = q[1:4]
    assert abs(float(soft_bce_excess_sum(torch.logit(inner), inner))) < 1e-12


@pytest.mark.parametrize("residual_code", ["metric", "release"])
def test_group_correction_direction_logit_turns_the_box_and_its_target(residual_code: str) -> None:
    """gc.direction_weight > 0: one more regression column, a logit whose target is whether the GT heading
    points against the RoI's (|wrapped dyaw| > pi/2); decode turns the residual box by pi where it is
    positive."""
    from fsd.models.config import GroupCorrectionConfig, SIRConfig
    from fsd.models.group_correction import GroupCorrection, RoiTargets

    cfg = GroupCorrectionConfig(
        sir=SIRConfig(num_blocks=2, hidden=8), mlp=(8,), dropout=0.0, assign_iou=(0.45,), corner_weight=0.0,
        residual_code=residual_code, flip_residual=True, direction_weight=1.5,  # type: ignore[arg-type]
    )  # fmt: skip
    gc = GroupCorrection(4, cfg)
    assert gc.out_size == gc.code_size + 1 and gc.reg[-1].out_features == gc.out_size
    g = torch.Generator().manual_seed(5)
    n = 40
    rois = random_boxes(n, g).float()
    gt = rois.clone()
    gt[:, :3] += torch.rand(n, 3, generator=g) * 0.2
    gt[:, 6] = rois[:, 6] + (torch.rand(n, generator=g) * 2 - 1) * math.pi  # any heading difference
    res = gc.encode(gt, rois)
    pairs = zip(gt[:, 6].tolist(), rois[:, 6].tolist())
    against = [abs(math.remainder(a - b, 2 * math.pi)) > math.pi / 2 for a, b in pairs]
    logit = torch.tensor([4.0 if a else -4.0 for a in against])
    codes = torch.cat([res, logit[:, None]], dim=1)
    # the residual keeps the RoI's direction (flip_residual); the logit turns the box onto the GT heading
    out = gc.decode(codes, rois)
    err = torch.remainder(out[:, 6] - gt[:, 6] + math.pi, 2 * math.pi) - math.pi
    assert err.abs().max() < 1e-4
    torch.testing.assert_close(out[:, :6], gc.decode(torch.cat([res, -logit[:, None]], 1), rois)[:, :6])
    targets = RoiTargets(torch.arange(n), torch.full((n,), 0.7), gt, torch.ones(n, dtype=torch.bool))
    direction = torch.randn(n, generator=g)
    codes = torch.cat([res, direction[:, None]], dim=1)
    loss = gc.loss(torch.zeros(n), codes, rois, torch.zeros(n, dtype=torch.long), targets)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    ref = bce(direction, torch.tensor(against).float(), reduction="sum")
    torch.testing.assert_close(loss["loss_gc_dir"], 1.5 * ref / n)
    assert float(loss["loss_res"]) < 1e-4  # the extra column is not part of the residual


def test_turn_half_turns_by_pi_or_not() -> None:
    from fsd.models.fsd import turn_half

    torch.manual_seed(0)
    boxes = random_boxes(400, torch.Generator().manual_seed(2)).float()
    out = turn_half(boxes)
    torch.testing.assert_close(out[:, :6], boxes[:, :6])
    d = (torch.remainder(out[:, 6] - boxes[:, 6] + math.pi / 2, 2 * math.pi) - math.pi / 2).abs()
    turned = d > math.pi / 2
    assert bool(((d < 1e-5) | ((d - math.pi).abs() < 1e-5)).all()) and 150 < int(turned.sum()) < 250
