"""MOI + Hover Penalty as training losses (Koch et al. 2021), with real gradients, on every shape.

One step::

    leaf boxes the decoder predicts  ──►  host: contact interfaces (numpy + manifold3d)
          │                                    │ ContactStructure: which planes make which vertex
          └──────────►  JAX, float64: vertices recomputed from the boxes, MOI solved, Hover Penalty
                         ──► w_moi · MOI + w_hp · HP, differentiated into the network

The physics sees the leaf boxes of

* ``"teacher_forced"``: the ground-truth structure decoded from the posterior sample (the
  reconstruction's boxes, already computed by the loss);
* ``"posterior"``: free decodings of the same posterior samples z, one per valid batch row:
  draws of the aggregate posterior, which is what the fitted sampling prior (``sample.prior:
  fitted``) imitates, so these are the shapes users sample;
* ``"prior"``: free decodings of z ~ N(0, I), one per batch row or ``prior_samples`` (what
  ``sample.prior: standard`` samples);
* ``"both"``: teacher forced and prior, concatenated.

In a free decoding the discrete decisions (which slots exist, which nodes are leaves) are held
fixed and the boxes carry the gradient.

The gradient trains the decoder only (``through_encoder=False``, the default): the posterior
sample z is held fixed (teacher forced: ``vae.teacher_forced_held``, the step's own decoding with
the physics' cotangent kept off z, which costs a z-only backward pass where decoding once more
from the held z cost a forward and a backward pass). Through the encoder
the physics' cheapest descent is to make every code alike, since the average chair stands: on
the quick chairs, posterior decodings with the gradient through z took the KL from 1.74 to 0.92
and doubled the validation reconstruction loss (11 → 22) in 200 steps.

``decode_caps`` (the run's ``physics.decode_caps: data``, the default): the free decodings run
with the training data's node count, level width and depth as caps, not the model's (64 nodes,
16 a level, depth 6): the decoder's work grows with the caps, not with what is decoded, and on
the bench chairs (18 nodes, 4 a level, depth 4) the data's caps make a free decoding's forward
and backward pass 6.6x cheaper. A decoding they change (``DecodedBatch.truncated``) is not what
sampling would give, so it is left out (``physics_left_out`` counts it).

``reach`` > 0 (with ``w_gap``): the host finds the interfaces with parts within ``reach``
counted as touching, and the term gains ``w_gap`` times the gap penalty of the loaded vertices
(``physics.moi.gap_penalty``, as the repair): without it no term brings a part that touches
nothing (an arm just above the seat) down onto another; the Hover Penalty's pull toward the
nearest grounded centroid is mostly sideways.

``w_hover_gap`` > 0: the term gains ``w_hover_gap`` times the mean over shapes of the hover
gap penalty (``physics.moi.hover_gap_penalty``): for each cluster of parts that hovers by the
verdict's tolerances (``physics.contact``, not ``reach``'s, so what the experiment counts as
hovering), the SAT gap from its closest part to the closest grounded part or the ground,
pulled linearly. ``reach`` counts such a part as touching and ``w_gap`` pulls every loaded
vertex of it; this pulls the one gap that decides whether the cluster stands. ``hover_gap_tol``
< 1 finds those clusters with the verdict's tolerances times it: a cluster that barely touches
(a gap between the two tolerances) is pulled in too, so the pull does not stop at the edge of
what counts as contact, where the decoder's noise undoes it (the ``hovering`` metric keeps the
verdict's tolerances).

``moi_loss="tension"``: ``w_moi`` weighs sqrt(MOI) / W, the tension's share of the shape's
weight, instead of the MOI (``moi_loss_values``): the MOI's gradient is proportional to the
tension, so once a decoder's shapes are nearly feasible it no longer pulls (a side-glued arm
carrying 7 % of its weight in tension: MOI 1e-5, gradient at most 2e-4 per unit length), and a weight
large enough to pull there over-pulls the infeasible tail.

``clip_shape_grad_norm`` > 0: each shape's gradient of the solved terms (MOI, HP, and the gap
term's loads) on its leaf boxes is clipped to this norm (``clip_row_gradients``), before it
reaches the decoder. The MOI is steep where two parts barely meet at an edge: on posterior
decodings of the baseline at step 1500, the tension share's gradient on a shape's boxes has
median norm 0.5, 99th percentile 270 (a bar 0.003 beside the seat's edge and 0.008 above it:
its share changes 5 % for a 1e-4 slide, central differences agree), and those few shapes set
the step's gradient norm.

The interfaces are discrete (which box faces bound each interface polygon), so holding them
fixed is exact almost everywhere: the gradient is that of the MOI with the contact structure
of the current boxes, through the solver's implicit differentiation.

Host work runs ``host="callback"``: inside the jitted step, ``jax.pure_callback`` on
stop-gradient boxes (one forward pass); or ``host="prepass"``: a jitted forward pass gives the
boxes, the host their structures, then the step takes them as inputs (a second forward pass,
the same PRNG key, so the same boxes).

Precision: the physics runs in float64 (``jax_enable_x64``, turned on by ``enable_float64``);
its relaxation (penalty 1e6 on the residual, 1e-6 regularisation, tolerance 1e-9) puts
curvatures 1e12 apart in one Hessian, beyond float32. The model stays float32: its batches
are cast to float32 and the boxes are cast up only at the physics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.data.batch import TreeBatch
from jaxstruct.geometry.interfaces import (ContactConfig, HoverBridges, compute_interfaces_batch, hovering_batch,
                                           hovering_bridges_batch)
from jaxstruct.model import vae
from jaxstruct.model.config import ModelConfig
from jaxstruct.model.decoder import DecodedBatch
from jaxstruct.physics.moi import (PhysicsConfig, PhysicsResult, batch_physics, gap_penalty, hover_gap_penalty,
                                  tension_share)
from jaxstruct.physics.pipeline import bucket_for
from jaxstruct.physics.solver import BatchSchedule
from jaxstruct.physics.solver.problem import scales
from jaxstruct.physics.system import UNIT_BOX, BridgeSlots, ContactStructure, pad_bridges, pad_structures

DECODINGS = ("teacher_forced", "posterior", "prior", "both")
HOST_MODES = ("callback", "prepass")
DECODE_CAPS = ("data", "model")  # the run config's physics.decode_caps
MOI_LOSSES = ("moi", "tension")  # the run config's physics.moi_loss (``moi_loss_values``)
MAX_PARTS = 64


@dataclasses.dataclass(frozen=True)
class PhysicsLossSettings:
    """Static settings of the physics terms (the ``physics`` config section, resolved)."""

    w_moi: float = 1.0
    w_hp: float = 1.0
    moi_loss: str = "moi"            # what w_moi weighs: the MOI, or the tension's share of the weight (``moi_loss_values``)
    decoding: str = "teacher_forced"
    prior_samples: int = 0           # prior / both: free decodings a step (0: one per batch row)
    max_parts: int = 16              # leaves a shape's physics holds; shapes with more are left out
    max_vertices: int = 192          # interface vertices a shape's physics holds; likewise
    fraction: float = 1.0            # share of each batch's rows scored (the seed paper: 1/8)
    start_step: int = 0              # the physics weight is 0 before this optimizer step ...
    warmup_steps: int = 0            # ... then rises linearly to 1 over this many
    host: str = "callback"
    physics: PhysicsConfig = PhysicsConfig(exact=False)  # the relaxed MOI (``PhysicsTrainConfig.exact``)
    reach: float = 0.0               # > 0: parts this close count as touching, and ...
    w_gap: float = 0.0               # ... the loaded gaps are closed with this weight (module docstring)
    gap_power: float = 2.0           # the gap term's power of the excess gap (``moi.gap_penalty``)
    through_encoder: bool = False    # the physics gradient reaches the encoder through z (module docstring)
    clip_grad_norm: float = 0.0      # > 0: the step's gradient norm is clipped to this while the physics is on
    clip_shape_grad_norm: float = 0.0  # > 0: each shape's gradient of the solved terms on its boxes is clipped to this
    w_hover_gap: float = 0.0         # each hovering cluster's closest gap is closed with this weight (module docstring)
    hover_gap_tol: float = 1.0       # ... the clusters found with the verdict's tolerances times this
    solver_start: str = "interior_point"  # where the batched solve starts Newton (``solver.BatchSchedule``)
    # free decodings (posterior / prior / both) run with these caps (node budget, level width,
    # depth; each at most the model's), and a decoding a cap tighter than the model's changed
    # is left out; None: the model's caps, every decoding scored (module docstring)
    decode_caps: tuple[int, int, int] | None = None

    def host_contact(self) -> ContactConfig:
        """The tolerances the host finds interfaces with (``reach`` widens them)."""
        contact = self.physics.contact
        if self.reach <= 0:
            return contact
        return contact._replace(contact_tol=max(contact.contact_tol, self.reach),
                                ground_tol=max(contact.ground_tol, self.reach))

    def hover_contact(self) -> ContactConfig:
        """The tolerances the hover-gap term finds its clusters with (``hover_gap_tol`` times the verdict's)."""
        contact, f = self.physics.contact, self.hover_gap_tol
        return contact if f == 1 else contact._replace(contact_tol=f * contact.contact_tol,
                                                       ground_tol=f * contact.ground_tol)

    def decode_config(self, model_config: ModelConfig) -> ModelConfig:
        """The model config the physics' free decodings run with (``decode_caps``)."""
        if self.decode_caps is None:
            return model_config
        nodes, width, depth = self.decode_caps
        return dataclasses.replace(model_config, decode_max_nodes=min(nodes, model_config.decode_max_nodes),
                                   decode_level_width=min(width, model_config.decode_level_width),
                                   max_depth=min(depth, model_config.max_depth))

    def solved_physics(self) -> PhysicsConfig:
        """The physics the loss solves: the host's tolerances place the vertices and the ground."""
        return self.physics._replace(contact=self.host_contact())


def data_decode_caps(spec) -> tuple[int, int, int]:
    """``decode_caps`` for data fitted as the ``TreeSpec`` ``spec`` (``fit_spec``): its largest
    node count, level width and depth (``physics.decode_caps: data``)."""
    return spec.max_nodes, spec.level_width, spec.max_depth


def enable_float64() -> None:
    """The physics needs float64 arrays; the model keeps float32 parameters and batches."""
    jax.config.update("jax_enable_x64", True)


def part_bucket(n_leaves: int) -> int:
    """The physics' part bucket (8, 12, 16, 24, 32, 48, 64: ``pipeline.bucket_for``) holding
    ``n_leaves``, at most ``MAX_PARTS``."""
    return min(bucket_for(n_leaves, 0).n_parts, MAX_PARTS)


def as_model_batch(batch: TreeBatch) -> TreeBatch:
    """The batch with float64 arrays cast to float32 (the model's precision, also under x64)."""
    return type(batch)(*(a.astype(np.float32) if getattr(a, "dtype", None) == np.float64 else a for a in batch))


# ----------------------------------------------------------------------------- leaves (JAX)

class LeafBoxes(NamedTuple):
    """Predicted leaf boxes of R shapes, padded to P parts (leaves in node order).

    boxes: (R, P, 12), unit boxes in the padding; mask: (R, P) bool, a real leaf;
    scored: (R,) bool, a real shape with 1..P leaves (the others are left out).
    """

    boxes: jax.Array
    mask: jax.Array
    scored: jax.Array


def select_leaves(node_box: jax.Array, is_leaf: jax.Array, shape_valid: jax.Array, max_parts: int) -> LeafBoxes:
    """The first ``max_parts`` leaves of each shape: node_box (R, N, 12), is_leaf (R, N) bool."""
    r, n = is_leaf.shape
    if n < max_parts:
        node_box = jnp.concatenate([node_box, jnp.zeros((r, max_parts - n, 12), node_box.dtype)], axis=1)
        is_leaf = jnp.concatenate([is_leaf, jnp.zeros((r, max_parts - n), bool)], axis=1)
        n = max_parts
    index = jnp.arange(n)
    order = jnp.argsort(jnp.where(is_leaf, index, n + index), axis=1)[:, :max_parts]
    count = jnp.sum(is_leaf, axis=1)
    mask = jnp.arange(max_parts)[None, :] < count[:, None]
    boxes = jnp.take_along_axis(node_box, order[..., None], axis=1)
    boxes = jnp.where(mask[..., None], boxes, jnp.asarray(UNIT_BOX, node_box.dtype))
    return LeafBoxes(boxes, mask, shape_valid & (count >= 1) & (count <= max_parts))


def teacher_forced_leaves(node_box: jax.Array, batch: TreeBatch, max_parts: int) -> LeafBoxes:
    """Predicted boxes of the ground-truth leaves, from a teacher-forced decoding's node boxes (B, N, 12)."""
    is_leaf = jnp.asarray(batch.node_exists) & jnp.asarray(batch.node_is_leaf)
    return select_leaves(node_box, is_leaf, jnp.asarray(batch.shape_valid), max_parts)


def free_decoded_leaves(decoded: DecodedBatch, max_parts: int, keep_truncated: bool = True) -> LeafBoxes:
    """Boxes of the nodes of a free decoding that have no child (``vae.decoded_to_trees``'s leaves);
    without ``keep_truncated`` the decodings a cap changed (``decoded.truncated``) are not scored."""
    r, n = decoded.node_exists.shape
    parent = jnp.where(decoded.node_exists & (decoded.node_parent >= 0), decoded.node_parent, n)
    has_child = jnp.zeros((r, n + 1), bool).at[jnp.arange(r)[:, None], parent].set(True)[:, :n]
    keep = jnp.ones(r, bool) if keep_truncated else ~decoded.truncated
    return select_leaves(decoded.node_box, decoded.node_exists & ~has_child, keep, max_parts)


def _concat(parts: list[LeafBoxes]) -> LeafBoxes:
    return LeafBoxes(*(jnp.concatenate(f) for f in zip(*parts)))


def _subset(leaves: LeafBoxes, rows: jax.Array) -> LeafBoxes:
    return LeafBoxes(*(f[rows] for f in leaves))


# ----------------------------------------------------------------------------- host

def _scored_shapes(boxes: np.ndarray, mask: np.ndarray, scored: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """The scored rows (S,) of padded leaf boxes (R, P, 12) and each one's real leaves, (P_i, 12) float64."""
    rows = np.flatnonzero(scored)
    return rows, [np.asarray(boxes[i][mask[i]], np.float64) for i in rows]


def host_contact_structures(boxes: np.ndarray, mask: np.ndarray, scored: np.ndarray, max_vertices: int,
                            contact: ContactConfig = ContactConfig()) -> tuple[ContactStructure, np.ndarray]:
    """Interfaces of each scored shape (numpy in, numpy out): boxes (R, P, 12), mask (R, P),
    scored (R,) → (ContactStructure with a leading R axis, fits (R,) bool). A shape with more
    than ``max_vertices`` interface vertices does not fit and gets the empty structure."""
    r, p = mask.shape
    scored_rows, shapes = _scored_shapes(boxes, mask, scored)
    found: list = [None] * r
    for i, f in zip(scored_rows, compute_interfaces_batch(shapes, contact)):
        found[i] = f if len(f.vert_iface) <= max_vertices else None
    return pad_structures(found, p, max_vertices), np.array([f is not None for f in found], bool)


class HostPhysics(NamedTuple):
    """What the host gives the physics of R shapes (a leading R axis): structure, the
    interfaces (``reach``'s tolerances); fits (R,) bool, it fits ``max_vertices``; bridges,
    each hovering cluster's closest gap (the verdict's tolerances); hovering (R,) bool, the
    shape has a hovering part by the verdict's tolerances."""

    structure: ContactStructure
    fits: Any
    bridges: BridgeSlots
    hovering: Any


def _no_bridges(p: int) -> BridgeSlots:
    return pad_bridges(HoverBridges(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)), 0, p)


def host_bridges(boxes: np.ndarray, mask: np.ndarray, scored: np.ndarray,
                 verdict: ContactConfig) -> tuple[BridgeSlots, np.ndarray]:
    """Each scored shape's hovering clusters and their closest gaps (numpy in, numpy out):
    boxes (R, P, 12), mask (R, P), scored (R,) → (BridgeSlots with a leading R axis, hovering (R,))."""
    r, p = mask.shape
    scored_rows, shapes = _scored_shapes(boxes, mask, scored)
    found = dict(zip(scored_rows, hovering_bridges_batch(shapes, verdict)))
    empty = _no_bridges(p)
    rows = [pad_bridges(found[i], int(mask[i].sum()), p) if i in found else empty for i in range(r)]
    slots = BridgeSlots(*(np.stack(field) for field in zip(*rows)))
    return slots, np.any(slots.mask, axis=1)


def host_hovering(boxes: np.ndarray, mask: np.ndarray, scored: np.ndarray, verdict: ContactConfig) -> np.ndarray:
    """Whether each scored shape has a hovering part (``host_bridges``'s ``hovering`` without its
    gap search): boxes (R, P, 12), mask (R, P), scored (R,) → (R,) bool, False where not scored."""
    hovering = np.zeros(len(mask), bool)
    scored_rows, shapes = _scored_shapes(boxes, mask, scored)
    hovering[scored_rows] = hovering_batch(shapes, verdict)
    return hovering


def host_physics(boxes: np.ndarray, mask: np.ndarray, scored: np.ndarray, settings: "PhysicsLossSettings") -> HostPhysics:
    """``HostPhysics`` of R shapes: interfaces with ``reach``'s tolerances, bridges with
    ``hover_contact``'s (none without ``w_hover_gap``: only its term reads them), ``hovering``
    by the verdict's."""
    structure, fits = host_contact_structures(boxes, mask, scored, settings.max_vertices, settings.host_contact())
    verdict = settings.physics.contact
    if settings.w_hover_gap > 0:
        bridges, hovering = host_bridges(boxes, mask, scored, settings.hover_contact())
        if settings.hover_contact() != verdict:
            hovering = host_hovering(boxes, mask, scored, verdict)
    else:
        bridges = BridgeSlots(*(np.stack([field] * len(mask)) for field in _no_bridges(mask.shape[1])))
        hovering = host_hovering(boxes, mask, scored, verdict)
    return HostPhysics(structure, fits, bridges, hovering)


def _structure_shapes(r: int, p: int, v: int):
    def spec(shape, dtype):
        return jax.ShapeDtypeStruct(shape, dtype)

    index = spec((r, v), np.int32)
    return (ContactStructure(part_mask=spec((r, p), np.bool_), grounded=spec((r, p), np.bool_),
                             mask=spec((r, v), np.bool_), part_a=index, part_b=index, owner=index,
                             other=index, axis=index, sign=spec((r, v), np.float64),
                             planes=spec((r, v, 2, 2), np.int32), grow_per_size=spec((r, v), np.float64),
                             grow_fixed=spec((r, v), np.float64), closes_gap=spec((r, v), np.bool_)),
            spec((r,), np.bool_))


def _host_physics_shapes(r: int, p: int, v: int) -> HostPhysics:
    structure, fits = _structure_shapes(r, p, v)
    slot = jax.ShapeDtypeStruct((r, p), np.int32)
    return HostPhysics(structure, fits, BridgeSlots(slot, slot, jax.ShapeDtypeStruct((r, p), np.bool_)),
                       jax.ShapeDtypeStruct((r,), np.bool_))


def host_physics_callback(leaves: LeafBoxes, settings: PhysicsLossSettings) -> HostPhysics:
    """``host_physics`` called from inside a jitted function (no gradient flows into the host;
    what it finds is discrete)."""
    r, p = leaves.mask.shape

    def host(boxes, mask, scored):
        return host_physics(np.asarray(boxes), np.asarray(mask), np.asarray(scored), settings)

    return jax.pure_callback(host, _host_physics_shapes(r, p, settings.max_vertices),
                             jax.lax.stop_gradient(leaves.boxes), leaves.mask, leaves.scored)


# ----------------------------------------------------------------------------- the loss

@jax.custom_vjp
def clip_row_gradients(x: jax.Array, max_norm: jax.Array) -> jax.Array:
    """The identity on x (R, ...), whose backward pass scales each row's cotangent down to norm
    ``max_norm`` (R,) where it is larger (per-shape gradient clipping)."""
    return x


def _clip_rows_fwd(x, max_norm):
    return x, max_norm


def _clip_rows_bwd(max_norm, cotangent):
    norm = jnp.sqrt(jnp.sum(cotangent.reshape(cotangent.shape[0], -1) ** 2, axis=1))
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-30)).astype(cotangent.dtype)
    return cotangent * scale.reshape((-1,) + (1,) * (cotangent.ndim - 1)), jnp.zeros_like(max_norm)


