"""Training pipeline: the loss goes down, a resumed run equals an uninterrupted one, dataset adapters read
tiny files written in the Babel and HumanML3D layouts."""
import json

import numpy as np
import pytest
import torch

from model_core.checkpoint import load_checkpoint
from model_core.motion.codecs.babel import BabelCodec
from model_core.network.config import FlowMDMConfig
from model_core.network.denoiser import FlowMDM
from model_core.diffusion.schedules import official_schedule
from model_core.motion.rotations import axis_angle_to_matrix
from model_core.text.learned import LearnedTextConfig, LearnedTextEncoder
from model_core.training.babel_data import babel_dataset, chains, contiguous_durations, label_segments
from model_core.training.data import MotionDataset, MotionSample, collate
from model_core.training.humanml_data import humanml_dataset
from model_core.training.loop import TrainConfig, learning_rate, train, training_loss
from model_core.loaded_model import LoadedModel

TEXTS = ["walk forward", "jump in place", "wave the right hand"]


def structured_dataset(n: int = 24, seed: int = 0) -> MotionDataset:
    """Smooth per-text patterns (a sinusoid whose phase and frequency depend on the text) with noise."""
    g = torch.Generator().manual_seed(seed)
    samples = []
    for _ in range(n):
        lengths = [int(torch.randint(10, 20, (1,), generator=g)) for _ in range(2)]
        texts = [TEXTS[int(torch.randint(0, 3, (1,), generator=g))] for _ in lengths]
        parts = []
        for text, length in zip(texts, lengths):
            k = TEXTS.index(text) + 1
            frames = torch.arange(length)[:, None].float()
            parts.append(torch.sin(frames * 0.2 * k + torch.arange(135)[None] * 0.1 * k))
        samples.append(MotionSample(torch.cat(parts) + 0.05 * torch.randn(sum(lengths), 135, generator=g),
                                    texts, lengths))
    return MotionDataset(samples, "synthetic")


def tiny_trainable_model(seed: int = 0) -> FlowMDM:
    torch.manual_seed(seed)
    model = FlowMDM(FlowMDMConfig.tiny(dataset="procedural", rpe_horizon=8))
    model = LoadedModel(model, LearnedTextEncoder(LearnedTextConfig(buckets=64, dim=32, layers=1, heads=2, ff_size=32)), BabelCodec.bundled())
    return model


def fixed_loss(model, batch) -> float:
    schedule = official_schedule(1000, 1000)
    model.eval()
    with torch.no_grad():
        return training_loss(model, batch, schedule, torch.Generator().manual_seed(123))[0].item()


def test_collate_pads_frames_and_segments():
    a = MotionSample(torch.ones(5, 135), ["a", "b"], [2, 3])
    b = MotionSample(torch.ones(3, 135), ["c"], [3])
    batch = collate([a, b])
    assert batch.features.shape == (2, 5, 135)
    assert batch.lengths.tolist() == [[2, 3], [3, 0]]
    assert batch.valid.tolist() == [[True] * 5, [True] * 3 + [False] * 2]
    assert batch.features[1, 3:].abs().sum() == 0


def test_sample_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="sum to 4"):
        MotionSample(torch.zeros(5, 135), ["a"], [4])


def test_training_lowers_the_loss(tmp_path):
    torch.manual_seed(0)
    data = structured_dataset()
    probe = collate(data.samples[:16])
    model = tiny_trainable_model()
    before = fixed_loss(model, probe)
    train(model, data, TrainConfig(steps=60, batch_size=8, lr=3e-3, save_every=1000, log_every=20),
          tmp_path / "run.pt", log=lambda _: None, progress=False)
    after = fixed_loss(model, probe)
    assert after < 0.7 * before, (before, after)


@pytest.mark.parametrize("root_weight", [1.0, 8.0])
def test_root_weight_rescales_the_root_channels_of_the_loss(monkeypatch, root_weight):
    """A unit error only in the 9 Babel root channels (or only in the other 126) costs exactly its
    share of the weights, which sum to 135; weight 1 is the official plain mean."""
    model = tiny_trainable_model()
    batch = collate(structured_dataset(4).samples)
    schedule = official_schedule(1000, 1000)
    root = BabelCodec.root_channels
    expected = {True: root * root_weight / (root * root_weight + 135 - root),
                False: (135 - root) / (root * root_weight + 135 - root)}
    for in_root, want in expected.items():
        error = torch.zeros(135)
        error[:root] = float(in_root)
        error[root:] = float(not in_root)
        monkeypatch.setattr(model.network, "forward_train", lambda *args, **kwargs: batch.features + error)
        loss = training_loss(model, batch, schedule, torch.Generator().manual_seed(0), root_weight=root_weight)[0]
        assert loss.item() == pytest.approx(want, rel=1e-6)


@pytest.mark.parametrize("root_weight", [0.0, -2.0])
def test_a_root_weight_that_is_not_positive_is_refused(root_weight):
    with pytest.raises(ValueError, match="root weight must be positive"):
        TrainConfig(root_weight=root_weight)


