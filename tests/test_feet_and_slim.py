"""Foot contact / velocity loss terms and slim checkpoints (inference file + training state beside it)."""
import numpy as np
import pytest
import torch

from model_core.checkpoint import load_checkpoint, read_train_state, train_state_path
from model_core.composition import compose
from model_core.network.config import FlowMDMConfig
from model_core.network.denoiser import FlowMDM
from model_core.diffusion.schedules import official_schedule
from model_core.text.learned import LearnedTextConfig, LearnedTextEncoder
from model_core.training.__main__ import main as train_main
from model_core.training.data import collate
from model_core.training.feet import contact_mask, decoded_joints, foot_contact_loss, velocity_loss
from model_core.training.loop import TrainConfig, train, training_loss
from model_core.training.procedural import procedural_dataset
from model_core.loaded_model import LoadedModel


@pytest.fixture(scope="module")
def corpus():
    return procedural_dataset(seed=5, n_sequences=6, max_frames=None)


def corpus_model(codec, seed: int = 0) -> FlowMDM:
    torch.manual_seed(seed)
    model = FlowMDM(FlowMDMConfig.tiny(dataset="procedural", rpe_horizon=8))
    model = LoadedModel(model, LearnedTextEncoder(LearnedTextConfig(buckets=64, dim=32, layers=1, heads=2, ff_size=32,
                                                              ngram_buckets=64)), codec)
    return model


def test_decoded_corpus_features_give_back_the_corpus_feet(corpus):
    from model_core.corpus.generate import build_corpus

    dataset, codec = corpus
    real = build_corpus(5, 1)[0]
    joints = decoded_joints(codec, dataset.samples[0].features[None])[0]
    # heights are absolute; the horizontal path is the corpus's turned about Z to the canonical heading
    np.testing.assert_allclose(joints[..., 2].numpy(), real.joints[..., 2].numpy(), atol=2e-3)


def test_foot_contact_term_is_zero_on_planted_corpus_feet_and_positive_for_a_skating_foot(corpus):
    dataset, codec = corpus
    batch = collate(dataset.samples)
    mask = contact_mask(decoded_joints(codec, batch.features), batch.valid, 30.0)
    assert mask.float().mean() > 0.2  # the corpus stands on its feet most of the time
    real = foot_contact_loss(codec, batch.features, batch.features, batch.valid, 30.0)
    assert real.max() < 0.03 ** 2  # (m/s)^2: the corpus feet barely move where they are planted

    raw = codec.denormalize(batch.features)
    raw[..., 1] += 0.5 / 30  # the root (and every joint with it) slides 0.5 m/s along canonical x
    skating = foot_contact_loss(codec, codec.normalize(raw), batch.features, batch.valid, 30.0)
    assert skating.min() > 0.2  # about 0.5^2, more where the training foot was also moving a little
    assert skating.max() < 0.3


def test_foot_contact_term_has_gradients_through_forward_kinematics(corpus):
    dataset, codec = corpus
    batch = collate(dataset.samples[:2])
    predicted = (batch.features + 0.1 * torch.randn_like(batch.features)).requires_grad_(True)
    foot_contact_loss(codec, predicted, batch.features, batch.valid, 30.0).sum().backward()
    assert predicted.grad[..., 3:].abs().sum() > 0  # the joint rotations move the feet too
    assert predicted.grad[..., 1:3].abs().sum() > 0


def test_velocity_term_is_zero_for_the_target_and_ignores_padding(corpus):
    dataset, _ = corpus
    batch = collate(dataset.samples[:3])
    assert velocity_loss(batch.features, batch.features, batch.valid).abs().max() == 0
    shifted = batch.features + 1.0  # a constant offset changes no velocity
    assert velocity_loss(shifted, batch.features, batch.valid).abs().max() < 1e-10
    noisy = batch.features + torch.randn_like(batch.features) * batch.valid[..., None]
    assert velocity_loss(noisy, batch.features, batch.valid).min() > 1.0


