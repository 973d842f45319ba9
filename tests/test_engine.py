"""Engine: checkpoint round trip, exact resume, non-finite loss handling, schedule and optimizer groups."""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from _engine_helpers import CLASSES, TinyDetector, make_dataset, make_frame, make_sequences
from fsd.data.dataset import ClassMap, DetectionDataset, collate
from fsd.engine.checkpoint import load_checkpoint, save_checkpoint
from fsd.engine.config import RunConfig, TrainConfig, load_run_config
from fsd.engine.distributed import DistInfo
from fsd.engine.train import NonFiniteLossError, build_optimizer, build_scheduler, param_groups, train
from fsd.structures import Frame, Sequence


def _cfg(**train_kw: object) -> RunConfig:
    base = RunConfig()
    model = replace(base.model, point_channels=("x", "y", "z", "intensity"))
    kw: dict[str, object] = {"batch_size": 2, "lr": 1e-2, "log_every": 1, "ckpt_every": 100, "device": "cpu"}
    tc = TrainConfig(**{**kw, **train_kw})  # type: ignore[arg-type]
    return replace(base, model=model, train=tc)


def _state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _fresh(seed: int = 0, **kw: object) -> TinyDetector:
    torch.manual_seed(seed)
    return TinyDetector(**kw)  # type: ignore[arg-type]


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path: Path) -> None:
    seqs = make_sequences()
    cfg = _cfg(max_steps=3)
    model = _fresh()
    res = train(cfg, model, make_dataset(seqs), tmp_path, info=DistInfo(), progress_stream=None)
    assert res.step == 3 and res.checkpoint == tmp_path / "last.pt"
    state = load_checkpoint(res.checkpoint)
    assert state["step"] == 3 and state["config"]["train"]["max_steps"] == 3
    assert state["class_names"] == list(cfg.model.class_names)
    other = _fresh(seed=123)
    other.load_state_dict(state["model"])
    model.eval()
    other.eval()
    batch = collate(
        [make_dataset(seqs, augment=False)[i] for i in range(2)], ClassMap(CLASSES), cfg.model.point_channels
    )
    for a, b in zip(model.predict(batch), other.predict(batch)):
        assert torch.equal(a.boxes, b.boxes) and torch.equal(a.scores, b.scores)
    assert (tmp_path / "config.yaml").exists()
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write leaves no temp file


def test_checkpoint_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt"):
        load_checkpoint(bad)
    save_checkpoint(tmp_path / "x.pt", {"model": {"w": torch.ones(2)}})
    assert torch.equal(load_checkpoint(tmp_path / "x.pt")["model"]["w"], torch.ones(2))


def test_resume_continues_exactly(tmp_path: Path) -> None:
    """N steps straight == N/2 steps, 'killed', then --resume for the rest (crossing an epoch boundary)."""
    seqs = make_sequences(n_logs=2, n_frames=5)  # 10 samples, batch 2: 5 steps per epoch
    cfg = _cfg(max_steps=8, ckpt_every=3)
    straight = _fresh()
    train(cfg, straight, make_dataset(seqs), tmp_path / "a", info=DistInfo(), progress_stream=None)

    first = _fresh()
    r1 = train(
        cfg,
        first,
        make_dataset(seqs),
        tmp_path / "b",
        info=DistInfo(),
        stop_after_step=3,
        progress_stream=None,
    )
    assert r1.step == 3
    torch.manual_seed(
        999
    )  # the resumed process starts with other RNG state and a differently initialised model
    second = _fresh(seed=5)
    r2 = train(
        cfg, second, make_dataset(seqs), tmp_path / "b", resume=True, info=DistInfo(), progress_stream=None
    )
    assert r2.step == 8
    a, b = _state(straight), _state(second)
    assert all(torch.equal(a[k], b[k]) for k in a), "resumed run differs from the uninterrupted one"
    # And a run with a different seed does differ (the check above is not vacuous).
    other = _fresh()
    train(
        replace(cfg, train=replace(cfg.train, seed=1)),
        other,
        make_dataset(seqs),
        tmp_path / "c",
        info=DistInfo(),
        progress_stream=None,
    )
    assert not all(torch.equal(a[k], v) for k, v in _state(other).items())


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tmp_path: Path) -> None:
    seqs = make_sequences()
    cfg = _cfg(max_steps=8, ckpt_every=2)
    model = _fresh(nan_at_step=5)
    with pytest.raises(NonFiniteLossError, match="at step 5") as err:
        train(cfg, model, make_dataset(seqs), tmp_path, info=DistInfo(), progress_stream=None)
    assert err.value.step == 5 and err.value.checkpoint == tmp_path / "last.pt"
    state = load_checkpoint(tmp_path / "last.pt")
    assert state["step"] == 4
    assert all(torch.isfinite(v).all() for v in state["model"].values())


