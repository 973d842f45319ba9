"""Metric tables as markdown or aligned plain text (what ``fsd metrics`` prints and ``fsd eval`` writes)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal, cast

from fsd.eval.av2 import Av2Metric
from fsd.eval.waymo import RANGE_NAMES, WaymoMetric
from fsd.structures.classes import WAYMO_TYPES

Format = Literal["markdown", "text"]


def render_table(headers: Sequence[str], rows: Sequence[Sequence[object]], fmt: Format = "text") -> str:
    """A table of strings / numbers (floats with 4 decimals); ``markdown`` (GitHub) or aligned ``text``."""

    def cell(v: object) -> str:
        return f"{v:.4f}" if isinstance(v, float) else str(v)

    body = [[cell(v) for v in r] for r in rows]
    if fmt == "markdown":
        lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(headers)]
    sep = "  "
    lines = [sep.join(h.ljust(w) for h, w in zip(headers, widths)), sep.join("-" * w for w in widths)]
    lines += [
        sep.join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in body
    ]
    return "\n".join(lines)


def waymo_report(metrics: Mapping[str, WaymoMetric], fmt: Format = "text") -> str:
    """OBJECT_TYPE table (AP / APH at L1 and L2), the mean over vehicle, pedestrian, cyclist; RANGE table."""
    headers = ["type", "AP L1", "APH L1", "AP L2", "APH L2"]
    rows: list[list[object]] = []
    for name in WAYMO_TYPES.values():
        key = f"OBJECT_TYPE_TYPE_{name}"
        if f"{key}_LEVEL_1" in metrics:
            m1, m2 = metrics[f"{key}_LEVEL_1"], metrics[f"{key}_LEVEL_2"]
            rows.append([name, m1.ap, m1.aph, m2.ap, m2.aph])
    # The leaderboard's mean is over vehicle, pedestrian and cyclist (signs are not ranked).
    ranked = [r for r in rows if r[0] in ("VEHICLE", "PEDESTRIAN", "CYCLIST")]
    if ranked:
        means = [sum(cast(float, r[i]) for r in ranked) / len(ranked) for i in range(1, 5)]
        rows.append(["MEAN (V, P, C)", *means])
    out = [render_table(headers, rows, fmt)]
    range_rows: list[list[object]] = []
    for name in WAYMO_TYPES.values():
        for r in RANGE_NAMES:
            key = f"RANGE_TYPE_{name}_{r}"
            if f"{key}_LEVEL_1" in metrics:
                m1, m2 = metrics[f"{key}_LEVEL_1"], metrics[f"{key}_LEVEL_2"]
                range_rows.append([f"{name} {r}", m1.ap, m1.aph, m2.ap, m2.aph])
    if range_rows:
        out.append(render_table(["type range (m)", *headers[1:]], range_rows, fmt))
    return "\n\n".join(out)


def av2_report(metrics: Mapping[str, Av2Metric], fmt: Format = "text", only_present: bool = True) -> str:
    """One row per category (those with any TP or AP > 0 when ``only_present``) and ``AVERAGE_METRICS``."""
    headers = ["category", "AP", "ATE", "ASE", "AOE", "CDS"]
    rows: list[list[object]] = []
    for name, m in metrics.items():
        if name == "AVERAGE_METRICS":
            continue
        absent = m.ap == 0.0 and m.cds == 0.0 and m.ase == 1.0
        if only_present and absent:
            continue
        rows.append([name, m.ap, m.ate, m.ase, m.aoe, m.cds])
    if "AVERAGE_METRICS" in metrics:
        a = metrics["AVERAGE_METRICS"]
        rows.append(["AVERAGE_METRICS", a.ap, a.ate, a.ase, a.aoe, a.cds])
    return render_table(headers, rows, fmt)


def breakdown_report(values: Mapping[str, Mapping[str, float]], fmt: Format = "text") -> str:
    """A {row: {column: value}} mapping (e.g. AV2 AP by range bin: bin -> category -> AP) as one table."""
    columns: list[str] = []
    for row in values.values():
        columns += [c for c in row if c not in columns]
    rows = [[name, *(row.get(c, "-") for c in columns)] for name, row in values.items()]
    return render_table(["", *columns], rows, fmt)
