"""Bad inputs across every command and reader: each is refused before any work with exit status 2 and one
line on stderr naming the file, option or field (never a traceback without --verbose).

Most cases run in-process through ``fsd.cli.main``; a few run the real command in a subprocess. The fixtures
are tiny (a synthetic log of two sweeps, an untrained small model saved as checkpoints, a two-sample KITTI
root, metric tables of a few rows), so the whole file runs in seconds.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
import torch

from fsd.cli import main

SRC = Path(__file__).resolve().parents[1] / "src"


@dataclass(frozen=True)
class Ctx:
    """Paths of the shared fixtures (see :func:`ctx`)."""

    root: Path  # synthetic dataset root with train/ and val/
    log: Path  # one AV2-layout log of it
    sweep: Path  # one sweep .feather of it
    ckpt: Path  # untrained small FSD, written as fsd train does
    fsdpp: Path  # untrained small FSD++ (time channel)
    kitti: Path  # KITTI root: training/ with velodyne, label_2, calib
    run: Path  # an existing run folder (last.pt, config.yaml)
    gt_w: Path
    pred_w: Path
    gt_a: Path
    pred_a: Path
    garbage: Path  # bytes that are no known format
    empty: Path  # a 0-byte file
    tmp: Path  # a folder for outputs
    file: Path  # an existing plain file (an output "folder" that is a file)


def _save_ckpt(path: Path, overrides: list[str]) -> None:
    from fsd.config import to_dict
    from fsd.engine.checkpoint import build_model, save_checkpoint
    from fsd.engine.config import load_run_config

    cfg = load_run_config("small", overrides)
    torch.manual_seed(0)
    save_checkpoint(path, {"model": build_model(cfg).state_dict(), "config": to_dict(cfg), "step": 0})


def _kitti(root: Path) -> Path:
    split = root / "training"
    for sub in ("velodyne", "label_2", "calib"):
        (split / sub).mkdir(parents=True)
    rng = np.random.default_rng(0)
    calib = "\n".join(
        [*(f"P{i}: " + " ".join(["1"] + ["0"] * 11) for i in range(4))]
        + ["R0_rect: 1 0 0 0 1 0 0 0 1", "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0"]
        + ["Tr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0"]
    )
    for sid in ("000000", "000001"):
        pts = np.concatenate([rng.uniform(-20, 20, (200, 3)), rng.uniform(0, 1, (200, 1))], 1)
        pts.astype(np.float32).tofile(split / "velodyne" / f"{sid}.bin")
        (split / "calib" / f"{sid}.txt").write_text(calib + "\n")
        (split / "label_2" / f"{sid}.txt").write_text("Car 0 0 0 0 0 10 10 1.5 1.8 4.2 0 1.6 10 0\n")
    return root


def _waymo_tables(tmp: Path) -> tuple[Path, Path]:
    cols = {
        "frame_id": [0, 1],
        "x": [1.0, 5.0],
        "y": [0.0, 0.0],
        "z": [0.0, 0.0],
        "length": [4.0, 4.0],
        "width": [2.0, 2.0],
        "height": [1.5, 1.5],
        "heading": [0.0, 0.0],
        "type": [1, 1],
    }
    pq.write_table(pa.table({**cols, "difficulty": [1, 1], "num_points": [10, 10]}), tmp / "gt.parquet")
    pq.write_table(
        pa.table({**cols, "score": [0.9, 0.5], "overlap_with_nlz": [False, False]}), tmp / "pred.parquet"
    )
    return tmp / "gt.parquet", tmp / "pred.parquet"


def _av2_tables(tmp: Path) -> tuple[Path, Path]:
    cols = {
        "log_id": ["log_a", "log_a"],
        "timestamp_ns": [1, 2],
        "category": ["REGULAR_VEHICLE"] * 2,
        "tx_m": [5.0, 5.0],
        "ty_m": [0.0, 0.0],
        "tz_m": [0.0, 0.0],
        "length_m": [4.0, 4.0],
        "width_m": [2.0, 2.0],
        "height_m": [1.5, 1.5],
        "qw": [1.0, 1.0],
        "qx": [0.0, 0.0],
        "qy": [0.0, 0.0],
        "qz": [0.0, 0.0],
    }
    feather.write_feather(pa.table({**cols, "num_interior_pts": [10, 10]}), tmp / "gt.feather")
    feather.write_feather(pa.table({**cols, "score": [0.9, 0.4]}), tmp / "pred.feather")
    return tmp / "gt.feather", tmp / "pred.feather"


@pytest.fixture(scope="module")
def ctx(tmp_path_factory: pytest.TempPathFactory) -> Ctx:
    from fsd.data.synthetic import SceneConfig, SensorConfig, WorldConfig, write_dataset

    base = tmp_path_factory.mktemp("bad_inputs")
    world = WorldConfig(
        sensor=SensorConfig(beams=8, azimuth_resolution_deg=2.0, max_range_m=20.0),
        scene=SceneConfig(num_vehicles=3, num_pedestrians=1, num_cyclists=1),
    )
    root = base / "data"
    (log,) = write_dataset(root, "train", num_logs=1, num_frames=2, seed=0, config=world, progress=None)
    write_dataset(root, "val", num_logs=1, num_frames=2, seed=1, config=world, progress=None)
    sweep = sorted((log / "sensors" / "lidar").glob("*.feather"))[0]
    _save_ckpt(base / "fsd.pt", [])
    _save_ckpt(base / "fsdpp.pt", ["model.point_channels=[x, y, z, intensity, time]"])
    run = base / "run"
    run.mkdir()
    (run / "last.pt").write_bytes((base / "fsd.pt").read_bytes())
    (run / "config.yaml").write_text("train:\n  max_steps: 4\n")
    metrics = base / "tables"
    metrics.mkdir()
    gt_w, pred_w = _waymo_tables(metrics)
    gt_a, pred_a = _av2_tables(metrics)
    (base / "garbage.bin").write_bytes(b"\x00\xffnot a known format\x01" * 7)
    (base / "empty.bin").write_bytes(b"")
    (base / "plain.txt").write_text("a file\n")
    out = base / "out"
    out.mkdir()
    return Ctx(
        root, log, sweep, base / "fsd.pt", base / "fsdpp.pt", _kitti(base / "kitti"), run,
        gt_w, pred_w, gt_a, pred_a, base / "garbage.bin", base / "empty.bin", out, base / "plain.txt",
    )  # fmt: skip


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse
        return int(e.code or 0)


# --------------------------------------------------------------------------------------------------- helpers
# Each case: id, a function of the fixtures giving argv, and the strings the one error line must contain.
Case = tuple[str, Callable[[Ctx, Path], list[str]], tuple[str, ...]]


def _copy(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes())
    return dst


def _existing(tmp: Path, name: str) -> Path:
    p = tmp / name
    p.write_bytes(b"old")
    return p


def _yaml(tmp: Path, text: str | bytes, name: str = "cfg.yaml") -> str:
    p = tmp / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return str(p)


def _table(tmp: Path, src: Path, name: str, edit: Callable[[pa.Table], pa.Table]) -> str:
    read = pq.read_table if src.suffix == ".parquet" else feather.read_table
    table = edit(read(src))
    out = tmp / name
    if src.suffix == ".parquet":
        pq.write_table(table, out)
    else:
        feather.write_feather(table, out)
    return str(out)


def _set(table: pa.Table, column: str, values: list[object]) -> pa.Table:
    return table.set_column(table.schema.get_field_index(column), column, pa.array(values))


def _truncated(tmp: Path, src: Path, name: str) -> str:
    data = src.read_bytes()
    (tmp / name).write_bytes(data[: len(data) // 2])
    return str(tmp / name)


def _train(c: Ctx, t: Path, *extra: str) -> list[str]:
    return ["train", "small", "--data", str(c.root), "--out", str(t / "run"), *extra]


def _predict(c: Ctx, t: Path, *extra: str, out: str | None = None) -> list[str]:
    o = out if out is not None else str(t / "p.feather")
    return ["predict", "small", "--ckpt", str(c.ckpt), "--data", str(c.root), "--out", o, *extra]


def _eval(c: Ctx, t: Path, *extra: str) -> list[str]:
    return ["eval", "small", "--ckpt", str(c.ckpt), "--data", str(c.root), "--out", str(t / "ev"), *extra]


def _mw(c: Ctx, t: Path, gt: str | None = None, pred: str | None = None, out: str | None = None) -> list[str]:
    return ["metrics", "waymo", "--gt", gt or str(c.gt_w), "--pred", pred or str(c.pred_w),
            "--out", out or str(t / "m.json")]  # fmt: skip


def _ma(c: Ctx, t: Path, *extra: str, gt: str | None = None, pred: str | None = None) -> list[str]:
    return ["metrics", "av2", "--gt", gt or str(c.gt_a), "--pred", pred or str(c.pred_a),
            "--out", str(t / "m.json"), *extra]  # fmt: skip


def _viz(c: Ctx, t: Path, *extra: str, path: str | None = None, out: str | None = None) -> list[str]:
    return ["viz", path or str(c.log), "--out", out or str(t / "v.png"), *extra]


def _detect(c: Ctx, t: Path, *extra: str, sweep: str | None = None, out: str | None = None) -> list[str]:
    return ["detect", sweep or str(c.sweep), "--ckpt", str(c.ckpt), "--out", out or str(t / "d.png"), *extra]


def _stream(c: Ctx, t: Path, *extra: str, data: str | None = None) -> list[str]:
    data = data or str(c.root / "val")
    return ["stream", "small", "--ckpt", str(c.fsdpp), data, "--seed-ckpt", str(c.ckpt),
            "--set", "model.point_channels=[x, y, z, intensity, time]", *extra]  # fmt: skip


def _synth(t: Path, *extra: str) -> list[str]:
    return ["synth", "--out", str(t / "syn"), "--logs", "1", "--frames", "1", "--quiet", *extra]


def _broken_log(c: Ctx, t: Path, damage: Callable[[Path], None]) -> str:
    """A copy of the fixture log with one file damaged."""
    import shutil

    dst = t / "broken" / c.log.name
    shutil.copytree(c.log, dst)
    damage(dst)
    return str(dst)


def _parts_of_val_log(c: Ctx, t: Path) -> Path:
    """A --parts-out folder that already holds the steps of the val split's log."""
    log_id = next((c.root / "val").iterdir()).name
    (t / "parts" / log_id).mkdir(parents=True)
    return t / "parts"


