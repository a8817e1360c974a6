"""Model and sampling options shared by `python -m model_core compose` and the headless Blender batch,
so both commands spell and explain them the same way. argparse only: importing this loads no torch."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_sampling_arguments(parser: argparse.ArgumentParser, seed: int, device: str) -> None:
    """--checkpoint --clip --steps --guidance --bpe-fraction --seed --device (seed/device defaults differ)."""
    parser.add_argument("--checkpoint", type=Path, help="official model*.pt (args.json beside it) or a checkpoint "
                        "trained by this project (default: the bundled demo model)")
    parser.add_argument("--clip", type=Path, help="CLIP ViT-B/32 weights file (official checkpoints)")
    parser.add_argument("--steps", type=int, help="denoising steps (1000 = the paper's chain; default: the "
                        "model's own, 50 for official checkpoints, fewer where a checkpoint stores a measured "
                        "default such as the bundled demo model)")
    parser.add_argument("--guidance", type=float, help="classifier-free guidance scale (default: the model's)")
    parser.add_argument("--bpe-fraction", type=float, help="share of the chain denoised with absolute "
                        "encodings (default: the model's)")
    parser.add_argument("--seed", type=int, default=seed, help=f"sampling seed (default {seed})")
    parser.add_argument("--device", default=device, help=f"auto, cpu, cuda, cuda:N or mps (default {device})")
