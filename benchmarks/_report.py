"""Write a benchmark's markdown table into its own section of docs/benchmarks.md (other sections are kept)."""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
from pathlib import Path

from fsd import atomic

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEADER = "# Benchmarks\n\nEach section is written by the script named in it (`make bench` runs them all).\n"


def machine_description() -> str:
    """One line: CPU model, core count, torch version, and the GPU name when one is used."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    # A shared machine: the load average says how noisy the figures may be (ratios are measured side by side).
    load = os.getloadavg()[0]
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}{gpu}, load average {load:.1f} at start"


def write_section(name: str, markdown: str, command: str | None = None) -> None:
    """Replace (or append) the section ``name`` of docs/benchmarks.md with ``markdown``."""
    script = f"benchmarks/{Path(sys.argv[0]).name}" if sys.argv and sys.argv[0] else name
    command = command or " ".join(["python", script, *sys.argv[1:]])
    try:
        git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        commit = git.stdout.strip()
    except OSError:
        commit = "?"
    body = (
        f"<!-- BEGIN {name} -->\n## {name}\n\nMachine: {machine_description()}. Commit {commit}. "
        f"Command: `{command}`.\n\n{markdown.strip()}\n<!-- END {name} -->\n"
    )
    text = DOC.read_text() if DOC.exists() else HEADER
    pattern = re.compile(rf"<!-- BEGIN {re.escape(name)} -->.*?<!-- END {re.escape(name)} -->\n", re.S)
    text = pattern.sub(lambda _: body, text) if pattern.search(text) else text.rstrip("\n") + "\n\n" + body
    DOC.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(DOC, text)


def markdown_table(headers: list[str], rows: list[list[object]]) -> str:
    def fmt(v: object) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)
