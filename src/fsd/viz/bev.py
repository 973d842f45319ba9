"""Bird's-eye-view drawing of a sweep: points, GT and predicted boxes with heading marks, range rings, legend.

:func:`draw_bev` is the one reusable entry point (CLI, demo, model debugging, FSD++ residual/skeleton points).
It draws on a given matplotlib ``Axes`` or renders headless (Agg canvas, no pyplot state) to an image file.
Axes: x forward to the right of the image, y left to the top, metres, ego at the origin.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon
from numpy.typing import ArrayLike, NDArray

from fsd.atomic import atomic_path
from fsd.structures.boxes import Boxes3D

BACKGROUND = "#101014"
RING_COLOR = "#5a5a66"
BACKGROUND_POINT_COLOR = (0.55, 0.55, 0.6, 0.6)
PRED_COLOR = "#ff4d4d"
HEIGHT_CMAP = "turbo"  # bright at both ends: ground stays visible on the dark background
# Categorical colours for box classes and point labels (tab10 then tab20's light shades).
_PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#dbdb8d", "#9edae5",
)  # fmt: skip


@dataclass(frozen=True)
class PointLayer:
    """Extra points drawn over the sweep in one colour, with a legend entry "label (K pts)".

    points: (K, 2+) float, x/y metres in the sweep's ego frame (e.g. FSD++ residual or skeleton points).
    color:  a matplotlib colour name / hex string or an RGB(A) tuple in [0, 1].
    size:   marker area in points^2.  zorder: default above the sweep (2) and below the boxes (4).
    """

    points: ArrayLike
    color: str | tuple[float, float, float] | tuple[float, float, float, float]
    label: str
    size: float = 1.6
    alpha: float = 1.0
    zorder: float = 3.0


def category_color(index: int) -> str:
    """The palette colour of category ``index`` (cycled)."""
    return _PALETTE[index % len(_PALETTE)]


def _as_boxes(boxes: Boxes3D | ArrayLike | None) -> NDArray[np.float64]:
    if boxes is None:
        return np.zeros((0, 7))
    if isinstance(boxes, Boxes3D):
        return boxes.tensor[:, :7]
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 7))
    if arr.ndim != 2 or arr.shape[1] < 7:
        raise ValueError(f"boxes must be (M, 7+) x, y, z, l, w, h, yaw; got shape {arr.shape}")
    return arr[:, :7]


def _box_outlines(boxes: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(M, 5, 2) closed BEV outlines and (M, 2, 2) heading marks (centre to the front-edge midpoint)."""
    corners = Boxes3D(boxes).bev_corners()  # counter-clockwise from front-left
    outlines = np.concatenate([corners, corners[:, :1]], axis=1)
    front_mid = (corners[:, 0] + corners[:, 3]) / 2
    heading = np.stack([boxes[:, :2], front_mid], axis=1)
    return outlines, heading


def _auto_extent(xy: NDArray[np.floating]) -> float:
    if len(xy) == 0:
        return 50.0
    r = float(np.percentile(np.hypot(xy[:, 0], xy[:, 1]), 99.0))
    return max(10.0, float(np.ceil(r / 10.0) * 10.0))


