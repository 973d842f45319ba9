"""The detector of a run config: FSD, or a dense baseline (CenterPoint-Voxel / SST_center).

``RunConfig.architecture`` picks the model; ``RunConfig.model`` (FSDConfig) configures FSD and
``RunConfig.dense`` (DenseConfig) the dense baselines. The data pipeline reads the class list and point
channels from ``RunConfig.model``, so a dense run must use the same class list and a subset of its channels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torch import nn

if TYPE_CHECKING:
    from fsd.engine.config import RunConfig

ARCHITECTURES = ("fsd", "centerpoint", "sst_center")


def build_model(run_config: RunConfig) -> nn.Module:
    """``FSD(run_config.model)`` or ``DenseDetector(run_config.dense)`` by ``run_config.architecture``."""
    arch = getattr(run_config, "architecture", "fsd")
    if arch == "fsd":
        from fsd.models.fsd import FSD

        return FSD(run_config.model)
    if arch not in ARCHITECTURES:
        raise ValueError(f"architecture: {arch!r} is not one of {', '.join(ARCHITECTURES)}")
    from fsd.models.dense.model import DenseDetector

    dense = run_config.dense
    if dense.variant != arch:
        raise ValueError(
            f"architecture is {arch!r} but dense.variant is {dense.variant!r}; set both the same"
        )
    if tuple(dense.class_names) != tuple(run_config.model.class_names):
        raise ValueError(
            f"dense.class_names {dense.class_names} must equal model.class_names "
            f"{run_config.model.class_names} "
            "(the data pipeline labels boxes with model.class_names)"
        )
    missing = [c for c in dense.point_channels if c not in run_config.model.point_channels]
    if missing:
        raise ValueError(
            f"dense.point_channels {dense.point_channels}: {missing} not in model.point_channels "
            f"{run_config.model.point_channels} (the batches carry model.point_channels)"
        )
    return DenseDetector(dense)
