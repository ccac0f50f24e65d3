"""Contact interfaces between leaf boxes and with the ground, on the host (numpy + manifold3d).

The rule, deterministic and independent of part order:

1. Which parts touch (generous, for the Hover Penalty's *grounded*): two parts whose gap is below
   ``contact_tol``, and a part and the ground when its lowest point is less than ``ground_tol``
   above the shape's lowest point. The ground is a box whose top is the shape's lowest point.
2. Candidate pairs: an axis-aligned broad phase, then the 15-axis separating-axis test (SAT).
3. Normal: among the six face axes of the two boxes (the ground's +y for ground contacts), the one
   with the smallest push-out depth ``min(hi_a - lo_b, hi_b - lo_a)``: the least translation
   that separates them, which stays right when parts interpenetrate deeply. Ties are broken by
   the boxes' parameters, never by their order.
4. Where they touch (tight, for the forces): the two boxes are moved towards each other along the
   normal by half their gap along it each (not at all when they overlap along it), so that they
   just meet, and grown by ``rel_tol / 2`` of the pair's size a side (the smaller of the two
   boxes' diagonals: smooth in the box sizes). The interface is the cross-section of the
   intersection volume of these boxes by the plane normal to the axis through the middle of the
   boxes' overlap interval along it: manifold3d's Boolean intersection of the two boxes'
   cross-sections (the same polygon, found in 2D). Parallel faces a small gap apart keep their
   whole overlap; a box tilted by θ on an edge gets a strip
   ``rel_tol · size · (sin θ + cos θ) / (2 sin θ cos θ)`` wide; interpenetrating parts keep the
   section of their intersection. A pair this leaves without a polygon (one too small for
   ``min_area``, say) is clipped again as before this rule: both boxes grown by
   ``contact_tol / 2`` a side (a ground pair still moved onto the ground). Each polygon's
   vertices (at most 8 for two boxes) are kept with the two face planes each lies on and the
   pair's rule, so JAX can recompute every vertex from the box parameters
   (``jaxstruct.physics.system``) and gradients reach centres, sizes and axes.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import manifold3d
import numpy as np

from jaxstruct.geometry.boxes import (BoxFrames, box_frames, corners, face_planes, projection_intervals, separating_gap,
                                      within_tolerance)


class ContactConfig(NamedTuple):
    """Tolerances, in the shape's length unit (PartNet shapes are about unit size)."""

    contact_tol: float = 0.01  # parts closer than this touch
    ground_tol: float = 0.02  # parts whose lowest point is this close to the lowest point rest on the ground
    ground_extent: float = 100.0  # half size of the ground box
    min_area: float = 1e-10  # interfaces of smaller area are dropped
    plane_tol: float = 1e-7  # a vertex lies on a face plane within this distance
    rel_tol: float = 1e-2  # contact polygons: touching boxes grown by this fraction of their size


class Interfaces(NamedTuple):
    """The contact interfaces of one shape with P leaf parts; the ground is part index P.

    Per interface (I of them): ``part_a``, ``part_b`` (I,) int, the normal points from a into b;
    ``owner`` (I,) int, the box whose face axis ``axis`` (I,) int gives the normal;
    ``other`` (I,) the other box; ``sign`` (I,) float, ±1, normal = sign * owner axis.
    The rule the polygon was clipped with (module docstring, point 4), per interface: both boxes
    grown by ``grow_per_size`` (I,) float times the pair's size plus ``grow_fixed`` (I,) float a
    side, after being moved together along the normal by their gap there when ``closes_gap`` (I,)
    bool.
    Per vertex (V of them): ``vert_iface`` (V,) int; ``vert_planes`` (V, 2, 2) int, two
    (box, face) pairs whose planes, with the section plane, define the vertex;
    ``vertices`` (V, 3) float, the positions computed here.
    ``grounded`` (P,) bool: the part is connected to the ground through interfaces.
    """

    part_a: np.ndarray
    part_b: np.ndarray
    owner: np.ndarray
    other: np.ndarray
    axis: np.ndarray
    sign: np.ndarray
    grow_per_size: np.ndarray
    grow_fixed: np.ndarray
    closes_gap: np.ndarray
    vert_iface: np.ndarray
    vert_planes: np.ndarray
    vertices: np.ndarray
    grounded: np.ndarray

    @property
    def n_parts(self) -> int:
        return len(self.grounded)

    @property
    def n_interfaces(self) -> int:
        return len(self.part_a)

    def polygons(self) -> list[np.ndarray]:
        """Each interface's vertices in order around it: list of (k, 3) arrays."""
        return [self.vertices[self.vert_iface == i] for i in range(self.n_interfaces)]


