"""Sparse voxel encoders and the voxel feature encoder."""
