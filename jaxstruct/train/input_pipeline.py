"""The input pipeline of training: the data directory of a run, size buckets with one
``TreeSpec`` each, the seeded batch order of every epoch, and the padded model batches.

Batches hold shapes of one bucket only, so each bucket compiles one train step. A bucket's
spec fits every shape assigned to it (all splits, so validation and test reuse the compiled
shapes) with ``max_nodes`` set to the bucket size. A short last batch is filled with
padding shapes (``shape_valid`` False) instead of repeating shapes.
"""

from __future__ import annotations

import json
import os
import shutil
from typing import NamedTuple, Sequence

import numpy as np

from jaxstruct.train.config import DataConfig, RunConfig

SYNTHETIC_MARKER = "synthetic.json"


class DataError(ValueError):
    """A missing or inconsistent data directory; ``str()`` is one line."""


# ----------------------------------------------------------------------------- data directory

def synthetic_data_dir(data: DataConfig, run_dir: str) -> str:
    """Where a synthetic set lives: ``<data.dir or RUN_DIR/data>/synthetic_n<N>_seed<S>[_parts<P>]``."""
    cache = data.dir if data.dir else os.path.join(run_dir, "data")
    parts = "" if data.n_parts is None else f"_parts{data.n_parts}"
    return os.path.join(cache, f"synthetic_n{data.n}_seed{data.seed}{parts}")


def prepare_data_dir(data: DataConfig, run_dir: str) -> str:
    """The directory holding ``<id>.json`` files and split lists; synthetic sets are generated
    on first use (into a temporary directory renamed into place). Raises ``DataError``."""
    if data.source == "files":
        directory = data.dir
        if not os.path.isdir(directory):
            raise DataError(f"data.dir {directory}: no such directory (set data.dir to StructureNet's chair_hier/)")
        from jaxstruct.data.dataset import split_path

        for split in (data.train_split, data.val_split):
            if not os.path.isfile(split_path(directory, split)):
                raise DataError(f"data.dir {directory}: split list {split} is missing")
        return directory
    directory = synthetic_data_dir(data, run_dir)
    wanted = {"n": data.n, "seed": data.seed, "n_parts": data.n_parts}
    marker = os.path.join(directory, SYNTHETIC_MARKER)
    if os.path.isfile(marker):
        with open(marker, encoding="utf-8") as f:
            found = json.load(f)
        if {k: found.get(k) for k in wanted} != wanted:
            raise DataError(f"{directory}: holds a synthetic set with {found}, not {wanted}")
        return directory
    from jaxstruct.data.synth import generate_dataset

    tmp = f"{directory}.tmp{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    generate_dataset(tmp, data.n, seed=data.seed, n_parts=data.n_parts)
    with open(os.path.join(tmp, SYNTHETIC_MARKER), "w", encoding="utf-8") as f:
        json.dump({**wanted, "generator": "jaxstruct.data.synth.generate_dataset"}, f)
    if os.path.isdir(directory):  # an incomplete earlier attempt
        shutil.rmtree(directory)
    os.rename(tmp, directory)
    return directory


def load_split_trees(data_dir: str, split: str):
    """``(ids, trees)`` of a split list; raises ``DataError`` for a missing list."""
    from jaxstruct.data.dataset import load_split, read_split, split_path

    if not os.path.isfile(split_path(data_dir, split)):
        raise DataError(f"{data_dir}: split list {split} is missing")
    return list(read_split(data_dir, split)), load_split(data_dir, split)


# ----------------------------------------------------------------------------- buckets

class Bucket(NamedTuple):
    """One compiled shape: the spec and the indices of the shapes that use it."""

    size: int          # max_nodes of the spec
    spec: object       # jaxstruct.data.batch.TreeSpec
    indices: tuple[int, ...]


def merge_small_buckets(buckets: dict[int, list[int]], min_count: int) -> dict[int, list[int]]:
    """Move buckets with fewer than ``min_count`` shapes into the next larger one (the largest
    into the one below it), so rare sizes add no compiled step. Keys stay increasing."""
    sizes = sorted(buckets)
    merged: dict[int, list[int]] = {}
    carry: list[int] = []
    for k, size in enumerate(sizes):
        items = carry + list(buckets[size])
        if len(items) < min_count and k < len(sizes) - 1:
            carry = items
            continue
        merged[size], carry = items, []
    if len(merged) > 1:
        last, below = sorted(merged)[-1], sorted(merged)[-2]
        if len(merged[last]) < min_count:
            merged[last] = merged.pop(below) + merged[last]
    return merged


def covering_bucket_sizes(trees: Sequence, bucket_sizes: Sequence[int]) -> tuple[int, ...]:
    """``bucket_sizes`` plus, when some tree is larger than all of them (or none are given),
    a last bucket of the largest node count."""
    from jaxstruct.shape import count_nodes

    largest = max(count_nodes(t) for t in trees)
    sizes = tuple(sorted(set(bucket_sizes)))
    return sizes if sizes and sizes[-1] >= largest else sizes + (largest,)


