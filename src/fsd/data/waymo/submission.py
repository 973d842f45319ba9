"""Waymo detection predictions as a serialized ``waymo.open_dataset.Objects`` protobuf (metrics_pb2), by hand.

The official package (TensorFlow pins) is not a dependency, so the few fields a detection submission needs are
encoded with the protobuf wire format directly:

    Objects { repeated Object objects = 1; }
    Object  { Label object = 1; float score = 2; bool overlap_with_nlz = 3; string context_name = 4;
              int64 frame_timestamp_micros = 5; }
    Label   { Box box = 1; Type type = 3; string id = 4; }
    Box     { double center_x = 1, center_y = 2, center_z = 3, width = 4, length = 5, height = 6,
              heading = 7; }

``tests/test_waymo_reader.py`` parses the output with the official ``metrics_pb2`` where that environment
exists.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fsd.atomic import write_bytes
from fsd.data.waymo.schema import TYPE_NAMES, TYPE_OF_CLASS

REQUIRED = (
    "context_name",
    "timestamp_micros",
    "x",
    "y",
    "z",
    "length",
    "width",
    "height",
    "heading",
    "type",
    "score",
)
_BOX = struct.Struct("<BdBdBdBdBdBdBd")
_SCORE = struct.Struct("<Bf")


def _varint(n: int) -> bytes:
    if n < 0:
        n += 1 << 64  # two's complement, as protobuf encodes negative int64
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _len_field(tag: int, payload: bytes) -> bytes:
    return bytes([tag]) + _varint(len(payload)) + payload


def _columns(records: Mapping[str, Any] | Any) -> dict[str, NDArray[Any]]:
    if hasattr(records, "column_names") and hasattr(records, "column"):  # a pyarrow Table
        records = {name: records.column(name).to_numpy(zero_copy_only=False) for name in records.column_names}
    cols = {k: np.asarray(v) for k, v in dict(records).items()}
    if "timestamp_micros" not in cols and "frame_timestamp_micros" in cols:
        cols["timestamp_micros"] = cols["frame_timestamp_micros"]
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise KeyError(f"Waymo submission records lack columns {missing} (need {list(REQUIRED)})")
    n = len(cols["score"])
    for c in REQUIRED:
        if len(cols[c]) != n:
            raise ValueError(f"Waymo submission column {c!r} has {len(cols[c])} rows, 'score' has {n}")
    return cols


def _types(values: NDArray[Any]) -> NDArray[np.int64]:
    if values.dtype.kind in "iu":
        t = values.astype(np.int64)
    else:
        try:
            t = np.array(
                [int(v) if isinstance(v, int | np.integer) else TYPE_OF_CLASS[str(v)] for v in values],
                dtype=np.int64,
            )
        except KeyError as e:
            raise ValueError(
                f"Waymo submission: unknown type {e.args[0]!r}; use {sorted(TYPE_OF_CLASS)}"
            ) from None
    bad = t[~np.isin(t, list(TYPE_NAMES))]
    if bad.size:
        raise ValueError(f"Waymo submission: type {bad[0]} is not a Waymo BoxType (0..4)")
    return t


def encode_objects(records: Mapping[str, Any] | Any) -> bytes:
    """Serialized ``Objects`` for detection records (columns of :data:`REQUIRED`, one row per box; optional
    ``overlap_with_nlz`` bool and ``id`` str). Boxes are in the vehicle frame (m, rad), type a BoxType int or
    a
    class name (Vehicle / TYPE_VEHICLE ...)."""
    cols = _columns(records)
    n = len(cols["score"])
    fields = (
        np.stack(
            [
                np.asarray(cols[c], dtype=np.float64)
                for c in ("x", "y", "z", "width", "length", "height", "heading", "score")
            ],
            axis=1,
        )
        if n
        else np.zeros((0, 8))
    )
    bad = np.argwhere(~np.isfinite(fields))
    if bad.size:
        name = ("x", "y", "z", "width", "length", "height", "heading", "score")[bad[0, 1]]
        raise ValueError(f"Waymo submission: row {bad[0, 0]} has a non-finite {name!r}")
    types = _types(cols["type"]) if n else np.zeros(0, dtype=np.int64)
    ctx = [str(c).encode() for c in cols["context_name"]]
    ts = np.asarray(cols["timestamp_micros"], dtype=np.int64).tolist()
    nlz = cols.get("overlap_with_nlz")
    ids = cols.get("id")
    out = bytearray()
    for i in range(n):
        x, y, z, w, ln, h, hd, score = fields[i].tolist()
        box = _BOX.pack(0x09, x, 0x11, y, 0x19, z, 0x21, w, 0x29, ln, 0x31, h, 0x39, hd)
        label = _len_field(0x0A, box) + b"\x18" + _varint(int(types[i]))
        if ids is not None:
            label += _len_field(0x22, str(ids[i]).encode())
        obj = _len_field(0x0A, label) + _SCORE.pack(0x15, score)
        if nlz is not None:
            obj += b"\x18" + (b"\x01" if bool(nlz[i]) else b"\x00")
        obj += _len_field(0x22, ctx[i]) + b"\x28" + _varint(ts[i])
        out += _len_field(0x0A, obj)
    return bytes(out)


def write_waymo_submission(path: str | Path, records: Mapping[str, Any] | Any) -> Path:
    """Write detection records (see :func:`encode_objects`) as a binary ``metrics_pb2.Objects`` file."""
    p = Path(path)
    write_bytes(p, encode_objects(records))
    return p


# --- decoding (for checks and inspection; handles the fields above and skips others) -----------------------
def _read_varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        if i >= len(buf):
            raise ValueError("truncated varint in Objects protobuf")
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return result, i


def _fields(buf: bytes) -> list[tuple[int, int, Any]]:
    out: list[tuple[int, int, Any]] = []
    i = 0
    while i < len(buf):
        key, i = _read_varint(buf, i)
        num, wt = key >> 3, key & 7
        v: Any
        if wt == 0:
            v, i = _read_varint(buf, i)
        elif wt == 1:
            v, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wt == 5:
            v, i = struct.unpack_from("<f", buf, i)[0], i + 4
        elif wt == 2:
            ln, i = _read_varint(buf, i)
            v, i = buf[i : i + ln], i + ln
        else:
            raise ValueError(f"unsupported protobuf wire type {wt} for field {num}")
        out.append((num, wt, v))
    return out


def decode_objects(data: bytes) -> dict[str, NDArray[Any]]:
    """Columns (as in :data:`REQUIRED`, plus overlap_with_nlz and id) of a serialized ``Objects``."""
    rows: dict[str, list[Any]] = {c: [] for c in (*REQUIRED, "overlap_with_nlz", "id")}
    box_names = {1: "x", 2: "y", 3: "z", 4: "width", 5: "length", 6: "height", 7: "heading"}
    for num, _, obj in _fields(data):
        if num != 1:
            continue
        row: dict[str, Any] = {
            "overlap_with_nlz": False,
            "id": "",
            "score": 0.0,
            "type": 0,
            "context_name": "",
            "timestamp_micros": 0,
            **{v: 0.0 for v in box_names.values()},
        }
        for f, _, v in _fields(obj):
            if f == 1:
                for lf, _, lv in _fields(v):
                    if lf == 1:
                        for bf, _, bv in _fields(lv):
                            if bf in box_names:
                                row[box_names[bf]] = bv
                    elif lf == 3:
                        row["type"] = lv
                    elif lf == 4:
                        row["id"] = lv.decode()
            elif f == 2:
                row["score"] = v
            elif f == 3:
                row["overlap_with_nlz"] = bool(v)
            elif f == 4:
                row["context_name"] = v.decode()
            elif f == 5:
                row["timestamp_micros"] = v - (1 << 64) if v >= 1 << 63 else v
        for k in rows:
            rows[k].append(row[k])
    return {k: np.asarray(v) for k, v in rows.items()}