def with_ground(frames: BoxFrames, config: ContactConfig) -> BoxFrames:
    """The frames of one shape with its ground box appended as index P: axis-aligned, centred
    under the parts' mean, its top at their lowest point."""
    lowest = corners(frames)[..., 1].min(axis=1)
    return _with_grounds(frames, lowest, _BatchLayout.of([len(frames.centers)]), config)


class HoverBridges(NamedTuple):
    """Where each hovering cluster of one shape is closest to standing (C clusters).

    A cluster is a set of parts connected by contacts (rule 1 of the module docstring) but not
    to the ground. part (C,) int: its part closest to the support; support (C,) int: the
    grounded part or the ground (index P) it is closest to; gap (C,) float: their SAT gap.
    """

    part: np.ndarray
    support: np.ndarray
    gap: np.ndarray


def hovering_gap(boxes: np.ndarray, grounded: np.ndarray, config: ContactConfig = ContactConfig()) -> float | None:
    """How far a shape's hovering parts are from standing: the smallest SAT gap between a part
    that is not ``grounded`` (P,) and a grounded part or the ground, for boxes (P, 12); None
    where every part is grounded. (A gap at or below ``contact_tol`` would have been a contact:
    hovering shapes have gaps above it, or a part on no face-to-face contact at all.)"""
    grounded = np.asarray(grounded, bool)
    if grounded.all():
        return None
    frames = with_ground(box_frames(np.asarray(boxes, np.float64)), config)
    support = np.concatenate([np.flatnonzero(grounded), [len(grounded)]])  # the ground is index P
    pairs = _hovering_support_pairs(np.flatnonzero(~grounded), support)
    return float(separating_gap(frames, pairs[:, 0], pairs[:, 1]).min())


def _hovering_support_pairs(hovering: np.ndarray, support: np.ndarray) -> np.ndarray:
    """Every (hovering part, support) pair: (len(hovering) · len(support), 2), hovering-major."""
    return np.stack([np.repeat(hovering, len(support)), np.tile(support, len(hovering))], axis=1)


def _contact_components(shapes: list[np.ndarray], config: ContactConfig):
    """``(frames, layout, labels)`` of many shapes (leaf boxes (P_i, 12) each): all shapes' frames
    with their grounds (the global layout), and per shape the connected-component label of each
    of its parts and its ground (index P_i) under the candidate pairs of ``compute_interfaces_batch``
    (rule 1: SAT gap within ``contact_tol``, resting within ``ground_tol`` of the lowest point)."""
    layout = _BatchLayout.of([len(b) for b in shapes])
    parts = np.concatenate(shapes) if shapes else np.zeros((0, 12))
    part_frames = box_frames(parts)
    lowest = corners(part_frames)[..., 1].min(axis=1)
    frames = _with_grounds(part_frames, lowest, layout, config)
    pairs = _candidate_pairs(part_frames, lowest, layout, config)
    shape_of = np.searchsorted(layout.base, pairs[:, 0], side="right") - 1
    labels = [_components(pairs[shape_of == s] - base, int(n) + 1) for s, (n, base) in
              enumerate(zip(layout.sizes, layout.base))]
    return frames, layout, labels


def hovering_batch(boxes_list: list[np.ndarray], config: ContactConfig = ContactConfig()) -> np.ndarray:
    """Whether each of many shapes (leaf boxes (P_i, 12) each) has a hovering part, (S,) bool: the
    shapes ``hovering_bridges_batch`` finds a cluster in, without its gap search."""
    shapes = [np.asarray(b, dtype=np.float64).reshape(-1, 12) for b in boxes_list]
    return np.array([bool(np.any(labels[:-1] != labels[-1])) for labels in _contact_components(shapes, config)[2]],
                    bool)


