"""Comp-ACT configuration and presets."""

from __future__ import annotations

from dataclasses import dataclass

from dipcom_drake.policies.config import Horizons, PolicyConfig


@dataclass
class CompactConfig(PolicyConfig):
    """Comp-ACT (Kamijo et al. 2024): an ACT-style CVAE predicting pose, gripper, stiffness chunks.

    Defaults are the paper-sized model; see PRESETS.
    """

    latent_dim: int = 32  # size of the CVAE latent z
    # Inference: z ~ latent_scale * N(0, I), the CVAE's prior scaled; 0 is ACT's z = 0 (its
    # prior's mean, as deployed in the paper), 1 samples the prior. A deployment setting.
    latent_scale: float = 0.0
    n_vae_encoder_layers: int = 4  # layers of the CVAE encoder over (state, action chunk)
    kl_weight: float = 10.0  # beta: weight of the KL term
    ema_decay: float | None = None  # ACT trains without EMA

    def __post_init__(self):
        super().__post_init__()
        if self.latent_dim < 1 or self.n_vae_encoder_layers < 1:
            raise ValueError("latent_dim and n_vae_encoder_layers must be >= 1")
        if not 0.0 <= self.latent_scale <= 1.0:
            raise ValueError(f"latent_scale must be in [0, 1], got {self.latent_scale!r}")
        if self.kl_weight < 0:
            raise ValueError(f"kl_weight must be >= 0, got {self.kl_weight}")


PRESETS: dict[str, dict] = {
    # Unit tests: trains in seconds on a CPU.
    "tiny": dict(
        horizons=Horizons(To=2, Tp=8, Ta=4),
        backbone="small_cnn", small_cnn_channels=(8, 16, 16), resize_shape=(32, 32), crop_shape=(28, 28),
        spatial_softmax_num_keypoints=8, d_model=32, n_heads=2, dim_feedforward=64,
        n_encoder_layers=1, n_decoder_layers=1, n_vae_encoder_layers=1, latent_dim=8,
        dropout=0.0, actions_per_token=2, kl_weight=1.0,
        lr=1e-3, weight_decay=0.0, warmup_steps=10, batch_size=8, train_steps=200, ema_decay=None,
    ),
    # A useful policy on 2 CPU cores in about an hour.
    "cpu": dict(
        horizons=Horizons(To=2, Tp=48, Ta=24),
        backbone="small_cnn", resize_shape=(72, 72), crop_shape=(64, 64), small_cnn_activation="silu",
        spatial_softmax_num_keypoints=32, d_model=128, n_heads=4, dim_feedforward=512,
        n_encoder_layers=2, n_decoder_layers=2, n_vae_encoder_layers=2, latent_dim=32,
        dropout=0.1, actions_per_token=4, kl_weight=10.0,
        lr=3e-4, weight_decay=1e-4, warmup_steps=500, batch_size=64, train_steps=10_000, ema_decay=None,
    ),
    # Paper-sized: ResNet18 (GroupNorm), d_model 256, 4 + 4 layers, Tp 48.
    "paper": dict(
        horizons=Horizons(To=2, Tp=48, Ta=24),
        backbone="resnet18", resize_shape=(96, 96), crop_shape=(84, 84),
        spatial_softmax_num_keypoints=32, d_model=256, n_heads=4, dim_feedforward=1024,
        n_encoder_layers=4, n_decoder_layers=4, n_vae_encoder_layers=4, latent_dim=32,
        dropout=0.1, actions_per_token=1, kl_weight=10.0,
        lr=1e-4, weight_decay=1e-4, warmup_steps=1000, batch_size=64, train_steps=100_000, ema_decay=None,
    ),
}
