"""The FSD detector end to end: every variant trains a step, a tiny scene is overfit (boxes recovered), bad
input (empty sweep, no GT, everything out of range) gives zero losses and no detections, a state-dict round
trip predicts identically, and a randomly initialised model runs on the real AV2 sweep."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from _fsd_reference import pre_release_switches
from fsd.config import from_dict, to_dict
from fsd.models.config import (
    EncoderConfig,
    FSDConfig,
    GroupCorrectionConfig,
    GroupingConfig,
    HeadConfig,
    SegVoteConfig,
    SIRConfig,
    SSTConfig,
    UNetConfig,
    VFEConfig,
    small_config,
)
from fsd.models.fsd import FSD
from fsd.ops.iou3d import iou_3d
from fsd.structures import Detections, PointBatch

CHANNELS = ("x", "y", "z", "intensity")


pytestmark = pytest.mark.usefixtures("one_thread_seed0")


def tiny_config(variant: str = "fsd", kind: str = "sst") -> FSDConfig:
    """A very small model over a 40 m square for fast tests."""
    return FSDConfig(
        class_names=("Vehicle", "Pedestrian"),
        point_channels=CHANNELS,
        tanh_channels=(),
        point_range=(-20.0, -20.0, -3.0, 20.0, 20.0, 3.0),
        variant=variant,  # type: ignore[arg-type]
        encoder=EncoderConfig(
            kind=kind,  # type: ignore[arg-type]
            voxel_size=(0.4, 0.4, 6.0) if kind == "sst" else (0.4, 0.4, 0.4),
            vfe=VFEConfig((16, 16)),
            unet=UNetConfig((8, 16), (1, 1), 16),
            sst=SSTConfig(
                d_model=16, num_heads=2, num_layers=2, ffn_channels=32, window=(8, 8), out_channels=16
            ),
        ),
        seg=SegVoteConfig(hidden=(32,)),
        grouping=GroupingConfig(
            pre_voxel_size=0.2,
            score_thresholds=(0.3, 0.3),
            warmup_iters=10,
            warmup_topk=(200, 50),
            buffer_start=0.1,
            buffer_decay_iters=10,
            vote_voxel_sizes=(0.3, 0.05),
            connect_dists=(0.6, 0.1),
        ),
        sir=SIRConfig(num_blocks=2, hidden=32),
        head=HeadConfig(shared=(64,)),
        gc=GroupCorrectionConfig(
            max_points_per_roi=64,
            sir=SIRConfig(num_blocks=2, hidden=32),
            mlp=(64,),
            dropout=0.0,
            assign_iou=(0.45, 0.35),
            release_pos_iou=(0.8, 0.65),
            release_neg_iou=(0.2, 0.15),
            rois_per_sample=16,
            add_gt_rois=True,
        ),
    )


def box_surface_points(box: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """n points on the sides and top of a box (what a LiDAR sees), (n, 3)."""
    u = torch.rand(n, 3, generator=gen) - 0.5
    face = torch.randint(0, 3, (n,), generator=gen)
    u[face == 0, 0] = torch.where(u[face == 0, 0] > 0, 0.5, -0.5)
    u[face == 1, 1] = torch.where(u[face == 1, 1] > 0, 0.5, -0.5)
    u[face == 2, 2] = 0.5
    loc = u * box[3:6]
    c, s = math.cos(float(box[6])), math.sin(float(box[6]))
    x = loc[:, 0] * c - loc[:, 1] * s + box[0]
    y = loc[:, 0] * s + loc[:, 1] * c + box[1]
    return torch.stack([x, y, loc[:, 2] + box[2]], 1)


CARS = torch.tensor([[6.0, 3.0, -0.9, 4.5, 1.9, 1.6, 0.4], [-8.0, -5.0, -0.9, 4.0, 1.8, 1.5, -1.2]])


def scene(seed: int = 0, batch: int = 1) -> PointBatch:
    """Ground plane with clutter and two cars (+ a pedestrian) per sample."""
    gen = torch.Generator().manual_seed(seed)
    pts, bidx, boxes, labels = [], [], [], []
    for b in range(batch):
        bx = torch.cat([CARS, torch.tensor([[2.0, -9.0, -0.8, 0.7, 0.7, 1.8, 0.0]])])
        bx[:, :2] += b * 1.5
        obj = [box_surface_points(bx[i], 400 if i < 2 else 120, gen) for i in range(3)]
        ground = torch.cat([torch.rand(3000, 2, generator=gen) * 38 - 19, torch.full((3000, 1), -1.7)], 1)
        clutter = torch.cat(
            [torch.rand(300, 2, generator=gen) * 38 - 19, torch.rand(300, 1, generator=gen) * 2 - 1.7], 1
        )
        p = torch.cat(obj + [ground, clutter])
        pts.append(torch.cat([p, torch.rand(p.shape[0], 1, generator=gen)], 1))
        bidx.append(torch.full((p.shape[0],), b, dtype=torch.long))
        boxes.append(bx)
        labels.append(torch.tensor([0, 0, 1]))
    return PointBatch(torch.cat(pts), torch.cat(bidx), batch, CHANNELS, boxes, labels)


def check_detections(dets: list[Detections], batch_size: int, num_classes: int) -> None:
    assert len(dets) == batch_size
    for d in dets:
        assert d.boxes.shape[1] == 7 and d.boxes.dtype == torch.float32
        assert torch.isfinite(d.boxes).all() and (d.boxes[:, 3:6] > 0).all()
        assert ((d.scores >= 0) & (d.scores <= 1)).all()
        assert ((d.labels >= 0) & (d.labels < num_classes)).all()


@pytest.mark.parametrize("variant", ["plain", "agg", "nogc", "fsd"])
def test_every_variant_trains_a_step(variant: str):
    cfg = tiny_config(variant)
    model = FSD(cfg).train()
    batch = scene(batch=2)
    losses = model(batch, step=0)
    assert "loss" in losses and torch.isfinite(losses["loss"])
    expected = {"loss_seg", "loss_vote", "loss_cls", "loss_center", "loss_size", "loss_rot"}
    if variant == "fsd":
        expected |= {"loss_iou", "loss_res", "loss_corner"}
    assert set(losses) - {"loss"} == expected
    losses["loss"].backward()
    assert all(p.grad is not None for p in model.parameters())
    assert sum(float(p.grad.abs().sum()) for p in model.parameters()) > 0
    check_detections(model.predict(batch), 2, 2)  # type: ignore[arg-type]
    assert model.training  # predict restores the mode


def test_unet_variant_trains_a_step():
    pytest.importorskip("fsd.nn")
    model = FSD(tiny_config("fsd", kind="unet")).train()
    losses = model(scene(), step=0)
    losses["loss"].backward()
    assert torch.isfinite(losses["loss"]) and all(p.grad is not None for p in model.parameters())


def test_tiny_scene_overfits_loss_near_zero_and_boxes_are_recovered():
    # The small preset's GELU heads (ReLU units of the regression branches die at this learning rate, and the
    # box outputs become constants); group correction on every proposal with all its points and no jittered
    # GT RoIs, so that nothing but the model changes between steps; the pedestrian's points stay as clutter
    # (its 0.1 m connection distance splits it into fragments whose membership keeps changing). For the same
    # reason vote voxels need 6 votes (min_votes, default 2): the few car points whose votes miss the car's
    # cluster otherwise form groups of 2-5 points inside the car, positives whose membership and centre move
    # every step, and the centre / residual terms stall on them (0.2-0.3 / 0.4-1.0) in some runs and not in
    # others: whether such fragments survive 300 steps depends on the last bits of the float path, which the
    # CPU's vector width (torch's AVX2 / AVX512 kernels) changes.
    # The thresholds of this test were set with the model before issue #17's release components: their
    # switches at the values that reproduce it (the release's mean-over-elements segmentation loss alone
    # starts far lower, so "final < 0.2 x first" would mean something else).
    cfg = pre_release_switches(tiny_config("fsd"))
    cfg = dataclasses.replace(
        cfg,
        grouping=dataclasses.replace(cfg.grouping, min_votes=6),
        head=dataclasses.replace(cfg.head, activation="gelu"),
        gc=dataclasses.replace(
            cfg.gc, activation="gelu", add_gt_rois=False, max_points_per_roi=2048, rois_per_sample=128
        ),
    )
    model = FSD(cfg).train()
    batch = dataclasses.replace(scene(seed=1), gt_boxes=[CARS], gt_labels=[torch.tensor([0, 0])])
    steps = 300
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    schedule = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-2, total_steps=steps, pct_start=0.3)
    history = []
    for step in range(steps):
        losses = model(batch, step)
        opt.zero_grad()
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        schedule.step()
        history.append({k: float(v.detach()) for k, v in losses.items()})
    final = {k: float(np.mean([h[k] for h in history[-10:]])) for k in history[-1]}
    first = float(np.mean([h["loss"] for h in history[:10]]))
    assert final["loss"] < 0.2 * first, (first, final)
    # every classification and stage-1 term near zero (the IoU term is the KL divergence: 0 at a perfect fit)
    for k in ("loss_seg", "loss_vote", "loss_cls", "loss_center", "loss_size", "loss_rot", "loss_iou"):
        assert final[k] < 0.1, (k, final)
    # the residual L1 (weight 2, summed over 8 code channels, offsets in RoI diagonals) at < 0.4: a few
    # centimetres per channel on these 5 m cars
    assert final["loss_res"] < 0.4, final
    det = model.predict(batch)[0]  # type: ignore[index]
    vehicle = det.labels == 0
    best = iou_3d(det.boxes[vehicle].double(), CARS.double()).max(dim=0).values
    assert (best > 0.9).all(), best


def _zero_losses(losses: dict[str, torch.Tensor], model: FSD) -> None:
    for k, v in losses.items():
        assert torch.isfinite(v), k
    assert float(losses["loss"].detach()) >= 0
    losses["loss"].backward()  # differentiable
    assert all(p.grad is not None for p in model.parameters())


def test_empty_sweep_no_gt_and_out_of_range():
    cfg = tiny_config("fsd")
    model = FSD(cfg).train()
    empty = PointBatch(
        torch.zeros(0, 4),
        torch.zeros(0, dtype=torch.long),
        1,
        CHANNELS,
        [torch.zeros(0, 7)],
        [torch.zeros(0, dtype=torch.long)],
    )
    losses = model(empty)
    assert all(float(v.detach()) == 0.0 for v in losses.values())
    _zero_losses(losses, model)
    dets = model.predict(empty)
    assert len(dets) == 1 and len(dets[0]) == 0  # type: ignore[arg-type]
    # every point out of range
    far = scene()
    far.points[:, 0] += 500.0
    model.train()
    losses = model(far)
    assert all(float(v.detach()) == 0.0 for v in losses.values())
    assert len(model.predict(far)[0]) == 0  # type: ignore[index, arg-type]
    # no GT: losses are finite, regression terms zero
    model.train()
    nogt = scene()
    nogt.gt_boxes = [torch.zeros(0, 7)]
    nogt.gt_labels = [torch.zeros(0, dtype=torch.long)]
    losses = model(nogt, step=100)
    for k in ("loss_vote", "loss_center", "loss_size", "loss_rot", "loss_res"):
        assert float(losses[k].detach()) == 0.0, k
    _zero_losses(losses, model)
    # a channel the model needs is missing: a KeyError naming it
    bad = PointBatch(torch.zeros(3, 3), torch.zeros(3, dtype=torch.long), 1, ("x", "y", "z"))
    with pytest.raises(KeyError, match="intensity"):
        model.predict(bad)


def _briefly_trained(cfg: FSDConfig, steps: int = 3) -> tuple[FSD, PointBatch]:
    """A model after a few AdamW steps on the default scene (weights no longer at their initial values)."""
    model = FSD(cfg).train()
    batch = scene()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for step in range(steps):
        losses = model(batch, step)
        opt.zero_grad()
        losses["loss"].backward()
        opt.step()
    return model, batch


def test_state_dict_round_trip_predicts_identically():
    cfg = tiny_config("fsd")
    model, batch = _briefly_trained(cfg)
    a = model.predict(batch)[0]  # type: ignore[index]
    cfg2 = from_dict(FSDConfig, to_dict(cfg))
    assert cfg2 == cfg
    clone = FSD(cfg2)
    clone.load_state_dict(model.state_dict())
    b = clone.predict(batch)[0]  # type: ignore[index]
    torch.testing.assert_close(a.boxes, b.boxes)
    torch.testing.assert_close(a.scores, b.scores)


def test_config_defaults_are_the_authors_waymo_settings():
    cfg = FSDConfig()
    assert cfg.encoder.voxel_size == (0.25, 0.25, 0.2)
    assert cfg.encoder.unet.stage_channels == (64, 64, 64, 128, 256) and cfg.encoder.unet.out_channels == 64
    assert cfg.grouping.score_thresholds == (0.3, 0.25, 0.25)
    assert cfg.grouping.connect_dists == (0.6, 0.1, 0.4)
    assert cfg.grouping.pre_voxel_size == 0.1 and cfg.sir.num_blocks == 3
    assert cfg.head.shared == (1024, 1024) and cfg.gc.sir.num_blocks == 6
    assert small_config().encoder.kind in ("unet", "sst")
    with pytest.raises(ValueError, match="connect_dists"):
        dataclasses.replace(cfg, grouping=dataclasses.replace(cfg.grouping, connect_dists=(0.6,)))
    with pytest.raises(ValueError, match="variant"):
        dataclasses.replace(cfg, variant="dense")  # type: ignore[arg-type]


def test_random_model_on_real_av2_sweep(av2_log):
    from fsd.data.av2 import read_sweep

    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    pts = read_sweep(sweep, ("x", "y", "z", "intensity"))
    assert pts.shape[0] > 50_000
    cfg = small_config()
    model = FSD(cfg)
    batch = PointBatch(torch.from_numpy(pts), torch.zeros(pts.shape[0], dtype=torch.long), 1, CHANNELS)
    dets, inter = model.predict_with_intermediates(batch)
    check_detections(dets, 1, len(cfg.class_names))
    assert inter.seg_scores.shape == (inter.xyz.shape[0], 3)
    r = np.asarray(cfg.point_range)
    assert ((inter.xyz.numpy() >= r[:3]) & (inter.xyz.numpy() < r[3:])).all()
    assert set(inter.timings) >= {"voxelize+encoder", "seg+vote", "grouping", "sir"}


def test_small_config_equals_the_packaged_small_yaml():
    from fsd.engine.config import load_run_config

    assert load_run_config("small", []).model == small_config()


def test_group_correction_refine_rounds_and_stage1_score_weight():
    base = tiny_config("fsd")
    # keep every proposal of the barely trained model
    cfg = dataclasses.replace(
        base,
        grouping=dataclasses.replace(base.grouping, score_thresholds=(0.0, 0.0)),
        head=dataclasses.replace(base.head, score_threshold=0.0),
        # without the second NMS, which may remove a refined box that now overlaps another (tested on its own)
        gc=dataclasses.replace(base.gc, final_nms_iou=None),
    )
    model, batch = _briefly_trained(cfg)
    model.eval()

    def run(rounds: int, weight: float) -> tuple[Detections, torch.Tensor]:
        model.config = dataclasses.replace(
            cfg, gc=dataclasses.replace(cfg.gc, refine_rounds=rounds, stage1_score_weight=weight)
        )
        dets, inter = model.predict_with_intermediates(batch)
        assert inter.proposals is not None
        return dets[0], inter.proposals.scores

    one, s1 = run(1, 0.0)
    two, _ = run(2, 0.0)
    check_detections([two], 1, 2)
    assert len(one) > 0 and len(two) == len(one)  # the second round drops nothing the first kept
    assert not torch.equal(one.boxes, two.boxes)  # it moved the boxes
    # a second round for class 1 only leaves the class-0 boxes of one round untouched
    model.config = dataclasses.replace(
        cfg, gc=dataclasses.replace(cfg.gc, refine_rounds=2, refine_classes=(1,), stage1_score_weight=0.0)
    )
    only1 = model.predict(batch)[0]  # type: ignore[index]
    torch.testing.assert_close(only1.boxes[only1.labels == 0], one.boxes[one.labels == 0])
    torch.testing.assert_close(only1.boxes[only1.labels == 1], two.boxes[two.labels == 1])
    # weight 1: the reported scores are the stage-1 scores of the RoIs
    stage1, _ = run(1, 1.0)
    assert len(stage1) == len(one)
    assert (stage1.scores[:, None] - s1[None, :]).abs().min(dim=1).values.max() < 1e-6
    # with a correction that changes nothing, a second round reproduces the first exactly
    model.gc.decode = lambda codes, rois: rois  # type: ignore[method-assign, union-attr]
    a, _ = run(1, 0.0)
    b, _ = run(2, 0.0)
    torch.testing.assert_close(a.boxes, b.boxes)
    torch.testing.assert_close(a.scores, b.scores)
    with pytest.raises(ValueError, match="refine_rounds"):
        dataclasses.replace(cfg, gc=dataclasses.replace(cfg.gc, refine_rounds=0))
    with pytest.raises(ValueError, match="refine_classes"):
        dataclasses.replace(cfg, gc=dataclasses.replace(cfg.gc, refine_classes=(2,)))
