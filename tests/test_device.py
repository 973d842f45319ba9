"""Every inference path moves its inputs to the model's device, checked on a CPU-only machine.

``tests/_device_guard.DeviceGuard`` plays an accelerator: tensors on the model's device and host tensors are
told apart, and an op mixing them raises :class:`DeviceMixError` as CUDA would. The stream as it was before
this check (CPU batches straight into ``predict``) fails under it; every path below passes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import fsd
import fsd.engine.checkpoint as checkpoint
from _device_guard import DeviceGuard, DeviceMixError, device_tensors, on_device
from _synthetic_data import write_tiny_dataset
from fsd.cli import main
from fsd.config import to_dict
from fsd.engine.checkpoint import save_checkpoint
from fsd.engine.config import load_run_config
from fsd.models.build import build_model
from fsd.structures import Detections, Frame, PointBatch, make_se3
from fsd.temporal.stream import Stream, StreamConfig

DEVICE = "meta"  # the guard's stand-in for the model's device


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("synthetic"), {"val": (2, 7)})


def _checkpoint(path: Path, overrides: list[str], config: str = "small") -> Path:
    cfg = load_run_config(config, overrides)
    torch.manual_seed(0)
    return save_checkpoint(path, {"model": build_model(cfg).state_dict(), "config": to_dict(cfg), "step": 0})


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("ckpt")
    # Low score thresholds: an untrained model then still outputs boxes, so the post-processing and the
    # skeleton sampling see device tensors too.
    low = ["model.head.score_threshold=0.0", "model.grouping.score_thresholds=[0.0, 0.0, 0.0]"]
    return {
        "fsd": _checkpoint(d / "fsd.pt", low),
        "fsdpp": _checkpoint(d / "fsdpp.pt", [*low, "model.point_channels=[x, y, z, intensity, time]"]),
        "dense": _checkpoint(d / "dense.pt", [], "dense_small"),
    }


@pytest.fixture
def guard(monkeypatch: pytest.MonkeyPatch) -> DeviceGuard:
    # Checkpoints are read to the CPU; the model is then moved to the guard's device by .to().
    load = checkpoint.load_checkpoint
    monkeypatch.setattr(checkpoint, "load_checkpoint", lambda path, map_location="cpu": load(path, "cpu"))
    with DeviceGuard() as g:
        yield g


def _log(n: int = 3, points: int = 3000) -> list[Frame]:
    rng = np.random.default_rng(0)
    frames = []
    for t in range(n):
        xyz = rng.uniform([-25, -25, -1.5], [25, 25, 1.5], (points, 3))
        pts = np.concatenate([xyz, rng.random((points, 1))], 1).astype(np.float32)
        pose = make_se3(np.eye(3), np.array([t * 1.0, 0.0, 0.0]))
        frames.append(Frame(pts, t * 100_000_000, pose, ("x", "y", "z", "intensity"), log_id="log"))
    return frames


def test_the_guard_reports_what_cuda_would_refuse() -> None:
    layer = torch.nn.Linear(4, 2)
    with DeviceGuard() as g:
        layer.to(g.device)
        host = torch.ones(3, 4)
        with pytest.raises(DeviceMixError, match="linear"):
            layer(host)
        out = layer(host.to(g.device))
        assert on_device(out) and out.device == g.device and not on_device(host)
        with pytest.raises(DeviceMixError, match="numpy"):
            out.detach().numpy()
        assert not on_device(out.cpu()) and out.detach().cpu().numpy().shape == (3, 2)
        assert on_device(torch.zeros(2, device=out.device))
        with pytest.raises(DeviceMixError):
            out[:, 0] + torch.arange(3.0)
        # what CUDA allows: CPU scalars, host indices into a device tensor
        assert on_device(out * torch.tensor(2.0)) and on_device(out[torch.tensor([0, 2])])


def _legacy_predict(detector: object, points: torch.Tensor, channels: tuple[str, ...]) -> Detections:
    # Stream.step before this change: a CPU batch straight into predict, the detections kept where they are.
    batch = PointBatch(points, torch.zeros(points.shape[0], dtype=torch.long), 1, channels)
    return detector.predict(batch)[0]  # type: ignore[attr-defined,no-any-return]


def _stream_models(ckpts: dict[str, Path], guard: DeviceGuard) -> tuple[torch.nn.Module, torch.nn.Module]:
    fsdpp, _ = checkpoint.model_from_checkpoint(ckpts["fsdpp"])
    seed, _ = checkpoint.model_from_checkpoint(ckpts["fsd"])
    return fsdpp.to(guard.device), seed.to(guard.device)


def test_the_stream_as_it_was_fails_under_the_guard(
    ckpts: dict[str, Path], guard: DeviceGuard, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(Stream, "_predict", staticmethod(_legacy_predict))
    stream = Stream(*_stream_models(ckpts, guard), StreamConfig(min_points=100))
    with pytest.raises(DeviceMixError):
        stream.step(_log(1)[0])


def test_stream_step_is_device_correct(ckpts: dict[str, Path], guard: DeviceGuard) -> None:
    stream = Stream(*_stream_models(ckpts, guard), StreamConfig(min_points=100))
    outs = [stream.step(f) for f in _log(3)]
    assert [o.is_seed for o in outs] == [True, False, False]
    assert sum(len(o.detections) for o in outs) > 0 and guard.ops > 0
    # the stream's outputs and state are host tensors
    assert not list(device_tensors([o.detections.boxes for o in outs]))


def test_fsd_load_predictor_is_device_correct(ckpts: dict[str, Path], guard: DeviceGuard) -> None:
    for name in ("fsd", "dense"):
        det = fsd.load(ckpts[name], device=DEVICE)
        assert det.device == guard.device
        out = det(_log(1)[0].points)
        assert len(out) > 0 and on_device(out.boxes)
        assert out.numpy()["boxes"].shape == (len(out), 7)  # .numpy() goes through the host


def test_cli_paths_are_device_correct(
    ckpts: dict[str, Path], tiny_data: Path, tmp_path: Path, guard: DeviceGuard
) -> None:
    sweep = next((tiny_data / "val").glob("*/sensors/lidar/*.feather"))
    dev = ["--device", DEVICE]
    assert (
        main(["detect", "--ckpt", str(ckpts["fsd"]), str(sweep), "--out", str(tmp_path / "d.png"), *dev]) == 0
    )
    for name in ("fsd", "dense"):
        config = "small" if name == "fsd" else "dense_small"
        out = tmp_path / f"{name}.feather"
        assert (
            main(
                [
                    "predict",
                    config,
                    "--ckpt",
                    str(ckpts[name]),
                    "--data",
                    str(tiny_data),
                    "--split",
                    "val",
                    "--out",
                    str(out),
                    *dev,
                ]
            )
            == 0
        )
    assert (
        main(
            [
                "eval",
                "small",
                "--ckpt",
                str(ckpts["fsd"]),
                "--data",
                str(tiny_data),
                "--out",
                str(tmp_path / "eval"),
                *dev,
            ]
        )
        == 0
    )
    fsdpp = ["--set", "model.point_channels=[x, y, z, intensity, time]"]
    assert (
        main(
            [
                "stream",
                "small",
                "--ckpt",
                str(ckpts["fsdpp"]),
                str(tiny_data / "val"),
                "--seed-ckpt",
                str(ckpts["fsd"]),
                "--out",
                str(tmp_path / "s.feather"),
                *fsdpp,
                *dev,
            ]
        )
        == 0
    )
    assert guard.ops > 0


def test_demo_temporal_predictions_move_to_the_models_device(
    ckpts: dict[str, Path], guard: DeviceGuard
) -> None:
    from fsd.cli.demo_temporal import run_side_by_side, single_frame_predictions

    fsdpp, seed = _stream_models(ckpts, guard)
    frames = _log(2)
    dets, _ = single_frame_predictions(seed, frames, ("x", "y", "z", "intensity"))
    assert len(dets) == 2 and not list(device_tensors([d.boxes for d in dets]))
    outputs, base = run_side_by_side(
        fsdpp, seed, StreamConfig(min_points=100), frames, ("x", "y", "z", "intensity")
    )
    assert len(outputs) == len(base.fsd) == len(base.fsd6f) == 2
    assert not list(device_tensors([d.boxes for d in (*base.fsd, *base.fsd6f)]))


def test_stream_cli_takes_the_models_channels_and_checks_the_seed(ckpts: dict[str, Path]) -> None:
    from argparse import Namespace

    from fsd.cli.stream import stream_channels

    pp = load_run_config("small", ["model.point_channels=[x, y, z, intensity, elongation, time]"])
    single = load_run_config("small")
    args = Namespace(ckpt="pp.pt")
    assert stream_channels(pp, single, args) == ("x", "y", "z", "intensity", "elongation")
    with pytest.raises(ValueError, match="no 'time'"):
        stream_channels(single, single, args)
    wide = load_run_config("small", ["model.point_channels=[x, y, z, intensity, elongation]"])
    narrow = load_run_config("small", ["model.point_channels=[x, y, z, intensity, time]"])
    with pytest.raises(ValueError, match="elongation"):
        stream_channels(narrow, wide, args)
