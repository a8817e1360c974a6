"""The three sinusoid tables of FlowMDM. They use DIFFERENT conventions (spec "must match" item 2-3):

- timestep table: interleaved sin/cos (even channels sin, odd cos), omega_k = exp(-ln(10000) * 2k / d);
- absolute PE (APE): concatenated [sin | cos], f_j = 10000^(-j / (d/2)), times a learned scalar;
- rotary (RPE): rotate-half over the first `rotary_dim` channels of each head, inv_freq = 10000^(-2j / rotary_dim).
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn

TIMESTEP_TABLE_ROWS = 5000


def timestep_table(dim: int, rows: int = TIMESTEP_TABLE_ROWS) -> torch.Tensor:
    """MDM's PositionalEncoding buffer, [rows, 1, dim], computed exactly as the official float32 code."""
    position = torch.arange(0, rows, dtype=torch.float).unsqueeze(1)                        # [rows, 1]
    div_term = torch.exp(torch.arange(0, dim, 2).float() * (-math.log(10000.0) / dim))     # [dim/2]
    pe = torch.zeros(rows, dim)
    pe[:, 0::2] = torch.sin(position * div_term)
    pe[:, 1::2] = torch.cos(position * div_term)
    return pe.unsqueeze(1)                                                                  # [rows, 1, dim]


class TimestepTable(nn.Module):
    """Holds `pe`; one instance is registered twice (as in the official model), so it is saved under two keys."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("pe", timestep_table(dim))                                      # [5000, 1, d]


class TimestepEmbedder(nn.Module):
    """t -> pe[t] -> Linear -> SiLU -> Linear; the raw integer t indexes the table (no rescaling)."""

    def __init__(self, dim: int, table: TimestepTable):
        super().__init__()
        self.sequence_pos_encoder = table
        self.time_embed = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.time_embed(self.sequence_pos_encoder.pe[t, 0])                           # [B] -> [B, d]


class AbsoluteSinusoid(nn.Module):
    """x-transformers' ScaledSinusoidalEmbedding: [sin(p f) | cos(p f)] * scale, scale learned (init d^-0.5)."""

    def __init__(self, dim: int, theta: float = 10000.0):
        super().__init__()
        self.scale = nn.Parameter(torch.ones(1) * dim ** -0.5)
        half = dim // 2
        self.register_buffer("inv_freq", theta ** -(torch.arange(half).float() / half), persistent=False)

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        angles = positions.to(self.inv_freq.dtype)[..., None] * self.inv_freq                 # [..., d/2]
        return torch.cat((angles.sin(), angles.cos()), dim=-1) * self.scale                 # [..., d]


class Rotary(nn.Module):
    """Rotary angles p * inv_freq, duplicated to rotary_dim (`cat(theta, theta)`); inv_freq is a saved buffer."""

    def __init__(self, rotary_dim: int, base: float = 10000.0):
        super().__init__()
        self.register_buffer("inv_freq", 1.0 / (base ** (torch.arange(0, rotary_dim, 2).float() / rotary_dim)))

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        angles = positions.to(self.inv_freq.dtype)[..., None] * self.inv_freq                 # [..., rot/2]
        return torch.cat((angles, angles), dim=-1)                                          # [..., rot]


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    """GPT-NeoX style: halves (a, b) -> (-b, a)."""
    a, b = x.chunk(2, dim=-1)
    return torch.cat((-b, a), dim=-1)


def apply_rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate the first cos.shape[-1] channels of x [B, h, T, dh]; the rest pass through unchanged."""
    width = cos.shape[-1]
    rotated, passthrough = x[..., :width], x[..., width:]
    rotated = rotated * cos + rotate_half(rotated) * sin
    return torch.cat((rotated.to(x.dtype), passthrough), dim=-1)
