"""CLIP ViT-B/32 text features for the official FlowMDM checkpoints, from a local weights file.

FlowMDM conditions on OpenAI CLIP's pooled 512-d text feature (the official model/base_models.py,
TextConditionalModel). OpenAI's `clip` package
is not on PyPI, so the same architecture is built with open_clip (QuickGELU, as OpenAI trained it)
and the user's weights file is loaded into its text tower; the visual tower is never materialised.
Nothing here reaches the network: the model is built with `pretrained=None` on the meta device and
the weights come only from the file the caller names.
"""
from __future__ import annotations

import contextlib
import functools
import logging
import os
from pathlib import Path
from typing import Iterator, Sequence

import torch
import torch.nn.functional as F

from .torchscript_weights import is_torchscript_archive, read_torchscript_tensors
from .torchvision_compat import import_open_clip

CLIP_ENV_VAR = "FLOWMDM_CLIP"
CLIP_FILE_NAMES = ("ViT-B-32.pt", "open_clip_model.safetensors", "open_clip_pytorch_model.bin")
CONTEXT_LENGTH = 77
HML_CONTEXT_LENGTH = 22  # HumanML3D: at most 20 BPE tokens plus start/end (model/base_models.py)
ENCODE_BATCH = 64

# Keys a CLIP checkpoint carries that the text tower does not use.
_NON_TEXT_PREFIXES = ("visual.",)
_NON_TEXT_KEYS = {"logit_scale", "logit_bias", "input_resolution", "context_length", "vocab_size"}

WHERE_TO_GET_CLIP = (
    "FlowMDM needs OpenAI's CLIP ViT-B/32 weights, used offline from a local file. Either OpenAI's "
    "'ViT-B-32.pt' (the file `clip.load('ViT-B/32')` downloads, found in ~/.cache/clip/) or open_clip's "
    "'open_clip_pytorch_model.bin' / 'open_clip_model.safetensors' from the Hugging Face repository "
    "timm/vit_base_patch32_clip_224.openai. Pass its path (--clip, the extension's preferences), set "
    f"{CLIP_ENV_VAR}=/path/to/file, or put it in {{cache}}. See the README, section 'CLIP weights'."
)


class ClipWeightsNotFound(FileNotFoundError):
    """No CLIP weights file where the caller or the search path said."""


def user_cache_folder() -> Path:
    """The project's folder in the user's cache (XDG_CACHE_HOME respected), e.g. ~/.cache/flowmdm."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "flowmdm"


def _help(prefix: str) -> str:
    return prefix + " " + WHERE_TO_GET_CLIP.format(cache=user_cache_folder())


def find_clip_weights() -> Path:
    """The CLIP file named by $FLOWMDM_CLIP, else the first known file name in the user cache folder."""
    named = os.environ.get(CLIP_ENV_VAR)
    if named:
        path = Path(named).expanduser()
        if not path.is_file():
            raise ClipWeightsNotFound(_help(f"{CLIP_ENV_VAR} names '{path}', which is not a file."))
        return path
    for name in CLIP_FILE_NAMES:
        path = user_cache_folder() / name
        if path.is_file():
            return path
    raise ClipWeightsNotFound(_help("No CLIP weights file was given and none was found."))


@contextlib.contextmanager
def _offline_and_quiet() -> Iterator[None]:
    """Hugging Face Hub offline for the duration (it reads the variable when first imported), and
    without open_clip's "initialized randomly" warning: our weights come right after."""
    previous = os.environ.get("HF_HUB_OFFLINE")
    os.environ["HF_HUB_OFFLINE"] = "1"
    factory_logger = logging.getLogger("open_clip.factory")
    level = factory_logger.level
    factory_logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        factory_logger.setLevel(level)
        if previous is None:
            os.environ.pop("HF_HUB_OFFLINE", None)
        else:
            os.environ["HF_HUB_OFFLINE"] = previous


def _open_clip():
    """open_clip, imported (the first time) with the Hub offline and torchvision made importable."""
    with _offline_and_quiet():
        return import_open_clip()


@functools.lru_cache(maxsize=None)
def clip_tokenizer():
    """open_clip's SimpleTokenizer (OpenAI's BPE; the vocabulary ships inside open_clip), shared."""
    return _open_clip().tokenizer.SimpleTokenizer(context_length=CONTEXT_LENGTH)


