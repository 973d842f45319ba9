"""CLI smoke: fsd train / eval / predict / detect on a tiny synthetic dataset with the real FSD model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from _synthetic_data import write_tiny_dataset
from fsd.cli import main
from fsd.config import to_dict
from fsd.engine.checkpoint import load_checkpoint, save_checkpoint
from fsd.engine.config import load_run_config
from fsd.models.build import build_model


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("synthetic"), {"train": (3, 0), "val": (2, 7)})


@pytest.fixture(scope="module")
def trained(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run")
    rc = main(
        [
            "train",
            "small",
            "--data",
            str(tiny_data),
            "--out",
            str(run),
            "--set",
            "train.max_steps=2",
            "--set",
            "train.log_every=1",
            "--set",
            "data.copy_paste.sample_counts={Vehicle: 2, Pedestrian: 1}",
        ]
    )
    assert rc == 0
    return run / "last.pt"


def test_train_writes_checkpoint_and_resume_is_a_no_op_when_done(
    trained: Path, tiny_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = load_checkpoint(trained)
    assert state["step"] == 2
    assert state["config"]["data"]["root"] == str(tiny_data)
    assert (trained.parent / "config.yaml").exists()
    rc = main(
        [
            "train",
            "small",
            "--data",
            str(tiny_data),
            "--out",
            str(trained.parent),
            "--resume",
            "--set",
            "train.max_steps=2",
            "--set",
            "data.copy_paste.sample_counts={Vehicle: 2, Pedestrian: 1}",
        ]
    )
    assert rc == 0
    assert "trained 2 steps" in capsys.readouterr().out


def test_eval_writes_metrics_and_report(trained: Path, tiny_data: Path, tmp_path: Path) -> None:
    rc = main(["eval", "small", "--ckpt", str(trained), "--data", str(tiny_data), "--out", str(tmp_path)])
    assert rc == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["frames"] == 2 and metrics["gt_boxes"] > 0
    assert "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1" in metrics["waymo"]
    assert 0.0 <= metrics["waymo"]["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"]["AP"] <= 1.0
    assert "REGULAR_VEHICLE" in metrics["av2"] and "AVERAGE_METRICS" in metrics["av2"]
    report = (tmp_path / "report.md").read_text()
    assert "| VEHICLE |" in report and "AV2-style" in report


def test_predict_writes_the_metrics_cli_formats(trained: Path, tiny_data: Path, tmp_path: Path) -> None:
    from fsd.eval.io import AV2_PRED_COLUMNS, WAYMO_PRED_COLUMNS, read_av2_table, read_waymo_table

    pq, gt_pq = tmp_path / "preds.parquet", tmp_path / "gt.parquet"
    assert (
        main(
            [
                "predict",
                "small",
                "--ckpt",
                str(trained),
                "--data",
                str(tiny_data),
                "--out",
                str(pq),
                "--gt",
                str(gt_pq),
            ]
        )
        == 0
    )
    pred = read_waymo_table(pq, "pred")
    gt = read_waymo_table(gt_pq, "gt")
    assert len(gt) > 0 and set(np.unique(gt.frame_id)) <= {0, 1}
    import pyarrow.parquet as pqr

    assert tuple(pqr.read_table(pq).column_names) == WAYMO_PRED_COLUMNS
    assert pred.score is not None
    fe = tmp_path / "preds.feather"
    assert main(["predict", "small", "--ckpt", str(trained), "--data", str(tiny_data), "--out", str(fe)]) == 0
    import pyarrow.feather as feather

    assert tuple(feather.read_table(fe).column_names) == AV2_PRED_COLUMNS
    read_av2_table(fe, "pred")
    from fsd.data.waymo.submission import decode_objects

    sub = tmp_path / "submission.bin"
    assert (
        main(["predict", "small", "--ckpt", str(trained), "--data", str(tiny_data), "--out", str(sub)]) == 0
    )
    objects = decode_objects(sub.read_bytes())
    assert len(objects["score"]) == len(pred)
    assert (
        main(
            [
                "predict",
                "small",
                "--ckpt",
                str(trained),
                "--data",
                str(tiny_data),
                "--out",
                str(tmp_path / "p.txt"),
            ]
        )
        == 2
    )  # unknown extension: a one-line error


def test_detect_prints_boxes_and_writes_png(
    trained: Path, tiny_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = sorted((tiny_data / "val").glob("*/sensors/lidar/*.feather"))[0]
    png = tmp_path / "bev.png"
    assert main(["detect", "--ckpt", str(trained), str(sweep), "--out", str(png)]) == 0
    assert png.stat().st_size > 1000
    assert "class" in capsys.readouterr().out


def test_bad_input_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "small", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    assert "missing" in capsys.readouterr().err
    assert main(["eval", "small", "--ckpt", str(tmp_path / "none.pt"), "--data", str(tmp_path)]) == 2


def test_detect_on_real_av2_sweep_with_random_model(
    av2_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = load_run_config("small")
    torch.manual_seed(0)
    ckpt = save_checkpoint(
        tmp_path / "random.pt", {"model": build_model(cfg.model).state_dict(), "config": to_dict(cfg)}
    )
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    png = tmp_path / "real.png"
    assert main(["detect", "--ckpt", str(ckpt), str(sweep), "--out", str(png), "--score-threshold", "0"]) == 0
    out = capsys.readouterr().out
    assert "points" in out and png.exists()
    n_points = int(out.split(": ", 1)[1].split(" points")[0])
    assert n_points > 50_000


def test_train_init_starts_from_a_checkpoints_weights(
    trained: Path, tiny_data: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("INFO", logger="fsd.cli.train")
    args = ["train", "small", "--data", str(tiny_data), "--out", str(tmp_path), "--init", str(trained)]
    rc = main(args + ["--set", "train.max_steps=1", "--set", "data.copy_paste.sample_counts={Vehicle: 1}"])
    assert rc == 0
    assert "weights copied, 0 tensors left as initialised" in caplog.text
