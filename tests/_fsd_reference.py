"""Reference cases pinning FSD's behaviour: for each case, two training steps' losses, the parameters after
them, and the detections (and stage-1 proposals) of ``predict`` on a small deterministic synthetic batch.

``tests/data/fsd_reference.npz`` holds what this module computed at commit cf14860, before the model was
split into stages (through that commit's ``predict(batch, return_intermediate=True)``).
``python tests/_fsd_reference.py`` rewrites it: only after a change that is meant to alter the model's
numbers, and say so in the commit. ``tests/test_models_stages.py`` recomputes every case and compares. The
cases are defined here, not imported from other tests, so that an edit elsewhere cannot move them.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import torch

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
    waymo_config,
)
from fsd.models.fsd import FSD
from fsd.structures import PointBatch

FIXTURE = Path(__file__).parent / "data" / "fsd_reference.npz"
CHANNELS = ("x", "y", "z", "intensity", "elongation")


def _tiny(variant: str) -> FSDConfig:
    """A 40 m square, an SST encoder of 2 layers; low thresholds so that an untrained model proposes boxes."""
    return FSDConfig(
        class_names=("Vehicle", "Pedestrian"),
        point_channels=CHANNELS[:4],
        tanh_channels=(),
        point_range=(-20.0, -20.0, -3.0, 20.0, 20.0, 3.0),
        variant=variant,  # type: ignore[arg-type]
        encoder=EncoderConfig(
            kind="sst",
            voxel_size=(0.4, 0.4, 6.0),
            vfe=VFEConfig((16, 16)),
            sst=SSTConfig(
                d_model=16, num_heads=2, num_layers=2, ffn_channels=32, window=(8, 8), out_channels=16
            ),
        ),
        seg=SegVoteConfig(hidden=(32,)),
        grouping=GroupingConfig(
            pre_voxel_size=0.2,
            score_thresholds=(0.05, 0.05),
            warmup_iters=1,
            warmup_topk=(200, 50),
            buffer_start=0.02,
            buffer_decay_iters=10,
            vote_voxel_sizes=(0.3, 0.05),
            connect_dists=(0.6, 0.1),
        ),
        sir=SIRConfig(num_blocks=2, hidden=32),
        head=HeadConfig(shared=(64,), score_threshold=0.0, max_proposals=15, pre_nms_top_k=200),
        gc=GroupCorrectionConfig(
            max_points_per_roi=32,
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


def _small() -> FSDConfig:
    """The small preset (two refinement rounds, stage-1 score mix, flip-aware yaw, direction logit, a 0.7 NMS
    and the second NMS), thresholds lowered so that the untrained model proposes boxes."""
    cfg = pre_release_switches(small_config(point_range=(-20.0, -20.0, -3.0, 20.0, 20.0, 3.0)))
    return dataclasses.replace(
        cfg,
        grouping=dataclasses.replace(cfg.grouping, score_thresholds=(0.05, 0.05, 0.05), warmup_iters=1),
        head=dataclasses.replace(cfg.head, score_threshold=0.0, max_proposals=15),
        gc=dataclasses.replace(cfg.gc, final_nms_iou=0.25, rois_per_sample=32),
    )


def _waymo_like() -> FSDConfig:
    """The Waymo preset's structure (sparse U-Net, elongation and tanh channels, 0.1 m pre-voxels, ReLU heads,
    the paper's IoU label, dropout) at a fraction of its widths over a 40 m square."""
    cfg = waymo_config()
    return dataclasses.replace(
        cfg,
        point_range=(-20.0, -20.0, -2.0, 20.0, 20.0, 4.0),
        encoder=dataclasses.replace(
            cfg.encoder,
            voxel_size=(0.4, 0.4, 0.4),
            vfe=VFEConfig((16, 16)),
            unet=UNetConfig((8, 16, 16), (1, 2, 2), 16),
        ),
        seg=dataclasses.replace(cfg.seg, hidden=(32,)),
        grouping=dataclasses.replace(cfg.grouping, score_thresholds=(0.05, 0.05, 0.05)),
        sir=dataclasses.replace(cfg.sir, hidden=32),
        head=dataclasses.replace(cfg.head, shared=(64, 64), score_threshold=0.0, max_proposals=15),
        gc=dataclasses.replace(
            cfg.gc,
            sir=dataclasses.replace(cfg.gc.sir, num_blocks=2, hidden=32),
            mlp=(64,),
            rois_per_sample=32,
        ),
    )


