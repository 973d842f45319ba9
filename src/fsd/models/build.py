"""The one place a detector is built from its config: FSD, or a dense baseline (CenterPoint-Voxel /
SST_center).

:func:`build_model` takes an :class:`~fsd.models.config.FSDConfig` (FSD) or any config with ``architecture``,
``model`` and ``dense`` sections (the run config of ``fsd train``: ``architecture`` picks the model,
``model`` configures FSD and ``dense`` the dense baselines). The data pipeline reads the task (class list,
point channels, range) from ``model``, so a dense run must use the same class list and a subset of its
channels.
"""

from __future__ import annotations

from typing import Protocol

import torch
from torch import nn

from fsd.models.config import FSDConfig
from fsd.models.dense.config import DenseConfig
from fsd.models.dense.model import DenseDetector
from fsd.models.fsd import FSD

ARCHITECTURES = ("fsd", "centerpoint", "sst_center")


class ModelSections(Protocol):
    """The parts of a run config that choose and configure the detector (``fsd.engine.config.RunConfig``)."""

    @property
    def architecture(self) -> str: ...

    @property
    def model(self) -> FSDConfig: ...

    @property
    def dense(self) -> DenseConfig: ...


def build_model(config: FSDConfig | ModelSections) -> FSD | DenseDetector:
    """``FSD(config)`` for a model config; for a run config ``FSD(config.model)`` or
    ``DenseDetector(config.dense)`` by ``config.architecture``."""
    if isinstance(config, FSDConfig):
        return FSD(config)
    arch = config.architecture
    if arch == "fsd":
        return FSD(config.model)
    if arch not in ARCHITECTURES:
        raise ValueError(f"architecture: {arch!r} is not one of {', '.join(ARCHITECTURES)}")
    dense, model = config.dense, config.model
    if dense.variant != arch:
        raise ValueError(
            f"architecture is {arch!r} but dense.variant is {dense.variant!r}; set both the same"
        )
    if tuple(dense.class_names) != tuple(model.class_names):
        raise ValueError(
            f"dense.class_names {dense.class_names} must equal model.class_names {model.class_names} "
            "(the data pipeline labels boxes with model.class_names)"
        )
    missing = [c for c in dense.point_channels if c not in model.point_channels]
    if missing:
        raise ValueError(
            f"dense.point_channels {dense.point_channels}: {missing} not in model.point_channels "
            f"{model.point_channels} (the batches carry model.point_channels)"
        )
    return DenseDetector(dense)


def model_device(model: nn.Module) -> torch.device:
    """The device of a model's parameters (CPU for a model without any): where its inputs must go."""
    for p in model.parameters():
        return p.device
    for b in model.buffers():
        return b.device
    return torch.device("cpu")
