"""Bottom-up encoder: leaf boxes -> child-graph GNN per inner node -> root code -> (mu, logvar).

StructureNet (code/model_box.py: BoxEncoder, GNNChildEncoder, RecursiveEncoder, Sampler).
The recursion runs as one vectorised step per depth level, deepest first.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxstruct.data.batch import TreeBatch
from jaxstruct.model import structure
from jaxstruct.model.boxes import canonical_box
from jaxstruct.model.config import ModelConfig
from jaxstruct.model.layers import dense, init_dense, split_rows


def init_encoder(key: jax.Array, config: ModelConfig) -> dict:
    f, h, s, t = config.feature_size, config.hidden_size, config.n_semantics, config.n_edge_types
    iters = config.num_gnn_iterations
    keys = iter(jax.random.split(key, 6 + iters))
    layer = functools.partial(init_dense, scheme=config.encoder_init)
    params = {
        "box": layer(next(keys), 12, f),
        "child": layer(next(keys), f + s, h),
        "message": [layer(next(keys), 2 * h + t, h) for _ in range(iters)],
        "parent": layer(next(keys), h * (iters + 1), f),
        "sampler": {"hidden": layer(next(keys), f, h), "mu": layer(next(keys), h, f),
                    "logvar": layer(next(keys), h, f)},
    }
    if config.posterior_logvar_init is not None:
        head = params["sampler"]["logvar"]
        params["sampler"]["logvar"] = {"w": head["w"] * 0.1,
                                       "b": jnp.full_like(head["b"], config.posterior_logvar_init)}
    return params


def encode_box(params: dict, box: jax.Array) -> jax.Array:
    """(..., 12) -> (..., F) leaf code. StructureNet encodes (center, size, quaternion)."""
    return jax.nn.relu(dense(params["box"], canonical_box(box)))


class LevelEdges(NamedTuple):
    """The directed sibling messages of one depth level, as flat child indices ``w * C + slot``
    into that level's (W, C) child slots; -1 where absent. Both directions of every listed
    edge, duplicates included, as StructureNet's ``edge_tensors``."""

    source: jax.Array  # (B, M) the child a message is averaged into
    target: jax.Array  # (B, M) the other end
    edge_type: jax.Array  # (B, M)


def level_edges(batch: TreeBatch, level: jax.Array) -> LevelEdges:
    """The messages of the graphs at depth ``level`` (a traced scalar), M = 2E."""
    width, c = batch.graph_children.shape[2], batch.graph_children.shape[3]
    on_level = jnp.asarray(batch.edge_exists) & (batch.edge_graph // width == level)
    base = (batch.edge_graph % width) * c
    a = jnp.where(on_level, base + batch.edge_a, -1)
    b = jnp.where(on_level, base + batch.edge_b, -1)
    t = jnp.asarray(batch.edge_type)
    return LevelEdges(source=jnp.concatenate([a, b], 1), target=jnp.concatenate([b, a], 1),
                      edge_type=jnp.concatenate([t, t], 1))


def encode_child_graph(params: dict, child_codes: jax.Array, child_sem: jax.Array,
                       child_exists: jax.Array, edges: LevelEdges) -> jax.Array:
    """One GNNChildEncoder pass over the child graphs of a level.

    child_codes (B, W, C, F), child_sem (B, W, C, S) one-hot, child_exists (B, W, C) bool,
    edges over the W * C slots -> parent codes (B, W, F).
    """
    feats = jax.nn.relu(dense(params["child"], jnp.concatenate([child_codes, child_sem], -1)))
    feats = feats * child_exists[..., None]
    b, w, c, h = feats.shape
    n_types = params["message"][0]["w"].shape[0] - 2 * h if params["message"] else 0
    flat = structure.with_dump_row(feats.reshape(b, w * c, h))
    present = (edges.source >= 0).astype(feats.dtype)
    out_degree = structure.scatter_add_nodes(jnp.zeros((b, w * c + 1), feats.dtype), edges.source, present)
    has_edges = jnp.sum(out_degree[:, :-1].reshape(b, w, c), -1) > 0  # (B, W)
    has_edges = jnp.repeat(has_edges, c, axis=1)[..., None]
    pooled = [jnp.max(feats, axis=-2)]
    for layer in params["message"]:
        w_from, w_to, w_type = split_rows(layer, [h, h, n_types])
        # message of edge (i -> j, type t) = relu(W [f_i, f_j, onehot t] + b), averaged at i
        msg = jax.nn.relu(structure.gather_nodes(flat @ w_from, edges.source)
                          + structure.gather_nodes(flat @ w_to, edges.target)
                          + w_type[edges.edge_type] + layer["b"])  # (B, M, H)
        summed = structure.scatter_add_nodes(jnp.zeros_like(flat), edges.source, msg)
        averaged = summed / jnp.maximum(out_degree, 1.0)[..., None]
        # StructureNet skips message passing entirely in a graph without edges
        inner = jnp.where(has_edges, averaged[:, :-1], flat[:, :-1])
        flat = structure.with_dump_row(inner)
        pooled.append(jnp.max(inner.reshape(b, w, c, h), axis=-2))
    return jax.nn.relu(dense(params["parent"], jnp.concatenate(pooled, -1)))


def encode_tree(params: dict, batch: TreeBatch, config: ModelConfig) -> jax.Array:
    """Root codes (B, F) of a batch (teacher structure)."""
    codes = structure.with_dump_row(encode_box(params, jnp.asarray(batch.node_box, jnp.float32)))
    sem_onehot = structure.with_dump_row(jax.nn.one_hot(batch.node_sem, config.n_semantics, dtype=jnp.float32))

    def level_step(codes, level_inputs):
        level, parents, children = level_inputs
        child_codes = structure.gather_nodes(codes, children)
        child_sem = structure.gather_nodes(sem_onehot, children)
        parent_codes = encode_child_graph(params, child_codes, child_sem, children >= 0,
                                          level_edges(batch, level))
        return structure.scatter_nodes(codes, parents, parent_codes), None

    n_levels = batch.graph_node.shape[1]
    levels = (jnp.arange(n_levels), structure.levels_first(batch.graph_node),
              structure.levels_first(batch.graph_children))
    codes, _ = jax.lax.scan(level_step, codes, levels, reverse=True)  # deepest level first
    return codes[:, 0]


def sample_posterior(params: dict, root_code: jax.Array) -> tuple[jax.Array, jax.Array]:
    """StructureNet's Sampler: root code (B, F) -> (mu, logvar), each (B, F)."""
    hidden = jax.nn.relu(dense(params["sampler"]["hidden"], root_code))
    return dense(params["sampler"]["mu"], hidden), dense(params["sampler"]["logvar"], hidden)
