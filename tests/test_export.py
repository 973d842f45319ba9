"""ONNX export: onnxruntime gives PyTorch's detections (same count, boxes within 1e-4 m / rad, scores within
1e-5) on the real AV2 sweep and on synthetic sweeps of other sizes; standard ops only, opset 18, dynamic
sizes; ``fsd export``, ``fsd.load(DIR)`` and ``fsd detect --backend onnxruntime`` run it."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnx", reason="the export extra is not installed (pip install 'fsd[export]')")
pytest.importorskip("onnxruntime", reason="the export extra is not installed (pip install 'fsd[export]')")

import onnx  # noqa: E402

import fsd  # noqa: E402
from fsd.cli import main  # noqa: E402
from fsd.config import to_dict  # noqa: E402
from fsd.engine.checkpoint import save_checkpoint  # noqa: E402
from fsd.engine.config import load_run_config  # noqa: E402
from fsd.export.exporter import example_batch, export_fsd, flat_tensors  # noqa: E402
from fsd.export.runtime import OnnxDetector  # noqa: E402
from fsd.models.build import build_model  # noqa: E402
from fsd.models.fsd import FSD  # noqa: E402
from fsd.models.group_correction import GEOMETRY_CHANNELS  # noqa: E402
from fsd.models.grouping import Grouping  # noqa: E402
from fsd.models.sir import SIR, SIRBlock  # noqa: E402
from fsd.structures import PointBatch  # noqa: E402

# An untrained model scores every point about 0.1: with these thresholds every point is foreground and every
# proposal is kept, so that the comparison covers grouping, SIR, the head, NMS and group correction, and no
# point sits on a selection threshold (where float rounding could flip it).
LOW = ["model.head.score_threshold=0.0", "model.grouping.score_thresholds=[0.0, 0.0, 0.0]"]


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> object:
    # FSD's multi-threaded CPU path is not reproducible to the millimetre from run to run (which pooling
    # kernel runs depends on the thread count and sizes, and ties / summation order then differ; the same
    # model twice differs by up to 1e-3 m on these sweeps), so the comparison runs the host code on one
    # thread, where PyTorch repeats itself exactly.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield None
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def small() -> tuple[FSD, object]:
    cfg = load_run_config("small", LOW)
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model, FSD)
    return model.eval(), cfg


@pytest.fixture(scope="module")
def exported(small: tuple[FSD, object], tmp_path_factory: pytest.TempPathFactory) -> Path:
    model, cfg = small
    return export_fsd(model, cfg, tmp_path_factory.mktemp("export") / "small")  # type: ignore[arg-type]


def assert_same_rows(ref: torch.Tensor, got: torch.Tensor, atol: float, what: str) -> torch.Tensor:
    """Rows of ``got`` equal to those of ``ref`` within ``atol``, up to the order of ties (an untrained model
    scores many boxes alike, and equal scores may sort either way); -> the matching permutation."""
    assert got.shape == ref.shape, f"{what}: {tuple(got.shape)} != {tuple(ref.shape)}"
    if ref.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long)
    dist = torch.cdist(ref.double(), got.double(), p=float("inf"))
    match = dist.argmin(dim=1)
    assert torch.unique(match).numel() == ref.shape[0], f"{what}: rows do not match one to one"
    worst = float(dist[torch.arange(ref.shape[0]), match].max())
    assert worst <= atol, f"{what}: max difference {worst:.3g} > {atol}"
    return match


def assert_same_detections(
    model: FSD,
    onnx_det: OnnxDetector,
    batch: PointBatch,
    box_atol: float = 1e-4,
    score_atol: float = 1e-5,
    intermediates: bool = True,
) -> int:
    ref, got = model.predict(batch), onnx_det.predict(batch)
    if intermediates:  # point segmentation and votes, stage-1 proposals
        _, inter = model.predict_with_intermediates(batch)
        _, got_inter = onnx_det.model.predict_with_intermediates(batch)
        torch.testing.assert_close(got_inter.seg_scores, inter.seg_scores, atol=1e-5, rtol=0)
        torch.testing.assert_close(got_inter.votes, inter.votes, atol=1e-4, rtol=0)
        assert inter.proposals is not None and got_inter.proposals is not None
        assert_same_rows(inter.proposals.boxes, got_inter.proposals.boxes, box_atol, "proposals")
    total = 0
    for r, g in zip(ref, got):
        assert len(r) == len(g)
        match = assert_same_rows(r.boxes, g.boxes, box_atol, "boxes (m / rad)")
        torch.testing.assert_close(g.scores[match], r.scores, atol=score_atol, rtol=0)
        assert torch.equal(g.labels[match], r.labels)
        total += len(r)
    return total


def test_graphs_are_opset_18_standard_ops_with_dynamic_sizes(exported: Path) -> None:
    manifest = json.loads((exported / "manifest.json").read_text())
    assert set(manifest["graphs"]) == {
        "vfe",
        "encoder",
        "seg_head",
        "sir",
        "head",
        "gc.sir",
        "gc.cls",
        "gc.reg",
    }
    for name, file in manifest["graphs"].items():
        graph = onnx.load(str(exported / file))
        onnx.checker.check_model(graph)
        assert {o.domain for o in graph.opset_import} <= {"", "ai.onnx"}
        assert max(o.version for o in graph.opset_import) >= 18
        assert {n.domain for n in graph.graph.node} <= {"", "ai.onnx"}, f"{name}: custom ops"
        for inp in graph.graph.input:
            assert inp.type.tensor_type.shape.dim[0].dim_param, f"{name}.{inp.name}: fixed first axis"
    assert max(manifest["max_abs_error_on_example"].values()) < 1e-4


@pytest.mark.parametrize(("points", "seed"), [(3000, 1), (9000, 2)])
def test_onnxruntime_equals_pytorch_on_synthetic_sweeps(
    small: tuple[FSD, object], exported: Path, points: int, seed: int
) -> None:
    model, _ = small
    n = assert_same_detections(model, OnnxDetector(exported), example_batch(model, points, seed))
    assert n > 0


def test_onnxruntime_equals_pytorch_on_the_real_av2_sweep(
    small: tuple[FSD, object], exported: Path, av2_log: Path
) -> None:
    from fsd.data.av2 import read_sweep

    model, _ = small
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    points = read_sweep(sweep, model.config.point_channels)
    near = np.abs(points[:, :2]).max(axis=1) < 30.0  # a 60 m square keeps the test short on 2 cores
    batch = PointBatch.from_points(points[near], model.config.point_channels)
    assert assert_same_detections(model, OnnxDetector(exported), batch) > 0


def test_fsd_load_and_the_cli_run_an_export(
    small: tuple[FSD, object], exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, cfg = small
    det = fsd.load(exported)
    batch = example_batch(model, 2500, 5)
    out = det(batch.points.numpy())
    ref = model.predict(batch)[0]
    assert len(out) == len(ref) and isinstance(det.detector, OnnxDetector)
    # fsd export from a checkpoint, then fsd detect --backend onnxruntime on a sweep file
    ckpt = save_checkpoint(tmp_path / "m.pt", {"model": model.state_dict(), "config": to_dict(cfg)})
    out_dir = tmp_path / "exp"
    assert main(["export", str(ckpt), "--out", str(out_dir)]) == 0
    assert main(["export", str(ckpt), "--out", str(out_dir)]) == 2  # exists: refused, not overwritten
    import pyarrow as pa
    import pyarrow.feather as feather

    pts = batch.points.numpy()
    sweep = tmp_path / "sweep.feather"
    cols = {c: pts[:, i] for i, c in enumerate(("x", "y", "z", "intensity"))}
    feather.write_feather(pa.table(cols), str(sweep))
    capsys.readouterr()
    args = [
        "detect",
        "--backend",
        "onnxruntime",
        "--ckpt",
        str(out_dir),
        str(sweep),
        "--out",
        str(tmp_path / "b.png"),
    ]
    assert main(args) == 0
    assert "boxes with score" in capsys.readouterr().out
    assert main(["detect", "--ckpt", str(out_dir), str(sweep)]) == 2  # a folder needs --backend onnxruntime


@pytest.fixture(scope="module")
def unet(tmp_path_factory: pytest.TempPathFactory) -> tuple[FSD, Path]:
    # The small preset with its sparse U-Net (3 stages, 16/32/64): the same graph as the waymo preset's
    # 5-stage U-Net, small enough to export in seconds.
    cfg = load_run_config(
        "small", [*LOW, "model.encoder.kind=unet", "model.encoder.voxel_size=[0.3, 0.3, 0.3]"]
    )
    torch.manual_seed(1)
    model = build_model(cfg)
    assert isinstance(model, FSD)
    model.eval()
    example = example_batch(model, 1500, 0)
    return model, export_fsd(model, cfg, tmp_path_factory.mktemp("export") / "unet", example)


def test_sparse_unet_exports_with_host_kernel_maps(unet: tuple[FSD, Path]) -> None:
    model, folder = unet
    graph = onnx.load(str(folder / "encoder.onnx"))
    names = [i.name for i in graph.graph.input]
    # kernel maps are graph inputs, split by kernel offset (the centre of a submanifold map is the identity)
    assert "subm0_in_0" in names and "down1_out_26" in names and "subm0_in_13" not in names
    det = OnnxDetector(folder)
    assert assert_same_detections(model, det, example_batch(model, 2500, 3)) > 0


# ------------------------------------------------------------------ every graph against its module
# The SIR and U-Net graphs rewrite their module's forward on host-built indices (ONNX cannot take the
# library's pooling kernels or kernel-map builders); the other graphs trace the module's own method. Each is
# compared here with the method FSD calls, on random inputs, for every release preset's configuration (full
# size, a few hundred rows), so that a component change the rewrite does not follow fails here.
PRESETS = ["small", "waymo", "waymo_sst", "av2"]


def calibrate_norms(model: FSD, batch: PointBatch) -> None:
    """BatchNorm statistics of ``batch``'s own activations (VFE, encoder, segmentation trunk), so that an
    untrained model's features are O(1) at every layer: with fresh statistics a deep untrained U-Net's output
    shrinks to ~1e-4, and then any graph would pass an absolute 1e-4 comparison."""
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in norms:
        m.momentum = 1.0  # the running statistics become those of this batch
    points, batch_idx = model.prepare(batch)
    grid = model.voxelize(points, batch_idx, 1)
    model.train()
    with torch.no_grad():
        model.seg_head(model.encode(points, grid))
    model.eval()
    for m in norms:
        m.momentum = 0.1


def assert_close_to_scale(got: torch.Tensor, ref: torch.Tensor, rel: float, what: str) -> None:
    """max |got - ref| <= rel * max |ref|: a missed layer shows at the outputs' own scale, whatever it is."""
    assert got.shape == ref.shape, f"{what}: {tuple(got.shape)} != {tuple(ref.shape)}"
    if ref.numel() == 0:
        return
    scale = float(ref.abs().max())
    err = float((got - ref).abs().max())
    assert scale > 0 and err <= rel * scale, f"{what}: max difference {err:.3g}, outputs up to {scale:.3g}"


