"""Headless visualization: bird's-eye-view images of sweeps, boxes and per-point labels (:mod:`fsd.viz.bev`),
and rerun recordings of logs and FSD++ runs (:mod:`fsd.viz.recording`, needs the optional viewer extra)."""

from fsd.viz.bev import draw_bev

__all__ = ["draw_bev"]
