"""FlowMDM training (the official utils/training_loop.py TrainLoop, runners/train.py): x0 loss on valid frames, uniform timesteps, BPE training, CFG dropout.

Each sample is a relative (RPE) sample with probability `bpe_training_ratio`, attending across segments;
otherwise it is absolute (segment mask + per-segment APE). Each segment's text is dropped with probability
`cond_mask_prob` so the model also learns the unconditional prediction used by classifier-free guidance.
One optimizer step per iteration (the official loop stepped twice; we do not reproduce that quirk).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import torch

from ..checkpoint import save_checkpoint
from ..diffusion.schedules import official_schedule, q_sample
from .data import Batch, MotionDataset
from .feet import foot_contact_loss, velocity_loss

TIMESTEP_BANDS = 4          # loss is logged per quarter of the chain: [0, 250), [250, 500), ...


@dataclass
class TrainConfig:
    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 0.0
    seed: int = 0
    log_every: int = 50
    save_every: int = 500
    grad_clip: float | None = 1.0
    bf16: bool = False          # autocast the forward in bf16 (CPUs with AMX, recent GPUs)
    root_weight: float = 1.0    # weight of the codec's root channels in the x0 loss; 1 = the official plain mean
    lambda_fc: float = 0.0      # foot contact term (feet.py); 0 = the official x0 loss alone
    lambda_vel: float = 0.0     # feature velocity term (feet.py)
    anneal_steps: int = 0       # the last N of `steps` decay the learning rate linearly to 0; 0 = constant

    def __post_init__(self):
        if not self.root_weight > 0:  # 0 ignores, a negative weight rewards root error
            raise ValueError(f"root weight must be positive (1 = the official plain mean), got {self.root_weight}")
        for name in ("lambda_fc", "lambda_vel"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name.replace('_', '-')} must be 0 (off) or positive, got {getattr(self, name)}")
        if not 0 <= self.anneal_steps <= self.steps:
            raise ValueError(f"anneal-steps must be between 0 (constant learning rate) and --steps ({self.steps}), "
                             f"got {self.anneal_steps}")

    def to_dict(self) -> dict:
        return asdict(self)


def learning_rate(config: TrainConfig, step: int) -> float:
    """The learning rate of optimizer step `step` (0-based): constant, then a linear decay to 0 over the last
    `anneal_steps` steps. A function of the step alone, so a resumed run follows the same schedule, and a
    constant-rate run can be resumed with an anneal added at its end."""
    if config.anneal_steps and step >= config.steps - config.anneal_steps:
        return config.lr * (config.steps - step) / config.anneal_steps
    return config.lr


def batch_text_features(model, batch: Batch) -> torch.Tensor:
    """[B, S, clip_dim] text features; differentiable when the text encoder is a trainable module."""
    encoder = model.text_encoder
    unique = list(dict.fromkeys(t for texts in batch.texts for t in texts))
    trainable = isinstance(encoder, torch.nn.Module) and any(p.requires_grad for p in encoder.parameters())
    features = encoder(unique) if trainable else encoder.encode(unique)              # [U, clip_dim]
    row = {t: i for i, t in enumerate(unique)}
    B, S = batch.lengths.shape
    index = torch.zeros(B, S, dtype=torch.long)
    for b, texts in enumerate(batch.texts):
        index[b, : len(texts)] = torch.tensor([row[t] for t in texts])
    out = features[index.view(-1).to(features.device)].view(B, S, -1)
    return out * (batch.lengths > 0)[..., None].to(out)                             # absent segments: 0


def channel_weights(model, root_weight: float) -> torch.Tensor:
    """[D] loss weights summing to D: the codec's root channels get `root_weight` times the others.

    Direction words ("side step left" / "right", "turn left" / "right") change only the root channels
    (2-9 of 135), so under a plain mean they barely move the loss; a root weight above 1 makes them count.
    """
    weights = torch.ones(model.config.feature_dim)
    weights[: model.codec.root_channels] = root_weight
    return weights * (weights.numel() / weights.sum())


def training_loss(model, batch: Batch, schedule, generator: torch.Generator, bf16: bool = False,
                  root_weight: float = 1.0, lambda_fc: float = 0.0, lambda_vel: float = 0.0):
    """(mean loss, per-sample loss [B], timesteps [B]) for one batch.

    lambda_fc / lambda_vel add the foot contact and velocity terms; at 0 they are not computed at all. The foot
    contact term of a sample is weighted by ᾱ_t, the share of the training motion still in its x_t.
    """
    cfg = model.config
    device = batch.features.device
    B = batch.features.shape[0]
    t = torch.randint(0, schedule.num_steps, (B,), generator=generator)
    noise = torch.randn(batch.features.shape, generator=generator).to(device)
    x_t = q_sample(schedule, batch.features, t, noise) * batch.valid[..., None]
    relative = torch.rand(B, generator=generator) < cfg.bpe_training_ratio
    drop = torch.rand(batch.lengths.shape, generator=generator) < cfg.cond_mask_prob
    text = batch_text_features(model, batch)
    with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=bf16):
        x0_hat = model.network.forward_train(x_t, t.to(device), text, batch.lengths, relative.to(device), drop.to(device))
    weights = channel_weights(model, root_weight).to(device)                          # [D], all 1.0 at weight 1
    error = ((x0_hat.float() - batch.features) ** 2 * weights).mean(dim=-1) * batch.valid  # [B, T]
    per_sample = error.sum(dim=1) / batch.valid.sum(dim=1).clamp_min(1)
    if lambda_fc:
        # weighted by the signal left in x_t (ᾱ_t): near pure noise x̂0 cannot know which foot stands, and
        # an unweighted term taught the model to keep both feet still (kicks and walks came out standing)
        signal = schedule.alphas_cumprod.to(device)[t.to(device)].float()
        per_sample = per_sample + lambda_fc * signal * foot_contact_loss(
            model.codec, x0_hat.float(), batch.features, batch.valid, model.config.fps)
    if lambda_vel:
        per_sample = per_sample + lambda_vel * velocity_loss(x0_hat.float(), batch.features, batch.valid)
    return per_sample.mean(), per_sample.detach(), t


def trainable_parameters(model) -> list[torch.nn.Parameter]:
    params = list(model.network.parameters())
    if isinstance(model.text_encoder, torch.nn.Module):
        params += [p for p in model.text_encoder.parameters() if p.requires_grad]
    return params


def train(model, dataset: MotionDataset, config: TrainConfig, out_path: str | Path,
          resume_state: dict | None = None, log: Callable[[str], None] | None = None, progress: bool = True,
          slim: bool = False) -> dict:
    """Train in place; saves `out_path` every `save_every` steps and at the end. Returns the final train state.

    slim: `out_path` holds inference weights only and the training state goes beside it (checkpoint.py).
    `resume_state` is the `train_state` stored in a checkpoint by this function: optimizer, step and RNG
    continue where they stopped, and dropout is seeded per step, so a resumed run equals an uninterrupted one.
    """
    from tqdm import tqdm

    if dataset.feature_dim != model.config.feature_dim:
        raise ValueError(f"dataset {dataset.name} has {dataset.feature_dim}-D features but the model expects "
                         f"{model.config.feature_dim}-D")
    schedule = official_schedule(model.config.diffusion_steps, model.config.diffusion_steps)
    device = next(model.network.parameters()).device
    params = trainable_parameters(model)
    optimizer = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(config.seed)
    step, history = 0, []
    if resume_state is not None:
        optimizer.load_state_dict(resume_state["optimizer"])
        generator.set_state(resume_state["generator"])
        step, history = int(resume_state["step"]), list(resume_state.get("history", []))

    def state() -> dict:
        return {"optimizer": optimizer.state_dict(), "generator": generator.get_state(), "step": step,
                "history": history, "train_config": config.to_dict()}

    model.train()  # the network and a learned text encoder
    band_sum, band_count = torch.zeros(TIMESTEP_BANDS), torch.zeros(TIMESTEP_BANDS)
    started = time.perf_counter()
    bar = tqdm(total=config.steps, initial=step, disable=not progress, desc="train", unit="step")
    log = log or bar.write  # log lines print above the progress bar, not through it
    while step < config.steps:
        torch.manual_seed(config.seed * 1_000_003 + step)   # dropout draws depend on the step only: resumable
        batch = dataset.random_batch(config.batch_size, generator).to(device)
        loss, per_sample, t = training_loss(model, batch, schedule, generator, config.bf16,
                                            config.root_weight, config.lambda_fc, config.lambda_vel)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip:
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        for group in optimizer.param_groups:  # from the config, not the stored state: --lr holds on --resume too
            group["lr"] = learning_rate(config, step)
        optimizer.step()
        step += 1
        band = (t * TIMESTEP_BANDS // schedule.num_steps).clamp(max=TIMESTEP_BANDS - 1)
        band_sum.index_add_(0, band, per_sample.cpu())
        band_count.index_add_(0, band, torch.ones_like(per_sample.cpu()))
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.4f}")
        if step % config.log_every == 0 or step == config.steps:
            # a band no sample fell into since the last log has no loss (None), not a loss of 0
            bands = [float(s / c) if c else None for s, c in zip(band_sum.tolist(), band_count.tolist())]
            seen = [b for b in bands if b is not None]
            history.append({"step": step, "loss": sum(seen) / len(seen), "bands": bands,
                            "seconds": time.perf_counter() - started})
            log(f"step {step}: loss by timestep band " + "  ".join(
                f"[{i * schedule.num_steps // TIMESTEP_BANDS},{(i + 1) * schedule.num_steps // TIMESTEP_BANDS}) "
                + ("–" if b is None else f"{b:.4f}") for i, b in enumerate(bands)))
            band_sum.zero_(), band_count.zero_()
        if step % config.save_every == 0 or step == config.steps:
            model.eval()
            save_checkpoint(out_path, model, train_state=state(), slim=slim)
            model.train()
    bar.close()
    model.eval()
    return state()
