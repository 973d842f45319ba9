"""AV2 AP / ATE / ASE / AOE / CDS against av2.evaluation.detection.eval.evaluate on the real annotation file.

av2 is optional: install it with ``pip install --no-deps av2==0.3.6`` plus pandas, polars, joblib, tqdm,
universal_pathlib, opencv-python-headless and numba (what its evaluator imports); these tests skip without it.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from fsd.eval.av2 import average_precision, evaluate_av2, wrap_angles
from fsd.eval.io import Av2Table, av2_tables_from_frames

METRICS = ("AP", "ATE", "ASE", "AOE", "CDS")


@pytest.fixture(scope="module")
def av2_eval() -> Iterator[Any]:
    """av2's evaluate with its process pool replaced by an in-process starmap (same code path, no spawn)."""
    eval_mod = pytest.importorskip("av2.evaluation.detection.eval", reason="av2 (optional) is not installed")

    class _Pool:
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            pass

        def __enter__(self) -> _Pool:
            return self

        def __exit__(self, *args: Any) -> bool:
            return False

        def starmap(self, f: Any, args: Any) -> list[Any]:
            return list(itertools.starmap(f, args))

    class _Context:
        def Pool(self, *args: Any, **kwargs: Any) -> _Pool:  # noqa: N802 - multiprocessing's name
            return _Pool()

    class _Mp:
        @staticmethod
        def get_context(_: str) -> _Context:
            return _Context()

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(eval_mod, "mp", _Mp)
        yield eval_mod


def _case(
    av2_log: Path, seed: int, sweeps: int, noise: float, drop: float, dup: float, fp: float, crowd: int = 0
) -> tuple[Any, Any]:
    """(gt, pred) pandas frames from the real annotations: perturbed, dropped, duplicated boxes + FPs."""
    pd = pytest.importorskip("pandas")
    ann = feather.read_table(av2_log / "annotations.feather").to_pandas()
    ann["log_id"] = av2_log.name
    rng = np.random.default_rng(seed)
    stamps = np.sort(ann.timestamp_ns.unique())
    chosen = rng.choice(stamps, size=sweeps, replace=False)
    gt = ann[ann.timestamp_ns.isin(chosen)].drop(columns=["track_uuid"]).reset_index(drop=True)
    pr = gt[rng.random(len(gt)) > drop].copy()
    pr[["tx_m", "ty_m", "tz_m"]] += rng.normal(0, noise, (len(pr), 3))
    pr[["length_m", "width_m", "height_m"]] *= rng.uniform(0.7, 1.3, (len(pr), 3))
    yaw = rng.normal(0, 0.6, len(pr)) + np.arctan2(pr.qz, pr.qw) * 2
    pr[["qw", "qx", "qy", "qz"]] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    pr["score"] = rng.random(len(pr))
    dups = pr.sample(frac=dup, random_state=seed).copy()
    dups[["tx_m", "ty_m"]] += rng.normal(0, noise / 2, (len(dups), 2))
    dups["score"] = rng.random(len(dups))
    fps = pr.sample(frac=fp, random_state=seed + 1).copy()
    fps[["tx_m", "ty_m"]] += rng.uniform(-40, 40, (len(fps), 2))
    fps["score"] = rng.random(len(fps)) * 0.6
    cats = np.array(["PEDESTRIAN", "BOLLARD", "SIGN", "BUS"])
    fps["category"] = np.where(rng.random(len(fps)) < 0.3, rng.choice(cats, len(fps)), fps["category"])
    parts = [pr, dups, fps]
    if crowd:  # more than 100 detections of one category in one sweep: exercises the per-sweep cap
        ts = gt.timestamp_ns.iloc[0]
        many = gt[(gt.timestamp_ns == ts)].iloc[:1].loc[np.zeros(crowd, int)].copy()
        many[["tx_m", "ty_m"]] += rng.uniform(-30, 30, (crowd, 2))
        many["score"] = rng.random(crowd)
        parts.append(many)
    pred = pd.concat(parts).drop(columns=["num_interior_pts"]).reset_index(drop=True)
    return gt, pred


def _compare(av2_eval: Any, gt: Any, pred: Any, **kw: Any) -> float:
    from av2.evaluation.detection.utils import DetectionCfg

    cfg_kw: dict[str, Any] = {"eval_only_roi_instances": "dataset_dir" in kw}
    if "dataset_dir" in kw:
        cfg_kw["dataset_dir"] = kw["dataset_dir"]
    if "max_range_m" in kw:
        cfg_kw["max_range_m"] = kw["max_range_m"]
    if "max_detections_per_category" in kw:
        cfg_kw["max_num_dts_per_category"] = kw["max_detections_per_category"]
    _, _, ref = av2_eval.evaluate(pred.copy(), gt.copy(), DetectionCfg(**cfg_kw), n_jobs=1)
    ours = evaluate_av2(Av2Table.from_arrow(gt, "gt"), Av2Table.from_arrow(pred, "pred"), **kw)
    assert set(ours) == set(ref.index)
    worst = worst_rounded = 0.0
    for cat, row in ref.iterrows():
        for k in METRICS:
            value = ours[str(cat)].to_json()[k]
            worst = max(worst, abs(value - float(row[k])))
            worst_rounded = max(worst_rounded, abs(round(value, 3) - float(row[k])))
    # av2 rounds its summary to 3 decimals: rounded the same way, every value is identical (measured: all
    # 7 x 135 values of these cases).
    assert worst_rounded < 1e-9
    return worst


