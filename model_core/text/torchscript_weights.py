"""The tensors of a TorchScript archive (OpenAI's `ViT-B-32.pt`), read without running any of its code.

`torch.jit.load` compiles the archive's code/ folder and calls each object's `__setstate__`, which is
code from the file. `torch.load(weights_only=True)` refuses TorchScript archives outright. So the
archive's `data.pkl` is read here with an unpickler that knows only what a weights file needs: tensor
rebuilding from the `data/<n>` storages, OrderedDict, the storage types, and TorchScript's list and type
tag helpers. Every `__torch__.*` class becomes an inert stand-in that keeps its pickled state (its
`__setstate__` is never looked up in the file); anything else in the pickle is refused.
"""
from __future__ import annotations

import collections
import io
import pickle
import zipfile
from pathlib import Path

import torch

_STORAGE_DTYPES = {
    "FloatStorage": torch.float32, "HalfStorage": torch.float16, "DoubleStorage": torch.float64,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8, "BoolStorage": torch.bool,
}


class TorchScriptWeightsError(ValueError):
    """The archive holds something a weights file never needs, or is not a TorchScript archive."""


class ScriptObject:
    """Stand-in for an instance of a TorchScript class: the pickled state, kept as data."""

    qualified_name = "?"

    def __setstate__(self, state) -> None:  # what pickle's BUILD calls: store, never run
        self.state = state


class _StorageType:
    def __init__(self, dtype: torch.dtype):
        self.dtype = dtype


def _list(values) -> list:
    return list(values)


def _restore_type_tag(value, type_string):
    return value


def _is_whole(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


class _WeightsUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str):
        super().__init__(io.BytesIO(data))
        self.archive, self.prefix = archive, prefix
        self.classes: dict[str, type] = {}
        self.storages: dict[str, torch.UntypedStorage] = {}

    def find_class(self, module: str, name: str):
        if module == "__torch__" or module.startswith("__torch__."):
            qualified = f"{module}.{name}"
            if qualified not in self.classes:
                self.classes[qualified] = type(name, (ScriptObject,), {"qualified_name": qualified})
            return self.classes[qualified]
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return self.rebuild_tensor
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(_STORAGE_DTYPES[name])
        if module == "torch.jit._pickle" and name in ("build_intlist", "build_doublelist", "build_boollist",
                                                      "build_tensorlist"):
            return _list
        if (module, name) == ("torch.jit._pickle", "restore_type_tag"):
            return _restore_type_tag
        raise TorchScriptWeightsError(f"the archive's data.pkl refers to {module}.{name}, which a weights file "
                                      f"never needs; refused without running it")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType) and isinstance(pid[2], str) and _is_whole(pid[4])):
            raise TorchScriptWeightsError(f"unexpected persistent id in data.pkl: {pid!r:.80}")
        _, kind, key, _location, numel = pid
        if key not in self.storages:
            try:
                raw = self.archive.read(f"{self.prefix}data/{key}")
            except KeyError:
                raise TorchScriptWeightsError(f"data.pkl names storage {key!r}, which the archive lacks") from None
            expected = numel * torch.empty((), dtype=kind.dtype).element_size()
            if len(raw) < expected:
                raise TorchScriptWeightsError(f"storage {key!r} holds {len(raw)} bytes, {expected} expected "
                                              f"(a truncated file?)")
            self.storages[key] = (torch.frombuffer(bytearray(raw), dtype=torch.uint8).untyped_storage()
                                  if raw else torch.UntypedStorage(0))
        return (self.storages[key], kind.dtype)

    @staticmethod
    def rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, *metadata):
        untyped, dtype = storage
        if not (_is_whole(offset) and isinstance(size, tuple) and isinstance(stride, tuple)
                and all(map(_is_whole, size + stride)) and len(size) == len(stride)):
            raise TorchScriptWeightsError("data.pkl holds a tensor with an invalid shape")
        item = torch.empty((), dtype=dtype).element_size()
        last = offset + sum((n - 1) * s for n, s in zip(size, stride))
        if all(size) and (last + 1) * item > untyped.nbytes():
            raise TorchScriptWeightsError("data.pkl holds a tensor that reaches past its storage")
        return torch.empty((0,), dtype=dtype).set_(untyped, offset, size, stride)


def is_torchscript_archive(path: str | Path) -> bool:
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        return any(name.endswith("/constants.pkl") or name == "constants.pkl" for name in archive.namelist())


def read_torchscript_tensors(path: str | Path) -> dict[str, torch.Tensor]:
    """{dotted attribute path: tensor} of every tensor held by the archive's objects (as `state_dict()`
    names them for modules whose state is their attributes), without executing the archive."""
    with zipfile.ZipFile(path) as archive:
        pickles = sorted((n for n in archive.namelist() if n.endswith("data.pkl") and n.count("/") <= 1), key=len)
        if not pickles:
            raise TorchScriptWeightsError(f"{path} has no data.pkl: not a TorchScript archive")
        name = pickles[0]
        root = _WeightsUnpickler(archive.read(name), archive, name[: -len("data.pkl")]).load()
    tensors: dict[str, torch.Tensor] = {}
    _collect(root, "", tensors, set())
    return tensors


def _collect(value, prefix: str, out: dict[str, torch.Tensor], seen: set[int]) -> None:
    if torch.is_tensor(value):
        out.setdefault(prefix.rstrip("."), value)
        return
    if id(value) in seen:
        return
    seen.add(id(value))
    if isinstance(value, ScriptObject):
        _collect(getattr(value, "state", None), prefix, out, seen)
    elif isinstance(value, dict):
        for key, item in value.items():
            if isinstance(key, str):
                _collect(item, f"{prefix}{key}.", out, seen)
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _collect(item, f"{prefix}{index}.", out, seen)
