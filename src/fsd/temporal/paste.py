"""Copy-paste into multi-sweep inputs: a single-sweep GT object as an FSD++ or FSD_Nf input would hold it.

A pasted object is taken as static, seen first ``h`` sweeps ago, with ``h`` drawn uniformly from 0 to the
input's history (N skeleton sweeps for FSD++, N − 1 previous sweeps for the concatenation), and no more than
the sample's own past sweeps. Its stored points are then placed as the input builders would place the points
of such an object:

- concatenation (FSD_Nf): the points at time 0 and once more at each of the previous ``h`` sweeps' offsets;
- FSD++ (paper Sec. 4.4): residual points only at the sweep where it appeared (the current one for h = 0, a
  past residual of age h when h < M; later sweeps find it in their base frames), and skeleton points (the
  stream's sampling, e.g. at most N_T random points) at each of the previous min(h, N) sweeps, as if the
  single-frame detector had found it there. A static object's current points are not in the input: residual
  point probing removes them.

The time offsets are the ones the sample's time channel already holds (its past sweeps'), so pasted points
carry exactly the values of real points. Not in the paper or the release; the single-sweep copy-paste is
:mod:`fsd.data.copy_paste`.
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.data.copy_paste import GTSample
from fsd.structures import Frame
from fsd.temporal.skeleton import sample_skeleton_points
from fsd.temporal.stream import TIME_CHANNEL, StreamConfig


@dataclass(frozen=True)
class MultiSweepPaste:
    """The points a pasted object adds to a multi-sweep sample (``GTDatabase.paste``'s ``object_points``).

    input:           "fsdpp" or "concat".
    stream:          FSD++ settings (N, M, skeleton sampling); concat uses none of them.
    concat_frames:   N of FSD_Nf.
    source_channels: the channels of the database's points (raw single-sweep channels).
    """

    input: Literal["fsdpp", "concat"]
    stream: StreamConfig
    concat_frames: int
    source_channels: tuple[str, ...]

    @property
    def history(self) -> int:
        """Most previous sweeps an object can have been seen in."""
        return self.stream.skeleton_frames if self.input == "fsdpp" else self.concat_frames - 1

    def __call__(
        self, frame: Frame, objects: SequenceABC[GTSample], rng: np.random.Generator
    ) -> list[NDArray[np.float32]]:
        """(P_k, C + 1) float32 points per object in ``frame``'s channels (the raw ones, then ``time``)."""
        if frame.channels[-1:] != (TIME_CHANNEL,):
            raise ValueError(f"multi-sweep copy-paste: frame channels {frame.channels} do not end in 'time'")
        missing = [c for c in frame.channels[:-1] if c not in self.source_channels]
        if missing:
            raise ValueError(
                f"multi-sweep copy-paste: database channels {self.source_channels} lack {missing} of the "
                f"frame's {frame.channels}"
            )
        cols = [self.source_channels.index(c) for c in frame.channels[:-1]]
        # The sample's past sweeps, most recent first: the distinct negative offsets of its time channel.
        past = np.unique(frame.points[:, -1])
        past = past[past < 0][::-1][: self.history]
        # Each object seen first h sweeps ago, h uniform in 0..len(past).
        return [
            self.placed(o.points[:, cols], o.box, past, int(rng.integers(0, len(past) + 1)), rng)
            for o in objects
        ]

    def placed(
        self,
        points: NDArray[np.float32],
        box: NDArray[np.float64],
        past: NDArray[np.float32],
        h: int,
        rng: np.random.Generator,
    ) -> NDArray[np.float32]:
        """The input points of one static object first seen ``h`` sweeps ago.

        points: (P, C) float32 its points in the frame's raw channels; box: (7+,) its box; past: (K,) float32
        time offsets (s) of the sample's previous sweeps, most recent first, K >= h.
        Returns (Q, C + 1) float32, the time offset last.
        """
        if not 0 <= h <= len(past):
            raise ValueError(f"h = {h} outside 0..{len(past)} (the previous sweeps given)")

        def at(pts: NDArray[np.float32], offset: float) -> NDArray[np.float32]:
            return np.concatenate([pts, np.full((len(pts), 1), offset, dtype=np.float32)], axis=1)

        if self.input == "concat":
            parts = [at(points, 0.0), *(at(points, float(t)) for t in past[:h])]
        else:
            parts = []
            if h == 0:
                parts.append(at(points, 0.0))
            elif h < self.stream.max_age:
                parts.append(at(points, float(past[h - 1])))
            gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
            seed = torch.from_numpy(np.ascontiguousarray(box[:7], dtype=np.float32))[None]
            src = torch.from_numpy(np.ascontiguousarray(points))
            for k in range(min(h, self.stream.skeleton_frames)):
                skel = sample_skeleton_points(src, seed, self.stream.skeleton, gen).numpy()
                parts.append(at(skel, float(past[k])))
        if not parts:
            return np.zeros((0, points.shape[1] + 1), dtype=np.float32)
        return np.concatenate(parts, axis=0).astype(np.float32, copy=False)
