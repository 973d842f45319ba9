"""fsd: fully sparse LiDAR 3D object detection (FSD and FSD++), pure PyTorch on CPU and CUDA.

``det = fsd.load(checkpoint_or_export_dir)`` then ``det(points)`` -> :class:`Detections` (see ``fsd.api``).
"""

__version__ = "0.1.0"

from fsd.api import Predictor, load
from fsd.structures.batch import Detections, PointBatch
from fsd.structures.task import Task

__all__ = ["Detections", "PointBatch", "Predictor", "Task", "__version__", "load"]