def hovering_bridges_batch(boxes_list: list[np.ndarray], config: ContactConfig = ContactConfig()) -> list[HoverBridges]:
    """``HoverBridges`` of many shapes (leaf boxes (P_i, 12) each), vectorised over all of them.

    Contacts are the candidate pairs of ``compute_interfaces_batch`` (rule 1: SAT gap within
    ``contact_tol``, resting within ``ground_tol`` of the lowest point): its ``grounded`` but for
    a pair whose interface is smaller than ``min_area``.
    """
    shapes = [np.asarray(b, dtype=np.float64).reshape(-1, 12) for b in boxes_list]
    frames, layout, labels_of = _contact_components(shapes, config)
    queries, clusters = [], []  # per shape: its (hovering part, support) pairs, local; each pair's cluster
    for labels, n in zip(labels_of, layout.sizes):
        hovering = np.flatnonzero(labels[:n] != labels[n])  # the ground is index n
        support = np.concatenate([np.flatnonzero(labels[:n] == labels[n]), [n]])
        queries.append(_hovering_support_pairs(hovering, support))
        clusters.append(np.repeat(labels[hovering], len(support)))
    query = np.concatenate([q + base for q, base in zip(queries, layout.base)]) if queries else np.zeros((0, 2), np.int64)
    gaps = np.split(separating_gap(frames, query[:, 0], query[:, 1]) if len(query) else np.zeros(0),
                    np.cumsum([len(q) for q in queries])[:-1])
    out = []
    for q, cluster, g in zip(queries, clusters, gaps):
        rows = np.array([np.flatnonzero(cluster == c)[np.argmin(g[cluster == c])] for c in np.unique(cluster)], np.int64)
        out.append(HoverBridges(q[rows, 0], q[rows, 1], g[rows]))
    return out


def compute_interfaces(boxes: np.ndarray, config: ContactConfig = ContactConfig()) -> Interfaces:
    """Interfaces of leaf boxes (P, 12); see the module docstring for the rule."""
    return compute_interfaces_batch([boxes], config)[0]


def compute_interfaces_batch(boxes_list: list[np.ndarray], config: ContactConfig = ContactConfig()) -> list[Interfaces]:
    """``compute_interfaces`` of many shapes (each leaf boxes (P_i, 12)) at once.

    Everything but the polygon clipping is vectorised over the candidate pairs of all shapes
    together; the clipping is manifold3d's, pair by pair (the cross-section of each moved and
    grown box by the pair's section plane, then their Boolean intersection: the section of the
    two boxes' intersection volume).
    """
    shapes = [np.asarray(b, dtype=np.float64).reshape(-1, 12) for b in boxes_list]
    layout = _BatchLayout.of([len(b) for b in shapes])
    parts = np.concatenate(shapes) if shapes else np.zeros((0, 12))
    part_frames = box_frames(parts)
    lowest = corners(part_frames)[..., 1].min(axis=1)  # (N,) each part's lowest point
    frames = _with_grounds(part_frames, lowest, layout, config)
    ranks = _key_ranks(parts, layout)
    is_ground = np.zeros(layout.n_boxes, bool)
    is_ground[layout.ground] = True
    pairs = _candidate_pairs(part_frames, lowest, layout, config)
    shape_of = np.searchsorted(layout.base, pairs[:, 1], side="right") - 1
    base = layout.base
    sizes = layout.sizes
    found: list[list] = [[] for _ in shapes]
    for m, owner, other, axis, sign, rule, planes, positions in _pair_interfaces(frames, ranks, is_ground, pairs,
                                                                                config):
        g = base[shape_of[m]]
        local_planes = planes.copy()
        local_planes[..., 0] -= g
        found[shape_of[m]].append((int(pairs[m, 0] - g), int(pairs[m, 1] - g), int(owner - g), int(other - g),
                                   int(axis), float(sign), *rule, local_planes, positions))
    return [_assemble(rows, int(n)) for rows, n in zip(found, sizes)]


class _BatchLayout(NamedTuple):
    """Where each shape's boxes sit among all shapes' boxes: shape s has its P_s parts at global
    indices base[s] .. base[s] + P_s - 1 and its ground at base[s] + P_s (the local layout,
    ground = P, shifted)."""

    sizes: np.ndarray  # (S,) parts per shape
    base: np.ndarray  # (S,) global index of each shape's first box
    starts: np.ndarray  # (S,) index of each shape's first part among the parts alone
    shape_id: np.ndarray  # (N,) the shape of each part
    part_index: np.ndarray  # (N,) global index of each part

    @classmethod
    def of(cls, sizes) -> "_BatchLayout":
        sizes = np.asarray(sizes, np.int64).reshape(-1)
        base = (np.cumsum(sizes + 1) - (sizes + 1)).astype(np.int64)  # empty for no shape
        starts = (np.cumsum(sizes) - sizes).astype(np.int64)
        shape_id = np.repeat(np.arange(len(sizes)), sizes)
        part_index = base[shape_id] + np.arange(int(sizes.sum())) - starts[shape_id]
        return cls(sizes, base, starts, shape_id, part_index)

    @property
    def ground(self) -> np.ndarray:
        return self.base + self.sizes

    @property
    def n_boxes(self) -> int:
        return int(self.sizes.sum()) + len(self.sizes)


