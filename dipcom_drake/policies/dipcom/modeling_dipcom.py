"""DIPCOM: a transformer diffusion policy predicting pose, gripper and stiffness chunks.

    obs window ──► ObservationTokenizer ──► TransformerEncoder ──► memory (B, S, d)   once per chunk
                                                                     │
    diffusion step n ──► sinusoidal + MLP ──► [time token] ++ memory ┘ (cross-attention)
    noisy chunk a^n (B, Tp, Da) ──► groups of k actions ──► Linear ──► + position (learned + sinusoidal)
                                 ──► TransformerDecoder (causal self-attn, cross-attn)
                                 ──► Linear ──► â0 (prediction_type "sample") or ε̂ ("epsilon")

Training: a0 is the normalized chunk, n ~ U{0..N-1}, a^n = add_noise(a0, ε, n); loss =
MSE(â0, a0) (the paper) or MSE(ε̂, ε); with ``noise_draws`` K > 1 each encoded window is
denoised at K independent (ε, n), averaged. Inference: DDIM (diffusers) from Gaussian noise with
``num_inference_steps`` steps; the encoder runs once per chunk, only the decoder per step.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn

from dipcom_drake.policies.base import ACTION_KEY, PAD_KEY, STATE_KEY, TorchPolicy
from dipcom_drake.policies.config import PolicySpec
from dipcom_drake.policies.dipcom.configuration_dipcom import DipcomConfig
from dipcom_drake.policies.layers import (
    SinusoidalPosEmb, sinusoidal_table, transformer_decoder, transformer_encoder,
)
from dipcom_drake.policies.observation import ObservationTokenizer


class DipcomModel(nn.Module):
    """The network: ``encode(obs) -> memory`` and ``denoise(a^n, n, memory) -> prediction``."""

    def __init__(self, config: DipcomConfig, spec: PolicySpec):
        super().__init__()
        d, k = config.d_model, config.actions_per_token
        self.k = k
        self.action_dim = spec.action_dim
        self.n_action_tokens = spec.Tp // k
        self.tokenizer = ObservationTokenizer(config, spec)
        self.encoder = transformer_encoder(d, config.n_heads, config.dim_feedforward, config.dropout,
                                           config.n_encoder_layers)
        self.time_embed = nn.Sequential(SinusoidalPosEmb(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        self.action_in = nn.Linear(k * spec.action_dim, d)
        self.action_pos = nn.Parameter(torch.zeros(1, self.n_action_tokens, d))
        self.decoder = transformer_decoder(d, config.n_heads, config.dim_feedforward, config.dropout,
                                           config.n_decoder_layers)
        self.action_out = nn.Linear(d, k * spec.action_dim)
        self.cond_in = nn.Linear(d, d) if config.global_cond else None
        mask = None
        if config.causal_attn:
            n = self.n_action_tokens
            mask = torch.triu(torch.full((n, n), float("-inf")), diagonal=1)
        self.register_buffer("causal_mask", mask, persistent=False)
        nn.init.normal_(self.action_pos, std=0.02)
        # Fixed encodings of the token index (not saved: a function of the config).
        fixed = (sinusoidal_table(self.n_action_tokens, d)[None] if config.fixed_position_encoding
                 else torch.zeros(1, 1, d))
        self.register_buffer("action_pos_fixed", fixed, persistent=False)

    def encode(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Normalized observation window -> memory (B, S, d)."""
        return self.encoder(self.tokenizer(obs))

    def denoise(self, noisy_actions: torch.Tensor, timesteps: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """(B, Tp, Da) noisy chunk, (B,) diffusion steps, memory -> (B, Tp, Da)."""
        b = noisy_actions.shape[0]
        x = self.action_in(noisy_actions.reshape(b, self.n_action_tokens, self.k * self.action_dim))
        x = x + self.action_pos + self.action_pos_fixed
        cond = torch.cat((self.time_embed(timesteps)[:, None, :], memory), dim=1)
        if self.cond_in is not None:
            x = x + self.cond_in(cond.mean(dim=1))[:, None, :]
        x = self.decoder(x, cond, tgt_mask=self.causal_mask, tgt_is_causal=self.causal_mask is not None)
        return self.action_out(x).reshape(b, self.n_action_tokens * self.k, self.action_dim)


class DipcomPolicy(TorchPolicy):
    """DIPCOM behind the Policy interface (normalization, DDIM sampling, checkpoints)."""

    name = "dipcom"
    config_class = DipcomConfig

    def __init__(self, config: DipcomConfig, spec: PolicySpec, stats, preset: str | None = None):
        super().__init__(config, spec, stats, preset)
        self.model = DipcomModel(config, spec)
        self.noise_scheduler = DDIMScheduler(
            num_train_timesteps=config.num_train_timesteps,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            prediction_type=config.prediction_type,
            timestep_spacing=config.timestep_spacing,
        )

    def set_inference_timesteps(self, steps: int, device=None) -> DDIMScheduler:
        """The scheduler set to ``steps`` DDIM steps, the first at t = N - 1 with "trailing".

        diffusers 0.43's "trailing" spacing appends a step t = -1 at some counts (29, 31, 58,
        62, 97 of 100): it would read alpha_bar[-1], so such steps are dropped."""
        scheduler = self.noise_scheduler
        scheduler.set_timesteps(int(steps), device=device)
        if bool((scheduler.timesteps < 0).any()):
            scheduler.timesteps = scheduler.timesteps[scheduler.timesteps >= 0]
        return scheduler

    def compute_loss(self, batch, generator: torch.Generator | None = None):
        """MSE of the denoiser's prediction; ``generator`` fixes the noise (validation)."""
        b = self.prepare_batch(batch)
        a0 = b[ACTION_KEY]
        memory = self.model.encode(b)  # once per window; the decoder sees K noise draws of it
        pad = b[PAD_KEY]
        draws = self.config.noise_draws
        if draws > 1:
            a0, memory, pad = (x.repeat_interleave(draws, dim=0) for x in (a0, memory, pad))
        noise = torch.randn(a0.shape, generator=generator, device=a0.device, dtype=a0.dtype)
        n = torch.randint(0, self.config.num_train_timesteps, (a0.shape[0],), generator=generator,
                          device=a0.device)
        noisy = self.noise_scheduler.add_noise(a0, noise, n)
        pred = self.model.denoise(noisy, n, memory)
        target = a0 if self.config.prediction_type == "sample" else noise
        err = F.mse_loss(pred, target, reduction="none")
        if self.config.mask_loss_for_padding:
            valid = (~pad).unsqueeze(-1).to(err.dtype)
            loss = (err * valid).sum() / (valid.sum() * err.shape[-1]).clamp_min(1.0)
        else:
            loss = err.mean()
        return loss, {"loss": float(loss.detach())}

    @property
    def uses_plan(self) -> bool:
        """Whether a query reads the previous chunk's remaining actions (``plan=``)."""
        return self.config.warm_start > 0 or self.config.best_of > 1

    @torch.inference_mode()
    def predict_action_chunk(self, obs, noise: torch.Tensor | None = None,
                             generator: torch.Generator | None = None,
                             num_inference_steps: int | None = None,
                             plan=None) -> torch.Tensor:
        """(B, Tp, Da) unnormalized actions. ``noise`` (B, Tp, Da) or ``generator`` fix the sample.

        ``plan`` (B, L, Da), unnormalized: the previous chunk's actions for this chunk's first
        L steps (None: no previous chunk). With ``warm_start`` or ``best_of`` (see the config)
        it keeps this chunk on that plan; otherwise it is ignored."""
        o = self.prepare_observation(obs)
        batch = next(iter(o.values())).shape[0]
        memory = self.model.encode(o)
        shape = (batch, self.spec.Tp, self.spec.action_dim)
        device = memory.device
        planned = plan is not None and self.uses_plan
        if planned:
            start, length, plan_norm = self._plan_in_model_units(plan, obs)
        draws = self.config.best_of if planned else 1
        if noise is None:
            sample_device = generator.device if generator is not None else device
            eps = torch.randn((batch * draws, *shape[1:]), generator=generator,
                              device=sample_device).to(device, memory.dtype)
            x = eps * self.config.init_noise_scale
        else:
            if tuple(noise.shape) != shape or draws > 1:
                raise ValueError(f"noise has shape {tuple(noise.shape)}, expected {shape}"
                                 + (" (and best_of 1)" if draws > 1 else ""))
            eps = x = noise.to(device=device, dtype=memory.dtype)
        scheduler = self.set_inference_timesteps(num_inference_steps or self.config.num_inference_steps,
                                                 device=device)
        timesteps = scheduler.timesteps
        if draws > 1:
            memory = memory.repeat_interleave(draws, dim=0)
        if planned and self.config.warm_start > 0:
            # SDEdit: the plan noised to the level of step `skip`, denoised from there.
            skip = min(int(round(self.config.warm_start * len(timesteps))), len(timesteps) - 1)
            timesteps = timesteps[skip:]
            x = scheduler.add_noise(start.repeat_interleave(draws, dim=0), eps, timesteps[:1])
        for t in timesteps:
            pred = self.model.denoise(x, t.expand(batch * draws), memory)
            x = scheduler.step(pred, t, x).prev_sample
        if draws == 1:
            return self.finalize_actions(x, obs[STATE_KEY])
        # The K executable chunks, compared with the plan in normalized action units.
        state = torch.as_tensor(obs[STATE_KEY], device=device, dtype=torch.float32)
        chunks = self.finalize_actions(x, state.repeat_interleave(draws, dim=0))
        err = (self.normalizer.normalize(ACTION_KEY, chunks[:, :length])
               - plan_norm[:, :length].repeat_interleave(draws, dim=0)).square()
        best = err.mean(dim=(1, 2)).reshape(batch, draws).argmin(dim=1)
        return chunks.reshape(batch, draws, *shape[1:])[torch.arange(batch, device=device), best]

    def _plan_in_model_units(self, plan, obs) -> tuple[torch.Tensor, int, torch.Tensor]:
        """The plan (B, L, Da) -> ((B, Tp, Da) in the model's output units, L, (B, Tp, Da)
        normalized): normalized, relative to the observation's tcp with ``relative_positions``,
        its last action repeated past L (as the dataset sampler pads a chunk's end)."""
        p = torch.as_tensor(plan, dtype=torch.float32, device=self.device)
        b, Tp, Da = next(iter(obs.values())).shape[0], self.spec.Tp, self.spec.action_dim
        if p.dim() != 3 or p.shape[0] != b or p.shape[2] != Da or not 1 <= p.shape[1]:
            raise ValueError(f"plan has shape {tuple(p.shape)}, expected ({b}, L, {Da}) with L >= 1")
        if not bool(torch.isfinite(p).all()):
            raise ValueError("plan has non-finite actions")
        length = min(int(p.shape[1]), Tp)
        p = p[:, :Tp]
        if length < Tp:
            p = torch.cat((p, p[:, -1:].expand(b, Tp - length, Da)), dim=1)
        normalized = self.normalizer.normalize(ACTION_KEY, p)
        ref = self.position_reference(obs[STATE_KEY])
        return (normalized if ref is None else normalized - ref), length, normalized
