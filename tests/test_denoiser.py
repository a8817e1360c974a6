"""FlowMDM denoiser: official key layout, positional conventions, segment semantics, input validation."""
import contextlib
import math

import pytest
import torch

from model_core.network.config import FlowMDMConfig
from model_core.network.denoiser import FlowMDM
from model_core.network.fast_bf16 import prepare_bf16
from model_core.network.positional import AbsoluteSinusoid, Rotary, apply_rotary, timestep_table
from model_core.network.precision import resolve_precision
from model_factory import random_model, tiny_config, tiny_model

torch.set_num_threads(1)


def official_listing(J: int) -> dict[str, tuple[int, ...]]:
    """The 132 keys and shapes of the official state dict (default hyperparameters, without CLIP)."""
    keys = {
        "sequence_pos_encoder.pe": (5000, 1, 512),
        "embed_timestep.sequence_pos_encoder.pe": (5000, 1, 512),
        "embed_timestep.time_embed.0.weight": (512, 512), "embed_timestep.time_embed.0.bias": (512,),
        "embed_timestep.time_embed.2.weight": (512, 512), "embed_timestep.time_embed.2.bias": (512,),
        "embed_text.weight": (512, 512), "embed_text.bias": (512,),
        "input_process.poseEmbedding.weight": (512, J), "input_process.poseEmbedding.bias": (512,),
        "seqTransEncoder.pos_emb.absolute.scale": (1,),
        "seqTransEncoder.project_in.weight": (512, 512), "seqTransEncoder.project_in.bias": (512,),
        "seqTransEncoder.attn_layers.rotary_pos_emb.relative.inv_freq": (16,),
        "seqTransEncoder.attn_layers.final_norm.weight": (512,),
        "seqTransEncoder.attn_layers.final_norm.bias": (512,),
        "seqTransEncoder.project_out.weight": (512, 512), "seqTransEncoder.project_out.bias": (512,),
        "output_process.poseFinal.weight": (J, 512), "output_process.poseFinal.bias": (J,),
    }
    for i in range(0, 16, 2):
        p = f"seqTransEncoder.attn_layers.layers.{i}."
        keys.update({p + "0.0.weight": (512,), p + "0.0.bias": (512,),
                     p + "1.custom_query_fn.weight": (512, 1024), p + "1.custom_query_fn.bias": (512,),
                     p + "1.to_q.weight": (256, 512), p + "1.to_k.weight": (256, 512),
                     p + "1.to_v.weight": (256, 512), p + "1.to_out.weight": (512, 256)})
    for i in range(1, 16, 2):
        p = f"seqTransEncoder.attn_layers.layers.{i}."
        keys.update({p + "0.0.weight": (512,), p + "0.0.bias": (512,),
                     p + "1.ff.0.0.weight": (1024, 512), p + "1.ff.0.0.bias": (1024,),
                     p + "1.ff.3.weight": (512, 1024), p + "1.ff.3.bias": (512,)})
    return keys


@pytest.mark.parametrize("dataset,J,params", [("babel", 135, 18_263_176), ("humanml", 263, 18_394_376)])
def test_full_size_state_dict_matches_official_layout(dataset, J, params):
    model = FlowMDM(FlowMDMConfig(dataset=dataset))
    listing = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    expected = official_listing(J)
    assert len(expected) == 132
    assert listing == expected
    assert sum(p.numel() for p in model.parameters()) == params   # the official model's count, computed from its code


def test_timestep_table_is_interleaved_sin_cos():
    pe = timestep_table(512)
    for t, k in [(0, 0), (1, 0), (7, 3), (999, 100), (4999, 255)]:
        omega = math.exp(-math.log(10000.0) * 2 * k / 512)
        assert pe[t, 0, 2 * k].item() == pytest.approx(math.sin(t * omega), abs=2e-4)
        assert pe[t, 0, 2 * k + 1].item() == pytest.approx(math.cos(t * omega), abs=2e-4)
    model = tiny_model()
    assert model.embed_timestep.sequence_pos_encoder.pe is model.sequence_pos_encoder.pe   # one table, two keys


