"""StructureNet's box-VAE losses, per shape, vectorised over the batch.

Every function returns unweighted per-shape sums, shape (B,), as StructureNet's
``node_recon_loss`` sums over the nodes and graphs of one shape (the batch mean and the
weights are applied in ``vae.loss_fn``). Predicted boxes live in ground-truth node index
space: ``TeacherForced.node_box[b, i]`` is the prediction for ground-truth node ``i``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxstruct.data.batch import TreeBatch
from jaxstruct.model import structure
from jaxstruct.model.boxes import (anchor_distance, box_points, chamfer_mean, map_box, mapped_chamfer_pairs, min_along,
                                   nearest_sample_distance, nearest_sample_squared, sample_chamfers, sum_last,
                                   symmetry_map)
from jaxstruct.model.config import ModelConfig
from jaxstruct.model.decoder import TeacherForced

_FAR = 1e6  # distance² standing in for a masked-out box


def _sum_shape(x: jax.Array) -> jax.Array:
    """(B, ...) -> (B,)."""
    return jnp.sum(x.reshape(x.shape[0], -1), axis=1)


class ChamferTerm(NamedTuple):
    """A loss term made of chamfer halves between box pairs: the pairs (``sample_chamfers``'
    ``(src, dst[, affine])``, leading shape (B, ...)) and the function from their distances
    (one (B, ..., 150) array a pair, in order) to the term's per-shape values {name: (B,)}.
    ``reconstruction_losses`` evaluates every term's pairs in one call."""
    pairs: list
    reduce: Callable[[list], dict]


def evaluate(terms: list[ChamferTerm], backward: str = "autodiff") -> dict[str, jax.Array]:
    """The terms' values, their pairs' distances evaluated together (``sample_chamfers``;
    ``backward``: ``boxes.box_points``')."""
    distances = sample_chamfers([pair for term in terms for pair in term.pairs], backward)
    out, start = {}, 0
    for term in terms:
        out.update(term.reduce(distances[start:start + len(term.pairs)]))
        start += len(term.pairs)
    return out


def node_box_term(tf: TeacherForced, batch: TreeBatch) -> ChamferTerm:
    """``box``: StructureNet's box loss (``boxes.box_distance``) of every ground-truth node."""
    gt = jnp.asarray(batch.node_box, jnp.float32)
    mask = jnp.asarray(batch.node_exists)

    def reduce(distances):
        to_pred, to_gt = distances
        return {"box": _sum_shape(jnp.where(mask, chamfer_mean(to_pred, to_gt, gt, tf.node_box) / 2, 0.0))}

    return ChamferTerm([(gt, tf.node_box), (tf.node_box, gt)], reduce)


def node_losses(tf: TeacherForced, batch: TreeBatch, box_term: bool = True) -> dict[str, jax.Array]:
    """Box, anchor and leaf losses of every ground-truth node (root included); without the box
    loss when ``box_term`` is False (``reconstruction_losses`` evaluates it with the others)."""
    gt = jnp.asarray(batch.node_box, jnp.float32)
    mask = jnp.asarray(batch.node_exists)
    leaf = optax.sigmoid_binary_cross_entropy(tf.node_leaf_logit, jnp.asarray(batch.node_is_leaf, jnp.float32))
    out = evaluate([node_box_term(tf, batch)]) if box_term else {}
    return {**out, "anchor": _sum_shape(jnp.where(mask, anchor_distance(tf.node_box, gt), 0.0)),
            "leaf": _sum_shape(jnp.where(mask, leaf, 0.0))}


def matched_slots(tf: TeacherForced, batch: TreeBatch) -> jax.Array:
    """(B, L, W, C_gt, C_slot) one-hot matching of the real ground-truth children."""
    c = tf.gt_to_slot.shape[-1]
    real = jnp.asarray(batch.graph_children >= 0, jnp.float32)
    return jax.nn.one_hot(tf.gt_to_slot, c, dtype=jnp.float32) * real[..., None]


