"""Which network made a motion: a content fingerprint, so an edit never mixes two models' features."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import weakref

import torch

_CACHE: "weakref.WeakKeyDictionary[torch.nn.Module, tuple[int, str]]" = weakref.WeakKeyDictionary()


def _version(model: torch.nn.Module) -> int:
    """Changes whenever a parameter or buffer is modified in place (training, load_state_dict)."""
    return sum(t._version for t in model.state_dict(keep_vars=True).values())


def model_fingerprint(model: torch.nn.Module) -> str:
    """sha256 (16 hex digits) of the network's config and weights; cached until a weight changes."""
    version = _version(model)
    cached = _CACHE.get(model)
    if cached is not None and cached[0] == version:
        return cached[1]
    digest = hashlib.sha256()
    config = getattr(model, "config", None)
    if config is not None and dataclasses.is_dataclass(config):
        digest.update(json.dumps(dataclasses.asdict(config), sort_keys=True, default=str).encode())
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    value = digest.hexdigest()[:16]
    _CACHE[model] = (version, value)
    return value
