"""Checkpoints: model, optimizer, schedule, AMP scaler, step, RNG states and the resolved config.

Written atomically (:func:`fsd.atomic.atomic_path`: temporary file in the same folder, fsync, ``os.replace``)
so a run killed mid-write keeps its previous checkpoint. Everything stored is a tensor or a plain Python
value, so ``torch.load`` runs with ``weights_only=True`` (no arbitrary pickles are executed when loading).
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fsd.atomic import atomic_path
from fsd.engine.config import RunConfig, stored_run_config
from fsd.models.build import build_model
from fsd.models.dense.model import DenseDetector
from fsd.models.fsd import FSD

FORMAT_VERSION = 1


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch (CPU and every CUDA device) generator states as tensors / plain values."""
    np_state = np.random.get_state(legacy=True)  # noqa: NPY002 - the global legacy generator is what we save
    assert isinstance(np_state, tuple)
    state: dict[str, Any] = {
        "python": list(random.getstate()[1]) + [random.getstate()[0], random.getstate()[2]],
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    py = state["python"]
    random.setstate((py[-2], tuple(py[:-2]), py[-1]))
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save({"format_version": FORMAT_VERSION, **payload}, tmp)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` (errors name the file)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # a truncated or foreign file: say which
        raise ValueError(f"checkpoint {path}: cannot be read ({type(e).__name__}: {e})") from e
    if not isinstance(data, dict) or "model" not in data:
        raise ValueError(f"checkpoint {path}: not an fsd checkpoint (no 'model' entry)")
    if data.get("format_version", 0) > FORMAT_VERSION:
        raise ValueError(f"checkpoint {path}: format {data['format_version']} is newer than {FORMAT_VERSION}")
    return data


def model_from_checkpoint(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[FSD | DenseDetector, RunConfig]:
    """The detector and the resolved run config stored in a checkpoint (weights loaded, eval mode)."""
    state = load_checkpoint(path, map_location=device)
    if "config" not in state:
        raise ValueError(f"checkpoint {path}: no 'config' entry; it was not written by fsd train")
    cfg = stored_run_config(state["config"], f"checkpoint {path}")
    model = build_model(cfg)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as e:
        raise ValueError(f"checkpoint {path}: weights do not fit the model of its config: {e}") from e
    model.to(device).eval()
    return model, cfg
