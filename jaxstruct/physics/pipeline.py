"""Host → device: interfaces for many shapes, padded into size buckets, scored by one jitted
function per bucket (and per config).

    scores = score_shapes([leaf_boxes(shape) for shape in shapes], with_grad=True)

Bucket sizes grow by factors of 1.5 and 4/3 (8, 12, 16, 24, 32, ... parts; at least 8 vertices a
part), so a training loop or a benchmark compiles each bucket once and pads by less than half.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.geometry.interfaces import Interfaces, compute_interfaces_batch
from jaxstruct.physics.force_model import ForceSystem
from jaxstruct.physics.moi import PhysicsConfig, PhysicsResult, physics_loss, shape_physics
from jaxstruct.physics.system import force_system, pad_boxes, pad_structures


class ShapeScore(NamedTuple):
    """Host-side result for one shape with P leaves (numpy / Python values)."""

    moi: float
    hover_penalty: float
    residual: float
    relaxed_value: float
    status: int
    num_steps: int
    grounded: np.ndarray  # (P,) bool
    interfaces: Interfaces
    compression: np.ndarray  # (V,) per interface vertex, in interfaces.vertices order
    tension: np.ndarray  # (V,)
    grad: np.ndarray | None  # (P, 12): d(moi + hover_penalty) / d(leaf box)
    boxes: np.ndarray | None = None  # (P, 12) float64: the leaf boxes scored
    labels: tuple[str, ...] = ()  # (P,) their labels, where the caller gave them

    @property
    def normal_forces(self) -> np.ndarray:
        """(V,) compression - tension per interface vertex (positive pushes the parts together)."""
        return self.compression - self.tension


class BucketSizes(NamedTuple):
    """The padded sizes of one physics bucket: every shape in it is padded to these."""

    n_parts: int
    n_verts: int


def _round_up(n: int, smallest: int) -> int:
    """The smallest of smallest * {1, 1.5, 2, 3, 4, 6, ...} that is >= n (padding waste < 50%)."""
    size = smallest
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


def bucket_for(n_parts: int, n_verts: int) -> BucketSizes:
    """Padded sizes for a shape: parts in 8, 12, 16, 24, 32, 48, 64, ...; at least 8 vertices a part."""
    parts = _round_up(n_parts, 8)
    return BucketSizes(parts, max(8 * parts, _round_up(n_verts, 64)))


def stack_padded(boxes_list: list[np.ndarray], interfaces: list[Interfaces], bucket: BucketSizes):
    """Padded device arrays for shapes of one bucket: boxes (B, P, 12) and a ContactStructure
    with a leading batch axis."""
    boxes = np.stack([pad_boxes(b, bucket.n_parts) for b in boxes_list])
    return jnp.asarray(boxes), jax.tree.map(jnp.asarray, pad_structures(interfaces, bucket.n_parts, bucket.n_verts))


@functools.cache
def compiled_physics(config: PhysicsConfig, with_grad: bool):
    """One jitted, vmapped function per (config, with_grad); jit caches one compile per bucket."""
    if not with_grad:
        return jax.jit(jax.vmap(lambda b, s: shape_physics(b, s, config)))

    value_and_grad = jax.vmap(jax.value_and_grad(lambda b, s: physics_loss(b, s, config), has_aux=True))
    return jax.jit(lambda b, s: (lambda out: (out[0][1], out[1]))(value_and_grad(b, s)))


def group_by_bucket(interfaces: list[Interfaces]) -> dict[BucketSizes, list[int]]:
    groups: dict[BucketSizes, list[int]] = {}
    for i, f in enumerate(interfaces):
        groups.setdefault(bucket_for(f.n_parts, len(f.vert_iface)), []).append(i)
    return groups


def score_shapes(boxes_list: list[np.ndarray], config: PhysicsConfig = PhysicsConfig(),
                 with_grad: bool = False, labels_list: list[list[str]] | None = None) -> list[ShapeScore]:
    """MOI, Hover Penalty (and gradients) of many shapes, each given as leaf boxes (P_i, 12)
    (and, optionally, their labels, kept in the scores for rendering)."""
    boxes_list = [np.asarray(b, dtype=np.float64).reshape(-1, 12) for b in boxes_list]
    labels_list = labels_list or [()] * len(boxes_list)
    interfaces = compute_interfaces_batch(boxes_list, config.contact)
    scores: list[ShapeScore | None] = [None] * len(boxes_list)
    fn = compiled_physics(config, with_grad)
    for bucket, members in group_by_bucket(interfaces).items():
        boxes, structure = stack_padded([boxes_list[i] for i in members],
                                        [interfaces[i] for i in members], bucket)
        out = fn(boxes, structure)
        result, grads = out if with_grad else (out, None)
        result = jax.tree.map(np.asarray, result)
        for row, i in enumerate(members):
            scores[i] = _score(result, row, interfaces[i], None if grads is None else np.asarray(grads[row]),
                               boxes_list[i], tuple(labels_list[i]))
    return scores


def _score(result: PhysicsResult, row: int, interfaces: Interfaces, grad, boxes, labels) -> ShapeScore:
    n_parts, n_verts = interfaces.n_parts, len(interfaces.vert_iface)
    return ShapeScore(moi=float(result.moi[row]), hover_penalty=float(result.hover_penalty[row]),
                      residual=float(result.residual[row]), relaxed_value=float(result.relaxed_value[row]),
                      status=int(result.status[row]), num_steps=int(result.num_steps[row]),
                      grounded=interfaces.grounded.copy(), interfaces=interfaces,
                      compression=result.compression[row, :n_verts],
                      tension=result.tension[row, :n_verts],
                      grad=None if grad is None else grad[:n_parts], boxes=boxes, labels=labels)


@functools.partial(jax.jit, static_argnums=2)
def _force_systems(boxes, structure, contact):
    """``force_system`` over a stacked batch, jitted: eager, each of its operations compiles alone."""
    return jax.vmap(lambda b, s: force_system(b, s, contact))(boxes, structure)


def host_force_system(boxes: np.ndarray, interfaces: Interfaces,
                      config: PhysicsConfig = PhysicsConfig()) -> ForceSystem:
    """The same force system as compact numpy arrays for the scipy reference solvers: active
    vertices only (``vert_mask`` all True), P real parts, ground = index P."""
    bucket = bucket_for(interfaces.n_parts, len(interfaces.vert_iface))
    b, s = stack_padded([boxes], [interfaces], bucket)
    system = jax.tree.map(lambda x: np.asarray(x[0]), _force_systems(b, s, config.contact))
    p = interfaces.n_parts
    keep = system.vert_mask
    ground = lambda idx: np.where(idx == bucket.n_parts, p, idx)  # noqa: E731
    active = system.part_active[:p]
    # inactive (hovering) parts keep their rows but weigh nothing: they get no equations to meet
    return ForceSystem(vertices=system.vertices[keep], normals=system.normals[keep],
                       tangents=system.tangents[keep], part_a=ground(system.part_a[keep]),
                       part_b=ground(system.part_b[keep]), centroids=system.centroids[:p],
                       weights=np.where(active, system.weights[:p], 0.0),
                       vert_mask=np.ones(int(keep.sum()), dtype=bool), part_active=active)
