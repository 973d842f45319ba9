"""``fsd synth``: write synthetic LiDAR logs in the Argoverse 2 sensor-dataset layout."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from fsd.cli.checks import UsageError, add_overwrite_flag, output_folder, positive

PRESETS = ("av2", "waymo", "kitti")


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "synth",
        help="simulate LiDAR logs of a synthetic street and write them in the AV2 layout",
        description="Ray-cast a spinning multi-beam LiDAR through procedurally built streets and write "
        "{out}/{split}/{log_id}/ in the Argoverse 2 sensor-dataset layout.",
    )
    p.add_argument("--out", required=True, type=Path, help="dataset root (split folder inside)")
    p.add_argument("--split", default="train", help="split folder name (default train)")
    p.add_argument("--logs", type=int, default=8, help="number of logs (default 8)")
    p.add_argument("--frames", type=int, default=40, help="sweeps per log at 10 Hz (default 40)")
    p.add_argument("--seed", type=int, default=0, help="world seed; log i uses (seed, i) (default 0)")
    p.add_argument(
        "--range",
        dest="max_range",
        type=float,
        default=None,
        help="max range, m (default 75; a preset's own)",
    )
    p.add_argument("--beams", type=int, default=None, help="number of lasers (default 64; 32 with --light)")
    p.add_argument("--azimuth-res", type=float, default=None, help="azimuth step, deg (default 0.2)")
    p.add_argument(
        "--light", action="store_true", help="CPU-demo sensor: 32 beams at 0.3 deg (~35k points per sweep)"
    )
    p.add_argument("--hdl64", action="store_true", help="HDL-64E two-block beam elevations (64 beams)")
    p.add_argument(
        "--preset",
        choices=PRESETS,
        help="a real sensor's published geometry: av2 (two VLP-32C, one inverted, AV2's ego frame, 200 m by "
        "default), waymo (top lidar, 64 beams), kitti (HDL-64E at KITTI's mount); --range sets its range",
    )
    p.add_argument("--large-vehicles-rich", action="store_true", help="about half the vehicles 8-18 m long")
    p.add_argument("--workers", type=int, default=1, help="processes simulating logs in parallel (default 1)")
    p.add_argument("--quiet", action="store_true", help="no per-log progress lines")
    add_overwrite_flag(p, "logs of the same ids (same seed and index)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsd.data.synthetic import SensorConfig, WorldConfig

    for name in ("logs", "frames", "workers", "beams"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise UsageError(f"--{name} {value}: must be >= 1")
    if args.max_range is not None:
        positive(args.max_range, "--range")
    if args.azimuth_res is not None:
        positive(args.azimuth_res, "--azimuth-res")
    if not args.split or "/" in args.split or args.split in (".", ".."):
        raise UsageError(f"--split {args.split!r}: must be a plain folder name")
    if args.preset is not None:
        clash = [f for f, on in (("--light", args.light), ("--hdl64", args.hdl64)) if on]
        clash += [
            f for f, v in (("--beams", args.beams), ("--azimuth-res", args.azimuth_res)) if v is not None
        ]
        if clash:
            raise UsageError(f"--preset {args.preset} fixes the sensor: drop {', '.join(clash)}")
        build = {"av2": WorldConfig.av2, "waymo": WorldConfig.waymo, "kitti": WorldConfig.kitti}[args.preset]
        config = build() if args.max_range is None else build(args.max_range)
        if args.large_vehicles_rich:
            config = WorldConfig.large_vehicles_rich(config)
        output_folder(args.out / args.split, "--out", overwrite=True)
        return _write(args, config)
    if args.max_range is None:
        args.max_range = 75.0
    config = WorldConfig.cpu_demo(args.max_range) if args.light else WorldConfig()
    sensor = (
        SensorConfig.hdl64(args.max_range)
        if args.hdl64
        else replace(config.sensor, max_range_m=args.max_range)
    )
    if args.beams is not None:
        if args.hdl64:
            raise ValueError("--beams cannot be combined with --hdl64 (its 64 elevations are fixed)")
        sensor = replace(sensor, beams=args.beams)
    if args.azimuth_res is not None:
        sensor = replace(sensor, azimuth_resolution_deg=args.azimuth_res)
    config = replace(config, sensor=sensor)
    if args.large_vehicles_rich:
        config = WorldConfig.large_vehicles_rich(config)
    output_folder(args.out / args.split, "--out", overwrite=True)
    return _write(args, config)


def _write(args: argparse.Namespace, config: Any) -> int:
    from fsd.data.synthetic import write_dataset

    start = time.perf_counter()
    progress = None if args.quiet else print
    dirs = write_dataset(
        args.out,
        args.split,
        args.logs,
        args.frames,
        args.seed,
        config,
        progress=progress,
        workers=args.workers,
        overwrite=args.overwrite,
    )
    print(
        f"wrote {len(dirs)} logs x {args.frames} sweeps to {args.out / args.split} "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0
