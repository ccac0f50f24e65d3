"""Checkpoints: pytrees of arrays in safetensors (no pickle) plus a JSON sidecar.

A checkpoint is a directory ``RUN_DIR/checkpoints/step_00001234/`` holding

* ``arrays.safetensors`` — one tensor per pytree leaf, named by its position (``000000``, …);
* ``tree.json`` — ``{"format": "jaxstruct-checkpoint", "version": 1, "leaves": [...],
  "metadata": {...}}``: for each leaf its pytree path (a list of ``["dict", key]``,
  ``["index", i]`` or ``["attr", name]`` entries), dtype, shape and kind (``array``,
  ``prng_key`` with its implementation, or a Python ``int``/``float``/``bool``), and free
  JSON metadata (step, epoch, data-order state, config …).

Directories are written under a temporary name and renamed into place, so a killed process
never leaves a half-written checkpoint where ``latest_checkpoint`` would pick it up.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from typing import Any

import jax
import numpy as np

FORMAT = "jaxstruct-checkpoint"
VERSION = 1
CHECKPOINT_SUBDIR = "checkpoints"
ARRAYS_FILE = "arrays.safetensors"
TREE_FILE = "tree.json"
_STEP_DIR = re.compile(r"^step_(\d+)$")


class CheckpointError(ValueError):
    """A missing, unreadable or mismatched checkpoint; ``str()`` is one line."""


# ----------------------------------------------------------------------------- paths

def checkpoint_dir_name(step: int) -> str:
    return f"step_{step:08d}"


def list_checkpoints(run_dir: str | os.PathLike) -> list[tuple[int, str]]:
    """Complete checkpoints of a run as ``(step, path)``, oldest first."""
    root = os.path.join(os.fspath(run_dir), CHECKPOINT_SUBDIR)
    if not os.path.isdir(root):
        return []
    found = []
    for name in os.listdir(root):
        match = _STEP_DIR.match(name)
        path = os.path.join(root, name)
        if match and os.path.isfile(os.path.join(path, TREE_FILE)):
            found.append((int(match.group(1)), path))
    return sorted(found)


def latest_checkpoint(run_dir: str | os.PathLike) -> str | None:
    """The newest complete checkpoint directory of a run, or None."""
    found = list_checkpoints(run_dir)
    return found[-1][1] if found else None


def resolve_checkpoint(path: str | os.PathLike) -> str:
    """A checkpoint directory from a run directory, a ``checkpoints/`` directory, a checkpoint
    directory or a file inside one; raises ``CheckpointError``."""
    path = os.path.normpath(os.fspath(path))
    if os.path.isfile(path):
        path = os.path.dirname(path)
    if os.path.isfile(os.path.join(path, TREE_FILE)):
        return path
    for run_dir in (path, os.path.dirname(path) if os.path.basename(path) == CHECKPOINT_SUBDIR else None):
        if run_dir is not None and (latest := latest_checkpoint(run_dir)) is not None:
            return latest
    if not os.path.exists(path):
        raise CheckpointError(f"{path}: no such file or directory")
    raise CheckpointError(f"{path}: no checkpoint here (expected a run directory or {CHECKPOINT_SUBDIR}/step_*/)")


def run_dir_of(checkpoint_path: str) -> str:
    """The run directory that holds a checkpoint directory."""
    return os.path.dirname(os.path.dirname(os.path.normpath(checkpoint_path)))


# ----------------------------------------------------------------------------- leaves

def _encode_path(path) -> list:
    out = []
    for key in path:
        if isinstance(key, jax.tree_util.DictKey):
            out.append(["dict", key.key])
        elif isinstance(key, jax.tree_util.SequenceKey):
            out.append(["index", key.idx])
        elif isinstance(key, jax.tree_util.GetAttrKey):
            out.append(["attr", key.name])
        elif isinstance(key, jax.tree_util.FlattenedIndexKey):
            out.append(["index", key.key])
        else:
            out.append(["other", str(key)])
    return out


def _is_prng_key(leaf: Any) -> bool:
    dtype = getattr(leaf, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _leaf_to_array(leaf: Any) -> tuple[np.ndarray, dict]:
    """(host array, description) of one leaf."""
    if isinstance(leaf, (bool, int, float)) and not isinstance(leaf, np.generic):
        kind = type(leaf).__name__
        array = np.asarray(leaf, dtype={"bool": np.bool_, "int": np.int64, "float": np.float64}[kind])
        return array, {"kind": kind}
    if _is_prng_key(leaf):
        data = np.asarray(jax.random.key_data(leaf))
        return data, {"kind": "prng_key", "impl": str(jax.random.key_impl(leaf)), "key_shape": list(leaf.shape)}
    array = np.asarray(leaf)
    if array.dtype == object:
        raise CheckpointError(f"cannot store a leaf of type {type(leaf).__name__}")
    return array, {"kind": "array", "weak_type": bool(getattr(leaf, "weak_type", False))}


def _array_to_leaf(array: np.ndarray, info: dict) -> Any:
    kind = info["kind"]
    if kind in ("bool", "int", "float"):
        return {"bool": bool, "int": int, "float": float}[kind](array.item())
    if kind == "prng_key":
        return jax.random.wrap_key_data(jax.numpy.asarray(array), impl=info["impl"])
    if info.get("weak_type") and array.ndim == 0:
        return jax.numpy.asarray(array.item())  # a Python scalar: weakly typed again
    return jax.numpy.asarray(array)


# ----------------------------------------------------------------------------- save / load

def save_pytree(directory: str | os.PathLike, tree: Any, metadata: dict | None = None) -> str:
    """Write ``tree`` (any pytree of arrays / scalars / PRNG keys) to a new checkpoint
    directory, atomically (replacing one of the same name). Returns the directory."""
    from safetensors.numpy import save_file

    directory = os.path.normpath(os.fspath(directory))
    parent = os.path.dirname(directory) or "."
    os.makedirs(parent, exist_ok=True)
    leaves_with_paths, _ = jax.tree_util.tree_flatten_with_path(tree)
    tensors, leaves = {}, []
    for index, (path, leaf) in enumerate(leaves_with_paths):
        array, info = _leaf_to_array(leaf)
        name = f"{index:06d}"
        tensors[name] = np.ascontiguousarray(array)
        leaves.append({"name": name, "path": _encode_path(path), "dtype": str(array.dtype),
                       "shape": list(array.shape), **info})
    sidecar = {"format": FORMAT, "version": VERSION, "leaves": leaves, "metadata": metadata or {}}

    tmp = os.path.join(parent, f".tmp-{os.path.basename(directory)}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    save_file(tensors, os.path.join(tmp, ARRAYS_FILE))
    with open(os.path.join(tmp, TREE_FILE), "w", encoding="utf-8") as f:
        json.dump(sidecar, f, indent=1)
    for name in (ARRAYS_FILE, TREE_FILE):
        _fsync_path(os.path.join(tmp, name))
    _replace_dir(tmp, directory)
    _fsync_path(parent)
    return directory


def _fsync_path(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _replace_dir(src: str, dst: str) -> None:
    if not os.path.exists(dst):
        os.rename(src, dst)
        return
    old = f"{dst}.old-{os.getpid()}"
    os.rename(dst, old)
    os.rename(src, dst)
    shutil.rmtree(old, ignore_errors=True)


def read_sidecar(directory: str | os.PathLike) -> dict:
    path = os.path.join(os.fspath(directory), TREE_FILE)
    try:
        with open(path, encoding="utf-8") as f:
            sidecar = json.load(f)
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: malformed JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(sidecar, dict) or sidecar.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file")
    if sidecar.get("version") != VERSION:
        raise CheckpointError(f"{path}: unsupported version {sidecar.get('version')!r} (expected {VERSION})")
    return sidecar


def read_metadata(directory: str | os.PathLike) -> dict:
    return read_sidecar(directory)["metadata"]


def load_pytree(directory: str | os.PathLike, like: Any = None) -> tuple[Any, dict]:
    """``(tree, metadata)`` from a checkpoint directory.

    With ``like`` (a pytree of the same structure, e.g. freshly initialised state) the result
    has its exact structure, and every leaf's path, shape and dtype is checked against it.
    Without it, the tree is rebuilt from nested dicts (dict keys and attributes) and lists.
    """
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    directory = os.fspath(directory)
    sidecar = read_sidecar(directory)
    arrays_path = os.path.join(directory, ARRAYS_FILE)
    try:
        tensors = load_file(arrays_path)
    except (OSError, SafetensorError) as e:
        raise CheckpointError(f"{arrays_path}: cannot read ({e})") from None
    leaves_info = sidecar["leaves"]
    missing = [info["name"] for info in leaves_info if info["name"] not in tensors]
    if missing:
        raise CheckpointError(f"{arrays_path}: missing tensors {missing[:3]}")
    # (safetensors may hand 0-d tensors back as shape (1,): restore the recorded shapes)
    values = [_array_to_leaf(tensors[info["name"]].reshape(info["shape"]), info) for info in leaves_info]
    if like is None:
        return _rebuild(leaves_info, values), sidecar["metadata"]
    return _unflatten_like(like, leaves_info, values, directory), sidecar["metadata"]


def _unflatten_like(like: Any, leaves_info: list[dict], values: list, directory: str) -> Any:
    expected, treedef = jax.tree_util.tree_flatten_with_path(like)
    if len(expected) != len(leaves_info):
        raise CheckpointError(f"{directory}: holds {len(leaves_info)} arrays, the model expects {len(expected)}")
    for (path, ref), info in zip(expected, leaves_info):
        where = jax.tree_util.keystr(path)
        if _encode_path(path) != info["path"]:
            raise CheckpointError(f"{directory}: leaf {where} is not where the checkpoint has {info['path']}")
        ref_array, ref_info = _leaf_to_array(ref)
        if (ref_info["kind"] == "prng_key") != (info["kind"] == "prng_key"):
            raise CheckpointError(f"{directory}: leaf {where} is a {info['kind']}, expected a {ref_info['kind']}")
        # a Python scalar in the template (e.g. a step counter before the first update) matches
        # any stored scalar; arrays must agree in dtype too
        both_arrays = ref_info["kind"] in ("array", "prng_key") and info["kind"] in ("array", "prng_key")
        if list(ref_array.shape) != info["shape"] or (both_arrays and str(ref_array.dtype) != info["dtype"]):
            raise CheckpointError(
                f"{directory}: leaf {where} has shape {info['shape']} {info['dtype']}, "
                f"expected {list(ref_array.shape)} {ref_array.dtype}")
    return jax.tree_util.tree_unflatten(treedef, values)


def _rebuild(leaves_info: list[dict], values: list) -> Any:
    root: dict = {}
    if len(leaves_info) == 1 and not leaves_info[0]["path"]:
        return values[0]
    for info, value in zip(leaves_info, values):
        node = root
        path = info["path"]
        for kind_key in path[:-1]:
            node = node.setdefault(kind_key[1], {})
        node[path[-1][1]] = value

    def lists(node):
        if not isinstance(node, dict):
            return node
        if node and all(isinstance(k, int) for k in node):
            return [lists(node[k]) for k in sorted(node)]
        return {k: lists(v) for k, v in node.items()}

    return lists(root)


# ----------------------------------------------------------------------------- run checkpoints

def save_checkpoint(run_dir: str | os.PathLike, step: int, tree: Any, metadata: dict,
                    keep: int = 0) -> str:
    """Save ``tree`` as ``RUN_DIR/checkpoints/step_<step>``; with ``keep > 0`` only the
    ``keep`` newest checkpoints are kept afterwards. Returns the directory."""
    root = os.path.join(os.fspath(run_dir), CHECKPOINT_SUBDIR)
    path = save_pytree(os.path.join(root, checkpoint_dir_name(step)), tree, {**metadata, "step": int(step)})
    if keep > 0:
        for _, old in list_checkpoints(run_dir)[:-keep]:
            if os.path.normpath(old) != os.path.normpath(path):
                shutil.rmtree(old, ignore_errors=True)
    return path
