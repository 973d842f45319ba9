"""Any readable layout to the custom (OpenPCDet) layout or the AV2 layout: :func:`convert_dataset`.

The output folder appears whole or not at all: everything is written into a temporary sibling folder that is
renamed onto ``out`` at the end. Boxes, classes, timestamps and poses are kept; AV2 -> custom -> AV2 gives the
same points and boxes (the custom side writes float32 points and shortest-repr box values, and keeps the log,
timestamp and pose of each sample in ``frames.txt``).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fsd.data import av2_writer, custom
from fsd.data.loading import open_dataset
from fsd.structures.frame import Frame, Sequence

TARGETS: tuple[str, ...] = ("custom", "av2")
SPLITS: tuple[str, ...] = ("train", "val", "test")


@dataclass(frozen=True)
class ConvertReport:
    """What was written: ``logs`` and ``sweeps`` counts, ``boxes`` in all, and for AV2 output the largest
    x/y/z change from its float16 storage (metres; 0 when the points were float16 already) and the largest
    intensity change from its uint8 storage."""

    out: Path
    logs: int
    sweeps: int
    boxes: int
    max_xyz_rounding_m: float = 0.0
    max_intensity_rounding: float = 0.0


def convert_dataset(
    src: Path | str, to: str, out: Path | str, *, split: str | None = None, intensity_scale: float = 1.0
) -> ConvertReport:
    """Read ``src`` (any layout :func:`open_dataset` reads) and write it to ``out`` in layout ``to``.

    split:            None keeps the source's splits (its train/val/test folders, or a custom root's
                      ``ImageSets`` files; a single split folder or log keeps its own name when it is one of
                      those, else becomes "train" for custom and has no split folder for AV2). A name puts
                      everything in that split: custom ``ImageSets/{split}.txt``, AV2
                      ``out/{split}/{log_id}``.
    intensity_scale:  multiplies intensity before writing (AV2 stores uint8 0..255: KITTI's 0..1 needs
                      255).
    """
    src, out = Path(src), Path(out)
    if to not in TARGETS:
        raise ValueError(f"--to {to!r}: expected one of {', '.join(TARGETS)}")
    if out.exists():
        raise ValueError(f"{out} exists; choose a new output folder (nothing is overwritten)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"output parent folder not found: {out.parent}")
    parts = source_splits(src, split)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        if to == "custom":
            report = _to_custom(parts, tmp, intensity_scale)
        else:
            report = _to_av2(parts, tmp, intensity_scale)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return replace(report, out=out)


def source_splits(src: Path, split: str | None) -> list[tuple[str | None, list[Sequence]]]:
    """The (split name, logs) pairs of ``src``: ``split`` for everything when given, else the source's own."""
    if split is not None:
        return [(split, open_dataset(src))]
    folders = [s for s in SPLITS if (src / s).is_dir()]
    if folders:
        return [(s, open_dataset(src / s)) for s in folders]
    if custom.is_custom_root(src) and (src / custom.IMAGESETS_DIR).is_dir():
        names = sorted(f.stem for f in (src / custom.IMAGESETS_DIR).glob("*.txt"))
        if names:
            return [(s, custom.open_custom(src, s)) for s in names]
    own = next((p.name for p in (src, *src.parents) if p.name in SPLITS), None)
    return [(own, open_dataset(src))]


def _scaled(frames: Iterator[Frame] | Sequence, scale: float) -> Iterator[Frame]:
    for frame in frames:
        if scale != 1.0 and "intensity" in frame.channels:
            pts = frame.points.copy()
            pts[:, frame.channels.index("intensity")] *= scale
            frame = replace(frame, points=pts)
        yield frame


def _to_custom(parts: list[tuple[str | None, list[Sequence]]], out: Path, scale: float) -> ConvertReport:
    counts = [0, 0]  # sweeps, boxes

    def frames(logs: list[Sequence]) -> Iterator[Frame]:
        for seq in logs:
            for frame in _scaled(seq, scale):
                counts[0] += 1
                counts[1] += len(frame.boxes)
                yield replace(frame, log_id=frame.log_id or seq.log_id)

    out.rmdir()  # write_custom creates the folder itself
    custom.write_custom({name or "train": frames(logs) for name, logs in parts}, out)
    return ConvertReport(out, sum(len(logs) for _, logs in parts), counts[0], counts[1])


def _to_av2(parts: list[tuple[str | None, list[Sequence]]], out: Path, scale: float) -> ConvertReport:
    sweeps = boxes = 0
    rounding = intensity_rounding = 0.0
    for split, seq in ((name, seq) for name, logs in parts for seq in logs):
        frames = []
        for frame in _scaled(seq, scale):
            if "intensity" in frame.channels and frame.num_points:
                inten = frame.channel("intensity")
                fractional = bool((inten != np.round(inten)).any())
                if (inten < 0).any() or (inten > 255).any() or (fractional and inten.max() <= 1.0):
                    raise ValueError(
                        f"log {seq.log_id}/{frame.timestamp_ns}: field 'intensity' has values in "
                        f"[{inten.min():g}, {inten.max():g}] that AV2's uint8 0..255 cannot hold; pass "
                        "--intensity-scale (255 for KITTI's 0..1)"
                    )
                intensity_rounding = max(intensity_rounding, float(np.abs(inten - np.round(inten)).max()))
            rounding = max(rounding, _float16_rounding(frame))
            if len(frame.boxes) and not frame.track_ids.all():
                frame = replace(
                    frame,
                    track_ids=np.asarray([f"{frame.timestamp_ns}_{k}" for k in range(len(frame.boxes))]),
                )
            frames.append(replace(frame, log_id=frame.log_id or seq.log_id))
            sweeps += 1
            boxes += len(frame.boxes)
        av2_writer.write_log(out, split or "", frames)
    return ConvertReport(
        out, sum(len(logs) for _, logs in parts), sweeps, boxes, rounding, intensity_rounding
    )


def _float16_rounding(frame: Frame) -> float:
    xyz = frame.xyz.astype(np.float64)
    if not len(xyz):
        return 0.0
    return float(np.abs(xyz.astype(np.float16).astype(np.float64) - xyz).max())