CASES = [  # seed, sweeps, centre noise (m), drop, duplicate, false-positive fractions, extra options
    (0, 12, 0.8, 0.15, 0.1, 0.2, {}),
    (1, 12, 0.3, 0.05, 0.3, 0.1, {}),
    (2, 12, 1.5, 0.3, 0.0, 0.5, {"max_range_m": 40.0}),
    (3, 8, 0.5, 0.0, 0.2, 0.3, {"crowd": 160}),
    (4, 8, 2.5, 0.1, 0.1, 0.1, {"max_range_m": 80.0, "max_detections_per_category": 20}),
    (5, 10, 0.1, 0.5, 0.5, 0.0, {}),
]


@pytest.mark.parametrize("seed,sweeps,noise,drop,dup,fp,extra", CASES)
def test_agrees_with_av2_evaluate(
    av2_eval: Any,
    av2_log: Path,
    seed: int,
    sweeps: int,
    noise: float,
    drop: float,
    dup: float,
    fp: float,
    extra: dict[str, Any],
) -> None:
    kw = dict(extra)
    gt, pred = _case(av2_log, seed, sweeps, noise, drop, dup, fp, kw.pop("crowd", 0))
    # av2 rounds its summary to 3 decimals, so agreement within 1e-3 is the best a comparison can show.
    assert _compare(av2_eval, gt, pred, **kw) < 1e-3


def test_agrees_with_av2_evaluate_roi(av2_eval: Any, av2_log: Path) -> None:
    gt, pred = _case(av2_log, 7, 6, 0.7, 0.1, 0.1, 0.4)
    assert _compare(av2_eval, gt, pred, dataset_dir=av2_log.parent) < 1e-3


def test_average_precision_and_angles() -> None:
    assert average_precision(np.array([True, True]), 2) == pytest.approx(1.0)
    # One TP then one FP of 2 GTs: precision 1 below recall 0.5 (50 samples), np.interp gives the last of the
    # two (recall 0.5) points, 0.5, at recall 0.5, and 0 right of it.
    assert average_precision(np.array([True, False]), 2) == pytest.approx(50.5 / 101)
    np.testing.assert_allclose(
        wrap_angles(np.array([0.1, -0.1, 3.5, -6.0])), [0.1, 0.1, 2 * np.pi - 3.5, 2 * np.pi - 6.0]
    )


def _table(rows: list[tuple[Any, ...]], extra: str) -> pa.Table:
    cols = [
        "log_id",
        "timestamp_ns",
        "category",
        "tx_m",
        "ty_m",
        "tz_m",
        "length_m",
        "width_m",
        "height_m",
        "qw",
        "qx",
        "qy",
        "qz",
        extra,
    ]
    return pa.table({c: [r[i] for r in rows] for i, c in enumerate(cols)})


def test_perfect_and_empty_predictions() -> None:
    rows = [
        ("log", 1, "REGULAR_VEHICLE", 10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 1.0, 0.0, 0.0, 0.0, 10),
        ("log", 1, "PEDESTRIAN", 5.0, 5.0, 0.0, 0.8, 0.8, 1.7, 1.0, 0.0, 0.0, 0.0, 3),
    ]
    gt = Av2Table.from_arrow(_table(rows, "num_interior_pts"), "gt")
    pred = Av2Table.from_arrow(_table([(*r[:-1], 0.9) for r in rows], "score"), "pred")
    m = evaluate_av2(gt, pred)
    assert m["REGULAR_VEHICLE"].ap == pytest.approx(1.0) and m["REGULAR_VEHICLE"].cds == pytest.approx(1.0)
    assert m["PEDESTRIAN"].ate == pytest.approx(0.0) and m["BUS"].ap == 0.0
    assert m["AVERAGE_METRICS"].ap == pytest.approx(2 / 26)
    empty = Av2Table.from_arrow(_table([], "score").cast(pred.to_arrow().schema), "pred")
    with pytest.warns(RuntimeWarning, match="no predictions"):
        m = evaluate_av2(gt, empty)
    assert m["AVERAGE_METRICS"].ap == 0.0 and m["REGULAR_VEHICLE"].ate == 2.0


