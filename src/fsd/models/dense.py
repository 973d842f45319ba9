"""Dense BEV baselines (paper Sec. 4 comparisons): CenterPoint-Voxel and SST_center.

centerpoint: points -> dynamic VFE -> sparse 3D conv encoder (the encoder half of FSD's U-Net: submanifold stages,
             stride-2 sparse convs between them) -> dense BEV map (height collapsed into channels) -> SECOND/RPN
             2D neck (blocks at strides s, 2s, ... upsampled back to the BEV stride and concatenated) -> centre
             heatmap head.
sst_center:  points -> dynamic VFE -> single-stride sparse transformer (FSD's SST encoder) -> densified only at
             the head (BEV stride 1) -> centre heatmap head.

Head (CenterPoint): per-class Gaussian heatmaps trained with the CenterNet penalty-reduced focal loss; at the
centre cell of every GT box: sub-cell offset (2), z (1), log size (3), sin / cos yaw (2), L1. Decoding: 3x3
max-pool peaks, top-k per sample, per-class rotated NMS -> :class:`fsd.structures.Detections`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from fsd.models.config import SSTConfig, UNetConfig, VFEConfig
from fsd.models.encoders.voxel_feature import DynamicVFE, grid_shape, make_grid
from fsd.models.postprocess import select_boxes, to_detections
from fsd.nn import SparseConv3d, SparseTensor, SubMConv3d
from fsd.structures.batch import Detections, PointBatch

DenseVariant = Literal["centerpoint", "sst_center"]
LOSS_KEYS = ("loss_heatmap", "loss_offset", "loss_z", "loss_size", "loss_rot")
# Regression channels of the head, in order.
REG_CHANNELS = 8  # dx, dy, z, log l, log w, log h, sin yaw, cos yaw


@dataclass(frozen=True)
class NeckConfig:
    """SECOND/RPN-style 2D neck. Block i runs at stride ``bev_stride_of_encoder * 2**i`` with ``layers[i]`` 3x3
    convs of ``channels[i]``; every block is upsampled (transposed conv) to the head's BEV stride with
    ``up_channels[i]`` channels and the results are concatenated."""

    channels: tuple[int, ...] = (128, 256)
    layers: tuple[int, ...] = (5, 5)
    up_channels: tuple[int, ...] = (256, 256)


@dataclass(frozen=True)
class CenterHeadConfig:
    """Centre heatmap head: a shared 3x3 conv, then a heatmap branch and a regression branch (two convs each)."""

    shared_channels: int = 64
    head_channels: int = 64
    gaussian_overlap: float = 0.1
    min_radius: int = 2
    heatmap_weight: float = 1.0
    offset_weight: float = 1.0
    z_weight: float = 1.0
    size_weight: float = 1.0
    rot_weight: float = 1.0
    init_bias: float = -2.19
    max_per_sample: int = 500
    score_threshold: float = 0.1
    nms_iou: float | None = 0.2
    pre_max: int = 1000


@dataclass(frozen=True)
class DenseConfig:
    """The dense baseline. ``bev_stride``: head cells per voxel along x / y (centerpoint: a divisor of the
    encoder's stride ``2 ** (len(encoder.stage_channels) - 1)``; sst_center: 1). Lengths are metres."""

    class_names: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
    point_channels: tuple[str, ...] = ("x", "y", "z", "intensity", "elongation")
    tanh_channels: tuple[str, ...] = ("intensity", "elongation")
    point_range: tuple[float, float, float, float, float, float] = (-75.2, -75.2, -2.0, 75.2, 75.2, 4.0)
    variant: DenseVariant = "centerpoint"
    voxel_size: tuple[float, float, float] = (0.1, 0.1, 0.15)
    bev_stride: int = 8
    vfe: VFEConfig = field(default_factory=VFEConfig)
    encoder: UNetConfig = field(default_factory=lambda: UNetConfig(stage_channels=(16, 32, 64, 128),
                                                                   stage_blocks=(2, 3, 3, 3)))
    sst: SSTConfig = field(default_factory=SSTConfig)
    neck: NeckConfig = field(default_factory=NeckConfig)
    head: CenterHeadConfig = field(default_factory=CenterHeadConfig)

    def __post_init__(self) -> None:
        if not self.class_names:
            raise ValueError("DenseConfig.class_names: at least one class is required")
        if tuple(self.point_channels[:3]) != ("x", "y", "z"):
            raise ValueError(f"DenseConfig.point_channels must start with x, y, z, got {self.point_channels}")
        if self.variant not in ("centerpoint", "sst_center"):
            raise ValueError(f"DenseConfig.variant: {self.variant!r} is not one of centerpoint / sst_center")
        r = self.point_range
        if not (r[0] < r[3] and r[1] < r[4] and r[2] < r[5]):
            raise ValueError(f"DenseConfig.point_range {r} must be (xmin, ymin, zmin, xmax, ymax, zmax)")
        if any(v <= 0 for v in self.voxel_size):
            raise ValueError(f"DenseConfig.voxel_size must be positive, got {self.voxel_size}")
        e = self.encoder
        if not e.stage_channels or len(e.stage_channels) != len(e.stage_blocks):
            raise ValueError("DenseConfig.encoder: stage_channels and stage_blocks must have the same length")
        n = self.neck
        if not n.channels or not (len(n.channels) == len(n.layers) == len(n.up_channels)):
            raise ValueError("DenseConfig.neck: channels, layers and up_channels must have the same length")
        if self.variant == "centerpoint":
            if self.bev_stride < 1 or self.encoder_stride % self.bev_stride:
                raise ValueError(f"DenseConfig.bev_stride {self.bev_stride} must divide the encoder stride "
                                 f"{self.encoder_stride} (2 ** (len(encoder.stage_channels) - 1))")
        elif self.bev_stride != 1:
            raise ValueError(f"DenseConfig.bev_stride must be 1 for sst_center, got {self.bev_stride}")

    @property
    def encoder_stride(self) -> int:
        """Voxels per BEV cell after the sparse encoder (centerpoint) along x / y."""
        return 2 ** (len(self.encoder.stage_channels) - 1) if self.variant == "centerpoint" else 1

    @property
    def cell_size(self) -> tuple[float, float]:
        """Head cell size (x, y) in metres."""
        return (self.voxel_size[0] * self.bev_stride, self.voxel_size[1] * self.bev_stride)


def small_dense_config(variant: DenseVariant = "centerpoint", **overrides: object) -> DenseConfig:
    """CPU preset with the widths of :func:`fsd.models.config.small_config` (VFE 16/32, sparse stages 16/32/64
    at 0.3 m voxels, BEV stride 4 = 1.2 m cells; SST d_model 32), a 64/128 neck and 32-channel heads."""
    sst_voxel = (0.3, 0.3, 6.0)  # SST works on pillars: one voxel over the whole height
    cfg = DenseConfig(
        class_names=("Vehicle", "Pedestrian", "Cyclist"),
        point_channels=("x", "y", "z", "intensity"),
        tanh_channels=(),
        point_range=(-51.2, -51.2, -3.0, 51.2, 51.2, 3.0),
        variant=variant,
        voxel_size=(0.3, 0.3, 0.3) if variant == "centerpoint" else sst_voxel,
        bev_stride=4 if variant == "centerpoint" else 1,
        vfe=VFEConfig(channels=(16, 32)),
        encoder=UNetConfig(stage_channels=(16, 32, 64), stage_blocks=(1, 2, 2), out_channels=32),
        sst=SSTConfig(d_model=32, num_heads=4, num_layers=2, ffn_channels=64, window=(12, 12), out_channels=32),
        neck=NeckConfig(channels=(64, 128), layers=(2, 2), up_channels=(64, 64)),
        head=CenterHeadConfig(shared_channels=32, head_channels=32),
    )
    return dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- targets
def gaussian_radius(length: torch.Tensor, width: torch.Tensor, min_overlap: float) -> torch.Tensor:
    """CenterNet's Gaussian radius (cells) for boxes of (M,) ``length`` x ``width`` cells: the largest corner
    shift keeping IoU >= ``min_overlap`` (minimum of the three quadratic cases)."""
    h, w = length, width
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + torch.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + torch.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + torch.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return torch.minimum(torch.minimum(r1, r2), r3)


@dataclass
class CenterTargets:
    """Training targets of one batch.

    heatmap (B, K, H, W) float32 in [0, 1]; batch / label / iy / ix (M,) int64 centre cells of the kept GT boxes;
    reg (M, 8) float32 [dx, dy, z, log l, log w, log h, sin yaw, cos yaw].
    """

    heatmap: torch.Tensor
    batch: torch.Tensor
    label: torch.Tensor
    iy: torch.Tensor
    ix: torch.Tensor
    reg: torch.Tensor


def center_targets(
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    num_classes: int,
    bev_shape: tuple[int, int],
    origin: tuple[float, float],
    cell: tuple[float, float],
    min_overlap: float,
    min_radius: int,
) -> CenterTargets:
    """Per-class Gaussian heatmaps (element-wise max over boxes) and centre-cell regression targets.

    gt_boxes: per sample (M_b, 7+) boxes (x, y, z, l, w, h, yaw); gt_labels (M_b,) int64 (-1 = ignored).
    bev_shape (H, W) cells; origin (x_min, y_min) metres of cell (0, 0)'s corner; cell (dx, dy) metres.
    Boxes whose centre falls outside the map are skipped. sigma = (2 r + 1) / 6 with r the Gaussian radius.
    """
    h_, w_ = bev_shape
    dev = gt_boxes[0].device if gt_boxes else torch.device("cpu")
    heat = torch.zeros(len(gt_boxes), num_classes, h_, w_, device=dev)
    out_b, out_k, out_y, out_x, out_r = [], [], [], [], []
    ys = torch.arange(h_, device=dev, dtype=torch.float32)
    xs = torch.arange(w_, device=dev, dtype=torch.float32)
    for b, (boxes, labels) in enumerate(zip(gt_boxes, gt_labels)):
        if boxes.shape[0] == 0:
            continue
        boxes = boxes[:, :7].float()
        cx = (boxes[:, 0] - origin[0]) / cell[0]
        cy = (boxes[:, 1] - origin[1]) / cell[1]
        ix, iy = torch.floor(cx).long(), torch.floor(cy).long()
        ok = (labels >= 0) & (labels < num_classes) & (ix >= 0) & (ix < w_) & (iy >= 0) & (iy < h_)
        ok &= (boxes[:, 3] > 0) & (boxes[:, 4] > 0)
        if not bool(ok.any()):
            continue
        boxes, labels, cx, cy, ix, iy = boxes[ok], labels[ok], cx[ok], cy[ok], ix[ok], iy[ok]
        radius = gaussian_radius(boxes[:, 3] / cell[0], boxes[:, 4] / cell[1], min_overlap)
        radius = torch.clamp(radius.floor(), min=min_radius)
        sigma = (2 * radius + 1) / 6
        for j in range(boxes.shape[0]):
            r = int(radius[j])
            y0, y1 = max(int(iy[j]) - r, 0), min(int(iy[j]) + r + 1, h_)
            x0, x1 = max(int(ix[j]) - r, 0), min(int(ix[j]) + r + 1, w_)
            dy = ys[y0:y1] - iy[j].float()
            dx = xs[x0:x1] - ix[j].float()
            g = torch.exp(-(dy[:, None] ** 2 + dx[None, :] ** 2) / (2 * sigma[j] ** 2))
            k = int(labels[j])
            heat[b, k, y0:y1, x0:x1] = torch.maximum(heat[b, k, y0:y1, x0:x1], g)
        reg = torch.stack([cx - ix.float(), cy - iy.float(), boxes[:, 2], boxes[:, 3].log(), boxes[:, 4].log(),
                           boxes[:, 5].log(), torch.sin(boxes[:, 6]), torch.cos(boxes[:, 6])], dim=1)
        out_b.append(torch.full_like(ix, b))
        out_k.append(labels.long())
        out_y.append(iy)
        out_x.append(ix)
        out_r.append(reg)
    if not out_b:
        z = torch.zeros(0, dtype=torch.long, device=dev)
        return CenterTargets(heat, z, z, z, z, torch.zeros(0, REG_CHANNELS, device=dev))
    return CenterTargets(heat, torch.cat(out_b), torch.cat(out_k), torch.cat(out_y), torch.cat(out_x),
                         torch.cat(out_r))


def decode_boxes(
    reg: torch.Tensor, iy: torch.Tensor, ix: torch.Tensor, origin: tuple[float, float], cell: tuple[float, float]
) -> torch.Tensor:
    """(M, 8) regression at cells (iy, ix) (M,) -> (M, 7) boxes (x, y, z, l, w, h, yaw); inverse of the targets."""
    x = (ix.to(reg.dtype) + reg[:, 0]) * cell[0] + origin[0]
    y = (iy.to(reg.dtype) + reg[:, 1]) * cell[1] + origin[1]
    size = reg[:, 3:6].clamp(max=6.0).exp()
    yaw = torch.atan2(reg[:, 6], reg[:, 7])
    return torch.cat([x[:, None], y[:, None], reg[:, 2:3], size, yaw[:, None]], dim=1)


def penalty_reduced_focal_loss(logits: torch.Tensor, heatmap: torch.Tensor, alpha: float = 2.0,
                               beta: float = 4.0) -> torch.Tensor:
    """CenterNet focal loss summed over all cells (divide by the number of objects).

    logits / heatmap (B, K, H, W); cells with heatmap == 1 are positives, others negatives weighted by
    (1 - heatmap) ** beta.
    """
    logp = F.logsigmoid(logits)
    log1mp = F.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    pos = heatmap.eq(1).to(logits.dtype)
    pos_loss = -logp * (1 - p).pow(alpha) * pos
    neg_loss = -log1mp * p.pow(alpha) * (1 - heatmap).pow(beta) * (1 - pos)
    return pos_loss.sum() + neg_loss.sum()


def topk_peaks(heatmap: torch.Tensor, k: int) -> tuple[torch.Tensor, ...]:
    """Local maxima (3x3) of (B, K, H, W) scores, top ``k`` per sample.

    Returns scores, batch, label, iy, ix: (B * k',) each with k' = min(k, K * H * W).
    """
    bsz, nk, h, w = heatmap.shape
    peak = F.max_pool2d(heatmap, 3, stride=1, padding=1)
    scores = heatmap * (peak == heatmap).to(heatmap.dtype)
    kk = min(k, nk * h * w)
    top, idx = scores.reshape(bsz, -1).topk(kk, dim=1)
    label = idx // (h * w)
    iy = (idx % (h * w)) // w
    ix = idx % w
    batch = torch.arange(bsz, device=heatmap.device)[:, None].expand(bsz, kk)
    return top.flatten(), batch.flatten(), label.flatten(), iy.flatten(), ix.flatten()


# --------------------------------------------------------------------------- modules
def _conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
                         nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True))


