"""fsd: fully sparse LiDAR 3D object detection (FSD and FSD++), pure PyTorch on CPU and CUDA."""

__version__ = "0.1.0"
