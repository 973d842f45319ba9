"""The Python front door: fsd.load / Predictor, Detections like detectron2's Instances,
PointBatch.from_points, and the README's first Python example run as written."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

import fsd
from fsd.config import to_dict
from fsd.engine.checkpoint import save_checkpoint
from fsd.engine.config import load_run_config
from fsd.models.build import build_model
from fsd.structures import Detections, PointBatch
from fsd.structures.se3 import yaw_to_quat

README = Path(__file__).resolve().parents[1] / "README.md"
CLASSES = ("Vehicle", "Pedestrian", "Cyclist")


def write_small_checkpoint(path: Path, seed: int = 0) -> Path:
    """An untrained small-preset FSD written as ``fsd train`` writes its checkpoints."""
    cfg = load_run_config("small")
    torch.manual_seed(seed)
    model = build_model(cfg)
    return save_checkpoint(path, {"model": model.state_dict(), "config": to_dict(cfg), "step": 0})


def sweep(n: int = 3000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([-30, -30, -1.5], [30, 30, 1.5], (n, 3))
    return np.concatenate([xyz, rng.uniform(0, 1, (n, 1))], axis=1).astype(np.float32)


def make_dets(k: int = 5, seed: int = 0) -> Detections:
    g = torch.Generator().manual_seed(seed)
    boxes = torch.rand(k, 7, generator=g) * torch.tensor([40, 40, 2, 5, 2, 2, 6.0]) + 0.1
    return Detections(boxes, torch.rand(k, generator=g), torch.arange(k) % 3, CLASSES)


def test_readme_first_python_example_runs_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    code = blocks[0]
    assert "fsd.load(" in code and "det(points)" in code and len(code.strip().splitlines()) == 3
    monkeypatch.chdir(tmp_path)
    write_small_checkpoint(tmp_path / "runs" / "demo" / "train" / "last.pt")
    points = sweep()
    namespace: dict[str, object] = {"points": points}
    exec(compile(code, str(README), "exec"), namespace)
    out = namespace["out"]
    assert isinstance(out, Detections) and out.class_names == CLASSES
    # the same as the model's predict on a hand-built batch
    det = namespace["det"]
    assert isinstance(det, fsd.Predictor)
    ref = det.detector.predict(PointBatch.from_points(torch.from_numpy(points), det.task.point_channels))[0]
    assert len(ref) == len(out)
    torch.testing.assert_close(ref.boxes, out.boxes)


def test_predictor_lists_tensors_and_channel_names(tmp_path: Path) -> None:
    det = fsd.load(write_small_checkpoint(tmp_path / "m.pt"), device="cpu")
    assert det.task.point_channels == ("x", "y", "z", "intensity")
    a, b = sweep(2000, 1), sweep(2500, 2)
    outs = det([a, torch.from_numpy(b)])
    assert isinstance(outs, list) and len(outs) == 2
    single = det(b)
    torch.testing.assert_close(outs[1].boxes, single.boxes)
    # extra columns named by `channels` are ignored; the detector picks its channels by name
    extra = np.concatenate([b[:, :3], np.zeros((len(b), 1), np.float32), b[:, 3:]], axis=1)
    again = det(extra, channels=("x", "y", "z", "elongation", "intensity"))
    torch.testing.assert_close(again.boxes, single.boxes)
    with pytest.raises(ValueError, match=r"sweep 0 is \(2500, 3\), expected \(N, 4\)"):
        det(b[:, :3])
    with pytest.raises(KeyError, match="intensity"):
        det(b[:, :3], channels=("x", "y", "z"))
    with pytest.raises(FileNotFoundError, match="no such file"):
        fsd.load(tmp_path / "missing.pt")


def test_point_batch_from_points() -> None:
    a, b = sweep(10, 0).astype(np.float64), sweep(7, 1)
    batch = PointBatch.from_points([a, b], ("x", "y", "z", "intensity"))
    assert batch.batch_size == 2 and batch.points.dtype == torch.float32
    assert batch.batch_idx.tolist() == [0] * 10 + [1] * 7
    np.testing.assert_allclose(batch.points.numpy(), np.concatenate([a, b]), rtol=1e-6)
    assert batch.gt_boxes == [] and batch.channels == ("x", "y", "z", "intensity")
    one = PointBatch.from_points(torch.from_numpy(b), ("x", "y", "z", "intensity"))
    assert one.batch_size == 1 and one.batch_idx.tolist() == [0] * 7
    with pytest.raises(ValueError, match="must start with x, y, z"):
        PointBatch.from_points(b, ("intensity", "x", "y", "z"))
    with pytest.raises(ValueError, match="no sweeps"):
        PointBatch.from_points([], ("x", "y", "z"))


def test_detections_index_mask_cat_numpy() -> None:
    d = make_dets(6)
    assert len(d) == 6 and d.device == torch.device("cpu")
    first = d[0]
    assert len(first) == 1 and torch.equal(first.boxes, d.boxes[:1])
    last = d[-1]
    assert torch.equal(last.scores, d.scores[-1:])
    mask = d.scores > 0.5
    sel = d[mask]
    assert len(sel) == int(mask.sum()) and torch.equal(sel.labels, d.labels[mask])
    np_sel = d[np.array([4, 1])]
    assert np_sel.labels.tolist() == [d.labels[4].item(), d.labels[1].item()]
    assert torch.equal(d[1:4].boxes, d.boxes[1:4])
    with pytest.raises(IndexError):
        d[6]
    with pytest.raises(IndexError, match="mask"):
        d[torch.ones(3, dtype=torch.bool)]
    both = Detections.cat([d[:2], d[2:]])
    assert torch.equal(both.boxes, d.boxes) and torch.equal(both.labels, d.labels)
    with pytest.raises(ValueError, match="class_names"):
        Detections.cat([d, Detections.empty(("Car",))])
    arrays = d.numpy()
    assert set(arrays) == {"boxes", "scores", "labels", "names"}
    assert arrays["boxes"].shape == (6, 7) and list(arrays["names"]) == [CLASSES[i % 3] for i in range(6)]
    assert d.cpu().boxes is not None and d.to("cpu").class_names == CLASSES


def test_detections_to_dataframe_matches_the_prediction_file_columns() -> None:
    pytest.importorskip("pandas")
    from fsd.eval.io import AV2_PRED_COLUMNS, WAYMO_PRED_COLUMNS

    d = make_dets(6)
    av2 = d.to_dataframe("av2", log_id="log", timestamp_ns=7)
    assert set(av2.columns) == set(AV2_PRED_COLUMNS)
    assert list(av2["category"]) == ["REGULAR_VEHICLE", "PEDESTRIAN", "BICYCLIST"] * 2
    np.testing.assert_allclose(av2[["tx_m", "ty_m", "tz_m"]].to_numpy(), d.boxes[:, :3].double().numpy())
    quat = yaw_to_quat(d.boxes[:, 6].double().numpy())
    np.testing.assert_allclose(av2[["qw", "qx", "qy", "qz"]].to_numpy(), quat)
    assert (av2["timestamp_ns"] == 7).all() and (av2["log_id"] == "log").all()
    waymo = d.to_dataframe("waymo", frame_id=3)
    assert set(waymo.columns) == set(WAYMO_PRED_COLUMNS) - {"overlap_with_nlz"}
    assert list(waymo["type"]) == [1, 2, 4] * 2
    np.testing.assert_allclose(waymo["heading"].to_numpy(), d.boxes[:, 6].double().numpy())
    # a class with no name in a convention is left out, as the writers leave it out
    odd = Detections(d.boxes[:2], d.scores[:2], torch.tensor([0, 1]), ("Vehicle", "Tree"))
    assert len(odd.to_dataframe("waymo")) == 1
    with pytest.raises(ValueError, match="style"):
        d.to_dataframe("kitti")  # type: ignore[arg-type]
