"""Checkpoints: official state dict + args.json, the project's own format, and clear errors for bad files."""
import json

import pytest
import torch

from model_core.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint
from model_core.loaded_model import LoadedModel
from model_core.network.config import FlowMDMConfig
from model_factory import tiny_config, tiny_model, write_official_checkpoint, write_own_checkpoint

torch.set_num_threads(1)


def sample_inputs(J=135, lengths=(7, 9, 6), seed=0):
    gen = torch.Generator().manual_seed(seed)
    T = sum(lengths)
    return (torch.randn(1, T, J, generator=gen), torch.tensor([640]),
            torch.randn(1, len(lengths), 512, generator=gen), torch.tensor([list(lengths)]))


def predictions(model, inputs):
    """x0 of a network, or of a loaded model's network, both ways (absolute and relative)."""
    network = model.network if isinstance(model, LoadedModel) else model
    with torch.no_grad():
        return [network.predict_x0(*inputs, absolute=a) for a in (True, False)]


# ---- args.json ------------------------------------------------------------------------------------------
def test_args_json_maps_official_fields():
    args = {"dataset": "humanml", "latent_dim": 512, "layers": 8, "num_heads": 4, "rpe_horizon": 150,
            "cond_mask_prob": 0.1, "diffusion_steps": 1000, "noise_schedule": "cosine", "sigma_small": True,
            "bpe_training_ratio": 0.5, "bpe_denoising_step": 100, "lr": 1e-4, "save_dir": "x", "cuda": True}
    cfg = FlowMDMConfig.from_args_json(args)
    assert (cfg.feature_dim, cfg.fps, cfg.rpe_horizon, cfg.guidance) == (263, 20.0, 150, 2.5)
    assert cfg.bpe_fraction == pytest.approx(0.06)            # README value, not args.json's bpe_denoising_step
    assert (cfg.min_segment_frames, cfg.max_segment_frames) == (40, 196)
    assert (cfg.dim_head, cfg.ff_size, cfg.attention_inner_dim) == (64, 1024, 256)
    babel = FlowMDMConfig.from_args_json({**args, "dataset": "babel", "rpe_horizon": -1})
    assert (babel.feature_dim, babel.fps, babel.rpe_horizon, babel.guidance) == (135, 30.0, 200, 1.5)
    assert babel.bpe_fraction == pytest.approx(0.125)
    assert cfg.sampling_steps == babel.sampling_steps == 50   # official checkpoints: the engine's 50 steps


def test_args_json_missing_or_unsupported_fields():
    with pytest.raises(ValueError, match=r"lacks required field\(s\) \['rpe_horizon'\]"):
        FlowMDMConfig.from_args_json({"dataset": "babel", "latent_dim": 512, "layers": 8, "num_heads": 4})
    with pytest.raises(ValueError, match="dataset 'kit' is not supported"):
        FlowMDMConfig.from_args_json({"dataset": "kit", "latent_dim": 512, "layers": 8, "num_heads": 4,
                                      "rpe_horizon": 100})


def test_config_dict_round_trip():
    cfg = tiny_config(dataset="procedural", rpe_horizon=5)
    assert FlowMDMConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.warns(UserWarning, match="unknown config keys"):
        assert FlowMDMConfig.from_dict({**cfg.to_dict(), "future_field": 1}) == cfg


# ---- official files --------------------------------------------------------------------------------------
def test_full_size_official_checkpoint_loads_with_identical_outputs(tmp_path):
    config = FlowMDMConfig(dataset="babel")
    path = write_official_checkpoint(tmp_path, config, seed=3)
    state = torch.load(path, weights_only=True)
    assert len(state) == 132 and "clip_model.positional_embedding" not in state
    assert json.loads((tmp_path / "args.json").read_text())["rpe_horizon"] == 100
    model = load_model(path)
    assert model.config == config and not model.network.training
    reference = model_from_state(state, config)
    inputs = sample_inputs()
    for loaded, expected in zip(predictions(model, inputs), predictions(reference, inputs)):
        assert torch.equal(loaded, expected)


