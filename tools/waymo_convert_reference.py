"""Convert a v2 segment's range images with the official Waymo package, to compare with fsd.data.waymo.

Run with the official environment's python (``make waymo-env``), not the project's:

    .venv-waymo/bin/python tools/waymo_convert_reference.py SPLIT_DIR SEGMENT OUT.npz

It reads the components with pandas, builds the official v2 dataclasses with ``Component.from_dict`` and
calls ``waymo_open_dataset.v2.perception.utils.lidar_utils.convert_range_image_to_point_cloud`` (float32, as
shipped) with the TOP lidar's per-pixel pose and the frame's vehicle pose. It also runs the same official
pipeline (``range_image_utils.extract_point_cloud_from_range_image``) with ``dtype=tf.float64``, so that
differences due to float32 arithmetic can be told apart from differences in geometry.

OUT.npz holds, per ``{timestamp}_{laser}_{return}``: ``f32_*`` (N, 6) float32 range, intensity, elongation,
x, y, z from the official function, and ``f64_*`` (N, 3) float64 x, y, z from the float64 run.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split_dir", type=Path)
    parser.add_argument("segment")
    parser.add_argument("out", type=Path)
    args = parser.parse_args(argv)

    import numpy as np
    import pandas as pd
    import tensorflow as tf
    from waymo_open_dataset import v2
    from waymo_open_dataset.utils import range_image_utils
    from waymo_open_dataset.v2.perception.utils import lidar_utils

    def read(component: str) -> pd.DataFrame:
        return pd.read_parquet(args.split_dir / component / f"{args.segment}.parquet")

    lidar = read("lidar")
    calib = read("lidar_calibration")
    pixel_pose = read("lidar_pose")
    vehicle_pose = read("vehicle_pose")

    calibrations = {
        int(row["key.laser_name"]): v2.LiDARCalibrationComponent.from_dict(row) for _, row in calib.iterrows()
    }
    frame_poses = {
        int(row["key.frame_timestamp_micros"]): v2.VehiclePoseComponent.from_dict(row)
        for _, row in vehicle_pose.iterrows()
    }
    pixel_poses = {
        (int(row["key.frame_timestamp_micros"]), int(row["key.laser_name"])): v2.LiDARPoseComponent.from_dict(
            row
        )
        for _, row in pixel_pose.iterrows()
    }

    out: dict[str, np.ndarray] = {}
    for _, row in lidar.iterrows():
        comp = v2.LiDARComponent.from_dict(row)
        ts, laser = int(comp.key.frame_timestamp_micros), int(comp.key.laser_name)
        cal = calibrations[laser]
        pp = pixel_poses.get((ts, laser))
        fp = frame_poses[ts] if pp is not None else None
        for ret, ri in enumerate(comp.range_image_returns, start=1):
            if ri is None or ri.values is None:
                continue
            pts = lidar_utils.convert_range_image_to_point_cloud(
                ri,
                cal,
                pixel_pose=None if pp is None else pp.range_image_return1,
                frame_pose=fp,
                keep_polar_features=True,
            )
            out[f"f32_{ts}_{laser}_{ret}"] = pts.numpy()

            # Same official pipeline in float64 (its dtype argument), valid pixels only.
            img = ri.tensor
            incl = (
                tf.convert_to_tensor(cal.beam_inclination.values, dtype=tf.float64)
                if cal.beam_inclination.values is not None
                else range_image_utils.compute_inclination(
                    tf.constant([cal.beam_inclination.min, cal.beam_inclination.max], dtype=tf.float64),
                    height=img.shape[0],
                )
            )
            incl = tf.reverse(incl, axis=[-1])
            ext = tf.reshape(tf.convert_to_tensor(cal.extrinsic.transform, dtype=tf.float64), (4, 4))
            kwargs = {}
            if pp is not None:
                pose64 = v2.perception.lidar.PoseRangeImage(
                    values=np.asarray(pp.range_image_return1.values, dtype=np.float64),
                    shape=pp.range_image_return1.shape,
                )
                kwargs["pixel_pose"] = lidar_utils.convert_lidar_pose_range_image_to_transformation(pose64)[
                    None
                ]
                kwargs["frame_pose"] = tf.reshape(
                    tf.convert_to_tensor(fp.world_from_vehicle.transform, dtype=tf.float64), (1, 4, 4)
                )
            cart = range_image_utils.extract_point_cloud_from_range_image(
                tf.cast(img[None, ..., 0], tf.float64), ext[None], incl[None], dtype=tf.float64, **kwargs
            )[0]
            mask = img[..., 0] > 0
            out[f"f64_{ts}_{laser}_{ret}"] = tf.gather_nd(cart, tf.compat.v1.where(mask)).numpy()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, **out)
    print(f"wrote {len(out)} arrays to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
