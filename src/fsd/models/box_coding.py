"""Box codes. Boxes are (x, y, z, l, w, h, yaw), gravity centre, yaw CCW from +x (metres, radians).

Group code (stage 1), relative to a group centre c: [x - cx, y - cy, z - cz, log l, log w, log h, sin yaw, cos
yaw]. Residual code (stage 2), in the canonical frame of a RoI r: [R(-yaw_r)(x - x_r), log(l/l_r), log(w/w_r),
log(h/h_r), sin(yaw - yaw_r), cos(yaw - yaw_r)] (``metric``). The release's residual code (``release``,
mmdet3d's DeltaXYZWLHRBBoxCoder in the RoI frame): [dx / d_r, dy / d_r, dz / h_r, log ratios, yaw - yaw_r]
with (dx, dy, dz) = R(-yaw_r)(x - x_r), d_r = sqrt(l_r^2 + w_r^2) the RoI's BEV diagonal and the target
heading first flipped by pi when that brings it within pi/2 of the RoI (7 numbers).

A symmetric object (most cars from a single sweep) looks the same at yaw and yaw + pi. Plain L1 on (sin, cos)
then pulls the prediction towards the mean of the two, (0, 0), where the decoded angle is arbitrary; the
flip-aware losses compare against the nearer of the two headings (``flip_to_nearest``, ``flip_min_l1``) and a
separate direction logit decides the sign. Its target depends on the GT heading alone (``direction_bin``, as
SECOND / mmdet3d's direction classifier): which half-turn of width pi, starting at an offset, the heading
lies in; ``heading_from_bin`` puts the regressed axis into that half-turn, whichever of its two modes was
regressed.
"""

from __future__ import annotations

import torch

from fsd.ops.iou3d import box_corners

CODE_SIZE = 8
_MIN_SIZE = 1e-3