@pytest.mark.parametrize("anneal_steps", [0, 2])
def test_resumed_run_equals_uninterrupted_run(tmp_path, anneal_steps):
    """Also with an anneal added on resume: the first half at a constant rate is the same either way."""
    data = structured_dataset()
    straight = tiny_trainable_model()
    state = train(straight, data, TrainConfig(steps=6, batch_size=4, save_every=100, anneal_steps=anneal_steps),
                  tmp_path / "a.pt", log=lambda _: None, progress=False)
    assert [h["step"] for h in state["history"]] == [6]

    first = tiny_trainable_model()
    train(first, data, TrainConfig(steps=3, batch_size=4, save_every=100), tmp_path / "b.pt",
          log=lambda _: None, progress=False)
    checkpoint = load_checkpoint(tmp_path / "b.pt")
    assert checkpoint.train_state["step"] == 3
    resumed = checkpoint.model
    resumed.text_encoder.requires_grad_(True)
    train(resumed, data, TrainConfig(steps=6, batch_size=4, save_every=100, anneal_steps=anneal_steps),
          tmp_path / "b.pt", resume_state=checkpoint.train_state, log=lambda _: None, progress=False)
    for (name, p), q in zip(straight.network.state_dict().items(), resumed.network.state_dict().values()):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-6, msg=name)
    for p, q in zip(straight.text_encoder.state_dict().values(), resumed.text_encoder.state_dict().values()):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-6)


def test_anneal_decays_the_learning_rate_linearly_over_the_last_steps():
    config = TrainConfig(steps=10, lr=1e-3, anneal_steps=4)
    assert [learning_rate(config, step) for step in range(10)] == pytest.approx(
        [1e-3] * 6 + [1e-3, 0.75e-3, 0.5e-3, 0.25e-3])
    assert {learning_rate(TrainConfig(steps=10, lr=1e-3), step) for step in range(10)} == {1e-3}


def test_the_optimizer_takes_the_learning_rate_of_the_config_not_of_the_stored_state(tmp_path):
    data = structured_dataset()
    model = tiny_trainable_model()
    train(model, data, TrainConfig(steps=2, batch_size=4, lr=5e-3), tmp_path / "a.pt", log=lambda _: None,
          progress=False)
    checkpoint = load_checkpoint(tmp_path / "a.pt")
    assert [g["lr"] for g in checkpoint.train_state["optimizer"]["param_groups"]] == [5e-3]
    checkpoint.model.text_encoder.requires_grad_(True)
    state = train(checkpoint.model, data, TrainConfig(steps=6, batch_size=4, lr=1e-3, anneal_steps=4),
                  tmp_path / "a.pt", resume_state=checkpoint.train_state, log=lambda _: None, progress=False)
    assert [g["lr"] for g in state["optimizer"]["param_groups"]] == [pytest.approx(0.25e-3)]


@pytest.mark.parametrize("anneal_steps", [-1, 11])
def test_an_anneal_outside_the_run_is_refused(anneal_steps):
    with pytest.raises(ValueError, match="anneal-steps must be between 0"):
        TrainConfig(steps=10, anneal_steps=anneal_steps)


def test_humanml_layout(tmp_path):
    root = tmp_path / "HumanML3D"
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    rng = np.random.default_rng(0)
    np.save(root / "Mean.npy", np.zeros(263, np.float32))
    np.save(root / "Std.npy", np.ones(263, np.float32))
    np.save(root / "new_joint_vecs" / "000001.npy", rng.standard_normal((120, 263)).astype(np.float32))
    np.save(root / "new_joint_vecs" / "000002.npy", rng.standard_normal((30, 263)).astype(np.float32))  # too short
    (root / "texts" / "000001.txt").write_text(
        "a person walks forward.#a/DET person/NOUN walk/VERB#0.0#0.0\n"
        "then the person jumps.#then/ADV person/NOUN jump/VERB#2.0#5.0\n"
        "a tiny part.#a/DET part/NOUN#0.0#1.0\n")
    (root / "texts" / "000002.txt").write_text("short clip.#short/ADJ clip/NOUN#0.0#0.0\n")
    (root / "train.txt").write_text("000001\n000002\n000003\n")
    dataset, codec = humanml_dataset(root)
    assert [s.texts for s in dataset.samples] == [["a person walks forward."], ["then the person jumps."]]
    assert [s.lengths for s in dataset.samples] == [[120], [60]]
    assert dataset.feature_dim == 263


def test_humanml_layout_missing_folder_is_explained(tmp_path):
    with pytest.raises(FileNotFoundError, match="HumanML3D release folder"):
        humanml_dataset(tmp_path)


def test_babel_chains_follow_the_official_worked_example():
    """The worked example of babel_flowmdm.py's BABEL segment chaining (fps 30, N = 300)."""
    labels = [("walk", 0, 2), ("transition", 2, 2.5), ("turn left", 2.5, 4), ("stand", 4, 4.2),
              ("jump", 4.2, 6), ("wave", 6.5, 7)]
    spans = label_segments({"frame_ann": {"labels": [
        {"proc_label": l, "start_t": a, "end_t": b} for l, a, b in labels]}}, 300, 30)
    found = {tuple(spans[s] for s in c): contiguous_durations(c) for c in chains(spans)}
    assert found == {("walk", "turn left", "stand", "jump"): [68, 53, 6, 53],
                     ("turn left", "stand", "jump"): [46, 6, 53],
                     ("stand", "jump"): [7, 53]}


