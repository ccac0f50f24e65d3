"""Bottom-up encoder: leaf boxes -> child-graph GNN per inner node -> root code -> (mu, logvar).

StructureNet (code/model_box.py: BoxEncoder, GNNChildEncoder, RecursiveEncoder, Sampler).
The recursion runs as one vectorised step per depth level, deepest first.
"""

from __future__ import annotations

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
    return {
        "box": init_dense(next(keys), 12, f),
        "child": init_dense(next(keys), f + s, h),
        "message": [init_dense(next(keys), 2 * h + t, h) for _ in range(iters)],
        "parent": init_dense(next(keys), h * (iters + 1), f),
        "sampler": {"hidden": init_dense(next(keys), f, h), "mu": init_dense(next(keys), h, f),
                    "logvar": init_dense(next(keys), h, f)},
    }


def encode_box(params: dict, box: jax.Array) -> jax.Array:
    """(..., 12) -> (..., F) leaf code. StructureNet encodes (center, size, quaternion)."""
    return jax.nn.relu(dense(params["box"], canonical_box(box)))


def encode_child_graph(params: dict, child_codes: jax.Array, child_sem: jax.Array,
                       child_exists: jax.Array, adjacency: jax.Array) -> jax.Array:
    """One GNNChildEncoder pass over a batch of child graphs.

    child_codes (..., C, F), child_sem (..., C, S) one-hot, child_exists (..., C) bool,
    adjacency (..., C, C, T) 0/1 -> parent code (..., F).
    """
    feats = jax.nn.relu(dense(params["child"], jnp.concatenate([child_codes, child_sem], -1)))
    feats = feats * child_exists[..., None]
    h = feats.shape[-1]
    has_edges = jnp.any(adjacency > 0, axis=(-3, -2, -1))[..., None, None]
    out_degree = jnp.sum(adjacency, axis=(-2, -1))[..., None]  # edges leaving each child
    pooled = [jnp.max(feats, axis=-2)]
    for layer in params["message"]:
        w_from, w_to, w_type = split_rows(layer, [h, h, adjacency.shape[-1]])
        # message of edge (i -> j, type t) = relu(W [f_i, f_j, onehot t] + b), averaged at i
        pair = (feats @ w_from)[..., :, None, :] + (feats @ w_to)[..., None, :, :] + layer["b"]
        msg = jax.nn.relu(pair[..., None, :] + w_type)  # (..., C, C, T, H)
        summed = jnp.einsum("...ijt,...ijth->...ih", adjacency, msg)
        averaged = summed / jnp.maximum(out_degree, 1.0)
        # StructureNet skips message passing entirely in a graph without edges
        feats = jnp.where(has_edges, averaged, feats)
        pooled.append(jnp.max(feats, axis=-2))
    return jax.nn.relu(dense(params["parent"], jnp.concatenate(pooled, -1)))


def encode_tree(params: dict, batch: TreeBatch, config: ModelConfig) -> jax.Array:
    """Root codes (B, F) of a batch (teacher structure)."""
    codes = structure.with_dump_row(encode_box(params, jnp.asarray(batch.node_box, jnp.float32)))
    sem_onehot = structure.with_dump_row(jax.nn.one_hot(batch.node_sem, config.n_semantics, dtype=jnp.float32))
    adjacency = structure.graph_adjacency(batch, config.n_edge_types)

    def level_step(codes, level_inputs):
        parents, children, adj = level_inputs
        child_codes = structure.gather_nodes(codes, children)
        child_sem = structure.gather_nodes(sem_onehot, children)
        parent_codes = encode_child_graph(params, child_codes, child_sem, children >= 0, adj)
        return structure.scatter_nodes(codes, parents, parent_codes), None

    levels = (structure.levels_first(batch.graph_node), structure.levels_first(batch.graph_children),
              structure.levels_first(adjacency))
    codes, _ = jax.lax.scan(level_step, codes, levels, reverse=True)  # deepest level first
    return codes[:, 0]


def sample_posterior(params: dict, root_code: jax.Array) -> tuple[jax.Array, jax.Array]:
    """StructureNet's Sampler: root code (B, F) -> (mu, logvar), each (B, F)."""
    hidden = jax.nn.relu(dense(params["sampler"]["hidden"], root_code))
    return dense(params["sampler"]["mu"], hidden), dense(params["sampler"]["logvar"], hidden)
