"""The FlowMDM sampling loop: DDPM or DDIM over a (respaced) schedule, with Blended Positional
Encodings and classifier-free guidance.

BPE: early, noisy steps use absolute positions and the segment mask (each action takes shape on its
own); later steps use relative positions across segments (transitions blend). The official rule,
"relative iff t ≤ T − s", is applied to each step's ORIGINAL timestep, so a fraction s/T of the
chain carries over unchanged to any respacing.
"""
from __future__ import annotations

import contextlib
from typing import Callable, ContextManager, Protocol

import torch

from . import diffusion
from .diffusion import Schedule


class Cancelled(Exception):
    """Raised between denoising steps when the caller's cancel token is set."""


class CancelToken(Protocol):
    def is_set(self) -> bool: ...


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


@torch.no_grad()
def sample(model, x_T: torch.Tensor, schedule: Schedule, text_features: torch.Tensor,
           lengths: torch.Tensor, guidance: float, bpe_fraction: float, *,
           method: str = "ddpm", num_timesteps: int = 1000,
           generator: torch.Generator | None = None,
           progress: Callable[[int, int], None] | None = None,
           cancel: CancelToken | None = None,
           autocast: Callable[[], ContextManager] = contextlib.nullcontext) -> torch.Tensor:
    """Denoise x_T [B, T, J] from the last step of `schedule` down to 0; returns x0 [B, T, J].

    `lengths` [B, S] frames per segment, `text_features` [B, S, clip_dim]. Step noise comes from
    `generator` (on its own device, then moved), so a seed gives the same motion on any device.
    `autocast` wraps each network call (see precision.py); the chain itself stays in x_T's dtype.
    """
    if method not in ("ddpm", "ddim"):
        raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {method!r}")
    x = x_T
    total = schedule.num_steps
    for done, index in enumerate(reversed(range(total)), start=1):
        if cancel is not None and cancel.is_set():
            raise Cancelled(f"cancelled after {done - 1} of {total} denoising steps")
        t_original = int(schedule.timesteps[index])
        t = torch.full((x.shape[0],), t_original, dtype=torch.long, device=x.device)
        absolute = uses_absolute(t_original, bpe_fraction, num_timesteps)
        with autocast():
            x0_hat = guided_x0(model, x, t, text_features, lengths, guidance, absolute)
        x0_hat = x0_hat.to(x.dtype)
        if method == "ddim":
            x = diffusion.ddim_step(schedule, x0_hat, x, index)
        elif index == 0:  # the last step adds no noise
            x = diffusion.ddpm_step(schedule, x0_hat, x, index, None)
        else:
            noise = torch.randn(x.shape, generator=generator, dtype=x.dtype,
                                device=generator.device if generator is not None else x.device)
            x = diffusion.ddpm_step(schedule, x0_hat, x, index, noise.to(x.device))
        if progress is not None:
            progress(done, total)
    return x
