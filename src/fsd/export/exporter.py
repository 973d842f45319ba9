"""``export_fsd``: FSD -> one ONNX graph per network stage (opset 18, dynamic sizes, standard ops only).

The example sweep is run once through the PyTorch model with every point foreground and every proposal kept,
so that each stage is called; its inputs become the tracing examples. Each graph twin is checked against its
submodule on those inputs before it is written, and onnxruntime against the twin after (1e-4 at most, else
nothing is written).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fsd.config import to_dict
from fsd.engine.config import RunConfig
from fsd.export.runtime import FORMAT_VERSION, MANIFEST, ort_session
from fsd.export.stages import Stage, stages_of, submodule
from fsd.models.fsd import FSD
from fsd.structures.batch import PointBatch

OPSET = 18


def flat_tensors(x: Any) -> list[torch.Tensor]:
    """The tensors of a (nested) tuple / list output, in order; None and other values are left out."""
    if isinstance(x, torch.Tensor):
        return [x]
    if isinstance(x, tuple | list):
        return [t for v in x for t in flat_tensors(v)]
    return []


def _copy(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        return x.detach().clone()
    if isinstance(x, tuple | list):
        return type(x)(_copy(v) for v in x)
    return x


def example_batch(model: FSD, points: int = 4000, seed: int = 0) -> PointBatch:
    """A synthetic sweep inside the model's range: ground, boxes of points (enough for every stage)."""
    cfg = model.config
    rng = np.random.default_rng(seed)
    r = np.asarray(cfg.point_range, dtype=np.float64)
    low, high = r[:3] * 0.5, r[3:] * 0.5
    xyz = rng.uniform(low, high, (points, 3))
    extra = rng.uniform(0.0, 1.0, (points, len(cfg.point_channels) - 3))
    return PointBatch.from_points(np.concatenate([xyz, extra], 1).astype(np.float32), cfg.point_channels)


def _capture_config(model: FSD) -> Any:
    cfg = model.config
    k = len(cfg.class_names)
    grouping = dataclasses.replace(cfg.grouping, score_thresholds=(0.0,) * k)
    head = dataclasses.replace(cfg.head, score_threshold=0.0)
    return dataclasses.replace(cfg, grouping=grouping, head=head)


def record_calls(
    model: FSD, stages: list[Stage], batch: PointBatch
) -> dict[str, tuple[tuple[Any, ...], Any]]:
    """One ``model.predict(batch)`` on the CPU; per stage, the arguments and output of its first call.

    The method each stage computes is wrapped on the instance (as the runtime replaces it), so that methods
    other than ``forward`` (``SparseHead.forward_all``) are recorded too."""
    calls: dict[str, tuple[tuple[Any, ...], Any]] = {}

    def recorder(name: str, method: Any) -> Any:
        def record(*args: Any, **kwargs: Any) -> Any:
            if kwargs:  # the graphs take positional inputs only
                raise TypeError(f"export: stage {name} was called with keyword arguments {sorted(kwargs)}")
            output = method(*args)
            # copies: FSD updates some outputs in place afterwards (refinement rounds)
            if name not in calls:
                calls[name] = (_copy(args), _copy(output))
            return output

        return record

    modules = [submodule(model, s.name) for s in stages]
    for s, module in zip(stages, modules):
        setattr(module, s.method, recorder(s.name, getattr(module, s.method)))
    try:
        model.predict(batch.to("cpu"))
    finally:
        for s, module in zip(stages, modules):
            delattr(module, s.method)
    return calls


def export_fsd(
    model: FSD,
    run_config: RunConfig,
    out_dir: str | Path,
    example: PointBatch | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``out_dir/{stage}.onnx`` and ``out_dir/manifest.json``; returns ``out_dir``.

    The folder appears whole (written beside it, then renamed); an existing one is an error unless
    ``overwrite``.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(
            f"{out_dir}: exists; pass overwrite=True (fsd export --overwrite) to replace it"
        )
    model = copy.deepcopy(model).cpu().eval()
    stages = stages_of(model)
    example = example if example is not None else example_batch(model)
    saved = model.config
    model.config = _capture_config(model)
    try:
        calls = record_calls(model, stages, example)
    finally:
        model.config = saved
    not_called = [s.name for s in stages if s.name not in calls]
    if not_called:
        raise ValueError(
            f"export: the example sweep never reached stage(s) {not_called}; give a denser sweep"
        )

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        files: dict[str, str] = {}
        errors: dict[str, float] = {}
        for stage in stages:
            module = submodule(model, stage.name)
            args, reference = calls[stage.name]
            feeds = stage.inputs(module, args)
            twin = stage.twin(module).eval()
            with torch.no_grad():
                mine = flat_tensors(twin(*feeds.values()))
            ref = flat_tensors(reference)
            err = max((float((a - b).abs().max()) for a, b in zip(mine, ref) if a.numel()), default=0.0)
            if len(mine) != len(ref) or err > 1e-4:
                raise RuntimeError(f"export: graph {stage.name} differs from its submodule by {err:.3g}")
            file = f"{stage.name}.onnx"
            dynamic = stage.dynamic(feeds)
            dynamic.update({o: {0: f"{o}_0"} for o in stage.outputs})
            # Grad mode on while tracing: attention then takes its plain (exportable) path, not the fused
            # inference kernel. Nothing is trained.
            with torch.enable_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                torch.onnx.export(
                    twin,
                    tuple(feeds.values()),
                    str(tmp / file),
                    input_names=list(feeds),
                    output_names=list(stage.outputs),
                    dynamic_axes=dynamic,
                    opset_version=OPSET,
                    dynamo=False,
                )
            session = ort_session(tmp / file)
            names = {i.name for i in session.get_inputs()}
            outs = session.run(None, {k: v.detach().numpy() for k, v in feeds.items() if k in names})
            ort_err = max(
                (float(np.abs(o - m.detach().numpy()).max()) for o, m in zip(outs, mine) if m.numel()),
                default=0.0,
            )
            if ort_err > 1e-4:
                raise RuntimeError(f"export: onnxruntime's {file} differs from its twin by {ort_err:.3g}")
            files[stage.name] = file
            errors[stage.name] = max(err, ort_err)
        manifest = {
            "format_version": FORMAT_VERSION,
            "opset": OPSET,
            "graphs": files,
            "max_abs_error_on_example": errors,
            "config": to_dict(run_config),
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        tmp.chmod(0o755)  # mkdtemp's folder is private; the export is an ordinary output folder
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
