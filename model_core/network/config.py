"""FlowMDM hyperparameters: one dataclass, filled from the official `args.json` or stored in our checkpoints.

Architecture fields follow the official model (utils/model_util.py get_model_args, utils/parser_util.py). Inference defaults (fps, BPE fraction, guidance,
trained segment range) depend on the dataset and are filled in `__post_init__` when left as None.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any

# Per-dataset defaults (runners/README.md's generate commands, utils/parser_util.py, runners/eval.py):
# - fps: Babel 30, HumanML3D 20.
# - bpe_fraction: the README's bpe_denoising_step over 1000 steps (Babel 125, HumanML3D 60).
# - guidance: the README's guidance_param (Babel 1.5, HumanML3D 2.5).
# - trained segment range in frames: Babel evaluation GT segments are 30-200 frames (training chains of
#   45-250 frames in total); HumanML3D clips are 40-196 frames (40 <= len < 200, cropped to 196).
# - procedural: the project's own corpus, Babel representation at 30 fps, actions of 1-5 s.
# - sampling_steps: the respaced chain a caller gets when it names no steps. 50 for every official
#   checkpoint (the engine's measured default); a checkpoint of ours may store fewer where measured
#   (the bundled demo model: README "Evaluation").
DATASET_DEFAULTS: dict[str, dict[str, Any]] = {
    "babel": dict(feature_dim=135, fps=30.0, bpe_fraction=0.125, guidance=1.5,
                  min_segment_frames=30, max_segment_frames=200, sampling_steps=50),
    "humanml": dict(feature_dim=263, fps=20.0, bpe_fraction=0.06, guidance=2.5,
                    min_segment_frames=40, max_segment_frames=196, sampling_steps=50),
    "procedural": dict(feature_dim=135, fps=30.0, bpe_fraction=0.125, guidance=1.5,
                       min_segment_frames=30, max_segment_frames=150, sampling_steps=50),
}

# args.json fields that fix the architecture; an official file always has them (vars(args) is dumped whole).
REQUIRED_ARGS = ("dataset", "latent_dim", "layers", "num_heads", "rpe_horizon")

# Sane bounds, far above the official models (in brackets), checked before anything is allocated: a typo
# such as `latent_dim: 200000` would otherwise ask for ~160 GB and `diffusion_steps: 1e9` would never end.
SIZE_LIMITS: dict[str, tuple[int, int]] = {
    "feature_dim": (1, 4096),          # [135, 263]
    "latent_dim": (2, 4096),           # [512]
    "layers": (1, 64),                 # [8]
    "num_heads": (1, 64),              # [4]
    "dim_head": (2, 1024),             # [64]
    "ff_size": (1, 32768),             # [1024]
    "rpe_horizon": (1, 5000),          # [100, 150, 200]
    "clip_dim": (1, 4096),             # [512]
    "diffusion_steps": (1, 10000),     # [1000]
    "sampling_steps": (1, 10000),      # [50]; also at most diffusion_steps
    "min_segment_frames": (1, 100000),
    "max_segment_frames": (1, 100000),
    "max_total_frames": (1, 1000000),  # [10000]
}
MAX_PARAMETERS = 1_000_000_000         # [~12 M for the official models]; 4 GB of fp32 weights
FRACTIONS = ("dropout", "cond_mask_prob", "bpe_training_ratio", "bpe_fraction")
SUPPORTED_SCHEDULE = ("noise_schedule", "cosine", "sigma_small", True)


def whole_number(name: str, value: Any) -> int:
    """An int field's value (a float such as 1e3 that is whole is accepted, as JSON writes them)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value or value in (
            float("inf"), float("-inf")) or int(value) != value:
        raise ValueError(f"field '{name}' must be a whole number, got {value!r}")
    return int(value)