def _per_shape(reduce, values: np.ndarray, layout: _BatchLayout, empty: float) -> np.ndarray:
    """``reduce.reduceat`` of per-part values over each shape's parts (``empty`` for no part)."""
    out = np.full((len(layout.sizes),) + values.shape[1:], empty, dtype=float)
    some = layout.sizes > 0
    if some.any():
        out[some] = reduce.reduceat(values, layout.starts[some], axis=0)
    return out


def _with_grounds(parts: BoxFrames, lowest: np.ndarray, layout: _BatchLayout, config: ContactConfig) -> BoxFrames:
    """All shapes' frames in the global layout, each shape's ground box after its parts: under
    the shape's mean centre, its top at the shape's lowest point."""
    g = config.ground_extent
    mean = _per_shape(np.add, parts.centers, layout, 0.0) / np.maximum(layout.sizes, 1)[:, None]
    top = _per_shape(np.minimum, lowest, layout, 0.0)
    centers = np.empty((layout.n_boxes, 3))
    half_sizes = np.full((layout.n_boxes, 3), g)
    axes = np.tile(np.eye(3), (layout.n_boxes, 1, 1))
    centers[layout.part_index], half_sizes[layout.part_index], axes[layout.part_index] = parts
    centers[layout.ground] = np.stack([mean[:, 0], top - g, mean[:, 2]], axis=1)
    return BoxFrames(centers, half_sizes, axes)


def _key_ranks(parts: np.ndarray, layout: _BatchLayout) -> np.ndarray:
    """Global index of each box in its shape's order by box parameters (rounded to 1e-9, then
    the part index), the ground last: the order-independent tie-breaker, (all boxes,) int."""
    keys = np.round(parts, 9)
    n = len(parts)
    order = np.lexsort((np.arange(n),) + tuple(keys[:, k] for k in range(11, -1, -1)) + (layout.shape_id,))
    ranks = np.empty(layout.n_boxes, np.int64)
    ranks[layout.part_index[order]] = layout.base[layout.shape_id[order]] + np.arange(n) - layout.starts[layout.shape_id[order]]
    ranks[layout.ground] = layout.ground
    return ranks


def _candidate_pairs(parts: BoxFrames, lowest: np.ndarray, layout: _BatchLayout, config: ContactConfig) -> np.ndarray:
    """Candidate pairs of all shapes in global indices, (M, 2), shape by shape: the part pairs
    of each shape whose bounds come within contact_tol and that pass the separating-axis test
    (both over all shapes at once), then its parts that rest on its ground."""
    within = [_upper_pairs(int(n)) + start for n, start in zip(layout.sizes, layout.starts)]
    i, j = np.concatenate(within).T if within else (np.zeros(0, np.int64), np.zeros(0, np.int64))
    touching = within_tolerance(parts, i, j, config.contact_tol)
    part_pairs = np.stack([layout.part_index[i[touching]], layout.part_index[j[touching]]], axis=1)
    shape_lowest = _per_shape(np.minimum, lowest, layout, 0.0)
    resting = np.flatnonzero(lowest < shape_lowest[layout.shape_id] + config.ground_tol)
    ground_pairs = np.stack([layout.ground[layout.shape_id[resting]], layout.part_index[resting]], axis=1)
    found = np.concatenate([part_pairs, ground_pairs]).astype(np.int64)
    return found[np.lexsort((found[:, 1], found[:, 0]))]


@functools.lru_cache(maxsize=128)
def _upper_pairs(n: int) -> np.ndarray:
    return np.stack(np.triu_indices(n, k=1), axis=1).astype(np.int64)


class _PairGeometry(NamedTuple):
    """The section plane of each candidate pair (M of them) and how the two boxes sit across it.

    owner, other, axis (M,) int and sign (M,) float as in ``Interfaces``; u, e1, e2 (M, 3): the
    owner's face axis (the plane's normal) and its two other axes; height (M,): the plane
    ``u·x = height`` through the middle of the boxes' overlap along u; gap (M,): how far apart
    their intervals along u are (negative where they overlap); toward (M,): +1 where the other
    box lies on the +u side of the owner, else -1; size (M,): the smaller of the two boxes'
    diagonals.
    """

    owner: np.ndarray
    other: np.ndarray
    axis: np.ndarray
    sign: np.ndarray
    u: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    height: np.ndarray
    gap: np.ndarray
    toward: np.ndarray
    size: np.ndarray

    def rows(self, rows: np.ndarray) -> "_PairGeometry":
        return _PairGeometry(*(x[rows] for x in self))


