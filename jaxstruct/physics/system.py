"""From box parameters to the force system, in JAX: everything here is differentiable in the boxes.

The host (``jaxstruct.geometry``) decides *which* planes define each interface vertex; this module
recomputes *where* they are from the boxes, so gradients reach centres, sizes and axes.
Arrays are per shape and padded; ``jax.vmap`` adds the batch axis.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.frames import box_rotations_jax
from jaxstruct.geometry.interfaces import ContactConfig, HoverBridges, Interfaces
from jaxstruct.physics.force_model import ForceSystem


class ContactStructure(NamedTuple):
    """Which planes make which interface vertex, padded to P parts and V vertices.

    Part index P is the ground. part_mask, grounded: (P,) bool. Per vertex: mask (V,) bool;
    part_a, part_b, owner, other, axis: (V,) int32; sign: (V,) float (normal = sign · owner's axis,
    pointing from part_a into part_b); planes: (V, 2, 2) int32 (box, face) pairs; its interface's
    clipping rule (``Interfaces``): grow_per_size, grow_fixed (V,) float, closes_gap (V,) bool.
    """

    part_mask: jnp.ndarray
    grounded: jnp.ndarray
    mask: jnp.ndarray
    part_a: jnp.ndarray
    part_b: jnp.ndarray
    owner: jnp.ndarray
    other: jnp.ndarray
    axis: jnp.ndarray
    sign: jnp.ndarray
    planes: jnp.ndarray
    grow_per_size: jnp.ndarray
    grow_fixed: jnp.ndarray
    closes_gap: jnp.ndarray


def pad_structures(found: Sequence[Interfaces | None], n_parts: int, n_verts: int) -> ContactStructure:
    """Host interfaces of R shapes → one padded numpy ContactStructure with a leading R axis
    (each shape's ground moved to index n_parts; None: the empty structure, no part and no
    vertex). Filled with one scatter a field over all shapes' vertices."""
    for f in found:
        if f is not None and (f.n_parts > n_parts or len(f.vert_iface) > n_verts):
            raise ValueError(f"shape with {f.n_parts} parts / {len(f.vert_iface)} vertices does not fit a "
                             f"({n_parts}, {n_verts}) bucket")
    r = len(found)
    real = [(i, f) for i, f in enumerate(found) if f is not None]
    parts = np.zeros(r, np.int64)
    counts = np.zeros(r, np.int64)
    for i, f in real:
        parts[i], counts[i] = f.n_parts, len(f.vert_iface)
    row = np.repeat(np.arange(r), counts)
    col = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    shape_parts = parts[row]

    def per_vertex(field, fill, dtype, index=False):
        values = [getattr(f, field)[f.vert_iface] for _, f in real]
        out = np.full((r, n_verts) + (values[0].shape[1:] if values else ()), fill, dtype)
        if values:
            x = np.concatenate(values)
            if index:  # the ground, index P of its shape, becomes n_parts
                x = np.where(x == shape_parts, n_parts, x)
            out[row, col] = x
        return out

    planes = np.zeros((r, n_verts, 2, 2), np.int32)
    if real:
        flat = np.concatenate([f.vert_planes for _, f in real])
        flat[..., 0] = np.where(flat[..., 0] == shape_parts[:, None], n_parts, flat[..., 0])
        planes[row, col] = flat
    grounded = np.zeros((r, n_parts), bool)
    for i, f in real:
        grounded[i, :f.n_parts] = f.grounded
    return ContactStructure(
        part_mask=np.arange(n_parts) < parts[:, None],
        grounded=grounded,
        mask=np.arange(n_verts) < counts[:, None],
        part_a=per_vertex("part_a", 0, np.int32, True),
        part_b=per_vertex("part_b", 0, np.int32, True),
        owner=per_vertex("owner", 0, np.int32, True),
        other=per_vertex("other", 0, np.int32, True),
        axis=per_vertex("axis", 0, np.int32),
        sign=per_vertex("sign", 1.0, np.float64),
        planes=planes,
        grow_per_size=per_vertex("grow_per_size", 0.0, np.float64),
        grow_fixed=per_vertex("grow_fixed", 0.0, np.float64),
        closes_gap=per_vertex("closes_gap", False, bool),
    )


def pad_structure(interfaces: Interfaces, n_parts: int, n_verts: int) -> ContactStructure:
    """Host interfaces of a shape → padded numpy ContactStructure (ground moved to index n_parts)."""
    return ContactStructure(*(field[0] for field in pad_structures([interfaces], n_parts, n_verts)))


def empty_structure(n_parts: int, n_verts: int) -> ContactStructure:
    """A padded structure with no part and no vertex (a shape left out of the physics): its
    MOI and Hover Penalty are 0 with finite gradients."""
    return ContactStructure(*(field[0] for field in pad_structures([None], n_parts, n_verts)))


def per_part(x: np.ndarray, n_parts: int, fill) -> np.ndarray:
    out = np.full((n_parts,) + np.shape(x)[1:], fill, dtype=np.asarray(x).dtype)
    out[: len(x)] = x
    return out


