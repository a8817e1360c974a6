import math

import pytest
import torch

from model_core.diffusion import schedules as diffusion


def test_cosine_betas_follow_the_alpha_bar_ratio_and_clip_at_0999():
    betas = diffusion.cosine_betas(1000)
    assert betas.dtype == torch.float64 and betas.shape == (1000,)
    # ᾱ(τ) = cos²((τ + 0.008)/1.008 · π/2), β_i = 1 − ᾱ((i+1)/T)/ᾱ(i/T)
    a0 = math.cos(0.008 / 1.008 * math.pi / 2) ** 2
    a1 = math.cos((0.001 + 0.008) / 1.008 * math.pi / 2) ** 2
    assert betas[0].item() == pytest.approx(1 - a1 / a0, rel=1e-12)
    assert betas[0].item() == pytest.approx(4.1294e-05, rel=1e-3)
    assert betas[-1].item() == 0.999  # ᾱ(1) = 0 would give β = 1
    assert (betas[:-1] < 0.999).all() and (betas[1:] >= betas[:-1]).all()


def test_alphas_cumprod_match_the_continuous_cosine_curve():
    schedule = diffusion.schedule_from_betas(diffusion.cosine_betas(1000))
    a0 = diffusion.cosine_alpha_bar(0.0)
    for t in (0, 10, 500, 900, 998):
        assert schedule.alphas_cumprod[t].item() == pytest.approx(
            diffusion.cosine_alpha_bar((t + 1) / 1000) / a0, rel=1e-9)


def test_posterior_coefficients_and_clipped_log_variance():
    schedule = diffusion.schedule_from_betas(diffusion.cosine_betas(1000))
    ab, ab_prev, beta = schedule.alphas_cumprod, schedule.alphas_cumprod_prev, schedule.betas
    assert ab_prev[0] == 1.0 and schedule.posterior_variance[0] == 0.0
    t = 400
    assert schedule.posterior_mean_coef1[t] == pytest.approx(
        beta[t] * math.sqrt(ab_prev[t]) / (1 - ab[t]), rel=1e-12)
    assert schedule.posterior_mean_coef2[t] == pytest.approx(
        (1 - ab_prev[t]) * math.sqrt(1 - beta[t]) / (1 - ab[t]), rel=1e-12)
    logvar = schedule.posterior_log_variance_clipped
    assert torch.isfinite(logvar).all()
    assert logvar[0] == logvar[1] == math.log(schedule.posterior_variance[1])
    # The posterior mean of the true x0 and its noised x_t equals the mean of q(x_{t-1} | x0):
    # μ̃ is an interpolation whose weights add up to √ᾱ_{t−1} when x_t = √ᾱ_t x0 (no noise).
    lhs = schedule.posterior_mean_coef1[t] + schedule.posterior_mean_coef2[t] * math.sqrt(ab[t])
    assert lhs.item() == pytest.approx(math.sqrt(ab_prev[t]), rel=1e-12)


def test_kept_timesteps_even_and_ddim_spacing():
    assert diffusion.kept_timesteps(1000, 1000) == list(range(1000))
    even50 = diffusion.kept_timesteps(1000, 50)
    assert len(even50) == 50 and even50[0] == 0 and even50[-1] == 999
    assert even50[1] == 20 and even50[2] == 41  # round(k · 999/49)
    assert diffusion.kept_timesteps(1000, "50") == even50
    assert diffusion.kept_timesteps(1000, "ddim50") == list(range(0, 1000, 20))
    assert diffusion.kept_timesteps(1000, "ddim1000") == list(range(1000))
    with pytest.raises(ValueError, match="DDIM"):
        diffusion.kept_timesteps(1000, "ddim999")
    with pytest.raises(ValueError, match="between 1 and 1000"):
        diffusion.kept_timesteps(1000, 0)


def test_respaced_chain_keeps_the_original_noise_levels():
    full = diffusion.schedule_from_betas(diffusion.cosine_betas(1000))
    short = diffusion.respace(full.alphas_cumprod, 50)
    assert short.num_steps == 50
    assert torch.allclose(short.alphas_cumprod, full.alphas_cumprod[short.timesteps], rtol=1e-10, atol=0)
    assert torch.equal(short.timesteps, torch.tensor(diffusion.kept_timesteps(1000, 50)))


