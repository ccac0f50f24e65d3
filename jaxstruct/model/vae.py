"""StructureNet's hierarchical graph VAE over part boxes: the public model API.

``params = {"encoder": ..., "decoder": ...}`` (plain dicts of float32 arrays).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.data.batch import TreeBatch
from jaxstruct.data.semantics import Semantics, load_semantics
from jaxstruct.frames import box_rotations
from jaxstruct.model import decoder as dec
from jaxstruct.model import encoder as enc
from jaxstruct.model.config import ModelConfig
from jaxstruct.model.decoder import DecodedBatch, SemanticTables, TeacherForced
from jaxstruct.model.losses import free_nats_kl, kl_divergence, reconstruction_losses
from jaxstruct.shape import EDGE_TYPES, Edge, Node

__all__ = ["ModelConfig", "DecodedBatch", "TeacherForced", "ExtraLoss", "Forward", "init_params", "encode", "forward",
           "loss_fn", "teacher_forced", "teacher_forced_held", "decode", "decoded_to_trees", "reconstruct", "semantic_tables"]

# extra_loss(params, batch, forward, key, inputs) -> (scalar, metrics): e.g. the physics terms
# (jaxstruct.train.physics_loss); ``forward`` is the step's ``Forward`` (posterior, its sample z,
# the teacher-forced decoding); added to the total as is (weight it inside). ``key`` is the
# step's own PRNG key (fold it in before use), ``inputs`` whatever the caller passed to loss_fn.
# An extra_loss whose attribute ``needs_held_boxes`` is true is given ``forward.held_node_box``.
ExtraLoss = Callable[[dict, TreeBatch, "Forward", jax.Array, Any], tuple[jax.Array, dict[str, jax.Array]]]

RECONSTRUCTION_TERMS = ("box", "anchor", "leaf", "exists", "semantic", "edge_exists", "sym", "adj")


def init_params(key: jax.Array, config: ModelConfig) -> dict:
    k_enc, k_dec = jax.random.split(key)
    return {"encoder": enc.init_encoder(k_enc, config), "decoder": dec.init_decoder(k_dec, config)}


def encode(params: dict, batch: TreeBatch, config: ModelConfig) -> tuple[jax.Array, jax.Array]:
    """Posterior (mu, logvar), each (B, F)."""
    return enc.sample_posterior(params["encoder"], enc.encode_tree(params["encoder"], batch, config))


def _batch_mean(per_shape: jax.Array, valid: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(valid, per_shape, 0.0)) / jnp.maximum(jnp.sum(valid), 1)


class Forward(NamedTuple):
    """The differentiable forward pass of ``loss_fn``: posterior (B, F) each, its sample z
    (B, F) and the teacher-forced decoding of z."""

    mu: jax.Array
    logvar: jax.Array
    z: jax.Array
    decoded: TeacherForced
    # (B, N, 12) decoded.node_box once more, its gradient reaching the decoder's parameters but
    # not z (``forward(..., held_boxes=True)``); None otherwise
    held_node_box: jax.Array | None = None


def teacher_forced(params: dict, z: jax.Array, batch: TreeBatch, config: ModelConfig) -> TeacherForced:
    """The decoding of latents z (B, F) along the batch's ground-truth structure."""
    return dec.teacher_forced(params["decoder"], z, batch, config)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def teacher_forced_held(params: dict, z: jax.Array, batch: TreeBatch,
                        config: ModelConfig) -> tuple[TeacherForced, jax.Array]:
    """``(decoding, node_box)``: ``teacher_forced(params, z, ...)`` and its node boxes (B, N, 12)
    again, as if decoded from ``stop_gradient(z)``: the second output's cotangent reaches the
    parameters but not z. One forward pass where decoding twice would take two, and one
    backward pass with both cotangents (the z-only pass for the first is the cheap part)."""
    decoded = teacher_forced(params, z, batch, config)
    return decoded, decoded.node_box


def _teacher_forced_held_fwd(params, z, batch, config):
    decoded, pullback = jax.vjp(lambda p, latent: teacher_forced(p, latent, batch, config), params, z)
    return (decoded, decoded.node_box), pullback


def _teacher_forced_held_bwd(config, pullback, cotangents):
    decoded_ct, held_ct = cotangents
    params_ct, _ = pullback(decoded_ct._replace(node_box=decoded_ct.node_box + held_ct))
    _, z_ct = pullback(decoded_ct)  # only its z cotangent is kept: the weight gradients are dead code
    return params_ct, z_ct, None


teacher_forced_held.defvjp(_teacher_forced_held_fwd, _teacher_forced_held_bwd)


def forward(params: dict, batch: TreeBatch, key: jax.Array, config: ModelConfig,
            held_boxes: bool = False) -> Forward:
    """Encode, sample z = mu + sigma * eps (eps from ``key``; z = mu when not variational) and
    decode along the ground-truth structure; with ``held_boxes`` also ``held_node_box``
    (``teacher_forced_held``)."""
    mu, logvar = encode(params, batch, config)
    if config.variational:
        z = mu + jnp.exp(0.5 * logvar) * jax.random.normal(key, mu.shape, mu.dtype)
    else:
        z = mu
    if held_boxes:
        return Forward(mu, logvar, z, *teacher_forced_held(params, z, batch, config))
    return Forward(mu, logvar, z, teacher_forced(params, z, batch, config))


