"""``fsd metrics waymo|av2``: the file contract (columns in, JSON out, a table printed, clear errors)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest

from fsd.cli import main
from fsd.eval.av2 import evaluate_av2
from fsd.eval.io import Av2Table
from fsd.structures.classes import AV2_COMPETITION_CATEGORIES


def test_waymo_cli_on_the_fixture(
    waymo_fixture: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m" / "metrics.json"
    rc = main(
        [
            "metrics",
            "waymo",
            "--gt",
            str(waymo_fixture / "ground_truths.parquet"),
            "--pred",
            str(waymo_fixture / "predictions.parquet"),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    got = json.loads(out.read_text())
    expected = json.loads((waymo_fixture / "expected_metrics.json").read_text())
    assert list(got) == list(expected)
    for k, v in expected.items():
        assert set(got[k]) == {"AP", "APH"}
        assert abs(got[k]["AP"] - v["AP"]) < 5e-4 and abs(got[k]["APH"] - v["APH"]) < 5e-4
    printed = capsys.readouterr().out
    assert "VEHICLE" in printed and "[30, 50)" in printed and "MEAN (V, P, C)" in printed


def _av2_tables(av2_log: Path, tmp_path: Path) -> tuple[Path, Path]:
    ann = feather.read_table(av2_log / "annotations.feather")
    stamps = np.unique(ann.column("timestamp_ns").to_numpy())[:4]
    ann = ann.filter(pa.compute.is_in(ann.column("timestamp_ns"), pa.array(stamps)))
    gt = ann.drop(["track_uuid"]).append_column("log_id", pa.array([av2_log.name] * ann.num_rows))
    rng = np.random.default_rng(0)
    pred = gt.drop(["num_interior_pts"])
    tx = pred.column("tx_m").to_numpy() + rng.normal(0, 0.5, pred.num_rows)
    pred = pred.set_column(pred.column_names.index("tx_m"), "tx_m", pa.array(tx))
    pred = pred.append_column("score", pa.array(rng.random(pred.num_rows)))
    feather.write_feather(gt, tmp_path / "gt.feather")
    feather.write_feather(pred, tmp_path / "pred.feather")
    return tmp_path / "gt.feather", tmp_path / "pred.feather"


def test_av2_cli(av2_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt_path, pred_path = _av2_tables(av2_log, tmp_path)
    out = tmp_path / "metrics.json"
    assert (
        main(
            [
                "metrics",
                "av2",
                "--gt",
                str(gt_path),
                "--pred",
                str(pred_path),
                "--out",
                str(out),
                "--max-range",
                "50",
            ]
        )
        == 0
    )
    got = json.loads(out.read_text())
    assert list(got) == [*AV2_COMPETITION_CATEGORIES, "AVERAGE_METRICS"]
    ref = evaluate_av2(
        Av2Table.from_arrow(feather.read_table(gt_path), "gt"),
        Av2Table.from_arrow(feather.read_table(pred_path), "pred"),
        max_range_m=50.0,
    )
    for k, m in ref.items():
        assert got[k] == pytest.approx(m.to_json(), abs=1e-12)
    assert got["REGULAR_VEHICLE"]["AP"] > 0.3
    assert "REGULAR_VEHICLE" in capsys.readouterr().out


def test_cli_errors_name_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cols = {
        "frame_id": [0],
        "x": [1.0],
        "y": [0.0],
        "z": [0.0],
        "length": [4.0],
        "width": [2.0],
        "height": [1.5],
        "heading": [0.0],
        "type": [1],
    }
    pq.write_table(pa.table({**cols, "difficulty": [0]}), tmp_path / "gt.parquet")  # no num_points
    pq.write_table(pa.table({**cols, "score": [0.5], "overlap_with_nlz": [False]}), tmp_path / "pred.parquet")
    rc = main(
        [
            "metrics",
            "waymo",
            "--gt",
            str(tmp_path / "gt.parquet"),
            "--pred",
            str(tmp_path / "pred.parquet"),
            "--out",
            str(tmp_path / "m.json"),
        ]
    )
    assert rc == 2 and "num_points" in capsys.readouterr().err
    rc = main(
        [
            "metrics",
            "waymo",
            "--gt",
            str(tmp_path / "missing.parquet"),
            "--pred",
            str(tmp_path / "pred.parquet"),
            "--out",
            str(tmp_path / "m.json"),
        ]
    )
    assert rc == 2 and "missing.parquet" in capsys.readouterr().err
    pq.write_table(
        pa.table({**cols, "difficulty": [0], "num_points": [10], "type": [9]}), tmp_path / "bad.parquet"
    )
    rc = main(
        [
            "metrics",
            "waymo",
            "--gt",
            str(tmp_path / "bad.parquet"),
            "--pred",
            str(tmp_path / "pred.parquet"),
            "--out",
            str(tmp_path / "m.json"),
        ]
    )
    assert rc == 2 and "'type'" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


def test_av2_cli_bad_dataset_dir(av2_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt_path, pred_path = _av2_tables(av2_log, tmp_path)
    rc = main(
        [
            "metrics",
            "av2",
            "--gt",
            str(gt_path),
            "--pred",
            str(pred_path),
            "--out",
            str(tmp_path / "m.json"),
            "--dataset-dir",
            str(tmp_path / "nowhere"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "nowhere" in err


def test_markdown_report(waymo_fixture: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "metrics",
                "waymo",
                "--gt",
                str(waymo_fixture / "ground_truths.parquet"),
                "--pred",
                str(waymo_fixture / "predictions.parquet"),
                "--out",
                str(tmp_path / "m.json"),
                "--format",
                "markdown",
            ]
        )
        == 0
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| type | AP L1 | APH L1 | AP L2 | APH L2 |" and lines[1] == "|---|---|---|---|---|"
    assert any(line.startswith("| VEHICLE | 0.2097 | 0.1635 | 0.2068 | 0.1612 |") for line in lines)
