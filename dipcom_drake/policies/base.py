"""The policy interface, and the shared machinery of the learned (torch) policies.

``Policy`` is what the simulation's policy system calls; learned policies (DIPCOM, Comp-ACT)
and the scripted expert all implement it::

    policy.reset()                                   # at the start of an episode
    chunk = policy.predict_action_chunk(obs)         # (B, Tp, 16 * n_arms), unnormalized
    loss, info = policy.compute_loss(batch)          # learned policies only
    policy.save(directory); Policy.load(directory)   # learned policies only

``obs`` holds the observation keys of the data contract, unnormalized, with a leading batch
and a To time axis: ``observation.images.<camera>`` (B, To, 3, H, W) in [0, 1] (or uint8 frames, scaled by 1/255),
``observation.state`` (B, To, 10 n_arms), ``observation.wrench`` (B, To, 6 n_arms) and, for
policies configured with ``use_prev_action``, ``observation.prev_action`` (B, To, 16 n_arms: the
action commanded before each observation step), for those with ``use_contact_clock``,
``observation.contact_clock`` (B, To, 2 n_arms: seconds in and out of contact, see
:mod:`dipcom_drake.contact_clock`); torch tensors or numpy arrays. The chunk's 6-D rotations are re-orthonormalized.

``TorchPolicy`` holds (config, spec, normalizer) and the model; it normalizes inputs,
unnormalizes outputs, and saves/loads checkpoint directories (see ``checkpoint.py``).
"""

from __future__ import annotations

import abc
import dataclasses
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from dipcom_drake.contact_clock import CLOCK_DIM_PER_ARM, normalize_clock
from dipcom_drake.layout import ACTION_DIM_PER_ARM, POSITION, ROT6D, STATE_DIM_PER_ARM, arm_block
from dipcom_drake.policies import checkpoint as ckpt
from dipcom_drake.policies.config import Horizons, PolicyConfig, PolicySpec
from dipcom_drake.policies.normalizer import MinMaxNormalizer, floor_ranges
from dipcom_drake.policies.rotation import orthonormalize_rotation_6d
from dipcom_drake.policies.vision import ImageEncoder

STATE_KEY = "observation.state"
WRENCH_KEY = "observation.wrench"
PREV_ACTION_KEY = "observation.prev_action"  # (B, To, 16 n_arms): the action commanded before each step
CLOCK_KEY = "observation.contact_clock"  # (B, To, 2 n_arms): seconds in / out of contact per arm
ACTION_KEY = "action"
PAD_KEY = "action_is_pad"
NORMALIZED_KEYS = (STATE_KEY, WRENCH_KEY, ACTION_KEY)


class Policy(abc.ABC):
    """What every policy offers to the simulation (see the module docstring)."""

    name: ClassVar[str] = ""
    spec: PolicySpec

    @property
    def horizons(self) -> Horizons:
        """To, Tp, Ta of this policy."""
        raise NotImplementedError

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget any per-episode state."""

    @abc.abstractmethod
    def predict_action_chunk(self, obs: Mapping[str, Any], **kwargs) -> torch.Tensor:
        """(B, Tp, 16 n_arms) unnormalized actions for the observation window ``obs``."""

    def compute_loss(self, batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        raise NotImplementedError(f"{type(self).__name__} is not trainable")

    def save(self, directory: str | Path) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no checkpoint")

    @classmethod
    def load(cls, directory: str | Path, expected_task: str | None = None,
             expected_spec: PolicySpec | Mapping[str, Any] | None = None, **kwargs) -> "Policy":
        raise NotImplementedError(f"{cls.__name__} has no checkpoint")


def augment_observation(batch: Mapping[str, Any], config: PolicyConfig,
                        image_keys: tuple[str, ...]) -> dict[str, Any]:
    """A copy of a training batch with simulated sensor faults (the torch RNG draws them).

    What a deployed policy meets (``dipcom_drake.faults``), on unnormalized observations:
    white noise on the F/T reading, std per sample uniform in [0, aug_force_noise] (forces) and
    [0, aug_torque_noise] (torques), so clean samples stay in the mix; a constant force bias
    per sample, uniform in [-aug_force_bias, aug_force_bias] on every axis of every arm (an
    uncalibrated or drifting sensor); and lost camera frames: with probability aug_frame_drop
    each frame of the window after the first is replaced by the frame before it (a dropped
    frame delivers the previous one again). The batch's own tensors are not changed.
    """
    noise_f, noise_t = config.aug_force_noise, config.aug_torque_noise
    bias, drop = config.aug_force_bias, config.aug_frame_drop
    if not (noise_f or noise_t or bias or drop):
        return batch
    out = dict(batch)
    if noise_f or noise_t or bias:
        wrench = torch.as_tensor(batch[WRENCH_KEY], dtype=torch.float32)
        B, To, D = wrench.shape
        w = wrench.reshape(B, To, D // 6, 2, 3).clone()  # (arm, force / torque, xyz)
        for j, std_max in ((0, noise_f), (1, noise_t)):
            if std_max:
                std = std_max * torch.rand(B, 1, 1, 1, device=w.device)
                w[:, :, :, j] += std * torch.randn(w[:, :, :, j].shape, device=w.device)
        if bias:
            w[:, :, :, 0] += bias * (2.0 * torch.rand(B, 1, D // 6, 3, device=w.device) - 1.0)
        out[WRENCH_KEY] = w.reshape(B, To, D)
    if drop:
        for key in image_keys:
            images = torch.as_tensor(batch[key]).clone()  # (B, To, 3, H, W)
            for i in range(1, images.shape[1]):
                lost = torch.rand(images.shape[0], device=images.device) < drop
                images[lost, i] = images[lost, i - 1]
            out[key] = images
    return out


def orthonormalize_action_rotations(actions: torch.Tensor, n_arms: int) -> torch.Tensor:
    """Re-orthonormalize each arm's 6-D target rotation in (..., 16 n_arms) actions (new tensor)."""
    a = actions.unflatten(-1, (n_arms, ACTION_DIM_PER_ARM))
    s = ROT6D
    r6 = orthonormalize_rotation_6d(a[..., s])
    return torch.cat((a[..., : s.start], r6, a[..., s.stop :]), dim=-1).flatten(-2)


