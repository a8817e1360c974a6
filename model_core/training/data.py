"""Training samples and batches shared by every dataset adapter.

A sample is one multi-segment motion in normalised features with one text per segment. Batches are padded
to the longest sample (frames past sum(lengths) are padding, masked out of attention and the loss) and to
the largest segment count (zero-length segments), which `FlowMDM.forward_train` accepts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch


@dataclass
class MotionSample:
    features: torch.Tensor          # [T, J] normalised
    texts: list[str]                # one per segment
    lengths: list[int]              # frames per segment, sum == T

    def __post_init__(self) -> None:
        if len(self.texts) != len(self.lengths) or not self.lengths:
            raise ValueError(f"a training sample needs one text per segment, got {len(self.texts)} texts "
                             f"for {len(self.lengths)} segments")
        if sum(self.lengths) != self.features.shape[0]:
            raise ValueError(f"segment lengths {self.lengths} sum to {sum(self.lengths)}, but the motion has "
                             f"{self.features.shape[0]} frames")

    def window(self, start: int, frames: int) -> "MotionSample":
        """The frames [start, start + frames), keeping each segment's text on the part that remains."""
        texts, lengths, segment_start = [], [], 0
        for text, length in zip(self.texts, self.lengths):
            kept = min(segment_start + length, start + frames) - max(segment_start, start)
            if kept > 0:
                texts.append(text)
                lengths.append(kept)
            segment_start += length
        return MotionSample(self.features[start: start + frames], texts, lengths)


@dataclass
class Batch:
    features: torch.Tensor          # [B, T, J], zero on padding
    lengths: torch.Tensor           # [B, S] long, zero for absent segments
    texts: list[list[str]]          # [B][S_b]
    valid: torch.Tensor             # [B, T] bool, frames that belong to a segment

    def to(self, device: torch.device | str) -> "Batch":
        return Batch(self.features.to(device), self.lengths.to(device), self.texts, self.valid.to(device))


def collate(samples: Sequence[MotionSample]) -> Batch:
    T = max(s.features.shape[0] for s in samples)
    S = max(len(s.lengths) for s in samples)
    J = samples[0].features.shape[1]
    features = torch.zeros(len(samples), T, J)
    lengths = torch.zeros(len(samples), S, dtype=torch.long)
    valid = torch.zeros(len(samples), T, dtype=torch.bool)
    for b, s in enumerate(samples):
        n = s.features.shape[0]
        features[b, :n] = s.features
        lengths[b, : len(s.lengths)] = torch.tensor(s.lengths)
        valid[b, :n] = True
    return Batch(features, lengths, [list(s.texts) for s in samples], valid)


class MotionDataset:
    """A list of samples with length-bucketed random batches (similar lengths → little padding).

    Samples longer than `max_frames` are cut to a random window of that many frames each time they are
    drawn: the cost of a step stays bounded and long chains still teach every transition they contain.
    """

    def __init__(self, samples: Sequence[MotionSample], name: str, max_frames: int | None = None):
        if not samples:
            raise ValueError(f"the {name} dataset holds no usable samples")
        self.samples = list(samples)
        self.name = name
        self.max_frames = max_frames
        self._by_length = sorted(range(len(self.samples)), key=lambda i: self.samples[i].features.shape[0])

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def feature_dim(self) -> int:
        return self.samples[0].features.shape[1]

    def random_batch(self, batch_size: int, generator: torch.Generator) -> Batch:
        """A batch drawn from a random window of the length-sorted samples (window = 4 × batch)."""
        n = len(self._by_length)
        window = min(n, 4 * batch_size)
        start = int(torch.randint(0, n - window + 1, (1,), generator=generator))
        picks = torch.randint(start, start + window, (batch_size,), generator=generator)
        chosen = [self.samples[self._by_length[int(i)]] for i in picks]
        if self.max_frames is not None:
            chosen = [self._random_window(s, generator) for s in chosen]
        return collate(chosen)

    def _random_window(self, sample: MotionSample, generator: torch.Generator) -> MotionSample:
        excess = sample.features.shape[0] - self.max_frames
        if excess <= 0:
            return sample
        return sample.window(int(torch.randint(0, excess + 1, (1,), generator=generator)), self.max_frames)
