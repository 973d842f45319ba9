"""The built-in synthetic LiDAR world: a spinning multi-beam sensor ray-cast against a procedurally built
street.

``simulate_log(config, seed, num_frames)`` yields :class:`fsd.structures.Frame` sweeps; ``write_dataset``
stores logs (through
:mod:`fsd.data.av2_writer`) in the Argoverse 2 sensor-dataset layout. See docs/synthetic.md.
"""

from fsd.data.synthetic.config import SceneConfig, SensorConfig, WorldConfig
from fsd.data.synthetic.dataset import vector_map, write_dataset, write_synthetic_log
from fsd.data.synthetic.geometry import count_points_in_boxes, points_in_box_mask
from fsd.data.synthetic.scene import Scene, build_scene
from fsd.data.synthetic.simulate import (
    Sweep,
    SyntheticLog,
    make_log,
    simulate_log,
    simulate_sweep,
    simulate_sweeps,
)

__all__ = [
    "SceneConfig",
    "Scene",
    "SensorConfig",
    "Sweep",
    "SyntheticLog",
    "WorldConfig",
    "build_scene",
    "count_points_in_boxes",
    "make_log",
    "points_in_box_mask",
    "simulate_log",
    "simulate_sweep",
    "simulate_sweeps",
    "vector_map",
    "write_dataset",
    "write_synthetic_log",
]