def test_absolute_sinusoid_is_concatenated_and_scaled():
    ape = AbsoluteSinusoid(512)
    assert ape.scale.item() == pytest.approx(512 ** -0.5)
    emb = ape(torch.tensor([0.0, 5.0, 37.0]))
    for row, p in enumerate([0, 5, 37]):
        for j in (0, 17, 255):
            f = 10000 ** (-j / 256)
            assert emb[row, j].item() == pytest.approx(math.sin(p * f) * 512 ** -0.5, abs=1e-6)
            assert emb[row, 256 + j].item() == pytest.approx(math.cos(p * f) * 512 ** -0.5, abs=1e-6)


def test_rotary_depends_on_relative_offset_only():
    rotary = Rotary(32)
    assert torch.allclose(rotary.inv_freq, 10000 ** (-torch.arange(0, 32, 2) / 32))
    gen = torch.Generator().manual_seed(0)
    q, k = torch.randn(1, 1, 1, 64, generator=gen), torch.randn(1, 1, 1, 64, generator=gen)

    def score(pq, pk):
        aq, ak = rotary(torch.tensor([float(pq)])), rotary(torch.tensor([float(pk)]))
        rq = apply_rotary(q, aq.cos(), aq.sin())
        rk = apply_rotary(k, ak.cos(), ak.sin())
        assert torch.equal(rq[..., 32:], q[..., 32:])                 # channels past 32 pass through
        return (rq * rk).sum().item()

    assert score(3, 10) == pytest.approx(score(103, 110), abs=1e-4)
    assert score(3, 10) != pytest.approx(score(3, 12), abs=1e-3)
    assert score(0, 0) == pytest.approx((q * k).sum().item(), abs=1e-5)


def inputs(lengths, seed=0, B=1, t=500):
    gen = torch.Generator().manual_seed(seed)
    T = sum(lengths)
    return (torch.randn(B, T, 135, generator=gen), torch.full((B,), t),
            torch.randn(B, len(lengths), 512, generator=gen), torch.tensor([lengths] * B))


def test_absolute_step_restarts_positions_in_each_segment():
    """APE step: a segment predicts the same wherever it sits in the composition."""
    model = tiny_model()
    x, t, text, _ = inputs([12, 10])
    prefix_x, _, prefix_text, _ = inputs([7], seed=1)
    with torch.no_grad():
        alone = model.predict_x0(x, t, text, torch.tensor([[12, 10]]), absolute=True)
        shifted = model.predict_x0(torch.cat([prefix_x, x], 1), t, torch.cat([prefix_text, text], 1),
                                   torch.tensor([[7, 12, 10]]), absolute=True)
        # the same frames as ONE segment (positions not restarting at frame 12) predict differently
        merged = model.predict_x0(x, t, text[:, :1], torch.tensor([[22]]), absolute=True)
    assert torch.allclose(alone, shifted[:, 7:], atol=1e-5, rtol=0)
    assert (alone[:, 12:] - merged[:, 12:]).abs().max() > 1e-3


def test_each_frame_is_conditioned_on_its_own_segment_text():
    model = tiny_model()
    x, t, text, lengths = inputs([10, 10])
    other = text.clone()
    other[:, 1] = torch.randn(512)
    with torch.no_grad():
        a = model.predict_x0(x, t, text, lengths, absolute=True)
        b = model.predict_x0(x, t, other, lengths, absolute=True)
    assert torch.equal(a[:, :10], b[:, :10])
    assert (a[:, 10:] - b[:, 10:]).abs().max() > 1e-3


def test_zero_text_is_unconditional_through_embed_text_bias():
    model = tiny_model()
    x, t, text, lengths = inputs([8, 9])
    zeros = torch.zeros_like(text)
    with torch.no_grad():
        before = model.predict_x0(x, t, zeros, lengths, absolute=False)
        model.embed_text.weight.normal_()                  # the weight never sees a zero feature
        after = model.predict_x0(x, t, zeros, lengths, absolute=False)
        model.embed_text.bias.add_(1.0)                    # the bias is the unconditional token
        shifted = model.predict_x0(x, t, zeros, lengths, absolute=False)
    assert torch.equal(before, after)
    assert (before - shifted).abs().max() > 1e-3