def encode_group(boxes: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """boxes (M, 7), centres (M, 3) -> codes (M, 8)."""
    dims = boxes[:, 3:6].clamp(min=_MIN_SIZE)
    return torch.cat([boxes[:, :3] - centres, dims.log(), boxes[:, 6:7].sin(), boxes[:, 6:7].cos()], dim=1)


def decode_group(codes: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """codes (M, 8), centres (M, 3) -> boxes (M, 7)."""
    dims = codes[:, 3:6].clamp(max=6.0).exp()
    yaw = torch.atan2(codes[:, 6], codes[:, 7])[:, None]
    return torch.cat([codes[:, :3] + centres, dims, yaw], dim=1)


def rotate_z(xyz: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate (M, 3) vectors by (M,) angles about +z (CCW)."""
    c, s = angle.cos(), angle.sin()
    x = xyz[:, 0] * c - xyz[:, 1] * s
    y = xyz[:, 0] * s + xyz[:, 1] * c
    return torch.stack([x, y, xyz[:, 2]], dim=1)


def encode_residual(boxes: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """boxes (M, 7) targets, rois (M, 7) -> residual codes (M, 8) in each RoI's canonical frame."""
    local = rotate_z(boxes[:, :3] - rois[:, :3], -rois[:, 6])
    ratio = (boxes[:, 3:6].clamp(min=_MIN_SIZE) / rois[:, 3:6].clamp(min=_MIN_SIZE)).log()
    dyaw = boxes[:, 6:7] - rois[:, 6:7]
    return torch.cat([local, ratio, dyaw.sin(), dyaw.cos()], dim=1)


def decode_residual(codes: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """codes (M, 8), rois (M, 7) -> boxes (M, 7)."""
    centre = rotate_z(codes[:, :3], rois[:, 6]) + rois[:, :3]
    dims = rois[:, 3:6] * codes[:, 3:6].clamp(max=4.0).exp()
    yaw = rois[:, 6:7] + torch.atan2(codes[:, 6], codes[:, 7])[:, None]
    yaw = torch.atan2(yaw.sin(), yaw.cos())
    return torch.cat([centre, dims, yaw], dim=1)


RELEASE_RESIDUAL_SIZE = 7


def encode_residual_release(boxes: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """boxes (M, 7) targets, rois (M, 7) -> the release's residual codes (M, 7); the target heading is flipped
    to within pi/2 of the RoI first, so the code's angle lies in [-pi/2, pi/2]."""
    local = rotate_z(boxes[:, :3] - rois[:, :3], -rois[:, 6])
    diag = rois[:, 3:5].clamp(min=_MIN_SIZE).pow(2).sum(dim=1).sqrt()
    h = rois[:, 5].clamp(min=_MIN_SIZE)
    offset = torch.stack([local[:, 0] / diag, local[:, 1] / diag, local[:, 2] / h], dim=1)
    ratio = (boxes[:, 3:6].clamp(min=_MIN_SIZE) / rois[:, 3:6].clamp(min=_MIN_SIZE)).log()
    dyaw = wrap_angle(flip_to_nearest(boxes[:, 6], rois[:, 6]) - rois[:, 6]).clamp(
        -torch.pi / 2, torch.pi / 2
    )
    return torch.cat([offset, ratio, dyaw[:, None]], dim=1)


def decode_residual_release(codes: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """codes (M, 7) of :func:`encode_residual_release`, rois (M, 7) -> boxes (M, 7)."""
    diag = rois[:, 3:5].clamp(min=_MIN_SIZE).pow(2).sum(dim=1).sqrt()
    local = torch.stack([codes[:, 0] * diag, codes[:, 1] * diag, codes[:, 2] * rois[:, 5]], dim=1)
    centre = rotate_z(local, rois[:, 6]) + rois[:, :3]
    dims = rois[:, 3:6] * codes[:, 3:6].clamp(max=4.0).exp()
    yaw = wrap_angle(rois[:, 6] + codes[:, 6])
    return torch.cat([centre, dims, yaw[:, None]], dim=1)


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angles (radians) wrapped to [-pi, pi)."""
    return torch.remainder(angle + torch.pi, 2 * torch.pi) - torch.pi


def flip_to_nearest(yaw: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """``yaw`` or ``yaw + pi``, whichever is nearer to ``reference`` (same shapes, radians), wrapped."""
    flip = wrap_angle(yaw - reference).abs() > torch.pi / 2
    return wrap_angle(torch.where(flip, yaw + torch.pi, yaw))


def direction_bin(yaw: torch.Tensor, offset: float) -> torch.Tensor:
    """(M,) headings (radians) -> (M,) bool: the heading lies in [offset + pi, offset + 2 pi) (mod 2 pi)
    rather than in [offset, offset + pi)."""
    return torch.remainder(yaw - offset, 2 * torch.pi) >= torch.pi


def heading_from_bin(yaw: torch.Tensor, upper: torch.Tensor, offset: float) -> torch.Tensor:
    """(M,) regressed headings whose axis (yaw mod pi) is kept, (M,) bool half-turns of
    :func:`direction_bin` -> (M,) headings in [-pi, pi): the axis moved into [offset, offset + pi), plus pi
    where ``upper``. ``heading_from_bin(y, direction_bin(y, o), o) == wrap_angle(y)`` for every y."""
    axis = torch.remainder(yaw - offset, torch.pi) + offset
    return wrap_angle(axis + torch.pi * upper.to(yaw.dtype))


def flip_min_l1(pred_sincos: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """(M, 2) predicted (sin, cos), (M,) target yaw -> (M,) L1 to the nearer of (sin, cos) of yaw and of
    yaw + pi."""
    t = torch.stack([yaw.sin(), yaw.cos()], dim=1)
    same = (pred_sincos - t).abs().sum(dim=1)
    flipped = (pred_sincos + t).abs().sum(dim=1)
    return torch.minimum(same, flipped)


def flip_min_corner_loss(
    pred: torch.Tensor, target: torch.Tensor, delta: float = 1.0, per_corner: bool = False
) -> torch.Tensor:
    """(M, 7) predicted and target boxes -> (M,) corner loss: mean over the 8 corners of the Huber distance
    (``delta`` metres) to the target or its heading-flipped copy, whichever is nearer: for the whole box, or
    corner by corner with ``per_corner`` (the release's get_corner_loss_lidar)."""
    pc = box_corners(pred)
    flipped = target.clone()
    flipped[:, 6] = flipped[:, 6] + torch.pi
    dists = [(pc - box_corners(t)).norm(dim=-1) for t in (target, flipped)]  # (M, 8) each

    def huber(d: torch.Tensor) -> torch.Tensor:
        return torch.where(d < delta, 0.5 * d**2 / delta, d - 0.5 * delta)

    if per_corner:
        return huber(torch.minimum(dists[0], dists[1])).mean(dim=1)
    return torch.minimum(huber(dists[0]).mean(dim=1), huber(dists[1]).mean(dim=1))
