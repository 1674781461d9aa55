"""Observation tokens shared by DIPCOM and Comp-ACT.

Per observation step (To of them) the tokens are, in this order::

    [ image(cam_1) ... image(cam_C) | wrench(arm_1) ... wrench(arm_N) | state(arm_1) ... state(arm_N)
      | prev_action(arm_1) ... prev_action(arm_N) ]

(wrench tokens only with ``use_wrench``, previous-action tokens only with ``use_prev_action``;
with ``use_contact_clock`` each state token also reads the arm's contact clock, normalized:
Linear(10 + 2, d) instead of Linear(10, d))

image tokens come from one ImageEncoder per camera; wrench (6) and state (10) tokens from one
Linear per arm. A learned embedding per (step, slot) marks time and type, plus a fixed
sinusoidal one (``fixed_position_encoding``). Output
(B, To * tokens_per_step, d_model), step-major. Inputs are the normalized batch dict.
"""

from __future__ import annotations

import torch
from torch import nn

from dipcom_drake.contact_clock import CLOCK_DIM_PER_ARM
from dipcom_drake.layout import ACTION_DIM_PER_ARM, STATE_DIM_PER_ARM, WRENCH_DIM_PER_ARM
from dipcom_drake.policies.config import PolicyConfig, PolicySpec
from dipcom_drake.policies.layers import sinusoidal_table
from dipcom_drake.policies.vision import ImageEncoder


class ObservationTokenizer(nn.Module):
    def __init__(self, config: PolicyConfig, spec: PolicySpec):
        super().__init__()
        d = config.d_model
        self.image_keys = spec.image_keys
        self.n_arms = spec.n_arms
        self.use_wrench = config.use_wrench
        self.image_encoders = nn.ModuleList(
            ImageEncoder(
                backbone=config.backbone,
                image_hw=spec.image_shape[1:],
                resize_shape=config.resize_shape,
                crop_shape=config.crop_shape,
                num_keypoints=config.spatial_softmax_num_keypoints,
                d_model=d,
                small_cnn_channels=config.small_cnn_channels,
                small_cnn_activation=config.small_cnn_activation,
            )
            for _ in spec.cameras
        )
        self.wrench_proj = nn.ModuleList(nn.Linear(WRENCH_DIM_PER_ARM, d) for _ in spec.arms) if self.use_wrench else None
        self.use_contact_clock = config.use_contact_clock
        state_in = STATE_DIM_PER_ARM + (CLOCK_DIM_PER_ARM if self.use_contact_clock else 0)
        self.state_proj = nn.ModuleList(nn.Linear(state_in, d) for _ in spec.arms)
        self.use_prev_action = config.use_prev_action
        self.prev_action_proj = nn.ModuleList(
            nn.Linear(ACTION_DIM_PER_ARM, d) for _ in spec.arms) if self.use_prev_action else None
        per_arm = 1 + int(self.use_wrench) + int(self.use_prev_action)
        self.tokens_per_step = len(spec.cameras) + per_arm * spec.n_arms
        self.n_tokens = spec.To * self.tokens_per_step
        self.pos_embed = nn.Parameter(torch.zeros(1, spec.To, self.tokens_per_step, d))
        nn.init.normal_(self.pos_embed, std=0.02)
        fixed = (sinusoidal_table(self.n_tokens, d).view(1, spec.To, self.tokens_per_step, d)
                 if config.fixed_position_encoding else torch.zeros(1, 1, 1, d))
        self.register_buffer("pos_fixed", fixed, persistent=False)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        tokens = [enc(obs[key]) for enc, key in zip(self.image_encoders, self.image_keys)]
        if self.use_wrench:
            wrench = obs["observation.wrench"].unflatten(-1, (self.n_arms, WRENCH_DIM_PER_ARM))
            tokens += [proj(wrench[..., i, :]) for i, proj in enumerate(self.wrench_proj)]
        state = obs["observation.state"].unflatten(-1, (self.n_arms, STATE_DIM_PER_ARM))
        if self.use_contact_clock:
            clock = obs["observation.contact_clock"].unflatten(-1, (self.n_arms, CLOCK_DIM_PER_ARM))
            state = torch.cat([state, clock], dim=-1)
        tokens += [proj(state[..., i, :]) for i, proj in enumerate(self.state_proj)]
        if self.use_prev_action:
            prev = obs["observation.prev_action"].unflatten(-1, (self.n_arms, ACTION_DIM_PER_ARM))
            tokens += [proj(prev[..., i, :]) for i, proj in enumerate(self.prev_action_proj)]
        x = torch.stack(tokens, dim=2) + self.pos_embed + self.pos_fixed  # (B, To, tokens_per_step, d)
        return x.flatten(1, 2)
