"""The shape model: a tree of labelled oriented boxes with sibling edges (StructureNet's hierarchy).

A box is 12 floats, StructureNet's convention: ``center (3), size (3), x axis (3), y axis (3)``;
the z axis is ``x × y``. The world's y axis points up.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterator

import numpy as np

from jaxstruct.frames import box_rotations

EDGE_TYPES = ("ADJ", "ROT_SYM", "TRANS_SYM", "REF_SYM")


@dataclasses.dataclass(frozen=True)
class Edge:
    """A relation between two children of one node (indices into ``Node.children``)."""

    part_a: int
    part_b: int
    type: str
    params: tuple[float, ...] = ()
    dist: float | None = None
    extra: tuple[tuple[str, Any], ...] = ()  # unknown JSON keys, kept for exact round trips


@dataclasses.dataclass(frozen=True)
class Node:
    """One part. Leaves have no children; ``box`` is a float64 array of shape (12,)."""

    id: int
    label: str
    box: np.ndarray
    children: tuple["Node", ...] = ()
    edges: tuple[Edge, ...] = ()
    extra: tuple[tuple[str, Any], ...] = ()  # unknown JSON keys, in file order
    has_children_key: bool = False  # the file wrote "children" (maybe empty)
    has_edges_key: bool = False

    @property
    def is_leaf(self) -> bool:
        return not self.children

    def replace(self, **changes) -> "Node":
        return dataclasses.replace(self, **changes)


def iter_leaves(root: Node) -> Iterator[Node]:
    """Leaves in depth-first JSON order (the order of ``moi --grad`` rows)."""
    if root.is_leaf:
        yield root
        return
    for child in root.children:
        yield from iter_leaves(child)


def iter_nodes(root: Node, path: str | None = None) -> Iterator[tuple[str, Node]]:
    """``(node path, node)`` pairs, depth first; a path reads ``chair/chair_base[2]/leg[0]``."""
    path = root.label if path is None else path
    yield path, root
    for i, child in enumerate(root.children):
        yield from iter_nodes(child, f"{path}/{child.label}[{i}]")


def leaf_paths(root: Node) -> list[str]:
    return [p for p, n in iter_nodes(root) if n.is_leaf]


def leaf_boxes(root: Node) -> np.ndarray:
    """All leaf boxes, shape (n_leaves, 12), depth-first order."""
    return np.stack([np.asarray(n.box, dtype=np.float64) for n in iter_leaves(root)])


def leaf_labels(root: Node) -> list[str]:
    return [n.label for n in iter_leaves(root)]


def replace_leaf_boxes(root: Node, boxes: np.ndarray) -> Node:
    """A copy of ``root`` whose leaf boxes are the rows of ``boxes`` (depth-first order)."""
    rows = iter(np.asarray(boxes, dtype=np.float64))

    def rebuild(node: Node) -> Node:
        if node.is_leaf:
            return node.replace(box=np.array(next(rows)))
        return node.replace(children=tuple(rebuild(c) for c in node.children))

    return rebuild(root)


def count_nodes(root: Node) -> int:
    return sum(1 for _ in iter_nodes(root))


def box_frame(box: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(center (3,), size (3,), rotation (3, 3))``; rotation columns are the unit box axes."""
    box = np.asarray(box, dtype=np.float64)
    return box[0:3], box[3:6], box_rotations(box)


def box_corners(box: np.ndarray) -> np.ndarray:
    """The 8 corners, shape (8, 3)."""
    center, size, rot = box_frame(box)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return center + (signs * size / 2) @ rot.T


def make_box(center, size, x_axis=(1.0, 0.0, 0.0), y_axis=(0.0, 1.0, 0.0)) -> np.ndarray:
    return np.concatenate([center, size, x_axis, y_axis]).astype(np.float64)


def make_leaf(label: str, box: np.ndarray, id: int = 0) -> Node:
    return Node(id=id, label=label, box=np.asarray(box, dtype=np.float64))


def make_node(label: str, children: list[Node], edges: list[Edge] = (), id: int = 0,
              box: np.ndarray | None = None) -> Node:
    """An inner node; its box defaults to the axis-aligned bound of its leaves."""
    if box is None:
        corners = np.concatenate([box_corners(n.box) for c in children for n in iter_leaves(c)])
        lo, hi = corners.min(0), corners.max(0)
        box = make_box((lo + hi) / 2, hi - lo)
    return Node(id=id, label=label, box=np.asarray(box, dtype=np.float64),
                children=tuple(children), edges=tuple(edges),
                has_children_key=True, has_edges_key=bool(edges))
