"""Sibling edges of a procedural chair: adjacency from touching leaves, symmetry where it holds
exactly, and the conversion of the part tree into a ``Node`` hierarchy."""

from __future__ import annotations

import itertools
import math

import numpy as np

from jaxstruct.data.synth.parts import UP, Part, axis_rotation, part_leaves
from jaxstruct.geometry.boxes import box_frames, corners as box_corners, separating_gap
from jaxstruct.geometry.interfaces import ContactConfig
from jaxstruct.shape import Edge, Node, iter_leaves, make_box, make_leaf, make_node

CONTACT_TOL = ContactConfig().contact_tol  # boxes closer than this touch, as for the physics
_SYM_TOL = 1e-6


def pairwise_box_gaps(boxes: np.ndarray) -> np.ndarray:
    """Separating-axis gaps (``geometry.boxes.separating_gap``) between all pairs of boxes
    (n, 12): (n, n), diagonal -inf. Positive for disjoint boxes (a lower bound on their
    distance), negative for overlapping ones (about minus the penetration depth)."""
    frames = box_frames(boxes)
    n = len(frames.centers)
    i, j = (index.reshape(-1) for index in np.indices((n, n)))
    gaps = separating_gap(frames, i, j).reshape(n, n)
    np.fill_diagonal(gaps, -np.inf)
    return gaps


def leaf_contacts(root: Node, tol: float = CONTACT_TOL) -> np.ndarray:
    """Which leaves (depth-first order) touch: (n_leaves, n_leaves) bool, diagonal False."""
    boxes = np.stack([np.asarray(leaf.box, float) for leaf in iter_leaves(root)])
    touching = pairwise_box_gaps(boxes) <= tol
    np.fill_diagonal(touching, False)
    return touching


# ----------------------------------------------------------------------------- edges

def _adjacency_edges(ranges: list[tuple[int, int]], touching: np.ndarray) -> list[Edge]:
    edges = []
    for a, b in itertools.combinations(range(len(ranges)), 2):
        if touching[ranges[a][0]:ranges[a][1], ranges[b][0]:ranges[b][1]].any():
            edges += [Edge(a, b, "ADJ"), Edge(b, a, "ADJ")]
    return edges


def _maps_onto(corners_a: np.ndarray, corners_b: np.ndarray, lin: np.ndarray, offset: np.ndarray) -> bool:
    """Whether ``x -> lin @ x + offset`` carries each box of corners_a (k, 8, 3) onto the
    matching box of corners_b (k, 8, 3), as corner sets."""
    mapped = corners_a @ lin.T + offset
    target = corners_b
    dist = np.linalg.norm(mapped[:, :, None, :] - target[:, None, :, :], axis=3)  # (k, 8, 8)
    return bool(dist.min(axis=2).max() < _SYM_TOL and dist.min(axis=1).max() < _SYM_TOL)


def _symmetry_params(kind: str, c_a: np.ndarray, c_b: np.ndarray, pivot_xz: np.ndarray):
    """``(params tuple, linear map (3, 3), offset (3,))`` of the a→b symmetry, or None."""
    delta = c_b - c_a
    if kind == "TRANS_SYM":
        return tuple(delta), np.eye(3), delta
    if kind == "REF_SYM":
        length = np.linalg.norm(delta)
        if length < 1e-9:
            return None
        normal, mid = delta / length, (c_a + c_b) / 2
        lin = np.eye(3) - 2 * np.outer(normal, normal)
        return tuple(mid) + tuple(normal), lin, 2 * (mid @ normal) * normal
    pivot = np.array([pivot_xz[0], c_a[1], pivot_xz[1]])
    ra, rb = (c_a - pivot)[[0, 2]], (c_b - pivot)[[0, 2]]
    if np.linalg.norm(ra) < 1e-9 or abs(np.linalg.norm(ra) - np.linalg.norm(rb)) > _SYM_TOL:
        return None
    angle = math.atan2(rb[0], rb[1]) - math.atan2(ra[0], ra[1])  # about +y (heading convention)
    angle = (angle + math.pi) % (2 * math.pi) - math.pi
    if abs(angle) < 1e-6:
        return None
    axis = UP if angle > 0 else -UP
    angle = abs(angle)
    lin = axis_rotation(axis, angle)
    return tuple(pivot) + tuple(axis) + (angle,), lin, pivot - lin @ pivot


def _symmetry_edges(children: list[Part], ranges: list[tuple[int, int]], boxes: np.ndarray,
                    corners: np.ndarray) -> list[Edge]:
    """Symmetry edges between same-label siblings with matching leaf labels, both directions.
    boxes (n_leaves, 12) and corners (n_leaves, 8, 3) of all leaves; ranges index them."""
    signature = [(c.label, tuple(leaf.label for leaf in part_leaves(c))) for c in children]
    centers = [boxes[lo:hi, 0:3].mean(axis=0) for lo, hi in ranges]
    groups: dict[tuple, list[int]] = {}
    for i, sig in enumerate(signature):
        groups.setdefault(sig, []).append(i)
    holds: dict[tuple[int, int, str], tuple[float, ...]] = {}
    for members in groups.values():
        if len(members) < 2:
            continue
        pivot_xz = np.mean([centers[i] for i in members], axis=0)[[0, 2]]
        for a, b in itertools.combinations(members, 2):
            corners_a, corners_b = corners[ranges[a][0]:ranges[a][1]], corners[ranges[b][0]:ranges[b][1]]
            for kind in ("ROT_SYM", "TRANS_SYM", "REF_SYM"):
                found = _symmetry_params(kind, centers[a], centers[b], pivot_xz)
                if found is None or not _maps_onto(corners_a, corners_b, found[1], found[2]):
                    continue
                holds[(a, b, kind)] = found[0]
                holds[(b, a, kind)] = _symmetry_params(kind, centers[b], centers[a], pivot_xz)[0]
    return [Edge(a, b, kind, params=holds[(a, b, kind)])
            for a in range(len(children)) for b in range(len(children))
            for kind in ("ROT_SYM", "TRANS_SYM", "REF_SYM") if (a, b, kind) in holds]


def to_node(root: Part) -> Node:
    """The Node tree: depth-first pre-order ids from 0, edges between siblings."""
    boxes = np.stack([leaf.box for leaf in part_leaves(root)])
    touching = pairwise_box_gaps(boxes) <= CONTACT_TOL
    corners = box_corners(box_frames(boxes))
    ids = itertools.count()

    def build(part: Part, first_leaf: int) -> tuple[Node, int]:
        node_id = next(ids)
        if part.box is not None:
            return make_leaf(part.label, part.box, id=node_id), 1
        children, ranges, start = [], [], first_leaf
        for child in part.children:
            node, count = build(child, start)
            children.append(node)
            ranges.append((start, start + count))
            start += count
        edges = _adjacency_edges(ranges, touching) + _symmetry_edges(part.children, ranges, boxes, corners)
        points = corners[first_leaf:start].reshape(-1, 3)
        lo, hi = points.min(axis=0), points.max(axis=0)  # make_node's default box, computed once
        return make_node(part.label, children, edges, id=node_id, box=make_box((lo + hi) / 2, hi - lo)), \
            start - first_leaf

    return build(root, 0)[0]
