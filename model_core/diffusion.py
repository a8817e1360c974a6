"""Gaussian diffusion for FlowMDM, as small pure functions (k-diffusion style).

The official model uses guided-diffusion's cosine schedule, x0 prediction and the FIXED_SMALL
posterior variance, always with 1000 ancestral steps. Respacing ("N" even spacing for DDPM,
"ddimN" strided for DDIM) lets the same network sample with fewer steps: each kept step carries its
ORIGINAL timestep, which is what the network and the BPE switch see.

All schedule arrays are float64 (as guided-diffusion); a step casts its coefficients to the sample's
dtype before use, like guided-diffusion's `_extract_into_tensor`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import torch

MAX_BETA = 0.999


def cosine_alpha_bar(tau: float) -> float:
    """ᾱ(τ) of the cosine schedule (Nichol & Dhariwal), τ in [0, 1]."""
    return math.cos((tau + 0.008) / 1.008 * math.pi / 2) ** 2


def cosine_betas(num_steps: int = 1000, max_beta: float = MAX_BETA) -> torch.Tensor:
    """β_i = min(1 − ᾱ((i+1)/N) / ᾱ(i/N), max_beta), float64 [N]."""
    betas = [
        min(1.0 - cosine_alpha_bar((i + 1) / num_steps) / cosine_alpha_bar(i / num_steps), max_beta)
        for i in range(num_steps)
    ]
    return torch.tensor(betas, dtype=torch.float64)


@dataclass(frozen=True)
class Schedule:
    """Everything a sampling step needs, indexed by the (respaced) step index i.

    `timesteps[i]` is the original timestep of step i (identity for the full chain); the network
    and the BPE switch receive it. Index 0 is the last, noise-free step. `num_timesteps` is the
    length of the chain the network was trained on (the BPE switch is a fraction of it).
    """

    num_timesteps: int  # training chain length T (1000 for the official models)
    timesteps: torch.Tensor  # long [N]
    betas: torch.Tensor  # float64 [N]
    alphas_cumprod: torch.Tensor  # ᾱ_i
    alphas_cumprod_prev: torch.Tensor  # ᾱ_{i−1}, with ᾱ_{−1} = 1
    posterior_mean_coef1: torch.Tensor  # multiplies x̂0
    posterior_mean_coef2: torch.Tensor  # multiplies x_t
    posterior_variance: torch.Tensor
    posterior_log_variance_clipped: torch.Tensor  # index 0 replaced by index 1 (variance 0 there)

    @property
    def num_steps(self) -> int:
        return len(self.betas)


def schedule_from_betas(betas: torch.Tensor, timesteps: torch.Tensor | None = None,
                        num_timesteps: int | None = None) -> Schedule:
    """The DDPM posterior q(x_{t−1} | x_t, x0) coefficients for a β sequence (guided-diffusion).

    Without `timesteps` the β sequence is the full training chain (num_timesteps = len(betas)).
    """
    betas = betas.to(torch.float64)
    if timesteps is None:
        timesteps = torch.arange(len(betas))
    if num_timesteps is None:
        num_timesteps = len(betas)
    alphas = 1.0 - betas
    alphas_cumprod = torch.cumprod(alphas, dim=0)
    alphas_cumprod_prev = torch.cat([torch.ones(1, dtype=torch.float64), alphas_cumprod[:-1]])
    posterior_variance = betas * (1.0 - alphas_cumprod_prev) / (1.0 - alphas_cumprod)
    log_variance_clipped = torch.log(torch.cat([posterior_variance[1:2], posterior_variance[1:]]))
    return Schedule(
        num_timesteps=int(num_timesteps),
        timesteps=timesteps.to(torch.long),
        betas=betas,
        alphas_cumprod=alphas_cumprod,
        alphas_cumprod_prev=alphas_cumprod_prev,
        posterior_mean_coef1=betas * torch.sqrt(alphas_cumprod_prev) / (1.0 - alphas_cumprod),
        posterior_mean_coef2=(1.0 - alphas_cumprod_prev) * torch.sqrt(alphas) / (1.0 - alphas_cumprod),
        posterior_variance=posterior_variance,
        posterior_log_variance_clipped=log_variance_clipped,
    )


def kept_timesteps(num_timesteps: int, spec: int | str) -> list[int]:
    """Which original timesteps a respaced chain keeps, ascending (guided-diffusion space_timesteps).

    `spec` = N (int or "N"): N steps evenly spaced over [0, num_timesteps − 1], both ends included.
    `spec` = "ddimN": the stride-k grid 0, k, 2k, … with exactly N steps (ValueError if none exists).
    """
    if isinstance(spec, str) and spec.startswith("ddim"):
        count = int(spec[len("ddim"):])
        for stride in range(1, num_timesteps):
            if len(range(0, num_timesteps, stride)) == count:
                return list(range(0, num_timesteps, stride))
        raise ValueError(f"no integer stride gives exactly {count} DDIM steps out of {num_timesteps}")
    count = int(spec)
    if not 1 <= count <= num_timesteps:
        raise ValueError(f"steps must be between 1 and {num_timesteps}, got {count}")
    if count == 1:
        return [0]
    # Accumulate the stride in a float as guided-diffusion does: at exact .5 ties, k * stride and the
    # running sum round differently (e.g. 21 steps keep 499, not 500).
    stride, position, kept = (num_timesteps - 1) / (count - 1), 0.0, []
    for _ in range(count):
        kept.append(round(position))
        position += stride
    return kept


def respace(alphas_cumprod: torch.Tensor, spec: int | str) -> Schedule:
    """A shorter chain over the kept timesteps, with β_i = 1 − ᾱ_{t_i} / ᾱ_{t_{i−1}}.

    Its ᾱ at each kept step equals the original ᾱ at that timestep, so the network sees the noise
    level it was trained for. Keeping all timesteps reproduces the official (SpacedDiffusion) chain.
    """
    kept = kept_timesteps(len(alphas_cumprod), spec)
    kept_set = set(kept)
    betas, last = [], 1.0
    for t, alpha_bar in enumerate(alphas_cumprod.tolist()):
        if t in kept_set:
            betas.append(1.0 - alpha_bar / last)
            last = alpha_bar
    return schedule_from_betas(torch.tensor(betas, dtype=torch.float64), torch.tensor(kept),
                               num_timesteps=len(alphas_cumprod))


def official_schedule(spec: int | str = 1000, num_timesteps: int = 1000) -> Schedule:
    """The cosine chain the official model was trained on, respaced to `spec` steps."""
    full = schedule_from_betas(cosine_betas(num_timesteps))
    return respace(full.alphas_cumprod, spec)


@lru_cache(maxsize=16)
def chain_schedule(steps: int, sampler: str, num_timesteps: int = 1000) -> Schedule:
    """The chain a sampler runs: DDIM takes guided-diffusion's strided "ddimN" grid when one exists,
    otherwise (and for DDPM) N evenly spaced steps."""
    if sampler == "ddim":
        try:
            return official_schedule(f"ddim{steps}", num_timesteps)
        except ValueError:
            pass
    return official_schedule(steps, num_timesteps)


def _coef(values: torch.Tensor, index: int, like: torch.Tensor) -> torch.Tensor:
    return values[index].to(dtype=like.dtype, device=like.device)


def ddpm_step(schedule: Schedule, x0_hat: torch.Tensor, x_t: torch.Tensor, index: int,
              noise: torch.Tensor | None) -> torch.Tensor:
    """Ancestral step x_t → x_{t−1} from the predicted clean sample: posterior mean + σ·ε.

    Index 0 (the last step) returns the mean; `noise` may be None there.
    """
    mean = _coef(schedule.posterior_mean_coef1, index, x_t) * x0_hat \
        + _coef(schedule.posterior_mean_coef2, index, x_t) * x_t
    if index == 0:
        return mean
    sigma = torch.exp(0.5 * _coef(schedule.posterior_log_variance_clipped, index, x_t))
    return mean + sigma * noise


def ddim_step(schedule: Schedule, x0_hat: torch.Tensor, x_t: torch.Tensor, index: int,
              noise: torch.Tensor | None = None, eta: float = 0.0) -> torch.Tensor:
    """DDIM step (Song et al.); eta=0 is deterministic, eta=1 is the DDPM posterior."""
    alpha_bar = schedule.alphas_cumprod[index]
    alpha_bar_prev = schedule.alphas_cumprod_prev[index]
    eps = (torch.sqrt(1.0 / alpha_bar).to(x_t) * x_t - x0_hat) / torch.sqrt(1.0 / alpha_bar - 1.0).to(x_t)
    sigma = eta * torch.sqrt((1 - alpha_bar_prev) / (1 - alpha_bar)) * torch.sqrt(1 - alpha_bar / alpha_bar_prev)
    direction = torch.sqrt(1 - alpha_bar_prev - sigma ** 2).to(x_t)
    sample = x0_hat * torch.sqrt(alpha_bar_prev).to(x_t) + direction * eps
    if index == 0 or eta == 0.0:
        return sample
    if noise is None:
        raise ValueError("ddim_step with eta > 0 needs noise")
    return sample + sigma.to(x_t) * noise


def q_sample(schedule: Schedule, x0: torch.Tensor, index: int | torch.Tensor,
             noise: torch.Tensor) -> torch.Tensor:
    """Forward process x_t = √ᾱ·x0 + √(1−ᾱ)·ε; `index` is one step or one per batch element [B]."""
    alpha_bar = schedule.alphas_cumprod[torch.as_tensor(index).cpu()]
    alpha_bar = alpha_bar.reshape(alpha_bar.shape + (1,) * (x0.dim() - alpha_bar.dim()))
    return torch.sqrt(alpha_bar).to(x0) * x0 + torch.sqrt(1 - alpha_bar).to(x0) * noise
