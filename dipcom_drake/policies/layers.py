"""Small building blocks shared by the policies: pre-norm transformer stacks, step embedding."""

from __future__ import annotations

import math

import torch
from torch import nn


def transformer_encoder(d: int, heads: int, ff: int, dropout: float, layers: int) -> nn.TransformerEncoder:
    """Pre-norm (norm_first) GELU encoder with a final LayerNorm; inputs (B, S, d)."""
    layer = nn.TransformerEncoderLayer(d, heads, ff, dropout, activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(d), enable_nested_tensor=False)


def transformer_decoder(d: int, heads: int, ff: int, dropout: float, layers: int) -> nn.TransformerDecoder:
    """Pre-norm GELU decoder (self-attention, cross-attention, MLP) with a final LayerNorm."""
    layer = nn.TransformerDecoderLayer(d, heads, ff, dropout, activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerDecoder(layer, layers, norm=nn.LayerNorm(d))


def sinusoidal_table(n: int, d: int) -> torch.Tensor:
    """(n, d) fixed position encodings of indices 0..n-1 (Vaswani et al.): entry (p, 2i) is
    sin(p / 10000^(2i/d)) and (p, 2i+1) its cos, so every row has norm sqrt(d / 2), as large as
    a token's content, and two rows differ however the model's weights stand."""
    position = torch.arange(n, dtype=torch.float32)[:, None]
    freqs = torch.exp(-math.log(10000.0) * torch.arange(0, d, 2, dtype=torch.float32) / d)
    table = torch.zeros(n, d)
    table[:, 0::2] = torch.sin(position * freqs)
    table[:, 1::2] = torch.cos(position * freqs)[:, : d // 2]
    return table


class SinusoidalPosEmb(nn.Module):
    """Diffusion-step embedding: [sin(n w_i), cos(n w_i)], w_i = 10000^(-i / (d/2 - 1))."""

    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / max(half - 1, 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, n: torch.Tensor) -> torch.Tensor:
        x = n.float()[:, None] * self.freqs[None, :]
        return torch.cat((x.sin(), x.cos()), dim=-1)