clip_row_gradients.defvjp(_clip_rows_fwd, _clip_rows_bwd)


def physics_results(leaves: LeafBoxes, structure: ContactStructure, config: PhysicsConfig,
                    solver_start: str) -> PhysicsResult:
    """MOI, Hover Penalty and forces of R shapes in float64 (a leading R axis)."""
    return batch_physics(leaves.boxes.astype(jnp.float64), structure, config, BatchSchedule(start=solver_start))


def moi_loss_values(moi: jax.Array, boxes: jax.Array, part_mask: jax.Array, kind: str) -> jax.Array:
    """What ``w_moi`` weighs, per shape: moi (R,), boxes (R, P, 12), part_mask (R, P) → (R,).

    ``"moi"``: the MOI itself (the paper's), the sum of squared tensions, in volume² units. Its
    gradient, 2 t · dt, fades as the tension t does: a sample carrying 3 % of its weight in tension
    gets a pull 30x weaker than one carrying 100 %.
    ``"tension"``: sqrt(MOI) / W, the tension force's norm as a share of the shape's weight W
    (held, as the gap terms' scales), dimensionless: its gradient, t · dt / |t| / W, keeps its size
    down to ``physics.moi.TENSION_FLOOR``, below which it is quadratic, so it is finite where MOI = 0
    (``physics.moi.tension_share``).
    """
    if kind == "moi":
        return moi
    weight = jax.vmap(lambda b, m: _held_scales(b, m)[0])(boxes, part_mask)
    return tension_share(moi, weight)


