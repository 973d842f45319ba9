"""Copy-paste augmentation: a database of GT objects from the training split pasted into training sweeps.

Objects keep their original pose (as the authors do): a pasted object appears where it was recorded, so its
range-dependent point density stays realistic. A candidate is pasted only when its BEV footprint overlaps
neither an existing GT box of the sweep nor another object pasted into it; scene points inside a pasted box
are removed.
The trainer switches the augmentation off for the last epoch.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fsd.data.transforms import points_in_boxes
from fsd.structures import Boxes3D, Frame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CopyPasteConfig:
    """sample_counts: model class -> objects to paste per sweep (authors: Vehicle 5, Pedestrian 5, Cyclist 3).

    min_points: objects with fewer LiDAR points are not stored in the database.
    multi_sweep: multi-sweep inputs (FSD++, FSD_Nf) paste too, objects cut from those inputs themselves (all
                 their points, each with its time offset; not in the paper or the release). Off by default:
                 those inputs train without copy-paste (benchmarks/temporal.py measured no gain for FSD++).
    count_rule:  "fill" (the release's DataBaseSampler.sample_all: draw sample_counts[c] minus the sweep's
                 own GT of class c, none when it has that many) or "add" (draw sample_counts[c] whatever the
                 sweep holds).
    """

    enabled: bool = True
    sample_counts: dict[str, int] = field(default_factory=dict)
    min_points: int = 5
    multi_sweep: bool = False
    count_rule: Literal["fill", "add"] = "fill"

    def draw_counts(self, present: Mapping[str, int]) -> dict[str, int]:
        """Candidates to draw per class for a sweep holding ``present[c]`` GT objects of class c."""
        if self.count_rule == "add":
            return dict(self.sample_counts)
        return {c: max(0, n - int(present.get(c, 0))) for c, n in self.sample_counts.items()}

    def __post_init__(self) -> None:
        if self.min_points < 1:
            raise ValueError(f"copy_paste.min_points must be >= 1, got {self.min_points}")
        for name, n in self.sample_counts.items():
            if n < 0:
                raise ValueError(f"copy_paste.sample_counts[{name!r}] must be >= 0, got {n}")


def bev_corners(boxes: NDArray[np.floating]) -> NDArray[np.float64]:
    """(M, 4, 2) BEV corners of (M, 7+) boxes, counter-clockwise."""
    return Boxes3D(np.asarray(boxes, dtype=np.float64)[:, :7].reshape(-1, 7)).bev_corners()


def bev_overlaps(a: NDArray[np.floating], b: NDArray[np.floating], eps: float = 1e-6) -> NDArray[np.bool_]:
    """(M, K) bool: the BEV rectangles of boxes ``a`` (M, 7+) and ``b`` (K, 7+) overlap with positive area.

    Separating-axis test on the 4 edge normals of the two rectangles; footprints that only touch (within
    ``eps`` metres) do not count as overlapping.
    """
    ca, cb = bev_corners(a), bev_corners(b)
    m, k = ca.shape[0], cb.shape[0]
    if m == 0 or k == 0:
        return np.zeros((m, k), dtype=bool)

    def axes(c: NDArray[np.float64]) -> NDArray[np.float64]:
        e = c[:, [1, 2], :] - c[:, [0, 1], :]  # two edge directions per rectangle
        n = np.stack([-e[..., 1], e[..., 0]], axis=-1)
        return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)

    ax = np.concatenate(
        [np.broadcast_to(axes(ca)[:, None], (m, k, 2, 2)), np.broadcast_to(axes(cb)[None], (m, k, 2, 2))],
        axis=2,
    )  # (M, K, 4, 2)
    pa = np.einsum("mkad,mcd->mkac", ax, ca)  # projections of a's corners, (M, K, 4 axes, 4 corners)
    pb = np.einsum("mkad,kcd->mkac", ax, cb)
    separated = (pa.max(-1) <= pb.min(-1) + eps) | (pb.max(-1) <= pa.min(-1) + eps)
    return ~separated.any(-1)


@dataclass(frozen=True)
class GTSample:
    """One stored object: its box (7 | 9,) float64, dataset class name, and its points (P, C) float32."""

    model_class: str
    dataset_class: str
    box: NDArray[np.float64]
    points: NDArray[np.float32]
    difficulty: int = 0


class GTDatabase:
    """Objects of the training split grouped by model class, with the channels their points carry."""

    def __init__(self, samples: dict[str, list[GTSample]], channels: tuple[str, ...]) -> None:
        self.samples = samples
        self.channels = channels

    def counts(self) -> dict[str, int]:
        """Number of stored objects per model class."""
        return {k: len(v) for k, v in self.samples.items()}

    @staticmethod
    def build(
        frames: Iterable[Frame],
        to_model_class: Callable[[str], str | None],
        min_points: int = 5,
    ) -> GTDatabase:
        """Collect every GT object with at least ``min_points`` points.

        ``to_model_class`` maps a dataset class name to a model class, or None to skip the object.
        """
        samples: dict[str, list[GTSample]] = {}
        channels: tuple[str, ...] | None = None
        skipped = 0
        for frame in frames:
            if channels is None:
                channels = frame.channels
            elif frame.channels != channels:
                raise ValueError(
                    f"GT database: frame {frame.log_id}/{frame.timestamp_ns} has channels {frame.channels}, "
                    f"expected {channels}"
                )
            if len(frame.boxes) == 0:
                continue
            inside = points_in_boxes(frame.xyz, frame.boxes.tensor)
            for j in range(len(frame.boxes)):
                model_class = to_model_class(str(frame.class_names[j]))
                if model_class is None:
                    continue
                idx = np.flatnonzero(inside[:, j])
                if idx.size < min_points:
                    skipped += 1
                    continue
                diff = 0 if frame.difficulty is None else int(frame.difficulty[j])
                samples.setdefault(model_class, []).append(
                    GTSample(
                        model_class,
                        str(frame.class_names[j]),
                        frame.boxes.tensor[j].copy(),
                        frame.points[idx].copy(),
                        diff,
                    )
                )
        db = GTDatabase(samples, channels or ("x", "y", "z"))
        log.info(
            "GT database: %s objects per class, %d skipped with < %d points", db.counts(), skipped, min_points
        )
        return db

    def paste(self, frame: Frame, sample_counts: dict[str, int], rng: np.random.Generator) -> Frame:
        """Paste up to ``sample_counts[c]`` objects of each class ``c`` into ``frame``.

        Candidates colliding (BEV) with the sweep's GT boxes or with an already accepted candidate are
        dropped.
        Scene points inside accepted boxes are removed. ``point_labels`` is cleared (pasted points have none);
        pasted boxes get track ids ``"paste:<k>"``.
        """
        if frame.channels != self.channels and any(self.samples.values()):
            raise ValueError(
                f"copy-paste: frame channels {frame.channels} != database channels {self.channels}"
            )
        chosen: list[GTSample] = []
        for cls in sorted(sample_counts):
            pool = self.samples.get(cls, [])
            n = min(sample_counts[cls], len(pool))
            if n > 0:
                chosen.extend(pool[i] for i in rng.choice(len(pool), size=n, replace=False))
        if not chosen:
            return frame
        width = frame.boxes.tensor.shape[1]
        cand = np.stack([self._box_like(s.box, width) for s in chosen])
        existing = frame.boxes.tensor
        hits_gt: NDArray[np.bool_] = np.zeros(len(cand), dtype=bool)
        if len(existing):
            hits_gt = np.asarray(bev_overlaps(cand, existing).any(axis=1))
        mutual = bev_overlaps(cand, cand)
        accepted: list[int] = []
        for i in range(len(cand)):
            if hits_gt[i] or any(mutual[i, j] for j in accepted):
                continue
            accepted.append(i)
        if not accepted:
            return frame
        boxes = cand[accepted]
        keep = ~points_in_boxes(frame.xyz, boxes).any(axis=1)
        pasted = [chosen[i] for i in accepted]
        points = np.concatenate([frame.points[keep], *[s.points for s in pasted]], axis=0)
        names = np.concatenate([frame.class_names, np.array([s.dataset_class for s in pasted], dtype=str)])
        tracks = np.concatenate(
            [frame.track_ids, np.array([f"paste:{k}" for k in range(len(pasted))], dtype=str)]
        )
        counts = np.concatenate(
            [frame.num_interior_pts, np.array([len(s.points) for s in pasted], dtype=np.int64)]
        )
        difficulty = None
        if frame.difficulty is not None:
            difficulty = np.concatenate(
                [frame.difficulty, np.array([s.difficulty for s in pasted], dtype=np.int64)]
            )
        return replace(
            frame,
            points=points,
            point_labels=None,
            boxes=Boxes3D(np.concatenate([existing, boxes], axis=0)),
            class_names=names,
            track_ids=tracks,
            num_interior_pts=counts,
            difficulty=difficulty,
        )

    @staticmethod
    def _box_like(box: NDArray[np.float64], width: int) -> NDArray[np.float64]:
        if box.shape[0] == width:
            return box
        if width == 9:  # a stored box without velocity pasted into a sweep with velocities: zero velocity
            return np.concatenate([box[:7], np.zeros(2)])
        return box[:7]