def test_timestep_changes_the_prediction():
    model = tiny_model()
    x, t, text, lengths = inputs([8, 9])
    with torch.no_grad():
        a = model.predict_x0(x, torch.tensor([10]), text, lengths, absolute=False)
        b = model.predict_x0(x, torch.tensor([900]), text, lengths, absolute=False)
    assert (a - b).abs().max() > 1e-3


def test_forward_train_mixes_modes_padding_and_condition_dropout():
    model = tiny_model()
    x0, t0, text0, len0 = inputs([6, 9, 5], seed=0)        # 20 frames
    x1, t1, text1, len1 = inputs([11, 4], seed=1)          # 15 frames, padded to 20 with a 0-length segment
    x = torch.cat([x0, torch.cat([x1, torch.randn(1, 5, 135)], 1)])
    t = torch.tensor([500, 37])
    text = torch.cat([text0, torch.cat([text1, torch.randn(1, 1, 512)], 1)])
    lengths = torch.tensor([[6, 9, 5], [11, 4, 0]])
    relative = torch.tensor([False, True])
    drop = torch.tensor([[False, True, False], [False, False, False]])
    with torch.no_grad():
        batch = model.forward_train(x, t, text, lengths, relative, drop)
        text0_dropped = text0.clone()
        text0_dropped[:, 1] = 0
        alone0 = model.predict_x0(x0, t0, text0_dropped, len0, absolute=True)
        alone1 = model.predict_x0(x1, torch.tensor([37]), text1, len1, absolute=False)
    assert torch.allclose(batch[0], alone0[0], atol=1e-5, rtol=0)
    assert torch.allclose(batch[1, :15], alone1[0], atol=1e-5, rtol=0)
    assert torch.equal(batch[1, 15:], torch.zeros(5, 135))   # padding predicts 0


def test_training_mode_applies_dropout_and_backpropagates():
    model = tiny_model(dropout=0.5)
    x, t, text, lengths = inputs([10, 10], B=2)
    relative = torch.tensor([True, False])
    model.train()
    torch.manual_seed(1)
    a = model.forward_train(x, t, text, lengths, relative)
    torch.manual_seed(1)
    b = model.forward_train(x, t, text, lengths, relative)
    torch.manual_seed(2)
    c = model.forward_train(x, t, text, lengths, relative)
    assert torch.equal(a, b) and not torch.equal(a, c)
    model.eval()
    with torch.no_grad():
        assert torch.equal(model.forward_train(x, t, text, lengths, relative),
                           model.forward_train(x, t, text, lengths, relative))
    model = tiny_model(dropout=0.0).train()
    model.forward_train(x, t, text, lengths, relative).square().mean().backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert no_grad == []


def test_bf16_autocast_runs_and_returns_float32():
    model = tiny_model()
    x, t, text, lengths = inputs([30, 20])
    with torch.no_grad():
        reference = model.predict_x0(x, t, text, lengths, absolute=False)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model.predict_x0(x, t, text, lengths, absolute=False)
    assert low.dtype == torch.float32 and torch.isfinite(low).all()
    # bf16 keeps ~3 significant digits: the deviation stays a small fraction of the output's scale
    assert (low - reference).abs().max() < 0.05 * reference.abs().max()


def test_the_text_encoder_and_codec_are_held_beside_the_network():
    """LoadedModel holds them side by side: the network's state dict is its own, .to / .eval reach both."""
    from model_core.loaded_model import LoadedModel
    network = tiny_model()
    keys = set(network.state_dict())
    model = LoadedModel(network, torch.nn.Linear(3, 3), object())
    assert set(model.network.state_dict()) == keys and not hasattr(network, "text_encoder")
    assert model.config is network.config
    model.train()
    assert network.training and model.text_encoder.training
    model.eval().to(torch.float64)
    assert not network.training and not model.text_encoder.training
    assert model.text_encoder.weight.dtype == torch.float64
    with pytest.raises(ValueError, match="attention must be one of"):
        network.attention = "flash"


