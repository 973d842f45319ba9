"""The release's components (issue #17) against formula-level references: per-class heads scoring every
group, both focal normalisations, the release's residual code, the second NMS, SIR's raw-channel re-feed, the
U-Net's layers and padding, group-correction training filters, presets that build without data."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fsd.models.box_coding import decode_residual_release, encode_residual_release, wrap_angle
from fsd.models.config import GroupCorrectionConfig, HeadConfig, SegVoteConfig, SIRConfig, UNetConfig
from fsd.models.group_correction import GroupCorrection, RoiTargets, training_rois
from fsd.models.heads import SparseHead, all_class_rows, assign_groups_to_gt
from fsd.models.postprocess import refined_nms
from fsd.models.segmentation import SegVoteHead
from fsd.models.sir import SIR
from fsd.ops.scatter import Groups


def np_focal(logits: np.ndarray, targets: np.ndarray, gamma: float, alpha: float) -> np.ndarray:
    p = 1 / (1 + np.exp(-logits))
    ce = -(targets * np.log(p) + (1 - targets) * np.log(1 - p))
    p_t = p * targets + (1 - p) * (1 - targets)
    a_t = alpha * targets + (1 - alpha) * (1 - targets)
    return a_t * (1 - p_t) ** gamma * ce


# ------------------------------------------------------------------ 1. stage-1 head
def test_every_class_head_scores_and_regresses_every_group() -> None:
    torch.manual_seed(0)
    k, m = 3, 7
    head = SparseHead(10, k, HeadConfig(shared=(16,), class_hidden=(8, 8))).eval()
    feats = torch.randn(m, 10)
    logits, codes, direction = head.forward_all(feats)
    assert logits.shape == (m, k) and codes.shape == (m, k, 8) and direction is None
    # dense loop reference: group j, class c = class c's own attribute MLPs on the shared features of j
    for j in range(m):
        h = head.shared(feats[j : j + 1])
        for c in range(k):
            ch = head.classes[c]
            torch.testing.assert_close(logits[j, c], ch.score(h)[0, 0])
            ref = torch.cat([ch.center(h), ch.size(h), ch.rot(h)], dim=1)[0]
            torch.testing.assert_close(codes[j, c], ref)
    # the own-class path gives the same numbers as picking the group's class from the every-class outputs
    group_class = torch.tensor([0, 2, 1, 1, 0, 2, 2])
    own_logits, own_codes, _ = head(feats, group_class)
    rows = torch.arange(m)
    torch.testing.assert_close(own_logits, logits[rows, group_class])
    torch.testing.assert_close(own_codes, codes[rows, group_class])
    # every class's hidden layers: 2 x (Linear 8 -> LayerNorm -> ReLU) per attribute, then the output layer
    score = head.classes[0].score
    assert [type(x).__name__ for x in score[0]] == [
        "Linear",
        "LayerNorm",
        "ReLU",
        "Linear",
        "LayerNorm",
        "ReLU",
    ]
    assert score[-1].out_features == 1 and head.classes[0].rot[-1].out_features == 2


def test_all_class_rows_assign_each_class_its_own_positives() -> None:
    # two groups, two classes: group 0 sits in a class-0 box, group 1 in a class-1 box
    centres = torch.tensor([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    gt = torch.tensor([[0.0, 0, 0, 4, 2, 2, 0], [10.0, 0, 0, 1, 1, 2, 0]])
    logits = torch.zeros(2, 2)
    rows = all_class_rows(logits, torch.zeros(2, 2, 8), None, centres, torch.zeros(2, dtype=torch.long))
    assert rows.label.tolist() == [0, 1, 0, 1] and rows.group.tolist() == [0, 0, 1, 1]
    pos, target = assign_groups_to_gt(
        rows.centre, rows.label, rows.batch, [gt], [torch.tensor([0, 1])], "first"
    )
    assert pos.tolist() == [True, False, False, True]
    torch.testing.assert_close(target[3], gt[1])


def test_assignment_first_box_or_nearest_centre() -> None:
    centre = torch.tensor([[0.9, 0.0, 0.0]])
    gt = torch.tensor([[0.0, 0, 0, 4, 2, 2, 0], [1.0, 0, 0, 4, 2, 2, 0]])
    lab = [torch.tensor([0, 0])]
    _, first = assign_groups_to_gt(centre, torch.tensor([0]), torch.tensor([0]), [gt], lab, "first")
    _, near = assign_groups_to_gt(centre, torch.tensor([0]), torch.tensor([0]), [gt], lab, "nearest")
    torch.testing.assert_close(first[0], gt[0])
    torch.testing.assert_close(near[0], gt[1])


@pytest.mark.parametrize("cls_norm", ["clusters", "positives"])
def test_stage1_focal_and_regression_normalisations(cls_norm: str) -> None:
    torch.manual_seed(1)
    k, m = 2, 5
    cfg = HeadConfig(shared=(8,), class_hidden=(), cls_norm=cls_norm, focal_gamma=2.0, focal_alpha=0.25)  # type: ignore[arg-type]
    head = SparseHead(6, k, cfg)
    rows = all_class_rows(
        *head.forward_all(torch.randn(m, 6)), torch.randn(m, 3), torch.zeros(m, dtype=torch.long)
    )
    pos = torch.tensor([1, 0, 0, 1, 0, 1, 0, 0, 1, 0], dtype=torch.bool)  # class 0: 1 positive, class 1: 3
    target = torch.cat([rows.centre + 0.3, torch.full((2 * m, 3), 2.0), torch.full((2 * m, 1), 0.4)], dim=1)
    loss = head.loss(rows.logits, rows.codes, rows.centre, pos, target, None, rows.label, num_groups=m)
    lg = rows.logits.detach().numpy().astype(np.float64)
    focal = np_focal(lg, pos.numpy().astype(np.float64), 2.0, 0.25).sum()
    want_cls = focal / m if cls_norm == "clusters" else focal / 4
    np.testing.assert_allclose(float(loss["loss_cls"].detach()), cfg.cls_weight * want_cls, rtol=1e-5)
    # centre: L1 per positive; the release normalises each class by its own positives, else by all
    d = (rows.codes[pos, :3] - (target[pos, :3] - rows.centre[pos])).abs().sum(1).detach().numpy()
    lab = rows.label[pos].numpy()
    if cls_norm == "clusters":
        want = sum(d[lab == c].sum() / max((lab == c).sum(), 1) for c in range(k))
    else:
        want = d.sum() / 4
    np.testing.assert_allclose(float(loss["loss_center"].detach()), cfg.center_weight * want, rtol=1e-5)


def test_smooth_l1_regression_matches_formula() -> None:
    head = SparseHead(4, 1, HeadConfig(shared=(), class_hidden=(), reg_loss="smooth_l1", smooth_l1_beta=0.1))
    codes = torch.zeros(2, 8)
    centres = torch.zeros(2, 3)
    target = torch.tensor([[0.05, 0.5, 0.0, 1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])
    pos = torch.tensor([True, False])
    loss = head.loss(torch.zeros(2), codes, centres, pos, target, None, torch.zeros(2, dtype=torch.long), 2)
    # |d| = 0.05 < beta: 0.5 d^2 / beta; |d| = 0.5: |d| - beta / 2
    want = 0.5 * 0.05**2 / 0.1 + (0.5 - 0.05)
    np.testing.assert_allclose(float(loss["loss_center"].detach()), 0.5 * want, rtol=1e-6)


# ------------------------------------------------------------------ 2. segmentation focal normalisation
@pytest.mark.parametrize("seg_norm", ["elements", "foreground"])
def test_segmentation_focal_normalisation(seg_norm: str) -> None:
    torch.manual_seed(2)
    n, k = 50, 3
    head = SegVoteHead(8, k, SegVoteConfig(hidden=(8,), seg_norm=seg_norm))  # type: ignore[arg-type]
    logits, votes = head(torch.randn(n, 8))
    labels = torch.full((n,), -1, dtype=torch.long)
    labels[:5] = torch.tensor([0, 1, 2, 0, 1])
    loss = head.loss(logits, votes, labels, torch.zeros(n, 3))
    t = np.zeros((n, k))
    t[np.arange(5), labels[:5].numpy()] = 1
    focal = np_focal(logits.detach().numpy().astype(np.float64), t, 3.0, 0.8).sum()
    want = focal / (n * k) if seg_norm == "elements" else focal / 5
    np.testing.assert_allclose(float(loss["loss_seg"].detach()), want, rtol=1e-5)


# ------------------------------------------------------------------ 3. residual code
def _boxes(n: int, g: torch.Generator) -> torch.Tensor:
    xyz = torch.randn(n, 3, generator=g, dtype=torch.float64) * 5
    lwh = torch.rand(n, 3, generator=g, dtype=torch.float64) * 4 + 0.5
    yaw = (torch.rand(n, 1, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    return torch.cat([xyz, lwh, yaw], 1)


def test_release_residual_code_formula_flip_and_round_trip() -> None:
    g = torch.Generator().manual_seed(3)
    rois = _boxes(200, g)
    gt = rois.clone()
    gt[:, :3] += torch.randn(200, 3, generator=g, dtype=torch.float64)
    gt[:, 3:6] *= torch.rand(200, 3, generator=g, dtype=torch.float64) + 0.5
    gt[:, 6] = wrap_angle(gt[:, 6] + (torch.rand(200, generator=g, dtype=torch.float64) * 2 - 1) * math.pi)
    code = encode_residual_release(gt, rois)
    assert code.shape == (200, 7)
    # formula: offsets in the RoI frame over the BEV diagonal (x, y) and height (z)
    for i in range(0, 200, 17):
        r, b = rois[i].numpy(), gt[i].numpy()
        c, s = math.cos(-r[6]), math.sin(-r[6])
        d = b[:3] - r[:3]
        local = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
        diag = math.hypot(r[3], r[4])
        np.testing.assert_allclose(code[i, :3].numpy(), [local[0] / diag, local[1] / diag, local[2] / r[5]])
        np.testing.assert_allclose(code[i, 3:6].numpy(), np.log(b[3:6] / r[3:6]))
        # the heading, flipped by pi when that is nearer the RoI, then relative to it: within pi/2
        dyaw = (b[6] - r[6] + math.pi) % (2 * math.pi) - math.pi
        if abs(dyaw) > math.pi / 2:
            dyaw = (dyaw + 2 * math.pi) % (2 * math.pi) - math.pi
        np.testing.assert_allclose(float(code[i, 6]), dyaw, atol=1e-9)
    assert code[:, 6].abs().max() <= math.pi / 2 + 1e-9
    assert (wrap_angle(gt[:, 6] - rois[:, 6]).abs() > math.pi / 2).any()  # some GT headings needed the flip
    back = decode_residual_release(code, rois)
    torch.testing.assert_close(back[:, :6], gt[:, :6])
    # the decoded heading is the GT's or its flip: the same box up to front/back
    assert torch.allclose(torch.sin(2 * back[:, 6]), torch.sin(2 * gt[:, 6]), atol=1e-9)
    assert (wrap_angle(back[:, 6] - rois[:, 6]).abs() <= math.pi / 2 + 1e-9).all()


def test_group_correction_uses_the_configured_code_and_drops_empty_rois() -> None:
    torch.manual_seed(4)
    cfg = GroupCorrectionConfig(
        sir=SIRConfig(num_blocks=2, hidden=8), mlp=(8,), dropout=0.0, assign_iou=(0.45,),
        release_pos_iou=(0.8,), release_neg_iou=(0.2,), corner_weight=0.0,
    )  # fmt: skip
    gc = GroupCorrection(4, cfg)
    assert gc.code_size == 7 and gc.reg[-1].out_features == 7
    rois = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0.2], [20.0, 0, 0, 4, 2, 1.5, 0.0]])
    gt = rois + torch.tensor([0.3, 0.1, 0.0, 0.2, 0.0, 0.0, 0.1])
    targets = RoiTargets(torch.arange(2), torch.tensor([0.7, 0.7]), gt, torch.tensor([True, True]))
    codes = torch.zeros(2, 7, requires_grad=True)
    logits = torch.zeros(2, requires_grad=True)
    has_points = torch.tensor([True, False])
    loss = gc.loss(logits, codes, rois, torch.zeros(2, dtype=torch.long), targets, has_points)
    # only RoI 0 counts: residual L1 of its code, over 1 positive
    want = encode_residual_release(gt[:1].double(), rois[:1].double()).abs().sum()
    np.testing.assert_allclose(float(loss["loss_res"].detach()), cfg.reg_weight * float(want), rtol=1e-5)
    loss["loss_res"].backward()
    assert codes.grad is not None and codes.grad[1].abs().sum() == 0


def test_training_rois_filter_by_score_and_count() -> None:
    scores = torch.tensor([0.05, 0.9, 0.2, 0.5, 0.3, 0.8, 0.01])
    batch = torch.tensor([0, 0, 0, 0, 1, 1, 1])
    idx = training_rois(scores, batch, 0.1, 2)
    assert sorted(idx.tolist()) == [1, 3, 4, 5]
    assert training_rois(scores, batch, None, None).tolist() == list(range(7))
    # per sample and class (the release caps each task head): sample 0's class 1 keeps both its boxes
    labels = torch.tensor([0, 0, 1, 1, 0, 0, 0])
    assert training_rois(scores, batch, 0.1, 1, labels).tolist() == [1, 3, 5]
    assert training_rois(scores, batch, 0.1, 2, labels).tolist() == [1, 2, 3, 4, 5]


# ------------------------------------------------------------------ 4. second NMS on refined boxes
def test_refined_nms_removes_duplicates_ranked_on_the_stage1_score() -> None:
    box = torch.tensor([0.0, 0, 0, 4, 2, 1.5, 0])
    boxes = torch.stack([box, box + torch.tensor([0.1, 0, 0, 0, 0, 0, 0]), box + 10.0, box])
    final = torch.tensor([0.9, 0.3, 0.5, 0.8])
    stage1 = torch.tensor([0.2, 0.7, 0.6, 0.05])
    labels = torch.tensor([0, 0, 0, 1])
    batch = torch.zeros(4, dtype=torch.long)
    keep = refined_nms(boxes, final, stage1, labels, batch, 0.25, "stage1", 0.1, 500)
    # boxes 0 and 1 overlap: the higher stage-1 score (box 1) wins; box 3 (another class) falls below 0.1
    assert sorted(keep.tolist()) == [1, 2]
    keep = refined_nms(boxes, final, stage1, labels, batch, 0.25, "final", 0.1, 500)
    assert sorted(keep.tolist()) == [0, 2, 3]


# ------------------------------------------------------------------ 5. SIR inputs
def test_sir_blocks_see_the_raw_channels() -> None:
    torch.manual_seed(5)
    s, m, raw_c, c = 30, 4, 5, 12
    cfg = SIRConfig(num_blocks=3, hidden=8)
    sir = SIR(c, 3, cfg, refeed_channels=raw_c)
    feats = torch.randn(s, c)
    raw = feats[:, :raw_c]
    rel = torch.randn(s, 3)
    ids = torch.randint(0, m, (s,))
    ids[:m] = torch.arange(m)
    groups = Groups.from_ids(ids, m)
    out, pooled = sir(feats, rel, ids, groups, raw)
    # dense reference: block 0 on the fields, blocks 1.. on [raw, previous point features], every input
    # multiplied by the relative MLP (no concatenation of rel)
    x = feats
    ref_pooled = []
    for i, block in enumerate(sir.blocks):
        if i > 0:
            x = torch.cat([raw, x], 1)
        assert block.lin1[0].in_features == x.shape[1]
        f1 = block.lin1(x * block.rel_mlp(rel / 10))
        g1 = torch.stack([f1[ids == j].max(0).values for j in range(m)])
        f2 = block.lin2(torch.cat([f1, g1[ids]], 1))
        g2 = torch.stack([f2[ids == j].max(0).values for j in range(m)])
        ref_pooled.append(torch.cat([g1, g2], 1))
        x = f2
    torch.testing.assert_close(out, x)
    torch.testing.assert_close(pooled, torch.cat(ref_pooled, 1))
    # the row-blocked inference path gives the same values
    with torch.no_grad():
        out_eval, _ = sir(feats, rel, ids, groups, raw)
    torch.testing.assert_close(out_eval, out)
    # the relative MLP: 3 -> 16 -> 32 -> C, bias-free Linear -> LayerNorm -> GELU on every layer
    mlp = sir.blocks[0].rel_mlp
    assert [type(x).__name__ for x in mlp] == ["Linear", "LayerNorm", "GELU"] * 3
    assert [x.out_features for x in mlp if isinstance(x, torch.nn.Linear)] == [16, 32, c]
    assert all(x.bias is None for x in mlp if isinstance(x, torch.nn.Linear))
    with pytest.raises(ValueError, match="refeed"):
        sir(feats, rel, ids, groups, None)


def test_group_correction_feeds_raw_channels_and_geometry_to_every_block() -> None:
    cfg = GroupCorrectionConfig(sir=SIRConfig(num_blocks=3, hidden=8), mlp=(8,), assign_iou=(0.45,),
                                release_pos_iou=(0.8,), release_neg_iou=(0.2,))  # fmt: skip
    gc = GroupCorrection(20, cfg, raw_channels=5)
    # block 0: [raw 5, point features 20, geometry 13 / 10]; later blocks: [raw 5, geometry 13, hidden 8]
    assert [b.lin1[0].in_features for b in gc.sir.blocks] == [38, 26, 26]
    rois = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0.2]])
    xyz = torch.rand(50, 3) * 2 - 1
    logits, codes, has = gc(rois, torch.zeros(1, dtype=torch.long), xyz, torch.zeros(50, dtype=torch.long),
                            torch.randn(50, 20), torch.randn(50, 5))  # fmt: skip
    assert logits.shape == (1,) and codes.shape == (1, 7) and bool(has[0])


# ------------------------------------------------------------------ 6. U-Net
def test_unet_layer_list_and_padding_as_the_release() -> None:
    pytest.importorskip("fsd.nn")
    from fsd.models.encoders.sparse_unet import SparseUNet, _BasicBlock
    from fsd.nn import SparseConv3d, SubMConv3d

    net = SparseUNet(64, UNetConfig(), (30, 640, 640))
    assert net.spatial_shape == (32, 640, 640)  # the release's z grid of 32
    assert net.input_conv is not None and isinstance(net.input_conv.conv, SubMConv3d)
    assert net.input_conv.conv.in_channels == 64 and net.input_conv.conv.out_channels == 64
    downs = [stage[0].conv for stage in net.encoder][1:]
    assert all(isinstance(d, SparseConv3d) for d in downs)
    assert [d.padding for d in downs] == [(1, 1, 1), (1, 1, 1), (0, 1, 1), (1, 1, 1)]
    assert [len(stage) for stage in net.encoder] == [1, 3, 3, 3, 3]
    assert all(isinstance(lat, _BasicBlock) for lat in net.lateral)
    # z cells per stage: 32 -> 16 -> 8 -> 3 (no z padding) -> 2, as spconv computes (D + 2p - k) // s + 1
    z = 32
    for d in downs:
        z = (z + 2 * d.padding[0] - 3) // 2 + 1
    assert z == 2
    small = SparseUNet(
        8, UNetConfig((8, 16), (1, 1), 8, input_conv=False, lateral="subm", grid_z=None), (6, 40, 40)
    )
    assert small.input_conv is None and small.spatial_shape == (6, 40, 40)
    with pytest.raises(ValueError, match="grid_z"):
        SparseUNet(8, UNetConfig(grid_z=16), (30, 64, 64))


def test_unet_forward_keeps_the_input_voxels() -> None:
    pytest.importorskip("fsd.nn")
    from fsd.models.encoders.sparse_unet import SparseUNet

    torch.manual_seed(6)
    cfg = UNetConfig((8, 8, 8, 16), (1, 2, 2, 2), 8)
    net = SparseUNet(4, cfg, (30, 32, 32))
    coords = torch.unique(torch.cat([torch.zeros(60, 1, dtype=torch.long), torch.randint(0, 30, (60, 1)),
                                     torch.randint(0, 32, (60, 2))], 1), dim=0)  # fmt: skip
    out = net(torch.randn(coords.shape[0], 4), coords, 1)
    assert out.shape == (coords.shape[0], 8) and torch.isfinite(out).all()


# ------------------------------------------------------------------ presets, config show, info --model
PRESETS = ["waymo", "av2", "waymo_fsdpp", "av2_fsdpp", "waymo_sst", "av2_seg_pretrain"]


@pytest.mark.parametrize("name", PRESETS)
def test_presets_build_and_report_parameter_counts(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    from fsd.cli import main

    assert main(["info", "--model", name, "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert counts["total"] == sum(counts["modules"].values()) > 1_000_000
    assert {"vfe", "encoder", "seg_head", "sir", "head"} <= set(counts["modules"])


def test_config_show_prints_the_resolved_preset(capsys: pytest.CaptureFixture[str]) -> None:
    from fsd.cli import main

    assert main(["config", "show", "waymo_fsdpp", "--json"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["model"]["encoder"]["voxel_size"] == [0.2, 0.2, 0.2]
    assert cfg["model"]["grouping"]["score_thresholds"] == [0.5, 0.25, 0.15]
    assert cfg["model"]["gc"]["rois_per_sample"] == 512 and cfg["model"]["gc"]["sir"]["num_blocks"] == 3
    assert cfg["temporal"]["stream"]["max_age"] == 1 and cfg["data"]["augment"]["point_dropout"] == 0.05
    assert cfg["train"]["betas"] == [0.9, 0.999] and cfg["train"]["amp"] is False
    assert main(["config", "show", "waymo", "--set", "model.head.cls_norm=positives"]) == 0
    assert "cls_norm: positives" in capsys.readouterr().out


# ------------------------------------------------------------------ SST layer (FSD_sst)
def test_sst_cosine_attention_and_batchnorm_over_real_tokens() -> None:
    from fsd.models.config import SSTConfig
    from fsd.models.encoders.sst import _AttentionLayer, _CosineAttention

    torch.manual_seed(7)
    d, h = 8, 2
    attn = _CosineAttention(d, h, 0.0, 0.01)
    with torch.no_grad():
        attn.tau.copy_(torch.tensor([0.5, 0.001]).view(2, 1, 1))  # the second is clamped to 0.01
    x = torch.randn(1, 4, d)
    pad = torch.tensor([[False, False, False, True]])
    out = attn(x, x, pad)
    # dense reference for the 3 real tokens
    q, k = attn.qk(x[0, :3]).split(d, dim=1)
    v = attn.v(x[0, :3])
    heads = []
    for i, tau in enumerate((0.5, 0.01)):
        sl = slice(i * d // h, (i + 1) * d // h)
        qn = q[:, sl] / q[:, sl].norm(dim=1, keepdim=True)
        kn = k[:, sl] / k[:, sl].norm(dim=1, keepdim=True)
        heads.append(torch.softmax(qn @ kn.T / tau, dim=1) @ v[:, sl])
    torch.testing.assert_close(out[0, :3], attn.out(torch.cat(heads, 1)))
    # BatchNorm statistics from the real tokens only: padding does not change them
    layer = _AttentionLayer(d, h, 16, SSTConfig(d_model=d, num_heads=h, attention="cosine", norm="batch"))
    layer.train()
    a = layer(x, torch.zeros_like(x), pad)
    x2 = x.clone()
    x2[0, 3] = 100.0
    b = layer(x2, torch.zeros_like(x), pad)
    torch.testing.assert_close(a[0, :3], b[0, :3])


# ------------------------------------------------------------------ the staged FSD, release components
def test_fsd_with_release_components_scores_every_group_per_class_and_trains() -> None:
    from _fsd_reference import _tiny, reference_batch
    from fsd.models.fsd import FSD

    torch.manual_seed(0)
    cfg = _tiny("fsd")  # the dataclass defaults: the release's switches
    assert cfg.head.score_all_classes and cfg.sir.refeed_raw and cfg.gc.raw_channels
    model = FSD(cfg).train()
    c_in, k = len(cfg.point_channels), len(cfg.class_names)
    # SIR block 2 sees [raw channels, block 1's features]; SIR2's first block [raw, SIR, point features, geo]
    assert model.sir is not None and model.gc is not None
    assert model.sir.blocks[1].lin1[0].in_features == c_in + cfg.sir.hidden
    first = model.gc.sir.blocks[0].lin1[0].in_features
    assert first == c_in + cfg.sir.hidden + model.point_feat_channels + 13
    batch = reference_batch(k)
    pts, bidx = model.prepare(batch)
    grid = model.voxelize(pts, bidx, batch.batch_size)
    fields = model.pre_voxelize(model.segment(pts, bidx, model.encode(pts, grid))[0])
    grouping = model.group(fields, batch.batch_size, 0, training=True)
    preds = model.recognise(fields, grouping)
    m = int(grouping.group_centre.shape[0])
    assert m > 0 and preds.num_groups == m and preds.logits.shape == (m * k,)
    assert preds.labels.tolist() == list(range(k)) * m  # every group, every class
    losses = model(batch, step=0)
    assert torch.isfinite(losses["loss"])
    losses["loss"].backward()
    assert all(p.grad is not None for p in model.parameters())
    dets = model.predict(batch)
    assert len(dets) == batch.batch_size


@pytest.mark.parametrize("handoff", ["detached_codes", "attached_votes"])
def test_segmentation_handoff_detaches_as_the_release(handoff: str) -> None:
    """The release hands the later stages the seg logits and votes detached (SingleStageFSD.forward_train
    ``dict_to_sample``): the stage-1 and group-correction losses reach the encoder through the point features
    but not the segmentation and vote layers; ``attached_votes`` lets them through."""
    import dataclasses

    from _fsd_reference import _tiny, reference_batch
    from fsd.models.fsd import FSD

    torch.manual_seed(0)
    cfg = _tiny("fsd")
    cfg = dataclasses.replace(cfg, seg=dataclasses.replace(cfg.seg, handoff=handoff))  # type: ignore[arg-type]
    model = FSD(cfg).train()
    batch = reference_batch(len(cfg.class_names))
    losses = model(batch, step=0)
    later = sum(v for k, v in losses.items() if k not in ("loss", "loss_seg", "loss_vote"))
    assert isinstance(later, torch.Tensor) and later.requires_grad
    later.backward()
    seg_layers = [model.seg_head.seg.weight, model.seg_head.vote.weight]
    reached = [p.grad is not None and float(p.grad.abs().sum()) > 0 for p in seg_layers]
    assert reached == ([False, False] if handoff == "detached_codes" else [True, True])
    assert model.vfe.layers[0][0].weight.grad is not None  # the point features stay attached


# ------------------------------------------------------------------ optimiser
def test_weight_decay_policies() -> None:
    from fsd.engine.config import TrainConfig
    from fsd.engine.train import build_optimizer, param_groups

    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.LayerNorm(8), torch.nn.BatchNorm1d(8))
    lin_w, lin_b, ln_w, ln_b, bn_w, bn_b = model.parameters()
    decayed = {id(p) for p in param_groups(model, 0.05, "norm")[0]["params"]}
    # the release: only the norm layers are exempt, the Linear's bias is decayed
    assert decayed == {id(lin_w), id(lin_b)}
    decayed = {id(p) for p in param_groups(model, 0.05, "norm_and_bias")[0]["params"]}
    assert decayed == {id(lin_w)}
    opt = build_optimizer(model, TrainConfig(betas=(0.9, 0.999), no_decay="norm"))
    assert opt.param_groups[0]["betas"] == (0.9, 0.999) and opt.param_groups[1]["weight_decay"] == 0.0
    with pytest.raises(ValueError, match="no_decay"):
        param_groups(model, 0.05, "bias")


def test_waymo_preset_block_widths_equal_the_release_config() -> None:
    # configs/fsd/fsd_waymoD1_1x.py: SIR in_channels [84, 133, 133], SIR2 [275 - 64 + 2, 131 + 13 + 2 x5],
    # group feature 128 * 3 * 2, the seg head's input 67
    from fsd.engine.config import load_run_config
    from fsd.models.build import build_model

    model = build_model(load_run_config("waymo"))
    assert [b.lin1[0].in_features for b in model.sir.blocks] == [84, 133, 133]  # type: ignore[union-attr]
    assert [b.lin1[0].in_features for b in model.gc.sir.blocks] == [213] + [146] * 5  # type: ignore[union-attr]
    assert model.sir.out_channels == 768 and model.point_feat_channels == 67  # type: ignore[union-attr]
    assert model.encoder.spatial_shape == (32, 640, 640)  # type: ignore[union-attr]


def test_proposal_cap_per_class_or_per_sample() -> None:
    from fsd.models.postprocess import select_boxes

    # six far-apart boxes of one sample: classes 0, 0, 0, 1, 1, 1 with descending scores
    boxes = torch.tensor([[10.0 * i, 0, 0, 2, 1, 1, 0] for i in range(6)])
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    labels = torch.tensor([0, 0, 0, 1, 1, 1])
    batch = torch.zeros(6, dtype=torch.long)
    per_class = select_boxes(boxes, scores, labels, batch, 0.25, 0.0, 2, cap_per_label=True)
    assert per_class.tolist() == [0, 1, 3, 4]  # the 2 best of each class, still score-descending
    per_sample = select_boxes(boxes, scores, labels, batch, 0.25, 0.0, 2)
    assert per_sample.tolist() == [0, 1]


# ------------------------------------------------------------------ AV2: softmax segmentation, task heads
def _np_softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(1, keepdims=True))
    return e / e.sum(1, keepdims=True)


def test_softmax_segmentation_cross_entropy_matches_formula() -> None:
    from fsd.models.segmentation import BACKGROUND, IGNORE, SoftmaxSegVoteHead, build_seg_head

    torch.manual_seed(11)
    n, k = 40, 4
    cfg = SegVoteConfig(hidden=(8,), loss="softmax_ce", background_weight=0.1, seg_weight=3.0)
    head = build_seg_head(6, k, cfg)
    assert isinstance(head, SoftmaxSegVoteHead)
    logits, votes = head(torch.randn(n, 6))
    assert logits.shape == (n, k + 1) and votes.shape == (n, 3 * (k + 1))  # background logit last
    labels = torch.full((n,), BACKGROUND, dtype=torch.long)
    labels[:12] = torch.tensor([0, 1, 2, 3, 0, 1, 2, 3, 0, 0, IGNORE, IGNORE])
    loss = head.loss(logits, votes, labels, torch.zeros(n, 3))
    # (1 / N) sum_i w[y_i] * -log softmax(z_i)[y_i]; background is class k with weight 0.1; ignored points
    # count 0 but stay in N (mmseg's cross_entropy with class_weight, then a plain mean)
    z = logits.detach().numpy().astype(np.float64)
    y = np.where(labels.numpy() == BACKGROUND, k, labels.numpy())
    w = np.array([1.0] * k + [0.1])
    keep = labels.numpy() != IGNORE
    nll = -np.log(_np_softmax(z)[np.arange(n), np.where(keep, y, 0)])
    want = (w[np.where(keep, y, 0)] * nll * keep).sum() / n
    np.testing.assert_allclose(float(loss["loss_seg"].detach()), 3.0 * want, rtol=1e-5)
    # the class scores are the softmax probabilities of the K classes, background left out
    scores = head.class_scores(logits).detach().numpy()
    np.testing.assert_allclose(scores, _np_softmax(z)[:, :k], rtol=1e-5)
    assert head.exclusive_scores and not build_seg_head(6, k, SegVoteConfig(hidden=(8,))).exclusive_scores


def test_class_groups_select_foreground_by_summed_softmax_and_vote_with_the_argmax_member() -> None:
    from fsd.models.config import GroupingConfig
    from fsd.models.grouping import ClassGroups, select_foreground

    torch.manual_seed(12)
    p, k = 30, 5
    groups = ClassGroups(((0,), (1, 3, 4), (2,)))  # members out of class order on purpose
    logits = torch.randn(p, k + 1) * 2
    probs = torch.softmax(logits, 1)[:, :k]
    votes = torch.randn(p, 3 * (k + 1))
    scores = groups.scores(probs, exclusive=True)
    pr = probs.numpy()
    want = np.stack([pr[:, 0], pr[:, [1, 3, 4]].sum(1), pr[:, 2]], 1)
    np.testing.assert_allclose(scores.numpy(), want, rtol=1e-6)
    # sigmoid scores are not exclusive: their max
    np.testing.assert_allclose(groups.scores(probs, exclusive=False)[:, 1].numpy(), pr[:, [1, 3, 4]].max(1))
    thr = (0.3, 0.2, 0.1)
    cfg = GroupingConfig(score_thresholds=thr, warmup_topk=(1, 1, 1), warmup_iters=0, buffer_start=0.0,
                         vote_voxel_sizes=(0.1,) * 3, connect_dists=(0.2,) * 3)  # fmt: skip
    pi, gi = select_foreground(scores, torch.zeros(p, dtype=torch.long), 1, cfg, 10, training=False)
    sel = {(int(a), int(b)) for a, b in zip(pi, gi)}
    assert sel == {(i, g) for i in range(p) for g in range(3) if want[i, g] > thr[g]}
    # each point's vote for a group: the offsets of its member with the highest logit
    gv = groups.votes(logits, votes).numpy()
    for i in range(p):
        for g, members in enumerate(groups.members):
            best = members[int(np.argmax(logits.numpy()[i, list(members)]))]
            np.testing.assert_array_equal(gv[i, 3 * g : 3 * g + 3], votes.numpy()[i, 3 * best : 3 * best + 3])
    # every class its own group, in class order: the inputs come back as they are
    ident = ClassGroups(((0,), (1,), (2,)))
    assert ident.identity and ident.scores(probs, True) is probs
    assert ident.votes(logits, votes) is votes and ident.grouping_config(cfg) is cfg


def _grouped_config(**seg: object):  # type: ignore[no-untyped-def]
    import dataclasses

    from _fsd_reference import _tiny
    from fsd.models.config import ClassGroup

    base = _tiny("nogc")
    return dataclasses.replace(
        base,
        class_names=("Vehicle", "Pedestrian", "Cyclist"),
        seg=dataclasses.replace(base.seg, loss="softmax_ce", seg_weight=3.0, **seg),
        grouping=dataclasses.replace(
            base.grouping,
            score_thresholds=(0.05, 0.05, 0.05),
            warmup_topk=(200, 50, 50),
            vote_voxel_sizes=(0.3, 0.05, 0.05),
            connect_dists=(0.6, 0.1, 0.1),
        ),
        gc=dataclasses.replace(
            base.gc,
            assign_iou=(0.45, 0.35, 0.35),
            release_pos_iou=(0.8, 0.65, 0.65),
            release_neg_iou=(0.2,) * 3,
        ),
        class_groups=(ClassGroup("vehicle", ("Vehicle",)), ClassGroup("vru", ("Cyclist", "Pedestrian"))),
    )


def test_fsd_groups_by_class_group_with_the_argmax_members_votes() -> None:
    from fsd.models.fsd import FSD
    from fsd.models.stages import PointFields

    torch.manual_seed(13)
    model = FSD(_grouped_config()).eval()
    p, k = 12, 3
    xyz = torch.randn(p, 3) * 3
    logits = torch.full((p, k + 1), -5.0)
    logits[:4, 0] = 5.0  # vehicle
    logits[4:8, 1] = 5.0  # pedestrian (group vru)
    logits[8:10, 2] = 5.0  # cyclist (group vru)
    logits[10:, 3] = 5.0  # background
    votes = torch.randn(p, 3 * (k + 1))
    # each point's arg-max member votes for one centre per class (so that CCL keeps them: >= 2 votes per cell)
    member = torch.tensor([0] * 4 + [1] * 4 + [2] * 2)
    # away from every vote-voxel boundary (a centre on one splits its votes between two cells by rounding)
    centre = torch.tensor([[5.013, 5.013, 0.0], [-5.013, 5.013, 0.0], [-5.013, -5.013, 0.0]])
    for i in range(10):
        c = int(member[i])
        votes[i, 3 * c : 3 * c + 3] = centre[c] - xyz[i]
    fields = PointFields(
        xyz, torch.zeros(p, dtype=torch.long), xyz / 20, torch.zeros(p, 1), logits, votes, torch.zeros(p, 4)
    )
    g = model.group(fields, 1, 10**6, training=False)
    chosen = {int(i): int(c) for i, c in zip(g.point_idx, g.class_idx)}
    assert chosen == {**{i: 0 for i in range(4)}, **{i: 1 for i in range(4, 10)}}  # class-group indices
    chan = 3 * member[g.point_idx][:, None] + torch.arange(3)[None]
    torch.testing.assert_close(g.centres, xyz[g.point_idx] + votes[g.point_idx[:, None], chan])
    # one group per class group here: the pedestrians and cyclists share the "vru" group's CCL run
    assert sorted(g.group_class.tolist()) == [0, 1, 1]


def test_task_heads_score_every_class_of_their_task_for_every_cluster() -> None:
    from fsd.models.heads import TaskHead

    torch.manual_seed(14)
    k, m = 5, 9
    members = ((2, 0), (1,), (3, 4))
    cfg = HeadConfig(shared=(16,), class_hidden=(8, 8), direction_weight=0.2)
    head = SparseHead(10, k, cfg, members).eval()
    assert head.classes is None and head.tasks is not None and len(head.tasks) == 3
    feats = torch.randn(m, 10)
    logits, codes, direction = head.forward_all(feats)
    assert logits.shape == (m, k) and codes.shape == (m, k, 8) and direction is not None
    h = head.shared(feats)
    for task, cls in zip(head.tasks, members):
        assert isinstance(task, TaskHead) and task.score[-1].out_features == len(cls)
        ref_code = torch.cat([task.center(h), task.size(h), task.rot(h)], dim=1)
        for j, c in enumerate(cls):
            torch.testing.assert_close(logits[:, c], task.score(h)[:, j])  # its own score for every cluster
            torch.testing.assert_close(codes[:, c], ref_code)  # one box for the task's classes
            torch.testing.assert_close(direction[:, c], task.direction(h)[:, 0])  # type: ignore[misc]
    rows = all_class_rows(logits, codes, direction, torch.randn(m, 3), torch.zeros(m, dtype=torch.long))
    assert rows.label.tolist() == list(range(k)) * m and rows.group.tolist() == sorted(list(range(m)) * k)
    # the own-class form: each group's column of the every-class outputs
    group_class = torch.tensor([0, 4, 2, 1, 3, 0, 2, 4, 1])
    own_logits, own_codes, own_dir = head(feats, group_class)
    rows_m = torch.arange(m)
    torch.testing.assert_close(own_logits, logits[rows_m, group_class])
    torch.testing.assert_close(own_codes, codes[rows_m, group_class])
    torch.testing.assert_close(own_dir, direction[rows_m, group_class])


def test_task_assignment_and_per_task_regression_normaliser() -> None:
    from fsd.models.heads import assign_groups_to_task_gt

    members = ((0,), (1, 2))
    # GT of sample 0: a class-2 box then a class-1 box both containing cluster 0; a class-0 box at cluster 1
    gt = torch.tensor([[0.0, 0, 0, 4, 4, 2, 0], [0.5, 0, 0, 4, 4, 2, 0], [10.0, 0, 0, 4, 2, 2, 0]])
    lab = torch.tensor([2, 1, 0])
    centres = torch.tensor([[0.2, 0.0, 0.0], [10.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    k = 3
    rows = all_class_rows(
        torch.zeros(3, k), torch.zeros(3, k, 8), None, centres, torch.zeros(3, dtype=torch.long)
    )
    pos, target = assign_groups_to_task_gt(rows.centre, rows.label, rows.batch, [gt], [lab], members, "first")
    # cluster 0: task (1, 2) takes the first box in the task's order: class 1 before class 2 (the release's
    # modify_gt_for_single_task reorders the GT by the task's classes), so only (0, class 1) is positive
    assert pos.view(3, k).tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    torch.testing.assert_close(target[1], gt[1])
    _, near = assign_groups_to_task_gt(rows.centre, rows.label, rows.batch, [gt], [lab], members, "nearest")
    # nearest centre instead: the class-2 box (0.2 m away, the class-1 box 0.3 m), so (0, class 2) is positive
    assert near[1].abs().sum() == 0 and torch.equal(near[2], gt[0])
    # regression normalised per task: the sum over a task's positives / their count, summed over tasks
    torch.manual_seed(15)
    head = SparseHead(6, k, HeadConfig(shared=(8,), class_hidden=(4,)), members)
    rows = all_class_rows(
        *head.forward_all(torch.randn(4, 6)), torch.randn(4, 3), torch.zeros(4, dtype=torch.long)
    )
    pos = torch.zeros(12, dtype=torch.bool)
    pos[[0, 4, 7, 11]] = True  # task 0: 1 positive (class 0); task 1: 3 (classes 1, 1, 2)
    target = torch.cat([rows.centre + 0.3, torch.full((12, 3), 2.0), torch.full((12, 1), 0.4)], dim=1)
    loss = head.loss(rows.logits, rows.codes, rows.centre, pos, target, None, rows.label, num_groups=4)
    d = (rows.codes[pos, :3] - (target[pos, :3] - rows.centre[pos])).abs().sum(1).detach().numpy()
    task = np.array([0, 1, 1])[rows.label[pos].numpy()]
    want = d[task == 0].sum() / 1 + d[task == 1].sum() / 3
    np.testing.assert_allclose(float(loss["loss_center"].detach()), 0.5 * want, rtol=1e-5)


def test_proposal_cap_per_task_head() -> None:
    from fsd.models.postprocess import select_boxes

    boxes = torch.tensor([[10.0 * i, 0, 0, 2, 1, 1, 0] for i in range(6)])
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    labels = torch.tensor([0, 1, 0, 1, 2, 2])
    task = torch.tensor([0, 0, 1])[labels]  # classes 0 and 1 share a task head, class 2 has its own
    keep = select_boxes(
        boxes,
        scores,
        labels,
        torch.zeros(6, dtype=torch.long),
        0.25,
        0.0,
        2,
        cap_per_label=True,
        cap_labels=task,
    )
    assert keep.tolist() == [0, 1, 4, 5]


def test_class_groups_are_checked() -> None:
    import dataclasses

    from fsd.models.config import ClassGroup

    cfg = _grouped_config()
    with pytest.raises(ValueError, match="exactly one group"):
        dataclasses.replace(
            cfg, class_groups=(ClassGroup("a", ("Vehicle", "Pedestrian")), ClassGroup("b", ("Pedestrian",)))
        )
    with pytest.raises(ValueError, match="unknown class"):
        dataclasses.replace(cfg, class_groups=(ClassGroup("a", ("Vehicle", "Pedestrian", "Cyclist", "Dog")),))
    with pytest.raises(ValueError, match=r"grouping.connect_dists: the classes of group 'vru'"):
        dataclasses.replace(cfg, grouping=dataclasses.replace(cfg.grouping, connect_dists=(0.6, 0.1, 0.2)))
    with pytest.raises(ValueError, match="score_all_classes"):
        dataclasses.replace(cfg, head=dataclasses.replace(cfg.head, score_all_classes=False))


def _mlp_params(c_in: int, hidden: list[int], out: int) -> int:
    """The release's build_mlp: bias-free Linear -> norm (weight + bias) per hidden layer, a biased output."""
    n, c = 0, c_in
    for h in hidden:
        n += c * h + 2 * h
        c = h
    return n + c * out + out