def read_clip_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """Text-tower tensors from OpenAI's TorchScript `ViT-B-32.pt` or an open_clip state dict.

    OpenAI's file is a TorchScript archive (no plain state dict inside). `torch.jit.load` would compile
    its code and run each object's `__setstate__`, so only its tensors are read, by a restricted
    unpickler that never executes anything from the file (`torchscript_weights`). Everything else goes
    through open_clip's own reader (`torch.load(weights_only=True)` or safetensors; `state_dict` /
    `module.` wrappers undone).
    """
    open_clip = _open_clip()
    try:
        if is_torchscript_archive(path):
            state = read_torchscript_tensors(path)
        else:
            state = open_clip.factory.load_state_dict(str(path), device="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - re-raised with the file named
        raise ValueError(f"Could not read '{path}' as CLIP weights ({type(error).__name__}: {error}). "
                         + WHERE_TO_GET_CLIP.format(cache=user_cache_folder())) from error
    if not isinstance(state, dict):
        raise ValueError(f"'{path}' holds a {type(state).__name__}, not a CLIP state dict.")
    text = {}
    for key, value in state.items():
        key = key.removeprefix("text.")  # open_clip's CustomTextCLIP layout
        if key in _NON_TEXT_KEYS or key.startswith(_NON_TEXT_PREFIXES) or not torch.is_tensor(value):
            continue
        text[key] = value
    return text


def build_text_tower(state: dict[str, torch.Tensor], device: torch.device, quick_gelu: bool = True,
                     source: str = "this file"):
    """open_clip ViT-B-32 with only the text tower, weights assigned from `state` (read from `source`)."""
    open_clip = _open_clip()
    half = device.type == "cuda"
    with _offline_and_quiet(), torch.device("meta"):
        model = open_clip.create_model("ViT-B-32", pretrained=None, device="meta",
                                       precision="fp16" if half else "fp32", force_quick_gelu=quick_gelu)
    model.visual = None
    expected = {k for k in model.state_dict() if k not in _NON_TEXT_KEYS}
    missing = sorted(expected - state.keys())
    if missing:
        raise ValueError(f"{source} is not a CLIP ViT-B/32 file: {len(missing)} text-tower tensors are missing "
                         f"(first: {missing[:3]}).")
    try:
        model.load_state_dict({k: state[k] for k in expected}, strict=False, assign=True)
    except RuntimeError as error:
        raise ValueError(f"{source} is not a CLIP ViT-B/32 file: {error}") from error
    model.logit_scale = None
    model.logit_bias = None
    model.attn_mask = torch.full((CONTEXT_LENGTH, CONTEXT_LENGTH), float("-inf")).triu_(1)  # causal
    model.float()
    if half:  # as OpenAI's clip.model.convert_weights: fp16 weights, LayerNorms computed in fp32
        open_clip.model.convert_weights_to_lp(model, dtype=torch.float16)
    return model.to(device).eval().requires_grad_(False)


class ClipTextEncoder:
    """Pooled CLIP ViT-B/32 text features, `encode(texts) -> [N, 512]` float32, cached per string.

    The weights file is checked now and loaded at the first `encode` (loading takes a few seconds
    and ~300 MB, and a checkpoint may be loaded only to inspect it). `weights_path=None` searches
    $FLOWMDM_CLIP and the user cache folder at that point. `hml_20_tokens` applies HumanML3D's
    inference rule: captions cut to 20 BPE tokens. `quick_gelu=False` only for non-OpenAI weights
    (e.g. LAION), which the official FlowMDM checkpoints were not trained with.
    """

    feature_dim = 512

    def __init__(self, weights_path: str | os.PathLike | None = None, device: str | torch.device = "cpu",
                 hml_20_tokens: bool = False, quick_gelu: bool = True):
        self.weights_path = None if weights_path is None else Path(weights_path).expanduser()
        if self.weights_path is not None and not self.weights_path.is_file():
            raise ClipWeightsNotFound(_help(f"CLIP weights file '{self.weights_path}' does not exist."))
        self.device = torch.device(device)
        self.hml_20_tokens = hml_20_tokens
        self.quick_gelu = quick_gelu
        self._model = None
        self._cache: dict[str, torch.Tensor] = {}

    @property
    def loaded(self) -> bool:
        return self._model is not None

    def load(self) -> None:
        """Read the weights now (the first `encode` does this by itself)."""
        if self._model is not None:
            return
        path = self.weights_path or find_clip_weights()
        self._model = build_text_tower(read_clip_state_dict(path), self.device, self.quick_gelu, f"'{path}'")
        self.weights_path = path

    def tokenize(self, texts: Sequence[str]) -> torch.Tensor:
        """[N, 77] token ids; with the HumanML3D rule, tokenised at context 22 then zero-padded."""
        tokenizer = clip_tokenizer()
        if not self.hml_20_tokens:
            return tokenizer(list(texts), context_length=CONTEXT_LENGTH)
        short = tokenizer(list(texts), context_length=HML_CONTEXT_LENGTH)
        return F.pad(short, (0, CONTEXT_LENGTH - HML_CONTEXT_LENGTH))

    @torch.no_grad()
    def encode(self, texts: Sequence[str]) -> torch.Tensor:
        """[N, 512] float32 features on this encoder's device, one row per text (cached per string)."""
        texts = _check_texts(texts)
        new = [t for t in dict.fromkeys(texts) if t not in self._cache]
        if new:
            self.load()
            for start in range(0, len(new), ENCODE_BATCH):
                chunk = new[start:start + ENCODE_BATCH]
                tokens = self.tokenize(chunk).to(self.device)
                features = self._model.encode_text(tokens).float()
                self._cache.update(zip(chunk, features))
        return torch.stack([self._cache[t] for t in texts])


def _check_texts(texts: Sequence[str]) -> list[str]:
    if isinstance(texts, str):
        raise TypeError("encode() takes a list of texts, not one string: write encode([text]).")
    texts = list(texts)
    for i, text in enumerate(texts):
        if not isinstance(text, str):
            raise TypeError(f"Text {i} is a {type(text).__name__}, not a string: {text!r}.")
        if not text.strip():
            raise ValueError(f"Text {i} is empty. Give every segment a description "
                             "(unconditional generation uses zero features, not an empty text).")
    return texts
