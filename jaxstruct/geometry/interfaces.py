"""Contact interfaces between leaf boxes and with the ground, on the host (numpy + manifold3d).

The rule, deterministic and independent of part order:

1. The ground is a box whose top lies ``ground_tol - contact_tol`` above the lowest point of the
   shape. Every box is grown by ``contact_tol / 2`` on each side, so two parts whose gap is below
   ``contact_tol`` touch, and a part touches the ground when its lowest point is less than
   ``ground_tol`` above the shape's lowest point.
2. Candidate pairs: an axis-aligned broad phase, then the 15-axis separating-axis test (SAT).
3. Normal: among the six face axes of the two boxes (the ground's +y for ground contacts), the one
   with the smallest push-out depth ``min(hi_a - lo_b, hi_b - lo_a)``: the least translation
   that separates them, which stays right when parts interpenetrate deeply. Ties are broken by
   the boxes' parameters, never by their order.
4. The interface is the cross-section of the intersection volume of the grown boxes by the
   plane normal to that axis through the middle of the overlap interval along it: manifold3d's
   Boolean intersection of the two boxes' cross-sections (the same polygon, found in 2D). Its vertices (at most 8 for two boxes) are kept with the two face planes each lies on, so
   JAX can recompute every vertex from the box parameters (``jaxstruct.physics.system``) and
   gradients reach centres, sizes and axes.
"""

from __future__ import annotations

from typing import NamedTuple

import manifold3d
import numpy as np

from jaxstruct.geometry.boxes import (BoxFrames, box_frames, candidate_pairs, corners, face_planes,
                                      projection_intervals)


class ContactConfig(NamedTuple):
    """Tolerances, in the shape's length unit (PartNet shapes are about unit size)."""

    contact_tol: float = 0.01  # parts closer than this touch
    ground_tol: float = 0.02  # parts whose lowest point is this close to the lowest point rest on the ground
    ground_extent: float = 100.0  # half size of the ground box
    min_area: float = 1e-10  # interfaces of smaller area are dropped
    plane_tol: float = 1e-7  # a vertex lies on a face plane within this distance


class Interfaces(NamedTuple):
    """The contact interfaces of one shape with P leaf parts; the ground is part index P.

    Per interface (I of them): ``part_a``, ``part_b`` (I,) int, the normal points from a into b;
    ``owner`` (I,) int, the box whose face axis ``axis`` (I,) int gives the normal;
    ``other`` (I,) the other box; ``sign`` (I,) float, ±1, normal = sign * owner axis.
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


def ground_top(frames: BoxFrames, config: ContactConfig) -> float:
    """Height of the ground box's top (before growing by contact_tol / 2)."""
    return float(corners(frames)[..., 1].min()) + config.ground_tol - config.contact_tol


def with_ground(frames: BoxFrames, config: ContactConfig) -> BoxFrames:
    """The frames with the ground box appended as index P (axis-aligned, top at ``ground_top``)."""
    g = config.ground_extent
    center = np.array([[frames.centers[:, 0].mean(), ground_top(frames, config) - g,
                        frames.centers[:, 2].mean()]])
    return BoxFrames(np.concatenate([frames.centers, center]),
                     np.concatenate([frames.half_sizes, np.full((1, 3), g)]),
                     np.concatenate([frames.axes, np.eye(3)[None]]))