def test_av2_preset_builds_the_release_model_widths() -> None:
    # configs/argo2/argo_onestage_12e.py: VoteSegHead in_channel 67, hidden [128, 128], 26 + 1 logits and
    # (26 + 1) x 3 votes; SIR in_channels [179, 132, 132]; SparseClusterHeadV2 in_channel 768, shared
    # [1024, 1024], six tasks with score (n, 2, 128) and centre / dim / rot (3 / 3 / 2, 2, 128)
    from fsd.engine.config import load_run_config
    from fsd.models.build import build_model

    model = build_model(load_run_config("av2"))
    cfg = model.config
    groups = [len(g.classes) for g in cfg.class_groups]
    assert groups == [1, 4, 6, 9, 5, 1] and cfg.seg.loss == "softmax_ce" and cfg.seg.seg_weight == 3.0
    assert model.seg_head.num_logits == 27 and model.seg_head.vote.out_features == 81
    # two bias-free Linear -> BatchNorm -> ReLU layers, then the seg (27) and vote (81) Linears
    trunk = 67 * 128 + 2 * 128 + 128 * 128 + 2 * 128
    assert sum(p.numel() for p in model.seg_head.parameters()) == trunk + 129 * 27 + 129 * 81 == 39_404
    assert [b.lin1[0].in_features for b in model.sir.blocks] == [179, 132, 132]  # type: ignore[union-attr]
    shared = 768 * 1024 + 2 * 1024 + 1024 * 1024 + 2 * 1024  # two bias-free Linear -> LN -> ReLU layers
    tasks = sum(
        _mlp_params(1024, [128, 128], n) + sum(_mlp_params(1024, [128, 128], o) for o in (3, 3, 2))
        for n in groups
    )
    assert sum(p.numel() for p in model.head.parameters()) == shared + tasks == 5_399_882
    assert tasks == 3_560_778
    assert model.head.tasks is not None and len(model.head.tasks) == 6

    # the other modules, from the same config (mmdet3d's bias-free convs / Linears with BatchNorm):
    def conv(c_in: int, c_out: int) -> int:  # a 3x3x3 sparse conv and its norm
        return 27 * c_in * c_out + 2 * c_out

    # SimpleSparseUNet: input conv, encoder (64,), (64,) x3, (64,) x3, (128,) x3; decoder per stage a
    # SparseBasicBlock lateral, a merge conv from twice the width and an up conv (conv_out removed)
    encoder = conv(64, 64) + 7 * conv(64, 64) + conv(64, 128) + 2 * conv(128, 128)
    decoder = 2 * conv(128, 128) + conv(256, 128) + conv(128, 64) + 3 * (3 * conv(64, 64) + conv(128, 64))
    assert sum(p.numel() for p in model.encoder.parameters()) == encoder + decoder == 5_644_416
    # DynamicScatterVFE [64, 64] on 4 + 3 + 3 channels, the pooled feature concatenated before the second
    assert sum(p.numel() for p in model.vfe.parameters()) == (10 * 64 + 128) + (128 * 64 + 128)
    # SIR: the release's bias-free Linears, each with its LayerNorm
    sir_release = sum(
        (3 * 16 + 32) + (16 * 32 + 64) + (32 * c + 2 * c) + (c * 128 + 256) + (256 * 128 + 256)
        for c in (179, 132, 132)
    )
    assert sum(p.numel() for p in model.sir.parameters()) == sir_release  # type: ignore[union-attr]
    # the whole model: the count computed from the release's config
    assert sum(p.numel() for p in model.parameters()) == 11_266_364


