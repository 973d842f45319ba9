"""Dense BEV baselines: shapes, gradients, heatmap targets against a numpy reference, decode round trip,
overfitting a tiny batch, and one training step through the engine."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from _engine_helpers import make_dataset, make_sequences
from fsd.engine.config import RunConfig, TrainConfig, load_run_config
from fsd.engine.distributed import DistInfo
from fsd.engine.train import train
from fsd.models.build import build_model
from fsd.models.dense import DenseConfig, small_dense_config
from fsd.models.dense.model import DenseDetector
from fsd.models.dense.targets import center_targets, decode_boxes, gaussian_radius, topk_peaks
from fsd.structures.batch import PointBatch

CH = ("x", "y", "z", "intensity")
RANGE = (-12.8, -12.8, -3.0, 12.8, 12.8, 3.0)


def _tiny(variant: str = "centerpoint") -> DenseConfig:
    cfg = small_dense_config(variant, point_range=RANGE)  # type: ignore[arg-type]
    return dataclasses.replace(cfg, head=dataclasses.replace(cfg.head, score_threshold=0.05))


def _box_points(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    """Points on the surface-ish volume of a box (uniform inside, then rotated)."""
    local = rng.uniform(-0.5, 0.5, (n, 3)) * box[3:6]
    c, s = math.cos(box[6]), math.sin(box[6])
    xy = local[:, :2] @ np.array([[c, s], [-s, c]])
    return np.concatenate([xy + box[:2], local[:, 2:3] + box[2]], axis=1)


def _scene(seed: int = 0, batch_size: int = 2) -> PointBatch:
    rng = np.random.default_rng(seed)
    pts, bidx, boxes, labels = [], [], [], []
    for b in range(batch_size):
        bx = np.array(
            [
                [4.0 + b, 3.0, -0.8, 4.5, 1.9, 1.6, 0.4],
                [-6.0, -5.0 + b, -0.8, 0.8, 0.7, 1.7, 0.0],
                [3.0, -7.0, -0.5, 10.0, 2.6, 3.2, -1.2],
            ]
        )
        lab = np.array([0, 1, 0])
        xyz = np.concatenate(
            [_box_points(rng, bo, 150) for bo in bx]
            + [rng.uniform([-12, -12, -2.9], [12, 12, -2.5], (300, 3))]
        )
        p = np.concatenate([xyz, rng.uniform(0, 1, (len(xyz), 1))], axis=1)
        pts.append(torch.tensor(p, dtype=torch.float32))
        bidx.append(torch.full((len(p),), b, dtype=torch.long))
        boxes.append(torch.tensor(bx, dtype=torch.float32))
        labels.append(torch.tensor(lab))
    return PointBatch(torch.cat(pts), torch.cat(bidx), batch_size, CH, boxes, labels)


# ----------------------------------------------------------------------------- numpy references
def _np_radius(h: float, w: float, o: float) -> float:
    r1 = ((h + w) + math.sqrt((h + w) ** 2 - 4 * w * h * (1 - o) / (1 + o))) / 2
    r2 = (2 * (h + w) + math.sqrt(4 * (h + w) ** 2 - 16 * (1 - o) * w * h)) / 2
    a3, b3, c3 = 4 * o, -2 * o * (h + w), (o - 1) * w * h
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def _np_heatmap(
    boxes: np.ndarray,
    labels: np.ndarray,
    k: int,
    shape: tuple[int, int],
    origin: tuple[float, float],
    cell: tuple[float, float],
    o: float,
    rmin: int,
) -> np.ndarray:
    heat = np.zeros((k, *shape))
    for box, lab in zip(boxes, labels):
        cx, cy = (box[0] - origin[0]) / cell[0], (box[1] - origin[1]) / cell[1]
        ix, iy = int(math.floor(cx)), int(math.floor(cy))
        if lab < 0 or not (0 <= ix < shape[1] and 0 <= iy < shape[0]):
            continue
        r = max(int(math.floor(_np_radius(box[3] / cell[0], box[4] / cell[1], o))), rmin)
        sigma = (2 * r + 1) / 6
        for y in range(shape[0]):
            for x in range(shape[1]):
                if abs(y - iy) <= r and abs(x - ix) <= r:
                    g = math.exp(-((y - iy) ** 2 + (x - ix) ** 2) / (2 * sigma**2))
                    heat[lab, y, x] = max(heat[lab, y, x], g)
    return heat


def test_gaussian_radius_matches_reference() -> None:
    h = torch.tensor([1.0, 3.7, 10.0, 0.5])
    w = torch.tensor([1.0, 1.6, 2.2, 0.5])
    got = gaussian_radius(h, w, 0.1)
    want = [_np_radius(float(a), float(b), 0.1) for a, b in zip(h, w)]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5)


def test_heatmap_targets_match_numpy_reference() -> None:
    boxes = torch.tensor(
        [
            [1.3, 2.2, 0.0, 4.5, 1.9, 1.6, 0.3],
            [-3.0, -4.1, 0.0, 0.8, 0.8, 1.7, 0.0],
            [1.9, 2.4, 0.1, 4.0, 1.8, 1.5, 0.0],
            [30.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0],
            [0.0, 0.0, 0.0, 12.0, 2.5, 3.0, 1.0],
        ]
    )
    labels = torch.tensor([0, 1, 0, 0, -1])
    shape, origin, cell = (20, 24), (-12.0, -10.0), (1.0, 1.0)
    t = center_targets([boxes], [labels], 2, shape, origin, cell, 0.1, 2)
    ref = _np_heatmap(boxes.numpy(), labels.numpy(), 2, shape, origin, cell, 0.1, 2)
    np.testing.assert_allclose(t.heatmap[0].numpy(), ref, atol=1e-6)
    # Out-of-map (x = 30) and ignored (-1) boxes have no targets; the others one centre cell each, peak 1.
    assert t.batch.tolist() == [0, 0, 0]
    assert (t.heatmap[0, t.label, t.iy, t.ix] == 1).all()
    np.testing.assert_allclose(t.reg[0, :2].numpy(), [0.3, 0.2], atol=1e-5)  # sub-cell offset
    np.testing.assert_allclose(t.reg[0, 3:6].exp().numpy(), [4.5, 1.9, 1.6], rtol=1e-5)


def test_encode_decode_round_trip() -> None:
    model = DenseDetector(_tiny())
    batch = _scene()
    h = w = 22  # the tiny config's BEV map: ceil(ceil(85 / 2) / 2)
    t = model.targets(batch, (h, w))
    # Perfect maps: logits that give the target heatmap, regression written at the centre cells.
    hm = t.heatmap.clamp(1e-6, 1 - 1e-6)
    reg = torch.zeros(batch.batch_size, 8, h, w)
    reg[t.batch, :, t.iy, t.ix] = t.reg
    dets = model.decode(hm, reg, batch.batch_size)
    for b, d in enumerate(dets):
        gt, lab = batch.gt_boxes[b], batch.gt_labels[b]
        assert len(d) == len(gt)
        order = torch.argsort(d.boxes[:, 0])
        g_order = torch.argsort(gt[:, 0])
        torch.testing.assert_close(d.boxes[order], gt[g_order], atol=1e-4, rtol=1e-4)
        assert d.labels[order].tolist() == lab[g_order].tolist()
        torch.testing.assert_close(d.scores, torch.ones_like(d.scores), atol=1e-5, rtol=0)


def test_decode_boxes_inverts_targets_yaw_wraps() -> None:
    box = torch.tensor([[0.35, -0.8, 0.2, 3.0, 1.0, 1.2, 3.0]])
    t = center_targets([box], [torch.tensor([0])], 1, (4, 4), (-2.0, -2.0), (1.0, 1.0), 0.1, 1)
    out = decode_boxes(t.reg, t.iy, t.ix, (-2.0, -2.0), (1.0, 1.0))
    torch.testing.assert_close(out, box, atol=1e-5, rtol=1e-5)


def test_topk_peaks_suppresses_non_maxima() -> None:
    hm = torch.zeros(1, 2, 5, 5)
    hm[0, 0, 2, 2], hm[0, 0, 2, 3], hm[0, 1, 0, 4] = 0.9, 0.8, 0.7
    scores, b, lab, iy, ix = topk_peaks(hm, 3)
    assert scores.tolist()[:2] == pytest.approx([0.9, 0.7])
    assert (lab[:2].tolist(), iy[:2].tolist(), ix[:2].tolist()) == ([0, 1], [2, 0], [2, 4])
    assert float(scores[2]) == 0.0  # the 0.8 neighbour of the 0.9 peak is not a peak


@pytest.mark.parametrize("variant", ["centerpoint", "sst_center"])
def test_shapes_losses_and_gradients(variant: str) -> None:
    torch.manual_seed(0)
    cfg = _tiny(variant)
    model = DenseDetector(cfg)
    batch = _scene()
    hm, reg = model.forward_maps(batch)
    stride = 4 if variant == "centerpoint" else 1
    cells = math.ceil(85 / stride) if variant == "centerpoint" else 85
    assert hm.shape == (2, 3, cells, cells) and reg.shape == (2, 8, cells, cells)
    model.train()
    losses = model(batch)
    assert set(losses) == {"loss", "loss_heatmap", "loss_offset", "loss_z", "loss_size", "loss_rot"}
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    missing = [n for n, g in grads.items() if g is None]
    assert not missing, missing
    assert all(torch.isfinite(g).all() for g in grads.values() if g is not None)
    assert sum(float(g.abs().sum()) for n, g in grads.items() if n.startswith("vfe") and g is not None) > 0
    dets = model.predict(batch)
    assert len(dets) == 2 and all(d.boxes.shape[1] == 7 for d in dets)
    assert all(len(d) <= cfg.head.max_per_sample for d in dets)


def test_empty_inputs_give_empty_outputs() -> None:
    model = DenseDetector(_tiny())
    empty = PointBatch(
        torch.zeros(0, 4),
        torch.zeros(0, dtype=torch.long),
        2,
        CH,
        [torch.zeros(0, 7)] * 2,
        [torch.zeros(0, dtype=torch.long)] * 2,
    )
    model.train()
    losses = model(empty)
    assert float(losses["loss"].detach()) == 0.0
    losses["loss"].backward()
    dets = model.predict(empty)
    assert len(dets) == 2 and all(len(d) == 0 and d.boxes.shape == (0, 7) for d in dets)


def test_tiny_batch_overfits() -> None:
    torch.manual_seed(0)
    model = DenseDetector(_tiny())
    batch = _scene(batch_size=1)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    model.train()
    first = None
    for _ in range(30):
        loss = model(batch)["loss"]
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.train()  # batch statistics: the overfit check measures what was fitted
    with torch.no_grad():
        hm, reg = model.forward_maps(batch)
    dets = model.decode(torch.sigmoid(hm), reg, 1)[0]
    assert float(loss.detach()) < 0.25 * first
    from fsd.ops.iou3d import bev_iou

    iou = bev_iou(batch.gt_boxes[0], dets.boxes[:10])
    assert (iou.max(dim=1).values > 0.5).all(), iou.max(dim=1).values


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="bev_stride"):
        small_dense_config("centerpoint", bev_stride=3)
    with pytest.raises(ValueError, match="sst_center"):
        small_dense_config("sst_center", bev_stride=2)
    with pytest.raises(ValueError, match="variant"):
        small_dense_config("dense")  # type: ignore[arg-type]
    cfg = load_run_config(
        "dense_small", ["dense.variant=sst_center", "dense.voxel_size=[0.3,0.3,6.0]", "dense.bev_stride=1"]
    )
    with pytest.raises(ValueError, match="dense.variant"):
        build_model(cfg)
    bad = dataclasses.replace(
        load_run_config("dense_small"),
        model=dataclasses.replace(
            RunConfig().model,
            class_names=("Car",),
            grouping=dataclasses.replace(
                RunConfig().model.grouping,
                score_thresholds=(0.3,),
                warmup_topk=(1,),
                vote_voxel_sizes=(0.3,),
                connect_dists=(0.6,),
            ),
            gc=dataclasses.replace(
                RunConfig().model.gc, assign_iou=(0.5,), release_pos_iou=(0.8,), release_neg_iou=(0.2,)
            ),
        ),
    )
    with pytest.raises(ValueError, match="class_names"):
        build_model(bad)


def test_packaged_dense_configs_build() -> None:
    assert isinstance(build_model(load_run_config("dense_small")), DenseDetector)
    assert load_run_config("centerpoint_waymo").dense.bev_stride == 8


def test_one_engine_train_step(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = load_run_config("dense_small")
    cfg = dataclasses.replace(
        cfg,
        train=TrainConfig(max_steps=2, batch_size=2, log_every=1, device="cpu", amp=False),
        dense=dataclasses.replace(cfg.dense, point_range=(-25.6, -25.6, -3.0, 25.6, 25.6, 3.0)),
    )
    model = build_model(cfg)
    res = train(
        cfg,
        model,
        make_dataset(make_sequences(1, 4), augment=False),
        tmp_path,
        info=DistInfo(),
        progress_stream=None,
    )
    assert res.step == 2 and res.checkpoint is not None and res.checkpoint.exists()
    assert all(math.isfinite(h["loss"]) for h in res.history)
    from fsd.engine.checkpoint import model_from_checkpoint

    loaded, loaded_cfg = model_from_checkpoint(res.checkpoint)
    assert isinstance(loaded, DenseDetector) and loaded_cfg.architecture == "centerpoint"
