"""Headless visualization: bird's-eye-view images of sweeps, boxes and per-point labels."""

from fsd.viz.bev import draw_bev

__all__ = ["draw_bev"]
