"""FlowMDM denoiser (the official model/FlowMDM.py, FlowMDM), with module names that reproduce the official
state-dict keys (what utils/model_util.py load_model_wo_clip loads).

    cond[f]  = TimestepMLP(pe[t]) + embed_text(text feature of f's segment)            [B, T, d]
    x        = project_in(poseEmbedding(x_t)) + APE(position in segment) * (1 - w)       [B, T, d]
    x        = dropout(x); 8 x { x += PCCAT(LN(x), cond); x += FF(LN(x)) }; final LN
    x0       = poseFinal(project_out(x))                                                 [B, T, J]

w = 1 marks a relative (RPE) step: rotary on, no APE, attention across segments within +-H.
w = 0 marks an absolute (APE) step: APE restarting at 0 in each segment, attention inside the segment.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from .attention import ATTENTION_IMPLEMENTATIONS, PAD_GROUP, PoseCentricAttention
from .config import FlowMDMConfig
from .positional import TIMESTEP_TABLE_ROWS, AbsoluteSinusoid, Rotary, TimestepEmbedder, TimestepTable


class FeedForward(nn.Module):
    """Linear -> GELU -> Identity -> Dropout(0) -> Linear: keys `ff.0.0.*` and `ff.3.*` as x-transformers."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.ff = nn.Sequential(nn.Sequential(nn.Linear(dim, hidden), nn.GELU()), nn.Identity(),
                                nn.Dropout(0.0), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.ff(x)


class PreNorm(nn.ModuleList):
    """x + sublayer(LayerNorm(x)). A ModuleList only so the keys read `{i}.0.0.*` (norm) and `{i}.1.*` (sublayer)."""

    def __init__(self, dim: int, sublayer: nn.Module):
        super().__init__([nn.ModuleList([nn.LayerNorm(dim)]), sublayer])

    @property
    def norm(self) -> nn.LayerNorm:
        return self[0][0]

    @property
    def sublayer(self) -> nn.Module:
        return self[1]


class AttentionLayers(nn.Module):
    """`seqTransEncoder.attn_layers`: alternating PCCAT attention (even index) and feed-forward (odd index)."""

    def __init__(self, config: FlowMDMConfig):
        super().__init__()
        d = config.latent_dim
        self.layer_dropout = config.dropout
        self.horizon = config.rpe_horizon
        blocks: list[nn.Module] = []
        for _ in range(config.layers):
            blocks.append(PreNorm(d, PoseCentricAttention(d, config.num_heads, config.dim_head)))
            blocks.append(PreNorm(d, FeedForward(d, config.ff_inner_dim)))
        self.layers = nn.ModuleList(blocks)
        self.rotary_pos_emb = nn.ModuleDict({"relative": Rotary(config.rotary_dim)})  # key path only
        self.final_norm = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, relative: torch.Tensor, group: torch.Tensor,
                implementation: str) -> torch.Tensor:
        """x, cond: [B, T, d]; relative: [B] bool (w); group: [B, T] attention groups."""
        rotary = None
        if bool(relative.any()):
            frames = torch.arange(x.shape[1], device=x.device)                   # global frame index
            angles = self.rotary_pos_emb["relative"](frames)                     # [T, rot]
            angles = angles * relative.to(angles.dtype)[:, None, None, None]     # [B, 1, T, rot], w = 0 -> identity
            rotary = (angles.cos(), angles.sin())
        for index, block in enumerate(self.layers):
            if self.training and self.layer_dropout > 0 and float(torch.rand(())) < self.layer_dropout:
                continue                                                         # stochastic depth
            h = block.norm(x)
            if index % 2 == 0:
                out = block.sublayer(h, cond, rotary, group, self.horizon, implementation)
            else:
                out = block.sublayer(h)
            x = x + out
        return self.final_norm(x)


class SequenceTransformer(nn.Module):
    """`seqTransEncoder`: project_in, blended APE, dropout, attention layers, project_out."""

    def __init__(self, config: FlowMDMConfig):
        super().__init__()
        d = config.latent_dim
        self.project_in = nn.Linear(d, d)
        self.pos_emb = nn.ModuleDict({"absolute": AbsoluteSinusoid(d)})         # key path only
        self.emb_dropout = nn.Dropout(config.dropout)
        self.attn_layers = AttentionLayers(config)
        self.project_out = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, position_in_segment: torch.Tensor,
                relative: torch.Tensor, group: torch.Tensor, implementation: str) -> torch.Tensor:
        x = self.project_in(x)
        ape = self.pos_emb["absolute"](position_in_segment)                     # [B, T, d]
        x = x + ape * (~relative).to(ape.dtype)[:, None, None]                   # APE * (1 - w)
        x = self.emb_dropout(x)
        x = self.attn_layers(x, cond, relative, group, implementation)
        return self.project_out(x)


