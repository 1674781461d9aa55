"""Fault injection: noisy sensors, lost camera frames, slow and broken policies.

A :class:`FaultConfig` names every fault; ``parse_faults("noise=2,bias=5,drop=0.1,delay=0.033")``
reads the command-line form. The pieces that inject them:

```
 station ─ <arm>.wrench_measured ───────────────► PolicySystem ─► ChunkJitter ─► TemporalEnsemble
   (noise, bias: apply_sensor_faults)              (delay: PolicyRunOptions; (jitter)
 station ─ <camera>.rgb_image ─► CameraFaults ──►  NaN / garbage chunks:
                                 (drop, freeze)    FaultyPolicy)
```

* wrench noise and bias: scenario overrides of ``scenario.wrench_sensor`` (the station's own
  noise, seeded through the Context by ``diagram.SetRandomContext``): ``apply_sensor_faults``;
* camera frame drops and freezes: :class:`CameraFaults`, between a camera's image port and
  the policy system;
* inference delay: ``PolicyRunOptions.delay`` (``policy_run_options``); jitter, a random extra
  delay per chunk: :class:`ChunkJitter` between the policy system and the temporal ensemble;
* NaN and garbage chunks: :class:`FaultyPolicy` around any policy.

``connect_policy(builder, station, policy_system, ensemble, faults, ...)`` makes all the
connections of a policy system with (or, for ``faults=None``, without) the fault systems.

Randomness only from seeds: every random decision is drawn from
``numpy.random.default_rng([seed, stream, index])`` (index = call, frame or chunk), so a run is
reproducible and independent of evaluation order.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from dipcom_drake.systems.temporal_ensemble import EMPTY_CHUNK, ActionChunk

# Stream ids of the random decisions (the second entry of each generator's seed).
_STREAM_POLICY, _STREAM_JITTER, _STREAM_CAMERA = 1, 2, 100


@dataclass
class FaultConfig:
    # White noise on each wrist force axis, standard deviation [N].
    wrench_noise: float = 0.0
    # White noise on each wrist torque axis, standard deviation [N m].
    torque_noise: float = 0.0
    # Constant force bias along the sensor's z axis (out of the flange) [N].
    wrench_bias: float = 0.0
    # Probability that a camera frame is dropped (the previous frame is delivered again).
    frame_drop: float = 0.0
    # Time [s] from which every camera freezes on its last frame; negative: never.
    freeze_at: float = -1.0
    # How long a freeze lasts [s]; inf: to the end of the episode.
    freeze_duration: float = math.inf
    # Inference delay [s]: a chunk is released this long after its observation.
    delay: float = 0.0
    # Extra delay of each chunk, uniform in [0, jitter] [s].
    jitter: float = 0.0
    # Fraction of policy chunks replaced by NaN.
    nan_chunks: float = 0.0
    # Fraction of policy chunks replaced by finite garbage (huge values, degenerate rotations,
    # negative stiffness).
    garbage_chunks: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"fault {f.name} must be a number, got {value!r}")
            if math.isnan(value):
                raise ValueError(f"fault {f.name} must not be NaN")
            setattr(self, f.name, float(value))
        for name in ("wrench_noise", "torque_noise", "delay", "jitter"):
            value = getattr(self, name)
            if not (0.0 <= value < math.inf):
                raise ValueError(f"fault {name} must be finite and >= 0, got {value}")
        if not math.isfinite(self.wrench_bias):
            raise ValueError(f"fault wrench_bias must be finite, got {self.wrench_bias}")
        for name in ("frame_drop", "nan_chunks", "garbage_chunks"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise ValueError(f"fault {name} is a probability in [0, 1], got {value}")
        if self.nan_chunks + self.garbage_chunks > 1.0:
            raise ValueError(f"fault nan_chunks + garbage_chunks = "
                             f"{self.nan_chunks + self.garbage_chunks} > 1")
        if not self.freeze_at < math.inf:
            raise ValueError("fault freeze_at must be finite (negative: never)")
        if not self.freeze_duration > 0:
            raise ValueError(f"fault freeze_duration must be > 0, got {self.freeze_duration}")

    @property
    def active(self) -> bool:
        """True when some fault is on."""
        return self != FaultConfig()

    @property
    def camera_faults(self) -> bool:
        return self.frame_drop > 0 or self.freeze_at >= 0

    @property
    def chunk_faults(self) -> bool:
        return self.nan_chunks > 0 or self.garbage_chunks > 0

    def cameras_frozen(self, t: float) -> bool:
        """Whether the cameras are frozen at time t."""
        return self.freeze_at >= 0 and self.freeze_at <= t < self.freeze_at + self.freeze_duration


# Short names of the command-line form -> FaultConfig fields (the field names work too).
FAULT_KEYS = {
    "noise": "wrench_noise",
    "tnoise": "torque_noise",
    "bias": "wrench_bias",
    "drop": "frame_drop",
    "freeze": "freeze_at",
    "freeze_for": "freeze_duration",
    "delay": "delay",
    "jitter": "jitter",
    "nan": "nan_chunks",
    "garbage": "garbage_chunks",
}


def parse_faults(text: str | None) -> FaultConfig:
    """A FaultConfig from 'noise=2,bias=5,drop=0.1,delay=0.033' ('' or 'none': no faults).

    Raises ValueError naming the bad key or value."""
    if text is None or text.strip().lower() in ("", "none"):
        return FaultConfig()
    fields = {f.name for f in dataclasses.fields(FaultConfig)}
    values: dict[str, float] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise ValueError(f"faults: {item!r} is not KEY=VALUE (in {text!r})")
        key, _, raw = (s.strip() for s in item.partition("="))
        name = FAULT_KEYS.get(key, key if key in fields else None)
        if name is None:
            known = sorted(FAULT_KEYS) + sorted(fields)
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"faults: unknown key {key!r}{hint}; keys: {', '.join(FAULT_KEYS)}")
        if name in values:
            raise ValueError(f"faults: key {key!r} given twice")
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"faults: {key}={raw!r} is not a number") from None
        if math.isnan(value):
            raise ValueError(f"faults: {key}={raw!r} is not a number")
        try:
            FaultConfig(**{name: value})
        except ValueError as e:
            raise ValueError(f"faults: {key}={raw}: {e}") from None
        values[name] = value
    try:
        return FaultConfig(**values)
    except ValueError as e:
        raise ValueError(f"faults: {text!r}: {e}") from None


# ------------------------------------------------------------------------------------------------
# Sensors and run options.


def apply_sensor_faults(scenario, config: FaultConfig):
    """A copy of `scenario` whose wrench sensors have the fault's noise (added in quadrature to
    the scenario's own) and bias (added along the sensor z axis)."""
    out = copy.deepcopy(scenario)
    ws = out.wrench_sensor
    ws.force_noise_std = math.hypot(ws.force_noise_std, config.wrench_noise)
    ws.torque_noise_std = math.hypot(ws.torque_noise_std, config.torque_noise)
    bias = list(ws.force_bias)
    bias[2] += config.wrench_bias
    ws.force_bias = bias
    return out


