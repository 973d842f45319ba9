"""Small ray-cast synthetic datasets for the CLI and engine tests (one helper, not a copy per test file)."""

from __future__ import annotations

from pathlib import Path


def write_tiny_dataset(
    root: Path,
    splits: dict[str, tuple[int, int]],
    *,
    beams: int = 16,
    azimuth_deg: float = 1.0,
    max_range_m: float = 30.0,
    vehicles: int = 10,
    pedestrians: int = 4,
    cyclists: int = 2,
) -> Path:
    """One log per split (``splits[name] = (sweeps, seed)``) of a small sensor and scene; returns ``root``."""
    from fsd.data.synthetic import SceneConfig, SensorConfig, WorldConfig, write_dataset

    world = WorldConfig(
        sensor=SensorConfig(beams=beams, azimuth_resolution_deg=azimuth_deg, max_range_m=max_range_m),
        scene=SceneConfig(num_vehicles=vehicles, num_pedestrians=pedestrians, num_cyclists=cyclists),
    )
    for split, (frames, seed) in splits.items():
        write_dataset(root, split, num_logs=1, num_frames=frames, seed=seed, config=world, progress=None)
    return root
