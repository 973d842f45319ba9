"""Issue #17 part B against formula-level references: the release's SST input layer (sine position, token
drop and window levels), FSD++'s 0.05 m input voxel average, and FSD_plain per encoder voxel."""

from __future__ import annotations

import dataclasses
from collections import defaultdict

import numpy as np
import pytest
import torch

from fsd.models.config import SSTConfig
from fsd.models.encoders.sst import SSTEncoder, sine_position, token_keep, window_levels, window_partition
from fsd.ops.scatter import scatter_mean
from fsd.ops.voxelize import voxel_downsample

TRAIN_CAPS = (30, 60, 100)
TEST_CAPS = (30, 60, 100, 144)


pytestmark = pytest.mark.usefixtures("one_thread_seed0")


# ------------------------------------------------------------------ sine position
def test_sine_position_matches_the_release_formula() -> None:
    gen = np.random.default_rng(0)
    window, d, temp = (12, 12), 128, 1000.0
    local = gen.integers(0, 12, size=(50, 2))
    got = sine_position(torch.as_tensor(local), window, d, temp).numpy()
    half = d // 2
    ref = np.zeros((50, d))
    for axis in range(2):
        u = local[:, axis] - window[axis] / 2  # voxels from the window centre, not normalised
        for c in range(half):
            angle = u / temp ** (2 * (c // 2) / half)
            ref[:, axis * half + c] = np.sin(angle) if c % 2 == 0 else np.cos(angle)
    np.testing.assert_allclose(got, ref, atol=1e-5)


def test_sine_encoder_has_no_position_parameters_and_rejects_odd_widths() -> None:
    enc = SSTEncoder(
        4, SSTConfig(d_model=16, num_heads=2, num_layers=2, ffn_channels=16, projections=True), 1
    )
    assert enc.pos is None and not any("pos" in n for n, _ in enc.named_parameters())
    learned = SSTEncoder(
        4, SSTConfig(d_model=16, num_heads=2, num_layers=2, position="learned", projections=True), 1
    )
    assert learned.pos is not None
    with pytest.raises(ValueError, match="multiple of 4"):
        SSTConfig(d_model=18, num_heads=2)
    with pytest.raises(ValueError, match="token_caps_train"):
        SSTConfig(token_caps_train=(60, 30))


# ------------------------------------------------------------------ token drop
def _release_windows(coords: np.ndarray, window: tuple[int, int], shift: bool) -> list[tuple[int, int, int]]:
    """The release's get_window_coors: the window of (b, x + s, y + s), s = w // 2 when shifted."""
    sx, sy = (window[0] // 2, window[1] // 2) if shift else (0, 0)
    return [(int(b), (int(x) + sx) // window[0], (int(y) + sy) // window[1]) for b, _, y, x in coords]


def _release_drop(coords: np.ndarray, order: np.ndarray, window: tuple[int, int], caps: tuple[int, ...]):
    """SSTInputLayerV2.drop_voxel given the shuffled order (``order[k]`` = the k-th voxel after the shuffle):
    per partition, a window of n voxels gets the cap of drop range [lower, upper) holding n, and keeps its
    first cap voxels in the shuffled order; the shifted partition sees the survivors of the first."""
    ranges = [
        ((caps[i - 1] if i else 0), (caps[i] if i < len(caps) - 1 else 10**9)) for i in range(len(caps))
    ]
    alive = list(order)
    for shift in (False, True):
        win = _release_windows(coords, window, shift)
        total: dict = defaultdict(int)
        for v in alive:
            total[win[v]] += 1
        cap = {w: next(c for c, (lo, hi) in zip(caps, ranges) if lo <= n < hi) for w, n in total.items()}
        seen: dict = defaultdict(int)
        kept = []
        for v in alive:
            if seen[win[v]] < cap[win[v]]:
                kept.append(v)
            seen[win[v]] += 1
        alive = kept
    out = np.zeros(len(coords), dtype=bool)
    out[alive] = True
    return out


def _crowded_coords(gen: np.random.Generator) -> np.ndarray:
    """Voxels [b, z, y, x] with windows of every size: 3-D voxels (4 z layers) so that a 12 x 12 window can
    hold up to 576 of them; two samples."""
    rows = set()
    for b in range(2):
        for cx, cy, n in ((6, 6, 400), (30, 8, 150), (8, 40, 70), (40, 40, 45), (60, 10, 20), (20, 60, 5)):
            while sum(1 for r in rows if r[0] == b and abs(r[3] - cx) < 12 and abs(r[2] - cy) < 12) < n:
                rows.add(
                    (b, int(gen.integers(0, 4)), cy + int(gen.integers(-5, 6)), cx + int(gen.integers(-5, 6)))
                )
    return np.array(sorted(rows), dtype=np.int64)


def test_token_drop_keeps_at_most_the_cap_and_drops_the_release_choice() -> None:
    gen = np.random.default_rng(1)
    coords = _crowded_coords(gen)
    cfg = SSTConfig(d_model=16, num_heads=2, num_layers=2, ffn_channels=16, projections=True)
    assert (cfg.token_caps_train, cfg.token_caps_test) == (TRAIN_CAPS, TEST_CAPS)  # the release's drop_info
    enc = SSTEncoder(4, cfg, 4).train()
    c = torch.as_tensor(coords)
    torch.manual_seed(5)
    keep = enc.keep_voxels(c)
    assert keep is not None and 0 < int(keep.sum()) < len(coords)
    torch.manual_seed(5)
    perm = torch.randperm(len(coords)).numpy()  # the shuffle keep_voxels drew
    np.testing.assert_array_equal(keep.numpy(), _release_drop(coords, perm, cfg.window, TRAIN_CAPS))
    # at most the last cap per window in both partitions, and windows under the caps keep every voxel
    for shift in (False, True):
        before = torch.bincount(window_partition(c, cfg.window, shift)[0])
        win_kept = window_partition(c[keep], cfg.window, shift)[0]
        assert int(torch.bincount(win_kept).max()) <= TRAIN_CAPS[-1]
    win0 = window_partition(c, cfg.window, False)[0]
    small = torch.bincount(win0)[win0] < TRAIN_CAPS[-1]
    win1 = window_partition(c, cfg.window, True)[0]
    small &= torch.bincount(win1)[win1] < TRAIN_CAPS[-1]
    assert bool(keep[small].all())
    assert int(before.max()) > TRAIN_CAPS[-1]
    # test mode: the caps 30 / 60 / 100 / 144, repeatable
    enc.eval()
    k1, k2 = enc.keep_voxels(c), enc.keep_voxels(c)
    assert k1 is not None and k2 is not None and torch.equal(k1, k2)
    assert int(torch.bincount(window_partition(c[k1], cfg.window, False)[0]).max()) <= TEST_CAPS[-1]
    assert int(k1.sum()) > int(keep.sum())


def test_token_keep_is_one_partition_of_the_release_drop() -> None:
    win = torch.tensor([0] * 35 + [1] * 10 + [2] * 120)
    priority = torch.randperm(win.shape[0])
    keep = token_keep(win, priority, TRAIN_CAPS)
    assert torch.bincount(win[keep]).tolist() == [35, 10, 100]  # levels: cap 60, cap 30, cap 100
    # window 2 keeps its 100 voxels of lowest priority
    idx2 = (win == 2).nonzero().squeeze(1)
    best = idx2[torch.argsort(priority[idx2])[:100]]
    assert bool(keep[best].all()) and int(keep[idx2].sum()) == 100
    assert window_levels(torch.tensor([1, 29, 30, 59, 60, 99, 100, 500]), TEST_CAPS).tolist() == [
        0, 0, 1, 1, 2, 2, 3, 3,
    ]  # fmt: skip


def test_encoder_output_under_every_cap_equals_the_no_drop_path() -> None:
    gen = np.random.default_rng(2)
    coords = _crowded_coords(gen)
    c = torch.as_tensor(coords)
    # pillars (z = 0): no 12 x 12 window holds more than 144; drop the windows over 100 so both caps fit
    c = torch.unique(torch.cat([c[:, :1], torch.zeros_like(c[:, :1]), c[:, 2:]], 1), dim=0)
    cfg = SSTConfig(d_model=16, num_heads=2, num_layers=4, ffn_channels=16, out_channels=8, projections=True)
    probe = SSTEncoder(4, cfg, 1).train()
    for shift in (False, True):
        win = window_partition(c, cfg.window, shift)[0]
        c = c[torch.bincount(win)[win] < TRAIN_CAPS[-1]]
    counts = torch.bincount(window_partition(c, cfg.window, False)[0])
    assert int(counts.max()) >= 60 and int(counts.min()) < 30  # windows in every training level
    assert probe.keep_voxels(c) is None
    nodrop = dataclasses.replace(cfg, token_caps_train=None, token_caps_test=None)
    torch.manual_seed(3)
    a = SSTEncoder(4, cfg, 1)
    b = SSTEncoder(4, nodrop, 1)
    b.load_state_dict(a.state_dict())
    feats = torch.randn(c.shape[0], 4)
    for mode in (True, False):
        a.train(mode)
        b.train(mode)
        torch.testing.assert_close(a(feats, c), b(feats, c), atol=2e-5, rtol=1e-4)


def test_fsd_drops_the_points_of_dropped_voxels() -> None:
    from _fsd_reference import _tiny, reference_batch
    from fsd.models.fsd import FSD

    cfg = _tiny("nogc")
    # 4 x 4 windows of 0.4 m pillars and caps of 4 / 8: the reference scene's dense windows drop voxels
    sst = dataclasses.replace(cfg.encoder.sst, window=(4, 4), token_caps_train=(4, 8), token_caps_test=(4, 8))
    cfg = dataclasses.replace(cfg, encoder=dataclasses.replace(cfg.encoder, sst=sst))
    model = FSD(cfg).train()
    batch = reference_batch(len(cfg.class_names))
    pts, bidx = model.prepare(batch)
    grid = model.voxelize(pts, bidx, batch.batch_size)
    torch.manual_seed(4)
    kept_pts, kept_bidx, kept_grid = model.drop_voxels(pts, bidx, grid)
    torch.manual_seed(4)
    keep = model.encoder.keep_voxels(grid.coords)
    assert keep is not None and not bool(keep.all())
    on = keep[grid.point2voxel]
    torch.testing.assert_close(kept_pts, pts[on])
    assert torch.equal(kept_grid.coords, grid.coords[keep]) and torch.equal(kept_bidx, bidx[on])
    losses = model(batch, step=0)
    assert torch.isfinite(losses["loss"])


# ------------------------------------------------------------------ FSD++ input voxel average
def test_voxel_downsample_matches_a_numpy_reference() -> None:
    gen = np.random.default_rng(3)
    rng = (-2.0, -2.0, -1.0, 2.0, 2.0, 1.0)
    n = 3000
    xyz = gen.uniform(-0.4, 0.4, size=(n, 3))  # dense enough that most 0.05 m voxels hold several points
    xyz[:10] = [1.9999, 1.9999, 0.9999]  # on the far border
    pts = np.concatenate([xyz, gen.normal(size=(n, 3))], 1).astype(np.float32)
    bidx = gen.integers(0, 2, size=n)
    got, got_b = voxel_downsample(torch.as_tensor(pts), torch.as_tensor(bidx), (0.05, 0.05, 0.05), rng)
    cells: dict = defaultdict(list)
    size = np.float32(0.05)
    for p, b in zip(pts, bidx):
        key = (int(b), *np.floor((p[:3] - np.float32(rng[:3])) / size).astype(int).tolist())
        cells[key].append(p)
    ref = np.array([np.mean(cells[k], 0) for k in sorted(cells, key=lambda k: (k[0], k[3], k[2], k[1]))])
    ref_b = np.array([k[0] for k in sorted(cells, key=lambda k: (k[0], k[3], k[2], k[1]))])
    assert got.shape == ref.shape and got.shape[0] < n
    np.testing.assert_array_equal(got_b.numpy(), ref_b)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-6)


def test_input_voxel_size_on_in_the_fsdpp_presets_only() -> None:
    from fsd.engine.config import load_run_config

    names = ("small", "waymo", "av2", "waymo_sst", "waymo_fsdpp", "av2_fsdpp")
    on = {name: load_run_config(name).model.input_voxel_size for name in names}
    fsdpp = (0.05, 0.05, 0.05)
    assert on == {**{n: None for n in names[:4]}, "waymo_fsdpp": fsdpp, "av2_fsdpp": fsdpp}


def test_fsd_averages_every_channel_before_voxelization_in_training_and_test() -> None:
    from _fsd_reference import _tiny, reference_batch
    from fsd.models.fsd import FSD

    base = _tiny("nogc")
    cfg = dataclasses.replace(base, input_voxel_size=(0.5, 0.5, 0.5))
    batch = reference_batch(len(cfg.class_names))
    plain_pts, plain_b = FSD(base).prepare(batch)
    model = FSD(cfg)
    for mode in (True, False):
        model.train(mode)
        pts, b = model.prepare(batch)
        ref, ref_b = voxel_downsample(plain_pts, plain_b, (0.5, 0.5, 0.5), cfg.point_range)
        torch.testing.assert_close(pts, ref)
        assert torch.equal(b, ref_b) and pts.shape[0] < plain_pts.shape[0]
    model.train()
    assert torch.isfinite(model(batch, step=0)["loss"])
    model.eval()
    _, inter = model.predict_with_intermediates(batch)
    assert inter.xyz.shape[0] == pts.shape[0]  # the model sees the averaged points


# ------------------------------------------------------------------ FSD_plain per encoder voxel
@pytest.mark.parametrize("centre", ["voxel", "vote"])
def test_plain_predicts_one_box_per_foreground_encoder_voxel(centre: str) -> None:
    """Paper Sec. 5.2: FSD_plain "directly predicts the box from each voxel. The voxels inside ground-truth
    boxes are assigned as positive" (``grouping.plain_centre: voxel``, the default); ``vote`` codes the box
    from the voxel's voted centre instead."""
    from _fsd_reference import _tiny, reference_batch
    from fsd.models.fsd import FSD
    from fsd.ops.points_in_boxes import points_in_boxes_mask

    cfg = _tiny("plain")
    cfg = dataclasses.replace(
        cfg,
        head=dataclasses.replace(cfg.head, score_all_classes=False, center_weight=0.5),
        grouping=dataclasses.replace(cfg.grouping, plain_centre=centre),  # type: ignore[arg-type]
    )
    assert cfg.grouping.plain_units == "encoder_voxels"
    model = FSD(cfg).eval()
    batch = reference_batch(len(cfg.class_names))
    with torch.no_grad():
        pts, bidx = model.prepare(batch)
        grid = model.voxelize(pts, bidx, batch.batch_size)
        points, _, _ = model.segment(pts, bidx, model.encode(pts, grid))
        units = model.group_units(points, grid)
        grouping = model.group(units, batch.batch_size, 0, training=False)
        preds = model.recognise(units, grouping)
    # the units are the encoder voxels: their point means and their points' mean scores / votes
    assert len(units) == grid.coords.shape[0]
    torch.testing.assert_close(units.xyz, scatter_mean(pts[:, :3], grid.groups))
    scores = torch.sigmoid(scatter_mean(points.seg_logits, grid.groups))
    votes = scatter_mean(points.votes, grid.groups)
    thr = torch.tensor(cfg.grouping.score_thresholds)
    fg = (scores > thr).nonzero()  # (voxel, class) pairs above the threshold (eval: no buffer, no top-k)
    assert fg.shape[0] > 0 and preds.num_groups == fg.shape[0] == preds.boxes.shape[0]
    got = sorted(zip(grouping.point_idx.tolist(), grouping.class_idx.tolist()))
    assert got == sorted(map(tuple, fg.tolist()))
    k = grouping.class_idx
    vote = votes[grouping.point_idx[:, None], 3 * k[:, None] + torch.arange(3)]
    voxel_mean = units.xyz[grouping.point_idx]
    torch.testing.assert_close(grouping.group_centre, voxel_mean + vote if centre == "vote" else voxel_mean)
    torch.testing.assert_close(preds.centres, grouping.group_centre)
    # positive: the group's centre (the voxel's point mean, for "voxel") inside a GT box of its class
    pos, _ = model.head.targets(preds.centres, preds.labels, preds.batch_idx, batch.gt_boxes, batch.gt_labels)
    expect = torch.zeros(preds.num_groups, dtype=torch.bool)
    for b, (boxes, lab) in enumerate(zip(batch.gt_boxes, batch.gt_labels)):
        rows = (preds.batch_idx == b).nonzero().flatten()
        inside = points_in_boxes_mask(preds.centres[rows], boxes[:, :7].to(preds.centres.dtype))
        expect[rows] = (inside & (lab[None, :] == preds.labels[rows, None])).any(dim=1)
    assert pos.dtype == torch.bool and torch.equal(pos, expect) and bool(expect.any())
    # a box code of zero offset decodes to a box centred at its group's centre
    zero = torch.zeros_like(preds.codes)
    torch.testing.assert_close(model.head.decode(zero, preds.centres)[:, :3], grouping.group_centre)
    offset = preds.boxes[:, :3] - preds.centres
    torch.testing.assert_close(model.head.decode(preds.codes, preds.centres)[:, :3] - preds.centres, offset)


def test_plain_over_pre_voxels_is_a_named_switch() -> None:
    from _fsd_reference import _tiny
    from fsd.models.fsd import FSD
    from fsd.models.group_features import PreVoxels, encoder_voxel_fields, point_groups, voted_point_groups

    cfg = _tiny("plain")
    assert FSD(cfg).group_units is encoder_voxel_fields and FSD(cfg).group_rule is point_groups
    voted = dataclasses.replace(cfg, grouping=dataclasses.replace(cfg.grouping, plain_centre="vote"))
    assert FSD(voted).group_rule is voted_point_groups
    old = dataclasses.replace(cfg, grouping=dataclasses.replace(cfg.grouping, plain_units="pre_voxels"))
    model = FSD(old)
    assert isinstance(model.group_units, PreVoxels) and model.group_rule is point_groups
    assert isinstance(FSD(_tiny("fsd")).group_units, PreVoxels)


def test_waymo_sst_encoder_is_the_release_sstv2_without_projections() -> None:
    """The release's SSTv2 (configs/fsd/fsd_waymoD1_1x_sst_encoder.py): the VFE ends at d_model = 128, the
    encoder is its 8 attention layers only, no Linear before or after them; per layer the attention's in / out
    projections (4 d^2 + 4 d), one cosine temperature per head, the FFN (2 d f + f + d) and two BatchNorms
    (4 d). A width mismatch without projections is refused before any work."""
    from fsd.engine.checkpoint import build_model
    from fsd.engine.config import load_run_config
    from fsd.models.config import EncoderConfig, VFEConfig

    cfg = load_run_config("waymo_sst", [])
    sst = cfg.model.encoder.sst
    assert not sst.projections and cfg.model.encoder.vfe.channels[-1] == sst.d_model == sst.out_channels
    model = build_model(cfg)
    enc = model.encoder
    assert isinstance(enc, SSTEncoder)
    assert isinstance(enc.proj_in, torch.nn.Identity) and isinstance(enc.proj_out, torch.nn.Identity)
    d, h, f = sst.d_model, sst.num_heads, sst.ffn_channels
    per_layer = (4 * d * d + 4 * d) + h + (2 * d * f + f + d) + 4 * d
    assert sum(p.numel() for p in enc.parameters()) == sst.num_layers * per_layer == 1_059_904
    with pytest.raises(ValueError, match=r"vfe.channels\[-1\] \(64\).*d_model \(128\)"):
        EncoderConfig(kind="sst", vfe=VFEConfig((64, 64)), sst=SSTConfig(out_channels=128))