class PoseEmbedding(nn.Module):
    """`input_process.poseEmbedding`: Linear(J, d) per frame."""

    def __init__(self, feature_dim: int, dim: int):
        super().__init__()
        self.poseEmbedding = nn.Linear(feature_dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.poseEmbedding(x)


class PoseOutput(nn.Module):
    """`output_process.poseFinal`: Linear(d, J) per frame."""

    def __init__(self, dim: int, feature_dim: int):
        super().__init__()
        self.poseFinal = nn.Linear(dim, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.poseFinal(x)


def segment_layout(lengths: torch.Tensor, T: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """lengths [B, S] -> (segment index [B, T], position in segment [B, T], valid [B, T]).

    Frames past sum(lengths) are padding (index S, valid False); zero-length segments are skipped.
    """
    ends = lengths.cumsum(dim=1)                                                 # [B, S]
    frames = torch.arange(T, device=lengths.device).expand(lengths.shape[0], T).contiguous()
    segment = torch.searchsorted(ends, frames, right=True)                       # [B, T] in 0..S
    valid = segment < lengths.shape[1]
    segment_start = (ends - lengths).gather(1, segment.clamp(max=lengths.shape[1] - 1))
    position = torch.where(valid, frames - segment_start, torch.zeros_like(frames))
    return segment, position, valid


def _is_integer(tensor: torch.Tensor) -> bool:
    """Timesteps and lengths index tables and count frames: integers only (not float, complex or bool)."""
    return not (tensor.dtype.is_floating_point or tensor.dtype.is_complex or tensor.dtype == torch.bool)


class FlowMDM(nn.Module):
    """The denoiser. `predict_x0` is the public inference contract; `forward_train` serves the training loop."""

    def __init__(self, config: FlowMDMConfig, attention: str = "efficient"):
        super().__init__()
        self.config = config
        d = config.latent_dim
        self.sequence_pos_encoder = TimestepTable(d)                             # registered twice (official)
        self.embed_timestep = TimestepEmbedder(d, self.sequence_pos_encoder)
        self.embed_text = nn.Linear(config.clip_dim, d)
        self.input_process = PoseEmbedding(config.feature_dim, d)
        self.seqTransEncoder = SequenceTransformer(config)
        self.output_process = PoseOutput(d, config.feature_dim)
        self.attention = attention
        self.bf16_plan = None         # fast_bf16.Bf16Plan once prepared (load_model(precision="bf16"))

    def __setattr__(self, name: str, value) -> None:
        if name == "bf16_plan":
            # the network's own bf16 preparation, not a submodule: it stays out of state_dict() and .to()
            object.__setattr__(self, name, value)
            return
        if name == "attention" and value not in ATTENTION_IMPLEMENTATIONS:
            raise ValueError(f"attention must be one of {ATTENTION_IMPLEMENTATIONS}, got {value!r}")
        super().__setattr__(name, value)

    # ---- core ----------------------------------------------------------------------------------------
    def forward(self, x_t: torch.Tensor, t: torch.Tensor, text_features: torch.Tensor, lengths: torch.Tensor,
                relative: torch.Tensor) -> torch.Tensor:
        """x_t [B, T, J], t [B], text_features [B, S, clip] (zeros = unconditional), lengths [B, S]
        (sum <= T; the rest is padding), relative [B] bool (w). Returns x0 [B, T, J] (0 on padding)."""
        B, T, _ = x_t.shape
        device = x_t.device
        t, lengths, text_features = t.to(device), lengths.to(device), text_features.to(device, x_t.dtype)
        relative = relative.to(device=device, dtype=torch.bool)
        if self.bf16_plan is not None and self.bf16_plan.active and not self.training:
            return self.bf16_plan(x_t, t, text_features, lengths, relative)
        segment, position, valid = segment_layout(lengths, T)

        text = self.embed_text(text_features)                                    # [B, S, d]
        index = segment.clamp(max=text.shape[1] - 1)[..., None].expand(-1, -1, text.shape[-1])
        text_per_frame = text.gather(1, index) * valid[..., None].to(text.dtype)  # [B, T, d]; padding gets 0
        cond = self.embed_timestep(t)[:, None, :] + text_per_frame               # [B, T, d]

        group = torch.where(relative[:, None], torch.zeros_like(segment), segment)
        group = group.masked_fill(~valid, PAD_GROUP)                             # [B, T]

        x = self.input_process(x_t)                                              # [B, T, d]
        x = self.seqTransEncoder(x, cond, position, relative, group, self.attention)
        x0 = self.output_process(x)                                              # [B, T, J]
        return x0.to(x_t.dtype).masked_fill(~valid[..., None], 0.0)

    # ---- inference contract ----------------------------------------------------------------------
    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor, text_features: torch.Tensor, lengths: torch.Tensor,
                   absolute: bool) -> torch.Tensor:
        """One denoiser pass for a whole batch: absolute=True is an APE step (segment mask + APE), False an
        RPE step. lengths [B, S] must be > 0 and sum to T for every sample."""
        self._check_inputs(x_t, t, text_features, lengths, require_full=True)
        relative = torch.full((x_t.shape[0],), not absolute, dtype=torch.bool, device=x_t.device)
        return self(x_t, t, text_features, lengths, relative)

    def forward_train(self, x_t: torch.Tensor, t: torch.Tensor, text_features: torch.Tensor,
                      lengths: torch.Tensor, relative_mask: torch.Tensor,
                      cond_drop_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Training pass: per-sample BPE flag relative_mask [B], per-(sample, segment) text dropout
        cond_drop_mask [B, S] (True -> zero feature). Samples may be padded: sum(lengths[b]) <= T,
        zero-length segments allowed."""
        self._check_inputs(x_t, t, text_features, lengths, require_full=False)
        if relative_mask.shape != (x_t.shape[0],):
            raise ValueError(f"relative_mask must have shape [B]={x_t.shape[0]}, got {tuple(relative_mask.shape)}")
        if cond_drop_mask is not None:
            if cond_drop_mask.shape != lengths.shape:
                raise ValueError(f"cond_drop_mask must have shape [B, S]={tuple(lengths.shape)}, "
                                 f"got {tuple(cond_drop_mask.shape)}")
            text_features = text_features.masked_fill(cond_drop_mask[..., None].to(torch.bool), 0.0)
        return self(x_t, t, text_features, lengths, relative_mask)

    def _check_inputs(self, x_t, t, text_features, lengths, require_full: bool) -> None:
        cfg = self.config
        if x_t.ndim != 3 or x_t.shape[-1] != cfg.feature_dim:
            raise ValueError(f"x_t must be [B, T, {cfg.feature_dim}] ({cfg.dataset} features), got {tuple(x_t.shape)}")
        B, T, _ = x_t.shape
        if T > cfg.max_total_frames:
            raise ValueError(f"{T} frames exceed the supported maximum of {cfg.max_total_frames} frames; "
                             f"split the timeline into shorter compositions")
        if t.shape != (B,) or not _is_integer(t):
            raise ValueError(f"t must be an integer tensor of shape [B]={B}, got {t.dtype} {tuple(t.shape)}")
        if bool(((t < 0) | (t >= TIMESTEP_TABLE_ROWS)).any()):
            raise ValueError(f"t must lie in [0, {TIMESTEP_TABLE_ROWS - 1}], got {t.tolist()}")
        if text_features.ndim != 3 or text_features.shape[0] != B or text_features.shape[-1] != cfg.clip_dim:
            raise ValueError(f"text_features must be [B={B}, S, {cfg.clip_dim}] (one text feature per segment), "
                             f"got {tuple(text_features.shape)}")
        if lengths.shape != text_features.shape[:2]:
            raise ValueError(f"lengths must be [B, S]={tuple(text_features.shape[:2])} (one per text feature), "
                             f"got {tuple(lengths.shape)}")
        if not _is_integer(lengths):
            raise ValueError(f"lengths must be an integer tensor, got {lengths.dtype}")
        totals = lengths.sum(dim=1)
        if require_full:
            if bool((lengths <= 0).any()):
                raise ValueError(f"every segment needs at least 1 frame, got lengths {lengths.tolist()}")
            if bool((totals != T).any()):
                raise ValueError(f"segment lengths must sum to T={T} for every sample, got sums {totals.tolist()}")
        elif bool((lengths < 0).any()) or bool((totals > T).any()):
            raise ValueError(f"lengths must be >= 0 and sum to at most T={T}, got {lengths.tolist()}")
