"""Cost of ``train.deterministic`` on CPU: forward + backward time of the small FSD with and without
``torch.use_deterministic_algorithms``, both modes on the same batch each step, in alternating order.

    PYTHONPATH=src python benchmarks/deterministic_cost.py [--steps 12] [--threads 2]

Prints the median time of each mode and the median of the per-step ratios.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=12, help="timed steps per mode")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from fsd.data.dataset import collate
    from fsd.data.synthetic import SceneConfig, SensorConfig, WorldConfig, write_dataset
    from fsd.determinism import deterministic_algorithms
    from fsd.engine.checkpoint import build_model
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split, train_dataset
    from fsd.engine.train import build_optimizer

    with tempfile.TemporaryDirectory() as tmp:
        world = WorldConfig(
            sensor=SensorConfig(beams=32, azimuth_resolution_deg=0.4, max_range_m=40.0),
            scene=SceneConfig(num_vehicles=12, num_pedestrians=6, num_cyclists=3),
        )
        write_dataset(Path(tmp), "train", num_logs=1, num_frames=4, seed=0, config=world, progress=None)
        cfg = load_run_config("small", [f"data.root={tmp}", "train.device=cpu"])
        ds = train_dataset(cfg, open_split(tmp, "train"))
        torch.manual_seed(0)
        model = build_model(cfg)
        model.train()
        opt = build_optimizer(model, cfg.train)
        times: dict[bool, list[float]] = {False: [], True: []}
        ratios = []
        for step in range(args.steps + 1):
            ds.set_epoch(step)
            batch = collate(
                [ds[step % len(ds)], ds[(step + 1) % len(ds)]], ds.class_map, cfg.model.point_channels
            )
            # Both modes on the same batch and weights, in alternating order (load drifts hit both alike).
            dt = {}
            for on in (False, True) if step % 2 else (True, False):
                restore = deterministic_algorithms(on)
                torch.manual_seed(step)
                t0 = time.perf_counter()
                loss = model(batch, step)["loss"]
                opt.zero_grad(set_to_none=True)
                loss.backward()
                dt[on] = time.perf_counter() - t0
                restore()
            opt.step()
            if step >= 1:  # the first step pays one-off costs
                for on in (False, True):
                    times[on].append(dt[on])
                ratios.append(dt[True] / dt[False])
    off, on_ = statistics.median(times[False]), statistics.median(times[True])
    print(f"threads {torch.get_num_threads()}, {args.steps} steps per mode (alternated)")
    print(f"median forward+backward: deterministic off {off * 1e3:.0f} ms, on {on_ * 1e3:.0f} ms")
    print(
        f"median per-step ratio on/off {statistics.median(ratios):.3f} "
        f"(min {min(ratios):.3f}, max {max(ratios):.3f})"
    )


if __name__ == "__main__":
    main()
