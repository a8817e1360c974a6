"""The codec contract every motion representation meets, so callers never ask which one they hold.

A codec turns normalised model features [..., T, J] into a motion (joint positions, local rotations
and root translation in the Z-up world) and carries what the rest of the engine needs to know about
its channels: `kind` (the dataset family), `feature_dim`, `fps` and `root_channels` (the leading
channels that say where the body goes and faces).
"""
from __future__ import annotations

import torch
from torch import Tensor


class FeatureCodec:
    kind: str
    feature_dim: int
    fps: float
    root_channels: int
    std_epsilon: float = 0.0  # added to std before dividing (Babel's TEACH normalisation adds 1e-12)
    mean: Tensor
    std: Tensor

    def check_features(self, features: Tensor, what: str) -> None:
        raise NotImplementedError

    def _stats_like(self, features: Tensor) -> tuple[Tensor, Tensor]:
        return self.mean.to(features.device, features.dtype), self.std.to(features.device, features.dtype)

    def normalize(self, features: Tensor) -> Tensor:
        features = torch.as_tensor(features)
        self.check_features(features, f"{type(self).__name__}.normalize")
        mean, std = self._stats_like(features)
        return (features - mean) / (std + self.std_epsilon) if self.std_epsilon else (features - mean) / std

    def denormalize(self, features: Tensor) -> Tensor:
        features = torch.as_tensor(features)
        self.check_features(features, f"{type(self).__name__}.denormalize")
        mean, std = self._stats_like(features)
        return features * std + mean

    def to_motion(self, features: Tensor, skeleton) -> tuple[Tensor, Tensor, Tensor]:
        """Normalised [T, J] → (joints [T, 22, 3], rotations [T, 22, 3, 3], translation [T, 3]), Z-up,
        with `skeleton`'s bone lengths."""
        raise NotImplementedError