def _ring_radii(extent: float) -> list[float]:
    step = 10.0 if extent <= 60 else 25.0 if extent <= 150 else 50.0
    return [step * k for k in range(1, int(extent * np.sqrt(2) // step) + 1)]


def _label_name(label: int, label_names: SequenceABC[str] | Mapping[int, str] | None) -> str:
    if label < 0:
        return "background"
    if isinstance(label_names, Mapping):
        return label_names.get(label, str(label))
    if label_names is not None and label < len(label_names):
        return label_names[label]
    return str(label)


def draw_bev(
    target: Axes | str | Path,
    points: ArrayLike,
    *,
    point_colors: ArrayLike | None = None,
    point_labels: ArrayLike | None = None,
    label_names: SequenceABC[str] | Mapping[int, str] | None = None,
    gt_boxes: Boxes3D | ArrayLike | None = None,
    gt_names: ArrayLike | None = None,
    pred_boxes: Boxes3D | ArrayLike | None = None,
    pred_scores: ArrayLike | None = None,
    pred_names: ArrayLike | None = None,
    score_threshold: float = 0.0,
    extent: float | tuple[float, float, float, float] | None = None,
    range_rings: SequenceABC[float] | None = None,
    height_range: tuple[float, float] | None = None,
    point_size: float = 0.4,
    title: str | None = None,
    figsize: tuple[float, float] = (10.0, 10.0),
    dpi: int = 150,
    layers: SequenceABC[PointLayer] = (),
    gt_color: str | None = None,
    pred_color: str | None = None,
) -> Axes | Path:
    """Draw a BEV image of one sweep.

    target:        an ``Axes`` to draw on, or an image path (``.png``, ``.jpg``, ``.pdf``...) to render to.
    points:        (N, 3+) float, x/y/z metres in the ego frame.
    point_colors:  (N,) floats mapped through viridis, or (N, 3|4) RGB(A) in [0, 1]; overrides labels/height.
    point_labels:  (N,) int labels (e.g. residual / skeleton / class id; -1 = background, drawn grey) with
                   ``label_names`` (list indexed by label, or {label: name}) for the legend.
    Default colouring is by height z (``height_range`` metres, default the 2nd-98th percentiles).
    gt_boxes:      (M, 7+) internal-convention boxes (or :class:`Boxes3D`), drawn solid, coloured by
                   ``gt_names``.
    pred_boxes:    (K, 7+) drawn dashed in red; ``pred_scores`` (K,) in [0, 1] set the line opacity and
                   filter by ``score_threshold``; ``pred_names`` (K,) only count in the legend.
    extent:        half-width in metres of a square view, or (x_min, x_max, y_min, y_max); default from the
                   99th range percentile. ``range_rings`` radii in metres (default every 10/25/50 m).
    layers:        extra :class:`PointLayer` s drawn over the sweep in order, each with a legend entry.
    gt_color / pred_color: one colour for all GT / predicted boxes (default: GT by class, predictions red),
                   e.g. to keep boxes apart from red / blue point layers.
    Returns the ``Axes`` drawn on, or the written path.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, 3+) x, y, z, got shape {pts.shape}")
    if isinstance(target, Axes):
        ax = target
        _draw(ax, pts, point_colors, point_labels, label_names, gt_boxes, gt_names, pred_boxes, pred_scores,
              pred_names, score_threshold, extent, range_rings, height_range, point_size, title,
              layers, gt_color, pred_color)  # fmt: skip
        return ax
    path = Path(target)
    fig = Figure(figsize=figsize, dpi=dpi, facecolor=BACKGROUND)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.06, 0.05, 0.84, 0.9))
    _draw(ax, pts, point_colors, point_labels, label_names, gt_boxes, gt_names, pred_boxes, pred_scores,
          pred_names, score_threshold, extent, range_rings, height_range, point_size, title,
          layers, gt_color, pred_color)  # fmt: skip
    with atomic_path(path) as tmp:
        fig.savefig(tmp, facecolor=BACKGROUND, format=path.suffix.lstrip(".").lower() or "png")
    return path


def _draw(
    ax: Axes,
    pts: NDArray[np.float64],
    point_colors: ArrayLike | None,
    point_labels: ArrayLike | None,
    label_names: SequenceABC[str] | Mapping[int, str] | None,
    gt_boxes: Boxes3D | ArrayLike | None,
    gt_names: ArrayLike | None,
    pred_boxes: Boxes3D | ArrayLike | None,
    pred_scores: ArrayLike | None,
    pred_names: ArrayLike | None,
    score_threshold: float,
    extent: float | tuple[float, float, float, float] | None,
    range_rings: SequenceABC[float] | None,
    height_range: tuple[float, float] | None,
    point_size: float,
    title: str | None,
    layers: SequenceABC[PointLayer] = (),
    gt_color: str | None = None,
    pred_color: str | None = None,
) -> None:
    n = len(pts)
    ax.set_facecolor(BACKGROUND)
    handles: list[Patch | Line2D] = []

    # --- view and range rings
    if extent is None:
        half = _auto_extent(pts[:, :2])
        view = (-half, half, -half, half)
    elif isinstance(extent, (int, float)):
        view = (-float(extent), float(extent), -float(extent), float(extent))
    else:
        view = tuple(float(v) for v in extent)  # type: ignore[assignment]
        if len(view) != 4:
            raise ValueError(f"extent must be a half-width or (x_min, x_max, y_min, y_max), got {extent}")
    reach = max(abs(v) for v in view)
    radii = list(range_rings) if range_rings is not None else _ring_radii(reach)
    for r in radii:
        ring = Circle((0, 0), r, fill=False, edgecolor=RING_COLOR, linewidth=0.6, linestyle=":", zorder=1)
        ax.add_patch(ring)
        diag = r * np.sqrt(0.5)
        ax.text(diag, diag, f"{r:g} m", color=RING_COLOR, fontsize=7, zorder=1, clip_on=True)

    # --- points
    sizes = point_size
    if point_colors is not None:
        colors = np.asarray(point_colors)
        if colors.shape[0] != n:
            raise ValueError(f"point_colors has {colors.shape[0]} rows for {n} points")
        if colors.ndim == 1:
            ax.scatter(pts[:, 0], pts[:, 1], c=colors, cmap="viridis", s=sizes, linewidths=0, zorder=2,
                       rasterized=True)  # fmt: skip
        else:
            ax.scatter(pts[:, 0], pts[:, 1], c=colors, s=sizes, linewidths=0, zorder=2, rasterized=True)
    elif point_labels is not None:
        labels = np.asarray(point_labels).astype(np.int64).reshape(-1)
        if labels.shape[0] != n:
            raise ValueError(f"point_labels has {labels.shape[0]} entries for {n} points")
        bg = labels < 0
        ax.scatter(pts[bg, 0], pts[bg, 1], color=BACKGROUND_POINT_COLOR, s=sizes, linewidths=0, zorder=2,
                   rasterized=True)  # fmt: skip
        if bg.any():
            handles.append(Patch(color=BACKGROUND_POINT_COLOR, label=f"background ({int(bg.sum())} pts)"))
        for lab in np.unique(labels[~bg]):
            sel = labels == lab
            color = category_color(int(lab))
            # Labelled points are the interesting minority: draw them larger and on top.
            ax.scatter(pts[sel, 0], pts[sel, 1], color=color, s=sizes * 4, linewidths=0, zorder=3,
                       rasterized=True)  # fmt: skip
            name = _label_name(int(lab), label_names)
            handles.append(Patch(color=color, label=f"{name} ({int(sel.sum())} pts)"))
    elif n:
        z = pts[:, 2]
        # Clip to the bulk of the heights so that tall buildings do not wash out ground and objects.
        lo, hi = height_range if height_range is not None else tuple(np.percentile(z, [2.0, 98.0]))
        norm = Normalize(vmin=float(lo), vmax=float(max(hi, lo + 1e-3)))
        sc = ax.scatter(pts[:, 0], pts[:, 1], c=z, cmap=HEIGHT_CMAP, norm=norm, s=sizes, linewidths=0,
                        zorder=2, rasterized=True)  # fmt: skip
        if ax.figure is not None:
            cbar = ax.figure.colorbar(sc, ax=ax, fraction=0.035, pad=0.01)
            cbar.set_label("height z (m)", color="white")
            cbar.ax.tick_params(colors="white")

    # --- extra point layers (e.g. FSD++ residual / skeleton points), on top of the sweep
    for layer in layers:
        xy = np.asarray(layer.points, dtype=np.float64)
        if xy.size == 0:
            xy = np.zeros((0, 2))
        if xy.ndim != 2 or xy.shape[1] < 2:
            raise ValueError(f"layer {layer.label!r}: points must be (K, 2+) x, y, got shape {xy.shape}")
        ax.scatter(xy[:, 0], xy[:, 1], color=layer.color, s=layer.size, alpha=layer.alpha, linewidths=0,
                   zorder=layer.zorder, rasterized=True)  # fmt: skip
        handles.append(Patch(color=layer.color, alpha=layer.alpha, label=f"{layer.label} ({len(xy)} pts)"))

    # --- GT boxes, coloured by class
    gt = _as_boxes(gt_boxes)
    if len(gt):
        names = np.asarray(gt_names if gt_names is not None else ["GT"] * len(gt), dtype=str)
        if names.shape != (len(gt),):
            raise ValueError(f"gt_names has shape {names.shape} for {len(gt)} boxes")
        outlines, heading = _box_outlines(gt)
        classes, inverse = np.unique(names, return_inverse=True)
        box_colors = [gt_color or category_color(int(i)) for i in inverse]
        ax.add_collection(LineCollection(list(outlines), colors=box_colors, linewidths=1.0, zorder=4))
        ax.add_collection(LineCollection(list(heading), colors=box_colors, linewidths=1.0, zorder=4))
        for i, name in enumerate(classes):
            count = int((inverse == i).sum())
            label = f"GT {name} ({count})"
            handles.append(Line2D([], [], color=gt_color or category_color(i), linewidth=1.5, label=label))

    # --- predictions, dashed, opacity by score
    pred = _as_boxes(pred_boxes)
    if len(pred):
        scores = np.ones(len(pred)) if pred_scores is None else np.asarray(pred_scores, dtype=np.float64)
        if scores.shape != (len(pred),):
            raise ValueError(f"pred_scores has shape {scores.shape} for {len(pred)} boxes")
        keep = scores >= score_threshold
        if keep.any():
            outlines, heading = _box_outlines(pred[keep])
            alpha = np.clip(0.35 + 0.65 * scores[keep], 0.0, 1.0)
            rgba = np.zeros((int(keep.sum()), 4))
            rgba[:, :3] = (1.0, 0.3, 0.3) if pred_color is None else to_rgba(pred_color)[:3]
            rgba[:, 3] = alpha
            dashed = LineCollection(list(outlines), colors=rgba, linewidths=1.0, linestyles="--", zorder=5)
            ax.add_collection(dashed)
            ax.add_collection(LineCollection(list(heading), colors=rgba, linewidths=1.0, zorder=5))
        label = f"pred score >= {score_threshold:g} ({int(keep.sum())})"
        if pred_names is not None:
            kept_names = np.asarray(pred_names, dtype=str)[keep]
            if len(kept_names):
                top = ", ".join(f"{c} {k}" for c, k in zip(*np.unique(kept_names, return_counts=True)))
                label += f": {top}" if len(top) < 60 else ""
        handles.append(
            Line2D([], [], color=pred_color or PRED_COLOR, linewidth=1.5, linestyle="--", label=label)
        )

    # --- ego marker and frame
    ax.add_patch(Polygon([[2.0, 0.0], [-1.0, 1.0], [-1.0, -1.0]], closed=True, color="white", zorder=6))
    ax.set_xlim(view[0], view[1])
    ax.set_ylim(view[2], view[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, forward)", color="white")
    ax.set_ylabel("y (m, left)", color="white")
    ax.tick_params(colors="white")
    for spine in ax.spines.values():
        spine.set_color(RING_COLOR)
    if title:
        ax.set_title(title, color="white", fontsize=10)
    handles.insert(0, Patch(color="white", label=f"{n} points"))
    legend = ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.6, facecolor="#202028",
                       edgecolor=RING_COLOR, labelcolor="white")  # fmt: skip
    legend.set_zorder(10)