# The switches of issue #17's release components, by config section; the small preset keeps the values that
# reproduce the model of cf14860 for every one of them.
RELEASE_SWITCHES = {
    "vfe": ("norm_momentum",),
    "unet": ("input_conv", "lateral", "no_z_pad_stages", "grid_z", "norm_momentum"),
    "sst": ("attention", "norm", "position", "token_caps_train", "token_caps_test", "projections"),
    "seg": ("seg_norm", "output_init", "norm_eps", "handoff"),
    "sir": ("refeed_raw", "concat_rel", "rel_mlp_norm", "linear_bias"),
    "head": (
        "class_hidden",
        "score_all_classes",
        "cls_norm",
        "assign_rule",
        "max_proposals_per",
        "output_init",
        "norm_eps",
    ),
    "gc": (
        "train_score_threshold",
        "train_max_proposals",
        "train_max_proposals_per",
        "drop_empty_rois",
        "residual_code",
        "raw_channels",
        "final_nms_iou",
        "final_nms_rank",
        "final_score_threshold",
        "output_init",
        "soft_label",
        "corner_loss",
        "bottom_frame",
        "point_copies",
    ),
}


def pre_release_switches(cfg: FSDConfig) -> FSDConfig:
    """``cfg`` with every switch of issue #17's release components (:data:`RELEASE_SWITCHES`) at the small
    preset's value, which reproduces the model of cf14860: the reference numbers were computed before those
    components existed, and with these values the current code must compute them exactly."""
    small = small_config()

    def copy(target: object, source: object, names: tuple[str, ...]) -> object:
        return dataclasses.replace(target, **{n: getattr(source, n) for n in names})  # type: ignore[type-var]

    sw = RELEASE_SWITCHES
    enc = cfg.encoder
    encoder = dataclasses.replace(
        enc,
        vfe=copy(enc.vfe, small.encoder.vfe, sw["vfe"]),
        unet=copy(enc.unet, small.encoder.unet, sw["unet"]),
        sst=copy(enc.sst, small.encoder.sst, sw["sst"]),
    )
    gc = copy(cfg.gc, small.gc, sw["gc"])
    # cf14860's model had no second NMS; the small preset has had the release's since issue #21.
    gc = dataclasses.replace(gc, final_nms_iou=None)  # type: ignore[type-var]
    gc = dataclasses.replace(gc, sir=copy(cfg.gc.sir, small.gc.sir, sw["sir"]))  # type: ignore[arg-type]
    return dataclasses.replace(
        cfg,
        encoder=encoder,
        # FSD_plain over pre-voxels (the small preset builds no plain model, so it is named here)
        grouping=dataclasses.replace(
            cfg.grouping, plain_units="pre_voxels", warmup_scope=small.grouping.warmup_scope
        ),
        seg=copy(cfg.seg, small.seg, sw["seg"]),
        sir=copy(cfg.sir, small.sir, sw["sir"]),
        head=copy(cfg.head, small.head, sw["head"]),
        gc=gc,
    )


def cases() -> dict[str, FSDConfig]:
    out = {f"tiny_{v}": pre_release_switches(_tiny(v)) for v in ("plain", "agg", "nogc", "fsd")}
    out["small"] = _small()
    out["waymo_like"] = pre_release_switches(_waymo_like())
    return out


