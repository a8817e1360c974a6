"""Text encoders: CLIP ViT-B/32 for the official checkpoints, a small learned one for the demo model.

A checkpoint declares its encoder as `{"kind": "clip"|"learned", "config": dict, "state_dict":
dict|None, "vocabulary": [word, ...] (optional: the words of the learned encoder's training texts)}`;
`build_text_encoder` turns that back into an object with `encode(texts) -> [N, 512]`,
and `text_encoder_spec` writes it.
"""
from __future__ import annotations

import os

import torch

from .clip import ClipTextEncoder, ClipWeightsNotFound, find_clip_weights
from .learned import LearnedTextConfig, LearnedTextEncoder

__all__ = ["ClipTextEncoder", "ClipWeightsNotFound", "LearnedTextConfig", "LearnedTextEncoder",
           "build_text_encoder", "find_clip_weights", "text_encoder_spec"]

_CLIP_OPTIONS = {"hml_20_tokens", "quick_gelu"}


def build_text_encoder(spec: dict, clip_path: str | os.PathLike | None = None,
                       device: str | torch.device = "cpu") -> ClipTextEncoder | LearnedTextEncoder:
    """The encoder a checkpoint's `text_encoder` entry describes.

    "clip" is lazy: its weights file is read at the first `encode`, from `clip_path` or, when that is
    None, from $FLOWMDM_CLIP or the user cache folder (a clear error there if it is nowhere).
    """
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ValueError(f"A text encoder spec is a dict with a 'kind' ('clip' or 'learned'), got {spec!r}.")
    kind, config = spec["kind"], spec.get("config") or {}
    if kind == "clip":
        unknown = set(config) - _CLIP_OPTIONS
        if unknown:
            raise ValueError(f"Unknown CLIP text encoder settings {sorted(unknown)}; "
                             f"expected some of {sorted(_CLIP_OPTIONS)}.")
        return ClipTextEncoder(clip_path, device=device, **config)
    if kind == "learned":
        encoder = LearnedTextEncoder(LearnedTextConfig.from_dict(config))
        state = spec.get("state_dict")
        if state is not None:
            try:
                encoder.load_state_dict(state)
            except RuntimeError as error:
                raise ValueError(f"The checkpoint's learned text encoder does not match its config: {error}") from error
        vocabulary = spec.get("vocabulary")
        if vocabulary is not None:
            encoder.vocabulary = tuple(str(word) for word in vocabulary)
        return encoder.to(device).eval()
    raise ValueError(f"Unknown text encoder kind {kind!r}: expected 'clip' or 'learned'.")


def text_encoder_spec(encoder: ClipTextEncoder | LearnedTextEncoder) -> dict:
    """The checkpoint entry that `build_text_encoder` reads back (CLIP weights are never stored)."""
    if isinstance(encoder, LearnedTextEncoder):
        state = {k: v.detach().cpu() for k, v in encoder.state_dict().items()}
        spec = {"kind": "learned", "config": encoder.config.to_dict(), "state_dict": state}
        if encoder.vocabulary is not None:
            spec["vocabulary"] = sorted(encoder.vocabulary)
        return spec
    if isinstance(encoder, ClipTextEncoder):
        config = {"hml_20_tokens": encoder.hml_20_tokens, "quick_gelu": encoder.quick_gelu}
        return {"kind": "clip", "config": config, "state_dict": None}
    raise TypeError(f"Cannot describe a {type(encoder).__name__} as a text encoder spec.")
