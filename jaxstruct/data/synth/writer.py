"""A procedural dataset on disk, laid out like StructureNet's ``chair_hier/``: one JSON a chair
and the split lists."""

from __future__ import annotations

import os
from typing import Callable, Sequence

import numpy as np

from jaxstruct.data.synth.chair import check_defects, generate_chair
from jaxstruct.data.synth.plan import MAX_CHILDREN
from jaxstruct.io import save_shape
from jaxstruct.shape import Node

SPLIT_NAMES = ("train", "val", "test")
DEFAULT_SPLITS = (0.8, 0.1, 0.1)
SUBSET_SUFFIX = "_no_other_less_than_10_parts"


def shape_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of shape ``index`` of the dataset with ``seed``: independent of n."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def shape_id(seed: int, index: int) -> str:
    return f"chair-s{int(seed)}-{int(index):06d}"


def split_counts(n: int, splits: Sequence[float]) -> list[int]:
    """Shapes per split: proportional, every split with a positive fraction gets one if it can."""
    fractions = np.asarray(splits, float)
    if fractions.ndim != 1 or len(fractions) != len(SPLIT_NAMES) or np.any(fractions < 0) \
            or abs(fractions.sum() - 1.0) > 1e-6:
        raise ValueError(f"splits must be {len(SPLIT_NAMES)} non-negative fractions summing to 1 (got {tuple(splits)})")
    exact = fractions * n
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    for i in np.flatnonzero((fractions > 0) & (counts == 0)):
        donor = int(np.argmax(counts))
        if counts[donor] > 1:
            counts[donor] -= 1
            counts[i] += 1
    return [int(c) for c in counts]


def max_children(root: Node) -> int:
    """The largest number of children of any node."""
    return max([len(root.children)] + [max_children(c) for c in root.children])


def _write_lines(path: str, lines: Sequence[str]) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("".join(f"{line}\n" for line in lines))
    os.replace(tmp, path)


def generate_dataset(out_dir: str | os.PathLike, n: int, seed: int = 0, defects: Sequence[str] = (),
                     n_parts: int | None = None, splits: Sequence[float] = DEFAULT_SPLITS,
                     on_shape: Callable[[str, Node], None] | None = None) -> list[str]:
    """Write ``n`` chairs and StructureNet's split lists into ``out_dir`` (created if needed).

    Shape ``i`` is ``generate_chair(shape_rng(seed, i), ...)`` saved as ``<shape_id>.json``, so
    it is the same whatever ``n``; files are byte-identical for the same arguments. Splits are
    consecutive runs of ids (``split_counts``). ``on_shape(id, node)`` is called after each
    shape is written. Returns the ids in order.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative integer (got {n!r})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer (got {seed!r})")
    counts = split_counts(n, splits)
    defects = tuple(sorted(check_defects(defects)))
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    ids, small = [], set()
    for index in range(n):
        sid = shape_id(seed, index)
        chair = generate_chair(shape_rng(seed, index), n_parts=n_parts, defects=defects)
        save_shape(chair, os.path.join(out_dir, f"{sid}.json"))
        ids.append(sid)
        if max_children(chair) <= MAX_CHILDREN:
            small.add(sid)
        if on_shape is not None:
            on_shape(sid, chair)
    start = 0
    for name, count in zip(SPLIT_NAMES, counts):
        members = ids[start:start + count]
        start += count
        _write_lines(os.path.join(out_dir, f"{name}.txt"), members)
        _write_lines(os.path.join(out_dir, f"{name}{SUBSET_SUFFIX}.txt"), [i for i in members if i in small])
    return ids