def test_av2_presets_train_a_few_steps_on_a_tiny_synthetic_set(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the release's route: segmentation-only pretraining, then the detector from its weights
    from _synthetic_data import write_tiny_dataset
    from fsd.cli import main
    from fsd.config import from_dict
    from fsd.engine.checkpoint import load_checkpoint
    from fsd.engine.config import RunConfig
    from fsd.models.build import build_model
    from fsd.structures.batch import PointBatch

    data = write_tiny_dataset(tmp_path / "data", {"train": (2, 0)})

    def train(preset: str, out: Path, *extra: str) -> list[dict[str, float]]:
        args = ["train", preset, "--data", str(data), "--out", str(out), "--set", "train.max_steps=2"]
        assert main([*args, "--set", "train.log_every=1", *extra]) == 0
        seen = capsys.readouterr()
        steps = [line for line in (seen.out + seen.err).splitlines() if line.startswith("step ")]
        parsed = []
        for line in steps:
            inner = line.split("[", 1)[1].split("]", 1)[0].split()
            parsed.append({inner[i]: float(inner[i + 1]) for i in range(0, len(inner), 2)})
        return parsed

    pre = train("av2_seg_pretrain", tmp_path / "pre")
    assert len(pre) == 2 and all(math.isfinite(v) for s in pre for v in s.values())
    assert all(s["loss_seg"] > 0 and s["loss_cls"] == 0 for s in pre)  # segmentation only
    det = train("av2", tmp_path / "det", "--set", f"train.init_from={tmp_path / 'pre' / 'last.pt'}")
    assert len(det) == 2 and all(math.isfinite(v) for s in det for v in s.values())
    assert all(s["loss_seg"] > 0 and s["loss_cls"] > 0 for s in det)
    state = load_checkpoint(tmp_path / "det" / "last.pt")
    model = build_model(from_dict(RunConfig, state["config"]))
    model.load_state_dict(state["model"])
    pts = torch.from_numpy(np.random.default_rng(0).uniform(-20, 20, (3000, 4)).astype(np.float32))
    pts[:, 2] = pts[:, 2] / 10
    dets = model.predict(PointBatch.from_points([pts], ("x", "y", "z", "intensity")))
    assert len(dets) == 1 and bool((dets[0].labels < 26).all())


def _pytorch_default_bound(layer: torch.nn.Linear) -> float:
    # nn.Linear.reset_parameters: weights and bias uniform in +-1 / sqrt(fan_in)
    return 1.0 / math.sqrt(layer.in_features)


@pytest.mark.parametrize("output_init", ["release", "prior"])
def test_output_layer_initialisation(output_init: str) -> None:
    """``output_init: release`` leaves the release's initialisation: VoteSegHead.init_weights' N(0, 0.01) with
    bias 0 on the segmentation logits, PyTorch's defaults on the vote, stage-1 and group-correction output
    layers (the release's heads initialise nothing). ``prior``: the focal-loss prior bias -2.19 on the score
    layers, N(0, 1e-3) box outputs."""
    torch.manual_seed(0)
    seg = SegVoteHead(64, 3, SegVoteConfig(hidden=(64,), output_init=output_init))  # type: ignore[arg-type]
    head = SparseHead(32, 3, HeadConfig(shared=(64,), class_hidden=(128, 128), output_init=output_init))  # type: ignore[arg-type]
    gc_cfg = GroupCorrectionConfig(mlp=(64,), residual_code="metric", output_init=output_init)  # type: ignore[arg-type]
    gc = GroupCorrection(4, gc_cfg)
    assert head.classes is not None
    score = head.classes[0].score[-1]
    box = [head.classes[0].center[-1], head.classes[0].size[-1], head.classes[0].rot[-1]]
    gc_reg = gc.reg[-1]
    torch.set_grad_enabled(False)  # reading parameters only (restored below)
    try:
        _check_output_init(output_init, seg, score, box, gc_reg)
    finally:
        torch.set_grad_enabled(True)


def _check_output_init(output_init: str, seg, score, box, gc_reg) -> None:  # type: ignore[no-untyped-def]
    if output_init == "release":
        assert float(seg.seg.bias.abs().max()) == 0.0
        assert 0.008 < float(seg.seg.weight.std()) < 0.012
        for layer in [seg.vote, score, *box, gc_reg]:
            bound = _pytorch_default_bound(layer)
            assert float(layer.weight.abs().max()) <= bound
            # spread over the bound, as uniform draws are (std bound / sqrt 3), not the prior's 1e-3
            assert float(layer.weight.std()) > 0.4 * bound
            assert float(layer.bias.abs().max()) <= bound and float(layer.bias.abs().max()) > 0
    else:
        torch.testing.assert_close(seg.seg.bias, torch.full_like(seg.seg.bias, -2.19))
        torch.testing.assert_close(score.bias, torch.full_like(score.bias, -2.19))
        for layer in [seg.vote, *box, gc_reg]:
            assert float(layer.weight.std()) < 2e-3
        for layer in [seg.vote, *box]:
            assert float(layer.bias.abs().max()) == 0.0
        # the metric residual code starts at its RoI: cos(dyaw) = 1
        assert float(gc_reg.bias[7]) == 1.0 and float(gc_reg.bias[:7].abs().max()) == 0.0


def test_presets_initialise_and_label_as_the_release() -> None:
    """Every release preset starts from the release's initialisation and counts points of ignored boxes as
    background; the small CPU preset keeps its own (named) initialisation."""
    from fsd.engine.config import load_run_config

    for name in ("waymo", "av2", "waymo_fsdpp", "av2_fsdpp", "waymo_sst", "av2_seg_pretrain"):
        m = load_run_config(name, []).model
        assert (m.seg.output_init, m.head.output_init, m.gc.output_init) == ("release",) * 3, name
        assert m.seg.ignored_boxes == "background", name
    m = load_run_config("small", []).model
    assert (m.seg.output_init, m.head.output_init, m.gc.output_init) == ("prior",) * 3
    assert m.seg.ignored_boxes == "background"


def test_checkpoints_stored_before_the_added_fields_load_as_trained(tmp_path: Path) -> None:
    """A config stored before a field existed (here: the small preset's checkpoint without this stop's
    fields) gets the value that reproduces the old model (``fsd.engine.config.ADDED_FIELDS``), not today's
    default: the SST keeps its projections, so the weights fit; FSD_plain keeps its voted centres."""
    from fsd.config import to_dict
    from fsd.engine.checkpoint import build_model, model_from_checkpoint, save_checkpoint
    from fsd.engine.config import ADDED_FIELDS, load_run_config

    cfg = load_run_config("small", ["model.variant=plain"])
    model = build_model(cfg)
    stored = to_dict(cfg)
    for dotted in ADDED_FIELDS:
        *parents, leaf = dotted.split(".")
        d = stored
        for p in parents:
            d = d[p]
        del d[leaf]
    save_checkpoint(tmp_path / "old.pt", {"model": model.state_dict(), "config": stored})
    loaded, got = model_from_checkpoint(tmp_path / "old.pt")
    assert got.model.encoder.sst.projections and got.model.grouping.plain_centre == "vote"
    assert got.model.seg.output_init == "prior" and got.model.seg.ignored_boxes == "background"
    # fields of #17 and #21 too: the pre-release switch values, the regressed stage-1 direction target
    assert got.model.grouping.plain_units == "pre_voxels" and got.model.head.direction_target == "regressed"
    assert not got.model.sir.refeed_raw and got.model.gc.residual_code == "metric"
    for k, v in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    # a config that names the fields keeps its own values
    save_checkpoint(tmp_path / "new.pt", {"model": model.state_dict(), "config": to_dict(cfg)})
    assert model_from_checkpoint(tmp_path / "new.pt")[1].model.grouping.plain_centre == "voxel"


@pytest.mark.parametrize("soft_label", ["release", "paper"])
def test_iou_score_label_as_the_release_or_the_paper(soft_label: str) -> None:
    """The release's multi-class label (FullySparseBboxHead.get_multi_class_soft_label): positives get
    clip((IoU - neg) / (pos - neg)) with their class's thresholds, every sampled negative 0; the paper's
    min(1, max(0, 2 IoU - 0.5)) on every RoI. Checked through the score loss against numpy."""
    cfg = GroupCorrectionConfig(
        sir=SIRConfig(num_blocks=1, hidden=8),
        mlp=(8,),
        dropout=0.0,
        assign_iou=(0.45, 0.35),
        release_pos_iou=(0.8, 0.65),
        release_neg_iou=(0.2, 0.15),
        soft_label=soft_label,  # type: ignore[arg-type]
    )
    gc = GroupCorrection(4, cfg)
    iou = torch.tensor([0.9, 0.6, 0.45, 0.4, 0.3, 0.1, 0.5, 0.36, 0.3, 0.7])
    roi_class = torch.tensor([0, 0, 0, 0, 0, 0, 1, 1, 1, 1])
    positive = iou >= torch.tensor(cfg.assign_iou)[roi_class]
    boxes = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]]).repeat(10, 1)
    targets = RoiTargets(torch.arange(10), iou, boxes, positive)
    logits = torch.linspace(-2.0, 2.0, 10)
    out = gc.loss(logits, torch.zeros(10, gc.code_size), boxes, roi_class, targets)

    i, c, pos = iou.numpy().astype(np.float64), roi_class.numpy(), positive.numpy()
    if soft_label == "release":
        hi, lo = np.array([0.8, 0.65])[c], np.array([0.2, 0.15])[c]
        q = np.where(pos, np.clip((i - lo) / (hi - lo), 0, 1), 0.0)
        assert q[3] == 0.0 and q[8] == 0.0  # negatives above the ramp's start
    else:
        q = np.clip(2 * i - 0.5, 0, 1)
    p = 1 / (1 + np.exp(-logits.numpy().astype(np.float64)))
    with np.errstate(divide="ignore", invalid="ignore"):
        ent = -np.nan_to_num(q * np.log(q)) - np.nan_to_num((1 - q) * np.log(1 - q))
    kl = -(q * np.log(p) + (1 - q) * np.log(1 - p)) - ent
    np.testing.assert_allclose(float(out["loss_iou"]), cfg.iou_weight * kl.sum() / 10, rtol=1e-5)