def _first_sweep(log: Path) -> Path:
    return sorted((log / "sensors" / "lidar").glob("*.feather"))[0]


def _broken_kitti(c: Ctx, t: Path, damage: Callable[[Path], None]) -> str:
    import shutil

    dst = t / "kitti"
    shutil.copytree(c.kitti, dst)
    damage(dst / "training")
    return str(dst)


def _poses_nan(log: Path) -> None:
    p = log / "city_SE3_egovehicle.feather"
    t = feather.read_table(p)
    feather.write_feather(_set(t, "tx_m", [float("nan")] * t.num_rows), p)


def _annotations_drop(log: Path, column: str) -> None:
    p = log / "annotations.feather"
    feather.write_feather(feather.read_table(p).drop_columns([column]), p)


def _sweep_drop(log: Path, column: str) -> None:
    p = _first_sweep(log)
    feather.write_feather(feather.read_table(p).drop_columns([column]), p)


def _sweep_truncate(log: Path) -> None:
    p = _first_sweep(log)
    p.write_bytes(p.read_bytes()[:100])


def _kitti_write(rel: str, text: str | bytes) -> Callable[[Path], None]:
    def damage(split: Path) -> None:
        p = split / rel
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)

    return damage


def _kitti_remove(rel: str) -> Callable[[Path], None]:
    return lambda split: (split / rel).unlink()