class _ClipRule(NamedTuple):
    """Where each pair's boxes are put before clipping (module docstring, point 4), (M,) each:
    grown by ``grow_per_size`` times the pair's size plus ``grow_fixed`` a side, after moving
    towards each other by half their gap along u each where ``closes_gap``."""

    grow_per_size: np.ndarray
    grow_fixed: np.ndarray
    closes_gap: np.ndarray

    def rows(self, rows: np.ndarray) -> "_ClipRule":
        return _ClipRule(*(x[rows] for x in self))

    def grow(self, geometry: _PairGeometry) -> np.ndarray:
        """Growth a side of both boxes, (M,)."""
        return self.grow_per_size * geometry.size + self.grow_fixed

    def owner_shift(self, geometry: _PairGeometry) -> np.ndarray:
        """How far the owner moves along u, (M,); the other box moves as far the other way."""
        return np.where(self.closes_gap, geometry.toward * np.maximum(geometry.gap, 0.0) / 2, 0.0)


def _pair_geometry(frames: BoxFrames, ranks: np.ndarray, pairs: np.ndarray, is_ground: np.ndarray) -> _PairGeometry:
    """The section plane and gap of each candidate pair (M, 2) of global box indices."""
    owner, axis, sign = _normal_axes(frames, ranks, pairs, is_ground)
    other = np.where(owner == pairs[:, 0], pairs[:, 1], pairs[:, 0])
    u = frames.axes[owner, :, axis]  # (M, 3)
    lo_o, hi_o = projection_intervals(_subset(frames, owner), u)
    lo_x, hi_x = projection_intervals(_subset(frames, other), u)
    up, down = lo_x - hi_o, lo_o - hi_x  # the gap if the other is above / below the owner along u
    diagonal = 2 * np.linalg.norm(frames.half_sizes, axis=1)
    return _PairGeometry(owner, other, axis, sign, u, frames.axes[owner, :, (axis + 1) % 3],
                         frames.axes[owner, :, (axis + 2) % 3],
                         (np.maximum(lo_o, lo_x) + np.minimum(hi_o, hi_x)) / 2, np.maximum(up, down),
                         np.where(up >= down, 1.0, -1.0), np.minimum(diagonal[owner], diagonal[other]))


def _pair_interfaces(frames, ranks, is_ground, pairs, config):
    """For each candidate pair (global box indices) that touches, in pair order: ``(pair row,
    owner, other, axis, sign, rule (grow_per_size, grow_fixed, closes_gap), planes (k, 2, 2),
    vertex positions (k, 3))``. Every pair is clipped with the tight rule; the few it leaves
    without a polygon are clipped again with the generous one."""
    if len(pairs) == 0:
        return []
    n = len(pairs)
    geometry = _pair_geometry(frames, ranks, pairs, is_ground)
    planes = face_planes(frames)
    tight = _ClipRule(np.full(n, config.rel_tol / 2), np.zeros(n), np.ones(n, bool))
    found = _clipped(frames, planes, ranks, is_ground, pairs, geometry, tight, np.arange(n), config)
    missing = np.setdiff1d(np.arange(n), np.array([f[0] for f in found], np.int64))
    generous = _ClipRule(np.zeros(n), np.full(n, config.contact_tol / 2), is_ground[pairs].any(axis=1))
    found += _clipped(frames, planes, ranks, is_ground, pairs, geometry, generous, missing, config)
    return sorted(found, key=lambda row: row[0])


def _clipped(frames, planes, ranks, is_ground, pairs, geometry, rule, rows, config):
    """``_pair_interfaces``'s rows for the candidate pairs ``rows`` (R,) clipped with ``rule``:
    those left with a polygon of at least 3 corners. ``planes``: the raw face planes of all
    boxes, normals (N, 6, 3) and offsets (N, 6)."""
    if len(rows) == 0:
        return []
    normals, offsets = planes
    g, r, pair = geometry.rows(rows), rule.rows(rows), pairs[rows]
    grow, shift = r.grow(g), r.owner_shift(g)
    sections = _sections(frames, pair, g, grow, np.where(pair[:, 0] == g.owner, shift, -shift), config)
    if not sections:
        return []
    kept = np.array([m for m, _ in sections])
    corner_planes = _defining_planes([p for _, p in sections], kept, normals, offsets, ranks, pair, g, grow, shift,
                                     is_ground, config)
    touching = [(m, p) for m, p in zip(kept, corner_planes) if p is not None]
    if not touching:
        return []
    kept, corner_planes = zip(*touching)
    kept = np.array(kept)
    counts = [len(p) for p in corner_planes]
    flat = np.concatenate(corner_planes)  # (V, 2, 2)

    def per_vertex(x):
        return np.repeat(x[kept], counts, axis=0)

    plane_n, plane_d = _moved_planes(normals, offsets, flat[..., 0], flat[..., 1], per_vertex(g.owner),
                                     per_vertex(shift), per_vertex(grow), per_vertex(g.u))
    positions = vertices_from_planes(per_vertex(g.u), per_vertex(g.height), plane_n, plane_d)
    return [(int(rows[m]), g.owner[m], g.other[m], g.axis[m], g.sign[m],
             (float(r.grow_per_size[m]), float(r.grow_fixed[m]), bool(r.closes_gap[m])), p, x)
            for m, p, x in zip(kept, corner_planes, np.split(positions, np.cumsum(counts)[:-1]))]


