"""Samplers as small pure functions of (denoise, x_T, schedule), k-diffusion style.

`denoise(x_t, t)` answers the clean-sample prediction at ORIGINAL timestep t (see guidance.py); a
sampler only walks the (respaced) chain. Wrappers change what the denoiser answers without the
samplers knowing: `cancellable` stops between steps, inpainting.py overwrites known features.
"""
from __future__ import annotations

from typing import Callable, Protocol

import torch

from . import diffusion
from .diffusion import Schedule
from .guidance import Denoiser

Callback = Callable[[int, int], None]   # (steps done, total), after every step
NoiseSampler = Callable[[torch.Tensor], torch.Tensor]   # x → fresh N(0, 1) noise shaped like x


class Cancelled(Exception):
    """Raised between denoising steps when the caller's cancel token is set."""


class CancelToken(Protocol):
    def is_set(self) -> bool: ...


def cancellable(denoise: Denoiser, cancel: CancelToken | None, total: int) -> Denoiser:
    """`denoise` that raises Cancelled before a network call once `cancel` is set."""
    if cancel is None:
        return denoise
    done = 0

    def checked(x_t: torch.Tensor, t: int) -> torch.Tensor:
        nonlocal done
        if cancel.is_set():
            raise Cancelled(f"cancelled after {done} of {total} denoising steps")
        done += 1
        return denoise(x_t, t)

    return checked


def default_noise_sampler(generator: torch.Generator | None) -> NoiseSampler:
    """Noise drawn on the generator's own device, then moved: a seed gives the same motion anywhere."""
    def noise(x: torch.Tensor) -> torch.Tensor:
        device = generator.device if generator is not None else x.device
        return torch.randn(x.shape, generator=generator, dtype=x.dtype, device=device).to(x.device)
    return noise


@torch.no_grad()
def sample_ddpm(denoise: Denoiser, x_T: torch.Tensor, schedule: Schedule,
                generator: torch.Generator | None = None, callback: Callback | None = None,
                noise_sampler: NoiseSampler | None = None) -> torch.Tensor:
    """Ancestral DDPM from the last step of `schedule` down to 0; x_T [B, T, J] → x0 [B, T, J]."""
    noise = noise_sampler or default_noise_sampler(generator)
    x, total = x_T, schedule.num_steps
    for done, index in enumerate(reversed(range(total)), start=1):
        x0_hat = denoise(x, int(schedule.timesteps[index]))
        x = diffusion.ddpm_step(schedule, x0_hat, x, index, None if index == 0 else noise(x))
        if callback is not None:
            callback(done, total)
    return x


@torch.no_grad()
def sample_ddim(denoise: Denoiser, x_T: torch.Tensor, schedule: Schedule,
                generator: torch.Generator | None = None, callback: Callback | None = None,
                noise_sampler: NoiseSampler | None = None) -> torch.Tensor:
    """Deterministic DDIM (eta = 0): the seed matters only through x_T, so no noise is drawn."""
    del generator, noise_sampler  # same signature as sample_ddpm; eta = 0 draws nothing
    x, total = x_T, schedule.num_steps
    for done, index in enumerate(reversed(range(total)), start=1):
        x0_hat = denoise(x, int(schedule.timesteps[index]))
        x = diffusion.ddim_step(schedule, x0_hat, x, index)
        if callback is not None:
            callback(done, total)
    return x


SAMPLERS: dict[str, Callable[..., torch.Tensor]] = {"ddpm": sample_ddpm, "ddim": sample_ddim}


def sampler_named(name: str) -> Callable[..., torch.Tensor]:
    if name not in SAMPLERS:
        raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {name!r}")
    return SAMPLERS[name]
