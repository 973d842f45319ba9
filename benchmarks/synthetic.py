"""Synthetic LiDAR world: simulation rate of a ~100k-point sweep (and the lighter / longer-range sensors).

Writes section "synthetic" of docs/benchmarks.md. Times are medians over several sweeps of one log (scene
building is timed separately); wall and process CPU time are both reported (the machine may be shared).
numpy runs single-threaded here (OMP/OPENBLAS/MKL threads set to 1 before import), so this is one core.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd.data.synthetic import SensorConfig, WorldConfig, make_log  # noqa: E402


def measure(name: str, config: WorldConfig, sweeps: int, seed: int = 0) -> list[object]:
    t0, c0 = time.perf_counter(), time.process_time()
    log = make_log(config, seed, sweeps + 1)
    scene_wall, scene_cpu = time.perf_counter() - t0, time.process_time() - c0
    it = log.sweeps()
    next(it)  # warm-up
    walls, cpus, points = [], [], []
    for _ in range(sweeps):
        t0, c0 = time.perf_counter(), time.process_time()
        sweep = next(it)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        points.append(sweep.frame.num_points)
    wall, cpu, pts = float(np.median(walls)), float(np.median(cpus)), float(np.median(points))
    s = config.sensor
    lidars = len(config.lidars)
    print(
        f"{name}: {pts:.0f} points, {wall * 1e3:.0f} ms wall / {cpu * 1e3:.0f} ms CPU per sweep", flush=True
    )
    return [
        name,
        (f"{lidars} x " if lidars > 1 else "") + f"{s.beams} x {s.columns}",
        f"{s.max_range_m:.0f}",
        int(pts),
        round(wall * 1e3, 1),
        round(cpu * 1e3, 1),
        f"{pts / wall / 1e6:.2f}",
        f"{pts / cpu / 1e6:.2f}",
        round(scene_wall * 1e3, 1),
        round(scene_cpu * 1e3, 1),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sweeps", type=int, default=7, help="sweeps timed per configuration (median)")
    parser.add_argument("--no-write", action="store_true", help="print only, do not touch docs/benchmarks.md")
    args = parser.parse_args()
    configs = [
        ("default (HDL-64-like)", WorldConfig()),
        ("cpu demo (--light)", WorldConfig.cpu_demo()),
        ("HDL-64E layout", WorldConfig(sensor=SensorConfig.hdl64())),
        ("long range 200 m", replace(WorldConfig(), sensor=SensorConfig(max_range_m=200.0))),
        ("large-vehicle rich", WorldConfig.large_vehicles_rich()),
        ("AV2 preset (2 x VLP-32C)", WorldConfig.av2()),
        ("Waymo top lidar preset", WorldConfig.waymo()),
        ("KITTI-like preset", WorldConfig.kitti()),
    ]
    load = os.getloadavg()[0]
    rows = [measure(name, cfg, args.sweeps) for name, cfg in configs]
    headers = [
        "world",
        "rays (beams x columns)",
        "range m",
        "points/sweep",
        "ms/sweep wall",
        "ms/sweep CPU",
        "Mpts/s wall",
        "Mpts/s CPU",
        "scene build ms wall",
        "scene build ms CPU",
    ]
    text = (
        f"`fsd.data.synthetic` ray casting (one core, numpy; median of {args.sweeps} sweeps of one log, "
        "seed 0, after one warm-up sweep). A sweep includes ground and scene ray casting, the sensor model, "
        "GT boxes in the ego frame and points-in-box counts. Scene build (layout + overlap-free "
        f"trajectories) is once per log. 1-min load average at start: {load:.1f} (wall times inflate on a "
        "busy machine; CPU times less so).\n\n" + markdown_table(headers, rows)
    )
    if args.no_write:
        print(text)
    else:
        write_section("synthetic", text)


if __name__ == "__main__":
    main()
