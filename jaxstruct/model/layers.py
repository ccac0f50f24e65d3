"""Dense layers as plain pytrees: a layer is ``{"w": (in, out), "b": (out,)}``."""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

Dense = dict  # {"w": (in, out), "b": (out,)}


def init_dense(key: jax.Array, in_size: int, out_size: int) -> Dense:
    """PyTorch ``nn.Linear``'s default init: weights and bias ~ U(-1/sqrt(in), 1/sqrt(in))."""
    bound = 1.0 / float(in_size) ** 0.5
    kw, kb = jax.random.split(key)
    return {"w": jax.random.uniform(kw, (in_size, out_size), jnp.float32, -bound, bound),
            "b": jax.random.uniform(kb, (out_size,), jnp.float32, -bound, bound)}


def dense(layer: Dense, x: jax.Array) -> jax.Array:
    """``x @ w + b``; x (..., in) -> (..., out)."""
    return x @ layer["w"] + layer["b"]


def split_rows(layer: Dense, sizes: Sequence[int]) -> list[jax.Array]:
    """The weight's row blocks for concatenated inputs: ``dense(l, concat(xs)) == sum(x @ w_i) + b``.

    Lets a layer on a concatenation of per-node and per-pair features be evaluated without
    materialising the pairwise concatenation.
    """
    bounds = [0]
    for s in sizes:
        bounds.append(bounds[-1] + s)
    if bounds[-1] != layer["w"].shape[0]:
        raise ValueError(f"row sizes {list(sizes)} do not add up to {layer['w'].shape[0]}")
    return [layer["w"][a:b] for a, b in zip(bounds[:-1], bounds[1:])]


def init_mlp(key: jax.Array, sizes: Sequence[int]) -> list[Dense]:
    """Layers ``sizes[0] -> sizes[1] -> ... -> sizes[-1]``."""
    keys = jax.random.split(key, len(sizes) - 1)
    return [init_dense(k, a, b) for k, a, b in zip(keys, sizes[:-1], sizes[1:])]


def mlp(layers: Sequence[Dense], x: jax.Array, final_relu: bool = False) -> jax.Array:
    """ReLU between layers (and after the last one where ``final_relu``)."""
    for i, layer in enumerate(layers):
        x = dense(layer, x)
        if i < len(layers) - 1 or final_relu:
            x = jax.nn.relu(x)
    return x
