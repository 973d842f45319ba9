"""Write synthetic logs to disk in the Argoverse 2 sensor-dataset layout (one reader for both)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fsd.data.av2_writer import write_log
from fsd.data.synthetic import road as rd
from fsd.data.synthetic.config import WorldConfig
from fsd.data.synthetic.scene import Scene
from fsd.data.synthetic.simulate import SyntheticLog, lidar_in_ego, make_log, synthetic_log_id
from fsd.structures import Frame, make_se3

log = logging.getLogger(__name__)

CITY = "SYN"


def vector_map(scene: Scene, spacing_m: float = 5.0) -> dict[str, Any]:
    """AV2 vector map of the scene's road: one lane segment per lane and the carriageway as a drivable area.

    Coordinates are city-frame metres with z on the ground height field.
    """
    s_lo, s_hi = scene.s_range
    s = np.linspace(s_lo, s_hi, max(2, int((s_hi - s_lo) / spacing_m) + 1))

    def polyline(lateral: float, reverse: bool) -> list[dict[str, float]]:
        xy = scene.road.point(s, lateral)
        z = scene.ground.height(xy[:, 0], xy[:, 1])
        pts = [
            {"x": round(float(x), 3), "y": round(float(y), 3), "z": round(float(h), 3)}
            for (x, y), h in zip(xy, z, strict=True)
        ]
        return pts[::-1] if reverse else pts

    w = rd.LANE_WIDTH
    # (id, centre l, driving direction, left neighbour, right neighbour, left mark, right mark)
    lanes = [
        (1, -1.75, 1, None, 2, "DOUBLE_SOLID_YELLOW", "DASHED_WHITE"),
        (2, -5.25, 1, 1, None, "DASHED_WHITE", "SOLID_WHITE"),
        (3, 1.75, -1, None, 4, "DOUBLE_SOLID_YELLOW", "DASHED_WHITE"),
        (4, 5.25, -1, 3, None, "DASHED_WHITE", "SOLID_WHITE"),
    ]
    segments = {}
    for lane_id, lat, direction, left, right, lmark, rmark in lanes:
        # Left of the driving direction is +l when driving towards +s.
        left_l, right_l = lat + direction * w / 2, lat - direction * w / 2
        segments[str(lane_id)] = {
            "id": lane_id,
            "is_intersection": False,
            "lane_type": "VEHICLE",
            "left_lane_boundary": polyline(left_l, direction < 0),
            "right_lane_boundary": polyline(right_l, direction < 0),
            "left_lane_mark_type": lmark,
            "right_lane_mark_type": rmark,
            "successors": [],
            "predecessors": [],
            "left_neighbor_id": left,
            "right_neighbor_id": right,
        }
    area = polyline(-rd.KERB_L, False) + polyline(rd.KERB_L, True)
    return {
        "pedestrian_crossings": {},
        "lane_segments": segments,
        "drivable_areas": {"100": {"id": 100, "area_boundary": area}},
    }


def write_synthetic_log(
    root: str | Path, split: str, synthetic_log: SyntheticLog, overwrite: bool = False
) -> tuple[Path, int, int]:
    """Simulate and write one log; returns (log directory, sweeps written, points written). A log of the same
    id already there is replaced only with ``overwrite`` (else ``FileExistsError``)."""
    config = synthetic_log.config
    ego_T_lidar = make_se3(np.eye(3), lidar_in_ego(config.sensor, config.ego_origin_m))
    points = 0
    sweeps = 0

    def items() -> Iterator[tuple[Frame, NDArray[np.uint8], NDArray[np.int32]]]:
        nonlocal points, sweeps
        for sw in synthetic_log.sweeps():
            points += sw.frame.num_points
            sweeps += 1
            yield sw.frame, sw.laser_number, sw.offset_ns

    log_dir = write_log(
        root,
        split,
        items(),
        ego_T_lidar=ego_T_lidar,
        vector_map=vector_map(synthetic_log.scene),
        city=CITY,
        overwrite=overwrite,
    )
    return log_dir, sweeps, points


def _write_one(
    job: tuple[str, str, WorldConfig, int, int, int, bool],
) -> tuple[Path, str, int, int, dict[str, int], float]:
    """Build, simulate and write one log (a top-level function so that worker processes can run it)."""
    out_dir, split, config, seed, num_frames, log_index, overwrite = job
    start = time.perf_counter()
    synthetic_log = make_log(config, seed, num_frames, log_index)
    log_dir, sweeps, points = write_synthetic_log(out_dir, split, synthetic_log, overwrite)
    counts: dict[str, int] = {}
    for actor in synthetic_log.scene.actors:
        counts[actor.category] = counts.get(actor.category, 0) + 1
    return log_dir, synthetic_log.log_id, sweeps, points, counts, time.perf_counter() - start


def write_dataset(
    out_dir: str | Path,
    split: str = "train",
    num_logs: int = 8,
    num_frames: int = 40,
    seed: int = 0,
    config: WorldConfig | None = None,
    progress: Callable[[str], None] | None = print,
    first_log_index: int = 0,
    workers: int = 1,
    overwrite: bool = False,
) -> list[Path]:
    """Write ``num_logs`` synthetic logs to ``{out_dir}/{split}/{log_id}`` in the AV2 layout; returns their
    dirs in log order.

    Log i uses the generator seeded by (seed, first_log_index + i), so a train split (seed 0) and a val split
    (another seed) never share a world, and the output does not depend on ``workers`` (processes that
    simulate logs in parallel). ``progress`` gets one line per log (None for silence). A log of the same id
    already there (same seed and index) is replaced only with ``overwrite``, else ``FileExistsError``.
    """
    if num_logs < 0:
        raise ValueError(f"num_logs must be >= 0, got {num_logs}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    config = config or WorldConfig()
    if not overwrite:
        split_dir = Path(out_dir) / split
        taken = [
            log_id
            for i in range(num_logs)
            if (split_dir / (log_id := synthetic_log_id(seed, first_log_index + i))).exists()
        ]
        if taken:
            raise FileExistsError(
                f"{split_dir}: {len(taken)} of the {num_logs} logs of seed {seed} are already there "
                f"(first {taken[0]}); pass overwrite (--overwrite) to replace them"
            )
    jobs = [
        (str(out_dir), split, config, int(seed), int(num_frames), first_log_index + i, overwrite)
        for i in range(num_logs)
    ]
    if workers == 1 or num_logs <= 1:
        results: Iterator[tuple[Path, str, int, int, dict[str, int], float]] = map(_write_one, jobs)
        pool = None
    else:
        pool = ProcessPoolExecutor(max_workers=min(workers, num_logs))
        results = pool.map(_write_one, jobs)
    dirs = []
    try:
        for i, (log_dir, log_id, sweeps, points, counts, seconds) in enumerate(results):
            dirs.append(log_dir)
            msg = (
                f"[{i + 1}/{num_logs}] {split}/{log_id}: {sweeps} sweeps, "
                f"{points / max(sweeps, 1):.0f} points/sweep, {sum(counts.values())} actors "
                f"({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}) in {seconds:.1f} s"
            )
            if progress is not None:
                progress(msg)
            log.debug(msg)
    finally:
        if pool is not None:
            pool.shutdown()
    return dirs
