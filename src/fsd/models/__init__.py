"""FSD models: typed configs, encoders, heads and the :class:`FSD` detector."""

from fsd.models.config import FSDConfig, small_config, waymo_config
from fsd.models.fsd import FSD
from fsd.models.stages import GroupPredictions, Intermediates, PointFields, Proposals

__all__ = [
    "FSD",
    "FSDConfig",
    "GroupPredictions",
    "Intermediates",
    "PointFields",
    "Proposals",
    "small_config",
    "waymo_config",
]
