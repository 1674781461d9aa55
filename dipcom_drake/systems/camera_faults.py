"""CameraFaults: lost and frozen camera frames between a camera and the policy system (the
``frame_drop``, ``freeze_at`` and ``freeze_duration`` faults of :class:`dipcom_drake.faults.FaultConfig`)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from dipcom_drake.faults import STREAM_CAMERA, FaultConfig


class CameraFaults(LeafSystem):
    """Drops and freezes the frames of one camera.

    ```
                           ┌──────────────┐
    rgb_image (ImageRgba8U)►│ CameraFaults ├─► rgb_image (ImageRgba8U)
                           └──────────────┘─► faulty_frames (1) frames dropped or frozen
    ```

    Frame k covers [k T + offset, (k + 1) T + offset), T = 1 / fps (the camera's rate), offset
    the reader's phase (the cell's PolicySystem reads one plant step after each action tick, when
    the camera holds its first frame: give it the same offset). Frame k is dropped when
    ``default_rng([seed, stream, k]).random() < frame_drop``, and frozen while ``freeze_at <= t <
    freeze_at + freeze_duration``; a dropped or frozen frame delivers the last delivered image
    again (the first frame is always delivered). Otherwise the input passes straight through
    (direct feedthrough: no delay). The last delivered image and the count are discrete and
    abstract state, stored by a periodic update at every frame.
    """

    def __init__(self, config: FaultConfig, fps: float, seed: int = 0, stream: int = 0,
                 offset: float = 0.0):
        super().__init__()
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self._config = config
        self._period = 1.0 / float(fps)
        self._offset = float(offset)
        if not 0.0 <= self._offset < self._period:
            raise ValueError(f"offset must be in [0, 1 / fps), got {offset}")
        self._seed = int(seed)
        self._stream = STREAM_CAMERA + int(stream)
        self.image_input = self.DeclareAbstractInputPort(
            "rgb_image", AbstractValue.Make(ImageRgba8U(1, 1)))
        self._held = self.DeclareAbstractState(AbstractValue.Make(ImageRgba8U(1, 1)))
        # [frames delivered so far (0: none yet), faulty frames]
        self._counts = self.DeclareDiscreteState(np.zeros(2))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, self._offset, self.Update)
        self.image_output = self.DeclareAbstractOutputPort(
            "rgb_image", lambda: AbstractValue.Make(ImageRgba8U(1, 1)), self.CalcImage)
        self.faulty_output = self.DeclareVectorOutputPort(
            "faulty_frames", 1, self.CalcFaulty, prerequisites_of_calc={self.xd_ticket()})

    def frame_index(self, t: float) -> int:
        return int(math.floor((t - self._offset) / self._period + 1e-9))

    def frame_is_faulty(self, t: float) -> bool:
        """Whether the frame at time t is dropped or frozen."""
        if self._config.cameras_frozen(t):
            return True
        if self._config.frame_drop <= 0:
            return False
        k = self.frame_index(t)
        return bool(np.random.default_rng([self._seed, self._stream, k]).random()
                    < self._config.frame_drop)

    def _delivered(self, context) -> tuple[ImageRgba8U, bool]:
        delivered = context.get_discrete_state(self._counts).get_value()[0]
        t = context.get_time()
        if delivered > 0 and self.frame_is_faulty(t):
            return context.get_abstract_state(self._held).get_value(), True
        return self.image_input.Eval(context), False

    def CalcImage(self, context, output):
        image, _ = self._delivered(context)
        output.set_value(image)

    def CalcFaulty(self, context, output):
        output.SetFromVector([context.get_discrete_state(self._counts).get_value()[1]])

    def Update(self, context, state):
        image, faulty = self._delivered(context)
        counts = context.get_discrete_state(self._counts).get_value()
        state.get_mutable_abstract_state(self._held).set_value(image)
        state.get_mutable_discrete_state(self._counts).set_value(
            [counts[0] + 1, counts[1] + (1 if faulty else 0)])
