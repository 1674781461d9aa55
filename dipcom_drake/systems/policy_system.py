"""A discrete LeafSystem that runs a policy and emits action chunks."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from dipcom_drake.contact_clock import clock_values, initial_clocks, step_clocks
from dipcom_drake.systems.temporal_ensemble import EMPTY_CHUNK, ActionChunk


@dataclass(frozen=True)
class _History:
    """The last To observations (oldest first) and what is waiting to be released."""

    frames: tuple = ()
    pending: tuple = ()  # (release_step, ActionChunk), oldest first
    last_action: object = None  # previous_action as read at the last update (16 n), or None
    clocks: tuple = ()  # one ContactClock per arm (empty before the first step)
    last_chunk: object = None  # the ActionChunk of the last query, or None


class PolicySystem(LeafSystem):
    """Every ``Ta`` action steps, calls ``policy.predict_action_chunk`` on the last To observations.

    ```
                              ┌──────────────┐
    <arm>.pose_measured  (9) ─►│              │
    <arm>.wrench_measured(6) ─►│ PolicySystem ├─► chunk (ActionChunk: start step, Tp x Da)
    <arm>.gripper_width  (1) ─►│              ├─► latency (1) [s] of the last chunk
    <camera>.rgb_image       ─►│              │
    previous_action (16 n)   ─►│              │  (only with action_dim: the ensemble's output)
                              └──────────────┘
    ```

    At each action step n the observation is appended to the history kept in the Context's
    abstract state (To frames; at the start of an episode the first frame is repeated, as the
    dataset sampler pads); when n % Ta == 0 the policy is queried and the chunk, stamped with
    start step n, is emitted. With ``delay`` > 0 the chunk is released only ``ceil(delay /
    period)`` steps after its observation, as a slow computer would on hardware (its start
    step stays n, so its first actions are stale when it arrives, as on hardware).

    ``offset`` delays every query by a fixed time within the action period; the cell uses one
    plant step, so that the first observation already has an F/T reading and a camera frame (at
    t = 0 the plant's sampled reaction forces are not computed and the frame holds are empty),
    as the datasets' first rows do.

    With ``action_dim`` the system also reads ``previous_action`` (the temporal ensemble's
    output: the action being executed) at every step and gives frame n the value it read at
    step n - 1 as ``observation.prev_action`` (frame 0: the value at step 0, the initial
    action), as the datasets' row t holds actions[t - 1].

    Every frame also holds ``observation.contact_clock``: each arm's seconds in and out of
    contact from the wrench readings up to that step (:mod:`dipcom_drake.contact_clock`, the
    same code the dataset sampler runs on the recorded rows), kept in the Context's state.
    Policies without ``use_contact_clock`` ignore it.

    A policy whose ``uses_plan`` is true (DIPCOM with ``warm_start`` or ``best_of``) also gets
    ``plan``: the actions of its previous chunk still to come at this step (none when that
    chunk is used up or not finite).

    Works with any policy of :mod:`dipcom_drake.policies` (``predict_action_chunk`` taking the
    data-contract observation dict with a batch of 1). Its inference runs inside the event, so
    the simulation's wall-clock time includes it.
    """

    def __init__(self, policy, arms, cameras, action_period: float, replan_steps: int,
                 To: int, delay: float = 0.0, noise_seed: int | None = None,
                 offset: float = 0.0, action_dim: int | None = None):
        super().__init__()
        self._policy = policy
        self._arms = list(arms)
        self._cameras = list(cameras)
        self._period = float(action_period)
        self._Ta = int(replan_steps)
        self._To = int(To)
        self._delay_steps = int(np.ceil(delay / self._period - 1e-9)) if delay > 0 else 0
        self._seed = noise_seed
        self._offset = float(offset)
        if self._Ta < 1 or self._To < 1:
            raise ValueError("replan_steps and To must be >= 1")
        self.inputs = {}
        for arm in self._arms:
            for name, size in (("pose_measured", 9), ("wrench_measured", 6),
                               ("gripper_width_measured", 1)):
                key = f"{arm}.{name}"
                self.inputs[key] = self.DeclareVectorInputPort(key, size)
        for cam in self._cameras:
            key = f"{cam}.rgb_image"
            self.inputs[key] = self.DeclareAbstractInputPort(
                key, AbstractValue.Make(ImageRgba8U(1, 1)))
        self.previous_action_input = None
        if action_dim is not None:
            self.previous_action_input = self.DeclareVectorInputPort("previous_action", int(action_dim))
        self._history_index = self.DeclareAbstractState(AbstractValue.Make(_History()))
        self._chunk_index = self.DeclareAbstractState(AbstractValue.Make(EMPTY_CHUNK))
        self._latency_index = self.DeclareDiscreteState(np.zeros(1))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, self._offset, self.Update)
        self.chunk_output = self.DeclareStateOutputPort("chunk", self._chunk_index)
        self.latency_output = self.DeclareStateOutputPort("latency", self._latency_index)

    @property
    def policy(self):
        """The policy it queries (a FaultyPolicy where the scenario breaks chunks)."""
        return self._policy

    @property
    def delay_steps(self) -> int:
        """Action steps between a chunk's observation and its release (the modelled delay)."""
        return self._delay_steps

    def needs_images(self, step: int) -> bool:
        """Whether the frame of action step `step` will be in the history of a query: the query
        at step n reads the frames of steps n - To + 1 .. n, so other steps skip the cameras
        (with on-demand cameras they are then never rendered)."""
        return (-step) % self._Ta <= self._To - 1

    def read_frame(self, context, images: bool = True) -> dict:
        """One observation step in the data contract's per-step layout (without images when
        `images` is False)."""
        state, wrench = [], []
        for arm in self._arms:
            state.append(self.inputs[f"{arm}.pose_measured"].Eval(context))
            state.append(self.inputs[f"{arm}.gripper_width_measured"].Eval(context))
            wrench.append(self.inputs[f"{arm}.wrench_measured"].Eval(context))
        frame = {"observation.state": np.concatenate(state).astype(np.float32),
                 "observation.wrench": np.concatenate(wrench).astype(np.float32)}
        for cam in self._cameras if images else ():
            image = self.inputs[f"{cam}.rgb_image"].Eval(context)
            rgb = np.asarray(image.data)[:, :, :3]
            frame[f"observation.images.{cam}"] = (
                np.ascontiguousarray(rgb.transpose(2, 0, 1)).astype(np.float32) / 255.0)
        return frame

    def _observation(self, frames) -> dict:
        return {key: np.stack([f[key] for f in frames])[None] for key in frames[0]}

    def Update(self, context, state):
        step = int(round((context.get_time() - self._offset) / self._period))
        history: _History = context.get_abstract_state(self._history_index).get_value()
        frame = self.read_frame(context, images=self.needs_images(step) or not history.frames)
        clocks = (step_clocks(history.clocks, frame["observation.wrench"], self._period)
                  if history.clocks else initial_clocks(len(self._arms)))
        frame["observation.contact_clock"] = clock_values(clocks)
        last_action = None
        if self.previous_action_input is not None:
            last_action = np.array(self.previous_action_input.Eval(context), dtype=np.float32)
            frame["observation.prev_action"] = (
                history.last_action if history.last_action is not None else last_action)
        frames = list(history.frames) + [frame]
        if len(frames) < self._To:
            frames = [frames[0]] * (self._To - len(frames)) + frames
        frames = frames[-self._To:]
        pending = list(history.pending)
        latency = None
        last_chunk = history.last_chunk
        if step % self._Ta == 0:
            start = time.perf_counter()
            kwargs = {}
            if self._seed is not None:
                import torch

                kwargs["generator"] = torch.Generator().manual_seed(self._seed + step)
            if getattr(self._policy, "uses_plan", False):
                kwargs["plan"] = self._plan(history.last_chunk, step)
            chunk = self._policy.predict_action_chunk(self._observation(frames), **kwargs)
            latency = time.perf_counter() - start
            actions = np.asarray(chunk.detach().cpu().numpy() if hasattr(chunk, "detach")
                                 else chunk, dtype=float)[0]
            last_chunk = ActionChunk(step, actions, latency)
            pending.append((step + self._delay_steps, last_chunk))
        released = [c for release, c in pending if release <= step]
        pending = [(r, c) for r, c in pending if r > step]
        if released:
            state.get_mutable_abstract_state(self._chunk_index).set_value(released[-1])
        if latency is not None:
            state.get_mutable_discrete_state(self._latency_index).set_value([latency])
        state.get_mutable_abstract_state(self._history_index).set_value(
            _History(frames=tuple(frames), pending=tuple(pending), last_action=last_action,
                     clocks=clocks, last_chunk=last_chunk))

    @staticmethod
    def _plan(chunk, step: int):
        """(1, L, Da): `chunk`'s actions from action step `step` on, or None."""
        if chunk is None or not 0 <= step - chunk.start_step < len(chunk.actions):
            return None
        rest = np.asarray(chunk.actions[step - chunk.start_step:], dtype=np.float32)
        return rest[None] if np.isfinite(rest).all() else None
