"""Post-processing: per-class rotated NMS and conversion to per-sample :class:`fsd.structures.Detections`."""

from __future__ import annotations

import torch

from fsd.ops.iou3d import batched_nms_rotated
from fsd.structures.batch import Detections


def select_boxes(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor,
    batch_idx: torch.Tensor,
    iou_threshold: float | None,
    score_threshold: float,
    max_per_sample: int,
    pre_nms_top_k: int | None = None,
    cap_per_label: bool = False,
    cap_labels: torch.Tensor | None = None,
) -> torch.Tensor:
    """Indices (K,) of boxes kept by score threshold, per-sample class-wise rotated BEV NMS and a per-sample
    cap.

    boxes (R, 7), scores / labels / batch_idx (R,). ``iou_threshold`` None skips NMS. ``pre_nms_top_k`` keeps
    only that many highest-scoring boxes of a sample before NMS (None: all), which bounds the NMS's quadratic
    cost when every voxel proposes a box (FSD_plain). Kept indices are grouped by sample and sorted by score
    within each sample. ``cap_per_label``: the cap applies to each label of a sample separately (the
    release's proposals: ``max_num`` per task head and sample); ``cap_labels`` (R,): what that cap counts by
    instead of the labels (a task head's classes share one cap).
    """
    keep_all = []
    for b in torch.unique(batch_idx).tolist():
        idx = ((batch_idx == b) & (scores > score_threshold)).nonzero().flatten()
        if idx.numel() == 0:
            continue
        if pre_nms_top_k is not None and idx.numel() > pre_nms_top_k:
            top = torch.topk(scores[idx], pre_nms_top_k, sorted=False).indices
            idx = idx[torch.sort(top).values]  # original order, so that NMS ties resolve as without the cap
        if iou_threshold is None:
            order = torch.sort(scores[idx], descending=True, stable=True).indices
            kept = idx[order]
        else:
            kept = idx[batched_nms_rotated(boxes[idx], scores[idx], labels[idx], iou_threshold)]
        if cap_per_label:
            # kept is score-descending: a box's rank among the kept boxes of its label
            lab = labels[kept] if cap_labels is None else cap_labels[kept]
            onehot = lab[:, None] == torch.unique(lab)[None, :]
            rank = (onehot.cumsum(0) * onehot).sum(1) - 1
            keep_all.append(kept[rank < max_per_sample])
        else:
            keep_all.append(kept[:max_per_sample])
    if not keep_all:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    return torch.cat(keep_all)


def to_detections(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor,
    batch_idx: torch.Tensor,
    batch_size: int,
    class_names: tuple[str, ...],
) -> list[Detections]:
    """Split flat (K, 7) boxes / (K,) scores / labels by ``batch_idx`` into one Detections per sample."""
    out = []
    for b in range(batch_size):
        m = batch_idx == b
        out.append(
            Detections(
                boxes[m].detach().float().contiguous(),
                scores[m].detach().float().contiguous(),
                labels[m].detach().long().contiguous(),
                class_names,
            )
        )
    return out


def refined_nms(
    boxes: torch.Tensor,
    final_scores: torch.Tensor,
    stage1_scores: torch.Tensor,
    labels: torch.Tensor,
    batch_idx: torch.Tensor,
    iou_threshold: float,
    rank: str,
    score_threshold: float,
    max_per_sample: int,
) -> torch.Tensor:
    """The release's second class-wise rotated NMS, on the boxes refined by group correction.

    boxes (R, 7) refined, final_scores / stage1_scores / labels / batch_idx (R,). ``rank`` "stage1" (the
    release's rcnn test_cfg: NMS ranked on the proposals' stage-1 score, kept where that score is
    >= ``score_threshold``) or "final" (ranked on ``final_scores``, the same threshold on them). Returns the
    kept indices (K,), grouped by sample, in NMS order; the caller reports ``final_scores[kept]``.
    """
    ranking = stage1_scores if rank == "stage1" else final_scores
    # select_boxes keeps scores strictly above its threshold; the release keeps >= (a tie is immaterial).
    return select_boxes(boxes, ranking, labels, batch_idx, iou_threshold, score_threshold, max_per_sample)