def test_the_terms_add_to_the_x0_loss_and_zero_weights_are_the_old_loss_exactly(corpus, monkeypatch):
    dataset, codec = corpus
    model = corpus_model(codec)
    batch = collate(dataset.samples[:3])
    schedule = official_schedule(1000, 1000)
    predicted = batch.features + 0.3 * torch.randn(batch.features.shape, generator=torch.Generator().manual_seed(1))
    monkeypatch.setattr(model.network, "forward_train", lambda *args, **kwargs: predicted)

    def loss(**weights):
        return training_loss(model, batch, schedule, torch.Generator().manual_seed(0), **weights)[0]

    plain = loss()
    assert torch.equal(loss(lambda_fc=0.0, lambda_vel=0.0), plain)
    t = training_loss(model, batch, schedule, torch.Generator().manual_seed(0))[2]
    signal = schedule.alphas_cumprod[t].float()  # the foot term counts as much as x_t still shows the motion
    assert 0 < signal.min() < signal.max() < 1
    fc = (signal * foot_contact_loss(codec, predicted, batch.features, batch.valid, 30.0)).mean()
    vel = velocity_loss(predicted, batch.features, batch.valid).mean()
    assert fc > 0 and vel > 0
    torch.testing.assert_close(loss(lambda_fc=2.0), plain + 2.0 * fc)
    torch.testing.assert_close(loss(lambda_vel=0.5), plain + 0.5 * vel)


@pytest.mark.parametrize("field", ["lambda_fc", "lambda_vel"])
def test_negative_loss_weights_are_refused(field):
    with pytest.raises(ValueError, match=field.replace("_", "-")):
        TrainConfig(**{field: -1.0})


def test_slim_checkpoint_composes_like_the_full_one_and_keeps_the_training_state_beside_it(corpus, tmp_path):
    dataset, codec = corpus
    model = corpus_model(codec)
    config = TrainConfig(steps=3, batch_size=2, save_every=100, lambda_fc=1.0, lambda_vel=1.0)
    state = train(model, dataset, config, tmp_path / "full.pt", log=lambda _: None, progress=False)
    train(corpus_model(codec), dataset, config, tmp_path / "slim.pt", log=lambda _: None, progress=False, slim=True)

    full, slim = load_checkpoint(tmp_path / "full.pt"), load_checkpoint(tmp_path / "slim.pt")
    assert full.train_state is not None and slim.train_state is None
    assert (tmp_path / "slim.pt").stat().st_size < 0.5 * (tmp_path / "full.pt").stat().st_size
    beside = read_train_state(tmp_path / "slim.pt")
    assert train_state_path(tmp_path / "slim.pt") == tmp_path / "slim.train.pt"
    assert beside["step"] == state["step"] == 3
    assert read_train_state(tmp_path / "full.pt") is None
    segments = [("walk forward", 30), ("jump", 30)]
    a = compose(full.model, segments, steps=3, seed=0)
    b = compose(slim.model, segments, steps=3, seed=0)
    np.testing.assert_array_equal(np.asarray(a.joints), np.asarray(b.joints))


def test_cli_resumes_a_slim_run_from_the_file_beside_it(tmp_path, capsys):
    out = tmp_path / "run.pt"
    common = ["--preset", "tiny", "--sequences", "4", "--batch-size", "2", "--threads", "1", "--slim",
              "--lambda-fc", "1", "--out", str(out)]
    assert train_main(common + ["--steps", "2"]) == 0
    assert load_checkpoint(out).train_state is None and read_train_state(out)["step"] == 2
    assert train_main(common + ["--steps", "3", "--resume"]) == 0
    assert read_train_state(out)["step"] == 3
    train_state_path(out).unlink()
    assert train_main(common + ["--steps", "4", "--resume"]) == 2
    assert "no training state" in capsys.readouterr().err
