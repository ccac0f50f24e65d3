"""Top-down decoder: z -> root latent -> per inner node up to C child slots -> boxes.

StructureNet (code/model_box.py: SampleDecoder, BoxDecoder, LeafClassifier,
GNNChildDecoder, RecursiveDecoder). Two modes, both one vectorised step per depth level:

* teacher forced (training): the ground-truth structure decides which nodes expand; each
  graph's predicted slots are matched to its ground-truth children by linear assignment
  on the box loss, and a child's latent is its matched slot's feature;
* free (sampling): existence / leaf / semantics thresholds decide, within a fixed node
  budget (``decode_max_nodes``) and per-level width (``decode_level_width``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxstruct.data.batch import TreeBatch
from jaxstruct.model import structure
from jaxstruct.model.boxes import box_distance_value, rotation_6d_to_box
from jaxstruct.model.config import ModelConfig
from jaxstruct.model.layers import dense, init_dense, split_rows

# Raw-rotation bias: the identity frame, as StructureNet biases its quaternion to (1, 0, 0, 0).
_ROT6_BIAS = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], np.float32)


class ChildSlots(NamedTuple):
    """GNNChildDecoder outputs for a batch of parents (leading dims ``...``)."""

    features: jax.Array  # (..., C, F) child latents
    sem_logits: jax.Array  # (..., C, S)
    exists_logits: jax.Array  # (..., C)
    edge_logits: jax.Array  # (..., C, C, T) directed i -> j


class TeacherForced(NamedTuple):
    """Teacher-forced decoding, in ground-truth node / graph index space."""

    node_latent: jax.Array  # (B, N, F)
    node_box: jax.Array  # (B, N, 12) predicted box of each ground-truth node
    node_leaf_logit: jax.Array  # (B, N)
    slot_box: jax.Array  # (B, L, W, C, 12) predicted box of every child slot
    slot_exists_logits: jax.Array  # (B, L, W, C)
    slot_sem_logits: jax.Array  # (B, L, W, C, S)
    slot_edge_logits: jax.Array  # (B, L, W, C, C, T)
    gt_to_slot: jax.Array  # (B, L, W, C) the slot matched to each ground-truth child


class DecodedBatch(NamedTuple):
    """Free decoding as fixed-size arrays (Nd = decode_max_nodes, Wd = decode_level_width)."""

    node_exists: jax.Array  # (B, Nd) bool
    node_box: jax.Array  # (B, Nd, 12)
    node_sem: jax.Array  # (B, Nd) int32
    node_depth: jax.Array  # (B, Nd) int32
    node_parent: jax.Array  # (B, Nd) int32, -1 for the root / padding
    graph_node: jax.Array  # (B, L, Wd) int32 expanded node, -1 for none
    graph_children: jax.Array  # (B, L, Wd, C) int32 node of each slot, -1 where absent
    graph_edges: jax.Array  # (B, L, Wd, C, C, T) bool predicted edges between present slots


def init_decoder(key: jax.Array, config: ModelConfig) -> dict:
    f, h, s, t, c = (config.feature_size, config.hidden_size, config.n_semantics,
                     config.n_edge_types, config.max_children)
    iters = config.num_dec_gnn_iterations
    keys = iter(jax.random.split(key, 16 + iters))
    return {
        "sample": [init_dense(next(keys), f, h), init_dense(next(keys), h, f)],
        "box": {"hidden": init_dense(next(keys), f, h), "center": init_dense(next(keys), h, 3),
                "size": init_dense(next(keys), h, 3), "rot": init_dense(next(keys), h, 6)},
        "leaf": [init_dense(next(keys), f, h), init_dense(next(keys), h, 1)],
        "child": {
            "parent": init_dense(next(keys), f, h * c),
            "exists": init_dense(next(keys), h, 1),
            "edge_latent": init_dense(next(keys), 2 * h, h),
            "edge_exists": init_dense(next(keys), h, t),
            "message": [init_dense(next(keys), 3 * h + t, h) for _ in range(iters)],
            "child": init_dense(next(keys), h * (iters + 1), h),
            "sem": init_dense(next(keys), h, s),
            "child2": init_dense(next(keys), h, f),
        },
    }


def decode_root(params: dict, z: jax.Array) -> jax.Array:
    """SampleDecoder: z (B, F) -> root latent (B, F)."""
    hidden = jax.nn.relu(dense(params["sample"][0], z))
    return jax.nn.relu(dense(params["sample"][1], hidden))


def decode_box(params: dict, latent: jax.Array) -> jax.Array:
    """BoxDecoder: (..., F) -> (..., 12); center in (-1, 1), size in (0, 2), orthonormal axes.

    StructureNet predicts a unit quaternion; this predicts two raw axes (the continuous
    6D rotation) orthonormalised into our box's x and y axes.
    """
    p = params["box"]
    hidden = jax.nn.relu(dense(p["hidden"], latent))
    center = jnp.tanh(dense(p["center"], hidden))
    size = jax.nn.sigmoid(dense(p["size"], hidden)) * 2
    rot6 = dense(p["rot"], hidden) + jnp.asarray(_ROT6_BIAS)
    return rotation_6d_to_box(center, size, rot6)


def leaf_logit(params: dict, latent: jax.Array) -> jax.Array:
    """LeafClassifier: (..., F) -> (...,)."""
    hidden = jax.nn.relu(dense(params["leaf"][0], latent))
    return dense(params["leaf"][1], hidden)[..., 0]


@jax.custom_vjp
def typed_message_sum(base: jax.Array, type_logits: jax.Array, w_type: jax.Array,
                      mask: jax.Array) -> jax.Array:
    """``out_i = sum_{j,t} mask_ijt relu(base_ij + logit_ijt w_type[t])``: the decoder's
    messages, whose type feature is a one-hot scaled by that type's logit.

    base (..., C, C, H), type_logits and mask (..., C, C, T), w_type (T, H) -> (..., C, H).
    One type at a time, with a hand-written backward pass whose reductions are matrix
    products: this never forms the (..., C, C, T, H) messages (XLA:CPU is slow on the
    reductions autodiff would make of them).
    """
    out = jnp.zeros(base.shape[:-2] + base.shape[-1:], base.dtype)
    for t in range(w_type.shape[0]):
        msg = jax.nn.relu(base + type_logits[..., t:t + 1] * w_type[t])
        out = out + jnp.einsum("...ij,...ijh->...ih", mask[..., t], msg)
    return out


def _typed_message_fwd(base, type_logits, w_type, mask):
    return typed_message_sum(base, type_logits, w_type, mask), (base, type_logits, w_type, mask)


def _typed_message_bwd(residuals, g):
    base, type_logits, w_type, mask = residuals
    h = base.shape[-1]
    g_base = jnp.zeros_like(base)
    g_logits, g_w_type = [], []
    for t in range(w_type.shape[0]):
        logit = type_logits[..., t:t + 1]
        active = (base + logit * w_type[t] > 0) & (mask[..., t:t + 1] > 0)
        g_msg = jnp.where(active, g[..., :, None, :], 0.0)  # (..., C, C, H)
        g_base = g_base + g_msg
        g_logits.append(g_msg @ w_type[t])
        g_w_type.append(type_logits[..., t].reshape(-1) @ g_msg.reshape(-1, h))
    return g_base, jnp.stack(g_logits, -1), jnp.stack(g_w_type), jnp.zeros_like(mask)


typed_message_sum.defvjp(_typed_message_fwd, _typed_message_bwd)


def decode_children(params: dict, latent: jax.Array, config: ModelConfig) -> ChildSlots:
    """GNNChildDecoder on parent latents (..., F).

    Message passing runs over the predicted edges (logit > 0) between predicted children
    (logit > 0); an edge's feature is its pair latent plus its type's logit.
    """
    p = params["child"]
    c, h = config.max_children, config.hidden_size
    feats = jax.nn.relu(dense(p["parent"], latent)).reshape(latent.shape[:-1] + (c, h))
    exists_logits = dense(p["exists"], feats)[..., 0]
    w_i, w_j = split_rows(p["edge_latent"], [h, h])
    pair_latent = jax.nn.relu((feats @ w_i)[..., :, None, :] + (feats @ w_j)[..., None, :, :]
                              + p["edge_latent"]["b"])  # (..., C, C, H)
    edge_logits = dense(p["edge_exists"], pair_latent)  # (..., C, C, T)
    present = exists_logits > 0
    edge_mask = ((edge_logits > 0) & present[..., :, None, None] & present[..., None, :, None])
    edge_mask = edge_mask.astype(feats.dtype)
    has_edges = jnp.any(edge_mask > 0, axis=(-3, -2, -1))[..., None, None]
    out_degree = jnp.sum(edge_mask, axis=(-2, -1))[..., None]
    per_iteration = [feats]
    for layer in p["message"]:
        w_from, w_to, w_pair, w_type = split_rows(layer, [h, h, h, edge_logits.shape[-1]])
        base = ((feats @ w_from)[..., :, None, :] + (feats @ w_to)[..., None, :, :]
                + pair_latent @ w_pair + layer["b"])  # (..., C, C, H)
        summed = typed_message_sum(base, edge_logits, w_type, edge_mask)
        feats = jnp.where(has_edges, summed / jnp.maximum(out_degree, 1.0), feats)
        per_iteration.append(feats)
    feats = jax.nn.relu(dense(p["child"], jnp.concatenate(per_iteration, -1)))
    return ChildSlots(features=jax.nn.relu(dense(p["child2"], feats)),
                      sem_logits=dense(p["sem"], feats), exists_logits=exists_logits,
                      edge_logits=edge_logits)


def match_children(gt_boxes: jax.Array, gt_exists: jax.Array, slot_boxes: jax.Array) -> jax.Array:
    """Hungarian matching of ground-truth children to predicted slots, per graph.

    gt_boxes (..., C, 12), gt_exists (..., C), slot_boxes (..., C, 12) -> (..., C) slot index
    of every ground-truth child (padding children get the left-over slots). Cost: the box loss.
    """
    cost = box_distance_value(slot_boxes[..., None, :, :], gt_boxes[..., :, None, :])  # (..., gt, slot)
    cost = jnp.where(gt_exists[..., :, None], cost, 0.0)
    c = cost.shape[-1]
    flat = cost.reshape(-1, c, c)

    def assign(matrix):
        rows, cols = optax.assignment.hungarian_algorithm(matrix)
        return jnp.zeros(c, jnp.int32).at[rows].set(cols.astype(jnp.int32))

    return jax.vmap(assign)(flat).reshape(cost.shape[:-1])


def teacher_forced(params: dict, z: jax.Array, batch: TreeBatch, config: ModelConfig) -> TeacherForced:
    """Decode z (B, F) along the ground-truth structure of ``batch``."""
    z = jnp.asarray(z, jnp.float32)
    gt_box = structure.with_dump_row(jnp.asarray(batch.node_box, jnp.float32))
    b, n = batch.node_exists.shape
    latent = jnp.zeros((b, n + 1, config.feature_size), z.dtype).at[:, 0].set(decode_root(params, z))

    def level_step(latent, level_inputs):
        parents, children = level_inputs
        slots = decode_children(params, structure.gather_nodes(latent, parents), config)
        slot_box = decode_box(params, slots.features)
        gt_to_slot = match_children(structure.gather_nodes(gt_box, children), children >= 0, slot_box)
        child_latent = jnp.take_along_axis(slots.features, gt_to_slot[..., None], axis=-2)
        latent = structure.scatter_nodes(latent, children, child_latent)
        return latent, (slot_box, slots.exists_logits, slots.sem_logits, slots.edge_logits, gt_to_slot)

    # The root level holds one graph: decoding it apart costs a second compilation of the
    # level step but saves (W - 1) / (L W) of the decoder's work.
    latent, root_out = level_step(latent, (batch.graph_node[:, 0, :1], batch.graph_children[:, 0, :1]))
    deeper = (structure.levels_first(batch.graph_node[:, 1:]), structure.levels_first(batch.graph_children[:, 1:]))
    latent, deeper_out = jax.lax.scan(level_step, latent, deeper)
    width = batch.graph_node.shape[2]
    slot_box, exists_logits, sem_logits, edge_logits, gt_to_slot = (
        structure.root_and_deeper(r, d, width) for r, d in zip(root_out, deeper_out))
    node_latent = latent[:, :n]
    return TeacherForced(node_latent=node_latent, node_box=decode_box(params, node_latent),
                         node_leaf_logit=leaf_logit(params, node_latent), slot_box=slot_box,
                         slot_exists_logits=exists_logits, slot_sem_logits=sem_logits,
                         slot_edge_logits=edge_logits, gt_to_slot=gt_to_slot)


def _logit(probability: float) -> float:
    """The logit at which a sigmoid crosses ``probability``."""
    return float(np.log(probability / (1 - probability)))


class SemanticTables(NamedTuple):
    """What free decoding needs of the semantics table, as arrays."""

    allowed_children: np.ndarray  # (S, S) bool: [parent id, child id]
    leaf_kind: np.ndarray  # (S,) bool: ids the table gives no children
    root_id: int


def free_decode(params: dict, z: jax.Array, config: ModelConfig, tables: SemanticTables) -> DecodedBatch:
    """Sample hierarchies from z (B, F) with StructureNet's decisions, in fixed-size arrays.

    A node expands when its leaf probability is at most ``leaf_threshold``, its semantics
    allows children and it is above depth ``max_depth - 1``; a slot exists when its
    probability exceeds ``exists_threshold``; a child's semantics is the most likely among
    those the table allows under its parent's. Expansion goes breadth-first and stops
    (children dropped, the node kept as a leaf) beyond ``decode_level_width`` nodes a
    level or ``decode_max_nodes`` nodes a shape.
    """
    z = jnp.asarray(z, jnp.float32)
    b = z.shape[0]
    n, width, c = config.decode_max_nodes, config.decode_level_width, config.max_children
    allowed = jnp.asarray(tables.allowed_children)
    leaf_kind = jnp.asarray(tables.leaf_kind)
    index = jnp.arange(n + 1)

    latent = jnp.zeros((b, n + 1, config.feature_size), z.dtype).at[:, 0].set(decode_root(params, z))
    exists = jnp.zeros((b, n + 1), bool).at[:, 0].set(True)
    sem = jnp.zeros((b, n + 1), jnp.int32).at[:, 0].set(tables.root_id)
    depth = jnp.full((b, n + 1), -1, jnp.int32).at[:, 0].set(0)
    parent = jnp.full((b, n + 1), -1, jnp.int32)
    count = jnp.ones((b,), jnp.int32)

    def level_step(carry, level):
        latent, exists, sem, depth, parent, count = carry
        expandable = (exists & (depth == level) & ~leaf_kind[sem]
                      & (leaf_logit(params, latent) <= _logit(config.leaf_threshold)))
        expandable = expandable & (index < n)
        order = jnp.argsort(jnp.where(expandable, index, n + 1 + index), axis=1)[:, :width]
        chosen = jnp.take_along_axis(expandable, order, axis=1)
        graph_node = jnp.where(chosen, order, -1).astype(jnp.int32)  # (B, Wd)
        slots = decode_children(params, structure.gather_nodes(latent, graph_node), config)
        present = chosen[..., None] & (slots.exists_logits > _logit(config.exists_threshold))
        rank = jnp.cumsum(present.reshape(b, -1), axis=1).reshape(present.shape) - 1
        new_index = count[:, None, None] + rank
        present = present & (new_index < n)
        graph_children = jnp.where(present, new_index, -1).astype(jnp.int32)  # (B, Wd, C)
        parent_sem = structure.gather_nodes(sem[..., None], graph_node)[..., 0]
        sem_logits = jnp.where(allowed[parent_sem][:, :, None, :], slots.sem_logits, -jnp.inf)
        child_sem = jnp.argmax(sem_logits, axis=-1).astype(jnp.int32)
        latent = structure.scatter_nodes(latent, graph_children, slots.features)
        exists = structure.scatter_nodes(exists, graph_children, present)
        sem = structure.scatter_nodes(sem, graph_children, child_sem)
        depth = structure.scatter_nodes(depth, graph_children, jnp.full(present.shape, level + 1, jnp.int32))
        parent = structure.scatter_nodes(parent, graph_children,
                                         jnp.broadcast_to(graph_node[..., None], present.shape))
        edges = ((slots.edge_logits > _logit(config.edge_threshold))
                 & present[..., :, None, None] & present[..., None, :, None])
        count = count + jnp.sum(present, axis=(1, 2)).astype(jnp.int32)
        return (latent, exists, sem, depth, parent, count), (graph_node, graph_children, edges)

    n_levels = max(config.max_depth - 1, 1)
    (latent, exists, sem, depth, parent, _), graphs = jax.lax.scan(
        level_step, (latent, exists, sem, depth, parent, count), jnp.arange(n_levels))
    graph_node, graph_children, edges = (jnp.moveaxis(g, 0, 1) for g in graphs)
    return DecodedBatch(node_exists=exists[:, :n], node_box=decode_box(params, latent[:, :n]),
                        node_sem=sem[:, :n], node_depth=depth[:, :n], node_parent=parent[:, :n],
                        graph_node=graph_node, graph_children=graph_children, graph_edges=edges)
