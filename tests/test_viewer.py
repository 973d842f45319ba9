"""`fsd view` / `detect --rrd` / `stream --rrd`: recordings reopened with rerun's own reader (rerun.chunk)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest
import torch

from _synthetic_data import write_tiny_dataset
from fsd.cli import main
from fsd.config import to_dict
from fsd.data import open_log
from fsd.engine.checkpoint import build_model, save_checkpoint
from fsd.engine.config import load_run_config
from fsd.structures.se3 import yaw_to_quat

pytest.importorskip(
    "rerun", reason="rerun-sdk (the viewer extra) is not installed: pip install 'fsd[viewer]'"
)

from fsd.viz.recording import ENTITIES, read_recording  # noqa: E402


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synthetic")
    return write_tiny_dataset(root, {"val": (4, 3)}, vehicles=6, pedestrians=3, cyclists=1) / "val"


def _predictions_from_gt(log_dir: Path, out: Path) -> tuple[Path, list[int]]:
    """An AV2 predictions feather: every GT box of the log with score 0.9, plus one 0.05 box per sweep."""
    rows: dict[str, list] = {
        k: []
        for k in ("log_id", "timestamp_ns", "category", "tx_m", "ty_m", "tz_m", "length_m", "width_m",
                  "height_m", "qw", "qx", "qy", "qz", "score")
    }  # fmt: skip
    seq = open_log(log_dir)
    counts = []
    for frame in seq:
        b = frame.boxes.tensor
        q = yaw_to_quat(b[:, 6])
        for i in range(len(b) + 1):
            box, quat, score = (
                (b[i], q[i], 0.9) if i < len(b) else (np.array([1, 1, 1, 4, 2, 1.5, 0.0]), [1, 0, 0, 0], 0.05)
            )
            for k, v in zip(("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m"), box[:6]):
                rows[k].append(float(v))
            for k, v in zip(("qw", "qx", "qy", "qz"), quat):
                rows[k].append(float(v))
            rows["log_id"].append(seq.log_id)
            rows["timestamp_ns"].append(frame.timestamp_ns)
            rows["category"].append(str(frame.class_names[i]) if i < len(b) else "REGULAR_VEHICLE")
            rows["score"].append(score)
        counts.append(len(b))
    feather.write_feather(pa.table(rows), str(out))
    return out, counts


def _expected(log_dir: Path) -> tuple[list[int], list[int], list[int]]:
    seq = open_log(log_dir)
    frames = list(seq)
    return [f.num_points for f in frames], [len(f.boxes) for f in frames], list(seq.timestamps_ns)


@pytest.mark.parametrize("which", ["real_av2", "synthetic"])
def test_view_recording_holds_every_sweep_points_and_boxes(
    which: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    log_dir = request.getfixturevalue("av2_log") if which == "real_av2" else next(
        request.getfixturevalue("synthetic_log").iterdir()
    )  # fmt: skip
    pred, pred_counts = _predictions_from_gt(log_dir, tmp_path / "pred.feather")
    out = tmp_path / "log.rrd"
    assert (
        main(["view", str(log_dir), "--pred", str(pred), "--out", str(out), "--color-by", "intensity"]) == 0
    )
    points, boxes, stamps = _expected(log_dir)
    if which == "real_av2":
        assert points == [99_229, 99_466] and boxes == [81, 81]
    summary = read_recording(out)
    assert summary.counts(ENTITIES["points"]) == points
    assert summary.counts(ENTITIES["gt_boxes"]) == boxes
    assert summary.counts(ENTITIES["pred_boxes"]) == pred_counts  # the 0.05 boxes are under the threshold
    assert len(summary.counts(ENTITIES["ego"])) == len(stamps)
    assert summary.counts(ENTITIES["trajectory"]) == [1] * len(stamps)
    for entity in ("points", "gt_boxes", "pred_boxes", "ego"):
        assert summary.timestamps_ns[ENTITIES[entity]] == stamps
    assert not list(tmp_path.glob(".log.rrd.*"))  # the temporary file was renamed onto log.rrd


def test_view_of_a_custom_root_and_bad_inputs(
    synthetic_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fsd.data.convert import convert_dataset

    convert_dataset(synthetic_log, "custom", tmp_path / "custom")
    out = tmp_path / "custom.rrd"
    assert main(["view", str(tmp_path / "custom"), "--out", str(out), "--max-sweeps", "2"]) == 0
    points, boxes, _ = _expected(next(synthetic_log.iterdir()))
    summary = read_recording(out)
    assert summary.counts(ENTITIES["points"]) == points[:2]
    assert summary.counts(ENTITIES["gt_boxes"]) == boxes[:2]
    capsys.readouterr()
    assert main(["view", str(tmp_path / "missing"), "--out", str(tmp_path / "m.rrd")]) == 2
    assert (
        capsys.readouterr().err.strip() == f"fsd view: error: dataset path not found: {tmp_path / 'missing'}"
    )
    assert main(["view", str(tmp_path / "custom"), "--out", str(out)]) == 2  # exists: never overwritten
    assert "exists" in capsys.readouterr().err
    again = ["view", str(tmp_path / "custom"), "--out", str(out), "--max-sweeps", "1", "--overwrite"]
    assert main(again) == 0
    assert read_recording(out).counts(ENTITIES["points"]) == points[:1]


def test_missing_rerun_is_one_line_naming_what_to_install(
    synthetic_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now fails as if it were not installed
    assert main(["view", str(synthetic_log), "--out", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rerun-sdk" in err[0] and "pip install 'fsd[viewer]'" in err[0]
    assert not (tmp_path / "x.rrd").exists()


def _random_checkpoints(tmp_path: Path) -> tuple[Path, Path, list[str]]:
    temporal = ["--set", "temporal.stream.base_frames=2", "--set", "temporal.stream.skeleton_frames=2",
                "--set", "temporal.stream.skeleton_score_threshold=0.0"]  # fmt: skip
    torch.manual_seed(0)
    cfg = load_run_config("small")
    fsd = save_checkpoint(
        tmp_path / "fsd.pt", {"model": build_model(cfg.model).state_dict(), "config": to_dict(cfg)}
    )
    cfg_pp = load_run_config("small", ["model.point_channels=[x, y, z, intensity, time]"])
    fsdpp = save_checkpoint(
        tmp_path / "fsdpp.pt", {"model": build_model(cfg_pp.model).state_dict(), "config": to_dict(cfg_pp)}
    )
    return fsd, fsdpp, temporal


def test_stream_rrd_holds_residual_skeleton_and_seeds(synthetic_log: Path, tmp_path: Path) -> None:
    fsd, fsdpp, temporal = _random_checkpoints(tmp_path)
    rrd = tmp_path / "stream.rrd"
    args = ["stream", "small", "--ckpt", str(fsdpp), "--seed-ckpt", str(fsd), str(synthetic_log)]
    parts = tmp_path / "parts"
    rc = main(
        [*args, "--rrd", str(rrd), "--parts-out", str(parts), "--stats", str(tmp_path / "s.jsonl"), *temporal]
    )
    assert rc == 0
    stats = [json.loads(line) for line in (tmp_path / "s.jsonl").read_text().splitlines()]
    summary = read_recording(rrd)
    assert summary.counts(ENTITIES["pred_boxes"]) == [s["detections"] for s in stats]
    residual = summary.counts(ENTITIES["residual"])
    skeleton = summary.counts(ENTITIES["skeleton"])
    seeds = summary.counts(ENTITIES["seeds"])
    assert len(residual) == len(skeleton) == len(seeds) == len(stats) == 4
    assert (
        stats[0]["seed"] and residual[0] == 0 and skeleton[0] == 0
    )  # a seed step: the raw sweep was the input
    for s, r, k in zip(stats[1:], residual[1:], skeleton[1:]):
        assert 0 < r and r + k <= s["input_points"]
    # the current step's residual is its residual ratio of the raw sweep (the rest: previous residuals)
    assert residual[1] == round(stats[1]["residual_ratio"] * stats[1]["raw_points"])
    assert all(n <= d for n, d in zip(seeds, summary.counts(ENTITIES["pred_boxes"])))
    # the saved parts drawn by fsd view --stream-out are the same as the stream's own recording
    log_dir = next(synthetic_log.iterdir())
    assert main(["view", str(log_dir), "--stream-out", str(parts), "--out", str(tmp_path / "view.rrd")]) == 0
    view = read_recording(tmp_path / "view.rrd")
    for part in ("residual", "skeleton", "seeds"):
        assert view.counts(ENTITIES[part]) == summary.counts(ENTITIES[part])
    assert main(["view", str(log_dir), "--stream-out", str(tmp_path), "--out", str(tmp_path / "v2.rrd")]) == 2
    # a second run refuses the recording and the log's parts folder; with --overwrite it replaces both, and
    # steps of the earlier run that this one does not write are gone (they would mix into fsd view)
    again = [*args, "--rrd", str(rrd), "--parts-out", str(parts), "--stats", str(tmp_path / "s2.jsonl")]
    again += temporal
    assert main(again) == 2
    stale = parts / log_dir.name / "1.npz"
    stale.write_bytes(b"")
    assert main([*again, "--overwrite"]) == 0
    assert not stale.exists() and len(list((parts / log_dir.name).glob("*.npz"))) == len(stats)
    assert read_recording(rrd).counts(ENTITIES["residual"]) == residual


def test_detect_rrd_on_a_pcd_sweep(av2_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fsd.data.point_files import read_points

    fsd, _, _ = _random_checkpoints(tmp_path)
    points, _ = read_points(
        sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0], ("x", "y", "z", "intensity")
    )
    points = points[np.linalg.norm(points[:, :2], axis=1) < 30]  # cropped: a small test
    pcd = tmp_path / "sweep.pcd"
    header = (
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nPOINTS {len(points)}\nDATA binary\n"
    )
    pcd.write_bytes(header.encode() + points.astype("<f4").tobytes())
    rrd = tmp_path / "detect.rrd"
    rc = main(["detect", "--ckpt", str(fsd), str(pcd), "--out", str(tmp_path / "d.png"), "--rrd", str(rrd),
               "--score-threshold", "0"])  # fmt: skip
    assert rc == 0
    n_boxes = int(capsys.readouterr().out.split(" points, ")[1].split(" boxes")[0])
    summary = read_recording(rrd)
    assert summary.counts(ENTITIES["points"]) == [len(points)]
    assert summary.counts(ENTITIES["pred_boxes"]) == [n_boxes]


class _GroundTruthDetector:
    """Returns the current sweep's GT boxes as detections (score 0.9): an FSD++ run with seeds to draw."""

    def __init__(self) -> None:
        self.frame = None

    def predict(self, batch: object) -> list:
        from fsd.structures import Detections

        boxes = torch.as_tensor(self.frame.boxes.tensor[:, :7], dtype=torch.float32)
        k = len(boxes)
        return [
            Detections(boxes, torch.full((k,), 0.9), torch.zeros(k, dtype=torch.long), ("REGULAR_VEHICLE",))
        ]