def test_babel_layout(tmp_path):
    joblib = pytest.importorskip("joblib")
    root = tmp_path / "babel"
    (root / "babel-smplh-30fps-male").mkdir(parents=True)
    (root / "babel-teach").mkdir()
    rng = np.random.default_rng(0)
    sequence = {"poses": rng.normal(0, 0.2, (300, 156)), "trans": rng.normal(0, 0.1, (300, 3)),
                "fps": 30, "babel_id": "7", "fname": "CMU/CMU/01/01_01_poses.npz"}
    joblib.dump([sequence, {**sequence, "babel_id": "8"}], root / "babel-smplh-30fps-male" / "train.pth.tar")
    labels = [("transition", 0, 1), ("walk", 1, 3), ("sit", 2.8, 5)]
    (root / "babel-teach" / "train.json").write_text(json.dumps({
        "7": {"babel_sid": 7, "seq_ann": None, "frame_ann": {"labels": [
            {"proc_label": l, "start_t": a, "end_t": b} for l, a, b in labels]}},
        "8": {"babel_sid": 8, "seq_ann": None, "frame_ann": None}}))
    dataset, codec = babel_dataset(root)
    assert sorted((s.texts, s.lengths) for s in dataset.samples) == [
        (["transition", "walk", "sit"], [31, 57, 62]), (["walk", "sit"], [58, 62])]
    sample = next(s for s in dataset.samples if s.texts == ["walk", "sit"])
    assert sample.features.shape == (120, 135)
    rotmats, _ = codec.decode(sample.features)
    body = torch.from_numpy(sequence["poses"][30:150, 3:66].reshape(-1, 21, 3)).float()
    torch.testing.assert_close(rotmats[:, 1:], axis_angle_to_matrix(body), atol=1e-4, rtol=0)


def test_window_keeps_the_texts_of_the_frames_it_keeps():
    sample = MotionSample(torch.arange(10.0)[:, None].expand(10, 135), ["a", "b", "c"], [3, 4, 3])
    part = sample.window(2, 5)
    assert part.texts == ["a", "b"] and part.lengths == [1, 4]
    assert part.features[:, 0].tolist() == [2, 3, 4, 5, 6]
    assert sample.window(7, 3).texts == ["c"]


def test_long_samples_are_cut_to_max_frames():
    data = MotionDataset(structured_dataset().samples, "synthetic", max_frames=12)
    batch = data.random_batch(8, torch.Generator().manual_seed(0))
    assert batch.features.shape[1] == 12
    assert (batch.lengths.sum(dim=1) == 12).all()


def test_bands_without_samples_are_logged_as_missing_not_zero(tmp_path):
    lines = []
    state = train(tiny_trainable_model(), structured_dataset(), TrainConfig(steps=1, batch_size=1, save_every=10),
                  tmp_path / "one.pt", log=lines.append, progress=False)
    bands = state["history"][0]["bands"]
    assert sum(b is not None for b in bands) == 1          # one sample → one timestep band
    assert state["history"][0]["loss"] == next(b for b in bands if b is not None)
    assert lines[0].count("–") == 3


def test_warm_start_copies_matching_weights_and_keeps_new_ones_fresh(tmp_path):
    from model_core.checkpoint import load_checkpoint
    from model_core.training.__main__ import main
    from model_core.training.warm_start import warm_start

    donor_path = tmp_path / "donor.pt"
    assert main(["--preset", "tiny", "--sequences", "6", "--steps", "2", "--batch-size", "2", "--log-every", "1",
                 "--out", str(donor_path)]) == 0
    donor = load_checkpoint(donor_path).model
    out = tmp_path / "warm.pt"
    assert main(["--preset", "tiny", "--sequences", "6", "--steps", "1", "--batch-size", "2", "--lr", "0",
                 "--init-from", str(donor_path), "--out", str(out)]) == 0
    warm = load_checkpoint(out).model
    for name, value in donor.network.state_dict().items():  # lr 0: the copied weights are the donor's
        assert torch.equal(value, warm.network.state_dict()[name]), name
    # a text encoder with another table size: that table starts fresh, the rest is copied
    from model_core.text.learned import LearnedTextConfig, LearnedTextEncoder
    other = LearnedTextEncoder(LearnedTextConfig(buckets=300, dim=32, layers=1, heads=2, ff_size=64))
    warm.text_encoder = other
    started = warm_start(warm, donor)
    assert started.fresh == ["text_encoder.token_embedding.weight"]
    assert torch.equal(other.projection.weight, donor.text_encoder.projection.weight)


def test_warm_start_and_resume_are_refused_together(tmp_path, capsys):
    from model_core.training.__main__ import main

    assert main(["--preset", "tiny", "--resume", "--init-from", str(tmp_path / "a.pt"),
                 "--out", str(tmp_path / "b.pt")]) == 2
    assert "pass one of them" in capsys.readouterr().err
