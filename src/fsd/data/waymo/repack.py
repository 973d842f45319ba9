"""Rewrite a segment's per-frame components with small row groups, for fast random access to frames.

The released v2 lidar files hold a segment's ~1000 rows in a few large row groups whose rows are not sorted by
frame, so reading one frame decodes far more than that frame (upstream issue waymo-open-dataset#841 measures
1.6 s per frame). :class:`~fsd.data.waymo.reader.WaymoSegment` reads only the row groups that hold a frame's
rows; after :func:`repack_segment` those are a few rows each. The rewrite streams one input row group at a
time (memory: one row group) and keeps every column and row (row order too); other components are copied.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from fsd.atomic import atomic_path
from fsd.data.waymo import schema as S
from fsd.data.waymo.reader import component_path

PER_FRAME = (S.LIDAR, S.LIDAR_POSE)


def repack_component(src: Path, dst: Path, rows_per_group: int = 5, compression: str = "snappy") -> Path:
    """Copy one parquet file with row groups of ``rows_per_group`` rows."""
    if rows_per_group < 1:
        raise ValueError(f"rows_per_group must be >= 1, got {rows_per_group}")
    f = pq.ParquetFile(src)
    with atomic_path(dst) as tmp, pq.ParquetWriter(tmp, f.schema_arrow, compression=compression) as writer:
        pending: pa.Table | None = None  # rows carried over so that groups have exactly rows_per_group rows
        for g in range(f.num_row_groups):
            part = f.read_row_group(g)
            pending = part if pending is None else pa.concat_tables([pending, part])
            while pending.num_rows >= rows_per_group:
                writer.write_table(pending.slice(0, rows_per_group), row_group_size=rows_per_group)
                pending = pending.slice(rows_per_group)
        if pending is not None and pending.num_rows:
            writer.write_table(pending, row_group_size=rows_per_group)
    return dst


def repack_segment(
    split_dir: str | Path, segment: str, out_split_dir: str | Path, rows_per_group: int = 5
) -> dict[str, Path]:
    """Write ``segment`` of ``split_dir`` to ``out_split_dir``: lidar / lidar_pose with small row groups, the
    other components present copied as they are. Returns component -> written path."""
    src_dir, dst_dir = Path(split_dir), Path(out_split_dir)
    if src_dir.resolve() == dst_dir.resolve():
        raise ValueError(f"repack_segment needs a different output folder than {src_dir}")
    out = {}
    for component in S.COMPONENTS:
        src = component_path(src_dir, component, segment)
        if not src.is_file():
            continue
        dst = component_path(dst_dir, component, segment)
        if component in PER_FRAME:
            out[component] = repack_component(src, dst, rows_per_group)
        else:
            with atomic_path(dst) as tmp:
                shutil.copyfile(src, tmp)
            out[component] = dst
    if S.LIDAR not in out:
        raise FileNotFoundError(f"Waymo segment {segment}: component 'lidar' is missing in {src_dir}")
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m fsd.data.waymo.repack SRC DST [--rows-per-group N]``: every segment under SRC."""
    import argparse

    from fsd.data.waymo.reader import find_waymo_segments

    parser = argparse.ArgumentParser(
        description="Rewrite Waymo v2 segments with small row groups (fast frames)."
    )
    parser.add_argument("src", type=Path, help="a split folder ({root}/{split}) or a v2 root")
    parser.add_argument("dst", type=Path, help="output folder (a split folder is mirrored under it by name)")
    parser.add_argument("--rows-per-group", type=int, default=5)
    args = parser.parse_args(argv)
    found = find_waymo_segments(args.src)
    if not found:
        raise SystemExit(f"no Waymo v2 segments under {args.src}")
    single_split = len({split for split, _ in found}) == 1 and (args.src / S.LIDAR).is_dir()
    for split, segment in found:
        out_split = args.dst if single_split else args.dst / split.name
        repack_segment(split, segment, out_split, args.rows_per_group)
        print(f"{split.name}/{segment} -> {out_split}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
