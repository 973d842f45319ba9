"""FSD++ latency against sweep density: FSD, FSD_6f and the FSD++ stream on denser sweeps of the same worlds.

The paper's latency target (FSD++ 68.7 ms against about 65 ms for FSD and 116.2 ms for FSD_6f) is measured on
Waymo's 64-beam sweeps of about 177k points, where the backbone is most of the cost and FSD++'s super sparse
input saves it. The demo's light 32-beam sensor gives 34k-point sweeps, where the per-object stages dominate
(docs/temporal.md, "Why, measured" 1). This runs the models of ``benchmarks/temporal.py --part models``
(``--workdir``; trained on the light sensor, nothing is trained here) on held-out logs simulated twice, the
same worlds (seed, log index) seen by the light sensor and by a Waymo-like one (64 beams at 0.14 deg, about
4x the points), and times the three side by side per sweep, one torch thread. The denser sweeps are off the
models' training distribution: their accuracy is printed for reference, the latencies and input sizes are
the measurement.

    python benchmarks/temporal_density.py --workdir /tmp/fsd_temporal_bench [--logs 2] [--frames 14]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from fsd.data.synthetic import WorldConfig  # noqa: E402
from temporal import DETECTOR_STAGES, STEADY_FROM, _Probe, one_sample, require_models, sweep_points  # noqa: E402

VAL_SEED = 1000  # fsd demo's held-out seed (its --seed 0 + 1000)
VEHICLE = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"


def sensors() -> dict[str, WorldConfig]:
    """The two views of the held-out worlds: the demo's light sensor and a Waymo-like one (same field of view,
    range and scene; 2x the beams at 0.14 deg instead of 0.3)."""
    light = WorldConfig.cpu_demo(40.0)
    dense = replace(light, sensor=replace(light.sensor, beams=64, azimuth_resolution_deg=0.14))
    return {"light (demo): 32 beams, 0.3 deg": light, "Waymo-like: 64 beams, 0.14 deg": dense}


def density_table(workdir: Path, model: str, num_logs: int, num_frames: int) -> str:
    from fsd.data.dataset import ClassMap, keep_mapped_boxes
    from fsd.data.synthetic import simulate_log
    from fsd.data.transforms import range_crop
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.evaluate import waymo_metrics
    from fsd.temporal.stream import TIME_CHANNEL, Stream
    from fsd.temporal.super_sparse import TimedPoints, concat_frames

    fsd_model, fck = model_from_checkpoint(workdir / "fsd/train/last.pt")
    fsd = _Probe(fsd_model)
    fsd6f = _Probe(model_from_checkpoint(workdir / "fsd6f/last.pt")[0])
    pp_model, pck = model_from_checkpoint(workdir / model / "last.pt")
    fsdpp = _Probe(pp_model)
    cfg = load_run_config("small", [])
    cmap = ClassMap(fck.model.class_names, cfg.data.class_map)
    channels = tuple(fck.model.point_channels)
    names = ("FSD", "FSD_6f", f"FSD++ ({model}, max age {pck.temporal.stream.max_age})")

    rows: list[list[object]] = []
    for sensor, world in sensors().items():
        latency: dict[str, list[float]] = {n: [] for n in names}
        inputs: dict[str, list[int]] = {n: [] for n in names}
        stages: dict[str, list[dict[str, float]]] = {n: [] for n in names}
        dets: dict[str, list[object]] = {n: [] for n in names}
        gt_frames = []
        raw: list[int] = []
        for log_index in range(num_logs):
            stream = Stream(fsdpp, fsd, pck.temporal.stream)
            previous: deque[TimedPoints] = deque(maxlen=5)
            for i, sweep in enumerate(simulate_log(world, VAL_SEED, num_frames, log_index)):
                frame = keep_mapped_boxes(range_crop(sweep, cfg.crop_range), cmap)
                current = sweep_points(frame, channels)
                steady = i >= STEADY_FROM
                with torch.no_grad():
                    t0 = time.perf_counter()
                    d_fsd = fsd.predict(one_sample(current.points, channels))[0]
                    ms_fsd = (time.perf_counter() - t0) * 1e3
                    last_fsd = fsd.last
                    t0 = time.perf_counter()
                    concat = concat_frames(current, list(previous)[::-1])
                    d_6f = fsd6f.predict(one_sample(concat, (*channels, TIME_CHANNEL)))[0]
                    ms_6f = (time.perf_counter() - t0) * 1e3
                previous.append(current)
                out = stream.step(frame)
                if not steady:
                    continue
                gt = np.array([cmap.model_class(str(c)) for c in frame.class_names], dtype=str).reshape(-1)
                gt_frames.append(replace(frame, class_names=gt))
                raw.append(int(current.points.shape[0]))
                step = (
                    (names[0], ms_fsd, int(current.points.shape[0]), last_fsd, d_fsd),
                    (names[1], ms_6f, int(concat.shape[0]), fsd6f.last, d_6f),
                    (names[2], out.latency_ms["total"], out.num_input_points, fsdpp.last, out.detections),
                )
                for n, ms, k, st, d in step:
                    latency[n].append(ms)
                    inputs[n].append(k)
                    stages[n].append(st)
                    dets[n].append(d)
            print(f"{sensor}: log {log_index + 1}/{num_logs} done", flush=True)
        med = {n: float(np.median(latency[n])) for n in names}
        for n in names:
            ap = (waymo_metrics(gt_frames, dets[n]) or {}).get(VEHICLE, {}).get("AP", 0.0)  # type: ignore[arg-type]
            st = {k: float(np.median([s.get(k, 0.0) for s in stages[n]])) for k in stages[n][0]}
            backbone = st.get("voxelize+encoder", 0.0)
            rows.append(
                [
                    sensor,
                    n,
                    int(np.median(raw)),
                    int(np.median(inputs[n])),
                    f"{med[n]:.0f}",
                    f"{med[n] / med[names[0]]:.2f}",
                    f"{med[n] / med[names[1]]:.2f}",
                    f"{backbone:.0f}",
                    f"{sum(st.get(k, 0.0) for k in DETECTOR_STAGES) - backbone:.0f}",
                    *(f"{st.get(k, 0.0):.0f}" for k in DETECTOR_STAGES[1:]),
                    int(st["foreground"]),
                    int(st["proposals"]),
                    f"{ap:.3f}",
                ]
            )
    table = markdown_table(
        [
            "sensor",
            "model",
            "raw points / sweep",
            "input points",
            "median latency ms",
            "vs FSD",
            "vs FSD_6f",
            "backbone ms (voxelize+encoder)",
            "after the backbone ms",
            *(f"{k} ms" for k in DETECTOR_STAGES[1:]),
            "foreground points",
            "stage-1 proposals",
            "Vehicle L1 AP (reference only)",
        ],
        rows,
    )
    return "\n".join(
        [
            "Models of `benchmarks/temporal.py --part models`, trained on the light sensor. "
            f"{num_logs} held-out logs (seed {VAL_SEED}) of {num_frames} sweeps, each simulated by both "
            f"sensors; sweeps from the {STEADY_FROM + 1}th on (full history), all three models per sweep "
            "back to back, 1 torch thread. Latency: FSD and FSD_6f from the sweep(s) in memory, "
            "FSD++ the whole stream step (input building, detector, skeleton sampling). The stage columns "
            "are the detector's own timers (medians; they do not add up to the median total).",
            "",
            table,
        ]
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--workdir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "fsd_temporal_bench",
        help="the trained models of benchmarks/temporal.py --part models (fsd, fsd6f and --model)",
    )
    ap.add_argument("--model", default="fsdpp", help="the FSD++ run directory in --workdir")
    ap.add_argument("--logs", type=int, default=2, help="held-out logs per sensor")
    ap.add_argument("--frames", type=int, default=14, help="sweeps per log")
    args = ap.parse_args()
    torch.set_num_threads(1)
    require_models(args.workdir, ("fsd", "fsd6f", args.model))
    text = density_table(args.workdir, args.model, args.logs, args.frames)
    print(text)
    write_section("FSD++ latency against sweep density", text)