def loss_fn(params: dict, batch: TreeBatch, key: jax.Array, config: ModelConfig,
            extra_loss: ExtraLoss | None = None, kl_scale: jax.Array | float = 1.0,
            extra_inputs: Any = None, extra_scale: jax.Array | float = 1.0) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Teacher-forced reconstruction + kl_scale·β·KL, mean over the valid shapes of the batch.

    ``kl_scale`` (a scalar, may be traced) is the KL warm-up factor; the reported ``kldiv``
    term is β·KL at full weight either way. ``extra_scale`` likewise scales the ``extra_loss``
    term in the total (its warm-up), not what it reports. Returns the total and the weighted terms (keys:
    box, anchor, leaf, exists, semantic, edge_exists, sym, adj, kldiv; ``recon`` = their sum
    without kldiv; ``total`` = what is minimised) plus whatever ``extra_loss`` reports
    (it is given ``extra_inputs``).
    """
    fwd = forward(params, batch, key, config, held_boxes=getattr(extra_loss, "needs_held_boxes", False))
    mu, logvar, decoded = fwd.mu, fwd.logvar, fwd.decoded
    valid = jnp.asarray(batch.shape_valid)
    if config.variational:
        kl = kl_divergence(mu, logvar)
        kl_objective = kl if config.kl_free_nats <= 0 else free_nats_kl(mu, logvar, valid, config.kl_free_nats)
    else:
        kl = kl_objective = jnp.zeros(mu.shape[0], mu.dtype)
    per_shape = reconstruction_losses(decoded, batch, config)
    per_shape["kldiv"] = kl
    weights = config.loss_weights()
    metrics = {name: weights[name] * _batch_mean(value, valid) for name, value in per_shape.items()}
    metrics["recon"] = sum(metrics[name] for name in RECONSTRUCTION_TERMS)
    total = metrics["recon"] + kl_scale * weights["kldiv"] * _batch_mean(kl_objective, valid)
    if extra_loss is not None:
        extra, extra_metrics = extra_loss(params, batch, fwd, key, extra_inputs)
        total = total + extra_scale * extra
        metrics.update(extra_metrics)
    metrics["total"] = total
    return total, metrics


@functools.lru_cache(maxsize=8)
def _tables_for(path: str | None) -> SemanticTables:
    return semantic_tables(load_semantics(path))


def semantic_tables(sem: Semantics) -> SemanticTables:
    """The allowed parent -> child semantics and leaf-only ids of a table, as arrays."""
    allowed = np.zeros((sem.n_semantics, sem.n_semantics), bool)
    for parent, kids in enumerate(sem.children):
        allowed[parent, list(kids)] = True
    leaf_kind = np.array([not kids for kids in sem.children])
    return SemanticTables(allowed_children=allowed, leaf_kind=leaf_kind, root_id=sem.root_id)


def decode(params: dict, z: jax.Array, config: ModelConfig) -> DecodedBatch:
    """Free decoding of latents z (B, F) into fixed-size hierarchy arrays (see DecodedBatch)."""
    return dec.free_decode(params["decoder"], z, config, _tables_for(config.semantics_path))


def _host_box(box: np.ndarray) -> np.ndarray:
    """A float64 box with positive size and exactly orthonormal axes."""
    box = np.asarray(box, np.float64)
    rotation = box_rotations(box)
    return np.concatenate([box[0:3], np.maximum(box[3:6], 1e-6), rotation[:, 0], rotation[:, 1]])


def decoded_to_trees(decoded: DecodedBatch, sem: Semantics) -> list[Node]:
    """Host-side ``Node`` trees of a free decoding (a node's id is its decoded index).

    Children keep slot order; an edge i -> j of type t is kept where predicted between
    two present, distinct children (StructureNet keeps both directions as separate edges;
    no params). A node that expanded to no child is a leaf.
    """
    host = DecodedBatch(*(np.asarray(a) for a in decoded))
    trees = []
    for b in range(host.node_exists.shape[0]):
        graph_of = {int(host.graph_node[b, level, w]): (int(level), int(w))
                    for level, w in zip(*np.nonzero(host.graph_node[b] >= 0))}

        def children_and_edges(i: int) -> tuple[list[int], list[Edge]]:
            if i not in graph_of:
                return [], []
            slot_nodes = host.graph_children[b][graph_of[i]]  # (C,)
            slots = [int(k) for k in np.flatnonzero(slot_nodes >= 0)]
            position = {k: p for p, k in enumerate(slots)}
            edges = [Edge(part_a=position[si], part_b=position[sj], type=EDGE_TYPES[t])
                     for si, sj, t in zip(*np.nonzero(host.graph_edges[b][graph_of[i]]))
                     if si != sj and si in position and sj in position]
            return [int(slot_nodes[k]) for k in slots], edges

        def build(i: int) -> Node:
            kids, edges = children_and_edges(i)
            return Node(id=i, label=sem.label(int(host.node_sem[b, i])), box=_host_box(host.node_box[b, i]),
                        children=tuple(build(c) for c in kids), edges=tuple(edges),
                        has_children_key=bool(kids), has_edges_key=bool(edges))

        trees.append(build(0))
    return trees


def reconstruct(params: dict, batch: TreeBatch, config: ModelConfig) -> list[Node]:
    """Encode (posterior mean) and free-decode the valid shapes of a batch."""
    mu, _ = encode_jit(params, batch, config)
    trees = decoded_to_trees(decode_jit(params, mu, config), load_semantics(config.semantics_path))
    return [t for t, ok in zip(trees, np.asarray(batch.shape_valid)) if ok]


# Compiled once per process (and config) for every host-side caller: reconstruct, the CLI's
# sample / reconstruct / interpolate / eval.
encode_jit = jax.jit(encode, static_argnums=2)
decode_jit = jax.jit(decode, static_argnums=2)
