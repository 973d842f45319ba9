"""Which FSD submodules become ONNX graphs, and the host code around each graph.

A :class:`Stage` names a submodule of :class:`fsd.models.fsd.FSD` (``vfe``, ``encoder``, ``seg_head``,
``sir``, ``head``, ``gc.sir``, ``gc.cls``, ``gc.reg``). ``inputs`` turns that submodule's call arguments into
the graph's dense inputs (host code: the indices it would derive itself), ``outputs`` turns the graph's
outputs back into what the submodule returns. The exporter and the runtime use the same two functions, so the
graphs see at run time exactly what they saw when exported. Everything else FSD does (range crop,
voxelization, pre-voxelization, foreground selection, connected components, NMS, points in RoIs, box decoding)
is FSD's own code, run on the host between the graphs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from fsd.export import graphs
from fsd.models.encoders.sparse_unet import SparseUNet
from fsd.models.encoders.sst import SSTEncoder, window_partition
from fsd.models.encoders.voxel_feature import VoxelGrid
from fsd.models.fsd import FSD
from fsd.models.sir import SIR
from fsd.nn import SparseConv3d
from fsd.ops.groups import Groups
from fsd.ops.sparse_conv import KernelMap, build_strided_map, build_subm_map

Feeds = dict[str, torch.Tensor]


@dataclass(frozen=True)
class Stage:
    """name: graph file stem and the submodule's attribute path in FSD; outputs: graph output names."""

    name: str
    twin: Callable[[nn.Module], nn.Module]
    inputs: Callable[[nn.Module, tuple[Any, ...]], Feeds]
    outputs: tuple[str, ...]
    wrap: Callable[[list[torch.Tensor]], Any]
    # axes of each input that vary with the sweep (rows, voxels, groups, windows)
    dynamic: Callable[[Feeds], dict[str, dict[int, str]]]
    # the submodule's method FSD calls, that the graph computes (and the runtime replaces)
    method: str = "forward"


def _rows(feeds: Feeds) -> dict[str, dict[int, str]]:
    # Every input's first axis varies; 2-D masks (windows x slots) vary in both.
    return {
        k: ({0: f"{k}_0", 1: f"{k}_1"} if v.dtype == torch.bool else {0: f"{k}_0"}) for k, v in feeds.items()
    }


def _vfe_inputs(module: nn.Module, args: tuple[Any, ...]) -> Feeds:
    points, grid = args
    assert isinstance(grid, VoxelGrid)
    return {"points": points, "point2voxel": grid.point2voxel, "centres": grid.centres}


def sst_plan(encoder: SSTEncoder, coords: torch.Tensor, dtype: torch.dtype) -> Feeds:
    """Per attention layer i: ``rel_i`` (``SSTEncoder.position_input``), ``slot_i`` (V,) = window * T_i + rank
    in window, and ``pad_i`` (W_i, T_i) True where a window has no voxel."""
    out: Feeds = {}
    for i in range(len(encoder.layers)):
        win, local = window_partition(coords, encoder.cfg.window, shift=i % 2 == 1)
        rel = encoder.position_input(local, coords, dtype)  # as SSTEncoder.forward computes it
        order = torch.argsort(win, stable=True)
        counts = torch.bincount(win)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.empty_like(win)
        rank[order] = torch.arange(win.shape[0], device=win.device) - starts[win[order]]
        t = int(counts.max())
        slot = win * t + rank
        pad = torch.ones(counts.shape[0] * t, dtype=torch.bool, device=win.device)
        pad[slot] = False
        out.update({f"rel_{i}": rel, f"slot_{i}": slot, f"pad_{i}": pad.reshape(-1, t)})
    return out


def _sst_inputs(module: nn.Module, args: tuple[Any, ...]) -> Feeds:
    feats, coords = args[0], args[1]
    assert isinstance(module, SSTEncoder)
    return {"feats": feats, **sst_plan(module, coords, feats.dtype)}