def test_norm_layers_as_the_release() -> None:
    """The release's norms (W, P, S, A): VFE and U-Net BatchNorm eps 1e-3, momentum 0.01; the segmentation
    head's naiveSyncBN1d at its defaults (eps 1e-5, momentum 0.1); LayerNorm eps 1e-5 in the stage-1 head
    (`LN` without arguments), 1e-3 in SIR and SIR2. The small preset keeps momentum 0.1 and eps 1e-3."""
    from torch import nn

    from fsd.engine.config import load_run_config
    from fsd.models.build import build_model

    def norms(module: nn.Module, kind: type[nn.Module]) -> set[tuple[float, float | None]]:
        return {(m.eps, getattr(m, "momentum", None)) for m in module.modules() if isinstance(m, kind)}

    for name in ("waymo", "av2", "waymo_fsdpp"):
        model = build_model(load_run_config(name, []))
        assert norms(model.vfe, nn.BatchNorm1d) == {(1e-3, 0.01)}, name
        assert norms(model.encoder, nn.BatchNorm1d) == {(1e-3, 0.01)}, name
        assert norms(model.seg_head, nn.BatchNorm1d) == {(1e-5, 0.1)}, name
        assert {e for e, _ in norms(model.head, nn.LayerNorm)} == {1e-5}, name
        assert {e for e, _ in norms(model.sir, nn.LayerNorm)} == {1e-3}, name
        if model.gc is not None:
            assert {e for e, _ in norms(model.gc, nn.LayerNorm)} == {1e-3}, name
    small = build_model(load_run_config("small", []))
    assert norms(small.vfe, nn.BatchNorm1d) == {(1e-3, 0.1)}
    assert norms(small.seg_head, nn.BatchNorm1d) == {(1e-3, 0.1)}
    assert {e for e, _ in norms(small.head, nn.LayerNorm)} == {1e-3}
    unet_over = ["model.encoder.kind=unet", "model.encoder.voxel_size=[0.3,0.3,0.3]"]
    unet_small = build_model(load_run_config("small", unet_over))
    assert norms(unet_small.encoder, nn.BatchNorm1d) == {(1e-3, 0.1)}
    # the dense baseline: its VFE at 0.1 as before, its encoder and neck at 0.01 as before
    dense = build_model(load_run_config("dense_small", []))
    assert norms(dense.vfe, nn.BatchNorm1d) == {(1e-3, 0.1)}
    assert norms(dense.encoder, nn.BatchNorm1d) == {(1e-3, 0.01)}


