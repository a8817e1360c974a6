"""One loaded model kept between takes, keyed by checkpoint, CLIP file and device.

Loading a checkpoint (and CLIP) takes seconds and hundreds of MB, so takes reuse it; "Free Model"
drops it and returns the GPU memory. Loading runs on the worker thread, hence the lock.
"""
from __future__ import annotations

import gc
import os
import threading

_lock = threading.Lock()
_cache: dict[tuple[str, str, str], object] = {}


def resolve_device(choice: str) -> str:
    """'auto' → the best available torch device; 'cpu', 'cuda', 'cuda:N', 'mps' are checked."""
    import torch

    choice = (choice or "auto").lower()
    if choice == "auto":
        if torch.cuda.is_available():
            return "cuda"
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return "mps"
        return "cpu"
    if choice.startswith("cuda"):
        if not torch.cuda.is_available():
            raise RuntimeError(f"Device '{choice}' was chosen but this PyTorch build sees no CUDA GPU: "
                               f"pick CPU or Auto in the FlowMDM preferences.")
        index = int(choice.partition(":")[2] or 0)
        if index >= torch.cuda.device_count():
            raise RuntimeError(f"Device '{choice}' does not exist: {torch.cuda.device_count()} CUDA GPU(s) found.")
    elif choice == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise RuntimeError("Apple MPS was chosen but is not available here: pick CPU or Auto.")
    elif choice != "cpu":
        raise RuntimeError(f"Unknown device '{choice}': use auto, cpu, cuda, cuda:N or mps.")
    return choice


def get_model(checkpoint: str, clip_path: str | None, device: str):
    """The model for these files on this device, loading it on first use."""
    from .engine import submodule

    if not checkpoint or not os.path.isfile(checkpoint):
        raise FileNotFoundError(f"Checkpoint not found: '{checkpoint}'. Choose a model file in the FlowMDM preferences.")
    key = (os.path.realpath(checkpoint), os.path.realpath(clip_path) if clip_path else "", device)
    with _lock:
        if key not in _cache:
            _cache.clear()  # one model at a time: a second one would double the memory
            _cache[key] = submodule("checkpoint").load_model(checkpoint, clip_path=clip_path or None, device=device)
        return _cache[key]


def loaded_model():
    """The cached model, if one is loaded (for validation against its trained range)."""
    with _lock:
        return next(iter(_cache.values()), None)


def is_loaded() -> bool:
    return bool(_cache)


def free_model() -> bool:
    """Drop the cached model and release accelerator memory; True if one was loaded."""
    with _lock:
        had = bool(_cache)
        _cache.clear()
    gc.collect()
    try:
        import torch
    except ImportError:
        return had
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        torch.mps.empty_cache()
    return had
