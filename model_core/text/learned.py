"""A small text encoder learned jointly with the bundled demo model (pretrained CLIP is not available).

It reads CLIP's BPE tokens (open_clip's tokenizer, so the same text pipeline as the official models),
hashes the 49,408 token ids into a few thousand embedding rows to stay small (the demo checkpoint
must fit 25 MB), runs a 2-layer pre-LN transformer, mean-pools the real tokens and projects to the
512-d width the denoiser's text projection expects in place of CLIP features.

With `ngram_buckets` > 0 each token also gets the mean of its character n-grams' embeddings (the token's
text between word-boundary marks, n-grams hashed with crc32 into a table of their own, as fastText), so
"walking", "walks" and "walk" share most of their features and a word never seen in training still
lands near the seen words it shares spelling with. 0 is the first demo model's encoder, unchanged.
"""
from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from functools import lru_cache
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
    ngram_buckets: int = 0     # character n-gram rows (0 = none: token ids only, the first demo model)
    ngram_min: int = 3
    ngram_max: int = 5
    token_dropout: float = 0.0  # training only: chance a token's id row is dropped, leaving its n-grams

    @classmethod
    def from_dict(cls, values: dict) -> "LearnedTextConfig":
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"Unknown learned text encoder settings {sorted(unknown)}; "
                             f"expected some of {sorted(cls.__dataclass_fields__)}.")
        config = cls(**values)
        if config.ngram_buckets < 0 or not 1 <= config.ngram_min <= config.ngram_max:
            raise ValueError(f"Learned text encoder n-grams need ngram_buckets >= 0 and 1 <= ngram_min <= ngram_max, "
                             f"got {config.ngram_buckets}, {config.ngram_min}, {config.ngram_max}.")
        return config

    def to_dict(self) -> dict:
        return asdict(self)


def char_ngrams(token: str, low: int, high: int) -> list[str]:
    """Character n-grams of a BPE token between boundary marks: "walks</w>" -> "<wa", "wal", ..., "ks>"."""
    word = "<" + (token[:-4] + ">" if token.endswith("</w>") else token)
    return [word[i:i + n] for n in range(low, high + 1) for i in range(len(word) - n + 1)] or [word]


@lru_cache(maxsize=None)
def _token_ngram_rows(token_id: int, buckets: int, low: int, high: int) -> tuple[int, ...]:
    """Rows 1..buckets-1 of the n-grams of one token id (crc32: the same on every machine and run)."""
    token = clip_tokenizer().decoder[token_id]
    return tuple(1 + zlib.crc32(g.encode("utf-8")) % (buckets - 1) for g in char_ngrams(token, low, high))


class LearnedTextEncoder(nn.Module):
    """texts → [N, clip_dim] features. `forward` is differentiable; `encode` is eval-mode and cached."""

    def __init__(self, config: LearnedTextConfig | None = None):
        super().__init__()
        self.config = config = config or LearnedTextConfig()
        self.feature_dim = config.clip_dim
        self.token_embedding = nn.Embedding(config.buckets, config.dim, padding_idx=0)
        self.ngram_embedding = None
        if config.ngram_buckets:
            self.ngram_embedding = nn.Embedding(config.ngram_buckets, config.dim, padding_idx=0)
            # small rows: a token id never seen in training adds little noise to its n-grams' meaning
            for table in (self.token_embedding, self.ngram_embedding):
                nn.init.normal_(table.weight, std=0.02)
                table.weight.data[0].zero_()
        self.position_embedding = nn.Parameter(torch.zeros(config.context_length, config.dim))
        layer = nn.TransformerEncoderLayer(config.dim, config.heads, config.ff_size, config.dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.ln_final = nn.LayerNorm(config.dim)
        self.projection = nn.Linear(config.dim, config.clip_dim)
        nn.init.normal_(self.position_embedding, std=0.02)
        self._cache: dict[str, torch.Tensor] = {}
        self.vocabulary: tuple[str, ...] | None = None  # words of the training texts, when known

    def _ids(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        ids = clip_tokenizer()(list(texts), context_length=self.config.context_length)  # [N, L], 0-padded
        valid = torch.arange(ids.shape[1]) <= ids.argmax(dim=1, keepdim=True)  # up to the end token
        return ids, valid

    def tokens(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """(bucket ids [N, L] long, valid [N, L] bool) on the module's device."""
        ids, valid = self._ids(texts)
        buckets = torch.where(valid, 1 + ids % (self.config.buckets - 1), 0)
        device = self.projection.weight.device
        return buckets.to(device), valid.to(device)

    def ngram_rows(self, texts: Sequence[str]) -> torch.Tensor:
        """[N, L, G] n-gram rows of every token (0 = none), on the module's device."""
        cfg = self.config
        ids, valid = self._ids(texts)
        rows = [[_token_ngram_rows(int(i), cfg.ngram_buckets, cfg.ngram_min, cfg.ngram_max) if v else ()
                 for i, v in zip(line.tolist(), mask.tolist())] for line, mask in zip(ids, valid)]
        width = max(len(r) for line in rows for r in line)
        table = torch.zeros(ids.shape + (width,), dtype=torch.long)
        for n, line in enumerate(rows):
            for position, token_rows in enumerate(line):
                table[n, position, : len(token_rows)] = torch.tensor(token_rows, dtype=torch.long)
        return table.to(self.projection.weight.device)

    def embed(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """(token features [N, L, dim] before the transformer, valid [N, L])."""
        buckets, valid = self.tokens(texts)
        x = self.token_embedding(buckets)
        if self.ngram_embedding is not None:
            if self.training and self.config.token_dropout > 0:
                keep = torch.rand(buckets.shape, device=x.device) >= self.config.token_dropout
                x = x * keep[..., None].to(x.dtype)
            rows = self.ngram_rows(texts)
            present = (rows > 0).to(x.dtype)[..., None]                               # [N, L, G, 1]
            grams = (self.ngram_embedding(rows) * present).sum(dim=2) / present.sum(dim=2).clamp_min(1)
            x = x + grams
        return x + self.position_embedding[: buckets.shape[1]], valid

    def forward(self, texts: Sequence[str]) -> torch.Tensor:
        texts = _check_texts(texts)
        if torch.is_grad_enabled():
            self._cache.clear()  # the weights are about to change
        x, valid = self.embed(texts)  # [N, L, dim]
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
            # one text at a time: a batched product may sum in another order, and a text's features must
            # not depend on which other texts were encoded beside it (farm workers vs one batch process)
            self._cache.update((text, self.forward([text])[0].float()) for text in new)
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
