"""The ``temporal`` section of a run config: the input a model sees (one sweep, FSD++, N-frame concat)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from fsd.temporal.stream import StreamConfig


@dataclass(frozen=True)
class TemporalConfig:
    """input:               "single" (FSD), "fsdpp" (super sparse input, paper Sec. 4) or "concat" (FSD_Nf:
                            the last ``concat_frames`` sweeps concatenated with a time channel).
    stream:                 FSD++ settings shared by training samples and the online stream.
    offline_predictions:    AV2-format predictions of a trained FSD on the training split (``fsd predict``);
                            FSD++ training samples crop their skeleton points with them.
    seed_checkpoint:        the single-frame FSD that seeds the online stream (``fsd stream``).
    """

    input: Literal["single", "fsdpp", "concat"] = "single"
    stream: StreamConfig = field(default_factory=StreamConfig)
    offline_predictions: str = ""
    seed_checkpoint: str = ""
    concat_frames: int = 6