def policy_run_options(config: FaultConfig, base=None):
    """PolicyRunOptions with the fault's inference delay added to `base`'s (a new object)."""
    from dipcom_drake.policy_runner import PolicyRunOptions

    options = dataclasses.replace(base) if base is not None else PolicyRunOptions()
    options.delay = options.delay + config.delay
    return options


# ------------------------------------------------------------------------------------------------
# Broken policies.


def garbage_chunk(shape, rng: np.random.Generator) -> np.ndarray:
    """Finite garbage of `shape` (..., 16 n): magnitudes up to 1e8, some degenerate (zero or
    parallel) 6-D rotations, negative and huge stiffness, impossible gripper widths."""
    chunk = rng.standard_normal(shape) * 10.0 ** rng.uniform(-1.0, 8.0, size=shape)
    a = chunk.reshape(-1, shape[-1])
    for o in range(0, shape[-1] - 15, 16):
        kind = rng.integers(3)
        if kind == 0:
            a[:, o + 3:o + 9] = 0.0  # zero columns
        elif kind == 1:
            a[:, o + 6:o + 9] = 2.0 * a[:, o + 3:o + 6]  # parallel columns
    return a.reshape(shape)


class FaultyPolicy:
    """A policy whose chunks are sometimes NaN or garbage.

    Wraps any policy of the Policy interface (its attributes, e.g. ``spec`` and ``horizons``,
    are the wrapped policy's). Call i of ``predict_action_chunk`` draws u from
    ``default_rng([seed, 1, i])``: u < nan_chunks gives an all-NaN chunk, u < nan_chunks +
    garbage_chunks a finite garbage chunk (:func:`garbage_chunk`), otherwise the policy's chunk.
    The wrapped policy is always called (a broken chunk costs the same time). ``reset()`` starts
    the call count again; ``counts`` tells how many chunks of each kind were returned.
    """

    def __init__(self, policy, config: FaultConfig, seed: int = 0):
        self._policy = policy
        self._config = config
        self._seed = int(seed)
        self._calls = 0
        self.counts = {"ok": 0, "nan": 0, "garbage": 0}

    def __getattr__(self, name):
        if name.startswith("_"):  # (not set yet: copying, unpickling)
            raise AttributeError(name)
        return getattr(self._policy, name)

    @property
    def wrapped(self):
        return self._policy

    def reset(self) -> None:
        self._calls = 0
        self.counts = {"ok": 0, "nan": 0, "garbage": 0}
        self._policy.reset()

    def chunk_kind(self, index: int) -> str:
        """'nan', 'garbage' or 'ok' for call `index`."""
        u = np.random.default_rng([self._seed, _STREAM_POLICY, index]).random()
        if u < self._config.nan_chunks:
            return "nan"
        if u < self._config.nan_chunks + self._config.garbage_chunks:
            return "garbage"
        return "ok"

    def predict_action_chunk(self, obs, **kwargs):
        chunk = self._policy.predict_action_chunk(obs, **kwargs)
        index = self._calls
        self._calls += 1
        kind = self.chunk_kind(index)
        self.counts[kind] += 1
        if kind == "ok":
            return chunk
        shape = tuple(chunk.shape)
        if kind == "nan":
            broken = np.full(shape, np.nan)
        else:
            broken = garbage_chunk(shape, np.random.default_rng([self._seed, _STREAM_POLICY,
                                                                 index, 1]))
        if hasattr(chunk, "detach"):  # a torch tensor: answer in kind
            import torch

            return torch.as_tensor(broken, dtype=chunk.dtype, device=chunk.device)
        return broken.astype(np.asarray(chunk).dtype)