def graph_losses(tf: TeacherForced, batch: TreeBatch, adjacency: jax.Array,
                 config: ModelConfig) -> dict[str, jax.Array]:
    """Per child graph: slot existence, child semantics, edge existence, unused-slot sizes.

    adjacency (B, L, W, C, C, T): ground-truth typed edges in ground-truth child order.
    """
    graph_mask = jnp.asarray(batch.graph_exists, jnp.float32)
    child_real = jnp.asarray(batch.graph_children >= 0)
    match = matched_slots(tf, batch)
    slot_used = jnp.sum(match, axis=-2)  # (B, L, W, C) 1 where a real child took the slot
    exists = jnp.sum(optax.sigmoid_binary_cross_entropy(tf.slot_exists_logits, slot_used), -1)

    sem_gt = structure.gather_nodes(structure.with_dump_row(jnp.asarray(batch.node_sem)[..., None]),
                                    batch.graph_children)[..., 0]
    sem_pred = jnp.take_along_axis(tf.slot_sem_logits, tf.gt_to_slot[..., None], axis=-2)
    semantic = jnp.where(child_real, optax.softmax_cross_entropy_with_integer_labels(sem_pred, sem_gt), 0.0)

    edge_target = jnp.einsum("...ka,...lb,...klt->...abt", match, match, adjacency)
    c, t = edge_target.shape[-2], edge_target.shape[-1]
    # StructureNet divides by C * T "to make it comparable to the other losses"
    edge = jnp.sum(optax.sigmoid_binary_cross_entropy(tf.slot_edge_logits, edge_target), (-3, -2, -1)) / (c * t)

    unused = jnp.sum((1 - slot_used) * jnp.sum(jnp.square(tf.slot_box[..., 3:6]), -1), -1)
    return {"exists": _sum_shape(exists * graph_mask),
            "semantic": _sum_shape(jnp.sum(semantic, -1) * graph_mask),
            "edge_exists": _sum_shape(edge * graph_mask),
            "unused_box": config.unused_box_weight * _sum_shape(unused * graph_mask)}


def edge_maps(tf: TeacherForced, batch: TreeBatch) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Predicted boxes of both ends of every listed edge and its symmetry map (no gradient).

    Returns box_a, box_b (B, E, 12) and the map (B, E, 3, 4) taking a to b.
    """
    boxes = structure.with_dump_row(tf.node_box)
    box_a = structure.gather_nodes(boxes, batch.edge_node_a)
    box_b = structure.gather_nodes(boxes, batch.edge_node_b)
    return box_a, box_b, symmetry_map(box_a, box_b, jnp.asarray(batch.edge_type))


def sibling_term(batch: TreeBatch, box_a: jax.Array, box_b: jax.Array, maps: jax.Array) -> ChamferTerm:
    """``sym`` / ``adj``: the losses between the predicted boxes of every listed edge's two children.

    Sym: area-weighted two-way chamfer after mapping a by the symmetry (not halved).
    Adj: StructureNet's ``dist1.min() + dist2.min()`` = twice the closest sample pair.
    Each is evaluated on its own edges only (``batch.sym_edges`` / ``batch.adj_edges``).
    """
    def edge_subset(index, *per_edge):  # rows of (B, E, ...) arrays; -1 reads zeros
        return [structure.gather_nodes(structure.with_dump_row(x), index) for x in per_edge]

    sym_a, sym_b, sym_map = edge_subset(batch.sym_edges, box_a, box_b, maps)
    adj_a, adj_b = edge_subset(batch.adj_edges, box_a, box_b)

    def reduce(distances):
        to_b, to_a, adj = distances
        sym = chamfer_mean(to_b, to_a, sym_a, sym_b)
        return {"sym": _sum_shape(jnp.where(jnp.asarray(batch.sym_edges >= 0), sym, 0.0)),
                "adj": _sum_shape(jnp.where(jnp.asarray(batch.adj_edges >= 0), 2 * min_along(adj, -1), 0.0))}

    return ChamferTerm(mapped_chamfer_pairs(sym_map, sym_a, sym_b) + [(adj_a, adj_b)], reduce)


def sibling_losses(batch: TreeBatch, box_a: jax.Array, box_b: jax.Array, maps: jax.Array) -> dict[str, jax.Array]:
    """``sibling_term``'s values: {"sym", "adj"}, each (B,)."""
    return evaluate([sibling_term(batch, box_a, box_b, maps)])


