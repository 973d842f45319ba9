"""Resident memory of ``fsd stream`` over a long synthetic log: the curve, and the growth from frame 100 to
the last frame (the target: under 5 % from frame 100 to frame 1,000).

    PYTHONPATH=src python benchmarks/stream_memory.py [--frames 1000] [--workdir DIR]

Writes a synthetic log (16 beams at 1 deg, 30 m: a few thousand points per sweep, so that 1,000 sweeps take
minutes), an untrained small FSD and FSD++ as checkpoints, then runs ``fsd stream ... --out pred.feather``
in a subprocess and reads its VmRSS from /proc after every frame line it prints. Linux only.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FSDPP = [
    "model.point_channels=[x, y, z, intensity, time]",
    "temporal.stream.base_frames=2",
    "temporal.stream.skeleton_frames=2",
]


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def _checkpoint(path: Path, overrides: list[str]) -> None:
    import torch

    from fsd.config import to_dict
    from fsd.engine.checkpoint import build_model, save_checkpoint
    from fsd.engine.config import load_run_config

    cfg = load_run_config("small", overrides)
    torch.manual_seed(0)
    model = build_model(cfg)
    save_checkpoint(path, {"model": model.state_dict(), "config": to_dict(cfg), "step": 0})


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--workdir", type=Path, default=None, help="keep the log and outputs here")
    args = parser.parse_args()
    if not Path("/proc/self/status").exists():
        print("stream_memory: needs Linux /proc; skipped")
        return 0
    from fsd.data.synthetic import SceneConfig, SensorConfig, WorldConfig, write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        work = args.workdir or Path(tmp)
        t0 = time.monotonic()
        world = WorldConfig(
            sensor=SensorConfig(beams=16, azimuth_resolution_deg=1.0, max_range_m=30.0),
            scene=SceneConfig(num_vehicles=8, num_pedestrians=3, num_cyclists=2),
        )
        if not (work / "val").is_dir():
            write_dataset(work, "val", 1, args.frames, seed=5, config=world, progress=None)
        _checkpoint(work / "fsd.pt", [])
        _checkpoint(work / "fsdpp.pt", FSDPP)
        print(f"log of {args.frames} sweeps and checkpoints in {time.monotonic() - t0:.0f} s", flush=True)
        cmd = [
            sys.executable,
            "-c",
            "import sys; from fsd.cli import main; sys.exit(main())",
            "stream",
            "small",
        ]
        cmd += ["--ckpt", str(work / "fsdpp.pt"), str(work / "val"), "--seed-ckpt", str(work / "fsd.pt")]
        cmd += ["--out", str(work / "pred.feather"), "--overwrite"]
        for o in FSDPP:
            cmd += ["--set", o]
        env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        assert proc.stdout is not None
        curve: list[tuple[int, float]] = []
        for line in proc.stdout:
            if " boxes, input " in line:
                curve.append((len(curve) + 1, _rss_mb(proc.pid)))
                if len(curve) % 100 == 0:
                    print(f"  ... frame {len(curve)}: {curve[-1][1]:.1f} MB", flush=True)
        rc = proc.wait()
    if rc != 0 or not curve:
        print(f"fsd stream failed (status {rc})")
        return 1
    marks = sorted(
        {1, 10, 50, 100, 200, 300, 400, 500, 600, 700, 800, 900, len(curve)} & set(range(1, len(curve) + 1))
    )
    print("frame  RSS MB")
    for k in marks:
        print(f"{k:5d}  {curve[k - 1][1]:7.1f}")
    if len(curve) >= 100:
        a, b = curve[99][1], curve[-1][1]
        print(f"growth frame 100 -> {len(curve)}: {a:.1f} -> {b:.1f} MB ({(b / a - 1) * 100:+.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