class TorchPolicy(nn.Module, Policy):
    """Base of the learned policies: normalization, input checks, checkpoints.

    Subclasses set ``name`` and ``config_class``, build their model in ``__init__`` after
    calling ``super().__init__(config, spec, stats, preset)``, and implement
    ``compute_loss`` and ``predict_action_chunk``. ``forward(batch)`` is ``compute_loss``
    so that DistributedDataParallel sees the loss computation.
    """

    config_class: ClassVar[type[PolicyConfig]] = PolicyConfig

    def __init__(self, config: PolicyConfig, spec: PolicySpec,
                 stats: Mapping[str, Mapping[str, np.ndarray]], preset: str | None = None):
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(config).__name__}")
        config.check_spec(spec)
        self.config = config
        self.spec = spec
        self.preset = preset
        if config.norm_range_floors is not None:
            stats = floor_ranges(stats, config.norm_range_floors)
        self.normalizer = MinMaxNormalizer(stats, keys=NORMALIZED_KEYS)
        dims = {STATE_KEY: spec.state_dim, WRENCH_KEY: spec.wrench_dim, ACTION_KEY: spec.action_dim}
        for key, dim in dims.items():
            if self.normalizer.dim(key) != dim:
                raise ValueError(f"stats[{key!r}] has {self.normalizer.dim(key)} dims but the spec needs {dim}")

    # Interface --------------------------------------------------------------------------------
    @property
    def horizons(self) -> Horizons:
        return self.config.horizons

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def reset(self) -> None:
        """The learned policies keep no per-episode state (chunk queues live in the systems)."""

    def forward(self, batch: Mapping[str, torch.Tensor]):
        return self.compute_loss(batch)

    # Run-time speed switches (not saved; measured in timing.py) -------------------------------
    def set_channels_last(self, enabled: bool = True) -> "TorchPolicy":
        """Image encoders in channels_last memory format (no clear gain on 2 CPU cores)."""
        for m in self.modules():
            if isinstance(m, ImageEncoder):
                m.channels_last = enabled
                m.to(memory_format=torch.channels_last if enabled else torch.contiguous_format)
        return self

    def compile_for_inference(self, **compile_kwargs) -> "TorchPolicy":
        """torch.compile the tokenizer, encoder and decoder of ``self.model`` in place.

        About 10-40 s of compilation on 2 cores for roughly 10 % lower DIPCOM chunk latency.
        """
        compile_kwargs.setdefault("dynamic", False)
        for name in ("tokenizer", "encoder", "decoder"):
            module = getattr(self.model, name, None)
            if module is not None:
                module.compile(**compile_kwargs)  # in place: state_dict keys stay the same
        return self

    # Input / output ---------------------------------------------------------------------------
    def prepare_observation(self, obs: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Check keys and shapes, move to the policy's device, normalize state and wrench."""
        spec = self.spec
        expected = {k: (3, *spec.image_shape[1:]) for k in spec.image_keys}
        expected[STATE_KEY] = (spec.state_dim,)
        expected[WRENCH_KEY] = (spec.wrench_dim,)
        if self.config.use_prev_action:
            expected[PREV_ACTION_KEY] = (spec.action_dim,)
        if self.config.use_contact_clock:
            expected[CLOCK_KEY] = (CLOCK_DIM_PER_ARM * spec.n_arms,)
        device = self.device
        out = {}
        for key, tail in expected.items():
            if key not in obs:
                raise KeyError(f"observation is missing {key!r}; the policy needs {sorted(expected)}")
            value = obs[key]
            if key in spec.image_keys and _is_uint8(value):
                # uint8 frames (the in-memory training batches) are scaled here, on the device.
                x = torch.as_tensor(value, device=device).to(torch.float32).div_(255.0)
            elif key in spec.image_keys and not _is_float(value):
                raise ValueError(f"observation {key!r} must be float images in [0, 1] or uint8 "
                                 f"frames, not {value.dtype}")
            else:
                x = torch.as_tensor(value, device=device, dtype=torch.float32)
            if x.dim() != 2 + len(tail) or x.shape[1] != spec.To or tuple(x.shape[2:]) != tail:
                raise ValueError(f"observation {key!r} has shape {tuple(x.shape)}, expected (B, {spec.To}, "
                                 f"{', '.join(map(str, tail))})")
            out[key] = x
        out = self.normalizer.normalize_batch(out)
        if PREV_ACTION_KEY in out:  # commanded actions share the action statistics
            out[PREV_ACTION_KEY] = self.normalizer.normalize(ACTION_KEY, out[PREV_ACTION_KEY])
            ref = self.position_reference(obs[STATE_KEY])
            if ref is not None:  # in the chunk's frame: positions relative to the current tcp
                out[PREV_ACTION_KEY] = out[PREV_ACTION_KEY] - ref
        if CLOCK_KEY in out:  # a fixed scale, no statistics
            m = float(self.config.contact_clock_max)
            out[CLOCK_KEY] = normalize_clock(out[CLOCK_KEY].clamp(0.0, m), m)
        return out

    def prepare_batch(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A training batch: observation (normalized), the model's action target and the pad mask.

        The target is the normalized action chunk, with ``relative_positions`` its positions
        relative to each arm's tcp (``position_reference`` of the batch's state as given). In
        training mode the observation gets the config's sensor-fault augmentation first
        (``augment_observation``); in eval mode (validation) it does not."""
        ref = self.position_reference(batch[STATE_KEY])
        if self.training:
            batch = augment_observation(batch, self.config, self.spec.image_keys)
        out = self.prepare_observation(batch)
        device = self.device
        action = torch.as_tensor(batch[ACTION_KEY], device=device, dtype=torch.float32)
        if tuple(action.shape[1:]) != (self.spec.Tp, self.spec.action_dim):
            raise ValueError(f"batch 'action' has shape {tuple(action.shape)}, expected "
                             f"(B, {self.spec.Tp}, {self.spec.action_dim})")
        out[ACTION_KEY] = self.normalizer.normalize(ACTION_KEY, action)
        if ref is not None:
            out[ACTION_KEY] = out[ACTION_KEY] - ref
        pad = batch.get(PAD_KEY)
        out[PAD_KEY] = (torch.zeros(action.shape[:2], dtype=torch.bool, device=device) if pad is None
                        else torch.as_tensor(pad, device=device, dtype=torch.bool))
        return out

    def position_reference(self, raw_state) -> torch.Tensor | None:
        """(B, 1, action_dim): the current tcp position of each arm in normalized action units
        at the position dimensions, 0 elsewhere; None unless ``relative_positions``."""
        if not self.config.relative_positions:
            return None
        last = torch.as_tensor(raw_state, device=self.device, dtype=torch.float32)[:, -1]
        tcp = torch.zeros(last.shape[0], self.spec.action_dim, device=self.device)
        mask = torch.zeros(self.spec.action_dim, device=self.device)
        for i in range(self.spec.n_arms):
            arm_block(tcp, i)[:, POSITION] = arm_block(last, i, STATE_DIM_PER_ARM)[:, POSITION]
            arm_block(mask, i)[POSITION] = 1.0
        return (self.normalizer.normalize(ACTION_KEY, tcp) * mask)[:, None, :]

    def finalize_actions(self, normalized_actions: torch.Tensor, raw_state) -> torch.Tensor:
        """The model's output chunk (``prepare_batch``'s target units) for the observation's
        unnormalized state -> the chunk the simulation executes: the tcp added back with
        ``relative_positions``, unnormalized, rotations re-orthonormalized."""
        ref = self.position_reference(raw_state)
        if ref is not None:
            normalized_actions = normalized_actions + ref.to(normalized_actions.dtype)
        actions = self.normalizer.unnormalize(ACTION_KEY, normalized_actions)
        return orthonormalize_action_rotations(actions, self.spec.n_arms)

    # Checkpoints ------------------------------------------------------------------------------
    def checkpoint_config(self) -> dict:
        return {
            "format": ckpt.FORMAT,
            "format_version": ckpt.FORMAT_VERSION,
            "policy": self.name,
            "preset": self.preset,
            "task": self.spec.task,
            "config": self.config.to_dict(),
            "spec": self.spec.to_dict(),
            "versions": ckpt.versions(),
        }

    def save(self, directory: str | Path, train_meta: Mapping[str, Any] | None = None) -> Path:
        """Write model.safetensors (these weights), normalizer.safetensors, config.json."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        ckpt.write_tensors(directory / ckpt.MODEL_FILE, self.state_dict(), metadata={"policy": self.name})
        ckpt.write_tensors(directory / ckpt.NORMALIZER_FILE, self.normalizer.stats_tensors())
        ckpt.write_json(directory / ckpt.CONFIG_FILE, self.checkpoint_config())
        if train_meta is not None:
            ckpt.write_json(directory / ckpt.TRAIN_META_FILE, dict(train_meta))
        return directory

    @classmethod
    def load(cls, directory: str | Path, expected_task: str | None = None,
             expected_spec: PolicySpec | Mapping[str, Any] | None = None,
             device: str | torch.device | None = None) -> "TorchPolicy":
        """Load a checkpoint directory strictly, checking task and spec; returns an eval() policy.

        ``TorchPolicy.load`` picks the class from config.json through the registry;
        ``DipcomPolicy.load`` refuses a Comp-ACT checkpoint. ``expected_spec`` is a PolicySpec
        or a mapping of some of its fields.
        """
        directory = ckpt.check_checkpoint_dir(directory)
        config_path = directory / ckpt.CONFIG_FILE
        meta = ckpt.read_json(config_path)
        for field_name in ("policy", "config", "spec"):
            if field_name not in meta:
                raise ckpt.CheckpointError(f"{config_path}: field {field_name!r} missing")
        if meta.get("format") != ckpt.FORMAT or meta.get("format_version") != ckpt.FORMAT_VERSION:
            raise ckpt.CheckpointError(
                f"{config_path}: field 'format'/'format_version' is {meta.get('format')!r}/"
                f"{meta.get('format_version')!r}, expected {ckpt.FORMAT!r}/{ckpt.FORMAT_VERSION}")
        name = meta["policy"]
        if cls.name:
            if name != cls.name:
                raise ckpt.CheckpointMismatchError(
                    f"{config_path}: field 'policy' is {name!r} but {cls.__name__}.load expects {cls.name!r}")
            klass = cls
        else:
            from dipcom_drake.policies import POLICY_REGISTRY

            if name not in POLICY_REGISTRY:
                raise ckpt.CheckpointError(f"{config_path}: field 'policy' is {name!r}, not one of {sorted(POLICY_REGISTRY)}")
            klass = POLICY_REGISTRY[name]
        try:
            spec = PolicySpec.from_dict(meta["spec"])
        except (TypeError, ValueError) as e:
            raise ckpt.CheckpointError(f"{config_path}: field 'spec' is invalid: {e}") from e
        if expected_task is not None and spec.task != expected_task:
            raise ckpt.CheckpointMismatchError(
                f"{config_path}: field 'spec.task' is {spec.task!r}, expected task {expected_task!r}")
        if expected_spec is not None:
            wanted = expected_spec.to_dict() if isinstance(expected_spec, PolicySpec) else dict(expected_spec)
            have = spec.to_dict()
            unknown = sorted(set(wanted) - set(have))
            if unknown:
                raise ValueError(f"expected_spec has unknown field(s) {unknown}")
            bad = [f"'spec.{k}' is {_tuple(have[k])!r}, expected {_tuple(v)!r}"
                   for k, v in wanted.items() if _tuple(have[k]) != _tuple(v)]
            if bad:
                raise ckpt.CheckpointMismatchError(f"{config_path}: field {'; field '.join(bad)}")
        try:
            config = klass.config_class.from_dict(
                saved_config_dict(meta["config"], klass.config_class, where=str(config_path)))
        except (TypeError, ValueError) as e:
            raise ckpt.CheckpointError(f"{config_path}: field 'config' is invalid: {e}") from e
        stats = MinMaxNormalizer.stats_from_tensors(ckpt.read_tensors(directory / ckpt.NORMALIZER_FILE))
        policy = klass(config, spec, stats, preset=meta.get("preset"))
        ckpt.load_state_dict_strict(policy, directory / ckpt.MODEL_FILE)
        policy.eval()
        if device is not None:
            policy.to(device)
        return policy


