"""Comp-ACT: ACT's CVAE with wrench tokens, predicting pose, gripper and stiffness chunks.

    training only:
    [CLS] ++ Linear(state_t) ++ Linear(groups of k actions) ──► TransformerEncoder ──► CLS
          ──► Linear ──► (mu, log var) ──► z = mu + sigma ε              (z = 0 at inference)

    [Linear(z)] ++ ObservationTokenizer(obs) ──► TransformerEncoder ──► memory
    learned queries (Tp / k) ──► TransformerDecoder (cross-attention to memory)
                             ──► Linear ──► chunk (B, Tp, Da)

Loss = L1(chunk, a0) over the unpadded actions + kl_weight * KL(q(z | s, a) || N(0, I)).
With ``relative_positions`` the chunk's positions are relative to the current tcp (as DIPCOM's).
"""

from __future__ import annotations

import torch
from torch import nn

from dipcom_drake.policies.base import ACTION_KEY, PAD_KEY, STATE_KEY, TorchPolicy
from dipcom_drake.policies.compact.configuration_compact import CompactConfig
from dipcom_drake.policies.config import PolicySpec
from dipcom_drake.policies.layers import transformer_decoder, transformer_encoder
from dipcom_drake.policies.observation import ObservationTokenizer


class CompactModel(nn.Module):
    def __init__(self, config: CompactConfig, spec: PolicySpec):
        super().__init__()
        d, k = config.d_model, config.actions_per_token
        self.k = k
        self.action_dim = spec.action_dim
        self.n_action_tokens = spec.Tp // k
        self.latent_dim = config.latent_dim
        # CVAE encoder q(z | state, actions)
        self.vae_cls = nn.Parameter(torch.zeros(1, 1, d))
        self.vae_state_in = nn.Linear(spec.state_dim, d)
        self.vae_action_in = nn.Linear(k * spec.action_dim, d)
        self.vae_pos = nn.Parameter(torch.zeros(1, 2 + self.n_action_tokens, d))
        self.vae_encoder = transformer_encoder(d, config.n_heads, config.dim_feedforward, config.dropout,
                                               config.n_vae_encoder_layers)
        self.vae_out = nn.Linear(d, 2 * config.latent_dim)
        # Policy: encoder over [z, observation tokens], decoder with learned queries
        self.tokenizer = ObservationTokenizer(config, spec)
        self.latent_in = nn.Linear(config.latent_dim, d)
        self.latent_pos = nn.Parameter(torch.zeros(1, 1, d))
        self.encoder = transformer_encoder(d, config.n_heads, config.dim_feedforward, config.dropout,
                                           config.n_encoder_layers)
        self.queries = nn.Parameter(torch.zeros(1, self.n_action_tokens, d))
        self.decoder = transformer_decoder(d, config.n_heads, config.dim_feedforward, config.dropout,
                                           config.n_decoder_layers)
        self.action_out = nn.Linear(d, k * spec.action_dim)
        for p in (self.vae_cls, self.vae_pos, self.latent_pos, self.queries):
            nn.init.normal_(p, std=0.02)

    def encode_latent(self, state: torch.Tensor, actions: torch.Tensor, is_pad: torch.Tensor):
        """Newest normalized state (B, Ds), chunk (B, Tp, Da), pad mask (B, Tp) -> mu, log var."""
        b = actions.shape[0]
        a = self.vae_action_in(actions.reshape(b, self.n_action_tokens, self.k * self.action_dim))
        x = torch.cat((self.vae_cls.expand(b, -1, -1), self.vae_state_in(state)[:, None], a), dim=1)
        token_pad = is_pad.reshape(b, self.n_action_tokens, self.k).all(dim=-1)
        key_pad = torch.cat((torch.zeros(b, 2, dtype=torch.bool, device=x.device), token_pad), dim=1)
        h = self.vae_encoder(x + self.vae_pos, src_key_padding_mask=key_pad)
        mu, log_var = self.vae_out(h[:, 0]).chunk(2, dim=-1)
        return mu, log_var

    def forward(self, obs, z: torch.Tensor) -> torch.Tensor:
        """Normalized observation window and latent (B, latent_dim) -> normalized chunk."""
        z_token = self.latent_in(z)[:, None] + self.latent_pos
        memory = self.encoder(torch.cat((z_token, self.tokenizer(obs)), dim=1))
        b = z.shape[0]
        h = self.decoder(self.queries.expand(b, -1, -1), memory)
        return self.action_out(h).reshape(b, self.n_action_tokens * self.k, self.action_dim)


class CompactPolicy(TorchPolicy):
    """Comp-ACT behind the Policy interface."""

    name = "compact"
    config_class = CompactConfig

    def __init__(self, config: CompactConfig, spec: PolicySpec, stats, preset: str | None = None):
        super().__init__(config, spec, stats, preset)
        self.model = CompactModel(config, spec)

    def compute_loss(self, batch, generator: torch.Generator | None = None):
        b = self.prepare_batch(batch)
        a0, pad = b[ACTION_KEY], b[PAD_KEY]  # relative positions with relative_positions
        mu, log_var = self.model.encode_latent(b[STATE_KEY][:, -1], a0, pad)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        z = mu + (0.5 * log_var).exp() * eps
        pred = self.model(b, z)
        valid = (~pad).unsqueeze(-1).to(pred.dtype)
        l1 = ((pred - a0).abs() * valid).sum() / (valid.sum() * pred.shape[-1]).clamp_min(1.0)
        kl = (-0.5 * (1 + log_var - mu.pow(2) - log_var.exp())).sum(dim=-1).mean()
        loss = l1 + self.config.kl_weight * kl
        return loss, {"loss": float(loss.detach()), "l1": float(l1.detach()), "kl": float(kl.detach())}

    @torch.inference_mode()
    def predict_action_chunk(self, obs, noise: torch.Tensor | None = None,
                             generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, Tp, Da) unnormalized actions with z = latent_scale * ``noise`` (B, latent_dim),
        or drawn from ``generator``; z = 0 with latent_scale 0 (ACT's inference)."""
        o = self.prepare_observation(obs)
        batch = next(iter(o.values())).shape[0]
        shape = (batch, self.config.latent_dim)
        z = torch.zeros(shape, device=self.device)
        if self.config.latent_scale > 0:
            if noise is None:
                sample_device = generator.device if generator is not None else self.device
                noise = torch.randn(shape, generator=generator, device=sample_device)
            elif tuple(noise.shape) != shape:
                raise ValueError(f"noise has shape {tuple(noise.shape)}, expected {shape}")
            z = self.config.latent_scale * noise.to(self.device, torch.float32)
        return self.finalize_actions(self.model(o, z), obs[STATE_KEY])
