"""Fault injection: noisy sensors, lost camera frames, slow and broken policies.

A :class:`FaultConfig` names every fault; it is the ``faults`` section of a
:class:`dipcom_drake.scenario.Scenario`, and ``parse_faults("noise=2,bias=5,drop=0.1,delay=0.033")``
reads the command-line form. ``dipcom_drake.cell.build_cell`` and its station insert them:

```
 station ─ <arm>.wrench_measured ───────────────► PolicySystem ─► ChunkJitter ─► TemporalEnsemble
   (noise, bias: wrench_sensor_with_faults)        (delay: its     (jitter)
 station ─ <camera>.rgb_image ─► CameraFaults ──►  release delay;
                                 (drop, freeze)    NaN / garbage chunks: FaultyPolicy)
```

* wrench noise, bias and drift: ``make_station`` builds its F/T sensors from the scenario's
  ``wrench_sensor`` with them (``wrench_sensor_with_faults``: the station's own noise, seeded
  through the Context by ``diagram.SetRandomContext``);
* camera frame drops and freezes: ``systems/camera_faults.py``, between a camera's image port and
  the policy system;
* inference delay: added to the driver's ``delay``; jitter, a random extra delay per chunk:
  ``systems/chunk_jitter.py`` between the policy system and the temporal ensemble;
* NaN and garbage chunks: :class:`FaultyPolicy` around any policy (``with_chunk_faults``;
  ``build_cell`` wraps the driver's policy before it builds anything).

This module is numpy only (the scenario loads it without pydrake). Randomness only from seeds:
every random decision is drawn from ``numpy.random.default_rng([seed, stream, index])``
(index = call, frame or chunk), so a run is reproducible and independent of evaluation order.
"""


import copy
import dataclasses
import difflib
import math
from dataclasses import dataclass

import numpy as np

# Stream ids of the random decisions (the second entry of each generator's seed): the chunk
# faults here, ChunkJitter and CameraFaults (camera i uses STREAM_CAMERA + i) in systems/.
STREAM_POLICY, STREAM_JITTER, STREAM_CAMERA = 1, 2, 100


@dataclass
class FaultConfig:
    # White noise on each wrist force axis, standard deviation [N].
    wrench_noise: float = 0.0
    # White noise on each wrist torque axis, standard deviation [N m].
    torque_noise: float = 0.0
    # Constant force bias along the sensor's z axis (out of the flange) [N] (present before the
    # episode, so the start-of-episode tare removes it where the scenario tares).
    wrench_bias: float = 0.0
    # Slow drift of the force along the sensor's z axis from t = 0 [N per minute] (what a tare
    # cannot remove).
    wrench_drift: float = 0.0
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
        for name in ("wrench_bias", "wrench_drift"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"fault {name} must be finite, got {getattr(self, name)}")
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
    "drift": "wrench_drift",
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
# Sensors.


def wrench_sensor_with_faults(sensor, config: FaultConfig):
    """A copy of the wrench sensor config `sensor` with the fault's noise (added in quadrature
    to its own), bias (added along the sensor z axis) and drift (added to its rate)."""
    out = copy.deepcopy(sensor)
    out.force_noise_std = math.hypot(out.force_noise_std, config.wrench_noise)
    out.torque_noise_std = math.hypot(out.torque_noise_std, config.torque_noise)
    bias = list(out.force_bias)
    bias[2] += config.wrench_bias
    out.force_bias = bias
    out.force_drift_rate += config.wrench_drift / 60.0
    return out


def apply_sensor_faults(scenario, config: FaultConfig):
    """A copy of `scenario` whose wrench sensors have the faults of `config`
    (:func:`wrench_sensor_with_faults`)."""
    out = copy.deepcopy(scenario)
    out.wrench_sensor = wrench_sensor_with_faults(out.wrench_sensor, config)
    return out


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
        u = np.random.default_rng([self._seed, STREAM_POLICY, index]).random()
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
            broken = garbage_chunk(shape, np.random.default_rng([self._seed, STREAM_POLICY,
                                                                 index, 1]))
        if hasattr(chunk, "detach"):  # a torch tensor: answer in kind
            import torch

            return torch.as_tensor(broken, dtype=chunk.dtype, device=chunk.device)
        return broken.astype(np.asarray(chunk).dtype)


def with_chunk_faults(policy, config: FaultConfig, seed: int = 0):
    """`policy` as `config` breaks its chunks: a :class:`FaultyPolicy` around it, or `policy`
    itself (also None) where no chunk breaks."""
    if policy is None or not config.chunk_faults:
        return policy
    return FaultyPolicy(policy, config, seed)
