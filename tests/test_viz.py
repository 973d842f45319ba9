"""BEV drawing (what lands on the axes), ``fsd viz`` and ``fsd info`` end to end."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from fsd.cli import main
from fsd.viz.bev import category_color, draw_bev
from test_readers import write_av2_log


def _axes() -> tuple[Figure, object]:
    fig = Figure(figsize=(4, 4), dpi=50)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _segments(ax: object) -> list[np.ndarray]:
    return [
        np.asarray(seg) for c in ax.collections if isinstance(c, LineCollection) for seg in c.get_segments()
    ]  # type: ignore[attr-defined]


def test_draw_bev_boxes_heading_marks_and_rings() -> None:
    fig, ax = _axes()
    pts = np.array([[10.0, 0.0, 0.5], [0.0, 5.0, 1.0], [-3.0, -3.0, 0.0]])
    gt = np.array([[10.0, 0.0, 0.5, 4.0, 2.0, 1.5, np.pi / 2]])  # facing +y
    pred = np.array([[0.0, 5.0, 1.0, 1.0, 1.0, 1.0, 0.0], [5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 0.0]])
    draw_bev(ax, pts, gt_boxes=gt, gt_names=["Car"], pred_boxes=pred, pred_scores=[0.9, 0.1],
             score_threshold=0.5, extent=20.0, range_rings=[5.0, 15.0])  # fmt: skip
    segs = _segments(ax)
    # GT: 1 outline + 1 heading; predictions: only the 0.9 one survives the threshold.
    assert len(segs) == 4
    heading = [s for s in segs if len(s) == 2]
    ends = sorted(tuple(np.round(s[1], 6)) for s in heading)
    assert (10.0, 2.0) in ends  # centre (10, 0) + l/2 along +y
    assert (0.5, 5.0) in ends  # the kept prediction faces +x
    outline = next(s for s in segs if len(s) == 5 and np.allclose(s.mean(0), [10.0, 0.4], atol=1.0))
    np.testing.assert_allclose(sorted(np.round(outline[:4, 0], 6)), [9, 9, 11, 11])  # width 2 along x
    radii = sorted(p.get_radius() for p in ax.patches if isinstance(p, Circle))
    assert radii == [5.0, 15.0]
    assert ax.get_xlim() == (-20.0, 20.0)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert (
        "GT Car (1)" in legend and "3 points" in legend and any("pred score >= 0.5 (1)" in t for t in legend)
    )


def test_draw_bev_label_colours_and_file_output(tmp_path: Path) -> None:
    fig, ax = _axes()
    pts = np.random.default_rng(0).uniform(-10, 10, (30, 3))
    labels = np.repeat([-1, 0, 2], 10)
    draw_bev(ax, pts, point_labels=labels, label_names=["residual", "unused", "skeleton"])
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"background (10 pts)", "residual (10 pts)", "skeleton (10 pts)"} <= set(legend)
    # Each label's scatter carries its palette colour.
    colours = {
        tuple(np.round(c.get_facecolors()[0], 4)) for c in ax.collections if len(c.get_offsets()) == 10
    }
    assert tuple(np.round(to_rgba(category_color(2)), 4)) in colours
    out = draw_bev(tmp_path / "sub" / "bev.png", pts, figsize=(4, 3), dpi=50)
    img = mpimg.imread(out)
    assert img.shape[:2] == (150, 200)
    # Empty input still renders.
    assert draw_bev(tmp_path / "empty.png", np.zeros((0, 3)), figsize=(2, 2), dpi=40).exists()


def test_draw_bev_rejects_bad_shapes() -> None:
    _, ax = _axes()
    with pytest.raises(ValueError, match="points must be"):
        draw_bev(ax, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="point_labels has 3 entries for 4 points"):
        draw_bev(ax, np.zeros((4, 3)), point_labels=np.zeros(3))
    with pytest.raises(ValueError, match="pred_scores"):
        draw_bev(ax, np.zeros((4, 3)), pred_boxes=np.zeros((2, 7)) + 1, pred_scores=[0.5])
    with pytest.raises(ValueError, match="boxes must be"):
        draw_bev(ax, np.zeros((4, 3)), gt_boxes=np.zeros((2, 5)))


T0, T1 = 1_000_000_000, 1_100_000_000  # 0.1 s apart


def _tiny_log(tmp_path: Path) -> Path:
    rng = np.random.default_rng(1)
    box = np.array([[5.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0], [-5.0, 5.0, 0.0, 1.0, 1.0, 2.0, 0.5]])
    sweeps = {}
    for ts, n_in in ((T0, 20), (T1, 30)):
        inside = np.c_[rng.uniform([3.2, -0.8, -0.8], [6.8, 0.8, 0.8], (n_in, 3)), np.full(n_in, 7.0)]
        outside = np.c_[rng.uniform([-30, -30, 0], [30, -10, 1], (40, 3)), np.full(40, 1.0)]
        sweeps[ts] = np.concatenate([inside, outside]).astype(np.float16).astype(np.float64)
    log = write_av2_log(tmp_path / "val" / "log_x", sweeps, {ts: box for ts in sweeps})
    # write_av2_log stores zeros for num_interior_pts: put the true counts in (box 0 holds the inside points).
    table = feather.read_table(log / "annotations.feather")
    counts = pa.array(np.array([20, 0, 30, 0], dtype=np.int64))
    table = table.set_column(table.schema.get_field_index("num_interior_pts"), "num_interior_pts", counts)
    feather.write_feather(table, log / "annotations.feather")
    return log


def test_fsd_info_json_and_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = _tiny_log(tmp_path)
    assert main(["info", str(tmp_path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["layout"] == "av2" and d["num_logs"] == 1 and d["num_sweeps"] == 2 and d["num_boxes"] == 4
    assert d["points_per_sweep"] == {"min": 60, "median": 65.0, "mean": 65.0, "max": 70}
    veh = d["classes"]["REGULAR_VEHICLE"]
    assert (
        veh["boxes"] == 2 and veh["points_min"] == 20 and veh["points_max"] == 30 and veh["empty_boxes"] == 0
    )
    assert d["classes"]["PEDESTRIAN"]["empty_boxes"] == 2
    assert d["logs"][0]["log_id"] == "log_x" and d["logs"][0]["duration_s"] == pytest.approx(0.1)
    assert main(["info", str(log), "--max-sweeps", "1"]) == 0
    text = capsys.readouterr().out
    assert "sweeps: 2 (scanned 1)" in text and "REGULAR_VEHICLE" in text and "log_x" in text
    assert main(["info", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


def test_fsd_info_logs_progress(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import fsd.cli.info as info

    _tiny_log(tmp_path)
    monkeypatch.setattr(info, "PROGRESS_EVERY_S", 0.0)
    with caplog.at_level(logging.INFO, logger="fsd.cli.info"):
        summary = info.summarize(tmp_path).to_dict()
    assert summary["sweeps_scanned"] == 2
    assert "scanned 1/2 sweeps (log 1/1" in caplog.text and "scanned 2/2 sweeps" in caplog.text


def test_fsd_info_real_data(av2_log: Path, kitti_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(av2_log), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (
        d["num_boxes"] == 162
        and d["points_per_sweep"]["min"] == 99_229
        and d["points_per_sweep"]["max"] == 99_466
    )
    assert main(["info", str(kitti_root), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["num_sweeps"] == 6 and d["num_boxes"] == 10 and d["classes"]["Car"]["boxes"] == 5


def test_fsd_viz_with_predictions_and_labels(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = _tiny_log(tmp_path)
    pred = tmp_path / "pred.feather"
    feather.write_feather(
        pa.table(
            {
                "log_id": ["log_x", "log_x", "other"], "timestamp_ns": [T1, T0, T1],
                "category": ["REGULAR_VEHICLE"] * 3, "tx_m": [5.0, 1.0, 1.0], "ty_m": [0.2, 0.0, 0.0],
                "tz_m": [0.0] * 3, "length_m": [4.0] * 3, "width_m": [2.0] * 3, "height_m": [2.0] * 3,
                "qw": [1.0] * 3, "qx": [0.0] * 3, "qy": [0.0] * 3, "qz": [0.0] * 3, "score": [0.8, 0.9, 0.9],
            }
        ),
        pred,
    )  # fmt: skip
    out = tmp_path / "bev.png"
    args = [
        "viz",
        str(log),
        "--timestamp",
        str(T1),
        "--pred",
        str(pred),
        "--color",
        "label",
        "--out",
        str(out),
    ]
    assert main([*args, "--dpi", "40"]) == 0
    assert "70 points, 2 GT boxes, 1 predictions" in capsys.readouterr().out
    assert mpimg.imread(out).shape[0] > 100
    assert main([*args, "--dpi", "40"]) == 2  # the image is there: not replaced without --overwrite
    assert "--overwrite" in capsys.readouterr().err
    feather.write_feather(feather.read_table(pred).drop_columns(["score"]), pred)
    assert main([*args, "--dpi", "40", "--overwrite"]) == 2
    assert "missing column 'score'" in capsys.readouterr().err
    assert main(["viz", str(log), "--timestamp", "999", "--out", str(out), "--overwrite"]) == 2
    assert "999" in capsys.readouterr().err


def test_fsd_viz_real_sweep(av2_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "av2.png"
    assert main(["viz", str(av2_log), "--index", "1", "--range", "40", "--dpi", "40", "--out", str(out)]) == 0
    assert "99466 points, 81 GT boxes" in capsys.readouterr().out and out.exists()
