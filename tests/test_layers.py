"""The layer rule as a check: the import-linter contracts of pyproject.toml hold (`make lint` runs them)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_hold() -> None:
    pytest.importorskip("importlinter", reason="import-linter not installed (pip install -e '.[dev]')")
    script = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    env_path = str(ROOT / "src")
    res = subprocess.run(
        [sys.executable, "-c", script, "--no-cache"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"},
        timeout=300,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "broken" in res.stdout and "0 broken" in res.stdout


def test_in_tree_modules_are_imported_plainly() -> None:
    # no "if present" hooks: importlib appears only where an optional third-party package is imported
    hooks = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "src" / "fsd").rglob("*.py")
        if 'importlib.import_module("fsd' in p.read_text() or "import_module(name)" in p.read_text()
    ]
    assert hooks == []
