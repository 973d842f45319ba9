"""The large-vehicle study's log bootstrap (benchmarks/large_vehicles.py) against direct evaluation."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from fsd.eval.breakdowns import vehicle_length_breakdown  # noqa: E402
from fsd.structures import Boxes3D, Detections, Frame  # noqa: E402
from large_vehicles import bootstrap_length_ap, bootstrap_pairs, centre_recall  # noqa: E402

NAMES = ("Vehicle", "Pedestrian", "Cyclist")
BINS = ["[0, 4)", "[4, 8)", "[8, 12)", "[12, +inf)"]


def _frame(lengths: list[float], rng: np.random.Generator) -> Frame:
    n = len(lengths)
    boxes = np.zeros((n, 7))
    boxes[:, 0] = np.arange(n) * 25.0
    boxes[:, 3], boxes[:, 4], boxes[:, 5] = lengths, 2.0, 2.0
    return Frame(
        points=rng.normal(size=(10, 3)).astype(np.float32),
        boxes=Boxes3D(boxes),
        class_names=np.array(["Vehicle"] * n),
        num_interior_pts=np.full(n, 50, np.int64),
        timestamp_ns=0,
    )


def _dets(frame: Frame, shift_m: float, keep: np.ndarray) -> Detections:
    b = torch.as_tensor(frame.boxes.tensor[keep][:, :7], dtype=torch.float32).clone()
    b[:, 0] += shift_m
    return Detections(b, torch.linspace(0.9, 0.5, len(b)), torch.zeros(len(b), dtype=torch.long), NAMES)


@pytest.fixture
def logs() -> list[Frame]:
    rng = np.random.default_rng(0)
    return [_frame([3.0, 6.0, 10.0, 14.0], rng) for _ in range(4 * 2)]  # 4 logs x 2 frames


def test_draws_equal_direct_evaluation_of_the_drawn_logs(logs: list[Frame]) -> None:
    # Detections miss a different vehicle in each log, so draws differ.
    dets = [_dets(f, 0.0, np.arange(4) != (i // 2)) for i, f in enumerate(logs)]
    out = bootstrap_length_ap(logs, dets, frames_per_log=2, resamples=5, seed=3)
    draws = np.random.default_rng(3).integers(0, 4, size=(5, 4))
    for k, draw in enumerate(draws):
        idx = [int(log) * 2 + j for log in draw for j in range(2)]
        ref = vehicle_length_breakdown([logs[i] for i in idx], [dets[i] for i in idx])
        for b in BINS:
            assert out[b][k] == pytest.approx(ref[f"VEHICLE_LENGTH_{b}_LEVEL_2"]["AP"])
    assert len({tuple(out[b]) for b in BINS}) > 1


def test_pairs_are_paired_and_say_when_an_order_is_clear(logs: list[Frame]) -> None:
    exact = [_dets(f, 0.0, np.ones(4, bool)) for f in logs]
    off = [
        _dets(f, 1.0, np.ones(4, bool)) for f in logs
    ]  # 1 m off along the length: IoU below 0.7 on short ones
    a = bootstrap_length_ap(logs, exact, 2, 20)
    b = bootstrap_length_ap(logs, off, 2, 20)
    runs = [
        ("FSD", 0, {"bootstrap_length_ap": a}),
        ("CenterPoint", 0, {"bootstrap_length_ap": b}),
        ("FSD", 1, {"bootstrap_length_ap": a}),
        ("CenterPoint", 1, {"bootstrap_length_ap": b}),
    ]
    table = bootstrap_pairs(runs, BINS)
    row = next(r for r in table.splitlines() if r.startswith("| FSD - CenterPoint | [0, 4)"))
    assert row.endswith("| yes, FSD ahead |") and "100%" in row
    # A model against itself: every paired difference is 0, so no order is clear.
    same = bootstrap_pairs(
        [("FSD", 0, {"bootstrap_length_ap": a}), ("CenterPoint", 0, {"bootstrap_length_ap": a})], BINS
    )
    assert all(r.endswith("| no |") for r in same.splitlines() if r.startswith("| FSD - CenterPoint"))
    assert "+0.000 [+0.000, +0.000] 0%" in same


def test_bad_log_split_is_refused(logs: list[Frame]) -> None:
    dets = [_dets(f, 0.0, np.ones(4, bool)) for f in logs]
    with pytest.raises(ValueError, match="not 3 per log"):
        bootstrap_length_ap(logs, dets, frames_per_log=3, resamples=2)


def test_split_and_short_detections_of_a_long_vehicle() -> None:
    rng = np.random.default_rng(0)
    f = _frame([14.0], rng)  # one 14 m vehicle at the origin, heading 0
    exact = _dets(f, 0.0, np.ones(1, bool))
    halves = torch.tensor([[-3.5, 0.0, 0.0, 7.0, 2.0, 2.0, 0.0], [3.5, 0.0, 0.0, 7.0, 2.0, 2.0, 0.0]])
    parts = Detections(halves, torch.tensor([0.9, 0.8]), torch.zeros(2, dtype=torch.long), NAMES)
    assert centre_recall([f], [exact])["split_[12, +inf)"] == 0.0
    assert centre_recall([f], [exact])["short_[12, +inf)"] == 0.0
    got = centre_recall([f], [parts])
    assert got["split_[12, +inf)"] == 1.0 and got["short_[12, +inf)"] == 1.0
    assert got["[12, +inf)"] == 0.0  # neither half is within 2 m of the centre
    # turned by 90 degrees, the same parts along y
    turned = dataclasses.replace(
        f, boxes=Boxes3D(f.boxes.tensor @ np.diag([1, 1, 1, 1, 1, 1, 0]) + [0, 0, 0, 0, 0, 0, np.pi / 2])
    )
    along_y = halves[:, [1, 0, 2, 3, 4, 5, 6]].clone()
    along_y[:, 6] = np.pi / 2
    got = centre_recall(
        [turned], [Detections(along_y, torch.tensor([0.9, 0.8]), torch.zeros(2, dtype=torch.long), NAMES)]
    )
    assert got["split_[12, +inf)"] == 1.0
