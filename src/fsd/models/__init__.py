"""FSD models: typed configs, encoders, heads and the :class:`FSD` detector."""

from fsd.models.config import FSDConfig, small_config, waymo_config
from fsd.models.fsd import FSD, Intermediate

__all__ = ["FSD", "FSDConfig", "Intermediate", "small_config", "waymo_config"]