CASES: list[Case] = [
    # ------------------------------------------------------------------ the command line itself (argparse)
    ("argparse:no-command", lambda c, t: [], ("COMMAND",)),
    ("argparse:unknown-command", lambda c, t: ["nosuch"], ("nosuch",)),
    ("argparse:train-no-config", lambda c, t: ["train"], ("config",)),
    ("argparse:predict-no-ckpt", lambda c, t: ["predict", "small", "--data", "x", "--out", "y"], ("--ckpt",)),
    (
        "argparse:synth-logs-not-int",
        lambda c, t: ["synth", "--out", str(t), "--logs", "abc"],
        ("--logs", "abc"),
    ),
    ("argparse:metrics-no-benchmark", lambda c, t: ["metrics"], ("waymo",)),
    ("argparse:metrics-no-gt", lambda c, t: ["metrics", "waymo", "--pred", "a", "--out", "b"], ("--gt",)),
    ("argparse:predict-format", lambda c, t: _predict(c, t, "--format", "xyz"), ("--format", "xyz")),
    ("argparse:viz-color", lambda c, t: _viz(c, t, "--color", "rainbow"), ("--color", "rainbow")),
    ("argparse:stream-no-data", lambda c, t: ["stream", "small", "--ckpt", "x"], ("data",)),
    ("argparse:viz-index-float", lambda c, t: _viz(c, t, "--index", "1.5"), ("--index", "1.5")),
    ("argparse:metrics-range-text", lambda c, t: _ma(c, t, "--max-range", "far"), ("--max-range", "far")),
    ("argparse:unknown-option", lambda c, t: _train(c, t, "--nosuch"), ("--nosuch",)),
    # ------------------------------------------------------------------------- configs and --set overrides
    (
        "config:unknown-name",
        lambda c, t: ["train", "nosuch_config", "--out", str(t / "r")],
        ("nosuch_config",),
    ),
    ("config:is-a-folder", lambda c, t: ["train", str(t), "--out", str(t / "r")], ("folder",)),
    (
        "config:yaml-syntax",
        lambda c, t: ["train", _yaml(t, "train: [1, 2\n"), "--out", str(t / "r")],
        ("cfg.yaml", "YAML", "line"),
    ),
    (
        "config:yaml-tabs",
        lambda c, t: ["train", _yaml(t, "train:\n\tlr: 1\n"), "--out", str(t / "r")],
        ("cfg.yaml", "YAML"),
    ),
    (
        "config:binary",
        lambda c, t: ["train", _yaml(t, b"\xff\xfe\x00garbage"), "--out", str(t / "r")],
        ("cfg.yaml", "text"),
    ),
    (
        "config:top-level-list",
        lambda c, t: ["train", _yaml(t, "- 1\n- 2\n"), "--out", str(t / "r")],
        ("cfg.yaml", "mapping"),
    ),
    (
        "config:unknown-key-in-file",
        lambda c, t: ["train", _yaml(t, "trian: {}\n"), "--out", str(t / "r")],
        ("trian",),
    ),
    (
        "config:unknown-nested-key",
        lambda c, t: ["train", _yaml(t, "train: {lrr: 1}\n"), "--out", str(t / "r")],
        ("lrr",),
    ),
    (
        "set:malformed-yaml",
        lambda c, t: _train(c, t, "--set", "model.point_channels=[x, y"),
        ("model.point_channels", "YAML"),
    ),
    (
        "set:malformed-mapping",
        lambda c, t: _train(c, t, "--set", "data.class_map={a: b"),
        ("data.class_map", "YAML"),
    ),
    ("set:no-equals", lambda c, t: _train(c, t, "--set", "train.lr"), ("train.lr", "key.sub=value")),
    ("set:unknown-key", lambda c, t: _train(c, t, "--set", "train.nosuch=1"), ("nosuch",)),
    ("set:unknown-section", lambda c, t: _train(c, t, "--set", "nosuch.x=1"), ("nosuch",)),
    ("set:lr-text", lambda c, t: _train(c, t, "--set", "train.lr=abc"), ("train.lr", "abc")),
    ("set:batch-size-zero", lambda c, t: _train(c, t, "--set", "train.batch_size=0"), ("train.batch_size",)),
    (
        "set:batch-size-float",
        lambda c, t: _train(c, t, "--set", "train.batch_size=1.5"),
        ("train.batch_size",),
    ),
    ("set:epochs-zero", lambda c, t: _train(c, t, "--set", "train.epochs=0"), ("train.epochs",)),
    (
        "set:max-steps-negative",
        lambda c, t: _train(c, t, "--set", "train.max_steps=-1"),
        ("train.max_steps",),
    ),
    ("set:log-every-zero", lambda c, t: _train(c, t, "--set", "train.log_every=0"), ("train.log_every",)),
    ("set:amp-dtype", lambda c, t: _train(c, t, "--set", "train.amp_dtype=fp8"), ("train.amp_dtype", "fp8")),
    (
        "set:deterministic-text",
        lambda c, t: _train(c, t, "--set", "train.deterministic=maybe"),
        ("train.deterministic", "maybe"),
    ),
    ("set:amp-not-bool", lambda c, t: _train(c, t, "--set", "train.amp=3"), ("train.amp",)),
    (
        "set:point-range-short",
        lambda c, t: _train(c, t, "--set", "data.point_range=[1, 2, 3]"),
        ("data.point_range",),
    ),
    (
        "set:point-range-text",
        lambda c, t: _train(c, t, "--set", "data.point_range=far"),
        ("data.point_range",),
    ),
    ("set:section-scalar", lambda c, t: _train(c, t, "--set", "data=5"), ("data",)),
    (
        "set:architecture",
        lambda c, t: _train(c, t, "--set", "architecture=nosuch"),
        ("architecture", "nosuch"),
    ),
    (
        "set:channels-not-list",
        lambda c, t: _train(c, t, "--set", "model.point_channels=5"),
        ("model.point_channels",),
    ),
    ("set:class-map-list", lambda c, t: _train(c, t, "--set", "data.class_map=[a]"), ("data.class_map",)),
    ("set:seed-text", lambda c, t: _train(c, t, "--set", "train.seed=abc"), ("train.seed", "abc")),
    ("set:eval-split-number", lambda c, t: _eval(c, t, "--set", "eval.split=[1]"), ("eval.split",)),
    # ---------------------------------------------------------------------------------------------- train
    (
        "train:unknown-split",
        lambda c, t: _train(c, t, "--set", "data.train_split=trian"),
        ("data.train_split", "trian", "train, val"),
    ),
    ("train:empty-root", lambda c, t: ["train", "small", "--out", str(t / "r")], ("data.root",)),
    (
        "train:data-missing",
        lambda c, t: ["train", "small", "--data", str(t / "nowhere"), "--out", str(t / "r")],
        ("nowhere",),
    ),
    (
        "train:data-not-a-dataset",
        lambda c, t: ["train", "small", "--data", str(t), "--out", str(t / "r")],
        ("layout",),
    ),
    (
        "train:out-is-file",
        lambda c, t: ["train", "small", "--data", str(c.root), "--out", str(c.file)],
        ("--out", "plain.txt", "file"),
    ),
    (
        "train:out-unwritable",
        lambda c, t: ["train", "small", "--data", str(c.root), "--out", "/sys/fsd-run"],
        ("--out", "/sys", "cannot write"),
    ),
    (
        "train:out-under-file",
        lambda c, t: ["train", "small", "--data", str(c.root), "--out", str(c.file / "r")],
        ("--out", "plain.txt"),
    ),
    (
        "train:existing-run",
        lambda c, t: ["train", "small", "--data", str(c.root), "--out", str(c.run)],
        ("--out", "last.pt", "--overwrite"),
    ),
    (
        "train:resume-and-overwrite",
        lambda c, t: ["train", "small", "--out", str(c.run), "--resume", "--overwrite"],
        ("--resume", "--overwrite"),
    ),
    (
        "train:resume-lr",
        lambda c, t: ["train", "small", "--out", str(c.run), "--resume", "--set", "train.lr=1e6"],
        ("train.lr", "1000000.0", "cannot change"),
    ),
    (
        "train:resume-max-steps",
        lambda c, t: ["train", "small", "--out", str(c.run), "--resume", "--set", "train.max_steps=8"],
        ("train.max_steps", "8", "schedule"),
    ),
    (
        "train:resume-model",
        lambda c, t: ["train", "small", "--out", str(c.run), "--resume", "--set", "model.seg.loss_weight=9"],
        ("model.seg",),
    ),
    (
        "train:resume-corrupt-ckpt",
        lambda c, t: [
            "train",
            "small",
            "--out",
            str(_copy(c.garbage, t / "rr" / "last.pt").parent),
            "--resume",
        ],
        ("last.pt",),
    ),
    ("train:init-missing", lambda c, t: _train(c, t, "--init", str(t / "no.pt")), ("--init", "no.pt")),
    ("train:init-folder", lambda c, t: _train(c, t, "--init", str(t)), ("--init", "folder")),
    (
        "train:init-garbage",
        lambda c, t: _train(c, t, "--init", str(c.garbage), "--set", "train.max_steps=1"),
        ("garbage.bin",),
    ),
    ("train:device", lambda c, t: _train(c, t, "--set", "train.device=nosuch"), ("nosuch",)),
    (
        "train:kitti-untimed-fsdpp",
        lambda c, t: [
            "train",
            "small",
            "--data",
            str(c.kitti),
            "--out",
            str(t / "r"),
            "--set",
            "data.train_split=training",
            "--set",
            "model.point_channels=[x, y, z, intensity, time]",
            "--set",
            "temporal.input=concat",
        ],
        ("kitti_training", "time-ordered"),
    ),
    (
        "train:fsdpp-no-predictions",
        lambda c, t: _train(
            c, t, "--set", "temporal.input=fsdpp", "--set", "model.point_channels=[x, y, z, intensity, time]"
        ),
        ("temporal.offline_predictions",),
    ),
    # -------------------------------------------------------------------------------------- predict
    (
        "predict:ckpt-missing",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            str(t / "no.pt"),
            "--data",
            str(c.root),
            "--out",
            str(t / "p.feather"),
        ],
        ("--ckpt", "no.pt"),
    ),
    (
        "predict:ckpt-garbage",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            str(c.garbage),
            "--data",
            str(c.root),
            "--out",
            str(t / "p.feather"),
        ],
        ("garbage.bin",),
    ),
    (
        "predict:ckpt-empty",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            str(c.empty),
            "--data",
            str(c.root),
            "--out",
            str(t / "p.feather"),
        ],
        ("empty.bin",),
    ),
    (
        "predict:ckpt-folder",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            str(t),
            "--data",
            str(c.root),
            "--out",
            str(t / "p.feather"),
        ],
        ("--ckpt", "folder"),
    ),
    (
        "predict:ckpt-no-model",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            _torch_file(t, {"x": 1}),
            "--data",
            str(c.root),
            "--out",
            str(t / "p.feather"),
        ],
        ("weird.pt", "model"),
    ),
    (
        "predict:ckpt-no-config",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            _torch_file(t, {"model": {}}),
            "--data",
            str(c.root),
            "--out",
            str(t / "p.feather"),
        ],
        ("weird.pt", "config"),
    ),
    ("predict:out-extension", lambda c, t: _predict(c, t, out=str(t / "p.txt")), ("p.txt", ".txt")),
    ("predict:out-no-extension", lambda c, t: _predict(c, t, out=str(t / "p")), ("cannot tell the format",)),
    (
        "predict:out-is-folder",
        lambda c, t: _predict(c, t, "--format", "av2", out=str(t)),
        ("--out", "folder"),
    ),
    ("predict:out-unwritable", lambda c, t: _predict(c, t, out="/sys/p.feather"), ("--out", "/sys")),
    ("predict:out-under-file", lambda c, t: _predict(c, t, out=str(c.file / "p.feather")), ("plain.txt",)),
    (
        "predict:out-exists",
        lambda c, t: _predict(c, t, out=str(_existing(t, "p.feather"))),
        ("p.feather", "--overwrite"),
    ),
    (
        "predict:gt-exists",
        lambda c, t: _predict(c, t, "--gt", str(_existing(t, "g.feather"))),
        ("--gt", "g.feather", "--overwrite"),
    ),
    ("predict:gt-extension", lambda c, t: _predict(c, t, "--gt", str(t / "g.parquet")), ("--gt", ".parquet")),
    ("predict:gt-same-as-out", lambda c, t: _predict(c, t, "--gt", str(t / "p.feather")), ("--gt", "--out")),
    (
        "predict:gt-with-submission",
        lambda c, t: _predict(c, t, "--gt", str(t / "g.bin"), out=str(t / "p.bin")),
        ("--gt", "submission"),
    ),
    (
        "predict:data-missing",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            str(c.ckpt),
            "--data",
            str(t / "nowhere"),
            "--out",
            str(t / "p.feather"),
        ],
        ("--data", "nowhere"),
    ),
    (
        "predict:split-unknown",
        lambda c, t: _predict(c, t, "--split", "nosuch"),
        ("--split", "nosuch", "train"),
    ),
    (
        "predict:split-on-a-log",
        lambda c, t: [
            "predict",
            "small",
            "--ckpt",
            str(c.ckpt),
            "--data",
            str(c.log),
            "--split",
            "val",
            "--out",
            str(t / "p.feather"),
        ],
        ("--split", "val", "no split folders"),
    ),
    ("predict:device", lambda c, t: _predict(c, t, "--device", "nosuch"), ("nosuch",)),
    # ----------------------------------------------------------------------------------------- eval
    (
        "eval:ckpt-missing",
        lambda c, t: ["eval", "small", "--ckpt", str(t / "no.pt"), "--data", str(c.root)],
        ("--ckpt", "no.pt"),
    ),
    (
        "eval:ckpt-garbage",
        lambda c, t: [
            "eval",
            "small",
            "--ckpt",
            str(c.garbage),
            "--data",
            str(c.root),
            "--out",
            str(t / "ev"),
        ],
        ("garbage.bin",),
    ),
    ("eval:split-unknown", lambda c, t: _eval(c, t, "--split", "nosuch"), ("--split", "nosuch", "val")),
    (
        "eval:config-split-unknown",
        lambda c, t: _eval(c, t, "--set", "eval.split=vall"),
        ("eval.split", "vall"),
    ),
    (
        "eval:out-is-file",
        lambda c, t: ["eval", "small", "--ckpt", str(c.ckpt), "--data", str(c.root), "--out", str(c.file)],
        ("--out", "file"),
    ),
    (
        "eval:out-unwritable",
        lambda c, t: ["eval", "small", "--ckpt", str(c.ckpt), "--data", str(c.root), "--out", "/sys/ev"],
        ("--out", "/sys"),
    ),
    (
        "eval:out-holds-metrics",
        lambda c, t: [
            "eval",
            "small",
            "--ckpt",
            str(c.ckpt),
            "--data",
            str(c.root),
            "--out",
            str(_existing(t, "metrics.json").parent),
        ],
        ("metrics.json", "--overwrite"),
    ),
    (
        "eval:data-missing",
        lambda c, t: [
            "eval",
            "small",
            "--ckpt",
            str(c.ckpt),
            "--data",
            str(t / "nowhere"),
            "--out",
            str(t / "ev"),
        ],
        ("nowhere",),
    ),
    ("eval:set-bad", lambda c, t: _eval(c, t, "--set", "eval.batch_size=abc"), ("eval.batch_size",)),
    ("eval:device", lambda c, t: _eval(c, t, "--device", "gpu9"), ("gpu9",)),
    # ------------------------------------------------------------------------------------ metrics waymo
    ("metrics-waymo:gt-missing", lambda c, t: _mw(c, t, gt=str(t / "no.parquet")), ("--gt", "no.parquet")),
    (
        "metrics-waymo:pred-missing",
        lambda c, t: _mw(c, t, pred=str(t / "no.parquet")),
        ("--pred", "no.parquet"),
    ),
    ("metrics-waymo:gt-folder", lambda c, t: _mw(c, t, gt=str(t)), ("--gt", "folder")),
    ("metrics-waymo:gt-garbage", lambda c, t: _mw(c, t, gt=str(c.garbage)), ("garbage.bin",)),
    ("metrics-waymo:pred-empty-file", lambda c, t: _mw(c, t, pred=str(c.empty)), ("empty.bin",)),
    (
        "metrics-waymo:gt-truncated",
        lambda c, t: _mw(c, t, gt=_truncated(t, c.gt_w, "gt_half.parquet")),
        ("gt_half.parquet",),
    ),
    (
        "metrics-waymo:gt-no-num-points",
        lambda c, t: _mw(c, t, gt=_table(t, c.gt_w, "g.parquet", lambda x: x.drop_columns(["num_points"]))),
        ("num_points",),
    ),
    (
        "metrics-waymo:pred-no-score",
        lambda c, t: _mw(c, t, pred=_table(t, c.pred_w, "p.parquet", lambda x: x.drop_columns(["score"]))),
        ("score",),
    ),
    (
        "metrics-waymo:pred-no-heading",
        lambda c, t: _mw(c, t, pred=_table(t, c.pred_w, "p.parquet", lambda x: x.drop_columns(["heading"]))),
        ("heading",),
    ),
    (
        "metrics-waymo:gt-bad-type",
        lambda c, t: _mw(c, t, gt=_table(t, c.gt_w, "g.parquet", lambda x: _set(x, "type", [9, 9]))),
        ("type",),
    ),
    (
        "metrics-waymo:pred-nan-score",
        lambda c, t: _mw(
            c, t, pred=_table(t, c.pred_w, "p.parquet", lambda x: _set(x, "score", [float("nan"), 0.5]))
        ),
        ("score",),
    ),
    (
        "metrics-waymo:pred-nan-box",
        lambda c, t: _mw(
            c, t, pred=_table(t, c.pred_w, "p.parquet", lambda x: _set(x, "x", [float("inf"), 0.0]))
        ),
        ("x",),
    ),
    (
        "metrics-waymo:pred-matches-no-frame",
        lambda c, t: _mw(
            c, t, pred=_table(t, c.pred_w, "p.parquet", lambda x: _set(x, "frame_id", [70, 71]))
        ),
        ("--pred", "frame_id", "--gt"),
    ),
    ("metrics-waymo:out-extension", lambda c, t: _mw(c, t, out=str(t / "m.txt")), ("--out", ".txt")),
    (
        "metrics-waymo:out-exists",
        lambda c, t: _mw(c, t, out=str(_existing(t, "m.json"))),
        ("m.json", "--overwrite"),
    ),
    ("metrics-waymo:out-unwritable", lambda c, t: _mw(c, t, out="/sys/m.json"), ("--out", "/sys")),
    ("metrics-waymo:out-folder", lambda c, t: _mw(c, t, out=str(_folder(t, "m.json"))), ("--out", "folder")),
    (
        "metrics-waymo:out-is-gt",
        lambda c, t: _mw(c, t, gt=str(_copy(c.gt_w, t / "g.json")), out=str(t / "g.json")),
        ("--overwrite",),
    ),
    ("metrics-waymo:pred-is-feather", lambda c, t: _mw(c, t, pred=str(c.pred_a)), ("pred.feather",)),
    # -------------------------------------------------------------------------------------- metrics av2
    ("metrics-av2:gt-missing", lambda c, t: _ma(c, t, gt=str(t / "no.feather")), ("--gt", "no.feather")),
    ("metrics-av2:pred-garbage", lambda c, t: _ma(c, t, pred=str(c.garbage)), ("garbage.bin",)),
    (
        "metrics-av2:pred-truncated",
        lambda c, t: _ma(c, t, pred=_truncated(t, c.pred_a, "p_half.feather")),
        ("p_half.feather",),
    ),
    (
        "metrics-av2:gt-no-category",
        lambda c, t: _ma(c, t, gt=_table(t, c.gt_a, "g.feather", lambda x: x.drop_columns(["category"]))),
        ("category",),
    ),
    (
        "metrics-av2:pred-no-qw",
        lambda c, t: _ma(c, t, pred=_table(t, c.pred_a, "p.feather", lambda x: x.drop_columns(["qw"]))),
        ("qw",),
    ),
    (
        "metrics-av2:pred-nan-tx",
        lambda c, t: _ma(
            c, t, pred=_table(t, c.pred_a, "p.feather", lambda x: _set(x, "tx_m", [float("nan"), 1.0]))
        ),
        ("tx_m",),
    ),
    (
        "metrics-av2:pred-other-log",
        lambda c, t: _ma(
            c, t, pred=_table(t, c.pred_a, "p.feather", lambda x: _set(x, "log_id", ["b", "b"]))
        ),
        ("--pred", "log_id", "--gt"),
    ),
    (
        "metrics-av2:pred-other-times",
        lambda c, t: _ma(
            c, t, pred=_table(t, c.pred_a, "p.feather", lambda x: _set(x, "timestamp_ns", [7, 8]))
        ),
        ("--pred", "timestamp_ns"),
    ),
    ("metrics-av2:max-range-negative", lambda c, t: _ma(c, t, "--max-range", "-5"), ("--max-range", "-5")),
    ("metrics-av2:max-range-nan", lambda c, t: _ma(c, t, "--max-range", "nan"), ("--max-range", "nan")),
    (
        "metrics-av2:max-detections-zero",
        lambda c, t: _ma(c, t, "--max-detections", "0"),
        ("--max-detections",),
    ),
    (
        "metrics-av2:dataset-dir-missing",
        lambda c, t: _ma(c, t, "--dataset-dir", str(t / "nowhere")),
        ("--dataset-dir", "nowhere"),
    ),
    (
        "metrics-av2:out-exists",
        lambda c, t: _ma(c, t) if _existing(t, "m.json") else [],
        ("m.json", "--overwrite"),
    ),
    # -------------------------------------------------------------------------------------------- synth
    ("synth:logs-zero", lambda c, t: _synth(t, "--logs", "0"), ("--logs", "0")),
    ("synth:frames-zero", lambda c, t: _synth(t, "--frames", "0"), ("--frames", "0")),
    ("synth:frames-negative", lambda c, t: _synth(t, "--frames", "-3"), ("--frames", "-3")),
    ("synth:workers-zero", lambda c, t: _synth(t, "--workers", "0"), ("--workers", "0")),
    ("synth:beams-zero", lambda c, t: _synth(t, "--beams", "0"), ("--beams", "0")),
    ("synth:range-zero", lambda c, t: _synth(t, "--range", "0"), ("--range",)),
    ("synth:range-nan", lambda c, t: _synth(t, "--range", "nan"), ("--range", "nan")),
    ("synth:azimuth-zero", lambda c, t: _synth(t, "--azimuth-res", "0"), ("--azimuth-res",)),
    ("synth:split-path", lambda c, t: _synth(t, "--split", "a/b"), ("--split", "a/b")),
    ("synth:split-empty", lambda c, t: _synth(t, "--split", ""), ("--split",)),
    ("synth:split-dotdot", lambda c, t: _synth(t, "--split", ".."), ("--split", "..")),
    ("synth:out-unwritable", lambda c, t: ["synth", "--out", "/sys/syn", "--logs", "1"], ("--out", "/sys")),
    (
        "synth:out-is-file",
        lambda c, t: ["synth", "--out", str(c.file), "--logs", "1"],
        ("--out", "plain.txt"),
    ),
    ("synth:beams-with-hdl64", lambda c, t: _synth(t, "--hdl64", "--beams", "32"), ("--beams", "--hdl64")),
    (
        "synth:existing-logs",
        lambda c, t: [
            "synth",
            "--out",
            str(c.root),
            "--split",
            "train",
            "--logs",
            "1",
            "--frames",
            "1",
            "--quiet",
        ],
        ("already there", "--overwrite"),
    ),
    # ---------------------------------------------------------------------------------------------- viz
    ("viz:path-missing", lambda c, t: _viz(c, t, path=str(t / "nowhere")), ("PATH", "nowhere")),
    ("viz:path-not-dataset", lambda c, t: _viz(c, t, path=str(t)), ("layout",)),
    ("viz:path-is-file", lambda c, t: _viz(c, t, path=str(c.file)), ("plain.txt",)),
    ("viz:out-extension", lambda c, t: _viz(c, t, out=str(t / "v.txt")), ("--out", ".txt")),
    ("viz:out-no-extension", lambda c, t: _viz(c, t, out=str(t / "v")), ("--out", "(none)")),
    ("viz:out-exists", lambda c, t: _viz(c, t, out=str(_existing(t, "v.png"))), ("v.png", "--overwrite")),
    ("viz:out-unwritable", lambda c, t: _viz(c, t, out="/sys/v.png"), ("--out", "/sys")),
    # fsd view: its recording is checked as every output file is
    ("view:out-extension", lambda c, t: ["view", str(c.log), "--out", str(t / "v.txt")], ("--out", ".txt")),
    (
        "view:out-exists",
        lambda c, t: ["view", str(c.log), "--out", str(_existing(t, "v.rrd"))],
        ("v.rrd", "--overwrite"),
    ),
    ("view:out-unwritable", lambda c, t: ["view", str(c.log), "--out", "/sys/v.rrd"], ("--out", "/sys")),
    ("viz:out-folder", lambda c, t: _viz(c, t, out=str(_folder(t, "v.png"))), ("--out", "folder")),
    ("viz:pred-missing", lambda c, t: _viz(c, t, "--pred", str(t / "no.feather")), ("--pred", "no.feather")),
    ("viz:pred-garbage", lambda c, t: _viz(c, t, "--pred", str(c.garbage)), ("garbage.bin",)),
    (
        "viz:pred-no-score",
        lambda c, t: _viz(
            c, t, "--pred", _table(t, c.pred_a, "p.feather", lambda x: x.drop_columns(["score"]))
        ),
        ("score",),
    ),
    ("viz:index-out-of-range", lambda c, t: _viz(c, t, "--index", "99"), ("--index", "99")),
    ("viz:timestamp-unknown", lambda c, t: _viz(c, t, "--timestamp", "999"), ("999",)),
    ("viz:log-unknown", lambda c, t: _viz(c, t, "--log", "nolog", path=str(c.root / "train")), ("nolog",)),
    ("viz:dpi-zero", lambda c, t: _viz(c, t, "--dpi", "0"), ("--dpi",)),
    ("viz:range-negative", lambda c, t: _viz(c, t, "--range", "-5"), ("--range", "-5")),
    ("viz:score-threshold", lambda c, t: _viz(c, t, "--score-threshold", "2"), ("--score-threshold", "2")),
    # ------------------------------------------------------------------------------------------- detect
    (
        "detect:sweep-missing",
        lambda c, t: _detect(c, t, sweep=str(t / "no.feather")),
        ("SWEEP", "no.feather"),
    ),
    ("detect:sweep-folder", lambda c, t: _detect(c, t, sweep=str(t)), ("SWEEP", "folder")),
    ("detect:sweep-garbage", lambda c, t: _detect(c, t, sweep=str(c.garbage)), ("garbage.bin",)),
    (
        "detect:sweep-truncated",
        lambda c, t: _detect(c, t, sweep=_truncated(t, c.sweep, "half.feather")),
        ("half.feather",),
    ),
    (
        "detect:sweep-no-z",
        lambda c, t: _detect(c, t, sweep=_table(t, c.sweep, "s.feather", lambda x: x.drop_columns(["z"]))),
        ("z",),
    ),
    (
        "detect:ckpt-missing",
        lambda c, t: ["detect", str(c.sweep), "--ckpt", str(t / "no.pt"), "--out", str(t / "d.png")],
        ("--ckpt", "no.pt"),
    ),
    ("detect:out-extension", lambda c, t: _detect(c, t, out=str(t / "d.feather")), ("--out", ".feather")),
    (
        "detect:out-exists",
        lambda c, t: _detect(c, t, out=str(_existing(t, "d.png"))),
        ("d.png", "--overwrite"),
    ),
    ("detect:out-unwritable", lambda c, t: _detect(c, t, out="/sys/d.png"), ("--out", "/sys")),
    ("detect:rrd-extension", lambda c, t: _detect(c, t, "--rrd", str(t / "d.txt")), ("--rrd", ".txt")),
    (
        "detect:rrd-exists",
        lambda c, t: _detect(c, t, "--rrd", str(_existing(t, "d.rrd"))),
        ("--rrd", "d.rrd", "--overwrite"),
    ),
    ("detect:device", lambda c, t: _detect(c, t, "--device", "quantum"), ("quantum",)),
    # ------------------------------------------------------------------------------------------- stream
    ("stream:out-extension", lambda c, t: _stream(c, t, "--out", str(t / "st.txt")), ("--out", ".txt")),
    (
        "stream:out-exists",
        lambda c, t: _stream(c, t, "--out", str(_existing(t, "st.feather"))),
        ("st.feather", "--overwrite"),
    ),
    (
        "stream:stats-exists",
        lambda c, t: _stream(c, t, "--out", str(t / "s.feather"), "--stats", str(_existing(t, "s.jsonl"))),
        ("--stats", "--overwrite"),
    ),
    (
        "stream:default-stats-exists",
        lambda c, t: _stream(c, t, "--out", str(t / "q.feather")) if _existing(t, "q.stats.jsonl") else [],
        ("q.stats.jsonl", "--overwrite"),
    ),
    ("stream:stats-extension", lambda c, t: _stream(c, t, "--stats", str(t / "s.png")), ("--stats", ".png")),
    (
        "stream:stats-same-as-out",
        lambda c, t: _stream(c, t, "--out", str(t / "s.feather"), "--stats", str(t / "s.feather")),
        ("--stats",),
    ),
    ("stream:out-unwritable", lambda c, t: _stream(c, t, "--out", "/sys/st.feather"), ("--out", "/sys")),
    (
        "stream:rrd-exists",
        lambda c, t: _stream(c, t, "--rrd", str(_existing(t, "st.rrd"))),
        ("--rrd", "st.rrd", "--overwrite"),
    ),
    ("stream:rrd-extension", lambda c, t: _stream(c, t, "--rrd", str(t / "st.png")), ("--rrd", ".png")),
    (
        "stream:parts-out-holds-the-log",
        lambda c, t: _stream(c, t, "--parts-out", str(_parts_of_val_log(c, t))),
        ("--parts-out", "already holds", "--overwrite"),
    ),
    (
        "stream:parts-out-a-file",
        lambda c, t: _stream(c, t, "--parts-out", str(c.file)),
        ("--parts-out", "is a file"),
    ),
    (
        "stream:ckpt-missing",
        lambda c, t: [
            "stream",
            "small",
            "--ckpt",
            str(t / "no.pt"),
            str(c.root / "val"),
            "--seed-ckpt",
            str(c.ckpt),
        ],
        ("--ckpt", "no.pt"),
    ),
    (
        "stream:seed-missing",
        lambda c, t: [
            "stream",
            "small",
            "--ckpt",
            str(c.fsdpp),
            str(c.root / "val"),
            "--seed-ckpt",
            str(t / "no.pt"),
        ],
        ("--seed-ckpt", "no.pt"),
    ),
    (
        "stream:no-seed",
        lambda c, t: ["stream", "small", "--ckpt", str(c.fsdpp), str(c.root / "val")],
        ("seed", "temporal.seed_checkpoint"),
    ),
    (
        "stream:config-seed-missing",
        lambda c, t: [
            "stream",
            "small",
            "--ckpt",
            str(c.fsdpp),
            str(c.root / "val"),
            "--set",
            f"temporal.seed_checkpoint={t / 'gone.pt'}",
        ],
        ("temporal.seed_checkpoint", "gone.pt"),
    ),
    (
        "stream:kitti-untimed",
        lambda c, t: _stream(c, t, data=str(c.kitti)),
        ("kitti_training", "time-ordered"),
    ),
    ("stream:data-missing", lambda c, t: _stream(c, t, data=str(t / "nowhere")), ("DATA", "nowhere")),
    ("stream:data-not-dataset", lambda c, t: _stream(c, t, data=str(t)), ("layout",)),
    (
        "stream:bad-set",
        lambda c, t: _stream(c, t, "--set", "temporal.stream.base_frames=many"),
        ("temporal.stream.base_frames",),
    ),
    # ---------------------------------------------------------------------------------------------- info
    ("info:path-missing", lambda c, t: ["info", str(t / "nowhere")], ("nowhere",)),
    ("info:not-dataset", lambda c, t: ["info", str(t)], ("layout",)),
    # ----------------------------------------------------------------------------------- the AV2 reader
    ("av2:sweep-truncated", lambda c, t: _viz(c, t, path=_broken_log(c, t, _sweep_truncate)), (".feather",)),
    (
        "av2:sweep-no-intensity",
        lambda c, t: _viz(c, t, path=_broken_log(c, t, lambda p: _sweep_drop(p, "intensity"))),
        ("intensity",),
    ),
    (
        "av2:sweep-no-x",
        lambda c, t: _viz(c, t, path=_broken_log(c, t, lambda p: _sweep_drop(p, "x"))),
        ("'x'",),
    ),
    ("av2:poses-nan", lambda c, t: _viz(c, t, path=_broken_log(c, t, _poses_nan)), ("city_SE3_egovehicle",)),
    (
        "av2:poses-missing",
        lambda c, t: _viz(
            c, t, path=_broken_log(c, t, lambda p: (p / "city_SE3_egovehicle.feather").unlink())
        ),
        ("city_SE3_egovehicle",),
    ),
    (
        "av2:poses-garbage",
        lambda c, t: _viz(
            c,
            t,
            path=_broken_log(c, t, lambda p: (p / "city_SE3_egovehicle.feather").write_bytes(b"junk" * 9)),
        ),
        ("city_SE3_egovehicle",),
    ),
    (
        "av2:annotations-no-category",
        lambda c, t: _viz(c, t, path=_broken_log(c, t, lambda p: _annotations_drop(p, "category"))),
        ("annotations", "category"),
    ),
    (
        "av2:annotations-no-length",
        lambda c, t: _viz(c, t, path=_broken_log(c, t, lambda p: _annotations_drop(p, "length_m"))),
        ("annotations", "length_m"),
    ),
    (
        "av2:annotations-garbage",
        lambda c, t: _viz(
            c, t, path=_broken_log(c, t, lambda p: (p / "annotations.feather").write_bytes(b"junk" * 9))
        ),
        ("annotations",),
    ),
    # --------------------------------------------------------------------------------- the KITTI reader
    (
        "kitti:label-missing",
        lambda c, t: _viz(
            c, t, "--timestamp", "1", path=_broken_kitti(c, t, _kitti_remove("label_2/000001.txt"))
        ),
        ("label_2", "000001.txt"),
    ),
    (
        "kitti:label-short-line",
        lambda c, t: _viz(
            c,
            t,
            "--timestamp",
            "1",
            path=_broken_kitti(c, t, _kitti_write("label_2/000001.txt", "Car 0 0 0\n")),
        ),
        ("000001.txt",),
    ),
    (
        "kitti:label-text-number",
        lambda c, t: _viz(
            c,
            t,
            "--timestamp",
            "1",
            path=_broken_kitti(
                c, t, _kitti_write("label_2/000001.txt", "Car 0 0 0 0 0 10 10 h 1.8 4.2 0 1.6 10 0\n")
            ),
        ),
        ("000001.txt",),
    ),
    (
        "kitti:calib-missing",
        lambda c, t: _viz(
            c, t, "--timestamp", "1", path=_broken_kitti(c, t, _kitti_remove("calib/000001.txt"))
        ),
        ("calib", "000001.txt"),
    ),
    (
        "kitti:calib-no-r0",
        lambda c, t: _viz(
            c,
            t,
            "--timestamp",
            "1",
            path=_broken_kitti(
                c, t, _kitti_write("calib/000001.txt", "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n")
            ),
        ),
        ("R0_rect",),
    ),
    (
        "kitti:calib-nan",
        lambda c, t: _viz(
            c,
            t,
            "--timestamp",
            "1",
            path=_broken_kitti(
                c,
                t,
                _kitti_write(
                    "calib/000001.txt",
                    "R0_rect: 1 0 0 0 nan 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n",
                ),
            ),
        ),
        ("000001.txt",),
    ),
    (
        "kitti:velodyne-odd-size",
        lambda c, t: _viz(
            c,
            t,
            "--timestamp",
            "1",
            path=_broken_kitti(c, t, _kitti_write("velodyne/000001.bin", b"\x00" * 10)),
        ),
        ("000001.bin",),
    ),
    (
        "kitti:sample-id-not-int",
        lambda c, t: _viz(c, t, path=_broken_kitti(c, t, _kitti_write("velodyne/abc.bin", b"\x00" * 16))),
        ("abc",),
    ),
    # ---------------------------------------------------------------------------------------------- demo
    ("demo:out-unwritable", lambda c, t: ["demo", "--out", "/sys/demo"], ("--out", "/sys")),
    ("demo:out-is-file", lambda c, t: ["demo", "--out", str(c.file)], ("--out", "plain.txt")),
]


