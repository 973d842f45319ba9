"""ONNX export: onnxruntime gives PyTorch's detections (same count, boxes within 1e-4 m / rad, scores within
1e-5) on the real AV2 sweep and on synthetic sweeps of other sizes; standard ops only, opset 18, dynamic
sizes; ``fsd export``, ``fsd.load(DIR)`` and ``fsd detect --backend onnxruntime`` run it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnx", reason="the export extra is not installed (pip install 'fsd[export]')")
pytest.importorskip("onnxruntime", reason="the export extra is not installed (pip install 'fsd[export]')")

import onnx  # noqa: E402

import fsd  # noqa: E402
from fsd.cli import main  # noqa: E402
from fsd.config import to_dict  # noqa: E402
from fsd.engine.checkpoint import save_checkpoint  # noqa: E402
from fsd.engine.config import load_run_config  # noqa: E402
from fsd.export.exporter import example_batch, export_fsd  # noqa: E402
from fsd.export.runtime import OnnxDetector  # noqa: E402
from fsd.models.build import build_model  # noqa: E402
from fsd.models.fsd import FSD  # noqa: E402
from fsd.structures import PointBatch  # noqa: E402

# An untrained model scores every point about 0.1: with these thresholds every point is foreground and every
# proposal is kept, so that the comparison covers grouping, SIR, the head, NMS and group correction, and no
# point sits on a selection threshold (where float rounding could flip it).
LOW = ["model.head.score_threshold=0.0", "model.grouping.score_thresholds=[0.0, 0.0, 0.0]"]


@pytest.fixture(scope="module")
def small() -> tuple[FSD, object]:
    cfg = load_run_config("small", LOW)
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model, FSD)
    return model.eval(), cfg


@pytest.fixture(scope="module")
def exported(small: tuple[FSD, object], tmp_path_factory: pytest.TempPathFactory) -> Path:
    model, cfg = small
    return export_fsd(model, cfg, tmp_path_factory.mktemp("export") / "small")  # type: ignore[arg-type]


def assert_same_rows(ref: torch.Tensor, got: torch.Tensor, atol: float, what: str) -> torch.Tensor:
    """Rows of ``got`` equal to those of ``ref`` within ``atol``, up to the order of ties (an untrained model
    scores many boxes alike, and equal scores may sort either way); -> the matching permutation."""
    assert got.shape == ref.shape, f"{what}: {tuple(got.shape)} != {tuple(ref.shape)}"
    if ref.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long)
    dist = torch.cdist(ref.double(), got.double(), p=float("inf"))
    match = dist.argmin(dim=1)
    assert torch.unique(match).numel() == ref.shape[0], f"{what}: rows do not match one to one"
    worst = float(dist[torch.arange(ref.shape[0]), match].max())
    assert worst <= atol, f"{what}: max difference {worst:.3g} > {atol}"
    return match


def assert_same_detections(model: FSD, onnx_det: OnnxDetector, batch: PointBatch) -> int:
    ref, inter = model.predict_with_intermediates(batch)
    got, got_inter = onnx_det.model.predict_with_intermediates(batch)
    # intermediate outputs: point segmentation and votes, stage-1 proposals
    torch.testing.assert_close(got_inter.seg_scores, inter.seg_scores, atol=1e-5, rtol=0)
    torch.testing.assert_close(got_inter.votes, inter.votes, atol=1e-4, rtol=0)
    assert inter.proposals is not None and got_inter.proposals is not None
    assert_same_rows(inter.proposals.boxes, got_inter.proposals.boxes, 1e-4, "proposals")
    total = 0
    for r, g in zip(ref, got):
        assert len(r) == len(g)
        match = assert_same_rows(r.boxes, g.boxes, 1e-4, "boxes (m / rad)")
        torch.testing.assert_close(g.scores[match], r.scores, atol=1e-5, rtol=0)
        assert torch.equal(g.labels[match], r.labels)
        total += len(r)
    return total


def test_graphs_are_opset_18_standard_ops_with_dynamic_sizes(exported: Path) -> None:
    manifest = json.loads((exported / "manifest.json").read_text())
    assert set(manifest["graphs"]) == {
        "vfe",
        "encoder",
        "seg_head",
        "sir",
        "head",
        "gc.sir",
        "gc.cls",
        "gc.reg",
    }
    for name, file in manifest["graphs"].items():
        graph = onnx.load(str(exported / file))
        onnx.checker.check_model(graph)
        assert {o.domain for o in graph.opset_import} <= {"", "ai.onnx"}
        assert max(o.version for o in graph.opset_import) >= 18
        assert {n.domain for n in graph.graph.node} <= {"", "ai.onnx"}, f"{name}: custom ops"
        for inp in graph.graph.input:
            assert inp.type.tensor_type.shape.dim[0].dim_param, f"{name}.{inp.name}: fixed first axis"
    assert max(manifest["max_abs_error_on_example"].values()) < 1e-4


@pytest.mark.parametrize(("points", "seed"), [(3000, 1), (9000, 2)])
def test_onnxruntime_equals_pytorch_on_synthetic_sweeps(
    small: tuple[FSD, object], exported: Path, points: int, seed: int
) -> None:
    model, _ = small
    n = assert_same_detections(model, OnnxDetector(exported), example_batch(model, points, seed))
    assert n > 0


def test_onnxruntime_equals_pytorch_on_the_real_av2_sweep(
    small: tuple[FSD, object], exported: Path, av2_log: Path
) -> None:
    from fsd.data.av2 import read_sweep

    model, _ = small
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    points = read_sweep(sweep, model.config.point_channels)
    near = np.abs(points[:, :2]).max(axis=1) < 30.0  # a 60 m square keeps the test short on 2 cores
    batch = PointBatch.from_points(points[near], model.config.point_channels)
    assert assert_same_detections(model, OnnxDetector(exported), batch) > 0


def test_fsd_load_and_the_cli_run_an_export(
    small: tuple[FSD, object], exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, cfg = small
    det = fsd.load(exported)
    batch = example_batch(model, 2500, 5)
    out = det(batch.points.numpy())
    ref = model.predict(batch)[0]
    assert len(out) == len(ref) and isinstance(det.detector, OnnxDetector)
    # fsd export from a checkpoint, then fsd detect --backend onnxruntime on a sweep file
    ckpt = save_checkpoint(tmp_path / "m.pt", {"model": model.state_dict(), "config": to_dict(cfg)})
    out_dir = tmp_path / "exp"
    assert main(["export", str(ckpt), "--out", str(out_dir)]) == 0
    assert main(["export", str(ckpt), "--out", str(out_dir)]) == 2  # exists: refused, not overwritten
    import pyarrow as pa
    import pyarrow.feather as feather

    pts = batch.points.numpy()
    sweep = tmp_path / "sweep.feather"
    cols = {c: pts[:, i] for i, c in enumerate(("x", "y", "z", "intensity"))}
    feather.write_feather(pa.table(cols), str(sweep))
    capsys.readouterr()
    args = [
        "detect",
        "--backend",
        "onnxruntime",
        "--ckpt",
        str(out_dir),
        str(sweep),
        "--out",
        str(tmp_path / "b.png"),
    ]
    assert main(args) == 0
    assert "boxes with score" in capsys.readouterr().out
    assert main(["detect", "--ckpt", str(out_dir), str(sweep)]) == 2  # a folder needs --backend onnxruntime


def test_the_unet_encoder_is_refused_with_a_reason() -> None:
    cfg = load_run_config("small", ["model.encoder.kind=unet", "model.encoder.voxel_size=[0.3, 0.3, 0.3]"])
    model = build_model(cfg)
    with pytest.raises(NotImplementedError, match="sparse U-Net"):
        export_fsd(model, cfg, Path("/nonexistent/never_written"))  # type: ignore[arg-type]
