"""The model-side view of a PointBatch: configured channels, cropped to the range, tanh where configured."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from fsd.structures.batch import PointBatch


def prepare_points(
    batch: PointBatch,
    point_channels: Sequence[str],
    point_range: Sequence[float],
    tanh_channels: Sequence[str] = (),
) -> tuple[torch.Tensor, torch.Tensor]:
    """-> points (N', len(point_channels)) float32, finite and inside ``point_range`` (6,); batch_idx (N',).

    A channel the model expects but the batch lacks is a KeyError naming it.
    """
    cols = []
    for name in point_channels:
        if name not in batch.channels:
            raise KeyError(f"PointBatch.channels {batch.channels} lacks channel {name!r} the model expects")
        cols.append(batch.channels.index(name))
    pts = batch.points[:, cols].to(torch.float32)
    r = torch.tensor(tuple(point_range), dtype=pts.dtype, device=pts.device)
    xyz = pts[:, :3]
    keep = ((xyz >= r[:3]) & (xyz < r[3:])).all(dim=1) & torch.isfinite(pts).all(dim=1)
    pts, bidx = pts[keep], batch.batch_idx[keep].long()
    for name in tanh_channels:
        if name in point_channels:
            j = list(point_channels).index(name)
            pts[:, j] = torch.tanh(pts[:, j])
    return pts, bidx
