"""Nothing lost, nothing silent: kill -9 + resume equals an uninterrupted run at two threads, resume keeps the
stored config, divergence stops at its stage, atomic files and logs, streaming prediction files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
import torch
from torch import nn

from _engine_helpers import TinyDetector, make_dataset, make_sequences
from _synthetic_data import write_tiny_dataset
from fsd import atomic
from fsd.config import ConfigError
from fsd.engine.checkpoint import load_checkpoint
from fsd.engine.config import RunConfig, TrainConfig
from fsd.engine.distributed import DistInfo
from fsd.engine.train import NonFiniteLossError, train
from fsd.structures import PointBatch

SRC = Path(__file__).resolve().parents[1] / "src"
CLI = "import sys; from fsd.cli import main; sys.exit(main())"


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_dataset(
        tmp_path_factory.mktemp("tiny"),
        {"train": (2, 0)},
        beams=8,
        azimuth_deg=2.0,
        max_range_m=25.0,
        vehicles=6,
        pedestrians=2,
        cyclists=1,
    )


def _train_cmd(data: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable, "-c", CLI, "train", "small", "--data", str(data), "--out", str(out),
        "--set", "train.max_steps=2", "--set", "train.ckpt_every=1", "--set", "train.log_every=1",
        "--set", "train.batch_size=1", "--set", "data.copy_paste.enabled=false", *extra,
    ]  # fmt: skip


def _env() -> dict[str, str]:
    # Two intra-op threads: the count at which two runs used to differ from the second step.
    return {**os.environ, "PYTHONPATH": str(SRC), "OMP_NUM_THREADS": "2"}


def _loss_lines(stderr: str) -> dict[str, str]:
    """step k -> the loss terms of its progress line (the rate and ETA cut off)."""
    out = {}
    for line in stderr.splitlines():
        if line.startswith("step "):
            out[line.split()[1]] = line.split("] lr")[0]
    return out


def test_kill_and_resume_equals_an_uninterrupted_run_at_two_threads(
    tiny_data: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    from fsd.cli import main

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert main(_train_cmd(tiny_data, tmp_path / "a")[3:]) == 0  # uninterrupted, in this process
    finally:
        torch.set_num_threads(threads)
    straight = capfd.readouterr().err
    proc = subprocess.Popen(
        _train_cmd(tiny_data, tmp_path / "b"),
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = tmp_path / "b" / "last.pt"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if ckpt.exists():  # written atomically: whenever it is there it is whole
            break
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = int(load_checkpoint(ckpt)["step"])
    assert killed_at < 2, "the run finished before it could be killed"
    resumed = subprocess.run(
        [*_train_cmd(tiny_data, tmp_path / "b"), "--resume"],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr
    a, b = load_checkpoint(tmp_path / "a" / "last.pt"), load_checkpoint(ckpt)
    assert a["step"] == b["step"] == 2
    same = [k for k in a["model"] if torch.equal(a["model"][k], b["model"][k])]
    assert len(same) == len(a["model"]), f"{len(same)} of {len(a['model'])} tensors equal"
    for k, v in a["optimizer"]["state"].items():
        assert all(torch.equal(v[n], b["optimizer"]["state"][k][n]) for n in v)
    # Every loss of the resumed steps is the uninterrupted run's, to the printed digit.
    la, lb = _loss_lines(straight), _loss_lines(resumed.stderr)
    assert lb and all(lb[s] == la[s] for s in lb)
    record = json.loads((tmp_path / "b" / "run.json").read_text())
    assert [r["start_step"] for r in record["invocations"]] == [0, killed_at]
    assert all(r["deterministic"] and r["threads"] == 2 for r in record["invocations"])


# --------------------------------------------------------------------------------------- resume, in-process
def _cfg(**train_kw: object) -> RunConfig:
    base = RunConfig()
    model = replace(base.model, point_channels=("x", "y", "z", "intensity"))
    kw: dict[str, object] = {"batch_size": 2, "lr": 1e-2, "log_every": 1, "ckpt_every": 1, "device": "cpu"}
    return replace(base, model=model, train=TrainConfig(**{**kw, **train_kw}))  # type: ignore[arg-type]


def _tiny(**kw: object) -> TinyDetector:
    torch.manual_seed(0)
    return TinyDetector(**kw)  # type: ignore[arg-type]


def test_resume_keeps_the_stored_config(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    seqs = make_sequences()
    cfg = _cfg(max_steps=4)
    train(
        cfg, _tiny(), make_dataset(seqs), tmp_path, info=DistInfo(), stop_after_step=2, progress_stream=None
    )
    for changed, key in (
        (replace(cfg, train=replace(cfg.train, lr=1e6)), "train.lr"),
        (replace(cfg, train=replace(cfg.train, max_steps=8)), "train.max_steps"),
    ):
        with pytest.raises(ConfigError, match=key):
            train(
                changed,
                _tiny(),
                make_dataset(seqs),
                tmp_path,
                resume=True,
                info=DistInfo(),
                progress_stream=None,
            )
    # Refused before anything was written: the run is still at step 2 with its own config.
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 2
    assert "lr: 0.01" in (tmp_path / "config.yaml").read_text()
    allowed = replace(cfg, train=replace(cfg.train, log_every=2))
    res = train(
        allowed, _tiny(), make_dataset(seqs), tmp_path, resume=True, info=DistInfo(), progress_stream=None
    )
    assert res.step == 4
    assert "train.log_every: 1 -> 2" in caplog.text
    changes = [r["config_changes"] for r in json.loads((tmp_path / "run.json").read_text())["invocations"]]
    assert changes == [[], ["train.log_every: 1 -> 2"]]


def test_resume_into_other_weights_is_one_line(tmp_path: Path) -> None:
    seqs = make_sequences()
    cfg = _cfg(max_steps=2)
    train(
        cfg, _tiny(), make_dataset(seqs), tmp_path, info=DistInfo(), stop_after_step=1, progress_stream=None
    )

    class Wider(TinyDetector):
        def __init__(self) -> None:
            super().__init__()
            self.head = nn.Linear(32, 9)

    with pytest.raises(ValueError, match="weights do not fit this model: 2 of another shape") as err:
        train(cfg, Wider(), make_dataset(seqs), tmp_path, resume=True, info=DistInfo(), progress_stream=None)
    assert "\n" not in str(err.value)


# ------------------------------------------------------------------------------------------- divergence
class _Blows(nn.Module):
    """Identity that turns its output to inf from a given call on."""

    def __init__(self, at_call: int) -> None:
        super().__init__()
        self.at_call, self.calls = at_call, 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return x * float("inf") if self.calls > self.at_call else x


class _StagedTiny(TinyDetector):
    """TinyDetector whose point MLP output passes a stage that diverges at its (at_call + 1)-th call."""

    def __init__(self, at_call: int) -> None:
        super().__init__()
        self.blows = _Blows(at_call)

    def _pooled(self, batch: PointBatch) -> torch.Tensor:
        feats = self.blows(self.mlp(batch.points))
        pooled = torch.zeros(batch.batch_size, feats.shape[1]).index_add(0, batch.batch_idx, feats)
        return pooled / torch.bincount(batch.batch_idx, minlength=batch.batch_size).clamp(min=1)[:, None]


def test_divergence_stops_at_its_stage_and_keeps_this_runs_checkpoint(tmp_path: Path) -> None:
    # A foreign last.pt in the folder (an older run) must not be called "the last good checkpoint".
    (tmp_path / "last.pt").write_bytes(b"an older run")
    torch.manual_seed(0)
    with pytest.raises(NonFiniteLossError, match="at step 3") as err:
        train(_cfg(max_steps=6), _StagedTiny(3), make_dataset(make_sequences()), tmp_path, info=DistInfo(),
              progress_stream=None)  # fmt: skip
    msg = str(err.value)
    assert "stage 'blows'" in msg and "output" in msg
    assert err.value.checkpoint == tmp_path / "last.pt" and load_checkpoint(tmp_path / "last.pt")["step"] == 3
    # Diverging before this run saved anything: no checkpoint is named.
    other = tmp_path / "other"
    other.mkdir()
    (other / "last.pt").write_bytes(b"an older run")
    torch.manual_seed(0)
    with pytest.raises(NonFiniteLossError, match="at step 0.*written no checkpoint"):
        train(_cfg(max_steps=6), _StagedTiny(0), make_dataset(make_sequences()), other, info=DistInfo(),
              progress_stream=None)  # fmt: skip


# ------------------------------------------------------------------------------------ atomic files, logs
def test_atomic_write_keeps_the_old_file_on_failure_and_stale_temps_are_cleaned(tmp_path: Path) -> None:
    target = tmp_path / "m.json"
    atomic.write_text(target, "old")
    with pytest.raises(RuntimeError), atomic.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / f".last.pt.{int(dead.stdout)}.0123abcd.tmp"
    live = atomic.temp_path(tmp_path / "last.pt")
    stale.write_bytes(b"x")
    live.write_bytes(b"x")
    assert atomic.clean_stale_temps(tmp_path) == [stale]
    assert live.exists() and not stale.exists()


def test_synthetic_log_overwrite_replaces_it_whole(tmp_path: Path) -> None:
    from fsd.data.loading import open_dataset
    from fsd.data.synthetic import SceneConfig, SensorConfig, WorldConfig, write_dataset

    world = WorldConfig(
        sensor=SensorConfig(beams=8, azimuth_resolution_deg=2.0, max_range_m=20.0),
        scene=SceneConfig(num_vehicles=2, num_pedestrians=1, num_cyclists=1),
    )
    write_dataset(tmp_path, "train", 1, 5, seed=0, config=world, progress=None)
    with pytest.raises(FileExistsError, match="--overwrite"):
        write_dataset(tmp_path, "train", 1, 3, seed=0, config=world, progress=None)
    write_dataset(tmp_path, "train", 1, 3, seed=0, config=world, progress=None, overwrite=True)
    (log,) = open_dataset(tmp_path / "train")
    assert len(log) == 3 and all(f.num_points > 0 for f in log)
    assert not [p for p in (tmp_path / "train").iterdir() if p.name.startswith(".")]


def test_prediction_writer_matches_write_predictions(tmp_path: Path) -> None:
    from _engine_helpers import make_frame
    from fsd.engine.predict import PredictionWriter, write_predictions
    from fsd.structures import Detections

    rng = np.random.default_rng(0)
    frames = [make_frame(rng, "log0", t) for t in (1, 2, 3)]
    dets = [
        Detections(torch.tensor([[1.0, 2, 0, 4, 2, 1.5, 0.1]] * k).reshape(k, 7), torch.full((k,), 0.7),
                   torch.zeros(k, dtype=torch.long), ("Vehicle",))
        for k in (2, 0, 1)
    ]  # fmt: skip
    frames = [replace(f, class_names=np.array(["Vehicle"] * len(f.boxes))) for f in frames]
    for suffix, fmt, read in ((".feather", "av2", feather.read_table), (".parquet", "waymo", pq.read_table)):
        whole = tmp_path / f"whole{suffix}"
        write_predictions(frames, dets, whole, fmt)  # type: ignore[arg-type]
        with PredictionWriter(tmp_path / f"stream{suffix}", fmt, frames_per_group=2) as w:  # type: ignore[arg-type]
            for f, d in zip(frames, dets):
                w.add(f, d)
        assert read(tmp_path / f"stream{suffix}").equals(read(whole))
    with pytest.raises(RuntimeError), PredictionWriter(tmp_path / "gone.feather", "av2") as w:
        w.add(frames[0], dets[0])
        raise RuntimeError("stream failed")
    assert not (tmp_path / "gone.feather").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_log_or_split_is_its_own_split_unless_one_is_named(tiny_data: Path) -> None:
    from fsd.engine.data import split_dir

    log = next((tiny_data / "train").iterdir())
    assert split_dir(log, "val") == log  # e.g. `fsd predict --data LOG` with the default eval.split
    with pytest.raises(ValueError, match="--split 'val'.*no split folders"):
        split_dir(log, "val", "--split", explicit=True)
    with pytest.raises(ValueError, match="data.train_split 'trian'.*holds the splits train"):
        split_dir(tiny_data, "trian", "data.train_split")
