"""FSD++ end to end: training reads offline predictions, FSD_Nf concat trains, `fsd stream` runs."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from _synthetic_data import write_tiny_dataset
from fsd.cli import main
from fsd.data.loading import open_dataset
from fsd.structures.se3 import yaw_to_quat
from fsd.temporal.stream import StreamConfig
from fsd.temporal.training import OfflinePredictions, temporal_training_frame


@pytest.fixture(scope="module")
def tiny_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Seed 4: the one 4-sweep log must hold an object that copy-paste can move without overlapping itself
    # (seed 3's world stopped doing so when the synthetic world's draws changed).
    root = tmp_path_factory.mktemp("synthetic_temporal")
    return write_tiny_dataset(root, {"train": (4, 4), "val": (4, 9)}, vehicles=8, pedestrians=3)


def _offline_predictions_from_gt(root: Path, out: Path) -> Path:
    """A stand-in for `fsd predict` of a trained FSD: the GT boxes, jittered, as AV2 predictions."""
    rng = np.random.default_rng(0)
    rows: dict[str, list] = {
        k: []
        for k in (
            "log_id",
            "timestamp_ns",
            "category",
            "tx_m",
            "ty_m",
            "tz_m",
            "length_m",
            "width_m",
            "height_m",
            "qw",
            "qx",
            "qy",
            "qz",
            "score",
        )
    }
    for seq in open_dataset(root / "train"):
        for frame in seq:
            b = frame.boxes.tensor
            q = yaw_to_quat(b[:, 6])
            for i in range(len(b)):
                for k, v in zip(("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m"), b[i, :6]):
                    rows[k].append(float(v) + rng.normal(0, 0.05))
                for k, v in zip(("qw", "qx", "qy", "qz"), q[i]):
                    rows[k].append(float(v))
                rows["log_id"].append(seq.log_id)
                rows["timestamp_ns"].append(frame.timestamp_ns)
                rows["category"].append(str(frame.class_names[i]))
                rows["score"].append(0.9)
    feather.write_feather(pa.table(rows), str(out))
    return out


def test_training_frame_from_offline_predictions(tiny_logs: Path, tmp_path: Path) -> None:
    preds = OfflinePredictions.read(_offline_predictions_from_gt(tiny_logs, tmp_path / "p.feather"))
    seq = open_dataset(tiny_logs / "train")[0]
    cfg = StreamConfig(base_frames=2, skeleton_frames=2, max_age=2)
    frame = temporal_training_frame(seq, 3, preds, cfg)
    raw = seq[3]
    assert frame.channels == ("x", "y", "z", "intensity", "time")
    # Residual + skeleton points of 2 previous sweeps: fewer than concatenating those 3 sweeps (this tiny
    # 16-beam world has ~30 % residual points; the default 64-beam sensor ~9 % at s = 0.25 m).
    assert 0 < frame.num_points < 0.6 * 3 * raw.num_points
    times = {round(float(t), 3) for t in np.unique(frame.points[:, 4])}
    assert times <= {0.0, -0.1, -0.2} and 0.0 in times
    assert len(frame.boxes) == len(raw.boxes)  # labels are those of the current sweep
    first = temporal_training_frame(seq, 0, preds, cfg)  # start of a log: previous sweeps padded with itself
    assert first.num_points > 0


def _train(args: list[str]) -> None:
    assert main(["train", "small", *args, "--set", "train.max_steps=2", "--set", "train.log_every=1"]) == 0


def test_fsdpp_and_concat_train_and_stream(tiny_logs: Path, tmp_path: Path) -> None:
    preds = _offline_predictions_from_gt(tiny_logs, tmp_path / "offline.feather")
    temporal = [
        "--set",
        "model.point_channels=[x, y, z, intensity, time]",
        "--set",
        "temporal.stream.base_frames=2",
        "--set",
        "temporal.stream.skeleton_frames=2",
    ]
    _train(["--data", str(tiny_logs), "--out", str(tmp_path / "fsd")])
    _train(
        [
            "--data",
            str(tiny_logs),
            "--out",
            str(tmp_path / "fsdpp"),
            *temporal,
            "--set",
            "temporal.input=fsdpp",
            "--set",
            f"temporal.offline_predictions={preds}",
        ]
    )
    _train(
        [
            "--data",
            str(tiny_logs),
            "--out",
            str(tmp_path / "concat"),
            *temporal,
            "--set",
            "temporal.input=concat",
            "--set",
            "temporal.concat_frames=3",
        ]
    )
    out = tmp_path / "stream" / "pred.feather"
    rc = main(
        [
            "stream",
            "small",
            "--ckpt",
            str(tmp_path / "fsdpp" / "last.pt"),
            str(tiny_logs / "val"),
            "--seed-ckpt",
            str(tmp_path / "fsd" / "last.pt"),
            "--out",
            str(out),
            *temporal,
        ]
    )
    assert rc == 0 and out.exists()
    stats = [json.loads(line) for line in out.with_suffix(".stats.jsonl").read_text().splitlines()]
    assert len(stats) == 4 and stats[0]["seed"] and not any(s["seed"] for s in stats[1:])
    # RPP removed part of each later sweep (this 16-beam toy world keeps ~50 %; real 64-beam data far less).
    assert all(0 < s["residual_ratio"] < 0.9 for s in stats[1:])


def test_init_from_single_frame_reproduces_fsd_at_time_zero(tiny_logs: Path) -> None:
    """An FSD++ initialised from a single-frame FSD gives that FSD's output when every time offset is 0, and
    every one of its tensors comes from the FSD (none left at its fresh initialisation)."""
    import torch

    from fsd.engine.config import load_run_config
    from fsd.models.build import build_model
    from fsd.structures import PointBatch
    from fsd.temporal.training import init_from_single_frame

    torch.manual_seed(0)
    single, multi = ("x", "y", "z", "intensity"), ("x", "y", "z", "intensity", "time")
    fsd = build_model(load_run_config("small", []))
    fsdpp = build_model(load_run_config("small", ["model.point_channels=[x, y, z, intensity, time]"]))
    # Non-trivial BatchNorm statistics, so that eval mode uses copied running stats.
    for m in fsd.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            assert m.running_mean is not None
            m.running_mean.normal_(0.0, 0.1)
    assert init_from_single_frame(fsdpp, fsd.state_dict(), single, multi) == []
    # Untrained: let every group through so that group correction runs on many boxes.
    for m in (fsd, fsdpp):
        cfg = m.config
        m.config = replace(
            cfg,
            grouping=replace(cfg.grouping, score_thresholds=(0.0, 0.0, 0.0)),
            head=replace(cfg.head, score_threshold=0.0),
        )
    pts = torch.from_numpy(np.ascontiguousarray(open_dataset(tiny_logs / "val")[0][0].points[:, :4]))
    zeros = torch.zeros(len(pts), dtype=torch.long)
    # One thread: FSD's CPU inference at two threads is not repeatable to the last bit (reduction order), and
    # the untrained net magnifies that to ~1e-3; the equality tested here is the weights', not the threads'.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        d4 = fsd.predict(PointBatch(pts, zeros, 1, single))[0]
        d5 = fsdpp.predict(PointBatch(torch.cat([pts, torch.zeros(len(pts), 1)], 1), zeros, 1, multi))[0]
        # At initialisation the time channel has no effect at all (its input columns are zero); training
        # learns those columns (their gradient is the time offset times the upstream gradient).
        late = torch.cat([pts, torch.full((len(pts), 1), -0.1)], 1)
        d6 = fsdpp.predict(PointBatch(late, zeros, 1, multi))[0]
    finally:
        torch.set_num_threads(threads)
    assert len(d4) > 10 and len(d4) == len(d5)
    torch.testing.assert_close(d5.boxes, d4.boxes)
    torch.testing.assert_close(d5.scores, d4.scores)
    assert len(d6) == len(d4) and torch.equal(d6.scores, d4.scores)
    with pytest.raises(ValueError, match="single-frame channels"):
        init_from_single_frame(fsdpp, fsd.state_dict(), ("x", "y", "z", "intensity"), ("x", "y", "time", "z"))


def test_train_seed_insertion_adds_false_seeds(tiny_logs: Path, tmp_path: Path) -> None:
    import torch

    from fsd.temporal.training import _with_false_seeds

    seeds = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3], [10.0, -3.0, 0.0, 0.8, 0.8, 1.8, 0.0]])
    out = _with_false_seeds(seeds, 1.5, torch.Generator().manual_seed(0))
    assert out.shape == (5, 7) and torch.equal(out[:2], seeds)
    # Each false seed is a copy of a seed moved 5-30 m in BEV, its size, height and yaw unchanged.
    d = torch.cdist(out[2:, :2], seeds[:, :2])
    src = torch.tensor([int(torch.nonzero((out[i, 2:] == seeds[:, 2:]).all(1))[0]) for i in range(2, 5)])
    moved = d[torch.arange(3), src]
    assert bool(((moved >= 5 - 1e-4) & (moved <= 30 + 1e-4)).all())
    # A training sample gets more skeleton points with false seeds than without (same generator seed).
    preds = OfflinePredictions.read(_offline_predictions_from_gt(tiny_logs, tmp_path / "p.feather"))
    seq = open_dataset(tiny_logs / "train")[0]
    cfg = StreamConfig(base_frames=2, skeleton_frames=2, max_age=1)
    plain = temporal_training_frame(seq, 3, preds, cfg, torch.Generator().manual_seed(1))
    noisy = temporal_training_frame(
        seq, 3, preds, replace(cfg, train_seed_insert_fraction=1.0), torch.Generator().manual_seed(1)
    )
    assert noisy.num_points > plain.num_points
    with pytest.raises(ValueError, match="train_seed_insert_fraction"):
        StreamConfig(train_seed_insert_fraction=-0.1)


def test_multi_sweep_copy_paste_cuts_objects_from_multi_sweep_inputs(tiny_logs: Path, tmp_path: Path) -> None:
    """FSD++ and concat samples paste objects cut from those inputs: each brings its points of several sweeps,
    with the time offsets the input builder gave them, with ``copy_paste.multi_sweep``; by default nothing."""
    from fsd.data.transforms import points_in_boxes
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split, train_dataset

    preds = _offline_predictions_from_gt(tiny_logs, tmp_path / "offline.feather")
    common = [
        f"data.root={tiny_logs}",
        "model.point_channels=[x, y, z, intensity, time]",
        "temporal.stream.base_frames=2",
        "temporal.stream.skeleton_frames=2",
        f"temporal.offline_predictions={preds}",
        "temporal.concat_frames=3",
    ]
    on = ["data.copy_paste.multi_sweep=true"]
    for kind in ("fsdpp", "concat"):
        cfg = load_run_config("small", [*common, *on, f"temporal.input={kind}"])
        ds = train_dataset(cfg, open_split(tiny_logs, "train"))
        assert ds.database is not None and ds.database.channels[-1] == "time"
        stored = [s for pool in ds.database.samples.values() for s in pool]
        # Objects of the later sweeps hold points of more than one sweep.
        assert max(len(np.unique(s.points[:, -1])) for s in stored) > 1
        pasted = 0
        for i in range(len(ds)):
            frame = ds[i]
            is_pasted = np.char.startswith(frame.track_ids.astype(str), "paste:")
            pasted += int(is_pasted.sum())
            inside = points_in_boxes(frame.xyz, frame.boxes.tensor[is_pasted])
            assert (inside.sum(0) >= cfg.data.copy_paste.min_points).all()
        assert pasted > 0
        off = load_run_config("small", [*common, f"temporal.input={kind}"])
        assert train_dataset(off, open_split(tiny_logs, "train")).database is None