def _nearest_in_boxes(points: jax.Array, boxes: jax.Array, box_mask: jax.Array) -> jax.Array:
    """points (B, S, Q, 3), boxes (B, S, K, 12), box_mask (B, S, K) -> (B, S, Q) distance²
    to the nearest sample of any unmasked box.

    The nearest box of each point is found without gradient by a running minimum over the
    K boxes (elementwise: XLA:CPU is slow on a reduction over the (K, Q) distances), then
    the distance to that box's nearest sample is recomputed with gradient.
    """
    best = jnp.full(points.shape[:-1], _FAR, points.dtype)
    pick = jnp.zeros(points.shape[:-1], jnp.int32)
    for k in range(boxes.shape[2]):
        d = nearest_sample_distance(points, boxes[:, :, k])
        closer = box_mask[:, :, k:k + 1] & (d < best)
        best, pick = jnp.where(closer, d, best), jnp.where(closer, k, pick)
    chosen = jnp.einsum("bsqk,bskc->bsqc", jax.nn.one_hot(pick, boxes.shape[2], dtype=boxes.dtype), boxes)
    return nearest_sample_squared(points[..., None, :], chosen)[..., 0]


def subtree_symmetry(tf: TeacherForced, batch: TreeBatch, maps: jax.Array, backward: str = "autodiff") -> jax.Array:
    """StructureNet's subtree symmetry term, per shape (B,): between two symmetric inner
    siblings, all proper descendants of a, mapped by the siblings' symmetry, against those of
    b: the mean two-way chamfer of the pooled samples times (s_a + s_b) / 2.
    """
    boxes = structure.with_dump_row(tf.node_box)
    boxes_a = structure.gather_nodes(boxes, batch.sub_nodes_a)  # (B, S, K, 12)
    boxes_b = structure.gather_nodes(boxes, batch.sub_nodes_b)
    mask_a, mask_b = jnp.asarray(batch.sub_nodes_a >= 0), jnp.asarray(batch.sub_nodes_b >= 0)
    term_map = jnp.take_along_axis(maps, jnp.maximum(batch.sub_edge, 0)[..., None, None], axis=1)
    boxes_a = map_box(term_map[:, :, None], boxes_a)

    # both directions at once (one copy of the code, as ``sample_chamfers``): the sources
    # a then b along the term axis, each against the other side's boxes
    b, s, k = mask_a.shape
    sources, masks = jnp.concatenate([boxes_a, boxes_b], 1), jnp.concatenate([mask_a, mask_b], 1)
    targets, target_masks = jnp.concatenate([boxes_b, boxes_a], 1), jnp.concatenate([mask_b, mask_a], 1)
    points = box_points(sources, backward).reshape(b, 2 * s, -1, 3)  # (B, 2S, K * P, 3)
    point_mask = jnp.repeat(masks, points.shape[2] // k, axis=-1)
    nearest = _nearest_in_boxes(points, targets, target_masks)
    means = sum_last(jnp.where(point_mask, nearest, 0.0)) / jnp.maximum(jnp.sum(point_mask, -1), 1)  # (B, 2S)
    sym = (means[:, :s] + means[:, s:]) * jnp.asarray(batch.sub_weight, jnp.float32)
    return _sum_shape(jnp.where(jnp.asarray(batch.sub_exists), sym, 0.0))


def subtree_adjacency_term(tf: TeacherForced, batch: TreeBatch) -> ChamferTerm:
    """``subtree_adj``: StructureNet's subtree adjacency term, per shape (B,): between two
    adjacent siblings one of which is inner, twice the closest pair of samples of their
    subtrees' leaves (a minimum over the term's leaf pairs).
    """
    boxes = structure.with_dump_row(tf.node_box)
    box_a = structure.gather_nodes(boxes, batch.adj_pair_a)  # (B, P, 12)
    box_b = structure.gather_nodes(boxes, batch.adj_pair_b)
    exists = jnp.asarray(batch.adj_exists)
    in_term = jnp.asarray(batch.adj_pair_term)[..., None] == jnp.arange(exists.shape[1])  # (B, P, A)

    def reduce(distances):
        closest = min_along(distances[0], -1)  # (B, P)
        per_term = min_along(jnp.where(in_term, closest[..., None], _FAR), 1)  # (B, A)
        return {"subtree_adj": _sum_shape(2 * jnp.where(exists, per_term, 0.0))}

    return ChamferTerm([(box_a, box_b)], reduce)


def subtree_adjacency(tf: TeacherForced, batch: TreeBatch) -> jax.Array:
    """``subtree_adjacency_term``'s value, (B,)."""
    return evaluate([subtree_adjacency_term(tf, batch)])["subtree_adj"]


def kl_divergence_per_dimension(mu: jax.Array, logvar: jax.Array) -> jax.Array:
    """StructureNet's KL term per shape and latent dimension (B, F): -(1 + logvar - mu² - exp(logvar)),
    twice the KL in nats (StructureNet does not halve it)."""
    return -(1 + logvar - jnp.square(mu) - jnp.exp(logvar))


def kl_divergence(mu: jax.Array, logvar: jax.Array) -> jax.Array:
    """StructureNet's KL term, per shape (B,): the sum of ``kl_divergence_per_dimension``."""
    return jnp.sum(kl_divergence_per_dimension(mu, logvar), axis=-1)


def free_nats_kl(mu: jax.Array, logvar: jax.Array, valid: jax.Array, free_nats: float) -> jax.Array:
    """The KL term with free bits (Kingma et al. 2016), per shape (B,), in StructureNet's units.

    A dimension whose KL, averaged over the batch's valid shapes, is below ``free_nats`` nats
    counts as exactly ``free_nats`` (no gradient pushes it lower); the others count as usual.
    The batch mean of the result is ``2 sum_d max(mean_b KL_bd, free_nats)``.
    """
    per_dim = kl_divergence_per_dimension(mu, logvar)  # (B, F), 2 x nats
    weight = jnp.asarray(valid, per_dim.dtype)[:, None]
    batch_mean = jnp.sum(per_dim * weight, 0) / jnp.maximum(jnp.sum(weight), 1.0)  # (F,)
    floor = 2.0 * free_nats
    return jnp.sum(jnp.where(batch_mean[None, :] > floor, per_dim, floor), axis=-1)


def reconstruction_losses(tf: TeacherForced, batch: TreeBatch, config: ModelConfig) -> dict[str, jax.Array]:
    """All unweighted reconstruction terms, each (B,): box (incl. unused slots), anchor, leaf,
    exists, semantic, edge_exists, sym, adj."""
    adjacency = structure.graph_adjacency(batch, config.n_edge_types)
    out = node_losses(tf, batch, box_term=False)
    graph = graph_losses(tf, batch, adjacency, config)
    box_a, box_b, maps = edge_maps(tf, batch)
    chamfers = evaluate([node_box_term(tf, batch), sibling_term(batch, box_a, box_b, maps),
                         subtree_adjacency_term(tf, batch)], config.box_points_backward)
    out["box"] = chamfers["box"] + graph.pop("unused_box")
    out.update(graph)
    out["sym"] = chamfers["sym"] + subtree_symmetry(tf, batch, maps, config.box_points_backward)
    out["adj"] = chamfers["adj"] + chamfers["subtree_adj"]
    return out

