"""A log, its boxes and an FSD++ stream run as a rerun recording (``.rrd`` file or rerun's web viewer).

rerun-sdk is an optional dependency (``pip install 'fsd[viewer]'``); :func:`require_rerun` says so in one line
when it is absent. Entities (all on one timeline, ``time``, the sweep timestamps):

    world                      right-handed, z up; the ego frame of the log's first sweep
    world/trajectory           ego positions of the sweeps so far (line strip)
    world/ego                  the ego pose of the sweep (Transform3D: first_T_city @ city_T_ego)
    world/ego/points           the sweep's points (N), coloured by height or intensity
    world/ego/gt_boxes         ground-truth boxes (M), labelled with their class
    world/ego/pred_boxes       predicted boxes (K), labelled "CLASS 0.87"
    world/ego/fsdpp/residual   FSD++ residual points fed to the model (current and past residuals)
    world/ego/fsdpp/skeleton   FSD++ skeleton points fed to the model (from the previous steps' seeds)
    world/ego/fsdpp/seeds      the step's seed boxes (its detections that seed skeleton points)

Files appear atomically: the recording is written to a temporary name next to the target and renamed on
:meth:`Recording.close`.
"""

from __future__ import annotations

import os
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any
from urllib.parse import quote

import numpy as np
from numpy.typing import NDArray

from fsd.structures.boxes import Boxes3D
from fsd.structures.frame import Frame
from fsd.structures.se3 import inverse_se3
from fsd.viz.stream_parts import StreamParts

INSTALL_HINT = "pip install 'fsd[viewer]' (or: pip install rerun-sdk==0.41.0)"
TIMELINE = "time"
COLOR_MODES: tuple[str, ...] = ("height", "intensity")
ENTITIES = {
    "points": "world/ego/points",
    "gt_boxes": "world/ego/gt_boxes",
    "pred_boxes": "world/ego/pred_boxes",
    "ego": "world/ego",
    "trajectory": "world/trajectory",
    "residual": "world/ego/fsdpp/residual",
    "skeleton": "world/ego/fsdpp/skeleton",
    "seeds": "world/ego/fsdpp/seeds",
}
_HEIGHT_RANGE_M = (-2.0, 4.0)  # ego-frame z mapped onto the colour map (ground to truck roofs)


class ViewerUnavailable(ImportError):
    """rerun-sdk is not installed; the message says what to install."""


def require_rerun() -> ModuleType:
    """The ``rerun`` module, or :class:`ViewerUnavailable` naming what to install."""
    try:
        import rerun
    except ModuleNotFoundError as e:
        if e.name not in ("rerun", "rerun_bindings"):
            raise
        raise ViewerUnavailable(
            f"the viewer needs rerun-sdk, which is not installed: {INSTALL_HINT}"
        ) from None
    return rerun


@dataclass(frozen=True)
class ScoredBoxes:
    """Predicted boxes of one sweep: boxes (K, 7|9) in the ego frame, class names (K,), scores (K,)."""

    boxes: Boxes3D
    names: NDArray[np.str_]
    scores: NDArray[np.float64]

    def __post_init__(self) -> None:
        if not (len(self.boxes) == len(self.names) == len(self.scores)):
            raise ValueError(
                f"ScoredBoxes: {len(self.boxes)} boxes, {len(self.names)} names, {len(self.scores)} scores"
            )

    @staticmethod
    def from_detections(detections: Any) -> ScoredBoxes:
        """From :class:`fsd.structures.Detections` (torch tensors on any device)."""
        boxes = detections.boxes.detach().cpu().double().numpy().reshape(-1, detections.boxes.shape[-1])
        return ScoredBoxes(
            Boxes3D(boxes[:, :7]),
            np.asarray(detections.names(), dtype=str).reshape(-1),
            detections.scores.detach().cpu().double().numpy().reshape(-1),
        )


