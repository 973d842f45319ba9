"""Where multi-sweep boxes sit on moving objects: FSD against the FSD++ stream, per class, moving vs static.

For every GT box of the held-out logs of ``benchmarks/temporal.py --part models`` (sweeps with full history),
the nearest detection of its class (score > 0.3, BEV centre distance) gives the recall within 0.5 / 1 / 2 m
and, for the matches within 2 m, the centre offset along the GT heading (negative: behind the object) and
across it. An object is moving when its track's centre moved more than 1 m/s in the city frame since the
previous sweep. Reads the checkpoints of ``--workdir`` (trained by ``benchmarks/temporal.py``); trains
nothing.

    python benchmarks/temporal_lag.py --workdir /tmp/fsd_temporal_bench [--model fsdpp_init_false_seeds]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402
from temporal import LABELS, STEADY_FROM, one_sample, require_models, sweep_points  # noqa: E402

MOVING_MPS = 1.0
SCORE = 0.3
RADII = (0.5, 1.0, 2.0)


def lag_table(workdir: Path, model: str) -> str:
    from fsd.data.dataset import ClassMap
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.data import open_split
    from fsd.structures import Detections
    from fsd.temporal.stream import Stream

    fsd, fck = model_from_checkpoint(workdir / "fsd/train/last.pt")
    fsdpp, pck = model_from_checkpoint(workdir / model / "last.pt")
    classes = tuple(fck.model.class_names)
    cmap = ClassMap(classes)
    channels = tuple(fck.model.point_channels)
    # (detector, class, moving) -> rows of (distance, along, across)
    found: dict[tuple[str, str, bool], list[tuple[float, float, float]]] = {}
    for seq in open_split(workdir / "fsd/data", "val"):
        stream = Stream(fsdpp, fsd, pck.temporal.stream)
        previous: dict[str, np.ndarray] = {}
        previous_ns = 0
        for i in range(len(seq)):
            frame = seq[i]
            out = stream.step(frame)
            labels = cmap.indices(frame.class_names)
            boxes = frame.boxes.tensor
            city = boxes[:, :3] @ frame.city_T_ego[:3, :3].T + frame.city_T_ego[:3, 3]
            tracks = frame.track_ids.astype(str)
            dt = (frame.timestamp_ns - previous_ns) * 1e-9
            speed = np.array(
                [
                    np.hypot(*(city[j, :2] - previous[t][:2])) / dt if t in previous else np.nan
                    for j, t in enumerate(tracks)
                ]
            )
            previous, previous_ns = {t: city[j] for j, t in enumerate(tracks)}, frame.timestamp_ns
            if i < STEADY_FROM:
                continue
            with torch.no_grad():
                single = fsd.predict(one_sample(sweep_points(frame, channels).points, channels))
            dets: dict[str, Detections] = {"FSD": single[0], LABELS[model]: out.detections}
            for name, d in dets.items():
                for c, cls in enumerate(classes):
                    keep = (d.labels == c) & (d.scores > SCORE)
                    centres = d.boxes[keep, :2].numpy()
                    for j in np.flatnonzero((labels == c) & np.isfinite(speed)):
                        key = (name, cls, bool(speed[j] > MOVING_MPS))
                        if len(centres) == 0:
                            found.setdefault(key, []).append((np.inf, np.nan, np.nan))
                            continue
                        off = centres - boxes[j, :2]
                        k = int(np.argmin(np.hypot(off[:, 0], off[:, 1])))
                        c_, s_ = np.cos(boxes[j, 6]), np.sin(boxes[j, 6])
                        along = off[k, 0] * c_ + off[k, 1] * s_
                        across = -off[k, 0] * s_ + off[k, 1] * c_
                        found.setdefault(key, []).append((float(np.hypot(*off[k])), along, across))
    rows = []
    for (name, cls, moving), v in sorted(found.items(), key=lambda kv: (kv[0][1], not kv[0][2], kv[0][0])):
        a = np.array(v)
        near = a[a[:, 0] < 2.0]
        rows.append(
            [
                cls,
                "moving" if moving else "static",
                name,
                len(a),
                *[f"{(a[:, 0] < r).mean():.2f}" for r in RADII],
                f"{np.median(near[:, 1]):+.2f}" if len(near) else "",
                f"{np.median(np.abs(near[:, 2])):.2f}" if len(near) else "",
            ]
        )
    headers = [
        "class",
        "GT",
        "detector",
        "GT boxes",
        *[f"recall@{r:g} m" for r in RADII],
        "median offset along heading (m)",
        "median |offset| across (m)",
    ]
    note = (
        f"Held-out logs of `benchmarks/temporal.py --part models` ({workdir}), sweeps with full history "
        f"(index >= {STEADY_FROM}). Nearest detection of the GT's class with score > {SCORE:g} (BEV centre); "
        "offsets over the matches within 2 m, negative along = behind the object. Moving: the track's "
        f"centre moved > {MOVING_MPS:g} m/s since the previous sweep (city frame). FSD++: `{model}` as the "
        f"online stream at its trained settings (max age {pck.temporal.stream.max_age}), seeded by the FSD "
        "on each log's first sweep."
    )
    return f"{note}\n\n{markdown_table(headers, rows)}"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "fsd_temporal_bench")
    ap.add_argument("--model", default="fsdpp_init_false_seeds", choices=sorted(LABELS))
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    require_models(args.workdir, ("fsd", args.model))
    text = lag_table(args.workdir, args.model)
    print(text)
    write_section("FSD++ box offsets on moving objects", text)