def _box_points(box: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    u = torch.rand(n, 3, generator=gen) - 0.5
    face = torch.randint(0, 3, (n,), generator=gen)
    for axis in range(2):
        sel = face == axis
        u[sel, axis] = torch.where(u[sel, axis] > 0, 0.5, -0.5)
    u[face == 2, 2] = 0.5
    loc = u * box[3:6]
    c, s = math.cos(float(box[6])), math.sin(float(box[6]))
    x = loc[:, 0] * c - loc[:, 1] * s + box[0]
    y = loc[:, 0] * s + loc[:, 1] * c + box[1]
    return torch.stack([x, y, loc[:, 2] + box[2]], 1)


def reference_batch(num_classes: int) -> PointBatch:
    """Two samples: ground, clutter, two cars and a pedestrian (a cyclist where there are three classes)."""
    gen = torch.Generator().manual_seed(7)
    pts, bidx, boxes, labels = [], [], [], []
    for b in range(2):
        bx = torch.tensor(
            [
                [6.0, 3.0, -0.9, 4.5, 1.9, 1.6, 0.4],
                [-8.0, -5.0, -0.9, 4.0, 1.8, 1.5, -1.2],
                [2.0, -9.0, -0.8, 0.7, 0.7, 1.8, 0.0],
                [-3.0, 8.0, -0.9, 1.8, 0.6, 1.7, 2.0],
            ]
        )[: 3 if num_classes == 2 else 4]
        bx[:, :2] += b * 1.5
        lab = torch.tensor([0, 0, 1, 2])[: bx.shape[0]]
        obj = [_box_points(bx[i], 300 if i < 2 else 80, gen) for i in range(bx.shape[0])]
        ground = torch.cat([torch.rand(1500, 2, generator=gen) * 38 - 19, torch.full((1500, 1), -1.7)], 1)
        clutter = torch.cat(
            [torch.rand(200, 2, generator=gen) * 38 - 19, torch.rand(200, 1, generator=gen) - 1.7], 1
        )
        p = torch.cat([*obj, ground, clutter])
        pts.append(torch.cat([p, torch.rand(p.shape[0], 2, generator=gen)], 1))
        bidx.append(torch.full((p.shape[0],), b, dtype=torch.long))
        boxes.append(bx)
        labels.append(lab)
    return PointBatch(torch.cat(pts), torch.cat(bidx), 2, CHANNELS, boxes, labels)


def run_case(cfg: FSDConfig) -> dict[str, np.ndarray]:
    """Seed 0, build, two AdamW steps (step 0: top-k warm-up; a step past the warm-up and buffer decay:
    thresholds), then ``predict`` with intermediates. One torch thread, so that reductions are ordered.

    Returns ``losses`` (L,) float64 in ``loss_keys`` order (the two steps' dicts, key-sorted), ``params`` (1,)
    the sum of |parameter| after the steps, ``detections`` (D, 10) float32 [sample, label, score, box (7)]
    and ``proposals`` (R, 8) float32 [score, box (7)] (stage-1 boxes after NMS).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        model = FSD(cfg).train()
        batch = reference_batch(len(cfg.class_names))
        opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
        keys, values = [], []
        late = cfg.grouping.warmup_iters + cfg.grouping.buffer_decay_iters + 1
        for i, step in enumerate((0, late)):
            losses = model(batch, step)
            opt.zero_grad()
            losses["loss"].backward()
            opt.step()
            for k in sorted(losses):
                keys.append(f"step{i}.{k}")
                values.append(float(losses[k].detach()))
        with torch.no_grad():
            params = float(sum(p.detach().double().abs().sum() for p in model.parameters()))
        dets, inter = model.predict_with_intermediates(batch)
        assert inter.proposals is not None
        p_boxes, p_scores = inter.proposals.boxes, inter.proposals.scores
        rows = [
            torch.cat(
                [torch.full((len(d), 1), float(b)), d.labels[:, None].float(), d.scores[:, None], d.boxes], 1
            )
            for b, d in enumerate(dets)
        ]
        return {
            "loss_keys": np.array(keys),
            "losses": np.array(values, dtype=np.float64),
            "params": np.array([params]),
            "detections": torch.cat(rows).numpy(),
            "proposals": torch.cat([p_scores[:, None], p_boxes], 1).float().numpy(),
        }
    finally:
        torch.set_num_threads(threads)


def main() -> None:
    FIXTURE.parent.mkdir(exist_ok=True)
    arrays = {f"{name}/{k}": v for name, cfg in cases().items() for k, v in run_case(cfg).items()}
    tmp = FIXTURE.with_name(FIXTURE.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(FIXTURE)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)", file=sys.stderr)


if __name__ == "__main__":
    main()
