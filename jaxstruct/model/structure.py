"""Index plumbing shared by encoder, decoder and losses (all batched, no Python recursion).

Node arrays carry one extra "dump" row at index ``N``: gathers of index -1 read it (zeros)
and scatters of index -1 write into it, so padding needs no branches.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxstruct.data.batch import TreeBatch


def dump_index(index: jax.Array, n: int) -> jax.Array:
    """Map -1 ("none") to the dump row ``n``."""
    return jnp.where(index < 0, n, index)


def with_dump_row(x: jax.Array) -> jax.Array:
    """(B, N, ...) -> (B, N + 1, ...) with a zero last row."""
    return jnp.concatenate([x, jnp.zeros_like(x[:, :1])], axis=1)


def gather_nodes(x: jax.Array, index: jax.Array) -> jax.Array:
    """x (B, N + 1, ...) rows at index (B, ...) (-1 reads the dump row) -> (B, ..., ...)."""
    n = x.shape[1] - 1
    flat = dump_index(index, n).reshape(index.shape[0], -1)
    out = jnp.take_along_axis(x, flat.reshape(flat.shape + (1,) * (x.ndim - 2)), axis=1)
    return out.reshape(index.shape + x.shape[2:])


def scatter_nodes(x: jax.Array, index: jax.Array, values: jax.Array) -> jax.Array:
    """x (B, N + 1, ...) with rows index (B, ...) set to values (B, ..., ...); -1 writes the dump."""
    n = x.shape[1] - 1
    flat = dump_index(index, n).reshape(index.shape[0], -1)
    vals = values.reshape(flat.shape + x.shape[2:])
    out = jax.vmap(lambda xb, ib, vb: xb.at[ib].set(vb))(x, flat, vals)
    return out.at[:, n].set(jnp.zeros((), x.dtype))


def scatter_add_nodes(x: jax.Array, index: jax.Array, values: jax.Array) -> jax.Array:
    """x (B, N + 1, ...) with values (B, M, ...) added at rows index (B, M); -1 adds to the dump."""
    n = x.shape[1] - 1
    return jax.vmap(lambda xb, ib, vb: xb.at[ib].add(vb))(x, dump_index(index, n), values)


def graph_adjacency(batch: TreeBatch, n_edge_types: int) -> jax.Array:
    """Symmetric 0/1 typed adjacency of every child graph: (B, L, W, C, C, T) float32.

    StructureNet feeds both directions of every listed edge to its GNNs and its edge targets.
    """
    b, lv, w, c = batch.graph_children.shape
    exists = jnp.asarray(batch.edge_exists)
    g = jnp.where(exists, batch.edge_graph, 0)
    ea, eb = jnp.where(exists, batch.edge_a, 0), jnp.where(exists, batch.edge_b, 0)
    t = jnp.where(exists, batch.edge_type, 0)
    ones = exists.astype(jnp.float32)
    shape_index = jnp.broadcast_to(jnp.arange(b)[:, None], g.shape)
    adj = jnp.zeros((b, lv * w, c, c, n_edge_types), jnp.float32)
    adj = adj.at[shape_index, g, ea, eb, t].max(ones)
    adj = adj.at[shape_index, g, eb, ea, t].max(ones)
    return adj.reshape(b, lv, w, c, c, n_edge_types)


def levels_first(x: jax.Array) -> jax.Array:
    """(B, L, W, ...) -> (L, B, W, ...), the layout ``lax.scan`` runs over."""
    return jnp.moveaxis(x, 1, 0)


def root_and_deeper(root: jax.Array, deeper: jax.Array, width: int) -> jax.Array:
    """Per-level outputs back to (B, L, W, ...): root (B, 1, ...), deeper (L - 1, B, W, ...)."""
    pad = [(0, 0), (0, width - 1)] + [(0, 0)] * (root.ndim - 2)
    return jnp.concatenate([jnp.pad(root, pad)[:, None], jnp.moveaxis(deeper, 0, 1)], axis=1)