class _SparseBlock(nn.Module):
    def __init__(self, conv: nn.Module, c: int) -> None:
        super().__init__()
        self.conv, self.norm = conv, nn.BatchNorm1d(c, eps=1e-3, momentum=0.01)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace_features(F.relu(self.norm(self.conv(x).features)))


class SparseEncoder3d(nn.Module):
    """The encoder half of FSD's sparse U-Net (same :class:`UNetConfig` stages): (V, C) voxel features ->
    SparseTensor at stride ``2 ** (stages - 1)`` in x, y and z."""

    def __init__(self, in_channels: int, cfg: UNetConfig, spatial_shape: tuple[int, int, int]) -> None:
        super().__init__()
        self.spatial_shape = spatial_shape
        ch = cfg.stage_channels
        stages = []
        for i, (c, n) in enumerate(zip(ch, cfg.stage_blocks)):
            layers: list[nn.Module] = []
            if i == 0:
                layers.append(_SparseBlock(SubMConv3d(in_channels, c, 3, bias=False, indice_key="subm0"), c))
            else:
                layers.append(_SparseBlock(SparseConv3d(ch[i - 1], c, 3, stride=2, padding=1, bias=False,
                                                        indice_key=f"down{i}"), c))
            layers.extend(_SparseBlock(SubMConv3d(c, c, 3, bias=False, indice_key=f"subm{i}"), c)
                          for _ in range(max(n - 1, 0)))
            stages.append(nn.Sequential(*layers))
        self.stages = nn.ModuleList(stages)
        self.out_channels = ch[-1]

    def forward(self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int) -> SparseTensor:
        x = SparseTensor(feats, coords, self.spatial_shape, batch_size)
        for stage in self.stages:
            x = stage(x)
        return x


