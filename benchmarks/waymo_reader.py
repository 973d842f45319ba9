"""Waymo v2 reader speed: range images of five lidars (two returns) to vehicle-frame points, one core.

Writes the section "waymo reader" of docs/benchmarks.md. A synthetic v2 segment with the real image sizes (TOP
64 x 2650 with per-pixel poses, four 200 x 600 short-range lidars) is written to a temporary folder, then
timed:

- convert: ``range_image_to_points`` for every lidar and return (numpy only, images already in memory);
- frame:   ``WaymoSegment.frame`` end to end (parquet read of the frame's rows, checks, conversion, Frame).

Single-threaded: OMP / OpenBLAS / MKL threads are pinned to 1 before numpy loads and pyarrow reads without
threads. Both wall time (median) and process CPU time are reported, since the machine may be shared.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import pyarrow as pa  # noqa: E402

from _report import markdown_table, write_section  # noqa: E402
from fsd.data.waymo import WaymoSegment  # noqa: E402
from fsd.data.waymo.range_image import range_image_to_points  # noqa: E402
from fsd.data.waymo.writer import simulate_segment, write_segment  # noqa: E402


def timed(fn: Callable[[], int], repeats: int) -> tuple[float, float, int]:
    """(median wall s, median CPU s, result of the last call)."""
    n = fn()
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        n = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    args = parser.parse_args()
    pa.set_cpu_count(1)

    with tempfile.TemporaryDirectory() as tmp:
        split = Path(tmp) / "validation"
        frames, specs = simulate_segment(num_frames=1, seed=0)
        write_segment(split, "bench_segment", frames, specs)
        seg = WaymoSegment(split, "bench_segment")
        ts = frames[0].timestamp_micros
        images = seg.range_images(ts)
        pose = seg.pose(ts)

        def convert(lasers: tuple[int, ...], returns: tuple[int, ...]) -> int:
            n = 0
            for laser in lasers:
                im = images[laser]
                calib = seg.calibrations[laser]
                incl = calib.row_inclinations(im.returns[0].shape[0])
                for r in returns:
                    ri = im.returns[r - 1]
                    assert ri is not None
                    n += len(range_image_to_points(ri, calib.extrinsic, incl, im.pixel_pose, pose)[0])
            return n

        rows = []
        for label, lasers, returns in (
            ("convert, TOP return 1", (1,), (1,)),
            ("convert, 5 lidars, return 1", (1, 2, 3, 4, 5), (1,)),
            ("convert, 5 lidars, both returns", (1, 2, 3, 4, 5), (1, 2)),
        ):
            wall, cpu, n = timed(lambda la=lasers, re=returns: convert(la, re), args.repeats)
            rows.append([label, n, 1e3 * wall, 1e3 * cpu, n / cpu / 1e6])
        frame_cases = (("frame (parquet + convert), return 1", (1,)), ("frame, both returns", (1, 2)))
        for label, returns in frame_cases:
            s = WaymoSegment(split, "bench_segment", returns=returns)
            wall, cpu, n = timed(lambda s=s: s.frame(ts).num_points, args.repeats)
            rows.append([label, n, 1e3 * wall, 1e3 * cpu, n / cpu / 1e6])

    headers = ["step", "points", "wall ms (median)", "CPU ms (median)", "M points / CPU s"]
    table = markdown_table(headers, rows)
    note = (
        "Synthetic v2 segment with the real image sizes: TOP 64 x 2650 (listed inclinations, "
        "per-pixel poses), FRONT / SIDE_LEFT / SIDE_RIGHT / REAR 200 x 600. The synthetic world returns "
        "more short-range points than real logs do (about 33k per short-range lidar), so a frame here "
        "has more points than the ~180k "
        "first-return points of a real Waymo frame; the rate column is the comparable figure. One thread; "
        f"{args.repeats} repeats after a warm-up."
    )
    print(table)
    if not args.no_write:
        write_section("waymo reader", table + "\n\n" + note)


if __name__ == "__main__":
    main()
