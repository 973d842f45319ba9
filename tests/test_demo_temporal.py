"""`fsd demo-temporal`: the stream's kept inputs, BEV point layers, the command end to end (untrained)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from fsd.structures import Detections, Frame, PointBatch, make_se3
from fsd.temporal.stream import Stream, StreamConfig
from fsd.temporal.super_sparse import TimedPoints, build_super_sparse_input
from fsd.viz.bev import PointLayer, draw_bev

torch.set_num_threads(1)

CAR = np.array([[12.0, 4.0, 0.75, 4.0, 2.0, 1.5, 0.0]])


class _FixedBox:
    """A detector that always predicts one box (ego frame) with score 0.9."""

    def predict(self, batch: PointBatch) -> list[Detections]:
        box = torch.tensor(CAR, dtype=torch.float32)
        return [Detections(box, torch.tensor([0.9]), torch.zeros(1, dtype=torch.long), ("Vehicle",))]


def _toy_frames(n: int) -> list[Frame]:
    """A static world seen from an ego moving 1 m per sweep, plus points of a car at CAR (ego frame)."""
    rng = np.random.default_rng(0)
    world = rng.uniform([-40, -40, -1], [40, 40, 2], (20_000, 3))
    frames = []
    for t in range(n):
        pose = make_se3(np.eye(3), np.array([float(t), 0.0, 0.0]))
        ego = world - pose[:3, 3]
        car = CAR[0, :3] + rng.uniform([-2, -1, -0.75], [2, 1, 0.75], (300, 3))
        pts = np.concatenate([ego, car])
        pts = np.concatenate([pts, rng.random((len(pts), 1))], 1).astype(np.float32)
        frames.append(Frame(pts, t * 100_000_000, pose, channels=("x", "y", "z", "intensity"), log_id="toy"))
    return frames


def test_stream_keep_inputs_splits_the_super_sparse_input() -> None:
    frames = _toy_frames(4)
    cfg = StreamConfig(base_frames=2, skeleton_frames=2, max_age=2, min_points=0)
    plain = Stream(_FixedBox(), _FixedBox(), cfg)
    kept = Stream(_FixedBox(), _FixedBox(), cfg, keep_inputs=True)
    prev_residual = torch.zeros((0, 4))
    for i, f in enumerate(frames):
        a, b = plain.step(f), kept.step(f)
        # Keeping inputs changes nothing else.
        assert (a.num_input_points, a.num_residual_points) == (b.num_input_points, b.num_residual_points)
        assert a.super_sparse is None and a.skeleton_points is None
        assert b.skeleton_points is not None
        # Skeleton points sampled this step: raw points (own frame) inside the box enlarged by 1 m on every
        # side (the release's enlarged_box(1.0)), at most 128.
        sk = b.skeleton_points.numpy()
        assert 0 < len(sk) <= 128
        assert (np.abs(sk[:, :2] - CAR[0, :2]) <= CAR[0, 3:5] / 2 + 1.0 + 1e-5).all()
        if i == 0:
            assert b.is_seed and b.super_sparse is None
            with pytest.raises(ValueError, match="no FSD\\+\\+ input"):
                b.input_parts()
            continue
        parts = b.input_parts()
        assert b.super_sparse is not None
        assert torch.equal(torch.cat(list(parts.values())), b.super_sparse.points)
        assert len(parts["residual"]) == b.num_residual_points
        assert sum(len(p) for p in parts.values()) == b.num_input_points
        # Time channel: 0 for this sweep's residual points, the past offsets (s) for the rest.
        assert (parts["residual"][:, -1] == 0).all()
        past_offsets = [-0.1 * k for k in range(min(i, 2), 0, -1)]
        assert np.allclose(np.unique(parts["skeleton"][:, -1].numpy()), past_offsets)
        assert len(parts["past_residual"]) == (0 if i == 1 else len(prev_residual))
        # The residual part equals the residual points of the current sweep against the base sweeps.
        now = TimedPoints(torch.from_numpy(f.points), f.city_T_ego, f.timestamp_ns)
        bases = [
            TimedPoints(torch.from_numpy(g.points[:, :3]), g.city_T_ego, g.timestamp_ns)
            for g in frames[max(0, i - 2) : i][::-1]
        ]
        ref = build_super_sparse_input(now, bases, [], [], cfg.cell_size, 0)
        assert torch.equal(parts["residual"][:, :-1], ref.residual)
        prev_residual = ref.residual


def test_draw_bev_point_layers_and_box_colours(tmp_path: Path) -> None:
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    pts = np.zeros((10, 3))
    red = np.array([[1.0, 2.0, 0.0], [3.0, 4.0, 0.0]])
    blue = np.array([[-1.0, -2.0, 0.0]])
    draw_bev(
        ax,
        pts,
        layers=[PointLayer(red, "#ff0000", "residual"), PointLayer(blue, "#0000ff", "skeleton", size=3.0)],
        gt_boxes=CAR,
        gt_names=["Vehicle"],
        pred_boxes=CAR,
        pred_scores=[1.0],
        gt_color="#00ff00",
        pred_color="#ffff00",
    )
    offsets = [c.get_offsets() for c in ax.collections if hasattr(c, "get_offsets")]
    assert any(np.array_equal(np.asarray(o), red[:, :2]) for o in offsets)
    assert any(np.array_equal(np.asarray(o), blue[:, :2]) for o in offsets)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "residual (2 pts)" in labels and "skeleton (1 pts)" in labels
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    colours = {tuple(np.round(c.get_edgecolor()[0][:3], 3)) for c in lines}
    assert colours == {(0.0, 1.0, 0.0), (1.0, 1.0, 0.0)}
    # Defaults unchanged: predictions (1, 0.3, 0.3), no extra legend rows.
    ax2 = fig.add_subplot(2, 1, 2)
    draw_bev(ax2, pts, pred_boxes=CAR, pred_scores=[1.0])
    pred = [c for c in ax2.collections if isinstance(c, LineCollection)]
    assert pred and all(np.allclose(c.get_edgecolor()[0][:3], (1.0, 0.3, 0.3)) for c in pred)
    assert len(ax2.get_legend().get_texts()) == 2
    with pytest.raises(ValueError, match="layer 'bad'"):
        draw_bev(ax2, pts, layers=[PointLayer(np.zeros(3), "red", "bad")])


def test_demo_temporal_end_to_end_untrained(tmp_path: Path) -> None:
    from fsd.cli import main
    from fsd.config import to_dict
    from fsd.engine.checkpoint import build_model, save_checkpoint
    from fsd.engine.config import load_run_config

    cfg = load_run_config("small")
    torch.manual_seed(0)
    ckpt = save_checkpoint(
        tmp_path / "untrained.pt", {"model": build_model(cfg).state_dict(), "config": to_dict(cfg), "step": 0}
    )
    out = tmp_path / "demo"
    args = ["demo-temporal", "--ckpt", str(ckpt), "--out", str(out), "--frames", "3", "--range", "20"]
    assert main([*args, "--threads", "1", "--workers", "1", "--images", "1", "--set", "max_age=1"]) == 0
    report = (out / "report.md").read_text()
    assert "FSD++ stream" in report and "single-frame FSD" in report and "max age M = 1" in report
    assert "## The paper's claims: what this run shows" in report and "FSD_6f" in report
    assert f"given with --ckpt ({ckpt})" in report
    assert (out / "bev_0.png").stat().st_size > 10_000 and "![bev_0](bev_0.png)" in report
    result = json.loads((out / "demo_temporal.json").read_text())
    rows = result["frames"]
    assert [r["seed"] for r in rows] == [True, False, False]
    for r in rows[1:]:
        assert 0 < r["residual_ratio"] < 1
        assert sum(r["input_parts"].values()) == r["input_points"]
        assert r["input_parts"]["past_residual"] == 0  # max age 1
        assert {"input", "detector", "skeleton", "total"} <= set(r["latency_ms"])
        # FSD_6f: this sweep and the ones before it (at most 5), concatenated.
        assert r["fsd6f_input_points"] > r["raw_points"] and r["fsd6f_latency_ms"] > 0
    summary = result["summary"]
    assert {"median_input_ratio", "median_latency_ms", "median_fsd_latency_ms"} <= set(summary)
    assert summary["sensor"] == "waymo" and len(summary["claims"]) == 4
    # Bad input: a clear error naming the flag.
    assert main([*args[:-4], "--frames", "1"]) == 2


def test_demo_temporal_with_an_fsdpp_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fsd.cli import main
    from fsd.config import to_dict
    from fsd.engine.checkpoint import build_model, save_checkpoint
    from fsd.engine.config import load_run_config

    def untrained(name: str, overrides: list[str]) -> Path:
        cfg = load_run_config("small", overrides)
        torch.manual_seed(0)
        state = {"model": build_model(cfg).state_dict(), "config": to_dict(cfg), "step": 0}
        return save_checkpoint(tmp_path / name, state)

    fsd = untrained("fsd.pt", [])
    fsdpp = untrained("fsdpp.pt", ["model.point_channels=[x, y, z, intensity, time]", "temporal.input=fsdpp"])
    out = tmp_path / "demo"
    common = ["--out", str(out), "--frames", "2", "--range", "20", "--threads", "1", "--workers", "1"]
    assert main(["demo-temporal", "--ckpt", str(fsd), "--fsdpp-ckpt", str(fsdpp), *common]) == 0
    report = (out / "report.md").read_text()
    assert f"FSD++ model `{fsdpp}`" in report and (out / "bev_0.png").is_file()
    # An FSD++ model cannot be the seed detector.
    capsys.readouterr()
    assert main(["demo-temporal", "--ckpt", str(fsdpp), *common]) == 2
    assert "time channel cannot seed the stream" in capsys.readouterr().err