# ---------------------------------------------------------------------------------------------- colouring
def _colormap(values: NDArray[np.floating], lo: float, hi: float) -> NDArray[np.uint8]:
    from matplotlib import colormaps

    t = np.clip((np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    return (colormaps["turbo"](t)[:, :3] * 255).astype(np.uint8)


def point_colors(frame: Frame, color_by: str) -> NDArray[np.uint8]:
    """(N, 3) uint8 colours: ego-frame height over -2..4 m, or intensity over its 1st..99th percentile."""
    if color_by == "height":
        return _colormap(frame.xyz[:, 2], *_HEIGHT_RANGE_M)
    if color_by == "intensity":
        values = frame.channel("intensity")
        if not len(values):
            return np.zeros((0, 3), np.uint8)
        lo, hi = np.percentile(values, [1, 99])
        return _colormap(values, float(lo), float(hi))
    raise ValueError(f"color_by {color_by!r}: expected one of {', '.join(COLOR_MODES)}")


def class_colors(names: NDArray[np.str_]) -> NDArray[np.uint8]:
    """(M, 3) uint8 colour per class name, the same name always the same colour (tab10 by a stable hash)."""
    from zlib import crc32

    from matplotlib import colormaps

    palette = (colormaps["tab10"](np.arange(10))[:, :3] * 255).astype(np.uint8)
    return palette[[crc32(str(n).encode()) % len(palette) for n in names]].reshape(-1, 3)


def _quaternions_xyzw(yaw: NDArray[np.float64]) -> NDArray[np.float32]:
    half = np.asarray(yaw, dtype=np.float64) / 2
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1).astype(np.float32)


def default_blueprint(name: str) -> Any:
    """The layout a recording opens with: one 3D view of ``world`` seen from behind and above the first ego
    pose, on a dark background, the time panel open and the side panels closed."""
    import rerun.blueprint as rrb

    view = rrb.Spatial3DView(
        origin="world",
        name=name,
        background=[12, 12, 16],
        eye_controls=rrb.EyeControls3D(
            position=[-45.0, -20.0, 40.0], look_target=[12.0, 0.0, 0.0], eye_up=[0, 0, 1]
        ),
    )
    return rrb.Blueprint(
        view,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded"),
    )


# ---------------------------------------------------------------------------------------------- recording
class Recording:
    """A rerun recording written while sweeps are logged: :meth:`log_frame` per sweep, then :meth:`close`.

    out:       the ``.rrd`` file to write (atomically: a temporary name, renamed by :meth:`close`); None with
               ``serve``.
    serve:     serve the recording over gRPC and rerun's web viewer on ``web_port`` (0: any free port).
    color_by:  "height" or "intensity".
    name:      the recording's name in the viewer (e.g. the log id).
    """

    def __init__(
        self,
        out: Path | str | None,
        *,
        serve: bool = False,
        web_port: int = 9090,
        grpc_port: int = 9876,
        color_by: str = "height",
        name: str = "fsd",
    ) -> None:
        if color_by not in COLOR_MODES:
            raise ValueError(f"color_by {color_by!r}: expected one of {', '.join(COLOR_MODES)}")
        if out is None and not serve:
            raise ValueError("a recording needs an output file or serve=True")
        self.rr = require_rerun()
        self.color_by = color_by
        self.out = None if out is None else Path(out)
        self._tmp: Path | None = None
        self._origin_T_city: NDArray[np.float64] | None = None
        self._trajectory: list[NDArray[np.float64]] = []
        self._log_id = ""
        self.viewer_url: str | None = None
        self.rec = self.rr.RecordingStream("fsd", make_default=False)
        self.rec.send_recording_name(name)
        if self.out is not None:
            self.out.parent.mkdir(parents=True, exist_ok=True)  # as fsd.atomic's writers do
            fd, tmp = tempfile.mkstemp(prefix=f".{self.out.name}.", suffix=".rrd", dir=self.out.parent)
            os.close(fd)
            self._tmp = Path(tmp)
            # A run that fails before close() leaves no half-written file behind.
            self._cleanup = weakref.finalize(self, Path(tmp).unlink, missing_ok=True)
            self.rec.save(str(self._tmp))
        if serve:
            uri = self.rec.serve_grpc(grpc_port=grpc_port)
            self.rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
            self.viewer_url = f"http://localhost:{web_port}/?url={quote(uri, safe='')}"
        self.rec.send_blueprint(default_blueprint(name), make_active=True, make_default=True)
        self.rec.log("world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_frame(
        self,
        frame: Frame,
        predictions: ScoredBoxes | None = None,
        stream_parts: StreamParts | None = None,
    ) -> None:
        """One sweep at its timestamp: pose, trajectory, points, GT boxes, predictions, FSD++ parts
        (:meth:`StreamOutput.parts` of a ``Stream(..., keep_inputs=True)`` step, or a saved one)."""
        rr, rec = self.rr, self.rec
        rec.set_time(TIMELINE, timestamp=np.datetime64(int(frame.timestamp_ns), "ns"))
        if self._origin_T_city is None or frame.log_id != self._log_id:  # a new log: a new origin
            self._origin_T_city = inverse_se3(frame.city_T_ego)
            self._trajectory = []
            self._log_id = frame.log_id
        pose = self._origin_T_city @ frame.city_T_ego
        rec.log(ENTITIES["ego"], rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        self._trajectory.append(pose[:3, 3])
        rec.log(
            ENTITIES["trajectory"], rr.LineStrips3D([np.asarray(self._trajectory)], colors=[[255, 255, 255]])
        )
        rec.log(
            ENTITIES["points"],
            rr.Points3D(frame.xyz, colors=point_colors(frame, self.color_by), radii=rr.Radius.ui_points(1.5)),
        )
        labels = [str(n) for n in frame.class_names]
        rec.log(ENTITIES["gt_boxes"], self._boxes(frame.boxes, labels, class_colors(frame.class_names)))
        if predictions is not None:
            labels = [f"{n} {s:.2f}" for n, s in zip(predictions.names, predictions.scores)]
            colors = np.full((len(predictions.boxes), 3), (255, 64, 64), np.uint8)
            rec.log(ENTITIES["pred_boxes"], self._boxes(predictions.boxes, labels, colors))
        if stream_parts is not None:
            self._log_stream_parts(stream_parts)

    def _boxes(self, boxes: Boxes3D, labels: list[str], colors: NDArray[np.uint8]) -> Any:
        return self.rr.Boxes3D(
            centers=boxes.center.astype(np.float32),
            half_sizes=(boxes.dims / 2).astype(np.float32),
            quaternions=_quaternions_xyzw(boxes.yaw),
            labels=labels,
            colors=colors,
            radii=self.rr.Radius.ui_points(1.5),
            show_labels=False,  # shown on hover / selection: 80 labels at once hide the scene
        )

    def _log_stream_parts(self, parts: StreamParts) -> None:
        rr, rec = self.rr, self.rec
        rec.log(
            ENTITIES["residual"],
            rr.Points3D(parts.residual, colors=[[255, 160, 0]], radii=rr.Radius.ui_points(2.5)),
        )
        rec.log(
            ENTITIES["skeleton"],
            rr.Points3D(parts.skeleton, colors=[[0, 200, 255]], radii=rr.Radius.ui_points(3.0)),
        )
        colors = np.full((len(parts.seeds), 3), (0, 200, 255), np.uint8)
        rec.log(ENTITIES["seeds"], self._boxes(parts.seeds, ["seed"] * len(parts.seeds), colors))

    def close(self) -> Path | None:
        """Flush; with a file, rename it onto ``out`` and return it."""
        self.rec.flush()
        if self._tmp is None:
            return None
        self.rec.disconnect()
        assert self.out is not None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self._tmp, 0o666 & ~umask)  # mkstemp made it private; the file is an ordinary output
        os.replace(self._tmp, self.out)
        self._cleanup.detach()
        self._tmp = None
        return self.out

    def abort(self) -> None:
        """Drop a recording that failed half-way (the temporary file is removed, ``out`` untouched)."""
        if self._tmp is not None:
            self.rec.disconnect()
            self._tmp.unlink(missing_ok=True)
            self._tmp = None


# ------------------------------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class RecordingSummary:
    """What a recording holds, read back with rerun's own reader: per entity path, the instance count of
    each logged row (points, boxes, line strips; 1 per pose), in time order, and the rows' timestamps."""

    rows: dict[str, list[int]]
    timestamps_ns: dict[str, list[int]]

    def counts(self, entity: str) -> list[int]:
        return self.rows.get(entity, [])


def read_recording(path: Path | str) -> RecordingSummary:
    """Open an ``.rrd`` with ``rerun.chunk.RrdReader`` and count the rows and instances of every entity."""
    require_rerun()
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recording not found: {path}")
    per_entity: dict[str, list[tuple[int, int]]] = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        names = batch.schema.names
        column = next(
            (n for n in names if n.endswith((":positions", ":centers", ":strips", ":translation"))),
            None,
        )
        if column is None or TIMELINE not in names:
            continue
        times = batch.column(TIMELINE).cast("int64").to_pylist()
        sizes = [0 if v is None else len(v) for v in batch.column(column).to_pylist()]
        per_entity.setdefault(entity, []).extend(zip(times, sizes))
    rows = {e: [n for _, n in sorted(v)] for e, v in per_entity.items()}
    stamps = {e: [t for t, _ in sorted(v)] for e, v in per_entity.items()}
    return RecordingSummary(rows, stamps)