@pytest.mark.parametrize("change,message", [
    (lambda a: a.update(x=torch.randn(1, 20, 263)), r"x_t must be \[B, T, 135\]"),
    (lambda a: a.update(lengths=torch.tensor([[10, 9]])), "sum to T=20"),
    (lambda a: a.update(lengths=torch.tensor([[20, 0]])), "at least 1 frame"),
    (lambda a: a.update(lengths=torch.tensor([[10.0, 10.0]])), "integer"),
    (lambda a: a.update(lengths=torch.tensor([[True, True]])), "lengths must be an integer tensor"),
    (lambda a: a.update(text=torch.randn(1, 2, 256)), r"text_features must be \[B=1, S, 512\]"),
    (lambda a: a.update(text=torch.randn(1, 3, 512)), r"lengths must be \[B, S\]=\(1, 3\)"),
    (lambda a: a.update(t=torch.tensor([0.5])), "t must be an integer tensor"),
    (lambda a: a.update(t=torch.tensor([5000])), r"t must lie in \[0, 4999\]"),
])
def test_bad_inputs_give_clear_errors(change, message):
    model = tiny_model()
    x, t, text, lengths = inputs([10, 10])
    args = dict(x=x, t=t, text=text, lengths=lengths)
    change(args)
    with pytest.raises(ValueError, match=message):
        model.predict_x0(args["x"], args["t"], args["text"], args["lengths"], absolute=True)


def test_too_long_composition_is_refused():
    model = tiny_model(max_total_frames=50)
    x, t, text, lengths = inputs([30, 30])
    with pytest.raises(ValueError, match="exceed the supported maximum of 50"):
        model.predict_x0(x, t, text, lengths, absolute=True)


def test_tiny_config_is_small_but_keeps_the_structure():
    cfg = tiny_config()
    assert cfg.feature_dim == 135 and cfg.attention_inner_dim != cfg.latent_dim
    assert cfg.rotary_dim < cfg.dim_head


# ---- bf16 prepared once (fast_bf16.py) -----------------------------------------------------------------
def official_shaped_model(seed: int = 0) -> FlowMDM:
    """The official layout at a small width: 4 heads x 64 (inner 256 != latent), rotary on 32 of 64 channels."""
    return random_model(FlowMDMConfig(dataset="babel", latent_dim=128, layers=3, num_heads=4, dim_head=64,
                                      ff_size=256, rpe_horizon=20), seed)


def guided_batch(lengths, seed=0, t=500):
    """cond + uncond in one batch, as a guided step sends them."""
    x, _, text, lens = inputs(lengths, seed=seed)
    return (torch.cat([x, x]), torch.full((2,), t), torch.cat([text, torch.zeros_like(text)]), torch.cat([lens, lens]))


@pytest.mark.parametrize("absolute", [True, False])
def test_prepared_bf16_stays_close_to_fp32(absolute):
    """The folded bf16 plan answers what fp32 answers, as closely as bf16 autocast does (random weights)."""
    model = official_shaped_model()
    x, t, text, lengths = guided_batch([37, 50, 13, 41])
    with torch.no_grad():
        reference = model.predict_x0(x, t, text, lengths, absolute)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            autocast = model.predict_x0(x, t, text, lengths, absolute)
        prepare_bf16(model)
        prepared = model.predict_x0(x, t, text, lengths, absolute)
    assert prepared.dtype == torch.float32 and x.dtype == torch.float32
    error, autocast_error = (prepared - reference).abs(), (autocast - reference).abs()
    scale = reference.abs().max()
    # stated tolerance: max deviation within 2 % of the output's range, mean within 0.2 %, and no more
    # than twice autocast's own deviation (bf16 keeps 8 significant bits)
    assert error.max() < 0.02 * scale and error.mean() < 0.002 * scale
    assert error.max() < 2 * autocast_error.max() and error.mean() < 2 * autocast_error.mean()