def _stage_calls(model: FSD, gen: torch.Generator) -> dict[str, tuple[object, ...]]:
    """Random call arguments of each stage's method, shaped as FSD calls it."""
    from fsd.ops.groups import Groups

    batch = example_batch(model, 1500, 7)
    points, batch_idx = model.prepare(batch)
    grid = model.voxelize(points, batch_idx, 1)
    v = grid.coords.shape[0]
    calls: dict[str, tuple[object, ...]] = {
        "vfe": (points, grid),
        "encoder": (torch.randn(v, model.vfe.out_channels, generator=gen), grid.coords, 1),
        "seg_head": (torch.randn(300, model.point_feat_channels, generator=gen),),
    }

    def sir_args(sir: torch.nn.Module, rows: int, groups: int) -> tuple[object, ...]:
        assert isinstance(sir, SIR)
        rel_c = 3 if sir is model.sir else GEOMETRY_CHANNELS
        first = sir.blocks[0]
        assert isinstance(first, SIRBlock)
        c = first.in_channels - (rel_c if first.concat_rel else 0)
        ids = torch.sort(torch.randint(0, groups, (rows,), generator=gen)).values
        ids[:groups] = torch.arange(groups)  # every group has a row
        ids = torch.sort(ids).values
        feats = torch.randn(rows, c, generator=gen)
        refeed = feats[:, : sir.refeed_channels] if sir.refeed_channels else None
        return feats, torch.randn(rows, rel_c, generator=gen), ids, Groups.from_ids(ids, groups), refeed

    if model.sir is not None:
        calls["sir"] = sir_args(model.sir, 400, 37)
    m = 37
    head_in = torch.randn(m, model.group_features.out_channels, generator=gen)
    calls["head"] = (head_in,) if model.config.head.score_all_classes else (
        head_in, torch.randint(0, len(model.config.class_names), (m,), generator=gen)
    )  # fmt: skip
    if model.gc is not None:
        calls["gc.sir"] = sir_args(model.gc.sir, 500, 23)
        c = model.gc.sir.out_channels
        calls["gc.cls"] = (torch.randn(23, c, generator=gen),)
        calls["gc.reg"] = (torch.randn(23, c, generator=gen),)
    return calls


