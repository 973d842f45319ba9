"""``fsd convert SRC --to custom|av2 --out DIR``: a dataset in any readable layout to another layout."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "convert",
        help="write a dataset (any layout fsd reads) in the custom (OpenPCDet) or the AV2 layout",
        description="Boxes, classes, timestamps and poses are kept; AV2 -> custom -> AV2 is exact. "
        "DIR must not exist: it appears whole when the conversion has finished.",
    )
    p.add_argument("src", help="a log, a split or a dataset root (AV2, KITTI, custom, Waymo v2)")
    p.add_argument("--to", required=True, choices=("custom", "av2"), help="layout written")
    p.add_argument("--out", required=True, help="output folder (must not exist)")
    p.add_argument(
        "--split",
        help="put every sample in this split (custom: ImageSets/<split>.txt; av2: DIR/<split>/<log_id>); "
        "default: keep the source's splits (train/val/test folders or ImageSets files)",
    )
    p.add_argument(
        "--intensity-scale",
        type=float,
        default=1.0,
        help="multiply intensity by this before writing (AV2 stores uint8 0..255: 255 for KITTI's 0..1)",
    )
    p.set_defaults(func=run)


def check_args(args: argparse.Namespace) -> None:
    """Argument checks before any work: the source exists, the output does not, its parent does."""
    if not Path(args.src).exists():
        raise FileNotFoundError(f"source not found: {args.src}")
    out = Path(args.out)
    if out.exists():
        raise ValueError(f"--out {out} exists; choose a new folder (nothing is overwritten)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out {out}: parent folder {out.parent} not found")
    if not args.intensity_scale > 0:
        raise ValueError(f"--intensity-scale must be > 0, got {args.intensity_scale}")


def run(args: argparse.Namespace) -> int:
    from fsd.data.convert import convert_dataset

    check_args(args)
    report = convert_dataset(
        args.src, args.to, args.out, split=args.split, intensity_scale=args.intensity_scale
    )
    print(
        f"wrote {report.logs} log(s), {report.sweeps} sweeps, {report.boxes} boxes to {report.out} "
        f"({args.to} layout)"
    )
    if report.max_xyz_rounding_m > 0:
        print(f"note: AV2 stores x/y/z as float16; points moved by up to {report.max_xyz_rounding_m:.4f} m")
    if report.max_intensity_rounding > 0:
        print(
            "note: AV2 stores intensity as uint8; values rounded by up to "
            f"{report.max_intensity_rounding:.3f}"
        )
    return 0