class RPNNeck(nn.Module):
    """SECOND/RPN 2D neck: (B, C, H, W) -> (B, sum(up_channels), H * up, W * up) with ``up = in_stride / out``."""

    def __init__(self, in_channels: int, cfg: NeckConfig, upsample: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList()
        self.deblocks = nn.ModuleList()
        c_in = in_channels
        for i, (c, n, cu) in enumerate(zip(cfg.channels, cfg.layers, cfg.up_channels)):
            layers = [_conv_bn(c_in, c, stride=1 if i == 0 else 2)] + [_conv_bn(c, c) for _ in range(n)]
            self.blocks.append(nn.Sequential(*layers))
            u = upsample * 2**i
            up: nn.Module = (nn.ConvTranspose2d(c, cu, u, stride=u, bias=False) if u > 1
                             else nn.Conv2d(c, cu, 1, bias=False))
            self.deblocks.append(nn.Sequential(up, nn.BatchNorm2d(cu, eps=1e-3, momentum=0.01),
                                               nn.ReLU(inplace=True)))
            c_in = c
        self.out_channels = sum(cfg.up_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = []
        h, w = x.shape[-2] * self._up, x.shape[-1] * self._up
        for block, deblock in zip(self.blocks, self.deblocks):
            x = block(x)
            y = deblock(x)
            # Odd sizes: strided blocks round up, so crop back to the stride-1 map's size.
            outs.append(F.pad(y, (0, max(w - y.shape[-1], 0), 0, max(h - y.shape[-2], 0)))[..., :h, :w])
        return torch.cat(outs, dim=1)

    @property
    def _up(self) -> int:
        first = self.deblocks[0][0]
        return int(first.stride[0]) if isinstance(first, nn.ConvTranspose2d) else 1


class CenterHead(nn.Module):
    """(B, C, H, W) -> heatmap logits (B, K, H, W) and regression (B, 8, H, W)."""

    def __init__(self, in_channels: int, num_classes: int, cfg: CenterHeadConfig) -> None:
        super().__init__()
        self.shared = _conv_bn(in_channels, cfg.shared_channels)
        self.heatmap = nn.Sequential(_conv_bn(cfg.shared_channels, cfg.head_channels),
                                     nn.Conv2d(cfg.head_channels, num_classes, 3, padding=1))
        self.reg = nn.Sequential(_conv_bn(cfg.shared_channels, cfg.head_channels),
                                 nn.Conv2d(cfg.head_channels, REG_CHANNELS, 3, padding=1))
        nn.init.constant_(self.heatmap[-1].bias, cfg.init_bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.shared(x)
        return self.heatmap(s), self.reg(s)


class DenseDetector(nn.Module):
    """CenterPoint-Voxel / SST_center. ``model(batch, step)`` in training returns a dict of losses with ``loss``
    the total; ``model.predict(batch)`` returns one :class:`Detections` per sample."""

    def __init__(self, config: DenseConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.num_classes = len(cfg.class_names)
        self.spatial_shape = grid_shape(cfg.voxel_size, cfg.point_range)
        self.vfe = DynamicVFE(len(cfg.point_channels), cfg.vfe.channels)
        self.encoder: nn.Module
        self.neck: nn.Module
        if cfg.variant == "centerpoint":
            self.encoder = SparseEncoder3d(self.vfe.out_channels, cfg.encoder, self.spatial_shape)
            nz = self.spatial_shape[0]
            for _ in range(len(cfg.encoder.stage_channels) - 1):
                nz = (nz - 1) // 2 + 1  # stride-2, kernel-3, padding-1 sparse conv
            self.neck = RPNNeck(self.encoder.out_channels * nz, cfg.neck, cfg.encoder_stride // cfg.bev_stride)
            head_in = self.neck.out_channels
        else:
            from fsd.models.encoders.sst import SSTEncoder

            self.encoder = SSTEncoder(self.vfe.out_channels, cfg.sst, self.spatial_shape[0])
            self.neck = nn.Identity()
            head_in = cfg.sst.out_channels * self.spatial_shape[0]
        self.head = CenterHead(head_in, self.num_classes, cfg.head)
        self.register_buffer("_anchor", torch.zeros(()), persistent=False)

    # ------------------------------------------------------------------ geometry
    @property
    def origin(self) -> tuple[float, float]:
        return (self.config.point_range[0], self.config.point_range[1])

    def _prepare(self, batch: PointBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Configured channels, range crop, tanh. -> points (N, C) float32, batch_idx (N,) int64."""
        cfg = self.config
        cols = []
        for name in cfg.point_channels:
            if name not in batch.channels:
                raise KeyError(f"PointBatch.channels {batch.channels} lacks channel {name!r} the model expects")
            cols.append(batch.channels.index(name))
        pts = batch.points[:, cols].to(torch.float32)
        r = torch.tensor(cfg.point_range, dtype=pts.dtype, device=pts.device)
        keep = ((pts[:, :3] >= r[:3]) & (pts[:, :3] < r[3:])).all(dim=1) & torch.isfinite(pts).all(dim=1)
        pts, bidx = pts[keep], batch.batch_idx[keep].long()
        for name in cfg.tanh_channels:
            if name in cfg.point_channels:
                j = cfg.point_channels.index(name)
                pts[:, j] = torch.tanh(pts[:, j])
        return pts, bidx

    def bev_features(self, batch: PointBatch) -> torch.Tensor:
        """(B, C_head_in, H, W) BEV features at the head's stride (zeros where no voxel is active)."""
        cfg = self.config
        pts, bidx = self._prepare(batch)
        bsz = batch.batch_size
        if pts.shape[0] == 0:
            pts = pts.new_zeros(1, pts.shape[1])  # one dummy point keeps the shapes; it is removed below
            pts[0, :3] = pts.new_tensor(cfg.point_range[:3])
            bidx = bidx.new_zeros(1)
            empty = True
        else:
            empty = False
        grid = make_grid(pts[:, :3], bidx, bsz, cfg.voxel_size, cfg.point_range)
        vfeat = self.vfe(pts, grid)
        if empty:
            vfeat = vfeat * 0.0
        if cfg.variant == "centerpoint":
            sp = self.encoder(vfeat, grid.coords, bsz)
            bev = sp.to_bev()
        else:
            feats = self.encoder(vfeat, grid.coords)
            bev = SparseTensor(feats, grid.coords, grid.spatial_shape, bsz, validate=False).to_bev()
        return self.neck(bev)

    def forward_maps(self, batch: PointBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Heatmap logits (B, K, H, W) and regression maps (B, 8, H, W)."""
        return self.head(self.bev_features(batch))

    def targets(self, batch: PointBatch, bev_shape: tuple[int, int]) -> CenterTargets:
        h = self.config.head
        return center_targets(batch.gt_boxes, batch.gt_labels, self.num_classes, bev_shape, self.origin,
                              self.config.cell_size, h.gaussian_overlap, h.min_radius)

    # ------------------------------------------------------------------ train / predict
    def forward(self, batch: PointBatch, step: int = 0) -> dict[str, torch.Tensor]:  # type: ignore[override]
        """Training losses (``step`` is unused; kept for the FSD interface)."""
        if not self.training:
            raise RuntimeError("DenseDetector.forward computes training losses; use model.predict() in eval mode")
        hm_logits, reg_map = self.forward_maps(batch)
        t = self.targets(batch, (hm_logits.shape[-2], hm_logits.shape[-1]))
        return self.loss(hm_logits, reg_map, t)

    def loss(self, hm_logits: torch.Tensor, reg_map: torch.Tensor, t: CenterTargets) -> dict[str, torch.Tensor]:
        """Heatmap focal loss and L1 regression, each divided by max(1, number of objects)."""
        h = self.config.head
        num = max(int(t.batch.numel()), 1)
        # The loss runs in float32 even under autocast (log-sigmoid of bf16 logits is too coarse for the focal term).
        hm = penalty_reduced_focal_loss(hm_logits.float(), t.heatmap) / num
        pred = reg_map.float()[t.batch, :, t.iy, t.ix]  # (M, 8)
        diff = (pred - t.reg).abs()
        zero = reg_map.float().sum() * 0.0
        out = {
            "loss_heatmap": hm * h.heatmap_weight,
            "loss_offset": diff[:, 0:2].sum() / num * h.offset_weight + zero,
            "loss_z": diff[:, 2].sum() / num * h.z_weight + zero,
            "loss_size": diff[:, 3:6].sum() / num * h.size_weight + zero,
            "loss_rot": diff[:, 6:8].sum() / num * h.rot_weight + zero,
        }
        out["loss"] = sum((out[k] for k in LOSS_KEYS), zero)
        return out

    @torch.no_grad()
    def predict(self, batch: PointBatch) -> list[Detections]:
        """One Detections per sample (the model is switched to eval mode)."""
        self.eval()
        hm_logits, reg_map = self.forward_maps(batch)
        return self.decode(torch.sigmoid(hm_logits.float()), reg_map.float(), batch.batch_size)

    def decode(self, heatmap: torch.Tensor, reg_map: torch.Tensor, batch_size: int) -> list[Detections]:
        """Scores (B, K, H, W) in [0, 1] and regression (B, 8, H, W) -> per-sample Detections (top-k peaks, score
        threshold, per-class rotated BEV NMS, at most ``head.max_per_sample``)."""
        h = self.config.head
        scores, b, label, iy, ix = topk_peaks(heatmap, h.pre_max)
        ok = scores > h.score_threshold
        scores, b, label, iy, ix = scores[ok], b[ok], label[ok], iy[ok], ix[ok]
        boxes = decode_boxes(reg_map[b, :, iy, ix], iy, ix, self.origin, self.config.cell_size)
        keep = select_boxes(boxes, scores, label, b, h.nms_iou, h.score_threshold, h.max_per_sample)
        return to_detections(boxes[keep], scores[keep], label[keep], b[keep], batch_size, self.config.class_names)


def num_bev_cells(config: DenseConfig) -> int:
    """H * W cells of the head's BEV map (grows with the square of the range)."""
    nz, ny, nx = grid_shape(config.voxel_size, config.point_range)
    s = config.bev_stride
    if config.variant == "centerpoint":
        e = config.encoder_stride
        ny, nx = math.ceil(ny / e) * (e // s), math.ceil(nx / e) * (e // s)
    return ny * nx