def compute_interfaces(boxes: np.ndarray, config: ContactConfig = ContactConfig()) -> Interfaces:
    """Interfaces of leaf boxes (P, 12); see the module docstring for the rule.

    Everything but the polygon clipping is vectorised over all candidate pairs at once; the
    clipping is manifold3d's (the cross-section of each grown box by the pair's section plane,
    then their Boolean intersection: the section of the two boxes' intersection volume).
    """
    frames = box_frames(boxes)
    n_parts = len(frames.centers)
    all_frames = with_ground(frames, config)
    ranks = _key_ranks(boxes)
    normals, offsets = face_planes(all_frames, config.contact_tol / 2)

    lowest = corners(frames)[..., 1].min(axis=1)
    on_ground = np.flatnonzero(lowest < lowest.min() + config.ground_tol)
    pairs = np.concatenate([candidate_pairs(frames, config.contact_tol).reshape(-1, 2),
                            np.stack([np.full(len(on_ground), n_parts), on_ground], axis=1)]).astype(np.int64)
    if len(pairs) == 0:
        return _assemble([], n_parts)
    owner, axis, sign = _normal_axes(all_frames, ranks, pairs, n_parts)
    u = all_frames.axes[owner, :, axis]  # (M, 3)
    lo_a, hi_a = _intervals(all_frames, pairs[:, 0], u)
    lo_b, hi_b = _intervals(all_frames, pairs[:, 1], u)
    height = (np.maximum(lo_a, lo_b) + np.minimum(hi_a, hi_b)) / 2
    e1 = all_frames.axes[owner, :, (axis + 1) % 3]
    e2 = all_frames.axes[owner, :, (axis + 2) % 3]

    polygons = _sections(all_frames, pairs, u, height, e1, e2, config)
    kept = [m for m, p in enumerate(polygons) if p is not None]
    found = []
    if kept:
        kept_planes = _defining_planes(polygons, kept, normals, offsets, ranks, pairs, owner, axis, u, n_parts, config)
        found = [(m, p) for m, p in zip(kept, kept_planes) if p is not None]
    if not found:
        return _assemble([], n_parts)
    rows = np.array([m for m, _ in found])
    planes = [p for _, p in found]
    counts = [len(p) for p in planes]
    positions = vertices_from_planes(normals, offsets, np.repeat(u[rows], counts, axis=0),
                                     np.repeat(height[rows], counts), np.concatenate(planes))
    positions = np.split(positions, np.cumsum(counts)[:-1])
    other = np.where(owner == pairs[:, 0], pairs[:, 1], pairs[:, 0])
    return _assemble([(int(pairs[m, 0]), int(pairs[m, 1]), int(owner[m]), int(other[m]), int(axis[m]),
                       float(sign[m]), p, x) for (m, p), x in zip(found, positions)], n_parts)


def _key_ranks(boxes: np.ndarray) -> np.ndarray:
    """Rank of each box among all boxes by its parameters (rounded to 1e-9), the ground last:
    the order-independent tie-breaker, (P + 1,) int."""
    keys = [tuple(np.round(np.asarray(b, float), 9)) for b in np.asarray(boxes).reshape(-1, 12)]
    ranks = np.empty(len(keys) + 1, np.int64)
    ranks[sorted(range(len(keys)), key=lambda i: (keys[i], i))] = np.arange(len(keys))
    ranks[-1] = len(keys)
    return ranks


def _intervals(frames: BoxFrames, box: np.ndarray, direction: np.ndarray):
    """Projections ``(lo, hi)`` (M,) of boxes ``box`` (M,) on unit directions (M, 3)."""
    mid = np.einsum("mi,mi->m", frames.centers[box], direction)
    radius = np.sum(frames.half_sizes[box] * np.abs(np.einsum("mik,mi->mk", frames.axes[box], direction)), axis=1)
    return mid - radius, mid + radius


def _normal_axes(frames: BoxFrames, ranks: np.ndarray, pairs: np.ndarray, ground: int):
    """``(owner, axis, sign)`` (M,) each: per pair the face axis of least push-out depth, ties
    broken by depth rounded to 1e-12, then the boxes' rank, then the axis; sign orients the
    normal from part_a into part_b (the way of the smaller push-out). A ground contact takes
    the ground's +y."""
    a, b = pairs[:, 0], pairs[:, 1]
    directions = np.concatenate([frames.axes[a].transpose(0, 2, 1), frames.axes[b].transpose(0, 2, 1)], axis=1)  # (M, 6, 3)

    def interval(box):
        mid = np.einsum("mi,mdi->md", frames.centers[box], directions)
        radius = np.einsum("mk,mdk->md", frames.half_sizes[box],
                           np.abs(np.einsum("mik,mdi->mdk", frames.axes[box], directions)))
        return mid - radius, mid + radius

    (lo_a, hi_a), (lo_b, hi_b) = interval(a), interval(b)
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
    is_ground = (a == ground) | (b == ground)
    owner = np.where(is_ground, ground, owner)
    axis = np.where(is_ground, 1, axis)
    sign = np.where(is_ground, np.where(a == ground, 1.0, -1.0), sign)
    return owner, axis, sign


