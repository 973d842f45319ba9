"""FSD++ temporal logic: residual points on the real AV2 pair, skeleton sampling, the online stream."""

from __future__ import annotations

import numpy as np
import pyarrow.feather as feather
import pytest
import torch

from fsd.structures import Detections, Frame, PointBatch, make_se3
from fsd.structures.se3 import inverse_se3
from fsd.temporal import (
    SkeletonConfig,
    Stream,
    StreamConfig,
    residual_mask,
    sample_skeleton_points,
    to_current_frame,
)
from fsd.temporal.super_sparse import TimedPoints, build_super_sparse_input, concat_frames


def _av2_pose(log, ts):
    from fsd.structures.se3 import quat_to_rotation

    t = feather.read_table(log / "city_SE3_egovehicle.feather").to_pandas()
    row = t[t.timestamp_ns == ts].iloc[0]
    R = quat_to_rotation(np.array([[row.qw, row.qx, row.qy, row.qz]]))[0]
    return make_se3(R, np.array([row.tx_m, row.ty_m, row.tz_m]))


def _set_difference_reference(cur, bases, cell, lo):
    """Slow reference: a current point is residual when its cell key is in no base frame (np.isin on keys)."""

    inv = (1.0 / np.asarray(cell, dtype=np.float64)).astype(np.float32)

    def keys(p):
        # As fsd.ops.rpp.cell_keys: float32 (p - lo) times the inverse cell size, then floor.
        q = np.floor((p - lo) * inv).astype(np.int64)
        return q[:, 0] * 10_000_000_000 + q[:, 1] * 100_000 + q[:, 2]

    base_keys = np.concatenate([keys(b) for b in bases])
    return ~np.isin(keys(cur), base_keys)


def test_residual_points_on_real_av2_pair(av2_log):
    sweeps = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))
    t0, t1 = (int(p.stem) for p in sweeps)
    p0 = feather.read_table(sweeps[0]).to_pandas()[["x", "y", "z"]].to_numpy(np.float32, copy=True)
    p1 = feather.read_table(sweeps[1]).to_pandas()[["x", "y", "z"]].to_numpy(np.float32, copy=True)
    flow = feather.read_table(av2_log / "flow_labels.feather").to_pandas()
    dynamic = flow["dynamic"].to_numpy()
    # The flow labels belong to t0: t0 is the current frame, t1 (moved into t0's frame) the base frame.
    base = to_current_frame(torch.from_numpy(p1), _av2_pose(av2_log, t1), _av2_pose(av2_log, t0))
    cell = (0.25, 0.25, 0.4)
    keep = residual_mask(torch.from_numpy(p0), [base], cell).numpy()
    assert 0 < keep.sum() < len(keep)
    dyn_rate, static_rate = keep[dynamic].mean(), keep[~dynamic].mean()
    print(f"residual rate: dynamic {dyn_rate:.3f}, static {static_rate:.3f}, overall {keep.mean():.3f}")
    assert static_rate < 0.25  # most static points are removed
    assert dyn_rate > 3 * static_rate  # moving points are kept at a far higher rate
    # Exactly the set-difference on quantized keys (same cell origin as residual_mask's default range: the
    # current sweep's bounding box padded by one cell).
    lo = p0.min(0) - np.array(cell, dtype=np.float32)
    ref = _set_difference_reference(p0, [base.numpy()], np.array(cell, dtype=np.float32), lo)
    assert (
        ref != keep
    ).mean() < 1e-4  # float32 rounding of the cell origin may move a handful of boundary points
    # The dense occupancy array and the hash table of fsd.ops.rpp give the same mask.
    hashed = residual_mask(torch.from_numpy(p0), [base], cell, method="hash").numpy()
    assert np.array_equal(hashed, keep)


def test_skeleton_sampling_modes():
    g = torch.Generator().manual_seed(0)
    inside = torch.rand(1000, 3, generator=g) * torch.tensor([4.0, 2.0, 1.5]) - torch.tensor([2.0, 1.0, 0.75])
    outside = torch.rand(500, 3, generator=g) * 10 + 20
    pts = torch.cat([inside, outside])
    pts = torch.cat([pts, torch.rand(len(pts), 1, generator=g)], 1)
    boxes = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0.0]])
    rnd = sample_skeleton_points(pts, boxes, SkeletonConfig("random", 128), g)
    assert rnd.shape == (128, 4) and (rnd[:, :3].abs() < 3.5).all()
    fps = sample_skeleton_points(pts, boxes, SkeletonConfig("fps", 64))
    assert fps.shape == (64, 4)
    # FPS spreads out: its minimum pairwise distance beats that of a random subset of the same size.
    rnd64 = sample_skeleton_points(pts, boxes, SkeletonConfig("random", 64), g)
    assert torch.pdist(fps[:, :3]).min() > torch.pdist(rnd64[:, :3]).min()
    vox = sample_skeleton_points(pts, boxes, SkeletonConfig("voxel", voxel_size=(1.0, 1.0, 1.0)))
    assert 10 <= len(vox) <= 7 * 5 * 4
    everything = sample_skeleton_points(pts, boxes, SkeletonConfig("none"))
    assert len(everything) >= 1000
    assert len(sample_skeleton_points(pts, boxes[:0], SkeletonConfig())) == 0


