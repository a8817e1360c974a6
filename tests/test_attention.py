"""Banded attention equals the full masked reference, and the masks confine information as the spec says."""
import pytest
import torch

from model_core.attention import PAD_GROUP, banded_attention, naive_attention
from model_core.fast_bf16 import prepare_bf16
from model_factory import tiny_model

torch.set_num_threads(1)


def segment_groups(lengths: list[int], pad: int = 0) -> torch.Tensor:
    ids = [i for i, n in enumerate(lengths) for _ in range(n)] + [PAD_GROUP] * pad
    return torch.tensor(ids)[None]


@pytest.mark.parametrize("T,H,block", [(1, 3, None), (7, 3, 4), (40, 1, None), (64, 8, None), (150, 100, None),
                                       (333, 8, 16), (97, 20, 7)])
@pytest.mark.parametrize("layout", ["one group", "segments", "segments + padding"])
def test_banded_equals_naive(T, H, block, layout):
    gen = torch.Generator().manual_seed(T * 1000 + H)
    q, k, v = (torch.randn(2, 3, T, 16, generator=gen) for _ in range(3))
    if layout == "one group":
        group = torch.zeros(2, T, dtype=torch.long)
    else:
        pad = T // 5 if layout == "segments + padding" else 0
        cuts = torch.randint(0, 4, (2, T - pad), generator=gen).cumsum(1) // 7   # random segment boundaries
        group = torch.cat([cuts, torch.full((2, pad), PAD_GROUP)], dim=1)
    fast = banded_attention(q, k, v, group, H, block)
    reference = naive_attention(q, k, v, group, H)
    assert fast.shape == reference.shape == (2, 3, T, 16)
    assert torch.allclose(fast, reference, atol=1e-5, rtol=0)


def test_window_is_inclusive_and_groups_separate():
    """A key exactly H away is seen, H + 1 away is not; another group is never seen."""
    T, H = 30, 5
    q = torch.zeros(1, 1, T, 4)          # uniform attention over the allowed keys
    k = torch.zeros(1, 1, T, 4)
    v = torch.zeros(1, 1, T, 4)
    v[0, 0, 10 + H, 0] = 1.0             # exactly H after query 10
    v[0, 0, 10 + H + 1, 1] = 1.0         # H + 1 after query 10
    group = torch.zeros(1, T, dtype=torch.long)
    out = banded_attention(q, k, v, group, H)
    assert out[0, 0, 10, 0] == pytest.approx(1 / (2 * H + 1))
    assert out[0, 0, 10, 1] == 0.0
    group[0, 13:] = 1                    # keys 13.. now belong to another segment
    out = banded_attention(q, k, v, group, H)
    assert out[0, 0, 10, 0] == 0.0 and out[0, 0, 10, 1] == 0.0
    assert out[0, 0, 10].sum() == 0.0


def composition(T_lengths, seed=0, B=1):
    gen = torch.Generator().manual_seed(seed)
    T = sum(T_lengths)
    x = torch.randn(B, T, 135, generator=gen)
    text = torch.randn(B, len(T_lengths), 512, generator=gen)
    lengths = torch.tensor([T_lengths] * B)
    t = torch.full((B,), 500)
    return x, t, text, lengths


@pytest.mark.parametrize("absolute", [True, False])
def test_model_efficient_equals_naive(absolute):
    model = tiny_model()
    x, t, text, lengths = composition([9, 30, 4, 17], B=2)
    with torch.no_grad():
        fast = model.predict_x0(x, t, text, lengths, absolute)
        model.attention = "naive"
        reference = model.predict_x0(x, t, text, lengths, absolute)
    assert torch.allclose(fast, reference, atol=1e-5, rtol=0)


def model_with(attention: str):
    """The tiny model with the named attention; "prepared" = the bf16 plan (its own banded attention)."""
    model = tiny_model()
    if attention == "prepared":
        prepare_bf16(model)
    else:
        model.attention = attention
    return model


@pytest.mark.parametrize("attention", ["efficient", "naive", "prepared"])
def test_absolute_step_isolates_segments(attention):
    """APE step: changing other segments' motion and text leaves a segment's prediction unchanged."""
    model = model_with(attention)
    x, t, text, lengths = composition([12, 10, 14])
    x2, text2 = x.clone(), text.clone()
    x2[:, :12] += torch.randn(1, 12, 135)         # segment 0
    x2[:, 22:] += torch.randn(1, 14, 135)         # segment 2
    text2[:, [0, 2]] = torch.randn(1, 2, 512)
    with torch.no_grad():
        out = model.predict_x0(x, t, text, lengths, absolute=True)
        out2 = model.predict_x0(x2, t, text2, lengths, absolute=True)
    assert torch.allclose(out[:, 12:22], out2[:, 12:22], atol=1e-6, rtol=0)
    assert (out[:, :12] - out2[:, :12]).abs().max() > 1e-3
    # the same perturbation does reach the middle segment in a relative step
    with torch.no_grad():
        rel = model.predict_x0(x, t, text, lengths, absolute=False)
        rel2 = model.predict_x0(x2, t, text2, lengths, absolute=False)
    assert (rel[:, 12:22] - rel2[:, 12:22]).abs().max() > 1e-4


@pytest.mark.parametrize("attention", ["efficient", "naive", "prepared"])
def test_relative_step_receptive_field(attention):
    """RPE step: each attention layer reaches H frames, so frames farther than layers * H are untouched."""
    model = model_with(attention)
    H, layers = model.config.rpe_horizon, model.config.layers
    reach = layers * H                               # 16 frames for the tiny model
    x, t, text, lengths = composition([25, 30, 25])  # 80 frames, one perturbed frame at 20
    p = 20
    x2 = x.clone()
    x2[:, p] += 3.0
    with torch.no_grad():
        out = model.predict_x0(x, t, text, lengths, absolute=False)
        out2 = model.predict_x0(x2, t, text, lengths, absolute=False)
    change = (out - out2).abs().amax(dim=-1)[0]       # [T]
    far = [f for f in range(80) if abs(f - p) > reach]
    assert change[far].max() <= 1e-6
    assert change[p + H] > 1e-4 and change[p - H] > 1e-4
    assert change[p + reach] > 0 and change[p - reach] > 0   # the window is inclusive at every layer
