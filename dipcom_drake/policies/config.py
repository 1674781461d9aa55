"""Horizons, the policy spec that travels with a checkpoint, and the base policy configuration.

Horizons (defined here once; every policy and the data sampler use these three numbers)::

    env step     t-1    t     t+1   ...  t+23  t+24  ...              t+47
    observed    [o    o  ]                                              To = 2 (o_{t-1}, o_t)
    predicted         [a    a     ...  a     a     ...                a ]  Tp = 48 (a_t..a_{t+Tp-1})
    executed          [a    a     ...  a  ]                                Ta = 24 (cpu, paper), then replan
                                              ^ next chunk is predicted from o_{t+23}, o_{t+24}

- ``To`` observation steps: the policy sees the last To observations, the newest at step t.
- ``Tp`` prediction horizon: one chunk holds Tp actions, the first one for step t (the step of
  the newest observation), as in ACT and LeRobot.
- ``Ta`` executed steps per replanning: the policy is queried every Ta steps. The temporal
  ensemble (``PolicyConfig.temporal_ensemble``) blends the chunks: in the paper's chunk-wise
  mode the Tp - Ta steps a new chunk shares with the previous plan are blended and the rest
  is the new chunk's (the paper's authors execute 32 of 46); in ACT's per-step mode every step
  is covered by up to Tp / Ta chunks. Ta = 24 with the chunk-wise mode measured best on
  grinding (benchmarks/ensemble/); Ta = 1 is the ACT setting (query every step) for when
  compute allows it. Ta only matters at run time, not in training.

Invariants: To >= 1, Tp >= 1, 1 <= Ta <= Tp.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

# (The per-arm layout of the flat vectors: state, wrench, action.)
from dipcom_drake.layout import ACTION_DIM_PER_ARM, STATE_DIM_PER_ARM, WRENCH_DIM_PER_ARM


@dataclass(frozen=True)
class Horizons:
    """To, Tp, Ta as drawn in the module docstring."""

    To: int = 2  # observation steps (newest at step t)
    Tp: int = 48  # prediction horizon: actions a_t .. a_{t+Tp-1} per chunk
    Ta: int = 8  # executed steps per replanning (<= Tp)

    def __post_init__(self):
        for name in ("To", "Tp", "Ta"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise TypeError(f"Horizons.{name} must be an int, got {value!r}")
        if self.To < 1:
            raise ValueError(f"Horizons.To must be >= 1, got {self.To}")
        if self.Tp < 1:
            raise ValueError(f"Horizons.Tp must be >= 1, got {self.Tp}")
        if not 1 <= self.Ta <= self.Tp:
            raise ValueError(f"Horizons.Ta must satisfy 1 <= Ta <= Tp = {self.Tp}, got {self.Ta}")


@dataclass(frozen=True)
class PolicySpec:
    """What a policy was built for: task, arms, cameras and the shapes of every input/output.

    It is saved in config.json of every checkpoint and checked on load.
    """

    task: str  # task name, e.g. "grinding"
    arms: tuple[str, ...]  # arm names in the order of the flat vectors, e.g. ("r1", "r2")
    cameras: tuple[str, ...]  # camera names, keys "observation.images.<camera>"
    image_shape: tuple[int, int, int]  # (3, H, W) of every camera
    state_dim: int  # 10 * n_arms
    wrench_dim: int  # 6 * n_arms
    action_dim: int  # 16 * n_arms
    To: int  # observation steps per sample
    Tp: int  # actions per chunk

    def __post_init__(self):
        object.__setattr__(self, "arms", tuple(self.arms))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "image_shape", tuple(int(v) for v in self.image_shape))
        n = len(self.arms)
        if n < 1:
            raise ValueError("PolicySpec.arms must name at least one arm")
        if len(self.image_shape) != 3 or self.image_shape[0] != 3:
            raise ValueError(f"PolicySpec.image_shape must be (3, H, W), got {self.image_shape}")
        expected = {
            "state_dim": STATE_DIM_PER_ARM * n,
            "wrench_dim": WRENCH_DIM_PER_ARM * n,
            "action_dim": ACTION_DIM_PER_ARM * n,
        }
        for name, value in expected.items():
            if getattr(self, name) != value:
                raise ValueError(
                    f"PolicySpec.{name} = {getattr(self, name)} but {n} arm(s) {self.arms} need {value}"
                )
        Horizons(To=self.To, Tp=self.Tp, Ta=1)  # validates To, Tp

    @property
    def n_arms(self) -> int:
        return len(self.arms)

    @property
    def image_keys(self) -> tuple[str, ...]:
        return tuple(f"observation.images.{c}" for c in self.cameras)

    @classmethod
    def make(cls, task: str, arms, cameras, image_shape, To: int, Tp: int) -> "PolicySpec":
        """Spec with the dims derived from the number of arms."""
        n = len(tuple(arms))
        return cls(
            task=task, arms=tuple(arms), cameras=tuple(cameras), image_shape=tuple(image_shape),
            state_dim=STATE_DIM_PER_ARM * n, wrench_dim=WRENCH_DIM_PER_ARM * n,
            action_dim=ACTION_DIM_PER_ARM * n, To=To, Tp=Tp,
        )

    @classmethod
    def from_dataset_spec(cls, spec: Any, To: int, Tp: int) -> "PolicySpec":
        """Build from the ``.spec`` of a ``dipcom_drake.data`` dataset (object or dict)."""
        get = (lambda k: spec[k]) if isinstance(spec, dict) else (lambda k: getattr(spec, k))

        def first(*names):
            for name in names:
                try:
                    return get(name)
                except (KeyError, AttributeError):
                    continue
            raise KeyError(f"dataset spec {spec!r} has none of the fields {names}")

        task = first("task", "task_name")
        arms = first("arms", "arm_names")
        cameras = first("cameras", "camera_names")
        image_shape = tuple(first("image_shape"))
        if len(image_shape) == 3 and image_shape[-1] == 3 and image_shape[0] != 3:
            image_shape = (3, image_shape[0], image_shape[1])  # (H, W, 3) -> (3, H, W)
        elif len(image_shape) == 2:
            image_shape = (3, *image_shape)
        return cls.make(task=task, arms=arms, cameras=cameras, image_shape=image_shape, To=To, Tp=Tp)

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicySpec":
        return config_from_dict(cls, d)

@dataclass
class PolicyConfig:
    """Fields shared by the learned policies; each policy subclasses it.

    Every field has a one-line comment; ``__post_init__`` validates. Training hyperparameters
    live here too (as in LeRobot) so that a preset is a complete recipe.
    """

    horizons: Horizons = field(default_factory=Horizons)  # To, Tp, Ta (see module docstring)
    # Vision
    backbone: str = "resnet18"  # "resnet18" (GroupNorm, no pretrained weights) | "small_cnn"
    resize_shape: tuple[int, int] | None = None  # (H, W) images are resized to first, or None
    crop_shape: tuple[int, int] | None = (84, 84)  # random crop (train) / centre crop (eval), or None
    spatial_softmax_num_keypoints: int = 32  # keypoints per camera: image feature = 2 x this
    small_cnn_channels: tuple[int, ...] = (32, 64, 64, 128, 128)  # widths of the small_cnn layers
    small_cnn_activation: str = "mish"  # "mish" | "silu" | "relu" after each small_cnn GroupNorm
    # Observation tokens
    use_wrench: bool = True  # wrench tokens in the observation (False: ablation without F/T)
    # Previous commanded action tokens (per arm: target pose 9, gripper 1, stiffness 6): row t-1
    # of the dataset's actions (row 0 for t = 0); at run time the ensemble's last output. With
    # relative_positions their positions enter the model relative to the current tcp, in the
    # predicted chunk's frame (the command's lead over the arm: the plan being drawn).
    use_prev_action: bool = False
    # The contact clock (dipcom_drake.contact_clock): per arm seconds in and out of contact,
    # from the F/T readings, appended to the arm's state token (its Linear widened by 2). The
    # two-frame observation has no other sense of how long the arm has pressed, and the
    # grinding demonstrators lift on such a timer. False: checkpoints made before.
    use_contact_clock: bool = False
    contact_clock_max: float = 10.0  # [s] the clock saturates at (then scaled to [-1, 1])
    # Fixed sinusoidal encodings of the token index, added to the learned embeddings of the
    # action tokens (DIPCOM) and of the observation tokens' (step, slot): the learned ones alone
    # start at std 0.02 and stayed 8x smaller than the tokens' content after 8000 steps, so the
    # tokens of a chunk hardly knew their time (chunks of 4-step fragments at random phases)
    # and the two observation steps looked alike. False: checkpoints made before.
    fixed_position_encoding: bool = True
    # Predict the chunk's positions relative to the current tcp position of each arm (in the
    # action normalizer's units; actions stay absolute outside the model): DIPCOM diffuses them,
    # Comp-ACT regresses them. Without it the grinding policies did not read x-y from the
    # observation. Relative positions span up to twice the absolute range: DIPCOM
    # wants clip_sample_range 2 with it. False: checkpoints made before.
    relative_positions: bool = False
    # Normalization: minimum max - min per kind (position m, 6-D rotation, gripper m, stiffness
    # N/m or N m/rad, force N, torque N m), so near-constant dimensions are not amplified; None:
    # plain min-max (checkpoints made before the floors load as None).
    norm_range_floors: tuple[float, ...] | None = (0.02, 0.2, 0.01, 50.0, 10.0, 1.0)
    # Deployment: how the temporal ensemble blends chunks (dipcom_drake.systems.temporal_ensemble)
    # "chunk": the paper's overlap blend (measured better on grinding and eraser,
    # benchmarks/ensemble/); "step": ACT's per-step ensemble (checkpoints without the field)
    temporal_ensemble: str = "chunk"
    ensemble_k: float = 0.01  # ACT's weight exp(-k i), i = 0 the oldest prediction
    # The F/T readings of its demonstrations were tared at the start of each episode
    # (wrench_sensor.tare; train sets it from the dataset). The cell runs the policy with the
    # same setting. False: checkpoints made before the tare.
    wrench_tare: bool = False
    # Sensor-fault augmentation while training (0 = off; see base.augment_observation)
    aug_force_noise: float = 0.0  # max std [N] of white noise on each force axis (per sample U[0, max])
    aug_torque_noise: float = 0.0  # max std [N m] of white noise on each torque axis
    aug_force_bias: float = 0.0  # per-sample force bias [N], U[-b, b] per axis (a drifting F/T)
    aug_frame_drop: float = 0.0  # probability that a window's frame repeats the one before (a lost frame)
    # Transformer
    d_model: int = 256  # token width
    n_heads: int = 4  # attention heads
    dim_feedforward: int = 1024  # MLP width inside the transformer layers
    n_encoder_layers: int = 4  # observation encoder layers
    n_decoder_layers: int = 4  # action decoder layers
    dropout: float = 0.1  # dropout in the transformer layers
    actions_per_token: int = 1  # consecutive actions per decoder token (Tp % this == 0)
    # Training recipe (train.py reads these; CLI flags override)
    lr: float = 1e-4  # AdamW peak learning rate
    lr_backbone: float | None = None  # separate learning rate for the image encoders, or None
    weight_decay: float = 1e-4  # AdamW weight decay
    betas: tuple[float, float] = (0.95, 0.999)  # AdamW betas
    warmup_steps: int = 500  # linear LR warm-up steps, then cosine decay to 0
    grad_clip_norm: float = 1.0  # gradient-norm clipping (0 disables)
    batch_size: int = 64  # samples per optimizer step (over all DDP ranks)
    train_steps: int = 100_000  # default number of optimizer steps
    ema_decay: float | None = 0.999  # EMA of weights for inference; None disables EMA

    def __post_init__(self):
        if isinstance(self.horizons, dict):
            self.horizons = Horizons(**self.horizons)
        if not isinstance(self.horizons, Horizons):
            raise TypeError(f"horizons must be Horizons, got {type(self.horizons).__name__}")
        if self.backbone not in ("resnet18", "small_cnn"):
            raise ValueError(f"backbone must be 'resnet18' or 'small_cnn', got {self.backbone!r}")
        for name in ("resize_shape", "crop_shape"):
            v = getattr(self, name)
            if v is not None:
                v = tuple(int(x) for x in v)
                if len(v) != 2 or min(v) < 8:
                    raise ValueError(f"{name} must be (H, W) with H, W >= 8, or None; got {v}")
                setattr(self, name, v)
        if self.resize_shape and self.crop_shape:
            if any(c > r for c, r in zip(self.crop_shape, self.resize_shape)):
                raise ValueError(f"crop_shape {self.crop_shape} exceeds resize_shape {self.resize_shape}")
        self.small_cnn_channels = tuple(int(c) for c in self.small_cnn_channels)
        if self.small_cnn_activation not in ("mish", "silu", "relu"):
            raise ValueError(f"small_cnn_activation must be 'mish', 'silu' or 'relu', got "
                             f"{self.small_cnn_activation!r}")
        self.betas = tuple(float(b) for b in self.betas)
        if self.spatial_softmax_num_keypoints < 1:
            raise ValueError("spatial_softmax_num_keypoints must be >= 1")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} must be divisible by n_heads {self.n_heads}")
        if self.n_encoder_layers < 1 or self.n_decoder_layers < 1:
            raise ValueError("n_encoder_layers and n_decoder_layers must be >= 1")
        if not self.contact_clock_max > 0:
            raise ValueError(f"contact_clock_max must be > 0 s, got {self.contact_clock_max}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.actions_per_token < 1 or self.horizons.Tp % self.actions_per_token:
            raise ValueError(
                f"actions_per_token {self.actions_per_token} must divide Tp {self.horizons.Tp}"
            )
        if self.lr <= 0 or self.warmup_steps < 0 or self.batch_size < 1 or self.train_steps < 1:
            raise ValueError("lr > 0, warmup_steps >= 0, batch_size >= 1, train_steps >= 1 required")
        for name in ("aug_force_noise", "aug_torque_noise", "aug_force_bias"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < float("inf")):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 <= self.aug_frame_drop <= 1.0:
            raise ValueError(f"aug_frame_drop is a probability in [0, 1], got {self.aug_frame_drop}")
        if self.norm_range_floors is not None:
            self.norm_range_floors = tuple(float(v) for v in self.norm_range_floors)
            if len(self.norm_range_floors) != 6 or not all(
                    math.isfinite(v) and v >= 0 for v in self.norm_range_floors):
                raise ValueError("norm_range_floors must be 6 finite numbers >= 0 (position, "
                                 "rotation_6d, gripper, stiffness, force, torque) or None, got "
                                 f"{self.norm_range_floors!r}")
        if self.temporal_ensemble not in ("step", "chunk"):
            raise ValueError(f"temporal_ensemble must be 'step' or 'chunk', got {self.temporal_ensemble!r}")
        if not (isinstance(self.ensemble_k, (int, float)) and math.isfinite(self.ensemble_k)):
            raise ValueError(f"ensemble_k must be a finite number, got {self.ensemble_k!r}")
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1) or None, got {self.ema_decay}")

    def image_input_shape(self, spec: PolicySpec) -> tuple[int, int]:
        """(H, W) the image encoder sees, after resize and crop."""
        hw = self.resize_shape or spec.image_shape[1:]
        if self.crop_shape is None:
            return tuple(hw)
        if any(c > s for c, s in zip(self.crop_shape, hw)):
            raise ValueError(
                f"crop_shape {self.crop_shape} is larger than the images {tuple(hw)} of spec "
                f"(image_shape {spec.image_shape}, resize_shape {self.resize_shape}); "
                "override crop_shape or resize_shape"
            )
        return tuple(self.crop_shape)

    def check_spec(self, spec: PolicySpec) -> None:
        """Raise if the spec's horizons or images do not fit this configuration."""
        if (spec.To, spec.Tp) != (self.horizons.To, self.horizons.Tp):
            raise ValueError(
                f"spec has To={spec.To}, Tp={spec.Tp} but the config has horizons To="
                f"{self.horizons.To}, Tp={self.horizons.Tp}; sample the dataset with the config's"
                " horizons (or override To/Tp)"
            )
        if not spec.cameras:
            raise ValueError("spec.cameras is empty: these policies need at least one camera")
        self.image_input_shape(spec)

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict):
        return config_from_dict(cls, d)

    def with_overrides(self, **overrides):
        """A copy with fields replaced; To/Tp/Ta go into ``horizons``. Unknown names are errors."""
        return apply_overrides(self, overrides)