def _mean(values: jax.Array, include: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(include, values, 0.0)) / jnp.maximum(jnp.sum(include), 1)


def physics_term(leaves: LeafBoxes, settings: PhysicsLossSettings,
                 inputs: HostPhysics | None = None) -> tuple[jax.Array, dict[str, jax.Array]]:
    """``(w_moi · mean MOI + w_hp · mean HP [+ w_gap · mean gap penalty] [+ w_hover_gap · mean
    hover gap penalty], metrics)`` over the scored shapes of ``leaves``, with ``reach``'s
    tolerances where it is set (the logged ``moi`` and ``hover_penalty`` are then those of the
    shapes with their gaps closed; ``hovering``, the share of them with a hovering part, is by
    the verdict's); ``inputs`` = ``HostPhysics`` from a pre-pass, or None to call the host from here."""
    host = host_physics_callback(leaves, settings) if inputs is None else inputs
    structure, fits = host.structure, host.fits
    physics = settings.solved_physics()
    include = leaves.scored & fits
    solved = leaves
    if settings.clip_shape_grad_norm > 0:  # the term is a mean: each shape's row carries 1 / n of it
        per_row = settings.clip_shape_grad_norm / jnp.maximum(jnp.sum(include), 1).astype(leaves.boxes.dtype)
        solved = leaves._replace(boxes=clip_row_gradients(leaves.boxes, jnp.broadcast_to(per_row, include.shape)))
    result = physics_results(solved, structure, physics, settings.solver_start)
    moi, hover = _mean(result.moi, include), _mean(result.hover_penalty, include)
    weighed = moi_loss_values(result.moi, leaves.boxes.astype(jnp.float64), structure.part_mask, settings.moi_loss)
    term = settings.w_moi * _mean(weighed, include) + settings.w_hp * hover
    real = jnp.any(leaves.mask, axis=1)
    metrics = {"moi": moi.astype(jnp.float32), "hover_penalty": hover.astype(jnp.float32),
               "hovering": _mean(host.hovering.astype(jnp.float32), include).astype(jnp.float32),
               "physics_left_out": jnp.sum(real & ~include).astype(jnp.float32)}
    if settings.reach > 0:
        gaps = jax.vmap(_gap_penalty, in_axes=(0, 0, 0, None, None, None))(
            leaves.boxes.astype(jnp.float64), structure, result.compression, physics.contact, settings.physics.contact,
            settings.gap_power)
        gap = _mean(gaps, include)
        term = term + settings.w_gap * gap
        metrics["gap"] = gap.astype(jnp.float32)
    if settings.w_hover_gap > 0:
        hover_gaps = jax.vmap(_hover_gap_penalty, in_axes=(0, 0, 0, None))(
            leaves.boxes.astype(jnp.float64), leaves.mask, host.bridges, settings.hover_contact())
        hover_gap = _mean(hover_gaps, include)
        term = term + settings.w_hover_gap * hover_gap
        metrics["hover_gap"] = hover_gap.astype(jnp.float32)
    metrics["physics"] = term.astype(jnp.float32)
    return term.astype(jnp.float32), metrics