def model_from_state(state, config):
    from model_core.network.denoiser import FlowMDM
    model = FlowMDM(config)
    model.load_state_dict(state)
    return model.eval()


def test_official_checkpoint_attaches_clip_encoder_and_codec(tmp_path):
    from model_core.motion.codecs import BabelCodec, HumanMLCodec
    from model_core.text import ClipTextEncoder
    babel = load_model(write_official_checkpoint(tmp_path / "babel", tiny_config()))
    humanml = load_model(write_official_checkpoint(tmp_path / "hml", tiny_config(dataset="humanml")))
    assert isinstance(babel.text_encoder, ClipTextEncoder) and not babel.text_encoder.hml_20_tokens
    assert isinstance(humanml.text_encoder, ClipTextEncoder) and humanml.text_encoder.hml_20_tokens
    assert isinstance(babel.codec, BabelCodec) and isinstance(humanml.codec, HumanMLCodec)
    assert not babel.text_encoder.loaded                      # CLIP is read only when encoding


def test_missing_clip_file_is_reported_when_encoding(tmp_path, monkeypatch):
    monkeypatch.delenv("FLOWMDM_CLIP", raising=False)
    with pytest.raises(FileNotFoundError, match="CLIP"):
        load_model(write_official_checkpoint(tmp_path, tiny_config()), clip_path=tmp_path / "ViT-B-32.pt")
    model = load_model(tmp_path / "model000000001.pt")       # no clip path: loads, fails only at encode
    with pytest.raises(FileNotFoundError, match="CLIP"):
        model.text_encoder.encode(["walk forward"])


def test_tolerated_and_regenerable_keys(tmp_path):
    path = write_official_checkpoint(tmp_path, tiny_config())
    reference = predictions(load_model(path), sample_inputs())
    state = torch.load(path, weights_only=True)
    state["t_pos_encoder.pe"] = torch.zeros(5000, 1, 64)
    state["seqTransEncoder.attn_layers.rotary_pos_emb.last_timestep"] = torch.tensor(999)
    torch.save(state, path)
    assert all(torch.equal(a, b) for a, b in zip(predictions(load_model(path), sample_inputs()), reference))
    for key in ("sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe",
                "seqTransEncoder.attn_layers.rotary_pos_emb.relative.inv_freq"):
        del state[key]
    torch.save(state, path)
    assert all(torch.equal(a, b) for a, b in zip(predictions(load_model(path), sample_inputs()), reference))


def test_missing_args_json_says_where_it_was_looked_for(tmp_path):
    path = write_official_checkpoint(tmp_path, tiny_config())
    (tmp_path / "args.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"args.json not found at .*args.json.*next to model\*.pt"):
        load_model(path)


def test_args_json_that_does_not_fit_the_weights(tmp_path):
    path = write_official_checkpoint(tmp_path, tiny_config())
    args = json.loads((tmp_path / "args.json").read_text())
    (tmp_path / "args.json").write_text(json.dumps({**args, "dataset": "humanml"}))
    with pytest.raises(CheckpointError, match=r"poseEmbedding.weight: file \(64, 135\) vs model \(64, 263\)"):
        load_model(path)
    (tmp_path / "args.json").write_text(json.dumps({**args, "layers": 3}))
    with pytest.raises(CheckpointError, match=r"14 missing key\(s\) \[seqTransEncoder.attn_layers"
                                              r".layers.4.*the file has 2 layers, .* says 3"):
        load_model(path)
    (tmp_path / "args.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="args.json"):
        load_model(path)


def test_missing_and_unexpected_keys_are_named(tmp_path):
    path = write_official_checkpoint(tmp_path, tiny_config())
    state = torch.load(path, weights_only=True)
    del state["embed_text.bias"]
    state["decoder.extra.weight"] = torch.zeros(2)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match=r"1 missing key\(s\) \[embed_text.bias\], "
                                              r"1 unexpected key\(s\) \[decoder.extra.weight\]"):
        load_model(path)


def test_bad_files_give_clear_errors(tmp_path):
    good = write_official_checkpoint(tmp_path / "good", tiny_config())
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match=r"cannot be read as a torch checkpoint.*expected an official "
                                              r"FlowMDM state dict .*seqTransEncoder.project_in.weight"):
        load_model(truncated)
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match="cannot be read as a torch checkpoint"):
        load_model(text)
    foreign = tmp_path / "foreign.pt"
    torch.save(torch.nn.Linear(2, 2).state_dict(), foreign)
    with pytest.raises(CheckpointError, match=r"expected an official FlowMDM state dict.*found \['bias', 'weight'\]"):
        load_model(foreign)
    pickled_code = tmp_path / "code.pt"
    torch.save(torch.nn.Linear(2, 2), pickled_code)          # a whole module: needs code to unpickle
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_model(pickled_code)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load_model(tmp_path / "absent.pt")


