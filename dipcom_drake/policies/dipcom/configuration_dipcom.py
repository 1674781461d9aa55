"""DIPCOM configuration and presets."""

from __future__ import annotations

from dataclasses import dataclass

from dipcom_drake.policies.config import Horizons, PolicyConfig


@dataclass
class DipcomConfig(PolicyConfig):
    """DIPCOM: transformer encoder over observation tokens, DDIM-denoised action chunk.

    Defaults are the paper's architecture; see PRESETS for the sizes we train.
    """

    num_train_timesteps: int = 100  # diffusion steps in training (DDIM scheduler)
    num_inference_steps: int = 10  # DDIM steps per chunk at inference
    beta_schedule: str = "squaredcos_cap_v2"  # diffusers beta schedule
    # Where DDIM's inference steps sit: "trailing" starts at t = N - 1 (pure noise, as the
    # sampler's input is); diffusers' default "leading" starts at N - N / steps (alpha_bar 0.02
    # for 100 / 10), which does not match a pure-noise start.
    timestep_spacing: str = "trailing"
    clip_sample: bool = True  # clip the predicted clean chunk to [-clip_sample_range, +]
    clip_sample_range: float = 1.0  # normalized actions live in [-1, 1]
    prediction_type: str = "sample"  # "sample": predict a0 (the paper); "epsilon": the noise
    causal_attn: bool = True  # causal self-attention over the action tokens of the decoder
    # Add a projection of the mean of the conditioning tokens (diffusion step + encoded
    # observation) to every action token, as FiLM-style global conditioning does, besides the
    # cross-attention. False: conditioning by cross-attention only (checkpoints made before).
    global_cond: bool = False
    mask_loss_for_padding: bool = False  # drop padded actions from the MSE (sampler pads by copy)
    # Training: diffusion noise draws (noise, step) per encoded observation window. The image
    # encoder runs once per window and the decoder K times, so K > 1 averages the denoising
    # loss over K noise levels for less than K times the cost.
    noise_draws: int = 1
    # Inference: the sampler starts from noise of this standard deviation (1: the trained
    # distribution; below 1 the chunks concentrate on the likelier modes, a "temperature").
    # Like Ta, a deployment setting that does not change the weights.
    init_noise_scale: float = 1.0
    # Inference: keeping consecutive chunks on one plan (deployment settings too; both off is
    # the policy sampled as trained). A fresh sample per chunk may switch modes between chunks
    # (a circle drawn the other way round, a stroke begun again); these condition each chunk
    # after the first on the previous chunk's actions still to come ("the plan"):
    # warm_start s in [0, 1): the DDIM path starts at its step round(s * steps) from the plan
    # noised to that step's level (SDEdit's start; 0: from pure noise);
    warm_start: float = 0.0
    # best_of K >= 1: K chunks are drawn per query and the one closest to the plan (mean square
    # over the plan's actions, normalized action units) is kept; the first chunk: one draw.
    best_of: int = 1

    def __post_init__(self):
        super().__post_init__()
        if self.prediction_type not in ("sample", "epsilon"):
            raise ValueError(f"prediction_type must be 'sample' or 'epsilon', got {self.prediction_type!r}")
        if self.beta_schedule not in ("linear", "scaled_linear", "squaredcos_cap_v2"):
            raise ValueError(f"unknown beta_schedule {self.beta_schedule!r}")
        if self.timestep_spacing not in ("trailing", "leading", "linspace"):
            raise ValueError(f"timestep_spacing must be 'trailing', 'leading' or 'linspace', "
                             f"got {self.timestep_spacing!r}")
        if self.num_train_timesteps < 2:
            raise ValueError("num_train_timesteps must be >= 2")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be in [1, num_train_timesteps={self.num_train_timesteps}], "
                f"got {self.num_inference_steps}"
            )
        if not isinstance(self.noise_draws, int) or isinstance(self.noise_draws, bool) or self.noise_draws < 1:
            raise ValueError(f"noise_draws must be an int >= 1, got {self.noise_draws!r}")
        if not (0.0 <= self.init_noise_scale <= 1.0):
            raise ValueError(f"init_noise_scale must be in [0, 1], got {self.init_noise_scale!r}")
        if not (0.0 <= self.warm_start < 1.0):
            raise ValueError(f"warm_start must be in [0, 1), got {self.warm_start!r}")
        if not isinstance(self.best_of, int) or isinstance(self.best_of, bool) or self.best_of < 1:
            raise ValueError(f"best_of must be an int >= 1, got {self.best_of!r}")
        if self.clip_sample_range <= 0:
            raise ValueError("clip_sample_range must be > 0")


# Overrides of the DipcomConfig defaults. Each preset first resizes any camera image to a fixed
# size (a no-op for the 96x96 sim cameras), then crops.
PRESETS: dict[str, dict] = {
    # Unit tests: trains in seconds on a CPU (any image of at least 32x32 pixels).
    "tiny": dict(
        horizons=Horizons(To=2, Tp=8, Ta=4),
        backbone="small_cnn", small_cnn_channels=(8, 16, 16), resize_shape=(32, 32), crop_shape=(28, 28),
        spatial_softmax_num_keypoints=8, d_model=32, n_heads=2, dim_feedforward=64,
        n_encoder_layers=1, n_decoder_layers=1, dropout=0.0, actions_per_token=2,
        lr=1e-3, weight_decay=0.0, warmup_steps=10, batch_size=8, train_steps=200, ema_decay=0.9,
        num_inference_steps=5,
    ),
    # 2 CPU cores: 10k steps of 64 in about 30 min (in-memory batches, --bf16: 388 windows/s,
    # benchmarks/train_pipeline; with --set noise_draws=4, 267 windows/s and 4 draws each).
    "cpu": dict(
        horizons=Horizons(To=2, Tp=48, Ta=24),
        backbone="small_cnn", resize_shape=(72, 72), crop_shape=(64, 64), small_cnn_activation="silu",
        spatial_softmax_num_keypoints=32, d_model=128, n_heads=4, dim_feedforward=512,
        n_encoder_layers=2, n_decoder_layers=2, dropout=0.1, actions_per_token=4,
        lr=3e-4, weight_decay=1e-4, warmup_steps=500, batch_size=64, train_steps=10_000,
        ema_decay=0.999, num_inference_steps=10,
    ),
    # The paper: ResNet18 (GroupNorm), d_model 256, 4 + 4 layers, Tp 48; sized for GPUs.
    "paper": dict(
        horizons=Horizons(To=2, Tp=48, Ta=24),
        backbone="resnet18", resize_shape=(96, 96), crop_shape=(84, 84),
        spatial_softmax_num_keypoints=32, d_model=256, n_heads=4, dim_feedforward=1024,
        n_encoder_layers=4, n_decoder_layers=4, dropout=0.1, actions_per_token=1,
        lr=1e-4, weight_decay=1e-3, warmup_steps=1000, batch_size=64, train_steps=100_000,
        ema_decay=0.9995, num_inference_steps=10,
    ),
}