def _torch_file(tmp: Path, payload: dict[str, object]) -> str:
    torch.save(payload, tmp / "weird.pt")
    return str(tmp / "weird.pt")


def _folder(tmp: Path, name: str) -> Path:
    (tmp / name).mkdir(exist_ok=True)
    return tmp / name


def _one_line_error(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err}"
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("name, argv, expected", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_naming_it(
    name: str,
    argv: Callable[[Ctx, Path], list[str]],
    expected: tuple[str, ...],
    ctx: Ctx,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = argv(ctx, tmp_path)
    capsys.readouterr()
    before = sorted(p.name for p in tmp_path.rglob("*"))
    rc = _run(args)
    err = capsys.readouterr().err
    assert rc == 2, f"{name}: status {rc}, stderr {err!r}"
    line = _one_line_error(err)
    for s in expected:
        assert s in line, f"{name}: {s!r} not in {line!r}"
    # Nothing was written where the outputs would have gone (checks come before any work).
    after = sorted(p.name for p in tmp_path.rglob("*"))
    assert after == before, f"{name}: files appeared: {sorted(set(after) - set(before))}"


def test_there_are_at_least_150_bad_inputs() -> None:
    assert len(CASES) >= 150, len(CASES)
    commands = {c[0].split(":")[0].split("-")[0] for c in CASES}
    assert {"train", "predict", "eval", "metrics", "synth", "viz", "detect", "stream", "info"} <= commands


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["train", "small", "--set", "model.point_channels=[x, y"], "model.point_channels"),
        (
            ["metrics", "waymo", "--gt", "/nonexistent/gt.parquet", "--pred", "p", "--out", "o.json"],
            "gt.parquet",
        ),
        (["synth", "--out", "/sys/fsd", "--logs", "1"], "/sys"),
        (["predict", "small", "--ckpt", "x.pt", "--data", ".", "--out", "p.txt"], "p.txt"),
        (["nosuch"], "nosuch"),
    ],
    ids=["yaml", "metrics-missing-gt", "synth-unwritable", "predict-extension", "unknown-command"],
)
def test_real_command_prints_one_line(argv: list[str], expected: str, tmp_path: Path) -> None:
    """The same through a real process: status 2, one line, no traceback."""
    res = subprocess.run(
        [sys.executable, "-c", "import sys; from fsd.cli import main; sys.exit(main())", *argv],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"},
        timeout=120,
        check=False,
    )
    assert res.returncode == 2, res.stderr
    assert expected in _one_line_error(res.stderr)