# ---- own format ------------------------------------------------------------------------------------------
def test_own_format_round_trip_with_config_codec_and_train_state(tmp_path):
    from model_core.motion.codecs import BabelCodec
    model = tiny_model(seed=5, dataset="procedural", rpe_horizon=6)
    codec = BabelCodec.from_stats(torch.linspace(-1, 1, 135), torch.linspace(0.5, 2, 135))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()
    model.forward_train(*sample_inputs()[:4], relative_mask=torch.tensor([True])).square().mean().backward()
    optimizer.step()
    model.eval()
    train_state = {"step": 1, "optimizer": optimizer.state_dict(), "seed": 0}
    path = write_own_checkpoint(tmp_path / "ckpt" / "demo.pt", LoadedModel(model, codec=codec), train_state)

    loaded = load_checkpoint(path)
    assert loaded.kind == "own" and loaded.model.config == model.config
    assert all(torch.equal(a, b) for a, b in zip(predictions(loaded.model, sample_inputs()),
                                                 predictions(model, sample_inputs())))
    assert torch.equal(loaded.model.codec.mean, codec.mean)
    assert torch.equal(loaded.model.codec.std, codec.std)
    assert loaded.train_state["step"] == 1
    resumed = torch.optim.AdamW(loaded.model.network.parameters(), lr=1e-4)
    resumed.load_state_dict(loaded.train_state["optimizer"])
    first = next(iter(resumed.state.values()))
    assert torch.equal(first["exp_avg"], next(iter(optimizer.state.values()))["exp_avg"])
    state = torch.load(path, weights_only=True)["model"]
    assert "sequence_pos_encoder.pe" not in state              # formula buffers are not stored


def test_own_format_keeps_a_learned_text_encoder(tmp_path):
    from model_core.text import LearnedTextConfig, LearnedTextEncoder
    torch.manual_seed(0)
    model = LoadedModel(tiny_model(), LearnedTextEncoder(LearnedTextConfig()).eval())
    path = save_checkpoint(tmp_path / "m.pt", model, extra={"command": "train --seed 0"})
    loaded = load_checkpoint(path)
    assert isinstance(loaded.model.text_encoder, LearnedTextEncoder)
    assert loaded.extra == {"command": "train --seed 0"}
    texts = ["walk forward", "jump in place"]
    with torch.no_grad():
        assert torch.equal(loaded.model.text_encoder.encode(texts), model.text_encoder.encode(texts))


def test_unknown_own_format_version(tmp_path):
    path = tmp_path / "future.pt"
    torch.save({"format": "flowmdm-blender/9", "model": {}}, path)
    with pytest.raises(CheckpointError, match="unsupported checkpoint format 'flowmdm-blender/9'"):
        load_model(path)


# ---- hostile or damaged files ---------------------------------------------------------------------------
def _with_args(folder, **changes):
    args = json.loads((folder / "args.json").read_text())
    (folder / "args.json").write_text(json.dumps({**args, **changes}))


@pytest.mark.parametrize("field, value", [("diffusion_steps", 1e9), ("latent_dim", 200000), ("layers", 100000),
                                          ("num_heads", 5000), ("ff_size", 10 ** 8), ("rpe_horizon", 10 ** 7),
                                          ("layers", 0), ("latent_dim", 512.5), ("layers", True), ("num_heads", "4")])
