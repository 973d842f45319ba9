"""Per-range point density of synthetic sweeps against the real Argoverse 2 sample.

Points per square metre of ground area in horizontal range bins around the lidar (0-10, 10-20, 20-40, 40-60,
60-100 m), for the real AV2 sweeps in ``../shared/data/av2/val`` (read from there at run time, never copied)
and for synthetic sweeps of the AV2 preset (``WorldConfig.av2()``: two VLP-32C, one inverted), the CPU-demo
sensor and the other presets. Writes section "synthetic_density" of docs/benchmarks.md; ``--no-write`` prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd.data.synthetic import WorldConfig, make_log, simulate_sweep  # noqa: E402
from fsd.data.synthetic.simulate import lidar_in_ego  # noqa: E402

BINS_M = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 60.0), (60.0, 100.0))
# Sweeps taken from each synthetic log: at its start, middle and end (fractions of its length).
SAMPLED_AT = (0.0, 0.5, 1.0)
LOG_FRAMES = 150
DEFAULT_AV2 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "av2" / "val"


def density_by_range(
    xy: NDArray[np.floating], centre: NDArray[np.floating] | None = None
) -> NDArray[np.float64]:
    """(len(BINS_M),) points per square metre in each horizontal range ring around ``centre`` (2,)."""
    c = np.zeros(2) if centre is None else np.asarray(centre, dtype=np.float64)
    r = np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1])
    return np.array([((r >= lo) & (r < hi)).sum() / (np.pi * (hi * hi - lo * lo)) for lo, hi in BINS_M])


def real_av2_density(root: Path) -> tuple[NDArray[np.float64], int]:
    """Mean density per bin over the real AV2 sweeps under ``root`` (around the upper lidar), and the sweep
    count."""
    import pyarrow.feather as feather

    files = sorted(root.glob("*/sensors/lidar/*.feather"))
    if not files:
        raise ValueError(f"{root}: no */sensors/lidar/*.feather (the real AV2 sample is not there)")
    out = []
    for f in files:
        calib = feather.read_table(f.parents[2] / "calibration" / "egovehicle_SE3_sensor.feather").to_pandas()
        up = calib[calib.sensor_name == "up_lidar"].iloc[0]
        t = feather.read_table(f, columns=["x", "y"]).to_pandas()
        xy = np.stack([t.x.to_numpy(np.float64), t.y.to_numpy(np.float64)], axis=1)
        out.append(density_by_range(xy, np.array([up.tx_m, up.ty_m])))
    return np.mean(out, axis=0), len(files)


def synthetic_density(
    config: WorldConfig, logs: int, seed: int, frames: int = LOG_FRAMES
) -> tuple[NDArray[np.float64], float]:
    """Mean density per bin over ``SAMPLED_AT`` sweeps (start, middle, end) of each of ``logs`` logs of
    ``frames`` sweeps (an AV2 log's 15 s; the junction lies near the middle), around the first lidar; and the
    median points per sweep."""
    out, points = [], []
    for i in range(logs):
        log = make_log(config, seed, frames, i)
        rng = np.random.default_rng([seed, i, 1])
        for at in SAMPLED_AT:
            k = int(round(at * (frames - 1)))
            frame = simulate_sweep(log.scene, config.lidars, k, rng, ego_origin=config.ego_origin_m).frame
            out.append(
                density_by_range(frame.points[:, :2], lidar_in_ego(config.sensor, config.ego_origin_m))
            )
            points.append(frame.num_points)
    return np.mean(out, axis=0), float(np.median(points))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--av2", type=Path, default=DEFAULT_AV2, help="the real AV2 split (log folders)")
    parser.add_argument("--logs", type=int, default=6, help="synthetic logs per preset (3 sweeps each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="print only, do not touch docs/benchmarks.md")
    args = parser.parse_args()
    real, n_real = real_av2_density(args.av2)
    presets = [
        ("AV2 preset (2 x VLP-32C, 200 m)", WorldConfig.av2()),
        ("CPU demo (32 beams uniform, 40 m)", WorldConfig.cpu_demo(40.0)),
        ("Waymo top (64 beams, 75 m)", WorldConfig.waymo()),
        ("KITTI-like (HDL-64E, 120 m)", WorldConfig.kitti()),
    ]
    bins = [f"{lo:.0f}-{hi:.0f} m" for lo, hi in BINS_M]
    rows: list[list[object]] = [[f"real AV2 ({n_real} sweeps)", "-", *[f"{v:.3g}" for v in real], "-", "-"]]
    verdict = ""
    for name, cfg in presets:
        dens, pts = synthetic_density(cfg, args.logs, args.seed)
        ratio = dens / real
        with np.errstate(divide="ignore"):
            worst = float(np.max(np.maximum(ratio, 1 / ratio)))
        rows.append(
            [
                name,
                int(pts),
                *[f"{d:.3g} ({r:.2f}x)" for d, r in zip(dens, ratio)],
                f"{worst:.2f}",
                f"{dens[:2].mean() / dens[3]:.0f}x" if dens[3] > 0 else "-",
            ]
        )
        print(
            f"{name}: " + ", ".join(f"{b} {d:.3g} ({r:.2f}x)" for b, d, r in zip(bins, dens, ratio)),
            flush=True,
        )
        if cfg is presets[0][1]:
            verdict = (
                f"AV2 preset: every bin within {worst:.2f}x of the real sample "
                f"({'meets' if worst <= 2 else 'does NOT meet'} the 2x target)."
            )
    headers = [
        "sweeps",
        "points/sweep",
        *[f"{b} pts/m² (ratio to real)" for b in bins],
        "worst ratio",
        "0-20 / 40-60 m",
    ]
    real_ratio = real[:2].mean() / real[3]
    rows[0][-1] = f"{real_ratio:.0f}x"
    text = (
        "Points per m² of ground area by horizontal range from the (upper) lidar: the real AV2 sample "
        f"(`{args.av2}`, read at run time) against the first, middle and last sweep of each of {args.logs} "
        f"synthetic logs of {LOG_FRAMES} sweeps (15 s, as an AV2 log) per preset (seed {args.seed}, each "
        "preset's default scene, street types drawn per log). Ratio = synthetic / "
        "real; the worst ratio is max(r, 1/r) over the bins (inf where a sensor's range ends before the "
        f"bin).\n\n{verdict}\n\n" + markdown_table(headers, rows)
    )
    print(text)
    if not args.no_write:
        write_section("synthetic_density", text)


if __name__ == "__main__":
    main()
