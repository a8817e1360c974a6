"""A small text encoder learned jointly with the bundled demo model (pretrained CLIP is not available).

It reads CLIP's BPE tokens (open_clip's tokenizer, so the same text pipeline as the official models),
hashes the 49,408 token ids into a few thousand embedding rows to stay small (the demo checkpoint
must fit 25 MB), runs a 2-layer pre-LN transformer, mean-pools the real tokens and projects to the
512-d width the denoiser's text projection expects in place of CLIP features.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import torch
import torch.nn as nn

from .clip import _check_texts, clip_tokenizer


@dataclass
class LearnedTextConfig:
    buckets: int = 4096        # embedding rows; token id → 1 + id % (buckets - 1), row 0 = padding
    dim: int = 128             # transformer width
    layers: int = 2
    heads: int = 4
    ff_size: int = 256
    context_length: int = 32   # BPE tokens incl. start/end; longer texts are cut (end token kept)
    clip_dim: int = 512        # output width, = FlowMDMConfig.clip_dim
    dropout: float = 0.1

    @classmethod
    def from_dict(cls, values: dict) -> "LearnedTextConfig":
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"Unknown learned text encoder settings {sorted(unknown)}; "
                             f"expected some of {sorted(cls.__dataclass_fields__)}.")
        return cls(**values)

    def to_dict(self) -> dict:
        return asdict(self)


class LearnedTextEncoder(nn.Module):
    """texts → [N, clip_dim] features. `forward` is differentiable; `encode` is eval-mode and cached."""

    def __init__(self, config: LearnedTextConfig | None = None):
        super().__init__()
        self.config = config = config or LearnedTextConfig()
        self.feature_dim = config.clip_dim
        self.token_embedding = nn.Embedding(config.buckets, config.dim, padding_idx=0)
        self.position_embedding = nn.Parameter(torch.zeros(config.context_length, config.dim))
        layer = nn.TransformerEncoderLayer(config.dim, config.heads, config.ff_size, config.dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.ln_final = nn.LayerNorm(config.dim)
        self.projection = nn.Linear(config.dim, config.clip_dim)
        nn.init.normal_(self.position_embedding, std=0.02)
        self._cache: dict[str, torch.Tensor] = {}

    def tokens(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """(bucket ids [N, L] long, valid [N, L] bool) on the module's device."""
        ids = clip_tokenizer()(list(texts), context_length=self.config.context_length)  # [N, L], 0-padded
        valid = torch.arange(ids.shape[1]) <= ids.argmax(dim=1, keepdim=True)  # up to the end token
        buckets = torch.where(valid, 1 + ids % (self.config.buckets - 1), 0)
        device = self.projection.weight.device
        return buckets.to(device), valid.to(device)

    def forward(self, texts: Sequence[str]) -> torch.Tensor:
        texts = _check_texts(texts)
        if torch.is_grad_enabled():
            self._cache.clear()  # the weights are about to change
        buckets, valid = self.tokens(texts)
        x = self.token_embedding(buckets) + self.position_embedding[: buckets.shape[1]]  # [N, L, dim]
        x = self.transformer(x, src_key_padding_mask=~valid)
        x = self.ln_final(x)
        weights = valid.unsqueeze(-1).to(x.dtype)
        pooled = (x * weights).sum(dim=1) / weights.sum(dim=1)  # [N, dim] mean over real tokens
        return self.projection(pooled)  # [N, clip_dim]

    @torch.no_grad()
    def encode(self, texts: Sequence[str]) -> torch.Tensor:
        """[N, clip_dim] float32 features in eval mode, cached per string until the weights change."""
        texts = _check_texts(texts)
        new = [t for t in dict.fromkeys(texts) if t not in self._cache]
        if new:
            was_training = self.training
            self.eval()
            self._cache.update(zip(new, self.forward(new).float()))
            nn.Module.train(self, was_training)  # restore the mode without clearing the cache
        return torch.stack([self._cache[t] for t in texts])

    def train(self, mode: bool = True) -> "LearnedTextEncoder":
        if mode:
            self._cache.clear()
        return super().train(mode)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        self._cache.clear()
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def _apply(self, fn, recurse=True):  # .to(device) / .half(): cached tensors would be stale
        self._cache.clear()
        return super()._apply(fn, recurse)
