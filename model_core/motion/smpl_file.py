"""Read SMPL / SMPL-H / SMPL-X model files without chumpy or scipy.

The official .pkl files were written on Python 2 and hold chumpy `Ch` objects and a scipy.sparse
J_regressor. chumpy does not import on Python 3.11, so the unpickler below maps every chumpy and
scipy.sparse class to a stand-in that just keeps the pickled state, and rebuilds plain numpy arrays
from it. It refuses every other class, so a model file can never run code on load.
"""
import pickle
from pathlib import Path

import numpy as np

from .joints import NUM_BODY_JOINTS, SMPL_JOINT_NAMES

ARRAY_KEYS = ("v_template", "f", "weights", "J_regressor", "kintree_table", "shapedirs", "posedirs")
FINGERS = tuple(f"{finger}{k}" for finger in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3))

_ALLOWED_GLOBALS = {
    ("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor"), ("_codecs", "encode"),
    *(("numpy", n) for n in ("ndarray", "dtype")),
    *((m, n) for m in ("numpy.core.multiarray", "numpy._core.multiarray") for n in ("_reconstruct", "scalar")),
    *((m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")),
    *((m, n) for m in ("__builtin__", "builtins")
      for n in ("object", "set", "frozenset", "slice", "complex", "bytearray", "list", "dict", "tuple")),
}


class PickledObject:
    """Stand-in for a chumpy or scipy.sparse object: remembers its class name and pickled state."""

    source = "?"
    state: dict = {}  # replaced, never mutated, by __setstate__ (absent when nothing was pickled)

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (__dict__, __slots__ state)
            state = {**(state[0] or {}), **(state[1] or {})}
        self.state = dict(state) if isinstance(state, dict) else {"value": state}


class _ModelUnpickler(pickle.Unpickler):
    _stand_ins: dict[str, type] = {}

    def find_class(self, module, name):
        if module.split(".")[0] == "chumpy" or module.startswith("scipy.sparse"):
            source = f"{module}.{name}"
            if source not in self._stand_ins:
                self._stand_ins[source] = type(name, (PickledObject,), {"source": source})
            return self._stand_ins[source]
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"it refers to {module}.{name}, which SMPL model files never contain")
        if module.startswith("numpy._core") and not hasattr(np, "_core"):
            module = module.replace("numpy._core", "numpy.core")  # written by numpy 2, read by numpy 1
        return super().find_class(module, name)


def _sparse_to_dense(obj: PickledObject) -> np.ndarray:
    """Rebuild a scipy csc/csr/coo matrix from its pickled __dict__ (data/indices/indptr/shape)."""
    state = obj.state
    shape = tuple(int(s) for s in state.get("_shape", state.get("shape", ())))
    if len(shape) != 2:
        raise ValueError(f"sparse matrix {obj.source} has no 2-D shape in its pickled state")
    dense = np.zeros(shape, dtype=np.float64)
    data = np.asarray(state["data"], dtype=np.float64)
    kind = obj.source.rsplit(".", 1)[-1][:3]
    if kind in ("csc", "csr"):
        indptr, indices = np.asarray(state["indptr"]), np.asarray(state["indices"])
        major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
        rows, cols = (indices, major) if kind == "csc" else (major, indices)
    elif kind == "coo":
        rows, cols = state["coords"] if "coords" in state else (state["row"], state["col"])
    else:
        raise ValueError(f"unsupported sparse matrix type {obj.source}")
    np.add.at(dense, (np.asarray(rows), np.asarray(cols)), data)
    return dense


def _to_array(value, key: str) -> np.ndarray:
    if isinstance(value, PickledObject):
        if value.source.startswith("scipy.sparse"):
            return _sparse_to_dense(value)
        if "x" not in value.state:
            raise ValueError(
                f"'{key}' is a chumpy {value.source} expression, not a stored array; re-save the model "
                "with plain numpy arrays (e.g. the .npz files AMASS ships)"
            )
        return _to_array(value.state["x"], key)  # a Ch may wrap another Ch
    array = np.asarray(value)
    if array.dtype == object:
        raise ValueError(f"'{key}' holds Python objects, not numbers")
    return array


def _load_raw(path: Path) -> dict:
    with open(path, "rb") as handle:
        magic = handle.read(4)
        handle.seek(0)
        if magic.startswith(b"PK"):  # .npz is a zip archive
            try:
                with np.load(handle, allow_pickle=False) as archive:
                    return {k: archive[k] for k in archive.files if k in ARRAY_KEYS}
            except (ValueError, OSError) as err:  # e.g. an object array, which would need pickle
                raise ValueError(f"{path} is not a readable SMPL model .npz ({err})") from None
        try:
            data = _ModelUnpickler(handle, encoding="latin1").load()
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError) as err:
            raise ValueError(f"{path} is not a readable SMPL model file ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not an SMPL model file: it holds a {type(data).__name__}, not a dict")
    return data


def read_smpl_model(path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL-family model: v_template [V,3], J_regressor [J,V] (dense), and, when the
    file has them, f [F,3], weights [V,J], kintree_table [2,J] (root parent -1), shapedirs, posedirs."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SMPL model file not found: {path}")
    raw = _load_raw(path)
    missing = [k for k in ("v_template", "J_regressor") if k not in raw]
    if missing:
        raise ValueError(
            f"{path} is not an SMPL/SMPL-H/SMPL-X model: it lacks {missing} "
            f"(found keys {sorted(map(str, raw))[:12]})"
        )
    model = {k: _to_array(raw[k], k) for k in ARRAY_KEYS if k in raw}
    vertices, regressor = model["v_template"], model["J_regressor"]
    if vertices.ndim != 2 or vertices.shape[1] != 3 or regressor.ndim != 2 or regressor.shape[1] != vertices.shape[0]:
        raise ValueError(
            f"{path}: expected v_template [V,3] and J_regressor [J,V], got {vertices.shape} and {regressor.shape}"
        )
    model["v_template"] = vertices.astype(np.float64)
    model["J_regressor"] = regressor.astype(np.float64)
    if "f" in model:
        model["f"] = model["f"].astype(np.int64)
    if "kintree_table" in model:
        kintree = model["kintree_table"].astype(np.int64)
        kintree[0][(kintree[0] < 0) | (kintree[0] >= kintree.shape[1])] = -1  # uint32 max marks the root
        model["kintree_table"] = kintree
    return model


def model_joint_names(count: int, path="model") -> list[str]:
    """Joint names of an SMPL (24), SMPL-H (52) or SMPL-X (55) regressor, in the file's order."""
    body = list(SMPL_JOINT_NAMES[:NUM_BODY_JOINTS])
    hands = [f"{side}_{finger}" for side in ("left", "right") for finger in FINGERS]
    layouts = {24: list(SMPL_JOINT_NAMES), 52: body + hands, 55: body + ["jaw", "left_eye", "right_eye"] + hands}
    if count not in layouts:
        raise ValueError(f"{path}: J_regressor has {count} joints; expected 24 (SMPL), 52 (SMPL-H) or 55 (SMPL-X)")
    return layouts[count]