# The written migrations of saved configs: a field added after checkpoints were saved, the
# value those checkpoints were made and measured with (not today's default), and what that meant.
# A config.json without one of these fields loads with that value, and says so once (except the
# SILENT_MIGRATIONS); a missing field with no migration here is an error naming it.
CONFIG_MIGRATIONS = {
    # field: (old value, what it meant, when the field was added)
    "norm_range_floors": (None, "plain min-max normalization", "2026-12-16, 1fef5ab"),
    "temporal_ensemble": ("step", "ACT's per-step ensemble", "2026-12-16, f9d0049"),
    "fixed_position_encoding": (False, "learned position embeddings only", "2026-12-16, 0414a48"),
    "global_cond": (False, "no global conditioning", "2026-12-17, a55f060"),
    "timestep_spacing": ("trailing", "DDIM inference from t = N - 1, as such checkpoints load "
                                     "since the field was added", "2026-12-16, d7ff22f"),
    "relative_positions": (False, "absolute target positions", "2026-12-17, 76095a7"),
    "use_contact_clock": (False, "no contact clock input", "2026-12-17, a16b390"),
    "contact_clock_max": (10.0, "unused without the contact clock", "2026-12-17, a16b390"),
    "wrench_tare": (False, "F/T readings not tared", "2026-12-21, ecd5540"),
    "warm_start": (0.0, "every chunk sampled from pure noise", "2026-12-21, 0.2.0"),
    "best_of": (1, "one draw per chunk", "2026-12-21, 0.2.0"),
    "latent_scale": (0.0, "z = 0 at inference", "2026-12-21, 0.2.0"),
}
# Deployment modes added after checkpoints were saved whose old value is the mode every run
# had before (sampling as trained): loading such a checkpoint changes nothing worth saying.
SILENT_MIGRATIONS = frozenset({"warm_start", "best_of", "latent_scale"})
_announced: set[tuple[str, str]] = set()  # (where, field) already said in this process


