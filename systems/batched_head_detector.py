"""The CNN head detector over every camera of one instant: one forward pass on a stacked batch."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, ValueProducer
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.head_detector import HeadDetectorModel, _check_score_threshold
from barrierless.systems.leaf_system import WitnessFreeLeafSystem


class BatchedHeadDetector(WitnessFreeLeafSystem):
    """Detects heads in the depth images of several cameras with one batched net call.

    The frames of all cameras are stacked into one (N, H, W) batch
    (:meth:`HeadDetectorModel.detect_batch`); frames of another size than the first are run in
    a batch of their own. The outputs depend on the images alone and are computed once per new
    set of images (a cache entry shared by all outputs).

    .. pydrake_system::
        name: BatchedHeadDetector
        input_ports:
        - depth_image_16u_0
        - ...
        output_ports:
        - detections_0
        - ...

    ``depth_image_16u_<k>``: camera k's ImageDepth16U (mm, 0 = no depth). ``detections_<k>``:
    its (K, 3) float64 [u, v, score] rows, by decreasing score.
    """

    def __init__(self, *, model: HeadDetectorModel, score_threshold: float, num_cameras: int):
        """Builds the detector.

        Args:
            model: the loaded detector.
            score_threshold: detections scoring below this are dropped, in [0, 1].
            num_cameras: how many cameras (inputs and outputs), >= 1.

        Raises:
            ValueError: a bad argument, quoting it.
        """
        super().__init__()
        if not isinstance(model, HeadDetectorModel):
            raise ValueError(f"model={model!r} must be a HeadDetectorModel")
        if not (isinstance(num_cameras, int) and num_cameras >= 1):
            raise ValueError(f"num_cameras={num_cameras!r} must be an int >= 1")
        self._model = model
        self._score_threshold = _check_score_threshold(score_threshold)
        self._ports = [
            self.DeclareAbstractInputPort(
                f"depth_image_16u_{k}", AbstractValue.Make(ImageDepth16U())
            )
            for k in range(num_cameras)
        ]
        self._cache = self.DeclareCacheEntry(
            description="detections of every camera",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make([np.zeros((0, 3))] * num_cameras),
                calc=self._CalcAll,
            ),
            prerequisites_of_calc={self.input_port_ticket(p.get_index()) for p in self._ports},
        )
        for k in range(num_cameras):
            self.DeclareAbstractOutputPort(
                f"detections_{k}",
                lambda: AbstractValue.Make(np.zeros((0, 3))),
                lambda context, output, k=k: output.set_value(self._cache.Eval(context)[k]),
                prerequisites_of_calc={self._cache.ticket()},
            )

    @property
    def score_threshold(self) -> float:
        """Detections scoring below this are dropped."""
        return self._score_threshold

    def _CalcAll(self, context: Context, value: AbstractValue) -> None:
        frames = [np.asarray(p.Eval(context).data)[:, :, 0] for p in self._ports]
        value.set_value(self._model.detect_batch(frames, self._score_threshold))