@pytest.mark.parametrize("preset", PRESETS)
def test_every_graph_computes_its_modules_method(preset: str) -> None:
    from fsd.export.graphs import HeadGraph
    from fsd.export.stages import stages_of, submodule

    gen = torch.Generator().manual_seed(3)
    torch.manual_seed(3)
    model = build_model(load_run_config(preset))
    assert isinstance(model, FSD)
    calibrate_norms(model, example_batch(model, 1500, 7))
    # In float64, so that a rewrite is held to its module's arithmetic (they agree to ~1e-15 of the outputs'
    # scale), not to float32 rounding, which grows with depth and would hide a small drift.
    model.double()
    with torch.no_grad():
        calls = {
            name: tuple(
                a.double() if isinstance(a, torch.Tensor) and a.is_floating_point() else a for a in args
            )
            for name, args in _stage_calls(model, gen).items()
        }
        stages = stages_of(model)
        assert {s.name for s in stages} == set(calls)
        for stage in stages:
            module = submodule(model, stage.name)
            args = calls[stage.name]
            ref = flat_tensors(getattr(module, stage.method)(*args))
            feeds = stage.inputs(module, args)
            got = flat_tensors(stage.twin(module).eval()(*feeds.values()))
            assert len(got) == len(ref), f"{preset} {stage.name}: {len(got)} outputs, module {len(ref)}"
            for g, r in zip(got, ref):
                assert_close_to_scale(g, r, 1e-10, f"{preset} {stage.name}")
        # the gather form of the class-split head forward, for every preset's head
        labels = torch.randint(0, len(model.config.class_names), (37,), generator=gen)
        feats = torch.randn(37, model.group_features.out_channels, generator=gen, dtype=torch.float64)
        want = [t for t in model.head(feats, labels) if t is not None]
        for g, r in zip(HeadGraph(model.head)(feats, labels), want, strict=True):
            assert_close_to_scale(g, r, 1e-10, f"{preset} head.forward")