def unet_plan(unet: SparseUNet, coords: torch.Tensor, batch_size: int) -> Feeds:
    """The kernel maps the U-Net builds for these voxels (the same functions it calls), split by offset."""
    kmaps: dict[str, KernelMap] = {}
    c, shape = coords, unet.spatial_shape
    for i, stage in enumerate(unet.encoder):
        if i > 0:
            assert isinstance(stage, nn.Sequential)
            down = stage[0].conv
            assert isinstance(down, SparseConv3d)
            km = build_strided_map(c, shape, batch_size, down.kernel_size, down.stride, down.padding)
            kmaps[f"down{i}"] = km
            c, shape = km.out_coords, km.out_shape
        kmaps[f"subm{i}"] = build_subm_map(c, shape, (3, 3, 3))
    feeds: Feeds = {}
    for name in graphs.unet_map_names(unet):
        km = kmaps[name]
        if km.subm and km.identity_offset != graphs.CENTRE:
            raise ValueError(f"kernel map {name}: identity offset {km.identity_offset}, expected the centre")
        for k in range(graphs.KERNEL_OFFSETS):
            if km.subm and k == graphs.CENTRE:
                continue
            a, b = km.bounds[k], km.bounds[k + 1]
            feeds[f"{name}_in_{k}"] = km.in_idx[a:b]
            feeds[f"{name}_out_{k}"] = km.out_idx[a:b]
        feeds[f"{name}_rows"] = torch.zeros(km.num_out)
    return feeds


def _unet_inputs(module: nn.Module, args: tuple[Any, ...]) -> Feeds:
    feats, coords, batch_size = args
    assert isinstance(module, SparseUNet)
    return {"feats": feats, **unet_plan(module, coords, int(batch_size))}


def _sir_inputs(module: nn.Module, args: tuple[Any, ...]) -> Feeds:
    feats, rel, ids, groups = args[:4]
    refeed = args[4] if len(args) > 4 else None
    assert isinstance(groups, Groups) and isinstance(module, SIR)
    # a (M,) tensor whose length is the number of groups (ONNX takes sizes from shapes)
    feeds = {"feats": feats, "rel": rel, "ids": ids, "group_rows": torch.zeros(groups.num_groups)}
    if module.refeed_channels:
        if refeed is None:
            raise ValueError(f"SIR: refeed needs {module.refeed_channels} channels, got None")
        feeds["refeed"] = refeed
    return feeds


def _one(outs: list[torch.Tensor]) -> torch.Tensor:
    return outs[0]


def _pair(outs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    return outs[0], outs[1]


def _head_outputs(outs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    return outs[0], outs[1], (outs[2] if len(outs) > 2 else None)


def _module_graph(method: str) -> Callable[[nn.Module], nn.Module]:
    return lambda m: graphs.ModuleGraph(m, method)


def _dense(name: str) -> Stage:
    return Stage(name, _module_graph("forward"), lambda m, a: {"feats": a[0]}, ("out",), _one, _rows)


def _head(model: FSD) -> Stage:
    direction = ("direction",) if model.head.has_direction else ()
    if model.config.head.score_all_classes:  # the release: every class head on every group
        return Stage(
            "head",
            _module_graph("forward_all"),
            lambda m, a: {"feats": a[0]},
            ("logits", "codes", *direction),
            _head_outputs,
            _rows,
            method="forward_all",
        )
    return Stage(
        "head",
        graphs.HeadGraph,
        lambda m, a: {"feats": a[0], "group_class": a[1]},
        ("logits", "codes", *direction),
        _head_outputs,
        _rows,
    )


def stages_of(model: FSD) -> list[Stage]:
    """The graphs of ``model``: what its configuration uses, in call order."""
    if model.config.variant not in ("fsd", "nogc"):
        raise NotImplementedError(f"ONNX export covers the fsd / nogc variants, not {model.config.variant!r}")
    if isinstance(model.encoder, SSTEncoder):
        encoder = Stage("encoder", graphs.SSTGraph, _sst_inputs, ("voxel_feats",), _one, _rows)
    else:
        encoder = Stage("encoder", graphs.UNetGraph, _unet_inputs, ("voxel_feats",), _one, _rows)
    out = [
        Stage("vfe", graphs.VFEGraph, _vfe_inputs, ("voxel_feats",), _one, _rows),
        encoder,
        Stage(
            "seg_head",
            _module_graph("forward"),
            lambda m, a: {"feats": a[0]},
            ("logits", "votes"),
            _pair,
            _rows,
        ),
    ]
    sir = ("point_feats", "group_feats")
    if model.sir is not None:
        out.append(Stage("sir", graphs.SIRGraph, _sir_inputs, sir, _pair, _rows))
    out.append(_head(model))
    if model.gc is not None:
        out.append(Stage("gc.sir", graphs.SIRGraph, _sir_inputs, sir, _pair, _rows))
        out += [_dense("gc.cls"), _dense("gc.reg")]
    return out


def submodule(model: nn.Module, path: str) -> nn.Module:
    m = model
    for part in path.split("."):
        m = getattr(m, part)
    return m