def test_stream_parts_in_the_recording_are_the_streams_own(synthetic_log: Path, tmp_path: Path) -> None:
    from fsd.temporal.skeleton import select_seed_boxes
    from fsd.temporal.stream import Stream, StreamConfig
    from fsd.viz.recording import Recording, ScoredBoxes
    from fsd.viz.stream_parts import StreamParts

    detector = _GroundTruthDetector()
    cfg = StreamConfig(base_frames=2, skeleton_frames=2)
    stream = Stream(detector, detector, cfg, keep_inputs=True)
    rec = Recording(tmp_path / "parts.rrd")
    expected: dict[str, list[int]] = {"residual": [], "skeleton": [], "seeds": []}
    for frame in open_log(next(synthetic_log.iterdir())):
        detector.frame = frame
        out = stream.step(frame)
        step_parts = out.parts(cfg)
        rec.log_frame(frame, ScoredBoxes.from_detections(out.detections), step_parts)
        back = StreamParts.load(step_parts.save(tmp_path / "parts" / f"{frame.timestamp_ns}.npz"))
        np.testing.assert_array_equal(back.residual, step_parts.residual)
        np.testing.assert_array_equal(back.skeleton, step_parts.skeleton)
        np.testing.assert_array_equal(back.seeds.tensor, step_parts.seeds.tensor)
        parts = out.input_parts() if out.super_sparse is not None else None
        expected["residual"].append(
            0 if parts is None else len(parts["residual"]) + len(parts["past_residual"])
        )
        expected["skeleton"].append(0 if parts is None else len(parts["skeleton"]))
        d = out.detections
        seeds = select_seed_boxes(
            d.boxes, d.scores, d.labels, cfg.skeleton_score_threshold, cfg.skeleton_nms_iou
        )
        expected["seeds"].append(len(seeds))
    rec.close()
    summary = read_recording(tmp_path / "parts.rrd")
    for part, counts in expected.items():
        assert summary.counts(ENTITIES[part]) == counts
    assert min(expected["skeleton"][1:]) > 0 and min(expected["seeds"]) > 0  # every part is drawn
