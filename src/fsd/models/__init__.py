"""FSD models: configs, encoders, heads and the :class:`FSD` detector."""

from fsd.models.config import FSDConfig, small_config, waymo_config

__all__ = ["FSD", "FSDConfig", "small_config", "waymo_config"]


def __getattr__(name: str) -> object:
    # FSD is imported lazily so that configs load without the ops (and their optional backends).
    if name == "FSD":
        from fsd.models.fsd import FSD

        return FSD
    raise AttributeError(name)
