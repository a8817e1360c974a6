import threading

import pytest
import torch

from model_core.diffusion import schedules as diffusion

from model_core.diffusion import guidance

from model_core.diffusion import sampler
from model_core.diffusion.guidance import GuidedDenoiser


class RecordingDenoiser:
    """A deterministic x0 predictor that records how the sampler calls it."""

    def __init__(self):
        self.calls = []

    def predict_x0(self, x_t, t, text_features, lengths, absolute):
        self.calls.append({"t": t.tolist(), "absolute": absolute, "batch": x_t.shape[0],
                           "features": text_features.clone()})
        # depends on x_t, t and the text so guidance and the chain are both exercised
        per_frame = torch.repeat_interleave(text_features[..., :1], lengths[0], dim=1)
        return 0.5 * x_t + per_frame - 0.001 * t[:, None, None]


def _inputs(frames=(4, 3), feature_dim=5):
    lengths = torch.tensor([list(frames)])
    features = torch.arange(1.0, 1 + len(frames) * 8).reshape(1, len(frames), 8)
    x_T = torch.randn(1, sum(frames), feature_dim, generator=torch.Generator().manual_seed(0))
    return x_T, features, lengths


def _run(model, x_T, schedule, features, lengths, scale, fraction, method="ddpm", generator=None,
         callback=None, cancel=None, autocast=None):
    kwargs = {} if autocast is None else {"autocast": autocast}
    denoise = GuidedDenoiser(model, features, lengths, scale, fraction, schedule.num_timesteps, **kwargs)
    denoise = sampler.cancellable(denoise, cancel, schedule.num_steps)
    return sampler.sampler_named(method)(denoise, x_T, schedule, generator=generator, callback=callback)


def _absolute_steps(schedule, fraction):
    return [guidance.uses_absolute(int(t), fraction) for t in reversed(schedule.timesteps.tolist())]


def test_bpe_switch_babel_at_1000_steps_gives_124_absolute_steps_first():
    flags = _absolute_steps(diffusion.official_schedule(1000), 0.125)
    assert flags[:124] == [True] * 124 and not any(flags[124:])


def test_bpe_switch_humanml_follows_the_official_rule():
    # s = 60: t = 941 is absolute, t = 940 is relative (model/FlowMDM.py, BPE_Schedule)
    assert guidance.uses_absolute(941, 0.06) and not guidance.uses_absolute(940, 0.06)
    assert sum(_absolute_steps(diffusion.official_schedule(1000), 0.06)) == 59


def test_bpe_switch_carries_over_to_50_steps():
    schedule = diffusion.official_schedule(50)
    flags = _absolute_steps(schedule, 0.125)
    # kept timesteps round(k·999/49); those above 875 are k = 43..49 (877, 897, …, 999)
    assert flags[:7] == [True] * 7 and not any(flags[7:])
    kept = sorted(schedule.timesteps.tolist())
    assert kept[42] == 856 and kept[43] == 877


def test_bpe_fraction_extremes_and_range():
    assert not any(_absolute_steps(diffusion.official_schedule(50), 0.0))
    assert all(_absolute_steps(diffusion.official_schedule(50), 1.0))
    with pytest.raises(ValueError, match="bpe_fraction"):
        guidance.uses_absolute(10, 1.5)


def test_the_network_sees_original_timesteps_and_the_step_mode():
    model = RecordingDenoiser()
    x_T, features, lengths = _inputs()
    schedule = diffusion.official_schedule(50)
    _run(model, x_T, schedule, features, lengths, 1.0, 0.125, generator=torch.Generator().manual_seed(1))
    assert [c["t"][0] for c in model.calls] == list(reversed(schedule.timesteps.tolist()))
    assert [c["absolute"] for c in model.calls] == [True] * 7 + [False] * 43


def test_guidance_batches_cond_and_uncond_in_one_forward():
    model = RecordingDenoiser()
    x_T, features, lengths = _inputs()
    x_t, t = x_T, torch.tensor([500])
    guided = guidance.guided_x0(model, x_t, t, features, lengths, 2.5, absolute=False)
    assert len(model.calls) == 1 and model.calls[0]["batch"] == 2
    assert torch.equal(model.calls[0]["features"][0], features[0])
    assert torch.equal(model.calls[0]["features"][1], torch.zeros_like(features[0]))
    cond = RecordingDenoiser().predict_x0(x_t, t, features, lengths, False)
    uncond = RecordingDenoiser().predict_x0(x_t, t, torch.zeros_like(features), lengths, False)
    assert torch.allclose(guided, uncond + 2.5 * (cond - uncond))


@pytest.mark.parametrize("scale, zero_features", [(1.0, False), (0.0, True)])
def test_guidance_one_and_zero_use_a_single_pass(scale, zero_features):
    model = RecordingDenoiser()
    x_T, features, lengths = _inputs()
    guidance.guided_x0(model, x_T, torch.tensor([10]), features, lengths, scale, absolute=True)
    assert len(model.calls) == 1 and model.calls[0]["batch"] == 1
    assert bool((model.calls[0]["features"] == 0).all()) == zero_features


@pytest.mark.parametrize("method", ["ddpm", "ddim"])
def test_sampling_is_deterministic_per_seed(method):
    x_T, features, lengths = _inputs()
    schedule = diffusion.official_schedule(20)

    def run(seed):
        return _run(RecordingDenoiser(), x_T, schedule, features, lengths, 1.5, 0.125,
                    method=method, generator=torch.Generator().manual_seed(seed))

    assert torch.equal(run(7), run(7))
    assert torch.isfinite(run(7)).all()
    if method == "ddpm":
        assert not torch.allclose(run(7), run(8))
    else:  # DDIM with eta = 0 draws no noise: the seed only matters through x_T
        assert torch.equal(run(7), run(8))