# ------------------------------------------------------------------ the release's components in CI
# The waymo preset's switches (U-Net with input conv, residual laterals, z grid 32 and unpadded z at stage 3;
# SIR with re-fed raw channels and the normed relative MLP; per-class heads scoring every group; SIR2 with raw
# channels, the release's residual code and the second NMS) at small widths and a 40 m range: the full-size
# export (below) takes minutes, this one seconds.
# An untrained model at the release's initialisation (PyTorch's default output layers) regresses boxes and
# votes tens of metres off, where float32 rounding alone exceeds the metric tolerances; the focal-prior start
# keeps them near their groups (the initialisation is no part of the exported graphs).
PRIOR_INIT = ["model.seg.output_init=prior", "model.head.output_init=prior", "model.gc.output_init=prior"]
WAYMO_SMALL = [
    *LOW,
    *PRIOR_INIT,
    "model.point_range=[-20.0, -20.0, -2.0, 20.0, 20.0, 4.0]",
    "model.encoder.voxel_size=[0.4, 0.4, 0.2]",
    "model.encoder.vfe.channels=[16, 16]",
    "model.encoder.unet.stage_channels=[8, 8, 16, 16, 16]",
    "model.encoder.unet.stage_blocks=[1, 2, 2, 2, 2]",
    "model.encoder.unet.out_channels=16",
    "model.seg.hidden=[32, 32]",
    "model.sir.hidden=32",
    "model.head.shared=[64, 64]",
    "model.head.class_hidden=[32, 32]",
    # num_blocks restated: an override of one gc.sir field resets the others to SIRConfig's defaults
    # (num_blocks 3; fsd.config's nested overrides of a default-factory field, see the report of this branch)
    "model.gc.sir.num_blocks=6",
    "model.gc.sir.hidden=32",
    "model.gc.mlp=[64, 64]",
]