def make_buckets(trees: Sequence, bucket_sizes: Sequence[int], base_spec, min_count: int) -> list[Bucket]:
    """Buckets over ``trees`` (all splits concatenated), small ones merged upward."""
    from jaxstruct.data.batch import bucket_by_size, fit_spec

    grouped = merge_small_buckets(bucket_by_size(trees, covering_bucket_sizes(trees, bucket_sizes)), min_count)
    return [Bucket(size, fit_spec([trees[i] for i in idx], base_spec)._replace(max_nodes=size), tuple(idx))
            for size, idx in grouped.items()]


def split_buckets(buckets: Sequence[Bucket], start: int, stop: int) -> list[Bucket]:
    """The buckets restricted to the trees ``start <= index < stop`` (re-indexed from 0)."""
    out = []
    for bucket in buckets:
        idx = tuple(i - start for i in bucket.indices if start <= i < stop)
        if idx:
            out.append(bucket._replace(indices=idx))
    return out


# ----------------------------------------------------------------------------- batch order

class PlannedBatch(NamedTuple):
    bucket: int                 # index into the bucket list
    indices: np.ndarray         # (<= batch_size,) tree indices of the batch's valid shapes


def plan_epoch(buckets: Sequence[Bucket], batch_size: int, rng: np.random.Generator) -> list[PlannedBatch]:
    """One epoch's batches: each bucket shuffled and cut into batches, then the batches of all
    buckets shuffled together. Consumes ``rng`` (whose state is checkpointed)."""
    batches = []
    for b, bucket in enumerate(buckets):
        order = rng.permutation(np.asarray(bucket.indices, dtype=np.int64))
        batches += [PlannedBatch(b, order[i:i + batch_size]) for i in range(0, len(order), batch_size)]
    return [batches[i] for i in rng.permutation(len(batches))]


def fixed_batches(buckets: Sequence[Bucket], batch_size: int) -> list[PlannedBatch]:
    """Batches in file order (validation / evaluation)."""
    return [PlannedBatch(b, np.asarray(bucket.indices[i:i + batch_size], dtype=np.int64))
            for b, bucket in enumerate(buckets) for i in range(0, len(bucket.indices), batch_size)]


def make_batch(trees: Sequence, planned: PlannedBatch, buckets: Sequence[Bucket], batch_size: int, sem):
    """The padded ``TreeBatch`` of a planned batch (always ``batch_size`` shapes)."""
    from jaxstruct.data.batch import trees_to_batch

    return trees_to_batch([trees[i] for i in planned.indices], buckets[planned.bucket].spec, sem,
                          batch_size=batch_size)


def generator_state(rng: np.random.Generator) -> dict:
    """JSON-ready state of a numpy Generator (PCG64's 128-bit ints are plain Python ints)."""
    return rng.bit_generator.state


def generator_from_state(state: dict) -> np.random.Generator:
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


# ----------------------------------------------------------------------------- model batches

class Prepared(NamedTuple):
    """A split encoded once: one single-shape TreeBatch per tree, grouped into buckets."""

    trees: list
    rows: list                 # TreeBatch with batch axis 1, per tree
    buckets: list              # Bucket, indices into trees
    padding: list              # per bucket: a TreeBatch row with shape_valid False


def encode_split(trees: list, buckets: list, sem, split: str) -> Prepared:
    """Encode every tree with its bucket's spec (a tree the spec cannot hold fails here, naming it)."""
    from jaxstruct.data.batch import trees_to_batch

    rows: list = [None] * len(trees)
    padding = []
    for bucket in buckets:
        for i in bucket.indices:
            try:
                rows[i] = trees_to_batch([trees[i]], bucket.spec, sem)
            except ValueError as e:
                raise DataError(f"{split} shape {i}: {e}") from None
        padding.append(_slice_rows(trees_to_batch([trees[bucket.indices[0]]], bucket.spec, sem, batch_size=2), 1))
    return Prepared(trees, rows, list(buckets), padding)


def _slice_rows(batch, start: int):
    return type(batch)(*(a[start:start + 1] for a in batch))


def assemble_batch(prepared: Prepared, planned: PlannedBatch, batch_size: int):
    """A TreeBatch of exactly ``batch_size`` shapes: the planned trees then padding."""
    from jaxstruct.train.physics_loss import as_model_batch

    parts = [prepared.rows[i] for i in planned.indices]
    parts += [prepared.padding[planned.bucket]] * (batch_size - len(parts))
    return as_model_batch(type(parts[0])(*(np.concatenate(fields) for fields in zip(*parts))))


def base_spec(config: RunConfig, sem):
    """The TreeSpec sizes fixed by the model (children per node, semantics)."""
    from jaxstruct.data.batch import TreeSpec

    return TreeSpec(max_children=config.model.max_children, max_depth=config.model.max_depth,
                    n_semantics=sem.n_semantics)