def _moved_planes(normals, offsets, box, face, owner, owner_shift, grow, u):
    """Face planes ``(box, face)`` (n, k) each of pairs' boxes moved and grown by their rule:
    normals (n, k, 3) and offsets (n, k). owner, owner_shift, grow (n,), u (n, 3) per pair: the
    owner moves by ``owner_shift · u``, the other box by minus that. Host twin of the JAX's."""
    n = normals[box, face]
    shift = np.where(box == owner[:, None], owner_shift[:, None], -owner_shift[:, None])
    return n, offsets[box, face] + grow[:, None] + shift * np.einsum("nki,ni->nk", n, u)


def _subset(frames: BoxFrames, box: np.ndarray) -> BoxFrames:
    return BoxFrames(frames.centers[box], frames.half_sizes[box], frames.axes[box])


def _normal_axes(frames: BoxFrames, ranks: np.ndarray, pairs: np.ndarray, is_ground: np.ndarray):
    """``(owner, axis, sign)`` (M,) each: per pair the face axis of least push-out depth, ties
    broken by depth rounded to 1e-12, then the boxes' rank, then the axis; sign orients the
    normal from part_a into part_b (the way of the smaller push-out). A ground contact takes
    the ground's +y."""
    a, b = pairs[:, 0], pairs[:, 1]
    directions = np.concatenate([frames.axes[a].transpose(0, 2, 1), frames.axes[b].transpose(0, 2, 1)], axis=1)  # (M, 6, 3)

    (lo_a, hi_a), (lo_b, hi_b) = (projection_intervals(_subset(frames, box), directions) for box in (a, b))
    push_plus, push_minus = hi_a - lo_b, hi_b - lo_a  # move b along +u / -u
    depth = np.round(np.minimum(push_plus, push_minus), 12)
    box_of = np.concatenate([np.repeat(a[:, None], 3, 1), np.repeat(b[:, None], 3, 1)], axis=1)  # (M, 6)
    axis_of = np.tile([0, 1, 2, 0, 1, 2], (len(pairs), 1))
    row = np.repeat(np.arange(len(pairs))[:, None], 6, 1)
    order = np.lexsort((axis_of.ravel(), ranks[box_of].ravel(), depth.ravel(), row.ravel())).reshape(-1, 6)
    best = order[:, 0] - 6 * np.arange(len(pairs))
    m = np.arange(len(pairs))
    owner, axis = box_of[m, best], axis_of[m, best]
    # equal push-outs both ways (b centred in a along u): orient by the centres, then +u
    plus, minus = np.round(push_plus[m, best], 12), np.round(push_minus[m, best], 12)
    toward_b = np.round(np.einsum("mi,mi->m", frames.centers[b] - frames.centers[a], directions[m, best]), 12)
    sign = np.where(plus < minus, 1.0, np.where(plus > minus, -1.0, np.where(toward_b < 0, -1.0, 1.0)))
    with_ground = is_ground[a] | is_ground[b]
    owner = np.where(is_ground[a], a, np.where(is_ground[b], b, owner))
    axis = np.where(with_ground, 1, axis)
    sign = np.where(with_ground, np.where(is_ground[a], 1.0, -1.0), sign)
    return owner, axis, sign


# the 12 edges of a box as pairs of corner indices (corners ordered as in boxes.corners)
_BOX_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])