def test_presets_train_and_label_as_the_release() -> None:
    """The release's final epoch (DisableAugmentationHook in W, P, S: copy-paste, flips and rotation /
    scaling off; none in the AV2 configs) and its IoU label; the small preset keeps its augmentation and the
    paper's label."""
    from fsd.engine.config import load_run_config

    for name in ("waymo", "waymo_fsdpp", "waymo_sst"):
        cfg = load_run_config(name, [])
        assert (cfg.train.copy_paste_off_epochs, cfg.train.augment_off_epochs) == (1, 1), name
        assert cfg.model.gc.soft_label == "release", name
    for name in ("av2", "av2_fsdpp", "av2_seg_pretrain"):
        cfg = load_run_config(name, [])
        assert (cfg.train.copy_paste_off_epochs, cfg.train.augment_off_epochs) == (0, 0), name
    small = load_run_config("small", [])
    assert (small.train.copy_paste_off_epochs, small.train.augment_off_epochs) == (1, 0)
    assert small.model.gc.soft_label == "paper"


def test_corner_loss_per_corner_and_averaged_over_the_car_positives() -> None:
    """The release's get_corner_loss_lidar: per corner the nearer of the GT's and its flipped copy's, Huber
    (delta 1 m), the mean over the Car positives' 8 corners; against numpy corners."""
    from fsd.models.box_coding import flip_min_corner_loss
    from fsd.structures import Boxes3D

    g = np.random.default_rng(3)
    gt = np.concatenate([g.uniform(-5, 5, (6, 3)), g.uniform(1, 5, (6, 3)), g.uniform(-3, 3, (6, 1))], 1)
    # shifted sideways and turned by about a quarter turn, so that the nearer copy changes across corners
    turn = np.pi / 2 + g.uniform(-0.3, 0.3, (6, 1))
    pred = gt + np.concatenate([g.normal(0, 2.0, (6, 3)), g.normal(0, 0.3, (6, 3)), turn], 1)
    flip = gt.copy()
    flip[:, 6] += np.pi
    pc, d = Boxes3D(pred).corners(), []
    for t in (gt, flip):
        d.append(np.linalg.norm(pc - Boxes3D(t).corners(), axis=-1))
    m = np.minimum(d[0], d[1])
    want = np.where(m < 1, 0.5 * m**2, m - 0.5).mean(axis=1)
    got = flip_min_corner_loss(torch.from_numpy(pred), torch.from_numpy(gt), per_corner=True)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-9, atol=1e-12)
    # the whole-box rule differs where the nearer copy changes from corner to corner
    per_box = np.minimum(*(np.where(x < 1, 0.5 * x**2, x - 0.5).mean(axis=1) for x in d))
    np.testing.assert_allclose(flip_min_corner_loss(torch.from_numpy(pred), torch.from_numpy(gt)), per_box)
    assert (per_box >= want - 1e-12).all() and (per_box > want + 1e-6).any()

    # normaliser: the mean over the Car (class 0) positives, not the sum over every class's positives
    cfg = GroupCorrectionConfig(
        sir=SIRConfig(num_blocks=1, hidden=8), mlp=(8,), dropout=0.0, assign_iou=(0.45, 0.35)
    )
    gc = GroupCorrection(4, cfg)
    rois = torch.from_numpy(gt).float()
    roi_class = torch.tensor([0, 0, 1, 1, 0, 1])
    positive = torch.tensor([True, True, True, True, False, False])
    targets = RoiTargets(torch.arange(6), torch.full((6,), 0.9), torch.from_numpy(pred).float(), positive)
    codes = torch.zeros(6, gc.code_size)
    out = gc.loss(torch.zeros(6), codes, rois, roi_class, targets)
    boxes = gc.decode(codes[:2], rois[:2])
    expect = flip_min_corner_loss(boxes, targets.gt[:2], per_corner=True).mean()
    torch.testing.assert_close(out["loss_corner"], cfg.corner_weight * expect)


