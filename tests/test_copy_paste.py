"""Copy-paste: BEV collision checks against shapely, min-points filter, pasted sweeps stay consistent."""

from __future__ import annotations

import math

import numpy as np
import shapely.geometry as sg

from fsd.data.copy_paste import CopyPasteConfig, GTDatabase, bev_overlaps
from fsd.data.dataset import ClassMap, DetectionDataset, collate
from fsd.data.transforms import AugmentConfig, points_in_boxes
from fsd.structures import Boxes3D, Frame, Sequence


def _random_boxes(rng: np.random.Generator, n: int, spread: float = 10.0) -> np.ndarray:
    b = np.zeros((n, 7))
    b[:, :2] = rng.uniform(-spread, spread, size=(n, 2))
    b[:, 3:6] = rng.uniform([1, 0.5, 1], [6, 3, 2], size=(n, 3))
    b[:, 6] = rng.uniform(-math.pi, math.pi, size=n)
    return b


def test_bev_overlaps_matches_shapely() -> None:
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 40), _random_boxes(rng, 30)
    got = bev_overlaps(a, b)
    pa = [sg.Polygon(c) for c in Boxes3D(a).bev_corners()]
    pb = [sg.Polygon(c) for c in Boxes3D(b).bev_corners()]
    ref = np.array([[p.intersection(q).area > 1e-6 for q in pb] for p in pa])
    np.testing.assert_array_equal(got, ref)
    assert ref.any() and not ref.all()
    # Boxes that only touch along an edge do not collide; a box overlaps itself.
    touch = np.array([[0, 0, 0, 2, 2, 1, 0], [2, 0, 0, 2, 2, 1, 0]], dtype=float)
    assert not bev_overlaps(touch[:1], touch[1:])[0, 0]
    assert bev_overlaps(touch, touch).diagonal().all()
    assert bev_overlaps(a, np.zeros((0, 7))).shape == (40, 0)


def _scene(rng: np.random.Generator, log: str, t: int, n_obj: int = 6) -> Frame:
    """Objects on a grid (no overlaps) with points inside; the last one holds only 1 point."""
    boxes = np.zeros((n_obj, 7))
    boxes[:, 0] = np.arange(n_obj) * 8.0 - 20 + rng.uniform(-1, 1, n_obj)
    boxes[:, 1] = rng.uniform(-20, 20, n_obj)
    boxes[:, 3:6] = [4.0, 2.0, 1.6]
    boxes[:, 6] = rng.uniform(-math.pi, math.pi, n_obj)
    pts = []
    for j, b in enumerate(boxes):
        n = 1 if j == n_obj - 1 else 40
        local = rng.uniform(-0.45, 0.45, size=(n, 3)) * b[3:6]
        c, s = math.cos(b[6]), math.sin(b[6])
        pts.append(
            np.stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c, local[:, 2]], 1)
            + b[:3]
        )
    pts.append(rng.uniform([-40, -40, 1.5], [40, 40, 3], size=(1500, 3)))  # above the boxes
    pts.append(rng.uniform([-40, -40, -0.5], [40, 40, 0.5], size=(300, 3)))  # clutter at box height
    xyz = np.concatenate(pts).astype(np.float32)
    names = np.array(["REGULAR_VEHICLE"] * (n_obj - 1) + ["PEDESTRIAN"])
    return Frame(points=xyz, timestamp_ns=t, boxes=Boxes3D(boxes), class_names=names, log_id=log)


def test_database_min_points_and_paste_without_collisions() -> None:
    rng = np.random.default_rng(1)
    cmap = ClassMap(("Vehicle", "Pedestrian", "Cyclist"))
    frames = [_scene(rng, "a", t) for t in range(5)]
    db = GTDatabase.build(frames, cmap.model_class, min_points=5)
    # The 1-point pedestrian of every frame is below min_points.
    assert db.counts() == {"Vehicle": 25}
    assert all(len(s.points) >= 5 for s in db.samples["Vehicle"])

    target = _scene(np.random.default_rng(99), "b", 0)
    for seed in range(10):
        out = db.paste(target, {"Vehicle": 8, "Pedestrian": 2}, np.random.default_rng(seed))
        n_new = len(out.boxes) - len(target.boxes)
        assert 0 <= n_new <= 8
        new = out.boxes.tensor[len(target.boxes) :]
        # No pasted box overlaps an existing GT box or another pasted box (shapely reference).
        polys_new = [sg.Polygon(c) for c in Boxes3D(new).bev_corners()]
        polys_old = [sg.Polygon(c) for c in target.boxes.bev_corners()]
        for i, p in enumerate(polys_new):
            assert all(p.intersection(q).area < 1e-6 for q in polys_old)
            assert all(p.intersection(q).area < 1e-6 for k, q in enumerate(polys_new) if k != i)
        # Every pasted object carries >= 5 points, and the points in a pasted box are exactly its sample's.
        inside = points_in_boxes(out.xyz, new)
        assert (inside.sum(0) >= 5).all()
        np.testing.assert_array_equal(out.num_interior_pts[len(target.boxes) :], inside.sum(0))
        assert len(out.class_names) == len(out.boxes) == len(out.track_ids)
        # Original GT boxes keep their points (no scene point inside a kept box was removed).
        np.testing.assert_array_equal(
            points_in_boxes(out.xyz, target.boxes.tensor).sum(0),
            points_in_boxes(target.xyz, target.boxes.tensor).sum(0),
        )