def test_progress_is_called_once_per_step():
    x_T, features, lengths = _inputs()
    seen = []
    _run(RecordingDenoiser(), x_T, diffusion.official_schedule(12), features, lengths, 1.5, 0.125,
         generator=torch.Generator().manual_seed(0), callback=lambda step, total: seen.append((step, total)))
    assert seen == [(i, 12) for i in range(1, 13)]


def test_cancel_stops_between_steps():
    x_T, features, lengths = _inputs()
    model, token = RecordingDenoiser(), threading.Event()

    def progress(step, total):
        if step == 3:
            token.set()

    with pytest.raises(sampler.Cancelled, match="3 of 10"):
        _run(model, x_T, diffusion.official_schedule(10), features, lengths, 1.5, 0.125,
             generator=torch.Generator().manual_seed(0), callback=progress, cancel=token)
    assert len(model.calls) == 3


def test_unknown_sampler_name_is_rejected():
    with pytest.raises(ValueError, match="'ddpm' or 'ddim'"):
        sampler.sampler_named("euler")


CPUINFO_AMX = "processor : 0\nflags\t\t: fpu sse avx512f amx_bf16 amx_tile\n"
CPUINFO_PLAIN = "processor : 0\nflags\t\t: fpu sse avx2\n"


def test_auto_precision_picks_bf16_only_on_cpus_with_native_bf16():
    from model_core.network.precision import resolve_precision
    assert resolve_precision("auto", "cpu", cpuinfo=CPUINFO_AMX).name == "bf16"
    assert resolve_precision("auto", "cpu", cpuinfo=CPUINFO_PLAIN).name == "fp32"
    assert resolve_precision("fp32", "cpu", cpuinfo=CPUINFO_AMX).name == "fp32"
    assert resolve_precision("auto", "mps").name == "fp32"
    with pytest.raises(ValueError, match="one of auto, fp32, bf16, fp16"):
        resolve_precision("half", "cpu")
    with pytest.raises(ValueError, match="not supported on mps"):
        resolve_precision("bf16", "mps")


def test_bf16_autocast_runs_the_network_in_bf16_and_keeps_the_chain_fp32():
    from model_core.network.precision import resolve_precision
    layer = torch.nn.Linear(5, 5)
    seen = []

    class LinearDenoiser:
        def predict_x0(self, x_t, t, text_features, lengths, absolute):
            out = layer(x_t)
            seen.append(out.dtype)
            return out

    x_T, features, lengths = _inputs()
    precision = resolve_precision("bf16", "cpu")
    x0 = _run(LinearDenoiser(), x_T, diffusion.official_schedule(3), features, lengths, 1.0, 0.1,
              generator=torch.Generator().manual_seed(0), autocast=precision.autocast)
    assert seen == [torch.bfloat16] * 3 and x0.dtype == torch.float32


def test_the_final_timestep_runs_under_its_own_context():
    import contextlib
    used, calls = [], []

    def context(name):
        @contextlib.contextmanager
        def enter():
            used.append(name)
            yield
        return enter

    class Recorder:
        def predict_x0(self, x_t, t, text_features, lengths, absolute):
            calls.append(int(t[0]))
            return 0.5 * x_t

    x_T, features, lengths = _inputs()
    schedule = diffusion.official_schedule(4)
    denoise = GuidedDenoiser(Recorder(), features, lengths, 1.0, 0.1, schedule.num_timesteps,
                             autocast=context("reduced"), final_timestep=int(schedule.timesteps[0]),
                             final_autocast=context("fp32"))
    sampler.sampler_named("ddpm")(denoise, x_T, schedule, generator=torch.Generator().manual_seed(0))
    assert used == ["reduced"] * 3 + ["fp32"] and calls[-1] == int(schedule.timesteps[0])


def test_only_reduced_precisions_change_the_final_call():
    from model_core.network.precision import resolve_precision
    assert resolve_precision("fp32", "cpu").final_step_context_for(object()) is None
    final = resolve_precision("bf16", "cpu").final_step_context_for(object())
    with final():
        assert not torch.is_autocast_enabled("cpu")
        assert torch.nn.Linear(3, 3)(torch.ones(1, 3)).dtype == torch.float32


def test_the_schedule_carries_its_training_length():
    assert diffusion.official_schedule(50).num_timesteps == 1000
    assert diffusion.chain_schedule(10, "ddim", 500).num_timesteps == 500
    assert diffusion.chain_schedule(10, "ddim", 500).num_steps == 10


def test_samplers_are_pure_functions_of_denoise_x_and_schedule():
    """Same (denoise, x_T, schedule, seed) → same sample; the denoiser sees only (x_t, t)."""
    seen = []

    def denoise(x_t, t):
        seen.append(t)
        return 0.9 * x_t

    x_T = torch.randn(1, 6, 3, generator=torch.Generator().manual_seed(0))
    schedule = diffusion.official_schedule(8)
    a = sampler.sample_ddpm(denoise, x_T, schedule, generator=torch.Generator().manual_seed(5))
    b = sampler.sample_ddpm(denoise, x_T, schedule, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)
    assert seen[:8] == list(reversed(schedule.timesteps.tolist()))