def _held_scales(boxes, part_mask):
    # the scales only normalise: no gradient, or spreading the parts apart would lower the terms
    return jax.lax.stop_gradient(scales(jnp.prod(boxes[:, 3:6], axis=1), boxes[:, :3], part_mask))


def _gap_penalty(boxes, structure, compression, contact, verdict, power):
    weight, length = _held_scales(boxes, structure.part_mask)
    return gap_penalty(boxes, structure, compression, contact, verdict, weight, length, power)


def _hover_gap_penalty(boxes, part_mask, bridges, verdict):
    return hover_gap_penalty(boxes, part_mask, bridges, verdict, _held_scales(boxes, part_mask)[1])


class PhysicsLoss:
    """The physics terms for ``loss_fn``'s ``extra_loss`` hook, and the pre-pass that feeds
    them when ``host="prepass"``.

    Metrics: ``moi``, ``hover_penalty`` (means over the scored shapes), ``physics``
    (w_moi · moi + w_hp · hover_penalty, what the total gains) and ``physics_left_out``
    (real shapes of the scored rows that did not fit ``max_parts`` / ``max_vertices``).
    """

    def __init__(self, settings: PhysicsLossSettings, model_config: ModelConfig):
        if settings.decoding not in DECODINGS:
            raise ValueError(f"physics decoding must be one of {', '.join(DECODINGS)} (got {settings.decoding!r})")
        if settings.moi_loss not in MOI_LOSSES:
            raise ValueError(f"physics moi_loss must be one of {', '.join(MOI_LOSSES)} (got {settings.moi_loss!r})")
        if settings.host not in HOST_MODES:
            raise ValueError(f"physics host must be one of {', '.join(HOST_MODES)} (got {settings.host!r})")
        self.settings, self.model_config = settings, model_config

    @property
    def needs_held_boxes(self) -> bool:
        """``loss_fn`` hands this term ``Forward.held_node_box``: the teacher-forced boxes with the
        gradient held off z, without a second decoding."""
        return self.settings.decoding in ("teacher_forced", "both") and not self.settings.through_encoder

    def leaves(self, params: dict, batch: TreeBatch, forward: vae.Forward, key: jax.Array) -> LeafBoxes:
        """The leaf boxes the physics scores this step (rows: teacher forced, then free decodings)."""
        s, config = self.settings, self.model_config
        z = forward.z if s.through_encoder else jax.lax.stop_gradient(forward.z)
        parts = []
        if s.decoding in ("teacher_forced", "both"):
            if s.through_encoder:
                node_box = forward.decoded.node_box
            elif forward.held_node_box is not None:
                node_box = forward.held_node_box
            else:
                node_box = vae.teacher_forced(params, z, batch, config).node_box
            parts.append(teacher_forced_leaves(node_box, batch, s.max_parts))
        free_config = s.decode_config(config)
        keep_truncated = free_config == config

        def free_leaves(latent):
            return free_decoded_leaves(vae.decode(params, latent, free_config), s.max_parts, keep_truncated)

        if s.decoding == "posterior":
            free = free_leaves(z)
            parts.append(free._replace(scored=free.scored & jnp.asarray(batch.shape_valid)))
        if s.decoding in ("prior", "both"):
            n_samples = s.prior_samples or batch.node_exists.shape[0]
            parts.append(free_leaves(jax.random.normal(jax.random.fold_in(key, 1), (n_samples, config.feature_size),
                                                       jnp.float32)))
        leaves = parts[0] if len(parts) == 1 else _concat(parts)
        n_rows = leaves.mask.shape[0]
        n_scored = max(1, math.ceil(s.fraction * n_rows))
        if n_scored < n_rows:
            rows = jnp.sort(jax.random.permutation(jax.random.fold_in(key, 2), n_rows)[:n_scored])
            leaves = _subset(leaves, rows)
        return leaves

    def __call__(self, params: dict, batch: TreeBatch, forward: vae.Forward, key: jax.Array,
                 inputs: Any = None) -> tuple[jax.Array, dict[str, jax.Array]]:
        return physics_term(self.leaves(params, batch, forward, key), self.settings, inputs)

    def prepass_leaves(self, params: dict, batch: TreeBatch, key: jax.Array) -> LeafBoxes:
        """The step's forward pass up to the leaf boxes (same key → same boxes), for ``host="prepass"``."""
        return self.leaves(params, batch, vae.forward(params, batch, key, self.model_config, self.needs_held_boxes), key)


def prepass_inputs(leaves: LeafBoxes, settings: PhysicsLossSettings) -> HostPhysics:
    """``HostPhysics`` for the leaves of a pre-pass, as device arrays."""
    host = jax.device_get(leaves)
    return jax.tree.map(jnp.asarray, host_physics(host.boxes, host.mask, host.scored, settings))


def prepass_train_step(train_step, physics: PhysicsLoss):
    """``train_step(state, batch)`` for ``host="prepass"``: a jitted forward pass to the leaf boxes
    (the step's own key), the host structures, then the jitted step with them as inputs."""
    from jaxstruct.train.step import step_keys

    leaves_fn = jax.jit(lambda state, batch: physics.prepass_leaves(state.params, batch, step_keys(state)[1]))

    def step(state, batch):
        return train_step(state, batch, prepass_inputs(leaves_fn(state, batch), physics.settings))

    return step


def prepass_eval_step(eval_step, physics: PhysicsLoss):
    """``eval_step(params, batch, key)`` for ``host="prepass"`` (see ``prepass_train_step``)."""
    leaves_fn = jax.jit(physics.prepass_leaves)

    def step(params, batch, key):
        return eval_step(params, batch, key, prepass_inputs(leaves_fn(params, batch, key), physics.settings))

    return step
