"""One entry point for every on-disk layout: ``open_dataset(path)`` / ``open_log(path)`` -> :class:`Sequence`.

Layouts are tried in the order of :func:`layouts`; the first whose ``detect(path)`` is true opens the path.
Waymo v2 (``fsd.data.waymo.reader``) is tried first. Synthetic logs are written in the AV2 layout and need
no layout of their own.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fsd.data import av2, custom, kitti
from fsd.data.waymo import reader as waymo_reader
from fsd.structures.frame import Sequence

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Layout:
    """A dataset layout: ``detect(path)`` says whether ``path`` is one; ``open(path)`` returns its logs."""

    name: str
    detect: Callable[[Path], bool]
    open: Callable[[Path], list[Sequence]]


def _open_av2(path: Path) -> list[Sequence]:
    return [av2.open_av2_log(log) for log in av2.list_av2_logs(path)]


def _open_kitti(path: Path) -> list[Sequence]:
    # A KITTI root holds training/ and possibly testing/: each split is one "log" of independent samples.
    if (path / "velodyne").is_dir():
        return [kitti.open_kitti(path)]
    return [
        kitti.open_kitti(path, split) for split in kitti.SPLIT_DIRS if (path / split / "velodyne").is_dir()
    ]


LAYOUTS: list[Layout] = [
    Layout("waymo", waymo_reader.is_waymo_root, waymo_reader.open_waymo_sequences),
    Layout("av2", av2.is_av2_root, _open_av2),
    Layout("kitti", kitti.is_kitti_root, _open_kitti),
    Layout("custom", custom.is_custom_root, custom.open_custom),
]


def layouts() -> list[Layout]:
    """The layouts tried, in order."""
    return LAYOUTS


def detect_layout(path: Path | str) -> str:
    """Name of the layout of ``path`` ("av2", "kitti", "custom", "waymo"); FileNotFoundError / ValueError
    otherwise."""
    return _find_layout(Path(path)).name


def _find_layout(path: Path) -> Layout:
    if not path.exists():
        raise FileNotFoundError(f"dataset path not found: {path}")
    for layout in layouts():
        if layout.detect(path):
            return layout
    names = ", ".join(layout.name for layout in layouts())
    raise ValueError(
        f"{path}: not a known dataset layout ({names}); expected e.g. an AV2 log with "
        "sensors/lidar/*.feather, a KITTI root with training/velodyne/*.bin or a custom (OpenPCDet) "
        "root with points/*.npy|*.bin"
    )


def open_dataset(path: Path | str) -> list[Sequence]:
    """All logs under ``path`` (a log, a split, or a dataset root) as lazy sequences, sorted by log id."""
    path = Path(path)
    layout = _find_layout(path)
    logs = layout.open(path)
    if not logs:
        raise ValueError(f"{path}: detected as {layout.name} but holds no logs")
    return logs


def open_log(path: Path | str, log_id: str | None = None) -> Sequence:
    """One log: ``path`` itself when it is a single log, else the log named ``log_id`` (or the only one)."""
    logs = open_dataset(path)
    if log_id is not None:
        for log in logs:
            if log.log_id == log_id:
                return log
        raise KeyError(f"{path}: no log {log_id!r}; logs are {[s.log_id for s in logs][:10]}")
    if len(logs) > 1:
        raise ValueError(f"{path} holds {len(logs)} logs; name one with log_id (e.g. {logs[0].log_id!r})")
    return logs[0]
