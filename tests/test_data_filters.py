"""The release's data filters (data.drop_nlz_points, drop_empty_boxes, skip_empty_samples) against the
hand-made frames' expected contents."""

from __future__ import annotations

import numpy as np
import pytest

from fsd.data.dataset import ClassMap, DetectionDataset, drop_empty_boxes, drop_nlz_points
from fsd.engine.config import load_run_config, stored_run_config
from fsd.engine.data import eval_dataset, train_dataset
from fsd.structures import Boxes3D, Frame, Sequence

CHANNELS = ("x", "y", "z", "intensity", "nlz")
RANGE = (-50.0, -50.0, -5.0, 50.0, 50.0, 5.0)


def _frame(t: int, nlz: list[float], boxes: list[tuple[float, int]]) -> Frame:
    """Points along x (one per nlz flag, x = 1, 2, ...); boxes (x centre, num_interior_pts) of 4 x 2 x 2 m."""
    n = len(nlz)
    pts = np.zeros((n, 5), np.float32)
    pts[:, 0] = np.arange(1, n + 1)
    pts[:, 4] = nlz
    b = np.array([[x, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0] for x, _ in boxes]).reshape(-1, 7)
    return Frame(
        points=pts,
        timestamp_ns=t,
        channels=CHANNELS,
        boxes=Boxes3D(b),
        class_names=np.array(["Vehicle"] * len(boxes)).reshape(-1),
        num_interior_pts=np.array([k for _, k in boxes], np.int64).reshape(-1),
        log_id="log",
    )


def _sequence(frames: list[Frame]) -> Sequence:
    by_t = {f.timestamp_ns: f for f in frames}
    ts = np.array(sorted(by_t), np.int64)
    return Sequence("log", ts, np.repeat(np.eye(4)[None], len(ts), 0), by_t.__getitem__)


def test_nlz_points_and_empty_boxes_are_dropped() -> None:
    f = _frame(0, [0, 1, 0, 1, 1], [(1.0, 3), (20.0, 0), (30.0, -1)])
    kept = drop_nlz_points(f)
    np.testing.assert_array_equal(kept.points[:, 0], [1.0, 3.0])
    assert drop_nlz_points(f.select_points(np.zeros(5, bool))).num_points == 0
    plain = Frame(points=f.points[:, :3], timestamp_ns=0)
    assert drop_nlz_points(plain) is plain  # no flag, nothing to drop
    boxes = drop_empty_boxes(f)
    np.testing.assert_array_equal(boxes.boxes.tensor[:, 0], [1.0, 30.0])  # 0 points dropped, unknown kept
    np.testing.assert_array_equal(boxes.num_interior_pts, [3, -1])


def test_presets_filter_train_and_eval_samples_and_the_small_preset_does_not() -> None:
    seq = _sequence([_frame(0, [0, 1, 0, 1], [(1.0, 2), (20.0, 0)])])
    waymo = load_run_config(
        "waymo",
        [
            "data.copy_paste.enabled=false",
            "data.augment.flip_x=0",
            "data.augment.flip_y=0",
            "data.augment.rotation=[0,0]",
            "data.augment.scaling=[1,1]",
            "data.augment.translation_std=[0,0,0]",
        ],
    )
    sample = train_dataset(waymo, [seq])[0]
    np.testing.assert_allclose(sample.points[:, 0], [1.0, 3.0])
    np.testing.assert_allclose(sample.boxes.tensor[:, 0], [1.0])
    evaluated = eval_dataset(waymo, [seq])[0]
    np.testing.assert_allclose(evaluated.points[:, 0], [1.0, 3.0])
    assert len(evaluated.boxes) == 2  # evaluation keeps every GT box (the metrics' own point rules apply)
    small = load_run_config("small", ["data.copy_paste.enabled=false"])
    assert eval_dataset(small, [seq])[0].num_points == 4
    # a config stored before the filters existed trains as it did
    old = stored_run_config({"data": {"root": ""}})
    assert not (old.data.drop_nlz_points or old.data.drop_empty_boxes or old.data.skip_empty_samples)


def test_samples_without_gt_are_redrawn_deterministically_and_all_empty_is_refused() -> None:
    frames = [_frame(t, [0, 0], [] if t != 2 else [(1.0, 2)]) for t in range(4)]
    cmap = ClassMap(("Vehicle", "Pedestrian", "Cyclist"))
    ds = DetectionDataset([_sequence(frames)], cmap, RANGE, skip_empty_samples=True)
    got = [ds[i].timestamp_ns for i in range(4)]
    assert got == [2, 2, 2, 2]  # the only sample with a box stands in for the others
    keep = DetectionDataset([_sequence(frames)], cmap, RANGE)
    assert [keep[i].timestamp_ns for i in range(4)] == [0, 1, 2, 3]
    empty = DetectionDataset([_sequence(frames[:2])], cmap, RANGE, skip_empty_samples=True)
    with pytest.raises(ValueError, match="data.skip_empty_samples: sample 0 and 100 samples"):
        empty[0]
