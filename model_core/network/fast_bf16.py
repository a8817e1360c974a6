"""FlowMDM inference in bf16, prepared ONCE: `prepare_bf16(model)` (or `load_model(path, precision="bf16")`).

Autocast re-casts every weight on every call and runs the network op by op as written for training.
The prepared plan casts once and rewrites the inference forward around matrix products, with the same
mathematics as `FlowMDM.forward` (tests compare it with fp32):

- linear chains are folded in fp32, then cast: poseEmbedding∘project_in, project_out∘poseFinal, and
  PCCAT's query `to_q(custom_query_fn(cat(x, cond)))` = (W_q W_x) x + W_q (W_c cond + b). The cond
  part is constant per (sample, segment), so it is computed per segment for all layers at once and
  gathered per frame; q, k and v come out of ONE [3·inner, d] product (no `cat`, ~24 % fewer FLOPs).
- the banded attention mask is built once per forward (not per layer), as an additive bf16 mask;
  q/k/v blocks and key windows are strided views of one padded buffer (no unfold copies) fed to
  `scaled_dot_product_attention`, whose CPU flash kernel takes strided inputs;
- rotary is applied in place to the q and k slices, in fp32 (as autocast computes it);
- the residual stream is bf16 (as under autocast); LayerNorm (fp32 parameters) and softmax accumulate
  in fp32 inside torch's bf16 kernels; GELU stays exact (erf), fused into the product with oneDNN's
  `_linear_pointwise`, as are the feed-forward's bias and residual; x0 returns as float32, padding 0.

The plan keeps the fp32 parameters untouched (state_dict, training and the fp32 path stay as they
were) and rebuilds itself when any of them changes (their version counters or storage moved).
"""
from __future__ import annotations

import contextlib
import functools
from typing import Iterator

import torch
import torch.nn.functional as F

from .attention import OUTSIDE_GROUP, PAD_GROUP

DTYPE = torch.bfloat16


