"""Evaluators: Waymo AP/APH (L1/L2), Argoverse 2 AP/CDS, the paper's breakdowns, and metric reports.

Submodules: :mod:`fsd.eval.io` (validated input tables), :mod:`fsd.eval.waymo`, :mod:`fsd.eval.av2`,
:mod:`fsd.eval.breakdowns`, :mod:`fsd.eval.report`. Every rule and its source: ``docs/metrics.md``.
"""

from __future__ import annotations

from fsd.eval.av2 import Av2Metric, evaluate_av2
from fsd.eval.io import Av2Table, WaymoTable, read_av2_table, read_waymo_table
from fsd.eval.waymo import WaymoMetric, evaluate_waymo

__all__ = [
    "Av2Metric",
    "Av2Table",
    "WaymoMetric",
    "WaymoTable",
    "evaluate_av2",
    "evaluate_waymo",
    "read_av2_table",
    "read_waymo_table",
]