def _box_sections_2d(frames: BoxFrames, box: np.ndarray, u, height, e1, e2, grow: np.ndarray):
    """Where the plane ``u·x = height`` cuts each box ``box`` (M,) grown by ``grow`` (M,) a side:
    the cut points of its edges in the plane's (e1, e2) coordinates, (M, 20, 2), and which of
    them are real, (M, 20) bool (12 edge crossings, then 8 corners lying on the plane)."""
    chosen = _subset(frames, box)
    grown = chosen._replace(half_sizes=chosen.half_sizes + grow[:, None])
    points = corners(grown)  # (M, 8, 3)
    side = np.einsum("mki,mi->mk", points, u) - height[:, None]  # (M, 8)
    si, sj = side[:, _BOX_EDGES[:, 0]], side[:, _BOX_EDGES[:, 1]]
    crossing = si * sj < 0
    t = np.where(crossing, si / np.where(crossing, si - sj, 1.0), 0.0)
    pi, pj = points[:, _BOX_EDGES[:, 0]], points[:, _BOX_EDGES[:, 1]]
    cuts = np.concatenate([pi + t[..., None] * (pj - pi), points], axis=1)  # (M, 20, 3)
    real = np.concatenate([crossing, side == 0], axis=1)
    flat = np.stack([np.einsum("mki,mi->mk", cuts, e1), np.einsum("mki,mi->mk", cuts, e2)], axis=-1)
    # the points that are not real repeat a real one: the convex hull stays the same
    first = flat[np.arange(len(box)), np.argmax(real, axis=1)]
    return np.where(real[..., None], flat, first[:, None, :]), real.sum(axis=1)


def _sections(frames, pairs, geometry: _PairGeometry, grow: np.ndarray, shift_a: np.ndarray, config: ContactConfig):
    """``(pair row, polygon (k, 2))`` for the pairs (M, 2) whose boxes, the first moved by
    ``shift_a`` (M,) along u and the second back as far, both grown by ``grow`` (M,) a side, meet
    in the section plane in a polygon of area above ``config.min_area``: the cross-section of
    their intersection, in the plane's (e1, e2) coordinates. A box moved along u cuts the plane
    where the unmoved box cuts the plane moved back, at the same (e1, e2)."""
    g = geometry
    cut_a, count_a = _box_sections_2d(frames, pairs[:, 0], g.u, g.height - shift_a, g.e1, g.e2, grow)
    cut_b, count_b = _box_sections_2d(frames, pairs[:, 1], g.u, g.height + shift_a, g.e1, g.e2, grow)
    hull = manifold3d.CrossSection.hull_points
    out = []
    for m in np.flatnonzero((count_a >= 3) & (count_b >= 3)):
        section = hull(cut_a[m]) ^ hull(cut_b[m])
        if section.area() > max(config.min_area, 0.0):
            polygons = section.to_polygons()  # one convex polygon: both sections are convex
            out.append((int(m), polygons[0] if len(polygons) == 1 else max(polygons, key=_polygon_area)))
    return out


def _polygon_area(points_2d: np.ndarray) -> float:
    x, y = points_2d[:, 0], points_2d[:, 1]
    return 0.5 * abs(float(x[:-1] @ y[1:] - y[:-1] @ x[1:] + x[-1] * y[0] - y[-1] * x[0]))