def test_prepared_bf16_handles_padding_and_mixed_steps():
    """forward_train's padded, mixed absolute/relative batches (eval mode) take the plan too."""
    model = official_shaped_model(seed=1)
    x = torch.randn(2, 60, 135, generator=torch.Generator().manual_seed(3))
    text = torch.randn(2, 3, 512, generator=torch.Generator().manual_seed(4))
    lengths = torch.tensor([[20, 25, 15], [30, 18, 0]])              # sample 1: 12 frames of padding
    relative = torch.tensor([False, True])
    with torch.no_grad():
        reference = model.forward_train(x, torch.tensor([900, 40]), text, lengths, relative)
        prepare_bf16(model)
        prepared = model.forward_train(x, torch.tensor([900, 40]), text, lengths, relative)
    assert torch.equal(prepared[1, 48:], torch.zeros(12, 135))       # padding predicts 0
    assert (prepared - reference).abs().max() < 0.02 * reference.abs().max()


def test_prepared_model_is_never_autocast_again():
    """Inside a prepared model's forward autocast is off: an outer fp16 autocast changes nothing."""
    model = official_shaped_model()
    x, t, text, lengths = guided_batch([30, 20])
    prepare_bf16(model)
    with torch.no_grad():
        plain = model.predict_x0(x, t, text, lengths, absolute=False)
        with torch.autocast("cpu", dtype=torch.float16):
            wrapped = model.predict_x0(x, t, text, lengths, absolute=False)
        with resolve_precision("bf16", "cpu").context_for(model)():
            through_precision = model.predict_x0(x, t, text, lengths, absolute=False)
    assert torch.equal(plain, wrapped) and torch.equal(plain, through_precision)
    assert resolve_precision("bf16", "cpu").context_for(model) is contextlib.nullcontext


def test_fp32_stays_available_on_a_prepared_model():
    model = official_shaped_model()
    x, t, text, lengths = guided_batch([30, 20])
    with torch.no_grad():
        reference = model.predict_x0(x, t, text, lengths, absolute=True)
        prepare_bf16(model)
        with resolve_precision("fp32", "cpu").context_for(model)():
            fp32 = model.predict_x0(x, t, text, lengths, absolute=True)
        prepared = model.predict_x0(x, t, text, lengths, absolute=True)
    assert torch.equal(fp32, reference)                               # the plain fp32 forward, bit for bit
    assert not torch.equal(prepared, reference)                       # and outside it, bf16 again
    assert model.bf16_plan.active


def test_prepared_plan_follows_weight_changes():
    """Weights changed in place (load_state_dict, an optimizer step) are cast again before the next call."""
    model = official_shaped_model()
    x, t, text, lengths = guided_batch([30, 20])
    prepare_bf16(model)
    with torch.no_grad():
        before = model.predict_x0(x, t, text, lengths, absolute=False)
        model.output_process.poseFinal.bias.add_(1.0)
        after = model.predict_x0(x, t, text, lengths, absolute=False)
    assert (after - before - 1.0).abs().max() < 0.05


def test_load_model_prepares_bf16_once(tmp_path):
    """load_model(precision=...) round trip: bf16 prepares the plan, fp32 does not, auto follows the CPU."""
    from model_core.checkpoint import load_model
    from model_core.network.precision import cpu_has_native_bf16
    from model_factory import write_official_checkpoint
    path = write_official_checkpoint(tmp_path, FlowMDMConfig.tiny())
    plain, prepared = load_model(path), load_model(path, precision="bf16")
    plain, prepared = plain.network, prepared.network
    assert plain.bf16_plan is None and prepared.bf16_plan is not None
    assert (load_model(path, precision="auto").network.bf16_plan is not None) == cpu_has_native_bf16()
    state, prepared_state = plain.state_dict(), prepared.state_dict()
    assert all(torch.equal(state[k], prepared_state[k]) and prepared_state[k].dtype == state[k].dtype
               for k in state)                                        # fp32 weights untouched, same keys
    x, t, text, lengths = guided_batch([12, 10])
    with torch.no_grad():
        reference = plain.predict_x0(x, t, text, lengths, absolute=False)
        low = prepared.predict_x0(x, t, text, lengths, absolute=False)
    assert low.dtype == torch.float32
    assert (low - reference).abs().max() < 0.02 * reference.abs().max()
    with pytest.raises(ValueError, match="precision must be one of"):
        load_model(path, precision="int8")