@dataclass
class FlowMDMConfig:
    feature_dim: int | None = None        # J: 135 Babel, 263 HumanML3D (None -> from dataset)
    latent_dim: int = 512                 # d
    layers: int = 8                       # attention + feed-forward pairs
    num_heads: int = 4
    dim_head: int = 64                    # x-transformers default: inner attention width heads*64 = 256 != d
    ff_size: int = 1024                   # feed-forward hidden width = d * round(ff_size / d)
    dropout: float = 0.1                  # embedding dropout and stochastic depth (training only)
    rpe_horizon: int = 100                # H: attention window |i - j| <= H
    clip_dim: int = 512                   # width of the raw text features
    cond_mask_prob: float = 0.1           # per-segment text dropout at training (classifier-free guidance)
    diffusion_steps: int = 1000
    noise_schedule: str = "cosine"
    sigma_small: bool = True
    bpe_training_ratio: float = 0.5       # probability that a training sample is a relative (RPE) sample
    dataset: str = "babel"                # "babel" | "humanml" | "procedural"
    fps: float | None = None
    bpe_fraction: float | None = None     # fraction of the chain denoised with absolute steps (APE)
    guidance: float | None = None         # classifier-free guidance scale s
    min_segment_frames: int | None = None  # trained segment range (outside it: warn, not fail)
    max_segment_frames: int | None = None
    max_total_frames: int = 10000         # composition length the engine accepts (memory grows as T*H)
    sampling_steps: int | None = None     # default denoising steps when a caller names none

    def __post_init__(self) -> None:
        if self.dataset not in DATASET_DEFAULTS:
            raise ValueError(f"field 'dataset' must be one of {sorted(DATASET_DEFAULTS)}, got {self.dataset!r}")
        for name, value in DATASET_DEFAULTS[self.dataset].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        self._check_sizes()
        if self.sampling_steps > self.diffusion_steps:
            raise ValueError(f"field 'sampling_steps' = {self.sampling_steps} is more than the chain's "
                             f"diffusion_steps = {self.diffusion_steps}")
        if self.latent_dim % 2:
            raise ValueError(f"field 'latent_dim' must be even (sin|cos positional encoding), got {self.latent_dim}")
        if self.rotary_dim % 2:
            raise ValueError(f"field 'dim_head': rotary width {self.rotary_dim} must be even; choose an even dim_head")
        name, schedule, flag, small = SUPPORTED_SCHEDULE
        if self.noise_schedule != schedule:
            raise ValueError(f"field '{name}' is {self.noise_schedule!r}; this engine implements only the "
                             f"'{schedule}' schedule every official FlowMDM checkpoint uses")
        if self.sigma_small is not small:
            raise ValueError(f"field '{flag}' is {self.sigma_small!r}; this engine implements only sigma_small: "
                             f"true (fixed small variances), as every official FlowMDM checkpoint uses")

    def _check_sizes(self) -> None:
        """Types and bounds of every size, before a single tensor is allocated."""
        for name, (low, high) in SIZE_LIMITS.items():
            value = whole_number(name, getattr(self, name))
            if not low <= value <= high:
                raise ValueError(f"field '{name}' = {value} is outside the supported range {low}–{high}; "
                                 f"is the file damaged or mistyped?")
            setattr(self, name, value)
        for name in FRACTIONS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"field '{name}' must be a number from 0 to 1, got {value!r}")
        if isinstance(self.guidance, bool) or not isinstance(self.guidance, (int, float)) \
                or not -100.0 <= self.guidance <= 100.0:
            raise ValueError(f"field 'guidance' must be a number from -100 to 100, got {self.guidance!r}")
        if self.estimated_parameters > MAX_PARAMETERS:
            raise ValueError(f"fields 'latent_dim' / 'layers' / 'ff_size' / 'num_heads' / 'dim_head' describe a model "
                             f"of ~{self.estimated_parameters / 1e9:.1f} billion weights (at most "
                             f"{MAX_PARAMETERS / 1e9:g} billion are supported); is the file damaged or mistyped?")

    @property
    def estimated_parameters(self) -> int:
        """Weights of the transformer stack (the bulk of the model): attention q, k, v, out and feed-forward."""
        d = self.latent_dim
        per_pair = 4 * d * self.attention_inner_dim + 2 * d * self.ff_inner_dim
        return self.layers * per_pair + d * (2 * self.feature_dim + self.clip_dim)

    # ---- derived sizes --------------------------------------------------------------------------------
    @property
    def attention_inner_dim(self) -> int:
        return self.num_heads * self.dim_head

    @property
    def ff_inner_dim(self) -> int:
        """Official: ff_mult = round(ff_size / latent_dim), hidden = latent_dim * ff_mult."""
        return self.latent_dim * max(1, round(self.ff_size / self.latent_dim))

    @property
    def rotary_dim(self) -> int:
        """x-transformers: max(dim_head // 2, 32) channels of each head carry the rotary (never more than the head)."""
        return min(max(self.dim_head // 2, 32), self.dim_head)

    # ---- (de)serialisation ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "FlowMDMConfig":
        """Our own checkpoints: keys are field names; unknown keys (newer files) are ignored with a warning."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            warnings.warn(f"FlowMDMConfig: ignoring unknown config keys {unknown}", stacklevel=2)
        return cls(**{k: v for k, v in d.items() if k in names})

    @classmethod
    def from_args_json(cls, args: dict[str, Any]) -> "FlowMDMConfig":
        """Map the official training `args.json` (runners/train.py dumps vars(args)) onto a config.

        `bpe_denoising_step` and `guidance_param` are inference CLI options in the official code and are not
        taken from args.json; the per-dataset defaults apply. `ff_size` and `dim_head` are hard-coded
        officially (1024, 64); we read them only if present (this project writes them for tiny test models).
        """
        if not isinstance(args, dict):
            raise ValueError(f"args.json must hold a JSON object, got {type(args).__name__}")
        missing = [k for k in REQUIRED_ARGS if k not in args]
        if missing:
            raise ValueError(f"args.json lacks required field(s) {missing}; an official FlowMDM args.json "
                             f"has {list(REQUIRED_ARGS)} (written by runners/train.py)")
        dataset = args["dataset"]
        if dataset not in ("babel", "humanml"):
            raise ValueError(f"field 'dataset': dataset {dataset!r} is not supported; FlowMDM releases 'babel' and "
                             f"'humanml'")
        horizon = whole_number("rpe_horizon", args["rpe_horizon"])
        kw: dict[str, Any] = dict(
            dataset=dataset,
            latent_dim=whole_number("latent_dim", args["latent_dim"]),
            layers=whole_number("layers", args["layers"]),
            num_heads=whole_number("num_heads", args["num_heads"]),
            rpe_horizon=200 if horizon == -1 else horizon,   # official: -1 means 200
            cond_mask_prob=args.get("cond_mask_prob", 0.1),
            diffusion_steps=whole_number("diffusion_steps", args.get("diffusion_steps", 1000)),
            noise_schedule=args.get("noise_schedule", "cosine"),
            sigma_small=args.get("sigma_small", True),
            bpe_training_ratio=args.get("bpe_training_ratio", 0.5),
        )
        for optional in ("ff_size", "dim_head"):
            if optional in args:
                kw[optional] = whole_number(optional, args[optional])
        return cls(**kw)

    def to_args_json(self) -> dict[str, Any]:
        """The inverse of `from_args_json`, in the official field names (for writing official-layout files)."""
        if self.dataset not in ("babel", "humanml"):
            raise ValueError(f"official args.json only knows datasets 'babel' and 'humanml', not {self.dataset!r}")
        return dict(
            dataset=self.dataset, latent_dim=self.latent_dim, layers=self.layers, num_heads=self.num_heads,
            rpe_horizon=self.rpe_horizon, cond_mask_prob=self.cond_mask_prob,
            diffusion_steps=self.diffusion_steps, noise_schedule=self.noise_schedule,
            sigma_small=self.sigma_small, bpe_training_ratio=self.bpe_training_ratio,
            bpe_denoising_step=round(self.bpe_fraction * self.diffusion_steps),
            use_chunked_att=False, max_seq_att=1024,
            # not official fields: written only when they differ from the hard-coded 1024 / 64
            **({"ff_size": self.ff_size} if self.ff_size != 1024 else {}),
            **({"dim_head": self.dim_head} if self.dim_head != 64 else {}),
        )

    @classmethod
    def tiny(cls, **overrides: Any) -> "FlowMDMConfig":
        """A small configuration for tests: same structure, inner attention width (2*64) != latent (64)."""
        kw: dict[str, Any] = dict(latent_dim=64, layers=2, num_heads=2, dim_head=64, ff_size=128,
                                  rpe_horizon=8, clip_dim=512, dataset="babel")
        kw.update(overrides)
        return cls(**kw)
