"""Argument and output-path checks shared by every command, run before any work.

Each failure is a :class:`UsageError` (a ``ValueError``): ``fsd.cli.main`` prints it as one line and exits
with status 2. An output is checked for: an allowed extension, a folder it can be written in (probed by
creating a file there), not being a folder itself, and not existing unless ``--overwrite`` was given. Stale
temporaries of killed writers in the output folder are removed (:func:`fsd.atomic.clean_stale_temps`).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Iterable
from pathlib import Path

from fsd.atomic import clean_stale_temps, temp_path

# What matplotlib writes (``fsd viz``, ``fsd detect``).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")
# A rerun recording (``fsd view --out``, ``--rrd`` of ``fsd detect`` / ``fsd stream``).
RECORDING_SUFFIXES = (".rrd",)


class UsageError(ValueError):
    """A command-line argument is unusable (the message names the option and the value)."""


def add_overwrite_flag(p: argparse.ArgumentParser, what: str = "output files") -> None:
    """The ``--overwrite`` switch of a command that writes ``what``."""
    p.add_argument("--overwrite", action="store_true", help=f"replace existing {what}")


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def writable_folder(folder: Path, what: str, shown: Path) -> None:
    """``folder`` exists (or can be created) and a file can be created in it, else :class:`UsageError`."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise UsageError(f"{what} {shown}: {base} is a file, not a folder")
    probe = temp_path(base / "probe")
    try:
        probe.touch(exist_ok=False)
    except OSError as e:
        raise UsageError(
            f"{what} {shown}: cannot write in {base} ({e.strerror or type(e).__name__})"
        ) from None
    probe.unlink()
    clean_stale_temps(base)


def output_file(
    path: str | Path,
    what: str = "--out",
    *,
    overwrite: bool,
    suffixes: Iterable[str] | None = None,
) -> Path:
    """Check an output file before any work; returns it as a Path.

    suffixes: the allowed extensions (e.g. ``(".feather", ".parquet")``), None for any.
    """
    path = Path(path)
    if str(path) in ("", "."):
        raise UsageError(f"{what}: empty path")
    if suffixes is not None:
        allowed = tuple(suffixes)
        if path.suffix.lower() not in allowed:
            raise UsageError(
                f"{what} {path}: extension {path.suffix or '(none)'!r} is not one of {', '.join(allowed)}"
            )
    if path.is_dir():
        raise UsageError(f"{what} {path}: is a folder, expected a file")
    writable_folder(path.parent, what, path)
    if path.exists() and not overwrite:
        raise UsageError(f"{what} {path}: exists; pass --overwrite to replace it")
    return path


def output_folder(
    path: str | Path, what: str = "--out", *, overwrite: bool, holds: Iterable[str] = ()
) -> Path:
    """Check an output folder before any work: creatable and writable, and (without ``overwrite``) holding
    none of the files ``holds`` names (those the command would replace)."""
    path = Path(path)
    if str(path) == "":
        raise UsageError(f"{what}: empty path")
    if path.exists() and not path.is_dir():
        raise UsageError(f"{what} {path}: is a file, expected a folder")
    writable_folder(path, what, path)
    if not overwrite:
        existing = [name for name in holds if (path / name).exists()]
        if existing:
            raise UsageError(
                f"{what} {path}: already holds {', '.join(existing)}; pass --overwrite to replace "
                f"{'it' if len(existing) == 1 else 'them'}"
            )
    return path


def input_file(path: str | Path, what: str) -> Path:
    """An existing, readable file (not a folder)."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{what} {path}: no such file")
    if path.is_dir():
        raise UsageError(f"{what} {path}: is a folder, expected a file")
    if not os.access(path, os.R_OK):
        raise UsageError(f"{what} {path}: cannot be read (permission denied)")
    return path


def input_path(path: str | Path, what: str) -> Path:
    """An existing file or folder."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{what} {path}: no such file or folder")
    return path


def distinct_outputs(*named: tuple[str, Path | None]) -> None:
    """Two options must not name the same output file (one would overwrite the other)."""
    seen: dict[Path, str] = {}
    for what, p in named:
        if p is None:
            continue
        key = p.absolute()
        if key in seen:
            raise UsageError(f"{what} {p}: the same file as {seen[key]}")
        seen[key] = what


def positive(value: float | int, what: str, *, zero: bool = False) -> None:
    """A finite number > 0 (>= 0 with ``zero``)."""
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero):
        raise UsageError(f"{what} {value}: must be {'>= 0' if zero else '> 0'}")


def in_unit_interval(value: float, what: str) -> None:
    """A number in [0, 1]."""
    if not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise UsageError(f"{what} {value}: must be in [0, 1]")