# the 12 edges of a box as pairs of corner indices (corners ordered as in boxes.corners)
_BOX_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])


def _box_sections_2d(frames: BoxFrames, box: np.ndarray, u, height, e1, e2, grow: float):
    """Where the plane ``u·x = height`` cuts each box ``box`` (M,) grown by ``grow / 2`` a side:
    the cut points of its edges in the plane's (e1, e2) coordinates, (M, 20, 2), and which of
    them are real, (M, 20) bool (12 edge crossings, then 8 corners lying on the plane)."""
    grown = BoxFrames(frames.centers[box], frames.half_sizes[box] + grow / 2, frames.axes[box])
    points = corners(grown)  # (M, 8, 3)
    side = np.einsum("mki,mi->mk", points, u) - height[:, None]  # (M, 8)
    si, sj = side[:, _BOX_EDGES[:, 0]], side[:, _BOX_EDGES[:, 1]]
    crossing = si * sj < 0
    t = np.where(crossing, si / np.where(crossing, si - sj, 1.0), 0.0)
    pi, pj = points[:, _BOX_EDGES[:, 0]], points[:, _BOX_EDGES[:, 1]]
    cuts = np.concatenate([pi + t[..., None] * (pj - pi), points], axis=1)  # (M, 20, 3)
    real = np.concatenate([crossing, side == 0], axis=1)
    flat = np.stack([np.einsum("mki,mi->mk", cuts, e1), np.einsum("mki,mi->mk", cuts, e2)], axis=-1)
    return flat, real


def _sections(frames, pairs, u, height, e1, e2, config: ContactConfig):
    """Per pair, the cross-section polygon (k, 3) of the two grown boxes' intersection by the
    plane ``u·x = height``, or None when it is empty or below ``config.min_area``."""
    cut_a, real_a = _box_sections_2d(frames, pairs[:, 0], u, height, e1, e2, config.contact_tol)
    cut_b, real_b = _box_sections_2d(frames, pairs[:, 1], u, height, e1, e2, config.contact_tol)
    out = []
    for m in range(len(pairs)):
        if real_a[m].sum() < 3 or real_b[m].sum() < 3:
            out.append(None)
            continue
        section = (manifold3d.CrossSection.hull_points(cut_a[m][real_a[m]])
                   ^ manifold3d.CrossSection.hull_points(cut_b[m][real_b[m]]))
        polygons = [p for p in section.to_polygons() if len(p) >= 3]
        flat = max(polygons, key=_polygon_area) if polygons else None
        if flat is None or _polygon_area(flat) <= max(config.min_area, 0.0):
            out.append(None)
            continue
        out.append(flat[:, 0:1] * e1[m] + flat[:, 1:2] * e2[m] + height[m] * u[m])
    return out


def _polygon_area(points_2d: np.ndarray) -> float:
    x, y = points_2d[:, 0], points_2d[:, 1]
    return 0.5 * abs(float(x[:-1] @ y[1:] - y[:-1] @ x[1:] + x[-1] * y[0] - y[-1] * x[0]))