def test_verbose_shows_the_traceback(ctx: Ctx, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="YAML"):
        main(["-v", "train", "small", "--out", str(tmp_path / "r"), "--set", "model.point_channels=[x, y"])


def test_partial_metrics_match_is_a_warning_with_the_count(
    ctx: Ctx, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pred = _table(tmp_path, ctx.pred_w, "p.parquet", lambda x: _set(x, "frame_id", [0, 9]))
    assert main(_mw(ctx, tmp_path, pred=pred)) == 0
    assert "1 of 2 rows are on frame_ids without ground truth" in caplog.text


def test_overwrite_replaces_outputs(ctx: Ctx, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    assert main(_mw(ctx, tmp_path, out=str(out))) == 0
    first = out.read_text()
    assert _run(_mw(ctx, tmp_path, out=str(out))) == 2
    assert main([*_mw(ctx, tmp_path, out=str(out)), "--overwrite"]) == 0
    assert out.read_text() == first and json.loads(first)


def test_kitti_testing_split_without_labels_reads_unlabelled(ctx: Ctx, tmp_path: Path) -> None:
    """Only a split that has label_2/ requires every label file; testing/ has none and reads unlabelled."""
    import shutil

    from fsd.data.kitti import open_kitti

    root = tmp_path / "kitti"
    shutil.copytree(ctx.kitti / "training", root / "testing")
    shutil.rmtree(root / "testing" / "label_2")
    frame = open_kitti(root, "testing")[0]
    assert len(frame.boxes) == 0 and frame.num_points == 200