# --------------------------------------------------------------------------------------------
# Strict dict <-> dataclass conversion (JSON friendly: tuples become lists and back).


def config_to_dict(obj) -> dict:
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = config_to_dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def _coerce(tp, value):
    """Turn JSON values back into the annotated type (lists -> tuples, dicts -> dataclasses)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if value is None:
        return None
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return config_from_dict(tp, value)
    if origin is tuple and isinstance(value, (list, tuple)):
        return tuple(value)
    if origin in (typing.Union, types.UnionType):
        for a in args:
            if a is type(None):
                continue
            if typing.get_origin(a) is tuple and isinstance(value, (list, tuple)):
                return tuple(value)
            if a is float and isinstance(value, int) and not isinstance(value, bool):
                return float(value)
        return value
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def config_from_dict(cls, d: dict):
    """Strict: unknown keys raise, missing keys take the defaults."""
    if not isinstance(d, dict):
        raise TypeError(f"{cls.__name__}: expected a dict, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {unknown}; known: {sorted(names)}")
    return cls(**{k: _coerce(hints[k], v) for k, v in d.items()})


def apply_overrides(cfg, overrides: dict):
    overrides = dict(overrides)
    horizon_names = {f.name for f in dataclasses.fields(Horizons)}
    h = {k: overrides.pop(k) for k in list(overrides) if k in horizon_names}
    if "horizons" in overrides:
        hv = overrides.pop("horizons")
        h = {**(config_to_dict(hv) if isinstance(hv, Horizons) else dict(hv)), **h}
    d = config_to_dict(cfg)
    unknown = sorted(set(overrides) - set(d))
    if unknown:
        raise ValueError(f"{type(cfg).__name__}: unknown override(s) {unknown}; known: {sorted(d)}")
    d.update(overrides)
    d["horizons"] = {**d["horizons"], **h}
    return config_from_dict(type(cfg), d)