def _defining_planes(polygons, kept, normals, offsets, ranks, pairs, owner, axis, u, ground, config):
    """For each kept pair's polygon, two (box, face) planes per corner, (k, 2, 2) int, ordered
    around the polygon (None for a pair left with fewer than 3 corners). Corners on fewer than two
    candidate faces (collinear points of the slice) are dropped. Of the planes a corner lies on,
    the pair that fixes it best with the section plane (largest |det [u; n_i; n_j]|; the first in
    (rank of box, face) order within 1e-12) is kept. Vectorised over pairs and corners."""
    kept = np.asarray(kept)
    n_kept, n_corners = len(kept), max(len(polygons[m]) for m in kept)
    corner = np.zeros((n_kept, n_corners, 3))
    corner_real = np.zeros((n_kept, n_corners), bool)
    for row, m in enumerate(kept):
        corner[row, :len(polygons[m])] = polygons[m]
        corner_real[row, :len(polygons[m])] = True
    a, b = pairs[kept, 0], pairs[kept, 1]
    a_first = ranks[a] < ranks[b]
    first, second = np.where(a_first, a, b), np.where(a_first, b, a)
    box = np.concatenate([np.repeat(first[:, None], 6, 1), np.repeat(second[:, None], 6, 1)], axis=1)  # (n, 12)
    face = np.tile(np.r_[0:6, 0:6], (n_kept, 1))
    candidate = (box != ground) & ~((box == owner[kept, None]) & (face // 2 == axis[kept, None]))
    plane_n, plane_d = normals[box, face], offsets[box, face]  # (n, 12, 3), (n, 12)
    distance = np.abs(np.einsum("nki,nci->nkc", corner, plane_n) - plane_d[:, None, :])
    on_plane = (distance < config.plane_tol * (1 + np.abs(plane_d[:, None, :]))) & candidate[:, None, :]
    conditioning = np.abs(np.einsum("ncdi,ni->ncd", np.cross(plane_n[:, :, None, :], plane_n[:, None, :, :]), u[kept]))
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


def vertices_from_planes(normals: np.ndarray, offsets: np.ndarray, section_normal: np.ndarray,
                         section_height: np.ndarray, vert_planes: np.ndarray) -> np.ndarray:
    """Solve the three planes of each vertex: (V, 3). Host twin of the JAX recomputation."""
    m = np.stack([section_normal, normals[vert_planes[:, 0, 0], vert_planes[:, 0, 1]],
                  normals[vert_planes[:, 1, 0], vert_planes[:, 1, 1]]], axis=1)
    d = np.stack([section_height, offsets[vert_planes[:, 0, 0], vert_planes[:, 0, 1]],
                  offsets[vert_planes[:, 1, 0], vert_planes[:, 1, 1]]], axis=1)
    return np.linalg.solve(m, d[..., None])[..., 0]


def _assemble(found, n_parts: int) -> Interfaces:
    grounded = _grounded([(f[0], f[1]) for f in found], n_parts)
    if not found:
        empty_i, empty_f = np.zeros(0, np.int64), np.zeros(0)
        return Interfaces(empty_i, empty_i, empty_i, empty_i, empty_i, empty_f, empty_i,
                          np.zeros((0, 2, 2), np.int64), np.zeros((0, 3)), grounded)
    cols = list(zip(*found))
    planes = cols[6]
    vert_iface = np.concatenate([np.full(len(p), i) for i, p in enumerate(planes)])
    return Interfaces(np.array(cols[0]), np.array(cols[1]), np.array(cols[2]), np.array(cols[3]),
                      np.array(cols[4]), np.array(cols[5], float), vert_iface,
                      np.concatenate(planes), np.concatenate(cols[7]), grounded)


def _grounded(contacts: list[tuple[int, int]], n_parts: int) -> np.ndarray:
    """Parts connected to the ground (index n_parts) through contacts: (P,) bool."""
    parent = list(range(n_parts + 1))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in contacts:
        parent[find(a)] = find(b)
    root = find(n_parts)
    return np.array([find(i) == root for i in range(n_parts)], dtype=bool)


def vertex_normals(boxes: np.ndarray, interfaces: Interfaces, config: ContactConfig = ContactConfig()) -> np.ndarray:
    """Unit normal at every interface vertex, pointing from part_a into part_b: (V, 3)."""
    frames = with_ground(box_frames(boxes), config)
    it = interfaces.vert_iface
    axes = frames.axes[interfaces.owner[it], :, interfaces.axis[it]]
    return interfaces.sign[it, None] * axes