def test_group_correction_rows_hold_every_grouped_copy_as_the_release() -> None:
    """``gc.point_copies: all`` (the release's prepare_multi_class_roi_input): the points in no group with a
    zero SIR feature, then every (point, class) copy with its own; ``last``: one row per pre-voxel. Without
    points in two groups both give the same refined boxes."""
    import dataclasses

    from _fsd_reference import _tiny, reference_batch
    from fsd.models.fsd import FSD

    torch.manual_seed(0)
    base = _tiny("fsd")
    assert base.gc.point_copies == "all"
    cfg = dataclasses.replace(base, gc=dataclasses.replace(base.gc, max_points_per_roi=10**6))
    model = FSD(cfg).eval()
    batch = reference_batch(len(cfg.class_names))
    with torch.no_grad():
        pts, bidx = model.prepare(batch)
        grid = model.voxelize(pts, bidx, batch.batch_size)
        fields = model.pre_voxelize(model.segment(pts, bidx, model.encode(pts, grid))[0])
        grouping = model.group(fields, batch.batch_size, 0, training=False)
        preds = model.recognise(fields, grouping)
        proposals = model.propose(preds, grouping)
    idx = grouping.point_idx
    assert idx.numel() > 0 and len(proposals) > 0
    assert preds.point_features is not None
    c_sir = preds.point_features.shape[1]
    # one point copied into a second group with another SIR feature
    twice = dataclasses.replace(grouping, point_idx=torch.cat([idx, idx[:1]]))
    feats = torch.cat([preds.point_features, preds.point_features[:1] + 1.0])
    twice_preds = dataclasses.replace(preds, point_features=feats)
    rows = model.correction_points(fields, twice, twice_preds)
    free = torch.ones(len(fields), dtype=torch.bool)
    free[idx] = False
    n_free = int(free.sum())
    assert len(rows) == n_free + len(idx) + 1
    torch.testing.assert_close(rows.xyz[:n_free], fields.xyz[free])
    torch.testing.assert_close(rows.features[:n_free, :c_sir], torch.zeros(n_free, c_sir))
    torch.testing.assert_close(
        rows.features[:, c_sir:], torch.cat([fields.features[free], fields.features[twice.point_idx]])
    )
    torch.testing.assert_close(rows.features[n_free:, :c_sir], feats)
    torch.testing.assert_close(rows.xyz[n_free:], fields.xyz[twice.point_idx])
    assert rows.raw is not None and rows.raw.shape[0] == len(rows)
    # "last": a row per pre-voxel
    last = FSD(dataclasses.replace(cfg, gc=dataclasses.replace(cfg.gc, point_copies="last"))).eval()
    last.load_state_dict(model.state_dict())
    per_voxel = last.correction_points(fields, twice, twice_preds)
    assert len(per_voxel) == len(fields)
    torch.testing.assert_close(per_voxel.features[free, :c_sir], torch.zeros(n_free, c_sir))
    # the same refined boxes where no point is in two groups (max pooling ignores the row order)
    assert len(torch.unique(idx)) < len(
        idx
    )  # this batch has points in two groups: keep each one's first copy
    first = torch.tensor([int(v) not in set(idx[:k].tolist()) for k, v in enumerate(idx.tolist())])
    once = dataclasses.replace(grouping, point_idx=idx[first])
    once_preds = dataclasses.replace(preds, point_features=preds.point_features[first])
    with torch.no_grad():
        a = model.correct(proposals, model.correction_points(fields, once, once_preds))
        b = last.correct(proposals, last.correction_points(fields, once, once_preds))
        c = model.correct(proposals, model.correction_points(fields, grouping, preds))
    torch.testing.assert_close(a.boxes, b.boxes)
    torch.testing.assert_close(a.scores, b.scores)
    assert not torch.equal(a.scores, c.scores)  # the second copies change what the RoIs pool
