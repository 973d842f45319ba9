"""Dense BEV baselines: CenterPoint-Voxel (sparse 3D encoder -> BEV -> 2D neck -> centre head) and SST_center
(sparse transformer, densified only at the head), with the FSD interface."""

from fsd.models.dense.config import (
    CenterHeadConfig,
    DenseConfig,
    DenseVariant,
    NeckConfig,
    small_dense_config,
)

__all__ = [
    "CenterHeadConfig",
    "DenseConfig",
    "DenseDetector",
    "DenseVariant",
    "NeckConfig",
    "small_dense_config",
]


def __getattr__(name: str) -> object:
    # The detector is imported lazily so that configs load without the sparse-conv ops.
    if name == "DenseDetector":
        from fsd.models.dense.model import DenseDetector

        return DenseDetector
    raise AttributeError(name)
