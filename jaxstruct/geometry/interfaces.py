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
4. The interface is the cross-section of the intersection volume (a manifold3d Boolean of the
   grown boxes) by the plane normal to that axis through the middle of the overlap interval along
   it. Its vertices (at most 8 for two boxes) are kept with the two face planes each lies on, so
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
    """Interfaces of leaf boxes (P, 12); see the module docstring for the rule."""
    frames = box_frames(boxes)
    n_parts = len(frames.centers)
    all_frames = with_ground(frames, config)
    keys = [tuple(np.round(np.asarray(b, float), 9)) for b in np.asarray(boxes).reshape(-1, 12)]
    keys.append(("ground",))
    normals, offsets = face_planes(all_frames, config.contact_tol / 2)

    pairs = [tuple(p) for p in candidate_pairs(frames, config.contact_tol)]
    lowest = corners(frames)[..., 1].min(axis=1)
    pairs += [(n_parts, i) for i in np.flatnonzero(lowest < lowest.min() + config.ground_tol)]

    found = []
    for a, b in pairs:
        iface = _interface(all_frames, normals, offsets, keys, a, b, n_parts, config)
        if iface is not None:
            found.append(iface)
    return _assemble(found, n_parts)


def _interface(frames, normals, offsets, keys, a, b, ground, config):
    owner, axis, sign = _normal_axis(frames, keys, a, b, ground)
    u = frames.axes[owner][:, axis]
    lo, hi = projection_intervals(BoxFrames(*(f[[a, b]] for f in frames)), u)
    height = (max(lo) + min(hi)) / 2
    polygon = _section(frames, a, b, owner, axis, height, config.contact_tol)
    if polygon is None:
        return None
    planes = _defining_planes(polygon, normals, offsets, keys, a, b, owner, axis, ground, config)
    if planes is None:
        return None
    other = b if owner == a else a
    positions = vertices_from_planes(normals, offsets, np.broadcast_to(u, (len(planes), 3)),
                                     np.full(len(planes), height), planes)
    return (a, b, owner, other, axis, sign, planes, positions)


def _normal_axis(frames, keys, a, b, ground):
    """``(owner, axis, sign)`` of the least push-out face axis; sign orients it from a into b."""
    if ground in (a, b):
        return ground, 1, 1.0 if a == ground else -1.0
    pair = np.array([a, b])
    directions = np.concatenate([frames.axes[a].T, frames.axes[b].T])  # (6, 3): a's axes, b's axes
    mid = frames.centers[pair] @ directions.T  # (2, 6)
    radius = np.sum(frames.half_sizes[pair][:, None, :]
                    * np.abs(np.einsum("pik,di->pdk", frames.axes[pair], directions)), axis=2)
    lo, hi = mid - radius, mid + radius
    push_plus, push_minus = hi[0] - lo[1], hi[1] - lo[0]  # move b along +u / -u
    depth = np.minimum(push_plus, push_minus)
    best = min(range(6), key=lambda d: (round(float(depth[d]), 12), keys[int(pair[d // 3])], d % 3))
    return int(pair[best // 3]), best % 3, 1.0 if push_plus[best] <= push_minus[best] else -1.0


def _manifold_box(frames: BoxFrames, i: int, grow: float) -> manifold3d.Manifold:
    cube = manifold3d.Manifold.cube(list(2 * frames.half_sizes[i] + grow), True)
    transform = np.concatenate([frames.axes[i], frames.centers[i][:, None]], axis=1)
    return cube.transform(transform)


def _section(frames, a, b, owner, axis, height, grow):
    """The cross-section polygon (k, 3) of the grown boxes' intersection at ``height`` along the
    owner's axis, or None when it is empty or too small."""
    volume = _manifold_box(frames, a, grow) ^ _manifold_box(frames, b, grow)
    if volume.is_empty():
        return None
    basis = frames.axes[owner][:, [(axis + 1) % 3, (axis + 2) % 3, axis]]  # columns e1, e2, u
    to_local = np.concatenate([basis.T, np.zeros((3, 1))], axis=1)
    section = volume.transform(to_local).slice(height)
    polygons = [p for p in section.to_polygons() if len(p) >= 3]
    if not polygons:
        return None
    flat = max(polygons, key=_polygon_area)
    if _polygon_area(flat) <= 0:
        return None
    return flat[:, 0:1] * basis[:, 0] + flat[:, 1:2] * basis[:, 1] + height * basis[:, 2]


def _polygon_area(points_2d: np.ndarray) -> float:
    x, y = points_2d[:, 0], points_2d[:, 1]
    return 0.5 * abs(float(x[:-1] @ y[1:] - y[:-1] @ x[1:] + x[-1] * y[0] - y[-1] * x[0]))


def _defining_planes(polygon, normals, offsets, keys, a, b, owner, axis, ground, config):
    """Two (box, face) planes for each polygon corner, (k, 2, 2) int, ordered around the polygon;
    corners on fewer than two faces (collinear points of the slice) are dropped."""
    u = normals[owner, 2 * axis + 1]
    candidates = [(box, face) for box in (a, b) if box != ground for face in range(6)
                  if not (box == owner and face // 2 == axis)]
    candidates.sort(key=lambda bf: (keys[bf[0]], bf[1]))
    index = np.array(candidates)
    plane_n, plane_d = normals[index[:, 0], index[:, 1]], offsets[index[:, 0], index[:, 1]]
    on_plane = np.abs(polygon @ plane_n.T - plane_d) < config.plane_tol * (1 + np.abs(plane_d))  # (k, C)
    # |det [u; n_i; n_j]| for every candidate pair: how well the three planes fix a point
    conditioning = np.abs(np.cross(plane_n[:, None, :], plane_n[None, :, :]) @ u)  # (C, C)
    rows = []
    for point_on in on_plane:
        on = np.flatnonzero(point_on)
        best = None
        for i in range(len(on)):
            for j in range(i + 1, len(on)):
                det = conditioning[on[i], on[j]]
                if det > 1e-6 and (best is None or det > best[0] + 1e-12):
                    best = (det, on[i], on[j])
        if best is not None:
            rows.append((candidates[best[1]], candidates[best[2]]))
    # one row per distinct corner, in polygon order
    unique = []
    for row in rows:
        if row not in unique and (row[1], row[0]) not in unique:
            unique.append(row)
    if len(unique) < 3:
        return None
    return np.array(unique, dtype=np.int64)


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