def _defining_planes(polygons, kept, normals, offsets, ranks, pairs, geometry, grow, owner_shift, is_ground, config):
    """For each kept pair's polygon (k, 2) in its section plane (``geometry``: per pair (M,),
    ``kept`` indexes it), two (box, face) planes per corner, (k, 2, 2) int, ordered around the
    polygon (None for a pair left with fewer than 3 corners): planes of the boxes moved by
    ``owner_shift`` and grown by ``grow`` (M,) as in ``_moved_planes``. Corners on fewer than two
    candidate faces (collinear points of the slice) are dropped. Of the planes a corner lies on,
    the pair that fixes it best with the section plane (largest |det [u; n_i; n_j]|; the first in
    (rank of box, face) order within 1e-12) is kept. Vectorised over pairs and corners."""
    n_kept, n_corners = len(kept), max(len(p) for p in polygons)
    flat = np.zeros((n_kept, n_corners, 2))
    corner_real = np.zeros((n_kept, n_corners), bool)
    for row, p in enumerate(polygons):
        flat[row, :len(p)] = p
        corner_real[row, :len(p)] = True
    u, e1, e2, height, owner, axis = (x[kept] for x in
                                      (geometry.u, geometry.e1, geometry.e2, geometry.height, geometry.owner,
                                       geometry.axis))
    corner = flat[..., 0:1] * e1[:, None] + flat[..., 1:2] * e2[:, None] + (height[:, None] * u)[:, None]
    a, b = pairs[kept, 0], pairs[kept, 1]
    a_first = ranks[a] < ranks[b]
    first, second = np.where(a_first, a, b), np.where(a_first, b, a)
    box = np.concatenate([np.repeat(first[:, None], 6, 1), np.repeat(second[:, None], 6, 1)], axis=1)  # (n, 12)
    face = np.tile(np.r_[0:6, 0:6], (n_kept, 1))
    candidate = ~is_ground[box] & ~((box == owner[:, None]) & (face // 2 == axis[:, None]))
    plane_n, plane_d = _moved_planes(normals, offsets, box, face, owner, owner_shift[kept], grow[kept], u)
    distance = np.abs(np.einsum("nki,nci->nkc", corner, plane_n) - plane_d[:, None, :])
    on_plane = (distance < config.plane_tol * (1 + np.abs(plane_d[:, None, :]))) & candidate[:, None, :]
    conditioning = np.abs(np.einsum("ncdi,ni->ncd", np.cross(plane_n[:, :, None, :], plane_n[:, None, :, :]), u))
    conditioning = np.triu(conditioning, k=1)[:, None]  # (n, 1, 12, 12), i < j
    usable = on_plane[:, :, :, None] & on_plane[:, :, None, :] & (conditioning > 1e-6)
    score = np.where(usable, conditioning, -1.0).reshape(n_kept, n_corners, -1)
    best = score.max(axis=2)
    choice = np.argmax(score >= best[..., None] - 1e-12, axis=2)  # (n, K): i * 12 + j
    fixed = corner_real & (best > 0)
    # one row per distinct corner, in polygon order: drop a choice made at an earlier corner
    same = (choice[:, :, None] == choice[:, None, :]) & fixed[:, None, :] & np.tri(n_corners, k=-1, dtype=bool)
    fixed &= ~same.any(axis=2)
    row, k = np.nonzero(fixed)  # row-major: polygon order within each pair
    i, j = choice[row, k] // 12, choice[row, k] % 12
    planes = np.stack([np.stack([box[row, i], face[row, i]], 1), np.stack([box[row, j], face[row, j]], 1)],
                      axis=1).astype(np.int64)  # (total, 2, 2)
    counts = fixed.sum(axis=1)
    return [p if len(p) >= 3 else None for p in np.split(planes, np.cumsum(counts)[:-1])]


def vertices_from_planes(section_normal: np.ndarray, section_height: np.ndarray, plane_normals: np.ndarray,
                         plane_offsets: np.ndarray) -> np.ndarray:
    """Solve the three planes of each vertex: the section plane (normal (V, 3), height (V,)) and
    two face planes (normals (V, 2, 3), offsets (V, 2)) → (V, 3). Host twin of the JAX's."""
    m = np.concatenate([section_normal[:, None, :], plane_normals], axis=1)
    d = np.concatenate([section_height[:, None], plane_offsets], axis=1)
    return np.linalg.solve(m, d[..., None])[..., 0]


def _assemble(found, n_parts: int) -> Interfaces:
    grounded = _grounded([(f[0], f[1]) for f in found], n_parts)
    if not found:
        empty_i, empty_f = np.zeros(0, np.int64), np.zeros(0)
        return Interfaces(empty_i, empty_i, empty_i, empty_i, empty_i, empty_f, empty_f, empty_f,
                          np.zeros(0, bool), empty_i, np.zeros((0, 2, 2), np.int64), np.zeros((0, 3)), grounded)
    cols = list(zip(*found))
    planes = cols[9]
    vert_iface = np.concatenate([np.full(len(p), i) for i, p in enumerate(planes)])
    return Interfaces(np.array(cols[0]), np.array(cols[1]), np.array(cols[2]), np.array(cols[3]),
                      np.array(cols[4]), np.array(cols[5], float), np.array(cols[6], float),
                      np.array(cols[7], float), np.array(cols[8], bool), vert_iface,
                      np.concatenate(planes), np.concatenate(cols[10]), grounded)


def _components(contacts, n: int) -> np.ndarray:
    """Connected-component label of each of n nodes under the contact pairs (M, 2): (n,) int."""
    parent = list(range(n))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in contacts:
        parent[find(int(a))] = find(int(b))
    return np.array([find(i) for i in range(n)], dtype=np.int64)


def _grounded(contacts: list[tuple[int, int]], n_parts: int) -> np.ndarray:
    """Parts connected to the ground (index n_parts) through contacts: (P,) bool."""
    labels = _components(contacts, n_parts + 1)
    return labels[:n_parts] == labels[n_parts]


def vertex_normals(boxes: np.ndarray, interfaces: Interfaces, config: ContactConfig = ContactConfig()) -> np.ndarray:
    """Unit normal at every interface vertex, pointing from part_a into part_b: (V, 3)."""
    frames = with_ground(box_frames(boxes), config)
    it = interfaces.vert_iface
    axes = frames.axes[interfaces.owner[it], :, interfaces.axis[it]]
    return interfaces.sign[it, None] * axes
