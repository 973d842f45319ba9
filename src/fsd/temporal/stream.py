"""The online FSD++ stream: ``Stream.step(frame) -> StreamOutput`` for any sensor feed, one sweep at a time.

State per log (bounded): the last B raw sweeps (base frames for RPP), the skeleton points of the last N steps
and the residual points of the last M − 1 steps. The first sweep of a log (and every K-th sweep when keyframes
are on) goes to the single-frame seed detector; a new log id or a timestamp gap resets the state.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from fsd.models.build import model_device
from fsd.models.detector import Detector
from fsd.structures.batch import Detections, PointBatch
from fsd.structures.boxes import Boxes3D
from fsd.structures.frame import Frame
from fsd.temporal.skeleton import SkeletonConfig, sample_skeleton_points, select_seed_boxes
from fsd.temporal.super_sparse import SuperSparseInput, TimedPoints, build_super_sparse_input
from fsd.viz.stream_parts import StreamParts

TIME_CHANNEL = "time"


@dataclass(frozen=True)
class StreamConfig:
    """FSD++ online settings (paper defaults; the release uses max_age 1).

    base_frames:        B, previous raw sweeps for residual point probing.
    skeleton_frames:    N, previous steps whose skeleton points are fed in.
    max_age:            M, steps whose residual points are fed in (the current one included).
    cell_size:          RPP quantization s, metres.
    point_channels:     channels taken from each frame (the FSD++ model gets these plus "time").
    skeleton_score_threshold: only predictions scoring above it seed skeleton points (release: its FSD's test
                        score threshold 0.1, i.e. every box it outputs).
    skeleton_nms_iou:   class-wise rotated NMS on those seeds (release: its detector's output NMS, 0.25; None:
                        off). A detector whose output already went through that NMS loses nothing here.
    keyframe_interval:  run the seed detector every K sweeps (None: only at the start of a log).
    max_gap_s:          a larger gap between consecutive sweeps resets the state.
    seed_drop_fraction / seed_insert_fraction: perturb seed boxes (the paper's seed robustness study).
    train_seed_insert_fraction: training samples only (``fsd.temporal.training``): add this fraction of
                        false seed boxes (copies of the offline seeds moved 5-30 m away, as
                        ``seed_insert_fraction``) to each past sweep's seeds, so that skeleton points do not
                        always mean an object, as they do not online where the model seeds itself (not in the
                        paper or the release: 0).
    min_points:         pad the input with raw current points below this size (as the release does).
    """

    base_frames: int = 5
    skeleton_frames: int = 6
    max_age: int = 2
    cell_size: tuple[float, float, float] = (0.25, 0.25, 0.4)
    point_channels: tuple[str, ...] = ("x", "y", "z", "intensity")
    skeleton: SkeletonConfig = field(default_factory=SkeletonConfig)
    skeleton_score_threshold: float = 0.1
    skeleton_nms_iou: float | None = 0.25
    keyframe_interval: int | None = None
    max_gap_s: float = 0.5
    seed_drop_fraction: float = 0.0
    seed_insert_fraction: float = 0.0
    train_seed_insert_fraction: float = 0.0
    min_points: int = 500
    seed: int = 0

    def __post_init__(self) -> None:
        if self.base_frames < 1 or self.skeleton_frames < 1 or self.max_age < 1:
            raise ValueError("base_frames, skeleton_frames and max_age must be >= 1")
        fractions = (self.seed_drop_fraction, self.seed_insert_fraction, self.train_seed_insert_fraction)
        if min(fractions) < 0.0 or self.seed_drop_fraction > 1.0:
            raise ValueError(
                "seed_drop_fraction must be in [0, 1]; seed_insert_fraction, train_seed_insert_fraction >= 0"
            )
        if self.keyframe_interval is not None and self.keyframe_interval < 1:
            raise ValueError("keyframe_interval must be >= 1 or None")


@dataclass(frozen=True)
class StreamOutput:
    """One step's result: detections plus what the paper's analyses measure.

    Only with ``Stream(..., keep_inputs=True)`` (for drawing and debugging; None otherwise):
    super_sparse:    the FSD++ input of this step (None on seed steps, whose input is the raw sweep).
    skeleton_points: (S, 3 + C) float32 skeleton points sampled this step from the raw sweep, in its own ego
                     frame (they enter the input of the next N steps).
    """

    detections: Detections
    is_seed: bool
    was_reset: bool
    num_raw_points: int
    num_input_points: int
    num_residual_points: int
    latency_ms: dict[str, float]
    super_sparse: SuperSparseInput | None = None
    skeleton_points: torch.Tensor | None = None

    @property
    def residual_ratio(self) -> float:
        return self.num_residual_points / max(self.num_raw_points, 1)

    def input_parts(self) -> dict[str, torch.Tensor]:
        """The parts of the FSD++ input, each (K, 3 + C + 1) float32 in the current ego frame, time offset (s)
        last: ``residual`` (ΔP_t), ``past_residual`` (ΔP of the previous M − 1 steps), ``skeleton`` (skeleton
        points of the previous N steps), ``padding`` (raw non-residual points added below ``min_points``).

        Raises ValueError when this output holds no input (a seed step, or ``keep_inputs`` was off).
        """
        inp = self.super_sparse
        if inp is None:
            raise ValueError(
                "this StreamOutput holds no FSD++ input: a seed step, or Stream(keep_inputs=False)"
            )
        # build_super_sparse_input concatenates the parts in this order.
        sizes = [inp.num_residual, inp.num_past_residual, inp.num_skeleton, inp.num_padding]
        chunks = torch.split(inp.points, sizes, dim=0)
        return dict(zip(("residual", "past_residual", "skeleton", "padding"), chunks))

    def parts(self, config: StreamConfig | None = None) -> StreamParts:
        """What this step fed its model and the seeds it hands on, as host arrays for drawing: residual
        points of this and the previous M − 1 steps, skeleton points, the seed boxes that ``config``'s score
        threshold and NMS keep (``config`` None: the defaults). A seed step or ``keep_inputs`` off: no points.
        """
        empty = np.zeros((0, 3), np.float32)
        residual, skeleton = empty, empty
        if self.super_sparse is not None:
            parts = self.input_parts()
            residual = torch.cat([parts["residual"][:, :3], parts["past_residual"][:, :3]]).cpu().numpy()
            skeleton = parts["skeleton"][:, :3].cpu().numpy()
        cfg = config or StreamConfig()
        d = self.detections
        seeds = select_seed_boxes(
            d.boxes, d.scores, d.labels, cfg.skeleton_score_threshold, cfg.skeleton_nms_iou
        )
        return StreamParts(
            residual.astype(np.float32),
            skeleton.astype(np.float32),
            Boxes3D(seeds.detach().cpu().double().numpy().reshape(-1, 7)),
        )


def perturb_seed(
    detections: Detections, drop_fraction: float, insert_fraction: float, rng: np.random.Generator
) -> Detections:
    """Drop a fraction of seed boxes and insert a fraction of random false ones (copies moved 5-30 m away)."""
    k = len(detections)
    keep = torch.as_tensor(rng.random(k) >= drop_fraction, device=detections.boxes.device)
    boxes, scores, labels = detections.boxes[keep], detections.scores[keep], detections.labels[keep]
    n_insert = int(round(insert_fraction * k))
    if n_insert and k:
        src = torch.as_tensor(rng.integers(0, k, n_insert), device=boxes.device)
        fake = detections.boxes[src].clone()
        angle = torch.as_tensor(rng.uniform(-np.pi, np.pi, n_insert), dtype=fake.dtype, device=fake.device)
        dist = torch.as_tensor(rng.uniform(5, 30, n_insert), dtype=fake.dtype, device=fake.device)
        fake[:, 0] += dist * torch.cos(angle)
        fake[:, 1] += dist * torch.sin(angle)
        boxes = torch.cat([boxes, fake])
        scores = torch.cat([scores, detections.scores[src]])
        labels = torch.cat([labels, detections.labels[src]])
    return Detections(boxes, scores, labels, detections.class_names)


class Stream:
    """Online FSD++: feed sweeps in time order with :meth:`step`; holds only bounded queues.

    keep_inputs: each :class:`StreamOutput` also carries this step's super sparse input and skeleton points
    (for drawing; off by default so that callers keeping every output do not keep every input).

    The stream's state and outputs live on the host (CPU); each detector gets its batches on its own device
    (that of its parameters for an ``nn.Module``, else the CPU).
    """

    def __init__(
        self,
        detector: Detector,
        seed_detector: Detector,
        config: StreamConfig | None = None,
        *,
        keep_inputs: bool = False,
    ) -> None:
        self.detector = detector
        self.seed_detector = seed_detector
        self.config = config or StreamConfig()
        self.keep_inputs = keep_inputs
        self._rng = np.random.default_rng(self.config.seed)
        self._gen = torch.Generator().manual_seed(self.config.seed)
        self.reset()

    def reset(self) -> None:
        c = self.config
        self._raw: deque[TimedPoints] = deque(maxlen=c.base_frames)
        self._skeletons: deque[TimedPoints] = deque(maxlen=c.skeleton_frames)
        self._residuals: deque[TimedPoints] = deque(maxlen=max(c.max_age - 1, 0))
        self._log_id: str | None = None
        self._last_ns: int | None = None
        self._since_seed = 0

    @property
    def cached_points(self) -> int:
        """Points held in the queues (the stream's memory, in points)."""
        return sum(int(p.points.shape[0]) for q in (self._raw, self._skeletons, self._residuals) for p in q)

    def _frame_points(self, frame: Frame) -> torch.Tensor:
        cols = [frame.channels.index(c) if c in frame.channels else -1 for c in self.config.point_channels]
        missing = [c for c, i in zip(self.config.point_channels, cols) if i < 0]
        if missing:
            raise KeyError(f"frame {frame.log_id}/{frame.timestamp_ns} lacks channel(s) {missing}")
        return torch.from_numpy(np.ascontiguousarray(frame.points[:, cols]))

    @staticmethod
    def _predict(detector: Detector, points: torch.Tensor, channels: tuple[str, ...]) -> Detections:
        """One sweep through ``detector`` on its device (read at each call: the model may have moved); the
        detections come back to the host."""
        device = model_device(detector) if isinstance(detector, nn.Module) else torch.device("cpu")
        return detector.predict(PointBatch.from_points(points, channels).to(device))[0].cpu()

    def step(self, frame: Frame) -> StreamOutput:
        c = self.config
        t0 = time.perf_counter()
        was_reset = False
        gap = None if self._last_ns is None else (frame.timestamp_ns - self._last_ns) * 1e-9
        if self._log_id is not None and (
            frame.log_id != self._log_id or gap is None or gap <= 0 or gap > c.max_gap_s
        ):
            self.reset()
            was_reset = True
        points = self._frame_points(frame)
        current = TimedPoints(points, frame.city_T_ego, frame.timestamp_ns)
        is_seed = self._log_id is None or (
            c.keyframe_interval is not None and self._since_seed >= c.keyframe_interval
        )
        latency: dict[str, float] = {}
        inp: SuperSparseInput | None
        with torch.no_grad():
            if is_seed:
                t1 = time.perf_counter()
                dets = self._predict(self.seed_detector, points, c.point_channels)
                dets = perturb_seed(dets, c.seed_drop_fraction, c.seed_insert_fraction, self._rng)
                latency["detector"] = (time.perf_counter() - t1) * 1e3
                residual, num_input, num_residual = None, int(points.shape[0]), int(points.shape[0])
                inp = None
                self._since_seed = 0
            else:
                t1 = time.perf_counter()
                inp = build_super_sparse_input(
                    current,
                    list(self._raw),
                    list(self._residuals),
                    list(self._skeletons),
                    c.cell_size,
                    c.min_points,
                )
                latency["input"] = (time.perf_counter() - t1) * 1e3
                t1 = time.perf_counter()
                channels = (*c.point_channels, TIME_CHANNEL)
                dets = self._predict(self.detector, inp.points, channels)
                latency["detector"] = (time.perf_counter() - t1) * 1e3
                residual, num_input, num_residual = inp.residual, int(inp.points.shape[0]), inp.num_residual
            t1 = time.perf_counter()
            seeds = select_seed_boxes(
                dets.boxes, dets.scores, dets.labels, c.skeleton_score_threshold, c.skeleton_nms_iou
            )
            skeleton = sample_skeleton_points(points, seeds, c.skeleton, self._gen)
            latency["skeleton"] = (time.perf_counter() - t1) * 1e3
        self._raw.append(TimedPoints(points[:, :3], frame.city_T_ego, frame.timestamp_ns))
        self._skeletons.append(TimedPoints(skeleton, frame.city_T_ego, frame.timestamp_ns))
        if residual is not None and self._residuals.maxlen:
            self._residuals.append(TimedPoints(residual, frame.city_T_ego, frame.timestamp_ns))
        self._log_id, self._last_ns = frame.log_id, frame.timestamp_ns
        self._since_seed += 1
        latency["total"] = (time.perf_counter() - t0) * 1e3
        kept = (inp, skeleton) if self.keep_inputs else (None, None)
        return StreamOutput(
            dets, is_seed, was_reset, int(points.shape[0]), num_input, num_residual, latency, *kept
        )
