"""A loaded FlowMDM model: the network, its text encoder and its feature codec, held side by side.

The three travel together (``load_model`` returns them, ``compose`` and the editing, training, bench
and evaluation code take them), but stay separate objects: the network's ``state_dict()`` and
parameters are its own, the text encoder is CLIP or the demo's learned one, and the codec is the
dataset's normalised feature space. A motion's fingerprint is the network's (identity.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from .network.config import FlowMDMConfig
from .network.denoiser import FlowMDM


@dataclass
class LoadedModel:
    network: FlowMDM
    text_encoder: Any = None  # encode(texts) -> [N, clip_dim]: ClipTextEncoder or LearnedTextEncoder
    codec: Any = None         # the dataset's FeatureCodec (motion/codecs/)

    @property
    def config(self) -> FlowMDMConfig:
        return self.network.config

    def to(self, device: str | torch.device) -> "LoadedModel":
        """Network and (a learned, nn.Module) text encoder on ``device``; CLIP places itself when it encodes."""
        self.network.to(device)
        if isinstance(self.text_encoder, torch.nn.Module):
            self.text_encoder.to(device)
        return self

    def eval(self) -> "LoadedModel":
        return self.train(False)

    def train(self, mode: bool = True) -> "LoadedModel":
        self.network.train(mode)
        if isinstance(self.text_encoder, torch.nn.Module):
            self.text_encoder.train(mode)
        return self