def test_1000_step_respacing_equals_the_exact_ddpm():
    exact = diffusion.schedule_from_betas(diffusion.cosine_betas(1000))
    spaced = diffusion.official_schedule(1000)
    assert torch.equal(spaced.timesteps, torch.arange(1000))
    for name in ("betas", "alphas_cumprod", "posterior_mean_coef1", "posterior_mean_coef2",
                 "posterior_variance", "posterior_log_variance_clipped"):
        a, b = getattr(exact, name), getattr(spaced, name)
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-300), name
        assert torch.equal(a.float(), b.float()), name  # identical once cast to the sample dtype

    # The same noise gives the same trajectory under both chains (fake x0 predictor).
    def x0_predictor(x, t):
        return torch.tanh(x) * (1 - t / 1000)

    generator = torch.Generator().manual_seed(3)
    x_exact = x_spaced = torch.randn(2, 7, 5, generator=generator)
    for index in reversed(range(1000)):
        noise = torch.randn(2, 7, 5, generator=generator)
        x_exact = diffusion.ddpm_step(exact, x0_predictor(x_exact, index), x_exact, index, noise)
        t = int(spaced.timesteps[index])
        x_spaced = diffusion.ddpm_step(spaced, x0_predictor(x_spaced, t), x_spaced, index, noise)
    assert torch.equal(x_exact, x_spaced)


def test_ddpm_step_without_noise_at_index_zero_and_with_sigma_elsewhere():
    schedule = diffusion.official_schedule(1000)
    x0, x_t = torch.zeros(3), torch.zeros(3)
    noise = torch.ones(3)
    assert torch.equal(diffusion.ddpm_step(schedule, x0, x_t, 0, noise), torch.zeros(3))
    sigma = math.sqrt(schedule.posterior_variance[500].item())
    assert diffusion.ddpm_step(schedule, x0, x_t, 500, noise)[0].item() == pytest.approx(sigma, rel=1e-5)


def test_ddim_eta0_is_exact_when_the_prediction_is_right():
    schedule = diffusion.official_schedule("ddim50")
    generator = torch.Generator().manual_seed(0)
    x0 = torch.randn(4, 6, generator=generator, dtype=torch.float64)
    eps = torch.randn(4, 6, generator=generator, dtype=torch.float64)
    for index in (49, 30, 1):
        x_t = diffusion.q_sample(schedule, x0, index, eps)
        x_prev = diffusion.ddim_step(schedule, x0, x_t, index)
        expected = diffusion.q_sample(schedule, x0, index - 1, eps)
        assert torch.allclose(x_prev, expected, atol=1e-10)
    assert torch.allclose(diffusion.ddim_step(schedule, x0, diffusion.q_sample(schedule, x0, 0, eps), 0), x0)


def test_ddim_with_eta1_is_the_ddpm_posterior_step():
    schedule = diffusion.official_schedule(1000)
    generator = torch.Generator().manual_seed(1)
    x0_hat = torch.randn(8, generator=generator, dtype=torch.float64)
    x_t = torch.randn(8, generator=generator, dtype=torch.float64)
    noise = torch.randn(8, generator=generator, dtype=torch.float64)
    for index in (999, 500, 3, 0):
        ddim = diffusion.ddim_step(schedule, x0_hat, x_t, index, noise, eta=1.0)
        ddpm = diffusion.ddpm_step(schedule, x0_hat, x_t, index, noise)
        assert torch.allclose(ddim, ddpm, rtol=1e-7, atol=1e-9), index


def test_q_sample_accepts_one_index_per_batch_element():
    schedule = diffusion.official_schedule(1000)
    x0, noise = torch.ones(2, 3, 4), torch.zeros(2, 3, 4)
    x_t = diffusion.q_sample(schedule, x0, torch.tensor([0, 999]), noise)
    assert x_t[0, 0, 0].item() == pytest.approx(math.sqrt(schedule.alphas_cumprod[0]), rel=1e-6)
    assert x_t[1, 0, 0].item() == pytest.approx(math.sqrt(schedule.alphas_cumprod[999]), rel=1e-6, abs=1e-12)


def test_respacing_rounds_like_guided_diffusion_at_half_ties():
    """guided-diffusion sums the float stride; at .5 ties that differs from round(k * stride)."""
    kept_timesteps = diffusion.kept_timesteps
    assert kept_timesteps(1000, 21)[10] == 499
    assert kept_timesteps(1000, 31)[15] == 500
    assert kept_timesteps(1000, 50) == [round(k * 999 / 49) for k in range(50)]
