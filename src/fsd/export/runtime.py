"""Run an exported FSD with onnxruntime: the graphs of ``fsd export`` inside FSD's own host code.

:class:`OnnxDetector` rebuilds the FSD of the export's config with NaN weights and gives each exported
submodule an :class:`OrtForward` that runs its graph through onnxruntime (CPU), so the data-dependent steps
between the graphs are exactly the library's. Needs ``pip install fsd[export]``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fsd.engine.config import stored_run_config
from fsd.export.stages import Stage, stages_of, submodule
from fsd.models.fsd import FSD
from fsd.structures.batch import Detections, PointBatch
from fsd.structures.task import Task

MANIFEST = "manifest.json"
FORMAT_VERSION = 1


def ort_session(path: Path, threads: int | None = None) -> Any:
    """An onnxruntime CPU session of one graph (ImportError with the install hint when it is absent);
    ``threads``: intra-op threads (default: onnxruntime's, one per core)."""
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise ImportError("running an exported model needs onnxruntime: pip install 'fsd[export]'") from e
    opts = ort.SessionOptions()
    opts.log_severity_level = 3  # no shape-inference warnings for the dynamic axes
    if threads is not None:
        opts.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


class OrtForward:
    """The method of one FSD submodule that its stage computes (``forward``, or ``SparseHead.forward_all``),
    run as its graph: host inputs -> onnxruntime -> the method's return value. Bound on the submodule itself,
    so that every holder of it (``FSD.sir`` and the group features that call it, ``GroupCorrection.sir``)
    runs the graph; its other methods (``decode``, ``decoded_votes``: no learned weights) stay as they are."""

    def __init__(self, stage: Stage, module: nn.Module, session: Any) -> None:
        self.stage = stage
        self.module = module
        self.session = session
        self.input_names = [i.name for i in session.get_inputs()]

    def __call__(self, *args: Any) -> Any:
        feeds = self.stage.inputs(self.module, args)
        missing = [n for n in self.input_names if n not in feeds]
        if missing:
            raise ValueError(f"graph {self.stage.name}: host code gave no {missing}")
        arrays = {n: np.ascontiguousarray(feeds[n].detach().cpu().numpy()) for n in self.input_names}
        outs = self.session.run(None, arrays)
        return self.stage.wrap([torch.from_numpy(np.asarray(o)) for o in outs])


def read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: no {MANIFEST}; not a folder written by fsd export")
    manifest = json.loads(path.read_text())
    if manifest.get("format_version", 0) > FORMAT_VERSION:
        raise ValueError(f"{path}: format {manifest['format_version']} is newer than {FORMAT_VERSION}")
    return dict(manifest)


class OnnxDetector:
    """``predict(batch) -> list[Detections]`` of an exported FSD, on the CPU (a :class:`Detector`)."""

    def __init__(self, folder: str | Path, threads: int | None = None) -> None:
        folder = Path(folder)
        manifest = read_manifest(folder)
        self.config = stored_run_config(manifest["config"], f"{folder}")
        model = FSD(self.config.model).eval()
        with torch.no_grad():
            # The skeleton's own weights are never used: NaN makes any use show in the outputs.
            for p in model.parameters():
                p.fill_(float("nan"))
        for stage in stages_of(model):
            file = folder / manifest["graphs"][stage.name]
            if not file.is_file():
                raise FileNotFoundError(f"{folder}: graph {file.name} of stage {stage.name} is missing")
            module = submodule(model, stage.name)
            setattr(module, stage.method, OrtForward(stage, module, ort_session(file, threads)))
        self.model = model
        self.manifest = manifest

    @property
    def task(self) -> Task:
        return self.config.task

    def predict(self, batch: PointBatch) -> list[Detections]:
        out = self.model.predict(batch.to("cpu"))
        assert isinstance(out, list)
        return out