# ------------------------------------------------------------------------------------------------
# Camera frames.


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
        self._stream = _STREAM_CAMERA + int(stream)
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


# ------------------------------------------------------------------------------------------------
# Chunk timing.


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
        u = np.random.default_rng([self._seed, _STREAM_JITTER, int(start_step)]).random()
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


# ------------------------------------------------------------------------------------------------
# Wiring.


def apply_policy_faults(policy, options, config: FaultConfig | None, seed: int = 0):
    """(policy, options) with the chunk faults and the inference delay of `config` applied:
    FaultyPolicy around `policy` when chunks are broken, and the delay added to `options`
    (PolicyRunOptions or None). Unchanged for config None."""
    if config is None:
        return policy, options
    if config.chunk_faults:
        policy = FaultyPolicy(policy, config, seed)
    return policy, policy_run_options(config, options)


def connect_policy(builder, station, policy_system, ensemble, config: FaultConfig | None,
                   scenario, seed: int = 0, offset: float = 0.0) -> dict:
    """Connects ``station -> policy_system -> ensemble``, inserting CameraFaults on every camera
    image (drop/freeze faults; `offset` = the policy system's query offset) and ChunkJitter on
    the chunks (jitter fault) as `config` asks; with config None, plain connections. Returns the
    fault systems added, by name."""
    added = {}
    cameras = {c.name: c for c in scenario.cameras}
    for name, port in policy_system.inputs.items():
        source = station.GetOutputPort(name)
        camera = name[:-len(".rgb_image")] if name.endswith(".rgb_image") else None
        if config is not None and config.camera_faults and camera is not None:
            index = list(cameras).index(camera)
            system = builder.AddNamedSystem(
                f"{camera}.camera_faults",
                CameraFaults(config, cameras[camera].fps, seed=seed, stream=index,
                             offset=offset))
            builder.Connect(source, system.image_input)
            source = system.image_output
            added[f"{camera}.camera_faults"] = system
        builder.Connect(source, port)
    chunks = policy_system.chunk_output
    if config is not None and config.jitter > 0:
        jitter = builder.AddNamedSystem(
            "chunk_jitter",
            ChunkJitter(config.jitter, 1.0 / scenario.controller.action_rate, seed=seed))
        builder.Connect(chunks, jitter.chunk_input)
        chunks = jitter.chunk_output
        added["chunk_jitter"] = jitter
    builder.Connect(chunks, ensemble.chunk_input)
    return added