def test_dataset_switches_copy_paste_off_in_last_epoch_and_collates() -> None:
    rng = np.random.default_rng(2)
    frames = [_scene(rng, "a", t) for t in range(4)]
    seq = Sequence("a", np.arange(4), np.tile(np.eye(4), (4, 1, 1)), lambda t: frames[int(t)])
    cmap = ClassMap(("Vehicle", "Pedestrian", "Cyclist"))
    db = GTDatabase.build(frames, cmap.model_class)
    ds = DetectionDataset(
        [seq],
        cmap,
        (-50, -50, -3, 50, 50, 3),
        None,
        db,
        CopyPasteConfig(sample_counts={"Vehicle": 6}, count_rule="add"),
        seed=3,
    )
    ds.set_epoch(0)
    pasted = sum(len(ds[i].boxes) - 6 for i in range(len(ds)))  # 5 vehicles + 1 pedestrian per sweep
    assert pasted > 0
    ds.set_epoch(5, paste=False)
    assert [len(ds[i].boxes) for i in range(len(ds))] == [6] * 4
    # Repeatable: the same epoch and index give the same sample.
    ds.set_epoch(1)
    np.testing.assert_array_equal(ds[2].points, ds[2].points)
    batch = collate([ds[0], ds[1]], cmap, ("x", "y", "z"))
    assert batch.batch_size == 2 and batch.points.shape[1] == 3
    assert batch.batch_idx.tolist().count(0) == ds[0].num_points
    assert batch.gt_labels[0].tolist().count(1) == 1  # one Pedestrian per sample


def test_dataset_switches_the_global_augmentation_off_and_keeps_the_point_dropout() -> None:
    """``set_epoch(transform=False)``: the release's last epoch (no RandomFlip3D, no GlobalRotScaleTrans);
    the sample is the raw sweep less the dropped points, its boxes untouched."""
    rng = np.random.default_rng(4)
    frames = [_scene(rng, "a", t) for t in range(3)]
    seq = Sequence("a", np.arange(3), np.tile(np.eye(4), (3, 1, 1)), lambda t: frames[int(t)])
    cmap = ClassMap(("Vehicle", "Pedestrian", "Cyclist"))
    aug = AugmentConfig(flip_x=1.0, rotation=(0.3, 0.3), scaling=(1.1, 1.1), point_dropout=0.2)
    ds = DetectionDataset([seq], cmap, (-50, -50, -3, 50, 50, 3), aug, seed=1)
    for i, raw in enumerate(frames):
        ds.set_epoch(2)
        moved = ds[i]
        assert not np.allclose(moved.boxes.tensor[:, :2], raw.boxes.tensor[:, :2])
        ds.set_epoch(2, transform=False)
        plain = ds[i]
        np.testing.assert_array_equal(plain.boxes.tensor, raw.boxes.tensor)
        # every point kept is a raw point, unmoved, and about 20 % are dropped
        kept = {tuple(p) for p in raw.points.tolist()}
        assert all(tuple(p) in kept for p in plain.points.tolist())
        assert 0.6 * raw.num_points < plain.num_points < 0.95 * raw.num_points


def test_copy_paste_draws_the_counts_less_the_sweeps_own_objects() -> None:
    """The release's rule (mmdet3d DataBaseSampler.sample_all): per class, sample_counts minus the sweep's
    GT of that class, none once it holds that many; "add" draws the counts whatever the sweep holds."""
    fill = CopyPasteConfig(sample_counts={"Vehicle": 5, "Pedestrian": 5, "Cyclist": 3})
    assert fill.draw_counts({"Vehicle": 2, "Cyclist": 4}) == {"Vehicle": 3, "Pedestrian": 5, "Cyclist": 0}
    add = CopyPasteConfig(sample_counts={"Vehicle": 5}, count_rule="add")
    assert add.draw_counts({"Vehicle": 9}) == {"Vehicle": 5}
    # through the dataset: sweeps of 5 vehicles get no vehicle pasted under "fill" when the count is 5
    rng = np.random.default_rng(5)
    frames = [_scene(rng, "a", t) for t in range(4)]
    seq = Sequence("a", np.arange(4), np.tile(np.eye(4), (4, 1, 1)), lambda t: frames[int(t)])
    cmap = ClassMap(("Vehicle", "Pedestrian", "Cyclist"))
    db = GTDatabase.build(frames, cmap.model_class)
    for rule, expect_paste in (("fill", False), ("add", True)):
        cp = CopyPasteConfig(sample_counts={"Vehicle": 5}, count_rule=rule)  # type: ignore[arg-type]
        ds = DetectionDataset([seq], cmap, (-50, -50, -3, 50, 50, 3), None, db, cp, seed=3)
        ds.set_epoch(0)
        pasted = sum(len(ds[i].boxes) - len(frames[i].boxes) for i in range(len(ds)))
        assert (pasted > 0) == expect_paste, rule
