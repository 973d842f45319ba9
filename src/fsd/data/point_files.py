"""Single LiDAR sweeps in the formats people have, through one function: :func:`read_points`.

Formats (chosen by suffix), every one read as (N, C) float32 with named columns:

- ``.bin``      KITTI velodyne: float32 x, y, z, intensity per point (size a multiple of 16 bytes).
- ``.npy``      an (N, 3) or (N, >= 4) float array: x, y, z[, intensity, then unnamed ``col4``, ``col5`` ...].
- ``.pcd``      Point Cloud Library files, ``DATA ascii`` or ``binary``, the columns its ``FIELDS`` header
                names (``binary_compressed`` is refused with its name).
- ``.ply``      ``ascii`` / ``binary_little_endian`` / ``binary_big_endian`` with a ``vertex`` element whose
                scalar properties are the columns.
- ``.feather`` / ``.parquet``  a point table with numeric columns (an AV2 sweep is one).

Intensity is named ``intensity`` whatever the file calls it (``i``, ``reflectance``, ``remission``), and kept
in the file's own scale (KITTI 0..1, AV2 0..255): a model must be given what it was trained on. Every bad
input is a ValueError naming the file, the line or field, and the value.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

POINT_SUFFIXES: tuple[str, ...] = (".bin", ".npy", ".pcd", ".ply", ".feather", ".parquet")
INTENSITY_ALIASES: tuple[str, ...] = ("intensity", "i", "reflectance", "remission")
_BIN_FIELDS: tuple[str, ...] = ("x", "y", "z", "intensity")


def _canonical(name: str) -> str:
    return "intensity" if name.lower() in INTENSITY_ALIASES else name


def read_points(
    path: Path | str, channels: tuple[str, ...] | None = None
) -> tuple[NDArray[np.float32], tuple[str, ...]]:
    """One sweep file -> ((N, len(channels)) float32 points, channel names starting with x, y, z).

    ``channels``: the columns wanted, in order (e.g. a model's ``point_channels``); None keeps all the file
    has. Rows with a non-finite value in a kept column are dropped and counted in the log. ValueError names
    the file and the field when a wanted column is absent.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"point file not found: {path}")
    suffix = path.suffix.lower()
    readers = {
        ".bin": _read_bin,
        ".npy": _read_npy,
        ".pcd": _read_pcd,
        ".ply": _read_ply,
        ".feather": _read_table,
        ".parquet": _read_table,
    }
    if suffix not in readers:
        raise ValueError(f"{path}: unknown point file type {suffix!r} (known: {', '.join(POINT_SUFFIXES)})")
    columns, names = readers[suffix](path)
    names = tuple(_canonical(n) for n in names)
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise ValueError(f"{path}: no field {axis!r} (fields: {', '.join(names)})")
    wanted = (
        ("x", "y", "z", *(n for n in names if n not in ("x", "y", "z"))) if channels is None else channels
    )
    if tuple(wanted[:3]) != ("x", "y", "z"):
        raise ValueError(f"channels must start with x, y, z, got {wanted}")
    for name in wanted:
        if name not in names:
            raise ValueError(f"{path}: no field {name!r} (fields: {', '.join(names)})")
    index = {n: i for i, n in enumerate(names)}
    points = np.stack([columns[index[n]] for n in wanted], axis=1).astype(np.float32).reshape(-1, len(wanted))
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        logger.warning("%s: dropped %d of %d non-finite points", path, int((~finite).sum()), len(points))
        points = points[finite]
    return np.ascontiguousarray(points), tuple(wanted)


# ----------------------------------------------------------------------------------------------- per format
Columns = tuple[list[NDArray[np.floating]], tuple[str, ...]]


def _read_bin(path: Path) -> Columns:
    size = path.stat().st_size
    if size % 16:
        raise ValueError(
            f"{path}: size {size} bytes is not a multiple of 16 (float32 x, y, z, intensity per point)"
        )
    raw = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return [raw[:, i] for i in range(4)], _BIN_FIELDS


def _read_npy(path: Path) -> Columns:
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as e:
        raise ValueError(f"{path}: not a readable .npy array: {e}") from None
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(
            f"{path}: array shape {arr.shape}, expected (N, 3) or (N, >= 4) x, y, z[, intensity]"
        )
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: array dtype {arr.dtype} is not numeric")
    names = ("x", "y", "z", "intensity", *(f"col{i}" for i in range(4, arr.shape[1])))[: arr.shape[1]]
    return [arr[:, i] for i in range(arr.shape[1])], names


