"""Neural-network layers shared by the models: sparse 3D convolutions and a sparse Sequential."""

from fsd.nn.sparse_conv import (
    SparseConv3d,
    SparseInverseConv3d,
    SparseModule,
    SparseSequential,
    SubMConv3d,
    apply_features,
)
from fsd.ops.sparse_conv import SparseTensor

__all__ = [
    "SparseConv3d",
    "SparseInverseConv3d",
    "SparseModule",
    "SparseSequential",
    "SparseTensor",
    "SubMConv3d",
    "apply_features",
]
