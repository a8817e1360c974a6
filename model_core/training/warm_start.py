"""Start a new run from another checkpoint's weights (e.g. the demo2 model from the first demo model).

Every tensor whose name and shape match is copied; the rest keep their fresh initialisation. This keeps
what the donor learned about motion (the denoiser) while a changed part (a text encoder with other
embedding tables) learns anew. The optimizer and the step count start fresh: this is a new run.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class WarmStart:
    copied: list[str]
    fresh: list[str]        # in the new model, absent or of another shape in the donor
    unused: list[str]       # in the donor only

    def summary(self) -> str:
        return (f"{len(self.copied)} tensors copied, {len(self.fresh)} fresh"
                + (f" ({', '.join(self.fresh)})" if self.fresh else "")
                + (f", {len(self.unused)} of the donor unused ({', '.join(self.unused)})" if self.unused else ""))


def copy_matching(target: torch.nn.Module, donor: torch.nn.Module, prefix: str = "") -> WarmStart:
    """Copy the donor's tensors into `target` where name and shape match (in place)."""
    theirs = donor.state_dict()
    mine = target.state_dict()
    copied = [k for k, v in mine.items() if k in theirs and theirs[k].shape == v.shape]
    with torch.no_grad():
        target.load_state_dict({**mine, **{k: theirs[k].to(mine[k]) for k in copied}})
    return WarmStart([prefix + k for k in copied], [prefix + k for k in mine if k not in copied],
                     [prefix + k for k in theirs if k not in mine])


def warm_start(model, donor) -> WarmStart:
    """Copy a donor LoadedModel's matching network and text encoder weights into `model`."""
    if donor.config.feature_dim != model.config.feature_dim:
        raise ValueError(f"the donor model has {donor.config.feature_dim}-D features but this run's model "
                         f"expects {model.config.feature_dim}-D; warm start from a model of the same dataset")
    parts = [copy_matching(model.network, donor.network, "network.")]
    if isinstance(model.text_encoder, torch.nn.Module) and isinstance(donor.text_encoder, torch.nn.Module):
        parts.append(copy_matching(model.text_encoder, donor.text_encoder, "text_encoder."))
    return WarmStart(*(sum((getattr(p, f) for p in parts), []) for f in ("copied", "fresh", "unused")))
