"""What every detector offers its callers: ``predict`` on a :class:`PointBatch`, one Detections per sample.

FSD and the dense baselines (``fsd.models.dense``) satisfy it; so does the ONNX runtime detector of an
exported model (``fsd.export.runtime``). The stream, the evaluation loop and :func:`fsd.load` take any
of them.
"""

from __future__ import annotations

from typing import Protocol

from fsd.structures.batch import Detections, PointBatch


class Detector(Protocol):
    """``predict(batch)`` -> one :class:`Detections` per sample of ``batch``, on the batch's device.

    The batch must already be on the detector's device (see :func:`model_device`); predict does not move it.
    """

    def predict(self, batch: PointBatch) -> list[Detections]: ...