# waymo_sst's switches (SST with cosine attention and BatchNorm, the rest as waymo) at small width
WAYMO_SST_SMALL = [
    *LOW,
    *PRIOR_INIT,
    "model.point_range=[-20.0, -20.0, -2.0, 20.0, 20.0, 4.0]",
    "model.encoder.vfe.channels=[16, 16, 32]",
    "model.encoder.sst.d_model=32",
    "model.encoder.sst.num_heads=4",
    "model.encoder.sst.num_layers=4",
    "model.encoder.sst.ffn_channels=64",
    "model.encoder.sst.out_channels=32",
    *WAYMO_SMALL[-7:],
]
SIZES = ("channels", "stage_blocks", "d_model", "num_heads", "num_layers", "hidden")


def _switches(c: object) -> dict[str, object]:
    return {k: v for k, v in vars(c).items() if not any(w in k for w in SIZES)}


@pytest.mark.parametrize(("preset", "overrides"), [("waymo", WAYMO_SMALL), ("waymo_sst", WAYMO_SST_SMALL)])
def test_release_switches_at_small_width_onnxruntime_equals_pytorch(
    tmp_path: Path, av2_log: Path, preset: str, overrides: list[str]
) -> None:
    from fsd.data.av2 import read_sweep

    cfg = load_run_config(preset, overrides)
    release = load_run_config(preset).model
    # the same components as the preset: only widths, depths and the range differ
    for name in ("unet", "sst"):
        assert _switches(getattr(cfg.model.encoder, name)) == _switches(getattr(release.encoder, name))
    for a, b in [(cfg.model.sir, release.sir), (cfg.model.gc.sir, release.gc.sir)]:
        assert _switches(a) == _switches(b)
    assert cfg.model.head.score_all_classes and cfg.model.gc.raw_channels
    assert cfg.model.gc.residual_code == "release" and cfg.model.gc.final_nms_iou is not None
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model, FSD)
    calibrate_norms(model, example_batch(model, 3000, 1))
    det = OnnxDetector(export_fsd(model, cfg, tmp_path / preset, example_batch(model, 1500, 0)))
    assert assert_same_detections(model, det, example_batch(model, 3000, 2)) > 0
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    pts = read_sweep(sweep, ("x", "y", "z", "intensity"))
    pts = np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], axis=1)  # AV2 has no elongation
    near = np.abs(pts[:, :2]).max(axis=1) < 10.0  # 15k points
    assert assert_same_detections(model, det, PointBatch.from_points(pts[near], cfg.model.point_channels)) > 0


# The full-size waymo preset groups the points of one class only (Vehicle; the others' thresholds are 1.0,
# above any sigmoid score). With every class's threshold at 0, every class would group the same points (the
# untrained model scores every point alike), and the release's head scores each of those near-identical
# groups for every class: NMS then chooses between near-duplicate boxes whose scores differ by a few float32
# ulps, and which one survives depends on the last bit, in PyTorch itself too (measured on the synthetic
# 2.5k sweep of seed 2: two class-2 candidates of the groups of classes 0 and 2, scores 0.199539006 /
# 0.199539080, yaws 1.03e-4 rad apart; onnxruntime keeps the other one, and so does PyTorch at 2 threads
# against itself at 1). That case is checked before NMS below; after NMS it is not the same detections
# for any two float32 runs, whatever the backend.
ONE_GROUPING_CLASS = [
    "model.head.score_threshold=0.0",
    "model.grouping.score_thresholds={Vehicle: 0.0, Pedestrian: 1.0, Cyclist: 1.0}",
]


