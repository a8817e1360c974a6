"""The denoiser network: FlowMDM's transformer (denoiser.py) with its attention (attention.py) and
positional encodings (positional.py), its hyper-parameters (config.py), the bf16 preparation
(fast_bf16.py) and the choice of precision (precision.py)."""