class BridgeSlots(NamedTuple):
    """``HoverBridges`` padded to P slots (a shape has at most P hovering clusters), ground =
    index P: part, support (P,) int32; mask (P,) bool, a real cluster."""

    part: jnp.ndarray
    support: jnp.ndarray
    mask: jnp.ndarray


def pad_bridges(bridges: HoverBridges, n_shape_parts: int, n_parts: int) -> BridgeSlots:
    """Host bridges of a shape with ``n_shape_parts`` parts → padded numpy ``BridgeSlots``."""
    c = len(bridges.part)
    support = np.where(bridges.support == n_shape_parts, n_parts, bridges.support)
    return BridgeSlots(per_part(bridges.part.astype(np.int32), n_parts, 0),
                       per_part(support.astype(np.int32), n_parts, n_parts), per_part(np.ones(c, bool), n_parts, False))


# the box that pads a shape's parts: at the origin, unit size, axis-aligned
UNIT_BOX = np.array([0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 1, 0], dtype=np.float64)


def pad_boxes(boxes: np.ndarray, n_parts: int) -> np.ndarray:
    """Leaf boxes (p, 12) padded with unit boxes to (n_parts, 12)."""
    out = np.tile(UNIT_BOX, (n_parts, 1))
    out[: len(boxes)] = boxes
    return out


def frames(boxes: jnp.ndarray):
    """``(centers (N, 3), half sizes (N, 3), axes (N, 3, 3))``, ``axes[:, :, k]`` is unit axis k."""
    return boxes[:, 0:3], boxes[:, 3:6] / 2, box_rotations_jax(boxes)


def lowest_point(centers, half_sizes, axes, part_mask) -> jnp.ndarray:
    """Lowest y over the real parts: the support of each box along −y."""
    bottoms = centers[:, 1] - jnp.sum(half_sizes * jnp.abs(axes[:, 1, :]), axis=1)
    return jnp.min(jnp.where(part_mask, bottoms, jnp.inf))


def with_ground(boxes: jnp.ndarray, part_mask: jnp.ndarray, config: ContactConfig):
    """Frames of the parts with the ground box appended at index P, its top at their lowest
    point (twin of the host's)."""
    centers, half, axes = frames(boxes)
    top = lowest_point(centers, half, axes, part_mask)
    g = config.ground_extent
    n_real = jnp.maximum(jnp.sum(part_mask), 1)
    mean = jnp.sum(jnp.where(part_mask[:, None], centers, 0.0), axis=0) / n_real
    ground_center = jnp.stack([mean[0], top - g, mean[2]])
    return (jnp.concatenate([centers, ground_center[None]]),
            jnp.concatenate([half, jnp.full((1, 3), g, half.dtype)]),
            jnp.concatenate([axes, jnp.eye(3, dtype=axes.dtype)[None]]))


def _face_plane(centers, half, axes, box, face):
    """Outward normal (..., 3) and offset (...) of face ``face = 2k + s`` of ``box``."""
    k, s = face // 2, face % 2
    side = 2.0 * s - 1.0
    normal = side[..., None] * jnp.take_along_axis(axes[box], k[..., None, None], axis=2)[..., 0]
    offset = jnp.sum(normal * centers[box], axis=-1) + jnp.take_along_axis(half[box], k[..., None], axis=-1)[..., 0]
    return normal, offset


def _diagonal(half):
    """Box diagonals (...) from half sizes (..., 3), with a finite gradient at size 0."""
    return 2 * jnp.sqrt(jnp.maximum(jnp.sum(half**2, axis=-1), 1e-300))


def _interval(centers, half, axes, box, direction):
    """Projection ``(lo, hi)`` of boxes (V,) on directions (V, 3)."""
    mid = jnp.sum(centers[box] * direction, axis=-1)
    radius = jnp.sum(half[box] * jnp.abs(jnp.einsum("vik,vi->vk", axes[box], direction)), axis=-1)
    return mid - radius, mid + radius


def _along_normal(centers, half, axes, s: ContactStructure):
    """Each vertex's interface axis u (V, 3) (the owner's face axis) and the projections
    ``(lo, hi)`` of its owner and of its other box on it."""
    u = jnp.take_along_axis(axes[s.owner], s.axis[:, None, None], axis=2)[..., 0]
    return u, _interval(centers, half, axes, s.owner, u), _interval(centers, half, axes, s.other, u)