def test_super_sparse_input_time_channel_and_padding():
    cur = TimedPoints(torch.rand(100, 4), np.eye(4), 1_000_000_000)
    past = TimedPoints(torch.rand(10, 4), make_se3(np.eye(3), np.array([1.0, 0, 0])), 900_000_000)
    inp = build_super_sparse_input(cur, [cur], [past], [past], (0.25, 0.25, 0.4), min_points=50)
    # Every current point's cell is occupied by itself as base frame: no residual; padding tops up to 50.
    assert inp.num_residual == 0 and inp.num_past_residual == 10 and inp.num_skeleton == 10
    assert inp.points.shape == (50, 5)
    assert torch.allclose(inp.points[:20, 4], torch.tensor(-0.1))
    assert torch.allclose(inp.points[:10, 0], past.points[:, 0] + 1.0)
    cat = concat_frames(cur, [past])
    assert cat.shape == (110, 5)


class _OracleDetector:
    """Returns the box of the moving object given to it (stands in for FSD in stream-logic tests)."""

    def __init__(self, channels):
        self.channels = channels
        self.box = torch.zeros(1, 7)
        self.seen_channels = []

    def predict(self, batch: PointBatch):
        self.seen_channels.append(batch.channels)
        assert batch.points.shape[1] == len(batch.channels)
        return [Detections(self.box.clone(), torch.ones(1), torch.zeros(1, dtype=torch.long), ("Vehicle",))]


def _toy_log(num_frames, seed=0, log_id="log"):
    """A cheap moving-ego log: a static point world plus one car driving beside the ego."""
    rng = np.random.default_rng(seed)
    world = rng.uniform([-50, -30, 0], [num_frames + 50, 30, 3], (num_frames * 40 + 4000, 3))
    frames, boxes = [], []
    for t in range(num_frames):
        pose = make_se3(np.eye(3), np.array([t * 1.0, 0, 0]))
        car = np.array([t * 1.5 + 10, 4.0, 0.75])
        car_pts = car + rng.uniform([-2, -1, -0.75], [2, 1, 0.75], (300, 3))
        city = np.concatenate([world, car_pts])
        ego = city - pose[:3, 3]
        near = np.linalg.norm(ego[:, :2], axis=1) < 50
        ego = ego[near]
        pts = np.concatenate([ego, rng.random((len(ego), 1))], 1).astype(np.float32)
        frames.append(
            Frame(
                pts,
                timestamp_ns=t * 100_000_000,
                city_T_ego=pose,
                channels=("x", "y", "z", "intensity"),
                log_id=log_id,
            )
        )
        box = inverse_se3(pose) @ np.append(car, 1.0)
        boxes.append(torch.tensor([[box[0], box[1], box[2], 4, 2, 1.5, 0]], dtype=torch.float32))
    return frames, boxes


def test_stream_memory_bounded_and_gap_resets():
    frames, boxes = _toy_log(1000)
    det = _OracleDetector(("x", "y", "z", "intensity", "time"))
    seed = _OracleDetector(("x", "y", "z", "intensity"))
    stream = Stream(det, seed, StreamConfig(base_frames=5, skeleton_frames=6, max_age=2))
    cached = []
    for i, (f, b) in enumerate(zip(frames, boxes)):
        det.box = seed.box = b
        out = stream.step(f)
        cached.append(stream.cached_points)
        assert out.is_seed == (i == 0)
        if i > 5:
            assert out.num_input_points < 0.5 * out.num_raw_points
            assert 0 < out.residual_ratio < 0.5
    # Bounded: the queues never hold more than B raw + N skeleton + (M-1) residual sweeps.
    assert max(cached) < (5 + 6 + 1) * max(f.num_points for f in frames)
    assert max(cached[500:]) <= 1.2 * max(cached[20:500])
    assert det.seen_channels[-1] == ("x", "y", "z", "intensity", "time")
    # A timestamp gap resets: the next step is a seed step.
    late = frames[10]
    gap_frame = Frame(
        late.points,
        timestamp_ns=frames[-1].timestamp_ns + 5_000_000_000,
        city_T_ego=late.city_T_ego,
        channels=late.channels,
        log_id="log",
    )
    out = stream.step(gap_frame)
    assert out.was_reset and out.is_seed
    # A new log id resets too.
    out = stream.step(
        Frame(
            late.points,
            timestamp_ns=gap_frame.timestamp_ns + 100_000_000,
            city_T_ego=late.city_T_ego,
            channels=late.channels,
            log_id="other",
        )
    )
    assert out.was_reset and out.is_seed