def stage1_candidates(model: FSD, batch: PointBatch) -> tuple[Grouping, torch.Tensor, torch.Tensor]:
    """The grouping and every stage-1 candidate before NMS (boxes (R, 7), scores (R,)): FSD's stages up to
    the head, as :meth:`FSD._detect` calls them."""
    with torch.no_grad():
        pts, bidx = model.prepare(batch)
        grid = model.voxelize(pts, bidx, 1)
        points, _, _ = model.segment(pts, bidx, model.encode(pts, grid))
        fields = model.pre_voxelize(points)
        grouping = model.group(fields, 1, 0, training=False)
        preds = model.recognise(fields, grouping)
    return grouping, preds.boxes, torch.sigmoid(preds.logits)


@pytest.mark.skipif(
    not os.environ.get("FSD_EXPORT_WAYMO"),
    reason="the waymo preset's export and checks take about 2 minutes on 2 cores; set FSD_EXPORT_WAYMO=1 to "
    "run it",
)
def test_waymo_preset_onnxruntime_equals_pytorch(tmp_path: Path, av2_log: Path) -> None:
    import dataclasses

    from fsd.data.av2 import read_sweep

    # The segmentation trunk's BatchNorm eps at 1e-3 (the preset: the release's 1e-5): its untrained channels
    # that are near constant on the calibration sweep are scaled by up to 1 / sqrt(eps) on the real one; at
    # 1e-5 (316x) the real sweep's boxes differed by 0.017 m between PyTorch and onnxruntime (both float32;
    # the synthetic sweeps below held 1e-4; one thread, 22 Dec 2026).
    cfg = load_run_config("waymo", [*ONE_GROUPING_CLASS, *PRIOR_INIT, "model.seg.norm_eps=1e-3"])
    torch.manual_seed(0)
    model = build_model(cfg)
    assert isinstance(model, FSD)
    calibrate_norms(model, example_batch(model, 3000, 1))
    # one onnxruntime thread as one torch thread: the test runs under the team's one-thread lock
    det = OnnxDetector(export_fsd(model, cfg, tmp_path / "waymo", example_batch(model, 1200, 0)), threads=1)
    for points, seed in [(2500, 2), (2500, 3), (4000, 4)]:
        assert assert_same_detections(model, det, example_batch(model, points, seed)) > 0
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    pts = read_sweep(sweep, ("x", "y", "z", "intensity"))
    pts = np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], axis=1)  # AV2 has no elongation
    near = np.abs(pts[:, :2]).max(axis=1) < 12.0
    av2 = PointBatch.from_points(pts[near], cfg.model.point_channels)
    # The detections only: on the real sweep's density the untrained U-Net (statistics calibrated on a
    # synthetic 3k sweep) outputs features up to ~5e3 and segmentation logits up to ~1.6e3, where float32 is
    # ~1e-3 absolute: on the same inputs PyTorch's own logits differ from float64 by 6.9e-4, onnxruntime's by
    # 7.6e-4, so a point's score may differ by 1.5e-4 in either. The boxes and scores after SIR and group
    # correction (LayerNorm'd, O(1)) hold 1e-4 / 1e-5.
    assert assert_same_detections(model, det, av2, intermediates=False) > 0

    # Every class grouped (the near-ties above): the same groups and the same candidates before NMS, row by
    # row, within the same tolerances.
    every = dataclasses.replace(
        model.config, grouping=dataclasses.replace(model.config.grouping, score_thresholds=(0.0, 0.0, 0.0))
    )
    model.config = det.model.config = every
    batch = example_batch(model, 2500, 2)
    g_ref, boxes_ref, scores_ref = stage1_candidates(model, batch)
    g, boxes, scores = stage1_candidates(det.model, batch)
    assert torch.equal(g.group_ids, g_ref.group_ids) and torch.equal(g.point_idx, g_ref.point_idx)
    assert boxes.shape[0] > 100
    torch.testing.assert_close(boxes, boxes_ref, atol=1e-4, rtol=0)
    torch.testing.assert_close(scores, scores_ref, atol=1e-5, rtol=0)
