"""One LiDAR sweep with its labels (:class:`Frame`) and an ordered log of sweeps (:class:`Sequence`)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from fsd.structures.boxes import Boxes3D
from fsd.structures.se3 import inverse_se3


@dataclass(frozen=True)
class Frame:
    """A sweep in the ego frame at ``timestamp_ns``.

    points:          (N, 3 + C) float32, x/y/z in metres then the channels named by ``channels[3:]``.
    channels:        names of all columns of ``points``, starting with ("x", "y", "z").
    city_T_ego:      (4, 4) float64 pose of the ego vehicle in the city (world) frame.
    boxes:           GT boxes in the ego frame (empty for unlabelled sweeps).
    class_names:     (M,) str category per box; ``track_ids`` (M,) str; ``num_interior_pts`` (M,) int64.
    difficulty:      (M,) int64 Waymo-style level (0 = unset, 1 = LEVEL_1, 2 = LEVEL_2) or None.
    point_labels:    optional (N,) int64 per-point label (e.g. synthetic object index, -1 for background).
    """

    points: NDArray[np.float32]
    timestamp_ns: int
    city_T_ego: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    channels: tuple[str, ...] = ("x", "y", "z")
    boxes: Boxes3D = field(default_factory=Boxes3D.empty)
    class_names: NDArray[np.str_] = field(default_factory=lambda: np.zeros(0, dtype=str))
    track_ids: NDArray[np.str_] = field(default_factory=lambda: np.zeros(0, dtype=str))
    num_interior_pts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    log_id: str = ""
    difficulty: NDArray[np.int64] | None = None
    point_labels: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(
                f"Frame {self.log_id}/{self.timestamp_ns}: points must be (N, 3 + C), got {pts.shape}"
            )
        if pts.shape[1] != len(self.channels):
            raise ValueError(
                f"Frame {self.log_id}/{self.timestamp_ns}: {pts.shape[1]} point columns "
                f"but channels {self.channels}"
            )
        if tuple(self.channels[:3]) != ("x", "y", "z"):
            raise ValueError(f"channels must start with x, y, z, got {self.channels}")
        object.__setattr__(self, "points", pts.astype(np.float32, copy=False))
        pose = np.asarray(self.city_T_ego, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"city_T_ego must be (4, 4), got {pose.shape}")
        object.__setattr__(self, "city_T_ego", pose)
        m = len(self.boxes)
        names = np.asarray(self.class_names, dtype=str)
        if names.shape != (m,):
            raise ValueError(f"class_names has shape {names.shape}, expected ({m},) for {m} boxes")
        object.__setattr__(self, "class_names", names)
        tracks = np.asarray(self.track_ids, dtype=str)
        if tracks.size == 0 and m:
            tracks = np.array([""] * m)
        object.__setattr__(self, "track_ids", tracks)
        counts = np.asarray(self.num_interior_pts, dtype=np.int64)
        if counts.size == 0 and m:
            counts = np.full(m, -1, dtype=np.int64)
        object.__setattr__(self, "num_interior_pts", counts)
        for name, arr in (
            ("track_ids", tracks),
            ("num_interior_pts", counts),
            ("difficulty", self.difficulty),
        ):
            if arr is not None and len(arr) != m:
                raise ValueError(f"{name} has length {len(arr)}, expected {m} (one per box)")
        if self.point_labels is not None and len(self.point_labels) != len(pts):
            raise ValueError(f"point_labels has length {len(self.point_labels)}, expected {len(pts)}")

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def xyz(self) -> NDArray[np.float32]:
        """(N, 3) coordinates in metres (a view)."""
        return self.points[:, :3]

    def channel(self, name: str) -> NDArray[np.float32]:
        """(N,) column named ``name``."""
        try:
            return self.points[:, self.channels.index(name)]
        except ValueError:
            raise KeyError(f"Frame has no channel {name!r}; channels are {self.channels}") from None

    def select_points(self, mask: NDArray[np.bool_] | NDArray[np.integer]) -> Frame:
        labels = None if self.point_labels is None else self.point_labels[mask]
        return replace(self, points=self.points[mask], point_labels=labels)

    def select_boxes(self, mask: NDArray[np.bool_] | NDArray[np.integer]) -> Frame:
        return replace(
            self,
            boxes=self.boxes[mask],
            class_names=self.class_names[mask],
            track_ids=self.track_ids[mask],
            num_interior_pts=self.num_interior_pts[mask],
            difficulty=None if self.difficulty is None else self.difficulty[mask],
        )


@dataclass(frozen=True)
class Sequence:
    """An ordered log of sweeps, loaded lazily.

    timestamps_ns:  (T,) int64, increasing.
    poses:          (T, 4, 4) float64 city_T_ego at each timestamp.
    loader:         callable(timestamp_ns) -> Frame.
    timed:          the sweeps are one sensor's log in time order with real poses; False for a collection of
                    independent samples (KITTI object detection: "timestamps" are sample ids, poses identity),
                    which multi-sweep models refuse.
    """

    log_id: str
    timestamps_ns: NDArray[np.int64]
    poses: NDArray[np.float64]
    loader: Callable[[int], Frame]
    timed: bool = True

    def __post_init__(self) -> None:
        ts = np.asarray(self.timestamps_ns, dtype=np.int64)
        if ts.size > 1 and not (np.diff(ts) > 0).all():
            raise ValueError(f"log {self.log_id}: timestamps must be strictly increasing")
        poses = np.asarray(self.poses, dtype=np.float64)
        if poses.shape != (len(ts), 4, 4):
            raise ValueError(f"log {self.log_id}: poses shape {poses.shape}, expected ({len(ts)}, 4, 4)")
        object.__setattr__(self, "timestamps_ns", ts)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return int(len(self.timestamps_ns))

    def __getitem__(self, index: int) -> Frame:
        return self.loader(int(self.timestamps_ns[index]))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def index_of(self, timestamp_ns: int) -> int:
        i = int(np.searchsorted(self.timestamps_ns, timestamp_ns))
        if i >= len(self) or self.timestamps_ns[i] != timestamp_ns:
            raise KeyError(f"log {self.log_id} has no sweep at timestamp {timestamp_ns}")
        return i

    def pose(self, timestamp_ns: int) -> NDArray[np.float64]:
        """(4, 4) city_T_ego at a sweep timestamp."""
        return self.poses[self.index_of(timestamp_ns)]

    def relative_pose(self, dst_timestamp_ns: int, src_timestamp_ns: int) -> NDArray[np.float64]:
        """(4, 4) dst_ego_T_src_ego: maps points of sweep ``src`` into the ego frame of sweep ``dst``."""
        return inverse_se3(self.pose(dst_timestamp_ns)) @ self.pose(src_timestamp_ns)
