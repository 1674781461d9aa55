"""ChunkJitter: a random extra delay of each action chunk between the policy system and the
temporal ensemble (the ``jitter`` fault of :class:`dipcom_drake.faults.FaultConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from dipcom_drake.faults import STREAM_JITTER
from dipcom_drake.systems.temporal_ensemble import EMPTY_CHUNK, ActionChunk


@dataclass(frozen=True)
class _Pending:
    """Chunks that arrived and wait for their release step, and what was released last."""

    waiting: tuple = ()  # (release_step, ActionChunk)
    released: ActionChunk = EMPTY_CHUNK
    last_seen_start: int = -1


class ChunkJitter(LeafSystem):
    """Holds each arriving chunk back by a random number of action steps.

    ```
                  ┌─────────────┐
    chunk_in     ─►│ ChunkJitter ├─► chunk (ActionChunk)
    (ActionChunk)  └─────────────┘
    ```

    A chunk (new when its start step is larger than any seen) arriving at action step n is
    released at step n + ceil(u jitter / T), u = ``default_rng([seed, 2, start_step]).random()``,
    T the action period; the output is the released chunk with the newest start step (so a
    chunk overtaken by a newer one is never shown). With zero extra delay the chunk passes
    straight through in the same step (direct feedthrough): ``jitter = 0`` changes nothing.
    The waiting chunks live in abstract state, stored by a periodic update every T.
    """

    def __init__(self, jitter: float, action_period: float, seed: int = 0):
        super().__init__()
        if not (jitter >= 0 and math.isfinite(jitter)):
            raise ValueError(f"jitter must be finite and >= 0, got {jitter}")
        self._jitter = float(jitter)
        self._period = float(action_period)
        self._seed = int(seed)
        self.chunk_input = self.DeclareAbstractInputPort("chunk_in",
                                                         AbstractValue.Make(EMPTY_CHUNK))
        self._pending = self.DeclareAbstractState(AbstractValue.Make(_Pending()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self.Update)
        self.chunk_output = self.DeclareAbstractOutputPort(
            "chunk", lambda: AbstractValue.Make(EMPTY_CHUNK), self.CalcChunk)

    def extra_steps(self, start_step: int) -> int:
        """The extra delay [action steps] of the chunk that starts at `start_step`."""
        if self._jitter <= 0:
            return 0
        u = np.random.default_rng([self._seed, STREAM_JITTER, int(start_step)]).random()
        return int(math.ceil(u * self._jitter / self._period - 1e-9))

    def _advance(self, context) -> _Pending:
        step = int(round(context.get_time() / self._period))
        pending: _Pending = context.get_abstract_state(self._pending).get_value()
        waiting = list(pending.waiting)
        last_seen = pending.last_seen_start
        new = self.chunk_input.Eval(context) if self.chunk_input.HasValue(context) else EMPTY_CHUNK
        if new.start_step > last_seen:
            waiting.append((step + self.extra_steps(new.start_step), new))
            last_seen = new.start_step
        released = pending.released
        for release, chunk in waiting:
            if release <= step and chunk.start_step > released.start_step:
                released = chunk
        waiting = [(r, c) for r, c in waiting if r > step and c.start_step > released.start_step]
        return _Pending(waiting=tuple(waiting), released=released, last_seen_start=last_seen)

    def CalcChunk(self, context, output):
        output.set_value(self._advance(context).released)

    def Update(self, context, state):
        state.get_mutable_abstract_state(self._pending).set_value(self._advance(context))
