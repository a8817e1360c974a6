"""Diffusion: noise schedules and the chain schedule (schedules.py), the guided denoiser answering
``x0 = denoise(x, t)`` (guidance.py), the samplers as pure functions (sampler.py), and inpainting as a
wrapper around the denoiser (inpainting.py)."""
