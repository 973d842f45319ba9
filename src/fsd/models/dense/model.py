"""Dense BEV baseline detectors (paper Sec. 4 comparisons): CenterPoint-Voxel and SST_center.

centerpoint: points -> dynamic VFE -> sparse 3D conv encoder (the encoder half of FSD's U-Net: submanifold
             stages, stride-2 sparse convs between them) -> dense BEV map (height collapsed into channels) ->
             SECOND/RPN 2D neck (blocks at strides s, 2s, ... upsampled back to the BEV stride and
             concatenated) -> centre heatmap head.
sst_center:  points -> dynamic VFE -> single-stride sparse transformer (FSD's SST encoder) -> densified only
             at the head (BEV stride 1) -> centre heatmap head.

Head (CenterPoint): per-class Gaussian heatmaps trained with the CenterNet penalty-reduced focal loss; at the
centre cell of every GT box: sub-cell offset (2), z (1), log size (3), sin / cos yaw (2), L1. Decoding: 3x3
max-pool peaks, top-k per sample, per-class rotated NMS -> :class:`fsd.structures.Detections`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from fsd.models.config import UNetConfig
from fsd.models.dense.config import CenterHeadConfig, DenseConfig, NeckConfig
from fsd.models.dense.targets import (
    REG_CHANNELS,
    CenterTargets,
    center_targets,
    decode_boxes,
    penalty_reduced_focal_loss,
    topk_peaks,
)
from fsd.models.encoders.sparse_unet import set_norm_momentum
from fsd.models.encoders.voxel_feature import DynamicVFE, grid_shape, make_grid
from fsd.models.inputs import prepare_points
from fsd.models.postprocess import select_boxes, to_detections
from fsd.nn import SparseConv3d, SparseTensor, SubMConv3d
from fsd.structures.batch import Detections, PointBatch

LOSS_KEYS = ("loss_heatmap", "loss_offset", "loss_z", "loss_size", "loss_rot")


def _conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.01),
        nn.ReLU(inplace=True),
    )


class _SparseBlock(nn.Module):
    def __init__(self, conv: nn.Module, c: int) -> None:
        super().__init__()
        self.conv, self.norm = conv, nn.BatchNorm1d(c, eps=1e-3, momentum=0.01)

    def forward(self, x: SparseTensor) -> SparseTensor:
        y = self.conv(x)
        return y.replace_features(F.relu(self.norm(y.features)))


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
                layers.append(
                    _SparseBlock(
                        SparseConv3d(ch[i - 1], c, 3, stride=2, padding=1, bias=False, indice_key=f"down{i}"),
                        c,
                    )
                )
            layers.extend(
                _SparseBlock(SubMConv3d(c, c, 3, bias=False, indice_key=f"subm{i}"), c)
                for _ in range(max(n - 1, 0))
            )
            stages.append(nn.Sequential(*layers))
        self.stages = nn.ModuleList(stages)
        self.out_channels = ch[-1]
        set_norm_momentum(self, cfg.norm_momentum)

    def forward(self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int) -> SparseTensor:
        x = SparseTensor(feats, coords, self.spatial_shape, batch_size)
        for stage in self.stages:
            x = stage(x)
        return x


class RPNNeck(nn.Module):
    """SECOND/RPN 2D neck: (B, C, H, W) -> (B, sum(up_channels), H * up, W * up), ``up`` = encoder stride /
    BEV stride."""

    def __init__(self, in_channels: int, cfg: NeckConfig, upsample: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList()
        self.deblocks = nn.ModuleList()
        c_in = in_channels
        for i, (c, n, cu) in enumerate(zip(cfg.channels, cfg.layers, cfg.up_channels)):
            layers = [_conv_bn(c_in, c, stride=1 if i == 0 else 2)] + [_conv_bn(c, c) for _ in range(n)]
            self.blocks.append(nn.Sequential(*layers))
            u = upsample * 2**i
            up: nn.Module = (
                nn.ConvTranspose2d(c, cu, u, stride=u, bias=False)
                if u > 1
                else nn.Conv2d(c, cu, 1, bias=False)
            )
            self.deblocks.append(
                nn.Sequential(up, nn.BatchNorm2d(cu, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True))
            )
            c_in = c
        self.out_channels = sum(cfg.up_channels)
        self.upsample = upsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = []
        h, w = x.shape[-2] * self.upsample, x.shape[-1] * self.upsample
        for block, deblock in zip(self.blocks, self.deblocks):
            x = block(x)
            y = deblock(x)
            # Odd sizes: strided blocks round up, so crop back to the stride-1 map's size.
            outs.append(F.pad(y, (0, max(w - y.shape[-1], 0), 0, max(h - y.shape[-2], 0)))[..., :h, :w])
        return torch.cat(outs, dim=1)


class CenterHead(nn.Module):
    """(B, C, H, W) -> heatmap logits (B, K, H, W) and regression (B, 8, H, W)."""

    def __init__(self, in_channels: int, num_classes: int, cfg: CenterHeadConfig) -> None:
        super().__init__()
        self.shared = _conv_bn(in_channels, cfg.shared_channels)
        last = nn.Conv2d(cfg.head_channels, num_classes, 3, padding=1)
        # Focal-loss prior: every cell starts at probability sigmoid(init_bias) (~0.1).
        assert last.bias is not None
        nn.init.constant_(last.bias, cfg.init_bias)
        self.heatmap = nn.Sequential(_conv_bn(cfg.shared_channels, cfg.head_channels), last)
        self.reg = nn.Sequential(
            _conv_bn(cfg.shared_channels, cfg.head_channels),
            nn.Conv2d(cfg.head_channels, REG_CHANNELS, 3, padding=1),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.shared(x)
        return self.heatmap(s), self.reg(s)


class DenseDetector(nn.Module):
    """CenterPoint-Voxel / SST_center. ``model(batch, step)`` in training returns a dict of losses with
    ``loss`` the total; ``model.predict(batch)`` returns one :class:`Detections` per sample."""

    def __init__(self, config: DenseConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.num_classes = len(cfg.class_names)
        self.spatial_shape = grid_shape(cfg.voxel_size, cfg.point_range)
        self.vfe = DynamicVFE(len(cfg.point_channels), cfg.vfe.channels, cfg.vfe.norm_momentum)
        self.encoder: nn.Module
        self.neck: nn.Module
        if cfg.variant == "centerpoint":
            self.encoder = SparseEncoder3d(self.vfe.out_channels, cfg.encoder, self.spatial_shape)
            nz = self.spatial_shape[0]
            for _ in range(len(cfg.encoder.stage_channels) - 1):
                nz = (nz - 1) // 2 + 1  # stride-2, kernel-3, padding-1 sparse conv
            self.neck = RPNNeck(
                self.encoder.out_channels * nz, cfg.neck, cfg.encoder_stride // cfg.bev_stride
            )
            head_in = self.neck.out_channels
        else:
            from fsd.models.encoders.sst import SSTEncoder

            self.encoder = SSTEncoder(self.vfe.out_channels, cfg.sst, self.spatial_shape[0])
            self.neck = nn.Identity()
            head_in = cfg.sst.out_channels * self.spatial_shape[0]
        self.head = CenterHead(head_in, self.num_classes, cfg.head)

    # ------------------------------------------------------------------ geometry
    @property
    def origin(self) -> tuple[float, float]:
        return (self.config.point_range[0], self.config.point_range[1])

    def _prepare(self, batch: PointBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Configured channels, range crop, tanh -> points (N, C) float32, batch_idx (N,) int64."""
        cfg = self.config
        return prepare_points(batch, cfg.point_channels, cfg.point_range, cfg.tanh_channels)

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
        return center_targets(
            batch.gt_boxes,
            batch.gt_labels,
            self.num_classes,
            bev_shape,
            self.origin,
            self.config.cell_size,
            h.gaussian_overlap,
            h.min_radius,
        )

    # ------------------------------------------------------------------ train / predict
    def forward(self, batch: PointBatch, step: int = 0) -> dict[str, torch.Tensor]:
        """Training losses (``step`` is unused; kept for the FSD interface)."""
        if not self.training:
            raise RuntimeError(
                "DenseDetector.forward computes training losses; use model.predict() in eval mode"
            )
        pts, bidx = self._prepare(batch)
        cfg = self.config
        if (
            pts.shape[0] < 2
            or make_grid(pts[:, :3], bidx, batch.batch_size, cfg.voxel_size, cfg.point_range).coords.shape[0]
            < 2
        ):
            # BatchNorm cannot train on a single voxel: zero losses that still touch every parameter.
            zero = torch.stack([p.view(-1)[0] * 0.0 for p in self.parameters()]).sum()
            return {k: zero.clone() for k in (*LOSS_KEYS, "loss")}
        hm_logits, reg_map = self.forward_maps(batch)
        t = self.targets(batch, (hm_logits.shape[-2], hm_logits.shape[-1]))
        return self.loss(hm_logits, reg_map, t)

    def loss(
        self, hm_logits: torch.Tensor, reg_map: torch.Tensor, t: CenterTargets
    ) -> dict[str, torch.Tensor]:
        """Heatmap focal loss and L1 regression, each divided by max(1, number of objects)."""
        h = self.config.head
        num = max(int(t.batch.numel()), 1)
        # float32 even under autocast: bf16 log-sigmoid is too coarse for the focal term.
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
        if self._prepare(batch)[0].shape[0] == 0:
            return [Detections.empty(self.config.class_names, batch.device) for _ in range(batch.batch_size)]
        hm_logits, reg_map = self.forward_maps(batch)
        return self.decode(torch.sigmoid(hm_logits.float()), reg_map.float(), batch.batch_size)

    def decode(self, heatmap: torch.Tensor, reg_map: torch.Tensor, batch_size: int) -> list[Detections]:
        """Scores (B, K, H, W) in [0, 1] and regression (B, 8, H, W) -> per-sample Detections (top-k
        peaks, score threshold, per-class rotated BEV NMS, at most ``head.max_per_sample``)."""
        h = self.config.head
        scores, b, label, iy, ix = topk_peaks(heatmap, h.pre_max)
        ok = scores > h.score_threshold
        scores, b, label, iy, ix = scores[ok], b[ok], label[ok], iy[ok], ix[ok]
        boxes = decode_boxes(reg_map[b, :, iy, ix], iy, ix, self.origin, self.config.cell_size)
        keep = select_boxes(boxes, scores, label, b, h.nms_iou, h.score_threshold, h.max_per_sample)
        return to_detections(
            boxes[keep], scores[keep], label[keep], b[keep], batch_size, self.config.class_names
        )


def num_bev_cells(config: DenseConfig) -> int:
    """H * W cells of the head's BEV map (grows with the square of the range)."""
    nz, ny, nx = grid_shape(config.voxel_size, config.point_range)
    s = config.bev_stride
    if config.variant == "centerpoint":
        e = config.encoder_stride
        ny, nx = math.ceil(ny / e) * (e // s), math.ceil(nx / e) * (e // s)
    return ny * nx
