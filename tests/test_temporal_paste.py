"""Copy-paste into multi-sweep inputs places an object as the real input builders place a static object."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fsd.data.copy_paste import GTDatabase
from fsd.data.dataset import ClassMap
from fsd.data.transforms import points_in_boxes
from fsd.structures import Boxes3D, Frame, Sequence
from fsd.structures.se3 import inverse_se3
from fsd.temporal.paste import MultiSweepPaste
from fsd.temporal.stream import StreamConfig
from fsd.temporal.training import OfflinePredictions, concat_sequence, temporal_training_frame

CHANNELS = ("x", "y", "z", "intensity")
BOX_WORLD = np.array([12.0, 4.0, 0.0, 4.0, 2.0, 1.6, 0.3])
NUM_SWEEPS = 14  # the current sweep is the last: every base frame of every past residual exists


def _pose(k: int) -> np.ndarray:
    yaw = 0.02 * k
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    pose[:3, 3] = [1.0 * k, 0.3 * k, 0.0]
    return pose


def _to_ego(world: np.ndarray, k: int) -> np.ndarray:
    ego_T_city = inverse_se3(_pose(k))
    return world @ ego_T_city[:3, :3].T + ego_T_city[:3, 3]


def _box_in(k: int) -> np.ndarray:
    box = BOX_WORLD.copy()
    box[:3] = _to_ego(BOX_WORLD[None, :3], k)[0]
    box[6] = BOX_WORLD[6] - 0.02 * k
    return box


def _log(first_seen: int) -> tuple[Sequence, np.ndarray, OfflinePredictions]:
    """A static object (200 points fixed in the city) present from sweep ``first_seen`` on, static ground
    clutter far from it, the ego moving; offline predictions hold the object's box wherever it is present."""
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.45, 0.45, size=(200, 3)) * BOX_WORLD[3:6]
    c, s = math.cos(BOX_WORLD[6]), math.sin(BOX_WORLD[6])
    obj = np.stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c, local[:, 2]], 1)
    obj += BOX_WORLD[:3]
    ground = rng.uniform([-30, -30, -1.5], [60, 30, -1.4], size=(3000, 3))
    ground = ground[np.hypot(ground[:, 0] - 12, ground[:, 1] - 4) > 6]
    ts = np.arange(NUM_SWEEPS, dtype=np.int64) * 100_000_000
    poses = np.stack([_pose(k) for k in range(NUM_SWEEPS)])

    def load(t: int) -> Frame:
        k = int(t // 100_000_000)
        world = np.concatenate([ground, obj]) if k >= first_seen else ground
        xyz = _to_ego(world, k)
        pts = np.concatenate([xyz, np.full((len(xyz), 1), 0.5)], 1).astype(np.float32)
        return Frame(points=pts, timestamp_ns=t, city_T_ego=poses[k], channels=CHANNELS, log_id="log")

    preds = {
        ("log", int(ts[k])): (
            torch.from_numpy(_box_in(k)[None].astype(np.float32)),
            torch.tensor([0.9]),
            torch.tensor([0]),
        )
        for k in range(first_seen, NUM_SWEEPS)
    }
    points_in_object_frame = _to_ego(obj, NUM_SWEEPS - 1)
    return Sequence("log", ts, poses, load), points_in_object_frame, OfflinePredictions(preds)


def _counts_per_time(points: np.ndarray, box: np.ndarray) -> dict[float, int]:
    """Points inside ``box`` (enlarged 0.5 m) per time offset (s), rounded to ms."""
    big = box.copy()
    big[3:6] += 1.0
    inside = points[points_in_boxes(points[:, :3], big[None])[:, 0]]
    times, counts = np.unique(np.round(inside[:, -1], 3), return_counts=True)
    return {round(float(t), 3): int(n) for t, n in zip(times, counts)}


def _close(real: dict[float, int], pasted: dict[float, int]) -> bool:
    """Same time offsets and counts (a point on a quantization cell border may survive RPP in the real
    input)."""
    real = {t: n for t, n in real.items() if n > 2}
    return real.keys() == pasted.keys() and all(abs(real[t] - pasted[t]) <= 2 for t in real)


PAST = -0.1 * np.arange(1, 7, dtype=np.float32)


@pytest.mark.parametrize("max_age", [2, 3])
@pytest.mark.parametrize("h", range(7))
def test_fsdpp_paste_matches_the_input_builder(h: int, max_age: int) -> None:
    seq, obj, preds = _log(first_seen=NUM_SWEEPS - 1 - h)
    stream = StreamConfig(point_channels=CHANNELS, max_age=max_age, min_points=0)
    real = temporal_training_frame(seq, NUM_SWEEPS - 1, preds, stream, torch.Generator().manual_seed(0))
    box = _box_in(NUM_SWEEPS - 1)
    pts = np.concatenate([obj, np.full((len(obj), 1), 0.5)], 1).astype(np.float32)
    paste = MultiSweepPaste("fsdpp", stream, 6, CHANNELS)
    pasted = paste.placed(pts, box, PAST, h, np.random.default_rng(1))
    expected = _counts_per_time(pasted, box)
    found = _counts_per_time(real.points, box)
    assert _close(found, expected), (found, expected)
    # h = 0: all its points now (residual); h >= 1: none now, 128 skeleton points per earlier sweep.
    assert expected.get(0.0, 0) == (200 if h == 0 else 0)
    assert all(expected[round(-0.1 * k, 3)] >= 128 for k in range(1, h + 1))


@pytest.mark.parametrize("h", range(6))
def test_concat_paste_matches_the_concatenation(h: int) -> None:
    seq, obj, _ = _log(first_seen=NUM_SWEEPS - 1 - h)
    real = concat_sequence(seq, 6, CHANNELS)[NUM_SWEEPS - 1]
    box = _box_in(NUM_SWEEPS - 1)
    pts = np.concatenate([obj, np.full((len(obj), 1), 0.5)], 1).astype(np.float32)
    paste = MultiSweepPaste("concat", StreamConfig(point_channels=CHANNELS), 6, CHANNELS)
    pasted = _counts_per_time(paste.placed(pts, box, PAST[:5], h, np.random.default_rng(1)), box)
    assert _counts_per_time(real.points, box) == pasted == {round(-0.1 * k, 3): 200 for k in range(h + 1)}


def test_paste_into_a_multi_sweep_frame_uses_its_time_offsets() -> None:
    """GTDatabase.paste with MultiSweepPaste: history bounded by the sample's past sweeps, times copied from
    its time channel, interior counts equal to the points in the pasted boxes."""
    rng = np.random.default_rng(3)
    cmap = ClassMap(("Vehicle", "Pedestrian", "Cyclist"))
    box = np.array([[5.0, 5.0, 0.0, 4.0, 2.0, 1.6, 0.0]])
    obj = rng.uniform(-0.45, 0.45, size=(60, 3)) * box[0, 3:6] + box[0, :3]
    src = Frame(
        points=np.concatenate([obj, np.ones((60, 1))], 1).astype(np.float32),
        timestamp_ns=0,
        channels=CHANNELS,
        boxes=Boxes3D(box),
        class_names=np.array(["REGULAR_VEHICLE"]),
    )
    db = GTDatabase.build([src], cmap.model_class)
    times = np.array([0.0, -0.1, -0.2], dtype=np.float32)  # two previous sweeps
    bg = rng.uniform([-30, -30, -2], [-10, -10, 0], size=(300, 3))
    target = Frame(
        points=np.concatenate([bg, np.ones((300, 1)), np.repeat(times, 100)[:, None]], 1).astype(np.float32),
        timestamp_ns=0,
        channels=(*CHANNELS, "time"),
    )
    for kind in ("fsdpp", "concat"):
        paste = MultiSweepPaste(kind, StreamConfig(point_channels=CHANNELS), 6, db.channels)  # type: ignore[arg-type]
        seen: set[float] = set()
        for seed in range(20):
            out = db.paste(target, {"Vehicle": 1}, np.random.default_rng(seed), paste)
            assert out.channels == target.channels and len(out.boxes) == 1
            new = out.points[target.num_points :]
            # The very float32 values of the frame's own time channel.
            assert set(np.unique(new[:, -1]).tolist()) <= set(times.tolist())
            seen |= set(np.unique(new[:, -1]).tolist())
            np.testing.assert_array_equal(
                out.num_interior_pts, points_in_boxes(out.xyz, out.boxes.tensor).sum(0)
            )
        assert seen == set(times.tolist())
    with pytest.raises(ValueError, match="time"):
        MultiSweepPaste("concat", StreamConfig(), 6, db.channels)(src, db.samples["Vehicle"], rng)