def test_frames_to_tables_roundtrip() -> None:
    torch = pytest.importorskip("torch")
    from fsd.structures.batch import Detections
    from fsd.structures.boxes import Boxes3D
    from fsd.structures.frame import Frame

    boxes = np.array([[10, 0, 0, 4.0, 2.0, 1.5, 0.4], [3, 4, 0, 0.8, 0.8, 1.7, -2.0]])
    frame = Frame(
        points=np.zeros((0, 3), np.float32),
        timestamp_ns=5,
        boxes=Boxes3D(boxes),
        class_names=np.array(["REGULAR_VEHICLE", "PEDESTRIAN"]),
        log_id="L",
    )
    det = Detections(
        torch.from_numpy(boxes).float(),
        torch.tensor([0.5, 0.6]),
        torch.tensor([0, 1]),
        ("REGULAR_VEHICLE", "PEDESTRIAN"),
    )
    gt, pred = av2_tables_from_frames([frame], [det])
    m = evaluate_av2(gt, pred)
    assert m["PEDESTRIAN"].ap == pytest.approx(1.0) and m["PEDESTRIAN"].aoe == pytest.approx(0.0, abs=1e-6)


def test_bad_input_names_the_column() -> None:
    row = ("log", 1, "REGULAR_VEHICLE", 10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 1.0, 0.0, 0.0, 0.0, 10)
    with pytest.raises(KeyError, match="num_interior_pts"):
        Av2Table.from_arrow(_table([row], "score"), "gt")
    with pytest.raises(ValueError, match="'height_m'"):
        Av2Table.from_arrow(_table([(*row[:8], float("nan"), *row[9:])], "num_interior_pts"), "gt")
    with pytest.raises(ValueError, match="'length_m'.*negative"):
        Av2Table.from_arrow(_table([(*row[:6], -4.0, *row[7:])], "num_interior_pts"), "gt")
    with pytest.raises(ValueError, match="category.*SPACESHIP"):
        Av2Table.from_arrow(_table([(*row[:2], "SPACESHIP", *row[3:])], "num_interior_pts"), "gt")
    gt = Av2Table.from_arrow(_table([row], "num_interior_pts"), "gt")
    pred = Av2Table.from_arrow(_table([(*row[:-1], 0.5)], "score"), "pred")
    with pytest.raises(ValueError, match="empty"):
        evaluate_av2(
            Av2Table.from_arrow(_table([], "num_interior_pts").cast(gt.to_arrow().schema), "gt"), pred
        )


def test_roi_raster_matches_av2(av2_log: Path) -> None:
    """Our ROI raster (no av2) against av2's on the real log map, at random city points."""
    map_api = pytest.importorskip("av2.map.map_api", reason="av2 (optional) is not installed")
    from fsd.eval.av2 import RoiRaster

    ours = RoiRaster.from_map_dir(av2_log / "map")
    avm = map_api.ArgoverseStaticMap.from_map_dir(av2_log / "map", build_raster=True)
    assert np.array_equal(ours.drivable, avm.raster_drivable_area_layer.array)
    rng = np.random.default_rng(0)
    (x0, y0), (h, w) = ours.origin, ours.drivable.shape
    pts = np.column_stack(
        [rng.uniform(x0 - 10, x0 + w / 10 + 10, 100_000), rng.uniform(y0 - 10, y0 + h / 10 + 10, 100_000)]
    )
    inside = ours.contains(pts)
    assert 0.05 < inside.mean() < 0.95
    assert np.array_equal(inside, avm.get_raster_layer_points_boolean(pts, map_api.RasterLayerType.ROI))


def test_roi_raster_dilation_without_av2(tmp_path: Path) -> None:
    """A 20 m drivable square: the ROI reaches 5 m beyond it (pixel distance <= 50 at 10 px / m), but not
    beyond the raster, which av2 sizes to the drivable areas' bounds + 1 m (two more squares widen it)."""
    import json

    from fsd.eval.av2 import RoiRaster

    def square(x: float, y: float, size: float) -> list[dict[str, float]]:
        return [
            {"x": a, "y": b, "z": 0.0}
            for a, b in ((x, y), (x + size, y), (x + size, y + size), (x, y + size))
        ]

    areas = {
        "1": {"id": 1, "area_boundary": square(100.0, 200.0, 20.0)},
        "2": {"id": 2, "area_boundary": square(80.0, 180.0, 2.0)},
        "3": {"id": 3, "area_boundary": square(140.0, 240.0, 2.0)},
    }
    (tmp_path / "log_map_archive_x____PIT_city_1.json").write_text(json.dumps({"drivable_areas": areas}))
    r = RoiRaster.from_map_dir(tmp_path)
    pts = np.array(
        [
            [110.0, 210.0],
            [124.95, 210.0],
            [125.2, 210.0],
            [110.0, 195.05],
            [110.0, 194.8],
            [123.4, 223.4],
            [124.0, 224.0],
            [0.0, 0.0],
        ]
    )
    # (123.4, 223.4) is 4.8 m from the corner (120, 220): inside; (124, 224) is 5.66 m: outside.
    assert r.contains(pts).tolist() == [True, True, False, True, False, True, False, False]
    assert r.contains(np.array([[143.5, 241.0]])).tolist() == [False]  # within 5 m but off the raster