def test_empty_sweeps_and_fully_cropped_sweeps_train(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    empty = Frame(points=np.zeros((0, 4), np.float32), timestamp_ns=1, channels=("x", "y", "z", "intensity"))
    far = make_frame(rng, "far", 2)
    far = replace(far, points=far.points + np.array([500, 0, 0, 0], np.float32))  # all points out of range
    frames = {1: empty, 2: far}
    seq = Sequence("s", np.array([1, 2]), np.tile(np.eye(4), (2, 1, 1)), frames.__getitem__)
    ds = DetectionDataset([seq], ClassMap(CLASSES), (-50, -50, -3, 50, 50, 3), None)
    batch = collate([ds[0], ds[1]], ClassMap(CLASSES), ("x", "y", "z", "intensity"))
    assert batch.points.shape == (0, 4) and batch.batch_idx.shape == (0,)
    assert [len(b) for b in batch.gt_boxes] == [0, 3]
    res = train(_cfg(max_steps=2), _fresh(), ds, tmp_path, info=DistInfo(), progress_stream=None)
    assert res.step == 2
    dets = _fresh().predict(batch)
    assert len(dets) == 2


def test_progress_line_and_history(tmp_path: Path) -> None:
    stream = io.StringIO()
    res = train(
        _cfg(max_steps=4),
        _fresh(),
        make_dataset(make_sequences()),
        tmp_path,
        info=DistInfo(),
        progress_stream=stream,
    )
    lines = stream.getvalue().strip().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("step 4/4")
    assert "loss" in lines[-1] and "it/s" in lines[-1] and "ETA" in lines[-1] and "l1" in lines[-1]
    assert [h["step"] for h in res.history] == [1.0, 2.0, 3.0, 4.0]


def test_optimizer_groups_and_one_cycle_schedule() -> None:
    model = TinyDetector()
    groups = param_groups(model, 0.05)
    decayed = {id(p) for p in groups[0]["params"]}
    for name, p in model.named_parameters():
        assert (id(p) in decayed) == (p.ndim > 1), name  # no decay on biases and LayerNorm
    tc = TrainConfig(lr=3e-3, div_factor=100, final_div_factor=1000, pct_start=0.1)
    opt = build_optimizer(model, tc)
    sched = build_scheduler(opt, tc, 100)
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(3e-5)
    assert int(np.argmax(lrs)) in (9, 10) and max(lrs) == pytest.approx(3e-3, rel=1e-3)
    assert lrs[-1] < 1e-6


def test_packaged_configs_load() -> None:
    for name in ("small", "waymo", "av2"):
        cfg = load_run_config(name)
        assert cfg.model.class_names
    cfg = load_run_config("small", ["train.max_steps=7", "train.lr=0.001"])
    assert cfg.train.max_steps == 7 and cfg.train.lr == 0.001
    waymo = load_run_config("waymo")
    assert waymo.data.point_range == (-74.88, -74.88, -2.0, 74.88, 74.88, 4.0)
    assert waymo.model.class_names == ("Vehicle", "Pedestrian", "Cyclist")
    assert len(load_run_config("av2").model.class_names) == 26
    with pytest.raises(ValueError, match="nonsense"):
        load_run_config("small", ["train.nonsense=1"])


def test_fsd_model_survives_empty_and_fully_cropped_batches() -> None:
    from fsd.engine.checkpoint import build_model

    cfg = load_run_config("small")
    torch.manual_seed(0)
    model = build_model(cfg.model)
    rng = np.random.default_rng(0)
    far = make_frame(rng, "far", 2)
    far = replace(far, points=far.points + np.array([500, 0, 0, 0], np.float32))
    empty = Frame(points=np.zeros((0, 4), np.float32), timestamp_ns=1, channels=("x", "y", "z", "intensity"))
    ds = DetectionDataset(
        [Sequence("s", np.array([1, 2]), np.tile(np.eye(4), (2, 1, 1)), {1: empty, 2: far}.__getitem__)],
        ClassMap(CLASSES),
        cfg.crop_range,
    )
    batch = collate([ds[0], ds[1]], ClassMap(CLASSES), cfg.model.point_channels)
    model.train()
    losses = model(batch, 0)
    assert float(losses["loss"].detach()) == 0.0
    losses["loss"].backward()
    dets = model.predict(batch)
    assert [len(d) for d in dets] == [0, 0]


def test_tensorboard_scalars_when_available(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import fsd.engine.train as engine_train

    class FakeWriter:
        def __init__(self) -> None:
            self.scalars: list[tuple[str, float, int]] = []
            self.closed = False

        def add_scalar(self, tag: str, value: float, step: int) -> None:
            self.scalars.append((tag, value, step))

        def close(self) -> None:
            self.closed = True

    writer = FakeWriter()
    monkeypatch.setattr(engine_train, "_tensorboard", lambda out, info: writer)
    train(
        _cfg(max_steps=2),
        _fresh(),
        make_dataset(make_sequences()),
        tmp_path,
        info=DistInfo(),
        progress_stream=None,
    )
    tags = {t for t, _, _ in writer.scalars}
    assert {"train/loss", "train/l1", "train/lr"} <= tags and writer.closed
    assert sorted({s for _, _, s in writer.scalars}) == [1, 2]
