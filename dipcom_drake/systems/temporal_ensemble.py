"""ACT-style temporal ensembling of action chunks, as a LeafSystem at the action rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from dipcom_drake.layout import ROT6D, matrix_to_r6, r6_to_matrix, unpack_action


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
    for a in unpack_action(out):
        a[ROT6D] = matrix_to_r6(r6_to_matrix(a[ROT6D]))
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


def blend_plan(plan: ActionChunk | None, new: ActionChunk, k: float) -> ActionChunk:
    """The paper's chunk-wise ensemble: the new chunk, with the steps that the previous plan
    still covers blended as w_old * plan + w_new * new, (w_old, w_new) = ensemble_weights(2, k)
    (ACT's rule for two predictions; k = 0: the mean). Steps the previous plan no longer covers
    are the new chunk's own; rotations are re-orthonormalized."""
    actions = np.array(new.actions, dtype=float)
    if plan is not None and len(plan.actions):
        w_old, w_new = ensemble_weights(2, k)
        for i in range(len(actions)):
            j = new.start_step + i - plan.start_step
            if 0 <= j < len(plan.actions):
                actions[i] = orthonormalize_actions(w_old * plan.actions[j] + w_new * actions[i])
    return ActionChunk(start_step=new.start_step, actions=actions, latency_s=new.latency_s)


ENSEMBLE_MODES = ("step", "chunk")


class TemporalEnsemble(LeafSystem):
    """Blends action chunks into one action per action step, in one of two modes.

    ```
                       ┌──────────────────┐
    chunk (ActionChunk)►│ TemporalEnsemble ├─► action (16 n)
                       │                  ├─► num_predictions (1)
                       └──────────────────┘─► rejected_chunks (1)
    ```

    Every action period (step n = t / period) it takes the newest chunk from its input if it has
    not seen it (a chunk with a non-finite entry is rejected, counted on ``rejected_chunks``,
    and the older predictions keep covering), then outputs the action for step n:

    - ``mode="step"`` (ACT's per-step ensemble): it keeps every chunk that still covers step n
      or later and outputs sum_i w_i a_i[n], w_i = exp(-k i), i = 0 the OLDEST prediction,
      normalized. With a chunk every Ta steps each step blends up to Tp / Ta chunks.
    - ``mode="chunk"`` (the paper's chunk-wise ensemble, :func:`blend_plan`): it keeps one plan;
      a new chunk replaces it, with the overlap of the previous plan's rest and the new chunk
      blended (ACT's weights for two predictions). Each executed action then rests on at most
      the two newest chunks.

    Rotations are blended in 6-D and re-orthonormalized. A late chunk is no special case: the
    older predictions keep covering the steps until it arrives; if nothing covers step n the
    last action is held.

    A chunk computed at step n (from the observation at n) is read by this system's update at
    step n + 1 (events at one time see each other's previous state), so its first action used
    is actions[1].
    """

    def __init__(self, action_dim: int, action_period: float, initial_action, k: float = 0.01,
                 max_chunks: int = 256, mode: str = "step"):
        super().__init__()
        if mode not in ENSEMBLE_MODES:
            raise ValueError(f"TemporalEnsemble mode must be one of {ENSEMBLE_MODES}, got {mode!r}")
        if not np.isfinite(k):
            raise ValueError(f"TemporalEnsemble k must be finite, got {k}")
        self._period = float(action_period)
        self._k = float(k)
        self._max_chunks = int(max_chunks)
        self._mode = mode
        self.chunk_input = self.DeclareAbstractInputPort("chunk", AbstractValue.Make(EMPTY_CHUNK))
        # "step": every chunk still covering a step, oldest first; "chunk": (the plan,) or ().
        self._chunks_index = self.DeclareAbstractState(AbstractValue.Make(()))
        self._last_start_index = self.DeclareDiscreteState(np.full(1, -1.0))
        self._action_index = self.DeclareDiscreteState(np.asarray(initial_action, dtype=float))
        self._count_index = self.DeclareDiscreteState(np.zeros(1))
        self._rejected_index = self.DeclareDiscreteState(np.zeros(1))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self.Update)
        self.action_output = self.DeclareStateOutputPort("action", self._action_index)
        self.count_output = self.DeclareStateOutputPort("num_predictions", self._count_index)
        self.rejected_output = self.DeclareStateOutputPort("rejected_chunks", self._rejected_index)
        assert len(initial_action) == action_dim

    @property
    def mode(self) -> str:
        return self._mode

    def Update(self, context, state):
        step = int(round(context.get_time() / self._period))
        chunks = list(context.get_abstract_state(self._chunks_index).get_value())
        last_start = int(context.get_discrete_state(self._last_start_index).value()[0])
        rejected = float(context.get_discrete_state(self._rejected_index).value()[0])
        new = self.chunk_input.Eval(context) if self.chunk_input.HasValue(context) else EMPTY_CHUNK
        if new.start_step > last_start:
            last_start = new.start_step
            if not np.all(np.isfinite(new.actions)):
                rejected += 1.0  # a broken chunk is dropped; the older ones keep covering
            elif self._mode == "step":
                chunks.append(new)
            else:
                chunks = [blend_plan(chunks[-1] if chunks else None, new, self._k)]
        chunks = [c for c in chunks if c.start_step + len(c.actions) > step]
        chunks = chunks[-self._max_chunks:]
        action = ensemble_step(chunks, step, self._k)
        n = sum(1 for c in chunks if 0 <= step - c.start_step < len(c.actions))
        state.get_mutable_abstract_state(self._chunks_index).set_value(tuple(chunks))
        state.get_mutable_discrete_state(self._last_start_index).set_value([float(last_start)])
        if action is not None:
            state.get_mutable_discrete_state(self._action_index).set_value(action)
        state.get_mutable_discrete_state(self._count_index).set_value([float(n)])
        state.get_mutable_discrete_state(self._rejected_index).set_value([rejected])
