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

import functools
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
    edges_over_budget: jax.Array | None = None  # (B,) bool: more edges predicted than message passing took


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
    # (B,) bool: a cap changed the decoding (a node that would have had children kept a leaf by
    # the depth, the level width or the node budget; or more predicted edges than a level's
    # message-edge budget); None where not known
    truncated: jax.Array | None = None


def init_decoder(key: jax.Array, config: ModelConfig) -> dict:
    f, h, s, t, c = (config.feature_size, config.hidden_size, config.n_semantics,
                     config.n_edge_types, config.max_children)
    iters = config.num_dec_gnn_iterations
    keys = iter(jax.random.split(key, 16 + iters))
    layer = functools.partial(init_dense, scheme=config.decoder_init)
    return {
        "sample": [layer(next(keys), f, h), layer(next(keys), h, f)],
        "box": {"hidden": layer(next(keys), f, h), "center": layer(next(keys), h, 3),
                "size": layer(next(keys), h, 3), "rot": layer(next(keys), h, 6)},
        "leaf": [layer(next(keys), f, h), layer(next(keys), h, 1)],
        "child": {
            "parent": layer(next(keys), f, h * c),
            "exists": layer(next(keys), h, 1),
            "edge_latent": layer(next(keys), 2 * h, h),
            "edge_exists": layer(next(keys), h, t),
            "message": [layer(next(keys), 3 * h + t, h) for _ in range(iters)],
            "child": layer(next(keys), h * (iters + 1), h),
            "sem": layer(next(keys), h, s),
            "child2": layer(next(keys), h, f),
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


class MessageEdges(NamedTuple):
    """The predicted edges message passing runs over, as a flat list (jraph style).

    Over the ``B * G`` graphs of a call (``G`` per shape), each of ``C`` slots, each of the
    ``E`` entries is a directed typed edge ``src -> dst`` between flat slot indices
    ``(b * G + g) * C + i``; padding entries have ``valid == False`` and point at slot 0.
    """

    src: jax.Array  # (E,) int32 flat slot that receives the message (StructureNet's "from")
    dst: jax.Array  # (E,) int32 flat slot at the edge's other end
    pair: jax.Array  # (E,) int32 flat (g, i, j) pair index
    edge_type: jax.Array  # (E,) int32
    logit: jax.Array  # (E,) the edge's type logit (its message feature), 0 on padding
    valid: jax.Array  # (E,) bool
    over_budget: jax.Array | None = None  # (B,) bool: the shape predicted more than ``per_shape`` edges


def select_message_edges(edge_logits: jax.Array, present: jax.Array, per_shape: int) -> MessageEdges:
    """The predicted edges (logit > 0 between present slots) of each shape's graphs, at most
    ``per_shape`` of them a shape: where more are predicted, the most confident are kept (so
    a shape's decoding never depends on the other shapes of its batch).

    edge_logits (B, G, C, C, T), present (B, G, C) bool.
    """
    b, c, t = edge_logits.shape[0], edge_logits.shape[2], edge_logits.shape[4]
    mask = (edge_logits > 0) & present[..., :, None, None] & present[..., None, :, None]
    score = jnp.where(mask, jax.lax.stop_gradient(edge_logits), -jnp.inf).reshape(b, -1)
    top, index = jax.lax.top_k(score, min(per_shape, score.shape[1]))  # (B, K) each
    valid = (top > -jnp.inf).reshape(-1)
    index = jnp.where(valid, (index + jnp.arange(b)[:, None] * score.shape[1]).reshape(-1), 0)
    flat_logits = edge_logits.reshape(-1)
    graph, within = index // (c * c * t), index % (c * c * t)
    i, j = within // (c * t), (within // t) % c
    return MessageEdges(src=(graph * c + i).astype(jnp.int32), dst=(graph * c + j).astype(jnp.int32),
                        pair=(index // t).astype(jnp.int32), edge_type=(index % t).astype(jnp.int32),
                        logit=jnp.where(valid, flat_logits[index], 0.0), valid=valid,
                        over_budget=jnp.sum(mask.reshape(b, -1), axis=1) > per_shape)


def pass_messages(layer: dict, feats: jax.Array, pair_latent: jax.Array, edges: MessageEdges) -> jax.Array:
    """One decoder GNN iteration over flat slots: feats (G * C, H) -> (G * C, H).

    A message is ``relu(W [f_src, f_dst, pair latent, type one-hot * logit])``; a slot gets
    the mean of the messages of its edges (StructureNet's ``avg``), zero where it has none.
    pair_latent is (G * C * C, H).
    """
    h = feats.shape[-1]
    n_types = layer["w"].shape[0] - 3 * h
    w_from, w_to, w_pair, w_type = split_rows(layer, [h, h, h, n_types])
    type_feature = jax.nn.one_hot(edges.edge_type, n_types, dtype=feats.dtype) * edges.logit[:, None]
    msg = jax.nn.relu((feats @ w_from)[edges.src] + (feats @ w_to)[edges.dst]
                      + pair_latent[edges.pair] @ w_pair + type_feature @ w_type + layer["b"])
    weight = edges.valid.astype(feats.dtype)
    summed = jax.ops.segment_sum(msg * weight[:, None], edges.src, num_segments=feats.shape[0])
    degree = jax.ops.segment_sum(weight, edges.src, num_segments=feats.shape[0])
    return summed / jnp.maximum(degree, 1.0)[:, None]


def decode_children(params: dict, latent: jax.Array, graph_valid: jax.Array,
                    config: ModelConfig) -> ChildSlots:
    """GNNChildDecoder on parent latents (B, G, F) of B shapes; graph_valid (B, G) bool marks
    real parents.

    Message passing runs over the predicted edges (logit > 0) between predicted children
    (logit > 0) of the valid graphs, at most ``config.message_edges_per_graph * G`` of them
    a shape (the most confident: ``select_message_edges``); an edge's feature is its pair
    latent plus its type's logit. A graph with no such edge keeps its slot features through
    the iterations (StructureNet skips message passing there).
    """
    p = params["child"]
    c, h = config.max_children, config.hidden_size
    lead = latent.shape[:-1]
    latent = latent.reshape(-1, latent.shape[-1])  # (B * G, F)
    n_graphs = latent.shape[0]
    feats = jax.nn.relu(dense(p["parent"], latent)).reshape(n_graphs, c, h)
    exists_logits = dense(p["exists"], feats)[..., 0]
    w_i, w_j = split_rows(p["edge_latent"], [h, h])
    pair_latent = jax.nn.relu((feats @ w_i)[:, :, None, :] + (feats @ w_j)[:, None, :, :]
                              + p["edge_latent"]["b"])  # (G, C, C, H)
    edge_logits = dense(p["edge_exists"], pair_latent)  # (G, C, C, T)
    present = (exists_logits > 0) & jnp.reshape(graph_valid, (n_graphs, 1))
    edges = select_message_edges(edge_logits.reshape(lead + edge_logits.shape[1:]), present.reshape(lead + (c,)),
                                 config.message_edges_per_graph * lead[1])
    graph_has_edges = jax.ops.segment_max(edges.valid, edges.src // c, num_segments=n_graphs)
    passes = jnp.repeat(graph_has_edges, c)[:, None]
    flat_feats, flat_pairs = feats.reshape(-1, h), pair_latent.reshape(-1, h)
    per_iteration = [flat_feats]
    for layer in p["message"]:
        flat_feats = jnp.where(passes, pass_messages(layer, flat_feats, flat_pairs, edges), flat_feats)
        per_iteration.append(flat_feats)
    feats = jax.nn.relu(dense(p["child"], jnp.concatenate(per_iteration, -1))).reshape(lead + (c, h))
    return ChildSlots(features=jax.nn.relu(dense(p["child2"], feats)),
                      sem_logits=dense(p["sem"], feats), exists_logits=exists_logits.reshape(lead + (c,)),
                      edge_logits=edge_logits.reshape(lead + edge_logits.shape[1:]),
                      edges_over_budget=edges.over_budget)


def match_children(gt_boxes: jax.Array, gt_exists: jax.Array, slot_boxes: jax.Array,
                   slot_exists_logits: jax.Array | None = None, exists_per_box: float = 0.0) -> jax.Array:
    """Hungarian matching of ground-truth children to predicted slots, per graph.

    gt_boxes (..., C, 12), gt_exists (..., C), slot_boxes (..., C, 12) -> (..., C) slot index
    of every ground-truth child (padding children get the left-over slots). Cost: the box loss
    (StructureNet's); with ``slot_exists_logits`` (..., C), also ``exists_per_box`` times the
    existence loss the match decides: taking slot j for a real child changes its existence
    BCE from softplus(l_j) to softplus(-l_j), by -l_j (``ModelConfig.match_existence``).
    """
    cost = box_distance_value(slot_boxes[..., None, :, :], gt_boxes[..., :, None, :])  # (..., gt, slot)
    if slot_exists_logits is not None:
        cost = cost - exists_per_box * jax.lax.stop_gradient(slot_exists_logits)[..., None, :]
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
        valid = (parents >= 0) & jnp.asarray(batch.shape_valid)[:, None]
        slots = decode_children(params, structure.gather_nodes(latent, parents), valid, config)
        slot_box = decode_box(params, slots.features)
        existence = (slots.exists_logits, config.loss_weight_exists / config.loss_weight_box) if config.match_existence else ()
        gt_to_slot = match_children(structure.gather_nodes(gt_box, children), children >= 0, slot_box, *existence)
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
    level or ``decode_max_nodes`` nodes a shape; ``truncated`` marks the shapes a cap changed.
    """
    z = jnp.asarray(z, jnp.float32)
    b = z.shape[0]
    n, width = config.decode_max_nodes, config.decode_level_width
    allowed = jnp.asarray(tables.allowed_children)
    leaf_kind = jnp.asarray(tables.leaf_kind)
    index = jnp.arange(n + 1)

    latent = jnp.zeros((b, n + 1, config.feature_size), z.dtype).at[:, 0].set(decode_root(params, z))
    exists = jnp.zeros((b, n + 1), bool).at[:, 0].set(True)
    sem = jnp.zeros((b, n + 1), jnp.int32).at[:, 0].set(tables.root_id)
    depth = jnp.full((b, n + 1), -1, jnp.int32).at[:, 0].set(0)
    parent = jnp.full((b, n + 1), -1, jnp.int32)
    count = jnp.ones((b,), jnp.int32)

    def wants_children(latent, exists, sem, depth, level):
        return (exists & (depth == level) & ~leaf_kind[sem]
                & (leaf_logit(params, latent) <= _logit(config.leaf_threshold)))

    def level_step(carry, level):
        latent, exists, sem, depth, parent, count, truncated = carry
        expandable = wants_children(latent, exists, sem, depth, level) & (index < n)
        order = jnp.argsort(jnp.where(expandable, index, n + 1 + index), axis=1)[:, :width]
        chosen = jnp.take_along_axis(expandable, order, axis=1)
        graph_node = jnp.where(chosen, order, -1).astype(jnp.int32)  # (B, Wd)
        slots = decode_children(params, structure.gather_nodes(latent, graph_node), chosen, config)
        present = chosen[..., None] & (slots.exists_logits > _logit(config.exists_threshold))
        rank = jnp.cumsum(present.reshape(b, -1), axis=1).reshape(present.shape) - 1
        new_index = count[:, None, None] + rank
        truncated = (truncated | (jnp.sum(expandable, axis=1) > width) | jnp.any(present & (new_index >= n), axis=(1, 2))
                     | slots.edges_over_budget)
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
        return (latent, exists, sem, depth, parent, count, truncated), (graph_node, graph_children, edges)

    n_levels = max(config.max_depth - 1, 1)
    (latent, exists, sem, depth, parent, _, truncated), graphs = jax.lax.scan(
        level_step, (latent, exists, sem, depth, parent, count, jnp.zeros(b, bool)), jnp.arange(n_levels))
    truncated = truncated | jnp.any(wants_children(latent, exists, sem, depth, n_levels)[:, :n], axis=1)
    graph_node, graph_children, edges = (jnp.moveaxis(g, 0, 1) for g in graphs)
    return DecodedBatch(node_exists=exists[:, :n], node_box=decode_box(params, latent[:, :n]),
                        node_sem=sem[:, :n], node_depth=depth[:, :n], node_parent=parent[:, :n],
                        graph_node=graph_node, graph_children=graph_children, graph_edges=edges,
                        truncated=truncated)
