"""Breakdowns: length bins, emerging / existing recall, AV2 AP by range, against explicit references."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fsd.eval.av2 import evaluate_av2
from fsd.eval.breakdowns import av2_ap_by_range, emerging_mask, emerging_recall, vehicle_length_ap
from fsd.eval.io import Av2Table, WaymoTable, read_waymo_table
from fsd.eval.waymo import evaluate_waymo
from fsd.structures.se3 import yaw_to_quat


def test_single_length_bin_is_the_official_vehicle_ap(waymo_fixture: Path) -> None:
    gt = read_waymo_table(waymo_fixture / "ground_truths.parquet", "gt")
    pred = read_waymo_table(waymo_fixture / "predictions.parquet", "pred")
    full = vehicle_length_ap(gt, pred, bins=((0.0, float("inf")),))
    official = evaluate_waymo(gt, pred)
    for lv in (1, 2):
        ours, ref = (
            full[f"VEHICLE_LENGTH_[0, +inf)_LEVEL_{lv}"],
            official[f"OBJECT_TYPE_TYPE_VEHICLE_LEVEL_{lv}"],
        )
        assert ours.ap == pytest.approx(ref.ap, abs=1e-7) and ours.aph == pytest.approx(ref.aph, abs=1e-7)
    bins = vehicle_length_ap(gt, pred)
    assert set(bins) == {
        f"VEHICLE_LENGTH_{b}_LEVEL_{lv}"
        for b in ("[0, 4)", "[4, 8)", "[8, 12)", "[12, +inf)")
        for lv in (1, 2)
    }


def _separated_scene(rng: np.random.Generator, frames: int = 8) -> tuple[WaymoTable, WaymoTable, np.ndarray]:
    """Vehicles far apart (each prediction can only match its own object); lengths spread over the bins."""
    g_rows, p_rows, p_owner = [], [], []
    for f in range(frames):
        for i in range(10):
            length = float(rng.choice([3.5, 5.0, 9.0, 14.0]))
            x, y, yaw = 30.0 * i, 20.0 * (f % 3), rng.uniform(-np.pi, np.pi)
            g_rows.append((f, x, y, 0, length, 2.2, 2.0, yaw, 1, 0, int(rng.integers(1, 40))))
            for _ in range(int(rng.integers(0, 3))):
                p_rows.append(
                    (
                        f,
                        x + rng.normal(0, 0.3),
                        y + rng.normal(0, 0.3),
                        0,
                        length * rng.uniform(0.9, 1.1),
                        2.2,
                        2.0,
                        yaw + rng.normal(0, 0.3),
                        1,
                        rng.random(),
                        False,
                    )
                )
                p_owner.append(len(g_rows) - 1)
        for _ in range(4):  # false positives in empty space
            p_rows.append(
                (
                    f,
                    rng.uniform(0, 300),
                    -100.0,
                    0,
                    float(rng.choice([3.5, 5.0, 9.0, 14.0])),
                    2.2,
                    2.0,
                    0.0,
                    1,
                    rng.random(),
                    False,
                )
            )
            p_owner.append(-1)
    g, p = np.array(g_rows, dtype=float), np.array(p_rows, dtype=float)
    gt = WaymoTable(g[:, 0], g[:, 1:8], g[:, 8], difficulty=g[:, 9], num_points=g[:, 10])
    pred = WaymoTable(p[:, 0], p[:, 1:8], p[:, 8], score=p[:, 9], overlap_with_nlz=p[:, 10].astype(bool))
    return gt, pred, np.array(p_owner)


def _subset(t: WaymoTable, keep: np.ndarray) -> WaymoTable:
    opt = {
        k: getattr(t, k)[keep]
        for k in ("score", "overlap_with_nlz", "difficulty", "num_points")
        if getattr(t, k) is not None
    }
    return WaymoTable(t.frame_id[keep], t.boxes[keep], t.type[keep], **opt)


def test_length_bins_equal_filtered_evaluation_when_matches_are_unambiguous() -> None:
    """With separated objects the ignore rule equals: keep GT in the bin, drop predictions of GT outside it,
    keep unmatched predictions only when their own length is in the bin."""
    gt, pred, owner = _separated_scene(np.random.default_rng(0))
    ours = vehicle_length_ap(gt, pred)
    for lo, hi, name in ((0, 4, "[0, 4)"), (4, 8, "[4, 8)"), (8, 12, "[8, 12)"), (12, np.inf, "[12, +inf)")):
        g_in = (gt.boxes[:, 3] >= lo) & (gt.boxes[:, 3] < hi)
        p_len_in = (pred.boxes[:, 3] >= lo) & (pred.boxes[:, 3] < hi)
        # A prediction is matchable when its IoU with its owner passes 0.7; otherwise it is an unmatched one.
        from fsd.eval.waymo import prepare

        e = prepare(gt, pred).edges
        matchable = np.zeros(len(owner), bool)
        matchable[e.pred] = True
        keep_p = np.where(matchable, g_in[np.maximum(owner, 0)] & (owner >= 0), p_len_in)
        ref = evaluate_waymo(_subset(gt, g_in), _subset(pred, keep_p))["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
        got = ours[f"VEHICLE_LENGTH_{name}_LEVEL_2"]
        assert got.ap == pytest.approx(ref.ap, abs=1e-6) and got.aph == pytest.approx(ref.aph, abs=1e-6)


def test_emerging_mask_paper_and_k() -> None:
    # Sequence s: track a in frames 0..3 (existing), track b appears at frame 1 (emerging), c only at frame 3.
    track = np.array(["a", "a", "a", "a", "b", "b", "b", "c"])
    seq = np.array(["s"] * 8)
    ts = np.array([0, 1, 2, 3, 1, 2, 3, 3])
    assert emerging_mask(track, seq, ts).tolist() == [False] * 4 + [True] * 4
    assert emerging_mask(track, seq, ts, k=1).tolist() == [False] * 4 + [True, False, False, True]
    assert emerging_mask(track, seq, ts, k=2).tolist() == [False] * 4 + [True, True, False, True]
    # The same track id in another sequence is another object.
    assert emerging_mask(np.array(["a", "a"]), np.array(["s", "t"]), np.array([0, 5])).tolist() == [
        False,
        False,
    ]


def test_emerging_recall_counts() -> None:
    # Tracks over frames 0..3: "old" present from frame 0, "new" appears at frame 1, detected from frame 2.
    rows_g, rows_p, tracks = [], [], []
    for f in range(4):
        rows_g.append((f, 10.0, 0, 0, 4.5, 2, 1.6, 0.0, 1, 0, 50))
        tracks.append("old")
        rows_p.append((f, 10.0, 0, 0, 4.5, 2, 1.6, 0.0, 1, 0.9, False))
        if f >= 1:
            rows_g.append((f, 30.0, 5, 0, 4.5, 2, 1.6, 0.0, 1, 0, 50))
            tracks.append("new")
            if f >= 2:
                rows_p.append((f, 30.0, 5, 0, 4.5, 2, 1.6, 0.0, 1, 0.4 if f == 2 else 0.8, False))
    g, p = np.array(rows_g, float), np.array(rows_p, float)
    gt = WaymoTable(g[:, 0], g[:, 1:8], g[:, 8], difficulty=g[:, 9], num_points=g[:, 10])
    pred = WaymoTable(p[:, 0], p[:, 1:8], p[:, 8], score=p[:, 9], overlap_with_nlz=p[:, 10].astype(bool))
    seq = np.array(["s"] * len(tracks))
    r = emerging_recall(gt, pred, np.array(tracks), seq)
    assert (
        r["EMERGING_TYPE_VEHICLE"].recall == pytest.approx(2 / 3)
        and r["EMERGING_TYPE_VEHICLE"].num_objects == 3
    )
    assert r["EXISTING_TYPE_VEHICLE"].recall == 1.0 and r["EXISTING_TYPE_VEHICLE"].num_objects == 4
    assert emerging_recall(gt, pred, np.array(tracks), seq, score_cutoff=0.5)[
        "EMERGING_TYPE_VEHICLE"
    ].recall == (pytest.approx(1 / 3))
    r1 = emerging_recall(gt, pred, np.array(tracks), seq, k=1)
    assert r1["EMERGING_TYPE_VEHICLE"].recall == 0.0 and r1["EXISTING_TYPE_VEHICLE"].num_objects == 6
    with pytest.raises(ValueError, match="cutoff"):
        emerging_recall(gt, pred, np.array(tracks), seq, score_cutoff=0.555)


def _av2_scene(rng: np.random.Generator) -> tuple[Av2Table, Av2Table]:
    """Objects along +x out to 190 m (none near a bin edge); predictions near them plus stray FPs."""
    g, p = [], []
    for s in range(5):
        for i in range(40):
            x = 5.0 + 4.6 * i + rng.uniform(-0.5, 0.5)
            if min(abs(x - edge) for edge in (50.0, 100.0, 150.0)) < 6.0:
                continue  # away from the bin edges, so no assignment crosses a bin
            cat = "REGULAR_VEHICLE" if i % 2 else "PEDESTRIAN"
            g.append(("log", s, cat, x, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3, 5))
            for _ in range(int(rng.integers(0, 3))):
                p.append(
                    (
                        "log",
                        s,
                        cat,
                        x + rng.normal(0, 0.8),
                        rng.normal(0, 0.8),
                        0.0,
                        4.0,
                        2.0,
                        1.5,
                        0.3,
                        rng.random(),
                    )
                )
        xs = [r[3] for r in g if r[1] == s and r[2] == "REGULAR_VEHICLE"]
        for x in rng.choice(xs, 10):  # stray FPs 8 m aside: never TPs; their nearest GT is in their own bin
            p.append(
                (
                    "log",
                    s,
                    "REGULAR_VEHICLE",
                    x + rng.normal(0, 0.3),
                    8.0,
                    0.0,
                    4.0,
                    2.0,
                    1.5,
                    0.0,
                    rng.random(),
                )
            )

    def table(rows: list[tuple], extra: str) -> Av2Table:
        a = np.array(rows, dtype=object)
        kw = {extra: a[:, 10].astype(float if extra == "score" else int)}
        return Av2Table(
            a[:, 0].astype(str),
            a[:, 1].astype(int),
            a[:, 2].astype(str),
            a[:, 3:6].astype(float),
            a[:, 6:9].astype(float),
            yaw_to_quat(a[:, 9].astype(float)),
            **kw,
        )

    return table(g, "num_interior_pts"), table(p, "score")


def test_av2_range_bins() -> None:
    gt, pred = _av2_scene(np.random.default_rng(1))
    cats = ("REGULAR_VEHICLE", "PEDESTRIAN")
    one = av2_ap_by_range(gt, pred, bins=((0.0, 200.0),), categories=cats)["[0, 200)"]
    ref = evaluate_av2(gt, pred, categories=cats, max_range_m=200.0)
    for c in cats:
        assert one[c] == pytest.approx(ref[c].ap, abs=1e-12)
    bins = av2_ap_by_range(gt, pred, categories=cats)
    assert list(bins) == ["[0, 50)", "[50, 100)", "[100, 150)", "[150, 200)"]
    # No assignment crosses a bin edge, so each bin equals evaluating the in-bin ground truths with the
    # detections whose own centre is in the bin.
    for lo, hi in ((0, 50), (50, 100), (100, 150), (150, 200)):
        rg, rp = np.linalg.norm(gt.translation, axis=1), np.linalg.norm(pred.translation, axis=1)
        gk, pk = (rg >= lo) & (rg < hi), (rp >= lo) & (rp < hi)

        def sub(t: Av2Table, k: np.ndarray) -> Av2Table:
            return Av2Table(
                t.log_id[k],
                t.timestamp_ns[k],
                t.category[k],
                t.translation[k],
                t.dims[k],
                t.quat_wxyz[k],
                score=None if t.score is None else t.score[k],
                num_interior_pts=None if t.num_interior_pts is None else t.num_interior_pts[k],
            )

        ref_bin = evaluate_av2(sub(gt, gk), sub(pred, pk), categories=cats, max_range_m=200.0)
        for c in cats:
            assert bins[f"[{lo}, {hi})"][c] == pytest.approx(ref_bin[c].ap, abs=1e-12), (lo, c)


def test_vehicle_length_breakdown_from_frames() -> None:
    import torch

    from fsd.eval.breakdowns import vehicle_length_breakdown
    from fsd.structures.batch import Detections
    from fsd.structures.boxes import Boxes3D
    from fsd.structures.frame import Frame

    boxes = np.array(
        [[10, 0, 0, 4.5, 2, 1.6, 0.2], [30, 5, 0, 10.0, 2.5, 3.0, 1.0], [50, 0, 0, 0.9, 0.8, 1.7, 0]]
    )
    frame = Frame(
        points=np.zeros((0, 3), np.float32),
        timestamp_ns=0,
        boxes=Boxes3D(boxes),
        class_names=np.array(["VEHICLE", "VEHICLE", "PEDESTRIAN"]),
        num_interior_pts=np.full(3, 20),
    )
    det = Detections(
        torch.from_numpy(boxes[:2]).float(), torch.tensor([0.9, 0.8]), torch.tensor([0, 0]), ("VEHICLE",)
    )
    out = vehicle_length_breakdown([frame], [det])
    assert out["VEHICLE_LENGTH_[4, 8)_LEVEL_2"]["AP"] == pytest.approx(1.0, abs=1e-5)
    assert out["VEHICLE_LENGTH_[8, 12)_LEVEL_1"]["APH"] == pytest.approx(1.0, abs=1e-5)
    assert out["VEHICLE_LENGTH_[0, 4)_LEVEL_2"]["AP"] == 0.0
