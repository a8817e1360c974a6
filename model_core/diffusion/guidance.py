"""The guided denoiser: the one object a sampler calls, `x0 = denoise(x_t, t)`.

It holds everything about one composition that stays fixed over the chain (the network, its text
features and segment lengths, the guidance scale, the Blended Positional Encodings switch and the
numeric precision), so samplers stay small pure functions of (denoise, x_T, schedule), as in
k-diffusion.

BPE: early, noisy steps use absolute positions and the segment mask (each action takes shape on its
own); later steps use relative positions across segments (transitions blend). The official rule,
"relative iff t ≤ T − s", is applied to each step's ORIGINAL timestep, so a fraction s/T of the
chain carries over unchanged to any respacing.
"""
from __future__ import annotations

import contextlib
from typing import Callable, ContextManager, Protocol

import torch


class Denoiser(Protocol):
    """x_t [B, T, J] at original timestep t → predicted clean sample x̂0 [B, T, J] (x_t's dtype)."""

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor: ...


def uses_absolute(t: int, bpe_fraction: float, num_timesteps: int = 1000) -> bool:
    """Whether the step at original timestep t is an absolute (APE + segment mask) step.

    fraction f gives the official bpe_denoising_step s = round(f·T): absolute iff t > T − s.
    f = 0 → relative everywhere (s = 0); f = 1 → absolute everywhere (the official s = −1).
    """
    if not 0.0 <= bpe_fraction <= 1.0:
        raise ValueError(f"bpe_fraction must be in [0, 1], got {bpe_fraction}")
    if bpe_fraction == 1.0:
        return True
    return t > num_timesteps - round(bpe_fraction * num_timesteps)


def guided_x0(model, x_t: torch.Tensor, t: torch.Tensor, text_features: torch.Tensor,
              lengths: torch.Tensor, guidance: float, absolute: bool) -> torch.Tensor:
    """x̂0 = u + s·(c − u) with the conditional and unconditional passes in ONE forward.

    The unconditional pass is the same network with all-zero text features. s = 1 skips it,
    s = 0 runs it alone (the official wrap_model rule).
    """
    if guidance == 1.0:
        return model.predict_x0(x_t, t, text_features, lengths, absolute)
    if guidance == 0.0:
        return model.predict_x0(x_t, t, torch.zeros_like(text_features), lengths, absolute)
    both = model.predict_x0(
        torch.cat([x_t, x_t]), torch.cat([t, t]),
        torch.cat([text_features, torch.zeros_like(text_features)]),
        torch.cat([lengths, lengths]), absolute)
    cond, uncond = both.chunk(2)
    return uncond + guidance * (cond - uncond)


class GuidedDenoiser:
    """Classifier-free guided FlowMDM with the BPE switch, built once per composition.

    `model.predict_x0(x_t, t, text_features, lengths, absolute)` is the network's contract;
    `text_features` [B, S, clip_dim], `lengths` [B, S]. `autocast` wraps each network call (see
    precision.py); the result comes back in x_t's dtype, so the chain keeps its own precision.
    `final_autocast` wraps the call at `final_timestep` (the chain's last) instead: compositions run it
    in fp32, since the last x̂0 is the result and bf16's rounding of it shows as jittering feet (demo
    model, 10 steps: foot skating 0.103 m/s all bf16, 0.083 with the last call fp32, as all fp32).
    """

    def __init__(self, model, text_features: torch.Tensor, lengths: torch.Tensor, guidance: float,
                 bpe_fraction: float, num_timesteps: int = 1000,
                 autocast: Callable[[], ContextManager] = contextlib.nullcontext,
                 final_timestep: int = 0, final_autocast: Callable[[], ContextManager] | None = None):
        if not 0.0 <= bpe_fraction <= 1.0:
            raise ValueError(f"bpe_fraction must be in [0, 1], got {bpe_fraction}")
        self.model = model
        self.text_features = text_features
        self.lengths = lengths
        self.guidance = float(guidance)
        self.bpe_fraction = float(bpe_fraction)
        self.num_timesteps = int(num_timesteps)
        self.autocast = autocast
        self.final_timestep = int(final_timestep)
        self.final_autocast = final_autocast

    def is_absolute(self, t: int) -> bool:
        return uses_absolute(t, self.bpe_fraction, self.num_timesteps)

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor:
        steps = torch.full((x_t.shape[0],), int(t), dtype=torch.long, device=x_t.device)
        final = self.final_autocast is not None and int(t) == self.final_timestep
        with (self.final_autocast if final else self.autocast)():
            x0 = guided_x0(self.model, x_t, steps, self.text_features, self.lengths, self.guidance,
                           self.is_absolute(int(t)))
        return x0.to(x_t.dtype)