def test_absurd_sizes_are_refused_before_anything_is_allocated(tmp_path, monkeypatch, field, value):
    import model_core.checkpoint as checkpoint

    path = write_official_checkpoint(tmp_path, tiny_config())
    _with_args(tmp_path, **{field: value})

    def never(config):
        raise AssertionError("a model was allocated")
    monkeypatch.setattr(checkpoint, "FlowMDM", never)
    with pytest.raises(CheckpointError, match=rf"args.json: field '{field}'"):
        load_model(path)


def test_a_model_too_large_in_total_is_refused_by_its_size(tmp_path, monkeypatch):
    import model_core.checkpoint as checkpoint

    path = write_official_checkpoint(tmp_path, tiny_config())
    _with_args(tmp_path, latent_dim=4096, layers=64, ff_size=32768, num_heads=64)
    monkeypatch.setattr(checkpoint, "FlowMDM", None)  # (~35 billion weights: never try to build it)
    with pytest.raises(CheckpointError, match=r"args.json: fields 'latent_dim' .* ~\d+\.\d billion weights"):
        load_model(path)
    official = FlowMDMConfig(dataset="babel")
    assert 5e6 < official.estimated_parameters < 2e7  # the bound is ~80x the official model


@pytest.mark.parametrize("changes, message", [
    ({"noise_schedule": "linear"}, r"field 'noise_schedule' is 'linear'; this engine implements only the 'cosine'"),
    ({"sigma_small": False}, r"field 'sigma_small' is False; .*sigma_small: true"),
])
def test_unsupported_diffusion_settings_are_refused(tmp_path, changes, message):
    path = write_official_checkpoint(tmp_path, tiny_config())
    _with_args(tmp_path, **changes)
    with pytest.raises(CheckpointError, match=rf"args.json: {message}"):
        load_model(path)


def test_own_format_config_errors_name_the_file_and_the_field(tmp_path):
    path = write_own_checkpoint(tmp_path / "own.pt", tiny_model())
    payload = torch.load(path, weights_only=True)
    payload["config"]["latent_dim"] = 200000
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=r"own.pt: stored config is invalid \(field 'latent_dim' = 200000 is "
                                              r"outside the supported range 2–4096"):
        load_model(path)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_nan_or_inf_weights_are_refused(tmp_path, bad):
    path = write_official_checkpoint(tmp_path, tiny_config())
    state = torch.load(path, weights_only=True)
    state["seqTransEncoder.attn_layers.layers.1.1.ff.3.weight"][3, 5] = bad
    torch.save(state, path)
    with pytest.raises(CheckpointError, match=r"1 tensor\(s\) hold NaN or Inf values "
                                              r"\[seqTransEncoder.attn_layers.layers.1.1.ff.3.weight\]"):
        load_model(path)
    own = tmp_path / "own.pt"
    model = tiny_model()
    with torch.no_grad():
        model.embed_text.bias[0] = bad
    write_own_checkpoint(own, model)
    with pytest.raises(CheckpointError, match=r"NaN or Inf values \[embed_text.bias\]"):
        load_model(own)


def test_unknown_extra_buffers_in_an_official_file_are_warned_about_and_ignored(tmp_path):
    path = write_official_checkpoint(tmp_path, tiny_config())
    reference = predictions(load_model(path), sample_inputs())
    state = torch.load(path, weights_only=True)
    state["seqTransEncoder.attn_layers.rotary_pos_emb.cached_freqs"] = torch.ones(4, 8)
    state["embed_timestep.extra_buffer"] = torch.zeros(3)
    torch.save(state, path)
    with pytest.warns(UserWarning, match=r"ignoring 2 unknown extra key\(s\) \[seqTransEncoder.attn_layers"
                                         r".rotary_pos_emb.cached_freqs, embed_timestep.extra_buffer\]"):
        model = load_model(path)
    assert all(torch.equal(a, b) for a, b in zip(predictions(model, sample_inputs()), reference))
    # extra layers are not buffers: a file with more layers than args.json says is still an error
    _with_args(tmp_path, layers=1)
    with pytest.raises(CheckpointError, match=r"the file has 2 layers, .* says 1"):
        load_model(path)