def separating_gaps(boxes: jnp.ndarray, part_mask: jnp.ndarray, i: jnp.ndarray, j: jnp.ndarray,
                    config: ContactConfig = ContactConfig()) -> jnp.ndarray:
    """(K,) largest gap between boxes i and j (K,) int over the 15 SAT axes, negative where they
    overlap (twin of ``geometry.boxes.separating_gap``); index P is the ground, whose height is
    held as in ``vertex_gaps``. Differentiable almost everywhere (through the axis that separates most)."""
    centers, half, axes = with_ground(boxes, part_mask, config)
    centers = centers.at[-1].set(jax.lax.stop_gradient(centers[-1]))
    a_dirs, b_dirs = jnp.swapaxes(axes[i], 1, 2), jnp.swapaxes(axes[j], 1, 2)  # (K, 3, 3) rows are axes
    cross = jnp.cross(a_dirs[:, :, None, :], b_dirs[:, None, :, :]).reshape(-1, 9, 3)
    directions = jnp.concatenate([a_dirs, b_dirs, cross], axis=1)  # (K, 15, 3)
    norms = jnp.sqrt(jnp.maximum(jnp.sum(directions**2, axis=-1, keepdims=True), 1e-30))
    valid = norms[..., 0] > 1e-9  # parallel edges give no cross axis
    directions = directions / jnp.where(valid[..., None], norms, 1.0)
    dist = jnp.abs(jnp.einsum("kai,ki->ka", directions, centers[j] - centers[i]))
    r_i = jnp.sum(half[i][:, None, :] * jnp.abs(jnp.einsum("kai,kil->kal", directions, axes[i])), axis=-1)
    r_j = jnp.sum(half[j][:, None, :] * jnp.abs(jnp.einsum("kai,kil->kal", directions, axes[j])), axis=-1)
    return jnp.max(jnp.where(valid, dist - r_i - r_j, -jnp.inf), axis=1)


def vertex_gaps(boxes: jnp.ndarray, structure: ContactStructure, config: ContactConfig = ContactConfig()) -> jnp.ndarray:
    """(V,) the gap between each vertex's two boxes along its interface normal: 0 where they
    touch or overlap, 0 at padding. The ground's height is held (no gradient reaches it), so a
    gap to the ground closes by moving the part, not the ground. ``config`` places the ground."""
    centers, half, axes = with_ground(boxes, structure.part_mask, config)
    centers = centers.at[-1].set(jax.lax.stop_gradient(centers[-1]))
    _, (lo_o, hi_o), (lo_x, hi_x) = _along_normal(centers, half, axes, structure)
    return jnp.where(structure.mask, jnp.maximum(jnp.maximum(lo_x - hi_o, lo_o - hi_x), 0.0), 0.0)


def force_system(boxes: jnp.ndarray, structure: ContactStructure,
                 config: ContactConfig = ContactConfig()) -> ForceSystem:
    """The force system of one shape: boxes (P, 12) and its structure → ForceSystem."""
    centers, half, axes = with_ground(boxes, structure.part_mask, config)
    s = structure
    u, (lo_o, hi_o), (lo_x, hi_x) = _along_normal(centers, half, axes, s)
    height = (jnp.maximum(lo_o, lo_x) + jnp.minimum(hi_o, hi_x)) / 2
    # the host's clipping rule: the boxes closed onto each other along u, then grown
    up, down = lo_x - hi_o, lo_o - hi_x
    closing = jnp.where(s.closes_gap, jnp.maximum(jnp.maximum(up, down), 0.0) / 2, 0.0)
    owner_shift = jnp.where(up >= down, closing, -closing)
    size = jnp.minimum(_diagonal(half[s.owner]), _diagonal(half[s.other]))
    grow = s.grow_per_size * size + s.grow_fixed

    def moved_plane(box, face):
        normal, offset = _face_plane(centers, half, axes, box, face)
        shift = jnp.where(box == s.owner, owner_shift, -owner_shift)
        return normal, offset + grow + shift * jnp.sum(normal * u, axis=-1)

    n1, d1 = moved_plane(s.planes[:, 0, 0], s.planes[:, 0, 1])
    n2, d2 = moved_plane(s.planes[:, 1, 0], s.planes[:, 1, 1])
    matrix = jnp.stack([u, n1, n2], axis=1)
    # Padding vertices get the identity so the batched solve stays finite (no NaN through 0 * x).
    matrix = jnp.where(s.mask[:, None, None], matrix, jnp.eye(3, dtype=matrix.dtype))
    rhs = jnp.where(s.mask[:, None], jnp.stack([height, d1, d2], axis=1), 0.0)
    vertices = jnp.linalg.solve(matrix, rhs[..., None])[..., 0]

    t1 = jnp.take_along_axis(axes[s.owner], ((s.axis + 1) % 3)[:, None, None], axis=2)[..., 0]
    t2 = jnp.take_along_axis(axes[s.owner], ((s.axis + 2) % 3)[:, None, None], axis=2)[..., 0]
    part_active = s.part_mask & s.grounded
    active_ext = jnp.concatenate([part_active, jnp.ones((1,), bool)])
    vert_mask = s.mask & active_ext[s.part_a] & active_ext[s.part_b]
    weights = jnp.where(s.part_mask, jnp.prod(boxes[:, 3:6], axis=1), 0.0)
    return ForceSystem(vertices=vertices, normals=s.sign[:, None] * u, tangents=jnp.stack([t1, t2], axis=1),
                       centroids=centers[:-1], weights=weights, part_a=s.part_a, part_b=s.part_b,
                       vert_mask=vert_mask, part_active=part_active)