def _read_table(path: Path) -> Columns:
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
        else:
            import pyarrow.feather as feather

            table = feather.read_table(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise ValueError(f"{path}: not a readable {path.suffix} table: {e}") from None
    names: list[str] = []
    cols: list[NDArray[np.floating]] = []
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
            names.append(name)
            cols.append(np.asarray(col.cast(pa.float64()).to_numpy(zero_copy_only=False)))
    return cols, tuple(names)


# ---------------------------------------------------------------------------------------------------- .pcd
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}  # fmt: skip
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _read_pcd(path: Path) -> Columns:
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    offset = 0
    lineno = 0
    while "DATA" not in header:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise ValueError(f"{path}: header ends before its DATA line")
        lineno += 1
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key.upper() not in _PCD_KEYS:
            raise ValueError(f"{path}:{lineno}: unknown header field {key!r}")
        if not values:
            raise ValueError(f"{path}:{lineno}: header field {key!r} has no value")
        header[key.upper()] = values
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "POINTS"):
        if key not in header:
            raise ValueError(f"{path}: header has no {key} line")
    fields = tuple(header["FIELDS"])
    counts = [_header_int(path, "COUNT", c) for c in header.get("COUNT", ["1"] * len(fields))]
    for key, entries in (("SIZE", header["SIZE"]), ("TYPE", header["TYPE"]), ("COUNT", counts)):
        if len(entries) != len(fields):
            raise ValueError(f"{path}: header {key} has {len(entries)} entries but FIELDS has {len(fields)}")
    dtypes = []
    for name, t, s in zip(fields, header["TYPE"], header["SIZE"]):
        code = _PCD_TYPES.get((t.upper(), _header_int(path, "SIZE", s)))
        if code is None:
            raise ValueError(f"{path}: field {name!r} has TYPE {t} SIZE {s}, not a known PCD type")
        dtypes.append(code)
    n = _header_int(path, "POINTS", header["POINTS"][0])
    width = _header_int(path, "WIDTH", header["WIDTH"][0])
    height = _header_int(path, "HEIGHT", header["HEIGHT"][0])
    if width * height != n:
        raise ValueError(f"{path}: header POINTS {n} != WIDTH {width} x HEIGHT {height}")
    data = header["DATA"][0].lower()
    # A field with COUNT k becomes k columns (name, name_1, ...); only count-1 fields are usually points.
    names = [f if k == 1 else (f if j == 0 else f"{f}_{j}") for f, k in zip(fields, counts) for j in range(k)]
    col_types = [d for d, k in zip(dtypes, counts) for _ in range(k)]
    if data == "ascii":
        text = raw[offset:].decode("ascii", errors="replace").splitlines()
        lines = [(lineno + 1 + k, ln) for k, ln in enumerate(text) if ln.strip()]
        if len(lines) != n:
            raise ValueError(f"{path}: header POINTS {n} but the data has {len(lines)} lines")
        rows = []
        for at, ln in lines:
            values = ln.split()
            if len(values) != len(names):
                raise ValueError(
                    f"{path}:{at}: {len(values)} values, the header's FIELDS/COUNT give {len(names)}"
                )
            try:
                rows.append([float(v) for v in values])
            except ValueError:
                bad = next(i for i, v in enumerate(values) if not _is_float(v))
                raise ValueError(
                    f"{path}:{at}: field {names[bad]!r} is not a number: {values[bad]!r}"
                ) from None
        table = np.asarray(rows, dtype=np.float64).reshape(n, len(names))
        return [table[:, i] for i in range(len(names))], tuple(names)
    if data == "binary":
        dtype = np.dtype([(f"c{i}", "<" + t) for i, t in enumerate(col_types)])
        body = len(raw) - offset
        if body < n * dtype.itemsize:
            raise ValueError(
                f"{path}: header says {n} points of {dtype.itemsize} bytes ({n * dtype.itemsize}) but the "
                f"data has {body} bytes"
            )
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=offset)
        return [rec[f"c{i}"].astype(np.float64) for i in range(len(names))], tuple(names)
    raise ValueError(f"{path}: DATA {data!r} is not supported (ascii or binary; re-save binary_compressed)")


def _header_int(path: Path, key: str, text: str) -> int:
    if not text.isdigit():
        raise ValueError(f"{path}: header {key} is not a non-negative integer: {text!r}")
    return int(text)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ---------------------------------------------------------------------------------------------------- .ply
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}  # fmt: skip


def _read_ply(path: Path) -> Columns:
    raw = path.read_bytes()
    if not raw.startswith(b"ply"):
        raise ValueError(f"{path}: not a PLY file (no 'ply' magic line)")
    end = raw.find(b"end_header")
    if end < 0:
        raise ValueError(f"{path}: header has no end_header line")
    body_start = raw.find(b"\n", end) + 1
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for lineno, line in enumerate(lines, 1):
        parts = line.split()
        if not parts or parts[0] in ("ply", "comment", "obj_info"):
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], _header_int(path, f"element {parts[1]}", parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise ValueError(f"{path}:{lineno}: property before any element")
            if parts[1] == "list":
                if elements[-1][0] == "vertex":
                    raise ValueError(f"{path}:{lineno}: vertex property {parts[-1]!r} is a list")
                elements[-1][2].append((parts[-1], "list"))
                continue
            if parts[1] not in _PLY_TYPES:
                raise ValueError(f"{path}:{lineno}: property {parts[2]!r} has unknown type {parts[1]!r}")
            elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    if not elements or elements[0][0] != "vertex":
        raise ValueError(f"{path}: the first element must be 'vertex' (elements: {[e[0] for e in elements]})")
    _, n, props = elements[0]
    names = tuple(p[0] for p in props)
    if fmt == "ascii":
        text = raw[body_start:].decode("ascii", errors="replace").splitlines()
        rows = [ln.split() for ln in text[:n]]
        if len(rows) < n:
            raise ValueError(f"{path}: header says {n} vertices but the data has {len(rows)} lines")
        for k, r in enumerate(rows):
            if len(r) != len(names):
                raise ValueError(
                    f"{path}:{len(lines) + 2 + k}: {len(r)} values, the vertex element has {len(names)}"
                )
        table = np.asarray(rows, dtype=np.float64).reshape(n, len(names))
        return [table[:, i] for i in range(len(names))], names
    if fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, order + t) for name, t in props])
        body = len(raw) - body_start
        if body < n * dtype.itemsize:
            raise ValueError(
                f"{path}: header says {n} vertices of {dtype.itemsize} bytes but the data has {body} bytes"
            )
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=body_start)
        return [rec[name].astype(np.float64) for name in names], names
    raise ValueError(f"{path}: format {fmt!r} is not a PLY format")
