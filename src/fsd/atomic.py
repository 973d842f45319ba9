"""Atomic files and folders: every file fsd writes appears whole or not at all.

A writer writes to a temporary name next to the final one (``.{name}.{pid}.{token}.tmp``, same folder so the
rename stays on one filesystem), flushes it to disk and renames it over the final name (``os.replace``). A
process killed mid-write leaves only its temporary; :func:`clean_stale_temps` removes those whose process is
gone (each command calls it, through :mod:`fsd.cli.checks`, on the folders it writes into before any work).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

# .{name}.{pid}.{8 hex}.tmp; the pid says whether the writer may still be running.
_TEMP = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{8}\.tmp$")


def temp_path(path: str | Path) -> Path:
    """A fresh temporary name in ``path``'s folder for this process."""
    path = Path(path)
    return path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path; when the block succeeds it is synced and renamed onto ``path`` (replacing
    what is there), when it raises it is removed and ``path`` is untouched. The folder is created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{path}: the writer produced no file")
        _fsync(tmp)
        os.replace(tmp, path)
    finally:
        _remove(tmp)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary folder; when the block succeeds it replaces ``path`` (a folder already there is moved
    aside, the new one renamed in, the old one deleted), when it raises it is removed and ``path`` is kept."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    tmp.mkdir()
    old = temp_path(path)
    try:
        yield tmp
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
    finally:
        _remove(tmp)
        _remove(old)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def clean_stale_temps(folder: str | Path) -> list[Path]:
    """Remove the temporaries in ``folder`` (not below it) of writers that no longer run; returns them."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for entry in folder.iterdir():
        m = _TEMP.match(entry.name)
        if m is not None and not _alive(int(m.group(1))):
            _remove(entry)
            removed.append(entry)
    return removed