@functools.lru_cache(maxsize=1)
def fused_linear_works() -> bool:
    """Whether oneDNN's fused bf16 linear runs on this CPU: it needs AVX-512 (an AVX2-only AMD EPYC
    raises "could not create a primitive descriptor"); without it the plain products are used."""
    if not (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")):
        return False
    x, w, b = torch.zeros(2, 4, dtype=DTYPE), torch.zeros(4, 4, dtype=DTYPE), torch.zeros(4, dtype=DTYPE)
    try:
        torch.ops.mkldnn._linear_pointwise(x, w, b, "gelu", [], "none")
        torch.ops.mkldnn._linear_pointwise.binary(x, x, w, b, "add")
    except RuntimeError:
        return False
    return True


def prepare_bf16(model) -> "Bf16Plan":
    """Attach (or refresh) the bf16 plan of `model`; its predict_x0 then runs in bf16 (float32 in and out)."""
    if getattr(model, "bf16_plan", None) is None:
        model.bf16_plan = Bf16Plan(model)
    model.bf16_plan.refresh()
    return model.bf16_plan


def prepare_for_precision(model, precision: str, device) -> None:
    """load_model's hook: "bf16" (or "auto" on a CPU with native bf16) prepares the bf16 plan once."""
    from .precision import resolve_precision
    if resolve_precision(precision, device).name == "bf16":
        prepare_bf16(model)


def _version(tensor: torch.Tensor) -> int:
    """In-place writes bump a tensor's version; inference-mode tensors have none (they cannot change)."""
    return -1 if tensor.is_inference() else tensor._version


def _norm(norm: torch.nn.LayerNorm) -> tuple[torch.Tensor, torch.Tensor, float]:
    """LayerNorm parameters kept in fp32: torch's mixed bf16-input kernel is faster and rounds them not."""
    return norm.weight.detach().float().contiguous(), norm.bias.detach().float().contiguous(), norm.eps


def _pair_rotary_channels(heads: int, dim_head: int, rotary_dim: int) -> torch.Tensor:
    """Row order of q/k weights that stores each head's rotary halves (a_j, b_j) as adjacent pairs.

    q·k sums over a head's channels, so the same permutation of q and k leaves attention unchanged.
    """
    half = rotary_dim // 2
    within = torch.arange(dim_head)
    within[:rotary_dim] = torch.stack((torch.arange(half), torch.arange(half, rotary_dim)), dim=1).flatten()
    return (torch.arange(heads)[:, None] * dim_head + within).flatten()


class Bf16Plan:
    """Folded bf16 weights of one FlowMDM and the forward that uses them."""

    def __init__(self, model):
        self.model = model
        self.active = True
        self._stamp: list[tuple[int, int]] = []

    # ---- preparation -------------------------------------------------------------------------------
    def _current_stamp(self) -> list[tuple[int, int]]:
        return [(p.data_ptr(), _version(p)) for p in self.model.parameters()]

    def refresh(self) -> None:
        """Rebuild the bf16 weights when the fp32 parameters changed since they were last built."""
        stamp = self._current_stamp()
        if stamp != self._stamp:
            with torch.no_grad():
                self._build()
            self._stamp = stamp

    def _build(self) -> None:
        m = self.model
        cfg = m.config
        encoder = m.seqTransEncoder
        d, inner = cfg.latent_dim, cfg.attention_inner_dim

        def cast(t: torch.Tensor) -> torch.Tensor:
            return t.detach().to(DTYPE).contiguous()

        pose, project_in = m.input_process.poseEmbedding, encoder.project_in
        self.w_in = cast(project_in.weight @ pose.weight)                         # [d, J]
        self.b_in = cast(project_in.weight @ pose.bias + project_in.bias)
        project_out, final = encoder.project_out, m.output_process.poseFinal
        self.w_out = cast(final.weight @ project_out.weight)                      # [J, d]
        self.b_out = cast(final.weight @ project_out.bias + final.bias)
        layers = encoder.attn_layers
        self.final_norm = _norm(layers.final_norm)
        self.attention, self.feed_forward, query_cond, query_bias = [], [], [], []
        order = _pair_rotary_channels(cfg.num_heads, cfg.dim_head, cfg.rotary_dim).to(self.w_in.device)
        for index, block in enumerate(layers.layers):
            norm = _norm(block.norm)
            if index % 2 == 0:
                att = block.sublayer
                w_query = att.custom_query_fn.weight                              # [d, 2d]: x part | cond part
                w_q = att.to_q.weight @ w_query[:, :d]                            # [inner, d]
                query_cond.append(att.to_q.weight @ w_query[:, d:])               # [inner, d]
                query_bias.append(att.to_q.weight @ att.custom_query_fn.bias)     # [inner]
                w_q, w_k = w_q[order], att.to_k.weight[order]
                query_cond[-1], query_bias[-1] = query_cond[-1][order], query_bias[-1][order]
                w_qkv = torch.cat((w_q, w_k, att.to_v.weight))                    # [3 inner, d]
                self.attention.append((norm, cast(w_qkv.t()), cast(att.to_out.weight.t())))
            else:
                ff = block.sublayer.ff
                self.feed_forward.append((norm, cast(ff[0][0].weight), cast(ff[0][0].bias),
                                          cast(ff[3].weight), cast(ff[3].bias)))
        # fp32: applied per (sample, segment), a few rows, so precision costs nothing here
        self.query_cond = torch.cat(query_cond).detach().float()                 # [L inner, d]
        self.query_bias = torch.cat(query_bias).detach().float()                 # [L inner]
        self.inner, self.heads = inner, cfg.num_heads
        self.dim_head, self.rotary_dim = cfg.dim_head, cfg.rotary_dim
        self.horizon = cfg.rpe_horizon
        self.block = max(16, min(self.horizon, 64))                               # as banded_attention
        self.fused = fused_linear_works()

    # ---- switching -----------------------------------------------------------------------------------
    @contextlib.contextmanager
    def suspended(self) -> Iterator[None]:
        """Within: the model runs its plain (fp32 / autocast) forward."""
        was, self.active = self.active, False
        try:
            yield
        finally:
            self.active = was

    # ---- forward -----------------------------------------------------------------------------------
    def __call__(self, x_t: torch.Tensor, t: torch.Tensor, text_features: torch.Tensor, lengths: torch.Tensor,
                 relative: torch.Tensor) -> torch.Tensor:
        """FlowMDM.forward's contract (already moved to x_t's device); x0 in x_t's dtype, 0 on padding."""
        from .denoiser import segment_layout
        self.refresh()
        with torch.autocast(x_t.device.type, enabled=False), torch.no_grad():
            B, T, _ = x_t.shape
            m = self.model
            segment, position, valid = segment_layout(lengths, T)
            # per-(sample, segment) condition, a zero-text row S for padding frames (as the plain forward)
            text = F.pad(m.embed_text(text_features.float()), (0, 0, 0, 1))       # [B, S + 1, d]
            cond = m.embed_timestep(t).float()[:, None, :] + text                 # [B, S + 1, d]
            query = F.linear(cond, self.query_cond, self.query_bias).to(DTYPE)   # [B, S + 1, L inner]
            query = torch.stack([query[b].index_select(0, segment[b]) for b in range(B)])  # [B, T, L inner]

            x = F.linear(x_t.to(DTYPE), self.w_in, self.b_in)                     # [B, T, d]
            if not bool(relative.all()):                                          # APE: a table per position
                table = m.seqTransEncoder.pos_emb["absolute"](torch.arange(int(position.max()) + 1,
                                                                           device=x.device)).to(DTYPE)
                for b in torch.nonzero(~relative).flatten().tolist():
                    x[b] += table.index_select(0, position[b])
            group = torch.where(relative[:, None], torch.zeros_like(segment), segment)
            group = group.masked_fill(~valid, PAD_GROUP)
            rotary = self._rotary(T, relative, x.device)
            masks, layout = self._masks(group)
            padded = not bool(valid.all())
            # q, k, v of every frame land in the middle of a zero-padded buffer the key windows view
            buffer = torch.zeros(B, layout[3], 3 * self.inner, dtype=DTYPE, device=x.device)
            qkv = buffer[:, self.horizon:self.horizon + T]                        # [B, T, 3 inner]
            for layer, ((norm, w_qkv_t, w_o_t), ff) in enumerate(zip(self.attention, self.feed_forward)):
                h = F.layer_norm(x, (x.shape[-1],), *norm[:2], eps=norm[2])
                for b in range(B):
                    torch.mm(h[b], w_qkv_t, out=qkv[b])
                qkv[..., :self.inner] += query[..., layer * self.inner:(layer + 1) * self.inner]
                if rotary is not None:
                    self._rotate(qkv, rotary)
                self._attend(buffer, x, masks, layout, w_o_t, valid if padded else None)   # x += attention
                norm, w1, b1, w2, b2 = ff
                h = F.layer_norm(x, (x.shape[-1],), *norm[:2], eps=norm[2])
                x = self._feed_forward(h, x, w1, b1, w2, b2)
            x = F.layer_norm(x, (x.shape[-1],), *self.final_norm[:2], eps=self.final_norm[2])
            x0 = F.linear(x, self.w_out, self.b_out).to(x_t.dtype)
            return x0.masked_fill(~valid[..., None], 0.0)

    def _feed_forward(self, h: torch.Tensor, x: torch.Tensor, w1, b1, w2, b2) -> torch.Tensor:
        """x + Linear(GELU(Linear(h))): oneDNN fuses bias + GELU and bias + residual into the products."""
        if self.fused and h.device.type == "cpu":
            hidden = torch.ops.mkldnn._linear_pointwise(h, w1, b1, "gelu", [], "none")  # "none": erf GELU
            return torch.ops.mkldnn._linear_pointwise.binary(hidden, x, w2, b2, "add")
        return x + F.linear(F.gelu(F.linear(h, w1, b1)), w2, b2)

    def _rotary(self, T: int, relative: torch.Tensor, device) -> torch.Tensor | None:
        """e^(i·angle) [B, T, 1, 1, rot/2] (angle 0 for absolute samples), or None if no sample is relative."""
        if not bool(relative.any()):
            return None
        rotary = self.model.seqTransEncoder.attn_layers.rotary_pos_emb["relative"]
        angles = torch.arange(T, device=device, dtype=torch.float32)[:, None] * rotary.inv_freq.float()
        angles = angles[None] * relative.float()[:, None, None]                  # [B, T, rot/2]
        return torch.polar(torch.ones_like(angles), angles)[:, :, None, None]

    def _rotate(self, qkv: torch.Tensor, turn: torch.Tensor) -> None:
        """Rotate-half on the rotary channels of every q and k head, in place, in fp32 (v untouched).

        The weights store each head's rotary channels as (a0, b0, a1, b1, ...) pairs (see _build), so
        rotate-half (a, b) -> (a cos - b sin, b cos + a sin) is one complex product.
        """
        B, T, _ = qkv.shape
        heads = qkv.view(B, T, 3, self.heads, self.dim_head)[:, :, :2, :, :self.rotary_dim]
        pairs = torch.view_as_complex(heads.float().view(B, T, 2, self.heads, -1, 2))
        heads.copy_(torch.view_as_real(pairs * turn).flatten(-2))

    def _masks(self, group: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
        """Additive bf16 masks [B, nb, 1, C, C + 2H], shared by every layer, and (C, nb, width, padded T)."""
        B, T = group.shape
        H, C = self.horizon, self.block
        n_blocks = -(-T // C)
        width = C + 2 * H
        padded = n_blocks * C + 2 * H                                             # frames in the padded buffer
        group_pad = F.pad(group, (H, padded - H - T), value=OUTSIDE_GROUP)        # [B, padded]
        key_group = group_pad.unfold(1, width, C)                                 # [B, nb, width]
        query_group = group_pad[:, H:H + n_blocks * C].view(B, n_blocks, C)       # [B, nb, C]
        offset = torch.arange(width, device=group.device)[None, :] - torch.arange(C, device=group.device)[:, None]
        in_window = (offset >= 0) & (offset <= 2 * H)                             # [C, width]
        allowed = in_window & (query_group[..., :, None] == key_group[..., None, :])
        mask = torch.zeros(allowed.shape, dtype=DTYPE, device=group.device)
        mask.masked_fill_(~allowed, float("-inf"))
        return mask[:, :, None], (C, n_blocks, width, padded)

    def _attend(self, buffer: torch.Tensor, x: torch.Tensor, masks: torch.Tensor,
                layout: tuple[int, int, int, int], w_o_t: torch.Tensor, valid: torch.Tensor | None) -> None:
        """x += to_out(banded attention) in place; q blocks and key windows are strided views of `buffer`."""
        B, T = x.shape[:2]
        C, n_blocks, width, padded = layout
        H, inner, heads, dh = self.horizon, self.inner, self.heads, self.dim_head
        row = buffer.shape[-1]                                                    # 3 inner
        for b in range(B):
            base = buffer.storage_offset() + b * padded * row

            def view(rows: int, start: int) -> torch.Tensor:                     # [nb, heads, rows, dh]
                return buffer.as_strided((n_blocks, heads, rows, dh), (C * row, dh, row, 1), base + start)

            q, k, v = view(C, H * row), view(width, inner), view(width, 2 * inner)
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=masks[b], scale=dh ** -0.5)
            o = o.transpose(1, 2).reshape(n_blocks * C, inner)[:T]                # [T, inner]
            if valid is not None:
                o = o.masked_fill(~valid[b, :, None], 0.0)                        # padded frames output 0
            x[b].addmm_(o, w_o_t)
