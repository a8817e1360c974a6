"""Masked attention of FlowMDM, computed only inside the band |i - j| <= H.

Every query i may attend key j iff |i - j| <= H (inclusive, every step) and group[i] == group[j]. The group
of a frame is its segment index in absolute (APE) steps, one shared id in relative (RPE) steps, and -1 on
padding, so one rule covers the horizon window, the block-diagonal segment mask and the key padding mask.

`banded_attention` splits the queries into blocks of C frames; block b attends only to the keys
[bC - H, bC + C + H), gathered with `unfold` (memory O(T * (C + 2H)), never a T x T tensor).
`naive_attention` builds the full T x T mask: the benchmark baseline and the test reference.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .positional import apply_rotary

ATTENTION_IMPLEMENTATIONS = ("efficient", "naive")
PAD_GROUP = -1
OUTSIDE_GROUP = -2   # positions before 0 / after T-1 created by the banded layout: they only see each other


def naive_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, group: torch.Tensor,
                    horizon: int) -> torch.Tensor:
    """Reference: full [B, h, T, T] logits, masked, softmax in float32 (as the official Attend)."""
    T = q.shape[-2]                                                              # q, k, v: [B, h, T, dh]
    frames = torch.arange(T, device=q.device)
    in_window = (frames[:, None] - frames[None, :]).abs() <= horizon              # [T, T]
    same_group = group[:, :, None] == group[:, None, :]                          # [B, T, T]
    allowed = (in_window & same_group)[:, None]                                  # [B, 1, T, T]
    logits = torch.einsum("bhid,bhjd->bhij", q, k) * q.shape[-1] ** -0.5
    logits = logits.masked_fill(~allowed, -torch.finfo(logits.dtype).max)
    weights = logits.softmax(dim=-1, dtype=torch.float32).to(v.dtype)
    return torch.einsum("bhij,bhjd->bhid", weights, v)                           # [B, h, T, dh]


def banded_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, group: torch.Tensor,
                     horizon: int, block: int | None = None) -> torch.Tensor:
    """Same result as `naive_attention`, computing only a (C + 2H)-wide band of keys per block of C queries."""
    B, h, T, dh = q.shape
    H = horizon
    C = block or max(16, min(H, 64))
    n_blocks = -(-T // C)
    tail = n_blocks * C - T                                                      # queries padded to n_blocks * C
    width = C + 2 * H                                                            # keys seen by one block

    # keys/values padded by H on the left and H + tail on the right, cut into overlapping windows
    def windows(x: torch.Tensor) -> torch.Tensor:                               # [B, h, T, dh]
        x = F.pad(x, (0, 0, H, H + tail))                                        # [B, h, T + 2H + tail, dh]
        x = x.unfold(2, width, C)                                                # [B, h, nb, dh, width]
        return x.permute(0, 2, 1, 4, 3).reshape(B * n_blocks, h, width, dh)

    k_win, v_win = windows(k), windows(v)                                        # [B*nb, h, width, dh]
    q_blk = F.pad(q, (0, 0, 0, tail)).view(B, h, n_blocks, C, dh)
    q_blk = q_blk.transpose(1, 2).reshape(B * n_blocks, h, C, dh)                 # [B*nb, h, C, dh]

    group_pad = F.pad(group, (H, H + tail), value=OUTSIDE_GROUP)                      # [B, T + 2H + tail]
    key_group = group_pad.unfold(1, width, C)                                    # [B, nb, width]
    query_group = F.pad(group, (0, tail), value=OUTSIDE_GROUP).view(B, n_blocks, C)  # [B, nb, C]
    # query i (local) sits at key column i + H; the window is columns i .. i + 2H
    offset = torch.arange(width, device=q.device)[None, :] - torch.arange(C, device=q.device)[:, None]
    in_window = (offset >= 0) & (offset <= 2 * H)                                # [C, width]
    allowed = in_window & (query_group[..., :, None] == key_group[..., None, :])  # [B, nb, C, width]
    allowed = allowed.reshape(B * n_blocks, 1, C, width)

    out = F.scaled_dot_product_attention(q_blk, k_win, v_win, attn_mask=allowed, scale=dh ** -0.5)
    out = out.view(B, n_blocks, h, C, dh).transpose(1, 2).reshape(B, h, n_blocks * C, dh)
    return out[:, :, :T]                                                         # [B, h, T, dh]


class PoseCentricAttention(nn.Module):
    """PCCAT: the query sees the motion and the condition (Linear(cat[LN(x), cond])); keys/values the motion only.

    Attribute names reproduce the official keys `...layers.{2i}.1.{custom_query_fn,to_q,to_k,to_v,to_out}`.
    """

    def __init__(self, dim: int, heads: int, dim_head: int):
        super().__init__()
        inner = heads * dim_head
        self.heads = heads
        self.custom_query_fn = nn.Linear(2 * dim, dim)
        self.to_q = nn.Linear(dim, inner, bias=False)
        self.to_k = nn.Linear(dim, inner, bias=False)
        self.to_v = nn.Linear(dim, inner, bias=False)
        self.to_out = nn.Linear(inner, dim, bias=False)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, rotary: tuple[torch.Tensor, torch.Tensor] | None,
                group: torch.Tensor, horizon: int, implementation: str = "efficient") -> torch.Tensor:
        """x: [B, T, d] (pre-normed), cond: [B, T, d], rotary: (cos, sin) [B, 1, T, rot] or None, group: [B, T]."""
        B, T, _ = x.shape

        def split_heads(t: torch.Tensor) -> torch.Tensor:                        # [B, T, h*dh] -> [B, h, T, dh]
            return t.view(B, T, self.heads, -1).transpose(1, 2)

        q = split_heads(self.to_q(self.custom_query_fn(torch.cat((x, cond.to(x.dtype)), dim=-1))))
        k, v = split_heads(self.to_k(x)), split_heads(self.to_v(x))
        if rotary is not None:                                                   # q and k only, never v
            q, k = apply_rotary(q, *rotary), apply_rotary(k, *rotary)
        if implementation == "efficient":
            out = banded_attention(q, k, v, group, horizon)
        elif implementation == "naive":
            out = naive_attention(q, k, v, group, horizon)
        else:
            raise ValueError(f"attention must be one of {ATTENTION_IMPLEMENTATIONS}, got {implementation!r}")
        out = self.to_out(out.transpose(1, 2).reshape(B, T, -1))                 # [B, T, d]
        return out.masked_fill((group == PAD_GROUP)[..., None], 0.0)            # padded frames output 0
