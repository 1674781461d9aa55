"""ACT-style temporal ensembling of action chunks, as a LeafSystem at the action rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from dipcom_drake.kinematics import matrix_to_r6, r6_to_matrix
from dipcom_drake.systems.action_interpolator import ACTION_DIM_PER_ARM


@dataclass(frozen=True)
class ActionChunk:
    """A chunk of Tp actions; actions[i] is meant for action step ``start_step + i``."""

    start_step: int
    actions: np.ndarray  # (Tp, Da)
    # Wall-clock seconds the policy took to compute it (for latency reports).
    latency_s: float = 0.0


EMPTY_CHUNK = ActionChunk(start_step=-1, actions=np.zeros((0, 0)))


def orthonormalize_actions(action: np.ndarray) -> np.ndarray:
    """Re-orthonormalizes each arm's 6-D rotation in a (16 n,) action (a new array)."""
    out = np.array(action, dtype=float)
    for o in range(0, len(out), ACTION_DIM_PER_ARM):
        out[o + 3:o + 9] = matrix_to_r6(r6_to_matrix(out[o + 3:o + 9]))
    return out


def ensemble_weights(n: int, k: float) -> np.ndarray:
    """ACT's weights for n predictions of one step, index 0 = the OLDEST: exp(-k i), normalized."""
    w = np.exp(-k * np.arange(n))
    return w / w.sum()


def ensemble_step(chunks, step: int, k: float):
    """The ensembled action for `step` from chunks (oldest first), or None if none covers it."""
    predictions = [c.actions[step - c.start_step] for c in chunks
                   if 0 <= step - c.start_step < len(c.actions)]
    if not predictions:
        return None
    w = ensemble_weights(len(predictions), k)
    return orthonormalize_actions(np.tensordot(w, np.stack(predictions), axes=1))


class TemporalEnsemble(LeafSystem):
    """Blends every stored chunk's prediction for the current action step.

    ```
                       ┌──────────────────┐
    chunk (ActionChunk)►│ TemporalEnsemble ├─► action (16 n)
                       └──────────────────┘─► num_predictions (1)
    ```

    Every action period (step n = t / period) it takes the newest chunk from its input if it has
    not seen it, keeps all chunks that still cover step n or later (in its abstract state), and
    outputs sum_i w_i a_i[n] with ACT's weights w_i = exp(-k i), i = 0 the OLDEST prediction,
    normalized (k = 0.01 default); rotations are blended in 6-D and re-orthonormalized.

    Both of the paper's modes are this one rule: per-step (a chunk every step, Ta = 1) and
    chunk-wise (a chunk every Ta steps; the remaining horizon of older chunks is blended with
    the new one). A late chunk is no special case: the older chunks keep covering the steps
    until it arrives; if no chunk covers step n the last action is held.

    A chunk computed at step n (from the observation at n) is read by this system's update at
    step n + 1 (events at one time see each other's previous state), so its first action used
    is actions[1].
    """

    def __init__(self, action_dim: int, action_period: float, initial_action, k: float = 0.01,
                 max_chunks: int = 256):
        super().__init__()
        self._period = float(action_period)
        self._k = float(k)
        self._max_chunks = int(max_chunks)
        self.chunk_input = self.DeclareAbstractInputPort("chunk", AbstractValue.Make(EMPTY_CHUNK))
        self._chunks_index = self.DeclareAbstractState(AbstractValue.Make(()))
        self._action_index = self.DeclareDiscreteState(np.asarray(initial_action, dtype=float))
        self._count_index = self.DeclareDiscreteState(np.zeros(1))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self.Update)
        self.action_output = self.DeclareStateOutputPort("action", self._action_index)
        self.count_output = self.DeclareStateOutputPort("num_predictions", self._count_index)
        assert len(initial_action) == action_dim

    def Update(self, context, state):
        step = int(round(context.get_time() / self._period))
        chunks = list(context.get_abstract_state(self._chunks_index).get_value())
        new = self.chunk_input.Eval(context) if self.chunk_input.HasValue(context) else EMPTY_CHUNK
        if new.start_step >= 0 and (not chunks or new.start_step > chunks[-1].start_step):
            if not np.all(np.isfinite(new.actions)):
                new = None  # a broken chunk is dropped; the older ones keep covering
            if new is not None:
                chunks.append(new)
        chunks = [c for c in chunks if c.start_step + len(c.actions) > step]
        chunks = chunks[-self._max_chunks:]
        action = ensemble_step(chunks, step, self._k)
        n = sum(1 for c in chunks if 0 <= step - c.start_step < len(c.actions))
        state.get_mutable_abstract_state(self._chunks_index).set_value(tuple(chunks))
        if action is not None:
            state.get_mutable_discrete_state(self._action_index).set_value(action)
        state.get_mutable_discrete_state(self._count_index).set_value([float(n)])