def test_stream_keyframes_and_seed_perturbation():
    frames, boxes = _toy_log(12)
    det = _OracleDetector(None)
    seed = _OracleDetector(None)
    stream = Stream(det, seed, StreamConfig(keyframe_interval=4, seed_drop_fraction=1.0))
    seeds = []
    for f, b in zip(frames, boxes):
        det.box = seed.box = b
        out = stream.step(f)
        seeds.append(out.is_seed)
        if out.is_seed:
            assert len(out.detections) == 0  # every seed box dropped
    assert seeds == [i % 4 == 0 for i in range(12)]


@pytest.mark.parametrize("bad", ["channel"])
def test_stream_rejects_missing_channel(bad):
    f = Frame(np.zeros((5, 3), np.float32), timestamp_ns=0)
    stream = Stream(_OracleDetector(None), _OracleDetector(None))
    with pytest.raises(KeyError, match="intensity"):
        stream.step(f)


def test_skeleton_crop_matches_dense_reference_and_first_box_caps():
    from fsd.ops.points_in_boxes import points_in_boxes_first

    g = torch.Generator().manual_seed(1)
    pts = torch.cat(
        [torch.rand(20000, 3, generator=g) * torch.tensor([120.0, 120.0, 4.0]) - 60, torch.rand(20000, 1)], 1
    )
    k = 40
    boxes = torch.cat(
        [
            torch.rand(k, 2, generator=g) * 100 - 50,
            torch.zeros(k, 1),
            torch.rand(k, 3, generator=g) * torch.tensor([10.0, 3.0, 2.0]) + 0.5,
            torch.rand(k, 1, generator=g) * 6.3,
        ],
        1,
    )
    boxes[1] = boxes[0]  # a duplicate: its points belong to box 0 only
    cfg = SkeletonConfig("none", enlarge=0.5)
    enlarged = boxes.clone()
    enlarged[:, 3:6] += 1.0  # 0.5 m on every side
    ref_first = points_in_boxes_first(pts[:, :3], enlarged)
    everything = sample_skeleton_points(pts, boxes, cfg)
    assert torch.equal(everything, pts[ref_first >= 0])  # the BEV pre-filter loses no point
    rnd = sample_skeleton_points(pts, boxes, SkeletonConfig("random", 16, enlarge=0.5), g)
    per_box = torch.bincount(points_in_boxes_first(rnd[:, :3], enlarged), minlength=k)
    full = torch.bincount(ref_first[ref_first >= 0], minlength=k)
    assert torch.equal(per_box, torch.clamp(full, max=16))
    assert per_box[1] == 0 and full[1] == 0


def test_select_seed_boxes_threshold_and_nms():
    from fsd.temporal.skeleton import select_seed_boxes

    boxes = torch.tensor(
        [
            [0.0, 0, 0, 4, 2, 1.5, 0],
            [0.2, 0, 0, 4, 2, 1.5, 0],  # overlaps the first (same class): suppressed
            [0.2, 0, 0, 4, 2, 1.5, 0],  # same place, another class: kept
            [10.0, 0, 0, 4, 2, 1.5, 0],
            [20.0, 0, 0, 4, 2, 1.5, 0],  # below the score threshold
        ]
    )
    scores = torch.tensor([0.9, 0.8, 0.7, 0.5, 0.05])
    labels = torch.tensor([0, 0, 1, 0, 0])
    out = select_seed_boxes(boxes, scores, labels, 0.1, 0.25)
    assert torch.equal(out, boxes[[0, 2, 3]])
    assert torch.equal(select_seed_boxes(boxes, scores, labels, 0.1, None), boxes[:4])
    assert select_seed_boxes(boxes[:0], scores[:0], labels[:0], 0.1, 0.25).shape == (0, 7)