def saved_config_dict(config: Mapping[str, Any], config_class, where: str = "config.json") -> dict:
    """A checkpoint's saved config dict, complete for `config_class` (checkpoint loading and
    ``train --resume`` / ``--init-from`` read saved configs through this). A field of the class
    missing from `config` takes its CONFIG_MIGRATIONS value, said once on stderr per `where` and
    field; one with no migration is a CheckpointError naming it (`where`: the file, for
    messages). Unknown fields are left for ``from_dict`` to refuse."""
    names = [f.name for f in dataclasses.fields(config_class)]
    missing = [n for n in names if n not in config]
    unmigrated = [n for n in missing if n not in CONFIG_MIGRATIONS]
    if unmigrated:
        raise ckpt.CheckpointError(
            f"{where}: field(s) {['config.' + n for n in unmigrated]} missing, and no written "
            f"migration says what a checkpoint without them did (policies.base.CONFIG_MIGRATIONS)")
    said = [n for n in missing if (where, n) not in _announced and n not in SILENT_MIGRATIONS]
    if said:
        _announced.update((where, n) for n in said)
        print(f"{where}: predates config field(s) {', '.join(said)}; loaded as before them: "
              + "; ".join(f"{n}={CONFIG_MIGRATIONS[n][0]!r} ({CONFIG_MIGRATIONS[n][1]})"
                          for n in said), file=sys.stderr)
    return {**{n: CONFIG_MIGRATIONS[n][0] for n in missing}, **config}


def _is_uint8(value) -> bool:
    dtype = getattr(value, "dtype", None)
    return dtype == torch.uint8 or (dtype is not None and not isinstance(dtype, torch.dtype)
                                    and np.dtype(dtype) == np.uint8)


def _is_float(value) -> bool:
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        return True  # nested lists: torch.as_tensor decides
    if isinstance(dtype, torch.dtype):
        return dtype.is_floating_point
    return bool(np.issubdtype(dtype, np.floating))


def _tuple(v):
    return tuple(_tuple(x) for x in v) if isinstance(v, (list, tuple)) else v
