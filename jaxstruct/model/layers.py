"""Dense layers as plain pytrees: a layer is ``{"w": (in, out), "b": (out,)}``."""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from jaxstruct.model.config import INIT_SCHEMES

Dense = dict  # {"w": (in, out), "b": (out,)}


def init_dense(key: jax.Array, in_size: int, out_size: int, scheme: str = "torch") -> Dense:
    """A freshly initialised layer.

    ``torch``: PyTorch ``nn.Linear``'s default (StructureNet's), weights and bias
    ~ U(-1/sqrt(in), 1/sqrt(in)). Each ReLU layer then shrinks the spread of its inputs about
    2.4×, so after the dozen layers a chair's encoder stacks, different shapes get root codes
    within ~1e-3 of each other. ``he``: weights ~ U(-sqrt(6/in), sqrt(6/in)) (He et al. 2015,
    variance 2/in) and zero bias, which keeps that spread through the ReLUs.
    """
    kw, kb = jax.random.split(key)
    if scheme == "torch":
        bound = 1.0 / float(in_size) ** 0.5
        return {"w": jax.random.uniform(kw, (in_size, out_size), jnp.float32, -bound, bound),
                "b": jax.random.uniform(kb, (out_size,), jnp.float32, -bound, bound)}
    if scheme == "he":
        bound = (6.0 / float(in_size)) ** 0.5
        return {"w": jax.random.uniform(kw, (in_size, out_size), jnp.float32, -bound, bound),
                "b": jnp.zeros((out_size,), jnp.float32)}
    raise ValueError(f"unknown init scheme {scheme!r} (expected one of {', '.join(INIT_SCHEMES)})")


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
